"""Monte Carlo (seeded, small): 3 cm pulleys with the point-anchor model vs the pulley model."""

import dataclasses
from pathlib import Path

import numpy as np

from cdpm_fk import cramer_rao_bound, estimate, Geometry, wrap_angle

CONFIG = Path(__file__).resolve().parent.parent / 'config'
GP = Geometry.from_yaml(CONFIG / 'four_cable_pulleys.yaml')
POSES, DRAWS = 25, 240


def _run(model, rng_seed=5):
    rng = np.random.default_rng(rng_seed)
    (x0, x1), (y0, y1) = GP.workspace
    P = np.column_stack([rng.uniform(x0, x1, POSES), rng.uniform(y0, y1, POSES),
                         rng.uniform(-0.5, 0.5, POSES)])
    truth = np.repeat(P, DRAWS, axis=0)
    L, T = GP.inverse_kinematics(truth)
    L = L + rng.standard_normal(L.shape) * GP.length_stddev
    T = wrap_angle(T + rng.standard_normal(T.shape) * GP.angle_stddev)
    est = estimate(model, L, T, fault_exclusion=False)
    e = est.pose - truth
    e[:, 2] = wrap_angle(e[:, 2])
    nees = np.einsum('ki,kij,kj->k', e, np.linalg.inv(est.covariance), e)
    B = cramer_rao_bound(GP, P)
    bias = e.reshape(POSES, DRAWS, 3).mean(axis=1)
    return e, nees, B, bias


def test_pulley_model_attains_the_bound_and_the_point_model_is_biased():
    e, nees, B, bias = _run(GP)
    n = len(e)                                               # 6000 estimates
    ratio_pos = np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)
                        / np.mean(B[:, 0, 0] + B[:, 1, 1]))
    ratio_phi = np.sqrt(np.mean(e[:, 2] ** 2) / np.mean(B[:, 2, 2]))
    # RMS over the bound: sd of the ratio ~1 %, so 3 % is a 3-sigma band
    assert abs(ratio_pos - 1.0) < 0.03 and abs(ratio_phi - 1.0) < 0.03
    # NEES: chi2_3 has sd sqrt(6); the mean of 6000 has sd 0.032 -> 3 +- 0.15 (~5 sigma)
    assert abs(nees.mean() - 3.0) < 0.15
    assert abs(np.mean(nees <= 7.8147) - 0.95) < 0.015       # coverage, sd 0.3 %
    # no bias: each pose's mean error is within 4.5 standard errors of zero
    sem = np.sqrt(np.stack([B[:, 0, 0], B[:, 1, 1], B[:, 2, 2]], axis=1) / DRAWS)
    assert np.max(np.abs(bias) / sem) < 4.5
    # the same readings through the point-anchor model (today's): biased, NEES far above 3
    ep, nees_p, _, bias_p = _run(dataclasses.replace(GP, pulley_radius=0.0))
    assert nees_p.mean() > 10 * 3.0
    assert np.median(np.max(np.abs(bias_p) / sem, axis=1)) > 5.0
    assert np.sqrt(np.mean(ep[:, 0] ** 2 + ep[:, 1] ** 2)) > 2 * np.sqrt(
        np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))
    assert n == POSES * DRAWS
