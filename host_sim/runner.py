"""Closed-loop runs by controller name: float, fixed, SIL, PIL.

:func:`run_scenario` makes the controller named by ``controller`` for a
configuration (:func:`make_controller`) and runs it against the plant in
:func:`host_sim.closed_loop.run_closed_loop`, the loop itself (timing, events,
faults, recorded columns). The integer controllers need the fixed-point design of
the configuration (:class:`pll_codegen.design.Design`): pass it as ``design``, or
it is looked up (:func:`pll_codegen.design.design_for`: made before in this
process, else from the configuration's range file).
"""
from __future__ import annotations

from typing import Callable

from pll_codegen.config import Config, ConfigError
from pll_codegen.model import FloatController
from pll_codegen.scenario import Scenario

# the loop's types, re-exported: callers of the runner use them
from .closed_loop import COLUMNS, RunResult, run_closed_loop, terminal_progress  # noqa: F401

__all__ = ["RunResult", "CONTROLLERS", "make_controller", "run_scenario", "COLUMNS", "terminal_progress"]

CONTROLLERS = ("float", "fixed", "sil", "pil", "pil-isr")


def make_controller(kind: str, cfg: Config, p_ref_w: float, design=None):
    """The controller implementation named ``kind``: ``float`` (float64
    reference), ``fixed`` (the Python integer model on ADC codes), ``sil`` (the
    generated C compiled for the host), ``pil`` (the firmware's ctrl_step on an
    emulated Cortex-M4), ``pil-isr`` (the firmware's control ISR, with its
    registers mapped to the plant). ``design``: the
    :class:`~pll_codegen.design.Design` of ``cfg``, if the caller has it."""
    if kind == "float":
        return FloatController(cfg, p_ref_w, facts=None if design is None else design.facts)
    if kind == "fixed":
        from .adapters import IntegerAdapter
        return IntegerAdapter(cfg, p_ref_w, design=design)
    # the C (SIL) and the firmware image (PIL) are rendered from the design of cfg that
    # pll_codegen.design.design_for made (and keeps for cfg), the one passed here
    if kind == "sil":
        from .adapters import IntegerAdapter
        from .sil import CStep
        return IntegerAdapter(cfg, p_ref_w, CStep(cfg), design=design)
    if kind in ("pil", "pil-isr"):
        from .pil import make_pil_adapter
        return make_pil_adapter(cfg, p_ref_w, "isr" if kind == "pil-isr" else "step")
    raise ConfigError("--controller", kind, "must be one of " + ", ".join(CONTROLLERS))


def run_scenario(cfg: Config, scn: Scenario, controller: str = "float",
                 progress: Callable[[float], None] | None = None,
                 probe: Callable[[object], None] | None = None,
                 on_step: Callable[[int, object], None] | None = None,
                 design=None) -> RunResult:
    """Run ``scn`` in closed loop with the controller ``controller``
    (see :func:`host_sim.closed_loop.run_closed_loop` for ``progress``, ``probe``
    and ``on_step``; ``design`` as in :func:`make_controller`)."""
    ctrl = make_controller(controller, cfg, scn.p_ref, design=design)
    return run_closed_loop(cfg, scn, ctrl, controller, progress=progress, probe=probe, on_step=on_step,
                           facts=None if design is None else design.facts)
