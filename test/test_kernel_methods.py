"""
Compiled methods (kernels/methods.py) against a numpy reference (test/reference_numpy.py).

Thousands of random rows per robot (poses over the workspace, orientations over
+-180 deg, noise from none to 3 sigma, missing and malformed readings, rows
with or without a guess), exact three-angle data, degenerate rows and a
point platform: the kernel gives the numpy reference's results (pose, covariance,
validity, chi2, dof, used flags).  The serial driver (a single solve) and the
parallel one (a batch) agree bit for bit.  The covariances are checked against
finite differences of the kernel's own estimator and by Monte Carlo.
"""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from reference_numpy import _prepare, paper_half_angle_minimiser, reference_estimate

from cdpm_fk import Geometry, wrap_angle
from cdpm_fk.core.kernels import methods

CONFIG = Path(__file__).resolve().parent.parent / 'config'
ROBOTS = {'3cables': Geometry.from_yaml(CONFIG / 'default_robot.yaml'),
          '4cables': Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')}
METHODS = ('angles', 'three_components', 'paper')
POSE_TOL = 1e-9            # [m], [rad]
COV_TOL = 1e-9             # relative to the largest entry of the row's covariance
COND_LIMIT = 1e8           # ... on rows whose covariance is conditioned at least this well


def _point_platform():
    data = yaml.safe_load((CONFIG / 'four_cable_robot.yaml').read_text())
    for cable in data['cables']:
        cable['attachment'] = [0.0, 0.0]              # phi unobservable
    return Geometry.from_dict(data)


def _random_rows(g, N, seed):
    """Poses, lengths and angles (NaN / inf / 0 / negative where missing), guesses."""
    rng = np.random.default_rng(seed)
    (x0, x1), (y0, y1) = g.workspace
    poses = np.column_stack([rng.uniform(x0, x1, N), rng.uniform(y0, y1, N),
                             rng.uniform(-np.pi, np.pi, N)])
    L, T = g.inverse_kinematics(poses)
    scale = rng.choice([0.0, 0.1, 1.0, 3.0], size=(N, 1))
    L = L + scale * g.length_stddev * rng.standard_normal(L.shape)
    T = T + scale * g.angle_stddev * rng.standard_normal(T.shape)
    T += 2.0 * np.pi * rng.integers(-1, 2, size=T.shape)   # unwrapped angles too
    for a, bad in ((L, (np.nan, np.inf, 0.0, -0.5)), (T, (np.nan, np.inf, -np.inf))):
        miss = rng.random(a.shape) < 0.12
        a[miss] = rng.choice(bad, size=miss.sum())
    L[:20] = np.nan                                   # angles only
    T[20:40] = np.nan                                 # lengths only
    L[40:50] = T[40:50] = np.nan                      # nothing
    guess = poses + rng.normal(0.0, 0.05, poses.shape)
    guess[rng.random(N) < 0.3] = np.nan              # rows without a guess
    guess[rng.random(N) < 0.05, 2] = np.nan           # ... a partly finite one is none too
    return poses, L, T, guess


def _kernel(g, L, T, guess, method, parallel=True):
    """Run the driver on the inputs estimate() prepares (its own _prepare)."""
    _, Lp, Tp, ml, ma, sl, st, gs = _prepare(g, L, T, None, None, guess)
    return methods.solve(method, g.anchors, g.attachments, Lp, Tp, ml, ma, sl, st, gs,
                         parallel=parallel)


def _assert_matches(g, L, T, guess, method, mostly_well_posed=False):
    """Kernel == the numpy reference row by row; return the kernel's outputs."""
    ref = SimpleNamespace(**dict(zip(
        ('pose', 'covariance', 'valid', 'chi2', 'dof', 'used_lengths', 'used_angles'),
        reference_estimate(g, L, T, method=method, initial_guess=guess))))
    pose, cov, valid, chi2, dof, used_l, used_a = out = _kernel(g, L, T, guess, method)
    np.testing.assert_array_equal(valid, ref.valid)
    np.testing.assert_array_equal(used_l, ref.used_lengths)
    np.testing.assert_array_equal(used_a, ref.used_angles)
    np.testing.assert_array_equal(dof, ref.dof)
    bad = ~valid
    assert np.all(np.isnan(pose[bad])) and np.all(np.isnan(cov[bad]))
    assert np.all(np.isnan(chi2[bad]))
    v = valid
    err = pose[v] - ref.pose[v]
    err[:, 2] = wrap_angle(err[:, 2])
    assert np.abs(err).max(initial=0.0) <= POSE_TOL
    assert np.all((pose[v, 2] > -np.pi) & (pose[v, 2] <= np.pi))
    np.testing.assert_array_equal(cov, np.swapaxes(cov, 1, 2))
    np.testing.assert_allclose(chi2[v], ref.chi2[v], rtol=1e-9, atol=1e-12)
    C = ref.covariance[v]
    scale = np.abs(C).max(axis=(1, 2))
    rel = np.abs(cov[v] - C).max(axis=(1, 2)) / scale
    well = np.linalg.cond(C) <= COND_LIMIT
    assert not mostly_well_posed or np.mean(well) > 0.99
    assert rel[well].max(initial=0.0) <= COV_TOL, rel[well].max()
    assert rel.max(initial=0.0) <= 1.0                # (near-singular rows: same order)
    return out


# --------------------------------------------------------- kernel == numpy
@pytest.mark.parametrize('with_guess', [True, False])
@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_random_rows_match_estimate(robot, method, with_guess):
    g = ROBOTS[robot]
    poses, L, T, guess = _random_rows(g, 3000, 7)
    out = _assert_matches(g, L, T, guess if with_guess else None, method, True)
    assert out[2].sum() > 1500                        # most rows are solved


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_exact_data_recovered(robot, method):
    g = ROBOTS[robot]
    poses, L, T, guess = _random_rows(g, 2000, 8)
    L, T = g.inverse_kinematics(poses)
    guess = poses + [0.01, -0.01, 0.02]
    pose, cov, valid, chi2 = _assert_matches(g, L, T, guess, method)[:4]
    ok = valid.copy()
    if method == 'paper':
        ok &= np.abs(poses[:, 2]) < np.radians(170.0)    # T = tan(phi/2): singular at 180
    assert ok.mean() > 0.9
    _assert_exact_or_nearer_twin(poses[ok], pose[ok], cov[ok], chi2[ok], guess[ok])


def _assert_exact_or_nearer_twin(truth, pose, cov, chi2, guess):
    """Assert each pose is the truth (in reported sd) or another exact fit nearer the guess."""
    err = pose - truth
    err[:, 2] = wrap_angle(err[:, 2])
    sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    found = np.abs(err / sd).max(axis=1) < 1e-6
    assert found.mean() > 0.99

    twin = ~found
    d_pose, d_truth = pose[twin] - guess[twin], truth[twin] - guess[twin]
    for d in (d_pose, d_truth):
        d[:, 2] = 0.5 * wrap_angle(d[:, 2])               # _pick_nearest: 0.5 m per rad
    assert np.all(chi2[twin] < 1e-12)
    assert np.all((d_pose ** 2).sum(axis=1) <= (d_truth ** 2).sum(axis=1))


@pytest.mark.parametrize('with_guess', [True, False])
@pytest.mark.parametrize('robot', ROBOTS)
def test_three_angles_exact(robot, with_guess):
    """Three exact angles: two poses fit exactly; the guess, else the cables in front, pick."""
    g = ROBOTS[robot]
    poses, _, _, _ = _random_rows(g, 2000, 9)
    T = g.inverse_kinematics(poses)[1]
    T[:, 3:] = np.nan                                 # 4 cables: the fourth angle missing
    guess = poses + [0.01, -0.01, 0.02] if with_guess else None
    pose, cov, valid, chi2 = _assert_matches(g, None, T, guess, 'angles')[:4]
    assert valid.mean() > 0.9
    assert np.all(chi2[valid] < 1e-12)                 # an exact solution either way
    if with_guess:
        _assert_exact_or_nearer_twin(poses[valid], pose[valid], cov[valid], chi2[valid],
                                     guess[valid])


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('robot', ['3cables', '4cables', 'point platform'])
def test_degenerate_rows_match_estimate(robot, method):
    g = _point_platform() if robot == 'point platform' else ROBOTS[robot]
    n = g.n
    poses, L, T, guess = _random_rows(g, 400, 10)
    L[50:100, 1:] = np.nan                            # one cable with both readings
    T[100:150, 2:] = np.nan                           # two cables with angles
    L[150:200, 2:] = np.nan                           # two cables with both
    L[200:250] = poses[200:250, None, 0] * 0.0 + 1e-9  # tiny lengths
    T[250:300] = 0.3                                  # parallel cable lines
    L[300:350] = np.inf
    T[300:350, : n - 1] = np.nan
    out = _assert_matches(g, L, T, guess, method)
    assert not np.any(out[2][40:50])                  # nothing measured: unobservable


# --------------------------------------------------------- single == batch
@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_single_equals_batch_exactly(robot, method):
    g = ROBOTS[robot]
    _, L, T, guess = _random_rows(g, 2000, 11)
    batch = _kernel(g, L, T, guess, method, parallel=True)
    serial = _kernel(g, L, T, guess, method, parallel=False)
    for a, b in zip(batch, serial):
        np.testing.assert_array_equal(a, b)          # NaN == NaN here
    for k in range(0, 2000, 13):                      # one solve at a time
        one = _kernel(g, L[k:k + 1], T[k:k + 1], guess[k:k + 1], method, parallel=False)
        for a, b in zip(batch, one):
            np.testing.assert_array_equal(a[k:k + 1], b)


# --------------------------------------------------------------- covariance
def _fd_covariance(g, method, pose, h=1e-6):
    """First-order covariance of the kernel's estimator by central differences."""
    L0, T0 = g.inverse_kinematics(np.asarray(pose, dtype=float))
    z0 = np.concatenate([L0, T0])
    n = g.n
    rows = np.repeat(z0[None], 2 * len(z0) + 1, axis=0)
    for k in range(len(z0)):
        rows[1 + 2 * k, k] += h
        rows[2 + 2 * k, k] -= h
    out = _kernel(g, rows[:, :n], rows[:, n:], np.repeat(np.asarray(pose)[None], len(rows), 0),
                  method, parallel=False)
    x = out[0]
    assert np.all(out[2])
    Jz = np.empty((3, len(z0)))
    for k in range(len(z0)):
        d = x[1 + 2 * k] - x[2 + 2 * k]
        d[2] = wrap_angle(d[2])
        Jz[:, k] = d / (2.0 * h)
    var = np.concatenate([g.length_stddev, g.angle_stddev]) ** 2
    return Jz @ np.diag(var) @ Jz.T, out[1][0]


def _fd_information_inverse(g, pose, h=1e-6):
    """``(J^T S^-1 J)^-1``, J by central differences of the inverse kinematics."""
    pose = np.asarray(pose, dtype=float)
    J = np.empty((2 * g.n, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        (Lp, Tp), (Lm, Tm) = g.inverse_kinematics(pose + e), g.inverse_kinematics(pose - e)
        J[:, k] = np.concatenate([Lp - Lm, wrap_angle(Tp - Tm)]) / (2.0 * h)
    w = 1.0 / np.concatenate([g.length_stddev, g.angle_stddev]) ** 2
    return np.linalg.inv(J.T @ (w[:, None] * J))


FD_POSES = {'3cables': [(1.0, 0.8, 0.1), (0.7, 1.1, -0.3), (1.3, 0.6, 0.4)],
            '4cables': [(1.5, 1.0, 0.2), (1.0, 0.8, -0.4), (2.0, 1.2, 2.5)]}


@pytest.mark.parametrize('method', ['angles', 'three_components'])
@pytest.mark.parametrize('robot', ROBOTS)
def test_sandwich_covariance_is_the_estimators_first_order_covariance(robot, method):
    """Exact data, zero residual: the sandwich is exactly Jz S_z Jz^T of the estimator."""
    g = ROBOTS[robot]
    for pose in FD_POSES[robot]:
        fd, cov = _fd_covariance(g, method, pose)
        np.testing.assert_allclose(cov, fd, rtol=0, atol=1e-6 * np.abs(fd).max())


@pytest.mark.parametrize('robot', ROBOTS)
def test_paper_covariance_is_the_inverse_information_a_bound_on_its_spread(robot):
    """
    'paper' reports the inverse Fisher information (the bound), not its own spread.

    Its estimator's first-order covariance (finite differences) is never below
    that: every generalised eigenvalue >= 1.
    """
    g = ROBOTS[robot]
    for pose in FD_POSES[robot]:
        fd, cov = _fd_covariance(g, 'paper', pose)
        bound = _fd_information_inverse(g, pose)
        np.testing.assert_allclose(cov, bound, rtol=0, atol=1e-6 * np.abs(bound).max())
        lam = np.linalg.eigvals(np.linalg.solve(cov, fd)).real
        assert lam.min() > 1.0 - 1e-5, lam


@pytest.mark.parametrize('method', ['angles', 'three_components'])
def test_monte_carlo_covariance(method):
    """Small noise: the spread of the estimates over 20000 draws is the reported covariance."""
    g = ROBOTS['4cables']
    # (at (1.5, 1.0, 0.2) the 4 angles have a near-twin at phi ~ 2.9 which the
    # angle-only least squares returns for ~11 % of these draws: bimodal)
    pose = np.array([2.0, 1.2, 0.5])
    L0, T0 = g.inverse_kinematics(pose)
    rng = np.random.default_rng(12)
    N, k = 20000, 0.05
    L = L0 + k * g.length_stddev * rng.standard_normal((N, g.n))
    T = T0 + k * g.angle_stddev * rng.standard_normal((N, g.n))
    ll = _prepare(g, L, T, k * g.length_stddev, k * g.angle_stddev, None)
    out = methods.solve(method, g.anchors, g.attachments, *ll[1:7])
    assert np.all(out[2])
    err = out[0] - pose
    err[:, 2] = wrap_angle(err[:, 2])
    C = np.cov(err.T)
    ref = out[1].mean(axis=0)
    sd = np.sqrt(np.diag(ref))
    np.testing.assert_allclose(C / np.outer(sd, sd), ref / np.outer(sd, sd), atol=0.04)


def test_one_compiled_signature_for_every_input_flavour():
    """solve() brings lists, int masks, writable or read-only arrays to one signature."""
    assert methods.warmup() >= 0.0
    before = len(methods.solve_serial.signatures), len(methods.solve_parallel.signatures)
    g = ROBOTS['4cables']
    L, T = g.inverse_kinematics(np.array([[1.5, 1.0, 0.2], [1.2, 0.9, -0.1]]))
    ref = methods.solve('paper', g.anchors, g.attachments, L, T, np.ones_like(L, bool),
                        np.ones_like(T, bool), g.length_stddev, g.angle_stddev)
    ro = L.copy()
    ro.flags.writeable = False
    for parallel in (False, True):
        got = methods.solve('paper', g.anchors.copy(), g.attachments.tolist(), ro,
                            np.asfortranarray(T), np.ones(L.shape, int), np.ones_like(T, bool),
                            list(g.length_stddev), g.angle_stddev.copy(), guess=[[1, 1, 0]] * 2,
                            parallel=parallel)
        for a, b in zip(ref, got):
            np.testing.assert_array_equal(a, b)
    assert (len(methods.solve_serial.signatures),
            len(methods.solve_parallel.signatures)) == before == (1, 1)


def test_half_angle_cubic_matches_the_companion_eigenvalues():
    """The closed-form cubic (polished) gives the numpy twin's least-cost root."""
    rng = np.random.default_rng(13)
    N = 20000               # random reduced problems |A v - d|^2 over many scales
    A = rng.standard_normal((N, 3, 2)) * rng.choice([0.01, 1.0, 100.0], size=(N, 1, 1))
    d = rng.standard_normal((N, 3)) * rng.choice([0.0, 0.1, 1.0, 10.0], size=(N, 1))
    H = np.einsum('nki,nkj->nij', A, A)
    g = np.einsum('nki,nk->ni', A, d)
    c0 = np.einsum('nk,nk->n', d, d)
    ref = paper_half_angle_minimiser(SimpleNamespace(H=H, g=g, c0=c0))
    got = np.array([methods.half_angle_minimiser(H[k, 0, 0], H[k, 0, 1], H[k, 1, 1], g[k, 0],
                                                 g[k, 1], c0[k]) for k in range(N)])
    assert np.all(np.isfinite(ref)) and np.all(np.isfinite(got))
    np.testing.assert_allclose(wrap_angle(2.0 * np.arctan(got) - 2.0 * np.arctan(ref)), 0.0,
                               atol=1e-12)
    # the three-real-root branch is exercised (the quartic is not convex in T)
    k4 = H[:, 0, 0] + 2.0 * g[:, 0] + c0
    k3, k2 = -4.0 * (H[:, 0, 1] + g[:, 1]), -2.0 * H[:, 0, 0] + 4.0 * H[:, 1, 1] + 2.0 * c0
    k1 = 4.0 * (H[:, 0, 1] - g[:, 1])
    B, C, D = 3.0 * k3 / (4.0 * k4), 2.0 * k2 / (4.0 * k4), k1 / (4.0 * k4)
    p, q = C - B * B / 3.0, 2.0 * B ** 3 / 27.0 - B * C / 3.0 + D
    assert np.mean(q * q / 4.0 + p ** 3 / 27.0 < 0.0) > 0.05
