"""The per-cable pulley model kernel against finite differences and a construction of its own."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from cdpm_fk.core.kernels import cable_model as cm


def _predict(ax, ay, px, py, r, side, entry, x, y, phi):
    out = np.empty(cm.OUT_SIZE)
    cm.cable_predict(ax, ay, px, py, r, side, entry, x, y, phi, out)
    return out


def _cases(rng, n):
    """Random cables with the platform point well outside the pulley."""
    for _ in range(n):
        ax, ay = rng.uniform(-1.0, 1.0, 2)
        px, py = rng.uniform(-0.2, 0.2, 2)
        r = rng.uniform(0.005, 0.08)
        side = rng.choice([-1.0, 1.0])
        entry = rng.uniform(-math.pi, math.pi)
        while True:
            x, y = rng.uniform(-1.5, 1.5, 2)
            phi = rng.uniform(-math.pi, math.pi)
            c, s = math.cos(phi), math.sin(phi)
            d = math.hypot(x + c * px - s * py - ax, y + s * px + c * py - ay)
            if d > r + 0.1:
                break
        yield ax, ay, px, py, r, side, entry, x, y, phi


def _psi_safe(out, entry, side):
    """Whether the wrap angle is away from its 0 / 2 pi branch (where l jumps by 2 pi r)."""
    psi = out[cm.O_LR]
    return 1e-3 < psi < 2.0 * math.pi - 1e-3


def test_derivatives_match_central_differences():
    rng = np.random.default_rng(140)
    h = 1e-6
    checked = 0
    for case in _cases(rng, 300):
        ax, ay, px, py, r, side, entry, x, y, phi = case
        out = _predict(*case)
        if not _psi_safe(out, entry, side):
            continue
        checked += 1
        # variable index in the argument tuple -> (dl, dth) output slots
        slots = {7: (cm.O_LX, cm.O_TX), 8: (cm.O_LY, cm.O_TY), 9: (cm.O_LPHI, cm.O_TPHI),
                 0: (cm.O_LAX, cm.O_TAX), 1: (cm.O_LAY, cm.O_TAY), 4: (cm.O_LR, cm.O_TR)}
        for k, (sl, st) in slots.items():
            hi, lo = list(case), list(case)
            hi[k] += h
            lo[k] -= h
            oh, ol = _predict(*hi), _predict(*lo)
            dl = (oh[cm.O_L] - ol[cm.O_L]) / (2 * h)
            dth = math.remainder(oh[cm.O_TH] - ol[cm.O_TH], 2 * math.pi) / (2 * h)
            assert out[sl] == pytest.approx(dl, rel=1e-6, abs=1e-7), (case, k)
            assert out[st] == pytest.approx(dth, rel=1e-6, abs=1e-6), (case, k)
        # the attachment: d/dp' = Q(phi)^T d/d(x, y)
        c, s = math.cos(phi), math.sin(phi)
        for k, (gx, gy) in ((2, (c, s)), (3, (-s, c))):
            hi, lo = list(case), list(case)
            hi[k] += h
            lo[k] -= h
            oh, ol = _predict(*hi), _predict(*lo)
            want_l = gx * out[cm.O_LX] + gy * out[cm.O_LY]    # (Q^T g)_k
            want_t = gx * out[cm.O_TX] + gy * out[cm.O_TY]
            assert (oh[cm.O_L] - ol[cm.O_L]) / (2 * h) == pytest.approx(want_l, abs=1e-7)
            dth = math.remainder(oh[cm.O_TH] - ol[cm.O_TH], 2 * math.pi) / (2 * h)
            assert dth == pytest.approx(want_t, rel=1e-6, abs=1e-6)
    assert checked > 250


def test_gradient_facts_of_the_derivation():
    """dl/dP = u (free-segment direction) and dtheta/dP = u_perp / lambda."""
    rng = np.random.default_rng(141)
    for case in _cases(rng, 50):
        ax, ay, px, py, r, side, entry, x, y, phi = case
        out = _predict(*case)
        u = np.array([math.cos(out[cm.O_TH]), math.sin(out[cm.O_TH])])
        c, s = math.cos(phi), math.sin(phi)
        P = np.array([x + c * px - s * py, y + s * px + c * py])
        lam = math.sqrt(np.sum((P - [ax, ay]) ** 2) - r * r)
        np.testing.assert_allclose(out[[cm.O_LX, cm.O_LY]], u, atol=1e-12)
        np.testing.assert_allclose(out[[cm.O_TX, cm.O_TY]], np.array([-u[1], u[0]]) / lam,
                                   atol=1e-12)
        assert out[cm.O_TR] == pytest.approx(side / lam)


def test_zero_radius_is_the_point_anchor_model():
    rng = np.random.default_rng(142)
    for case in _cases(rng, 200):
        ax, ay, px, py, _, side, entry, x, y, phi = case
        out = _predict(ax, ay, px, py, 0.0, side, entry, x, y, phi)
        c, s = math.cos(phi), math.sin(phi)
        q = np.array([c * px - s * py, s * px + c * py])
        d = np.array([x, y]) + q - [ax, ay]
        rho = np.hypot(d[0], d[1])                      # C hypot, as numba's
        u = d / rho
        # bit-for-bit the formulas of today's point-anchor model (Geometry)
        assert out[cm.O_L] == rho
        assert out[cm.O_TH] == math.atan2(d[1], d[0])
        want = [u[0], u[1], u[1] * q[0] - u[0] * q[1],
                -u[1] / rho, u[0] / rho, (u[0] * q[0] + u[1] * q[1]) / rho]
        np.testing.assert_allclose(out[cm.O_LX:cm.O_TPHI + 1], want, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(out[cm.O_LAX:cm.O_TAY + 1], [-u[0], -u[1], u[1] / rho,
                                                                -u[0] / rho], atol=1e-15)


def _construct(ax, ay, px, py, r, side, entry, x, y, phi):
    """
    Length and angle built another way: the tangent point by root finding, the arc by polyline.

    The exit point ``T(a) = C + r (cos a, sin a)`` is where the free segment is
    perpendicular to the radius, ``(P - C) . n(a) = r``, on the root whose
    travel direction ``(P - T) . t(a)`` (``t`` the CCW tangent) has the sign of
    ``side``; the wrapped arc is measured by a fine polyline along the circle
    from the reel-side contact point (where the incoming cable, parallel to the
    entry direction, touches the circle) in the travel direction.
    """
    c, s = math.cos(phi), math.sin(phi)
    P = np.array([x + c * px - s * py, y + s * px + c * py])
    C = np.array([ax, ay])

    def f(a):
        return float((P - C) @ [math.cos(a), math.sin(a)] - r)

    grid = np.linspace(-math.pi, math.pi, 721)
    vals = np.array([f(a) for a in grid])
    roots = [brentq(f, grid[k], grid[k + 1], xtol=1e-15)
             for k in range(len(grid) - 1) if vals[k] * vals[k + 1] < 0.0]
    assert len(roots) == 2
    a_exit = None
    for a in roots:
        T = C + r * np.array([math.cos(a), math.sin(a)])
        t = np.array([-math.sin(a), math.cos(a)])
        if np.sign((P - T) @ t) == side:
            a_exit = a
    T = C + r * np.array([math.cos(a_exit), math.sin(a_exit)])
    free = P - T
    # reel-side contact: the point whose tangent (travel direction) points away from the reel
    e = np.array([math.cos(entry), math.sin(entry)])
    cand = [C + r * np.array([-e[1], e[0]]), C + r * np.array([e[1], -e[0]])]
    start = None
    for Q0 in cand:
        n0 = (Q0 - C) / r
        t0 = side * np.array([-n0[1], n0[0]])
        if t0 @ e < 0.0:                  # travelling away from the reel
            start = math.atan2(n0[1], n0[0])
    sweep = (side * (a_exit - start)) % (2 * math.pi)
    angles = start + side * np.linspace(0.0, sweep, 200001)
    pts = C + r * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    arc = np.sum(np.hypot(*np.diff(pts, axis=0).T))
    return arc + math.hypot(*free), math.atan2(free[1], free[0])


def test_lengths_and_angles_match_an_independent_construction():
    rng = np.random.default_rng(143)
    for case in _cases(rng, 60):
        out = _predict(*case)
        length, theta = _construct(*case)
        assert out[cm.O_L] == pytest.approx(length, abs=1e-9)
        assert math.remainder(out[cm.O_TH] - theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-10)


def test_worked_example():
    """Pulley at the origin, r = 0.1, reel below, clockwise over the top to (1, 0.1)."""
    out = _predict(0.0, 0.0, 0.0, 0.0, 0.1, -1.0, -math.pi / 2, 1.0, 0.1, 0.0)
    # the cable comes up the left side, meets the pulley at (-0.1, 0), runs clockwise a
    # quarter turn to the top (0, 0.1) and leaves horizontally: free length 1
    assert out[cm.O_TH] == pytest.approx(0.0, abs=1e-12)
    assert out[cm.O_L] == pytest.approx(1.0 + 0.1 * math.pi / 2, abs=1e-12)
    assert out[cm.O_LR] == pytest.approx(math.pi / 2)
    assert out[cm.O_TR] == pytest.approx(-1.0)


def test_inside_the_pulley_is_nan():
    out = _predict(0.0, 0.0, 0.0, 0.0, 0.1, 1.0, 0.0, 0.05, 0.0, 0.0)
    assert np.all(np.isnan(out))
    out = _predict(0.75, 0.5, 0.25, 0.0, 0.0, 1.0, 0.0, 0.5, 0.5, 0.0)   # on a point anchor
    assert out[cm.O_L] == 0.0 and out[cm.O_TH] == 0.0 and np.all(np.isnan(out[2:]))


def test_second_derivatives_of_docs_pulleys_md():
    """Hess l = v v^T/lambda - (u.q) e e^T; Hess theta gains (s r/lambda^3) v v^T."""
    rng = np.random.default_rng(144)
    h = 1e-6
    for case in _cases(rng, 40):
        ax, ay, px, py, r, side, entry, x, y, phi = case
        out = _predict(*case)
        if not _psi_safe(out, entry, side):
            continue
        X = np.array([x, y, phi])
        Hl, Ht = np.zeros((3, 3)), np.zeros((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            oh = _predict(ax, ay, px, py, r, side, entry, *(X + e))
            ol = _predict(ax, ay, px, py, r, side, entry, *(X - e))
            Hl[:, k] = (oh[cm.O_LX:cm.O_LPHI + 1] - ol[cm.O_LX:cm.O_LPHI + 1]) / (2 * h)
            Ht[:, k] = (oh[cm.O_TX:cm.O_TPHI + 1] - ol[cm.O_TX:cm.O_TPHI + 1]) / (2 * h)
        u = np.array([math.cos(out[cm.O_TH]), math.sin(out[cm.O_TH])])
        up = np.array([-u[1], u[0]])
        c, s = math.cos(phi), math.sin(phi)
        q = np.array([c * px - s * py, s * px + c * py])
        lam = math.sqrt(np.sum((X[:2] + q - [ax, ay]) ** 2) - r * r)
        w = np.r_[u, u @ np.array([-q[1], q[0]])]
        v = np.r_[up, u @ q]
        ep = np.outer([0, 0, 1.0], [0, 0, 1.0])
        np.testing.assert_allclose(Hl, np.outer(v, v) / lam - (u @ q) * ep, atol=1e-6)
        want = (-(np.outer(v, w) + np.outer(w, v)) / lam ** 2
                + side * r / lam ** 3 * np.outer(v, v) - (up @ q / lam) * ep)
        np.testing.assert_allclose(Ht, want, atol=1e-5 * max(1.0, np.abs(want).max()))
