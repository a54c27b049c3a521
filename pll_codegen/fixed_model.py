"""The integer controller: the bit-exact golden model of the generated C.

:class:`FixedParams` quantises every constant of the controller for the Q
formats of :mod:`pll_codegen.ranges`; :class:`FixedController` is the step,
operation for operation what ``templates/pllc_controller.c.jinja`` does: int32
storage; products as the rounded high word of the 32 x 32-bit product (the
M4's SMMULR, which cannot overflow) with a saturating left shift where a format
needs it; sums saturating in 32 bits (QADD/QSUB); int64 only where a value must
be exact (the least-squares solve, the PLL clamp, squared magnitudes); rounding
half up throughout. It takes raw ADC codes and returns TIM1 compare values.

Conventions: ``F_X`` is the number of fraction bits of signal group ``X``;
``mulc(x, K)`` multiplies by a quantised constant ``K``: in its "hi" form as
``shl_ssat(mulhr(x, k), m)`` (the rounded high word of the product, one SMMULR),
else as ``sat32(rshr64(x * k, n))``. The fast local helpers below are the same
functions as in :mod:`pll_codegen.fixedpoint` without its argument checks
(tested equal in ``tests/test_sil.py``).
"""
from __future__ import annotations

from dataclasses import dataclass

from . import fixedpoint as fxp
from .model import (FAULT_BREAK, FAULT_LOST_LOCK, FAULT_OVERCURRENT, FAULT_OVERVOLTAGE, FAULT_SYNC_FAILED,
                    FAULT_UNDERVOLTAGE, FLAG_BREAK, FLAG_RESET, State)
from .quantise import Const, FixedParams, Int, params_for  # noqa: F401  (re-exported)

__all__ = ["FixedOutput", "FixedController", "TELEMETRY"]

I32_MAX = (1 << 31) - 1
I32_MIN = -(1 << 31)
I64_MAX = (1 << 63) - 1
I64_MIN = -(1 << 63)
U32 = (1 << 32) - 1

#: telemetry words of the output (index, name, format)
TELEMETRY = (
    (0, "f_hat", "Hz, Q16"),
    (1, "vg_hat", "V, Q16"),
    (2, "e_phi", "rad, signed binary angle (2^32 = 2 pi)"),
    (3, "theta", "rad, binary angle of this sample's frame"),
    (4, "id_ref", "A, Q16"),
    (5, "iq_ref", "A, Q16"),
    (6, "saturated", "1 when the voltage command was limited"),
    (7, "sync_tries", "synchronisation attempts since the cold start or the last reset"),
)


# --- fast helpers: the semantics of pllc_fixed.h ----------------------------------------

def sat32(x):
    return I32_MAX if x > I32_MAX else (I32_MIN if x < I32_MIN else x)


def sat64(x):
    return I64_MAX if x > I64_MAX else (I64_MIN if x < I64_MIN else x)


def rshr(x, n):
    return x if n == 0 else (x >> n) + ((x >> (n - 1)) & 1)


def rsat(x, n):
    return sat32(rshr(x, n))


def mulq(a, b, n):
    return sat32(rshr(a * b, n))


def mulhr(a, b):
    """pllc_mulhr: the rounded high word of a * b (SMMULR)."""
    return (a * b + (1 << 31)) >> 32


def shl_ssat(x, m):
    """pllc_shl_ssat: clamp to 32 - m bits, then shift left by m."""
    if m == 0:
        return x
    lim = 1 << (31 - m)
    return (lim - 1 if x >= lim else (-lim if x < -lim else x)) << m


def sat_bits(x, n):
    lim = 1 << (n - 1)
    return lim - 1 if x >= lim else (-lim if x < -lim else x)


def conv_hi(x, fa, fb):
    """Q(fa) -> Q(fb) after a high-word product: left by shl_ssat, right by a rounding shift."""
    return shl_ssat(x, fb - fa) if fb >= fa else rshr(x, fa - fb)


def dbl(x):
    """sat32(2 x) (QADD x, x)."""
    return sat32(x + x)


def park_hi(s31, c31, nc31, al, be):
    """The paper's dq transform with Q31 sin/cos (s31, c31, nc31 = -c31): each output is the
    sum of two rounded high-word products (half the value), saturated, then doubled."""
    return (dbl(sat32(mulhr(s31, al) - mulhr(c31, be))), dbl(sat32(mulhr(nc31, al) - mulhr(s31, be))))


def mulc(x, c):
    """``x`` times the constant ``c`` (:class:`Const`), as the C's ``MULC``."""
    if c.hi:
        return shl_ssat(mulhr(x, c.k), c.m)
    return sat32(rshr(x * c.k, c.n))


def s32(x):
    """uint32 bits as int32."""
    x &= U32
    return x - (1 << 32) if x & 0x80000000 else x


def neg(x):
    return I32_MAX if x == I32_MIN else -x


def conv(x, fa, fb):
    """Q(fa) -> Q(fb), saturating."""
    return sat32(x << (fb - fa)) if fb >= fa else sat32(rshr(x, fa - fb))


_sincos = fxp._sincos
_frac = fxp._frac_q31


def atan2_bam(y, x):
    return fxp.atan2_bam32(y, x)


def hypot32(x, y):
    return fxp._isqrt64_steps(x * x + y * y)[0]


U64 = (1 << 64) - 1
HYPOT_MAX = 3037000499                          # floor(sqrt(2**63)): the largest hypot32


def sq_above(t):
    """Threshold on q = x^2 + y^2 with floor(sqrt(q)) > t  <=>  q >= sq_above(t) (SQ_ABOVE)."""
    return 0 if t < 0 else (U64 if t >= HYPOT_MAX else (t + 1) * (t + 1))


def sq_below(t):
    """Threshold on q with floor(sqrt(q)) < t  <=>  q < sq_below(t) (SQ_BELOW)."""
    return 0 if t <= 0 else t * t


def isqrt(q):
    return fxp._isqrt64_steps(q)[0]


def recip(d):
    """Reciprocal of a positive int64: ``(r, e)`` with ``1/d ~= r * 2**-e``,
    ``r`` in ``[2**30 - 8, 2**31)`` (about 30 significant bits)."""
    lz = 64 - d.bit_length()                    # clz64
    m = (d << lz) >> 32                          # [2**31, 2**32)
    r = _frac(1 << 31, m)                        # ~ 2**62 / m
    return r, 62 + 32 - lz


def mul_recip(num, r, e, sh):
    """``num * r * 2**-e * 2**sh`` rounded and saturated to int32 (``num`` int64)."""
    mag = num if num >= 0 else -num
    kn = mag.bit_length() - 31
    if kn > 0:
        num = rshr(num, kn)
    else:
        kn = 0
    tot = kn + sh - e                            # net left shift
    p = num * r                                  # |p| <= 2**62
    if tot >= 0:
        return sat32(p << tot)
    return 0 if -tot > 62 else sat32(rshr(p, -tot))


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

    def __init__(self, params: FixedParams):
        self.p = params
        self.reset()

    # the state mirrors ctrl_state_t field by field
    def reset(self) -> None:
        p = self.p
        self.theta = 0
        self.xi = [0, 0]
        self.ramp = 0
        self.state = State.INIT
        self.fault = 0
        self.count = 0
        self.lock_count = 0
        self.uv_count = 0
        self.ref = [p.k("ID_REF"), p.k("IQ_REF"), p.k("PHIREF")]
        self.off16 = [p.k("I_OFF16")] * 3
        self.dc = [0, 0, 0, 0]
        self.sync_tries = 0
        self.reset_observer()

    def reset_observer(self) -> None:
        """Observer, least squares and PLL integrator to their initial values;
        the calibration sums to zero (ctrl_reset_observer)."""
        p = self.p
        self.u1 = p.k("U1_FF")
        self.xi_pll = 0
        self.zs = [0, 0]
        self.fz_prev = [0, 0]
        self.started = 0
        self.f_y = [0, 0, 0, 0]      # y0, y1, u0, u1
        self.f_g = [0, 0, 0, 0]
        self.f_w = [0, 0, 0, 0]
        self.f_phi = [0, 0, 0, 0]
        r0 = p.k("R0")
        self.r = [r0, 0, 0, r0]      # a, b, c, d
        self.th = [p.k("TH0_W"), 0, 0]
        self.cal_sum = [0] * 3

    def set_reference(self, id_q: int, iq_q: int, phi_bam: int) -> None:
        self.ref = [id_q, iq_q, phi_bam]

    def state_tuple(self) -> tuple:
        """Every state field, flattened, in the order of ctrl_state_t."""
        return (self.theta, self.u1, self.xi_pll, *self.zs, *self.fz_prev, self.started, *self.f_y,
                *self.f_g, *self.f_w, *self.f_phi, *self.r, *self.th, *self.xi, self.ramp, self.state,
                self.fault, self.count, self.lock_count, *self.ref, *self.cal_sum, *self.off16, self.uv_count,
                *self.dc, self.sync_tries)

    def set_state_tuple(self, t) -> None:
        t = list(t)
        (self.theta, self.u1, self.xi_pll) = t[0:3]
        self.zs = t[3:5]
        self.fz_prev = t[5:7]
        self.started = t[7]
        self.f_y, self.f_g, self.f_w, self.f_phi = t[8:12], t[12:16], t[16:20], t[20:24]
        self.r = t[24:28]
        self.th = t[28:31]
        self.xi = t[31:33]
        (self.ramp, self.state, self.fault, self.count, self.lock_count) = t[33:38]
        self.ref = t[38:41]
        self.cal_sum = t[41:44]
        self.off16 = t[44:47]
        self.uv_count = t[47]
        self.dc = t[48:52]
        self.sync_tries = t[52]

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0) -> FixedOutput:
        p = self.p
        F = p.F
        K = p.consts
        fi, fv = F["i"], F["v"]

        def mc(x, name):
            return mulc(x, K[name])

        # --- offset calibration in INIT: sum the converter-current codes (no current flows) ---
        if self.state == State.INIT and p.k("CALIBRATE"):
            self.cal_sum = [(a + b) & U32 for a, b in zip(self.cal_sum, i_abc)]
        # --- scaling fused with Clarke: d = sat21((code << 4) - off16), then
        # alpha = (2 d0 - d1 - d2) gain/3, beta = (d1 - d2) gain/sqrt(3) (integer sums exact) ---
        def clarke(codes, o, kal, kbe):
            d0, d1, d2 = (sat_bits(sat32((cd << 4) - o[j]), 21) for j, cd in enumerate(codes))
            return mc((2 * d0 - d1 - d2) << 8, kal), mc((d1 - d2) << 9, kbe)
        i_al, i_be = clarke(i_abc, self.off16, "I_AL", "I_BE")
        g_al, g_be = clarke(ig_abc, (p.k("I_OFF16"),) * 3, "I_AL", "I_BE")
        v_al, v_be = clarke(v_abc, (p.k("V_OFF16"),) * 3, "V_AL", "V_BE")
        if p.k("DC_BLOCK"):
            g_al, g_be, v_al, v_be = self._dc_block(g_al, g_be, v_al, v_be)
        theta = self.theta
        self.theta_k = theta
        s, c = _sincos(theta)
        s31, c31 = dbl(s), dbl(c)                # Q31 (+1.0 saturates to INT32_MAX)
        nc31 = sat32(-c31)
        self._rot31 = (s31, c31)
        y1, y2 = park_hi(s31, c31, nc31, g_al, g_be)
        y3, y4 = park_hi(s31, c31, nc31, v_al, v_be)
        y5, y6 = park_hi(s31, c31, nc31, i_al, i_be)

        # --- protection ---
        fault = 0
        lo, hi = p.k("I_TRIP_LO"), p.k("I_TRIP_HI")
        for code in i_abc:
            if code < lo or code > hi:
                fault |= FAULT_OVERCURRENT
        if flags & FLAG_BREAK:
            fault |= FAULT_BREAK
        v_sq = y3 * y3 + y4 * y4                 # compared squared: no square root
        if v_sq >= sq_above(p.k("V_MAX")):
            fault |= FAULT_OVERVOLTAGE

        # --- observer or conventional detector (not in INIT: the offsets are being measured) ---
        if self.state == State.INIT:
            e, f_hat, vg_hat = 0, p.k("F_NOM_Q16"), 0
        elif p.k("ADAPTIVE"):
            e, f_hat, vg_hat = self._observer(s, c, (s31, c31, nc31), y1, y2, y3, y4, v_al, v_be, g_al, g_be)
        else:
            if p.k("ATAN"):
                e = fxp.bam_to_s32((-atan2_bam(y4, y3)) & U32)
            else:
                e = mc(neg(y4), "SRF_V")
            f_hat = mc(sat32(p.k("U1_FF") + self.xi_pll), "FHAT_U1")
            vg_hat = conv(sat32(isqrt(v_sq)), fv, 16)

        # --- PLL ---
        up = mc(e, "KP")
        xi_new = sat32(self.xi_pll + mc(e, "KI_TS"))
        ff = p.k("U1_FF")
        u1 = ff + up + xi_new
        u1_max = p.k("U1_MAX")
        if 0 <= u1 <= u1_max:
            self.xi_pll = xi_new
        else:
            u1 = ff + up + self.xi_pll
            u1 = 0 if u1 < 0 else (u1_max if u1 > u1_max else u1)
        self.u1 = u1
        self.theta = (theta + mc(u1, "DTH")) & U32

        # --- state machine ---
        self._state_machine(fault, flags, e, f_hat, vg_hat, v_sq)

        # --- current loop and modulation ---
        half = p.k("ARR") >> 1
        sat = 0
        if self.state == State.RUN:
            self.ramp = min(self.ramp + p.k("RAMP_STEP"), I32_MAX)
            ir1 = dbl(mulhr(self.ref[0], self.ramp))
            ir2 = dbl(mulhr(self.ref[1], self.ramp))
            ud, uq, sat = self._current_pi(ir1, ir2, y5, y6, y3, y4)
            ccr = self._modulate(ud, uq)
            enable = 1
        else:
            ir1 = ir2 = 0
            self.ramp = 0
            self.xi = [0, 0]
            ccr = (half, half, half)
            enable = 0
        tel = (f_hat, vg_hat, e, fxp.bam_to_s32(theta), conv(ir1, fi, 16), conv(ir2, fi, 16), sat, self.sync_tries)
        return FixedOutput(ccr=ccr, enable=enable, state=self.state & 0xFF, fault=self.fault & U32, telemetry=tel)

    def _dc_block(self, g_al, g_be, v_al, v_be):
        """y = sat32(x - m), m = sat32(m + hi(y DC_K)); m starts on entering INIT at
        (DC_RR - j DC_R) x (ctrl_step's dc_block)."""
        p = self.p
        if self.state == State.INIT and self.count == 0:
            r, rr = p.consts["DC_R"].k, p.consts["DC_RR"].k
            self.dc = [sat32(mulhr(g_al, rr) + mulhr(g_be, r)), sat32(mulhr(g_be, rr) - mulhr(g_al, r)),
                       sat32(mulhr(v_al, rr) + mulhr(v_be, r)), sat32(mulhr(v_be, rr) - mulhr(v_al, r))]
        k = p.consts["DC_K"].k
        m = self.dc
        out = (sat32(g_al - m[0]), sat32(g_be - m[1]), sat32(v_al - m[2]), sat32(v_be - m[3]))
        self.dc = [sat32(m[j] + mulhr(out[j], k)) for j in range(4)]
        return out

    def _observer(self, s, c, sc31, y1, y2, y3, y4, v_al, v_be, g_al, g_be):
        p = self.p
        F = p.F
        K = p.consts

        def mc(x, name):
            return mulc(x, K[name])
        # (v - rg ig)/Lg in the stationary frame
        fa = sat32(mc(v_al, "INV_LG") - mc(g_al, "RG_LG_FZ"))
        fb = sat32(mc(v_be, "INV_LG") - mc(g_be, "RG_LG_FZ"))
        if self.started:
            da = mc(sat32(fa + self.fz_prev[0]), "K_INT")
            db = mc(sat32(fb + self.fz_prev[1]), "K_INT")
            self.zs[0] = sat32(self.zs[0] + db)      # dz/dt = -J f: [f_b, -f_a]
            self.zs[1] = sat32(self.zs[1] - da)
        self.fz_prev = [fa, fb]
        s31, c31, nc31 = sc31
        z1, z2 = park_hi(s31, c31, nc31, self.zs[0], self.zs[1])
        fz, fw, fi, fg = F["z"], F["w"], F["i"], F["g"]
        # w = -z + J y12, J y12 = [-y2, y1]
        w1 = sat32(-conv(z1, fz, fw) - conv(y2, fi, fw))
        w2 = sat32(-conv(z2, fz, fw) + conv(y1, fi, fw))
        u1 = self.u1
        fu = F["u1"] + fi - 32                   # u1 y as a high-word product
        g1 = sat32(sat32(mc(y3, "INV_LG_G") - mc(y1, "RG_LG_G")) - conv_hi(mulhr(u1, y2), fu, fg))
        g2 = sat32(sat32(mc(y4, "INV_LG_G") - mc(y2, "RG_LG_G")) + conv_hi(mulhr(u1, y1), fu, fg))
        if not self.started:
            self.f_y = [y1, y2, y1, y2]
            self.f_g = [g1, g2, g1, g2]
            self.f_w = [w1, w2, w1, w2]
            self.f_phi = [c, s, c, s]
            self.started = 1
        fb_k = K["FB"].k

        def tustin(st, u0, u1_):
            # y + FB ((u - y) + (u_prev - y))
            o0 = sat32(st[0] + mulhr(sat32(sat32(u0 - st[0]) + sat32(st[2] - st[0])), fb_k))
            o1 = sat32(st[1] + mulhr(sat32(sat32(u1_ - st[1]) + sat32(st[3] - st[1])), fb_k))
            st[0], st[1], st[2], st[3] = o0, o1, u0, u1_
            return o0, o1
        fy1, fy2 = tustin(self.f_y, y1, y2)
        fg1, fg2 = tustin(self.f_g, g1, g2)
        fw1, fw2 = tustin(self.f_w, w1, w2)
        fc, fs = tustin(self.f_phi, c, s)
        fyf, fom = F["y"], F["om"]
        Y1 = sat32(mc(sat32(y1 - fy1), "LAM") - conv(fg1, fg, fyf))
        Y2 = sat32(mc(sat32(y2 - fy2), "LAM") - conv(fg2, fg, fyf))
        # Omega = -[Fw | F Phi], F Phi = [[fc, -fs], [fs, fc]]
        pc = conv(fc, 30, fom)
        ps = conv(fs, 30, fom)
        o00 = neg(conv(fw1, fw, fom))
        o10 = neg(conv(fw2, fw, fom))
        o01, o02 = neg(pc), ps
        o11, o12 = neg(ps), neg(pc)
        fr = F["r"]
        k1l, leak = K["ONE_M_FORGET"].k, p.k("LEAK_R")
        a, b, cc, d = self.r

        def hp(x1, y1_, x2, y2_):
            """sat32 of the sum of two rounded high-word products"""
            return sat32(mulhr(x1, y1_) + mulhr(x2, y2_))

        def upd(rv, prod, lk):
            # lam R + leak + gam prod, lam R = R - (1 - lam) R
            return sat32(sat32(sat32(rv - mulhr(rv, k1l)) + lk) + mc(prod, "GAM_R"))
        a = upd(a, hp(o00, o00, o10, o10), leak)
        b = upd(b, hp(o00, o01, o10, o11), 0)
        cc = upd(cc, hp(o00, o02, o10, o12), 0)
        d = upd(d, hp(o01, o01, o11, o11), leak)
        self.r = [a, b, cc, d]
        th = self.th
        fth, ferr, frhs = F["th"], F["err"], F["rhs"]
        fdot = fom + fth - 32
        dot1 = sat32(hp(o00, th[0], o01, th[1]) + mulhr(o02, th[2]))
        dot2 = sat32(hp(o10, th[0], o11, th[1]) + mulhr(o12, th[2]))
        e1 = sat32(conv(Y1, fyf, ferr) - conv_hi(dot1, fdot, ferr))
        e2 = sat32(conv(Y2, fyf, ferr) - conv_hi(dot2, fdot, ferr))
        r0 = mc(hp(o00, e1, o10, e2), "GAM_RHS")
        r1 = mc(hp(o01, e1, o11, e2), "GAM_RHS")
        r2 = mc(hp(o02, e1, o12, e2), "GAM_RHS")
        # structured solve: R = [[a, b, c], [b, d, 0], [c, 0, d]]
        sden = sat64(sat64(a * d - b * b) - cc * cc)
        if sden > 0 and d > 0:
            num0 = sat64(sat64(d * r0 - b * r1) - cc * r2)
            rs, es = recip(sden)
            # num0 Q(fr + frhs) / sden Q(2 fr) -> Q(frhs - fr); to Q(fth)
            x0 = mul_recip(num0, rs, es, fth - frhs + fr)
            rd, ed = recip(d)
            # (r1 - b x0) in Q(fr + fth), / d Q(fr) -> Q(fth)
            # (r1 - b x0) / d with the numerator in the rhs format Q(frhs), an int32
            shx = fr + fth - frhs
            n1 = sat32(r1 - mulq(b, x0, shx))
            n2 = sat32(r2 - mulq(cc, x0, shx))
            x1 = mul_recip(n1, rd, ed, fth - frhs + fr)
            x2 = mul_recip(n2, rd, ed, fth - frhs + fr)
            th[0] = sat32(th[0] + x0)
            th[1] = sat32(th[1] + x1)
            th[2] = sat32(th[2] + x2)
        # x_hat = [w | Phi] theta, Phi = [[c, -s], [s, c]]
        fx = F["x"]
        fwt, fpt = fw + fth - 32, fth - 1
        x1h = sat32(conv_hi(mulhr(w1, th[0]), fwt, fx) + conv_hi(sat32(mulhr(c31, th[1]) - mulhr(s31, th[2])), fpt, fx))
        x2h = sat32(conv_hi(mulhr(w2, th[0]), fwt, fx) + conv_hi(hp(s31, th[1], c31, th[2]), fpt, fx))
        # |x_hat| from the octant ratio of the arctangent (fixedpoint.mag32), to Q(F_x - 1)
        mag = (fxp.mag32(x2h, x1h) + 1) >> 1
        if p.k("ATAN"):
            # the reference turned by the DC-rejecting stage's phase at the estimated frequency
            ref = (self.ref[2] + p.k("DC_D0") + mc(sat32(th[0] - p.k("TH0_W")), "DC_D1")) & U32
            e = fxp.bam_diff(ref, atan2_bam(x2h, x1h))
        else:
            e = mc(rsat(p.k("SPHI") * x1h - p.k("CPHI") * x2h, 30), "SRF_X")
        f_hat = mc(th[0], "FHAT_TH")
        vg_hat = mc(mag, "VG_X")
        self._x_hat = (x1h, x2h)
        return e, f_hat, vg_hat

    def _state_machine(self, fault, flags, e, f_hat, vg_hat, v_sq):
        p = self.p
        if self.state == State.FAULT:
            if (flags & FLAG_RESET) and not fault:
                self._enter(State.INIT)
                self.fault = 0
                self.sync_tries = 0
                self.reset_observer()
            return
        if fault:
            self.fault = s32(self.fault | fault)
            self._enter(State.FAULT)
            return
        if self.count < I32_MAX:
            self.count += 1
        in_bounds = (p.k("F_LO_Q16") < f_hat < p.k("F_HI_Q16")) and (p.k("VG_LO_Q16") < vg_hat < p.k("VG_HI_Q16"))
        if self.state == State.INIT:
            if self.count >= p.k("N_INIT"):
                if p.k("CALIBRATE"):
                    n = p.k("N_INIT")
                    # (16 sum + n/2) / n with 32-bit divisions only
                    self.off16 = [min(((cs // n) << 4) + (((cs % n) << 4) + (n >> 1)) // n, I32_MAX)
                                  for cs in self.cal_sum]
                self.sync_tries = min(self.sync_tries + 1, I32_MAX)
                self._enter(State.SYNC)
        elif self.state == State.SYNC:
            tol = p.k("LOCK_TOL")
            if -tol < e < tol and in_bounds:
                if self.lock_count < I32_MAX:
                    self.lock_count += 1
                self.uv_count = 0
            else:
                self.lock_count = 0
                # in SYNC, uv_count counts the samples with an estimate out of bounds
                if in_bounds:
                    self.uv_count = 0
                elif self.uv_count < I32_MAX:
                    self.uv_count += 1
            if self.lock_count >= p.k("N_LOCK"):
                self._enter(State.RUN)
            elif (self.count >= p.k("N_SYNC") and self.lock_count == 0) or self.uv_count >= p.k("N_LOST"):
                # time-out, or estimates out of their bounds: start the observer again
                if self.sync_tries >= p.k("SYNC_TRIES"):
                    self.fault = s32(self.fault | FAULT_SYNC_FAILED)
                    self._enter(State.FAULT)
                else:
                    self.sync_tries += 1
                    self._enter(State.SYNC)
                    self.reset_observer()
        elif self.state == State.RUN:
            tol = p.k("LOST_TOL")
            if e > tol or e < -tol or not in_bounds:
                if self.lock_count < I32_MAX:
                    self.lock_count += 1          # in RUN: samples out of lock
            else:
                self.lock_count = 0
            if v_sq < sq_below(p.k("V_MIN")):
                if self.uv_count < I32_MAX:
                    self.uv_count += 1
            else:
                self.uv_count = 0
            if self.uv_count >= p.k("N_UV") or v_sq < sq_below(p.k("V_SHORT")):
                self.fault = s32(self.fault | FAULT_UNDERVOLTAGE)
                self._enter(State.FAULT)
            elif self.lock_count >= p.k("N_LOST"):
                self.fault = s32(self.fault | FAULT_LOST_LOCK)
                self._enter(State.FAULT)

    def _enter(self, state):
        self.state = state
        self.count = 0
        self.lock_count = 0
        self.uv_count = 0

    def _current_pi(self, ir1, ir2, i1, i2, v1, v2):
        p = self.p
        K = p.consts

        def mc(x, name):
            return mulc(x, K[name])
        e1 = sat32(ir1 - i1)
        e2 = sat32(ir2 - i2)
        xi1 = sat32(self.xi[0] + mc(e1, "KI_TS_I"))
        xi2 = sat32(self.xi[1] + mc(e2, "KI_TS_I"))
        vv1 = conv(v1, p.F["v"], p.F["u"])
        vv2 = conv(v2, p.F["v"], p.F["u"])
        ud = sat32(sat32(sat32(mc(e1, "KP_I") + xi1) + vv1) + mc(i2, "WL"))      # QADD chain
        uq = sat32(sat32(sat32(mc(e2, "KP_I") + xi2) + vv2) - mc(i1, "WL"))
        msq = ud * ud + uq * uq
        reach = p.k("REACH")
        if msq >= sq_above(reach):
            # |u| from the octant-ratio magnitude (fixedpoint.mag32), at least REACH
            k = _frac(reach, max(fxp.mag32(uq, ud), reach))
            return dbl(mulhr(ud, k)), dbl(mulhr(uq, k)), 1          # k in Q31
        self.xi = [xi1, xi2]
        return ud, uq, 0

    def _modulate(self, ud, uq):
        p = self.p
        # the output angle theta + ADV: the sample's Q31 sin/cos rotated by the constant advance
        s31, c31 = self._rot31
        ca, sa = p.k("ADV_C31"), p.k("ADV_S31")
        s31a = dbl(sat32(mulhr(s31, ca) + mulhr(c31, sa)))
        c31a = dbl(sat32(mulhr(c31, ca) - mulhr(s31, sa)))
        al, be = park_hi(s31a, c31a, sat32(-c31a), ud, uq)   # the same rotation as the dq transform
        h = sat32(be - mulhr(be, p.consts["C_1M_SQRT3_2"].k))    # sqrt(3)/2 be
        ha = rshr(al, 1)
        pa, pb, pc = al, sat32(-ha + h), sat32(-ha - h)
        if p.k("MINMAX"):
            mx = max(pa, pb, pc)
            mn = min(pa, pb, pc)
            u0 = -rshr(mx + mn, 1)
            pa, pb, pc = sat32(pa + u0), sat32(pb + u0), sat32(pc + u0)
        arr = p.k("ARR")
        half = arr >> 1
        k = p.consts["CCR_V"]
        out = []
        for x in (pa, pb, pc):
            v = half + mulc(x, k)
            out.append(0 if v < 0 else (arr if v > arr else v))
        return tuple(out)
