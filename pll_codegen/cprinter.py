"""The integer step, written once: run as the golden model, printed as C.

:mod:`pll_codegen.integer_step` describes the controller's integer computation in a
small subset of Python over the runtime's primitives (``pllc_fixed.h``). This module

* loads it as Python (:func:`load_step`): the golden model, run on the primitives'
  Python mirrors (:data:`pll_codegen.fixedpoint.FAST`, or the checked mirrors of
  :data:`~pll_codegen.fixedpoint.PRIMITIVES`, which raise where a C argument would be
  out of its type), and
* prints it as C (:func:`print_c`): the body of ``pllc_controller.c``.

The reset functions come from the state table (:func:`pll_codegen.abi.reset_source`)
and pass through the same two paths. The printer knows the C types of every value
(the primitives' signatures, the structs of :mod:`pll_codegen.abi`, the annotations),
declares each local at its first value, turns tuple results into pointer arguments,
instantiates a function with constant parameters once per constant set (``mulc`` needs
the constant's name), and compiles configuration switches (``if P.FLAG``) with ``#if``.
The rules of the language are in ``docs/integer-step.md``; a
construct outside them is refused with the line and the reason (:class:`StepSyntaxError`).
"""
from __future__ import annotations

import ast
import io
import tokenize
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import NamedTuple

from . import abi
from . import fixedpoint as fxp

__all__ = ["StepSyntaxError", "load_step", "print_c", "step_source", "SWITCHES", "ParamSpace"]

#: configuration switches (PLLC_<name> is 0 or 1): ``if P.<name>:`` is compiled with #if
SWITCHES = frozenset({"ADAPTIVE", "ATAN", "CALIBRATE", "DC_BLOCK", "DDSRF", "DSOGI", "MINMAX", "PSC", "ZG"})


class StepSyntaxError(ValueError):
    """A construct of the integer step the printer does not accept."""


# --- types ----------------------------------------------------------------------------

@dataclass(frozen=True)
class T:
    """A C type: ``kind`` is scalar, array, ptr (to a scalar element, e.g. a state array
    aliased by a local), struct (by pointer: the state, the input and output) or
    rec (a NamedTuple passed by value); ``cint`` a compile-time integer."""
    kind: str
    c: str = ""
    elem: "T | None" = None
    n: int = 0
    const: bool = False
    fields: tuple = ()

    def field(self, name: str) -> "T":
        for f, t in self.fields:
            if f == name:
                return t
        raise KeyError(name)


SCALARS = {"i32": "int32_t", "u32": "uint32_t", "i64": "int64_t", "u64": "uint64_t", "u16": "uint16_t",
           "u8": "uint8_t", "bam": "pllc_bam32_t", "unsigned": "unsigned", "int": "int"}
S = {k: T("scalar", v) for k, v in SCALARS.items()}
CINT = T("cint", "int")
CONST = T("const")          # a quantised constant (a template parameter)
_CTYPE_TO = {"int32_t": S["i32"], "int64_t": S["i64"], "uint32_t": S["u32"], "uint16_t": S["u16"], "uint8_t": S["u8"],
             "pllc_bam32_t": S["bam"]}


def _struct(c: str, fields, const=False) -> T:
    fs = []
    for f in fields:
        et = _CTYPE_TO[f.ctype]
        fs.append((f.name, T("array", et.c, et, f.n) if f.n > 1 else et))
    return T("struct", c, const=const, fields=tuple(fs))


STRUCTS = {"State": _struct("ctrl_state_t", abi.STATE), "Input": _struct("ctrl_input_t", abi.INPUT, True),
           "Output": _struct("ctrl_output_t", abi.OUTPUT)}
_C_RENAME = {"inp": "in"}       # Python keywords the C may use

#: primitive -> (C spelling, result type, form): "call", "macro" (a PLLC_ macro),
#: "ptr" (every result through a pointer), "ret+ptr" (the first returned, the rest
#: through pointers)
PRIMS = {
    "sat32": ("pllc_sat32", "i32"), "sat_bits": ("PLLC_SSAT", "i32"), "add_sat32": ("pllc_add_sat32", "i32"),
    "sub_sat32": ("pllc_sub_sat32", "i32"), "neg_sat32": ("pllc_neg_sat32", "i32"),
    "add_sat64": ("pllc_add_sat64", "i64"), "shl_sat32": ("pllc_shl_sat32", "i32"),
    "rshr64": ("pllc_rshr64", "i64"), "rshr32": ("pllc_rshr32", "i32"), "rshr64_b": ("pllc_rshr64_b", "i64"),
    "rshr_sat32_b": ("pllc_rshr_sat32_b", "i32"), "rshr_sat32": ("pllc_rshr_sat32", "i32"),
    "mul_q": ("pllc_mul_q", "i32"), "mulhr": ("pllc_mulhr", "i32"), "shl_ssat": ("PLLC_SHL_SSAT", "i32"),
    "clz32": ("pllc_clz32", "unsigned"), "clz64": ("pllc_clz64", "unsigned"),
    "bam_to_s32": ("pllc_bam_to_s32", "i32"), "bam_add": ("pllc_bam_add", "bam"),
    "bam_diff": ("pllc_bam_diff", "i32"), "frac_q31": ("pllc_frac_q31", "i32"),
    "atan2_bam32": ("pllc_atan2_bam32", "bam"), "mag32": ("pllc_mag32", "u32"),
    "isqrt64": ("pllc_isqrt64", "u32"), "hypot32": ("pllc_hypot32", "u32"), "dbl": ("pllc_dbl", "i32"),
    "hp": ("pllc_hp", "i32"), "hm": ("pllc_hm", "i32"), "mul_q_fits": ("pllc_mul_q_fits", "i32"),
    "mulc": ("PLLC_MULC", "i32"), "conv_q": ("pllc_conv_q", "i32"), "conv_hi": ("PLLC_CONV_HI", "i32"),
    "sq_above": ("pllc_sq_above", "u64"), "sq_below": ("pllc_sq_below", "u64"),
    "sq_mag": ("pllc_sq_mag", "u64"), "below_u64": ("pllc_below_u64", "int"),
    "sat32_u": ("pllc_sat32_u", "i32"), "sat_shl64": ("pllc_sat_shl64", "i32"),
    "rshr_sat32_var": ("pllc_rshr_sat32_var", "i32"), "recip_norm": ("pllc_recip_norm", "u32"),
    "mul_recip": ("pllc_mul_recip", "i32"), "mul_recip32": ("pllc_mul_recip32", "i32"),
}
#: primitives with several results: (C name, form, result types)
MULTI = {"sincos_q30": ("pllc_sincos_q30", "ptr", ("i32", "i32")),
         "recip": ("pllc_recip", "ptr", ("u32", "int")),
         "atan2_mag_bam32": ("pllc_atan2_mag_bam32", "ret+ptr", ("bam", "u32"))}
assert set(PRIMS) | set(MULTI) == set(fxp.PRIMITIVES), set(fxp.PRIMITIVES) ^ (set(PRIMS) | set(MULTI))
CASTS = {"i32", "u32", "i64", "u64", "u16", "u8"}
NAMED = {"INT32_MAX": "i32", "INT32_MIN": "i32", "INT64_MAX": "i64", "INT64_MIN": "i64",
         "UINT32_MAX": "u32", "UINT64_MAX": "u64"}
ENUMS = abi.enum_constants()

# C operator precedence (higher binds tighter)
_BIN = {ast.Mult: ("*", 13), ast.FloorDiv: ("/", 13), ast.Mod: ("%", 13), ast.Add: ("+", 12),
        ast.Sub: ("-", 12), ast.LShift: ("<<", 11), ast.RShift: (">>", 11), ast.BitAnd: ("&", 8),
        ast.BitXor: ("^", 7), ast.BitOr: ("|", 6)}
_CMP = {ast.Lt: ("<", 10), ast.LtE: ("<=", 10), ast.Gt: (">", 10), ast.GtE: (">=", 10),
        ast.Eq: ("==", 9), ast.NotEq: ("!=", 9)}
_BITWISE = {"<<", ">>", "&", "^", "|"}


def _rank(t: T) -> tuple[int, bool]:
    """(width, unsigned) of a scalar for C's usual arithmetic conversions."""
    c = t.c
    return {"int32_t": (32, False), "int": (32, False), "unsigned": (32, True), "uint32_t": (32, True),
            "pllc_bam32_t": (32, True), "uint16_t": (32, False), "uint8_t": (32, False),
            "int64_t": (64, False), "uint64_t": (64, True)}.get(c, (32, False))


def _arith(a: T, b: T) -> T:
    if a.kind == "cint" and b.kind == "cint":
        return CINT
    wa, ua = _rank(a)
    wb, ub = _rank(b)
    w = max(wa, wb)
    u = (ua and wa == w) or (ub and wb == w)
    return S[{(32, False): "i32", (32, True): "u32", (64, False): "i64", (64, True): "u64"}[(w, u)]]


# --- source ----------------------------------------------------------------------------

def _step_text() -> str:
    return resources.files("pll_codegen").joinpath("integer_step.py").read_text(encoding="utf-8")


def step_source() -> str:
    """The integer step's text: :mod:`pll_codegen.integer_step` and the reset functions."""
    return _step_text() + "\n\n" + abi.reset_source()


def _comments(src: str) -> tuple[dict[int, str], set[int]]:
    """Comments by line and the lines that hold only a comment."""
    out, only = {}, set()
    code_lines = set()
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            out[tok.start[0]] = tok.string.lstrip("#").strip()
        elif tok.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
                              tokenize.ENDMARKER):
            code_lines.update(range(tok.start[0], tok.end[0] + 1))
    only = {ln for ln in out if ln not in code_lines}
    return out, only


# --- the Python side: the golden model ---------------------------------------------------

class ParamSpace:
    """``P`` of the integer step in Python: ``P.NAME`` is an integer constant (``Int.k``),
    a format's fraction bits (``P.F_X``), a quantised constant (the :class:`Const` itself,
    for ``mulc``) or its integer (``P.K_NAME``)."""

    def __init__(self, params):
        d = {}

        def put(k, v):
            if k in d:
                raise ValueError(f"integer step: the name P.{k} means two constants")
            d[k] = v
        for name, f in params.formats.items():
            put(f"F_{name.upper()}", f.frac)
        for name, i in params.ints.items():
            put(name, i.k)
        for name, c in params.consts.items():
            put(name, c)
            put(f"K_{name}", c.k)
        self.__dict__.update(d)


def _identity(f):
    return f


def _when(flag):
    if flag not in SWITCHES:
        raise StepSyntaxError(f"@when({flag!r}): not a configuration switch ({', '.join(sorted(SWITCHES))})")
    return _identity


def _static_assert(cond, msg):
    if not cond:
        raise ValueError(f"integer step: {msg}")


def _i32(x):
    x &= 0xFFFFFFFF
    return x - (1 << 32) if x & 0x80000000 else x


def _i64_checked(x):
    if not fxp.INT64_MIN <= x <= fxp.INT64_MAX:
        raise ValueError(f"i64({x}): outside int64")
    return x


@lru_cache(maxsize=None)
def _code():
    src = step_source()
    return compile(src, "integer_step.py", "exec")


def load_step(params, checked: bool = False) -> dict:
    """The integer step as Python functions for ``params`` (a :class:`~pll_codegen.quantise.FixedParams`):
    a namespace with ``ctrl_init``, ``ctrl_step``, ``ctrl_set_reference``, ``reset_observer``."""
    ns = dict(fxp.PRIMITIVES if checked else fxp.FAST)
    ns.update(ENUMS)
    ns.update({k: getattr(fxp, k) for k in NAMED})
    ns.update(P=ParamSpace(params), NamedTuple=NamedTuple, inline=_identity, public=_identity, when=_when,
              static_assert=_static_assert,
              i32=_i32, u32=lambda x: x & 0xFFFFFFFF, i64=_i64_checked if checked else _identity,
              u64=lambda x: x & 0xFFFFFFFFFFFFFFFF, u16=lambda x: x & 0xFFFF, u8=lambda x: x & 0xFF,
              __name__="pll_codegen.integer_step")
    exec(_code(), ns)
    return ns


# --- the C side ---------------------------------------------------------------------------

@dataclass
class _Fn:
    node: ast.FunctionDef
    params: list          # (name, T)
    ret: object           # None, T, tuple of T
    storage: str          # "public", "static", "static inline"
    when: str | None
    templ: tuple          # indices of Const parameters


class _Printer:
    def __init__(self, src: str, reset_from: int = 10 ** 9):
        self.src = src
        self.tree = ast.parse(src)
        self.comments, self.comment_only = _comments(src)
        self.fns: dict[str, _Fn] = {}
        self.recs: dict[str, T] = {}
        self.instances: dict[str, list[tuple]] = {}
        self.asserts: list[ast.Expr] = []
        self.out: list[str] = []
        self.reset_from = reset_from

    def err(self, node, msg):
        ln = getattr(node, "lineno", 0)
        where = f"integer_step.py:{ln}" if ln < self.reset_from else "the reset functions (abi.reset_source)"
        raise StepSyntaxError(f"{where}: {msg}")

    # -- types of annotations --
    def ann(self, node) -> T:
        if isinstance(node, ast.Name):
            if node.id in S:
                return S[node.id]
            if node.id == "cint":
                return CINT
            if node.id == "Const":
                return CONST
            if node.id in STRUCTS:
                return STRUCTS[node.id]
            if node.id in self.recs:
                return self.recs[node.id]
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) \
                and node.value.id in ("Arr", "ConstArr"):
            el, n = node.slice.elts
            et = self.ann(el)
            return T("array", et.c, et, n.value, const=node.value.id == "ConstArr")
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == "tuple":
            return tuple(self.ann(e) for e in node.slice.elts)
        self.err(node, f"unknown type {ast.unparse(node)}")

    # -- collection --
    def collect(self):
        for node in self.tree.body:
            if isinstance(node, ast.ClassDef):
                fields = tuple((st.target.id, self.ann(st.annotation)) for st in node.body
                               if isinstance(st, ast.AnnAssign))
                self.recs[node.name] = T("rec", node.name.lower() + "_t", fields=fields)
            elif isinstance(node, ast.FunctionDef):
                storage, when = "static", None
                for d in node.decorator_list:
                    if isinstance(d, ast.Name) and d.id == "inline":
                        storage = "static inline"
                    elif isinstance(d, ast.Name) and d.id == "public":
                        storage = "public"
                    elif isinstance(d, ast.Call) and isinstance(d.func, ast.Name) and d.func.id == "when":
                        when = d.args[0].value
                        _when(when)
                    else:
                        self.err(d, "unknown decorator")
                params = [(a.arg, self.ann(a.annotation)) for a in node.args.args]
                ret = None if node.returns is None else self.ann(node.returns)
                templ = tuple(i for i, (_, t) in enumerate(params) if t is CONST)
                self.fns[node.name] = _Fn(node, params, ret, storage, when, templ)
            elif isinstance(node, ast.ImportFrom) and node.module == "__future__":
                pass
            elif isinstance(node, ast.Try):
                pass                                      # the guard against a plain import
            elif isinstance(node, ast.Expr) and isinstance(node.value, ast.Call) \
                    and isinstance(node.value.func, ast.Name) and node.value.func.id == "static_assert":
                self.asserts.append(node)
            elif isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
                pass
            else:
                self.err(node, "only classes (NamedTuple records) and functions at the top level")
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in self.fns:
                fn = self.fns[node.func.id]
                if fn.templ:
                    names = []
                    for i in fn.templ:
                        a = node.args[i]
                        if not (isinstance(a, ast.Attribute) and isinstance(a.value, ast.Name) and a.value.id == "P"):
                            self.err(a, f"a constant parameter of {node.func.id} takes P.NAME")
                        names.append(a.attr)
                    lst = self.instances.setdefault(node.func.id, [])
                    if tuple(names) not in lst:
                        lst.append(tuple(names))

    # -- expressions: (text, type, precedence) --
    def expr(self, node, sc) -> tuple[str, T, int]:
        if isinstance(node, ast.Constant) and isinstance(node.value, int) and not isinstance(node.value, bool):
            v = node.value
            return (str(v) if v <= 0x7FFFFFFF else f"{v}u"), CINT, 16
        if isinstance(node, ast.Name):
            if node.id in NAMED:
                return node.id, S[NAMED[node.id]], 16
            if node.id in ENUMS:
                return f"CTRL_{node.id}", S["u32"], 16
            v = sc.lookup(node.id)
            if v is None:
                self.err(node, f"{node.id} is not declared here (declare it before the block: `{node.id}: i32`)")
            t, text = v
            return text, t, 16
        if isinstance(node, ast.Attribute):
            if isinstance(node.value, ast.Name) and node.value.id == "P":
                if node.attr.startswith("F_"):
                    return f"PLLC_{node.attr}", CINT, 16
                return f"PLLC_{node.attr}", S["i32"], 16
            base, bt, _ = self.expr(node.value, sc)
            if bt.kind == "struct":
                return f"{base}->{node.attr}", bt.field(node.attr), 15
            if bt.kind == "rec":
                return f"{base}.{node.attr}", bt.field(node.attr), 15
            self.err(node, f"{ast.unparse(node)}: not a struct member")
        if isinstance(node, ast.Subscript):
            base, bt, _ = self.expr(node.value, sc)
            idx, _, _ = self.expr(node.slice, sc)
            if bt.kind not in ("array", "ptr"):
                self.err(node, f"{ast.unparse(node.value)} is not an array")
            return f"{base}[{idx}]", bt.elem, 15
        if isinstance(node, ast.UnaryOp):
            v, t, p = self.expr(node.operand, sc)
            if isinstance(node.op, ast.USub):
                return f"-{self.par(v, p, 14)}", t, 14
            if isinstance(node.op, ast.Not):
                return f"!{self.par(v, p, 14)}", S["int"], 14
            if isinstance(node.op, ast.Invert):
                return f"~{self.par(v, p, 14)}", t, 14
            self.err(node, "unknown unary operator")
        if isinstance(node, ast.BinOp):
            op, prec = _BIN.get(type(node.op), (None, 0))
            if op is None:
                self.err(node, f"operator {type(node.op).__name__} is not in the language")
            a, ta, pa = self.expr(node.left, sc)
            b, tb, pb = self.expr(node.right, sc)
            bit = op in _BITWISE
            if pa < prec or (bit and pa < 14):
                a = f"({a})"
            if pb <= prec or (bit and pb < 14):
                b = f"({b})"
            t = ta if op in ("<<", ">>") else _arith(ta, tb)
            if op in ("<<", ">>") and ta.kind == "cint":
                t = CINT
            return f"{a} {op} {b}", t, prec
        if isinstance(node, ast.Compare):
            if len(node.ops) != 1:
                self.err(node, "chained comparisons are not in the language (write `a < b and b < c`)")
            op, prec = _CMP[type(node.ops[0])]
            a, _, pa = self.expr(node.left, sc)
            b, _, pb = self.expr(node.comparators[0], sc)
            return f"{self.par(a, pa, prec + 1)} {op} {self.par(b, pb, prec + 1)}", S["int"], prec
        if isinstance(node, ast.BoolOp):
            op, prec = ("&&", 5) if isinstance(node.op, ast.And) else ("||", 4)
            parts = []
            for v in node.values:
                x, _, p = self.expr(v, sc)
                # && inside || is parenthesised (-Wparentheses, and for the reader)
                parts.append(self.par(x, p, prec + 1) if p > 5 or p == prec else f"({x})")
            return f" {op} ".join(parts), S["int"], prec
        if isinstance(node, ast.IfExp):
            c, _, pc = self.expr(node.test, sc)
            a, ta, pa = self.expr(node.body, sc)
            b, tb, pb = self.expr(node.orelse, sc)
            t = ta if ta.kind != "cint" else tb
            return f"{self.par(c, pc, 4)} ? {self.par(a, pa, 4)} : {self.par(b, pb, 4)}", t, 3
        if isinstance(node, ast.Call):
            return self.call(node, sc)
        self.err(node, f"{type(node).__name__} is not in the language")

    @staticmethod
    def par(text, p, need):
        return text if p >= need else f"({text})"

    def call(self, node, sc):
        if not isinstance(node.func, ast.Name):
            self.err(node, "calls are to named functions")
        name = node.func.id
        if name in CASTS:
            v, t, p = self.expr(node.args[0], sc)
            return f"({S[name].c}){self.par(v, p, 14)}", S[name], 14
        if name == "mulc":
            x, _, _ = self.expr(node.args[0], sc)
            k = node.args[1]
            if isinstance(k, ast.Attribute) and isinstance(k.value, ast.Name) and k.value.id == "P":
                cname = k.attr
            elif isinstance(k, ast.Name) and sc.lookup(k.id) and sc.lookup(k.id)[0] is CONST:
                cname = sc.lookup(k.id)[1]
            else:
                self.err(node, "mulc(x, K): K is P.NAME or a constant parameter")
            return f"PLLC_MULC({x}, {cname})", S["i32"], 16
        if name in PRIMS:
            cname, rt = PRIMS[name]
            args = ", ".join(self.expr(a, sc)[0] for a in node.args)
            return f"{cname}({args})", S[rt], 16
        if name in self.recs:
            args = ", ".join(self.expr(a, sc)[0] for a in node.args)
            return f"({self.recs[name].c}){{{args}}}", self.recs[name], 16
        if name in self.fns:
            fn = self.fns[name]
            if isinstance(fn.ret, tuple):
                self.err(node, f"{name} returns a tuple: assign its results (`a, b = {name}(...)`)")
            cn, args = self.user_args(fn, node, sc)
            return f"{cn}({', '.join(args)})", fn.ret if fn.ret is not None else S["int"], 16
        if name in MULTI:
            self.err(node, f"{name} returns a tuple: assign its results")
        self.err(node, f"unknown function {name}")

    def user_args(self, fn, node, sc):
        if len(node.args) != len(fn.params) or node.keywords:
            self.err(node, f"{fn.node.name} takes {len(fn.params)} positional arguments")
        cn = fn.node.name
        if fn.templ:
            cn += "_" + "_".join(node.args[i].attr for i in fn.templ)
        args = [self.expr(a, sc)[0] for i, a in enumerate(node.args) if i not in fn.templ]
        return cn, args

    # -- statements --
    def emit(self, ind, text):
        self.out.append("    " * ind + text)

    def lead_comments(self, node, ind):
        ln = node.lineno - 1
        block = []
        while ln in self.comment_only:
            block.append(self.comments[ln])
            ln -= 1
        if block:
            block.reverse()
            if len(block) == 1:
                self.emit(ind, f"/* {block[0]} */")
            else:
                self.emit(ind, f"/* {block[0]}")
                for b in block[1:]:
                    self.emit(ind, f" * {b}")
                self.out[-1] += " */"

    def trail(self, node):
        end = node.body[0].lineno - 1 if isinstance(node, (ast.If, ast.For)) else node.end_lineno
        for ln in range(node.lineno, end + 1):
            if ln in self.comments and ln not in self.comment_only:
                return f"  /* {self.comments[ln]} */"
        return ""

    def block(self, stmts, sc, ind, fn):
        for st in stmts:
            self.stmt(st, sc, ind, fn)

    def stmt(self, node, sc, ind, fn):
        self.lead_comments(node, ind)
        tr = self.trail(node) if not isinstance(node, (ast.If, ast.For)) else ""
        if isinstance(node, ast.Expr):
            if isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
                return                                        # docstring
            text, _, _ = self.expr(node.value, sc)
            self.emit(ind, text + ";" + tr)
        elif isinstance(node, ast.AnnAssign):
            self.ann_assign(node, sc, ind, tr)
        elif isinstance(node, ast.Assign):
            self.assign(node, sc, ind, tr)
        elif isinstance(node, ast.AugAssign):
            op, _ = _BIN[type(node.op)]
            t, _, _ = self.expr(node.target, sc)
            v, _, _ = self.expr(node.value, sc)
            self.emit(ind, f"{t} {op}= {v};" + tr)
        elif isinstance(node, ast.If):
            self.if_(node, sc, ind, fn)
        elif isinstance(node, ast.For):
            it = node.iter
            if not (isinstance(it, ast.Call) and isinstance(it.func, ast.Name) and it.func.id == "range"
                    and len(it.args) == 1 and isinstance(node.target, ast.Name) and not node.orelse):
                self.err(node, "loops are `for k in range(n):`")
            n, _, _ = self.expr(it.args[0], sc)
            k = node.target.id
            self.emit(ind, f"for (int {k} = 0; {k} < {n}; {k}++) {{" + self.trail(node))
            inner = sc.child()
            inner.declare(k, S["int"], k)
            self.block(node.body, inner, ind + 1, fn)
            self.emit(ind, "}")
        elif isinstance(node, ast.Return):
            self.ret(node, sc, ind, fn, tr)
        elif isinstance(node, ast.Pass):
            pass
        else:
            self.err(node, f"{type(node).__name__} is not in the language")

    def decl(self, t: T, name: str, value: str | None) -> str:
        if t.kind == "array":
            if value is None:
                return f"{t.elem.c} {name}[{t.n}];"
            return f"{'static const ' if t.const else ''}{t.elem.c} {name}[{t.n}] = {value};"
        return f"{t.c} {name}" + (f" = {value};" if value is not None else ";")

    def ann_assign(self, node, sc, ind, tr):
        if not isinstance(node.target, ast.Name):
            self.err(node, "annotations declare plain names")
        name = node.target.id
        t = self.ann(node.annotation)
        if sc.here(name):
            self.err(node, f"{name} is declared twice")
        if t.kind == "cint":
            v, _, p = self.expr(node.value, sc)
            sc.declare(name, CINT, self.par(v, p, 16))
            return
        if t.kind == "array":
            if not isinstance(node.value, ast.List) or len(node.value.elts) != t.n:
                self.err(node, f"{name}: an array of {t.n} takes a list of {t.n} values")
            vals = "{" + ", ".join(self.expr(e, sc)[0] for e in node.value.elts) + "}"
            self.emit(ind, self.decl(t, name, vals) + tr)
        else:
            v = None if node.value is None else self.expr(node.value, sc)[0]
            self.emit(ind, self.decl(t, name, v) + tr)
        sc.declare(name, t, _C_RENAME.get(name, name))

    def assign(self, node, sc, ind, tr):
        if len(node.targets) == 1 and isinstance(node.targets[0], ast.Tuple):
            return self.multi_assign(node.targets[0].elts, node.value, sc, ind, tr)
        v, vt, _ = self.expr(node.value, sc)
        if len(node.targets) > 1:
            lhs = [self.lvalue(t, sc) for t in node.targets]
            self.emit(ind, " = ".join(lhs) + f" = {v};" + tr)
            return
        tgt = node.targets[0]
        if isinstance(tgt, ast.Name) and sc.lookup(tgt.id) is None:
            if vt.kind == "array" and not vt.const:
                t = T("ptr", vt.c, vt.elem)
                self.emit(ind, f"{vt.elem.c} *{tgt.id} = {v};" + tr)
            elif vt.kind in ("struct",):
                self.err(node, "a struct is not copied")
            else:
                t = S["i32"] if vt.kind == "cint" else vt
                self.emit(ind, self.decl(t, tgt.id, v) + tr)
            sc.declare(tgt.id, t, tgt.id)
            return
        self.emit(ind, f"{self.lvalue(tgt, sc)} = {v};" + tr)

    def lvalue(self, node, sc):
        if isinstance(node, ast.Name):
            v = sc.lookup(node.id)
            if v is None:
                self.err(node, f"{node.id}: declare it before a chained assignment")
            if v[0].kind == "cint":
                self.err(node, f"{node.id} is a compile-time constant")
            return v[1]
        return self.expr(node, sc)[0]

    def multi_assign(self, targets, value, sc, ind, tr):
        if not (isinstance(value, ast.Call) and isinstance(value.func, ast.Name)):
            self.err(value, "a tuple is assigned from a call")
        name = value.func.id
        if name in MULTI:
            cname, form, rtypes = MULTI[name]
            rtypes = [S[r] for r in rtypes]
            args = [self.expr(a, sc)[0] for a in value.args]
        elif name in self.fns and isinstance(self.fns[name].ret, tuple):
            fn = self.fns[name]
            cname, args = self.user_args(fn, value, sc)
            form, rtypes = "ptr", list(fn.ret)
        else:
            self.err(value, f"{name} does not return a tuple")
        if len(targets) != len(rtypes):
            self.err(value, f"{name} returns {len(rtypes)} values")
        # declare the new names first (C: a declaration cannot take a pointer result)
        lhs = []
        first_new = None
        for i, (t, rt) in enumerate(zip(targets, rtypes)):
            if isinstance(t, ast.Name) and sc.lookup(t.id) is None:
                if form == "ret+ptr" and i == 0:
                    first_new = (t.id, rt)
                    lhs.append(t.id)
                    continue
                self.emit(ind, self.decl(rt, t.id, None))
                sc.declare(t.id, rt, t.id)
            lhs.append(self.lvalue(t, sc))
        if form == "ret+ptr":
            ptrs = ", ".join("&" + x for x in lhs[1:])
            call = f"{cname}({', '.join(args + [ptrs])})"
            if first_new:
                self.emit(ind, self.decl(first_new[1], first_new[0], call) + tr)
                sc.declare(first_new[0], first_new[1], first_new[0])
            else:
                self.emit(ind, f"{lhs[0]} = {call};" + tr)
        else:
            self.emit(ind, f"{cname}({', '.join(args + ['&' + x for x in lhs])});" + tr)

    def if_(self, node, sc, ind, fn):
        t = node.test
        neg = isinstance(t, ast.UnaryOp) and isinstance(t.op, ast.Not)
        base = t.operand if neg else t
        if isinstance(base, ast.Attribute) and isinstance(base.value, ast.Name) and base.value.id == "P" \
                and base.attr in SWITCHES:
            self.out.append(f"#if {'!' if neg else ''}PLLC_{base.attr}")
            b1 = sc.flat()
            self.block(node.body, b1, ind, fn)
            decl = set(b1.names)
            if node.orelse:
                self.out.append("#else")
                b2 = sc.flat()
                self.block(node.orelse, b2, ind, fn)
                decl &= set(b2.names)
                for k in decl:
                    sc.declare(k, *b2.names[k])
            self.out.append(f"#endif /* PLLC_{base.attr} */")
            return
        c, _, _ = self.expr(t, sc)
        self.emit(ind, f"if ({c}) {{" + self.trail(node))
        self.block(node.body, sc.child(), ind + 1, fn)
        orelse = node.orelse
        while orelse:
            if len(orelse) == 1 and isinstance(orelse[0], ast.If) and not self._is_switch(orelse[0].test):
                e = orelse[0]
                c, _, _ = self.expr(e.test, sc)
                self.emit(ind, f"}} else if ({c}) {{" + self.trail(e))
                self.block(e.body, sc.child(), ind + 1, fn)
                orelse = e.orelse
            else:
                self.emit(ind, "} else {")
                self.block(orelse, sc.child(), ind + 1, fn)
                orelse = []
        self.emit(ind, "}")

    @staticmethod
    def _is_switch(t):
        t = t.operand if isinstance(t, ast.UnaryOp) and isinstance(t.op, ast.Not) else t
        return isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "P" \
            and t.attr in SWITCHES

    def ret(self, node, sc, ind, fn, tr):
        if node.value is None:
            self.emit(ind, "return;" + tr)
            return
        if isinstance(fn.ret, tuple):
            elts = node.value.elts if isinstance(node.value, ast.Tuple) else None
            if elts is None or len(elts) != len(fn.ret):
                self.err(node, f"{fn.node.name} returns {len(fn.ret)} values")
            vals = [self.expr(e, sc)[0] for e in elts]
            for i, v in enumerate(vals):
                self.emit(ind, f"*o{i}_ = {v};" + (tr if i == len(vals) - 1 else ""))
            if not self._last:
                self.emit(ind, "return;")
            return
        v, _, _ = self.expr(node.value, sc)
        self.emit(ind, f"return {v};" + tr)

    # -- functions --
    def function(self, fn: _Fn, consts: tuple = ()):
        node = fn.node
        sc = _Scope()
        params = []
        ci = 0
        for i, (name, t) in enumerate(fn.params):
            cn = _C_RENAME.get(name, name)
            if t is CONST:
                sc.declare(name, CONST, consts[ci])
                ci += 1
                continue
            if t.kind == "struct":
                params.append(f"{'const ' if t.const else ''}{t.c} *{cn}")
            elif t.kind == "array":
                params.append(f"{'const ' if t.const else ''}{t.elem.c} {cn}[{t.n}]")
            else:
                params.append(f"{t.c} {cn}")
            sc.declare(name, t, cn)
        if isinstance(fn.ret, tuple):
            params += [f"{t.c} *o{i}_" for i, t in enumerate(fn.ret)]
            rtype = "void"
        else:
            rtype = "void" if fn.ret is None else fn.ret.c
        storage = "" if fn.storage == "public" else fn.storage + " "
        cname = node.name + ("_" + "_".join(consts) if consts else "")
        doc = ast.get_docstring(node)
        if doc:
            lines = doc.splitlines()
            self.out.append(f"/* {lines[0]}" if len(lines) > 1 else f"/* {lines[0]} */")
            for ln in lines[1:]:
                self.out.append(f" * {ln}" if ln else " *")
            if len(lines) > 1:
                self.out[-1] += " */"
        head = f"{storage}{rtype} {cname}("
        sig = head + (", ".join(params) or "void") + ")"
        if len(sig) > 110:                             # one parameter per line, aligned
            sig = head + (",\n" + " " * len(head)).join(params) + ")"
        self.out.append(sig)
        self.out.append("{")
        body = node.body
        for k, st in enumerate(body):
            self._last = k == len(body) - 1
            self.stmt(st, sc, 1, fn)
        self.out.append("}")
        self.out.append("")

    def run(self) -> str:
        self.collect()
        for rec in self.recs.values():
            self.out.append("typedef struct {")
            for n, t in rec.fields:
                self.out.append(f"    {t.c} {n};")
            self.out.append(f"}} {rec.c};")
            self.out.append("")
        for k, node in enumerate(self.asserts):
            cond, msg = node.value.args
            c, _, _ = self.expr(cond, _Scope())
            self.out.append(f"/* {msg.value} */")
            self.out.append(f"typedef char static_assert_{k}_[({c}) ? 1 : -1];")
            self.out.append("")
        # the reset functions (from the state table) first: the step calls them
        order = sorted(self.fns.values(), key=lambda f: (f.node.lineno < self.reset_from, f.node.lineno))
        for fn in order:
            name = fn.node.name
            if fn.when:
                self.out.append(f"#if PLLC_{fn.when}")
            if fn.templ:
                for consts in self.instances.get(name, []):
                    self.function(fn, consts)
            else:
                self.function(fn)
            if fn.when:
                self.out.append(f"#endif /* PLLC_{fn.when} */")
                self.out.append("")
        text = "\n".join(self.out).rstrip() + "\n"
        return text


class _Scope:
    def __init__(self, parent=None):
        self.parent = parent
        self.names: dict[str, tuple] = {}

    def child(self):
        return _Scope(self)

    def flat(self):
        """A scope for an #if branch: its declarations are the enclosing block's."""
        s = _Scope(self)
        return s

    def here(self, name):
        return name in self.names

    def declare(self, name, t, text):
        self.names[name] = (t, text)

    def lookup(self, name):
        s = self
        while s is not None:
            if name in s.names:
                return s.names[name]
            s = s.parent
        return None


@lru_cache(maxsize=None)
def _print_cached(src: str) -> str:
    return _Printer(src, reset_from=_step_text().count("\n") + 2).run()


def print_c() -> str:
    """The integer step as C: types, static functions, ``ctrl_init``, ``ctrl_set_reference``,
    ``ctrl_step`` (the body of ``pllc_controller.c``; it uses only ``pllc_fixed.h``,
    ``pllc_params.h`` and ``pllc_controller.h``, so it is the same for every configuration)."""
    return _print_cached(step_source())
