import math

import numpy as np
from hypothesis import given, strategies as st

from host_sim.plant import Plant
from pll_codegen.model import FloatController, State, _solve3_spd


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
    for _ in range(3000):
        out = c.step(*pl.measure())
        worst = min(worst, np.linalg.eigvalsh(np.array(c.R)).min())
        pl.advance(None)
    assert worst >= 1.0 / cfg.ls.m * (1 - 1e-12)
    assert c.state == State.RUN or c.state == State.SYNC


def test_regression_is_exact_in_steady_state(cfg):
    # with the true theta = [w, c], Y = Omega theta; theta_hat converges to it
    c = FloatController(cfg)
    pl = Plant(cfg.plant, cfg.ts_s, 50.0, cfg.grid.vg_v)
    for _ in range(30000):
        c.step(*pl.measure())
        pl.advance(None)
    assert abs(c.th[0] - cfg.omega_nom) < 1e-6
    vg_hat = cfg.plant.lg_h * math.hypot(*c.x_hat)
    assert abs(vg_hat / cfg.grid.vg_v - 1) < 1e-7
