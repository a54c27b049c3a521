import math

import numpy as np
from hypothesis import given, strategies as st

from pll_codegen.frames import clarke, inv_clarke, inv_park, park, wrap_pi

angles = st.floats(-20.0, 20.0)


@given(wt=angles, theta=angles, vg=st.floats(1.0, 1000.0))
def test_grid_voltage_in_the_papers_frame(wt, theta, vg):
    abc = [vg * math.sin(wt - k * 2 * math.pi / 3) for k in (0, 1, -1)]
    d, q = park(*clarke(*abc), theta)
    phi = theta - wt
    assert abs(d - vg * math.cos(phi)) < 1e-9 * vg and abs(q - vg * math.sin(phi)) < 1e-9 * vg


@given(a=st.floats(-1e3, 1e3), b=st.floats(-1e3, 1e3), theta=angles)
def test_park_is_a_reflection_and_its_own_inverse(a, b, theta):
    assert np.allclose(inv_park(*park(a, b, theta), theta), (a, b), atol=1e-9)
    m = np.array([park(1, 0, theta), park(0, 1, theta)]).T
    assert abs(np.linalg.det(m) + 1.0) < 1e-12


def test_frame_derivative_has_plus_u1_J():
    # d/dt x_dq = T dx/dt + u1 J x_dq, checked numerically
    u1, h = 300.0, 1e-7
    x = lambda t: (math.cos(50 * t) * 3, math.sin(70 * t) * 2)
    dx = lambda t: (-150 * math.sin(50 * t), 140 * math.cos(70 * t))
    t = 0.013
    xq = lambda t: np.array(park(*x(t), u1 * t))
    lhs = (xq(t + h) - xq(t - h)) / (2 * h)
    xdq = xq(t)
    rhs = np.array(park(*dx(t), u1 * t)) + u1 * np.array([-xdq[1], xdq[0]])
    assert np.allclose(lhs, rhs, rtol=1e-6, atol=1e-4)


@given(a=st.floats(-1e3, 1e3), b=st.floats(-1e3, 1e3))
def test_clarke_round_trip(a, b):
    assert np.allclose(clarke(*inv_clarke(a, b)), (a, b), atol=1e-9)


@given(x=st.floats(-100, 100))
def test_wrap(x):
    w = wrap_pi(x)
    assert -math.pi <= w < math.pi and abs(math.sin(w) - math.sin(x)) < 1e-9
