"""Tests of the simulated sensors (cdpm_fk.sim.simulation): pure numpy, no ROS."""

import math
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from cdpm_fk.core.geometry import Geometry, wrap_angle
from cdpm_fk.sim.simulation import (CircleTrajectory, default_trajectory, Fault, parse_fault,
                                    parse_faults, parse_trajectory, SensorModel, SensorSimulator,
                                    StaticTrajectory, WaypointTrajectory)

CONFIG = Path(__file__).resolve().parent.parent / 'config'
ROBOTS = ['default_robot.yaml', 'four_cable_robot.yaml']
RATE_HZ = 200.0
N_SAMPLES = 4000


@pytest.fixture(scope='module', params=ROBOTS)
def geometry(request):
    return Geometry.from_yaml(CONFIG / request.param)


@pytest.fixture(scope='module')
def g3():
    return Geometry.from_yaml(CONFIG / 'default_robot.yaml')


def _times(n=N_SAMPLES):
    return np.arange(n) / RATE_HZ


# ---------------------------------------------------------------- sensor model
def test_readings_are_ik_of_truth_plus_noise_with_yaml_stddev(geometry):
    sim = SensorSimulator(geometry, seed=7)
    r = sim.run(_times())
    rho, theta = geometry.inverse_kinematics(r['pose'])
    np.testing.assert_allclose(r['true_lengths'], rho)
    np.testing.assert_allclose(r['true_angles'], theta)
    e_rho = r['lengths'] - rho
    e_theta = wrap_angle(geometry.arm_to_theta(r['arm_angles']) - theta)
    np.testing.assert_allclose(wrap_angle(r['angles'] - theta), e_theta, atol=1e-12)
    for e, s in ((e_rho, geometry.length_stddev), (e_theta, geometry.angle_stddev)):
        # mean within 4 standard errors, std within 5 % (its standard error is ~1.1 %)
        assert np.all(np.abs(e.mean(axis=0)) < 4.0 * s / math.sqrt(N_SAMPLES))
        np.testing.assert_allclose(e.std(axis=0, ddof=1), s, rtol=0.05)
    # noise independent across cables and between the topics
    c = np.corrcoef(np.hstack([e_rho, e_theta]).T)
    assert np.max(np.abs(c - np.eye(c.shape[0]))) < 0.08


def test_arm_angles_go_through_the_sensor_mount():
    g = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')
    sim = SensorSimulator(g, seed=1, sensor_model=SensorModel.from_geometry(
        g, length_stddev_m=0.0, angle_stddev_rad=0.0))
    s = sim.sample(1.0)
    _, theta = g.inverse_kinematics(s.pose)
    np.testing.assert_allclose(s.arm_angles, g.theta_to_arm(theta), atol=1e-12)
    # cable_2 is mounted with sign -1 and offset pi: its arm angle is not theta
    assert abs(wrap_angle(s.arm_angles[1] - theta[1])) > 0.1


def test_noise_free_readings_equal_inverse_kinematics(g3):
    model = SensorModel.from_geometry(g3, length_stddev_m=0.0, angle_stddev_rad=0.0)
    r = SensorSimulator(g3, sensor_model=model).run(_times(200))
    rho, theta = g3.inverse_kinematics(r['pose'])
    np.testing.assert_allclose(r['lengths'], rho, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(r['angles'] - theta), 0.0, atol=1e-12)


def test_stddev_overrides_and_yaml_fallback(g3):
    m = SensorModel.from_geometry(g3, length_stddev_m=0.002, angle_stddev_rad=-1.0)
    np.testing.assert_array_equal(m.length_stddev_m, [0.002] * 3)
    np.testing.assert_array_equal(m.angle_stddev_rad, g3.angle_stddev)
    with pytest.raises(ValueError, match='length_quantum_m'):
        SensorModel.from_geometry(g3, length_quantum_m=-0.001)
    with pytest.raises(ValueError, match='angle_stddev_rad'):
        SensorModel.from_geometry(g3, angle_stddev_rad='abc')


def test_same_seed_same_readings_other_seed_other_readings(g3):
    a = SensorSimulator(g3, seed=3).run(_times(50))
    b = SensorSimulator(g3, seed=3).run(_times(50))
    c = SensorSimulator(g3, seed=4).run(_times(50))
    np.testing.assert_array_equal(a['lengths'], b['lengths'])
    assert not np.allclose(a['lengths'], c['lengths'])


def test_quantisation_rounds_to_the_encoder_resolution(g3):
    q_len, q_ang = 0.001, 2.0 * math.pi / 4096
    model = SensorModel.from_geometry(g3, length_stddev_m=0.0, angle_stddev_rad=0.0,
                                      length_quantum_m=q_len, angle_quantum_rad=q_ang)
    r = SensorSimulator(g3, sensor_model=model).run(_times(400))
    np.testing.assert_allclose(r['lengths'] / q_len, np.round(r['lengths'] / q_len),
                               atol=1e-6)
    np.testing.assert_allclose(r['arm_angles'] / q_ang, np.round(r['arm_angles'] / q_ang),
                               atol=1e-6)
    assert np.max(np.abs(r['lengths'] - r['true_lengths'])) <= q_len / 2 + 1e-12
    assert np.max(np.abs(wrap_angle(r['angles'] - r['true_angles']))) <= q_ang / 2 + 1e-12


def test_backlash_is_a_dead_band_of_the_configured_width(g3):
    width = math.radians(1.0)
    model = SensorModel.from_geometry(g3, length_stddev_m=0.0, angle_stddev_rad=0.0,
                                      angle_backlash_rad=width)
    # back and forth along x: the arm lags by half the play while the cable moves
    traj = WaypointTrajectory(points=np.array([[0.8, 0.8, 0.0], [1.2, 0.8, 0.0]]),
                              speed_m_s=0.2)
    r = SensorSimulator(g3, trajectory=traj, sensor_model=model).run(_times(1600))
    err = wrap_angle(r['angles'] - r['true_angles'])
    assert np.max(np.abs(err)) <= width / 2 + 1e-12
    assert np.max(np.abs(err)) > 0.9 * width / 2          # the lag reaches the full half play
    # a reversal: the reading stays put until the cable has crossed the whole band
    sim = SensorSimulator(g3, trajectory=StaticTrajectory((1.0, 0.8, 0.0)), sensor_model=model)
    first = sim.sample(0.0).angles
    sim.trajectory = StaticTrajectory((1.0 + 0.004, 0.8, 0.0))  # a small move inside the play
    np.testing.assert_allclose(sim.sample(0.1).angles, first)


def test_core_does_not_import_rclpy():
    code = 'import sys, cdpm_fk.sim.simulation; sys.exit("rclpy" in sys.modules)'
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0


# ---------------------------------------------------------------- trajectories
def test_default_trajectory_covers_the_workspace_and_turns(g3):
    pose = default_trajectory(g3)(np.arange(0, 60, 0.05))
    (x0, x1), (y0, y1) = g3.workspace
    assert pose[:, 0].min() >= x0 and pose[:, 0].max() <= x1
    assert pose[:, 1].min() >= y0 and pose[:, 1].max() <= y1
    assert np.ptp(pose[:, 0]) > 0.7 * (x1 - x0) and np.ptp(pose[:, 1]) > 0.7 * (y1 - y0)
    assert np.ptp(pose[:, 2]) > math.radians(30)
    speed = np.hypot(*np.diff(pose[:, :2], axis=0).T) / 0.05
    assert speed.max() < 0.5                               # m/s: a plausible CDPM speed


def test_circle_keeps_its_radius(g3):
    traj = parse_trajectory('circle center=1.0,0.8 radius_m=0.25 period_s=4 phi_period_s=2', g3)
    assert isinstance(traj, CircleTrajectory)
    p = traj(np.linspace(0, 8, 101))
    np.testing.assert_allclose(np.hypot(p[:, 0] - 1.0, p[:, 1] - 0.8), 0.25)
    np.testing.assert_allclose(traj(4.0), traj(0.0), atol=1e-12)


def test_waypoints_pass_through_their_points_at_the_speed_limits(g3):
    traj = parse_trajectory('waypoints points=0.8,0.6,0;1.2,0.6,0.4;1.2,1.0,-0.2 '
                            'speed_m_s=0.2 angular_speed_rad_s=0.25', g3)
    # first leg: 0.4 m at 0.2 m/s = 2 s, but 0.4 rad at 0.25 rad/s = 1.6 s -> 2 s
    np.testing.assert_allclose(traj(2.0), [1.2, 0.6, 0.4], atol=1e-12)
    # second leg: 0.4 m -> 2 s, 0.6 rad -> 2.4 s: the rotation limits it
    np.testing.assert_allclose(traj(4.4), [1.2, 1.0, -0.2], atol=1e-12)
    t = np.arange(0, 2 * traj.period_s, 0.01)
    p = traj(t)
    assert np.max(np.hypot(*np.diff(p[:, :2], axis=0).T) / 0.01) <= 0.2 * 1.001
    assert np.max(np.abs(wrap_angle(np.diff(p[:, 2]))) / 0.01) <= 0.25 * 1.001
    np.testing.assert_allclose(traj(traj.period_s + 1.0), traj(1.0), atol=1e-9)
    once = parse_trajectory('waypoints points=0.8,0.6,0;1.2,0.6,0 loop=false', g3)
    np.testing.assert_allclose(once(100.0), [1.2, 0.6, 0.0])


def test_static_trajectory_defaults_to_the_workspace_centre(g3):
    np.testing.assert_allclose(parse_trajectory('static', g3)(3.0), [1.0, 0.85, 0.0])
    np.testing.assert_allclose(parse_trajectory('static x=1.1 y=0.7 phi=0.2', g3)(0.0),
                               [1.1, 0.7, 0.2])


@pytest.mark.parametrize('spec, match', [
    ('spiral', 'unknown kind'),
    ('circle radius=0.3', "unknown key 'radius'"),
    ('circle radius_m=-1', "'radius_m': must be >= 0"),
    ('circle period_s=0', "'period_s': must be > 0"),
    ('lissajous center=1.0', 'expected 2 comma-separated'),
    ('static x=left', "'x': expected a number"),
    ('static x', 'expected key=value'),
    ('waypoints speed_m_s=0.1', "'points' is required"),
    ('waypoints points=1,2', 'expected 3 comma-separated'),
    ('waypoints points=1,1,0 loop=maybe', "'loop' must be true or false"),
    ('circle radius_m=nan', 'must be finite'),
])
def test_bad_trajectory_specs_are_named(g3, spec, match):
    with pytest.raises(ValueError, match=match):
        parse_trajectory(spec, g3)


# ----------------------------------------------------------------------- faults
T = _times(1200)                       # 6 s
WINDOW = (2.0, 4.0)


def _run_pair(g, spec, seed=11):
    clean = SensorSimulator(g, seed=seed).run(T)
    faulty = SensorSimulator(g, seed=seed, faults=[spec]).run(T)
    inside = (T >= WINDOW[0]) & (T < WINDOW[1])
    return clean, faulty, inside


def _only_changed_where_configured(clean, faulty, key, cable, inside):
    """Everything outside (window x cable x topic) is bit-identical to the clean run."""
    other = {'lengths': 'angles', 'angles': 'lengths'}[key]
    np.testing.assert_array_equal(faulty[other], clean[other])
    mask = np.ones_like(clean[key], dtype=bool)
    mask[np.ix_(inside, [cable])] = False
    np.testing.assert_array_equal(faulty[key][mask], clean[key][mask])


@pytest.mark.parametrize('topic, cable', [('lengths', 0), ('angles', 2)])
def test_fault_bias_adds_its_value_in_the_window(g3, topic, cable):
    spec = f'bias {topic} cable_{cable + 1} value=0.07 start_s=2 end_s=4'
    clean, faulty, inside = _run_pair(g3, spec)
    _only_changed_where_configured(clean, faulty, topic, cable, inside)
    d = faulty[topic][inside, cable] - clean[topic][inside, cable]
    np.testing.assert_allclose(wrap_angle(d) if topic == 'angles' else d, 0.07, atol=1e-12)


def test_fault_slack_cable_reads_long(g3):
    clean, faulty, inside = _run_pair(g3, 'slack cable_2 value=0.12 start_s=2 end_s=4')
    _only_changed_where_configured(clean, faulty, 'lengths', 1, inside)
    np.testing.assert_allclose(faulty['lengths'][inside, 1] - clean['lengths'][inside, 1],
                               0.12, atol=1e-12)


@pytest.mark.parametrize('topic', ['lengths', 'angles'])
def test_fault_stuck_holds_the_reading_from_the_window_start(g3, topic):
    clean, faulty, inside = _run_pair(g3, f'stuck {topic} cable_3 start_s=2 end_s=4')
    _only_changed_where_configured(clean, faulty, topic, 2, inside)
    first = np.flatnonzero(inside)[0]
    np.testing.assert_array_equal(faulty[topic][inside, 2], clean[topic][first, 2])


def test_fault_spikes_hit_with_the_configured_rate_and_size(g3):
    spec = 'spikes angles cable_1 value=0.5 probability=0.1 start_s=2 end_s=4'
    clean, faulty, inside = _run_pair(g3, spec)
    _only_changed_where_configured(clean, faulty, 'angles', 0, inside)
    d = wrap_angle(faulty['angles'][inside, 0] - clean['angles'][inside, 0])
    hit = np.abs(d) > 1e-12
    np.testing.assert_allclose(np.abs(d[hit]), 0.5, atol=1e-12)
    n = inside.sum()                                      # 400 samples, expect 40 +- 6
    assert abs(hit.sum() - 0.1 * n) < 4 * math.sqrt(n * 0.1 * 0.9)
    assert (d[hit] > 0).any() and (d[hit] < 0).any()


def test_fault_dropout_nan_and_missing(g3):
    clean, faulty, inside = _run_pair(g3, 'dropout lengths cable_2 mode=nan start_s=2 end_s=4')
    _only_changed_where_configured(clean, faulty, 'lengths', 1, inside)
    assert np.all(np.isnan(faulty['lengths'][inside, 1]))
    assert faulty['length_present'].all()                 # present, but NaN
    clean, faulty, inside = _run_pair(g3, 'dropout angles cable_2 start_s=2 end_s=4')
    _only_changed_where_configured(clean, faulty, 'angles', 1, inside)
    np.testing.assert_array_equal(faulty['angle_present'][:, 1], ~inside)
    assert faulty['angle_present'][:, [0, 2]].all() and faulty['length_present'].all()


@pytest.mark.parametrize('topic', ['lengths', 'angles'])
def test_fault_silent_topic(g3, topic):
    clean, faulty, inside = _run_pair(g3, f'silent {topic} start_s=2 end_s=4')
    other = {'lengths': 'angles', 'angles': 'lengths'}[topic]
    np.testing.assert_array_equal(faulty[f'{topic}_published'], ~inside)
    assert faulty[f'{other}_published'].all()
    assert np.isnan(faulty[topic][inside]).all()
    np.testing.assert_array_equal(faulty[topic][~inside], clean[topic][~inside])
    np.testing.assert_array_equal(faulty[other], clean[other])


def test_fault_by_joint_name_list_and_all():
    g = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')
    assert parse_fault('bias lengths reel_2,cable_4', g).cables == (1, 3)
    assert parse_fault('bias angles arm_3', g).cables == (2,)
    assert parse_fault('stuck angles all', g).cables == (0, 1, 2, 3)
    f = parse_fault('silent angles start_s=1.5', g)
    assert f.active(1.5) and f.active(1e9) and not f.active(1.49)


def test_parse_faults_accepts_lists_and_semicolons(g3):
    assert parse_faults('', g3) == ()
    assert parse_faults([''], g3) == ()
    two = parse_faults('bias lengths cable_1 value=0.1; silent angles start_s=3', g3)
    assert [f.kind for f in two] == ['bias', 'silent']
    assert parse_faults(['stuck angles cable_2', 'slack cable_1'], g3)[1] == Fault(
        kind='slack', topic='lengths', cables=(0,), value=0.1)


@pytest.mark.parametrize('spec, match', [
    ('frozen angles cable_1', 'unknown kind'),
    ('bias cable_1', 'second word must be the topic'),
    ('bias lengths', 'which cable'),
    ('bias lengths cable_9', "unknown cable 'cable_9'"),
    ('bias lengths cable_1 cable_2', 'unexpected words'),
    ('bias lengths cable_1 valu=1', "unknown key 'valu'"),
    ('bias lengths cable_1 value=x', "'value': expected a number"),
    ('slack angles cable_1', 'lengths topic only'),
    ('silent angles cable_1', 'no cable'),
    ('dropout lengths cable_1 mode=zero', "'mode' must be missing or nan"),
    ('bias lengths cable_1 mode=nan', 'dropout only'),
    ('spikes angles cable_1 probability=2', 'must be in \\[0, 1\\]'),
    ('stuck angles cable_1 start_s=4 end_s=2', "'end_s' must be > start_s"),
    ('stuck angles cable_1 start_s=-1', "'start_s': must be >= 0"),
])
def test_bad_fault_specs_are_named(g3, spec, match):
    with pytest.raises(ValueError, match=match):
        parse_fault(spec, g3)
