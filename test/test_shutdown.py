"""
Shutdown the way launch and systemd do it: two SIGINTs milliseconds apart, a loaded CPU.

Before the fix (rclpy's signal handler, a ``KeyboardInterrupt`` raised wherever
the main thread was) a node aborted in 3 of 4 such runs (``terminate called
after throwing an instance of 'pybind11::error_already_set'``, exit -6) and a
single SIGINT could log ``[FATAL] ... publisher's context is invalid``.  Here:
``RUNS`` runs of the three nodes with a CPU hog, every exit 0, no traceback, no
abort, no ``[FATAL]``, the monitor's summary printed.  ``bench/double_sigint.py``
runs 50.  Also: ``--help`` and the exit code of a bad geometry for each node.
"""

import signal
import subprocess
import sys
import warnings

from conftest import REPO, wait_for
import pytest

pytest.importorskip('rclpy')

import shutdown_harness as harness  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

RUNS = 10
MODULES = {'sim_sensor_node': 'cdpm_fk.ros.sim_sensor_node',
           'fusion_node': 'cdpm_fk.ros.fusion_node',
           'accuracy_monitor': 'cdpm_fk.ros.accuracy_monitor'}


@pytest.mark.timeout(400)
def test_two_sigints_under_load_exit_cleanly(ros_env, tmp_path, ros_namespace):
    hogs = harness.start_hogs(1)
    failures, forced = [], []
    try:
        for k in range(RUNS):
            work = tmp_path / f'run{k}'
            work.mkdir()
            gap_s = (0.0005, 0.002, 0.005, 0.02)[k % 4]
            res = harness.run_once(ros_env, work, f'{ros_namespace}_{k}', gap_s=gap_s)
            assert set(res) == set(harness.NODES)
            failures += [(k, name, r['problems'], r['output'][-2000:])
                         for name, r in res.items() if r['problems']]
            forced += [(k, name) for name, r in res.items() if r['forced']]
    finally:
        harness.stop_hogs(hogs)
    assert not failures, '\n'.join(f'run {k} {n}: {p}\n{out}' for k, n, p, out in failures)
    if forced:
        warnings.warn(f'teardowns ended by the shutdown watchdog (exit 0): {forced}')


@pytest.mark.timeout(60)
@pytest.mark.parametrize('node', sorted(MODULES) + ['fusion_lifecycle_node'])
def test_help_prints_usage_and_exits_0(ros_env, node):
    module = MODULES.get(node, f'cdpm_fk.ros.{node}')
    r = subprocess.run([sys.executable, '-m', module, '--help'], env=ros_env,
                       capture_output=True, text=True, timeout=50)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f'usage: ros2 run cdpm_fk {node}')
    assert 'geometry_file' in r.stdout and 'exit codes' in r.stdout


@pytest.mark.timeout(60)
@pytest.mark.parametrize('node', sorted(MODULES))
def test_bad_geometry_exits_2_with_one_line(ros_env, tmp_path, node):
    bad = tmp_path / 'robot.yaml'
    bad.write_text('cables: [unclosed\n')
    r = subprocess.run([sys.executable, '-m', MODULES[node], '--ros-args', '-p',
                        f'geometry_file:={bad}'], env=ros_env, capture_output=True,
                       text=True, timeout=50)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert 'Traceback' not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith(f'{node}: error: ')]
    assert len(errors) == 1 and str(bad) in errors[0], r.stderr


@pytest.mark.timeout(60)
def test_sigterm_exits_0_and_the_monitor_prints_its_summary(start_process, ros_namespace):
    yaml = REPO / 'config' / 'default_robot.yaml'
    proc = start_process([sys.executable, '-m', MODULES['accuracy_monitor'], '--ros-args',
                          '-r', f'__ns:={ros_namespace}', '-p', f'geometry_file:={yaml}'],
                         name='monitor')
    assert wait_for(lambda: 'waiting' in proc.output() or not proc.alive(), 30.0), \
        proc.output()
    proc.popen.send_signal(signal.SIGTERM)
    assert proc.popen.wait(timeout=20) == 0, proc.output()
    assert harness.SUMMARY_MARKER in proc.output()
