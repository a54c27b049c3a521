"""Requirement R3 (docs/design.md, "Requirements"): the integer golden model and the generated C
agree bit for bit; SIL in closed loop."""
from __future__ import annotations

import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pll_codegen import fixedpoint as fxp
from pll_codegen.config import load_config
from pll_codegen.emit import STATE_FIELDS, render_sources, runtime_dir
from pll_codegen.fixed_model import FixedController
from pll_codegen.quantise import params_for
from pll_codegen import abi
from pll_codegen.model import FLAG_ENABLE, State

from .conftest import cached_run

I32 = st.integers(-(1 << 31), (1 << 31) - 1)
I64 = st.integers(-(1 << 63), (1 << 63) - 1)
CODE = st.integers(0, 4095)


@pytest.fixture(scope="module")
def params(cfg):
    return params_for(cfg)


@pytest.fixture(scope="module")
def cstep(cfg):
    from host_sim.sil import CStep
    return CStep(cfg)


# --- the reciprocal of the least-squares solve -----------------------------------------

@given(st.integers(1, (1 << 63) - 1), I64, st.integers(-40, 40))
def test_reciprocal_product_is_accurate(d, num, sh):
    r, e = fxp.recip(d)
    assert (1 << 30) - 8 <= r < (1 << 31)
    got = fxp.mul_recip(num, r, e, sh)
    exact = num * 2.0 ** sh / d
    if abs(exact) < 2 ** 31 - 2:
        assert abs(got - exact) <= 1.0 + abs(exact) * 2 ** -26


# --- C == golden model ------------------------------------------------------------------

def _random_state(rng: random.Random) -> tuple:
    vals = []
    for name, ctype, n, _ in STATE_FIELDS:
        for _ in range(n):
            if ctype in ("pllc_bam32_t", "uint32_t"):
                vals.append(rng.randrange(1 << 32))
            elif name == "state":
                vals.append(rng.randrange(len(abi.STATES)))
            elif name == "started":
                vals.append(rng.randrange(2))
            else:
                # mostly moderate values, sometimes the extremes
                vals.append(rng.choice([rng.randrange(-(1 << 31), 1 << 31), rng.randrange(-(1 << 20), 1 << 20),
                                        -(1 << 31), (1 << 31) - 1, 0]))
    return tuple(vals)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 32 - 1),
       codes=st.lists(CODE, min_size=10, max_size=10), flags=st.integers(0, 15))
def test_c_step_equals_golden_model_from_random_states(cstep, params, seed, codes, flags):
    state = _random_state(random.Random(seed))
    py = FixedController(params)
    py.set_state_tuple(state)
    cstep.set_state_tuple(state)
    assert cstep.state_tuple() == state
    for k in range(3):
        a = py.step(tuple(codes[0:3]), tuple(codes[3:6]), tuple(codes[6:9]), flags, codes[9])
        b = cstep.step(tuple(codes[0:3]), tuple(codes[3:6]), tuple(codes[6:9]), flags, codes[9])
        assert (a.ccr, a.enable, a.state, a.fault, a.telemetry) == (b.ccr, b.enable, b.state, b.fault, b.telemetry)
        assert py.state_tuple() == cstep.state_tuple()
        codes = codes[1:] + codes[:1]


def test_c_step_equals_golden_model_along_a_noisy_trajectory(cstep, params):
    # a long run from a cold start on noisy ADC codes around a real operating point
    rng = np.random.default_rng(3)
    py = FixedController(params)
    cstep.reset()
    assert py.state_tuple() == cstep.state_tuple()
    t = np.arange(3000) / 30000.0
    for k in range(3000):
        ph = 2 * np.pi * 50 * t[k]
        base = [2048 + 900 * np.sin(ph - j * 2 * np.pi / 3) for j in range(3)]
        codes = [tuple(int(np.clip(round(b + rng.normal(0, 3)), 0, 4095)) for b in base) for _ in range(3)]
        a = py.step(*codes, FLAG_ENABLE)
        b = cstep.step(*codes, FLAG_ENABLE)
        assert (a.ccr, a.state, a.telemetry) == (b.ccr, b.state, b.telemetry), k
    assert py.state_tuple() == cstep.state_tuple()


# --- closed loop ---------------------------------------------------------------------------

PAPER = ["paper_p_step", "paper_f_step", "paper_vg_step"]


@pytest.mark.parametrize("scenario", PAPER)
def test_sil_meets_the_papers_claim(scenario):
    _, m = cached_run(scenario, controller="sil")
    assert not m["tripped"]
    start, *events = m["events"]
    assert start["phase_settle_s"] is not None and start["phase_settle_s"] < 0.3
    for ev in events:
        assert ev["phase_settle_s"] is not None and ev["phase_settle_s"] < 0.2
        assert ev["current_settle_s"] is not None and ev["current_settle_s"] < 0.2
    f = m["final"]
    assert abs(f["f_hat_hz"] - f["f_true_hz"]) < 0.02
    assert abs(f["vg_hat_v"] / f["vg_true_v"] - 1.0) < 0.005


@pytest.mark.parametrize("scenario", PAPER)
def test_fixed_point_accuracy_against_float(scenario):
    _, mf = cached_run(scenario, controller="float")
    _, ms = cached_run(scenario, controller="sil")
    ff, fs = mf["final"], ms["final"]
    assert abs(fs["phi_err_deg"] - ff["phi_err_deg"]) < 0.05
    assert abs(fs["f_hat_hz"] - ff["f_hat_hz"]) < 0.005
    assert abs(fs["vg_hat_v"] / ff["vg_hat_v"] - 1.0) < 0.001
    for ef, es in zip(mf["events"], ms["events"]):
        for key in ("phase_settle_s", "current_settle_s"):
            assert ef[key] is not None and es[key] is not None
            assert abs(ef[key] - es[key]) <= 0.005, (key, ef, es)


def _fixed_equals_sil(scenario):
    rf, _ = cached_run(scenario, controller="fixed")
    rs, _ = cached_run(scenario, controller="sil")
    for col in ("ccr1", "ccr2", "ccr3", "f_hat_hz", "vg_hat_v", "state", "id_ref_a", "iq_ref_a"):
        assert np.array_equal(rf.data[col], rs.data[col]), col


def test_fixed_and_sil_waveforms_identical_p_step():
    _fixed_equals_sil("paper_p_step")


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper_f_step", "paper_vg_step"])
def test_fixed_and_sil_waveforms_identical(scenario):
    _fixed_equals_sil(scenario)


def test_cli_fixed_and_sil_csv_identical(tmp_path):
    from pll_codegen import cli
    scn = tmp_path / "s.toml"
    scn.write_text('name = "s"\nduration = 0.15\np_ref = 600.0\n[grid]\nfrequency = 50.0\namplitude = 310.2687\n'
                   '[[event]]\nt = 0.1\ngrid_frequency = 51.0\n')
    for c in ("fixed", "sil"):
        assert cli.main(["sim", "--scenario", str(scn), "--controller", c, "--out", str(tmp_path / c),
                         "--no-plots"]) == 0
    import csv
    cols = {}
    for c in ("fixed", "sil"):
        with open(tmp_path / c / "waveforms.csv") as fh:
            rows = list(csv.DictReader(fh))
        cols[c] = [(r["ccr1"], r["ccr2"], r["ccr3"], r["f_hat_hz"], r["vg_hat_v"]) for r in rows]
    assert cols["fixed"] == cols["sil"] and len(cols["sil"]) == 4500


# --- sanitizers, over the full input space -----------------------------------------------------

HARNESS = r"""
#include <stdio.h>
#include "pllc_controller.h"
/* reads lines of 9 codes, the Vdc code and a flag word, one step per line; prints the outputs */
int main(void)
{
    ctrl_state_t s;
    ctrl_input_t in;
    ctrl_output_t out;
    unsigned c[10], f;
    ctrl_init(&s);
    while (scanf("%u %u %u %u %u %u %u %u %u %u %u", &c[0], &c[1], &c[2], &c[3], &c[4], &c[5], &c[6],
                 &c[7], &c[8], &c[9], &f) == 11) {
        for (int k = 0; k < 3; k++) {
            in.i_abc[k] = (uint16_t)c[k];
            in.ig_abc[k] = (uint16_t)c[3 + k];
            in.v_abc[k] = (uint16_t)c[6 + k];
        }
        in.vdc = (uint16_t)c[9];
        in.flags = f;
        ctrl_step(&s, &in, &out);
        if (out.observe != 0u) {
            ctrl_observe(&s);   /* the observer task, before the next period */
        }
        printf("%u %u %u %u %u %u", out.ccr[0], out.ccr[1], out.ccr[2], out.enable, out.state, (unsigned)out.fault);
        for (int k = 0; k < (int)(sizeof out.telemetry / sizeof out.telemetry[0]); k++) {
            printf(" %d", (int)out.telemetry[k]);
        }
        printf("\n");
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def sanitized_exe(cfg, tmp_path_factory):
    from host_sim.sil import CFLAGS, SANITIZE
    d = tmp_path_factory.mktemp("san")
    for name, text in render_sources(cfg, params_for(cfg)).items():
        (d / name).write_text(text)
    (d / "harness.c").write_text(HARNESS)
    exe = d / "harness"
    cmd = ["gcc", *CFLAGS, *SANITIZE, "-I", str(d), "-I", str(runtime_dir()), str(d / "harness.c"),
           str(d / "pllc_controller.c"), "-o", str(exe)]
    subprocess.run(cmd, check=True)
    return exe


def _run_harness(exe, lines: list[str]) -> list[str]:
    env = {**os.environ, "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0",
           "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"}
    r = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "runtime error" not in r.stderr and "Sanitizer" not in r.stderr, r.stderr[-2000:]
    return r.stdout.splitlines()


def _expected(params, lines):
    py = FixedController(params)
    out = []
    for ln in lines:
        v = [int(x) for x in ln.split()]
        o = py.step(tuple(v[0:3]), tuple(v[3:6]), tuple(v[6:9]), v[10], v[9])
        out.append(" ".join(str(x) for x in (*o.ccr, o.enable, o.state, o.fault, *o.telemetry)))
    return out


def test_sanitized_build_full_adc_range_fuzz(sanitized_exe, params):
    rng = random.Random(11)
    lines = []
    for _ in range(4000):
        mode = rng.random()
        if mode < 0.3:
            codes = [rng.choice((0, 4095)) for _ in range(10)]
        else:
            codes = [rng.randrange(4096) for _ in range(10)]
        lines.append(" ".join(map(str, codes)) + f" {rng.randrange(8)}")
    got = _run_harness(sanitized_exe, lines)
    assert got == _expected(params, lines)
    # the compare values never leave [0, ARR]
    arr = params.arr
    assert all(0 <= int(x) <= arr for ln in got for x in ln.split()[:3])


def test_sanitized_build_runs_a_paper_scenario(sanitized_exe, cfg):
    # the codes the SIL saw in closed loop on paper_vg_step, replayed under the sanitizers
    from host_sim.adapters import IntegerAdapter
    from host_sim.runner import run_scenario
    import host_sim.runner as runner
    from host_sim.sil import CStep
    from pll_codegen.scenario import load_scenario

    class Recorder(CStep):
        lines: list = []

        def step(self, i_abc, ig_abc, v_abc, flags=0, vdc=None):
            vdc = self.vdc_nom if vdc is None else vdc
            self.lines.append(" ".join(map(str, (*i_abc, *ig_abc, *v_abc, vdc, flags))))
            return super().step(i_abc, ig_abc, v_abc, flags, vdc)

    rec = Recorder(cfg)
    orig = runner.make_controller
    try:
        runner.make_controller = lambda kind, c, p, design=None: IntegerAdapter(c, p, rec, design=design)
        res = run_scenario(cfg, load_scenario("paper_vg_step"), "sil")
    finally:
        runner.make_controller = orig
    got = _run_harness(sanitized_exe, rec.lines)
    # rec.lines[0]: the power-up period before t = 0 (not recorded in res)
    want = [" ".join(str(int(x)) for x in (res.data["ccr1"][k], res.data["ccr2"][k], res.data["ccr3"][k]))
            for k in range(len(rec.lines) - 1)]
    assert [" ".join(g.split()[:3]) for g in got[1:]] == want
    assert int(res.data["state"][-1]) == State.RUN


# --- generated sources --------------------------------------------------------------------------

GOLDEN = Path(__file__).parent / "golden" / "generated"


def test_generated_sources_match_the_golden_files(cfg, params):
    """Regenerate for the default configuration and compare byte for byte.
    To accept a change: PLLC_UPDATE_GOLDEN=1 python -m pytest tests/test_sil.py -k golden"""
    files = render_sources(cfg, params)
    if os.environ.get("PLLC_UPDATE_GOLDEN"):
        GOLDEN.mkdir(parents=True, exist_ok=True)
        for name, text in files.items():
            (GOLDEN / name).write_text(text)
    import difflib
    for name, text in files.items():
        want = (GOLDEN / name).read_text()
        if text != want:
            diff = "".join(difflib.unified_diff(want.splitlines(True), text.splitlines(True),
                                                f"golden/{name}", f"generated/{name}"))
            pytest.fail(f"{name} differs from the golden file (PLLC_UPDATE_GOLDEN=1 to update):\n{diff[:4000]}")
    assert sorted(p.name for p in GOLDEN.iterdir()) == sorted(files)


def test_regenerating_changes_no_byte(cfg, params, tmp_path):
    from pll_codegen.emit import generate
    a = {p.name: p.read_bytes() for p in generate(cfg, tmp_path / "a", params)}
    b = {p.name: p.read_bytes() for p in generate(cfg, tmp_path / "b", params)}
    assert a == b
    for name, data in a.items():
        assert b"Do not edit by hand" in data[:600] and b"Generated by pll-codegen" in data[:600] or \
            b"do not edit by hand" in data[:600].lower()


def test_every_constant_is_commented_with_value_and_error(cfg, params):
    text = render_sources(cfg, params)["pllc_params.h"]
    for c in params.consts.values():
        line = next(ln for ln in text.splitlines() if ln.startswith(f"#define PLLC_K_{c.name} "))
        assert "rel. quantisation error" in line and f"{c.k}" in line
    for c in params.consts.values():
        assert abs(c.rel_error) < 1e-6, c


def test_state_struct_fields_are_commented(cfg, params):
    text = render_sources(cfg, params)["pllc_controller.h"]
    for name, _, _, doc in STATE_FIELDS:
        assert any(name in ln and doc in ln for ln in text.splitlines()), name
