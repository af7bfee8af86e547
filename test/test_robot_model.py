"""Robot model in the YAML and the Geometry: pulleys, reel offset and scale, uncertainties."""

import dataclasses
import math
from pathlib import Path
import re

import numpy as np
import pytest
import yaml

from cdpm_fk import Geometry
from cdpm_fk.core.kernels import cable_model as cm

CONFIG = Path(__file__).resolve().parent.parent / 'config'
G4 = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')
GP = Geometry.from_yaml(CONFIG / 'four_cable_pulleys.yaml')


def _robot(**cable_extra):
    cables = [
        {'name': 'c1', 'anchor': [0.0, 2.0], 'attachment': [-0.2, 0.1]},
        {'name': 'c2', 'anchor': [2.0, 2.0], 'attachment': [0.2, 0.1]},
        {'name': 'c3', 'anchor': [2.0, 0.0], 'attachment': [0.2, -0.1]},
    ]
    cables[1].update(cable_extra)
    return {'frame_id': 'cdpm_base', 'sensors': {'length_stddev': 0.015, 'angle_stddev': 0.02},
            'workspace': {'x': [0.6, 1.4], 'y': [0.6, 1.4]}, 'cables': cables}


PULLEY = {'radius': 0.03, 'side': -1, 'entry_angle': 1.5708}
BAD = [
    ({'pulley': {'radius': 0.03, 'side': 1}},
     r"key 'pulley.entry_angle': required key is missing"),
    ({'pulley': dict(PULLEY, radius=0.0)}, r"key 'pulley.radius': must be a finite positive"),
    ({'pulley': dict(PULLEY, radius=-0.01)}, r"key 'pulley.radius': must be a finite positive"),
    ({'pulley': dict(PULLEY, side=0)}, r"key 'pulley.side': must be \+1 or -1"),
    ({'pulley': dict(PULLEY, side=2)}, r"key 'pulley.side': must be \+1 or -1"),
    ({'pulley': dict(PULLEY, entry_angle='up')}, r"key 'pulley.entry_angle': must be a finite"),
    ({'pulley': dict(PULLEY, radus=0.1)}, r"key 'pulley.radus': unknown key; did you mean "
                                          r"'pulley.radius'"),
    ({'pulley': 0.03}, r"key 'pulley': expected a mapping"),
    ({'pulley': dict(PULLEY, radius=0.7)}, r"key 'pulley.radius': a platform point of the "
                                           r"workspace can reach into the pulley"),
    ({'length_scale': 0.0}, r"key 'length_scale': must be a finite positive number"),
    ({'length_offset': float('nan')}, r"key 'length_offset': must be a finite number"),
    ({'uncertainty': {'anchor': -1.0}}, r"key 'uncertainty.anchor': must be >= 0"),
    ({'uncertainty': {'anchors': 0.001}}, r"key 'uncertainty.anchors': unknown key; did you "
                                          r"mean 'uncertainty.anchor'"),
    ({'uncertainty': [0.001]}, r"key 'uncertainty': expected a mapping"),
]


@pytest.mark.parametrize('extra, pattern', BAD, ids=[str(i) for i in range(len(BAD))])
def test_model_keys_are_validated_naming_file_cable_and_key(tmp_path, extra, pattern):
    path = tmp_path / 'robot.yaml'
    path.write_text(yaml.safe_dump(_robot(**extra)))
    with pytest.raises(ValueError) as e:
        Geometry.from_yaml(path)
    msg = str(e.value)
    assert msg.startswith(str(path)), msg
    assert re.search(re.escape("cables[1] ('c2')") + '.*' + pattern, msg), msg


def test_defaults_are_the_point_anchor_model():
    g = Geometry.from_dict(_robot())
    assert not g.has_pulleys
    np.testing.assert_array_equal(g.pulley_radius, 0.0)
    np.testing.assert_array_equal(g.length_offset, 0.0)
    np.testing.assert_array_equal(g.length_scale, 1.0)
    assert set(g.parameter_stddev) == {'anchor', 'attachment', 'pulley_radius',
                                       'length_offset', 'length_scale', 'angle_offset'}
    for v in g.parameter_stddev.values():
        np.testing.assert_array_equal(v, 0.0)
    pose = np.array([1.0, 1.1, 0.2])
    rho, theta = g.inverse_kinematics(pose)
    d = g.platform_points(pose) - g.anchors
    np.testing.assert_allclose(rho, np.hypot(d[:, 0], d[:, 1]), rtol=1e-15)
    np.testing.assert_allclose(theta, np.arctan2(d[:, 1], d[:, 0]), rtol=1e-15)
    np.testing.assert_array_equal(g.reported_lengths(rho), rho)


def test_fields_are_read_only_and_replace_revalidates():
    g = GP
    with pytest.raises(ValueError):
        g.pulley_radius[0] = 1.0
    with pytest.raises(TypeError):
        g.parameter_stddev['anchor'] = np.zeros(4)
    with pytest.raises(ValueError):
        g.parameter_stddev['anchor'][0] = 1.0
    with pytest.raises(ValueError, match=r"cables\[2\].*key 'pulley.side': must be \+1 or -1"):
        dataclasses.replace(g, pulley_side=[1, 1, 0.5, 1])
    with pytest.raises(ValueError, match=r"key 'length_scale'"):
        dataclasses.replace(g, length_scale=-1.0)
    h = dataclasses.replace(g, length_offset=[0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(h.length_offset, [0.1, 0.2, 0.3, 0.4])


def _same(a, b):
    for f in dataclasses.fields(Geometry):
        if f.name == 'source':
            continue
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if f.name == 'parameter_stddev':
            assert set(va) == set(vb)
            for k in va:
                np.testing.assert_array_equal(va[k], vb[k])
        elif isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb)
        else:
            assert va == vb, f.name


@pytest.mark.parametrize('g', [G4, GP], ids=['four_cable', 'four_cable_pulleys'])
def test_to_dict_round_trips_exactly_through_safe_dump(tmp_path, g):
    rng = np.random.default_rng(7)
    h = dataclasses.replace(g, length_offset=rng.normal(0, 0.1, g.n),
                            length_scale=1 + rng.normal(0, 1e-3, g.n),
                            parameter_stddev={'anchor': rng.uniform(0, 1e-3, g.n),
                                              'length_scale': 1e-4})
    d = h.to_dict()
    path = tmp_path / 'calibrated.yaml'
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    _same(Geometry.from_yaml(path), h)
    _same(Geometry.from_dict(d), h)
    assert yaml.safe_load(path.read_text()) == d


def test_pulley_robot_kinematics_through_the_kernel():
    g = GP
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(0.8, 2.2, 20), rng.uniform(0.6, 1.4, 20),
                             rng.uniform(-0.4, 0.4, 20)])
    rho, theta, J_rho, J_theta = g.measurement_model(poses)
    out = np.empty(cm.OUT_SIZE)
    for k, pose in enumerate(poses):
        for i in range(g.n):
            cm.cable_predict(*g.anchors[i], *g.attachments[i], g.pulley_radius[i],
                             g.pulley_side[i], g.pulley_entry_angle[i], *pose, out)
            assert rho[k, i] == out[cm.O_L] and theta[k, i] == out[cm.O_TH]
    # the Jacobians against central differences of the geometry's own lengths and angles
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        rp, tp = g.inverse_kinematics(poses + e)
        rm, tm = g.inverse_kinematics(poses - e)
        np.testing.assert_allclose(J_rho[..., j], (rp - rm) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(J_theta[..., j],
                                   np.remainder(tp - tm + np.pi, 2 * np.pi) / (2 * h)
                                   - np.pi / (2 * h), atol=1e-6)
    # a pulley changes what is measured: not the point-anchor model
    point = dataclasses.replace(g, pulley_radius=0.0)
    assert np.all(np.abs(point.inverse_kinematics(poses)[0] - rho) > 1e-3)


def test_reported_lengths_and_back():
    g = dataclasses.replace(G4, length_offset=[0.5, -0.2, 0.0, 1.0],
                            length_scale=[1.01, 0.99, 1.0, 1.002])
    length = np.array([1.0, 2.0, 3.0, 4.0])
    r = g.reported_lengths(length)
    np.testing.assert_allclose(r, [1.01 + 0.5, 1.98 - 0.2, 3.0, 4.008 + 1.0])
    np.testing.assert_allclose(g.geometric_lengths(r), length, rtol=1e-15)


def test_subset_and_transformed_carry_the_model():
    g = GP
    order = [2, 0, 3, 1]
    s = g.subset(order)
    np.testing.assert_array_equal(s.pulley_radius, g.pulley_radius[order])
    np.testing.assert_array_equal(s.pulley_side, g.pulley_side[order])
    np.testing.assert_array_equal(s.parameter_stddev['anchor'],
                                  g.parameter_stddev['anchor'][order])
    pose = np.array([1.4, 0.9, 0.3])
    alpha, shift = 0.7, np.array([0.3, -1.0])
    t = g.transformed(alpha, shift)
    c, sn = math.cos(alpha), math.sin(alpha)
    moved = np.array([*(np.array([[c, -sn], [sn, c]]) @ pose[:2] + shift), pose[2] + alpha])
    r0, t0 = g.inverse_kinematics(pose)
    r1, t1 = t.inverse_kinematics(moved)
    np.testing.assert_allclose(r1, r0, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (t1 - t0 - alpha))), 0.0, atol=1e-12)
