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
