"""Fixed-point design: every constant of the integer controller, quantised.

:class:`FixedParams` takes a configuration and the Q formats the range analysis
(:mod:`pll_codegen.ranges`) chose, and quantises every constant of the
controller for them: multipliers (:class:`Const`, with the form of their
product) and integer constants (:class:`Int`: thresholds, counts, offsets,
references). :func:`params_for` is the pipeline's quantise stage; it never
simulates unless asked: the formats come from its argument, from an earlier call
for the same configuration, or from the configuration's range file
(:func:`pll_codegen.range_file.formats_for`).
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

from .config import Config, grid_code_values
from .detectors import detector_constants, detector_of
from .facts import Facts, facts_for
from .model import (FLP_S, N_SLOW, Psc, dc_block_constants, estimate_bounds, modulator_reach, psc_constants,
                    zg_constants,
                    stage_ticks)
from .powerflow import OperatingPoint
from .range_file import formats_for
from .ranges import SignalRange
from .sensors import software_trip

__all__ = ["Const", "Int", "FixedParams", "params_for", "I32_MAX", "U32"]

I32_MAX = (1 << 31) - 1
U32 = (1 << 32) - 1


# --- constants ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Const:
    """A quantised constant ``value ~= k * 2**-frac``; multiplying a Q(fx) value by
    it and shifting right by ``n`` (then left by ``m``) gives Q(fo)."""
    name: str
    value: float
    k: int
    n: int
    frac: int
    doc: str
    #: "hi" form: ``shl_ssat(mulhr(x, k), m)`` (SMMULR, and SSAT/LSL when ``m > 0``), ``n = 32``;
    #: else ``sat32(rshr64(x * k, n))``
    hi: bool = False
    m: int = 0

    @property
    def quantised(self) -> float:
        return self.k * 2.0 ** -self.frac

    @property
    def rel_error(self) -> float:
        return (self.quantised - self.value) / self.value if self.value else 0.0


@dataclass(frozen=True)
class Int:
    """An integer constant (threshold, count, offset) with the real value it encodes."""
    name: str
    value: float
    k: int
    doc: str


class FixedParams:
    """Every constant of the integer controller, quantised for the formats."""

    #: largest left shift after a high-word product. It costs no information: k >= 2^30 by
    #: construction (m is the smallest shift with |k| < 2^31), so the rounding of the high
    #: word, 2^(m-1) output LSB, is at most 4 x the input's own half LSB carried through
    #: the constant (|value| 2^(fo - fx - 1) = |k| 2^(m - 33) output LSB)
    HI_MAX_M = 30
    HI_MAX_REL = 2.0 ** -20      # largest relative quantisation error of a "hi" constant

    def __init__(self, cfg: Config, formats: dict[str, SignalRange], facts: Facts | None = None):
        facts = facts_for(cfg) if facts is None else facts
        self.cfg = cfg
        self.formats = formats
        F = {k: v.frac for k, v in formats.items()}
        self.F = F
        self.consts: dict[str, Const] = {}
        self.ints: dict[str, Int] = {}
        if not 0 <= F["r"] + F["th"] - F["rhs"] <= 31:
            raise ValueError(f"formats: F_r + F_th - F_rhs = {F['r'] + F['th'] - F['rhs']} must lie in [0, 31] "
                             "(the least-squares solve narrows b x0 into the rhs format)")
        ts = cfg.ts_s
        w0 = cfg.omega_nom
        pl = cfg.plant
        bam = 2.0 ** 32 / (2.0 * math.pi)         # binary-angle LSB per rad
        ic, vc = facts.current_chain, facts.voltage_chain
        self.arr = facts.arr             #: TIM1 auto-reload of the board (the prescaler may be above 1)
        # sensor scaling fused with the Clarke transform: d = (code << 4) - OFF16 (Q4 LSB),
        # alpha = (2 d0 - d1 - d2) gain / 3, beta = (d1 - d2) gain / sqrt(3); the integer
        # sums are pre-shifted by 8 and 9 bits (exact: |2 d0 - d1 - d2| <= 2^22) for the products
        self.c("I_AL", ic.phys_per_lsb / 3.0, 4 + 8, F["i"], "A per LSB / 3 (input: 2 d0 - d1 - d2, Q12)")
        self.c("I_BE", ic.phys_per_lsb / math.sqrt(3.0), 4 + 9, F["i"], "A per LSB / sqrt(3) (input: d1 - d2, Q13)")
        self.c("V_AL", vc.phys_per_lsb / 3.0, 4 + 8, F["v"], "V per LSB / 3 (input: 2 d0 - d1 - d2, Q12)")
        self.c("V_BE", vc.phys_per_lsb / math.sqrt(3.0), 4 + 9, F["v"], "V per LSB / sqrt(3) (input: d1 - d2, Q13)")
        self.i("I_OFF16", ic.code_zero * 16, round(ic.code_zero * 16), "current zero code x 16")
        self.i("V_OFF16", vc.code_zero * 16, round(vc.code_zero * 16), "voltage zero code x 16")
        self.i("I_ZERO16", ic.code_zero * 48, 3 * self.k("I_OFF16"), "the three current zero codes' sum x 16")
        # the DC link: vdc [V Q16] = (16 code - VDC_OFF16) VDC_K, with the input in Q4 LSB
        dc = facts.vdc_chain
        self.i("VDC_OFF16", dc.code_zero * 16, round(dc.code_zero * 16), "DC-link zero code x 16")
        self.c("VDC_K", dc.phys_per_lsb, 4, 16, "V per LSB (input: 16 code - VDC_OFF16, Q4; output V Q16)")
        self.i("VDC_NOM_CODE", cfg.converter.vdc_v, int(dc.to_code(cfg.converter.vdc_v)),
               "the DC-link code at converter.vdc_v (the default input of host runs)")
        trip = software_trip(cfg)
        self.i("I_TRIP_LO", trip.i_lo_a, trip.code_lo, "overcurrent below this code [LSB]")
        self.i("I_TRIP_HI", trip.i_hi_a, trip.code_hi, "overcurrent above this code [LSB]")
        pr = cfg.protection
        software_trip(cfg, "ig_trip_a")          # refuses a limit beyond the channel's range
        self.i("IG_MAX", pr.ig_trip_a, round(pr.ig_trip_a * 2 ** F["i"]), "grid overcurrent: |ig| beyond [A]")
        self.i("I_SUM16", pr.i_sum_a, round(pr.i_sum_a * 16.0 / ic.phys_per_lsb), "|ia + ib + ic| limit [Q4 LSB]")
        self.i("OFF_WIN16", pr.offset_window_lsb, round(pr.offset_window_lsb * 16),
               "calibrated zero codes within this of the nominal one [Q4 LSB]")
        self.i("VDC_MAX_Q16", pr.vdc_max_v, round(pr.vdc_max_v * 65536), "DC over-voltage [V Q16]")
        self.i("VDC_MIN_Q16", pr.vdc_min_v, round(pr.vdc_min_v * 65536), "DC under-voltage [V Q16]")
        # the slow checks, one per sample in turn: qualification times in ticks of N_SLOW samples
        gc = grid_code_values(cfg)
        n_slow = N_SLOW
        self.i("N_SLOW", n_slow, n_slow, "slow checks, one per sample in turn")
        tick = n_slow * cfg.ts_s
        vg = cfg.grid.vg_v
        for st in ("ov1", "ov2", "uv1", "uv2"):
            lv = gc[st + "_pu"] * vg
            self.i(f"SQ_{st.upper()}", lv, math.floor((lv * 2 ** F["v"]) ** 2 / 2 ** 32),
                   f"grid-code stage {st}: |v|^2 high word [V^2 Q(2 F_V - 32)]")
            self.i(f"N_{st.upper()}", gc[st + "_s"], stage_ticks(gc[st + "_s"], pr.v_meas_s, tick),
                   f"clearing time of {st} less the detection time [ticks]")
        f0 = cfg.grid.f_hz
        for st, sign in (("of1", 1), ("of2", 1), ("uf1", -1), ("uf2", -1)):
            f_st = f0 + sign * gc[st + "_hz"]
            self.i(f"F_{st.upper()}_Q16", f_st, round(f_st * 65536), f"grid-code stage {st} [Hz Q16]")
            self.i(f"N_{st.upper()}", gc[st + "_s"], stage_ticks(gc[st + "_s"], pr.f_meas_s, tick),
                   f"clearing time of {st} less the detection time [ticks]")
        self.i("N_ISUM", pr.i_sum_s, max(1, math.ceil(pr.i_sum_s / tick - 1e-9)),
               "ticks of current sum before FAULT current_sum")
        self.i("N_DCUV", tick, 1, "ticks of DC under-voltage before FAULT dc_undervoltage")
        self.i("N_IGOC", tick, 1, "ticks of grid overcurrent before FAULT grid_overcurrent")
        self.i("N_LOST_T", cfg.startup.lost_lock_s, max(1, math.ceil(cfg.startup.lost_lock_s / tick - 1e-9)),
               "RUN: ticks out of lock before FAULT lost_lock")
        self.i("N_UV_T", pr.v_min_s, max(1, math.ceil(pr.v_min_s / tick - 1e-9)),
               "RUN: ticks under-voltage before FAULT undervoltage")
        # kv = VDC_NOM / Vdc in Q30 by one 32-bit division: (KV_NUM // (Vdc_Q16 >> KV_D)) << KV_L
        vnom = cfg.converter.vdc_v
        kv_l = 14
        kv_d = max(0, 46 - kv_l - math.floor(math.log2((2 ** 32 - 1) / vnom)))
        self.i("KV_L", kv_l, kv_l, "kv: the quotient's left shift to Q30")
        self.i("KV_D", kv_d, kv_d, "kv: the divisor is Vdc [V Q16] >> KV_D")
        self.i("KV_NUM", vnom, round(vnom * 2.0 ** (46 - kv_l - kv_d)), "kv: VDC_NOM 2^(46 - KV_L - KV_D)")
        w_ticks = max(1, round(pr.rocof_window_s / tick))
        self.i("ROCOF_W", pr.rocof_window_s, w_ticks, "ROCOF window [ticks]")
        # the windows' sums of (f_hat - f_nom) >> ROCOF_SH: a ramp r makes consecutive sums differ
        # by r (W tick) W; the shift keeps that limit (and the sums, f_hat in its bounds) in 31 bits
        dfw = gc["rocof_hz_s"] * w_ticks * tick * w_ticks * 65536
        sh = max(4, math.ceil(math.log2(dfw / 2 ** 29))) if dfw > 0 else 4
        self.i("ROCOF_SH", sh, sh, "ROCOF: the window sums add (f_hat - F_NOM) [Hz Q16] >> ROCOF_SH")
        self.i("ROCOF_DFW", gc["rocof_hz_s"], round(dfw / 2 ** sh),
               "ROCOF limit: the change of the window sum between consecutive windows")
        self.i("N_ROCOF", gc["rocof_s"], max(1, math.ceil(gc["rocof_s"] / (w_ticks * tick) - 1e-9)),
               "ROCOF qualification [windows]")
        # inverse Clarke: sqrt(3)/2 x = x - (1 - sqrt(3)/2) x (the complement fits a high-word product)
        self.q32("C_1M_SQRT3_2", 1.0 - math.sqrt(3.0) / 2.0, "inverse Clarke 1 - sqrt(3)/2")
        # DC-rejecting stage on ig and v (alpha, beta): y = x - m, m+ = m + k y, m(0) from
        # the first sample as the filter's steady state for a sinusoid (model.dc_block_constants)
        dcb = dc_block_constants(cfg)
        k_dc, d0, d1, h_inv = dcb.k, dcb.d0, dcb.d1, dcb.h_inv
        self.q32("DC_K", k_dc, "DC-rejecting stage: eps Ts")
        self.q32("DC_R", -dcb.c_im, "DC-rejecting stage: start state m = (RR - j R) x, R")
        self.q32("DC_RR", dcb.c_re, "DC-rejecting stage: start state, RR")
        self.i("DC_BLOCK", float(k_dc > 0), int(k_dc > 0), "1: ig and v pass the DC-rejecting stage")
        self.i("DC_D0", d0, round(d0 * bam) & U32, "phase compensation of the stage at w0 [binary angle]")
        self.c("DC_D1", d1 * bam, F["th"], 0, "its slope [binary angle per rad/s]")
        # observer
        self.c("INV_LG", 1.0 / pl.lg_h, F["v"], F["fz"], "1/Lg [1/H]")
        self.c("RG_LG_FZ", pl.rg_ohm / pl.lg_h, F["i"], F["fz"], "rg/Lg [1/s] (into fz)")
        # the observer runs every OBS_N periods (ls.decimation): its discretisation is at Ts_obs
        tso = cfg.ts_obs_s
        self.i("OBS_N", cfg.ls.decimation, cfg.ls.decimation, "periods per run of the observer task")
        half = 0.5 * w0 * tso
        self.c("K_INT", 0.5 * tso * math.tan(half) / half, F["fz"], F["z"], "Ts_obs/2, prewarped at f_nom [s]")
        self.c("RG_LG_G", pl.rg_ohm / pl.lg_h, F["i"], F["g"], "rg/Lg [1/s] (into g)")
        self.c("INV_LG_G", 1.0 / pl.lg_h, F["v"], F["g"], "1/Lg [1/H] (into g)")
        lam_ts2 = 0.5 * cfg.ls.lambda_rad_s * tso
        # y+ = FA y + FB (u + u_prev) with FA = 1 - 2 FB, computed as y + FB ((u - y) + (u_prev - y))
        self.q32("FB", lam_ts2 / (1.0 + lam_ts2), "Tustin input weight of F(p)")
        self.c("LAM", cfg.ls.lambda_rad_s, F["i"], F["y"], "lambda of F(p) [rad/s]")
        ls = cfg.ls
        lam = math.exp(-ls.beta * tso) if ls.beta > 0 else 1.0
        gam = ls.alpha * (1.0 - lam) / ls.beta if ls.beta > 0 else ls.alpha * tso
        # lam R = R - (1 - lam) R: the complement fits a high-word product
        self.q32("ONE_M_FORGET", 1.0 - lam, "1 - forgetting factor, 1 - exp(-beta Ts_obs)")
        # the products Omega^T Omega and Omega^T err are sums of high-word products: their
        # formats follow from those of the factors
        b_om, b_err = formats["om"].bound, formats["err"].bound
        f_oo = 2 * F["om"] - 32
        f_oe = F["om"] + F["err"] - 32
        self.i("F_OO", 2.0 * b_om * b_om, f_oo, "fraction bits of Omega^T Omega")
        self.i("F_OE", 2.0 * b_om * b_err, f_oe, "fraction bits of Omega^T err")
        self.c("GAM_R", gam, f_oo, F["r"], "gain alpha (1 - lam)/beta [s] into R")
        self.c("GAM_RHS", gam, f_oe, F["rhs"], "gain alpha (1 - lam)/beta [s] into rhs")
        self.i("LEAK_R", (1.0 - lam) / ls.m, round((1.0 - lam) / ls.m * 2 ** F["r"]),
               "(1 - lam)/M in the R format (keeps R >= I/M)")
        self.i("R0", ls.f0, round(ls.f0 * 2 ** F["r"]), "initial R = f0 I")
        self.i("TH0_W", w0, round(w0 * 2 ** F["th"]), "initial theta_hat[0] = w_nom")
        # the positive-sequence filter on the observer's inputs (model.psc_constants)
        psc = psc_constants(cfg)
        self.i("PSC", float(psc is not None), int(psc is not None), "1: the observer's inputs pass the "
               "positive-sequence filter")
        def i31(name, v, doc):
            if not -1.0 <= v < 1.0:
                raise ValueError(f"constant {name} = {v}: not a Q31 coefficient (|.| < 1; ls.psc_rad_s too large "
                                 f"for the observer's rate)")
            self.i(name, v, min(I32_MAX, round(v * 2 ** 31)), doc + " (Q31)")
        if psc is None:       # off: its constants exist all the same (zero), as every switch's do
            psc, fm, k_flp = Psc(1.0 + 0j, 0j, 0j, 0.0, 0.0, 0.0), 0.0, 0.0
        else:
            fm = FLP_S * 2.0 * math.pi * grid_code_values(cfg)["rocof_hz_s"]
            k_flp = cfg.ts_obs_s / FLP_S
        i31("PSC_QR", psc.p.real - 1.0, "positive-sequence filter: p - 1, real part")
        i31("PSC_QI", psc.p.imag, "positive-sequence filter: p - 1, imaginary part")
        i31("PSC_WR", psc.w.real, "positive-sequence filter: the zero w = e^(-j w0 Ts_obs), real part")
        i31("PSC_WI", psc.w.imag, "positive-sequence filter: w, imaginary part")
        i31("PSC_GR", psc.g.real, "positive-sequence filter: gain g, real part")
        i31("PSC_GI", psc.g.imag, "positive-sequence filter: g, imaginary part")
        self.q32("FLP", k_flp, "Ts_obs / FLP_S: the low-pass of theta_hat[0]")
        self.i("FLP_MAX", fm, round(fm * 2 ** F["th"]), "the slope estimate th0 - lp(th0) at the grid code's "
               "ROCOF limit (its bound)")
        self.c("PSC_TAU", psc.tau / FLP_S, F["th"], F["th"], "the filter's group delay / FLP_S "
               "(the frequency estimate's lag compensation)")
        self.c("PSC_C1", psc.c1, F["th"], 31, "1/|H| = 1 + c1 dw + c2 dw^2: c1 [s/rad] into a Q31 fraction")
        self.c("PSC_C2", psc.c2, 2 * F["th"] - 32, 31, "c2 [s^2/rad^2] into a Q31 fraction")
        # the grid-impedance identification (model.zg_constants); its constants exist whether on or not
        zc = zg_constants(cfg)
        self.i("ZG", float(zc.on), int(zc.on), "1: the grid impedance is identified in RUN and corrects the "
               "observer's estimate")
        fv_b, fi_b = formats["v"].bound, formats["i"].bound
        phi_max = max(2.0 * fv_b, 2.0 * zc.zb * fi_b, zc.zb * (4.0 * zc.lam / zc.w0 + 2.4) * fi_b,
                      zc.w0 / zc.lam * (2.0 * fv_b + 2.0 * zc.zb * fi_b))
        f_zg = 30 - math.ceil(math.log2(phi_max))
        self.i("F_ZG", f_zg, f_zg, "the identification's regressors [V, Q(F_ZG)]: their bound from the v and i "
               "formats' below 2^30")
        k_max = 1.2 * max(zc.u1_hi * zc.zb / zc.lg0, zc.w0 * (zc.u2_hi * zc.zb / zc.x0 - 1.0), zc.w0)
        f_zk = 30 - math.ceil(math.log2(k_max))
        self.i("F_ZK", f_zk, f_zk, "the correction's coefficients drg/Lg, w dLg/Lg [1/s, Q(F_ZK)]")
        self.i("ZG_N", zc.n_win * cfg.ts_obs_s, zc.n_win, "observer runs per identification window")
        self.q32("ZG_KF", zc.k_f, "the frame frequency's low-pass of theta_hat[0] outside RUN: Ts_obs / tau")
        self.q32("ZG_KF_RUN", zc.k_f_run, "... in RUN: Ts_obs / tau")
        self.c("ZG_DTH", cfg.ts_obs_s * bam, F["th"], 0, "Ts_obs in binary angle per rad/s")
        self.q32("ZG_K", zc.k_band, "the band-pass's lags: 1 - exp(-lambda_z Ts_obs)")
        self.c("ZG_YV", 1.0, F["v"], f_zg, "V into the regressors' format")
        self.c("ZG_ZB", zc.zb, F["i"], f_zg, "|Z0| [ohm]: phi1 = |Z0| p G[i] / lambda_z")
        self.c("ZG_ZBL", zc.zb * zc.lam / zc.w0, F["i"], f_zg, "|Z0| lambda_z / w0 [ohm]: phi2's p^2 G[i] part")
        self.c("ZG_INV_W0", 1.0 / zc.w0, F["th"], 30, "1/w0 [s/rad] (w_f / w0, Q30)")
        self.c("ZG_RG0", zc.rg0, F["i"], F["v"], "the configured rg [ohm]")
        self.c("ZG_XG0", zc.x0, F["i"], F["v"], "the configured w0 Lg [ohm]")
        self.c("ZG_W3", zc.w0 / zc.lam, F["v"], f_zg, "w0 / lambda_z: phi3 = (w0 / lambda_z) j (G[v] - Z0 G[i])")
        sa = max(0, zc.n_win.bit_length() - 1)
        self.i("ZG_SA", sa, sa, "the sums add products >> ZG_SA (ZG_N products below 2^61 stay below 2^62)")
        emin = zc.e_min * 2.0 ** (2 * f_zg - sa)
        emin_sh = max(0, math.ceil(emin).bit_length() - 31)
        self.i("ZG_EMIN", zc.e_min, max(1, round(emin / 2 ** emin_sh)), "the least excitation: the sum of "
               "|phi1|^2 of a step of zg.min_step_a [V^2] >> ZG_EMIN_SH")
        self.i("ZG_EMIN_SH", emin_sh, emin_sh, "its shift")
        self.i("ZG_MISFIT", zc.misfit, round(zc.misfit * 2 ** 28), "zg.max_misfit, Q28")
        for name, v in (("ZG_R_LO", zc.u1_lo), ("ZG_R_HI", zc.u1_hi), ("ZG_L_LO", zc.u2_lo), ("ZG_L_HI", zc.u2_hi)):
            self.i(name, v, min(I32_MAX, round(v * 2 ** 28)), "range of rg / |Z0| and w0 Lg / |Z0| (Q28)")
        self.c("ZG_KR1", zc.zb / zc.lg0, 28, f_zk, "|Z0| / Lg0: kr = (u1 |Z0| - rg0) / Lg0")
        self.i("ZG_KR0", zc.rg0 / zc.lg0, round(zc.rg0 / zc.lg0 * 2 ** f_zk), "rg0 / Lg0, Q(F_ZK)")
        self.c("ZG_KX1", zc.zb / zc.x0, 28, 28, "|Z0| / (w0 Lg0): Lg / Lg0 = u2 |Z0| / (w0 Lg0)")
        self.c("ZG_RG", zc.zb, 28, 16, "|Z0| [ohm]: rg = u1 |Z0|, Q16")
        self.c("ZG_LG", zc.zb / zc.w0, 28, 24, "|Z0| / w0 [H]: Lg = u2 |Z0| / w0, Q24")
        self.i("ZG_RG_INIT", zc.rg0, round(zc.rg0 * 2 ** 16), "the configured rg [ohm Q16]")
        self.i("ZG_LG_INIT", zc.lg0, round(zc.lg0 * 2 ** 24), "the configured Lg [H Q24]")
        # PLL
        op = facts.op
        adaptive = cfg.pll.kind.startswith("adaptive")
        phi_ref = op.phi_ref_rad if adaptive else 0.0
        self.i("PHIREF", phi_ref, round(phi_ref * bam) & U32, "phi_ref [binary angle]")
        self.c("SRF_X", bam * pl.lg_h / cfg.grid.vg_v, F["x"], 0, "SRF: 1/(Vg/Lg) to binary angle")
        self.c("SRF_V", bam / cfg.v_ref_peak_v, F["v"], 0, "SRF: 1/V_ref to binary angle")
        kp, ki = cfg.pll_gains
        self.c("KP", kp / bam, 0, F["u1"], "PLL Kp [rad/s per rad]")
        self.c("KI_TS", ki * ts / bam, 0, F["u1"], "PLL Ki Ts [rad/s per rad]")
        self.i("U1_FF", w0 if cfg.pll.feedforward else 0.0,
               round((w0 if cfg.pll.feedforward else 0.0) * 2 ** F["u1"]), "u1 feed-forward [rad/s]")
        self.i("U1_MAX", 2 * w0, round(2 * w0 * 2 ** F["u1"]), "u1 upper clamp [rad/s]")
        self.c("DTH", ts * bam, F["u1"], 0, "Ts in binary angle per rad/s")
        self.c("FHAT_TH", 1.0 / (2 * math.pi), F["th"], 16, "theta_hat[0] to Hz Q16")
        self.c("FHAT_U1", 1.0 / (2 * math.pi), F["u1"], 16, "PLL frequency (feed-forward + integrator) to Hz Q16")
        self.c("VG_X", pl.lg_h * h_inv, F["x"] - 1, 16,
               "Lg |x_hat| / |H_dc(w0)| to V Q16 (input: |x_hat| in Q(F_x - 1))")
        # state machine and protection
        st = cfg.startup
        n_period = round(1.0 / (cfg.grid.f_hz * ts))
        n_init = (n_period * max(1, round(st.init_s * cfg.grid.f_hz)) if st.calibrate else round(st.init_s / ts))
        self.i("N_INIT", n_init * ts, n_init, "samples in INIT (whole nominal periods when calibrating)")
        self.i("CALIBRATE", float(st.calibrate), int(st.calibrate),
               "1: measure the converter-current zero codes in INIT")
        self.i("N_LOST", st.lost_lock_s, max(1, round(st.lost_lock_s / ts)), "samples out of lock before FAULT")
        self.i("LOST_TOL", st.lost_lock_deg, round(math.radians(st.lost_lock_deg) * bam),
               "loss of lock beyond [binary angle]")
        self.i("N_LOCK", st.lock_hold_s, round(st.lock_hold_s / ts), "samples of lock before RUN")
        n_lock = round(st.lock_hold_s / ts)
        lock_peak = round(math.radians(st.lock_peak_deg) * bam)
        # the window's sum of e >> LOCK_SHIFT stays within int32: N_LOCK x LOCK_PEAK < 2^(31 + shift)
        lock_shift = max(0, (n_lock * lock_peak).bit_length() - 31)
        self.i("LOCK_PEAK", st.lock_peak_deg, min(lock_peak, 2 ** 31 - 1),
               "SYNC: |e| within this all along the lock window [binary angle]")
        self.i("LOCK_SHIFT", float(lock_shift), lock_shift, "SYNC: the lock window sums e >> LOCK_SHIFT")
        self.i("LOCK_SUM_TOL", st.lock_tol_deg * n_lock,
               round(math.radians(st.lock_tol_deg) * bam * n_lock / 2 ** lock_shift),
               "SYNC: locked when |the window's sum| <= this (the mean within lock_tol_deg) [binary angle / "
               "2^LOCK_SHIFT]")
        self.i("F_NOM_Q16", cfg.grid.f_hz, round(cfg.grid.f_hz * 65536), "nominal frequency [Hz Q16]")
        f_lo, f_hi, v_lo, v_hi = estimate_bounds(cfg)
        self.i("F_LO_Q16", f_lo, round(f_lo * 65536), "estimates in bounds: f_hat above [Hz Q16]")
        self.i("F_HI_Q16", f_hi, round(f_hi * 65536), "estimates in bounds: f_hat below [Hz Q16]")
        self.i("VG_LO_Q16", v_lo, round(v_lo * 65536), "estimates in bounds: Vg_hat above [V Q16]")
        self.i("VG_HI_Q16", v_hi, round(v_hi * 65536), "estimates in bounds: Vg_hat below [V Q16]")
        self.i("N_SYNC", st.sync_timeout_s, max(1, round(st.sync_timeout_s / ts)),
               "samples in SYNC before it restarts")
        self.i("SYNC_TRIES", st.sync_tries, st.sync_tries, "synchronisation attempts before FAULT sync_failed")
        self.i("V_MAX", cfg.protection.v_max_v, round(cfg.protection.v_max_v * 2 ** F["v"]), "PCC over-voltage [V]")
        self.i("V_MIN", cfg.protection.v_min_v, round(cfg.protection.v_min_v * 2 ** F["v"]), "PCC under-voltage [V]")
        self.i("V_SHORT", cfg.protection.v_short_v, round(cfg.protection.v_short_v * 2 ** F["v"]),
               "PCC collapse: instant trip below [V]")
        # the per-sample trips on |v|^2 by its high word (one 32-bit comparison; 1/64 V^2 at F_V = 19)
        self.i("SQ_V_MAX", cfg.protection.v_max_v, (self.k("V_MAX") + 1) ** 2 >> 32,
               "PCC over-voltage: |v|^2 high word above this [V^2 Q(2 F_V - 32)]")
        self.i("SQ_V_SHORT", cfg.protection.v_short_v, -(-(self.k("V_SHORT") ** 2) >> 33),
               "PCC collapse: |v|^2 / 2^33 below this [V^2 Q(2 F_V - 33)]")
        self.i("N_UV", cfg.protection.v_min_s, max(1, round(cfg.protection.v_min_s / ts)),
               "samples under-voltage before FAULT")
        # current loop
        n_ramp = max(1, round(st.ramp_s / ts))
        self.i("RAMP_STEP", 1.0 / n_ramp, round(2 ** 31 / n_ramp), "reference ramp per sample Q31")
        self.set_targets(op)
        self.c("KP_I", cfg.current.kp_v_per_a, F["i"], F["u"], "current Kp [V/A]")
        self.c("KI_TS_I", cfg.current.ki_v_per_as * ts, F["i"], F["u"], "current Ki Ts [V/A]")
        self.c("WL", w0 * pl.l_h, F["i"], F["u"], "decoupling w_nom L [ohm]")
        reach = modulator_reach(cfg)
        self.i("REACH", reach, round(reach * 2 ** F["u"]), "modulator reach [V]")
        adv = 1.5 * ts * w0 if cfg.converter.delay_comp else 0.0
        self.i("ADV", adv, round(adv * bam), "output-angle advance [binary angle]")
        adv_q = self.k("ADV") * 2.0 * math.pi / 2.0 ** 32
        self.i("ADV_C31", math.cos(adv_q), min(round(math.cos(adv_q) * 2 ** 31), I32_MAX),
               "cos(advance) Q31: the output angle is the sample's rotated by it")
        self.i("ADV_S31", math.sin(adv_q), round(math.sin(adv_q) * 2 ** 31), "sin(advance) Q31")
        self.c("CCR_V", self.arr / cfg.converter.vdc_v, F["u"], 0, "timer counts per volt at the nominal Vdc")
        ccr = self.consts["CCR_V"]
        if not ccr.hi:
            raise ValueError(f"CCR_V = {ccr.value}: the compare-value gain needs the high-word form")
        self.i("CCR_K", ccr.quantised, ccr.k, "CCR_V's factor (the Vdc feed-forward scales it)")
        self.i("CCR_M", ccr.m, ccr.m, "CCR_V's left shift")
        self.i("KG0", ccr.quantised, ccr.k >> 1, "the compare-value gain at the nominal Vdc: CCR_K / 2")
        # the voltage limit: the circle's chords at 22.5 and 45 deg (Q31), and
        # k = REACH/2 cos(pi/16) / m in Q30 as (LIM_NUM // (m >> LIM_D)) << LIM_L
        for name, ang in (("CH1", math.pi / 8), ("CH2", math.pi / 4)):
            self.i(f"{name}_C31", math.cos(ang), round(math.cos(ang) * 2 ** 31), f"cos {math.degrees(ang):g} deg Q31")
            self.i(f"{name}_S31", math.sin(ang), round(math.sin(ang) * 2 ** 31), f"sin {math.degrees(ang):g} deg Q31")
        r2c = self.k("REACH") / 2.0 * math.cos(math.pi / 16)
        lim_l = 14
        lim_d = max(0, math.ceil(math.log2(r2c) + 30 - lim_l - 32 + 1e-9))
        lim_num = math.floor(r2c * 2.0 ** (30 - lim_l - lim_d))
        if lim_num >= 2 ** 32 or r2c / 2 ** lim_d < 2 ** 12:
            raise ValueError(f"the voltage limit's division: REACH = {self.k('REACH')} gives no 32-bit form")
        self.i("LIM_L", lim_l, lim_l, "voltage limit: the quotient's left shift to Q30")
        self.i("LIM_D", lim_d, lim_d, "voltage limit: the divisor is |u|/2 >> LIM_D")
        self.i("LIM_NUM", r2c, lim_num, "voltage limit: REACH/2 cos(pi/16) 2^(30 - LIM_L - LIM_D)")
        self.i("VDC_FLOOR_Q16", cfg.converter.vdc_floor_v, round(cfg.converter.vdc_floor_v * 65536),
               "the feed-forward divides by at least this Vdc [V Q16]")
        self.i("ARR", self.arr, self.arr, "TIM1 auto-reload (counts)")
        self.i("MINMAX", 1.0 if cfg.converter.modulation == "minmax" else 0.0,
               1 if cfg.converter.modulation == "minmax" else 0, "min-max zero-sequence injection")
        self.i("ADAPTIVE", float(adaptive), int(adaptive), "1: adaptive PLL, 0: conventional")
        atan = detector_of(cfg.pll.kind) == "atan"
        self.i("ATAN", float(atan), int(atan), "1: ATAN detector, 0: SRF")
        # the baselines' detectors (pll_codegen.detectors)
        kind = cfg.pll.kind
        self.i("DDSRF", float(kind == "ddsrf"), int(kind == "ddsrf"), "1: the DDSRF's decoupled positive sequence "
               "into the detector")
        self.i("DSOGI", float(kind == "dsogi"), int(kind == "dsogi"), "1: the DSOGI's positive sequence into the "
               "detector")
        det = detector_constants(cfg)
        self.q32("DDSRF_KF", det.kf, "DDSRF: the decoupling low-pass's factor 1 - exp(-w0 Ts / sqrt 2)")
        self.c("SOGI_TS", ts, F["u1"], 32, "DSOGI: w' Ts, w' = u1 [rad/s] into a Q32 factor")
        self.c("SOGI_KTS", det.sogi_k * ts, F["u1"], 32, "DSOGI: k w' Ts into a Q32 factor")
        self.i("SOGI_GR", det.g.real, round(det.g.real * 2 ** 31), "DSOGI: e^(-j w0 Ts) / 2, real part (Q31)")
        self.i("SOGI_GI", det.g.imag, round(det.g.imag * 2 ** 31), "DSOGI: e^(-j w0 Ts) / 2, imaginary part (Q31)")

    def targets(self, op: OperatingPoint) -> tuple[int, int, int]:
        """Integer references for an operating point: (id, iq [F_i], phi_ref [bam]); the
        constants (the rated ones, ``ID_REF`` and ``IQ_REF``) stay as they are."""
        F = self.F
        bam = 2.0 ** 32 / (2.0 * math.pi)
        adaptive = self.cfg.pll.kind.startswith("adaptive")
        phi = op.phi_ref_rad if adaptive else 0.0
        return (round(op.i_ref[0] * 2 ** F["i"]), round(op.i_ref[1] * 2 ** F["i"]), round(phi * bam) & U32)

    def set_targets(self, op: OperatingPoint) -> tuple[int, int, int]:
        """:meth:`targets`, and the constants ``ID_REF``, ``IQ_REF`` set to them (the
        constructor does it for the rated power; a run at another power must use
        :meth:`targets`: these parameters are shared by every user of the configuration)."""
        t = self.targets(op)
        self.i("ID_REF", op.i_ref[0], t[0], f"d current reference at {op.p_w:g} W [A]")
        self.i("IQ_REF", op.i_ref[1], t[1], f"q current reference at {op.p_w:g} W [A]")
        return t

    def c(self, name, value, fx, fo, doc):
        """A constant multiplied into a Q(fx) value to give Q(fo).

        Preferred: the "hi" form, the rounded high word of the product (one SMMULR) and a
        saturating left shift by ``m`` when the constant does not fit below 2^31 at
        ``frac = fo + 32 - fx`` (``m <= HI_MAX_M``, so at most that many low bits of the
        result are given up), provided it quantises to within ``HI_MAX_REL`` relative
        error. Else the wide form: int64 product, rounding shift by ``n``, saturation."""
        if value != 0:
            for m in range(self.HI_MAX_M + 1):
                frac = fo + 32 - fx - m
                k = round(value * 2.0 ** frac)
                if abs(k) < 1 << 31:
                    if abs(k * 2.0 ** -frac - value) <= self.HI_MAX_REL * abs(value):
                        self.consts[name] = Const(name, value, k, 32, frac, doc, True, m)
                        return
                    break
        if value == 0:
            k, frac = 0, max(0, fo - fx)        # a zero product: any shift that is not a left one
        else:
            frac = 30 - math.ceil(math.log2(abs(value)))   # |k| < 2**30
        n = fx + frac - fo
        if n > 62:
            frac -= n - 62
            n = 62
        if n < 0:
            raise ValueError(f"constant {name} = {value}: formats Q{fx} -> Q{fo} need a left shift")
        k = round(value * 2.0 ** frac)
        self.consts[name] = Const(name, value, k, n, frac, doc)

    def q31(self, name, value, doc):
        k = min(round(value * 2 ** 31), I32_MAX)
        self.consts[name] = Const(name, value, k, 31, 31, doc)

    def q32(self, name, value, doc):
        """A factor in [0, 1/2) for pllc_mulhr: ``k = value * 2^32`` (Q32 in an int32)."""
        k = round(value * 2 ** 32)
        if not 0 <= k <= I32_MAX:
            raise ValueError(f"constant {name} = {value}: outside [0, 1/2), not a Q32 factor in an int32")
        self.consts[name] = Const(name, value, k, 32, 32, doc, True, 0)

    def i(self, name, value, k, doc):
        k = int(k)
        if not -(1 << 31) <= k <= U32:
            raise ValueError(f"integer constant {name} = {k} (real value {value}) does not fit 32 bits: "
                             "the range analysis gave a format too narrow for it")
        self.ints[name] = Int(name, value, k, doc)

    def k(self, name) -> int:
        return self.ints[name].k


_PARAMS: OrderedDict[Config, FixedParams] = OrderedDict()
_PARAMS_SIZE = 256


def params_for(cfg: Config, ranges: dict[str, SignalRange] | None = None, *,
               facts: Facts | None = None) -> FixedParams:
    """The quantised parameters of ``cfg``, made once and kept per configuration.

    ``ranges``: the Q formats (:func:`pll_codegen.ranges.analyse`, a range file's). Without
    them: the parameters made for ``cfg`` before in this process (by
    :func:`pll_codegen.design.design_for`, say), else the formats of the configuration's range
    file, :func:`pll_codegen.range_file.formats_for`, which raises
    :class:`~pll_codegen.range_file.RangesUnavailable` rather than simulate unless the process
    opted in (:func:`pll_codegen.range_file.analyse_when_missing`).
    """
    p = _PARAMS.get(cfg)
    if ranges is None:
        if p is not None:
            _PARAMS.move_to_end(cfg)
            return p
        ranges = formats_for(cfg)
    elif p is not None and p.formats == ranges:
        _PARAMS.move_to_end(cfg)
        return p
    p = FixedParams(cfg, ranges, facts)
    _PARAMS[cfg] = p
    if len(_PARAMS) > _PARAMS_SIZE:
        _PARAMS.popitem(last=False)
    return p
