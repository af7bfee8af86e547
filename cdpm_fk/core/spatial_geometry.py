r"""
Robot geometry of a spatial (6-DOF) cable-driven parallel mechanism.

Conventions (docs/spatial.md; REP-103):

* Pose ``(t, q)``: platform origin ``t`` in the base frame [m] and the unit
  quaternion ``q = (x, y, z, w)`` of the rotation ``R`` platform -> base; as one
  array ``[x, y, z, qx, qy, qz, qw]``.
* Perturbations are about the fixed base axes, ``R <- exp([dtheta]x) R``;
  Jacobians and covariances are over ``(x, y, z, rot X, rot Y, rot Z)``.
* Cable i runs from the anchor ``b_i`` (base) to ``P_i = t + R p_i``; its
  length is ``rho_i = |P_i - b_i|``.  A two-axis gimbal at the anchor, mounted
  with orientation ``M_i`` (``mount_rpy``), measures the direction
  ``v = M_i^T (P_i - b_i)`` as the azimuth ``atan2(v_y, v_x)`` and the
  elevation ``atan2(v_z, hypot(v_x, v_y))``.
* Or a swivel pulley at the anchor (``swivel``: axis, reference, radius): the
  pulley turns about the fixed axis (swivel angle), the cable wraps it and
  leaves tangentially (wrap angle); the length is the free segment plus the
  wrapped arc (docs/spatial.md, sect. 9; :mod:`cdpm_fk.core.kernels.swivel`).
* Each angle is a joint of its own: ``angle = sign * joint + offset``.

Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
import math
from typing import Optional, Tuple

import numpy as np

from .geometry import (_cable_name, _frozen, _MIN_ANCHOR_DISTANCE_M, _robot_sections, _short,
                       _unknown_keys, _where, DEFAULT_ANGLE_STDDEV_RAD, DEFAULT_FRAME_ID,
                       DEFAULT_LENGTH_STDDEV_M, Geometry, TOP_KEYS, wrap_angle)

__all__ = ['SpatialGeometry', 'Swivel', 'is_spatial', 'quat_to_matrix', 'matrix_to_quat',
           'rotvec_to_quat', 'quat_multiply', 'rpy_to_matrix', 'rotation_error']

MIN_CABLES = 6
SPATIAL_TOP_KEYS = TOP_KEYS          # the same top level as a planar file
SPATIAL_CABLE_KEYS = ('name', 'anchor', 'attachment', 'length_joint', 'angle_joints',
                      'angle_offset', 'angle_sign', 'length_stddev', 'angle_stddev',
                      'mount_rpy', 'swivel')
SPATIAL_WORKSPACE_KEYS = ('x', 'y', 'z')
SWIVEL_KEYS = ('axis', 'reference', 'radius')
ANGLE_SUFFIXES = ('azimuth', 'elevation')
SWIVEL_SUFFIXES = ('swivel', 'wrap')
#: a swivel's reference must make at least this sine with its axis
_MIN_REFERENCE_SINE = 0.1


@dataclass(frozen=True)
class Swivel:
    """
    A swivel pulley at a cable's anchor (docs/spatial.md, sect. 9).

    Attributes
    ----------
    axis : tuple of 3 float
        Unit swivel axis ``a`` (base frame), pointing the way the cable runs
        along it into the pulley.
    reference : tuple of 3 float
        Unit vector perpendicular to the axis: the direction from the axis to
        the pulley centre at swivel angle 0 (the given reference projected).
    radius : float [m], >= 0
        Pulley radius (the groove's, where the cable runs).

    """

    axis: Tuple[float, float, float]
    reference: Tuple[float, float, float]
    radius: float

    @property
    def frame(self):
        """Swivel frame ``[e1, e2, a]`` (columns; ``e1`` the reference, ``e2 = a x e1``)."""
        a, e1 = np.array(self.axis), np.array(self.reference)
        return np.stack([e1, np.cross(a, e1), a], axis=1)


# ----------------------------------------------------------- rotation helpers
def quat_to_matrix(q):
    """
    Rotation matrices of unit quaternions.

    Parameters
    ----------
    q : array_like, shape (..., 4), (x, y, z, w); normalised here

    Returns
    -------
    ndarray, shape (..., 3, 3)

    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)],
        -2)


def matrix_to_quat(R):
    """
    Return the unit quaternions (x, y, z, w), ``w >= 0``, of rotations ``R`` (..., 3, 3).

    Shepperd's method: the largest of the four squared components first.
    """
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    out = np.empty((R.shape[0], 4))
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2], tr], axis=1)
    k = np.argmax(diag, axis=1)
    for j in range(R.shape[0]):
        m = R[j]
        if k[j] == 3:
            s = 2.0 * math.sqrt(1.0 + tr[j])
            q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
                 (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        else:
            i = k[j]
            a, b = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * math.sqrt(max(1.0 + m[i, i] - m[a, a] - m[b, b], 0.0))
            q = [0.0, 0.0, 0.0, (m[b, a] - m[a, b]) / s]
            q[i] = 0.25 * s
            q[a] = (m[a, i] + m[i, a]) / s
            q[b] = (m[b, i] + m[i, b]) / s
        q = np.array(q)
        out[j] = q * (1.0 if q[3] >= 0 else -1.0) / np.linalg.norm(q)
    return out.reshape(shape + (4,))


def rotvec_to_quat(v):
    """Quaternions (x, y, z, w) of rotation vectors ``v`` (..., 3) [rad]."""
    v = np.asarray(v, dtype=float)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a -> 1/2 as a -> 0
    k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5)
    return np.concatenate([v * k, np.cos(half)], axis=-1)


def quat_multiply(a, b):
    """Hamilton product ``a * b`` of quaternions (..., 4) in (x, y, z, w) order."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def rotation_error(q_est, q_true):
    """
    Fixed-axis rotation error ``log(R_est R_true^T)`` [rad], shape (..., 3).

    The rotation vector ``dtheta`` with ``R_est = exp([dtheta]x) R_true``.
    """
    qe, qt = np.asarray(q_est, dtype=float), np.asarray(q_true, dtype=float)
    conj = qt * np.array([-1.0, -1.0, -1.0, 1.0])
    d = quat_multiply(qe, conj)
    d = d * np.where(d[..., 3:4] < 0, -1.0, 1.0)
    s = np.linalg.norm(d[..., :3], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, d[..., 3:4])
    k = np.where(s > 1e-12, angle / np.where(s > 0, s, 1.0), 2.0)
    return d[..., :3] * k


def rpy_to_matrix(rpy):
    """``Rz(yaw) Ry(pitch) Rx(roll)`` of ``rpy`` (..., 3) [rad] (fixed X, Y, Z axes)."""
    rpy = np.asarray(rpy, dtype=float)
    cr, sr = np.cos(rpy[..., 0]), np.sin(rpy[..., 0])
    cp, sp = np.cos(rpy[..., 1]), np.sin(rpy[..., 1])
    cy, sy = np.cos(rpy[..., 2]), np.sin(rpy[..., 2])
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1)], -2)


def is_spatial(data):
    """
    Whether a parsed robot mapping describes a spatial robot.

    The first cable decides: its anchor (or, without one, its attachment) has
    three coordinates.  Every other point must then have three too (an error
    names the cable); a planar file is read exactly as before.
    """
    if not isinstance(data, dict) or not isinstance(data.get('cables'), list) \
            or not data['cables'] or not isinstance(data['cables'][0], dict):
        return False
    first = data['cables'][0]
    v = first.get('anchor', first.get('attachment'))
    return isinstance(v, (list, tuple)) and len(v) == 3


def _pose_parts(pose):
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1] != 7:
        raise ValueError(f'spatial pose: expected shape (..., 7) [x, y, z, qx, qy, qz, qw], '
                         f'got {pose.shape}')
    return pose[..., :3], quat_to_matrix(pose[..., 3:])


@dataclass(frozen=True, eq=False)
class SpatialGeometry:
    """
    Validated, immutable geometry and sensor model of a spatial CDPM.

    Parameters
    ----------
    anchors : array_like, shape (n, 3) [m], base frame
        Cable exit points ``b_i``, n >= 6, pairwise distinct.
    attachments : array_like, shape (n, 3) [m], platform frame
        Cable attachment points ``p_i``.
    names : sequence of str, optional
        Unique cable names (default ``cable_1 .. cable_n``).
    frame_id : str
    length_stddev : float or array_like, shape (n,) [m], > 0
    angle_stddev : float or array_like, shape (n, 2) or (2n,) [rad], > 0
        Per angle joint: (azimuth, elevation) of each gimbal cable, (swivel,
        wrap) of each swivel cable.
    length_joints : sequence of str, shape (n,), optional (default ``names``)
    angle_joints : sequence of str, shape (2n,), optional
        Default ``<name>_azimuth``, ``<name>_elevation`` per cable.
    angle_offset : float or array_like, shape (n, 2) or (2n,) [rad]
    angle_sign : float or array_like, shape (n, 2) or (2n,), each +1 or -1
        ``angle = sign * joint + offset`` per joint.
    mount_rpy : array_like, shape (n, 3) [rad], optional
        Gimbal mount orientation ``M_i = Rz(yaw) Ry(pitch) Rx(roll)`` (mount ->
        base); default identity.  Zero for a swivel cable.
    swivels : sequence of n (None, Swivel or mapping), optional
        Per cable: None for a point anchor with a two-axis gimbal (the
        default), else its swivel pulley (a :class:`Swivel` or a mapping
        with ``axis``, ``reference``, ``radius``); its two angle joints are
        then the swivel and the wrap angle (default names ``<name>_swivel``,
        ``<name>_wrap``).
    workspace : ((xmin, xmax), (ymin, ymax), (zmin, zmax)) [m], optional
    source : str, optional
        Where the geometry came from; used in error messages.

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
    mount_rpy: np.ndarray = None
    swivels: Tuple[Optional[Swivel], ...] = None
    workspace: Optional[Tuple[Tuple[float, float], ...]] = None
    source: Optional[str] = field(default=None, repr=False)

    def __post_init__(self):
        src = self.source
        set_ = object.__setattr__
        anchors = self._points(self.anchors, 'anchors', src)
        n = anchors.shape[0]
        if n < MIN_CABLES:
            raise ValueError(f'{_where(src, key="cables")}: a spatial CDPM needs at least '
                             f'{MIN_CABLES} cables, got {n}')
        attachments = self._points(self.attachments, 'attachments', src)
        if attachments.shape != anchors.shape:
            raise ValueError(f'{_where(src, key="attachments")}: expected shape ({n}, 3) '
                             f'like the anchors, got {attachments.shape}')
        names = Geometry._names(self.names, n, 'names', [f'cable_{i + 1}' for i in range(n)],
                                src)
        pair = _first_coincident_3d(anchors)
        if pair is not None:
            i, j = pair
            raise ValueError(
                f'{_where(src, i, names[i], "anchor")}: coincides with the anchor '
                f'of cables[{j}] ({_short(names[j])}); anchors must be distinct')
        set_(self, 'anchors', _frozen(anchors))
        set_(self, 'attachments', _frozen(attachments))
        set_(self, 'names', names)
        set_(self, 'length_joints',
             Geometry._names(self.length_joints, n, 'length_joint', names, src))
        swivels = self._swivels(self.swivels, n, names, src)
        set_(self, 'swivels', swivels)
        set_(self, '_suffixes', tuple(ANGLE_SUFFIXES if s is None else SWIVEL_SUFFIXES
                                      for s in swivels))
        default_joints = [f'{nm}_{s}' for nm, sfx in zip(names, self._suffixes) for s in sfx]
        joints = Geometry._names(self.angle_joints, 2 * n, 'angle_joints', default_joints, src)
        clash = set(joints) & set(self.length_joints)
        if clash:
            k = joints.index(sorted(clash)[0])
            raise ValueError(f'{_where(src, k // 2, names[k // 2], "angle_joints")}: '
                             f'{_short(joints[k])} is also a length joint; joint names '
                             f'must be unique')
        set_(self, 'angle_joints', joints)
        set_(self, 'length_stddev',
             _frozen(Geometry._per_cable(self.length_stddev, n, 'length_stddev', names, src,
                                         positive=True)))
        set_(self, 'angle_stddev',
             _frozen(self._per_joint(self.angle_stddev, n, 'angle_stddev', names, src,
                                     positive=True, suffixes=self._suffixes)))
        set_(self, 'angle_offset',
             _frozen(self._per_joint(self.angle_offset, n, 'angle_offset', names, src,
                                     suffixes=self._suffixes)))
        sign = self._per_joint(self.angle_sign, n, 'angle_sign', names, src,
                               suffixes=self._suffixes)
        bad = np.flatnonzero(np.abs(np.abs(sign) - 1.0) > 0)
        if bad.size:
            k = int(bad[0])
            raise ValueError(f'{_where(src, k // 2, names[k // 2], "angle_sign")}: must be '
                             f'+1 or -1, got {float(sign[k])!r}')
        set_(self, 'angle_sign', _frozen(sign))
        rpy = np.zeros((n, 3)) if self.mount_rpy is None else \
            self._points(self.mount_rpy, 'mount_rpy', src)
        if rpy.shape != (n, 3):
            raise ValueError(f'{_where(src, key="mount_rpy")}: expected shape ({n}, 3), '
                             f'got {rpy.shape}')
        mounts = rpy_to_matrix(rpy)
        for i, sv in enumerate(swivels):
            if sv is None:
                continue
            if np.any(rpy[i] != 0.0):
                raise ValueError(f'{_where(src, i, names[i], "mount_rpy")}: a swivel cable '
                                 f'has no gimbal mount; its frame is swivel.axis and '
                                 f'swivel.reference')
            mounts[i] = sv.frame
        set_(self, 'mount_rpy', _frozen(rpy))
        set_(self, '_mounts', _frozen(mounts))
        is_swivel = np.array([s is not None for s in swivels], dtype=bool)
        is_swivel.setflags(write=False)
        set_(self, '_is_swivel', is_swivel)
        set_(self, '_swivel_radius',
             _frozen(np.array([0.0 if s is None else s.radius for s in swivels])))
        if not isinstance(self.frame_id, str) or not self.frame_id.strip():
            raise ValueError(f'{_where(src, key="frame_id")}: must be a non-empty string, '
                             f'got {_short(self.frame_id)}')
        if self.workspace is not None:
            set_(self, 'workspace', self._workspace(self.workspace, src))

    # ----------------------------------------------------------------- validation
    @staticmethod
    def _points(value, key, src):
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f'{_where(src, key=key)}: expected an (n, 3) array of finite '
                             f'numbers, got {_short(value)}') from None
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f'{_where(src, key=key)}: expected shape (n, 3), got {a.shape}')
        if not np.all(np.isfinite(a)):
            i = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
            raise ValueError(f'{_where(src, i, None, key)}: values must be finite, '
                             f'got {a[i].tolist()}')
        return a

    @staticmethod
    def _swivels(value, n, names, src):
        """Validate the per-cable swivels: a tuple of n (None or :class:`Swivel`)."""
        if value is None:
            return (None,) * n
        if isinstance(value, (str, bytes, dict)) or not hasattr(value, '__len__') \
                or len(value) != n:
            raise ValueError(f'{_where(src, key="swivels")}: expected {n} entries (None or '
                             f'a swivel), got {_short(value)}')
        out = []
        for i, sv in enumerate(value):
            if sv is None or isinstance(sv, Swivel):
                sv = None if sv is None else {'axis': sv.axis, 'reference': sv.reference,
                                              'radius': sv.radius}
            out.append(None if sv is None else _swivel(sv, src, i, names[i]))
        return tuple(out)

    @staticmethod
    def _per_joint(value, n, key, names, src, positive=False, suffixes=None):
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f'{_where(src, key=key)}: expected a number or {2 * n} finite '
                             f'numbers, got {_short(value)}') from None
        if a.ndim == 0:
            a = np.full(2 * n, float(a))
        if a.shape == (n, 2):
            a = a.reshape(2 * n)
        if a.shape != (2 * n,):
            raise ValueError(f'{_where(src, key=key)}: expected a number, ({n}, 2) or '
                             f'{2 * n} numbers (two per cable), got shape {a.shape}')
        for k in range(2 * n):
            if not math.isfinite(a[k]) or (positive and a[k] <= 0.0):
                sfx = ANGLE_SUFFIXES if suffixes is None else suffixes[k // 2]
                raise ValueError(f'{_where(src, k // 2, names[k // 2], key)}: '
                                 f'{sfx[k % 2]} must be a finite '
                                 f'{"positive " if positive else ""}number, got {float(a[k])!r}')
        return a

    @staticmethod
    def _workspace(value, src):
        try:
            ws = np.array(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            ws = None
        if ws is None or ws.shape != (3, 2) or not np.all(np.isfinite(ws)) \
                or not np.all(ws[:, 0] < ws[:, 1]):
            raise ValueError(f'{_where(src, key="workspace")}: expected {{x: [xmin, xmax], '
                             f'y: [ymin, ymax], z: [zmin, zmax]}} with min < max, '
                             f'got {_short(value)}')
        return tuple((float(a), float(b)) for a, b in ws)

    # --------------------------------------------------------------------- YAML
    @classmethod
    def from_yaml(cls, path):
        """Load a spatial robot file strictly (:meth:`Geometry.from_yaml`'s rules)."""
        g = Geometry.from_yaml(path)
        if not isinstance(g, cls):
            raise ValueError(f'{path}: not a spatial robot file (anchors and attachments '
                             f'have two coordinates)')
        return g

    @classmethod
    def from_dict(cls, data, *, source=None):
        """Build from a parsed spatial robot mapping; unknown keys are errors."""
        try:
            return cls._from_dict(data, source)
        except (OverflowError, RecursionError, TypeError) as e:   # pragma: no cover - guard
            raise ValueError(f'{source or "geometry"}: invalid robot geometry: '
                             f'{type(e).__name__}: {e}') from None

    @classmethod
    def _from_dict(cls, data, source):
        src = source or 'geometry'
        defaults, cables = _robot_sections(data, src, top_keys=SPATIAL_TOP_KEYS,
                                           min_cables=MIN_CABLES, kind='spatial')
        cols = {k: [] for k in ('names', 'anchors', 'attachments', 'length_joints',
                                'angle_joints', 'length_stddev', 'angle_stddev',
                                'angle_offset', 'angle_sign', 'mount_rpy', 'swivels')}
        for i, c in enumerate(cables):
            if isinstance(c, dict) and 'angle_joint' in c:
                label = c.get('name') if isinstance(c.get('name'), str) else None
                raise ValueError(f"{_where(src, i, label, 'angle_joint')}: a spatial cable has "
                                 f"two angle joints; write 'angle_joints: [azimuth, "
                                 f"elevation]'")
            name = _cable_name(c, src, i, SPATIAL_CABLE_KEYS)
            cols['names'].append(name)
            for key, col in (('anchor', 'anchors'), ('attachment', 'attachments')):
                cols[col].append(cls._triple(c[key], src, i, name, key, 'x, y, z',
                                             'in metres'))
            sv = c.get('swivel')
            if sv is not None and 'mount_rpy' in c:
                raise ValueError(f'{_where(src, i, name, "mount_rpy")}: a swivel cable has no '
                                 f'gimbal mount; its frame is swivel.axis and swivel.reference')
            cols['swivels'].append(None if sv is None else _swivel(sv, src, i, name))
            sfx = ANGLE_SUFFIXES if sv is None else SWIVEL_SUFFIXES
            cols['mount_rpy'].append(cls._triple(c.get('mount_rpy', [0.0, 0.0, 0.0]), src, i,
                                                 name, 'mount_rpy', 'roll, pitch, yaw',
                                                 'in radians'))
            jn = c.get('length_joint', name)
            if not isinstance(jn, str) or not jn.strip():
                raise ValueError(f'{_where(src, i, name, "length_joint")}: must be a non-empty '
                                 f'string, got {_short(jn)}')
            cols['length_joints'].append(jn)
            joints = c.get('angle_joints', [f'{name}_{s}' for s in sfx])
            if not isinstance(joints, list) or len(joints) != 2 or not all(
                    isinstance(j, str) and j.strip() for j in joints):
                raise ValueError(f'{_where(src, i, name, "angle_joints")}: expected two '
                                 f'non-empty names [{sfx[0]}, {sfx[1]}], got {_short(joints)}')
            cols['angle_joints'].extend(joints)
            cols['length_stddev'].append(Geometry._scalar(
                c.get('length_stddev', defaults['length_stddev']), src, i, name,
                'length_stddev', positive=True))
            for key, default, positive in (('angle_stddev', defaults['angle_stddev'], True),
                                           ('angle_offset', 0.0, False),
                                           ('angle_sign', 1, False)):
                cols[key].extend(cls._pair(c.get(key, default), src, i, name, key, positive,
                                           sfx))
        workspace = data.get('workspace')
        if workspace is not None:
            if isinstance(workspace, dict):
                _unknown_keys(workspace, SPATIAL_WORKSPACE_KEYS, src, prefix='workspace.')
            if not isinstance(workspace, dict) or set(workspace) != set(SPATIAL_WORKSPACE_KEYS):
                raise ValueError(f'{_where(src, key="workspace")}: expected {{x: [xmin, xmax], '
                                 f'y: [ymin, ymax], z: [zmin, zmax]}}, got {_short(workspace)}')
            workspace = tuple(workspace[k] for k in SPATIAL_WORKSPACE_KEYS)
        return cls(frame_id=data['frame_id'], workspace=workspace, source=source, **cols)

    @staticmethod
    def _triple(value, src, i, name, key, what, unit):
        xyz = [Geometry._finite(v) for v in value] \
            if isinstance(value, (list, tuple)) and len(value) == 3 else None
        if xyz is None or None in xyz:
            raise ValueError(f'{_where(src, i, name, key)}: expected [{what}], three finite '
                             f'numbers {unit}, got {_short(value)}')
        return xyz

    @staticmethod
    def _pair(value, src, i, name, key, positive, suffixes=ANGLE_SUFFIXES):
        values = value if isinstance(value, (list, tuple)) else [value, value]
        if len(values) != 2:
            raise ValueError(f'{_where(src, i, name, key)}: expected a number or two '
                             f'[{suffixes[0]}, {suffixes[1]}], got {_short(value)}')
        return [Geometry._scalar(v, src, i, name, key, positive=positive) for v in values]

    # --------------------------------------------------------------- kinematics
    @property
    def n(self) -> int:
        """Return the number of cables."""
        return self.anchors.shape[0]

    @property
    def mounts(self):
        """
        Sensor frames (frame -> base), shape (n, 3, 3).

        A gimbal's mount rotation ``M_i``; a swivel's frame ``[e1, e2, a]``
        (reference, ``a x e1``, axis as columns).
        """
        return self._mounts

    @property
    def is_swivel(self):
        """Per cable, whether it leaves over a swivel pulley, shape (n,) bool."""
        return self._is_swivel

    @property
    def has_swivels(self) -> bool:
        """Whether any cable leaves over a swivel pulley."""
        return bool(self._is_swivel.any())

    @property
    def swivel_radius(self):
        """Pulley radius of every swivel cable (0 for a gimbal cable), shape (n,) [m]."""
        return self._swivel_radius

    def platform_points(self, pose):
        """
        Attachment points in the base frame, ``P_i = t + R p_i``.

        Parameters
        ----------
        pose : array_like, shape (..., 7) [m, quaternion (x, y, z, w)]

        Returns
        -------
        ndarray, shape (..., n, 3) [m], base frame

        """
        t, R = _pose_parts(pose)
        return t[..., None, :] + np.einsum('...ab,nb->...na', R, self.attachments)

    def inverse_kinematics(self, pose):
        """
        Cable lengths and gimbal angles of a pose.

        Parameters
        ----------
        pose : array_like, shape (..., 7)

        Returns
        -------
        lengths : ndarray, shape (..., n) [m]
        angles : ndarray, shape (..., 2n) [rad]
            (azimuth, elevation) of each gimbal cable in its mount frame;
            (swivel, wrap) angle of each swivel cable, whose length is the free
            segment plus the wrapped arc (docs/spatial.md, sect. 9).

        """
        rho, angles, _, _ = self.measurement_model(pose)
        return rho, angles

    def measurement_model(self, pose):
        """
        Predicted lengths, angles and their Jacobians over ``(t, fixed-axis rotation)``.

        Parameters
        ----------
        pose : array_like, shape (..., 7)

        Returns
        -------
        rho : ndarray, shape (..., n) [m]
        angles : ndarray, shape (..., 2n) [rad]
        J_rho : ndarray, shape (..., n, 6) [m/m, m/rad]
        J_angles : ndarray, shape (..., 2n, 6) [rad/m, rad/rad]

        """
        t, R = _pose_parts(pose)
        q = np.einsum('...ab,nb->...na', R, self.attachments)            # R p_i
        d = t[..., None, :] + q - self.anchors                            # (..., n, 3)
        rho = np.linalg.norm(d, axis=-1)
        u = d / rho[..., None]
        v = np.einsum('nba,...nb->...na', self._mounts, d)                # M^T d
        h2 = v[..., 0] ** 2 + v[..., 1] ** 2
        h = np.sqrt(h2)
        az = np.arctan2(v[..., 1], v[..., 0])
        el = np.arctan2(v[..., 2], h)
        g_az = np.stack([-v[..., 1], v[..., 0], np.zeros_like(h)], -1) / h2[..., None]
        g_el = np.stack([-v[..., 0] * v[..., 2] / h, -v[..., 1] * v[..., 2] / h, h],
                        -1) / (rho ** 2)[..., None]
        w_az = np.einsum('nab,...nb->...na', self._mounts, g_az)
        w_el = np.einsum('nab,...nb->...na', self._mounts, g_el)
        J_rho = np.concatenate([u, np.cross(q, u)], axis=-1)
        J_az = np.concatenate([w_az, np.cross(q, w_az)], axis=-1)
        J_el = np.concatenate([w_el, np.cross(q, w_el)], axis=-1)
        angles = np.stack([az, el], axis=-1).reshape(az.shape[:-1] + (2 * self.n,))
        J_angles = np.stack([J_az, J_el], axis=-2).reshape(J_az.shape[:-2] + (2 * self.n, 6))
        if self.has_swivels:
            self._swivel_model(pose, rho, angles, J_rho, J_angles)
        return rho, angles, J_rho, J_angles

    def _swivel_model(self, pose, rho, angles, J_rho, J_angles):
        """Overwrite the swivel cables' entries with the swivel kernel's (in place)."""
        from .kernels.swivel import predict_rows
        idx = np.flatnonzero(self._is_swivel)
        pose = np.asarray(pose, dtype=float)
        shape = pose.shape[:-1]
        poses = np.array(pose.reshape(-1, 7))
        poses[:, 3:] /= np.linalg.norm(poses[:, 3:], axis=1, keepdims=True)
        out = np.empty((poses.shape[0], idx.size, 3, 7))
        predict_rows(np.ascontiguousarray(self._mounts[idx].reshape(-1, 9)),
                     self._swivel_radius[idx], np.ascontiguousarray(self.anchors[idx]),
                     np.ascontiguousarray(self.attachments[idx]), poses, out)
        out = out.reshape(shape + out.shape[1:])
        rho[..., idx] = out[..., 0, 0]
        J_rho[..., idx, :] = out[..., 0, 1:]
        for m in (1, 2):
            angles[..., 2 * idx + m - 1] = out[..., m, 0]
            J_angles[..., 2 * idx + m - 1, :] = out[..., m, 1:]

    def measurement_jacobians(self, pose):
        """``(J_rho (..., n, 6), J_angles (..., 2n, 6))``, see :meth:`measurement_model`."""
        return self.measurement_model(pose)[2:]

    def directions(self, angles):
        """
        Return the unit cable directions in the base frame from the measured angles.

        A gimbal's azimuth and elevation, or a swivel's swivel and wrap angle
        (the direction of the free segment, ``sin(beta) n + cos(beta) a``).

        Parameters
        ----------
        angles : array_like, shape (..., 2n) [rad]

        Returns
        -------
        ndarray, shape (..., n, 3)

        """
        a = np.asarray(angles, dtype=float).reshape(np.shape(angles)[:-1] + (self.n, 2))
        az, el = a[..., 0], a[..., 1]
        el = np.where(self._is_swivel, 0.5 * np.pi - el, el)   # wrap angle = pi/2 - elevation
        v = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
        return np.einsum('nab,...nb->...na', self._mounts, v)

    def exit_points(self, pose):
        """
        Where each cable leaves the frame towards the platform, base frame [m].

        The anchor of a gimbal cable; the tangent point of a swivel pulley, which
        moves with the cable (:func:`cdpm_fk.core.kernels.swivel.exit_point`).

        Parameters
        ----------
        pose : array_like, shape (..., 7)

        Returns
        -------
        ndarray, shape (..., n, 3) [m]

        """
        pose = np.asarray(pose, dtype=float)
        out = np.broadcast_to(self.anchors, pose.shape[:-1] + self.anchors.shape).copy()
        if not self.has_swivels:
            return out
        from .kernels.swivel import exit_point
        _, angles = self.inverse_kinematics(pose)
        flat_a = angles.reshape(-1, 2 * self.n)
        flat = out.reshape(-1, self.n, 3)
        F = self._mounts.reshape(self.n, 9)
        for k in range(flat.shape[0]):
            for i in np.flatnonzero(self._is_swivel):
                ox, oy, oz = exit_point(F[i], self._swivel_radius[i], flat_a[k, 2 * i],
                                        flat_a[k, 2 * i + 1])[:3]
                flat[k, i] += (ox, oy, oz)
        return flat.reshape(out.shape)

    # ------------------------------------------------------------------ sensors
    def joints_to_angles(self, joints):
        """Gimbal angles from joint values (..., 2n): ``sign * joint + offset`` [rad]."""
        return wrap_angle(self.angle_sign * np.asarray(joints, dtype=float)
                          + self.angle_offset)

    def angles_to_joints(self, angles):
        """Joint values from gimbal angles (inverse of :meth:`joints_to_angles`) [rad]."""
        return wrap_angle((np.asarray(angles, dtype=float) - self.angle_offset)
                          * self.angle_sign)

    def subset(self, order):
        """Return the same robot with cables taken in ``order`` (permutation or subset)."""
        idx = np.asarray(order, dtype=int)
        jdx = np.stack([2 * idx, 2 * idx + 1], -1).reshape(-1)
        pick = (lambda t, ix: tuple(t[i] for i in ix))
        return SpatialGeometry(
            anchors=self.anchors[idx], attachments=self.attachments[idx],
            names=pick(self.names, idx), frame_id=self.frame_id,
            length_stddev=self.length_stddev[idx], angle_stddev=self.angle_stddev[jdx],
            length_joints=pick(self.length_joints, idx),
            angle_joints=pick(self.angle_joints, jdx), angle_offset=self.angle_offset[jdx],
            angle_sign=self.angle_sign[jdx], mount_rpy=self.mount_rpy[idx],
            swivels=pick(self.swivels, idx), workspace=self.workspace, source=self.source)


def _swivel(value, src, i, name):
    """Validate one cable's ``swivel`` mapping (axis, reference, radius): a :class:`Swivel`."""
    key = 'swivel'
    if not isinstance(value, dict):
        raise ValueError(f'{_where(src, i, name, key)}: expected a mapping with axis, '
                         f'reference, radius; got {_short(value)}')
    _unknown_keys(value, SWIVEL_KEYS, src, i, name, prefix='swivel.')
    for k in SWIVEL_KEYS:
        if k not in value:
            raise ValueError(f'{_where(src, i, name, "swivel." + k)}: required key is missing')
    vec = {}
    for k in ('axis', 'reference'):
        v = value[k]
        xyz = [Geometry._finite(c) for c in v] \
            if isinstance(v, (list, tuple, np.ndarray)) and len(v) == 3 else None
        norm = math.sqrt(sum(c * c for c in xyz)) if xyz and None not in xyz else 0.0
        if not norm > 1e-9 or not math.isfinite(norm):
            raise ValueError(f'{_where(src, i, name, "swivel." + k)}: expected [x, y, z], '
                             f'three finite numbers, not all zero (a direction, base frame), '
                             f'got {_short(v)}')
        vec[k] = np.array(xyz) / norm
    a = vec['axis']
    e1 = vec['reference'] - (vec['reference'] @ a) * a
    s = float(np.linalg.norm(e1))
    if not s >= _MIN_REFERENCE_SINE:
        deg = math.degrees(math.asin(_MIN_REFERENCE_SINE))
        raise ValueError(f'{_where(src, i, name, "swivel.reference")}: must not be (nearly) '
                         f'parallel to swivel.axis (at least {deg:.1f} deg apart), '
                         f'got {_short(value["reference"])}')
    radius = Geometry._scalar(value['radius'], src, i, name, 'swivel.radius')
    if radius < 0.0:
        raise ValueError(f'{_where(src, i, name, "swivel.radius")}: must be >= 0 [m], '
                         f'got {radius!r}')
    return Swivel(axis=tuple(float(c) for c in a), reference=tuple(float(c) for c in e1 / s),
                  radius=radius)


def _first_coincident_3d(anchors):
    """First anchor pair ``(i, j)`` (least i, then j; j < i) closer than the minimum, or None."""
    for i in range(1, anchors.shape[0]):
        close = np.flatnonzero(np.linalg.norm(anchors[:i] - anchors[i], axis=1)
                               < _MIN_ANCHOR_DISTANCE_M)
        if close.size:
            return i, int(close[0])
    return None
