"""Tests of cdpm_fk.core.tracking: the constant-velocity Kalman filter (no rclpy)."""

import math

import numpy as np
import pytest

from cdpm_fk.core.geometry import wrap_angle
from cdpm_fk.core.integrity import chi2_ppf
from cdpm_fk.core.tracking import ConstantVelocityTracker, cv_process_noise

Q_PSD = (0.5, 0.5, 2.0)            # [m^2/s^3, m^2/s^3, rad^2/s^3]
V0 = (0.2, 1.0)                    # [m/s, rad/s]
R = np.array([[2.0e-4, 3.0e-5, -1.0e-4],
              [3.0e-5, 1.0e-4, 2.0e-5],
              [-1.0e-4, 2.0e-5, 2.0e-3]])


def _simulate(rng, steps, dt_s):
    """Truth of a white-acceleration CV model starting near phi = pi, and measurements."""
    F = np.eye(6)
    F[0, 3] = F[1, 4] = F[2, 5] = dt_s
    Lq = np.linalg.cholesky(cv_process_noise(dt_s, Q_PSD))
    Lr = np.linalg.cholesky(R)
    s = np.concatenate([[1.0, 0.8, math.pi - 0.05],
                        rng.normal(0, [V0[0], V0[0], V0[1]])])
    truth, z = [], []
    for _ in range(steps):
        s = F @ s + Lq @ rng.standard_normal(6)
        truth.append(s.copy())
        m = s[:3] + Lr @ rng.standard_normal(3)
        m[2] = wrap_angle(m[2])
        z.append(m)
    return np.array(truth), np.array(z)


def _err(state, truth):
    e = state - truth
    e[2] = wrap_angle(e[2])
    return e


def test_nees_is_consistent_across_the_pi_wrap():
    rng = np.random.default_rng(42)
    runs, steps, dt_s = 40, 150, 0.01
    nees6, nees3, nis = [], [], []
    for _ in range(runs):
        truth, z = _simulate(rng, steps, dt_s)
        tr = ConstantVelocityTracker(linear_accel_psd=Q_PSD[0], angular_accel_psd=Q_PSD[2],
                                     initial_velocity_stddev=V0)
        for k in range(steps):
            assert tr.update(k * dt_s, z[k], R)
            x = np.concatenate([tr.pose, tr.velocity])
            assert -math.pi < x[2] <= math.pi
            e = _err(x, truth[k])
            P = tr.covariance
            if k >= 1:   # the first step starts from the truth's state prior, so skip it
                nees6.append(e @ np.linalg.solve(P, e))
                nees3.append(e[:3] @ np.linalg.solve(P[:3, :3], e[:3]))
                nis.append(tr.nis)
    n = len(nees6)
    # sample means of chi-square(6) / chi-square(3); 6000 correlated samples: +-8 %
    assert 6 * 0.92 < np.mean(nees6) < 6 * 1.08, np.mean(nees6)
    assert 3 * 0.92 < np.mean(nees3) < 3 * 1.08, np.mean(nees3)
    assert 3 * 0.92 < np.mean(nis) < 3 * 1.08, np.mean(nis)
    # the 99.9 % chi-square(3) point is exceeded about 0.1 % of the time, not 1 %
    assert np.count_nonzero(np.array(nees3) > chi2_ppf(0.999, 3)) < 0.005 * n


def test_filter_reduces_the_error_of_a_slow_motion():
    rng = np.random.default_rng(3)
    truth, z = _simulate(rng, 300, 0.01)
    tr = ConstantVelocityTracker(linear_accel_psd=Q_PSD[0], angular_accel_psd=Q_PSD[2],
                                 initial_velocity_stddev=V0)
    err_f, err_z = [], []
    for k in range(300):
        tr.update(k * 0.01, z[k], R)
        if k >= 50:
            err_f.append(_err(tr.pose, truth[k, :3]))
            err_z.append(_err(z[k], truth[k, :3]))
    rms_f = np.sqrt(np.mean(np.square(err_f), axis=0))
    rms_z = np.sqrt(np.mean(np.square(err_z), axis=0))
    assert np.all(rms_f < 0.8 * rms_z)


@pytest.mark.parametrize('t_next_s', [0.0, -1.0, 5.0])   # same time, backwards, long gap
def test_restart_on_time_going_back_or_a_gap(t_next_s):
    tr = ConstantVelocityTracker(max_gap_s=1.0)
    tr.update(0.0, [1.0, 1.0, 0.0], R)
    tr.update(0.01, [1.0, 1.0, 0.0], R)
    assert tr.restarts == 1
    tr.update(t_next_s, [2.0, 2.0, 1.0], R)
    assert tr.restarts == 2
    np.testing.assert_allclose(tr.pose, [2.0, 2.0, 1.0])
    np.testing.assert_allclose(tr.covariance[:3, :3], R)


def test_gate_rejects_a_jump_then_restarts():
    tr = ConstantVelocityTracker(gate_chi2=chi2_ppf(0.999, 3), max_gated=3,
                                 initial_velocity_stddev=(0.01, 0.01))
    for k in range(10):
        assert tr.update(k * 0.01, [1.0, 1.0, 0.0], R)
    assert not tr.update(0.10, [1.5, 1.0, 0.0], R)          # 35 sigma away: gated
    np.testing.assert_allclose(tr.pose[:2], [1.0, 1.0], atol=1e-3)
    assert not tr.update(0.11, [1.5, 1.0, 0.0], R)
    assert tr.update(0.12, [1.5, 1.0, 0.0], R)              # third in a row: restart
    assert tr.gated == 3 and tr.restarts == 2
    np.testing.assert_allclose(tr.pose, [1.5, 1.0, 0.0])


def test_bad_arguments():
    with pytest.raises(ValueError, match='spectral'):
        ConstantVelocityTracker(linear_accel_psd=0.0)
