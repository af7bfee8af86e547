"""Spatial lengths only: twin assembly modes, tracking (guess_margin) and their covering."""

from pathlib import Path

import numpy as np
import pytest

from cdpm_fk import estimate, Geometry
from cdpm_fk.core import integrity
from cdpm_fk.core.spatial_geometry import rotation_error
from cdpm_fk.tools.spatial_study import random_poses

ROOT = Path(__file__).resolve().parent.parent
N = 300


@pytest.fixture(scope='module')
def frame():
    """spatial_frame_8, N seeded poses and their noisy lengths (N, 8)."""
    g = Geometry.from_yaml(ROOT / 'config/spatial_frame_8.yaml')
    rng = np.random.default_rng(7)
    poses = random_poses(g, rng, N)
    rho, _ = g.inverse_kinematics(poses)
    return g, poses, rho + g.length_stddev * rng.standard_normal(rho.shape)


def _errors(est, poses):
    """Error (N, 6) of ``est`` w.r.t. ``poses`` and its NEES (N,)."""
    err = np.concatenate([est.pose[:, :3] - poses[:, :3],
                          rotation_error(est.pose[:, 3:], poses[:, 3:])], 1)
    return err, np.einsum('ni,nij,nj->n', err, np.linalg.inv(est.covariance), err)


def _difference(a, b):
    """Pose difference (N, 6) ``(t_b - t_a, log(R_b R_a^T))``."""
    return np.concatenate([b[:, :3] - a[:, :3], rotation_error(b[:, 3:], a[:, 3:])], 1)


def _true_mode(g, poses, rho):
    """Return the minimum reached from the truth (tracking with an unbeatable margin)."""
    return estimate(g, lengths=rho, initial_guess=poses, guess_margin=1e9,
                    fault_exclusion=False)


def _other(a, b):
    """Rows (N,) where the poses of ``a`` and ``b`` are different minima."""
    return np.abs(a.pose - b.pose).max(axis=1) > 1e-6


def test_a_guess_with_a_margin_keeps_the_true_mode(frame):
    g, poses, rho = frame
    true_mode = _true_mode(g, poses, rho)
    _, nees = _errors(true_mode, poses)
    assert nees.mean() < 8.0                   # the truth's own minimum
    plain = estimate(g, lengths=rho, initial_guess=poses, fault_exclusion=False)
    twins = _other(plain, true_mode)
    assert twins.mean() > 0.03                 # the best fit is a twin on these rows
    track = estimate(g, lengths=rho, initial_guess=poses, guess_margin=9.0,
                     fault_exclusion=False)
    assert np.all(track.valid)
    assert np.mean(~_other(track, true_mode)) >= 0.99
    # the margin only decides between minima: where the best fit is the guess's, no change
    assert np.abs(track.pose[~twins] - plain.pose[~twins]).max() < 1e-6


def test_without_a_guess_the_covariance_covers_the_other_minima(frame):
    g, poses, rho = frame
    est = estimate(g, lengths=rho, fault_exclusion=False)
    assert np.all(est.status == 'ok')
    _, nees = _errors(est, poses)
    true_mode = _true_mode(g, poses, rho)
    twins = _other(est, true_mode)
    assert twins.mean() > 0.03
    # the truth's minimum, found by tracking from the truth, is within 3 sigma
    d = _difference(est.pose, true_mode.pose)
    q = np.einsum('ni,nij,nj->n', d, np.linalg.inv(est.covariance), d)
    rival = twins & (true_mode.chi2 <= est.chi2 + 9.0)
    assert rival.sum() >= 0.8 * twins.sum()
    assert np.all(q[rival] <= 9.0 * (1 + 1e-6))
    # a twin is no longer a confident error: NEES bounded, coverage held
    assert nees.max() < integrity.chi2_ppf(1 - 1e-5, 6)
    assert nees.mean() < 9.0
    assert np.mean(nees <= integrity.chi2_ppf(0.95, 6)) > 0.8
    # the covariance only grows: C - J^T J^-1 is positive semidefinite, zero where unique
    grown = np.linalg.eigvalsh(est.covariance - _information_inverse(g, est.pose))
    scale = np.linalg.eigvalsh(est.covariance).max(axis=1)
    assert np.all(grown.min(axis=1) > -1e-9 * scale)
    assert np.all(grown[rival].max(axis=1) > 1e-3 * scale[rival])


def _information_inverse(g, pose):
    from cdpm_fk.core.spatial_estimators import fisher_information_spatial
    return np.linalg.inv(fisher_information_spatial(g, pose, use_angles=np.zeros(2 * g.n)))


def test_guess_margin_is_checked_for_spatial_robots(frame):
    g, poses, rho = frame
    for bad in (-1.0, np.inf, 'nine', True):
        with pytest.raises(ValueError, match='guess_margin'):
            estimate(g, lengths=rho[0], initial_guess=poses[0], guess_margin=bad)
        with pytest.raises(ValueError, match='guess_margin'):
            estimate(g, lengths=rho[0], angles=np.zeros(2 * g.n), guess_margin=bad)
