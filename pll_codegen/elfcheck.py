"""Static checks of the firmware ELF: vector table, call graph, FP use, sizes, stack.

Everything here reads the linked image (``pyelftools``) and its disassembly
(``arm-none-eabi-objdump -d``); nothing runs the code. The questions answered:

* **symbols**: :meth:`ElfImage.symbol`, :meth:`ElfImage.symbols_at`;
* **vector table** (:meth:`ElfImage.vector_table`): the initial SP and every
  handler address of ``.isr_vector``, its Thumb bit, and the function names at
  that address (weak aliases share an address, so an entry has several names);
* **call graph** (:meth:`ElfImage.call_graph`): direct ``bl`` calls and
  branches that leave the function (tail calls, ``b.w foo``); indirect calls
  (``blx rN``, ``bx rN``, ``ldr pc, ...``) are kept as *unknown* edges;
* **floating point** (:meth:`ElfImage.fp_instructions`): VFP/NEON instructions
  (any ``v``-prefixed mnemonic, or a coprocessor 10/11 access) in a set of
  functions. The check is meant for the control ISR and its callees: start-up
  code built with ``-mfloat-abi=hard`` may touch the FPU legitimately;
* **double precision in software** (:meth:`ElfImage.soft_double`): any
  ``__aeabi_d*``/``__adddf3``-style helper in the image or called from it. The
  Cortex-M4's FPv4-SP has no double-precision unit, so each one is a slow
  library call;
* **memory use** (:meth:`ElfImage.memory_use`): per region, from the sections'
  flags, run addresses (VMA) and load addresses (LMA, from the program
  headers), not from their names. Flash holds every loaded section's image
  (vector table, code, read-only data, the initial values of ``.data``); SRAM
  holds ``.data``, ``.bss`` and the linker's stack reserve; CCM the
  ``.ccmbss`` state;
* **worst-case stack** (:func:`worst_case_stack`): a function's own frame from
  GCC's ``-fstack-usage`` files (``<obj>.su``, written next to each object),
  plus the largest worst case over its callees, recursively. Functions without
  a ``.su`` entry (newlib) get an upper bound from their disassembly (the sum of
  every stack-pointer decrement). Recursion and indirect calls make the result
  unknown (``None``), with the reason.

Exception entry on the Cortex-M4F (ARMv7-M ARM, B1.5.7): the hardware pushes
the *basic* frame, 8 words = 32 bytes (r0-r3, r12, lr, pc, xPSR), or, when
``CONTROL.FPCA`` is set in the interrupted context, the *extended* frame,
26 words = 104 bytes (plus s0-s15, FPSCR and a reserved word). With lazy
stacking (``FPCCR.LSPEN = 1``, the reset value) the FP registers are not
written unless the handler itself uses the FPU, but their 72 bytes are
reserved all the same. ``CCR.STKALIGN = 1`` (the reset value) may add one word
to realign the frame to 8 bytes. So a fixed-point ISR that never touches the
FPU still needs room for the extended frame whenever the code it interrupts
has used the FPU; the figures below give both cases.

Examples
--------
>>> exception_frame_bytes(extended=False), exception_frame_bytes(extended=True)
(36, 108)
>>> [is_soft_double(n) for n in ("__aeabi_dadd", "__adddf3", "__aeabi_fadd", "ctrl_step")]
[True, True, False, False]
"""
from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

__all__ = [
    "BASIC_FRAME_BYTES",
    "register_list",
    "EXTENDED_FRAME_BYTES",
    "ALIGN_PAD_BYTES",
    "STM32F407VG_REGIONS",
    "MemoryRegion",
    "Symbol",
    "Section",
    "Instruction",
    "Function",
    "VectorEntry",
    "CallEdge",
    "CallGraph",
    "StackFrame",
    "StackUsage",
    "ElfImage",
    "exception_frame_bytes",
    "is_soft_double",
    "read_stack_usage",
    "worst_case_stack",
    "firmware_report",
    "format_report",
]

#: Exception entry frame without FP context: r0-r3, r12, lr, pc, xPSR [bytes].
BASIC_FRAME_BYTES = 32
#: With FP context (CONTROL.FPCA = 1): + s0-s15, FPSCR, reserved [bytes].
EXTENDED_FRAME_BYTES = 104
#: CCR.STKALIGN = 1: up to one word to align the frame to 8 bytes [bytes].
ALIGN_PAD_BYTES = 4


def exception_frame_bytes(extended: bool) -> int:
    """Stack taken by the hardware on exception entry, alignment word included [bytes]."""
    return (EXTENDED_FRAME_BYTES if extended else BASIC_FRAME_BYTES) + ALIGN_PAD_BYTES


@dataclass(frozen=True)
class MemoryRegion:
    """A memory of the chip: ``origin`` and ``length`` [bytes]."""
    name: str
    origin: int
    length: int

    def contains(self, addr: int, size: int = 0) -> bool:
        return self.origin <= addr and addr + size <= self.origin + self.length


#: RM0090 / DS8626: 1 MiB flash, 128 KiB SRAM (SRAM1 + SRAM2), 64 KiB CCM (data only).
STM32F407VG_REGIONS = (
    MemoryRegion("flash", 0x0800_0000, 1024 * 1024),
    MemoryRegion("sram", 0x2000_0000, 128 * 1024),
    MemoryRegion("ccm", 0x1000_0000, 64 * 1024),
)

_CORE_VECTORS = ("initial SP", "Reset", "NMI", "HardFault", "MemManage", "BusFault", "UsageFault",
                 None, None, None, None, "SVCall", "DebugMonitor", None, "PendSV", "SysTick")

_SOFT_DOUBLE = re.compile(
    r"^__aeabi_(?:d\w+|f2d|[iu]2d|u?l2d)$"                # RTABI: dadd, dmul, dcmplt, d2f, d2iz, f2d, i2d ...
    r"|^__(?:add|sub|mul|div|neg)df3$"                     # libgcc arithmetic
    r"|^__(?:eq|ne|lt|le|gt|ge|un|cmp)df2$"                # libgcc comparisons
    r"|^__(?:extendsfdf2|truncdfsf2)$"                     # float <-> double
    r"|^__fix(?:uns)?df[sd]i$|^__float(?:un)?[sd]idf$")    # double <-> integer


def is_soft_double(name: str) -> bool:
    """True for a software double-precision helper of the ARM RTABI or libgcc."""
    return bool(_SOFT_DOUBLE.match(name))


# --- the image ----------------------------------------------------------------------

@dataclass(frozen=True)
class Symbol:
    """One ELF symbol; ``addr`` without the Thumb bit, ``file`` for local symbols."""
    name: str
    addr: int
    size: int
    kind: str          # "func", "object", "notype", "section", ...
    bind: str          # "global", "local", "weak"
    absolute: bool
    file: str | None


@dataclass(frozen=True)
class Section:
    """An allocated section: run address ``vma``, load address ``lma`` [bytes]."""
    name: str
    vma: int
    lma: int
    size: int
    nobits: bool
    executable: bool
    writable: bool


@dataclass(frozen=True)
class Instruction:
    """One disassembled instruction (or a ``.word`` of a literal pool)."""
    addr: int
    mnemonic: str
    operands: str

    @property
    def is_data(self) -> bool:
        return self.mnemonic.startswith(".")

    def __str__(self) -> str:
        return f"{self.addr:08x}: {self.mnemonic} {self.operands}".rstrip()


@dataclass
class Function:
    """A function: every name at its address, its extent and its instructions."""
    name: str
    names: tuple[str, ...]
    addr: int
    size: int
    file: str | None
    instructions: list[Instruction] = field(default_factory=list)

    @property
    def end(self) -> int:
        return self.addr + self.size

    @property
    def instruction_count(self) -> int:
        return sum(1 for i in self.instructions if not i.is_data)


@dataclass(frozen=True)
class VectorEntry:
    """One word of the vector table."""
    index: int                 # 0: initial SP, 1: Reset, 16 + n: IRQ n
    exception: str | None      # "HardFault", "IRQ18" ...; None for a reserved slot
    value: int
    thumb: bool
    names: tuple[str, ...]     # functions at value & ~1 (weak aliases included)

    @property
    def target(self) -> int:
        return self.value & ~1


@dataclass(frozen=True)
class CallEdge:
    """``caller`` reaches ``callee`` at ``site``; ``callee`` is None when indirect or unresolved."""
    caller: str
    callee: str | None
    kind: str                  # "call", "tail" (branch out of the function), "indirect", "unresolved"
    site: Instruction


@dataclass
class CallGraph:
    """Functions reachable from ``root`` (root included) and the edges between them."""
    root: str
    functions: dict[str, Function]
    edges: dict[str, list[CallEdge]]

    @property
    def unknown(self) -> list[CallEdge]:
        """Indirect or unresolved calls: their targets are not in the graph."""
        return [e for es in self.edges.values() for e in es if e.callee is None]

    def callees(self, name: str) -> list[str]:
        out = []
        for e in self.edges.get(name, []):
            if e.callee is not None and e.callee not in out:
                out.append(e.callee)
        return out

    @property
    def instruction_count(self) -> int:
        """Static instruction count over the graph's functions (literal pools excluded)."""
        return sum(f.instruction_count for f in self.functions.values())


_COND = r"(?:eq|ne|cs|hs|cc|lo|mi|pl|vs|vc|hi|ls|ge|lt|gt|le|al)?"
_BRANCH = re.compile(rf"^(bl|blx|b|cbz|cbnz){_COND}(?:\.n|\.w)?$")
_TARGET = re.compile(r"^(?:r\d+,\s*)?([0-9a-f]+)(?:\s|$)")
_INSN = re.compile(r"^\s*([0-9a-f]+):\t(\S+)(?:\t(.*))?$")
_FUNC_HDR = re.compile(r"^([0-9a-f]+) <(.+)>:$")


def register_list(text: str) -> list[str]:
    """Registers of a list such as ``{r4, r5-r7, lr}`` or ``{d8-d9}``."""
    body = text[text.index("{") + 1:text.index("}")] if "{" in text else ""
    out = []
    for part in (p.strip() for p in body.split(",")):
        m = re.fullmatch(r"([a-z]+)(\d+)-[a-z]+(\d+)", part)
        if m:
            out += [f"{m.group(1)}{k}" for k in range(int(m.group(2)), int(m.group(3)) + 1)]
        elif part:
            out.append(part)
    return out


class ElfImage:
    """A linked firmware image.

    Parameters
    ----------
    elf : path
        The ELF file.
    objdump : str, optional
        The disassembler (default ``arm-none-eabi-objdump`` on PATH); only needed
        by the disassembly-based questions.
    regions : tuple of MemoryRegion, optional
        The chip's memories (default :data:`STM32F407VG_REGIONS`).
    """

    def __init__(self, elf: str | Path, objdump: str | None = None,
                 regions: tuple[MemoryRegion, ...] = STM32F407VG_REGIONS):
        from elftools.elf.elffile import ELFFile
        from elftools.elf.constants import SH_FLAGS
        self.path = Path(elf)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such ELF file")
        self.regions = regions
        self._objdump = objdump
        self._functions: dict[int, Function] | None = None
        with self.path.open("rb") as fh:
            ef = ELFFile(fh)
            if ef["e_machine"] != "EM_ARM":
                raise ValueError(f"{self.path}: not an ARM ELF ({ef['e_machine']})")
            loads = [s for s in ef.iter_segments() if s["p_type"] == "PT_LOAD"]
            self.sections: list[Section] = []
            self._data: dict[str, tuple[int, bytes]] = {}
            for sec in ef.iter_sections():
                if not sec["sh_flags"] & SH_FLAGS.SHF_ALLOC:
                    continue
                vma, size = sec["sh_addr"], sec["sh_size"]
                nobits = sec["sh_type"] == "SHT_NOBITS"
                lma = vma
                for seg in loads:
                    if size and seg.section_in_segment(sec):
                        lma = vma - seg["p_vaddr"] + seg["p_paddr"]
                        break
                self.sections.append(Section(
                    name=sec.name, vma=vma, lma=lma, size=size, nobits=nobits,
                    executable=bool(sec["sh_flags"] & SH_FLAGS.SHF_EXECINSTR),
                    writable=bool(sec["sh_flags"] & SH_FLAGS.SHF_WRITE)))
                if not nobits:
                    self._data[sec.name] = (vma, sec.data())
            self.symbols: list[Symbol] = []
            symtab = ef.get_section_by_name(".symtab")
            if symtab is None:
                raise ValueError(f"{self.path}: no symbol table (stripped?)")
            current_file = None
            for s in symtab.iter_symbols():
                kind = s["st_info"]["type"][4:].lower()
                if kind == "file":
                    current_file = s.name
                    continue
                if not s.name or s.name.startswith("$"):
                    continue                                  # mapping symbols $t, $d
                bind = s["st_info"]["bind"][4:].lower()
                value = s["st_value"]
                self.symbols.append(Symbol(
                    name=s.name, addr=value & ~1 if kind == "func" else value, size=s["st_size"],
                    kind=kind, bind=bind, absolute=s["st_shndx"] == "SHN_ABS",
                    file=current_file if bind == "local" else None))
        self._by_name: dict[str, list[Symbol]] = {}
        for s in self.symbols:
            self._by_name.setdefault(s.name, []).append(s)

    # --- symbols ------------------------------------------------------------------

    def symbol(self, name: str) -> Symbol:
        """The symbol ``name`` (a global one if both exist).

        Raises
        ------
        KeyError
            With the names of the image's functions that contain ``name``.
        """
        cands = self._by_name.get(name)
        if not cands:
            near = sorted({s.name for s in self.symbols if name.lower() in s.name.lower()})[:8]
            raise KeyError(f"{name}: no such symbol in {self.path.name}"
                           + (f" (similar: {', '.join(near)})" if near else ""))
        return sorted(cands, key=lambda s: s.bind == "local")[0]

    def has_symbol(self, name: str) -> bool:
        return name in self._by_name

    def symbols_at(self, addr: int, kind: str = "func") -> tuple[str, ...]:
        """Names of the symbols of ``kind`` at ``addr`` (Thumb bit ignored for functions)."""
        a = addr & ~1 if kind == "func" else addr
        return tuple(sorted(s.name for s in self.symbols if s.kind == kind and s.addr == a))

    # --- sections and memory ------------------------------------------------------

    def region_of(self, addr: int) -> MemoryRegion | None:
        return next((r for r in self.regions if r.contains(addr)), None)

    def memory_use(self) -> dict[str, dict]:
        """Per region: ``used`` (extent from the region's origin to the end of the last
        section in it, alignment gaps included), ``sum`` (of section sizes), ``limit``
        and the sections, as (name, size, "load"/"run"). A loaded section whose run
        address is elsewhere (``.data``) counts in flash by its load image."""
        use = {r.name: {"used": 0, "sum": 0, "limit": r.length, "sections": []} for r in self.regions}

        def add(region, name, start, size, how):
            if region is None or size == 0:
                return
            u = use[region.name]
            u["used"] = max(u["used"], start + size - region.origin)
            u["sum"] += size
            u["sections"].append((name, size, how))

        for s in self.sections:
            run = self.region_of(s.vma)
            if not s.nobits:
                load = self.region_of(s.lma)
                add(load, s.name, s.lma, s.size, "load")
                if run is not load:
                    add(run, s.name, s.vma, s.size, "run")
            else:
                add(run, s.name, s.vma, s.size, "run")
        return use

    def read(self, addr: int, size: int) -> bytes:
        """Bytes of the image at a run address (loaded sections only)."""
        for vma, data in self._data.values():
            if vma <= addr and addr + size <= vma + len(data):
                return data[addr - vma:addr - vma + size]
        raise ValueError(f"0x{addr:08x}+{size}: not in a loaded section")

    # --- vector table -------------------------------------------------------------

    def vector_table(self, section: str = ".isr_vector") -> list[VectorEntry]:
        """Decode the vector table: entry 0 is the initial SP, then the handlers.

        The table is the section ``section`` or, without it, the loaded section at
        the flash origin (where the core fetches it after reset, VTOR = 0 aliased).
        """
        sec = next((s for s in self.sections if s.name == section), None)
        if sec is None:
            flash = self.regions[0].origin
            sec = next((s for s in self.sections if not s.nobits and s.lma == flash), None)
        if sec is None:
            raise ValueError(f"{self.path.name}: no vector table ({section} or at the flash origin)")
        data = self.read(sec.vma, sec.size)
        out = []
        for k in range(sec.size // 4):
            value = int.from_bytes(data[4 * k:4 * k + 4], "little")
            exc = _CORE_VECTORS[k] if k < 16 else f"IRQ{k - 16}"
            names = self.symbols_at(value) if (k > 0 and value) else ()
            out.append(VectorEntry(index=k, exception=exc, value=value, thumb=bool(value & 1), names=names))
        return out

    # --- disassembly --------------------------------------------------------------

    def _disassemble(self) -> dict[int, Function]:
        tool = self._objdump or shutil.which("arm-none-eabi-objdump")
        if not tool:
            raise FileNotFoundError("arm-none-eabi-objdump not found: apt-get install binutils-arm-none-eabi")
        text = subprocess.run([tool, "-d", "--no-show-raw-insn", str(self.path)], check=True,
                              capture_output=True, text=True).stdout
        insns = []
        for line in text.splitlines():
            m = _INSN.match(line)
            if m:
                ops = (m.group(3) or "").split("@")[0].split(";")[0].strip()
                insns.append(Instruction(int(m.group(1), 16), m.group(2), ops))
        # Functions: every FUNC symbol, grouped by address (weak aliases).
        groups: dict[int, list[Symbol]] = {}
        for s in self.symbols:
            if s.kind == "func":
                groups.setdefault(s.addr, []).append(s)
        starts = sorted(groups)
        funcs: dict[int, Function] = {}
        rank = {"global": 0, "local": 1, "weak": 2}
        for k, a in enumerate(starts):
            syms = sorted(groups[a], key=lambda s: (rank.get(s.bind, 3), s.name))
            size = max(s.size for s in syms)
            if size == 0:                                     # assembler without .size
                size = (starts[k + 1] if k + 1 < len(starts) else a + 2) - a
            funcs[a] = Function(name=syms[0].name, names=tuple(sorted(s.name for s in syms)), addr=a,
                                size=size, file=syms[0].file)
        spans = sorted(funcs.values(), key=lambda f: f.addr)
        j = 0
        for ins in insns:
            while j < len(spans) and ins.addr >= spans[j].end:
                j += 1
            if j < len(spans) and spans[j].addr <= ins.addr < spans[j].end:
                spans[j].instructions.append(ins)
        return funcs

    @property
    def functions(self) -> dict[int, Function]:
        """Functions by start address (disassembled on first use)."""
        if self._functions is None:
            self._functions = self._disassemble()
        return self._functions

    def function(self, name: str) -> Function:
        """The function whose names include ``name``."""
        for f in self.functions.values():
            if name in f.names:
                return f
        raise KeyError(f"{name}: no such function in {self.path.name}")

    def function_at(self, addr: int) -> Function | None:
        """The function containing ``addr``."""
        a = addr & ~1
        for f in self.functions.values():
            if f.addr <= a < f.end:
                return f
        return None

    def edges(self, func: Function) -> list[CallEdge]:
        """Calls and tail calls out of ``func``, and its indirect transfers."""
        out = []
        for ins in func.instructions:
            if ins.is_data:
                continue
            mn, ops = ins.mnemonic, ins.operands
            m = _BRANCH.match(mn)
            if m:
                t = _TARGET.match(ops)
                base = m.group(1)
                if t is None:                              # blx rN / bx is not matched here
                    if base in ("bl", "blx"):
                        out.append(CallEdge(func.name, None, "indirect", ins))
                    continue
                target = int(t.group(1), 16)
                is_call = base in ("bl", "blx")
                if func.addr <= target < func.end and not (is_call and target == func.addr):
                    continue                               # a branch inside the function
                callee = self.function_at(target)
                if callee is None:
                    out.append(CallEdge(func.name, None, "unresolved", ins))
                else:
                    out.append(CallEdge(func.name, callee.name, "call" if is_call else "tail", ins))
                continue
            if re.match(rf"^bx{_COND}(?:\.n)?$", mn):
                if ops != "lr":
                    out.append(CallEdge(func.name, None, "indirect", ins))   # bx rN: indirect jump
                continue
            if re.match(r"^(?:ldr|mov)", mn) and ops.split(",")[0].strip() == "pc":
                returns = ops == "pc, lr" or (mn.startswith("ldr") and re.search(r"\[sp\],\s*#4$", ops))
                if not returns:
                    out.append(CallEdge(func.name, None, "indirect", ins))   # ldr pc, ... / mov pc, rN
        return out

    def call_graph(self, root: str) -> CallGraph:
        """Every function reachable from ``root`` by direct calls and tail calls."""
        start = self.function(root)
        funcs = {start.name: start}
        edges: dict[str, list[CallEdge]] = {}
        todo = [start]
        while todo:
            f = todo.pop()
            edges[f.name] = es = self.edges(f)
            for e in es:
                if e.callee is not None and e.callee not in funcs:
                    g = self.function(e.callee)
                    funcs[g.name] = g
                    todo.append(g)
        return CallGraph(root=start.name, functions=funcs, edges=edges)

    def fp_instructions(self, names: Iterable[str]) -> list[tuple[str, Instruction]]:
        """VFP/NEON instructions in the functions ``names``: any ``v``-prefixed mnemonic
        (vmov, vadd.f32, vldr, vpush, vmrs ...) or a coprocessor 10/11 access."""
        out = []
        for n in names:
            f = self.function(n)
            for ins in f.instructions:
                if ins.is_data:
                    continue
                if ins.mnemonic.startswith("v") or (
                        re.match(r"^(?:mrc|mcr|mrrc|mcrr|ldc|stc|cdp)", ins.mnemonic)
                        and re.match(r"^p1[01]\b", ins.operands)):
                    out.append((f.name, ins))
        return out

    def soft_double(self) -> dict[str, list]:
        """Software double-precision helpers: ``symbols`` linked into the image and
        ``calls`` to them (caller, callee, instruction), over the whole image."""
        syms = sorted({s.name for s in self.symbols if is_soft_double(s.name)})
        calls = []
        for f in self.functions.values():
            for e in self.edges(f):
                if e.callee is not None:
                    callee = self.function(e.callee)
                    hit = [n for n in callee.names if is_soft_double(n)]
                    if hit:
                        calls.append((f.name, hit[0], e.site))
        return {"symbols": syms, "calls": calls}


# --- stack ----------------------------------------------------------------------------

@dataclass(frozen=True)
class StackFrame:
    """One function's own stack use [bytes] and where the number comes from."""
    name: str
    bytes: int | None          # None: dynamic (unbounded) frame
    source: str                # ".su static", ".su dynamic,bounded", "disassembly" ...


@dataclass
class StackUsage:
    """Worst-case stack of a call tree [bytes], without an exception frame.

    ``bytes`` is None when some frame or callee is unknown (``unknown``) or the
    graph is recursive (``recursion``); ``path`` is the deepest chain.
    """
    root: str
    bytes: int | None
    path: list[str]
    frames: dict[str, StackFrame]
    unknown: list[str]
    recursion: list[list[str]]


def read_stack_usage(build_dir: str | Path) -> dict[str, list[tuple[str, int, str]]]:
    """Entries of every ``*.su`` under ``build_dir``: name -> [(source file, bytes, qualifier)].

    A line of GCC's ``-fstack-usage`` reads ``file.c:line:col:name<TAB>bytes<TAB>qualifier``
    (qualifier ``static``, ``dynamic`` or ``dynamic,bounded``).
    """
    out: dict[str, list[tuple[str, int, str]]] = {}
    for p in sorted(Path(build_dir).rglob("*.su")):
        for line in p.read_text(encoding="utf-8", errors="replace").splitlines():
            parts = line.split("\t")
            if len(parts) != 3:
                continue
            loc, nbytes, qual = parts
            src, _, _, name = loc.rsplit(":", 3) if loc.count(":") >= 3 else (loc, "", "", loc)
            out.setdefault(name, []).append((Path(src).name, int(nbytes), qual.strip()))
    return out


def _disassembly_frame(func: Function) -> int | None:
    """Upper bound of a function's frame: the sum of every stack-pointer decrement
    (push, stmdb sp!, vpush, sub sp, str ..., [sp, #-n]!); None if SP is set from a register."""
    total = 0
    for ins in func.instructions:
        mn, ops = ins.mnemonic, ins.operands
        if ins.is_data:
            continue
        if mn.startswith("push") or (mn.startswith("stmdb") and ops.startswith("sp!")):
            total += 4 * len(register_list(ops))
        elif mn.startswith("vpush") or (mn.startswith("vstmdb") and ops.startswith("sp!")):
            total += sum(8 if r.startswith("d") else 4 for r in register_list(ops))
        elif re.match(r"^subw?(?:\.w)?$", mn) and ops.startswith("sp"):
            m = re.search(r"#(\d+)$", ops)
            if m is None:
                return None                                 # sub sp, sp, rN: dynamic
            total += int(m.group(1))
        elif mn.startswith("str") and re.search(r"\[sp,\s*#-(\d+)\]!", ops):
            total += int(re.search(r"\[sp,\s*#-(\d+)\]!", ops).group(1))
        elif mn.startswith("mov") and ops.split(",")[0].strip() == "sp":
            return None
    return total


def _frame(func: Function, su: dict[str, list[tuple[str, int, str]]]) -> StackFrame:
    for name in (func.name, *func.names, func.name.split(".")[0]):
        cands = su.get(name)
        if not cands:
            continue
        if func.file is not None:                          # a static function: its own file's entry
            same = [c for c in cands if c[0] == func.file]
            cands = same or cands
        _, nbytes, qual = max(cands, key=lambda c: c[1])
        if qual.startswith("dynamic") and "bounded" not in qual:
            return StackFrame(func.name, None, f".su {qual}")
        return StackFrame(func.name, nbytes, f".su {qual}")
    return StackFrame(func.name, _disassembly_frame(func), "disassembly")


def worst_case_stack(image: ElfImage, root: str, su: dict | None = None,
                     build_dir: str | Path | None = None) -> StackUsage:
    """Worst-case stack of ``root`` and everything it calls [bytes], no exception frame.

    Parameters
    ----------
    image : ElfImage
    root : str
        Function name.
    su : dict, optional
        From :func:`read_stack_usage`; read from ``build_dir`` (default: the ELF's
        folder) when not given.
    """
    if su is None:
        su = read_stack_usage(build_dir if build_dir is not None else image.path.parent)
    graph = image.call_graph(root)
    frames = {n: _frame(f, su) for n, f in graph.functions.items()}
    unknown = [f"{e.caller}: {e.kind} transfer at {e.site}" for e in graph.unknown]
    unknown += [f"{n}: frame unknown ({fr.source})" for n, fr in frames.items() if fr.bytes is None]
    recursion: list[list[str]] = []
    memo: dict[str, tuple[int | None, list[str]]] = {}

    def visit(name: str, stack: list[str]) -> tuple[int | None, list[str]]:
        if name in stack:
            recursion.append(stack[stack.index(name):] + [name])
            return None, [name]
        if name in memo:
            return memo[name]
        own = frames[name].bytes
        best, best_path, known = 0, [], True
        for c in graph.callees(name):
            b, p = visit(c, stack + [name])
            if b is None:
                known = False
            elif b >= best:
                best, best_path = b, p
        res = (own + best if own is not None and known else None, [name] + best_path)
        memo[name] = res
        return res

    total, path = visit(graph.root, [])
    if unknown:
        total = None
    return StackUsage(root=graph.root, bytes=total, path=path, frames=frames, unknown=unknown,
                      recursion=recursion)


# --- the report -------------------------------------------------------------------------

def firmware_report(build, isr: str = "ADC_IRQHandler", break_isr: str = "TIM1_BRK_TIM9_IRQHandler",
                    reset: str = "Reset_Handler") -> dict:
    """Sizes, stack and the control ISR's static figures of a firmware build.

    Parameters
    ----------
    build : FirmwareBuild or path
        A :class:`~pll_codegen.firmware_build.FirmwareBuild` or the ELF's path; the
        ``.su`` files are searched under the ELF's folder.

    Returns
    -------
    dict
        ``flash_bytes``, ``ram_bytes`` (.data + .bss + the stack reserve),
        ``ram_static_bytes`` (.data + .bss), ``ccm_bytes`` and their ``*_limit``;
        ``stack_reserve_bytes`` (linker symbol ``_min_stack``);
        ``stack_bytes_isr``: the control ISR's worst case with the extended
        exception frame (FPCA set in the interrupted code) and the alignment word,
        ``stack_bytes_isr_basic``: the same with the basic frame,
        ``stack_bytes_isr_frames``: its call tree without the exception frame,
        ``isr_stack_path``; ``isr_static_instructions``: instructions of the ISR
        and its callees, ``isr_functions``; ``isr_fp_instructions``,
        ``break_fp_instructions`` (lists of text); ``soft_double_symbols``,
        ``soft_double_calls``; ``thread_fp`` (the code the ISR interrupts uses the
        FPU: the extended frame can really occur); ``stack_bytes_thread`` (reset
        handler and main), ``stack_bytes_total`` (thread + control ISR + break ISR
        preempting it + a fault on top, each with the frame it can really get),
        ``unknown`` (indirect calls, unknown frames, recursion).
    """
    elf = Path(getattr(build, "elf", build))
    img = ElfImage(elf)
    su = read_stack_usage(elf.parent)
    mem = img.memory_use()
    isr_g = img.call_graph(isr)
    brk_g = img.call_graph(break_isr)
    thr_g = img.call_graph(reset)
    isr_s = worst_case_stack(img, isr, su)
    brk_s = worst_case_stack(img, break_isr, su)
    thr_s = worst_case_stack(img, reset, su)
    vt = img.vector_table()
    hard = next(e for e in vt if e.exception == "HardFault")
    fault_name = img.function_at(hard.target).name if img.function_at(hard.target) else None
    flt_s = worst_case_stack(img, fault_name, su) if fault_name else None
    isr_fp = img.fp_instructions(isr_g.functions)
    brk_fp = img.fp_instructions(brk_g.functions)
    thread_fp = img.fp_instructions(thr_g.functions)
    sd = img.soft_double()
    reserve = img.symbol("_min_stack").addr if img.has_symbol("_min_stack") else None

    def plus(a, b):
        return None if a is None or b is None else a + b

    isr_frames = isr_s.bytes
    # Nesting: thread -> control ISR -> break ISR (higher priority) -> a fault. Each
    # exception frame is extended only if the interrupted context has used the FPU.
    total = thr_s.bytes
    total = plus(total, plus(isr_s.bytes, exception_frame_bytes(bool(thread_fp))))
    total = plus(total, plus(brk_s.bytes, exception_frame_bytes(bool(isr_fp))))
    if flt_s is not None:
        total = plus(total, plus(flt_s.bytes, exception_frame_bytes(bool(brk_fp))))
    return {
        "elf": str(elf),
        "flash_bytes": mem["flash"]["used"],
        "flash_limit": mem["flash"]["limit"],
        "ram_bytes": mem["sram"]["used"],
        # the one name used: the linker script's stack reserve is not static data
        "ram_static_bytes": sum(s for n, s, _ in mem["sram"]["sections"] if n != ".stack_reserve"),
        "ram_limit": mem["sram"]["limit"],
        "ccm_bytes": mem["ccm"]["used"],
        "ccm_limit": mem["ccm"]["limit"],
        "memory": mem,
        "stack_reserve_bytes": reserve,
        "stack_bytes_isr": plus(isr_frames, exception_frame_bytes(True)),
        "stack_bytes_isr_basic": plus(isr_frames, exception_frame_bytes(False)),
        "stack_bytes_isr_frames": isr_frames,
        "isr_stack_path": [(n, isr_s.frames[n].bytes, isr_s.frames[n].source) for n in isr_s.path],
        "isr_static_instructions": isr_g.instruction_count,
        "isr_functions": sorted(isr_g.functions),
        "isr_fp_instructions": [f"{n}: {i}" for n, i in isr_fp],
        "break_fp_instructions": [f"{n}: {i}" for n, i in brk_fp],
        "thread_fp": bool(thread_fp),
        "soft_double_symbols": sd["symbols"],
        "soft_double_calls": [f"{c} -> {d} at {i.addr:08x}" for c, d, i in sd["calls"]],
        "stack_bytes_break_isr": plus(brk_s.bytes, exception_frame_bytes(True)),
        "stack_bytes_thread": thr_s.bytes,
        "stack_bytes_total": total,
        "unknown": isr_s.unknown + brk_s.unknown + thr_s.unknown
                   + [" -> ".join(c) for c in isr_s.recursion + brk_s.recursion + thr_s.recursion],
    }


def format_report(rep: dict) -> str:
    """The report of :func:`firmware_report` as Markdown text."""
    def kib(n, lim):
        return f"{n} B of {lim // 1024} KiB ({100.0 * n / lim:.2f} %)"

    def num(v):
        return "unknown" if v is None else f"{v} B"

    path = " -> ".join(f"{n} ({'?' if b is None else b} B, {src})" for n, b, src in rep["isr_stack_path"])
    lines = [
        f"Firmware `{Path(rep['elf']).name}`",
        "",
        "| memory | used |",
        "|---|---|",
        f"| flash (vector table, code, rodata, .data image) | {kib(rep['flash_bytes'], rep['flash_limit'])} |",
        f"| SRAM (.data + .bss {rep['ram_static_bytes']} B, stack reserve "
        f"{rep['stack_reserve_bytes']} B) | {kib(rep['ram_bytes'], rep['ram_limit'])} |",
        f"| CCM (controller state) | {kib(rep['ccm_bytes'], rep['ccm_limit'])} |",
        "",
        f"Control ISR worst-case stack: {num(rep['stack_bytes_isr'])} with the extended exception frame "
        f"({EXTENDED_FRAME_BYTES} + {ALIGN_PAD_BYTES} B), {num(rep['stack_bytes_isr_basic'])} with the basic "
        f"frame ({BASIC_FRAME_BYTES} + {ALIGN_PAD_BYTES} B); call tree {num(rep['stack_bytes_isr_frames'])}: {path}.",
        "The extended frame is reserved whenever the interrupted code has used the FPU (CONTROL.FPCA = 1), "
        "even though the fixed-point ISR never touches it (lazy stacking writes nothing, but reserves the "
        "space); here the interrupted thread code "
        + ("uses" if rep["thread_fp"] else "never uses") + " the FPU.",
        f"Nested worst case (thread + control ISR + break ISR + fault): {num(rep['stack_bytes_total'])} "
        f"(thread alone {num(rep['stack_bytes_thread'])}), stack reserve {num(rep['stack_reserve_bytes'])}.",
        f"Control ISR static size: {rep['isr_static_instructions']} instructions in "
        f"{', '.join(rep['isr_functions'])}.",
        f"FP instructions in the ISR's call tree: {len(rep['isr_fp_instructions'])}; software double "
        f"helpers in the image: {', '.join(rep['soft_double_symbols']) or 'none'}.",
    ]
    if rep["unknown"]:
        lines.append("Unknown: " + "; ".join(rep["unknown"]))
    return "\n".join(lines) + "\n"
