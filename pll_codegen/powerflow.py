"""References from the power flow at nominal parameters (paper, Section IV; docs/design.md,
"Plant and operating point").

The frame has the PCC voltage on the d axis, ``v_dq = [V, 0]`` with ``V`` the
reference amplitude (380 V line-to-line RMS = 310.27 V phase peak). Given the
active power ``P = 3/2 V i_gd`` delivered at the PCC and the nominal grid
amplitude ``Vg``, the grid line equation in steady state (paper frame,
``u1 = w``) ``(rg I - w Lg J) i_g = v - v_g`` fixes ``i_gq`` through
``|v_g| = Vg``; then the capacitor gives the converter current
``i = i_g - w C J v``, and the converter voltage is ``u = v + r i - w L J i``.

The grid-voltage angle ``phi_ref = atan2(v_gq, v_gd)`` is what the adaptive PLL
locks the estimate to. The references are computed once, at nominal values,
and kept when the grid changes (the paper's design).

>>> from pll_codegen.config import load_config
>>> op = operating_point(load_config(), 600.0)
>>> round(op.phi_ref_deg, 2), round(op.i_ref[0], 3), round(op.i_ref[1], 3)
(21.46, 1.289, -0.392)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .config import Config, ConfigError

__all__ = ["OperatingPoint", "operating_point", "pq_operating_point"]


@dataclass(frozen=True)
class OperatingPoint:
    """Steady state at nominal parameters, paper dq frame, PCC voltage on d."""
    p_w: float                      #: active power at the PCC [W]
    v_dq: tuple[float, float]       #: PCC voltage [V]
    vg_dq: tuple[float, float]      #: grid voltage [V]
    ig_ref: tuple[float, float]     #: grid current [A]
    i_ref: tuple[float, float]      #: converter current reference [A]
    u_dq: tuple[float, float]       #: converter voltage [V]
    phi_ref_rad: float              #: grid-voltage angle in the frame [rad]

    @property
    def phi_ref_deg(self) -> float:
        """``phi_ref`` [deg]."""
        return math.degrees(self.phi_ref_rad)

    @property
    def q_var(self) -> float:
        """Reactive power at the PCC [var], ``3/2 (v_q i_gd - v_d i_gq)``."""
        return 1.5 * (self.v_dq[1] * self.ig_ref[0] - self.v_dq[0] * self.ig_ref[1])


def operating_point(cfg: Config, p_w: float) -> OperatingPoint:
    """Solve the power flow for ``p_w`` [W] at the configured nominal grid.

    Raises
    ------
    ConfigError
        If no steady state delivers ``p_w`` (the grid impedance cannot carry it).
    """
    pl = cfg.plant
    w = cfg.omega_nom
    vv = cfg.v_ref_peak_v
    vg = cfg.grid.vg_v
    x = w * pl.lg_h
    rg = pl.rg_ohm
    igd = p_w / (1.5 * vv)
    # |v - Z ig| = Vg with v = [V, 0], Z ig = [rg igd + X igq, rg igq - X igd]
    a = vv - rg * igd
    b = x * igd
    qa = x * x + rg * rg
    qb = -2.0 * (a * x + b * rg)
    qc = a * a + b * b - vg * vg
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0.0:
        raise ConfigError("p_ref", p_w, f"no steady state: the grid (Lg = {pl.lg_h} H, rg = {rg} ohm) "
                          f"cannot carry this power between V = {vv:.1f} V and Vg = {vg:.1f} V")
    roots = ((-qb + math.sqrt(disc)) / (2 * qa), (-qb - math.sqrt(disc)) / (2 * qa))
    igq = min(roots, key=abs)
    vgd = a - x * igq
    vgq = b - rg * igq
    cw = w * pl.c_f
    i_ref = (igd, igq - cw * vv)            # i = ig - w C J v, J v = [0, V]
    ud = vv + pl.r_ohm * i_ref[0] + w * pl.l_h * i_ref[1]
    uq = pl.r_ohm * i_ref[1] - w * pl.l_h * i_ref[0]
    return OperatingPoint(p_w=p_w, v_dq=(vv, 0.0), vg_dq=(vgd, vgq), ig_ref=(igd, igq),
                          i_ref=i_ref, u_dq=(ud, uq), phi_ref_rad=math.atan2(vgq, vgd))


def pq_operating_point(cfg: Config, p_w: float, q_var: float) -> OperatingPoint:
    """The steady state that delivers ``p_w`` [W] and ``q_var`` [var] at the PCC to the
    configured nominal grid (the operator link's ``set_power``). The PCC voltage is then not
    the reference's but what the grid makes of that current: with ``v = [V, 0]`` and
    ``ig = 2/(3V) [P, -Q]``, ``|v - Z ig| = Vg`` is a quadratic in ``u = V^2``,
    ``u^2 - (2A + Vg^2) u + A^2 + B^2 = 0`` with ``A = rg P' - X Q'``, ``B = rg Q' + X P'``,
    ``P' = 2P/3``, ``Q' = 2Q/3``; the larger root is the stable (high-voltage) solution.
    With ``q_var`` = :func:`operating_point`'s ``q_var`` it is that operating point.

    Raises
    ------
    ConfigError
        If no steady state delivers ``p_w`` and ``q_var``.
    """
    pl = cfg.plant
    w = cfg.omega_nom
    vg = cfg.grid.vg_v
    x, rg = w * pl.lg_h, pl.rg_ohm
    p2, q2 = 2.0 * p_w / 3.0, 2.0 * q_var / 3.0
    a = rg * p2 - x * q2
    b = rg * q2 + x * p2
    bb = 2.0 * a + vg * vg
    disc = bb * bb - 4.0 * (a * a + b * b)
    if disc < 0.0:
        raise ConfigError("set_power", (p_w, q_var), f"no steady state: the grid (Lg = {pl.lg_h} H, rg = {rg} ohm, "
                          f"Vg = {vg:.1f} V) cannot carry this power")
    vv = math.sqrt(0.5 * (bb + math.sqrt(disc)))
    igd, igq = p2 / vv, -q2 / vv
    vgd = vv - rg * igd - x * igq
    vgq = -rg * igq + x * igd
    cw = w * pl.c_f
    i_ref = (igd, igq - cw * vv)
    ud = vv + pl.r_ohm * i_ref[0] + w * pl.l_h * i_ref[1]
    uq = pl.r_ohm * i_ref[1] - w * pl.l_h * i_ref[0]
    return OperatingPoint(p_w=p_w, v_dq=(vv, 0.0), vg_dq=(vgd, vgq), ig_ref=(igd, igq),
                          i_ref=i_ref, u_dq=(ud, uq), phi_ref_rad=math.atan2(vgq, vgd))
