"""
ROS conventions of the nodes (issue 16): names, log levels, parameters, pairing after a pause.

* diagnostics: two namespaced fusion nodes on one ``/diagnostics`` publish
  different status names and hardware ids (the fully qualified node name);
* the start-up log shows resolved topic names after remapping and a namespace;
* WARN policy: a fault-free stream at the nominal false-alarm rate logs no
  WARN; a stuck angle sensor WARNs within a second of sim time;
* a misspelt parameter (``slopp_s``, in a params file) WARNs naming ``slop_s``;
  the sim's and the monitor's parameters are declared read-only;
* after both inputs pause longer than ``stale_timeout_s`` the first lengths and
  angles messages are paired (issue 13 item 10), and ``/diagnostics`` reports
  ``solve_time_ms_mean`` 0 with ``solves_period`` 0, never nan, without solves.
"""

import sys
import time

from conftest import REPO, wait_for
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cdpm_fk.ros.accuracy_monitor import AccuracyMonitor  # noqa: E402
from cdpm_fk.ros.fusion_node import FusionNode  # noqa: E402
from cdpm_fk.ros.sim_sensor_node import SimSensorNode  # noqa: E402
from cdpm_fk.sim.simulation import parse_faults, parse_trajectory, SensorModel  # noqa: E402
from cdpm_fk.sim.simulation import SensorSimulator  # noqa: E402

pytestmark = [pytest.mark.ros]

DEFAULT_YAML = REPO / 'config' / 'default_robot.yaml'
MS = 1_000_000


def _joint_state(stamp_ns, names, values):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.name = list(names)
    m.position = [float(v) for v in values]
    return m


def _level(status):
    lvl = status.level
    return ord(lvl) if isinstance(lvl, bytes) else lvl


class Recorder:
    """Record every throttled warning the node would log (key, text)."""

    def __init__(self, node):
        self.warnings = []
        original = node._warn

        def warn(key, text):
            self.warnings.append((key, text))
            original(key, text)
        node._warn = warn


def feed_simulation(node, *, seconds, rate_hz=200.0, faults='', seed=3):
    """
    Feed ``node`` a simulated stream directly (no DDS); return the sim times [s].

    Stamps start ``seconds + 1`` s in the past (``max_stamp_age_s`` must be 0) so
    that none is in the future of the node clock.
    """
    g = node.geometry
    sim = SensorSimulator(g, trajectory=parse_trajectory('lissajous', g),
                          sensor_model=SensorModel.from_geometry(g),
                          faults=parse_faults(faults, g), seed=seed)
    t0_ns = node.get_clock().now().nanoseconds - int((seconds + 1) * 1e9)
    times = np.arange(int(seconds * rate_hz)) / rate_hz
    for t in times:
        s = sim.sample(t)
        stamp = t0_ns + int(round(t * 1e9))
        node._on_joint_state(_joint_state(stamp, g.length_joints, s.lengths), 0)
        node._on_joint_state(_joint_state(stamp, g.angle_joints, s.arm_angles), 1)
    return t0_ns, times


@pytest.fixture
def make_node(ros_context, ros_namespace):
    nodes = []

    def make(cls=FusionNode, **params):
        params.setdefault('geometry_file', str(DEFAULT_YAML))
        node = cls(context=ros_context, namespace=ros_namespace,
                   parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        nodes.append(node)
        return node

    yield make
    for n in nodes:
        n.destroy_node()


# ------------------------------------------------------------------ WARN policy
@pytest.mark.timeout(120)
def test_fault_free_stream_logs_no_warning(make_node):
    node = make_node(max_stamp_age_s=0.0, warn_period_s=0.0)
    rec = Recorder(node)
    feed_simulation(node, seconds=60.0)           # 12000 estimates at 200 Hz
    c = node.counters
    assert c.published > 11900, vars(c)
    # the estimator flags some of them at its 1e-3 false-alarm rate: DEBUG only
    assert c.excluded + c.inconsistent >= 1, vars(c)
    assert rec.warnings == [] and c.alarms == 0
    assert _level(node.diagnostics_status()) == 0           # OK, counts in the values


@pytest.mark.timeout(120)
@pytest.mark.parametrize('fault', ['stuck angles cable_2 start_s=2',
                                   'spikes angles cable_1 start_s=2 probability=0.05'])
def test_faulty_sensor_warns_within_a_second(make_node, fault):
    """
    The WARN follows the estimator's first exclusion of the faulty sensor within 1 s.

    (A stuck angle is only detectable once the platform has moved away from where
    it stuck: on this trajectory the estimator first excludes it about 2 s after
    the onset; the WARN policy must not add more than a second to that.)
    """
    node = make_node(max_stamp_age_s=0.0, warn_period_s=0.0)
    events = []                             # (what, stamp of the estimate)
    original_warn, original_record = node._warn, node._record_estimate

    def warn(key, text):
        events.append(('warn:' + key, node._pending_stamp, text))
        original_warn(key, text)

    def record(est):
        if str(est.status) == 'excluded':
            events.append(('excluded', node._pending_stamp, ''))
        original_record(est)

    original_process = node._process

    def process(stamp_ns, lengths, arm_angles):
        node._pending_stamp = stamp_ns
        return original_process(stamp_ns, lengths, arm_angles)
    node._warn, node._record_estimate, node._process = warn, record, process
    t0_ns, _ = feed_simulation(node, seconds=8.0, faults=fault)
    onset_ns = t0_ns + 2 * 10 ** 9
    excl = [t for what, t, _ in events if what == 'excluded' and t >= onset_ns]
    warns = [(t, text) for what, t, text in events if what == 'warn:integrity']
    assert excl and warns, (events[:5], vars(node.counters))
    assert all(t >= onset_ns for t, _ in warns), warns[:3]        # none before the fault
    delay_s = (warns[0][0] - excl[0]) / 1e9
    print(f'{fault}: first exclusion {(excl[0] - onset_ns) / 1e9:.3f} s after the onset, '
          f'WARN {delay_s * 1e3:.0f} ms after it: {warns[0][1]}')
    assert 0.0 <= delay_s < 1.0
    name = fault.split()[2]
    assert any(f'{name} angle' in text or 'estimates failed' in text for _, text in warns)
    status = node.diagnostics_status()
    assert _level(status) == 1 and 'integrity' in status.message


# ------------------------------------------------------------------ diagnostics names
@pytest.mark.timeout(60)
def test_two_namespaced_nodes_differ_on_one_diagnostics(ros_context, ros_namespace):
    topic = f'{ros_namespace}/diagnostics'
    overrides = [Parameter('geometry_file', value=str(DEFAULT_YAML)),
                 Parameter('diagnostics_period_s', value=0.1)]
    a = FusionNode(context=ros_context, namespace=ros_namespace, diagnostics_topic=topic,
                   parameter_overrides=overrides)
    b = FusionNode(context=ros_context, namespace=f'{ros_namespace}/robot2',
                   diagnostics_topic=topic, parameter_overrides=overrides)
    listener = Node('listener', namespace=ros_namespace, context=ros_context)
    statuses = {}
    listener.create_subscription(
        DiagnosticArray, topic,
        lambda m: statuses.update({s.name: s.hardware_id for s in m.status}), 10)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (a, b, listener):
        ex.add_node(n)
    try:
        assert wait_for(lambda: len(statuses) >= 2, 10.0,
                        spin=lambda: ex.spin_once(timeout_sec=0.01)), statuses
    finally:
        ex.shutdown()
        for n in (a, b, listener):
            n.destroy_node()
    assert statuses.keys() == {f'{ros_namespace}/fusion_node: pose estimate',
                               f'{ros_namespace}/robot2/fusion_node: pose estimate'}
    ids = set(statuses.values())
    assert len(ids) == 2
    assert any(i.startswith(f'{ros_namespace}/robot2/fusion_node ') for i in ids)


@pytest.mark.timeout(60)
def test_start_up_log_shows_resolved_topic_names(start_process, ros_namespace, tmp_path):
    ns = ros_namespace
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    slopp_s: 0.001\n    slop_s: 0.0004\n')
    proc = start_process([sys.executable, '-m', 'cdpm_fk.ros.fusion_node', '--ros-args',
                          '-r', f'__ns:={ns}', '-r', 'cable_lengths:=/reels/joint_states',
                          '-p', f'geometry_file:={DEFAULT_YAML}', '--params-file', str(params),
                          '-r', f'/diagnostics:={ns}/diagnostics'], name='fusion_node')
    assert wait_for(lambda: 'fusing' in proc.output() or not proc.alive(), 30.0), \
        proc.output()
    out = proc.output()
    line = next(ln for ln in out.splitlines() if 'fusing' in ln)
    assert (f"fusing '/reels/joint_states' + '{ns}/cable_angles' -> '{ns}/pose'" in line), line
    assert f"'{ns}/diagnostics' as '{ns}/fusion_node: pose estimate'" in line, line
    warn = [ln for ln in out.splitlines() if 'slopp_s' in ln]
    assert len(warn) == 1 and '[WARN]' in warn[0] and "did you mean 'slop_s'" in warn[0], out
    proc.stop_cleanly()


@pytest.mark.timeout(60)
@pytest.mark.parametrize('module, marker', [('sim_sensor_node', 'publishing'),
                                            ('accuracy_monitor', 'comparing')])
def test_sim_and_monitor_log_resolved_topic_names(start_process, ros_namespace, module,
                                                  marker):
    ns = ros_namespace
    proc = start_process([sys.executable, '-m', f'cdpm_fk.ros.{module}', '--ros-args',
                          '-r', f'__ns:={ns}', '-r', 'ground_truth:=/mocap/truth',
                          '-p', f'geometry_file:={DEFAULT_YAML}'], name=module)
    assert wait_for(lambda: marker in proc.output() or not proc.alive(), 30.0), proc.output()
    line = next(ln for ln in proc.output().splitlines() if marker in ln)
    assert "'/mocap/truth'" in line and f"'{ns}/cable_lengths'" in line, line
    proc.stop_cleanly()


# ------------------------------------------------------------------ parameters
@pytest.mark.timeout(60)
@pytest.mark.parametrize('cls', [SimSensorNode, AccuracyMonitor], ids=['sim', 'monitor'])
def test_parameters_read_at_start_up_are_read_only(make_node, cls):
    node = make_node(cls)
    names = [n for n in node._parameters if n not in ('use_sim_time',
                                                      'start_type_description_service')]
    assert 'geometry_file' in names and len(names) >= 8
    for name in names:
        assert node.describe_parameter(name).read_only, name
    result = node.set_parameters([Parameter('geometry_file', value='/x.yaml')])[0]
    assert not result.successful and 'read-only' in result.reason


@pytest.mark.timeout(60)
@pytest.mark.parametrize('cls', [FusionNode, SimSensorNode, AccuracyMonitor],
                         ids=['fusion', 'sim', 'monitor'])
def test_misspelt_parameter_names_the_closest(make_node, cls, monkeypatch):
    from cdpm_fk.ros import fusion_params
    seen = []
    real = fusion_params.unknown_parameter_messages
    monkeypatch.setattr(fusion_params, 'unknown_parameter_messages',
                        lambda *a: seen.extend(real(*a)) or seen)
    bad = {FusionNode: 'slopp_s', SimSensorNode: 'rate_hzz',
           AccuracyMonitor: 'baseline'}[cls]
    make_node(cls, **{bad: 1.0})
    assert len(seen) == 1 and f"'{bad}'" in seen[0] and 'did you mean' in seen[0], seen


# ------------------------------------------------------------------ pairing after a pause
def _send_pair(node, stamp_ns, pose, *, angles=True):
    g = node.geometry
    L, T = g.inverse_kinematics(pose)
    node._on_joint_state(_joint_state(stamp_ns, g.length_joints, L), 0)
    if angles:
        node._on_joint_state(_joint_state(stamp_ns + 50_000, g.angle_joints,
                                          g.theta_to_arm(T)), 1)


@pytest.mark.timeout(60)
def test_first_pair_after_both_topics_paused_is_paired(make_node, ros_context):
    node = make_node(stale_timeout_s=0.05)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    pose = np.array([1.0, 0.8, 0.1])
    c = node.counters
    try:
        _send_pair(node, node.get_clock().now().nanoseconds, pose)
        assert c.pairs_formed == 1 and c.published == 1
        assert wait_for(lambda: node._stale(0, time.monotonic()) and
                        node._stale(1, time.monotonic()), 2.0)
        _send_pair(node, node.get_clock().now().nanoseconds, pose)
        assert c.pairs_formed == 2 and c.single_kind == 0 and c.published == 2, vars(c)
        assert node._pairer.dropped == [0, 0]
        # only the lengths come back: estimated alone once the partner's wait is over
        assert wait_for(lambda: node._stale(0, time.monotonic()) and
                        node._stale(1, time.monotonic()), 2.0)
        _send_pair(node, node.get_clock().now().nanoseconds, pose, angles=False)
        assert c.published == 2
        assert wait_for(lambda: c.published == 3, 2.0,
                        spin=lambda: ex.spin_once(timeout_sec=0.01))
        assert c.single_kind == 1
    finally:
        ex.shutdown()


@pytest.mark.timeout(60)
def test_diagnostics_without_solves_report_zero_not_nan(make_node):
    node = make_node()
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    assert values['solves_period'] == '0' and values['solve_time_ms_mean'] == '0.000'
    assert 'nan' not in values['solve_time_ms_mean']
    _send_pair(node, node.get_clock().now().nanoseconds, np.array([1.0, 0.8, 0.1]))
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    assert values['solves_period'] == '1' and float(values['solve_time_ms_mean']) > 0
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    assert values['solves_period'] == '0' and values['solve_time_ms_mean'] == '0.000'


# ------------------------------------------------------------------ accuracy monitor logging
@pytest.mark.timeout(60)
def test_monitor_logs_through_ros_waiting_once(start_process, ros_context, ros_namespace):
    ns = ros_namespace
    proc = start_process([sys.executable, '-m', 'cdpm_fk.ros.accuracy_monitor', '--ros-args',
                          '-r', f'__ns:={ns}', '-p', f'geometry_file:={DEFAULT_YAML}',
                          '-p', 'print_period_s:=0.05', '-p', 'diagnostics_period_s:=0.05',
                          '-r', f'/diagnostics:={ns}/diagnostics'], name='monitor')
    listener = Node('listener', namespace=ns, context=ros_context)
    diags = []
    listener.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(listener)
    try:
        # 20 diagnostics periods = 20 print periods of the monitor, no data
        assert wait_for(lambda: len(diags) >= 20, 30.0,
                        spin=lambda: ex.spin_once(timeout_sec=0.01)), proc.output()
    finally:
        ex.shutdown()
        listener.destroy_node()
    proc.stop_cleanly()
    lines = proc.output().splitlines()
    waiting = [ln for ln in lines if 'waiting for matched' in ln]
    assert len(waiting) == 1, lines
    assert waiting[0].startswith('[INFO] [') and f'[{ns[1:]}.accuracy_monitor]' in waiting[0]
    summary = [k for k, ln in enumerate(lines) if ln.endswith(']: summary:')]
    assert len(summary) == 1 and lines[summary[0]].startswith('[INFO] ['), lines
    assert any('fused poses matched of' in ln for ln in lines[summary[0]:])
