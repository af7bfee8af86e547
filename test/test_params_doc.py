"""docs/parameters.md is generated from the parameter declarations and matches them."""

import dataclasses
import os
import subprocess
import sys

from cdpm_fk.ros import fusion_params
from cdpm_fk.tools import params_doc

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_committed_parameter_docs_match_the_declarations():
    with open(params_doc.DOC_PATH, encoding='utf-8') as f:
        committed = f.read()
    assert committed == params_doc.render(), (
        'docs/parameters.md is out of date: run python -m cdpm_fk.tools.params_doc')
    assert params_doc.main(['--check']) == 0


def test_fusion_rows_are_the_declarations():
    rows = params_doc.parameter_rows('fusion_node')
    assert [r['name'] for r in rows] == [f.name for f in dataclasses.fields(
        fusion_params.FusionParams)]
    defaults = dataclasses.asdict(fusion_params.from_values({}))
    assert {r['name']: r['default'] for r in rows} == defaults
    assert all(r['read_only'] for r in rows)
    method = next(r for r in rows if r['name'] == 'method')
    assert method['range'] == ', '.join(fusion_params.METHODS)


def test_sim_and_monitor_rows_are_their_tables():
    from cdpm_fk.ros import accuracy_monitor, sim_sensor_node
    for node, module in (('sim_sensor_node', sim_sensor_node),
                         ('accuracy_monitor', accuracy_monitor)):
        rows = params_doc.parameter_rows(node)
        assert {r['name']: (r['default'], r['description']) for r in rows} == dict(
            module.PARAMETERS)
    for node, module in (('sim_sensor_node', sim_sensor_node),
                         ('accuracy_monitor', accuracy_monitor)):
        # every parameter of these two is read once at start-up: all read-only
        assert module.READ_ONLY is True
        assert all(r['read_only'] for r in params_doc.parameter_rows(node))


def test_check_reports_a_stale_file(tmp_path):
    stale = tmp_path / 'parameters.md'
    stale.write_text(params_doc.render().replace('slop_s', 'slop'), encoding='utf-8')
    assert params_doc.main(['--check', '--path', str(stale)]) == 1
    assert params_doc.main(['--path', str(stale)]) == 0
    assert params_doc.main(['--check', '--path', str(stale)]) == 0


def test_generator_needs_no_rclpy():
    code = ('import sys\n'
            'for m in ("rclpy", "rcl_interfaces", "sensor_msgs", "geometry_msgs"):\n'
            '    sys.modules[m] = None\n'
            'from cdpm_fk.tools.params_doc import render\n'
            'print(len(render()))\n')
    out = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) > 1000
