/**
 * @file  pllc_fixed.h
 * @brief Fixed-point runtime of the pll-codegen controller: saturation, rounding
 *        shifts, binary angles, sin/cos, atan2, integer square root.
 *
 * Hand-written, portable C99 (host gcc and arm-none-eabi-gcc, Cortex-M4). Every
 * function has a bit-exact Python mirror of the same name without the `pllc_`
 * prefix in pll_codegen/fixedpoint.py; tests/test_fixed_runtime.py checks the two
 * against each other, against float64, under -fsanitize=undefined,address, and
 * on the ARM build.
 *
 * Formats (a type name states its format, as CMSIS `q31_t` does):
 *   pllc_q31_t   int32, value * 2^31           pllc_q30_t  int32, value * 2^30
 *   pllc_bam32_t uint32 binary angle, 2^32 LSB = one turn (2 pi rad); wraps
 *                modulo 2^32 by unsigned overflow, which C defines.
 *   "s32 angle"  the same angle as int32 in [-pi, pi) (see pllc_bam_to_s32).
 * Other Q formats are plain int32_t/int64_t with the format in a comment; the
 * shift arguments `n` below convert between them.
 *
 * Rounding: every right shift that drops bits rounds half up (towards +inf).
 * Overflow: no function has signed overflow for ANY value of its argument types
 * (within the stated shift-count preconditions); results that do not fit are
 * saturated where the doc comment says so, and cannot occur elsewhere.
 * Shift counts `n` are preconditions, not checked (generated code passes
 * constants): out of range they are undefined behaviour here and a ValueError in
 * the Python mirror.
 * Tables: `static const` in this header, so each translation unit that uses them
 * holds its own copy (1 KB each; the generated controller is one unit).
 */
#ifndef PLLC_FIXED_H
#define PLLC_FIXED_H

#include <stdint.h>

/*
 * ARMv7E-M (Cortex-M4) has saturating 32-bit add and subtract (QADD, QSUB: one
 * instruction, one cycle); pllc_add_sat32 / pllc_sub_sat32 / pllc_neg_sat32 use them
 * through ACLE. They give exactly the values of the portable code (sat32 of the exact
 * sum); -DPLLC_PORTABLE or a target without them selects the portable code. (They set
 * the sticky Q flag, which nothing here reads.)
 */
#if (defined(__ARM_FEATURE_QBIT) || defined(__ARM_FEATURE_SAT)) && defined(__GNUC__) && !defined(PLLC_PORTABLE)
#include <arm_acle.h>
#endif
#if defined(__ARM_FEATURE_QBIT) && defined(__GNUC__) && !defined(PLLC_PORTABLE)
#define PLLC_HAVE_QADD_ 1
#else
#define PLLC_HAVE_QADD_ 0
#endif

/** Runtime version; generated code checks it with #error. Bump on any change of results. */
#define PLLC_FIXED_VERSION 2

/*
 * THE implementation-defined assumption (C99 6.5.7p5): `>>` of a negative signed
 * integer is an arithmetic (sign-extending, i.e. flooring) shift. GCC documents
 * this for every target, host x86-64 and ARM alike; this header and the generated
 * code rely on it for rounding shifts. A compiler that does otherwise fails here:
 * the array size becomes negative.
 * (Left shifts of negative values are undefined behaviour: this header never does
 * one; it multiplies by a power of two instead. Out-of-range unsigned->signed
 * conversions are implementation-defined: this header never does one either.)
 */
typedef char pllc_assert_arithmetic_shift_[((-1 >> 1) == -1 && (INT32_C(-5) >> 1) == INT32_C(-3) &&
                                             (INT64_C(-5) >> 1) == INT64_C(-3)) ? 1 : -1];

typedef int32_t  pllc_q31_t;   /**< Q1.31: value * 2^31, [-1, 1). */
typedef int32_t  pllc_q30_t;   /**< Q2.30: value * 2^30, [-2, 2); holds +-1.0 exactly. */
typedef uint32_t pllc_bam32_t; /**< Binary angle: 2^32 LSB = 2 pi rad, wraps. */

/* ------------------------------------------------------------------------- */
/* Saturation                                                                */
/* ------------------------------------------------------------------------- */

/**
 * int64 -> int32, clamped to [INT32_MIN, INT32_MAX]. Format unchanged.
 * x fits in int32 exactly when its high word is the sign extension of its low
 * word: on Cortex-M4 that is one `cmp hi, lo, asr #31` on the in-range path
 * (3 instructions instead of 7 for the two 64-bit comparisons).
 */
static inline int32_t pllc_sat32(int64_t x)
{
    const uint32_t lo = (uint32_t)x;                      /* modulo 2^32: defined */
    const uint32_t hi = (uint32_t)((uint64_t)x >> 32);
    if (hi == 0u - (lo >> 31)) {
        return (int32_t)x;                                /* in range: exact conversion */
    }
    return x < 0 ? INT32_MIN : INT32_MAX;
}

/**
 * Clamp x to the signed n-bit range [-2^(n-1), 2^(n-1) - 1], 1 <= n <= 32
 * (n = 32 returns x).
 */
static inline int32_t pllc_sat_bits(int32_t x, unsigned n)
{
    if (n >= 32u) {
        return x;
    }
    const int32_t hi = (int32_t)((UINT32_C(1) << (n - 1u)) - 1u);
    const int32_t lo = -hi - 1;
    return x > hi ? hi : (x < lo ? lo : x);
}

/** a + b saturated to int32 (the sum is formed exactly in int64, then pllc_sat32). */
static inline int32_t pllc_add_sat32(int32_t a, int32_t b)
{
#if PLLC_HAVE_QADD_
    return __qadd(a, b);
#else
    return pllc_sat32((int64_t)a + b);
#endif
}

/** a - b saturated to int32 (exact in int64, then pllc_sat32). */
static inline int32_t pllc_sub_sat32(int32_t a, int32_t b)
{
#if PLLC_HAVE_QADD_
    return __qsub(a, b);
#else
    return pllc_sat32((int64_t)a - b);
#endif
}

/** -a saturated: -INT32_MIN (undefined in plain C) gives INT32_MAX. */
static inline int32_t pllc_neg_sat32(int32_t a)
{
#if PLLC_HAVE_QADD_
    return __qsub(0, a);                                  /* sat32(0 - a): the same value */
#else
    return a == INT32_MIN ? INT32_MAX : -a;
#endif
}

/** a + b saturated to [INT64_MIN, INT64_MAX]; the test comes before the add, so no overflow. */
static inline int64_t pllc_add_sat64(int64_t a, int64_t b)
{
    if (b > 0 && a > INT64_MAX - b) {
        return INT64_MAX;
    }
    if (b < 0 && a < INT64_MIN - b) {
        return INT64_MIN;
    }
    return a + b;
}

/**
 * x * 2^n saturated to int32, 0 <= n <= 31: Q(m) -> Q(m + n).
 * Trap: `x << n` is undefined for negative x in C99; the product is formed in
 * int64 instead (|x| * 2^31 <= 2^62, exact), then saturated.
 */
static inline int32_t pllc_shl_sat32(int32_t x, unsigned n)
{
    return pllc_sat32((int64_t)x * (int64_t)(UINT64_C(1) << n));
}

/* ------------------------------------------------------------------------- */
/* Rounding shifts and products                                              */
/* ------------------------------------------------------------------------- */

/**
 * Rounding arithmetic right shift: floor((x + 2^(n-1)) / 2^n) (round half up),
 * 1 <= n <= 63; n = 0 returns x. Exact and overflow-free for EVERY int64 x:
 * the rounding constant is never added; instead bit n-1 of x (the half bit) is
 * added to the floor-shifted value, which is the same number
 * (x = q 2^n + r, 0 <= r < 2^n: round = q + [r >= 2^(n-1)] = q + bit_{n-1}(x)),
 * and q + 1 <= 2^(63-n) cannot overflow. Relies on the arithmetic `>>` above.
 */
static inline int64_t pllc_rshr64(int64_t x, unsigned n)
{
    return n == 0u ? x : (x >> n) + ((x >> (n - 1u)) & 1);
}

/**
 * Rounding arithmetic right shift of an int32: pllc_rshr64(x, n) for int32 x, computed
 * in 32 bits (ASR, UBFX, ADD), 0 <= n <= 31. (x >> n) <= 2^(31-n) - 1 for n >= 1, so
 * adding the half bit cannot overflow.
 */
static inline int32_t pllc_rshr32(int32_t x, unsigned n)
{
    return n == 0u ? x : (x >> n) + ((x >> (n - 1u)) & 1);
}

/**
 * Bounded rounding shift: floor((x + 2^(n-1)) / 2^n), the SAME value as
 * pllc_rshr64(x, n), computed by adding the rounding constant (one add with carry
 * and one shift; with a product, the constant preloads the SMLAL accumulator).
 * PRECONDITION: 0 <= n <= 63 and, for n >= 1, x <= INT64_MAX - 2^(n-1) (else the
 * add overflows: undefined behaviour; the Python mirror raises ValueError). It
 * holds for every int32 x int32 product when n <= 62 (|a b| <= 2^62), and for any
 * |x| <= 2^62 + 2^61. Use it only where the bound is proven for ALL inputs.
 */
static inline int64_t pllc_rshr64_b(int64_t x, unsigned n)
{
    return n == 0u ? x : (x + (INT64_C(1) << (n - 1u))) >> n;
}

/** sat32(rshr64_b(x, n)): pllc_rshr_sat32 under the precondition of pllc_rshr64_b. */
static inline int32_t pllc_rshr_sat32_b(int64_t x, unsigned n)
{
    return pllc_sat32(pllc_rshr64_b(x, n));
}

/** sat32(rshr64(x, n)), 0 <= n <= 63: narrow an int64 Q(m) to int32 Q(m - n). */
static inline int32_t pllc_rshr_sat32(int64_t x, unsigned n)
{
    return pllc_sat32(pllc_rshr64(x, n));
}

/**
 * Fixed-point product: sat32(rshr64((int64)a * b, n)), 0 <= n <= 63.
 * Q(p) x Q(q) -> Q(p + q - n), rounded half up, saturated. The int64 product is
 * exact for all int32 inputs (|a b| <= 2^62), so this is the correctly rounded,
 * saturated value for every input; e.g. mul_q(INT32_MIN, INT32_MIN, 31) =
 * INT32_MAX. With a constant n it compiles to SMULL plus a few ALU instructions.
 */
static inline int32_t pllc_mul_q(int32_t a, int32_t b, unsigned n)
{
    const int64_t p = (int64_t)a * b;
    const int32_t hi = (int32_t)(p >> 32);                /* |p| <= 2^62: |hi| <= 2^30 */
    /* n = 63: floor((p + 2^62) / 2^63) with -2^62 < p <= 2^62 is 1 exactly for p = 2^62.
     * 33 <= n <= 62: adding 2^(n-1) to p adds 2^(n-33) <= 2^29 to hi (no carry from the low
     * word, no int32 overflow), so the rounded value is (hi + 2^(n-33)) >> (n-32); n = 32:
     * hi + bit 31 of the low word. Both have |result| <= 2^30: no saturation can act.
     * n <= 31: |p| <= 2^62, so p + 2^(n-1) < 2^63 (pllc_rshr64_b), then saturation.
     * Every branch gives exactly sat32(rshr64(p, n)). */
    if (n >= 63u) {
        return (int32_t)(p >= (INT64_C(1) << 62));
    }
    if (n >= 33u) {
        return (hi + (INT32_C(1) << (n - 33u))) >> (n - 32u);
    }
    if (n == 32u) {
        return hi + (int32_t)((uint32_t)p >> 31);
    }
    return pllc_sat32(pllc_rshr64_b(p, n));
}

/**
 * Rounded high word of a product: floor((a b + 2^31) / 2^32), the same value as
 * rshr64((int64)a * b, 32), for EVERY int32 a, b. Q(p) x Q(q) -> Q(p + q - 32).
 * |a b| <= 2^62, so the sum cannot overflow and |result| <= 2^30: no saturation can
 * act. Cortex-M4 (ARMv7E-M): one SMMULR instruction, one cycle; elsewhere plain C.
 */
static inline int32_t pllc_mulhr(int32_t a, int32_t b)
{
#if defined(__ARM_FEATURE_DSP) && defined(__GNUC__) && !defined(PLLC_PORTABLE)
    int32_t r;
    __asm__("smmulr %0, %1, %2" : "=r"(r) : "r"(a), "r"(b));
    return r;
#else
    return (int32_t)(((int64_t)a * b + INT64_C(0x80000000)) >> 32);
#endif
}

/**
 * Saturating left shift to the largest multiple of 2^m: clamp x to the signed
 * (32 - m)-bit range, then multiply by 2^m (exact: no overflow), 0 <= m <= 30
 * (m = 0 returns x). Q(p) -> Q(p + m). The positive limit is 2^31 - 2^m, not
 * INT32_MAX: this is SSAT #(32 - m) followed by LSL #m on the Cortex-M4 (two
 * instructions), not pllc_shl_sat32.
 */
static inline int32_t pllc_shl_ssat(int32_t x, unsigned m)
{
    return pllc_sat_bits(x, 32u - m) * (int32_t)(UINT32_C(1) << m);
}

/**
 * The same two operations as macros, for a constant count (an integer constant
 * expression, as generated code writes it): on ARMv7E-M the builtin behind ACLE __ssat, which
 * is always the one SSAT instruction (GCC otherwise may split a clamp inside a large
 * function into compare-and-move pairs), elsewhere the functions above.
 *   PLLC_SSAT(x, n)      = pllc_sat_bits(x, n), 1 <= n <= 32
 *   PLLC_SHL_SSAT(x, m)  = pllc_shl_ssat(x, m), 0 <= m <= 30
 */
#if defined(__ARM_FEATURE_SAT) && defined(__GNUC__) && !defined(PLLC_PORTABLE)
#define PLLC_SSAT(x, n) ((int32_t)__builtin_arm_ssat((int32_t)(x), (n)))
#else
#define PLLC_SSAT(x, n) pllc_sat_bits((x), (unsigned)(n))
#endif
#define PLLC_SHL_SSAT(x, m) ((m) == 0 ? (int32_t)(x) : PLLC_SSAT((x), 32 - (m)) * (INT32_C(1) << (m)))

/**
 * acc + (int64)a * b, saturated to int64 (the product is exact: Q(p + q), no
 * shift). Note that two plain int64 sums of int32 products CAN overflow
 * (2 * INT32_MIN^2 = 2^63); where the range analysis proves they cannot (e.g.
 * one factor is a Q30 sin/cos, |.| <= 2^30), write acc + (int64_t)a * b directly
 * (one SMLAL) instead of paying for the saturation.
 */
static inline int64_t pllc_mac_sat64(int64_t acc, int32_t a, int32_t b)
{
    return pllc_add_sat64(acc, (int64_t)a * b);
}

/* ------------------------------------------------------------------------- */
/* Bit helpers                                                               */
/* ------------------------------------------------------------------------- */

/** Leading zeros of a uint32; pllc_clz32(0) = 32 (ARM CLZ). Portable fallback with -DPLLC_PORTABLE. */
static inline unsigned pllc_clz32(uint32_t x)
{
#if defined(__GNUC__) && !defined(PLLC_PORTABLE)
    return x == 0u ? 32u : (unsigned)__builtin_clz(x); /* __builtin_clz(0) is undefined */
#else
    unsigned n = 0u;
    if (x == 0u) {
        return 32u;
    }
    if (x <= UINT32_C(0x0000FFFF)) { n += 16u; x <<= 16; }
    if (x <= UINT32_C(0x00FFFFFF)) { n += 8u;  x <<= 8; }
    if (x <= UINT32_C(0x0FFFFFFF)) { n += 4u;  x <<= 4; }
    if (x <= UINT32_C(0x3FFFFFFF)) { n += 2u;  x <<= 2; }
    if (x <= UINT32_C(0x7FFFFFFF)) { n += 1u; }
    return n;
#endif
}

/** Leading zeros of a uint64; pllc_clz64(0) = 64. */
static inline unsigned pllc_clz64(uint64_t x)
{
    const uint32_t hi = (uint32_t)(x >> 32);
    return hi != 0u ? pllc_clz32(hi) : 32u + pllc_clz32((uint32_t)x);
}

/* ------------------------------------------------------------------------- */
/* Binary angles                                                             */
/* ------------------------------------------------------------------------- */

/**
 * bam32 -> signed angle in [-pi, pi): a if a < 2^31, else a - 2^32 (int32, same LSB).
 * Written without the implementation-defined (int32_t) of a value > INT32_MAX;
 * GCC compiles it to nothing.
 */
static inline int32_t pllc_bam_to_s32(pllc_bam32_t a)
{
    return a < UINT32_C(0x80000000) ? (int32_t)a : -(int32_t)(UINT32_C(0xFFFFFFFF) - a) - 1;
}

/** a + d modulo one turn, d a signed increment in bam32 LSB (conversion of d to uint32 is modulo 2^32, defined). */
static inline pllc_bam32_t pllc_bam_add(pllc_bam32_t a, int32_t d)
{
    return a + (uint32_t)d;
}

/** Wrapped difference a - b as a signed angle in [-pi, pi) (e.g. the PLL phase error). */
static inline int32_t pllc_bam_diff(pllc_bam32_t a, pllc_bam32_t b)
{
    return pllc_bam_to_s32(a - b);
}

/* ------------------------------------------------------------------------- */
/* sin / cos                                                                 */
/* ------------------------------------------------------------------------- */

#define PLLC_SIN_TABLE_BITS 8 /**< 256 table entries per turn. */

/** round(sin(2 pi k / 256) * 2^30), k = 0..255 (Q30). Mirror: fixedpoint.SIN_TABLE_Q30. */
static const int32_t pllc_sin_table_q30_[256] = {
               0,     26350943,     52686014,     78989349,    105245103,    131437462,
       157550647,    183568930,    209476638,    235258165,    260897982,    286380643,
       311690799,    336813204,    361732726,    386434353,    410903207,    435124548,
       459083786,    482766489,    506158392,    529245404,    552013618,    574449320,
       596538995,    618269338,    639627258,    660599890,    681174602,    701339000,
       721080937,    740388522,    759250125,    777654384,    795590213,    813046808,
       830013654,    846480531,    862437520,    877875009,    892783698,    907154608,
       920979082,    934248793,    946955747,    959092290,    970651112,    981625251,
       992008094,   1001793390,   1010975242,   1019548121,   1027506862,   1034846671,
      1041563127,   1047652185,   1053110176,   1057933813,   1062120190,   1065666786,
      1068571464,   1070832474,   1072448455,   1073418433,   1073741824,   1073418433,
      1072448455,   1070832474,   1068571464,   1065666786,   1062120190,   1057933813,
      1053110176,   1047652185,   1041563127,   1034846671,   1027506862,   1019548121,
      1010975242,   1001793390,    992008094,    981625251,    970651112,    959092290,
       946955747,    934248793,    920979082,    907154608,    892783698,    877875009,
       862437520,    846480531,    830013654,    813046808,    795590213,    777654384,
       759250125,    740388522,    721080937,    701339000,    681174602,    660599890,
       639627258,    618269338,    596538995,    574449320,    552013618,    529245404,
       506158392,    482766489,    459083786,    435124548,    410903207,    386434353,
       361732726,    336813204,    311690799,    286380643,    260897982,    235258165,
       209476638,    183568930,    157550647,    131437462,    105245103,     78989349,
        52686014,     26350943,            0,    -26350943,    -52686014,    -78989349,
      -105245103,   -131437462,   -157550647,   -183568930,   -209476638,   -235258165,
      -260897982,   -286380643,   -311690799,   -336813204,   -361732726,   -386434353,
      -410903207,   -435124548,   -459083786,   -482766489,   -506158392,   -529245404,
      -552013618,   -574449320,   -596538995,   -618269338,   -639627258,   -660599890,
      -681174602,   -701339000,   -721080937,   -740388522,   -759250125,   -777654384,
      -795590213,   -813046808,   -830013654,   -846480531,   -862437520,   -877875009,
      -892783698,   -907154608,   -920979082,   -934248793,   -946955747,   -959092290,
      -970651112,   -981625251,   -992008094,  -1001793390,  -1010975242,  -1019548121,
     -1027506862,  -1034846671,  -1041563127,  -1047652185,  -1053110176,  -1057933813,
     -1062120190,  -1065666786,  -1068571464,  -1070832474,  -1072448455,  -1073418433,
     -1073741824,  -1073418433,  -1072448455,  -1070832474,  -1068571464,  -1065666786,
     -1062120190,  -1057933813,  -1053110176,  -1047652185,  -1041563127,  -1034846671,
     -1027506862,  -1019548121,  -1010975242,  -1001793390,   -992008094,   -981625251,
      -970651112,   -959092290,   -946955747,   -934248793,   -920979082,   -907154608,
      -892783698,   -877875009,   -862437520,   -846480531,   -830013654,   -813046808,
      -795590213,   -777654384,   -759250125,   -740388522,   -721080937,   -701339000,
      -681174602,   -660599890,   -639627258,   -618269338,   -596538995,   -574449320,
      -552013618,   -529245404,   -506158392,   -482766489,   -459083786,   -435124548,
      -410903207,   -386434353,   -361732726,   -336813204,   -311690799,   -286380643,
      -260897982,   -235258165,   -209476638,   -183568930,   -157550647,   -131437462,
      -105245103,    -78989349,    -52686014,    -26350943,
};

/** round(pi * 2^29). With D = d * 2^8 (d in bam32 LSB), D * pi 2^29 / 2^32 = d * 2 pi / 2^32 rad in Q36. */
#define PLLC_PI_Q29 INT32_C(1686629713)

/**
 * rshr64((int64)a * b, 32 + k) for 0 <= k <= 31, computed on the high word.
 * Same value for every input (shift composition); written this way so that GCC
 * emits one SMULL: through an int64 rshr64 followed by (int32_t), its range
 * analysis drops the truncation and multiplies the result as int64 later.
 * |a b| <= 2^62, so |hi| <= 2^30 and hi + 2^(k-1) cannot overflow.
 */
static inline int32_t pllc_mulhi_rshr_(int32_t a, int32_t b, unsigned k)
{
    if (k == 0u) {
        return pllc_mulhr(a, b);                          /* one SMMULR */
    }
    const int32_t hi = (int32_t)(((int64_t)a * b) >> 32);
    return (hi + (INT32_C(1) << (k - 1u))) >> k;          /* = rshr32(hi, k): hi + 2^30 fits */
}

/**
 * sin and cos of a bam32 angle, both Q30, in [-2^30, 2^30].
 *
 * Method: a = i 2^24 + d with i the NEAREST of the 256 table points and
 * d in [-2^23, 2^23) (|d| <= pi/256 rad); s = sin, c = cos of the table point
 * (cos read from the same table a quarter turn on); then second-order Taylor:
 *   sin(a) ~ s + c d - s d^2/2,   cos(a) ~ c - s d - c d^2/2.
 * d is converted to dr in Q36 rad (|dr| <= pi 2^28), dr^2/2 to Q41
 * (<= pi^2 2^24); each product is int64 (< 2^60) and each term is rounded half
 * up to Q30 separately. No step can overflow for any angle.
 * Error vs float64, exhaustive over all 2^32 angles: max 331.95 LSB = 3.09e-7
 * (documented bound 332 LSB), dominated by the truncated d^3/6 term; the output
 * range [-2^30, 2^30] was also checked exhaustively. Cost on Cortex-M4 -O2:
 * about 20 instructions for one of them, 28 for both (pllc_sincos_q30); 2 SMMULR and 2 or 4
 * SMULL, no division, no branch.
 */
static inline void pllc_sincos_q30(pllc_bam32_t a, pllc_q30_t *s_out, pllc_q30_t *c_out)
{
    const uint32_t u = a + UINT32_C(0x800000);                 /* wraps: rounds i to nearest */
    const uint32_t i = u >> 24;                                /* 0..255 */
    const int32_t dd = ((int32_t)(u & UINT32_C(0xFFFFFF)) - INT32_C(0x800000)) * 256; /* (a - i 2^24) 2^8 */
    const int32_t s = pllc_sin_table_q30_[i];
    const int32_t c = pllc_sin_table_q30_[(i + 64u) & 255u];
    const int32_t dr = pllc_mulhi_rshr_(dd, PLLC_PI_Q29, 0);   /* offset [rad], Q36 */
    const int32_t h = pllc_mulhi_rshr_(dr, dr, 0);             /* dr^2/2, Q41 */
    *s_out = s + pllc_mulhi_rshr_(c, dr, 4) - pllc_mulhi_rshr_(s, h, 9);
    *c_out = c - pllc_mulhi_rshr_(s, dr, 4) - pllc_mulhi_rshr_(c, h, 9);
}

/** sin of a bam32 angle, Q30; the same value as pllc_sincos_q30 gives. */
static inline pllc_q30_t pllc_sin_q30(pllc_bam32_t a)
{
    pllc_q30_t s, c;
    pllc_sincos_q30(a, &s, &c);
    return s; /* the compiler drops the unused cosine */
}

/** cos of a bam32 angle, Q30; the same value as pllc_sincos_q30 gives. */
static inline pllc_q30_t pllc_cos_q30(pllc_bam32_t a)
{
    pllc_q30_t s, c;
    pllc_sincos_q30(a, &s, &c);
    return c;
}

/* ------------------------------------------------------------------------- */
/* Ratio and atan2                                                           */
/* ------------------------------------------------------------------------- */

/**
 * n / d in Q31 for 0 <= n <= d, d > 0 (precondition, not checked), with no
 * division wider than 32 bits (a 64-bit division is a library call on ARM).
 *
 * d is normalised to m in [2^31, 2^32) (CLZ); y0 = (2^32 - 1) / (m/2^16 + 1) is
 * a Q16 reciprocal with relative error eps0 in [0, 1.5 2^-15] (one UDIV); one
 * Newton step y1 = y0 (1 + eps0) gives Q31 with relative error <= eps0^2, all in
 * uint32/uint64 ranges shown below; then n * y1 >> 32. Every step rounds down.
 * Result: in [floor(n 2^31 / d) - 7, floor(n 2^31 / d)] (measured: -4..0), never
 * above the exact value even for exact ratios (frac(1, 2) = 2^30 - 1), hence
 * <= 2^31 - 1 (y1 < 2^63 / m strictly): a valid q31 in [0, 1).
 * Cortex-M4 -O2: 20 instructions, one UDIV.
 */
static inline pllc_q31_t pllc_frac_q31(uint32_t n, uint32_t d)
{
    const unsigned sh = pllc_clz32(d);
    const uint32_t m = d << sh;                                    /* [2^31, 2^32) */
    const uint32_t y0 = UINT32_C(0xFFFFFFFF) / ((m >> 16) + 1u);   /* [65535, 131068] */
    const uint32_t e = (uint32_t)(((UINT64_C(1) << 48) - (uint64_t)m * y0) >> 3); /* < 2^31 */
    const uint32_t y1 = (y0 << 15) + (uint32_t)(((uint64_t)y0 * e) >> 30);        /* < 2^32 */
    return (pllc_q31_t)(((uint64_t)(n << sh) * y1) >> 32);          /* n << sh <= m */
}

#define PLLC_ATAN_TABLE_BITS 8 /**< 256 segments of the ratio [0, 1]. */

/** round(atan(k / 256) * 2^31 / pi), k = 0..256 (bam32, [0, 2^29]). Mirror: fixedpoint.ATAN_TABLE_BAM32. */
static const uint32_t pllc_atan_table_bam32_[257] = {
             0u,    2670163u,    5340245u,    8010164u,   10679838u,   13349187u,
      16018129u,   18686582u,   21354465u,   24021698u,   26688200u,   29353889u,
      32018685u,   34682507u,   37345276u,   40006910u,   42667331u,   45326458u,
      47984212u,   50640513u,   53295284u,   55948444u,   58599915u,   61249621u,
      63897482u,   66543421u,   69187361u,   71829226u,   74468939u,   77106424u,
      79741605u,   82374407u,   85004756u,   87632577u,   90257796u,   92880340u,
      95500135u,   98117110u,  100731191u,  103342309u,  105950391u,  108555367u,
     111157167u,  113755721u,  116350962u,  118942819u,  121531227u,  124116117u,
     126697423u,  129275078u,  131849018u,  134419178u,  136985493u,  139547900u,
     142106335u,  144660738u,  147211045u,  149757197u,  152299132u,  154836791u,
     157370116u,  159899047u,  162423527u,  164943499u,  167458907u,  169969696u,
     172475810u,  174977196u,  177473799u,  179965568u,  182452450u,  184934394u,
     187411349u,  189883266u,  192350096u,  194811789u,  197268300u,  199719579u,
     202165583u,  204606264u,  207041579u,  209471483u,  211895933u,  214314887u,
     216728303u,  219136141u,  221538359u,  223934919u,  226325781u,  228710908u,
     231090262u,  233463808u,  235831508u,  238193329u,  240549235u,  242899194u,
     245243172u,  247581137u,  249913059u,  252238905u,  254558647u,  256872255u,
     259179700u,  261480955u,  263775993u,  266064788u,  268347313u,  270623543u,
     272893455u,  275157025u,  277414230u,  279665048u,  281909457u,  284147437u,
     286378966u,  288604026u,  290822599u,  293034664u,  295240206u,  297439207u,
     299631651u,  301817523u,  303996806u,  306169488u,  308335554u,  310494991u,
     312647786u,  314793928u,  316933406u,  319066208u,  321192324u,  323311746u,
     325424463u,  327530468u,  329629752u,  331722309u,  333808132u,  335887214u,
     337959550u,  340025134u,  342083962u,  344136031u,  346181336u,  348219874u,
     350251643u,  352276640u,  354294865u,  356306316u,  358310992u,  360308894u,
     362300021u,  364284375u,  366261957u,  368232767u,  370196809u,  372154086u,
     374104599u,  376048352u,  377985350u,  379915596u,  381839095u,  383755852u,
     385665872u,  387569162u,  389465727u,  391355574u,  393238710u,  395115141u,
     396984877u,  398847924u,  400704291u,  402553986u,  404397019u,  406233399u,
     408063135u,  409886237u,  411702716u,  413512582u,  415315845u,  417112518u,
     418902610u,  420686135u,  422463104u,  424233528u,  425997422u,  427754796u,
     429505665u,  431250041u,  432987938u,  434719370u,  436444350u,  438162893u,
     439875013u,  441580724u,  443280042u,  444972981u,  446659557u,  448339785u,
     450013680u,  451681259u,  453342536u,  454997530u,  456646255u,  458288728u,
     459924966u,  461554985u,  463178803u,  464796437u,  466407904u,  468013221u,
     469612406u,  471205476u,  472792449u,  474373344u,  475948178u,  477516969u,
     479079736u,  480636498u,  482187271u,  483732076u,  485270931u,  486803855u,
     488330866u,  489851983u,  491367227u,  492876615u,  494380167u,  495877903u,
     497369841u,  498856002u,  500336404u,  501811068u,  503280012u,  504743258u,
     506200824u,  507652730u,  509098996u,  510539643u,  511974689u,  513404156u,
     514828063u,  516246430u,  517659277u,  519066625u,  520468494u,  521864904u,
     523255875u,  524641427u,  526021581u,  527396357u,  528765775u,  530129856u,
     531488619u,  532842087u,  534190278u,  535533213u,  536870912u,
};

/* The first-octant angle atan(r) for the ratio r = min/max in Q31 [0, 2^31 - 1] (table with
 * linear interpolation, rounded half up: [0, 2^29]), then the exact unsigned reflections back
 * to the quadrant of (x, y): pi/2 - a if swapped (|y| > |x|), pi - a if x < 0, -a if y < 0. */
static inline pllc_bam32_t pllc_atan_from_ratio_(uint32_t r, int swap, int32_t y, int32_t x)
{
    const uint32_t i = r >> 23;                                    /* 0..255: i + 1 in range */
    const uint32_t f = r & UINT32_C(0x7FFFFF);
    const uint32_t t0 = pllc_atan_table_bam32_[i];
    const uint32_t dt = pllc_atan_table_bam32_[i + 1u] - t0;       /* table increases */
    uint32_t a = t0 + (uint32_t)(((uint64_t)dt * f + (UINT32_C(1) << 22)) >> 23);
    if (swap) {
        a = UINT32_C(0x40000000) - a;
    }
    if (x < 0) {
        a = UINT32_C(0x80000000) - a;
    }
    if (y < 0) {
        a = 0u - a;
    }
    return a;
}

/**
 * Four-quadrant arctangent: the bam32 angle of the vector (x, y), atan2(y, x)
 * mod 2 pi, in [0, 2^32). Any common scaling of x and y; any int32 values
 * (|INT32_MIN| is formed in uint32, so no overflow); (0, 0) gives 0.
 *
 * Method: r = min(|x|,|y|) / max(|x|,|y|) in Q31 (pllc_frac_q31, one UDIV);
 * atan(r) from the 257-entry table with linear interpolation (23-bit fraction,
 * rounded half up) gives the first-octant angle in [0, 2^29]; then exact
 * unsigned reflections: pi/2 - a if |y| > |x|, pi - a if x < 0, -a if y < 0.
 * Error vs float64: bound 850 LSB = 1.24e-6 rad = 7.1e-5 deg (measured 848.0 on a
 * dense sweep: the interpolation error h^2/8 max|atan''| = 1.24e-6 rad, plus
 * < 2 LSB from rounding and the ratio). Cortex-M4 -O2: 85 instructions
 * (static; about 55 on any one path), one UDIV, no library call.
 */
static inline pllc_bam32_t pllc_atan2_bam32(int32_t y, int32_t x)
{
    const uint32_t ax = x < 0 ? 0u - (uint32_t)x : (uint32_t)x;  /* |x| in [0, 2^31] */
    const uint32_t ay = y < 0 ? 0u - (uint32_t)y : (uint32_t)y;
    const int swap = ay > ax;                                      /* second octant */
    const uint32_t m = swap ? ay : ax;
    const uint32_t n = swap ? ax : ay;
    if (m == 0u) {
        return 0u;
    }
    return pllc_atan_from_ratio_((uint32_t)pllc_frac_q31(n, m), swap, y, x);
}

/** round(sqrt(1 + (k / 256)^2) * 2^30), k = 0..256 (Q30, [2^30, 1518500250]). Mirror: fixedpoint.HYP_TABLE_Q30. */
static const uint32_t pllc_hyp_table_q30_[257] = {
    1073741824u, 1073750016u, 1073774592u, 1073815549u, 1073872888u, 1073946604u,
    1074036696u, 1074143157u, 1074265984u, 1074405171u, 1074560712u, 1074732599u,
    1074920825u, 1075125381u, 1075346257u, 1075583445u, 1075836932u, 1076106708u,
    1076392760u, 1076695075u, 1077013639u, 1077348439u, 1077699458u, 1078066682u,
    1078450093u, 1078849675u, 1079265409u, 1079697276u, 1080145258u, 1080609334u,
    1081089484u, 1081585686u, 1082097918u, 1082626157u, 1083170380u, 1083730563u,
    1084306681u, 1084898708u, 1085506620u, 1086130388u, 1086769986u, 1087425386u,
    1088096559u, 1088783476u, 1089486107u, 1090204422u, 1090938390u, 1091687979u,
    1092453157u, 1093233892u, 1094030150u, 1094841897u, 1095669100u, 1096511721u,
    1097369728u, 1098243082u, 1099131748u, 1100035689u, 1100954867u, 1101889243u,
    1102838780u, 1103803438u, 1104783177u, 1105777957u, 1106787739u, 1107812480u,
    1108852139u, 1109906675u, 1110976045u, 1112060206u, 1113159115u, 1114272729u,
    1115401003u, 1116543893u, 1117701353u, 1118873340u, 1120059807u, 1121260708u,
    1122475997u, 1123705628u, 1124949552u, 1126207724u, 1127480095u, 1128766616u,
    1130067241u, 1131381920u, 1132710604u, 1134053244u, 1135409791u, 1136780194u,
    1138164404u, 1139562371u, 1140974043u, 1142399370u, 1143838302u, 1145290786u,
    1146756771u, 1148236205u, 1149729037u, 1151235215u, 1152754686u, 1154287397u,
    1155833296u, 1157392330u, 1158964447u, 1160549592u, 1162147713u, 1163758756u,
    1165382668u, 1167019394u, 1168668882u, 1170331077u, 1172005924u, 1173693371u,
    1175393362u, 1177105843u, 1178830760u, 1180568058u, 1182317683u, 1184079580u,
    1185853694u, 1187639971u, 1189438356u, 1191248793u, 1193071229u, 1194905608u,
    1196751875u, 1198609975u, 1200479854u, 1202361457u, 1204254728u, 1206159612u,
    1208076055u, 1210004001u, 1211943397u, 1213894186u, 1215856315u, 1217829727u,
    1219814369u, 1221810186u, 1223817123u, 1225835126u, 1227864139u, 1229904109u,
    1231954981u, 1234016700u, 1236089213u, 1238172465u, 1240266402u, 1242370970u,
    1244486115u, 1246611783u, 1248747921u, 1250894475u, 1253051391u, 1255218616u,
    1257396097u, 1259583780u, 1261781612u, 1263989541u, 1266207514u, 1268435477u,
    1270673379u, 1272921166u, 1275178788u, 1277446191u, 1279723323u, 1282010133u,
    1284306569u, 1286612580u, 1288928113u, 1291253119u, 1293587545u, 1295931341u,
    1298284456u, 1300646840u, 1303018442u, 1305399211u, 1307789099u, 1310188054u,
    1312596028u, 1315012970u, 1317438832u, 1319873563u, 1322317116u, 1324769441u,
    1327230490u, 1329700214u, 1332178565u, 1334665495u, 1337160955u, 1339664900u,
    1342177280u, 1344698049u, 1347227159u, 1349764564u, 1352310217u, 1354864072u,
    1357426081u, 1359996200u, 1362574382u, 1365160581u, 1367754753u, 1370356851u,
    1372966831u, 1375584648u, 1378210257u, 1380843613u, 1383484673u, 1386133393u,
    1388789728u, 1391453635u, 1394125071u, 1396803992u, 1399490356u, 1402184119u,
    1404885240u, 1407593675u, 1410309382u, 1413032321u, 1415762448u, 1418499723u,
    1421244103u, 1423995549u, 1426754019u, 1429519473u, 1432291869u, 1435071169u,
    1437857331u, 1440650316u, 1443450084u, 1446256597u, 1449069814u, 1451889697u,
    1454716207u, 1457549306u, 1460388955u, 1463235115u, 1466087750u, 1468946821u,
    1471812291u, 1474684123u, 1477562279u, 1480446723u, 1483337417u, 1486234326u,
    1489137413u, 1492046642u, 1494961978u, 1497883384u, 1500810825u, 1503744266u,
    1506683672u, 1509629008u, 1512580239u, 1515537331u, 1518500250u
};

/* m sqrt(1 + r^2) for r in Q31 [0, 2^31 - 1]: the table with linear interpolation (rounded
 * half up), then the product, rounded half up. m <= 2^31 and the factor <= 1.5 2^30, so the
 * product is < 2^63 and the result <= 2^31 sqrt(2) + 1/2 < 2^32. */
static inline uint32_t pllc_mag_ratio_(uint32_t m, uint32_t r)
{
    const uint32_t i = r >> 23;                                    /* 0..255 */
    const uint32_t f = r & UINT32_C(0x7FFFFF);
    const uint32_t g0 = pllc_hyp_table_q30_[i];
    const uint32_t g = g0 + (uint32_t)(((uint64_t)(pllc_hyp_table_q30_[i + 1u] - g0) * f
                                        + (UINT32_C(1) << 22)) >> 23);   /* Q30, table increases */
    return (uint32_t)(((uint64_t)m * g + (UINT32_C(1) << 29)) >> 30);
}

/**
 * Four-quadrant arctangent and magnitude together: returns pllc_atan2_bam32(y, x) and writes
 * *mag ~= sqrt(x^2 + y^2) (uint32, the format of x and y) from the same octant ratio
 * r = min/max: mag = max sqrt(1 + r^2), sqrt(1 + r^2) from a 257-entry table with linear
 * interpolation. |mag - hypot| <= 2^-18 hypot + 1/2 (interpolation h^2/8 max|f''| = 1.9e-6
 * with h = 1/256, the ratio's 7 LSB, the rounding of the result; tests/test_fixed_runtime.py); mag = 0
 * for (0, 0). The second result costs about 10 instructions where a 64-bit square root costs
 * about 60 and a sin/cos for a projection about 30.
 */
static inline pllc_bam32_t pllc_atan2_mag_bam32(int32_t y, int32_t x, uint32_t *mag)
{
    const uint32_t ax = x < 0 ? 0u - (uint32_t)x : (uint32_t)x;
    const uint32_t ay = y < 0 ? 0u - (uint32_t)y : (uint32_t)y;
    const int swap = ay > ax;
    const uint32_t m = swap ? ay : ax;
    const uint32_t n = swap ? ax : ay;
    if (m == 0u) {
        *mag = 0u;
        return 0u;
    }
    const uint32_t r = (uint32_t)pllc_frac_q31(n, m);
    *mag = pllc_mag_ratio_(m, r);
    return pllc_atan_from_ratio_(r, swap, y, x);
}

/** The magnitude of pllc_atan2_mag_bam32 alone: ~= sqrt(x^2 + y^2), within 2^-18 hypot + 1/2. */
static inline uint32_t pllc_mag32(int32_t y, int32_t x)
{
    const uint32_t ax = x < 0 ? 0u - (uint32_t)x : (uint32_t)x;
    const uint32_t ay = y < 0 ? 0u - (uint32_t)y : (uint32_t)y;
    const uint32_t m = ay > ax ? ay : ax;
    const uint32_t n = ay > ax ? ax : ay;
    return m == 0u ? 0u : pllc_mag_ratio_(m, (uint32_t)pllc_frac_q31(n, m));
}

/* ------------------------------------------------------------------------- */
/* Integer square root                                                       */
/* ------------------------------------------------------------------------- */

/**
 * Exact floor(sqrt(x)) of a uint64, result in [0, 2^32 - 1], no 64-bit division.
 *
 * xn = x << sh (sh even) in [2^62, 2^64); t = xn >> 32. A tangent-line seed
 * (6 % error) and two integer Newton steps with 32-bit UDIV give s >= floor(sqrt t)
 * (integer Newton never undershoots), one decrement makes it exact; one Newton
 * step with a 32-bit UDIV on the remainder gives the low 16 bits to within one;
 * the corrections make the root exact. Each while loop runs at most once, so the
 * execution time is bounded: the first checked exhaustively over all top words t,
 * the others by the error analysis in the comments and by the tests.
 * Cortex-M4 -O2: 91 instructions static, 62 executed on average and 74 at most
 * in the tests; 3 UDIV, no library call.
 */
static inline uint32_t pllc_isqrt64(uint64_t x)
{
    if (x == 0u) {
        return 0u;
    }
    const unsigned sh = pllc_clz64(x) & ~1u;
    const uint64_t xn = x << sh;                                   /* [2^62, 2^64) */
    const uint32_t t = (uint32_t)(xn >> 32);                       /* [2^30, 2^32) */
    uint32_t s = 23171u + (((t >> 16) * 46341u) >> 16);            /* [34756, 69511] */
    s = (s + t / s) >> 1;                                          /* >= floor(sqrt t) */
    s = (s + t / s) >> 1;                                          /* [32768, 65536] */
    while ((uint64_t)s * s > t) {                                  /* s = 65536 is possible */
        s--;
    }
    const uint64_t rem = xn - ((uint64_t)(s * s) << 32);           /* [0, (2s + 1) 2^32) */
    const uint32_t q = (uint32_t)(rem >> 17) / s;                  /* <= 2^16 + 1 */
    const uint64_t r0 = ((uint64_t)s << 16) + q;                   /* may reach 2^32 + 1 */
    uint32_t r = r0 > UINT32_C(0xFFFFFFFF) ? UINT32_C(0xFFFFFFFF) : (uint32_t)r0; /* root < 2^32 */
    while ((uint64_t)r * r > xn) {
        r--;
    }
    while (xn - (uint64_t)r * r > 2u * (uint64_t)r) {              /* (r + 1)^2 <= xn */
        r++;                                                       /* cannot wrap: r + 1 <= root */
    }
    return r >> (sh >> 1);                                         /* sh/2 <= 31 */
}

/**
 * floor(sqrt(x^2 + y^2)) of two int32 (same scaling as x, y): the amplitude of a
 * vector. Each square is <= 2^62 in int64; their sum (<= 2^63, which would overflow
 * int64) is formed in uint64. Result <= 3037000499.
 */
static inline uint32_t pllc_hypot32(int32_t x, int32_t y)
{
    return pllc_isqrt64((uint64_t)((int64_t)x * x) + (uint64_t)((int64_t)y * y));
}

/* ------------------------------------------------------------------------- */
/* Composite operations of the generated controller                         */
/* ------------------------------------------------------------------------- */

/**
 * sat32(2 x) (one QADD): Q(p) -> Q(p + 1), or twice the value.
 */
static inline int32_t pllc_dbl(int32_t x)
{
    return pllc_add_sat32(x, x);
}

/** sat32(hi(a b) + hi(c d)) with hi = pllc_mulhr (two SMMULR and a QADD). */
static inline int32_t pllc_hp(int32_t a, int32_t b, int32_t c, int32_t d)
{
    return pllc_add_sat32(pllc_mulhr(a, b), pllc_mulhr(c, d));
}

/** sat32(hi(a b) - hi(c d)) (two SMMULR and a QSUB). */
static inline int32_t pllc_hm(int32_t a, int32_t b, int32_t c, int32_t d)
{
    return pllc_sub_sat32(pllc_mulhr(a, b), pllc_mulhr(c, d));
}

/**
 * a * k >> n rounded, for a constant |k| < 2^n, n <= 62: the same value as
 * pllc_mul_q(a, k, n) with no saturation, which cannot act: |a k| < 2^(31 + n), so the
 * rounded result lies in [-2^31, 2^31 - 2^(31 - n)] (n >= 1; n = 0 means k = 0).
 */
static inline int32_t pllc_mul_q_fits(int32_t a, int32_t k, unsigned n)
{
    return n >= 32u ? pllc_mul_q(a, k, n) : (int32_t)pllc_rshr64_b((int64_t)a * k, n);
}

/** Is |k| < 2^n (a constant expression: a choice on it folds at compile time). */
#define PLLC_K_FITS(k, n) ((int64_t)(k) < ((int64_t)1 << (n)) && (int64_t)(k) > -((int64_t)1 << (n)))

/**
 * x times the quantised constant `name` of pllc_params.h (PLLC_K_name, PLLC_SH_name,
 * PLLC_HI_name, PLLC_M_name). The "hi" form (HI = 1) is the rounded high word of the
 * product and a saturating left shift by M (SMMULR, SSAT, LSL); else x * K >> SH,
 * rounded and saturated (the saturation only where it can act). Every branch folds.
 */
#define PLLC_MULC(x, name) (PLLC_HI_##name ? PLLC_SHL_SSAT(pllc_mulhr((x), PLLC_K_##name), PLLC_M_##name) \
                            : PLLC_K_FITS(PLLC_K_##name, PLLC_SH_##name) \
                            ? pllc_mul_q_fits((x), PLLC_K_##name, PLLC_SH_##name) \
                            : pllc_mul_q((x), PLLC_K_##name, PLLC_SH_##name))

/**
 * Q(fa) -> Q(fb), saturating (fa, fb constants: the branch folds). A right shift by
 * n >= 1 needs no saturation: |x| <= 2^31 gives a rounded result within
 * [-2^(31-n), 2^(31-n)], which pllc_rshr32 computes. fb - fa <= 31.
 */
static inline int32_t pllc_conv_q(int32_t x, int fa, int fb)
{
    return fb == fa ? x : (fb == fa + 1 ? pllc_add_sat32(x, x)
                           : (fb > fa ? pllc_shl_sat32(x, (unsigned)(fb - fa))
                                      : pllc_rshr32(x, (unsigned)(fa - fb))));
}

/**
 * Q(fa) -> Q(fb) after a high-word product: left by PLLC_SHL_SSAT (SSAT, LSL; the top
 * 2^m - 1 of the range is given up), right by a rounding shift. fa, fb constant
 * expressions, fb - fa <= 30.
 */
#define PLLC_CONV_HI(x, fa, fb) ((fb) >= (fa) ? PLLC_SHL_SSAT((x), ((fb) >= (fa) ? (fb) - (fa) : 0)) \
                                              : pllc_rshr32((x), (unsigned)((fa) >= (fb) ? (fa) - (fb) : 0)))

/**
 * Magnitude limits compared on the squared magnitude q = x^2 + y^2 (uint64, exact),
 * with m = floor(sqrt(q)) (pllc_hypot32, <= 3037000499) and an integer limit t:
 *   m > t  <=>  q >= pllc_sq_above(t)   (t < 0: always; t >= 3037000499: never)
 *   m < t  <=>  q <  pllc_sq_below(t)   (t <= 0: never)
 * With a constant limit the thresholds fold at compile time.
 */
static inline uint64_t pllc_sq_above(int64_t t)
{
    if (t < 0) {
        return 0u;
    }
    return t >= INT64_C(3037000499) ? UINT64_MAX : ((uint64_t)t + 1u) * ((uint64_t)t + 1u);
}

static inline uint64_t pllc_sq_below(int64_t t)
{
    return t <= 0 ? 0u : (uint64_t)t * (uint64_t)t;
}

/** x^2 + y^2 of two int32: each square <= 2^62, the sum <= 2^63 in uint64 (exact). */
static inline uint64_t pllc_sq_mag(int32_t x, int32_t y)
{
    return (uint64_t)((int64_t)x * x) + (uint64_t)((int64_t)y * y);
}

/** a < b as uint64; a function, so a constant threshold of 0 raises no "always false" warning. */
static inline int pllc_below_u64(uint64_t a, uint64_t b)
{
    return a < b;
}

/** A uint32 as int32, clamped to INT32_MAX. */
static inline int32_t pllc_sat32_u(uint32_t x)
{
    return x > (uint32_t)INT32_MAX ? INT32_MAX : (int32_t)x;
}

/** sat32(p * 2^n), n >= 0, for every int64 p. */
static inline int32_t pllc_sat_shl64(int64_t p, unsigned n)
{
    if (p == 0) {
        return 0;
    }
    if (n > 31u || p > ((int64_t)INT32_MAX >> n) || p < ((int64_t)INT32_MIN >> n)) {
        return p > 0 ? INT32_MAX : INT32_MIN;
    }
    return (int32_t)(p * ((int64_t)1 << n));
}

/**
 * sat32(rshr64(p, n)) for |p| <= 2^62 and 1 <= n <= 62, from the words where it can be:
 * n >= 33: (hi + 2^(n-33)) >> (n-32) (the low word cannot carry into the result,
 * |hi| <= 2^30, no saturation can act); n = 32: hi + bit 31 of the low word; else the
 * bounded shift.
 */
static inline int32_t pllc_rshr_sat32_var(int64_t p, unsigned n)
{
    const int32_t hi = (int32_t)(p >> 32);
    if (n >= 33u) {
        return (hi + (INT32_C(1) << (n - 33u))) >> (n - 32u);
    }
    if (n == 32u) {
        return hi + (int32_t)((uint32_t)p >> 31);
    }
    return pllc_rshr_sat32_b(p, n);
}

/**
 * pllc_frac_q31(2^31, m) for a normalised m in [2^31, 2^32): the shift by clz(m) = 0 and
 * the final product by 2^31 drop out; ~ 2^62 / m, in [2^30 - 8, 2^31).
 */
static inline uint32_t pllc_recip_norm(uint32_t m)
{
    const uint32_t y0 = UINT32_C(0xFFFFFFFF) / ((m >> 16) + 1u);                  /* [65535, 131068] */
    const uint32_t e = (uint32_t)(((UINT64_C(1) << 48) - (uint64_t)m * y0) >> 3); /* < 2^31 */
    const uint32_t y1 = (y0 << 15) + (uint32_t)(((uint64_t)y0 * e) >> 30);        /* < 2^32 */
    return y1 >> 1;
}

/**
 * Reciprocal of a positive int64: 1/d ~= r * 2^-e, r in [2^30 - 8, 2^31) (about 30
 * significant bits); m = the top 32 bits of d << clz64(d), formed from the two words.
 * PRECONDITION: d > 0.
 */
static inline void pllc_recip(int64_t d, uint32_t *r, int *e)
{
    const uint32_t hi = (uint32_t)((uint64_t)d >> 32), lo = (uint32_t)d;
    uint32_t m;
    unsigned lz;
    if (hi != 0u) {
        lz = pllc_clz32(hi);
        m = lz != 0u ? (hi << lz) | (lo >> (32u - lz)) : hi;
    } else {
        lz = pllc_clz32(lo);                               /* lo != 0: d > 0 */
        m = lo << lz;
        lz += 32u;
    }
    *r = pllc_recip_norm(m);
    *e = 94 - (int)lz;
}

/**
 * num * r * 2^(sh - e), rounded and saturated to int32 (r from pllc_recip): |num| is
 * first rounded to at most 31 bits (kn = its bit length - 31, when positive).
 */
static inline int32_t pllc_mul_recip(int64_t num, uint32_t r, int e, int sh)
{
    const uint64_t mag = num < 0 ? (uint64_t)0 - (uint64_t)num : (uint64_t)num;
    const uint32_t mhi = (uint32_t)(mag >> 32);
    int kn = mhi != 0u ? 33 - (int)pllc_clz32(mhi) : 1 - (int)pllc_clz32((uint32_t)mag);
    if (kn > 0) {
        const int64_t t = num >> (kn - 1);                 /* |t| < 2^32 */
        num = (t >> 1) + (t & 1);                          /* pllc_rshr64(num, kn) */
    } else {
        kn = 0;
    }
    const int tot = kn + sh - e;
    const int64_t p = num * (int64_t)r;                    /* |p| <= 2^62 */
    if (tot >= 0) {
        return pllc_sat_shl64(p, (unsigned)tot);
    }
    return -tot > 62 ? 0 : pllc_rshr_sat32_var(p, (unsigned)-tot);
}

/** pllc_mul_recip for an int32 numerator (|num| < 2^31: no normalisation), the same value. */
static inline int32_t pllc_mul_recip32(int32_t num, uint32_t r, int e, int sh)
{
    const int tot = sh - e;
    const int64_t p = (int64_t)num * (int64_t)r;           /* |p| <= 2^62 */
    if (tot >= 0) {
        return pllc_sat_shl64(p, (unsigned)tot);
    }
    return -tot > 62 ? 0 : pllc_rshr_sat32_var(p, (unsigned)-tot);
}

#endif /* PLLC_FIXED_H */
