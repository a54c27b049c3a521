"""Requirement R12 (docs/design.md, "Requirements"): nothing from an input reaches generated C,
a Makefile or a shell unescaped.

A file name is an input: the configuration's path goes into the banner of every
generated file, and ``firmware --out`` becomes make's BUILD folder.
"""
import shutil
import subprocess

import pytest

from pll_codegen import cli
from pll_codegen.config import ConfigError, load_config
from pll_codegen.emit import GENERATED_FILES, comment_safe_name, render_sources
from pll_codegen.firmware_build import build_firmware, check_make_path
from pll_codegen.quantise import params_for

#: path components: the first ends the banner comment ("evil*" + "/"), the second is C code
#: (a constructor that runs a shell command), the third reopens a comment ("/" + "*...")
PARTS = ("evil*", '\n__attribute__((constructor)) static void pwn(void) { system("touch PWNED"); }\n',
         "*c.toml")


@pytest.fixture(scope="module")
def crafted_cfg(tmp_path_factory):
    d = tmp_path_factory.mktemp("inj").joinpath(*PARTS[:2])
    d.mkdir(parents=True)
    p = d / PARTS[2]
    p.write_text("[plant]\nlg_h = 0.282\n")
    cfg = load_config(p)
    assert "*/" in cfg.source and "\n" in cfg.source
    return cfg


def test_crafted_config_name_cannot_leave_the_banner(crafted_cfg):
    files = render_sources(crafted_cfg, params_for(crafted_cfg))
    assert set(files) == set(GENERATED_FILES)
    for name, text in files.items():
        banner, _, rest = text.partition("*/")
        assert "Do not edit by hand" in banner, name       # the first comment end is the banner's own
        assert "constructor" not in rest and "PWNED" not in rest, name
        assert "name sanitised, sha256" in banner, name     # the reader learns the name was changed


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no host gcc")
def test_preprocessor_sees_no_injected_token(crafted_cfg, tmp_path):
    """gcc's own comment stripping (no includes expanded) leaves nothing of the name."""
    files = render_sources(crafted_cfg, params_for(crafted_cfg))
    for name, text in files.items():
        src = tmp_path / name
        src.write_text(text)
        r = subprocess.run(["gcc", "-fpreprocessed", "-E", "-x", "c", str(src)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert "constructor" not in r.stdout and "PWNED" not in r.stdout and "evil" not in r.stdout, name


def test_sil_build_of_a_crafted_name_runs_nothing(crafted_cfg, tmp_path, monkeypatch):
    """The path the hardening work found: cffi compiled the banner's payload into the host process."""
    pytest.importorskip("cffi")
    from host_sim.sil import build_controller
    monkeypatch.chdir(tmp_path)
    build_controller(crafted_cfg)
    assert not (tmp_path / "PWNED").exists()


def test_generate_with_a_crafted_name_writes_safe_files(crafted_cfg, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "gen"
    assert cli.main(["generate", "--config", crafted_cfg.source, "--out", str(out), "--analyse"]) == 0
    for name in GENERATED_FILES:
        text = (out / name).read_text()
        assert "constructor" not in text.partition("*/")[2]
    assert not (tmp_path / "PWNED").exists()


@pytest.mark.parametrize("name", ["a*/b", "a\nb", "a\\", "\u00e9", "x" * 300, "a\x00b"])
def test_comment_safe_name_keeps_only_safe_characters(name):
    s = comment_safe_name(name)
    assert "*/" not in s and "\n" not in s and "\\" not in s and s.isascii() and len(s) < 140
    assert "sha256" in s


def test_comment_safe_name_leaves_ordinary_names():
    assert comment_safe_name("<default>") == "<default>"
    assert comment_safe_name("/home/u/conf-1.toml") == "/home/u/conf-1.toml"


@pytest.mark.parametrize("out", ["x$(shell touch PWNED)", "x`touch PWNED`", "a b", "a;touch PWNED",
                                 "x$$(touch PWNED)", "a#b", "a'b", "a\"b", "a\nb"])
def test_firmware_out_make_cannot_expand(out, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["firmware", "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("pll-codegen: error: --out = ")
    assert "make cannot take this path literally" in err
    assert not (tmp_path / "PWNED").exists()
    assert list(tmp_path.iterdir()) == []                # refused before any work: nothing written


def test_build_firmware_checks_its_root(tmp_path):
    with pytest.raises(ConfigError) as ei:
        build_firmware(load_config(), tmp_path / "x$(shell touch PWNED)")
    assert ei.value.field == "--out"
    assert check_make_path(tmp_path / "ok-1.2_x+y") == tmp_path / "ok-1.2_x+y"


def test_firmware_cache_root_from_the_environment_is_checked(tmp_path, monkeypatch):
    monkeypatch.setenv("PLLC_BUILD_DIR", str(tmp_path / "c $(shell touch PWNED)"))
    with pytest.raises(ConfigError) as ei:
        build_firmware(load_config())
    assert "PLLC_BUILD_DIR" in ei.value.field
    assert not (tmp_path / "PWNED").exists()
