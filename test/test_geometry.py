"""Geometry: validation (arrays and robot YAML), inverse kinematics, Jacobians, sensor mount."""

import dataclasses
from pathlib import Path
import re

import numpy as np
import pytest
import yaml

from cdpm_fk import default_geometry_file, Geometry, wrap_angle

CONFIG = Path(__file__).resolve().parent.parent / 'config'
G3 = Geometry.from_yaml(CONFIG / 'default_robot.yaml')
G4 = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')


def _robot():
    return {
        'frame_id': 'cdpm_base',
        'sensors': {'length_stddev': 0.015, 'angle_stddev': 0.02},
        'cables': [
            {'name': 'c1', 'anchor': [0.0, 2.0], 'attachment': [-0.2, 0.1]},
            {'name': 'c2', 'anchor': [2.0, 2.0], 'attachment': [0.2, 0.1]},
            {'name': 'c3', 'anchor': [2.0, 0.0], 'attachment': [0.2, -0.1]},
        ],
    }


def _set(path, value):
    """Return a mutator setting ``robot[path...] = value`` (value ``KeyError`` deletes)."""
    def mutate(robot):
        node = robot
        for key in path[:-1]:
            node = node[key]
        if value is KeyError:
            del node[path[-1]]
        else:
            node[path[-1]] = value
        return robot
    return mutate


def _cable(i, name):
    return re.escape(f"cables[{i}] ('{name}')")


# (id, mutation, regex the message must match after the file name)
YAML_CASES = [
    ('no_frame_id', _set(['frame_id'], KeyError), r"key 'frame_id': required key is missing"),
    ('no_sensors', _set(['sensors'], KeyError), r"key 'sensors': required key is missing"),
    ('no_cables', _set(['cables'], KeyError), r"key 'cables': required key is missing"),
    ('no_length_stddev', _set(['sensors', 'length_stddev'], KeyError),
     r"key 'sensors.length_stddev': required key is missing"),
    ('sensors_not_mapping', _set(['sensors'], [0.01, 0.02]), r"key 'sensors': expected a mapping"),
    ('stddev_string', _set(['sensors', 'angle_stddev'], 'abc'),
     r"key 'sensors.angle_stddev': must be a finite positive number, got 'abc'"),
    ('stddev_numeric_string', _set(['sensors', 'length_stddev'], '0.01'),
     r"key 'sensors.length_stddev': must be a finite positive number"),
    ('stddev_zero', _set(['sensors', 'length_stddev'], 0.0),
     r"key 'sensors.length_stddev': must be a finite positive number"),
    ('stddev_nan', _set(['sensors', 'angle_stddev'], float('nan')),
     r"key 'sensors.angle_stddev': must be a finite positive number, got nan"),
    ('cables_not_list', _set(['cables'], {'name': 'c1'}), r"key 'cables': expected a list"),
    ('two_cables', lambda r: {**r, 'cables': r['cables'][:2]},
     r"key 'cables': a planar CDPM needs at least 3 cables, got 2"),
    ('cable_not_mapping', _set(['cables', 1], 'c2'), re.escape('cables[1]: expected a mapping')),
    ('no_name', _set(['cables', 0, 'name'], KeyError),
     re.escape("cables[0]: key 'name': required key is missing")),
    ('no_anchor', _set(['cables', 1, 'anchor'], KeyError),
     _cable(1, 'c2') + r": key 'anchor': required key is missing"),
    ('no_attachment', _set(['cables', 2, 'attachment'], KeyError),
     _cable(2, 'c3') + r": key 'attachment': required key is missing"),
    ('name_not_string', _set(['cables', 1, 'name'], 7),
     re.escape("cables[1]: key 'name': must be a non-empty string, got 7")),
    ('name_empty', _set(['cables', 1, 'name'], ' '), re.escape("cables[1]: key 'name'")),
    ('duplicate_name', _set(['cables', 2, 'name'], 'c1'),
     _cable(2, 'c1') + r": key 'names': duplicate of cables\[0\]"),
    ('anchor_string', _set(['cables', 1, 'anchor'], 'abc'),
     _cable(1, 'c2') + r": key 'anchor': expected \[x, y\]"),
    ('anchor_three_values', _set(['cables', 1, 'anchor'], [1.0, 2.0, 3.0]),
     _cable(1, 'c2') + r": key 'anchor': expected \[x, y\]"),
    ('anchor_non_numeric', _set(['cables', 0, 'anchor'], ['a', 1.0]),
     _cable(0, 'c1') + r": key 'anchor': expected \[x, y\]"),
    ('anchor_bool', _set(['cables', 0, 'anchor'], [True, 1.0]),
     _cable(0, 'c1') + r": key 'anchor'"),
    ('anchor_nan', _set(['cables', 2, 'anchor'], [float('nan'), 0.0]),
     _cable(2, 'c3') + r": key 'anchor': expected \[x, y\], two finite numbers"),
    ('attachment_inf', _set(['cables', 2, 'attachment'], [0.1, float('inf')]),
     _cable(2, 'c3') + r": key 'attachment'"),
    ('attachment_mapping', _set(['cables', 0, 'attachment'], {'x': 0.1, 'y': 0.2}),
     _cable(0, 'c1') + r": key 'attachment'"),
    ('coincident_anchors', _set(['cables', 2, 'anchor'], [0.0, 2.0]),
     _cable(2, 'c3') + r": key 'anchor': coincides with the anchor of cables\[0\]"),
    ('cable_stddev_negative', _set(['cables', 1, 'length_stddev'], -0.01),
     _cable(1, 'c2') + r": key 'length_stddev': must be a finite positive number"),
    ('cable_angle_stddev_nan', _set(['cables', 0, 'angle_stddev'], float('nan')),
     _cable(0, 'c1') + r": key 'angle_stddev'"),
    ('angle_sign_half', _set(['cables', 1, 'angle_sign'], 0.5),
     _cable(1, 'c2') + r": key 'angle_sign': must be \+1 or -1"),
    ('angle_offset_string', _set(['cables', 2, 'angle_offset'], 'pi'),
     _cable(2, 'c3') + r": key 'angle_offset': must be a finite number"),
    ('length_joint_not_string', _set(['cables', 1, 'length_joint'], 3),
     _cable(1, 'c2') + r": key 'length_joint': must be a non-empty string"),
    ('frame_id_empty', _set(['frame_id'], ''), r"key 'frame_id': must be a non-empty string"),
    ('frame_id_number', _set(['frame_id'], 5), r"key 'frame_id': must be a non-empty string"),
    ('workspace_bad_keys', _set(['workspace'], {'x': [0, 1]}), r"key 'workspace': expected"),
    ('workspace_min_above_max', _set(['workspace'], {'x': [1, 0], 'y': [0, 1]}),
     r"key 'workspace': expected .* min < max"),
]


@pytest.mark.parametrize('mutate, pattern', [c[1:] for c in YAML_CASES],
                         ids=[c[0] for c in YAML_CASES])
def test_yaml_validation_names_file_cable_and_key(tmp_path, mutate, pattern):
    path = tmp_path / 'robot.yaml'
    path.write_text(yaml.safe_dump(mutate(_robot())))
    with pytest.raises(ValueError, match=re.escape(str(path)) + ': ' + pattern):
        Geometry.from_yaml(path)


@pytest.mark.parametrize('text, pattern', [
    ('', r'file is empty'),
    ('# only a comment\n', r'file is empty'),
    ('frame_id: [unclosed\n', r'not valid YAML at line \d+, column \d+'),
    ('a: b: c\n', r'not valid YAML'),
    ('- 1\n- 2\n', r'expected a mapping with keys frame_id, sensors, cables; got list'),
    ('just a string\n', r'expected a mapping .* got str'),
], ids=['empty', 'comment_only', 'unclosed', 'bad_mapping', 'list', 'scalar'])
def test_yaml_malformed_files(tmp_path, text, pattern):
    path = tmp_path / 'robot.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ': ' + pattern):
        Geometry.from_yaml(path)


def test_yaml_nan_written_as_yaml_literal(tmp_path):
    text = yaml.safe_dump(_robot()).replace('- 2.0\n  - 0.0', '- .nan\n  - 0.0', 1)
    assert '.nan' in text
    path = tmp_path / 'robot.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ': ' + _cable(2, 'c3')
                       + r": key 'anchor'"):
        Geometry.from_yaml(path)


def test_yaml_missing_file(tmp_path):
    path = tmp_path / 'nope.yaml'
    with pytest.raises(ValueError, match=re.escape(str(path)) + ': cannot read robot geometry'):
        Geometry.from_yaml(path)


def test_yaml_not_utf8(tmp_path):
    path = tmp_path / 'binary.yaml'
    path.write_bytes(b'frame_id: base\n\xff\xfe\x00garbage\n')
    with pytest.raises(ValueError, match=r'binary\.yaml: robot geometry file is not UTF-8 text'):
        Geometry.from_yaml(path)


def test_yaml_valid_file_round_trip(tmp_path):
    robot = _robot()
    robot['cables'][1].update(length_stddev=0.02, angle_sign=-1, angle_offset=0.5,
                              length_joint='reel_2')
    path = tmp_path / 'robot.yaml'
    path.write_text(yaml.safe_dump(robot))
    g = Geometry.from_yaml(path)
    assert g.n == 3 and g.names == ('c1', 'c2', 'c3')
    np.testing.assert_array_equal(g.anchors, [[0, 2], [2, 2], [2, 0]])
    np.testing.assert_array_equal(g.length_stddev, [0.015, 0.02, 0.015])
    np.testing.assert_array_equal(g.angle_sign, [1, -1, 1])
    assert g.length_joints == ('c1', 'reel_2', 'c3') and g.angle_joints == g.names


# ------------------------------------------------------------- array constructor
A3 = [[0.0, 2.0], [2.0, 2.0], [2.0, 0.0]]
P3 = [[-0.2, 0.1], [0.2, 0.1], [0.2, -0.1]]


@pytest.mark.parametrize('kwargs, pattern', [
    (dict(anchors=A3[:2], attachments=P3[:2]), r"key 'cables': a planar CDPM needs at least 3"),
    (dict(anchors=[[0, 0, 0]] * 3, attachments=P3), r"key 'anchors': expected shape \(n, 2\)"),
    (dict(anchors=A3, attachments=P3[:2]), r"key 'attachments': expected shape \(3, 2\)"),
    (dict(anchors=[[0, 2], [np.nan, 2], [2, 0]], attachments=P3),
     r"cables\[1\]: key 'anchors': values must be finite"),
    (dict(anchors=[['a', 'b']] * 3, attachments=P3), r"key 'anchors': expected an \(n, 2\)"),
    (dict(anchors=[[0, 2], [2, 2], [0, 2 + 1e-9]], attachments=P3),
     re.escape("cables[2] ('cable_3'): key 'anchor': coincides")),
    (dict(anchors=A3, attachments=P3, names=['a', 'b', 'a']),
     re.escape("cables[2] ('a'): key 'names': duplicate")),
    (dict(anchors=A3, attachments=P3, names='abc'), r"key 'names': expected 3 names"),
    (dict(anchors=A3, attachments=P3, length_stddev=[0.1, 0.1]),
     r"key 'length_stddev': expected a number or 3 numbers"),
    (dict(anchors=A3, attachments=P3, angle_stddev=[0.1, -0.1, 0.1]),
     re.escape("cables[1] ('cable_2'): key 'angle_stddev': must be a finite positive")),
    (dict(anchors=A3, attachments=P3, angle_sign=[1, 1, 0]),
     re.escape("cables[2] ('cable_3'): key 'angle_sign'")),
    (dict(anchors=A3, attachments=P3, workspace=((0, 1), (1, 1))), r"key 'workspace'"),
])
def test_array_constructor_validation(kwargs, pattern):
    with pytest.raises(ValueError, match=r'^geometry: ' + pattern):
        Geometry(**kwargs)


def test_geometry_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        G3.anchors = np.zeros((3, 2))
    with pytest.raises(ValueError, match='read-only'):
        G3.anchors[0, 0] = 1.0


def test_default_geometry_file_found_and_loads():
    path = default_geometry_file()
    assert path.is_file() and path.name == 'default_robot.yaml'
    g = Geometry.from_yaml(path)
    np.testing.assert_array_equal(g.anchors, G3.anchors)
    np.testing.assert_array_equal(g.attachments, G3.attachments)


# -------------------------------------------------------------------- kinematics
def _random_poses(rng, n):
    return np.column_stack([rng.uniform(0.5, 1.5, n), rng.uniform(0.4, 1.3, n),
                            rng.uniform(-np.pi, np.pi, n)])


@pytest.mark.parametrize('geometry', [G3, G4], ids=['3cables', '4cables'])
def test_inverse_kinematics_round_trip(geometry):
    """b_i + rho_i u(theta_i) rebuilds P_i = t + Q p'_i, and P_i - t is rigid."""
    poses = _random_poses(np.random.default_rng(0), 200)
    rho, theta = geometry.inverse_kinematics(poses)
    assert rho.shape == theta.shape == (200, geometry.n)
    assert np.all(theta > -np.pi) and np.all(theta <= np.pi)
    P = geometry.anchors + rho[..., None] * np.stack([np.cos(theta), np.sin(theta)], -1)
    np.testing.assert_allclose(P, geometry.platform_points(poses), atol=1e-12)
    # P_i rotated back by -phi about t recovers the attachments
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    d = P - poses[:, None, :2]
    back = np.stack([c[:, None] * d[..., 0] + s[:, None] * d[..., 1],
                     -s[:, None] * d[..., 0] + c[:, None] * d[..., 1]], -1)
    np.testing.assert_allclose(back, np.broadcast_to(geometry.attachments, back.shape),
                               atol=1e-12)
    # single pose == batch row
    r0, t0 = geometry.inverse_kinematics(poses[7])
    np.testing.assert_array_equal(r0, rho[7])
    np.testing.assert_array_equal(t0, theta[7])


def test_inverse_kinematics_known_values():
    g = Geometry(anchors=[[0, 0], [2, 0], [0, 2]], attachments=[[0, 0], [0, 0], [0, 0]])
    rho, theta = g.inverse_kinematics([1.0, 1.0, 0.3])
    np.testing.assert_allclose(rho, np.sqrt(2) * np.ones(3))
    np.testing.assert_allclose(theta, [np.pi / 4, 3 * np.pi / 4, -np.pi / 4])
    g = Geometry(anchors=[[0, 0], [2, 0], [0, 2]], attachments=[[1, 0], [1, 0], [1, 0]])
    rho, theta = g.inverse_kinematics([0.0, 0.0, np.pi / 2])   # P = (0, 1) for every cable
    np.testing.assert_allclose(rho, [1.0, np.sqrt(5), 1.0])
    np.testing.assert_allclose(theta, [np.pi / 2, np.arctan2(1, -2), -np.pi / 2])


@pytest.mark.parametrize('geometry', [G3, G4], ids=['3cables', '4cables'])
def test_measurement_jacobians_match_central_differences(geometry):
    poses = _random_poses(np.random.default_rng(1), 50)
    J_rho, J_theta = geometry.measurement_jacobians(poses)
    assert J_rho.shape == J_theta.shape == (50, geometry.n, 3)
    h = 1e-6
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = h
        rp, tp = geometry.inverse_kinematics(poses + dp)
        rm, tm = geometry.inverse_kinematics(poses - dp)
        np.testing.assert_allclose(J_rho[..., k], (rp - rm) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(J_theta[..., k], wrap_angle(tp - tm) / (2 * h), atol=1e-7)
    rho, theta, Jr, Jt = geometry.measurement_model(poses)
    r2, t2 = geometry.inverse_kinematics(poses)
    np.testing.assert_allclose(rho, r2, rtol=1e-14)
    np.testing.assert_allclose(wrap_angle(theta - t2), 0.0, atol=1e-14)
    np.testing.assert_array_equal(Jr, J_rho)
    np.testing.assert_array_equal(Jt, J_theta)


# ------------------------------------------------------------------ sensor mount
def test_arm_to_theta_inverse_and_formula():
    rng = np.random.default_rng(2)
    assert set(G4.angle_sign) == {-1.0, 1.0}              # exercises both signs
    arm = rng.uniform(-3 * np.pi, 3 * np.pi, (100, G4.n))
    theta = G4.arm_to_theta(arm)
    np.testing.assert_allclose(
        wrap_angle(theta - (G4.angle_sign * arm + G4.angle_offset)), 0.0, atol=1e-12)
    assert np.all(theta > -np.pi) and np.all(theta <= np.pi)
    np.testing.assert_allclose(wrap_angle(G4.theta_to_arm(theta) - arm), 0.0, atol=1e-12)
    t = rng.uniform(-np.pi, np.pi, (100, G4.n))
    np.testing.assert_allclose(wrap_angle(G4.arm_to_theta(G4.theta_to_arm(t)) - t), 0.0,
                               atol=1e-12)


def test_wrap_angle_interval():
    np.testing.assert_allclose(wrap_angle([np.pi, -np.pi, 3 * np.pi, 0.5, -7.0]),
                               [np.pi, np.pi, np.pi, 0.5, -7.0 + 2 * np.pi])
    assert isinstance(wrap_angle(1.0), float)


def test_subset_and_transformed():
    order = [2, 0, 3, 1]
    g = G4.subset(order)
    np.testing.assert_array_equal(g.anchors, G4.anchors[order])
    np.testing.assert_array_equal(g.angle_stddev, G4.angle_stddev[order])
    assert g.names == tuple(G4.names[i] for i in order)
    pose = np.array([1.4, 0.9, 0.7])
    np.testing.assert_array_equal(g.inverse_kinematics(pose)[0],
                                  G4.inverse_kinematics(pose)[0][order])
    rot, shift = 0.8, np.array([0.3, -1.1])
    R = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    gt = G4.transformed(rot, shift)
    moved = np.r_[R @ pose[:2] + shift, pose[2] + rot]
    rho, theta = G4.inverse_kinematics(pose)
    rho_t, theta_t = gt.inverse_kinematics(moved)
    np.testing.assert_allclose(rho_t, rho, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(theta_t - theta - rot), 0.0, atol=1e-12)
    # the arm readings do not change when the whole frame moves
    np.testing.assert_allclose(wrap_angle(gt.theta_to_arm(theta_t) - G4.theta_to_arm(theta)),
                               0.0, atol=1e-12)
