"""The fixed-point runtime ``pllc_fixed.h`` wrapped for tests and benchmarks.

One table of wrappers (:data:`WRAPPERS`: name, C return type, parameters, C expression,
Python mirror from :mod:`pll_codegen.fixedpoint`) gives the C source of the wrappers
(:data:`WRAP_SRC`, each helper as an out-of-line function ``w_<name>``), their
declarations (:data:`WRAP_DEFS`, also a cffi ``cdef``), the mirror of each
(:data:`MIRROR`) and the marshalling of :func:`arm_machine`, which runs the wrappers'
ARM build (:func:`arm_elf`, ``arm-none-eabi-gcc`` with the firmware's flags) on an
emulated Cortex-M4 (unicorn). ``tests/test_fixed_runtime.py`` checks the C against the
mirror with it; ``bench/bench_fixed_runtime.py`` times and counts the helpers.
"""
from __future__ import annotations

import shutil
from pathlib import Path

from pll_codegen import fixedpoint as fx
from pll_codegen.emit import runtime_dir

from .cbuild import build_exe

__all__ = ["RUNTIME", "RECIP_SH", "ARM_FLAGS", "ARM_CC", "WRAPPERS", "SPEC", "MIRROR", "WRAP_DEFS", "WRAP_SRC",
           "arm_elf", "arm_machine"]

#: the folder of pllc_fixed.h
RUNTIME = runtime_dir()
#: the firmware's code generation flags (firmware_stm32f407/Makefile) and warnings as errors
ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-O2",
             "-Wall", "-Wextra", "-Werror"]
ARM_CC = shutil.which("arm-none-eabi-gcc")

#: the net shifts the reciprocal products are tested at (the solve's are constants near 0)
RECIP_SH = (("m40", -40), ("m1", -1), ("0", 0), ("20", 20))


def _pos(d):
    """pos_ of the C wrapper: the solve's divisors are positive."""
    return d if d > 0 else (fx.INT64_MAX if d == fx.INT64_MIN else (1 if d == 0 else -d))


# --- one table of wrappers: C source, cffi cdef, harness dispatch, ARM marshalling ----------
# (name, C return type, [(C param type, name)], C expression, mirror)
WRAPPERS = [
    ("sat32", "int32_t", [("int64_t", "x")], "pllc_sat32(x)", fx.sat32),
    ("sat_bits", "int32_t", [("int32_t", "x"), ("unsigned", "n")], "pllc_sat_bits(x, n)", fx.sat_bits),
    ("add_sat32", "int32_t", [("int32_t", "a"), ("int32_t", "b")], "pllc_add_sat32(a, b)", fx.add_sat32),
    ("sub_sat32", "int32_t", [("int32_t", "a"), ("int32_t", "b")], "pllc_sub_sat32(a, b)", fx.sub_sat32),
    ("neg_sat32", "int32_t", [("int32_t", "a")], "pllc_neg_sat32(a)", fx.neg_sat32),
    ("add_sat64", "int64_t", [("int64_t", "a"), ("int64_t", "b")], "pllc_add_sat64(a, b)", fx.add_sat64),
    ("shl_sat32", "int32_t", [("int32_t", "x"), ("unsigned", "n")], "pllc_shl_sat32(x, n)", fx.shl_sat32),
    ("rshr64", "int64_t", [("int64_t", "x"), ("unsigned", "n")], "pllc_rshr64(x, n)", fx.rshr64),
    ("rshr_sat32", "int32_t", [("int64_t", "x"), ("unsigned", "n")], "pllc_rshr_sat32(x, n)", fx.rshr_sat32),
    ("mul_q", "int32_t", [("int32_t", "a"), ("int32_t", "b"), ("unsigned", "n")], "pllc_mul_q(a, b, n)",
     fx.mul_q),
    ("rshr32", "int32_t", [("int32_t", "x"), ("unsigned", "n")], "pllc_rshr32(x, n)", fx.rshr32),
    ("mulhr", "int32_t", [("int32_t", "a"), ("int32_t", "b")], "pllc_mulhr(a, b)", fx.mulhr),
    ("shl_ssat", "int32_t", [("int32_t", "x"), ("unsigned", "m")], "pllc_shl_ssat(x, m)", fx.shl_ssat),
    # as generated code writes them: a constant shift (SSAT #29, LSL #3)
    ("mulhr_shl3", "int32_t", [("int32_t", "a"), ("int32_t", "b")], "PLLC_SHL_SSAT(pllc_mulhr(a, b), 3)",
     lambda a, b: fx.shl_ssat(fx.mulhr(a, b), 3)),
    ("ssat21", "int32_t", [("int32_t", "x")], "PLLC_SSAT(x, 21)", lambda x: fx.sat_bits(x, 21)),
    ("shl_ssat0", "int32_t", [("int32_t", "x")], "PLLC_SHL_SSAT(x, 0)", lambda x: x),
    # bounded rounding shift: precondition x <= INT64_MAX - 2^(n-1), driven with what it is
    # used on (int32 x int32 products, n <= 62) and at the edge of the precondition
    ("rshr64_b", "int64_t", [("int32_t", "a"), ("int32_t", "b"), ("unsigned", "n")],
     "pllc_rshr64_b((int64_t)a * b, n)", lambda a, b, n: fx.rshr64_b(a * b, n)),
    ("rshr_sat32_b", "int32_t", [("int32_t", "a"), ("int32_t", "b"), ("unsigned", "n")],
     "pllc_rshr_sat32_b((int64_t)a * b, n)", lambda a, b, n: fx.rshr_sat32_b(a * b, n)),
    ("rshr64_b_top", "int64_t", [("unsigned", "n")],
     "pllc_rshr64_b(INT64_MAX - (int64_t)((UINT64_C(1) << n) >> 1), n)",
     lambda n: fx.rshr64_b(fx.INT64_MAX - ((1 << n) >> 1), n)),
    ("rshr64_b_bottom", "int64_t", [("unsigned", "n")], "pllc_rshr64_b(INT64_MIN, n)",
     lambda n: fx.rshr64_b(fx.INT64_MIN, n)),
    # constant shifts, as generated code writes them
    ("mul_q15", "int32_t", [("int32_t", "a"), ("int32_t", "b")], "pllc_mul_q(a, b, 15)",
     lambda a, b: fx.mul_q(a, b, 15)),
    ("mul_q30", "int32_t", [("int32_t", "a"), ("int32_t", "b")], "pllc_mul_q(a, b, 30)",
     lambda a, b: fx.mul_q(a, b, 30)),
    ("mul_q31", "int32_t", [("int32_t", "a"), ("int32_t", "b")], "pllc_mul_q(a, b, 31)",
     lambda a, b: fx.mul_q(a, b, 31)),
    ("mac_sat64", "int64_t", [("int64_t", "acc"), ("int32_t", "a"), ("int32_t", "b")],
     "pllc_mac_sat64(acc, a, b)", fx.mac_sat64),
    ("clz32", "unsigned", [("uint32_t", "x")], "pllc_clz32(x)", fx.clz32),
    ("clz64", "unsigned", [("uint64_t", "x")], "pllc_clz64(x)", fx.clz64),
    ("bam_to_s32", "int32_t", [("uint32_t", "a")], "pllc_bam_to_s32(a)", fx.bam_to_s32),
    ("bam_add", "uint32_t", [("uint32_t", "a"), ("int32_t", "d")], "pllc_bam_add(a, d)", fx.bam_add),
    ("bam_diff", "int32_t", [("uint32_t", "a"), ("uint32_t", "b")], "pllc_bam_diff(a, b)", fx.bam_diff),
    ("sin_q30", "int32_t", [("uint32_t", "a")], "pllc_sin_q30(a)", fx.sin_q30),
    ("cos_q30", "int32_t", [("uint32_t", "a")], "pllc_cos_q30(a)", fx.cos_q30),
    ("frac_q31", "int32_t", [("uint32_t", "n"), ("uint32_t", "d")], "pllc_frac_q31(n, d)", fx.frac_q31),
    ("atan2_bam32", "uint32_t", [("int32_t", "y"), ("int32_t", "x")], "pllc_atan2_bam32(y, x)",
     fx.atan2_bam32),
    ("mag32", "uint32_t", [("int32_t", "y"), ("int32_t", "x")], "pllc_mag32(y, x)", fx.mag32),
    # the combined function, one result each (the angle must be pllc_atan2_bam32's)
    ("atan2_mag_a", "uint32_t", [("int32_t", "y"), ("int32_t", "x")],
     "atan2_mag_a_(y, x)", lambda y, x: fx.atan2_mag_bam32(y, x)[0]),
    ("atan2_mag_m", "uint32_t", [("int32_t", "y"), ("int32_t", "x")],
     "atan2_mag_m_(y, x)", lambda y, x: fx.atan2_mag_bam32(y, x)[1]),
    ("isqrt64", "uint32_t", [("uint64_t", "x")], "pllc_isqrt64(x)", fx.isqrt64),
    ("hypot32", "uint32_t", [("int32_t", "x"), ("int32_t", "y")], "pllc_hypot32(x, y)", fx.hypot32),
    # composite operations of the generated controller (moved from its template)
    ("dbl", "int32_t", [("int32_t", "x")], "pllc_dbl(x)", fx.dbl),
    ("hp", "int32_t", [("int32_t", "a"), ("int32_t", "b"), ("int32_t", "c"), ("int32_t", "d")],
     "pllc_hp(a, b, c, d)", fx.hp),
    ("hm", "int32_t", [("int32_t", "a"), ("int32_t", "b"), ("int32_t", "c"), ("int32_t", "d")],
     "pllc_hm(a, b, c, d)", fx.hm),
    # |k| < 2^n by construction: k reduced into the window (as the generated code's K_FITS choice)
    ("mul_q_fits", "int32_t", [("int32_t", "a"), ("int32_t", "k"), ("unsigned", "n")],
     "pllc_mul_q_fits(a, n == 0u ? 0 : k >> (32u - (n < 31u ? n : 31u)), n)",
     lambda a, k, n: fx.mul_q_fits(a, 0 if n == 0 else k >> (32 - min(n, 31)), n)),
    ("conv_q", "int32_t", [("int32_t", "x"), ("unsigned", "fa"), ("unsigned", "fb")],
     "pllc_conv_q(x, (int)fa, (int)fb)", fx.conv_q),
    ("conv_hi_up", "int32_t", [("int32_t", "x")], "PLLC_CONV_HI(x, 10, 17)", lambda x: fx.conv_hi(x, 10, 17)),
    ("conv_hi_down", "int32_t", [("int32_t", "x")], "PLLC_CONV_HI(x, 17, 10)", lambda x: fx.conv_hi(x, 17, 10)),
    ("sq_above", "uint64_t", [("int64_t", "t")], "pllc_sq_above(t)", fx.sq_above),
    ("sq_below", "uint64_t", [("int64_t", "t")], "pllc_sq_below(t)", fx.sq_below),
    ("sq_mag", "uint64_t", [("int32_t", "x"), ("int32_t", "y")], "pllc_sq_mag(x, y)", fx.sq_mag),
    ("below_u64", "int", [("uint64_t", "a"), ("uint64_t", "b")], "pllc_below_u64(a, b)", fx.below_u64),
    ("sat32_u", "int32_t", [("uint32_t", "x")], "pllc_sat32_u(x)", fx.sat32_u),
    ("sat_shl64", "int32_t", [("int64_t", "p"), ("unsigned", "n")], "pllc_sat_shl64(p, n)", fx.sat_shl64),
    # |p| <= 2^62 as the solve uses it: an int32 x uint31 product
    ("rshr_sat32_var", "int32_t", [("int32_t", "a"), ("int32_t", "b"), ("unsigned", "n")],
     "pllc_rshr_sat32_var((int64_t)a * (b & INT32_MAX), n)",
     lambda a, b, n: fx.rshr_sat32_var(a * (b & fx.INT32_MAX), n)),
    ("recip_norm", "uint32_t", [("uint32_t", "m")], "pllc_recip_norm(m | UINT32_C(0x80000000))",
     lambda m: fx.recip_norm(m | 0x80000000)),
    ("recip_r", "uint32_t", [("int64_t", "d")], "recip_r_(d)", lambda d: fx.recip(_pos(d))[0]),
    ("recip_e", "int32_t", [("int64_t", "d")], "recip_e_(d)", lambda d: fx.recip(_pos(d))[1]),
    # fixed shifts (the four argument registers of the ARM harness hold num and d)
    *[(f"mul_recip_{tag}", "int32_t", [("int64_t", "num"), ("int64_t", "d")], f"mul_recip_(num, d, {sh})",
       (lambda sh: lambda num, d: fx.mul_recip(num, *fx.recip(_pos(d)), sh))(sh)) for tag, sh in RECIP_SH],
    *[(f"mul_recip32_{tag}", "int32_t", [("int32_t", "num"), ("int64_t", "d")], f"mul_recip32_(num, d, {sh})",
       (lambda sh: lambda num, d: fx.mul_recip32(num, *fx.recip(_pos(d)), sh))(sh)) for tag, sh in RECIP_SH],
    # the one implementation-defined assumption: arithmetic >> of negative values
    ("asr32", "int32_t", [("int32_t", "x"), ("unsigned", "n")], "x >> n", lambda x, n: x >> n),
    ("asr64", "int64_t", [("int64_t", "x"), ("unsigned", "n")], "x >> n", lambda x, n: x >> n),
]
SPEC = {w[0]: w for w in WRAPPERS}
MIRROR = {w[0]: w[4] for w in WRAPPERS}
MIRROR["sincos_q30"] = fx.sincos_q30


def _params(w):
    return ", ".join(f"{t} {n}" for t, n in w[2])


WRAP_DEFS = "\n".join(f"{w[1]} w_{w[0]}({_params(w)});" for w in WRAPPERS) + (
    "\nvoid w_sincos_q30(uint32_t a, int32_t *s, int32_t *c);\nint w_version(void);\n")
WRAP_SRC = '#include "pllc_fixed.h"\n' + """
static uint32_t atan2_mag_a_(int32_t y, int32_t x) { uint32_t m; return pllc_atan2_mag_bam32(y, x, &m); }
/* the reciprocal's arguments as the solve passes them: d > 0, sh in [-64, 63] */
static int64_t pos_(int64_t d) { return d > 0 ? d : (d == INT64_MIN ? INT64_MAX : (d == 0 ? 1 : -d)); }
static uint32_t recip_r_(int64_t d) { uint32_t r; int e; pllc_recip(pos_(d), &r, &e); return r; }
static int32_t recip_e_(int64_t d) { uint32_t r; int e; pllc_recip(pos_(d), &r, &e); return e; }
static int32_t mul_recip_(int64_t num, int64_t d, int32_t sh)
{ uint32_t r; int e; pllc_recip(pos_(d), &r, &e); return pllc_mul_recip(num, r, e, (int)sh); }
static int32_t mul_recip32_(int32_t num, int64_t d, int32_t sh)
{ uint32_t r; int e; pllc_recip(pos_(d), &r, &e); return pllc_mul_recip32(num, r, e, (int)sh); }
static uint32_t atan2_mag_m_(int32_t y, int32_t x) { uint32_t m; (void)pllc_atan2_mag_bam32(y, x, &m); return m; }
""" + WRAP_DEFS + "\n".join(
    f"{w[1]} w_{w[0]}({_params(w)}) {{ return {w[3]}; }}" for w in WRAPPERS) + """
void w_sincos_q30(uint32_t a, int32_t *s, int32_t *c) { pllc_sincos_q30(a, s, c); }
int w_version(void) { return PLLC_FIXED_VERSION; }
"""


def arm_elf() -> Path:
    """The wrappers linked for a bare Cortex-M4 (flash at 0x08000000, no C library)."""
    return build_exe(WRAP_SRC, name="arm_wrappers_elf", cc=ARM_CC,
                     args=[*ARM_FLAGS, "-nostdlib", "-nostartfiles", "-Wl,-Ttext=0x08000000", "-Wl,-e,0",
                           "-Wl,--no-warn-rwx-segments"], include_dirs=[RUNTIME], suffix=".elf")


def arm_machine(elf_path: Path, count_insns: bool = False):
    """An emulated Cortex-M4 (unicorn) holding the wrappers; returns ``run(name, args)``.

    ``run`` passes the arguments per AAPCS, calls ``w_<name>`` and returns what the
    mirror returns; with ``count_insns`` it returns ``(value, instructions executed)``.
    """
    import unicorn
    from unicorn import arm_const as A

    from pll_codegen.elf import ElfImage

    uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
    uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
    flash, ram, stop = 0x08000000, 0x20000000, 0x08080000
    uc.mem_map(flash, 0x100000)
    uc.mem_map(ram, 0x20000)
    uc.mem_write(stop, b"\x00\xbf\x00\xbf")  # nop; nop
    img = ElfImage(elf_path)
    for addr, data in img.loads:
        uc.mem_write(addr, data)
    syms = {s.name[2:]: s.addr for s in img.symbols if s.name.startswith("w_")}
    regs = [A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3]
    counter = [0]
    if count_insns:
        def _hook(_uc, addr, _size, _data):
            if addr != stop:
                counter[0] += 1
        uc.hook_add(unicorn.UC_HOOK_CODE, _hook)

    def run(name, args):
        if name == "sincos_q30":
            params, ret, args = [("uint32_t", 0), ("ptr", 0), ("ptr", 0)], "void", (args[0], ram + 0x100, ram + 0x104)
        else:
            _, ret, params, _, _ = SPEC[name]
        r = 0
        for (t, _), v in zip(params, args):
            if t in ("int64_t", "uint64_t"):
                r += r & 1                      # AAPCS: 64-bit values in an even register pair
                uc.reg_write(regs[r], v & 0xFFFFFFFF)
                uc.reg_write(regs[r + 1], (v >> 32) & 0xFFFFFFFF)
                r += 2
            else:
                uc.reg_write(regs[r], v & 0xFFFFFFFF)
                r += 1
        uc.reg_write(A.UC_ARM_REG_SP, ram + 0x10000)
        uc.reg_write(A.UC_ARM_REG_LR, stop | 1)
        counter[0] = 0
        uc.emu_start(syms[name] | 1, stop, count=10000)
        if ret == "void":
            v = tuple(int.from_bytes(uc.mem_read(ram + o, 4), "little", signed=True) for o in (0x100, 0x104))
        else:
            v = uc.reg_read(A.UC_ARM_REG_R0)
            if ret in ("int64_t", "uint64_t"):
                v |= uc.reg_read(A.UC_ARM_REG_R1) << 32
            bits = 64 if ret in ("int64_t", "uint64_t") else 32
            if ret.startswith("int") and v >> (bits - 1):
                v -= 1 << bits
        return (v, counter[0]) if count_insns else v

    return run
