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
* Optionally (docs/pulleys.md) a cable leaves the frame over a pulley of radius
  ``r_i`` centred on ``b_i``: ``rho_i`` is then the geometric length ``l_i``
  (free segment plus wrapped arc) and ``theta_i`` the free segment's direction;
  a reel reports ``length_scale_i * l_i + length_offset_i``.

Nothing here imports rclpy.
"""

from dataclasses import dataclass, field, replace
import difflib
import math
from pathlib import Path
import reprlib
import types
from typing import Mapping, Optional, Tuple

import numpy as np

__all__ = ['Geometry', 'wrap_angle', 'default_geometry_file']

DEFAULT_LENGTH_STDDEV_M = 0.015
DEFAULT_ANGLE_STDDEV_RAD = 0.02
DEFAULT_FRAME_ID = 'cdpm_base'
_MIN_ANCHOR_DISTANCE_M = 1e-6

#: The robot YAML's keys, at every level (README "Robot YAML").
TOP_KEYS = ('frame_id', 'sensors', 'workspace', 'cables')
SENSOR_KEYS = ('length_stddev', 'angle_stddev')
WORKSPACE_KEYS = ('x', 'y')
CABLE_KEYS = ('name', 'anchor', 'attachment', 'length_joint', 'angle_joint', 'angle_offset',
              'angle_sign', 'length_stddev', 'angle_stddev', 'pulley', 'length_offset',
              'length_scale', 'uncertainty')
PULLEY_KEYS = ('radius', 'side', 'entry_angle')
#: Parameters whose 1-sigma uncertainty a robot file may state (``uncertainty``).
UNCERTAINTY_KEYS = ('anchor', 'attachment', 'pulley_radius', 'length_offset', 'length_scale',
                    'angle_offset')
#: Bounds on the work a robot file may cause (issue 13 item 8): its size, the
#: nesting of its collections, the digits of an integer, the length of a message.
MAX_FILE_BYTES = 128 * 1024
MAX_DEPTH = 16
MAX_INT_DIGITS = 30
MAX_MESSAGE = 300
_PAIR_BUDGET = 1 << 20    # anchor pairs per slice of the duplicate-anchor check

_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = _repr.maxlong = 48
_repr.maxlist = _repr.maxtuple = _repr.maxdict = _repr.maxset = 4
_repr.maxlevel = 2


def _short(value):
    """Return a bounded repr of ``value`` for an error message (never the whole thing)."""
    return _repr.repr(value)


def _one_line(message):
    """Return ``message`` on one line of at most :data:`MAX_MESSAGE` characters."""
    text = ' '.join(str(message).split())
    return text if len(text) <= MAX_MESSAGE else text[:MAX_MESSAGE - 3] + '...'


_PI = math.pi
_TWO_PI = 2.0 * math.pi
_FLOAT64 = np.dtype(np.float64)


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
        parts.append(f'cables[{index}]' + (f' ({_short(name)})' if name else ''))
    if key is not None:
        parts.append(f'key {_short(key)}')
    return ': '.join(parts)


def _unknown_keys(mapping, valid, src, index=None, name=None, prefix=''):
    """Raise ValueError on the first key of ``mapping`` not in ``valid`` (closest suggested)."""
    for key in mapping:
        if key in valid:
            continue
        close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6) \
            if isinstance(key, str) else []
        hint = f"did you mean '{prefix}{close[0]}'?" if close else \
            f'valid keys: {", ".join(valid)}'
        shown = prefix + key if isinstance(key, str) else key
        raise ValueError(f'{_where(src, index, name, shown)}: unknown key; {hint}')


def _first_coincident(anchors, tol):
    """
    Return ``(i, j)``, j < i, the first anchor pair closer than ``tol`` (least i, then j).

    Sorted along the axis with more distinct values, only pairs within ``tol``
    along it are compared (O(n log n) for any sensible frame; 2000 anchors take
    about a millisecond), in slices of at most :data:`_PAIR_BUDGET` pairs.
    """
    n = anchors.shape[0]
    axis = int(np.unique(anchors[:, 1]).size > np.unique(anchors[:, 0]).size)
    order = np.argsort(anchors[:, axis], kind='stable')
    s = anchors[order, axis]
    # candidates of sorted k: k+1 .. hi-1 (s <= s_k + tol; side='right' keeps ties
    # even where s_k + tol rounds to s_k)
    counts = np.searchsorted(s, s + tol, side='right') - np.arange(n) - 1
    ends = np.cumsum(counts)
    best = None
    start = 0
    while start < n:
        stop = max(int(np.searchsorted(ends, ends[start] - counts[start] + _PAIR_BUDGET,
                                       side='right')), start + 1)
        c = counts[start:stop]
        total = int(c.sum())
        if total:
            k = np.repeat(np.arange(start, stop), c)
            m = k + 1 + np.arange(total) - np.repeat(np.cumsum(c) - c, c)
            a, b = order[k], order[m]
            hit = np.hypot(anchors[a, 0] - anchors[b, 0], anchors[a, 1] - anchors[b, 1]) < tol
            if hit.any():
                i, j = np.maximum(a, b)[hit], np.minimum(a, b)[hit]
                r = np.lexsort((j, i))[0]
                pair = (int(i[r]), int(j[r]))
                best = pair if best is None else min(best, pair)
        start = stop
    return best


# ------------------------------------------------------------ strict YAML loader
_LOADERS = {}


def _strict_loader(fast=True):
    """
    Return the strict robot-file loader class (built once; PyYAML imported lazily).

    libyaml's parser where available (fast; it caps flow nesting at 1000 itself),
    PyYAML's Python composer on top of it with the checks, ``SafeConstructor``.
    """
    if fast in _LOADERS:
        return _LOADERS[fast]
    import re

    import yaml
    from yaml.composer import Composer
    from yaml.constructor import ConstructorError, SafeConstructor
    from yaml.events import AliasEvent
    from yaml.resolver import Resolver

    try:
        if not fast:
            raise ImportError('the pure-Python parser asked for')
        from yaml._yaml import CParser
        bases = (CParser,)
    except ImportError:                     # PyYAML without libyaml
        from yaml.parser import Parser
        from yaml.reader import Reader
        from yaml.scanner import Scanner
        bases = (Reader, Scanner, Parser)

    class _Refused(yaml.MarkedYAMLError):
        pass

    class StrictLoader(Composer, *bases, SafeConstructor, Resolver):
        def __init__(self, stream):
            bases[0].__init__(self, stream)
            for base in bases[1:]:
                base.__init__(self)
            Composer.__init__(self)
            SafeConstructor.__init__(self)
            Resolver.__init__(self)
            self._depth = 0

        def compose_node(self, parent, index):
            event = self.peek_event()
            if isinstance(event, AliasEvent):
                raise _Refused(problem=f'YAML aliases (*{_short(event.anchor)[1:-1]}) and '
                               f'anchors are not allowed in a robot file; write the value out',
                               problem_mark=event.start_mark)
            if getattr(event, 'anchor', None) is not None:
                raise _Refused(problem=f'YAML anchors (&{_short(event.anchor)[1:-1]}) and '
                               f'aliases are not allowed in a robot file; write the value out',
                               problem_mark=event.start_mark)
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise _Refused(problem=f'nested deeper than {MAX_DEPTH} levels',
                               problem_mark=event.start_mark)
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1

        def construct_yaml_int(self, node):
            digits = sum(ch.isdigit() for ch in node.value)
            if digits > MAX_INT_DIGITS:
                raise ConstructorError(None, None, f'integer of {digits} digits is out of '
                                       f'range (at most {MAX_INT_DIGITS})', node.start_mark)
            return super().construct_yaml_int(node)

    StrictLoader.add_constructor('tag:yaml.org,2002:int', StrictLoader.construct_yaml_int)
    # YAML 1.2 floats PyYAML's YAML 1.1 resolver reads as strings: 1e-2, 1.0e5, 5E3
    StrictLoader.add_implicit_resolver(
        'tag:yaml.org,2002:float',
        re.compile(r'^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$'),
        list('-+0123456789.'))
    _LOADERS[fast] = StrictLoader, yaml
    return _LOADERS[fast]


def _key_path(prefix, key):
    return f'{prefix}.{key}' if prefix else key


def _check_keys(node, src, prefix='', index=None, name=None):
    """
    Refuse duplicate keys, non-scalar keys and merge keys anywhere under ``node``.

    Walks the composed node tree (its depth is bounded by the composer), naming
    the cable (``cables[i] ('name')``) and the key path in the message.
    """
    from yaml.nodes import MappingNode, ScalarNode, SequenceNode
    if isinstance(node, SequenceNode):
        for i, item in enumerate(node.value):
            if prefix == 'cables' and index is None:
                label = None
                if isinstance(item, MappingNode):
                    label = next((v.value for k, v in item.value if isinstance(k, ScalarNode)
                                  and k.value == 'name' and isinstance(v, ScalarNode)), None)
                _check_keys(item, src, '', i, label)
            else:
                _check_keys(item, src, f'{prefix}[{i}]', index, name)
        return
    if not isinstance(node, MappingNode):
        return
    seen = {}
    for key, value in node.value:
        line = f'{key.start_mark.line + 1}:{key.start_mark.column + 1}'    # line:column
        if key.tag == 'tag:yaml.org,2002:merge':
            raise ValueError(f'{_where(src, index, name, _key_path(prefix, "<<"))}: merge keys '
                             f'are not allowed in a robot file (at {line})')
        if not isinstance(key, ScalarNode):
            raise ValueError(f'{_where(src, index, name, prefix or None)}: a key must be a '
                             f'plain name, got a {key.id} (at {line})')
        if key.value in seen:
            raise ValueError(f'{_where(src, index, name, _key_path(prefix, key.value))}: '
                             f'duplicate key (at {seen[key.value]} and {line}, line:column); '
                             f'each key may appear once')
        seen[key.value] = line
        _check_keys(value, src, _key_path(prefix, key.value), index, name)


def _load_yaml(text, path, fast=True):
    """Parse a robot file strictly (see :meth:`Geometry.from_yaml`); one-line ValueError."""
    loader_cls, yaml = _strict_loader(fast)
    loader = loader_cls(text)
    try:
        try:
            node = loader.get_single_node()
        except yaml.YAMLError as e:
            mark = getattr(e, 'problem_mark', None)
            at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
            raise ValueError(_one_line(f'{path}: not valid YAML{at}: '
                                       f'{getattr(e, "problem", None) or e}')) from None
        if node is None:
            return None
        try:
            _check_keys(node, path)
        except ValueError as e:
            raise ValueError(_one_line(e)) from None
        try:
            return loader.construct_document(node)
        except yaml.YAMLError as e:
            mark = getattr(e, 'problem_mark', None)
            at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
            raise ValueError(_one_line(f'{path}: not valid YAML{at}: '
                                       f'{getattr(e, "problem", None) or e}')) from None
        except (ValueError, OverflowError, RecursionError) as e:
            raise ValueError(_one_line(f'{path}: not valid YAML: {e}')) from None
    finally:
        loader.dispose()


def _robot_sections(data, src, *, top_keys, min_cables, kind):
    """
    Check the top level of a robot mapping; return ``(sensor defaults, cables)``.

    Shared by the planar and the spatial loader: ``frame_id``, ``sensors`` (both
    stddevs, positive) and a list of at least ``min_cables`` cables are required;
    unknown keys are refused with the closest valid one suggested.
    """
    if not isinstance(data, dict):
        raise ValueError(f'{src}: expected a mapping with keys frame_id, sensors, cables; '
                         f'got {type(data).__name__}')
    _unknown_keys(data, top_keys, src)
    for key in ('frame_id', 'sensors', 'cables'):
        if key not in data:
            raise ValueError(f'{_where(src, key=key)}: required key is missing')
    sensors = data['sensors']
    if not isinstance(sensors, dict):
        raise ValueError(f'{_where(src, key="sensors")}: expected a mapping with '
                         f'length_stddev and angle_stddev')
    _unknown_keys(sensors, SENSOR_KEYS, src, prefix='sensors.')
    defaults = {}
    for key in SENSOR_KEYS:
        if key not in sensors:
            raise ValueError(f'{_where(src, key="sensors." + key)}: required key is missing')
        defaults[key] = Geometry._scalar(sensors[key], src, None, None, 'sensors.' + key,
                                         positive=True)
    cables = data['cables']
    if not isinstance(cables, list):
        raise ValueError(f'{_where(src, key="cables")}: expected a list of cables, '
                         f'got {type(cables).__name__}')
    if len(cables) < min_cables:
        raise ValueError(f'{_where(src, key="cables")}: a {kind} CDPM needs at least '
                         f'{min_cables} cables, got {len(cables)}')
    return defaults, cables


def _cable_name(c, src, i, valid_keys):
    """Check cable ``i``'s mapping (keys; ``name``, ``anchor``, ``attachment``): its name."""
    if not isinstance(c, dict):
        raise ValueError(f'{_where(src, i)}: expected a mapping with name, anchor, '
                         f'attachment; got {_short(c)}')
    label = c.get('name') if isinstance(c.get('name'), str) else None
    _unknown_keys(c, valid_keys, src, i, label)
    for key in ('name', 'anchor', 'attachment'):
        if key not in c:
            raise ValueError(f'{_where(src, i, label, key)}: required key is missing')
    name = c['name']
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f'{_where(src, i, None, "name")}: must be a non-empty string, '
                         f'got {_short(name)}')
    return name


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
    pulley_radius : float or array_like, shape (n,) [m]
        Radius of the pulley centred on the anchor the cable leaves the frame
        over, >= 0; 0 (default) is a point anchor (docs/pulleys.md).
    pulley_side : float or array_like, shape (n,), each +1 or -1
        +1: the cable runs counter-clockwise around the pulley centre from the
        reel to the platform; -1: clockwise.
    pulley_entry_angle : float or array_like, shape (n,) [rad], base frame
        Direction, seen from the pulley, in which the reel lies.
    length_offset : float or array_like, shape (n,) [m]
    length_scale : float or array_like, shape (n,), > 0
        Reel encoder: reported length ``= length_scale * l + length_offset``.
    parameter_stddev : mapping, optional
        1-sigma uncertainty of the parameters, keys of :data:`UNCERTAINTY_KEYS`
        -> float or (n,) (anchor and attachment: per coordinate); stored as a
        read-only mapping of (n,) arrays, 0 where not given.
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
    pulley_radius: np.ndarray = 0.0
    pulley_side: np.ndarray = 1.0
    pulley_entry_angle: np.ndarray = 0.0
    length_offset: np.ndarray = 0.0
    length_scale: np.ndarray = 1.0
    parameter_stddev: Mapping[str, np.ndarray] = None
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
        pair = _first_coincident(anchors, _MIN_ANCHOR_DISTANCE_M)
        if pair is not None:
            i, j = pair
            raise ValueError(
                f'{_where(src, i, names[i], "anchor")}: coincides with the anchor '
                f'of cables[{j}] ({_short(names[j])}); anchors must be distinct')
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
                             f'got {float(sign[i])!r}')
        set_(self, 'angle_sign', _frozen(sign))
        if not isinstance(self.frame_id, str) or not self.frame_id.strip():
            raise ValueError(f'{_where(src, key="frame_id")}: must be a non-empty string, '
                             f'got {_short(self.frame_id)}')
        if self.workspace is not None:
            set_(self, 'workspace', self._workspace(self.workspace, src))
        self._model_fields(n, names, src)

    def _model_fields(self, n, names, src):
        """Validate and freeze the pulley, reel and uncertainty fields (docs/pulleys.md)."""
        set_ = object.__setattr__
        radius = self._per_cable(self.pulley_radius, n, 'pulley.radius', names, src)
        bad = np.flatnonzero(radius < 0.0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f'{_where(src, i, names[i], "pulley.radius")}: must be >= 0 '
                             f'(0: a point anchor), got {float(radius[i])!r}')
        side = self._per_cable(self.pulley_side, n, 'pulley.side', names, src)
        bad = np.flatnonzero(np.abs(np.abs(side) - 1.0) > 0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f'{_where(src, i, names[i], "pulley.side")}: must be +1 or -1, '
                             f'got {float(side[i])!r}')
        entry = self._per_cable(self.pulley_entry_angle, n, 'pulley.entry_angle', names, src)
        set_(self, 'pulley_radius', _frozen(radius))
        set_(self, 'pulley_side', _frozen(side))
        set_(self, 'pulley_entry_angle', _frozen(entry))
        set_(self, 'length_offset',
             _frozen(self._per_cable(self.length_offset, n, 'length_offset', names, src)))
        set_(self, 'length_scale',
             _frozen(self._per_cable(self.length_scale, n, 'length_scale', names, src,
                                     positive=True)))
        given = {} if self.parameter_stddev is None else self.parameter_stddev
        if not isinstance(given, Mapping):
            raise ValueError(f'{_where(src, key="uncertainty")}: expected a mapping of '
                             f'{", ".join(UNCERTAINTY_KEYS)}, got {_short(given)}')
        _unknown_keys(given, UNCERTAINTY_KEYS, src, prefix='uncertainty.')
        stddev = {}
        for key in UNCERTAINTY_KEYS:
            a = self._per_cable(given.get(key, 0.0), n, 'uncertainty.' + key, names, src)
            bad = np.flatnonzero(a < 0.0)
            if bad.size:
                i = int(bad[0])
                raise ValueError(f'{_where(src, i, names[i], "uncertainty." + key)}: must be '
                                 f'>= 0, got {float(a[i])!r}')
            stddev[key] = _frozen(a)
        set_(self, 'parameter_stddev', types.MappingProxyType(stddev))
        # the platform points of the workspace must stay outside every pulley
        if self.workspace is not None and np.any(radius > 0.0):
            (x0, x1), (y0, y1) = self.workspace
            ax, ay = self.anchors[:, 0], self.anchors[:, 1]
            gap = np.hypot(np.clip(ax, x0, x1) - ax, np.clip(ay, y0, y1) - ay)
            reach = np.hypot(self.attachments[:, 0], self.attachments[:, 1])
            bad = np.flatnonzero((radius > 0.0) & ~(gap - reach > radius))
            if bad.size:
                i = int(bad[0])
                raise ValueError(
                    f'{_where(src, i, names[i], "pulley.radius")}: a platform point of the '
                    f'workspace can reach into the pulley (radius {float(radius[i])!r} m, '
                    f'nearest platform point {float(gap[i] - reach[i])!r} m from its centre); '
                    f'the platform point must stay strictly outside the pulley')
        table = np.empty((n, 5))
        table[:, 0:2] = self.anchors
        table[:, 2], table[:, 3], table[:, 4] = radius, side, entry
        table.setflags(write=False)
        set_(self, '_cable_table', table)

    # ----------------------------------------------------------------- validation
    @staticmethod
    def _points(value, key, src):
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f'{_where(src, key=key)}: expected an (n, 2) array of finite '
                             f'numbers, got {_short(value)}') from None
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
        try:
            value = tuple(value)
        except TypeError:
            raise ValueError(f'{_where(src, key=key)}: expected {n} names, got '
                             f'{_short(value)}') from None
        names = tuple(value)
        if len(names) != n:
            raise ValueError(f'{_where(src, key=key)}: expected {n} names, got {len(names)}')
        seen = {}
        for i, nm in enumerate(names):
            if not isinstance(nm, str) or not nm.strip():
                raise ValueError(f'{_where(src, i, None, key)}: must be a non-empty string, '
                                 f'got {_short(nm)}')
            if nm in seen:
                raise ValueError(f'{_where(src, i, nm, key)}: duplicate of cables[{seen[nm]}]; '
                                 f'names must be unique')
            seen[nm] = i
        return names

    @staticmethod
    def _per_cable(value, n, key, names, src, positive=False):
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f'{_where(src, key=key)}: expected a number or {n} finite '
                             f'numbers, got {_short(value)}') from None
        if a.ndim == 0:
            a = np.full(n, float(a))
        if a.shape != (n,):
            raise ValueError(f'{_where(src, key=key)}: expected a number or {n} numbers, '
                             f'got shape {a.shape}')
        for i in range(n):
            if not math.isfinite(a[i]) or (positive and a[i] <= 0.0):
                raise ValueError(f'{_where(src, i, names[i], key)}: must be a finite '
                                 f'{"positive " if positive else ""}number, got {float(a[i])!r}')
        return a

    @staticmethod
    def _workspace(value, src):
        try:
            ws = np.array(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            ws = None
        if ws is None or ws.shape != (2, 2) or not np.all(np.isfinite(ws)) \
                or not np.all(ws[:, 0] < ws[:, 1]):
            raise ValueError(f'{_where(src, key="workspace")}: expected '
                             f'{{x: [xmin, xmax], y: [ymin, ymax]}} with min < max, '
                             f'got {_short(value)}')
        return ((float(ws[0, 0]), float(ws[0, 1])), (float(ws[1, 0]), float(ws[1, 1])))

    # --------------------------------------------------------------------- YAML
    @classmethod
    def from_yaml(cls, path):
        """
        Load and validate the robot YAML (format in the README).

        The file is read strictly: at most :data:`MAX_FILE_BYTES`, no duplicate
        keys, no unknown keys, no aliases or anchors, no merge keys, nesting at
        most :data:`MAX_DEPTH`, integers of at most :data:`MAX_INT_DIGITS`
        digits; ``1e-2`` is a float (YAML 1.2, where PyYAML's YAML 1.1 reads a
        string).

        Raises
        ------
        ValueError
            If the file cannot be read, is not YAML, or any key is missing,
            unknown, duplicated or invalid; one line of at most
            :data:`MAX_MESSAGE` characters naming the file, the cable and the key.

        """
        path = str(path)
        try:
            with open(path, 'rb') as f:
                raw = f.read(MAX_FILE_BYTES + 1)
        except OSError as e:
            raise ValueError(_one_line(f'{path}: cannot read robot geometry file: '
                                       f'{e.strerror or e}')) from None
        if len(raw) > MAX_FILE_BYTES:
            raise ValueError(f'{path}: robot geometry file is larger than '
                             f'{MAX_FILE_BYTES // 1024} KiB; refused unread')
        try:
            text = raw.decode('utf-8')
        except UnicodeDecodeError as e:
            raise ValueError(f'{path}: robot geometry file is not UTF-8 text: byte {e.start} '
                             f'cannot be decoded') from None
        data = _load_yaml(text, path)
        try:
            return cls.from_dict(data, source=path)
        except ValueError as e:
            raise ValueError(_one_line(e)) from None

    @classmethod
    def from_dict(cls, data, *, source=None):
        """
        Build from the parsed robot YAML mapping (see :meth:`from_yaml`).

        Unknown keys at any level are errors, with the closest valid key suggested.
        """
        from .spatial_geometry import is_spatial, SpatialGeometry
        if cls is Geometry and is_spatial(data):      # three coordinates: docs/spatial.md
            return SpatialGeometry.from_dict(data, source=source)
        try:
            return cls._from_dict(data, source)
        except (OverflowError, RecursionError, TypeError) as e:   # pragma: no cover - guard
            raise ValueError(_one_line(f'{source or "geometry"}: invalid robot geometry: '
                                       f'{type(e).__name__}: {e}')) from None

    @classmethod
    def _from_dict(cls, data, source):
        src = source or 'geometry'
        if data is None:
            raise ValueError(f'{src}: file is empty; expected a mapping with keys '
                             f"'frame_id', 'sensors', 'cables'")
        defaults, cables = _robot_sections(data, src, top_keys=TOP_KEYS, min_cables=3,
                                           kind='planar')
        cols = {k: [] for k in ('names', 'anchors', 'attachments', 'length_joints',
                                'angle_joints', 'length_stddev', 'angle_stddev',
                                'angle_offset', 'angle_sign', 'pulley_radius', 'pulley_side',
                                'pulley_entry_angle', 'length_offset', 'length_scale')}
        unc = {k: [] for k in UNCERTAINTY_KEYS}
        for i, c in enumerate(cables):
            name = _cable_name(c, src, i, CABLE_KEYS)
            cols['names'].append(name)
            for key, col in (('anchor', 'anchors'), ('attachment', 'attachments')):
                cols[col].append(cls._point(c[key], src, i, name, key))
            for key, col in (('length_joint', 'length_joints'), ('angle_joint', 'angle_joints')):
                jn = c.get(key, name)
                if not isinstance(jn, str) or not jn.strip():
                    raise ValueError(f'{_where(src, i, name, key)}: must be a non-empty string, '
                                     f'got {_short(jn)}')
                cols[col].append(jn)
            for key in SENSOR_KEYS:
                cols[key].append(cls._scalar(c.get(key, defaults[key]), src, i, name, key,
                                             positive=True))
            cols['angle_offset'].append(cls._scalar(c.get('angle_offset', 0.0), src, i, name,
                                                    'angle_offset'))
            cols['angle_sign'].append(cls._scalar(c.get('angle_sign', 1), src, i, name,
                                                  'angle_sign'))
            cls._read_model_keys(c, src, i, name, cols, unc)
        workspace = data.get('workspace')
        if workspace is not None:
            if isinstance(workspace, dict):
                _unknown_keys(workspace, WORKSPACE_KEYS, src, prefix='workspace.')
            if not isinstance(workspace, dict) or set(workspace) != set(WORKSPACE_KEYS):
                raise ValueError(f'{_where(src, key="workspace")}: expected '
                                 f'{{x: [xmin, xmax], y: [ymin, ymax]}}, got {_short(workspace)}')
            workspace = (workspace['x'], workspace['y'])
        return cls(frame_id=data['frame_id'], workspace=workspace, source=source,
                   parameter_stddev=unc, **cols)

    @classmethod
    def _read_model_keys(cls, c, src, i, name, cols, unc):
        """Read one cable's ``pulley``, ``length_offset``, ``length_scale``, ``uncertainty``."""
        pulley = c.get('pulley')
        if pulley is None:
            radius, side, entry = 0.0, 1.0, 0.0
        else:
            if not isinstance(pulley, dict):
                raise ValueError(f'{_where(src, i, name, "pulley")}: expected a mapping with '
                                 f'radius, side, entry_angle; got {_short(pulley)}')
            _unknown_keys(pulley, PULLEY_KEYS, src, i, name, prefix='pulley.')
            for key in PULLEY_KEYS:
                if key not in pulley:
                    raise ValueError(f'{_where(src, i, name, "pulley." + key)}: required key '
                                     f'is missing')
            radius = cls._scalar(pulley['radius'], src, i, name, 'pulley.radius', positive=True)
            side = cls._scalar(pulley['side'], src, i, name, 'pulley.side')
            if side not in (1.0, -1.0):
                raise ValueError(f'{_where(src, i, name, "pulley.side")}: must be +1 or -1, '
                                 f'got {_short(pulley["side"])}')
            entry = cls._scalar(pulley['entry_angle'], src, i, name, 'pulley.entry_angle')
        cols['pulley_radius'].append(radius)
        cols['pulley_side'].append(side)
        cols['pulley_entry_angle'].append(entry)
        cols['length_offset'].append(cls._scalar(c.get('length_offset', 0.0), src, i, name,
                                                 'length_offset'))
        cols['length_scale'].append(cls._scalar(c.get('length_scale', 1.0), src, i, name,
                                                'length_scale', positive=True))
        given = c.get('uncertainty', {})
        if not isinstance(given, dict):
            raise ValueError(f'{_where(src, i, name, "uncertainty")}: expected a mapping of '
                             f'{", ".join(UNCERTAINTY_KEYS)}; got {_short(given)}')
        _unknown_keys(given, UNCERTAINTY_KEYS, src, i, name, prefix='uncertainty.')
        for key in UNCERTAINTY_KEYS:
            v = cls._scalar(given.get(key, 0.0), src, i, name, 'uncertainty.' + key)
            if v < 0.0:
                raise ValueError(f'{_where(src, i, name, "uncertainty." + key)}: must be '
                                 f'>= 0, got {v!r}')
            unc[key].append(v)

    def to_dict(self):
        """
        Return the robot file as a plain mapping (:meth:`from_dict` round-trips it exactly).

        Only plain ``str``, ``float``, ``int``, ``list`` and ``dict`` (for
        ``yaml.safe_dump``); every per-cable value is written per cable, keys
        at their default value are left out (and the pulley side and entry
        angle of a cable without a pulley, which the model does not use: they
        read back as +1 and 0).
        """
        cables = []
        for i in range(self.n):
            c = {'name': self.names[i], 'anchor': [float(v) for v in self.anchors[i]],
                 'attachment': [float(v) for v in self.attachments[i]]}
            if self.length_joints[i] != self.names[i]:
                c['length_joint'] = self.length_joints[i]
            if self.angle_joints[i] != self.names[i]:
                c['angle_joint'] = self.angle_joints[i]
            c['length_stddev'] = float(self.length_stddev[i])
            c['angle_stddev'] = float(self.angle_stddev[i])
            if self.angle_offset[i] != 0.0:
                c['angle_offset'] = float(self.angle_offset[i])
            if self.angle_sign[i] != 1.0:
                c['angle_sign'] = int(self.angle_sign[i])
            if self.pulley_radius[i] > 0.0:
                c['pulley'] = {'radius': float(self.pulley_radius[i]),
                               'side': int(self.pulley_side[i]),
                               'entry_angle': float(self.pulley_entry_angle[i])}
            if self.length_offset[i] != 0.0:
                c['length_offset'] = float(self.length_offset[i])
            if self.length_scale[i] != 1.0:
                c['length_scale'] = float(self.length_scale[i])
            unc = {k: float(self.parameter_stddev[k][i]) for k in UNCERTAINTY_KEYS
                   if self.parameter_stddev[k][i] != 0.0}
            if unc:
                c['uncertainty'] = unc
            cables.append(c)
        out = {'frame_id': self.frame_id,
               'sensors': {'length_stddev': float(self.length_stddev[0]),
                           'angle_stddev': float(self.angle_stddev[0])}}
        if self.workspace is not None:
            out['workspace'] = {'x': [float(v) for v in self.workspace[0]],
                                'y': [float(v) for v in self.workspace[1]]}
        out['cables'] = cables
        return out

    @staticmethod
    def _finite(value):
        """Return ``value`` as a float if it is a finite real number (not bool), else None."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return None
        try:
            v = float(value)
        except OverflowError:              # an int beyond the float range
            return None
        return v if math.isfinite(v) else None

    @classmethod
    def _scalar(cls, value, src, i, name, key, positive=False):
        v = cls._finite(value)
        if v is None or (positive and v <= 0):
            raise ValueError(f'{_where(src, i, name, key)}: must be a finite '
                             f'{"positive " if positive else ""}number, got {_short(value)}')
        return v

    @classmethod
    def _point(cls, value, src, i, name, key):
        xy = [cls._finite(v) for v in value] \
            if isinstance(value, (list, tuple)) and len(value) == 2 else None
        if xy is None or None in xy:
            raise ValueError(f'{_where(src, i, name, key)}: expected [x, y], two finite '
                             f'numbers in metres, got {_short(value)}')
        return xy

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

    @property
    def has_pulleys(self) -> bool:
        """Whether any cable leaves the frame over a pulley (``pulley_radius > 0``)."""
        return bool(np.any(self.pulley_radius > 0.0))

    @property
    def cable_table(self):
        """
        Frame side of every cable as the kernels read it, read-only.

        Returns
        -------
        ndarray, shape (n, 5)
            ``(anchor x, anchor y, pulley_radius, pulley_side, pulley_entry_angle)``
            [m, m, m, -, rad], base frame.

        """
        return self._cable_table

    def inverse_kinematics(self, pose):
        """
        Geometric cable lengths and cable angles of a pose, Eq. (1) and (2).

        Parameters
        ----------
        pose : array_like, shape (..., 3) [m, m, rad]

        Returns
        -------
        lengths : ndarray, shape (..., n) [m]
            ``rho_i = |P_i - b_i|`` for a point anchor; over a pulley the free
            segment plus the wrapped arc (docs/pulleys.md).  What a reel reports
            is :meth:`reported_lengths` of it.
        angles : ndarray, shape (..., n) [rad], in (-pi, pi]
            ``theta_i``, direction of ``P_i - b_i`` (of the free segment) from the
            base X axis.

        """
        out = self._predict(pose)
        return out[..., 0], out[..., 1]

    def measurement_jacobians(self, pose):
        r"""
        Jacobians of the lengths and angles with respect to the pose.

        .. math::
            \partial\rho_i/\partial(t, \phi) = u_i^T [I, E Q p'_i], \quad
            \partial\theta_i/\partial(t, \phi) = u_{\perp i}^T [I, E Q p'_i] / \lambda_i

        with ``u_i = (cos theta_i, sin theta_i)`` the direction of the free
        segment, ``u_perp = (-sin, cos)``, ``E`` the rotation by +90 degrees and
        ``lambda_i`` the free length (``rho_i`` for a point anchor).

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
        Predicted geometric lengths, angles and their Jacobians in one pass.

        Computed by the cable-model kernel (:mod:`cdpm_fk.core.kernels.cable_model`).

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
        out = self._predict(pose)
        return out[..., 0], out[..., 1], out[..., 2:5], out[..., 5:8]

    def _predict(self, pose):
        """Kernel outputs (..., n, 14) of every cable at the poses (docs/pulleys.md)."""
        from .kernels.cable_model import OUT_SIZE, predict_rows
        pose = np.asarray(pose, dtype=float)
        if pose.shape[-1:] != (3,):
            raise ValueError(f'pose: expected shape (..., 3), got {pose.shape}')
        rows = np.ascontiguousarray(pose.reshape(-1, 3))
        out = np.empty((rows.shape[0], self.n, OUT_SIZE))
        predict_rows(self._cable_table, self.attachments, rows, out)
        return out.reshape(pose.shape[:-1] + (self.n, OUT_SIZE))

    def reported_lengths(self, lengths):
        """Return what the reels report: ``length_scale * l + length_offset`` [m]."""
        return self.length_scale * np.asarray(lengths, dtype=float) + self.length_offset

    def geometric_lengths(self, reported):
        """Return geometric lengths of reported ones (inverse of :meth:`reported_lengths`) [m]."""
        return (np.asarray(reported, dtype=float) - self.length_offset) / self.length_scale

    # ------------------------------------------------------------------ sensors
    def arm_to_theta(self, arm_angles):
        """Cable angles from sensor-arm angles, ``theta = sign * arm + offset`` [rad]."""
        lane = self.__dict__.get('_arm_lane')
        if lane is None:
            lane = ((self.n,), self.angle_sign.tolist(), self.angle_offset.tolist())
            object.__setattr__(self, '_arm_lane', lane)
        if type(arm_angles) is np.ndarray and arm_angles.dtype is _FLOAT64 \
                and arm_angles.shape == lane[0]:
            # one message (the nodes' call): the same IEEE operations as below on Python
            # floats (Python's float % is numpy's remainder), one numpy call instead of seven
            return np.array([_PI - (_PI - (s * a + o)) % _TWO_PI
                             for s, a, o in zip(lane[1], arm_angles.tolist(), lane[2])])
        return wrap_angle(self.angle_sign * np.asarray(arm_angles, dtype=float)
                          + self.angle_offset)

    def theta_to_arm(self, angles):
        """Sensor-arm angles from cable angles (inverse of :meth:`arm_to_theta`) [rad]."""
        return wrap_angle((np.asarray(angles, dtype=float) - self.angle_offset)
                          * self.angle_sign)

    def transformed(self, rotation_rad=0.0, translation=(0.0, 0.0)):
        """
        Return the same robot with its base frame moved rigidly (for invariance tests).

        Anchors map as ``b -> R b + t``; mount offsets and the pulleys' entry
        directions rotate with the frame.
        """
        c, s = math.cos(rotation_rad), math.sin(rotation_rad)
        R = np.array([[c, -s], [s, c]])
        anchors = self.anchors @ R.T + np.asarray(translation, dtype=float)
        return replace(self, anchors=anchors, workspace=None,
                       angle_offset=wrap_angle(self.angle_offset + rotation_rad),
                       pulley_entry_angle=wrap_angle(self.pulley_entry_angle + rotation_rad))

    def subset(self, order):
        """Return the same robot with cables taken in ``order`` (permutation or subset)."""
        idx = np.asarray(order, dtype=int)
        pick = (lambda t: tuple(t[i] for i in idx))
        return replace(self, anchors=self.anchors[idx], attachments=self.attachments[idx],
                       names=pick(self.names), length_stddev=self.length_stddev[idx],
                       angle_stddev=self.angle_stddev[idx],
                       length_joints=pick(self.length_joints),
                       angle_joints=pick(self.angle_joints),
                       angle_offset=self.angle_offset[idx], angle_sign=self.angle_sign[idx],
                       pulley_radius=self.pulley_radius[idx],
                       pulley_side=self.pulley_side[idx],
                       pulley_entry_angle=self.pulley_entry_angle[idx],
                       length_offset=self.length_offset[idx],
                       length_scale=self.length_scale[idx],
                       parameter_stddev={k: v[idx] for k, v in self.parameter_stddev.items()})
