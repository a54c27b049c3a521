"""The firmware ELF, read once: sections, symbols, load images, disassembly, DWARF.

One reader for every question asked of a linked image, by the static checks
(:mod:`pll_codegen.elfcheck`) and by the processor-in-the-loop emulator
(:mod:`host_sim.pil`). It reads the file with ``pyelftools`` and disassembles it
with ``arm-none-eabi-objdump -d`` (once, on first use); nothing runs the code.

* **symbols**: :meth:`ElfImage.symbol`, :meth:`ElfImage.addr`, :meth:`ElfImage.symbols_at`;
* **sections and memory**: :attr:`ElfImage.sections` (run address VMA, load address
  LMA from the program headers), :meth:`ElfImage.memory_use` per region of the chip,
  :attr:`ElfImage.loads` (what a loader writes: every allocated section at its run
  address and the load images of the sections that run elsewhere, ``.data``),
  :meth:`ElfImage.read`;
* **vector table** (:meth:`ElfImage.vector_table`, :meth:`ElfImage.vector`): the initial
  SP and every handler address of ``.isr_vector``, its Thumb bit, and the function
  names at that address (weak aliases share an address, so an entry has several names);
* **disassembly**: :attr:`ElfImage.instructions` (address, size, mnemonic, operands;
  literal pools as ``.word`` data), :attr:`ElfImage.functions`,
  :meth:`ElfImage.function_at`;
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
* **DWARF**: :meth:`ElfImage.struct_layout` (a typedef'd struct's size and member
  offsets) and :meth:`ElfImage.inline_chain` (the inlined functions at an address).

:func:`load_image` caches the parsed image per path and modification time.

Examples
--------
>>> [is_soft_double(n) for n in ("__aeabi_dadd", "__adddf3", "__aeabi_fadd", "ctrl_step")]
[True, True, False, False]
>>> register_list("{r4, r5-r7, lr}")
['r4', 'r5', 'r6', 'r7', 'lr']
"""
from __future__ import annotations

import bisect
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterable

__all__ = [
    "register_list",
    "STM32F407VG_REGIONS",
    "MemoryRegion",
    "Symbol",
    "Section",
    "Instruction",
    "Function",
    "VectorEntry",
    "CallEdge",
    "CallGraph",
    "ElfImage",
    "is_soft_double",
    "load_image",
]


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
    """One disassembled instruction (or a ``.word`` of a literal pool); ``operands``
    without objdump's comment, ``size`` the encoding's length [bytes]."""
    addr: int
    mnemonic: str
    operands: str
    size: int = 0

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
#: a line of ``objdump -d`` (raw encoding shown): address, encoding, then mnemonic and operands
_RAW_LINE = re.compile(r"^(\s*[0-9a-f]+:)\t([0-9a-f ]+)\t(.*)$")
_ENCODING = re.compile(r"^(?:[0-9a-f]{4,8} ?)+$")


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
        self._instructions: list[Instruction] | None = None
        self._layouts: dict[str, tuple[int, dict[str, int]]] | None = None
        self._inline: dict[int, tuple] | None = None
        with self.path.open("rb") as fh:
            ef = ELFFile(fh)
            if ef["e_machine"] != "EM_ARM":
                raise ValueError(f"{self.path}: not an ARM ELF ({ef['e_machine']})")
            loads = [s for s in ef.iter_segments() if s["p_type"] == "PT_LOAD"]
            self.sections: list[Section] = []
            #: (address, bytes) a loader writes: allocated sections at their run address,
            #: then the load images (LMA) of the segments that run elsewhere (.data)
            self.loads: list[tuple[int, bytes]] = []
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
                if not nobits and size:
                    self.loads.append((vma, sec.data()))
            for seg in loads:
                if seg["p_filesz"] and seg["p_paddr"] != seg["p_vaddr"]:
                    self.loads.append((seg["p_paddr"], seg.data()))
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

    def addr(self, name: str) -> int:
        """Address of the symbol ``name`` (functions without the Thumb bit); KeyError if absent."""
        return self.symbol(name).addr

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
        for base, data in self.loads:
            if base <= addr and addr + size <= base + len(data):
                return data[addr - base:addr - base + size]
        raise ValueError(f"0x{addr:08x}+{size}: not in a loaded section")

    def word(self, addr: int) -> int:
        """The little-endian 32-bit word at ``addr`` (run or load address)."""
        return int.from_bytes(self.read(addr, 4), "little")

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

    def vector(self, index: int, section: str = ".isr_vector") -> int:
        """Word ``index`` of the vector table (0: initial SP, 1: reset, 16 + n: IRQ n), as
        the core reads it: ``section`` or, without it, the flash origin."""
        sec = next((s for s in self.sections if s.name == section), None)
        base = sec.vma if sec is not None else self.regions[0].origin
        return self.word(base + 4 * index)

    # --- disassembly --------------------------------------------------------------

    def _objdump_lines(self) -> list[str]:
        tool = self._objdump or shutil.which("arm-none-eabi-objdump")
        if not tool:
            raise FileNotFoundError("arm-none-eabi-objdump not found: apt-get install binutils-arm-none-eabi")
        return subprocess.run([tool, "-d", str(self.path)], check=True, capture_output=True,
                              text=True).stdout.splitlines()

    @property
    def instructions(self) -> list[Instruction]:
        """Every disassembled line (instructions and literal-pool data) in address order."""
        if self._instructions is None:
            out = []
            for line in self._objdump_lines():
                raw = _RAW_LINE.match(line)
                if raw is None:
                    continue
                m = _INSN.match(f"{raw.group(1)}\t{raw.group(3)}")
                if m is None:
                    continue
                enc = raw.group(2).strip()
                size = sum(len(h) // 2 for h in enc.split()) if _ENCODING.match(enc) else 0
                ops = (m.group(3) or "").split("@")[0].split(";")[0].strip()
                out.append(Instruction(int(m.group(1), 16), m.group(2), ops, size))
            self._instructions = out
        return self._instructions

    def _disassemble(self) -> dict[int, Function]:
        insns = self.instructions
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


    # --- DWARF ----------------------------------------------------------------------

    def struct_layout(self, name: str) -> tuple[int, dict[str, int]] | None:
        """(byte size, member -> offset) of the struct behind the typedef ``name``, from
        the DWARF; None without debug information or without that typedef."""
        if self._layouts is None:
            self._layouts = self._read_struct_layouts()
        return self._layouts.get(name)

    def _read_struct_layouts(self) -> dict[str, tuple[int, dict[str, int]]]:
        from elftools.elf.elffile import ELFFile
        out: dict[str, tuple[int, dict[str, int]]] = {}
        with self.path.open("rb") as fh:
            ef = ELFFile(fh)
            if not ef.has_dwarf_info():
                return out
            for cu in ef.get_dwarf_info().iter_CUs():
                for die in cu.iter_DIEs():
                    if die.tag != "DW_TAG_typedef" or "DW_AT_name" not in die.attributes:
                        continue
                    name = die.attributes["DW_AT_name"].value.decode()
                    if name in out or "DW_AT_type" not in die.attributes:
                        continue
                    st = die.get_DIE_from_attribute("DW_AT_type")
                    if st.tag != "DW_TAG_structure_type" or "DW_AT_byte_size" not in st.attributes:
                        continue
                    members = {}
                    for m in st.iter_children():
                        if m.tag == "DW_TAG_member" and "DW_AT_data_member_location" in m.attributes:
                            members[m.attributes["DW_AT_name"].value.decode()] = \
                                m.attributes["DW_AT_data_member_location"].value
                    out[name] = (st.attributes["DW_AT_byte_size"].value, members)
        return out

    def inline_chain(self, addr: int) -> tuple:
        """``((function, line in it), ...)`` from the outermost function to the innermost
        inlined one at ``addr`` (DWARF inline tree and line table); without debug
        information, the function containing ``addr`` (line 0)."""
        if self._inline is None:
            self._inline = self._read_inline_tree()
        chain = self._inline.get(addr)
        if chain is None:
            f = self.function_at(addr)
            chain = ((f.name if f is not None else "?", 0),)
        return chain

    def _read_inline_tree(self) -> dict[int, tuple]:
        from elftools.elf.elffile import ELFFile
        with self.path.open("rb") as fh:
            ef = ELFFile(fh)
            if not ef.has_dwarf_info():
                return {}
            dw = ef.get_dwarf_info()
            rl = dw.range_lists()
            addrs = sorted(i.addr for i in self.instructions if not i.is_data)
            frames: dict[int, list] = {}             # addr -> [(depth, name, call_line)]
            lines: dict[int, int] = {}

            def name_of(die):
                for _ in range(8):
                    if "DW_AT_name" in die.attributes:
                        return die.attributes["DW_AT_name"].value.decode()
                    for a in ("DW_AT_abstract_origin", "DW_AT_specification"):
                        if a in die.attributes:
                            die = die.get_DIE_from_attribute(a)
                            break
                    else:
                        return "?"
                return "?"

            def ranges(die, cu, cu_base):
                at = die.attributes
                if "DW_AT_low_pc" in at and "DW_AT_high_pc" in at:
                    lo, hi = at["DW_AT_low_pc"].value, at["DW_AT_high_pc"]
                    return [(lo, hi.value if hi.form == "DW_FORM_addr" else lo + hi.value)]
                if "DW_AT_ranges" in at and rl is not None:
                    out, base = [], cu_base
                    for e in rl.get_range_list_at_offset(at["DW_AT_ranges"].value, cu=cu):
                        if hasattr(e, "base_address"):
                            base = e.base_address
                        elif e.is_absolute:
                            out.append((e.begin_offset, e.end_offset))
                        else:
                            out.append((base + e.begin_offset, base + e.end_offset))
                    return out
                return []

            for cu in dw.iter_CUs():
                top = cu.get_top_DIE()
                cu_base = top.attributes["DW_AT_low_pc"].value if "DW_AT_low_pc" in top.attributes else 0

                def walk(die, depth):
                    for child in die.iter_children():
                        d = depth
                        if child.tag in ("DW_TAG_subprogram", "DW_TAG_inlined_subroutine"):
                            call_line = child.attributes["DW_AT_call_line"].value \
                                if "DW_AT_call_line" in child.attributes else 0
                            nm = name_of(child)
                            for lo, hi in ranges(child, cu, cu_base):
                                for k in range(bisect.bisect_left(addrs, lo), bisect.bisect_left(addrs, hi)):
                                    frames.setdefault(addrs[k], []).append((depth, nm, call_line))
                            d = depth + 1
                        if child.has_children:
                            walk(child, d)
                walk(top, 0)
                lp = dw.line_program_for_CU(cu)
                if lp is None:
                    continue
                for ent in lp.get_entries():
                    st = ent.state
                    if st is not None and not st.end_sequence:
                        lines[st.address] = st.line
        laddrs = sorted(lines)
        out = {}
        for a, fr in frames.items():
            fr.sort()
            k = bisect.bisect_right(laddrs, a) - 1
            line = lines[laddrs[k]] if k >= 0 else 0
            chain = []
            for i, (_, nm, _) in enumerate(fr):
                at_line = fr[i + 1][2] if i + 1 < len(fr) else line   # where the next frame is inlined
                chain.append((nm, at_line))
            out[a] = tuple(chain)
        return out


@lru_cache(maxsize=8)
def _image(elf: str, mtime_ns: int) -> ElfImage:
    return ElfImage(elf)


def load_image(elf: str | Path) -> ElfImage:
    """The parsed image of ``elf``, shared (cached per path and modification time)."""
    p = Path(elf)
    return _image(str(p), p.stat().st_mtime_ns)
