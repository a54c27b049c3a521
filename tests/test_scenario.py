import pytest
from hypothesis import given, settings, strategies as st

from pll_codegen import cli
from pll_codegen.config import ConfigError
from pll_codegen.scenario import builtin_names, load_scenario, parse_scenario


def test_builtins():
    assert builtin_names() == ["paper_f_step", "paper_p_step", "paper_vg_step"]
    p = load_scenario("paper_p_step")
    assert (p.duration, p.p_ref, p.events[0].t, p.events[0].kind, p.events[0].value) == (2.0, 300.0, 1.0, "p_ref", 600.0)
    f = load_scenario("paper_f_step")
    assert (f.p_ref, f.events[0].kind, f.events[0].value) == (600.0, "grid_frequency", 52.0)
    v = load_scenario("paper_vg_step")
    assert (v.duration, v.events[0].t, v.events[0].value, v.grid_amplitude) == (2.5, 1.5, 248.215, 310.2687)


GOOD = {"name": "x", "duration": 1.0, "p_ref": 100.0, "grid": {"frequency": 50.0, "amplitude": 300.0},
        "event": [{"t": 0.5, "grid_phase_jump": 20.0}]}


@pytest.mark.parametrize("patch, field", [
    ({"duration": -1.0}, "duration"),
    ({"durration": 1.0}, "durration"),
    ({"grid": {"frequency": 50.0}}, "grid.amplitude"),
    ({"grid": {"frequency": "fifty", "amplitude": 1.0}}, "grid.frequency"),
    ({"event": [{"t": 2.0, "p_ref": 1.0}]}, "event[0].t"),
    ({"event": [{"t": 0.5, "p_ref": 1.0, "grid_frequency": 5.0}]}, "event[0]"),
    ({"event": [{"t": 0.5, "grid_voltage": 1.0}]}, "event[0].grid_voltage"),
    ({"event": [{"t": 0.5, "p_ref": 1.0}, {"t": 0.2, "p_ref": 2.0}]}, "event[1].t"),
    ({"name": ""}, "name"),
])
def test_bad_scenarios_name_the_field(patch, field):
    data = {**GOOD, **patch}
    with pytest.raises(ConfigError) as ei:
        parse_scenario(data)
    assert ei.value.field == field


def test_cli_bad_scenario_file_exits_2(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text('name = "s"\nduration = 1.0\np_ref = 1.0\n[grid]\nfrequency = 50.0\namplitude = 1.0\n'
                 '[[event]]\nt = 0.5\ngrid_frequency = -3.0\n')
    assert cli.main(["sim", "--scenario", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "event[0].grid_frequency = -3.0" in err


def test_cli_unknown_scenario(capsys):
    assert cli.main(["sim", "--scenario", "nope"]) == 2
    assert "--scenario" in capsys.readouterr().err


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["name", "duration", "p_ref", "grid", "event", "zzz"]),
                       st.one_of(st.integers(-5, 5), st.floats(), st.text(max_size=3),
                                 st.dictionaries(st.sampled_from(["frequency", "amplitude", "t", "p_ref"]),
                                                 st.floats(-10, 100)),
                                 st.lists(st.dictionaries(st.sampled_from(["t", "p_ref", "grid_phase_jump", "q"]),
                                                          st.floats(-10, 10)), max_size=3))))
def test_fuzz_scenario_parser(data):
    try:
        parse_scenario(data)
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(exc.field)


# --- issue 14: the operator enable, the acknowledge, the MCU reboot, the DC source -------------

def test_enable_t_defaults_to_the_start():
    assert parse_scenario(GOOD).enable_t == 0.0
    assert parse_scenario({**GOOD, "enable_t": 0.05}).enable_t == 0.05
    assert all(load_scenario(n).enable_t == 0.0 for n in builtin_names())


def test_new_events_parse():
    evs = [{"t": 0.1, "enable": True}, {"t": 0.2, "disable": True}, {"t": 0.3, "ack": True},
           {"t": 0.4, "reset": True}, {"t": 0.5, "mcu_reset": True}, {"t": 0.6, "vdc_v": 600.0},
           {"t": 0.7, "sensor_offset": {"channel": "vdc", "value": -20.0}},
           {"t": 0.7, "sensor_gain_pct": {"channel": "vdc", "value": 5.0}, "duration": 0.1},
           {"t": 0.8, "sensor_stuck": "vdc"}, {"t": 0.9, "sensor_saturate": "vdc", "duration": 0.05}]
    s = parse_scenario({**GOOD, "event": evs})
    assert [(e.kind, e.value) for e in s.events] == [
        ("enable", True), ("disable", True), ("ack", True), ("reset", True), ("mcu_reset", True),
        ("vdc_v", 600.0), ("sensor_offset", ("vdc", -20.0)), ("sensor_gain_pct", ("vdc", 5.0)),
        ("sensor_stuck", "vdc"), ("sensor_saturate", "vdc")]


@pytest.mark.parametrize("patch, field, reason", [
    ({"enable_t": -0.1}, "enable_t", ">= 0"),
    ({"enable_t": 2.0}, "enable_t", "<= 1"),
    ({"enable_t": "soon"}, "enable_t", "must be a number [s]"),
    ({"enable_t": True}, "enable_t", "must be a number"),
    ({"enable_tt": 0.1}, "enable_tt", "did you mean enable_t"),
    ({"event": [{"t": 0.5, "enable": 1}]}, "event[0].enable", "must be true"),
    ({"event": [{"t": 0.5, "disable": False}]}, "event[0].disable", "must be true"),
    ({"event": [{"t": 0.5, "ack": "yes"}]}, "event[0].ack", "must be true"),
    ({"event": [{"t": 0.5, "mcu_reset": True, "duration": 0.1}]}, "event[0].duration", "takes no duration"),
    ({"event": [{"t": 0.5, "vdc_v": 0.0}]}, "event[0].vdc_v", "> 0"),
    ({"event": [{"t": 0.5, "vdc_v": -600.0}]}, "event[0].vdc_v", "> 0"),
    ({"event": [{"t": 0.5, "vdc_v": 5000.0}]}, "event[0].vdc_v", "<= 2000 [V]"),
    ({"event": [{"t": 0.5, "vdc_v": float("nan")}]}, "event[0].vdc_v", "finite"),
    ({"event": [{"t": 0.5, "vdc_v": 600.0, "duration": 0.1}]}, "event[0].duration", "takes no duration"),
    ({"event": [{"t": 0.5, "sensor_stuck": "vd"}]}, "event[0].sensor_stuck", "vdc"),
])
def test_bad_new_keys_name_field_value_and_reason(patch, field, reason):
    with pytest.raises(ConfigError) as ei:
        parse_scenario({**GOOD, **patch})
    assert ei.value.field == field
    msg = str(ei.value)
    assert msg.startswith(field) and reason in msg and "\n" not in msg
