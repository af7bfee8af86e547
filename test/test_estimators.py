"""Estimators: round trips, batch, NaN subsets, invariances, ML optimality, Monte Carlo, faults."""

from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.optimize import least_squares

from cdpm_fk import cramer_rao_bound, estimate, fisher_information, Geometry, METHODS, wrap_angle

CONFIG = Path(__file__).resolve().parent.parent / 'config'
G3 = Geometry.from_yaml(CONFIG / 'default_robot.yaml')
G4 = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')
ROBOTS = {'3cables': G3, '4cables': G4}
POSES = {'3cables': [(1.0, 0.8, 0.1), (0.7, 1.1, -0.3), (1.3, 0.6, 0.4)],
         '4cables': [(1.5, 1.0, 0.2), (1.0, 0.8, -0.4), (2.0, 1.2, 0.5)]}
NAN = np.nan


def _pose_error(est, truth):
    err = np.asarray(est, dtype=float) - truth
    err[..., 2] = wrap_angle(err[..., 2])
    return err


def _noisy(geometry, pose, rng, N, scale=1.0):
    L, T = geometry.inverse_kinematics(np.asarray(pose, dtype=float))
    return (L + scale * geometry.length_stddev * rng.standard_normal((N, geometry.n)),
            T + scale * geometry.angle_stddev * rng.standard_normal((N, geometry.n)))


def _sensor_crlb_finite(geometry, pose, method):
    n = geometry.n
    use = {'lengths': dict(use_angles=np.zeros(n)), 'angles': dict(use_lengths=np.zeros(n))}
    return np.all(np.isfinite(cramer_rao_bound(geometry, pose, **use.get(method, {}))))


# -------------------------------------------------------------------- round trips
@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_noiseless_round_trip_every_method(robot, method):
    g = ROBOTS[robot]
    for pose in POSES[robot]:
        pose = np.array(pose)
        assert _sensor_crlb_finite(g, pose, method)       # the pose is determined
        L, T = g.inverse_kinematics(pose)
        est = estimate(g, L, T, method=method, initial_guess=pose + [0.02, -0.02, 0.05])
        assert est.valid and est.status == 'ok', (pose, est.status)
        np.testing.assert_allclose(_pose_error(est.pose, pose), 0.0, atol=1e-9)
        assert est.covariance.shape == (3, 3)
        np.testing.assert_array_equal(est.covariance, est.covariance.T)
        assert np.all(np.linalg.eigvalsh(est.covariance) > 0)
        assert est.chi2 == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('method', ['fusion', 'paper', 'three_components'])
@pytest.mark.parametrize('robot', ROBOTS)
def test_noiseless_round_trip_without_guess(robot, method):
    g = ROBOTS[robot]
    for pose in POSES[robot]:
        est = estimate(g, *g.inverse_kinematics(np.array(pose)), method=method)
        np.testing.assert_allclose(_pose_error(est.pose, pose), 0.0, atol=1e-9)


def test_three_angles_two_exact_solutions_guess_picks():
    """Three angles only: two poses fit exactly (docs/math.md, section 4); initial_guess picks."""
    pose = np.array([1.0, 0.8, 0.1])
    L, T = G3.inverse_kinematics(pose)
    for guess in (pose, pose + [0.05, 0.05, 0.1]):
        found = estimate(G3, angles=T, method='angles', initial_guess=guess)
        np.testing.assert_allclose(_pose_error(found.pose, pose), 0.0, atol=1e-9)


@pytest.mark.parametrize('guess', [None, (0.05, 0.05, 0.1)])
def test_fusion_three_angles_only_exact(guess):
    pose = np.array([1.0, 0.8, 0.1])
    L, T = G3.inverse_kinematics(pose)
    est = estimate(G3, angles=T, initial_guess=None if guess is None else pose + guess)
    assert est.valid
    np.testing.assert_allclose(_pose_error(est.pose, pose), 0.0, atol=1e-9)


# ------------------------------------------------------------------------- batch
def _noisy_rows(robot, count, seed):
    """Return the robot, its test poses cycled to ``count`` rows, noisy lengths, angles."""
    g = ROBOTS[robot]
    rng = np.random.default_rng(seed)
    poses = np.array([POSES[robot][k % 3] for k in range(count)])
    L, T = g.inverse_kinematics(poses)
    return (g, poses, L + g.length_stddev * rng.standard_normal(L.shape),
            T + g.angle_stddev * rng.standard_normal(T.shape))


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_batch_equals_single(robot, method):
    g, poses, L, T = _noisy_rows(robot, 24, 10)
    L[3, 1] = NAN                                          # a few missing values,
    T[5, 0] = NAN
    L[7], T[7] = NAN, NAN                                  # an unobservable row,
    T[9, 2] += np.radians(10)                              # and a fault
    guess = poses + 0.01
    batch = estimate(g, L, T, method=method, initial_guess=guess)
    assert batch.pose.shape == (24, 3) and batch.covariance.shape == (24, 3, 3)
    assert batch.valid.shape == batch.status.shape == batch.chi2.shape == (24,)
    assert not batch.valid[7]
    for k in range(24):
        one = estimate(g, L[k], T[k], method=method, initial_guess=guess[k])
        assert one.valid == batch.valid[k] and one.status == batch.status[k]
        np.testing.assert_allclose(one.pose, batch.pose[k], atol=1e-10, rtol=0)
        np.testing.assert_allclose(one.covariance, batch.covariance[k],
                                   atol=1e-10 * np.nanmax(np.abs(batch.covariance[k]),
                                                          initial=1.0), rtol=0)
        np.testing.assert_allclose(one.chi2, batch.chi2[k], atol=1e-9, rtol=1e-9)
        np.testing.assert_array_equal(one.excluded_angles, batch.excluded_angles[k])
        np.testing.assert_array_equal(one.excluded_lengths, batch.excluded_lengths[k])


@pytest.mark.parametrize('robot', ROBOTS)
def test_parallel_batch_equals_the_serial_driver(robot):
    """The prange batch (rows split across blocks and threads) equals the one-thread driver."""
    from cdpm_fk.core.estimators import _fusion_kernel
    import cdpm_fk.core.kernels.fusion as kf
    g, poses, L, T = _noisy_rows(robot, 3 * kf.BLOCK + 5, 19)
    L[3, 1], T[5, 0] = NAN, NAN
    L[7], T[7] = NAN, NAN
    T[9, 2] += np.radians(10)
    L[20:30] = NAN                                         # angles only: twin starts
    guess = poses + 0.01
    guess[::4] = NAN                                       # some rows without a guess
    for gs in (None, guess):
        batch = _fusion_kernel(g, L, T, g.length_stddev, g.angle_stddev, gs, True, 1e-3)
        one_thread = np.vstack([_fusion_kernel(g, L[k:k + 1], T[k:k + 1], g.length_stddev,
                                               g.angle_stddev, None if gs is None
                                               else gs[k:k + 1], True, 1e-3)
                                for k in range(L.shape[0])])
        np.testing.assert_array_equal(batch, one_thread)


@pytest.mark.parametrize('robot', ROBOTS)
def test_fusion_covariance_exactly_symmetric_positive_definite(robot):
    """Every row kind: plain, excluded fault, inconsistent, lengths only, angles only."""
    g, poses, L, T = _noisy_rows(robot, 40, 23)
    T[0:5, 1] += np.radians(10)                            # one fault: excluded
    T[5:10, 0] += np.radians(10)                           # two faults: inconsistent
    L[5:10, 1] += 0.3
    T[10:20] = NAN                                         # lengths only
    L[20:25] = NAN                                         # angles only
    est = estimate(g, L, T, initial_guess=poses)
    assert {'ok', 'excluded', 'inconsistent'} <= set(est.status)
    C = est.covariance[est.valid]
    assert C.shape[0] >= 35
    assert np.array_equal(C, np.swapaxes(C, -1, -2))
    assert np.all(np.linalg.eigvalsh(C) > 0.0)


# ----------------------------------------------------------------------- subsets
P0 = np.array([1.0, 0.8, 0.1])
L0, T0 = G3.inverse_kinematics(P0)


@pytest.mark.parametrize('length_mask, angle_mask, observable', [
    ((1, 1, 1), (1, 1, 1), True),
    ((1, 1, 0), (1, 1, 1), True),                          # cable 3 has only its angle
    ((1, 1, 1), (1, 0, 0), True),                          # cables 2, 3 only their lengths
    ((1, 0, 0), (1, 1, 1), True),
    ((0, 0, 0), (1, 1, 1), True),
    ((1, 1, 1), (0, 0, 0), True),
    ((1, 1, 0), (1, 0, 0), True),                          # exactly 3 measurements
    ((0, 1, 1), (0, 0, 1), True),
    ((1, 0, 0), (0, 0, 1), False),                         # two measurements
    ((0, 0, 0), (1, 1, 0), False),
    ((0, 0, 0), (0, 0, 0), False),
])
def test_fusion_nan_subsets(length_mask, angle_mask, observable):
    L = np.where(np.array(length_mask, bool), L0, NAN)
    T = np.where(np.array(angle_mask, bool), T0, NAN)
    est = estimate(G3, L, T, initial_guess=P0 + [0.03, -0.02, 0.05])
    assert est.valid is observable or est.valid == observable
    if observable:
        np.testing.assert_allclose(_pose_error(est.pose, P0), 0.0, atol=1e-9)
        np.testing.assert_array_equal(est.used_lengths, np.array(length_mask, bool))
        np.testing.assert_array_equal(est.used_angles, np.array(angle_mask, bool))
        assert est.dof == sum(length_mask) + sum(angle_mask) - 3
    else:
        assert est.status == 'unobservable'
        assert np.all(np.isnan(est.pose)) and np.all(np.isnan(est.covariance))


@pytest.mark.parametrize('method', METHODS)
def test_unobservable_input_never_raises(method):
    rows = [(np.full(3, NAN), np.full(3, NAN)), (np.full(3, NAN), None),
            (np.array([L0[0], NAN, NAN]), np.array([NAN, NAN, T0[2]])),
            (np.array([-1.0, 0.0, np.inf]), np.array([np.inf, NAN, NAN]))]
    for L, T in rows:
        est = estimate(G3, L, T, method=method)
        assert est.valid is False or est.valid == False  # noqa: E712
        assert np.all(np.isnan(est.pose)) and np.all(np.isnan(est.covariance))
    est = estimate(G3, np.stack([L0, np.full(3, NAN)]), np.stack([T0, np.full(3, NAN)]),
                   method=method, initial_guess=P0)
    np.testing.assert_array_equal(est.valid, [True, False])
    np.testing.assert_allclose(_pose_error(est.pose[0], P0), 0.0, atol=1e-9)


# ------------------------------------------------------------------- invariances
@pytest.mark.parametrize('robot, method', [
    (r, m) for r in ROBOTS for m in ('fusion', 'lengths', 'angles', 'paper')])
def test_invariant_under_cable_permutation(robot, method):
    g = ROBOTS[robot]
    rng = np.random.default_rng(20)
    order = rng.permutation(g.n)
    pose = np.array(POSES[robot][0])
    L, T = _noisy(g, pose, rng, 30)
    a = estimate(g, L, T, method=method, initial_guess=pose)
    b = estimate(g.subset(order), L[:, order], T[:, order], method=method, initial_guess=pose)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_allclose(_pose_error(a.pose, b.pose), 0.0, atol=1e-9)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-6, atol=1e-14)
    np.testing.assert_array_equal(a.excluded_angles[:, order], b.excluded_angles)


@pytest.mark.parametrize('method', ['fusion', 'lengths'])
@pytest.mark.parametrize('robot', ROBOTS)
def test_rigid_motion_of_the_base_frame(robot, method):
    """Move the whole frame: x' = R x + t, phi' = phi + alpha; covariance rotates."""
    g = ROBOTS[robot]
    rng = np.random.default_rng(21)
    pose = np.array(POSES[robot][0])      # [1] is close to a lengths-only singularity
    L, T = _noisy(g, pose, rng, 30)
    alpha, shift = 2.5, np.array([-0.7, 3.1])
    R = np.array([[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]])
    a = estimate(g, L, T, method=method, initial_guess=pose)
    guess = np.r_[R @ pose[:2] + shift, pose[2] + alpha]
    b = estimate(g.transformed(alpha, shift), L, wrap_angle(T + alpha), method=method,
                 initial_guess=guess)
    np.testing.assert_array_equal(a.valid, b.valid)
    assert np.count_nonzero(a.valid) >= 25
    mapped = np.column_stack([a.pose[:, :2] @ R.T + shift, a.pose[:, 2] + alpha])
    np.testing.assert_allclose(_pose_error(b.pose, mapped), 0.0, atol=1e-9)
    R3 = np.eye(3)
    R3[:2, :2] = R
    ok = a.valid
    np.testing.assert_allclose(b.covariance[ok], R3 @ a.covariance[ok] @ R3.T, rtol=1e-6,
                               atol=1e-9 * np.abs(a.covariance[ok]).max())


def test_fusion_common_stddev_scaling_at_documented_accuracy():
    """
    Scaling both stddevs by k: same ML pose, covariance times k^2.

    Asserted to the accuracy the solver documents (steps < 0.1 % of a sigma).
    """
    rng = np.random.default_rng(22)
    for g, pose in ((G3, POSES['3cables'][0]), (G4, POSES['4cables'][0])):
        L, T = _noisy(g, pose, rng, 40)
        a = estimate(g, L, T, fault_exclusion=False)       # the chi2 test is not scale-free
        for k in (0.25, 3.0):
            b = estimate(g, L, T, length_stddev=k * g.length_stddev,
                         angle_stddev=k * g.angle_stddev, fault_exclusion=False)
            d = _pose_error(a.pose, b.pose)
            sig = np.einsum('ni,nij,nj->n', d, np.linalg.inv(a.covariance), d) ** 0.5
            assert sig.max() < 3e-3
            np.testing.assert_allclose(b.covariance, k ** 2 * a.covariance, rtol=1e-2)
            np.testing.assert_allclose(b.chi2, a.chi2 / k ** 2, rtol=1e-3)


def test_fusion_common_stddev_scaling_exact():
    rng = np.random.default_rng(22)
    g, pose = G4, POSES['4cables'][0]
    L, T = _noisy(g, pose, rng, 40)
    a = estimate(g, L, T, fault_exclusion=False)
    b = estimate(g, L, T, length_stddev=3 * g.length_stddev, angle_stddev=3 * g.angle_stddev,
                 fault_exclusion=False)
    np.testing.assert_allclose(_pose_error(a.pose, b.pose), 0.0, atol=1e-8)
    np.testing.assert_allclose(b.covariance, 9 * a.covariance, rtol=1e-6)


def test_atan2_small_is_libm_atan2_to_an_ulp():
    """
    The kernels' residual angle is libm's atan2 within 1 ulp (2 at its branch's edge).

    On the fast branch (``|y| <= x / 8``) over many scales, at its boundary, and
    the fallback (large angles, every quadrant, zeros, infinities, NaN) exactly.
    """
    import math

    from cdpm_fk.core.kernels.linalg import atan2_small
    rng = np.random.default_rng(11)
    e = np.concatenate([rng.normal(0.0, s, 4000) for s in (1e-9, 1e-5, 1e-3, 3e-2)]
                       + [rng.uniform(-0.1244, 0.1244, 4000)])
    scale = 10.0 ** rng.uniform(-3, 3, e.size)
    y, x = np.sin(e) * scale, np.cos(e) * scale
    got = np.array([atan2_small(a, b) for a, b in zip(y, x)])
    ref = np.array([math.atan2(a, b) for a, b in zip(y, x)])
    assert np.all(np.abs(got - ref) <= np.spacing(np.abs(ref)))
    edge = np.nextafter(0.125, 0.0) * 1.0                 # y just inside |y| <= x / 8
    for yy, xx in ((edge, 1.0), (-edge, 1.0), (0.125, 1.0), (0.125 * 3.7, 3.7)):
        assert abs(atan2_small(yy, xx) - math.atan2(yy, xx)) <= 2 * np.spacing(0.125)
    for yy, xx in ((0.2, 1.0), (1.0, -1.0), (-1.0, -1e-3), (3.0, 0.0), (-2.0, 0.0),
                   (0.0, -1.0), (-0.0, -1.0), (0.0, 0.0), (-0.0, 0.0), (1.0, math.inf),
                   (math.inf, 1.0), (math.inf, math.inf), (-math.inf, -math.inf)):
        assert atan2_small(yy, xx) == math.atan2(yy, xx), (yy, xx)
    assert math.copysign(1.0, atan2_small(-0.0, 2.0)) == -1.0
    assert math.isnan(atan2_small(math.nan, 1.0)) and math.isnan(atan2_small(0.1, math.nan))


# ------------------------------------------------------------- Newton kernel
@pytest.mark.parametrize('robot', ROBOTS)
def test_newton_terms_match_finite_differences(robot):
    """chi2, gradient, information and full Hessian of the Newton kernel, vs numerics."""
    from cdpm_fk.core.kernels.newton import evaluate
    g = ROBOTS[robot]
    rng = np.random.default_rng(12)
    N = 8
    poses = np.array([POSES[robot][k % 3] for k in range(N)], dtype=float)
    L, T = _noisy(g, poses[0], rng, N, scale=5.0)          # far from the poses: curvature
    x = poses + rng.normal(0.0, [0.05, 0.05, 0.3], (N, 3))
    wl = np.where(rng.random((N, g.n)) < 0.8, 1.0 / g.length_stddev, 0.0)
    wa = np.where(rng.random((N, g.n)) < 0.8, 1.0 / g.angle_stddev, 0.0)

    def chi2(xk, k):
        rho, th = g.inverse_kinematics(xk)
        r = np.concatenate([(L[k] - rho) * wl[k], wrap_angle(T[k] - th) * wa[k]])
        return r @ r

    ev = np.array([evaluate(g.anchors, g.attachments, *x[k], L[k], np.cos(T[k]), np.sin(T[k]),
                            wl[k], wa[k]) for k in range(N)])
    c, b = ev[:, 0], ev[:, 1:4].T
    up = [0, 1, 2, 1, 3, 4, 2, 4, 5]                       # upper entries -> 3x3
    A, H = ev[:, 4:10][:, up].reshape(N, 3, 3), ev[:, 10:16][:, up].reshape(N, 3, 3)
    rho, th, J_rho, J_theta = g.measurement_model(x)
    J = np.concatenate([J_rho * wl[..., None], J_theta * wa[..., None]], axis=1)
    np.testing.assert_allclose(A, np.einsum('nmi,nmj->nij', J, J), rtol=1e-12, atol=1e-9)
    h, eye = 1e-4, np.eye(3)
    for k in range(N):
        assert c[k] == pytest.approx(chi2(x[k], k), rel=1e-12)
        grad = np.array([(chi2(x[k] + h * e, k) - chi2(x[k] - h * e, k)) / (2 * h)
                         for e in eye])
        hess = np.array([[(chi2(x[k] + h * (ei + ej), k) - chi2(x[k] + h * (ei - ej), k)
                           - chi2(x[k] - h * (ei - ej), k) + chi2(x[k] - h * (ei + ej), k))
                          / (4 * h * h) for ej in eye] for ei in eye])
        scale = np.abs(hess).max()
        np.testing.assert_allclose(b[:, k], -0.5 * grad, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(H[k], 0.5 * hess, rtol=0, atol=1e-6 * scale)
        assert np.abs(H[k] - A[k]).max() > 1e-3 * scale    # the curvature term matters here


# ------------------------------------------------------------- ML optimality
def _ml_reference(g, L, T, x0, sl, st):
    def residuals(x):
        rho, theta = g.inverse_kinematics(x)
        r = np.concatenate([(L - rho) / sl, wrap_angle(T - theta) / st])
        return r[np.isfinite(r)]
    return least_squares(residuals, x0, method='lm', xtol=1e-15, ftol=1e-15, gtol=1e-15)


def _ml_distances(g, N, seed, scale=1.0):
    rng = np.random.default_rng(seed)
    pose = np.array(POSES['3cables' if g.n == 3 else '4cables'][0])
    L, T = _noisy(g, pose, rng, N, scale)
    L[::5, 0] = NAN                                        # some subsets too
    est = estimate(g, L, T, fault_exclusion=False)
    out = []
    for k in range(N):
        ref = _ml_reference(g, L[k], T[k], pose, g.length_stddev, g.angle_stddev)
        d = _pose_error(est.pose[k], ref.x)
        info = fisher_information(g, ref.x, use_lengths=np.isfinite(L[k]))
        out.append((np.abs(d).max(), np.sqrt(d @ info @ d), est.chi2[k], 2 * ref.cost))
    return np.array(out)


@pytest.mark.parametrize('robot', ROBOTS)
def test_fusion_is_the_ml_minimiser_at_documented_accuracy(robot):
    """Fusion vs scipy least_squares: within 2e-3 sigma, same chi-square."""
    res = _ml_distances(ROBOTS[robot], 60, 30)
    assert res[:, 1].max() < 3e-3
    np.testing.assert_allclose(res[:, 2], res[:, 3], rtol=1e-5, atol=1e-9)
    assert np.all(res[:, 2] >= res[:, 3] - 1e-9 * (1 + res[:, 3]))


@pytest.mark.parametrize('robot', ROBOTS)
def test_fusion_equals_least_squares_to_1e7(robot):
    res = _ml_distances(ROBOTS[robot], 60, 30)
    assert res[:, 0].max() < 1e-7


@pytest.mark.parametrize('L, guess', [
    ([1.3065840725759652, 0.8167066838704059, 1.203690181578362],
     [1.341300269923579, 1.1836730082555713, 0.13542479861588763]),
    ([1.30120700382207, 0.7825975238342102, 1.23950015087434],
     [1.3355580237089644, 1.2265469641163051, 0.15119636447821483])])
def test_stopping_rule_at_a_singular_optimum(L, guess, monkeypatch):
    """
    Three lengths whose least-squares optimum has concurrent cable lines.

    Newton converges fast there but the information goes singular: the loose
    stop must not hand out the nearly converged iterate as a valid pose with a
    metres-wide covariance (which the node then tracked from, onto the wrong
    branch, in ``test_silent_topic_falls_back_to_the_other_sensor``); it
    iterates to the end as the strict rule does.  Inputs logged from that test.
    """
    import cdpm_fk.core.estimators as est_mod
    T = [NAN] * 3
    loose = estimate(G3, L, T, initial_guess=guess)
    monkeypatch.setattr(est_mod, '_NEWTON_TOL', 1e-15)
    monkeypatch.setattr(est_mod, '_PARAMS', {})            # (the kernel's parameters)
    strict = estimate(G3, L, T, initial_guess=guess)
    assert loose.status == strict.status == 'unobservable' and not loose.valid


@pytest.mark.parametrize('robot', ROBOTS)
def test_newton_stopping_rule_costs_nothing_statistically(robot, monkeypatch):
    """
    The default stop (a full Newton step below 1e-6 chi2) against iterating to 1e-15.

    Over random poses and orientations of the workspace: poses within 1e-4 sigma,
    covariances within 1 %, chi-squares within 1e-6 (the quadratic model's value
    at the returned pose), and the same status everywhere.
    """
    import cdpm_fk.core.estimators as est_mod
    g = ROBOTS[robot]
    rng = np.random.default_rng(41)
    N = 3000
    poses = np.column_stack([rng.uniform(*g.workspace[0], N), rng.uniform(*g.workspace[1], N),
                             rng.uniform(-np.pi, np.pi, N)])
    rho, th = g.inverse_kinematics(poses)
    L = rho + g.length_stddev * rng.standard_normal(rho.shape)
    T = th + g.angle_stddev * rng.standard_normal(rho.shape)
    a = estimate(g, L, T)
    monkeypatch.setattr(est_mod, '_NEWTON_TOL', 1e-15)
    monkeypatch.setattr(est_mod, '_REL_TOL', 1e-15)
    monkeypatch.setattr(est_mod, '_PARAMS', {})            # (the kernel's parameters)
    b = estimate(g, L, T)
    np.testing.assert_array_equal(a.status, b.status)
    ok = a.valid
    assert np.count_nonzero(ok) > 0.95 * N
    d = _pose_error(a.pose[ok], b.pose[ok])
    sig = np.einsum('ni,nij,nj->n', d, np.linalg.inv(b.covariance[ok]), d) ** 0.5
    assert sig.max() < 1e-4
    scale = np.abs(b.covariance[ok]).max(axis=(1, 2))[:, None, None]
    assert (np.abs(a.covariance[ok] - b.covariance[ok]) / scale).max() < 1e-2
    np.testing.assert_allclose(a.chi2[ok], b.chi2[ok], rtol=0, atol=1e-6)


# ------------------------------------------------------------------ Monte Carlo
MC_CASES = [
    ('3cables', (1.0, 0.8, 0.1), 1.0), ('3cables', (1.1, 0.9, np.radians(170)), 1.0),
    ('3cables', (0.9, 0.8, np.radians(-170)), 1.0),
    ('4cables', (1.5, 1.0, 0.2), 0.3), ('4cables', (1.4, 1.1, np.radians(170)), 0.3),
    ('4cables', (1.6, 0.9, np.radians(-170)), 0.3),
]
MC_N = 10000


@pytest.mark.parametrize('robot, pose, scale', MC_CASES)
def test_monte_carlo_fusion_nees_coverage_efficiency(robot, pose, scale):
    """
    NEES mean ~ chi2(3N)/N, 95 % ellipsoid coverage, RMS within 3 % of the CRLB.

    The 4-cable robot is run at 0.3 x its YAML noise: at full noise its small
    platform makes phi so uncertain that even the exact ML (scipy) sits ~10 %
    above the bound (not asymptotic); the check here is of efficiency.
    """
    g = ROBOTS[robot]
    pose = np.array(pose)
    sl, st = scale * g.length_stddev, scale * g.angle_stddev
    rng = np.random.default_rng(100 + MC_CASES.index((robot, tuple(pose), scale)))
    L, T = _noisy(g, pose, rng, MC_N, scale)
    est = estimate(g, L, T, length_stddev=sl, angle_stddev=st)
    assert np.all(est.valid)
    err = _pose_error(est.pose, pose)
    nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(est.covariance), err)
    lo, hi = stats.chi2.ppf([5e-4, 1 - 5e-4], 3 * MC_N) / MC_N
    assert lo < nees.mean() < hi
    inside = np.count_nonzero(nees <= stats.chi2.ppf(0.95, 3))
    k_lo, k_hi = stats.binom.ppf([5e-4, 1 - 5e-4], MC_N, 0.95)
    assert k_lo <= inside <= k_hi
    crlb = cramer_rao_bound(g, pose, length_stddev=sl, angle_stddev=st)
    ratio = np.sqrt(np.mean(err ** 2, axis=0) / np.diag(crlb))
    assert np.all(np.abs(ratio - 1.0) < 0.03), ratio


def test_lengths_only_four_cables_covariance_covers_the_flat_phi_valley():
    """
    Lengths only on the 4-cable robot: far from Gaussian in phi, still honest.

    The local inverse information alone puts ~1.2 % of the errors above NEES
    16.27 (chi2_3 at 0.999); the profile-likelihood covariance keeps it below
    1 % (0.5 %), close to the 0.3 % at which the truth itself has chi2 - chi2_min
    above 16.27, and the 95 % ellipsoid holds at least 95 %.
    """
    rng = np.random.default_rng(21)
    N = 2000
    poses = np.column_stack([rng.uniform(*G4.workspace[0], N), rng.uniform(*G4.workspace[1], N),
                             rng.uniform(-0.5, 0.5, N)])
    L = G4.inverse_kinematics(poses)[0] + G4.length_stddev * rng.standard_normal((N, 4))
    est = estimate(G4, L, None, initial_guess=poses)
    assert np.all(est.valid) and np.mean(est.status == 'ok') > 0.99   # 1e-3 false alarms
    err = _pose_error(est.pose, poses)
    nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(est.covariance), err)
    assert np.mean(nees > 16.27) < 0.01
    assert np.mean(nees <= stats.chi2.ppf(0.95, 3)) >= 0.95
    assert 2.0 < nees.mean() < 4.0
    # the growth is where the cost is flat or has a twin: the median phi deviation
    # stays useful (0.22 rad; the local information alone says 0.07)
    assert np.median(np.sqrt(est.covariance[:, 2, 2])) < 0.3


def test_lengths_only_exact_twin_is_covered_either_way():
    """
    A regular 8-cable robot has an exact lengths-only twin 1.4 rad away in phi.

    Without a guess the estimate lands in either; a narrow twin falls between
    the 5 deg profile points, so it is refined and counted as a point mass: the
    covariance covers both, every NEES below chi2_3(0.999).
    """
    n = 8
    ang = 2 * np.pi * np.arange(n) / n
    g = Geometry(anchors=2.0 * np.column_stack([np.cos(ang), np.sin(ang)]),
                 attachments=0.3 * np.column_stack([np.cos(ang + 0.4), np.sin(ang + 0.4)]),
                 length_stddev=0.002)
    pose = np.array([0.1, -0.2, 0.3])
    rng = np.random.default_rng(22)
    L = g.inverse_kinematics(pose)[0] + 0.002 * rng.standard_normal((60, n))
    est = estimate(g, L, None)
    err = _pose_error(est.pose, pose)
    assert np.any(np.abs(err[:, 2]) > 1.0) and np.any(np.abs(err[:, 2]) < 0.05)   # both
    nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(est.covariance), err)
    assert np.all(nees < 16.27), nees.max()
    assert np.all(np.sqrt(est.covariance[:, 2, 2]) > 0.5)


def test_lengths_only_near_quadratic_cost_keeps_the_inverse_information():
    """
    Eight lengths fix phi well: the profile adds (almost) nothing to the CRLB.

    The robot is irregular on purpose: with anchors and attachments on circles at
    the same angular steps, lengths alone have an exact mirror twin, and the
    profile (rightly) covers it.
    """
    n = 8
    ang = 2 * np.pi * np.arange(n) / n + np.array([0, .3, -.2, .1, .4, -.3, .2, -.1])
    rad = np.array([.30, .22, .35, .18, .27, .33, .20, .25])
    g = Geometry(anchors=2.0 * np.column_stack([np.cos(ang), np.sin(ang)]),
                 attachments=rad[:, None] * np.column_stack([np.cos(2 * ang + 0.4),
                                                             np.sin(2 * ang + 0.4)]),
                 length_stddev=0.002)
    pose = np.array([0.1, -0.2, 0.3])
    rng = np.random.default_rng(22)
    L = g.inverse_kinematics(pose)[0] + 0.002 * rng.standard_normal((50, n))
    est = estimate(g, L, None, initial_guess=pose)
    ok = est.status == 'ok'                                # (a chi2 false alarm inflates)
    assert np.count_nonzero(ok) >= 45
    crlb = cramer_rao_bound(g, est.pose[ok], use_angles=np.zeros(n))
    # generalised eigenvalues of (covariance, CRLB): changed only by what the
    # observed curvature of the profile differs from the expected one (a few %)
    lam = np.linalg.eigvals(np.linalg.solve(crlb, est.covariance[ok])).real
    assert 0.95 < lam.min() and lam.max() < 1.2
    assert np.median(np.abs(lam - 1.0).max(axis=-1)) < 0.05


@pytest.mark.parametrize('robot, pose, scale', [c for c in MC_CASES if abs(c[1][2]) > 2.5])
def test_paper_orientation_bias_near_180_fusion_none(robot, pose, scale):
    g = ROBOTS[robot]
    pose = np.array(pose)
    sl, st = scale * g.length_stddev, scale * g.angle_stddev
    L, T = _noisy(g, pose, np.random.default_rng(40), 4000, scale)
    sigma_phi = np.sqrt(cramer_rao_bound(g, pose, length_stddev=sl, angle_stddev=st)[2, 2])
    bias = {}
    for method in ('paper', 'fusion'):
        est = estimate(g, L, T, length_stddev=sl, angle_stddev=st, method=method)
        err = _pose_error(est.pose[est.valid], pose)
        bias[method] = err[:, 2].mean()
    assert abs(bias['paper']) > 1.0 * sigma_phi           # pulled toward phi = 0
    assert abs(bias['fusion']) < 0.2 * sigma_phi


# ------------------------------------------------------------------- ValueErrors
@pytest.mark.parametrize('kwargs, pattern', [
    (dict(lengths=np.ones(3)), r'lengths: expected shape \(4,\) or \(N, 4\) for a 4-cable'),
    (dict(lengths=np.ones(4), angles=np.ones(3)), r'angles: expected shape \(4,\)'),
    (dict(lengths=np.ones((2, 4)), angles=np.ones((3, 4))),
     r'lengths and angles must have the same shape'),
    (dict(lengths=np.ones(4), length_stddev=-0.01), r'length_stddev: .*finite and > 0'),
    (dict(lengths=np.ones(4), angle_stddev=0.0), r'angle_stddev: .*finite and > 0'),
    (dict(lengths=np.ones(4), angle_stddev=[0.1, np.nan, 0.1, 0.1]), r'angle_stddev'),
    (dict(lengths=np.ones(4), length_stddev=[0.1, 0.1]),
     r'length_stddev: expected a scalar or shape \(4,\)'),
    (dict(lengths=np.ones(4), method='kalman'), r"method: expected one of .*'kalman'"),
    (dict(lengths=np.ones(4), initial_guess=[1.0, 2.0]),
     r'initial_guess: expected shape \(3,\) or \(1, 3\)'),
    (dict(lengths=np.ones((5, 4)), initial_guess=np.zeros((4, 3))),
     r'initial_guess: expected shape \(3,\) or \(5, 3\)'),
    (dict(lengths=np.ones(4), false_alarm_rate=0.0), r'false_alarm_rate'),
])
def test_estimate_value_errors(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        estimate(G4, **kwargs)


# ------------------------------------------------------------------ integrity
def _clean_4cable(seed):
    rng = np.random.default_rng(seed)
    pose = np.array(POSES['4cables'][0])
    L, T = _noisy(G4, pose, rng, 1)
    return pose, L[0], T[0]


@pytest.mark.parametrize('cable', range(4))
def test_fault_exclusion_angle_off_by_10_deg(cable):
    pose, L, T = _clean_4cable(50 + cable)
    assert estimate(G4, L, T).status == 'ok'
    T[cable] += np.radians(10.0)
    est = estimate(G4, L, T)
    assert est.status == 'excluded' and est.valid
    expect = np.zeros(4, bool)
    expect[cable] = True
    np.testing.assert_array_equal(est.excluded_angles, expect)
    assert not np.any(est.excluded_lengths)
    assert est.excluded_names(G4) == [f'{G4.names[cable]}/angle']
    assert not est.used_angles[cable] and est.dof == 4
    err = _pose_error(est.pose, pose)
    assert err @ np.linalg.solve(est.covariance, err) < stats.chi2.ppf(0.999, 3)
    assert est.chi2 < stats.chi2.ppf(0.999, 4)


@pytest.mark.parametrize('cable', range(4))
def test_fault_exclusion_slack_cable_10_cm(cable):
    """
    A slack cable reading 10 cm long, over 200 noisy samples of one pose.

    Identification is statistical: some noise draws leave two explanations that
    disagree on the pose, and those must come back 'inconsistent' with a
    covariance that still covers the truth, never as a confident wrong pose.
    """
    rng = np.random.default_rng(60 + cable)
    pose = np.array(POSES['4cables'][0])
    L, T = _noisy(G4, pose, rng, 200)
    L[:, cable] += 0.10
    est = estimate(G4, L, T)
    assert np.all(est.valid) and set(est.status) <= {'excluded', 'inconsistent'}
    excluded = est.status == 'excluded'
    right = excluded & est.excluded_lengths[:, cable]
    assert right.mean() >= 0.85
    assert np.count_nonzero(excluded & ~right) <= 4                 # <= 2 % wrong
    assert not np.any(est.excluded_angles[right])
    err = _pose_error(est.pose, pose)
    nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(est.covariance), err)
    assert np.mean(nees > stats.chi2.ppf(0.999, 3)) <= 0.02
    assert np.all(est.chi2[right] < stats.chi2.ppf(0.999, 4))


def test_fault_without_redundancy_is_inconsistent_and_inflated():
    """Four lengths only (one redundant measurement): detected, not excludable."""
    pose, L, T = _clean_4cable(70)
    L[2] += 0.10
    est = estimate(G4, L, None)
    raw = estimate(G4, L, None, fault_exclusion=False)
    assert est.status == 'inconsistent' and est.valid and est.dof == 1
    assert est.chi2 > stats.chi2.ppf(0.999, 1)
    np.testing.assert_allclose(est.covariance, raw.covariance * est.chi2 / est.dof, rtol=1e-9)
    assert not np.any(est.excluded_lengths)


def _chi2_at_pose(g, est, L, T, sl, st):
    rho, th = g.inverse_kinematics(est.pose)
    r = np.concatenate([np.where(est.used_lengths, (L - rho) / sl, 0.0),
                        np.where(est.used_angles, wrap_angle(T - th) / st, 0.0)], axis=-1)
    return (r * r).sum(-1)


@pytest.mark.parametrize('robot', ROBOTS)
def test_reported_chi2_is_that_of_the_used_measurements_at_the_pose(robot):
    """
    Faulty data too: chi2 is the residual chi-square at the returned pose.

    (A Newton run that stopped unconverged once reported its quadratic model's
    value, -1047, in an exclusion re-solve, and the bogus fit won.)
    """
    g, poses, L, T = _noisy_rows(robot, 60, 44)
    T[:20, 0] += np.radians(10)                            # angle faults
    L[20:40, 1] += 0.1                                     # slack cables
    est = estimate(g, L, T, initial_guess=poses)
    ok = est.valid
    assert {'ok', 'excluded'} <= set(est.status[ok])
    np.testing.assert_allclose(est.chi2[ok], _chi2_at_pose(g, est, L, T, g.length_stddev,
                                                           g.angle_stddev)[ok],
                               rtol=1e-6, atol=1e-6)


def test_fault_study_row_that_once_reported_a_negative_chi2():
    g = G3
    L = np.array([1.4425422730581754, 1.225535998144785, 0.9774096223784844])
    T = np.array([-0.8254107563603474, -2.1024842069561167, 2.4059733574053768])
    sl, st = 0.015, np.radians(1.15)
    for est in (estimate(g, L, T, length_stddev=sl, angle_stddev=st,
                         initial_guess=[1.1833333333333333, 0.85, 0.0]),
                estimate(g, L[None], T[None], length_stddev=sl, angle_stddev=st,
                         initial_guess=[[1.1833333333333333, 0.85, 0.0]])):
        assert np.all(est.status == 'inconsistent')
        assert np.all(np.abs(est.chi2 - _chi2_at_pose(g, est, L, T, sl, st)) < 1e-6)


def test_two_faults_are_inconsistent():
    pose, L, T = _clean_4cable(71)
    T[1] += 0.2
    T[3] -= 0.2
    L[2] += 0.1
    est = estimate(G4, L, T)
    raw = estimate(G4, L, T, fault_exclusion=False)
    assert est.status == 'inconsistent'
    assert np.all(np.diag(est.covariance) > np.diag(raw.covariance) * 5)


def test_fault_free_false_alarm_rate():
    """On clean data the test fails at about the requested false-alarm rate."""
    g, pose = G4, POSES['4cables'][0]
    L, T = _noisy(g, pose, np.random.default_rng(80), 20000)
    est = estimate(g, L, T, false_alarm_rate=0.01)
    flagged = np.count_nonzero(est.status != 'ok')
    lo, hi = stats.binom.ppf([5e-4, 1 - 5e-4], 20000, 0.01)
    assert lo <= flagged <= hi


def test_platform_point_on_an_anchor_does_not_raise():
    """A cable of zero length (its platform point on its anchor): an estimate, no exception."""
    g = G3
    pose = np.array([0.2, 1.9, 0.0])                       # P_1 = b_1 exactly
    L, T = g.inverse_kinematics(pose)
    assert L[0] == 0.0
    est = estimate(g, L, T)                                # no exception
    assert est.valid in (True, False)
    if est.valid:
        assert np.all(np.isfinite(est.pose)) and np.all(np.isfinite(est.covariance))


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_batch_rows_without_a_guess_equal_single_solves_without_one(robot, method):
    """A NaN row of ``initial_guess`` means no guess for that row (not a guess at 0)."""
    g, poses, L, T = _noisy_rows(robot, 12, 13)
    L[1::4] = NAN                                          # some angles-only rows
    T[2::4] = NAN                                          # some lengths-only rows
    guess = poses + 0.01
    guess[::2] = NAN
    batch = estimate(g, L, T, method=method, initial_guess=guess)
    for k in range(12):
        one = estimate(g, L[k], T[k], method=method,
                       initial_guess=None if k % 2 == 0 else guess[k])
        assert one.valid == batch.valid[k] and one.status == batch.status[k], k
        np.testing.assert_allclose(one.pose, batch.pose[k], atol=1e-10, rtol=0, err_msg=k)


def _assert_single_equals_batch(g, L, T, guess, batch):
    """Every row solved alone equals its batch row (status, flags, pose, covariance, chi2)."""
    for k in range(L.shape[0]):
        one = estimate(g, L[k], T[k], initial_guess=None if guess is None else guess[k])
        assert one.valid == batch.valid[k] and one.status == batch.status[k], k
        assert one.dof == batch.dof[k]
        np.testing.assert_array_equal(one.used_lengths, batch.used_lengths[k])
        np.testing.assert_array_equal(one.used_angles, batch.used_angles[k])
        np.testing.assert_array_equal(one.excluded_lengths, batch.excluded_lengths[k])
        np.testing.assert_array_equal(one.excluded_angles, batch.excluded_angles[k])
        if not one.valid:
            assert np.all(np.isnan(one.pose)) and np.all(np.isnan(one.covariance))
            assert np.isnan(one.chi2) and np.isnan(batch.chi2[k])
            continue
        np.testing.assert_allclose(one.pose, batch.pose[k], atol=1e-10, rtol=0)
        np.testing.assert_allclose(one.covariance, batch.covariance[k], rtol=0,
                                   atol=1e-10 * np.abs(batch.covariance[k]).max())
        assert one.chi2 == pytest.approx(batch.chi2[k], rel=1e-9, abs=1e-9)


@pytest.mark.parametrize('robot', ROBOTS)
def test_single_with_angle_only_cables_equals_the_batch(robot):
    """Single solves with a cable's length missing (two loop-closure passes) equal the batch."""
    g, poses, L, T = _noisy_rows(robot, 3 * ROBOTS[robot].n, 14)
    n = g.n
    for k in range(L.shape[0]):
        L[k, k % n] = NAN                                  # one length missing per row
        if k % 3 == 1:
            L[k, (k + 1) % n] = NAN                        # or two
    for guess in (None, poses + 0.01):
        _assert_single_equals_batch(g, L, T, guess, estimate(g, L, T, initial_guess=guess))


@pytest.mark.parametrize('robot', ROBOTS)
def test_single_lengths_only_tracking_equals_the_batch(robot):
    """
    Lengths only with a guess (angle topic silent), single solves against the batch.

    Slack cables, a missing length, a far guess and any orientation (twin
    minima); with four lengths or more the phi profile widens the covariance
    beyond the inverse information somewhere.
    """
    g, poses, L, _ = _noisy_rows(robot, 30, 32)
    n = g.n
    rng = np.random.default_rng(33)                        # any orientation: twin minima
    (x0, x1), (y0, y1) = g.workspace
    poses[20:] = np.column_stack([rng.uniform(x0, x1, 10), rng.uniform(y0, y1, 10),
                                  rng.uniform(-np.pi, np.pi, 10)])
    L[20:] = g.inverse_kinematics(poses[20:])[0] + g.length_stddev * rng.standard_normal((10, n))
    L[5, 1] += 0.10                                        # slack cables
    L[11, 0] += 0.10
    L[17, n - 1] = NAN                                     # one length missing
    guess = poses + 0.01
    guess[23] = poses[23] + (0.4, -0.3, 1.0)               # a far guess
    T = np.full_like(L, NAN)
    batch = estimate(g, L, T, initial_guess=guess)
    _assert_single_equals_batch(g, L, T, guess, batch)
    ok = batch.valid
    info = fisher_information(g, batch.pose[ok], use_lengths=batch.used_lengths[ok],
                              use_angles=np.zeros_like(batch.used_angles[ok]))
    widened = np.count_nonzero(batch.covariance[ok, 2, 2] > 1.01 * np.linalg.inv(info)[:, 2, 2])
    assert widened > 0 if n >= 4 else widened == 0         # the phi profile (4+ lengths)


@pytest.mark.parametrize('robot', ROBOTS)
def test_single_converged_at_its_start_equals_the_batch(robot):
    """Near-exact data (the first Newton step is the last one): single equals batch."""
    g, poses, _, _ = _noisy_rows(robot, 12, 31)
    L, T = _noisy(g, poses[0], np.random.default_rng(31), 12, scale=1e-9)
    batch = estimate(g, L, T)
    assert np.all(batch.status == 'ok')
    _assert_single_equals_batch(g, L, T, None, batch)


@pytest.mark.parametrize('robot', ROBOTS)
def test_single_fault_exclusion_equals_the_batch(robot):
    """Faulty single solves equal the batch row by row."""
    g, poses, L, T = _noisy_rows(robot, 30, 15)
    n = g.n
    rng = np.random.default_rng(16)
    for k in range(30):
        i = rng.integers(n)
        if k % 3 == 0:
            T[k, i] += np.radians(10.0)                    # an angle fault
        elif k % 3 == 1:
            L[k, i] += 0.10                                # a slack cable
        else:
            T[k, i] += 0.2                                 # two faults
            L[k, (i + 1) % n] -= 0.1
    for guess in (None, poses + 0.01):
        batch = estimate(g, L, T, initial_guess=guess)
        assert set(batch.status) - {'ok'}                  # faults were seen
        _assert_single_equals_batch(g, L, T, guess, batch)


def test_three_lengths_beyond_a_fold_skip_the_search_and_change_nothing(monkeypatch):
    """
    Three lengths only, no exact mode: the fusion is unobservable with or without the search.

    The fusion skips the least-squares search of ``solve_lengths`` there
    (``exact_three``): its pose is singular.  Forcing the search back changes
    no status, pose or covariance.
    """
    import cdpm_fk.core.lengths as lengths_mod
    rng = np.random.default_rng(42)
    (x0, x1), (y0, y1) = G3.workspace
    N = 300
    poses = np.column_stack([rng.uniform(x0, x1, N), rng.uniform(y0, y1, N),
                             rng.uniform(-0.5, 0.5, N)])
    L = G3.inverse_kinematics(poses)[0] + G3.length_stddev * rng.standard_normal((N, 3))
    fold = ~np.isfinite(lengths_mod.assembly_modes(G3, L)[0]).all(axis=-1).any(axis=-1)
    assert fold.sum() >= 10
    T = np.full_like(L, NAN)
    for guess in (None, poses + 0.01):
        fast = estimate(G3, L, T, initial_guess=guess)
        real = lengths_mod.solve_lengths
        monkeypatch.setattr(lengths_mod, 'solve_lengths',
                            lambda *a, exact_three=False, **k: real(*a, **k))
        slow = estimate(G3, L, T, initial_guess=guess)
        monkeypatch.undo()
        assert not np.any(fast.valid[fold])
        np.testing.assert_array_equal(fast.status, slow.status)
        np.testing.assert_array_equal(fast.pose, slow.pose)
        np.testing.assert_array_equal(fast.covariance, slow.covariance)


@pytest.mark.parametrize('robot', ROBOTS)
def test_three_lengths_beyond_a_fold_single_equals_the_batch(robot):
    """Single solves of three lengths only with a guess equal the batch, folds included."""
    g = ROBOTS[robot]
    rng = np.random.default_rng(43)
    (x0, x1), (y0, y1) = g.workspace
    N = 200
    poses = np.column_stack([rng.uniform(x0, x1, N), rng.uniform(y0, y1, N),
                             rng.uniform(-0.5, 0.5, N)])
    L = g.inverse_kinematics(poses)[0] + g.length_stddev * rng.standard_normal((N, g.n))
    if g.n > 3:
        L[:, 1] = np.where(np.arange(N) % 2, NAN, -1.0)    # missing: NaN or <= 0
    T = np.full_like(L, NAN)
    guess = poses + 0.01
    batch = estimate(g, L, T, initial_guess=guess)
    assert 5 <= np.count_nonzero(~batch.valid) < N // 2
    _assert_single_equals_batch(g, L, T, guess, batch)
    # a singular guess (a fold point) for lengths that have exact modes: the mode
    # nearest the guess is refined
    from cdpm_fk.core.lengths import solve_lengths
    k = int(np.flatnonzero(~batch.valid)[0])
    fold_pose = solve_lengths(g, np.where(L[k] > 0, L[k], NAN), length_stddev=g.length_stddev,
                              initial_guess=guess[k])[0]
    exact = g.inverse_kinematics(fold_pose + (0.02, -0.02, 0.05))[0]
    if g.n > 3:
        exact[1] = NAN
    one = estimate(g, exact, T[0], initial_guess=fold_pose)
    two = estimate(g, exact[None], T[:1], initial_guess=fold_pose[None])
    assert one.valid and two.valid[0]
    np.testing.assert_allclose(one.pose, two.pose[0], atol=1e-10, rtol=0)


def test_output_key_is_equal_exactly_where_the_fields_it_stands_for_are():
    """
    The single lanes share an estimate's flag arrays, status and dof by the kernel's key.

    Checked against the tuple it stands for (used flags, excluded index, status,
    dof) on random outputs with repeats: one key, one tuple, and back (among
    outputs of one size, as a robot's are); -1 outside the ranges it encodes.
    """
    from cdpm_fk.core.kernels.lane import MAX_FLAGS, output_key
    rng = np.random.default_rng(5)
    for n_used in (1, 2, 6, 8, 24, MAX_FLAGS):
        by_key, by_fields, drawn = {}, {}, []
        for _ in range(1500):
            if drawn and rng.random() < 0.3:          # a repeat, other positive flag values
                used, ex, status, dof = drawn[rng.integers(len(drawn))]
            else:
                used = tuple(bool(b) for b in rng.random(n_used) < rng.random())
                ex, status, dof = int(rng.integers(-1, n_used)), int(rng.integers(8)), \
                    int(rng.integers(64))
                drawn.append((used, ex, status, dof))
            o = np.zeros(3 + n_used)
            o[3:] = np.where(used, rng.uniform(0.5, 2.0, n_used), 0.0)
            o[1] = ex
            key = output_key(o, 3, n_used, 1, status, dof)
            assert 0 <= key < 2 ** 63
            fields = (used, ex, status, dof)
            assert by_key.setdefault(key, fields) == fields
            assert by_fields.setdefault(fields, key) == key
        assert len(by_key) == len(set(drawn))
    o = np.zeros(3 + MAX_FLAGS + 1)
    assert output_key(o, 3, MAX_FLAGS + 1, 1, 0, 0) == -1
    assert output_key(o, 3, 4, 1, 8, 0) == output_key(o, 3, 4, 1, 0, 64) == -1
    o[1] = 5.0                                        # an excluded index beyond the flags
    assert output_key(o, 3, 4, 1, 0, 0) == -1
    none = np.zeros(7)
    none[1] = -1.0                                    # "none excluded" as the fusion writes it
    assert output_key(o, 3, 4, -1, 0, 0) == output_key(none, 3, 4, 1, 0, 0) >= 0


@pytest.mark.parametrize('method', METHODS)
def test_single_call_input_forms_agree_and_compile_nothing_new(method):
    """
    The single lanes take any float vector form without a new kernel specialisation.

    A float64 C-contiguous writeable vector goes to the kernel as it is; float32,
    read-only, strided vectors and lists are copied first (another array type
    would compile the kernel anew in the middle of a 1 kHz node).  Each form's
    estimate is bit for bit the one of its values as plain float64 vectors, and
    the general path's (explicit standard deviations) to rounding: that path
    wraps the angles into (-pi, pi] first.
    """
    import cdpm_fk.core.kernels.fusion as kf
    import cdpm_fk.core.kernels.methods as km
    lane = kf.fuse_one if method == 'fusion' else km.solve_one
    g, poses, L, T = _noisy_rows('4cables', 3, 41)
    T[2, 1] += np.radians(10)                              # one row with an exclusion

    def plain(v):
        return None if v is None else np.array(v, dtype=np.float64)

    for _ in range(2):                # the first call packs the constants (general path)
        estimate(g, L[0], T[0], initial_guess=poses[0], method=method)
    signatures = lane.signatures
    assert len(signatures) == 1
    for k in range(3):
        wide = np.zeros((2 * g.n, 2))
        wide[::2, 0] = L[k]
        ro = T[k].copy()
        ro.setflags(write=False)
        forms = {'float64': (L[k], T[k], poses[k]),
                 'float32': (L[k].astype(np.float32), T[k].astype(np.float32),
                             poses[k].astype(np.float32)),
                 'read-only': (L[k], ro, poses[k]),
                 'strided': (wide[::2, 0], T[k], poses[k]),
                 'lists': ([float(v) for v in L[k]], [float(v) for v in T[k]],
                           tuple(float(v) for v in poses[k])),
                 'no guess': (L[k], T[k], None),
                 'lengths only': (L[k], None, poses[k])}
        for name, (lengths, angles, guess) in forms.items():
            one = estimate(g, lengths, angles, initial_guess=guess, method=method)
            same = estimate(g, plain(lengths), plain(angles), initial_guess=plain(guess),
                            method=method)
            ref = estimate(g, lengths, angles, initial_guess=guess, method=method,
                           length_stddev=g.length_stddev, angle_stddev=g.angle_stddev)
            assert one.status == same.status == ref.status, name
            assert one.valid == same.valid == ref.valid, name
            assert type(one.chi2) is float and type(one.dof) is int, name
            assert one.method == method and one.dof == ref.dof, name
            assert one.chi2 == same.chi2 or not one.valid, name
            assert one.chi2 == pytest.approx(ref.chi2, rel=1e-9, abs=1e-9, nan_ok=True), name
            for field in ('pose', 'covariance', 'excluded_lengths', 'excluded_angles',
                          'used_lengths', 'used_angles'):
                np.testing.assert_array_equal(getattr(one, field), getattr(same, field),
                                              err_msg=f'{name}: {field}')
                np.testing.assert_allclose(getattr(one, field), getattr(ref, field),
                                           rtol=0, atol=1e-12, err_msg=f'{name}: {field}')
    if method == 'fusion':
        assert estimate(g, L[2], T[2], initial_guess=poses[2]).status == 'excluded'
    assert lane.signatures == signatures
