"""Requirement R7 (docs/design.md, "Requirements"): the report has every section and its numbers
come from the runs."""
from __future__ import annotations

import json
import re

import pytest

from pll_codegen.report import SECTIONS, _ms, build_report


def _strip_wall_time(text: str) -> str:
    # the real-time factor is the only figure that depends on the machine
    return re.sub(r"\| [0-9.]+ \|\n", "| RTF |\n", text)


@pytest.fixture(scope="module")
def quick(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    r = build_report(cfg, out, controllers=("float", "sil"), battery=False, scenarios=("paper_p_step",),
                     echo=None, envelope=False)
    return out, r


def test_every_section_is_present(quick):
    out, r = quick
    md = r["markdown"].read_text()
    ht = r["html"].read_text()
    for s in SECTIONS:
        assert f"## {s}" in md and f"<h2>{s}</h2>" in ht


def test_settle_times_come_from_the_runs(quick):
    out, r = quick
    md = r["markdown"].read_text()
    for ctl in ("float", "sil"):
        m = json.loads((out / "runs" / f"paper_p_step_{ctl}" / "metrics.json").read_text())
        ev = m["events"]
        row = next(ln for ln in md.splitlines() if ln.startswith(f"| paper_p_step | {ctl} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[2:6] == [_ms(ev[0]["phase_settle_s"]), _ms(ev[0]["current_settle_s"]),
                              _ms(ev[1]["phase_settle_s"]), _ms(ev[1]["current_settle_s"])]
        assert cells[6] == f"{m['final']['phi_err_deg']:.4f}"


def test_html_is_self_contained(quick):
    out, r = quick
    ht = r["html"].read_text()
    md = r["markdown"].read_text()
    assert ht.count("data:image/png;base64,") == md.count("![") == 2
    assert "src=\"fig/" not in ht and "http" not in ht


def test_report_is_reproducible(cfg, quick, tmp_path):
    out, r = quick
    again = build_report(cfg, tmp_path, controllers=("float", "sil"), battery=False, scenarios=("paper_p_step",),
                         echo=None, envelope=False)
    assert _strip_wall_time(again["markdown"].read_text()) == _strip_wall_time(r["markdown"].read_text())


@pytest.mark.slow
def test_full_report_with_pil_fixed_and_battery(cfg, tmp_path):
    r = build_report(cfg, tmp_path, controllers=("float", "fixed", "sil", "pil"), scenarios=("paper_vg_step",),
                     battery_cases=("phase_jump_p40", "pcc_short_1ohm"), echo=None, envelope_points=1)
    md = r["markdown"].read_text()
    assert "envelope.png" in md and f"{len(r['envelope'])} points, 0 failed" in md
    assert "worst-case ISR instructions" in md and f"{r['bench']['isr_instructions_max']} (" in md
    assert "paper_vg_step: fixed, sil, pil give identical compare values and estimates: yes." in md
    for row in r["battery"]:
        assert f"| {row['case']} |" in md
