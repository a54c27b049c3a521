"""Closed loop: controller at the control rate against the exact plant.

Timing (DESIGN.md section 6): at ``t_k`` the ADC samples the plant, the step
computes compare values, and they take effect at the next timer update, so
they drive the plant over ``[t_{k+1}, t_{k+2})``: one period of delay. The plant
is integrated exactly between samples with the converter voltage held.
Events happen on the sample grid (``t`` rounded to the nearest period).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pll_codegen.config import Config, ConfigError
from pll_codegen.model import FloatController
from pll_codegen.powerflow import operating_point
from pll_codegen.scenario import Scenario

from .plant import Plant

__all__ = ["RunResult", "CONTROLLERS", "make_controller", "run_scenario", "COLUMNS"]

CONTROLLERS = ("float", "fixed", "sil")

#: recorded signals: name -> unit
COLUMNS = {
    "t_s": "s",
    "phi_err_deg": "deg",      # true grid-voltage angle in the controller frame minus phi_ref
    "phi_deg": "deg",          # true grid-voltage angle in the controller frame
    "phi_ref_deg": "deg",      # its reference
    "id_a": "A", "iq_a": "A",  # converter current in the controller frame (true plant value)
    "id_ref_a": "A", "iq_ref_a": "A",          # reference given to the current PI
    "id_target_a": "A", "iq_target_a": "A",    # steady-state reference (power flow)
    "f_hat_hz": "Hz", "vg_hat_v": "V",
    "f_true_hz": "Hz", "vg_true_v": "V",
    "e_phi_deg": "deg",        # phase-detector output (the controller's own estimate)
    "ccr1": "counts", "ccr2": "counts", "ccr3": "counts",
    "state": "", "enable": "", "fault": "", "saturated": "",
}


@dataclass
class RunResult:
    """Everything a closed-loop run recorded, one row per control period."""
    cfg: Config
    scenario: Scenario
    controller: str
    pll: str
    data: dict[str, np.ndarray]
    event_samples: list[int]     #: sample index of each scenario event
    i_rated_a: float             #: magnitude of the current reference at rated power [A]
    wall_s: float
    tripped: bool


def make_controller(kind: str, cfg: Config, p_ref_w: float):
    """The controller implementation named ``kind``: ``float`` (float64
    reference), ``fixed`` (the Python integer model on ADC codes), ``sil`` (the
    generated C compiled for the host)."""
    if kind == "float":
        return FloatController(cfg, p_ref_w)
    if kind == "fixed":
        from .adapters import IntegerAdapter
        return IntegerAdapter(cfg, p_ref_w)
    if kind == "sil":
        from .adapters import IntegerAdapter
        from .sil import CStep
        return IntegerAdapter(cfg, p_ref_w, CStep(cfg))
    raise ConfigError("--controller", kind, "must be one of " + ", ".join(CONTROLLERS))


def run_scenario(cfg: Config, scn: Scenario, controller: str = "float",
                 progress: Callable[[float], None] | None = None,
                 probe: Callable[[object], None] | None = None) -> RunResult:
    """Run ``scn`` in closed loop with the controller ``controller``.

    ``probe(ctrl)``, if given, is called after every step of a float controller
    whose internal signals are then recorded in ``ctrl.sig`` (range analysis).
    """
    ts = cfg.ts_s
    n = int(round(scn.duration / ts))
    ctrl = make_controller(controller, cfg, scn.p_ref)
    if probe is not None:
        ctrl.sig = {}
    plant = Plant(cfg.plant, ts, scn.grid_frequency, scn.grid_amplitude)
    ev_at: dict[int, list] = {}
    ev_samples = []
    for ev in scn.events:
        k = int(round(ev.t / ts))
        ev_at.setdefault(k, []).append(ev)
        ev_samples.append(k)
    # the grid-voltage angle of the power flow is the reference of phi for any
    # PLL (the conventional one locks the PCC voltage to d instead)
    op = operating_point(cfg, scn.p_ref)
    phi_ref, target = op.phi_ref_rad, op.i_ref
    i_rated = math.hypot(*operating_point(cfg, cfg.reference.p_ref_w).i_ref)
    vdc = cfg.converter.vdc_v
    arr = ctrl.arr
    pending = None              # pole voltages for the next period (None: outputs off)
    # the loop only appends; the derived signals are computed afterwards, vectorised
    outs = []                   # StepOutput per period
    truth = []                  # (i_a, i_b, vg_a, vg_b, f_grid, vg_amp, phi_ref, id*, iq*)
    t0 = time.perf_counter()
    step_report = max(1, n // 100)
    step = ctrl.step
    measure = plant.measure
    advance = plant.advance
    for k in range(n):
        evs = ev_at.get(k)
        if evs:
            for ev in evs:
                if ev.kind == "p_ref":
                    ctrl.set_power(ev.value)
                    op = operating_point(cfg, ev.value)
                    phi_ref, target = op.phi_ref_rad, op.i_ref
                elif ev.kind == "grid_frequency":
                    plant.set_frequency(ev.value)
                elif ev.kind == "grid_amplitude":
                    plant.set_amplitude(ev.value)
                elif ev.kind == "grid_phase_jump":
                    plant.phase_jump(ev.value)
        i_abc, ig_abc, v_abc = measure()
        out = step(i_abc, ig_abc, v_abc, 0)
        if probe is not None:
            probe(ctrl)
        x = plant.x
        outs.append(out)
        truth.append((x[0], x[1], x[6], x[7], plant.f_hz, plant.vg_amp, phi_ref, target[0], target[1]))
        advance(pending)
        if out.enable:
            c1, c2, c3 = out.ccr
            pending = (vdc * (c1 / arr - 0.5), vdc * (c2 / arr - 0.5), vdc * (c3 / arr - 0.5))
        else:
            pending = None
        if progress is not None and k % step_report == 0:
            progress(k / n)
    if progress is not None:
        progress(1.0)
    cols = _columns(ctrl, outs, truth, ts)
    wall = time.perf_counter() - t0
    tripped = bool(np.any(cols["fault"] != 0))
    return RunResult(cfg=cfg, scenario=scn, controller=controller, pll=cfg.pll.kind, data=cols,
                     event_samples=ev_samples, i_rated_a=i_rated, wall_s=wall, tripped=tripped)


def _columns(ctrl, outs, truth, ts) -> dict[str, np.ndarray]:
    """The recorded columns from the per-period outputs and plant truth."""
    n = len(outs)
    tr = np.array(truth, dtype=float).reshape(n, 9)
    o = ctrl.decode(outs)
    th = o["theta"]
    s, c = np.sin(th), np.cos(th)
    # the paper's dq transform: d = sin(th) a - cos(th) b, q = -cos(th) a - sin(th) b
    idt = s * tr[:, 0] - c * tr[:, 1]
    iqt = -c * tr[:, 0] - s * tr[:, 1]
    vgd = s * tr[:, 2] - c * tr[:, 3]
    vgq = -c * tr[:, 2] - s * tr[:, 3]
    phi = np.arctan2(vgq, vgd)
    phi_ref = tr[:, 6]
    err = (phi - phi_ref + np.pi) % (2 * np.pi) - np.pi
    cols = {
        "t_s": np.arange(n) * ts,
        "phi_err_deg": np.degrees(err),
        "phi_deg": np.degrees(phi),
        "phi_ref_deg": np.degrees(phi_ref),
        "id_a": idt, "iq_a": iqt,
        "id_ref_a": o["id_ref"], "iq_ref_a": o["iq_ref"],
        "id_target_a": tr[:, 7], "iq_target_a": tr[:, 8],
        "f_hat_hz": o["f_hat"], "vg_hat_v": o["vg_hat"],
        "f_true_hz": tr[:, 4], "vg_true_v": tr[:, 5],
        "e_phi_deg": np.degrees(o["e_phi"]),
        "ccr1": o["ccr"][:, 0], "ccr2": o["ccr"][:, 1], "ccr3": o["ccr"][:, 2],
        "state": o["state"], "enable": o["enable"], "fault": o["fault"], "saturated": o["saturated"],
    }
    assert set(cols) == set(COLUMNS)
    return cols


def terminal_progress(label: str) -> Callable[[float], None] | None:
    """A progress callback that draws a bar on stderr, or None when not a terminal."""
    if not sys.stderr.isatty():
        return None

    def cb(frac: float) -> None:
        width = 30
        fill = int(frac * width)
        sys.stderr.write(f"\r{label} [{'#' * fill}{'.' * (width - fill)}] {frac * 100:5.1f}%")
        if frac >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return cb
