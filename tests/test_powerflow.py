import math

import pytest

from pll_codegen.config import ConfigError, with_overrides
from pll_codegen.powerflow import operating_point


@pytest.mark.parametrize("p, phi_deg, i_ref, ig_ref", [
    (600.0, 21.46, (1.289, -0.392), (1.289, 0.056)),     # docs/design.md, "Plant and operating point"
    (300.0, 10.68, (0.645, -0.481), None),
])
def test_operating_points_match_the_independent_simulation(cfg, p, phi_deg, i_ref, ig_ref):
    op = operating_point(cfg, p)
    assert op.phi_ref_deg == pytest.approx(phi_deg, abs=0.005)
    assert op.i_ref == pytest.approx(i_ref, abs=0.0005)
    if ig_ref:
        assert op.ig_ref == pytest.approx(ig_ref, abs=0.0005)


def test_operating_point_satisfies_the_steady_state_equations(cfg):
    op = operating_point(cfg, 600.0)
    pl, w = cfg.plant, cfg.omega_nom
    (vd, vq), (gd, gq), (id_, iq) = op.v_dq, op.vg_dq, op.ig_ref
    # (rg I - w Lg J) ig = v - vg ; J x = [-x2, x1]
    assert pl.rg_ohm * id_ + w * pl.lg_h * iq == pytest.approx(vd - gd, abs=1e-9)
    assert pl.rg_ohm * iq - w * pl.lg_h * id_ == pytest.approx(vq - gq, abs=1e-9)
    assert math.hypot(gd, gq) == pytest.approx(cfg.grid.vg_v, rel=1e-12)
    assert 1.5 * (vd * id_ + vq * iq) == pytest.approx(600.0, rel=1e-12)


def test_infeasible_power_is_refused(cfg):
    with pytest.raises(ConfigError) as ei:
        operating_point(cfg, 1e5)
    assert ei.value.field == "p_ref"
