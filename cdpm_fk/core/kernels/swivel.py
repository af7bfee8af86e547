r"""
One spatial cable over a swivel pulley: length, swivel and wrap angle (docs/spatial.md, sect. 9).

The swivel frame ``F = [e1, e2, a]`` (columns, base frame; row-major ``(9,)``
as the kernels store mount rotations): ``a`` the swivel axis, pointing the way
the cable runs along it into the pulley, ``e1`` the zero of the swivel angle,
``e2 = a x e1``.  The anchor ``b`` is the point of the axis where the cable
first touches the pulley.  With ``d = P - b`` (``P`` the platform point) and
its swivel-frame coordinates ``(x1, x2, z) = F^T d``, ``x = hypot(x1, x2)``:

* swivel angle ``gamma = atan2(x2, x1)``; the pulley plane holds ``a`` and
  ``n = cos(gamma) e1 + sin(gamma) e2``, the pulley centre is ``b + r n``;
* free length ``lambda = sqrt(x^2 - 2 r x + z^2)``;
* wrap angle ``beta = atan2(x - r, z) + atan2(r, lambda)`` (mod 2 pi, in
  ``[0, 2 pi)``): the angle between ``a`` and the free segment's direction
  ``u = sin(beta) n + cos(beta) a``, and the angle the cable is wrapped over;
* exit point ``T = b + r (1 - cos beta) n + r sin(beta) a``,
  ``P = T + lambda u``;
* length ``l = lambda + r beta`` (from ``b``; the cable from the reel to ``b``
  runs along the axis and does not move).

Derivatives over ``d`` (base frame), with ``e_gamma = a x n`` and
``e_beta = cos(beta) n - sin(beta) a``:

* ``grad l = u``, ``Hess l = e_beta e_beta^T / lambda + (sin(beta) / x) e_gamma e_gamma^T``;
* ``grad gamma = e_gamma / x``, ``Hess gamma = -(n e_gamma^T + e_gamma n^T) / x^2``;
* ``grad beta = e_beta / lambda``, ``Hess beta = -(u e_beta^T + e_beta u^T) / lambda^2
  + (r / lambda^3) e_beta e_beta^T + (cos(beta) / (lambda x)) e_gamma e_gamma^T``.

``r = 0`` is a point anchor whose two angles are the azimuth about ``a`` and
the polar angle from ``a``.  The model is undefined (NaN) on the swivel axis
(``x = 0``: no swivel angle) and inside the pulley (``lambda^2 <= 0``).
"""

import math

from numba import njit
import numpy as np

from .linalg import TWO_PI, wrap

# the state tuple of one cable (swivel_state)
(S_L, S_GAMMA, S_BETA, S_LAM, S_X, S_SB, S_CB, S_NX, S_NY, S_NZ, S_GX, S_GY, S_GZ,
 S_UX, S_UY, S_UZ, S_BX, S_BY, S_BZ, S_R) = range(20)
STATE_SIZE = 20
#: the measurements of a swivel cable, in the order of its joints: length, swivel, wrap
LENGTH, SWIVEL, WRAP = 0, 1, 2


@njit(cache=True, error_model='numpy')
def swivel_state(F, r, dx, dy, dz):
    """
    Return the state tuple (``S_*``, 20 floats) of a cable whose platform point is ``b + d``.

    ``F`` (9,): the swivel frame, row-major (columns ``e1, e2, a``); ``r`` [m]
    the pulley radius.  ``S_BETA`` is the wrap angle in ``[0, 2 pi)``; the
    unit vectors are ``n``, ``e_gamma``, ``u``, ``e_beta`` (base frame).  All
    NaN on the swivel axis and inside the pulley.
    """
    x1 = F[0] * dx + F[3] * dy + F[6] * dz
    x2 = F[1] * dx + F[4] * dy + F[7] * dz
    z = F[2] * dx + F[5] * dy + F[8] * dz
    x = math.sqrt(x1 * x1 + x2 * x2)
    lam2 = x * (x - 2.0 * r) + z * z
    if not (x > 0.0 and lam2 > 0.0):
        nan = math.nan
        return (nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
                nan, nan, nan, nan, nan)
    lam = math.sqrt(lam2)
    beta = math.atan2(x - r, z) + math.atan2(r, lam)
    if beta < 0.0:
        beta += TWO_PI
    # (x - r, z) = lambda (sin b, cos b) + r (-cos b, sin b), |.|^2 = lambda^2 + r^2
    w = 1.0 / (lam2 + r * r)
    sb = (lam * (x - r) + r * z) * w
    cb = (lam * z - r * (x - r)) * w
    cg, sg = x1 / x, x2 / x
    nx = cg * F[0] + sg * F[1]                     # n = cos g e1 + sin g e2
    ny = cg * F[3] + sg * F[4]
    nz = cg * F[6] + sg * F[7]
    gx = -sg * F[0] + cg * F[1]                    # e_gamma = a x n
    gy = -sg * F[3] + cg * F[4]
    gz = -sg * F[6] + cg * F[7]
    ux, uy, uz = sb * nx + cb * F[2], sb * ny + cb * F[5], sb * nz + cb * F[8]
    bx, by, bz = cb * nx - sb * F[2], cb * ny - sb * F[5], cb * nz - sb * F[8]
    return (lam + r * beta, math.atan2(x2, x1), beta, lam, x, sb, cb, nx, ny, nz, gx, gy, gz,
            ux, uy, uz, bx, by, bz, r)


@njit(cache=True, error_model='numpy')
def swivel_measurement(st, k):
    """
    Return ``(value, gx, gy, gz)``: measurement ``k`` (LENGTH, SWIVEL, WRAP) and its gradient.

    The gradient is over the cable vector ``d`` (base frame); the wrap angle is
    the one of ``[0, 2 pi)`` (compare it wrapped).
    """
    if k == LENGTH:
        return st[S_L], st[S_UX], st[S_UY], st[S_UZ]
    if k == SWIVEL:
        s = 1.0 / st[S_X]
        return st[S_GAMMA], st[S_GX] * s, st[S_GY] * s, st[S_GZ] * s
    s = 1.0 / st[S_LAM]
    return st[S_BETA], st[S_BX] * s, st[S_BY] * s, st[S_BZ] * s


@njit(cache=True, error_model='numpy')
def add_swivel_hessian(K, st, k, c):
    """``K += c Hess_d h_k`` (3, 3): the Hessian of measurement ``k`` over ``d``, weighted."""
    lam, x = st[S_LAM], st[S_X]
    n = (st[S_NX], st[S_NY], st[S_NZ])
    eg = (st[S_GX], st[S_GY], st[S_GZ])
    u = (st[S_UX], st[S_UY], st[S_UZ])
    eb = (st[S_BX], st[S_BY], st[S_BZ])
    if k == LENGTH:
        fb, fg = c / lam, c * st[S_SB] / x
        for a in range(3):
            for b in range(3):
                K[a, b] += fb * eb[a] * eb[b] + fg * eg[a] * eg[b]
    elif k == SWIVEL:
        f = -c / (x * x)
        for a in range(3):
            for b in range(3):
                K[a, b] += f * (n[a] * eg[b] + eg[a] * n[b])
    else:
        fu = -c / (lam * lam)
        fb = c * st[S_R] / (lam * lam * lam)
        fg = c * st[S_CB] / (lam * x)
        for a in range(3):
            for b in range(3):
                K[a, b] += (fu * (u[a] * eb[b] + eb[a] * u[b]) + fb * eb[a] * eb[b]
                            + fg * eg[a] * eg[b])


@njit(cache=True, error_model='numpy')
def exit_point(F, r, gamma, beta):
    """
    Return ``(Tx - bx, Ty - by, Tz - bz, ux, uy, uz, arc)`` of measured swivel and wrap angles.

    The exit point's offset from the anchor and the free segment's direction
    (base frame), and the wrapped arc ``r beta`` [m] with ``beta`` read in
    ``[-pi/2, 3 pi/2)`` (a small negative reading is noise on a small wrap).
    Used by the loop-closure start: the measured angles fix where the free
    segment leaves the pulley and where it points.
    """
    if beta < -0.5 * math.pi:
        beta += TWO_PI
    cg, sg = math.cos(gamma), math.sin(gamma)
    cb, sb = math.cos(beta), math.sin(beta)
    # swivel frame: n = (cg, sg, 0), a = (0, 0, 1)
    o1, o2, o3 = r * (1.0 - cb) * cg, r * (1.0 - cb) * sg, r * sb
    v1, v2, v3 = sb * cg, sb * sg, cb
    return (F[0] * o1 + F[1] * o2 + F[2] * o3, F[3] * o1 + F[4] * o2 + F[5] * o3,
            F[6] * o1 + F[7] * o2 + F[8] * o3, F[0] * v1 + F[1] * v2 + F[2] * v3,
            F[3] * v1 + F[4] * v2 + F[5] * v3, F[6] * v1 + F[7] * v2 + F[8] * v3, r * beta)


@njit(cache=True, error_model='numpy')
def cable_derivatives(F, r, d, values, grads, hessians):
    """
    Every measurement of one swivel cable with its gradient and Hessian over ``d`` (tests).

    ``values`` (3,) [m, rad, rad]: length, swivel angle, wrap angle (wrapped
    to (-pi, pi]); ``grads`` (3, 3) (row k: measurement k); ``hessians``
    (3, 3, 3).  NaN where the model is undefined.
    """
    st = swivel_state(F, r, d[0], d[1], d[2])
    for k in range(3):
        v, gx, gy, gz = swivel_measurement(st, k)
        values[k] = wrap(v) if k > LENGTH else v
        grads[k, 0], grads[k, 1], grads[k, 2] = gx, gy, gz
        hessians[k, :, :] = 0.0
        add_swivel_hessian(hessians[k], st, k, 1.0)


@njit(cache=True, error_model='numpy')
def predict_rows(F, radius, anchors, attachments, poses, out):
    """
    Measurements of swivel cables at poses, with their Jacobians over the pose.

    Parameters
    ----------
    F : ndarray, shape (m, 9)
        Swivel frames, row-major.
    radius : ndarray, shape (m,) [m]
    anchors, attachments : ndarray, shape (m, 3) [m]
        Base frame; platform frame.
    poses : ndarray, shape (N, 7)
        ``[x, y, z, qx, qy, qz, qw]``, unit quaternions.
    out : ndarray, shape (N, m, 3, 7)
        Per cable and measurement (length, swivel, wrap): the value (angles
        wrapped to (-pi, pi]) and its Jacobian over ``(t, rotation about the
        fixed axes)``: ``[w^T, ((R p) x w)^T]`` with ``w`` the gradient over
        ``d``.  NaN where the model is undefined.

    """
    R = np.empty((3, 3))
    for k in range(poses.shape[0]):
        qx, qy, qz, qw = poses[k, 3], poses[k, 4], poses[k, 5], poses[k, 6]
        R[0, 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
        R[0, 1] = 2.0 * (qx * qy - qz * qw)
        R[0, 2] = 2.0 * (qx * qz + qy * qw)
        R[1, 0] = 2.0 * (qx * qy + qz * qw)
        R[1, 1] = 1.0 - 2.0 * (qx * qx + qz * qz)
        R[1, 2] = 2.0 * (qy * qz - qx * qw)
        R[2, 0] = 2.0 * (qx * qz - qy * qw)
        R[2, 1] = 2.0 * (qy * qz + qx * qw)
        R[2, 2] = 1.0 - 2.0 * (qx * qx + qy * qy)
        for i in range(F.shape[0]):
            p = attachments[i]
            q0 = R[0, 0] * p[0] + R[0, 1] * p[1] + R[0, 2] * p[2]
            q1 = R[1, 0] * p[0] + R[1, 1] * p[1] + R[1, 2] * p[2]
            q2 = R[2, 0] * p[0] + R[2, 1] * p[1] + R[2, 2] * p[2]
            st = swivel_state(F[i], radius[i], poses[k, 0] + q0 - anchors[i, 0],
                              poses[k, 1] + q1 - anchors[i, 1],
                              poses[k, 2] + q2 - anchors[i, 2])
            for m in range(3):
                v, wx, wy, wz = swivel_measurement(st, m)
                o = out[k, i, m]
                o[0] = wrap(v) if m > LENGTH else v
                o[1], o[2], o[3] = wx, wy, wz
                o[4] = q1 * wz - q2 * wy
                o[5] = q2 * wx - q0 * wz
                o[6] = q0 * wy - q1 * wx
