"""The range file: the range analysis's result, kept beside the configuration and checked.

The commands read it and never simulate unasked; a stale file is refused with what
changed (configuration fields, the analysis's sources). The analysis is stubbed
wherever these tests reach it: it must not run (or, with --analyse, is counted).
"""
from __future__ import annotations

import dataclasses
import shutil
import tomllib

import pytest

from pll_codegen import cli, range_file, ranges
from pll_codegen.config import load_config, with_overrides
from pll_codegen.range_file import RangeFile, RangesUnavailable, default_path, formats_for
from pll_codegen.ranges import IRRELEVANT_FIELDS, analysis_key, relevant_config

SHIPPED = default_path(load_config())


class Simulated(Exception):
    """The range analysis was reached."""


class _Calls(list):
    """The configurations ``ranges.analyse`` was called with; it raises until :meth:`allow`."""
    allowed = False

    def allow(self) -> None:
        self.allowed = True


@pytest.fixture
def no_simulation(monkeypatch):
    """The analysis and its simulation raise :class:`Simulated` (until ``allow()``, after which
    ``ranges.analyse`` gives the default's formats); the opt-in of the test session is off."""
    calls = _Calls()
    formats = RangeFile.load(SHIPPED).entries[0].formats

    def analyse(cfg, use_cache=True):
        calls.append(cfg)
        if not calls.allowed:
            raise Simulated()
        return dict(formats)
    monkeypatch.setattr(ranges, "analyse", analyse)
    monkeypatch.setattr(ranges, "simulate_ranges", lambda *a, **k: (_ for _ in ()).throw(Simulated()))
    monkeypatch.setattr(range_file, "_ANALYSE_WHEN_MISSING", False)
    return calls


def _config(tmp_path, text="", name="my.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("pll-codegen: error: "), err
    return err


# --- the shipped file -------------------------------------------------------------------------

def test_the_shipped_range_file_is_fresh(capsys):
    """The committed file matches the default configuration, the configurations its commands
    derive, and the analysis's sources; when this fails: `pll-codegen ranges --write`."""
    rc = cli.main(["ranges", "--check"])
    assert rc == 0, capsys.readouterr().out
    # itself, two grid strengths, two battery cases, the battery's adaptive PLL with the
    # positive-sequence filter and at the common bandwidth, each on the configuration and on
    # those two cases
    assert "fresh (14 configurations)" in capsys.readouterr().out


def test_the_shipped_range_file_is_readable_toml():
    text = SHIPPED.read_text()
    data = tomllib.loads(text)
    assert data["version"] == 1 and data["configuration"] == "<default>"
    assert data["config"]["plant.lg_h"] == 0.282 and data["config"]["pll.kind"] == "adaptive_atan"
    assert set(data["sources"]) >= {"pll_codegen/model.py", "host_sim/plant.py", "host_sim/closed_loop.py",
                                    "pll_codegen/data/scenarios/paper_vg_step.toml"}
    names = [d["name"] for d in data["design"]]
    assert names[0] == "configuration" and "envelope strength x0.5" in names
    assert data["design"][0]["overrides"] == {}
    assert data["design"][0]["signals"]["i"]["frac"] == 26
    assert "# Q5.26 [A], derived" in text


# --- the commands use it and never simulate unasked ---------------------------------------

def test_generate_takes_the_formats_from_the_file(no_simulation, tmp_path, capsys):
    assert cli.main(["generate", "--out", str(tmp_path / "g")]) == 0
    assert not no_simulation
    assert "PLLC_F_I" in (tmp_path / "g" / "pllc_params.h").read_text()


def test_a_missing_file_is_refused_with_the_command_to_run(no_simulation, tmp_path, capsys):
    c = _config(tmp_path, "[plant]\nlg_h = 0.3\n")
    assert cli.main(["generate", "--config", str(c), "--out", str(tmp_path / "g")]) == 2
    err = _one_line_error(capsys)
    assert "my.ranges.toml" in err and "does not exist" in err
    assert f"pll-codegen ranges --config {c} --write" in err and "--analyse" in err
    assert not no_simulation


def test_a_stale_configuration_names_the_fields(no_simulation, tmp_path, capsys):
    c = _config(tmp_path, "[plant]\nlg_h = 0.3\n[ls]\nalpha = 700.0\n[board]\ndead_time_ns = 1000.0\n")
    shutil.copy(SHIPPED, tmp_path / "my.ranges.toml")        # the default's: lg_h and alpha differ
    for cmd in (["generate", "--out", str(tmp_path / "g")], ["sim", "--scenario", "paper_p_step", "--controller",
                                                              "sil", "--out", str(tmp_path / "s")]):
        assert cli.main([*cmd, "--config", str(c)]) == 2
        err = _one_line_error(capsys)
        assert "holds no analysis of this configuration" in err
        assert "plant.lg_h = 0.3 (the file: 0.282)" in err and "ls.alpha = 700.0 (the file: 600.0)" in err
        assert "dead_time_ns" not in err                    # not a field the ranges depend on
    assert not no_simulation


def test_a_flag_that_changes_the_analysis_says_so(no_simulation, tmp_path, capsys):
    assert cli.main(["sim", "--scenario", "paper_p_step", "--controller", "sil", "--pll-gain-scale", "0.55",
                     "--out", str(tmp_path / "s")]) == 2
    err = _one_line_error(capsys)
    assert "pll.kp = 110.00000000000001 (the file: 200.0)" in err
    assert "--pll-gain-scale changes the configuration" in err and "--analyse" in err
    # --pll does not: the observer's formats are those of the adaptive PLL whatever runs
    design = cli._design(cli.build_parser().parse_args(["sim", "--scenario", "paper_p_step", "--pll",
                                                        "conventional"]), with_overrides(
        load_config(), pll={"kind": "conventional_atan"}))
    assert design.formats == RangeFile.load(SHIPPED).entries[0].formats
    assert not no_simulation


def test_stale_sources_are_named(no_simulation, tmp_path, capsys):
    f = tmp_path / "r.toml"
    f.write_text(SHIPPED.read_text().replace('"pll_codegen/model.py" = "', '"pll_codegen/model.py" = "0', 1))
    assert cli.main(["generate", "--ranges", str(f), "--out", str(tmp_path / "g")]) == 2
    err = _one_line_error(capsys)
    assert err.startswith(f"pll-codegen: error: --ranges = '{f}': is stale") and "pll_codegen/model.py changed" in err
    assert cli.main(["ranges", "--ranges", str(f), "--check"]) == 1
    assert "pll_codegen/model.py changed" in capsys.readouterr().out
    assert not no_simulation


def test_not_a_range_file(no_simulation, tmp_path, capsys):
    for text in ("version = 1\n", "a = [", "version = 7\n"):
        f = tmp_path / "r.toml"
        f.write_text(text)
        assert cli.main(["generate", "--ranges", str(f), "--out", str(tmp_path / "g")]) == 2
        assert "--ranges = " in _one_line_error(capsys)


def test_analyse_is_the_opt_in(no_simulation, tmp_path, capsys):
    c = _config(tmp_path, "[reference]\np_ref_w = 612.345\n")
    no_simulation.allow()
    assert cli.main(["generate", "--config", str(c), "--out", str(tmp_path / "g"), "--analyse"]) == 0
    assert [x.reference.p_ref_w for x in no_simulation] == [612.345]


def test_ranges_write_then_check(no_simulation, tmp_path, capsys):
    """--write analyses the configuration and what its commands derive (the analysis stubbed
    here), --check then passes, and a changed field makes it fail naming the field."""
    c = _config(tmp_path, "[pll]\nkp = 150.0\n")
    no_simulation.allow()
    assert cli.main(["ranges", "--config", str(c), "--write", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "| i | A | derived |" in out and f"wrote {tmp_path / 'my.ranges.toml'}" in out
    rf = RangeFile.load(tmp_path / "my.ranges.toml")
    assert [e.name for e in rf.entries] == ["configuration", "envelope strength x0.5", "envelope strength x1.5",
                                            "battery offset_1V_va_uncalibrated", "battery offset_1V_va_no_dc_block",
                                            "battery adaptive + PSC (Kp 150, Ki 5000)",
                                            "battery offset_1V_va_uncalibrated, adaptive + PSC (Kp 150, Ki 5000)",
                                            "battery offset_1V_va_no_dc_block, adaptive + PSC (Kp 150, Ki 5000)",
                                            "battery adaptive + Zg (Kp 150, Ki 5000)",
                                            "battery offset_1V_va_uncalibrated, adaptive + Zg (Kp 150, Ki 5000)",
                                            "battery offset_1V_va_no_dc_block, adaptive + Zg (Kp 150, Ki 5000)",
                                            "battery adaptive 20 Hz",
                                            "battery offset_1V_va_uncalibrated, adaptive 20 Hz",
                                            "battery offset_1V_va_no_dc_block, adaptive 20 Hz",
                                            # the baselines, analysed as the default adaptive PLL (kp 200)
                                            "battery SRF 20 Hz", "battery offset_1V_va_uncalibrated, SRF 20 Hz",
                                            "battery offset_1V_va_no_dc_block, SRF 20 Hz"]
    assert rf.entries[1].overrides == {"plant.lg_h": 0.141, "plant.rg_ohm": 6.4}
    assert rf.entries[3].overrides == {"startup.calibrate": False}
    assert rf.config["pll.kp"] == 150.0
    assert rf.entries[5].overrides == {"ls.psc_rad_s": 200.0}
    assert rf.entries[8].overrides == {"zg.estimate": True}
    assert rf.entries[11].overrides == {"pll.bandwidth_hz": 20.0}     # stability.common_bandwidth_hz
    assert rf.entries[14].overrides == {"pll.kp": 200.0}
    assert len(no_simulation) == 17
    assert cli.main(["ranges", "--config", str(c), "--check"]) == 0
    capsys.readouterr()
    # the file serves the command itself and the configurations it derives
    assert cli.main(["generate", "--config", str(c), "--out", str(tmp_path / "g")]) == 0
    c.write_text("[pll]\nkp = 160.0\n")
    assert cli.main(["ranges", "--config", str(c), "--check"]) == 1
    assert "pll.kp = 160.0 (the file: 150.0)" in capsys.readouterr().out
    assert rf.entries[5].overrides == {"ls.psc_rad_s": 200.0}
    assert rf.entries[8].overrides == {"zg.estimate": True}
    assert rf.entries[11].overrides == {"pll.bandwidth_hz": 20.0}     # stability.common_bandwidth_hz
    assert rf.entries[14].overrides == {"pll.kp": 200.0}
    assert len(no_simulation) == 17


def test_ranges_prints_the_file_without_simulating(no_simulation, capsys):
    assert cli.main(["ranges"]) == 0
    out = capsys.readouterr().out
    assert "| fz | V/H | simulated |" in out and "(from the range file" in out
    assert not no_simulation


# --- the library -------------------------------------------------------------------------------

def test_library_callers_opt_in_or_pass_the_formats(no_simulation):
    from pll_codegen.quantise import params_for
    cfg = with_overrides(load_config(), reference={"p_ref_w": 612.345})
    with pytest.raises(RangesUnavailable, match="holds no analysis of this configuration"):
        params_for(cfg)
    formats = RangeFile.load(SHIPPED).entries[0].formats
    assert params_for(cfg, ranges=formats).formats == formats
    assert params_for(cfg) is params_for(cfg, ranges=formats)          # kept for the configuration
    made = dataclasses.replace(load_config(), source="<dict>")          # a configuration made in memory
    with pytest.raises(RangesUnavailable, match="not a file"):
        formats_for(made)
    no_simulation.allow()
    assert formats_for(made, analyse=True) == formats and len(no_simulation) == 1
    assert not no_simulation[0].source.endswith(".toml")


def test_relevant_fields_and_the_key():
    cfg = load_config()
    rel = relevant_config(cfg)
    assert not set(rel) & set(IRRELEVANT_FIELDS)
    assert rel["pll.kind"] == "adaptive_atan"
    conv = with_overrides(cfg, pll={"kind": "conventional_atan"})
    assert relevant_config(conv) == rel and analysis_key(conv) == analysis_key(cfg)
    assert analysis_key(with_overrides(cfg, plant={"lg_h": 0.3})) != analysis_key(cfg)
    assert analysis_key(with_overrides(cfg, board={"dead_time_ns": 1000.0})) == analysis_key(cfg)


#: a valid other value for every field the analysis is said not to depend on
OTHER = {
    "reference.q_max_var": 50.0,
    "board.dead_time_ns": 1000.0, "board.bkin_active_high": True, "board.iwdg_timeout_ms": 20.0,
    "board.pwm_pins": "PA8,PA9,PA10,PB13,PB14,PB15", "board.bkin_pin": "PB12", "adc.sample_cycles": 28,
    "adc.ch_ia": 9, "adc.ch_ib": 8, "adc.ch_ic": 2, "adc.ch_iga": 15, "adc.ch_igb": 14, "adc.ch_igc": 1,
    "adc.ch_va": 12, "adc.ch_vb": 11, "adc.ch_vc": 0,
    "budget.isr_instructions_max": 1200, "budget.isr_instructions_aim": 700,
    "budget.isr_instructions_bound_max": 1400, "budget.cpu_load_max_pct": 50.0,
    "budget.flash_bytes_max": 500000, "budget.ram_bytes_max": 100000,
    "adc.ch_vdc": 13, "board.enable_pin": "PD1", "board.enable_active_high": False,
    "board.link_usart": "USART3", "board.link_tx_pin": "PD8", "board.link_rx_pin": "PD9", "board.link_baud": 115200,
    "vdc_sensor.r_top_ohm": 3e6, "vdc_sensor.r_bottom_ohm": 1.2e3, "vdc_sensor.amc_input_ohm": 20e3,
    "vdc_sensor.amc_gain": 8.0, "vdc_sensor.amc_linear_v": 0.24, "vdc_sensor.amc_clip_v": 0.3,
    "vdc_sensor.diffamp_gain": 1.2, "vdc_sensor.offset_v": 0.25,
    "protection.preset": "en50549-1", "protection.ov1_pu": 1.13, "protection.ov1_s": 2.0, "protection.ov2_pu": 1.2,
    "protection.ov2_s": 0.1, "protection.uv1_pu": 0.75, "protection.uv1_s": 2.0, "protection.uv2_pu": 0.45,
    "protection.uv2_s": 0.1, "protection.of1_hz": 2.0, "protection.of1_s": 2.0, "protection.of2_hz": 2.3,
    "protection.of2_s": 0.1, "protection.uf1_hz": 3.0, "protection.uf1_s": 2.0, "protection.uf2_hz": 3.2,
    "protection.uf2_s": 0.1, "protection.rocof_hz_s": 4.0, "protection.rocof_s": 0.4,
    "protection.rocof_window_s": 0.2, "protection.v_meas_s": 0.01, "protection.f_meas_s": 0.03,
    "protection.i_sum_a": 0.5, "protection.i_sum_s": 0.003, "protection.offset_window_lsb": 120.0,
}


def test_the_fields_left_out_do_not_change_a_run():
    """Every field of IRRELEVANT_FIELDS changed at once: the float model's signals in closed
    loop (what the analysis records), step for step, are the same."""
    from host_sim.closed_loop import run_closed_loop
    from pll_codegen.model import FloatController
    from pll_codegen.scenario import load_scenario
    assert set(OTHER) == set(IRRELEVANT_FIELDS)
    from pll_codegen.config import GRID_CODE_FIELDS
    base = load_config()
    scn = dataclasses.replace(load_scenario("paper_p_step"), duration=0.06)

    def signals(cfg):
        seen = []
        run_closed_loop(cfg, scn, FloatController(cfg, scn.p_ref), probe=lambda c: seen.append(
            {k: list(v) for k, v in c.sig.items()}))
        return seen
    want = signals(base)
    # a named preset replaces the stage fields (setting both is refused): two runs, one with
    # the stages changed, one with the preset
    stage_keys = {f"protection.{f}" for f in GRID_CODE_FIELDS}
    for left_out in ({"protection.preset"}, stage_keys):
        over: dict = {}
        for k, v in OTHER.items():
            if k in left_out:
                continue
            sec, name = k.split(".")
            assert getattr(getattr(base, sec), name) != v
            over.setdefault(sec, {})[name] = v
        assert signals(with_overrides(base, **over)) == want, left_out
