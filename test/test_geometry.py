"""Geometry: validation (arrays and robot YAML), inverse kinematics, Jacobians, sensor mount."""

import dataclasses
import functools
from pathlib import Path
import re
import time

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


def test_arm_to_theta_one_message_equals_the_batch_bit_for_bit():
    """The one-vector lane (Python floats) gives exactly the batch (numpy) values."""
    rng = np.random.default_rng(5)
    arm = (rng.uniform(-3 * np.pi, 3 * np.pi, (400, G4.n))
           * rng.choice([1e-3, 1.0, 1e3], (400, 1)))
    arm[::7, 1] = np.nan                                   # missing
    arm[1::11, 2] = np.pi                                  # on the interval's edges
    arm[2::11, 0] = -np.pi
    batch = G4.arm_to_theta(arm)
    for row, want in zip(arm, batch):
        got = G4.arm_to_theta(row)
        assert got.shape == (G4.n,) and got.dtype == np.float64
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        ok = ~np.isnan(want)
        assert np.array_equal(got[ok].view(np.int64), want[ok].view(np.int64))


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


# ------------------------------------------------ strict robot YAML (issue 13 items 7-9)
HEAD = 'frame_id: base\nsensors: {length_stddev: 0.01, angle_stddev: 0.02}\n'
CABLES = ('cables:\n'
          '  - {name: c1, anchor: [0, 2], attachment: [-0.2, 0.1]}\n'
          '  - {name: c2, anchor: [2, 2], attachment: [0.2, 0.1]}\n'
          '  - {name: c3, anchor: [2, 0], attachment: [0.2, -0.1]}\n')
GOOD = HEAD + CABLES
BLOCK = ('frame_id: base\nsensors:\n  length_stddev: 0.01\n  angle_stddev: 0.02\ncables:\n'
         '  - name: c1\n    anchor: [0, 2]\n    attachment: [-0.2, 0.1]\n'
         '  - name: c2\n    anchor: [2, 2]\n    attachment: [0.2, 0.1]\n'
         '  - name: c3\n    anchor: [2, 0]\n    attachment: [0.2, -0.1]\n')


def _alias_bomb(levels=9, under='cables'):
    """Return the billion-laughs file: ``levels`` of nine aliases each, under ``under``."""
    rows = ['l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]']
    rows += [f'l{k}: &l{k} [' + ', '.join([f'*l{k - 1}'] * 9) + ']' for k in range(1, levels)]
    return 'bomb:\n' + ''.join(f'  {r}\n' for r in rows) + f'{under}: *l{levels - 1}\n'


def _cable_line(i, name, extra=''):
    return f'  - {{name: {name}, anchor: [{0.001 * i}, 2.0], attachment: [0.1, 0.2]{extra}}}\n'


def _many_cables(n, last_extra=''):
    return HEAD + 'cables:\n' + ''.join(
        _cable_line(i, f'c{i}', last_extra if i == n - 1 else '') for i in range(n))


_C2 = re.escape("cables[1] ('c2')")
# (id, file text, regex the message (which starts with "<file>: ") must contain)
STRICT_CASES = [
    # duplicate keys (item 7)
    ('duplicate_top_key', GOOD + 'frame_id: other\n',
     r"key 'frame_id': duplicate key \(at 1:1 and 7:1, line:column\); each key may appear once"),
    ('duplicate_sensor_key', HEAD.replace('angle_stddev', 'length_stddev') + CABLES,
     r"key 'sensors.length_stddev': duplicate key"),
    ('duplicate_cable_key',
     GOOD.replace('[2, 2], attachment', '[2, 2], anchor: [3, 3], attachment'),
     _C2 + r": key 'anchor': duplicate key \(at 5:16 and 5:32, line:column\)"),
    ('duplicate_cable_key_block', BLOCK.replace('    anchor: [2, 2]\n',
                                                '    anchor: [2, 2]\n    anchor: [2, 3]\n'),
     _C2 + r": key 'anchor': duplicate key \(at 10:5 and 11:5"),
    ('duplicate_workspace_key', GOOD + 'workspace: {x: [0, 1], y: [0, 1], x: [0, 2]}\n',
     r"key 'workspace.x': duplicate key"),
    ('duplicate_name_key', GOOD.replace('{name: c3,', '{name: c3, name: c4,'),
     re.escape("cables[2] ('c3'): key 'name': duplicate key")),
    # unknown and misspelt keys (item 7)
    ('misspelt_cable_key', GOOD.replace('{name: c2,', '{name: c2, lenght_stddev: 0.02,'),
     _C2 + r": key 'lenght_stddev': unknown key; did you mean 'length_stddev'\?$"),
    ('misspelt_attachment', GOOD.replace('[2, 2], attachment', '[2, 2], atachment'),
     _C2 + r": key 'atachment': unknown key; did you mean 'attachment'\?$"),
    ('misspelt_top_key', GOOD.replace('sensors:', 'sensor:'),
     r"key 'sensor': unknown key; did you mean 'sensors'\?$"),
    ('misspelt_sensor_key', GOOD.replace('angle_stddev', 'angel_stddev'),
     r"key 'sensors.angel_stddev': unknown key; did you mean 'sensors.angle_stddev'\?$"),
    ('misspelt_workspace_key', GOOD + 'workspace: {x: [0, 1], yy: [0, 1]}\n',
     r"key 'workspace.yy': unknown key; did you mean 'workspace.y'\?$"),
    ('unknown_cable_key', GOOD.replace('{name: c2,', '{name: c2, colour: red,'),
     _C2 + r": key 'colour': unknown key; valid keys: name, anchor, attachment, length_joint"),
    ('unknown_top_key', GOOD + 'robot_name: r2\n',
     r"key 'robot_name': unknown key; valid keys: frame_id, sensors, workspace, cables$"),
    ('numeric_key', GOOD + '7: 3\n', r"key 7: unknown key; valid keys"),
    ('sequence_key', GOOD + '? [1, 2]\n: 3\n', r'a key must be a plain name, got a sequence'),
    ('merge_key', GOOD.replace('{name: c2,', '{<<: {angle_sign: -1}, name: c2,'),
     _C2 + r": key '<<': merge keys are not allowed in a robot file"),
    # aliases, anchors, size, depth, big numbers (item 8)
    ('alias_bomb_under_cables', HEAD + _alias_bomb(),
     r'not valid YAML at line 4, column 7: YAML anchors \(&l0\) and aliases are not allowed'),
    ('alias_bomb_as_name', HEAD + _alias_bomb(under='x') + CABLES.replace('c1', '*l8'),
     r'YAML anchors \(&l0\) and aliases are not allowed'),
    ('alias_only', GOOD.replace('{name: c1,', '{name: *c1,'),
     r'not valid YAML at line 4, column 12: YAML aliases \(\*c1\) and anchors are not allowed'),
    ('anchor_only', GOOD.replace('[0, 2]', '&a [0, 2]'), r'YAML anchors \(&a\) and aliases'),
    ('int_400_digits', GOOD.replace('[0, 2]', '[' + '7' * 400 + ', 2]'),
     r'not valid YAML at line 4, column 25: integer of 400 digits is out of range \(at most 30\)'),
    ('int_5000_digits', GOOD.replace('0.01', '1' * 5000), r'integer of 5000 digits is out of'),
    ('int_beyond_float', GOOD.replace('[0, 2]', '[' + '9' * 25 + '0' * 300 + '.0, 2]'),
     re.escape("cables[0] ('c1')") + r": key 'anchor': expected \[x, y\], two finite"),
    ('flow_nesting_5000', GOOD + 'workspace: ' + '[' * 5000 + ']' * 5000 + '\n',
     r'not valid YAML at line 7, column \d+: (exceeded maximum nesting depth|nested deeper)'),
    ('flow_mapping_nesting_500', GOOD + 'workspace: ' + '{a: ' * 500 + '1' + '}' * 500 + '\n',
     r'not valid YAML at line 7, column \d+: nested deeper than 16 levels'),
    ('block_nesting_5000', GOOD + 'workspace:\n' + '- ' * 5000 + '1\n',
     r'not valid YAML at line 8, column 31: nested deeper than 16 levels'),
    ('block_mapping_nesting_40', GOOD + 'workspace:\n' + ''.join(
        ' ' * (2 * k) + f'k{k}:\n' for k in range(1, 40)) + ' ' * 80 + 'v: 1\n',
     r'not valid YAML at line \d+, column \d+: nested deeper than 16 levels'),
    ('file_too_large', GOOD + '#' * (130 * 1024) + '\n',
     r'robot geometry file is larger than 128 KiB; refused unread$'),
    ('huge_string_value', GOOD.replace('{name: c1,', '{name: c1, angle_joint: ' + 'j' * 100000
                                       + ', angle_offset: x,'),
     re.escape("cables[0] ('c1'): key 'angle_offset': must be a finite number, got 'x'")),
    ('huge_name_in_message', GOOD.replace('{name: c2,', '{name: ' + 'n' * 100000 + ', x: 1,'),
     r"cables\[1\] \('n+\.\.\.n+'\): key 'x': unknown key"),
    ('python_tag', GOOD.replace('[0, 2]', '!!python/object/apply:os.system [ls]'),
     r'not valid YAML at line 4, column 24: could not determine a constructor'),
    ('float_exponent_string_elsewhere', GOOD.replace('0.01', '1e-2x'),
     r"key 'sensors.length_stddev': must be a finite positive number, got '1e-2x'"),
    # duplicate anchors among many cables, late in a large file (item 9)
    ('coincident_anchor_1900_cables', _many_cables(1900).replace('[1.0, 2.0]', '[0.5, 2.0]'),
     re.escape("cables[1000] ('c1000'): key 'anchor': coincides with the anchor of "
               "cables[500] ('c500')")),
    ('misspelt_key_last_of_1900', _many_cables(1900, ', angle_sigh: -1'),
     re.escape("cables[1899] ('c1899'): key 'angle_sigh': unknown key; did you mean "
               "'angle_sign'?")),
]


#: A refused file may cost at most this many loads of config/four_cable_robot.yaml
#: measured in the same run (the 1900-cable cases cost ~700-1700 on this 2-core VM;
#: an alias bomb or a quadratic check on them would cost far more).
MAX_COST_IN_REFERENCE_LOADS = 2500


@functools.lru_cache(maxsize=None)
def _reference_load_s():
    """Seconds to load a 4-cable robot file on this machine now (min of 5, warmed up)."""
    path = CONFIG / 'four_cable_robot.yaml'
    Geometry.from_yaml(path)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        Geometry.from_yaml(path)
        times.append(time.perf_counter() - t0)
    return min(times)


@pytest.mark.parametrize('text, pattern', [c[1:] for c in STRICT_CASES],
                         ids=[c[0] for c in STRICT_CASES])
def test_strict_yaml_one_short_line_without_a_blow_up(tmp_path, text, pattern):
    path = tmp_path / 'robot.yaml'
    path.write_text(text)
    t0 = time.perf_counter()
    with pytest.raises(ValueError) as info:
        Geometry.from_yaml(path)
    elapsed = time.perf_counter() - t0
    message = str(info.value)
    assert message.startswith(f'{path}: ') and re.search(pattern, message), message
    assert '\n' not in message and len(message) <= 300, message
    limit = MAX_COST_IN_REFERENCE_LOADS * _reference_load_s()
    assert elapsed < limit, f'{elapsed:.3f} s > {limit:.3f} s'


@pytest.mark.parametrize('case', ['alias_bomb_under_cables', 'flow_nesting_5000',
                                  'flow_mapping_nesting_500', 'int_400_digits',
                                  'duplicate_cable_key', 'sequence_key', 'merge_key'])
def test_strict_yaml_without_libyaml(case):
    """The pure-Python parser (PyYAML without libyaml) refuses the same files, as fast."""
    from cdpm_fk.core.geometry import _load_yaml
    text = dict((c[0], c[1]) for c in STRICT_CASES)[case]
    t0 = time.perf_counter()
    with pytest.raises(ValueError) as info:
        _load_yaml(text, 'robot.yaml', fast=False)
    elapsed = time.perf_counter() - t0
    message = str(info.value)
    assert message.startswith('robot.yaml: ') and '\n' not in message and len(message) <= 300
    assert elapsed < MAX_COST_IN_REFERENCE_LOADS * _reference_load_s(), f'{elapsed:.3f} s'


@pytest.mark.parametrize('fast', [True, False], ids=['libyaml', 'python'])
@pytest.mark.parametrize('config', ['default_robot.yaml', 'four_cable_robot.yaml'])
def test_strict_loader_reads_the_configs_as_pyyaml_does(config, fast):
    from cdpm_fk.core.geometry import _load_yaml
    text = (CONFIG / config).read_text()
    assert _load_yaml(text, config, fast=fast) == yaml.safe_load(text)
    g = Geometry.from_yaml(CONFIG / config)
    ref = Geometry.from_dict(yaml.safe_load(text))
    for key in ('anchors', 'attachments', 'length_stddev', 'angle_stddev', 'angle_offset',
                'angle_sign'):
        np.testing.assert_array_equal(getattr(g, key), getattr(ref, key))
    assert (g.names, g.length_joints, g.angle_joints, g.frame_id, g.workspace) \
        == (ref.names, ref.length_joints, ref.angle_joints, ref.frame_id, ref.workspace)


@pytest.mark.parametrize('text, expect', [
    ('1e-2', 0.01), ('1E-2', 0.01), ('+2e-2', 0.02), ('1.5e-2', 0.015), ('1.0e5', 1e5),
    ('.5e-1', 0.05), ('0.01', 0.01), ('!!float 1e-2', 0.01)])
def test_yaml_12_exponent_floats_are_numbers(tmp_path, text, expect):
    """Read ``1e-2`` as a float, where PyYAML's YAML 1.1 resolver reads a string."""
    path = tmp_path / 'robot.yaml'
    path.write_text(GOOD.replace('length_stddev: 0.01', f'length_stddev: {text}'))
    np.testing.assert_array_equal(Geometry.from_yaml(path).length_stddev, expect)
    assert Geometry.from_yaml(path).length_stddev.dtype == float


def test_block_and_flow_styles_and_every_optional_key_load(tmp_path):
    path = tmp_path / 'robot.yaml'
    path.write_text(BLOCK + 'workspace: {x: [0.5, 1.5], y: [0.4, 1.3]}\n')
    g = Geometry.from_yaml(path)
    assert g.names == ('c1', 'c2', 'c3') and g.workspace == ((0.5, 1.5), (0.4, 1.3))
    path.write_text(GOOD.replace('{name: c2,', '{name: c2, length_joint: r2, angle_joint: a2, '
                                 'angle_offset: 3.14, angle_sign: -1, length_stddev: 2e-2, '
                                 'angle_stddev: 1e-1,'))
    g = Geometry.from_yaml(path)
    assert g.length_joints[1] == 'r2' and g.angle_joints[1] == 'a2'
    np.testing.assert_array_equal(g.length_stddev, [0.01, 0.02, 0.01])
    np.testing.assert_array_equal(g.angle_stddev, [0.02, 0.1, 0.02])


def test_from_dict_refuses_unknown_keys_and_oversized_numbers():
    robot = _robot()
    robot['cables'][2]['angle_ofset'] = 0.1
    with pytest.raises(ValueError, match=re.escape("geometry: cables[2] ('c3'): key "
                                                   "'angle_ofset': unknown key; did you mean "
                                                   "'angle_offset'?")):
        Geometry.from_dict(robot)
    robot = _robot()
    robot['sensors']['length_stddev'] = 10 ** 400            # OverflowError before
    with pytest.raises(ValueError, match=r"key 'sensors.length_stddev': must be a finite "
                                         r"positive number, got 1000.*0000$"):
        Geometry.from_dict(robot)
    with pytest.raises(ValueError, match=r"key 'anchors': expected an \(n, 2\) array"):
        Geometry(anchors=[[10 ** 400, 0], [1, 0], [0, 1]], attachments=P3)


def _build_s(anchors, *, expect=None):
    """Seconds to build a Geometry on ``anchors`` (min of 3); ``expect``: the error."""
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        if expect is None:
            Geometry(anchors=anchors, attachments=np.zeros_like(anchors))
        else:
            with pytest.raises(ValueError, match=expect):
                Geometry(anchors=anchors, attachments=np.zeros_like(anchors))
        times.append(time.perf_counter() - t0)
    return min(times)


def test_duplicate_anchor_check_scales_like_n_log_n():
    # 10x the cables: ~10-15x the time for the sort-based check, 100x for all pairs;
    # a ratio measured in one run, so a loaded machine changes nothing
    def layouts(n):
        circle = np.column_stack([np.cos(np.arange(n)), np.sin(np.arange(n))]) * 3.0
        line = np.column_stack([np.zeros(n), np.arange(n) * 1e-3])  # all on one vertical
        near = line.copy()
        near[n * 3 // 4] = near[n // 3] + [3e-7, -4e-7]
        return circle, line, near
    small, big = layouts(300), layouts(3000)
    for k in range(2):
        ratio = _build_s(big[k]) / _build_s(small[k])
        assert ratio < 40.0, (k, ratio)
    expect = re.escape("geometry: cables[2250] ('cable_2251'): key 'anchor': coincides with "
                       "the anchor of cables[1000] ('cable_1001')")
    ratio = _build_s(big[2], expect=expect) / _build_s(small[2], expect='coincides')
    assert ratio < 40.0, ratio
