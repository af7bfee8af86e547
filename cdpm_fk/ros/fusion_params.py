"""
Parameters of the fusion node, declared in one place.

:data:`PARAMETERS` is the table (name, default, type, range, description) the
node declares with ``ParameterDescriptor`` s; every parameter is read-only (read
once at start-up).  :func:`declare_and_read` declares them on a node, reads
them and returns a validated, frozen :class:`FusionParams`; any problem raises
:class:`ParameterError` with one line naming the parameter (or the geometry
file, cable and key).
"""

from dataclasses import dataclass
import difflib
import math
from typing import Optional

__all__ = ['PARAMETERS', 'ParamSpec', 'FusionParams', 'ParameterError', 'declare_and_read',
           'from_values', 'METHODS', 'unknown_parameter_messages', 'warn_unknown_parameters']

#: Estimator methods of the core (``estimate(..., method=...)``).
METHODS = ('fusion', 'paper', 'three_components', 'lengths', 'angles')


class ParameterError(ValueError):
    """A parameter or the geometry file is invalid (message: one line)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default, description and inclusive range (numbers)."""

    name: str
    default: object
    description: str
    low: Optional[float] = None
    high: Optional[float] = None
    choices: Optional[tuple] = None


#: Every parameter of ``fusion_node``.  Ranges are inclusive; read-only all.
PARAMETERS = (
    ParamSpec('geometry_file', '',
              "Robot YAML (geometry + sensors). Empty: the package's "
              'config/default_robot.yaml.'),
    ParamSpec('length_stddev', 0.0,
              'Cable length noise stddev [m]; 0 keeps the YAML value(s).', 0.0, 10.0),
    ParamSpec('angle_stddev', 0.0,
              'Cable angle noise stddev [rad]; 0 keeps the YAML value(s).', 0.0, math.pi),
    ParamSpec('method', 'fusion', 'Estimator of the core.', choices=METHODS),
    ParamSpec('slop_s', 0.0005,
              'Largest stamp difference of a lengths/angles pair [s]; keep it below half '
              'the sample period.', 0.0, 1.0),
    ParamSpec('pairing_queue_size', 10,
              'Unpaired messages kept per input topic.', 1, 1000),
    ParamSpec('stale_timeout_s', 0.5,
              'An input kind with no valid message for this long is stale [s].', 0.001, 60.0),
    ParamSpec('future_tolerance_s', 0.1,
              'Reject stamps later than now + this [s].', 0.0, 60.0),
    ParamSpec('max_stamp_age_s', 1.0,
              'Reject stamps older than now - this [s]; 0 disables the check.', 0.0, 3600.0),
    ParamSpec('time_jump_reset_s', 1.0,
              'Stamps or the node clock going back by more than this reset pairing, '
              'ordering and the filter [s].', 0.001, 3600.0),
    ParamSpec('max_length_m', 0.0,
              'Largest plausible cable length [m]; 0: ten times the largest anchor '
              'distance.', 0.0, 1.0e6),
    ParamSpec('frame_id', '', 'Frame of the published pose; empty: the YAML frame_id.'),
    ParamSpec('child_frame_id', 'cdpm_platform', 'child_frame_id of the odom output.'),
    ParamSpec('fixed_axis_variance', 1.0e-6,
              'Variance of z [m^2], roll and pitch [rad^2] in the published covariance.',
              1.0e-12, 1.0),
    ParamSpec('qos_depth', 50,
              'History depth of the sensor subscriptions (absorbs stalls of a few ms at '
              '1 kHz).', 1, 1000),
    ParamSpec('use_filter', False,
              'Publish the constant-velocity Kalman-filtered pose (and odom).'),
    ParamSpec('publish_odom', True,
              'With use_filter: also publish nav_msgs/Odometry on odom.'),
    ParamSpec('filter_linear_accel_psd', 1.0,
              'Filter process noise: white-acceleration PSD of x, y [m^2/s^3].', 1.0e-9, 1.0e6),
    ParamSpec('filter_angular_accel_psd', 1.0,
              'Filter process noise: white-acceleration PSD of phi [rad^2/s^3].',
              1.0e-9, 1.0e6),
    ParamSpec('filter_gate_chi2', 0.0,
              'Filter innovation gate (NIS, 3 dof); 0 disables it.', 0.0, 1.0e6),
    ParamSpec('diagnostics_period_s', 1.0, 'Period of /diagnostics [s].', 0.05, 60.0),
    ParamSpec('warn_period_s', 5.0,
              'Smallest interval between two log warnings of one kind [s].', 0.0, 3600.0),
)

_SPECS = {p.name: p for p in PARAMETERS}


@dataclass(frozen=True)
class FusionParams:
    """Validated parameter values of the fusion node (see :data:`PARAMETERS`)."""

    geometry_file: str
    length_stddev: float
    angle_stddev: float
    method: str
    slop_s: float
    pairing_queue_size: int
    stale_timeout_s: float
    future_tolerance_s: float
    max_stamp_age_s: float
    time_jump_reset_s: float
    max_length_m: float
    frame_id: str
    child_frame_id: str
    fixed_axis_variance: float
    qos_depth: int
    use_filter: bool
    publish_odom: bool
    filter_linear_accel_psd: float
    filter_angular_accel_psd: float
    filter_gate_chi2: float
    diagnostics_period_s: float
    warn_period_s: float


def _check(spec, value):
    d = spec.default
    if isinstance(d, bool):
        ok = isinstance(value, bool)
        want = 'a bool (true/false)'
    elif isinstance(d, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
        want = 'an integer'
    elif isinstance(d, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        want = 'a number'
    else:
        ok = isinstance(value, str)
        want = 'a string'
    if not ok:
        raise ParameterError(f'parameter {spec.name!r}: expected {want}, got {value!r}')
    if isinstance(d, float):
        value = float(value)
        if not math.isfinite(value):
            raise ParameterError(f'parameter {spec.name!r}: must be finite, got {value!r}')
    if spec.low is not None and not (spec.low <= value <= spec.high):
        raise ParameterError(f'parameter {spec.name!r}: must be in [{spec.low}, {spec.high}], '
                             f'got {value!r}')
    if spec.choices is not None and value not in spec.choices:
        raise ParameterError(f'parameter {spec.name!r}: must be one of '
                             f'{", ".join(spec.choices)}; got {value!r}')
    return value


def from_values(values=None) -> FusionParams:
    """
    Validate a mapping of parameter values (defaults for the rest).

    Raises
    ------
    ParameterError
        Unknown name, wrong type or out-of-range value; the message names it.

    """
    values = dict(values or {})
    unknown = sorted(set(values) - set(_SPECS))
    if unknown:
        raise ParameterError(f'unknown parameter {unknown[0]!r}')
    out = {}
    for spec in PARAMETERS:
        out[spec.name] = _check(spec, values.get(spec.name, spec.default))
    return FusionParams(**out)


def declare_and_read(node) -> FusionParams:
    """
    Declare every parameter on ``node`` (read-only, with descriptors) and read them.

    Values are validated here (type, range, choices), not by rclpy, so a wrong
    value gives one line naming the parameter rather than an exception
    traceback from deep inside rclpy.

    Raises
    ------
    ParameterError

    """
    from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                    ParameterType)
    types = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
             float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}
    values = {}
    overrides = getattr(node, '_parameter_overrides', None) or {}
    for spec in PARAMETERS:
        if spec.name in overrides:     # our one-line message before rclpy's range check
            _check(spec, overrides[spec.name].value)
        desc = spec.description
        if spec.choices:
            desc += f' One of: {", ".join(spec.choices)}.'
        # dynamic_typing: an override of the wrong type reaches our check (and its clear
        # message) instead of raising inside declare_parameter; ranges are in the text.
        descriptor = ParameterDescriptor(
            name=spec.name, type=types[type(spec.default)], description=desc,
            read_only=True, dynamic_typing=True)
        if spec.low is not None:
            if isinstance(spec.default, float):
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(spec.low), to_value=float(spec.high))]
            else:
                descriptor.integer_range = [IntegerRange(
                    from_value=int(spec.low), to_value=int(spec.high))]
        if node.has_parameter(spec.name):     # configured before (a lifecycle node)
            values[spec.name] = node.get_parameter(spec.name).value
            continue
        try:
            param = node.declare_parameter(spec.name, spec.default, descriptor)
        except Exception as e:  # noqa: BLE001 - rclpy raises several kinds here
            raise ParameterError(f'parameter {spec.name!r}: {e}') from None
        values[spec.name] = param.value
    return from_values(values)


def unknown_parameter_messages(given, declared):
    """
    One warning per name in ``given`` that is not ``declared``, naming the closest one.

    ``qos_overrides.*`` (rclpy's QoS overrides) are not parameters of ours and
    are skipped.

    Examples
    --------
    >>> unknown_parameter_messages(['slopp_s', 'slop_s'], ['slop_s', 'method'])
    ["unknown parameter 'slopp_s' ignored; did you mean 'slop_s'?"]

    """
    declared = sorted(declared)
    out = []
    for name in sorted(set(given) - set(declared)):
        if name.startswith('qos_overrides.'):
            continue
        close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]!r}?" if close else \
            f" (declared: {', '.join(declared)})"
        out.append(f'unknown parameter {name!r} ignored{hint}')
    return out


def warn_unknown_parameters(node):
    """
    WARN for each parameter given to ``node`` (``-p``, ``--params-file``) it does not declare.

    Call after declaring.  The names given are the node's parameter overrides
    (what rclpy collected from the command line and the params files for this
    node, ``/**`` included); a misspelt ``slopp_s`` would otherwise be ignored
    in silence.  Returns the messages.
    """
    overrides = getattr(node, '_parameter_overrides', None) or {}
    declared = [name for name in getattr(node, '_parameters', {})]
    messages = unknown_parameter_messages(overrides, declared)
    for text in messages:
        node.get_logger().warning(text)
    return messages
