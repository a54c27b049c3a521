"""The observer task: the observer and the least squares every ``ls.decimation`` periods,
below the control interrupt, their result used from the next due period on.

What is checked here: the schedule (a request every N periods while the observer runs,
the result held between), the hand-off (a result is taken only in the next due period, a
restart drops the one in flight), the overrun (CTRL_IN_OBS_LATE in a due period trips,
elsewhere it does nothing) in the float model, the golden model and the C, the sampled
PLL loop's radius with the hold, and closed-loop runs at other decimations.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pll_codegen import abi
from pll_codegen.config import load_config, with_overrides
from pll_codegen.fixed_model import FixedController
from pll_codegen.model import FLAG_ENABLE, FLAG_OBS_LATE, FloatController, State
from pll_codegen.quantise import FixedParams, params_for
from pll_codegen.stability import pll_loop_radius

OVERRUN = abi.FAULT_BITS["observer_overrun"]


def _codes(k: int, amp: float = 900.0) -> tuple:
    """ADC codes at sample k of 30 kHz: no current (zero codes), a balanced 50 Hz PCC voltage."""
    ph = 2 * math.pi * 50 * k / 30e3
    v = tuple(int(round(2048 + amp * math.sin(ph - j * 2 * math.pi / 3))) for j in range(3))
    return (2048,) * 3, (2048,) * 3, v


@pytest.fixture(scope="module")
def params():
    return params_for(load_config())


def _to_sync(ctl) -> int:
    """Step an integer controller from a cold start with the enable until it is in SYNC;
    the number of steps taken."""
    ctl.reset()
    ctl.step(*_codes(0), 0)                       # the enable seen released (armed)
    for k in range(1, 20000):
        if ctl.step(*_codes(k), FLAG_ENABLE).state == State.SYNC:
            return k + 1
    raise AssertionError("never reached SYNC")


def test_requests_every_n_periods_and_the_result_is_held(params):
    """In SYNC and RUN the step asks for the task every N-th period (out.observe) and its
    estimates change only in the due periods."""
    ctl = FixedController(params)
    k0 = _to_sync(ctl)
    n = params.k("OBS_N")
    assert n == load_config().ls.decimation == 2
    asked, tel = [], []
    for k in range(k0, k0 + 60):
        out = ctl.step(*_codes(k), FLAG_ENABLE)
        asked.append(ctl._out.observe)
        tel.append(out.telemetry[:3])
    due = [j for j, a in enumerate(asked) if a]
    assert len(due) == 30 and all(b - a == n for a, b in zip(due, due[1:]))
    for j in range(1, 60):
        if j not in due:
            assert tel[j] == tel[j - 1], j       # held between due periods
    assert len({t for t in tel}) > 10             # and they do change


@pytest.mark.parametrize("impl", ["fixed", "sil"])
def test_a_late_task_trips_in_a_due_period_only(params, impl, cfg):
    if impl == "fixed":
        ctl = FixedController(params)
    else:
        from host_sim.sil import CStep
        ctl = CStep(cfg)
    k0 = _to_sync(ctl)
    # find the phase: the next due period is where observe goes to 1
    k = k0
    while True:
        ctl.step(*_codes(k), FLAG_ENABLE)
        k += 1
        obs = ctl._out.observe if impl == "fixed" else ctl.out.observe
        if obs:
            break
    # a non-due period: the flag does nothing
    out = ctl.step(*_codes(k), FLAG_ENABLE | FLAG_OBS_LATE)
    assert out.fault == 0 and out.state == State.SYNC
    # the due one: the task still owns the request -> FAULT observer_overrun, no new request
    out = ctl.step(*_codes(k + 1), FLAG_ENABLE | FLAG_OBS_LATE)
    assert out.fault & OVERRUN and out.state == State.FAULT
    assert (ctl._out.observe if impl == "fixed" else ctl.out.observe) == 0
    assert abi.FAULT_NAMES[OVERRUN] == "observer_overrun"


def test_the_float_model_trips_on_a_late_task_too(cfg):
    fc = FloatController(cfg)
    ph = lambda k: [310.0 * math.cos(2 * math.pi * 50 * k / 30e3 - j * 2 * math.pi / 3) for j in range(3)]
    fc.step((0.0,) * 3, (0.0,) * 3, ph(0), 0)
    k = 1
    while fc.state != State.SYNC:
        fc.step((0.0,) * 3, (0.0,) * 3, ph(k), FLAG_ENABLE)
        k += 1
    while fc.obs_phase != 0:
        fc.step((0.0,) * 3, (0.0,) * 3, ph(k), FLAG_ENABLE)
        k += 1
    out = fc.step((0.0,) * 3, (0.0,) * 3, ph(k), FLAG_ENABLE | FLAG_OBS_LATE)
    assert out.fault & OVERRUN and out.state == State.FAULT


def test_a_restart_drops_the_result_in_flight(params):
    """reset_observer (a SYNC restart, a stop) makes the next request a restart and drops
    the result of the request before it: the estimates go back to their defaults."""
    ctl = FixedController(params)
    k0 = _to_sync(ctl)
    for k in range(k0, k0 + 300):
        ctl.step(*_codes(k), FLAG_ENABLE)
    s = ctl.s
    assert s.obs_pending == 1 and s.obs_hold[2] != 0
    ctl.reset_observer()
    assert (s.obs_pending, s.obs_restart) == (0, 1)
    assert s.obs_hold == [0, params.k("F_NOM_Q16"), 0]
    # the next due period: a restart request, the old result not taken
    res_before = list(s.res)
    while not ctl._out.observe:
        ctl.step(*_codes(k0 + 300), FLAG_ENABLE)
    assert s.in_restart == 1 and s.obs_restart == 0
    assert s.obs_hold == [0, params.k("F_NOM_Q16"), 0] and s.res != res_before


def test_pll_radius_with_the_hold():
    """The sampled PLL loop with the observer's hold: stable at the defaults for every
    allowed decimation, its radius growing with N; gains that the immediate loop takes
    but the held one does not are refused by the configuration check."""
    base = load_config()
    radii = [pll_loop_radius(with_overrides(base, ls={"decimation": n})) for n in range(1, 9)]
    assert all(r < 1.0 for r in radii)
    assert all(b >= a for a, b in zip(radii, radii[1:]))
    # an aggressive Kp: the N-period hold and delay destabilise it first
    kp, ki = 9000.0, 5e5
    assert pll_loop_radius(with_overrides(base, pll={"kind": "conventional_atan"}), kp, ki) < 1.0
    held = with_overrides(base, ls={"decimation": 8})
    assert pll_loop_radius(held, kp, ki) > 1.0


def test_pll_radius_matches_a_simulation_of_the_held_loop():
    """The monodromy radius against the decay of the linear loop simulated step by step
    (phi, xc, the error in use, the error of the last request)."""
    cfg = with_overrides(load_config(), ls={"decimation": 3})
    kp, ki, ts = 2000.0, 2e5, cfg.ts_s
    rho = pll_loop_radius(cfg, kp, ki)
    phi, xc, h, q = 1.0, 0.0, 0.0, 0.0
    norms = []
    for k in range(30000):
        if k % 3 == 0:
            h, q = q, -phi
        xc += ts * h
        phi += ts * (kp * h + ki * xc)
        norms.append(math.sqrt(phi * phi + (xc / 100) ** 2 + h * h + q * q))
    # the slowest mode's decay per period over the last two thirds
    est = (norms[-1] / norms[10000]) ** (1.0 / 20000)
    assert est == pytest.approx(rho, abs=2e-4)


@pytest.mark.parametrize("n", [1, 4])
def test_other_decimations_lock_and_track(n):
    """The float model at N = 1 and 4 on the paper's power step: it locks, settles and
    ends where N = 2 ends."""
    from host_sim.metrics import compute_metrics
    from host_sim.runner import run_scenario
    from pll_codegen.scenario import load_scenario
    cfg = with_overrides(load_config(), ls={"decimation": n})
    scn = dataclasses.replace(load_scenario("paper_p_step"), duration=1.3)
    m = compute_metrics(run_scenario(cfg, scn, "float"))
    assert not m["tripped"] and m["final_state"] == "RUN"
    start, ev = m["events"][0], m["events"][1]
    assert start["phase_settle_s"] < 0.3 and ev["phase_settle_s"] < 0.2 and ev["current_settle_s"] < 0.2
    assert abs(m["final"]["phi_err_deg"]) < 0.05 and abs(m["final"]["f_hat_hz"] - 50.0) < 0.005


def test_golden_model_at_decimation_3_locks():
    """The integer step at N = 3 (the default's formats; its right-hand side is 1.5 x
    larger, within the format's factor of 2) runs the SYNC lock on clean codes."""
    base = load_config()
    cfg = with_overrides(base, ls={"decimation": 3})
    p = FixedParams(cfg, params_for(base).formats)
    assert p.k("OBS_N") == 3
    ctl = FixedController(p)
    k0 = _to_sync(ctl)
    due = []
    for k in range(k0, k0 + 9000):
        ctl.step(*_codes(k), FLAG_ENABLE)
        due.append(ctl._out.observe)
        if ctl.state == State.RUN:
            break
    assert ctl.state == State.RUN, "did not lock in 0.3 s"
    idx = np.nonzero(due)[0]
    assert np.all(np.diff(idx) == 3)


def test_the_firmware_runs_the_task_in_pendsv(cfg, params):
    """ISR level: the firmware sets PendSV's priority below the control interrupt, pends it
    in the due periods, and the task's result is the golden model's, step for step."""
    pytest.importorskip("unicorn")
    from host_sim.pil import PilStep
    from host_sim.pil.regs import SCB_ICSR
    pil = PilStep(cfg, "isr")
    shpr3 = pil.regs.v.get(SCB_ICSR + 0x1C, 0)                # SCB_SHPR3 = 0xE000ED20
    assert (shpr3 >> 16) & 0xFF == 0x80
    ctl = FixedController(params)
    ctl.step(*_codes(0), 0)
    pil.step(*_codes(0), 0)
    for k in range(1, 1500):
        a = ctl.step(*_codes(k), FLAG_ENABLE)
        b = pil.step(*_codes(k), FLAG_ENABLE)
        assert (a.state, a.fault, a.telemetry[:3]) == (b.state, b.fault, b.telemetry[:3]), k
    assert a.state == State.SYNC
    c = pil.cost_summary()
    assert c["observer_runs"] > 300 and c["observer_deadline_met"]
    tel = pil.firmware_telemetry()
    assert 0 < tel["obs_cycles_max"] < 5600 and tel["isr_overruns"] == 0


def test_any_stored_phase_is_a_phase(params):
    """A corrupted obs_phase (negative, or beyond N) is past the end: the next period is
    due, so the observer cannot fall silent with its last estimates held."""
    ctl = FixedController(params)
    k0 = _to_sync(ctl)
    for bad in (-(1 << 31), -1, 7, (1 << 31) - 1):
        ctl.s.obs_phase = bad
        asked = []
        for k in range(k0, k0 + 3):
            ctl.step(*_codes(k), FLAG_ENABLE)
            asked.append(ctl._out.observe)
        k0 += 3
        assert asked[1] == 1, (bad, asked)
