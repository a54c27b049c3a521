"""Shared fixtures: the default configuration and cached closed-loop runs."""
from __future__ import annotations

import functools

import pytest

from pll_codegen.config import load_config, with_overrides
from pll_codegen.range_file import analyse_when_missing
from pll_codegen.scenario import load_scenario

# the tests run integer controllers on configurations of their own (derived from the default
# with with_overrides, most of them): their range analyses run when first needed and are
# cached on disk, instead of being refused for want of a range file (the command line never
# does this without --analyse; tests/test_range_file.py checks both)
analyse_when_missing(True)


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@functools.lru_cache(maxsize=None)
def cached_run(scenario: str, kind: str = "adaptive_atan", controller: str = "float",
               gain_scale: float = 1.0):
    """Run a scenario once per test session and return (result, metrics)."""
    from host_sim.metrics import compute_metrics
    from host_sim.runner import run_scenario
    base = load_config()
    cfg = with_overrides(base, pll={"kind": kind, "kp": base.pll.kp * gain_scale,
                                    "ki": base.pll.ki * gain_scale})
    res = run_scenario(cfg, load_scenario(scenario), controller)
    return res, compute_metrics(res)
