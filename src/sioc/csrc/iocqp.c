/* The input-saturated IOC quadratic program of eq (37), solved through the LCP of
 * eqs (41)-(50) with Lemke's algorithm (lemke.c), shared by the controller core
 * (core.c) and the standalone library of sioc.lcp.
 *
 *   minimise   u' H u - 2 g' u      subject to  u_min <= u <= u_max,
 *
 * H = zeta2' Q zeta2 + R (m x m, symmetric positive definite, column-major),
 * g = zeta2' Q e (with the velocity term, see core.c).  +-inf bounds are allowed.
 *
 * int sioc_ioc_qp(int m, const double* H, const double* g, const double* lo,
 *                 const double* hi, int max_pivots, double* u, double* uunc, double* z,
 *                 double* info, double* work, int* iwork);
 * (max_pivots <= 0: Lemke's default limit)
 *
 * Steps.
 * 1. Cholesky H = L L' (not positive definite -> SIOC_SINGULAR_H);
 *    u_unc = H^-1 g (eq 46 with beta = 0); K1 = H^-1 / 2 (eq 45, misprint corrected).
 * 2. If l <= u_unc <= u holds, u = u_unc (no LCP).
 * 3. The LCP w = M z + q, z, w >= 0, z'w = 0 is built over the *finite* bounds only
 *    (L <= 2m rows; an infinite bound can never be active, and a huge finite stand-in
 *    such as 1e30 wrecks the relative tolerances of Lemke's method).  Row j belongs
 *    to input a_j with sign s_j = +1 (upper bound) or -1 (lower bound):
 *        M_jk = s_j s_k K1[a_j, a_k],   q_j = s_j (b_j - u_unc[a_j]),
 *    which for all-finite bounds is exactly M = [[K1,-K1],[-K1,K1]],
 *    q = [u_max - u_unc; u_unc - u_min] of eqs (48)-(50).  Lemke runs on the
 *    symmetrically scaled LCP D M D, D q (D = diag(M)^-1/2, unit diagonal; z = D z').
 * 4. The active set read from z (z_j > 0: the bound of row j is active) fixes those
 *    inputs exactly at their bounds; the free inputs are re-solved from the same
 *    optimality condition, H_FF u_F = g_F - H_FA u_A (Cholesky; the same u as eq 46
 *    u = u_unc - K1 (beta_u - beta_l), with the backward error of one dense solve).
 * 5. The result is verified against the KKT conditions of the QP (qp_kkt, shared with the
 *    rows QP below): free inputs within their bounds (up to 1e-9 of the problem's input
 *    scale, then clipped), and the multipliers mu_a = s_a (g - H u)_a of active bounds
 *    >= -1e-9 (|H| |u| + |g|)_a.
 * 6. If Lemke did not end with a solution, or its active set fails the check, a primal
 *    active-set method (finite for positive definite H) is run from clip(u_unc)
 *    and verified the same way.  Since the QP is feasible whenever u_min <= u_max, no
 *    outcome proves infeasibility: a failure of both is SIOC_LCP_NUMERICAL.
 *
 * Outputs: u (m); uunc (m); z (2m) = [beta_upper; beta_lower] (zero for infinite
 * bounds): Lemke's z when its active set was accepted, else the multipliers
 * 2 mu of the verified solution; info[0] Lemke pivots, info[1] L, info[2] method
 * (0 unconstrained optimum feasible, 1 Lemke, 2 active-set fallback), info[3] Lemke's
 * return code (-1 if not run), info[4] fallback iterations.
 * Returns SIOC_OK, SIOC_SINGULAR_H, SIOC_LCP_INVALID (non-finite data or lo > hi),
 * SIOC_LCP_NUMERICAL.  Plain C99, no allocation, no globals.
 */
#include <math.h>
#include <string.h>

#ifndef SIOC_STATUS_CODES
#define SIOC_STATUS_CODES
/* status codes shared with Python (sioc.integrators.symplectic.StepStatus) */
enum { SIOC_OK = 0, SIOC_NOT_CONVERGED = 1, SIOC_NONFINITE = 2, SIOC_SINGULAR = 3,
       SIOC_LCP_RAY = 4, SIOC_LCP_PIVOT_LIMIT = 5, SIOC_BOUND_VIOLATION = 6,
       SIOC_SINGULAR_H = 7, SIOC_LCP_INVALID = 8, SIOC_LCP_NUMERICAL = 9 };
#endif

int sioc_lemke(int n, const double* M, const double* q, double* z, double* w,
               int max_pivots, double* work, int* iwork, int* pivots);

#define SIOC_QP_KKT_TOL 1e-9

/* doubles / ints of work memory for sioc_ioc_qp (also usable as C macros) */
#define SIOC_IOC_QP_WORK(m) (15 * (m) * (m) + 20 * (m) + 8)
#define SIOC_IOC_QP_IWORK(m) (10 * (m) + 4)

int sioc_ioc_qp_work_size(int m) { return m > 0 ? SIOC_IOC_QP_WORK(m) : 0; }
int sioc_ioc_qp_iwork_size(int m) { return m > 0 ? SIOC_IOC_QP_IWORK(m) : 0; }

/* Cholesky of the k x k matrix A (column-major, leading dimension k) in place (lower).
 * Returns 0, or 1 if not numerically positive definite.  Right-looking by panels of four
 * columns: a panel is factored column by column (each column scaled, then subtracted from
 * the panel's later columns), then its four columns are subtracted from every trailing
 * column in one pass (v -= l0 f0; v -= l1 f1; ... per entry, contiguous, vectorized), so a
 * trailing entry is loaded and stored once per panel instead of once per column.  Every
 * entry still receives its updates in the order p = 0, 1, ... of the dot-product form it
 * replaced, each a separate multiply-subtract: the same factor, bit for bit, as the
 * column-at-a-time loop (checked at k = 7, 16, 32, 64), 1.9x faster at k = 64 (33 -> 17.5
 * us on a slow VM, a 64-input arm's QP). */
static int qp_chol(double* A, int k)
{
    for (int j = 0; j < k; j += 4) {
        const int jb = k - j < 4 ? k - j : 4;
        for (int jj = j; jj < j + jb; ++jj) {
            double* colj = A + jj * k;
            double d = colj[jj];
            if (!(d > 0.0) || !isfinite(d)) return 1;
            d = sqrt(d);
            colj[jj] = d;
            for (int i = jj + 1; i < k; ++i) colj[i] /= d;
            for (int c = jj + 1; c < j + jb; ++c) {
                double* restrict colc = A + c * k;
                const double* restrict lj = colj;
                const double f = lj[c];
                for (int i = c; i < k; ++i) colc[i] -= lj[i] * f;
            }
        }
        if (jb < 4) break;                         /* the last panel has no trailing columns */
        const double* restrict l0 = A + j * k;
        const double* restrict l1 = l0 + k;
        const double* restrict l2 = l1 + k;
        const double* restrict l3 = l2 + k;
        for (int c = j + 4; c < k; ++c) {
            double* restrict colc = A + c * k;
            const double f0 = l0[c], f1 = l1[c], f2 = l2[c], f3 = l3[c];
            for (int i = c; i < k; ++i) {
                double v = colc[i];
                v -= l0[i] * f0;
                v -= l1[i] * f1;
                v -= l2[i] * f2;
                v -= l3[i] * f3;
                colc[i] = v;
            }
        }
    }
    return 0;
}

static void qp_chol_solve(const double* Lc, int k, double* b)
{
    for (int i = 0; i < k; ++i) {
        double s = b[i];
        for (int p = 0; p < i; ++p) s -= Lc[i + p * k] * b[p];
        b[i] = s / Lc[i + i * k];
    }
    for (int i = k - 1; i >= 0; --i) {
        double s = b[i];
        for (int p = i + 1; p < k; ++p) s -= Lc[p + i * k] * b[p];
        b[i] = s / Lc[i + i * k];
    }
}

/* The part both QPs begin with: the box data checked (g, H finite, no NaN bound, lo <= hi,
 * lo < +inf, hi > -inf: else SIOC_LCP_INVALID), the Cholesky Lc (m x m) of the symmetric part
 * of H (not positive definite: SIOC_SINGULAR_H), u_unc = H^-1 g (not finite: SIOC_SINGULAR_H)
 * and *uscale, the input scale of the problem (max |u_unc|, |finite bounds|; the scale of the
 * primal tolerance of qp_kkt).  Returns SIOC_OK or the error. */
static int qp_begin(int m, const double* H, const double* g, const double* lo, const double* hi,
                    double* Lc, double* uunc, double* uscale)
{
    for (int a = 0; a < m; ++a) {
        if (!isfinite(g[a]) || isnan(lo[a]) || isnan(hi[a]) || lo[a] > hi[a]) return SIOC_LCP_INVALID;
        if (lo[a] == INFINITY || hi[a] == -INFINITY) return SIOC_LCP_INVALID;
    }
    for (int k = 0; k < m * m; ++k) if (!isfinite(H[k])) return SIOC_LCP_INVALID;
    for (int a = 0; a < m; ++a)        /* symmetric part of H */
        for (int b = 0; b < m; ++b) Lc[a + b * m] = 0.5 * (H[a + b * m] + H[b + a * m]);
    if (qp_chol(Lc, m)) return SIOC_SINGULAR_H;
    memcpy(uunc, g, sizeof(double) * m);
    qp_chol_solve(Lc, m, uunc);
    for (int a = 0; a < m; ++a) if (!isfinite(uunc[a])) return SIOC_SINGULAR_H;
    double us = 0.0;
    for (int a = 0; a < m; ++a) {
        double t = fabs(uunc[a]);
        if (isfinite(lo[a]) && fabs(lo[a]) > t) t = fabs(lo[a]);
        if (isfinite(hi[a]) && fabs(hi[a]) > t) t = fabs(hi[a]);
        if (t > us) us = t;
    }
    *uscale = us;
    return SIOC_OK;
}

typedef struct {
    int m;
    const double *H, *g, *lo, *hi;
    double* Hf;      /* m*m scratch: Cholesky of the free block */
    double* rhs;     /* m */
    int* freeidx;    /* m */
    double uscale;   /* input scale of the problem (for the bound tolerance) */
} qp_ctx;

/* u*_F from H_FF u_F = g_F - H_FA u_A with u_A = bounds per state (+1 upper, -1 lower,
 * 0 free).  Writes the full u*.  Returns 1 if H_FF is not positive definite. */
static int qp_solve_free(const qp_ctx* c, const int* state, double* ustar)
{
    const int m = c->m;
    int nf = 0;
    for (int a = 0; a < m; ++a) {
        if (state[a] > 0) ustar[a] = c->hi[a];
        else if (state[a] < 0) ustar[a] = c->lo[a];
        else c->freeidx[nf++] = a;
    }
    if (nf == 0) return 0;
    for (int i = 0; i < nf; ++i) {
        const int a = c->freeidx[i];
        double s = c->g[a];
        for (int b = 0; b < m; ++b) if (state[b]) s -= c->H[a + b * m] * ustar[b];
        c->rhs[i] = s;
        for (int j = 0; j < nf; ++j) c->Hf[i + j * nf] = c->H[a + c->freeidx[j] * m];
    }
    if (qp_chol(c->Hf, nf)) return 1;
    qp_chol_solve(c->Hf, nf, c->rhs);
    for (int i = 0; i < nf; ++i) ustar[c->freeidx[i]] = c->rhs[i];
    return 0;
}

/* The KKT check of both QPs at u on an active set: state[a] +1 / -1 (input at its upper /
 * lower bound) or 0 (free); the rows QP also passes its rows (act[j] = 1: general row j is
 * active with multiplier beta[j]; sidx: the ns active ones).  Checked to SIOC_QP_KKT_TOL of
 * each scale: u finite, free inputs within their bounds (clipped within 1e-9 uscale of one),
 * the multiplier s_a (g - H u)_a of each active bound (with rows: s_a (2 (g - H u) -
 * A_S' beta_S)_a) >= 0 unless lo = hi, inactive general rows satisfied, active ones' beta >= 0.
 * mu (may be NULL): the box multipliers s_a (g - H u)_a (0 if free).  Returns 0 if optimal. */
typedef struct {
    int L;                  /* rows (box and general); A: L x m, row j is a_j' u <= b_j */
    const double *A, *b, *beta;
    const int *kind, *act, *sidx;   /* kind[j]: |kind| <= m a box row; act, sidx as above */
    int ns;
} qp_kkt_rows;

static int qp_kkt(int m, const double* H, const double* g, const double* lo, const double* hi,
                  double uscale, const int* state, double* u, double* mu, const qp_kkt_rows* rows)
{
    const double tb = SIOC_QP_KKT_TOL * uscale;
    for (int a = 0; a < m; ++a) {
        if (!isfinite(u[a])) return 1;
        if (state[a]) continue;
        if (u[a] > hi[a]) { if (u[a] - hi[a] > tb) return 1; u[a] = hi[a]; }
        if (u[a] < lo[a]) { if (lo[a] - u[a] > tb) return 1; u[a] = lo[a]; }
    }
    /* dual: the multiplier of each active bound >= 0 */
    const int ns = rows ? rows->ns : 0, L = rows ? rows->L : 0;
    double dscale = 0.0;
    for (int a = 0; a < m; ++a) {
        double r = g[a], sc = fabs(g[a]);
        for (int bb = 0; bb < m; ++bb) { r -= H[a + bb * m] * u[bb]; sc += fabs(H[a + bb * m] * u[bb]); }
        if (rows) {
            r *= 2.0; sc *= 2.0;
            for (int q = 0; q < ns; ++q) {
                const int j = rows->sidx[q];
                r -= rows->A[j + a * L] * rows->beta[j];
                sc += fabs(rows->A[j + a * L] * rows->beta[j]);
            }
        }
        if (sc > dscale) dscale = sc;
        if (!state[a]) { if (mu) mu[a] = 0.0; continue; }     /* free: r = 0 by construction */
        const double mua = state[a] > 0 ? r : -r;
        if (mu) mu[a] = mua;
        if (lo[a] == hi[a]) continue;                        /* fixed input: any sign */
        if (mua < -SIOC_QP_KKT_TOL * sc) return 1;
    }
    /* general rows: inactive ones satisfied, active multipliers >= 0 */
    for (int j = 0; j < L; ++j) {
        if (abs(rows->kind[j]) <= m) continue;
        double amax = 0.0, au = 0.0, asc = 0.0;
        for (int a = 0; a < m; ++a) {
            const double t = rows->A[j + a * L];
            if (fabs(t) > amax) amax = fabs(t);
            au += t * u[a]; asc += fabs(t);
        }
        if (rows->act[j]) {
            if (!isfinite(rows->beta[j])) return 1;
            if (rows->beta[j] * amax < -SIOC_QP_KKT_TOL * dscale) return 1;
        } else {
            const double tol = SIOC_QP_KKT_TOL * (fabs(rows->b[j]) + asc * uscale);
            if (au - rows->b[j] > tol) return 1;
        }
    }
    return 0;
}

/* Primal active-set method for the box QP from u = clip(u_unc).  Returns 0 and a
 * verified (u, state, mu), or 1.  *iters receives the iterations. */
static int qp_active_set(const qp_ctx* c, const double* uunc, int* state, double* u,
                         double* ustar, double* mu, int* iters)
{
    const int m = c->m;
    for (int a = 0; a < m; ++a) {
        state[a] = 0; u[a] = uunc[a];
        if (c->lo[a] == c->hi[a]) { state[a] = 1; u[a] = c->hi[a]; }
        else if (u[a] >= c->hi[a]) { state[a] = 1; u[a] = c->hi[a]; }
        else if (u[a] <= c->lo[a]) { state[a] = -1; u[a] = c->lo[a]; }
    }
    const int maxit = 50 + 20 * m;
    for (int it = 1; it <= maxit; ++it) {
        *iters = it;
        if (qp_solve_free(c, state, ustar)) return 1;
        double alpha = 1.0; int block = -1, side = 0;
        for (int a = 0; a < m; ++a) {
            if (state[a]) continue;
            const double du = ustar[a] - u[a];
            if (ustar[a] > c->hi[a] && du > 0.0) {
                const double t = (c->hi[a] - u[a]) / du;
                if (t < alpha) { alpha = t; block = a; side = 1; }
            } else if (ustar[a] < c->lo[a] && du < 0.0) {
                const double t = (c->lo[a] - u[a]) / du;
                if (t < alpha) { alpha = t; block = a; side = -1; }
            }
        }
        if (block >= 0) {
            if (alpha < 0.0) alpha = 0.0;
            for (int a = 0; a < m; ++a) if (!state[a]) u[a] += alpha * (ustar[a] - u[a]);
            state[block] = side;
            u[block] = side > 0 ? c->hi[block] : c->lo[block];
            continue;
        }
        for (int a = 0; a < m; ++a) u[a] = ustar[a];
        /* most negative multiplier (relative to its scale) leaves the active set */
        int worst = -1; double wv = 0.0;
        for (int a = 0; a < m; ++a) {
            if (!state[a] || c->lo[a] == c->hi[a]) continue;
            double r = c->g[a], sc = fabs(c->g[a]);
            for (int b = 0; b < m; ++b) { r -= c->H[a + b * m] * u[b]; sc += fabs(c->H[a + b * m] * u[b]); }
            const double mua = state[a] > 0 ? r : -r;
            const double rel = mua / (sc > 0.0 ? sc : 1.0);
            if (rel < -SIOC_QP_KKT_TOL * 0.01 && rel < wv) { wv = rel; worst = a; }
        }
        if (worst < 0) return qp_kkt(m, c->H, c->g, c->lo, c->hi, c->uscale, state, u, mu, 0);
        state[worst] = 0;
    }
    return 1;
}

int sioc_ioc_qp(int m, const double* H, const double* g, const double* lo, const double* hi,
                int max_pivots, double* u, double* uunc, double* z, double* info, double* work, int* iwork)
{
    info[0] = 0.0; info[1] = 0.0; info[2] = 0.0; info[3] = -1.0; info[4] = 0.0;
    if (m <= 0) return SIOC_LCP_INVALID;
    const int L2 = 2 * m;
    double* Lc = work;                 /* m*m Cholesky of H */
    double* K1 = Lc + m * m;           /* m*m */
    double* Hf = K1 + m * m;           /* m*m */
    double* M = Hf + m * m;            /* (2m)^2 */
    double* q = M + L2 * L2;           /* 2m */
    double* zl = q + L2;               /* 2m */
    double* wl = zl + L2;              /* 2m */
    double* D = wl + L2;               /* 2m */
    double* rhs = D + L2;              /* m */
    double* ustar = rhs + m;           /* m */
    double* mu = ustar + m;            /* m */
    double* lwork = mu + m;            /* 2 (2m)^2 + 3 (2m) = 8 m^2 + 6 m */
    int* rows = iwork;                 /* 2m: signed input index +-(a+1) */
    int* state = rows + L2;            /* m */
    int* freeidx = state + m;          /* m */
    int* liwork = freeidx + m;         /* 3 (2m) */

    qp_ctx c;
    c.m = m; c.H = H; c.g = g; c.lo = lo; c.hi = hi; c.Hf = Hf; c.rhs = rhs; c.freeidx = freeidx;
    const int st0 = qp_begin(m, H, g, lo, hi, Lc, uunc, &c.uscale);
    if (st0 != SIOC_OK) return st0;
    for (int k = 0; k < L2; ++k) z[k] = 0.0;

    int inside = 1;
    for (int a = 0; a < m; ++a) if (uunc[a] > hi[a] || uunc[a] < lo[a]) { inside = 0; break; }
    if (inside) {
        memcpy(u, uunc, sizeof(double) * m);
        return SIOC_OK;
    }

    /* K1 = H^-1 / 2, symmetric */
    for (int b = 0; b < m; ++b) {
        double* col = K1 + b * m;
        for (int a = 0; a < m; ++a) col[a] = (a == b) ? 1.0 : 0.0;
        qp_chol_solve(Lc, m, col);
    }
    for (int a = 0; a < m; ++a)
        for (int b = 0; b < a; ++b) {
            const double v = 0.25 * (K1[a + b * m] + K1[b + a * m]);
            K1[a + b * m] = v; K1[b + a * m] = v;
        }
    for (int a = 0; a < m; ++a) K1[a + a * m] *= 0.5;

    /* rows over the finite bounds: upper bounds first, then lower (eqs 48-50) */
    int L = 0;
    for (int a = 0; a < m; ++a) if (isfinite(hi[a])) rows[L++] = a + 1;
    for (int a = 0; a < m; ++a) if (isfinite(lo[a])) rows[L++] = -(a + 1);
    info[1] = L;
    for (int j = 0; j < L; ++j) {
        const int aj = abs(rows[j]) - 1;
        const double sj = rows[j] > 0 ? 1.0 : -1.0;
        D[j] = 1.0 / sqrt(K1[aj + aj * m]);
        q[j] = D[j] * sj * ((rows[j] > 0 ? hi[aj] : lo[aj]) - uunc[aj]);
    }
    for (int k = 0; k < L; ++k) {
        const int ak = abs(rows[k]) - 1;
        const double sk = rows[k] > 0 ? 1.0 : -1.0;
        for (int j = 0; j < L; ++j) {
            const int aj = abs(rows[j]) - 1;
            const double sj = rows[j] > 0 ? 1.0 : -1.0;
            M[j + k * L] = (j == k) ? 1.0 : D[j] * D[k] * sj * sk * K1[aj + ak * m];
        }
    }
    int piv = 0;
    const int lst = sioc_lemke(L, M, q, zl, wl, max_pivots, lwork, liwork, &piv);
    info[0] = piv; info[3] = lst;
    if (lst == 0) {
        int ok = 1;
        for (int a = 0; a < m; ++a) state[a] = 0;
        for (int j = 0; j < L; ++j) {
            if (!(zl[j] > 0.0)) continue;
            const int aj = abs(rows[j]) - 1;
            const int sj = rows[j] > 0 ? 1 : -1;
            if (state[aj] && state[aj] != sj && lo[aj] != hi[aj]) ok = 0;
            state[aj] = sj;
        }
        if (ok && !qp_solve_free(&c, state, u) && !qp_kkt(m, H, g, lo, hi, c.uscale, state, u, mu, 0)) {
            for (int j = 0; j < L; ++j) {
                const int aj = abs(rows[j]) - 1;
                z[rows[j] > 0 ? aj : aj + m] = D[j] * zl[j];
            }
            info[2] = 1;
            return SIOC_OK;
        }
    }
    int its = 0;
    const int fst = qp_active_set(&c, uunc, state, u, ustar, mu, &its);
    info[4] = its;
    if (fst) return SIOC_LCP_NUMERICAL;
    for (int a = 0; a < m; ++a) {
        if (state[a] > 0) z[a] = 2.0 * mu[a] > 0.0 ? 2.0 * mu[a] : 0.0;
        else if (state[a] < 0) z[a + m] = 2.0 * mu[a] > 0.0 ? 2.0 * mu[a] : 0.0;
    }
    info[2] = 2;
    return SIOC_OK;
}

/* ===================================================================== general rows
 * The IOC QP with general linear rows besides the box (the joint position / velocity limits
 * on the next state, see sioc.controllers.ioc and core.c):
 *
 *   minimise   u' H u - 2 g' u   s.t.  u_min <= u <= u_max,   glo <= G u <= ghi,
 *
 * G (p x m, column-major, leading dimension ldg); +-inf entries of the bounds are allowed
 * (no row), glo > ghi is allowed (an infeasible row pair, see the policy below).
 *
 * int sioc_ioc_qp_rows(int m, const double* H, const double* g, const double* lo,
 *                      const double* hi, int p, const double* G, int ldg, const double* glo,
 *                      const double* ghi, double relax, int max_pivots, double* u,
 *                      double* uunc, double* z, double* info, double* work, int* iwork);
 *
 * With p = 0 it is sioc_ioc_qp (bit for bit).  Otherwise:
 * 1. Every finite bound is one row a_j' u <= b_j of the LCP: box rows a_j = +-e_a (as in
 *    sioc_ioc_qp) and general rows a_j = +-G_i / max|G_i| (b_j = ghi_i or -glo_i, scaled the
 *    same: the QP and the relaxation policy below do not change); a general row with a
 *    zero G_i (a joint no input moves within the step) cannot be influenced and is dropped
 *    (counted in info[7]).  The LCP in the multipliers beta >= 0 of all L rows
 *        w = q + M beta,  M = A K1 A',  q = b - A u_unc,  K1 = H^-1 / 2   (eqs 45-50 with
 *    A = [I; -I] for the box alone) is solved by Lemke (symmetrically scaled to a unit
 *    diagonal); its size is the number of finite rows (box + general).
 * 2. The active set of Lemke's z is re-solved exactly: inputs with an active bound are
 *    fixed at it, and [2 H_FF, A_SF'; A_SF, 0] [u_F; beta_S] = [2 (g - H_FA u_A)_F; b_S - A_SA u_A]
 *    over the active general rows S (dense LU); the result is verified against the QP's KKT
 *    conditions (free inputs within bounds, inactive rows satisfied, multipliers >= 0, each
 *    to 1e-9 of its scale).
 * 3. If Lemke ends without a solution or the check fails, the dual active-set method of
 *    Goldfarb & Idnani (Math. Programming 27, 1983) is run (finite for positive definite H;
 *    it needs no feasible start and proves infeasibility when it stops with no admissible
 *    step), followed by the same re-solve and check.
 * 4. Infeasible rows (the hard problem has no solution: a limit the input bounds cannot
 *    reach in one step, glo > ghi, or both methods failing): the general rows are relaxed
 *    and the input bounds kept exact.  Each general row gets a slack s_j >= 0 with the cost
 *    rho_j s_j^2, rho_j = 1 / (relax * a_j' H^-1 a_j): relax^-1 times the cost of removing
 *    one unit of that row's violation with the inputs alone, so for small relax the answer
 *    is the least (weighted) violation the box admits, then the least cost.  In the LCP this
 *    adds c_j = relax * M_jj to the diagonal of the general rows (same size); the re-solve
 *    carries -c_j on the diagonal of the active rows (slack s_j = c_j beta_j), and Lemke's
 *    failure is again backed by the dual active set on the augmented problem in (u, s).
 *    info[5] = 1 marks a relaxed answer, info[6] the largest violation of a general row
 *    (units of G u).
 *
 * Outputs: u (m), uunc (m), z (2m + 2p) = [beta_upper (m); beta_lower (m); gamma_upper (p);
 * gamma_lower (p)], the verified multipliers (zero for infinite or dropped rows); info (8):
 * [0] Lemke pivots (sum), [1] L (rows of the hard LCP), [2] method (0 unconstrained optimum
 * feasible, 1 Lemke, 2 dual active set), [3] Lemke's return code of the last run (-1 if not
 * run), [4] active-set iterations, [5] relaxed (0/1), [6] max violation of a general row,
 * [7] general rows dropped.  Returns SIOC_OK, SIOC_SINGULAR_H, SIOC_LCP_INVALID (non-finite
 * H, g or G, NaN bounds, lo > hi, glo = +inf, ghi = -inf, relax not in (0, inf)),
 * SIOC_LCP_NUMERICAL.  Plain C99, no allocation, no globals.
 */
#define SIOC_QPR_L(m, p) (2 * (m) + 2 * (p))
#define SIOC_QPR_V(m, p) ((m) + 2 * (p))
/* doubles / ints of work memory for sioc_ioc_qp_rows (L = 2m + 2p rows, V = m + 2p
 * variables of the augmented relaxed problem) */
#define SIOC_QPR_MAX(a, b) ((a) > (b) ? (a) : (b))
#define SIOC_IOC_QPR_WORK(m, p) SIOC_QPR_MAX(SIOC_IOC_QP_WORK(m), 3 * (m) * (m) \
    + 4 * SIOC_QPR_L(m, p) * (m) + 4 * SIOC_QPR_L(m, p) * SIOC_QPR_L(m, p) \
    + SIOC_QPR_L(m, p) * SIOC_QPR_V(m, p) + 5 * SIOC_QPR_V(m, p) * SIOC_QPR_V(m, p) \
    + 13 * SIOC_QPR_L(m, p) + 8 * SIOC_QPR_V(m, p) + (m) + 16)
#define SIOC_IOC_QPR_IWORK(m, p) SIOC_QPR_MAX(SIOC_IOC_QP_IWORK(m), 8 * SIOC_QPR_L(m, p) + 3 * (m) + 8)

int sioc_ioc_qp_rows_work_size(int m, int p) { return m > 0 ? SIOC_IOC_QPR_WORK(m, p) : 0; }
int sioc_ioc_qp_rows_iwork_size(int m, int p) { return m > 0 ? SIOC_IOC_QPR_IWORK(m, p) : 0; }

/* Cholesky of the k x k symmetric A (column-major) in place, with a pivot test relative to
 * the original diagonal (d_j > 1e-12 A_jj): a (numerically) dependent set of rows fails.
 * Returns 0 or 1. */
static int qpr_chol_rel(double* A, int k)
{
    for (int j = 0; j < k; ++j) {
        const double a0 = A[j + j * k];
        double d = a0;
        for (int q = 0; q < j; ++q) d -= A[j + q * k] * A[j + q * k];
        if (!(d > 1e-12 * a0) || !isfinite(d)) return 1;
        d = sqrt(d);
        A[j + j * k] = d;
        for (int i = j + 1; i < k; ++i) {
            double s = A[i + j * k];
            for (int q = 0; q < j; ++q) s -= A[i + q * k] * A[j + q * k];
            A[i + j * k] = s / d;
        }
    }
    return 0;
}

/* The rows of one general-rows QP: row j is a_j' u <= b_j with a_j = A[j + k * L] (m),
 * regularization c_j (0: hard), kind[j] = box input + 1 (upper), -(input + 1) (lower), or
 * m + 1 + i (upper of general row i), -(m + 1 + i) (lower). */
typedef struct {
    int m, L;
    const double *H, *g, *lo, *hi;
    const double* A;     /* L x m, column-major, leading dimension L */
    const double* b;     /* L */
    const double* c;     /* L regularization (NULL: none) */
    const int* kind;     /* L */
    double uscale;
    /* scratch */
    double* K;           /* m^2 + m L + L^2 */
    double* rhs;         /* m + L */
    double* beta;        /* L: multipliers of the re-solve */
    int* fidx;           /* m */
    int* sidx;           /* L */
} qpr_ctx;

/* Re-solve on the active set (state: box inputs +1 / -1 / 0; act[j] = 1 for active general
 * rows) and verify the KKT conditions; writes u (m) and c->beta (L).  Returns 0 if verified.
 * With u_A fixed at the active bounds, the free inputs and the multipliers beta_S of the
 * active general rows solve
 *     2 H_FF u_F + A_SF' beta_S = 2 (g - H_FA u_A)_F,   A_SF u_F - C_S beta_S = b_S - A_SA u_A,
 * by elimination: u_F = u0 - Y beta_S / 2 (u0 = H_FF^-1 r_F, Y = H_FF^-1 A_SF'), and the
 * Schur complement (A_SF Y / 2 + C_S) beta_S = A_SF u0 - d_S (Cholesky with a relative
 * pivot test, so a dependent active set is rejected whatever the scaling of the rows). */
static int qpr_resolve_verify(const qpr_ctx* c, const int* state, const int* act, double* u)
{
    const int m = c->m, L = c->L;
    int nf = 0, ns = 0;
    for (int a = 0; a < m; ++a) {
        if (state[a] > 0) u[a] = c->hi[a];
        else if (state[a] < 0) u[a] = c->lo[a];
        else c->fidx[nf++] = a;
    }
    for (int j = 0; j < L; ++j) {
        c->beta[j] = 0.0;
        if (act[j] && abs(c->kind[j]) > m) c->sidx[ns++] = j;
    }
    double* Hf = c->K;                         /* nf^2 */
    double* Y = Hf + m * m;                    /* nf x ns */
    double* S = Y + m * L;                     /* ns^2 */
    double* u0 = c->rhs;                       /* nf */
    double* d = u0 + m;                        /* ns */
    if (nf > 0) {
        for (int i = 0; i < nf; ++i) {
            const int a = c->fidx[i];
            double s = c->g[a];
            for (int bb = 0; bb < m; ++bb) if (state[bb]) s -= c->H[a + bb * m] * u[bb];
            u0[i] = s;
            for (int jj = 0; jj < nf; ++jj) Hf[i + jj * nf] = c->H[a + c->fidx[jj] * m];
        }
        if (qp_chol(Hf, nf)) return 1;
        qp_chol_solve(Hf, nf, u0);
    }
    if (ns > 0) {
        /* with nf = 0 (every input at a bound) only relaxed rows (c_j > 0) can be active */
        for (int q = 0; q < ns; ++q) {
            const int j = c->sidx[q];
            double* col = Y + q * nf;
            for (int i = 0; i < nf; ++i) col[i] = c->A[j + c->fidx[i] * L];
            if (nf > 0) qp_chol_solve(Hf, nf, col);
        }
        for (int q = 0; q < ns; ++q) {
            const int jq = c->sidx[q];
            double s = -c->b[jq];
            for (int bb = 0; bb < m; ++bb) if (state[bb]) s += c->A[jq + bb * L] * u[bb];
            for (int i = 0; i < nf; ++i) s += c->A[jq + c->fidx[i] * L] * u0[i];
            d[q] = s;
            for (int r = 0; r <= q; ++r) {
                double t = 0.0;
                const double* col = Y + r * nf;
                for (int i = 0; i < nf; ++i) t += c->A[jq + c->fidx[i] * L] * col[i];
                t *= 0.5;
                if (r == q && c->c) t += c->c[jq];
                S[q + r * ns] = t; S[r + q * ns] = t;
            }
        }
        if (qpr_chol_rel(S, ns)) return 1;
        qp_chol_solve(S, ns, d);
        for (int q = 0; q < ns; ++q) c->beta[c->sidx[q]] = d[q];
        for (int i = 0; i < nf; ++i) {
            double s = u0[i];
            for (int q = 0; q < ns; ++q) s -= 0.5 * Y[i + q * nf] * d[q];
            u0[i] = s;
        }
    }
    for (int i = 0; i < nf; ++i) u[c->fidx[i]] = u0[i];
    const qp_kkt_rows rows = {L, c->A, c->b, c->beta, c->kind, act, c->sidx, ns};
    return qp_kkt(m, c->H, c->g, c->lo, c->hi, c->uscale, state, u, 0, &rows);
}

/* The active set of an LCP or dual active-set solution (row j active: zl[j] > 0, or inS[j]
 * with zl NULL) as box states and active general rows, re-solved and verified.  Returns 0 if
 * verified; 1 if not, or if both bounds of an input (lo < hi) are active. */
static int qpr_from_active(const qpr_ctx* c, const double* zl, const int* inS, int* state, int* act,
                           double* u)
{
    const int m = c->m;
    int ok = 1;
    for (int a = 0; a < m; ++a) state[a] = 0;
    for (int j = 0; j < c->L; ++j) {
        act[j] = 0;
        if (zl ? !(zl[j] > 0.0) : !inS[j]) continue;
        const int kj = c->kind[j], ix = abs(kj) - 1;
        if (ix < m) {
            const int sj = kj > 0 ? 1 : -1;
            if (state[ix] && state[ix] != sj && c->lo[ix] != c->hi[ix]) ok = 0;
            state[ix] = sj;
        } else act[j] = 1;
    }
    return !ok || qpr_resolve_verify(c, state, act, u);
}

/* Goldfarb-Idnani dual active-set method for  min 1/2 v'P v + cv' v  s.t.  R v <= rb
 * (P: nv x nv positive definite; R: L x nv column-major, leading dimension L).  From the
 * unconstrained minimum, the most violated row (relative to its norm) enters; primal steps
 * along z = P^-1 a_p - P^-1 N r in the null space of the active normals N, dual steps
 * lam_S -= t r, lam_p += t; an active row whose multiplier reaches zero leaves.  Returns
 * 0 (optimal: v, lam (L), inS (L) 0/1), 1 (infeasible: no admissible step), 2 (numerical
 * failure or iteration limit).  Work: 3 nv^2 + 3 nv doubles; act: L ints. */
static int qpr_dual_active_set(int nv, const double* P, const double* cv, int L, const double* R,
                               const double* rb, double* v, double* lam, int* inS, double* work,
                               int* act, int* iters)
{
    double* PL = work;                 /* nv^2: Cholesky of P */
    double* W = PL + nv * nv;          /* nv x nv: P^-1 N */
    double* Kq = W + nv * nv;          /* nv^2: N' P^-1 N and its Cholesky */
    double* y = Kq + nv * nv;          /* nv */
    double* zd = y + nv;               /* nv */
    double* r = zd + nv;               /* nv */
    for (int i = 0; i < nv * nv; ++i) PL[i] = P[i];
    if (qp_chol(PL, nv)) return 2;
    for (int i = 0; i < nv; ++i) v[i] = -cv[i];
    qp_chol_solve(PL, nv, v);
    for (int j = 0; j < L; ++j) { lam[j] = 0.0; inS[j] = 0; }
    int nact = 0;
    const int maxit = 50 + 10 * (L + nv);
    *iters = 0;
    for (int it = 0; it < maxit; ++it) {
        *iters = it + 1;
        /* most violated row */
        int pr = -1; double worst = 0.0;
        for (int j = 0; j < L; ++j) {
            if (inS[j]) continue;
            double av = 0.0, sc = fabs(rb[j]), nr = 0.0;
            for (int k = 0; k < nv; ++k) {
                const double a = R[j + k * L];
                av += a * v[k]; sc += fabs(a * v[k]);
                if (fabs(a) > nr) nr = fabs(a);
            }
            const double viol = av - rb[j];
            if (!isfinite(viol)) return 2;
            if (nr == 0.0 || viol <= 1e-12 * sc) continue;
            if (viol / nr > worst) { worst = viol / nr; pr = j; }
        }
        if (pr < 0) return 0;
        double lamp = 0.0;
        for (int inner = 0; inner <= nv + L; ++inner) {
            for (int k = 0; k < nv; ++k) y[k] = R[pr + k * L];
            qp_chol_solve(PL, nv, y);
            for (int i = 0; i < nact; ++i) {
                double* col = W + i * nv;
                for (int k = 0; k < nv; ++k) col[k] = R[act[i] + k * L];
                qp_chol_solve(PL, nv, col);
            }
            for (int i = 0; i < nact; ++i) {
                for (int jj = 0; jj <= i; ++jj) {
                    double s = 0.0;
                    for (int k = 0; k < nv; ++k) s += R[act[i] + k * L] * W[k + jj * nv];
                    Kq[i + jj * nact] = s; Kq[jj + i * nact] = s;
                }
                double s = 0.0;
                for (int k = 0; k < nv; ++k) s += W[k + i * nv] * R[pr + k * L];
                r[i] = s;
            }
            if (nact > 0) {
                if (qp_chol(Kq, nact)) return 2;
                qp_chol_solve(Kq, nact, r);
            }
            double azp = 0.0, ayp = 0.0;
            for (int k = 0; k < nv; ++k) {
                double s = y[k];
                for (int i = 0; i < nact; ++i) s -= W[k + i * nv] * r[i];
                zd[k] = s;
                azp += R[pr + k * L] * s;
                ayp += R[pr + k * L] * y[k];
            }
            double viol = -rb[pr];
            for (int k = 0; k < nv; ++k) viol += R[pr + k * L] * v[k];
            const double t2 = (azp > 1e-10 * ayp && viol > 0.0) ? viol / azp
                              : (azp > 1e-10 * ayp ? 0.0 : INFINITY);
            double t1 = INFINITY; int kdrop = -1;
            double rmax = 0.0;
            for (int i = 0; i < nact; ++i) if (fabs(r[i]) > rmax) rmax = fabs(r[i]);
            for (int i = 0; i < nact; ++i) {
                if (!(r[i] > 1e-14 * rmax)) continue;
                const double t = lam[act[i]] / r[i];
                if (t < t1) { t1 = t; kdrop = i; }
            }
            if (t1 == INFINITY && t2 == INFINITY) return 1;       /* infeasible */
            const double t = t2 <= t1 ? t2 : t1;
            if (t2 < INFINITY) for (int k = 0; k < nv; ++k) v[k] -= t * zd[k];
            for (int i = 0; i < nact; ++i) {
                double l = lam[act[i]] - t * r[i];
                lam[act[i]] = l > 0.0 ? l : 0.0;
            }
            lamp += t;
            if (t2 <= t1) {                                        /* full step: p enters */
                act[nact++] = pr; inS[pr] = 1; lam[pr] = lamp;
                break;
            }
            /* partial step: row act[kdrop] leaves, p stays the candidate */
            inS[act[kdrop]] = 0; lam[act[kdrop]] = 0.0;
            for (int i = kdrop; i + 1 < nact; ++i) act[i] = act[i + 1];
            --nact;
            if (inner == nv + L) return 2;
        }
    }
    return 2;
}

int sioc_ioc_qp_rows(int m, const double* H, const double* g, const double* lo, const double* hi,
                     int p, const double* G, int ldg, const double* glo, const double* ghi,
                     double relax, int max_pivots, double* u, double* uunc, double* z,
                     double* info, double* work, int* iwork)
{
    for (int k = 0; k < 8; ++k) info[k] = 0.0;
    info[3] = -1.0;
    if (p <= 0) {
        return sioc_ioc_qp(m, H, g, lo, hi, max_pivots, u, uunc, z, info, work, iwork);
    }
    if (m <= 0 || ldg < p || !(relax > 0.0) || !isfinite(relax)) return SIOC_LCP_INVALID;
    for (int i = 0; i < p; ++i) {
        if (isnan(glo[i]) || isnan(ghi[i]) || glo[i] == INFINITY || ghi[i] == -INFINITY) return SIOC_LCP_INVALID;
        for (int a = 0; a < m; ++a) if (!isfinite(G[i + a * ldg])) return SIOC_LCP_INVALID;
    }
    const int Lmax = SIOC_QPR_L(m, p), Vmax = SIOC_QPR_V(m, p);
    double* Lc = work;                       /* m*m */
    double* K1 = Lc + m * m;                 /* m*m */
    double* A = K1 + m * m;                  /* Lmax * m (leading dimension L once known) */
    double* T = A + Lmax * m;                /* m * Lmax: K1 A' */
    double* M = T + Lmax * m;                /* Lmax^2 */
    double* b = M + Lmax * Lmax;             /* Lmax */
    double* creg = b + Lmax;                 /* Lmax */
    double* qv = creg + Lmax;                /* Lmax */
    double* zl = qv + Lmax;                  /* Lmax */
    double* wl = zl + Lmax;                  /* Lmax */
    double* D = wl + Lmax;                   /* Lmax */
    double* beta = D + Lmax;                 /* Lmax */
    double* lam = beta + Lmax;               /* Lmax */
    double* rsc = lam + Lmax;                /* Lmax: scale max |G_i| of each general row */
    double* Kk = rsc + Lmax;                 /* (m + Lmax)^2: re-solve scratch, Lemke's scaled M */
    double* rhs = Kk + (m + Lmax) * (m + Lmax);  /* m + Lmax */
    double* P = rhs + m + Lmax;              /* Vmax^2 */
    double* cv = P + Vmax * Vmax;            /* Vmax */
    double* R = cv + Vmax;                   /* Lmax * Vmax */
    double* vv = R + Lmax * Vmax;            /* Vmax */
    double* gwork = vv + Vmax;               /* 4 Vmax^2 + 5 Vmax */
    double* lwork = gwork + 4 * Vmax * Vmax + 5 * Vmax;   /* 2 Lmax^2 + 3 Lmax */
    int* kind = iwork;                       /* Lmax */
    int* state = kind + Lmax;                /* m */
    int* fidx = state + m;                   /* m */
    int* sidx = fidx + m;                    /* Lmax */
    int* act = sidx + Lmax;                  /* Lmax */
    int* inS = act + Lmax;                   /* Lmax */
    int* liwork = inS + Lmax;                /* 3 Lmax */

    double uscale = 0.0;
    const int st0 = qp_begin(m, H, g, lo, hi, Lc, uunc, &uscale);
    if (st0 != SIOC_OK) return st0;
    for (int k = 0; k < 2 * m + 2 * p; ++k) z[k] = 0.0;

    /* rows: box upper, box lower, general upper, general lower (finite, nonzero) */
    int L = 0, dropped = 0;
    for (int a = 0; a < m; ++a) if (isfinite(hi[a])) kind[L++] = a + 1;
    for (int a = 0; a < m; ++a) if (isfinite(lo[a])) kind[L++] = -(a + 1);
    const int Lbox = L;
    for (int side = 0; side < 2; ++side)
        for (int i = 0; i < p; ++i) {
            const double bnd = side == 0 ? ghi[i] : glo[i];
            if (!isfinite(bnd)) continue;
            int nz = 0;
            for (int a = 0; a < m; ++a) if (G[i + a * ldg] != 0.0) { nz = 1; break; }
            if (!nz) { ++dropped; continue; }
            kind[L++] = side == 0 ? (m + 1 + i) : -(m + 1 + i);
        }
    info[7] = dropped;
    for (int j = 0; j < L; ++j) {
        const int kj = kind[j], ix = abs(kj) - 1;
        const double s = kj > 0 ? 1.0 : -1.0;
        for (int a = 0; a < m; ++a) A[j + a * L] = 0.0;
        rsc[j] = 1.0;
        if (ix < m) {
            A[j + ix * L] = s;
            b[j] = kj > 0 ? hi[ix] : -lo[ix];
        } else {                 /* a general row, scaled to max |a_j| = 1 (same QP) */
            const int i = ix - m;
            double nr = 0.0;
            for (int a = 0; a < m; ++a) if (fabs(G[i + a * ldg]) > nr) nr = fabs(G[i + a * ldg]);
            rsc[j] = nr;
            for (int a = 0; a < m; ++a) A[j + a * L] = s * (G[i + a * ldg] / nr);
            b[j] = (kj > 0 ? ghi[i] : -glo[i]) / nr;
        }
        creg[j] = 0.0;
    }
    info[1] = L;

    qpr_ctx c;
    c.m = m; c.L = L; c.H = H; c.g = g; c.lo = lo; c.hi = hi; c.A = A; c.b = b; c.c = 0;
    c.kind = kind; c.K = Kk; c.rhs = rhs; c.beta = beta; c.fidx = fidx; c.sidx = sidx;
    c.uscale = uscale;

    /* the unconstrained optimum, if it satisfies every row */
    int inside = 1;
    for (int a = 0; a < m; ++a) if (uunc[a] > hi[a] || uunc[a] < lo[a]) { inside = 0; break; }
    for (int j = Lbox; j < L && inside; ++j) {
        double s = 0.0;
        for (int a = 0; a < m; ++a) s += A[j + a * L] * uunc[a];
        if (s > b[j]) inside = 0;
    }
    if (inside) {
        memcpy(u, uunc, sizeof(double) * m);
        return SIOC_OK;
    }

    /* K1 = H^-1 / 2 (symmetric), T = K1 A', M = A K1 A', q = b - A u_unc */
    for (int bb = 0; bb < m; ++bb) {
        double* col = K1 + bb * m;
        for (int a = 0; a < m; ++a) col[a] = (a == bb) ? 0.5 : 0.0;
        qp_chol_solve(Lc, m, col);
    }
    for (int a = 0; a < m; ++a)
        for (int bb = 0; bb < a; ++bb) {
            const double v = 0.5 * (K1[a + bb * m] + K1[bb + a * m]);
            K1[a + bb * m] = v; K1[bb + a * m] = v;
        }
    for (int j = 0; j < L; ++j)
        for (int a = 0; a < m; ++a) {
            double s = 0.0;
            for (int bb = 0; bb < m; ++bb) s += K1[a + bb * m] * A[j + bb * L];
            T[a + j * m] = s;
        }
    for (int k = 0; k < L; ++k)
        for (int j = 0; j <= k; ++j) {
            double s = 0.0;
            for (int a = 0; a < m; ++a) s += A[j + a * L] * T[a + k * m];
            M[j + k * L] = s; M[k + j * L] = s;
        }
    for (int j = 0; j < L; ++j) {
        double s = b[j];
        for (int a = 0; a < m; ++a) s -= A[j + a * L] * uunc[a];
        qv[j] = s;
        if (!(M[j + j * L] > 0.0) || !isfinite(M[j + j * L])) return SIOC_LCP_NUMERICAL;
    }

    int total_piv = 0, relaxed = 0, method = 0;
    for (int pass = 0; pass < 2 && !method; ++pass) {
        relaxed = pass;
        if (pass == 1) {                 /* relaxed general rows (policy 4) */
            for (int j = Lbox; j < L; ++j) creg[j] = relax * M[j + j * L];
            c.c = creg;
        }
        /* Lemke on the scaled LCP  D (M + C) D z' + D q */
        double* Ms = Kk;                 /* L^2 <= (m + Lmax)^2 scratch, free until re-solve */
        for (int j = 0; j < L; ++j) D[j] = 1.0 / sqrt(M[j + j * L] + creg[j]);
        for (int k = 0; k < L; ++k)
            for (int j = 0; j < L; ++j)
                Ms[j + k * L] = (j == k) ? 1.0 : D[j] * D[k] * M[j + k * L];
        for (int j = 0; j < L; ++j) lam[j] = D[j] * qv[j];    /* lam: scratch for D q */
        int piv_n = 0;
        const int lst = sioc_lemke(L, Ms, lam, zl, wl, max_pivots, lwork, liwork, &piv_n);
        total_piv += piv_n;
        info[3] = lst;
        if (lst == 0 && !qpr_from_active(&c, zl, 0, state, act, u)) method = 1;
        if (!method) {
            /* dual active set on (u) or, relaxed, on (u, s) with s one slack per general row */
            const int ns = pass ? L - Lbox : 0;
            const int nv = m + ns;
            for (int i = 0; i < nv * nv; ++i) P[i] = 0.0;
            for (int a = 0; a < m; ++a)
                for (int bb = 0; bb < m; ++bb) P[a + bb * nv] = H[a + bb * m] + H[bb + a * m];
            for (int i = 0; i < ns; ++i) P[(m + i) + (m + i) * nv] = 1.0 / creg[Lbox + i];
            for (int a = 0; a < m; ++a) cv[a] = -2.0 * g[a];
            for (int i = 0; i < ns; ++i) cv[m + i] = 0.0;
            for (int j = 0; j < L; ++j) {
                for (int a = 0; a < m; ++a) R[j + a * L] = A[j + a * L];
                for (int i = 0; i < ns; ++i) R[j + (m + i) * L] = (j == Lbox + i) ? -1.0 : 0.0;
            }
            int its = 0;
            const int gst = qpr_dual_active_set(nv, P, cv, L, R, b, vv, lam, inS, gwork, sidx, &its);
            info[4] += its;
            if (gst == 0 && !qpr_from_active(&c, 0, inS, state, act, u)) method = 2;
        }
    }
    info[0] = total_piv;
    if (!method) return SIOC_LCP_NUMERICAL;
    info[2] = method;
    info[5] = relaxed;
    /* multipliers: box from stationarity, general from the re-solve */
    double vmax = 0.0;
    for (int j = 0; j < L; ++j) {
        const int kj = kind[j], ix = abs(kj) - 1;
        if (ix < m) continue;
        double s = -b[j];
        for (int a = 0; a < m; ++a) s += A[j + a * L] * u[a];
        if (s * rsc[j] > vmax) vmax = s * rsc[j];
        const int i = ix - m;
        z[2 * m + (kj > 0 ? i : p + i)] = beta[j] > 0.0 ? beta[j] / rsc[j] : 0.0;
    }
    /* dropped rows (G_i = 0): their violation does not depend on u */
    for (int i = 0; i < p; ++i) {
        int nz = 0;
        for (int a = 0; a < m; ++a) if (G[i + a * ldg] != 0.0) { nz = 1; break; }
        if (nz) continue;
        if ((isfinite(ghi[i]) && ghi[i] < 0.0) || (isfinite(glo[i]) && glo[i] > 0.0)) info[5] = 1;
        if (isfinite(ghi[i]) && -ghi[i] > vmax) vmax = -ghi[i];
        if (isfinite(glo[i]) && glo[i] > vmax) vmax = glo[i];
    }
    info[6] = vmax;
    for (int a = 0; a < m; ++a) {
        if (!state[a]) continue;
        double r = 0.0;
        for (int bb = 0; bb < m; ++bb) r -= H[a + bb * m] * u[bb];
        r = 2.0 * (g[a] + r);
        for (int j = Lbox; j < L; ++j) r -= A[j + a * L] * beta[j];
        const double mu = state[a] > 0 ? r : -r;
        z[state[a] > 0 ? a : a + m] = mu > 0.0 ? mu : 0.0;
    }
    return SIOC_OK;
}
