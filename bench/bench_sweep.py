"""A built-in sweep on a LocalCluster and on a scheduler started separately: wall time, pass
rate, the worst runs, and whether the two give the same results.

1. ``pll-codegen sweep SPEC --workers N --out DIR/local`` (a LocalCluster of N processes);
2. ``dask scheduler`` and ``dask worker --nworkers N --nthreads 1`` as processes of their own,
   then ``pll-codegen sweep SPEC --scheduler tcp://127.0.0.1:PORT --out DIR/remote``;
3. the two ``results.parquet`` compared column by column (``wall_s`` aside).

Run: ``.venv/bin/python bench/bench_sweep.py [--spec tolerance] [--runs N] [--workers 2] [--out out/bench_sweep]``
"""
from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sweep(args: list[str]) -> float:
    t = time.perf_counter()
    r = subprocess.run([str(BIN / "pll-codegen"), "sweep", *args], capture_output=True, text=True)
    w = time.perf_counter() - t
    print(r.stdout.strip())
    if r.returncode:
        print(r.stderr, file=sys.stderr)
        raise SystemExit(r.returncode)
    return w


def main() -> None:
    import pyarrow.parquet as pq
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="tolerance")
    ap.add_argument("--runs", type=int, default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="out/bench_sweep")
    a = ap.parse_args()
    out = Path(a.out)
    shutil.rmtree(out, ignore_errors=True)
    extra = ["--runs", str(a.runs)] if a.runs else []
    print(f"== LocalCluster of {a.workers} workers")
    w_local = _sweep([a.spec, *extra, "--workers", str(a.workers), "--out", str(out / "local")])
    port = _free_port()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    sched = subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--dashboard-address", ":0"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    work = subprocess.Popen([str(BIN / "dask"), "worker", f"tcp://127.0.0.1:{port}", "--nworkers",
                             str(a.workers), "--nthreads", "1"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)
    try:
        time.sleep(8)
        print(f"== dask scheduler (pid {sched.pid}) and dask worker (pid {work.pid}) on port {port}")
        w_remote = _sweep([a.spec, *extra, "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(out / "remote")])
    finally:
        for p in (work, sched):
            p.terminate()
            p.wait(30)
    ta = pq.read_table(out / "local" / "results.parquet").to_pydict()
    tb = pq.read_table(out / "remote" / "results.parquet").to_pydict()
    cols = [c for c in ta if c != "wall_s"]
    diff = [c for c in cols if ta[c] != tb.get(c)]
    n = len(ta["run"])
    print(f"wall: LocalCluster {w_local:.1f} s, separate scheduler {w_remote:.1f} s ({n} runs, "
          f"{a.workers} workers)")
    print("the same results: " + ("yes, every column of every run" if not diff else f"NO: {diff}"))
    raise SystemExit(1 if diff else 0)


if __name__ == "__main__":
    main()
