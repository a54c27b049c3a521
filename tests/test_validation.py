"""Requirement R12 (docs/design.md, "Requirements"): every input of every command is checked
before any work.

Each class of bad input the hardening work found (not UTF-8, too deep, magnitudes that break
the numerics, absurd hardware, what the F407 cannot build, unstable gains, output
paths, a missing PIL) ends in exit 2 with one line naming the field, flag or file,
and in well under the time the work would take.
"""
import json
import math
import time

import pytest

from pll_codegen import cli
from pll_codegen.config import ConfigError, load_config, with_overrides
from pll_codegen.stability import (current_loop_radius, pll_loop_radius, propose_current_gains,
                                   propose_pll_gains)
from pll_codegen.validate import check_buildable

PAPER_CURRENT = "[current]\nkp_v_per_a = 1250.0\nki_v_per_as = 50000.0\n"


def refused(capsys, argv, field, fragment=None, seconds=10.0):
    """``main(argv)`` exits 2 within ``seconds`` (imports included; the work takes 20 s and more) with one line starting with ``field = ``."""
    t0 = time.perf_counter()
    rc = cli.main(argv)
    wall = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and err.startswith(f"pll-codegen: error: {field} = "), err
    if fragment:
        assert fragment in err, err
    assert wall < seconds, f"refused only after {wall:.1f} s"
    return err


def conf(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return str(p)


# --- files that are not what they claim ------------------------------------------------

@pytest.mark.parametrize("data, fragment", [
    ("[plant]\nlg_h = 0.3 # caf\u00e9\n".encode("latin-1"), "not UTF-8 text (byte 0xe9"),
    (bytes(range(256)) * 4, "not UTF-8 text"),
    (b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested too deeply"),
    (b"a = " + b"{b = " * 3000 + b"1" + b"}" * 3000 + b"\n", "nested too deeply"),
    (b"\x00\x01\x02", "TOML syntax error"),
])
def test_unreadable_config_names_the_file(tmp_path, capsys, data, fragment):
    refused(capsys, ["config", "show", "--config", conf(tmp_path, data)], "--config", fragment)


def test_endless_or_huge_files_are_refused(tmp_path, capsys):
    refused(capsys, ["config", "show", "--config", "/dev/zero"], "--config", "larger than 1 MiB")
    big = conf(tmp_path, b"# " + b"x" * (1 << 20) + b"\n")
    refused(capsys, ["sim", "--scenario", big], "--scenario", "larger than 1 MiB")


def test_utf8_bom_is_accepted(tmp_path, capsys):
    p = conf(tmp_path, b"\xef\xbb\xbf[plant]\nlg_h = 0.3\n")
    assert load_config(p).plant.lg_h == 0.3
    assert cli.main(["config", "show", "--config", p]) == 0


def test_folder_as_config_and_scenario(tmp_path, capsys):
    refused(capsys, ["config", "show", "--config", str(tmp_path)], "--config", "cannot read")
    refused(capsys, ["sim", "--scenario", str(tmp_path)], "--scenario")


def test_scenario_files_get_the_same_treatment(tmp_path, capsys):
    refused(capsys, ["sim", "--scenario", conf(tmp_path, b"name = \"\xe9\"\n", "s.toml")], "--scenario",
            "not UTF-8")
    refused(capsys, ["sim", "--scenario", conf(tmp_path, b"a = " + b"[" * 5000, "s.toml")], "--scenario",
            "nested too deeply")
    refused(capsys, ["sim", "--scenario", "paper_p_stp"], "--scenario", "did you mean paper_p_step?")


# --- magnitudes and absurd values ------------------------------------------------------

@pytest.mark.parametrize("text, field", [
    ("[plant]\nl_h = 1e308\n", "plant.l_h"),
    ("[plant]\nl_h = 1e-300\n", "plant.l_h"),
    ("[plant]\nl_h = 1000.0\n", "plant.l_h"),
    ("[plant]\nc_f = 1.0\n", "plant.c_f"),
    ("[plant]\nrg_ohm = 1e6\n", "plant.rg_ohm"),
    ("[converter]\nvdc_v = 1e308\n", "converter.vdc_v"),
    ("[startup]\nlost_lock_s = 1e9\n", "startup.lost_lock_s"),
    ("[grid]\nvg_v = 1e-300\n", "grid.vg_v"),
    ("[grid]\nf_hz = 5.0\n", "grid.f_hz"),
    ("[adc]\nbits = 16\n", "adc.bits"),
    ("[adc]\nbits = 10\n", "adc.bits"),
    ("[adc]\nvref_v = 5.0\n", "adc.vref_v"),
    ("[board]\nsysclk_hz = 1.0\n", "board.sysclk_hz"),
    ("[current_sensor]\nprimary_turns = 1000000\n", "current_sensor.primary_turns"),
    ("[pll]\nkp = nan\n", "pll.kp"),
    ("[ls]\nbeta = inf\n", "ls.beta"),
    ("[ls]\nbeta = 90000.0\n", "ls.beta"),          # 1 - exp(-beta Ts) must be a Q32 factor below 1/2
    ("[grid]\nvg_v = 3e4\n", "grid.vg_v"),          # 1.5 vg in Q16 must fit an int32
])
def test_absurd_values_name_their_field(tmp_path, capsys, text, field):
    refused(capsys, ["config", "show", "--config", conf(tmp_path, text)], field)


@pytest.mark.parametrize("text, field, fragment", [
    ("[protection]\nv_max_v = 1e5\n", "protection.v_max_v", "the voltage channel measures at most"),
    ("[current_sensor]\nprimary_turns = 100\n", "current_sensor.primary_turns", "150 A-turn range"),
    ("[reference]\np_ref_w = 5000.0\n", "reference.p_ref_w", ""),
    ("[plant]\nl_h = 1.0\n", "converter.vdc_v", "beyond the modulator's reach"),
])
def test_what_the_hardware_cannot_do_is_refused_by_generate(tmp_path, capsys, text, field, fragment):
    refused(capsys, ["generate", "--config", conf(tmp_path, text), "--out", str(tmp_path / "g")], field, fragment)
    assert not (tmp_path / "g").exists()


def test_scenario_amplitude_too_small(tmp_path, capsys):
    s = ("name = \"x\"\nduration = 0.05\np_ref = 600.0\n[grid]\nfrequency = 50.0\namplitude = 1e-300\n")
    refused(capsys, ["sim", "--scenario", conf(tmp_path, s, "s.toml"), "--out", str(tmp_path / "o")],
            "grid.amplitude")
    s2 = s.replace("1e-300", "310.0") + "[[event]]\nt = 0.01\ngrid_amplitude = 1e-300\n"
    refused(capsys, ["sim", "--scenario", conf(tmp_path, s2, "s2.toml")], "event[0].grid_amplitude")


def test_the_defaults_and_the_tested_variants_pass():
    cfg = load_config()
    check_buildable(cfg)
    check_buildable(with_overrides(cfg, grid={"f_hz": 60.0}))
    for k in (0.5, 1.0, 1.5):
        check_buildable(with_overrides(cfg, plant={"lg_h": 0.282 * k, "rg_ohm": 12.8 * k}))
    assert (cfg.pll.kp, cfg.pll.ki) == (200.0, 5000.0)


# --- gains ---------------------------------------------------------------------------

@pytest.mark.parametrize("cmd", [["generate"], ["firmware"], ["bench"], ["report"], ["battery"], ["demo"],
                                 ["sim", "--scenario", "paper_p_step"]])
def test_papers_current_gains_refused_with_a_valid_proposal(tmp_path, capsys, cmd):
    err = refused(capsys, [*cmd, "--config", conf(tmp_path, PAPER_CURRENT), "--out", str(tmp_path / "o")],
                  "current.kp_v_per_a", "spectral radius 2.096")
    assert not (tmp_path / "o").exists()
    kp = float(err.split("try kp_v_per_a = ")[1].split(",")[0])
    ki = float(err.split("ki_v_per_as = ")[-1].strip())
    fixed = with_overrides(load_config(), current={"kp_v_per_a": kp, "ki_v_per_as": ki})
    check_buildable(fixed)                                 # the proposal itself passes every check


@pytest.mark.parametrize("overrides", [{"plant": {"l_h": 1e-5}}, {"plant": {"rg_ohm": 1000.0, "lg_h": 10.0}},
                                       {"plant": {"lg_h": 1e-5, "rg_ohm": 0.0}}])
def test_current_proposal_is_stable_and_positive(overrides):
    cfg = with_overrides(load_config(), **overrides)
    kp, ki = propose_current_gains(cfg)
    assert kp > 0 and ki > 0 and current_loop_radius(cfg, kp, ki) < 1.0
    with_overrides(cfg, current={"kp_v_per_a": kp, "ki_v_per_as": ki})   # inside the schema's bounds


def test_unstable_pll_gains_get_a_stable_proposal(tmp_path, capsys):
    err = refused(capsys, ["generate", "--config", conf(tmp_path, "[pll]\nkp = 1e5\nki = 1e8\n"),
                           "--out", str(tmp_path / "o")], "pll.kp", "try kp = ")
    cfg = with_overrides(load_config(), pll={"kp": 1e5, "ki": 1e8})
    kp, ki = propose_pll_gains(cfg)
    assert f"try kp = {kp:g}, ki = {ki:g}" in err and pll_loop_radius(cfg, kp, ki) < 1.0


@pytest.mark.parametrize("scale", ["inf", "-inf", "nan", "0", "-1", "1e300", "1e-300"])
def test_pll_gain_scale_blames_the_flag(capsys, scale):
    refused(capsys, ["stability", f"--pll-gain-scale={scale}"], "--pll-gain-scale")


# --- output paths ----------------------------------------------------------------------

@pytest.mark.parametrize("cmd", [["sim", "--scenario", "paper_p_step"], ["generate"], ["firmware"], ["battery"],
                                 ["report"], ["demo"]])
def test_out_that_is_a_file(tmp_path, capsys, cmd):
    f = tmp_path / "file"
    f.write_text("keep")
    refused(capsys, [*cmd, "--out", str(f)], "--out", "not a folder")
    refused(capsys, [*cmd, "--out", str(f / "sub")], "--out", "is a file, not a folder")
    assert f.read_text() == "keep"


@pytest.mark.parametrize("cmd", [["sim", "--scenario", "paper_p_step"], ["generate"], ["firmware"], ["battery"],
                                 ["report"], ["demo"], ["bench"]])
def test_out_with_a_nul_byte(tmp_path, capsys, cmd):
    """Found by the long fuzz run: Path.resolve raised ValueError for firmware --out."""
    refused(capsys, [*cmd, "--out", "x\x00y"], "--out", "NUL")


def test_out_that_cannot_be_created(capsys):
    """Found by the long fuzz run: /proc passes os.access for root, mkdir then failed in demo."""
    for cmd in (["demo"], ["generate"], ["sim", "--scenario", "paper_p_step"], ["battery"]):
        refused(capsys, [*cmd, "--out", "/proc/pllc/x"], "--out", "cannot create the folder")


def test_usage_error_with_a_newline_in_an_argument_is_one_line(capsys):
    assert cli.main(["scenarios", "--out", "dir\nname"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "dir\\nname" in err


def test_bench_out_that_is_a_folder_or_under_a_file(tmp_path, capsys):
    refused(capsys, ["bench", "--out", str(tmp_path)], "--out", "is a folder")
    f = tmp_path / "file"
    f.write_text("keep")
    refused(capsys, ["bench", "--out", str(f / "x.json")], "--out", "not a folder")


# --- the PIL's packages ----------------------------------------------------------------

@pytest.mark.parametrize("argv", [["sim", "--scenario", "paper_p_step", "--controller", "pil"],
                                  ["sim", "--scenario", "paper_p_step", "--controller", "pil-isr"],
                                  ["bench"], ["report", "--controllers", "pil"]])
def test_pil_missing_is_a_message_not_a_traceback(monkeypatch, tmp_path, capsys, argv):
    import host_sim.pil
    monkeypatch.setattr(host_sim.pil, "pil_missing", lambda: "PIL needs unicorn and pyelftools (test)")
    err = refused(capsys, [*argv, "--out", str(tmp_path / "o")], "--controller" if argv[0] == "sim" else
                  ("bench" if argv[0] == "bench" else "--controllers"), "PIL needs unicorn")
    assert "Traceback" not in err


# --- keys, arguments, help ---------------------------------------------------------------

@pytest.mark.parametrize("text, field, fragment", [
    ("[plant]\nl_hh = 1.0\n", "plant.l_hh", "did you mean plant.l_h?"),
    ("[plnat]\nl_h = 1.0\n", "plnat", "did you mean plant?"),
    ("[current]\nkp_v_a = 1.0\n", "current.kp_v_a", "did you mean current.kp_v_per_a?"),
    ("[plant]\nzzz = 1.0\n", "plant.zzz", "expected one of l_h, r_ohm"),
])
def test_unknown_keys_get_a_suggestion(tmp_path, capsys, text, field, fragment):
    refused(capsys, ["config", "show", "--config", conf(tmp_path, text)], field, fragment)


def test_keys_with_control_characters_stay_on_one_line(tmp_path, capsys):
    err = capsys.readouterr().err
    assert cli.main(["config", "show", "--config", conf(tmp_path, '[plant]\n"a\\nb\\u2028c" = 1\n')]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "plant.a\\nb" in err


def test_usage_errors_are_one_line(capsys):
    for argv in (["sim"], ["sim", "--scenario", "x", "--controller", "gpu"], ["nope"], [], ["sim", "--decimate", "x"]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("pll-codegen: error: ")


def test_every_flag_has_help(capsys):
    parser = cli.build_parser()
    subs = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"][0]
    seen = 0
    for name, sp in subs.choices.items():
        assert sp.description, name
        for sub in [sp] + [p for a in sp._actions if a.__class__.__name__ == "_SubParsersAction"
                           for p in a.choices.values()]:
            for a in sub._actions:
                assert a.help, (name, a.dest)
                seen += 1
        assert cli.main([name, "--help"]) == 0
        out = capsys.readouterr().out
        assert "default" in out or name in ("scenarios", "config"), name
    assert seen > 40
    assert cli.main(["--help"]) == 0 and "``" not in capsys.readouterr().out


# --- sim with a sensor_offset event (TypeError in _print_metrics) -------------------------

def test_sim_with_a_sensor_offset_event_prints_its_summary(tmp_path, capsys):
    s = ("name = \"offset\"\nduration = 0.05\np_ref = 600.0\n[grid]\nfrequency = 50.0\namplitude = 310.2687\n"
         "[[event]]\nt = 0.03\nsensor_offset = { channel = \"va\", value = 1.0 }\n"
         "[[event]]\nt = 0.04\nharmonics = [[5, 5.0]]\n[[event]]\nt = 0.045\nsensor_stuck = \"ia\"\n")
    out = tmp_path / "o"
    assert cli.main(["sim", "--scenario", conf(tmp_path, s, "s.toml"), "--controller", "float", "--out", str(out),
                     "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "sensor_offset = (va, 1)" in text and "harmonics = ((5, 5))" in text and "sensor_stuck = ia" in text
    m = json.loads((out / "metrics.json").read_text())
    assert [e["kind"] for e in m["events"]] == ["start", "sensor_offset", "harmonics", "sensor_stuck"]
    assert math.isfinite(m["final"]["phi_err_deg"])


# --- progress: on a terminal, not in a log -------------------------------------------------

def test_range_analysis_is_announced_on_a_terminal_only(tmp_path, capsys, monkeypatch):
    """With --analyse, a configuration its range file does not hold is analysed: said on a
    terminal, quiet in a log (the analysis is stubbed: it starts where the stub raises)."""
    import pll_codegen.ranges

    class Stop(Exception):
        pass

    def stop(*_a, **_k):
        raise Stop()
    monkeypatch.setattr(pll_codegen.ranges, "analyse", stop)
    c = conf(tmp_path, "[reference]\np_ref_w = 612.345\n")          # a configuration never analysed
    argv = ["generate", "--config", c, "--out", str(tmp_path / "g"), "--analyse"]
    with pytest.raises(Stop):
        cli.main(argv)
    assert capsys.readouterr().err == ""                           # not a terminal: quiet
    monkeypatch.setattr(cli, "_tty", lambda: True)
    with pytest.raises(Stop):
        cli.main(argv)
    assert "computing the signal ranges for this configuration (about 40 s" in capsys.readouterr().err


def test_bench_reports_its_stages(monkeypatch):
    import pll_codegen.bench as bench
    import host_sim.runner

    class Stop(Exception):
        pass
    said = []

    def stop(*_a, **_k):
        raise Stop()
    monkeypatch.setattr(host_sim.runner, "run_scenario", stop)
    with pytest.raises(Stop):
        bench.run_bench(load_config(), progress=said.append, echo=None)
    assert said == ["bench: float controller, 2.5 s of paper_vg_step..."]
