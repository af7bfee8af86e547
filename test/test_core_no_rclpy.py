"""The core, the simulator and the bag I/O import without rclpy or any ROS message package."""

from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parent.parent

# every module under these packages (found, not listed: a new one is checked too)
LAYERS = ('core', 'sim', 'io')
# rclpy and the message packages the ROS layer uses (and their IDL runtime)
ROS = ('rclpy', 'rosidl_runtime_py', 'sensor_msgs', 'geometry_msgs', 'diagnostic_msgs',
       'nav_msgs', 'visualization_msgs', 'std_msgs', 'builtin_interfaces', 'lifecycle_msgs',
       'rcl_interfaces', 'mcap_ros2')


def _modules():
    mods = ['cdpm_fk']
    for layer in LAYERS:
        for path in sorted((REPO / 'cdpm_fk' / layer).rglob('*.py')):
            rel = path.relative_to(REPO).with_suffix('')
            parts = rel.parts[:-1] if rel.name == '__init__' else rel.parts
            mods.append('.'.join(parts))
    return mods


def test_core_imports_without_rclpy():
    modules = _modules()
    assert {'cdpm_fk.core.estimators', 'cdpm_fk.sim.simulation', 'cdpm_fk.io.bag'} <= set(modules)
    code = ('import sys; import ' + ', '.join(modules)
            + f"; bad = sorted(m for m in sys.modules if m.split('.')[0] in {ROS!r});"
            " assert not bad, bad")
    proc = subprocess.run([sys.executable, '-c', code], cwd=str(REPO), capture_output=True,
                          text=True, timeout=120,
                          env={'PYTHONPATH': str(REPO), 'PATH': '/usr/bin:/bin',
                               'NUMBA_CACHE_DIR': str(REPO / '.ros' / 'numba_cache_test')})
    assert proc.returncode == 0, proc.stderr


def test_check_would_catch_an_rclpy_import(tmp_path):
    """The subprocess check fails when a module does import rclpy (it can fail)."""
    fake = tmp_path / 'rclpy'             # shadows any real rclpy: the import succeeds
    fake.mkdir()
    (fake / '__init__.py').write_text('')
    (tmp_path / 'uses_ros.py').write_text('import rclpy  # noqa: F401\n')
    code = "import sys; import uses_ros; assert 'rclpy' not in sys.modules"
    proc = subprocess.run([sys.executable, '-c', code], cwd=str(tmp_path), capture_output=True,
                          text=True, timeout=60,
                          env={'PYTHONPATH': str(tmp_path), 'PATH': '/usr/bin:/bin'})
    assert proc.returncode != 0
    assert 'AssertionError' in proc.stderr
