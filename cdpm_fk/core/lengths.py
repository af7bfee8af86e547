r"""
Lengths-only forward kinematics of a planar CDPM (Garant et al. 2017, Sect. 3).

Model (Eq. 1), pose ``x = (x, y, phi)`` of the platform origin O' in the base
frame:

.. math::
    P_i = t + Q(\phi) p'_i, \qquad \rho_i = \lVert P_i - b_i \rVert_2 .

* Three cables: the direct kinematics of the planar 3-RPR mechanism (Gosselin,
  Sefrioui and Richard 1992), up to six real assembly modes, all returned by
  :func:`assembly_modes`.
* More than three cables: weighted nonlinear least squares on the length
  residuals, :func:`solve_lengths`.

Both are thin wrappers (validation, array layout) around the compiled row
kernels of :mod:`cdpm_fk.core.kernels.lengths`, where the derivation (the
sextic in ``exp(i phi)``, no ``tan(phi/2)``) and the multi-start live; one
kernel serves a single solve and, with ``prange``, a batch.

Nothing here imports rclpy or scipy.

"""

import numpy as np

from .kernels import lengths as _kernel

__all__ = ['assembly_modes', 'solve_lengths', 'MAX_ASSEMBLY_MODES']

MAX_ASSEMBLY_MODES = _kernel.MAX_ASSEMBLY_MODES
ORIENTATION_WEIGHT_M = _kernel.ORIENTATION_WEIGHT_M   # [m/rad], phi term of a guess distance
CHI2_MARGIN = _kernel.CHI2_MARGIN                     # [-], minima this close to the best tie
_PARALLEL_ROWS = 64        # batches from this many rows run on every core (prange)


def _as_lengths(lengths, n, name='lengths'):
    """Validate a (k,) or (N, k) lengths array; NaN allowed, negative or inf not."""
    a = np.asarray(lengths, dtype=float)
    if a.ndim not in (1, 2) or a.shape[-1] != n:
        raise ValueError(f'{name}: expected shape ({n},) or (N, {n}), got {a.shape}')
    if np.isinf(a).any() or (a < 0).any():
        raise ValueError(f'{name}: cable lengths must be finite and >= 0 (NaN = missing)')
    return a


def _workspace(geometry):
    """``(xmin, xmax, ymin, ymax)`` of the geometry's workspace, NaN where none."""
    if geometry.workspace is None:
        return np.full(4, np.nan)
    return np.array(geometry.workspace, dtype=float).reshape(4)


# ---------------------------------------------------------------- public API
def assembly_modes(geometry, lengths, *, cables=None):
    """
    Compute every real assembly mode of three cables (planar 3-RPR direct kinematics).

    Solves Eq. (1) for three cables exactly: ``rho_i = |t + Q(phi) p'_i - b_i|``,
    ``i`` in ``cables``.  The problem reduces to a sextic in ``z = exp(i phi)``
    (Gosselin, Sefrioui and Richard 1992), see the module docstring; each root on
    the unit circle gives a candidate, polished by Newton steps and kept only if
    it reproduces the three lengths to ``1e-9`` times the size of the robot.

    Parameters
    ----------
    geometry : Geometry
        The robot.
    lengths : array_like, shape (3,), (N, 3), (n,) or (N, n) [m]
        Cable lengths, >= 0.  If the last axis has ``geometry.n`` entries, column
        ``j`` is the length of cable ``j`` and ``cables`` selects three columns
        (this reading wins when ``geometry.n == 3``).  Otherwise the last axis
        has 3 entries, the lengths of cables ``cables[0], cables[1],
        cables[2]`` in that order.  A row with a NaN among the three used
        lengths has no mode.
    cables : sequence of 3 int, optional
        Distinct cable indices into ``geometry`` (default ``(0, 1, 2)``).

    Returns
    -------
    poses : ndarray, shape (N, 6, 3) or (6, 3) [m, m, rad], base frame
        The assembly modes ``(x, y, phi)``, phi in (-pi, pi], sorted by phi,
        padded with NaN rows.
    count : ndarray, shape (N,), int, or int
        Number of modes found (0 .. 6).

    Raises
    ------
    ValueError
        On a bad shape, bad cable indices, or negative / infinite lengths.

    Notes
    -----
    An architecturally singular robot (e.g. coincident attachment points, where
    ``phi`` is undetermined) has no isolated modes: count 0.

    Examples
    --------
    >>> g = Geometry.from_yaml('config/default_robot.yaml')      # doctest: +SKIP
    >>> rho, _ = g.inverse_kinematics([1.0, 1.0, 0.1])            # doctest: +SKIP
    >>> poses, count = assembly_modes(g, rho)                     # doctest: +SKIP

    """
    n = geometry.n
    idx = np.arange(3) if cables is None else np.asarray(cables)
    if idx.shape != (3,) or not np.issubdtype(idx.dtype, np.integer) \
            or len(set(idx.tolist())) != 3 or idx.min() < 0 or idx.max() >= n:
        raise ValueError(f'cables: expected 3 distinct cable indices in [0, {n}), got {cables!r}')
    a = np.asarray(lengths, dtype=float)
    if a.ndim in (1, 2) and a.shape[-1] == n:
        a = _as_lengths(a, n)[..., idx]
    else:
        a = _as_lengths(a, 3)
    single = a.ndim == 1
    rho = np.ascontiguousarray(np.atleast_2d(a))
    N = rho.shape[0]
    poses = np.empty((N, MAX_ASSEMBLY_MODES, 3))
    count = np.empty(N, dtype=np.int64)
    run = _kernel.modes3_batch if N >= _PARALLEL_ROWS else _kernel.modes3_rows
    run(np.ascontiguousarray(geometry.anchors[idx]),
        np.ascontiguousarray(geometry.attachments[idx]), rho, poses, count)
    if single:
        return poses[0], int(count[0])
    return poses, count


def solve_lengths(geometry, lengths, *, length_stddev, initial_guess=None, exact_three=False):
    r"""
    Estimate the pose from cable lengths alone (Sect. 3).

    With exactly three lengths present in a row, the pose is one of the exact
    assembly modes (:func:`assembly_modes`).  With more, it minimises the
    weighted least-squares cost

    .. math::
        \chi^2(x) = \sum_{i\ \mathrm{present}}
            \left(\frac{\lVert t + Q(\phi) p'_i - b_i \rVert - \rho_i}
                        {\sigma_i}\right)^2

    by Newton / Gauss-Newton (:func:`cdpm_fk.core.kernels.newton.refine`),
    started from every assembly mode of every triple of present cables (robots
    of up to five cables; the first three and the last three present ones for
    more), where noise leaves no triple an exact mode from a grid of phi with
    a linear estimate of t, and from ``initial_guess``.

    Branch choice, where several modes or minima exist:

    * with a guess, the candidate nearest to it in
      ``|dt|^2 + (0.5 m * wrap(dphi))^2``; for more than three cables only among
      minima whose cost is within ``CHI2_MARGIN`` (1.0) of the least cost;
    * without a guess (or a NaN guess row): for three cables the mode inside
      ``geometry.workspace`` (when set) of smallest ``|phi|``, i.e. the platform
      closest to its reference orientation, which excludes the flipped and
      crossed-cable modes of a working robot; for more cables the least cost.

    Parameters
    ----------
    geometry : Geometry
        The robot, n cables.
    lengths : array_like, shape (n,) or (N, n) [m]
        Measured lengths, NaN = missing; rows may differ in what is missing.
    length_stddev : ndarray, shape (n,) [m]
        Standard deviation per cable, > 0 (validated by the caller).
    initial_guess : array_like, shape (3,) or (N, 3) [m, m, rad], optional
        Pose used to choose the branch; NaN rows count as no guess.
    exact_three : bool or array_like of bool, shape (N,)
        Rows with exactly three lengths and no exact assembly mode (noise took
        the platform beyond a fold): False (default) gives their least-squares
        pose, True gives ``ok = False`` without searching.  That pose has a
        singular Jacobian (``J^T W f = 0`` with ``f != 0`` and J square), so a
        caller that needs an observable pose (the fusion) skips the search.

    Returns
    -------
    pose : ndarray, shape (N, 3) or (3,) [m, m, rad], base frame
        Estimate, phi in (-pi, pi]; NaN where not ``ok``.
    ok : ndarray, shape (N,), bool, or bool
        False where fewer than three lengths are present or no solution exists
        (inconsistent lengths).

    Raises
    ------
    ValueError
        On bad shapes or negative / infinite lengths.

    """
    n = geometry.n
    a = _as_lengths(lengths, n)
    single = a.ndim == 1
    rho = np.ascontiguousarray(a.reshape(-1, n))
    N = rho.shape[0]
    if not rho.flags.writeable:        # one compiled signature: writable arrays
        rho = rho.copy()
    sigma = np.array(np.broadcast_to(np.asarray(length_stddev, dtype=float), (n,)))
    guess = np.empty((N, 3))
    if initial_guess is None:
        guess.fill(np.nan)
        has_guess = np.zeros(N, dtype=bool)
    else:
        g = np.asarray(initial_guess, dtype=float)
        if g.shape not in ((3,), (N, 3)):
            raise ValueError(f'initial_guess: expected shape (3,) or ({N}, 3), got {g.shape}')
        guess[:] = g
        has_guess = np.isfinite(guess).all(axis=1)
    if isinstance(exact_three, (bool, np.bool_)):
        exact = np.full(N, bool(exact_three))
    else:
        exact = np.ascontiguousarray(np.broadcast_to(np.asarray(exact_three, dtype=bool), (N,)))
    pose = np.empty((N, 3))
    ok = np.empty(N, dtype=bool)
    run = _kernel.solve_lengths_batch if N >= _PARALLEL_ROWS else _kernel.solve_lengths_rows
    run(geometry.anchors, geometry.attachments, rho, ~np.isnan(rho), sigma, guess, has_guess,
        exact, _workspace(geometry), pose, ok)       # (rho is read where present only)
    if single:
        return pose[0], bool(ok[0])
    return pose, ok


def warmup(geometry):
    """
    Compile (first run) or load (cached) the lengths kernels with the types used here.

    Runs :func:`assembly_modes` and :func:`solve_lengths` (with and without a
    guess, one row and a ``prange`` batch) on ``geometry``'s reference pose,
    so that no later call compiles.
    """
    x = np.zeros(3)
    if geometry.workspace is not None:
        x[:2] = np.mean(np.asarray(geometry.workspace, dtype=float), axis=1)
    rho = geometry.inverse_kinematics(x)[0]
    for rows in (rho, np.tile(rho, (_PARALLEL_ROWS, 1))):
        assembly_modes(geometry, rows)
        solve_lengths(geometry, rows, length_stddev=geometry.length_stddev)
        solve_lengths(geometry, rows, length_stddev=geometry.length_stddev, initial_guess=x)
