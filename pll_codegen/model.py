"""The float64 reference controller: the executable spec at the control rate.

One call of :meth:`FloatController.step` is one control interrupt: it takes the
sampled measurements (converter current ``i``, grid current ``i_g`` and PCC
voltage ``v``, each in abc [A], [V]) and returns the three TIM1 compare values
that take effect one period later, the output enable, the state and telemetry.

The adaptive PLL (paper, Proposition 1), discretised at ``Ts`` (docs/design.md, "The
adaptive PLL as implemented"):

* frame: ``x_dq = T(theta - pi/2) x_abc`` (see :mod:`pll_codegen.frames`);
* dynamic extension ``z``: integrated in the stationary frame, where
  ``dz_s/dt = -J (v - rg i_g)/Lg`` is a sinusoid at the grid frequency, by the
  trapezoid rule prewarped at the nominal frequency (exact for a sinusoid at
  ``f_nom``), then rotated into the frame. ``Phi`` is the rotation by ``theta``
  (``Phi(0) = I`` with ``theta(0) = 0``), computed, not integrated;
* ``w = -z + J y12``; ``F(p) = lambda/(p + lambda)`` by Tustin on every signal;
  ``Y = lambda (y12 - F[y12]) - F[(u1 J - rg/Lg) y12 + y34/Lg]``,
  ``Omega = -F[[w | Phi]]``, so that ``Y = Omega theta`` with ``theta = [w; c]``;
* least squares in information form, the exact hold of
  ``dR/dt = alpha Omega^T Omega - beta (R - I/M)``:
  ``R+ = lam R + (1 - lam) I/M + gam Omega^T Omega``, ``lam = exp(-beta Ts)``,
  ``gam = alpha (1 - lam)/beta``; ``theta+ = theta + gam R+^-1 Omega^T (Y - Omega theta)``.
  ``R >= I/M`` always, i.e. ``||F|| <= M``, without a test, and ``R(0) = f0 I``;
* ``x_hat = [w | Phi] theta_hat``; ATAN detector ``e = wrap(phi_ref - atan2(x2, x1))``
  (the paper's typeset sign is positive feedback in this frame: docs/design.md, "Where the
  paper is silent or inconsistent");
  SRF detector ``(sin(phi_ref) x1 - cos(phi_ref) x2)/(Vg/Lg)`` (normalised so the
  gains mean the same); ``u1 = w_ff + Kp e + Ki xc``, ``xc+ = xc + Ts e``, ``theta+ = theta + Ts u1``.

The conventional PLLs use the measured PCC voltage ``v_dq`` instead of ``x_hat``
with ``phi_ref = 0`` (PCC voltage on d).

Current loop: dq PI on the converter current with feed-forward of ``v_dq`` and
decoupling ``-w L J i_dq`` (the ``+u1 L J i`` term of the paper's frame, at the
nominal ``w``),
conditional-integration anti-windup, magnitude limit at the modulator's reach,
output angle advanced by 1.5 periods for the computation and PWM delay,
min-max zero-sequence injection, compare values rounded to timer counts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from . import abi
from .config import Config, grid_code_values
from .detectors import detector_constants, detector_of
from .facts import Facts, facts_for
from .frames import SQRT3, clarke, inv_clarke, park, inv_park, wrap_pi
from .powerflow import OperatingPoint

__all__ = [
    "State", "FLAG_BREAK", "FLAG_RESET", "FLAG_ENABLE", "FAULT_OVERCURRENT", "FAULT_BREAK",
    "FAULT_OVERVOLTAGE", "FAULT_UNDERVOLTAGE", "FAULT_LOST_LOCK", "FAULT_SYNC_FAILED", "FAULT_NAMES",
    "StepOutput", "FloatController", "modulator_reach", "dc_block_constants", "estimate_bounds", "psc_constants",
    "FLAG_OBS_LATE", "FLP_S",
]

TWO_PI = 2.0 * math.pi


class State:
    """Start-up state machine codes (the table's, :data:`pll_codegen.abi.STATES`; the same in C)."""
    INIT = abi.STATE_CODES["INIT"]
    SYNC = abi.STATE_CODES["SYNC"]
    RUN = abi.STATE_CODES["RUN"]
    FAULT = abi.STATE_CODES["FAULT"]
    READY = abi.STATE_CODES["READY"]
    STOP = abi.STATE_CODES["STOP"]
    NAMES = tuple(name for name, _ in abi.STATES)


N_SLOW = 16                             #: slow checks, one per sample in turn (PLLC_N_SLOW)
FLAG_BREAK = abi.FLAG_BITS["BREAK"]     #: input flag: hardware break (BKIN) seen
FLAG_RESET = abi.FLAG_BITS["RESET"]     #: input flag: fault acknowledge
FLAG_ENABLE = abi.FLAG_BITS["ENABLE"]   #: input flag: operator enable (level)
FLAG_OBS_LATE = abi.FLAG_BITS["OBS_LATE"]   #: input flag: the observer task has not finished

FAULT_OVERCURRENT = abi.FAULT_BITS["overcurrent"]
FAULT_BREAK = abi.FAULT_BITS["break"]
FAULT_OVERVOLTAGE = abi.FAULT_BITS["overvoltage"]
FAULT_UNDERVOLTAGE = abi.FAULT_BITS["undervoltage"]
FAULT_LOST_LOCK = abi.FAULT_BITS["lost_lock"]
FAULT_SYNC_FAILED = abi.FAULT_BITS["sync_failed"]
_FB = abi.FAULT_BITS

#: fault bit -> name (the names metrics.json and the C use)
FAULT_NAMES = abi.FAULT_NAMES


class DcBlock(NamedTuple):
    """The DC-rejecting stage's constants (:func:`dc_block_constants`)."""
    k: float        #: eps Ts (0: the stage is off)
    d0: float       #: detector reference turn at w0 [rad]
    d1: float       #: its slope [rad per rad/s]
    h_inv: float    #: 1/|H(w0)|, the amplitude estimate's correction
    c_re: float     #: start state m = c x (complex, alpha + j beta): real part of c
    c_im: float     #: imaginary part of c


class Psc(NamedTuple):
    """The positive-sequence filter on the observer's inputs (:func:`psc_constants`)."""
    p: complex       #: pole, r e^(j w0 Ts_obs)
    w: complex       #: e^(-j w0 Ts_obs): the zero, a null at the negative sequence of w0
    g: complex       #: gain: unit gain, zero phase at +w0
    tau: float       #: group delay at w0 [s] (the frequency estimate's lag it adds)
    c1: float        #: 1/|H(w)| = 1 + c1 (w - w0) + c2 (w - w0)^2 + ...: the amplitude estimate's
    c2: float        #: correction (the zero's gain grows with the frequency: c1 ~ -1/(2 w0))


#: time constant of the low-pass whose difference from theta_hat[0] gives its slope (the
#: positive-sequence filter's lag compensation) [s]
FLP_S = 0.02


def psc_filter(cfg: Config):
    """``H(w)`` of the positive-sequence filter at the observer's rate, or None when it is
    off (``ls.psc_rad_s = 0`` or a conventional PLL)."""
    import cmath
    a = cfg.ls.psc_rad_s
    if a <= 0.0 or not cfg.pll.kind.startswith("adaptive"):
        return None
    t = cfg.ts_obs_s
    w0 = cfg.omega_nom
    r = math.exp(-a * t)
    p = r * cmath.exp(1j * w0 * t)
    wz = cmath.exp(-1j * w0 * t)
    g = (1.0 - r) / (1.0 - cmath.exp(-2j * w0 * t))

    def h(w):
        z1 = cmath.exp(-1j * w * t)
        return g * (1.0 - wz * z1) / (1.0 - p * z1)
    return h, p, wz, g


def psc_constants(cfg: Config) -> Psc | None:
    """The positive-sequence filter on the observer's inputs (v and i_g, stationary frame,
    as ``x = alpha + j beta``), or None when it is off.

    ``y+ = p y + g (x - w x_prev)`` at the observer's rate: a complex first-order filter
    whose zero ``w = e^(-j w0 Ts_obs)`` cancels the negative sequence at ``w0`` exactly
    and whose pole ``p = r e^(j w0 Ts_obs)``, ``r = exp(-a Ts_obs)``, passes the positive
    sequence with unit gain and zero phase at ``w0`` (``g`` normalises it). The grid is
    linear and the same on every phase, so its sequences are independent: filtered alike,
    v and i_g obey the plant's equation with the grid voltage filtered alike, and the
    observer estimates the positive sequence of the grid voltage, without the 2w ripple
    a negative sequence gives it. Off the nominal frequency the filter turns the estimate by
    ``arg H(w)`` (about ``-tau (w - w0)``), scales it by ``|H(w)|`` and lets
    ``|H(-w)|`` (about ``a |w - w0| / (4 w0^2)``) of the negative sequence through; the
    phase goes into the detector's reference with the DC-rejecting stage's
    (:func:`dc_block_constants`), the gain into the amplitude estimate (``c2``), the
    group delay ``tau`` into the frequency estimate's lag compensation.
    ``1/|H|`` is taken to second order in ``w - w0`` (``c1``, ``c2``).
    """
    f = psc_filter(cfg)
    if f is None:
        return None
    h, p, wz, g = f
    w0 = cfg.omega_nom
    dw = 0.01 * w0
    import cmath
    tau = -(cmath.phase(h(w0 + dw)) - cmath.phase(h(w0 - dw))) / (2.0 * dw)
    inv = lambda w: 1.0 / abs(h(w))
    c1 = (inv(w0 + dw) - inv(w0 - dw)) / (2.0 * dw)
    c2 = (inv(w0 + dw) + inv(w0 - dw) - 2.0 * inv(w0)) / (2.0 * dw * dw)
    return Psc(p, wz, g, tau, c1, c2)


#: the grid-impedance identification's outcome: zg_state codes (abi.ZG_STATES names them)
ZG_CONFIGURED, ZG_IDENTIFYING, ZG_IDENTIFIED, ZG_UNEXCITED, ZG_MISFIT, ZG_OUT_OF_RANGE = range(6)
#: the frame frequency's low-pass of theta_hat[0]: fast outside RUN (the observer converges in
#: SYNC, with no current, to the grid's frequency), slow in RUN (theta_hat[0] wanders by up to
#: 2 rad/s for some 50 ms after a current step when the impedance is wrong)
ZG_TAU_F_S = 0.003
ZG_TAU_F_RUN_S = 1.0


class Zg(NamedTuple):
    """Constants of the grid-impedance identification (:func:`zg_constants`)."""
    on: bool            #: identification on (zg.estimate, an adaptive kind)
    n_win: int          #: observer runs per window
    k_f: float          #: Ts_obs / ZG_TAU_F_S
    k_f_run: float      #: Ts_obs / ZG_TAU_F_RUN_S
    k_band: float       #: the band-pass's lags: 1 - exp(-lambda_z Ts_obs)
    lam: float          #: lambda_z [rad/s]
    zb: float           #: |Z0| = |rg0 + j w0 Lg0| [ohm]
    rg0: float          #: configured rg [ohm]
    lg0: float          #: configured Lg [H]
    x0: float           #: w0 Lg0 [ohm]
    w0: float           #: nominal angular frequency [rad/s]
    e_min: float        #: the least sum of |phi1|^2 over a window [V^2]: a step of zg.min_step_a
    misfit: float       #: zg.max_misfit
    u1_lo: float        #: range of rg / |Z0|
    u1_hi: float
    u2_lo: float        #: range of w0 Lg / |Z0|
    u2_hi: float


def zg_constants(cfg: Config) -> Zg:
    """The identification's constants from ``[zg]`` (the float model and the quantised
    constants share them)."""
    z = cfg.zg
    tso = cfg.ts_obs_s
    w0 = cfg.omega_nom
    rg0, lg0 = cfg.plant.rg_ohm, cfg.plant.lg_h
    x0 = w0 * lg0
    zb = math.hypot(rg0, x0)
    lam = TWO_PI * z.band_hz
    k = 1.0 - math.exp(-lam * tso)
    n_win = max(1, round(z.window_s / tso))
    # a unit step through the cascade from rest: the sum of (f2 - f3)^2 over a window
    f1 = f2 = f3 = 0.0
    e_step = 0.0
    for _ in range(n_win):
        f1 += k * (1.0 - f1)
        f2 += k * (f1 - f2)
        f3 += k * (f2 - f3)
        e_step += (f2 - f3) ** 2
    r = z.max_ratio
    return Zg(cfg.pll.kind.startswith("adaptive") and z.estimate, n_win, tso / ZG_TAU_F_S, tso / ZG_TAU_F_RUN_S,
              k, lam, zb, rg0, lg0, x0, w0, (zb * z.min_step_a) ** 2 * e_step, z.max_misfit,
              rg0 / r / zb, (rg0 * r + 0.1 * x0) / zb, x0 / r / zb, x0 * r / zb)


def dc_block_constants(cfg: Config) -> DcBlock:
    """The observer's DC-rejecting stage and its phase compensation.

    Each stationary-frame input ``x`` (v and i_g, alpha and beta) passes
    ``y = x - m``, ``m+ = m + k y``: a first-order high-pass ``(1 - z^-1)/(1 - (1 - k) z^-1)``
    with ``k = eps Ts``. It rejects any DC offset exactly, and being linear and the
    same on every input of the observer it keeps the observer's relations exact: the
    observer then estimates the grid voltage through the same filter, a sinusoid
    that leads by ``delta(w) = arg H(e^(j w Ts))`` (about ``eps/w``) with gain
    ``|H| = 1 - (eps/w)^2/2``. The phase detector adds ``delta`` (with the positive-sequence
    filter's phase, :func:`psc_constants`, when it is on), taken linear in the
    frequency estimate about the nominal (the
    neglected curvature is ``eps/w0 (dw/w0)^2``: 8e-5 rad at 5 % and eps = 10 rad/s).

    Returns a :class:`DcBlock` with ``k``, ``d0 + d1 (w - w0) = -delta(w)`` (the term added
    to the detector's reference), ``h_inv = 1/|H(w0)|`` (the amplitude estimate's correction)
    and ``c``: the stage starts at ``m = c x`` with ``c = k/(e^(j w0 Ts) - 1 + k)``, its exact
    steady state for a positive-sequence sinusoid at w0 (``x = alpha + j beta``), so that no
    start transient looks like an offset. ``k = 0`` when the stage is off (it is off for the
    conventional PLLs, which use no observer).
    """
    import cmath
    eps = cfg.ls.dc_block_rad_s
    adaptive = cfg.pll.kind.startswith("adaptive")
    k = eps * cfg.ts_s if eps > 0.0 and adaptive else 0.0
    ts = cfg.ts_s
    psc = psc_filter(cfg)
    if k == 0.0 and psc is None:
        return DcBlock(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)

    def h(w):
        out = 1.0 + 0j
        if k:
            z1 = cmath.exp(-1j * w * ts)
            out *= (1.0 - z1) / (1.0 - (1.0 - k) * z1)
        if psc is not None:
            out *= psc[0](w)                # the positive-sequence filter's, compensated with it
        return out

    def delta(w):
        return cmath.phase(h(w))
    w0 = cfg.omega_nom
    dw = 0.01 * w0
    # a lead in time is a smaller angle in the paper's dq frame (phi = theta - w t): the
    # estimate's dq angle is phi - delta, so the detector's reference is phi_ref - delta
    c = k / (cmath.exp(1j * w0 * ts) - 1.0 + k) if k else 0j
    return DcBlock(k, -delta(w0), -(delta(w0 + dw) - delta(w0 - dw)) / (2.0 * dw), 1.0 / abs(h(w0)),
                   c.real, c.imag)


def estimate_bounds(cfg: Config) -> tuple[float, float, float, float]:
    """(f_lo, f_hi [Hz], vg_lo, vg_hi [V]): estimates outside are out of bounds."""
    env = cfg.envelope
    f_lo, f_hi = env.f_bounds_hz(cfg.grid.f_hz)
    return f_lo, f_hi, env.vg_hat_min_pu * cfg.grid.vg_v, env.vg_hat_max_pu * cfg.grid.vg_v


def modulator_reach(cfg: Config) -> float:
    """Largest phase-peak voltage the modulator makes without saturating [V]."""
    return cfg.converter.vdc_v / (SQRT3 if cfg.converter.modulation == "minmax" else 2.0)


@dataclass(slots=True)
class StepOutput:
    """What one control step writes: TIM1 compares, enable, state, telemetry."""
    ccr: tuple[int, int, int]
    enable: bool
    state: int
    fault: int
    theta: float        #: frame angle used for this sample [rad]
    e_phi: float        #: phase-detector output (phase-error estimate) [rad]
    f_hat_hz: float     #: frequency estimate [Hz]
    vg_hat_v: float     #: grid amplitude estimate [V]
    i_dq: tuple[float, float]       #: measured converter current in the frame [A]
    i_ref: tuple[float, float]      #: current reference given to the PI [A]
    u_dq: tuple[float, float]       #: voltage command [V]
    saturated: bool
    sync_tries: int = 0             #: synchronisation attempts since the last start
    zg_state: int = 0               #: the grid-impedance identification's outcome (ZG_*)
    rg_hat_ohm: float = 0.0         #: the grid resistance in use [ohm] (configured until identified)
    lg_hat_h: float = 0.0           #: the grid inductance in use [H]


@dataclass
class _Tustin2:
    """Two-channel first-order low-pass lambda/(p + lambda) by Tustin."""
    a: float
    b: float
    y: list = field(default_factory=lambda: [0.0, 0.0])
    u: list = field(default_factory=lambda: [0.0, 0.0])

    def reset(self, u0: tuple[float, float]) -> None:
        self.y = [u0[0], u0[1]]
        self.u = [u0[0], u0[1]]

    def __call__(self, u0: float, u1: float) -> tuple[float, float]:
        y0 = self.a * self.y[0] + self.b * (u0 + self.u[0])
        y1 = self.a * self.y[1] + self.b * (u1 + self.u[1])
        self.y = [y0, y1]
        self.u = [u0, u1]
        return y0, y1


_COS_PI_16 = math.cos(math.pi / 16)
_CH = ((1.0, 0.0), (math.cos(math.pi / 8), math.sin(math.pi / 8)), (math.cos(math.pi / 4), math.sin(math.pi / 4)))


def limit_estimate(ud: float, uq: float) -> float:
    """|(ud, uq)| from below by the circle's chords at 0, 22.5 and 45 deg (within 1.9 %): the
    voltage limit's magnitude in C (integer_step.current_pi), which scales by
    REACH cos(pi/16) / this, so that the limited command lies in [0.981, 1] REACH."""
    a, b = abs(ud), abs(uq)
    hi, lo = (a, b) if a > b else (b, a)
    return max(c * hi + s * lo for c, s in _CH)


def stage_ticks(clear_s: float, meas_s: float, tick_s: float) -> int:
    """A grid-code stage's qualification [ticks of tick_s]: its clearing time less the
    detection time of the measurement and one tick (the condition may begin up to a tick
    before its slow check first sees it), in whole ticks, at least one: the trip lands
    inside the clearing time."""
    return max(1, math.floor((clear_s - meas_s) / tick_s + 1e-9) - 1)


class FloatController:
    """The float64 reference of the control interrupt.

    Parameters
    ----------
    cfg : Config
        Converter description.
    p_ref_w : float, optional
        Initial active-power reference [W]; default ``cfg.reference.p_ref_w``.
    facts : Facts, optional
        Those of ``cfg`` (:mod:`pll_codegen.facts`: the timer's ARR, the operating point),
        when the caller has them; else :func:`~pll_codegen.facts.facts_for` gives them.
    """

    def __init__(self, cfg: Config, p_ref_w: float | None = None, facts: Facts | None = None):
        self.cfg = cfg
        self.ts = cfg.ts_s
        self.facts = facts_for(cfg) if facts is None else facts
        self.arr = self.facts.arr                    # TIM1 auto-reload [counts]
        self.kind = cfg.pll.kind
        self.adaptive = self.kind.startswith("adaptive")
        self.atan = detector_of(self.kind) == "atan"
        self.kp, self.ki = cfg.pll_gains
        #: the baselines' detectors (pll_codegen.detectors)
        self.det = detector_constants(cfg)
        pl = cfg.plant
        self.inv_lg = 1.0 / pl.lg_h
        self.rg_lg = pl.rg_ohm / pl.lg_h
        w0 = cfg.omega_nom
        self.w0 = w0
        # the observer (adaptive kinds) runs every n_obs periods, as a task after the step
        # of its due period; its result is used from the next due period on
        self.n_obs = cfg.ls.decimation
        tso = cfg.ts_obs_s
        # prewarped trapezoid: exact integral of a sinusoid at the nominal frequency
        half = 0.5 * w0 * tso
        self.k_int = 0.5 * tso * math.tan(half) / half
        lam_ts2 = 0.5 * cfg.ls.lambda_rad_s * tso
        self.fa = (1.0 - lam_ts2) / (1.0 + lam_ts2)
        self.fb = lam_ts2 / (1.0 + lam_ts2)
        ls = cfg.ls
        if ls.beta > 0.0:
            self.lam = math.exp(-ls.beta * tso)
            self.gam = ls.alpha * (1.0 - self.lam) / ls.beta
        else:
            self.lam, self.gam = 1.0, ls.alpha * tso
        self.leak = (1.0 - self.lam) / ls.m
        self.reach = modulator_reach(cfg)
        # decoupling and the output-angle advance use the nominal w, not the PLL's
        # u1: that keeps the PLL out of the current loop (with u1 the conventional
        # PLL's weak-grid stability limit drops from 0.61 to 0.52 x the paper's
        # gains), at a cost of 0.16 V of decoupling error for a 2 Hz deviation
        self.wl = w0 * cfg.plant.l_h
        self.adv = 1.5 * self.ts * w0 if cfg.converter.delay_comp else 0.0
        st = cfg.startup
        n_period = round(1.0 / (cfg.grid.f_hz * self.ts))
        #: samples in INIT: whole nominal grid periods when calibrating the offsets
        self.n_init = (n_period * max(1, round(st.init_s * cfg.grid.f_hz)) if st.calibrate
                       else round(st.init_s / self.ts))
        self.n_lost = max(1, round(st.lost_lock_s / self.ts))
        self.n_uv = max(1, round(cfg.protection.v_min_s / self.ts))
        self.n_sync = max(1, round(st.sync_timeout_s / self.ts))
        pr, st_ = cfg.protection, cfg.startup
        self.offset_window_a = pr.offset_window_lsb * self.facts.current_chain.phys_per_lsb
        gc = grid_code_values(cfg)
        tick = N_SLOW * self.ts
        vg, f0 = cfg.grid.vg_v, cfg.grid.f_hz
        #: (level, above?, ticks, fault bit) of the stages ov1 ov2 uv1 uv2 of1 of2 uf1 uf2
        self.stages = [(gc[k + "_pu"] * vg, k[0] == "o", stage_ticks(gc[k + "_s"], pr.v_meas_s, tick),
                        _FB["grid_overvoltage" if k[0] == "o" else "grid_undervoltage"]) for k in ("ov1", "ov2", "uv1", "uv2")]
        self.stages += [(f0 + (gc[k + "_hz"] if k[0] == "o" else -gc[k + "_hz"]), k[0] == "o",
                         stage_ticks(gc[k + "_s"], pr.f_meas_s, tick),
                         _FB["overfrequency" if k[0] == "o" else "underfrequency"]) for k in ("of1", "of2", "uf1", "uf2")]
        self.rocof_w = max(1, round(pr.rocof_window_s / tick))
        # consecutive windows' sums of f_hat - f_nom differ by rate (W tick) W on a ramp
        self.rocof_dfw = gc["rocof_hz_s"] * self.rocof_w * tick * self.rocof_w
        n_rocof = max(1, math.ceil(gc["rocof_s"] / (self.rocof_w * tick) - 1e-9))
        #: qualification [ticks] and fault bit of each slow check (integer_step.slow_checks)
        nt = lambda t: max(1, math.ceil(t / tick - 1e-9))
        self.slow_ticks = [st[2] for st in self.stages] + [n_rocof, nt(pr.i_sum_s), 1, 1, nt(st_.lost_lock_s),
                                                           nt(st_.lost_lock_s), nt(pr.v_min_s), 1]
        self.slow_bits = [st[3] for st in self.stages] + [_FB["rocof"], _FB["current_sum"], 0, _FB["grid_overcurrent"],
                                                          FAULT_LOST_LOCK, FAULT_LOST_LOCK, FAULT_UNDERVOLTAGE,
                                                          _FB["dc_undervoltage"]]
        self.bounds = estimate_bounds(cfg)
        self.dcb = dc_block_constants(cfg)
        self.k_dc, self.d0, self.d1, self.h_inv = self.dcb.k, self.dcb.d0, self.dcb.d1, self.dcb.h_inv
        #: the positive-sequence filter on the observer's inputs (None: off), and the first-order
        #: low-pass of theta_hat[0] whose difference estimates its slope for the lag compensation
        self.psc = psc_constants(cfg)
        self.k_flp = cfg.ts_obs_s / FLP_S
        #: the slope estimate's limit: the grid code's ROCOF limit (faster is a trip, or a step)
        self.flp_max = FLP_S * TWO_PI * grid_code_values(cfg)["rocof_hz_s"]
        self.zg = zg_constants(cfg)
        self.x_norm = cfg.grid.vg_v * self.inv_lg     # SRF normalisation [V/H]
        self.v_norm = cfg.v_ref_peak_v
        self.set_power(cfg.reference.p_ref_w if p_ref_w is None else p_ref_w)
        #: when a dict, every step stores its internal signals there (range analysis)
        self.sig: dict | None = None
        self.reset()

    # -- references -------------------------------------------------------------------
    def set_power(self, p_w: float) -> None:
        """New active-power reference [W]: references from the nominal power flow."""
        self.op: OperatingPoint = self.facts.operating_point(p_w)
        self.phi_ref = self.op.phi_ref_rad if self.adaptive else 0.0
        self.i_target = self.op.i_ref

    # -- state ------------------------------------------------------------------------
    def reset(self) -> None:
        """Cold start: everything at its initial value, state READY (waiting for an enable)."""
        cfg = self.cfg
        self.state = State.READY
        self.fault = 0
        self.count = 0              # samples spent in the current state (saturating)
        self.lock_count = 0
        self.lock_sum = 0.0         # SYNC: the sum of e over the lock window [rad]
        self.uv_count = 0           # samples under-voltage in RUN
        self.theta = 0.0
        self.offset = [0.0] * 3     # calibrated DC offsets of the converter current i (abc) [A]
        self.sync_tries = 0         # synchronisation attempts since the last start
        self.armed = False          # the enable seen released in READY: an enable starts
        self.dc = None              # DC estimates of ig, v (alpha, beta), set at the first sample
        self.xi = [0.0, 0.0]
        self.ramp = 0.0
        self.e_phi = 0.0
        self.prot = [0] * N_SLOW
        self.prot_k = 0
        self.rocof_n = 0            # set to -rocof_w outside RUN and STOP
        self.rocof_sum = 0.0        # the ROCOF window's sum of f_hat - f_nom [Hz]
        self.rocof_prev = 0.0       # the previous window's [Hz]
        self.kv = 1.0               # the Vdc feed-forward VDC_NOM / max(Vdc, floor)
        self.obs_phase = 0          # periods since the observer's last due period
        self.obs_res = (0.0, cfg.grid.f_hz, 0.0)
        self.obs_run = False        # the request: the step was in RUN
        # the identified impedance: the configured one until a window fits (kept over restarts)
        self.zg_state = ZG_CONFIGURED
        self.zg_k = (0.0, 0.0)      # (drg / Lg0, w_f dLg / Lg0) [1/s]
        self.zg_rg, self.zg_lg = cfg.plant.rg_ohm, cfg.plant.lg_h
        self._reset_observer()
        self._reset_task()

    def _reset_observer(self) -> None:
        """The PLL integrator at its initial value, the offset calibration starts again, the
        observer's result in use at its default and its next run a restart."""
        cfg = self.cfg
        self.xi_pll = 0.0          # PLL integrator Ki * integral(e) [rad/s]
        self.u1 = self.w0 if cfg.pll.feedforward else 0.0
        self.obs_pending = False    # a run is out: its result is taken at the next due period
        self.obs_restart = True     # the next run resets the observer's state first
        self.obs_hold = (0.0, cfg.grid.f_hz, 0.0)   # (e, f_hat, vg_hat) in use
        self.cal_sum = [0.0] * 3
        self.ds_p = self.ds_n = 0j  # DDSRF: the low-passed decoupled P*, N*
        self.sg_d = self.sg_q = 0j  # DSOGI: in-phase and quadrature outputs (alpha + j beta)

    def _reset_task(self) -> None:
        """The observer's own state (dynamic extension, filters, least squares) at its
        initial values."""
        cfg = self.cfg
        self.zs = [0.0, 0.0]
        self.f_prev = None
        self.f_y = _Tustin2(self.fa, self.fb)
        self.f_g = _Tustin2(self.fa, self.fb)
        self.f_w = _Tustin2(self.fa, self.fb)
        self.f_phi = _Tustin2(self.fa, self.fb)   # filtered (cos, sin) of Phi
        self.filters_started = False
        f0 = cfg.ls.f0
        self.R = [[f0, 0.0, 0.0], [0.0, f0, 0.0], [0.0, 0.0, f0]]
        self.th = [self.w0, 0.0, 0.0]
        self.x_hat = (0.0, 0.0)
        self.psc_v = self.psc_g = None   # the filter's (y, x_prev) per input, set at the first run
        self.th0_lp = self.w0
        # the identification's window: frame, filters (v then ig: three lags each), sums
        self.zg_wf = self.w0
        self.zg_th = 0.0
        self.zg_n = -1              # -1: the filters not started (outside RUN since the restart)
        self.zg_f = [0j] * 6
        self.zg_a = [0.0] * 6       # A11 A12 A13 A22 A23 A33
        self.zg_b = [0.0] * 3
        self.zg_yy = 0.0

    def _dc_block(self, iga, igb, va, vb):
        """The observer's inputs without their DC (see :func:`dc_block_constants`)."""
        k = self.k_dc
        if k == 0.0:
            return iga, igb, va, vb
        if self.dc is None:
            # start from the filter's steady state for a positive-sequence sinusoid
            # (m = c x, c = rr - j r), so that no start transient looks like an offset
            rr, r = self.dcb.c_re, -self.dcb.c_im
            self.dc = [rr * iga + r * igb, rr * igb - r * iga, rr * va + r * vb, rr * vb - r * va]
        m = self.dc
        out = (iga - m[0], igb - m[1], va - m[2], vb - m[3])
        for j in range(4):
            m[j] += k * out[j]
        return out

    @staticmethod
    def decode(outs: list) -> dict:
        """Arrays of the fields of a list of :class:`StepOutput` (for the runner)."""
        import numpy as np
        f = lambda name: np.array([getattr(o, name) for o in outs], dtype=float)
        ir = np.array([o.i_ref for o in outs], dtype=float).reshape(len(outs), 2)
        return {"theta": f("theta"), "e_phi": f("e_phi"), "f_hat": f("f_hat_hz"), "vg_hat": f("vg_hat_v"),
                "id_ref": ir[:, 0], "iq_ref": ir[:, 1],
                "ccr": np.array([o.ccr for o in outs], dtype=float).reshape(len(outs), 3),
                "state": f("state"), "enable": f("enable"), "fault": f("fault"), "saturated": f("saturated"),
                "sync_tries": f("sync_tries"), "zg_state": f("zg_state"), "rg_hat": f("rg_hat_ohm"),
                "lg_hat": f("lg_hat_h")}

    # -- the step ---------------------------------------------------------------------
    def latch(self, fault: int) -> None:
        """ctrl_latch: latch fault bits and enter FAULT."""
        self.fault |= fault
        self._enter(State.FAULT)

    def mcu_reset(self, recorded_fault: int = 0) -> None:
        """The firmware's boot: cold start, then the latch of a recorded fault."""
        self.reset()
        if recorded_fault:
            self.latch(recorded_fault)

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0, vdc_v: float | None = None) -> StepOutput:
        """One control period. Measurements in [A] and [V], abc; ``vdc_v``: the DC link [V]
        (None: converter.vdc_v)."""
        cfg = self.cfg
        ts = self.ts
        theta = self.theta
        raw_i = i_abc
        if self.state == State.INIT and cfg.startup.calibrate:
            for j, x in enumerate(i_abc):
                self.cal_sum[j] += x
        o = self.offset
        i_abc = (i_abc[0] - o[0], i_abc[1] - o[1], i_abc[2] - o[2])
        ia, ib = clarke(*i_abc)
        iga, igb = clarke(*ig_abc)
        va, vb = clarke(*v_abc)
        # ig and v pass the DC-rejecting stage: the observer, the voltage feed-forward
        # (no DC injected into the grid) and the voltage protection see them without offset
        # the protection's |v| before the DC-rejecting stage (whose state lags an amplitude step)
        v_amp = math.hypot(va, vb)
        iga, igb, va, vb = self._dc_block(iga, igb, va, vb)
        y1, y2 = park(iga, igb, theta)
        y3, y4 = park(va, vb, theta)
        y5, y6 = park(ia, ib, theta)

        # --- protection (same sample) ---
        fault = 0
        pr = cfg.protection
        # relative to the calibrated zero (converter current) or the configured one (grid)
        if max(abs(i_abc[0]), abs(i_abc[1]), abs(i_abc[2])) > pr.i_trip_a:
            fault |= FAULT_OVERCURRENT
        if flags & FLAG_BREAK:
            fault |= FAULT_BREAK
        if v_amp > pr.v_max_v:
            fault |= FAULT_OVERVOLTAGE
        vdc = cfg.converter.vdc_v if vdc_v is None else vdc_v
        if vdc > pr.vdc_max_v:
            fault |= _FB["dc_overvoltage"]

        # --- observer (not in INIT: the offsets are being measured) ---
        if self.state in (State.INIT, State.READY):
            e, f_hat, vg_hat = 0.0, cfg.grid.f_hz, 0.0
        elif self.adaptive:
            if self.obs_phase == 0:
                if flags & FLAG_OBS_LATE:
                    fault |= _FB["observer_overrun"]
                else:
                    if self.obs_pending:
                        self.obs_hold = self.obs_res
                    # the request, and the task's run on it (after this step, before the next due one)
                    if self.obs_restart:
                        self._reset_task()
                    self.obs_restart = False
                    self.obs_pending = True
                    self.obs_run = self.state == State.RUN
                    self.obs_res = self._observer(y1, y2, y3, y4, va, vb, iga, igb, theta, self.u1)
            e, f_hat, vg_hat = self.obs_hold
        else:
            vd, vq = y3, y4
            if self.kind == "ddsrf":
                vd, vq = self._ddsrf(va, vb, theta)
            elif self.kind == "dsogi":
                vd, vq = self._dsogi(va, vb, theta)
            if self.atan:
                e = wrap_pi(-math.atan2(vq, vd))
            else:
                e = -vq / self.v_norm
            # the PLL's frequency: its integrator (u1 also holds Kp e, a phase correction)
            f_hat = ((self.w0 if cfg.pll.feedforward else 0.0) + self.xi_pll) / TWO_PI
            vg_hat = math.hypot(va, vb)     # after the DC-rejecting stage: offset-free
        self.e_phi = e

        # --- PLL ---
        ff = self.w0 if cfg.pll.feedforward else 0.0
        # integrator state in [rad/s]; conditional integration keeps 0 <= u1 <= 2 w0
        up = self.kp * e
        xi_new = self.xi_pll + self.ki * ts * e
        u1 = ff + up + xi_new
        u1_max = 2.0 * self.w0
        if 0.0 <= u1 <= u1_max:
            self.xi_pll = xi_new
        else:
            u1 = min(max(ff + up + self.xi_pll, 0.0), u1_max)
        self.u1 = u1
        self.theta = (theta + ts * u1) % TWO_PI
        if self.adaptive:
            self.obs_phase = 0 if self.obs_phase >= self.n_obs - 1 else self.obs_phase + 1

        # --- state machine ---
        fault |= self._slow_checks(v_amp, e, f_hat, vg_hat, vdc, i_abc, (y1, y2))
        self._state_machine(fault, flags, e, f_hat, vg_hat, v_amp)

        if self.sig is not None:
            sg = self.sig
            sg["i"] = (y5, y6, ia, ib) + tuple(i_abc)
            sg["ig"] = (y1, y2, iga, igb) + tuple(ig_abc)
            sg["v"] = (y3, y4, va, vb) + tuple(v_abc)
            sg["e"] = (e,)
            sg["u1"] = (u1, up, self.xi_pll)

        # --- current loop and modulation ---
        half = self.arr // 2
        if self.state in (State.RUN, State.STOP):
            ramp_n = max(1, round(cfg.startup.ramp_s / ts))
            if self.state == State.RUN:
                self.ramp = min(1.0, self.ramp + 1.0 / ramp_n)
            else:
                self.ramp = max(0.0, self.ramp - 1.0 / ramp_n)
            ir = (self.ramp * self.i_target[0], self.ramp * self.i_target[1])
            ud, uq, sat = self._current_pi(ir, y5, y6, y3, y4)
            ang = theta + self.adv
            ccr = self._modulate(ud * self.kv, uq * self.kv, ang)   # the measured-Vdc feed-forward
            enable = True
        else:
            ir = (0.0, 0.0)
            ud = uq = 0.0
            sat = False
            self.ramp = 0.0
            self.xi = [0.0, 0.0]
            ccr = (half, half, half)
            enable = False
        return StepOutput(ccr=ccr, enable=enable, state=self.state, fault=self.fault,
                          theta=theta, e_phi=e, f_hat_hz=f_hat, vg_hat_v=vg_hat,
                          i_dq=(y5, y6), i_ref=ir, u_dq=(ud, uq), saturated=sat, sync_tries=self.sync_tries,
                          zg_state=self.zg_state, rg_hat_ohm=self.zg_rg, lg_hat_h=self.zg_lg)

    def _ddsrf(self, va, vb, theta):
        """DDSRF: the decoupled positive sequence's (d, q) (pll_codegen.detectors)."""
        x = complex(va, vb)
        r = complex(math.cos(theta), -math.sin(theta))     # e^{-j theta}
        p, n = r * x, r.conjugate() * x
        r2 = r * r
        ps = p - r2 * self.ds_n
        ns = n - r2.conjugate() * self.ds_p
        kf = self.det.kf
        self.ds_p += kf * (ps - self.ds_p)
        self.ds_n += kf * (ns - self.ds_n)
        # P = e^{-j theta} x = -q - j d in the paper's dq transform
        return -ps.imag, -ps.real

    def _dsogi(self, va, vb, theta):
        """DSOGI: the positive sequence's (d, q), the SOGIs tuned to the PLL's frequency
        (that of the last period, u1)."""
        x = complex(va, vb)
        b = self.u1 * self.ts
        a = self.det.sogi_k * b
        d, q = self.sg_d, self.sg_q
        d1 = d + a * (x - d) - b * q
        q1 = q + b * d1
        self.sg_d, self.sg_q = d1, q1
        vp = self.det.g * (d1 + 1j * 0.5 * (q + q1))
        return park(vp.real, vp.imag, theta)

    def _observer(self, y1, y2, y3, y4, va, vb, iga, igb, theta, u1):
        """GPEBO + least squares on one sample (every ``n_obs`` periods; ``u1``: the PLL's
        frequency then); returns (e_phi, f_hat [Hz], vg_hat [V])."""
        cfg = self.cfg
        psc = self.psc
        if psc is not None:
            # the positive sequence of v and i_g (psc_constants), then their dq values
            xv, xg = complex(va, vb), complex(iga, igb)
            if self.psc_v is None:                 # the filter's steady state at w0
                self.psc_v, self.psc_g = (psc.w * xv, psc.w * xv), (psc.w * xg, psc.w * xg)
            yv = psc.p * self.psc_v[0] + psc.g * (xv - psc.w * self.psc_v[1])
            yg = psc.p * self.psc_g[0] + psc.g * (xg - psc.w * self.psc_g[1])
            self.psc_v, self.psc_g = (yv, xv), (yg, xg)
            va, vb, iga, igb = yv.real, yv.imag, yg.real, yg.imag
            y1, y2 = park(iga, igb, theta)
            y3, y4 = park(va, vb, theta)
        if self.zg.on:
            self._zg_step(va, vb, iga, igb)
        # z in the stationary frame: dz_s/dt = -J f, f = (v - rg ig)/Lg
        fa = (va - cfg.plant.rg_ohm * iga) * self.inv_lg
        fb = (vb - cfg.plant.rg_ohm * igb) * self.inv_lg
        if self.f_prev is not None:
            ia_ = self.k_int * (fa + self.f_prev[0])
            ib_ = self.k_int * (fb + self.f_prev[1])
            # -J [a, b] = [b, -a]
            self.zs[0] += ib_
            self.zs[1] -= ia_
        fsum = (2.0 * fa, 2.0 * fb) if self.f_prev is None else (fa + self.f_prev[0], fb + self.f_prev[1])
        self.f_prev = (fa, fb)
        z1, z2 = park(self.zs[0], self.zs[1], theta)
        # w = -z + J y12,  J y12 = [-y2, y1]
        w1 = -z1 - y2
        w2 = -z2 + y1
        c = math.cos(theta)
        s = math.sin(theta)
        g1 = -u1 * y2 - self.rg_lg * y1 + y3 * self.inv_lg
        g2 = u1 * y1 - self.rg_lg * y2 + y4 * self.inv_lg
        if not self.filters_started:
            for flt, val in ((self.f_y, (y1, y2)), (self.f_g, (g1, g2)),
                             (self.f_w, (w1, w2)), (self.f_phi, (c, s))):
                flt.reset(val)
            self.filters_started = True
        fy1, fy2 = self.f_y(y1, y2)
        fg1, fg2 = self.f_g(g1, g2)
        fw1, fw2 = self.f_w(w1, w2)
        fc, fs = self.f_phi(c, s)
        lam = cfg.ls.lambda_rad_s
        Y = (lam * (y1 - fy1) - fg1, lam * (y2 - fy2) - fg2)
        # Omega = -[Fw | F Phi], F Phi = [[fc, -fs], [fs, fc]]
        O = ((-fw1, -fc, fs), (-fw2, -fs, -fc))
        R = self.R
        g = self.gam
        for i in range(3):
            for j in range(i, 3):
                r = self.lam * R[i][j] + g * (O[0][i] * O[0][j] + O[1][i] * O[1][j])
                if i == j:
                    r += self.leak
                R[i][j] = r
                R[j][i] = r
        th = self.th
        err0 = Y[0] - (O[0][0] * th[0] + O[0][1] * th[1] + O[0][2] * th[2])
        err1 = Y[1] - (O[1][0] * th[0] + O[1][1] * th[1] + O[1][2] * th[2])
        rhs = [g * (O[0][k] * err0 + O[1][k] * err1) for k in range(3)]
        dth = _solve3_spd(R, rhs)
        for k in range(3):
            th[k] += dth[k]
        # x_hat = [w | Phi] theta, Phi = [[c, -s], [s, c]]
        x1 = w1 * th[0] + c * th[1] - s * th[2]
        x2 = w2 * th[0] + s * th[1] + c * th[2]
        if self.zg.on:
            # the identified impedance's difference from the configured one taken out of the
            # estimate: x - (drg/Lg0) ig - (w dLg/Lg0) (-J ig)
            kr, kx = self.zg_k
            x1, x2 = x1 - kr * y1 - kx * y2, x2 - kr * y2 + kx * y1
        self.x_hat = (x1, x2)
        if self.sig is not None:
            sg = self.sig
            sg["fz"] = (fa, fb) + fsum
            sg["z"] = (self.zs[0], self.zs[1], z1, z2)
            sg["w"] = (w1, w2, fw1, fw2)
            sg["g"] = (g1, g2, fg1, fg2)
            sg["y"] = (Y[0], Y[1], y1 - fy1, y2 - fy2)
            sg["om"] = O[0] + O[1]
            sg["r"] = (R[0][0], R[0][1], R[0][2], R[1][1])
            sg["err"] = (err0, err1)
            sg["rhs"] = tuple(rhs)
            sg["dth"] = tuple(dth)
            sg["th"] = tuple(th)
            sg["x"] = (x1, x2)
        # the DC-rejecting stage's phase lead at the estimated frequency, compensated
        # at the estimated frequency (both detectors)
        phi = self.phi_ref + self.d0 + self.d1 * (th[0] - self.w0)
        if self.atan:
            e = wrap_pi(phi - math.atan2(x2, x1))
        else:
            e = (math.sin(phi) * x1 - math.cos(phi) * x2) / self.x_norm
        w_hat = th[0]
        vg_hat = cfg.plant.lg_h * self.h_inv * math.hypot(x1, x2)
        if psc is not None:
            # the filter's group delay makes the frequency estimate lag a ramp by tau ROCOF:
            # added back from theta_hat[0]'s slope (its difference from a low-pass of time
            # constant FLP_S), the slope limited to the grid code's ROCOF (a step is not a ramp:
            # its overshoot stays within tau x ROCOF); and its gain off w0,
            # 1/|H| = 1 + c1 (w - w0) + c2 (w - w0)^2
            self.th0_lp += self.k_flp * (th[0] - self.th0_lp)
            slope = min(max(th[0] - self.th0_lp, -self.flp_max), self.flp_max)
            w_hat = th[0] + psc.tau / FLP_S * slope
            dw = th[0] - self.w0
            vg_hat *= 1.0 + dw * (psc.c1 + psc.c2 * dw)
        return e, w_hat / TWO_PI, vg_hat

    def _zg_step(self, va, vb, iga, igb):
        """The grid impedance identified in windows in RUN (integer_step.zg_step): the
        regression v - vg = rg ig + Lg dig/dt in a frame at w_f, through a band-pass."""
        z = self.zg
        run = self.obs_run
        self.zg_wf += (z.k_f_run if run else z.k_f) * (self.th[0] - self.zg_wf)
        self.zg_th = (self.zg_th + self.zg_wf * self.cfg.ts_obs_s) % TWO_PI
        if not run or self.zg_n > z.n_win:
            return
        rot = complex(math.cos(self.zg_th), -math.sin(self.zg_th))
        v, i = rot * complex(va, vb), rot * complex(iga, igb)
        f = self.zg_f
        if self.zg_n < 0:
            f[:] = [v, v, v, i, i, i]
            self.zg_n = 0
        if self.zg_n == 0:
            self.zg_a = [0.0] * 6
            self.zg_b = [0.0] * 3
            self.zg_yy = 0.0
            if self.zg_state == ZG_CONFIGURED:
                self.zg_state = ZG_IDENTIFYING   # later windows keep the last outcome's name
        k = z.k_band
        for j, x in ((0, v), (3, i)):
            f[j] += k * (x - f[j])
            f[j + 1] += k * (f[j] - f[j + 1])
            f[j + 2] += k * (f[j + 1] - f[j + 2])
        y = f[1] - f[2]
        p1 = z.zb * (f[4] - f[5])
        p2 = z.zb * z.lam / z.w0 * (f[3] - 2.0 * f[4] + f[5]) + 1j * self.zg_wf / z.w0 * p1
        p3 = 1j * z.w0 / z.lam * (f[2] - complex(z.rg0, z.x0) * f[5])
        ph = (p1, p2, p3)
        dot = lambda a, b: a.real * b.real + a.imag * b.imag
        a = self.zg_a
        for n, (r_, c_) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
            a[n] += dot(ph[r_], ph[c_])
        for n in range(3):
            self.zg_b[n] += dot(ph[n], y)
        self.zg_yy += dot(y, y)
        self.zg_n += 1
        if self.zg_n == z.n_win:
            self._zg_solve()
            self.zg_n = z.n_win + 1 if self.zg_state == ZG_IDENTIFIED else 0

    def _zg_solve(self):
        """The window's least squares (integer_step.zg_solve): judged, and applied when it passes."""
        z = self.zg
        a, b, yy = self.zg_a, self.zg_b, self.zg_yy
        if a[0] < z.e_min or a[3] <= 0.0 or a[5] <= 0.0 or yy <= 0.0:
            self.zg_state = ZG_UNEXCITED
            return
        # one step of elimination, then Cramer on the 2 x 2 (the integer step's order)
        l2, l3 = a[1] / a[0], a[2] / a[0]
        s22, s23, s33 = a[3] - l2 * a[1], a[4] - l2 * a[2], a[5] - l3 * a[2]
        c2, c3 = b[1] - l2 * b[0], b[2] - l3 * b[0]
        det = s22 * s33 - s23 * s23
        if det <= 1e-12 * a[3] * a[5]:
            self.zg_state = ZG_UNEXCITED
            return
        u2 = (s33 * c2 - s23 * c3) / det
        u3 = (s22 * c3 - s23 * c2) / det
        u1 = (b[0] - a[1] * u2 - a[2] * u3) / a[0]
        if yy - (u1 * b[0] + u2 * b[1] + u3 * b[2]) > z.misfit * yy:
            self.zg_state = ZG_MISFIT
            return
        if not (z.u1_lo <= u1 <= z.u1_hi and z.u2_lo <= u2 <= z.u2_hi):
            self.zg_state = ZG_OUT_OF_RANGE
            return
        self.zg_rg, self.zg_lg = u1 * z.zb, u2 * z.zb / z.w0
        self.zg_k = ((self.zg_rg - z.rg0) / z.lg0, self.zg_wf * (self.zg_lg / z.lg0 - 1.0))
        self.zg_state = ZG_IDENTIFIED

    def _slow_checks(self, v_amp: float, e: float, f_hat: float, vg_hat: float, vdc: float, i_abc, ig_dq) -> int:
        """The checks run one per sample in turn, as in C (integer_step.slow_checks)."""
        k = self.prot_k
        self.prot_k = (k + 1) % N_SLOW
        running = self.state in (State.RUN, State.STOP)
        hit = False
        if k < 8:
            if not running:
                self.prot[k] = 0
                return 0
            level, over, _, _ = self.stages[k]
            x = v_amp if k < 4 else f_hat
            hit = x > level if over else x < level
        elif k == 8:
            # the means of consecutive windows in RUN and STOP, the first one priming
            # (integer_step.slow_checks)
            if not running:
                self.prot[8] = 0
                self.rocof_n = -self.rocof_w
                self.rocof_sum = 0.0
                return 0
            self.rocof_sum += f_hat - self.cfg.grid.f_hz
            self.rocof_n += 1
            if self.rocof_n != 0 and self.rocof_n != self.rocof_w:
                return 0
            df = self.rocof_sum - self.rocof_prev
            self.rocof_prev, self.rocof_sum = self.rocof_sum, 0.0
            if self.rocof_n == 0:
                return 0
            self.rocof_n = 0
            hit = abs(df) > self.rocof_dfw
        elif k == 9:
            hit = running and abs(i_abc[0] + i_abc[1] + i_abc[2]) > self.cfg.protection.i_sum_a
        elif k == 10:
            self.kv = self.cfg.converter.vdc_v / max(vdc, self.cfg.converter.vdc_floor_v)
            return 0
        elif k == 11:
            hit = math.hypot(*ig_dq) > self.cfg.protection.ig_trip_a
        elif k == 15:
            hit = self.state in (State.SYNC, State.RUN, State.STOP) and vdc < self.cfg.protection.vdc_min_v
        elif running:
            if k == 12:
                hit = abs(e) > math.radians(self.cfg.startup.lost_lock_deg)
            elif k == 13:
                f_lo, f_hi, v_lo, v_hi = self.bounds
                hit = not (f_lo < f_hat < f_hi and v_lo < vg_hat < v_hi)
            else:
                hit = v_amp < self.cfg.protection.v_min_v
        if hit:
            self.prot[k] += 1
            if self.prot[k] >= self.slow_ticks[k]:
                return self.slow_bits[k]
        else:
            self.prot[k] = 0
        return 0

    def _state_machine(self, fault, flags, e, f_hat, vg_hat, v_amp):
        cfg = self.cfg
        st = cfg.startup
        ts = self.ts
        if self.state == State.FAULT:
            if flags & FLAG_RESET and not fault:
                self._enter(State.READY)
                self.fault = 0
                self.sync_tries = 0
                self.armed = not flags & FLAG_ENABLE    # held through the acknowledge: release it first
                self._reset_observer()
            return
        if fault:
            self.fault |= fault
            self._enter(State.FAULT)
            return
        if not flags & FLAG_ENABLE:
            # disabled: RUN ramps its references down first (STOP); the others stop at once
            if self.state == State.RUN:
                self._enter(State.STOP)
            elif self.state in (State.INIT, State.SYNC):
                self._enter(State.READY)
                self._reset_observer()
        if self.state == State.READY:
            # an enable starts once it has been seen released (integer_step.state_machine)
            if not flags & FLAG_ENABLE:
                self.armed = True
            elif self.armed:
                self.sync_tries = 0
                self._enter(State.INIT)
                self.dc = None              # the DC estimator starts again with INIT
            return
        if self.state == State.STOP and self.ramp == 0.0:
            self._enter(State.READY)
            self._reset_observer()
            return
        self.count += 1
        f_lo, f_hi, v_lo, v_hi = self.bounds
        in_bounds = f_lo < f_hat < f_hi and v_lo < vg_hat < v_hi
        if self.state == State.INIT:
            if self.count >= self.n_init:
                if cfg.startup.calibrate:
                    self.offset = [x / self.n_init for x in self.cal_sum]
                    if max(abs(x) for x in self.offset) > self.offset_window_a:
                        self.fault |= _FB["sensor_offset"]
                        self._enter(State.FAULT)
                        return
                self.sync_tries += 1
                self._enter(State.SYNC)
        elif self.state == State.SYNC:
            # locked: the mean of e over lock_hold_s within lock_tol_deg (one grid period: the
            # ripple of unbalance and harmonics averages out), |e| within lock_peak_deg all along
            if abs(e) < math.radians(st.lock_peak_deg) and in_bounds:
                self.lock_count += 1
                self.lock_sum += e
                self.uv_count = 0
            else:
                self.lock_count = self.lock_sum = 0
                # in SYNC, uv_count counts the samples with an estimate out of bounds
                self.uv_count = 0 if in_bounds else self.uv_count + 1
            n_lock = round(st.lock_hold_s / ts)
            if self.lock_count >= n_lock:
                if abs(self.lock_sum) <= math.radians(st.lock_tol_deg) * n_lock:
                    self._enter(State.RUN)
                    return
                self.lock_count = self.lock_sum = 0      # a window not locked: the next one
            if (self.count >= self.n_sync and self.lock_count == 0) or self.uv_count >= self.n_lost:
                # (the time-out spares a lock in progress: it acts at most N_LOCK samples late)
                # time-out, or estimates out of their bounds: start the observer again
                if self.sync_tries >= st.sync_tries:
                    self.fault |= FAULT_SYNC_FAILED
                    self._enter(State.FAULT)
                else:
                    self.sync_tries += 1
                    self._enter(State.SYNC)
                    self._reset_observer()
        elif v_amp < cfg.protection.v_short_v:
            # RUN and STOP: a collapse trips in the same sample (lost lock and the qualified
            # under-voltage are slow checks)
            self.fault |= FAULT_UNDERVOLTAGE
            self._enter(State.FAULT)

    def _enter(self, state: int) -> None:
        self.state = state
        self.count = 0
        self.lock_count = 0
        self.lock_sum = 0.0
        self.uv_count = 0

    def _current_pi(self, ir, i1, i2, v1, v2):
        cfg = self.cfg
        kp = cfg.current.kp_v_per_a
        kits = cfg.current.ki_v_per_as * self.ts
        e1 = ir[0] - i1
        e2 = ir[1] - i2
        xi1 = self.xi[0] + kits * e1
        xi2 = self.xi[1] + kits * e2
        wl = self.wl
        # decoupling: cancel +u1 L J i (J i = [-i2, i1]), at the nominal w

        ff1 = v1 + wl * i2
        ff2 = v2 - wl * i1
        ud = kp * e1 + xi1 + ff1
        uq = kp * e2 + xi2 + ff2
        mag = math.hypot(ud, uq)
        if self.sig is not None:
            self.sig["u"] = (ud, uq, xi1, xi2, ff1, ff2, kp * e1, kp * e2)
            self.sig["ierr"] = (e1, e2)
        if mag > self.reach:
            k = self.reach * _COS_PI_16 / limit_estimate(ud, uq)
            ud *= k
            uq *= k
            return ud, uq, True          # conditional integration: xi held
        self.xi = [xi1, xi2]
        return ud, uq, False

    def _modulate(self, ud, uq, ang):
        ua, ub = inv_park(ud, uq, ang)
        pa, pb, pc = inv_clarke(ua, ub)
        if self.cfg.converter.modulation == "minmax":
            u0 = -0.5 * (max(pa, pb, pc) + min(pa, pb, pc))
            pa += u0
            pb += u0
            pc += u0
        vdc = self.cfg.converter.vdc_v
        arr = self.arr
        out = []
        for p in (pa, pb, pc):
            c = round((0.5 + p / vdc) * arr)
            out.append(min(max(c, 0), arr))
        return tuple(out)


def _solve3_spd(R, b):
    """Solve R x = b for a symmetric positive-definite 3x3 R by LDL^T."""
    d0 = R[0][0]
    l10 = R[1][0] / d0
    l20 = R[2][0] / d0
    d1 = R[1][1] - l10 * l10 * d0
    l21 = (R[2][1] - l20 * l10 * d0) / d1
    d2 = R[2][2] - l20 * l20 * d0 - l21 * l21 * d1
    y0 = b[0]
    y1 = b[1] - l10 * y0
    y2 = b[2] - l20 * y0 - l21 * y1
    x2 = y2 / d2
    x1 = y1 / d1 - l21 * x2
    x0 = y0 / d0 - l10 * x1 - l20 * x2
    return [x0, x1, x2]
