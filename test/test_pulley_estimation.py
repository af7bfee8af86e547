"""Fusion on the robot model: pulleys, reel offset and scale; scipy as the other optimiser."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from cdpm_fk import cramer_rao_bound, estimate, Geometry, wrap_angle

CONFIG = Path(__file__).resolve().parent.parent / 'config'
GP = Geometry.from_yaml(CONFIG / 'four_cable_pulleys.yaml')


def _poses(rng, n):
    return np.column_stack([rng.uniform(0.8, 2.2, n), rng.uniform(0.6, 1.4, n),
                            rng.uniform(-0.5, 0.5, n)])


def _big_pulleys():
    """Return the same frame with 10 cm pulleys: the model's effects well above the noise."""
    return dataclasses.replace(GP, pulley_radius=0.1)


@pytest.mark.parametrize('g', [GP, _big_pulleys()], ids=['3cm', '10cm'])
def test_noise_free_round_trip_every_measurement_subset(g):
    rng = np.random.default_rng(20)
    poses = _poses(rng, 40)
    L, T = g.inverse_kinematics(poses)
    nan = np.full_like(L, np.nan)
    for lengths, angles in ((L, T), (L, nan), (nan, T)):
        est = estimate(g, lengths, angles)
        assert np.all(est.valid)
        np.testing.assert_allclose(est.pose[:, :2], poses[:, :2], atol=1e-8)
        np.testing.assert_allclose(wrap_angle(est.pose[:, 2] - poses[:, 2]), 0.0, atol=1e-8)
    # a mixed subset: two cables with both, one length only, one angle only
    Lm, Tm = L.copy(), T.copy()
    Lm[:, 3] = np.nan
    Tm[:, 2] = np.nan
    est = estimate(g, Lm, Tm)
    assert np.all(est.valid)
    np.testing.assert_allclose(est.pose[:, :2], poses[:, :2], atol=1e-8)


def _neg_log_lik(g, L, T):
    sl, st = g.length_stddev / g.length_scale, g.angle_stddev

    def res(x):
        lp, tp = g.inverse_kinematics(x)
        r = np.concatenate([(g.geometric_lengths(L) - lp) / sl, wrap_angle(T - tp) / st])
        return np.where(np.isfinite(r), r, 1e3)
    return res


def test_fusion_is_the_maximum_likelihood_scipy_multistart():
    g = _big_pulleys()
    rng = np.random.default_rng(21)
    poses = _poses(rng, 25)
    L, T = g.inverse_kinematics(poses)
    L = g.reported_lengths(L) + rng.normal(0, 3 * g.length_stddev, L.shape)
    T = T + rng.normal(0, 3 * g.angle_stddev, T.shape)
    est = estimate(g, L, T, fault_exclusion=False)
    for k in range(len(poses)):
        res = _neg_log_lik(g, L[k], T[k])
        best = None
        for s in range(6):                                  # multi-started
            x0 = poses[k] + rng.normal(0, [0.1, 0.1, 0.2])
            sol = least_squares(res, x0, method='lm', xtol=1e-15, ftol=1e-15, gtol=1e-15)
            if best is None or sol.cost < best.cost:
                best = sol
        chi2_scipy = 2 * best.cost
        assert est.chi2[k] <= chi2_scipy * (1 + 1e-7) + 1e-9
        assert est.chi2[k] == pytest.approx(np.sum(res(est.pose[k]) ** 2), rel=1e-9)
        np.testing.assert_allclose(est.pose[k, :2], best.x[:2], atol=1e-6)
        assert abs(wrap_angle(est.pose[k, 2] - best.x[2])) < 1e-6


def test_covariance_is_the_inverse_information_of_finite_differences():
    """The fusion's covariance and the bound: the Fisher information of the pulley model."""
    g = _big_pulleys()
    rng = np.random.default_rng(22)
    for pose in _poses(rng, 5):
        h = 1e-6
        J = np.zeros((2 * g.n, 3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            lp, tp = g.inverse_kinematics(pose + e)
            lm, tm = g.inverse_kinematics(pose - e)
            J[:, j] = np.concatenate([(lp - lm), wrap_angle(tp - tm)]) / (2 * h)
        w = np.concatenate([(g.length_scale / g.length_stddev) ** 2, g.angle_stddev ** -2.0])
        crb = np.linalg.inv(J.T @ (w[:, None] * J))
        np.testing.assert_allclose(cramer_rao_bound(g, pose), crb, rtol=1e-6)
        L, T = g.inverse_kinematics(pose)
        est = estimate(g, g.reported_lengths(L), T)
        np.testing.assert_allclose(est.covariance, crb, rtol=1e-6)


def test_reported_lengths_with_offset_and_scale():
    """Reported = scale * l + offset: the estimate equals the one from the geometric lengths."""
    g = dataclasses.replace(GP, length_offset=[0.3, -1.2, 0.05, 2.0],
                            length_scale=[1.02, 0.98, 1.0, 1.001])
    rng = np.random.default_rng(23)
    poses = _poses(rng, 20)
    L, T = g.inverse_kinematics(poses)
    noise_l = rng.normal(0, 1, L.shape)
    T = T + rng.normal(0, g.angle_stddev, T.shape)
    reported = g.reported_lengths(L) + noise_l * g.length_stddev
    plain = dataclasses.replace(g, length_offset=0.0, length_scale=1.0,
                                length_stddev=g.length_stddev / g.length_scale)
    a = estimate(g, reported, T)
    b = estimate(plain, L + noise_l * g.length_stddev / g.length_scale, T)
    np.testing.assert_allclose(a.pose, b.pose, atol=1e-9)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-7)
    np.testing.assert_allclose(a.chi2, b.chi2, rtol=1e-7, atol=1e-9)
    # one row through the lean single-estimate lane, and a negative reported length
    one = estimate(g, np.ascontiguousarray(reported[0]), np.ascontiguousarray(T[0]))
    np.testing.assert_allclose(one.pose, a.pose[0], atol=1e-12)
    assert reported[0, 1] < 0.0 and one.used_lengths[1]
    np.testing.assert_allclose(cramer_rao_bound(g, poses[0]), cramer_rao_bound(plain, poses[0]))
    # the paper's methods map the lengths too (no pulleys there)
    pg = dataclasses.replace(g, pulley_radius=0.0)
    Lp, _ = pg.inverse_kinematics(poses)
    e = estimate(pg, pg.reported_lengths(Lp), method='lengths')
    np.testing.assert_allclose(e.pose, poses, atol=1e-8)


@pytest.mark.parametrize('method', ['lengths', 'angles', 'three_components', 'paper'])
def test_other_methods_refuse_a_pulley_robot(method):
    L, T = GP.inverse_kinematics([1.5, 1.0, 0.1])
    with pytest.raises(ValueError, match=f"method '{method}'.*pulleys.*method='fusion'"):
        estimate(GP, L, T, method=method)


def test_fault_exclusion_on_a_pulley_robot():
    g = _big_pulleys()
    rng = np.random.default_rng(24)
    poses = _poses(rng, 30)
    L, T = g.inverse_kinematics(poses)
    L = L + rng.normal(0, g.length_stddev, L.shape)
    T = T + rng.normal(0, g.angle_stddev, T.shape)
    T[:, 1] += np.deg2rad(15.0)
    est = estimate(g, L, T)
    assert np.mean(est.status == 'excluded') > 0.9
    assert np.all(est.excluded_angles[est.status == 'excluded', 1])


def test_the_point_anchor_model_is_biased_on_pulley_data():
    """Estimating a pulley robot with point anchors fails the test or is far off; the model not."""
    g = _big_pulleys()
    point = dataclasses.replace(g, pulley_radius=0.0)
    rng = np.random.default_rng(25)
    poses = _poses(rng, 200)
    L, T = g.inverse_kinematics(poses)
    L = L + rng.normal(0, g.length_stddev, L.shape)
    T = T + rng.normal(0, g.angle_stddev, T.shape)
    good = estimate(g, L, T, fault_exclusion=False)
    bad = estimate(point, L, T, fault_exclusion=False)
    err_good = good.pose - poses
    err_bad = bad.pose - poses
    nees_good = np.einsum('ki,kij,kj->k', err_good, np.linalg.inv(good.covariance), err_good)
    nees_bad = np.einsum('ki,kij,kj->k', err_bad, np.linalg.inv(bad.covariance), err_bad)
    assert 2.4 < nees_good.mean() < 3.6           # 200 samples: sd of the mean ~0.17
    assert nees_bad.mean() > 30.0
    assert np.median(bad.chi2) > 10 * np.median(good.chi2)


def test_newton_terms_of_the_pulley_model_match_finite_differences():
    """chi2, gradient, information and full Hessian of the Newton kernel over pulleys."""
    from cdpm_fk.core.kernels.newton import chi2_at, evaluate
    g = _big_pulleys()
    rng = np.random.default_rng(26)
    N = 10
    x = _poses(rng, N)
    L, T = g.inverse_kinematics(x + rng.normal(0, [0.05, 0.05, 0.2], (N, 3)))  # big residuals
    wl = np.where(rng.random((N, g.n)) < 0.8, 1.0 / g.length_stddev, 0.0)
    wa = np.where(rng.random((N, g.n)) < 0.8, 1.0 / g.angle_stddev, 0.0)
    table = np.ascontiguousarray(g.cable_table)

    def chi2(xk, k):
        rho, th = g.inverse_kinematics(xk)
        r = np.concatenate([(L[k] - rho) * wl[k], wrap_angle(T[k] - th) * wa[k]])
        return r @ r

    up = [0, 1, 2, 1, 3, 4, 2, 4, 5]
    rho, th, J_rho, J_theta = g.measurement_model(x)
    h, eye = 1e-4, np.eye(3)
    curvature = []
    for k in range(N):
        ev = np.array(evaluate(table, g.attachments, *x[k], L[k], np.cos(T[k]), np.sin(T[k]),
                               wl[k], wa[k]))
        A, H = ev[4:10][up].reshape(3, 3), ev[10:16][up].reshape(3, 3)
        J = np.concatenate([J_rho[k] * wl[k][:, None], J_theta[k] * wa[k][:, None]])
        np.testing.assert_allclose(A, J.T @ J, rtol=1e-10, atol=1e-6)
        assert ev[0] == pytest.approx(chi2(x[k], k), rel=1e-12)
        assert chi2_at(table, g.attachments, *x[k], L[k], np.cos(T[k]), np.sin(T[k]), wl[k],
                       wa[k]) == pytest.approx(ev[0], rel=1e-12)
        grad = np.array([(chi2(x[k] + h * e, k) - chi2(x[k] - h * e, k)) / (2 * h)
                         for e in eye])
        hess = np.array([[(chi2(x[k] + h * (ei + ej), k) - chi2(x[k] + h * (ei - ej), k)
                           - chi2(x[k] - h * (ei - ej), k) + chi2(x[k] - h * (ei + ej), k))
                          / (4 * h * h) for ej in eye] for ei in eye])
        scale = np.abs(hess).max()
        np.testing.assert_allclose(ev[1:4], -0.5 * grad, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(H, 0.5 * hess, rtol=0, atol=1e-6 * scale)
        curvature.append(np.abs(H - A).max() / scale)
    assert max(curvature) > 1e-2                          # the curvature terms matter here
