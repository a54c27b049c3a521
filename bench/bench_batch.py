"""The batched SIL's throughput per core against K, beside the single-run SIL.

The points are the built-in `tolerance` sweep's (its first ones, each a different plant,
sensor errors and DC source) on its scenario, cut to --seconds of simulated time. For the
single run: ``host_sim.runner.run_scenario(..., "sil")`` one point after the other; for
each K: one ``host_sim.batch.BatchSil.run`` of K points. Prints simulated seconds per wall
second on one core (the process is single-threaded: numpy with one BLAS thread), and the
peak memory of the batch's record.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_batch.py [--seconds 0.5] [--k 1,8,32,64,128,256,512]``
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    from host_sim.batch import BatchSil
    from host_sim.runner import run_scenario
    from pll_codegen.sweep_spec import load_spec
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.5)
    ap.add_argument("--k", default="1,8,32,64,128,256,512")
    ap.add_argument("--singles", type=int, default=4, help="single runs to time")
    a = ap.parse_args()
    spec = load_spec("tolerance")
    pts = spec.points()
    ks = [int(x) for x in a.k.split(",")]
    cfg = spec.apply(pts[0])[0]
    scns = [dataclasses.replace(spec.apply(p)[1], duration=a.seconds) for p in pts[:max(ks + [a.singles])]]
    run_scenario(cfg, scns[0], "sil")                      # builds and loads the library
    t = time.perf_counter()
    for s in scns[:a.singles]:
        run_scenario(cfg, s, "sil")
    single = a.singles * a.seconds / (time.perf_counter() - t)
    print(f"scenario {spec.scenario_ref} cut to {a.seconds} s, the tolerance sweep's points")
    print(f"single-run SIL: {single:6.2f} x real time per core")
    b = BatchSil(cfg)
    for k in ks:
        t = time.perf_counter()
        b.run(scns[:k])
        w = time.perf_counter() - t
        n = int(round(a.seconds / cfg.ts_s))
        rec_mb = n * k * 37 / 1e6                         # 37 B per instance and period (the record)
        print(f"batch K={k:4d}:   {k * a.seconds / w:6.2f} x real time per core ({w / n / k * 1e6:5.2f} us per "
              f"instance and period; the record {rec_mb * (1.3 / a.seconds):.0f} MB for 1.3 s)")


if __name__ == "__main__":
    main()
