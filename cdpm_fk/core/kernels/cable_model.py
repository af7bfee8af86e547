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

from .linalg import TWO_PI, wrap

OUT_SIZE = 14
(O_L, O_TH, O_LX, O_LY, O_LPHI, O_TX, O_TY, O_TPHI, O_LAX, O_LAY, O_TAX, O_TAY, O_LR,
 O_TR) = range(OUT_SIZE)


@njit(cache=True, error_model='numpy')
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
        All NaN when the platform point is inside the pulley (or on the anchor).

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
    d2 = dx * dx + dy * dy
    lam2 = d2 - r * r
    if not (lam2 > 0.0 and d2 > 0.0):
        for k in range(OUT_SIZE):
            out[k] = math.nan
        return math.nan
    lam = math.sqrt(lam2)
    if r == 0.0:                                   # point anchor: exactly today's model
        ux, uy = dx / lam, dy / lam
        theta = math.atan2(dy, dx)
    else:
        a = math.atan2(dy, dx) - side * math.acos(r / math.sqrt(d2))
        theta = wrap(a + side * 0.5 * math.pi)
        ux, uy = math.cos(theta), math.sin(theta)
    psi = (side * (theta - entry) - math.pi) % TWO_PI     # s (a - a0), a0 = entry + s pi/2
    length = r * psi + lam
    il = 1.0 / lam
    jl = uy * qx - ux * qy                         # u . E q
    jt = (ux * qx + uy * qy) * il                  # u_perp . E q / lambda = u . q / lambda
    out[O_L] = length
    out[O_TH] = theta
    out[O_LX] = ux
    out[O_LY] = uy
    out[O_LPHI] = jl
    out[O_TX] = -uy * il
    out[O_TY] = ux * il
    out[O_TPHI] = jt
    out[O_LAX] = -ux
    out[O_LAY] = -uy
    out[O_TAX] = uy * il
    out[O_TAY] = -ux * il
    out[O_LR] = psi
    out[O_TR] = side * il
    return lam
