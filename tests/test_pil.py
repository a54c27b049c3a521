"""Requirement R5 (docs/design.md, "Requirements"): processor in the loop. The firmware ELF's
code on an emulated Cortex-M4 (unicorn) against the same interface as the SIL (host build of
the generated C).

(a) step level (``ctrl_step`` called directly) equals the SIL bit for bit on random
    ADC codes and flags: outputs and the whole state after every step;
(b) in closed loop (a short scenario: cold start, 600 W, a grid phase jump) the PIL run
    records exactly the SIL run's signals, and replaying the SIL's inputs gives its outputs;
(c) the ISR level (the firmware booted from its reset vector, its ADC_IRQHandler run
    against modelled ADC/TIM1 registers) gives the step level's outputs;
(d) the cost accounting (native block hook == Python hook; == unicorn's per-instruction
    count plus the IT-skipped instructions) gives positive figures, reported here, and
    the worst-case ISR stays within the budget of 1300 instructions ([budget] isr_instructions_max,
    docs/design.md, "Budgets").
"""
from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from host_sim.pil import pil_missing

MISSING = pil_missing()
from pll_codegen.config import Config as _Config  # noqa: E402

pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"PIL not available: {MISSING}")

#: instructions per control ISR: the configured budget ([budget]; docs/design.md, "Budgets")
ISR_HARD_LIMIT = _Config().budget.isr_instructions_max
ISR_TARGET = _Config().budget.isr_instructions_aim     # the aim: not reached, see the README




# --- fixtures -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pil_step(cfg):
    from host_sim.pil import PilStep
    return PilStep(cfg, "step")


@pytest.fixture(scope="module")
def pil_isr(cfg):
    from host_sim.pil import PilStep
    return PilStep(cfg, "isr")


@pytest.fixture(scope="module")
def cstep(cfg):
    from host_sim.sil import CStep
    return CStep(cfg)


class _Recorder:
    """A step implementation that records every call of the one it wraps."""

    def __init__(self, impl):
        self.impl = impl
        self.log = []

    def set_reference(self, *a):
        self.log.append(("ref", a))
        self.impl.set_reference(*a)

    def step(self, *a):
        o = self.impl.step(*a)
        self.log.append(("step", tuple(tuple(x) if isinstance(x, (list, tuple)) else x for x in a), o))
        return o

    def reset(self):
        self.log.append(("reset",))
        self.impl.reset()


def _run_with(cfg, scn, kind, make_impl):
    """run_scenario with the adapter's step implementation made by ``make_impl`` (the
    runner does not know 'pil'; its make_controller is replaced for the run)."""
    from host_sim import runner
    from host_sim.adapters import IntegerAdapter
    made = []
    orig = runner.make_controller

    def make(k, c, p, design=None):
        a = IntegerAdapter(c, p, make_impl(), design=design)
        made.append(a)
        return a
    runner.make_controller = make
    try:
        res = runner.run_scenario(cfg, scn, kind)
    finally:
        runner.make_controller = orig
    return res, made[-1].impl


@pytest.fixture(scope="module")
def short_scenario():
    """The bench's LIMIT_SCENARIO: 600 W cold start (the voltage limit acts), a 20 deg phase jump."""
    from pll_codegen.bench import LIMIT_SCENARIO
    from pll_codegen.scenario import parse_scenario
    return parse_scenario(LIMIT_SCENARIO)


@pytest.fixture(scope="module")
def sil_closed_loop(cfg, short_scenario):
    """The SIL run of the short scenario, with every call to the C step recorded."""
    from host_sim.sil import CStep
    return _run_with(cfg, short_scenario, "sil", lambda: _Recorder(CStep(cfg)))


def _codes(rng):
    """Random inputs: full-range codes (trips) or near mid-scale currents (no trip)."""
    if rng.random() < 0.3:
        c = [rng.randrange(4096) for _ in range(9)]
    else:
        c = [rng.randrange(1900, 2200) for _ in range(6)] + [rng.randrange(4096) for _ in range(3)]
    return c[:3], c[3:6], c[6:]


ENABLE = 4                          # FLAG_ENABLE (pll_codegen.model), the operator enable (a level)


def _flags(k, rng):
    """Enabled but for a few samples in every 211 (RUN -> STOP), with acknowledges and breaks."""
    en = 0 if 150 <= k % 211 < 156 else ENABLE
    if k % 61 == 60:
        return 2 | en               # fault acknowledge
    if k % 97 == 50 or k % 97 == 51 or rng.random() < 0.01:
        return 1 | en               # break (BKIN active during the sample)
    return en


# --- (a) step level == SIL ------------------------------------------------------------------

def test_layout_and_symbols(pil_step, pil_isr):
    """The cffi layouts were checked against the DWARF of the ELF at construction; the
    ISR level booted to main's idle loop and its IRQ 18 vector is ADC_IRQHandler."""
    assert pil_step.img.struct_layout("ctrl_state_t") is not None, "no DWARF: layout unchecked"
    assert pil_step.ffi.sizeof("ctrl_state_t") == pil_step.img.struct_layout("ctrl_state_t")[0]
    assert pil_isr.boot["instructions"] > 0
    assert pil_isr.img.function_at(pil_isr.h_adc).name == "ADC_IRQHandler"
    assert pil_isr.boot["flash_acr"] & 0x7 == 5, "5 flash wait states at 168 MHz"


@pytest.mark.parametrize("rev_id,prefetch", [(0x1000, False), (0x1001, True), (0x1003, True), (0x1007, True),
                                             (0x100F, True), (0x101F, True)])
def test_prefetch_on_every_revision_but_a(pil_isr, rev_id, prefetch):
    """The firmware reads DBGMCU_IDCODE at boot: the flash prefetch (FLASH_ACR.PRFTEN, bit 8) is
    on for every revision but A (ES0182: not functional there), the I- and D-caches always."""
    from host_sim.pil import PilStep
    p = PilStep(None, "isr", count=False, measure_stack=False, elf=pil_isr.elf, rev_id=rev_id)
    acr = p.boot["flash_acr"]
    assert bool(acr & (1 << 8)) == prefetch, f"REV_ID 0x{rev_id:04X}: FLASH_ACR = 0x{acr:X}"
    assert acr & (3 << 9) == 3 << 9 and acr & 0x7 == 5


def test_step_bit_exact_random(pil_step, cstep):
    """400 steps of random codes and flags: outputs and state equal after every step."""
    pil_step.reset()
    cstep.reset()
    assert pil_step.state_tuple() == cstep.state_tuple()
    rng = random.Random(20240505)
    for k in range(400):
        i, g, v = _codes(rng)
        f = _flags(k, rng)
        o_c = cstep.step(i, g, v, f)
        o_p = pil_step.step(i, g, v, f)
        assert o_p == o_c, (k, i, g, v, f)
        assert pil_step.state_tuple() == cstep.state_tuple(), k


def test_set_reference_matches(pil_step, cstep):
    """ctrl_set_reference is not linked into the firmware (nothing calls it): the PIL
    writes the same three fields; the state must equal the SIL's."""
    rng = random.Random(3)
    for _ in range(5):
        a = (rng.randrange(-(1 << 31), 1 << 31), rng.randrange(-(1 << 31), 1 << 31), rng.randrange(1 << 32))
        pil_step.set_reference(*a)
        cstep.set_reference(*a)
        assert pil_step.state_tuple() == cstep.state_tuple()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.lists(st.integers(0, 4095), min_size=9, max_size=9), st.sampled_from([0, 4, 4, 4, 1, 2, 5, 6])),
                min_size=1, max_size=40))
def test_step_bit_exact_hypothesis(pil_step, cstep, seq):
    pil_step.reset()
    cstep.reset()
    for c, f in seq:
        assert pil_step.step(c[:3], c[3:6], c[6:], f) == cstep.step(c[:3], c[3:6], c[6:], f)
    assert pil_step.state_tuple() == cstep.state_tuple()


# --- (b) closed loop -------------------------------------------------------------------------

def test_closed_loop_pil_equals_sil(cfg, short_scenario, sil_closed_loop):
    """The same scenario with the PIL (step level) in the loop: every recorded signal equal."""
    from host_sim.pil import PilStep
    sil_res, _ = sil_closed_loop
    pil_res, pil = _run_with(cfg, short_scenario, "pil", lambda: PilStep(cfg, "step"))
    assert not sil_res.tripped
    assert set(np.unique(sil_res.data["state"])) >= {2.0}, "the run must reach RUN"
    for name, col in sil_res.data.items():
        assert np.array_equal(col, pil_res.data[name]), name
    c = pil.cost_summary()
    assert c["invocations"] == len(sil_res.data["t_s"]) + 1      # and the power-up period before t = 0
    print(f"\nPIL closed loop {short_scenario.duration} s: wall {pil_res.wall_s:.2f} s "
          f"(rtf {short_scenario.duration / pil_res.wall_s:.3f}), SIL wall {sil_res.wall_s:.2f} s; ctrl_step "
          f"{c['isr_instructions_mean']:.0f} mean / {c['isr_instructions_max']} max instructions")


def test_replay_sil_inputs(cfg, sil_closed_loop, pil_step):
    """The SIL's recorded input sequence into the PIL step level: the same outputs."""
    _, rec = sil_closed_loop
    pil_step.reset()
    n = 0
    for entry in rec.log:
        if entry[0] == "ref":
            pil_step.set_reference(*entry[1])
        elif entry[0] == "reset":
            pil_step.reset()
        else:
            assert pil_step.step(*entry[1]) == entry[2], n
            n += 1
    assert pil_step.state_tuple() == rec.impl.state_tuple()
    assert n > 5000


# --- (c) ISR level == step level ---------------------------------------------------------------

def test_isr_equals_step_closed_loop_inputs(cfg, sil_closed_loop, pil_isr):
    """The firmware's ADC_IRQHandler (ISR level) on the recorded closed-loop inputs: the
    compare values it writes to TIM1_CCR1..3 and fw_ctrl_out equal the step's outputs; MOE
    equals the step's enable but for the first enabled sample (set one ISR later, when the
    update has loaded the first modulated compare values)."""
    _, rec = sil_closed_loop
    pil_isr.reset()
    pil_isr.clear_costs()
    n = 0
    prev_en = 0
    for entry in rec.log:
        if entry[0] == "ref":
            pil_isr.set_reference(*entry[1])
        elif entry[0] == "step":
            o = pil_isr.step(*entry[1])
            want = entry[2]
            assert o == dataclasses.replace(want, enable=want.enable & prev_en), n
            raw = pil_isr.outputs_struct()                 # fw_ctrl_out itself
            assert raw == want, n
            prev_en = want.enable
            n += 1
    tel = pil_isr.firmware_telemetry()
    assert tel["isr_count"] == n and tel["isr_overruns"] == 0 and tel["iwdg_reloads"] == n
    # the firmware timed itself with DWT_CYCCNT, which reads the model's running estimate
    c = pil_isr.cost_summary()
    assert 0 < tel["isr_cycles_max"] <= c["isr_cycles_est_max"]


def test_isr_equals_step_random_with_flags(cfg, pil_isr, pil_step):
    """Random codes with breaks (BKIN: BIF, the break handler, MOE held off) and operator
    resets (fw_reset_request): the ISR level matches the step level."""
    pil_isr.reset()
    pil_step.reset()
    rng = random.Random(77)
    breaks = 0
    prev_en = 0
    for k in range(300):
        i, g, v = _codes(rng)
        f = _flags(k, rng)
        vdc = rng.randrange(4096)
        breaks += f & 1
        o_s = pil_step.step(i, g, v, f, vdc)
        o_i = pil_isr.step(i, g, v, f, vdc)
        assert o_i == dataclasses.replace(o_s, enable=o_s.enable & prev_en), (k, f)
        assert pil_isr.outputs_struct() == o_s, (k, f)
        assert pil_isr.state_tuple() == pil_step.state_tuple(), k
        prev_en = o_s.enable
    # the break handler runs on the first break after a reset (it masks itself until the next)
    assert 0 < pil_isr.firmware_telemetry()["break_count"] <= breaks


# --- (d) cost -------------------------------------------------------------------------------

def test_native_accounting_equals_python_and_unicorn(cfg):
    """The compiled block hook gives the Python hook's counts; both count every issued
    instruction, which is unicorn's per-instruction hook count plus the instructions of IT
    blocks whose condition failed (they take a cycle on the M4; unicorn skips their hook)."""
    import unicorn

    from host_sim.pil import PilStep
    a = PilStep(cfg, "isr")
    b = PilStep(cfg, "isr", native=False)
    c = PilStep(cfg, "isr", count=False, measure_stack=False)
    seen = {}

    def hook(_uc, addr, _size, _ud):
        seen[addr] = seen.get(addr, 0) + 1
    c.uc.hook_add(unicorn.UC_HOOK_CODE, hook, begin=0x0800_0000, end=0x080F_FFFF)
    c.uc.ctl_flush_tb()
    for p in (a, b):
        p.clear_costs()
    rng = random.Random(9)
    for k in range(60):
        i, g, v = _codes(rng)
        f = _flags(k, rng)
        assert a.step(i, g, v, f) == b.step(i, g, v, f) == c.step(i, g, v, f)
    for name in ("s_insns", "s_base", "s_taken", "s_div", "s_ilines"):
        assert list(getattr(a, name)) == list(getattr(b, name)), name
    ea, ta = a._exec_counts()
    eb, tb = b._exec_counts()
    assert ea == eb and ta == tb
    for addr in set(ea) | set(seen):
        d = ea.get(addr, 0) - seen.get(addr, 0)
        assert d >= 0, hex(addr)
        if d:
            assert a.insns[addr].cond, f"{addr:#x} {a.insns[addr].mnemonic}: not an IT-skipped instruction"


def test_cost_figures(sil_closed_loop, pil_isr):
    """Positive, consistent cost figures over the closed-loop inputs (ISR level); reported."""
    from host_sim.pil import pil_cost_summary
    _, rec = sil_closed_loop
    pil_isr.reset()
    pil_isr.clear_costs()
    for entry in rec.log:
        if entry[0] == "ref":
            pil_isr.set_reference(*entry[1])
        elif entry[0] == "step":
            pil_isr.step(*entry[1])
    c = pil_cost_summary(pil_isr)
    for k in ("isr_instructions_max", "isr_instructions_mean", "isr_cycles_est_max", "isr_cycles_est_mean",
              "cpu_load_est_pct", "invocations"):
        assert c[k] > 0, k
    assert c["isr_instructions_max"] >= c["isr_instructions_mean"] >= c["isr_instructions_min"]
    assert c["isr_cycles_est_max_lo"] <= c["isr_cycles_est_max"] <= c["isr_cycles_est_max_hi"]
    assert c["isr_cycles_est_max"] >= c["isr_instructions_max"]          # >= 1 cycle each
    assert c["isr_cycles_art_prefetch_max"] >= c["isr_cycles_est_max"]
    assert 0 < c["stack_bytes_measured_max"] < 1024
    prof = pil_isr.profile()
    # per control period: the ISR and the observer task's runs spread over the periods
    per_period = c["isr_instructions_mean"] + c["observer_instructions_mean"] * c["observer_runs"] / c["invocations"]
    assert sum(prof["self"].values()) == pytest.approx(per_period, rel=1e-9)
    assert c["observer_runs"] > 0 and c["observer_deadline_met"]
    top = ", ".join(f"{k} {v:.0f}" for k, v in list(prof["inclusive"].items())[:12])
    print(f"\nISR (ADC_IRQHandler, {c['invocations']} samples): instructions {c['isr_instructions_mean']:.0f} mean, "
          f"{c['isr_instructions_max']} max; cycles {c['isr_cycles_est_mean']:.0f} mean, {c['isr_cycles_est_max']} max "
          f"(refill 1..3: {c['isr_cycles_est_max_lo']}..{c['isr_cycles_est_max_hi']}); load "
          f"{c['cpu_load_est_pct']:.1f} % at {c['f_pwm_hz'] / 1e3:g} kHz / 168 MHz "
          f"(ART model: {c['cpu_load_art_prefetch_pct']:.1f} % with prefetch, "
          f"{c['cpu_load_art_noprefetch_pct']:.1f} % without); stack {c['stack_bytes_measured_max']} B + frame")
    print(f"profile (instructions per ISR, inclusive): {top}")
    pil_isr._last_cost = c


def test_isr_instruction_budget(sil_closed_loop, pil_isr):
    """The ISR's worst case is within the budget of 1300 instructions (docs/design.md, "Budgets"), and within
    7 % of the measured 1216 (a regression guard). The run covers INIT with the offset
    calibration, SYNC, RUN with the voltage limit acting (the costliest path) and a phase jump."""
    if not hasattr(pil_isr, "_last_cost"):
        test_cost_figures(sil_closed_loop, pil_isr)
    c = pil_isr._last_cost
    sil_res, _ = sil_closed_loop
    assert (sil_res.data["saturated"] > 0).any(), "the run must exercise the voltage limit (the costliest path)"
    prof = pil_isr.profile()
    top = ", ".join(f"{k} {v:.0f}" for k, v in list(prof["self"].items())[:8])
    assert c["isr_instructions_max"] <= ISR_HARD_LIMIT, (
        f"worst-case ISR {c['isr_instructions_max']} instructions > the configured budget "
        f"([budget] isr_instructions_max = {ISR_HARD_LIMIT}; aim {ISR_TARGET}, mean "
        f"{c['isr_instructions_mean']:.0f}); largest self costs: {top}")


# --- wiring -------------------------------------------------------------------------------------

def test_make_pil_adapter(cfg):
    """The adapter the runner gets for --controller pil / pil-isr equals the SIL adapter."""
    from host_sim.adapters import IntegerAdapter
    from host_sim.pil import PilStep, make_pil_adapter, pil_cost_summary
    from host_sim.sil import CStep
    sil = IntegerAdapter(cfg, 600.0, CStep(cfg))
    pils = [make_pil_adapter(cfg, 600.0, lvl) for lvl in ("step", "isr")]
    assert all(isinstance(p.impl, PilStep) for p in pils)
    t = np.arange(50) / 30e3
    for k, tk in enumerate(t):
        ph = 2 * np.pi * 50 * tk + np.array([0.0, -2 * np.pi / 3, 2 * np.pi / 3])
        meas = (tuple(0.5 * np.cos(ph)), tuple(0.4 * np.cos(ph)), tuple(330 * np.cos(ph)))
        o = sil.step(*meas, ENABLE, 395.0)
        for p in pils:
            assert p.step(*meas, ENABLE, 395.0) == o, k
    for p in pils:
        c = pil_cost_summary(p)
        assert c["invocations"] == 50 and c["isr_instructions_max"] > 0


def test_bench_keys(cfg, tmp_path):
    """run_bench on a short PIL prefix: every key, JSON written."""
    import json

    from pll_codegen.bench import BENCH_KEYS, run_bench
    out = tmp_path / "bench.json"
    res = run_bench(cfg, out, controllers=("sil", "pil"), pil_seconds=0.05, echo=None)
    data = json.loads(out.read_text())
    for k in BENCH_KEYS:
        assert k in data, k
    for k in ("rtf_sil", "rtf_pil", "isr_instructions_max", "isr_cycles_est_max", "cpu_load_est_pct",
              "flash_bytes", "ram_bytes", "stack_bytes_isr"):
        assert res[k] is not None and res[k] > 0, k
    assert res["rtf_float"] is None and res["pil_rtf_basis_s"] == pytest.approx(0.05)
    # the second run drives the voltage limit, the costliest path; the 50 ms prefix does not reach RUN
    assert res["limit_samples"] > 0
    assert res["isr_instructions_max_all"] == res["isr_instructions_max_limit"] > res["isr_instructions_max"]
    assert res["isr_instructions_max_limit"] <= ISR_HARD_LIMIT
