"""
Robot geometry of a planar cable-driven parallel mechanism (CDPM).

Conventions (Garant et al. 2017, Sect. 2; REP-103):

* Pose ``x = (x, y, phi)``: platform origin O' in the base frame [m] and the
  platform orientation phi [rad], counter-clockwise from the base X axis,
  wrapped to (-pi, pi].
* Cable i leaves the fixed anchor ``b_i`` (base frame) and reaches the platform
  point ``P_i = t + Q(phi) p'_i``.  Its length is ``rho_i = |P_i - b_i|`` and its
  angle ``theta_i`` is the direction of ``P_i - b_i`` from the base X axis.
* The cable-angle sensor reports an arm angle ``a_i``; the cable angle is
  ``theta_i = angle_sign_i * a_i + angle_offset_i`` (identity by default).

Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Optional, Tuple

import numpy as np

__all__ = ['Geometry', 'wrap_angle', 'default_geometry_file']

DEFAULT_LENGTH_STDDEV_M = 0.015
DEFAULT_ANGLE_STDDEV_RAD = 0.02
DEFAULT_FRAME_ID = 'cdpm_base'
_MIN_ANCHOR_DISTANCE_M = 1e-6


def wrap_angle(angle):
    """
    Wrap angles to (-pi, pi].

    Parameters
    ----------
    angle : array_like [rad]

    Returns
    -------
    ndarray or float [rad], same shape, in (-pi, pi]

    """
    a = np.asarray(angle, dtype=float)
    w = np.pi - np.mod(np.pi - a, 2.0 * np.pi)   # maps to (-pi, pi]
    return float(w) if w.ndim == 0 else w


def default_geometry_file() -> Path:
    """
    Return the path of the package's default robot YAML.

    Looked up in the colcon install first (``share/cdpm_fk/config`` through the
    ament index), then beside the source checkout (``<repo>/config``).
    """
    name = 'default_robot.yaml'
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('cdpm_fk'))
        candidate = share / 'config' / name
        if candidate.is_file():
            return candidate
    except Exception:  # noqa: BLE001 - not installed through colcon / no ament index
        pass
    candidate = Path(__file__).resolve().parents[2] / 'config' / name
    if candidate.is_file():
        return candidate
    raise FileNotFoundError(
        f'cdpm_fk default robot file {name!r} not found in the ament index '
        f'(share/cdpm_fk/config) nor beside the source ({candidate})')


def _frozen(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _where(source, index=None, name=None, key=None):
    parts = [str(source) if source else 'geometry']
    if index is not None:
        parts.append(f'cables[{index}]' + (f' ({name!r})' if name else ''))
    if key is not None:
        parts.append(f'key {key!r}')
    return ': '.join(parts)


@dataclass(frozen=True, eq=False)
class Geometry:
    """
    Validated, immutable geometry and sensor model of a planar CDPM.

    Parameters
    ----------
    anchors : array_like, shape (n, 2) [m], base frame
        Cable exit points ``b_i`` on the fixed frame, n >= 3, pairwise distinct.
    attachments : array_like, shape (n, 2) [m], platform frame
        Cable attachment points ``p'_i`` on the platform.
    names : sequence of str, optional
        Unique cable names (default ``cable_1 .. cable_n``).
    frame_id : str
        Frame of the published pose.
    length_stddev, angle_stddev : float or array_like, shape (n,) [m], [rad]
        Measurement standard deviations, > 0.
    length_joints, angle_joints : sequence of str, optional
        JointState names on the length and angle topics (default: ``names``).
    angle_offset : float or array_like, shape (n,) [rad]
    angle_sign : float or array_like, shape (n,), each +1 or -1
        Sensor mount: ``theta_i = angle_sign_i * arm_i + angle_offset_i``.
    workspace : ((xmin, xmax), (ymin, ymax)) [m], optional
        Region for simulation and evaluation grids.
    source : str, optional
        Where the geometry came from (file path); used in error messages.

    Raises
    ------
    ValueError
        On any invalid value; the message names the source, cable and key.

    """

    anchors: np.ndarray
    attachments: np.ndarray
    names: Tuple[str, ...] = None
    frame_id: str = DEFAULT_FRAME_ID
    length_stddev: np.ndarray = DEFAULT_LENGTH_STDDEV_M
    angle_stddev: np.ndarray = DEFAULT_ANGLE_STDDEV_RAD
    length_joints: Tuple[str, ...] = None
    angle_joints: Tuple[str, ...] = None
    angle_offset: np.ndarray = 0.0
    angle_sign: np.ndarray = 1.0
    workspace: Optional[Tuple[Tuple[float, float], Tuple[float, float]]] = None
    source: Optional[str] = field(default=None, repr=False)

    def __post_init__(self):
        src = self.source
        set_ = object.__setattr__
        anchors = self._points(self.anchors, 'anchors', src)
        n = anchors.shape[0]
        if n < 3:
            raise ValueError(f'{_where(src, key="cables")}: a planar CDPM needs at least '
                             f'3 cables, got {n}')
        attachments = self._points(self.attachments, 'attachments', src)
        if attachments.shape != anchors.shape:
            raise ValueError(f'{_where(src, key="attachments")}: expected shape ({n}, 2) '
                             f'like the anchors, got {attachments.shape}')
        names = self._names(self.names, n, 'names', [f'cable_{i + 1}' for i in range(n)], src)
        for i in range(n):
            for j in range(i):
                if np.hypot(*(anchors[i] - anchors[j])) < _MIN_ANCHOR_DISTANCE_M:
                    raise ValueError(
                        f'{_where(src, i, names[i], "anchor")}: coincides with the anchor '
                        f'of cables[{j}] ({names[j]!r}); anchors must be distinct')
        set_(self, 'anchors', _frozen(anchors))
        set_(self, 'attachments', _frozen(attachments))
        set_(self, 'names', names)
        set_(self, 'length_joints',
             self._names(self.length_joints, n, 'length_joint', names, src))
        set_(self, 'angle_joints',
             self._names(self.angle_joints, n, 'angle_joint', names, src))
        set_(self, 'length_stddev',
             _frozen(self._per_cable(self.length_stddev, n, 'length_stddev', names, src,
                                     positive=True)))
        set_(self, 'angle_stddev',
             _frozen(self._per_cable(self.angle_stddev, n, 'angle_stddev', names, src,
                                     positive=True)))
        set_(self, 'angle_offset',
             _frozen(self._per_cable(self.angle_offset, n, 'angle_offset', names, src)))
        sign = self._per_cable(self.angle_sign, n, 'angle_sign', names, src)
        bad = np.flatnonzero(np.abs(np.abs(sign) - 1.0) > 0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f'{_where(src, i, names[i], "angle_sign")}: must be +1 or -1, '
                             f'got {sign[i]!r}')
        set_(self, 'angle_sign', _frozen(sign))
        if not isinstance(self.frame_id, str) or not self.frame_id.strip():
            raise ValueError(f'{_where(src, key="frame_id")}: must be a non-empty string, '
                             f'got {self.frame_id!r}')
        if self.workspace is not None:
            set_(self, 'workspace', self._workspace(self.workspace, src))

    # ----------------------------------------------------------------- validation
    @staticmethod
    def _points(value, key, src):
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'{_where(src, key=key)}: expected an (n, 2) array of numbers, '
                             f'got {value!r}') from None
        if a.ndim != 2 or a.shape[1] != 2:
            raise ValueError(f'{_where(src, key=key)}: expected shape (n, 2), got {a.shape}')
        if not np.all(np.isfinite(a)):
            i = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
            raise ValueError(f'{_where(src, i, None, key)}: values must be finite, '
                             f'got {a[i].tolist()}')
        return a

    @staticmethod
    def _names(value, n, key, default, src):
        if value is None:
            return tuple(default)
        if isinstance(value, str):
            raise ValueError(f'{_where(src, key=key)}: expected {n} names, got a string')
        names = tuple(value)
        if len(names) != n:
            raise ValueError(f'{_where(src, key=key)}: expected {n} names, got {len(names)}')
        seen = {}
        for i, nm in enumerate(names):
            if not isinstance(nm, str) or not nm.strip():
                raise ValueError(f'{_where(src, i, None, key)}: must be a non-empty string, '
                                 f'got {nm!r}')
            if nm in seen:
                raise ValueError(f'{_where(src, i, nm, key)}: duplicate of cables[{seen[nm]}]; '
                                 f'names must be unique')
            seen[nm] = i
        return names

    @staticmethod
    def _per_cable(value, n, key, names, src, positive=False):
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'{_where(src, key=key)}: expected a number or {n} numbers, '
                             f'got {value!r}') from None
        if a.ndim == 0:
            a = np.full(n, float(a))
        if a.shape != (n,):
            raise ValueError(f'{_where(src, key=key)}: expected a number or {n} numbers, '
                             f'got shape {a.shape}')
        for i in range(n):
            if not math.isfinite(a[i]) or (positive and a[i] <= 0.0):
                raise ValueError(f'{_where(src, i, names[i], key)}: must be a finite '
                                 f'{"positive " if positive else ""}number, got {a[i]!r}')
        return a

    @staticmethod
    def _workspace(value, src):
        try:
            ws = np.array(value, dtype=float)
        except (TypeError, ValueError):
            ws = None
        if ws is None or ws.shape != (2, 2) or not np.all(np.isfinite(ws)) \
                or not np.all(ws[:, 0] < ws[:, 1]):
            raise ValueError(f'{_where(src, key="workspace")}: expected '
                             f'{{x: [xmin, xmax], y: [ymin, ymax]}} with min < max, '
                             f'got {value!r}')
        return ((float(ws[0, 0]), float(ws[0, 1])), (float(ws[1, 0]), float(ws[1, 1])))

    # --------------------------------------------------------------------- YAML
    @classmethod
    def from_yaml(cls, path):
        """
        Load and validate the robot YAML (format in the README).

        Raises
        ------
        ValueError
            If the file cannot be read, is not YAML, or any key is missing or
            invalid; the message names the file, the cable and the key.

        """
        import yaml
        path = str(path)
        try:
            with open(path, encoding='utf-8') as f:
                text = f.read()
        except OSError as e:
            raise ValueError(f'{path}: cannot read robot geometry file: '
                             f'{e.strerror or e}') from None
        except UnicodeDecodeError as e:
            raise ValueError(f'{path}: robot geometry file is not UTF-8 text: byte {e.start} '
                             f'cannot be decoded') from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            mark = getattr(e, 'problem_mark', None)
            at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
            raise ValueError(f'{path}: not valid YAML{at}: '
                             f'{getattr(e, "problem", None) or e}') from None
        return cls.from_dict(data, source=path)

    @classmethod
    def from_dict(cls, data, *, source=None):
        """Build from the parsed robot YAML mapping (see :meth:`from_yaml`)."""
        src = source or 'geometry'
        if data is None:
            raise ValueError(f'{src}: file is empty; expected a mapping with keys '
                             f"'frame_id', 'sensors', 'cables'")
        if not isinstance(data, dict):
            raise ValueError(f'{src}: expected a mapping with keys frame_id, sensors, cables; '
                             f'got {type(data).__name__}')
        for key in ('frame_id', 'sensors', 'cables'):
            if key not in data:
                raise ValueError(f'{_where(src, key=key)}: required key is missing')
        sensors = data['sensors']
        if not isinstance(sensors, dict):
            raise ValueError(f'{_where(src, key="sensors")}: expected a mapping with '
                             f'length_stddev and angle_stddev')
        defaults = {}
        for key in ('length_stddev', 'angle_stddev'):
            if key not in sensors:
                raise ValueError(f'{_where(src, key="sensors." + key)}: required key is missing')
            defaults[key] = cls._scalar(sensors[key], src, None, None, 'sensors.' + key,
                                        positive=True)
        cables = data['cables']
        if not isinstance(cables, list):
            raise ValueError(f'{_where(src, key="cables")}: expected a list of cables, '
                             f'got {type(cables).__name__}')
        if len(cables) < 3:
            raise ValueError(f'{_where(src, key="cables")}: a planar CDPM needs at least '
                             f'3 cables, got {len(cables)}')
        cols = {k: [] for k in ('names', 'anchors', 'attachments', 'length_joints',
                                'angle_joints', 'length_stddev', 'angle_stddev',
                                'angle_offset', 'angle_sign')}
        for i, c in enumerate(cables):
            if not isinstance(c, dict):
                raise ValueError(f'{_where(src, i)}: expected a mapping with name, anchor, '
                                 f'attachment; got {c!r}')
            for key in ('name', 'anchor', 'attachment'):
                if key not in c:
                    raise ValueError(f'{_where(src, i, c.get("name"), key)}: required key '
                                     f'is missing')
            name = c['name']
            if not isinstance(name, str) or not name.strip():
                raise ValueError(f'{_where(src, i, None, "name")}: must be a non-empty string, '
                                 f'got {name!r}')
            cols['names'].append(name)
            for key, col in (('anchor', 'anchors'), ('attachment', 'attachments')):
                cols[col].append(cls._point(c[key], src, i, name, key))
            for key, col in (('length_joint', 'length_joints'), ('angle_joint', 'angle_joints')):
                jn = c.get(key, name)
                if not isinstance(jn, str) or not jn.strip():
                    raise ValueError(f'{_where(src, i, name, key)}: must be a non-empty string, '
                                     f'got {jn!r}')
                cols[col].append(jn)
            for key in ('length_stddev', 'angle_stddev'):
                cols[key].append(cls._scalar(c.get(key, defaults[key]), src, i, name, key,
                                             positive=True))
            cols['angle_offset'].append(cls._scalar(c.get('angle_offset', 0.0), src, i, name,
                                                    'angle_offset'))
            cols['angle_sign'].append(cls._scalar(c.get('angle_sign', 1), src, i, name,
                                                  'angle_sign'))
        workspace = data.get('workspace')
        if workspace is not None:
            if not isinstance(workspace, dict) or set(workspace) != {'x', 'y'}:
                raise ValueError(f'{_where(src, key="workspace")}: expected '
                                 f'{{x: [xmin, xmax], y: [ymin, ymax]}}, got {workspace!r}')
            workspace = (workspace['x'], workspace['y'])
        return cls(frame_id=data['frame_id'], workspace=workspace, source=source, **cols)

    @staticmethod
    def _scalar(value, src, i, name, key, positive=False):
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or (positive and value <= 0):
            raise ValueError(f'{_where(src, i, name, key)}: must be a finite '
                             f'{"positive " if positive else ""}number, got {value!r}')
        return float(value)

    @staticmethod
    def _point(value, src, i, name, key):
        if not isinstance(value, (list, tuple)) or len(value) != 2 or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                for v in value):
            raise ValueError(f'{_where(src, i, name, key)}: expected [x, y], two finite '
                             f'numbers in metres, got {value!r}')
        return [float(value[0]), float(value[1])]

    # --------------------------------------------------------------- kinematics
    @property
    def n(self) -> int:
        """Return the number of cables."""
        return self.anchors.shape[0]

    def platform_points(self, pose):
        """
        Attachment points in the base frame, ``P_i = t + Q(phi) p'_i``.

        Parameters
        ----------
        pose : array_like, shape (..., 3) [m, m, rad]

        Returns
        -------
        ndarray, shape (..., n, 2) [m], base frame

        """
        pose = np.asarray(pose, dtype=float)
        c, s = np.cos(pose[..., 2:3]), np.sin(pose[..., 2:3])     # (..., 1)
        px, py = self.attachments[:, 0], self.attachments[:, 1]
        x = pose[..., 0:1] + c * px - s * py                       # (..., n)
        y = pose[..., 1:2] + s * px + c * py
        return np.stack([x, y], axis=-1)

    def inverse_kinematics(self, pose):
        """
        Cable lengths and cable angles of a pose, Eq. (1) and (2).

        Parameters
        ----------
        pose : array_like, shape (..., 3) [m, m, rad]

        Returns
        -------
        lengths : ndarray, shape (..., n) [m]
            ``rho_i = |P_i - b_i|``.
        angles : ndarray, shape (..., n) [rad], in (-pi, pi]
            ``theta_i``, direction of ``P_i - b_i`` from the base X axis.

        """
        d = self.platform_points(pose) - self.anchors              # (..., n, 2)
        return np.hypot(d[..., 0], d[..., 1]), np.arctan2(d[..., 1], d[..., 0])

    def measurement_jacobians(self, pose):
        r"""
        Jacobians of the lengths and angles with respect to the pose.

        .. math::
            \partial\rho_i/\partial(t, \phi) = u_i^T [I, E Q p'_i], \quad
            \partial\theta_i/\partial(t, \phi) = u_{\perp i}^T [I, E Q p'_i] / \rho_i

        with ``u_i = (cos theta_i, sin theta_i)``, ``u_perp = (-sin, cos)`` and
        ``E`` the rotation by +90 degrees.

        Parameters
        ----------
        pose : array_like, shape (..., 3)

        Returns
        -------
        J_rho : ndarray, shape (..., n, 3) [m/m, m/m, m/rad]
        J_theta : ndarray, shape (..., n, 3) [rad/m, rad/m, rad/rad]

        """
        return self.measurement_model(pose)[2:]

    def measurement_model(self, pose):
        """
        Predicted lengths, angles and their Jacobians in one pass.

        Parameters
        ----------
        pose : array_like, shape (..., 3)

        Returns
        -------
        rho : ndarray, shape (..., n) [m]
        theta : ndarray, shape (..., n) [rad]
        J_rho, J_theta : ndarray, shape (..., n, 3)
            As in :meth:`measurement_jacobians`.

        """
        pose = np.asarray(pose, dtype=float)
        c, s = np.cos(pose[..., 2:3]), np.sin(pose[..., 2:3])
        px, py = self.attachments[:, 0], self.attachments[:, 1]
        qx, qy = c * px - s * py, s * px + c * py                  # Q p'_i
        dx = pose[..., 0:1] + qx - self.anchors[:, 0]
        dy = pose[..., 1:2] + qy - self.anchors[:, 1]
        rho = np.hypot(dx, dy)
        ux, uy = dx / rho, dy / rho
        # d P_i / d phi = E Q p'_i = (-qy, qx)
        J_rho = np.stack([ux, uy, uy * qx - ux * qy], axis=-1)
        J_theta = np.stack([-uy, ux, uy * qy + ux * qx], axis=-1) / rho[..., None]
        return rho, np.arctan2(dy, dx), J_rho, J_theta

    # ------------------------------------------------------------------ sensors
    def arm_to_theta(self, arm_angles):
        """Cable angles from sensor-arm angles, ``theta = sign * arm + offset`` [rad]."""
        return wrap_angle(self.angle_sign * np.asarray(arm_angles, dtype=float)
                          + self.angle_offset)

    def theta_to_arm(self, angles):
        """Sensor-arm angles from cable angles (inverse of :meth:`arm_to_theta`) [rad]."""
        return wrap_angle((np.asarray(angles, dtype=float) - self.angle_offset)
                          * self.angle_sign)

    def transformed(self, rotation_rad=0.0, translation=(0.0, 0.0)):
        """
        Return the same robot with its base frame moved rigidly (for invariance tests).

        Anchors map as ``b -> R b + t``; mount offsets rotate with the frame.
        """
        c, s = math.cos(rotation_rad), math.sin(rotation_rad)
        R = np.array([[c, -s], [s, c]])
        anchors = self.anchors @ R.T + np.asarray(translation, dtype=float)
        return Geometry(anchors=anchors, attachments=self.attachments, names=self.names,
                        frame_id=self.frame_id, length_stddev=self.length_stddev,
                        angle_stddev=self.angle_stddev, length_joints=self.length_joints,
                        angle_joints=self.angle_joints,
                        angle_offset=wrap_angle(self.angle_offset + rotation_rad),
                        angle_sign=self.angle_sign, source=self.source)

    def subset(self, order):
        """Return the same robot with cables taken in ``order`` (permutation or subset)."""
        idx = np.asarray(order, dtype=int)
        pick = (lambda t: tuple(t[i] for i in idx))
        return Geometry(anchors=self.anchors[idx], attachments=self.attachments[idx],
                        names=pick(self.names), frame_id=self.frame_id,
                        length_stddev=self.length_stddev[idx],
                        angle_stddev=self.angle_stddev[idx],
                        length_joints=pick(self.length_joints),
                        angle_joints=pick(self.angle_joints),
                        angle_offset=self.angle_offset[idx], angle_sign=self.angle_sign[idx],
                        workspace=self.workspace, source=self.source)
