"""A synthetic test bench for the protection: the controller fed with ADC codes of a
grid we set directly (a balanced sinusoid of any amplitude and frequency at the PCC, a
frequency ramp, the DC link, the currents), not through the plant.

The grid-code stages trip on the PCC voltage's amplitude and on the frequency estimate;
in closed loop both depend on the converter's own current, so a threshold cannot be
approached to a volt or a tenth of a hertz there. Here the currents are what the test
says (zero by default: the converter runs its loop, nothing flows), the voltage is
exactly the one asked for, and the controller (the C SIL by default, or any object with
the golden model's ``step(i_codes, ig_codes, v_codes, flags, vdc)``) reaches RUN on it
first. ``pll_codegen.bench``'s protection table and ``tests/test_protection.py`` use it.
"""
from __future__ import annotations

import math

from pll_codegen import abi
from pll_codegen.config import Config
from pll_codegen.facts import facts_for
from pll_codegen.quantise import params_for

from .adapters import SensorFrontEnd

__all__ = ["Bench", "first_fault"]

_RUN = abi.STATE_CODES["RUN"]
_ENABLE = abi.FLAG_BITS["ENABLE"]
_TWO_THIRDS_PI = 2.0 * math.pi / 3.0


def first_fault(fault: int) -> list[str]:
    """The names of the bits of a fault word."""
    return [name for bit, name in abi.FAULT_NAMES.items() if fault & bit]


class Bench:
    """The controller ``impl`` for ``cfg`` (default: the C SIL) on a synthetic grid."""

    def __init__(self, cfg: Config, impl=None):
        if impl is None:
            from .sil import CStep
            impl = CStep(cfg)
        self.cfg, self.impl = cfg, impl
        self.facts = facts_for(cfg)
        self.front = SensorFrontEnd(cfg, self.facts)
        self.params = params_for(cfg)
        self.ts = cfg.ts_s
        self.t = 0.0
        self.phase = 0.0
        self.amp = cfg.grid.vg_v          #: PCC voltage amplitude [V]
        self.f = cfg.grid.f_hz            #: grid frequency [Hz]
        self.rocof = 0.0                  #: frequency ramp [Hz/s]
        self.vdc = cfg.converter.vdc_v    #: DC-link voltage [V]
        self.i_abc = (0.0, 0.0, 0.0)      #: converter current [A]
        self.ig_abc = (0.0, 0.0, 0.0)     #: grid current [A]
        self.flags = _ENABLE
        self.out = None

    def _codes(self):
        ph, a = self.phase, self.amp
        v = (a * math.cos(ph), a * math.cos(ph - _TWO_THIRDS_PI), a * math.cos(ph + _TWO_THIRDS_PI))
        ic, gc, vc = self.front.codes(self.i_abc, self.ig_abc, v)
        return ic, gc, vc, self.front.vdc_code(self.vdc)

    def step(self):
        ic, gc, vc, dc = self._codes()
        self.out = self.impl.step(ic, gc, vc, self.flags, dc)
        self.f += self.rocof * self.ts
        self.phase = (self.phase + 2.0 * math.pi * self.f * self.ts) % (2.0 * math.pi)
        self.t += self.ts
        return self.out

    def run(self, seconds: float, until=None):
        """Step for ``seconds`` [s], or until ``until(out)`` holds; the time it held at
        (from the start of this call) or None."""
        t0 = self.t
        for _ in range(int(round(seconds / self.ts))):
            out = self.step()
            if until is not None and until(out):
                return self.t - t0
        return None

    def to_run(self, seconds: float = 1.0) -> float:
        """From a cold start to RUN on the nominal grid; the time it took [s]."""
        t = self.run(seconds, lambda o: o.state == _RUN)
        if t is None:
            raise AssertionError(f"no RUN within {seconds} s (state {self.out.state}, fault "
                                 f"{first_fault(self.out.fault)})")
        return t

    def trip_time(self, seconds: float):
        """Run until a fault: (time [s] or None, the fault names)."""
        t = self.run(seconds, lambda o: o.fault != 0)
        return t, first_fault(self.out.fault)
