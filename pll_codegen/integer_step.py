# The integer control step, written once.
#
# This file is the controller's integer computation: the GPEBO observer, the least
# squares, the PLL, the state machine, the dq current loop and the modulator, in the
# runtime's primitives (pllc_fixed.h: rounded high-word products, saturating sums,
# rounding shifts, table lookups). It is not imported: pll_codegen.cprinter reads it,
# and from the one text
#   * runs it as the golden model (pll_codegen.fixed_model), on the primitives' Python
#     mirrors (pll_codegen.fixedpoint: checked, or their fast twins), and
#   * prints it as C (the body of pllc_controller.c).
# The language is a small subset of Python; its rules (docs/integer-step.md) in short:
#   * every value is an integer of a C type: i32, u32, i64, u64, u16, u8, bam (uint32
#     binary angle), unsigned; a local takes the type of its first value (a primitive's
#     result, a typed name) or an annotation (`x: i64 = ...`; `x: i32` alone declares
#     it, for a value set in both branches of an if); `x: cint = ...` is a compile-time
#     integer (a format's arithmetic), written out where it is used;
#   * arithmetic that may overflow goes through a primitive; the plain operators
#     (+ - * << >> & |) are for sums and products that are exact in the operands' C type
#     (a comment says why), and i64(x), u32(x) ... are C casts (u32 wraps, as in C);
#   * P.NAME is the constant PLLC_NAME of pllc_params.h; mulc(x, P.NAME) the product by
#     a quantised constant (PLLC_MULC); STATE_x, FAULT_x, IN_x, TEL_x are CTRL_* codes;
#   * `if P.FLAG:` on a configuration switch, and @when("FLAG") on a function, are
#     compiled conditionally (#if) in C;
#   * a function that returns a tuple writes its results through pointers in C;
#   * s (the state), inp and out (the input and output structs) are passed by pointer,
#     Rot31 by value; arrays are C arrays (Python lists).
# Formats: Q(F) means int32 = value * 2^F (P.F_X, chosen by the range analysis).
from __future__ import annotations

try:
    P  # noqa: B018,F821  (given by pll_codegen.cprinter.load_step)
except NameError:
    raise ImportError("pll_codegen.integer_step is not imported: pll_codegen.cprinter runs it "
                      "(load_step) and prints it as C (print_c)") from None


# the constants the step relies on (checked here in Python, at compile time in C)
static_assert(P.I_TRIP_LO >= 0 and P.I_TRIP_LO <= P.I_TRIP_HI and P.OFF_WIN16 > 0,
              "the trip windows are not empty (one unsigned comparison each)")
static_assert(P.N_SLOW == 16, "one slow check per sample (16: a mask): ctrl_state_t.prot has 16 counters")
static_assert(not P.ADAPTIVE or (P.F_G - (P.F_U1 + P.F_I - 32) <= 30 and P.F_ERR - (P.F_OM + P.F_TH - 32) <= 30
                                 and P.F_X - (P.F_W + P.F_TH - 32) <= 30 and P.F_X - (P.F_TH - 1) <= 30),
              "the observer's left shifts after high-word products are within PLLC_SHL_SSAT's 30")
static_assert(not P.ZG or P.ADAPTIVE, "the grid-impedance identification corrects the adaptive observer's estimate")
static_assert(not (P.DDSRF and P.DSOGI) and not ((P.ADAPTIVE or P.ATAN) and (P.DDSRF or P.DSOGI)),
              "one detector input: the DDSRF's or the DSOGI's positive sequence, into the SRF detector of a "
              "PLL on the PCC voltage")


class Rot31(NamedTuple):
    """sin/cos of one angle in Q31 (+1.0 saturates to INT32_MAX) and -cos."""
    s: i32
    c: i32
    nc: i32


@inline
def rot31(s30: i32, c30: i32) -> Rot31:
    c31 = dbl(c30)
    return Rot31(dbl(s30), c31, neg_sat32(c31))


@inline
def park(r: Rot31, al: i32, be: i32) -> tuple[i32, i32]:
    """The paper's dq transform T(theta - pi/2) on (alpha, beta): d = s al - c be,
    q = -c al - s be, each the saturated sum of two high-word products with the Q31
    sin/cos (half the value), doubled."""
    return dbl(hm(r.s, al, r.c, be)), dbl(hm(r.nc, al, r.s, be))


@inline
def clarke_codes(codes: ConstArr[u16, 3], off: ConstArr[i32, 3], kal: Const, kbe: Const) -> tuple[i32, i32]:
    """ADC codes to (alpha, beta), the sensor scaling fused with the amplitude-invariant
    Clarke transform: d = sat21(16 code - off16) (Q4 LSB; an off16 outside the 20 bits of
    any zero code clamps here), alpha = (2 d0 - d1 - d2) gain/3, beta = (d1 - d2) gain/sqrt(3).
    The integer sums are exact: |2 d0 - d1 - d2| 256 <= 2^30 and |d1 - d2| 512 <= 2^30."""
    d0 = sat_bits(sub_sat32(i32(codes[0]) * 16, off[0]), 21)
    d1 = sat_bits(sub_sat32(i32(codes[1]) * 16, off[1]), 21)
    d2 = sat_bits(sub_sat32(i32(codes[2]) * 16, off[2]), 21)
    return mulc((2 * d0 - d1 - d2) * 256, kal), mulc((d1 - d2) * 512, kbe)


@inline
def delta_c(code: u16, off: i32) -> i32:
    """16 code - off (saturated: exact for any zero code x 16 the step itself makes, which
    lie in [0, 65535])."""
    return sub_sat32(i32(code) * 16, off)


@inline
def tustin1(y: i32, u: i32, up: i32) -> i32:
    """One step of lambda/(p + lambda) by Tustin: y+ = FA y + FB (u + u_prev) with
    FA = 1 - 2 FB, as y + FB ((u - y) + (u_prev - y)), FB in Q32 (one SMMULR)."""
    return add_sat32(y, mulhr(add_sat32(sub_sat32(u, y), sub_sat32(up, y)), P.K_FB))


@inline
def tustin(st: Arr[i32, 4], u0: i32, u1: i32):
    """The filter on a pair: st = {y0, y1, u0, u1}."""
    o0 = tustin1(st[0], u0, st[2])
    o1 = tustin1(st[1], u1, st[3])
    st[0] = o0
    st[1] = o1
    st[2] = u0
    st[3] = u1


@inline
def r_update(r: i32, prod: i32, leak: i32) -> i32:
    """R+ = lam R + leak + gam prod, lam R = R - (1 - lam) R; prod in Q(F_OO)."""
    t = add_sat32(sub_sat32(r, mulhr(r, P.K_ONE_M_FORGET)), leak)
    return add_sat32(t, mulc(prod, P.GAM_R))


@public
def ctrl_set_reference(s: State, id_ref: i32, iq_ref: i32, phi_ref: u32):
    s.ref_id = id_ref
    s.ref_iq = iq_ref
    s.ref_phi = phi_ref


@when("DC_BLOCK")
@inline
def dc_start(s: State, x: ConstArr[i32, 4]):
    """The DC-rejecting stage's start on the first sample of INIT: m = (DC_RR - j DC_R) x,
    the filter's steady state for a sinusoid."""
    s.dc[0] = hp(x[0], P.K_DC_RR, x[1], P.K_DC_R)
    s.dc[1] = hm(x[1], P.K_DC_RR, x[0], P.K_DC_R)
    s.dc[2] = hp(x[2], P.K_DC_RR, x[3], P.K_DC_R)
    s.dc[3] = hm(x[3], P.K_DC_RR, x[2], P.K_DC_R)


@when("DC_BLOCK")
@inline
def dc_block(s: State, x: Arr[i32, 4]):
    """The DC-rejecting stage on ig and v (alpha, beta): y = sat32(x - m),
    m = sat32(m + hi(y DC_K)) (m starts at dc_start). |m| stays within the inputs' own
    bound (a low-pass of them), so its sums never saturate; x - m may exceed the format
    only for m and x of opposite extremes."""
    for k in range(4):
        x[k] = sub_sat32(x[k], s.dc[k])
        s.dc[k] = add_sat32(s.dc[k], mulhr(x[k], P.K_DC_K))


@when("ADAPTIVE")
def observer(st: State, s: i32, c: i32, rot: Rot31, y: ConstArr[i32, 4], v_al: i32, v_be: i32,
             g_al: i32, g_be: i32) -> tuple[i32, i32, i32]:
    """GPEBO dynamic extension, F(p) filters, least squares, x_hat: (e_phi [binary angle],
    f_hat [Hz Q16], vg_hat [V Q16])."""
    # formats of high-word products: u1 y, Omega theta_hat, w theta_hat[0], Phi theta_hat[1:]
    # (Q31 Phi); the left shifts after them are within PLLC_SHL_SSAT's 30 (static_assert above)
    fu: cint = P.F_U1 + P.F_I - 32
    fdot: cint = P.F_OM + P.F_TH - 32
    fwt: cint = P.F_W + P.F_TH - 32
    fpt: cint = P.F_TH - 1
    # (v - rg ig)/Lg, stationary frame
    fa = sub_sat32(mulc(v_al, P.INV_LG), mulc(g_al, P.RG_LG_FZ))
    fb = sub_sat32(mulc(v_be, P.INV_LG), mulc(g_be, P.RG_LG_FZ))
    if st.started:
        da = mulc(add_sat32(fa, st.fz_prev[0]), P.K_INT)
        db = mulc(add_sat32(fb, st.fz_prev[1]), P.K_INT)
        st.zs[0] = add_sat32(st.zs[0], db)          # dz/dt = -J f = [f_b, -f_a]
        st.zs[1] = sub_sat32(st.zs[1], da)
    st.fz_prev[0] = fa
    st.fz_prev[1] = fb
    z1, z2 = park(rot, st.zs[0], st.zs[1])
    # w = -z + J y12, J y12 = [-y2, y1]
    w1 = sat32(-i64(conv_q(z1, P.F_Z, P.F_W)) - conv_q(y[1], P.F_I, P.F_W))
    w2 = sub_sat32(conv_q(y[0], P.F_I, P.F_W), conv_q(z2, P.F_Z, P.F_W))
    # g = (u1 J - rg/Lg) y12 + y34/Lg
    g1 = sub_sat32(sub_sat32(mulc(y[2], P.INV_LG_G), mulc(y[0], P.RG_LG_G)),
                   conv_hi(mulhr(st.in_u1, y[1]), fu, P.F_G))
    g2 = add_sat32(sub_sat32(mulc(y[3], P.INV_LG_G), mulc(y[1], P.RG_LG_G)),
                   conv_hi(mulhr(st.in_u1, y[0]), fu, P.F_G))
    if not st.started:
        # the filters start at their inputs' first values (steady state)
        st.f_y[0] = st.f_y[2] = y[0]
        st.f_y[1] = st.f_y[3] = y[1]
        st.f_g[0] = st.f_g[2] = g1
        st.f_g[1] = st.f_g[3] = g2
        st.f_w[0] = st.f_w[2] = w1
        st.f_w[1] = st.f_w[3] = w2
        st.f_phi[0] = st.f_phi[2] = c
        st.f_phi[1] = st.f_phi[3] = s
        st.started = 1
    tustin(st.f_y, y[0], y[1])
    tustin(st.f_g, g1, g2)
    tustin(st.f_w, w1, w2)
    tustin(st.f_phi, c, s)
    # Y = lambda (y12 - F[y12]) - F[g]
    Y1 = sub_sat32(mulc(sub_sat32(y[0], st.f_y[0]), P.LAM), conv_q(st.f_g[0], P.F_G, P.F_Y))
    Y2 = sub_sat32(mulc(sub_sat32(y[1], st.f_y[1]), P.LAM), conv_q(st.f_g[1], P.F_G, P.F_Y))
    # Omega = -[F w | F Phi], F Phi = [[fc, -fs], [fs, fc]]
    pc = conv_q(st.f_phi[0], 30, P.F_OM)
    ps = conv_q(st.f_phi[1], 30, P.F_OM)
    o00 = neg_sat32(conv_q(st.f_w[0], P.F_W, P.F_OM))
    o10 = neg_sat32(conv_q(st.f_w[1], P.F_W, P.F_OM))
    o01 = neg_sat32(pc)
    o02 = ps
    o11 = neg_sat32(ps)
    o12 = neg_sat32(pc)
    # information matrix R = [[a, b, c], [b, d, 0], [c, 0, d]] (the Phi columns are
    # orthogonal); the products are sums of high-word products, in Q(F_OO) = Q(2 F_OM - 32)
    r = st.r
    r[0] = r_update(r[0], hp(o00, o00, o10, o10), P.LEAK_R)
    r[1] = r_update(r[1], hp(o00, o01, o10, o11), 0)
    r[2] = r_update(r[2], hp(o00, o02, o10, o12), 0)
    r[3] = r_update(r[3], hp(o01, o01, o11, o11), P.LEAK_R)
    th = st.th
    # err = Y - Omega theta_hat, Omega theta_hat in Q(F_OM + F_TH - 32)
    dot1 = add_sat32(hp(o00, th[0], o01, th[1]), mulhr(o02, th[2]))
    dot2 = add_sat32(hp(o10, th[0], o11, th[1]), mulhr(o12, th[2]))
    e1 = sub_sat32(conv_q(Y1, P.F_Y, P.F_ERR), conv_hi(dot1, fdot, P.F_ERR))
    e2 = sub_sat32(conv_q(Y2, P.F_Y, P.F_ERR), conv_hi(dot2, fdot, P.F_ERR))
    # rhs = gam Omega^T err, Omega^T err in Q(F_OE) = Q(F_OM + F_ERR - 32)
    r0 = mulc(hp(o00, e1, o10, e2), P.GAM_RHS)
    r1 = mulc(hp(o01, e1, o11, e2), P.GAM_RHS)
    r2 = mulc(hp(o02, e1, o12, e2), P.GAM_RHS)
    # structured solve R dth = rhs:
    #   dth0 = (d r0 - b r1 - c r2) / (a d - b^2 - c^2), dth1,2 = (r1,2 - b,c dth0) / d
    # sden = a d - b^2 - c^2 (int64): the first difference of two int32 products cannot
    # overflow (it lies in [-(2^62 - 2^31) - 2^62, 2^62]); it is used only when positive,
    # and then t - c^2 with t in (0, 2^62] and c^2 in [0, 2^62] cannot overflow either
    t_ad = i64(r[0]) * r[3] - i64(r[1]) * r[1]
    sden: i64 = t_ad - i64(r[2]) * r[2] if t_ad > 0 else 0
    if sden > 0 and r[3] > 0:
        # d r0 - b r1: each product in [-(2^62 - 2^31), 2^62], so the difference is
        # within +-(2^63 - 2^31): no overflow
        num0 = add_sat64(i64(r[3]) * r0 - i64(r[1]) * r1, -(i64(r[2]) * r2))
        rs, es = recip(sden)
        x0 = mul_recip(num0, rs, es, P.F_TH - P.F_RHS + P.F_R)
        rd, ed = recip(i64(r[3]))
        # (r1 - b x0) / d with the numerator in the rhs format (an int32: no normalisation)
        n1 = sub_sat32(r1, mul_q(r[1], x0, P.F_R + P.F_TH - P.F_RHS))
        n2 = sub_sat32(r2, mul_q(r[2], x0, P.F_R + P.F_TH - P.F_RHS))
        x1 = mul_recip32(n1, rd, ed, P.F_TH - P.F_RHS + P.F_R)
        x2 = mul_recip32(n2, rd, ed, P.F_TH - P.F_RHS + P.F_R)
        th[0] = add_sat32(th[0], x0)
        th[1] = add_sat32(th[1], x1)
        th[2] = add_sat32(th[2], x2)
    # x_hat = [w | Phi] theta_hat, Phi = [[c, -s], [s, c]] (Q31 sin/cos)
    x1h = add_sat32(conv_hi(mulhr(w1, th[0]), fwt, P.F_X), conv_hi(hm(rot.c, th[1], rot.s, th[2]), fpt, P.F_X))
    x2h = add_sat32(conv_hi(mulhr(w2, th[0]), fwt, P.F_X), conv_hi(hp(rot.s, th[1], rot.c, th[2]), fpt, P.F_X))
    if P.ZG:
        # the identified impedance's difference dZ from the configured one, taken out of the
        # estimate: x_hat - (drg/Lg) ig - (w dLg/Lg) (-J ig), ig = y12 in the frame
        fk: cint = P.F_ZK + P.F_I - 32
        x1h = sub_sat32(x1h, conv_hi(hp(st.zg_k[0], y[0], st.zg_k[1], y[1]), fk, P.F_X))
        x2h = sub_sat32(x2h, conv_hi(hm(st.zg_k[0], y[1], st.zg_k[1], y[0]), fk, P.F_X))
    # |x_hat| from the octant ratio of the arctangent (a table, not a 64-bit square root),
    # halved to Q(F_X - 1) so that it is an int32
    e: i32
    m: u32
    # the reference turned by the phase of the input stages (the DC-rejecting stage, the
    # positive-sequence filter) at the estimated frequency
    dw = sub_sat32(th[0], P.TH0_W)
    ref = u32(st.in_ref + u32(P.DC_D0) + u32(mulc(dw, P.DC_D1)))
    if P.ATAN:
        ang, m = atan2_mag_bam32(x2h, x1h)
        e = bam_diff(ref, ang)
    else:
        sr, cr = sincos_q30(ref)
        e = mulc(rshr_sat32(i64(sr) * x1h - i64(cr) * x2h, 30), P.SRF_X)
        m = mag32(x2h, x1h)
    mag = i32((m + 1) >> 1)                          # m <= 2^31 sqrt(2) + 1/2
    w_hat: i32
    if P.PSC:
        # the filter's group delay, added back on a ramp: tau (th0 - lp(th0)) / FLP_S, the
        # slope limited to the grid code's ROCOF; and
        # its gain off w0, 1/|H| = 1 + c1 dw + c2 dw^2 (a Q31 fraction, |.| < 1/2 in the envelope)
        st.th0_lp = add_sat32(st.th0_lp, mulhr(sub_sat32(th[0], st.th0_lp), P.K_FLP))
        sl = sub_sat32(th[0], st.th0_lp)
        sl = P.FLP_MAX if sl > P.FLP_MAX else (-P.FLP_MAX if sl < -P.FLP_MAX else sl)   # the ROCOF limit's
        w_hat = add_sat32(th[0], mulc(sl, P.PSC_TAU))
        gk = add_sat32(mulc(dw, P.PSC_C1), mulc(mulhr(dw, dw), P.PSC_C2))
        mag = add_sat32(mag, dbl(mulhr(mag, gk)))
    else:
        w_hat = th[0]
    return e, mulc(w_hat, P.FHAT_TH), mulc(mag, P.VG_X)


@when("PSC")
@inline
def psc_start(f: Arr[i32, 8], k: int, xr: i32, xi: i32):
    """The filter's steady state for x at w0: y_prev = x_prev = w x (w = e^(-j w0 Ts_obs), Q31)."""
    ar = dbl(hm(P.PSC_WR, xr, P.PSC_WI, xi))
    ai = dbl(hp(P.PSC_WR, xi, P.PSC_WI, xr))
    f[k] = ar
    f[k + 1] = ai
    f[k + 2] = ar
    f[k + 3] = ai


@when("PSC")
@inline
def psc_step(f: Arr[i32, 8], k: int, xr: i32, xi: i32) -> tuple[i32, i32]:
    """One step of y+ = y + (p - 1) y + g (x - w x_prev) on the complex x = xr + j xi, the
    coefficients in Q31 (each part below 1: quantise refuses one that is not), each complex
    product as two sums of high-word products, doubled; f[k..k+3] = y (re, im), x_prev (re, im)."""
    dr = sub_sat32(xr, dbl(hm(P.PSC_WR, f[k + 2], P.PSC_WI, f[k + 3])))
    di = sub_sat32(xi, dbl(hp(P.PSC_WR, f[k + 3], P.PSC_WI, f[k + 2])))
    yr = add_sat32(add_sat32(f[k], dbl(hm(P.PSC_QR, f[k], P.PSC_QI, f[k + 1]))), dbl(hm(P.PSC_GR, dr, P.PSC_GI, di)))
    yi = add_sat32(add_sat32(f[k + 1], dbl(hp(P.PSC_QR, f[k + 1], P.PSC_QI, f[k]))),
                   dbl(hp(P.PSC_GR, di, P.PSC_GI, dr)))
    f[k] = yr
    f[k + 1] = yi
    f[k + 2] = xr
    f[k + 3] = xi
    return yr, yi


@when("ZG")
@inline
def zg_cascade(f: Arr[i32, 6], k: int, x: i32):
    """Three first-order lags in cascade on one channel, f[k], f[k + 2], f[k + 4]:
    f+ = f + K (u - f), K = 1 - exp(-lambda_z Ts_obs) (Q32)."""
    f[k] = add_sat32(f[k], mulhr(sub_sat32(x, f[k]), P.K_ZG_K))
    f[k + 2] = add_sat32(f[k + 2], mulhr(sub_sat32(f[k], f[k + 2]), P.K_ZG_K))
    f[k + 4] = add_sat32(f[k + 4], mulhr(sub_sat32(f[k + 2], f[k + 4]), P.K_ZG_K))


@when("ZG")
@inline
def zg_scaled(x: i64, n: i32) -> i32:
    """x 2^-n (n may be negative: a left shift, exact for the normalised values it gets)."""
    out: i32
    if n > 0:
        out = rshr_sat32(x, n)
    else:
        out = sat32(x * (i64(1) << (0 - n)))     # |x| < 2^(31 + n) by the normalisation: exact
    return out


@when("ZG")
@inline
def zg_exponent(a: i64) -> i32:
    """k with a 2^-2k in [2^28, 2^30) for a positive int64 a."""
    nbits = i32(64 - clz64(u64(a)))
    return (nbits - 29) >> 1


@when("ZG")
def zg_solve(s: State):
    """The end of the window: the least squares A u = b (3 x 3, symmetric) solved once, after a
    diagonal scaling by powers of two (the scaled matrix has its diagonal in [2^28, 2^30)),
    by one step of elimination and a 2 x 2 Cramer; the fit judged (excitation, misfit,
    range), and when it passes, the correction and the estimates set."""
    a = s.zg_a                      # A11 A12 A13 A22 A23 A33, sums of products >> ZG_SA
    b = s.zg_b
    if a[0] < (i64(P.ZG_EMIN) << P.ZG_EMIN_SH) or a[3] <= 0 or a[5] <= 0 or s.zg_yy <= 0:
        s.zg_state = ZG_UNEXCITED
        return
    k1 = zg_exponent(a[0])
    k2 = zg_exponent(a[3])
    k3 = zg_exponent(a[5])
    ky = zg_exponent(s.zg_yy)
    p = zg_scaled(a[0], k1 + k1)
    a12 = zg_scaled(a[1], k1 + k2)
    a13 = zg_scaled(a[2], k1 + k3)
    a22 = zg_scaled(a[3], k2 + k2)
    a23 = zg_scaled(a[4], k2 + k3)
    a33 = zg_scaled(a[5], k3 + k3)
    b1 = zg_scaled(b[0], k1 + ky)
    b2 = zg_scaled(b[1], k2 + ky)
    b3 = zg_scaled(b[2], k3 + ky)
    yy = zg_scaled(s.zg_yy, ky + ky)
    # eliminate u1: l = a1j / p (Q29: |a1j| / p <= sqrt(a_jj / p) < 2)
    rp, ep = recip(i64(p))
    l2 = mul_recip32(a12, rp, ep, 29)
    l3 = mul_recip32(a13, rp, ep, 29)
    s22 = sub_sat32(a22, mul_q(l2, a12, 29))
    s23 = sub_sat32(a23, mul_q(l2, a13, 29))
    s33 = sub_sat32(a33, mul_q(l3, a13, 29))
    c2 = sub_sat32(b2, mul_q(l2, b1, 29))
    c3 = sub_sat32(b3, mul_q(l3, b1, 29))
    # the 2 x 2 by Cramer: each product of two int32 below 2^62, each difference below 2^63
    det = i64(s22) * s33 - i64(s23) * s23
    if det <= 0:
        s.zg_state = ZG_UNEXCITED
        return
    rd, ed = recip(det)
    u2 = mul_recip(i64(s33) * c2 - i64(s23) * c3, rd, ed, 28)       # Q28
    u3 = mul_recip(i64(s22) * c3 - i64(s23) * c2, rd, ed, 28)
    # u1 = (b1 - a12 u2 - a13 u3) / p: the products below 2^61 each
    n1 = i64(b1) - rshr64(i64(a12) * u2 + i64(a13) * u3, 28)
    u1 = mul_recip(n1, rp, ep, 28)
    # misfit: (yy - u . b) / yy, in Q28 (u Q28 below 2^31, b below 2^30: the sum below 2^63)
    res = (i64(yy) << 28) - (i64(u1) * b1 + i64(u2) * b2 + i64(u3) * b3)
    if res > i64(yy) * P.ZG_MISFIT:
        s.zg_state = ZG_MISFIT
        return
    # back to the unknowns rg / Zb and w0 Lg / Zb, Q28
    r28 = zg_scaled(i64(u1), k1 - ky)
    l28 = zg_scaled(i64(u2), k2 - ky)
    if r28 < P.ZG_R_LO or r28 > P.ZG_R_HI or l28 < P.ZG_L_LO or l28 > P.ZG_L_HI:
        s.zg_state = ZG_OUT_OF_RANGE
        return
    # kr = (rg - rg0) / Lg0, kx = w_f (Lg - Lg0) / Lg0, both Q(F_ZK)
    s.zg_k[0] = sub_sat32(mulc(r28, P.ZG_KR1), P.ZG_KR0)
    s.zg_k[1] = mul_q(s.zg_wf, sub_sat32(mulc(l28, P.ZG_KX1), 1 << 28), P.F_TH + 28 - P.F_ZK)
    s.zg_rg = mulc(r28, P.ZG_RG)
    s.zg_lg = mulc(l28, P.ZG_LG)
    s.zg_state = ZG_IDENTIFIED


@when("ZG")
def zg_step(s: State, vg: ConstArr[i32, 4]):
    """The grid impedance identified in windows of ZG_N observer runs in RUN, from the first
    (the entry into RUN, the current's ramp) until one fits: v - vg = rg ig + Lg dig/dt in a
    frame turning at w_f (theta_hat[0] low-passed: fast outside RUN, slowly in it), where vg is
    a constant that turns at the frame's error dw; the three regressors through a band-pass
    (three lags in cascade at lambda_z) that removes vg's constant; the sums of their
    products; at a window's end zg_solve."""
    dwf = sub_sat32(s.th[0], s.zg_wf)
    if s.in_run != 0:
        dwf = mulhr(dwf, P.K_ZG_KF_RUN)
    else:
        dwf = mulhr(dwf, P.K_ZG_KF)
    s.zg_wf = add_sat32(s.zg_wf, dwf)
    s.zg_th = bam_add(s.zg_th, mulc(s.zg_wf, P.ZG_DTH))
    if s.in_run == 0 or s.zg_n > P.ZG_N:
        return
    sn, cs = sincos_q30(s.zg_th)
    r = rot31(sn, cs)
    # e^(-j theta_f) x (not the paper's dq transform, which mirrors: the model's j w keeps its sign)
    vr = dbl(hp(r.c, vg[0], r.s, vg[1]))
    vi = dbl(hm(r.c, vg[1], r.s, vg[0]))
    ir = dbl(hp(r.c, vg[2], r.s, vg[3]))
    ii = dbl(hm(r.c, vg[3], r.s, vg[2]))
    fv = s.zg_fv
    fi = s.zg_fi
    if s.zg_n < 0:
        # the entry into RUN: the filters start at their inputs (steady state)
        for k in range(3):
            fv[2 * k] = vr
            fv[2 * k + 1] = vi
            fi[2 * k] = ir
            fi[2 * k + 1] = ii
        s.zg_n = 0
    if s.zg_n == 0:
        # a window starts: the sums at zero (stores, not a loop: GCC makes a loop of them a
        # memset, whose trip count the static bound cannot see)
        za = s.zg_a
        za[0] = 0
        za[1] = 0
        za[2] = 0
        za[3] = 0
        za[4] = 0
        za[5] = 0
        zb = s.zg_b
        zb[0] = 0
        zb[1] = 0
        zb[2] = 0
        s.zg_yy = 0
        if s.zg_state == ZG_CONFIGURED:
            s.zg_state = ZG_IDENTIFYING     # later windows keep the last outcome's name
    zg_cascade(fv, 0, vr)
    zg_cascade(fv, 1, vi)
    zg_cascade(fi, 0, ir)
    zg_cascade(fi, 1, ii)
    # y = p G[v] / lambda_z, phi1 = Zb p G[i] / lambda_z, phi2 = (Zb / w0) (p^2 G[i] + j w_f p G[i]) / lambda_z,
    # phi3 = (w0 / lambda_z) j (G[v] - Z0 G[i]); in Q(F_ZG), each below 2^30 (sat_bits 31)
    pr_r = sub_sat32(fi[2], fi[4])
    pr_i = sub_sat32(fi[3], fi[5])
    y_r = sat_bits(mulc(sub_sat32(fv[2], fv[4]), P.ZG_YV), 31)
    y_i = sat_bits(mulc(sub_sat32(fv[3], fv[5]), P.ZG_YV), 31)
    p1r = sat_bits(mulc(pr_r, P.ZG_ZB), 31)
    p1i = sat_bits(mulc(pr_i, P.ZG_ZB), 31)
    wr = mulc(s.zg_wf, P.ZG_INV_W0)                 # w_f / w0, Q30
    dd_r = sub_sat32(add_sat32(fi[0], fi[4]), dbl(fi[2]))
    dd_i = sub_sat32(add_sat32(fi[1], fi[5]), dbl(fi[3]))
    p2r = sat_bits(sub_sat32(mulc(dd_r, P.ZG_ZBL), conv_hi(mulhr(p1i, wr), P.F_ZG - 2, P.F_ZG)), 31)
    p2i = sat_bits(add_sat32(mulc(dd_i, P.ZG_ZBL), conv_hi(mulhr(p1r, wr), P.F_ZG - 2, P.F_ZG)), 31)
    er = sub_sat32(fv[4], sub_sat32(mulc(fi[4], P.ZG_RG0), mulc(fi[5], P.ZG_XG0)))
    ei = sub_sat32(fv[5], add_sat32(mulc(fi[5], P.ZG_RG0), mulc(fi[4], P.ZG_XG0)))
    p3r = sat_bits(neg_sat32(mulc(ei, P.ZG_W3)), 31)
    p3i = sat_bits(mulc(er, P.ZG_W3), 31)
    # the sums: each pair of products below 2^61, shifted by ZG_SA so that ZG_N of them stay in int64
    a = s.zg_a
    a[0] = add_sat64(a[0], rshr64(i64(p1r) * p1r + i64(p1i) * p1i, P.ZG_SA))
    a[1] = add_sat64(a[1], rshr64(i64(p1r) * p2r + i64(p1i) * p2i, P.ZG_SA))
    a[2] = add_sat64(a[2], rshr64(i64(p1r) * p3r + i64(p1i) * p3i, P.ZG_SA))
    a[3] = add_sat64(a[3], rshr64(i64(p2r) * p2r + i64(p2i) * p2i, P.ZG_SA))
    a[4] = add_sat64(a[4], rshr64(i64(p2r) * p3r + i64(p2i) * p3i, P.ZG_SA))
    a[5] = add_sat64(a[5], rshr64(i64(p3r) * p3r + i64(p3i) * p3i, P.ZG_SA))
    b = s.zg_b
    b[0] = add_sat64(b[0], rshr64(i64(p1r) * y_r + i64(p1i) * y_i, P.ZG_SA))
    b[1] = add_sat64(b[1], rshr64(i64(p2r) * y_r + i64(p2i) * y_i, P.ZG_SA))
    b[2] = add_sat64(b[2], rshr64(i64(p3r) * y_r + i64(p3i) * y_i, P.ZG_SA))
    s.zg_yy = add_sat64(s.zg_yy, rshr64(i64(y_r) * y_r + i64(y_i) * y_i, P.ZG_SA))
    s.zg_n += 1
    if s.zg_n == P.ZG_N:
        zg_solve(s)
        # identified: done until the next start; else the next window (the filters run on)
        s.zg_n = P.ZG_N + 1 if s.zg_state == ZG_IDENTIFIED else 0


@public
def ctrl_observe(s: State):
    """The observer task: one run of the observer and the least squares on the request
    ctrl_step wrote in its last due period (in_*), the result into res. It owns the
    observer's state (reset_task), which no other function touches after ctrl_init; the
    firmware runs it below the control interrupt (PendSV), ctrl_step reads res only in
    the next due period, when the task has finished (else: FAULT_OBSERVER_OVERRUN)."""
    if s.in_restart != 0:
        reset_task(s)
    if P.ADAPTIVE:
        rot = rot31(s.in_sc[0], s.in_sc[1])
        vg: Arr[i32, 4] = [s.in_vg[0], s.in_vg[1], s.in_vg[2], s.in_vg[3]]     # v, ig (alpha, beta)
        if P.PSC:
            # the positive sequence of v and ig (model.psc_constants); at the first run the
            # filter starts in its steady state at w0
            f = s.psc
            if s.started == 0:
                psc_start(f, 0, vg[0], vg[1])
                psc_start(f, 4, vg[2], vg[3])
            vg[0], vg[1] = psc_step(f, 0, vg[0], vg[1])
            vg[2], vg[3] = psc_step(f, 4, vg[2], vg[3])
        if P.ZG:
            zg_step(s, vg)
        y: Arr[i32, 4] = [0, 0, 0, 0]                  # ig and v in the frame
        y[0], y[1] = park(rot, vg[2], vg[3])
        y[2], y[3] = park(rot, vg[0], vg[1])
        s.res[0], s.res[1], s.res[2] = observer(s, s.in_sc[0], s.in_sc[1], rot, y, vg[0], vg[1], vg[2], vg[3])


@when("DDSRF")
@inline
def ddsrf(s: State, r: Rot31, v_al: i32, v_be: i32, vd: i32, vq: i32) -> i32:
    """The DDSRF's decoupled positive sequence's q (pll_codegen.detectors): P = e^(-j theta) v
    is (-q, -d) of the frame's (vd, vq); N = e^(j theta) v; P* = P - e^(-j 2 theta) LPF(N*),
    N* = N - e^(j 2 theta) LPF(P*), the low-passed values s.ds = (P re, im, N re, im) of the last
    sample. cos 2theta = c^2 - s^2 and sin 2theta = 2 s c in Q31 from the frame's (Q31, doubled
    high-word products; +1.0 saturates)."""
    c2 = dbl(hm(r.c, r.c, r.s, r.s))
    s2 = dbl(dbl(mulhr(r.s, r.c)))
    pr = neg_sat32(vq)
    pi = neg_sat32(vd)
    nr = dbl(hm(r.c, v_al, r.s, v_be))
    ni = dbl(hp(r.c, v_be, r.s, v_al))
    psr = sub_sat32(pr, dbl(hp(c2, s.ds[2], s2, s.ds[3])))
    psi = sub_sat32(pi, dbl(hm(c2, s.ds[3], s2, s.ds[2])))
    nsr = sub_sat32(nr, dbl(hm(c2, s.ds[0], s2, s.ds[1])))
    nsi = sub_sat32(ni, dbl(hp(c2, s.ds[1], s2, s.ds[0])))
    s.ds[0] = add_sat32(s.ds[0], mulhr(sub_sat32(psr, s.ds[0]), P.K_DDSRF_KF))
    s.ds[1] = add_sat32(s.ds[1], mulhr(sub_sat32(psi, s.ds[1]), P.K_DDSRF_KF))
    s.ds[2] = add_sat32(s.ds[2], mulhr(sub_sat32(nsr, s.ds[2]), P.K_DDSRF_KF))
    s.ds[3] = add_sat32(s.ds[3], mulhr(sub_sat32(nsi, s.ds[3]), P.K_DDSRF_KF))
    return neg_sat32(psr)


@when("DSOGI")
@inline
def sogi(g: Arr[i32, 4], k: int, x: i32, a: i32, b: i32) -> tuple[i32, i32]:
    """One SOGI step on one axis, g[k], g[k + 1] = (d, q): d+ = d + a (x - d) - b q,
    q+ = q + b d+ (a = k w' Ts, b = w' Ts in Q32); returns d+ and the mean of q and q+
    (floor of the exact sum's half: the halves are below 2^30)."""
    d = g[k]
    q = g[k + 1]
    d1 = sub_sat32(add_sat32(d, mulhr(sub_sat32(x, d), a)), mulhr(q, b))
    q1 = add_sat32(q, mulhr(d1, b))
    g[k] = d1
    g[k + 1] = q1
    return d1, (q >> 1) + (q1 >> 1) + (q & q1 & 1)


@when("DSOGI")
@inline
def dsogi(s: State, r: Rot31, v_al: i32, v_be: i32) -> i32:
    """The DSOGI's positive sequence's q (pll_codegen.detectors): the SOGIs at the PLL's
    frequency of the last period, v+ = e^(-j w0 Ts) (d + j q) / 2 (SOGI_G in Q31, doubled
    high-word products), in the frame: q = -c v+_al - s v+_be (park's)."""
    b = mulc(s.u1, P.SOGI_TS)
    a = mulc(s.u1, P.SOGI_KTS)
    da, qa = sogi(s.sg, 0, v_al, a, b)
    db, qb = sogi(s.sg, 2, v_be, a, b)
    ur = sub_sat32(da, qb)
    ui = add_sat32(db, qa)
    pa = dbl(hm(P.SOGI_GR, ur, P.SOGI_GI, ui))
    pb = dbl(hp(P.SOGI_GR, ui, P.SOGI_GI, ur))
    return dbl(hm(r.nc, pa, r.s, pb))


@inline
def estimates_in_bounds(f_hat: i32, vg_hat: i32) -> i32:
    """1 when the estimates lie inside the envelope widened by its margins (Q16)."""
    # lo < x < hi as one unsigned comparison each (u32 arithmetic wraps)
    return 1 if (u32(u32(f_hat) - u32(P.F_LO_Q16 + 1)) < u32(P.F_HI_Q16 - P.F_LO_Q16 - 1)
                 and u32(u32(vg_hat) - u32(P.VG_LO_Q16 + 1)) < u32(P.VG_HI_Q16 - P.VG_LO_Q16 - 1)) else 0


def enter(s: State, state: i32):
    s.state = state
    s.count = 0
    s.lock_count = 0
    s.lock_sum = 0
    s.uv_count = 0


@public
def ctrl_latch(s: State, fault: u32):
    """Latch fault bits and enter FAULT (the firmware's restore of a recorded trip)."""
    s.fault = i32(u32(s.fault) | fault)
    enter(s, STATE_FAULT)


def state_machine(s: State, fault: u32, flags: u32, e: i32, f_hat: i32, vg_hat: i32, v_sq: u64):
    if s.state == STATE_FAULT:
        if (flags & IN_RESET) != 0 and fault == 0:
            enter(s, STATE_READY)
            s.fault = 0
            s.sync_tries = 0
            # an acknowledge with the enable held does not start the converter: the enable
            # must be released first (armed)
            s.armed = 1 if (flags & IN_ENABLE) == 0 else 0
            reset_observer(s)
        return
    if fault != 0:
        s.fault = i32(u32(s.fault) | fault)
        enter(s, STATE_FAULT)
        return
    if (flags & IN_ENABLE) == 0:
        # disabled: RUN ramps its references down first (STOP); the others stop at once
        if s.state == STATE_RUN:
            enter(s, STATE_STOP)
        elif s.state == STATE_INIT or s.state == STATE_SYNC:
            enter(s, STATE_READY)
            reset_observer(s)
    if s.state == STATE_READY:
        # an enable starts only once it has been seen released in READY (armed): after a
        # reset (ctrl_init) or an acknowledge, an enable held all along starts nothing
        if (flags & IN_ENABLE) == 0:
            s.armed = 1
        elif s.armed != 0:
            s.sync_tries = 0
            enter(s, STATE_INIT)
        return
    if s.state == STATE_STOP and s.ramp == 0:
        enter(s, STATE_READY)
        reset_observer(s)
        return
    if s.state == STATE_INIT:
        if s.count < INT32_MAX:
            s.count += 1
        if s.count >= P.N_INIT:
            if P.CALIBRATE:
                # zero code x 16 = (16 sum + n/2) / n, with 32-bit divisions only
                n: u32 = P.N_INIT
                for k in range(3):
                    q = s.cal_sum[k] // n
                    rem = s.cal_sum[k] % n
                    off = (u64(q) << 4) + ((rem << 4) + (n >> 1)) // n
                    s.off16[k] = INT32_MAX if off > INT32_MAX else i32(off)
                    # the overcurrent window follows the zero (in whole codes)
                    s.trip_lo[k] = add_sat32(P.I_TRIP_LO, rshr32(sub_sat32(s.off16[k], P.I_OFF16), 4))
                    # a dead sensor behind a live level shifter reads its nominal zero: no
                    # check can see that; one that reads far from it is named here
                    if u32(add_sat32(sub_sat32(s.off16[k], P.I_OFF16), P.OFF_WIN16)) > u32(2 * P.OFF_WIN16):
                        s.fault = i32(u32(s.fault) | FAULT_SENSOR_OFFSET)
                s.zero16 = add_sat32(add_sat32(s.off16[0], s.off16[1]), s.off16[2])
                if s.fault != 0:
                    enter(s, STATE_FAULT)
                    return
            s.sync_tries = s.sync_tries + 1 if s.sync_tries < INT32_MAX else INT32_MAX
            enter(s, STATE_SYNC)
    elif s.state == STATE_SYNC:
        if s.count < INT32_MAX:
            s.count += 1
        # estimates in bounds: the envelope widened by its margins (f_hat, vg_hat in Q16)
        in_bounds = estimates_in_bounds(f_hat, vg_hat)
        # locked: the mean of e over the window (N_LOCK samples, one grid period: the ripple
        # of unbalance and harmonics averages out) within LOCK_TOL, |e| within LOCK_PEAK all along
        if e > -P.LOCK_PEAK and e < P.LOCK_PEAK and in_bounds != 0:
            if s.lock_count < INT32_MAX:
                s.lock_count += 1
            s.lock_sum = add_sat32(s.lock_sum, e >> P.LOCK_SHIFT)
            s.uv_count = 0
        else:
            s.lock_count = 0
            s.lock_sum = 0
            # in SYNC, uv_count counts the samples with an estimate out of bounds
            if in_bounds != 0:
                s.uv_count = 0
            elif s.uv_count < INT32_MAX:
                s.uv_count += 1
        if s.lock_count >= P.N_LOCK:
            if s.lock_sum >= -P.LOCK_SUM_TOL and s.lock_sum <= P.LOCK_SUM_TOL:
                enter(s, STATE_RUN)
                return
            # a window not locked: the next one
            s.lock_count = 0
            s.lock_sum = 0
        if (s.count >= P.N_SYNC and s.lock_count == 0) or s.uv_count >= P.N_LOST:
            # time-out (sparing a lock in progress: at most N_LOCK samples late), or
            # estimates out of their bounds: start the observer again
            if s.sync_tries >= P.SYNC_TRIES:
                s.fault = i32(u32(s.fault) | FAULT_SYNC_FAILED)
                enter(s, STATE_FAULT)
            else:
                s.sync_tries += 1
                enter(s, STATE_SYNC)
                reset_observer(s)
    elif i32(v_sq >> 33) < P.SQ_V_SHORT:           # |v|^2 / 2^33 (below 2^30: an int32)
        # RUN and STOP: a collapse of the PCC voltage trips in the same sample (the loss of
        # lock and the qualified under-voltage are slow checks)
        s.fault = i32(u32(s.fault) | FAULT_UNDERVOLTAGE)
        enter(s, STATE_FAULT)


def slow_checks(s: State, inp: Input, y: ConstArr[i32, 6], v_sq: u64, e: i32, f_hat: i32, vg_hat: i32,
                vdc: i32) -> u32:
    """The checks that need not run every sample, one per sample in turn (each every N_SLOW
    samples, a tick), each qualified over ticks; the fault bits of those that tripped.
    0-7: the grid code's interface protection in RUN and STOP (over-/under-voltage on
    |v_pcc|, over-/under-frequency on f_hat); 8: the rate of change of f_hat (the means of
    consecutive windows of ROCOF_W ticks); 9: the sum of the three converter currents (a stuck, saturated or lost sensor);
    10: the modulator's Vdc feed-forward; 11: the grid current's magnitude; in RUN and STOP,
    12 and 13: the loss of lock (the phase error beyond LOST_TOL, an estimate out of its
    bounds), 14: the qualified PCC under-voltage; 15: the DC link's under-voltage (SYNC, RUN,
    STOP)."""
    k = s.prot_k & (P.N_SLOW - 1)                 # N_SLOW = 16: any stored value is a stage
    s.prot_k = (k + 1) & (P.N_SLOW - 1)
    hit: i32 = 0
    running = s.state == STATE_RUN or s.state == STATE_STOP
    if k < 8:
        if not running:
            s.prot[k] = 0
            return 0
        # a stage: its quantity above (ov, of: k & 2 == 0) or below (uv, uf) its level;
        # |v|^2 by its high word (V^2 in Q(2 F_V - 32)), f_hat in Hz Q16
        thr: ConstArr[u32, 8] = [P.SQ_OV1, P.SQ_OV2, P.SQ_UV1, P.SQ_UV2,
                                 P.F_OF1_Q16, P.F_OF2_Q16, P.F_UF1_Q16, P.F_UF2_Q16]
        x = u32(v_sq >> 32) if k < 4 else u32(f_hat)
        if (k & 2) == 0:
            hit = 1 if x > thr[k] else 0
        else:
            hit = 1 if x < thr[k] else 0
    elif k == 8:
        # ROCOF: the mean of f_hat over a window of ROCOF_W ticks against the previous
        # window's (a mean, not two samples: a 100 Hz ripple of f_hat under unbalance
        # averages out), qualified in windows. Outside RUN and STOP the windows stop; the
        # first window after them only primes f_prev (rocof_n counts from -ROCOF_W to 0)
        if not running:
            s.prot[8] = 0
            s.rocof_n = -P.ROCOF_W
            s.f_sum = 0
            return 0
        s.f_sum = add_sat32(s.f_sum, (f_hat >> P.ROCOF_SH) - (P.F_NOM_Q16 >> P.ROCOF_SH))
        n = s.rocof_n
        if n < -P.ROCOF_W or n >= P.ROCOF_W:
            n = 0                       # any stored value is a place in a window
        s.rocof_n = n + 1
        if s.rocof_n != 0 and s.rocof_n != P.ROCOF_W:
            return 0
        df = sub_sat32(s.f_sum, s.f_prev)
        s.f_prev = s.f_sum
        s.f_sum = 0
        if s.rocof_n == 0:
            return 0
        s.rocof_n = 0
        hit = 1 if df > P.ROCOF_DFW or df < -P.ROCOF_DFW else 0
    elif k == 9:
        if s.state == STATE_RUN or s.state == STATE_STOP:
            # 16 (ia + ib + ic) about the calibrated zeros (their sum zero16; the code sum
            # 16 (c0 + c1 + c2) <= 196560 is exact)
            t = sub_sat32((i32(inp.i_abc[0]) + inp.i_abc[1] + inp.i_abc[2]) * 16, s.zero16)
            hit = 1 if t > P.I_SUM16 or t < -P.I_SUM16 else 0
    elif k == 10:
        # the modulator divides by the measured Vdc, at least the floor: kv = VDC_NOM / Vdc
        # in Q30 by one 32-bit division (KV_NUM < 2^32), kv < 2 (the floor is above VDC_NOM/2),
        # folded into the compare-value gain: kg = CCR_K kv / 2 < 2^31
        vd = vdc if vdc > P.VDC_FLOOR_Q16 else P.VDC_FLOOR_Q16
        kv = i32((u32(P.KV_NUM) // u32(vd >> P.KV_D)) << P.KV_L)
        s.kg = dbl(mulhr(P.CCR_K, kv))
        return 0
    elif k == 11:
        hit = 0 if below_u64(sq_mag(y[0], y[1]), sq_above(P.IG_MAX)) else 1
    elif k == 15:
        if s.state == STATE_SYNC or s.state == STATE_RUN or s.state == STATE_STOP:
            hit = 1 if vdc < P.VDC_MIN_Q16 else 0
    elif s.state == STATE_RUN or s.state == STATE_STOP:
        if k == 12:
            # out of lock: |e| > LOST_TOL (one unsigned comparison, u32 arithmetic wraps) ...
            hit = 1 if u32(u32(e) + u32(P.LOST_TOL)) > u32(2 * P.LOST_TOL) else 0
        elif k == 13:
            # ... or an estimate out of its bounds (a PLL spinning through every angle, an
            # estimator run away), each qualified on its own
            hit = 1 - estimates_in_bounds(f_hat, vg_hat)
        else:
            hit = below_u64(v_sq, sq_below(P.V_MIN))
    if hit != 0:
        if s.prot[k] < INT32_MAX:
            s.prot[k] += 1
        n: ConstArr[i32, 16] = [P.N_OV1, P.N_OV2, P.N_UV1, P.N_UV2, P.N_OF1, P.N_OF2, P.N_UF1, P.N_UF2,
                                P.N_ROCOF, P.N_ISUM, 1, P.N_IGOC, P.N_LOST_T, P.N_LOST_T, P.N_UV_T, P.N_DCUV]
        if s.prot[k] >= n[k]:
            bits: ConstArr[u32, 16] = [FAULT_GRID_OVERVOLTAGE, FAULT_GRID_OVERVOLTAGE, FAULT_GRID_UNDERVOLTAGE,
                                       FAULT_GRID_UNDERVOLTAGE, FAULT_OVERFREQUENCY, FAULT_OVERFREQUENCY,
                                       FAULT_UNDERFREQUENCY, FAULT_UNDERFREQUENCY, FAULT_ROCOF,
                                       FAULT_CURRENT_SUM, 0, FAULT_GRID_OVERCURRENT,
                                       FAULT_LOST_LOCK, FAULT_LOST_LOCK, FAULT_UNDERVOLTAGE, FAULT_DC_UNDERVOLTAGE]
            return bits[k]
    else:
        s.prot[k] = 0
    return 0


def current_pi(s: State, ir1: i32, ir2: i32, y: ConstArr[i32, 6]) -> tuple[i32, i32, i32]:
    """dq PI with feed-forward of v and decoupling at the nominal w: (ud, uq, 1 when limited)."""
    e1 = sub_sat32(ir1, y[4])
    e2 = sub_sat32(ir2, y[5])
    xi1 = add_sat32(s.xi[0], mulc(e1, P.KI_TS_I))
    xi2 = add_sat32(s.xi[1], mulc(e2, P.KI_TS_I))
    vv1 = conv_q(y[2], P.F_V, P.F_U)
    vv2 = conv_q(y[3], P.F_V, P.F_U)
    ud = add_sat32(add_sat32(add_sat32(mulc(e1, P.KP_I), xi1), vv1), mulc(y[5], P.WL))
    uq = sub_sat32(add_sat32(add_sat32(mulc(e2, P.KP_I), xi2), vv2), mulc(y[4], P.WL))
    if not below_u64(sq_mag(ud, uq), sq_above(P.REACH)):       # |u| > REACH
        # |u|/2 from below by the circle's chords at 0, 22.5 and 45 deg on the larger and the
        # smaller of |ud|/2, |uq|/2 (within 1.9 %; the halves keep every sum an int32); the
        # factor k = REACH cos(pi/16) / |u| in Q30 by one 32-bit division puts k u within
        # [0.981, 1] REACH (LIM_NUM < 2^32, m >> LIM_D >= 2^12). No integration.
        a = (ud if ud >= 0 else neg_sat32(ud)) >> 1      # floor halves of non-negative int32
        b = (uq if uq >= 0 else neg_sat32(uq)) >> 1
        hi = a if a > b else b
        lo = b if a > b else a
        m1 = dbl(hp(hi, P.CH1_C31, lo, P.CH1_S31))
        m2 = dbl(hp(hi, P.CH2_C31, lo, P.CH2_C31))
        m = hi if hi > m1 else m1
        m = m if m > m2 else m2
        k = i32((u32(P.LIM_NUM) // u32(m >> P.LIM_D)) << P.LIM_L)
        return dbl(dbl(mulhr(ud, k))), dbl(dbl(mulhr(uq, k))), 1
    s.xi[0] = xi1
    s.xi[1] = xi2
    return ud, uq, 0


@inline
def to_ccr(x: i32, kg: i32) -> u16:
    """ARR/2 + x ARR/Vdc clamped to [0, ARR]: the counts per volt kg (CCR_V at the measured
    Vdc, a high-word product and a saturating shift as mulc's); the sum saturates in 32
    bits (QADD) only beyond the clamp, so this is the clamp of the exact sum."""
    v = add_sat32(P.ARR // 2, shl_ssat(mulhr(x, kg), P.CCR_M + 1))
    return u16(0 if v < 0 else (P.ARR if v > P.ARR else v))


def modulate(rot: Rot31, ud: i32, uq: i32, kg: i32, ccr: Arr[u16, 3]):
    """Inverse dq, inverse Clarke, min-max injection, compare values; rot: the sample's angle."""
    # the output angle theta + ADV: rot turned by the constant advance
    ac = dbl(hm(rot.c, P.ADV_C31, rot.s, P.ADV_S31))
    a = Rot31(dbl(hp(rot.s, P.ADV_C31, rot.c, P.ADV_S31)), ac, neg_sat32(ac))
    al, be = park(a, ud, uq)                        # the same rotation as the dq transform
    h = sub_sat32(be, mulhr(be, P.K_C_1M_SQRT3_2))  # sqrt(3)/2 be
    # ha = rshr(al, 1) in [-2^30, 2^30]: ha and -ha are exact int32, so sat32(-ha + h) and
    # sat32(-ha - h) are one saturating subtraction each
    ha = rshr32(al, 1)
    p: Arr[i32, 3] = [al, sub_sat32(h, ha), sub_sat32(-ha, h)]
    if P.MINMAX:
        mx = p[0] if p[0] > p[1] else p[1]
        mx = mx if mx > p[2] else p[2]
        mn = p[0] if p[0] < p[1] else p[1]
        mn = mn if mn < p[2] else p[2]
        # zero sequence -rshr64(mx + mn, 1) in 32 bits: floor((a + b + 1) / 2)
        # = (a >> 1) + (b >> 1) + ((a | b) & 1), an int32; then sat32(p - mid) is one QSUB
        mid = (mx >> 1) + (mn >> 1) + ((mx | mn) & 1)
        for k in range(3):
            p[k] = sub_sat32(p[k], mid)
    for k in range(3):
        ccr[k] = to_ccr(p[k], kg)


@public
def ctrl_step(s: State, inp: Input, out: Output):
    """One control period: ADC codes in, compare values out. Pure: no globals."""
    # scaling and Clarke (code 16 <= 65535 16 < 2^31 is an int32); ig and v on their
    # configured zero codes, their offsets removed by the DC-rejecting stage
    g_off16: ConstArr[i32, 3] = [P.I_OFF16, P.I_OFF16, P.I_OFF16]
    v_off16: ConstArr[i32, 3] = [P.V_OFF16, P.V_OFF16, P.V_OFF16]
    gv: Arr[i32, 4] = [0, 0, 0, 0]
    i_al, i_be = clarke_codes(inp.i_abc, s.off16, P.I_AL, P.I_BE)
    gv[0], gv[1] = clarke_codes(inp.ig_abc, g_off16, P.I_AL, P.I_BE)
    gv[2], gv[3] = clarke_codes(inp.v_abc, v_off16, P.V_AL, P.V_BE)
    # |v|^2 for the protection before the DC-rejecting stage (whose state lags an
    # amplitude step by its time constant); the magnitude needs no rotation
    v_sq = sq_mag(gv[2], gv[3])
    if s.state == STATE_INIT:
        # offset calibration: sum the converter-current codes (outputs off: no current)
        if P.CALIBRATE:
            for k in range(3):
                s.cal_sum[k] = u32(s.cal_sum[k] + inp.i_abc[k])
        if P.DC_BLOCK:
            if s.count == 0:
                dc_start(s, gv)
    if P.DC_BLOCK:
        dc_block(s, gv)
    g_al = gv[0]
    g_be = gv[1]
    v_al = gv[2]
    v_be = gv[3]
    theta = s.theta
    sn, cs = sincos_q30(theta)
    rot = rot31(sn, cs)
    y: Arr[i32, 6] = [0, 0, 0, 0, 0, 0]             # ig_dq, v_dq, i_dq
    y[0], y[1] = park(rot, g_al, g_be)
    y[2], y[3] = park(rot, v_al, v_be)
    y[4], y[5] = park(rot, i_al, i_be)

    # the DC link [V Q16]: (16 code - off) <= 2^20 and |VDC_K| < 2^11 V Q16 per Q4 LSB (mulc)
    vdc = mulc(i32(inp.vdc) * 16 - P.VDC_OFF16, P.VDC_K)
    # protection, in the same sample
    fault: u32 = 0
    for k in range(3):
        # code < lo or code > lo + span as one unsigned comparison, around the calibrated zero
        if u32(u32(inp.i_abc[k]) - u32(s.trip_lo[k])) > u32(P.I_TRIP_HI - P.I_TRIP_LO):
            fault |= FAULT_OVERCURRENT
    if (inp.flags & IN_BREAK) != 0:
        fault |= FAULT_BREAK
    if u32(v_sq >> 32) > u32(P.SQ_V_MAX):          # |v| > V_MAX (by the high word of |v|^2)
        fault |= FAULT_OVERVOLTAGE
    if vdc > P.VDC_MAX_Q16:
        fault |= FAULT_DC_OVERVOLTAGE

    # phase detector (not in INIT: the offsets are being measured)
    e: i32 = 0
    f_hat: i32 = P.F_NOM_Q16
    vg_hat: i32 = 0
    out.observe = 0
    if s.state != STATE_INIT and s.state != STATE_READY:
        if P.ADAPTIVE:
            # the observer task runs every OBS_N periods, on this sample's request; its result
            # is taken in the next due period (OBS_N periods later) and held until the one after
            if s.obs_phase == 0:
                if (inp.flags & IN_OBS_LATE) != 0:
                    fault |= FAULT_OBSERVER_OVERRUN     # the task still owns the request: no new one
                else:
                    if s.obs_pending != 0:
                        s.obs_hold[0] = s.res[0]
                        s.obs_hold[1] = s.res[1]
                        s.obs_hold[2] = s.res[2]
                    s.in_vg[0] = v_al
                    s.in_vg[1] = v_be
                    s.in_vg[2] = g_al
                    s.in_vg[3] = g_be
                    s.in_sc[0] = sn
                    s.in_sc[1] = cs
                    s.in_u1 = s.u1
                    s.in_ref = s.ref_phi
                    s.in_restart = s.obs_restart
                    s.in_run = 1 if s.state == STATE_RUN else 0
                    s.obs_restart = 0
                    s.obs_pending = 1
                    out.observe = 1
            e = s.obs_hold[0]
            f_hat = s.obs_hold[1]
            vg_hat = s.obs_hold[2]
        else:
            if P.ATAN:
                e = bam_to_s32(u32(0 - atan2_bam32(y[3], y[2])))
            else:
                vq = y[3]
                if P.DDSRF:
                    vq = ddsrf(s, rot, v_al, v_be, y[2], y[3])   # the baselines' positive sequences
                if P.DSOGI:
                    vq = dsogi(s, rot, v_al, v_be)
                e = mulc(neg_sat32(vq), P.SRF_V)
            f_hat = mulc(add_sat32(P.U1_FF, s.xi_pll), P.FHAT_U1)   # the PLL's frequency
            # |v| after the DC-rejecting stage (the estimate is offset-free, like the observer's),
            # by the loop-free table magnitude (relative error below 2e-6; isqrt64's correction
            # loops left the ISR without a static bound)
            vg_hat = conv_q(sat32_u(mag32(v_be, v_al)), P.F_V, 16)

    # PLL: u1 = w_ff + Kp e + integrator, conditional integration keeps 0 <= u1 <= U1_MAX
    up = mulc(e, P.KP)
    xi_new = add_sat32(s.xi_pll, mulc(e, P.KI_TS))
    u1: i64 = i64(P.U1_FF) + up + xi_new
    if u1 >= 0 and u1 <= P.U1_MAX:
        s.xi_pll = xi_new
    else:
        u1 = i64(P.U1_FF) + up + s.xi_pll
        u1 = 0 if u1 < 0 else (P.U1_MAX if u1 > P.U1_MAX else u1)
    s.u1 = i32(u1)
    s.theta = bam_add(theta, mulc(s.u1, P.DTH))
    if P.ADAPTIVE:
        # any stored value is a phase (unsigned: a negative one is past the end)
        s.obs_phase = 0 if u32(s.obs_phase) >= u32(P.OBS_N - 1) else s.obs_phase + 1

    fault |= slow_checks(s, inp, y, v_sq, e, f_hat, vg_hat, vdc)
    state_machine(s, fault, inp.flags, e, f_hat, vg_hat, v_sq)

    # current loop and modulation
    ir1: i32 = 0
    ir2: i32 = 0
    sat: i32 = 0
    if s.state == STATE_RUN or s.state == STATE_STOP:
        if s.state == STATE_RUN:
            s.ramp = add_sat32(s.ramp, P.RAMP_STEP)    # 0 <= ramp: up to INT32_MAX
        else:
            s.ramp = 0 if s.ramp < P.RAMP_STEP else s.ramp - P.RAMP_STEP
        ir1 = dbl(mulhr(s.ref_id, s.ramp))          # ramp in Q31
        ir2 = dbl(mulhr(s.ref_iq, s.ramp))
        ud, uq, sat = current_pi(s, ir1, ir2, y)
        modulate(rot, ud, uq, s.kg, out.ccr)       # kg: the measured Vdc's (slow checks)
        out.enable = 1
    else:
        s.ramp = 0
        s.xi[0] = 0
        s.xi[1] = 0
        out.ccr[0] = out.ccr[1] = out.ccr[2] = u16(P.ARR // 2)
        out.enable = 0
    out.state = u8(s.state)
    out.fault = u32(s.fault)
    out.telemetry[TEL_F_HAT] = f_hat
    out.telemetry[TEL_VG_HAT] = vg_hat
    out.telemetry[TEL_E_PHI] = e
    out.telemetry[TEL_THETA] = bam_to_s32(theta)
    out.telemetry[TEL_ID_REF] = conv_q(ir1, P.F_I, 16)
    out.telemetry[TEL_IQ_REF] = conv_q(ir2, P.F_I, 16)
    out.telemetry[TEL_SATURATED] = sat
    out.telemetry[TEL_SYNC_TRIES] = s.sync_tries
    out.telemetry[TEL_VDC] = vdc
    out.telemetry[TEL_ID] = conv_q(y[4], P.F_I, 16)
    out.telemetry[TEL_IQ] = conv_q(y[5], P.F_I, 16)
    out.telemetry[TEL_ZG_STATE] = s.zg_state
    out.telemetry[TEL_RG_HAT] = s.zg_rg
    out.telemetry[TEL_LG_HAT] = s.zg_lg
