"""The sweep engine: many independent closed-loop runs, spread over the machine's cores.

:func:`run_tasks` maps a function over argument tuples in worker processes (the
standard library's :class:`concurrent.futures.ProcessPoolExecutor`; one process per
core by default, in-process for one worker) and returns the results in the order
of the arguments. A task that raises does not stop the others: its place in the
result holds a :class:`TaskError` naming the exception. The envelope
(:mod:`pll_codegen.envelope`) runs through it.
"""
from __future__ import annotations

import os
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Callable, Sequence

__all__ = ["TaskError", "run_tasks", "default_workers"]


@dataclass(frozen=True)
class TaskError:
    """A task that raised: the exception's type and message, and the traceback's last lines."""
    error: str
    where: str = ""

    def __str__(self) -> str:
        return self.error


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:          # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _call(fn: Callable, args: tuple):
    try:
        return fn(*args)
    except Exception as exc:        # a task's failure is its result, not the sweep's
        tb = traceback.format_exc().strip().splitlines()
        return TaskError(f"{type(exc).__name__}: {exc}", " | ".join(tb[-3:]))


def run_tasks(fn: Callable, tasks: Sequence[tuple], workers: int | None = None,
              progress: Callable[[int, int], None] | None = None) -> list:
    """``[fn(*t) for t in tasks]`` over ``workers`` processes (default: one per core).

    ``fn`` must be a module-level function (it is pickled to the workers). ``progress(done,
    total)`` is called in this process after each task."""
    n = len(tasks)
    workers = default_workers() if workers is None else workers
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        from .config import ConfigError
        raise ConfigError("--workers", workers, "must be an integer >= 1")
    out: list = [None] * n
    if workers == 1 or n <= 1:
        for j, t in enumerate(tasks):
            out[j] = _call(fn, t)
            if progress:
                progress(j + 1, n)
        return out
    with ProcessPoolExecutor(max_workers=min(workers, n)) as pool:
        futs = {pool.submit(_call, fn, t): j for j, t in enumerate(tasks)}
        for done, fut in enumerate(as_completed(futs), 1):
            j = futs[fut]
            try:
                out[j] = fut.result()
            except Exception as exc:    # the worker process itself died
                out[j] = TaskError(f"{type(exc).__name__}: {exc}", "worker")
            if progress:
                progress(done, n)
    return out
