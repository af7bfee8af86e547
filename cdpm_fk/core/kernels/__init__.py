"""
Compiled (numba) kernels of the estimation core: one implementation per algorithm.

Every kernel is written once, for one row (one measurement set), and used for a
single solve and, through ``prange``, for a batch on every core.  Compiled code
is cached on disk (``cache=True``): beside this file when the install is
writable, else in a per-user cache folder, keyed by the kernels' sources (see
:func:`cache_dir`), so a read-only install (a colcon ``install/`` under /opt)
compiles once per user and a changed kernel is never served stale.
:func:`warmup` compiles or loads every kernel and reports how long it took; the
nodes call it before they subscribe.

No rclpy here, and no Python loop over rows anywhere below.
"""

import hashlib
import os
from pathlib import Path
import tempfile

__all__ = ['cache_dir', 'warmup', 'KINDS']

_HERE = Path(__file__).resolve().parent


def _writable(path):
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix='.probe', delete=True)
        probe.close()
        return True
    except OSError:
        return False


def _source_key():
    """Hash of every kernel source: numba checks only a function's own file, not its callees."""
    h = hashlib.sha1()
    for path in sorted(_HERE.glob('*.py')):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


def cache_dir():
    """
    Return the folder numba caches the compiled kernels in.

    ``$CDPM_FK_CACHE_DIR`` when set; else ``__pycache__/numba-<key>`` beside
    the kernels when that folder is writable (a checkout, a user's own
    install); else the first writable of ``$XDG_CACHE_HOME/cdpm_fk``,
    ``~/.cache/cdpm_fk`` and ``<tmp>/cdpm_fk-<uid>``, each with
    ``numba-<key>`` below it.  ``<key>`` hashes the kernels' sources: numba
    invalidates a cached function when its own file changes but not when a
    kernel it calls in another file does, so a changed kernel gets a fresh
    folder.  None when nothing is writable (numba then compiles every run).
    """
    key = 'numba-' + _source_key()
    if os.environ.get('CDPM_FK_CACHE_DIR'):
        return Path(os.environ['CDPM_FK_CACHE_DIR']) / key
    home = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    for base in (_HERE / '__pycache__', Path(home) / 'cdpm_fk',
                 Path(tempfile.gettempdir()) / f'cdpm_fk-{os.getuid()}'):
        if _writable(base / key):
            return base / key
    return None


def _configure():
    """Point numba's cache at :func:`cache_dir` before any kernel is defined."""
    folder = cache_dir()
    if folder is not None:
        from numba.core import config
        config.CACHE_DIR = str(folder)


_configure()


_WARM = {}          # kind -> seconds the first warm-up of that kind took in this process
#: What :func:`warmup` can compile: the planar estimators (every node and tool), the
#: spatial ones (a spatial robot) and the self-calibration.
KINDS = ('planar', 'spatial', 'calibration')


def _warm_kind(kind):
    if kind == 'planar':
        from .. import estimators
        from . import methods
        estimators.warmup()
        methods.warmup()
    elif kind == 'spatial':
        from .. import spatial_estimators
        spatial_estimators.warmup()
    elif kind == 'calibration':
        from .. import calibration
        calibration.warmup()
    else:
        raise ValueError(f'unknown kernel kind {kind!r}; expected one of {KINDS}')


def warmup(kinds=('planar',)):
    """
    Compile (first run) or load (cached) the kernels of ``kinds``; return the seconds it took.

    Runs each public entry point once on a small problem, with the argument
    types the estimators pass, so that the first real call costs no
    compilation.  Once per process and kind: a kind already warm costs nothing.
    ``python -m cdpm_fk.core.kernels`` warms every kind in :data:`KINDS`.
    """
    import time
    total = 0.0
    for kind in kinds:
        if kind not in _WARM:
            t0 = time.perf_counter()
            _warm_kind(kind)
            _WARM[kind] = time.perf_counter() - t0
        total += _WARM[kind]
    return total
