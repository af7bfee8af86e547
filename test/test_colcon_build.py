"""
Build the package with colcon into a temporary workspace and check the install.

This is what a robot PC does (``colcon build`` in a workspace, then ``ros2 run
cdpm_fk fusion_node``): the console scripts must land in ``lib/cdpm_fk``, the
package must be in the ament index, the robot YAML files in ``share``, and the
installed ``fusion_node`` must start with its default robot found through the
ament index (not through the source checkout) and stay up.
"""

import os
from pathlib import Path
import shutil
import subprocess
import sys
import time

import pytest

REPO = Path(__file__).resolve().parent.parent
COLCON = Path(sys.executable).parent / 'colcon'
EXECUTABLES = ('fusion_node', 'fusion_lifecycle_node', 'sim_sensor_node', 'accuracy_monitor',
               'record', 'replay', 'calibrate')


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    if not COLCON.exists():
        pytest.fail(f'colcon not found beside {sys.executable}; install requirements.txt')
    ws = tmp_path_factory.mktemp('colcon_ws')
    src = ws / 'src' / 'cdpm_fk'
    ignore = shutil.ignore_patterns('.venv', 'build', 'install', 'log', '.git', '.ros',
                                    '__pycache__', '.pytest_cache', 'docs')
    shutil.copytree(REPO, src, ignore=ignore)
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    proc = subprocess.run([str(COLCON), 'build', '--base-paths', 'src'], cwd=ws, env=env,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, f'colcon build failed:\n{proc.stdout}\n{proc.stderr}'
    return ws / 'install'


def test_install_layout(colcon_install):
    prefix = colcon_install / 'cdpm_fk'
    for exe in EXECUTABLES:
        path = prefix / 'lib' / 'cdpm_fk' / exe
        assert path.is_file(), f'missing {path}'
        assert os.access(path, os.X_OK), f'not executable: {path}'
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'cdpm_fk').is_file()
    assert (prefix / 'share' / 'cdpm_fk' / 'package.xml').is_file()
    configs = sorted(p.name for p in (prefix / 'share' / 'cdpm_fk' / 'config').glob('*.yaml'))
    assert 'default_robot.yaml' in configs and 'four_cable_robot.yaml' in configs
    assert 'ekf.yaml' in configs
    launches = sorted(p.name for p in (prefix / 'share' / 'cdpm_fk' / 'launch').glob('*.py'))
    assert launches == ['ekf.launch.py', 'fusion.launch.py', 'fusion_lifecycle.launch.py',
                        'sim.launch.py']
    site = list(prefix.glob('lib/python3*/site-packages/cdpm_fk/core/estimators.py'))
    assert site, 'the Python package is not installed under lib/python3*/site-packages'


def test_installed_fusion_node_starts_and_stays_up(colcon_install, tmp_path, ros_env):
    """Source the workspace like a user, start lib/cdpm_fk/ros/fusion_node, expect it alive."""
    env = dict(ros_env)
    env.pop('PYTHONPATH', None)           # only the install space, not the checkout
    env['PATH'] = f'{Path(sys.executable).parent}{os.pathsep}{env.get("PATH", "")}'
    exe = colcon_install / 'cdpm_fk' / 'lib' / 'cdpm_fk' / 'fusion_node'
    script = (f'source "{colcon_install}/setup.bash" && exec "{exe}" '
              f'--ros-args -r __ns:=/colcon_check')
    log = open(tmp_path / 'fusion_node.log', 'w')
    proc = subprocess.Popen(['bash', '-c', script], env=env, stdout=log,
                            stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
        # a fresh install compiles the estimation kernels first (its own cache, beside
        # the installed sources): wait for the node's line saying they are ready
        deadline = time.monotonic() + 600.0
        while time.monotonic() < deadline and proc.poll() is None and \
                'estimation kernels ready' not in (tmp_path / 'fusion_node.log').read_text():
            time.sleep(0.2)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        out = (tmp_path / 'fusion_node.log').read_text()
        assert 'estimation kernels ready' in out, out
        assert proc.poll() is None, f'installed fusion_node exited ({proc.returncode}):\n{out}'
        assert 'Traceback' not in out, out
    finally:
        proc.send_signal(2)
        try:
            rc = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait(timeout=10)
        log.close()
    out = (tmp_path / 'fusion_node.log').read_text()
    assert rc in (0, -2, 130), f'fusion_node did not exit cleanly on SIGINT ({rc}):\n{out}'
    assert 'Traceback' not in out, out
