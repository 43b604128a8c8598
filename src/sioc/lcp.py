"""Linear complementarity problems and the input-saturated IOC quadratic program.

The instantaneous optimal control (IOC) step of the paper, eq. (37), is a
box-constrained quadratic program in the inputs ``u``.  Following eqs. (41)-(50)
the box constraints are handled with Lagrange multipliers, which turns the
program into a standard linear complementarity problem (LCP)

.. math::  w = M z + q, \\quad w \\ge 0, \\quad z \\ge 0, \\quad z^T w = 0,

solved by Lemke's complementary pivoting algorithm (C implementation in
``sioc/csrc/lemke.c``, lexicographic ratio test, so degenerate problems do not
cycle).

Functions
---------
lemke
    Solve a standard LCP.
ioc_qp_to_lcp
    Build the LCP of eqs. (48)-(50) for an IOC box QP.
solve_ioc_qp
    Solve an IOC box QP through its LCP.
solve_qp_rows
    The IOC QP with general rows besides the box (the joint limits of
    :mod:`sioc.controllers.limits`), as the controller solves it.
"""
from __future__ import annotations

import enum
import threading
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .compiled.cbuild import build_library, core_source
from .errors import LCPError, OptionsError, ShapeError

__all__ = ["LCPStatus", "LCPResult", "IOCLCP", "QPRowsResult", "lemke", "ioc_qp_to_lcp", "solve_ioc_qp",
           "solve_qp_rows"]


class LCPStatus(enum.Enum):
    """Outcome of Lemke's algorithm."""

    SOLVED = 0
    """A complementary solution was found."""
    RAY_TERMINATION = 1
    """Lemke ended on a secondary ray.  In exact arithmetic, for copositive-plus ``M``
    (e.g. PSD) this proves the LCP infeasible; in floating point it also happens on
    feasible but ill-conditioned problems, so it proves nothing by itself.  Callers that
    know their LCP is feasible (pass ``known_feasible=True``; the IOC solvers always do)
    get :attr:`NUMERICAL_FAILURE` instead."""
    PIVOT_LIMIT = 2
    """The pivot limit was reached before termination."""
    NUMERICAL_FAILURE = 4
    """No solution passing the accuracy check was found (normwise backward error
    <= 1e-9 for :func:`lemke`; the KKT check for :func:`solve_ioc_qp`), although
    one may exist: a numerical failure on an ill-conditioned or knife-edge
    problem, never a proof of infeasibility."""


@dataclass(frozen=True)
class LCPResult:
    """Result of :func:`lemke`.

    Attributes
    ----------
    z : ndarray, shape (n,)
        The complementary variable ``z``.  Only meaningful when :attr:`solved`.
    w : ndarray, shape (n,)
        The slack ``w = M z + q``.  Only meaningful when :attr:`solved`.
    pivots : int
        Number of pivots performed (0 when ``q >= 0``).
    status : LCPStatus
        How the algorithm ended.
    method : str
        ``"lemke"``; for :func:`solve_ioc_qp` also ``"unconstrained"`` (u_unc feasible,
        no pivots) or ``"active-set"`` (Lemke's answer failed the KKT check and the
        verified primal active-set fallback of ``csrc/iocqp.c`` solved the QP; z then
        holds that solution's multipliers).
    """

    z: np.ndarray
    w: np.ndarray
    pivots: int
    status: LCPStatus
    method: str = "lemke"

    @property
    def solved(self) -> bool:
        """True when :attr:`status` is :attr:`LCPStatus.SOLVED`."""
        return self.status is LCPStatus.SOLVED


@dataclass(frozen=True)
class IOCLCP:
    """The LCP of an IOC box QP, eqs. (45)-(50), over the finite bounds only.

    Row j belongs to input ``rows[j]`` and its upper (``signs[j] = +1``) or lower
    (``-1``) bound; upper-bound rows come first.  With all 2m bounds finite this is
    exactly the paper's LCP.  Infinite bounds never become active and get no row
    (a huge finite stand-in would spoil the relative tolerances of Lemke's method).

    Attributes
    ----------
    M : ndarray, shape (L, L), L <= 2m
        ``M_jk = s_j s_k K1[a_j, a_k]``; for all-finite bounds ``[[K1, -K1], [-K1, K1]]``
        (symmetric positive semidefinite).
    q : ndarray, shape (L,)
        ``q_j = s_j (b_j - u_unc[a_j])``; for all-finite bounds
        ``[u_max - u_unc; u_unc - u_min]``.
    K1 : ndarray, shape (m, m)
        ``H^{-1} / 2`` with ``H = zeta2^T Q zeta2 + R``.
    K2 : ndarray, shape (m, r)
        ``2 K1 zeta2^T Q``.
    u_unc : ndarray, shape (m,)
        Unconstrained minimiser ``K2 e``.
    rows : ndarray of int, shape (L,)
        Input index a_j of each row.
    signs : ndarray of float, shape (L,)
        +1 for an upper-bound row, -1 for a lower-bound row.
    """

    M: np.ndarray
    q: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    u_unc: np.ndarray
    rows: np.ndarray
    signs: np.ndarray


_LIB = None
_LIB_LOCK = threading.Lock()


def _library():
    """The compiled Lemke + IOC-QP library, typed by :class:`sioc.compiled.binder.LCPLibrary`
    (built on first use, then cached)."""
    global _LIB
    if _LIB is None:
        with _LIB_LOCK:
            if _LIB is None:
                from .compiled.binder import LCPLibrary
                lib = build_library({"lcp.c": '#include "lemke.inc"\n#include "iocqp.inc"\n',
                                     "lemke.inc": core_source("lemke.c"),
                                     "iocqp.inc": core_source("iocqp.c")}, "sioc_lcp")
                _LIB = LCPLibrary(lib)
    return _LIB


def _floats(name: str, a) -> np.ndarray:
    """``a`` as a float array, or a ShapeError naming ``name`` (strings, ragged lists...)."""
    try:
        return np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"{name} must be an array of numbers, got {type(a).__name__} "
                         f"{str(a)[:60]!r}") from None


def _pivot_cap(max_pivots) -> int:
    """``max_pivots`` as a C int (<= 0: the default limit), or an OptionsError."""
    if (not isinstance(max_pivots, (int, np.integer)) or isinstance(max_pivots, (bool, np.bool_))
            or not -2 ** 31 <= max_pivots <= 2 ** 31 - 1):
        raise OptionsError(f"max_pivots must be an integer in [-2**31, 2**31 - 1] "
                           f"(<= 0: default limit), got {max_pivots!r}")
    return int(max_pivots)


def _as_matrix(name: str, a, shape: tuple[int, int] | None = None) -> np.ndarray:
    arr = _floats(name, a)
    if arr.ndim != 2 or (shape is not None and arr.shape != shape):
        want = "(rows, cols)" if shape is None else str(shape)
        raise ShapeError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} must be finite, got non-finite entries")
    return arr


def _as_vector(name: str, a, n: int) -> np.ndarray:
    arr = _floats(name, a)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} must be finite, got non-finite entries")
    return arr


def lemke(M, q, *, max_pivots: int = 0, known_feasible: bool = False) -> LCPResult:
    """Solve the standard LCP ``w = M z + q, w >= 0, z >= 0, z^T w = 0``.

    Lemke's complementary pivoting method with covering vector ``e = 1`` and a
    lexicographic minimum-ratio test.  It terminates with a solution for
    P-matrices and, whenever the LCP is feasible, for positive semidefinite
    ``M``; for PSD ``M`` a ray termination proves infeasibility.

    Parameters
    ----------
    M : array_like, shape (n, n)
        Matrix of the LCP.
    q : array_like, shape (n,)
        Constant vector of the LCP.
    max_pivots : int, optional
        Pivot limit; ``<= 0`` selects the default ``50 (n + 1) + 100``.  It
        bounds the total over the (rare) restarts the C code makes after a
        ray or an inaccurate result (see ``sioc/csrc/lemke.c``).
    known_feasible : bool, optional
        The caller knows the LCP has a solution: a ray is then reported as
        :attr:`LCPStatus.NUMERICAL_FAILURE`.

    Returns
    -------
    LCPResult
        ``z`` and ``w`` of shape (n,), the pivot count and the status.  When
        solved, ``z >= 0``, ``w >= 0`` and ``z_i w_i = 0`` hold exactly, and
        the normwise backward error ``|w - (M z + q)|_inf / (|M|_inf
        |z|_inf + |q|_inf)`` is at most 1e-9 (normally at rounding level).

    Raises
    ------
    ShapeError
        If ``M`` is not square (n, n) with n >= 1, ``q`` is not of shape (n,),
        or either has non-finite entries.
    """
    M = _floats("M", M)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ShapeError(f"M must have shape (n, n), got {M.shape}")
    if M.shape[0] == 0:
        raise ShapeError(f"M must have shape (n, n) with n >= 1, got {M.shape}")
    n = M.shape[0]
    M = _as_matrix("M", M)
    q = _as_vector("q", q, n)
    rc, z, w, piv = _library().lemke(M, q, _pivot_cap(max_pivots))
    if rc == 3:  # pragma: no cover - inputs were validated above
        raise ShapeError("sioc_lemke rejected its input (non-finite or empty)")
    status = LCPStatus(rc)
    if known_feasible and status is LCPStatus.RAY_TERMINATION:
        status = LCPStatus.NUMERICAL_FAILURE
    return LCPResult(z=z, w=w, pivots=piv, status=status)


def _as_bounds(u_min, u_max, m):
    lo = _floats("u_min", u_min)
    hi = _floats("u_max", u_max)
    for name, a in (("u_min", lo), ("u_max", hi)):
        if a.shape != (m,):
            raise ShapeError(f"{name} must have shape ({m},), got {a.shape}")
        if np.any(np.isnan(a)):
            raise ShapeError(f"{name} must not contain NaN")
    if np.any(lo == np.inf) or np.any(hi == -np.inf):
        raise OptionsError("u_min must be < +inf and u_max > -inf (an input bounded by an "
                           "infinite value on the wrong side has no admissible value)")
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        i = int(bad[0])
        raise OptionsError(f"u_min must not exceed u_max: input {i} has u_min = "
                           f"{lo[i]!r} > u_max = {hi[i]!r}")
    return lo, hi


def _qp_data(zeta2, e, Q_hat, R_hat):
    zeta2 = _as_matrix("zeta2", zeta2)
    r, m = zeta2.shape
    if m == 0 or r == 0:
        raise ShapeError(f"zeta2 must have shape (r, m) with r, m >= 1, got {zeta2.shape}")
    e = _as_vector("e", e, r)
    Q = _as_matrix("Q_hat", Q_hat, (r, r))
    R = _as_matrix("R_hat", R_hat, (m, m))
    Qs = 0.5 * (Q + Q.T)
    Rs = 0.5 * (R + R.T)
    ZQ = zeta2.T @ Qs                       # (m, r)
    H = ZQ @ zeta2 + Rs
    H = 0.5 * (H + H.T)
    return zeta2, e, ZQ, H, m


def ioc_qp_to_lcp(zeta2, e, Q_hat, R_hat, u_min, u_max) -> IOCLCP:
    """Build the LCP of the input-saturated IOC problem, eqs. (44)-(50).

    The QP is

        minimise   (e - zeta2 u)^T Q_hat (e - zeta2 u) + u^T R_hat u
        subject to u_min <= u <= u_max,

    with ``e = zeta1_hat - y_ref`` (eq. 39).  With ``H = zeta2^T Q zeta2 + R``,
    ``K1 = H^{-1}/2`` (eq. 45 with its misprint ``zeta1 -> zeta2`` corrected),
    ``K2 = 2 K1 zeta2^T Q`` and ``u_unc = K2 e``, the multipliers
    ``z = [beta_upper; beta_lower]`` solve the LCP with
    ``M = [[K1, -K1], [-K1, K1]]`` and ``q = [u_max - u_unc; u_unc - u_min]``
    (eqs. 48-50 written as ``w = M z + q``), and ``u = u_unc - K1 (beta_upper -
    beta_lower)`` (eq. 46).  Only the symmetric parts of ``Q_hat`` and
    ``R_hat`` enter.

    Parameters
    ----------
    zeta2 : array_like, shape (r, m)
        Sensitivity of the outputs to the inputs (eq. 40).
    e : array_like, shape (r,)
        Predicted output error without input, ``zeta1_hat - y_ref``.
    Q_hat : array_like, shape (r, r)
        Output weight (symmetric positive semidefinite).
    R_hat : array_like, shape (m, m)
        Input weight (symmetric; ``H`` must be positive definite).
    u_min, u_max : array_like, shape (m,)
        Input bounds with ``u_min <= u_max``; ``-inf`` / ``+inf`` entries (one- or
        two-sided) are allowed and get no LCP row.

    Returns
    -------
    IOCLCP
        ``M`` (L, L), ``q`` (L,), ``K1`` (m, m), ``K2`` (m, r), ``u_unc`` (m,),
        ``rows``, ``signs`` (L,), L = number of finite bounds.

    Raises
    ------
    ShapeError
        On inconsistent shapes or non-finite entries.
    OptionsError
        If ``u_min > u_max`` for some input, or ``H`` is not positive definite.
    """
    zeta2, e, ZQ, H, m = _qp_data(zeta2, e, Q_hat, R_hat)
    u_min, u_max = _as_bounds(u_min, u_max, m)
    try:
        cho = scipy.linalg.cho_factor(H, lower=True, check_finite=False)
    except np.linalg.LinAlgError as exc:
        raise OptionsError("H = zeta2^T Q_hat zeta2 + R_hat is not positive definite; "
                           "choose a positive definite R_hat") from exc
    Hinv = scipy.linalg.cho_solve(cho, np.eye(m), check_finite=False)
    K1 = 0.25 * (Hinv + Hinv.T)             # H^{-1}/2, exactly symmetric
    K2 = scipy.linalg.cho_solve(cho, ZQ, check_finite=False)   # = 2 K1 zeta2^T Q
    u_unc = scipy.linalg.cho_solve(cho, ZQ @ e, check_finite=False)
    if not (np.all(np.isfinite(K1)) and np.all(np.isfinite(u_unc))):
        raise OptionsError("H = zeta2^T Q_hat zeta2 + R_hat is numerically singular")
    up = np.flatnonzero(np.isfinite(u_max))
    lo = np.flatnonzero(np.isfinite(u_min))
    rows = np.concatenate([up, lo]).astype(int)
    signs = np.concatenate([np.ones(up.size), -np.ones(lo.size)])
    M = signs[:, None] * signs[None, :] * K1[np.ix_(rows, rows)]
    b = np.concatenate([u_max[up], u_min[lo]])
    q = signs * (b - u_unc[rows])
    return IOCLCP(M=M, q=q, K1=K1, K2=K2, u_unc=u_unc, rows=rows, signs=signs)


def solve_ioc_qp(zeta2, e, Q_hat, R_hat, u_min, u_max, *,
                 max_pivots: int = 0) -> tuple[np.ndarray, LCPResult]:
    """Solve the input-saturated IOC QP of eq. (37) exactly as the controller does.

    The QP data H = zeta2^T Q zeta2 + R, g = zeta2^T Q e go to the same C routine
    the controller core calls in every IOC iteration (``sioc_ioc_qp`` in
    ``sioc/csrc/iocqp.c``): Cholesky of H, u_unc = H^-1 g; if u_unc violates a
    bound, Lemke's algorithm on the LCP of eqs. (48)-(50) over the finite bounds
    (see :func:`ioc_qp_to_lcp`), the free inputs re-solved on Lemke's active set,
    a KKT check, and a verified primal active-set fallback if that check fails.

    Parameters
    ----------
    zeta2 : array_like, shape (r, m)
        Sensitivity of the outputs to the inputs.
    e : array_like, shape (r,)
        Predicted output error without input, ``zeta1_hat - y_ref``.
    Q_hat : array_like, shape (r, r)
        Output weight.
    R_hat : array_like, shape (m, m)
        Input weight.
    u_min, u_max : array_like, shape (m,)
        Input bounds, ``u_min <= u_max``; +-inf allowed.
    max_pivots : int, optional
        Pivot limit of Lemke's algorithm (``<= 0``: default); when it is hit, the
        verified active-set fallback solves the QP.

    Returns
    -------
    u : ndarray, shape (m,)
        Optimal inputs, eq. (46).  Inputs at an active bound equal it exactly; the
        others lie within ``[u_min, u_max]``.
    result : LCPResult
        ``z`` (L,) in the row order of :func:`ioc_qp_to_lcp` (the multipliers
        ``[beta_upper; beta_lower]`` of the finite bounds), ``w`` (L,) the slacks
        ``s_j (b_j - u)`` of the returned u (exactly zero at active bounds),
        pivots, status and ``method``.

    Raises
    ------
    ShapeError, OptionsError
        As :func:`ioc_qp_to_lcp` (OptionsError also when H is not positive definite).
    LCPError
        If neither Lemke nor the fallback yields a solution passing the KKT check
        (status NUMERICAL_FAILURE: the QP is feasible, so this is never reported as
        infeasibility).
    """
    zeta2, e, ZQ, H, m = _qp_data(zeta2, e, Q_hat, R_hat)
    lo, hi = _as_bounds(u_min, u_max, m)
    g = ZQ @ e
    st, u, u_unc, z2, info = _library().ioc_qp(H, g, lo, hi, _pivot_cap(max_pivots))
    if st == 7:
        raise OptionsError("H = zeta2^T Q_hat zeta2 + R_hat is not (numerically) positive "
                           "definite; choose a positive definite R_hat")
    if st == 8:  # pragma: no cover - inputs were validated above
        raise ShapeError("sioc_ioc_qp rejected its input")
    up = np.flatnonzero(np.isfinite(hi))
    low = np.flatnonzero(np.isfinite(lo))
    pivots = int(info[0])
    if st != 0:
        raise LCPError(f"IOC QP not solved: neither Lemke's algorithm (return code "
                       f"{int(info[3])}, {pivots} pivots) nor the active-set fallback passed "
                       "the KKT check (ill-conditioned H; the QP itself is feasible)",
                       status=LCPStatus.NUMERICAL_FAILURE.name)
    z = np.concatenate([z2[:m][up], z2[m:][low]])
    w = np.concatenate([hi[up] - u[up], u[low] - lo[low]])
    method = ("unconstrained", "lemke", "active-set")[int(info[2])]
    return u, LCPResult(z=z, w=w, pivots=pivots, status=LCPStatus.SOLVED, method=method)


@dataclass(frozen=True)
class QPRowsResult:
    """Result of :func:`solve_qp_rows`.

    Attributes
    ----------
    u : ndarray (m,)          the solution (inputs at an active bound equal it exactly)
    u_unc : ndarray (m,)      H^-1 g
    z_box : ndarray (2m,)     multipliers [beta_upper; beta_lower] of the box (0: inactive / infinite)
    z_rows : ndarray (2p,)    multipliers [gamma_upper; gamma_lower] of the rows G u <= ghi, -G u <= -glo
    method : str              "unconstrained", "lemke" or "dual-active-set" (verified fallback)
    pivots : int              Lemke pivots
    lcp_rows : int            rows of the LCP (finite box bounds + finite, nonzero general rows)
    relaxed : bool            the rows were incompatible with the box and were relaxed
    violation : float         largest violation max(G u - ghi, glo - G u, 0) (units of G u)
    """

    u: np.ndarray
    u_unc: np.ndarray
    z_box: np.ndarray
    z_rows: np.ndarray
    method: str
    pivots: int
    lcp_rows: int
    relaxed: bool
    violation: float


def solve_qp_rows(H, g, u_min, u_max, G, glo, ghi, *, relax: float = 1e-6,
                  max_pivots: int = 0) -> QPRowsResult:
    """min u' H u - 2 g' u  s.t.  u_min <= u <= u_max,  glo <= G u <= ghi, by the C routine the
    controller uses with joint limits (``sioc_ioc_qp_rows`` in ``sioc/csrc/iocqp.c``: Lemke on
    the LCP over every finite row, an exact re-solve and KKT check, the dual active-set
    fallback, and the relaxed rows when they are incompatible with the box; see there and
    :mod:`sioc.controllers.limits`).

    Parameters
    ----------
    H : array_like (m, m)      symmetric positive definite
    g : array_like (m,)
    u_min, u_max : array_like (m,)   box, +-inf allowed, u_min <= u_max
    G : array_like (p, m)      general rows
    glo, ghi : array_like (p,) their bounds (+-inf allowed; glo > ghi is an infeasible pair)
    relax : float              relative weight of relaxed rows, in (0, 1]

    Raises
    ------
    ShapeError, OptionsError   bad shapes or values (OptionsError when H is not positive definite)
    LCPError                   no method produced a verified answer
    """
    H = _as_matrix("H", H)
    m = H.shape[0]
    if H.shape != (m, m):
        raise ShapeError(f"H must be square, got {H.shape}")
    g = _as_vector("g", g, m)
    lo, hi = _as_bounds(u_min, u_max, m)
    G = _floats("G", G)
    if G.ndim != 2 or G.shape[1] != m or not np.all(np.isfinite(G)):
        raise ShapeError(f"G must be a finite (p, {m}) matrix, got shape {G.shape}")
    p = G.shape[0]
    glo, ghi = _floats("glo", glo).reshape(-1), _floats("ghi", ghi).reshape(-1)
    if glo.shape != (p,) or ghi.shape != (p,) or np.any(np.isnan(glo)) or np.any(np.isnan(ghi)):
        raise ShapeError(f"glo, ghi must be ({p},) without NaN, got {glo.shape}, {ghi.shape}")
    if np.any(glo == np.inf) or np.any(ghi == -np.inf):
        raise OptionsError("glo = +inf or ghi = -inf: a row no u can satisfy")
    if isinstance(relax, bool) or not isinstance(relax, (int, float)) or not 0 < relax <= 1:
        raise OptionsError(f"relax must be in (0, 1], got {relax!r}")
    st, u, u_unc, z, info = _library().ioc_qp_rows(H, g, lo, hi, G, glo, ghi, float(relax),
                                                   _pivot_cap(max_pivots))
    if st == 7:
        raise OptionsError("H is not (numerically) positive definite")
    if st == 8:  # pragma: no cover - inputs were validated above
        raise ShapeError("sioc_ioc_qp_rows rejected its input")
    if st != 0:
        raise LCPError(f"QP with general rows not solved: Lemke (return code {int(info[3])}) and the dual "
                       "active-set fallback both failed the KKT check", status=LCPStatus.NUMERICAL_FAILURE.name)
    method = ("unconstrained", "lemke", "dual-active-set")[int(info[2])]
    return QPRowsResult(u=u, u_unc=u_unc, z_box=z[:2 * m].copy(), z_rows=z[2 * m:].copy(), method=method,
                        pivots=int(info[0]), lcp_rows=int(info[1]), relaxed=bool(info[5]),
                        violation=float(info[6]))
