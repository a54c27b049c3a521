"""One digest, one banner and one cache root for everything generated or cached."""
from __future__ import annotations

import re
from pathlib import Path

from pll_codegen.config import config_to_toml, load_config, with_overrides
from pll_codegen.emit import render_sources
from pll_codegen.provenance import banner, cache_dir, config_digest
from pll_codegen.quantise import params_for

DIGEST = re.compile(r"sha256 of the effective configuration: ([0-9a-f]+)\)")


def test_every_generated_file_carries_the_same_digest(cfg):
    files = render_sources(cfg, params_for(cfg))
    want = config_digest(cfg)
    for name, text in files.items():
        head = text.split("*/", 1)[0]
        assert DIGEST.findall(head) == [want], name
        assert head + "*/" == banner(head.split("templates/", 1)[1].split()[0], cfg), name


def test_digest_ignores_the_source_name(cfg, tmp_path):
    p = tmp_path / "same.toml"
    p.write_text(config_to_toml(cfg))
    other = load_config(p)
    assert other.source != cfg.source
    assert config_digest(other) == config_digest(cfg)
    assert config_digest(with_overrides(cfg, converter={"f_pwm_hz": 20000.0})) != config_digest(cfg)


def test_cache_root(monkeypatch, tmp_path):
    monkeypatch.delenv("PLLC_BUILD_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "pll-codegen"
    assert cache_dir("cffi") == tmp_path / "xdg" / "pll-codegen" / "cffi"
    monkeypatch.setenv("XDG_CACHE_HOME", "")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir("firmware") == tmp_path / "home" / ".cache" / "pll-codegen" / "firmware"
    monkeypatch.setenv("PLLC_BUILD_DIR", str(tmp_path / "b"))
    assert cache_dir("firmware", "x") == tmp_path / "b" / "firmware" / "x"
    assert not (tmp_path / "b").exists()              # a resolver: it creates nothing


def test_every_cache_uses_the_one_root(monkeypatch, tmp_path):
    """The host builds, the firmware builds and the range analyses all live under cache_dir()."""
    from host_sim import cbuild
    from pll_codegen import firmware_build, ranges
    monkeypatch.setenv("PLLC_BUILD_DIR", str(tmp_path / "root"))
    assert cbuild.build_dir() == tmp_path / "root" / "cffi"
    assert firmware_build._default_root() == tmp_path / "root" / "firmware"
    assert ranges._cache_dir() == tmp_path / "root"
    assert Path(cache_dir()) == tmp_path / "root"


def test_the_demo_summary_names_the_same_digest(cfg, tmp_path):
    from pll_codegen.summary import write_summary
    text = write_summary(cfg, [], tmp_path).read_text()
    assert f"`{config_digest(cfg)}`" in text
