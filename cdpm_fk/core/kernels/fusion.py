r"""
The ``'fusion'`` estimator, compiled: maximum likelihood with integrity, one row.

For each measurement set (docs/math.md):

1. **Global start**: the exact global minimiser of the propagation-of-variance
   weighted loop closure (:mod:`.loop_closure`); the ``u`` row of a cable is
   weighted ``1/s_rho^2`` (needs rho and theta), its ``u_perp`` row
   ``1/(rho s_theta)^2`` (theta only; an angle-only cable's rho comes from the
   guess, else the anchors' spread, then from a first pass).  Where the loop
   closure barely prefers its minimum over the mirror orientation (by less
   than ``mirror_margin`` cost units), or has two equal minima, both are refined.
2. **Newton** on the raw residuals (:func:`.newton.refine`).
3. **More starts** where one is not enough: the guess where one kind of
   measurement only is present (twin poses); the guess and a global search
   where the loop closure is undetermined or its fit singular (lengths only:
   the assembly modes of every cable triple, :func:`.lengths.solve_lengths_row`;
   else an orientation scan, :func:`phi_scan`), except that when tracking
   with lengths only a fit from the guess passing the chi-square test is kept
   (its twin is in the phi profile's covariance); the scan also where the fit
   fails the chi-square test (a wrong basin is no fault) and where lengths the
   loop closure cannot use (no angle) outweigh fewer than three cables with
   both.  Of two fits the better one wins; when tracking (``guess_margin`` > 0, as the nodes call
   it) the one nearer the guess unless the other fits better by
   ``guess_margin`` (continuity: twin poses of one sensor kind); between equal
   ones (within ``TIE``: exactly determined) the guess, else
   the mode with every ray pointing from its anchor and the smaller ``|phi|``;
   two fits within ``same_minimum`` (``d^T A d``) are one minimum.  A runner-up
   minimum within ``ambiguity`` in chi-square, the better one included where
   the guess kept the other, is covered by the covariance (:func:`_cover_runner`).
4. **Integrity**: a chi-square test at the false-alarm rate; on failure every
   used, redundant measurement is excluded in turn and the problem solved from
   scratch (steps 1-3).  The best exclusion is kept where it passes and no
   rival (another passing exclusion giving another pose, within
   ``explain_margin`` of the best) explains the data too; otherwise the row is
   inconsistent and its covariance is scaled by chi2/dof and grows by the
   spread of the candidate explanations.

Every row is independent: the batch driver runs blocks of rows in parallel
(``prange``), and a single solve is the same code on one row.

The robot model (docs/pulleys.md): ``anchors`` is the geometry's cable table
``(n, 5)``, ``(x, y, radius, side, entry)``; the likelihood (:mod:`.newton`),
the loop-closure start (:mod:`.loop_closure`: the exit points the measured
angles fix), the exclusion's Jacobian rows and the lengths-only profile use
the pulley model, the global searches' starts (three-length assembly modes,
the orientation scan's length circles) the pulley centres (a start, refined
on the model).  The drivers map the reported lengths to geometric ones,
``(length - length_offset) / length_scale``, and their standard deviations to
``length_stddev / length_scale``.
"""

import math

from numba import njit, prange
import numpy as np

from .cable_model import exit_point, free_segment
from .lane import output_key
from .linalg import copy_into, inverse3, mahalanobis2, quad3, TWO_PI, wrap
from .lengths import solve_lengths_row
from .profile import profile_growth_row
from .loop_closure import minimise_on_circle, pose_from_v, reduce_weighted
from .newton import (chi2_cs, F_A, F_CHI2, F_CONV, F_JOINED, F_L, F_M, F_PD, F_X, FIT_SIZE,
                     refine)

# parameter vector (one float64 array: a stable kernel signature)
(P_MAX_ITER, P_REL_TOL, P_NEWTON_TOL, P_ABS_TOL, P_CONTRACTION, P_WELL_POSED,
 P_MIRROR_MARGIN, P_GUESS_MARGIN, P_SAME_MINIMUM, P_JOIN, P_SAME_POSE, P_EXPLAIN_MARGIN,
 P_FAULT_EXCLUSION, P_AMBIGUITY) = range(14)
N_PARAMS = 14

# status codes (cdpm_fk.core.estimators.STATUSES in this order)
OK, EXCLUDED, INCONSISTENT, UNOBSERVABLE, UNCONVERGED = 0, 1, 2, 3, 4

BLOCK = 64                       # rows per parallel work item (scratch allocated per block)
SCAN_STEPS = 72                  # orientations of the global scan (every 5 deg)
SCAN_STARTS = 4                  # ... and its best local minima refined
COVER_SIGMA = 3.0                # a runner-up minimum is covered within 3 sigma
TIE = 1e-6                       # fits this close in chi2 (relative to 1 + chi2) are equal
# the scan's orientations and their cosines and sines (libm's, as math.cos in a kernel gives)
_SCAN_PHI = np.array([-math.pi + TWO_PI * k / SCAN_STEPS for k in range(SCAN_STEPS)])
_SCAN_COS = np.array([math.cos(p) for p in _SCAN_PHI])
_SCAN_SIN = np.array([math.sin(p) for p in _SCAN_PHI])


@njit(cache=True, error_model='numpy', _nrt=False)
def _guess_distance(fit, guess):
    """Distance used to pick between fits near a guess: 0.5 m per rad."""
    dphi = wrap(fit[F_X + 2] - guess[2])
    return (fit[F_X] - guess[0]) ** 2 + (fit[F_X + 1] - guess[1]) ** 2 + (0.5 * dphi) ** 2


@njit(cache=True, error_model='numpy', _nrt=False)
def _behind(anchors, attachments, fit, cos_t, sin_t, ma):
    """Measured angles whose ray points away from the platform point (Eq. 4a)."""
    c, s = math.cos(fit[F_X + 2]), math.sin(fit[F_X + 2])
    k = 0
    for i in range(anchors.shape[0]):
        if ma[i]:
            bx, by, _ = exit_point(anchors[i, 0], anchors[i, 1], anchors[i, 2], anchors[i, 3],
                                   anchors[i, 4], cos_t[i], sin_t[i])
            dx = fit[F_X] + c * attachments[i, 0] - s * attachments[i, 1] - bx
            dy = fit[F_X + 1] + s * attachments[i, 0] + c * attachments[i, 1] - by
            if cos_t[i] * dx + sin_t[i] * dy <= 0.0:
                k += 1
    return k


@njit(cache=True, error_model='numpy', _nrt=False)
def _same(fit, alt, limit):
    """Whether ``alt``'s pose is within ``limit`` (``d^T A d``, A of ``fit``) of ``fit``'s."""
    return mahalanobis2(fit[F_L], fit[F_L + 1], fit[F_L + 2], fit[F_L + 3], fit[F_L + 4],
                        fit[F_L + 5], alt[F_X] - fit[F_X], alt[F_X + 1] - fit[F_X + 1],
                        wrap(alt[F_X + 2] - fit[F_X + 2])) <= limit


@njit(cache=True, error_model='numpy', _nrt=False)
def _refine(anchors, attachments, x, y, phi, L, cos_t, sin_t, wl, wa, out, P, target):
    refine(anchors, attachments, x, y, phi, L, cos_t, sin_t, wl, wa, out, int(P[P_MAX_ITER]),
           P[P_REL_TOL], P[P_NEWTON_TOL], P[P_ABS_TOL], P[P_CONTRACTION], P[P_WELL_POSED],
           target, P[P_JOIN])


@njit(cache=True, error_model='numpy', _nrt=False)
def _keep_runner(runner, cand):
    """Remember ``cand`` as the runner-up minimum where it fits better than the last one."""
    if not runner[F_PD] > 0.0 or cand[F_CHI2] < runner[F_CHI2]:
        copy_into(runner, cand)


@njit(cache=True, error_model='numpy', _nrt=False)
def _consider(anchors, attachments, fit, alt, runner, guess, has_guess, tie_rule, cos_t,
              sin_t, ma, P):
    """Keep ``alt`` in ``fit`` where it is the better of the two fits (step 3)."""
    if not alt[F_PD] > 0.0 or alt[F_JOINED] > 0.0:
        return
    if fit[F_PD] > 0.0 and _same(fit, alt, P[P_SAME_MINIMUM]):
        return                                   # the same minimum twice: keep the first
    if fit[F_PD] > 0.0 and fit[F_CONV] > 0.0 and not alt[F_CONV] > 0.0:
        return                                   # a converged fit beats any other
    c_fit, c_alt = fit[F_CHI2], alt[F_CHI2]
    if not (fit[F_PD] > 0.0 and fit[F_CONV] > 0.0):
        better = True
    elif has_guess and P[P_GUESS_MARGIN] > 0.0:
        # tracking: the fit nearer the guess (the previous pose) wins unless the other
        # fits better by guess_margin (the loser, within ambiguity, is covered anyway)
        nearer = _guess_distance(alt, guess) < _guess_distance(fit, guess)
        better = c_alt < c_fit + (P[P_GUESS_MARGIN] if nearer else -P[P_GUESS_MARGIN])
    else:                                        # the better fit
        better = c_alt < c_fit - TIE * (1.0 + c_fit)
    if (tie_rule and not better and fit[F_PD] > 0.0
            and abs(c_alt - c_fit) <= TIE * (1.0 + c_fit)):
        # equal fits (exactly determined): the guess, else every ray pointing from its
        # anchor, then the smaller |phi|
        if has_guess:
            better = _guess_distance(alt, guess) < _guess_distance(fit, guess)
        else:
            sf = 10.0 * _behind(anchors, attachments, fit, cos_t, sin_t, ma) + abs(fit[F_X + 2])
            sa = 10.0 * _behind(anchors, attachments, alt, cos_t, sin_t, ma) + abs(alt[F_X + 2])
            better = sa < sf
    if better:
        if fit[F_PD] > 0.0:
            _keep_runner(runner, fit)
        copy_into(fit, alt)
    else:
        _keep_runner(runner, alt)


@njit(cache=True, error_model='numpy', _nrt=True)
def phi_scan(anchors, attachments, L, cos_t, sin_t, ml, ma, wl, wa, rho_w, cands):
    r"""
    Global search over the orientation for any subset of measurements: starts into ``cands``.

    At each of ``SCAN_STEPS`` orientations phi around the circle the platform
    position ``t`` enters every measurement through ``t - c_i`` with ``c_i =
    b_i - Q(phi) p'_i``: an angle puts ``t`` on a line (``u_perp^T (t - c_i) =
    0``), a length and an angle of one cable fix ``u^T (t - c_i) = rho_i``,
    and lengths put it on circles, linear in ``t`` once the mean of their
    squared equations is subtracted (``2 (c_i - mean c)^T t = ...``).  The
    weighted least-squares ``t`` of those rows gives a point of the profile
    ``chi2(t(phi), phi)`` (the true chi-square); its local minima around the
    circle, best first, are the starts (at most ``cands.shape[0]``).  Returns
    how many.  Over a pulley an angle's rows use the exit point and free length
    it fixes; a length's circle the pulley centre (a start only).
    """
    n = anchors.shape[0]
    K = cands.shape[0]
    prof = np.empty(SCAN_STEPS)
    tx = np.empty(SCAN_STEPS)
    ty = np.empty(SCAN_STEPS)
    # per cable, what does not depend on phi: the exit point and arc an angle fixes,
    # the rows' weights; per orientation c_i (twice read)
    pre = np.empty((8, n))
    exits, w_perp, w_along, w_circle, ccx, ccy = pre[0:3], pre[3], pre[4], pre[5], pre[6], pre[7]
    n_len = 0
    for i in range(n):
        n_len += ml[i]
        if ma[i]:
            exits[0, i], exits[1, i], exits[2, i] = exit_point(
                anchors[i, 0], anchors[i, 1], anchors[i, 2], anchors[i, 3], anchors[i, 4],
                cos_t[i], sin_t[i])
            w = wa[i] / max(rho_w[i], 1e-3)
            w_perp[i] = w * w
            w_along[i] = wl[i] * wl[i]
        if ml[i]:
            w = wl[i] / (2.0 * max(L[i], 1e-3))
            w_circle[i] = w * w
    for k in range(SCAN_STEPS):
        c, s = _SCAN_COS[k], _SCAN_SIN[k]
        cx_m = cy_m = e_m = 0.0
        for i in range(n):
            cx = ccx[i] = anchors[i, 0] - (c * attachments[i, 0] - s * attachments[i, 1])
            cy = ccy[i] = anchors[i, 1] - (s * attachments[i, 0] + c * attachments[i, 1])
            if ml[i] and n_len >= 2:
                cx_m += cx
                cy_m += cy
                e_m += cx * cx + cy * cy - L[i] * L[i]
        if n_len >= 2:
            cx_m, cy_m, e_m = cx_m / n_len, cy_m / n_len, e_m / n_len
        a00 = a01 = a11 = r0 = r1 = 0.0
        for i in range(n):
            cx, cy = ccx[i], ccy[i]
            if ma[i]:                               # u_perp^T (t - c_i) = 0
                ex, ey = cx + (exits[0, i] - anchors[i, 0]), cy + (exits[1, i] - anchors[i, 1])
                w = w_perp[i]
                ax, ay = -sin_t[i], cos_t[i]
                rhs = ax * ex + ay * ey
                a00 += w * ax * ax
                a01 += w * ax * ay
                a11 += w * ay * ay
                r0 += w * ax * rhs
                r1 += w * ay * rhs
                if ml[i]:                           # u^T (t - c_i) = rho_i
                    w = w_along[i]
                    ax, ay = cos_t[i], sin_t[i]
                    rhs = ax * ex + ay * ey + L[i] - exits[2, i]
                    a00 += w * ax * ax
                    a01 += w * ax * ay
                    a11 += w * ay * ay
                    r0 += w * ax * rhs
                    r1 += w * ay * rhs
            if ml[i] and n_len >= 2:                # circles, differenced
                w = w_circle[i]
                ax, ay = 2.0 * (cx - cx_m), 2.0 * (cy - cy_m)
                rhs = (cx * cx + cy * cy - L[i] * L[i]) - e_m
                a00 += w * ax * ax
                a01 += w * ax * ay
                a11 += w * ay * ay
                r0 += w * ax * rhs
                r1 += w * ay * rhs
        det = a00 * a11 - a01 * a01
        if not det > 1e-12 * (a00 + a11) ** 2:
            prof[k] = math.inf
            continue
        tx[k] = (a11 * r0 - a01 * r1) / det
        ty[k] = (a00 * r1 - a01 * r0) / det
        prof[k] = chi2_cs(anchors, attachments, tx[k], ty[k], c, s, L, cos_t, sin_t, wl, wa)
        if not math.isfinite(prof[k]):
            prof[k] = math.inf
    m = 0
    for k in range(SCAN_STEPS):                     # local minima around the circle
        p = prof[k]
        if p == math.inf or p > prof[k - 1] or p > prof[(k + 1) % SCAN_STEPS]:
            continue
        if m < K:                                   # insertion into the best K
            j = m
            m += 1
        elif p < cands[K - 1, 3]:
            j = K - 1
        else:
            continue
        while j > 0 and cands[j - 1, 3] > p:
            cands[j, :] = cands[j - 1, :]
            j -= 1
        cands[j, 0], cands[j, 1] = tx[k], ty[k]
        cands[j, 2], cands[j, 3] = _SCAN_PHI[k], p
    return m


@njit(cache=True, error_model='numpy', _nrt=False)
def solve(anchors, attachments, L, cos_t, sin_t, ml, ma, sl, st, guess, has_guess, P,
          thr, fit, alt, target, runner, work, scan, workspace, rescan):
    """
    Run steps 1-3 for one row: the best fit into ``fit`` (``F_PD`` 0: none).

    ``L``, ``cos_t``, ``sin_t`` (n,) the measurements (read where ``ml``/``ma``);
    ``sl``, ``st`` (n,) standard deviations; ``thr`` the chi-square
    thresholds by dof at the false-alarm rate;
    ``runner`` receives the runner-up minimum (``F_PD`` 0: none); ``alt``,
    ``target`` fit-sized, ``work`` (6, n) and ``scan`` (SCAN_STARTS, 4) scratch;
    ``workspace`` (4,) ``(xmin, xmax, ymin, ymax)`` ranks three-length modes
    without a guess (NaN: none).  ``rescan``: scan where the fit fails the test
    (not in the re-solves of fault exclusion: with the fault still in, every
    other candidate fails anyway).
    """
    n = anchors.shape[0]
    wl, wa, a_along, a_perp, rho_w = work[0], work[1], work[2], work[3], work[4]
    pose = work[5, :3]                           # (n >= 3)
    angle_only = False
    n_len = n_ang = n_both = 0
    for i in range(n):
        wl[i] = 1.0 / sl[i] if ml[i] else 0.0
        wa[i] = 1.0 / st[i] if ma[i] else 0.0
        a_along[i] = wl[i] * wl[i] if (ml[i] and ma[i]) else 0.0
        n_len += ml[i]
        n_ang += ma[i]
        n_both += ml[i] and ma[i]
        angle_only = angle_only or (ma[i] and not ml[i])
        rho_w[i] = L[i]
    target[F_PD] = 0.0
    fit[:] = 0.0
    runner[:] = 0.0
    if n_len + n_ang < 3:
        return
    # -- 1. global start ---------------------------------------------------------
    if angle_only:
        if has_guess:
            c, s = math.cos(guess[2]), math.sin(guess[2])
        mx = my = 0.0
        for i in range(n):
            mx += anchors[i, 0] / n
            my += anchors[i, 1] / n
        for i in range(n):
            if ma[i] and not ml[i]:
                if has_guess:
                    dx = guess[0] + c * attachments[i, 0] - s * attachments[i, 1] - anchors[i, 0]
                    dy = guess[1] + s * attachments[i, 0] + c * attachments[i, 1] - anchors[i, 1]
                else:
                    dx, dy = anchors[i, 0] - mx, anchors[i, 1] - my
                r = math.sqrt(dx * dx + dy * dy)
                rho_w[i] = r if math.isfinite(r) else 1.0
    ok = False
    second = False
    x0 = y0 = p0 = x1 = y1 = p1 = 0.0
    for rep in range(2 if angle_only else 1):
        for i in range(n):
            a_perp[i] = (wa[i] / max(rho_w[i], 1e-3)) ** 2 if ma[i] else 0.0
        red = reduce_weighted(anchors, attachments, L, cos_t, sin_t, a_along, a_perp)
        ok = red[0] and red[1] >= 3
        if ok:
            va0, va1, vb0, vb1, two, margin = minimise_on_circle(red[2], red[3], red[4],
                                                                 red[5], red[6])
            x0, y0, p0 = pose_from_v(red[8], red[9], red[10], red[11], red[12], red[13],
                                     red[14], red[15], red[16], va0, va1)
            x1, y1, p1 = pose_from_v(red[8], red[9], red[10], red[11], red[12], red[13],
                                     red[14], red[15], red[16], vb0, vb1)
            second = two or margin < P[P_MIRROR_MARGIN] or red[1] == 3
            if rep == 0 and angle_only:          # an angle-only cable's range, from pass 1
                c, s = math.cos(p0), math.sin(p0)
                for i in range(n):
                    if ma[i] and not ml[i]:
                        dx = x0 + c * attachments[i, 0] - s * attachments[i, 1] - anchors[i, 0]
                        dy = y0 + s * attachments[i, 0] + c * attachments[i, 1] - anchors[i, 1]
                        r = math.sqrt(dx * dx + dy * dy)
                        if math.isfinite(r):
                            rho_w[i] = r
    # -- 2. Newton from the global start -----------------------------------------
    if ok:
        _refine(anchors, attachments, x0, y0, p0, L, cos_t, sin_t, wl, wa, fit, P, target)
    # -- 3. more starts ----------------------------------------------------------
    if ok and second:                            # the mirror, or the other exact solution
        copy_into(target, fit)
        _refine(anchors, attachments, x1, y1, p1, L, cos_t, sin_t, wl, wa, alt, P, target)
        _consider(anchors, attachments, fit, alt, runner, guess, has_guess, True, cos_t, sin_t,
                  ma, P)
    if has_guess and ok and fit[F_PD] > 0.0 and (n_len == 0 or n_ang == 0):
        copy_into(target, fit)                   # one kind only: a twin of the guess's pose
        _refine(anchors, attachments, guess[0], guess[1], guess[2], L, cos_t, sin_t, wl, wa,
                alt, P, target)
        _consider(anchors, attachments, fit, alt, runner, guess, has_guess, False, cos_t,
                  sin_t, ma, P)
    dof = n_len + n_ang - 3
    search = False
    if not (ok and fit[F_PD] > 0.0 and fit[F_CONV] > 0.0):
        search = True                            # undetermined loop closure: the guess
        if has_guess:                            # and the global search are the starts
            copy_into(target, fit)
            _refine(anchors, attachments, guess[0], guess[1], guess[2], L, cos_t, sin_t, wl,
                    wa, alt, P, target)
            _consider(anchors, attachments, fit, alt, runner, guess, has_guess, True, cos_t,
                      sin_t, ma, P)
            # lengths only, tracking: a fit from the guess (the previous pose) that passes
            # the test is kept; its twin, if any, is in the phi profile's covariance
            if P[P_GUESS_MARGIN] > 0.0 and n_ang == 0 and fit[F_PD] > 0.0 and \
                    fit[F_CONV] > 0.0 and (dof < 1 or fit[F_CHI2] <= thr[dof]):
                search = False
    elif rescan and dof >= 1 and fit[F_CHI2] > thr[dof]:
        search = True                            # failed: maybe a wrong basin, not a fault
    elif n_len > n_both and n_both < 3:
        search = True                            # lengths the loop closure cannot use
    if search:
        found = False
        if n_ang == 0 and n_len >= 3:            # lengths only: every triple's assembly modes
            if solve_lengths_row(anchors, attachments, L, ml, sl, guess, has_guess, True,
                                 workspace, pose):
                found = True
                copy_into(target, fit)
                _refine(anchors, attachments, pose[0], pose[1], pose[2], L, cos_t, sin_t, wl,
                        wa, alt, P, target)
                _consider(anchors, attachments, fit, alt, runner, guess, has_guess, False,
                          cos_t, sin_t, ma, P)
        if not found:                            # any subset: the orientation scan
            for k in range(phi_scan(anchors, attachments, L, cos_t, sin_t, ml, ma, wl, wa,
                                    rho_w, scan)):
                copy_into(target, fit)
                _refine(anchors, attachments, scan[k, 0], scan[k, 1], scan[k, 2], L, cos_t,
                        sin_t, wl, wa, alt, P, target)
                _consider(anchors, attachments, fit, alt, runner, guess, has_guess, True,
                          cos_t, sin_t, ma, P)
    fit[F_M] = n_len + n_ang


@njit(cache=True, error_model='numpy', _nrt=False)
def _jacobian_row(anchors, attachments, fit, k, n, sl, st):
    """Whitened Jacobian row of measurement k (lengths 0..n-1, angles n..2n-1) at the fit."""
    i = k if k < n else k - n
    c, s = math.cos(fit[F_X + 2]), math.sin(fit[F_X + 2])
    qx = c * attachments[i, 0] - s * attachments[i, 1]
    qy = s * attachments[i, 0] + c * attachments[i, 1]
    dx, dy = fit[F_X] + qx - anchors[i, 0], fit[F_X + 1] + qy - anchors[i, 1]
    ux, uy, rho, _, _ = free_segment(anchors[i, 2], anchors[i, 3], anchors[i, 4], dx, dy)
    if k < n:
        w = 1.0 / sl[i]
        return w * ux, w * uy, w * (uy * qx - ux * qy)
    w = 1.0 / (st[i] * rho)
    return -w * uy, w * ux, w * (uy * qy + ux * qx)


@njit(cache=True, error_model='numpy', _nrt=False)
def _base_covariance(anchors, attachments, fit, L, ml, ma, sl, cov, wl, grow):
    """
    Fill ``cov`` with the fit's inverse information, grown along the phi profile.

    Lengths only with a redundant length (four or more): the cost can be far
    from quadratic in phi (four lengths barely fix it) and have a twin
    minimum, so the covariance covers the profile likelihood's valley
    (:func:`.profile.profile_growth_row`).
    """
    c = inverse3(fit[F_L], fit[F_L + 1], fit[F_L + 2], fit[F_L + 3], fit[F_L + 4], fit[F_L + 5])
    _fill_cov(cov, c)
    n_len = 0
    for i in range(anchors.shape[0]):
        if ma[i]:
            return
        n_len += ml[i]
        wl[i] = 1.0 / sl[i] if ml[i] else 0.0
    if n_len < 4:
        return
    profile_growth_row(anchors, attachments, fit[F_X:F_X + 3], cov, L, wl, fit[F_CHI2], grow)
    for a in range(3):
        for b in range(a, 3):
            cov[a, b] = cov[b, a] = cov[a, b] + 0.5 * (grow[a, b] + grow[b, a])


@njit(cache=True, error_model='numpy', _nrt=False)
def fuse_row(anchors, attachments, L, cos_t, sin_t, ml, ma, sl, st, guess, has_guess, P, thr,
             fit, alt, target, runner, work, scan, cands, ml2, ma2, cov, grow, workspace):
    """
    Run steps 1-4 for one row; return ``(status, excluded index or -1)``.

    ``fit`` holds the final fit, ``cov`` (3, 3) its covariance (inflated where
    inconsistent); ``ml``, ``ma`` are updated to the measurements used.
    ``thr`` thresholds at the false-alarm rate by dof; ``cands`` (2n + 1, FIT_SIZE)
    and ``ml2``, ``ma2`` (n,) scratch for the exclusions, ``grow`` (3, 3) scratch.
    """
    n = anchors.shape[0]
    solve(anchors, attachments, L, cos_t, sin_t, ml, ma, sl, st, guess, has_guess, P, thr,
          fit, alt, target, runner, work, scan, workspace, True)
    cov[:] = math.nan
    if not fit[F_PD] > 0.0:
        return UNOBSERVABLE, -1
    if not fit[F_CONV] > 0.0:
        return UNCONVERGED, -1
    _base_covariance(anchors, attachments, fit, L, ml, ma, sl, cov, work[0], grow)
    dof = int(fit[F_M]) - 3
    if P[P_FAULT_EXCLUSION] == 0.0 or dof < 1 or fit[F_CHI2] <= thr[dof]:
        if dof >= 1:
            _cover_runner(fit, runner, cov, P)
        return OK, -1
    chi2 = fit[F_CHI2]
    spread = grow
    spread[:] = 0.0
    if dof >= 2:
        c = inverse3(fit[F_L], fit[F_L + 1], fit[F_L + 2], fit[F_L + 3], fit[F_L + 4],
                     fit[F_L + 5])
        jbest = -1
        for k in range(2 * n):
            cands[k, F_PD] = 0.0
            cands[k, F_CHI2] = math.inf
            used = ml[k] if k < n else ma[k - n]
            if not used:
                continue
            j0, j1, j2 = _jacobian_row(anchors, attachments, fit, k, n, sl, st)
            if not 1.0 - quad3(c[0], c[1], c[2], c[3], c[4], c[5], j0, j1, j2) > 1e-6:
                continue                         # not redundant: cannot be tested
            copy_into(ml2, ml)
            copy_into(ma2, ma)
            if k < n:
                ml2[k] = False
            else:
                ma2[k - n] = False
            solve(anchors, attachments, L, cos_t, sin_t, ml2, ma2, sl, st, guess, has_guess,
                  P, thr, cands[k], alt, target, cands[2 * n], work, scan, workspace, False)
            if not (cands[k, F_PD] > 0.0 and cands[k, F_CONV] > 0.0):
                cands[k, F_CHI2] = math.inf
                continue
            if jbest < 0 or cands[k, F_CHI2] < cands[jbest, F_CHI2]:
                jbest = k
        if jbest >= 0:
            best = cands[jbest]
            thr2 = thr[dof - 1]
            any_pass = False
            rival = False
            for k in range(2 * n):
                if cands[k, F_CHI2] <= thr2:
                    any_pass = True
                    d0 = cands[k, F_X] - best[F_X]
                    d1 = cands[k, F_X + 1] - best[F_X + 1]
                    d2 = wrap(cands[k, F_X + 2] - best[F_X + 2])
                    far = quad3(best[F_A], best[F_A + 1], best[F_A + 2], best[F_A + 3],
                                best[F_A + 4], best[F_A + 5], d0, d1, d2) > P[P_SAME_POSE]
                    if far and cands[k, F_CHI2] <= best[F_CHI2] + P[P_EXPLAIN_MARGIN]:
                        rival = True
            if best[F_CHI2] <= thr2 and not rival:
                copy_into(fit, best)
                if jbest < n:
                    ml[jbest] = False
                else:
                    ma[jbest - n] = False
                _base_covariance(anchors, attachments, fit, L, ml, ma, sl, cov, work[0],
                                 grow)
                return EXCLUDED, jbest
            # no single exclusion explains it: cover the explanations that pass (all
            # of them where none does)
            for k in range(2 * n):
                if cands[k, F_CHI2] <= (thr2 if any_pass else math.inf) and \
                        cands[k, F_CHI2] < math.inf:
                    d = (cands[k, F_X] - fit[F_X], cands[k, F_X + 1] - fit[F_X + 1],
                         wrap(cands[k, F_X + 2] - fit[F_X + 2]))
                    for a in range(3):
                        for b in range(3):
                            spread[a, b] += d[a] * d[b]
    scale = max(chi2 / dof, 1.0)                 # honest when inconsistent
    for a in range(3):
        for b in range(3):
            cov[a, b] = cov[a, b] * scale + spread[a, b]
    for a in range(3):                           # exactly symmetric
        for b in range(a):
            cov[a, b] = cov[b, a] = 0.5 * (cov[a, b] + cov[b, a])
    return INCONSISTENT, -1


@njit(cache=True, error_model='numpy', _nrt=False)
def _cover_runner(fit, runner, cov, P):
    r"""
    Grow ``cov`` to cover a second minimum that explains the data almost as well.

    Where the runner-up fit is a distinct minimum (outside the fit's
    ``same_pose`` ellipsoid) within ``ambiguity`` of the fit's chi-square, the
    data cannot tell the two apart (the guess may even have picked the worse
    one): the covariance grows along the separation ``d``, ``C + kappa d d^T``
    with the least ``kappa`` that puts the runner-up within ``COVER_SIGMA``
    standard deviations, ``d^T (C + kappa d d^T)^{-1} d = q / (1 + kappa q)``
    for ``q = d^T C^{-1} d``.
    """
    if not runner[F_PD] > 0.0 or runner[F_CHI2] > fit[F_CHI2] + P[P_AMBIGUITY]:
        return
    d0 = runner[F_X] - fit[F_X]
    d1 = runner[F_X + 1] - fit[F_X + 1]
    d2 = wrap(runner[F_X + 2] - fit[F_X + 2])
    q = quad3(fit[F_A], fit[F_A + 1], fit[F_A + 2], fit[F_A + 3], fit[F_A + 4], fit[F_A + 5],
              d0, d1, d2)
    if not q > P[P_SAME_POSE]:
        return
    kappa = 1.0 / COVER_SIGMA ** 2 - 1.0 / q
    d = (d0, d1, d2)
    for a in range(3):
        for b in range(a, 3):
            cov[a, b] += kappa * (d[a] * d[b])
            cov[b, a] = cov[a, b]                # exactly symmetric


@njit(cache=True, error_model='numpy', _nrt=False)
def _fill_cov(cov, c):
    cov[0, 0], cov[0, 1], cov[0, 2] = c[0], c[1], c[2]
    cov[1, 0], cov[1, 1], cov[1, 2] = c[1], c[3], c[4]
    cov[2, 0], cov[2, 1], cov[2, 2] = c[2], c[4], c[5]


# output columns of the batch drivers (one float64 row per estimate)
(O_POSE, O_COV, O_STATUS, O_CHI2, O_DOF, O_EXCLUDED, O_CONV, O_N_LENGTHS, O_N_ANGLES,
 O_USED) = 0, 3, 12, 13, 14, 15, 16, 17, 18, 19


def out_columns(n):
    """Return the output columns of an n-cable robot (``O_USED`` + 2n used flags)."""
    return O_USED + 2 * n


def constants(P, thr):
    """Pack the parameters and the threshold table into the one array the drivers take."""
    return np.concatenate([P, thr])


@njit(cache=True, error_model='numpy', _nrt=True)
def _block(lo, hi, G, W, Z, C, out):
    """Rows ``lo`` to ``hi`` (exclusive) of :func:`fuse_batch`, with one scratch set."""
    n = G.shape[0]
    P = C[:N_PARAMS]
    thr = C[N_PARAMS:N_PARAMS + 2 * n + 1]
    # the scratch in two allocations (one float, one bool) carved into views: a single
    # solve allocates anew each call, and seventeen allocations were a third of its cost
    nf = 4 * FIT_SIZE + SCAN_STARTS * 4 + (2 * n + 1) * FIT_SIZE
    buf = np.zeros(nf + 18 * n + 21)
    fits = buf[:4 * FIT_SIZE].reshape((4, FIT_SIZE))
    fit, alt, target, runner = fits[0], fits[1], fits[2], fits[3]
    scan = buf[4 * FIT_SIZE:4 * FIT_SIZE + SCAN_STARTS * 4].reshape((SCAN_STARTS, 4))
    cands = buf[4 * FIT_SIZE + SCAN_STARTS * 4:nf].reshape((2 * n + 1, FIT_SIZE))
    anchors = buf[nf:nf + 5 * n].reshape((n, 5))
    attachments = buf[nf + 5 * n:nf + 7 * n].reshape((n, 2))
    work = buf[nf + 7 * n:nf + 13 * n].reshape((6, n))
    vec = buf[nf + 13 * n:nf + 18 * n].reshape((5, n))
    sl, st, L, cos_t, sin_t = vec[0], vec[1], vec[2], vec[3], vec[4]
    small = buf[nf + 18 * n:nf + 18 * n + 21]
    guess, cov, grow = small[:3], small[3:12].reshape((3, 3)), small[12:21].reshape((3, 3))
    flags = np.zeros(4 * n, dtype=np.bool_)
    ml, ma, ml2, ma2 = flags[:n], flags[n:2 * n], flags[2 * n:3 * n], flags[3 * n:]
    for i in range(n):
        anchors[i, 0], anchors[i, 1] = G[i, 0], G[i, 1]
        anchors[i, 2], anchors[i, 3], anchors[i, 4] = G[i, 6], G[i, 7], G[i, 8]
        attachments[i, 0], attachments[i, 1] = G[i, 2], G[i, 3]
        sl[i] = G[i, 4] / G[i, 10]
        st[i] = G[i, 5]
    for r in range(lo, hi):
        for i in range(n):
            rho, th = (Z[r, i] - G[i, 9]) / G[i, 10], Z[r, n + i]     # geometric length
            ml[i] = math.isfinite(rho) and rho > 0.0       # zero/negative lengths: missing
            ma[i] = math.isfinite(th)
            L[i] = rho if ml[i] else 0.0
            cos_t[i] = sin_t[i] = 0.0
            if ma[i]:                                      # one sincos
                cos_t[i], sin_t[i] = math.cos(th), math.sin(th)
        has_guess = True
        for k in range(3):
            guess[k] = Z[r, 2 * n + k]
            has_guess = has_guess and math.isfinite(guess[k])
        st_, ex = fuse_row(anchors, attachments, L, cos_t, sin_t, ml, ma, sl, st, guess,
                           has_guess, P, thr, fit, alt, target, runner, work, scan,
                           cands, ml2, ma2, cov, grow, W)
        o = out[r]
        valid = st_ != UNOBSERVABLE and st_ != UNCONVERGED
        for k in range(3):
            o[O_POSE + k] = fit[F_X + k] if valid else math.nan
            for j in range(3):
                o[O_COV + 3 * k + j] = cov[k, j] if valid else math.nan
        o[O_STATUS] = st_
        o[O_CHI2] = fit[F_CHI2] if valid else math.nan
        o[O_DOF] = fit[F_M] - 3.0 if valid else 0.0
        o[O_EXCLUDED] = ex
        o[O_CONV] = fit[F_CONV]
        n_len = n_ang = 0
        for i in range(n):
            o[O_USED + i] = 1.0 if (valid and ml[i]) else 0.0
            o[O_USED + n + i] = 1.0 if (valid and ma[i]) else 0.0
            n_len += valid and ml[i]
            n_ang += valid and ma[i]
        o[O_N_LENGTHS], o[O_N_ANGLES] = n_len, n_ang


@njit(parallel=True, cache=True, error_model='numpy')
def fuse_batch(G, W, Z, C, out):
    """
    Fuse every row of ``Z``; blocks of rows on every core.

    Parameters
    ----------
    G : ndarray, shape (n, 11)
        Per cable: anchor ``b_i`` [m] (base frame; the pulley centre),
        attachment ``p'_i`` [m] (platform frame), length and angle standard
        deviations [m], [rad] (the length's as reported), pulley radius [m],
        side (+-1) and entry angle [rad], length offset [m] and scale
        (docs/pulleys.md).
    Z : ndarray, shape (N, 2 n + 3)
        Per row: reported lengths [m] (NaN, or a geometric length <= 0:
        missing), cable angles [rad] (NaN:
        missing), the initial guess ``(x, y, phi)`` (NaN: none).
    C : ndarray, shape (N_PARAMS + 2 n + 1,)
        :func:`constants`: the parameters (``P_*``), then the chi-square
        thresholds by dof (0 to 2 n) at the false-alarm rate.
    out : ndarray, shape (N, out_columns(n))
        Pose, covariance (row-major), status code, chi2, dof, excluded
        measurement (lengths first, -1: none), converged flag, the numbers of
        lengths and angles used, used lengths, used angles (``O_*``); NaN
        pose, covariance and chi2 where no pose.

    """
    N = Z.shape[0]
    for b in prange((N + BLOCK - 1) // BLOCK):
        _block(b * BLOCK, min(N, (b + 1) * BLOCK), G, W, Z, C, out)


@njit(cache=True, error_model='numpy')
def fuse_serial(G, W, Z, C, out):
    """:func:`fuse_batch` on one thread (a single solve: no thread pool to wake)."""
    _block(0, Z.shape[0], G, W, Z, C, out)


def pack(C, W, G):
    """One read-only-to-be vector ``[C, W, G]`` for :func:`fuse_one` (numpy, not compiled)."""
    return np.concatenate((C, W, np.ascontiguousarray(G).reshape(-1)))


@njit(cache=True, error_model='numpy')
def fuse_one(K, lengths, angles, guess, o):
    """
    One row of :func:`fuse_serial` with few arguments to unbox (the 1 kHz single call).

    ``K`` is :func:`pack` of the constants, workspace and cable table;
    ``lengths``, ``angles`` (n,) and ``guess`` (3,) the row's measurements and
    guess (NaN: missing, none); ``o`` its output, ``(rows, 3)`` with ``3 rows
    >= out_columns(n)`` (the pose row 0, the covariance rows 1 to 3; the
    columns ``O_*`` of the flat array).  Returns ``(chi2, key)`` as Python
    scalars, ``key`` the :func:`.lane.output_key` of the used and excluded
    measurements, the status and the dof.
    """
    n = lengths.shape[0]
    nc = N_PARAMS + 2 * n + 1
    G = K[nc + 4:nc + 4 + 11 * n].reshape((n, 11))
    Z = np.empty((1, 2 * n + 3))
    for i in range(n):
        Z[0, i], Z[0, n + i] = lengths[i], angles[i]
    Z[0, 2 * n], Z[0, 2 * n + 1], Z[0, 2 * n + 2] = guess[0], guess[1], guess[2]
    out = o.reshape((1, o.size))
    _block(0, 1, G, K[nc:nc + 4], Z, K[:nc], out)
    f = out[0]
    return f[O_CHI2], output_key(f, O_USED, 2 * n, O_EXCLUDED, int(f[O_STATUS]), int(f[O_DOF]))
