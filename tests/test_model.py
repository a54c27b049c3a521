import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from host_sim.plant import Plant
from pll_codegen.config import with_overrides
from pll_codegen.model import FLAG_ENABLE, FloatController, State, _solve3_spd


@given(st.lists(st.floats(-3, 3), min_size=9, max_size=9), st.lists(st.floats(-10, 10), min_size=3, max_size=3))
def test_ldl_solve(a, b):
    m = np.array(a).reshape(3, 3)
    r = m @ m.T + 0.1 * np.eye(3)
    x = _solve3_spd(r.tolist(), b)
    assert np.allclose(r @ x, b, atol=1e-8 * (1 + np.abs(b).max()) * np.linalg.cond(r))


def test_prewarped_trapezoid_integrates_a_nominal_sinusoid_exactly(cfg):
    c = FloatController(cfg)
    w, ts = cfg.omega_nom, cfg.ts_s
    f = lambda t: math.cos(w * t)
    acc = 0.0
    for k in range(1, 601):
        acc += c.k_int * (f(k * ts) + f((k - 1) * ts))
    assert abs(acc - math.sin(w * 600 * ts) / w) < 1e-12


def test_information_matrix_stays_bounded_below_by_I_over_M(cfg):
    # ||F|| <= M  <=>  lambda_min(R) >= 1/M, at every step of a cold start
    c = FloatController(cfg)
    pl = Plant(cfg.plant, cfg.ts_s, 50.0, cfg.grid.vg_v)
    worst = np.inf
    c.step(*pl.measure(), 0)                       # the enable released first (armed)
    for _ in range(3000):
        out = c.step(*pl.measure(), FLAG_ENABLE)
        worst = min(worst, np.linalg.eigvalsh(np.array(c.R)).min())
        pl.advance(None)
    assert worst >= 1.0 / cfg.ls.m * (1 - 1e-12)
    assert c.state == State.RUN or c.state == State.SYNC


@pytest.mark.parametrize("dc_block, tol_w, tol_v", [(0.0, 1e-6, 1e-7), (10.0, 2e-4, 1e-5)])
def test_regression_is_exact_in_steady_state(cfg, dc_block, tol_w, tol_v):
    # with the true theta = [w, c], Y = Omega theta; theta_hat converges to it. With the
    # DC-rejecting stage the observer sees the grid voltage through it, a sinusoid of the
    # same frequency; what is left after 1 s is its start transient (time constant 1/eps)
    cfg = with_overrides(cfg, ls={"dc_block_rad_s": dc_block})
    c = FloatController(cfg)
    pl = Plant(cfg.plant, cfg.ts_s, 50.0, cfg.grid.vg_v)
    c.step(*pl.measure(), 0)                       # the enable released first (armed)
    for _ in range(30000):
        c.step(*pl.measure(), FLAG_ENABLE)
        pl.advance(None)
    assert abs(c.th[0] - cfg.omega_nom) < tol_w
    vg_hat = cfg.plant.lg_h * c.h_inv * math.hypot(*c.x_hat)
    assert abs(vg_hat / cfg.grid.vg_v - 1) < tol_v
