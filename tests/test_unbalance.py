"""The positive-sequence filter on the observer's inputs (model.psc_constants,
``ls.psc_rad_s = 200``; off by default): an unbalanced grid (a negative sequence) no longer
ripples the estimates, at the nominal frequency and at the envelope's edges, in float and
in the generated C; with the filter off the paper's observer cannot start on a grid of 2 %
unbalance (EN 50160 allows 2 %)."""
from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from host_sim.metrics import compute_metrics
from host_sim.runner import run_scenario
from pll_codegen.config import load_config, with_overrides
from pll_codegen.model import psc_constants, psc_filter
from pll_codegen.scenario import parse_scenario


def _psc(a: float = 200.0):
    return with_overrides(load_config(), ls={"psc_rad_s": a})


def _run(cfg, f_hz: float, u_pct: float, controller: str, duration: float = 1.0):
    d = {"name": "unbalance", "duration": duration, "p_ref": 600.0,
         "grid": {"frequency": f_hz, "amplitude": 310.2687},
         "event": [{"t": 1e-4, "unbalance_pct": u_pct}]}
    r = run_scenario(cfg, parse_scenario(d, "<unbalance>"), controller)
    m = compute_metrics(r)
    n = int(round(0.2 / cfg.ts_s))
    ph, fh = r.data["phi_err_deg"][-n:], r.data["f_hat_hz"][-n:]
    return m, float(np.ptp(ph)), float(fh.mean() - f_hz)


def test_the_filter_passes_the_positive_sequence_and_nulls_the_negative():
    cfg = _psc()
    h = psc_filter(cfg)[0]
    w0 = cfg.omega_nom
    assert abs(h(w0) - 1.0) < 1e-12                 # unit gain, zero phase at +w0
    assert abs(h(-w0)) < 1e-12                      # the negative sequence at w0: nulled
    p = psc_constants(cfg)
    assert abs(p.p) < 1.0                           # stable
    assert 4e-3 < p.tau < 6e-3                      # about 1/a = 5 ms at 200 rad/s
    # the harmonics the grid code allows are attenuated, not amplified
    for k in (-5, 7, -11, 13):
        assert abs(h(k * w0)) < 0.5, k
    assert psc_constants(with_overrides(cfg, ls={"psc_rad_s": 0.0})) is None


@pytest.mark.parametrize("controller", ["float", "sil"])
@pytest.mark.parametrize("u_pct, ripple_max", [(2.0, 0.1), (10.0, 0.5)])
def test_unbalance_targets_at_nominal_frequency(controller, u_pct, ripple_max):
    m, ripple, f_err = _run(_psc(), 50.0, u_pct, controller)
    print(f"\n{controller} {u_pct} %: ripple {ripple:.4f} deg p-p, mean f error {f_err * 1e3:.3f} mHz, "
          f"state {m['final_state']}")
    assert m["final_state"] == "RUN" and not m["tripped"]
    assert ripple <= ripple_max and abs(f_err) <= 0.01


@pytest.mark.parametrize("f_hz", [47.5, 51.5])
def test_unbalance_at_the_envelopes_frequency_edges(f_hz):
    """Off the nominal frequency the null moves away from the negative sequence: what leaks
    (about a |w - w0| / (4 w0^2) of it) stays within the targets, and the gain and phase
    compensations keep the estimates right."""
    m, ripple, f_err = _run(_psc(), f_hz, 10.0, "sil")
    print(f"\n{f_hz} Hz, 10 %: ripple {ripple:.4f} deg p-p, mean f error {f_err * 1e3:.3f} mHz, "
          f"Vg error {m['final']['vg_err_pct']} %")
    assert m["final_state"] == "RUN"
    assert ripple <= 0.5 and abs(f_err) <= 0.01
    assert abs(m["final"]["vg_err_pct"]) < 0.1 and abs(m["final"]["phi_err_deg"]) < 0.1


@pytest.mark.parametrize("controller", ["float", "sil"])
def test_without_the_filter_two_percent_unbalance_starts_and_ripples(controller):
    """The paper's observer (psc_rad_s = 0): the 2w ripple on the phase error (about 1.3 deg
    p-p at 2 %) once kept SYNC from locking (its test was |e| < 1 deg); the lock is now the
    mean over a grid period, so it starts, and the ripple stays (the filter removes it)."""
    m, ripple, _ = _run(load_config(), 50.0, 2.0, controller)
    assert load_config().ls.psc_rad_s == 0.0
    assert m["final_state"] == "RUN" and not m["tripped"]
    assert ripple > 1.0


def test_the_frequency_estimate_does_not_lag_a_ramp_more_than_without_the_filter():
    """The filter's group delay (5 ms) would make f_hat lag a 2 Hz/s ramp by 10 mHz more;
    the lag compensation adds it back."""
    d = {"name": "ramp", "duration": 1.4, "p_ref": 600.0, "grid": {"frequency": 50.0, "amplitude": 310.2687},
         "event": [{"t": 0.5, "grid_frequency_ramp": 2.0, "duration": 0.9}]}
    errs = {}
    for a in (0.0, 200.0):
        cfg = _psc(a)
        errs[a] = compute_metrics(run_scenario(cfg, parse_scenario(d, "<ramp>"), "float"))["final"]["f_err_hz"]
    assert abs(errs[200.0]) <= abs(errs[0.0]) + 0.5e-3, errs
    assert abs(errs[200.0]) < 0.01


def test_with_the_filter_a_50pct_sag_rings_the_pcc_below_the_collapse_limit():
    """The trade that keeps the filter off by default (measured, float): a 50 % sag for
    100 ms on the weak grid rings the PCC voltage down to about 6 V with the filter (the
    collapse protection, 40 V, trips), to about 67 V without it (ridden through)."""
    from pll_codegen.battery import CASES, run_case
    case = next(c for c in CASES if c.name == "sag_50pct_100ms")
    off = run_case(load_config(), case, "adaptive_atan", "float")
    on = run_case(_psc(), case, "adaptive_atan", "float")
    assert not off["tripped"]
    assert on["tripped"] and on["faults"] == ["undervoltage"]
