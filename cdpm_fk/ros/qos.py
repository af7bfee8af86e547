"""
Named QoS profiles of every cdpm_fk topic (listed in the README).

Sensor inputs use the sensor-data profile (best effort, volatile, keep last 5):
a best-effort subscription also matches reliable publishers, so the fusion node
accepts both.  Outputs that controllers consume are reliable.
"""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

__all__ = ['SENSOR_IN_QOS', 'SENSOR_OUT_QOS', 'POSE_QOS', 'DIAGNOSTICS_QOS', 'MONITOR_IN_QOS',
           'MONITOR_SENSOR_QOS', 'sensor_in_qos']


def _keep_last(depth, reliability):
    """Keep-last, volatile profile of a given depth and reliability."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=reliability, durability=DurabilityPolicy.VOLATILE)


_RELIABLE, _BEST_EFFORT = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT

#: Subscriptions to cable_lengths / cable_angles (best effort: matches any publisher).
SENSOR_IN_QOS = qos_profile_sensor_data

#: The simulator's sensor and ground-truth publishers (reliable, depth 10).
SENSOR_OUT_QOS = _keep_last(10, _RELIABLE)

#: pose / odom outputs (reliable, depth 10), as the README topic table lists.
POSE_QOS = _keep_last(10, _RELIABLE)

#: /diagnostics (reliable, depth 10), as diagnostic_updater does.
DIAGNOSTICS_QOS = _keep_last(10, _RELIABLE)

#: accuracy_monitor's ground_truth and pose inputs: reliable like their publishers,
#: but a deep history (0.5 s at 200 Hz) so a busy monitor does not drop samples and
#: skew its figures.
MONITOR_IN_QOS = _keep_last(100, _RELIABLE)

#: accuracy_monitor's cable_lengths / cable_angles inputs (baselines): best effort
#: like the fusion node's sensor inputs, deep for the same reason.
MONITOR_SENSOR_QOS = _keep_last(100, _BEST_EFFORT)


def sensor_in_qos(depth):
    """Sensor-data QoS with a given history depth (parameter ``qos_depth``)."""
    return _keep_last(depth, _BEST_EFFORT)
