"""Reference frames and their conventions, in one place.

The paper's dq frame is the amplitude-invariant Park transform applied with
the angle ``d = theta - pi/2``. Written on the stationary (alpha, beta) pair it
is the matrix ``S(theta) = [[sin t, -cos t], [-cos t, -sin t]]``: a *reflection*
(determinant -1), not a rotation. So dq quantities are complex conjugates of
phasors, and the frame derivative is ``d/dt x_dq = S dx/dt + u1 J x_dq`` with
``J = [[0, -1], [1, 0]]`` and ``u1 = dtheta/dt``. A grid voltage
``Vg [sin wt, sin(wt - 2pi/3), sin(wt + 2pi/3)]`` becomes ``Vg [cos phi, sin phi]``
with ``phi = theta - wt``.

Everything here is plain float arithmetic on tuples, so the hot control loop
does not pay for small numpy arrays.

>>> import math
>>> a, b = clarke(math.sin(0.3), math.sin(0.3 - 2*math.pi/3), math.sin(0.3 + 2*math.pi/3))
>>> d, q = park(a, b, 0.5)          # theta = 0.5, grid angle wt = 0.3
>>> round(math.atan2(q, d), 12)     # phi = theta - wt
0.2
"""
from __future__ import annotations

import math

__all__ = ["clarke", "inv_clarke", "park", "inv_park", "wrap_pi", "SQRT3"]

SQRT3 = math.sqrt(3.0)
_INV_SQRT3 = 1.0 / SQRT3


def clarke(a: float, b: float, c: float) -> tuple[float, float]:
    """Amplitude-invariant Clarke transform (zero sequence dropped)."""
    alpha = (2.0 * a - b - c) / 3.0
    beta = (b - c) * _INV_SQRT3
    return alpha, beta


def inv_clarke(alpha: float, beta: float) -> tuple[float, float, float]:
    """Inverse of :func:`clarke` for a zero-sequence-free set."""
    h = 0.5 * SQRT3 * beta
    return alpha, -0.5 * alpha + h, -0.5 * alpha - h


def park(alpha: float, beta: float, theta: float) -> tuple[float, float]:
    """The paper's dq transform ``T(theta - pi/2)`` on (alpha, beta).

    ``T(d0) = [[cos d0, sin d0], [sin d0, -cos d0]]`` on (alpha, beta) with
    ``d0 = theta - pi/2`` gives ``d = sin(theta) alpha - cos(theta) beta`` and
    ``q = -cos(theta) alpha - sin(theta) beta``.
    """
    s = math.sin(theta)
    c = math.cos(theta)
    return s * alpha - c * beta, -c * alpha - s * beta


def inv_park(d: float, q: float, theta: float) -> tuple[float, float]:
    """Inverse of :func:`park` (the reflection is its own inverse)."""
    s = math.sin(theta)
    c = math.cos(theta)
    return s * d - c * q, -c * d - s * q


def wrap_pi(x: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (x + math.pi) % (2.0 * math.pi) - math.pi
