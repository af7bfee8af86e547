"""
Injected sensor faults, end to end: sim_sensor_node -> fusion_node -> pose.

Each test runs the simulator (with one fault from its ``faults`` parameter) and
the fusion node as in-process nodes in the test's own context, domain and
namespace, plus a collector of ``pose``, ``ground_truth`` and the node's
diagnostics.  Poses are matched to ground truth by stamp (the sim stamps both
sensor topics and the truth with one time; the pose carries the measurement
time).  Over the fault window each test checks what the node publishes and that
the mean NEES ``e^T P^-1 e`` stays below 16.27, the 99.9 % quantile of the
chi-square law with 3 degrees of freedom: the published covariance does not
claim more than the data supports.

Robots: the default 3-cable robot has 3 redundant measurements (3 lengths + 3
angles for 3 unknowns), but a slack of 10 cm is below its minimal detectable
bias on a length (the length residuals are absorbed by the pose), so the slack
scenario uses ``config/four_cable_robot.yaml`` (8 measurements, length stddev
5 mm).  Faults on an angle sensor are detectable on both robots and are run on
both.

Sim timing: the sim's fault windows are in seconds since its first sample, and
every stamp is ``t0 + t`` with ``t0`` the sim's first tick, so the window is
known in stamp time exactly (``SimSensorNode._t0_ns``).
"""

from dataclasses import dataclass, field
from conftest import REPO, wait_for
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from cdpm_fk.ros.conversions import quaternion_to_yaw, stamp_to_ns  # noqa: E402
from cdpm_fk.ros.fusion_node import FusionNode  # noqa: E402
from cdpm_fk.core.geometry import wrap_angle  # noqa: E402
from cdpm_fk.core.integrity import chi2_ppf  # noqa: E402
from cdpm_fk.ros.qos import POSE_QOS, SENSOR_OUT_QOS  # noqa: E402
from cdpm_fk.ros.sim_sensor_node import SimSensorNode  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DEFAULT_YAML = REPO / 'config' / 'default_robot.yaml'
FOUR_YAML = REPO / 'config' / 'four_cable_robot.yaml'
#: chi2_3(0.999): the bound on the window's mean NEES.
NEES_BOUND = chi2_ppf(0.999, 3)          # 16.27
OK, WARN, ERROR = 0, 1, 2
RATE_HZ = 100.0
STALE_S = 0.2
FAULT_START_S, FAULT_END_S, RUN_END_S = 0.8, 2.4, 2.8
SEED = 7


@dataclass
class Run:
    """What one scenario produced; times are sim time [s] since its first sample."""

    t: np.ndarray                      # (N,) sim time of each matched pose
    nees: np.ndarray                   # (N,)
    error: np.ndarray                  # (N, 3) estimate - truth, phi wrapped
    pos_var: np.ndarray                # (N,) Cxx + Cyy [m^2]
    truth_t: np.ndarray                # (M,) sim time of every ground-truth sample
    diags: list = field(default_factory=list)   # (level, message, values) in order

    def window(self, a, b):
        """Boolean mask of the poses with ``a <= t < b``."""
        return (self.t >= a) & (self.t < b)

    def summary(self, a, b):
        w = self.window(a, b)
        nees = self.nees[w]
        if not nees.size:
            return 'no pose in the window'
        return (f'{nees.size} poses, NEES mean {nees.mean():.2f}, max {nees.max():.1f}, '
                f'{np.mean(nees > NEES_BOUND):.1%} above {NEES_BOUND}, pos RMS '
                f'{np.sqrt(np.mean(np.sum(self.error[w, :2] ** 2, axis=1))) * 100:.2f} cm, '
                f'sqrt(mean(Cxx+Cyy)) {np.sqrt(self.pos_var[w].mean()) * 100:.2f} cm')


def run_scenario(context, ns, *, yaml, faults, run_end_s=RUN_END_S, **fusion_params):
    """Run sim + fusion with ``faults`` until ``run_end_s`` of sim time; collect."""
    fusion_params.setdefault('stale_timeout_s', STALE_S)
    fusion_params.setdefault('diagnostics_period_s', 0.1)
    fusion_params.setdefault('warn_period_s', 60.0)
    fusion = FusionNode(
        context=context, namespace=ns, diagnostics_topic=ns + '/diagnostics',
        parameter_overrides=[Parameter('geometry_file', value=str(yaml))]
        + [Parameter(k, value=v) for k, v in fusion_params.items()])
    collector = Node('collector', namespace=ns, context=context)
    poses, truths, diags = [], {}, []
    collector.create_subscription(PoseWithCovarianceStamped, 'pose', poses.append, POSE_QOS)
    collector.create_subscription(
        PoseStamped, 'ground_truth',
        lambda m: truths.__setitem__(stamp_to_ns(m.header.stamp), m), SENSOR_OUT_QOS)
    collector.create_subscription(
        DiagnosticArray, 'diagnostics',
        lambda m: diags.append(m.status[0]), 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(fusion)
    executor.add_node(collector)
    sim = None

    def spin():
        executor.spin_once(timeout_sec=0.005)
    try:
        sim = SimSensorNode(context=context, namespace=ns, parameter_overrides=[
            Parameter('geometry_file', value=str(yaml)),
            Parameter('rate_hz', value=RATE_HZ), Parameter('seed', value=SEED),
            Parameter('faults', value=list(faults) or [''])])
        executor.add_node(sim)
        assert wait_for(lambda: sim._t0_ns is not None and truths and max(truths) - sim._t0_ns
                        >= run_end_s * 1e9, run_end_s * 4 + 10.0, spin=spin), \
            f'sim reached {len(truths)} samples only'
        wait_for(lambda: False, 0.1, spin=spin)         # deliver the last poses
        t0 = sim._t0_ns
    finally:
        executor.shutdown()
        if sim is not None:
            sim.destroy_node()
        collector.destroy_node()
        fusion.destroy_node()
    rows = []
    for p in poses:
        s = stamp_to_ns(p.header.stamp)
        if s not in truths:
            continue
        tm = truths[s].pose
        truth = np.array([tm.position.x, tm.position.y, quaternion_to_yaw(tm.orientation)])
        pp = p.pose.pose
        est = np.array([pp.position.x, pp.position.y, quaternion_to_yaw(pp.orientation)])
        cov = np.array(p.pose.covariance).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
        assert np.all(np.isfinite(est)) and np.all(np.isfinite(cov))
        e = est - truth
        e[2] = wrap_angle(e[2])
        rows.append(((s - t0) * 1e-9, float(e @ np.linalg.solve(cov, e)), e,
                     cov[0, 0] + cov[1, 1]))
    assert rows, 'no pose matched ground truth'
    return Run(t=np.array([r[0] for r in rows]), nees=np.array([r[1] for r in rows]),
               error=np.array([r[2] for r in rows]), pos_var=np.array([r[3] for r in rows]),
               truth_t=np.array(sorted((s - t0) * 1e-9 for s in truths)),
               diags=[(s.level if isinstance(s.level, int) else ord(s.level), s.message,
                       {kv.key: kv.value for kv in s.values}) for s in diags])


def diag_levels(run):
    """Return the (level, message, values) of every diagnostics message, in order."""
    return run.diags


@pytest.fixture
def scenario(ros_context, ros_namespace):
    def run(**kwargs):
        return run_scenario(ros_context, ros_namespace, **kwargs)
    return run


def check_window_nees(run, a=FAULT_START_S, b=FAULT_END_S, *, min_fraction=0.6):
    w = run.window(a, b)
    # the samples the simulator produced in the window: on a loaded machine its
    # timer skips ticks, which is not the fusion node's doing (nominal: (b - a) * RATE_HZ)
    produced = np.count_nonzero((run.truth_t >= a) & (run.truth_t < b))
    assert produced >= 0.3 * (b - a) * RATE_HZ, (produced, run.summary(a, b))
    assert np.count_nonzero(w) >= min_fraction * produced, (produced, run.summary(a, b))
    assert run.nees[w].mean() < NEES_BOUND, run.summary(a, b)
    return run.summary(a, b)


def test_no_fault_baseline(scenario):
    """Without a fault: NEES about 3 over the same window (the reference of the others)."""
    run = scenario(yaml=DEFAULT_YAML, faults=[])
    print(check_window_nees(run))
    assert 2.0 < run.nees[run.window(FAULT_START_S, FAULT_END_S)].mean() < 4.5
    assert len(diag_levels(run)) > 3, diag_levels(run)
    assert all(lvl == OK for lvl, _, _ in diag_levels(run)[3:]), diag_levels(run)


@pytest.mark.parametrize('yaml', [DEFAULT_YAML, FOUR_YAML], ids=['3_cables', '4_cables'])
def test_stuck_angle_sensor_is_excluded(scenario, yaml):
    """One angle sensor stuck from 0.8 s: excluded once it disagrees, NEES bounded."""
    run = scenario(yaml=yaml, faults=[f'stuck angles cable_2 start_s={FAULT_START_S}'])
    print(check_window_nees(run))
    last = diag_levels(run)[-1][2]
    assert int(last['excluded_angles.cable_2']) > 0.3 * (FAULT_END_S - FAULT_START_S) * RATE_HZ
    assert any(lvl == WARN and 'cable_2 angle' in msg for lvl, msg, _ in diag_levels(run))


@pytest.mark.parametrize('yaml', [DEFAULT_YAML, FOUR_YAML], ids=['3_cables', '4_cables'])
def test_spiking_angle_sensor_is_excluded(scenario, yaml):
    """0.5 rad spikes on one angle (5 % of samples): each spike excluded, NEES bounded."""
    run = scenario(yaml=yaml, faults=[f'spikes angles cable_2 start_s={FAULT_START_S} '
                                      f'probability=0.1'])
    print(check_window_nees(run))
    last = diag_levels(run)[-1][2]
    assert int(last['excluded_angles.cable_2']) >= 3
    assert int(last['excluded_estimates']) >= 3


def test_slack_cable_is_excluded_with_redundancy(scenario):
    """
    Cable 1 reads 10 cm long from 0.8 s on the 4-cable robot: excluded, honest NEES.

    Four cables, because on the default 3-cable robot 10 cm is below the minimal
    detectable bias of a length (see the module docstring): there the fault is
    absorbed into the pose and no test can see it.
    """
    run = scenario(yaml=FOUR_YAML, faults=[f'slack cable_1 start_s={FAULT_START_S}'])
    print(check_window_nees(run))
    last = diag_levels(run)[-1][2]
    assert int(last['excluded_lengths.cable_1']) > 0.8 * (FAULT_END_S - FAULT_START_S) * RATE_HZ
    w = run.window(FAULT_START_S + 0.1, FAULT_END_S)
    before = run.window(0.0, FAULT_START_S)
    assert run.pos_var[w].mean() > run.pos_var[before].mean()   # one length fewer


@pytest.mark.parametrize('topic', ['lengths', 'angles'])
def test_missing_joint_degrades_with_larger_covariance(scenario, topic):
    """Cable 1's joint missing from one topic: a pose every sample, covariance larger."""
    run = scenario(yaml=DEFAULT_YAML, faults=[f'dropout {topic} cable_1 '
                                              f'start_s={FAULT_START_S}'])
    print(check_window_nees(run, min_fraction=0.9))
    w = run.window(FAULT_START_S, FAULT_END_S)
    before = run.window(0.0, FAULT_START_S)
    assert run.pos_var[w].mean() > run.pos_var[before].mean()
    # missing is not an error (a rare chi-square false alarm may WARN); on a loaded
    # machine one executor (sim, fusion and collector) can stall for longer than the
    # 0.1 s diagnostics period, and the node then rightly says ERROR, no pose in that
    # period: such a period had no input either (both rates far below the sim's)
    levels = diag_levels(run)
    assert len(levels) > 3, levels
    errors = [(msg, vals) for lvl, msg, vals in levels[3:] if lvl == ERROR]
    assert all(float(vals['lengths_rate_hz']) + float(vals['angles_rate_hz']) < RATE_HZ
               for _, vals in errors), errors
    assert len(errors) <= len(levels[3:]) // 4, levels


@pytest.mark.parametrize('topic, other, mode', [
    ('angles', 'lengths', 'lengths_only'), ('lengths', 'angles', 'angles_only')])
def test_silent_topic_falls_back_to_the_other_sensor(scenario, topic, other, mode):
    """
    One topic silent from 0.8 s on the default robot: nothing until stale, then one kind.

    For ``stale_timeout_s`` (0.2 s here) nothing is published (the pairs cannot
    form and the silence is not yet certain); then every message of the other
    kind is estimated alone, diagnostics say WARN and which topic is silent, and
    the covariance is that of one sensor kind (larger).
    """
    run = scenario(yaml=DEFAULT_YAML, faults=[f'silent {topic} start_s={FAULT_START_S} '
                                              f'end_s={FAULT_END_S}'])
    a = FAULT_START_S + STALE_S + 0.05
    print(check_window_nees(run, a, FAULT_END_S))
    w = run.window(a, FAULT_END_S)
    assert run.pos_var[w].mean() > run.pos_var[run.window(0.0, FAULT_START_S)].mean()
    assert any(lvl == WARN and vals['mode'] == mode and f'cable_{topic} silent' in msg
               for lvl, msg, vals in diag_levels(run)), diag_levels(run)
    after = run.window(FAULT_END_S + 0.05, RUN_END_S)         # fused again
    assert np.count_nonzero(after) > 0


@pytest.mark.parametrize('topic', ['angles', 'lengths'])
def test_silent_topic_on_four_cables_never_confidently_wrong(scenario, topic):
    """
    One topic silent on the 4-cable robot: at most 2 % of poses above NEES 16.27.

    Stricter than the window mean: with honest covariance 0.1 % of the samples
    exceed 16.27.  Lengths only (4 lengths) and angles only (4 angles) each leave
    one redundant measurement, and a twin pose (phi mirrored for lengths, phi +
    pi for angles) can fit about as well; the previous pose, passed as
    ``initial_guess``, must keep the estimate in the right one (fixed for
    angles only in a6a6a0e).  Lengths only: four lengths barely fix phi and the
    cost is far from quadratic in it; the profile-likelihood covariance
    (``estimators._profile_inflation``) covers its valley.
    """
    run = scenario(yaml=FOUR_YAML, faults=[f'silent {topic} start_s={FAULT_START_S}'],
                   run_end_s=FAULT_END_S)
    a = FAULT_START_S + STALE_S + 0.05
    print(check_window_nees(run, a, FAULT_END_S))
    w = run.window(a, FAULT_END_S)
    assert np.mean(run.nees[w] > NEES_BOUND) <= 0.02, run.summary(a, FAULT_END_S)


def test_both_topics_silent_then_back(scenario):
    """Both topics silent for 0.8 s: no pose, ERROR; back: correct poses within 1 s."""
    end = FAULT_START_S + 0.8
    run = scenario(yaml=DEFAULT_YAML, faults=[f'silent lengths start_s={FAULT_START_S} '
                                              f'end_s={end}',
                                              f'silent angles start_s={FAULT_START_S} '
                                              f'end_s={end}'])
    assert np.count_nonzero(run.window(FAULT_START_S, end)) == 0
    levels = diag_levels(run)
    assert any(lvl == ERROR and vals['mode'] == 'none' for lvl, _, vals in levels), levels
    back = run.t[run.t >= end]
    assert back.size and back[0] - end < 1.0
    print(check_window_nees(run, end, RUN_END_S))
    assert levels[-1][0] == OK, levels[-1]
