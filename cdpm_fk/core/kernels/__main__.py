"""``python -m cdpm_fk.core.kernels``: compile (or load) every kernel and say how long it took."""

from . import cache_dir, KINDS, warmup

if __name__ == '__main__':
    seconds = warmup(KINDS)
    print(f'cdpm_fk kernels ({", ".join(KINDS)}) ready in {seconds:.1f} s '
          f'(cache: {cache_dir() or "none"})')
