"""The control ISR's static bound (host_sim.pil.bound): the longest path through the
control-flow graph of ADC_IRQHandler and what it calls, against the configured budget and
against the PIL's measured counts; loops are refused."""
from __future__ import annotations

import pytest

from pll_codegen.config import load_config


@pytest.fixture(scope="module")
def img():
    from host_sim.pil import load_image, pil_missing
    if pil_missing():
        pytest.skip(pil_missing())
    from pll_codegen.firmware_build import build_firmware
    return load_image(build_firmware(load_config()).elf)


def test_the_bound_is_within_the_configured_budget(img):
    from host_sim.pil.bound import isr_bound, path_summary
    b = isr_bound(img)
    budget = load_config().budget.isr_instructions_bound_max
    print(f"\nstatic bound: {b.instructions} instructions, {b.cycles} cycles; budget {budget}; "
          f"per function {b.functions}; the longest path by source line: {path_summary(b, 8)}")
    assert b.instructions <= budget
    assert sum(k for _, k, _, _ in b.path) == b.instructions        # the path is the bound
    assert b.functions["ADC_IRQHandler"][0] == b.instructions
    # what the ISR calls (reset_observer is inlined into ctrl_step since the observer task took
    # the observer's state: it only marks a restart); the observer task is not among them
    need = {"ADC_IRQHandler", "ctrl_step", "backup_fault_changed"}
    assert need <= set(b.functions) <= need | {"reset_observer"}


def test_the_observer_task_is_bounded_and_meets_its_deadline(img):
    """PendSV_Handler (the observer task) bounded the same way; with the ISR's bound, the
    worst N periods (N ISRs and one task) fit in N periods at zero wait states."""
    from host_sim.pil.bound import isr_bound
    from host_sim.pil.common import F_CPU_HZ
    cfg = load_config()
    isr, task = isr_bound(img), isr_bound(img, "PendSV_Handler")
    assert "ctrl_observe" in task.functions and "ctrl_observe" not in isr.functions
    n = cfg.ls.decimation
    per = F_CPU_HZ * cfg.ts_s
    load = (n * isr.cycles + task.cycles) / (n * per)
    print(f"\nobserver task bound: {task.instructions} instructions, {task.cycles} cycles; "
          f"with the ISR's bound {100 * load:.1f} % of N = {n} periods")
    assert load < 0.5


def test_the_bound_lies_above_every_measured_isr(img):
    from host_sim.pil.bound import isr_bound
    from pll_codegen.bench import LIMIT_SCENARIO, _pil_in_runner
    from pll_codegen.scenario import parse_scenario
    from host_sim.runner import run_scenario
    b = isr_bound(img)
    made: list = []
    with _pil_in_runner(made):
        run_scenario(load_config(), parse_scenario(LIMIT_SCENARIO), "pil-isr")
    step = made[-1].impl
    assert max(step.s_insns) <= b.instructions
    # and in cycles (zero wait states, the same cycle table and refill)
    c = step.cost_summary()
    assert c["isr_cycles_est_max"] <= b.cycles


def test_blocks_cover_each_function_once(img):
    from host_sim.pil.bound import _blocks
    from host_sim.pil.cycles import CycleModel, cycle_table
    m = CycleModel()
    t = cycle_table(img, m)
    for name in ("ADC_IRQHandler", "ctrl_step", "backup_fault_changed", "PendSV_Handler", "ctrl_observe"):
        blocks = _blocks(img, name, t, m)
        assert sum(b.n for b in blocks.values()) == img.function(name).instruction_count, name
        f = img.function(name)
        for b in blocks.values():
            for a, _ in b.succ:
                assert f.addr <= a < f.end and a in blocks, (name, hex(a))
        # every cbz/cbnz has both its edges: the target (taken) and the fall-through
        for ins in f.instructions:
            if ins.mnemonic.startswith(("cbz", "cbnz")):
                blk = next(b for b in blocks.values() if b.start <= ins.addr < b.end)
                target = int(ins.operands.split(",")[1].split()[0], 16)
                assert (target, True) in blk.succ and len(blk.succ) == 2 and not blk.ret, (name, hex(ins.addr))


def test_a_loop_is_refused_not_guessed(img):
    from host_sim.pil.bound import isr_bound
    from host_sim.pil.common import PilError
    with pytest.raises(PilError, match="loop"):
        isr_bound(img, root="delay_cycles")                    # a busy loop: no trip count known
    with pytest.raises(PilError, match="no function"):
        isr_bound(img, root="nonexistent")


def test_the_bench_runs_take_every_path_class_and_stay_below_the_bound(img):
    from host_sim.pil.bound import isr_bound
    from host_sim.runner import run_scenario
    from pll_codegen.bench import CLASSES_SCENARIO, LIMIT_SCENARIO, _pil_in_runner, isr_classes
    from pll_codegen.scenario import parse_scenario
    b = isr_bound(img)
    seen = {}
    for scn in (LIMIT_SCENARIO, CLASSES_SCENARIO):
        made: list = []
        with _pil_in_runner(made):
            r = run_scenario(load_config(), parse_scenario(scn), "pil-isr")
        for k, v in isr_classes(made[-1].impl, r.data).items():
            if v is not None:
                seen[k] = max(v, seen.get(k, 0))
    assert set(seen) == {"calibration_end", "fault", "reset", "limit", "run"}, seen
    assert all(0 < v <= b.instructions for v in seen.values()), (seen, b.instructions)
