"""The arc cosine of the kernel's GPV angles, inlined: Cephes' rational approximation of
``asin`` on ``[0, 1/2]`` and the half-angle form near 1."""

from __future__ import annotations

import math

from fdigym._jit import compiled

#: Cephes' rational approximation of ``asin`` on ``[0, 0.5]`` (``asin a = a + a z P(z)/Q(z)``,
#: ``z = a^2``; Q monic): with the half-angle formula it gives ``acos`` within 1 ulp.
_ASIN_P = (
    4.253011369004428248960e-3,
    -6.019598008014123785661e-1,
    5.444622390564711410273e0,
    -1.626247967210700244449e1,
    1.956261983317594739197e1,
    -8.198089802484824371615e0,
)
_ASIN_Q = (
    -1.474091372988853791896e1,
    7.049610280856842141659e1,
    -1.471791292232726029859e2,
    1.395105614657485689735e2,
    -4.918853881490881290097e1,
)


@compiled(inline="always")
def _asin_half(a):
    z = a * a
    p = ((((_ASIN_P[0] * z + _ASIN_P[1]) * z + _ASIN_P[2]) * z + _ASIN_P[3]) * z + _ASIN_P[4]) * z
    p += _ASIN_P[5]
    q = ((((z + _ASIN_Q[0]) * z + _ASIN_Q[1]) * z + _ASIN_Q[2]) * z + _ASIN_Q[3]) * z + _ASIN_Q[4]
    return a + a * (z * p / q)


@compiled(inline="always")
def acos_unit(c):
    """``acos c`` for ``c`` in ``[0, 1]``, within 1 ulp of libm and inlined (half the cost of a
    libm call); near 1 by the half-angle form ``2 asin sqrt((1 - c) / 2)``, without cancellation."""
    # One polynomial on a selected argument, so that the two cases are selects, not a branch
    # (the cosines of noisy GPVs fall on both sides of 0.5 unpredictably).
    big = c > 0.5
    p = _asin_half(math.sqrt(0.5 * (1.0 - c)) if big else c)
    return 2.0 * p if big else 0.5 * math.pi - p
