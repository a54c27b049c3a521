"""Controller implementations behind one interface for the closed-loop runner.

Every adapter takes the plant's physical measurements, turns them into what
its controller reads (the float reference: values; the integer ones: 12-bit ADC
codes through the configured sensor chains) and returns a
:class:`pll_codegen.model.StepOutput` (float) or
:class:`pll_codegen.fixed_model.FixedOutput` (integer), and decodes a run's
outputs into arrays afterwards.
"""
from __future__ import annotations

import math

import numpy as np

from pll_codegen import abi
from pll_codegen.config import Config
from pll_codegen.design import Design, design_for
from pll_codegen.facts import Facts, facts_for
from pll_codegen.fixed_model import FixedController, FixedOutput

__all__ = ["SensorFrontEnd", "IntegerAdapter"]

_BAM = 2.0 * math.pi / 2.0 ** 32


class SensorFrontEnd:
    """Plant side of the measurement chains: physical values -> ADC codes."""

    def __init__(self, cfg: Config, facts: Facts | None = None):
        facts = facts_for(cfg) if facts is None else facts
        self.ic = facts.current_chain
        self.vc = facts.voltage_chain
        self._i = self._coder(self.ic)
        self._v = self._coder(self.vc)
        dc = facts.vdc_chain
        self.vdc_nom_v = cfg.converter.vdc_v
        lo, hi, off, g, lsb, top = dc.clip_lo, dc.clip_hi, dc.offset_v, dc.gain_v_per_unit, dc.lsb_v, dc.code_max

        def code1(x):
            x = lo if x < lo else (hi if x > hi else x)
            k = int((off + g * x) / lsb + 0.5)
            return 0 if k < 0 else (top if k > top else k)
        self.vdc_code = code1

    @staticmethod
    def _coder(ch):
        """A scalar version of ``LinearChain.to_code`` for three phases: the same
        float operations (clip, affine, round half up, rails) without numpy's
        per-call cost. ``int()`` truncates where ``floor`` rounds down, which
        differs only below zero, where the rail clips both to 0."""
        lo, hi, off, g, lsb, top = ch.clip_lo, ch.clip_hi, ch.offset_v, ch.gain_v_per_unit, ch.lsb_v, ch.code_max

        def code3(a, b, c):
            a = lo if a < lo else (hi if a > hi else a)
            b = lo if b < lo else (hi if b > hi else b)
            c = lo if c < lo else (hi if c > hi else c)
            ka = int((off + g * a) / lsb + 0.5)
            kb = int((off + g * b) / lsb + 0.5)
            kc = int((off + g * c) / lsb + 0.5)
            return ((0 if ka < 0 else (top if ka > top else ka)), (0 if kb < 0 else (top if kb > top else kb)),
                    (0 if kc < 0 else (top if kc > top else kc)))
        return code3

    def codes(self, i_abc, ig_abc, v_abc):
        return self._i(*i_abc), self._i(*ig_abc), self._v(*v_abc)


class IntegerAdapter:
    """Runs an integer step (the Python golden model, or the C through cffi).

    ``design``: the :class:`~pll_codegen.design.Design` of ``cfg``; without it,
    :func:`~pll_codegen.design.design_for` gives the one made before for ``cfg`` (or
    reads its range file)."""

    def __init__(self, cfg: Config, p_ref_w: float, step_impl=None, *, design: Design | None = None):
        self.cfg = cfg
        self.design = design_for(cfg) if design is None else design
        self.params = self.design.params
        self.arr = self.params.arr
        self.front = SensorFrontEnd(cfg, self.design.facts)
        self.impl = step_impl if step_impl is not None else FixedController(self.params)
        self.set_power(p_ref_w)

    def set_power(self, p_w: float) -> None:
        op = self.design.facts.operating_point(p_w)
        self.phi_ref = op.phi_ref_rad
        # the targets only: the parameters (their rated ID_REF, IQ_REF) are shared
        self.impl.set_reference(*self.params.targets(op))

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0, vdc_v: float | None = None) -> FixedOutput:
        """One period on the plant's values (``vdc_v``: the DC link [V], None: converter.vdc_v);
        returns the integer output as it is (``ccr`` and ``enable`` drive the plant;
        :meth:`decode` scales the rest)."""
        ci, cg, cv = self.front.codes(i_abc, ig_abc, v_abc)
        front = self.front
        return self.impl.step(ci, cg, cv, flags, front.vdc_code(front.vdc_nom_v if vdc_v is None else vdc_v))

    def mcu_reset(self, recorded_fault: int = 0) -> None:
        """The controller's MCU reboots with its backup record (a fault word, 0: none)."""
        self.impl.mcu_reset(recorded_fault)

    @staticmethod
    def decode(outs: list) -> dict:
        """Arrays in physical units from a list of :class:`FixedOutput`."""
        n = len(outs)
        tel = np.array([o.telemetry for o in outs], dtype=np.int64).reshape(n, len(abi.TELEMETRY))
        q16 = 1.0 / 65536.0
        return {"theta": (tel[:, 3] & 0xFFFFFFFF) * _BAM, "e_phi": tel[:, 2] * _BAM,
                "f_hat": tel[:, 0] * q16, "vg_hat": tel[:, 1] * q16,
                "id_ref": tel[:, 4] * q16, "iq_ref": tel[:, 5] * q16,
                "ccr": np.array([o.ccr for o in outs], dtype=float).reshape(n, 3),
                "state": np.array([o.state for o in outs], dtype=float),
                "enable": np.array([o.enable for o in outs], dtype=float),
                "fault": np.array([o.fault for o in outs], dtype=float),
                "saturated": tel[:, 6].astype(float), "sync_tries": tel[:, 7].astype(float),
                "vdc_hat": tel[:, 8] * q16, "zg_state": tel[:, 11].astype(float), "rg_hat": tel[:, 12] * q16,
                "lg_hat": tel[:, 13] / 2.0 ** 24}
