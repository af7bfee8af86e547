"""
The 6-DOF constant-velocity filter (cdpm_fk.core.tracking.SpatialConstantVelocityTracker).

The truth follows the filter's own motion model (white acceleration on the
position and on the rotation about the fixed axes), the measurements are the
truth perturbed with a correlated 6x6 covariance about the fixed axes; the
filter's NEES over many seeded runs must average its dimension.
"""

import numpy as np
import pytest

from cdpm_fk.core.spatial_geometry import quat_to_matrix, rotation_error, rotvec_to_quat
from cdpm_fk.core.tracking import (cv_process_noise_axes, so3_exp, so3_left_jacobian,
                                   SpatialConstantVelocityTracker)


def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def test_so3_exp_and_left_jacobian_against_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(5):
        phi = rng.normal(size=3)
        np.testing.assert_allclose(so3_exp(phi), quat_to_matrix(rotvec_to_quat(phi)),
                                   atol=1e-12)
        J = so3_left_jacobian(phi)
        h = 1e-6
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            # exp(phi + d) exp(phi)^T = exp(J d): its rotation vector / h is column k
            M = so3_exp(phi + d) @ so3_exp(phi).T
            col = np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]]) / 2 / h
            np.testing.assert_allclose(col, J[:, k], atol=1e-6)


def _simulate(rng, steps, dt, q_lin, q_ang, Rm):
    """Truth on the filter's motion model and measurements with covariance Rm (fixed axes)."""
    Qpp, Qpv, _, Qvv = cv_process_noise_axes(dt, [q_lin] * 3 + [q_ang] * 3)
    Q = np.block([[Qpp, Qpv], [Qpv, Qvv]])
    Lq = np.linalg.cholesky(Q)
    Lr = np.linalg.cholesky(Rm)
    t, q = np.array([0.1, -0.2, 1.5]), rotvec_to_quat(np.array([0.4, -0.3, 1.2]))
    v, w = np.array([0.2, 0.0, -0.1]), np.array([0.0, 0.3, 0.5])
    truth, meas = [], []
    for _ in range(steps):
        n = Lq @ rng.standard_normal(12)           # (pos 6, vel 6) of (lin 3, ang 3)
        t = t + v * dt + n[:3]
        q = _quat_mul(rotvec_to_quat(w * dt + n[3:6]), q)
        v, w = v + n[6:9], w + n[9:12]
        e = Lr @ rng.standard_normal(6)
        truth.append((t.copy(), q / np.linalg.norm(q), v.copy(), w.copy()))
        meas.append(np.concatenate([t + e[:3], _quat_mul(rotvec_to_quat(e[3:]), q)]))
    return truth, meas


def test_nees_of_the_spatial_filter_matches_its_dimension():
    rng = np.random.default_rng(11)
    dt, q_lin, q_ang = 0.01, 0.5, 2.0
    A = rng.normal(size=(6, 6)) * 0.3 + np.eye(6)
    Rm = A @ A.T * np.array([1e-4] * 3 + [4e-4] * 3)[:, None] ** 0.5 \
        * np.array([1e-4] * 3 + [4e-4] * 3)[None, :] ** 0.5
    nees12, nees6, nis = [], [], []
    for run in range(15):
        truth, meas = _simulate(rng, 220, dt, q_lin, q_ang, Rm)
        tr = SpatialConstantVelocityTracker(linear_accel_psd=q_lin, angular_accel_psd=q_ang,
                                            initial_velocity_stddev=(1.0, 2.0))
        for k, (z, (t, q, v, w)) in enumerate(zip(meas, truth)):
            tr.update(k * dt, z, Rm)
            if k < 40:
                continue
            x = tr.pose
            e = np.concatenate([x[:3] - t, rotation_error(x[3:], q), tr.velocity - [*v, *w]])
            P = tr.covariance
            nees12.append(e @ np.linalg.solve(P, e))
            nees6.append(e[:6] @ np.linalg.solve(P[:6, :6], e[:6]))
            nis.append(tr.nis)
    # 15 runs x 180 correlated steps: the means are known to a few per cent
    assert 12.0 * 0.85 < np.mean(nees12) < 12.0 * 1.15, np.mean(nees12)
    assert 6.0 * 0.85 < np.mean(nees6) < 6.0 * 1.15, np.mean(nees6)
    assert 6.0 * 0.9 < np.mean(nis) < 6.0 * 1.1, np.mean(nis)


def test_spatial_filter_tracks_a_constant_rotation_rate_and_beats_the_measurements():
    rng = np.random.default_rng(5)
    dt, w = 0.005, np.array([0.2, -0.4, 0.8])
    Rm = np.diag([1e-4] * 3 + [3e-4] * 3)
    tr = SpatialConstantVelocityTracker(linear_accel_psd=1e-3, angular_accel_psd=1e-3)
    q0 = rotvec_to_quat(np.array([0.3, 0.2, -0.5]))
    err_f, err_m = [], []
    for k in range(600):
        q = _quat_mul(rotvec_to_quat(w * k * dt), q0)
        t = np.array([0.5 * k * dt, 0.0, 1.0])
        e = np.sqrt(np.diag(Rm)) * rng.standard_normal(6)
        z = np.concatenate([t + e[:3], _quat_mul(rotvec_to_quat(e[3:]), q)])
        assert tr.update(k * dt, z, Rm)
        if k > 300:
            err_f.append(np.linalg.norm(rotation_error(tr.pose[3:], q)))
            err_m.append(np.linalg.norm(rotation_error(z[3:], q)))
    np.testing.assert_allclose(tr.velocity, [0.5, 0, 0, *w], atol=0.05)
    assert np.mean(err_f) < 0.5 * np.mean(err_m)
    assert tr.pose[6] >= 0 and abs(np.linalg.norm(tr.pose[3:]) - 1) < 1e-12
    P = tr.covariance
    assert np.all(np.isfinite(P)) and np.all(np.linalg.eigvalsh(P) > 0)


def test_spatial_filter_gates_restarts_and_validates():
    with pytest.raises(ValueError):
        SpatialConstantVelocityTracker(linear_accel_psd=0.0)
    tr = SpatialConstantVelocityTracker(gate_chi2=30.0, max_gated=2, max_gap_s=0.5)
    R = np.eye(6) * 1e-4
    pose = np.array([0, 0, 1, 0, 0, 0, 1.0])
    tr.update(0.0, pose, R)
    tr.update(0.01, pose, R)
    far = np.array([1.0, 0, 1, 0, 0, 0, 1.0])
    assert not tr.update(0.02, far, R) and tr.gated == 1
    assert tr.update(0.03, far, R) and tr.restarts == 2         # second gated: restart
    np.testing.assert_allclose(tr.pose, far)
    assert tr.update(1.0, pose, R) and tr.restarts == 3         # gap > max_gap_s
