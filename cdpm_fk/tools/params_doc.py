"""
The node parameter tables of docs/parameters.md, generated from the declarations.

The declarations are the one home of every parameter:
``cdpm_fk.ros.fusion_params.PARAMETERS`` (``ParamSpec`` s) for ``fusion_node``
and the module-level ``PARAMETERS`` tables (name -> (default, description);
``READ_ONLY``) of ``sim_sensor_node`` and ``accuracy_monitor``.  They are read
without rclpy and without starting a node: ``fusion_params`` imports rclpy's
message packages only inside ``declare_and_read``, and the two node modules are
parsed (``ast.literal_eval`` of their tables), not imported.

Usage::

    python -m cdpm_fk.tools.params_doc            # (re)write docs/parameters.md
    python -m cdpm_fk.tools.params_doc --check    # exit 1 if it is out of date
"""

import argparse
import ast
import importlib.util
import math
from pathlib import Path
import sys

__all__ = ['parameter_rows', 'render', 'main', 'NODES', 'DOC_PATH']

DOC_PATH = Path(__file__).resolve().parents[2] / 'docs' / 'parameters.md'

#: node -> (module holding its declarations, one sentence on how it reads them)
NODES = {
    'fusion_node': (
        'cdpm_fk.ros.fusion_params',
        'All read-only, read once at start-up and validated (type, range, choices) '
        'before use; a bad value or geometry file stops the node with one line naming '
        'it and exit code 2. Integers are accepted for doubles.'),
    'sim_sensor_node': (
        'cdpm_fk.ros.sim_sensor_node',
        'Read once at start-up; a later `ros2 param set` of any of them is refused with '
        'a reason. Numbers accept integers and doubles (`-p rate_hz:=100`). Trajectory '
        'and fault syntax: [simulation.md](simulation.md#trajectories).'),
    'accuracy_monitor': (
        'cdpm_fk.ros.accuracy_monitor',
        'Read once at start-up. Numbers accept integers and doubles. What it computes: '
        '[simulation.md](simulation.md#accuracy_monitor).'),
}

_TYPES = {bool: 'bool', int: 'integer', float: 'double', str: 'string'}


def _type_name(default):
    if isinstance(default, (list, tuple)):
        return 'string array' if all(isinstance(v, str) for v in default) else 'array'
    return _TYPES[type(default)]


def _literal_tables(module):
    """``PARAMETERS`` and ``READ_ONLY`` of a module, parsed from its source."""
    origin = importlib.util.find_spec(module).origin
    tree = ast.parse(Path(origin).read_text(encoding='utf-8'), filename=origin)
    found = {}
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 \
                and isinstance(stmt.targets[0], ast.Name) \
                and stmt.targets[0].id in ('PARAMETERS', 'READ_ONLY'):
            found[stmt.targets[0].id] = ast.literal_eval(stmt.value)
    if 'PARAMETERS' not in found:
        raise RuntimeError(f'{origin}: no module-level PARAMETERS table')
    read_only = found.get('READ_ONLY', ())
    # READ_ONLY = True: every parameter of the module is read-only
    return found['PARAMETERS'], (tuple(found['PARAMETERS']) if read_only is True
                                 else tuple(read_only))


def _number(value):
    if isinstance(value, float) and math.isclose(value, math.pi):
        return 'pi'
    return f'{value:g}' if isinstance(value, float) else str(value)


def parameter_rows(node):
    """
    List the declared parameters of one node, in declaration order.

    Parameters
    ----------
    node : str
        A key of :data:`NODES`.

    Returns
    -------
    list of dict
        Keys ``name``, ``type``, ``default``, ``description``, ``range`` (text,
        '' when the declaration has none) and ``read_only`` (bool).

    """
    module = NODES[node][0]
    rows = []
    if node == 'fusion_node':
        from ..ros.fusion_params import PARAMETERS   # pure: no rclpy at import
        for spec in PARAMETERS:
            if spec.choices:
                rng = ', '.join(spec.choices)
            elif spec.low is not None:
                rng = f'[{_number(spec.low)}, {_number(spec.high)}]'
            else:
                rng = ''
            rows.append(dict(name=spec.name, type=_type_name(spec.default),
                             default=spec.default, description=spec.description,
                             range=rng, read_only=True))
        return rows
    table, read_only = _literal_tables(module)
    for name, (default, text) in table.items():
        rows.append(dict(name=name, type=_type_name(default), default=default,
                         description=text, range='', read_only=name in read_only))
    return rows


def _default_text(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return repr(value)
    return repr(value)


def _cell(text):
    return str(text).replace('|', '\\|')


def render():
    """Return the whole of docs/parameters.md as a string."""
    out = ['# Node parameters', '',
           'Generated by `python -m cdpm_fk.tools.params_doc` from the parameter '
           'declarations; do not edit by hand (`test/test_params_doc.py` fails when this '
           'file and the declarations differ). The same descriptions are what '
           '`ros2 param describe <node> <name>` prints.', '']
    for node, (module, note) in NODES.items():
        out += [f'## {node}', '', f'Declared in `{module.replace(".", "/")}.py`. {note}', '',
                '| name | type | default | range | read-only | description |',
                '|---|---|---|---|---|---|']
        for r in parameter_rows(node):
            out.append(f'| `{r["name"]}` | {r["type"]} | `{_cell(_default_text(r["default"]))}` '
                       f'| {_cell(r["range"])} | {"yes" if r["read_only"] else "no"} '
                       f'| {_cell(r["description"])} |')
        out.append('')
    return '\n'.join(out)


def main(argv=None):
    """Write docs/parameters.md, or with ``--check`` compare it with the declarations."""
    ap = argparse.ArgumentParser(prog='python -m cdpm_fk.tools.params_doc',
                                 description=__doc__.split('\n\n')[0].strip())
    ap.add_argument('--check', action='store_true',
                    help='exit 1 if the file differs from the declarations; write nothing')
    ap.add_argument('--path', type=Path, default=DOC_PATH, help='default: %(default)s')
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        current = args.path.read_text(encoding='utf-8') if args.path.exists() else ''
        if current != text:
            print(f'{args.path} is out of date: run python -m cdpm_fk.tools.params_doc',
                  file=sys.stderr)
            return 1
        return 0
    args.path.write_text(text, encoding='utf-8')
    print(f'wrote {args.path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
