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
    ``ADCx_JDR1..3`` hold the sample's codes (rank 1 converter current, 2 grid
    current, 3 PCC voltage; ADC1..3 = phases a..c), writes of ``TIM1_CCR1..3`` and
    ``TIM1_BDTR`` are the outputs (``enable`` = MOE). The state, fault word and
    telemetry are read from the firmware's ``fw_ctrl_out``. A ``CTRL_IN_BREAK``
    input flag is BKIN held active for the sample: ``TIM1_SR.BIF`` is set, MOE is
    forced off, and the break handler (IRQ 24, higher priority) runs first, as on
    the chip; ``CTRL_IN_RESET`` is the operator's ``fw_reset_request``.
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
is ``_ACCT_SRC``, built with the host compiler through cffi like the SIL) and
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
  is fetched while the current one executes; PRFTEN is set by the firmware on
  revision Z only, and the emulated DBGMCU_IDCODE says revision Z), and its D-cache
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
"""
from __future__ import annotations

import bisect
import re
import shutil
import struct
import weakref
from array import array
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from pll_codegen.config import Config
from pll_codegen.elf import ElfImage, load_image, register_list
from pll_codegen.emit import STATE_FIELDS
from pll_codegen.fixed_model import FixedOutput

__all__ = ["CycleModel", "PilStep", "PilError", "make_pil_adapter", "pil_cost_summary",
           "pil_missing", "F_CPU_HZ"]

F_CPU_HZ = 168e6

FLASH_BASE, FLASH_SIZE = 0x0800_0000, 0x10_0000
SRAM_BASE, SRAM_SIZE = 0x2000_0000, 0x2_0000
CCM_BASE, CCM_SIZE = 0x1000_0000, 0x1_0000
PERIPH_BASE, PERIPH_SIZE = 0x4000_0000, 0x3_0000      # APB1, APB2, AHB1 (up to 0x4002_FFFF)
PPB_BASE, PPB_SIZE = 0xE000_0000, 0x10_0000           # ITM, DWT, SCS (NVIC, SCB), DBGMCU
TRAMP_BASE, TRAMP_SIZE = 0x1FFF_0000, 0x1000          # system memory: the return trampoline
STOP = TRAMP_BASE + 0x100                             # magic return address (nop; nop)

# registers the model gives a behaviour (RM0090; stm32f407_regs.h)
RCC_CR, RCC_PLLCFGR, RCC_CFGR = 0x4002_3800, 0x4002_3804, 0x4002_3808
FLASH_ACR = 0x4002_3C00
IWDG_KR, IWDG_SR = 0x4000_3000, 0x4000_300C
TIM1 = 0x4001_0000
TIM1_DIER, TIM1_SR, TIM1_CCR1, TIM1_BDTR = TIM1 + 0x0C, TIM1 + 0x10, TIM1 + 0x34, TIM1 + 0x44
ADC_BASES = (0x4001_2000, 0x4001_2100, 0x4001_2200)   # ADC1..3: phases a, b, c
ADC_SR_JEOC, ADC_SR_JSTRT = 1 << 2, 1 << 3
TIM_SR_BIF, TIM_DIER_BIE, TIM_BDTR_MOE = 1 << 7, 1 << 7, 1 << 15
DWT_CYCCNT = 0xE000_1004
DBGMCU_IDCODE = 0xE004_2000
#: DEV_ID 0x413 (STM32F405/407), REV_ID 0x1001 (revision Z: the firmware turns the prefetch on)
IDCODE_VALUE = 0x1001_6413
CTRL_IN_BREAK, CTRL_IN_RESET = 1 << 0, 1 << 1
ADC_IRQ, BREAK_IRQ = 18, 24

_COND = ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al")
_COND_RE = "(?:" + "|".join(_COND) + ")"


class PilError(RuntimeError):
    """The emulated firmware did something the PIL cannot go on from (fault, runaway)."""


def pil_missing() -> str | None:
    """None when the PIL can run here, else the reason (for skips and messages)."""
    try:
        import unicorn  # noqa: F401
        import elftools  # noqa: F401
    except ImportError as e:  # pragma: no cover - depends on the environment
        return f"PIL needs unicorn and pyelftools (pip install 'pll-codegen[pil]'): {e}"
    from pll_codegen.firmware_build import toolchain_missing
    missing = toolchain_missing()
    if missing:
        return missing
    if not shutil.which("arm-none-eabi-objdump"):
        return "arm-none-eabi-objdump not found (binutils-arm-none-eabi)"
    return None


# --- the cycle table ------------------------------------------------------------------------

@dataclass(frozen=True)
class CycleModel:
    """Per-instruction cycle estimates of the Cortex-M4 (see the module docstring)."""
    branch_refill: int = 2        #: P, pipeline refill of a taken branch (1-3)
    division_cycles: int = 12     #: SDIV/UDIV (2-12, early termination): worst case
    load_cycles: int = 2
    load_pipelined_cycles: int = 1
    store_cycles: int = 1
    exception_entry_cycles: int = 12
    exception_exit_cycles: int = 10
    flash_wait_states: int = 5    #: at 168 MHz, cost of an ART miss per 128-bit line

    @property
    def exception_cycles(self) -> int:
        return self.exception_entry_cycles + self.exception_exit_cycles


_MUL1 = {"mul", "smull", "umull", "smlal", "umlal", "umaal", "smulbb", "smulbt", "smultb", "smultt",
         "smulwb", "smulwt", "smmul", "smmulr", "smlabb", "smlabt", "smlatb", "smlatt", "smlawb", "smlawt",
         "smlad", "smladx", "smlsd", "smuad", "smusd", "smmla", "smmls", "smlald", "smlsld", "smlalbb"}
_LOADS = {"ldr", "ldrb", "ldrh", "ldrsb", "ldrsh", "ldrex", "ldrexb", "ldrexh", "ldrt", "ldrbt", "ldrht"}
_STORES = {"str", "strb", "strh", "strex", "strexb", "strexh", "strt", "strbt", "strht"}
_MULTI = {"ldm", "ldmia", "ldmfd", "ldmdb", "ldmea", "stm", "stmia", "stmea", "stmdb", "stmfd", "push", "pop"}
_BASES = sorted(_MUL1 | _LOADS | _STORES | _MULTI | {
    "ldrd", "strd", "mla", "mls", "sdiv", "udiv", "b", "bl", "blx", "bx", "cbz", "cbnz", "tbb", "tbh",
    "adc", "add", "addw", "adr", "and", "asr", "bfc", "bfi", "bic", "clz", "cmn", "cmp", "eor", "lsl", "lsr",
    "mov", "movw", "movt", "mvn", "neg", "nop", "orn", "orr", "rbit", "rev", "rev16", "revsh", "ror", "rrx",
    "rsb", "sbc", "sbfx", "ssat", "sub", "subw", "sxtb", "sxth", "teq", "tst", "ubfx", "usat", "uxtb",
    "uxth", "cpsid", "cpsie", "dmb", "dsb", "isb", "mrs", "msr", "svc", "bkpt", "wfi", "wfe", "sev",
    "qadd", "qsub", "qdadd", "qdsub", "sxtab", "sxtah", "uxtab", "uxtah", "pld"}, key=len, reverse=True)
_SPLIT_RE = re.compile(r"^(" + "|".join(_BASES) + r")(s)?(" + _COND_RE + r")?$")


@dataclass(frozen=True)
class Insn:
    """One instruction of the image, classified for the cycle model."""
    addr: int
    size: int
    mnemonic: str          #: as disassembled (``ldr.w``, ``movcs.w`` ...)
    base: str              #: without width, flags and condition (``ldr``, ``mov`` ...)
    operands: str
    cond: bool             #: carries a condition (IT block or conditional branch)
    cycles: int            #: not-taken / non-pipelined cost
    branch: str | None     #: None, "u" (always taken when executed) or "c" (conditional)
    load: bool             #: single load (pipelining candidate)
    store: bool            #: single store
    dest: str | None
    addr_reg: str | None
    div: bool


def classify(addr: int, size: int, mnemonic: str, operands: str, model: CycleModel) -> Insn:
    """The cycle-model view of one disassembled instruction."""
    mn = mnemonic.lower()
    core = mn.split(".")[0]
    ops = operands.split("@")[0].strip()
    cond = False
    base = core
    m = re.fullmatch(r"(b|bl|blx|bx)(" + _COND_RE + ")?", core)
    if re.fullmatch(r"it[te]{0,3}", core):
        base = "it"
    elif m:
        base, cond = m.group(1), bool(m.group(2)) and m.group(2) != "al"
    elif core.startswith("v"):
        base = core                                            # FP: handled below
    else:
        m = _SPLIT_RE.match(core)
        if m:
            base, cond = m.group(1), bool(m.group(3)) and m.group(3) != "al"
    dest = addr_reg = None
    first = ops.split(",")[0].strip() if ops else ""
    cyc, branch, load, store, div = 1, None, False, False, False
    if base in ("b", "bl", "blx", "bx"):
        branch = "c" if cond else "u"
    elif base in ("cbz", "cbnz"):
        branch = "c"
    elif base in ("tbb", "tbh"):
        cyc, branch = 2, "u"
    elif base in _LOADS:
        load = True
        dest = first
        mm = re.search(r"\[(\w+)", ops)
        addr_reg = mm.group(1) if mm else None
        cyc = model.load_cycles
        if dest == "pc":
            branch, load = ("c" if cond else "u"), False
    elif base in _STORES:
        store = True
        cyc = model.store_cycles
    elif base == "ldrd":
        cyc = 3
    elif base == "strd":
        cyc = 2
    elif base in _MULTI:
        regs = register_list(ops)
        cyc = 1 + len(regs)
        if "pc" in regs:
            branch = "c" if cond else "u"
    elif base in ("mla", "mls"):
        cyc = 2
    elif base in ("sdiv", "udiv"):
        cyc, div = model.division_cycles, True
    elif base in ("isb",):
        cyc = 1 + model.branch_refill
    elif base.startswith("v"):
        if base.startswith(("vdiv", "vsqrt")):
            cyc = 14
        elif base.startswith(("vmla", "vmls", "vfma", "vfms", "vnmla", "vnmls", "vfnma", "vfnms")):
            cyc = 3
        elif base.startswith(("vldr", "vstr")):
            cyc = 2
        elif base.startswith(("vpush", "vpop", "vldm", "vstm")):
            cyc = 1 + len(register_list(ops))
    elif base in ("mov", "add") and first == "pc":
        branch = "c" if cond else "u"
    return Insn(addr=addr, size=size, mnemonic=mnemonic, base=base, operands=ops, cond=cond, cycles=cyc,
                branch=branch, load=load, store=store, dest=dest, addr_reg=addr_reg, div=div)


# --- the cycle table of an image ------------------------------------------------------------

_TABLES: "weakref.WeakKeyDictionary[ElfImage, dict]" = weakref.WeakKeyDictionary()


def cycle_table(img: ElfImage, model: CycleModel) -> dict[int, Insn]:
    """Every instruction of ``img`` (literal pools excluded) classified for ``model``,
    by address; computed once per image and model."""
    per_image = _TABLES.setdefault(img, {})
    if model not in per_image:
        per_image[model] = {i.addr: classify(i.addr, i.size, i.mnemonic, i.operands, model)
                            for i in img.instructions if not i.is_data}
    return per_image[model]


# --- native accounting: the block hook in C ----------------------------------------------
#
# A Python block hook costs about 0.5 us per translation block (a ctypes call) and the
# controller executes about 550 blocks per step. The same accounting compiled with the
# host compiler (cffi, like the SIL) and registered with uc_hook_add directly costs a few
# nanoseconds per block. Per code halfword it reads prefix sums of the instruction count,
# the static cycle count and the divisions, the cycle correction of a block's first
# instruction (a load is never pipelined there), the start of the instruction that ends
# at that halfword and its branch kind; it keeps the running counts, a pending branch
# (taken when the next block does not start at its fall-through), a difference array of
# executed instructions (profile), taken-branch counts per branch, and the distinct
# 128-bit flash lines fetched (code) and read (data) in the current invocation.

_ACCT_STRUCT = """
typedef struct {
    uint64_t n, cyc, taken, ndiv, nblocks, ilines, dlines, dreads, bad, bad_addr;
    uint32_t epoch;
    int32_t pend_kind;
    uint32_t pend_ft, pend_idx;
    uint64_t base;
    uint32_t nhalf;
    const uint32_t *cum_n, *cum_c, *cum_div;
    const int32_t *corr, *last_start;
    const uint8_t *kind;
    int64_t *diff;
    uint64_t *taken_hits;
    uint32_t *imark, *dmark;
    uint64_t flash_base;
    uint32_t nlines;
    /* ART accelerator model: I-cache 64 x 128-bit lines, D-cache 8 lines, LRU, persistent */
    int32_t *where;            /* flash line -> I-cache node, or -1 */
    uint32_t inode_line[64];
    int32_t inode_prev[64], inode_next[64];
    int32_t ihead, itail;
    uint32_t dtag[8];
    uint64_t dage[8];
    uint64_t tick;
    int64_t last_line;
    uint64_t imiss, imiss_jump, dmiss;
} pil_acct_t;
"""
_ACCT_CDEF = _ACCT_STRUCT + """
int pil_install(uintptr_t hook_add, uintptr_t uc, pil_acct_t *a, int type_block, int type_read,
                uint64_t begin, uint64_t end, int with_reads);
void pil_begin(pil_acct_t *a);
void pil_end(pil_acct_t *a);
"""
_ACCT_SRC = "#include <stddef.h>\n#include <stdint.h>\n" + _ACCT_STRUCT + r"""
typedef int (*uc_hook_add_t)(void *uc, size_t *hh, int type, void *callback, void *user_data,
                             uint64_t begin, uint64_t end, ...);

static void mark(uint32_t *marks, uint32_t epoch, uint64_t *count, uint64_t first, uint64_t last,
                 uint32_t nlines)
{
    for (uint64_t l = first; l <= last && l < nlines; l++) {
        if (marks[l] != epoch) {
            marks[l] = epoch;
            (*count)++;
        }
    }
}

/* 1 on a hit; on a miss the least recently used line is replaced (tags are line + 1) */
static int lru(uint32_t *tag, uint64_t *age, int ways, uint32_t line, uint64_t *tick)
{
    int victim = 0;
    for (int i = 0; i < ways; i++) {
        if (tag[i] == line + 1u) {
            age[i] = ++*tick;
            return 1;
        }
        if (age[i] < age[victim]) {
            victim = i;
        }
    }
    tag[victim] = line + 1u;
    age[victim] = ++*tick;
    return 0;
}

/* the I-cache: 64 lines, fully associative, LRU (a list over 64 nodes and a line index) */
static void to_front(pil_acct_t *a, int32_t k)
{
    if (k == a->ihead) {
        return;
    }
    int32_t p = a->inode_prev[k], n = a->inode_next[k];
    a->inode_next[p] = n;              /* k is not the head: p exists */
    if (n >= 0) {
        a->inode_prev[n] = p;
    } else {
        a->itail = p;
    }
    a->inode_prev[k] = -1;
    a->inode_next[k] = a->ihead;
    a->inode_prev[a->ihead] = k;
    a->ihead = k;
}

static int icache(pil_acct_t *a, uint32_t line)
{
    int32_t k = a->where[line];
    if (k >= 0) {
        to_front(a, k);
        return 1;
    }
    k = a->itail;                      /* evict the least recently used line */
    if (a->inode_line[k] != UINT32_MAX) {
        a->where[a->inode_line[k]] = -1;
    }
    a->inode_line[k] = line;
    a->where[line] = k;
    to_front(a, k);
    return 0;
}

static void fetch(pil_acct_t *a, uint64_t first, uint64_t last)
{
    for (uint64_t l = first; l <= last; l++) {
        if ((int64_t)l == a->last_line) {
            continue;                  /* the most recent line: a hit, already the newest */
        }
        if (l >= a->nlines) {
            break;
        }
        if (!icache(a, (uint32_t)l)) {
            a->imiss++;
            if ((int64_t)l != a->last_line + 1) {
                a->imiss_jump++;       /* not the line after the previous one: no prefetch */
            }
        }
        a->last_line = (int64_t)l;
    }
}

static void block_cb(void *uc, uint64_t address, uint32_t size, void *ud)
{
    (void)uc;
    pil_acct_t *a = (pil_acct_t *)ud;
    uint64_t off = address - a->base;
    uint64_t s = off >> 1, e = (off + size) >> 1;
    if (address < a->base || e > a->nhalf || a->last_start[e] < 0) {
        a->bad++;
        a->bad_addr = address;
        a->pend_kind = 0;
        return;
    }
    if (a->pend_kind == 1 || (a->pend_kind == 2 && s != a->pend_ft)) {
        a->taken++;
        a->taken_hits[a->pend_idx]++;
    }
    a->n += a->cum_n[e] - a->cum_n[s];
    a->cyc += (uint64_t)((int64_t)(a->cum_c[e] - a->cum_c[s]) + a->corr[s]);
    a->ndiv += a->cum_div[e] - a->cum_div[s];
    uint32_t l = (uint32_t)a->last_start[e];
    a->pend_kind = a->kind[l];
    a->pend_ft = (uint32_t)e;
    a->pend_idx = l;
    a->diff[s]++;
    a->diff[e]--;
    a->nblocks++;
    mark(a->imark, a->epoch, &a->ilines, (address - a->flash_base) >> 4,
         (address + size - 1 - a->flash_base) >> 4, a->nlines);
    fetch(a, (address - a->flash_base) >> 4, (address + size - 1 - a->flash_base) >> 4);
}

static void read_cb(void *uc, int type, uint64_t address, int size, int64_t value, void *ud)
{
    (void)uc; (void)type; (void)value;
    pil_acct_t *a = (pil_acct_t *)ud;
    a->dreads++;
    mark(a->dmark, a->epoch, &a->dlines, (address - a->flash_base) >> 4,
         (address + (uint64_t)size - 1 - a->flash_base) >> 4, a->nlines);
    for (uint64_t l = (address - a->flash_base) >> 4; l <= (address + (uint64_t)size - 1 - a->flash_base) >> 4; l++) {
        if (!lru(a->dtag, a->dage, 8, (uint32_t)l, &a->tick)) {
            a->dmiss++;
        }
    }
}

int pil_install(uintptr_t hook_add, uintptr_t uc, pil_acct_t *a, int type_block, int type_read,
                uint64_t begin, uint64_t end, int with_reads)
{
    uc_hook_add_t add = (uc_hook_add_t)hook_add;
    size_t hh = 0;
    int err = add((void *)uc, &hh, type_block, (void *)block_cb, a, begin, end);
    if (err == 0 && with_reads) {
        err = add((void *)uc, &hh, type_read, (void *)read_cb, a, begin, end);
    }
    return err;
}

void pil_begin(pil_acct_t *a)
{
    a->n = a->cyc = a->taken = a->ndiv = a->nblocks = a->ilines = a->dlines = a->dreads = 0;
    a->imiss = a->imiss_jump = a->dmiss = 0;
    a->pend_kind = 0;
    a->epoch++;
}

void pil_end(pil_acct_t *a)
{
    if (a->pend_kind != 0) {           /* the return to the trampoline: always taken */
        a->taken++;
        a->taken_hits[a->pend_idx]++;
        a->pend_kind = 0;
    }
}
"""


def _native():
    """(ffi, lib) of the compiled accounting, or None when it cannot be built here."""
    from .cbuild import build_cffi
    return build_cffi(_ACCT_CDEF, _ACCT_SRC, name="pil_acct", extra_compile_args=["-O2", "-std=c99"])


# --- the machine --------------------------------------------------------------------------

class _Regs:
    """A register file behind ``uc.mmio_map``: words with reset values and behaviours."""

    def __init__(self, pil: "PilStep"):
        self.pil = pil
        self.reset()

    def reset(self) -> None:
        self.v: dict[int, int] = {RCC_CR: 0x0000_0083, RCC_PLLCFGR: 0x2400_3010, DBGMCU_IDCODE: IDCODE_VALUE}
        self.bkin = False
        self.iwdg_reloads = 0
        self.cyccnt_offset = 0

    def get(self, word: int) -> int:
        v = self.v.get(word, 0)
        if word == RCC_CR:                                  # HSERDY follows HSEON, PLLRDY follows PLLON
            v |= ((v >> 16) & 1) << 17 | ((v >> 24) & 1) << 25
        elif word == RCC_CFGR:                              # SWS follows SW
            v = (v & ~0xC) | ((v & 0x3) << 2)
        elif word == IWDG_SR:
            v = 0                                           # PVU/RVU: updates done at once
        elif word == TIM1_SR and self.bkin:
            v |= TIM_SR_BIF
        elif word == DWT_CYCCNT:
            v = (self.pil._cycles_now() - self.cyccnt_offset) & 0xFFFF_FFFF
        return v

    def put(self, word: int, old: int, new: int, written: int, mask: int) -> int:
        if word == TIM1_SR or word in ADC_BASES:   # rc_w0 status bits
            new = old & (written | ~mask)
        if word == TIM1_BDTR and self.bkin:
            new &= ~TIM_BDTR_MOE                            # MOE cannot be set while BKIN is active
        elif word == IWDG_KR and (written & mask) == 0xAAAA:
            self.iwdg_reloads += 1
        elif word == DWT_CYCCNT:
            self.cyccnt_offset = (self.pil._cycles_now() - new) & 0xFFFF_FFFF
        elif word == DBGMCU_IDCODE:
            new = old                                       # read-only
        return new & 0xFFFF_FFFF

    def read_cb(self, uc, offset, size, base):
        a = base + offset
        v = self.get(a & ~3)
        return (v >> (8 * (a & 3))) & ((1 << (8 * size)) - 1)

    def write_cb(self, uc, offset, size, value, base):
        a = base + offset
        w = a & ~3
        sh = 8 * (a & 3)
        mask = ((1 << (8 * size)) - 1) << sh
        old = self.v.get(w, 0)
        written = (value << sh) & mask
        self.v[w] = self.put(w, old, (old & ~mask) | written, written, mask)


class PilStep:
    """The firmware's controller on an emulated Cortex-M4 behind :class:`host_sim.sil.CStep`'s
    interface.

    Parameters
    ----------
    cfg : Config
        The configuration; its firmware is built (or reused) by ``build_firmware``.
    level : {"step", "isr"}
        Call ``ctrl_step`` directly, or boot the firmware and run its ADC interrupt handler.
    count : bool
        Record instruction and cycle counts (a block hook).
    native : bool or None
        Count with the compiled block hook (fast); False: a Python hook (slow, the
        reference the native one is tested against); None: native when it builds.
    measure_stack : bool
        Paint the stack before each invocation and record the deepest word written.
    flash_stats : bool
        Also count the flash data reads (a memory-read hook on flash: literal pools,
        constant tables) for the cold-cache bound; code lines are always counted.
    elf : path, optional
        Use this ELF instead of building one for ``cfg``.
    """

    MAX_INSNS = 1_000_000        # per invocation: a runaway stops the emulation

    def __init__(self, cfg: Config | None, level: str = "step", count: bool = True, native: bool | None = None,
                 measure_stack: bool = True, flash_stats: bool = False, elf: str | Path | None = None,
                 model: CycleModel | None = None):
        import cffi
        import unicorn
        from unicorn import arm_const as A

        from .sil import CDEF
        if level not in ("step", "isr"):
            raise ValueError(f"level must be 'step' or 'isr', not {level!r}")
        self.level = level
        if elf is None:
            from pll_codegen.firmware_build import build_firmware
            elf = build_firmware(cfg).elf
        self.elf = Path(elf)
        self.img = load_image(self.elf)
        self.model = model or CycleModel()
        self.insns = cycle_table(self.img, self.model)
        if cfg is not None:
            self.f_pwm_hz = 1.0 / cfg.ts_s
        else:
            self.f_pwm_hz = 30e3
        self.ffi = cffi.FFI()
        self.ffi.cdef(CDEF)
        self._check_layout()
        self._U, self._A = unicorn, A
        self.count = count
        self.measure_stack = measure_stack
        self.flash_stats = flash_stats
        self.native = None
        self._native_required = bool(native)
        if count and native is not False:
            try:
                self.native = _native()
            except Exception as e:  # noqa: BLE001 - no host compiler: the Python hook
                if native:
                    raise PilError(f"native block hook: {e}") from e
        self._binfo: dict[int, tuple] = {}
        self.block_hits: Counter = Counter()
        self.taken_hits: Counter = Counter()
        self._make_machine()
        self._clear_stats()
        self.reset()

    # --- layout -----------------------------------------------------------------------
    def _check_layout(self) -> None:
        """The cffi layout (x86-64) must be the ARM one: compared with the ELF's DWARF."""
        ffi = self.ffi
        for t in ("ctrl_state_t", "ctrl_input_t", "ctrl_output_t"):
            dw = self.img.struct_layout(t)
            if dw is None:
                continue                                    # no debug info: trust the EABI rule
            size, members = dw
            if size != ffi.sizeof(t):
                raise PilError(f"{t}: {size} bytes on the target, {ffi.sizeof(t)} in host_sim.sil.CDEF")
            for name, off in members.items():
                if ffi.offsetof(t, name) != off:
                    raise PilError(f"{t}.{name}: offset {off} on the target, {ffi.offsetof(t, name)} on the host")
        if (_IN.size, _OUT.size) != (ffi.sizeof("ctrl_input_t"), ffi.sizeof("ctrl_output_t")) or \
                ffi.offsetof("ctrl_input_t", "flags") != 20 or ffi.offsetof("ctrl_output_t", "telemetry") != 12:
            raise PilError("ctrl_input_t / ctrl_output_t changed: update host_sim.pil._IN/_OUT")

    # --- the machine --------------------------------------------------------------------
    def _make_machine(self) -> None:
        U, A = self._U, self._A
        uc = U.Uc(U.UC_ARCH_ARM, U.UC_MODE_THUMB | U.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
        for base, size in ((FLASH_BASE, FLASH_SIZE), (SRAM_BASE, SRAM_SIZE), (CCM_BASE, CCM_SIZE),
                           (TRAMP_BASE, TRAMP_SIZE)):
            uc.mem_map(base, size)
        self.regs = _Regs(self)
        for base, size in ((PERIPH_BASE, PERIPH_SIZE), (PPB_BASE, PPB_SIZE)):
            uc.mmio_map(base, size, self.regs.read_cb, base, self.regs.write_cb, base)
        uc.mem_write(STOP, b"\x00\xbf\x00\xbf")                  # nop; nop
        self.uc = uc
        self._blocks: list[int] = []
        self._data_reads: list[int] = []
        if self.count and self.native is not None:
            try:
                self._install_native()
            except Exception as e:  # noqa: BLE001 - another unicorn binding: the Python hook
                if self._native_required:
                    raise PilError(f"native block hook: {e}") from e
                self.native = None
        if self.count and self.native is None:
            append = self._blocks.append

            def hook(_uc, addr, size, _ud):
                append(addr << 16 | size)
            uc.hook_add(U.UC_HOOK_BLOCK, hook, begin=FLASH_BASE, end=FLASH_BASE + FLASH_SIZE - 1)
            if self.flash_stats:
                dr = self._data_reads.append

                def rhook(_uc, _access, addr, _size, _value, _ud):
                    dr(addr)
                uc.hook_add(U.UC_HOOK_MEM_READ, rhook, begin=FLASH_BASE, end=FLASH_BASE + FLASH_SIZE - 1)
        if self.level == "step":
            ends = [s.vma + s.size for s in self.img.sections
                    if s.size and SRAM_BASE <= s.vma < SRAM_BASE + SRAM_SIZE and s.name != ".stack_reserve"]
            base = (max(ends, default=SRAM_BASE) + 63) & ~63
            self.p_state = base
            self.p_in = (self.p_state + self.ffi.sizeof("ctrl_state_t") + 7) & ~7
            self.p_out = (self.p_in + self.ffi.sizeof("ctrl_input_t") + 7) & ~7
            self.sp0 = SRAM_BASE + SRAM_SIZE
        else:
            self.p_state = self._addr("ctrl_state")
            self.p_out = self._addr("fw_ctrl_out")
        self.f_step = self._addr("ctrl_step")
        self.f_init = self._addr("ctrl_init")

    def _addr(self, name: str) -> int:
        try:
            return self.img.addr(name)
        except KeyError:
            raise PilError(f"{self.elf.name}: no symbol {name!r}") from None

    def _function_at(self, addr: int) -> str | None:
        f = self.img.function_at(addr)
        return f.name if f is not None else None

    def _install_native(self) -> None:
        """Tables over the code and the compiled block hook (see ``_ACCT_SRC``)."""
        import ctypes

        from unicorn.unicorn_py3.unicorn import uclib
        ffi, lib = self.native
        ins = self.insns
        lo = min(a for a in ins if FLASH_BASE <= a < FLASH_BASE + FLASH_SIZE)
        hi = max(a + i.size for a, i in ins.items() if FLASH_BASE <= a < FLASH_BASE + FLASH_SIZE)
        nh = (hi - lo) // 2
        cum_n = ffi.new("uint32_t[]", nh + 1)
        cum_c = ffi.new("uint32_t[]", nh + 1)
        cum_d = ffi.new("uint32_t[]", nh + 1)
        corr = ffi.new("int32_t[]", nh + 1)
        last = ffi.new("int32_t[]", [-1] * (nh + 1))
        kind = ffi.new("uint8_t[]", nh + 1)
        n = c = d = 0
        prev = None
        for h in range(nh):
            a = lo + 2 * h
            cum_n[h], cum_c[h], cum_d[h] = n, c, d
            i = ins.get(a)
            if i is None:
                continue
            static = i.cycles
            if (i.load and prev is not None and prev.addr + prev.size == a and (prev.load or prev.store)
                    and prev.dest != i.addr_reg):
                static = self.model.load_pipelined_cycles
            corr[h] = i.cycles - static                    # a block's first instruction: not pipelined
            n += 1
            c += static
            d += i.div
            e = h + i.size // 2
            last[e] = h
            kind[h] = {None: 0, "u": 1, "c": 2}[i.branch]
            prev = i
        cum_n[nh], cum_c[nh], cum_d[nh] = n, c, d
        nlines = FLASH_SIZE // 16
        a = ffi.new("pil_acct_t *")
        keep = dict(cum_n=cum_n, cum_c=cum_c, cum_d=cum_d, corr=corr, last=last, kind=kind,
                    diff=ffi.new("int64_t[]", nh + 1), taken=ffi.new("uint64_t[]", nh + 1),
                    imark=ffi.new("uint32_t[]", nlines), dmark=ffi.new("uint32_t[]", nlines),
                    where=ffi.new("int32_t[]", nlines))
        a.base, a.nhalf = lo, nh
        a.cum_n, a.cum_c, a.cum_div, a.corr, a.last_start, a.kind = cum_n, cum_c, cum_d, corr, last, kind
        a.diff, a.taken_hits, a.imark, a.dmark = keep["diff"], keep["taken"], keep["imark"], keep["dmark"]
        a.flash_base, a.nlines = FLASH_BASE, nlines
        a.where = keep["where"]
        self._acct, self._acct_keep, self._code_lo, self._code_nh = a, keep, lo, nh
        U = self._U
        add = ctypes.cast(uclib.uc_hook_add, ctypes.c_void_p).value
        err = lib.pil_install(add, self.uc._uch.value, a, U.UC_HOOK_BLOCK, U.UC_HOOK_MEM_READ,
                              FLASH_BASE, FLASH_BASE + FLASH_SIZE - 1, 1 if self.flash_stats else 0)
        if err:
            raise PilError(f"uc_hook_add failed: error {err}")

    def _trampoline(self, slot: int, target: int, args=(0, 0, 0)) -> tuple[int, int]:
        """Write a call stub in the system-memory page: ``ldr r0-r2, =args; ldr r3, =target;
        blx r3`` and the return point; returns (entry, return address). Calling through it
        needs no register writes per invocation (the callee restores SP)."""
        base = TRAMP_BASE + 0x200 + 0x40 * slot
        code = bytearray()
        lits = [*args[:3], *(0,) * (3 - len(args[:3])), target | 1]
        lit0 = base + 12
        for rd in range(4):
            a = base + 2 * rd
            imm = (lit0 + 4 * rd - ((a + 4) & ~3)) // 4
            code += (0x4800 | rd << 8 | imm).to_bytes(2, "little")      # ldr rd, [pc, #imm*4]
        code += (0x4798).to_bytes(2, "little")                          # blx r3
        code += (0xBF00).to_bytes(2, "little")                          # return point: nop
        for v in lits:
            code += (v & 0xFFFF_FFFF).to_bytes(4, "little")
        self.uc.mem_write(base, bytes(code))
        return base, base + 10

    def _call(self, stub: tuple[int, int]) -> None:
        """Run a stub of :meth:`_trampoline` to its return (SP already set)."""
        try:
            self.uc.emu_start(stub[0] | 1, stub[1], count=self.MAX_INSNS)
        except self._U.UcError as e:
            pc = self.uc.reg_read(self._A.UC_ARM_REG_PC)
            raise PilError(f"emulation fault at pc={pc:#010x} ({self._function_at(pc)}): {e}") from None
        pc = self.uc.reg_read(self._A.UC_ARM_REG_PC)
        if pc != stub[1]:
            raise PilError(f"did not return: stopped at pc={pc:#010x} ({self._function_at(pc)}), "
                           f"limit {self.MAX_INSNS} instructions")
        if self.native is not None and self._acct.bad:
            raise PilError(f"executed code outside the disassembled image at {self._acct.bad_addr:#010x}")

    def _enable_fpu(self) -> None:
        A = self._A
        self.uc.reg_write(A.UC_ARM_REG_C1_C0_2, 0xF << 20)      # CPACR: CP10, CP11 full access
        self.uc.reg_write(A.UC_ARM_REG_FPEXC, 1 << 30)          # FPEXC.EN
        self.regs.v[0xE000_ED88] = 0xF << 20                    # and its memory-mapped copy

    def _load(self) -> None:
        uc = self.uc
        if self.native is not None:                     # caches empty after a reset
            a, ffi = self._acct, self.native[0]
            w = self._acct_keep["where"]
            ffi.memmove(w, b"\xff" * ffi.sizeof(w), ffi.sizeof(w))
            for k in range(64):
                a.inode_line[k] = 0xFFFF_FFFF
                a.inode_prev[k] = k - 1
                a.inode_next[k] = k + 1 if k < 63 else -1
            a.ihead, a.itail = 0, 63
            for k in range(8):
                a.dtag[k] = 0
                a.dage[k] = 0
            a.tick, a.last_line = 0, -2
        for base, size in ((SRAM_BASE, SRAM_SIZE), (CCM_BASE, CCM_SIZE)):
            uc.mem_write(base, bytes(size))
        for addr, data in self.img.loads:
            uc.mem_write(addr, data)                            # flash images and .data initial values
        self.regs.reset()
        self._enable_fpu()

    def _run(self, entry: int, sp: int, args=(), until: int = STOP, lr: int = STOP | 1) -> None:
        A, uc = self._A, self.uc
        for r, v in zip((A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3), args):
            uc.reg_write(r, v & 0xFFFF_FFFF)
        uc.reg_write(A.UC_ARM_REG_SP, sp)
        uc.reg_write(A.UC_ARM_REG_LR, lr)
        try:
            uc.emu_start(entry | 1, until, count=self.MAX_INSNS)
        except self._U.UcError as e:
            pc = uc.reg_read(A.UC_ARM_REG_PC)
            raise PilError(f"emulation fault at pc={pc:#010x} ({self._function_at(pc)}): {e}") from None
        pc = uc.reg_read(A.UC_ARM_REG_PC)
        if pc != until:
            raise PilError(f"did not return: stopped at pc={pc:#010x} ({self._function_at(pc)}), "
                           f"limit {self.MAX_INSNS} instructions")
        if self.native is not None and self._acct.bad:
            raise PilError(f"executed code outside the disassembled image at {self._acct.bad_addr:#010x}")

    # --- cost accounting ------------------------------------------------------------------
    def _block_info(self, key: int) -> tuple:
        """Python accounting: (instructions, cycles, branch kind, fall-through, divisions,
        last instruction, first line, last line) of the block ``key`` = addr << 16 | size."""
        addr, size = key >> 16, key & 0xFFFF
        end = addr + size
        insns = self.insns
        n = cyc = ndiv = 0
        prev = last = None
        a = addr
        while a < end:
            ins = insns.get(a)
            if ins is None:
                raise PilError(f"no instruction at {a:#010x} (executing data?)")
            c = ins.cycles
            if ins.load and prev is not None and (prev.load or prev.store) and prev.dest != ins.addr_reg:
                c = self.model.load_pipelined_cycles
            n += 1
            cyc += c
            ndiv += ins.div
            prev = last = ins
            a += ins.size
        info = (n, cyc, last.branch, end, ndiv, last.addr)
        self._binfo[key] = info
        return info

    def _begin(self) -> None:
        if self.native is not None:
            self.native[1].pil_begin(self._acct)
            return
        self._blocks.clear()
        self._acc = [0, 0, 0, 0]            # instructions, base cycles, taken branches, divisions
        self._acc_i = 0
        self._pend = None                   # (kind, fall-through, branch address) of the last block
        self._data_reads.clear()

    def _account(self) -> None:
        """Python accounting: fold the blocks recorded since the last call into the counts."""
        blocks = self._blocks
        i0, i1 = self._acc_i, len(blocks)
        if i0 == i1:
            return
        binfo = self._binfo
        hits = self.block_hits
        n, cyc, taken, ndiv = self._acc
        pend = self._pend
        for k in blocks[i0:i1]:
            info = binfo.get(k) or self._block_info(k)
            if pend is not None and (pend[0] == "u" or (k >> 16) != pend[1]):
                taken += 1
                self.taken_hits[pend[2]] += 1
            n += info[0]
            cyc += info[1]
            ndiv += info[4]
            pend = (info[2], info[3], info[5]) if info[2] else None
            hits[k] += 1
        self._acc = [n, cyc, taken, ndiv]
        self._acc_i = i1
        self._pend = pend

    def _cycles_now(self) -> int:
        """Running cycle estimate (for DWT_CYCCNT): finished invocations plus this one so far."""
        if not self.count:                  # no counts: time advances 8 cycles per read
            self._total_cycles += 8
            return self._total_cycles
        if self.native is not None:
            a = self._acct
            return self._total_cycles + a.cyc + a.taken * self.model.branch_refill
        self._account()
        _, cyc, taken, _ = self._acc
        return self._total_cycles + cyc + taken * self.model.branch_refill

    def _end(self, extra_cycles: int = 0) -> tuple:
        """Close an invocation: (instructions, base cycles, taken, divisions, code lines,
        data lines, data reads)."""
        if not self.count:
            return (0,) * 10
        if self.native is not None:
            a = self._acct
            self.native[1].pil_end(a)
            res = (a.n, a.cyc + extra_cycles, a.taken, a.ndiv, a.ilines, a.dlines, a.dreads, a.imiss,
                   a.imiss_jump, a.dmiss)
        else:
            self._account()
            if self._pend is not None:           # the return (bx lr / pop {pc}) to the trampoline
                self._acc[2] += 1
                self.taken_hits[self._pend[2]] += 1
                self._pend = None
            n, cyc, taken, ndiv = self._acc
            lines = set()
            for k in set(self._blocks):
                ad, sz = k >> 16, k & 0xFFFF
                lines.update(range((ad - FLASH_BASE) >> 4, ((ad + sz - 1 - FLASH_BASE) >> 4) + 1))
            dl = {(x - FLASH_BASE) >> 4 for x in self._data_reads}
            res = (n, cyc + extra_cycles, taken, ndiv, len(lines), len(dl), len(self._data_reads), 0, 0, 0)
        self._total_cycles += res[1] + res[2] * self.model.branch_refill
        return res

    def _record(self, res) -> None:
        for arr, v in zip(self._series, res):
            arr.append(v)

    def _clear_stats(self) -> None:
        self._series = tuple(array("q") for _ in range(10))
        (self.s_insns, self.s_base, self.s_taken, self.s_div, self.s_ilines, self.s_dlines,
         self.s_dreads, self.s_imiss, self.s_imiss_jump, self.s_dmiss) = self._series
        self.s_stack = array("q")
        self.block_hits.clear()
        self.taken_hits.clear()
        if self.native is not None and hasattr(self, "_acct"):
            ffi = self.native[0]
            for k in ("diff", "taken"):
                buf = self._acct_keep[k]
                ffi.memmove(buf, bytes(ffi.sizeof(buf)), ffi.sizeof(buf))
        self._total_cycles = 0

    def clear_costs(self) -> None:
        """Forget the recorded costs (the controller state is kept)."""
        self._clear_stats()

    def _exec_counts(self) -> tuple[dict[int, int], dict[int, int]]:
        """Executed instructions and taken branches per address since the last clear."""
        if self.native is not None:
            import numpy as np
            ffi = self.native[0]
            nh = self._code_nh
            diff = np.frombuffer(ffi.buffer(self._acct_keep["diff"]), dtype=np.int64)
            cnt = np.cumsum(diff)[:nh]
            tk = np.frombuffer(ffi.buffer(self._acct_keep["taken"]), dtype=np.uint64)
            lo = self._code_lo
            execd = {lo + 2 * int(h): int(cnt[h]) for h in np.nonzero(cnt)[0] if lo + 2 * int(h) in self.insns}
            taken = {lo + 2 * int(h): int(tk[h]) for h in np.nonzero(tk)[0]}
            return execd, taken
        execd: Counter = Counter()
        for key, h in self.block_hits.items():
            a, end = key >> 16, (key >> 16) + (key & 0xFFFF)
            while a < end:
                execd[a] += h
                a += self.insns[a].size
        return dict(execd), dict(self.taken_hits)

    # --- stack --------------------------------------------------------------------------
    _PAINT = 0xC5C5C5C5
    _PAINT_BYTES = 1024

    def _paint(self, sp: int) -> None:
        if self.measure_stack:
            self.uc.mem_write(sp - self._PAINT_BYTES, b"\xc5" * self._PAINT_BYTES)

    def _stack_used(self, sp: int) -> None:
        if not self.measure_stack:
            return
        data = bytes(self.uc.mem_read(sp - self._PAINT_BYTES, self._PAINT_BYTES))
        k = (len(data) - len(data.lstrip(b"\xc5"))) & ~3      # untouched words below the deepest one
        if k == 0:
            raise PilError(f"the invocation used all {self._PAINT_BYTES} painted stack bytes: raise _PAINT_BYTES")
        self.s_stack.append(self._PAINT_BYTES - k)

    # --- the interface of CStep ---------------------------------------------------------
    def _profile_snapshot(self):
        if self.native is not None:
            ffi = self.native[0]
            return {k: bytes(ffi.buffer(self._acct_keep[k])) for k in ("diff", "taken")}
        return Counter(self.block_hits), Counter(self.taken_hits)

    def _profile_restore(self, snap) -> None:
        if self.native is not None:
            ffi = self.native[0]
            for k, b in snap.items():
                ffi.memmove(self._acct_keep[k], b, len(b))
        else:
            self.block_hits, self.taken_hits = snap

    def reset(self) -> None:
        """Cold start: ``ctrl_init`` (step level) or a full reset of the chip (ISR level).
        The start-up code is not part of the recorded costs nor of the profile."""
        snap = self._profile_snapshot() if self.count else None
        try:
            self._reset()
        finally:
            if snap is not None:
                self._profile_restore(snap)

    def _reset(self) -> None:
        self._load()
        self.boot = None
        if self.level == "step":
            self._begin()
            self._run(self.f_init, self.sp0, (self.p_state,))
            self._end()
            self._stub_step = self._trampoline(0, self.f_step, (self.p_state, self.p_in, self.p_out))
            self.uc.reg_write(self._A.UC_ARM_REG_SP, self.sp0)
            return
        # ISR level: from the vector table, up to main's idle loop
        sp, reset = self.img.vector(0), self.img.vector(1)
        idle = self._idle_loop()
        self._begin()
        self._run(reset, sp, (), until=idle, lr=0xFFFF_FFFF)
        res = self._end()
        self.boot = {"instructions": res[0], "cycles_est": res[1] + res[2] * self.model.branch_refill,
                     "flash_acr": self.regs.v.get(FLASH_ACR, 0), "sp": self.uc.reg_read(self._A.UC_ARM_REG_SP),
                     "iwdg_started": self.regs.iwdg_reloads > 0}
        # exception entry pushes the basic frame (8 words) with 8-byte alignment
        self.sp_isr = (self.boot["sp"] - 32) & ~7
        self.h_adc = self.img.vector(16 + ADC_IRQ) & ~1
        self.h_brk = self.img.vector(16 + BREAK_IRQ) & ~1
        if self._function_at(self.h_adc) != "ADC_IRQHandler":
            raise PilError(f"IRQ {ADC_IRQ} vector points at {self._function_at(self.h_adc)}, not ADC_IRQHandler")
        self.regs.iwdg_reloads = 0
        self._stub_adc = self._trampoline(1, self.h_adc)
        self._stub_brk = self._trampoline(2, self.h_brk)
        self.uc.reg_write(self._A.UC_ARM_REG_SP, self.sp_isr)

    def _idle_loop(self) -> int:
        """Address of main's ``for (;;) {}``: a branch to itself."""
        if not self.img.has_symbol("main"):
            raise PilError("no main in the image")
        m = self.img.symbol("main")
        for a in range(m.addr, m.addr + m.size, 2):
            ins = self.insns.get(a)
            if ins is not None and ins.base == "b" and not ins.cond and ins.operands.split()[0] == f"{a:x}":
                return a
        raise PilError("main has no idle loop (b .)")

    def set_reference(self, id_q: int, iq_q: int, phi_bam: int) -> None:
        if self.img.has_symbol("ctrl_set_reference"):
            sp = self.sp0 if self.level == "step" else self.sp_isr
            self._run(self._addr("ctrl_set_reference"), sp, (self.p_state, id_q, iq_q, phi_bam))
            self.uc.reg_write(self._A.UC_ARM_REG_SP, sp)
            return
        # not linked (the firmware never calls it): the same three stores
        for name, v in (("ref_id", id_q), ("ref_iq", iq_q), ("ref_phi", phi_bam)):
            self.uc.mem_write(self.p_state + self.ffi.offsetof("ctrl_state_t", name),
                              (v & 0xFFFF_FFFF).to_bytes(4, "little"))

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0) -> FixedOutput:
        if self.level == "isr":
            return self._step_isr(i_abc, ig_abc, v_abc, flags)
        self.uc.mem_write(self.p_in, _IN.pack(*i_abc, *ig_abc, *v_abc, flags))
        self._paint(self.sp0)
        self._begin()
        self._call(self._stub_step)
        if self.count:
            self._record(self._end())
        self._stack_used(self.sp0)
        return self._read_out()

    def _read_out(self, enable=None, ccr=None) -> FixedOutput:
        c0, c1, c2, en, state, fault, *tel = _OUT.unpack(self.uc.mem_read(self.p_out, _OUT.size))
        return FixedOutput(ccr=(c0, c1, c2) if ccr is None else ccr, enable=en if enable is None else enable,
                           state=state, fault=fault, telemetry=tuple(tel))

    def _step_isr(self, i_abc, ig_abc, v_abc, flags: int) -> FixedOutput:
        regs = self.regs
        v = regs.v
        for k, base in enumerate(ADC_BASES):               # the injected sequence has completed
            v[base + 0x3C] = int(i_abc[k]) & 0xFFF          # JDR1: rank 1, converter current
            v[base + 0x40] = int(ig_abc[k]) & 0xFFF         # JDR2: rank 2, grid current
            v[base + 0x44] = int(v_abc[k]) & 0xFFF          # JDR3: rank 3, PCC voltage
            v[base] = v.get(base, 0) | ADC_SR_JEOC | ADC_SR_JSTRT
        regs.bkin = bool(flags & CTRL_IN_BREAK)
        if regs.bkin:
            v[TIM1_SR] = v.get(TIM1_SR, 0) | TIM_SR_BIF    # break: BIF, MOE cleared asynchronously
            v[TIM1_BDTR] = v.get(TIM1_BDTR, 0) & ~TIM_BDTR_MOE
            if v.get(TIM1_DIER, 0) & TIM_DIER_BIE:          # the break interrupt preempts (priority 0)
                self._begin()
                self._call(self._stub_brk)
                self._end(self.model.exception_cycles)
        if flags & CTRL_IN_RESET:
            self.uc.mem_write(self._addr("fw_reset_request"), (1).to_bytes(4, "little"))
        self._paint(self.sp_isr)
        self._begin()
        self._call(self._stub_adc)
        if self.count:
            self._record(self._end(self.model.exception_cycles))
        self._stack_used(self.sp_isr)
        regs.bkin = False
        ccr = (v.get(TIM1_CCR1, 0), v.get(TIM1_CCR1 + 4, 0), v.get(TIM1_CCR1 + 8, 0))
        enable = 1 if v.get(TIM1_BDTR, 0) & TIM_BDTR_MOE else 0
        return self._read_out(enable=enable, ccr=ccr)

    def outputs_struct(self) -> FixedOutput:
        """``ctrl_output_t`` as the step wrote it (ISR level: ``fw_ctrl_out``, with its own
        ``enable`` and ``ccr``, before the ISR's clamp and MOE gating)."""
        return self._read_out()

    def state_tuple(self) -> tuple:
        ffi = self.ffi
        s = ffi.from_buffer("ctrl_state_t *", self.uc.mem_read(self.p_state, ffi.sizeof("ctrl_state_t")))
        out = []
        for name, _, n, _ in STATE_FIELDS:
            val = getattr(s, name)
            out.extend(list(val) if n > 1 else [val])
        return tuple(out)

    def set_state_tuple(self, t) -> None:
        ffi = self.ffi
        s = ffi.new("ctrl_state_t *")
        t = list(t)
        k = 0
        for name, _, n, _ in STATE_FIELDS:
            setattr(s, name, t[k:k + n] if n > 1 else t[k])
            k += n
        self.uc.mem_write(self.p_state, bytes(ffi.buffer(s)))

    def firmware_telemetry(self) -> dict:
        """The firmware's ``fw_telemetry`` (ISR level): its own DWT cycle measurement etc."""
        a = self._addr("fw_telemetry")
        w = [int.from_bytes(self.uc.mem_read(a + 4 * k, 4), "little") for k in range(5)]
        out = dict(zip(("isr_cycles", "isr_cycles_max", "isr_count", "isr_overruns", "break_count"), w))
        out["iwdg_reloads"] = self.regs.iwdg_reloads
        return out

    # --- costs ----------------------------------------------------------------------------
    def cost_summary(self) -> dict:
        """Instructions and estimated cycles per recorded invocation (see the module docstring)."""
        n = len(self.s_insns)
        if n == 0:
            return {"level": self.level, "invocations": 0}
        P = self.model.branch_refill
        cyc = [b + P * t for b, t in zip(self.s_base, self.s_taken)]
        budget = F_CPU_HZ / self.f_pwm_hz
        k_max = max(range(n), key=cyc.__getitem__)
        ws = self.model.flash_wait_states
        cold = [c + ws * (a + b) for c, a, b in zip(cyc, self.s_ilines, self.s_dlines)]
        out = {
            "level": self.level,
            "invocations": n,
            "isr_instructions_max": max(self.s_insns),
            "isr_instructions_mean": sum(self.s_insns) / n,
            "isr_instructions_min": min(self.s_insns),
            "isr_cycles_est_max": max(cyc),
            "isr_cycles_est_mean": sum(cyc) / n,
            "isr_cycles_est_min": min(cyc),
            "isr_cycles_est_max_lo": max(b + t for b, t in zip(self.s_base, self.s_taken)),      # P = 1
            "isr_cycles_est_max_hi": max(b + 3 * t for b, t in zip(self.s_base, self.s_taken)),  # P = 3
            "isr_taken_branches_max": max(self.s_taken),
            "isr_divisions_max": max(self.s_div),
            "cycle_budget": budget,
            "cpu_load_est_pct": 100.0 * max(cyc) / budget,
            "cpu_load_est_mean_pct": 100.0 * (sum(cyc) / n) / budget,
            "worst_invocation": k_max,
            "f_cpu_hz": F_CPU_HZ,
            "f_pwm_hz": self.f_pwm_hz,
            "branch_refill": P,
            "exception_cycles": self.model.exception_cycles if self.level == "isr" else 0,
            "flash_code_lines_max": max(self.s_ilines),
            "flash_code_lines_mean": sum(self.s_ilines) / n,
            "isr_cycles_cold_cache_max": max(cold),
            "cpu_load_cold_cache_pct": 100.0 * max(cold) / budget,
        }
        if self.flash_stats:
            out["flash_data_lines_max"] = max(self.s_dlines)
            out["flash_data_reads_max"] = max(self.s_dreads)
        if self.native is not None:                      # the ART cache model
            dm = self.s_dmiss if self.flash_stats else [0] * n
            pf = [c + ws * (j + d) for c, j, d in zip(cyc, self.s_imiss_jump, dm)]
            npf = [c + ws * (m + d) for c, m, d in zip(cyc, self.s_imiss, dm)]
            out.update({
                "icache_misses_max": max(self.s_imiss),
                "icache_misses_mean": sum(self.s_imiss) / n,
                "icache_misses_nonsequential_max": max(self.s_imiss_jump),
                "isr_cycles_art_prefetch_max": max(pf),
                "isr_cycles_art_prefetch_mean": sum(pf) / n,
                "isr_cycles_art_noprefetch_max": max(npf),
                "cpu_load_art_prefetch_pct": 100.0 * max(pf) / budget,
                "cpu_load_art_noprefetch_pct": 100.0 * max(npf) / budget,
            })
            if self.flash_stats:
                out["dcache_misses_max"] = max(self.s_dmiss)
        if self.s_stack:
            out["stack_bytes_measured_max"] = max(self.s_stack)   # without the exception frame
        if self.boot:
            out["boot_instructions"] = self.boot["instructions"]
            out["flash_acr"] = self.boot["flash_acr"]
        return out

    def profile(self) -> dict:
        """Executed instructions and estimated cycles per C function, per invocation on average.

        ``inclusive``: every function on the inline chain of an instruction (``ctrl_step``
        includes everything it inlined; calls are not followed: ``ADC_IRQHandler`` does not
        include ``ctrl_step``); ``self``: the innermost function only (sums to the total);
        ``observer_sections``: the lines of ``observer`` (least squares and solve) grouped
        under the nearest preceding comment of the generated C. Cycles: each instruction's
        non-pipelined cost plus the refill of its taken branches.
        """
        n_inv = max(1, len(self.s_insns))
        img = self.img
        P = self.model.branch_refill
        execd, taken = self._exec_counts()
        incl: Counter = Counter()
        self_: Counter = Counter()
        cyc_incl: Counter = Counter()
        sections: Counter = Counter()
        labels = self._observer_labels()
        for a, h in execd.items():
            cyc = h * self.insns[a].cycles + P * taken.get(a, 0)
            chain = img.inline_chain(a)
            seen = set()
            for nm, _ in chain:
                if nm not in seen:
                    seen.add(nm)
                    incl[nm] += h
                    cyc_incl[nm] += cyc
            self_[chain[-1][0]] += h
            for nm, line in chain:
                if nm == "observer" and labels:
                    k = bisect.bisect_right(labels, (line, "\uffff")) - 1
                    sections[labels[k][1] if k >= 0 else "observer"] += h
                    break
        f = 1.0 / n_inv
        return {
            "invocations": len(self.s_insns),
            "inclusive": {k: v * f for k, v in incl.most_common()},
            "inclusive_cycles": {k: v * f for k, v in cyc_incl.most_common()},
            "self": {k: v * f for k, v in self_.most_common()},
            "observer_sections": {k: v * f for k, v in sections.most_common()},
        }

    def _observer_labels(self) -> list[tuple[int, str]]:
        """(line, comment) of the comments inside ``observer`` of the generated C."""
        p = self.elf.parent.parent / "generated" / "pllc_controller.c"
        if not p.is_file():
            return []
        out, inside = [], False
        for k, line in enumerate(p.read_text().splitlines(), 1):
            if re.match(r"^static .*\bobserver\(", line):
                inside = True
                out.append((k, "observer entry"))
                continue
            if inside and line.startswith("}"):
                break
            m = re.match(r"^\s*/\*\s*(.*?)(?:\s*\*/)?$", line)
            if inside and m and m.group(1):
                out.append((k, m.group(1)[:60]))
            elif inside and re.match(r"^\s*tustin\(", line) and not any(o[1] == "F(p) filters (tustin)"
                                                                       for o in out):
                out.append((k, "F(p) filters (tustin)"))
        return out


_IN = struct.Struct("<9H2xI")                       # ctrl_input_t (checked against the DWARF layout)
_OUT = struct.Struct("<3HBBI8i")                    # ctrl_output_t


def make_pil_adapter(cfg: Config, p_ref_w: float, level: str = "step"):
    """The PIL behind the closed-loop runner's adapter interface."""
    from .adapters import IntegerAdapter
    return IntegerAdapter(cfg, p_ref_w, PilStep(cfg, level))


def pil_cost_summary(step) -> dict:
    """Cost keys of a :class:`PilStep` (or an adapter holding one as ``impl``):
    ``isr_instructions_max``, ``isr_instructions_mean``, ``isr_cycles_est_max``,
    ``isr_cycles_est_mean``, ``cpu_load_est_pct``, ``invocations`` and more."""
    step = getattr(step, "impl", step)
    return step.cost_summary()
