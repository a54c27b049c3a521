"""The sweep specification: validation (errors name the field), sampling (deterministic,
Latin hypercube strata), application to the base files, criteria, and the summary's
statistics (Wilson interval, rank-correlation sensitivity recovered on a synthetic metric)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pll_codegen.config import ConfigError
from pll_codegen.scenario import parse_scenario
from pll_codegen.sweep_report import sensitivity, toml_text, wilson
from pll_codegen.sweep_spec import builtin_specs, load_spec, metric_value, typed, with_runs


def spec(**over):
    d = {"name": "t", "scenario": "paper_p_step", "sampling": "lhs", "runs": 20, "seed": 3,
         "parameter": [{"path": "scenario.plant.lg_scale", "uniform": [0.8, 1.2]},
                       {"path": "grid.frequency", "values": [49.0, 50.0, 51.0]}],
         "criteria": {"ok": "not tripped"}}
    d.update(over)
    return load_spec("t.toml", d)


def refused(field_part: str, **over):
    with pytest.raises(ConfigError) as e:
        spec(**over)
    assert field_part in str(e.value), str(e.value)
    return str(e.value)


def test_the_built_in_sweeps_load():
    assert {"tolerance", "envelope"} <= set(builtin_specs())
    t = load_spec("tolerance")
    assert t.runs == 1000 and len(t.parameters) == 25 and t.sampling == "lhs"
    assert {p.target for p in t.parameters} == {"scenario"}      # the controller keeps its values


@pytest.mark.parametrize("over, field", [
    ({"bogus": 1}, "bogus"),
    ({"sampling": "sobol"}, "sampling"),
    ({"runs": 0}, "runs"),
    ({"runs": True}, "runs"),
    ({"seed": -1}, "seed"),
    ({"scenario": "paper_p_stp"}, "scenario"),
    ({"parameter": []}, "parameter"),
    ({"parameter": [{"path": "plant.lg_hh", "uniform": [1, 2]}]}, "parameter.path"),
    ({"parameter": [{"path": "event[5].p_ref", "uniform": [1, 2]}]}, "parameter.path"),
    ({"parameter": [{"path": "event[0].grid_frequency", "uniform": [1, 2]}]}, "parameter.path"),
    ({"parameter": [{"path": "plant.lg_h", "uniform": [2, 1]}]}, "parameter[0].uniform"),
    ({"parameter": [{"path": "plant.lg_h", "normal": [1e-3, 0]}]}, "parameter[0].normal[1]"),
    ({"parameter": [{"path": "plant.lg_h", "tol_pct": 150}]}, "parameter[0].tol_pct"),
    ({"parameter": [{"path": "scenario.sensors.offset_lsb.ia", "tol_pct": 5}]}, "parameter[0].tol_pct"),
    ({"parameter": [{"path": "plant.lg_h", "uniform": [1e-3, 2e-3], "values": [1]}]}, "parameter[0]"),
    ({"parameter": [{"path": "plant.lg_h", "uniform": [1e-3, 2e-3]}, {"path": "plant.lg_h", "values": [1e-3]}]},
     "parameter.path"),
    ({"sampling": "grid"}, "parameter[0].uniform"),
    ({"criteria": {"x": "__import__('os').system('true')"}}, "criteria.x"),
    ({"criteria": {"x": "lambda: 1"}}, "criteria.x"),
    ({"criteria": {"x": "tripped and"}}, "criteria.x"),
    ({"metrics": ["events[1]."]}, "metrics"),
    ({"parameter": [{"path": "scenario.plant.lg_scale", "values": [50.0]}]}, "plant.lg_scale"),
])
def test_bad_specs_are_refused_naming_the_field(over, field):
    refused(field, **over)


def test_a_path_suggests_the_field_it_resembles():
    msg = refused("parameter.path", parameter=[{"path": "plant.lg_hh", "uniform": [1, 2]}])
    assert "did you mean plant.lg_h" in msg


def test_the_points_are_deterministic_and_stratified():
    a, b = spec().points(), spec().points()
    assert a == b and len(a) == 20
    assert spec(seed=4).points() != a
    lg = np.array([p["scenario.plant.lg_scale"] for p in a])
    # a Latin hypercube: one point in each of the 20 strata of the range
    assert sorted(np.floor((lg - 0.8) / 0.4 * 20).astype(int)) == list(range(20))
    assert {p["grid.frequency"] for p in a} == {49.0, 50.0, 51.0}
    mc = spec(sampling="monte_carlo").points()
    assert mc == spec(sampling="monte_carlo").points() and mc != a
    g = spec(sampling="grid", parameter=[{"path": "scenario.plant.lg_scale", "values": [0.9, 1.1]},
                                         {"path": "grid.frequency", "values": [49.0, 50.0, 51.0]}])
    assert g.runs == 6 and len(g.points()) == 6
    with pytest.raises(ConfigError):
        with_runs(g, 10)


def test_a_point_is_applied_to_the_base_files_and_validated():
    s = spec(parameter=[{"path": "plant.lg_h", "tol_pct": 10}, {"path": "scenario.event[0].p_ref", "uniform": [100, 500]},
                        {"path": "scenario.sensors.gain_pct.va", "uniform": [-2, 2]}])
    cfg, scn = s.apply({"plant.lg_h": 11e-3, "scenario.event[0].p_ref": 450.0, "scenario.sensors.gain_pct.va": 1.5})
    assert cfg.plant.lg_h == 11e-3 and scn.events[0].value == 450.0 and scn.sensor_gain_pct == (("va", 1.5),)
    base = s.parameters[0].base
    assert all(abs(p["plant.lg_h"] / base - 1) <= 0.1 for p in s.points())
    with pytest.raises(ConfigError) as e:
        s.apply({"plant.lg_h": -1.0, "scenario.event[0].p_ref": 450.0, "scenario.sensors.gain_pct.va": 0.0})
    assert "plant.lg_h" in str(e.value)


def test_criteria_and_metric_paths():
    s = spec(criteria={"settles": "events[1].current_settle_s is not None and events[1].current_settle_s < 0.05",
                       "phase": "abs(final.phi_err_deg) < 2", "state": "final_state == 'RUN' and not tripped"})
    m = {"tripped": False, "final_state": "RUN", "final": {"phi_err_deg": -1.5},
         "events": [{"t_s": 0.0}, {"current_settle_s": 0.01}]}
    assert s.passed(m) == {"settles": True, "phase": True, "state": True}
    m2 = dict(m, events=[{}, {"current_settle_s": None}], final={"phi_err_deg": 3.0}, tripped=True)
    assert s.passed(m2) == {"settles": False, "phase": False, "state": False}
    assert s.passed({}) == {"settles": False, "phase": False, "state": False}   # missing keys: not passed
    assert metric_value(m, "events[1].current_settle_s") == 0.01 and metric_value(m, "events[3].x") is None


def test_wilson_interval():
    lo, hi = wilson(950, 1000)
    assert lo == pytest.approx(0.9346, abs=1e-3) and hi == pytest.approx(0.9626, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)


def test_the_sensitivity_of_a_synthetic_metric_is_recovered():
    s = spec(runs=200, metrics=["y", "z"],
             parameter=[{"path": "scenario.plant.lg_scale", "uniform": [0.8, 1.2]},
                        {"path": "scenario.plant.rg_scale", "uniform": [0.8, 1.2]},
                        {"path": "scenario.plant.c_scale", "uniform": [0.8, 1.2]}])
    rng = np.random.default_rng(0)
    rows = []
    for k, p in enumerate(s.points()):
        y = math.exp(3 * p["scenario.plant.rg_scale"]) + 0.01 * rng.normal()     # monotonic in rg only
        z = -p["scenario.plant.c_scale"] + 0.3 * p["scenario.plant.lg_scale"]
        rows.append({"run": k, **p, "y": y, "z": z, "pass": y < math.exp(3.0), "error": ""})
    sens = sensitivity(s, typed(s, rows))
    assert sens["y"]["scenario.plant.rg_scale"] > 0.99
    assert abs(sens["y"]["scenario.plant.lg_scale"]) < 0.2 and abs(sens["y"]["scenario.plant.c_scale"]) < 0.2
    assert sens["z"]["scenario.plant.c_scale"] < -0.9 and 0.1 < sens["z"]["scenario.plant.lg_scale"] < 0.5
    assert sens["pass"]["scenario.plant.rg_scale"] < -0.8


def test_a_worst_runs_scenario_is_written_as_a_loadable_file():
    import tomllib
    s = spec(parameter=[{"path": "scenario.sensors.offset_lsb.ia", "uniform": [-20, 20]},
                        {"path": "scenario.event[0].p_ref", "uniform": [100, 500]}])
    t = s._scn_table({"scenario.sensors.offset_lsb.ia": 7.5, "scenario.event[0].p_ref": 420.0})
    scn = parse_scenario(tomllib.loads(toml_text(t)))
    assert scn.sensor_offset_lsb == (("ia", 7.5),) and scn.events[0].value == 420.0


def test_a_criterion_that_divides_by_zero_fails_without_an_error():
    s = spec(criteria={"x": "final.f_hat_hz / 0 > 1", "y": "'a' + 'b' == 'ab'", "z": "not tripped"})
    assert s.passed({"final": {"f_hat_hz": 50.0}, "tripped": False}) == {"x": False, "y": True, "z": True}
    refused("criteria.deep", criteria={"deep": "not " * 5000 + "tripped"})


def test_a_duration_that_cuts_a_swept_event_is_refused_by_name():
    refused("parameter.path", duration=0.5, parameter=[{"path": "scenario.event[0].p_ref", "uniform": [100, 500]}])
