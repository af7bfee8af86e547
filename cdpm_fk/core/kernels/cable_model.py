r"""
Per-cable measurement model with an optional pulley in the plane (docs/pulleys.md).

A cable leaves the frame over a pulley of centre ``C`` (the YAML ``anchor``)
and radius ``r``; ``r = 0`` is today's point anchor.  With
``d = P - C`` (``P`` the platform point in the base frame), ``delta = |d|``,
``beta = atan2(d)``, the cable leaves the pulley at the tangent point of
angle (seen from ``C``)

.. math::
    a = \beta - s \arccos(r / \delta),

``s = +1`` when the cable runs counter-clockwise around the centre on its way
from the reel to the platform, ``-1`` clockwise.  The free segment has length
``lambda = sqrt(delta^2 - r^2)`` and direction ``theta = a + s pi/2``; the cable
meets the pulley from the reel (which lies in direction ``entry`` from the
pulley) at the fixed angle ``a0 = entry + s pi/2`` and is wrapped over
``psi = (s (a - a0)) mod 2 pi``.  The geometric length, from that fixed
reel-side contact point to the platform, is ``l = r psi + lambda``.

The derivatives (derived in docs/pulleys.md):
``dl/dP = u`` (the unit vector of the free segment), ``dtheta/dP = u_perp /
lambda``, ``dl/dC = -u``, ``dtheta/dC = -u_perp / lambda``, ``dl/dr = psi``,
``dtheta/dr = s / lambda``.
"""

import math

from numba import njit

from .linalg import TWO_PI

OUT_SIZE = 14
(O_L, O_TH, O_LX, O_LY, O_LPHI, O_TX, O_TY, O_TPHI, O_LAX, O_LAY, O_TAX, O_TAY, O_LR,
 O_TR) = range(OUT_SIZE)


@njit(cache=True, error_model='numpy', _nrt=False)
def free_segment(r, side, entry, dx, dy):
    """
    Return the free segment of a cable whose platform point is ``d = (dx, dy)`` from C.

    Returns ``(ux, uy, lam, l, psi)``: the unit vector of the free segment
    (from the exit point to the platform point), its length ``lambda`` [m],
    the geometric length ``l = r psi + lambda`` [m] and the wrap angle
    ``psi`` [rad].  ``r = 0``: the point anchor, ``u = d / |d|``, ``l = |d|``.
    NaN inside the pulley (``|d| <= r``) and on a point anchor.
    """
    d2 = dx * dx + dy * dy
    if r == 0.0:
        rho = math.hypot(dx, dy)
        ux, uy = dx / rho, dy / rho
        theta = math.atan2(dy, dx)
        return ux, uy, rho, rho, (side * (theta - entry) - math.pi) % TWO_PI
    lam2 = d2 - r * r
    if not lam2 > 0.0:
        nan = math.nan
        return nan, nan, nan, nan, nan
    lam = math.sqrt(lam2)
    theta = math.atan2(dy, dx) - side * (math.acos(r / math.sqrt(d2)) - 0.5 * math.pi)
    psi = (side * (theta - entry) - math.pi) % TWO_PI     # s (a - a0), a0 = entry + s pi/2
    return math.cos(theta), math.sin(theta), lam, r * psi + lam, psi


@njit(cache=True, error_model='numpy', _nrt=False)
def exit_point(ax, ay, r, side, entry, cos_t, sin_t):
    """
    Return the exit point a measured free-segment direction fixes, and the wrapped arc.

    The tangent point of direction ``u = (cos_t, sin_t)`` is ``T = C - s r
    u_perp``; the cable wraps ``psi(theta)`` up to it.  Returns ``(Tx, Ty,
    arc)`` [m]: ``T`` in the base frame and the arc length ``r psi``, so that the
    free length is ``l - arc`` (the loop-closure start, docs/pulleys.md).
    """
    if r == 0.0:
        return ax, ay, 0.0
    theta = math.atan2(sin_t, cos_t)
    psi = (side * (theta - entry) - math.pi) % TWO_PI
    return ax + side * r * sin_t, ay - side * r * cos_t, r * psi


@njit(cache=True, error_model='numpy', _nrt=False)
def cable_predict(ax, ay, px, py, r, side, entry, x, y, phi, out):
    """
    Predict one cable's geometric length and free-segment angle, with derivatives.

    Parameters
    ----------
    ax, ay : float [m]
        Point anchor, or the pulley centre when ``r > 0``; base frame.
    px, py : float [m]
        Attachment; platform frame.
    r : float [m]
        Pulley radius, ``0`` for a point anchor.
    side : float
        ``+1``: the cable runs counter-clockwise around the pulley centre from
        the reel to the platform; ``-1``: clockwise.
    entry : float [rad]
        Direction, from the pulley, in which the reel lies (the cable arrives
        from there); base frame.
    x, y, phi : float [m, m, rad]
        Platform pose.
    out : ndarray, shape (14,), float64
        Filled with ``[l, theta, dl_dx, dl_dy, dl_dphi, dth_dx, dth_dy,
        dth_dphi, dl_dax, dl_day, dth_dax, dth_day, dl_dr, dth_dr]``; ``l``
        [m] the length from the reel-side contact point (free segment plus
        wrapped arc), ``theta`` [rad] the direction of the free segment, from
        the exit point to the platform point, CCW from base X, in (-pi, pi].
        All NaN when the platform point is inside the pulley; on a point
        anchor ``l = 0``, ``theta = atan2(0, 0) = 0`` and the derivatives NaN.

    Returns
    -------
    float
        The free length ``lambda`` [m] (NaN where ``out`` is NaN).

    """
    c, s = math.cos(phi), math.sin(phi)
    qx = c * px - s * py                           # q = Q(phi) p'
    qy = s * px + c * py
    dx = x + qx - ax
    dy = y + qy - ay
    ux, uy, lam, length, psi = free_segment(r, side, entry, dx, dy)
    if not lam > 0.0:
        for k in range(OUT_SIZE):
            out[k] = math.nan
        if r == 0.0 and dx == 0.0 and dy == 0.0:   # on a point anchor: length 0, and
            out[O_L], out[O_TH] = 0.0, math.atan2(dy, dx)   # atan2(0, 0), as Eq. (1), (2)
        return math.nan
    theta = math.atan2(dy, dx) if r == 0.0 else math.atan2(uy, ux)
    jl = uy * qx - ux * qy                         # u . E q
    jt = (ux * qx + uy * qy) / lam                 # u_perp . E q / lambda = u . q / lambda
    out[O_L] = length
    out[O_TH] = theta
    out[O_LX] = ux
    out[O_LY] = uy
    out[O_LPHI] = jl
    out[O_TX] = -uy / lam
    out[O_TY] = ux / lam
    out[O_TPHI] = jt
    out[O_LAX] = -ux
    out[O_LAY] = -uy
    out[O_TAX] = uy / lam
    out[O_TAY] = -ux / lam
    out[O_LR] = psi
    out[O_TR] = side / lam
    return lam


@njit(cache=True, error_model='numpy', _nrt=False)
def predict_rows(cables, attachments, poses, out):
    """
    :func:`cable_predict` of every cable at every pose.

    Parameters
    ----------
    cables : ndarray, shape (n, 5)
        ``(anchor x, anchor y, radius, side, entry)`` per cable [m, m, m, -, rad].
    attachments : ndarray, shape (n, 2) [m], platform frame
    poses : ndarray, shape (N, 3) [m, m, rad]
    out : ndarray, shape (N, n, 14)

    """
    for k in range(poses.shape[0]):
        for i in range(cables.shape[0]):
            cable_predict(cables[i, 0], cables[i, 1], attachments[i, 0], attachments[i, 1],
                          cables[i, 2], cables[i, 3], cables[i, 4], poses[k, 0], poses[k, 1],
                          poses[k, 2], out[k, i])
