import dataclasses
import subprocess
import sys
import tomllib

import pytest
from hypothesis import given, settings, strategies as st

from pll_codegen import cli
from pll_codegen.config import (Config, ConfigError, config_from_dict, config_to_toml,
                                default_config_text, load_config, with_overrides)


def test_default_is_the_papers_converter(cfg):
    assert cfg.plant.l_h == 9.5e-3 and cfg.plant.c_f == 4.6e-6 and cfg.plant.r_ohm == 0.64
    assert cfg.plant.lg_h == 0.282 and cfg.plant.rg_ohm == 12.8
    assert cfg.grid.vg_v == 310.2687 and cfg.grid.f_hz == 50.0
    assert (cfg.pll.kp, cfg.pll.ki) == (200.0, 5000.0)
    assert (cfg.ls.lambda_rad_s, cfg.ls.alpha, cfg.ls.beta, cfg.ls.m, cfg.ls.f0) == (1000, 600, 500, 100, 1)
    assert abs(cfg.v_ref_peak_v - 310.27) < 0.01


def test_embedded_default_file_matches_the_schema_defaults():
    # the shipped default.toml is exactly the schema's defaults, so they cannot drift
    assert default_config_text() == config_to_toml(Config())


def test_config_show_round_trips(tmp_path, cfg):
    p = tmp_path / "c.toml"
    p.write_text(config_to_toml(with_overrides(cfg, converter={"f_pwm_hz": 20000.0})))
    again = load_config(p)
    assert again.converter.f_pwm_hz == 20000.0
    assert dataclasses.replace(again, source="x") == dataclasses.replace(
        with_overrides(cfg, converter={"f_pwm_hz": 20000.0}), source="x")


def test_partial_file_merges_onto_default(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[plant]\nlg_h = 0.1\n")
    c = load_config(p)
    assert c.plant.lg_h == 0.1 and c.plant.l_h == 9.5e-3


@pytest.mark.parametrize("text, field", [
    ("[plant]\nl_h = -1.0\n", "plant.l_h"),
    ("[plant]\nl_hh = 1.0\n", "plant.l_hh"),
    ("[plantt]\nl_h = 1.0\n", "plantt"),
    ("[plant]\nl_h = \"big\"\n", "plant.l_h"),
    ("[pll]\nkind = \"fancy\"\n", "pll.kind"),
    ("[pll]\nfeedforward = 1\n", "pll.feedforward"),
    ("[adc]\nbits = 12.5\n", "adc.bits"),
    ("[protection]\ni_hw_trip_a = 1.0\n", "protection.i_hw_trip_a"),
    ("[converter]\nvdc_v = 400.0\n", "reference.v_ref_v_ll_rms"),
    ("plant = 3\n", "plant"),
    ("[plant\n", "--config"),
])
def test_bad_config_names_the_field(tmp_path, text, field):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert ei.value.field == field
    assert str(ei.value).startswith(field)


def test_cli_bad_config_exits_2_with_one_line(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text("[plant]\nlg_h = 0.0\n")
    assert cli.main(["config", "show", "--config", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "plant.lg_h = 0.0" in err and "must be > 0" in err


def test_cli_config_show_prints_effective_toml(capsys):
    assert cli.main(["config", "show"]) == 0
    out = capsys.readouterr().out
    data = tomllib.loads(out)
    assert data["plant"]["lg_h"] == 0.282


def test_cli_missing_file(capsys):
    assert cli.main(["config", "show", "--config", "/nonexistent/x.toml"]) == 2
    assert "--config" in capsys.readouterr().err


_values = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5))


@settings(max_examples=200, deadline=None)
@given(section=st.sampled_from(["plant", "grid", "converter", "pll", "ls", "current", "adc", "board", "nope"]),
       key=st.sampled_from(["l_h", "f_hz", "vdc_v", "kind", "kp", "alpha", "bits", "hse_hz", "x"]),
       value=_values)
def test_fuzz_config_accepts_or_names_the_field(section, key, value):
    if value is None:
        return
    try:
        c = config_from_dict({section: {key: value}})
    except ConfigError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith(exc.field) and exc.field
    else:
        got = getattr(getattr(c, section), key)
        assert got == value or (isinstance(value, int) and got == float(value))
