"""Bit-exact Python mirror of the fixed-point runtime ``pllc_fixed.h``.

Every function here computes, with plain Python ints, exactly what the C
function of the same name (prefixed ``pllc_``) in
``firmware_stm32f407/runtime/pllc_fixed.h`` computes, operation for
operation. The integer model of the controller is written with these
helpers, so that it agrees bit for bit with the host and ARM builds of the
generated C. ``tests/test_fixed_runtime.py`` checks the agreement.

Formats
-------
- ``qN`` : a signed int32 holding ``value * 2**N`` (CMSIS ``q31_t`` is Q31).
- ``bam32`` : an unsigned 32-bit binary angle, ``2**32`` LSB = one turn
  = 2 pi [rad]; it wraps modulo ``2**32`` like the C ``uint32_t``.
- ``s32`` angle : the same angle as a signed int32, in ``[-pi, pi)``.

Rounding is "round half up" (towards +inf) wherever a right shift drops
bits; saturation clamps to the range of the result type. No function can
overflow for any input of its declared C types; arguments outside those
types (or outside a stated precondition) raise :class:`ValueError`, because
the C function would then compute something else.

Python's ``>>`` on a negative int is an arithmetic (flooring) shift, which
is what the C header assumes of GCC (checked there at compile time).

Examples
--------
>>> mul_q(1 << 30, 3 << 29, 30)        # 1.0 * 1.5 in Q30
1610612736
>>> sin_q30(1 << 30)                    # sin(pi/2) in Q30
1073741824
>>> atan2_bam32(1, 1) == 1 << 29        # 45 degrees
True
>>> isqrt64(2**64 - 1)
4294967295
"""
from __future__ import annotations

import math

__all__ = [
    "FIXED_VERSION",
    "INT32_MIN",
    "INT32_MAX",
    "INT64_MIN",
    "INT64_MAX",
    "UINT32_MAX",
    "UINT64_MAX",
    "SIN_TABLE_BITS",
    "SIN_TABLE_Q30",
    "ATAN_TABLE_BITS",
    "ATAN_TABLE_BAM32",
    "HYP_TABLE_Q30",
    "MAG_MAX_REL_ERR",
    "PI_Q29",
    "SIN_MAX_ERR_LSB",
    "ATAN2_MAX_ERR_LSB",
    "FRAC_Q31_MAX_ERR_LSB",
    "sat32",
    "sat_bits",
    "mulhr",
    "atan2_mag_bam32",
    "mag32",
    "rshr32",
    "shl_ssat",
    "add_sat32",
    "sub_sat32",
    "neg_sat32",
    "add_sat64",
    "shl_sat32",
    "rshr64",
    "rshr_sat32",
    "rshr64_b",
    "rshr_sat32_b",
    "mul_q",
    "mac_sat64",
    "clz32",
    "clz64",
    "bam_to_s32",
    "bam_add",
    "bam_diff",
    "sin_q30",
    "cos_q30",
    "sincos_q30",
    "frac_q31",
    "atan2_bam32",
    "isqrt64",
    "hypot32",
    "dbl",
    "hp",
    "hm",
    "mul_q_fits",
    "mulc",
    "conv_q",
    "conv_hi",
    "sq_above",
    "sq_below",
    "sq_mag",
    "below_u64",
    "sat32_u",
    "sat_shl64",
    "rshr_sat32_var",
    "recip_norm",
    "recip",
    "mul_recip",
    "mul_recip32",
    "PRIMITIVES",
    "FAST",
]

#: Must equal ``PLLC_FIXED_VERSION`` in ``pllc_fixed.h``.
FIXED_VERSION = 2

INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1
INT64_MIN = -(1 << 63)
INT64_MAX = (1 << 63) - 1
UINT32_MAX = (1 << 32) - 1
UINT64_MAX = (1 << 64) - 1

#: log2 of the number of sine table entries per turn.
SIN_TABLE_BITS = 8
#: ``round(sin(2 pi k / 256) * 2**30)``, k = 0..255 (Q30, one full turn).
SIN_TABLE_Q30 = tuple(round(math.sin(2.0 * math.pi * k / 256) * 2**30) for k in range(256))
#: log2 of the number of arctangent table segments on the ratio [0, 1].
ATAN_TABLE_BITS = 8
#: ``round(atan(k / 256) * 2**31 / pi)``, k = 0..256 (bam32, first octant).
ATAN_TABLE_BAM32 = tuple(round(math.atan(k / 256) * 2**31 / math.pi) for k in range(257))
#: ``round(sqrt(1 + (k/256)**2) * 2**30)``, k = 0..256: the magnitude factor of :func:`mag32`.
HYP_TABLE_Q30 = tuple(round(math.sqrt(1 + (k / 256) ** 2) * 2**30) for k in range(257))
#: error bound of :func:`mag32`: ``|mag - hypot| <= MAG_MAX_REL_ERR * hypot + 1/2`` (interpolation 1.9e-6)
MAG_MAX_REL_ERR = 2.0 ** -18
#: ``round(pi * 2**29)``: turns the table offset into radians (see :func:`sin_q30`).
PI_Q29 = round(math.pi * 2**29)

#: Bound on |sin_q30(a) - 2**30 sin(2 pi a / 2**32)| [Q30 LSB] (exhaustive max: 331.95), same for cos.
SIN_MAX_ERR_LSB = 332
#: Bound on |atan2_bam32 - exact| [bam32 LSB] (dense-sweep max: 848.0; 1 LSB = 1.46e-9 rad).
ATAN2_MAX_ERR_LSB = 850
#: ``frac_q31(n, d)`` lies in ``[floor(n * 2**31 / d) - 7, floor(n * 2**31 / d)]``.
FRAC_Q31_MAX_ERR_LSB = 7


# --- argument checks: the C types the mirror stands for ---------------------------

def _i32(x: int, name: str) -> None:
    if not INT32_MIN <= x <= INT32_MAX:
        raise ValueError(f"{name} = {x!r}: not an int32")


def _i64(x: int, name: str) -> None:
    if not INT64_MIN <= x <= INT64_MAX:
        raise ValueError(f"{name} = {x!r}: not an int64")


def _u32(x: int, name: str) -> None:
    if not 0 <= x <= UINT32_MAX:
        raise ValueError(f"{name} = {x!r}: not a uint32")


def _u64(x: int, name: str) -> None:
    if not 0 <= x <= UINT64_MAX:
        raise ValueError(f"{name} = {x!r}: not a uint64")


def _shift(n: int, lo: int, hi: int) -> None:
    if not lo <= n <= hi:
        raise ValueError(f"n = {n!r}: shift must be in [{lo}, {hi}]")


def _rshr(x: int, n: int) -> int:
    # (x >> n) + bit n-1 of x: floor((x + 2**(n-1)) / 2**n) without the addition.
    return x if n == 0 else (x >> n) + ((x >> (n - 1)) & 1)


def _sat32(x: int) -> int:
    return INT32_MAX if x > INT32_MAX else (INT32_MIN if x < INT32_MIN else x)


# --- saturation ---------------------------------------------------------------------

def sat32(x: int) -> int:
    """Saturate an int64 to int32 (``pllc_sat32``).

    Parameters
    ----------
    x : int
        Any int64.

    Returns
    -------
    int
        ``x`` clamped to ``[INT32_MIN, INT32_MAX]``; the format is unchanged.

    Examples
    --------
    >>> sat32(1 << 40), sat32(-(1 << 40)), sat32(-5)
    (2147483647, -2147483648, -5)
    """
    _i64(x, "x")
    return _sat32(x)


def sat_bits(x: int, n: int) -> int:
    """Saturate an int32 to the signed ``n``-bit range (``pllc_sat_bits``).

    Parameters
    ----------
    x : int
        Any int32.
    n : int
        Width in bits, ``1 <= n <= 32``.

    Returns
    -------
    int
        ``x`` clamped to ``[-2**(n-1), 2**(n-1) - 1]`` (``n = 32`` returns ``x``).

    Examples
    --------
    >>> sat_bits(300, 8), sat_bits(-300, 8), sat_bits(5, 1)
    (127, -128, 0)
    """
    _i32(x, "x")
    _shift(n, 1, 32)
    hi = (1 << (n - 1)) - 1
    lo = -hi - 1
    return hi if x > hi else (lo if x < lo else x)


def add_sat32(a: int, b: int) -> int:
    """Saturating int32 addition (``pllc_add_sat32``): ``sat32(a + b)``, exact sum in int64.

    Examples
    --------
    >>> add_sat32(INT32_MAX, 1), add_sat32(INT32_MIN, -1)
    (2147483647, -2147483648)
    """
    _i32(a, "a")
    _i32(b, "b")
    return _sat32(a + b)


def sub_sat32(a: int, b: int) -> int:
    """Saturating int32 subtraction (``pllc_sub_sat32``): ``sat32(a - b)``.

    Examples
    --------
    >>> sub_sat32(0, INT32_MIN)
    2147483647
    """
    _i32(a, "a")
    _i32(b, "b")
    return _sat32(a - b)


def neg_sat32(a: int) -> int:
    """Saturating negation (``pllc_neg_sat32``): ``-a``, with ``-INT32_MIN -> INT32_MAX``.

    Examples
    --------
    >>> neg_sat32(INT32_MIN), neg_sat32(7)
    (2147483647, -7)
    """
    _i32(a, "a")
    return INT32_MAX if a == INT32_MIN else -a


def add_sat64(a: int, b: int) -> int:
    """Saturating int64 addition (``pllc_add_sat64``): ``a + b`` clamped to int64.

    Examples
    --------
    >>> add_sat64(INT64_MAX, 1) == INT64_MAX
    True
    """
    _i64(a, "a")
    _i64(b, "b")
    if b > 0 and a > INT64_MAX - b:
        return INT64_MAX
    if b < 0 and a < INT64_MIN - b:
        return INT64_MIN
    return a + b


def shl_sat32(x: int, n: int) -> int:
    """Saturating left shift (``pllc_shl_sat32``): ``sat32(x * 2**n)``, ``0 <= n <= 31``.

    Converts Q(m) to Q(m + n); the product is formed in int64, which cannot
    overflow (``|x| * 2**31 <= 2**62``).

    Examples
    --------
    >>> shl_sat32(3, 4), shl_sat32(-1, 31), shl_sat32(1, 31)
    (48, -2147483648, 2147483647)
    """
    _i32(x, "x")
    _shift(n, 0, 31)
    return _sat32(x * (1 << n))


# --- rounding shifts and products ---------------------------------------------------

def rshr64(x: int, n: int) -> int:
    """Rounding arithmetic right shift of an int64 (``pllc_rshr64``).

    Returns ``floor((x + 2**(n-1)) / 2**n)`` (round half up) for ``1 <= n <= 63``
    and ``x`` for ``n = 0``. Computed as ``(x >> n) + ((x >> (n-1)) & 1)``, which
    equals the rounded value for every int64 ``x`` and cannot overflow.

    Parameters
    ----------
    x : int
        Any int64.
    n : int
        Shift, ``0 <= n <= 63``.

    Examples
    --------
    >>> rshr64(5, 1), rshr64(-5, 1), rshr64(-6, 2), rshr64(INT64_MAX, 63)
    (3, -2, -1, 1)
    """
    _i64(x, "x")
    _shift(n, 0, 63)
    return _rshr(x, n)


def rshr64_b(x: int, n: int) -> int:
    """Bounded rounding shift (``pllc_rshr64_b``): the same value as :func:`rshr64`,
    which C computes as ``(x + 2**(n-1)) >> n``.

    Precondition (checked here, undefined behaviour in C): ``0 <= n <= 63`` and
    ``x <= INT64_MAX - 2**(n-1)`` for ``n >= 1``; true for every int32 x int32
    product when ``n <= 62``.

    Examples
    --------
    >>> rshr64_b(5, 1), rshr64_b(-5, 1), rshr64_b(INT32_MIN * INT32_MIN, 62)
    (3, -2, 1)
    """
    _i64(x, "x")
    _shift(n, 0, 63)
    if n and x > INT64_MAX - (1 << (n - 1)):
        raise ValueError(f"rshr64_b: x = {x} > INT64_MAX - 2**{n - 1}: the rounding add would overflow")
    return _rshr(x, n)


def rshr_sat32_b(x: int, n: int) -> int:
    """``sat32(rshr64_b(x, n))`` (``pllc_rshr_sat32_b``), same precondition as :func:`rshr64_b`."""
    return _sat32(rshr64_b(x, n))


def rshr_sat32(x: int, n: int) -> int:
    """``sat32(rshr64(x, n))`` (``pllc_rshr_sat32``): Q(m) int64 -> Q(m - n) int32.

    Examples
    --------
    >>> rshr_sat32(1 << 40, 8), rshr_sat32(3, 1)
    (2147483647, 2)
    """
    _i64(x, "x")
    _shift(n, 0, 63)
    return _sat32(_rshr(x, n))


def mul_q(a: int, b: int, n: int) -> int:
    """Rounded, saturated fixed-point product (``pllc_mul_q``).

    ``sat32(rshr64(a * b, n))``: Q(p) times Q(q) gives Q(p + q - n). The int64
    product is exact for all int32 inputs (``|a * b| <= 2**62``), so the result
    is the correctly rounded (half up) and saturated value for every input.

    Parameters
    ----------
    a, b : int
        Any int32.
    n : int
        Right shift, ``0 <= n <= 63``.

    Examples
    --------
    >>> mul_q(INT32_MIN, INT32_MIN, 31)       # (-1.0) * (-1.0) in Q31 saturates
    2147483647
    >>> mul_q(3, 1, 1), mul_q(-3, 1, 1)       # 1.5 -> 2, -1.5 -> -1 (half up)
    (2, -1)
    """
    _i32(a, "a")
    _i32(b, "b")
    _shift(n, 0, 63)
    return _sat32(_rshr(a * b, n))


def mac_sat64(acc: int, a: int, b: int) -> int:
    """Saturating multiply-accumulate (``pllc_mac_sat64``): ``add_sat64(acc, a * b)``.

    The product keeps the full Q(p + q) scaling; round and narrow the final
    sum with :func:`rshr_sat32`.

    Examples
    --------
    >>> mac_sat64(INT64_MAX, INT32_MIN, INT32_MIN) == INT64_MAX
    True
    """
    _i64(acc, "acc")
    _i32(a, "a")
    _i32(b, "b")
    return add_sat64(acc, a * b)


def rshr32(x: int, n: int) -> int:
    """Rounding right shift of an int32 (``pllc_rshr32``): ``rshr64(x, n)``, ``0 <= n <= 31``.

    Examples
    --------
    >>> rshr32(5, 1), rshr32(-5, 1), rshr32(INT32_MAX, 31), rshr32(INT32_MIN, 31)
    (3, -2, 1, -1)
    """
    _i32(x, "x")
    _shift(n, 0, 31)
    return _rshr(x, n)


def mulhr(a: int, b: int) -> int:
    """Rounded high word of a product (``pllc_mulhr``, one SMMULR on the Cortex-M4).

    ``floor((a * b + 2**31) / 2**32)``, the same as ``rshr64(a * b, 32)``: Q(p)
    times Q(q) gives Q(p + q - 32). Never saturates (``|result| <= 2**30``).

    Examples
    --------
    >>> mulhr(1 << 30, 1 << 30), mulhr(INT32_MIN, INT32_MIN), mulhr(-1, 1), mulhr(-3, 1 << 30)
    (268435456, 1073741824, 0, -1)
    """
    _i32(a, "a")
    _i32(b, "b")
    return (a * b + (1 << 31)) >> 32


def shl_ssat(x: int, m: int) -> int:
    """Left shift that saturates to the largest multiple of ``2**m`` (``pllc_shl_ssat``).

    ``sat_bits(x, 32 - m) * 2**m`` (SSAT then LSL on the Cortex-M4), ``0 <= m <= 30``:
    Q(p) -> Q(p + m). The positive limit is ``2**31 - 2**m``, not ``INT32_MAX``.

    Examples
    --------
    >>> shl_ssat(3, 2), shl_ssat(INT32_MAX, 2), shl_ssat(INT32_MIN, 2), shl_ssat(-7, 0)
    (12, 2147483644, -2147483648, -7)
    """
    _i32(x, "x")
    _shift(m, 0, 30)
    return sat_bits(x, 32 - m) << m


# --- bit helpers --------------------------------------------------------------------

def clz32(x: int) -> int:
    """Count leading zeros of a uint32 (``pllc_clz32``); ``clz32(0) = 32``.

    Examples
    --------
    >>> clz32(1), clz32(0), clz32(UINT32_MAX)
    (31, 32, 0)
    """
    _u32(x, "x")
    return 32 - x.bit_length()


def clz64(x: int) -> int:
    """Count leading zeros of a uint64 (``pllc_clz64``); ``clz64(0) = 64``.

    Examples
    --------
    >>> clz64(1)
    63
    """
    _u64(x, "x")
    return 64 - x.bit_length()


# --- binary angles ------------------------------------------------------------------

def bam_to_s32(a: int) -> int:
    """A bam32 angle as a signed angle in ``[-pi, pi)`` (``pllc_bam_to_s32``).

    Returns ``a`` if ``a < 2**31``, else ``a - 2**32`` (int32, same LSB).

    Examples
    --------
    >>> bam_to_s32(0xFFFFFFFF), bam_to_s32(1 << 31)
    (-1, -2147483648)
    """
    _u32(a, "a")
    return a if a < 0x80000000 else a - (1 << 32)


def bam_add(a: int, d: int) -> int:
    """Angle plus a signed increment, wrapping modulo one turn (``pllc_bam_add``).

    Parameters
    ----------
    a : int
        bam32 angle.
    d : int
        int32 increment in bam32 LSB (e.g. ``omega * Ts * 2**32 / (2 pi)``).

    Examples
    --------
    >>> bam_add(5, -10) == 2**32 - 5
    True
    """
    _u32(a, "a")
    _i32(d, "d")
    return (a + d) & UINT32_MAX


def bam_diff(a: int, b: int) -> int:
    """Wrapped angle difference ``a - b`` as a signed angle in ``[-pi, pi)`` (``pllc_bam_diff``).

    Examples
    --------
    >>> bam_diff(1, 0xFFFFFFFF)
    2
    """
    _u32(a, "a")
    _u32(b, "b")
    return bam_to_s32((a - b) & UINT32_MAX)


def _sincos(a: int) -> tuple[int, int]:
    t = SIN_TABLE_Q30
    u = (a + 0x800000) & UINT32_MAX       # nearest table point: round the index
    i = u >> 24                           # 0..255
    dd = ((u & 0xFFFFFF) - 0x800000) * 256  # (a - i * 2**24) * 2**8, int32
    s = t[i]
    c = t[(i + 64) & 255]
    dr = _rshr(dd * PI_Q29, 32)           # offset [rad], Q36
    h = _rshr(dr * dr, 32)                # dr**2 / 2, Q41
    sin_ = s + _rshr(c * dr, 36) - _rshr(s * h, 41)
    cos_ = c - _rshr(s * dr, 36) - _rshr(c * h, 41)
    return sin_, cos_


def sin_q30(a: int) -> int:
    """Sine of a bam32 angle in Q30 (``pllc_sin_q30``).

    Table of 256 entries per turn (``SIN_TABLE_Q30``), nearest entry, then the
    second-order Taylor step ``sin(x + d) ~ s + c d - s d**2 / 2`` with ``c`` the
    cosine read from the same table and ``|d| <= pi / 256``. Each term is rounded
    (half up) to Q30 separately.

    Parameters
    ----------
    a : int
        bam32 angle (``2**32`` = 2 pi [rad]).

    Returns
    -------
    int
        ``sin(2 pi a / 2**32) * 2**30``, within ``[-2**30, 2**30]``; measured max
        error ``SIN_MAX_ERR_LSB`` = 332 LSB (3.09e-7) against float64, checked
        exhaustively over all 2**32 angles (as is the output range).

    Examples
    --------
    >>> sin_q30(0), sin_q30(1 << 31), sin_q30(3 << 30)
    (0, 0, -1073741824)
    """
    _u32(a, "a")
    return _sincos(a)[0]


def cos_q30(a: int) -> int:
    """Cosine of a bam32 angle in Q30 (``pllc_cos_q30``); as :func:`sin_q30`.

    Examples
    --------
    >>> cos_q30(0)
    1073741824
    """
    _u32(a, "a")
    return _sincos(a)[1]


def sincos_q30(a: int) -> tuple[int, int]:
    """``(sin_q30(a), cos_q30(a))`` computed together (``pllc_sincos_q30``).

    Examples
    --------
    >>> sincos_q30(1 << 29) == (sin_q30(1 << 29), cos_q30(1 << 29))
    True
    """
    _u32(a, "a")
    return _sincos(a)


# --- division-free ratio, atan2 -----------------------------------------------------

def frac_q31(n: int, d: int) -> int:
    """The ratio ``n / d`` in Q31, ``0 <= n <= d``, ``d > 0`` (``pllc_frac_q31``).

    No division wider than 32 bits: ``d`` is normalised to ``[2**31, 2**32)``,
    its reciprocal is seeded by one 32-bit division of a 16-bit divisor and
    refined by one Newton step, and the product with ``n`` gives the ratio.

    Returns
    -------
    int
        In ``[floor(n * 2**31 / d) - 7, floor(n * 2**31 / d)]`` (measured: -4..0):
        never above the exact value, even for exact ratios, hence at most
        ``2**31 - 1`` (a valid Q31 in [0, 1)).

    Examples
    --------
    >>> frac_q31(1, 2), frac_q31(5, 5), frac_q31(0, 7)     # 0.5 - 2**-31, 1 - 2**-30, 0
    (1073741823, 2147483646, 0)
    """
    _u32(n, "n")
    _u32(d, "d")
    if d == 0 or n > d:
        raise ValueError(f"frac_q31({n}, {d}): need 0 <= n <= d and d > 0")
    return _frac_q31(n, d)


def _frac_q31(n: int, m: int) -> int:
    sh = 32 - m.bit_length()
    m <<= sh                                      # [2**31, 2**32)
    n <<= sh                                      # <= m
    y0 = UINT32_MAX // ((m >> 16) + 1)            # Q16 reciprocal, underestimate
    e = ((1 << 48) - m * y0) >> 3                 # (1 - M y0) in Q45, < 2**31
    y1 = (y0 << 15) + ((y0 * e) >> 30)            # Q31 reciprocal after one Newton step
    return (n * y1) >> 32


def atan2_bam32(y: int, x: int) -> int:
    """Four-quadrant arctangent as a bam32 angle (``pllc_atan2_bam32``).

    ``|x|, |y|`` are taken in uint32 (so ``INT32_MIN`` is fine); the octant
    ratio ``min / max`` comes from :func:`frac_q31`; ``atan`` of it from a
    257-entry table on [0, 1] (``ATAN_TABLE_BAM32``) with linear interpolation;
    the octant is then undone by exact unsigned reflections.

    Parameters
    ----------
    y, x : int
        int32, any common scaling.

    Returns
    -------
    int
        bam32 angle in ``[0, 2**32)``, ``atan2(y, x) mod 2 pi``;
        ``atan2_bam32(0, 0) = 0``. Max error ``ATAN2_MAX_ERR_LSB`` = 850 LSB
        = 1.24e-6 rad = 7.1e-5 deg (table interpolation error).

    Examples
    --------
    >>> atan2_bam32(0, -1) == 1 << 31, atan2_bam32(-1, 0) == 3 << 30
    (True, True)
    """
    _i32(y, "y")
    _i32(x, "x")
    return _atan2_core(y, x)


def _mag_ratio(m: int, r: int) -> int:
    t = HYP_TABLE_Q30
    i, f = r >> 23, r & 0x7FFFFF
    g = t[i] + (((t[i + 1] - t[i]) * f + (1 << 22)) >> 23)
    return (m * g + (1 << 29)) >> 30


def atan2_mag_bam32(y: int, x: int) -> tuple[int, int]:
    """Arctangent and magnitude together (``pllc_atan2_mag_bam32``): ``(atan2_bam32(y, x), mag)``.

    ``mag ~= sqrt(x**2 + y**2)`` as ``max(|x|, |y|) * sqrt(1 + r**2)`` with the octant
    ratio ``r`` of :func:`atan2_bam32` and ``sqrt(1 + r**2)`` from ``HYP_TABLE_Q30`` with
    linear interpolation; ``|mag - hypot| <= MAG_MAX_REL_ERR * hypot + 1/2``.

    Examples
    --------
    >>> atan2_mag_bam32(0, 0), atan2_mag_bam32(0, -5)
    ((0, 0), (2147483648, 5))
    >>> atan2_mag_bam32(3 << 20, 4 << 20)[1] == 5 << 20
    True
    """
    a = atan2_bam32(y, x)
    return a, mag32(y, x)


def mag32(y: int, x: int) -> int:
    """The magnitude of :func:`atan2_mag_bam32` alone (``pllc_mag32``), uint32.

    Examples
    --------
    >>> mag32(INT32_MIN, INT32_MIN)       # 2**31 sqrt(2) = 3037000499.98
    3037000498
    """
    _i32(y, "y")
    _i32(x, "x")
    return _mag32_core(y, x)


# --- square root --------------------------------------------------------------------

def _isqrt64_steps(x: int) -> tuple[int, int, int, int]:
    """isqrt64 with the number of correction steps taken (for the tests' WCET check)."""
    if x == 0:
        return 0, 0, 0, 0
    sh = (64 - x.bit_length()) & ~1                # even: sqrt(x << sh) = sqrt(x) << sh/2
    xn = x << sh                                   # [2**62, 2**64)
    t = xn >> 32                                   # [2**30, 2**32)
    s = 23171 + (((t >> 16) * 46341) >> 16)        # tangent of sqrt at 2**31: ~6 %
    s = (s + t // s) >> 1                          # integer Newton: now >= floor(sqrt(t))
    s = (s + t // s) >> 1
    k1 = 0
    while s * s > t:                               # at most once
        s -= 1
        k1 += 1
    rem = xn - ((s * s) << 32)                     # [0, (2s + 1) 2**32)
    q = (rem >> 17) // s                           # one Newton step on the low half
    r = (s << 16) + q
    if r > UINT32_MAX:
        r = UINT32_MAX
    k2 = 0
    while r * r > xn:
        r -= 1
        k2 += 1
    k3 = 0
    while xn - r * r >= 2 * r + 1:
        r += 1
        k3 += 1
    return r >> (sh >> 1), k1, k2, k3


def isqrt64(x: int) -> int:
    """Exact ``floor(sqrt(x))`` of a uint64 (``pllc_isqrt64``), no 64-bit division.

    Normalise by an even shift, two integer Newton steps with 32-bit divisions
    on the top word, one Newton step with a 32-bit division for the low half,
    then exact corrections (each at most one step).

    Examples
    --------
    >>> isqrt64(0), isqrt64(15), isqrt64(16), isqrt64(2**64 - 1)
    (0, 3, 4, 4294967295)
    """
    _u64(x, "x")
    return _isqrt64_steps(x)[0]


def hypot32(x: int, y: int) -> int:
    """``floor(sqrt(x**2 + y**2))`` of two int32 (``pllc_hypot32``), same scaling as x, y.

    The sum of squares is at most ``2**63`` and is formed in uint64; the result is
    at most 3037000499 (uint32).

    Examples
    --------
    >>> hypot32(3, 4), hypot32(INT32_MIN, INT32_MIN)
    (5, 3037000499)
    """
    _i32(x, "x")
    _i32(y, "y")
    return _isqrt64_steps(x * x + y * y)[0]


# --- composite operations of the generated controller --------------------------------

def dbl(x: int) -> int:
    """``sat32(2 x)`` (``pllc_dbl``, one QADD).

    >>> dbl(INT32_MAX), dbl(-3)
    (2147483647, -6)
    """
    return add_sat32(x, x)


def hp(a: int, b: int, c: int, d: int) -> int:
    """``sat32(mulhr(a, b) + mulhr(c, d))`` (``pllc_hp``)."""
    return add_sat32(mulhr(a, b), mulhr(c, d))


def hm(a: int, b: int, c: int, d: int) -> int:
    """``sat32(mulhr(a, b) - mulhr(c, d))`` (``pllc_hm``)."""
    return sub_sat32(mulhr(a, b), mulhr(c, d))


def mul_q_fits(a: int, k: int, n: int) -> int:
    """``mul_q(a, k, n)`` for a constant ``|k| < 2**n`` (``pllc_mul_q_fits``), ``n <= 62``.

    >>> mul_q_fits(INT32_MIN, -(1 << 20) + 1, 20)
    2147481600
    """
    _i32(a, "a")
    _i32(k, "k")
    _shift(n, 0, 62)
    if not -(1 << n) < k < (1 << n):
        raise ValueError(f"k = {k}: |k| must be below 2**{n}")
    return mul_q(a, k, n)


def mulc(x: int, c) -> int:
    """``x`` times a quantised constant ``c`` (``PLLC_MULC``; ``c`` has ``k, n, hi, m``):
    the "hi" form ``shl_ssat(mulhr(x, k), m)``, else ``mul_q(x, k, n)``."""
    if c.hi:
        return shl_ssat(mulhr(x, c.k), c.m)
    return mul_q(x, c.k, c.n)


def conv_q(x: int, fa: int, fb: int) -> int:
    """Q(fa) -> Q(fb), saturating (``pllc_conv_q``), ``fb - fa <= 31``.

    >>> conv_q(3, 4, 2), conv_q(INT32_MAX, 0, 1)
    (1, 2147483647)
    """
    _i32(x, "x")
    if fb >= fa:
        return shl_sat32(x, fb - fa)
    return rshr32(x, fa - fb)


def conv_hi(x: int, fa: int, fb: int) -> int:
    """Q(fa) -> Q(fb) after a high-word product (``PLLC_CONV_HI``): ``shl_ssat`` left
    (``fb - fa <= 30``), a rounding shift right."""
    return shl_ssat(x, fb - fa) if fb >= fa else rshr32(x, fa - fb)


HYPOT_MAX = 3037000499          # floor(sqrt(2**63)): the largest hypot32


def sq_above(t: int) -> int:
    """Threshold on ``q = x**2 + y**2``: ``floor(sqrt(q)) > t  <=>  q >= sq_above(t)``."""
    _i64(t, "t")
    return 0 if t < 0 else (UINT64_MAX if t >= HYPOT_MAX else (t + 1) * (t + 1))


def sq_below(t: int) -> int:
    """Threshold on ``q``: ``floor(sqrt(q)) < t  <=>  q < sq_below(t)`` (``t`` below 2**32)."""
    _i64(t, "t")
    return 0 if t <= 0 else (t * t) & UINT64_MAX


def sq_mag(x: int, y: int) -> int:
    """``x**2 + y**2`` of two int32, exact in uint64 (``pllc_sq_mag``)."""
    _i32(x, "x")
    _i32(y, "y")
    return x * x + y * y


def below_u64(a: int, b: int) -> int:
    """``a < b`` of two uint64, as 0 or 1 (``pllc_below_u64``)."""
    _u64(a, "a")
    _u64(b, "b")
    return int(a < b)


def sat32_u(x: int) -> int:
    """A uint32 as int32, clamped to ``INT32_MAX`` (``pllc_sat32_u``)."""
    _u32(x, "x")
    return INT32_MAX if x > INT32_MAX else x


def sat_shl64(p: int, n: int) -> int:
    """``sat32(p * 2**n)`` for any int64 ``p``, ``n >= 0`` (``pllc_sat_shl64``)."""
    _i64(p, "p")
    _shift(n, 0, 255)
    return _sat32(p << n)


def rshr_sat32_var(p: int, n: int) -> int:
    """``sat32(rshr64(p, n))`` for ``|p| <= 2**62``, ``1 <= n <= 62`` (``pllc_rshr_sat32_var``)."""
    _i64(p, "p")
    _shift(n, 1, 62)
    if abs(p) > 1 << 62:
        raise ValueError(f"p = {p}: |p| must be at most 2**62")
    return _sat32(_rshr(p, n))


def recip_norm(m: int) -> int:
    """``frac_q31(2**31, m)`` for a normalised ``m`` in ``[2**31, 2**32)`` (``pllc_recip_norm``)."""
    _u32(m, "m")
    if m < 1 << 31:
        raise ValueError(f"m = {m}: not normalised (below 2**31)")
    return _frac_q31(1 << 31, m)


def recip(d: int) -> tuple[int, int]:
    """Reciprocal of a positive int64 (``pllc_recip``): ``(r, e)`` with ``1/d ~= r 2**-e``,
    ``r`` in ``[2**30 - 8, 2**31)``."""
    _i64(d, "d")
    if d <= 0:
        raise ValueError(f"d = {d}: must be positive")
    lz = 64 - d.bit_length()
    return _frac_q31(1 << 31, (d << lz) >> 32), 94 - lz


def mul_recip(num: int, r: int, e: int, sh: int) -> int:
    """``num * r * 2**(sh - e)`` rounded and saturated to int32, ``num`` int64 (``pllc_mul_recip``)."""
    _i64(num, "num")
    _u32(r, "r")
    if r >= 1 << 31:
        raise ValueError(f"r = {r}: a reciprocal of pllc_recip is below 2**31")
    return _mul_recip_core(num, r, e, sh)


def mul_recip32(num: int, r: int, e: int, sh: int) -> int:
    """:func:`mul_recip` for an int32 numerator (``pllc_mul_recip32``), the same value."""
    _i32(num, "num")
    _u32(r, "r")
    if r >= 1 << 31:
        raise ValueError(f"r = {r}: a reciprocal of pllc_recip is below 2**31")
    return _mul_recip_tail(num * r, sh - e)


def _mul_recip_core(num: int, r: int, e: int, sh: int) -> int:
    kn = (num if num >= 0 else -num).bit_length() - 31      # |num| rounded to at most 31 bits
    if kn > 0:
        num = _rshr(num, kn)
    else:
        kn = 0
    return _mul_recip_tail(num * r, kn + sh - e)


def _mul_recip_tail(p: int, tot: int) -> int:
    if tot >= 0:
        return _sat32(p << tot)
    return 0 if -tot > 62 else _sat32(_rshr(p, -tot))


# --- the primitive namespaces the golden model runs on -----------------------------
#: checked mirrors, by their C name without the prefix (``pllc_``): every argument is
#: checked against its C type and precondition (a ValueError where the C would do
#: something else)
PRIMITIVES = {name: globals()[name] for name in (
    "sat32", "sat_bits", "add_sat32", "sub_sat32", "neg_sat32", "add_sat64", "shl_sat32", "rshr64",
    "rshr32", "rshr64_b", "rshr_sat32_b", "rshr_sat32", "mul_q", "mulhr", "shl_ssat", "clz32", "clz64",
    "bam_to_s32", "bam_add", "bam_diff", "sincos_q30", "frac_q31", "atan2_bam32", "atan2_mag_bam32",
    "mag32", "isqrt64", "hypot32", "dbl", "hp", "hm", "mul_q_fits", "mulc", "conv_q", "conv_hi",
    "sq_above", "sq_below", "sq_mag", "below_u64", "sat32_u", "sat_shl64", "rshr_sat32_var",
    "recip_norm", "recip", "mul_recip", "mul_recip32")}


def _fast() -> dict:
    """The same functions without the argument checks, for simulation speed: each is
    tested equal to its checked mirror (``tests/test_fixed_runtime.py``). Only the
    bodies that are a line or two are written again; the others are the checked
    functions' own cores."""
    I32_MAX, I32_MIN, U32 = INT32_MAX, INT32_MIN, UINT32_MAX

    def sat32(x):
        return I32_MAX if x > I32_MAX else (I32_MIN if x < I32_MIN else x)

    def add_sat32(a, b):
        x = a + b
        return I32_MAX if x > I32_MAX else (I32_MIN if x < I32_MIN else x)

    def sub_sat32(a, b):
        x = a - b
        return I32_MAX if x > I32_MAX else (I32_MIN if x < I32_MIN else x)

    def neg_sat32(a):
        return I32_MAX if a == I32_MIN else -a

    def mulhr(a, b):
        return (a * b + 0x80000000) >> 32

    def shl_ssat(x, m):
        if m == 0:
            return x
        lim = 1 << (31 - m)
        return (lim - 1 if x >= lim else (-lim if x < -lim else x)) << m

    def sat_bits(x, n):
        lim = 1 << (n - 1)
        return lim - 1 if x >= lim else (-lim if x < -lim else x)

    def rshr32(x, n):
        return x if n == 0 else (x >> n) + ((x >> (n - 1)) & 1)

    def mul_q(a, b, n):
        return sat32(_rshr(a * b, n))

    def dbl(x):
        return add_sat32(x, x)

    def hp(a, b, c, d):
        return add_sat32((a * b + 0x80000000) >> 32, (c * d + 0x80000000) >> 32)

    def hm(a, b, c, d):
        return sub_sat32((a * b + 0x80000000) >> 32, (c * d + 0x80000000) >> 32)

    def mulc(x, c):
        if c.hi:
            return shl_ssat((x * c.k + 0x80000000) >> 32, c.m)
        return sat32(_rshr(x * c.k, c.n))

    def conv_q(x, fa, fb):
        return sat32(x << (fb - fa)) if fb >= fa else rshr32(x, fa - fb)

    def conv_hi(x, fa, fb):
        return shl_ssat(x, fb - fa) if fb >= fa else rshr32(x, fa - fb)

    def bam_diff(a, b):
        d = (a - b) & U32
        return d - (1 << 32) if d & 0x80000000 else d

    def bam_to_s32(a):
        return a - (1 << 32) if a & 0x80000000 else a

    def bam_add(a, d):
        return (a + d) & U32

    def atan2_bam32(y, x):
        return _atan2_core(y, x)

    def mag32(y, x):
        return _mag32_core(y, x)

    def atan2_mag_bam32(y, x):
        return _atan2_core(y, x), _mag32_core(y, x)

    def sq_mag(x, y):
        return x * x + y * y

    def below_u64(a, b):
        return int(a < b)

    def sq_above(t):
        return 0 if t < 0 else (UINT64_MAX if t >= HYPOT_MAX else (t + 1) * (t + 1))

    def sq_below(t):
        return 0 if t <= 0 else (t * t) & UINT64_MAX

    def sat32_u(x):
        return I32_MAX if x > I32_MAX else x

    def isqrt64(x):
        return _isqrt64_steps(x)[0]

    def recip(d):
        lz = 64 - d.bit_length()
        return _frac_q31(1 << 31, (d << lz) >> 32), 94 - lz

    mul_recip = _mul_recip_core

    def mul_recip32(num, r, e, sh):
        return _mul_recip_tail(num * r, sh - e)

    fast = dict(PRIMITIVES)
    fast.update({k: v for k, v in locals().items() if k in PRIMITIVES})
    fast["sincos_q30"] = _sincos
    return fast


def _atan2_core(y: int, x: int) -> int:
    ax = -x if x < 0 else x
    ay = -y if y < 0 else y
    swap = ay > ax
    m, n = (ay, ax) if swap else (ax, ay)
    if m == 0:
        return 0
    r = _frac_q31(n, m)
    i = r >> 23
    t = ATAN_TABLE_BAM32
    a = t[i] + (((t[i + 1] - t[i]) * (r & 0x7FFFFF) + (1 << 22)) >> 23)
    if swap:
        a = 0x40000000 - a
    if x < 0:
        a = 0x80000000 - a
    if y < 0:
        a = (-a) & UINT32_MAX
    return a


def _mag32_core(y: int, x: int) -> int:
    ax = -x if x < 0 else x
    ay = -y if y < 0 else y
    m, n = (ay, ax) if ay > ax else (ax, ay)
    return 0 if m == 0 else _mag_ratio(m, _frac_q31(n, m))


#: the fast namespace (same names, same values, no checks)
FAST = _fast()
