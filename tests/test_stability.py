import pytest

from pll_codegen.config import ConfigError, with_overrides
from pll_codegen.stability import (check_gains, conventional_pll_radius, current_loop_radius,
                                   current_stable_range, pll_loop_radius, propose_current_gains)


def test_papers_current_gains_are_unstable_when_sampled(cfg):
    # docs/design.md, "Where the paper is silent or inconsistent": spectral radius about 2.1
    assert current_loop_radius(cfg, 1250.0, 50000.0) == pytest.approx(2.1, abs=0.05)


def test_default_current_gains_are_stable(cfg):
    assert current_loop_radius(cfg, cfg.current.kp_v_per_a, cfg.current.ki_v_per_as) < 1.0


def test_stable_range_upper_end(cfg):
    lo, hi = current_stable_range(cfg)
    assert 270.0 < hi < 290.0          # docs/design.md: stable for Kp up to 282 V/A
    assert current_loop_radius(cfg, hi * 0.99, 40 * hi * 0.99) < 1.0
    assert current_loop_radius(cfg, hi * 1.01, 40 * hi * 1.01) > 1.0


def test_unstable_gains_are_refused_with_a_stable_proposal(cfg):
    bad = with_overrides(cfg, current={"kp_v_per_a": 1250.0, "ki_v_per_as": 50000.0})
    with pytest.raises(ConfigError) as ei:
        check_gains(bad)
    msg = str(ei.value)
    assert ei.value.field == "current.kp_v_per_a" and "unstable" in msg and "try kp_v_per_a" in msg
    kp, ki = propose_current_gains(bad)
    assert current_loop_radius(bad, kp, ki) < 1.0
    check_gains(with_overrides(bad, current={"kp_v_per_a": kp, "ki_v_per_as": ki}))


def test_pll_loop(cfg):
    assert pll_loop_radius(cfg) < 1.0
    assert pll_loop_radius(cfg, kp=2.5 / cfg.ts_s, ki=5000.0) > 1.0


def test_conventional_pll_weak_grid_thresholds(cfg):
    # docs/design.md, "Where the paper is silent or inconsistent": unstable for gains >= 0.61 x
    # the paper's at nominal, >= 0.50 x after the -20 % amplitude step
    assert conventional_pll_radius(cfg, 1.0) > 1.0
    assert conventional_pll_radius(cfg, 0.65) > 1.0
    assert conventional_pll_radius(cfg, 0.58) < 1.0
    assert conventional_pll_radius(cfg, 0.55, 0.8) > 1.0
    assert conventional_pll_radius(cfg, 0.45, 0.8) < 1.0
