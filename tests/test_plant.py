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


# --- the DC link -------------------------------------------------------------------------------

def test_dc_sag_on_the_source_shows_on_vdc_with_the_rc_time_constant(cfg):
    p = cfg.plant
    pl = Plant(p, cfg.ts_s, 50.0, cfg.grid.vg_v, 700.0)
    assert pl.vdc == 700.0 and pl.e_dc == 700.0
    pl.set_dc_source(600.0)
    tau = p.dc_source_ohm * p.dc_link_f
    assert tau == pytest.approx(0.5e-3)
    for k in range(1, 200):
        pl.advance(None)                  # outputs off: the bridge draws nothing
        assert pl.vdc == pytest.approx(600.0 + 100.0 * math.exp(-k * cfg.ts_s / tau), rel=1e-12)
    assert pl.vdc == pytest.approx(600.0, abs=1e-3)      # 13 time constants
    with pytest.raises(ValueError):
        pl.set_dc_source(0.0)


def _drive(pl, cfg, n, amp=1.25, delta_deg=15.0):
    """Pole voltages rotating with the grid (no controller): amplitude ``amp`` Vg, leading it."""
    from pll_codegen.frames import inv_clarke
    u, d = amp * cfg.grid.vg_v, math.radians(delta_deg)
    for _ in range(n):
        th = pl.angle()
        pl.advance(inv_clarke(u * math.sin(th + d), -u * math.cos(th + d)))
        yield pl


def test_dc_source_delivers_the_ac_power_plus_losses_at_steady_state(cfg):
    p = cfg.plant
    pl = Plant(p, cfg.ts_s, 50.0, cfg.grid.vg_v, 700.0)
    n, m = 9000, int(round(0.02 / cfg.ts_s))     # 0.3 s, then one grid cycle averaged
    src = grid = loss = 0.0
    vdc = []
    for k, pl in enumerate(_drive(pl, cfg, n)):
        if k >= n - m:
            x, i_s = pl.x, pl.i_source
            src += pl.e_dc * i_s
            grid += 1.5 * (x[6] * x[4] + x[7] * x[5])          # into the grid's source
            loss += (1.5 * p.r_ohm * (x[0] ** 2 + x[1] ** 2) + 1.5 * p.rg_ohm * (x[4] ** 2 + x[5] ** 2)
                     + p.dc_source_ohm * i_s ** 2)
            vdc.append(pl.vdc)
    src, grid, loss = src / m, grid / m, loss / m
    assert grid > 400.0 and loss > 10.0            # a real operating point, about 540 W
    assert src == pytest.approx(grid + loss, rel=1e-3)
    # balanced three-phase power is constant: the link sits at E - R_s P / Vdc
    assert max(vdc) - min(vdc) < 1e-3
    assert vdc[-1] == pytest.approx(700.0 - p.dc_source_ohm * src / 700.0, rel=1e-5)


def test_stiff_dc_source(cfg):
    import dataclasses
    pl = Plant(dataclasses.replace(cfg.plant, dc_source_ohm=0.0), cfg.ts_s, 50.0, cfg.grid.vg_v, 650.0)
    for pl in _drive(pl, cfg, 300):
        pass
    assert pl.vdc == 650.0 and pl.i_dc > 0.0
    pl.set_dc_source(500.0)
    pl.advance(None)
    assert pl.vdc == 500.0


def test_inductor_energy_returns_to_the_dc_link_when_the_outputs_go_off(cfg):
    p = cfg.plant
    pl = Plant(p, cfg.ts_s, 50.0, cfg.grid.vg_v, 700.0)
    for pl in _drive(pl, cfg, 3000):
        pass
    x0, v0 = pl.x.copy(), pl.vdc
    w = 0.75 * p.l_h * (x0[0] ** 2 + x0[1] ** 2)
    assert w > 1e-3
    pl.set_dc_source(v0)                  # no recharge from the source in this period
    pl.advance(None)
    assert pl.x[0] == pl.x[1] == 0.0
    # 0.5 C (v1^2 - v0^2) = w, then the RC decay towards E = v0
    v1 = math.sqrt(v0 ** 2 + 2.0 * w / p.dc_link_f)
    tau = p.dc_source_ohm * p.dc_link_f
    assert pl.vdc == pytest.approx(v0 + (v1 - v0) * math.exp(-cfg.ts_s / tau), rel=1e-12)
