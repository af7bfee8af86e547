r"""
Optional temporal filter: constant-velocity Kalman filter over (x, y, phi).

Pure numpy/filterpy core (no rclpy).  State and model:

.. math::
    s = (x, y, \phi, v_x, v_y, \omega), \qquad
    s_{k+1} = F(\Delta t) s_k + w_k, \qquad
    F = \begin{bmatrix} I_3 & \Delta t I_3 \\ 0 & I_3 \end{bmatrix},

with white-noise acceleration of power spectral density ``q_j`` per axis, so
per axis ``Q_j = q_j [[dt^3/3, dt^2/2], [dt^2/2, dt]]``.  The measurement is
the pose estimate itself, ``z = H s + v``, ``H = [I_3, 0]``, ``v ~ N(0, R)``
with ``R`` the estimator's covariance.  Angles: the innovation of phi is
wrapped to (-pi, pi] before the update and phi is wrapped after it, so the
filter is continuous across +-pi.

filterpy's update uses the Joseph form ``P = (I-KH)P(I-KH)' + KRK'``, which
keeps ``P`` symmetric positive definite with a per-call ``R``.

:class:`SpatialConstantVelocityTracker` is the same filter for a spatial
(6-DOF) robot, as an error-state filter on the rotation group
(docs/ros_spatial.md): nominal state ``(t, q, v, omega)`` (position, unit
quaternion, linear velocity, angular velocity about the fixed base axes), a
12-dimensional error state ``(dt, dtheta, dv, domega)`` with the rotation
error about the fixed axes (``R_true = exp([dtheta]x) R_hat``, the
convention of the estimator's covariance), filterpy's Kalman filter on that
error state.
"""

import math

from filterpy.kalman import KalmanFilter
import numpy as np

from .geometry import wrap_angle

__all__ = ['ConstantVelocityTracker', 'cv_process_noise', 'SpatialConstantVelocityTracker',
           'so3_exp', 'so3_left_jacobian', 'cv_process_noise_axes']

#: 99.9 % point of the chi-square distribution with 3 degrees of freedom.
CHI2_3DOF_999 = 16.266


def cv_process_noise(dt_s, accel_psd):
    """
    Discrete process noise of a constant-velocity model.

    Parameters
    ----------
    dt_s : float [s]
        Time step, > 0.
    accel_psd : array_like, shape (3,) [m^2/s^3, m^2/s^3, rad^2/s^3]
        Power spectral density of the white acceleration on x, y, phi.

    Returns
    -------
    ndarray, shape (6, 6)
        ``Q`` for the state ``(x, y, phi, vx, vy, omega)``.

    """
    q = np.asarray(accel_psd, dtype=float)
    Q = np.zeros((6, 6))
    i = np.arange(3)
    Q[i, i] = q * dt_s ** 3 / 3.0          # position
    Q[i, i + 3] = Q[i + 3, i] = q * dt_s ** 2 / 2.0
    Q[i + 3, i + 3] = q * dt_s              # velocity
    return Q


class _GatedTracker:
    """
    What both constant-velocity filters share: gap restarts and innovation gating.

    A measurement after more than ``max_gap_s`` (or not after the last one)
    restarts the filter on it; one whose NIS exceeds ``gate_chi2`` is gated out
    (the state stays the prediction), and ``max_gated`` gated in a row restart
    the filter on the last one (the platform really moved).
    """

    def _init_gating(self, accel_psd, P_vel0, max_gap_s, gate_chi2, max_gated):
        self.accel_psd = accel_psd
        self._P_vel0 = P_vel0
        self.max_gap_s = float(max_gap_s)
        self.gate_chi2 = gate_chi2
        self.max_gated = int(max_gated)
        self._t_s = None
        self._consecutive_gated = 0
        self.nis = math.nan
        self.restarts = 0
        self.gated = 0

    @property
    def initialized(self) -> bool:
        """Tell whether a measurement has been taken in since the last (re)start."""
        return self._t_s is not None

    def reset(self):
        """Forget the state; the next measurement restarts the filter."""
        self._t_s = None
        self._consecutive_gated = 0

    def _step(self, t_s, z, R):
        """Return the step ``dt`` [s] to predict over, or None where ``z`` restarted the filter."""
        if self._t_s is not None:
            dt = t_s - self._t_s
            if 0.0 < dt <= self.max_gap_s:
                return dt
        self._start(t_s, z, R)
        return None

    def _gate(self, t_s, z, R):
        """
        Gate on ``self.nis``: None to take ``z`` in, else the value :meth:`update` returns.

        False: gated out, the state is the prediction; True: ``max_gated`` in a
        row, the filter restarted on ``z``.
        """
        if self.gate_chi2 is not None and self.nis > self.gate_chi2:
            self.gated += 1
            self._consecutive_gated += 1
            if self._consecutive_gated >= self.max_gated:
                self._start(t_s, z, R)
                return True
            return False
        self._consecutive_gated = 0
        return None


class ConstantVelocityTracker(_GatedTracker):
    """
    Constant-velocity Kalman filter over the planar pose (filterpy).

    Parameters
    ----------
    linear_accel_psd : float [m^2/s^3]
        White-acceleration spectral density of x and y, > 0.
    angular_accel_psd : float [rad^2/s^3]
        White-acceleration spectral density of phi, > 0.
    initial_velocity_stddev : (float, float) [m/s, rad/s]
        Prior standard deviation of the linear and angular velocity at a (re)start.
    max_gap_s : float [s]
        A gap between measurements longer than this, or a time going backwards,
        restarts the filter from the next measurement.
    gate_chi2 : float or None
        Normalised innovation squared above which a measurement is not used
        (None: no gate).  After ``max_gated`` consecutive gated measurements
        the filter restarts from the measurement.
    max_gated : int

    Attributes
    ----------
    kf : filterpy.kalman.KalmanFilter
        The filter (``x`` shape (6, 1), ``P`` shape (6, 6), ``y``, ``S``).
    nis : float
        Normalised innovation squared ``y' S^-1 y`` of the last measurement
        (chi-square, 3 dof, when the filter is consistent).
    restarts, gated : int
        Counters.

    """

    def __init__(self, *, linear_accel_psd=1.0, angular_accel_psd=1.0,
                 initial_velocity_stddev=(1.0, 1.0), max_gap_s=1.0,
                 gate_chi2=None, max_gated=5):
        if not (linear_accel_psd > 0 and angular_accel_psd > 0):
            raise ValueError('accel spectral densities must be > 0')
        v_lin, v_ang = initial_velocity_stddev
        self._init_gating(
            np.array([linear_accel_psd, linear_accel_psd, angular_accel_psd], dtype=float),
            np.diag([v_lin ** 2, v_lin ** 2, v_ang ** 2]), max_gap_s, gate_chi2, max_gated)
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self._F = np.eye(6)

    def _start(self, t_s, pose, R):
        kf = self.kf
        kf.x = np.concatenate([pose, np.zeros(3)]).reshape(6, 1)
        P = np.zeros((6, 6))
        P[:3, :3] = R
        P[3:, 3:] = self._P_vel0
        kf.P = P
        self._t_s = t_s
        self._consecutive_gated = 0
        self.nis = math.nan
        self.restarts += 1

    def update(self, t_s, pose, covariance):
        """
        Take in a pose estimate at time ``t_s``.

        Parameters
        ----------
        t_s : float [s]
            Measurement time.
        pose : array_like, shape (3,) [m, m, rad]
            Pose estimate ``(x, y, phi)`` (the measurement ``z``).
        covariance : array_like, shape (3, 3)
            Covariance of ``pose`` (the measurement noise ``R``).

        Returns
        -------
        bool
            False if the measurement was gated out (the state is the prediction).

        """
        z = np.asarray(pose, dtype=float)
        R = np.asarray(covariance, dtype=float)
        dt = self._step(t_s, z, R)
        if dt is None:                                  # (re)started on z
            return True
        kf = self.kf
        F = self._F
        F[0, 3] = F[1, 4] = F[2, 5] = dt
        kf.predict(F=F, Q=cv_process_noise(dt, self.accel_psd))    # x = Fx, P = FPF' + Q
        self._t_s = t_s
        # wrap the phi innovation: z' = Hx + wrap(z - Hx) on phi
        phi_pred = kf.x[2, 0]
        z_adj = np.array([z[0], z[1], phi_pred + wrap_angle(z[2] - phi_pred)]).reshape(3, 1)
        y = z_adj - kf.H @ kf.x                         # y = z - Hx
        S = kf.P[:3, :3] + R                            # S = HPH' + R
        self.nis = float(y[:, 0] @ np.linalg.solve(S, y[:, 0]))
        gated = self._gate(t_s, z, R)
        if gated is not None:
            return gated
        kf.update(z_adj, R=R)                           # Joseph-form update
        kf.x[2, 0] = wrap_angle(kf.x[2, 0])
        kf.P = 0.5 * (kf.P + kf.P.T)
        return True

    @property
    def pose(self):
        """Return the filtered pose ``(x, y, phi)``, shape (3,) [m, m, rad]."""
        return self.kf.x[:3, 0].copy()

    @property
    def velocity(self):
        """Return the filtered velocity ``(vx, vy, omega)`` [m/s, m/s, rad/s], base frame."""
        return self.kf.x[3:, 0].copy()

    @property
    def covariance(self):
        """Return the covariance of the state ``(x, y, phi, vx, vy, omega)``, shape (6, 6)."""
        return self.kf.P.copy()


# ------------------------------------------------------------------ spatial (6-DOF)
def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def so3_exp(phi):
    """Rotation matrix ``exp([phi]x)`` of a rotation vector ``phi`` (3,) [rad] (Rodrigues)."""
    phi = np.asarray(phi, dtype=float)
    th = math.sqrt(float(phi @ phi))
    K = _skew(phi)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th ** 2 * K @ K


def so3_left_jacobian(phi):
    r"""
    Left Jacobian of SO(3), ``exp([phi + d]x) = exp([J_l(phi) d]x) exp([phi]x)`` (first order).

    ``phi`` : array_like, shape (3,) [rad]; returns ndarray, shape (3, 3).

    .. math::
        J_l(\phi) = I + \frac{1 - \cos\theta}{\theta^2} [\phi]_\times
                  + \frac{\theta - \sin\theta}{\theta^3} [\phi]_\times^2
    """
    phi = np.asarray(phi, dtype=float)
    th = math.sqrt(float(phi @ phi))
    K = _skew(phi)
    if th < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (np.eye(3) + (1.0 - math.cos(th)) / th ** 2 * K
            + (th - math.sin(th)) / th ** 3 * K @ K)


def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def _rotvec_quat(v):
    th = math.sqrt(float(v @ v))
    k = math.sin(0.5 * th) / th if th > 1e-12 else 0.5
    return np.array([v[0] * k, v[1] * k, v[2] * k, math.cos(0.5 * th)])


def _quat_log_left(q_a, q_b):
    """Rotation vector ``log(R_a R_b^T)`` (fixed axes) of two unit quaternions (x, y, z, w)."""
    d = _quat_mul(q_a, np.array([-q_b[0], -q_b[1], -q_b[2], q_b[3]]))
    if d[3] < 0.0:
        d = -d
    s = math.sqrt(float(d[:3] @ d[:3]))
    if s < 1e-12:
        return 2.0 * d[:3]
    return d[:3] * (2.0 * math.atan2(s, d[3]) / s)


class SpatialConstantVelocityTracker(_GatedTracker):
    r"""
    Constant-velocity error-state Kalman filter of a 6-DOF pose (filterpy).

    Nominal state: position ``t`` [m], orientation ``q`` (x, y, z, w), linear
    velocity ``v`` [m/s] and angular velocity ``omega`` [rad/s], all in the
    base frame (``omega`` about the fixed base axes).  Motion model over a
    step ``dt``:

    .. math::
        t \leftarrow t + v\,dt, \quad R \leftarrow \exp([\omega\,dt]_\times) R,
        \quad v, \omega \text{ constant + white acceleration}

    Error state ``e = (dt, dtheta, dv, domega)`` (12,), the rotation error about
    the fixed axes, ``R_true = exp([dtheta]x) R_hat``.  Linearised transition
    (from ``exp(a) exp(b) = exp(Ad_a b) exp(a)`` and the left Jacobian):

    .. math::
        F = \begin{bmatrix} I & 0 & dt I & 0 \\
            0 & \exp([\omega dt]_\times) & 0 & dt J_l(\omega dt) \\
            0 & 0 & I & 0 \\ 0 & 0 & 0 & I \end{bmatrix},

    process noise :func:`cv_process_noise` per axis (linear PSD on the
    position axes, angular on the rotation axes).  The measurement is the
    estimator's pose with its 6x6 covariance ``R`` (fixed axes); the
    innovation is ``y = (t_meas - t_hat, log(R_meas R_hat^T))``, ``H = [I_6, 0]``.
    After filterpy's Joseph-form update the error ``K y`` is moved into the
    nominal state (``q <- q(dtheta) * q``) and the covariance is mapped
    through the reset Jacobian ``G = blockdiag(I, I + [dtheta]x / 2, I, I)``.

    Parameters
    ----------
    linear_accel_psd : float [m^2/s^3]
        White-acceleration spectral density of x, y and z, > 0.
    angular_accel_psd : float [rad^2/s^3]
        White angular-acceleration spectral density of each rotation axis, > 0.
    initial_velocity_stddev : (float, float) [m/s, rad/s]
        Prior standard deviation of the linear and angular velocity at a (re)start.
    max_gap_s : float [s]
        A gap longer than this, or time going backwards, restarts the filter.
    gate_chi2 : float or None
        NIS (6 dof) above which a measurement is not used (None: no gate); after
        ``max_gated`` consecutive gated measurements the filter restarts.
    max_gated : int

    Attributes
    ----------
    kf : filterpy.kalman.KalmanFilter
        Filter of the error state (``P`` shape (12, 12)).
    nis : float
        Normalised innovation squared of the last measurement (6 dof).
    restarts, gated : int

    """

    def __init__(self, *, linear_accel_psd=1.0, angular_accel_psd=1.0,
                 initial_velocity_stddev=(1.0, 1.0), max_gap_s=1.0,
                 gate_chi2=None, max_gated=5):
        if not (linear_accel_psd > 0 and angular_accel_psd > 0):
            raise ValueError('accel spectral densities must be > 0')
        v_lin, v_ang = initial_velocity_stddev
        self._init_gating(
            np.array([linear_accel_psd] * 3 + [angular_accel_psd] * 3, dtype=float),
            np.diag([v_lin ** 2] * 3 + [v_ang ** 2] * 3), max_gap_s, gate_chi2, max_gated)
        self.kf = KalmanFilter(dim_x=12, dim_z=6)
        self.kf.H = np.hstack([np.eye(6), np.zeros((6, 6))])
        self._t = np.zeros(3)
        self._q = np.array([0.0, 0.0, 0.0, 1.0])
        self._vel = np.zeros(6)

    def _start(self, t_s, pose, R):
        self._t = pose[:3].copy()
        self._q = pose[3:] / np.linalg.norm(pose[3:])
        self._vel = np.zeros(6)
        P = np.zeros((12, 12))
        P[:6, :6] = R
        P[6:, 6:] = self._P_vel0
        self.kf.x = np.zeros((12, 1))
        self.kf.P = P
        self._t_s = t_s
        self._consecutive_gated = 0
        self.nis = math.nan
        self.restarts += 1

    def transition(self, dt):
        """Error-state transition matrix ``F`` (12, 12) of a step ``dt`` [s] (class doc)."""
        w_dt = self._vel[3:] * dt
        F = np.eye(12)
        F[0:3, 6:9] = dt * np.eye(3)
        F[3:6, 3:6] = so3_exp(w_dt)
        F[3:6, 9:12] = dt * so3_left_jacobian(w_dt)
        return F

    def update(self, t_s, pose, covariance):
        """
        Take in a pose estimate at time ``t_s``.

        Parameters
        ----------
        t_s : float [s]
            Measurement time.
        pose : array_like, shape (7,) [m, quaternion (x, y, z, w)]
            Pose estimate ``[x, y, z, qx, qy, qz, qw]``.
        covariance : array_like, shape (6, 6)
            Its covariance over ``(x, y, z, rot X, rot Y, rot Z)`` (fixed axes).

        Returns
        -------
        bool
            False if the measurement was gated out (the state is the prediction).

        """
        z = np.asarray(pose, dtype=float)
        R = np.asarray(covariance, dtype=float)
        dt = self._step(t_s, z, R)
        if dt is None:                                  # (re)started on z
            return True
        kf = self.kf
        F = self.transition(dt)
        kf.x = np.zeros((12, 1))
        Q = np.zeros((12, 12))
        Qp = cv_process_noise_axes(dt, self.accel_psd)
        Q[:6, :6], Q[:6, 6:], Q[6:, :6], Q[6:, 6:] = Qp
        kf.predict(F=F, Q=Q)                                 # P = FPF' + Q
        self._t = self._t + self._vel[:3] * dt
        self._q = _quat_mul(_rotvec_quat(self._vel[3:] * dt), self._q)
        self._q /= np.linalg.norm(self._q)
        self._t_s = t_s
        y = np.concatenate([z[:3] - self._t, _quat_log_left(z[3:] / np.linalg.norm(z[3:]),
                                                            self._q)])
        S = kf.P[:6, :6] + R
        self.nis = float(y @ np.linalg.solve(S, y))
        gated = self._gate(t_s, z, R)
        if gated is not None:
            return gated
        kf.update(y.reshape(6, 1), R=R)                      # Joseph form
        d = kf.x[:, 0].copy()
        self._t = self._t + d[:3]
        self._q = _quat_mul(_rotvec_quat(d[3:6]), self._q)
        self._q /= np.linalg.norm(self._q)
        self._vel = self._vel + d[6:]
        G = np.eye(12)
        G[3:6, 3:6] += 0.5 * _skew(d[3:6])
        P = G @ kf.P @ G.T
        kf.P = 0.5 * (P + P.T)
        kf.x = np.zeros((12, 1))
        return True

    @property
    def pose(self):
        """Return the filtered pose ``[x, y, z, qx, qy, qz, qw]`` (``qw >= 0``), shape (7,)."""
        q = self._q if self._q[3] >= 0.0 else -self._q
        return np.concatenate([self._t, q])

    @property
    def velocity(self):
        """Return ``(vx, vy, vz, wx, wy, wz)`` [m/s, rad/s], base frame (fixed axes), (6,)."""
        return self._vel.copy()

    @property
    def covariance(self):
        """Covariance (12, 12) of ``(x, y, z, rot X, rot Y, rot Z, vx, vy, vz, wx, wy, wz)``."""
        return self.kf.P.copy()


def cv_process_noise_axes(dt_s, accel_psd):
    """
    Blocks of the constant-velocity process noise of ``k`` independent axes.

    Parameters
    ----------
    dt_s : float [s]
        Time step, > 0.
    accel_psd : array_like, shape (k,)
        White-acceleration spectral density of each axis.

    Returns
    -------
    tuple of ndarray, each shape (k, k)
        ``(Q_pp, Q_pv, Q_vp, Q_vv)``: diagonal ``q dt^3/3``, ``q dt^2/2`` (twice)
        and ``q dt``, the blocks of :func:`cv_process_noise` for any ``k``.

    """
    q = np.asarray(accel_psd, dtype=float)
    return (np.diag(q * dt_s ** 3 / 3.0), np.diag(q * dt_s ** 2 / 2.0),
            np.diag(q * dt_s ** 2 / 2.0), np.diag(q * dt_s))
