"""Spatial (6-DOF) robots: geometry file, model, Jacobians and the compiled fusion."""

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from cdpm_fk import cramer_rao_bound, estimate, Geometry
from cdpm_fk.core import integrity
from cdpm_fk.core.spatial_geometry import (matrix_to_quat, quat_multiply, quat_to_matrix,
                                           rotation_error, rotvec_to_quat, SpatialGeometry)
from cdpm_fk.tools.spatial_study import random_poses

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ['config/spatial_frame_8.yaml', 'config/spatial_crane_8.yaml']


@pytest.fixture(scope='module', params=ROBOTS, ids=lambda p: Path(p).stem)
def robot(request):
    return Geometry.from_yaml(ROOT / request.param)


def noisy(g, pose, rng):
    rho, ang = g.inverse_kinematics(pose)
    return (rho + g.length_stddev * rng.standard_normal(rho.shape),
            ang + g.angle_stddev * rng.standard_normal(ang.shape))


def left(pose, dtheta):
    """``pose`` rotated by ``dtheta`` about the fixed axes."""
    out = np.array(pose, dtype=float)
    out[3:] = quat_multiply(rotvec_to_quat(dtheta), pose[3:])
    return out


def numeric_jacobian(g, pose, body=False, h=1e-6):
    """Central differences of [rho; angles] over (t, rotation) (fixed or body axes)."""
    def f(p):
        rho, ang = g.inverse_kinematics(p)
        return np.concatenate([rho, ang])
    J = np.empty((3 * g.n, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        if k < 3:
            plus, minus = pose + np.r_[d[:3], 0, 0, 0, 0], pose - np.r_[d[:3], 0, 0, 0, 0]
        elif body:
            plus, minus = pose.copy(), pose.copy()
            plus[3:] = quat_multiply(pose[3:], rotvec_to_quat(d[3:]))
            minus[3:] = quat_multiply(pose[3:], rotvec_to_quat(-d[3:]))
        else:
            plus, minus = left(pose, d[3:]), left(pose, -d[3:])
        diff = f(plus) - f(minus)
        diff[g.n:] = (diff[g.n:] + np.pi) % (2 * np.pi) - np.pi
        J[:, k] = diff / (2 * h)
    return J


# ------------------------------------------------------------------ the file
def test_the_example_robots_are_spatial_and_planar_files_are_not():
    for path in ROBOTS:
        g = Geometry.from_yaml(ROOT / path)
        assert isinstance(g, SpatialGeometry) and g.n == 8
        assert g.angle_joints[:2] == ('cable_1_azimuth', 'cable_1_elevation')
        assert g.length_stddev.tolist() == [0.005] * 8
        assert np.allclose(g.angle_stddev, 0.0175) and g.angle_stddev.shape == (16,)
    g = Geometry.from_yaml(ROOT / 'config/default_robot.yaml')
    assert type(g) is Geometry


def _data(**cable_changes):
    cables = []
    for i in range(6):
        a = [np.cos(i), np.sin(i), float(i % 2) * 2.0]
        c = {'name': f'c{i}', 'anchor': a, 'attachment': [0.1 * (i % 3), 0.1, 0.1 * (i % 2)]}
        cables.append(c)
    for key, value in cable_changes.items():
        if value is None:
            cables[2].pop(key, None)
        else:
            cables[2][key] = value
    return {'frame_id': 'base', 'sensors': {'length_stddev': 0.01, 'angle_stddev': 0.02},
            'cables': cables}


def test_per_joint_keys_are_read():
    g = Geometry.from_dict(_data(angle_joints=['az', 'el'], angle_offset=[0.1, -0.2],
                                 angle_sign=[1, -1], angle_stddev=[0.01, 0.03],
                                 mount_rpy=[0.0, 0.5, 1.0], length_stddev=0.002))
    assert g.angle_joints[4:6] == ('az', 'el')
    assert g.angle_offset[4:6].tolist() == [0.1, -0.2]
    assert g.angle_sign[4:6].tolist() == [1.0, -1.0]
    assert g.angle_stddev[4:6].tolist() == [0.01, 0.03]
    assert g.length_stddev[2] == 0.002
    M = g.mounts[2]
    assert np.allclose(M @ M.T, np.eye(3)) and np.isclose(np.linalg.det(M), 1.0)
    joints = np.linspace(-1, 1, 12)
    assert np.allclose(g.angles_to_joints(g.joints_to_angles(joints)), joints)
    assert np.isclose(g.joints_to_angles(joints)[5], -joints[5] - 0.2)


@pytest.mark.parametrize('change, words', [
    (dict(anchor=[1.0, 2.0]), ["cables[2] ('c2')", "key 'anchor'", 'three finite']),
    (dict(angle_joint='x'), ["cables[2] ('c2')", "key 'angle_joint'", 'angle_joints']),
    (dict(angle_joints=['a']), ["key 'angle_joints'", 'two']),
    (dict(angle_sign=[1, 2]), ["cables[2] ('c2')", "key 'angle_sign'", '+1 or -1']),
    (dict(angle_stddev=[0.01, 0.0]), ["key 'angle_stddev'", 'positive']),
    (dict(angle_offset=[0.0, 0.0, 0.0]), ["key 'angle_offset'", 'two']),
    (dict(mount_rpy=[0.0, 'a', 0.0]), ["key 'mount_rpy'", 'roll, pitch, yaw']),
    (dict(mount_ryp=[0.0, 0.0, 0.0]), ["key 'mount_ryp'", "did you mean 'mount_rpy'"]),
    (dict(anchor=[np.cos(1), np.sin(1), 2.0]), ["key 'anchor'", 'coincides', 'cables[1]']),
])
def test_bad_values_name_the_file_cable_and_key(change, words):
    with pytest.raises(ValueError) as e:
        Geometry.from_dict(_data(**change), source='robot.yaml')
    msg = str(e.value)
    assert msg.startswith('robot.yaml')
    for w in words:
        assert w in msg, msg


def test_too_few_cables_and_a_bad_workspace_are_refused():
    d = _data()
    d['cables'] = d['cables'][:5]
    with pytest.raises(ValueError, match='at least 6 cables, got 5'):
        Geometry.from_dict(d, source='r.yaml')
    d = _data()
    d['workspace'] = {'x': [0, 1], 'y': [0, 1]}
    with pytest.raises(ValueError, match="key 'workspace'.*z: \\[zmin, zmax\\]"):
        Geometry.from_dict(d, source='r.yaml')


# ----------------------------------------------------------------- the model
def test_rotation_helpers_are_consistent():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(50, 3))
    q = rotvec_to_quat(v)
    R = quat_to_matrix(q)
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    q2 = matrix_to_quat(R)
    assert np.allclose(np.abs(np.sum(q * q2, 1)), 1.0)
    small = 1e-3 * rng.normal(size=(50, 3))
    q_pert = quat_multiply(rotvec_to_quat(small), q)
    assert np.allclose(rotation_error(q_pert, q), small, atol=1e-12)
    # fixed axes: exp([d]x) R
    K = np.array([[0, -small[0, 2], small[0, 1]], [small[0, 2], 0, -small[0, 0]],
                  [-small[0, 1], small[0, 0], 0]])
    assert np.allclose(quat_to_matrix(q_pert[0]), (np.eye(3) + K) @ R[0], atol=1e-5)


def test_inverse_kinematics_matches_the_definition(robot):
    rng = np.random.default_rng(2)
    pose = random_poses(robot, rng, 1)[0]
    rho, ang = robot.inverse_kinematics(pose)
    P = pose[:3] + robot.attachments @ quat_to_matrix(pose[3:]).T
    d = P - robot.anchors
    assert np.allclose(rho, np.linalg.norm(d, axis=1))
    u = robot.directions(ang)
    assert np.allclose(u, d / rho[:, None], atol=1e-12)


@pytest.mark.parametrize('seed', [3, 4])
def test_jacobians_match_finite_differences_about_the_fixed_axes(robot, seed):
    rng = np.random.default_rng(seed)
    pose = random_poses(robot, rng, 1)[0]
    _, _, J_rho, J_ang = robot.measurement_model(pose)
    J = np.concatenate([J_rho, J_ang])
    J_fixed = numeric_jacobian(robot, pose)
    assert np.allclose(J, J_fixed, rtol=1e-6, atol=1e-7)
    # the other convention (body axes) differs: the test can tell them apart
    J_body = numeric_jacobian(robot, pose, body=True)
    assert np.max(np.abs(J[:, 3:] - J_body[:, 3:])) > 1e-2


def test_the_kernels_gradient_and_hessian_match_finite_differences(robot):
    from cdpm_fk.core.kernels import spatial as ks
    from cdpm_fk.core.spatial_estimators import _table
    rng = np.random.default_rng(12)
    pose = random_poses(robot, rng, 1)[0]
    rho, ang = noisy(robot, pose, rng)
    rho, ang = rho + 0.02 * rng.standard_normal(8), ang + 0.05 * rng.standard_normal(16)
    ml, ma = np.ones(8, bool), np.ones(16, bool)
    ml[2] = ma[5] = False
    G = _table(robot, None, None)
    chi2, H, g, S = ks.model_matrices(G, pose, rho, ang, ml, ma)

    def half_chi2(delta):
        moved = left(pose + np.r_[delta[:3], 0, 0, 0, 0], delta[3:])
        return 0.5 * ks.model_matrices(G, moved, rho, ang, ml, ma)[0]
    h = 1e-5
    E = np.eye(6) * h
    grad = np.array([(half_chi2(E[k]) - half_chi2(-E[k])) / (2 * h) for k in range(6)])
    assert np.allclose(-g, grad, rtol=1e-6, atol=1e-4)
    h = 1e-4
    E = np.eye(6) * h
    hess = np.array([[(half_chi2(E[a] + E[b]) - half_chi2(E[a] - E[b]) - half_chi2(E[b] - E[a])
                       + half_chi2(-E[a] - E[b])) / (4 * h * h) for b in range(6)]
                     for a in range(6)])
    assert np.allclose(H - S, hess, rtol=1e-4, atol=1e-2 * np.abs(hess).max() * 1e-3)
    assert np.abs(S).max() > 1e-3 * np.abs(H).max()          # the curvature term is there


# ---------------------------------------------------------------- the kernel
def test_noise_free_poses_are_recovered_single_and_batch(robot):
    rng = np.random.default_rng(5)
    poses = random_poses(robot, rng, 200)
    rho, ang = robot.inverse_kinematics(poses)
    e = estimate(robot, lengths=rho, angles=ang)
    assert np.all(e.status == 'ok')
    assert np.max(np.abs(e.pose[:, :3] - poses[:, :3])) < 1e-9
    assert np.max(np.abs(rotation_error(e.pose[:, 3:], poses[:, 3:]))) < 1e-9
    assert np.all(e.pose[:, 6] >= 0) and np.allclose(np.linalg.norm(e.pose[:, 3:], axis=1), 1)
    one = estimate(robot, lengths=rho[7], angles=ang[7])
    assert one.status == 'ok' and one.pose.shape == (7,) and one.covariance.shape == (6, 6)
    assert np.allclose(one.pose, e.pose[7], atol=1e-12)
    assert np.allclose(one.covariance, e.covariance[7], rtol=1e-9)


def _scipy_fit(g, rho, ang, rng, starts=12):
    """Multi-started scipy least_squares on the same whitened residuals (t, rotvec)."""
    sl, sa = g.length_stddev, g.angle_stddev

    def residual(x):
        p = np.r_[x[:3], rotvec_to_quat(x[3:])]
        r, a = g.inverse_kinematics(p)
        da = (ang - a + np.pi) % (2 * np.pi) - np.pi
        return np.concatenate([(rho - r) / sl, da / sa])

    ws = np.array(g.workspace)
    best = None
    for _ in range(starts):
        x0 = np.r_[rng.uniform(ws[:, 0], ws[:, 1]), rng.normal(scale=0.6, size=3)]
        sol = least_squares(residual, x0, xtol=1e-14, ftol=1e-14, gtol=1e-14)
        if best is None or sol.cost < best.cost:
            best = sol
    return np.r_[best.x[:3], rotvec_to_quat(best.x[3:])], 2 * best.cost


def test_fusion_is_the_likelihood_minimum_scipy_finds(robot):
    rng = np.random.default_rng(6)
    for pose in random_poses(robot, rng, 4):
        rho, ang = noisy(robot, pose, rng)
        e = estimate(robot, lengths=rho, angles=ang, fault_exclusion=False)
        x, chi2 = _scipy_fit(robot, rho, ang, rng)
        assert e.chi2 <= chi2 + 1e-7
        assert np.isclose(e.chi2, chi2, rtol=1e-7, atol=1e-9)
        d = np.r_[e.pose[:3] - x[:3], rotation_error(e.pose[3:], x[3:])]
        assert d @ np.linalg.solve(e.covariance, d) < 1e-4 ** 2     # 1e-4 sigma apart


def test_covariance_is_the_inverse_information_about_the_fixed_axes(robot):
    rng = np.random.default_rng(7)
    pose = random_poses(robot, rng, 1)[0]
    rho, ang = noisy(robot, pose, rng)
    e = estimate(robot, lengths=rho, angles=ang)
    W = np.concatenate([1 / robot.length_stddev ** 2, 1 / robot.angle_stddev ** 2])
    J = numeric_jacobian(robot, e.pose)           # quaternion perturbed about fixed axes
    C = np.linalg.inv(J.T @ (W[:, None] * J))
    assert np.allclose(e.covariance, C, rtol=1e-5, atol=1e-12)
    J_body = numeric_jacobian(robot, e.pose, body=True)
    C_body = np.linalg.inv(J_body.T @ (W[:, None] * J_body))
    assert not np.allclose(e.covariance[3:, 3:], C_body[3:, 3:], rtol=0.05)
    assert np.allclose(cramer_rao_bound(robot, e.pose), C, rtol=1e-5, atol=1e-12)


def test_missing_measurements_are_nan_and_too_few_are_unobservable(robot):
    rng = np.random.default_rng(8)
    pose = random_poses(robot, rng, 1)[0]
    rho, ang = robot.inverse_kinematics(pose)
    rho[[1, 4]] = np.nan
    ang[[0, 1, 9]] = np.nan
    e = estimate(robot, lengths=rho, angles=ang)
    assert e.status == 'ok' and e.dof == 6 + 13 - 6
    assert not e.used_lengths[1] and not e.used_angles[9] and e.used_angles[8]
    assert np.allclose(e.pose[:3], pose[:3], atol=1e-9)
    few = np.full(8, np.nan)
    few[:5] = rho[[0, 2, 3, 5, 6]]
    e = estimate(robot, lengths=few)
    assert e.status == 'unobservable' and not e.valid and np.all(np.isnan(e.pose))


def test_lengths_only_and_angles_only(robot):
    rng = np.random.default_rng(9)
    for pose in random_poses(robot, rng, 3, tilt_deg=30.0):
        rho, ang = robot.inverse_kinematics(pose)
        a = estimate(robot, angles=ang)
        assert a.status == 'ok' and a.dof == 10
        assert np.allclose(a.pose[:3], pose[:3], atol=1e-8)
        lo = estimate(robot, lengths=rho, method='lengths')
        assert lo.valid and lo.dof == 2 and not lo.used_angles.any()
        # the multi-start finds an exact fit (it may be another assembly mode)
        assert lo.chi2 < 1e-12
        near = estimate(robot, lengths=rho, method='lengths', initial_guess=pose)
        assert np.allclose(near.pose[:3], pose[:3], atol=1e-8)


@pytest.mark.parametrize('which', ['length', 'angles'])
def test_a_gross_fault_is_excluded_and_named(robot, which):
    rng = np.random.default_rng(10)
    hits = 0
    for pose in random_poses(robot, rng, 10):
        rho, ang = noisy(robot, pose, rng)
        if which == 'length':
            rho[3] += 0.15
        else:
            ang[10] += 0.3
            ang[11] -= 0.2
        e = estimate(robot, lengths=rho, angles=ang)
        hits += e.status == 'excluded' and (e.excluded_lengths[3] if which == 'length'
                                            else e.excluded_angles[10:12].all())
        if e.status == 'excluded':
            assert e.excluded_names(robot) == (['cable_4/length'] if which == 'length'
                                               else ['cable_6/angles'])
        if e.status == 'excluded':
            assert e.excluded_lengths.sum() + e.excluded_angles.sum() == \
                (1 if which == 'length' else 2)
            assert e.chi2 <= integrity.chi2_ppf(1 - 1e-3, e.dof)
    assert hits >= 9


def test_nees_and_coverage_over_the_workspace(robot):
    """Monte Carlo: NEES with 6 dof and the 95 % ellipsoid's coverage (seeded)."""
    rng = np.random.default_rng(11)
    N = 3000
    poses = random_poses(robot, rng, N)
    rho, ang = noisy(robot, poses, rng)
    e = estimate(robot, lengths=rho, angles=ang, fault_exclusion=False)
    assert np.all(e.valid)
    err = np.concatenate([e.pose[:, :3] - poses[:, :3],
                          rotation_error(e.pose[:, 3:], poses[:, 3:])], 1)
    nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(e.covariance), err)
    # mean of N chi2_6 draws: sd sqrt(12 / N) = 0.063; 4 sd
    assert abs(nees.mean() - 6.0) < 0.25
    coverage = np.mean(nees <= integrity.chi2_ppf(0.95, 6))
    assert abs(coverage - 0.95) < 4 * np.sqrt(0.95 * 0.05 / N)


def test_the_single_lane_batch_and_lists_agree_with_faults_and_missing(robot):
    """The lean single call, the general path and the batch give the same rows."""
    rng = np.random.default_rng(13)
    poses = random_poses(robot, rng, 40)
    rho, ang = noisy(robot, poses, rng)
    rho[::5, 2] += 0.2                      # gross length faults
    ang[1::5, 6:8] += 0.4                   # gross gimbal faults
    rho[2::5, 0] = np.nan
    ang[3::5, 3] = np.nan
    batch = estimate(robot, lengths=rho, angles=ang)
    assert set(batch.status) <= {'ok', 'excluded', 'inconsistent'}
    assert np.sum(batch.status == 'excluded') >= 14
    for k in range(40):
        lean = estimate(robot, lengths=rho[k], angles=ang[k])
        general = estimate(robot, lengths=list(rho[k]), angles=list(ang[k]))
        for e in (lean, general):
            assert e.status == batch.status[k] and e.dof == batch.dof[k]
            assert np.allclose(e.pose, batch.pose[k], rtol=0, atol=1e-12)
            assert np.allclose(e.covariance, batch.covariance[k], rtol=1e-10, atol=1e-18)
            assert (e.excluded_angles == batch.excluded_angles[k]).all()
            assert (e.used_lengths == batch.used_lengths[k]).all()


def test_warmup_compiles_the_spatial_kernels():
    from cdpm_fk.core import spatial_estimators
    one, batch, poses = spatial_estimators.warmup()          # a 2 m cube, single and batch
    poses[:, 3:] /= np.linalg.norm(poses[:, 3:], axis=1, keepdims=True)
    assert one.status == 'ok' and list(batch.status) == ['ok', 'ok']
    assert np.allclose(one.pose, poses[0], atol=1e-9)
    assert np.allclose(batch.pose, poses, atol=1e-9)


def test_bad_inputs_raise_value_errors(robot):
    rho, ang = robot.inverse_kinematics(random_poses(robot, np.random.default_rng(14), 1)[0])
    with pytest.raises(ValueError, match=r'angles: expected shape \(16,\) or \(N, 16\)'):
        estimate(robot, lengths=rho, angles=ang[:8])
    with pytest.raises(ValueError, match='not a spatial method'):
        estimate(robot, lengths=rho, angles=ang, method='paper')
    with pytest.raises(ValueError, match='angle_stddev: must be finite and > 0'):
        estimate(robot, lengths=rho, angles=ang, angle_stddev=0.0)
    with pytest.raises(ValueError, match=r'lengths: 2 rows, the other inputs have 3'):
        estimate(robot, lengths=np.tile(rho, (2, 1)), angles=np.tile(ang, (3, 1)))
    e = estimate(robot, lengths=rho, angles=ang, angle_stddev=2 * robot.angle_stddev,
                 length_stddev=0.01)
    ref = cramer_rao_bound(robot, e.pose, angle_stddev=2 * robot.angle_stddev,
                           length_stddev=0.01)
    assert np.allclose(e.covariance, ref, rtol=1e-6)


def test_hostile_measurements_give_statuses_not_errors(robot):
    rng = np.random.default_rng(15)
    n = robot.n
    rows = np.concatenate([rng.uniform(0, 10, (6, n)), np.full((1, n), np.nan),
                           np.zeros((1, n)), np.full((1, n), np.inf),
                           np.full((1, n), 1e300)])
    angles = np.concatenate([rng.uniform(-4, 4, (6, 2 * n)), np.full((1, 2 * n), np.nan),
                             np.zeros((1, 2 * n)), np.full((1, 2 * n), -np.inf),
                             np.full((1, 2 * n), 1e300)])
    e = estimate(robot, lengths=rows, angles=angles)
    assert set(e.status) <= {'ok', 'excluded', 'inconsistent', 'unobservable', 'unconverged'}
    assert e.status[6] == 'unobservable' and e.status[8] == 'unobservable'
    assert np.all(np.isnan(e.pose[~e.valid])) and np.all(np.isfinite(e.pose[e.valid]))
    assert np.all(np.isfinite(e.covariance[e.valid]))
    # garbage never passes as consistent
    assert not np.any(e.status[:6] == 'ok')


def test_nearest_rotation_is_the_procrustes_solution_numpy_finds():
    from cdpm_fk.core.kernels import spatial as ks
    rng = np.random.default_rng(16)
    for k in range(40):
        M = rng.normal(size=(3, 3)) + (3.0 * np.eye(3) if k % 2 else 0.0)
        U, _, Vt = np.linalg.svd(M)
        ref = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
        R = np.empty((3, 3))
        assert ks.nearest_rotation(M, R, np.empty((3, 3)))
        assert np.allclose(R, ref, atol=1e-10), (k, np.linalg.det(M))


def test_the_loop_closure_start_is_exact_on_noise_free_data(robot):
    from cdpm_fk.core.kernels import spatial as ks
    from cdpm_fk.core.spatial_estimators import _table, _workspace
    rng = np.random.default_rng(17)
    G, W = _table(robot, None, None), _workspace(robot)
    for pose in random_poses(robot, rng, 5):
        rho, ang = robot.inverse_kinematics(pose)
        for ml in (np.ones(8, bool), np.zeros(8, bool)):      # with lengths, angles only
            start = np.empty(7)
            found = ks.loop_closure_start(G, W, rho, ang, ml, np.ones(16, bool), np.zeros(7),
                                          False, start, ks._scratch(robot.n), 1e-10)
            if not ml.any() and 'frame' in str(robot.source):
                # the frame's symmetric layout leaves one direction of the angles-only
                # relaxation free (docs/spatial.md, sect. 4): no start, the fixed starts
                assert not found
                continue
            assert found
            assert np.allclose(start[:3], pose[:3], atol=1e-8)
            assert np.max(np.abs(rotation_error(start[3:], pose[3:]))) < 1e-8


def test_exclusion_decision_agrees_with_every_single_exclusion_solved_apart():
    """
    A rival explanation is judged against the final best, whichever order they came in.

    A 20-sigma bias on one length of the frame robot: often a second exclusion
    (another cable's length) also passes its test with the platform elsewhere,
    which must make the row ``inconsistent``, not ``excluded``.  Each single
    exclusion is solved here on its own (the group set to NaN, no fault
    exclusion) and the rule applied in Python: the best passing one is the
    exclusion unless another passing one fits within 9 in chi-square and lies
    beyond the 99.9 % ellipsoid of the best's information.
    """
    g = Geometry.from_yaml(ROOT / 'config/spatial_frame_8.yaml')
    rng = np.random.default_rng(20)
    poses = random_poses(g, rng, 40, tilt_deg=20.0)
    rho, ang = g.inverse_kinematics(poses)
    rho = rho + g.length_stddev * rng.standard_normal(rho.shape)
    ang = ang + g.angle_stddev * rng.standard_normal(ang.shape)
    rho[:, 2] += 20.0 * g.length_stddev[2]
    est = estimate(g, lengths=rho, angles=ang)
    same_pose = integrity.chi2_ppf(0.999, 6)
    agree = 0
    statuses = set()
    for r in range(len(poses)):
        trials = []
        for grp in range(2 * g.n):
            L, A = rho[r].copy(), ang[r].copy()
            if grp < g.n:
                L[grp] = np.nan
            else:
                A[2 * (grp - g.n):2 * (grp - g.n) + 2] = np.nan
            t = estimate(g, lengths=L, angles=A, fault_exclusion=False)
            if t.valid and t.chi2 <= integrity.chi2_threshold(t.dof, 1e-3):
                trials.append((float(t.chi2), grp, t))
        if not trials:
            expected = 'inconsistent'
        else:
            chi2_best, grp_best, best = min(trials, key=lambda x: x[0])
            info = np.linalg.inv(best.covariance)
            rival = False
            for chi2, grp, t in trials:
                d = np.concatenate([t.pose[:3] - best.pose[:3],
                                    rotation_error(t.pose[3:], best.pose[3:])])
                if chi2 <= chi2_best + 9.0 and d @ info @ d > same_pose:
                    rival = True
            expected = 'inconsistent' if rival else 'excluded'
        statuses.add(expected)
        agree += est.status[r] == expected
    assert statuses == {'excluded', 'inconsistent'}      # both cases occur in these rows
    assert agree >= 38, (agree, len(poses))               # the kernel's starts may differ


def test_single_lane_with_a_guess_equals_the_general_path(robot):
    """The lean single call (plain vectors, a guess as the nodes pass it) == a batch of one."""
    rng = np.random.default_rng(31)
    poses = random_poses(robot, rng, 20)
    rho, ang = robot.inverse_kinematics(poses)
    rho = rho + robot.length_stddev * rng.standard_normal(rho.shape)
    ang = ang + robot.angle_stddev * rng.standard_normal(ang.shape)
    rho[3, 1] += 0.5                                   # one row with a gross fault
    for k in range(len(poses)):
        guess = poses[k] + np.r_[0.01, -0.01, 0.0, 0.0, 0.0, 0.0, 0.0]
        one = estimate(robot, lengths=rho[k], angles=ang[k], initial_guess=guess,
                       guess_margin=9.0)
        ref = estimate(robot, lengths=rho[k:k + 1], angles=ang[k:k + 1],
                       initial_guess=guess[None], guess_margin=9.0)
        assert one.status == ref.status[0] and one.dof == ref.dof[0]
        assert np.array_equal(one.pose, ref.pose[0], equal_nan=True)
        assert np.array_equal(one.covariance, ref.covariance[0], equal_nan=True)
        for f in ('excluded_lengths', 'excluded_angles', 'used_lengths', 'used_angles'):
            assert np.array_equal(getattr(one, f), getattr(ref, f)[0]), f


def test_single_lane_input_forms_agree_and_compile_nothing_new(robot):
    """
    Any float vector form gives the batch's row, and none compiles the kernel anew.

    Plain float64 C-contiguous writeable vectors go to the lean lane's kernel as
    they are; float32, read-only and strided vectors and lists take the general
    path (another array type would compile a kernel specialisation in the middle
    of a 1 kHz node).  Each is bit for bit the batch of one of its float64 values.
    """
    from cdpm_fk.core.kernels import spatial as ks
    rng = np.random.default_rng(47)
    poses = random_poses(robot, rng, 3)
    rho, ang = noisy(robot, poses, rng)
    ang[2, 4] += 0.3                                   # one row with a gimbal fault
    for _ in range(2):                # the first call packs the constants (general path)
        estimate(robot, lengths=rho[0], angles=ang[0], initial_guess=poses[0])
        estimate(robot, lengths=rho[0], angles=ang[0])
    signatures = list(ks.fuse_parts.signatures)
    assert len(signatures) == 1
    for k in range(3):
        wide = np.zeros((robot.n, 2))
        wide[:, 0] = rho[k]
        ro = ang[k].copy()
        ro.setflags(write=False)
        forms = {'float64': (rho[k], ang[k], poses[k]), 'no guess': (rho[k], ang[k], None),
                 'float32': (rho[k].astype(np.float32), ang[k].astype(np.float32),
                             poses[k].astype(np.float32)),
                 'read-only': (rho[k], ro, poses[k]), 'strided': (wide[:, 0], ang[k], poses[k]),
                 'lists': (list(rho[k]), list(ang[k]), tuple(poses[k]))}
        for name, (lengths, angles, guess) in forms.items():
            one = estimate(robot, lengths=lengths, angles=angles, initial_guess=guess)
            as64 = [None if v is None else np.array(v, dtype=np.float64)[None]
                    for v in (lengths, angles, guess)]
            ref = estimate(robot, lengths=as64[0], angles=as64[1], initial_guess=as64[2])
            assert one.status == ref.status[0] and one.valid == ref.valid[0], name
            assert type(one.chi2) is float and type(one.dof) is int, name
            assert one.dof == ref.dof[0] and one.chi2 == ref.chi2[0], name
            for f in ('pose', 'covariance', 'excluded_lengths', 'excluded_angles',
                      'used_lengths', 'used_angles'):
                assert np.array_equal(getattr(one, f), getattr(ref, f)[0]), (name, f)
                assert getattr(one, f).shape == getattr(ref, f)[0].shape, (name, f)
    assert estimate(robot, lengths=rho[2], angles=ang[2]).status == 'excluded'
    assert list(ks.fuse_parts.signatures) == signatures
