"""LC filter + Thevenin grid, averaged converter, integrated exactly per period.

State, stationary frame: ``s = [i_a, i_b, v_a, v_b, ig_a, ig_b]`` (alpha, beta
components of the converter current, PCC voltage, grid current), with

    L di/dt   = -r i + u - v
    C dv/dt   = i - i_g
    Lg dig/dt = -rg i_g + v - v_g

The grid voltage ``v_g`` is a rotating phasor ``dv_g/dt = w J v_g`` and the
converter voltage ``u`` is held over the period, so the augmented system
``[s, v_g, u]`` is linear and time-invariant between samples: one matrix
exponential per (frequency, enable) pair gives the exact transition. While the
outputs are off the converter current is held at zero (the bridge's diodes
block: the line-to-line PCC peak, about 615 V, stays below Vdc); a current that
flows when the outputs switch off is taken to zero at once (the diodes return
its energy, ``L i^2/2`` = 19 mJ at 2 A, to the DC link within a few
microseconds).

Grid voltage in abc: ``Vg [sin(th), sin(th - 2pi/3), sin(th + 2pi/3)]`` with the
grid angle ``th``; in (alpha, beta): ``Vg [sin th, -cos th]``.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from pll_codegen.config import PlantConfig
from pll_codegen.frames import clarke, inv_clarke

__all__ = ["Plant"]


class Plant:
    """Exact sampled model of the converter, filter and grid.

    Parameters
    ----------
    plant : PlantConfig
        L, r, C, Lg, rg.
    ts : float
        Control period [s].
    f_hz, vg_v : float
        Initial grid frequency [Hz] and amplitude [V, phase peak].
    """

    def __init__(self, plant: PlantConfig, ts: float, f_hz: float, vg_v: float):
        self.p = plant
        self.ts = ts
        self._cache: dict[tuple[float, bool], np.ndarray] = {}
        self.x = np.zeros(10)
        self._f_hz = f_hz
        self.w = 2.0 * math.pi * f_hz
        self.grid_angle = 0.0        # grid angle at the last event [rad]
        self.vg_amp = vg_v
        self._set_vg()
        self.settle_open()

    def settle_open(self) -> None:
        """Put the filter and grid in their sinusoidal steady state with the
        converter off (the grid was connected long before the controller
        starts): ``V = Vg / (1 - w^2 Lg C + j w C rg)``, ``I_g = -j w C V``.
        The PCC voltage is then about 1.146 Vg for the paper's values."""
        p = self.p
        vg = complex(self.x[6], self.x[7])
        w = self.w
        v = vg / complex(1.0 - w * w * p.lg_h * p.c_f, w * p.c_f * p.rg_ohm)
        ig = -1j * w * p.c_f * v
        self.x[0:6] = [0.0, 0.0, v.real, v.imag, ig.real, ig.imag]

    # -- grid ---------------------------------------------------------------------
    def _set_vg(self) -> None:
        th = self.grid_angle
        self.x[6] = self.vg_amp * math.sin(th)
        self.x[7] = -self.vg_amp * math.cos(th)

    def set_frequency(self, f_hz: float) -> None:
        """Grid frequency step [Hz], phase-continuous."""
        self._f_hz = f_hz
        self.w = 2.0 * math.pi * f_hz

    def set_amplitude(self, vg_v: float) -> None:
        """Grid amplitude step [V, phase peak]."""
        self.grid_angle = self.angle()
        self.vg_amp = vg_v
        self._set_vg()

    def phase_jump(self, deg: float) -> None:
        """Grid phase jump [deg]."""
        self.grid_angle = self.angle() + math.radians(deg)
        self._set_vg()

    def angle(self) -> float:
        """Present grid angle th of ``Vg [sin th, sin(th - 2pi/3), sin(th + 2pi/3)]`` [rad]."""
        return math.atan2(self.x[6], -self.x[7])

    # -- dynamics -----------------------------------------------------------------
    def _phi(self, enabled: bool) -> np.ndarray:
        key = (self.w, enabled)
        m = self._cache.get(key)
        if m is None:
            p = self.p
            a = np.zeros((10, 10))
            for k in range(2):
                i, v, ig, vg, u = k, 2 + k, 4 + k, 6 + k, 8 + k
                if enabled:
                    a[i, i] = -p.r_ohm / p.l_h
                    a[i, v] = -1.0 / p.l_h
                    a[i, u] = 1.0 / p.l_h
                    a[v, i] = 1.0 / p.c_f
                a[v, ig] = -1.0 / p.c_f
                a[ig, ig] = -p.rg_ohm / p.lg_h
                a[ig, v] = 1.0 / p.lg_h
                a[ig, vg] = -1.0 / p.lg_h
            a[6, 7] = -self.w        # dvg/dt = w J vg
            a[7, 6] = self.w
            m = expm(a * self.ts)
            self._cache[key] = m
        return m

    def advance(self, u_abc: tuple[float, float, float] | None) -> None:
        """Integrate one period with the converter pole voltages ``u_abc`` [V]
        held (relative to the DC midpoint; the common mode drops out), or with
        the outputs off (``None``)."""
        enabled = u_abc is not None
        if enabled:
            self.x[8], self.x[9] = clarke(*u_abc)
        else:
            self.x[0] = self.x[1] = 0.0
            self.x[8] = self.x[9] = 0.0
        self.x = self._phi(enabled) @ self.x     # the grid phasor rotates exactly in here

    # -- measurements -------------------------------------------------------------
    def measure(self) -> tuple[tuple, tuple, tuple]:
        """Sampled (i_abc, ig_abc, v_abc) in [A], [A], [V]."""
        x = self.x
        return inv_clarke(x[0], x[1]), inv_clarke(x[4], x[5]), inv_clarke(x[2], x[3])

    @property
    def vg_ab(self) -> tuple[float, float]:
        """Grid voltage (alpha, beta) [V]."""
        return float(self.x[6]), float(self.x[7])

    @property
    def f_hz(self) -> float:
        """Present grid frequency [Hz]."""
        return self._f_hz
