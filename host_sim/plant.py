"""LC filter + Thevenin grid, averaged converter, integrated exactly per period.

State, stationary frame: ``s = [i_a, i_b, v_a, v_b, ig_a, ig_b]`` (alpha, beta
components of the converter current, PCC voltage, grid current), with

    L di/dt   = -r i + u - v
    C dv/dt   = i - i_g - v / R_sc        (R_sc: a short circuit at the PCC, when applied)
    Lg dig/dt = -rg i_g + v - v_g

The grid voltage ``v_g`` is a sum of rotating phasors, each ``dx/dt = s w J x``:
the positive-sequence fundamental (``s = 1``, always states 6 and 7), a
negative-sequence fundamental (unbalance, ``s = -1``) and harmonics (order h:
positive sequence for h = 7, 13, ..., negative for h = 5, 11, ...; the
zero-sequence orders 3, 9, ... do not drive a three-wire system and are
refused). The converter voltage ``u`` is held over the period, so the augmented
system ``[s, v_g..., u]`` is linear and time-invariant between samples: one
matrix exponential per (frequency, enable, short, grid components) gives the
exact transition.

While the outputs are off the converter current is held at zero (the bridge's
diodes block: the line-to-line PCC peak, about 615 V, stays below Vdc); a
current that flows when the outputs switch off is taken to zero at once (the
diodes return its energy, ``L i^2/2`` = 19 mJ at 2 A, to the DC link within a
few microseconds).

The hardware overcurrent trip (TLC372 -> TIM1 BKIN) is asynchronous: when
:meth:`advance` is given a limit and the current may approach it, the period is
integrated in ``SUBSTEPS`` exact sub-steps and the outputs go off at the end of
the first sub-step whose phase current exceeds the limit (2.1 us at 30 kHz,
longer than the comparator's 0.2 us and the gate driver's 0.5 us).

Grid voltage in abc: ``Vg [sin(th), sin(th - 2pi/3), sin(th + 2pi/3)]`` with the
grid angle ``th``; in (alpha, beta): ``Vg [sin th, -cos th]``.

DC link: a DC source of voltage ``E`` behind ``R_s`` (``plant.dc_source_ohm``)
feeds the DC-link capacitor ``C_dc`` (``plant.dc_link_f``), from which the
bridge (ideal switches) draws ``i_dc = sum_k u_k i_k / Vdc``, the power balance
of the pole voltages it applies (``1.5 (u_alpha i_alpha + u_beta i_beta)`` in
the amplitude-invariant frame):

    C_dc dVdc/dt = (E - Vdc) / R_s - i_dc

With ``i_dc`` held over the period (the pole voltages are, and the current is
taken as its trapezoidal mean over the period, or over each sub-step) this is
integrated exactly: ``Vdc <- Veq + (Vdc - Veq) exp(-Ts / (R_s C_dc))`` with
``Veq = E - R_s i_dc``; ``R_s = 0`` is a stiff source (``Vdc = E``). The link is
not coupled back into the LC-filter's transition (the pole voltages the caller
applies carry ``Vdc``: :mod:`host_sim.closed_loop` computes them from
:attr:`Plant.vdc`). The energy of a current taken to zero when the outputs go
off returns to the capacitor. While the outputs are off the bridge's diodes are
assumed to block; a DC link sagged below the PCC's line-to-line peak (about
615 V) would rectify in reality, which is not modelled.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from pll_codegen.config import ConverterConfig, PlantConfig
from pll_codegen.frames import clarke, inv_clarke

__all__ = ["Plant", "SUBSTEPS"]

SUBSTEPS = 16
_INV_SQRT3 = 1.0 / math.sqrt(3.0)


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
    vdc_v : float, optional
        Voltage of the DC source [V] (``converter.vdc_v``; None: its default).
        The DC link starts charged to it (no load before the start).
    """

    def __init__(self, plant: PlantConfig, ts: float, f_hz: float, vg_v: float, vdc_v: float | None = None):
        self.p = plant
        self.ts = ts
        e = ConverterConfig().vdc_v if vdc_v is None else float(vdc_v)
        if not e > 0.0:
            raise ValueError(f"DC source voltage must be > 0 V, got {e!r}")
        self.e_dc = e                # DC source voltage [V]
        self._vdc = e                # DC-link (capacitor) voltage [V]
        rc = plant.dc_source_ohm * plant.dc_link_f
        self._dc_decay = math.exp(-ts / rc) if rc > 0.0 else 0.0     # per period
        self._dc_decay_sub = math.exp(-ts / SUBSTEPS / rc) if rc > 0.0 else 0.0
        self.i_dc = 0.0              # current the bridge drew in the last period [A]
        self._cache: dict = {}
        self._version = 0            # bumped whenever the dynamics change
        self._cur_on = self._cur_off = None
        self._f_hz = f_hz
        self.w = 2.0 * math.pi * f_hz
        self.grid_angle = 0.0        # grid angle at the last event [rad]
        self.vg_amp = vg_v
        self.r_short = None          # short-circuit resistance at the PCC [ohm], or None
        # extra grid components: (sequence * order, amplitude [V], angle at start [rad])
        self.extra: list[tuple[int, float]] = []
        self.i_peak = 0.0            # largest phase current inside sub-stepped periods [A]
        self.x = np.zeros(10)
        self._set_vg()
        self.settle_open()

    # -- layout ---------------------------------------------------------------------
    @property
    def n_grid(self) -> int:
        return 1 + len(self.extra)

    @property
    def iu(self) -> int:
        """Index of the converter voltage states."""
        return 6 + 2 * self.n_grid

    def settle_open(self) -> None:
        """Put the filter and grid in their sinusoidal steady state with the
        converter off (the grid was connected long before the controller
        starts): ``V = Vg / (1 - w^2 Lg C + j w C rg)``, ``I_g = -j w C V``.
        The PCC voltage is then about 1.146 Vg for the paper's values."""
        p = self.p
        v = ig = 0j
        rates = [1] + [k for k, _ in self.extra]
        for j, rate in enumerate(rates):
            vg = complex(self.x[6 + 2 * j], self.x[7 + 2 * j])
            w = rate * self.w
            vk = vg / complex(1.0 - w * w * p.lg_h * p.c_f, w * p.c_f * p.rg_ohm)
            v += vk
            ig += -1j * w * p.c_f * vk
        self.x[0:6] = [0.0, 0.0, v.real, v.imag, ig.real, ig.imag]

    # -- grid -----------------------------------------------------------------------
    def _set_vg(self) -> None:
        th = self.grid_angle
        self.x[6] = self.vg_amp * math.sin(th)
        self.x[7] = -self.vg_amp * math.cos(th)

    def set_frequency(self, f_hz: float) -> None:
        """Grid frequency [Hz], phase-continuous."""
        self._f_hz = f_hz
        self.w = 2.0 * math.pi * f_hz
        self._version += 1

    def set_amplitude(self, vg_v: float) -> None:
        """Grid amplitude of the fundamental [V, phase peak]."""
        self.grid_angle = self.angle()
        self.vg_amp = vg_v
        self._set_vg()

    def phase_jump(self, deg: float) -> None:
        """Grid phase jump of the fundamental [deg]."""
        self.grid_angle = self.angle() + math.radians(deg)
        self._set_vg()

    def angle(self) -> float:
        """Present grid angle th of ``Vg [sin th, sin(th - 2pi/3), sin(th + 2pi/3)]`` [rad]."""
        return math.atan2(self.x[6], -self.x[7])

    def set_distortion(self, unbalance_pct: float | None = None,
                       harmonics: list[tuple[int, float]] | None = None) -> None:
        """Negative-sequence fundamental and harmonics, in % of the fundamental's
        amplitude, phase-aligned with it at this instant. ``None`` keeps the
        present value of that part."""
        old = {k: (self.x[6 + 2 * (j + 1)], self.x[7 + 2 * (j + 1)]) for j, (k, _) in enumerate(self.extra)}
        spec = {k: a for k, a in self.extra}
        th = self.angle()
        if unbalance_pct is not None:
            spec.pop(-1, None)
            if unbalance_pct:
                spec[-1] = self.vg_amp * unbalance_pct / 100.0
        if harmonics is not None:
            for k in [k for k in spec if abs(k) > 1]:
                spec.pop(k)
            for h, pct in harmonics:
                seq = 1 if h % 3 == 1 else -1
                if pct:
                    spec[seq * h] = self.vg_amp * pct / 100.0
        u = self.x[self.iu:self.iu + 2].copy()
        self.extra = sorted(spec.items())
        x = np.zeros(6 + 2 * self.n_grid + 2)
        x[0:8] = self.x[0:8]
        for j, (k, amp) in enumerate(self.extra):
            if k in old and (unbalance_pct is None if k == -1 else harmonics is None):
                x[8 + 2 * j], x[9 + 2 * j] = old[k]
            else:
                a = k * th             # aligned with the fundamental now (angle k th)
                x[8 + 2 * j] = amp * math.sin(a)
                x[9 + 2 * j] = -amp * math.cos(a)
        x[-2:] = u
        self.x = x
        self._version += 1

    def set_short(self, r_ohm: float | None) -> None:
        """A resistor from each PCC phase to the neutral [ohm], or ``None`` to clear it."""
        self.r_short = r_ohm
        self._version += 1

    # -- DC link ----------------------------------------------------------------------
    def set_dc_source(self, vdc_v: float) -> None:
        """The DC source's voltage steps to ``vdc_v`` [V] (the capacitor follows with R_s C_dc)."""
        if not vdc_v > 0.0:
            raise ValueError(f"DC source voltage must be > 0 V, got {vdc_v!r}")
        self.e_dc = float(vdc_v)

    @property
    def vdc(self) -> float:
        """Present DC-link (capacitor) voltage [V]."""
        return self._vdc

    @property
    def i_source(self) -> float:
        """Present current out of the DC source [A]."""
        rs = self.p.dc_source_ohm
        return 0.0 if rs == 0.0 else (self.e_dc - self._vdc) / rs

    def _dc_step(self, p_w: float, decay: float) -> None:
        """Advance the DC link over one period (or sub-step, ``decay``) with the bridge
        drawing the power ``p_w`` [W] (from the DC link's voltage at its start)."""
        rs = self.p.dc_source_ohm
        v = self._vdc
        i_dc = p_w / v if v > 1.0 else 0.0     # a collapsed link delivers nothing
        self.i_dc = i_dc
        if rs == 0.0:
            self._vdc = self.e_dc
            return
        veq = self.e_dc - rs * i_dc
        self._vdc = veq + (v - veq) * decay

    def _current_off(self, x) -> None:
        """The outputs go off: the converter current is taken to zero and the energy of
        the filter inductors (``1.5 L |i|^2 / 2``) returns to the DC link."""
        w = 0.75 * self.p.l_h * (x[0] * x[0] + x[1] * x[1])
        if w:
            self._vdc = math.sqrt(self._vdc * self._vdc + 2.0 * w / self.p.dc_link_f)
        x[0] = x[1] = 0.0

    # -- dynamics -------------------------------------------------------------------
    def _phi(self, enabled: bool, sub: bool = False) -> np.ndarray:
        # the two full-period matrices of the present grid are kept at hand (hot path)
        if not sub:
            cur = self._cur_on if enabled else self._cur_off
            if cur is not None and cur[0] == self._version:
                return cur[1]
        key = (self.w, enabled, self.r_short, tuple(k for k, _ in self.extra), sub)
        m = self._cache.get(key)
        if m is None:
            p = self.p
            n = 6 + 2 * self.n_grid + 2
            a = np.zeros((n, n))
            iu = n - 2
            for k in range(2):
                i, v, ig = k, 2 + k, 4 + k
                if enabled:
                    a[i, i] = -p.r_ohm / p.l_h
                    a[i, v] = -1.0 / p.l_h
                    a[i, iu + k] = 1.0 / p.l_h
                    a[v, i] = 1.0 / p.c_f
                a[v, ig] = -1.0 / p.c_f
                if self.r_short is not None:
                    a[v, v] = -1.0 / (self.r_short * p.c_f)
                a[ig, ig] = -p.rg_ohm / p.lg_h
                a[ig, v] = 1.0 / p.lg_h
                for j in range(self.n_grid):
                    a[ig, 6 + 2 * j + k] = -1.0 / p.lg_h
            rates = [1] + [k for k, _ in self.extra]
            for j, rate in enumerate(rates):
                g = 6 + 2 * j
                a[g, g + 1] = -rate * self.w        # dx/dt = rate w J x
                a[g + 1, g] = rate * self.w
            m = expm(a * (self.ts / SUBSTEPS if sub else self.ts))
            if len(self._cache) > 4096:          # a long frequency ramp: keep the cache bounded
                self._cache.clear()
            self._cache[key] = m
        if not sub:
            if enabled:
                self._cur_on = (self._version, m)
            else:
                self._cur_off = (self._version, m)
        return m

    def advance(self, u_abc: tuple[float, float, float] | None, hw_limit: float | None = None) -> bool:
        """Integrate one period with the converter pole voltages ``u_abc`` [V]
        held (relative to the DC midpoint; the common mode drops out), or with
        the outputs off (``None``). With ``hw_limit`` [A], model the hardware
        overcurrent trip; returns True when it tripped in this period."""
        enabled = u_abc is not None
        x = self.x
        iu = len(x) - 2
        if enabled:
            a, b, c = u_abc
            ua = x[iu] = (2.0 * a - b - c) * (1.0 / 3.0)
            ub = x[iu + 1] = (b - c) * _INV_SQRT3
        else:
            if x[0] or x[1]:
                self._current_off(x)
            x[iu] = x[iu + 1] = 0.0
        # |i_alpha,beta| bounds every phase current: sub-steps only near the limit
        if enabled and hw_limit is not None and (self.r_short is not None or
                                                 math.hypot(x[0], x[1]) > 0.5 * hw_limit):
            m = self._phi(True, sub=True)
            decay = self._dc_decay_sub
            for j in range(SUBSTEPS):
                i0a, i0b = x[0], x[1]
                x = m @ x
                # the sub-step's power: 1.5 u . (i0 + i1) / 2
                self._dc_step(0.75 * (ua * (i0a + x[0]) + ub * (i0b + x[1])), decay)
                pk = self._phase_peak(x)
                self.i_peak = max(self.i_peak, pk)
                if pk > hw_limit:
                    # BKIN: outputs off for the rest of the period
                    self._current_off(x)
                    x[iu] = x[iu + 1] = 0.0
                    moff = self._phi(False, sub=True)
                    for _ in range(SUBSTEPS - 1 - j):
                        x = moff @ x
                        self._dc_step(0.0, decay)
                    self.i_dc = 0.0
                    self.x = x
                    return True
            self.x = x
            return False
        # the hot path: the DC link inline, on Python floats
        v = self._vdc
        if enabled:
            i0a, i0b = x.item(0), x.item(1)
            self.x = x = self._phi(True) @ x
            i_dc = 0.75 * (ua * (i0a + x.item(0)) + ub * (i0b + x.item(1))) / v if v > 1.0 else 0.0
        else:
            self.x = self._phi(False) @ x
            i_dc = 0.0
        self.i_dc = i_dc
        e = self.e_dc
        rs = self.p.dc_source_ohm
        if rs == 0.0:
            self._vdc = e
        elif i_dc or v != e:
            veq = e - rs * i_dc
            self._vdc = veq + (v - veq) * self._dc_decay
        return False

    def _phase_peak(self, x=None) -> float:
        x = self.x if x is None else x
        a, b, c = inv_clarke(x[0], x[1])
        return max(abs(a), abs(b), abs(c))

    # -- measurements -------------------------------------------------------------
    def measure(self) -> tuple[tuple, tuple, tuple]:
        """Sampled (i_abc, ig_abc, v_abc) in [A], [A], [V]."""
        x = self.x
        return inv_clarke(x[0], x[1]), inv_clarke(x[4], x[5]), inv_clarke(x[2], x[3])

    @property
    def vg_ab(self) -> tuple[float, float]:
        """Grid voltage, positive-sequence fundamental (alpha, beta) [V]."""
        return float(self.x[6]), float(self.x[7])

    @property
    def f_hz(self) -> float:
        """Present grid frequency [Hz]."""
        return self._f_hz
