"""
The independent randomized harness (``bench/harness.py``, issue 13), reduced size.

The plumbing is tested normally: the harness's own measurement model against
``Geometry``, its multi-start solver finding known truths and agreeing with a
denser search, its classification of made-up estimates, the report and the
command line.  Then 200 seeded problems are run against ``estimate`` and the
issue's targets asserted (``make bench`` runs 3000: docs/harness.md).
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from cdpm_fk import Geometry

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location('harness', ROOT / 'bench' / 'harness.py')
harness = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(harness)

PROBLEMS = 200


# ---------------------------------------------------------------- plumbing
def test_problem_mix_is_reproducible_and_as_described():
    a, b = harness.draw_problem(3, 17), harness.draw_problem(3, 17)
    for k in ('anchors', 'attachments', 'sl', 'st', 'truth', 'L', 'T'):
        np.testing.assert_array_equal(a[k], b[k])
    kinds, ns, scale = {}, set(), []
    for i in range(400):
        p = harness.draw_problem(0, i)
        n = p['anchors'].shape[0]
        ns.add(n)
        kinds[p['kind']] = kinds.get(p['kind'], 0) + 1
        assert np.array_equal(np.isfinite(p['L']), p['has_l'])
        assert np.array_equal(np.isfinite(p['T']), p['has_a'])
        assert p['has_l'].sum() + p['has_a'].sum() >= 3 or p['kind'] != 'full'
        width = np.ptp(p['anchors'][:, 0])
        scale.append(p['st'].max() / harness.NOMINAL_ANGLE_STDDEV)
        assert width > 0 and -np.pi <= p['truth'][2] <= np.pi
    assert ns == set(range(3, 9))
    assert 0.2 < (kinds['missing'] + kinds['mixed']) / 400 < 0.55
    assert kinds['lengths_only'] > 5 and kinds['angles_only'] > 5
    assert max(scale) > 4.0 and min(scale) < 0.4        # 0.2x .. 5x nominal (x 0.7-1.4)


def test_model_matches_geometry():
    for i in range(30):
        p = harness.draw_problem(1, i)
        g = Geometry(anchors=p['anchors'], attachments=p['attachments'])
        x = p['truth'] + [0.01, -0.02, 0.3]
        rho, theta, jr, jt = harness.model(x, p['anchors'], p['attachments'])
        r2, t2 = g.inverse_kinematics(x)
        jr2, jt2 = g.measurement_jacobians(x)
        np.testing.assert_allclose(rho, r2, rtol=1e-13)
        np.testing.assert_allclose(harness.wrap(theta - t2), 0.0, atol=1e-13)
        np.testing.assert_allclose(jr, jr2, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(jt, jt2, rtol=1e-12, atol=1e-12 * np.abs(jt2).max())


def test_independent_solver_finds_known_truths_noise_free():
    for i in range(40):
        p = harness.draw_problem(2, i, noise_free=True, missing=False)
        chi2, x = harness.solve_ml(p, rng=np.random.default_rng(i))
        assert chi2 < 1e-12, (i, chi2)
        d = x - p['truth']
        d[2] = harness.wrap(d[2])
        assert np.all(np.abs(d) < 1e-6 * np.r_[np.ptp(p['anchors'], axis=0), 1.0]), (i, d)


def test_independent_solver_agrees_with_a_denser_search():
    """The default starts (12 phi x 4 positions) find what 24 x 8 starts find."""
    for i in range(15):
        p = harness.draw_problem(4, i)
        c1, x1 = harness.solve_ml(p, rng=np.random.default_rng(i))
        c2, x2 = harness.solve_ml(p, n_phi=24, n_pos=8, rng=np.random.default_rng(100 + i))
        assert c1 <= c2 + 1e-9 * max(c2, 1.0), (i, c1, c2)


def _fake(pose, status='ok', cov=None, chi2=None, valid=True):
    def run_estimate(g, p, variant):
        x = np.asarray(pose, dtype=float)
        c = harness.chi2_at(x, p) if chi2 is None else chi2
        return dict(pose=x, cov=np.eye(3) * 1e-12 if cov is None else cov, valid=valid,
                    status=status, chi2=c, used_l=p['has_l'], used_a=p['has_a'])
    return run_estimate


@pytest.mark.parametrize('kw, expect', [
    (dict(shift=0.0), []),
    (dict(shift=0.05), ['worse_ok_uncovered']),
    (dict(shift=0.05, cov=np.eye(3)), ['worse_covered']),
    (dict(shift=0.05, status='inconsistent'), ['worse_flagged']),
    (dict(shift=0.0, chi2=1e3), ['chi2_mismatch']),
    (dict(shift=0.0, valid=False), ['false_unobservable']),
    (dict(raises=True), ['exception']),
])
def test_classification_of_made_up_estimates(monkeypatch, kw, expect):
    p = harness.draw_problem(5, 0, missing=False)
    opt_chi2, opt = harness.solve_ml(p)
    if kw.get('raises'):
        def boom(g, p, variant):
            raise RuntimeError('made up')
        monkeypatch.setattr(harness, '_run_estimate', boom)
    else:
        pose = opt + [kw['shift'], 0.0, 0.0]
        monkeypatch.setattr(harness, '_run_estimate', _fake(
            pose, kw.get('status', 'ok'), kw.get('cov'), kw.get('chi2'), kw.get('valid', True)))
    res = harness.check_problem(p)
    assert res['regular'] and res['opt_chi2'] == pytest.approx(opt_chi2, rel=1e-9, abs=1e-12)
    for v in harness.VARIANTS:
        assert res['variants'][v]['classes'] == expect


def test_negative_chi2_is_a_mismatch(monkeypatch):
    """A sum of squares below 0 (issue 13 saw -1.8e-43) is flagged even within tolerance."""
    p = harness.draw_problem(5, 1, noise_free=True, missing=False)
    monkeypatch.setattr(harness, '_run_estimate', _fake(p['truth'], chi2=-1.8e-43))
    res = harness.check_problem(p)
    assert res['opt_chi2'] < 1e-20
    assert all(r['classes'] == ['chi2_mismatch'] for r in res['variants'].values())


def test_report_and_command_line(tmp_path, capsys):
    out = tmp_path / 'harness.md'
    assert harness.main(['--problems', '3', '--seed', '7', '--out', str(out)]) == 0
    text = out.read_text()
    assert text.startswith('# Independent randomized harness')
    assert '`python bench/harness.py --problems 3 --seed 7' in text
    for c in harness.CLASSES:
        assert f'| `{c}` |' in text
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed['problems'] == 3 and set(printed['problems_with']) == set(harness.CLASSES)


# ------------------------------------------------------------------ targets
SLOW = pytest.mark.slow


@pytest.fixture(scope='module')
def summary():
    return harness.run(PROBLEMS, seed=0)


@SLOW
def test_reduced_run_is_quick_and_complete(summary):
    # ~25 s on the idle 2-core VM; the bound leaves room for a loaded machine
    assert summary['problems'] == PROBLEMS and summary['seconds'] < 120.0
    assert sum(summary['kinds'].values()) == PROBLEMS


@SLOW
def test_target_no_exception(summary):
    assert summary['problems_with']['exception'] == 0, summary['worst']['exception']


@SLOW
def test_target_reported_chi2_is_the_chi2_at_the_returned_pose(summary):
    assert summary['problems_with']['chi2_mismatch'] == 0, summary['worst']['chi2_mismatch']


@SLOW
def test_target_never_confidently_worse_than_the_optimum(summary):
    """No estimate worse than the optimum that is ``ok`` and does not cover it."""
    bad = summary['problems_with']['worse_ok_uncovered']
    assert bad == 0, summary['worst']['worse_ok_uncovered']


@SLOW
def test_target_at_most_0p1_percent_worse_than_the_optimum_without_a_guess(summary):
    worse = sum(summary['counts'][v][c] for v in ('single', 'batch')
                for c in ('worse_covered', 'worse_flagged', 'worse_ok_uncovered'))
    assert worse <= 1e-3 * 2 * PROBLEMS, summary['counts']


@SLOW
def test_with_a_guess_a_worse_local_fit_is_always_covered(summary):
    """
    With the truth as the guess the fit nearer it is kept (continuity, by design).

    Where another minimum fits better by less than 9 in chi-square the estimator
    keeps the local fit nearer the guess (the node's previous pose); the better
    one must then lie inside its covariance, never outside it.
    """
    guess = summary['counts']['guess']
    assert guess['worse_ok_uncovered'] == guess['worse_flagged'] == 0, summary['counts']


@SLOW
def test_target_no_false_unobservable(summary):
    assert summary['problems_with']['false_unobservable'] == 0, \
        summary['worst']['false_unobservable']
