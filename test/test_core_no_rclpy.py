"""The numpy core imports without rclpy (DESIGN.md: a test asserts it)."""

from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parent.parent

CORE = ['cdpm_fk', 'cdpm_fk.estimators', 'cdpm_fk.geometry', 'cdpm_fk.loop_closure',
        'cdpm_fk.bounds', 'cdpm_fk.integrity', 'cdpm_fk.lengths', 'cdpm_fk.simulation']


def _present(module):
    path = REPO / (module.replace('.', '/') + ('/__init__.py' if module == 'cdpm_fk' else '.py'))
    return path.is_file()


def test_core_imports_without_rclpy():
    modules = [m for m in CORE if _present(m)]
    assert 'cdpm_fk.estimators' in modules
    code = ('import sys; import ' + ', '.join(modules)
            + "; bad = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.'));"
            " assert not bad, bad")
    proc = subprocess.run([sys.executable, '-c', code], cwd=str(REPO), capture_output=True,
                          text=True, timeout=60,
                          env={'PYTHONPATH': str(REPO), 'PATH': '/usr/bin:/bin'})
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
