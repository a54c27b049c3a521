"""Issue 14, the firmware's part: the operator state on the board, in PIL at the ISR level
(the firmware booted from its reset vector, its ADC_IRQHandler once per sample).

* without an enable the firmware never sets MOE (the enable input released to the
  firmware's own pull reads inactive); with the enable pin driven it goes READY -> INIT ->
  SYNC -> RUN and sets MOE; the operator link's ``fw_link_enable`` does the same;
* a trip, then a reset of the MCU: the backup record brings the fault back, the controller
  stays in FAULT (MOE off, even enabled) until a fault acknowledge, then runs again;
* an IWDG reset is latched as ``watchdog``, a processor fault as ``mcu_fault`` with the
  stacked PC (the handler clears MOE first and requests the reset itself);
* the RUN entry: MOE is set one ISR after the first enabled output, when the update has
  loaded its compare values; a small converter-side plant (L, R against the grid voltage,
  split at the end of the ISR within each PWM period) shows the current at enable, against
  the old timing (MOE in the first enabled ISR, while ARR/2 was still active).

Each test runs at most a few hundred ms of emulated time (the start-up to RUN is about
145 ms: INIT 20 ms, SYNC until the lock holds).
"""
from __future__ import annotations

import math

import pytest

from host_sim.pil import pil_missing

MISSING = pil_missing()
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"PIL not available: {MISSING}")

from pll_codegen import abi  # noqa: E402

FLAG_BREAK, FLAG_RESET, FLAG_ENABLE = (abi.FLAG_BITS[n] for n in ("BREAK", "RESET", "ENABLE"))
S = abi.STATE_CODES
F = abi.FAULT_BITS
T_PWM = 1.0 / 30e3


@pytest.fixture(scope="module")
def pil(cfg):
    from host_sim.pil import PilStep
    return PilStep(cfg, "isr", measure_stack=False)


class Bench:
    """The converter on the bench: grid voltage at the PCC, the converter-side inductor
    (L, R) between the bridge and the PCC, the sensors' ADC codes. MOE off: no current
    (Vdc above the line-to-line peak, the diodes stay off). Each PWM period is split at the
    end of the ISR: MOE before and after it, with the compare values the update at the
    period's start made active (``PilStep.period``)."""

    def __init__(self, cfg, pil, old_timing: bool = False):
        from host_sim.adapters import SensorFrontEnd
        self.cfg, self.pil = cfg, pil
        self.front = SensorFrontEnd(cfg)
        self.L, self.R = cfg.plant.l_h, cfg.plant.r_ohm
        self.vdc, self.arr = cfg.converter.vdc_v, 2800
        self.vg = cfg.grid.vg_v
        self.i = [0.0, 0.0, 0.0]
        self.k = 0
        self.old_timing = old_timing      # MOE as the shell before issue 14 set it
        self._old_moe = 0

    def v_grid(self, t):
        return [self.vg * math.cos(2 * math.pi * 50.0 * t - j * 2 * math.pi / 3) for j in range(3)]

    def _advance(self, t0, dt, moe, ccr, n=8):
        h = dt / n
        for s in range(n):
            vg = self.v_grid(t0 + (s + 0.5) * h)
            if moe:
                vp = [self.vdc * (c / self.arr - 0.5) for c in ccr]
                vn = sum(vp) / 3.0
                self.i = [i + h * ((p - vn) - g - self.R * i) / self.L for i, p, g in zip(self.i, vp, vg)]
            else:
                self.i = [0.0, 0.0, 0.0]

    def period(self, flags):
        """One PWM period: sample, ISR, the plant over the period. Returns (output, MOE
        after the ISR as the plant saw it)."""
        t = self.k * T_PWM
        ci, cg, cv = self.front.codes(tuple(self.i), (0.0, 0.0, 0.0), tuple(self.v_grid(t)))
        out = self.pil.step(ci, cg, cv, flags)
        p = self.pil.period
        moe_before, moe_after = p["moe_before"], p["moe_after"]
        if self.old_timing:               # the old shell: MOE = this ISR's enable, at once
            raw = self.pil.outputs_struct()
            moe_before, moe_after = self._old_moe, int(raw.enable and not raw.fault)
            self._old_moe = moe_after
        t_isr = min(p["isr_end_cycles"] / 168e6, T_PWM)
        self._advance(t, t_isr, moe_before, p["active_ccr"])
        self._advance(t + t_isr, T_PWM - t_isr, moe_after, p["active_ccr"])
        self.k += 1
        return out, moe_after

    def run_until(self, flags, done, limit):
        for _ in range(limit):
            out, moe = self.period(flags)
            if done(out, moe):
                return out, moe
        raise AssertionError(f"not reached in {limit} periods: state {out.state}, fault {out.fault:#x}")


def _to_run(bench, limit=6000):
    """Enable and run until MOE is on in RUN; returns the states seen (in order, no repeats)."""
    seen = []

    def done(out, moe):
        if not seen or seen[-1] != out.state:
            seen.append(out.state)
        assert not moe or out.state == S["RUN"], "MOE outside RUN"
        return moe
    bench.period(0)                       # the enable released first: a held one starts nothing
    bench.run_until(FLAG_ENABLE, done, limit)
    return seen


def test_no_enable_never_sets_moe(cfg, pil):
    """100 ms with the grid present and the enable input released: READY, MOE never set,
    CCRs never leave ARR/2; the input reads inactive through the firmware's pull-down."""
    pil.reset()
    b = Bench(cfg, pil)
    for _ in range(3000):
        out, moe = b.period(0)
        assert out.state == S["READY"] and moe == 0 and out.fault == 0
        assert pil.period["moe_before"] == 0
    port, pin = pil.enable_port, pil.enable_pin
    from host_sim.pil.regs import GPIO_PUPDR, GPIO_PUPD_DOWN
    assert (pil.regs.v[GPIO_PUPDR[port]] >> 2 * pin) & 3 == GPIO_PUPD_DOWN, "active high: pull-down"
    assert pil.firmware_telemetry()["iwdg_reloads"] == 3000


def test_enable_runs_init_sync_run_and_sets_moe(cfg, pil):
    """With the enable: READY -> INIT -> SYNC -> RUN, MOE from the second RUN sample on."""
    pil.reset()
    b = Bench(cfg, pil)
    b.period(0)
    seen = _to_run(b)
    assert seen == [S["READY"], S["INIT"], S["SYNC"], S["RUN"]] or seen == [S["INIT"], S["SYNC"], S["RUN"]]
    assert pil.outputs_struct().enable == 1
    # disabled: MOE off at once or after the STOP ramp, never on again in READY
    out, moe = b.run_until(0, lambda o, m: o.state == S["READY"], 3000)
    assert moe == 0


def test_link_enable(cfg, pil):
    """fw_link_enable = 1 (the operator link) enables with the pin released."""
    pil.reset()
    b = Bench(cfg, pil)
    out, _ = b.period(0)                                   # power-up: nothing enabled (armed)
    assert out.state == S["READY"]
    pil.uc.mem_write(pil._addr("fw_link_enable"), (1).to_bytes(4, "little"))
    out, _ = b.period(0)
    assert out.state == S["INIT"]
    pil.uc.mem_write(pil._addr("fw_link_enable"), (0).to_bytes(4, "little"))
    out, _ = b.run_until(0, lambda o, m: o.state == S["READY"], 10)


def _trip(b):
    """Enable, a few samples, then an overcurrent code: FAULT with the bit recorded."""
    for _ in range(5):
        b.period(FLAG_ENABLE)
    ci = (4095, 4095, 4095)
    out = b.pil.step(ci, (2048,) * 3, (2048,) * 3, FLAG_ENABLE)
    assert out.state == S["FAULT"] and out.fault & F["overcurrent"]
    return out


def test_trip_survives_a_reset_until_acknowledged(cfg, pil):
    pil.reset()
    b = Bench(cfg, pil)
    out = _trip(b)
    rec = pil.backup_record()
    assert rec["valid"] and rec["fault"] == out.fault and rec["isr_count"] == 5
    pil.mcu_reset(cause="pin")                             # the reset button
    rc = pil.reset_cause()
    assert rc["pinrstf"] and not rc["iwdgrstf"] and rc["latched"] == out.fault
    assert pil.backup_record()["reset_cause"] == rc["rcc_csr"] and rc["csr_now"] & 0xFF00_0000 == 0   # RMVF
    b = Bench(cfg, pil)
    for _ in range(300):                                   # enabled all along: FAULT, outputs off
        o, moe = b.period(FLAG_ENABLE)
        assert o.state == S["FAULT"] and o.fault == out.fault and moe == 0
    o, _ = b.period(FLAG_ENABLE | FLAG_RESET)              # the acknowledge (no fault present)
    assert o.state == S["READY"] and o.fault == 0
    assert pil.backup_record()["fault"] == 0 and pil.backup_record()["valid"]
    seen = _to_run(b)                                      # and it runs again
    assert seen[-1] == S["RUN"]
    pil.mcu_reset(cause="pin")                             # a reset now: nothing recorded
    o, _ = Bench(cfg, pil).period(0)
    assert o.state == S["READY"] and o.fault == 0


def test_an_acknowledge_does_not_cancel_a_fresh_break(cfg, pil):
    # a short BKIN pulse in RUN (the hardware clears MOE, the break ISR latches it) and an
    # acknowledge in the same period: the step must still see the break and trip (the
    # acknowledge used to re-arm the latch first, and the next ISR set MOE again in RUN)
    from host_sim.pil.regs import TIM1_BDTR, TIM1_SR, TIM_BDTR_MOE, TIM_SR_BIF
    pil.reset()
    b = Bench(cfg, pil)
    assert _to_run(b)[-1] == S["RUN"]
    for _ in range(50):
        b.period(FLAG_ENABLE)
    v = pil.regs.v
    v[TIM1_SR] = v.get(TIM1_SR, 0) | TIM_SR_BIF
    v[TIM1_BDTR] = v.get(TIM1_BDTR, 0) & ~TIM_BDTR_MOE
    pil._begin()
    pil._call(pil._stub_brk)
    pil._end(0)
    o, moe = b.period(FLAG_ENABLE | FLAG_RESET)
    assert o.state == S["FAULT"] and o.fault & F["break"] and moe == 0
    for _ in range(20):
        o, moe = b.period(FLAG_ENABLE)
        assert o.state == S["FAULT"] and moe == 0
    o, moe = b.period(FLAG_RESET)                        # BKIN inactive: one acknowledge clears it
    assert o.state == S["READY"] and o.fault == 0 and moe == 0


def test_iwdg_reset_is_latched_as_watchdog(cfg, pil):
    pil.reset()
    b = Bench(cfg, pil)
    for _ in range(5):
        b.period(FLAG_ENABLE)
    pil.mcu_reset(cause="iwdg")
    rc = pil.reset_cause()
    assert rc["iwdgrstf"] and rc["latched"] == F["watchdog"]
    b = Bench(cfg, pil)
    o, moe = b.period(FLAG_ENABLE)
    assert o.state == S["FAULT"] and o.fault == F["watchdog"] and moe == 0
    assert pil.backup_record()["fault"] == F["watchdog"]
    pil.mcu_reset(cause="pin")                             # still recorded after another reset
    o, _ = Bench(cfg, pil).period(0)
    assert o.fault == F["watchdog"]
    o, _ = Bench(cfg, pil).period(FLAG_RESET)
    assert o.state == S["READY"] and o.fault == 0


def test_watchdog_is_kept_through_a_second_reset_before_the_first_isr(cfg, pil):
    # RMVF clears IWDGRSTF at boot: the record must hold the watchdog before any ISR runs
    pil.reset()
    b = Bench(cfg, pil)
    for _ in range(5):
        b.period(FLAG_ENABLE)
    pil.mcu_reset(cause="iwdg")
    assert pil.backup_record()["fault"] == F["watchdog"]
    pil.mcu_reset(cause="pin")                             # the reset button, before any ISR
    assert not pil.reset_cause()["iwdgrstf"]
    o, moe = Bench(cfg, pil).period(FLAG_ENABLE)
    assert o.state == S["FAULT"] and o.fault == F["watchdog"] and moe == 0


def test_processor_fault_clears_moe_records_and_resets(cfg, pil):
    """In RUN (MOE on) a HardFault: the handler clears MOE before anything else, records
    mcu_fault with the stacked PC, requests the reset; the firmware comes back in FAULT."""
    pil.reset()
    b = Bench(cfg, pil)
    _to_run(b)
    pil.processor_fault(pc=0x0800_1234, handler="HardFault")
    assert pil.fault_moe == 0
    rec = pil.backup_record()
    assert rec["valid"] and rec["fault"] == F["mcu_fault"] and rec["pc"] == 0x0800_1234
    rc = pil.reset_cause()
    assert rc["sftrstf"] and rc["latched"] == F["mcu_fault"]
    o, moe = Bench(cfg, pil).period(FLAG_ENABLE)
    assert o.state == S["FAULT"] and o.fault == F["mcu_fault"] and moe == 0


def test_power_up_has_no_record(cfg, pil):
    """A power-up (backup SRAM lost): the firmware writes a fresh record, latches nothing."""
    pil.reset()
    rec = pil.backup_record()
    assert rec["valid"] and rec["fault"] == 0 and rec["boots"] == 1
    assert pil.reset_cause()["porrstf"] and pil.reset_cause()["latched"] == 0


def test_step_level_mcu_reset_latches_like_the_sil(cfg):
    from host_sim.pil import PilStep
    from host_sim.sil import CStep
    p, c = PilStep(cfg, "step"), CStep(cfg)
    for f in (0, F["break"] | F["mcu_fault"]):
        p.mcu_reset(f)
        c.mcu_reset(f)
        assert p.state_tuple() == c.state_tuple()
        assert p.step((2048,) * 3, (2048,) * 3, (2048,) * 3, FLAG_ENABLE) == \
            c.step((2048,) * 3, (2048,) * 3, (2048,) * 3, FLAG_ENABLE)


def test_vdc_code_reaches_the_controller(cfg, pil):
    """ADC1's rank 4 (JDR4) is ctrl_in.vdc: the ISR level equals the step level for any code."""
    from host_sim.pil import PilStep
    s = PilStep(cfg, "step", count=False, measure_stack=False)
    pil.reset()
    for code in (0, 1234, 4095, None):
        a = pil.step((2048,) * 3, (2048,) * 3, (2048,) * 3, 0, code)
        b = s.step((2048,) * 3, (2048,) * 3, (2048,) * 3, 0, code)
        assert a == b and a.telemetry[8] == b.telemetry[8]


def test_no_current_glitch_at_enable(cfg, pil, capsys):
    """The converter current over the first 2 ms with MOE on stays small; the old timing (MOE
    set in the ISR that first sees the enabled output, the compare values of ARR/2 still
    active for the rest of that period) gave a step of the grid voltage over the inductor."""
    peaks, steps = {}, {}
    for old in (False, True):
        pil.reset()
        b = Bench(cfg, pil, old_timing=old)
        b.period(0)
        b.run_until(FLAG_ENABLE, lambda o, m: m == 1 and o.state == S["RUN"], 6000)
        steps[old] = peak = max(abs(x) for x in b.i)          # the end of the first period with MOE
        for _ in range(60):
            b.period(FLAG_ENABLE)
            peak = max(peak, *(abs(x) for x in b.i))
        peaks[old] = peak
    with capsys.disabled():
        print(f"\nconverter current at the end of the first MOE period: {steps[False]:.3f} A "
              f"(old MOE timing: {steps[True]:.3f} A); peak over the first 2 ms of RUN: "
              f"{peaks[False]:.3f} A (old: {peaks[True]:.3f} A)")
    # the old step: the grid voltage over L for the rest of the period after the ISR (~10 us here)
    assert steps[True] > 0.2, "the harness must show the old glitch"
    assert steps[False] < steps[True] / 3 and peaks[False] < peaks[True]
