"""The fixed-point runtime ``pllc_fixed.h`` against its Python mirror, float64 and the ARM build.

- host C (cffi, -O2 -Wall -Wextra -Werror) equals ``pll_codegen.fixedpoint`` bit for bit
  (hypothesis + edge grids + bulk random);
- the mirror (hence the C) keeps every documented overflow/rounding promise, checked
  against exact big-int arithmetic;
- sin/cos/atan2/isqrt errors against float64 / exact integers stay within the stated bounds;
- a standalone build with -fsanitize=undefined,address (and one with -DPLLC_PORTABLE)
  runs edge cases and a random sweep with no report, and prints what the mirror computes;
- arm-none-eabi-gcc compiles it cleanly with the firmware flags, instruction counts stay
  under generous bounds, no library calls, and (with unicorn) the ARM code computes the
  same bits as the mirror.
"""
from __future__ import annotations

import itertools
import math
import random
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from host_sim.cbuild import build_cffi, build_exe
# the wrapper table, its C and the ARM runner are shared with bench/bench_fixed_runtime.py
from host_sim.fixed_runtime import (ARM_CC, ARM_FLAGS, MIRROR, RUNTIME, SPEC, WRAP_DEFS, WRAP_SRC,
                                    WRAPPERS, arm_elf, arm_machine)
from pll_codegen import fixedpoint as fx

HEADER = RUNTIME / "pllc_fixed.h"
STRICT = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-Wconversion",
          "-Wsign-conversion", "-Wshadow", "-Wstrict-prototypes", "-Wmissing-prototypes"]
ARM_OBJDUMP = shutil.which("arm-none-eabi-objdump")

# host-only helpers: tables, batches for bulk comparison, float64 error sweeps
HOST_CDEF = WRAP_DEFS + """
const int32_t *w_sin_table(void);
const uint32_t *w_atan_table(void);
const uint32_t *w_hyp_table(void);
void b_sincos(const uint32_t *a, int32_t *s, int32_t *c, size_t n);
void b_atan2(const int32_t *y, const int32_t *x, uint32_t *out, size_t n);
void b_isqrt(const uint64_t *x, uint32_t *out, size_t n);
void sweep_sincos(uint32_t start, uint32_t step, uint32_t n, double *st);
double sweep_atan2_ratio(int32_t x, int32_t y0, int32_t y1, int32_t step, int octant);
"""
HOST_SRC = WRAP_SRC + r"""
#include <math.h>
#include <stddef.h>
const int32_t *w_sin_table(void) { return pllc_sin_table_q30_; }
const uint32_t *w_atan_table(void) { return pllc_atan_table_bam32_; }
const uint32_t *w_hyp_table(void) { return pllc_hyp_table_q30_; }
void b_sincos(const uint32_t *a, int32_t *s, int32_t *c, size_t n)
{ for (size_t k = 0; k < n; k++) pllc_sincos_q30(a[k], &s[k], &c[k]); }
void b_atan2(const int32_t *y, const int32_t *x, uint32_t *out, size_t n)
{ for (size_t k = 0; k < n; k++) out[k] = pllc_atan2_bam32(y[k], x[k]); }
void b_isqrt(const uint64_t *x, uint32_t *out, size_t n)
{ for (size_t k = 0; k < n; k++) out[k] = pllc_isqrt64(x[k]); }
/* st: max |sin err|, max |cos err| [Q30 LSB], min and max output, over a = start + k step */
void sweep_sincos(uint32_t start, uint32_t step, uint32_t n, double *st)
{
    const double w = 6.283185307179586476925286766559 / 4294967296.0;
    double es = 0.0, ec = 0.0, lo = 0.0, hi = 0.0;
    uint32_t a = start;
    for (uint32_t k = 0; k < n; k++, a += step) {
        int32_t s, c;
        pllc_sincos_q30(a, &s, &c);
        const double th = w * (double)a;
        const double e1 = fabs((double)s - ldexp(sin(th), 30)), e2 = fabs((double)c - ldexp(cos(th), 30));
        if (e1 > es) es = e1;
        if (e2 > ec) ec = e2;
        if (s < lo) lo = s;
        if (c < lo) lo = c;
        if (s > hi) hi = s;
        if (c > hi) hi = c;
    }
    st[0] = es; st[1] = ec; st[2] = lo; st[3] = hi;
}
/* max |atan2 err| [bam32 LSB] over (x, y), y = y0, y0 + step, ... <= y1, mapped to one of 8 octants */
double sweep_atan2_ratio(int32_t x, int32_t y0, int32_t y1, int32_t step, int octant)
{
    double emax = 0.0;
    for (int64_t y = y0; y <= y1; y += step) {
        int32_t u = x, v = (int32_t)y, t;
        if (octant & 1) { t = u; u = v; v = t; }
        if (octant & 2) u = -u;
        if (octant & 4) v = -v;
        const uint32_t a = pllc_atan2_bam32(v, u);
        double e = (double)a - atan2((double)v, (double)u) * 2147483648.0 / 3.14159265358979323846;
        e = fmod(e + 6442450944.0, 4294967296.0) - 2147483648.0;   /* wrap to [-2^31, 2^31) */
        if (fabs(e) > emax) emax = fabs(e);
    }
    return emax;
}
"""

# --- edge values and strategies ----------------------------------------------------------
I32_MIN, I32_MAX, I64_MIN, I64_MAX = fx.INT32_MIN, fx.INT32_MAX, fx.INT64_MIN, fx.INT64_MAX
U32_MAX, U64_MAX = fx.UINT32_MAX, fx.UINT64_MAX
E_I32 = [I32_MIN, I32_MIN + 1, -(1 << 30) - 1, -(1 << 30), -65537, -3, -2, -1, 0, 1, 2, 3, 65535,
         1 << 30, (1 << 30) + 1, I32_MAX - 1, I32_MAX]
E_I64 = sorted({I64_MIN, I64_MIN + 1, -(1 << 62), -(1 << 32) - 1, -(1 << 31) - 1, -(1 << 31), -(1 << 31) + 1,
                -3, -2, -1, 0, 1, 2, 3, (1 << 31) - 1, 1 << 31, 1 << 32, (1 << 32) + (1 << 31), 1 << 62,
                (1 << 62) + 1, I64_MAX - 1, I64_MAX})
E_ANGLE = sorted({(b + o) & U32_MAX for b in (0, 1 << 23, 1 << 24, 3 << 23, 1 << 29, 1 << 30, 1 << 31,
                                               3 << 30, (1 << 32) - (1 << 23))
                  for o in (-2, -1, 0, 1, 2)})
E_U32 = sorted(set(E_ANGLE) | {0, 1, 2, 3, 65535, 65536, 65537, (1 << 31) - 1, 1 << 31, (1 << 31) + 65535,
                               U32_MAX - 1, U32_MAX})
E_U64 = sorted({0, 1, 2, 3, 4, (1 << 32) - 1, 1 << 32, (1 << 62) - 1, 1 << 62, (1 << 63) - 1, 1 << 63,
                (U32_MAX ** 2) - 1, U32_MAX ** 2, U32_MAX ** 2 + 1, (65535 << 16) ** 2, U64_MAX - 1, U64_MAX}
               | {k * k + j for k in (65535, 65536, 1 << 31, 3037000499, 3037000500) for j in (-1, 0, 1)})
SHIFT_RANGE = {"mul_q_fits": (0, 62), "sat_shl64": (0, 63), "rshr_sat32_var": (1, 62), "conv_q": (0, 31),
               "sat_bits": (1, 32), "shl_ssat": (0, 30), "rshr32": (0, 31), "shl_sat32": (0, 31), "asr32": (0, 31), "rshr64_b": (0, 62),
               "rshr_sat32_b": (0, 62)}


def _ints(lo, hi, edges):
    return st.one_of(st.sampled_from(edges), st.integers(lo, hi),
                     st.integers(0, 63).flatmap(lambda k: st.integers(max(lo, -(1 << k)), min(hi, 1 << k))))


S_TYPE = {"int32_t": _ints(I32_MIN, I32_MAX, E_I32), "int64_t": _ints(I64_MIN, I64_MAX, E_I64),
          "uint32_t": _ints(0, U32_MAX, E_U32), "uint64_t": _ints(0, U64_MAX, E_U64)}
E_TYPE = {"int32_t": E_I32, "int64_t": E_I64, "uint32_t": E_U32, "uint64_t": E_U64}


def _shift_range(name):
    return SHIFT_RANGE.get(name, (0, 63))


def _frac_args():
    return st.one_of(st.sampled_from(E_U32[1:]), st.integers(1, U32_MAX)).flatmap(
        lambda d: st.tuples(st.one_of(st.just(d), st.just(d - 1), st.integers(0, d)), st.just(d)))


def args_strategy(name):
    if name == "frac_q31":
        return _frac_args()
    lo, hi = _shift_range(name)
    return st.tuples(*[st.integers(lo, hi) if t == "unsigned" else S_TYPE[t] for t, _ in SPEC[name][2]])


def edge_args(name):
    """Deterministic grid: every combination of edge values (shifts: ends and middles)."""
    if name == "frac_q31":
        return [(n, d) for d in E_U32 if d for n in {0, 1, d >> 1, d - 1, d} if n <= d]
    lo, hi = _shift_range(name)
    shifts = sorted({lo, lo + 1, 15, 16, 30, 31, 32, 33, hi - 1, hi} & set(range(lo, hi + 1)))
    cols = [shifts if t == "unsigned" else E_TYPE[t] for t, _ in SPEC[name][2]]
    return list(itertools.product(*cols))


# --- builds ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def host():
    return build_cffi(HOST_CDEF, HOST_SRC, name="pllc_fixed", include_dirs=[RUNTIME],
                      extra_compile_args=["-O2", "-Wall", "-Wextra", "-Werror"], extra_link_args=["-lm"])


@pytest.fixture(scope="module")
def lib(host):
    return host[1]


def call_c(host, name, args):
    ffi, lib = host
    if name == "sincos_q30":
        s, c = ffi.new("int32_t *"), ffi.new("int32_t *")
        lib.w_sincos_q30(args[0], s, c)
        return s[0], c[0]
    return getattr(lib, "w_" + name)(*args)


# --- 1. host C == Python mirror, bit for bit ----------------------------------------------
ALL_NAMES = [w[0] for w in WRAPPERS] + ["sincos_q30"]


@pytest.mark.parametrize("name", ALL_NAMES)
def test_c_equals_mirror_edges(host, name):
    cases = edge_args("sin_q30") if name == "sincos_q30" else edge_args(name)
    bad = [(a, call_c(host, name, a), MIRROR[name](*a)) for a in cases if call_c(host, name, a) != MIRROR[name](*a)]
    assert not bad, f"{name}: {len(bad)} of {len(cases)} edge cases differ, e.g. {bad[:3]}"


@pytest.mark.parametrize("name", ALL_NAMES)
def test_c_equals_mirror_hypothesis(host, name):
    strat = args_strategy("sin_q30" if name == "sincos_q30" else name)

    @settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)
    @given(strat)
    def check(args):
        assert call_c(host, name, args) == MIRROR[name](*args)

    check()


def test_c_equals_mirror_bulk(host):
    """20 000 random angles / vectors / radicands through the batch loops."""
    ffi, lib = host
    rng = random.Random(1)
    n = 20000
    ang = np.array([rng.getrandbits(32) for _ in range(n)], dtype=np.uint32)
    s, c = np.empty(n, np.int32), np.empty(n, np.int32)
    lib.b_sincos(ffi.from_buffer("uint32_t[]", ang), ffi.from_buffer("int32_t[]", s),
                 ffi.from_buffer("int32_t[]", c), n)
    assert [fx.sincos_q30(int(a)) for a in ang] == list(zip(s.tolist(), c.tolist()))

    yx = [(rng.randint(I32_MIN, I32_MAX) >> rng.randint(0, 31), rng.randint(I32_MIN, I32_MAX) >> rng.randint(0, 31))
          for _ in range(n)]
    y = np.array([v[0] for v in yx], np.int32)
    x = np.array([v[1] for v in yx], np.int32)
    out = np.empty(n, np.uint32)
    lib.b_atan2(ffi.from_buffer("int32_t[]", y), ffi.from_buffer("int32_t[]", x), ffi.from_buffer("uint32_t[]", out), n)
    assert [fx.atan2_bam32(a, b) for a, b in yx] == out.tolist()

    xs = np.array([rng.getrandbits(64) >> rng.randint(0, 63) for _ in range(n)], np.uint64)
    r = np.empty(n, np.uint32)
    lib.b_isqrt(ffi.from_buffer("uint64_t[]", xs), ffi.from_buffer("uint32_t[]", r), n)
    assert [math.isqrt(int(v)) for v in xs] == r.tolist()


def test_tables_equal_and_version(host):
    ffi, lib = host
    assert list(ffi.unpack(lib.w_sin_table(), 256)) == list(fx.SIN_TABLE_Q30)
    assert list(ffi.unpack(lib.w_atan_table(), 257)) == list(fx.ATAN_TABLE_BAM32)
    assert list(ffi.unpack(lib.w_hyp_table(), 257)) == list(fx.HYP_TABLE_Q30)
    assert all(b > a for a, b in zip(fx.HYP_TABLE_Q30, fx.HYP_TABLE_Q30[1:]))   # pllc_mag_ratio_ needs it
    assert fx.SIN_TABLE_Q30[64] == 1 << 30 and fx.SIN_TABLE_Q30[192] == -(1 << 30)
    assert fx.ATAN_TABLE_BAM32[0] == 0 and fx.ATAN_TABLE_BAM32[256] == 1 << 29
    assert all(b > a for a, b in zip(fx.ATAN_TABLE_BAM32, fx.ATAN_TABLE_BAM32[1:]))  # pllc_atan2 needs it
    assert lib.w_version() == fx.FIXED_VERSION
    m = re.search(r"#define PLLC_PI_Q29 INT32_C\((\d+)\)", HEADER.read_text())
    assert m and int(m.group(1)) == fx.PI_Q29


def test_header_strict_c99_host():
    """The header alone under -std=c99 -pedantic and extra warnings (generated code may use them)."""
    build_exe(WRAP_SRC, name="strict_host", args=["-c", "-O2", *STRICT], include_dirs=[RUNTIME], suffix=".o")


# --- 2. documented rounding and overflow behaviour, against exact big-int arithmetic ------
def _clamp(v, lo, hi):
    return max(lo, min(hi, v))


def _round_half_up(num, n):          # floor(num / 2**n + 1/2), exact for any Python int
    return num if n == 0 else (num + (1 << (n - 1))) >> n


EXACT = {
    "sat32": lambda x: _clamp(x, I32_MIN, I32_MAX),
    "sat_bits": lambda x, n: _clamp(x, -(1 << (n - 1)), (1 << (n - 1)) - 1),
    "add_sat32": lambda a, b: _clamp(a + b, I32_MIN, I32_MAX),
    "sub_sat32": lambda a, b: _clamp(a - b, I32_MIN, I32_MAX),
    "neg_sat32": lambda a: _clamp(-a, I32_MIN, I32_MAX),
    "add_sat64": lambda a, b: _clamp(a + b, I64_MIN, I64_MAX),
    "shl_sat32": lambda x, n: _clamp(x * 2 ** n, I32_MIN, I32_MAX),
    "rshr64": _round_half_up,
    "rshr_sat32": lambda x, n: _clamp(_round_half_up(x, n), I32_MIN, I32_MAX),
    "mul_q": lambda a, b, n: _clamp(_round_half_up(a * b, n), I32_MIN, I32_MAX),
    "mulhr": lambda a, b: _round_half_up(a * b, 32),
    "rshr32": _round_half_up,
    "shl_ssat": lambda x, m: _clamp(x, -(1 << (31 - m)), (1 << (31 - m)) - 1) * 2 ** m,
    "rshr64_b": lambda a, b, n: _round_half_up(a * b, n),
    "rshr_sat32_b": lambda a, b, n: _clamp(_round_half_up(a * b, n), I32_MIN, I32_MAX),
    "rshr64_b_top": lambda n: _round_half_up(I64_MAX - ((1 << n) >> 1), n),
    "rshr64_b_bottom": lambda n: _round_half_up(I64_MIN, n),
    "mac_sat64": lambda acc, a, b: _clamp(acc + a * b, I64_MIN, I64_MAX),
    "clz32": lambda x: 32 - x.bit_length(),
    "clz64": lambda x: 64 - x.bit_length(),
    "bam_to_s32": lambda a: (a + (1 << 31)) % (1 << 32) - (1 << 31),
    "bam_add": lambda a, d: (a + d) % (1 << 32),
    "bam_diff": lambda a, b: (a - b + (1 << 31)) % (1 << 32) - (1 << 31),
    "isqrt64": math.isqrt,
    "hypot32": lambda x, y: math.isqrt(x * x + y * y),
}


@pytest.mark.parametrize("name", sorted(EXACT))
def test_mirror_matches_exact_math(name):
    for args in edge_args(name):
        assert MIRROR[name](*args) == EXACT[name](*args), (name, args)

    @settings(max_examples=300, deadline=None, database=None)
    @given(args_strategy(name))
    def check(args):
        assert MIRROR[name](*args) == EXACT[name](*args)

    check()


def test_documented_examples_of_overflow():
    assert fx.mul_q(I32_MIN, I32_MIN, 31) == I32_MAX          # (-1)(-1) in Q31 saturates
    assert fx.mul_q(I32_MIN, I32_MIN, 0) == I32_MAX
    assert fx.mul_q(I32_MIN, I32_MAX, 62) == -1               # -0.99999... rounds half up to -1
    assert fx.rshr64(I64_MAX, 1) == 1 << 62 and fx.rshr64(I64_MIN, 63) == -1
    assert fx.mac_sat64(1 << 62, I32_MIN, I32_MIN) == I64_MAX  # 2 * 2^62 would overflow int64
    assert fx.hypot32(I32_MIN, I32_MIN) == 3037000499         # 2^63 formed in uint64
    assert fx.neg_sat32(I32_MIN) == I32_MAX and fx.sat_bits(I32_MIN, 32) == I32_MIN


def test_rshr64_b_precondition():
    """rshr64_b equals rshr64 up to the edge of its precondition; the mirror rejects beyond it."""
    for n in range(1, 64):
        top = I64_MAX - (1 << (n - 1))
        for x in (top, top - 1, I64_MIN, I64_MIN + 1, 0, -1, min(1 << 62, top), -(1 << 62)):
            assert fx.rshr64_b(x, n) == fx.rshr64(x, n), (x, n)
        with pytest.raises(ValueError):
            fx.rshr64_b(top + 1, n)
    assert fx.rshr64_b(I64_MAX, 0) == I64_MAX
    for n in range(0, 63):   # every int32 x int32 product is within the precondition for n <= 62
        for p in (I32_MIN * I32_MIN, I32_MIN * I32_MAX, I32_MAX * I32_MAX):
            assert fx.rshr64_b(p, n) == fx.rshr64(p, n)
    with pytest.raises(ValueError):
        fx.rshr64_b(I32_MIN * I32_MIN, 63)                   # 2^62 + 2^62 = 2^63 overflows


def test_mirror_rejects_what_c_cannot_represent():
    for bad in (lambda: fx.sat32(1 << 63), lambda: fx.mul_q(1 << 31, 1, 0), lambda: fx.rshr64(1, 64),
                lambda: fx.sat_bits(1, 0), lambda: fx.sin_q30(-1), lambda: fx.frac_q31(2, 1),
                lambda: fx.frac_q31(0, 0), lambda: fx.isqrt64(1 << 64)):
        with pytest.raises(ValueError):
            bad()


@settings(max_examples=500, deadline=None, database=None)
@given(_frac_args())
def test_frac_q31_bound(nd):
    n, d = nd
    r, exact = fx.frac_q31(n, d), (n << 31) // d
    assert exact - fx.FRAC_Q31_MAX_ERR_LSB <= r <= exact and 0 <= r <= I32_MAX


@settings(max_examples=500, deadline=None, database=None)
@given(S_TYPE["uint64_t"])
def test_isqrt64_exact_and_bounded_corrections(x):
    r, k1, k2, k3 = fx._isqrt64_steps(x)
    assert r == math.isqrt(x)
    assert k1 <= 1 and k2 <= 1 and k3 <= 1      # the while loops run at most once: bounded WCET


def test_isqrt64_corrections_edges():
    for x in E_U64 + [(1 << 64) - (1 << k) for k in range(64)] + [1 << k for k in range(64)]:
        r, *ks = fx._isqrt64_steps(x)
        assert r == math.isqrt(x) and max(ks) <= 1, x


# --- 3. float64 accuracy -----------------------------------------------------------------
def test_sin_cos_error_bound(host):
    """Dense sweep (every 509th angle, 8.4 M points) plus unit-step windows around the worst points."""
    ffi, lib = host
    stats = ffi.new("double[4]")
    worst = [0.0, 0.0]
    windows = [(0, 509, (1 << 32) // 509 + 1)] + [
        ((b - (1 << 16)) & U32_MAX, 1, 1 << 17) for b in (1 << 23, (1 << 32) - (1 << 23), (1 << 31) + (1 << 23),
                                                          (1 << 31) - (1 << 23), (1 << 30) + (1 << 23))]
    for start, step, n in windows:
        lib.sweep_sincos(start, step, n, stats)
        worst = [max(worst[0], stats[0]), max(worst[1], stats[1])]
        assert -(1 << 30) <= stats[2] and stats[3] <= 1 << 30     # |result| <= 1.0: products stay < 2^61
    print(f"\nsin/cos max error: {worst[0]:.2f} / {worst[1]:.2f} Q30 LSB "
          f"(bound {fx.SIN_MAX_ERR_LSB}, {fx.SIN_MAX_ERR_LSB / 2**30:.2e})")
    assert max(worst) <= fx.SIN_MAX_ERR_LSB
    assert max(worst) >= 0.97 * fx.SIN_MAX_ERR_LSB, "bound no longer tight: update the docs"
    assert fx.sin_q30(0) == 0 and fx.cos_q30(0) == 1 << 30 and fx.sin_q30(1 << 30) == 1 << 30
    assert fx.cos_q30(1 << 31) == -(1 << 30) and fx.sin_q30(3 << 30) == -(1 << 30)


def test_mag32_error_bound(host):
    """pllc_mag32 (and the magnitude of pllc_atan2_mag_bam32) against the exact hypot: a dense
    ratio sweep at full scale, small magnitudes, random points and the corners."""
    _, lib = host
    worst = 0.0

    def rel(y, x):
        """relative error beyond the half LSB of the integer result"""
        exact = math.hypot(x, y)
        return max(0.0, abs(lib.w_mag32(y, x) - exact) - 0.5) / exact

    for k in range(0, 1 << 16):
        y = (k * I32_MAX) >> 16
        worst = max(worst, rel(y, I32_MAX), rel(-y, I32_MIN), rel(I32_MAX, -y))
    for y in range(0, 1001):
        worst = max(worst, rel(y, 1000))
    rng = random.Random(17)
    for _ in range(20000):
        y = rng.randint(I32_MIN, I32_MAX) >> rng.randint(0, 31)
        x = rng.randint(I32_MIN, I32_MAX) >> rng.randint(0, 31)
        if x or y:
            worst = max(worst, rel(y, x))
    print(f"\nmag32 max relative error (beyond the result's half LSB): {worst:.3e} "
          f"(bound {fx.MAG_MAX_REL_ERR:.3e})")
    assert worst <= fx.MAG_MAX_REL_ERR
    assert worst >= 0.2 * fx.MAG_MAX_REL_ERR, "bound far from tight: update the docs"
    assert lib.w_mag32(0, 0) == 0 and lib.w_mag32(0, -7) == 7 and lib.w_mag32(I32_MIN, 0) == 1 << 31


def test_atan2_error_bound(host):
    ffi, lib = host
    worst = 0.0
    for octant in range(8):
        # fine ratio sweep at full scale, and coarser ones at small magnitudes
        worst = max(worst, lib.sweep_atan2_ratio(I32_MAX, 0, I32_MAX, 1021 + octant, octant))
        worst = max(worst, lib.sweep_atan2_ratio(-I32_MAX if octant & 2 else I32_MAX, 0, I32_MAX, 65537, octant))
        worst = max(worst, lib.sweep_atan2_ratio(46341, 0, 46341, 1, octant))
        worst = max(worst, lib.sweep_atan2_ratio(1000, 0, 1000, 1, octant))
    rng = random.Random(7)
    for _ in range(20000):
        y = rng.randint(I32_MIN, I32_MAX) >> rng.randint(0, 31)
        x = rng.randint(I32_MIN, I32_MAX) >> rng.randint(0, 31)
        if x or y:
            e = fx.atan2_bam32(y, x) - math.atan2(y, x) * 2**31 / math.pi
            worst = max(worst, abs((e + 2**31) % 2**32 - 2**31))
    print(f"\natan2 max error: {worst:.1f} bam32 LSB = {worst * math.pi / 2**31:.3e} rad "
          f"= {worst * 180 / 2**31:.2e} deg (bound {fx.ATAN2_MAX_ERR_LSB})")
    assert worst <= fx.ATAN2_MAX_ERR_LSB
    assert worst >= 0.97 * fx.ATAN2_MAX_ERR_LSB, "bound no longer tight: update the docs"


def test_atan2_special_values(lib):
    q = 1 << 30
    cases = {(0, 0): 0, (0, 5): 0, (0, I32_MAX): 0, (0, I32_MIN): 2 * q, (0, -1): 2 * q,
             (1, 0): q, (I32_MAX, 0): q, (I32_MIN, 0): 3 * q, (-1, 0): 3 * q}
    for (y, x), want in cases.items():
        assert lib.w_atan2_bam32(y, x) == fx.atan2_bam32(y, x) == want, (y, x)
    for y, x, want in [(1, 1, 0.5), (I32_MIN, I32_MIN, 2.5), (I32_MAX, I32_MIN, 1.5), (I32_MIN, I32_MAX, 3.5)]:
        e = fx.atan2_bam32(y, x) - want * q
        assert abs((e + 2**31) % 2**32 - 2**31) <= fx.ATAN2_MAX_ERR_LSB, (y, x)
    # exact antisymmetry in y (the reflections are exact)
    for y, x in [(123456, 789), (-5, -7), (I32_MAX, 3), (1, I32_MIN)]:
        assert (fx.atan2_bam32(y, x) + fx.atan2_bam32(-y, x)) % 2**32 == 0


# --- 4. sanitizers: a standalone harness --------------------------------------------------
_PARSE = {"int": "(int)strtol", "int32_t": "(int32_t)strtol", "int64_t": "(int64_t)strtoll", "uint32_t": "(uint32_t)strtoul",
          "uint64_t": "(uint64_t)strtoull", "unsigned": "(unsigned)strtoul"}
_PRINT = {"int": ("%d", "int"), "int32_t": ("%ld", "long"), "int64_t": ("%lld", "long long"), "uint32_t": ("%lu", "unsigned long"),
          "uint64_t": ("%llu", "unsigned long long"), "unsigned": ("%u", "unsigned")}


def _harness_source():
    cases = []
    for name, ret, params, _, _ in WRAPPERS:
        args = ", ".join(f"{_PARSE[t]}(tok[{i + 1}], NULL, 10)" for i, (t, _) in enumerate(params))
        fmt, cast = _PRINT[ret]
        cases.append(f'    if (!strcmp(tok[0], "{name}")) {{\n'
                     f'        printf("{fmt}\\n", ({cast})w_{name}({args}));\n        continue;\n    }}')
    return WRAP_SRC + r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
static uint64_t rs = 88172645463325252ull;
static uint64_t rnd(void) { rs ^= rs << 13; rs ^= rs >> 7; rs ^= rs << 17; return rs; }
static int64_t r64(void)     /* random magnitude, either sign, no overflow in the making */
{
    const uint64_t u = rnd() >> (rnd() & 63);
    int64_t v;
    memcpy(&v, &u, 8);
    return (rnd() & 1) ? v : -(v / 2) - 1;
}
static int32_t r32(void) { return (int32_t)(r64() >> 32); }
static uint32_t ru32(void) { return (uint32_t)(rnd() >> (rnd() & 31)); }
static uint64_t sweep(unsigned long n)
{
    uint64_t acc = 0;
    for (unsigned long k = 0; k < n; k++) {
        const int64_t x = r64(), z = r64();
        const int32_t a = r32(), b = r32();
        const uint32_t u = ru32(), v = (uint32_t)rnd();
        const unsigned s = (unsigned)(rnd() & 63);
        int32_t sn, cs;
        acc += (uint64_t)w_sat32(x) + (uint64_t)w_sat_bits(a, 1u + s % 32u) + (uint64_t)w_add_sat32(a, b);
        acc += (uint64_t)w_sub_sat32(a, b) + (uint64_t)w_neg_sat32(a) + (uint64_t)w_add_sat64(x, z);
        acc += (uint64_t)w_shl_sat32(a, s % 32u) + (uint64_t)w_rshr64(x, s) + (uint64_t)w_rshr_sat32(x, s);
        acc += (uint64_t)w_mul_q(a, b, s) + (uint64_t)w_mul_q15(a, b) + (uint64_t)w_mul_q31(a, b);
        acc += (uint64_t)w_mac_sat64(x, a, b) + w_clz32(u) + w_clz64((uint64_t)x);
        acc += (uint64_t)w_bam_to_s32(v) + w_bam_add(v, a) + (uint64_t)w_bam_diff(u, v);
        w_sincos_q30(v, &sn, &cs);
        acc += (uint64_t)sn + (uint64_t)cs + w_atan2_bam32(a, b) + w_atan2_bam32(a >> (s % 32u), b);
        acc += (uint64_t)w_frac_q31(u < v ? u : v, u < v ? v : (u ? u : 1u));
        acc += w_isqrt64(rnd() >> s) + w_hypot32(a, b);
    }
    return acc;
}
int main(int argc, char **argv)
{
    char line[512];
    char *tok[8];
    printf("sweep %llu\n", (unsigned long long)sweep(argc > 1 ? strtoul(argv[1], NULL, 10) : 0ul));
    while (fgets(line, sizeof line, stdin)) {
        int nt = 0;
        for (char *p = strtok(line, " \n"); p && nt < 8; p = strtok(NULL, " \n")) tok[nt++] = p;
        if (nt == 0) continue;
        if (!strcmp(tok[0], "sincos_q30")) {
            int32_t s, c;
            w_sincos_q30((uint32_t)strtoul(tok[1], NULL, 10), &s, &c);
            printf("%ld %ld\n", (long)s, (long)c);
            continue;
        }
""" + "\n".join(cases) + r"""
        fprintf(stderr, "unknown op %s\n", tok[0]);
        return 2;
    }
    return 0;
}
"""


def _harness_cases():
    rng = random.Random(3)
    cases = []
    for name in ALL_NAMES:
        base = "sin_q30" if name == "sincos_q30" else name
        cases += [(name, a) for a in edge_args(base)]
        cases += [(name, a) for _, a in _random_cases(base, rng, 300)]
    return cases


@pytest.mark.parametrize("variant", ["asan_ubsan", "ubsan_portable"])
def test_sanitized_harness(variant):
    args = {"asan_ubsan": ["-O1", "-g", "-fsanitize=undefined,address", "-fno-sanitize-recover=all",
                           "-fno-omit-frame-pointer"],
            "ubsan_portable": ["-O2", "-DPLLC_PORTABLE", "-fsanitize=undefined", "-fno-sanitize-recover=all"]}[variant]
    try:
        exe = build_exe(_harness_source(), name=f"harness_{variant}", args=[*args, "-std=c99", "-Wall", "-Wextra"],
                        include_dirs=[RUNTIME])
    except RuntimeError as err:
        if "cannot find" in str(err) and "asan" in str(err):
            pytest.skip(f"sanitizer runtime not installed: {err}")
        raise
    cases = _harness_cases()
    stdin = "".join(f"{n} {' '.join(map(str, a))}\n" for n, a in cases)
    res = subprocess.run([str(exe), "200000"], input=stdin, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "runtime error" not in res.stderr and "Sanitizer" not in res.stderr, res.stderr
    out = res.stdout.splitlines()
    assert out[0].startswith("sweep ") and len(out) == len(cases) + 1
    bad = []
    for (name, a), line in zip(cases, out[1:]):
        want = MIRROR[name](*a)
        got = tuple(map(int, line.split())) if name == "sincos_q30" else int(line)
        if got != want:
            bad.append((name, a, got, want))
    assert not bad, f"{len(bad)} of {len(cases)} differ, e.g. {bad[:3]}"


# --- 5. ARM: clean compile, instruction counts, no library calls, same bits ----------------
MAX_INSNS = {"sin_q30": 40, "cos_q30": 40, "sincos_q30": 55, "atan2_bam32": 120, "frac_q31": 40,
             "isqrt64": 130, "hypot32": 150, "mul_q15": 25, "mul_q30": 25, "mul_q31": 25, "bam_to_s32": 4,
             "add_sat32": 20, "sat32": 20, "atan2_mag_a": 100, "atan2_mag_m": 100,
             "mulhr": 3, "mulhr_shl3": 4, "ssat21": 3, "mag32": 80}        # mulhr: SMMULR, BX LR and the alignment NOP
NO_CALLS = {"mulhr", "mulhr_shl3", "shl_ssat", "ssat21", "mag32", "atan2_mag_a", "atan2_mag_m", "sin_q30", "cos_q30", "sincos_q30", "atan2_bam32", "frac_q31", "isqrt64", "hypot32", "mul_q15",
            "mul_q30", "mul_q31", "mul_q", "rshr64", "rshr_sat32", "mac_sat64", "add_sat64"}

needs_arm = pytest.mark.skipif(ARM_CC is None or ARM_OBJDUMP is None,
                               reason="arm-none-eabi-gcc/objdump not on PATH: ARM build not checked")


def _insn_counts(obj: Path):
    dis = subprocess.run([ARM_OBJDUMP, "-d", str(obj)], capture_output=True, text=True, check=True).stdout
    counts, calls, fn = {}, {}, None
    for line in dis.splitlines():
        m = re.match(r"^[0-9a-f]+ <w_(\w+)>:$", line)
        if m:
            fn = m.group(1)
            counts[fn], calls[fn] = 0, []
        elif fn and re.match(r"^\s+[0-9a-f]+:\t", line) and ".word" not in line:
            counts[fn] += 1
            if re.search(r"\tbl?x?\s+[0-9a-f]+ <", line) and f"<w_{fn}" not in line:
                calls[fn].append(line.strip())
    return counts, calls


@needs_arm
def test_arm_compiles_clean_and_cheap():
    obj = build_exe(WRAP_SRC, name="arm_wrappers", cc=ARM_CC, args=["-c", *ARM_FLAGS, *STRICT],
                    include_dirs=[RUNTIME], suffix=".o")
    counts, calls = _insn_counts(obj)
    print("\nCortex-M4 -O2 instructions (static, incl. bx lr):")
    for name in sorted(counts):
        print(f"  {name:12s} {counts[name]:4d}")
    for name, limit in MAX_INSNS.items():
        assert counts[name] <= limit, f"{name}: {counts[name]} > {limit} instructions"
    for name in NO_CALLS:
        assert not calls[name], f"{name} calls a library routine: {calls[name]}"




@needs_arm
def test_arm_bits_equal_mirror():
    """Run the ARM code in an emulated Cortex-M4 (unicorn) and compare with the mirror."""
    pytest.importorskip("unicorn")
    pytest.importorskip("elftools")
    run = arm_machine(arm_elf())
    rng = random.Random(11)
    total = 0
    for name in ALL_NAMES:
        base = "sin_q30" if name == "sincos_q30" else name
        cases = edge_args(base)
        cases = rng.sample(cases, min(len(cases), 300)) + [a for _, a in _random_cases(base, rng, 100)]
        for a in cases:
            assert run(name, a) == MIRROR[name](*a), (name, a)
        total += len(cases)
    print(f"\n{total} ARM (unicorn Cortex-M4) calls equal the mirror")


def _random_cases(base, rng, n):
    """n random argument tuples for one wrapper (same distribution as the harness)."""
    out = []
    lo, hi = _shift_range(base)
    for _ in range(n):
        if base == "frac_q31":
            d = rng.randint(1, U32_MAX)
            out.append((base, (rng.randint(0, d), d)))
            continue
        row = []
        for t, _ in SPEC[base][2]:
            if t == "unsigned":
                row.append(rng.randint(lo, hi))
            elif t == "int32_t":
                row.append(rng.randint(I32_MIN, I32_MAX) >> rng.randint(0, 31))
            elif t == "int64_t":
                row.append(rng.randint(I64_MIN, I64_MAX) >> rng.randint(0, 63))
            elif t == "uint32_t":
                row.append(rng.getrandbits(32) >> rng.randint(0, 31))
            else:
                row.append(rng.getrandbits(64) >> rng.randint(0, 63))
        out.append((base, tuple(row)))
    return out


# --- the golden model's fast twins are the checked mirrors ------------------------------
FAST_TWINS = sorted(n for n in fx.FAST if fx.FAST[n] is not fx.PRIMITIVES[n])


def _twin_cases(name, rng):
    """Arguments valid for the checked mirror: the edge grid and random draws of its C types."""
    if name == "mulc":
        from pll_codegen.quantise import Const
        ks = [fx.INT32_MIN + 1, -(1 << 30), -3, 0, 5, 1 << 30, fx.INT32_MAX]
        cs = [Const("K", 0.0, k, 32, 32, "", True, m) for k in ks for m in (0, 1, 7, 30)]
        cs += [Const("K", 0.0, k, n, n, "", False, 0) for k in ks for n in (0, 1, 31, 32, 45, 62)]
        return [(x, c) for x in E_I32 for c in cs]
    if name == "conv_hi":
        return [(x, fa, fb) for x in E_I32 for fa in (0, 10, 31) for fb in (0, 10, 31) if fb - fa <= 30]
    if name == "conv_q":
        return [(x, fa, fb) for x in E_I32 for fa in (0, 10, 31) for fb in (0, 10, 31)]
    if name == "sincos_q30":
        return [(a,) for a in E_ANGLE] + [(rng.getrandbits(32),) for _ in range(2000)]
    if name == "recip":
        return [(d,) for d in E_I64 if d > 0] + [(rng.getrandbits(rng.randint(1, 63)) | 1,) for _ in range(2000)]
    if name in ("mul_recip", "mul_recip32"):
        nums = E_I64 if name == "mul_recip" else E_I32
        return [(num, *fx.recip(d), sh) for num in nums for d in (1, 3, 1 << 40, fx.INT64_MAX)
                for sh in (-64, -40, -1, 0, 1, 30, 63)]
    name = {"atan2_mag_bam32": "atan2_bam32"}.get(name, name)   # the same arguments
    cases = edge_args(name)
    types = [t for t, _ in SPEC[name][2]]
    lo, hi = _shift_range(name)
    for _ in range(2000):
        cases.append(tuple(rng.randint(lo, hi) if t == "unsigned" else
                           rng.choice(E_TYPE[t]) if rng.random() < 0.2 else
                           {"int32_t": rng.randint(I32_MIN, I32_MAX), "int64_t": rng.randint(I64_MIN, I64_MAX),
                            "uint32_t": rng.getrandbits(32), "uint64_t": rng.getrandbits(64)}[t]
                           for t in types))
    return cases


@pytest.mark.parametrize("name", FAST_TWINS)
def test_fast_twin_equals_checked_mirror(name):
    rng = random.Random(7)
    checked, fast = fx.PRIMITIVES[name], fx.FAST[name]
    n = 0
    for args in _twin_cases(name, rng):
        try:
            want = checked(*args)
        except ValueError:
            continue                                   # outside the C types: the twin need not agree
        assert fast(*args) == want, (name, args)
        n += 1
    assert n > 50, f"{name}: only {n} valid cases"
