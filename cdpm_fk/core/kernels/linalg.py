"""
Small dense linear algebra for the kernels: 3x3 SPD matrices by their entries.

A symmetric 3x3 matrix travels as its upper entries ``(a00, a01, a02, a11,
a12, a22)`` and its Cholesky factor ``A = L L^T`` as ``(l11, l21, l31, l22,
l32, l33)``; no array is allocated.  One home for the pivot rule: a factor
exists only where every pivot keeps more than ``1e-10`` of its diagonal (the
information in that direction is not all explained by the others).
"""

import math

from numba import njit

TWO_PI = 2.0 * math.pi
PIVOT = 1e-10


@njit(cache=True, error_model='numpy', _nrt=False)
def wrap(a):
    """Wrap an angle [rad] to (-pi, pi] (an angle already there is returned as it is)."""
    if -math.pi < a <= math.pi:
        return a
    return math.pi - (math.pi - a) % TWO_PI


# odd Taylor coefficients of atan, t^3 to t^19 (atan2_small)
_AT3, _AT5, _AT7, _AT9, _AT11 = -1.0 / 3.0, 1.0 / 5.0, -1.0 / 7.0, 1.0 / 9.0, -1.0 / 11.0
_AT13, _AT15, _AT17, _AT19 = 1.0 / 13.0, -1.0 / 15.0, 1.0 / 17.0, -1.0 / 19.0


@njit(cache=True, error_model='numpy', _nrt=False)
def atan2_small(y, x):
    """
    ``atan2(y, x)``, fast where the angle is small: an angle residual.

    A residual is the angle of the measured direction seen from the predicted
    one, ``atan2(sin e, cos e)`` with ``|e|`` ~ the noise.  Where ``|y| <= x /
    8`` it is ``atan(t)``, ``t = y / x``, by its odd series to ``t^19`` (the
    rest is below ``2^-60 |t|``; the result within ~1 ulp of libm's, in 1/5
    of the time); elsewhere (a fault, NaN, a signed zero) libm's ``atan2``.
    """
    if 0.0 < x < math.inf and 0.0 < abs(y) <= 0.125 * x:
        t = y / x
        t2 = t * t
        return t + t * t2 * (_AT3 + t2 * (_AT5 + t2 * (_AT7 + t2 * (_AT9 + t2 * (
            _AT11 + t2 * (_AT13 + t2 * (_AT15 + t2 * (_AT17 + t2 * _AT19))))))))
    return math.atan2(y, x)


@njit(cache=True, error_model='numpy', _nrt=False)
def chol3(a00, a01, a02, a11, a12, a22):
    """
    Cholesky factor of a symmetric 3x3 matrix; ``(ok, l11, l21, l31, l22, l32, l33)``.

    ``ok`` is False (and the factor NaN) unless the matrix is positive definite
    with every pivot above ``PIVOT`` of its diagonal entry.
    """
    nan = math.nan
    if not a00 > 0.0:
        return False, nan, nan, nan, nan, nan, nan
    l11 = math.sqrt(a00)
    l21 = a01 / l11
    l31 = a02 / l11
    p22 = a11 - l21 * l21
    if not p22 > PIVOT * a11:
        return False, nan, nan, nan, nan, nan, nan
    l22 = math.sqrt(p22)
    l32 = (a12 - l31 * l21) / l22
    p33 = a22 - l31 * l31 - l32 * l32
    if not p33 > PIVOT * a22:
        return False, nan, nan, nan, nan, nan, nan
    return True, l11, l21, l31, l22, l32, math.sqrt(p33)


@njit(cache=True, error_model='numpy', _nrt=False)
def solve3(l11, l21, l31, l22, l32, l33, b0, b1, b2):
    """Solve ``L L^T d = b``: forward, then back substitution."""
    y1 = b0 / l11                                  # L y = b
    y2 = (b1 - l21 * y1) / l22
    y3 = (b2 - l31 * y1 - l32 * y2) / l33
    d2 = y3 / l33                                  # L^T d = y
    d1 = (y2 - l32 * d2) / l22
    return (y1 - l21 * d1 - l31 * d2) / l11, d1, d2


@njit(cache=True, error_model='numpy', _nrt=False)
def inverse3(l11, l21, l31, l22, l32, l33):
    """``A^-1 = L^-T L^-1`` from the factor; upper entries ``(c00, c01, c02, c11, c12, c22)``."""
    m11, m22, m33 = 1.0 / l11, 1.0 / l22, 1.0 / l33    # M = L^-1 (lower triangular)
    m21 = -l21 * m11 * m22
    m32 = -l32 * m22 * m33
    m31 = -(l31 * m11 + l32 * m21) * m33
    return (m11 * m11 + m21 * m21 + m31 * m31,         # (M^T M)_ij = sum_k M_ki M_kj
            m21 * m22 + m31 * m32, m31 * m33,
            m22 * m22 + m32 * m32, m32 * m33, m33 * m33)


@njit(cache=True, error_model='numpy', _nrt=False)
def mahalanobis2(l11, l21, l31, l22, l32, l33, d0, d1, d2):
    """``d^T A d`` for ``A = L L^T``: ``|L^T d|^2``."""
    e0 = l11 * d0 + l21 * d1 + l31 * d2
    e1 = l22 * d1 + l32 * d2
    e2 = l33 * d2
    return e0 * e0 + e1 * e1 + e2 * e2


@njit(cache=True, error_model='numpy', _nrt=False)
def quad3(a00, a01, a02, a11, a12, a22, d0, d1, d2):
    """``d^T A d`` for a symmetric matrix given by its upper entries."""
    return (a00 * d0 * d0 + a11 * d1 * d1 + a22 * d2 * d2
            + 2.0 * (a01 * d0 * d1 + a02 * d0 * d2 + a12 * d1 * d2))


@njit(cache=True, error_model='numpy', _nrt=False)
def copy_into(dst, src):
    """``dst[:] = src`` for 1-D arrays of one length, without the runtime's temporary."""
    for k in range(src.shape[0]):
        dst[k] = src[k]
