"""The industry's PLLs as baselines (pll.kind = srf, ddsrf, dsogi; pll_codegen.detectors):
their PI designed from a stated bandwidth, refused when the stability check finds the loop
unstable in the weak grid (and that check agrees with simulation), the DDSRF's and the DSOGI's
positive sequences rejecting an unbalance where the SRF-PLL cannot start, and the same
integer step in the golden model, the generated C and the firmware under emulation."""
from __future__ import annotations

import cmath
import math
import random

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from host_sim.metrics import compute_metrics
from host_sim.runner import run_scenario
from pll_codegen.config import ConfigError, load_config, pi_from_bandwidth, pll_bandwidth_hz, with_overrides
from pll_codegen.detectors import detector_constants
from pll_codegen.fixed_model import FixedController
from pll_codegen.model import FLAG_ENABLE, State
from pll_codegen.quantise import params_for
from pll_codegen.scenario import parse_scenario
from pll_codegen.stability import check_gains, conventional_pll_radius, stable_bandwidth_hz

from .test_sil import _random_state

BASELINES = ("srf", "ddsrf", "dsogi")


def _cfg(kind: str, bw: float = 20.0):
    return with_overrides(load_config(), pll={"kind": kind, "bandwidth_hz": bw})


def _run(cfg, events, controller="float", duration=1.0, f_hz=50.0):
    d = {"name": "b", "duration": duration, "p_ref": 600.0, "grid": {"frequency": f_hz, "amplitude": 310.2687},
         "event": events}
    r = run_scenario(cfg, parse_scenario(d, "<baseline>"), controller)
    n = int(round(0.2 / cfg.ts_s))
    ph, fh = r.data["phi_err_deg"][-n:], r.data["f_hat_hz"][-n:]
    return compute_metrics(r), float(np.ptp(ph)), float(fh.mean() - f_hz)


# --- the PI from a bandwidth ------------------------------------------------------------------

@given(st.floats(1.0, 200.0), st.floats(0.3, 3.0))
def test_the_pi_has_the_stated_bandwidth(bw, zeta):
    kp, ki = pi_from_bandwidth(bw, zeta)
    assert kp == pytest.approx(2 * zeta * math.sqrt(ki))
    s = 2j * math.pi * bw
    h = (kp * s + ki) / (s * s + kp * s + ki)           # the loop's closed-loop response
    assert abs(h) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    assert pll_bandwidth_hz(kp, ki) == pytest.approx(bw, rel=1e-9)


def test_the_gains_follow_the_bandwidth_for_every_kind():
    base = load_config()
    assert base.pll_gains == (base.pll.kp, base.pll.ki)          # 0: kp, ki as given
    assert pll_bandwidth_hz(base.pll.kp, base.pll.ki) == pytest.approx(35.76, abs=0.01)   # the paper's
    for kind in ("adaptive_atan", "srf", "dsogi"):
        c = with_overrides(base, pll={"kind": kind, "bandwidth_hz": 21.0})
        assert c.pll_gains == pytest.approx(pi_from_bandwidth(21.0, 0.7071))
    p = params_for(_cfg("dsogi", 21.0))
    kp = pi_from_bandwidth(21.0, 0.7071)[0]
    assert p.consts["KP"].value == pytest.approx(kp * 2 * math.pi / 2 ** 32)


# --- the stability check: refusal, and agreement with simulation ----------------------------

def test_an_unstable_baseline_is_refused_with_its_limit():
    limit = stable_bandwidth_hz(_cfg("srf"))
    assert 25.0 < limit < 40.0
    with pytest.raises(ConfigError) as ei:
        check_gains(_cfg("srf", limit + 3.0))
    assert ei.value.field == "pll.bandwidth_hz" and f"stable up to pll.bandwidth_hz = {limit:.1f}" in str(ei.value)
    # without a bandwidth the paper's gains: unstable on the PCC voltage, named by pll.kp
    with pytest.raises(ConfigError) as ei:
        check_gains(with_overrides(load_config(), pll={"kind": "ddsrf"}))
    assert ei.value.field == "pll.kp" and "unstable on the PCC voltage" in str(ei.value)
    check_gains(_cfg("dsogi", 21.0))
    # the DSOGI's own conditions: the feed-forward (its SOGIs are tuned to u1) and a PWM rate
    # at which k w' Ts stays a Q32 factor
    with pytest.raises(ConfigError, match="pll.feedforward"):
        with_overrides(load_config(), pll={"kind": "dsogi", "bandwidth_hz": 20.0, "feedforward": False})
    with pytest.raises(ConfigError, match="converter.f_pwm_hz"):
        with_overrides(load_config(), pll={"kind": "dsogi", "bandwidth_hz": 20.0}, converter={"f_pwm_hz": 1500.0})
    # the paper's conventional PLL keeps its instability (the paper's subject): reported, not refused
    conv = with_overrides(load_config(), pll={"kind": "conventional_atan"})
    assert conventional_pll_radius(conv) > 1.0
    check_gains(conv)


@pytest.mark.parametrize("kind, stable_bw, unstable_bw", [("srf", 25.0, 38.0), ("ddsrf", 22.0, 36.0),
                                                         ("dsogi", 40.0, 50.0)])
def test_the_radius_predicts_the_simulated_loop(kind, stable_bw, unstable_bw):
    """Either side of the computed limit (about 32 Hz for SRF, 31 Hz for DDSRF, 45 Hz for DSOGI)
    the float model in closed loop with the weak grid settles after a 10 deg phase jump, or keeps
    ringing."""
    limit = stable_bandwidth_hz(_cfg(kind))
    assert stable_bw < limit < unstable_bw
    for bw, ok in ((stable_bw, True), (unstable_bw, False)):
        assert (conventional_pll_radius(_cfg(kind, bw)) < 1.0) == ok
        m, ripple, _ = _run(_cfg(kind, bw), [{"t": 0.5, "grid_phase_jump": 10.0}])
        print(f"\n{kind} {bw:g} Hz: ripple {ripple:.3f} deg p-p over the last 200 ms, {m['final_state']}")
        assert (ripple < 1.0) == ok, (kind, bw, ripple)


def test_the_cli_sets_a_bandwidth_and_scales_its_gains(capsys):
    from pll_codegen import cli
    assert cli.main(["stability", "--pll", "dsogi", "--pll-bandwidth", "20"]) == 0
    kp, ki = pi_from_bandwidth(20.0, 0.7071)
    out = capsys.readouterr().out
    assert f"kp = {kp:g}" in out and "dsogi PLL on the PCC voltage" in out and "(stable" in out
    assert cli.main(["stability", "--pll", "dsogi", "--pll-bandwidth", "20", "--pll-gain-scale", "0.5"]) == 0
    assert f"kp = {0.5 * kp:g}, ki = {0.5 * ki:g}" in capsys.readouterr().out
    assert cli.main(["stability", "--pll-bandwidth", "-3"]) == 2
    assert "--pll-bandwidth" in capsys.readouterr().err


def test_the_battery_bandwidth_leaves_every_baseline_a_margin():
    from pll_codegen.battery import BANDWIDTH_MARGIN, battery_bandwidth_hz
    cfg = load_config()
    b = battery_bandwidth_hz(cfg)
    for kind in BASELINES:
        assert stable_bandwidth_hz(_cfg(kind)) >= BANDWIDTH_MARGIN * b
    assert battery_bandwidth_hz(with_overrides(cfg, pll={"bandwidth_hz": 12.0})) == 12.0



# --- the detectors ------------------------------------------------------------------------------

def test_the_dsogi_passes_the_positive_sequence_and_nulls_the_negative():
    """The discrete SOGI pair at w' = w0 (pll_codegen.detectors): unit gain and zero phase for
    the positive sequence, the negative one below 1e-5."""
    cfg = load_config()
    det = detector_constants(cfg)
    ts, w0 = cfg.ts_s, cfg.omega_nom
    a, b = det.sogi_k * w0 * ts, w0 * ts

    def response(w):
        z = cmath.exp(1j * w * ts)
        d = a * (z - 1) / ((z - 1) * (z - 1 + a) + b * b * z)      # d_k / x_k
        q = b * z * d / (z - 1)                                     # q_k / x_k
        return det.g * (z * d + 1j * 0.5 * (q + z * q))             # g (d_k+1 + j (q_k + q_k+1) / 2)
    assert abs(response(w0) - 1.0) < 1e-5
    assert abs(response(-w0)) < 1e-5


# --- closed loop: unbalance -----------------------------------------------------------------------

@pytest.mark.parametrize("controller", ["float", "sil"])
@pytest.mark.parametrize("kind", ["ddsrf", "dsogi"])
def test_the_positive_sequence_baselines_reject_unbalance(kind, controller):
    m, ripple, f_err = _run(_cfg(kind, 21.0), [{"t": 1e-4, "unbalance_pct": 10.0}], controller)
    print(f"\n{kind} {controller} 10 %: ripple {ripple:.4f} deg p-p, f error {f_err * 1e3:.3f} mHz")
    assert m["final_state"] == "RUN" and not m["tripped"]
    assert ripple <= 0.5 and abs(f_err) <= 0.01


def test_the_srf_pll_starts_on_an_unbalanced_grid_and_passes_its_ripple():
    """The SRF-PLL sees the negative sequence as a 2 w ripple of its error (about 2 x 10 % rad
    at 10 %). SYNC's lock is the mean over a grid period, so it starts (before the lock was
    |e| within 1 deg, and it never did), and the ripple stays in its angle."""
    m, ripple, _ = _run(_cfg("srf", 21.0), [{"t": 1e-4, "unbalance_pct": 10.0}], duration=0.8)
    assert m["final_state"] == "RUN" and not m["tripped"] and ripple > 1.0


@pytest.mark.parametrize("kind", BASELINES)
def test_every_baseline_tracks_the_envelopes_frequency_edge(kind):
    """Off the nominal frequency a PLL on the PCC voltage locks on it (its own error e_phi at
    zero: a type-2 loop; the DSOGI tuned to its own frequency); the grid's angle behind it moves
    with the reactance w Lg (about 1 deg at 47.5 Hz), which only the adaptive PLL sees."""
    cfg = _cfg(kind, 21.0)
    for f in (47.5, 51.5):
        d = {"name": "b", "duration": 0.8, "p_ref": 600.0, "grid": {"frequency": f, "amplitude": 310.2687}}
        r = run_scenario(cfg, parse_scenario(d, "<edge>"), "sil")
        m = compute_metrics(r)
        n = int(round(0.1 / cfg.ts_s))
        e, fh = r.data["e_phi_deg"][-n:], r.data["f_hat_hz"][-n:]
        print(f"\n{kind} {f} Hz: e_phi {e.mean():.4f} deg, f error {(fh.mean() - f) * 1e3:.3f} mHz, "
              f"grid phase error {m['final']['phi_err_deg']} deg")
        assert m["final_state"] == "RUN" and abs(e.mean()) < 0.05 and abs(fh.mean() - f) < 0.005, (f, m)


# --- the same integer step in Python, C and the firmware ----------------------------------------

def _codes(k: int, rng, unbalance: float = 0.1) -> tuple:
    ph = 2 * math.pi * 50 * k / 30e3
    base = [2048 + 900 * math.sin(ph - j * 2 * math.pi / 3) + 900 * unbalance * math.sin(ph + j * 2 * math.pi / 3)
            for j in range(3)]
    return tuple(tuple(int(np.clip(round(b + rng.normal(0, 3)), 0, 4095)) for b in base) for _ in range(3))


def _lockstep(py, other, n: int, seed: int):
    """Both controllers on the same noisy, unbalanced codes (the enable after 10 samples), their
    outputs compared at every step; returns the golden model's last output."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        codes = _codes(k, rng)
        flags = FLAG_ENABLE if k > 10 else 0
        a, b = py.step(*codes, flags), other.step(*codes, flags)
        assert (a.ccr, a.state, a.fault, a.telemetry) == (b.ccr, b.state, b.fault, b.telemetry), k
    return a


@pytest.mark.parametrize("kind", BASELINES)
def test_c_step_equals_golden_model_on_an_unbalanced_trajectory(kind):
    from host_sim.sil import CStep
    cfg = _cfg(kind, 21.0)
    py, c = FixedController(params_for(cfg)), CStep(cfg)
    c.reset()
    a = _lockstep(py, c, 4000, 5)
    assert py.state_tuple() == c.state_tuple()
    assert a.state == State.RUN               # SYNC's lock is a mean over a grid period: the SRF-PLL locks too


@pytest.mark.parametrize("kind", ["ddsrf", "dsogi"])
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 32 - 1), codes=st.lists(st.integers(0, 4095), min_size=10, max_size=10))
def test_c_step_equals_golden_model_from_random_states(kind, seed, codes):
    from host_sim.sil import CStep
    cfg = _cfg(kind, 21.0)
    c = _cstep(cfg, CStep)
    py = FixedController(params_for(cfg))
    state = _random_state(random.Random(seed))
    py.set_state_tuple(state)
    c.set_state_tuple(state)
    for _ in range(3):
        a = py.step(tuple(codes[0:3]), tuple(codes[3:6]), tuple(codes[6:9]), FLAG_ENABLE, codes[9])
        b = c.step(tuple(codes[0:3]), tuple(codes[3:6]), tuple(codes[6:9]), FLAG_ENABLE, codes[9])
        assert (a.ccr, a.state, a.fault, a.telemetry) == (b.ccr, b.state, b.fault, b.telemetry)
        assert py.state_tuple() == c.state_tuple()
        codes = codes[1:] + codes[:1]


_CSTEPS: dict = {}


def _cstep(cfg, cls):
    if cfg not in _CSTEPS:
        _CSTEPS[cfg] = cls(cfg)
    return _CSTEPS[cfg]


@pytest.mark.parametrize("kind", ["ddsrf", "dsogi"])
def test_the_firmware_equals_the_golden_model(kind):
    """The ARM build under emulation (ISR level) against the golden model, step for step, to
    RUN on an unbalanced grid."""
    pytest.importorskip("unicorn")
    from host_sim.pil import PilStep
    cfg = _cfg(kind, 21.0)
    pil, py = PilStep(cfg, "isr"), FixedController(params_for(cfg))
    a = _lockstep(py, pil, 2400, 7)
    assert a.state in (State.SYNC, State.RUN)


def test_the_bench_measures_the_isr_of_a_kind(monkeypatch):
    """bench's isr_by_kind (kind_costs): the kind's firmware built, its ISR run in PIL over
    pil_limit and bounded statically; here the DSOGI alone."""
    pytest.importorskip("unicorn")
    from pll_codegen import bench
    from pll_codegen.stability import common_bandwidth_hz
    cfg = load_config()
    monkeypatch.setattr(bench, "KIND_COSTS", ("dsogi",))
    row = bench.kind_costs(cfg)["dsogi"]
    assert row["bandwidth_hz"] == common_bandwidth_hz(cfg)
    assert 0 < row["isr_instructions_mean"] < row["isr_instructions_max"] <= row["isr_instructions_bound"]
    assert row["isr_instructions_bound"] <= cfg.budget.isr_instructions_bound_max
    assert not row["tripped"] and row["observer_instructions_max"] is None and row["flash_bytes"] > 0
