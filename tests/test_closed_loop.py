"""The paper's scenarios in closed loop with the float64 reference (requirement R2, docs/design.md)."""
import numpy as np
import pytest

from pll_codegen.model import State

from .conftest import cached_run

PAPER = ["paper_p_step", "paper_f_step", "paper_vg_step"]


@pytest.mark.parametrize("scenario", PAPER)
def test_adaptive_pll_meets_the_papers_claim(scenario):
    res, m = cached_run(scenario)
    assert not m["tripped"]
    start, *events = m["events"]
    assert start["phase_settle_s"] is not None and start["phase_settle_s"] < 0.3
    assert start["current_settle_s"] is not None and start["current_settle_s"] < 0.3
    for ev in events:
        assert ev["phase_settle_s"] is not None and ev["phase_settle_s"] < 0.2, ev
        assert ev["current_settle_s"] is not None and ev["current_settle_s"] < 0.2, ev
    f = m["final"]
    assert abs(f["f_hat_hz"] - f["f_true_hz"]) < 0.02
    assert abs(f["vg_hat_v"] / f["vg_true_v"] - 1.0) < 0.005
    assert abs(f["phi_err_deg"]) < 1.0 and f["i_err_pct"] < 5.0


def test_start_up_sequence(cfg):
    res, m = cached_run("paper_vg_step")
    st = res.data["state"]
    en = res.data["enable"]
    # INIT -> SYNC -> RUN, never back; outputs off until RUN
    changes = [int(st[0])] + [int(s) for a, s in zip(st[:-1], st[1:]) if a != s]
    assert changes == [State.INIT, State.SYNC, State.RUN]
    first_run = int(np.argmax(st == State.RUN))
    assert not en[:first_run].any() and en[first_run:].all()
    # the current reference ramps after enable
    idr = res.data["id_ref_a"][first_run:first_run + int(cfg.startup.ramp_s / cfg.ts_s) + 5]
    assert np.all(np.diff(idr) >= -1e-12) and idr[0] < 0.1 * idr[-1]


def test_compare_values_stay_in_range(cfg):
    res, _ = cached_run("paper_p_step")
    arr = round(cfg.board.sysclk_hz / (2 * cfg.converter.f_pwm_hz))
    for c in ("ccr1", "ccr2", "ccr3"):
        assert res.data[c].min() >= 0 and res.data[c].max() <= arr


def test_conventional_pll_does_not_hold_lock_after_the_amplitude_step():
    # the paper's comparison (docs/design.md, "Where the paper is silent or inconsistent",
    # conventional PLL): same gains as the adaptive PLL. In this weak grid
    # it is already unstable at nominal (see test_stability), so it oscillates
    # before the step too; after the step it loses lock or trips.
    res, m = cached_run("paper_vg_step", "conventional_atan")
    step = m["events"][1]
    k = res.event_samples[0]
    after = np.abs(res.data["phi_err_deg"][k:])
    lost = m["tripped"] or step["phase_settle_s"] is None or after.max() > 10.0
    assert lost
    # before the step: not settled within 1 deg either (sustained oscillation)
    before = np.abs(res.data["phi_err_deg"][int(0.5 / res.cfg.ts_s):k])
    assert before.max() > 1.0


@pytest.mark.slow
def test_conventional_pll_at_055_gains_is_stable_before_and_loses_lock_after():
    res, m = cached_run("paper_vg_step", "conventional_atan", gain_scale=0.55)
    k = res.event_samples[0]
    before = np.abs(res.data["phi_err_deg"][int(1.0 / res.cfg.ts_s):k])
    assert before.max() < 1.0
    after = np.abs(res.data["phi_err_deg"][k + int(0.5 / res.cfg.ts_s):])
    assert m["tripped"] or after.max() > 2.0


# --- issue 14: the operator enable, the MCU reboot, the DC link (float controller, short runs) ---

import functools
import json

from pll_codegen.config import load_config
from pll_codegen.model import FloatController
from pll_codegen.scenario import parse_scenario

from host_sim.closed_loop import run_closed_loop

_BASE = {"name": "t", "duration": 0.4, "p_ref": 600.0, "grid": {"frequency": 50.0, "amplitude": 310.2687}}


def _run(*events, **kw):
    """A short float run of ``_BASE`` with ``events`` and the fields ``kw``; returns
    (result, the vdc_v each step was given)."""
    return _run_json(json.dumps({**kw, "event": list(events)}, sort_keys=True))


@functools.lru_cache(maxsize=None)
def _run_json(spec: str):
    cfg = load_config()
    scn = parse_scenario({**_BASE, **json.loads(spec)})
    ctrl = FloatController(cfg, scn.p_ref)
    seen = []
    step = ctrl.step

    def rec(i_abc, ig_abc, v_abc, flags, vdc_v):      # the loop passes all five, positionally
        seen.append(vdc_v)
        return step(i_abc, ig_abc, v_abc, flags, vdc_v)
    ctrl.step = rec
    res = run_closed_loop(cfg, scn, ctrl)
    return res, np.array(seen[1:])                     # [0]: the power-up period before t = 0


def _ev(t, **kw):
    return {"t": t, **kw}


def _changes(x):
    return [int(x[0])] + [int(b) for a, b in zip(x[:-1], x[1:]) if a != b]


def _k(res, t):
    return int(round(t / res.cfg.ts_s))


def test_enable_t_waits_in_ready_with_the_outputs_off(cfg):
    res, _ = _run(enable_t=0.05, duration=0.3)
    d = res.data
    k = _k(res, 0.05)
    assert _changes(d["state"]) == [State.READY, State.INIT, State.SYNC, State.RUN]
    assert np.all(d["state"][:k] == State.READY) and d["state"][k] == State.INIT
    assert not d["enable"][:k].any() and np.all(d["i_phase_peak_a"][:k] == 0.0)
    assert not d["enabled"][:k].any() and d["enabled"][k:].all()
    assert d["state"][-1] == State.RUN
    # the default keeps today's meaning: enabled from the start
    res0, _ = _run(duration=0.3)
    assert res0.data["enabled"].all() and res0.data["state"][0] == State.INIT


def test_disable_in_run_ramps_the_current_down_then_ready(cfg):
    res, _ = _run(_ev(0.25, disable=True))
    d = res.data
    k = _k(res, 0.25)
    assert d["state"][k - 1] == State.RUN and d["state"][k] == State.STOP
    assert _changes(d["state"][k - 1:]) == [State.RUN, State.STOP, State.READY]
    stop = np.nonzero(d["state"] == State.STOP)[0]
    assert len(stop) > 10                               # a ramp, not a cut
    i_ref = np.hypot(d["id_ref_a"][stop], d["iq_ref_a"][stop])
    assert np.all(np.diff(i_ref) <= 1e-12) and i_ref[-1] < 0.05 * i_ref[0]
    assert d["enable"][stop].all()                     # modulating while it ramps
    ready = stop[-1] + 1
    assert not d["enable"][ready:].any() and d["state"][-1] == State.READY
    assert np.all(d["i_phase_peak_a"][ready + 2:] == 0.0)
    assert d["i_phase_peak_a"][stop[-1]] < 0.1 * d["i_phase_peak_a"][k - 1]


def test_a_trip_survives_an_mcu_reset_until_ack(cfg):
    res, _ = _run(_ev(0.2, pcc_short_ohm=1.0, duration=0.02), _ev(0.28, mcu_reset=True), _ev(0.32, ack=True),
                  _ev(0.36, mcu_reset=True))
    d, st = res.data, res.data["state"]
    k_trip = int(np.argmax(st == State.FAULT))
    assert 0.2 <= d["t_s"][k_trip] < 0.22
    word = int(d["fault"][k_trip])
    assert word
    k_boot, k_ack, k_boot2 = _k(res, 0.28), _k(res, 0.32), _k(res, 0.36)
    # the reboot latches the recorded fault: FAULT (not READY) until the acknowledge
    assert np.all(st[k_trip:k_ack] == State.FAULT) and not d["enable"][k_trip:k_ack].any()
    assert int(d["fault"][k_boot]) == word
    # the acknowledge (an `ack`: the enable held) goes to READY and starts nothing
    assert np.all(st[k_ack:k_boot2] == State.READY) and not d["enable"][k_ack:].any()
    # the acknowledge cleared the record: the second reboot comes up READY, and with the
    # enable held all along it stays there (no start without an enable seen released)
    assert np.all(st[k_boot2:] == State.READY) and int(d["fault"][-1]) == 0


def test_mcu_reset_in_run_stops_the_outputs_at_once(cfg):
    res, _ = _run(_ev(0.25, mcu_reset=True))
    d = res.data
    k = _k(res, 0.25)
    # nothing recorded: a cold start, READY; the enable held through the reboot starts nothing
    assert d["state"][k - 1] == State.RUN and d["state"][k] == State.READY
    assert not np.isin(d["state"][k:], [State.INIT, State.SYNC, State.RUN, State.STOP]).any()
    assert int(d["fault"][k]) == 0
    assert not d["enable"][k:k + 100].any()
    assert d["i_phase_peak_a"][k + 1] == 0.0          # the PWM stopped with the reboot
    # (the hard stop of 1.3 A leaves the grid current of Lg = 0.28 H to ring the filter's C:
    # the PCC overvoltage then trips in READY, a consequence, not the reboot's doing)


def test_a_dc_source_step_shows_in_the_vdc_column(cfg):
    res, seen = _run(_ev(0.25, vdc_v=650.0))
    d = res.data
    k = _k(res, 0.25)
    v = d["vdc_v"]
    p = cfg.plant
    # loaded by the bridge (about 600 W): E - R_s P / Vdc
    assert 699.0 < v[k - 1] < 700.0 and 649.0 < v[-1] < 650.0
    tau = p.dc_source_ohm * p.dc_link_f
    n_tau = int(round(tau / cfg.ts_s))
    frac = (v[k + n_tau] - v[-1]) / (v[k] - v[-1])
    assert frac == pytest.approx(np.exp(-1.0), abs=0.05)
    # the controller is given the plant's Vdc, positionally
    assert np.array_equal(seen, v)


def test_a_vdc_sensor_fault_reaches_the_controller_not_the_plant(cfg):
    res, seen = _run(_ev(0.2, sensor_offset={"channel": "vdc", "value": -30.0}, duration=0.05),
                     _ev(0.3, sensor_stuck="vdc"))
    v = res.data["vdc_v"]
    k0, k1, k2 = _k(res, 0.2), _k(res, 0.25), _k(res, 0.3)
    assert np.allclose(seen[k0:k1], v[k0:k1] - 30.0) and np.array_equal(seen[:k0], v[:k0])
    assert np.array_equal(seen[k1:k2], v[k1:k2])
    # stuck: frozen at the reading before the fault, not at 0
    assert np.all(seen[k2:] == seen[k2 - 1]) and seen[k2] > 690.0


def test_dc_sag_trips_and_the_record_survives_a_reboot_in_sil(cfg):
    # the C controller through the integer adapter: the DC source sags below protection.vdc_min_v,
    # the trip is recorded, the reboot latches it again, the acknowledge (source back) clears it
    from host_sim.runner import run_scenario
    from pll_codegen.model import FAULT_NAMES
    bit = next(b for b, name in FAULT_NAMES.items() if name == "dc_undervoltage")
    assert 500.0 < cfg.protection.vdc_min_v
    scn = parse_scenario({**_BASE, "event": [_ev(0.2, vdc_v=500.0), _ev(0.25, vdc_v=700.0),
                                             _ev(0.27, mcu_reset=True), _ev(0.3, ack=True)]})
    res = run_scenario(cfg, scn, "sil")
    d, st = res.data, res.data["state"]
    k_trip = int(np.argmax(st == State.FAULT))
    assert 0.2 < d["t_s"][k_trip] < 0.21 and int(d["fault"][k_trip]) & bit
    assert np.all(st[k_trip:_k(res, 0.3)] == State.FAULT)
    assert int(d["fault"][_k(res, 0.27)]) & bit            # latched from the record at the boot
    assert not (st[_k(res, 0.3):] == State.FAULT).any()
    assert d["vdc_v"][_k(res, 0.2) + 50] < 510.0 and d["vdc_v"][-1] > 699.0
