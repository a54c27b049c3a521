"""The cycle model: per-instruction cycle estimates of the Cortex-M4 (TRM r0p1, table 3-1).

:class:`CycleModel` holds the costs that are not fixed by the core (branch refill,
division, loads, exception entry and return, flash wait states); :func:`classify`
gives one disassembled instruction its cost class; :func:`cycle_table` classifies a
whole image (:class:`pll_codegen.elf.ElfImage`) once per model. The rules are in the
package's docstring (:mod:`host_sim.pil`).
"""
from __future__ import annotations

import re
import weakref
from dataclasses import dataclass

from pll_codegen.elf import ElfImage, register_list

__all__ = ["CycleModel", "Insn", "classify", "cycle_table"]


_COND = ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al")
_COND_RE = "(?:" + "|".join(_COND) + ")"


# --- the cycle table ------------------------------------------------------------------------

@dataclass(frozen=True)
class CycleModel:
    """Per-instruction cycle estimates of the Cortex-M4 (see :mod:`host_sim.pil`)."""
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

