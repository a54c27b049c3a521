"""The design of a configuration: everything the stages after the fixed-point
design need, derived once.

A :class:`Design` holds the configuration, its :class:`~pll_codegen.facts.Facts`
(board constants, sensor chains, rated operating point), the Q formats of the range
analysis and the quantised constants (:class:`~pll_codegen.quantise.FixedParams`).
:func:`design_for` makes it; the command line makes one per configuration it runs,
before any work, and hands it down (``run_scenario(..., design=)``, ``generate(cfg,
out, design.params)``). What a lower stage derives from the configuration alone
(:func:`~pll_codegen.facts.facts_for`, :func:`~pll_codegen.quantise.params_for`) is
kept per configuration, so a stage handed only the configuration (the SIL build, the
PIL's image) gets the very parameters of the design.

>>> from pll_codegen.config import load_config
>>> d = design_for(load_config())               # the formats of the shipped range file
>>> d.arr, d.formats["i"].frac, d.params is design_for(load_config()).params
(2800, 26, True)
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from .board import BoardConstants
from .config import Config
from .facts import Facts, facts_for
from .powerflow import OperatingPoint
from .quantise import FixedParams, params_for
from .range_file import formats_for
from .ranges import SignalRange
from .sensors import LinearChain

__all__ = ["Design", "design_for", "params_for"]


@dataclass(frozen=True)
class Design:
    """One configuration's design: facts, formats, quantised constants."""
    cfg: Config
    facts: Facts
    formats: Mapping[str, SignalRange]
    params: FixedParams

    @property
    def board(self) -> BoardConstants:
        return self.facts.board

    @property
    def current_chain(self) -> LinearChain:
        return self.facts.current_chain

    @property
    def voltage_chain(self) -> LinearChain:
        return self.facts.voltage_chain

    @property
    def op(self) -> OperatingPoint:
        """The operating point at the rated power."""
        return self.facts.op

    @property
    def arr(self) -> int:
        return self.facts.arr


def design_for(cfg: Config, ranges: Mapping[str, SignalRange] | None = None, *,
               file: Path | str | None = None, analyse: bool | None = None) -> Design:
    """The design of ``cfg``.

    ``ranges``: the Q formats. Without them: those of the design made for ``cfg`` before
    in this process, else those of the configuration's range file (``file``, else beside
    the configuration: :func:`pll_codegen.range_file.formats_for`, with ``analyse`` as
    there: nothing is simulated unless asked)."""
    facts = facts_for(cfg)
    if ranges is None and (file is not None or analyse is not None):
        ranges = formats_for(cfg, file=file, analyse=analyse)
    params = params_for(cfg, None if ranges is None else dict(ranges), facts=facts)
    return Design(cfg=cfg, facts=facts, formats=params.formats, params=params)
