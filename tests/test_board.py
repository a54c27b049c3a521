"""Board constants: TIM1, dead time, clock tree, IWDG, ADC layout, pins, board_config.h."""
import re
import shutil
import subprocess

import jinja2
import pytest

from pll_codegen import board as B
from pll_codegen import board_header as H
from pll_codegen.config import ConfigError, load_config, with_overrides

F_TIM = 168e6


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def refused(field, fn, *args, **kwargs):
    """Call fn, expect a ConfigError for field; return its message."""
    with pytest.raises(ConfigError) as ei:
        fn(*args, **kwargs)
    assert ei.value.field == field
    assert str(ei.value).startswith(f"{field} = ")
    return str(ei.value)


# --- dead time ------------------------------------------------------------------------

@pytest.mark.parametrize("ns, dtg", [(1000.0, 0x94), (1500.0, 0xBE), (2000.0, 0xCA)])
def test_dtg_examples(ns, dtg):
    d = B.dead_time(ns, F_TIM)
    assert d.dtg == dtg
    assert d.ns == pytest.approx(ns, abs=1e-6)


@pytest.mark.parametrize("dtg", range(0, 256, 3))
def test_dtg_every_encoding_is_found_again(dtg):
    ticks, enc = B._dtg_ticks(dtg)
    ns = ticks * 1e9 / F_TIM
    if ns < 500.0:
        return
    d = B.dead_time(ns, F_TIM)
    assert d.ns == pytest.approx(ns) and d.encoding == enc


def test_dtg_closest_value_and_encoding_ranges():
    d = B.dead_time(1234.0, F_TIM)       # encoding 1: steps of 2 t_DTS = 11.9 ns
    assert d.encoding == 1 and abs(d.ns - 1234.0) <= 1e9 / F_TIM
    assert B.dead_time(2500.0, F_TIM).encoding == 2
    assert B.dead_time(5000.0, F_TIM).encoding == 3
    assert B.dead_time(600.0, F_TIM).encoding == 0
    assert B.dead_time(6000.0, F_TIM).dtg == 0xFF


def test_dead_time_refusals():
    msg = refused("board.dead_time_ns", B.dead_time, 7000.0, F_TIM)
    assert msg == ("board.dead_time_ns = 7000.0: above the largest encodable dead time "
                   "6000 ns at t_DTS = 5.952 ns")
    assert "minimum" in refused("board.dead_time_ns", B.dead_time, 100.0, F_TIM)
    assert B.dead_time(100.0, F_TIM, min_dead_time_ns=0.0).dtg == 17


# --- TIM1 time base -------------------------------------------------------------------

@pytest.mark.parametrize("f, psc, arr", [(30e3, 0, 2800), (20e3, 0, 4200), (1e3, 1, 42000),
                                         (200e3, 0, 420)])
def test_timebase(f, psc, arr):
    t = B.tim1_timebase(f, F_TIM)
    assert (t.psc, t.arr, t.rcr) == (psc, arr, 1)
    assert F_TIM / (2 * (t.psc + 1) * t.arr) == pytest.approx(f)


def test_timebase_refusals():
    msg = refused("converter.f_pwm_hz", B.tim1_timebase, 30e3, 16e6)
    assert "0.1 %" in msg and "ARR 267 -> 29962.5 Hz" in msg and "ARR 266 -> 30075.2 Hz" in msg
    assert "minimum duty resolution" in refused("converter.f_pwm_hz", B.tim1_timebase, 200e3, 16e6)
    assert B.tim1_timebase(30e3, 16e6, tol_rel=2e-3).arr == 267


def test_timebase_refusal_from_config(cfg):
    c = with_overrides(cfg, board={"sysclk_hz": 16e6})
    refused("converter.f_pwm_hz", B.board_constants, c)


# --- clock tree -----------------------------------------------------------------------

@pytest.mark.parametrize("hse, m, n", [(8e6, 4, 168), (25e6, 25, 336), (12e6, 6, 168),
                                       (16e6, 8, 168)])
def test_clock_tree(hse, m, n):
    c = B.clock_tree(hse, 168e6)
    assert (c.pllm, c.plln, c.pllp, c.pllq) == (m, n, 2, 7)
    assert 1e6 <= c.vco_in_hz <= 2e6
    assert c.sysclk_hz == pytest.approx(168e6) and c.usb_ok and c.usb_hz == pytest.approx(48e6)
    assert (c.flash_ws, c.ppre1, c.ppre2, c.adcpre) == (5, 4, 2, 4)
    assert c.tim1_hz == pytest.approx(168e6)      # 2 x PCLK2
    assert c.pclk1_hz <= 42e6 and c.pclk2_hz <= 84e6 and c.adc_hz <= 36e6
    assert (c.pllp_bits, c.ppre1_bits, c.ppre2_bits, c.hpre_bits, c.adcpre_bits) == (0, 5, 4, 0, 1)


def test_clock_tree_low_sysclk():
    c = B.clock_tree(8e6, 84e6)
    assert c.ppre2 == 1 and c.tim1_hz == pytest.approx(84e6) and c.flash_ws == 2


def test_clock_tree_refuses_odd_crystal():
    msg = refused("board.hse_hz", B.clock_tree, 8.5e6, 168e6)
    assert "168 MHz" in msg


# --- IWDG -----------------------------------------------------------------------------

def test_iwdg_default():
    w = B.iwdg_config(10.0)
    assert (w.pr, w.rlr) == (0, 79)
    assert w.timeout_ms == pytest.approx(10.0)
    assert w.timeout_min_ms == pytest.approx(4 * 80 / 47e3 * 1e3)   # 6.809 ms
    assert w.timeout_max_ms == pytest.approx(4 * 80 / 17e3 * 1e3)   # 18.824 ms


def test_iwdg_prescaler_grows():
    w = B.iwdg_config(1000.0)
    assert (w.pr, w.rlr) == (1, 3999) and w.timeout_ms == pytest.approx(1000.0)
    assert (B.iwdg_config(2000.0).pr, B.iwdg_config(2000.0).rlr) == (2, 3999)
    assert (B.iwdg_config(30000.0).pr, B.iwdg_config(30000.0).rlr) == (6, 3749)


def test_iwdg_refusals():
    refused("board.iwdg_timeout_ms", B.iwdg_config, 200000.0)
    refused("board.iwdg_timeout_ms", B.iwdg_config, 0.01)
    msg = refused("board.iwdg_timeout_ms", B.iwdg_config, 0.2, period_s=1e-3)
    assert "two control periods" in msg


# --- ADC layout -----------------------------------------------------------------------

def test_adc_layout_defaults(cfg):
    a = B.board_constants(cfg).adc
    assert a.ranks == ("i", "ig", "v", "vdc")
    u1, u2, u3 = a.units
    # ADC1: rank 4 is the DC link (adc.ch_vdc = IN10, PC0)
    assert u1.channels == (8, 14, 11, 10) and u1.pins == ("PB0", "PC4", "PC1", "PC0")
    assert a.vdc_channel == 10 and a.vdc_pin == "PC0"
    # ADC2, ADC3: the same sequence length, rank 3 converted again (no new pin)
    assert u2.channels[3] == u2.channels[2] and u3.channels == (1, 2, 3, 3) and u3.pins == ("PA1", "PA2", "PA3", "PA3")
    # JL = 3 (four conversions) -> JSQ1..JSQ4 hold ranks 1..4
    assert u1.jsqr == (3 << 20) | 8 | (14 << 5) | (11 << 10) | (10 << 15) == 0x00352DC8
    assert all(u.jsqr >> 20 == 3 for u in a.units)
    # SMP14, SMP11, SMP10 in SMPR1 (3 bits at 3*(ch-10)), SMP8 in SMPR2 (at 3*ch); 15 cycles = 001
    assert u1.smpr1 == (1 << 12) | (1 << 3) | 1 and u1.smpr2 == 1 << 24
    assert a.seq_ns == pytest.approx(4 * 27 / 21e6 * 1e9)


def test_jsqr_rule():
    assert B._jsqr((5,)) == 5 << 15
    assert B._jsqr((5, 6)) == (1 << 20) | (5 << 10) | (6 << 15)
    assert B._jsqr((1, 2, 3, 4)) == (3 << 20) | 1 | (2 << 5) | (3 << 10) | (4 << 15)


def test_adc3_channel_refused(cfg):
    c = with_overrides(cfg, adc={"ch_ic": 5})
    msg = refused("adc.ch_ic", B.board_constants, c)
    assert "ADC3" in msg and "IN0-3" in msg and "IN10-13" in msg
    for ch in (4, 5, 6, 7, 8, 9, 14, 15):
        refused("adc.ch_vc", B.board_constants, with_overrides(cfg, adc={"ch_vc": ch}))
    for ch in (0, 13):              # free ADC3 channels (IN1-3 used by phase c, IN10 by Vdc, IN11/12 by a/b)
        assert B.board_constants(with_overrides(cfg, adc={"ch_vc": ch})).adc.units[2].channels[2] == ch


def test_adc_pin_used_twice(cfg):
    msg = refused("adc.ch_va", B.board_constants, with_overrides(cfg, adc={"ch_va": 8}))
    assert "PB0" in msg and "adc.ch_ia" in msg
    # same channel on two ADCs is the same pin
    refused("adc.ch_ib", B.board_constants, with_overrides(cfg, adc={"ch_ib": 8}))


def test_adc_pin_collides_with_tim1(cfg):
    c = with_overrides(cfg, board={"pwm_pins": "PE9,PE11,PE13,PE8,PB0,PE12"})
    assert "board.pwm_pins" in refused("adc.ch_ia", B.board_constants, c)
    c = with_overrides(cfg, board={"bkin_pin": "PA6"}, adc={"ch_va": 6})
    assert "board.bkin_pin" in refused("adc.ch_va", B.board_constants, c)


def test_adc_sample_time_too_long(cfg):
    c = with_overrides(cfg, adc={"sample_cycles": 480})
    refused("adc.sample_cycles", B.board_constants, c)
    # four ranks now: 84 cycles (4 x 96 / 21 MHz = 18.3 us) no longer fit half the 30 kHz period
    assert "18.29 us" in refused("adc.sample_cycles", B.board_constants, with_overrides(cfg, adc={"sample_cycles": 84}))
    smp = B.board_constants(with_overrides(cfg, adc={"sample_cycles": 56})).adc.units[2]
    assert smp.smpr2 == (3 << 3) | (3 << 6) | (3 << 9)


def test_vdc_channel(cfg):
    u1 = B.board_constants(with_overrides(cfg, adc={"ch_vdc": 13})).adc.units[0]
    assert u1.channels[3] == 13 and u1.pins[3] == "PC3"
    msg = refused("adc.ch_vdc", B.board_constants, with_overrides(cfg, adc={"ch_vdc": 8}))
    assert "PB0" in msg and "adc.ch_ia" in msg


# --- the enable input -----------------------------------------------------------------

def test_enable_pin_default(cfg):
    e = B.board_constants(cfg).enable
    assert (e.pin, e.port, e.index, e.active_high) == ("PD0", 3, 0, True)
    e = B.board_constants(with_overrides(cfg, board={"enable_pin": "pb10", "enable_active_high": False})).enable
    assert (e.pin, e.port, e.index, e.active_high) == ("PB10", 1, 10, False)


@pytest.mark.parametrize("pin, words", [
    ("PC0", "adc.ch_vdc"),          # the DC-link input
    ("PC1", "adc.ch_va"),           # an ADC input
    ("PE9", "board.pwm_pins"),      # a TIM1 output
    ("PE15", "board.bkin_pin"),     # BKIN
    ("PA13", "SWDIO"),              # the debug port
    ("PA14", "SWCLK"),
    ("PF0", "not a pin"),
    ("PD16", "not a pin"),
])
def test_enable_pin_refusals(cfg, pin, words):
    assert words in refused("board.enable_pin", B.board_constants, with_overrides(cfg, board={"enable_pin": pin}))


# --- TIM1 pins ------------------------------------------------------------------------

def test_tim1_pins_default(cfg):
    p = B.tim1_pins(cfg.board.pwm_pins, cfg.board.bkin_pin)
    assert p.pwm == ("PE9", "PE11", "PE13", "PE8", "PE10", "PE12") and p.bkin == "PE15"
    assert B.tim1_pins("PA8, PA9, PA10, PA7, PB14, PB15", "PB12").pwm[4] == "PB14"


@pytest.mark.parametrize("pins, bkin, field, words", [
    ("PE9,PE11,PE13", "PE15", "board.pwm_pins", "six pins"),
    ("PE10,PE11,PE13,PE8,PE10,PE12", "PE15", "board.pwm_pins", "PE10 cannot carry TIM1_CH1"),
    ("PE9,PE11,PE13,PE8,PE10,PX12", "PE15", "board.pwm_pins", "TIM1_CH3N"),
    ("PE9,PE11,PE13,PE8,PE10,PE12", "PE14", "board.bkin_pin", "TIM1_BKIN"),
])
def test_tim1_pin_refusals(pins, bkin, field, words):
    assert words in refused(field, B.tim1_pins, pins, bkin)


def test_port_masks(cfg):
    m = B.board_constants(cfg).port_masks()
    assert m["E"] == (0x3F00, 0) and m["A"] == (0, 0x000E)
    assert m["B"] == (0, 0x0003) and m["C"] == (0, 1 | (1 << 1) | (1 << 2) | (1 << 4) | (1 << 5))


# --- board_config.h -------------------------------------------------------------------

DEFINE = re.compile(r"^#define (\w+)\s+(\S+)\s+/\* (.+) \*/$")


def defines(text):
    out = {}
    for line in text.splitlines():
        if line.startswith("#define") and not line.startswith("#define BOARD_CONFIG_H"):
            m = DEFINE.match(line)
            assert m, f"uncommented or malformed: {line!r}"
            out[m.group(1)] = (m.group(2), m.group(3))
    return out


def test_render_values_and_comments(cfg):
    d = defines(H.render_board_config_h(cfg))
    assert d["PWM_ARR"][0] == "2800u" and "30000.000 Hz" in d["PWM_ARR"][1]
    assert d["TIM1_PSC"][0] == "0u" and d["TIM1_RCR"][0] == "1u"
    assert d["TIM1_BDTR_DTG"][0] == "0xBEu" and "1500.0 ns" in d["TIM1_BDTR_DTG"][1]
    assert d["TIM1_BDTR_BKP"][0] == "0u"
    assert (d["RCC_PLL_M"][0], d["RCC_PLL_N"][0], d["RCC_PLL_Q"][0]) == ("4u", "168u", "7u")
    assert d["FLASH_LATENCY_WS"][0] == "5u"
    assert d["ADC1_JSQR_VALUE"][0] == "0x00352DC8u" and "JL = 3" in d["ADC1_JSQR_VALUE"][1]
    assert (d["IWDG_PR_VALUE"][0], d["IWDG_RLR_VALUE"][0]) == ("0u", "79u")
    assert d["ISR_CYCLE_BUDGET"][0] == "5600u"
    assert d["BOARD_CONFIG_VERSION"][0] == f"{B.BOARD_CONFIG_VERSION}u"
    assert (d["ADC_RANK_I"][0], d["ADC_RANK_IG"][0], d["ADC_RANK_V"][0], d["ADC_RANK_VDC"][0]) == ("1u", "2u", "3u", "4u")
    assert (d["BOARD_ENABLE_PORT"][0], d["BOARD_ENABLE_PIN"][0], d["BOARD_ENABLE_ACTIVE_HIGH"][0]) == ("3u", "0u", "1u")
    assert "PD0" in d["BOARD_ENABLE_PIN"][1] and "pull-down" in d["BOARD_ENABLE_ACTIVE_HIGH"][1]


def test_render_bkin_active_high(cfg):
    d = defines(H.render_board_config_h(with_overrides(cfg, board={"bkin_active_high": True})))
    assert d["TIM1_BDTR_BKP"] == ("1u", "BKIN active high")


def test_render_reproducible_with_banner(cfg):
    a = H.render_board_config_h(cfg)
    b = H.render_board_config_h(load_config())
    assert a == b
    head = a.split("*/", 1)[0]
    assert "templates/board_config.h.jinja" in head and "<default>" in head
    assert "Do not edit by hand" in head
    assert not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", a)     # no time stamps
    assert a.endswith("#endif /* BOARD_CONFIG_H */\n")
    c = H.render_board_config_h(with_overrides(cfg, board={"dead_time_ns": 1000.0}))
    assert c != a


def test_template_is_strict():
    from pll_codegen.templating import template_environment
    env = template_environment()           # the environment render_board_config_h uses
    assert env.undefined is jinja2.StrictUndefined
    with pytest.raises(jinja2.UndefinedError):
        env.get_template(H.TEMPLATE).render(sections=[])


@pytest.mark.parametrize("cc", ["arm-none-eabi-gcc", "cc"])
def test_header_compiles(cfg, tmp_path, cc):
    if shutil.which(cc) is None:
        pytest.skip(f"{cc} not installed")
    (tmp_path / "board_config.h").write_text(H.render_board_config_h(cfg))
    src = tmp_path / "t.c"
    src.write_text('#include "board_config.h"\n'
                   "_Static_assert(PWM_ARR == 2800u, \"ARR\");\n"
                   "_Static_assert(TIM1_BDTR_DTG == 0xBEu, \"DTG\");\n"
                   "_Static_assert((ADC1_JSQR_VALUE >> 20) == 3u, \"JL\");\n"
                   "static const double f = PWM_FREQ_HZ; double g(void) { return f; }\n")
    subprocess.run([cc, "-std=c11", "-Wall", "-Wextra", "-Werror", "-fsyntax-only",
                    f"-I{tmp_path}", str(src)], check=True)
