"""
Accuracy monitor: the fused pose against the simulator's ground truth.

Subscribes to ``ground_truth`` (geometry_msgs/PoseStamped) and ``pose``
(geometry_msgs/PoseWithCovarianceStamped), matches them by stamp and keeps
running statistics: RMS position and orientation error, NEES and the share of
errors inside the 95 % covariance ellipsoid, latency (receipt - stamp) and the
Cramer-Rao bound at the true poses.  With ``baselines`` it also subscribes to
``cable_lengths`` / ``cable_angles`` and runs the core's lengths-only and
angles-only estimators on the same data, for comparison.

Logs (ROS logger, INFO) one live line per ``print_period_s`` (while no pose is
matched yet: "waiting ..." once, then at most every ``WAITING_REPEAT_S``) and
the summary table on exit (SIGINT/SIGTERM), writes the summary as JSON to
``summary_file`` if set, and publishes its figures on ``/diagnostics``.

The statistics (:class:`AccuracyStats`, :class:`StampMatcher`,
:func:`format_summary`) are plain Python/numpy, tested without spinning.

A spatial robot file (three coordinates) is compared in 6 DOF: the error is
``(t_hat - t, log(R_hat R^T))``, the position difference and the rotation
vector of the fixed-axis difference (docs/spatial.md, sect. 1), against the
full 6x6 covariance of the pose message; NEES has 6 degrees of freedom.

"""

import bisect
from collections import deque
import json
import math
import sys
import time

import numpy as np

from ..core import kernels
from ..core.geometry import default_geometry_file, Geometry, wrap_angle
from ..core.spatial_geometry import rotation_error, SpatialGeometry

__all__ = ['AccuracyStats', 'StampMatcher', 'format_summary', 'format_live',
           'CHI2_95_3DOF', 'CHI2_95_6DOF', 'pose_error', 'AccuracyMonitor', 'main']

NODE_NAME = 'accuracy_monitor'
#: While no pose is matched, the "waiting" line is repeated at most this often [s].
WAITING_REPEAT_S = 30.0
#: 95 % quantile of the chi-square distribution with 3 degrees of freedom.
CHI2_95_3DOF = 7.814727903251178
#: 95 % quantile of the chi-square distribution with 6 degrees of freedom.
CHI2_95_6DOF = 12.591587243743977
#: Index of (x, y, yaw) in the 6x6 ROS pose covariance (x, y, z, rot x, rot y, rot z).
_XYYAW = [0, 1, 5]
BASELINE_LABELS = {'fused': 'fused (fusion_node)', 'lengths': 'lengths only (core)',
                   'angles': 'angles only (core)', 'fusion': 'fusion (core)',
                   'paper': 'paper Sect. 5.2 (core)',
                   'three_components': 'three components (core)'}


# ------------------------------------------------------------------ pure parts
def pose_error(pose, true_pose):
    """
    Error of pose estimates against the truth, in the convention of their covariance.

    Parameters
    ----------
    pose, true_pose : array_like, shape (N, 3) or (N, 7)
        Planar ``(x, y, phi)`` or spatial ``[x, y, z, qx, qy, qz, qw]``.

    Returns
    -------
    ndarray, shape (N, 3) or (N, 6)
        Planar ``(dx, dy, wrap(dphi))`` [m, m, rad]; spatial
        ``(t_hat - t, log(R_hat R^T))`` [m, rad], the rotation error about the
        fixed base axes.

    """
    x = np.asarray(pose, dtype=float)
    xt = np.asarray(true_pose, dtype=float)
    if x.shape[-1] == 7:
        return np.concatenate([x[..., :3] - xt[..., :3], rotation_error(x[..., 3:],
                                                                        xt[..., 3:])], -1)
    e = x - xt
    e[..., 2] = wrap_angle(e[..., 2])
    return e


class AccuracyStats:
    r"""
    Running error statistics of one estimator against ground truth.

    Errors ``e = (x - x_true, y - y_true, wrap(phi - phi_true))`` [m, m, rad];
    for spatial poses (7-vectors) ``e = (t_hat - t, log(R_hat R^T))`` (6,), the
    position RMS over x, y, z, the orientation RMS of the rotation angle
    ``|log(R_hat R^T)|``, NEES with 6 degrees of freedom (:func:`pose_error`).

    .. math::
        \mathrm{RMS}_{pos} = \sqrt{\tfrac1N \sum (e_x^2 + e_y^2)}, \quad
        \mathrm{NEES} = e^T P^{-1} e \;(\text{expected } 3), \quad
        \mathrm{cov}_{95} = \tfrac1N \#\{\mathrm{NEES} \le \chi^2_{3, 0.95}\}

    The bound columns average the Cramer-Rao covariance ``B`` over the same
    samples: ``sqrt(mean(B_xx + B_yy))`` [m] and ``sqrt(mean(B_phiphi))`` [rad],
    directly comparable with the two RMS values.

    Parameters
    ----------
    latency_window : int
        Latencies kept for the percentiles (the most recent ones).

    """

    def __init__(self, *, latency_window=100_000):
        self.n = 0
        self._sq_pos = 0.0
        self._sq_phi = 0.0
        self._max_pos = 0.0
        self._nees_sum = 0.0
        self._nees_n = 0
        self._inside95 = 0
        self._bound_pos = 0.0
        self._bound_phi = 0.0
        self._bound_n = 0
        self.invalid = 0
        self.dof = None                 # 3 (planar) or 6 (spatial), from the first rows
        self.latencies_s = deque(maxlen=latency_window)

    def add(self, pose, true_pose, covariance=None, *, bound=None, latency_s=None):
        """
        Add matched samples.

        Parameters
        ----------
        pose : array_like, shape (3,) or (N, 3) [m, m, rad], or (7,) / (N, 7)
            Estimates; rows with a non-finite value count as ``invalid``.
        true_pose : array_like, shape like ``pose``
            Ground truth at the same stamps.
        covariance : array_like, shape (3, 3) or (N, 3, 3), optional
            Covariance of the estimates [m^2, m rad, rad^2]; without it no NEES.
            Spatial: (6, 6) / (N, 6, 6) over ``(x, y, z, rot X, rot Y, rot Z)``.
        bound : array_like, shape like ``covariance``, optional
            Cramer-Rao covariance at the true poses; non-finite rows are skipped.
        latency_s : float or array_like, shape (N,) [s], optional
            Receipt time minus stamp of each estimate.

        """
        x = np.atleast_2d(np.asarray(pose, dtype=float))
        xt = np.atleast_2d(np.asarray(true_pose, dtype=float))
        ok = np.all(np.isfinite(x), axis=1)
        self.invalid += int(np.count_nonzero(~ok))
        k = 6 if x.shape[1] == 7 else 3
        if self.dof is None:
            self.dof = k
        elif self.dof != k:
            raise ValueError(f'pose: {x.shape[1]} columns; this estimator had '
                             f'{7 if self.dof == 6 else 3}')
        e = pose_error(x[ok], xt[ok])
        self.n += int(ok.sum())
        npos = 3 if k == 6 else 2
        sq = np.sum(e[:, :npos] ** 2, axis=1)
        self._sq_pos += float(sq.sum())
        self._sq_phi += float((e[:, npos:] ** 2).sum())
        if sq.size:
            self._max_pos = max(self._max_pos, float(np.sqrt(sq.max())))
        if covariance is not None:
            P = np.asarray(covariance, dtype=float).reshape(-1, k, k)[ok]
            good = np.all(np.isfinite(P), axis=(1, 2))
            if good.any():
                try:
                    # NEES = e^T P^-1 e through a Cholesky solve
                    C = np.linalg.cholesky(P[good])
                    z = np.linalg.solve(C, e[good][..., None])[..., 0]
                    nees = np.einsum('ij,ij->i', z, z)
                except np.linalg.LinAlgError:
                    nees = np.array([self._nees_one(Pi, ei) for Pi, ei in
                                     zip(P[good], e[good])])
                nees = nees[np.isfinite(nees)]
                self._nees_sum += float(nees.sum())
                self._nees_n += nees.size
                self._inside95 += int(np.count_nonzero(
                    nees <= (CHI2_95_6DOF if k == 6 else CHI2_95_3DOF)))
        if bound is not None:
            B = np.asarray(bound, dtype=float).reshape(-1, k, k)[ok]
            good = np.all(np.isfinite(B), axis=(1, 2))
            d = np.diagonal(B[good], axis1=1, axis2=2)
            self._bound_pos += float(d[:, :npos].sum())
            self._bound_phi += float(d[:, npos:].sum())
            self._bound_n += int(good.sum())
        if latency_s is not None:
            self.latencies_s.extend(np.atleast_1d(np.asarray(latency_s, dtype=float))[ok])

    @staticmethod
    def _nees_one(P, e):
        try:
            return float(e @ np.linalg.solve(P, e))
        except np.linalg.LinAlgError:
            return math.nan

    def summary(self):
        """
        Return the figures so far as a dict of floats (NaN where undefined).

        Keys: ``n``, ``invalid``, ``position_rms_m``, ``position_max_m``,
        ``orientation_rms_rad``, ``nees_mean``, ``nees_n``, ``coverage95``,
        ``bound_position_rms_m``, ``bound_orientation_rms_rad``,
        ``latency_p50_s``, ``latency_p95_s``, ``latency_max_s``, ``dof`` (3
        planar, 6 spatial: the expected NEES).

        """
        nan = math.nan
        lat = np.array(self.latencies_s) if self.latencies_s else None
        return {
            'n': self.n,
            'invalid': self.invalid,
            'position_rms_m': math.sqrt(self._sq_pos / self.n) if self.n else nan,
            'position_max_m': self._max_pos if self.n else nan,
            'orientation_rms_rad': math.sqrt(self._sq_phi / self.n) if self.n else nan,
            'nees_mean': self._nees_sum / self._nees_n if self._nees_n else nan,
            'nees_n': self._nees_n,
            'coverage95': self._inside95 / self._nees_n if self._nees_n else nan,
            'bound_position_rms_m': (math.sqrt(self._bound_pos / self._bound_n)
                                     if self._bound_n else nan),
            'bound_orientation_rms_rad': (math.sqrt(self._bound_phi / self._bound_n)
                                          if self._bound_n else nan),
            'latency_p50_s': float(np.percentile(lat, 50)) if lat is not None else nan,
            'latency_p95_s': float(np.percentile(lat, 95)) if lat is not None else nan,
            'latency_max_s': float(lat.max()) if lat is not None else nan,
            'dof': self.dof or 3,
        }


class StampMatcher:
    """
    Pair items of two streams by stamp, in either arrival order.

    ``a`` items wait for a ``b`` item within ``tolerance_ns`` of their stamp and
    vice versa; the nearest stamp wins.  Items older than ``max_age_ns``
    (relative to the newest stamp seen) are dropped and counted as unmatched.

    Parameters
    ----------
    tolerance_ns : int [ns]
    max_age_ns : int [ns]

    """

    def __init__(self, *, tolerance_ns=1_000_000, max_age_ns=5_000_000_000):
        self.tolerance_ns = int(tolerance_ns)
        self.max_age_ns = int(max_age_ns)
        self._stamps = {'a': [], 'b': []}       # sorted stamps
        self._items = {'a': {}, 'b': {}}        # stamp -> item
        self.dropped = {'a': 0, 'b': 0}
        self._newest = None

    def add_a(self, stamp_ns, item):
        """Add to stream a; return ``(a_item, b_item)`` if it matched, else None."""
        return self._add('a', 'b', stamp_ns, item)

    def add_b(self, stamp_ns, item):
        """Add to stream b; return ``(a_item, b_item)`` if it matched, else None."""
        pair = self._add('b', 'a', stamp_ns, item)
        return None if pair is None else (pair[1], pair[0])

    def _add(self, mine, other, t, item):
        t = int(t)
        self._newest = t if self._newest is None else max(self._newest, t)
        self._expire()
        stamps = self._stamps[other]
        k = bisect.bisect_left(stamps, t)
        best = None
        for j in (k - 1, k):
            if 0 <= j < len(stamps) and abs(stamps[j] - t) <= self.tolerance_ns and (
                    best is None or abs(stamps[j] - t) < abs(stamps[best] - t)):
                best = j
        if best is not None:
            ts = stamps.pop(best)
            return item, self._items[other].pop(ts)
        if t in self._items[mine]:              # duplicate stamp: keep the newer item
            self._items[mine][t] = item
        else:
            bisect.insort(self._stamps[mine], t)
            self._items[mine][t] = item
        return None

    def _expire(self):
        limit = self._newest - self.max_age_ns
        for key in ('a', 'b'):
            stamps = self._stamps[key]
            k = bisect.bisect_left(stamps, limit)
            for ts in stamps[:k]:
                del self._items[key][ts]
            self.dropped[key] += k
            del stamps[:k]

    def pending(self, key):
        """Count the items of stream ``key`` ('a' or 'b') waiting for a partner."""
        return len(self._stamps[key])


def _cm(x):
    return f'{100.0 * x:.2f}' if math.isfinite(x) else '-'


def _deg(x):
    return f'{math.degrees(x):.2f}' if math.isfinite(x) else '-'


def _f(x, fmt):
    return format(x, fmt) if isinstance(x, (int, float)) and math.isfinite(x) else '-'


def format_live(elapsed_s, summary):
    """One status line: fused RMS vs bound, NEES, coverage, latency, baselines."""
    fused = summary.get('fused', {})
    if not fused.get('n'):
        return f't={elapsed_s:6.1f} s  waiting for matched pose/ground_truth pairs'
    line = (f't={elapsed_s:6.1f} s  poses {fused["n"]:6d}  '
            f'pos RMS {_cm(fused["position_rms_m"])} cm '
            f'(bound {_cm(fused["bound_position_rms_m"])})  '
            f'{"phi" if fused.get("dof", 3) == 3 else "rot"} RMS '
            f'{_deg(fused["orientation_rms_rad"])} deg '
            f'(bound {_deg(fused["bound_orientation_rms_rad"])})  '
            f'NEES {_f(fused["nees_mean"], ".2f")}  '
            f'in95 {_f(100.0 * fused["coverage95"], ".1f")}%  '
            f'latency p50 {_f(1e3 * fused["latency_p50_s"], ".2f")} ms')
    for name, s in summary.get('baselines', {}).items():
        line += f'  | {name} {_cm(s["position_rms_m"])} cm'
    return line


def format_summary(summary):
    """
    Format the final table of a summary dict (as written to ``summary_file``).

    Parameters
    ----------
    summary : dict
        ``{'fused': stats, 'baselines': {method: stats}, 'duration_s': float,
        'unmatched_poses': int, ...}`` with ``stats`` from :meth:`AccuracyStats.summary`.

    Returns
    -------
    str

    """
    rows = [('fused', summary.get('fused', {}))] + list(summary.get('baselines', {}).items())
    dof = summary.get('fused', {}).get('dof', 3)
    rot = 'phi RMS [deg]' if dof == 3 else 'rot RMS [deg]'
    head = (f'{"estimator":<26} {"samples":>7} {"pos RMS [cm]":>12} {"bound [cm]":>10} '
            f'{rot:>13} {"bound [deg]":>11} {"NEES":>6} {"in 95%":>7}')
    lines = [head, '-' * len(head)]
    for name, s in rows:
        if not s:
            continue
        lines.append(
            f'{BASELINE_LABELS.get(name, name):<26} {s["n"]:>7d} '
            f'{_cm(s["position_rms_m"]):>12} {_cm(s["bound_position_rms_m"]):>10} '
            f'{_deg(s["orientation_rms_rad"]):>13} {_deg(s["bound_orientation_rms_rad"]):>11} '
            f'{_f(s["nees_mean"], ".2f"):>6} {_f(100.0 * s["coverage95"], ".1f"):>6}%')
    fused = summary.get('fused', {})
    if fused.get('n'):
        lines.append(f'latency of the fused pose (receipt - stamp): '
                     f'p50 {_f(1e3 * fused["latency_p50_s"], ".2f")} ms, '
                     f'p95 {_f(1e3 * fused["latency_p95_s"], ".2f")} ms, '
                     f'max {_f(1e3 * fused["latency_max_s"], ".2f")} ms')
    if 'truth_received' in summary:
        lines.append(f'{fused.get("n", 0)} fused poses matched of '
                     f'{summary.get("truth_since_first_match", 0)} ground-truth samples '
                     f'from the first match on ({summary["truth_received"]} in all); '
                     f'{summary.get("unmatched_poses", 0)} pose(s) without ground truth'
                     + (f' ({summary["poses_before_truth"]} more before the first ground '
                        f'truth, not counted)' if summary.get('poses_before_truth') else ''))
    if dof == 6:
        lines.append('6 DOF: pos RMS over x, y, z; rot RMS of the rotation angle of '
                     'R_hat R^T (fixed axes); NEES over (x, y, z, rot X, rot Y, rot Z)')
    lines.append(f'bound = Cramer-Rao bound at the true poses for the measurements used; '
                 f'NEES expected {dof:.2f}, in 95% expected 95.0 %')
    return '\n'.join(lines)


# ------------------------------------------------------------------- ROS glue
try:  # the pure parts above stay importable without rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from rclpy.exceptions import ParameterException
    from rclpy.node import Node
    from rcl_interfaces.msg import ParameterDescriptor
    from sensor_msgs.msg import JointState

    from .fusion_params import warn_unknown_parameters
    from .qos import DIAGNOSTICS_QOS, MONITOR_IN_QOS, MONITOR_SENSOR_QOS
    from .spinning import run_node, usage_text

except ImportError:  # pragma: no cover - rclpy missing: only the pure parts work
    Node = object


def _stamp_ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _yaw(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


READ_ONLY = True       # every parameter is read once at start-up (tools/params_doc)
PARAMETERS = {
    'geometry_file': ('', 'Robot YAML for the bound and the baselines; empty = default.'),
    'length_stddev_m': (-1.0, 'Length stddev for the bound and baselines [m]; < 0 = YAML.'),
    'angle_stddev_rad': (-1.0, 'Angle stddev for the bound and baselines [rad]; < 0 = YAML.'),
    'match_tolerance_s': (0.002, 'Largest stamp difference of a pose/ground_truth pair [s].'),
    'sensor_match_tolerance_s': (0.005, 'Largest stamp difference of a lengths/angles pair '
                                        'for the baselines [s].'),
    'baselines': (['lengths', 'angles'], 'Core methods run on the sensor topics for '
                                         'comparison (lengths, angles, paper, ...).'),
    'print_period_s': (1.0, 'Period of the live log line (INFO) [s]; 0 = none.'),
    'diagnostics_period_s': (1.0, 'Period of /diagnostics [s].'),
    'summary_file': ('', 'Write the final summary as JSON here on exit; empty = no file.'),
}


class AccuracyMonitor(Node):
    """
    Compare ``pose`` with ``ground_truth``; see the module docstring.

    Parameters
    ----------
    node_name : str
    pose_topic, truth_topic, lengths_topic, angles_topic : str
    **kwargs
        Passed to :class:`rclpy.node.Node`.

    """

    def __init__(self, *, node_name=NODE_NAME, pose_topic='pose', truth_topic='ground_truth',
                 lengths_topic='cable_lengths', angles_topic='cable_angles', **kwargs):
        super().__init__(node_name, **kwargs)
        p = {}
        for name, (default, text) in PARAMETERS.items():
            dyn = isinstance(default, float)
            p[name] = self.declare_parameter(
                name, default, ParameterDescriptor(description=text, dynamic_typing=dyn,
                                                   read_only=True)).value
        warn_unknown_parameters(self)
        self.geometry = Geometry.from_yaml(p['geometry_file'] or default_geometry_file())
        g = self.geometry
        self.spatial = isinstance(g, SpatialGeometry)
        self.length_stddev = self._stddev(p['length_stddev_m'], g.length_stddev,
                                          'length_stddev_m')
        self.angle_stddev = self._stddev(p['angle_stddev_rad'], g.angle_stddev,
                                         'angle_stddev_rad')
        tol = self._positive(p['match_tolerance_s'], 'match_tolerance_s')
        self.print_period_s = self._positive(p['print_period_s'], 'print_period_s', zero=True)
        self.summary_file = p['summary_file']
        try:
            from .. import cramer_rao_bound, estimate
            self._crlb, self._estimate = cramer_rao_bound, estimate
        except ImportError as e:
            self._crlb = self._estimate = None
            self.get_logger().warn(f'cdpm_fk estimators not available ({e}): '
                                   f'no bound, no baselines')
        methods = [m for m in p['baselines'] if m]
        known = (('lengths', 'angles', 'fusion') if self.spatial else
                 ('lengths', 'angles', 'three_components', 'paper', 'fusion'))
        for m in methods:
            if m not in known:
                raise ValueError(f'parameter baselines: unknown method {m!r} '
                                 f'(known: {", ".join(known)})')
        if self._estimate is None:
            methods = []
        if not self.spatial and self.geometry.has_pulleys:
            # the paper's closed forms have point anchors: with pulleys the one-sensor
            # baselines are the maximum likelihood of that sensor alone ('fusion')
            dropped = [m for m in methods if m in ('three_components', 'paper')]
            if dropped:
                self.get_logger().warn(f'baselines {dropped}: point anchors only, the robot '
                                       f'file has pulleys; left out')
            methods = [m for m in methods if m not in dropped]
        self.stats = {'fused': AccuracyStats()}
        self.stats.update({m: AccuracyStats() for m in methods})
        self.methods = methods
        self._fused = StampMatcher(tolerance_ns=int(tol * 1e9))          # a: pose, b: truth
        self._truth_for_sensors = StampMatcher(tolerance_ns=int(tol * 1e9))
        tol_sensors = self._positive(p['sensor_match_tolerance_s'], 'sensor_match_tolerance_s')
        self._sensors = StampMatcher(tolerance_ns=int(tol_sensors * 1e9))  # a: len, b: angles
        self._rows_fused = []       # (pose, cov3, true_pose, latency_s)
        self._rows_base = []        # (lengths, theta, true_pose)
        self._t_start_ns = self.get_clock().now().nanoseconds
        self._waiting_logged_s = None
        self._matched_since = 0
        self._first_truth_ns = None
        self.truth_received = 0
        self.poses_before_truth = 0
        self._first_match_ns = None
        self.truth_since_first_match = 0
        self.create_subscription(PoseWithCovarianceStamped, pose_topic, self._on_pose,
                                 MONITOR_IN_QOS)
        self.create_subscription(PoseStamped, truth_topic, self._on_truth,
                                 MONITOR_IN_QOS)
        if methods:
            self.create_subscription(JointState, lengths_topic,
                                     lambda m: self._on_joints('lengths', m), MONITOR_SENSOR_QOS)
            self.create_subscription(JointState, angles_topic,
                                     lambda m: self._on_joints('angles', m), MONITOR_SENSOR_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        diag_period = self._positive(p['diagnostics_period_s'], 'diagnostics_period_s')
        self.create_timer(diag_period, self._on_diagnostics)
        self.create_timer(0.25, self.flush)
        if self.print_period_s > 0:
            self.create_timer(self.print_period_s, self._on_print)
        subs = ' + '.join(repr(sub.topic_name) for sub in self.subscriptions)
        self.get_logger().info(f'comparing {subs} (resolved names) on {g.n} cables from '
                               f'{g.source}; diagnostics on {self._diag_pub.topic_name!r}')

    # ------------------------------------------------------------ parameters
    @staticmethod
    def _positive(value, name, zero=False):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value) or value < 0 or (value == 0 and not zero):
            kind = 'non-negative' if zero else 'positive'
            raise ValueError(f'parameter {name}: must be a {kind} number, got {value!r}')
        return float(value)

    def _stddev(self, value, yaml_value, name):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value):
            raise ValueError(f'parameter {name}: expected a number, got {value!r}')
        if value == 0:
            raise ValueError(f'parameter {name}: 0 gives no bound; use < 0 for the YAML value')
        if value < 0:
            return np.array(yaml_value, dtype=float)
        return np.full(np.shape(yaml_value), float(value))

    # ------------------------------------------------------------- callbacks
    def _on_truth(self, msg):
        t = _stamp_ns(msg.header.stamp)
        self.truth_received += 1
        if self._first_truth_ns is None:
            self._first_truth_ns = self.get_clock().now().nanoseconds
        pose = self._pose(msg.pose)
        started = self._first_match_ns is not None
        pair = self._fused.add_b(t, pose)
        if pair is not None:
            self._rows_fused.append(pair[0] + (pose,))
            if not started:
                self._start_counting(t)
        if started and t >= self._first_match_ns:
            self.truth_since_first_match += 1
        if self.methods:
            pair = self._truth_for_sensors.add_b(t, pose)
            if pair is not None:
                self._rows_base.append(pair[0] + (pose,))

    def _on_pose(self, msg):
        if self._first_truth_ns is None:
            # before the first ground truth (e.g. still discovering the simulator): no
            # partner will come, so these are counted apart, not as unmatched
            self.poses_before_truth += 1
            return
        now_ns = self.get_clock().now().nanoseconds
        t = _stamp_ns(msg.header.stamp)
        c = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        if not self.spatial:
            c = c[np.ix_(_XYYAW, _XYYAW)]
        pose = self._pose(msg.pose.pose)
        pair = self._fused.add_a(t, (pose, c, (now_ns - t) * 1e-9))
        if pair is not None:
            self._rows_fused.append(pair[0] + (pair[1],))
            if self._first_match_ns is None:
                self._start_counting(t)

    def _pose(self, p):
        """``(x, y, phi)`` of a Pose message, or ``(x, y, z, qx, qy, qz, qw)`` (spatial)."""
        if self.spatial:
            o = p.orientation
            return (p.position.x, p.position.y, p.position.z, o.x, o.y, o.z, o.w)
        return (p.position.x, p.position.y, _yaw(p.orientation))

    def _start_counting(self, t):
        """First matched pair at stamp ``t``: count ground truth from there on."""
        self._first_match_ns = t
        # this one plus the newer ones already waiting for their pose
        self.truth_since_first_match = 1 + sum(1 for ts in self._fused._stamps['b'] if ts > t)

    def _on_joints(self, topic, msg):
        g = self.geometry
        names = g.length_joints if topic == 'lengths' else g.angle_joints
        values = np.full(len(names), np.nan)
        index = {nm: i for i, nm in enumerate(names)}
        for nm, v in zip(msg.name, msg.position):
            if nm in index:
                values[index[nm]] = v
        if topic == 'angles':
            values = g.joints_to_angles(values) if self.spatial else g.arm_to_theta(values)
        t = _stamp_ns(msg.header.stamp)
        item = (t, values)
        pair = (self._sensors.add_a(t, item) if topic == 'lengths'
                else self._sensors.add_b(t, item))
        if pair is not None:
            # matched to ground truth by the lengths stamp (the angles may be skewed)
            (t_len, L), (_, T) = pair
            match = self._truth_for_sensors.add_a(t_len, (L, T))
            if match is not None:
                self._rows_base.append(match[0] + (match[1],))

    # --------------------------------------------------------------- figures
    def flush(self):
        """Move matched rows into the statistics (bound and baselines in batches)."""
        rows, self._rows_fused = self._rows_fused, []
        if rows:
            pose = np.array([r[0] for r in rows])
            cov = np.array([r[1] for r in rows])
            latency = np.array([r[2] for r in rows])
            truth = np.array([r[3] for r in rows])
            self.stats['fused'].add(pose, truth, cov, latency_s=latency,
                                    bound=self._bound(truth, 'fused'))
            self._matched_since += len(rows)
        rows, self._rows_base = self._rows_base, []
        if rows and self.methods:
            L = np.array([r[0] for r in rows])
            T = np.array([r[1] for r in rows])
            truth = np.array([r[2] for r in rows])
            pulleys = not self.spatial and self.geometry.has_pulleys
            for m in self.methods:
                # the true pose only picks the assembly mode (several exact
                # solutions with three cables); the estimate is from L, T alone
                if pulleys and m in ('lengths', 'angles'):
                    est = self._estimate(self.geometry, lengths=L if m == 'lengths' else None,
                                         angles=T if m == 'angles' else None,
                                         length_stddev=self.length_stddev,
                                         angle_stddev=self.angle_stddev, method='fusion',
                                         initial_guess=truth)
                else:
                    est = self._estimate(self.geometry, lengths=L, angles=T,
                                         length_stddev=self.length_stddev,
                                         angle_stddev=self.angle_stddev, method=m,
                                         initial_guess=truth)
                self.stats[m].add(est.pose, truth, est.covariance, bound=self._bound(truth, m))

    def _bound(self, truth, method):
        if self._crlb is None:
            return None
        sl, st = self.length_stddev, self.angle_stddev
        if self.spatial:        # the measurements not in use as masks (docs/spatial.md)
            n = self.geometry.n
            use_l = np.full(n, method != 'angles')
            use_a = np.full(2 * n, method != 'lengths')
            with np.errstate(all='ignore'):
                return self._crlb(self.geometry, truth, length_stddev=sl, angle_stddev=st,
                                  use_lengths=use_l, use_angles=use_a)
        if method == 'lengths':
            st = np.full_like(st, np.inf)
        elif method == 'angles':
            sl = np.full_like(sl, np.inf)
        with np.errstate(all='ignore'):
            return self._crlb(self.geometry, truth, length_stddev=sl, angle_stddev=st)

    def summary(self):
        """Summary dict of everything so far (see :func:`format_summary`)."""
        return {
            'duration_s': self._elapsed_s(),
            'geometry_file': str(self.geometry.source),
            'truth_received': self.truth_received,
            'poses_before_truth': self.poses_before_truth,
            'truth_since_first_match': self.truth_since_first_match,
            'fused': self.stats['fused'].summary(),
            'baselines': {m: self.stats[m].summary() for m in self.methods},
            'unmatched_poses': self._fused.dropped['a'] + self._fused.pending('a'),
        }

    def _elapsed_s(self):
        """Time since the first ground truth arrived [s] (0 before)."""
        if self._first_truth_ns is None:
            return 0.0
        return (self.get_clock().now().nanoseconds - self._first_truth_ns) * 1e-9

    def _on_print(self):
        self.flush()
        summary = self.summary()
        line = format_live(self._elapsed_s(), summary)
        if not summary['fused']['n']:          # waiting: once, then throttled
            now = time.monotonic()
            if self._waiting_logged_s is not None and \
                    now - self._waiting_logged_s < WAITING_REPEAT_S:
                return
            self._waiting_logged_s = now
        self.get_logger().info(line)

    def _on_diagnostics(self):
        self.flush()
        s = self.stats['fused'].summary()
        st = DiagnosticStatus(name=f'{self.get_fully_qualified_name()}: fused pose vs '
                                   f'ground truth',
                              hardware_id=f'{self.get_fully_qualified_name()} '
                                          f'{self.geometry.frame_id}')
        if self._matched_since == 0:
            st.level, st.message = DiagnosticStatus.WARN, 'no matched pose/ground_truth pairs'
        elif s['nees_n'] and (s['nees_mean'] > 2.0 * s['dof'] or s['coverage95'] < 0.85):
            st.level, st.message = DiagnosticStatus.WARN, 'covariance overconfident'
        else:
            st.level, st.message = DiagnosticStatus.OK, 'ok'
        self._matched_since = 0
        st.values = [KeyValue(key=k, value=f'{v:.6g}' if isinstance(v, float) else str(v))
                     for k, v in s.items()]
        st.values.append(KeyValue(key='truth_received', value=str(self.truth_received)))
        st.values.append(KeyValue(key='truth_since_first_match',
                                  value=str(self.truth_since_first_match)))
        for m in self.methods:
            b = self.stats[m].summary()
            st.values.append(KeyValue(key=f'{m}.position_rms_m',
                                      value=f'{b["position_rms_m"]:.6g}'))
            st.values.append(KeyValue(key=f'{m}.orientation_rms_rad',
                                      value=f'{b["orientation_rms_rad"]:.6g}'))
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    def finish(self):
        """Flush, print the final table and write ``summary_file`` (called on exit)."""
        self.flush()
        summary = self.summary()
        self.get_logger().info('summary:\n' + format_summary(summary))
        if self.summary_file:
            with open(self.summary_file, 'w', encoding='utf-8') as f:
                json.dump(summary, f, indent=2, allow_nan=True)
        return summary


def _help():
    return usage_text(NODE_NAME, __doc__.split('\n\n')[0],
                      [(k, d, t) for k, (d, t) in PARAMETERS.items()])


def main(args=None):
    """Entry point of ``accuracy_monitor``: table on SIGINT; 2 and one error line on bad input."""
    return run_node(AccuracyMonitor, name=NODE_NAME, args=args,
                    errors=(ValueError, ParameterException),
                    on_exit=lambda node: node.finish(), help_text=_help,
                    warmup=kernels.warmup)      # (its baselines call the estimators)


if __name__ == '__main__':
    sys.exit(main())
