r"""
Simulated cable-length and cable-angle sensors: trajectories, sensor model, faults.

The pure numpy core behind ``sim_sensor_node`` (no rclpy import here).

* A **trajectory** maps time since the start of the simulation ``t_s`` [s] to the
  true platform pose ``(x, y, phi)`` [m, m, rad] in the base frame.
* The **sensor model** turns the true pose into readings: the inverse
  kinematics (Eq. 1, 2), Gaussian noise with the robot YAML's standard
  deviations, and switchable effects of real sensors (reel-encoder
  quantisation, angle-sensor backlash / dead band, per-topic latency and stamp
  skew between the two topics).
* **Faults** act per topic, per cable and per time window: dropout (joint
  missing or NaN), stuck value, constant bias, spikes, slack cable (length
  reads long) and a whole topic going silent.

Measurement model of one sample at time ``t`` (cable i):

.. math::
    \tilde\rho_i = q_\rho(\rho_i(x_t) + e_{\rho,i}), \quad
    \tilde a_i = q_a(\mathrm{arm}(\beta(\theta_i(x_t)) + e_{\theta,i})), \quad
    e_{\rho,i} \sim N(0, s_{\rho,i}^2), \; e_{\theta,i} \sim N(0, s_{\theta,i}^2)

with ``q`` the quantisers (identity when off), ``beta`` the backlash operator
(identity when off) and ``arm`` the sensor mount mapping
(:meth:`Geometry.theta_to_arm`); faults are applied after that.

The simulated robot can differ from the file the estimator reads
(``true_geometry``): lengths and angles come from the true robot's model
(pulleys, docs/pulleys.md), the reels report ``length_scale * l +
length_offset`` of the true robot and the arms read through the true mount
(``theta_to_arm`` of the true robot); the readings' cable angles ``angles``
are what the estimator's file makes of the arm readings.  The ground truth
stays the true pose.  :func:`perturbed_geometry` draws such a robot: the
nominal one plus seeded errors of given sizes on every parameter.

Random numbers come from ``np.random.default_rng(seed)``; noise and faults use
separate child streams, so adding a fault leaves the noise of every other
reading unchanged (the tests compare faulty and clean runs sample by sample).

Text encodings (used by the ROS parameters ``trajectory`` and ``faults``,
see docs/simulation.md):

* trajectory: ``"<kind> key=value ..."``, e.g.
  ``"circle radius_m=0.3 period_s=8"`` or
  ``"waypoints points=0.8,0.6,0;1.2,0.6,0.3 speed_m_s=0.2"``.
* fault: ``"<kind> <topic> [<cables>] key=value ..."``, e.g.
  ``"stuck angles cable_2 start_s=5 end_s=10"`` or ``"silent lengths start_s=3"``.

"""

from dataclasses import dataclass, field, replace
import math
from typing import Tuple

import numpy as np

from ..core.geometry import wrap_angle
from ..core.spatial_geometry import SpatialGeometry
from .spatial_trajectories import parse_spatial_trajectory, SPATIAL_TRAJECTORY_KEYS

__all__ = [
    'StaticTrajectory', 'CircleTrajectory', 'LissajousTrajectory', 'WaypointTrajectory',
    'parse_trajectory', 'default_trajectory', 'SensorModel', 'Fault', 'parse_fault',
    'parse_faults', 'Sample', 'SensorSimulator', 'TRAJECTORY_KINDS', 'FAULT_KINDS',
    'TOPICS', 'perturbed_geometry', 'ROBOT_ERROR_KINDS',
]

#: Parameter kinds :func:`perturbed_geometry` perturbs, with their units.
ROBOT_ERROR_KINDS = {'anchor_m': 'm', 'attachment_m': 'm', 'length_offset_m': 'm',
                     'length_scale': '-', 'angle_offset_rad': 'rad', 'pulley_radius_m': 'm'}


def perturbed_geometry(geometry, *, seed, anchor_m=0.0, attachment_m=0.0, length_offset_m=0.0,
                       length_scale=0.0, angle_offset_rad=0.0, pulley_radius_m=0.0):
    """
    Return a robot that differs from ``geometry`` by seeded Gaussian parameter errors.

    Every parameter of every cable gets an independent error of the given
    standard deviation (0: exact): anchors (pulley centres) and attachments per
    coordinate [m], length offsets [m], length scales (absolute, e.g. 1e-3 is
    a 0.1 % drum radius error), angle offsets [rad], and the radii [m] of the
    pulleys there are (a point anchor stays a point; a radius stays > 0).
    Pure: the same seed gives the same robot.

    Parameters
    ----------
    geometry : Geometry
        The nominal robot (the estimator's file).
    seed : int
        Seed of ``np.random.default_rng``.
    anchor_m, attachment_m, length_offset_m, length_scale, angle_offset_rad, pulley_radius_m
        : float, >= 0
        Standard deviations of the errors.

    Returns
    -------
    Geometry
        Validated like any robot (a ValueError where the errors break it, e.g.
        a pulley reaching into the workspace).

    """
    sizes = dict(anchor_m=anchor_m, attachment_m=attachment_m,
                 length_offset_m=length_offset_m, length_scale=length_scale,
                 angle_offset_rad=angle_offset_rad, pulley_radius_m=pulley_radius_m)
    for key, v in sizes.items():
        sizes[key] = _number(v, f'robot error {key}', nonnegative=True)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f'robot error seed: expected an integer, got {seed!r}')
    rng = np.random.default_rng(int(seed))
    n = geometry.n
    e = {key: rng.standard_normal(shape) * sizes[key] for key, shape in (
        ('anchor_m', (n, 2)), ('attachment_m', (n, 2)), ('length_offset_m', n),
        ('length_scale', n), ('angle_offset_rad', n), ('pulley_radius_m', n))}
    r = geometry.pulley_radius
    radius = np.where(r > 0.0, np.maximum(r + e['pulley_radius_m'], 0.05 * r), 0.0)
    return replace(geometry, anchors=geometry.anchors + e['anchor_m'],
                   attachments=geometry.attachments + e['attachment_m'],
                   length_offset=geometry.length_offset + e['length_offset_m'],
                   length_scale=geometry.length_scale + e['length_scale'],
                   angle_offset=wrap_angle(geometry.angle_offset + e['angle_offset_rad']),
                   pulley_radius=radius)


TRAJECTORY_KINDS = ('static', 'circle', 'lissajous', 'waypoints')
FAULT_KINDS = ('dropout', 'stuck', 'bias', 'spikes', 'slack', 'silent')
TOPICS = ('lengths', 'angles')

#: Default fault magnitudes ``value`` by (kind, topic) [m for lengths, rad for angles].
DEFAULT_FAULT_VALUE = {
    ('bias', 'lengths'): 0.05, ('bias', 'angles'): 0.1,
    ('spikes', 'lengths'): 0.2, ('spikes', 'angles'): 0.5,
    ('slack', 'lengths'): 0.1,
}
DEFAULT_SPIKE_PROBABILITY = 0.05


# --------------------------------------------------------------------- helpers
def _number(value, what, *, positive=False, nonnegative=False, finite=True):
    """Parse a float, raising ValueError that names ``what``."""
    try:
        if isinstance(value, bool):
            raise TypeError
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{what}: expected a number, got {value!r}') from None
    if finite and not math.isfinite(x):
        raise ValueError(f'{what}: must be finite, got {value!r}')
    if math.isnan(x):
        raise ValueError(f'{what}: must not be NaN')
    if positive and not x > 0:
        raise ValueError(f'{what}: must be > 0, got {value!r}')
    if nonnegative and not x >= 0:
        raise ValueError(f'{what}: must be >= 0, got {value!r}')
    return x


def _vector(value, k, what):
    """Parse ``k`` comma-separated numbers (or a sequence) into a tuple."""
    parts = value.split(',') if isinstance(value, str) else list(value)
    if len(parts) != k:
        raise ValueError(f'{what}: expected {k} comma-separated numbers, got {value!r}')
    return tuple(_number(p, what) for p in parts)


def _key_values(tokens, what, allowed):
    """Split ``key=value`` tokens into a dict, rejecting unknown keys."""
    out = {}
    for tok in tokens:
        key, sep, val = tok.partition('=')
        if not sep or not key or not val:
            raise ValueError(f'{what}: expected key=value, got {tok!r}')
        if key not in allowed:
            raise ValueError(f'{what}: unknown key {key!r} (known: {", ".join(allowed)})')
        if key in out:
            raise ValueError(f'{what}: key {key!r} given twice')
        out[key] = val
    return out


def _workspace_box(geometry):
    """Workspace ((xmin, xmax), (ymin, ymax)) [m]; from the anchors if not in the YAML."""
    if geometry is not None and geometry.workspace is not None:
        return geometry.workspace
    if geometry is None:
        return ((-0.5, 0.5), (-0.5, 0.5))
    lo, hi = geometry.anchors.min(axis=0), geometry.anchors.max(axis=0)
    c, half = (lo + hi) / 2.0, (hi - lo) / 4.0                 # inner half of the frame
    half = np.maximum(half, 0.1)
    return ((c[0] - half[0], c[0] + half[0]), (c[1] - half[1], c[1] + half[1]))


# ---------------------------------------------------------------- trajectories
@dataclass(frozen=True)
class StaticTrajectory:
    """
    The platform at rest.

    Parameters
    ----------
    pose : tuple of 3 float [m, m, rad], base frame

    """

    pose: Tuple[float, float, float]

    def __call__(self, t_s):
        """Pose at ``t_s``: array_like [s] -> ndarray, shape (..., 3) [m, m, rad]."""
        t = np.asarray(t_s, dtype=float)
        return np.broadcast_to(np.array(self.pose, dtype=float), t.shape + (3,)).copy()


@dataclass(frozen=True)
class CircleTrajectory:
    r"""
    A circle at constant speed while the platform rocks in orientation.

    .. math::
        x = c_x + r\cos(2\pi t/T), \; y = c_y + r\sin(2\pi t/T), \;
        \phi = \phi_0 + A_\phi\sin(2\pi t/T_\phi)

    Parameters
    ----------
    center : tuple of 2 float [m], base frame
    radius_m : float [m]
    period_s : float [s]
    phi_amplitude_rad : float [rad]
    phi_period_s : float [s]
    phi0_rad : float [rad]

    """

    center: Tuple[float, float]
    radius_m: float
    period_s: float
    phi_amplitude_rad: float = 0.0
    phi_period_s: float = 10.0
    phi0_rad: float = 0.0

    def __call__(self, t_s):
        """Pose at ``t_s``: array_like [s] -> ndarray, shape (..., 3) [m, m, rad]."""
        t = np.asarray(t_s, dtype=float)
        w = 2.0 * np.pi * t / self.period_s
        phi = self.phi0_rad + self.phi_amplitude_rad * np.sin(2.0 * np.pi * t / self.phi_period_s)
        return np.stack([self.center[0] + self.radius_m * np.cos(w),
                         self.center[1] + self.radius_m * np.sin(w),
                         wrap_angle(phi) * np.ones_like(t)], axis=-1)


@dataclass(frozen=True)
class LissajousTrajectory:
    r"""
    A Lissajous figure with a sinusoidal orientation: the default trajectory.

    .. math::
        x = c_x + A_x\sin(2\pi f_x t + \psi), \; y = c_y + A_y\sin(2\pi f_y t), \;
        \phi = \phi_0 + A_\phi\sin(2\pi f_\phi t)

    Parameters
    ----------
    center : tuple of 2 float [m], base frame
    amplitude_m : tuple of 2 float [m]
    frequency_hz : tuple of 2 float [Hz]
    phase_rad : float [rad]
    phi_amplitude_rad : float [rad]
    phi_frequency_hz : float [Hz]
    phi0_rad : float [rad]

    """

    center: Tuple[float, float]
    amplitude_m: Tuple[float, float]
    frequency_hz: Tuple[float, float] = (0.1, 0.15)
    phase_rad: float = math.pi / 2.0
    phi_amplitude_rad: float = 0.35
    phi_frequency_hz: float = 0.07
    phi0_rad: float = 0.0

    def __call__(self, t_s):
        """Pose at ``t_s``: array_like [s] -> ndarray, shape (..., 3) [m, m, rad]."""
        t = np.asarray(t_s, dtype=float)
        two_pi = 2.0 * np.pi
        x = self.center[0] + self.amplitude_m[0] * np.sin(
            two_pi * self.frequency_hz[0] * t + self.phase_rad)
        y = self.center[1] + self.amplitude_m[1] * np.sin(two_pi * self.frequency_hz[1] * t)
        phi = self.phi0_rad + self.phi_amplitude_rad * np.sin(two_pi * self.phi_frequency_hz * t)
        return np.stack([x, y, wrap_angle(phi) * np.ones_like(t)], axis=-1)


@dataclass(frozen=True)
class WaypointTrajectory:
    """
    Straight segments between waypoints, each at the speed limits given.

    A segment lasts ``max(|dp| / speed_m_s, |dphi| / angular_speed_rad_s)``;
    position and orientation are interpolated linearly (orientation along the
    shorter way).  With ``loop`` the path closes back to the first waypoint and
    repeats; otherwise the platform stops at the last one.

    Parameters
    ----------
    points : ndarray, shape (m, 3) [m, m, rad], base frame, m >= 1
    speed_m_s : float [m/s]
    angular_speed_rad_s : float [rad/s]
    loop : bool

    """

    points: np.ndarray
    speed_m_s: float = 0.2
    angular_speed_rad_s: float = 0.5
    loop: bool = True
    _knots_s: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        pts = np.array(self.points, dtype=float).reshape(-1, 3)
        if self.loop and len(pts) > 1:
            pts = np.vstack([pts, pts[:1]])
        d = np.diff(pts, axis=0)
        dphi = wrap_angle(d[:, 2]) if len(d) else np.zeros(0)
        dur = np.maximum(np.hypot(d[:, 0], d[:, 1]) / self.speed_m_s,
                         np.abs(dphi) / self.angular_speed_rad_s) if len(d) else np.zeros(0)
        # unwrap the orientation so linear interpolation takes the shorter way
        pts[1:, 2] = pts[0, 2] + np.cumsum(dphi)
        object.__setattr__(self, 'points', pts)
        object.__setattr__(self, '_knots_s', np.concatenate([[0.0], np.cumsum(dur)]))

    @property
    def period_s(self):
        """Duration of one pass over the waypoints [s]."""
        return float(self._knots_s[-1])

    def __call__(self, t_s):
        """Pose at ``t_s``: array_like [s] -> ndarray, shape (..., 3) [m, m, rad]."""
        t = np.asarray(t_s, dtype=float)
        if self.period_s <= 0.0:
            return StaticTrajectory(tuple(self.points[0]))(t)
        tt = np.mod(t, self.period_s) if self.loop else np.clip(t, 0.0, self.period_s)
        out = np.stack([np.interp(tt, self._knots_s, self.points[:, k]) for k in range(3)],
                       axis=-1)
        out[..., 2] = wrap_angle(out[..., 2])
        return out


def default_trajectory(geometry=None):
    """
    Return the default trajectory: a Lissajous over 80 % of the workspace, turning ±20 deg.

    Parameters
    ----------
    geometry : Geometry, optional
        Its ``workspace`` (or, without one, the inner half of the anchor frame)
        sets the centre and amplitudes.

    """
    return parse_trajectory('lissajous', geometry)


_TRAJ_KEYS = {
    'static': ('x', 'y', 'phi'),
    'circle': ('center', 'radius_m', 'period_s', 'phi_amplitude_rad', 'phi_period_s',
               'phi0_rad'),
    'lissajous': ('center', 'amplitude_m', 'frequency_hz', 'phase_rad', 'phi_amplitude_rad',
                  'phi_frequency_hz', 'phi0_rad'),
    'waypoints': ('points', 'speed_m_s', 'angular_speed_rad_s', 'loop'),
}


def parse_trajectory(spec, geometry=None):
    """
    Build a trajectory from its text encoding ``"<kind> key=value ..."``.

    Kinds and keys (defaults from the geometry's workspace, centre ``c``,
    half-extent ``h``; a spatial robot's kinds and keys, with 7-vector poses:
    :mod:`cdpm_fk.sim.spatial_trajectories`):

    * ``static x= y= phi=`` [m, m, rad]; default: ``c``, phi 0.
    * ``circle center=cx,cy radius_m= period_s= phi_amplitude_rad= phi_period_s=
      phi0_rad=``; default radius ``0.7 min(h)``, period 10 s, phi ±0.3 rad over 7 s.
    * ``lissajous center=cx,cy amplitude_m=ax,ay frequency_hz=fx,fy phase_rad=
      phi_amplitude_rad= phi_frequency_hz= phi0_rad=``; default amplitude
      ``0.8 h``, (0.1, 0.15) Hz, phi ±0.35 rad at 0.07 Hz.
    * ``waypoints points=x,y,phi;x,y,phi;... speed_m_s= angular_speed_rad_s=
      loop=true|false``; default 0.2 m/s, 0.5 rad/s, loop.

    Parameters
    ----------
    spec : str
        The encoding; an empty string gives the default (``lissajous``).
    geometry : Geometry, optional
        Source of the default centre and amplitudes (its workspace).

    Returns
    -------
    callable
        ``traj(t_s) -> pose``, shape (..., 3) [m, m, rad].

    Raises
    ------
    ValueError
        On an unknown kind or key, or a bad value; the message names them.

    """
    if not isinstance(spec, str):
        raise ValueError(f'trajectory: expected a string "<kind> key=value ...", got {spec!r}')
    tokens = spec.split()
    if not tokens:
        tokens = ['lissajous']
    kind = tokens[0]
    what = f'trajectory {kind!r}'
    if kind not in _TRAJ_KEYS:
        raise ValueError(f'trajectory: unknown kind {kind!r} '
                         f'(known: {", ".join(TRAJECTORY_KINDS)})')
    if isinstance(geometry, SpatialGeometry):
        kv = _key_values(tokens[1:], what, SPATIAL_TRAJECTORY_KEYS[kind])
        return parse_spatial_trajectory(kind, kv, geometry, number=_number, vector=_vector)
    kv = _key_values(tokens[1:], what, _TRAJ_KEYS[kind])
    (x0, x1), (y0, y1) = _workspace_box(geometry)
    c = ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
    h = ((x1 - x0) / 2.0, (y1 - y0) / 2.0)

    def num(key, default, **kw):
        return _number(kv[key], f'{what}: key {key!r}', **kw) if key in kv else default

    def vec(key, default):
        return _vector(kv[key], 2, f'{what}: key {key!r}') if key in kv else default

    if kind == 'static':
        return StaticTrajectory((num('x', c[0]), num('y', c[1]), wrap_angle(num('phi', 0.0))))
    if kind == 'circle':
        return CircleTrajectory(
            center=vec('center', c), radius_m=num('radius_m', 0.7 * min(h), nonnegative=True),
            period_s=num('period_s', 10.0, positive=True),
            phi_amplitude_rad=num('phi_amplitude_rad', 0.3),
            phi_period_s=num('phi_period_s', 7.0, positive=True),
            phi0_rad=num('phi0_rad', 0.0))
    if kind == 'lissajous':
        freq = vec('frequency_hz', (0.1, 0.15))
        return LissajousTrajectory(
            center=vec('center', c), amplitude_m=vec('amplitude_m', (0.8 * h[0], 0.8 * h[1])),
            frequency_hz=freq, phase_rad=num('phase_rad', math.pi / 2.0),
            phi_amplitude_rad=num('phi_amplitude_rad', 0.35),
            phi_frequency_hz=num('phi_frequency_hz', 0.07), phi0_rad=num('phi0_rad', 0.0))
    # waypoints
    if 'points' not in kv:
        raise ValueError(f"{what}: key 'points' is required "
                         f'(points=x,y,phi;x,y,phi;... in m, m, rad)')
    pts = [_vector(p, 3, f"{what}: key 'points'") for p in kv['points'].split(';') if p]
    if not pts:
        raise ValueError(f"{what}: key 'points' needs at least one x,y,phi")
    loop = kv.get('loop', 'true').lower()
    if loop not in ('true', 'false'):
        raise ValueError(f"{what}: key 'loop' must be true or false, got {kv['loop']!r}")
    return WaypointTrajectory(points=np.array(pts),
                              speed_m_s=num('speed_m_s', 0.2, positive=True),
                              angular_speed_rad_s=num('angular_speed_rad_s', 0.5, positive=True),
                              loop=loop == 'true')


# ---------------------------------------------------------------- sensor model
@dataclass(frozen=True)
class SensorModel:
    """
    Noise and timing of the simulated sensors (build with :meth:`from_geometry`).

    Parameters
    ----------
    length_stddev_m : ndarray, shape (n,) [m]
        Gaussian length noise; 0 = noise-free.
    angle_stddev_rad : ndarray, shape (n,) [rad]
        Gaussian cable-angle noise; 0 = noise-free.  Spatial robot: shape (2n,),
        one per gimbal joint (azimuth, elevation of each cable).
    length_quantum_m : float [m]
        Reel-encoder resolution; readings are rounded to multiples (0 = off).
    angle_quantum_rad : float [rad]
        Angle-encoder resolution on the arm angle (0 = off).
    angle_backlash_rad : float [rad]
        Full width of the angle sensor's dead band (0 = off; the paper cites
        about 1 deg = 0.0175 rad from the cable slots).  The arm follows the
        cable only once the cable has moved half the width past it.
    length_latency_s, angle_latency_s : float [s]
        Delay from measurement to publication of each topic (stamps stay at
        the measurement time).
    angle_stamp_skew_s : float [s]
        Offset added to the angle topic's stamp (clock skew between the two
        sensors): the angles are measured at ``t`` but stamped ``t + skew``.

    """

    length_stddev_m: np.ndarray
    angle_stddev_rad: np.ndarray
    length_quantum_m: float = 0.0
    angle_quantum_rad: float = 0.0
    angle_backlash_rad: float = 0.0
    length_latency_s: float = 0.0
    angle_latency_s: float = 0.0
    angle_stamp_skew_s: float = 0.0

    @classmethod
    def from_geometry(cls, geometry, *, length_stddev_m=None, angle_stddev_rad=None,
                      length_quantum_m=0.0, angle_quantum_rad=0.0, angle_backlash_rad=0.0,
                      length_latency_s=0.0, angle_latency_s=0.0, angle_stamp_skew_s=0.0):
        """
        Sensor model with the geometry's standard deviations unless overridden.

        ``length_stddev_m`` / ``angle_stddev_rad``: None or a negative number
        keeps the YAML's (per cable); 0 switches the noise off; > 0 overrides
        every cable.  All other values must be >= 0 (the skew may be negative).

        Raises
        ------
        ValueError
            Naming the offending parameter.

        """
        def stddev(value, yaml_value, name):
            if value is None:
                return np.array(yaml_value, dtype=float)
            v = _number(value, name)
            return np.array(yaml_value, dtype=float) if v < 0 else \
                np.full(np.shape(yaml_value), v)

        def nonneg(value, name):
            return _number(value, name, nonnegative=True)

        return cls(
            length_stddev_m=stddev(length_stddev_m, geometry.length_stddev, 'length_stddev_m'),
            angle_stddev_rad=stddev(angle_stddev_rad, geometry.angle_stddev,
                                    'angle_stddev_rad'),
            length_quantum_m=nonneg(length_quantum_m, 'length_quantum_m'),
            angle_quantum_rad=nonneg(angle_quantum_rad, 'angle_quantum_rad'),
            angle_backlash_rad=nonneg(angle_backlash_rad, 'angle_backlash_rad'),
            length_latency_s=nonneg(length_latency_s, 'length_latency_s'),
            angle_latency_s=nonneg(angle_latency_s, 'angle_latency_s'),
            angle_stamp_skew_s=_number(angle_stamp_skew_s, 'angle_stamp_skew_s'))


# ---------------------------------------------------------------------- faults
_FAULT_KEYS = ('start_s', 'end_s', 'value', 'probability', 'mode')


@dataclass(frozen=True)
class Fault:
    """
    One injected sensor fault, active for ``start_s <= t < end_s``.

    Parameters
    ----------
    kind : str
        ``'dropout'`` (joint missing from the message, or NaN with
        ``mode='nan'``), ``'stuck'`` (holds the reading it had at ``start_s``),
        ``'bias'`` (adds ``value``), ``'spikes'`` (adds ``±value`` with
        probability ``probability`` per sample), ``'slack'`` (lengths only: reads
        ``value`` too long), ``'silent'`` (the whole topic is not published).
    topic : str
        ``'lengths'`` or ``'angles'``.
    cables : tuple of int
        Indices affected in the topic's values: cables (all of them for
        ``'silent'``); on a spatial robot's angle topic the gimbal joints,
        ``2i`` (azimuth) and ``2i + 1`` (elevation) of cable ``i``.
    start_s, end_s : float [s]
        Window in simulation time (``end_s`` may be ``inf``).
    value : float [m] or [rad]
        Magnitude for bias, spikes, slack (m on lengths, rad on angles; on the
        angle topic it acts on the cable angle theta).
    probability : float
        Per-sample spike probability in [0, 1].
    mode : str
        Dropout mode, ``'missing'`` or ``'nan'``.

    """

    kind: str
    topic: str
    cables: Tuple[int, ...]
    start_s: float = 0.0
    end_s: float = math.inf
    value: float = 0.0
    probability: float = DEFAULT_SPIKE_PROBABILITY
    mode: str = 'missing'

    def active(self, t_s):
        """Whether the fault acts at simulation time ``t_s`` [s]."""
        return self.start_s <= t_s < self.end_s


def _cable_indices(token, geometry, topic, what):
    joints = geometry.length_joints if topic == 'lengths' else geometry.angle_joints
    # a spatial robot's angle topic has two joints per cable: index the joints
    per_cable = 2 if (topic == 'angles' and isinstance(geometry, SpatialGeometry)) else 1
    if token in ('all', '*'):
        return tuple(range(per_cable * geometry.n))
    out = []
    for name in token.split(','):
        if name in geometry.names:
            i = geometry.names.index(name)
            out.extend(range(per_cable * i, per_cable * (i + 1)))
        elif name in joints:
            out.append(joints.index(name))
        else:
            raise ValueError(f'{what}: unknown cable {name!r} (known: '
                             f'{", ".join(geometry.names)}, their {topic} joint names, or all)')
    return tuple(sorted(set(out)))


def parse_fault(spec, geometry):
    """
    Parse one fault ``"<kind> <topic> [<cables>] key=value ..."``.

    ``<cables>`` is a cable name, a joint name of that topic, a comma-separated
    list of them, or ``all`` (default for silent; required otherwise).  On a
    spatial robot's angle topic a cable name means both its gimbal joints, a
    joint name (``cable_3_elevation``) that joint alone.  Keys:
    ``start_s``, ``end_s`` [s] (default 0, inf), ``value`` [m or rad],
    ``probability`` (spikes), ``mode`` (dropout: ``missing`` | ``nan``).
    For ``slack`` the topic may be left out (it is always ``lengths``).

    Examples: ``"dropout lengths cable_1 mode=nan start_s=2 end_s=4"``,
    ``"bias angles cable_3 value=0.05"``, ``"silent angles start_s=5 end_s=7"``.

    Raises
    ------
    ValueError
        Naming the fault, the unknown kind/topic/cable/key or the bad value.

    """
    if not isinstance(spec, str):
        raise ValueError(f'fault: expected a string, got {spec!r}')
    tokens = spec.split()
    what = f'fault {spec.strip()!r}'
    if not tokens:
        raise ValueError('fault: empty fault description')
    kind = tokens[0]
    if kind not in FAULT_KINDS:
        raise ValueError(f'{what}: unknown kind {kind!r} (known: {", ".join(FAULT_KINDS)})')
    positional = [t for t in tokens[1:] if '=' not in t]
    kv = _key_values([t for t in tokens[1:] if '=' in t], what, _FAULT_KEYS)
    if kind == 'slack' and (not positional or positional[0] not in TOPICS):
        positional.insert(0, 'lengths')
    if not positional or positional[0] not in TOPICS:
        raise ValueError(f'{what}: second word must be the topic, one of {", ".join(TOPICS)}')
    topic = positional[0]
    if kind == 'slack' and topic != 'lengths':
        raise ValueError(f'{what}: a slack cable acts on the lengths topic only')
    rest = positional[1:]
    if len(rest) > 1:
        raise ValueError(f'{what}: unexpected words {rest[1:]} (list cables as a,b,c)')
    if kind == 'silent':
        if rest:
            raise ValueError(f'{what}: silent acts on the whole topic; no cable')
        cables = tuple(range(geometry.n))
    else:
        if not rest:
            raise ValueError(f'{what}: which cable? give a cable name, a joint name or all')
        cables = _cable_indices(rest[0], geometry, topic, what)
    start_s = _number(kv.get('start_s', 0.0), f"{what}: key 'start_s'", nonnegative=True)
    end_s = _number(kv.get('end_s', math.inf), f"{what}: key 'end_s'", finite=False)
    if not end_s > start_s:
        raise ValueError(f"{what}: key 'end_s' must be > start_s ({start_s}), got {end_s}")
    default_value = DEFAULT_FAULT_VALUE.get((kind, topic), 0.0)
    value = _number(kv.get('value', default_value), f"{what}: key 'value'")
    probability = _number(kv.get('probability', DEFAULT_SPIKE_PROBABILITY),
                          f"{what}: key 'probability'", nonnegative=True)
    if probability > 1:
        raise ValueError(f"{what}: key 'probability' must be in [0, 1], got {probability}")
    mode = kv.get('mode', 'missing')
    if mode not in ('missing', 'nan'):
        raise ValueError(f"{what}: key 'mode' must be missing or nan, got {mode!r}")
    if 'mode' in kv and kind != 'dropout':
        raise ValueError(f"{what}: key 'mode' applies to dropout only")
    return Fault(kind=kind, topic=topic, cables=cables, start_s=start_s, end_s=end_s,
                 value=value, probability=probability, mode=mode)


def parse_faults(specs, geometry):
    """
    Parse a list of fault strings, or one string with faults separated by ``;``.

    Empty entries are ignored, so ``''`` and ``['']`` mean no fault.

    Returns
    -------
    tuple of Fault

    """
    if isinstance(specs, str):
        specs = specs.split(';')
    try:
        items = list(specs)
    except TypeError:
        raise ValueError(f'faults: expected a list of strings, got {specs!r}') from None
    return tuple(parse_fault(s, geometry) for s in items
                 if not (isinstance(s, str) and not s.strip()))


# ------------------------------------------------------------------- simulator
@dataclass(frozen=True)
class Sample:
    """
    One simulated instant: ground truth and both sensor readings.

    Parameters
    ----------
    t_s : float [s]
        Simulation time (measurement time of both topics).
    pose : ndarray, shape (3,) [m, m, rad], base frame
        Ground truth; ``[x, y, z, qx, qy, qz, qw]`` (7,) for a spatial robot, whose
        angle arrays below have shape (2n,) (azimuth, elevation of each cable's
        gimbal; ``arm_angles`` are the joint values).
    true_lengths : ndarray, shape (n,) [m]
        Geometric lengths of the ground truth on the true robot.
    true_angles : ndarray, shape (n,) [rad]
        Cable angles theta of the ground truth (Eq. 1, 2) on the true robot.
    lengths : ndarray, shape (n,) [m]
        Length readings as the reels report them (NaN for a NaN dropout).
    angles : ndarray, shape (n,) [rad]
        Cable-angle readings theta through the estimator's file (NaN for a NaN
        dropout).
    arm_angles : ndarray, shape (n,) [rad]
        The same readings as sensor-arm angles (what the topic carries).
    length_present, angle_present : ndarray, shape (n,) bool
        False where the joint is missing from the message.
    lengths_published, angles_published : bool
        False while the topic is silent.

    """

    t_s: float
    pose: np.ndarray
    true_lengths: np.ndarray
    true_angles: np.ndarray
    lengths: np.ndarray
    angles: np.ndarray
    arm_angles: np.ndarray
    length_present: np.ndarray
    angle_present: np.ndarray
    lengths_published: bool = True
    angles_published: bool = True


def _quantise(x, q):
    return x if q <= 0.0 else q * np.round(x / q)


class SensorSimulator:
    """
    Stateful simulated sensors of one robot (backlash and stuck values have memory).

    Parameters
    ----------
    geometry : Geometry
        The robot file the estimator reads (arm angles -> cable angles, fault
        cable names, the default trajectory's workspace).
    trajectory : callable, optional
        ``traj(t_s) -> pose (3,)``; default :func:`default_trajectory`.
    sensor_model : SensorModel, optional
        Default: the geometry's standard deviations, no other effect.
    faults : sequence of Fault or str
        Strings are parsed with :func:`parse_fault`.
    seed : int
    true_geometry : Geometry, optional
        The simulated robot (default ``geometry``): its model makes the
        readings; same cables, in the same order.

    Examples
    --------
    >>> from cdpm_fk.core.geometry import Geometry, default_geometry_file
    >>> g = Geometry.from_yaml(default_geometry_file())
    >>> sim = SensorSimulator(g, seed=1, faults=['silent angles start_s=1'])
    >>> s = sim.sample(0.0)
    >>> s.lengths.shape, s.angles_published
    ((3,), True)

    """

    def __init__(self, geometry, *, trajectory=None, sensor_model=None, faults=(), seed=0,
                 true_geometry=None):
        self.geometry = geometry
        self.true_geometry = geometry if true_geometry is None else true_geometry
        if self.true_geometry.n != geometry.n:
            raise ValueError(f'true_geometry: {self.true_geometry.n} cables '
                             f'({self.true_geometry.source or "geometry"}), the estimator\'s '
                             f'file has {geometry.n} ({geometry.source or "geometry"})')
        self.trajectory = trajectory if trajectory is not None else default_trajectory(geometry)
        self.sensor_model = (sensor_model if sensor_model is not None
                             else SensorModel.from_geometry(geometry))
        self.faults = tuple(f if isinstance(f, Fault) else parse_fault(f, geometry)
                            for f in faults)
        noise_seq, fault_seq = np.random.SeedSequence(int(seed)).spawn(2)
        self._noise_rng = np.random.default_rng(noise_seq)
        self._fault_rng = np.random.default_rng(fault_seq)
        self._backlash_theta = None                      # (n,) arm position, theta units
        self._stuck = [None] * len(self.faults)          # held readings per fault

    def _backlash(self, theta):
        """Dead-band (play) operator on the cable angle, width ``angle_backlash_rad``."""
        half = 0.5 * self.sensor_model.angle_backlash_rad
        if half <= 0.0:
            return theta
        if self._backlash_theta is None:
            self._backlash_theta = theta.copy()           # start centred in the play
        d = wrap_angle(theta - self._backlash_theta)      # how far the cable is past the arm
        push = np.where(d > half, d - half, np.where(d < -half, d + half, 0.0))
        self._backlash_theta = wrap_angle(self._backlash_theta + push)
        return self._backlash_theta.copy()

    def sample(self, t_s):
        """
        Simulate one instant.

        Parameters
        ----------
        t_s : float [s]
            Simulation time; call with non-decreasing times (backlash and
            stuck faults have memory).

        Returns
        -------
        Sample

        """
        g, m, true = self.geometry, self.sensor_model, self.true_geometry
        n = g.n
        spatial = isinstance(g, SpatialGeometry)
        pose = np.asarray(self.trajectory(float(t_s)), dtype=float).reshape(7 if spatial else 3)
        rho, theta = true.inverse_kinematics(pose)                # Eq. (1), (2)
        k_angles = theta.shape[-1]                                 # n, or 2n gimbal joints
        # noise is drawn on every call so the streams do not depend on faults
        e_rho = self._noise_rng.standard_normal(n) * m.length_stddev_m
        e_theta = self._noise_rng.standard_normal(k_angles) * m.angle_stddev_rad
        if spatial:             # gimbal angles; joints = the angles through the mount map
            lengths = _quantise(rho + e_rho, m.length_quantum_m)
            arm = _quantise(true.angles_to_joints(self._backlash(theta) + e_theta),
                            m.angle_quantum_rad)
            angles = g.joints_to_angles(arm)                       # the estimator's file
        else:
            lengths = _quantise(true.reported_lengths(rho) + e_rho, m.length_quantum_m)
            arm = _quantise(true.theta_to_arm(self._backlash(theta) + e_theta),
                            m.angle_quantum_rad)
            angles = g.arm_to_theta(arm)                           # the estimator's file
        values = {'lengths': lengths, 'angles': angles}
        present = {'lengths': np.ones(n, bool), 'angles': np.ones(k_angles, bool)}
        published = {'lengths': True, 'angles': True}
        k_draw = max(n, k_angles)
        for k, f in enumerate(self.faults):
            draw = self._fault_rng.random(k_draw)                  # every call, see above
            sign = np.where(self._fault_rng.random(k_draw) < 0.5, -1.0, 1.0)
            if not f.active(t_s):
                self._stuck[k] = None
                continue
            idx = np.array(f.cables, dtype=int)
            v = values[f.topic]
            if f.kind in ('bias', 'slack'):
                v[idx] += f.value
            elif f.kind == 'spikes':
                hit = idx[draw[idx] < f.probability]
                v[hit] += sign[hit] * f.value
            elif f.kind == 'stuck':
                if self._stuck[k] is None:
                    self._stuck[k] = v[idx].copy()
                v[idx] = self._stuck[k]
            elif f.kind == 'dropout':
                if f.mode == 'nan':
                    v[idx] = np.nan
                else:
                    present[f.topic][idx] = False
            elif f.kind == 'silent':
                published[f.topic] = False
        angles = wrap_angle(values['angles'])
        arm = g.angles_to_joints(angles) if spatial else g.theta_to_arm(angles)
        return Sample(t_s=float(t_s), pose=pose, true_lengths=rho, true_angles=theta,
                      lengths=values['lengths'], angles=angles, arm_angles=arm,
                      length_present=present['lengths'], angle_present=present['angles'],
                      lengths_published=published['lengths'],
                      angles_published=published['angles'])

    def run(self, times_s):
        """
        Simulate a sequence of instants; a convenience for tests and studies.

        Parameters
        ----------
        times_s : array_like, shape (N,) [s]
            Simulation times, non-decreasing.

        Returns
        -------
        dict of ndarray
            ``t_s`` (N,), ``pose`` (N, 3), ``true_lengths``, ``true_angles``,
            ``lengths``, ``angles``, ``arm_angles`` (N, n) with NaN where a joint
            is missing or its topic silent, ``length_present``, ``angle_present``
            (N, n) bool, ``lengths_published``, ``angles_published`` (N,) bool.

        """
        samples = [self.sample(t) for t in np.asarray(times_s, dtype=float)]
        out = {}
        for key in ('t_s', 'pose', 'true_lengths', 'true_angles', 'lengths', 'angles',
                    'arm_angles', 'length_present', 'angle_present', 'lengths_published',
                    'angles_published'):
            out[key] = np.array([getattr(s, key) for s in samples])
        for topic, keys in (('length', ('lengths',)), ('angle', ('angles', 'arm_angles'))):
            gone = ~out[f'{topic}_present'] | ~out[f'{topic}s_published'][:, None]
            for key in keys:
                out[key] = np.where(gone, np.nan, out[key])
        return out
