"""
Simulated cable-length and cable-angle sensors as a ROS 2 node.

Publishes (relative names, remappable; QoS as the README topic table lists):

* ``cable_lengths`` (sensor_msgs/JointState): position = cable length [m],
  names = the YAML's ``length_joint`` names.
* ``cable_angles`` (sensor_msgs/JointState): position = sensor-arm angle [rad]
  through the mount offset/sign, names = the YAML's ``angle_joint`` names; a
  spatial robot (3-coordinate YAML) publishes its two gimbal joints per cable
  (``angle_joints``, azimuth and elevation through their offset/sign).
* ``ground_truth`` (geometry_msgs/PoseStamped): the true pose in the YAML's
  ``frame_id``, with the same stamp as the two sensor messages (spatial: the
  full 3D position and orientation).
* ``markers`` (visualization_msgs/MarkerArray), if ``publish_markers``: the
  anchors, the cables as lines from the anchors to the platform points and
  the platform outline, in 3D for a spatial robot.

Timer-driven at ``rate_hz``; every stamp is the node clock at the measurement
(so ``use_sim_time`` works), plus ``angle_stamp_skew_s`` on the angle topic.
The model lives in :mod:`cdpm_fk.sim.simulation`; parameters are documented in
docs/simulation.md and in their descriptors (``ros2 param describe``).

"""

from collections import deque
import math
import sys

from geometry_msgs.msg import Point, PoseStamped
import numpy as np
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker, MarkerArray

from ..core.geometry import default_geometry_file, Geometry
from ..core.spatial_geometry import SpatialGeometry
from .fusion_params import warn_unknown_parameters
from .qos import SENSOR_OUT_QOS
from ..sim.simulation import (_number, parse_faults, parse_trajectory, perturbed_geometry,
                              ROBOT_ERROR_KINDS, SensorModel, SensorSimulator)
from .spinning import run_node, usage_text

__all__ = ['SimSensorNode', 'main', 'PARAMETERS']

NODE_NAME = 'sim_sensor_node'

#: name -> (default, description); numbers accept integers and doubles.
PARAMETERS = {
    'geometry_file': ('', 'Robot YAML (geometry + sensors); empty = the package default.'),
    'rate_hz': (200.0, 'Sample rate of both sensor topics and ground_truth [Hz], (0, 10000].'),
    'trajectory': ('lissajous', 'Trajectory "<kind> key=value ..." (static, circle, lissajous, '
                                'waypoints); see docs/simulation.md.'),
    'seed': (0, 'Seed of np.random.default_rng for noise and faults.'),
    'length_stddev_m': (-1.0, 'Length noise stddev [m]; < 0 = the YAML\'s, 0 = noise-free.'),
    'angle_stddev_rad': (-1.0, 'Cable-angle noise stddev [rad]; < 0 = the YAML\'s, 0 = off.'),
    'length_quantum_m': (0.0, 'Reel-encoder resolution [m]; 0 = no quantisation.'),
    'angle_quantum_rad': (0.0, 'Angle-encoder resolution [rad]; 0 = no quantisation.'),
    'angle_backlash_rad': (0.0, 'Angle-sensor dead-band width [rad] (about 0.0175); 0 = off.'),
    'length_latency_s': (0.0, 'Publication delay of cable_lengths after measurement [s].'),
    'angle_latency_s': (0.0, 'Publication delay of cable_angles after measurement [s].'),
    'angle_stamp_skew_s': (0.0, 'Offset added to the cable_angles stamps [s] (clock skew).'),
    'faults': ('', 'Faults: a string list, or one string separated by ";". Each '
                   '"<kind> <topic> [<cables>] key=value ..."; see docs/simulation.md.'),
    'true_geometry_file': ('', 'Robot YAML of the simulated robot when it differs from '
                               'geometry_file (the estimator\'s); empty = geometry_file.'),
    'robot_error_seed': (-1, 'Seed of the simulated robot\'s parameter errors (added to the '
                             'true robot); < 0 = no errors.'),
    'robot_error_anchor_m': (0.0, 'Stddev of the anchor (pulley centre) errors, per '
                                  'coordinate [m].'),
    'robot_error_attachment_m': (0.0, 'Stddev of the attachment errors, per coordinate [m].'),
    'robot_error_length_offset_m': (0.0, 'Stddev of the reel length offset errors [m].'),
    'robot_error_length_scale': (0.0, 'Stddev of the reel length scale errors [-] '
                                      '(1e-3: 0.1 % drum radius).'),
    'robot_error_angle_offset_rad': (0.0, 'Stddev of the angle-sensor mount offset errors '
                                          '[rad].'),
    'robot_error_pulley_radius_m': (0.0, 'Stddev of the pulley radius errors [m] (pulleys '
                                         'only).'),
    'publish_markers': (False, 'Publish a MarkerArray of anchors, cables and platform.'),
    'marker_rate_hz': (10.0, 'MarkerArray rate [Hz].'),
}
#: Parameters declared read-only (the others are read once too: a later set is refused).
READ_ONLY = True       # every parameter is read once at start-up (tools/params_doc)


def yaw_to_quaternion(phi):
    """Quaternion (x, y, z, w) of a rotation by ``phi`` [rad] about +Z."""
    return 0.0, 0.0, math.sin(phi / 2.0), math.cos(phi / 2.0)


class SimSensorNode(Node):
    """
    Simulated sensors of one robot; see the module docstring for the topics.

    Parameters
    ----------
    node_name : str
    lengths_topic, angles_topic, truth_topic, markers_topic : str
        Topic names (relative by default, remappable).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``namespace``,
        ``parameter_overrides``, ...).

    Raises
    ------
    ValueError
        On a bad parameter or robot YAML; the message names the parameter,
        file, cable or key.

    """

    def __init__(self, *, node_name=NODE_NAME, lengths_topic='cable_lengths',
                 angles_topic='cable_angles', truth_topic='ground_truth',
                 markers_topic='markers', **kwargs):
        super().__init__(node_name, **kwargs)
        p = self._declare_and_read()
        path = p['geometry_file'] or str(default_geometry_file())
        self.geometry = Geometry.from_yaml(path)
        g = self.geometry
        self.true_geometry = self._true_robot(p, g)
        self.rate_hz = _number(p['rate_hz'], 'parameter rate_hz', positive=True)
        if self.rate_hz > 10000.0:
            raise ValueError(f'parameter rate_hz: must be <= 10000, got {self.rate_hz}')
        self.model = SensorModel.from_geometry(
            g, **{k: p[k] for k in ('length_stddev_m', 'angle_stddev_rad', 'length_quantum_m',
                                    'angle_quantum_rad', 'angle_backlash_rad',
                                    'length_latency_s', 'angle_latency_s',
                                    'angle_stamp_skew_s')})
        trajectory = parse_trajectory(p['trajectory'], g)
        faults = parse_faults(p['faults'], g)
        seed = p['seed']
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f'parameter seed: expected an integer, got {seed!r}')
        self.sim = SensorSimulator(g, trajectory=trajectory, sensor_model=self.model,
                                   faults=faults, seed=seed, true_geometry=self.true_geometry)
        # load the cable-model kernel now, not in the first timer tick (~1 s when cold)
        self.true_geometry.inverse_kinematics(trajectory(0.0))
        self._pub = {
            'lengths': self.create_publisher(JointState, lengths_topic, SENSOR_OUT_QOS),
            'angles': self.create_publisher(JointState, angles_topic, SENSOR_OUT_QOS),
            'truth': self.create_publisher(PoseStamped, truth_topic, SENSOR_OUT_QOS),
        }
        self._delay_ns = {'lengths': int(round(self.model.length_latency_s * 1e9)),
                          'angles': int(round(self.model.angle_latency_s * 1e9))}
        self._skew_ns = int(round(self.model.angle_stamp_skew_s * 1e9))
        self._queue = deque()                     # (due_ns, topic, msg), due_ns non-decreasing
        self._t0_ns = None
        self._last_sample = None
        self.samples = 0
        self._timer = self.create_timer(1.0 / self.rate_hz, self._tick)
        self._marker_pub = None
        if p['publish_markers']:
            marker_rate = _number(p['marker_rate_hz'], 'parameter marker_rate_hz',
                                  positive=True)
            self._marker_pub = self.create_publisher(MarkerArray, markers_topic, 1)
            self._marker_timer = self.create_timer(1.0 / marker_rate, self._publish_markers)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        topics = ' + '.join(repr(pub.topic_name) for pub in self._pub.values())
        self.get_logger().info(
            f'simulating {g.n} cables from {path} at {self.rate_hz:g} Hz, '
            f'trajectory {p["trajectory"]!r}, seed {seed}, {len(faults)} fault(s); '
            f'publishing {topics}')

    # ------------------------------------------------------------- parameters
    @staticmethod
    def _true_robot(p, g):
        """Return the simulated robot: ``true_geometry_file`` (else ``g``) plus seeded errors."""
        true = Geometry.from_yaml(p['true_geometry_file']) if p['true_geometry_file'] else g
        if true.n != g.n or true.names != g.names:
            raise ValueError(f'parameter true_geometry_file: {true.source} has cables '
                             f'{list(true.names)}, geometry_file {g.source} has '
                             f'{list(g.names)}; the same cables are needed')
        seed = p['robot_error_seed']
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f'parameter robot_error_seed: expected an integer, got {seed!r}')
        if isinstance(true, SpatialGeometry) and seed >= 0:
            raise ValueError(f'parameter robot_error_seed: seeded robot errors are drawn for '
                             f'planar robots only; {true.source} is spatial (give a '
                             f'true_geometry_file instead)')
        sizes = {k: _number(p['robot_error_' + k], 'parameter robot_error_' + k,
                            nonnegative=True) for k in ROBOT_ERROR_KINDS}
        if seed < 0:
            if any(v > 0.0 for v in sizes.values()):
                raise ValueError('parameter robot_error_seed: robot_error_* sizes are set but '
                                 'the seed is < 0 (no errors); give a seed >= 0')
            return true
        return perturbed_geometry(true, seed=seed, **sizes)

    def _declare_and_read(self):
        out = {}
        # every parameter is read once at start-up, so every one is read-only
        for name, (default, text) in PARAMETERS.items():
            if name == 'faults':
                descriptor = ParameterDescriptor(description=text, dynamic_typing=True,
                                                 read_only=True)
            elif isinstance(default, float):
                # dynamic so that '-p rate_hz:=100' (an integer) is accepted too
                descriptor = ParameterDescriptor(description=text, dynamic_typing=True,
                                                 read_only=True)
            elif name in ('geometry_file', 'true_geometry_file'):
                descriptor = ParameterDescriptor(description=text, read_only=True,
                                                 type=ParameterType.PARAMETER_STRING)
            else:
                descriptor = ParameterDescriptor(description=text, read_only=True)
            value = self.declare_parameter(name, default, descriptor).value
            out[name] = value
        warn_unknown_parameters(self)
        faults = out['faults']
        if faults is None:
            out['faults'] = ''
        elif not isinstance(faults, str) and not (
                isinstance(faults, (list, tuple)) and all(isinstance(f, str) for f in faults)):
            raise ValueError(f'parameter faults: expected a string or a list of strings, '
                             f'got {faults!r}')
        for name in ('trajectory',):
            if not isinstance(out[name], str):
                raise ValueError(f'parameter {name}: expected a string, got {out[name]!r}')
        return out

    def _on_set_parameters(self, params):
        for prm in params:
            if prm.name in PARAMETERS:
                return SetParametersResult(
                    successful=False,
                    reason=f'{prm.name} is read at start-up; restart {NODE_NAME} to change it')
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- publish
    def _joint_state(self, stamp_ns, names, values, present):
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.name = [nm for nm, ok in zip(names, present) if ok]
        msg.position = [float(v) for v, ok in zip(values, present) if ok]
        return msg

    def _tick(self):
        now_ns = self.get_clock().now().nanoseconds
        if self._t0_ns is None:
            self._t0_ns = now_ns
        s = self.sim.sample((now_ns - self._t0_ns) * 1e-9)
        self._last_sample = s
        self.samples += 1
        g = self.geometry
        truth = PoseStamped()
        truth.header.stamp.sec, truth.header.stamp.nanosec = divmod(now_ns, 1_000_000_000)
        truth.header.frame_id = g.frame_id
        truth.pose.position.x, truth.pose.position.y = float(s.pose[0]), float(s.pose[1])
        q = truth.pose.orientation
        if s.pose.shape[0] == 7:                     # spatial: [x, y, z, qx, qy, qz, qw]
            truth.pose.position.z = float(s.pose[2])
            q.x, q.y, q.z, q.w = (float(v) for v in s.pose[3:])
        else:
            q.x, q.y, q.z, q.w = yaw_to_quaternion(float(s.pose[2]))
        if s.lengths_published:
            self._queue.append((now_ns + self._delay_ns['lengths'], 'lengths',
                                self._joint_state(now_ns, g.length_joints, s.lengths,
                                                  s.length_present)))
        if s.angles_published:
            self._queue.append((now_ns + self._delay_ns['angles'], 'angles',
                                self._joint_state(now_ns + self._skew_ns, g.angle_joints,
                                                  s.arm_angles, s.angle_present)))
        self._pub['truth'].publish(truth)
        if self._delay_ns['lengths'] != self._delay_ns['angles']:
            self._queue = deque(sorted(self._queue, key=lambda item: item[0]))
        while self._queue and self._queue[0][0] <= now_ns:
            _, topic, msg = self._queue.popleft()
            self._pub[topic].publish(msg)

    def _publish_markers(self):
        s = self._last_sample
        if s is None:
            return
        g = self.geometry
        stamp = self.get_clock().now().to_msg()
        points = g.platform_points(s.pose)

        def marker(mid, kind, scale, rgba, pts):
            m = Marker()
            m.header.frame_id, m.header.stamp = g.frame_id, stamp
            m.ns, m.id, m.type, m.action = 'cdpm', mid, kind, Marker.ADD
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = m.scale.z = scale
            m.color.r, m.color.g, m.color.b, m.color.a = rgba
            m.points = [Point(x=float(p[0]), y=float(p[1]),
                              z=float(p[2]) if len(p) == 3 else 0.0) for p in pts]
            return m

        # a cable from where it leaves the frame (a swivel pulley's moving exit point)
        starts = g.exit_points(s.pose) if isinstance(g, SpatialGeometry) else g.anchors
        cables = [xy for i in range(g.n) for xy in (starts[i], points[i])]
        if isinstance(g, SpatialGeometry):
            # the platform as the edges between its attachment points that are
            # nearest neighbours (the edges of a box platform), as a line list
            d = np.linalg.norm(g.attachments[:, None] - g.attachments[None], axis=-1)
            np.fill_diagonal(d, np.inf)
            near = d <= d.min(axis=1, keepdims=True) * (1.0 + 1e-6)
            edges = [(i, j) for i in range(g.n) for j in range(i + 1, g.n)
                     if near[i, j] or near[j, i]]
            outline = marker(2, Marker.LINE_LIST, 0.02, (0.9, 0.3, 0.1, 1.0),
                             [points[k] for e in edges for k in e])
        else:
            outline = marker(2, Marker.LINE_STRIP, 0.02, (0.9, 0.3, 0.1, 1.0),
                             list(points) + [points[0]])
        msg = MarkerArray(markers=[
            marker(0, Marker.SPHERE_LIST, 0.05, (0.2, 0.2, 0.9, 1.0), g.anchors),
            marker(1, Marker.LINE_LIST, 0.01, (0.1, 0.1, 0.1, 1.0), cables),
            outline,
        ])
        self._marker_pub.publish(msg)


def _help():
    return usage_text(NODE_NAME, __doc__.split('\n\n')[0],
                      [(k, d, t) for k, (d, t) in PARAMETERS.items()])


def main(args=None):
    """Entry point of ``sim_sensor_node``; returns the exit code (2 on bad input)."""
    return run_node(SimSensorNode, name=NODE_NAME, args=args,
                    errors=(ValueError, ParameterException), help_text=_help)


if __name__ == '__main__':
    sys.exit(main())
