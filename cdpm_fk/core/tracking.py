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
"""

import math

from filterpy.kalman import KalmanFilter
import numpy as np

from .geometry import wrap_angle

__all__ = ['ConstantVelocityTracker', 'cv_process_noise']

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


class ConstantVelocityTracker:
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
        self.accel_psd = np.array([linear_accel_psd, linear_accel_psd, angular_accel_psd],
                                  dtype=float)
        v_lin, v_ang = initial_velocity_stddev
        self._P_vel0 = np.diag([v_lin ** 2, v_lin ** 2, v_ang ** 2])
        self.max_gap_s = float(max_gap_s)
        self.gate_chi2 = gate_chi2
        self.max_gated = int(max_gated)
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self._F = np.eye(6)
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
        if self._t_s is None:
            self._start(t_s, z, R)
            return True
        dt = t_s - self._t_s
        if not (0.0 < dt <= self.max_gap_s):
            self._start(t_s, z, R)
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
        if self.gate_chi2 is not None and self.nis > self.gate_chi2:
            self.gated += 1
            self._consecutive_gated += 1
            if self._consecutive_gated >= self.max_gated:
                self._start(t_s, z, R)
                return True
            return False
        self._consecutive_gated = 0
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
