r"""
Trajectories of a spatial (6-DOF) platform for the simulator.

A trajectory maps the simulation time ``t_s`` [s] to the true pose
``[x, y, z, qx, qy, qz, qw]`` (base frame, unit quaternion platform -> base,
``qw >= 0``; docs/spatial.md).  Orientations are written as roll, pitch, yaw
about the fixed X, Y, Z axes, ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (the
``mount_rpy`` convention of the robot file); tilts (roll, pitch) of up to
+-45 deg and any yaw are meant.  :func:`parse_spatial_trajectory` reads the
text encoding of the ``trajectory`` parameter (docs/simulation.md):

* ``static x= y= z= roll= pitch= yaw=``
* ``circle center=cx,cy,cz radius_m= period_s= tilt_amplitude_rad= tilt_period_s=
  yaw_amplitude_rad= yaw_period_s= yaw0_rad=`` (a horizontal circle while the
  platform rocks: roll and pitch a quarter period apart)
* ``lissajous center=cx,cy,cz amplitude_m=ax,ay,az frequency_hz=fx,fy,fz
  phase_rad= roll_amplitude_rad= pitch_amplitude_rad= yaw_amplitude_rad=
  tilt_frequency_hz=fr,fp yaw_frequency_hz= yaw0_rad=``
* ``waypoints points=x,y,z,roll,pitch,yaw;... speed_m_s= angular_speed_rad_s=
  loop=true|false`` (straight segments, the rotation along the geodesic)

No rclpy here.
"""

from dataclasses import dataclass, field
import math
from typing import Tuple

import numpy as np

from ..core.spatial_geometry import quat_multiply, rotation_error, rotvec_to_quat

__all__ = ['rpy_to_quat', 'SpatialStaticTrajectory', 'SpatialCircleTrajectory',
           'SpatialLissajousTrajectory', 'SpatialWaypointTrajectory',
           'parse_spatial_trajectory', 'SPATIAL_TRAJECTORY_KEYS']


def rpy_to_quat(roll, pitch, yaw):
    """
    Quaternions ``(x, y, z, w)``, ``w >= 0``, of ``Rz(yaw) Ry(pitch) Rx(roll)``.

    Parameters
    ----------
    roll : array_like [rad]
        Rotation about the fixed X axis (applied first).
    pitch : array_like [rad]
        About the fixed Y axis.
    yaw : array_like [rad]
        About the fixed Z axis (applied last); the three broadcast together.

    Returns
    -------
    ndarray, shape (..., 4)

    """
    r, p, y = np.broadcast_arrays(*(0.5 * np.asarray(a, dtype=float) for a in (roll, pitch,
                                                                               yaw)))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    q = np.stack([sr * cp * cy - cr * sp * sy,
                  cr * sp * cy + sr * cp * sy,
                  cr * cp * sy - sr * sp * cy,
                  cr * cp * cy + sr * sp * sy], axis=-1)
    return q * np.where(q[..., 3:4] < 0.0, -1.0, 1.0)


def _pose(x, y, z, roll, pitch, yaw):
    x, y, z, roll, pitch, yaw = np.broadcast_arrays(x, y, z, roll, pitch, yaw)
    return np.concatenate([np.stack([x, y, z], -1), rpy_to_quat(roll, pitch, yaw)], -1)


@dataclass(frozen=True)
class SpatialStaticTrajectory:
    """
    The platform at rest.

    Parameters
    ----------
    pose : tuple of 7 float, ``[x, y, z, qx, qy, qz, qw]`` [m, quaternion], base frame

    """

    pose: Tuple[float, ...]

    def __call__(self, t_s):
        """Pose at ``t_s``: array_like [s] -> ndarray, shape (..., 7)."""
        t = np.asarray(t_s, dtype=float)
        return np.broadcast_to(np.array(self.pose, dtype=float), t.shape + (7,)).copy()


@dataclass(frozen=True)
class SpatialCircleTrajectory:
    r"""
    A horizontal circle at constant speed while the platform rocks and turns.

    .. math::
        p = c + r(\cos w t, \sin w t, 0), \;
        \mathrm{roll} = A_t \sin(2\pi t/T_t), \; \mathrm{pitch} = A_t \cos(2\pi t/T_t), \;
        \mathrm{yaw} = \psi_0 + A_\psi \sin(2\pi t/T_\psi)

    Parameters
    ----------
    center : tuple of 3 float [m], base frame
    radius_m, period_s : float [m], [s]
    tilt_amplitude_rad, tilt_period_s : float [rad], [s]
    yaw_amplitude_rad, yaw_period_s, yaw0_rad : float [rad], [s], [rad]

    """

    center: Tuple[float, float, float]
    radius_m: float
    period_s: float
    tilt_amplitude_rad: float = 0.2
    tilt_period_s: float = 7.0
    yaw_amplitude_rad: float = 0.3
    yaw_period_s: float = 11.0
    yaw0_rad: float = 0.0

    def __call__(self, t_s):
        """Pose at ``t_s``: array_like [s] -> ndarray, shape (..., 7)."""
        t = np.asarray(t_s, dtype=float)
        w = 2.0 * np.pi * t / self.period_s
        a = 2.0 * np.pi * t / self.tilt_period_s
        c = self.center
        return _pose(c[0] + self.radius_m * np.cos(w), c[1] + self.radius_m * np.sin(w),
                     c[2] + 0.0 * t, self.tilt_amplitude_rad * np.sin(a),
                     self.tilt_amplitude_rad * np.cos(a),
                     self.yaw0_rad + self.yaw_amplitude_rad
                     * np.sin(2.0 * np.pi * t / self.yaw_period_s))


@dataclass(frozen=True)
class SpatialLissajousTrajectory:
    r"""
    A 3D Lissajous figure with sinusoidal roll, pitch and yaw: the default.

    .. math::
        p_k = c_k + A_k \sin(2\pi f_k t + \psi\,[k = 0]), \;
        \mathrm{roll} = A_r \sin(2\pi f_r t), \; \mathrm{pitch} = A_p \sin(2\pi f_p t), \;
        \mathrm{yaw} = \psi_0 + A_\psi \sin(2\pi f_\psi t)

    Parameters
    ----------
    center, amplitude_m, frequency_hz : tuple of 3 float [m], [m], [Hz]
    phase_rad : float [rad]
        Phase of x.
    roll_amplitude_rad, pitch_amplitude_rad, yaw_amplitude_rad : float [rad]
    tilt_frequency_hz : tuple of 2 float [Hz]
        Of roll and pitch.
    yaw_frequency_hz, yaw0_rad : float [Hz], [rad]

    """

    center: Tuple[float, float, float]
    amplitude_m: Tuple[float, float, float]
    frequency_hz: Tuple[float, float, float] = (0.1, 0.15, 0.07)
    phase_rad: float = math.pi / 2.0
    roll_amplitude_rad: float = 0.2
    pitch_amplitude_rad: float = 0.2
    yaw_amplitude_rad: float = 0.35
    tilt_frequency_hz: Tuple[float, float] = (0.05, 0.065)
    yaw_frequency_hz: float = 0.07
    yaw0_rad: float = 0.0

    def __call__(self, t_s):
        """Pose at ``t_s``: array_like [s] -> ndarray, shape (..., 7)."""
        t = np.asarray(t_s, dtype=float)
        two_pi = 2.0 * np.pi
        c, a, f = self.center, self.amplitude_m, self.frequency_hz
        xyz = [c[k] + a[k] * np.sin(two_pi * f[k] * t + (self.phase_rad if k == 0 else 0.0))
               for k in range(3)]
        return _pose(*xyz, self.roll_amplitude_rad * np.sin(two_pi * self.tilt_frequency_hz[0]
                                                            * t),
                     self.pitch_amplitude_rad * np.sin(two_pi * self.tilt_frequency_hz[1] * t),
                     self.yaw0_rad + self.yaw_amplitude_rad
                     * np.sin(two_pi * self.yaw_frequency_hz * t))


@dataclass(frozen=True)
class SpatialWaypointTrajectory:
    """
    Straight segments between 6-DOF waypoints, each at the speed limits given.

    A segment from ``(p_a, R_a)`` to ``(p_b, R_b)`` lasts
    ``max(|p_b - p_a| / speed_m_s, |log(R_b R_a^T)| / angular_speed_rad_s)``;
    the position is interpolated linearly, the rotation along the geodesic,
    ``R(s) = exp(s log(R_b R_a^T)) R_a``.  With ``loop`` the path returns to
    the first waypoint and repeats; otherwise the platform stops at the last.

    Parameters
    ----------
    points : ndarray, shape (m, 6) [m, m, m, rad, rad, rad]
        ``x, y, z, roll, pitch, yaw`` of each waypoint, m >= 1.
    speed_m_s, angular_speed_rad_s : float [m/s], [rad/s]
    loop : bool

    """

    points: np.ndarray
    speed_m_s: float = 0.2
    angular_speed_rad_s: float = 0.5
    loop: bool = True
    _knots_s: np.ndarray = field(init=False, repr=False)
    _poses: np.ndarray = field(init=False, repr=False)
    _rotvecs: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        pts = np.array(self.points, dtype=float).reshape(-1, 6)
        if self.loop and len(pts) > 1:
            pts = np.vstack([pts, pts[:1]])
        poses = _pose(pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3], pts[:, 4], pts[:, 5])
        rv = rotation_error(poses[1:, 3:], poses[:-1, 3:])          # log(R_b R_a^T)
        dur = np.maximum(np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1)
                         / self.speed_m_s,
                         np.linalg.norm(rv, axis=1) / self.angular_speed_rad_s)
        object.__setattr__(self, 'points', pts)
        object.__setattr__(self, '_poses', poses)
        object.__setattr__(self, '_rotvecs', rv)
        object.__setattr__(self, '_knots_s', np.concatenate([[0.0], np.cumsum(dur)]))

    @property
    def period_s(self):
        """Duration of one pass over the waypoints [s]."""
        return float(self._knots_s[-1])

    def __call__(self, t_s):
        """Pose at ``t_s``: array_like [s] -> ndarray, shape (..., 7)."""
        t = np.asarray(t_s, dtype=float)
        if self.period_s <= 0.0:
            return SpatialStaticTrajectory(tuple(self._poses[0]))(t)
        tt = np.mod(t, self.period_s) if self.loop else np.clip(t, 0.0, self.period_s)
        k = np.clip(np.searchsorted(self._knots_s, tt, side='right') - 1, 0,
                    len(self._rotvecs) - 1)
        span = self._knots_s[k + 1] - self._knots_s[k]
        s = np.where(span > 0, (tt - self._knots_s[k]) / np.where(span > 0, span, 1.0), 1.0)
        a, b = self._poses[k], self._poses[k + 1]
        pos = a[..., :3] + s[..., None] * (b[..., :3] - a[..., :3])
        q = quat_multiply(rotvec_to_quat(s[..., None] * self._rotvecs[k]), a[..., 3:])
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        q = q * np.where(q[..., 3:4] < 0.0, -1.0, 1.0)
        return np.concatenate([pos, q], -1)


SPATIAL_TRAJECTORY_KEYS = {
    'static': ('x', 'y', 'z', 'roll', 'pitch', 'yaw'),
    'circle': ('center', 'radius_m', 'period_s', 'tilt_amplitude_rad', 'tilt_period_s',
               'yaw_amplitude_rad', 'yaw_period_s', 'yaw0_rad'),
    'lissajous': ('center', 'amplitude_m', 'frequency_hz', 'phase_rad', 'roll_amplitude_rad',
                  'pitch_amplitude_rad', 'yaw_amplitude_rad', 'tilt_frequency_hz',
                  'yaw_frequency_hz', 'yaw0_rad'),
    'waypoints': ('points', 'speed_m_s', 'angular_speed_rad_s', 'loop'),
}


def _box(geometry):
    """Workspace ((xmin, xmax), (ymin, ymax), (zmin, zmax)); the inner half of the anchors."""
    if geometry.workspace is not None:
        return np.array(geometry.workspace, dtype=float)
    lo, hi = geometry.anchors.min(axis=0), geometry.anchors.max(axis=0)
    c, half = (lo + hi) / 2.0, np.maximum((hi - lo) / 4.0, 0.1)
    return np.stack([c - half, c + half], axis=1)


def parse_spatial_trajectory(kind, kv, geometry, *, number, vector):
    """
    Build a spatial trajectory from its parsed text encoding (module docstring).

    Parameters
    ----------
    kind : str
        One of :data:`SPATIAL_TRAJECTORY_KEYS`.
    kv : dict str -> str
        The ``key=value`` pairs (unknown keys already refused).
    geometry : SpatialGeometry
        Its workspace sets the default centre (``c``) and amplitudes (``0.8 h``
        of the half-extent ``h``; circle radius ``0.7 min(h_x, h_y)``).
    number : callable
        ``number(text, what, **checks) -> float`` raising a ValueError naming ``what``.
    vector : callable
        ``vector(text, k, what) -> tuple`` of ``k`` numbers, likewise.

    Returns
    -------
    callable
        ``traj(t_s) -> pose`` (..., 7).

    """
    what = f'trajectory {kind!r}'
    box = _box(geometry)
    c, h = tuple(box.mean(axis=1)), tuple((box[:, 1] - box[:, 0]) / 2.0)

    def num(key, default, **kw):
        return number(kv[key], f'{what}: key {key!r}', **kw) if key in kv else default

    def vec(key, default, k=3):
        return vector(kv[key], k, f'{what}: key {key!r}') if key in kv else default

    if kind == 'static':
        xyz = [num(k, c[i]) for i, k in enumerate('xyz')]
        return SpatialStaticTrajectory(tuple(_pose(*xyz, num('roll', 0.0), num('pitch', 0.0),
                                                   num('yaw', 0.0)).tolist()))
    if kind == 'circle':
        return SpatialCircleTrajectory(
            center=vec('center', c),
            radius_m=num('radius_m', 0.7 * min(h[0], h[1]), nonnegative=True),
            period_s=num('period_s', 10.0, positive=True),
            tilt_amplitude_rad=num('tilt_amplitude_rad', 0.2),
            tilt_period_s=num('tilt_period_s', 7.0, positive=True),
            yaw_amplitude_rad=num('yaw_amplitude_rad', 0.3),
            yaw_period_s=num('yaw_period_s', 11.0, positive=True),
            yaw0_rad=num('yaw0_rad', 0.0))
    if kind == 'lissajous':
        return SpatialLissajousTrajectory(
            center=vec('center', c), amplitude_m=vec('amplitude_m', tuple(0.8 * x for x in h)),
            frequency_hz=vec('frequency_hz', (0.1, 0.15, 0.07)),
            phase_rad=num('phase_rad', math.pi / 2.0),
            roll_amplitude_rad=num('roll_amplitude_rad', 0.2),
            pitch_amplitude_rad=num('pitch_amplitude_rad', 0.2),
            yaw_amplitude_rad=num('yaw_amplitude_rad', 0.35),
            tilt_frequency_hz=vec('tilt_frequency_hz', (0.05, 0.065), k=2),
            yaw_frequency_hz=num('yaw_frequency_hz', 0.07), yaw0_rad=num('yaw0_rad', 0.0))
    if 'points' not in kv:
        raise ValueError(f"{what}: key 'points' is required (points=x,y,z,roll,pitch,yaw;... "
                         f"in m and rad)")
    pts = [vector(p, 6, f"{what}: key 'points'") for p in kv['points'].split(';') if p]
    if not pts:
        raise ValueError(f"{what}: key 'points' needs at least one x,y,z,roll,pitch,yaw")
    loop = kv.get('loop', 'true').lower()
    if loop not in ('true', 'false'):
        raise ValueError(f"{what}: key 'loop' must be true or false, got {kv['loop']!r}")
    return SpatialWaypointTrajectory(points=np.array(pts),
                                     speed_m_s=num('speed_m_s', 0.2, positive=True),
                                     angular_speed_rad_s=num('angular_speed_rad_s', 0.5,
                                                             positive=True),
                                     loop=loop == 'true')
