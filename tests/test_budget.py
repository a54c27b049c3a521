"""The ``[budget]`` section: what the firmware may cost, stated by the configuration.

Its fields are validated like every other section's (field, value and reason in one
line), and ``pll-codegen bench`` and the report judge the measured figures against the
configured values, not against numbers of their own (docs/design.md, "Budgets").
"""
from __future__ import annotations

import json

import pytest

from pll_codegen import cli
from pll_codegen.bench import budget_checks, budget_text, format_bench
from pll_codegen.config import ConfigError, config_to_toml, load_config, with_overrides

#: a bench result as the default configuration gives it (README, "What the ISR costs")
MEASURED = {"scenario": "paper_vg_step", "scenario_duration_s": 2.5, "isr_instructions_max": 655,
            "isr_instructions_mean": 612.0, "isr_instructions_max_all": 685, "cpu_load_est_pct": 27.7,
            "cpu_load_est_pct_all": 28.6, "flash_bytes": 19100, "ram_bytes": 5200, "isr_instructions_bound": 833}


def judged(cfg) -> dict:
    """MEASURED judged against ``cfg``'s budget, as run_bench does."""
    from pll_codegen import bench
    res = dict(MEASURED)
    bench._judge(res, cfg)
    return res


# --- the configuration -----------------------------------------------------------------------

def test_default_budget(cfg):
    b = cfg.budget
    assert (b.isr_instructions_max, b.isr_instructions_aim) == (1300, 800)
    assert b.cpu_load_max_pct == 100.0
    assert (b.flash_bytes_max, b.ram_bytes_max) == (1024 * 1024, 128 * 1024)     # the STM32F407VG's
    assert "[budget]\nisr_instructions_max = 1300  #" in config_to_toml(cfg)


@pytest.mark.parametrize("text, field, reason", [
    ("isr_instructions_max = 0", "budget.isr_instructions_max", "must be >= 1"),
    ("isr_instructions_max = 1300.5", "budget.isr_instructions_max", "must be an integer [instructions]"),
    ("isr_instructions_max = 200000", "budget.isr_instructions_max", "must be <= 168000"),
    ("isr_instructions_max = true", "budget.isr_instructions_max", "must be an integer"),
    ("isr_instructions_aim = 0", "budget.isr_instructions_aim", "must be >= 1"),
    ("isr_instructions_aim = 1600", "budget.isr_instructions_aim", "must be <= budget.isr_instructions_max = 1300"),
    ("cpu_load_max_pct = 0.0", "budget.cpu_load_max_pct", "must be > 0.0 [%]"),
    ("cpu_load_max_pct = 150.0", "budget.cpu_load_max_pct", "must be <= 100.0 [%]"),
    ("cpu_load_max_pct = nan", "budget.cpu_load_max_pct", "must be finite"),
    ("flash_bytes_max = 2097152", "budget.flash_bytes_max", "must be <= 1048576 [B]"),
    ("ram_bytes_max = 0", "budget.ram_bytes_max", "must be >= 1 [B]"),
    ("ram_bytes_max = 196608", "budget.ram_bytes_max", "must be <= 131072 [B]"),
    ("isr_instruction_max = 1300", "budget.isr_instruction_max", "did you mean budget.isr_instructions_max?"),
])
def test_bad_budget_names_field_value_and_reason(tmp_path, text, field, reason):
    p = tmp_path / "bad.toml"
    p.write_text(f"[budget]\n{text}\n")
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert ei.value.field == field
    assert str(ei.value).startswith(f"{field} = ") and reason in str(ei.value)


def test_bad_budget_is_one_line_with_exit_2(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text("[budget]\nisr_instructions_aim = 2000\nisr_instructions_max = 1300\n")
    assert cli.main(["bench", "--config", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "budget.isr_instructions_aim = 2000: must be <= budget.isr_instructions_max = 1300" in err


def test_a_tighter_budget_is_accepted(tmp_path):
    p = tmp_path / "tight.toml"
    p.write_text("[budget]\nisr_instructions_max = 1300\nisr_instructions_aim = 1300\ncpu_load_max_pct = 25.5\n")
    b = load_config(p).budget
    assert (b.isr_instructions_max, b.isr_instructions_aim, b.cpu_load_max_pct) == (1300, 1300, 25.5)


# --- judging against the configured values ----------------------------------------------------

def test_default_budget_is_met_by_the_measured_figures(cfg):
    res = judged(cfg)
    assert res["budget_met"] is True
    assert res["budget"]["isr_instructions_max"] == 1300
    by = {c["field"]: c for c in res["budget_checks"]}
    assert set(by) == {f"budget.{n}" for n in res["budget"]}
    isr = by["budget.isr_instructions_max"]
    # the worst case over both bench runs, the one with the voltage limit acting included
    assert (isr["figure"], isr["measured"], isr["met"], isr["excess"]) == ("isr_instructions_max_all", 685, True, 0)
    aim = by["budget.isr_instructions_aim"]
    assert (aim["kind"], aim["met"], aim["excess"]) == ("aim", True, 0)
    assert budget_text(isr) == ("worst-case ISR 685 instructions (isr_instructions_max_all): within the "
                                "configured budget ([budget] isr_instructions_max = 1300)")
    bound = by["budget.isr_instructions_bound_max"]
    assert (bound["figure"], bound["measured"], bound["budget"], bound["met"]) == ("isr_instructions_bound", 833,
                                                                                   1000, True)


def test_a_tighter_budget_makes_bench_report_the_excess(cfg):
    tight = with_overrides(cfg, budget={"isr_instructions_max": 600, "isr_instructions_aim": 500,
                                        "cpu_load_max_pct": 20.0, "ram_bytes_max": 4096})
    res = judged(tight)
    assert res["budget_met"] is False
    text = format_bench(res)
    assert ("budget: worst-case ISR 685 instructions (isr_instructions_max_all): EXCEEDS the configured "
            "budget ([budget] isr_instructions_max = 600) by 85 instructions") in text
    assert "EXCEEDS the configured budget ([budget] cpu_load_max_pct = 20.0) by 8.6 %" in text
    assert "EXCEEDS the configured budget ([budget] ram_bytes_max = 4096) by 1104 B" in text
    assert "within the configured budget ([budget] flash_bytes_max = 1048576)" in text
    # the aim is reported, never a failure
    short = judged(with_overrides(cfg, budget={"isr_instructions_aim": 600}))
    assert short["budget_met"] is True and "is not reached (85 instructions over)" in format_bench(short)


def test_without_the_figure_the_budget_is_not_judged(cfg):
    checks = budget_checks({"flash_bytes": 11584, "ram_bytes": 4128}, cfg.budget)
    isr = next(c for c in checks if c["field"] == "budget.isr_instructions_max")
    assert isr["met"] is None and isr["measured"] is None
    assert budget_text(isr) == "worst-case ISR: not measured (the configured budget: [budget] isr_instructions_max = 1300)"
    # no PIL: the main run's figure is taken when the limit run's is missing
    only = budget_checks({"isr_instructions_max": 1194}, cfg.budget)
    assert only[0]["figure"] == "isr_instructions_max" and only[0]["met"] is True


def test_report_judges_against_the_configured_budget(cfg):
    from pll_codegen.report import _budget_paragraph
    ok = _budget_paragraph(judged(cfg))
    assert ok.startswith("Against the configured budget: met. Worst-case ISR 685 instructions")
    assert "within the configured budget ([budget] isr_instructions_max = 1300)" in ok
    bad = _budget_paragraph(judged(with_overrides(cfg, budget={"isr_instructions_max": 650,
                                                               "isr_instructions_aim": 650})))
    assert bad.startswith("Against the configured budget: NOT met.")
    assert "EXCEEDS the configured budget ([budget] isr_instructions_max = 650) by 35 instructions." in bad
    assert "issue" not in ok + bad


def test_report_without_pil_names_the_configured_budget(cfg, tmp_path):
    from pll_codegen.report import build_report
    r = build_report(cfg, tmp_path, controllers=("float",), battery=False, scenarios=("paper_p_step",),
                     echo=None, envelope=False)
    md = r["markdown"].read_text()
    assert ("Not measured: the report was made without PIL (the configured budget: [budget] "
            "isr_instructions_max = 1300, isr_instructions_aim = 800).") in md


# --- bench, measured ----------------------------------------------------------------------------

def _pil_missing():
    from host_sim.pil import pil_missing
    return pil_missing()


@pytest.mark.skipif(_pil_missing() is not None, reason="PIL not available")
def test_bench_judges_its_measurement(cfg, tmp_path):
    """run_bench on a short PIL prefix: the result holds the configured budget and the
    verdict on its own figures; the same figures judged against a tighter budget fail."""
    from pll_codegen.bench import run_bench
    out = tmp_path / "bench.json"
    res = run_bench(cfg, out, controllers=("pil",), pil_seconds=0.02, echo=None)
    data = json.loads(out.read_text())
    assert data["budget"]["isr_instructions_max"] == cfg.budget.isr_instructions_max
    assert data["budget_met"] is True
    isr = next(c for c in data["budget_checks"] if c["field"] == "budget.isr_instructions_max")
    assert isr["figure"] == "isr_instructions_max_all" and isr["measured"] == res["isr_instructions_max_all"]
    assert res["cpu_load_est_pct_all"] >= res["cpu_load_est_pct"]
    tighter = with_overrides(cfg, budget={"isr_instructions_aim": 100, "isr_instructions_max": 100})
    isr = budget_checks(res, tighter.budget)[0]
    assert isr["met"] is False and isr["excess"] == res["isr_instructions_max_all"] - 100


@pytest.mark.slow
@pytest.mark.skipif(_pil_missing() is not None, reason="PIL not available")
def test_bench_command_with_a_tighter_budget(tmp_path, capsys):
    """The whole command on a configuration whose budget the firmware exceeds: the table
    and the JSON say by how much; the exit status stays 0 (bench measures, it does not gate).
    A configuration with no range file beside it: --analyse (the budget is not among the
    analysis's fields, so the analysis is the default's, cached)."""
    p = tmp_path / "tight.toml"
    p.write_text("[budget]\nisr_instructions_max = 600\nisr_instructions_aim = 500\n")
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "--config", str(p), "--out", str(out), "--analyse"]) == 0
    text = capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["budget_met"] is False
    excess = data["isr_instructions_max_all"] - 600
    assert (f"EXCEEDS the configured budget ([budget] isr_instructions_max = 600) by {excess} instructions"
            in text)
