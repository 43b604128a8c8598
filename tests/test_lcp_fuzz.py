"""Seeded fuzz of the IOC QP solver the controller runs (``sioc_ioc_qp`` in csrc/iocqp.c:
Lemke on the LCP of eqs 48-50 over the finite bounds, KKT-verified, with an active-set
fallback), against BVLS; and of Lemke's algorithm on small LCPs against enumeration.
Zero wrong answers are allowed."""
from __future__ import annotations


import numpy as np
import pytest
from scipy.optimize import lsq_linear

from sioc.lcp import LCPStatus, ioc_qp_to_lcp, lemke, solve_ioc_qp
from sioc.testing import enumerate_lcp


def _spd(rng, k, cond):
    U, _ = np.linalg.qr(rng.standard_normal((k, k)))
    return (U * cond ** rng.uniform(0.0, 1.0, k)) @ U.T


def _bounds(rng, u_unc):
    """Per input one of: two-sided finite, lower -inf, upper +inf, both infinite; finite
    values around u_unc so that about half the components are clipped."""
    m = u_unc.size
    c = max(np.abs(u_unc).max(), 1e-300)
    ab = np.sort(rng.uniform(-2.0, 2.0, (m, 2)), axis=1)
    lo, hi = u_unc + c * ab[:, 0], u_unc + c * ab[:, 1]
    kind = rng.integers(0, 4, m)
    lo[kind == 1] = -np.inf
    hi[kind == 2] = np.inf
    lo[kind == 3], hi[kind == 3] = -np.inf, np.inf
    return lo, hi


def _stacked(zeta2, e, Q, R):
    LQ = np.linalg.cholesky(Q)
    LR = np.linalg.cholesky(R)
    return np.vstack([LQ.T @ zeta2, LR.T]), np.concatenate([LQ.T @ e, np.zeros(R.shape[0])])


def _instance(rng, m):
    """zeta2 (r, m) with singular values in [1, 10] times a scale, Q SPD (cond <= 30) with
    scale 1e-2..1e12, R SPD (cond <= 30) scaled to 1e-3..1 of |zeta2' Q zeta2|; one case
    in four is the paper's Q = 1e12 I, R = I with zeta2 ~ 1e-6..1e-5.  So cond(H) <~ 1e5
    and the expected forward error of either method is ~cond(H) eps <~ 1e-11."""
    r = int(rng.integers(1, 9))
    k = min(r, m)
    U, _ = np.linalg.qr(rng.standard_normal((r, r)))
    V, _ = np.linalg.qr(rng.standard_normal((m, m)))
    paper = rng.random() < 0.25
    scale = 10.0 ** (rng.uniform(-6, -5) if paper else rng.uniform(-4, 1))
    zeta2 = (U[:, :k] * (rng.uniform(1.0, 10.0, k) * scale)) @ V[:, :k].T
    if paper:
        Q, R = 1e12 * np.eye(r), np.eye(m)
    else:
        Q = 10.0 ** rng.uniform(-2, 12) * _spd(rng, r, 30.0)
        G = zeta2.T @ Q @ zeta2
        R = 10.0 ** rng.uniform(-3, 0) * np.linalg.norm(G, 2) * _spd(rng, m, 30.0)
    e = 10.0 ** rng.uniform(-3, 2) * rng.standard_normal(r) * max(1.0, 1.0 / scale) * 1e-2
    return zeta2, e, Q, R


@pytest.mark.slow      # ~23 s on the slow VM; CI runs it in make test-slow
def test_ioc_qp_fuzz_against_bvls():
    """1e4 seeded IOC QPs, m = 1..8 (1250 each), with one- and two-sided infinite
    bounds, cond(H) <= 1e5 (see _instance): |u - u_bvls|_inf <= 1e-9 s, s = the problem's input scale
    (max |u_bvls|, max finite |bound|); inputs at an active bound equal it exactly."""
    rng = np.random.default_rng(1010)
    wrong, n_inf, n_active, n_lcp_rows_lt_2m = [], 0, 0, 0
    methods = {"unconstrained": 0, "lemke": 0, "active-set": 0}
    for m in range(1, 9):
        for _ in range(1250):
            while True:
                zeta2, e, Q, R = _instance(rng, m)
                H = zeta2.T @ Q @ zeta2 + R
                if np.linalg.cond(H) <= 1e5:
                    break
            u_unc = np.linalg.solve(H, zeta2.T @ Q @ e)
            lo, hi = _bounds(rng, u_unc)
            u, res = solve_ioc_qp(zeta2, e, Q, R, lo, hi)
            methods[res.method] += 1
            A, b = _stacked(zeta2, e, Q, R)
            ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15, max_iter=2000).x
            fin = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)]])
            s = max(np.abs(ref).max(), np.abs(fin).max() if fin.size else 0.0, 1e-300)
            err = np.abs(u - ref).max() / s
            if not (err <= 1e-9 and np.all(u >= lo) and np.all(u <= hi)):
                wrong.append((m, err, res.method))
            n_inf += bool(np.any(~np.isfinite(lo)) or np.any(~np.isfinite(hi)))
            n_active += bool(np.any(u == lo) or np.any(u == hi))
            n_lcp_rows_lt_2m += int(np.isfinite(lo).sum() + np.isfinite(hi).sum()) < 2 * m
    N = 8 * 1250
    assert not wrong, wrong[:10]
    assert n_inf > 0.6 * N and n_active > 0.4 * N and n_lcp_rows_lt_2m > 0.6 * N
    assert methods["lemke"] > 0.4 * N, methods


def _nearly_fixed_case(rng):
    m = int(rng.integers(2, 7))
    zeta2 = rng.standard_normal((m, m))
    Q = _spd(rng, m, 10.0 ** rng.uniform(9, 12))
    R = 1e-3 * np.eye(m)
    e = rng.standard_normal(m)
    H = zeta2.T @ Q @ zeta2 + R
    u_unc = np.linalg.solve(H, zeta2.T @ Q @ e)
    c = np.abs(u_unc).max()
    lo = u_unc + c * rng.uniform(-1.0, 1.0, m)
    hi = lo + c * 10.0 ** rng.uniform(-12, 0, m)
    return zeta2, e, Q, R, lo, hi, H


def test_ray_on_feasible_ioc_lcps_is_not_reported_as_infeasible():
    """The reported cases: nearly fixed inputs (bound widths down to 1e-12 of the input
    scale) and cond(H) up to ~1e13.  Plain Lemke ends on a secondary ray on some of these
    feasible LCPs; main raised LCPError(RAY_TERMINATION) from solve_ioc_qp.  Now the QP is
    solved (verified against BVLS by objective value and KKT), and Lemke told the LCP is
    feasible reports NUMERICAL_FAILURE, not a ray."""
    rng = np.random.default_rng(1)
    rays = 0
    for _ in range(2000):
        zeta2, e, Q, R, lo, hi, H = _nearly_fixed_case(rng)
        lcp = ioc_qp_to_lcp(zeta2, e, Q, R, lo, hi)
        raw = lemke(lcp.M, lcp.q)
        if raw.status is not LCPStatus.RAY_TERMINATION:
            continue
        rays += 1
        assert lemke(lcp.M, lcp.q, known_feasible=True).status is LCPStatus.NUMERICAL_FAILURE
        u, res = solve_ioc_qp(zeta2, e, Q, R, lo, hi)
        assert res.solved and np.all(u >= lo) and np.all(u <= hi)
        A, b = _stacked(zeta2, e, Q, R)
        ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15, max_iter=2000).x
        f, f_ref = np.sum((A @ u - b) ** 2), np.sum((A @ ref - b) ** 2)
        assert f <= f_ref * (1 + 1e-9) + 1e-12 * np.sum(b ** 2), (f, f_ref)
        g = H @ u - zeta2.T @ Q @ e                     # half gradient; KKT signs
        tol = 1e-9 * (np.abs(H) @ np.abs(u) + np.abs(zeta2.T @ Q @ e))
        free = (u > lo) & (u < hi)
        assert np.all(np.abs(g[free]) <= tol[free])
        assert np.all(g[(u == hi) & (lo < hi)] <= tol[(u == hi) & (lo < hi)])
        assert np.all(g[(u == lo) & (lo < hi)] >= -tol[(u == lo) & (lo < hi)])
    assert rays >= 3       # the reported class is really exercised (5 in 2000 at this seed)


# --------------------------------------------------------------------------- small LCPs
def _enumerate(M, q, tol=1e-9):
    return enumerate_lcp(M, q, lambda Maa: abs(np.linalg.det(Maa)) < 1e-12 * max(1.0, np.abs(Maa).max()) ** len(Maa),
                         tol)


def _check_solution(M, q, res):
    assert res.solved
    assert np.all(res.z >= 0) and np.all(res.w >= 0) and np.all(res.z * res.w == 0)
    scale = np.abs(M).sum(axis=1).max() * np.abs(res.z).max() + np.abs(q).max()
    assert np.abs(res.w - (M @ res.z + q)).max() <= 1e-12 * scale


@pytest.mark.parametrize("kind", ["P", "PSD"])
def test_small_lcps_against_enumeration(kind):
    """1500 random P-matrix LCPs (unique solution: must equal the enumerated one) and
    1500 random PSD LCPs (feasible by construction: any solution is correct, checked
    by complementarity; w'z = 0 with w = M z + q)."""
    rng = np.random.default_rng(77 if kind == "P" else 78)
    for _ in range(1500):
        n = int(rng.integers(1, 6))
        if kind == "P":
            A = rng.standard_normal((n, n))
            S = rng.standard_normal((n, n))
            M = A.T @ A + 0.1 * np.eye(n) + (S - S.T)
            q = rng.standard_normal(n)
            res = lemke(M, q)
            _check_solution(M, q, res)
            sols = _enumerate(M, q)
            assert len(sols) == 1
            np.testing.assert_allclose(res.z, sols[0], rtol=1e-8, atol=1e-9 * max(1, np.abs(sols[0]).max()))
        else:
            k = int(rng.integers(1, n + 1))
            B = rng.standard_normal((n, k))
            M = B @ B.T                              # PSD, rank k
            z0 = np.where(rng.random(n) < 0.5, rng.uniform(0, 1, n), 0.0)
            w0 = np.where(z0 > 0, 0.0, rng.uniform(0, 1, n))
            q = w0 - M @ z0                          # (z0, w0) solves it: feasible
            res = lemke(M, q, known_feasible=True)
            _check_solution(M, q, res)
            # PSD: all solutions share w (and M z); compare with the planted one
            np.testing.assert_allclose(res.w, w0, atol=1e-9 * (1 + np.abs(q).max()))
