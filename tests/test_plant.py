import math

import numpy as np
import pytest

from pll_codegen.frames import clarke

from host_sim.plant import Plant


def _rk4(cfg, x, u_ab, w, dt, n):
    p = cfg.plant

    def f(x):
        i, v, ig, vg = x[0:2], x[2:4], x[4:6], x[6:8]
        di = (-p.r_ohm * i + u_ab - v) / p.l_h
        dv = (i - ig) / p.c_f
        dig = (-p.rg_ohm * ig + v - vg) / p.lg_h
        dvg = w * np.array([-vg[1], vg[0]])
        return np.concatenate([di, dv, dig, dvg])
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_one_period_is_exact_against_fine_rk4(cfg):
    pl = Plant(cfg.plant, cfg.ts_s, 50.0, 310.0)
    pl.x[0:6] = [1.0, -0.5, 300.0, 20.0, 0.8, -0.2]
    x0 = pl.x[0:8].copy()
    u = (250.0, -100.0, -150.0)
    pl.advance(u)
    ref = _rk4(cfg, x0, np.array(clarke(*u)), pl.w, cfg.ts_s / 2000, 2000)
    assert np.allclose(pl.x[0:6], ref[0:6], rtol=1e-9, atol=1e-9)


def test_open_circuit_steady_state_is_steady(cfg):
    pl = Plant(cfg.plant, cfg.ts_s, 50.0, cfg.grid.vg_v)
    v0 = math.hypot(pl.x[2], pl.x[3])
    assert v0 / cfg.grid.vg_v == pytest.approx(1.146, abs=0.001)   # docs/design.md, "Plant and operating point"
    amps = []
    for _ in range(600):
        pl.advance(None)
        amps.append(math.hypot(pl.x[2], pl.x[3]))
    assert max(amps) - min(amps) < 1e-6 * v0


def test_events_change_the_grid(cfg):
    pl = Plant(cfg.plant, cfg.ts_s, 50.0, 300.0)
    pl.set_amplitude(240.0)
    assert math.hypot(*pl.vg_ab) == 240.0
    a0 = math.atan2(pl.vg_ab[1], pl.vg_ab[0])
    pl.phase_jump(30.0)
    a1 = math.atan2(pl.vg_ab[1], pl.vg_ab[0])
    assert abs(math.degrees((a1 - a0) % (2 * math.pi)) - 30.0) < 1e-9
    pl.set_frequency(52.0)
    assert pl.f_hz == 52.0
