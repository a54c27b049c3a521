"""The pipeline's layers point one way (``[tool.importlinter]`` in pyproject.toml).

The contract is run with import-linter, which sees every import, those inside
functions too. It must name every module of both packages, and it must be able to
fail: a copy of the sources with one upward import breaks it.
"""
from __future__ import annotations

import os
import pkgutil
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import host_sim
import pll_codegen

pytest.importorskip("importlinter")
grimp = pytest.importorskip("grimp")

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = ROOT / "pyproject.toml"
LINT = [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; "
        "sys.argv[0] = 'lint-imports'; sys.exit(lint_imports_command())"]


def _layers() -> list[list[str]]:
    contract = tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]["contracts"][0]
    return [[m.strip() for m in layer.replace(":", "|").split("|")] for layer in contract["layers"]]


def _lint(cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    # the configuration is cwd's pyproject.toml, found by import-linter itself
    return subprocess.run([*LINT, "--no-cache"], cwd=cwd, capture_output=True, text=True, env=env)


def test_the_layers_contract_is_kept():
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 kept, 0 broken" in r.stdout


def test_the_contract_names_every_module():
    listed = {m for layer in _layers() for m in layer}
    modules = set()
    for pkg in (pll_codegen, host_sim):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if not info.ispkg:
                modules.add(info.name)
    missing = {m for m in modules if not any(m == x or m.startswith(x + ".") for x in listed)}
    assert not missing, f"modules in no layer of [tool.importlinter]: {sorted(missing)}"
    assert len(listed) == sum(len(layer) for layer in _layers()), "a module is listed twice"


def test_the_range_analysis_lists_the_sources_it_executes():
    """The range file's digest covers ANALYSIS_MODULES: the closure of ranges' imports."""
    from pll_codegen.ranges import ANALYSIS_MODULES
    graph = grimp.build_graph("pll_codegen", "host_sim", cache_dir=None)
    closure = graph.find_upstream_modules("pll_codegen.ranges") | {"pll_codegen.ranges"}
    closure -= {"pll_codegen", "host_sim"}                  # the packages' __init__: a docstring, a version
    assert closure == set(ANALYSIS_MODULES)


def test_an_upward_import_breaks_the_contract(tmp_path):
    """The float model importing the co-simulation's runner, lazily, in a copy of the sources."""
    for pkg in ("pll_codegen", "host_sim"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(PYPROJECT, tmp_path / "pyproject.toml")
    model = tmp_path / "pll_codegen" / "model.py"
    text = model.read_text()
    anchor = "    def reset(self) -> None:\n"
    assert anchor in text
    model.write_text(text.replace(anchor, "    def _upward(self):\n        from host_sim.runner import run_scenario"
                                          "  # noqa: F401\n\n" + anchor, 1))
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    r = _lint(tmp_path, env)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "BROKEN" in r.stdout and "pll_codegen.model -> host_sim.runner" in r.stdout
