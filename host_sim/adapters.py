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

from pll_codegen.config import Config
from pll_codegen.fixed_model import FixedController, FixedOutput
from pll_codegen.quantise import params_for
from pll_codegen.powerflow import operating_point
from pll_codegen.sensors import current_chain, voltage_chain

__all__ = ["SensorFrontEnd", "IntegerAdapter"]

_BAM = 2.0 * math.pi / 2.0 ** 32


class SensorFrontEnd:
    """Plant side of the measurement chains: physical values -> ADC codes."""

    def __init__(self, cfg: Config):
        self.ic = current_chain(cfg)
        self.vc = voltage_chain(cfg)
        self._i = self._coder(self.ic)
        self._v = self._coder(self.vc)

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
    """Runs an integer step (the Python golden model, or the C through cffi)."""

    def __init__(self, cfg: Config, p_ref_w: float, step_impl=None):
        self.cfg = cfg
        self.params = params_for(cfg)
        self.arr = self.params.arr
        self.front = SensorFrontEnd(cfg)
        self.impl = step_impl if step_impl is not None else FixedController(self.params)
        self.set_power(p_ref_w)

    def set_power(self, p_w: float) -> None:
        op = operating_point(self.cfg, p_w)
        self.phi_ref = op.phi_ref_rad
        self.impl.set_reference(*self.params.set_targets(op))

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0) -> FixedOutput:
        """One period on the plant's values; returns the integer output as it is
        (``ccr`` and ``enable`` drive the plant; :meth:`decode` scales the rest)."""
        ci, cg, cv = self.front.codes(i_abc, ig_abc, v_abc)
        return self.impl.step(ci, cg, cv, flags)

    @staticmethod
    def decode(outs: list) -> dict:
        """Arrays in physical units from a list of :class:`FixedOutput`."""
        n = len(outs)
        tel = np.array([o.telemetry for o in outs], dtype=np.int64).reshape(n, 8)
        q16 = 1.0 / 65536.0
        return {"theta": (tel[:, 3] & 0xFFFFFFFF) * _BAM, "e_phi": tel[:, 2] * _BAM,
                "f_hat": tel[:, 0] * q16, "vg_hat": tel[:, 1] * q16,
                "id_ref": tel[:, 4] * q16, "iq_ref": tel[:, 5] * q16,
                "ccr": np.array([o.ccr for o in outs], dtype=float).reshape(n, 3),
                "state": np.array([o.state for o in outs], dtype=float),
                "enable": np.array([o.enable for o in outs], dtype=float),
                "fault": np.array([o.fault for o in outs], dtype=float),
                "saturated": tel[:, 6].astype(float), "sync_tries": tel[:, 7].astype(float)}
