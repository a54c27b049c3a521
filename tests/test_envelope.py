"""The operating envelope: starts anywhere in it lock, fixed point == C, supervision of SYNC."""
from __future__ import annotations

import json

import numpy as np
import pytest

from host_sim.metrics import compute_metrics
from host_sim.runner import run_scenario
from pll_codegen import cli
from pll_codegen.config import ConfigError, load_config, with_overrides
from pll_codegen.emit import STATE_FIELDS
from pll_codegen.envelope import (CRITERIA, EnvelopePoint, envelope_points, judge, point_config, point_scenario,
                                  run_point)
from pll_codegen.fixedpoint import INT32_MAX as I32_MAX, INT32_MIN as I32_MIN
from pll_codegen.model import State
from pll_codegen.scenario import parse_scenario


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def _pt(cfg, f_pu, vg_pu, strength=1.0, p=None, kind="start", rocof=0.0):
    return EnvelopePoint(kind, round(f_pu * cfg.grid.f_hz, 6), vg_pu, strength,
                         cfg.reference.p_ref_w if p is None else p, rocof)


# --- configuration ------------------------------------------------------------------------

def test_envelope_defaults_are_the_grid_code_ranges(cfg):
    env = cfg.envelope
    assert (env.f_min_pu * 50, env.f_max_pu * 50) == pytest.approx((47.5, 51.5))
    assert (env.vg_min_pu, env.vg_max_pu) == (0.85, 1.10)
    assert env.rocof_hz_s == 2.0 and (env.strength_min, env.strength_max) == (0.5, 1.5)


@pytest.mark.parametrize("section, field, value", [
    ("envelope", "f_min_pu", 1.2), ("envelope", "vg_hat_min_pu", 0.9), ("envelope", "p_min_w", 1e4),
    ("startup", "sync_tries", 0), ("startup", "sync_timeout_s", 0.01), ("ls", "dc_block_rad_s", -1.0)])
def test_envelope_fields_are_validated(cfg, section, field, value):
    with pytest.raises(ConfigError) as e:
        with_overrides(cfg, **{section: {field: value}})
    assert f"{section}.{field}" in str(e.value)


def test_points_cover_the_grid_and_the_special_cases(cfg):
    pts = envelope_points(cfg, 3)
    starts = [p for p in pts if p.kind == "start"]
    assert len(starts) == 3 * 3 * 3 * 2
    assert {p.f_hz for p in starts} == {47.5, 50.0, 51.5}
    assert {p.strength for p in starts} == {0.5, 1.0, 1.5} and {p.p_w for p in starts} == {0.0, 600.0}
    assert sorted(p.kind for p in pts if p.kind != "start") == ["ramp", "ramp", "trip_reset"]
    with pytest.raises(ConfigError, match="--points"):
        envelope_points(cfg, 0)


def test_judge_names_what_fails():
    row = {"kind": "start", "final_state": "SYNC", "lock_s": None, "f_err_hz": 0.5, "vg_err_pct": 0.0,
           "i_err_pct": 1.0, "phi_err_deg": 0.0, "tripped": False}
    why = judge(row)
    assert any("SYNC" in w for w in why) and any("f_err_hz" in w for w in why)


# --- starts over the envelope, float and SIL ---------------------------------------------

def _check_row(row):
    assert row["passed"], row["why"]
    assert row["lock_s"] <= CRITERIA["lock_s"]
    assert abs(row["f_err_hz"]) <= 0.01 and abs(row["vg_err_pct"]) <= 0.3 and row["i_err_pct"] <= 5.0
    assert abs(row["phi_err_deg"]) <= 0.5


CORNERS = [(0.95, 0.85, 1.0), (1.03, 1.10, 1.0), (0.95, 1.10, 0.5), (1.03, 0.85, 1.5), (0.98, 1.0, 1.0)]


@pytest.mark.parametrize("f_pu, vg_pu, strength", CORNERS)
def test_envelope_point_float_and_sil(cfg, f_pu, vg_pu, strength):
    pt = _pt(cfg, f_pu, vg_pu, strength)
    fl = run_point(cfg, pt, "float")
    sil = run_point(cfg, pt, "sil")
    _check_row(fl)
    _check_row(sil)
    assert abs(sil["phi_err_deg"] - fl["phi_err_deg"]) <= 0.05
    assert abs(sil["f_err_hz"] - fl["f_err_hz"]) <= 5e-3


@pytest.mark.slow
@pytest.mark.parametrize("f_pu, vg_pu, strength, p", [(0.95, 0.85, 0.5, 0.0), (1.03, 1.10, 1.5, 0.0),
                                                      (0.95, 1.10, 1.5, 600.0), (1.03, 0.85, 0.5, 600.0)])
def test_more_corners_float_and_sil(cfg, f_pu, vg_pu, strength, p):
    pt = _pt(cfg, f_pu, vg_pu, strength, p)
    fl, sil = run_point(cfg, pt, "float"), run_point(cfg, pt, "sil")
    _check_row(fl)
    _check_row(sil)
    assert abs(sil["phi_err_deg"] - fl["phi_err_deg"]) <= 0.05


@pytest.mark.parametrize("f_pu, vg_pu, strength", [CORNERS[0], CORNERS[3]])
def test_fixed_equals_sil_bit_for_bit_at_envelope_corners(cfg, f_pu, vg_pu, strength):
    pt = _pt(cfg, f_pu, vg_pu, strength)
    c = point_config(cfg, pt)
    scn = point_scenario(c, pt)
    a = run_scenario(c, scn, "fixed").data
    b = run_scenario(c, scn, "sil").data
    for col in ("ccr1", "ccr2", "ccr3", "f_hat_hz", "vg_hat_v", "state", "sync_tries"):
        assert np.array_equal(a[col], b[col]), col


def test_ramp_and_trip_reset_points(cfg):
    pts = [p for p in envelope_points(cfg, 1) if p.kind != "start"]
    for pt in pts:
        _check_row(run_point(cfg, pt, "sil"))


def test_sixty_hertz_configuration(cfg):
    c60 = with_overrides(cfg, grid={"f_hz": 60.0})
    pts = envelope_points(c60, 3)
    assert {p.f_hz for p in pts if p.kind == "start"} == {57.0, 60.0, 61.8}
    for pt in (_pt(c60, 0.95, 0.85), _pt(c60, 1.03, 1.10)):
        fl, sil = run_point(c60, pt, "float"), run_point(c60, pt, "sil")
        _check_row(fl)
        _check_row(sil)
        assert abs(sil["f_err_hz"] - fl["f_err_hz"]) <= 5e-3


# --- offsets at any frequency -----------------------------------------------------------------

@pytest.mark.parametrize("controller", ["float", "sil"])
@pytest.mark.parametrize("f_pu, channel, value", [(0.95, "va", 2.0), (1.03, "vc", -2.0), (0.95, "igb", 0.05),
                                                  (1.03, "ic", 0.05)])
def test_offsets_anywhere_in_the_envelope(cfg, controller, f_pu, channel, value):
    d = {"name": "offset", "duration": 1.2, "p_ref": 600.0,
         "grid": {"frequency": f_pu * cfg.grid.f_hz, "amplitude": cfg.grid.vg_v},
         "event": [{"t": 1e-4, "sensor_offset": {"channel": channel, "value": value}}]}
    res = run_scenario(cfg, parse_scenario(d), controller)
    tail = slice(-int(round(0.3 / cfg.ts_s)), None)
    ph = res.data["phi_err_deg"][tail]
    fe = res.data["f_hat_hz"][tail] - res.data["f_true_hz"][tail]
    assert not res.tripped and np.all(res.data["state"][tail] == State.RUN)
    assert np.ptp(ph) <= 0.1, "phase ripple p-p [deg]"
    assert abs(np.mean(ph)) <= 0.05, "phase error [deg]: the DC stage's phase lead compensated"
    assert abs(np.mean(fe)) <= 1e-3, "frequency error [Hz]"


# --- supervision of the synchronisation ------------------------------------------------------

def _scn(cfg, f_hz, duration=1.2, events=()):
    return parse_scenario({"name": "sup", "duration": duration, "p_ref": 600.0,
                           "grid": {"frequency": f_hz, "amplitude": cfg.grid.vg_v}, "event": list(events)})


@pytest.mark.parametrize("controller", ["float", "sil"])
def test_sync_out_of_bounds_retries_then_faults_sync_failed(cfg, controller):
    # a 58 Hz grid on a 50 Hz configuration: the frequency estimate is beyond the envelope
    res = run_scenario(cfg, _scn(cfg, 58.0), controller)
    m = compute_metrics(res)
    assert m["faults"] == ["sync_failed"] and m["final_state"] == "FAULT"
    assert m["sync_tries"] == cfg.startup.sync_tries
    assert not np.any(res.data["enable"])
    # each try runs its own qualification: the estimates out of bounds for lost_lock_s again
    tries = res.data["sync_tries"]
    k = np.nonzero(np.diff(tries) > 0)[0]
    assert len(k) == cfg.startup.sync_tries
    assert np.all(np.diff(k) >= round(cfg.startup.lost_lock_s / cfg.ts_s))


@pytest.mark.parametrize("controller", ["float", "sil"])
def test_sync_time_out(cfg, controller):
    # a lock tolerance no estimate meets: SYNC times out, tries again, and gives up by name
    c = with_overrides(cfg, startup={"lock_tol_deg": 1e-9, "sync_tries": 2, "sync_timeout_s": 0.1})
    m = compute_metrics(run_scenario(c, _scn(c, 50.0, duration=0.4), controller))
    assert m["faults"] == ["sync_failed"] and m["sync_tries"] == 2
    # each time-out spares the lock window in progress: at most lock_hold_s late
    t0 = c.startup.init_s + 2 * 0.1
    assert t0 - 2 * c.ts_s <= m["trip_t_s"] <= t0 + 2 * c.startup.lock_hold_s + 2 * c.ts_s


@pytest.mark.parametrize("controller", ["float", "sil"])
@pytest.mark.parametrize("event", [{"unbalance_pct": 2.0}, {"unbalance_pct": 5.0},
                                   {"harmonics": [[5, 6.0], [7, 5.0], [11, 3.5], [13, 3.0]]}],
                         ids=["unbalance_2pct", "unbalance_5pct", "harmonics_en50160"])
def test_sync_locks_on_a_grid_at_en50160s_limits(cfg, controller, event):
    """The lock is the mean of e over one grid period: the ripple of unbalance and harmonics
    (+-2 deg at 2 %) no longer keeps the paper's PLL in SYNC until sync_failed."""
    res = run_scenario(cfg, _scn(cfg, 50.0, duration=0.3, events=[{"t": 1e-4, **event}]), controller)
    m = compute_metrics(res)
    assert m["final_state"] == "RUN" and not m["tripped"], m["faults"]
    k = int(np.argmax(res.data["state"] == State.RUN))
    assert 0 < k * cfg.ts_s < 0.15
    # RUN is entered locked: the true phase error's mean over the next grid period within 2 deg
    n = int(round(0.02 / cfg.ts_s))
    assert abs(float(np.mean(res.data["phi_err_deg"][k:k + n]))) < 2.0


@pytest.mark.parametrize("controller", ["float", "sil"])
def test_sync_lock_peak_is_a_bound_of_its_own(cfg, controller):
    """A mean within lock_tol_deg is not enough: |e| must stay within lock_peak_deg, which a
    2 % unbalance (+-2 deg of ripple) exceeds at 1.5 deg."""
    c = with_overrides(cfg, startup={"lock_peak_deg": 1.5, "sync_tries": 1, "sync_timeout_s": 0.1})
    m = compute_metrics(run_scenario(c, _scn(c, 50.0, duration=0.25, events=[{"t": 1e-4, "unbalance_pct": 2.0}]),
                                     controller))
    assert m["faults"] == ["sync_failed"]
    m = compute_metrics(run_scenario(c, _scn(c, 50.0, duration=0.25), controller))
    assert m["final_state"] == "RUN"


def test_lock_tolerance_beyond_its_peak_is_refused(cfg):
    with pytest.raises(ConfigError, match=r"startup.lock_tol_deg.*lock_peak_deg"):
        with_overrides(cfg, startup={"lock_tol_deg": 12.0})


def test_reset_after_sync_failed_starts_again(cfg):
    c = with_overrides(cfg, startup={"lock_tol_deg": 1e-9, "sync_tries": 1, "sync_timeout_s": 0.05})
    events = [{"t": 0.3, "reset": True}]
    res = run_scenario(c, _scn(c, 50.0, duration=0.5, events=events), "sil")
    st, tries = res.data["state"], res.data["sync_tries"]
    k = int(round(0.3 / c.ts_s))
    assert st[k - 1] == State.FAULT and tries[k - 1] == 1
    assert st[k + 1] == State.INIT and tries[k + 1] == 0       # counted again from the reset
    assert st[-1] == State.FAULT and tries[-1] == 1              # and it fails again, by name


_NAMES = [n for n, _, cnt, _ in STATE_FIELDS for _ in range(cnt)]


def _saturate(ctrl):
    """Every estimator state at a rail (the integer model or the C); returns the state code."""
    impl = ctrl.impl
    t = list(impl.state_tuple())
    for j, name in enumerate(_NAMES):
        if name in ("zs", "th", "f_w", "f_g", "r"):
            t[j] = I32_MAX if j % 2 else I32_MIN
    impl.set_state_tuple(t)
    return t[_NAMES.index("state")]


@pytest.mark.parametrize("when, expect", [(0.06, "recovers"), (0.4, "lost_lock")])
def test_saturated_estimator_is_detected_and_recovers(cfg, when, expect):
    # drive the integer model and the C into saturation on purpose, in SYNC and in RUN:
    # in SYNC the estimates leave their bounds, the observer restarts and locks again;
    # in RUN it is a loss of lock, a named fault, never a stuck value
    scn = _scn(cfg, 49.0, duration=1.0)
    k_hit = int(round(when / cfg.ts_s))
    res = {}
    for controller in ("fixed", "sil"):
        def hook(k, ctrl):
            if k == k_hit:
                assert _saturate(ctrl) == (State.SYNC if when < 0.1 else State.RUN)
        res[controller] = run_scenario(cfg, scn, controller, on_step=hook)
    a, b = res["fixed"].data, res["sil"].data
    for col in ("ccr1", "f_hat_hz", "vg_hat_v", "state", "sync_tries", "fault"):
        assert np.array_equal(a[col], b[col]), col
    m = compute_metrics(res["sil"])
    if expect == "recovers":
        assert m["final_state"] == "RUN" and m["sync_tries"] >= 2 and not m["tripped"]
        assert abs(m["final"]["f_err_hz"]) < 0.01 and abs(m["final"]["vg_err_pct"]) < 0.3
    else:
        # a named fault that turns the outputs off: the loss of lock, or the protection
        # that the garbage angle's current command trips first
        assert m["final_state"] == "FAULT" and m["faults"]
        assert set(m["faults"]) <= {"lost_lock", "undervoltage", "overcurrent", "overvoltage", "break"}
        assert not res["sil"].data["enable"][-1]


# --- the command ---------------------------------------------------------------------------

def test_envelope_command_writes_its_files(tmp_path, capsys):
    out = tmp_path / "env"
    rc = cli.main(["envelope", "--controller", "float", "--points", "1", "--workers", "2", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    data = json.loads((out / "envelope.json").read_text())
    assert data["summary"]["points"] == len(data["points"]) == 3 * 2 + 3
    assert data["summary"]["failed"] == 0
    header = (out / "envelope.csv").read_text().splitlines()[0].split(",")
    for col in ("f_hz", "vg_pu", "strength", "p_w", "lock_s", "current_settle_s", "phi_err_deg", "f_err_hz",
                "vg_err_pct", "i_err_pct", "tripped", "final_state", "passed"):
        assert col in header
    assert (out / "envelope.png").stat().st_size > 10_000 and "| start |" in (out / "envelope.md").read_text()


def test_envelope_command_exits_1_when_a_point_fails(tmp_path, capsys):
    # a configuration whose SYNC cannot lock: every point fails, by name
    f = tmp_path / "c.toml"
    f.write_text("[startup]\nlock_tol_deg = 1e-9\nsync_tries = 1\nsync_timeout_s = 0.05\n")
    rc = cli.main(["envelope", "--config", str(f), "--controller", "float", "--points", "1", "--workers", "1",
                   "--out", str(tmp_path / "e")])
    assert rc == 1 and "FAILED" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["conventional_atan", "conventional_srf"])
def test_conventional_pll_at_the_envelope_edge_does_not_lose_lock(cfg, kind):
    # its frequency is its integrator's (u1 also carries Kp e): at 0.45 x the paper's gains
    # (stable in this weak grid) a start at the envelope's top frequency runs
    c = with_overrides(cfg, pll={"kind": kind, "kp": 0.45 * cfg.pll.kp, "ki": 0.45 * cfg.pll.ki})
    for vg_pu in (0.85, 1.10):
        scn = parse_scenario({"name": "conv", "duration": 0.6, "p_ref": 600.0,
                              "grid": {"frequency": 51.5, "amplitude": vg_pu * c.grid.vg_v}})
        m = compute_metrics(run_scenario(c, scn, "float"))
        assert m["final_state"] == "RUN" and not m["tripped"], m["faults"]


def test_lost_lock_time_below_the_observers_start_is_refused(cfg):
    with pytest.raises(ConfigError, match="startup.lost_lock_s"):
        with_overrides(cfg, startup={"lost_lock_s": 0.005})
