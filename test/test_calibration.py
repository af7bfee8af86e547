"""Self-calibration: kernels against finite differences and a dense solve, recovery, gauge."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cdpm_fk import estimate
from cdpm_fk.core import calibration as cal
from cdpm_fk.core.geometry import Geometry, wrap_angle
from cdpm_fk.core.kernels import calibration as kc

ROBOT = Path(__file__).resolve().parents[1] / 'config' / 'four_cable_robot.yaml'


def _nominal():
    return Geometry.from_yaml(ROBOT)


def _perturbed(g, rng, *, anchor=0.01, attachment=0.01, offset=0.05, scale=0.01,
               angle=np.radians(5.0)):
    """Return a true robot: the nominal with uniform errors of the given half-widths."""
    n = g.n
    return replace(g, anchors=g.anchors + rng.uniform(-anchor, anchor, (n, 2)),
                   attachments=g.attachments + rng.uniform(-attachment, attachment, (n, 2)),
                   length_offset=rng.uniform(-offset, offset, n),
                   length_scale=1.0 + rng.uniform(-scale, scale, n),
                   angle_offset=wrap_angle(g.angle_offset + rng.uniform(-angle, angle, n)))


def _poses(N, rate=100.0, phase=0.0):
    """Return a varied planar trajectory over the four-cable workspace [m, m, rad]."""
    t = np.arange(N) / rate + phase
    return np.stack([1.5 + 0.7 * np.sin(2 * np.pi * 0.11 * t + np.pi / 2),
                     1.0 + 0.4 * np.sin(2 * np.pi * 0.17 * t),
                     0.4 * np.sin(2 * np.pi * 0.07 * t)], axis=-1)


def _record(true, X, rng):
    """Return the reported lengths and raw arm angles of the true robot at X, noisy."""
    rho, theta = true.inverse_kinematics(X)
    L = true.reported_lengths(rho) + rng.standard_normal(rho.shape) * true.length_stddev
    A = true.theta_to_arm(theta + rng.standard_normal(theta.shape) * true.angle_stddev)
    return L, A


def _errors(result, true, X):
    """Estimate minus the truth put in the calibration's gauge, over the candidates."""
    aligned, _ = result.align(true, X)
    rows, _tol = cal._candidates(aligned, tuple({p.kind for p in result.parameters}), None)
    assert [r[0] for r in rows] == [p.cable for p in result.parameters]
    d = np.array([p.estimate for p in result.parameters]) \
        - cal._values(cal.table(aligned), rows)
    ang = np.array([p.kind == 'angle_offset' for p in result.parameters])
    d[ang] = wrap_angle(d[ang])
    return d


def _numpy_residuals(g, L, A, X):
    """Whitened residuals of point anchors in plain numpy (the oracle), (N, 2n)."""
    c, s = np.cos(X[:, 2:3]), np.sin(X[:, 2:3])
    px, py = g.attachments[:, 0], g.attachments[:, 1]
    dx = X[:, 0:1] + c * px - s * py - g.anchors[:, 0]
    dy = X[:, 1:2] + s * px + c * py - g.anchors[:, 1]
    el = (L - g.length_scale * np.hypot(dx, dy) - g.length_offset) / g.length_stddev
    ea = wrap_angle(g.angle_sign * A + g.angle_offset - np.arctan2(dy, dx)) / g.angle_stddev
    E = np.empty((X.shape[0], 2 * g.n))
    E[:, 0::2], E[:, 1::2] = el, ea
    return E


def test_residual_kernel_matches_numpy():
    rng = np.random.default_rng(1)
    g = _nominal()
    true = _perturbed(g, rng)
    X = _poses(50)
    L, A = _record(true, X, rng)
    E = np.zeros((50, 2 * g.n + 3))
    U = np.zeros((50, 2 * g.n + 3), dtype=bool)
    K = np.full((50, 3), np.nan)
    kc.residuals(cal.table(true), L, A, X, K, np.zeros(3), E, U)
    np.testing.assert_allclose(E[:, :2 * g.n], _numpy_residuals(true, L, A, X), atol=1e-10)
    assert U[:, :2 * g.n].all() and not U[:, 2 * g.n:].any()


def _dense_problem(G, rows, L, A, X, K, kw, h=1e-6):
    """Residual vector and its full Jacobian over (poses, parameters) by central differences."""
    N, n = L.shape
    M = len(rows)
    m = 2 * n + 3

    def res(theta, Xv):
        E = np.zeros((N, m))
        U = np.zeros((N, m), dtype=bool)
        kc.residuals(cal._set_values(G, rows, theta), L, A, np.ascontiguousarray(Xv), K, kw,
                     E, U)
        return E.ravel()

    theta = cal._values(G, rows)
    e0 = res(theta, X)
    J = np.zeros((N * m, 3 * N + M))
    for k in range(N):
        for q in range(3):
            Xp, Xm = X.copy(), X.copy()
            Xp[k, q] += h
            Xm[k, q] -= h
            J[:, 3 * k + q] = (res(theta, Xp) - res(theta, Xm)) / (2 * h)
    for j in range(M):
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        J[:, 3 * N + j] = (res(tp, X) - res(tm, X)) / (2 * h)
    return e0, J


@pytest.mark.parametrize('known', [False, True])
def test_reduced_normal_equations_match_dense_finite_differences(known):
    """Kernel S, b == Schur complement of the dense FD Jacobian; reduced step == dense step."""
    rng = np.random.default_rng(2)
    g = _nominal()
    true = _perturbed(g, rng)
    N = 12
    X = _poses(N, rate=1.0)
    L, A = _record(true, X, rng)
    L[3, 1] = np.nan                      # missing values take part too
    A[5, 2] = np.nan
    K = np.full((N, 3), np.nan)
    kw = np.zeros(3)
    if known:
        K[::3] = X[::3] + 0.001
        kw = 1.0 / np.array([0.002, 0.002, 0.01]) ** 2
    G = cal.table(g)
    rows, tol = cal._candidates(g, cal.PARAMETERS, None)
    prob = cal._Problem(G, rows, L, A, K, kw)
    Xs = X + rng.normal(0, 0.003, X.shape)       # not at the optimum: the g_x term matters
    S, b, chi2, used = prob.normal(cal._values(G, rows), Xs)
    assert used.all()
    e, J = _dense_problem(G, rows, L, A, Xs, K, kw)
    np.testing.assert_allclose(chi2.sum(), e @ e, rtol=1e-12)
    H, gr = J.T @ J, -J.T @ e
    Hxx, Hxt, Htt = H[:3 * N, :3 * N], H[:3 * N, 3 * N:], H[3 * N:, 3 * N:]
    S_dense = Htt - Hxt.T @ np.linalg.solve(Hxx, Hxt)
    b_dense = gr[3 * N:] - Hxt.T @ np.linalg.solve(Hxx, gr[:3 * N])
    scale = np.abs(S_dense).max()
    np.testing.assert_allclose(S, S_dense, atol=1e-6 * scale)
    np.testing.assert_allclose(b, b_dense, atol=1e-6 * np.abs(b_dense).max())
    # each sample's own term of b: the Schur complement of its block of the dense Jacobian
    _S, b2, _c, _u, U = prob.normal(cal._values(G, rows), Xs, per_sample=True)
    np.testing.assert_array_equal(b2, b)
    m = 2 * g.n + 3
    for k in range(N):
        Jk, ek = J[k * m:(k + 1) * m], e[k * m:(k + 1) * m]
        Jx, Jt = Jk[:, 3 * k:3 * k + 3], Jk[:, 3 * N:]
        bk = -Jt.T @ ek + Jt.T @ Jx @ np.linalg.solve(Jx.T @ Jx, Jx.T @ ek)
        np.testing.assert_allclose(U[k], bk, atol=1e-6 * np.abs(b_dense).max())
    # the full dense Gauss-Newton step on the gauge section == the reduced one
    Ss = tol[:, None] * S * tol[None, :]
    names, _res, C = cal._gauge(Ss, cal._generators(G, rows) / tol[None, :])
    Q = cal._section(C, np.zeros(len(rows), dtype=bool))
    z = np.linalg.solve(Q.T @ Ss @ Q, Q.T @ (tol * b))
    T = np.zeros((3 * N + len(rows), 3 * N + Q.shape[1]))
    T[:3 * N, :3 * N] = np.eye(3 * N)
    T[3 * N:, 3 * N:] = tol[:, None] * Q
    w = np.linalg.solve(T.T @ H @ T, T.T @ gr)
    np.testing.assert_allclose(w[3 * N:], z, rtol=1e-6, atol=1e-9 * np.abs(z).max())
    if known:
        assert names == ()                 # known poses fix every frame
    else:
        assert set(names) == set(cal.GAUGES)


def test_gauge_directions_leave_the_measurements_unchanged():
    """Each gauge generator, applied as a finite transformation, changes no residual."""
    rng = np.random.default_rng(3)
    g = _nominal()
    true = _perturbed(g, rng)
    X = _poses(40, rate=2.0)
    L, A = _record(true, X, rng)
    G = cal.table(true)
    K = np.full((40, 3), np.nan)
    E0 = np.zeros((40, 2 * g.n + 3))
    U = np.zeros(E0.shape, dtype=bool)
    kc.residuals(G, L, A, X, K, np.zeros(3), E0, U)
    for name in cal.GAUGES:
        Gt, Xt = cal._transform(G, X, [0.05], (name,))
        assert not np.allclose(Gt, G)
        E = np.zeros_like(E0)
        kc.residuals(Gt, L, A, np.ascontiguousarray(Xt), K, np.zeros(3), E, U)
        np.testing.assert_allclose(E, E0, atol=1e-8, err_msg=name)


def test_calibration_is_equivariant_under_a_move_of_the_nominal_base_frame():
    """Moving the nominal robot rigidly moves the calibrated one alike (the gauge is tied)."""
    rng = np.random.default_rng(4)
    g = _nominal()
    true = _perturbed(g, rng)
    X = _poses(1500)
    L, A = _record(true, X, rng)
    r1 = cal.calibrate(g, lengths=L, arm_angles=A, bias_correction=False)
    psi, t = 0.3, (0.5, -0.2)
    g2 = g.transformed(psi, t)
    r2 = cal.calibrate(g2, lengths=L, arm_angles=A, bias_correction=False)
    moved = r1.geometry.transformed(psi, t)
    # equal to a small part (2 %) of each standard deviation: the solver's tolerance
    sd = {p.name: p.stddev for p in r1.parameters}
    for p1, p2 in zip(r1.parameters, r2.parameters):
        assert p1.name == p2.name and p1.identified == p2.identified
    for i, name in enumerate(g.names):
        for k, ax in enumerate('xy'):
            for kind, a, b in (('anchor', r2.geometry.anchors, moved.anchors),
                               ('attachment', r2.geometry.attachments, moved.attachments)):
                assert abs(a[i, k] - b[i, k]) < 0.02 * sd[f'{name}.{kind}.{ax}']
        assert abs(wrap_angle(r2.geometry.angle_offset[i] - moved.angle_offset[i])) \
            < 0.02 * sd[f'{name}.angle_offset']
        assert abs(r2.geometry.length_offset[i] - r1.geometry.length_offset[i]) \
            < 0.02 * sd[f'{name}.length_offset']
    np.testing.assert_allclose(r2.chi2_after.sum(), r1.chi2_after.sum(), rtol=1e-6)
    assert r1.gauge == r2.gauge and len(r1.gauge) == 7


def test_recovers_the_truth_in_its_gauge():
    rng = np.random.default_rng(5)
    g = _nominal()
    true = _perturbed(g, rng)
    X = _poses(6000)
    L, A = _record(true, X, rng)
    r = cal.calibrate(g, lengths=L, arm_angles=A)
    assert r.converged and r.used.all()
    ident = np.array([p.identified for p in r.parameters])
    assert ident.sum() >= 24 and r.rank == ident.sum() - len(r.gauge)
    sd = np.array([p.stddev for p in r.parameters])
    z = _errors(r, true, X)[ident] / sd[ident]
    assert np.all(np.abs(z) < 4.5), z
    # residuals: before far off, after as the noise predicts (chi2 / dof ~ 1)
    dof = r.dof_samples.sum()
    assert r.chi2_before.sum() > 10 * dof
    assert abs(r.chi2_after.sum() / r.dof - 1.0) < 5 * np.sqrt(2.0 / r.dof)
    # a fresh recording estimated on the calibrated robot: as accurate as on the true one,
    # its covariance as honest (NEES ~ 3), the truth in the calibration's gauge frame
    X2 = _poses(2000, phase=123.0)
    L2, A2 = _record(true, X2, rng)
    _, X2a = r.align(true, X2)
    stats = {}
    for name, geo, Xt in (('true', true, X2), ('calibrated', r.geometry, X2a),
                          ('nominal', g, X2)):
        e = estimate(geo, lengths=L2, angles=geo.arm_to_theta(A2))
        d = e.pose - Xt
        d[:, 2] = wrap_angle(d[:, 2])
        nees = np.einsum('ki,kij,kj->k', d, np.linalg.inv(e.covariance), d)
        stats[name] = (np.sqrt(np.mean(np.sum(d[:, :2] ** 2, axis=1))), nees.mean())
    assert stats['calibrated'][0] < 1.08 * stats['true'][0]
    assert stats['nominal'][0] > 2.0 * stats['true'][0]
    # (the parameters' own error is not in the pose covariance: NEES 3.0-3.4 over seeds,
    # docs/calibration.md)
    assert 2.7 < stats['calibrated'][1] < 3.6, stats
    # the calibrated YAML round-trips and carries the uncertainties
    back = Geometry.from_dict(r.geometry.to_dict())
    np.testing.assert_allclose(back.anchors, r.geometry.anchors)
    assert np.all(back.parameter_stddev['length_offset'] > 0)
    assert 'cable_1.length_offset' in r.report()


def test_known_poses_fix_the_frames_and_are_used():
    rng = np.random.default_rng(6)
    g = _nominal()
    true = _perturbed(g, rng)
    X = _poses(2000)
    L, A = _record(true, X, rng)
    sk = np.array([0.001, 0.001, 0.005])
    K = X + rng.standard_normal(X.shape) * sk
    K[1::2] = np.nan                                   # a tracker at half the rate
    r = cal.calibrate(g, lengths=L, arm_angles=A, known_poses=K, known_pose_stddev=sk)
    assert r.gauge == ()
    ident = np.array([p.identified for p in r.parameters])
    assert ident.all()
    sd = np.array([p.stddev for p in r.parameters])
    z = _errors(r, true, X) / sd                        # no alignment: the true frames
    assert np.all(np.abs(z) < 4.5), z
    plain = cal.calibrate(g, lengths=L, arm_angles=A, bias_correction=False)
    sd_plain = np.array([p.stddev for p in plain.parameters])
    # the tracker adds information (length offsets: no gauge moves them)
    offsets = np.array([p.kind == 'length_offset' for p in r.parameters])
    assert np.all(sd[offsets] < 0.8 * sd_plain[offsets])


def test_what_the_motion_does_not_identify_stays_nominal():
    """No angle sensor: the angle offsets are not identified; the platform never turns."""
    rng = np.random.default_rng(7)
    g = _nominal()
    true = _perturbed(g, rng)
    X = _poses(2000)
    X[:, 2] = 0.0
    L, A = _record(true, X, rng)
    A[:, 1] = np.nan
    r = cal.calibrate(g, lengths=L, arm_angles=A)
    by = {p.name: p for p in r.parameters}
    off = by['cable_2.angle_offset']
    assert not off.identified and off.estimate == off.nominal and np.isnan(off.stddev)
    assert r.geometry.angle_offset[1] == g.angle_offset[1]
    assert r.rank == sum(p.identified for p in r.parameters) - len(r.gauge)
    assert 'no (nominal kept)' in r.report()
    # a single pose: few directions identified (a moving platform: 21), the rest nominal
    Ls, As = _record(true, np.repeat(X[:1], 200, axis=0), rng)
    one = cal.calibrate(g, lengths=Ls, arm_angles=As, max_iterations=20)
    left = [p for p in one.parameters if not p.identified]
    assert one.rank <= 2 * g.n and len(left) >= 12
    assert all(p.estimate == p.nominal for p in left)
    assert np.array_equal(one.geometry.length_scale[[p.cable for p in left
                                                     if p.kind == 'length_scale']],
                          np.ones(sum(p.kind == 'length_scale' for p in left)))


def test_coverage_of_the_95_percent_intervals():
    """Pooled over seeded trials, ~95 % of the identified parameters inside their interval."""
    g = _nominal()
    inside, total = 0, 0
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        true = _perturbed(g, rng)
        X = _poses(2000, phase=7.0 * seed)
        L, A = _record(true, X, rng)
        r = cal.calibrate(g, lengths=L, arm_angles=A, seed=seed)
        ident = np.array([p.identified for p in r.parameters])
        sd = np.array([p.stddev for p in r.parameters])
        z = _errors(r, true, X)[ident] / sd[ident]
        inside += int(np.sum(np.abs(z) < 1.959964))
        total += z.size
    # ~280 parameters (correlated within a trial): binomial sd ~1.3 %, x2 for correlation;
    # the measured coverage of this robot is 93 % over 200 trials (docs/calibration.md)
    assert 0.84 < inside / total < 0.99, inside / total


def test_even_score_variance_predicts_the_spread_of_the_even_part():
    """
    ``S^-1 V S^-1`` (V by successive differences of one pair) == Monte Carlo of ``S^-1 sum w``.

    ``w_k`` is a sample's reduced score even in the noise, at the simulation's
    parameters; its sum mapped by ``S^-1`` is the one-step (leading) part of the
    even error of an antithetic pair's mean, whose covariance ``even_covariance``
    reports (docs/calibration.md, section 5).
    """
    rng = np.random.default_rng(10)
    g = _nominal()
    true = _perturbed(g, rng)
    N = 1000
    X = _poses(N)
    G = cal.table(true)
    rows, tol = cal._candidates(true, cal.DEFAULT_PARAMETERS, None)
    theta = cal._values(G, rows)
    Lp, Ap = np.empty((N, g.n)), np.empty((N, g.n))
    kc.predict(G, X, Lp, Ap)
    K = np.full((N, 3), np.nan)
    clean = cal._Problem(G, rows, Lp, Ap, K, np.zeros(3))
    S, _b, _c, _u = clean.normal(theta, X)
    Ss = tol[:, None] * S * tol[None, :]
    _names, _res, C = cal._gauge(Ss, cal._generators(G, rows) / tol[None, :])
    Q = cal._section(C, np.zeros(len(rows), dtype=bool))
    Tq = tol[:, None] * Q
    P = Tq @ np.linalg.solve(Q.T @ Ss @ Q, Tq.T)            # S^-1 on the gauge section
    sums, pred = [], []
    for _draw in range(150):
        zL, zA = rng.standard_normal(Lp.shape), rng.standard_normal(Ap.shape)
        scores = []
        for sgn in (1.0, -1.0):
            L = Lp + sgn * zL * true.length_stddev
            A = wrap_angle(Ap + sgn * zA * true.angle_stddev * true.angle_sign)
            sim = cal._Problem(G, rows, L, A, K, np.zeros(3))
            Xh, _chi2, _cov, _st = sim.refine(theta, X)
            _S, _b, _c, used, U = sim.normal(theta, Xh, per_sample=True)
            scores.append((U, used))
        sums.append(P @ (0.5 * (scores[0][0] + scores[1][0])).sum(axis=0))
        pred.append(np.diag(P @ cal._even_score_variance(scores) @ P))
    ratio = np.var(sums, axis=0, ddof=1) / np.mean(pred, axis=0)
    # 149 dof: each ratio +-0.12 (1 sd), a kind's mean (correlated parameters) about
    # +-0.1; measured 0.95-1.12 (a missing factor 1/2 or a sum over the pair instead of
    # its mean gives 0.5 or 2)
    kinds = np.array([r[1] for r in rows])
    for kind in cal.DEFAULT_PARAMETERS:
        assert 0.75 < np.mean(ratio[kinds == kind]) < 1.33, (kind, ratio)


def test_bad_input_raises():
    g = _nominal()
    L = np.ones((5, g.n))
    with pytest.raises(ValueError, match='shape'):
        cal.calibrate(g, lengths=L, arm_angles=np.ones((5, 3)))
    with pytest.raises(ValueError, match='unknown kind'):
        cal.calibrate(g, lengths=L, arm_angles=L, parameters=('anchors',))
    with pytest.raises(ValueError, match='known_pose_stddev'):
        cal.calibrate(g, lengths=L, arm_angles=L, known_poses=np.zeros((5, 3)))


def test_pulley_robot_gauge_includes_the_arc_taken_up_by_the_offsets():
    """With pulleys the base rotation is a gauge only through the length offsets."""
    g = Geometry.from_yaml(ROBOT.with_name('four_cable_pulleys.yaml'))
    rng = np.random.default_rng(8)
    X = _poses(60, rate=2.0)
    L, A = _record(g, X, rng)
    G = cal.table(g)
    K = np.full((60, 3), np.nan)
    for kinds, expected in ((cal.PARAMETERS, set(cal.GAUGES)),
                            (('anchor', 'attachment', 'angle_offset', 'length_scale'),
                             set(cal.GAUGES) - {'base rotation', 'scale'})):
        rows, tol = cal._candidates(g, kinds, None)
        S, _b, _c, used = cal._Problem(G, rows, L, A, K, np.zeros(3)).normal(
            cal._values(G, rows), X)
        Ss = tol[:, None] * S * tol[None, :]
        names, res, _C = cal._gauge(Ss, cal._generators(G, rows) / tol[None, :])
        assert set(names) == expected, res
        for name in set(cal.GAUGES) - expected:
            assert res[name] > 1e-6                  # clearly not a gauge (1e-13 are)
