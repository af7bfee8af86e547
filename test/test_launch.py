"""
Launch files, their typed arguments, and the robot_localization example (issue 16).

``launch`` / ``launch_ros`` are not installable here, so the validation lives in
``cdpm_fk/ros/launch_args.py`` and is tested directly; the launch files are
parsed (``ast``) always and built only where ``launch`` is importable.  Also:
the fused covariance satisfies what robot_localization checks of a ``pose0``
measurement on the axes ``config/ekf.yaml`` fuses.
"""

import ast
import importlib.util

from conftest import REPO
import numpy as np
import pytest
import yaml

from cdpm_fk.ros.launch_args import (EKF_ARGS, FUSION_ARGS, LaunchArgumentError, SIM_ARGS,
                                     validate)

LAUNCH_FILES = sorted((REPO / 'launch').glob('*.launch.py'))
HAVE_LAUNCH = importlib.util.find_spec('launch') is not None and \
    importlib.util.find_spec('launch_ros') is not None


def test_the_three_launch_files_exist():
    assert [p.name for p in LAUNCH_FILES] == ['ekf.launch.py', 'fusion.launch.py',
                                              'fusion_lifecycle.launch.py', 'sim.launch.py']


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_validates_in_an_opaque_function_before_any_node(path):
    tree = ast.parse(path.read_text())
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    assert {'OpaqueFunction', 'validate', 'DeclareLaunchArgument'} <= names
    fn = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == '_nodes')
    body = [ast.unparse(s) for s in fn.body]
    first_node = next(k for k, s in enumerate(body) if 'Node(' in s)   # Node, LifecycleNode
    validated = next(k for k, s in enumerate(body) if 'validate(' in s)
    assert validated < first_node           # nothing is created before validation
    gen = next(n for n in tree.body if isinstance(n, ast.FunctionDef)
               and n.name == 'generate_launch_description')
    assert 'Node(' not in ast.unparse(gen)  # every node comes from the OpaqueFunction


@pytest.mark.skipif(not HAVE_LAUNCH, reason='launch / launch_ros not installed')
@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_builds(path):
    spec = importlib.util.spec_from_file_location(path.stem.replace('.', '_'), path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.generate_launch_description().entities


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize('name, value, expect', [
    ('rate_hz', 'abc', "rate_hz:=abc: expected a number, got 'abc'"),
    ('rate_hz', '0', 'rate_hz:=0: must be > 0'),
    ('rate_hz', 'nan', 'must be finite'),
    ('rate_hz', '20000', 'must be <= 10000'),
    ('seed', '1.5', "seed:=1.5: expected an integer"),
    ('seed', '-1', 'must be >= 0'),
    ('publish_markers', 'maybe', 'expected true or false'),
    ('use_filter', 'yes please', 'expected true or false'),
    ('trajectory', 'spiral', 'trajectory:=spiral'),
    ('faults', 'stuck angles cable_9', 'faults:=stuck angles cable_9'),
    ('geometry_file', '/no/such/robot.yaml', 'geometry_file:=/no/such/robot.yaml'),
    ('namespace', 'robot 2', 'not a valid ROS namespace'),
])
def test_a_bad_sim_argument_is_one_line_naming_it(name, value, expect):
    with pytest.raises(LaunchArgumentError) as e:
        validate(SIM_ARGS, {name: value})
    lines = str(e.value).splitlines()
    assert lines[0] == 'invalid launch arguments, no node started:'
    assert len(lines) == 2 and expect in lines[1], lines


def test_every_bad_argument_is_reported_at_once():
    with pytest.raises(LaunchArgumentError) as e:
        validate(SIM_ARGS, {'rate_hz': 'abc', 'seed': 'x', 'bogus': '1'})
    text = str(e.value)
    assert 'rate_hz:=abc' in text and 'seed:=x' in text and 'bogus: unknown' in text


def test_defaults_validate_and_are_typed():
    v = validate(SIM_ARGS, {})
    assert v['rate_hz'] == 200.0 and v['seed'] == 0 and v['publish_markers'] is False
    assert v['geometry_file'].endswith('default_robot.yaml') and v['_geometry'].n == 3
    v = validate(SIM_ARGS, {'rate_hz': '100', 'seed': '7', 'publish_markers': 'True',
                            'faults': 'stuck angles cable_2 start_s=5',
                            'geometry_file': str(REPO / 'config' / 'four_cable_robot.yaml')})
    assert v['rate_hz'] == 100.0 and v['seed'] == 7 and v['publish_markers'] is True


def test_launch_defaults_are_the_nodes_defaults():
    from cdpm_fk.ros import fusion_params, sim_sensor_node
    sim = {a.name: a.default for a in SIM_ARGS}
    for name in ('rate_hz', 'trajectory', 'seed', 'faults'):
        assert sim[name] == str(sim_sensor_node.PARAMETERS[name][0]), name
    assert sim['publish_markers'] == str(sim_sensor_node.PARAMETERS['publish_markers'][0]
                                         ).lower()
    use_filter = next(p.default for p in fusion_params.PARAMETERS if p.name == 'use_filter')
    assert sim['use_filter'] == str(use_filter).lower()
    assert validate(SIM_ARGS, {})['seed'] == sim_sensor_node.PARAMETERS['seed'][0] == 0


def test_fusion_launch_params_file_is_checked(tmp_path):
    good = tmp_path / 'fusion.yaml'
    good.write_text('fusion_node:\n  ros__parameters:\n    slop_s: 0.001\n')
    v = validate(FUSION_ARGS, {'params_file': str(good)})
    assert v['params_file'] == str(good) and v['log_level'] == 'info'
    bad = tmp_path / 'bad.yaml'
    bad.write_text('slop_s: 0.001\n')
    for value, expect in ((str(bad), 'not a ROS params file'),
                          (str(tmp_path / 'none.yaml'), 'no such file')):
        with pytest.raises(LaunchArgumentError, match=expect):
            validate(FUSION_ARGS, {'params_file': value})
    with pytest.raises(LaunchArgumentError, match='log_level:=loud'):
        validate(FUSION_ARGS, {'log_level': 'loud'})


def test_ekf_arguments_validate():
    v = validate(EKF_ARGS, {})
    assert v['ekf_params_file'] == ''
    with pytest.raises(LaunchArgumentError, match='ekf_params_file'):
        validate(EKF_ARGS, {'ekf_params_file': '/nope.yaml'})


# ------------------------------------------------------------------ robot_localization
EKF = yaml.safe_load((REPO / 'config' / 'ekf.yaml').read_text())['ekf_filter_node'][
    'ros__parameters']


def test_ekf_config_fuses_x_y_yaw_of_the_pose_in_two_d_mode():
    from cdpm_fk.core.geometry import Geometry
    from cdpm_fk.ros.fusion_params import PARAMETERS
    assert EKF['two_d_mode'] is True and EKF['pose0'] == 'pose'
    cfg = EKF['pose0_config']
    assert len(cfg) == 15 and [k for k, on in enumerate(cfg) if on] == [0, 1, 5]
    assert 0 < EKF['pose0_rejection_threshold'] < 10
    frame = Geometry.from_yaml(REPO / 'config' / 'default_robot.yaml').frame_id
    child = next(p.default for p in PARAMETERS if p.name == 'child_frame_id')
    assert EKF['world_frame'] == EKF['odom_frame'] == frame
    assert EKF['base_link_frame'] == child
    q = np.array(EKF['process_noise_covariance'], dtype=float)
    assert q.size == 225 and np.all(np.diag(q.reshape(15, 15)) > 0)


def _robot_localization_problems(cov36, fused=(0, 1, 5)):
    """List what robot_localization would object to in a pose0 covariance."""
    c = np.asarray(cov36, dtype=float).reshape(6, 6)
    problems = []
    if not np.all(np.isfinite(c)):
        problems.append('non-finite')
    if not np.allclose(c, c.T, rtol=1e-9, atol=0):
        problems.append('not symmetric')
    sub = c[np.ix_(fused, fused)]
    d = np.diag(sub)
    if np.any(d <= 0):
        problems.append(f'zero or negative variance on a fused axis: {d}')
    if np.any(d > 1e3):
        problems.append(f'variance > 1e3 on a fused axis: {d}')
    if np.all(np.isfinite(sub)) and np.min(np.linalg.eigvalsh(sub)) <= 0:
        problems.append('fused block not positive definite')
    if np.any(np.diag(c) <= 0):
        problems.append('zero variance on an unfused axis')
    return problems


@pytest.mark.timeout(120)
@pytest.mark.parametrize('robot', ['default_robot.yaml', 'four_cable_robot.yaml'])
@pytest.mark.parametrize('mode', ['fusion', 'lengths_only', 'angles_only', 'filter'])
def test_fused_covariance_satisfies_robot_localization(ros_context, ros_namespace, robot, mode):
    pytest.importorskip('rclpy')
    from rclpy.parameter import Parameter

    from cdpm_fk.ros.fusion_node import FusionNode
    from cdpm_fk.sim.simulation import parse_trajectory, SensorModel, SensorSimulator
    from test_ros_conventions import _joint_state

    node = FusionNode(context=ros_context, namespace=ros_namespace, parameter_overrides=[
        Parameter('geometry_file', value=str(REPO / 'config' / robot)),
        Parameter('max_stamp_age_s', value=0.0), Parameter('stale_timeout_s', value=0.001),
        Parameter('use_filter', value=mode == 'filter')])
    try:
        sent = []
        node._pose_pub.publish = sent.append            # the messages ekf_node would get
        g = node.geometry
        sim = SensorSimulator(g, trajectory=parse_trajectory('lissajous', g),
                              sensor_model=SensorModel.from_geometry(g), seed=5)
        t0 = node.get_clock().now().nanoseconds - 10 ** 10
        for k in range(400):
            s = sim.sample(k * 0.005)
            stamp = t0 + k * 5_000_000
            if mode != 'angles_only':
                node._on_joint_state(_joint_state(stamp, g.length_joints, s.lengths), 0)
            if mode != 'lengths_only':
                node._on_joint_state(_joint_state(stamp, g.angle_joints, s.arm_angles), 1)
        assert len(sent) > 300, vars(node.counters)      # lengths only: some unobservable
        for msg in sent:
            assert not _robot_localization_problems(msg.pose.covariance), \
                _robot_localization_problems(msg.pose.covariance)
    finally:
        node.destroy_node()
