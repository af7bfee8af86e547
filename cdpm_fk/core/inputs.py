"""
Validation and normalisation of everything :func:`cdpm_fk.estimate` takes.

:func:`prepare_inputs` is the one place that turns what a caller hands to
``estimate`` into arrays the estimators can trust, or raises ``ValueError``
naming the argument (issue 13 item 6).  The semantics are those of the
estimators' own checks (``_prepare``, ``_per_cable_stddev``, ``_measurements``
in :mod:`cdpm_fk.core.estimators`):

* ``lengths`` / ``angles``: array_like, shape (n,) or (N, n); both the same
  shape when both are given; ``None`` = all missing.  A length that is not
  finite or is <= 0 is missing, an angle that is not finite is missing; present
  angles are wrapped to (-pi, pi]; missing entries are stored as 0.0.  A numpy
  masked array's masked entries are missing.  Strings, bools, complex numbers
  and object arrays (``None``, mixed types) are refused: NaN marks a missing
  measurement.
* ``length_stddev`` / ``angle_stddev``: ``None`` (the geometry's), a real
  number or shape (n,), finite and > 0.
* ``initial_guess``: ``None``, shape (3,) or (N, 3); a row that is not all
  finite is "no guess" for that row.
* ``method``: one of :data:`METHODS`; ``fault_exclusion``: a bool;
  ``false_alarm_rate``: a real number in (0, 1).

Nothing here imports rclpy.
"""

from dataclasses import dataclass
import math
import numbers

import numpy as np

from .geometry import Geometry, wrap_angle

__all__ = ['Inputs', 'prepare_inputs', 'METHODS']

#: Same tuple as :data:`cdpm_fk.core.estimators.METHODS` (a test checks).
METHODS = ('lengths', 'angles', 'three_components', 'paper', 'fusion')

_KIND_NAMES = {'b': 'booleans', 'U': 'strings', 'S': 'bytes', 'O': 'objects',
               'c': 'complex numbers', 'M': 'datetimes', 'm': 'timedeltas',
               'V': 'structured values'}


@dataclass(frozen=True, eq=False)
class Inputs:
    """
    Validated inputs of :func:`cdpm_fk.estimate` (see :func:`prepare_inputs`).

    Attributes
    ----------
    lengths, angles : ndarray, shape (N, n), float64, C-contiguous [m], [rad]
        Present values (angles wrapped to (-pi, pi]); 0.0 where missing.
    has_length, has_angle : ndarray of bool, shape (N, n)
        Which measurements are present.
    length_stddev, angle_stddev : ndarray, shape (n,) [m], [rad]
        Per-cable standard deviations, finite and > 0.
    guess : ndarray, shape (N, 3) [m, m, rad]
        The initial guess per row; NaN rows where there is none.
    has_guess : ndarray of bool, shape (N,)
        Rows whose guess is usable (all three values finite).
    single : bool
        The measurements were one (n,) vector (results drop the N axis).
    method : str
    fault_exclusion : bool
    false_alarm_rate : float

    """

    lengths: np.ndarray
    angles: np.ndarray
    has_length: np.ndarray
    has_angle: np.ndarray
    length_stddev: np.ndarray
    angle_stddev: np.ndarray
    guess: np.ndarray
    has_guess: np.ndarray
    single: bool
    method: str = 'fusion'
    fault_exclusion: bool = True
    false_alarm_rate: float = 1e-3

    @property
    def shape(self):
        """Return ``(N, n)``: rows and cables."""
        return self.lengths.shape

    def guess_or_none(self):
        """Return :attr:`guess`, or None when no row has a usable guess."""
        return self.guess if np.any(self.has_guess) else None

    def as_prepare(self):
        """
        Return the tuple ``estimators._prepare`` returns, for a drop-in switch.

        ``(single, L, T, has_length, has_angle, length_stddev, angle_stddev,
        guess)`` with the guess already through ``_usable_guess`` (None when no
        row has one).
        """
        return (self.single, self.lengths, self.angles, self.has_length, self.has_angle,
                self.length_stddev, self.angle_stddev, self.guess_or_none())


def _real_array(value, key, *, allow_mask):
    """
    Return ``value`` as a float64 ndarray (masked entries NaN), or raise ValueError.

    Refuses strings, bools, complex numbers, objects and ragged nesting with a
    message naming ``key``.
    """
    mask = None
    if isinstance(value, np.ma.MaskedArray):
        mask = np.ma.getmaskarray(value)
        if not allow_mask and mask.any():
            raise ValueError(f'{key}: masked entries are not allowed here (masked at '
                             f'{np.argwhere(mask)[:4].tolist()})')
        value = np.ma.getdata(value)
    if isinstance(value, (str, bytes)):
        raise ValueError(f'{key}: expected real numbers, got a string {value[:40]!r}')
    if isinstance(value, (list, tuple)) and _holds_bool(value):
        raise ValueError(f'{key}: expected real numbers, got booleans (True/False)')
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as e:     # ragged nesting and the like
        raise ValueError(f'{key}: expected an array of real numbers, got '
                         f'{type(value).__name__} ({e})'[:300]) from None
    kind = a.dtype.kind
    if kind not in 'fiu':
        what = _KIND_NAMES.get(kind, f'dtype {a.dtype}')
        hint = ('; use NaN for a missing measurement' if kind == 'O' and allow_mask else '')
        raise ValueError(f'{key}: expected real numbers, got {what}{hint}')
    a = np.array(a, dtype=np.float64, order='C')      # a copy: never the caller's buffer
    if mask is not None and mask.any():
        a[np.broadcast_to(mask, a.shape)] = np.nan
    return a


def _holds_bool(seq, depth=0):
    """Whether a (nested) list or tuple holds a bool, which numpy would take as 0/1."""
    for v in seq:
        if isinstance(v, (bool, np.bool_)):
            return True
        if depth < 2 and isinstance(v, (list, tuple)) and _holds_bool(v, depth + 1):
            return True
    return False


def _measurements(values, n, key):
    if values is None:
        return None
    a = _real_array(values, key, allow_mask=True)
    if a.ndim not in (1, 2) or a.shape[-1] != n:
        raise ValueError(f'{key}: expected shape ({n},) or (N, {n}) for a {n}-cable robot, '
                         f'got shape {a.shape}')
    return a


def _stddev(value, default, n, key):
    if value is None:
        return np.array(default, dtype=np.float64)
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f'{key}: expected a real number or shape ({n},), got {value!r}')
    a = _real_array(value, key, allow_mask=False)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f'{key}: expected a scalar or shape ({n},), got shape {a.shape}')
    if not np.all(np.isfinite(a)) or np.any(a <= 0.0):
        raise ValueError(f'{key}: standard deviations must be finite and > 0, got {a.tolist()}')
    return a


def _guess(value, N):
    if value is None:
        return np.full((N, 3), np.nan), np.zeros(N, dtype=bool)
    g = _real_array(value, 'initial_guess', allow_mask=True)
    if g.shape not in ((3,), (N, 3)):
        hint = (' (a column vector: pass a flat (3,) pose)' if g.shape == (3, 1) else '')
        raise ValueError(f'initial_guess: expected shape (3,) or ({N}, 3), got {g.shape}'
                         f'{hint}')
    g = np.array(np.broadcast_to(g, (N, 3)))          # writable, C order
    return g, np.all(np.isfinite(g), axis=-1)


def _flag(value, key):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ValueError(f'{key}: expected True or False, got {value!r}')


def _rate(value):
    if type(value) is float and 0.0 < value < 1.0:      # the common case, fast
        return value
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in 'fiu':
        value = value[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f'false_alarm_rate: expected a real number in (0, 1), '
                         f'got {value!r}'[:300])
    rate = float(value)
    if not 0.0 < rate < 1.0:
        raise ValueError(f'false_alarm_rate: must be in (0, 1), got {value!r}')
    return rate


def guess_margin_value(value):
    """Return ``guess_margin`` as a float >= 0 [chi-square units], or raise ValueError."""
    if type(value) is float and 0.0 <= value < math.inf:     # the common case, fast
        return value
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f'guess_margin: expected a real number >= 0 (chi-square units), '
                         f'got {value!r}'[:300])
    margin = float(value)
    if not 0.0 <= margin < math.inf:
        raise ValueError(f'guess_margin: must be finite and >= 0, got {value!r}'[:300])
    return margin


def prepare_inputs(geometry, *, lengths=None, angles=None, length_stddev=None,
                   angle_stddev=None, initial_guess=None, method='fusion',
                   fault_exclusion=True, false_alarm_rate=1e-3):
    """
    Validate and normalise the arguments of :func:`cdpm_fk.estimate`.

    Parameters
    ----------
    geometry : Geometry
    lengths : array_like, shape (n,) or (N, n) [m], optional
        Cable lengths as the reels report them; NaN, non-finite, a geometric
        length (:meth:`Geometry.geometric_lengths`) <= 0 or masked = missing.
    angles : array_like, shape (n,) or (N, n) [rad], optional
        Cable angles; NaN, non-finite or masked = missing.
    length_stddev, angle_stddev : float or array_like, shape (n,), optional
        Per-cable standard deviations [m], [rad]; default the geometry's.
    initial_guess : array_like, shape (3,) or (N, 3), optional
        NaN (or any non-finite value) in a row = no guess for that row.
    method : str
        One of :data:`METHODS`.
    fault_exclusion : bool
    false_alarm_rate : float
        In (0, 1).

    Returns
    -------
    Inputs

    Raises
    ------
    ValueError
        On anything else; the message starts with the argument's name.

    """
    if not isinstance(geometry, Geometry):
        raise ValueError(f'geometry: expected a cdpm_fk.Geometry, got '
                         f'{type(geometry).__name__}')
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f'method: expected one of {METHODS}, got {method!r}'[:300])
    fault_exclusion = _flag(fault_exclusion, 'fault_exclusion')
    rate = _rate(false_alarm_rate)
    n = geometry.n
    L = _measurements(lengths, n, 'lengths')
    T = _measurements(angles, n, 'angles')
    shapes = {a.shape for a in (L, T) if a is not None}
    if len(shapes) > 1:
        raise ValueError(f'lengths and angles must have the same shape, got {sorted(shapes)}')
    shape = shapes.pop() if shapes else (n,)
    single = len(shape) == 1
    N = 1 if single else shape[0]
    L = np.full((N, n), np.nan) if L is None else L.reshape(N, n)
    T = np.full((N, n), np.nan) if T is None else T.reshape(N, n)
    with np.errstate(invalid='ignore'):                  # zero/negative lengths are missing
        ml = np.isfinite(L) & (geometry.geometric_lengths(L) > 0.0)   # (geometric ones)
    ma = np.isfinite(T)
    sl = _stddev(length_stddev, geometry.length_stddev, n, 'length_stddev')
    st = _stddev(angle_stddev, geometry.angle_stddev, n, 'angle_stddev')
    guess, has_guess = _guess(initial_guess, N)
    L = np.where(ml, L, 0.0)
    T = np.where(ma, wrap_angle(np.where(ma, T, 0.0)), 0.0)
    return Inputs(lengths=np.ascontiguousarray(L), angles=np.ascontiguousarray(T),
                  has_length=ml, has_angle=ma, length_stddev=sl, angle_stddev=st,
                  guess=guess, has_guess=has_guess, single=single, method=method,
                  fault_exclusion=fault_exclusion, false_alarm_rate=rate)
