"""The operator link end to end: the firmware image in PIL at ISR level (reset vector,
main loop, control and USART interrupts, host_sim.emulate) against the plant, driven by
pll_codegen.link.Link over the emulated USART.

- the paper's power step driven over the link (set-power 300, enable, set-power 600),
  the streamed telemetry against the run's own record, and the settle times against the
  SIL run with the same step at the same emulated time (within 1 ms);
- status and ack through a trip (a DC over-voltage);
- corrupted and random frames on the target: counted, dropped, never acted on.
"""
from __future__ import annotations

import dataclasses
import io
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pll_codegen import abi
from pll_codegen.config import load_config
from pll_codegen.link import Link, Refused, encode
from pll_codegen.scenario import Event, load_scenario

from host_sim.metrics import settle_time

pytestmark = pytest.mark.slow

READY, RUN, FAULT = (abi.STATE_CODES[n] for n in ("READY", "RUN", "FAULT"))


@pytest.fixture(scope="module")
def cfg():
    from host_sim.pil import pil_missing
    if pil_missing():
        pytest.skip(pil_missing())
    return load_config()


def _emulation(cfg, scn, **kw):
    from host_sim.emulate import Emulation
    emu = Emulation(cfg, scn, **kw).start()
    return emu, Link(emu.port, timeout=20.0)


def _wait_state(emu, link, state: str, within_s: float) -> dict:
    """Poll status until the target reports ``state`` (within ``within_s`` of emulated time)."""
    t_end = emu.t + within_s
    while emu.t < t_end and emu.running():
        s = link.status()
        if s["state"] == state:
            return s
        emu.wait_until(emu.t + 0.005)
    raise AssertionError(f"no {state} within {within_s} s (at {emu.t:.3f} s: {link.status()})")


def _settle(res, k0: int, i_rated: float) -> tuple[float | None, float | None]:
    """(current, phase) settle times after sample k0 against the run's own final values:
    |i_dq - final| < 5 % of the rated current, |phi - final| < 1 deg."""
    d, ts = res.data, res.cfg.ts_s
    tail = slice(-int(round(0.005 / ts)), None)
    i_ok = np.hypot(d["id_a"] - d["id_a"][tail].mean(), d["iq_a"] - d["iq_a"][tail].mean()) < 0.05 * i_rated
    p_ok = np.abs(d["phi_deg"] - d["phi_deg"][tail].mean()) < 1.0
    return settle_time(i_ok[k0:], ts), settle_time(p_ok[k0:], ts)


class _PQAdapter:
    """The SIL with the references of set_power's power flow (P and Q = 0 at the PCC, the
    PCC voltage free: powerflow.pq_operating_point), where a scenario's p_ref holds the PCC
    voltage at reference.v_ref_v_ll_rms instead (a Q of +15 var at 300 W, -26 var at 600 W)."""

    def __new__(cls, cfg, p_w, impl):
        from host_sim.adapters import IntegerAdapter
        from pll_codegen.powerflow import pq_operating_point

        class A(IntegerAdapter):
            def set_power(self, p):
                op = pq_operating_point(self.cfg, p, 0.0)
                self.phi_ref = op.phi_ref_rad
                self.impl.set_reference(*self.params.targets(op))
        return A(cfg, p_w, impl)


def test_the_paper_power_step_over_the_link_matches_the_sil_run(cfg):
    from host_sim.closed_loop import run_closed_loop
    from host_sim.sil import CStep
    scn = dataclasses.replace(load_scenario("paper_p_step"), duration=0.55, events=())
    emu, link = _emulation(cfg, scn)
    try:
        info = link.info()
        assert info["f_pwm_hz"] == 30000 and info["protocol"] == 1
        link.set_power(300)
        link.enable()
        s = _wait_state(emu, link, "RUN", 0.3)
        assert s["p_ref_w"] == 300
        emu.wait_until(0.33)
        link.set_power(600)
        rows = link.stream(0.1, decimation=30)
        s = link.status()
        assert s["state"] == "RUN" and s["p_ref_w"] == 600 and s["fault"] == []
        res = emu.join()
    finally:
        emu.stop()
    d, ts = res.data, cfg.ts_s
    state = d["state"].astype(int)
    k_start = int(np.argmax(state != READY))                 # the link's enable taken
    id_ref = d["id_ref_a"]
    k_step = int(np.argmax((np.arange(len(id_ref)) > int(0.33 / ts)) & (id_ref > 1.5 * id_ref[int(0.33 / ts)])))
    assert k_step > 0 and state[k_step] == RUN
    # the stream: every sample the run's own record of that period (the index counts the
    # periods from the boot: the run's sample k is period k + 2, after the boot's one
    # step before t = 0), the samples one decimation apart, none lost
    assert len(rows) >= 90 and sum(r["lost"] for r in rows) == 0
    for r in rows:
        k = r["index"] - 2
        assert r["f_hat"] == pytest.approx(d["f_hat_hz"][k], abs=1e-4)
        assert r["id_ref"] == pytest.approx(d["id_ref_a"][k], abs=1e-4)
        assert r["state"] == "RUN"
    assert np.all(np.diff([r["index"] for r in rows]) == 30)
    # the SIL with the same enable and step at the same emulated time
    sil_scn = dataclasses.replace(scn, p_ref=300.0, enable_t=k_start * ts,
                                  events=(Event(t=k_step * ts, kind="p_ref", value=600.0),))
    sil = run_closed_loop(cfg, sil_scn, _PQAdapter(cfg, 300.0, CStep(cfg)), "sil")
    s_state = sil.data["state"].astype(int)
    assert int(np.argmax(s_state != READY)) == k_start
    i_rated = res.i_rated_a
    pil_i, pil_p = _settle(res, k_step, i_rated)
    sil_i, sil_p = _settle(sil, k_step, i_rated)
    print(f"\nlink power step: enable taken at {k_start * ts:.5f} s, step at {k_step * ts:.5f} s; settle "
          f"(current, phase) PIL {pil_i * 1e3:.3f}, {pil_p * 1e3:.3f} ms, SIL {sil_i * 1e3:.3f}, {sil_p * 1e3:.3f} ms; "
          f"{len(rows)} samples streamed; final id PIL {d['id_a'][-1]:.4f} A, SIL {sil.data['id_a'][-1]:.4f} A")
    assert None not in (pil_i, pil_p, sil_i, sil_p)
    # the same references but for the last bits of single precision: the same steady state
    assert np.mean(d["id_a"][-150:]) == pytest.approx(np.mean(sil.data["id_a"][-150:]), abs=2e-3)
    assert np.mean(d["iq_a"][-150:]) == pytest.approx(np.mean(sil.data["iq_a"][-150:]), abs=2e-3)
    assert abs(pil_i - sil_i) <= 1e-3 and abs(pil_p - sil_p) <= 1e-3, (pil_i, sil_i, pil_p, sil_p)


def test_status_and_ack_through_a_trip(cfg):
    # the DC source rises to 900 V at 0.2 s: the link trips on dc_overvoltage (850 V),
    # in any state; back to 700 V at 0.3 s, the acknowledge takes FAULT away
    scn = dataclasses.replace(load_scenario("paper_p_step"), duration=0.6, events=(
        Event(t=0.2, kind="vdc_v", value=900.0), Event(t=0.3, kind="vdc_v", value=700.0)))
    emu, link = _emulation(cfg, scn)
    try:
        link.enable()
        s = _wait_state(emu, link, "FAULT", 0.35)
        assert "dc_overvoltage" in s["fault"]
        with pytest.raises(Refused) as e:
            link.enable()
        assert e.value.reason == "wrong_state"
        emu.wait_until(0.4)                                   # the DC link is back below the trip
        link.ack()
        s = _wait_state(emu, link, "READY", 0.05)
        assert s["fault"] == []
        link.enable()                                         # a trip dropped the link's enable: again
        _wait_state(emu, link, "SYNC", 0.05)
    finally:
        emu.stop()


def test_the_identified_impedance_over_the_link(cfg):
    """With [zg] estimate on and the plant's Lg and rg 30 % above the configured ones: before
    the enable the link answers the configured values, after the first window the identified
    ones, which are the SIL's (the same integer step) and near the plant's."""
    from pll_codegen.config import with_overrides
    from pll_codegen.scenario import parse_scenario
    from host_sim.runner import run_scenario
    from host_sim.metrics import compute_metrics
    zcfg = with_overrides(cfg, zg={"estimate": True})
    scn = parse_scenario({"name": "zg_link", "duration": 0.6, "p_ref": 600.0,
                          "grid": {"frequency": 50.0, "amplitude": 310.2687},
                          "plant": {"lg_scale": 1.3, "rg_scale": 1.3}}, "<zg link>")
    emu, link = _emulation(zcfg, scn)
    try:
        z0 = link.impedance()
        assert z0["zg_state"] == "configured"
        assert z0["rg_hat"] == pytest.approx(cfg.plant.rg_ohm, abs=1e-4)
        assert z0["lg_hat"] == pytest.approx(cfg.plant.lg_h, abs=1e-6)
        link.enable()
        _wait_state(emu, link, "RUN", 0.2)
        emu.wait_until(0.5)
        z = link.impedance()
    finally:
        emu.stop()
    m = compute_metrics(run_scenario(zcfg, scn, "sil"))
    assert z["zg_state"] == "identified"
    assert abs(z["rg_hat"] / (1.3 * cfg.plant.rg_ohm) - 1.0) < 0.1
    assert abs(z["lg_hat"] / (1.3 * cfg.plant.lg_h) - 1.0) < 0.05
    # the link's enable comes a few periods later than the SIL run's start: not the same run,
    # the same identification within a fraction of a percent
    assert z["rg_hat"] == pytest.approx(m["zg_rg_ohm"], rel=0.01)
    assert z["lg_hat"] == pytest.approx(m["zg_lg_h"], rel=0.002)


@pytest.fixture
def idle_emulation(cfg):
    """A target left in READY for the frame tests (a long scenario, stopped after the test: a
    running emulation holds the interpreter and would slow the next tests' own)."""
    scn = dataclasses.replace(load_scenario("paper_p_step"), duration=30.0, events=())
    emu, link = _emulation(cfg, scn)
    yield emu, link
    emu.stop()


def _enable_word(emu) -> int:
    pil = emu.pil
    return int.from_bytes(pil.uc.mem_read(pil._addr("fw_link_enable"), 4), "little")


def test_every_corrupted_enable_frame_is_dropped_and_not_acted_on(idle_emulation):
    emu, link = idle_emulation
    good = encode("enable", 99)
    bad0 = link.status()["bad_frames"]
    n = 0
    for pos in range(len(good) - 1):                          # every byte but the delimiter
        for bit in (0, 3, 7):
            frame = bytearray(good)
            frame[pos] ^= 1 << bit
            link.port.write(bytes(frame) + b"\x00")
            n += 1
    s = link.status()
    assert s["state"] == "READY" and _enable_word(emu) == 0
    # each corrupted frame is dropped and counted (a flip that makes a 0x00 splits the frame
    # in two: both pieces are bad)
    assert s["bad_frames"] - bad0 >= n


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(junk=st.binary(min_size=1, max_size=300))
def test_random_bytes_never_crash_the_target_nor_act(idle_emulation, junk):
    emu, link = idle_emulation
    link.port.write(junk + b"\x00")
    s = link.status()                                         # it still answers
    assert s["state"] == "READY" and _enable_word(emu) == 0
    assert emu.error is None


def test_a_frame_with_a_good_crc_but_a_wrong_length_is_refused_by_name(idle_emulation):
    import struct
    import zlib

    from cobs import cobs
    emu, link = idle_emulation
    payload = bytes((1, 42, 0x05)) + b"\x01\x02"              # set_power with 2 body bytes, not 12
    link.port.write(cobs.encode(payload + struct.pack("<I", zlib.crc32(payload))) + b"\x00")
    with pytest.raises(Refused) as e:
        link._answer("set_power", 42, None)
    assert e.value.reason == "bad_length"
    with pytest.raises(Refused) as e:
        link.set_power(5000)                                  # beyond reference.p_ref_w
    assert e.value.reason == "out_of_range"


def test_the_console_on_the_emulations_pseudo_terminal(cfg, tmp_path, capsys):
    from host_sim.emulate import Emulation
    from pll_codegen import cli
    scn = dataclasses.replace(load_scenario("paper_p_step"), duration=30.0, events=())
    emu = Emulation(cfg, scn, pty=True).start()
    try:
        port = ["console", "--port", emu.pty_name, "--timeout", "20"]
        assert cli.main([*port, "info"]) == 0
        assert "f_pwm_hz" in capsys.readouterr().out
        assert cli.main([*port, "set-power", "300", "--q", "10"]) == 0
        assert cli.main([*port, "enable"]) == 0
        assert cli.main([*port, "set-power", "5000"]) == 1                 # refused: beyond the rating
        err = capsys.readouterr().err
        assert "refused, out_of_range" in err
        assert cli.main([*port, "set-power", "abc"]) == 2                  # bad arguments: usage
        csv_path = tmp_path / "s.csv"
        assert cli.main([*port, "stream", "--seconds", "0.05", "--out", str(csv_path), "--decimation", "60"]) == 0
        lines = csv_path.read_text().splitlines()
        assert lines[0].startswith("t_s,index,lost,state,fault,f_hat_hz") and 20 <= len(lines) - 1 <= 26
        assert (tmp_path / "s.png").stat().st_size > 10_000
        assert cli.main([*port, "status"]) == 0
        out = capsys.readouterr().out
        assert re.search(r"p_ref_w\s+300 W", out) and re.search(r"q_ref_var\s+10 var", out), out
    finally:
        emu.stop()


def test_emulate_prints_its_pseudo_terminal_and_serves_the_console(cfg):
    import subprocess
    import sys
    p = subprocess.Popen([sys.executable, "-m", "pll_codegen", "emulate", "--seconds", "20", "--fast"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert line.startswith("link: /dev/pts/"), line + p.stderr.read()
        r = subprocess.run([sys.executable, "-m", "pll_codegen", "console", "--port", line.split()[1],
                            "--timeout", "20", "status"], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        assert "state" in r.stdout and "READY" in r.stdout
    finally:
        p.terminate()
        p.wait(30)


def test_the_interactive_session(idle_emulation):
    from pll_codegen.console import Console
    emu, link = idle_emulation
    out = io.StringIO()
    c = Console(link, stdout=out)
    for line in ("status", "set-power 200 --ramp 1000", "bogus", "enable now", "help"):
        c.onecmd(line)
    assert c.onecmd("quit") is True
    text = out.getvalue()
    assert re.search(r"state\s+READY", text) and "set-power: accepted, P = 200 W" in text
    assert "error: command = 'bogus'" in text and "error: enable = 'now': enable takes no arguments" in text
    assert "stream --seconds S --out FILE.csv" in text and c.failures == 2
    link.set_power(600)                                       # the module's target back at its build set point


def test_commands_in_run_faster_than_the_isr_lets_an_interrupt_take_them(cfg):
    # at 2.5 Mbaud a byte takes 680 cycles; the control ISR in RUN and the observer task after it
    # (both above the link's interrupt) about 1700 (count=True: the emulation's time follows the
    # modelled cycles): two bytes arrive while they run, which a receive interrupt below them
    # could not take (an overrun); the DMA takes them
    from host_sim.emulate import Emulation
    from pll_codegen.config import with_overrides
    fast = with_overrides(cfg, board={"link_baud": 2_500_000})
    scn = dataclasses.replace(load_scenario("paper_p_step"), duration=30.0, events=())
    emu = Emulation(fast, scn, count=True).start()
    link = Link(emu.port, timeout=30.0)
    try:
        link.set_power(300)
        link.enable()
        _wait_state(emu, link, "RUN", 0.3)
        for _ in range(10):
            assert link.status()["state"] == "RUN"
        pil = emu.pil
        c = pil.cost_summary()
        assert c["isr_cycles_est_max"] + c["observer_cycles_est_max"] > 2 * pil.uart.byte_cycles
        words = [int.from_bytes(pil.uc.mem_read(pil._addr("fw_link_uart") + 4 * k, 4), "little") for k in range(3)]
        assert words[1] == 0 and words[0] > 0, words            # rx_errors, rx_bytes
        assert pil.uart.overruns == 0
    finally:
        emu.stop()


def test_a_ramped_set_point_moves_at_its_rate(cfg):
    # set-power 600 --ramp 1000 from 300 W in RUN: the d reference climbs for about 0.3 s
    # (1 W per millisecond, a step every millisecond), not at once
    scn = dataclasses.replace(load_scenario("paper_p_step"), duration=30.0, events=())
    emu, link = _emulation(cfg, scn)
    try:
        link.set_power(300)
        link.enable()
        _wait_state(emu, link, "RUN", 0.3)
        emu.wait_until(emu.t + 0.1)                            # the start's ramp done
        id0 = link.status()["id_ref"]
        link.set_power(600, ramp_w_s=1000)
        rows = link.stream(0.4, decimation=300)                # a sample every 10 ms
        idr = [r["id_ref"] for r in rows]
        t = [r["t_s"] for r in rows]
        s = link.status()
        assert s["p_ref_w"] == 600
    finally:
        emu.stop()
    # P rises 1000 W/s: id_ref reaches its 600 W value about 0.3 s after the command
    top = max(idr)
    k_half = next(k for k, v in enumerate(idr) if v > id0 + 0.5 * (top - id0))
    k_end = next(k for k, v in enumerate(idr) if v > id0 + 0.98 * (top - id0))
    assert 0.2 < t[k_end] - t[0] < 0.4, (t[k_end] - t[0], idr)
    assert 0.08 < t[k_half] - t[0] < 0.25, (t[k_half] - t[0])
    # monotonic climb, no step larger than a tenth of the way per 10 ms
    steps = [b - a for a, b in zip(idr, idr[1:])]
    assert min(steps) > -1e-3 and max(steps) < 0.1 * (top - id0)


def test_the_references_never_tear_for_the_control_isr(cfg):
    # the main loop stepped one instruction at a time through a set_power: at every instruction
    # where ctrl_state holds a mix of old and new references, BASEPRI masks the control
    # interrupt (priority 0x10), so no ISR can see the mix
    from host_sim.pil import PilStep
    pil = PilStep(cfg, "isr", link=True, count=False, measure_stack=False)
    off = {n: pil.ffi.offsetof("ctrl_state_t", n) for n in ("ref_id", "ref_iq", "ref_phi")}

    def refs():
        return tuple(int.from_bytes(pil.uc.mem_read(pil.p_state + o, 4), "little") for o in off.values())
    old = refs()
    pil.uart.feed(encode("set_power", 5, p_w=250, q_var=20, ramp_w_s=0))
    while pil.uart.busy():
        pil.uart.tick()                                   # the bytes through the DMA into the buffer
    seen_mix = masked_mix = 0
    for _ in range(20000):
        pil._run_main(1)
        now = refs()
        if now not in (old,) and any(a == b for a, b in zip(now, old)):
            seen_mix += 1                                 # some stored, some not yet
            masked_mix += pil._masked(0x10)
        if all(a != b for a, b in zip(now, old)) and pil._main_idle:
            break
    new = refs()
    assert all(a != b for a, b in zip(new, old)), "the references never changed"
    assert seen_mix >= 1 and masked_mix == seen_mix, (seen_mix, masked_mix)
    assert not pil._masked(0x10)                          # and unmasked again afterwards
