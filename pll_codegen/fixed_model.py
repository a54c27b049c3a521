"""The integer controller: the bit-exact golden model of the generated C.

The step itself is not written here: it is :mod:`pll_codegen.integer_step`, the one
description of the integer computation, which :mod:`pll_codegen.cprinter` both prints
as C (``pllc_controller.c``) and loads as Python. :class:`FixedController` holds a
``ctrl_state_t`` (the fields of :data:`pll_codegen.abi.STATE`, as Python integers and
lists) and runs the loaded ``ctrl_init`` / ``ctrl_step`` on it: int32 storage, products
as the rounded high word of the 32 x 32-bit product (the M4's SMMULR), saturating sums
(QADD/QSUB), int64 only where a value must be exact, rounding half up throughout. It
takes raw ADC codes and returns TIM1 compare values.

``checked=True`` runs the step on the checked mirrors of the runtime
(:data:`pll_codegen.fixedpoint.PRIMITIVES`): every argument of every primitive is then
checked against its C type, so a plain sum that would overflow in C raises instead of
agreeing by luck; the default runs the unchecked twins (:data:`~pll_codegen.fixedpoint.FAST`,
the same values, several times faster).
"""
from __future__ import annotations

from dataclasses import dataclass

from . import abi
from .cprinter import load_step
from .quantise import Const, FixedParams, Int, params_for  # noqa: F401  (re-exported)

__all__ = ["FixedOutput", "FixedController", "TELEMETRY", "new_struct"]

#: telemetry words of the output (index, name, format)
TELEMETRY = abi.TELEMETRY


class _Struct:
    """A C struct as a Python object: one attribute per field, a list for an array."""
    __slots__ = ()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{n}={getattr(self, n)!r}' for n in self.__slots__)})"


def new_struct(name: str, fields) -> type:
    """A :class:`_Struct` class for a table of :class:`pll_codegen.abi.Field`, zero-initialised."""
    names = tuple(f.name for f in fields)
    sizes = tuple(f.n for f in fields)

    def __init__(self):
        for n, k in zip(names, sizes):
            setattr(self, n, [0] * k if k > 1 else 0)
    return type(name, (_Struct,), {"__slots__": names, "__init__": __init__, "sizes": sizes})


CtrlState = new_struct("CtrlState", abi.STATE)
CtrlInput = new_struct("CtrlInput", abi.INPUT)
CtrlOutput = new_struct("CtrlOutput", abi.OUTPUT)


@dataclass(slots=True)
class FixedOutput:
    """What the step writes (ctrl_output_t)."""
    ccr: tuple[int, int, int]
    enable: int
    state: int
    fault: int
    telemetry: tuple


class FixedController:
    """The integer control step on raw ADC codes (the C's golden model)."""

    def __init__(self, params: FixedParams, checked: bool = False):
        self.p = params
        ns = load_step(params, checked)
        self._init, self._step = ns["ctrl_init"], ns["ctrl_step"]
        self._set_reference, self._reset_observer = ns["ctrl_set_reference"], ns["reset_observer"]
        self._latch = ns["ctrl_latch"]
        self._observe = ns["ctrl_observe"]
        self.s = CtrlState()
        self._in = CtrlInput()
        self._out = CtrlOutput()
        self.reset()

    def reset(self) -> None:
        """Cold start (ctrl_init)."""
        self._init(self.s)

    def reset_observer(self) -> None:
        """Observer, least squares and PLL integrator to their initial values (reset_observer)."""
        self._reset_observer(self.s)

    def set_reference(self, id_q: int, iq_q: int, phi_bam: int) -> None:
        self._set_reference(self.s, id_q, iq_q, phi_bam)

    def latch(self, fault: int) -> None:
        """ctrl_latch: latch fault bits and enter FAULT."""
        self._latch(self.s, fault)

    def mcu_reset(self, recorded_fault: int = 0) -> None:
        """The firmware's boot: ctrl_init, then ctrl_latch of a fault the backup record holds."""
        self._init(self.s)
        if recorded_fault:
            self._latch(self.s, recorded_fault)

    @property
    def state(self) -> int:
        return self.s.state

    @property
    def fault(self) -> int:
        return self.s.fault

    def state_tuple(self) -> tuple:
        """Every state field, flattened, in the order of ctrl_state_t."""
        out = []
        s = self.s
        for name, n in zip(CtrlState.__slots__, CtrlState.sizes):
            v = getattr(s, name)
            if n > 1:
                out.extend(v)
            else:
                out.append(v)
        return tuple(out)

    def set_state_tuple(self, t) -> None:
        t = list(t)
        if len(t) != abi.STATE_SIZE:
            raise ValueError(f"state tuple of {len(t)} words; ctrl_state_t has {abi.STATE_SIZE}")
        k = 0
        for name, n in zip(CtrlState.__slots__, CtrlState.sizes):
            setattr(self.s, name, t[k:k + n] if n > 1 else t[k])
            k += n

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0, vdc: int | None = None) -> FixedOutput:
        """One period on ADC codes; ``vdc``: the DC-link code (None: that of converter.vdc_v).
        When the step requests it (``observe``), the observer task ``ctrl_observe`` runs
        after it, as in the firmware before the next period."""
        inp, out = self._in, self._out
        inp.i_abc, inp.ig_abc, inp.v_abc, inp.flags = i_abc, ig_abc, v_abc, flags
        inp.vdc = self.p.k("VDC_NOM_CODE") if vdc is None else vdc
        self._step(self.s, inp, out)
        if out.observe:
            self._observe(self.s)        # the observer task, run before the next period
        return FixedOutput(ccr=tuple(out.ccr), enable=out.enable, state=out.state, fault=out.fault,
                           telemetry=tuple(out.telemetry))
