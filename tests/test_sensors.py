"""Measurement chains: scaling, clipping, full scale, headroom, trip levels."""
import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from pll_codegen.config import ConfigError, load_config, with_overrides
from pll_codegen import sensors as S


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_voltage_chain_defaults(cfg):
    v = S.voltage_chain(cfg)
    r_b = 1e3 * 22e3 / 23e3                      # bottom resistor loaded by the AMC1301
    k = r_b / (2.0e6 + r_b)
    assert v.gain_v_per_unit == pytest.approx(k * 8.2 * 0.667, rel=1e-12)
    assert v.phys_per_lsb == pytest.approx(3.3 / 4096 / (k * 8.2 * 0.667), rel=1e-12)
    assert v.phys_per_lsb == pytest.approx(0.30815, abs=1e-5)
    assert v.code_zero == pytest.approx(2048.0)
    assert v.linear_fs == pytest.approx(0.25 / k, rel=1e-12)     # 523.0 V
    assert v.limited_by() == "AMC1301 linear input range"


def test_current_chain_defaults(cfg):
    i = S.current_chain(cfg)
    assert i.gain_v_per_unit == pytest.approx(10 / 2000 * 47.0)  # 0.235 V/A
    assert i.phys_per_lsb == pytest.approx(3.3 / 4096 / 0.235)
    assert i.fs_hi == pytest.approx((4095 - 2048) * i.phys_per_lsb)
    assert i.fs_lo == pytest.approx(-2048 * i.phys_per_lsb)
    assert i.linear_fs == pytest.approx(7.0178, abs=1e-4)
    assert i.limited_by() == "ADC upper rail"


def test_codes_are_int_arrays_and_vectorised(cfg):
    x = np.linspace(-300.0, 300.0, 7).reshape(7, 1)
    c = S.voltage_to_code(cfg, x)
    assert c.shape == (7, 1) and np.issubdtype(c.dtype, np.integer)
    assert int(S.voltage_to_code(cfg, 0.0)) == 2048
    assert np.all(np.diff(S.current_to_code(cfg, np.linspace(-20, 20, 2001))) >= 0)


def test_adc_rails_clip(cfg):
    assert int(S.current_to_code(cfg, 1e3)) == 4095
    assert int(S.current_to_code(cfg, -1e3)) == 0
    assert int(S.voltage_to_code(cfg, 2e3)) == 4095
    assert int(S.voltage_to_code(cfg, -2e3)) == 0


def test_amc1301_clips_at_its_input(cfg):
    # With a smaller difference-amplifier gain the AMC1301 clips before the ADC does.
    c = with_overrides(cfg, voltage_sensor={"diffamp_gain": 0.5})
    v = S.voltage_chain(c)
    at_clip = int(v.to_code(v.clip_hi))
    assert at_clip < 4095
    assert int(v.to_code(v.clip_hi * 1.5)) == at_clip
    assert int(v.to_code(-v.clip_hi * 1.5)) == int(v.to_code(v.clip_lo))


@given(st.floats(min_value=-7.0, max_value=7.0))
def test_current_round_trip_within_half_lsb(x):
    cfg = load_config()
    back = float(S.code_to_current(cfg, S.current_to_code(cfg, x)))
    assert abs(back - x) <= 0.5 * S.current_chain(cfg).phys_per_lsb * (1 + 1e-9)


@given(st.floats(min_value=-470.0, max_value=470.0))
def test_voltage_round_trip_within_half_lsb(x):
    cfg = load_config()
    back = float(S.code_to_voltage(cfg, S.voltage_to_code(cfg, x)))
    assert abs(back - x) <= 0.5 * S.voltage_chain(cfg).phys_per_lsb * (1 + 1e-9)


def test_rounding_is_half_up(cfg):
    i = S.current_chain(cfg)
    half = (0.5 - i.code_zero % 1.0) * i.phys_per_lsb   # exactly half an LSB above code 2048
    assert int(i.to_code(half)) == 2049


def test_sensor_report_headroom(cfg):
    r = S.sensor_report(cfg)
    assert list(r) == ["i", "ig", "v"]
    assert r["v"].expected_peak == pytest.approx(1.15 * cfg.v_ref_peak_v)
    assert r["v"].headroom == pytest.approx(r["v"].linear_fs / (1.15 * 310.2687), rel=1e-4)
    assert r["v"].headroom == pytest.approx(1.466, abs=1e-3)
    assert r["i"].expected_peak == cfg.protection.i_hw_trip_a
    assert r["i"].headroom == pytest.approx(7.0178 / 5.0, abs=1e-4)
    # the default over-voltage limit (480 V) lies inside the 523 V linear range;
    # a limit beyond it is flagged
    assert not any("v_max_v" in n for n in r["v"].notes)
    hi = S.sensor_report(with_overrides(cfg, protection={"v_max_v": 560.0}))
    assert any("v_max_v" in n for n in hi["v"].notes)
    assert r["i"].notes == ()


def test_format_sensor_report(cfg):
    text = S.format_sensor_report(S.sensor_report(cfg), S.hardware_trip(cfg), S.software_trip(cfg))
    lines = text.splitlines()
    assert lines[0].startswith("channel")
    assert any(line.startswith("v ") and "0.3081 V" in line for line in lines)
    assert "TLC372" in text and "software trip" in text


def test_hardware_trip_thresholds(cfg):
    hw = S.hardware_trip(cfg)
    dv = 47.0 * 5.0 * 10 / 2000 * 1.0
    assert hw.v_high_v == pytest.approx(1.65 + dv)   # 2.825 V
    assert hw.v_low_v == pytest.approx(1.65 - dv)    # 0.475 V


def test_software_trip_codes(cfg):
    sw = S.software_trip(cfg)
    i = S.current_chain(cfg)
    assert (sw.code_lo, sw.code_hi) == (882, 3214)
    assert float(i.to_phys(sw.code_hi)) <= 4.0 < float(i.to_phys(sw.code_hi + 1))
    assert float(i.to_phys(sw.code_lo)) >= -4.0 > float(i.to_phys(sw.code_lo - 1))
    # a current just above the limit produces a code that trips
    assert int(i.to_code(4.0 + i.phys_per_lsb)) > sw.code_hi


def test_trip_outside_range_is_refused(cfg):
    c = with_overrides(cfg, protection={"i_trip_a": 8.0, "i_hw_trip_a": 8.0})
    with pytest.raises(ConfigError, match=r"^protection\.i_trip_a = 8\.0: "):
        S.software_trip(c)
    with pytest.raises(ConfigError, match=r"^protection\.i_hw_trip_a = 8\.0: "):
        S.hardware_trip(c)
    assert any("i_hw_trip_a" in n for n in S.sensor_report(c)["i"].notes)


def test_divider_loading(cfg):
    # a huge AMC1301 input impedance leaves the plain divider ratio
    c = with_overrides(cfg, voltage_sensor={"amc_input_ohm": 1e15})
    k = 1e3 / (2.0e6 + 1e3)
    assert S.voltage_chain(c).gain_v_per_unit == pytest.approx(k * 8.2 * 0.667, rel=1e-9)
    assert S.voltage_chain(c).linear_fs < S.voltage_chain(cfg).linear_fs  # loading lowers the ratio


def test_lem_range_limits_full_scale(cfg):
    c = with_overrides(cfg, current_sensor={"primary_turns": 30, "burden_ohm": 15.0})  # LEM: 150/30 = 5 A
    i = S.current_chain(c)
    assert i.linear_fs == pytest.approx(5.0)
    assert i.limited_by() == "LEM measuring range"
    assert int(i.to_code(6.0)) == int(i.to_code(5.0))
    assert math.isclose(S.current_chain(cfg, lem_range_at=60.0).linear_fs, 6.0)
