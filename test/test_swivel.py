"""
Swivel pulleys on spatial robots (docs/spatial.md, sect. 9).

The model of one cable (length, swivel and wrap angle) against central finite
differences and against a construction of its own (the swivel plane and the
tangent point by root finding, the wrapped arc as a polyline); the robot file;
the pose Jacobians and the kernel's chi-square derivatives; the fusion against
scipy's multi-started least squares; a seeded Monte Carlo on
config/spatial_swivel_8.yaml (RMS against the Cramer-Rao bound, NEES, 95 %
coverage, the chi-square test); batch == single; missing joints; a stuck
angle excluded in the simulator; the fusion node on the swivel robot.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq
import yaml

from cdpm_fk import cramer_rao_bound, estimate, Geometry
from cdpm_fk.core import integrity
from cdpm_fk.core.kernels import spatial as ks
from cdpm_fk.core.kernels import swivel as sw
from cdpm_fk.core.spatial_estimators import _table, _workspace
from cdpm_fk.core.spatial_geometry import rotation_error, SpatialGeometry, Swivel
from cdpm_fk.sim.simulation import parse_faults, parse_trajectory, SensorModel, SensorSimulator
from test_spatial import _scipy_fit, left, noisy, numeric_jacobian, random_poses
from test_spatial import test_a_gross_fault_is_excluded_and_named as _gross_fault_check
from test_spatial import test_hostile_measurements_give_statuses_not_errors as _hostile_check

ROOT = Path(__file__).resolve().parent.parent
SWIVEL8 = ROOT / 'config' / 'spatial_swivel_8.yaml'
FRAME8 = ROOT / 'config' / 'spatial_frame_8.yaml'
G = Geometry.from_yaml(SWIVEL8)


def _raw():
    return yaml.safe_load(SWIVEL8.read_text())


def mixed_robot():
    """Return the swivel robot with cables 2 and 5 on gimbals, one swivel with offset, sign."""
    data = _raw()
    frame = yaml.safe_load(FRAME8.read_text())
    for i in (1, 4):
        c = data['cables'][i]
        del c['swivel']
        c['mount_rpy'] = frame['cables'][i]['mount_rpy']
    data['cables'][6].update(angle_offset=[0.1, -0.2], angle_sign=[-1, 1],
                             angle_stddev=[0.01, 0.02], angle_joints=['s7', 'w7'])
    return Geometry.from_dict(data, source='mixed.yaml')


MIXED = mixed_robot()


@pytest.fixture(scope='module', params=['swivel', 'mixed'])
def robot(request):
    return G if request.param == 'swivel' else MIXED


def _frame(rng):
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    e1 = rng.normal(size=3)
    e1 -= (e1 @ a) * a
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(a, e1), a], axis=1)


def _configurations(rng, count):
    """Random swivel frames, radii and cable vectors (in front of, beside, behind)."""
    for k in range(count):
        F = _frame(rng)
        r = [0.0, 0.03, 0.05, 0.3][k % 4]
        d = rng.normal(size=3) * 1.5
        if np.linalg.norm(F[:, :2].T @ d) < 0.2:          # keep off the swivel axis
            d += 0.5 * F[:, 0]
        yield F, r, d


def _model(F, r, d):
    values, grads, hess = np.empty(3), np.empty((3, 3)), np.empty((3, 3, 3))
    sw.cable_derivatives(np.ascontiguousarray(F.reshape(9)), r, np.asarray(d, float), values,
                         grads, hess)
    return values, grads, hess


# ------------------------------------------------------------ one cable's model
def test_the_derivatives_match_central_differences():
    rng = np.random.default_rng(1)
    for F, r, d in _configurations(rng, 40):
        v, grad, hess = _model(F, r, d)

        def f(x):
            out = _model(F, r, x)[0]
            out[1:] = np.unwrap(np.stack([v[1:], out[1:]]), axis=0)[1]
            return out
        h = 1e-6
        E = np.eye(3)
        num = np.array([(f(d + h * E[j]) - f(d - h * E[j])) / (2 * h) for j in range(3)]).T
        np.testing.assert_allclose(grad, num, rtol=1e-6, atol=1e-8)
        h = 1e-4
        num2 = np.empty((3, 3, 3))
        for a in range(3):
            for b in range(3):
                num2[:, a, b] = (f(d + h * (E[a] + E[b])) - f(d + h * (E[a] - E[b]))
                                 - f(d - h * (E[a] - E[b]))
                                 + f(d - h * (E[a] + E[b]))) / (4 * h * h)
        np.testing.assert_allclose(hess, num2, rtol=1e-4, atol=1e-5)
        assert np.allclose(hess, np.swapaxes(hess, 1, 2))


def _construction(F, b, r, P):
    """Swivel angle, wrap angle, length and exit point, built without the kernel's formulas."""
    e1, e2, a = F[:, 0], F[:, 1], F[:, 2]
    n_of = (lambda g: np.cos(g) * e1 + np.sin(g) * e2)
    # the swivel plane holds the axis and P, with P on the pulley's side (+n)
    side = (lambda g: (P - b) @ np.cross(a, n_of(g)))
    grid = np.linspace(-np.pi, np.pi, 721)
    vals = np.array([side(g) for g in grid])
    gamma = None
    for k in np.flatnonzero(np.sign(vals[:-1]) != np.sign(vals[1:])):
        g = brentq(side, grid[k], grid[k + 1], xtol=1e-15)
        if (P - b) @ n_of(g) > 0:
            gamma = g
    n = n_of(gamma)
    C = b + r * n
    # the circle from the entry point b (phi = 0), the cable running along +a there
    T_of = (lambda p: C + r * (-np.cos(p) * n + np.sin(p) * a))
    travel = (lambda p: np.sin(p) * n + np.cos(p) * a)
    tangency = (lambda p: (P - T_of(p)) @ (T_of(p) - C))
    grid = np.linspace(1e-9, 2 * np.pi - 1e-9, 4001)
    vals = np.array([tangency(p) for p in grid])
    phi = None
    for k in np.flatnonzero(np.sign(vals[:-1]) != np.sign(vals[1:])):
        p = brentq(tangency, grid[k], grid[k + 1], xtol=1e-15)
        if (P - T_of(p)) @ travel(p) > 0:       # leaving the way the cable runs
            phi = p
    T = T_of(phi)
    p = np.linspace(0.0, phi, 200001)[:, None]            # chord error r phi^3 / 24 / m^2
    poly = C + r * (-np.cos(p) * n + np.sin(p) * a)
    arc = np.sum(np.linalg.norm(np.diff(poly, axis=0), axis=1))
    return gamma, phi, arc + np.linalg.norm(P - T), T


def test_the_model_matches_an_independent_construction():
    rng = np.random.default_rng(2)
    b = np.array([0.3, -0.2, 1.0])
    seen_large_wrap = False
    for F, r, d in _configurations(rng, 24):
        if r == 0.0:
            continue
        v, _, _ = _model(F, r, d)
        gamma, phi, length, T = _construction(F, b, r, b + d)
        np.testing.assert_allclose(v[0], length, rtol=0, atol=1e-9)
        assert abs(np.angle(np.exp(1j * (v[1] - gamma)))) < 1e-10
        assert abs(np.angle(np.exp(1j * (v[2] - phi)))) < 1e-10
        # the exit point and direction the loop-closure start takes from the angles
        ox, oy, oz, ux, uy, uz, arc = sw.exit_point(np.ascontiguousarray(F.reshape(9)), r,
                                                    v[1], v[2])
        np.testing.assert_allclose(b + [ox, oy, oz], T, atol=1e-12)
        lam = length - arc
        np.testing.assert_allclose(b + [ox, oy, oz] + lam * np.array([ux, uy, uz]), b + d,
                                   atol=1e-9)
        seen_large_wrap |= phi > np.pi
    assert seen_large_wrap                      # wraps beyond 180 deg are in the sample


def test_zero_radius_is_a_point_anchor_with_a_gimbal_on_the_swivel_frame():
    rng = np.random.default_rng(3)
    F = _frame(rng)
    d = np.array([0.7, -1.2, 0.9])
    v, grad, hess = _model(F, 0.0, d)
    x = F.T @ d
    assert np.isclose(v[0], np.linalg.norm(d))
    assert np.isclose(v[1], np.arctan2(x[1], x[0]))
    assert np.isclose(v[2], np.pi / 2 - np.arctan2(x[2], np.hypot(x[0], x[1])))
    np.testing.assert_allclose(grad[0], d / np.linalg.norm(d))
    u = d / np.linalg.norm(d)
    np.testing.assert_allclose(hess[0], (np.eye(3) - np.outer(u, u)) / np.linalg.norm(d),
                               atol=1e-14)


def test_exit_points_are_where_the_free_segment_starts():
    rng = np.random.default_rng(11)
    poses = random_poses(MIXED, rng, 4)
    T = MIXED.exit_points(poses)
    assert T.shape == (4, 8, 3)
    L, A = MIXED.inverse_kinematics(poses)
    P = MIXED.platform_points(poses)
    free = P - T
    lam = np.linalg.norm(free, axis=-1)
    s = MIXED.is_swivel
    np.testing.assert_array_equal(T[:, ~s], np.broadcast_to(MIXED.anchors[~s], (4, 2, 3)))
    beta = A[:, 1::2][:, s]
    np.testing.assert_allclose(lam[:, s] + MIXED.swivel_radius[s] * beta, L[:, s], atol=1e-12)
    np.testing.assert_allclose(free / lam[..., None], MIXED.directions(A), atol=1e-12)
    assert np.all(np.linalg.norm(T - MIXED.anchors, axis=-1)[:, s] > 0.02)
    np.testing.assert_array_equal(MIXED.exit_points(poses[0]), T[0])


def test_the_model_is_nan_on_the_swivel_axis_and_inside_the_pulley():
    F = np.eye(3)
    v, grad, _ = _model(F, 0.05, [0.0, 0.0, 1.0])          # on the axis
    assert np.all(np.isnan(v)) and np.all(np.isnan(grad))
    v, _, _ = _model(F, 0.05, [0.05, 0.0, 0.02])          # inside the pulley
    assert np.all(np.isnan(v))


# ------------------------------------------------------------------- the file
def test_the_example_file_and_the_gimbal_files():
    assert isinstance(G, SpatialGeometry) and G.n == 8 and G.has_swivels
    assert G.is_swivel.dtype == bool and G.is_swivel.all()
    assert G.angle_joints[:4] == ('cable_1_swivel', 'cable_1_wrap', 'cable_2_swivel',
                                  'cable_2_wrap')
    assert G.swivel_radius.tolist() == [0.04] * 4 + [0.05] * 4
    sv = G.swivels[0]
    assert isinstance(sv, Swivel) and sv.axis == (0.0, 0.0, 1.0) and sv.radius == 0.04
    np.testing.assert_allclose(sv.reference, [0.5 ** 0.5, 0.5 ** 0.5, 0.0], rtol=0, atol=1e-15)
    for M in G.mounts:
        assert np.allclose(M.T @ M, np.eye(3)) and np.isclose(np.linalg.det(M), 1.0)
    assert np.allclose(G.mounts[4][:, 2], [0, 0, -1])
    for path in ('config/spatial_frame_8.yaml', 'config/spatial_crane_8.yaml'):
        g = Geometry.from_yaml(ROOT / path)
        assert not g.has_swivels and g.swivels == (None,) * 8
        assert g.angle_joints[0] == 'cable_1_azimuth'
        T = _table(g, None, None)
        assert np.all(T[:, ks.G_SWIVEL] == 0) and np.all(T[:, ks.G_RADIUS] == 0)
    # mixed: per-cable kinds, joints and keys
    assert MIXED.is_swivel.tolist() == [True, False, True, True, False, True, True, True]
    assert MIXED.angle_joints[2:4] == ('cable_2_azimuth', 'cable_2_elevation')
    assert MIXED.angle_joints[12:14] == ('s7', 'w7')
    assert MIXED.angle_sign[12:14].tolist() == [-1.0, 1.0]
    sub = MIXED.subset([4, 0, 1, 2, 3, 5, 6, 7])
    assert sub.is_swivel.tolist()[:3] == [False, True, False] and sub.swivels[1] == G.swivels[0]
    L, A = MIXED.inverse_kinematics(random_poses(MIXED, np.random.default_rng(0), 1)[0])
    Ls, As = sub.inverse_kinematics(random_poses(MIXED, np.random.default_rng(0), 1)[0])
    assert np.allclose(Ls[1], L[0]) and np.allclose(As[2:4], A[0:2])


def _data(**change):
    data = _raw()
    c = data['cables'][2]
    for key, value in change.items():
        if value is None:
            c.pop(key, None)
        else:
            c[key] = value
    return data


def _swivel(**change):
    s = {'axis': [0, 0, 1], 'reference': [-1, 1, 0], 'radius': 0.04}
    s.update(change)
    return {k: v for k, v in s.items() if v is not None}


@pytest.mark.parametrize('change, words', [
    (dict(swivel=_swivel(raduis=0.04, radius=None)),
     ["cables[2] ('cable_3')", "key 'swivel.raduis'", "did you mean 'swivel.radius'"]),
    (dict(swivel=_swivel(radius=None)), ["key 'swivel.radius'", 'required']),
    (dict(swivel=_swivel(axis=[0, 0, 0])), ["key 'swivel.axis'", 'not all zero']),
    (dict(swivel=_swivel(axis=[0, 1])), ["key 'swivel.axis'", 'three finite']),
    (dict(swivel=_swivel(reference=[0.01, 0, 1])), ["key 'swivel.reference'", 'parallel']),
    (dict(swivel=_swivel(radius=-0.01)), ["key 'swivel.radius'", '>= 0']),
    (dict(swivel=_swivel(radius='big')), ["key 'swivel.radius'"]),
    (dict(swivel=0.04), ["key 'swivel'", 'mapping with axis, reference, radius']),
    (dict(mount_rpy=[0, 0, 1]), ["key 'mount_rpy'", 'swivel cable has no gimbal mount']),
    (dict(angle_joints=['s3']), ["key 'angle_joints'", '[swivel, wrap]']),
    (dict(angle_stddev=[0.01, -1]), ["key 'angle_stddev'", 'finite positive']),
    (dict(angle_offset=[0, 0, 0]), ["key 'angle_offset'", '[swivel, wrap]']),
])
def test_bad_swivel_values_name_the_file_cable_and_key(change, words):
    with pytest.raises(ValueError) as e:
        Geometry.from_dict(_data(**change), source='robot.yaml')
    msg = str(e.value)
    assert msg.startswith('robot.yaml') and '\n' not in msg
    for w in words:
        assert w in msg, msg


def test_the_constructor_takes_swivels_and_refuses_bad_ones():
    kw = dict(anchors=G.anchors, attachments=G.attachments, length_stddev=0.005,
              angle_stddev=0.0175)
    g = SpatialGeometry(swivels=G.swivels, **kw)
    assert g.swivels == G.swivels and g.angle_joints == G.angle_joints
    as_maps = [{'axis': s.axis, 'reference': s.reference, 'radius': s.radius}
               for s in G.swivels]
    assert SpatialGeometry(swivels=as_maps, **kw).swivels == G.swivels
    with pytest.raises(ValueError, match="key 'swivels': expected 8 entries"):
        SpatialGeometry(swivels=G.swivels[:7], **kw)
    rpy = np.zeros((8, 3))
    rpy[3, 0] = 0.1
    with pytest.raises(ValueError, match=r"cables\[3\].*key 'mount_rpy'"):
        SpatialGeometry(swivels=G.swivels, mount_rpy=rpy, **kw)


# ------------------------------------------------------------------ the model
def test_pose_jacobians_match_finite_differences(robot):
    rng = np.random.default_rng(4)
    for pose in random_poses(robot, rng, 3):
        _, _, J_rho, J_ang = robot.measurement_model(pose)
        J = np.concatenate([J_rho, J_ang])
        np.testing.assert_allclose(J, numeric_jacobian(robot, pose), rtol=1e-6, atol=1e-7)
        u = robot.directions(robot.inverse_kinematics(pose)[1])
        tangent = np.einsum('nk,nk->n', u, J_rho[:, :3])   # length gradient = free segment
        assert np.allclose(tangent[robot.is_swivel], 1.0)


def test_the_kernels_gradient_and_hessian_match_finite_differences(robot):
    rng = np.random.default_rng(5)
    pose = random_poses(robot, rng, 1)[0]
    rho, ang = noisy(robot, pose, rng)
    rho, ang = rho + 0.02 * rng.standard_normal(8), ang + 0.05 * rng.standard_normal(16)
    ml, ma = np.ones(8, bool), np.ones(16, bool)
    ml[2] = ma[5] = False
    Gt = _table(robot, None, None)
    chi2, H, g, S = ks.model_matrices(Gt, pose, rho, ang, ml, ma)
    r, a = robot.inverse_kinematics(pose)
    ref = (np.sum(((rho - r) / robot.length_stddev)[ml] ** 2)
           + np.sum((np.angle(np.exp(1j * (ang - a))) / robot.angle_stddev)[ma] ** 2))
    assert np.isclose(chi2, ref, rtol=1e-12)

    def half_chi2(delta):
        moved = left(pose + np.r_[delta[:3], 0, 0, 0, 0], delta[3:])
        return 0.5 * ks.model_matrices(Gt, moved, rho, ang, ml, ma)[0]
    h = 1e-5
    E = np.eye(6) * h
    grad = np.array([(half_chi2(E[k]) - half_chi2(-E[k])) / (2 * h) for k in range(6)])
    np.testing.assert_allclose(-g, grad, rtol=1e-6, atol=1e-4)
    h = 1e-4
    E = np.eye(6) * h
    hess = np.array([[(half_chi2(E[a] + E[b]) - half_chi2(E[a] - E[b]) - half_chi2(E[b] - E[a])
                       + half_chi2(-E[a] - E[b])) / (4 * h * h) for b in range(6)]
                     for a in range(6)])
    np.testing.assert_allclose(H - S, hess, rtol=1e-4, atol=1e-5 * np.abs(hess).max())
    assert np.abs(S).max() > 1e-3 * np.abs(H).max()
    J = numeric_jacobian(robot, pose)
    W = np.concatenate([np.where(ml, 1 / robot.length_stddev ** 2, 0),
                        np.where(ma, 1 / robot.angle_stddev ** 2, 0)])
    np.testing.assert_allclose(H, J.T @ (W[:, None] * J), rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------- the fusion
def test_noise_free_poses_and_the_loop_closure_start_are_exact(robot):
    rng = np.random.default_rng(6)
    poses = random_poses(robot, rng, 200)
    rho, ang = robot.inverse_kinematics(poses)
    e = estimate(robot, lengths=rho, angles=ang)
    assert np.all(e.status == 'ok')
    assert np.max(np.abs(e.pose[:, :3] - poses[:, :3])) < 1e-9
    assert np.max(np.abs(rotation_error(e.pose[:, 3:], poses[:, 3:]))) < 1e-9
    Gt, W = _table(robot, None, None), _workspace(robot)
    for k in range(5):
        start = np.empty(7)
        assert ks.loop_closure_start(Gt, W, rho[k], ang[k], np.ones(8, bool),
                                     np.ones(16, bool), np.zeros(7), False, start,
                                     ks._scratch(robot.n), 1e-10)
        assert np.allclose(start[:3], poses[k, :3], atol=1e-9)
        assert np.max(np.abs(rotation_error(start[3:], poses[k, 3:]))) < 1e-9
    # angles only and lengths only
    a = estimate(robot, angles=ang[:20])
    assert np.all(a.status == 'ok') and np.all(a.dof == 10)
    assert np.max(np.abs(a.pose[:, :3] - poses[:20, :3])) < 1e-8
    lo = estimate(robot, lengths=rho[:3], method='lengths', initial_guess=poses[:3])
    assert np.all(lo.valid) and np.max(np.abs(lo.pose[:, :3] - poses[:3, :3])) < 1e-8


def test_the_fusion_is_the_likelihood_minimum_scipy_finds(robot):
    rng = np.random.default_rng(7)
    for pose in random_poses(robot, rng, 3):
        rho, ang = noisy(robot, pose, rng)
        e = estimate(robot, lengths=rho, angles=ang, fault_exclusion=False)
        x, chi2 = _scipy_fit(robot, rho, ang, rng)
        assert e.chi2 <= chi2 + 1e-7
        assert np.isclose(e.chi2, chi2, rtol=1e-7, atol=1e-9)
        d = np.r_[e.pose[:3] - x[:3], rotation_error(e.pose[3:], x[3:])]
        assert d @ np.linalg.solve(e.covariance, d) < 1e-4 ** 2


def test_the_covariance_is_the_inverse_information_and_the_bound(robot):
    rng = np.random.default_rng(8)
    pose = random_poses(robot, rng, 1)[0]
    rho, ang = noisy(robot, pose, rng)
    e = estimate(robot, lengths=rho, angles=ang)
    W = np.concatenate([1 / robot.length_stddev ** 2, 1 / robot.angle_stddev ** 2])
    J = numeric_jacobian(robot, e.pose)
    C = np.linalg.inv(J.T @ (W[:, None] * J))
    np.testing.assert_allclose(e.covariance, C, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(cramer_rao_bound(robot, e.pose), C, rtol=1e-5, atol=1e-12)


def test_monte_carlo_rms_on_the_bound_nees_coverage_and_the_chi2_test():
    """20 000 seeded poses of the swivel robot, tilts to 45 deg, any yaw, the file's noise."""
    rng = np.random.default_rng(2026)
    N = 20000
    poses = random_poses(G, rng, N)
    rho, ang = noisy(G, poses, rng)
    e = estimate(G, lengths=rho, angles=ang, fault_exclusion=False)
    assert np.all(e.valid)
    err = np.concatenate([e.pose[:, :3] - poses[:, :3],
                          rotation_error(e.pose[:, 3:], poses[:, 3:])], 1)
    crb = cramer_rao_bound(G, poses)
    # RMS over RMS bound; its Monte Carlo sd is about 0.5 % here: 3 % is 6 sd
    sq = err ** 2
    pos = np.sqrt(np.sum(sq[:, :3]) / np.sum(np.trace(crb[:, :3, :3], 0, 1, 2)))
    rot = np.sqrt(np.sum(sq[:, 3:]) / np.sum(np.trace(crb[:, 3:, 3:], 0, 1, 2)))
    assert abs(pos - 1.0) < 0.03 and abs(rot - 1.0) < 0.03, (pos, rot)
    nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(e.covariance), err)
    # mean of N chi2(6): sd sqrt(12 / N) = 0.024; coverage sd 0.15 %
    assert abs(nees.mean() - 6.0) < 0.3, nees.mean()
    coverage = np.mean(nees <= integrity.chi2_ppf(0.95, 6))
    assert 0.94 <= coverage <= 0.96, coverage
    # the chi-square of the fit: 24 - 6 = 18 dof (mean sd 0.04); rejections at 1e-3
    assert np.all(e.dof == 18) and abs(e.chi2.mean() - 18.0) < 0.3, e.chi2.mean()
    assert np.mean(e.status == 'inconsistent') < 3e-3


def test_batch_equals_single_with_faults_and_missing(robot):
    rng = np.random.default_rng(9)
    poses = random_poses(robot, rng, 30)
    rho, ang = noisy(robot, poses, rng)
    rho[::5, 2] += 0.2                      # gross length faults
    ang[1::5, 6:8] += 0.4                   # gross faults of cable 4's pulley encoders
    rho[2::5, 0] = np.nan
    ang[3::5, 3] = np.nan
    batch = estimate(robot, lengths=rho, angles=ang)
    assert np.sum(batch.status == 'excluded') >= 10
    for k in range(30):
        lean = estimate(robot, lengths=rho[k], angles=ang[k])
        general = estimate(robot, lengths=list(rho[k]), angles=list(ang[k]))
        for one in (lean, general):
            assert one.status == batch.status[k] and one.dof == batch.dof[k]
            np.testing.assert_array_equal(one.pose, batch.pose[k])
            np.testing.assert_array_equal(one.covariance, batch.covariance[k])
            assert (one.excluded_angles == batch.excluded_angles[k]).all()


@pytest.mark.parametrize('which', ['length', 'angles'])
def test_a_gross_fault_is_excluded_and_named(robot, which):
    """Run test_spatial.py's check on the swivel robots: a length, a pulley's encoders."""
    _gross_fault_check(robot, which)


def test_hostile_measurements_give_statuses_not_errors(robot):
    """Run test_spatial.py's check on the swivel robots: garbage is never 'ok'."""
    _hostile_check(robot)


def test_lengths_only_with_the_guess_and_margin_keeps_the_mode():
    rng = np.random.default_rng(12)
    poses = random_poses(G, rng, 200)
    rho, _ = noisy(G, poses, rng)
    e = estimate(G, lengths=rho, initial_guess=poses, guess_margin=9.0)
    assert np.all(e.valid) and not e.used_angles.any()
    far = np.linalg.norm(rotation_error(e.pose[:, 3:], poses[:, 3:]), axis=1) > np.radians(20)
    assert far.mean() <= 0.03, far.sum()
    # without the guess the symmetric layout's other modes are reached (56 of 200 here)
    e = estimate(G, lengths=rho)
    far = np.linalg.norm(rotation_error(e.pose[:, 3:], poses[:, 3:]), axis=1) > np.radians(20)
    assert far.mean() > 0.1, far.sum()


def test_a_missing_joint_is_nan_and_the_rest_is_used():
    rng = np.random.default_rng(10)
    pose = random_poses(G, rng, 1)[0]
    rho, ang = G.inverse_kinematics(pose)
    ang[[4, 11]] = np.nan                   # cable 3's swivel, cable 6's wrap angle
    rho[7] = np.nan
    e = estimate(G, lengths=rho, angles=ang)
    assert e.status == 'ok' and e.dof == 7 + 14 - 6
    assert not e.used_angles[4] and e.used_angles[5] and not e.used_angles[11]
    assert not e.used_lengths[7]
    assert np.allclose(e.pose[:3], pose[:3], atol=1e-9)
    ref = cramer_rao_bound(G, e.pose, use_lengths=e.used_lengths, use_angles=e.used_angles)
    np.testing.assert_allclose(e.covariance, ref, rtol=1e-6)
    assert np.all(np.diag(e.covariance) > np.diag(cramer_rao_bound(G, e.pose)))


def test_the_simulator_reads_the_pulley_encoders_and_a_stuck_one_is_excluded():
    data = _raw()
    data['cables'][2].update(angle_offset=[0.3, -0.1], angle_sign=[-1, 1])
    g = Geometry.from_dict(data, source='offset.yaml')
    clean = SensorSimulator(g, sensor_model=SensorModel.from_geometry(
        g, length_stddev_m=0, angle_stddev_rad=0), trajectory=parse_trajectory('lissajous', g))
    out = clean.run(np.linspace(0, 5, 11))
    rho, ang = g.inverse_kinematics(out['pose'])
    np.testing.assert_allclose(out['lengths'], rho, atol=1e-12)
    np.testing.assert_allclose(out['angles'], ang, atol=1e-12)
    np.testing.assert_allclose(g.joints_to_angles(out['arm_angles']), ang, atol=1e-12)
    assert not np.allclose(out['arm_angles'][:, 4:6], ang[:, 4:6])
    faults = parse_faults('stuck angles cable_3_swivel start_s=1', g)
    assert faults[0].cables == (4,)
    sim = SensorSimulator(g, seed=3, faults=faults, trajectory=parse_trajectory(
        'lissajous roll_amplitude_rad=0.4 pitch_amplitude_rad=0.4', g))
    t = np.arange(0.0, 30.0, 0.05)
    s = sim.run(t)
    e = estimate(g, lengths=s['lengths'], angles=s['angles'])
    true_swivel = g.inverse_kinematics(s['pose'])[1][:, 4]
    stuck = np.abs(np.angle(np.exp(1j * (s['angles'][:, 4] - true_swivel))))
    off = stuck > 8 * g.angle_stddev[4]
    assert off.sum() > 200
    hit = (e.status == 'excluded') & e.excluded_angles[:, 4] & e.excluded_angles[:, 5]
    assert hit[off].mean() > 0.95, hit[off].mean()
    assert e.excluded_angles[off & hit].sum() == 2 * (off & hit).sum()
    names = estimate(g, lengths=s['lengths'][off][0], angles=s['angles'][off][0])
    assert names.excluded_names(g) == ['cable_3/angles']
    # the excluded estimates stay consistent with their covariance
    err = np.concatenate([e.pose[off, :3] - s['pose'][off, :3],
                          rotation_error(e.pose[off, 3:], s['pose'][off, 3:])], 1)
    nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(e.covariance[off]), err)
    assert nees.mean() < 8.0, nees.mean()


# ------------------------------------------------------------------------ ROS
@pytest.mark.timeout(90)
def test_the_fusion_node_on_the_swivel_robot(ros_context, ros_namespace):
    pytest.importorskip('rclpy')
    from test_spatial_ros import msg_pose, SpatialHarness
    h = SpatialHarness(ros_context, ros_namespace, yaml=SWIVEL8)
    try:
        rng = np.random.default_rng(21)
        truths = random_poses(G, rng, 100, tilt_deg=30.0)
        sent = {}
        for k, pose in enumerate(truths):
            stamp = h.now_ns()
            sent[stamp] = pose
            h.publish_pose(pose, stamp, rng)
            assert h.wait_poses(k + 1), f'no pose for sample {k}'
        nees = []
        from cdpm_fk.ros.conversions import stamp_to_ns
        for msg in h.poses:
            truth = sent[stamp_to_ns(msg.header.stamp)]
            x, C = msg_pose(msg)
            assert np.all(np.isfinite(x)) and np.all(np.linalg.eigvalsh(C) > 0)
            e = np.concatenate([x[:3] - truth[:3], rotation_error(x[3:], truth[3:])])
            nees.append(e @ np.linalg.solve(C, e))
        # mean of 100 chi-square(6): sd 0.35
        assert 4.6 < np.mean(nees) < 7.4, np.mean(nees)
        assert h.node.counters.published == 100
    finally:
        h.close()
