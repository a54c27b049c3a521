"""The references of a power set point on the target (issue 15: set_power): the generated
``pllc_power_refs`` (single precision, for the command handler in the main loop) against the
host's power flow (``powerflow.pq_operating_point``, float64) over the whole set-point range;
and its refusals (beyond a limit, no steady state, not a number)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from host_sim.cbuild import build_cffi
from pll_codegen.config import Config, ConfigError, grid_code_values, with_overrides
from pll_codegen.emit import render_link_sources
from pll_codegen.link_schema import RESULT_CODES
from pll_codegen.powerflow import pq_operating_point
from pll_codegen.quantise import params_for

CDEF = """
typedef struct { int32_t id_ref; int32_t iq_ref; uint32_t phi_ref; float v_pcc_v; float i_a; } pllc_refs_t;
int pllc_power_refs(float p_w, float q_var, pllc_refs_t *out);
"""
#: the issue's bounds: 0.5 % in current, 0.05 deg in angle
I_TOL, PHI_TOL_DEG = 0.005, 0.05


def _build(cfg):
    src = render_link_sources(cfg)
    body = src["pllc_refs.c"].replace('#include "pllc_refs.h"', src["pllc_refs.h"])
    return build_cffi(CDEF, body, name="pllc_refs", extra_compile_args=["-O2", "-Wall", "-Wextra", "-Werror"],
                      extra_link_args=["-lm"])


def worst_errors(cfg, n: int = 41):
    """Over a grid of n x n set points in P and Q: the largest relative current error and
    angle error [deg] of the target's references against the host's power flow, and the
    number of points compared (those the target accepts)."""
    ffi, lib = _build(cfg)
    F = params_for(cfg).F["i"]
    out = ffi.new("pllc_refs_t *")
    q_max = cfg.reference.q_max_var
    worst_i = worst_phi = 0.0
    count = 0
    for p in np.linspace(cfg.envelope.p_min_w, cfg.reference.p_ref_w, n):
        for q in np.linspace(-q_max, q_max, n):
            rc = lib.pllc_power_refs(float(p), float(q), out)
            if rc != 0:
                continue
            op = pq_operating_point(cfg, float(p), float(q))
            i_t = complex(out.id_ref, out.iq_ref) / 2.0 ** F
            i_h = complex(*op.i_ref)
            worst_i = max(worst_i, abs(i_t - i_h) / abs(i_h))
            phi_t = ((out.phi_ref + 2 ** 31) % 2 ** 32 - 2 ** 31) * 180.0 / 2 ** 31
            worst_phi = max(worst_phi, abs(phi_t - math.degrees(op.phi_ref_rad)))
            count += 1
    return worst_i, worst_phi, count


def test_target_references_agree_with_the_host_power_flow(capsys):
    cfg = Config()
    wi, wp, count = worst_errors(cfg)
    with capsys.disabled():
        print(f"\non-target references over {count} set points: current {100 * wi:.2e} %, angle {wp:.2e} deg")
    assert count > 0.9 * 41 * 41
    assert wi < I_TOL and wp < PHI_TOL_DEG


def test_the_rated_point_is_the_configured_reference():
    cfg = Config()
    ffi, lib = _build(cfg)
    from pll_codegen.powerflow import operating_point
    op = operating_point(cfg, cfg.reference.p_ref_w)
    out = ffi.new("pllc_refs_t *")
    assert lib.pllc_power_refs(cfg.reference.p_ref_w, op.q_var, out) == 0
    t = params_for(cfg).targets(op)
    assert abs(out.id_ref - t[0]) <= 2 ** 26 * 1e-5 and abs(out.iq_ref - t[1]) <= 2 ** 26 * 1e-5
    assert abs(((out.phi_ref - t[2] + 2 ** 31) % 2 ** 32) - 2 ** 31) < 2 ** 32 * 1e-6
    assert out.v_pcc_v == pytest.approx(cfg.v_ref_peak_v, rel=1e-5)


@pytest.mark.parametrize("p, q", [(-1.0, 0.0), (601.0, 0.0), (300.0, 101.0), (300.0, -101.0),
                                  (float("nan"), 0.0), (300.0, float("nan")), (float("inf"), 0.0)])
def test_set_points_beyond_the_limits_are_refused(p, q):
    ffi, lib = _build(Config())
    out = ffi.new("pllc_refs_t *", {"id_ref": 7})
    assert lib.pllc_power_refs(p, q, out) == RESULT_CODES["out_of_range"]
    assert out.id_ref == 7                                    # not written


def test_a_steady_state_outside_the_voltage_band_is_refused():
    # a Q large enough to move the PCC voltage beyond the grid code's first stages
    cfg = with_overrides(Config(), reference={"q_max_var": 600.0})
    ffi, lib = _build(cfg)
    out = ffi.new("pllc_refs_t *")
    vg, gc = cfg.grid.vg_v, grid_code_values(cfg)
    refused = {"band": 0, "no steady state": 0}
    for q in (-600.0, -300.0, 300.0, 600.0):
        try:
            v = pq_operating_point(cfg, 300.0, q).v_dq[0]
        except ConfigError:
            refused["no steady state"] += 1          # beyond the grid's nose curve
        else:
            assert not gc["uv1_pu"] * vg <= v <= gc["ov1_pu"] * vg, q
            refused["band"] += 1
        assert lib.pllc_power_refs(300.0, q, out) == RESULT_CODES["out_of_range"]
    assert refused["band"] and refused["no steady state"]
    assert lib.pllc_power_refs(300.0, 0.0, out) == 0


def test_the_conventional_pll_gets_no_angle():
    cfg = with_overrides(Config(), pll={"kind": "conventional_atan"})
    ffi, lib = _build(cfg)
    out = ffi.new("pllc_refs_t *")
    assert lib.pllc_power_refs(600.0, 0.0, out) == 0 and out.phi_ref == 0
