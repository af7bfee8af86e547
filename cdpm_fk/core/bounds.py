r"""
Fisher information and the Cramer-Rao lower bound of the pose.

Under independent Gaussian noise on the cable lengths (``sigma_rho,i``) and the
cable angles (``sigma_theta,i``),

.. math::
    I(x) = J^T \Sigma_z^{-1} J, \qquad
    J = \partial [\rho; \theta] / \partial (x, y, \phi),

and every unbiased estimator has ``Cov >= I^-1`` (docs/math.md, section 10).  The
measurement model is the geometry's (docs/pulleys.md: pulleys, and the reported
lengths' scale, which divides their standard deviations).  No rclpy here.
"""

import numpy as np

__all__ = ['fisher_information', 'cramer_rao_bound']


def fisher_information(geometry, pose, *, length_stddev=None, angle_stddev=None,
                       use_lengths=None, use_angles=None):
    """
    Fisher information of the pose from the measurements in use.

    Parameters
    ----------
    geometry : Geometry
    pose : array_like, shape (3,) or (N, 3) [m, m, rad]
    length_stddev, angle_stddev : float or array_like, shape (n,), optional
        Default the geometry's (lengths: of the reported lengths, divided by
        ``length_scale`` here).  ``np.inf`` drops that measurement.
    use_lengths, use_angles : array_like of bool, shape (n,) or (N, n), optional
        Which measurements are present (default all).

    Returns
    -------
    ndarray, shape (3, 3) or (N, 3, 3) [1/m^2, 1/(m rad), 1/rad^2]

    """
    pose = np.asarray(pose, dtype=float)
    sl = np.broadcast_to(geometry.length_stddev if length_stddev is None
                         else np.asarray(length_stddev, dtype=float), (geometry.n,))
    st = np.broadcast_to(geometry.angle_stddev if angle_stddev is None
                         else np.asarray(angle_stddev, dtype=float), (geometry.n,))
    if np.any(~(sl > 0)) or np.any(~(st > 0)):
        raise ValueError('length_stddev and angle_stddev must be > 0')
    sl = sl / geometry.length_scale                 # of the geometric lengths
    with np.errstate(invalid='ignore', divide='ignore'):
        # a platform point on its anchor (rho = 0) has no cable direction: NaN
        J_rho, J_theta = geometry.measurement_jacobians(pose)
    wl = 1.0 / sl ** 2 * (1.0 if use_lengths is None else np.asarray(use_lengths, float))
    wa = 1.0 / st ** 2 * (1.0 if use_angles is None else np.asarray(use_angles, float))
    wl = np.broadcast_to(wl, J_rho.shape[:-1])
    wa = np.broadcast_to(wa, J_theta.shape[:-1])
    # a measurement not in use contributes nothing, even where its Jacobian is NaN
    J_rho = np.where(wl[..., None] > 0, J_rho, 0.0)
    J_theta = np.where(wa[..., None] > 0, J_theta, 0.0)
    return (np.einsum('...ki,...k,...kj->...ij', J_rho, wl, J_rho)
            + np.einsum('...ki,...k,...kj->...ij', J_theta, wa, J_theta))


def cramer_rao_bound(geometry, pose, *, length_stddev=None, angle_stddev=None,
                     use_lengths=None, use_angles=None):
    """
    Cramer-Rao lower bound on the covariance of any unbiased pose estimator.

    Same parameters as :func:`fisher_information`; returns its inverse, shape
    (3, 3) or (N, 3, 3) [m^2, m rad, rad^2] (for a spatial robot: pose (7,),
    bound (6, 6), docs/spatial.md); NaN where the pose is unobservable
    from the measurements in use, and where the information is not finite (a
    platform point on the anchor of a cable in use: no cable direction).
    """
    if geometry.anchors.shape[1] == 3:              # spatial: docs/spatial.md, sect. 6
        from .spatial_estimators import cramer_rao_bound_spatial
        return cramer_rao_bound_spatial(geometry, pose, length_stddev=length_stddev,
                                        angle_stddev=angle_stddev, use_lengths=use_lengths,
                                        use_angles=use_angles)
    info = fisher_information(geometry, pose, length_stddev=length_stddev,
                              angle_stddev=angle_stddev, use_lengths=use_lengths,
                              use_angles=use_angles)
    out = np.full(info.shape, np.nan)
    finite = np.all(np.isfinite(info), axis=(-2, -1))
    ok = np.array(finite)   # (N,) or 0-d
    if np.any(finite):      # np.linalg.cond raises on NaN (SVD does not converge)
        ok[finite] = np.linalg.cond(info[finite]) < 1e12
    if np.any(ok):
        out[ok] = np.linalg.inv(info[ok])   # the bound *is* the inverse information
    return out
