"""The facts of a configuration, derived once: what every stage after the
configuration needs from it before any fixed-point decision.

* the board constants (:mod:`pll_codegen.board`: clock tree, TIM1 time base and its
  ARR, dead time, ADC layout, pins, watchdog), checked;
* the two measurement chains (:mod:`pll_codegen.sensors`);
* the operating point at the rated power (:mod:`pll_codegen.powerflow`);
* the effective configuration as TOML (:func:`pll_codegen.config.config_to_toml`).

The float model, the closed loop, the range analysis and the fixed-point design take a
:class:`Facts` instead of deriving these again each; :func:`facts_for` memoises them per
configuration (a :class:`~pll_codegen.config.Config` is immutable and compares by value),
so a stage that is handed only the configuration gets the same object.

>>> from pll_codegen.config import load_config
>>> f = facts_for(load_config())
>>> f.arr, round(f.op.phi_ref_deg, 2), facts_for(load_config()) is f
(2800, 21.46, True)
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

from .board import BoardConstants, board_constants
from .config import Config, config_to_toml
from .powerflow import OperatingPoint, operating_point
from .sensors import LinearChain, current_chain, vdc_chain, voltage_chain

__all__ = ["Facts", "facts_for"]


@dataclass(frozen=True)
class Facts:
    """Everything derived from one configuration that does not depend on the Q formats."""
    cfg: Config
    toml: str                       #: the effective configuration as TOML (first line: its source)
    board: BoardConstants
    current_chain: LinearChain
    voltage_chain: LinearChain
    vdc_chain: LinearChain
    op: OperatingPoint              #: the power flow at ``reference.p_ref_w``

    @property
    def arr(self) -> int:
        """TIM1 auto-reload [counts]: the compare values' full scale."""
        return self.board.tim.arr

    @property
    def i_rated_a(self) -> float:
        """Magnitude of the converter-current reference at the rated power [A]."""
        return math.hypot(*self.op.i_ref)

    def operating_point(self, p_w: float) -> OperatingPoint:
        """The power flow at ``p_w`` [W] (the rated one is already here)."""
        return self.op if p_w == self.op.p_w else operating_point(self.cfg, p_w)


_MEMO: OrderedDict[Config, Facts] = OrderedDict()
_MEMO_SIZE = 256


def facts_for(cfg: Config) -> Facts:
    """The :class:`Facts` of ``cfg``, derived on first use and kept (the last 256 configurations).

    Raises :class:`~pll_codegen.config.ConfigError` for a board or a power flow that cannot be."""
    f = _MEMO.get(cfg)
    if f is not None:
        _MEMO.move_to_end(cfg)
        return f
    toml = config_to_toml(cfg)
    f = Facts(cfg=cfg, toml=toml, board=board_constants(cfg), current_chain=current_chain(cfg),
              voltage_chain=voltage_chain(cfg), vdc_chain=vdc_chain(cfg), op=operating_point(cfg, cfg.reference.p_ref_w))
    _MEMO[cfg] = f
    if len(_MEMO) > _MEMO_SIZE:
        _MEMO.popitem(last=False)
    return f
