"""
Compiled (numba) kernels of the estimation core: one implementation per algorithm.

Every kernel is written once, for one row (one measurement set), and used for a
single solve and, through ``prange``, for a batch on every core.  Compiled code
is cached on disk (``cache=True``): beside this file when the install is
writable, else in a per-user cache folder (see :func:`cache_dir`), so a
read-only install (a colcon ``install/`` under /opt) compiles once per user.
:func:`warmup` compiles or loads every kernel and reports how long it took; the
nodes call it before they subscribe.

No rclpy here, and no Python loop over rows anywhere below.
"""

import os
from pathlib import Path
import tempfile

__all__ = ['cache_dir', 'warmup']

_HERE = Path(__file__).resolve().parent


def _writable(path):
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix='.probe', delete=True)
        probe.close()
        return True
    except OSError:
        return False


def cache_dir():
    """
    Return the folder numba caches the compiled kernels in (None: beside the sources).

    ``$NUMBA_CACHE_DIR`` when set; else beside the sources when that folder is
    writable (a checkout, a user's own install); else the first writable of
    ``$XDG_CACHE_HOME/cdpm_fk/numba``, ``~/.cache/cdpm_fk/numba`` and
    ``<tmp>/cdpm_fk-<uid>/numba``.
    """
    if os.environ.get('NUMBA_CACHE_DIR'):
        return Path(os.environ['NUMBA_CACHE_DIR'])
    if _writable(_HERE / '__pycache__'):
        return None
    home = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    for base in (Path(home) / 'cdpm_fk' / 'numba',
                 Path(tempfile.gettempdir()) / f'cdpm_fk-{os.getuid()}' / 'numba'):
        if _writable(base):
            return base
    return None


def _configure():
    """Point numba's cache at :func:`cache_dir` before any kernel is defined."""
    folder = cache_dir()
    if folder is not None:
        import numba
        numba.config.CACHE_DIR = str(folder)
        os.environ.setdefault('NUMBA_CACHE_DIR', str(folder))


_configure()


def warmup():
    """
    Compile (first run) or load (cached) every kernel; return the seconds it took.

    Runs each public kernel once on a small problem, with the argument types
    the estimators pass, so that the first real call costs no compilation.
    """
    import time
    t0 = time.perf_counter()
    from .. import estimators
    estimators.warmup()
    return time.perf_counter() - t0
