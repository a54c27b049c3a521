"""The grid impedance identified on line (``[zg] estimate``, model.Controller._zg_step,
integer_step.zg_step): windows of least squares in RUN, the first on the current's ramp at the
entry into RUN, until one fits; the identified rg and Lg then correct the observer's estimate.
Targets (issue 17): with the plant's Lg and rg 30 % off the configured ones, the steady phase
bias below 1 deg within 1 s of operation and no loss of lock; every other outcome named."""
from __future__ import annotations

import random

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from host_sim.metrics import compute_metrics
from host_sim.runner import run_scenario
from pll_codegen import abi
from pll_codegen.config import ConfigError, load_config, with_overrides
from pll_codegen.fixed_model import FixedController
from pll_codegen.model import FLAG_ENABLE, ZG_MISFIT, ZG_OUT_OF_RANGE, State
from pll_codegen.quantise import params_for
from pll_codegen.scenario import parse_scenario

from .test_sil import _random_state


def _zg(**over):
    return with_overrides(load_config(), zg={"estimate": True, **over})


def _run(cfg, controller: str, scale: float = 1.0, p_ref: float = 600.0, events=(), duration: float = 1.0):
    d = {"name": "zg", "duration": duration, "p_ref": p_ref,
         "grid": {"frequency": 50.0, "amplitude": 310.2687},
         "plant": {"lg_scale": scale, "rg_scale": scale}, "event": list(events)}
    r = run_scenario(cfg, parse_scenario(d, "<zg>"), controller)
    return r, compute_metrics(r)


def _t_run(r, ts):
    k = np.nonzero(r.data["state"] == int(State.RUN))[0]
    assert len(k), "never reached RUN"
    return k[0], k[0] * ts


@pytest.mark.parametrize("controller", ["float", "sil"])
@pytest.mark.parametrize("scale", [1.3, 0.7])
def test_a_30pct_mismatch_is_identified_and_the_bias_falls_below_1deg_within_1s(controller, scale):
    cfg = _zg()
    ts = cfg.ts_s
    r, m = _run(cfg, controller, scale, duration=1.0)
    k_run, t_run = _t_run(r, ts)
    d = r.data
    tail = d["phi_err_deg"][-int(round(0.1 / ts)):]          # the last 100 ms: within 1 s of RUN
    print(f"\n{controller} x{scale}: RUN at {t_run:.3f} s, identified at {m['zg_identified_t_s']} s, "
          f"rg {m['zg_rg_ohm']} ohm (plant {cfg.plant.rg_ohm * scale:.3f}), Lg {m['zg_lg_h']} H "
          f"(plant {cfg.plant.lg_h * scale:.4f}), bias {tail.mean():+.3f} deg")
    assert m["zg_state"] == "identified"
    assert m["zg_identified_t_s"] - t_run < 1.0
    assert abs(tail.mean()) < 1.0
    assert abs(m["zg_rg_ohm"] / (cfg.plant.rg_ohm * scale) - 1.0) < 0.1
    assert abs(m["zg_lg_h"] / (cfg.plant.lg_h * scale) - 1.0) < 0.05
    # no loss of lock meanwhile: RUN from its entry to the end, the phase error bounded throughout
    assert (d["state"][k_run:] == int(State.RUN)).all()
    assert np.abs(d["phi_err_deg"][k_run:]).max() < 15.0
    assert not m["tripped"]


@pytest.mark.parametrize("f_hz, v_pu", [(47.5, 0.9), (51.5, 1.1), (47.5, 1.1), (51.5, 0.9)])
def test_the_envelopes_corners_identify_too(f_hz, v_pu):
    """The frame follows the grid's frequency (w_f), so the envelope's corners identify as the
    nominal grid does (measured bias -0.14 to -0.22 deg at +30 %)."""
    cfg = _zg()
    d = {"name": "zg_corner", "duration": 1.0, "p_ref": 600.0,
         "grid": {"frequency": f_hz, "amplitude": 310.2687 * v_pu}, "plant": {"lg_scale": 1.3, "rg_scale": 1.3}}
    m = compute_metrics(run_scenario(cfg, parse_scenario(d, "<zg corner>"), "sil"))
    assert m["zg_state"] == "identified" and m["final_state"] == "RUN"
    assert abs(m["final"]["phi_err_deg"]) < 0.5
    assert abs(m["zg_lg_h"] / (1.3 * cfg.plant.lg_h) - 1.0) < 0.01


def test_after_a_trip_and_a_reset_the_next_start_identifies_again():
    """A restart re-runs the identification from its own start (the values in use meanwhile: the
    last identified); measured -0.30 deg after the restart against -0.14 at the cold start."""
    cfg = _zg()
    r, m = _run(cfg, "sil", 1.3, duration=2.0, events=[{"t": 0.6, "vdc_v": 900.0}, {"t": 0.7, "vdc_v": 700.0},
                                                        {"t": 0.8, "reset": True}])
    assert m["faults"] == ["dc_overvoltage"] and m["final_state"] == "RUN"
    rg = r.data["rg_hat_ohm"]
    changes = np.nonzero(np.diff(rg) != 0)[0] * cfg.ts_s
    assert len(changes) == 2 and changes[0] < 0.6 < 0.8 < changes[1] < 1.3, changes
    assert m["zg_state"] == "identified" and abs(m["final"]["phi_err_deg"]) < 1.0


def test_without_identification_the_mismatch_biases_the_phase():
    """The reason for it: the configured values 30 % off bias the phase by about 6 deg."""
    r, m = _run(load_config(), "float", 1.3)
    assert m["zg_state"] == "configured" and m["zg_rg_ohm"] == load_config().plant.rg_ohm
    assert abs(m["final"]["phi_err_deg"]) > 5.0


def test_a_window_whose_current_changes_too_little_is_unexcited_and_the_configured_values_stay():
    """A constant operating point cannot tell the grid voltage from the impedance: a window
    whose current steps less than zg.min_step_a (here 3 A, more than the 600 W ramp's 1.3 A)
    does not identify (named, the configured values kept)."""
    cfg = _zg(min_step_a=3.0)
    r, m = _run(cfg, "float", 1.3, duration=0.8)
    assert m["zg_state"] == "unexcited"
    assert m["zg_rg_ohm"] == cfg.plant.rg_ohm and m["zg_lg_h"] == cfg.plant.lg_h
    assert m["final_state"] == "RUN"


def test_at_zero_power_the_enable_alone_excites_enough():
    """Measured: at p_ref = 0 the filter capacitor's current, which the converter takes over
    at the enable, steps enough to identify (rg, Lg within 1 %); at zero power the phase bias
    is nil anyway."""
    cfg = _zg()
    r, m = _run(cfg, "float", 1.3, p_ref=0.0, duration=0.8)
    assert m["zg_state"] == "identified"
    assert abs(m["zg_rg_ohm"] / (cfg.plant.rg_ohm * 1.3) - 1.0) < 0.02
    assert abs(m["zg_lg_h"] / (cfg.plant.lg_h * 1.3) - 1.0) < 0.01


def test_a_phase_jump_in_the_window_is_a_misfit_not_an_estimate():
    cfg = _zg()
    ts = cfg.ts_s
    r, m = _run(cfg, "float", 1.3, events=[{"t": 0.2, "grid_phase_jump": 20.0}], duration=1.0)
    k_run, t_run = _t_run(r, ts)
    assert t_run < 0.2 < t_run + cfg.zg.window_s        # the jump inside the first window
    z = r.data["zg_state"]
    assert (z == ZG_MISFIT).any()
    k_mis = np.nonzero(z == ZG_MISFIT)[0][0]
    # the misfit window's values were not used
    assert r.data["rg_hat_ohm"][k_mis] == cfg.plant.rg_ohm
    assert m["final_state"] == "RUN" and not m["tripped"]


def test_a_fit_beyond_max_ratio_is_out_of_range_and_not_used():
    cfg = _zg(max_ratio=1.1)
    r, m = _run(cfg, "float", 1.3, duration=0.8)
    z = r.data["zg_state"]
    assert (z == ZG_OUT_OF_RANGE).any()             # the first window's; the later ones are unexcited
    assert m["zg_state"] in ("out_of_range", "unexcited")
    assert m["zg_rg_ohm"] == cfg.plant.rg_ohm and m["zg_lg_h"] == cfg.plant.lg_h


def test_after_a_misfit_the_next_power_step_identifies():
    """The windows run on after a failed one: the next excitation (a power step) identifies."""
    cfg = _zg()
    r, m = _run(cfg, "float", 1.3, p_ref=300.0, duration=1.4,
                events=[{"t": 0.2, "grid_phase_jump": 20.0}, {"t": 0.9, "p_ref": 600.0}])
    z = r.data["zg_state"]
    assert (z == ZG_MISFIT).any()
    assert m["zg_state"] == "identified" and m["zg_identified_t_s"] > 0.9
    assert abs(m["final"]["phi_err_deg"]) < 1.0


def test_the_metrics_and_telemetry_report_the_estimate():
    cfg = _zg()
    r, m = _run(cfg, "sil", 1.3, duration=0.6)
    for key in ("zg_state", "zg_rg_ohm", "zg_lg_h", "zg_identified_t_s"):
        assert key in m
    names = [name for _, name, _ in abi.TELEMETRY]
    assert {"zg_state", "rg_hat", "lg_hat"} <= set(names)
    assert {"zg_state", "rg_hat_ohm", "lg_hat_h"} <= set(r.data)


@pytest.mark.parametrize("field, value, words", [
    ("window_s", 0.01, ">= 0.05"), ("band_hz", 500.0, "<= 100"), ("max_ratio", 1.0, "> 1"),
    ("max_misfit", 1.5, "< 1")])
def test_bad_settings_are_refused_by_name(field, value, words):
    with pytest.raises(ConfigError) as e:
        _zg(**{field: value})
    assert f"zg.{field}" in str(e.value) and words in str(e.value)


def test_identification_needs_an_adaptive_pll():
    with pytest.raises(ConfigError, match="zg.estimate.*adaptive"):
        with_overrides(load_config(), zg={"estimate": True}, pll={"kind": "srf", "bandwidth_hz": 20.0})


# --- the C equals the integer step -----------------------------------------------------------------

def _trajectory_codes(k: int, rng):
    """A grid and a current that steps at the enable: codes as a converter would see them."""
    ph = 2 * np.pi * 50 * k / 30e3
    amp_i = 300.0 if k > 3000 else 0.0
    out = []
    for amp, lag in ((amp_i, 0.4), (amp_i, 0.45), (900.0, 0.0)):
        out.append(tuple(int(np.clip(round(2048 + amp * np.sin(ph - lag - j * 2 * np.pi / 3) + rng.normal(0, 3)),
                                     0, 4095)) for j in range(3)))
    return out


def _lockstep(py, other, n: int, seed: int) -> None:
    """Both controllers on the same codes (the enable after 10 samples), their outputs compared
    at every step; windows must have run and been judged (zg_state beyond configured and
    identifying)."""
    rng = np.random.default_rng(seed)
    seen = set()
    for k in range(n):
        codes = _trajectory_codes(k, rng)
        flags = FLAG_ENABLE if k > 10 else 0
        a, b = py.step(*codes, flags), other.step(*codes, flags)
        assert (a.ccr, a.state, a.fault, a.telemetry) == (b.ccr, b.state, b.fault, b.telemetry), k
        seen.add(a.telemetry[11])
    assert seen - {0, 1}, seen


def test_c_step_equals_golden_model_through_a_window():
    from host_sim.sil import CStep
    cfg = _zg(window_s=0.05)
    py, c = FixedController(params_for(cfg)), CStep(cfg)
    c.reset()
    _lockstep(py, c, 9000, 3)
    assert py.state_tuple() == c.state_tuple()


def _field_slices():
    out, k = {}, 0
    for f in abi.STATE:
        out[f.name] = (k, f.n)
        k += f.n
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 32 - 1), codes=st.lists(st.integers(0, 4095), min_size=10, max_size=10))
def test_c_step_equals_golden_model_at_a_windows_end_from_random_sums(seed, codes):
    """The solve (elimination, Cramer, the judgements) from random sums, the extremes of int64
    among them."""
    from host_sim.sil import CStep
    cfg = _zg()
    c = _csteps.setdefault(cfg, CStep(cfg))
    py = FixedController(params_for(cfg))
    rng = random.Random(seed)
    state = list(_random_state(rng))
    sl = _field_slices()
    p = params_for(cfg)
    big = lambda: rng.choice([rng.randrange(-(1 << 63), 1 << 63), rng.randrange(-(1 << 40), 1 << 40),
                              rng.randrange(1 << 50), -(1 << 63), (1 << 63) - 1, 0])
    for name in ("zg_a", "zg_b", "zg_yy"):
        k, n = sl[name]
        state[k:k + n] = [big() for _ in range(n)]
    state[sl["zg_n"][0]] = p.k("ZG_N") - rng.randrange(1, 3)
    state[sl["in_run"][0]] = 1
    state = tuple(state)
    py.set_state_tuple(state)
    c.set_state_tuple(state)
    for _ in range(40):
        a = py.step(tuple(codes[0:3]), tuple(codes[3:6]), tuple(codes[6:9]), FLAG_ENABLE, codes[9])
        b = c.step(tuple(codes[0:3]), tuple(codes[3:6]), tuple(codes[6:9]), FLAG_ENABLE, codes[9])
        assert (a.ccr, a.state, a.fault, a.telemetry) == (b.ccr, b.state, b.fault, b.telemetry)
        assert py.state_tuple() == c.state_tuple()


_csteps: dict = {}


def test_the_firmware_equals_the_golden_model_through_a_window():
    """The ARM build under emulation (ISR level, the task in PendSV) against the golden model,
    step for step, through windows that are judged."""
    pytest.importorskip("unicorn")
    from host_sim.pil import PilStep
    cfg = _zg(window_s=0.05)
    pil, py = PilStep(cfg, "isr"), FixedController(params_for(cfg))
    _lockstep(py, pil, 7000, 4)
