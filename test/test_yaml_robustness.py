"""
Malformed robot YAML files at node level: both nodes refuse to start, clearly.

Each case is written to ``tmp_path`` and given to ``python -m cdpm_fk.ros.fusion_node``
and ``python -m cdpm_fk.ros.sim_sensor_node`` (started together) as
``geometry_file``.  Each must exit with a non-zero code, print exactly one line
that says ``error``, naming the file and the offending key (or what is wrong
with the file as a whole), and no traceback.  The validation itself is tested
at core level in ``test/test_geometry.py``; this table checks that every kind
of failure reaches the user as one line through the node's start-up path.
"""

import subprocess
import sys

from conftest import wait_for
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

HEAD = 'frame_id: base\nsensors: {length_stddev: 0.01, angle_stddev: 0.02}\n'
GOOD = [('[0, 2]', '[-0.2, 0.1]'), ('[2, 2]', '[0.2, 0.1]'), ('[2, 0]', '[0.2, -0.1]')]


def cables(*rows):
    """Return a ``cables:`` block, one flow mapping per (anchor, attachment) row."""
    return 'cables:\n' + ''.join(f'  - {{name: c{i + 1}, anchor: {a}, attachment: {p}}}\n'
                                 for i, (a, p) in enumerate(rows))


#: case -> (file content (str or bytes), text the error line must contain)
CASES = {
    'empty_file': ('', 'file is empty'),
    'not_yaml': ('cables: [unclosed\n  - {name: \n', 'not valid YAML'),
    'top_level_list': ('- 1\n- 2\n', 'expected a mapping'),
    'missing_sensors': ('frame_id: base\n' + cables(*GOOD), "key 'sensors'"),
    'missing_attachment': (HEAD + 'cables:\n  - {name: c1, anchor: [0, 2]}\n'
                           '  - {name: c2, anchor: [2, 2], attachment: [0, 0]}\n'
                           '  - {name: c3, anchor: [2, 0], attachment: [0, 0]}\n',
                           "cables[0] ('c1'): key 'attachment'"),
    'cables_wrong_type': (HEAD + 'cables: {name: c1}\n', "key 'cables'"),
    'stddev_not_a_number': ('frame_id: base\nsensors: {length_stddev: abc, '
                            'angle_stddev: 0.02}\n' + cables(*GOOD),
                            "key 'sensors.length_stddev'"),
    'two_cables': (HEAD + cables(*GOOD[:2]), "key 'cables': a planar CDPM needs at least 3"),
    'coincident_anchors': (HEAD + cables(GOOD[0], ('[0, 2]', '[0.2, 0.1]'), GOOD[2]),
                           "cables[1] ('c2'): key 'anchor': coincides"),
    'nan_anchor': (HEAD + cables(GOOD[0], ('[.nan, 2]', '[0.2, 0.1]'), GOOD[2]),
                   "cables[1] ('c2'): key 'anchor'"),
    'string_anchor': (HEAD + cables(GOOD[0], ("['2', x]", '[0.2, 0.1]'), GOOD[2]),
                      "cables[1] ('c2'): key 'anchor'"),
    'not_utf8': (b'frame_id: base\n\xff\xfe\x00garbage\n', 'geometry'),
    # issue 13 items 7-8: strict YAML, bounded work and message
    'misspelt_key': (HEAD + cables(*GOOD).replace('{name: c2,', '{name: c2, lenght_stddev: 1,'),
                     "cables[1] ('c2'): key 'lenght_stddev': unknown key; did you mean "
                     "'length_stddev'?"),
    'duplicate_key': (HEAD + 'frame_id: other\n' + cables(*GOOD),
                      "key 'frame_id': duplicate key"),
    'alias_bomb': (HEAD + 'l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n'
                   + ''.join(f'l{k}: &l{k} [' + ', '.join([f'*l{k - 1}'] * 9) + ']\n'
                             for k in range(1, 9)) + 'cables: *l8\n',
                   'YAML anchors (&l0) and aliases are not allowed'),
}

NODES = {'fusion_node': 'cdpm_fk.ros.fusion_node',
         'sim_sensor_node': 'cdpm_fk.ros.sim_sensor_node'}


@pytest.mark.timeout(60)
@pytest.mark.parametrize('case', list(CASES))
def test_malformed_yaml_stops_both_nodes_with_one_line(start_process, tmp_path, case):
    content, expect = CASES[case]
    path = tmp_path / 'robot.yaml'
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    procs = {name: start_process([sys.executable, '-m', module, '--ros-args', '-p',
                                  f'geometry_file:={path}'], name=name)
             for name, module in NODES.items()}
    assert wait_for(lambda: not any(p.alive() for p in procs.values()), 45.0), \
        'a node kept running with a bad geometry file'
    for name, proc in procs.items():
        try:
            rc = proc.popen.wait(timeout=1.0)
        except subprocess.TimeoutExpired:     # pragma: no cover - covered by the wait above
            pytest.fail(f'{name} still running')
        out = proc.output()
        assert rc != 0, (name, out)
        assert 'Traceback' not in out, (name, out)
        errors = [line for line in out.splitlines() if 'error' in line.lower()]
        assert len(errors) == 1, (name, out)
        line = errors[0]
        assert line.startswith(f'{name}: error: '), (name, line)
        assert str(path) in line and expect in line, (name, line)
        assert len(line) <= 400, (name, len(line))
