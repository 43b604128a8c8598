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
 * 5. The result is verified against the KKT conditions of the QP: free inputs within
 *    their bounds (up to 1e-9 of the problem's input scale, then clipped), and the
 *    multipliers mu_a = s_a (g - H u)_a of active bounds >= -1e-9 (|H| |u| + |g|)_a.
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
 * Returns 0, or 1 if not numerically positive definite.  Right-looking (column j is
 * scaled, then subtracted from the columns to its right as contiguous axpys, which
 * vectorize); every entry receives its updates in the same order p = 0, 1, ... as in the
 * dot-product (left-looking) form it replaced (the same factor up to the compiler's
 * contraction of multiply-adds into FMAs). */
static int qp_chol(double* A, int k)
{
    for (int j = 0; j < k; ++j) {
        double* colj = A + j * k;
        double d = colj[j];
        if (!(d > 0.0) || !isfinite(d)) return 1;
        d = sqrt(d);
        colj[j] = d;
        for (int i = j + 1; i < k; ++i) colj[i] /= d;
        for (int c = j + 1; c < k; ++c) {
            double* restrict colc = A + c * k;
            const double* restrict lj = colj;
            const double f = lj[c];
            for (int i = c; i < k; ++i) colc[i] -= lj[i] * f;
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

/* KKT check of u (state: active set).  Clips free inputs within tolerance of a bound.
 * Returns 0 if u is verified optimal.  mu receives s_a (g - H u)_a (0 for free). */
static int qp_verify(const qp_ctx* c, const int* state, double* u, double* mu)
{
    const int m = c->m;
    const double tb = SIOC_QP_KKT_TOL * c->uscale;
    for (int a = 0; a < m; ++a) {
        if (!isfinite(u[a])) return 1;
        if (state[a]) continue;
        if (u[a] > c->hi[a]) { if (u[a] - c->hi[a] > tb) return 1; u[a] = c->hi[a]; }
        if (u[a] < c->lo[a]) { if (c->lo[a] - u[a] > tb) return 1; u[a] = c->lo[a]; }
    }
    for (int a = 0; a < m; ++a) {
        double r = c->g[a], sc = fabs(c->g[a]);
        for (int b = 0; b < m; ++b) { r -= c->H[a + b * m] * u[b]; sc += fabs(c->H[a + b * m] * u[b]); }
        const double tg = SIOC_QP_KKT_TOL * sc;
        if (state[a] == 0) { mu[a] = 0.0; continue; }     /* free: r = 0 by construction */
        mu[a] = state[a] > 0 ? r : -r;
        if (c->lo[a] == c->hi[a]) continue;                  /* fixed input: any sign */
        if (mu[a] < -tg) return 1;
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
        if (worst < 0) return qp_verify(c, state, u, mu);
        state[worst] = 0;
    }
    return 1;
}

int sioc_ioc_qp(int m, const double* H, const double* g, const double* lo, const double* hi,
                int max_pivots, double* u, double* uunc, double* z, double* info, double* work, int* iwork)
{
    info[0] = 0.0; info[1] = 0.0; info[2] = 0.0; info[3] = -1.0; info[4] = 0.0;
    if (m <= 0) return SIOC_LCP_INVALID;
    for (int a = 0; a < m; ++a) {
        if (!isfinite(g[a]) || isnan(lo[a]) || isnan(hi[a]) || lo[a] > hi[a]) return SIOC_LCP_INVALID;
        if (lo[a] == INFINITY || hi[a] == -INFINITY) return SIOC_LCP_INVALID;
    }
    for (int k = 0; k < m * m; ++k) if (!isfinite(H[k])) return SIOC_LCP_INVALID;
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

    for (int a = 0; a < m; ++a)        /* symmetric part of H */
        for (int b = 0; b < m; ++b) Lc[a + b * m] = 0.5 * (H[a + b * m] + H[b + a * m]);
    if (qp_chol(Lc, m)) return SIOC_SINGULAR_H;
    memcpy(uunc, g, sizeof(double) * m);
    qp_chol_solve(Lc, m, uunc);
    for (int a = 0; a < m; ++a) if (!isfinite(uunc[a])) return SIOC_SINGULAR_H;
    for (int k = 0; k < L2; ++k) z[k] = 0.0;

    qp_ctx c;
    c.m = m; c.H = H; c.g = g; c.lo = lo; c.hi = hi; c.Hf = Hf; c.rhs = rhs; c.freeidx = freeidx;
    c.uscale = 0.0;
    for (int a = 0; a < m; ++a) {
        double t = fabs(uunc[a]);
        if (isfinite(lo[a]) && fabs(lo[a]) > t) t = fabs(lo[a]);
        if (isfinite(hi[a]) && fabs(hi[a]) > t) t = fabs(hi[a]);
        if (t > c.uscale) c.uscale = t;
    }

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
        if (ok && !qp_solve_free(&c, state, u) && !qp_verify(&c, state, u, mu)) {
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
