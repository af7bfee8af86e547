"""
Compiled kernels cache on disk: beside the sources, or per user for a read-only install.

A read-only install (a colcon ``install/`` under /opt) cannot hold numba's cache
beside the kernels: the cache then goes to ``$XDG_CACHE_HOME`` (or
``~/.cache``) ``/cdpm_fk/numba-<key>``.  A second process loads a kernel from the
cache instead of compiling it (numba's own cache statistics say so).  The key
hashes the kernels' sources: a changed kernel gets a fresh folder (numba alone
checks a function's own file only, not the kernels it calls).
"""

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

REPO = Path(__file__).resolve().parent.parent

PROBE = r'''
import json
from cdpm_fk.core import kernels
from cdpm_fk.core.kernels import linalg
linalg.wrap(4.0)
stats = linalg.wrap.stats
print(json.dumps({'dir': str(kernels.cache_dir()), 'hits': sum(stats.cache_hits.values()),
                  'misses': sum(stats.cache_misses.values())}))
'''


def test_read_only_install_caches_under_the_user_cache(tmp_path, monkeypatch):
    """Not writable beside the kernels: the user's cache folder, keyed by the sources."""
    from cdpm_fk.core import kernels
    real = kernels._writable
    monkeypatch.setattr(kernels, '_writable',       # (root ignores write bits: simulated)
                        lambda path: not Path(path).is_relative_to(kernels._HERE)
                        and real(path))
    monkeypatch.delenv('CDPM_FK_CACHE_DIR', raising=False)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    folder = kernels.cache_dir()
    assert folder == tmp_path / 'xdg' / 'cdpm_fk' / f'numba-{kernels._source_key()}'
    assert folder.is_dir()
    monkeypatch.setattr(kernels, '_writable', lambda path: False)   # nothing writable
    assert kernels.cache_dir() is None


def test_a_second_process_loads_the_kernel_from_the_cache(tmp_path):
    env = dict(os.environ, CDPM_FK_CACHE_DIR=str(tmp_path / 'cache'),
               PYTHONPATH=str(REPO), PYTHONDONTWRITEBYTECODE='1')

    def probe():
        out = subprocess.run([sys.executable, '-c', PROBE], env=env, capture_output=True,
                             text=True, timeout=300, cwd=str(tmp_path))
        assert out.returncode == 0, out.stderr[-2000:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    first, second = probe(), probe()
    assert Path(first['dir']).is_relative_to(tmp_path / 'cache')
    assert first['misses'] >= 1 and first['hits'] == 0          # compiled, then saved
    assert second['hits'] >= 1 and second['misses'] == 0        # loaded from the cache


def test_cache_folder_is_keyed_by_the_kernel_sources(tmp_path, monkeypatch):
    from cdpm_fk.core import kernels
    key = kernels._source_key()
    src = tmp_path / 'kernels'
    shutil.copytree(REPO / 'cdpm_fk' / 'core' / 'kernels', src,
                    ignore=shutil.ignore_patterns('__pycache__'))
    monkeypatch.setattr(kernels, '_HERE', src)
    assert kernels._source_key() == key
    (src / 'newton.py').write_text((src / 'newton.py').read_text() + '\n# changed\n')
    assert kernels._source_key() != key
