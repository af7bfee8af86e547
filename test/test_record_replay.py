"""python -m cdpm_fk.record (sim and live) and python -m cdpm_fk.replay, end to end."""

import json
from pathlib import Path
import sys

import numpy as np
import pytest

from cdpm_fk.core.estimators import estimate
from cdpm_fk.core.geometry import Geometry, wrap_angle
from cdpm_fk.io import bag as B
from cdpm_fk.io import read_recording
from cdpm_fk.sim.simulation import parse_trajectory, SensorModel, SensorSimulator
from cdpm_fk.tools import record, replay

CONFIG = Path(__file__).resolve().parent.parent / 'config'
ROBOT = CONFIG / 'four_cable_robot.yaml'
G4 = Geometry.from_yaml(ROBOT)


def _sim_bag(path, **kw):
    args = dict(geometry=G4, duration_s=2.0, rate_hz=200.0, seed=5)
    args.update(kw)
    return record.record_sim(path, **args)


def test_sim_recording_has_the_sim_nodes_stamps_and_values(tmp_path):
    path, ticks = _sim_bag(tmp_path / 'a', faults='dropout lengths cable_3 start_s=0.5 '
                                                  'end_s=0.7 mode=missing')
    assert ticks == 400
    rec = read_recording(path, geometry=G4)
    stamps = 1_000_000_000 + np.arange(400) * 5_000_000
    np.testing.assert_array_equal(rec.stamps_ns, stamps)
    # the same simulator, sample by sample: what the node would have published
    sim = SensorSimulator(G4, trajectory=parse_trajectory('lissajous', G4),
                          sensor_model=SensorModel.from_geometry(G4), seed=5,
                          faults=['dropout lengths cable_3 start_s=0.5 end_s=0.7 mode=missing'])
    ref = sim.run((stamps - stamps[0]) * 1e-9)     # the node's (now - t0) * 1e-9
    np.testing.assert_array_equal(rec.lengths, ref['lengths'])
    np.testing.assert_array_equal(rec.arm_angles, ref['arm_angles'])
    np.testing.assert_allclose(rec.truth[:, :2], ref['pose'][:, :2], atol=1e-15)
    np.testing.assert_allclose(wrap_angle(rec.truth[:, 2] - ref['pose'][:, 2]), 0, atol=1e-12)
    assert np.isnan(rec.lengths[100:140, 2]).all()
    # deterministic: the same arguments give the same bytes
    path2, _ = _sim_bag(tmp_path / 'b', faults='dropout lengths cable_3 start_s=0.5 '
                                               'end_s=0.7 mode=missing')
    assert (path / 'a_0.mcap').read_bytes() == (path2 / 'b_0.mcap').read_bytes()


def test_sim_latency_skew_and_silence_as_a_recorder_sees_them(tmp_path):
    path, _ = _sim_bag(tmp_path / 'lat', length_latency_s=0.012, angle_stamp_skew_s=0.0002,
                       faults='silent angles start_s=1.0 end_s=1.1')
    bag = B.read_bag(path)
    lengths = B.find_topic(bag, 'cable_lengths')
    angles = B.find_topic(bag, 'cable_angles')
    tick = 1_000_000_000 + np.arange(400) * 5_000_000
    st_l, _, _ = B.decode_joint_states(bag, lengths, G4.length_joints)
    # received at the first tick at or after stamp + 12 ms: 15 ms later; the last 3 never
    np.testing.assert_array_equal(st_l, tick[:-3])
    np.testing.assert_array_equal(lengths.log_time_ns, tick[3:])
    st_a, _, _ = B.decode_joint_states(bag, angles, G4.angle_joints)
    silent = (tick >= tick[200]) & (tick < tick[220])
    np.testing.assert_array_equal(st_a, tick[~silent] + 200_000)
    rec = read_recording(path, geometry=G4)
    paired = np.isfinite(rec.lengths).all(1) & np.isfinite(rec.arm_angles).all(1)
    assert paired.sum() == 397 - 20
    # the truth follows the lengths' (measurement) stamp, not the skewed angle stamp
    assert np.isfinite(rec.truth).all()


def test_record_cli_errors_exit_2(tmp_path, capsys):
    assert record.main(['sim', str(tmp_path / 'x'), '--duration', '0.1', '--robot',
                        str(tmp_path / 'missing.yaml')]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('record: error:') and 'missing.yaml' in err and '\n' not in err
    assert record.main(['sim', str(tmp_path / 'y'), '--duration', '0.1', '--robot',
                        str(ROBOT), '--faults', 'stuck angles cable_9']) == 2
    assert 'cable_9' in capsys.readouterr().err
    assert record.main(['sim', str(tmp_path / 'z'), '--duration', '0.05', '--robot',
                        str(ROBOT)]) == 0
    assert record.main(['sim', str(tmp_path / 'z'), '--duration', '0.05', '--robot',
                        str(ROBOT)]) == 2
    assert 'exists and is not empty' in capsys.readouterr().err


def test_replay_writes_poses_csv_plots_and_a_consistent_summary(tmp_path, capsys):
    path, _ = _sim_bag(tmp_path / 'in', duration_s=3.0,
                       faults='bias angles cable_2 value=0.3 start_s=1 end_s=2')
    out = tmp_path / 'out'
    assert replay.main([str(path), '--robot', str(ROBOT), '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'samples/s' in text and 'mean NEES' in text
    summary = json.loads((out / 'summary.json').read_text())
    for png in ('trajectory.png', 'error.png', 'nees.png', 'chi2.png', 'exclusions.png'):
        assert (out / png).stat().st_size > 5000
    rec = read_recording(path, geometry=G4)
    est = estimate(G4, rec.lengths, G4.arm_to_theta(rec.arm_angles))
    N = len(rec.stamps_ns)
    assert summary['rows'] == N == 600 and summary['valid'] == int(est.valid.sum())
    # the biased angle is excluded while the bias lasts (and only then, mostly)
    biased = (rec.stamps_ns >= rec.stamps_ns[200]) & (rec.stamps_ns < rec.stamps_ns[400])
    assert est.excluded_angles[biased, 1].mean() > 0.9
    assert est.excluded_angles[~biased].mean() < 0.01
    # NEES of 3 dof: mean 3, sd of the mean sqrt(6 / N) ~ 0.1 (exclusions aside)
    assert 2.5 < summary['nees_mean'] < 3.6
    # the CSV: every row, pose and covariance as estimated
    csv = np.genfromtxt(out / 'poses.csv', delimiter=',', names=True, dtype=None,
                        encoding=None)
    assert len(csv) == N
    np.testing.assert_array_equal(csv['stamp_ns'], rec.stamps_ns)
    np.testing.assert_array_equal(csv['x'], est.pose[:, 0])
    np.testing.assert_array_equal(csv['cov_yphi'], est.covariance[:, 1, 2])
    assert set(csv['excluded'][biased]) <= {'cable_2/angle', ''}
    # the pose bag, read by rosbags: PoseWithCovarianceStamped in the fusion node's layout
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    from cdpm_fk.ros.conversions import covariance_6x6
    with AnyReader([out / 'poses'], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        (conn,) = r.connections
        assert conn.topic == '/pose'
        assert conn.msgtype == 'geometry_msgs/msg/PoseWithCovarianceStamped'
        msgs = [r.deserialize(raw, conn.msgtype) for _, _, raw in r.messages()]
    valid = np.flatnonzero(est.valid)
    assert len(msgs) == len(valid)
    for k in valid[::37]:
        m = msgs[int(np.searchsorted(valid, k))]
        assert m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec == rec.stamps_ns[k]
        assert m.header.frame_id == G4.frame_id
        np.testing.assert_array_equal(m.pose.covariance,
                                      covariance_6x6(est.covariance[k], 1e-6))
        assert m.pose.pose.position.x == est.pose[k, 0]


@pytest.mark.parametrize('method', ['lengths', 'angles', 'paper', 'three_components'])
def test_replay_other_methods(tmp_path, method):
    path, _ = _sim_bag(tmp_path / 'in', duration_s=0.5)
    s = replay.replay(path, geometry=G4, out=tmp_path / 'out', method=method, plots=False)
    assert s['method'] == method and s['rows'] == 100 and s['valid'] > 90
    assert s['rms_position_m'] < 0.2


def test_replay_cli_errors_exit_2_with_one_line(tmp_path, capsys):
    path, _ = _sim_bag(tmp_path / 'in', duration_s=0.2)
    args = ['--robot', str(ROBOT), '--out', str(tmp_path / 'out'), '--no-plots']
    assert replay.main([str(tmp_path / 'nothing')] + args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('replay: error:') and 'nothing' in err and '\n' not in err
    assert replay.main([str(path), '--angles-topic', 'wrong'] + args) == 2
    err = capsys.readouterr().err
    assert "no topic 'wrong'" in err and str(path) in err
    g3 = str(CONFIG / 'default_robot.yaml')
    assert replay.main([str(path), '--robot', g3, '--out', str(tmp_path / 'o2')]) == 2
    assert 'none of its joint names' in capsys.readouterr().err
    # lengths only: the angles topic switched off
    assert replay.main([str(path), '--angles-topic', ''] + args) == 0


def test_entry_modules_exist():
    import importlib
    for name in ('cdpm_fk.record', 'cdpm_fk.replay'):
        assert importlib.util.find_spec(name) is not None


# ------------------------------------------------------------- live recording
@pytest.mark.ros
def test_live_recording_of_the_sim_node(tmp_path, start_process, ros_namespace):
    """sim_sensor_node in a private namespace and domain, recorded live for 3 s."""
    pytest.importorskip('rclpy')
    ns = ['-r', f'__ns:={ros_namespace}']
    sim = start_process([sys.executable, '-m', 'cdpm_fk.ros.sim_sensor_node', '--ros-args',
                         *ns, '-p', f'geometry_file:={ROBOT}', '-p', 'rate_hz:=100',
                         '-p', 'seed:=2'], name='sim')
    out = tmp_path / 'live'
    rec_proc = start_process([sys.executable, '-m', 'cdpm_fk.record', 'live', str(out),
                              '--duration', '3', '--ros-args', *ns], name='record')
    rc = rec_proc.popen.wait(timeout=60)
    log = rec_proc.output()
    assert rc == 0, log[-3000:]
    assert sim.alive()
    bag = B.read_bag(out)
    assert set(bag.topics) == {f'{ros_namespace}/{t}' for t in
                               ('cable_lengths', 'cable_angles', 'ground_truth')}
    rec = read_recording(out, geometry=G4)
    assert len(rec.stamps_ns) > 100, log
    paired = np.isfinite(rec.lengths).all(1) & np.isfinite(rec.arm_angles).all(1)
    assert paired.mean() > 0.95
    assert np.isfinite(rec.truth).all(1).mean() > 0.95
    # log time = reception: never before the stamp the node gave, within a second of it
    lengths = B.find_topic(bag, 'cable_lengths')
    stamps, _, _ = B.decode_joint_states(bag, lengths, G4.length_joints)
    lag = lengths.log_time_ns - stamps
    assert (lag >= 0).all() and (lag < 1_000_000_000).all()
    # the publisher's QoS, as rosbag2 records it
    qos = bag.metadata['topics_with_message_count'][0]['topic_metadata'][
        'offered_qos_profiles']
    assert qos and qos[0]['reliability'] == 'reliable'
    # the replay of it is as accurate as the fusion claims
    s = replay.replay(out, geometry=G4, out=tmp_path / 'out', plots=False)
    assert s['valid'] == s['rows'] and 1.5 < s['nees_mean'] < 5.0
