"""
Regressions of the confident wrong answers found by an independent solver (issue 13).

Each case is the reported input; all but item 4 failed before the compiled fusion
(a chi2 of the previous iterate reported as ``ok``, a wrong twin or an excluded
healthy angle, a missed optimum 49 cm away, one of two minima with the
covariance of one, a false ``unobservable`` and an ignored guess).  The
optimum each is checked against comes from scipy, started at the truth.
"""

import numpy as np
import pytest
from scipy import stats
from scipy.optimize import least_squares

from cdpm_fk import estimate, Geometry, wrap_angle

NAN = np.nan
CONFIG = __import__('pathlib').Path(__file__).resolve().parent.parent / 'config'
G3 = Geometry.from_yaml(CONFIG / 'default_robot.yaml')
G4 = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')


def _chi2(g, pose, L, T, sl, st):
    rho, th = g.inverse_kinematics(np.asarray(pose, float))
    r = np.concatenate([(L - rho) / sl, wrap_angle(T - th) / st])
    return float(np.sum(r[np.isfinite(r)] ** 2))


def _optimum(g, L, T, sl, st, x0):
    def res(x):
        rho, th = g.inverse_kinematics(x)
        r = np.concatenate([(L - rho) / sl, wrap_angle(T - th) / st])
        return r[np.isfinite(r)]
    return least_squares(res, x0, method='lm', xtol=1e-15, ftol=1e-15).x


def test_item1_reported_chi2_is_the_chi2_at_the_returned_pose():
    g = Geometry(anchors=[[1.1748782464553025, 0.3654260292989855],
                          [1.1748782464553025, 1.2579580573192026],
                          [1.1748782464553025, 1.4725922384392316]],
                 attachments=[[-0.00858072272378355, 0.17719814135509224],
                              [-0.1668630074323892, 0.04703795150248111],
                              [0.00734369571218652, 0.09422909287560541]])
    sl, st = 0.006968495027367974, 0.012678289724440912
    L = np.array([1.3282909940347936, 0.9590981098795742, 0.7701075835801142])
    T = np.array([NAN, NAN, -2.971162094615916])
    est = estimate(g, L, T, length_stddev=sl, angle_stddev=st)
    assert est.status == 'ok'
    assert est.chi2 == pytest.approx(_chi2(g, est.pose, L, T, sl, st), rel=1e-9, abs=1e-12)
    assert est.chi2 == pytest.approx(5.1884, abs=1e-3)          # the optimum scipy reaches
    np.testing.assert_allclose(est.pose, [0.384, 1.261, -0.139], atol=2e-3)


def test_item2_precise_lengths_coarse_angles_the_truth_not_a_twin_or_an_exclusion():
    L = np.array([1.5798974513140571, 1.5924288467345467, 1.6732659117149284,
                  1.6613533433601386])
    T = np.array([0.579180665496974, 2.536428352273597, -2.575929609383733,
                  -0.5632237517944617])
    for exclusion in (False, True):
        est = estimate(G4, L, T, length_stddev=5e-6, angle_stddev=0.0175,
                       fault_exclusion=exclusion)
        assert est.status == 'ok' and not est.excluded_angles.any()
        np.testing.assert_allclose(est.pose, [1.5, 1.0, 0.2], atol=1e-4)
        assert est.chi2 < 10.0


def test_item3_lengths_with_one_angle_find_the_global_optimum():
    g = Geometry(anchors=[[0.3646263077153076, 0.0], [0.0, 1.9989912479625165],
                          [0.2362209244653588, 3.170952212920672],
                          [4.798875755411908, 3.1264991431547067]],
                 attachments=[[-0.4396890770345132, -0.45247715443909725],
                              [0.2272690970655713, 0.1641126686127815],
                              [0.4465736438257808, -0.3115658577796856],
                              [0.01627496626728331, -0.6203260685369514]])
    sl, st = 0.0029198656803272878, 0.027055330887375623
    L = np.array([1.2168411598158915, NAN, 2.6154197865932995, 3.8186445254024246])
    T = np.array([NAN, NAN, NAN, -2.4051344096138387])
    est = estimate(g, L, T, length_stddev=sl, angle_stddev=st)
    opt = _optimum(g, L, T, sl, st, [1.3873, 0.9274, 1.0156])
    assert est.status == 'ok'
    np.testing.assert_allclose(est.pose, opt, atol=1e-6)


def test_item4_two_assembly_modes_far_apart_are_covered():
    """
    The 3-cable example scaled 1000x (angles barely constrain): honest NEES.

    (At this pose and seed the estimator before the kernel passed too: this one
    guards the covering of a second minimum; the harness has the failing mix.)
    """
    scale = 1000.0
    g = Geometry(anchors=G3.anchors * scale, attachments=G3.attachments * scale,
                 length_stddev=0.015, angle_stddev=0.02)
    pose = np.array([1.0 * scale, 0.8 * scale, 0.3])
    rng = np.random.default_rng(4)
    rho, th = g.inverse_kinematics(pose)
    L = rho + 0.015 * rng.standard_normal((100, 3))
    T = th + 0.02 * rng.standard_normal((100, 3))
    est = estimate(g, L, T)
    err = est.pose - pose
    err[:, 2] = wrap_angle(err[:, 2])
    nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(est.covariance), err)
    assert np.all(est.valid)
    assert np.mean(nees > stats.chi2.ppf(0.999, 3)) <= 0.02, nees.max()
    assert 2.0 < nees.mean() < 4.5


@pytest.mark.parametrize('g, pose, lengths, angles, guess', [
    (G4, [1.5, 1.0, 0.2], [1, 3], [1], [1.51, 0.99, 0.21]),
    (G3, [1.0, 0.8, 0.3], [0, 1], [2], [1.01, 0.79, 0.31])])
def test_item5_exactly_determined_mixed_subset_observable_and_the_guess_decides(
        g, pose, lengths, angles, guess):
    rho, th = g.inverse_kinematics(np.array(pose))
    L, T = np.full(g.n, NAN), np.full(g.n, NAN)
    L[lengths], T[angles] = rho[lengths], th[angles]
    assert estimate(g, L, T).valid                                 # no false unobservable
    est = estimate(g, L, T, initial_guess=guess)                   # the solution near it
    assert est.status == 'ok'
    np.testing.assert_allclose(est.pose, pose, atol=1e-8)
