r"""
Integrity of an estimate: residual chi-square test and single-fault exclusion.

With whitened residuals ``r`` (m,) and whitened Jacobian ``J`` (m, 3) at a
maximum-likelihood estimate, ``chi2 = r^T r`` follows a chi-square law with
``m - 3`` degrees of freedom when the noise model holds.  A failed test with
redundancy left is explained, when possible, by one gross fault: the
measurement with the largest normalised residual (Baarda's w-test)

.. math::
    w_j = r_j / \sqrt{S_{jj}}, \qquad S = I - J (J^T J)^{-1} J^T,

is excluded and the estimate recomputed; if the chi-square test then passes the
exclusion is kept.  No rclpy and no scipy here.
"""

from functools import lru_cache
import math

import numpy as np

__all__ = ['chi2_cdf', 'chi2_ppf', 'chi2_threshold', 'normalised_residuals']


def _lower_gamma_regularised(a, x):
    """Regularised lower incomplete gamma P(a, x) (series / continued fraction)."""
    if x <= 0.0:
        return 0.0
    lg = math.lgamma(a)
    if x < a + 1.0:                          # series
        term = total = 1.0 / a
        ap = a
        for _ in range(10000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-16:
                break
        return total * math.exp(-x + a * math.log(x) - lg)
    b = x + 1.0 - a                          # Lentz continued fraction for Q(a, x)
    c = 1.0 / 1e-300
    d = 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = 1e-300 if abs(d) < 1e-300 else d
        c = b + an / c
        c = 1e-300 if abs(c) < 1e-300 else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return 1.0 - math.exp(-x + a * math.log(x) - lg) * h


def chi2_cdf(x, dof):
    """Cumulative distribution of the chi-square law with ``dof`` degrees of freedom."""
    return _lower_gamma_regularised(0.5 * dof, 0.5 * float(x))


@lru_cache(maxsize=256)
def chi2_ppf(p, dof):
    """Quantile of the chi-square law (bisection on :func:`chi2_cdf`), cached."""
    if not 0.0 < p < 1.0 or dof < 1:
        raise ValueError(f'chi2_ppf needs 0 < p < 1 and dof >= 1, got p={p}, dof={dof}')
    lo, hi = 0.0, max(1.0, float(dof))
    while chi2_cdf(hi, dof) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, dof) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


@lru_cache(maxsize=64)
def _threshold_table(false_alarm_rate, max_dof):
    table = np.full(max_dof + 1, np.inf)
    for k in range(1, max_dof + 1):
        table[k] = chi2_ppf(1.0 - false_alarm_rate, k)
    table.setflags(write=False)
    return table


def chi2_threshold(dof, false_alarm_rate):
    """Per-row chi-square thresholds for integer ``dof`` (N,); inf where dof < 1."""
    dof = np.asarray(dof, dtype=int)
    top = int(dof.max(initial=0))
    table = _threshold_table(float(false_alarm_rate), max(top, 16))
    return table[np.clip(dof, 0, None)]


def normalised_residuals(r, J, A_inv):
    """
    Baarda's normalised residuals ``w_j = r_j / sqrt(S_jj)``.

    Parameters
    ----------
    r : ndarray, shape (N, m)
        Whitened residuals (0 for missing or excluded measurements).
    J : ndarray, shape (N, m, 3)
        Whitened Jacobian (zero rows for missing measurements).
    A_inv : ndarray, shape (N, 3, 3)
        ``(J^T J)^-1``.

    Returns
    -------
    w : ndarray, shape (N, m)
        0 where the measurement has no redundancy (``S_jj`` ~ 0) or is unused.

    """
    # S_jj = 1 - J_j A^-1 J_j^T, the redundancy number of measurement j
    Sjj = 1.0 - np.einsum('...mi,...ij,...mj->...m', J, A_inv, J)
    used = np.any(J != 0.0, axis=-1) & (Sjj > 1e-6)
    return np.where(used, r / np.sqrt(np.where(used, Sjj, 1.0)), 0.0)
