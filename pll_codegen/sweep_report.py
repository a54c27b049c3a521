"""A sweep's summary: ``summary.md`` and its plots, from the rows of :mod:`pll_codegen.sweep_run`.

- the pass rate with its 95 % confidence interval (Wilson's score interval), and each
  criterion's;
- the worst runs with their parameters, each written out as a scenario (and a
  configuration, when the sweep varies one) that ``pll-codegen sim`` runs again, with the
  command printed;
- the sensitivity of each metric to each parameter: Spearman's rank correlation
  (``scipy.stats.spearmanr``), and of the pass/fail verdict;
- plots: the worst-case metric against its most influential parameter (scatter), and a
  heat map of it over the two most influential ones.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .config import ConfigError
from .sweep_spec import SweepSpec, typed

__all__ = ["wilson", "sensitivity", "worst_runs", "write_summary", "toml_text"]


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95 % Wilson score interval of a proportion k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def _numeric(vals) -> np.ndarray | None:
    """A float array of a column, or None when it is not numeric (bools count as 0/1)."""
    out = []
    for v in vals:
        if v is None:
            out.append(np.nan)
        elif isinstance(v, bool):
            out.append(float(v))
        elif isinstance(v, (int, float)):
            out.append(float(v))
        else:
            return None
    a = np.array(out, dtype=float)
    return a if np.isfinite(a).sum() >= 3 else None


def sensitivity(spec: SweepSpec, data: dict) -> dict[str, dict[str, float]]:
    """metric -> {parameter: Spearman's rho} over the runs where both are numbers."""
    from scipy.stats import spearmanr
    out: dict[str, dict[str, float]] = {}
    params = {p.path: _numeric(data[p.path]) for p in spec.parameters}
    for m in [*spec.metrics, "pass"]:
        y = _numeric(data[m])
        if y is None or np.nanstd(y) == 0:
            continue
        row = {}
        for name, x in params.items():
            if x is None or np.nanstd(x) == 0:
                continue
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.sum() < 3 or np.std(y[ok]) == 0:
                continue
            rho = spearmanr(x[ok], y[ok]).statistic
            if np.isfinite(rho):
                row[name] = float(rho)
        if row:
            out[m] = row
    return out


def _score_metric(spec: SweepSpec, data: dict) -> str | None:
    nums = [m for m in spec.metrics if _numeric(data[m]) is not None and not m.startswith(("tripped",))]
    settle = [m for m in nums if m.endswith("settle_s")]
    return (settle or nums or [None])[-1]


def worst_runs(spec: SweepSpec, rows: list[dict], n: int = 5) -> tuple[list[int], str | None]:
    """The indices (into ``rows``) of the ``n`` worst runs: failed before passed, then the
    largest score (the last settle-time metric kept, a missing value the worst), and the
    score's name."""
    data = typed(spec, rows)
    score = _score_metric(spec, data)
    vals = data[score] if score else [None] * len(rows)

    def key(j):
        v = vals[j]
        return (bool(data["pass"][j]), -(math.inf if v is None else float(v)))
    return sorted(range(len(rows)), key=key)[:n], score


def _toml_scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_scalar(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_scalar(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v).__name__)


def toml_text(table: dict, prefix: str = "") -> str:
    """A TOML document of ``table`` (scalars, nested tables, arrays of tables)."""
    lines = []
    subs = []
    for k, v in table.items():
        if isinstance(v, dict) and not prefix.endswith("[]"):
            subs.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            subs.append((k, v))
        else:
            lines.append(f"{k} = {_toml_scalar(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in subs:
        name = f"{prefix}.{k}" if prefix else k
        if isinstance(v, list):
            for item in v:
                out += f"\n[[{name}]]\n" + "\n".join(f"{a} = {_toml_scalar(b)}" for a, b in item.items()) + "\n"
        else:
            out += f"\n[{name}]\n" + toml_text(v, name)
    return out


def _repro(spec: SweepSpec, row: dict, where: Path, controller: str) -> str:
    """Write the run's scenario (and configuration) beside the summary; the command that runs it."""
    point = {p.path: _back(row[p.path]) for p in spec.parameters}
    where.mkdir(parents=True, exist_ok=True)
    scn = spec._scn_table(point)             # its name kept: it seeds the ADC noise of a run
    (where / "scenario.toml").write_text(f"# {spec.name} run {row['run']} (pll-codegen sweep)\n" + toml_text(scn))
    cmd = f"pll-codegen sim --scenario {where / 'scenario.toml'} --controller {controller}"
    if any(p.target == "config" for p in spec.parameters) or spec.config_ref:
        from .config import config_from_dict, config_to_toml
        ct = __import__("copy").deepcopy(spec.config_table)
        from .sweep_spec import _put
        for p in spec.parameters:
            if p.target == "config":
                _put(ct, p.keys, point[p.path])
        (where / "config.toml").write_text(config_to_toml(config_from_dict(ct, "sweep")))
        cmd += f" --config {where / 'config.toml'}"
    return cmd + f" --out {where / 'sim'}"


def _back(v):
    if isinstance(v, str):
        for conv in (int, float):
            try:
                return conv(v)
            except ValueError:
                pass
        if v in ("True", "False"):
            return v == "True"
    return v


def _fmt(v) -> str:
    if v is None or v == "":
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _plots(spec: SweepSpec, data: dict, sens: dict, score: str | None, out: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    files = []
    target = score if score in sens else ("pass" if "pass" in sens else None)
    if target is None:
        return files
    ranked = sorted(sens[target], key=lambda k: -abs(sens[target][k]))
    y = _numeric(data[target])
    passed = np.array([bool(v) for v in data["pass"]])
    if ranked:
        x = _numeric(data[ranked[0]])
        fig, ax = plt.subplots(figsize=(7, 4.5))
        ax.scatter(x[passed], y[passed], s=10, label="pass", color="C2")
        ax.scatter(x[~passed], y[~passed], s=14, label="fail", color="C3", marker="x")
        ax.set_xlabel(ranked[0])
        ax.set_ylabel(target)
        ax.set_title(f"{spec.name}: {target} (rho {sens[target][ranked[0]]:+.2f})", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "scatter.png", dpi=110)
        plt.close(fig)
        files.append("scatter.png")
    if len(ranked) >= 2:
        xa, xb = _numeric(data[ranked[0]]), _numeric(data[ranked[1]])
        nb = 8
        ea = np.linspace(np.nanmin(xa), np.nanmax(xa), nb + 1)
        eb = np.linspace(np.nanmin(xb), np.nanmax(xb), nb + 1)
        grid = np.full((nb, nb), np.nan)
        ia = np.clip(np.digitize(xa, ea) - 1, 0, nb - 1)
        ib = np.clip(np.digitize(xb, eb) - 1, 0, nb - 1)
        for i in range(nb):
            for j in range(nb):
                sel = (ia == i) & (ib == j) & np.isfinite(y)
                if sel.any():
                    grid[j, i] = np.mean(y[sel])
        fig, ax = plt.subplots(figsize=(7, 5.5))
        im = ax.imshow(grid, origin="lower", aspect="auto", extent=(ea[0], ea[-1], eb[0], eb[-1]), cmap="viridis")
        fig.colorbar(im, ax=ax, label=f"mean {target}")
        ax.set_xlabel(ranked[0])
        ax.set_ylabel(ranked[1])
        ax.set_title(f"{spec.name}: mean {target}", fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "heatmap.png", dpi=110)
        plt.close(fig)
        files.append("heatmap.png")
    return files


def write_summary(spec: SweepSpec, rows: list[dict], out: Path, controller: str, wall_s: float | None = None,
                  workers: int | None = None) -> Path:
    """``summary.md`` (and the plots, the worst runs' files) in ``out``; its path."""
    data = typed(spec, rows)
    n = len(rows)
    k = sum(1 for v in data["pass"] if v)
    lo, hi = wilson(k, n)
    errs = [r for r in rows if r.get("error")]
    lines = [f"# Sweep `{spec.name}`", "", spec.description, "",
             f"{n} runs ({spec.sampling}, seed {spec.seed}) of `{spec.scenario_ref}` with the `{controller}` "
             f"controller" + (f", {wall_s:.1f} s wall" + (f" on {workers} workers" if workers else "") if wall_s
                              else "") + ".", "",
             f"**Pass rate: {k}/{n} = {100 * k / max(n, 1):.1f} %** (95 % confidence interval "
             f"{100 * lo:.1f}-{100 * hi:.1f} %, Wilson score).", ""]
    if spec.criteria:
        lines += ["| criterion | expression | pass rate |", "|---|---|---|"]
        for c in spec.criteria:
            kc = sum(1 for v in data[f"pass.{c.name}"] if v)
            lines.append(f"| {c.name} | `{c.expr}` | {kc}/{n} ({100 * kc / max(n, 1):.1f} %) |")
        lines.append("")
    if errs:
        lines += [f"{len(errs)} runs ended in an error (their rows say which); the first: "
                  f"run {errs[0]['run']}: `{errs[0]['error'][:300]}`", ""]
    idx, score = worst_runs(spec, rows)
    lines += ["## The worst runs", "",
              f"Failed runs first, then the largest `{score}`. Each is written out beside this summary "
              "and runs again with the command under it.", ""]
    params = [p.path for p in spec.parameters]
    shown = spec.metrics[:7]
    lines += ["| run | pass | failed | " + " | ".join(shown) + " |", "|" + "---|" * (3 + len(shown))]
    cmds = []
    for j in idx:
        r = rows[j]
        failed = [c.name for c in spec.criteria if not data[f"pass.{c.name}"][j]]
        lines.append(f"| {r['run']} | {'yes' if data['pass'][j] else 'no'} | {', '.join(failed) or '-'} | "
                     + " | ".join(_fmt(data[m][j]) for m in shown) + " |")
        try:
            cmds.append(_repro(spec, r, out / "worst" / f"run_{r['run']}", controller))
        except (ConfigError, ValueError, TypeError) as e:  # a point that cannot run: its row says why
            cmds.append(f"(run {r['run']} cannot run again: {e})")
    lines += ["", "Parameters of the worst runs, and where each lies in the sweep's range (0 %: its "
              "lowest value, 100 %: its highest):", "",
              "| parameter | " + " | ".join(f"run {rows[j]['run']}" for j in idx) + " | shared |",
              "|" + "---|" * (2 + len(idx))]
    shared = []
    for pth in params:
        x = _numeric(data[pth])
        if x is None:
            continue
        lo_, hi_ = np.nanmin(x), np.nanmax(x)
        q = [(x[j] - lo_) / (hi_ - lo_) if hi_ > lo_ else 0.5 for j in idx]
        tail = "all high" if all(v > 0.75 for v in q) else ("all low" if all(v < 0.25 for v in q) else "")
        if tail:
            shared.append(f"`{pth}` {tail}")
        lines.append(f"| `{pth}` | " + " | ".join(f"{_fmt(data[pth][j])} ({100 * v:.0f} %)" for j, v in zip(idx, q))
                     + f" | {tail or '-'} |")
    lines += ["", "What they share: " + ("; ".join(shared) if shared else
                                         "no parameter lies in the same quarter of its range in all of them") + ".",
              "", "Run one again:", ""]
    lines += [f"    {c}" for c in cmds]
    sens = sensitivity(spec, data)
    lines += ["", "## Sensitivity", "",
              "Spearman's rank correlation of each metric (and of the verdict, `pass`) with each parameter, "
              "the three largest in magnitude:", "", "| metric | parameter (rho) |", "|---|---|"]
    for m, row in sens.items():
        top = sorted(row.items(), key=lambda kv: -abs(kv[1]))[:3]
        lines.append(f"| `{m}` | " + ", ".join(f"`{p}` ({v:+.2f})" for p, v in top) + " |")
    files = _plots(spec, data, sens, score, out)
    if files:
        lines += ["", "## Plots", ""] + [f"![{f}]({f})" for f in files]
    lines += ["", f"Rows: `results.parquet` and `results.csv` (one row per run: its parameters, metrics, "
              "verdicts and error).", ""]
    path = out / "summary.md"
    path.write_text("\n".join(lines))
    return path
