"""Discrete stability of the sampled loops, with the one-period delay.

Current loop. The LC filter and the grid are linear and isotropic in the
stationary frame, so a complex scalar per pair of axes describes them. With the
converter voltage held over each period the exact discretisation is
``s[k+1] = Ad s[k] + Bd U_k`` (``s = [i, v, i_g]``). In a frame turning at the
nominal ``w`` (a rotation; the paper's frame is a reflection, which conjugates
every quantity and leaves the eigenvalues' moduli unchanged)
``s_dq[k+1] = e^{-jwTs} (Ad s_dq[k] + Bd U_dq[k])``. The PI with feed-forward of
the measured ``v`` and decoupling computes ``c_k`` from ``s_dq[k]``; it is applied
one period later, rotated by the output-angle advance ``a`` (1.5 periods with
delay compensation): ``U_dq[k+1] = e^{j(a - wTs)} c_k``. The closed loop is a
complex 5x5 matrix; it is stable when its spectral radius is below 1.

PLL loop (with the estimate taken as exact): ``phi[k+1] = phi[k] +
Ts (u1[k] - w)``, ``u1 = w_ff + Kp e + Ki xc``, ``xc[k] = xc[k-1] + Ts e[k]``,
``e = phi_ref - phi``; for the adaptive kinds ``e`` is the observer task's, sampled every
``ls.decimation`` periods and used from the next due period on (:func:`pll_loop_radius`).

The conventional PLL on the PCC voltage of a weak grid couples with the current
loop; its linearisation is numerical (:func:`conventional_pll_radius`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from .config import BASELINE_KINDS, Config, ConfigError, with_overrides

__all__ = ["LoopReport", "current_loop_matrix", "current_loop_radius", "current_stable_range",
           "propose_current_gains", "propose_pll_gains", "pll_loop_radius", "check_gains", "stability_report",
           "conventional_pll_radius", "stable_bandwidth_hz", "check_baseline", "common_bandwidth_hz",
           "BANDWIDTH_MARGIN"]


@dataclass(frozen=True)
class LoopReport:
    """Spectral radius of one sampled loop."""
    name: str
    radius: float
    gains: dict

    @property
    def stable(self) -> bool:
        return self.radius < 1.0


def _plant_discrete(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    p = cfg.plant
    a = np.array([[-p.r_ohm / p.l_h, -1.0 / p.l_h, 0.0],
                  [1.0 / p.c_f, 0.0, -1.0 / p.c_f],
                  [0.0, 1.0 / p.lg_h, -p.rg_ohm / p.lg_h]])
    b = np.array([1.0 / p.l_h, 0.0, 0.0])
    m = np.zeros((4, 4))
    m[:3, :3] = a
    m[:3, 3] = b
    e = expm(m * cfg.ts_s)
    return e[:3, :3], e[:3, 3]


def current_loop_matrix(cfg: Config, kp: float, ki: float) -> np.ndarray:
    """Closed-loop matrix (complex 5x5) of the sampled converter-current loop.

    State: ``[i, v, i_g, U, q]``: plant in the frame, the voltage being applied,
    the integrator before this sample's update.
    """
    ts = cfg.ts_s
    w = cfg.omega_nom
    ad, bd = _plant_discrete(cfg)
    rot = np.exp(-1j * w * ts)
    adv = 1.5 * w * ts if cfg.converter.delay_comp else 0.0
    out_rot = np.exp(1j * (adv - w * ts))
    wl = w * cfg.plant.l_h
    # c_k = Kp e + (q + Ki Ts e) + v + j w L i,  e = -i (small signal, i* = 0)
    c_row = np.array([-(kp + ki * ts) + 1j * wl, 1.0, 0.0, 0.0, 1.0], dtype=complex)
    m = np.zeros((5, 5), dtype=complex)
    m[:3, :3] = rot * ad
    m[:3, 3] = rot * bd
    m[3, :] = out_rot * c_row
    m[4, :] = np.array([-ki * ts, 0.0, 0.0, 0.0, 1.0])
    return m


def current_loop_radius(cfg: Config, kp: float, ki: float) -> float:
    """Spectral radius of :func:`current_loop_matrix`."""
    return float(np.max(np.abs(np.linalg.eigvals(current_loop_matrix(cfg, kp, ki)))))


def current_stable_range(cfg: Config, ratio: float = 40.0, kp_max: float = 1e4) -> tuple[float, float] | None:
    """The range of Kp [V/A] (with Ki = ratio Kp) that keeps the loop stable,
    found on a logarithmic grid refined by bisection; None if there is none."""
    grid = np.logspace(-2, math.log10(kp_max), 400)
    ok = np.array([current_loop_radius(cfg, k, ratio * k) < 1.0 for k in grid])
    if not ok.any():
        return None
    idx = np.nonzero(ok)[0]
    lo_i, hi_i = idx[0], idx[-1]

    def bisect(a, b, stable_at_b):
        for _ in range(40):
            mid = math.sqrt(a * b)
            if (current_loop_radius(cfg, mid, ratio * mid) < 1.0) == stable_at_b:
                b = mid
            else:
                a = mid
        return b

    lo = grid[0] if lo_i == 0 else bisect(grid[lo_i - 1], grid[lo_i], True)
    hi = grid[-1] if hi_i == len(grid) - 1 else bisect(grid[hi_i + 1], grid[hi_i], True)
    return float(lo), float(hi)


def propose_current_gains(cfg: Config) -> tuple[float, float]:
    """Stable current gains: bandwidth about fs/20 (``Kp = 2 pi fs/20 L``,
    ``Ki = 40 Kp``), moved into the stable range if needed."""
    kp = 2.0 * math.pi * cfg.converter.f_pwm_hz / 20.0 * cfg.plant.l_h
    rng = current_stable_range(cfg)
    if rng is None:
        raise ConfigError("current.kp_v_per_a", cfg.current.kp_v_per_a,
                          "no stable proportional gain exists for this plant and sample rate")
    lo, hi = rng
    if not (lo * 1.5 < kp < hi / 1.5):
        kp = math.sqrt(lo * hi)
    # three significant digits (a fixed number of decimals rounded a small Kp to 0), and the
    # rounded pair itself must be stable and inside the schema's bounds
    for cand in (kp, math.sqrt(lo * hi)):
        pkp, pki = float(f"{cand:.3g}"), float(f"{40.0 * cand:.3g}")
        if 0.0 < pkp <= 1e4 and pki <= 1e8 and current_loop_radius(cfg, pkp, pki) < 1.0:
            return pkp, pki
    raise ConfigError("current.kp_v_per_a", cfg.current.kp_v_per_a,
                      f"the stable range of Kp [{lo:.3g}, {hi:.3g}] V/A (Ki = 40 Kp) is too narrow to propose gains")


def pll_loop_radius(cfg: Config, kp: float | None = None, ki: float | None = None) -> float:
    """Spectral radius (per period) of the sampled PLL loop with an exact phase detector.

    The conventional kinds detect the phase in the sample itself. The adaptive kinds take
    it from the observer task, which runs every ``N = ls.decimation`` periods: the error
    of a due period's sample is used from the next due period on (N periods later) and
    held for N periods. That loop is periodic; its radius is that of the map over N
    periods (the monodromy matrix), to the power 1/N.
    """
    kp = cfg.pll_gains[0] if kp is None else kp
    ki = cfg.pll_gains[1] if ki is None else ki
    ts = cfg.ts_s
    if not cfg.pll.kind.startswith("adaptive"):
        # state [phi_k, xc_{k-1}], e = -phi (small signal):
        # xc_k = xc_{k-1} - Ts phi_k;  phi_{k+1} = phi_k + Ts (-Kp phi_k + Ki xc_k)
        m = np.array([[1.0 - ts * kp + ts * ts * ki, ts * ki],
                      [-ts, 1.0]])
        return float(np.max(np.abs(np.linalg.eigvals(m))))
    n = cfg.ls.decimation
    # state [phi, xc, h, q]: h the error in use, q the one of the last request (e = -phi)
    hold = np.array([[1.0, ts * ts * ki, ts * kp + ts * ts * ki, 0.0],
                     [0.0, 1.0, ts, 0.0],
                     [0.0, 0.0, 1.0, 0.0],
                     [0.0, 0.0, 0.0, 1.0]])
    take = np.array([[1.0, 0.0, 0.0, 0.0],      # due period: h <- q, q <- -phi, then as hold
                     [0.0, 1.0, 0.0, 0.0],
                     [0.0, 0.0, 0.0, 1.0],
                     [-1.0, 0.0, 0.0, 0.0]])
    # phi' = phi + Ts (Kp h + Ki xc'), xc' = xc + Ts h
    hold[0, 1] = ts * ki
    m = np.linalg.matrix_power(hold, n - 1) @ hold @ take
    return float(np.max(np.abs(np.linalg.eigvals(m)))) ** (1.0 / n)


def conventional_pll_radius(cfg: Config, gain_scale: float = 1.0, vg_scale: float = 1.0) -> float:
    """Spectral radius of a PLL on the PCC voltage (the conventional kinds and the
    baselines, with their detector: ATAN, SRF, DDSRF or DSOGI), coupled with the current
    loop and the weak grid, linearised numerically around the operating point (grid
    amplitude ``vg_scale`` x nominal, references fixed, gains ``gain_scale`` x
    ``Config.pll_gains``).

    The one-step map of the sampled closed loop is written in a frame turning
    with the grid at the nominal frequency; its fixed point is found by Newton
    iteration from the nominal power flow, and its Jacobian by central
    differences. The detectors' states are carried in the same frame: the DSOGI's
    (stationary in the controller) rotate back by ``w Ts`` each period; the DDSRF's
    negative-frame low-pass, written in the positive frame (``e^{-j 2 theta} N``),
    turns by ``-2 Ts u1`` with the PLL's own angle.
    """
    from .detectors import detector_constants, detector_of
    from .powerflow import operating_point
    ts = cfg.ts_s
    w = cfg.omega_nom
    ad, bd = _plant_discrete(cfg)
    p = cfg.plant
    kp_i, ki_i = cfg.current.kp_v_per_a, cfg.current.ki_v_per_as
    kp0, ki0 = cfg.pll_gains
    kp, ki = kp0 * gain_scale, ki0 * gain_scale
    kind = cfg.pll.kind
    atan = detector_of(kind) == "atan"
    v_norm = cfg.v_ref_peak_v
    det = detector_constants(cfg)
    op = operating_point(cfg, cfg.reference.p_ref_w)
    # this function works in rotation frames (x_dq = e^{-j angle} x): the
    # conjugates of the paper's reflected dq quantities
    iref = complex(op.i_ref[0], -op.i_ref[1])
    vg = vg_scale * cfg.grid.vg_v
    # grid frame: turning at w with the grid voltage on the real axis; the
    # grid voltage is held like the converter voltage over a period (an
    # O(w Ts) approximation of its rotation, which moves the fixed point, not
    # the stability)
    m = np.zeros((5, 5))
    m[:3, :3] = np.array([[-p.r_ohm / p.l_h, -1.0 / p.l_h, 0.0],
                          [1.0 / p.c_f, 0.0, -1.0 / p.c_f],
                          [0.0, 1.0 / p.lg_h, -p.rg_ohm / p.lg_h]])
    m[0, 3] = 1.0 / p.l_h
    m[2, 4] = -1.0 / p.lg_h
    e = expm(m * ts)
    a3, bu, bg = e[:3, :3], e[:3, 3], e[:3, 4]
    rot = np.exp(-1j * w * ts)
    adv = 1.5 * w * ts if cfg.converter.delay_comp else 0.0
    u1_ff = w if cfg.pll.feedforward else 0.0

    def f(x):
        # x = [Re s (3), Im s (3), U, q (complex each), delta, xc, u1 of the last period,
        # the detector's two complex states]; delta: the controller frame's angle
        # relative to the grid frame
        s = x[0:3] + 1j * x[3:6]
        u = x[6] + 1j * x[7]
        q = x[8] + 1j * x[9]
        delta, xc, u1_last = x[10], x[11], x[12]
        z1, z2 = x[13] + 1j * x[14], x[15] + 1j * x[16]
        s_new = rot * (a3 @ s + bu * u + bg * vg)
        r = np.exp(-1j * delta)
        i_c, v_c = s[0] * r, s[1] * r
        v_det = v_c
        if kind == "ddsrf":
            # z1 = LPF(P*), z2 = e^{-j 2 theta} LPF(N*), both in the controller's frame
            ps, ns = v_c - z2, v_c - z1
            v_det = ps
        elif kind == "dsogi":
            # z1, z2: the SOGIs' d and q, in the grid frame; the output in the controller's
            b = u1_last * ts
            d1 = z1 + det.sogi_k * b * (s[1] - z1) - b * z2
            q1 = z2 + b * d1
            v_det = det.g * (d1 + 1j * 0.5 * (z2 + q1)) * r
        eph = math.atan2(v_det.imag, v_det.real) if atan else v_det.imag / v_norm
        xc_new = xc + ts * eph
        u1 = u1_ff + kp * eph + ki * xc_new
        if kind == "ddsrf":
            z1_new = z1 + det.kf * (ps - z1)
            z2_new = np.exp(-2j * ts * u1) * (z2 + det.kf * (ns - z2))
        elif kind == "dsogi":
            z1_new, z2_new = rot * d1, rot * q1
        else:
            z1_new = z2_new = 0j
        err = iref - i_c
        q_new = q + ki_i * ts * err
        # decoupling and output-angle advance at the nominal w, as in the controller
        c = kp_i * err + q_new + v_c + 1j * w * p.l_h * i_c
        u_new = c * np.exp(1j * (delta + adv)) * rot  # into the grid frame at k+1
        delta_new = delta + ts * (u1 - w)
        return np.concatenate([s_new.real, s_new.imag,
                               [u_new.real, u_new.imag, q_new.real, q_new.imag, delta_new, xc_new, u1,
                                z1_new.real, z1_new.imag, z2_new.real, z2_new.imag]])

    # initial guess: the nominal power flow, PCC voltage on the controller's d axis
    d0 = op.phi_ref_rad
    to_grid = np.exp(1j * d0)
    s0 = np.conj(np.array([complex(*op.i_ref), complex(*op.v_dq), complex(*op.ig_ref)])) * to_grid
    u0 = np.conj(complex(*op.u_dq)) * to_grid
    z0 = [0.0] * 4
    if kind == "ddsrf":
        vc0 = s0[1] * np.exp(-1j * d0)
        z0 = [vc0.real, vc0.imag, 0.0, 0.0]
    elif kind == "dsogi":
        # the SOGI's steady state: d = x, q = -j x (a quarter period behind)
        z0 = [s0[1].real, s0[1].imag, (-1j * s0[1]).real, (-1j * s0[1]).imag]
    x = np.concatenate([s0.real, s0.imag, [u0.real, u0.imag, 0.0, 0.0, d0, 0.0, w], z0])
    n = len(x)
    for _ in range(30):
        r = f(x) - x
        try:
            dx = np.linalg.solve(_jacobian(f, x) - np.eye(n), -r)
        except np.linalg.LinAlgError:
            break
        x = x + dx
        if np.max(np.abs(dx)) < 1e-10:
            break
    jac = _jacobian(f, x)
    if kind not in ("ddsrf", "dsogi"):
        jac = jac[:13, :13]         # no detector state: its rows and columns are zero
    return float(np.max(np.abs(np.linalg.eigvals(jac))))


def stable_bandwidth_hz(cfg: Config, lo: float = 1.0, hi: float = 200.0, tol: float = 0.1) -> float | None:
    """The largest ``pll.bandwidth_hz`` (at ``pll.damping``) at which the PLL of ``cfg``'s
    kind on the PCC voltage is stable in the weak grid (:func:`conventional_pll_radius`
    below 1), to ``tol`` Hz; None when it is unstable already at ``lo``."""
    def stable(b):
        return conventional_pll_radius(with_overrides(cfg, pll={"bandwidth_hz": b})) < 1.0
    if not stable(lo):
        return None
    if stable(hi):
        return hi
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def _jacobian(f, x, h=1e-6):
    n = len(x)
    jac = np.zeros((n, n))
    for k in range(n):
        dx = np.zeros(n)
        dx[k] = h * max(1.0, abs(x[k]))
        jac[:, k] = (f(x + dx) - f(x - dx)) / (2 * dx[k])
    return jac


def stability_report(cfg: Config) -> list[LoopReport]:
    """Spectral radius of every sampled loop for the configured gains."""
    out = [LoopReport("current loop (converter current, dq PI + feed-forward + decoupling)",
                      current_loop_radius(cfg, cfg.current.kp_v_per_a, cfg.current.ki_v_per_as),
                      {"kp_v_per_a": cfg.current.kp_v_per_a, "ki_v_per_as": cfg.current.ki_v_per_as})]
    what = (f"PLL loop (exact phase detector; the observer's every {cfg.ls.decimation} periods, held)"
            if cfg.pll.kind.startswith("adaptive") else "PLL loop (exact phase detector)")
    kp, ki = cfg.pll_gains
    out.append(LoopReport(what, pll_loop_radius(cfg), {"kp": kp, "ki": ki}))
    if not cfg.pll.kind.startswith("adaptive"):
        out.append(LoopReport(f"{cfg.pll.kind} PLL on the PCC voltage, weak grid, nominal",
                              conventional_pll_radius(cfg), {"kp": kp, "ki": ki}))
    return out


def check_gains(cfg: Config) -> None:
    """Refuse gains whose sampled loop is unstable, proposing stable ones.

    The conventional PLL's weak-grid instability is the paper's subject, so it
    is reported (``stability_report``), not refused; a baseline's is refused
    (:func:`check_baseline`).

    Raises
    ------
    ConfigError
        Naming the gain, its value, the spectral radius and a stable proposal.
    """
    kp, ki = cfg.current.kp_v_per_a, cfg.current.ki_v_per_as
    rho = current_loop_radius(cfg, kp, ki)
    if rho >= 1.0:
        pkp, pki = propose_current_gains(cfg)
        rng = current_stable_range(cfg)
        raise ConfigError("current.kp_v_per_a", kp,
                          f"with current.ki_v_per_as = {ki:g} the sampled current loop at "
                          f"{cfg.converter.f_pwm_hz:g} Hz with one period of delay is unstable "
                          f"(spectral radius {rho:.3f}); stable for Kp in [{rng[0]:.3g}, {rng[1]:.3g}] V/A "
                          f"with Ki = 40 Kp; try kp_v_per_a = {pkp:g}, ki_v_per_as = {pki:g}")
    rho = pll_loop_radius(cfg)
    if rho >= 1.0 and cfg.pll.bandwidth_hz > 0.0:
        raise ConfigError("pll.bandwidth_hz", cfg.pll.bandwidth_hz, f"the sampled PLL loop with Kp, Ki = "
                          f"{cfg.pll_gains[0]:.4g}, {cfg.pll_gains[1]:.4g} is unstable (spectral radius {rho:.4f})")
    if rho >= 1.0:
        pkp, pki = propose_pll_gains(cfg)
        raise ConfigError("pll.kp", cfg.pll.kp, f"with pll.ki = {cfg.pll.ki:g} the sampled PLL loop is "
                          f"unstable (spectral radius {rho:.4f}); try kp = {pkp:g}, ki = {pki:g} "
                          "(the same ratio, scaled down to a stable loop)")
    check_baseline(cfg)


#: the bandwidth's margin: the common bandwidth of the comparisons (the battery, the bench) is
#: the smallest stability limit of the baselines in the weak grid divided by this (1 Hz steps)
BANDWIDTH_MARGIN = 1.5


def common_bandwidth_hz(cfg: Config) -> float:
    """The bandwidth at which the adaptive PLL and the baselines are compared: ``pll.bandwidth_hz``
    when set, else the smallest of the baselines' stability limits on the PCC voltage of the
    configured weak grid (:func:`stable_bandwidth_hz`) over :data:`BANDWIDTH_MARGIN`, rounded
    down to 1 Hz.

    Raises
    ------
    ConfigError
        When a baseline is unstable at any bandwidth (then the configuration must state one).
    """
    if cfg.pll.bandwidth_hz > 0.0:
        return cfg.pll.bandwidth_hz
    limits = [stable_bandwidth_hz(with_overrides(cfg, pll={"kind": k, "bandwidth_hz": 10.0})) for k in BASELINE_KINDS]
    if any(b is None for b in limits):
        raise ConfigError("pll.bandwidth_hz", cfg.pll.bandwidth_hz, "a baseline PLL is unstable in this weak grid "
                          "at any bandwidth from 1 Hz: state the comparison's bandwidth here")
    return float(max(1, math.floor(min(limits) / BANDWIDTH_MARGIN)))


def check_baseline(cfg: Config) -> None:
    """Refuse a baseline PLL (``pll.kind`` srf, ddsrf, dsogi) whose loop on the PCC voltage of
    the weak grid is unstable (:func:`conventional_pll_radius` at nominal), naming the largest
    stable bandwidth. The baselines stand for what industry ships, tuned to be stable; the
    paper's conventional kinds keep their weak-grid instability (it is the paper's subject).

    Raises
    ------
    ConfigError
        Naming ``pll.bandwidth_hz`` (or ``pll.kp`` without one), the radius and the limit.
    """
    if cfg.pll.kind not in BASELINE_KINDS:
        return
    rho = conventional_pll_radius(cfg)
    if rho < 1.0:
        return
    bmax = stable_bandwidth_hz(cfg)
    limit = (f"stable up to pll.bandwidth_hz = {bmax:.1f} at pll.damping = {cfg.pll.damping:g}" if bmax
             else "unstable at any bandwidth from 1 Hz")
    kp, ki = cfg.pll_gains
    name, value = (("pll.bandwidth_hz", cfg.pll.bandwidth_hz) if cfg.pll.bandwidth_hz > 0.0
                   else ("pll.kp", cfg.pll.kp))
    raise ConfigError(name, value, f"the {cfg.pll.kind} PLL with Kp, Ki = {kp:.4g}, {ki:.4g} is unstable on the "
                      f"PCC voltage of this weak grid (spectral radius {rho:.5f} at nominal); {limit}")


def propose_pll_gains(cfg: Config) -> tuple[float, float]:
    """Stable PLL gains with the configured ratio ki/kp: scaled down by halves until the
    sampled loop's spectral radius is below 0.99, then rounded to three digits."""
    kp, ki = cfg.pll.kp, cfg.pll.ki
    for _ in range(200):
        pkp, pki = float(f"{kp:.3g}"), float(f"{ki:.3g}")
        if pkp > 0.0 and pki > 0.0 and pll_loop_radius(cfg, pkp, pki) < 0.99:
            return pkp, pki
        kp, ki = kp / 2.0, ki / 2.0
    raise ConfigError("pll.kp", cfg.pll.kp, "no stable PLL gains with this ratio pll.ki / pll.kp")
