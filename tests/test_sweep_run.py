"""Sweeps on a Dask LocalCluster of 2 workers: the rows, the files, resume, a point that
cannot run and a task that fails (retried, then recorded) never lose the other results;
the same spec and seed give the same results; the summary; the command line."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest

from pll_codegen.sweep_report import write_summary
from pll_codegen.sweep_run import read_rows, run_chunk, run_sweep
from pll_codegen.sweep_spec import load_spec

pytest.importorskip("dask.distributed")
pytestmark = pytest.mark.slow


def small(**over):
    d = {"name": "small", "scenario": "paper_p_step", "duration": 0.12, "sampling": "lhs", "runs": 6, "seed": 5,
         "metrics": ["tripped", "run_t_s", "final.f_hat_hz", "final_state"],
         "parameter": [{"path": "scenario.plant.lg_scale", "uniform": [0.8, 1.2]},
                       {"path": "scenario.grid.frequency", "uniform": [49.5, 50.5]}],
         "criteria": {"locks": "run_t_s is not None and run_t_s < 0.1", "no_trip": "not tripped"}}
    d.update(over)
    return load_spec("small.toml", d)


def flaky_chunk(spec, chunk, controller):
    """Fails the first time it runs the chunk holding run 0 (a marker file says it ran), then
    behaves: Dask's retry must run it again. A chunk holding run 4 always fails."""
    marker = Path(spec.description)
    runs = [i for i, _ in chunk]
    if 0 in runs and not marker.exists():
        marker.write_text("failed once")
        raise RuntimeError("the worker fell over")
    if 4 in runs:
        raise RuntimeError("this task always fails")
    return run_chunk(spec, chunk, controller)


def test_a_small_sweep_its_files_and_resume(tmp_path):
    import re
    import urllib.request

    import pyarrow.parquet as pq
    s = small()
    out = tmp_path / "o"
    served = []

    def say(msg):                                  # the dashboard printed is served while the sweep runs
        url = re.search(r"dashboard (http\S+)", msg).group(1)
        served.append(urllib.request.urlopen(url, timeout=20).status)
    r = run_sweep(s, out, controller="float", workers=2, say=say)
    assert served == [200]
    assert r.new == 6 and r.skipped == 0 and [row["run"] for row in r.rows] == list(range(6))
    t = pq.read_table(out / "results.parquet").to_pydict()
    assert t["run"] == list(range(6)) and all(e is None or e == "" for e in t["error"])
    assert all(isinstance(v, float) for v in t["final.f_hat_hz"]) and all(v is False for v in t["tripped"])
    assert [round(v, 9) for v in t["scenario.plant.lg_scale"]] == [round(p["scenario.plant.lg_scale"], 9)
                                                                  for p in s.points()]
    assert all(t["pass"]) and all(0.01 < v < 0.1 for v in t["run_t_s"])
    # resume: nothing to do; then two rows lost from the file are run again
    r2 = run_sweep(s, out, controller="float", workers=2, resume=True, say=lambda m: None)
    assert r2.new == 0 and r2.skipped == 6
    rows = read_rows(out / "results.csv")
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows[:2] + rows[4:])
    r3 = run_sweep(s, out, controller="float", workers=2, resume=True, say=lambda m: None)
    assert r3.new == 2 and r3.skipped == 4
    t3 = pq.read_table(out / "results.parquet").to_pydict()
    assert {k: v for k, v in t3.items() if k != "wall_s"} == {k: v for k, v in t.items() if k != "wall_s"}
    # another seed is another sweep: resume refuses it
    from pll_codegen.config import ConfigError
    with pytest.raises(ConfigError, match="another spec, seed or controller"):
        run_sweep(small(seed=6), out, controller="float", workers=2, resume=True, say=lambda m: None)
    md = write_summary(s, r3.rows, out, "float").read_text()
    assert "Pass rate: 6/6 = 100.0 %" in md and "pll-codegen sim --scenario" in md
    worst = sorted((out / "worst").glob("run_*/scenario.toml"))
    assert len(worst) == 5
    from pll_codegen.scenario import load_scenario
    assert load_scenario(worst[0]).duration == 0.12


def test_a_failing_task_is_retried_then_recorded_and_a_bad_point_is_its_row(tmp_path):
    marker = tmp_path / "marker"
    s = small(description=str(marker), runs=8)
    r = run_sweep(s, tmp_path / "o", controller="float", workers=2, chunk=2, retries=1, task=flaky_chunk,
                  say=lambda m: None)
    assert marker.exists()                                   # the first attempt failed ...
    by = {row["run"]: row for row in r.rows}
    assert len(by) == 8
    assert by[0]["error"] == "" and by[1]["error"] == ""     # ... and the retry ran it
    assert "always fails" in by[4]["error"] and "always fails" in by[5]["error"]
    assert by[4]["pass"] in (False, "False")
    assert all(by[k]["error"] == "" for k in (2, 3, 6, 7))
    # a point that cannot be run: its row says why, the others run
    g = small(sampling="grid", parameter=[{"path": "scenario.grid.frequency", "values": [50.0, 5000.0, 49.8]}])
    r = run_sweep(g, tmp_path / "g", controller="float", workers=2, say=lambda m: None)
    errs = [row["error"] for row in r.rows]
    assert errs[0] == "" and errs[2] == "" and "grid.frequency" in errs[1] and "5000" in errs[1]


def test_the_same_spec_and_seed_give_the_same_results_with_the_sil(tmp_path):
    s = small(runs=4)
    a = run_sweep(s, tmp_path / "a", controller="sil", workers=2, say=lambda m: None).rows
    b = run_sweep(s, tmp_path / "b", controller="sil", workers=2, chunk=1, say=lambda m: None).rows
    keys = [k for k in a[0] if k != "wall_s"]
    assert [[r[k] for k in keys] for r in a] == [[r[k] for k in keys] for r in b]


def test_the_command_line(tmp_path):
    import subprocess
    import sys
    spec = tmp_path / "s.toml"
    spec.write_text('name = "cli"\nscenario = "paper_p_step"\nduration = 0.1\nruns = 4\nseed = 1\n'
                    '[[parameter]]\npath = "scenario.plant.lg_scale"\ntol_pct = 20\n'
                    '[criteria]\nno_trip = "not tripped"\n')
    r = subprocess.run([sys.executable, "-m", "pll_codegen", "sweep", str(spec), "--controller", "float",
                        "--workers", "2", "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "4 runs (4 now, 0 from before): 4 pass" in r.stdout and "dashboard http" in r.stdout
    assert (tmp_path / "o" / "summary.md").is_file() and (tmp_path / "o" / "results.parquet").is_file()
    r = subprocess.run([sys.executable, "-m", "pll_codegen", "sweep", "--list"], capture_output=True, text=True)
    assert r.returncode == 0 and "tolerance" in r.stdout and "envelope" in r.stdout
    r = subprocess.run([sys.executable, "-m", "pll_codegen", "sweep", str(spec), "--scheduler", "nonsense"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--scheduler" in r.stderr


def test_resume_after_a_kill_mid_row_and_before_the_header(tmp_path):
    s = small(runs=4)
    out = tmp_path / "o"
    run_sweep(s, out, controller="float", workers=1, say=lambda m: None)
    text = (out / "results.csv").read_text()
    lines = text.splitlines(keepends=True)
    (out / "results.csv").write_text("".join(lines[:3]) + lines[3][:40])     # runs 0, 1 and a cut run 2
    r = run_sweep(s, out, controller="float", workers=1, resume=True, say=lambda m: None)
    assert r.skipped == 2 and r.new == 2 and [row["run"] for row in r.rows] == [0, 1, 2, 3]
    assert all(row["error"] == "" and row["tripped"] in ("False", False) for row in r.rows)
    (out / "results.csv").write_text("")                                     # killed before the header
    r = run_sweep(s, out, controller="float", workers=1, resume=True, say=lambda m: None)
    assert r.new == 4 and [row["run"] for row in r.rows] == [0, 1, 2, 3]
    from pll_codegen.config import ConfigError
    with pytest.raises(ConfigError, match="controller"):
        run_sweep(s, out, controller="sil", workers=1, resume=True, say=lambda m: None)


def test_the_summary_of_a_sweep_with_a_point_that_cannot_run(tmp_path):
    g = small(sampling="grid", parameter=[{"path": "config.pll.kp", "values": [200.0, -5.0]}])
    r = run_sweep(g, tmp_path / "o", controller="float", workers=1, say=lambda m: None)
    md = write_summary(g, r.rows, tmp_path / "o", "float").read_text()
    assert "cannot run again" in md and "pll.kp" in md
