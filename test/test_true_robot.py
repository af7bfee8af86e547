"""A simulated robot unlike the estimator's file: seeded parameter errors, bias, NEES."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cdpm_fk import estimate, Geometry
from cdpm_fk.ros.accuracy_monitor import AccuracyStats
from cdpm_fk.sim.simulation import (parse_trajectory, perturbed_geometry, SensorModel,
                                    SensorSimulator)

CONFIG = Path(__file__).resolve().parent.parent / 'config'
G4 = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')
GP = Geometry.from_yaml(CONFIG / 'four_cable_pulleys.yaml')
SIZES = dict(anchor_m=0.005, attachment_m=0.003, length_offset_m=0.01, length_scale=1e-3,
             angle_offset_rad=np.deg2rad(1.0), pulley_radius_m=0.003)
#: an uncalibrated robot: anchors to millimetres, relative encoders (offsets of centimetres),
#: drums 0.5 % off, arms mounted a few degrees off
UNCALIBRATED = dict(anchor_m=0.005, attachment_m=0.003, length_offset_m=0.05,
                    length_scale=5e-3, angle_offset_rad=np.deg2rad(3.0), pulley_radius_m=0.005)


def test_perturbed_geometry_is_pure_and_sized():
    a = perturbed_geometry(GP, seed=4, **SIZES)
    b = perturbed_geometry(GP, seed=4, **SIZES)
    c = perturbed_geometry(GP, seed=5, **SIZES)
    np.testing.assert_array_equal(a.anchors, b.anchors)
    np.testing.assert_array_equal(a.length_scale, b.length_scale)
    assert not np.array_equal(a.anchors, c.anchors)
    same = perturbed_geometry(GP, seed=4)                      # zero sizes: the robot itself
    for f in ('anchors', 'attachments', 'length_offset', 'length_scale', 'angle_offset',
              'pulley_radius'):
        np.testing.assert_array_equal(getattr(same, f), getattr(GP, f))
    # the errors have the sizes asked for (200 robots x 4 cables)
    errs = {k: [] for k in SIZES}
    for seed in range(200):
        p = perturbed_geometry(GP, seed=seed, **SIZES)
        errs['anchor_m'].append(p.anchors - GP.anchors)
        errs['attachment_m'].append(p.attachments - GP.attachments)
        errs['length_offset_m'].append(p.length_offset - GP.length_offset)
        errs['length_scale'].append(p.length_scale - GP.length_scale)
        errs['angle_offset_rad'].append(np.angle(np.exp(1j * (p.angle_offset - GP.angle_offset))))
        errs['pulley_radius_m'].append(p.pulley_radius - GP.pulley_radius)
    for k, v in errs.items():
        sd = np.std(np.concatenate([np.ravel(x) for x in v]))
        assert sd == pytest.approx(SIZES[k], rel=0.1), k        # >= 800 draws: sd ~3 %
    # a point anchor stays a point
    q = perturbed_geometry(G4, seed=1, **SIZES)
    np.testing.assert_array_equal(q.pulley_radius, 0.0)
    with pytest.raises(ValueError, match='anchor_m: must be >= 0'):
        perturbed_geometry(G4, seed=1, anchor_m=-1.0)
    with pytest.raises(ValueError, match='seed: expected an integer'):
        perturbed_geometry(G4, seed=1.5)


def _run(nominal, true, seed, n=400):
    traj = parse_trajectory('lissajous', nominal)
    sim = SensorSimulator(nominal, trajectory=traj, seed=seed, true_geometry=true,
                          sensor_model=SensorModel.from_geometry(nominal))
    out = sim.run(np.arange(n) * 0.05)
    est = estimate(nominal, out['lengths'], out['angles'], fault_exclusion=False)
    stats = AccuracyStats()
    stats.add(est.pose, out['pose'], est.covariance)
    err = est.pose - out['pose']
    return stats, err, out


def test_sim_of_the_nominal_robot_is_consistent():
    stats, err, out = _run(GP, None, 1)
    np.testing.assert_array_equal(out['true_lengths'], GP.inverse_kinematics(out['pose'])[0])
    nees = stats._nees_sum / stats._nees_n
    assert 2.5 < nees < 3.5                 # 400 samples: sd of the mean ~0.12 (correlated a bit)


def test_an_uncalibrated_robot_shows_bias_and_nees_far_above_3():
    true = perturbed_geometry(GP, seed=11, **UNCALIBRATED)
    stats, err, out = _run(GP, true, 1)
    # the ground truth is the true pose; the readings are the true robot's
    np.testing.assert_array_equal(out['true_lengths'], true.inverse_kinematics(out['pose'])[0])
    rl = true.reported_lengths(out['true_lengths'])
    assert np.max(np.abs(out['lengths'] - rl)) < 6 * np.max(GP.length_stddev)
    nees = stats._nees_sum / stats._nees_n
    assert nees > 30.0
    # bias: the mean error is many of its own standard errors away from zero
    mean, sem = err.mean(axis=0), err.std(axis=0) / np.sqrt(len(err))
    assert np.max(np.abs(mean) / sem) > 10.0
    # and the estimator on the true robot's file is consistent again
    s2, _, _ = _run(true, None, 1)
    assert 2.5 < s2._nees_sum / s2._nees_n < 3.5


def test_true_geometry_must_have_the_same_cables():
    with pytest.raises(ValueError, match='true_geometry: 3 cables'):
        SensorSimulator(G4, true_geometry=G4.subset([0, 1, 2]))


def test_angle_readings_go_through_the_true_mount():
    true = dataclasses.replace(G4, angle_offset=G4.angle_offset + 0.1)
    sim = SensorSimulator(G4, true_geometry=true, seed=0,
                          sensor_model=SensorModel.from_geometry(G4, length_stddev_m=0.0,
                                                                 angle_stddev_rad=0.0))
    s = sim.sample(0.0)
    np.testing.assert_allclose(np.angle(np.exp(1j * (s.angles - s.true_angles))), -0.1,
                               atol=1e-12)
    np.testing.assert_allclose(s.arm_angles, true.theta_to_arm(s.true_angles), atol=1e-12)
