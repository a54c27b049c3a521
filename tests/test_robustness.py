"""Requirement R6 (docs/design.md, "Requirements"): disturbances, faults, sensor errors, protection
and its state machine."""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from host_sim.plant import SUBSTEPS, Plant
from host_sim.closed_loop import MeasurementFaults
from host_sim.runner import run_scenario
from pll_codegen import cli
from pll_codegen.battery import CASES, RELOCK_TOL_DEG, battery_markdown, run_case
from pll_codegen.config import ConfigError, load_config, with_overrides
from pll_codegen.frames import park
from pll_codegen.model import FAULT_BREAK, FAULT_LOST_LOCK, FAULT_OVERCURRENT, State
from pll_codegen.scenario import parse_scenario

BASE = {"name": "t", "duration": 1.0, "p_ref": 600.0, "grid": {"frequency": 50.0, "amplitude": 310.2687}}


def scenario(events, **kw):
    return parse_scenario({**BASE, **kw, "event": events})


@functools.lru_cache(maxsize=None)
def battery(name: str, kind: str = "adaptive_atan"):
    case = next(c for c in CASES if c.name == name)
    return run_case(load_config(), case, kind, "sil")


# --- scenario schema -----------------------------------------------------------------------

@pytest.mark.parametrize("event, field", [
    ({"t": 0.5, "grid_sag_pct": 50.0}, "event[0].duration"),
    ({"t": 0.5, "grid_phase_jump": 5.0, "duration": 0.1}, "event[0].duration"),
    ({"t": 0.5, "harmonics": [[3, 5.0]]}, "event[0].harmonics[0].order"),
    ({"t": 0.5, "harmonics": [[5, 80.0]]}, "event[0].harmonics[0].pct"),
    ({"t": 0.5, "sensor_offset": {"channel": "vd", "value": 1.0}}, "event[0].sensor_offset.channel"),
    ({"t": 0.5, "sensor_offset": {"channel": "va"}}, "event[0].sensor_offset"),
    ({"t": 0.5, "sensor_stuck": "xx"}, "event[0].sensor_stuck"),
    ({"t": 0.5, "reset": 1}, "event[0].reset"),
    ({"t": 0.5, "pcc_short_ohm": 0.0}, "event[0].pcc_short_ohm"),
    ({"t": 0.5, "unbalance_pct": 70.0}, "event[0].unbalance_pct"),
])
def test_bad_events_name_the_field(event, field):
    with pytest.raises(ConfigError) as ei:
        scenario([event])
    assert ei.value.field == field


def test_plant_table_validated():
    with pytest.raises(ConfigError) as ei:
        parse_scenario({**BASE, "plant": {"lg_scale": 50.0}})
    assert ei.value.field == "plant.lg_scale"
    assert parse_scenario({**BASE, "plant": {"lg_scale": 1.3, "rg_scale": 0.7}}).lg_scale == 1.3


# --- plant ---------------------------------------------------------------------------------

def _grid_dq_spectrum(pl, n, w):
    """Grid voltage (sum of components) in a frame turning at w: its dq samples."""
    out = []
    for k in range(n):
        vg = sum(complex(pl.x[6 + 2 * j], pl.x[7 + 2 * j]) for j in range(pl.n_grid))
        out.append(park(vg.real, vg.imag, w * k * pl.ts + math.pi / 2))
        pl.advance(None)
    return np.array(out)


def test_unbalance_and_harmonics_are_what_was_asked(cfg):
    pl = Plant(cfg.plant, cfg.ts_s, 50.0, 300.0)
    pl.set_distortion(unbalance_pct=10.0, harmonics=[(5, 4.0), (7, 3.0)])
    assert sorted(k for k, _ in pl.extra) == [-5, -1, 7]
    dq = _grid_dq_spectrum(pl, 600, 2 * math.pi * 50.0)
    d = dq[:, 0] + 1j * dq[:, 1]
    spec = np.abs(np.fft.fft(d)) / len(d)
    # in the positive-sequence frame (a reflection: signs of the rates flip): DC = fundamental,
    # 2 w = negative sequence, 6 w = the 5th (negative) and the 7th (positive) harmonic
    assert spec[0] == pytest.approx(300.0, rel=1e-6)
    assert spec[2] + spec[-2] == pytest.approx(30.0, rel=1e-6)
    assert spec[6] + spec[-6] == pytest.approx(21.0, rel=1e-6)


def test_hardware_trip_limits_the_current(cfg):
    pl = Plant(cfg.plant, cfg.ts_s, 50.0, cfg.grid.vg_v)
    pl.set_short(0.5)
    tripped = False
    for _ in range(20):
        tripped = pl.advance((350.0, -175.0, -175.0), hw_limit=2.0)
        if tripped:
            break
    assert tripped
    # sub-steps of Ts/16: the current can pass the limit by at most one sub-step's rise
    rise = 700.0 / cfg.plant.l_h * cfg.ts_s / SUBSTEPS
    assert 2.0 < pl.i_peak < 2.0 + rise


def test_measurement_faults(cfg):
    m = MeasurementFaults(cfg, seed=1)
    assert not m.active
    m.offset[6] = 1.0
    m.gain[0] = 1.1
    i, g, v = m.apply((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (100.0, 0.0, 0.0))
    assert i[0] == pytest.approx(1.1) and v[0] == pytest.approx(101.0)
    m.apply((1.0, 0.5, 0.0), (0, 0, 0), (0, 0, 0))
    m.stuck[1] = None                     # freezes at the last reading before the fault
    i, _, _ = m.apply((1.0, 0.9, 0.0), (0, 0, 0), (0, 0, 0))
    assert i[1] == pytest.approx(0.5)
    m.saturate.add(7)
    _, _, v = m.apply((0, 0, 0), (0, 0, 0), (0, 0, 0))
    assert v[1] == m.rail[7]


# --- the battery's claims (adaptive PLL, fixed point, SIL) ------------------------------------

@pytest.mark.parametrize("name", ["phase_jump_p40", "phase_jump_m40", "sag_50pct_100ms", "harmonics_5_7",
                                  "ramp_p2Hz_s", "ramp_m2Hz_s", "offset_1V_va_calibrated", "adc_noise_2lsb"])
def test_adaptive_pll_holds_or_regains_lock(name):
    r = battery(name)
    assert not r["tripped"], r
    assert r["relock_s"] is not None and r["relock_s"] < 0.2, r
    assert r["ripple_pp_deg"] < RELOCK_TOL_DEG


def test_unbalance_ripple_is_reported():
    # 10 % negative sequence: a 100 Hz ripple of the phase error that the
    # observer, which assumes a balanced grid, passes on (see the README)
    r = battery("unbalance_10pct")
    assert not r["tripped"]
    assert 2.0 < r["ripple_pp_deg"] < 10.0


@pytest.mark.parametrize("name, sign", [("mismatch_p30pct", 1), ("mismatch_m30pct", -1)])
def test_parameter_mismatch_bias(name, sign):
    # the observer uses the configured Lg and rg: a 30 % error biases the angle
    r = battery(name)
    assert not r["tripped"] and r["ripple_pp_deg"] < 0.1
    assert 3.0 < sign * r["phi_err_deg"] < 10.0


def test_voltage_offset_is_rejected_by_the_dc_stage_not_by_the_calibration():
    cal = battery("offset_1V_va_calibrated")
    uncal = battery("offset_1V_va_uncalibrated")
    raw = battery("offset_1V_va_no_dc_block")
    # the DC-rejecting stage alone removes it: calibration or not, the same figures
    for r in (cal, uncal):
        assert r["ripple_pp_deg"] < 0.05 and abs(r["f_err_hz"]) < 1e-3
    # without it, the paper's observer drifts (its z is an open integrator)
    assert raw["ripple_pp_deg"] > 5 * cal["ripple_pp_deg"]
    assert abs(raw["f_err_hz"]) > 5 * abs(cal["f_err_hz"])


@pytest.mark.parametrize("name", ["offset_2V_vb_49Hz", "offset_50mA_ia_calibrated", "offset_50mA_iga"])
def test_offsets_off_nominal_meet_the_envelope_targets(name):
    # 2 V on a voltage channel, 50 mA on a current channel: <= 0.1 deg p-p, <= 1 mHz
    r = battery(name)
    assert not r["tripped"]
    assert r["ripple_pp_deg"] <= 0.1 and abs(r["f_err_hz"]) <= 1e-3


def test_pcc_short_trips_within_one_period_and_latches(cfg):
    r = battery("pcc_short_1ohm")
    assert r["tripped"] and r["trip_t_s"] <= 0.5 + cfg.ts_s + 1e-9
    assert r["i_peak_a"] <= cfg.protection.i_trip_a


def test_battery_table_lists_every_case():
    rows = [battery("phase_jump_p40"), battery("phase_jump_p40", "conventional_atan")]
    text = battery_markdown(rows)
    assert text.count("| phase_jump_p40 |") == 2 and "adaptive" in text and "conventional" in text


# --- protection and the state machine, in SIL ------------------------------------------------

def _states(res):
    st = res.data["state"]
    return [int(st[0])] + [int(b) for a, b in zip(st[:-1], st[1:]) if a != b]


def test_trip_latches_until_reset_then_resyncs(cfg):
    scn = scenario([{"t": 0.4, "pcc_short_ohm": 1.0, "duration": 0.02}, {"t": 0.6, "reset": True}],
                   duration=1.0)
    res = run_scenario(cfg, scn, "sil")
    # the acknowledge leads to READY (issue 14), from which the enable, still on, starts again
    assert _states(res) == [State.INIT, State.SYNC, State.RUN, State.FAULT, State.READY, State.INIT, State.SYNC,
                            State.RUN]
    st, t = res.data["state"], res.data["t_s"]
    # outputs off from the trip to the new RUN
    k_trip = int(np.argmax(st == State.FAULT))
    k_run2 = k_trip + int(np.argmax(st[k_trip:] == State.RUN))
    assert not res.data["enable"][k_trip:k_run2].any()
    assert 0.6 < t[k_run2] < 0.8


def test_software_overcurrent_trips_in_the_same_sample(cfg):
    # a current sensor reading beyond the limit: FAULT in the very sample
    scn = scenario([{"t": 0.4, "sensor_saturate": "ib"}], duration=0.5)
    res = run_scenario(cfg, scn, "sil")
    k = int(round(0.4 / cfg.ts_s))
    assert res.data["state"][k] == State.FAULT and int(res.data["fault"][k]) & FAULT_OVERCURRENT


def test_hardware_break_in_closed_loop(cfg):
    # software limit above the hardware one: only BKIN can stop the short-circuit current
    c = with_overrides(cfg, protection={"i_trip_a": 3.0, "i_hw_trip_a": 3.0, "v_short_v": 0.0, "v_min_v": 0.0})
    scn = scenario([{"t": 0.4, "pcc_short_ohm": 0.2, "duration": 0.05}], duration=0.6)
    res = run_scenario(c, scn, "sil")
    assert res.tripped
    faults = int(np.bitwise_or.reduce(res.data["fault"].astype(np.int64)))
    assert faults & (FAULT_BREAK | FAULT_OVERCURRENT)
    rise = c.converter.vdc_v / c.plant.l_h * c.ts_s / SUBSTEPS
    assert res.i_peak_a < 3.0 + rise


def test_lost_lock_trips(cfg):
    # a stuck PCC voltage channel: the conventional PLL loses the angle
    c = with_overrides(cfg, pll={"kind": "conventional_atan"})
    scn = scenario([{"t": 0.5, "sensor_stuck": "va"}, {"t": 0.5, "sensor_stuck": "vb"}], duration=1.0)
    res = run_scenario(c, scn, "sil")
    faults = int(np.bitwise_or.reduce(res.data["fault"].astype(np.int64)))
    assert res.tripped and faults


def test_cli_battery_writes_tables(tmp_path, capsys):
    assert cli.main(["battery", "--case", "adc_noise_2lsb", "--out", str(tmp_path)]) == 0
    # the summary's row, then one row per PLL: the adaptive PLL (also with the positive-sequence
    # filter, and with the grid impedance identified) and the conventional PLL at the configured
    # gains, and at the common bandwidth the
    # adaptive PLL and the three baselines
    assert (tmp_path / "battery.md").read_text().count("adc_noise_2lsb") == 1 + 8
    import json
    rows = json.loads((tmp_path / "battery.json").read_text())
    assert {r["pll"] for r in rows} == {"adaptive_atan", "conventional_atan", "srf", "ddsrf", "dsogi"}
    assert len({r["label"] for r in rows}) == 8
    from pll_codegen.stability import common_bandwidth_hz
    b = common_bandwidth_hz(load_config())
    assert {r["bandwidth_hz"] for r in rows} == {0.0, b} and {r["psc_rad_s"] for r in rows} == {0.0, 200.0}
    assert cli.main(["battery", "--case", "nope", "--out", str(tmp_path)]) == 2
