/* sioc post-processing of a trajectory in C (issue 11): per row k of (q, p, t)
 *   the velocities qdot from [M Phi_q^T; Phi_q 0] [qdot; mu] = [p; -Phi_t]   (the KKT system of
 *     sioc.integrators.simulate.velocities_from_momenta),
 *   the kinetic and potential energy T = qdot' M qdot / 2, U(q),
 *   the outputs y(q).
 * Included after the CasADi-generated functions (sioc.compiled.postprocess)
 *   sioc_post_kkt(q, t)      -> K (CCS values on the tables of sparse.inc), Phi_t (s)
 *   sioc_post_energy(q, v)   -> T, U
 *   sioc_post_output(q)      -> y (r)
 * and the size macros SIOC_N, SIOC_S, SIOC_R.  The KKT matrix is factorized by the static-pivot
 * sparse LU of sparse.c (its own pattern and pivot sequence, computed when the library is
 * generated) with the threshold test of core.c; a failing pivot falls back to a dense
 * partial-pivoting LU (counted).  All scratch memory is in a caller-allocated workspace
 * (sioc_post_workspace_size() bytes): re-entrant, no allocation, no static data.
 */
#include <math.h>
#include <string.h>

#define SIOC_NX (SIOC_N + SIOC_S)
#define SIOC_P1(a) ((a) > 0 ? (a) : 1)

#include "sparse.inc"

typedef struct {
  double Knz[SIOC_JNZ], Lx[SIOC_LNZ], Ux[SIOC_UNZ];
  double w[SIOC_NX], d[SIOC_NX], dp[SIOC_NX], b[SIOC_NX], pt[SIOC_P1(SIOC_S)];
  double K[SIOC_NX * SIOC_NX];
  int piv[SIOC_NX];
  int scale_warm;                      /* d holds the scale of an earlier call's K */
  long long int iw_kkt[SIOC_POST_KKT_SZ_IW];
  double w_kkt[SIOC_POST_KKT_SZ_W];
  long long int iw_en[SIOC_POST_ENERGY_SZ_IW];
  double w_en[SIOC_POST_ENERGY_SZ_W];
  long long int iw_out[SIOC_POST_OUTPUT_SZ_IW];
  double w_out[SIOC_POST_OUTPUT_SZ_W];
} sioc_post_ws;

int sioc_post_workspace_size(void) { return (int)sizeof(sioc_post_ws); }

/* n, s, r, nnz of K */
int sioc_post_sizes(int* out) {
  out[0] = SIOC_N; out[1] = SIOC_S; out[2] = SIOC_R; out[3] = SIOC_JNZ;
  return 0;
}

/* the dense fallback: lu_factor / lu_solve of denselu.c (shared with core.c) */
#include "denselu.inc"

static int post_lu(double* a, int* piv, double* b, int N) {
  const int bad = lu_factor(a, piv, N);
  if (!bad) lu_solve(a, piv, b, N);
  return bad;
}

/* Rows 0 .. N-1 of Q, P (N, n), t (N): qdot into QD (N, n), T, V (N) and y into Y (N, r)
 * (any output pointer may be NULL: not computed; QD is needed for T).  tau: static-pivot
 * threshold (<= 0: 1e-8, as the Newton solve).  Returns the number of rows whose KKT matrix
 * was singular (their qdot, T are NaN); *fallbacks = rows solved by the dense LU. */
int sioc_post_rows(void* wsp, int N, const double* Q, const double* P, const double* t,
                   double* QD, double* T, double* V, double* Y, double tau, int* fallbacks) {
  sioc_post_ws* ws = (sioc_post_ws*)wsp;
  const int n = SIOC_N, s = SIOC_S;
  int singular = 0, fb = 0, rescale = !ws->scale_warm;
  if (!(tau > 0.0)) tau = 1e-8;
  for (long k = 0; k < N; k++) {
    const double* q = Q + k * n;
    double* qd = QD ? QD + k * n : 0;
    if (qd) {
      const double* arg[SIOC_POST_KKT_SZ_ARG];
      double* res[SIOC_POST_KKT_SZ_RES];
      double tk = t[k];
      arg[0] = q; arg[1] = &tk; res[0] = ws->Knz; res[1] = ws->pt;
      sioc_post_kkt(arg, res, ws->iw_kkt, ws->w_kkt, 0);
      for (int i = 0; i < n; i++) ws->b[i] = P[k * n + i];
      for (int i = 0; i < s; i++) ws->b[n + i] = -ws->pt[i];
      /* the equilibration d only enters the pivot test (the factors are those of K itself);
       * it is computed on the workspace's first row and again after a row that fell back, and
       * kept across calls (one-row calls, e.g. a plant's or a controller's velocity: 6 sweeps
       * cost about as much as the factorization) */
      if (rescale) {
        sparse_scale(ws->Knz, ws->d, ws->w, 6, 0);
        for (int j = 0; j < SIOC_NX; j++) ws->dp[j] = ws->d[sioc_perm[j]];
        rescale = 0;
        ws->scale_warm = 1;
      }
      int bad = 0;
      if (sparse_factor(ws->Knz, ws->Lx, ws->Ux, ws->w, ws->dp, tau) != 0) {
        /* a stale scale may fail the test: rescale on this row and try once more */
        sparse_scale(ws->Knz, ws->d, ws->w, 6, 0);
        for (int j = 0; j < SIOC_NX; j++) ws->dp[j] = ws->d[sioc_perm[j]];
        bad = sparse_factor(ws->Knz, ws->Lx, ws->Ux, ws->w, ws->dp, tau);
      }
      if (bad == 0) {
        sparse_solve(ws->Lx, ws->Ux, ws->b, ws->w);
      } else {
        fb++;
        rescale = 1;
        ws->scale_warm = 0;
        sparse_to_dense(ws->Knz, ws->K);
        bad = post_lu(ws->K, ws->piv, ws->b, SIOC_NX);
      }
      for (int i = 0; i < n; i++) qd[i] = bad ? NAN : ws->b[i];
      singular += bad != 0;
    }
    if (T || V) {
      const double* arg[SIOC_POST_ENERGY_SZ_ARG];
      double* res[SIOC_POST_ENERGY_SZ_RES];
      double Tk = NAN, Vk = NAN;
      arg[0] = q; arg[1] = qd; res[0] = &Tk; res[1] = &Vk;
      if (qd) sioc_post_energy(arg, res, ws->iw_en, ws->w_en, 0);
      if (T) T[k] = Tk;
      if (V) V[k] = Vk;
    }
    if (Y && SIOC_R > 0) {
      const double* arg[SIOC_POST_OUTPUT_SZ_ARG];
      double* res[SIOC_POST_OUTPUT_SZ_RES];
      arg[0] = q; res[0] = Y + k * SIOC_R;
      sioc_post_output(arg, res, ws->iw_out, ws->w_out, 0);
    }
  }
  if (fallbacks) *fallbacks = fb;
  return singular;
}

/* The momentum of one measured state (q, qdot, t) that carries velocities (encoders): p = M(q)
 * qdot (n) and the largest velocity-constraint residual |Phi_q qdot + Phi_t|_inf (kept rows)
 * into *rmax, from the KKT values of sioc_post_kkt (M: K's leading n x n block, Phi_q: its
 * lower-left s x n block; K's pattern in CCS, sioc_jp / sioc_ji of sparse.inc).  The caller
 * decides what residual it accepts (SymplecticIOC: rounding level, else its full path
 * projects qdot first).  Re-entrant on the caller's workspace; returns 0. */
int sioc_post_momentum(void* wsp, const double* q, const double* qd, double t, double* p, double* rmax) {
  sioc_post_ws* ws = (sioc_post_ws*)wsp;
  const int n = SIOC_N, s = SIOC_S;
  const double* arg[SIOC_POST_KKT_SZ_ARG];
  double* res[SIOC_POST_KKT_SZ_RES];
  double tk = t;
  arg[0] = q; arg[1] = &tk; res[0] = ws->Knz; res[1] = ws->pt;
  sioc_post_kkt(arg, res, ws->iw_kkt, ws->w_kkt, 0);
  double* r = ws->b;                          /* s entries of scratch */
  for (int i = 0; i < n; i++) p[i] = 0.0;
  for (int i = 0; i < s; i++) r[i] = ws->pt[i];
  for (int c = 0; c < n; c++) {
    const double v = qd[c];
    for (int k = sioc_jp[c]; k < sioc_jp[c + 1]; k++) {
      const int i = sioc_ji[k];
      if (i < n) p[i] += ws->Knz[k] * v;
      else r[i - n] += ws->Knz[k] * v;
    }
  }
  double m = 0.0;
  for (int i = 0; i < s; i++) { const double a = fabs(r[i]); m = a > m ? a : (a == a ? m : a); }
  *rmax = m;
  return 0;
}
