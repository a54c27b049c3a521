"""Cost of the fixed-point runtime helpers.

Prints, per helper: host ns/call (timed inside C, -O2, no cffi overhead), the Python
mirror's us/call (what the integer golden model pays), and, when arm-none-eabi-gcc
and unicorn are available, the Cortex-M4 instructions executed per call (min / mean /
max over random inputs; instructions, not cycles: UDIV takes 2-12 cycles, loads from
flash add wait states).

Run: ``.venv/bin/python bench/bench_fixed_runtime.py``
"""
from __future__ import annotations

import random
import timeit

from host_sim import fixed_runtime as T     # the wrapper table, the ARM build and runner
from host_sim.cbuild import build_cffi
from pll_codegen import fixedpoint as fx

N = 1 << 20
BENCH = {  # name: C loop body over the input arrays (i: int32, j: int32, u: uint32, w: uint64)
    "mul_q15": "acc += (uint32_t)pllc_mul_q(i[k], j[k], 15);",
    "mul_q(n)": "acc += (uint32_t)pllc_mul_q(i[k], j[k], u[k] & 63u);",
    "add_sat32": "acc += (uint32_t)pllc_add_sat32(i[k], j[k]);",
    "sin_q30": "acc += (uint32_t)pllc_sin_q30(u[k]);",
    "sincos_q30": "{ int32_t s, c; pllc_sincos_q30(u[k], &s, &c); acc += (uint32_t)(s ^ c); }",
    "atan2_bam32": "acc += pllc_atan2_bam32(i[k], j[k]);",
    "frac_q31": "acc += (uint32_t)pllc_frac_q31(u[k] >> 1, (u[k] >> 1) + 1u);",
    "isqrt64": "acc += pllc_isqrt64(w[k]);",
    "hypot32": "acc += pllc_hypot32(i[k], j[k]);",
}
MIRROR_CALL = {
    "mul_q15": lambda a: fx.mul_q(a[0], a[1], 15), "mul_q(n)": lambda a: fx.mul_q(a[0], a[1], a[2] & 63),
    "add_sat32": lambda a: fx.add_sat32(a[0], a[1]), "sin_q30": lambda a: fx.sin_q30(a[2]),
    "sincos_q30": lambda a: fx.sincos_q30(a[2]), "atan2_bam32": lambda a: fx.atan2_bam32(a[0], a[1]),
    "frac_q31": lambda a: fx.frac_q31(a[2] >> 1, (a[2] >> 1) + 1), "isqrt64": lambda a: fx.isqrt64(a[3]),
    "hypot32": lambda a: fx.hypot32(a[0], a[1]),
}
ARM_NAME = {"mul_q(n)": "mul_q"}


def host_lib():
    fns = "\n".join(f"""
double bench_{n.replace('(n)', '_n')}(const int32_t *i, const int32_t *j, const uint32_t *u, const uint64_t *w,
                   size_t n, uint32_t *sink)
{{
    struct timespec t0, t1;
    uint32_t acc = 0;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (size_t k = 0; k < n; k++) {body}
    clock_gettime(CLOCK_MONOTONIC, &t1);
    *sink = acc;
    return ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n;
}}""" for n, body in BENCH.items())
    cdef = "\n".join(f"double bench_{n.replace('(n)', '_n')}(const int32_t *, const int32_t *, const uint32_t *, "
                     "const uint64_t *, size_t, uint32_t *);" for n in BENCH)
    src = "#include <time.h>\n#include <stddef.h>\n#include \"pllc_fixed.h\"\n" + fns
    return build_cffi(cdef, src, name="pllc_bench", include_dirs=[T.RUNTIME], extra_compile_args=["-O2"])


def main():
    import numpy as np

    rng = np.random.default_rng(0)
    i = rng.integers(-2**31, 2**31, N, dtype=np.int64).astype(np.int32)
    j = rng.integers(-2**31, 2**31, N, dtype=np.int64).astype(np.int32)
    u = rng.integers(0, 2**32, N, dtype=np.uint64).astype(np.uint32)
    w = rng.integers(0, 2**63, N, dtype=np.uint64) >> rng.integers(0, 63, N).astype(np.uint64)
    ffi, lib = host_lib()
    buf = [ffi.from_buffer(t, a) for t, a in (("int32_t[]", i), ("int32_t[]", j), ("uint32_t[]", u),
                                                ("uint64_t[]", w))]
    sink = ffi.new("uint32_t *")
    samples = [(int(i[k]), int(j[k]), int(u[k]), int(w[k])) for k in range(2000)]

    arm = None
    if T.ARM_CC:
        try:
            arm = T.arm_machine(T.arm_elf(), count_insns=True)
        except ImportError:
            arm = None
    print(f"{'helper':12s} {'host ns':>8s} {'mirror us':>10s} {'M4 insns min/mean/max':>24s}")
    for name in BENCH:
        ns = min(getattr(lib, f"bench_{name.replace('(n)', '_n')}")(*buf, N, sink) for _ in range(3))
        f = MIRROR_CALL[name]
        us = timeit.timeit(lambda: [f(a) for a in samples], number=1) / len(samples) * 1e6
        col = ""
        if arm is not None:
            an = ARM_NAME.get(name, name)
            counts = []
            for a in random.Random(1).sample(samples, 300):
                args = {"mul_q15": (a[0], a[1]), "mul_q": (a[0], a[1], a[2] & 63), "add_sat32": (a[0], a[1]),
                        "sin_q30": (a[2],), "sincos_q30": (a[2],), "atan2_bam32": (a[0], a[1]),
                        "frac_q31": (a[2] >> 1, (a[2] >> 1) + 1), "isqrt64": (a[3],), "hypot32": (a[0], a[1])}[an]
                counts.append(arm(an, args)[1])              # incl. the final bx lr
            col = f"{min(counts):6d} / {sum(counts) / len(counts):5.1f} / {max(counts):4d}"
        print(f"{name:12s} {ns:8.2f} {us:10.2f} {col:>24s}")
    if arm is None:
        print("(no arm-none-eabi-gcc or unicorn: ARM counts skipped)")


if __name__ == "__main__":
    main()
