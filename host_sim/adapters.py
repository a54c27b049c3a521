"""Controller implementations behind one interface for the closed-loop runner.

Every adapter takes the plant's physical measurements, turns them into what
its controller reads (the float reference: values; the integer ones: 12-bit ADC
codes through the configured sensor chains) and returns a
:class:`pll_codegen.model.StepOutput`.
"""
from __future__ import annotations

import math

import numpy as np

from pll_codegen.config import Config
from pll_codegen.fixed_model import FixedController, params_for
from pll_codegen.model import StepOutput
from pll_codegen.powerflow import operating_point
from pll_codegen.sensors import current_chain, voltage_chain

__all__ = ["SensorFrontEnd", "IntegerAdapter"]

_BAM = 2.0 * math.pi / 2.0 ** 32


class SensorFrontEnd:
    """Plant side of the measurement chains: physical values -> ADC codes."""

    def __init__(self, cfg: Config):
        self.ic = current_chain(cfg)
        self.vc = voltage_chain(cfg)

    def codes(self, i_abc, ig_abc, v_abc):
        ci = self.ic.to_code(np.array((*i_abc, *ig_abc)))
        cv = self.vc.to_code(np.array(v_abc))
        return tuple(int(x) for x in ci[:3]), tuple(int(x) for x in ci[3:]), tuple(int(x) for x in cv)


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

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0) -> StepOutput:
        ci, cg, cv = self.front.codes(i_abc, ig_abc, v_abc)
        o = self.impl.step(ci, cg, cv, flags)
        t = o.telemetry
        return StepOutput(ccr=tuple(o.ccr), enable=bool(o.enable), state=o.state, fault=o.fault,
                          theta=(t[3] & 0xFFFFFFFF) * _BAM, e_phi=t[2] * _BAM, f_hat_hz=t[0] / 65536.0,
                          vg_hat_v=t[1] / 65536.0, i_dq=(0.0, 0.0), i_ref=(t[4] / 65536.0, t[5] / 65536.0),
                          u_dq=(0.0, 0.0), saturated=bool(t[6]))
