"""Tests of Lemke's algorithm (sioc/csrc/lemke.c) and the IOC box QP -> LCP map.

Reference solutions come from independent methods: scipy's bounded least
squares (BVLS) for the IOC quadratic programs and brute-force enumeration of
all 2^n complementary bases for small LCPs.
"""
from __future__ import annotations

import ctypes
import itertools

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from sioc import lcp as lcpmod
from sioc.errors import LCPError, OptionsError, ShapeError
from sioc.lcp import (IOCLCP, LCPResult, LCPStatus, ioc_qp_to_lcp, lemke,
                      solve_ioc_qp)
from sioc.testing import enumerate_lcp

DEFAULT_LIMIT = lambda n: 50 * (n + 1) + 100  # noqa: E731 - documented C default


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------
def assert_lcp_solution(M, q, res: LCPResult, rtol=1e-12):
    """z >= 0, w >= 0, z_i w_i = 0 exactly, and w = M z + q to rounding.

    The residual is measured normwise relative to the size of the terms that
    make it up, ``|M|_inf |z|_inf + |q|_inf``, i.e. a backward-error
    criterion: the final basic solution comes from one partial-pivoting solve
    of order n <= 12, whose normwise backward error is a small multiple of
    machine epsilon (2.2e-16), far below rtol = 1e-12.
    """
    M = np.asarray(M, float)
    q = np.asarray(q, float)
    assert res.solved, res.status
    assert np.all(res.z >= 0.0) and np.all(res.w >= 0.0)
    assert np.all(res.z * res.w == 0.0)
    scale = np.abs(M).sum(axis=1).max() * np.abs(res.z).max() + np.abs(q).max()
    resid = np.abs(res.w - (M @ res.z + q)).max()
    assert resid <= rtol * scale, resid / scale




def naive_lemke(M, q, max_pivots, tie_rule):
    """Textbook Lemke with a NON-lexicographic tie break (for cycling demos).

    Ties in the minimum ratio are broken by the first (``tie_rule='first'``)
    or last row index (z0 preferred when it ties).  Exact arithmetic is not
    needed: the instances used are small integer problems.
    Returns 'solved', 'ray' or 'limit'.
    """
    n = len(q)
    T = np.hstack([np.eye(n), -M, -np.ones((n, 1)), q[:, None]]).astype(float)
    basis = list(range(n))
    r, entering = int(np.argmin(q)), 2 * n
    for p in range(max_pivots):
        col = T[:, entering]
        if p > 0:
            cand = [i for i in range(n) if col[i] > 1e-9]
            if not cand:
                return "ray"
            ratios = [T[i, -1] / col[i] for i in cand]
            rmin = min(ratios)
            ties = [i for i, rt in zip(cand, ratios) if rt <= rmin + 1e-9]
            z0 = [i for i in ties if basis[i] == 2 * n]
            r = z0[0] if z0 else (ties[0] if tie_rule == "first" else ties[-1])
        T[r] /= T[r, entering]
        for i in range(n):
            if i != r:
                T[i] -= T[i, entering] * T[r]
        leaving, basis[r] = basis[r], entering
        if leaving == 2 * n:
            return "solved"
        entering = leaving + n if leaving < n else leaving - n
    return "limit"


def random_spd(rng, k, cond):
    """Random SPD matrix with eigenvalues log-uniform in [1, cond]."""
    U, _ = np.linalg.qr(rng.standard_normal((k, k)))
    ev = cond ** rng.uniform(0.0, 1.0, k)
    return (U * ev) @ U.T


def random_ioc_qp(rng):
    """A random IOC box QP with controlled conditioning and random active sets.

    zeta2 has singular values in [1, 10] (times a random scale), Q and R are
    SPD with condition <= 100 and scales spanning 1e-2..1e12 (Q) and 1e-3..1e3
    (R); one case in five is the paper's Q = 1e12 I, R = I.  Hence
    cond(H) <= 1e4 (the condition number of a sum of SPD matrices is at most
    the largest of theirs).  Each bound pair is two sorted uniform draws in
    u_unc_i + c [-2, 2], c = |u_unc|_inf, so each component of the
    unconstrained minimiser violates its box with probability 1/2.
    """
    m = int(rng.integers(1, 7))
    r = int(rng.integers(m, 7))
    U, _ = np.linalg.qr(rng.standard_normal((r, r)))
    V, _ = np.linalg.qr(rng.standard_normal((m, m)))
    sv = rng.uniform(1.0, 10.0, m) * 10.0 ** rng.uniform(-2, 2)
    zeta2 = (U[:, :m] * sv) @ V.T
    if rng.random() < 0.2:
        Q = 1e12 * np.eye(r)
        R = np.eye(m)
    else:
        Q = 10.0 ** rng.uniform(-2, 12) * random_spd(rng, r, 100.0)
        R = 10.0 ** rng.uniform(-3, 3) * random_spd(rng, m, 100.0)
    e = 10.0 ** rng.uniform(-3, 3) * rng.standard_normal(r)
    H = zeta2.T @ Q @ zeta2 + R
    u_unc = np.linalg.solve(H, zeta2.T @ Q @ e)
    c = np.abs(u_unc).max()
    ab = np.sort(rng.uniform(-2.0, 2.0, (m, 2)), axis=1)
    u_min = u_unc + c * ab[:, 0]
    u_max = u_unc + c * ab[:, 1]
    return zeta2, e, Q, R, u_min, u_max


def bvls_reference(zeta2, e, Q, R, u_min, u_max):
    """Bounded least squares form of the QP: [L_Q^T zeta2; L_R^T] u ~ [L_Q^T e; 0].

    L_Q, L_R are Cholesky factors (Q = L_Q L_Q^T); any square root gives the
    same objective.  BVLS is an active-set method finishing with an exact
    least-squares solve on the free set, accurate to ~cond([..]) eps.
    """
    LQ = np.linalg.cholesky(0.5 * (Q + Q.T))
    LR = np.linalg.cholesky(0.5 * (R + R.T))
    A = np.vstack([LQ.T @ zeta2, LR.T])
    b = np.concatenate([LQ.T @ e, np.zeros(R.shape[0])])
    sol = lsq_linear(A, b, bounds=(u_min, u_max), method="bvls", tol=1e-15,
                     max_iter=1000)
    assert sol.success, sol.message
    return sol.x, sol.active_mask


# --------------------------------------------------------------------------
# IOC quadratic programs
# --------------------------------------------------------------------------
def test_ioc_lcp_structure_matches_paper():
    """M = [[K1,-K1],[-K1,K1]] PSD, K1 = H^{-1}/2, K2 = 2 K1 zeta2^T Q, q of eq. 50."""
    rng = np.random.default_rng(11)
    zeta2 = rng.standard_normal((4, 3))
    e = rng.standard_normal(4)
    Q = random_spd(rng, 4, 10.0)
    R = random_spd(rng, 3, 10.0)
    u_min, u_max = -np.ones(3), 2 * np.ones(3)
    out = ioc_qp_to_lcp(zeta2, e, Q, R, u_min, u_max)
    assert isinstance(out, IOCLCP)
    H = zeta2.T @ Q @ zeta2 + R
    np.testing.assert_allclose(out.K1, np.linalg.inv(H) / 2, rtol=1e-13, atol=0)
    np.testing.assert_allclose(out.K2, 2 * out.K1 @ zeta2.T @ Q, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.u_unc, out.K2 @ e, rtol=1e-12, atol=1e-15)
    K1 = out.K1
    np.testing.assert_array_equal(out.M, np.block([[K1, -K1], [-K1, K1]]))
    np.testing.assert_array_equal(out.q, np.concatenate([u_max - out.u_unc,
                                                         out.u_unc - u_min]))
    ev = np.linalg.eigvalsh(out.M)
    assert ev.min() > -1e-14 * ev.max()          # PSD
    assert np.sum(np.abs(ev) < 1e-12 * ev.max()) == 3   # rank m: singular


def test_random_ioc_qps_match_bvls():
    """3000 seeded IOC box QPs against scipy BVLS, plus KKT and LCP checks.

    Tolerance: |u - u_ref|_inf <= 1e-9 * s with s = max(|u_ref|_inf,
    |u_max - u_min|_inf), the magnitude of the data of the problem (a
    scale-free criterion: the QPs span many orders of magnitude in u, and an
    absolute floor such as max(1, |u|) would make the check vacuous for tiny
    u).  With cond(H) <= 1e4 the expected forward error of either method is
    ~cond(H) eps ~ 1e-12, three orders below the tolerance.
    """
    rng = np.random.default_rng(20240517)
    n_cases = 3000
    n_active_cases = 0
    n_all_active = 0
    n_none_active = 0
    n_paper = 0
    max_err = 0.0
    max_piv = 0
    for _ in range(n_cases):
        zeta2, e, Q, R, u_min, u_max = random_ioc_qp(rng)
        m = zeta2.shape[1]
        n_paper += bool(Q[0, 0] == 1e12 and np.count_nonzero(Q) == Q.shape[0])
        u, res = solve_ioc_qp(zeta2, e, Q, R, u_min, u_max)
        lcp = ioc_qp_to_lcp(zeta2, e, Q, R, u_min, u_max)
        assert_lcp_solution(lcp.M, lcp.q, res)
        assert res.z.shape == (2 * m,)
        max_piv = max(max_piv, res.pivots)

        u_ref, active = bvls_reference(zeta2, e, Q, R, u_min, u_max)
        s = max(np.abs(u_ref).max(), np.abs(u_max - u_min).max())
        err = np.abs(u - u_ref).max() / s
        max_err = max(max_err, err)
        assert err <= 1e-9, (err, m, Q[0, 0])
        assert np.all(u >= u_min) and np.all(u <= u_max)

        # KKT of the QP (independent of BVLS): g = H u - zeta2^T Q e is the half
        # gradient; g_i = 0 where free, <= 0 at an upper, >= 0 at a lower bound.
        ZQ = zeta2.T @ Q
        H = ZQ @ zeta2 + R
        g = H @ u - ZQ @ e
        gscale = np.abs(H) @ np.abs(u) + np.abs(ZQ) @ np.abs(e)
        gtol = 1e-9 * gscale
        upper = res.z[:m] > 0
        lower = res.z[m:] > 0
        free = ~(upper | lower)
        assert not np.any(upper & lower)
        assert np.all(np.abs(g[free]) <= gtol[free])
        assert np.all(g[upper] <= gtol[upper]) and np.all(g[lower] >= -gtol[lower])
        np.testing.assert_array_equal(u[upper], u_max[upper])
        np.testing.assert_array_equal(u[lower], u_min[lower])

        n_act = int(np.count_nonzero(active))
        n_active_cases += n_act > 0
        n_all_active += n_act == m
        n_none_active += n_act == 0
    # the bound construction must actually exercise the constraints
    assert n_active_cases >= 0.5 * n_cases, n_active_cases
    assert n_all_active >= 0.1 * n_cases, n_all_active
    assert n_none_active >= 0.02 * n_cases, n_none_active
    assert n_paper >= 0.1 * n_cases
    assert max_err <= 1e-9
    assert max_piv <= 4 * 12, max_piv


def test_ioc_paper_scale_q1e12():
    """Paper setting Q = 1e12 I3, R = I2: heavily saturated inputs are exact."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        zeta2 = rng.standard_normal((3, 2)) * 1e-3
        e = rng.standard_normal(3) * 1e-2
        u_min, u_max = np.array([-5.0, -2.0]), np.array([5.0, 2.0])
        u, res = solve_ioc_qp(zeta2, e, 1e12 * np.eye(3), np.eye(2), u_min, u_max)
        u_ref, _ = bvls_reference(zeta2, e, 1e12 * np.eye(3), np.eye(2), u_min, u_max)
        # tolerance relative to the bound width max|u_max - u_min| = 10
        assert np.abs(u - u_ref).max() <= 1e-9 * np.abs(u_max - u_min).max()
        assert res.solved


def test_ioc_fixed_inputs_and_bounds_at_unconstrained_optimum():
    """Degenerate IOC LCPs: u_min == u_max for some inputs (ties q_i = -q_{i+m})
    and bounds exactly at u_unc (q_i = 0).  Must solve without cycling."""
    rng = np.random.default_rng(5)
    for trial in range(300):
        m = int(rng.integers(2, 7))
        r = int(rng.integers(m, 7))
        zeta2 = rng.standard_normal((r, m)) + 2 * np.eye(r, m)
        e = rng.standard_normal(r)
        Q = random_spd(rng, r, 10.0) * 10.0 ** rng.uniform(0, 12)
        R = random_spd(rng, m, 10.0)
        u_unc = ioc_qp_to_lcp(zeta2, e, Q, R, -np.ones(m), np.ones(m)).u_unc
        c = np.abs(u_unc).max()
        u_min = u_unc - c * rng.uniform(0.0, 1.0, m)
        u_max = u_unc + c * rng.uniform(0.0, 1.0, m)
        kind = rng.integers(0, 3, m)          # 0: normal, 1: fixed, 2: bound at u_unc
        fixed = kind == 1
        fixval = u_unc[fixed] + c * rng.uniform(-1.0, 1.0, fixed.sum())
        u_min[fixed] = u_max[fixed] = fixval
        at = kind == 2
        side = rng.random(m) < 0.5
        u_max[at & side] = u_unc[at & side]
        u_min[at & ~side] = u_unc[at & ~side]
        if trial % 7 == 0:                    # everything fixed
            u_min = u_max = u_unc + c * rng.uniform(-1.0, 1.0, m)
            fixed = np.ones(m, bool)
        u, res = solve_ioc_qp(zeta2, e, Q, R, u_min, u_max)
        lcp = ioc_qp_to_lcp(zeta2, e, Q, R, u_min, u_max)
        assert_lcp_solution(lcp.M, lcp.q, res)
        assert res.pivots <= 4 * 2 * m
        np.testing.assert_array_equal(u[fixed], u_min[fixed])
        # reference: eliminate fixed inputs, BVLS on the rest
        if (~fixed).any():
            ef = e - zeta2[:, fixed] @ u_min[fixed]
            R_ff = R[np.ix_(~fixed, ~fixed)]
            # cross term of R between free and fixed inputs enters linearly:
            # u^T R u = uf^T Rff uf + 2 uf^T Rfx ux + const  ->  shift by Rff^{-1} Rfx ux
            shift = np.linalg.solve(R_ff, R[np.ix_(~fixed, fixed)] @ u_min[fixed])
            # minimise |LQ^T(ef - Z uf)|^2 + |LR^T(uf + shift)|^2
            LQ = np.linalg.cholesky(Q)
            LR = np.linalg.cholesky(R_ff)
            A = np.vstack([LQ.T @ zeta2[:, ~fixed], LR.T])
            b = np.concatenate([LQ.T @ ef, -LR.T @ shift])
            ref = lsq_linear(A, b, bounds=(u_min[~fixed], u_max[~fixed]),
                             method="bvls", tol=1e-15).x
            # scale as in test_random_ioc_qps_match_bvls; c = |u_unc|_inf is
            # the input scale of the problem (bound widths may be zero here)
            s = max(np.abs(ref).max(), np.abs(u_max - u_min).max(), c)
            assert np.abs(u[~fixed] - ref).max() <= 1e-9 * s


# --------------------------------------------------------------------------
# brute-force enumeration
# --------------------------------------------------------------------------
def _p_matrix(rng, n):
    if rng.random() < 0.5:          # strictly row diagonally dominant, positive diagonal
        M = rng.uniform(-1.0, 1.0, (n, n))
        np.fill_diagonal(M, 0.0)
        M[np.diag_indices(n)] = np.abs(M).sum(axis=1) + rng.uniform(0.1, 1.0, n)
    else:                           # nonsymmetric positive definite
        A = rng.standard_normal((n, n))
        S = rng.standard_normal((n, n))
        M = A.T @ A + 0.1 * np.eye(n) + (S - S.T)
    return M


def test_p_matrix_lcps_match_enumeration():
    """P-matrix LCPs have a unique solution: Lemke's z must equal it."""
    rng = np.random.default_rng(7)
    for _ in range(400):
        n = int(rng.integers(1, 7))
        M = _p_matrix(rng, n)
        # sanity: all principal minors positive
        for k in range(1, n + 1):
            for a in itertools.combinations(range(n), k):
                assert np.linalg.det(M[np.ix_(a, a)]) > 0
        q = rng.standard_normal(n)
        sols = enumerate_lcp(M, q, singular=lambda A: False)
        assert len(sols) == 1
        res = lemke(M, q)
        assert_lcp_solution(M, q, res)
        z_ref = sols[0]
        # data are O(1) and well conditioned (minors bounded away from 0)
        np.testing.assert_allclose(res.z, z_ref, rtol=0, atol=1e-10 * max(1.0, np.abs(z_ref).max()))


def test_psd_lcps_match_enumeration():
    """PSD (possibly singular) LCPs: solvable <=> some complementary basis is a
    solution; Lemke solves exactly the solvable ones and ray-terminates on the
    others (for PSD M a secondary ray proves infeasibility)."""
    rng = np.random.default_rng(8)
    n_solved = n_ray = n_singular = 0
    for _ in range(600):
        n = int(rng.integers(1, 7))
        k = int(rng.integers(1, n + 1))
        B = rng.integers(-2, 3, (n, k))
        M = (B @ B.T).astype(float)
        if rng.random() < 0.5:      # add an integer skew part: still PSD
            S = rng.integers(-2, 3, (n, n))
            M = M + (S - S.T)
        n_singular += np.linalg.matrix_rank(M) < n
        q = rng.standard_normal(n)
        # M is integer, so every principal minor is an integer: exact test
        sols = enumerate_lcp(M, q, singular=lambda A: abs(np.linalg.det(A)) < 0.5)
        res = lemke(M, q)
        if sols:
            assert_lcp_solution(M, q, res)
            n_solved += 1
            # Lemke ends at a nonsingular complementary basis, so its point is
            # one of the enumerated solutions
            zs = max(1.0, np.abs(res.z).max())
            assert min(np.abs(s - res.z).max() for s in sols) <= 1e-10 * zs
        else:
            assert res.status is LCPStatus.RAY_TERMINATION
            n_ray += 1
        assert res.pivots < DEFAULT_LIMIT(n) // 10
    assert n_solved >= 100 and n_ray >= 30 and n_singular >= 100, (n_solved, n_ray, n_singular)


# --------------------------------------------------------------------------
# degeneracy and cycling
# --------------------------------------------------------------------------
# Instances on which Lemke with a plain minimum-ratio test cycles when ties are
# broken by row index (found by a seeded search over small integer LCPs of the
# form A A^T + S - S^T; the test below re-demonstrates the cycling).  All are
# PSD, so a solution exists whenever the LCP is feasible, and the
# lexicographic rule must find it.  (A build of lemke.c with the lexicographic
# levels replaced by "first tying row" / "last tying row" was checked to hit
# the pivot limit on the first / third instance.)
CYCLING = [
    # (M, q, tie rule that cycles)
    (np.array([[0, 1, -1], [-1, 0, 2], [1, -2, 1]], float), np.array([-1.0, -1, -1]), "first"),
    (np.array([[1, 1, -2, 2], [1, 1, 0, 0], [2, 0, 0, -1], [0, 2, 1, 1]], float),
     np.array([-1.0, -1, -1, -1]), "last"),
    (np.array([[1, 0, -1, 3], [2, 1, -1, -1], [-1, -1, 2, -3], [-1, 3, -1, 2]], float),
     np.array([-1.0, -1, 0, -1]), "last"),
]


@pytest.mark.parametrize("M,q,tie", CYCLING)
def test_cycling_prone_instances(M, q, tie):
    assert naive_lemke(M, q, max_pivots=500, tie_rule=tie) == "limit"   # it cycles
    sym = 0.5 * (M + M.T)
    assert np.linalg.eigvalsh(sym).min() >= -1e-12                     # PSD
    res = lemke(M, q)
    assert_lcp_solution(M, q, res)
    assert res.pivots <= 2 * len(q) + 2
    # Lemke's point is one of the complementary basic solutions
    sols = enumerate_lcp(M, q, singular=lambda A: abs(np.linalg.det(A)) < 0.5)
    assert any(np.allclose(s, res.z, rtol=0, atol=1e-12) for s in sols)


def test_textbook_degenerate_instances():
    cases = [
        # q with ties, M = I + ones (a P-matrix): z = (1/4)(1, 1, 1), w = 0
        (np.eye(3) + np.ones((3, 3)), np.array([-1.0, -1, -1]), np.full(3, 0.25)),
        # q with zeros and ties, M = I: z = max(-q, 0)
        (np.eye(4), np.array([0.0, -1, 0, -1]), np.array([0.0, 1, 0, 1])),
        # degenerate example [[2,1],[0,2]], q = (-1,-2): z = (0,1) and w = 0
        (np.array([[2.0, 1], [0, 2]]), np.array([-1.0, -2]), np.array([0.0, 1])),
        # singular IOC structure with K = 1: u_unc = 2, u_min = u_max = 1, so
        # beta_upper - beta_lower = K^-1 (u_unc - u) = 1
        (np.array([[1.0, -1], [-1, 1]]), np.array([-1.0, 1]), np.array([1.0, 0])),
        # IOC structure, K = [[2,1],[1,2]], both inputs fixed (u_min = u_max),
        # the second exactly at u_unc (q has zeros and q_i = -q_{i+m}):
        # beta_u - beta_l = K^-1 (1, 0) = (2/3, -1/3)
        (np.block([[np.array([[2.0, 1], [1, 2]]), -np.array([[2.0, 1], [1, 2]])],
                   [-np.array([[2.0, 1], [1, 2]]), np.array([[2.0, 1], [1, 2]])]]),
         np.array([-1.0, 0, 1, 0]), np.array([2 / 3, 0, 0, 1 / 3])),
        # all-equal q with a singular all-ones PSD matrix: z with sum 1 works
        (np.ones((4, 4)), -np.ones(4), None),
        # zero matrix with q >= 0 except ties at zero -> trivial
        (np.zeros((3, 3)), np.zeros(3), np.zeros(3)),
    ]
    for M, q, z_expected in cases:
        res = lemke(M, q)
        assert_lcp_solution(M, q, res)
        assert res.pivots <= 2 * len(q) + 2, res.pivots
        if z_expected is not None:
            np.testing.assert_allclose(res.z, z_expected, rtol=0, atol=1e-14)


def test_random_degenerate_integer_lcps():
    """Many integer PSD / IOC-structured LCPs with q in {-1, 0, 1}: heavy ties.
    Every one either solves (matching enumeration) or ray-terminates when the
    enumeration proves infeasibility; never near the pivot limit."""
    rng = np.random.default_rng(9)
    n_solved = 0
    for trial in range(1500):
        if trial % 2:
            m = int(rng.integers(1, 4))
            B = rng.integers(-1, 2, (m, m))
            K = (B @ B.T).astype(float)
            M = np.block([[K, -K], [-K, K]])
        else:
            n = int(rng.integers(1, 7))
            B = rng.integers(-1, 2, (n, int(rng.integers(1, n + 1))))
            S = rng.integers(-1, 2, (n, n))
            M = (B @ B.T + S - S.T).astype(float)
        n = M.shape[0]
        q = rng.integers(-1, 2, n).astype(float)
        res = lemke(M, q)
        sols = enumerate_lcp(M, q, singular=lambda A: abs(np.linalg.det(A)) < 0.5, tol=1e-12)
        if sols:
            assert_lcp_solution(M, q, res)
            assert res.pivots <= 3 * n + 2, (res.pivots, n)
            n_solved += 1
        else:
            # a ray is confirmed by two restarts (lemke.c), each as short
            assert res.status is LCPStatus.RAY_TERMINATION
            assert res.pivots <= 3 * (3 * n + 2), (res.pivots, n)
    assert n_solved >= 800, n_solved


def test_scale_invariance():
    """Scaling M (as IOC does with Q ~ 1e12) or q does not change the pivots."""
    rng = np.random.default_rng(10)
    for _ in range(100):
        n = int(rng.integers(2, 7))
        M = _p_matrix(rng, n)
        q = rng.standard_normal(n)
        base = lemke(M, q)
        for sM, sq in [(1e-12, 1.0), (1e12, 1.0), (1.0, 1e-9), (1e-12, 1e6)]:
            res = lemke(sM * M, sq * q)
            assert res.pivots == base.pivots
            np.testing.assert_allclose(res.z, base.z * sq / sM, rtol=1e-10,
                                       atol=1e-12 * np.abs(base.z).max() * sq / sM)


# --------------------------------------------------------------------------
# termination paths
# --------------------------------------------------------------------------
@pytest.mark.parametrize("M,q", [
    (np.array([[-1.0]]), np.array([-1.0])),                   # w = -z - 1 < 0
    (np.array([[0.0, -1], [1, 0]]), np.array([-1.0, 1])),     # w1 = -z2 - 1 < 0
    (np.array([[0.0, -1], [1, 0]]), np.array([-1.0, -1])),
    (np.array([[1.0, -1], [-1, 1]]), np.array([-1.0, -1])),   # IOC structure, u_min > u_max
])
def test_ray_termination_on_infeasible(M, q):
    # each instance is infeasible: no nonnegative z with M z + q >= 0
    assert not enumerate_lcp(M, q, singular=lambda A: abs(np.linalg.det(A)) < 0.5)
    res = lemke(M, q)
    assert res.status is LCPStatus.RAY_TERMINATION
    assert not res.solved
    assert 1 <= res.pivots <= 3 * 4   # up to three attempts (see lemke.c)


def test_pivot_limit():
    M = np.eye(3) + np.ones((3, 3))
    q = np.array([-1.0, -2.0, -3.0])
    full = lemke(M, q)
    assert full.solved and full.pivots > 1
    res = lemke(M, q, max_pivots=1)
    assert res.status is LCPStatus.PIVOT_LIMIT and not res.solved
    assert res.pivots == 1
    res2 = lemke(M, q, max_pivots=full.pivots)
    assert res2.solved and res2.pivots == full.pivots
    if full.pivots > 2:
        assert lemke(M, q, max_pivots=full.pivots - 1).status is LCPStatus.PIVOT_LIMIT


def test_solve_ioc_qp_pivot_limit_falls_back_to_verified_active_set():
    """Lemke stopped by its pivot limit: the verified active-set fallback still returns the
    exact saturated optimum (the QP is feasible, so a pivot limit is no reason to fail)."""
    zeta2 = np.eye(2)
    e = np.array([10.0, -10.0])
    u1, res1 = solve_ioc_qp(zeta2, e, np.eye(2), np.eye(2), -np.ones(2), np.ones(2), max_pivots=1)
    assert res1.method == "active-set" and res1.solved
    u, res = solve_ioc_qp(zeta2, e, np.eye(2), np.eye(2), -np.ones(2), np.ones(2))
    assert res.method == "lemke"
    np.testing.assert_array_equal(u, [1.0, -1.0])   # u_unc = (5, -5) saturates
    np.testing.assert_array_equal(u1, u)


@pytest.mark.parametrize("q", [np.zeros(3), np.array([1.0, 0.0, 2.0]), np.array([3.0])])
def test_trivial_q_nonnegative(q):
    n = len(q)
    M = -np.ones((n, n))          # would be hard otherwise; must not matter
    res = lemke(M, q)
    assert res.solved and res.pivots == 0
    np.testing.assert_array_equal(res.z, np.zeros(n))
    np.testing.assert_array_equal(res.w, q)


def test_unconstrained_ioc_inside_box_is_trivial():
    rng = np.random.default_rng(1)
    zeta2 = rng.standard_normal((3, 2))
    e = rng.standard_normal(3)
    lcp = ioc_qp_to_lcp(zeta2, e, np.eye(3), np.eye(2), -1e3 * np.ones(2), 1e3 * np.ones(2))
    u, res = solve_ioc_qp(zeta2, e, np.eye(3), np.eye(2), -1e3 * np.ones(2), 1e3 * np.ones(2))
    assert res.pivots == 0 and res.method == "unconstrained"
    # u_unc by the C Cholesky solve vs scipy's: the same to rounding (cond(H) ~ 10)
    np.testing.assert_allclose(u, lcp.u_unc, rtol=1e-14, atol=0)


# --------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------
def test_bad_shapes_and_values():
    with pytest.raises(ShapeError, match=r"M must have shape \(n, n\).*got \(3, 2\)"):
        lemke(np.ones((3, 2)), np.ones(3))
    with pytest.raises(ShapeError, match=r"got \(3,\)"):
        lemke(np.ones(3), np.ones(3))
    with pytest.raises(ShapeError, match=r"got \(0, 0\)"):
        lemke(np.ones((0, 0)), np.ones(0))
    with pytest.raises(ShapeError, match=r"q must have shape \(2,\), got \(3,\)"):
        lemke(np.eye(2), np.ones(3))
    with pytest.raises(ShapeError, match="finite"):
        lemke(np.array([[1.0, np.nan], [0, 1]]), -np.ones(2))
    with pytest.raises(ShapeError, match="finite"):
        lemke(np.eye(2), np.array([-1.0, np.inf]))
    z2 = np.ones((3, 2))
    with pytest.raises(ShapeError, match="e must have shape"):
        solve_ioc_qp(z2, np.ones(2), np.eye(3), np.eye(2), -np.ones(2), np.ones(2))
    with pytest.raises(ShapeError, match="Q_hat"):
        solve_ioc_qp(z2, np.ones(3), np.eye(2), np.eye(2), -np.ones(2), np.ones(2))
    with pytest.raises(ShapeError, match="R_hat"):
        solve_ioc_qp(z2, np.ones(3), np.eye(3), np.eye(3), -np.ones(2), np.ones(2))
    with pytest.raises(ShapeError, match="u_max"):
        solve_ioc_qp(z2, np.ones(3), np.eye(3), np.eye(2), -np.ones(2), np.ones(3))
    with pytest.raises(ShapeError, match="zeta2"):
        solve_ioc_qp(np.ones(3), np.ones(3), np.eye(3), np.eye(2), -np.ones(2), np.ones(2))
    with pytest.raises(ShapeError, match="finite"):
        solve_ioc_qp(z2, np.array([1.0, np.nan, 0]), np.eye(3), np.eye(2),
                     -np.ones(2), np.ones(2))
    assert issubclass(ShapeError, ValueError)


def test_bounds_order_and_weights():
    z2 = np.ones((3, 2))
    with pytest.raises(OptionsError, match="u_min must not exceed u_max: input 1"):
        solve_ioc_qp(z2, np.ones(3), np.eye(3), np.eye(2), [-1.0, 2.0], [1.0, 1.0])
    with pytest.raises(OptionsError, match="u_min"):
        ioc_qp_to_lcp(z2, np.ones(3), np.eye(3), np.eye(2), [0.0, 0.0], [-1e-300, 1.0])
    with pytest.raises(OptionsError, match="positive definite"):
        # zeta2 of rank 1 and R = 0: H singular
        solve_ioc_qp(z2, np.ones(3), np.eye(3), np.zeros((2, 2)), -np.ones(2), np.ones(2))


def test_c_entry_point_rejects_invalid_input():
    lib = lcpmod._library()
    assert lib.work_size(4) >= 4 * 4 and lib.iwork_size(4) >= 4
    rc, z, w, piv = lib.lemke(np.array([[1.0, np.nan], [0, 1]]), np.array([-1.0, -1.0]))
    assert rc == 3 and piv == 0
    assert lib.lemke(np.eye(2), np.array([-1.0, np.inf]))[0] == 3
    rc, z, w, piv = lib.lemke(np.eye(2), np.array([-1.0, -2.0]))
    assert rc == 0
    np.testing.assert_array_equal(z, [1.0, 2.0])
    np.testing.assert_array_equal(w, [0.0, 0.0])
    assert piv == 3
    # the typed binder refuses arrays of the wrong shape or dtype before C sees them
    with pytest.raises(ShapeError):
        lib.lemke(np.eye(3), np.array([-1.0, -2.0]))
    with pytest.raises(ctypes.ArgumentError):
        lib._lemke(2, np.eye(2, dtype=np.float32, order="F"), np.zeros(2), np.zeros(2),
                   np.zeros(2), 0, np.zeros(16), np.zeros(8, dtype=np.intc),
                   np.zeros(1, dtype=np.intc))
