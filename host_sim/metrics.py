"""Figures of merit of a closed-loop run, and the files a run writes.

* ``phase_settle_s``: time from the event until ``|phi - phi_ref| < 1 deg`` for
  the rest of the interval (to the next event or the end); ``None`` if it does
  not hold at the end. ``phi`` is the true grid-voltage angle in the
  controller's frame (the simulator knows it).
* ``current_settle_s``: the same for ``|i_target - i_dq| < 5 %`` of the rated
  reference magnitude (the reference at the configured rated power), with
  ``i_target`` the power-flow reference of the interval (not the start-up
  ramp) and ``i_dq`` the true converter current in the controller's frame.
* ``final``: means over the last 50 ms.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from pll_codegen.abi import ZG_STATES
from pll_codegen.model import FAULT_NAMES, ZG_IDENTIFIED, State

from .runner import COLUMNS, RunResult

__all__ = ["PHASE_TOL_DEG", "CURRENT_TOL", "settle_time", "compute_metrics", "write_metrics",
           "write_waveforms", "WAVEFORM_COLUMNS", "fault_names"]

PHASE_TOL_DEG = 1.0
CURRENT_TOL = 0.05
FINAL_WINDOW_S = 0.05

#: the columns of waveforms.csv, in order (the interface), then extras
WAVEFORM_COLUMNS = ["t_s", "phi_err_deg", "id_a", "iq_a", "id_ref_a", "iq_ref_a", "f_hat_hz",
                    "vg_hat_v", "ccr1", "ccr2", "ccr3", "phi_deg", "phi_ref_deg", "id_target_a", "iq_target_a", "f_true_hz",
                    "vg_true_v", "e_phi_deg", "state", "enable", "fault", "saturated", "i_phase_peak_a",
                    "sync_tries", "vdc_v", "enabled", "zg_state", "rg_hat_ohm", "lg_hat_h"]



def fault_names(word: int) -> list[str]:
    """The names of the bits set in a fault word."""
    return [name for bit, name in FAULT_NAMES.items() if word & bit]


def settle_time(ok: np.ndarray, ts: float) -> float | None:
    """Time from the start of ``ok`` until it stays true to its end [s]."""
    if len(ok) == 0 or not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    return 0.0 if len(bad) == 0 else float((bad[-1] + 1) * ts)


def compute_metrics(res: RunResult) -> dict:
    """The ``metrics.json`` content of a run."""
    d = res.data
    ts = res.cfg.ts_s
    n = len(d["t_s"])
    phase_ok = np.abs(d["phi_err_deg"]) < PHASE_TOL_DEG
    i_err = np.hypot(d["id_target_a"] - d["id_a"], d["iq_target_a"] - d["iq_a"]) / res.i_rated_a
    cur_ok = i_err < CURRENT_TOL
    bounds = [0] + list(res.event_samples) + [n]
    kinds = [("start", None)] + [(ev.kind, ev.value) for ev in res.scenario.events]
    events = []
    for j, (kind, value) in enumerate(kinds):
        k0, k1 = bounds[j], bounds[j + 1]
        entry = {"t_s": round(k0 * ts, 9), "kind": kind}
        if value is not None:
            entry["value"] = value
        entry["phase_settle_s"] = _round(settle_time(phase_ok[k0:k1], ts))
        entry["current_settle_s"] = _round(settle_time(cur_ok[k0:k1], ts))
        seg = d["phi_err_deg"][k0:k1]
        entry["phi_err_peak_deg"] = _round(float(np.max(np.abs(seg)))) if len(seg) else None
        events.append(entry)
    w = max(1, int(round(FINAL_WINDOW_S / ts)))
    tail = slice(n - w, n)
    run_idx = np.nonzero(d["state"] == State.RUN)[0]
    fault_word = int(np.bitwise_or.reduce(d["fault"].astype(np.int64)))
    trip_idx = np.nonzero(d["state"] == State.FAULT)[0]
    final = {
        "phi_err_deg": _round(float(np.mean(d["phi_err_deg"][tail]))),
        "phi_err_abs_max_deg": _round(float(np.max(np.abs(d["phi_err_deg"][tail])))),
        "f_hat_hz": _round(float(np.mean(d["f_hat_hz"][tail]))),
        "f_true_hz": _round(float(np.mean(d["f_true_hz"][tail]))),
        "vg_hat_v": _round(float(np.mean(d["vg_hat_v"][tail]))),
        "vg_true_v": _round(float(np.mean(d["vg_true_v"][tail]))),
        "i_err_pct": _round(float(np.mean(i_err[tail])) * 100.0),
    }
    final["f_err_hz"] = _round(final["f_hat_hz"] - final["f_true_hz"])
    final["vg_err_pct"] = _round((final["vg_hat_v"] / final["vg_true_v"] - 1.0) * 100.0)
    return {
        "scenario": res.scenario.name,
        "controller": res.controller,
        "pll": res.pll,
        "duration_s": res.scenario.duration,
        "wall_s": round(res.wall_s, 3),
        "real_time_factor": round(res.scenario.duration / res.wall_s, 3) if res.wall_s > 0 else None,
        "tripped": bool(res.tripped),
        "trip_t_s": _round(float(trip_idx[0] * ts)) if len(trip_idx) else None,
        "faults": fault_names(fault_word),
        "run_t_s": _round(float(run_idx[0] * ts)) if len(run_idx) else None,
        "final_state": State.NAMES[int(d["state"][-1])] if n else None,
        "sync_tries": int(np.max(d["sync_tries"])) if n else 0,
        "saturated_s": _round(float(np.sum(d["saturated"]) * ts)),
        "i_rated_a": _round(res.i_rated_a),
        "i_peak_a": _round(res.i_peak_a),
        "events": events,
        "final": final,
        **_zg_metrics(d, ts),
    }


def _zg_metrics(d: dict, ts: float) -> dict:
    """The grid-impedance identification's outcome: its state's name at the end, the rg and Lg
    in use at the end, and the time of the first accepted window (None: never)."""
    n = len(d["t_s"])
    if not n:
        return {"zg_state": None, "zg_rg_ohm": None, "zg_lg_h": None, "zg_identified_t_s": None}
    ident = np.nonzero(d["zg_state"] == ZG_IDENTIFIED)[0]
    return {"zg_state": ZG_STATES[int(d["zg_state"][-1])][0],
            "zg_rg_ohm": _round(float(d["rg_hat_ohm"][-1])),
            "zg_lg_h": _round(float(d["lg_hat_h"][-1]), 9),
            "zg_identified_t_s": _round(float(ident[0] * ts)) if len(ident) else None}


def _round(x: float | None, nd: int = 6) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(x, nd)


def write_metrics(metrics: dict, path: Path) -> None:
    """Write ``metrics.json`` (sorted keys are not used: the order is the schema's)."""
    path.write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")


def write_waveforms(res: RunResult, path: Path, decimate: int = 1) -> None:
    """Write ``waveforms.csv``: one row per control period (every ``decimate``-th)."""
    d = res.data
    assert set(WAVEFORM_COLUMNS) == set(COLUMNS)
    ints = {"ccr1", "ccr2", "ccr3", "state", "enable", "fault", "saturated", "sync_tries", "enabled", "zg_state"}
    n = len(d["t_s"])
    with path.open("w", newline="", encoding="utf-8") as fh:
        wr = csv.writer(fh)
        wr.writerow(WAVEFORM_COLUMNS)
        cols = [d[c] for c in WAVEFORM_COLUMNS]
        fmt = [(lambda v: str(int(v))) if c in ints else (lambda v: repr(float(v)))
               for c in WAVEFORM_COLUMNS]
        for k in range(0, n, decimate):
            wr.writerow([f(col[k]) for f, col in zip(fmt, cols)])
