"""The protection at its thresholds: each trip a little beyond its threshold trips within
its clearing time and is named; a little inside it does not trip. The generated C (SIL)
on a synthetic grid (host_sim.synthetic): the currents and the PCC voltage are exactly
what the test sets."""
from __future__ import annotations

import pytest

from host_sim.synthetic import STAGES, Bench, stage_bench
from pll_codegen import abi
from pll_codegen.config import PRESETS, Config, grid_code_values, with_overrides, with_preset
from pll_codegen.model import FLAG_ENABLE, N_SLOW

#: the default configuration with the stage-1 clearing times cut to 0.3 s (the mechanism is
#: the same for any clearing time; 2.5 s stages would cost the suite a minute)
CFG = with_overrides(Config(), protection={f"{st}_s": 0.3 for st in ("ov1", "uv1", "of1", "uf1")})
TICK = N_SLOW * CFG.ts_s         #: the slow checks run one per sample in turn: each once a tick


NAME = {"ov": "grid_overvoltage", "uv": "grid_undervoltage", "of": "overfrequency", "uf": "underfrequency"}


@pytest.mark.parametrize("stage", STAGES)
def test_a_grid_code_stage_trips_beyond_its_threshold_within_its_clearing_time(stage):
    clear = grid_code_values(CFG)[stage + "_s"]
    t, names = stage_bench(CFG, stage, True).trip_time(clear + 0.1)
    assert names == [NAME[stage[:2]]], (t, names)
    assert t <= clear, t
    # not much sooner either: the stage qualifies for its clearing time less the detection time
    assert t >= clear - 0.05, t


@pytest.mark.parametrize("stage", STAGES)
def test_a_grid_code_stage_holds_just_inside_its_threshold(stage):
    clear = grid_code_values(CFG)[stage + "_s"]
    t, names = stage_bench(CFG, stage, False).trip_time(1.5 * clear + 0.1)
    assert t is None, names


def _short_stages(preset: str) -> list[str]:
    return [st for st in STAGES if PRESETS[preset][st + "_s"] <= 3.0]


@pytest.mark.parametrize("preset,stage", [(p, st) for p in PRESETS for st in _short_stages(p)])
def test_each_preset_stage_trips_within_its_clearing_time(preset, stage):
    # the stages of 10 s and 300 s (IEEE 1547) are measured by `pll-codegen bench --protection`
    cfg = with_preset(CFG, preset)
    clear = grid_code_values(cfg)[stage + "_s"]
    t, names = stage_bench(cfg, stage, True).trip_time(clear + 0.1)
    assert names == [NAME[stage[:2]]] and t <= clear, (t, names)
    # just inside: a stage 2 is then still beyond its stage 1 (which may clear as fast)
    if stage[2] == "1" and clear <= 0.5:
        t, names = stage_bench(cfg, stage, False).trip_time(clear + 0.1)
        assert t is None, names


def test_preset_values_follow_the_grid_frequency():
    cfg = with_preset(CFG, "ieee1547-cat2")
    assert grid_code_values(cfg)["of2_hz"] == pytest.approx(2.0 * 50.0 / 60.0)
    assert grid_code_values(cfg)["ov2_pu"] == 1.20


@pytest.mark.parametrize("rate, trips", [(1.15, True), (0.85, False)])
def test_rocof_trips_beyond_its_limit(rate, trips):
    gc = grid_code_values(CFG)
    b = Bench(CFG)
    b.to_run()
    b.rocof = rate * gc["rocof_hz_s"]
    # the ramp runs toward the under-frequency stages: stop before them
    span = 0.9 * gc["uf1_hz"] / b.rocof
    t, names = b.trip_time(min(span, gc["rocof_s"] + 2 * CFG.protection.rocof_window_s + 0.1))
    b.rocof = -b.rocof
    if trips:
        assert names == ["rocof"], (t, names)
        assert t <= gc["rocof_s"] + 2 * CFG.protection.rocof_window_s, t
    else:
        assert t is None, names


@pytest.mark.parametrize("vdc, in_run, fault", [
    (1.02 * CFG.protection.vdc_max_v, False, "dc_overvoltage"),
    (0.98 * CFG.protection.vdc_max_v, True, None),
    (0.98 * CFG.protection.vdc_min_v, True, "dc_undervoltage"),
    (1.02 * CFG.protection.vdc_min_v, True, None),
    (0.5 * CFG.protection.vdc_min_v, False, None),       # READY: a DC link not yet charged is no fault
])
def test_dc_link_trips(vdc, in_run, fault):
    b = Bench(CFG)
    if in_run:
        b.to_run()
    else:
        b.flags = 0                                      # READY
    b.vdc = vdc
    t, names = b.trip_time(0.01)
    assert names == ([fault] if fault else []), names
    if fault:
        assert t <= TICK + CFG.ts_s        # over-voltage: the same sample; under-voltage: a slow check


@pytest.mark.parametrize("k, fault", [(1.03, ["grid_overcurrent"]), (0.97, [])])
def test_grid_overcurrent_is_instantaneous(k, fault):
    b = Bench(CFG)
    b.to_run()
    x = k * CFG.protection.ig_trip_a
    b.ig_abc = (x, -x / 2, -x / 2)
    t, names = b.trip_time(0.002)
    assert names == fault, (t, names)


@pytest.mark.parametrize("k, fault", [(1.03, ["overcurrent"]), (0.97, [])])
def test_overcurrent_is_relative_to_the_calibrated_zero(k, fault):
    # a 0.3 A offset on i_a (inside the calibration window) is calibrated away in INIT;
    # the trip is then at i_trip_a from that zero, not from the nominal one
    off = 0.3
    b = Bench(CFG)
    b.i_abc = (off, 0.0, 0.0)
    b.to_run()
    x = k * CFG.protection.i_trip_a
    b.i_abc = (off + x, -x / 2, -x / 2)
    t, names = b.trip_time(0.002)
    assert names == fault, (t, names)


@pytest.mark.parametrize("k, fault", [(1.1, ["current_sum"]), (0.9, [])])
def test_current_sum_names_a_stuck_sensor(k, fault):
    b = Bench(CFG)
    b.to_run()
    x = k * CFG.protection.i_sum_a
    b.i_abc = (x, 0.0, 0.0)                             # b and c read nothing: a sum of x
    t, names = b.trip_time(CFG.protection.i_sum_s + 0.01)
    assert names == fault, (t, names)
    if fault:
        assert t <= CFG.protection.i_sum_s + TICK


@pytest.mark.parametrize("k, fault", [(1.1, ["sensor_offset"]), (0.9, [])])
def test_a_zero_code_outside_the_window_is_named_at_calibration(k, fault):
    b = Bench(CFG)
    lsb = b.facts.current_chain.phys_per_lsb
    b.i_abc = (k * CFG.protection.offset_window_lsb * lsb, 0.0, 0.0)
    # INIT lasts startup.init_s; the current sum is not yet checked there (outputs off)
    t, names = b.trip_time(CFG.startup.init_s + 0.005)
    assert names == fault, (t, names)
    if fault:
        assert b.out.state == abi.STATE_CODES["FAULT"]


def test_no_enable_no_outputs_and_a_disable_ramps_down():
    b = Bench(CFG)
    b.flags = 0
    b.run(0.2)
    assert b.out.state == abi.STATE_CODES["READY"] and b.out.enable == 0
    b.flags = FLAG_ENABLE
    b.to_run()
    b.run(0.1)
    b.flags = 0
    ramp = CFG.startup.ramp_s
    t = b.run(2 * ramp, lambda o: o.state != abi.STATE_CODES["STOP"])
    assert b.out.state == abi.STATE_CODES["READY"] and b.out.enable == 0
    assert t == pytest.approx(ramp, abs=2 * CFG.ts_s)


def test_an_enable_held_through_a_reset_or_an_acknowledge_starts_nothing():
    # the controller starts on an enable it has seen released in READY: after ctrl_init (a
    # power-up, any reset) and after an acknowledge, an enable held all along starts nothing
    from host_sim.sil import CStep
    b = Bench(CFG)
    c = CStep(CFG)
    codes = b._codes()
    S = abi.STATE_CODES

    def run(n, flags, i_codes=None):
        o = None
        for _ in range(n):
            o = c.step(i_codes or codes[0], codes[1], codes[2], flags, codes[3])
        return o
    assert run(200, FLAG_ENABLE).state == S["READY"]            # held from the power-up
    run(1, 0)                                                   # released ...
    assert run(1, FLAG_ENABLE).state == S["INIT"]               # ... and given: a start
    assert run(1, FLAG_ENABLE, (4095, 4095, 4095)).state == S["FAULT"]
    ack = abi.FLAG_BITS["RESET"]
    assert run(1, FLAG_ENABLE | ack).state == S["READY"]        # acknowledged, the enable held
    assert run(200, FLAG_ENABLE).state == S["READY"]
    assert run(1, 0).state == S["READY"] and run(1, FLAG_ENABLE).state == S["INIT"]
    assert run(1, FLAG_ENABLE, (4095, 4095, 4095)).state == S["FAULT"]
    assert run(1, ack).state == S["READY"]                      # acknowledged with the enable released
    assert run(1, FLAG_ENABLE).state == S["INIT"]


def test_each_start_counts_its_own_synchronisation_attempts():
    # sync_tries counts from each start (READY -> INIT): a converter stopped and started
    # again does not run out of attempts (telemetry word 7)
    b = Bench(CFG)
    for _ in range(4):
        b.to_run()
        assert b.out.telemetry[next(i for i, n, _ in abi.TELEMETRY if n == "sync_tries")] == 1
        b.flags = 0
        b.run(0.2, lambda o: o.state == abi.STATE_CODES["READY"])
        b.flags = FLAG_ENABLE
