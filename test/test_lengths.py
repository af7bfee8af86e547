"""Tests of the lengths-only forward kinematics (cdpm_fk.core.lengths)."""

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from cdpm_fk.core.geometry import Geometry, wrap_angle
from cdpm_fk.core.lengths import assembly_modes, solve_lengths

CONFIG = Path(__file__).resolve().parent.parent / 'config'

# A 3-RPR architecture with six real, well separated assembly modes (found by a
# seeded search, kept as literals so the expected count is fixed).
SIX_ANCHORS = [[1.6, 0.3], [-1.8, 0.8], [0.3, 1.3]]
SIX_ATTACHMENTS = [[0.1, 0.6], [1.0, -0.3], [-0.7, -0.2]]
SIX_LENGTHS = [1.31, 3.39, 1.94]


def four_cable_generic():
    """Build a 4-cable frame whose platform is not similar to its base (no exact twins)."""
    return Geometry(anchors=[[0, 0], [3, 0], [3, 2], [0, 2]],
                    attachments=[[-0.3, -0.1], [0.25, -0.2], [0.1, 0.25], [-0.2, 0.15]],
                    workspace=((0.6, 2.4), (0.5, 1.5)))


@pytest.fixture(scope='module')
def robot():
    return Geometry.from_yaml(CONFIG / 'default_robot.yaml')


def pose_distance(a, b):
    """Max-norm distance between poses, phi wrapped; broadcasts, shape (..., 3)."""
    d = np.abs(np.asarray(a) - np.asarray(b))
    d[..., 2] = np.abs(wrap_angle(d[..., 2]))
    return d.max(axis=-1)


def random_poses(rng, n, workspace=((0.45, 1.55), (0.35, 1.35)), phi_max=np.pi):
    (x0, x1), (y0, y1) = workspace
    return np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n),
                            rng.uniform(-phi_max, phi_max, n)])


def random_geometry(rng, n=3):
    while True:
        try:
            return Geometry(anchors=rng.uniform(-2.0, 2.0, (n, 2)),
                            attachments=rng.uniform(-0.5, 0.5, (n, 2)))
        except ValueError:   # coincident anchors: draw again
            continue


def assert_modes_exact(geometry, lengths, poses, count, cables=(0, 1, 2), tol=1e-9):
    valid = np.isfinite(poses).all(axis=-1)
    assert np.array_equal(valid.sum(axis=-1), count)
    rho, _ = geometry.inverse_kinematics(poses)
    err = np.abs(rho[..., list(cables)] - np.asarray(lengths)[..., None, :])
    assert np.all(err[valid] < tol)
    phi = np.where(valid, poses[..., 2], np.nan)
    with np.errstate(invalid='ignore'):
        assert not np.any(np.diff(phi, axis=-1) <= 0)       # sorted by phi
    assert np.all(valid[..., :-1] | ~valid[..., 1:])           # NaN padding at the end


def weighted_lsq(geometry, rho, sigma, x0):
    """Solve the same weighted length problem with scipy least_squares (reference)."""
    present = np.isfinite(rho)

    def fun(x):
        return ((geometry.inverse_kinematics(x)[0] - rho) / sigma)[present]

    def jac(x):
        return (geometry.measurement_jacobians(x)[0] / sigma[:, None])[present]

    x = np.asarray(x0, dtype=float)
    for _ in range(3):   # restarts: LM stops at a gradient of ~1e-7 on weak directions
        x = least_squares(fun, x, jac=jac, xtol=1e-15, ftol=1e-15, gtol=1e-15,
                          method='lm').x
    return np.array([x[0], x[1], wrap_angle(x[2])])


def chi2(geometry, rho, sigma, x):
    r = (geometry.inverse_kinematics(x)[0] - rho) / sigma
    return np.nansum(r**2)


# ------------------------------------------------------------- assembly_modes
def test_round_trip_default_robot(robot):
    rng = np.random.default_rng(1)
    X = random_poses(rng, 2000)
    rho, _ = robot.inverse_kinematics(X)
    poses, count = assembly_modes(robot, rho)
    assert poses.shape == (2000, 6, 3) and count.shape == (2000,)
    assert np.all(np.nanmin(pose_distance(poses, X[:, None]), axis=1) < 1e-8)
    assert_modes_exact(robot, rho, poses, count)


def test_round_trip_random_geometries():
    rng = np.random.default_rng(2)
    for _ in range(100):
        g = random_geometry(rng)
        X = random_poses(rng, 40, workspace=((-1, 1), (-1, 1)))
        rho, _ = g.inverse_kinematics(X)
        poses, count = assembly_modes(g, rho)
        assert np.all(np.nanmin(pose_distance(poses, X[:, None]), axis=1) < 1e-8)
        assert_modes_exact(g, rho, poses, count)


def _trig_polynomial(geometry, rho, phi):
    """F(phi) = |adj(A) c|^2 - rho_1^2 det(A)^2 evaluated directly in real arithmetic."""
    b, p = geometry.anchors, geometry.attachments
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    d = p[1:] - p[0]
    ex = (b[1:, 0] - b[0, 0]) - (c * d[:, 0] - s * d[:, 1])          # (m, 2)
    ey = (b[1:, 1] - b[0, 1]) - (s * d[:, 0] + c * d[:, 1])
    ck = ex**2 + ey**2 - rho[1:]**2 + rho[0]**2
    D = 4 * (ex[:, 0] * ey[:, 1] - ey[:, 0] * ex[:, 1])
    w0 = 2 * (ey[:, 1] * ck[:, 0] - ey[:, 0] * ck[:, 1])
    w1 = 2 * (ex[:, 0] * ck[:, 1] - ex[:, 1] * ck[:, 0])
    return w0**2 + w1**2 - rho[0]**2 * D**2


def test_known_configuration_has_six_modes():
    g = Geometry(anchors=SIX_ANCHORS, attachments=SIX_ATTACHMENTS)
    rho = np.array(SIX_LENGTHS)
    poses, count = assembly_modes(g, rho)
    assert count == 6
    assert_modes_exact(g, rho, poses, count)
    # independent count 1: sign changes of the trig polynomial on a dense scan
    phi = np.linspace(-np.pi, np.pi, 200001)
    F = _trig_polynomial(g, rho, phi)
    assert np.count_nonzero(np.diff(np.sign(F)) != 0) == 6
    # independent count 2: brute-force multi-start least squares, deduplicated
    found = []
    for x0 in np.stack(np.meshgrid(np.linspace(-3, 3, 5), np.linspace(-3, 3, 5),
                                   np.linspace(-3, 3, 8)), -1).reshape(-1, 3):
        sol = least_squares(lambda x: g.inverse_kinematics(x)[0] - rho, x0,
                            xtol=1e-15, ftol=1e-15, gtol=1e-15)
        x = np.array([*sol.x[:2], wrap_angle(sol.x[2])])
        if np.abs(sol.fun).max() < 1e-9 and all(pose_distance(x, y) > 1e-6 for y in found):
            found.append(x)
    assert len(found) == 6
    for x in found:
        assert np.nanmin(pose_distance(poses, x)) < 1e-8


def test_batch_equals_single(robot):
    rng = np.random.default_rng(3)
    rho, _ = robot.inverse_kinematics(random_poses(rng, 50))
    batch, counts = assembly_modes(robot, rho)
    for i in range(rho.shape[0]):
        single, count = assembly_modes(robot, rho[i])
        assert isinstance(count, int) and count == counts[i]
        np.testing.assert_allclose(single, batch[i], rtol=0, atol=1e-10)


def test_phi_near_pi(robot):
    for phi in (np.pi, np.pi - 1e-9, -np.pi + 1e-9, np.pi - 1e-3, -np.pi + 1e-3):
        x = np.array([1.0, 0.8, phi])
        rho, _ = robot.inverse_kinematics(x)
        poses, count = assembly_modes(robot, rho)
        assert count >= 1
        assert np.nanmin(pose_distance(poses, x)) < 1e-8
        assert np.all(poses[:count, 2] > -np.pi) and np.all(poses[:count, 2] <= np.pi)
        pose, ok = solve_lengths(robot, rho, length_stddev=robot.length_stddev,
                                 initial_guess=[1.0, 0.8, phi - 2 * np.pi])
        assert ok and pose_distance(pose, x) < 1e-8


def test_permuting_cables_gives_same_modes(robot):
    rng = np.random.default_rng(4)
    rho, _ = robot.inverse_kinematics(random_poses(rng, 30))
    ref, count = assembly_modes(robot, rho)
    for perm in ((1, 2, 0), (2, 1, 0), (0, 2, 1)):
        for poses, c in (assembly_modes(robot, rho, cables=perm),
                         assembly_modes(robot.subset(perm), rho[:, list(perm)])):
            assert np.array_equal(c, count)
            np.testing.assert_allclose(poses, ref, rtol=0, atol=1e-9)


def test_cables_select_columns_of_a_larger_robot():
    rng = np.random.default_rng(5)
    g = random_geometry(rng, n=6)
    X = random_poses(rng, 20, workspace=((-1, 1), (-1, 1)))
    rho, _ = g.inverse_kinematics(X)
    cables = (4, 1, 3)
    full, c_full = assembly_modes(g, rho, cables=cables)                  # (N, n) form
    three, c_three = assembly_modes(g, rho[:, list(cables)], cables=cables)  # (N, 3) form
    assert np.array_equal(c_full, c_three)
    np.testing.assert_allclose(full, three, rtol=0, atol=1e-12)
    assert np.all(np.nanmin(pose_distance(full, X[:, None]), axis=1) < 1e-8)
    assert_modes_exact(g, rho[:, list(cables)], full, c_full, cables=cables)


def test_singular_det_at_the_solution():
    # Anchors placed so that b_i - Q(phi0) p'_i are collinear: det A = 0 at phi0.
    rng = np.random.default_rng(6)
    p = rng.uniform(-0.5, 0.5, (3, 2))
    phi0 = 0.7
    Q = np.array([[np.cos(phi0), -np.sin(phi0)], [np.sin(phi0), np.cos(phi0)]])
    line = np.array([0.5, 2.0]) + np.outer([-1.5, 0.3, 1.2], [np.cos(0.2), np.sin(0.2)])
    g = Geometry(anchors=p @ Q.T + line, attachments=p)
    x = np.array([0.4, 0.1, phi0])
    rho, _ = g.inverse_kinematics(x)
    poses, count = assembly_modes(g, rho)
    assert np.nanmin(pose_distance(poses, x)) < 1e-8
    assert_modes_exact(g, rho, poses, count)


def test_coincident_attachments_lower_the_degree():
    # Two cables on one platform point: the z^3 coefficient vanishes (quartic).
    g = Geometry(anchors=[[0, 2], [2, 2], [1, 2.4]], attachments=[[0, 0], [0, 0], [0, 0.3]])
    for x in ([1.0, 1.0, 0.2], [0.7, 1.3, -2.9], [1.2, 0.9, 3.1]):
        rho, _ = g.inverse_kinematics(x)
        poses, count = assembly_modes(g, rho)
        assert count == 2     # P_1 is fixed by cables 1, 2; cable 3 cuts its circle twice
        assert np.nanmin(pose_distance(poses, x)) < 1e-8
        assert_modes_exact(g, rho, poses, count)


def test_missing_or_inconsistent_lengths_have_no_mode(robot):
    poses, count = assembly_modes(robot, [[np.nan, 1.0, 1.0], [0.01, 0.01, 0.01]])
    assert np.array_equal(count, [0, 0]) and np.all(np.isnan(poses))


@pytest.mark.parametrize('lengths, cables, match', [
    (np.ones(4), None, r'shape \(3,\)'),
    (np.ones((2, 2, 3)), None, 'shape'),
    (np.ones(3), (0, 1), 'cables'),
    (np.ones(3), (0, 0, 1), 'cables'),
    (np.ones(3), (0, 1, 3), 'cables'),
    (np.ones(3), (0.0, 1.0, 2.0), 'cables'),
    ([1.0, -1.0, 1.0], None, '>= 0'),
    ([1.0, np.inf, 1.0], None, 'finite'),
])
def test_assembly_modes_rejects_bad_input(robot, lengths, cables, match):
    with pytest.raises(ValueError, match=match):
        assembly_modes(robot, lengths, cables=cables)


# --------------------------------------------------------------- solve_lengths
def test_three_cables_picks_mode_nearest_guess(robot):
    rng = np.random.default_rng(7)
    X = random_poses(rng, 500)
    rho, _ = robot.inverse_kinematics(X)
    guess = X + rng.normal(0, 0.01, X.shape)
    pose, ok = solve_lengths(robot, rho, length_stddev=robot.length_stddev,
                             initial_guess=guess)
    assert ok.all()
    # the mode nearest the guess in |dt|^2 + (0.5 m * dphi)^2
    poses, _ = assembly_modes(robot, rho)
    d = poses - guess[:, None]
    dist = d[..., 0]**2 + d[..., 1]**2 + (0.5 * wrap_angle(d[..., 2]))**2
    nearest = np.take_along_axis(poses, np.nanargmin(dist, axis=1)[:, None, None], 1)[:, 0]
    assert np.all(pose_distance(pose, nearest) < 1e-12)
    assert np.mean(pose_distance(pose, X) < 1e-8) > 0.95
    # a guess at the truth returns the truth
    pose, ok = solve_lengths(robot, rho, length_stddev=robot.length_stddev, initial_guess=X)
    assert ok.all() and np.all(pose_distance(pose, X) < 1e-8)


def test_three_cables_without_guess_is_a_documented_mode(robot):
    rng = np.random.default_rng(8)
    X = random_poses(rng, 200, phi_max=0.2)
    rho, _ = robot.inverse_kinematics(X)
    pose, ok = solve_lengths(robot, rho, length_stddev=robot.length_stddev)
    poses, _ = assembly_modes(robot, rho)
    assert ok.all()
    # an exact mode, inside the workspace, and of least |phi| among those inside
    assert np.all(np.nanmin(pose_distance(poses, pose[:, None]), axis=1) < 1e-12)
    (x0, x1), (y0, y1) = robot.workspace
    inside = (poses[..., 0] >= x0) & (poses[..., 0] <= x1) \
        & (poses[..., 1] >= y0) & (poses[..., 1] <= y1)
    least = np.min(np.where(inside, np.abs(poses[..., 2]), np.inf), axis=1)
    np.testing.assert_allclose(np.abs(pose[:, 2]), least, atol=1e-12)
    # usually the truth; the exceptions are the close pairs of modes (NOTES, Sect. 3)
    assert np.mean(pose_distance(pose, X) < 1e-8) > 0.8


# scipy's own stop (gradient ~1e-7 chi^2/m on the weakly observable phi of the
# 4-cable frame) limits the agreement there to a few 1e-8.
@pytest.mark.parametrize('case, tol', [('four_cable', 3e-8), ('six_cable_random', 1e-8)])
def test_redundant_matches_scipy(case, tol):
    rng = np.random.default_rng(9)
    if case == 'four_cable':
        g = four_cable_generic()
        X = random_poses(rng, 20, workspace=g.workspace, phi_max=0.5)
    else:
        g = Geometry(anchors=[[0, 0], [1.5, -0.2], [3, 0], [3, 2], [1.5, 2.2], [0, 2]],
                     attachments=rng.uniform(-0.2, 0.2, (6, 2)))
        X = random_poses(rng, 20, workspace=((0.8, 2.2), (0.6, 1.4)), phi_max=0.5)
    sigma = g.length_stddev * rng.uniform(0.5, 2.0, g.n)
    rho, _ = g.inverse_kinematics(X)
    rho = rho + rng.normal(0, sigma, rho.shape)
    pose, ok = solve_lengths(g, rho, length_stddev=sigma)
    assert ok.all()
    same_basin = 0
    for i in range(X.shape[0]):
        # a true local minimum: zero gradient, and scipy started there does not move
        J = g.measurement_jacobians(pose[i])[0] / sigma[:, None]
        f = (g.inverse_kinematics(pose[i])[0] - rho[i]) / sigma
        assert np.abs(J.T @ f).max() < 1e-9
        assert pose_distance(pose[i], weighted_lsq(g, rho[i], sigma, pose[i])) < 1e-8
        # scipy from the truth: the same minimum, or a worse one
        ref = weighted_lsq(g, rho[i], sigma, X[i])
        if pose_distance(pose[i], ref) < 1e-3:
            same_basin += 1
            assert pose_distance(pose[i], ref) < tol
        else:
            assert chi2(g, rho[i], sigma, pose[i]) < chi2(g, rho[i], sigma, ref)
    assert same_basin >= 0.6 * X.shape[0]
    single, ok1 = solve_lengths(g, rho[3], length_stddev=sigma)
    assert ok1 and pose.shape == (20, 3) and single.shape == (3,)
    np.testing.assert_allclose(single, pose[3], rtol=0, atol=1e-10)


def test_redundant_without_any_exact_triple_mode():
    # large noise: neither the first nor the last triple has an exact mode
    rng = np.random.default_rng(14)
    g = four_cable_generic()
    X = random_poses(rng, 400, workspace=g.workspace, phi_max=0.5)
    sigma = np.full(4, 0.05)
    rho = g.inverse_kinematics(X)[0] + rng.normal(0, sigma, (400, 4))
    none = (assembly_modes(g, rho, cables=(0, 1, 2))[1] == 0) \
        & (assembly_modes(g, rho, cables=(1, 2, 3))[1] == 0)
    assert none.sum() >= 5
    pose, ok = solve_lengths(g, rho[none], length_stddev=sigma)
    assert ok.all()
    for i, row in enumerate(np.flatnonzero(none)):
        ref = weighted_lsq(g, rho[row], sigma, X[row])
        assert chi2(g, rho[row], sigma, pose[i]) <= chi2(g, rho[row], sigma, ref) + 1e-9


def test_missing_patterns_in_one_batch():
    rng = np.random.default_rng(10)
    g = Geometry(anchors=[[0, 0], [1.5, -0.2], [3, 0], [3, 2], [1.5, 2.2], [0, 2]],
                 attachments=rng.uniform(-0.2, 0.2, (6, 2)))
    sigma = np.full(6, 0.01)
    X = random_poses(rng, 40, workspace=((0.8, 2.2), (0.6, 1.4)), phi_max=0.5)
    rho, _ = g.inverse_kinematics(X)
    rho = rho + rng.normal(0, sigma, rho.shape)
    keep = np.array([rng.permutation(6) < k for k in rng.integers(2, 7, 40)])
    keep[:3] = [[1, 1, 0, 0, 0, 0], [1, 0, 1, 0, 1, 0], [0, 1, 1, 1, 1, 0]]
    rho[~keep] = np.nan
    guess = X + rng.normal(0, 0.003, X.shape)
    pose, ok = solve_lengths(g, rho, length_stddev=sigma, initial_guess=guess)
    n_present = keep.sum(axis=1)
    assert not ok[n_present < 3].any() and ok[n_present > 3].all()
    assert np.all(np.isnan(pose[~ok]))
    for i in np.flatnonzero(n_present >= 3):
        cols = np.flatnonzero(keep[i])
        sub, ok_sub = solve_lengths(g.subset(cols), rho[i, cols], length_stddev=sigma[cols],
                                    initial_guess=guess[i])
        assert ok_sub == ok[i]
        # noisy triples may have no exact mode: then the least-squares pose, still ok
        assert ok[i]
        assert pose_distance(pose[i], sub) < 1e-10
        if cols.size == 3 and assembly_modes(g, rho[i], cables=cols)[1] > 0:
            rho_hat, _ = g.inverse_kinematics(pose[i])   # exact: reproduces the lengths
            np.testing.assert_allclose(rho_hat[cols], rho[i, cols], rtol=0, atol=1e-9)
        else:
            # the Newton stopping rule leaves ~1e-6 sigma (docs/math.md sect. 9): ~1e-8 in
            # a weak phi direction, where an ulp of the data moves the optimum as much
            assert pose_distance(pose[i], weighted_lsq(g, rho[i], sigma, X[i])) < 3e-8


def test_permuting_cables_gives_same_pose():
    rng = np.random.default_rng(11)
    g = four_cable_generic()
    X = random_poses(rng, 30, workspace=g.workspace, phi_max=0.5)
    rho, _ = g.inverse_kinematics(X)
    rho = rho + rng.normal(0, g.length_stddev, rho.shape)
    rho[::3, 1] = np.nan
    ref, ok = solve_lengths(g, rho, length_stddev=g.length_stddev)
    for perm in ([3, 2, 1, 0], [1, 3, 0, 2]):
        pose, ok_p = solve_lengths(g.subset(perm), rho[:, perm],
                                   length_stddev=g.length_stddev[perm])
        assert np.array_equal(ok, ok_p) and ok.mean() > 0.8
        assert np.all(pose_distance(pose[ok], ref[ok]) < 1e-9)


def test_weight_scaling_changes_nothing():
    rng = np.random.default_rng(12)
    g = four_cable_generic()
    X = random_poses(rng, 10, workspace=g.workspace, phi_max=0.5)
    rho, _ = g.inverse_kinematics(X)
    rho = rho + rng.normal(0, 0.005, rho.shape)
    sigma = np.array([0.005, 0.01, 0.004, 0.008])
    a, _ = solve_lengths(g, rho, length_stddev=sigma)
    b, _ = solve_lengths(g, rho, length_stddev=7.0 * sigma)
    assert np.all(pose_distance(a, b) < 1e-10)


def test_similar_four_cable_robot_has_twins_and_guess_picks_one():
    # A platform similar to the base rectangle (the 4-cable example before its
    # platform became a trapezoid): (x, y, phi) and a twin (x', y', -phi) have
    # identical lengths; only a guess can tell them apart.
    rng = np.random.default_rng(13)
    g = Geometry(anchors=[[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [0.0, 2.0]],
                 attachments=[[-0.15, -0.1], [0.15, -0.1], [0.15, 0.1], [-0.15, 0.1]],
                 length_stddev=0.005, workspace=((0.6, 2.4), (0.5, 1.5)))
    X = random_poses(rng, 20, workspace=g.workspace, phi_max=0.5)
    X[:, 2] = np.sign(X[:, 2]) * np.maximum(np.abs(X[:, 2]), 0.1)
    rho, _ = g.inverse_kinematics(X)
    pose, ok = solve_lengths(g, rho, length_stddev=g.length_stddev)
    assert ok.all()
    np.testing.assert_allclose(g.inverse_kinematics(pose)[0], rho, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.abs(pose[:, 2]), np.abs(X[:, 2]), rtol=0, atol=1e-8)
    twin = X.copy()
    twin[:, 2] *= -1
    pose, ok = solve_lengths(g, rho, length_stddev=g.length_stddev, initial_guess=twin)
    assert ok.all() and np.all(np.abs(pose[:, 2] + X[:, 2]) < 1e-8)
    pose, ok = solve_lengths(g, rho, length_stddev=g.length_stddev, initial_guess=X)
    assert ok.all() and np.all(pose_distance(pose, X) < 1e-8)


def test_fewer_than_three_lengths_is_not_ok(robot):
    pose, ok = solve_lengths(robot, [1.0, np.nan, 1.2], length_stddev=robot.length_stddev)
    assert ok is False and np.all(np.isnan(pose)) and pose.shape == (3,)


@pytest.mark.parametrize('kwargs, match', [
    ({'lengths': np.ones(4)}, r'shape \(3,\)'),
    ({'lengths': np.ones((2, 3)), 'initial_guess': np.zeros((3, 3))}, 'initial_guess'),
    ({'lengths': np.ones(3), 'initial_guess': np.zeros(2)}, 'initial_guess'),
    ({'lengths': [1.0, -0.5, 1.0]}, '>= 0'),
])
def test_solve_lengths_rejects_bad_input(robot, kwargs, match):
    with pytest.raises(ValueError, match=match):
        solve_lengths(robot, length_stddev=robot.length_stddev, **kwargs)


def test_three_lengths_beyond_a_fold_are_singular_and_exact_three_skips_them(robot):
    """
    Noisy three lengths with no exact mode: the least-squares pose has a singular J.

    (``J^T W f = 0`` with ``f != 0`` and J square.)  ``exact_three=True``
    reports those rows not ok without the search and changes no other row.
    """
    rng = np.random.default_rng(41)
    poses = random_poses(rng, 400, phi_max=0.5)
    rho = robot.inverse_kinematics(poses)[0] + 0.015 * rng.standard_normal((400, 3))
    x_ls, ok_ls = solve_lengths(robot, rho, length_stddev=robot.length_stddev,
                                initial_guess=poses)
    x_ex, ok_ex = solve_lengths(robot, rho, length_stddev=robot.length_stddev,
                                initial_guess=poses, exact_three=True)
    modes, _ = assembly_modes(robot, rho)
    fold = ~np.isfinite(modes).all(axis=-1).any(axis=-1)  # no exact assembly mode
    assert 10 <= fold.sum() <= 200                          # both kinds occur
    assert np.all(ok_ls) and not np.any(ok_ex[fold]) and np.all(ok_ex[~fold])
    np.testing.assert_array_equal(x_ex[~fold], x_ls[~fold])
    J = robot.measurement_model(x_ls[fold])[2]              # d rho / d x, (F, 3, 3)
    sv = np.linalg.svd(J, compute_uv=False)
    assert np.all(sv[:, -1] < 1e-8 * sv[:, 0])              # singular (a fold)
    sv = np.linalg.svd(robot.measurement_model(x_ls[~fold])[2], compute_uv=False)
    assert np.all(sv[:, -1] > 1e-3 * sv[:, 0])              # the exact modes are not
