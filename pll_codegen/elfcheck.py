"""Static checks of the firmware ELF: vector table, call graph, FP use, sizes, stack.

Everything here reads the linked image through :class:`pll_codegen.elf.ElfImage`
(``pyelftools`` and ``arm-none-eabi-objdump -d``, see :mod:`pll_codegen.elf` for the
symbols, sections, memory use, vector table, call graph, FP instructions and software
double helpers it answers); nothing runs the code. This module adds:

* **worst-case stack** (:func:`worst_case_stack`): a function's own frame from
  GCC's ``-fstack-usage`` files (``<obj>.su``, written next to each object),
  plus the largest worst case over its callees, recursively. Functions without
  a ``.su`` entry (newlib) get an upper bound from their disassembly (the sum of
  every stack-pointer decrement). Recursion and indirect calls make the result
  unknown (``None``), with the reason;
* **the firmware report** (:func:`firmware_report`, :func:`format_report`): memory
  per region, the control ISR's stack with its exception frames, its static size,
  FP use and software doubles.

Memory use is per region, from the sections' flags, run addresses (VMA) and load
addresses (LMA, from the program headers), not from their names. Flash holds every
loaded section's image (vector table, code, read-only data, the initial values of
``.data``); SRAM holds ``.data``, ``.bss`` and the linker's stack reserve; CCM the
``.ccmbss`` state.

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

The image's names (:class:`ElfImage`, :class:`Function`, :func:`register_list`, ...)
are re-exported here for the callers that import them from this module.

Examples
--------
>>> exception_frame_bytes(extended=False), exception_frame_bytes(extended=True)
(36, 108)
>>> [is_soft_double(n) for n in ("__aeabi_dadd", "__adddf3", "__aeabi_fadd", "ctrl_step")]
[True, True, False, False]
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from .elf import (STM32F407VG_REGIONS, CallEdge, CallGraph, ElfImage, Function, Instruction, MemoryRegion,
                  Section, Symbol, VectorEntry, is_soft_double, load_image, register_list)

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
    "load_image",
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
                    reset: str = "Reset_Handler", task: str = "PendSV_Handler") -> dict:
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
        ``break_fp_instructions``, ``observer_fp_instructions`` (the observer task's,
        PendSV; lists of text); ``stack_bytes_observer``; ``soft_double_symbols``,
        ``soft_double_calls``; ``thread_fp`` (the code the ISR interrupts uses the
        FPU: the extended frame can really occur); ``stack_bytes_thread`` (reset
        handler and main), ``stack_bytes_total`` (thread + the observer task + control ISR
        preempting it + break ISR + a fault on top, each with the frame it can really get),
        ``unknown`` (indirect calls, unknown frames, recursion).
    """
    elf = Path(getattr(build, "elf", build))
    img = load_image(elf)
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
    # the observer task (PendSV, below the control ISR, which may preempt it)
    has_task = img.has_symbol(task)
    task_s = worst_case_stack(img, task, su) if has_task else None
    task_fp = img.fp_instructions(img.call_graph(task).functions) if has_task else []
    thread_fp = img.fp_instructions(thr_g.functions)
    sd = img.soft_double()
    reserve = img.symbol("_min_stack").addr if img.has_symbol("_min_stack") else None

    def plus(a, b):
        return None if a is None or b is None else a + b

    isr_frames = isr_s.bytes
    # Nesting: thread -> the observer task -> control ISR -> break ISR (higher priority) ->
    # a fault. Each exception frame is extended only if the interrupted context has used
    # the FPU.
    total = thr_s.bytes
    below = bool(thread_fp)
    if task_s is not None:
        total = plus(total, plus(task_s.bytes, exception_frame_bytes(below)))
        below = bool(task_fp)
    total = plus(total, plus(isr_s.bytes, exception_frame_bytes(below)))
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
        "observer_fp_instructions": [f"{n}: {i}" for n, i in task_fp],
        "stack_bytes_observer": None if task_s is None else plus(task_s.bytes, exception_frame_bytes(True)),
        "thread_fp": bool(thread_fp),
        "soft_double_symbols": sd["symbols"],
        "soft_double_calls": [f"{c} -> {d} at {i.addr:08x}" for c, d, i in sd["calls"]],
        "stack_bytes_break_isr": plus(brk_s.bytes, exception_frame_bytes(True)),
        "stack_bytes_thread": thr_s.bytes,
        "stack_bytes_total": total,
        "unknown": isr_s.unknown + brk_s.unknown + thr_s.unknown + (task_s.unknown if task_s else [])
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
