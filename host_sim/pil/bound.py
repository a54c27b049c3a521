"""The control ISR's static worst case: the longest path through its control-flow graph.

From the linked image's disassembly (:class:`pll_codegen.elf.ElfImage`) every function
the ISR calls is cut into basic blocks (a block ends at a branch, a return, a call or
before a branch target; the instructions of an IT block stay in their block: the core
issues them whether or not their condition holds, and the PIL counts them so). The
blocks and their edges (fall-through, taken branch, a call's return) form a graph that
must be acyclic (``ctrl_step`` at -O3 has no loops: a loop is refused, naming its
function and addresses, since no bound would be sound without its trip count). The
bound is the longest path from the entry to a return, a call adding the callee's own
bound; with two weights:

* ``instructions``: executed instructions (the PIL's count);
* ``cycles``: the cycle table's per-instruction cost (:mod:`host_sim.pil.cycles`: a load
  after a load or store pipelined as the PIL has it) plus the branch refill on every
  taken edge, plus the exception entry and exit (zero flash wait states, as
  ``isr_cycles_est_max``).

Paths are weighted independently (the longest in instructions and the longest in cycles
may differ). No path is excluded: every path of the graph counts, feasible or not, so the
bound is an upper bound of every execution (the PIL's measured worst case lies below it).
:attr:`Bound.path` lists the blocks of the longest path in instructions with the C
function and line each starts in (from the image's inline information), so a reader sees
where the instructions go.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from pll_codegen.elf import ElfImage

from .common import PilError
from .cycles import CycleModel, cycle_table

__all__ = ["Block", "Bound", "isr_bound", "path_summary"]

#: a direct branch's target: the address objdump prints (after the register of cbz/cbnz)
_TARGET = re.compile(r"^(?:\w+,\s*)?([0-9a-f]{5,})\b")
#: the transfers that return: bx lr, pop/ldm of the stack with pc, ldr pc, [sp], #4
_RETURN = re.compile(r"^(?:bx\w*(?:\.n)?\s+lr|(?:pop\w*|ldm\w*)(?:\.w)?\s+(?:sp!,\s*)?\{[^}]*\bpc\}|"
                     r"ldr\w*(?:\.w)?\s+pc,\s*\[sp\],\s*#4)$")


@dataclass
class Block:
    start: int
    end: int                      #: address after the last instruction
    n: int                        #: instructions
    cycles: int
    succ: list = field(default_factory=list)     #: (address, taken)
    call: str | None = None       #: the function called at the end (bl), then the fall-through
    ret: bool = False


@dataclass
class Bound:
    """The static worst case of a function and what it calls."""
    function: str
    instructions: int
    cycles: int
    path: list                    #: [(block start, instructions, function at, call)] along the longest path
    functions: dict               #: function -> (instructions, cycles) bound of each reached


def _jump_table(img: ElfImage, name: str, code: list, k: int) -> list[int]:
    """The targets of the ``tbb``/``tbh`` at ``code[k]`` (``[pc, rN]``): the table follows
    it, its length is the bound the compiler checked just before (``cmp rN, #max`` and a
    ``bhi`` past the switch), one entry per case."""
    i = code[k]
    m = re.match(r"\[pc,\s*(\w+)", i.operands)
    if not m:
        raise PilError(f"{name}: a jump table at {i.addr:#x} not indexed from pc ({i})")
    reg = m.group(1)
    n = None
    for j in range(k - 1, max(-1, k - 4), -1):
        cm = re.match(rf"cmp(?:\.w)?$", code[j].mnemonic)
        mm = re.match(rf"{reg},\s*#(\d+)$", code[j].operands)
        if cm and mm and code[j + 1].mnemonic.startswith(("bhi", "bcs", "bhs")):
            n = int(mm.group(1)) + (1 if code[j + 1].mnemonic.startswith("bhi") else 0)
            break
    if n is None:
        raise PilError(f"{name}: the jump table at {i.addr:#x} has no bound check before it (cmp {reg}, #N; bhi)")
    size = 2 if i.mnemonic.startswith("tbh") else 1
    raw = img.read(i.addr + 4, n * size)
    base = i.addr + 4
    return [base + 2 * int.from_bytes(raw[e * size:(e + 1) * size], "little") for e in range(n)]


def _blocks(img: ElfImage, name: str, insns: dict, model: CycleModel) -> dict[int, Block]:
    f = img.function(name)
    code = [i for i in f.instructions if not i.is_data]
    leaders = {f.addr}
    for k, i in enumerate(code):
        c = insns.get(i.addr)
        if c is None:
            raise PilError(f"{name}: no cycle-table entry at {i.addr:#x} ({i})")
        base = c.base
        t = _TARGET.match(i.operands)
        nxt = code[k + 1].addr if k + 1 < len(code) else None
        if c.branch or base in ("bl", "blx"):
            if nxt is not None:
                leaders.add(nxt)
            if t and base in ("b", "cbz", "cbnz") and f.addr <= int(t.group(1), 16) < f.end:
                leaders.add(int(t.group(1), 16))
        if base in ("tbb", "tbh"):
            for a in _jump_table(img, name, code, k):
                leaders.add(a)
    blocks: dict[int, Block] = {}
    cur: Block | None = None
    prev = None
    for k, i in enumerate(code):
        c = insns[i.addr]
        if i.addr in leaders or cur is None:
            if cur is not None and not cur.ret and cur.call is None and not cur.succ:
                cur.succ.append((i.addr, False))          # fall through into the next leader
            cur = Block(i.addr, i.addr, 0, 0)
            blocks[i.addr] = cur
            prev = None
        cyc = c.cycles
        if c.load and prev is not None and (prev.load or prev.store) and prev.dest != c.addr_reg:
            cyc = model.load_pipelined_cycles
        cur.n += 1
        cur.cycles += cyc
        cur.end = i.addr + c.size
        prev = c
        nxt = code[k + 1].addr if k + 1 < len(code) else None
        t = _TARGET.match(i.operands)
        if c.base in ("bl", "blx"):
            if not t:
                raise PilError(f"{name}: an indirect call at {i.addr:#x} ({i})")
            callee = img.function_at(int(t.group(1), 16))
            cur.call = callee.name if callee is not None else None
            if cur.call is None:
                raise PilError(f"{name}: a call to no known function at {i.addr:#x} ({i})")
            cur.succ.append((nxt, False))
            cur = None
        elif c.base in ("tbb", "tbh"):
            cur.succ.extend((a, True) for a in _jump_table(img, name, code, k))
            cur = None
        elif c.branch:
            target = int(t.group(1), 16) if t and c.base in ("b", "cbz", "cbnz") else None
            inside = target is not None and f.addr <= target < f.end
            if target is None and not _RETURN.match(f"{i.mnemonic.split('.')[0]} {i.operands}".strip()):
                raise PilError(f"{name}: an indirect branch at {i.addr:#x} ({i}): not bounded by this analysis")
            if c.branch == "c":
                if target is None:                          # a conditional return (bxne lr, popne {pc})
                    cur.ret = True
                elif inside:
                    cur.succ.append((target, True))
                else:
                    raise PilError(f"{name}: a conditional tail call at {i.addr:#x} ({i})")
                cur.succ.append((nxt, False))
            elif inside:
                cur.succ.append((target, True))
            elif target is not None:
                raise PilError(f"{name}: a tail call at {i.addr:#x} ({i}): not bounded by this analysis")
            else:
                cur.ret = True                              # bx lr, pop {..., pc}, ldm ... pc
            cur = None
    for b in blocks.values():
        b.succ = [(a, tk) for a, tk in b.succ if a is not None]
        for a, _ in b.succ:
            if a not in blocks:
                raise PilError(f"{name}: a branch into the middle of a block or out of the code at {a:#x}")
    return blocks


def isr_bound(img: ElfImage, root: str = "ADC_IRQHandler", model: CycleModel | None = None) -> Bound:
    """The longest path through ``root`` and everything it calls (see the module)."""
    model = model or CycleModel()
    if not any(root == f.name for f in img.functions.values()):
        raise PilError(f"no function {root!r} in {getattr(img, 'path', 'the image')}")
    insns = cycle_table(img, model)
    memo: dict[str, tuple] = {}
    funcs: dict[str, tuple[int, int]] = {}
    P = model.branch_refill

    def bound(name: str, stack: tuple) -> tuple:
        if name in memo:
            return memo[name]
        if name in stack:
            raise PilError(f"recursion through {' -> '.join(stack + (name,))}: not bounded")
        blocks = _blocks(img, name, insns, model)
        callee = {b.call: bound(b.call, stack + (name,)) for b in blocks.values() if b.call}
        # longest path in a DAG: depth-first post-order, a cycle is refused
        best: dict[int, tuple] = {}
        state: dict[int, int] = {}

        def visit(a: int) -> tuple:
            if state.get(a) == 2:
                return best[a]
            if state.get(a) == 1:
                raise PilError(f"{name}: a loop through {a:#x}: no bound without its trip count")
            state[a] = 1
            b = blocks[a]
            n_here, c_here = b.n, b.cycles
            if b.call:
                n_here += callee[b.call][0]
                c_here += callee[b.call][1] + P          # the call's branch (bl) is taken
            tails = []
            for s, taken in b.succ:
                n_s, c_s, path_s = visit(s)
                tails.append((n_s, c_s + (P if taken else 0), path_s))
            if b.ret:
                tails.append((0, P, []))                  # the return branch is taken
            if not tails:
                tails.append((0, 0, []))
            n_t = max(t[0] for t in tails)
            c_t = max(t[1] for t in tails)
            path = max(tails, key=lambda t: t[0])[2]
            best[a] = (n_here + n_t, c_here + c_t, [(a, b.n, b.call)] + path)
            state[a] = 2
            return best[a]

        entry = img.function(name).addr
        n, c, path = visit(entry)
        memo[name] = (n, c, path)
        funcs[name] = (n, c)
        return memo[name]

    n, c, path = bound(root, ())
    where = []

    def expand(p, depth):
        for a, k, call in p:
            chain = img.inline_chain(a)
            fn, line = chain[-1] if chain else ("?", 0)
            where.append((a, k, f"{fn}:{line}", call))
            if call and depth < 8:
                expand(memo[call][2], depth + 1)
    expand(path, 0)
    return Bound(function=root, instructions=n, cycles=c + model.exception_cycles, path=where, functions=funcs)


def path_summary(b: Bound, top: int = 12) -> list[tuple[str, int]]:
    """The longest path's instructions by the C function and line its blocks start in,
    the largest first."""
    acc: dict[str, int] = {}
    for _, k, where, _ in b.path:
        acc[where] = acc.get(where, 0) + k
    return sorted(acc.items(), key=lambda kv: -kv[1])[:top]
