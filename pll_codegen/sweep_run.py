"""``pll-codegen sweep``: a sweep specification's runs on Dask, one row per run.

The points of a :class:`pll_codegen.sweep_spec.SweepSpec` are cut into chunks; each
chunk is one Dask task (:func:`run_chunk`) that runs its points in closed loop with
the chosen controller and returns one row per point: the run's index, its parameters,
the kept metrics, each criterion's verdict and ``pass`` (all of them), ``error`` (empty,
or the exception that stopped that point) and ``wall_s``. A point that raises is
recorded with its error and the rest of its chunk runs on; a task that fails as a whole
(a worker lost) is retried (``retries``) and then recorded for each of its points. Rows
are appended to ``results.csv`` as chunks finish, so nothing done is lost; at the end
``results.parquet`` (pyarrow) holds the same rows, typed. ``resume`` skips the runs
already in ``results.csv`` without an error.

The cluster: a ``dask.distributed.LocalCluster`` of ``workers`` processes (one thread
each; default one per core) unless ``scheduler`` names a running one
(``tcp://host:8786``); the dashboard's address is printed.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable

from .config import ConfigError
from .sweep_spec import SweepSpec, columns, metric_value, typed

__all__ = ["CONTROLLERS", "run_chunk", "run_sweep", "read_rows", "spec_digest", "SweepResult"]

CONTROLLERS = ("float", "fixed", "sil")
#: the batched SIL's instances per task (bench/bench_batch.py: the throughput per core
#: against K; docs in the README)
BATCH_K = 256


def spec_digest(spec: SweepSpec, controller: str = "sil") -> str:
    """A digest of what decides the runs' results: tables, sampling, parameters, metrics,
    criteria, the controller."""
    d = dict(controller=controller, scenario=spec.scenario_table, config=spec.config_table, sampling=spec.sampling,
             runs=spec.runs,
             seed=spec.seed, duration=spec.duration,
             parameters=[(p.path, p.dist, list(p.args)) for p in spec.parameters],
             metrics=list(spec.metrics), criteria=[(c.name, c.expr) for c in spec.criteria])
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _cell(v):
    if isinstance(v, (list, tuple)):
        return "|".join(map(str, v))
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _batched(spec: SweepSpec, chunk: list[tuple[int, dict]]) -> dict[int, object]:
    """The SIL runs of a chunk's points in batches of one configuration each
    (:func:`host_sim.batch.run_batch`): run index -> RunResult or the exception."""
    from host_sim.batch import run_batch
    groups: dict[str, list] = {}
    done: dict[int, object] = {}
    for idx, point in chunk:
        try:
            cfg, scn = spec.apply(point)
        except Exception as e:  # noqa: BLE001 - the point's row says it
            done[idx] = e
            continue
        groups.setdefault(repr(cfg), []).append((idx, cfg, scn))
    for members in groups.values():
        try:
            for (idx, _, _), res in zip(members, run_batch(members[0][1], [m[2] for m in members])):
                done[idx] = res
        except Exception as e:  # noqa: BLE001
            for idx, _, _ in members:
                done[idx] = e
    return done


def run_chunk(spec: SweepSpec, chunk: list[tuple[int, dict]], controller: str = "sil", batch: bool = True,
              analyse: bool = False) -> list[dict]:
    """Run the points of ``chunk`` ((index, point) pairs): one row each (see the module).
    With the SIL, ``batch``: the points of one configuration run in lockstep (the batched SIL).
    ``analyse``: a configuration the range file does not hold is analysed (cached) instead
    of refused (a sweep over configuration fields with an integer controller)."""
    from host_sim.metrics import compute_metrics
    from host_sim.runner import run_scenario
    if analyse:
        from .range_file import analyse_when_missing
        analyse_when_missing(True)
    rows = []
    pre = _batched(spec, chunk) if controller == "sil" and batch else {}
    for idx, point in chunk:
        t0 = time.perf_counter()
        row = {"run": idx, **point}
        try:
            if idx in pre:
                if isinstance(pre[idx], Exception):
                    raise pre[idx]
                res = pre[idx]
            else:
                cfg, scn = spec.apply(point)
                res = run_scenario(cfg, scn, controller)
            m = compute_metrics(res)
            for name in spec.metrics:
                row[name] = _cell(metric_value(m, name))
            verdicts = spec.passed(m)
            for c in spec.criteria:
                row[f"pass.{c.name}"] = verdicts[c.name]
            row["pass"] = all(verdicts.values())
            row["error"] = ""
        except Exception as e:  # noqa: BLE001 - a point's failure is its row, never the sweep's
            for name in spec.metrics:
                row[name] = None
            for c in spec.criteria:
                row[f"pass.{c.name}"] = False
            row["pass"] = False
            row["error"] = f"{type(e).__name__}: {e}"
        row["wall_s"] = round(time.perf_counter() - t0 + (pre[idx].wall_s if idx in pre and
                                                          not isinstance(pre[idx], Exception) else 0.0), 4)
        rows.append(row)
    return rows


def read_rows(path: Path, cols: list[str] | None = None) -> list[dict]:
    """The whole rows of a ``results.csv`` (values as text; ``run`` as int). A row cut short
    (a sweep killed while writing) or with another set of columns is left out."""
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or (cols is not None and header != cols) or "run" not in header:
            return []
        rows = []
        for vals in reader:
            if len(vals) != len(header):
                continue
            r = dict(zip(header, vals))
            try:
                r["run"] = int(r["run"])
            except ValueError:
                continue
            rows.append(r)
    return rows


def _rewrite(path: Path, cols: list[str], rows: list[dict]) -> None:
    """``results.csv`` with its header and ``rows`` only (atomic)."""
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


class SweepResult:
    """What :func:`run_sweep` did: ``rows`` (every run's, in run order), ``new`` (runs made
    now), ``skipped`` (runs already done, ``resume``), ``wall_s``, ``dashboard``."""

    def __init__(self, rows, new, skipped, wall_s, dashboard):
        self.rows, self.new, self.skipped, self.wall_s, self.dashboard = rows, new, skipped, wall_s, dashboard


def _progress_bar(done: int, total: int, t0: float) -> None:
    if not sys.stderr.isatty():
        return
    w = 40
    k = int(w * done / max(total, 1))
    el = time.monotonic() - t0
    eta = el / done * (total - done) if done else 0.0
    sys.stderr.write(f"\r[{'#' * k}{'.' * (w - k)}] {done}/{total} runs, {el:.0f} s, eta {eta:.0f} s ")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def run_sweep(spec: SweepSpec, out: Path, *, controller: str = "sil", scheduler: str | None = None,
              workers: int | None = None, resume: bool = False, chunk: int | None = None, retries: int = 2,
              task: Callable = run_chunk, say: Callable[[str], None] = print, analyse: bool = False) -> SweepResult:
    """Run ``spec``'s points on Dask into ``out`` (``results.csv``, ``results.parquet``,
    ``sweep.json``); see the module. ``task``: the chunk function (tests give one that
    fails on purpose)."""
    if controller not in CONTROLLERS:
        raise ConfigError("--controller", controller, "must be one of " + ", ".join(CONTROLLERS))
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError("--workers", workers, "must be an integer >= 1")
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ConfigError("--scheduler", scheduler, "dask.distributed is not installed "
                          "(pip install 'dask[distributed]')") from None
    out.mkdir(parents=True, exist_ok=True)
    digest = spec_digest(spec, controller)
    meta_path, csv_path = out / "sweep.json", out / "results.csv"
    cols = columns(spec)
    done: dict[int, dict] = {}
    if resume and csv_path.is_file():
        try:
            meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        except ValueError:
            meta = {}
        if meta.get("digest") != digest:
            raise ConfigError("--resume", str(out), "its results are of another spec, seed or controller (digest "
                              f"{meta.get('digest')}, this sweep {digest}): use another --out")
        done = {r["run"]: r for r in read_rows(csv_path, cols) if not r.get("error")}
        _rewrite(csv_path, cols, [done[i] for i in sorted(done)])    # whole rows only, the header first
    else:
        _rewrite(csv_path, cols, [])
    points = list(enumerate(spec.points()))
    todo = [(i, p) for i, p in points if i not in done]
    meta = {"spec": spec.name, "source": spec.source, "digest": digest, "controller": controller,
            "runs": len(points), "sampling": spec.sampling, "seed": spec.seed}
    meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    t0 = time.monotonic()
    dashboard = None
    new_rows: list[dict] = []
    if todo:
        if scheduler:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as e:
                raise ConfigError("--scheduler", scheduler, f"no Dask scheduler answers there ({e})") from None
            cluster = None
        else:
            import logging
            cluster = LocalCluster(n_workers=workers or None, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.ERROR)
            client = Client(cluster)
        dashboard = client.dashboard_link
        say(f"dask: {len(client.scheduler_info()['workers'])} workers, dashboard {dashboard}")
        try:
            n_workers = max(1, len(client.scheduler_info()["workers"]))
            cap = BATCH_K if controller == "sil" else 32
            k = chunk or max(1, min(cap, math.ceil(len(todo) / n_workers)))
            chunks = [todo[j:j + k] for j in range(0, len(todo), k)]
            spec_f = client.scatter(spec, broadcast=True)
            extra = {"analyse": True} if analyse else {}
            futs = {client.submit(task, spec_f, c, controller, retries=retries, pure=False, **extra): c
                    for c in chunks}
            with open(csv_path, "a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
                n_done = 0
                for fut in as_completed(futs):
                    c = futs[fut]
                    try:
                        rows = fut.result()
                    except Exception as e:  # noqa: BLE001 - the task failed after its retries: its rows say so
                        rows = [{"run": i, **p, **{m: None for m in spec.metrics},
                                 **{f"pass.{cr.name}": False for cr in spec.criteria}, "pass": False,
                                 "error": f"task failed after {retries} retries: {type(e).__name__}: {e}",
                                 "wall_s": None} for i, p in c]
                    for r in rows:
                        w.writerow(r)
                    f.flush()
                    new_rows += rows
                    n_done += len(rows)
                    _progress_bar(n_done, len(todo), t0)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    rows = sorted(read_rows(csv_path, cols), key=lambda r: r["run"])
    # the last row of a run wins (a resumed run that failed before and ran again)
    by_run = {}
    for r in rows:
        by_run[r["run"]] = r
    rows = [by_run[i] for i in sorted(by_run)]
    _write_parquet(spec, rows, out / "results.parquet")
    return SweepResult(rows, len(new_rows), len(done), time.monotonic() - t0, dashboard)


def _write_parquet(spec: SweepSpec, rows: list[dict], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    data = typed(spec, rows)
    arrays = {}
    for c, vals in data.items():
        kinds = {type(v) for v in vals if v is not None}
        if kinds <= {int} and kinds:
            arrays[c] = pa.array(vals, type=pa.int64())
        elif kinds <= {int, float} and kinds:
            arrays[c] = pa.array([None if v is None else float(v) for v in vals], type=pa.float64())
        elif kinds == {bool}:
            arrays[c] = pa.array(vals, type=pa.bool_())
        else:
            arrays[c] = pa.array([None if v is None else str(v) for v in vals], type=pa.string())
    pq.write_table(pa.table(arrays), path)
