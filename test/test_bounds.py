"""Cramer-Rao bound, chi-square helpers and the loop-closure minimisers."""

from pathlib import Path

import numpy as np
import pytest
from reference_numpy import build_rows, circle_cost, reduce_to_circle
from scipy import stats

from cdpm_fk import cramer_rao_bound, fisher_information, Geometry, wrap_angle
from cdpm_fk.core import integrity
from cdpm_fk.core.kernels import loop_closure as klc
from cdpm_fk.core.kernels.methods import half_angle_minimiser

CONFIG = Path(__file__).resolve().parent.parent / 'config'
G3 = Geometry.from_yaml(CONFIG / 'default_robot.yaml')
G4 = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')


def _fd_jacobian(geometry, pose, h=1e-6):
    """Central finite differences of [rho; theta] with respect to the pose, (2n, 3)."""
    cols = []
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = h
        rp, tp = geometry.inverse_kinematics(pose + dp)
        rm, tm = geometry.inverse_kinematics(pose - dp)
        cols.append(np.concatenate([rp - rm, wrap_angle(tp - tm)]) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize('geometry, pose', [
    (G3, (1.0, 0.8, 0.1)), (G3, (0.7, 1.1, -2.9)), (G4, (1.5, 1.0, 0.2)),
    (G4, (1.0, 0.7, 3.0))])
def test_crlb_is_inverse_of_finite_difference_fisher_information(geometry, pose):
    pose = np.array(pose)
    J = _fd_jacobian(geometry, pose)
    w = np.concatenate([geometry.length_stddev, geometry.angle_stddev]) ** -2
    info_fd = J.T @ (w[:, None] * J)                       # I = J^T Sigma^-1 J
    info = fisher_information(geometry, pose)
    np.testing.assert_allclose(info, info_fd, rtol=1e-6, atol=1e-6 * np.abs(info_fd).max())
    np.testing.assert_allclose(cramer_rao_bound(geometry, pose) @ info_fd, np.eye(3),
                               atol=1e-6)


def test_crlb_per_cable_stddev_and_batch():
    rng = np.random.default_rng(11)
    poses = np.column_stack([rng.uniform(0.6, 1.4, 20), rng.uniform(0.5, 1.2, 20),
                             rng.uniform(-np.pi, np.pi, 20)])
    sl = np.array([0.01, 0.02, 0.015, 0.005])
    st = np.array([0.01, 0.03, 0.02, 0.02])
    batch = cramer_rao_bound(G4, poses, length_stddev=sl, angle_stddev=st)
    for k, pose in enumerate(poses):
        J = _fd_jacobian(G4, pose)
        w = np.concatenate([sl, st]) ** -2
        np.testing.assert_allclose(batch[k] @ (J.T @ (w[:, None] * J)), np.eye(3), atol=1e-6)


def _loewner_geq(A, B, rtol=1e-9):
    """Test A >= B in the positive semi-definite order."""
    ev = np.linalg.eigvalsh(A - B)
    return ev.min() >= -rtol * np.abs(np.linalg.eigvalsh(A)).max()


@pytest.mark.parametrize('geometry, pose', [(G3, (1.0, 0.8, 0.1)), (G4, (1.5, 1.0, 0.2))])
def test_crlb_decreases_when_measurements_are_added(geometry, pose):
    n = geometry.n
    full = cramer_rao_bound(geometry, pose)
    lengths_only = cramer_rao_bound(geometry, pose, use_angles=np.zeros(n))
    angles_only = cramer_rao_bound(geometry, pose, use_lengths=np.zeros(n))
    assert np.all(np.isfinite(lengths_only)) and np.all(np.isfinite(angles_only))
    assert _loewner_geq(lengths_only, full) and _loewner_geq(angles_only, full)
    assert not _loewner_geq(full, lengths_only)            # strictly better, not equal
    for k in range(n):                                     # add one angle at a time
        fewer = np.ones(n)
        fewer[k] = 0.0
        assert _loewner_geq(cramer_rao_bound(geometry, pose, use_angles=fewer), full)
    assert np.all(np.diag(full) < np.diag(lengths_only))


def test_crlb_unobservable_is_nan_and_bad_stddev_raises():
    only_two = cramer_rao_bound(G3, (1.0, 0.8, 0.1), use_lengths=[1, 1, 0],
                                use_angles=[0, 0, 0])
    assert np.all(np.isnan(only_two))
    with pytest.raises(ValueError, match='length_stddev and angle_stddev must be > 0'):
        cramer_rao_bound(G3, (1.0, 0.8, 0.1), length_stddev=-0.01)


# -------------------------------------------------------------------- chi-square
@pytest.mark.parametrize('dof', range(1, 21))
def test_chi2_cdf_and_ppf_match_scipy(dof):
    for p in (1e-6, 1e-3, 0.025, 0.5, 0.95, 0.999, 1.0 - 1e-6):
        assert integrity.chi2_ppf(p, dof) == pytest.approx(stats.chi2.ppf(p, dof), rel=1e-9)
    for x in np.concatenate([[1e-8, 0.01], np.linspace(0.1, 4.0 * dof + 30.0, 25)]):
        assert integrity.chi2_cdf(x, dof) == pytest.approx(stats.chi2.cdf(x, dof),
                                                           rel=1e-10, abs=1e-14)
    assert integrity.chi2_cdf(0.0, dof) == 0.0


def test_chi2_threshold_and_ppf_errors():
    thr = integrity.chi2_threshold(np.array([0, 1, 3, 3, -2]), 1e-3)
    np.testing.assert_allclose(thr[1:4], stats.chi2.ppf(0.999, [1, 3, 3]), rtol=1e-9)
    assert np.isinf(thr[0]) and np.isinf(thr[4])
    with pytest.raises(ValueError, match='chi2_ppf needs 0 < p < 1 and dof >= 1'):
        integrity.chi2_ppf(1.0, 3)
    with pytest.raises(ValueError, match='chi2_ppf needs 0 < p < 1 and dof >= 1'):
        integrity.chi2_ppf(0.5, 0)


def test_normalised_residuals_match_definition():
    rng = np.random.default_rng(3)
    J = rng.standard_normal((5, 8, 3))
    r = rng.standard_normal((5, 8))
    A_inv = np.linalg.inv(np.swapaxes(J, -1, -2) @ J)
    w = integrity.normalised_residuals(r, J, A_inv)
    for k in range(5):
        S = np.eye(8) - J[k] @ A_inv[k] @ J[k].T           # S = I - J (J^T J)^-1 J^T
        np.testing.assert_allclose(w[k], r[k] / np.sqrt(np.diag(S)), rtol=1e-10)


# ----------------------------------------------------------------- loop closure
def _paper_system(seed, geometry=G3, noise=1.0):
    """Build a reduced loop-closure system from noisy measurements at random poses."""
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(0.7, 1.3, 8), rng.uniform(0.5, 1.2, 8),
                             rng.uniform(-3.0, 3.0, 8)])
    L, T = geometry.inverse_kinematics(poses)
    L = L + noise * rng.normal(0.0, 0.015, L.shape)
    T = T + noise * rng.normal(0.0, 0.02, T.shape)
    w_along = np.full(L.shape, 1.0 / 0.015)
    w_perp = 1.0 / (L * 0.02)
    return L, T, w_along, w_perp, reduce_to_circle(*build_rows(
        geometry, lengths=L, angles=T, w_along=w_along, w_perp=w_perp))


def _paper_cost_direct(geometry, L, T, w_along, w_perp, Th):
    """Paper cost sum |W^1/2 (1 + T^2) r_i|^2 with x, y solved for each T (independent)."""
    out = np.empty(Th.shape)
    for k, t_half in enumerate(Th):
        phi = 2.0 * np.arctan(t_half)
        c, s = np.cos(phi), np.sin(phi)
        rows, rhs = [], []
        for i in range(geometry.n):
            u = np.array([np.cos(T[i]), np.sin(T[i])])
            un = np.array([-u[1], u[0]])
            q = np.array([[c, -s], [s, c]]) @ geometry.attachments[i]
            base = geometry.anchors[i] + L[i] * u - q      # r_i = base - t
            for a, w in ((u, w_along[i]), (un, w_perp[i])):
                rows.append(w * (1 + t_half ** 2) * a)
                rhs.append(w * (1 + t_half ** 2) * a @ base)
        A, b = np.array(rows), np.array(rhs)
        t = np.linalg.lstsq(A, b, rcond=None)[0]
        out[k] = np.sum((b - A @ t) ** 2)
    return out


def test_paper_cost_is_the_quartic_times_circle_cost():
    """(1 + T^2)^2 C(v(T)) equals the paper's cost and is a quartic in T."""
    L, T, wa, wp, sysm = _paper_system(0)
    Th = np.linspace(-4.0, 4.0, 41)
    v = np.stack([1 - Th ** 2, 2 * Th], axis=-1) / (1 + Th ** 2)[:, None]
    for k in range(3):
        one = _subsystem(sysm, k)
        scaled = (1 + Th ** 2) ** 2 * circle_cost(one, v)
        direct = _paper_cost_direct(G3, L[k], T[k], wa[k], wp[k], Th)
        np.testing.assert_allclose(scaled, direct, rtol=1e-8, atol=1e-8 * direct.max())
        coef = np.polyfit(Th, direct, 4)                   # exactly a quartic: no residual
        np.testing.assert_allclose(np.polyval(coef, Th), direct, rtol=1e-8,
                                   atol=1e-9 * direct.max())


def _subsystem(sysm, k):
    one = type(sysm)()
    for name in type(sysm).__slots__:
        setattr(one, name, getattr(sysm, name)[k:k + 1])
    return one


def test_paper_half_angle_minimiser_matches_dense_scan():
    """The compiled half-angle minimiser (the paper's cubic) against a dense scan."""
    L, T, wa, wp, sysm = _paper_system(1)
    H, g = sysm.H, sysm.g
    Th_hat = np.array([half_angle_minimiser(H[k, 0, 0], H[k, 0, 1], H[k, 1, 1], g[k, 0],
                                            g[k, 1], sysm.c0[k]) for k in range(len(H))])
    assert np.all(np.isfinite(Th_hat))
    for k in range(len(Th_hat)):
        one = _subsystem(sysm, k)
        grid = np.tan(np.linspace(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, 20001))

        def cost(t, one=one):
            t = np.atleast_1d(t)
            v = np.stack([1 - t ** 2, 2 * t], axis=-1) / (1 + t ** 2)[:, None]
            return (1 + t ** 2) ** 2 * circle_cost(one, v)

        c = cost(grid)
        j = int(np.argmin(c))
        fine = np.linspace(grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)], 2001)
        t_scan = fine[np.argmin(cost(fine))]
        assert Th_hat[k] == pytest.approx(t_scan, abs=2e-3 * (1 + t_scan ** 2))
        assert cost(Th_hat[k])[0] <= cost(t_scan)[0] + 1e-9 * abs(cost(t_scan)[0])
        # and the direct, independently built paper cost agrees at the minimiser
        d = _paper_cost_direct(G3, L[k], T[k], wa[k], wp[k], np.array([Th_hat[k], t_scan]))
        assert d[0] <= d[1] + 1e-9 * abs(d[1])


def test_minimise_on_circle_is_the_global_minimiser():
    """The compiled secular-equation solver against a dense scan of the circle."""
    rng = np.random.default_rng(7)
    A = rng.standard_normal((200, 2, 2))
    H = A @ np.swapaxes(A, -1, -2) + np.where(rng.random(200) < 0.3, -0.5, 0.0)[:, None, None] \
        * np.eye(2)
    g = rng.standard_normal((200, 2)) * rng.choice([1e-3, 0.3, 3.0], (200, 1))
    ang = np.linspace(-np.pi, np.pi, 200001)
    U = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    for k in range(200):
        c_grid = np.einsum('mi,ij,mj->m', U, H[k], U) - 2 * U @ g[k]
        vk = np.array(klc.minimise_on_circle(H[k, 0, 0], H[k, 0, 1], H[k, 1, 1], g[k, 0],
                                             g[k, 1])[:2])
        c_hat = vk @ H[k] @ vk - 2 * g[k] @ vk
        assert np.hypot(*vk) == pytest.approx(1.0, abs=1e-12)
        assert c_hat <= c_grid.min() + 1e-9 * (1 + abs(c_grid.min()))


@pytest.mark.parametrize('geometry', [G3, G4], ids=['3cables', '4cables'])
def test_reduce_weighted_equals_the_row_stack_reduction(geometry):
    """The compiled per-cable sums give the reduced system of the numpy row stack."""
    rng = np.random.default_rng(11)
    N, n = 64, geometry.n
    L = rng.uniform(0.5, 2.5, (N, n))
    T = rng.uniform(-np.pi, np.pi, (N, n))
    w_along = rng.uniform(0.1, 50.0, (N, n)) * (rng.random((N, n)) > 0.2)
    w_perp = rng.uniform(0.1, 50.0, (N, n)) * (rng.random((N, n)) > 0.2)
    ref = reduce_to_circle(*build_rows(geometry, lengths=L, angles=T, w_along=w_along,
                                       w_perp=w_perp))
    red = np.array([klc.reduce_weighted(geometry.anchors, geometry.attachments, L[k],
                                        np.cos(T[k]), np.sin(T[k]), w_along[k] ** 2,
                                        w_perp[k] ** 2) for k in range(N)])
    ok, rows, H00, H01, H11, g0, g1, c0, i00, i01, i11, n02, n03, n12, n13, h0, h1 = red.T
    np.testing.assert_array_equal(rows, ref.rows)
    np.testing.assert_array_equal(ok.astype(bool), ref.ok)
    got = {'H': np.stack([H00, H01, H01, H11], -1).reshape(N, 2, 2),
           'g': np.stack([g0, g1], -1),
           'Ntt_inv': np.stack([i00, i01, i01, i11], -1).reshape(N, 2, 2),
           'Ntv': np.stack([n02, n03, n12, n13], -1).reshape(N, 2, 2),
           'ht': np.stack([h0, h1], -1)}
    for name, a in got.items():
        b = getattr(ref, name)
        scale = np.max(np.abs(b), axis=tuple(range(1, b.ndim)), keepdims=True) + 1.0
        np.testing.assert_allclose(a / scale, b / scale, rtol=0, atol=1e-12, err_msg=name)
    # c0 = d^T d - ht^T Ntt^-1 ht cancels: compare on the scale of d^T d
    dd = np.sum((w_along ** 2 + w_perp ** 2) * (L + 3.0) ** 2, axis=-1)
    np.testing.assert_allclose(c0 / dd, ref.c0 / dd, rtol=0, atol=1e-14)
