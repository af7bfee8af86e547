"""
The single call's output key: what an estimate shares with others beyond its numbers.

A single estimate's flags (used and excluded measurements), status and dof
take few values on a robot; :func:`output_key` turns them into one integer so
that the estimators build those fields once per value and hand the same
read-only arrays to every estimate with that key (docs/kernels.md).
"""

from numba import njit

#: at most this many used flags get a key (beyond it the fields are built per call)
MAX_FLAGS = 40


@njit(cache=True, error_model='numpy', _nrt=False)
def output_key(o, used, n_used, excluded, status, dof):
    """
    Return an integer equal for two outputs exactly where flags, status and dof are equal.

    ``o[used:used + n_used] > 0`` are the used flags, ``o[excluded]`` the
    excluded measurement's index (-1: none; ``excluded`` < 0: the output has
    none), ``status`` the status code (0 to 7) and ``dof`` 0 to 63.  -1 (no
    key) beyond :data:`MAX_FLAGS` flags or those ranges.  A mixed radix, so
    distinct outputs never share a key: ``((bits (n_used + 1) + ex + 1) 8 +
    status) 64 + dof`` with ``ex + 1`` in ``0..n_used`` (below 2^55).
    """
    if n_used > MAX_FLAGS or not (0 <= status < 8 and 0 <= dof < 64):
        return -1
    ex = int(o[excluded]) + 1 if excluded >= 0 else 0
    if not 0 <= ex <= n_used:
        return -1
    key = 0
    for k in range(n_used):
        key = 2 * key + (1 if o[used + k] > 0.0 else 0)
    return ((key * (n_used + 1) + ex) * 8 + status) * 64 + dof
