"""The batched SIL: ctrl_step_batch against K single ctrl_step calls (bit for bit), and the
batched closed loop against single runs (the same metrics), fall-backs included."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pll_codegen import abi
from pll_codegen.config import load_config
from pll_codegen.scenario import Event, load_scenario

from host_sim.batch import BatchSil, batchable, run_batch
from host_sim.metrics import compute_metrics
from host_sim.runner import run_scenario
from host_sim.sil import CStep, build_controller


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_the_batch_entry_point_is_bit_exact_with_single_steps(cfg):
    ffi, lib = build_controller(cfg)
    K, n = 12, 4000
    rng = np.random.default_rng(7)
    st = ffi.new("ctrl_state_t[]", K)
    inp = ffi.new("ctrl_input_t[]", K)
    out = ffi.new("ctrl_output_t[]", K)
    singles = [CStep(cfg) for _ in range(K)]
    for j in range(K):
        lib.ctrl_init(st + j)
    t = np.arange(n) / 30e3
    for k in range(n):
        for j in range(K):
            # a grid-like set of codes per instance, its own amplitude, phase and noise, an
            # enable that comes and goes, a reset now and then
            a = 600 + 40 * j
            ph = 2 * np.pi * 50 * t[k] + j
            v = [int(2048 + a * np.sin(ph - m * 2 * np.pi / 3) + rng.integers(-3, 4)) for m in range(3)]
            i = [int(2048 + 30 * np.sin(ph + 0.3 - m * 2 * np.pi / 3) + rng.integers(-3, 4)) for m in range(3)]
            flags = (abi.FLAG_BITS["ENABLE"] if (k // (300 + 50 * j)) % 3 else 0) | (
                abi.FLAG_BITS["RESET"] if k % 1000 == 999 else 0)
            inp[j].i_abc = i
            inp[j].ig_abc = i
            inp[j].v_abc = v
            inp[j].vdc = int(rng.integers(1900, 2100))
            inp[j].flags = flags
        lib.ctrl_step_batch(st, inp, out, K)
        for j in range(K):
            o = singles[j].step(list(inp[j].i_abc), list(inp[j].ig_abc), list(inp[j].v_abc), inp[j].flags,
                                inp[j].vdc)
            assert (tuple(out[j].ccr), out[j].enable, out[j].state, out[j].fault, tuple(out[j].telemetry)) == \
                (o.ccr, o.enable, o.state, o.fault, o.telemetry), (k, j)
    for j in range(K):
        assert bytes(ffi.buffer(st + j)) == bytes(singles[j].ffi.buffer(singles[j].s)), j


def _cases():
    base = load_scenario("paper_p_step")
    f = load_scenario("paper_f_step")
    vg = load_scenario("paper_vg_step")
    return [
        dataclasses.replace(base, duration=1.1, l_scale=0.92, c_scale=1.08, lg_scale=1.15, rg_scale=0.85,
                            vdc_scale=0.93, sensor_gain_pct=(("va", 1.5), ("ib", -2.0)),
                            sensor_offset_lsb=(("iga", 12.0), ("vc", -15.0))),
        dataclasses.replace(f, duration=min(f.duration, 1.2)),
        dataclasses.replace(vg, duration=min(vg.duration, 1.7), enable_t=0.05),
        dataclasses.replace(base, duration=0.6, events=(Event(0.3, "grid_phase_jump", 30.0),
                                                        Event(0.4, "vdc_v", 660.0))),
        # a disable in the very period the enable rises, an enable later (the order of the two)
        dataclasses.replace(base, duration=0.4, enable_t=0.1, events=(Event(0.1, "disable", True),
                                                                      Event(0.2, "enable", True))),
    ]


def test_batched_runs_give_the_single_runs_metrics(cfg):
    cases = _cases()
    assert all(batchable(s) is None for s in cases)
    res, near = BatchSil(cfg).run(cases)
    assert not near.any()
    for r, s in zip(res, cases):
        mb, ms = compute_metrics(r), compute_metrics(run_scenario(cfg, s, "sil"))
        for key in ("tripped", "trip_t_s", "run_t_s", "final_state", "faults", "sync_tries"):
            assert mb[key] == ms[key], (s.name, key)
        for eb, es in zip(mb["events"], ms["events"]):
            for key in ("phase_settle_s", "current_settle_s"):
                assert (eb[key] is None) == (es[key] is None), (s.name, key)
                if eb[key] is not None:
                    assert eb[key] == pytest.approx(es[key], abs=2 / 30e3), (s.name, key)
        for key in ("phi_err_deg", "f_hat_hz", "vg_hat_v", "i_err_pct"):
            assert mb["final"][key] == pytest.approx(ms["final"][key], rel=1e-4, abs=1e-4), (s.name, key)


def test_what_a_batch_does_not_take_runs_singly(cfg):
    base = dataclasses.replace(load_scenario("paper_p_step"), duration=0.3)
    unb = dataclasses.replace(base, events=(Event(0.2, "unbalance_pct", 5.0),))
    assert batchable(unb) is not None
    with pytest.raises(ValueError, match="not for a batch"):
        BatchSil(cfg).run([unb])
    # the hardware trip's neighbourhood: a 90 deg phase jump at 600 W drives the current
    # past half the trip (2.46 A of 5 A), where the single run integrates in sub-steps:
    # flagged, and run singly
    jump = dataclasses.replace(base, duration=0.5, p_ref=600.0, events=(Event(0.3, "grid_phase_jump", 90.0),))
    _, near = BatchSil(cfg).run([base, jump])
    assert list(near) == [False, True]
    out = run_batch(cfg, [base, unb, jump])
    assert [r.controller for r in out] == ["sil-batch", "sil", "sil"]
    assert compute_metrics(out[2]) == compute_metrics(run_scenario(cfg, jump, "sil")) | {"wall_s": compute_metrics(
        out[2])["wall_s"], "real_time_factor": compute_metrics(out[2])["real_time_factor"]}
