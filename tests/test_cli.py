import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pll_codegen import cli

SHORT = """name = "short_jump"
duration = 0.3
p_ref = 600.0
[grid]
frequency = 50.0
amplitude = 310.2687
[[event]]
t = 0.2
grid_phase_jump = 10.0
"""

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sim_out(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    scn = d / "short.toml"
    scn.write_text(SHORT)
    assert cli.main(["sim", "--scenario", str(scn), "--out", str(d / "o")]) == 0
    return d / "o"


def test_metrics_json_has_the_interface_keys(sim_out):
    m = json.loads((sim_out / "metrics.json").read_text())
    for k in ("scenario", "controller", "pll", "duration_s", "wall_s", "tripped", "events", "final"):
        assert k in m
    assert m["scenario"] == "short_jump" and m["controller"] == "float" and m["pll"] == "adaptive_atan"
    assert [e["t_s"] for e in m["events"]] == [0.0, 0.2]
    for e in m["events"]:
        assert {"t_s", "phase_settle_s", "current_settle_s"} <= set(e)
    assert set(m["final"]) >= {"phi_err_deg", "f_hat_hz", "f_true_hz", "vg_hat_v", "vg_true_v", "i_err_pct"}


def test_waveforms_csv_columns_and_rows(sim_out, cfg):
    with open(sim_out / "waveforms.csv") as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    assert head[:11] == ["t_s", "phi_err_deg", "id_a", "iq_a", "id_ref_a", "iq_ref_a", "f_hat_hz",
                         "vg_hat_v", "ccr1", "ccr2", "ccr3"]
    assert len(rows) - 1 == round(0.3 * cfg.converter.f_pwm_hz)
    ccr = [int(r[8]) for r in rows[1:]]
    assert 0 <= min(ccr) and max(ccr) <= 2800


def test_plots_written(sim_out):
    for name in ("waveforms.png", "event_1.png"):
        data = (sim_out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10000


def test_decimate(tmp_path):
    scn = tmp_path / "s.toml"
    scn.write_text(SHORT.replace("duration = 0.3", "duration = 0.05").replace("t = 0.2", "t = 0.04"))
    assert cli.main(["sim", "--scenario", str(scn), "--out", str(tmp_path / "o"), "--decimate", "10",
                     "--no-plots"]) == 0
    rows = (tmp_path / "o" / "waveforms.csv").read_text().splitlines()
    assert len(rows) - 1 == 150


def test_unstable_gains_refused_by_sim(tmp_path, capsys):
    c = tmp_path / "c.toml"
    c.write_text("[current]\nkp_v_per_a = 1250.0\nki_v_per_as = 50000.0\n")
    assert cli.main(["sim", "--scenario", "paper_p_step", "--config", str(c), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "current.kp_v_per_a = 1250.0" in err and "try kp_v_per_a" in err


def test_scenarios_and_stability_commands(capsys):
    assert cli.main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "paper_p_step" in out and "paper_f_step" in out and "paper_vg_step" in out
    assert cli.main(["stability", "--pll", "conventional"]) == 0
    out = capsys.readouterr().out
    assert "UNSTABLE" in out and "current loop" in out


@pytest.mark.slow
def test_wheel_install_ships_data_and_runs_outside_the_tree(tmp_path):
    """`pip install .` (not editable): templates, default config and scenarios ship."""
    wheel_dir = tmp_path / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(wheel_dir), str(ROOT)], check=True)
    target = tmp_path / "site"
    whl = next(wheel_dir.glob("*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                    str(whl)], check=True)
    env = {**os.environ, "PYTHONPATH": str(target)}
    run = lambda *a: subprocess.run([sys.executable, "-m", "pll_codegen", *a], cwd=tmp_path, env=env,
                                    capture_output=True, text=True)
    r = run("scenarios")
    assert r.returncode == 0 and "paper_vg_step" in r.stdout
    r = run("config", "show")
    assert r.returncode == 0 and "lg_h = 0.282" in r.stdout
    probe = subprocess.run([sys.executable, "-c", "import pll_codegen, host_sim; print(pll_codegen.__file__);"
                            "from importlib import resources; print(sorted(p.name for p in "
                            "resources.files('pll_codegen.templates').iterdir()))"],
                           cwd=tmp_path, env=env, capture_output=True, text=True)
    assert probe.returncode == 0 and str(target) in probe.stdout
    for tpl in sorted(p.name for p in (ROOT / "templates").glob("*.jinja")):
        assert tpl in probe.stdout
    scn = tmp_path / "s.toml"
    scn.write_text(SHORT.replace("duration = 0.3", "duration = 0.05").replace("t = 0.2", "t = 0.04"))
    r = run("sim", "--scenario", str(scn), "--out", "o", "--no-plots")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "metrics.json").is_file()
    # the range file ships with the default configuration and is fresh for the installed sources
    r = run("ranges", "--check")
    assert r.returncode == 0 and "fresh" in r.stdout, r.stdout + r.stderr
    r = run("generate", "--out", "g")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "g" / "pllc_params.h").is_file()
