"""
fusion_node: cable lengths + cable angles in, platform pose with covariance out.

A thin node over the numpy core: JointState -> arrays
(:mod:`cdpm_fk.ros.conversions`), lengths/angles pairing (:mod:`cdpm_fk.ros.pairing`),
:func:`cdpm_fk.estimate`, arrays -> ``PoseWithCovarianceStamped`` stamped with
the measurement time; optional constant-velocity filter
(:mod:`cdpm_fk.core.tracking`) with ``nav_msgs/Odometry``; ``/diagnostics`` at 1 Hz.
Topics, parameters, pairing semantics and diagnostics keys: docs/fusion_node.md.
A spatial robot file (three coordinates) runs the same pipeline with the 6-DOF
pose, its full 6x6 covariance and the 6-DOF filter (docs/ros_spatial.md).

Run: ``ros2 run cdpm_fk fusion_node --ros-args -p geometry_file:=robot.yaml`` or
``python -m cdpm_fk.ros.fusion_node``.
"""

from functools import partial
import math
import struct
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import ROSClock
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.time_source import TimeSource
from sensor_msgs.msg import JointState

from .. import estimate as _core_estimate
from .conversions import (ANGLES, fill_odometry_msg, JointStateParser, LENGTHS,
                          MESSAGE_REJECT_REASONS, PoseMsgWriter, SerializedJointStateReader,
                          VALUE_REJECT_REASONS)
from .fusion_params import declare_and_read, ParameterError, warn_unknown_parameters
from .integrity_alarm import IntegrityAlarm
from ..core import kernels
from ..core.geometry import default_geometry_file, Geometry
from .pairing import ApproximatePairer
from .qos import DIAGNOSTICS_QOS, POSE_QOS, sensor_in_qos
from ..core.spatial_estimators import SPATIAL_METHODS
from ..core.spatial_geometry import SpatialGeometry
from .spinning import make_executor, run_node, spin, usage_text
from ..core.tracking import ConstantVelocityTracker, SpatialConstantVelocityTracker

# make_executor, spin: from cdpm_fk.ros.spinning (kept importable from here)
__all__ = ['FusionNode', 'FusionLogic', 'make_executor', 'spin', 'main']

_KIND_NAMES = ('cable_lengths', 'cable_angles')
_SINGLE_KEYS = ('single.0', 'single.1')          # _warn keys of the one-kind estimates
_monotonic, _perf_counter, _time_ns = time.monotonic, time.perf_counter, time.time_ns
_NS = 1_000_000_000
#: An initial guess older than this is not used to pick the assembly mode [s].
_GUESS_MAX_AGE_S = 1.0
#: tracking: a fit away from the previous pose must fit better by this (chi-square) to win
TRACKING_MARGIN = 9.0
#: False-alarm rate of the core's fault detection (``estimate(false_alarm_rate=...)``).
FALSE_ALARM_RATE = 1e-3
#: A spatial estimate with at least this many angles (six gimbals) gets no initial guess.
_SPATIAL_START_ANGLES = 12
#: After both inputs were stale, the first message waits this long (wall time, at
#: least; ``slop_s`` if longer) for its partner before it is estimated alone [s].
_RESUME_WAIT_MIN_S = 0.005


class _Counters:
    """Monotonic counters of the node (read by diagnostics and tests)."""

    def __init__(self):
        self.received = [0, 0]               # per input topic
        self.accepted = [0, 0]
        self.rejected = {r: 0 for r in MESSAGE_REJECT_REASONS}
        self.rejected_values = {r: 0 for r in VALUE_REJECT_REASONS}
        self.pairs_formed = 0
        self.combined = 0                    # messages holding both kinds
        self.single_kind = 0                 # estimates from one kind (other stale)
        self.late = 0                        # estimates older than the last output
        self.estimates = 0
        self.invalid = 0                     # estimate not valid (unobservable)
        self.estimator_errors = 0
        self.internal_errors = 0             # exceptions caught in the input callback
        self.bad_output = 0                  # non-finite / non-SPD output caught
        self.published = 0
        self.excluded = 0                    # estimates with a measurement excluded
        self.inconsistent = 0
        self.excluded_lengths = None         # per cable counts (set at start-up)
        self.excluded_angles = None
        self.resets = 0
        self.solve_time_s_sum = 0.0
        self.solve_time_s_max = 0.0
        self.solves = 0
        self.alarms = 0                      # integrity alarms raised (WARN)


class FusionLogic:
    """
    Everything of the fusion node but its lifecycle (a mixin of both fusion nodes).

    Shared by :class:`FusionNode` and
    :class:`~cdpm_fk.ros.fusion_lifecycle_node.FusionLifecycleNode`; a mixin
    of an rclpy ``Node`` (it uses the node's parameters, logger, clock,
    publishers and subscriptions).  :meth:`_configure` reads and validates the
    parameters and the robot file; :meth:`_create_outputs` /
    :meth:`_create_inputs` make the publishers / the subscriptions and the
    diagnostics timer; :meth:`_destroy_inputs` / :meth:`_destroy_outputs` undo
    them.
    """

    def _init_fusion(self, *, lengths_topic, angles_topic, pose_topic, odom_topic,
                     diagnostics_topic, sensor_qos, pose_qos, diagnostics_qos, estimate_fn):
        self._topics = {'lengths': lengths_topic, 'angles': angles_topic, 'pose': pose_topic,
                        'odom': odom_topic, 'diagnostics': diagnostics_topic}
        self._sensor_qos_arg = sensor_qos
        self._pose_qos = pose_qos
        self._diagnostics_qos = diagnostics_qos
        self._estimate = estimate_fn or _core_estimate
        self._subs = []
        self._pose_pub = self._odom_pub = self._diag_pub = None
        self._diag_timer = self._hold_timer = None
        self._pose_msg = PoseWithCovarianceStamped()
        self._odom_msg = Odometry()

    def _create_outputs(self, create_publisher):
        """Create the pose, odom and diagnostics publishers with ``create_publisher``."""
        p, t = self.params, self._topics
        self._pose_pub = create_publisher(PoseWithCovarianceStamped, t['pose'], self._pose_qos)
        self._odom_pub = None
        if p.use_filter and p.publish_odom:
            self._odom_pub = create_publisher(Odometry, t['odom'], self._pose_qos)
        self._diag_pub = create_publisher(DiagnosticArray, t['diagnostics'],
                                          self._diagnostics_qos)

    def _create_inputs(self):
        """Subscribe to both inputs and start the diagnostics timer."""
        p, t = self.params, self._topics
        qos_in = (self._sensor_qos_arg if self._sensor_qos_arg is not None
                  else sensor_in_qos(p.qos_depth))
        # raw subscriptions: the serialised JointState, of which the node reads the stamp,
        # names and positions itself (rclpy's message where it does not; _on_serialized)
        self._readers = (SerializedJointStateReader(), SerializedJointStateReader())
        self._subs = [
            self.create_subscription(JointState, t['lengths'],
                                     partial(self._on_serialized, topic=LENGTHS), qos_in,
                                     raw=True),
            self.create_subscription(JointState, t['angles'],
                                     partial(self._on_serialized, topic=ANGLES), qos_in,
                                     raw=True),
        ]
        self._diag_timer = self.create_timer(p.diagnostics_period_s, self._publish_diagnostics)

    def _destroy_inputs(self):
        """Unsubscribe, stop the diagnostics timer, drop a message held for its partner."""
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        for timer in (self._diag_timer, self._hold_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._diag_timer = self._hold_timer = None
        self._held = None

    def _destroy_outputs(self, destroy_publisher):
        """Destroy the publishers with ``destroy_publisher``."""
        for pub in (self._pose_pub, self._odom_pub, self._diag_pub):
            if pub is not None:
                destroy_publisher(pub)
        self._pose_pub = self._odom_pub = self._diag_pub = None

    def resolved_topics(self):
        """Return the resolved (namespaced, remapped) names of the existing topics."""
        out = {}
        if self._subs:
            out['lengths'], out['angles'] = (s.topic_name for s in self._subs)
        for key, pub in (('pose', self._pose_pub), ('odom', self._odom_pub),
                         ('diagnostics', self._diag_pub)):
            if pub is not None:
                out[key] = pub.topic_name
        return out

    def _log_start(self):
        p, r = self.params, self.resolved_topics()
        odom = f' + {r["odom"]!r}' if 'odom' in r else ''
        self.get_logger().info(
            f'fusing {r["lengths"]!r} + {r["angles"]!r} -> {r["pose"]!r}{odom} for '
            f'{self.geometry.n} cables from {self.geometry.source}, frame {self.frame_id!r}, '
            f'slop {p.slop_s * 1e3:.3g} ms, filter {"on" if p.use_filter else "off"}, '
            f'diagnostics on {r["diagnostics"]!r} as {self.diagnostics_name()!r}')

    # ------------------------------------------------------------------ set-up
    def _configure(self):
        """Read and validate the parameters and the robot file; reset all state."""
        p = declare_and_read(self)
        warn_unknown_parameters(self)
        path = p.geometry_file or str(default_geometry_file())
        try:
            g = Geometry.from_yaml(path)
        except ValueError as e:
            raise ParameterError(f'parameter geometry_file: {e}') from None
        spatial = isinstance(g, SpatialGeometry)
        if spatial and p.method not in SPATIAL_METHODS:
            raise ParameterError(f'parameter method: {p.method!r} is not available for the '
                                 f'spatial robot {g.source}; use one of '
                                 f'{", ".join(SPATIAL_METHODS)}')
        if not spatial and g.has_pulleys and p.method != 'fusion':
            raise ParameterError(f'parameter method: {p.method!r} has point anchors only; the '
                                 f'robot file {path} has pulleys: use method fusion')
        self.params = p
        self.geometry = g
        self.spatial = spatial
        self.frame_id = p.frame_id or g.frame_id
        # compile the estimation kernels (first start) or load them from the cache, before
        # any message can arrive: the first estimate then costs no compilation
        seconds = kernels.warmup()
        if spatial:
            seconds += _warm_spatial(g, self._estimate)
        self.get_logger().info(f'estimation kernels ready in {seconds:.1f} s (cache: '
                               f'{kernels.cache_dir() or "none: compiled every start"})')
        self._length_stddev = p.length_stddev if p.length_stddev > 0 else None
        self._angle_stddev = p.angle_stddev if p.angle_stddev > 0 else None
        # the estimator's keyword arguments, the same for every message
        self._estimate_kwargs = dict(length_stddev=self._length_stddev,
                                     angle_stddev=self._angle_stddev, method=p.method)
        if p.method == 'fusion':
            self._estimate_kwargs['guess_margin'] = TRACKING_MARGIN
        # the estimator with numpy's floating-point warnings off (errstate as a decorator:
        # no context object per call)
        self._estimate_quietly = np.errstate(all='ignore')(self._estimate)
        # a kind that is missing from an estimate: all NaN (read-only, shared)
        self._missing = (_read_only_nan(g.n), _read_only_nan(2 * g.n if spatial else g.n))
        self._pose_writer = PoseMsgWriter(self._pose_msg, frame_id=self.frame_id,
                                          fixed_variance=p.fixed_axis_variance)
        self._clock_handle = self.get_clock().handle
        # rclpy's TimeSource of the node, which switches its clock to simulated time
        # (None: unknown, every read goes through the clock)
        ts = getattr(self, '_time_source', None)
        self._time_source_state = ts if (
            isinstance(self.get_clock(), ROSClock) and isinstance(ts, TimeSource)
            and self.get_clock() in getattr(ts, '_associated_clocks', ())) else None
        span = max(float(np.linalg.norm(a - b)) for a in g.anchors for b in g.anchors)
        if spatial:             # point anchors, reels reporting the geometric length
            self.max_length_m = p.max_length_m if p.max_length_m > 0 else 10.0 * span
            min_length_m = 1e-6
        else:
            # plausible lengths as the reels report them (length_scale * l + length_offset)
            self.max_length_m = p.max_length_m if p.max_length_m > 0 else float(
                np.max(g.reported_lengths(np.full(g.n, 10.0 * span))))
            min_length_m = min(1e-6, float(np.min(g.reported_lengths(np.full(g.n, 1e-6)))))
        self._parser = JointStateParser(g.length_joints, g.angle_joints,
                                        min_length_m=min_length_m,
                                        max_length_m=self.max_length_m)
        self._pairer = ApproximatePairer(round(p.slop_s * _NS),
                                         queue_size=p.pairing_queue_size)
        self.tracker = None
        if p.use_filter:
            tracker = SpatialConstantVelocityTracker if spatial else ConstantVelocityTracker
            self.tracker = tracker(
                linear_accel_psd=p.filter_linear_accel_psd,
                angular_accel_psd=p.filter_angular_accel_psd,
                max_gap_s=max(p.stale_timeout_s, 0.1),
                gate_chi2=p.filter_gate_chi2 or None)
        self._future_ns = round(p.future_tolerance_s * _NS)
        self._max_age_ns = round(p.max_stamp_age_s * _NS)
        self._jump_ns = round(p.time_jump_reset_s * _NS)
        self._stale_s = p.stale_timeout_s
        self.counters = _Counters()
        self.counters.excluded_lengths = [0] * g.n
        self.counters.excluded_angles = [0] * g.n
        self._last_stamp_ns = [None, None]       # per input topic
        self._last_out_ns = -1
        self._last_now_ns = 0
        t0 = time.monotonic()
        self._started_s = t0
        self._last_valid_rx_s = [None, None]      # per kind: steady time of last valid data
        self._first_rx_s = None                   # steady time of the first valid data
        self._last_excluded = []                  # names of the last excluded measurements
        self._last_pose = None
        self._last_pose_ns = None
        self._last_est = None                     # (status, chi2, dof, excluded names)
        self._last_invalid_status = None
        self._warned_at = {}
        self._diag_prev = None
        self._held = None          # (kind, stamp_ns, values): waiting for its partner
        self.alarm = IntegrityAlarm(FALSE_ALARM_RATE)
        self._last_alarm = None    # reason of the last integrity alarm

    # ------------------------------------------------------------------ helpers
    def _warn(self, key, text):
        """Log a warning at most once per ``warn_period_s`` per ``key``."""
        now = time.monotonic()
        last = self._warned_at.get(key)
        if last is None or now - last >= self.params.warn_period_s:
            self._warned_at[key] = now
            self.get_logger().warning(text)

    def _warn_due(self, key):
        """Whether :meth:`_warn` would log ``key`` now."""
        last = self._warned_at.get(key)
        return last is None or time.monotonic() - last >= self.params.warn_period_s

    def _reject(self, topic, reason):
        self.counters.rejected[reason] += 1
        self._warn('reject.' + reason, f'{_KIND_NAMES[topic]}: rejected message ({reason}); '
                                       f'{self.counters.rejected[reason]} so far')

    def reset(self, why):
        """Forget pairing queues, stamp ordering, filter state and initial guess."""
        self.counters.resets += 1
        self._release_held()
        self._pairer.reset()
        self._last_stamp_ns = [None, None]
        self._last_out_ns = -1
        self._last_pose = None
        self._last_pose_ns = None
        if self.tracker is not None:
            self.tracker.reset()
        self._warn('reset', f'reset: {why}')

    def _stale(self, kind, now_s):
        last = self._last_valid_rx_s[kind]
        if last is None:    # never seen: stale once the other kind has run alone too long
            first = self._first_rx_s
            return first is None or now_s - first > self._stale_s
        return now_s - last > self._stale_s

    # ------------------------------------------------------------------ input
    def _on_serialized(self, data, topic):
        """Take one serialised JointState of ``topic`` (what the subscriptions deliver)."""
        try:
            try:
                fields = self._readers[topic].read(data)
            except (struct.error, ValueError, UnicodeDecodeError):
                fields = None
            if fields is None:          # what the reader does not read: rclpy's message
                try:
                    msg = deserialize_message(data, JointState)
                except Exception as e:  # noqa: BLE001 - rclpy's error on unreadable bytes
                    return self._unreadable(topic, data, e)
                fields = (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.name,
                          msg.position)
            self._handle_fields(topic, *fields)
        except Exception as e:  # noqa: BLE001 - a bug must not take the node down
            self._internal_error(topic, e)

    def _internal_error(self, topic, error):
        """Count and WARN a message dropped by an exception (not while shutting down)."""
        if not self.context.ok():          # shutting down: the publisher is already gone
            return
        self.counters.internal_errors += 1
        self._warn('internal_error', f'{_KIND_NAMES[topic]}: message dropped by an '
                                     f'internal error: {type(error).__name__}: {error}')

    def _unreadable(self, topic, data, error):
        """Drop bytes that neither the reader nor rclpy read as a JointState (WARN)."""
        self.counters.internal_errors += 1
        why = (str(error).splitlines() or [''])[0]
        self._warn('unreadable', f'{_KIND_NAMES[topic]}: message dropped: {len(data)} bytes '
                                 f'not readable as sensor_msgs/JointState '
                                 f'({type(error).__name__}: {why})')

    def _on_joint_state(self, msg, topic):
        """Take one ``JointState`` message of ``topic``."""
        try:
            stamp = msg.header.stamp
            self._handle_fields(topic, stamp.sec, stamp.nanosec, msg.name, msg.position)
        except Exception as e:  # noqa: BLE001 - a bug must not take the node down
            self._internal_error(topic, e)

    def _now_ns(self):
        """
        Return the node clock's time [ns]: ``get_clock().now().nanoseconds``, cheaper.

        The node's clock is a ROS clock: the system clock (``time.time_ns()``,
        both ``CLOCK_REALTIME``) unless the node's time source drives it
        (``use_sim_time``: the ``/clock`` topic), then read through the clock's
        handle (what ``Clock.now()`` does, without building a ``Time``).
        """
        ts = self._time_source_state
        if ts is not None and not ts.ros_time_is_active:
            return time.time_ns()
        handle = self._clock_handle
        with handle:
            return handle.get_now().nanoseconds

    def _handle_fields(self, topic, sec, nanosec, names, positions):
        """Handle one JointState of ``topic``: its stamp, joint names and positions."""
        c = self.counters
        c.received[topic] += 1
        now_s = _monotonic()
        stamp_ns = sec * _NS + nanosec
        ts = self._time_source_state                 # self._now_ns(), inlined
        now_ns = _time_ns() if ts is not None and not ts.ros_time_is_active else \
            self._now_ns()
        if now_ns:
            if now_ns < self._last_now_ns - self._jump_ns:
                self.reset(f'node clock jumped back by {(self._last_now_ns - now_ns) / _NS:.3f} s')
            self._last_now_ns = now_ns
        if stamp_ns <= 0:
            return self._reject(topic, 'zero_stamp')
        if now_ns:
            if stamp_ns > now_ns + self._future_ns:
                return self._reject(topic, 'future_stamp')
            if self._max_age_ns and stamp_ns < now_ns - self._max_age_ns:
                return self._reject(topic, 'too_old')
        last = self._last_stamp_ns[topic]
        if last is not None and stamp_ns <= last:
            if stamp_ns < last - self._jump_ns:
                self.reset(f'{_KIND_NAMES[topic]} stamps jumped back by '
                           f'{(last - stamp_ns) / _NS:.3f} s')
            else:
                return self._reject(topic, 'out_of_order')
        reject, lengths, arms, value_rejects = self._parser.values(names, positions, topic)
        if value_rejects:
            for reason, k in value_rejects.items():
                c.rejected_values[reason] += k
            self._warn(f'value.{topic}',
                       f'{_KIND_NAMES[topic]}: discarded invalid joint values '
                       f'{dict(value_rejects)} (treated as missing)')
        if reject is not None:
            return self._reject(topic, reject)
        self._last_stamp_ns[topic] = stamp_ns
        c.accepted[topic] += 1
        # both kinds silent until now: a resuming stream's first message waits for its
        # partner instead of being estimated alone (issue 13, item 10)
        first = self._first_rx_s
        last_rx = self._last_valid_rx_s
        resuming = first is not None and self._stale(LENGTHS, now_s) and \
            self._stale(ANGLES, now_s)
        if first is None:
            self._first_rx_s = now_s
        if lengths is not None:
            last_rx[LENGTHS] = now_s
        if arms is not None:
            last_rx[ANGLES] = now_s
        if lengths is not None and arms is not None:
            c.combined += 1
            return self._process(stamp_ns, lengths, arms)
        kind = LENGTHS if lengths is not None else ANGLES
        values = lengths if kind == LENGTHS else arms
        held = self._held
        if held is not None:
            if held[0] != kind and abs(held[1] - stamp_ns) <= self._pairer.slop_ns:
                self._release_held()
                c.pairs_formed += 1
                pair = {kind: values, held[0]: held[2]}
                return self._process(max(stamp_ns, held[1]), pair[LENGTHS], pair[ANGLES])
            self._flush_held()           # not its partner: estimated alone first
        last = last_rx[1 - kind]                     # self._stale(1 - kind, now_s), inlined
        if (now_s - self._first_rx_s if last is None else now_s - last) > self._stale_s:
            if resuming:
                self._held = (kind, stamp_ns, values)
                self._hold_timer = self.create_timer(
                    max(self.params.slop_s, _RESUME_WAIT_MIN_S), self._flush_held)
                return None
            return self._process_single(kind, stamp_ns, lengths, arms)
        try:
            pair = self._pairer.add(kind, stamp_ns, lengths if kind == LENGTHS else arms)
        except ValueError:     # older than the newest of its kind (other topic carried it)
            return self._reject(topic, 'out_of_order')
        if pair is not None:
            c.pairs_formed += 1
            self._process(pair[0], pair[1], pair[2])

    def _process_single(self, kind, stamp_ns, lengths, arms):
        self.counters.single_kind += 1
        key = _SINGLE_KEYS[kind]
        if self._warn_due(key):         # the text is built only when it is logged
            self._warn(key, f'{_KIND_NAMES[1 - kind]}: no valid data for more than '
                            f'{self._stale_s:g} s; estimating from {_KIND_NAMES[kind]} only')
        return self._process(stamp_ns, lengths, arms)

    def _release_held(self):
        if self._hold_timer is not None:
            self.destroy_timer(self._hold_timer)
            self._hold_timer = None
        held, self._held = self._held, None
        return held

    def _flush_held(self):
        """Estimate the held message alone (its partner did not come)."""
        held = self._release_held()
        if held is None:
            return
        kind, stamp_ns, values = held
        try:
            self._process_single(kind, stamp_ns, values if kind == LENGTHS else None,
                                 values if kind == ANGLES else None)
        except Exception as e:  # noqa: BLE001 - as in the input callback
            if self.context.ok():
                self.counters.internal_errors += 1
                self._warn('internal_error', f'held message dropped by an internal error: '
                                             f'{type(e).__name__}: {e}')

    # ------------------------------------------------------------------ estimate
    def _process(self, stamp_ns, lengths, arm_angles):
        c = self.counters
        if stamp_ns <= self._last_out_ns:
            c.late += 1
            return
        g = self.geometry
        spatial = self.spatial
        L = lengths if lengths is not None else self._missing[LENGTHS]
        if arm_angles is None:
            T = self._missing[ANGLES]
        else:
            T = g.joints_to_angles(arm_angles) if spatial else g.arm_to_theta(arm_angles)
        guess = None
        # a spatial fit with the angles of enough cables starts from the loop closure
        # (docs/spatial.md, sect. 4) and needs no guess; lengths only do
        if self._last_pose is not None and \
                stamp_ns - self._last_pose_ns <= _GUESS_MAX_AGE_S * _NS and \
                not (spatial and arm_angles is not None
                     and np.count_nonzero(T == T) >= _SPATIAL_START_ANGLES):
            guess = self._last_pose
        t0 = _perf_counter()
        try:
            est = self._estimate_quietly(g, lengths=L, angles=T, initial_guess=guess,
                                         **self._estimate_kwargs)
        except Exception as e:  # noqa: BLE001 - the node must survive any core failure
            c.estimator_errors += 1
            self._warn('estimator_error', f'estimator failed: {type(e).__name__}: {e}')
            return
        dt = _perf_counter() - t0
        c.solves += 1
        c.solve_time_s_sum += dt
        c.solve_time_s_max = max(c.solve_time_s_max, dt)
        c.estimates += 1
        if not est.valid:
            c.invalid += 1
            self._last_invalid_status = str(est.status)
            self._warn('invalid', f'no pose at t={stamp_ns / _NS:.3f} s: estimate '
                                  f'{est.status} from the data received')
            return
        pose = np.asarray(est.pose, dtype=float)
        cov = np.asarray(est.covariance, dtype=float)
        if not _finite_spd(pose, cov):
            c.bad_output += 1
            self._warn('bad_output', 'estimator returned a non-finite or non-SPD result; '
                                     'not published')
            return
        self._record_estimate(est)
        self._last_pose = pose
        self._last_pose_ns = stamp_ns
        tr = self.tracker
        if tr is not None:
            tr.update(stamp_ns / _NS, pose, cov)
            P6 = tr.covariance
            pose_f = tr.pose
            k = 6 if spatial else 3
            if not _finite_spd(pose_f, P6[:k, :k]) or not np.all(np.isfinite(P6)):
                c.bad_output += 1
                tr.reset()
                return
            pose, cov = pose_f, P6[:k, :k]
        self._last_out_ns = stamp_ns
        self._pose_pub.publish(self._pose_writer.write(stamp_ns, pose, cov))
        c.published += 1
        if self._odom_pub is not None:
            fv = self.params.fixed_axis_variance
            self._odom_pub.publish(fill_odometry_msg(
                self._odom_msg, stamp_ns=stamp_ns, frame_id=self.frame_id,
                child_frame_id=self.params.child_frame_id, pose=pose,
                velocity=tr.velocity, covariance=P6, fixed_variance=fv))

    def _record_estimate(self, est):
        c = self.counters
        status = str(est.status)
        excluded = []
        if status == 'excluded':
            names = self.geometry.names
            el = getattr(est, 'excluded_lengths', None)
            ea = getattr(est, 'excluded_angles', None)
            c.excluded += 1
            for i in np.flatnonzero(el) if el is not None else ():
                c.excluded_lengths[i] += 1
                excluded.append(f'{names[i]} length')
            cables = np.flatnonzero(ea) if ea is not None else ()
            if self.spatial:        # a gimbal's two joints are excluded as one group
                cables = sorted({int(k) // 2 for k in cables})
            for i in cables:
                c.excluded_angles[i] += 1
                excluded.append(f'{names[i]} angle{"s" if self.spatial else ""}')
            self._last_excluded = excluded
            self.get_logger().debug(f'excluded as a gross fault: {", ".join(excluded)}')
        elif status == 'inconsistent':
            c.inconsistent += 1
            self.get_logger().debug(f'measurements inconsistent (chi2 {est.chi2:.1f} for '
                                    f'{est.dof} dof); covariance inflated')
        reason = self.alarm.update(status, excluded)
        if reason is not None:
            c.alarms += 1
            self._last_alarm = reason
            self._warn('integrity', reason)
        self._last_est = (status, float(getattr(est, 'chi2', math.nan)),
                          int(getattr(est, 'dof', 0)), excluded)

    # ------------------------------------------------------------------ diagnostics
    def diagnostics_status(self):
        """Build the node's ``DiagnosticStatus`` for the period since the last call."""
        c = self.counters
        now_s = time.monotonic()
        snap = (now_s, list(c.received), c.published, c.pairs_formed, sum(c.rejected.values()),
                sum(c.rejected_values.values()), list(self._pairer.dropped), c.invalid,
                c.excluded, c.inconsistent, c.single_kind, c.solves, c.solve_time_s_sum,
                c.alarms)
        prev = self._diag_prev or (self._started_s, [0, 0], 0, 0, 0, 0, [0, 0], 0, 0, 0, 0, 0,
                                   0.0, 0)
        self._diag_prev = snap
        period = max(now_s - prev[0], 1e-9)
        rate_in = [(snap[1][k] - prev[1][k]) / period for k in (0, 1)]
        rate_out = (snap[2] - prev[2]) / period
        d_pairs = snap[3] - prev[3]
        d_rej = snap[4] - prev[4]
        d_rej_val = snap[5] - prev[5]
        d_drop = [snap[6][k] - prev[6][k] for k in (0, 1)]
        d_invalid = snap[7] - prev[7]
        d_excl = snap[8] - prev[8]
        d_incons = snap[9] - prev[9]
        d_single = snap[10] - prev[10]
        d_solves = snap[11] - prev[11]
        # no solve in the period: 0 with solves_period = 0 (never nan)
        solve_mean_ms = ((snap[12] - prev[12]) / d_solves * 1e3) if d_solves else 0.0
        d_alarms = snap[13] - prev[13]
        stale = [self._stale(k, now_s) for k in (0, 1)]
        age = [(now_s - t) if t is not None else math.inf for t in self._last_valid_rx_s]

        level, problems = DiagnosticStatus.OK, []

        def raise_to(lvl, text):
            nonlocal level
            level = max(level, lvl)
            problems.append(text)

        published = snap[2] - prev[2]
        if stale[0] and stale[1]:
            raise_to(DiagnosticStatus.ERROR,
                     'no valid cable_lengths or cable_angles data'
                     + (f' for {min(age):.1f} s' if math.isfinite(min(age)) else ' yet'))
        elif published == 0:
            why = (f'estimates {self._last_invalid_status}' if d_invalid
                   else 'waiting for pairs' if not any(stale) else 'no usable data')
            raise_to(DiagnosticStatus.ERROR, f'no pose published in the last {period:.1f} s '
                                             f'({why})')
        elif any(stale):
            k = 0 if stale[0] else 1
            raise_to(DiagnosticStatus.WARN,
                     f'{_KIND_NAMES[k]} silent'
                     + (f' for {age[k]:.1f} s' if math.isfinite(age[k]) else '')
                     + f'; estimating from {_KIND_NAMES[1 - k]} only')
        if d_invalid and published:
            raise_to(DiagnosticStatus.WARN, f'{d_invalid} estimates unobservable')
        # exclusions and failed chi-square tests at the false-alarm rate are expected:
        # WARN only while the integrity alarm holds (see cdpm_fk.ros.integrity_alarm)
        if d_alarms or self.alarm.active():
            raise_to(DiagnosticStatus.WARN, f'integrity: {self._last_alarm} (in the period: '
                                            f'{d_excl} excluded, {d_incons} inconsistent; '
                                            f'last excluded: '
                                            f'{", ".join(self._last_excluded) or "none"})')
        if d_rej or d_rej_val:
            raise_to(DiagnosticStatus.WARN, f'rejected {d_rej} messages and {d_rej_val} '
                                            f'joint values')
        if sum(d_drop) > 0.05 * max(d_pairs, 1) and not any(stale):
            raise_to(DiagnosticStatus.WARN, f'{sum(d_drop)} messages dropped unpaired '
                                            f'(check slop_s and the stamps)')
        if level == DiagnosticStatus.OK:
            message = (f'fusing cable lengths and angles: {rate_out:.0f} poses/s'
                       if d_single == 0 else f'{rate_out:.0f} poses/s')
        else:
            message = '; '.join(problems)

        status = DiagnosticStatus(level=level, name=self.diagnostics_name(),
                                  hardware_id=self.diagnostics_hardware_id(), message=message)
        last = self._last_est or ('none', math.nan, 0, [])
        mode = ('none' if stale[0] and stale[1] else
                'lengths_only' if stale[1] else 'angles_only' if stale[0] else 'fusion')
        values = [
            ('mode', mode),
            ('lengths_rate_hz', f'{rate_in[0]:.1f}'),
            ('angles_rate_hz', f'{rate_in[1]:.1f}'),
            ('pose_rate_hz', f'{rate_out:.1f}'),
            ('lengths_age_s', f'{age[0]:.3f}'),
            ('angles_age_s', f'{age[1]:.3f}'),
            ('messages_received', f'{c.received[0]} {c.received[1]}'),
            ('pairs_formed', str(c.pairs_formed)),
            ('pairs_formed_period', str(d_pairs)),
            ('combined_messages', str(c.combined)),
            ('single_kind_estimates', str(c.single_kind)),
            ('unpaired_dropped_lengths', str(self._pairer.dropped[0])),
            ('unpaired_dropped_angles', str(self._pairer.dropped[1])),
            ('late_dropped', str(c.late)),
            ('poses_published', str(c.published)),
            ('estimates_invalid', str(c.invalid)),
            ('estimator_errors', str(c.estimator_errors)),
            ('internal_errors', str(c.internal_errors)),
            ('bad_output_caught', str(c.bad_output)),
            ('last_status', last[0]),
            ('chi2', f'{last[1]:.3f}'),
            ('dof', str(last[2])),
            ('excluded_estimates', str(c.excluded)),
            ('inconsistent_estimates', str(c.inconsistent)),
            ('excluded_last', ', '.join(self._last_excluded) or 'none'),
        ]
        for i, name in enumerate(self.geometry.names):
            values.append((f'excluded_lengths.{name}', str(c.excluded_lengths[i])))
            values.append((f'excluded_angles.{name}', str(c.excluded_angles[i])))
        values += [(f'rejected.{r}', str(k)) for r, k in c.rejected.items()]
        values += [(f'rejected_values.{r}', str(k)) for r, k in c.rejected_values.items()]
        values += [
            ('integrity_alarm', 'active' if self.alarm.active() else 'none'),
            ('integrity_alarms', str(c.alarms)),
            ('integrity_window', f'{self.alarm.events} of {self.alarm.estimates}'),
            ('solves_period', str(d_solves)),
            ('solve_time_ms_mean', f'{solve_mean_ms:.3f}'),
            ('solve_time_ms_max', f'{c.solve_time_s_max * 1e3:.3f}'),
            ('resets', str(c.resets)),
            ('filter', 'on' if self.tracker is not None else 'off'),
        ]
        if self.tracker is not None:
            values.append(('filter_nis', f'{self.tracker.nis:.3f}'))
        status.values = [KeyValue(key=k, value=v) for k, v in values]
        return status

    def diagnostics_name(self):
        """Return the status name: ``/robot2/fusion_node: pose estimate`` (fully qualified)."""
        return f'{self.get_fully_qualified_name()}: pose estimate'

    def diagnostics_hardware_id(self):
        """Return the ``hardware_id``: the fully qualified node name and the robot file."""
        return f'{self.get_fully_qualified_name()} {self.geometry.source or "cdpm"}'

    def _publish_diagnostics(self):
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.diagnostics_status()]
        self._diag_pub.publish(msg)


class FusionNode(FusionLogic, Node):
    """
    Fuse cable lengths and cable angles into the platform pose.

    Parameters
    ----------
    node_name : str
    lengths_topic, angles_topic : str
        Inputs (``sensor_msgs/JointState``).
    pose_topic, odom_topic, diagnostics_topic : str
        Outputs.
    sensor_qos : QoSProfile, optional
        Input QoS; default sensor data (best effort) with depth ``qos_depth``.
    pose_qos, diagnostics_qos : QoSProfile
    estimate_fn : callable, optional
        Replaces :func:`cdpm_fk.estimate` (same signature); for tests.
    **node_kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``namespace``,
        ``parameter_overrides``, ...).

    Raises
    ------
    ParameterError
        Invalid parameter or geometry file; one line naming the parameter or
        the file, cable and key.  The node is destroyed before raising.

    """

    def __init__(self, node_name='fusion_node', *, lengths_topic='cable_lengths',
                 angles_topic='cable_angles', pose_topic='pose', odom_topic='odom',
                 diagnostics_topic='/diagnostics', sensor_qos=None, pose_qos=POSE_QOS,
                 diagnostics_qos=DIAGNOSTICS_QOS, estimate_fn=None, **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        self._init_fusion(lengths_topic=lengths_topic, angles_topic=angles_topic,
                          pose_topic=pose_topic, odom_topic=odom_topic,
                          diagnostics_topic=diagnostics_topic, sensor_qos=sensor_qos,
                          pose_qos=pose_qos, diagnostics_qos=diagnostics_qos,
                          estimate_fn=estimate_fn)
        try:
            self._configure()
        except ParameterError:
            self.destroy_node()
            raise
        self._create_outputs(self.create_publisher)
        self._create_inputs()
        self._log_start()


def _warm_spatial(geometry, estimate_fn):
    """
    Compile or load the spatial estimation kernels on ``geometry``; return the seconds.

    One estimate of each kind the node runs (both kinds, lengths only, angles
    only) at the centre of the workspace (else of the anchors), untilted.
    """
    t0 = time.perf_counter()
    g = geometry
    centre = (np.array(g.workspace, dtype=float).mean(axis=1) if g.workspace is not None
              else g.anchors.mean(axis=0))
    pose = np.concatenate([centre, [0.0, 0.0, 0.0, 1.0]])
    rho, ang = g.inverse_kinematics(pose)
    nan_l, nan_a = np.full(g.n, np.nan), np.full(2 * g.n, np.nan)
    with np.errstate(all='ignore'):
        for L, A in ((rho, ang), (rho, nan_a), (nan_l, ang)):
            try:
                estimate_fn(g, lengths=L, angles=A, initial_guess=pose)
            except Exception:  # noqa: BLE001 - a test's estimate_fn may refuse; not fatal
                pass
    return time.perf_counter() - t0


def _read_only_nan(n):
    """Return a read-only array of ``n`` NaN."""
    a = np.full(n, np.nan)
    a.setflags(write=False)
    return a


def _finite_spd(pose, cov):
    """
    Check that ``pose`` is finite and ``cov`` finite, symmetric and positive definite.

    Planar ``pose`` (3,), ``cov`` (3, 3): pure Python on 12 floats (an order of
    magnitude cheaper than numpy here): symmetry to 1e-9 relative, then
    positive pivots of the Cholesky factorisation (Schur complements).
    Spatial ``pose`` (7,), ``cov`` (6, 6): the same checks with numpy (one
    sum for finiteness, numpy's Cholesky factorisation), and a unit quaternion.
    """
    if len(pose) != 3:
        return _finite_spd_spatial(pose, cov)
    p = pose.tolist()
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = cov.tolist()
    values = (*p, a00, a01, a02, a10, a11, a12, a20, a21, a22)
    # a finite sum has only finite terms (a NaN or an infinity makes it NaN or infinite);
    # a sum that overflowed is decided term by term
    if not math.isfinite(sum(values)) and not all(map(math.isfinite, values)):
        return False
    tol = 1e-9 * (abs(a00) + abs(a11) + abs(a22))
    if abs(a01 - a10) > tol or abs(a02 - a20) > tol or abs(a12 - a21) > tol:
        return False
    if not a00 > 0.0:
        return False
    d1 = a11 - a01 * a01 / a00                 # pivots of the Cholesky factorisation
    if not d1 > 0.0:
        return False
    s12 = a12 - a01 * a02 / a00
    d2 = a22 - a02 * a02 / a00 - s12 * s12 / d1
    return d2 > 0.0


def _finite_spd_spatial(pose, cov):
    """:func:`_finite_spd` of a spatial pose (7,) and covariance (6, 6)."""
    # one sum is non-finite iff an entry is (inf - inf and NaN give NaN; an overflow of
    # entries beyond 1e300 is refused as well)
    if not math.isfinite(float(pose.sum()) + float(cov.sum())):
        return False
    q = pose[3:].tolist()
    if abs(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] - 1.0) > 1e-6:
        return False
    c = cov.tolist()
    tol = 1e-9 * sum(abs(c[i][i]) for i in range(6))
    for i in range(1, 6):
        ci = c[i]
        for j in range(i):
            if abs(ci[j] - c[j][i]) > tol:
                return False
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return False
    return True


def _help():
    from .fusion_params import PARAMETERS
    return usage_text('fusion_node', __doc__.split('\n\n')[0],
                      [(sp.name, sp.default, sp.description) for sp in PARAMETERS])


def main(args=None):
    """
    Console script ``fusion_node``; returns the exit code.

    0 after SIGINT/SIGTERM or ``--help``, 2 (:data:`~cdpm_fk.ros.spinning.EXIT_USAGE`)
    for a bad parameter, robot file or command line.
    """
    return run_node(FusionNode, name='fusion_node', args=args, errors=(ParameterError,),
                    help_text=_help, warmup=kernels.warmup)


if __name__ == '__main__':
    sys.exit(main())
