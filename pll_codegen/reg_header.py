"""The firmware's register header ``stm32f407_regs.h``, read as data.

The header the firmware compiles against is the one source of the STM32F407's
register addresses and bits: the PIL's register model (:mod:`host_sim.pil.regs`)
takes its addresses from here, and ``tests/test_svd.py`` checks every definition
against ST's SVD with the same parser.

Only what the header uses is understood: object-like and function-like ``#define``
of constant C expressions (integer literals with a ``u`` suffix, ``+ - * << >> | &``,
parentheses, other macros) and register macros ``MMIO32(address)`` / ``MMIO8(address)``.

Examples
--------
>>> h = RegisterHeader.load()
>>> hex(h.value("TIM1_BASE")), hex(h.address("TIM_SR", base=h.value("TIM1_BASE")))
('0x40010000', '0x40010010')
>>> hex(h.address("ADC_JDR", base=0, n=3)), h.value("ADC_IRQn")
('0x44', 18)
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

__all__ = ["HEADER_NAME", "header_path", "parse_header", "evaluate", "mmio_address", "RegisterHeader"]

HEADER_NAME = "stm32f407_regs.h"

_DEF = re.compile(r"^\s*#define\s+(\w+)(\(([\w\s,]*)\))?\s*(.*?)\s*$")
_MMIO = re.compile(r"^MMIO(?:32|8)\((.*)\)$")


def header_path() -> Path:
    """``include/stm32f407_regs.h`` of the shipped firmware sources."""
    from .emit import firmware_dir
    return firmware_dir() / "include" / HEADER_NAME


def parse_header(text: str) -> dict[str, tuple[tuple[str, ...] | None, str]]:
    """name -> (parameters or None, body), comments removed."""
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    out = {}
    for line in text.splitlines():
        m = _DEF.match(line)
        if m:
            params = tuple(p.strip() for p in m.group(3).split(",")) if m.group(2) else None
            out[m.group(1)] = (params, m.group(4))
    return out


def evaluate(expr: str, macros: dict, args: dict | None = None) -> int:
    """Evaluate a constant C expression, expanding object-like macros and ``args``
    (parameter -> value). Raises KeyError naming a macro it cannot expand."""
    expr = re.sub(r"\b(0[xX][0-9A-Fa-f]+|\d+)[uU]\b", r"\1", expr)
    for k, v in (args or {}).items():
        expr = re.sub(rf"\b{k}\b", f"({v})", expr)

    def sub(m):
        name = m.group(0)
        if name in macros and macros[name][0] is None:
            return f"({evaluate(macros[name][1], macros)})"
        raise KeyError(name)
    expr = re.sub(r"\b[A-Za-z_]\w*\b", sub, expr)
    if not re.fullmatch(r"[0-9a-fA-FxX\s()+\-*<>|&~]*", expr):
        raise ValueError(f"not a constant expression: {expr!r}")
    return int(eval(expr, {"__builtins__": {}}))  # noqa: S307 - digits and operators only (checked above)


def mmio_address(body: str, macros: dict, args: dict | None = None) -> int:
    """The address of a register macro's body ``MMIO32(...)`` / ``MMIO8(...)``."""
    m = _MMIO.match(body)
    if m is None:
        raise ValueError(f"not a register macro: {body!r}")
    return evaluate(m.group(1), macros, args)


@dataclass(frozen=True)
class RegisterHeader:
    """The parsed header: ``macros`` as :func:`parse_header` gives them."""
    macros: dict

    @classmethod
    def load(cls, path: str | Path | None = None) -> "RegisterHeader":
        p = Path(path) if path is not None else header_path()
        return cls(parse_header(p.read_text(encoding="utf-8")))

    def value(self, name: str, **args: int) -> int:
        """The value of the constant macro ``name`` (a function-like one with ``args``)."""
        params, body = self._get(name, args)
        return evaluate(body, self.macros, args)

    def address(self, name: str, **args: int) -> int:
        """The address of the register macro ``name`` (``base=...`` etc. for a function-like one)."""
        params, body = self._get(name, args)
        return mmio_address(body, self.macros, args)

    def _get(self, name: str, args: dict):
        try:
            params, body = self.macros[name]
        except KeyError:
            raise KeyError(f"{HEADER_NAME} defines no {name}") from None
        if set(params or ()) != set(args):
            raise TypeError(f"{name}{'(' + ', '.join(params) + ')' if params else ''} given {sorted(args)}")
        return params, body
