"""
fusion_node as its own process, started the way ``ros2 run`` does.

The console script ``fusion_node = cdpm_fk.ros.fusion_node:main`` is emulated with the
same two lines setuptools writes into ``lib/cdpm_fk/ros/fusion_node``; ``python -m``
is covered too.  Each test: own domain (``ros_env``), own namespace, bounded waits.
"""

import subprocess
import sys

from conftest import REPO, wait_for
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cdpm_fk import Geometry  # noqa: E402
from cdpm_fk.ros.conversions import quaternion_to_yaw, stamp_to_ns  # noqa: E402
from cdpm_fk.ros.qos import POSE_QOS, SENSOR_OUT_QOS  # noqa: E402

#: What setuptools' console-script wrapper does for ``cdpm_fk.ros.fusion_node:main``.
CONSOLE_SCRIPT = [sys.executable, '-c',
                  'import sys; from cdpm_fk.ros.fusion_node import main; sys.exit(main())']
MODULE = [sys.executable, '-m', 'cdpm_fk.ros.fusion_node']


@pytest.mark.timeout(60)
@pytest.mark.parametrize('argv0', [CONSOLE_SCRIPT, MODULE], ids=['console_script', 'module'])
def test_node_process_publishes_poses_and_diagnostics(start_process, ros_context,
                                                      ros_namespace, argv0):
    ns = ros_namespace
    yaml = REPO / 'config' / 'four_cable_robot.yaml'
    proc = start_process(argv0 + ['--ros-args', '-r', f'__ns:={ns}',
                                  '-p', f'geometry_file:={yaml}',
                                  '-p', 'frame_id:=test_frame',
                                  '-p', 'diagnostics_period_s:=0.2',
                                  '-r', f'/diagnostics:={ns}/diagnostics'],
                         name='fusion_node')
    g = Geometry.from_yaml(yaml)
    node = Node('tester', namespace=ns, context=ros_context)
    executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        pub_l = node.create_publisher(JointState, 'cable_lengths', SENSOR_OUT_QOS)
        pub_a = node.create_publisher(JointState, 'cable_angles', SENSOR_OUT_QOS)
        poses, diags = [], []
        node.create_subscription(PoseWithCovarianceStamped, 'pose', poses.append, POSE_QOS)
        node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)

        def spin():
            executor.spin_once(timeout_sec=0.01)
            assert proc.alive(), proc.output()

        assert wait_for(lambda: pub_l.get_subscription_count() and
                        pub_a.get_subscription_count() and
                        node.count_publishers(f'{ns}/pose'), 20.0, spin=spin), proc.output()
        rng = np.random.default_rng(17)
        truth = np.array([1.4, 1.1, 0.25])

        def send(pose):
            L, T = g.inverse_kinematics(pose)
            stamp = node.get_clock().now().to_msg()
            for pub, names, values in ((pub_l, g.length_joints, L + rng.normal(0, 0.005, 4)),
                                       (pub_a, g.angle_joints,
                                        g.theta_to_arm(T + rng.normal(0, 0.0175, 4)))):
                m = JointState()
                m.header.stamp = stamp
                m.name = list(names)
                m.position = [float(v) for v in values]
                pub.publish(m)
            return stamp_to_ns(stamp)

        # warm-up: until the first pose arrives the pose connection may not be matched yet
        assert wait_for(lambda: send(truth) and poses, 20.0, spin=spin), proc.output()
        warm_up = len(poses)
        sent = []
        for k in range(100):
            sent.append(send(truth))
            assert wait_for(lambda: stamp_to_ns(poses[-1].header.stamp) == sent[-1], 5.0,
                            spin=spin), proc.output()
        poses = [p for p in poses[warm_up - 1:] if stamp_to_ns(p.header.stamp) in set(sent)]
        assert [stamp_to_ns(p.header.stamp) for p in poses] == sent
        assert all(p.header.frame_id == 'test_frame' for p in poses)
        est = np.array([[p.pose.pose.position.x, p.pose.pose.position.y,
                         quaternion_to_yaw(p.pose.pose.orientation)] for p in poses])
        assert np.all(np.abs(est.mean(axis=0) - truth) < [0.01, 0.01, 0.02])
        cov = np.array(poses[-1].pose.covariance).reshape(6, 6)
        assert np.all(np.isfinite(cov)) and cov[2, 2] == 1e-6
        assert wait_for(lambda: any(int({kv.key: kv.value for kv in d.status[0].values}
                                        ['poses_published']) >= 100 for d in diags),
                        3.0, spin=spin)
    finally:
        executor.shutdown()
        node.destroy_node()
    proc.stop_cleanly()                         # SIGINT: clean exit


BAD_YAML = {
    'not_yaml': 'cables: [unclosed\n',
    'missing_key': 'frame_id: base\nsensors: {length_stddev: 0.01, angle_stddev: 0.02}\n',
    'bad_anchor': ('frame_id: base\nsensors: {length_stddev: 0.01, angle_stddev: 0.02}\n'
                   'cables:\n'
                   '  - {name: a, anchor: [0, 0], attachment: [0, 0]}\n'
                   '  - {name: b, anchor: [1, "x"], attachment: [0, 0]}\n'
                   '  - {name: c, anchor: [2, 0], attachment: [0, 0]}\n'),
}


@pytest.mark.timeout(60)
@pytest.mark.parametrize('case, expect', [
    ('not_yaml', 'not valid YAML'),
    ('missing_key', "key 'cables': required key is missing"),
    ('bad_anchor', "cables[1] ('b'): key 'anchor'"),
    ('no_file', 'cannot read robot geometry file'),
    ('bad_param', "parameter 'stale_timeout_s': must be in"),
])
def test_start_up_failure_is_one_clear_line(start_process, tmp_path, case, expect):
    path = tmp_path / 'robot.yaml'
    if case in BAD_YAML:
        path.write_text(BAD_YAML[case])
    args = ['--ros-args', '-p', f'geometry_file:={path}']
    if case == 'bad_param':
        args = ['--ros-args', '-p', 'stale_timeout_s:=-3.0']
    proc = start_process(CONSOLE_SCRIPT + args, name='fusion_node')
    try:
        rc = proc.popen.wait(timeout=30.0)
    except subprocess.TimeoutExpired:
        pytest.fail('node kept running with a bad configuration')
    assert rc != 0
    out = proc.output()
    assert 'Traceback' not in out, out
    errors = [line for line in out.splitlines() if 'error' in line.lower()]
    assert len(errors) == 1, out
    assert errors[0].startswith('fusion_node: error: ') and expect in errors[0], out
    if case not in ('bad_param',):
        assert str(path) in errors[0]
