"""What the code reads at run time from its package folders ships with a non-editable install."""
from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SETUP = PYPROJECT["tool"]["setuptools"]

#: package -> files (relative to its folder) the code opens at run time
RUNTIME_DATA = {
    "host_sim.pil": ["pil_hook.c", "pil_hook.h"],
    "pll_codegen.firmware": ["include/stm32f407_regs.h", "runtime/pllc_fixed.h", "Makefile"],
}


def _folder(package: str) -> Path:
    dirs = SETUP.get("package-dir", {})
    return ROOT / (dirs[package] if package in dirs else package.replace(".", "/"))


def test_runtime_data_is_package_data():
    for package, files in RUNTIME_DATA.items():
        assert package in SETUP["packages"], package
        patterns = SETUP["package-data"].get(package, [])
        for f in files:
            assert (_folder(package) / f).is_file(), (package, f)
            assert any(fnmatch.fnmatch(f, p) for p in patterns), f"{package}: {f} not in package-data {patterns}"


def test_every_subpackage_is_listed():
    """A package folder (with __init__.py) that setuptools does not list is left out of the wheel."""
    listed = set(SETUP["packages"])
    for top in ("host_sim", "pll_codegen"):
        for init in (ROOT / top).rglob("__init__.py"):
            pkg = ".".join(init.parent.relative_to(ROOT).parts)
            assert pkg in listed, pkg
