"""Processor in the loop: the firmware ELF's own code on an emulated Cortex-M4.

:class:`PilStep` loads the image that :func:`pll_codegen.firmware_build.build_firmware`
linked for a configuration into `unicorn <https://www.unicorn-engine.org>`_ (ARM,
Thumb, M-class, CPU model Cortex-M4) and offers the interface of
:class:`host_sim.sil.CStep` (``step``, ``set_reference``, ``reset``,
``state_tuple``), so :class:`host_sim.adapters.IntegerAdapter` drives it in the
closed loop like the host build. Two levels:

``level="step"``
    ``ctrl_step(state, in, out)`` is called as a function (AAPCS: r0-r2, return to
    a trampoline) on a ``ctrl_state_t`` / ``ctrl_input_t`` / ``ctrl_output_t`` that
    this module allocates in SRAM. ``ctrl_init`` starts it. The layouts come from
    the cffi declaration of :mod:`host_sim.sil` (plain integer types: the x86-64
    and the ARM EABI layouts agree) and are checked against the ELF's DWARF.

``level="isr"``
    The whole firmware runs: the reset handler from the vector table (``.data``
    copy, ``.bss`` clear, clock, DWT, ``control_init`` -> ``ctrl_init``, GPIO,
    TIM1, ADC, IWDG) up to ``main``'s idle loop, then, once per sample, the
    handler of IRQ 18 (``ADC_IRQHandler``, taken from the vector table) against
    a model of the registers it touches: ``ADCx_SR`` reads JEOC set (rc_w0),
    ``ADCx_JDR1..4`` hold the sample's codes (rank 1 converter current, 2 grid
    current, 3 PCC voltage; ADC1..3 = phases a..c; rank 4: the DC link on ADC1, the
    PCC voltage again on ADC2/3), writes of ``TIM1_CCR1..3`` and
    ``TIM1_BDTR`` are the outputs (``enable`` = MOE). The state, fault word and
    telemetry are read from the firmware's ``fw_ctrl_out``. A ``CTRL_IN_BREAK``
    input flag is BKIN held active for the sample: ``TIM1_SR.BIF`` is set, MOE is
    forced off, and the break handler (IRQ 24, higher priority) runs first, as on
    the chip; ``CTRL_IN_RESET`` is the fault acknowledge (``fw_reset_request``);
    ``CTRL_IN_ENABLE`` drives the enable input pin (``board.enable_pin``) to its active
    level, without it the pin reads what the firmware's pull gives. The backup SRAM
    and ``RCC_CSR``'s reset flags survive :meth:`PilStep.mcu_reset` (a reboot from the
    reset vector, cause "pin", "iwdg" or "software"); :meth:`PilStep.backup_record`,
    :meth:`PilStep.reset_cause` read what the firmware recorded and found;
    :meth:`PilStep.processor_fault` runs the HardFault handler on a made-up frame up to
    its reset request. :attr:`PilStep.period` says, per PWM period, which compare
    values were active and when MOE changed (the preload of TIM1).
    ``set_reference`` writes the firmware's ``ctrl_state`` (the firmware itself
    never changes its references: ``ctrl_set_reference`` is not even linked).

Cost
----
A ``UC_HOOK_BLOCK`` over flash sees every translation block an invocation executes
(start, size); a table built from ``arm-none-eabi-objdump -d`` gives every address
its instruction, hence per block the instruction count and an estimated cycle count
(:class:`CycleModel`). A taken branch is recognised when the next block does not
start at the branch's fall-through address. Reported per invocation: instructions,
estimated cycles; over a run: mean, worst case and the CPU load
``worst cycles / (f_cpu / f_pwm)`` (:meth:`PilStep.cost_summary`).
:meth:`PilStep.profile` attributes the executed instructions to the (inlined) C
functions through the DWARF inline tree.

"Instructions" are the instructions issued, including those of IT blocks whose
condition failed (each takes a cycle on the M4); unicorn's per-instruction hook
skips those, so its count is a little lower (tests/test_pil.py checks that this is
the only difference).

Speed: a Python block hook costs about 0.5 us per block (a ctypes call) and a control
step executes about 550 blocks. The default hook is therefore compiled (the source
is ``host_sim/pil/pil_hook.c``, built with the host compiler through cffi like the SIL) and
registered with ``uc_hook_add`` directly: a few nanoseconds per block. Measured on
the development machine: about 60-100 us per step, i.e. a PIL closed-loop run of
0.5 s (15000 samples) in about 2-3 s, the 2.5 s ``paper_vg_step`` at the ISR level in
about 11 s (real-time factor about 0.23). ``native=False`` keeps the Python hook
(the reference the compiled one is tested against); ``count=False`` removes the hook.
``flash_stats=True`` adds a memory-read hook on flash (data reads: literal pools,
the sin/atan tables) for the D-cache model; it roughly doubles the time per step.

Cycle model (Cortex-M4 TRM r0p1, table 3-1)
----------------------------------------------------------------------------
* data processing, shifts, MOV/MVN, CMP/TST, CLZ, UBFX/SBFX, UXT/SXT, SSAT/USAT,
  MUL, SMULL/UMULL/SMLAL/UMLAL (single cycle on the M4), IT, NOP, CPSID/CPSIE: 1;
  MLA/MLS: 2;
* SDIV/UDIV: 2-12 with early termination; counted as the worst case, 12
  (``division_cycles``). The number of divisions per invocation is reported, so
  the overestimate is bounded by 10 cycles per division;
* single loads (LDR, LDRB/H, LDRSB/H): 2, or 1 when the previous instruction of
  the block is a single load/store whose destination is not this load's base
  register (address/data phase pipelining); single stores: 1 (write buffer);
  LDRD: 3, STRD: 2; LDM/STM/PUSH/POP: 1 + N registers;
* branches (B, BL, BX, BLX, CBZ/CBNZ, POP/LDM with PC, LDR PC): 1 when not
  taken, 1 + P when taken, P = pipeline refill, 1-3 cycles; ``branch_refill``
  = 2 is the nominal value, the low/high bounds use 1 and 3; TBB/TBH 2 + P;
* exception entry 12 and return 10 cycles (basic frame; the fixed-point ISR
  never touches the FPU, so lazy stacking writes no FP registers), added to
  every ISR-level invocation (``exception_cycles``);
* zero wait states in the main figures (``isr_cycles_est_*``, ``cpu_load_est_pct``).
  The STM32F407 flash needs 5 wait states at 168 MHz. The ART accelerator hides
  them when the fetch hits its I-cache (64 lines of 128 bits = 1 KiB) or the
  prefetch buffer (sequential code: the next 128-bit line, 5-8 Thumb instructions,
  is fetched while the current one executes; PRFTEN is set by the firmware on every
  revision but A, and the emulated DBGMCU_IDCODE says revision Z unless told), and its D-cache
  (8 lines of 128 bits) serves literal pools and constant tables. A miss costs up to
  5 cycles per 128-bit line. ``ctrl_step`` is about 16 KiB of straight-line code and
  one ISR fetches several hundred distinct lines, far more than the I-cache holds, so
  every ISR starts mostly cold. The compiled hook therefore also runs a model of the
  ART caches (fully associative, LRU, kept across invocations; the associativity is
  an assumption): ``isr_cycles_art_noprefetch_*`` = cycles + 5 x every I-cache miss
  (prefetch off); ``isr_cycles_art_prefetch_*`` = cycles + 5 x the misses that do not
  continue the previous line (prefetch on, sequential misses fully hidden: optimistic);
  with ``flash_stats`` the D-cache misses are added to both. The truth on the chip lies
  between ``isr_cycles_est`` and these; measure with the firmware's own DWT counter
  (``fw_telemetry.isr_cycles_max``) on the board.

The ISR level also reads the firmware's own cycle measurement: ``DWT_CYCCNT``
returns the running estimate (cycles of the blocks executed so far, up to the end
of the current block), so ``fw_telemetry.isr_cycles`` is the model's figure
between the ISR's two reads.

Package layout
--------------
* :mod:`host_sim.pil.machine`: :class:`PilStep`, the emulated machine and its ISR runner;
* :mod:`host_sim.pil.cycles`: the cycle table and :class:`CycleModel`;
* :mod:`host_sim.pil.regs`: the memory map and the register model (addresses from the
  firmware's ``stm32f407_regs.h``);
* :mod:`host_sim.pil.layout`: ``ctrl_input_t`` / ``ctrl_output_t`` as packed in memory;
* :mod:`host_sim.pil.hook`: the compiled block hook;
* :mod:`host_sim.pil.common`: :class:`PilError`, :func:`pil_missing`.

The ELF itself is read by :class:`pll_codegen.elf.ElfImage` (:func:`load_image`), the
reader the firmware checks use too.
"""
from __future__ import annotations

from pll_codegen.elf import load_image

from .common import F_CPU_HZ, PilError, pil_missing
from .cycles import CycleModel, Insn, classify, cycle_table
from .layout import CTRL_IN_BREAK, CTRL_IN_ENABLE, CTRL_IN_RESET
from .machine import PilStep, make_pil_adapter, pil_cost_summary

__all__ = ["CycleModel", "PilStep", "PilError", "make_pil_adapter", "pil_cost_summary", "pil_missing",
           "F_CPU_HZ", "Insn", "classify", "cycle_table", "load_image", "CTRL_IN_BREAK", "CTRL_IN_RESET", "CTRL_IN_ENABLE"]
