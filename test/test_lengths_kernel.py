"""
The compiled lengths-only kernels against the numpy implementations they replace.

The numpy ``cdpm_fk/core/lengths.py`` is read from the commit before the
kernels (git history, so these tests skip outside a checkout); the
numpy profile is the one kept as an oracle in ``test/reference_numpy.py``.
"""

from pathlib import Path
import subprocess
import types

import numpy as np
import pytest

from cdpm_fk.core.geometry import Geometry, wrap_angle
from cdpm_fk.core.kernels import lengths as klen
from cdpm_fk.core.kernels import profile as kprof
from cdpm_fk.core.lengths import assembly_modes, solve_lengths

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
NUMPY_COMMIT = 'aadbb24'            # the last commit with the numpy lengths.py
ROBOTS = {name: Geometry.from_yaml(CONFIG / f'{name}.yaml')
          for name in ('default_robot', 'four_cable_robot')}


@pytest.fixture(scope='module')
def reference():
    """Load the numpy lengths module of ``NUMPY_COMMIT``, or skip."""
    try:
        src = subprocess.run(['git', '-C', str(ROOT), 'show',
                              f'{NUMPY_COMMIT}:cdpm_fk/core/lengths.py'],
                             capture_output=True, text=True, check=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip('the numpy reference needs the git history')
    mod = types.ModuleType('numpy_lengths_reference')
    mod.__dict__['__package__'] = 'cdpm_fk.core'
    exec(compile(src, 'numpy_lengths_reference', 'exec'), mod.__dict__)
    return mod


def pose_distance(a, b):
    d = np.abs(np.asarray(a) - np.asarray(b))
    d[..., 2] = np.abs(wrap_angle(d[..., 2]))
    return d.max(axis=-1)


def chi2(geometry, rho, sigma, x):
    return np.nansum(((geometry.inverse_kinematics(x)[0] - rho) / sigma) ** 2, axis=-1)


def noisy_rows(rng, g, N, phi_max=1.0):
    """Random poses, noise of 0 to 2 sigma, exact rows, missing lengths, partial guesses."""
    (x0, x1), (y0, y1) = g.workspace
    X = np.column_stack([rng.uniform(x0, x1, N), rng.uniform(y0, y1, N),
                         rng.uniform(-phi_max, phi_max, N)])
    rho = g.inverse_kinematics(X)[0]
    noise = rng.uniform(0.0, 2.0, (N, 1)) * g.length_stddev
    rho[N // 10:] += noise[N // 10:] * rng.standard_normal((N - N // 10, g.n))
    rho[rng.uniform(size=rho.shape) < 0.08] = np.nan
    guess = X + rng.normal(0.0, 0.02, X.shape)
    guess[::5] = np.nan
    return X, rho, guess


def test_modes_match_numpy(reference):
    rng = np.random.default_rng(101)
    rows = 0
    for _ in range(200):
        while True:
            try:
                g = Geometry(anchors=rng.uniform(-2, 2, (3, 2)),
                             attachments=rng.uniform(-0.5, 0.5, (3, 2)))
                break
            except ValueError:
                continue
        X = np.column_stack([rng.uniform(-1, 1, 25), rng.uniform(-1, 1, 25),
                             rng.uniform(-np.pi, np.pi, 25)])
        rho = g.inverse_kinematics(X)[0]
        rho[:8] = np.abs(rho[:8] + rng.normal(0.0, 0.02, (8, 3)))   # noisy: modes may vanish
        ref, c_ref = reference._modes3(np.broadcast_to(g.anchors, (25, 3, 2)),
                                       np.broadcast_to(g.attachments, (25, 3, 2)), rho)
        poses, count = assembly_modes(g, rho)
        assert np.array_equal(count, c_ref)
        assert np.array_equal(np.isnan(poses), np.isnan(ref))
        valid = np.isfinite(ref).all(axis=-1)
        assert np.all(pose_distance(poses[valid], ref[valid]) < 1e-10)
        rows += 25
    assert rows == 5000


@pytest.mark.parametrize('name', ROBOTS)
def test_solve_lengths_matches_numpy(reference, name):
    """
    Same ok, same pose; or, rarely, a better (never a worse) minimum than numpy's.

    The numpy Gauss-Newton stops where its line search finds no decrease, which
    on the flat phi valley of the 4-cable robot can be short of the minimum
    (the guess start): the kernel (``newton.refine``) goes on to the minimum,
    of lower chi-square.
    """
    g = ROBOTS[name]
    rng = np.random.default_rng(102)
    N = 1500
    _, rho, guess = noisy_rows(rng, g, N)
    sigma = g.length_stddev
    for gu in (None, guess):
        for exact in (False, True):
            ref, ok_ref = reference.solve_lengths(g, rho, length_stddev=sigma,
                                                  initial_guess=gu, exact_three=exact)
            pose, ok = solve_lengths(g, rho, length_stddev=sigma, initial_guess=gu,
                                     exact_three=exact)
            assert np.array_equal(ok, ok_ref)
            assert np.all(np.isnan(pose[~ok]))
            d = pose_distance(pose[ok], ref[ok])
            other = d > 1e-8
            assert other.mean() < 0.005
            # (or the same flat minimum: poses 1e-8 apart with one chi-square)
            assert np.all(chi2(g, rho[ok][other], sigma, pose[ok][other])
                          <= chi2(g, rho[ok][other], sigma, ref[ok][other]) + 1e-9)


@pytest.mark.parametrize('name', ROBOTS)
def test_single_equals_batch_and_serial_equals_parallel(name):
    g = ROBOTS[name]
    rng = np.random.default_rng(103)
    N = 200
    _, rho, guess = noisy_rows(rng, g, N)
    batch, ok = solve_lengths(g, rho, length_stddev=g.length_stddev, initial_guess=guess)
    for k in range(0, N, 7):
        one, ok1 = solve_lengths(g, rho[k], length_stddev=g.length_stddev,
                                 initial_guess=guess[k])
        assert ok1 == ok[k]
        np.testing.assert_array_equal(one, batch[k])
    args = (g.anchors, g.attachments, np.where(np.isfinite(rho), rho, 0.0), np.isfinite(rho),
            g.length_stddev, np.where(np.isfinite(guess), guess, np.nan),
            np.isfinite(guess).all(axis=1), np.zeros(N, dtype=bool),
            np.array(g.workspace, dtype=float).reshape(4))
    outs = []
    for run in (klen.solve_lengths_rows, klen.solve_lengths_batch):
        pose, okr = np.empty((N, 3)), np.empty(N, dtype=bool)
        run(*args, pose, okr)
        outs.append((pose, okr))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
    np.testing.assert_array_equal(outs[0][0], batch)
    # the row function as the fusion calls it: rho read only where present
    gap = ok & ~np.isfinite(rho).all(axis=1)
    k = int(np.flatnonzero(gap if gap.any() else ok)[0])
    present = np.isfinite(rho[k])
    out = np.empty(3)
    assert klen.solve_lengths_row(g.anchors, g.attachments, np.where(present, rho[k], -7.0),
                                  present, g.length_stddev, guess[k],
                                  bool(np.isfinite(guess[k]).all()), False,
                                  np.array(g.workspace, dtype=float).reshape(4), out)
    np.testing.assert_array_equal(out, batch[k])


def test_modes_single_equals_batch():
    g = ROBOTS['default_robot']
    rng = np.random.default_rng(104)
    _, rho, _ = noisy_rows(rng, g, 300)
    poses, count = assembly_modes(g, rho)
    for k in range(0, 300, 11):
        one, c = assembly_modes(g, rho[k])
        assert c == count[k]
        np.testing.assert_array_equal(one, poses[k])


# ------------------------------------------------------------- profile
def _lengths_only_fits(rng, g, N, noise, miss):
    """Lengths-only estimates with their covariance and chi-square (the profile's input)."""
    (x0, x1), (y0, y1) = g.workspace
    X = np.column_stack([rng.uniform(x0, x1, N), rng.uniform(y0, y1, N),
                         rng.uniform(-0.6, 0.6, N)])
    rho = g.inverse_kinematics(X)[0] + noise * g.length_stddev * rng.standard_normal((N, g.n))
    drop = rng.uniform(size=rho.shape) < miss
    drop[drop.sum(axis=1) > g.n - 4] = False                   # four lengths or more
    rho[drop] = np.nan
    x, ok = solve_lengths(g, rho, length_stddev=g.length_stddev, initial_guess=X)
    x, rho = x[ok], rho[ok]
    wl = np.where(np.isfinite(rho), 1.0 / g.length_stddev, 0.0)
    L = np.where(np.isfinite(rho), rho, 0.0)
    Jw = g.measurement_jacobians(x)[0] * wl[..., None]
    A = np.einsum('nki,nkj->nij', Jw, Jw)
    good = np.linalg.cond(A) < 1e12
    cov = np.linalg.inv(A[good])
    chi2_hat = np.sum(((L - g.inverse_kinematics(x)[0]) * wl) ** 2, axis=1)
    return x[good], cov, L[good], wl[good], chi2_hat[good]


PROFILE_ROBOTS = {
    'four_cable': ROBOTS['four_cable_robot'],
    'similar': Geometry(anchors=[[0, 0], [3, 0], [3, 2], [0, 2]],
                        attachments=[[-0.15, -0.1], [0.15, -0.1], [0.15, 0.1], [-0.15, 0.1]],
                        length_stddev=0.005, workspace=((0.6, 2.4), (0.5, 1.5))),
    'near_similar': Geometry(anchors=[[0, 0], [3, 0], [3, 2], [0, 2]],
                             attachments=[[-0.15, -0.1], [0.16, -0.1], [0.15, 0.1],
                                          [-0.15, 0.11]],
                             length_stddev=0.002, workspace=((0.6, 2.4), (0.5, 1.5))),
    'six_cable': Geometry(anchors=[[0, 0], [1.5, -0.2], [3, 0], [3, 2], [1.5, 2.2], [0, 2]],
                          attachments=[[0.1, -0.15], [-0.12, 0.05], [0.18, 0.1],
                                       [-0.05, 0.17], [0.14, -0.02], [-0.16, -0.12]],
                          length_stddev=0.01, workspace=((0.8, 2.2), (0.6, 1.4))),
}


@pytest.mark.parametrize('name', PROFILE_ROBOTS)
def test_profile_growth_matches_numpy(name):
    """
    The kernel equals the numpy profile (test/reference_numpy.py) to 1e-8 of the covariance.

    The numpy profile's twin fits are refined by ``newton.refine`` there too (the
    fits evaluated at the pose they return): the comparison is of the profile
    itself, its points, weights and moments.
    """
    import reference_numpy as est
    g = PROFILE_ROBOTS[name]
    rng = np.random.default_rng(105)
    for noise, miss in ((1.0, 0.0), (3.0, 0.0), (1.0, 0.15)):
        x, cov, L, wl, chi2_hat = _lengths_only_fits(rng, g, 700, noise, miss)
        with np.errstate(all='ignore'):
            ref = est._profile_inflation(g, x, cov, L, wl, chi2_hat)
        out = np.empty_like(ref)
        kprof.profile_growth_batch(g.anchors, g.attachments, x, cov, L, wl, chi2_hat, out)
        scale = np.abs(cov).max(axis=(1, 2))[:, None, None]
        assert np.all(np.abs(out - ref) <= 1e-8 * scale)
        serial = np.empty_like(ref)
        kprof.profile_growth_rows(g.anchors, g.attachments, x, cov, L, wl, chi2_hat, serial)
        np.testing.assert_array_equal(serial, out)
        one = np.empty((3, 3))
        kprof.profile_growth_row(g.anchors, g.attachments, x[0], cov[0], L[0], wl[0],
                                 chi2_hat[0], one)
        np.testing.assert_array_equal(one, out[0])
