"""
Typed, validated launch arguments of the cdpm_fk launch files (pure Python, no launch).

``ros2 launch`` hands every argument over as a string and the nodes convert them
only once they run: ``rate_hz:=abc`` used to fail inside the launch after
fusion_node had started, leaving it orphaned.  Each launch file here declares
its arguments from a table of :class:`LaunchArg` and validates all of them in
an ``OpaqueFunction`` with :func:`validate` *before* it creates any node: a bad
value raises :class:`LaunchArgumentError` (one line per bad argument, naming
it) and nothing starts.

Defaults come from the nodes' parameter tables (``sim_sensor_node.PARAMETERS``,
``fusion_params.PARAMETERS``), so ``ros2 launch`` and ``ros2 run`` cannot drift
apart (the sim's seed was 0 under ``ros2 run`` and 1 in the launch file).
"""

from dataclasses import dataclass
import math
from pathlib import Path

__all__ = ['LaunchArg', 'LaunchArgumentError', 'validate', 'SIM_ARGS', 'FUSION_ARGS',
           'EKF_ARGS', 'parse_bool']


class LaunchArgumentError(ValueError):
    """One or more launch arguments are invalid (one line per argument)."""


@dataclass(frozen=True)
class LaunchArg:
    """
    One launch argument: name, kind, default (as its launch string) and description.

    ``kind`` is ``'float'``, ``'int'``, ``'bool'``, ``'str'``, ``'robot_file'``
    (an existing, valid robot YAML; empty: the package default),
    ``'params_file'`` (an existing ROS params YAML; empty: none), ``'namespace'``,
    ``'trajectory'`` or ``'faults'`` (parsed against the robot file).
    ``low``/``high`` bound numbers (inclusive; ``low_open`` makes the lower
    bound exclusive).
    """

    name: str
    kind: str
    default: str
    description: str
    low: float = None
    high: float = None
    low_open: bool = False


def _string(value):
    """Return the launch string of a node parameter default."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return str(value)


def parse_bool(text):
    """Parse a launch boolean (``true``/``false``, any case, also ``1``/``0``)."""
    t = text.strip().lower()
    if t in ('true', '1', 'yes', 'on'):
        return True
    if t in ('false', '0', 'no', 'off'):
        return False
    raise ValueError(f'expected true or false, got {text!r}')


def _sim_default(name):
    from .sim_sensor_node import PARAMETERS
    return _string(PARAMETERS[name][0])


def _fusion_default(name):
    from .fusion_params import PARAMETERS
    return _string(next(p.default for p in PARAMETERS if p.name == name))


def _robot_arg():
    return LaunchArg('geometry_file', 'robot_file', '',
                     "Robot YAML shared by the nodes; empty: the package's "
                     'config/default_robot.yaml')


def _namespace_arg():
    return LaunchArg('namespace', 'namespace', '',
                     'Namespace of the nodes (e.g. /robot2); empty: none')


def _sim_args():
    return (
        _robot_arg(),
        _namespace_arg(),
        LaunchArg('rate_hz', 'float', _sim_default('rate_hz'), 'Simulated sensor rate [Hz]',
                  0.0, 10000.0, low_open=True),
        LaunchArg('trajectory', 'trajectory', _sim_default('trajectory'),
                  'Trajectory "<kind> key=value ..." (docs/simulation.md)'),
        LaunchArg('seed', 'int', _sim_default('seed'), 'Simulator seed', 0, 2 ** 63 - 1),
        LaunchArg('faults', 'faults', _sim_default('faults'),
                  'Faults separated by ";" (docs/simulation.md)'),
        LaunchArg('publish_markers', 'bool', _sim_default('publish_markers'),
                  'MarkerArray of anchors, cables and platform (for RViz)'),
        LaunchArg('use_filter', 'bool', _fusion_default('use_filter'),
                  "fusion_node's constant-velocity filter (and odom)"),
    )


def _fusion_args():
    return (
        _robot_arg(),
        LaunchArg('params_file', 'params_file', '',
                  'ROS params YAML for fusion_node (e.g. slop_s, use_filter); empty: none. '
                  'geometry_file, if given, overrides its value'),
        _namespace_arg(),
        LaunchArg('log_level', 'str', 'info', 'Log level of the node (debug shows every '
                                              'excluded measurement)'),
    )


#: Arguments of launch/sim.launch.py (sim + fusion + accuracy monitor).
SIM_ARGS = _sim_args()
#: Arguments of launch/fusion.launch.py (fusion_node alone, on a robot PC).
FUSION_ARGS = _fusion_args()
#: Arguments of launch/ekf.launch.py (sim + fusion + robot_localization's ekf_node).
EKF_ARGS = tuple(a for a in SIM_ARGS if a.name != 'publish_markers') + (
    LaunchArg('ekf_params_file', 'params_file', '',
              "ekf_node params YAML; empty: the package's config/ekf.yaml"),)

_LOG_LEVELS = ('debug', 'info', 'warn', 'error', 'fatal')


def _number(arg, text, kind):
    try:
        value = int(text, 0) if kind == 'int' else float(text)
    except ValueError:
        raise ValueError(f'expected {"an integer" if kind == "int" else "a number"}, '
                         f'got {text!r}') from None
    if kind == 'float' and not math.isfinite(value):
        raise ValueError(f'must be finite, got {text!r}')
    lo, hi = arg.low, arg.high
    if lo is not None and (value < lo or (arg.low_open and value == lo)):
        raise ValueError(f'must be {">" if arg.low_open else ">="} {lo:g}, got {text!r}')
    if hi is not None and value > hi:
        raise ValueError(f'must be <= {hi:g}, got {text!r}')
    return value


def _convert(arg, text, values):
    kind = arg.kind
    if kind in ('float', 'int'):
        return _number(arg, text, kind)
    if kind == 'bool':
        return parse_bool(text)
    if kind == 'str':
        if arg.name == 'log_level' and text.lower() not in _LOG_LEVELS:
            raise ValueError(f'must be one of {", ".join(_LOG_LEVELS)}, got {text!r}')
        return text
    if kind == 'namespace':
        if text and not all(part.isidentifier() for part in text.strip('/').split('/')):
            raise ValueError(f'not a valid ROS namespace: {text!r}')
        return text
    if kind == 'params_file':
        if not text:
            return ''
        path = Path(text).expanduser()
        if not path.is_file():
            raise ValueError(f'no such file: {text!r}')
        import yaml
        try:
            data = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as e:
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise ValueError(f'{text}: not valid YAML ({first})') from None
        if not isinstance(data, dict) or not all(
                isinstance(v, dict) and 'ros__parameters' in v for v in data.values()):
            raise ValueError(f'{text}: not a ROS params file (<node or /**>: '
                             f'ros__parameters: ...)')
        return str(path)
    if kind == 'robot_file':
        from ..core.geometry import default_geometry_file, Geometry
        path = text or str(default_geometry_file())
        values['_geometry'] = Geometry.from_yaml(path)    # raises ValueError, one line
        return path
    geometry = values.get('_geometry')
    if geometry is None:
        raise ValueError('needs a valid geometry_file')
    from ..sim.simulation import parse_faults, parse_trajectory
    if kind == 'trajectory':
        parse_trajectory(text, geometry)
        return text
    if kind == 'faults':
        parse_faults(text, geometry)
        return text
    raise AssertionError(f'unknown kind {kind!r}')       # pragma: no cover


def validate(specs, given):
    """
    Convert and check every argument of ``specs`` given as launch strings.

    Parameters
    ----------
    specs : sequence of LaunchArg
    given : mapping
        name -> string (``LaunchConfiguration(name).perform(context)``);
        missing names take their default.

    Returns
    -------
    dict
        name -> typed value (robot files as paths, with the parsed
        :class:`~cdpm_fk.core.geometry.Geometry` under ``'_geometry'`` if any).

    Raises
    ------
    LaunchArgumentError
        Every bad argument, one line each: ``rate_hz:=abc: expected a number,
        got 'abc'``.

    """
    values, errors = {}, []
    unknown = sorted(set(given) - {a.name for a in specs})
    for arg in specs:             # robot_file first: trajectory and faults need it
        if arg.kind != 'robot_file':
            continue
        text = given.get(arg.name, arg.default)
        try:
            values[arg.name] = _convert(arg, text, values)
        except ValueError as e:
            errors.append(f'{arg.name}:={text}: {e}'.splitlines()[0])
    for arg in specs:
        if arg.kind == 'robot_file':
            continue
        text = given.get(arg.name, arg.default)
        if arg.kind in ('trajectory', 'faults') and '_geometry' not in values:
            continue                               # reported with the robot file
        try:
            values[arg.name] = _convert(arg, text, values)
        except ValueError as e:
            errors.append(f'{arg.name}:={text}: {e}'.splitlines()[0])
    errors += [f'{name}: unknown launch argument' for name in unknown]
    if errors:
        raise LaunchArgumentError('invalid launch arguments, no node started:\n  '
                                  + '\n  '.join(errors))
    return values
