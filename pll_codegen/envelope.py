"""Running and judging the grid's operating envelope (its points: :mod:`pll_codegen.grid_envelope`).

:func:`envelope_points` lays the grid of points out and :func:`range_scenarios` gives
the range analysis its share of them (both in :mod:`pll_codegen.grid_envelope`, with
the points' configurations and scenarios); :func:`run_envelope` runs every point in closed loop through the
sweep engine (:mod:`pll_codegen.sweep`) and judges it against :data:`CRITERIA`;
:func:`write_envelope` writes ``envelope.json``, ``envelope.csv``, ``envelope.md``
and the map ``envelope.png``.
"""
from __future__ import annotations

import csv
import json
from dataclasses import asdict
from pathlib import Path

from .config import Config, ConfigError
# the points and their scenarios are facts of the configuration (the range analysis
# takes its share of them): they live below, re-exported here
from .grid_envelope import (START_S, T_RESET, T_SHORT, TRIP_S, EnvelopePoint, envelope_points,  # noqa: F401
                            point_config, point_scenario, range_scenarios)

__all__ = ["EnvelopePoint", "CRITERIA", "envelope_points", "point_config", "point_scenario", "range_scenarios",
           "run_point", "run_envelope", "write_envelope", "CSV_COLUMNS", "strength_configs", "derived_configs"]

#: pass criteria of a point (the envelope's guarantees)
CRITERIA = {
    "lock_s": 0.3,          #: in RUN within this of the start (of the reset, for a trip point) [s]
    "f_err_hz": 0.01,       #: final |f_hat - f| [Hz]
    "vg_err_pct": 0.3,      #: final |Vg_hat / Vg - 1| [%]
    "i_err_pct": 5.0,       #: final current error, % of the rated reference
    "phi_err_deg": 0.5,     #: final |phase error| of the true grid-voltage angle [deg]
}


#: the columns of envelope.csv
CSV_COLUMNS = ["name", "kind", "f_hz", "vg_pu", "vg_v", "strength", "p_w", "rocof_hz_s", "lock_s",
               "current_settle_s", "phi_err_deg", "f_err_hz", "vg_err_pct", "i_err_pct", "tripped", "faults",
               "final_state", "sync_tries", "passed", "why", "wall_s"]


def _strengths(cfg: Config) -> list[float]:
    return sorted({cfg.envelope.strength_min, 1.0, cfg.envelope.strength_max})


def _strength_config(cfg: Config, s: float) -> Config:
    return point_config(cfg, EnvelopePoint("start", cfg.grid.f_hz, 1.0, s, cfg.reference.p_ref_w))


def strength_configs(cfg: Config) -> list[Config]:
    """The configuration of every grid strength the envelope runs (``cfg`` itself among them)."""
    return [_strength_config(cfg, s) for s in _strengths(cfg)]


def derived_configs(cfg: Config) -> list[tuple[str, Config]]:
    """``[(name, cfg)]``: the grid strengths other than the configuration's own (each needs its
    own range analysis and its own C)."""
    return [(f"envelope strength x{s:g}", _strength_config(cfg, s)) for s in _strengths(cfg) if s != 1.0]


def run_point(cfg: Config, pt: EnvelopePoint, controller: str) -> dict:
    """Run one point; returns its row (parameters, figures, verdict)."""
    import numpy as np
    from host_sim.metrics import compute_metrics, settle_time
    from host_sim.runner import run_scenario
    from .model import State
    c = point_config(cfg, pt)
    scn = point_scenario(c, pt)
    res = run_scenario(c, scn, controller)
    m = compute_metrics(res)
    d, ts = res.data, c.ts_s
    k0 = int(round(T_RESET / ts)) if pt.kind == "trip_reset" else 0
    run = np.nonzero(d["state"][k0:] == State.RUN)[0]
    lock = float(run[0] * ts) if len(run) else None
    i_err = np.hypot(d["id_target_a"] - d["id_a"], d["iq_target_a"] - d["iq_a"])[k0:] / res.i_rated_a
    cur = settle_time(i_err < 0.05, ts)
    f = m["final"]
    row = {"name": pt.name, "kind": pt.kind, "f_hz": pt.f_hz, "vg_pu": pt.vg_pu, "vg_v": round(pt.vg_pu * cfg.grid.vg_v, 4),
           "strength": pt.strength, "p_w": pt.p_w, "rocof_hz_s": pt.rocof_hz_s,
           "lock_s": None if lock is None else round(lock, 6), "current_settle_s": None if cur is None else round(cur, 6),
           "phi_err_deg": f["phi_err_deg"], "f_err_hz": f["f_err_hz"], "vg_err_pct": f["vg_err_pct"],
           "i_err_pct": f["i_err_pct"], "tripped": m["tripped"], "faults": m["faults"],
           "final_state": m["final_state"], "sync_tries": m["sync_tries"], "wall_s": m["wall_s"]}
    why = judge(row)
    row["passed"] = not why
    row["why"] = "; ".join(why)
    return row


def judge(row: dict) -> list[str]:
    """The criteria a row misses (empty: it passes)."""
    why = []
    if row["final_state"] != "RUN":
        why.append(f"ends in {row['final_state']}")
    if row["lock_s"] is None or row["lock_s"] > CRITERIA["lock_s"]:
        why.append(f"lock {row['lock_s']} s > {CRITERIA['lock_s']} s")
    for key in ("f_err_hz", "vg_err_pct", "i_err_pct", "phi_err_deg"):
        v = row[key]
        if v is None or not abs(v) <= CRITERIA[key]:
            why.append(f"{key} {v} beyond {CRITERIA[key]}")
    expect_trip = row["kind"] == "trip_reset"
    if bool(row["tripped"]) != expect_trip:
        why.append("tripped" if row["tripped"] else "did not trip")
    elif expect_trip and "undervoltage" not in (row["faults"] or []):
        why.append(f"the short tripped {row['faults']}, not undervoltage")
    return why


def run_envelope(cfg: Config, controller: str = "sil", points: int = 3, workers: int | None = None,
                 progress=None) -> list[dict]:
    """Every point of :func:`envelope_points`, through the sweep engine; rows in point order."""
    from .sweep import run_tasks
    pts = envelope_points(cfg, points)
    # what every worker needs is made once here: the range analysis (cached on disk) and,
    # for the C, the build (cached by its source's digest) of each grid strength
    for s in sorted({p.strength for p in pts}):
        c = _strength_config(cfg, s)
        from .validate import check_buildable
        try:
            check_buildable(c)
        except ConfigError as exc:      # name the strength: the user's configuration itself passed
            raise ConfigError(f"envelope.strength x{s:g}: {exc.field}", exc.value, exc.reason) from None
        if controller in ("fixed", "sil"):
            from .design import design_for
            design_for(c)           # the one the caller made, or from the range file
        if controller == "sil":
            from host_sim.sil import CStep
            CStep(c)
    rows = run_tasks(run_point, [(cfg, p, controller) for p in pts], workers=workers, progress=progress)
    from .sweep import TaskError
    for j, (p, r) in enumerate(zip(pts, rows)):
        if isinstance(r, TaskError):       # a run that raised is a failed point, named
            rows[j] = {**{c: None for c in CSV_COLUMNS}, "name": p.name, "kind": p.kind, "f_hz": p.f_hz,
                       "vg_pu": p.vg_pu, "vg_v": round(p.vg_pu * cfg.grid.vg_v, 4), "strength": p.strength,
                       "p_w": p.p_w, "rocof_hz_s": p.rocof_hz_s, "tripped": False, "faults": [],
                       "final_state": None, "sync_tries": 0, "passed": False,
                       "why": f"error: {r} ({r.where})"}
    return rows


def write_envelope(rows: list[dict], out: Path, cfg: Config, controller: str, wall_s: float) -> list[Path]:
    """``envelope.json``, ``envelope.csv``, ``envelope.md`` and the map ``envelope.png`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    failed = [r for r in rows if not r["passed"]]
    locks = [r["lock_s"] for r in rows if r["lock_s"] is not None]
    summary = {"controller": controller, "points": len(rows), "failed": len(failed),
               "worst_lock_s": max(locks) if locks else None, "wall_s": round(wall_s, 3), "criteria": CRITERIA,
               "envelope": asdict(cfg.envelope), "f_nom_hz": cfg.grid.f_hz, "vg_nom_v": cfg.grid.vg_v}
    paths = [out / "envelope.json", out / "envelope.csv", out / "envelope.md", out / "envelope.png"]
    paths[0].write_text(json.dumps({"summary": summary, "points": rows}, indent=2) + "\n", encoding="utf-8")
    with paths[1].open("w", newline="", encoding="utf-8") as fh:
        wr = csv.writer(fh)
        wr.writerow(CSV_COLUMNS)
        for r in rows:
            wr.writerow(["" if r[c] is None else (" ".join(r[c]) if isinstance(r[c], list) else r[c])
                         for c in CSV_COLUMNS])
    paths[2].write_text(envelope_markdown(rows, summary), encoding="utf-8")
    plot_envelope(rows, paths[3])
    return paths


def _fmt(x, nd=3):
    return "never" if x is None else (f"{x:.{nd}g}" if isinstance(x, float) else str(x))


def envelope_markdown(rows: list[dict], summary: dict) -> str:
    """The envelope's table: one row per point."""
    s = summary
    lines = ["# Operating envelope", "",
             f"{s['points']} points, {s['failed']} failed, worst lock {_fmt(s['worst_lock_s'])} s, "
             f"controller {s['controller']}, wall time {s['wall_s']:.1f} s.", "",
             "Criteria: in RUN within {lock_s} s of the start (of the reset for the trip point), final "
             "|f error| <= {f_err_hz} Hz, |Vg error| <= {vg_err_pct} %, current error <= {i_err_pct} % of the "
             "rated reference, |phase error| <= {phi_err_deg} deg; final values are means over the last "
             "50 ms.".format(**CRITERIA), "",
             "| point | f [Hz] | Vg [pu] | strength | P [W] | lock [s] | current settle [s] | phi err [deg] "
             "| f err [Hz] | Vg err [%] | i err [%] | state | tries | pass |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        kind = r["kind"] + (f" {r['rocof_hz_s']:+g} Hz/s" if r["kind"] == "ramp" else "")
        verdict = "yes" if r["passed"] else f"**no**: {r['why']}"
        lines.append(f"| {kind} | {r['f_hz']:g} | {r['vg_pu']:g} | {r['strength']:g} | {r['p_w']:g} "
                     f"| {_fmt(r['lock_s'])} | {_fmt(r['current_settle_s'])} | {_fmt(r['phi_err_deg'])} "
                     f"| {_fmt(r['f_err_hz'])} | {_fmt(r['vg_err_pct'])} | {_fmt(r['i_err_pct'])} "
                     f"| {r['final_state']} | {r['sync_tries']} | {verdict} |")
    return "\n".join(lines) + "\n"


def plot_envelope(rows: list[dict], path: Path) -> None:
    """Lock time as a heat map over frequency x amplitude, one panel per grid strength
    (the worst over the powers); failed points crossed out."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    starts = [r for r in rows if r["kind"] == "start"]
    strengths = sorted({r["strength"] for r in starts})
    freqs = sorted({r["f_hz"] for r in starts})
    amps = sorted({r["vg_pu"] for r in starts})
    fig, axes = plt.subplots(1, max(1, len(strengths)), figsize=(4.2 * max(1, len(strengths)), 3.6),
                             squeeze=False, sharey=True)
    vmax = max([r["lock_s"] for r in starts if r["lock_s"] is not None] + [CRITERIA["lock_s"]])
    im = None
    for ax, s in zip(axes[0], strengths):
        grid = np.full((len(amps), len(freqs)), np.nan)
        bad = np.zeros_like(grid, dtype=bool)
        for r in starts:
            if r["strength"] != s:
                continue
            i, j = amps.index(r["vg_pu"]), freqs.index(r["f_hz"])
            lk = r["lock_s"] if r["lock_s"] is not None else vmax
            grid[i, j] = lk if np.isnan(grid[i, j]) else max(grid[i, j], lk)
            bad[i, j] |= not r["passed"]
        im = ax.imshow(grid * 1e3, origin="lower", aspect="auto", cmap="viridis", vmin=0.0, vmax=vmax * 1e3,
                       extent=(-0.5, len(freqs) - 0.5, -0.5, len(amps) - 0.5))
        for i in range(len(amps)):
            for j in range(len(freqs)):
                if bad[i, j]:
                    ax.plot(j, i, "rx", markersize=14, markeredgewidth=3)
                elif not np.isnan(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j] * 1e3:.0f}", ha="center", va="center", color="w", fontsize=8)
        ax.set_xticks(range(len(freqs)), [f"{f:g}" for f in freqs], rotation=45)
        ax.set_yticks(range(len(amps)), [f"{a:g}" for a in amps])
        ax.set_xlabel("grid frequency [Hz]")
        ax.set_title(f"grid strength x{s:g} (Lg, rg)")
    axes[0][0].set_ylabel("grid amplitude [pu]")
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), label="lock time [ms] (worst over power)")
    fig.suptitle("Operating envelope: time to RUN from a cold start (x: point failed)", fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
