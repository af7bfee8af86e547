"""Fast checks of the evaluation study's core functions, planar and spatial (data, not timing)."""

from pathlib import Path

import numpy as np
import pytest

from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from cdpm_fk import Geometry
from cdpm_fk.tools import spatial_study
from cdpm_fk.tools.evaluate import (grid_positions, METHODS, orientation_sweep, run_study,
                                    summarise)

ROBOT = Path(__file__).resolve().parent.parent / 'config' / 'default_robot.yaml'


@pytest.fixture(scope='module')
def geometry():
    return Geometry.from_yaml(ROBOT)


@pytest.fixture(scope='module')
def study(geometry):
    positions = grid_positions(geometry, nx=3, ny=2)
    return run_study(geometry, positions=positions, orientations_deg=(0.0, 120.0),
                     samples=300, seed=7)


def test_study_shapes(study):
    P = 3 * 2 * 2
    assert study['poses'].shape == (P, 3)
    assert set(study['methods']) >= set(METHODS)
    for m in METHODS:
        d = study['methods'][m]
        assert d['pos_err'].shape == (P, 300)
        assert d['valid'].dtype == bool


def test_fusion_beats_single_sensors_and_reaches_the_bound(study):
    s = summarise(study)
    assert s['fusion']['valid'] == 1.0
    assert s['fusion']['pos_rms_cm'] < 0.8 * s['lengths']['pos_rms_cm']
    assert s['fusion']['pos_rms_cm'] < 0.8 * s['angles']['pos_rms_cm']
    # never worse than the paper's method (equal at phi = 0 up to Monte-Carlo noise)
    assert s['fusion']['pos_rms_cm'] <= 1.01 * s['paper']['pos_rms_cm']
    assert s['fusion']['phi_rms_deg'] <= 1.01 * s['paper']['phi_rms_deg']
    # within a few % of the Cramer-Rao bound (Monte-Carlo spread ~ 2 % here)
    assert abs(s['fusion']['pos_eff'] - 1.0) < 0.06
    assert abs(s['fusion']['phi_eff'] - 1.0) < 0.06
    assert s['fusion']['pos_rms_cm'] == pytest.approx(s['crlb']['pos_rms_cm'], rel=0.06)


def test_fusion_covariance_is_consistent(study):
    s = summarise(study)
    assert s['fusion']['nees_mean'] == pytest.approx(3.0, rel=0.1)
    assert s['fusion']['coverage95'] == pytest.approx(0.95, abs=0.02)


def test_paper_breaks_down_near_180_and_fusion_does_not(geometry):
    positions = grid_positions(geometry, nx=2, ny=1, margin=0.2)
    sweep = orientation_sweep(geometry, positions=positions,
                              orientations_deg=(0.0, 90.0, 175.0, 180.0), samples=200, seed=3)
    near = np.array([False, False, True, True])
    paper_bias = np.abs(sweep['paper']['bias_deg'][near]).max()
    fusion_bias = np.abs(sweep['fusion']['bias_deg'][near]).max()
    assert paper_bias > 5.0 * max(fusion_bias, 0.1)
    assert np.all(sweep['fusion']['rms_deg'] < 1.15 * sweep['crlb_phi_deg'])
    assert sweep['paper']['rms_deg'][near].max() > 3.0 * sweep['crlb_phi_deg'][near].max()


# --------------------------------------------------------------- spatial robots
SPATIAL = [ROBOT.parent.parent / p for p in spatial_study.ROBOTS]


@pytest.fixture(scope='module', params=SPATIAL, ids=lambda p: p.stem)
def spatial(request):
    """Run a small seeded accuracy study (and its other minima) of one spatial robot."""
    g = Geometry.from_yaml(request.param)
    q, _, _ = spatial_study.orientation_grid((0.0, 45.0), (45.0, 225.0), (10.0, 250.0))
    poses, _, _ = spatial_study.grid_poses(g, (2, 2, 2), q)
    study = spatial_study.accuracy_study(g, poses, samples=8, single_samples=4,
                                         rng=np.random.default_rng(5))
    return g, study, spatial_study.minima_study(g, study)


def _model(g, t, R):
    """Lengths and gimbal angles written here from the definitions (scipy's rotations)."""
    d = t + g.attachments @ R.T - g.anchors
    M = Rotation.from_euler('xyz', g.mount_rpy).as_matrix()        # Rz Ry Rx, mount -> base
    v = np.einsum('nba,nb->na', M, d)
    ang = np.stack([np.arctan2(v[:, 1], v[:, 0]),
                    np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]))], 1).ravel()
    return np.linalg.norm(d, axis=1), ang


def _measurements(g, method):
    keep_l = np.full(g.n, method != 'angles')
    keep_a = np.full(2 * g.n, method != 'lengths')
    return keep_l, keep_a


def _fd_information(g, pose, method, h=1e-6):
    """Fisher information from central differences over (t, fixed-axis rotation)."""
    t, R = pose[:3], Rotation.from_quat(pose[3:]).as_matrix()
    keep_l, keep_a = _measurements(g, method)
    J = np.empty((3 * g.n, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        out = []
        for s in (1.0, -1.0):
            Rk = Rotation.from_rotvec(s * d[3:]).as_matrix() @ R
            out.append(np.concatenate(_model(g, t + s * d[:3], Rk)))
        diff = out[0] - out[1]
        diff[g.n:] = (diff[g.n:] + np.pi) % (2 * np.pi) - np.pi
        J[:, k] = diff / (2 * h)
    w = np.concatenate([keep_l / g.length_stddev ** 2, keep_a / g.angle_stddev ** 2])
    return J.T @ (w[:, None] * J)


def test_spatial_bound_is_the_inverse_of_a_finite_difference_information(spatial):
    g, study, _ = spatial
    for m in spatial_study.METHODS:
        for k in range(0, len(study['poses']), 5):
            B = np.linalg.inv(_fd_information(g, study['poses'][k], m))
            np.testing.assert_allclose(study[m]['bound'][k], B, rtol=2e-5,
                                       atol=2e-5 * np.abs(B).max())


def _scipy_fit(g, lengths, angles, method, start):
    """Maximum-likelihood pose by scipy.optimize.least_squares from ``start`` (7,)."""
    keep_l, keep_a = _measurements(g, method)

    def residual(x):
        rho, ang = _model(g, x[:3], Rotation.from_rotvec(x[3:]).as_matrix())
        da = (angles - ang + np.pi) % (2 * np.pi) - np.pi
        return np.concatenate([((lengths - rho) / g.length_stddev)[keep_l],
                               (da / g.angle_stddev)[keep_a]])

    x0 = np.r_[start[:3], Rotation.from_quat(start[3:]).as_rotvec()]
    sol = least_squares(residual, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return sol.x, 2 * sol.cost


def _error(g, x, truth):
    """Error (t_hat - t, log(R_hat R^T)) of a scipy solution, scipy's rotations."""
    R_hat = Rotation.from_rotvec(x[3:])
    return np.r_[x[:3] - truth[:3], (R_hat * Rotation.from_quat(truth[3:]).inv()).as_rotvec()]


def test_spatial_fusion_errors_and_ratio_match_scipy_least_squares(spatial):
    """The study's fusion rows are the likelihood minima an independent solver finds."""
    g, study, _ = spatial
    d, S = study['fusion'], study['fusion']['samples']
    rows = np.arange(0, d['err'].shape[0], 13)[:30]
    errs, bounds = [], []
    for r in rows:
        p, s = divmod(r, S)
        truth = study['poses'][p]
        x, chi2 = _scipy_fit(g, study['measured_lengths'][p, s], study['measured_angles'][p, s],
                             'fusion', truth)
        assert d['chi2'][r] <= chi2 + 1e-7 * (1 + chi2)
        e = _error(g, x, truth)
        diff = e - d['err'][r]
        assert diff @ np.linalg.solve(d['bound'][p], diff) < 1e-3 ** 2     # 1e-3 sigma
        errs.append(e)
        bounds.append(d['bound'][p])
    errs, bounds = np.array(errs), np.array(bounds)
    ratio = np.sqrt(np.mean(np.sum(errs[:, :3] ** 2, 1))
                    / np.mean(np.trace(bounds[:, :3, :3], axis1=1, axis2=2)))
    mine = spatial_study.summary(np.ones(len(rows), bool), d['err'][rows], bounds,
                                 d['nees'][rows])
    assert ratio == pytest.approx(mine['rms_position_mm'] / mine['bound_position_mm'],
                                  rel=1e-4)


def test_spatial_distant_estimates_are_classified_as_scipy_sees_them(spatial):
    """
    Each distant single-sensor row is what an independent solver says it is.

    scipy, started at the truth, finds the truth's minimum: its chi-square is below
    the estimate's exactly where the study says the search missed a better one; it
    is the estimate's pose where the study says 'the truth's own minimum'. Started
    at the estimate, scipy stays there (a minimum, the same chi-square).
    """
    g, study, minima = spatial
    checked = 0
    for m in ('lengths', 'angles'):
        d, S, mm = study[m], study[m]['samples'], minima[m]
        if not mm['distant']:
            continue
        label = dict(zip(mm['row_index'].tolist(), mm['row_class'].tolist()))
        for r in mm['row_index'][:6]:
            p, s = divmod(int(r), S)
            L, A = study['measured_lengths'][p, s], study['measured_angles'][p, s]
            x_truth, chi2_truth = _scipy_fit(g, L, A, m, study['poses'][p])
            x_est, chi2_est = _scipy_fit(g, L, A, m, d['pose'][r])
            assert chi2_est == pytest.approx(d['chi2'][r], rel=1e-6, abs=1e-7)
            if label[r] == 'excluded':
                continue
            better = chi2_truth < d['chi2'][r] - 1e-6 * (1 + chi2_truth)
            assert better == (label[r] == 'missed'), (m, r, label[r])
            e = _error(g, x_truth, study['poses'][p]) - d['err'][r]
            same = e @ np.linalg.solve(d['bound'][p], e) < 1e-4
            assert same == (label[r] == 'truth_minimum'), (m, r, label[r])
            checked += 1
    if g.source.endswith('spatial_frame_8.yaml'):
        assert checked >= 6                 # the frame's lengths-only twins are there


def _catenary_departure(span, rise, excess):
    """Angle [rad] between the chord and an exact catenary of length |chord| + excess."""
    chord = np.hypot(span, rise)
    S = chord + excess
    target = np.sqrt(S * S - rise * rise)
    lo, hi = 1e-6 * span, 1e9 * span                 # 2 a sinh(span / 2a) = target
    for _ in range(300):
        a = np.sqrt(lo * hi)
        if 2 * a * np.sinh(span / (2 * a)) > target:
            lo = a
        else:
            hi = a
    x0 = span / 2 - a * np.arcsinh(rise / (2 * a * np.sinh(span / (2 * a))))
    slope = np.sinh(-x0 / a)                          # y' at the anchor (x = 0)
    return np.arctan2(rise, span) - np.arctan(slope)


@pytest.mark.parametrize('robot', [0, 1], ids=['frame', 'crane'])
def test_sag_angle_matches_an_exact_catenary(robot):
    """The slack cable's gimbal reading: a catenary solved here another way, and its limit."""
    g = Geometry.from_yaml(SPATIAL[robot])
    pose = np.tile([[0.3, -0.2, 1.4, 0.1, 0.05, 0.2, 0.97]], (g.n, 1))
    pose[:, 3:] /= np.linalg.norm(pose[:, 3:], axis=1, keepdims=True)
    cables = np.arange(g.n)
    d = g.platform_points(pose)[cables, cables] - g.anchors
    chord = np.linalg.norm(d, axis=1)
    span, rise = np.hypot(d[:, 0], d[:, 1]), d[:, 2]
    elevation = np.degrees(np.arctan2(rise, span))
    assert np.ptp(elevation) > 15 and (robot == 1 or elevation.max() > 20)  # frame: both ways
    for frac in (1e-5, 1e-3, 1e-2):
        excess = frac * chord.min()
        angles, eps = spatial_study.slack_sag_angles(g, pose, cables, excess)
        exact = np.array([_catenary_departure(span[i], rise[i], excess) for i in cables])
        np.testing.assert_allclose(eps, exact, rtol=1e-6)
        if frac == 1e-5:                                # the small-sag limit, any inclination
            np.testing.assert_allclose(eps, np.sqrt(6 * excess / chord), rtol=0.02)
        # the gimbal reads the chord turned by eps, downwards, in the vertical plane
        u = d / chord[:, None]
        for i in cables:
            a = np.zeros(2 * g.n)
            a[2 * i:2 * i + 2] = angles[i]
            v = g.directions(a)[i]
            assert np.arccos(np.clip(u[i] @ v, -1, 1)) == pytest.approx(eps[i], abs=1e-7)
            assert v[2] < u[i, 2] and abs(np.cross(u[i], [0, 0, 1]) @ v) < 1e-9


def test_spatial_detection_follows_the_noncentral_chi_square():
    """Observed detection of the faults = the linearised model's prediction (seeded)."""
    g = Geometry.from_yaml(SPATIAL[1])
    f = spatial_study.fault_study(g, duration_s=40.0, seed=3, biases_sigma=(5.0, 10.0))
    assert f['clean']['alarm'] < 0.02
    for case in ('stuck', 'bias_5', 'bias_10', 'slack'):
        c = f[case]
        p = c['predicted']
        sd = np.sqrt(max(p * (1 - p), 0.01) / c['rows'])
        assert abs(c['detected'] - p) < 4 * sd + 0.02, (case, c['detected'], p)
    # the naive rate (the whole bias seen by the test) would be far higher: the check bites
    assert f['bias_5']['predicted'] < 0.3
    assert f['bias_10']['detected'] > 0.3
