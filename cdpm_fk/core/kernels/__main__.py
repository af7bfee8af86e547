"""``python -m cdpm_fk.core.kernels``: compile (or load) every kernel and say how long it took."""

from . import cache_dir, warmup

if __name__ == '__main__':
    seconds = warmup()
    print(f'cdpm_fk kernels ready in {seconds:.1f} s (cache: {cache_dir() or "none"})')
