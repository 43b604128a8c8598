/* sioc core: the symplectic Newton step (paper eqs 30-34) and the symplectic
 * IOC iteration with exact input saturation (eqs 35-51).
 *
 * This file is included after the CasADi-generated model code, which defines
 *   sioc_gen_newton(qk, pk, x, tk, eta, sigma, fext) -> F (eq 30, no input term), J (eq 34)
 *   sioc_gen_momentum(same inputs)                      -> p_{k+1}
 *   sioc_gen_inputs(q)                                  -> A(q), W(q)
 *   sioc_gen_output(q)                                  -> y(q), dy/dq
 *   sioc_gen_phi(q, t)                                  -> Phi(q, t)
 * and the size macros SIOC_N, SIOC_S, SIOC_M, SIOC_R, SIOC_D, SIOC_NF; lemke.c and
 * iocqp.c (the IOC QP of eq 37 through the LCP of eqs 48-50) are included before it.
 * J is sparse (CCS values on the compile-time pattern, solved by sparse.c with a dense
 * partial-pivoting fallback); all other matrices are dense, column-major.  No allocation and no static data: every
 * exported function takes a caller-allocated workspace (sioc_workspace_size() bytes,
 * 8-byte aligned) as its first argument, so the library is re-entrant: concurrent
 * calls are safe as long as each thread passes its own workspace.
 */
#include <math.h>
#include <string.h>
#include <time.h>
#if defined(SIOC_DIAGNOSTICS) && (defined(__x86_64__) || defined(__i386__))
#include <x86intrin.h>                    /* __rdtsc of the phase profile */
#endif

#define SIOC_NX (SIOC_N + SIOC_S)
#define SIOC_MAX1(a) ((a) > 0 ? (a) : 1)
/* a b + c, fused (one rounding) where the machine has FMA */
#if defined(__FMA__) || defined(FP_FAST_FMA)
#define SIOC_FMADD(a, b, c) fma((a), (b), (c))
#else
#define SIOC_FMADD(a, b, c) ((c) + (a) * (b))
#endif
#define SIOC_M1 SIOC_MAX1(SIOC_M)
#define SIOC_R1 SIOC_MAX1(SIOC_R)
#define SIOC_D1 SIOC_MAX1(SIOC_D)

#include "sparse.inc"

/* Linear-solver modes of a workspace (sioc_set_solver): 0 sparse static-pivot LU with the
 * dense fallback (default), 1 dense partial-pivoting LU only (reference). */
#define SIOC_SOLVER_SPARSE 0
#define SIOC_SOLVER_DENSE 1
/* default static-pivot threshold on the equilibrated J: |u_jj| >= tau * max |column j
 * below the diagonal| (diagonal pivots of a saddle-point matrix grow at the quaternion rows,
 * measured ratios down to 1.7e-5; see sioc.compiled.sparse.analyze) */
#define SIOC_PIVOT_TAU 1e-8
/* IOC sensitivity modes of a workspace (sioc_set_ioc_mode): 2 zeta2 = C J^-1 B by r
 * transposed solves and xi2 u = J^-1 (B u) by one more (output_sensitivity), 1 the
 * reference: xi2 = J^-1 B by m solves and zeta2 = C xi2 (the implementation before issue
 * 11's IOC scaling); 0 (the default of a fresh workspace) picks the reference for m <= 3
 * inputs, else the transposed solves.  The reference costs m single solves, the transposed
 * mode one single solve plus ceil(r / 16) blocked solves of up to 16 right-hand sides (a
 * block of 4 costs about two single solves); measured (bench_step, bench_delta,
 * bench_scaling, IOC step reference / transposed): serial arm m = 2 0.90, 2-link chain
 * m = 2 0.91, delta m = 3 0.98, 4-link chain m = 4 1.05, 8-link chain 1.27, 32-link 3.29. */
#define SIOC_IOC_AUTO 0
#define SIOC_IOC_REFERENCE 1
#define SIOC_IOC_TRANSPOSED 2
#define SIOC_IOC_USE_REFERENCE(ws) \
  ((ws)->ioc_mode == SIOC_IOC_REFERENCE || ((ws)->ioc_mode == SIOC_IOC_AUTO && SIOC_M <= 3))
/* right-hand sides per block of the transposed solve (sparse_solve_t_block): blocks of
 * 16, the last one of 1, 4, 8 or 16 (the inner loops are fixed-length vector operations;
 * 16 keeps four independent 4-wide accumulations in flight) */
#define SIOC_KB 16
/* IOC phases timed when profiling is on (diagnostics build: sioc_set_ioc_mode, sioc_ioc_profile) */
#define SIOC_NPROF 8

int sioc_lemke_work_size(int n);
int sioc_lemke_iwork_size(int n);

/* Caller-allocated workspace: every scratch array of one caller (a stepper or a
 * controller).  Nothing here is static, so one library serves any number of threads
 * as long as each passes its own workspace (sioc_workspace_size() bytes, 8-aligned). */
typedef struct {
  /* linear solver: mode and threshold (set by sioc_set_solver; zero = defaults) */
  int solver_mode;
  int use_dense;                     /* the current factorization is the dense one */
  int lu_fallbacks;                  /* dense fallbacks since the counter was reset */
  int scaled;                        /* dscale holds the scale of this step's J */
  int scale_warm;                    /* dscale holds the scale of an earlier J (warm start) */
  double tau;
  int ioc_mode;                      /* SIOC_IOC_AUTO, _REFERENCE or _TRANSPOSED */
#ifdef SIOC_DIAGNOSTICS
  int profile;                       /* accumulate the phase times of ioc_iteration */
  double prof[SIOC_NPROF], prof_last, prof_iters, tick_ns;
#endif
  double dscale[SIOC_NX], dperm[SIOC_NX];
  double F[SIOC_NX];
  double Jnz[SIOC_JNZ];              /* J (eq 34), CCS values on the pattern sioc_jp/ji */
  double Lx[SIOC_LNZ], Ux[SIOC_UNZ]; /* sparse LU of P J P' */
  double wcol[SIOC_NX];
  double J[SIOC_NX * SIOC_NX];       /* dense J of the fallback */
  int piv[SIOC_NX];
  double x[SIOC_NX];
  double xn[SIOC_NX];
  /* initial guess of the IOC iteration (sioc_set_ioc_guess): q_k and q_{k+1} of the last
   * converged step of this workspace, for x^(0) = (q_k + (q_{k+1} - q_k)_last, lambda_k) */
  int guess_mode, guess_valid;
  double guess_qk[SIOC_N], guess_q1[SIOC_N];
  double dx[SIOC_NX];
  double A[SIOC_N * SIOC_M1];
  double Anz[SIOC_MAX1(SIOC_A_NNZ)];   /* A(q_k)'s structural nonzeros (eval_inputs_nz) */
  double W[SIOC_N * SIOC_D1];
  double B[SIOC_NX * SIOC_M1];
  double xi2[SIOC_NX * SIOC_M1];     /* J^-1 B of the reference mode */
  /* B in compressed columns (build_B): column c holds rows brow[bptr[c] .. bptr[c+1]-1] */
  int bptr[SIOC_M1 + 1];
  int brow[SIOC_N * SIOC_M1];
  double bval[SIOC_N * SIOC_M1];
  double bu[SIOC_NX];                /* J^-1 B u of the state update */
  /* output_sensitivity scratch */
  double wblk[SIOC_NX * SIOC_KB];
  double wz[SIOC_NX];
  int iperm[SIOC_NX], ipcol[SIOC_NX];
  /* nonzeros of Q (column-major order) and zeta2' (m x r) for the QP assembly */
  int qnz_i[SIOC_R1 * SIOC_R1], qnz_k[SIOC_R1 * SIOC_R1];
  double qnz_v[SIOC_R1 * SIOC_R1];
  double zt[SIOC_M1 * SIOC_R1];
  double y[SIOC_R1];
  double Yq[SIOC_R1 * SIOC_N];
  double phi[SIOC_MAX1(SIOC_S)];
  double vd[SIOC_R1];      /* Qv' (y(q_k) - y~_k) of the velocity term (zero when Qv = 0) */
  double yk[SIOC_R1], Yk[SIOC_R1 * SIOC_N];
  double dummy[4];
  /* IOC QP of one iteration */
  double zeta1[SIOC_R1], zeta2[SIOC_R1 * SIOC_M1], e[SIOC_R1], QZ[SIOC_R1 * SIOC_M1];
  double H[SIOC_M1 * SIOC_M1], g[SIOC_M1], uunc[SIOC_M1], uqp[SIOC_M1];
  double z[2 * SIOC_M1 + 2 * SIOC_R1];  /* [beta_upper; beta_lower; gamma_upper; gamma_lower] */
  double uprev[SIOC_M1];
  double gS[SIOC_M1];      /* S u_prev of the input-rate term (zero when S = 0), see sioc_set_input_rate */
  /* joint limits on the next state (extension, see sioc_set_state_limits): the last nlim
   * output rows are the limited joint coordinates theta (rad or m), bounded
   * lim_lo <= theta(q_{k+1}) <= lim_hi; glo, ghi are the rows' bounds on zeta2 u */
  int nlim;
  int qp_frozen;           /* 1: the step's frozen objective (H, g in Hfz, gfz) is stored;
                            * 2: the input itself is frozen (plain Newton) */
  double lim_relax;
  double Hfz[SIOC_M1 * SIOC_M1], gfz[SIOC_M1];
  /* posture rows with a lagged Hessian (sioc_set_posture_rows): output rows post_r0 ..
   * post_r0+post_k-1, whose part Hp = zeta2_p' Q_p zeta2_p of H is recomputed at the first
   * iteration of every post_refresh-th step and at the third and later iterations of a
   * step, and reused in between (post_k = 0: off, every iteration exact) */
  int post_r0, post_k, post_refresh, post_age, post_valid, post_uvalid;
  double Hp[SIOC_M1 * SIOC_M1];
  double post_u[SIOC_M1];                /* u of the last converged step (u0 of its next) */
  double zo[SIOC_R1 * SIOC_M1], Qo[SIOC_R1 * SIOC_R1], eo[SIOC_R1], vdo[SIOC_R1];
  double post_c[SIOC_N], post_v[SIOC_R1], post_w[SIOC_M1];
  double lim_lo[SIOC_R1], lim_hi[SIOC_R1], glo[SIOC_R1], ghi[SIOC_R1];
  double qpinfo[8];
  double qp_work[SIOC_IOC_QPR_WORK(SIOC_M1, SIOC_R1)];
  int qp_iwork[SIOC_IOC_QPR_IWORK(SIOC_M1, SIOC_R1)];
  /* CasADi work arrays */
  long long int iw_newton[SIOC_GEN_NEWTON_SZ_IW];
  double w_newton[SIOC_GEN_NEWTON_SZ_W];
  long long int iw_mom[SIOC_GEN_MOMENTUM_SZ_IW];
  double w_mom[SIOC_GEN_MOMENTUM_SZ_W];
  long long int iw_inp[SIOC_GEN_INPUTS_SZ_IW];
  double w_inp[SIOC_GEN_INPUTS_SZ_W];
  long long int iw_out[SIOC_GEN_OUTPUT_SZ_IW];
  double w_out[SIOC_GEN_OUTPUT_SZ_W];
  long long int iw_phi[SIOC_GEN_PHI_SZ_IW];
  double w_phi[SIOC_GEN_PHI_SZ_W];
} sioc_ws;

static const double* ptr_or_dummy(sioc_ws* ws, const double* p) { return p ? p : ws->dummy; }

/* ------------------------------------------------------------------ model calls */
static void eval_newton(sioc_ws* ws, const double* qk, const double* pk, const double* x,
                        double tk, double eta, const double* sigma, const double* fext,
                        double* F, double* Jnz) {
  const double* arg[SIOC_GEN_NEWTON_SZ_ARG];
  double* res[SIOC_GEN_NEWTON_SZ_RES];
  arg[0] = qk; arg[1] = pk; arg[2] = x; arg[3] = &tk; arg[4] = &eta;
  arg[5] = ptr_or_dummy(ws, sigma); arg[6] = ptr_or_dummy(ws, fext);
  res[0] = F; res[1] = Jnz;
  sioc_gen_newton(arg, res, ws->iw_newton, ws->w_newton, 0);
}

static void eval_momentum(sioc_ws* ws, const double* qk, const double* pk, const double* x,
                          double tk, double eta, const double* sigma, const double* fext,
                          double* p1) {
  const double* arg[SIOC_GEN_MOMENTUM_SZ_ARG];
  double* res[SIOC_GEN_MOMENTUM_SZ_RES];
  arg[0] = qk; arg[1] = pk; arg[2] = x; arg[3] = &tk; arg[4] = &eta;
  arg[5] = ptr_or_dummy(ws, sigma); arg[6] = ptr_or_dummy(ws, fext);
  res[0] = p1;
  sioc_gen_momentum(arg, res, ws->iw_mom, ws->w_mom, 0);
}

static void eval_inputs(sioc_ws* ws, const double* q, double* A, double* W) {
  const double* arg[SIOC_GEN_INPUTS_SZ_ARG];
  double* res[SIOC_GEN_INPUTS_SZ_RES];
  arg[0] = q; res[0] = A; res[1] = W;
  sioc_gen_inputs(arg, res, ws->iw_inp, ws->w_inp, 0);
}

/* A(q_k)'s structural nonzeros (the order of sioc_a_row / sioc_a_col: columns ascending,
 * rows ascending within) into ws->Anz; W is not evaluated */
static void eval_inputs_nz(sioc_ws* ws, const double* q) {
  const double* arg[SIOC_GEN_INPUTS_SZ_ARG];
  double* res[SIOC_GEN_INPUTS_SZ_RES];
  arg[0] = q; res[0] = ws->Anz; res[1] = 0;
  sioc_gen_inputs_nz(arg, res, ws->iw_inp, ws->w_inp, 0);
}

static void eval_output(sioc_ws* ws, const double* q, double* y, double* Yq) {
  const double* arg[SIOC_GEN_OUTPUT_SZ_ARG];
  double* res[SIOC_GEN_OUTPUT_SZ_RES];
  arg[0] = q; res[0] = y; res[1] = Yq;
  sioc_gen_output(arg, res, ws->iw_out, ws->w_out, 0);
}

/* eval_output into workspace arrays Yq (ws->Yq, ws->Yk) whose entries off dy/dq's pattern
 * are zero (the workspace starts zeroed) and written by nothing else: only the nonzeros are
 * written (no O(r n) clear per call) */
static void eval_output_ws(sioc_ws* ws, const double* q, double* y, double* Yq) {
  const double* arg[SIOC_GEN_OUTPUT_SZ_ARG];
  double* res[SIOC_GEN_OUTPUT_SZ_RES];
  arg[0] = q; res[0] = y; res[1] = Yq;
  sioc_gen_output_ws(arg, res, ws->iw_out, ws->w_out, 0);
}

static double eval_phi_max(sioc_ws* ws, const double* q, double t) {
  const double* arg[SIOC_GEN_PHI_SZ_ARG];
  double* res[SIOC_GEN_PHI_SZ_RES];
  double m = 0.0;
  arg[0] = q; arg[1] = &t; res[0] = ws->phi;
  sioc_gen_phi(arg, res, ws->iw_phi, ws->w_phi, 0);
  for (int i = 0; i < SIOC_S; i++) { double a = fabs(ws->phi[i]); if (!(a <= m)) m = a; }
  return m;
}

/* ------------------------------------------------------------------ dense LU */
#include "denselu.inc"

/* b <- J^-T b with the LU of lu_factor (P J = L U, P the row swaps piv): U' t = b,
 * L' s = t, b = P' s (the swaps in reverse order) */
static void lu_solve_t(const double* a, const int* piv, double* b, int N) {
  for (int j = 0; j < N; j++) {
    const double* col = a + j * N;
    double s = b[j];
    for (int i = 0; i < j; i++) s -= col[i] * b[i];
    b[j] = s / col[j];
  }
  for (int j = N - 1; j >= 0; j--) {
    const double* col = a + j * N;
    double s = b[j];
    for (int i = j + 1; i < N; i++) s -= col[i] * b[i];
    b[j] = s;
  }
  for (int k = N - 1; k >= 0; k--) {
    int p = piv[k];
    if (p != k) { double t = b[k]; b[k] = b[p]; b[p] = t; }
  }
}

/* ------------------------------------------------------------------ Newton solve */
/* Factorize J = ws->Jnz: the sparse static-pivot LU, or (solver mode dense, or a static
 * pivot failing the threshold test) the dense partial-pivoting LU, counted in
 * ws->lu_fallbacks.  Returns 0 or SIOC_SINGULAR. */
static int newton_factor(sioc_ws* ws) {
  if (ws->solver_mode != SIOC_SOLVER_DENSE) {
    const double tau = ws->tau > 0.0 ? ws->tau : SIOC_PIVOT_TAU;
    /* the scale only enters the threshold test (the factors do not depend on it): once
     * per step, as J changes little between iterations; warm-started from the previous
     * step's scale by one sweep (J changes little between steps either), and recomputed
     * from scratch (6 sweeps from d = 1) before a failing test sends the step to the
     * dense LU, so a stale scale never causes a fallback */
    int fresh = 0;
    if (!ws->scaled) {
      fresh = !ws->scale_warm;
      sparse_scale(ws->Jnz, ws->dscale, ws->wcol, fresh ? 6 : 1, !fresh);
      for (int j = 0; j < SIOC_NX; j++) ws->dperm[j] = ws->dscale[sioc_perm[j]];
      ws->scaled = 1; ws->scale_warm = 1;
    }
    for (;;) {
      if (sparse_factor(ws->Jnz, ws->Lx, ws->Ux, ws->wcol, ws->dperm, tau) == 0) {
        ws->use_dense = 0;
        return 0;
      }
      if (fresh) break;
      sparse_scale(ws->Jnz, ws->dscale, ws->wcol, 6, 0);
      for (int j = 0; j < SIOC_NX; j++) ws->dperm[j] = ws->dscale[sioc_perm[j]];
      fresh = 1;
    }
    ws->lu_fallbacks++;
  }
  ws->use_dense = 1;
  sparse_to_dense(ws->Jnz, ws->J);
  return lu_factor(ws->J, ws->piv, SIOC_NX) ? SIOC_SINGULAR : 0;
}

/* b <- J^-1 b with the factorization of newton_factor */
static void newton_solve(sioc_ws* ws, double* b) {
  if (ws->use_dense) lu_solve(ws->J, ws->piv, b, SIOC_NX);
  else sparse_solve(ws->Lx, ws->Ux, b, ws->wcol);
}

/* inverse pivot orders: iperm[sioc_perm[j]] = j, ipcol[sioc_pcol[j]] = j */
static void inverse_orders(sioc_ws* ws) {
  for (int j = 0; j < SIOC_NX; j++) { ws->iperm[sioc_perm[j]] = j; ws->ipcol[sioc_pcol[j]] = j; }
}

/* Transposed solve of nrhs columns, X <- J^-T X (X: NX x nrhs column-major, leading
 * dimension ldx), with the factorization of newton_factor. */
static void newton_solve_t(sioc_ws* ws, double* X, int nrhs, int ldx) {
  if (ws->use_dense) {
    for (int k = 0; k < nrhs; k++) lu_solve_t(ws->J, ws->piv, X + (long)k * ldx, SIOC_NX);
    return;
  }
  double* W = ws->wblk;
  for (int i0 = 0; i0 < nrhs; i0 += SIOC_KB) {
    const int kb = nrhs - i0 < SIOC_KB ? nrhs - i0 : SIOC_KB;
    for (int j = 0; j < SIOC_NX; j++)
      for (int k = 0; k < SIOC_KB; k++)
        W[j * SIOC_KB + k] = k < kb ? X[sioc_pcol[j] + (long)(i0 + k) * ldx] : 0.0;
    sparse_solve_t_block(ws->Lx, ws->Ux, W, 0, 0, SIOC_KB);
    for (int j = 0; j < SIOC_NX; j++)
      for (int k = 0; k < kb; k++) X[sioc_perm[j] + (long)(i0 + k) * ldx] = W[j * SIOC_KB + k];
  }
}

/* One block of output_sensitivity on the sparse LU: rows i0 .. i0+kb-1 of C (kb <= KB). */
static inline __attribute__((always_inline)) void output_sensitivity_block(
    sioc_ws* ws, const double* C, int ldc, double* out, int ldo, int i0, int kb, int j1,
    const double* xv, double* xout, const int KB) {
  double* W = ws->wblk;
  memset(W, 0, sizeof(double) * SIOC_NX * KB);
  int j0 = SIOC_NX;
  if (xv)                                       /* the extra right-hand side: lane kb */
    for (int col = 0; col < SIOC_N; col++) {
      const double v = xv[col];
      if (v != 0.0) {
        const int j = ws->ipcol[col];
        W[j * KB + kb] = v;
        if (j < j0) j0 = j;
      }
    }
#ifdef SIOC_YQ_NNZ
  if (C == ws->Yq && ldc == SIOC_R) {      /* dy/dq: over its structural nonzeros */
    for (int t = 0; t < SIOC_YQ_NNZ; t++) {
      const int k = sioc_yq_row[t] - i0;
      if (k < 0 || k >= kb) continue;
      const int col = sioc_yq_col[t];
      const double v = C[(i0 + k) + (long)col * ldc];
      if (v != 0.0) {
        const int j = ws->ipcol[col];
        W[j * KB + k] = v;
        if (j < j0) j0 = j;
      }
    }
  } else
#endif
  for (int k = 0; k < kb; k++)
    for (int col = 0; col < SIOC_N; col++) {
      const double v = C[(i0 + k) + (long)col * ldc];
      if (v != 0.0) {
        const int j = ws->ipcol[col];
        W[j * KB + k] = v;
        if (j < j0) j0 = j;
      }
    }
  if (j0 == SIOC_NX) return;                    /* zero rows of C: zero rows of out */
  sparse_solve_t_block(ws->Lx, ws->Ux, W, j0, j1, KB);
  for (int c = 0; c < SIOC_M; c++) {
    double* restrict oc = out + (long)c * ldo;
    for (int p = ws->bptr[c]; p < ws->bptr[c + 1]; p++) {
      const double b = ws->bval[p];
      const double* restrict wi = W + (long)ws->iperm[ws->brow[p]] * KB;
      for (int k = 0; k < kb; k++) oc[k] += b * wi[k];
    }
  }
  if (xv)
    for (int c = 0; c < SIOC_M; c++) {
      double acc = xout[c];
      for (int p = ws->bptr[c]; p < ws->bptr[c + 1]; p++)
        acc += ws->bval[p] * W[(long)ws->iperm[ws->brow[p]] * KB + kb];
      xout[c] = acc;
    }
}

/* The output sensitivity zeta2 = C xi2 of eqs (36), (40) without forming xi2 = J^-1 B:
 * rows row0 .. row0+rows-1 of Z = C[:, :n] J^-1 B (C column-major, leading dimension ldc)
 * into out (rows x m, column-major, leading dimension ldo >= rows; out's row 0 is C's row
 * row0), by `rows` transposed solves J^-T [C'; 0] (in blocks of SIOC_KB right-hand sides,
 * starting at the first nonzero of the block and stopping at the first row B touches),
 * then out = Z' B over the nonzeros of B (ws->bptr/brow/bval: B = ws->B in compressed
 * columns, set by build_B, which must have run for q_k).  J is factored in ws.
 * xv (n, or NULL): one more right-hand side, solved in the lanes of the last block (where
 * C's rows leave one free, as the 3 tracked rows of a 4-wide block do: no extra pass over
 * L and U), xout (m) = B' J^-T [xv; 0]. */
/* (not inlined: inlined into ioc_iteration, whose exact path then ran its blocked solves
 * 1.5x slower on the 64-link chain, 331 against 207 us per iteration) */
static __attribute__((noinline)) void output_sensitivity_x(sioc_ws* ws, const double* C, int ldc,
                                                           int row0, int rows, double* out,
                                                           int ldo, const double* xv,
                                                           double* xout) {
  for (int c = 0; c < SIOC_M; c++)
    for (int i = 0; i < rows; i++) out[i + (long)c * ldo] = 0.0;
  if (xv)
    for (int c = 0; c < SIOC_M; c++) xout[c] = 0.0;
  const int tot = rows + (xv != NULL);
  if (tot <= 0 || SIOC_M <= 0 || ws->bptr[SIOC_M] == 0) return;
  if (ws->use_dense) {
    double* z = ws->wz;
    for (int i = 0; i < tot; i++) {
      for (int k = 0; k < SIOC_N; k++) z[k] = i < rows ? C[row0 + i + (long)k * ldc] : xv[k];
      for (int k = SIOC_N; k < SIOC_NX; k++) z[k] = 0.0;
      lu_solve_t(ws->J, ws->piv, z, SIOC_NX);
      for (int c = 0; c < SIOC_M; c++) {
        double sum = 0.0;
        for (int p = ws->bptr[c]; p < ws->bptr[c + 1]; p++) sum += ws->bval[p] * z[ws->brow[p]];
        if (i < rows) out[i + (long)c * ldo] = sum;
        else xout[c] = sum;
      }
    }
    return;
  }
  inverse_orders(ws);
  int j1 = SIOC_NX;                               /* first pivot position B touches */
  for (int p = 0; p < ws->bptr[SIOC_M]; p++) {
    const int j = ws->iperm[ws->brow[p]];
    if (j < j1) j1 = j;
  }
  for (int i = 0; i < tot; i += SIOC_KB) {
    const int kt = tot - i < SIOC_KB ? tot - i : SIOC_KB;   /* lanes of this block */
    const int ext = xv != NULL && i + kt == tot;            /* its last lane is xv */
    const int kb = kt - ext;                                /* lanes of C's rows */
    const double* x = ext ? xv : NULL;
    double* o = out + i;
    if (kt == 1) output_sensitivity_block(ws, C, ldc, o, ldo, row0 + i, kb, j1, x, xout, 1);
    else if (kt <= 4) output_sensitivity_block(ws, C, ldc, o, ldo, row0 + i, kb, j1, x, xout, 4);
    else if (kt <= 8) output_sensitivity_block(ws, C, ldc, o, ldo, row0 + i, kb, j1, x, xout, 8);
    else output_sensitivity_block(ws, C, ldc, o, ldo, row0 + i, kb, j1, x, xout, 16);
  }
}

static void output_sensitivity(sioc_ws* ws, const double* C, int ldc, int row0, int rows,
                               double* out, int ldo) {
  output_sensitivity_x(ws, C, ldc, row0, rows, out, ldo, NULL, NULL);
}

static double norm2(const double* v, int N) {
  double s = 0.0;
  for (int i = 0; i < N; i++) s += v[i] * v[i];
  return sqrt(s);
}

static double norm_inf(const double* v, int N) {
  double m = 0.0;
  for (int i = 0; i < N; i++) { double a = fabs(v[i]); if (!(a <= m)) m = a; }
  return m;
}

/* B(q_k) = (eta/2) [I; 0] A(q_k)  (eq 32): its nonzeros by column (bptr, brow, bval) and,
 * when `dense` (the reference mode), B itself, stored NX x M */
static void build_B(sioc_ws* ws, double eta, int dense) {
  if (dense) memset(ws->B, 0, sizeof(ws->B));
  int nz = 0, t = 0;
  ws->bptr[0] = 0;
  /* over A's structural nonzeros (ws->Anz, eval_inputs_nz), in the order of the dense
   * loop it replaced (columns, rows ascending): the same list, O(nnz A) instead of O(n m) */
  for (int c = 0; c < SIOC_M; c++) {
    for (; t < SIOC_A_NNZ && sioc_a_col[t] == c; t++) {
      const int i = sioc_a_row[t];
      const double v = 0.5 * eta * ws->Anz[t];
      if (dense) ws->B[i + c * SIOC_NX] = v;
      if (v != 0.0) { ws->brow[nz] = i; ws->bval[nz] = v; nz++; }
    }
    ws->bptr[c + 1] = nz;
  }
}

#ifdef SIOC_DIAGNOSTICS
/* phase timer of ioc_iteration (diagnostics build, only when ws->profile is set): the
 * time-stamp counter on x86-64 (clock_gettime costs ~0.3 us per call on this sandboxed
 * machine, more than some phases), converted to ns by ws->tick_ns (calibrated by
 * sioc_set_ioc_mode) */
static double now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec * 1e9 + t.tv_nsec;
}
#if defined(__x86_64__) || defined(__i386__)
static double prof_ticks(void) { return (double)__rdtsc(); }
#else
static double prof_ticks(void) { return now_ns(); }
#endif
static void prof_mark(sioc_ws* ws, int phase) {
  if (!ws->profile) return;
  const double t = prof_ticks();
  if (phase >= 0) ws->prof[phase] += t - ws->prof_last;
  ws->prof_last = t;
  if (phase == SIOC_NPROF - 2) ws->prof_iters += 1.0;     /* the iteration's last phase */
}
/* ticks of prof_ticks per ns, over a 2 ms busy wait */
static double prof_calibrate(void) {
  const double t0 = now_ns(), c0 = prof_ticks();
  double t1 = t0;
  while (t1 - t0 < 2e6) t1 = now_ns();
  const double c1 = prof_ticks();
  return (c1 - c0) / (t1 - t0);
}
#else
#define prof_mark(ws, phase) ((void)0)
#endif

/* ------------------------------------------------------------------ exported API */
/* Sizes compiled into this library: n, s, m, r, d, nf, variant (1 = start). */
int sioc_sizes(int* out) {
  out[0] = SIOC_N; out[1] = SIOC_S; out[2] = SIOC_M; out[3] = SIOC_R; out[4] = SIOC_D;
  out[5] = SIOC_NF; out[6] = SIOC_VARIANT_START;
  return 0;
}

/* Bytes of one workspace (allocate with 8-byte alignment, e.g. a float64 array). */
int sioc_workspace_size(void) { return (int)sizeof(sioc_ws); }

int sioc_eval_newton(void* wsp, const double* qk, const double* pk, const double* x, double tk,
                     double eta, const double* sigma, const double* fext, double* F, double* J) {
  sioc_ws* ws = (sioc_ws*)wsp;
  eval_newton(ws, qk, pk, x, tk, eta, sigma, fext, F, ws->Jnz);
  sparse_to_dense(ws->Jnz, J);
  return 0;
}

/* F and the CCS values of J (pattern: sioc_sparse_pattern). */
int sioc_eval_newton_sparse(void* wsp, const double* qk, const double* pk, const double* x,
                            double tk, double eta, const double* sigma, const double* fext,
                            double* F, double* Jnz) {
  eval_newton((sioc_ws*)wsp, qk, pk, x, tk, eta, sigma, fext, F, Jnz);
  return 0;
}

/* Sizes of the sparse solve: nnz of J, of L (strict lower) and of U. */
int sioc_sparse_sizes(int* out) {
  out[0] = SIOC_JNZ; out[1] = SIOC_LNZ; out[2] = SIOC_UNZ;
  return 0;
}

/* Copy the tables: colptr (NX+1), rows (JNZ) of J, the static pivot row and column
 * orders (NX each). */
int sioc_sparse_pattern(int* colptr, int* rows, int* perm, int* pcol) {
  memcpy(colptr, sioc_jp, sizeof(int) * (SIOC_NX + 1));
  memcpy(rows, sioc_ji, sizeof(int) * SIOC_JNZ);
  memcpy(perm, sioc_perm, sizeof(int) * SIOC_NX);
  memcpy(pcol, sioc_pcol, sizeof(int) * SIOC_NX);
  return 0;
}

/* Linear solver of a workspace: mode 0 sparse (+ dense fallback), 1 dense only;
 * tau: static-pivot threshold in (0, inf) (<= 0: SIOC_PIVOT_TAU; > 1 forces fallbacks). */
int sioc_set_solver(void* wsp, int mode, double tau) {
  sioc_ws* ws = (sioc_ws*)wsp;
  if (mode != SIOC_SOLVER_SPARSE && mode != SIOC_SOLVER_DENSE) return -1;
  ws->solver_mode = mode; ws->tau = tau;
  return 0;
}

/* Solve J x = b with the workspace's solver (J given by its CCS values); returns 0,
 * SIOC_SINGULAR; *fallback = 1 when the dense LU was used. */
int sioc_newton_solve(void* wsp, const double* Jnz, double* b, int* fallback) {
  sioc_ws* ws = (sioc_ws*)wsp;
  memcpy(ws->Jnz, Jnz, sizeof(double) * SIOC_JNZ);
  ws->lu_fallbacks = 0; ws->scaled = 0;
  if (newton_factor(ws)) return SIOC_SINGULAR;
  newton_solve(ws, b);
  *fallback = ws->lu_fallbacks;
  return 0;
}

/* Solve J' X = B for nrhs columns (X: NX x nrhs column-major, in: B, out: X) with the
 * workspace's solver (J given by its CCS values); returns 0 or SIOC_SINGULAR;
 * *fallback = 1 when the dense LU was used. */
int sioc_newton_solve_t(void* wsp, const double* Jnz, double* X, int nrhs, int* fallback) {
  sioc_ws* ws = (sioc_ws*)wsp;
  memcpy(ws->Jnz, Jnz, sizeof(double) * SIOC_JNZ);
  ws->lu_fallbacks = 0; ws->scaled = 0;
  if (newton_factor(ws)) return SIOC_SINGULAR;
  newton_solve_t(ws, X, nrhs, SIOC_NX);
  *fallback = ws->lu_fallbacks;
  return 0;
}

/* out (rows x m, column-major) = C[:, :n] J(x)^-1 B(q_k) (output_sensitivity) with J of
 * eq (34) at the iterate x and B of eq (32) at q_k; C: rows x n column-major, leading
 * dimension ldc >= rows.  Returns 0, SIOC_NONFINITE, SIOC_SINGULAR or -1 (bad rows or
 * ldc); *fallback as sioc_newton_solve_t. */
int sioc_output_sensitivity(void* wsp, const double* qk, const double* pk, const double* x,
                            double tk, double eta, const double* sigma, const double* fext,
                            const double* C, int rows, int ldc, double* out, int* fallback) {
  sioc_ws* ws = (sioc_ws*)wsp;
  if (rows < 0 || ldc < rows || ldc < 1) return -1;
  eval_inputs_nz(ws, qk);
  build_B(ws, eta, 0);
  eval_newton(ws, qk, pk, x, tk, eta, sigma, fext, ws->F, ws->Jnz);
  if (!isfinite(norm_inf(ws->F, SIOC_NX))) return SIOC_NONFINITE;
  ws->lu_fallbacks = 0; ws->scaled = 0;
  if (newton_factor(ws)) return SIOC_SINGULAR;
  output_sensitivity(ws, C, ldc, 0, rows, out, rows);
  *fallback = ws->lu_fallbacks;
  return 0;
}

/* IOC sensitivity mode of a workspace: 0 automatic (default), 1 the reference (xi2 =
 * J^-1 B by m solves), 2 transposed solves (see SIOC_IOC_AUTO); profile != 0 accumulates
 * the phase times of every IOC iteration (read by sioc_ioc_profile; diagnostics build only,
 * else -2). */
int sioc_set_ioc_mode(void* wsp, int mode, int profile) {
  sioc_ws* ws = (sioc_ws*)wsp;
  if (mode != SIOC_IOC_AUTO && mode != SIOC_IOC_TRANSPOSED && mode != SIOC_IOC_REFERENCE) return -1;
#ifdef SIOC_DIAGNOSTICS
  ws->ioc_mode = mode; ws->profile = profile != 0;
  if (ws->profile && !(ws->tick_ns > 0.0)) ws->tick_ns = prof_calibrate();
#else
  if (profile) return -2;
  ws->ioc_mode = mode;
#endif
  return 0;
}

int sioc_eval_inputs(void* wsp, const double* q, double* A, double* W) {
  sioc_ws* ws = (sioc_ws*)wsp;
  eval_inputs(ws, q, A ? A : ws->A, W ? W : ws->W);
  return 0;
}

int sioc_eval_output(void* wsp, const double* q, double* y, double* Yq) {
  eval_output((sioc_ws*)wsp, q, y, Yq);
  return 0;
}

/* The result records of a step, as named fields over the caller's double buffer (info):
 * sioc_step writes a sioc_step_info (8 doubles), sioc_ioc_step a sioc_ioc_info (10 doubles);
 * mirrored by sioc.compiled.binder.StepInfo / IOCStepInfo. */
typedef struct {
  double iterations;       /* Newton iterations */
  double residual;         /* inf-norm of F^ at the last evaluated iterate */
  double rel_change;       /* last relative change of the iterate */
  double phi_max;          /* max |Phi(q_{k+1})| (if want_phi) */
  double lu_fallbacks;     /* dense-LU fallbacks of the sparse Newton solve */
  double spare[3];
} sioc_step_info;

typedef struct {
  double iterations;       /* Newton iterations */
  double residual;         /* inf-norm of F at the last iterate (without B u) */
  double rel_change;       /* last relative change of the iterate */
  double pivots;           /* Lemke pivots (sum over the iterations) */
  double phi_max;          /* max |Phi(q_{k+1})| (if want_phi) */
  double relaxations;      /* safeguard relaxations of the input update */
  double alpha;            /* the final relaxation factor */
  double qp_fallbacks;     /* QPs solved by the verified active-set fallback (iocqp.c) */
  double lu_fallbacks;     /* dense-LU fallbacks of the sparse Newton solve */
  double limit_relaxed;    /* QPs whose joint-limit rows were relaxed */
} sioc_ioc_info;

/* One symplectic step (q_k, p_k) -> (q_{k+1}, lambda_{k+1}, p_{k+1}) for a given u_{k+1}:
 * Newton on F^ = F + B(q_k) u (eqs 30-33) from x^(0) = (q_k, lambda_k), convergence
 * test (51) ||x^(j+1) - x^(j)|| / ||x^(j+1)|| < eps, then the momentum update.
 * info: a sioc_step_info (8 doubles). */
int sioc_step(void* wsp, const double* qk, const double* pk, const double* lamk, double tk,
              double eta, const double* u, const double* sigma, const double* fext, double eps,
              int maxit, int want_phi, double* q1, double* lam1, double* p1, double* info) {
  sioc_ws* ws = (sioc_ws*)wsp;
  double Bu[SIOC_N];
  memset(Bu, 0, sizeof(Bu));
  if (SIOC_M > 0) {
    eval_inputs_nz(ws, qk);
    for (int t = 0; t < SIOC_A_NNZ; t++)
      Bu[sioc_a_row[t]] += 0.5 * eta * ws->Anz[t] * u[sioc_a_col[t]];
  }
  double* x = ws->x;
  memcpy(x, qk, sizeof(double) * SIOC_N);
  memcpy(x + SIOC_N, lamk, sizeof(double) * SIOC_S);
  ws->lu_fallbacks = 0; ws->scaled = 0;
  int status = SIOC_NOT_CONVERGED, it = 0;
  double res = NAN, rel = NAN;
  for (it = 1; it <= maxit; it++) {
    eval_newton(ws, qk, pk, x, tk, eta, sigma, fext, ws->F, ws->Jnz);
    for (int i = 0; i < SIOC_N; i++) ws->F[i] += Bu[i];
    res = norm_inf(ws->F, SIOC_NX);
    if (!isfinite(res)) { status = SIOC_NONFINITE; break; }
    if (newton_factor(ws)) { status = SIOC_SINGULAR; break; }
    for (int i = 0; i < SIOC_NX; i++) ws->dx[i] = -ws->F[i];
    newton_solve(ws, ws->dx);
    for (int i = 0; i < SIOC_NX; i++) x[i] += ws->dx[i];
    double nx = norm2(x, SIOC_NX);
    rel = norm2(ws->dx, SIOC_NX) / (nx > 0.0 ? nx : 1.0);
    if (!isfinite(rel)) { status = SIOC_NONFINITE; break; }
    if (rel < eps) { status = SIOC_OK; break; }
  }
  if (it > maxit) it = maxit;
  sioc_step_info* rec = (sioc_step_info*)info;
  rec->iterations = it; rec->residual = res; rec->rel_change = rel; rec->phi_max = 0.0;
  rec->lu_fallbacks = ws->lu_fallbacks;
  memcpy(q1, x, sizeof(double) * SIOC_N);
  memcpy(lam1, x + SIOC_N, sizeof(double) * SIOC_S);
  if (status == SIOC_OK) {
    eval_momentum(ws, qk, pk, x, tk, eta, sigma, fext, p1);
    if (want_phi) rec->phi_max = eval_phi_max(ws, q1, tk + eta);
  }
  return status;
}

/* The QP's H = zeta2' Q zeta2 + R (m x m) and g = zeta2' Q e - zeta2' vd + S u_prev (m) of
 * r output rows (zeta2 r x m, Q r x r, e, vd r; all leading dimension r); R = NULL: neither
 * R nor S u_prev; g = NULL: H only.  Scratch: ws->QZ, ws->zt, ws->qnz_*. */
static void assemble_qp(sioc_ws* ws, int r, const double* zeta2, const double* Q,
                        const double* e, const double* vd, const double* R, double* H,
                        double* g) {
  double* QZ = ws->QZ;
  /* QZ = Q zeta2; H = zeta2' Q zeta2 + R; g = zeta2' Q e - zeta2' vd + S u_prev
   * (the caller passes R_hat + S as R and S u_prev through sioc_set_input_rate).
   * Q's exact zeros are skipped and H is accumulated column by column (vector loops over
   * a); each entry is summed in the same order as the plain triple loop it replaced. */
  const int m = SIOC_M;
  int nq = 0;
  for (int k = 0; k < r; k++)
    for (int i = 0; i < r; i++) {
      const double v = Q[i + k * r];
      if (v != 0.0) { ws->qnz_i[nq] = i; ws->qnz_k[nq] = k; ws->qnz_v[nq] = v; nq++; }
    }
  for (int c = 0; c < m; c++) {
    double* qz = QZ + c * r;
    const double* z2 = zeta2 + c * r;
    for (int i = 0; i < r; i++) qz[i] = 0.0;
    for (int t = 0; t < nq; t++) qz[ws->qnz_i[t]] += ws->qnz_v[t] * z2[ws->qnz_k[t]];
  }
  double* zt = ws->zt;                     /* zeta2' (m x r) */
  for (int a = 0; a < m; a++)
    for (int i = 0; i < r; i++) zt[a + i * m] = zeta2[i + a * r];
  if (g)
    for (int a = 0; a < m; a++) {
      double s = 0.0;
      for (int i = 0; i < r; i++) s += QZ[i + a * r] * e[i] - zeta2[i + a * r] * vd[i];
      g[a] = R ? s + ws->gS[a] : s;
    }
  /* the upper triangle a <= b (H is symmetric: Q and R are, checked by the options), each
   * entry summed as before (R, then i ascending); the lower triangle mirrored from it.
   * Eight entries of a column at a time are kept in registers over the whole sum over i
   * (one load of zeta2' per multiply-add instead of a load and a store of H as well: the
   * O(m^2 r) part of the iteration when r and m grow with the robot, posture rows); the
   * multiply-adds explicitly fused where the machine has FMA, as gcc contracted the loop
   * this replaced (left to itself it fuses only some of the eight: other last bits) */
  for (int b = 0; b < m; b++) {
    double* restrict hb = H + b * m;
    const double* qzb = QZ + b * r;
    const int na = b + 1;
    int a0 = 0;
    for (; a0 + 8 <= na; a0 += 8) {
      double acc[8];
      for (int k = 0; k < 8; k++) acc[k] = R ? R[a0 + k + b * m] : 0.0;
      for (int i = 0; i < r; i++) {
        const double qi = qzb[i];
        const double* restrict zi = zt + i * m + a0;
        for (int k = 0; k < 8; k++) acc[k] = SIOC_FMADD(zi[k], qi, acc[k]);
      }
      for (int k = 0; k < 8; k++) hb[a0 + k] = acc[k];
    }
    for (int a = a0; a < na; a++) {
      double acc = R ? R[a + b * m] : 0.0;
      for (int i = 0; i < r; i++) acc = SIOC_FMADD(zt[a + i * m], qzb[i], acc);
      hb[a] = acc;
    }
  }
  for (int b = 0; b < m; b++)
    for (int a = b + 1; a < m; a++) H[a + b * m] = H[b + a * m];
}

/* ws->zo, Qo, eo, vdo (leading dimension nr = (a1 - a0) + (b1 - b0)) <- the rows a0 .. a1-1
 * and b0 .. b1-1 of zeta2, e, vd (r rows) and the block of Q on them; O(nr m + nr^2) */
static void gather_rows(sioc_ws* ws, int r, int a0, int a1, int b0, int b1,
                        const double* zeta2, const double* Q, const double* e, const double* vd) {
  const int na = a1 - a0, nr = na + (b1 - b0);
  for (int io = 0; io < nr; io++) {
    const int i = io < na ? a0 + io : b0 + io - na;
    for (int c = 0; c < SIOC_M; c++) ws->zo[io + c * nr] = zeta2[i + c * r];
    for (int jo = 0; jo < nr; jo++) ws->Qo[io + jo * nr] = Q[i + (jo < na ? a0 + jo : b0 + jo - na) * r];
    ws->eo[io] = e[i]; ws->vdo[io] = vd[i];
  }
}

/* the rows outside the posture rows (r - post_k of them), and the posture rows (post_k) */
static void posture_compact(sioc_ws* ws, int r, const double* zeta2, const double* Q,
                            const double* e, const double* vd) {
  gather_rows(ws, r, 0, ws->post_r0, ws->post_r0 + ws->post_k, r, zeta2, Q, e, vd);
}

static void posture_rows(sioc_ws* ws, int r, const double* zeta2, const double* Q,
                         const double* e, const double* vd) {
  gather_rows(ws, r, ws->post_r0, ws->post_r0 + ws->post_k, r, r, zeta2, Q, e, vd);
}

/* Posture part of a lagged iteration.  With y(u) = e - zeta2 u, the QP min 1/2 u'Hu - g'u
 * has the gradient H u0 - g at u0; replacing the posture rows' part Zp' Qp Zp of H by the
 * cached Hp keeps that gradient when g gains Zp' (Qp (e_p - Zp u0) - vd_p) + Hp u0: then
 * H += Hp, g += that.  e_p - Zp u0 is the posture rows' e at u = u0 (ioc_iteration evaluates
 * them there: e holds it on the posture rows); Zp' v = B' J^-T [C_p' v; 0] takes one
 * transposed solve (Q has no entries between posture and other rows: checked by the
 * caller, sioc_set_posture_rows' contract).  Leaves C_p' v in ws->post_c; the caller solves
 * it in a free lane of the other rows' block (output_sensitivity_x, into ws->post_w, the
 * addition to g but Hp u0). */
static void posture_rhs(sioc_ws* ws, int r, const double* Q, const double* e) {
  const int n = SIOC_N, r0 = ws->post_r0, k = ws->post_k;
  double* v = ws->post_v;                    /* Qp (e_p - Zp u0) - vd_p */
  for (int i = 0; i < k; i++) {
    double s = -ws->vd[r0 + i];
    for (int j = 0; j < k; j++) s += Q[r0 + i + (r0 + j) * r] * e[r0 + j];
    v[i] = s;
  }
  double* c = ws->post_c;                    /* C_p' v */
  for (int col = 0; col < n; col++) c[col] = 0.0;
#ifdef SIOC_YQ_NNZ
  for (int t = 0; t < SIOC_YQ_NNZ; t++) {
    const int i = sioc_yq_row[t] - r0, col = sioc_yq_col[t];
    if (i >= 0 && i < k) c[col] += ws->Yq[r0 + i + col * r] * v[i];
  }
#else
  for (int col = 0; col < n; col++)
    for (int i = 0; i < k; i++) c[col] += ws->Yq[r0 + i + col * r] * v[i];
#endif
}

/* One IOC iteration (eqs 35-46) from x^(j): xi1 (eq 36) from the factorized Jacobian,
 * the output linearized at q^(j) (zeta1 = y(q^j) + C (xi1 - x^j), zeta2 = C xi2 with
 * C = [dy/dq, 0] and xi2 = J^-1 B; eqs 38-40), the QP of eq (37)
 * (H = zeta2' Q zeta2 + R, g = zeta2' Q e - zeta2' vd) solved by sioc_ioc_qp (iocqp.c:
 * the LCP of eqs (48)-(50) over the finite bounds, Lemke, verified), u from eq (46)
 * (relaxed by alpha, see sioc_ioc_step), and x^(j+1) = xi1 - xi2 u (eq 35).
 * xi2 (n+s x m) is not formed: zeta2 = C J^-1 B comes from r transposed solves
 * (output_sensitivity) and xi2 u = J^-1 (B u) from one solve, so an iteration costs
 * r + 2 solves, with r and m both ~ the number of joints of a fully actuated robot, and
 * no (r x n) (n x m) product.  In the reference mode (sioc_set_ioc_mode) xi2 is formed
 * by m solves as before.
 * With joint limits (ws->nlim > 0, the last nlim output rows are the limited coordinates
 * theta) the QP gains the rows lim_lo <= zeta1_theta - zeta2_theta u <= lim_hi, i.e. the
 * limits on theta(q_{k+1}) linearized at q^(j) through eq (35): theta(q^j) + Theta_q (xi1 - q^j)
 * - Theta_q xi2 u, and is solved by sioc_ioc_qp_rows (same Lemke LCP over the finite rows).
 * build_B must have run for q_k (B's nonzeros; the dense ws->B in the reference mode)
 * and ws->vd hold the velocity term.  Leaves H, g, u_unc, z, zeta2,
 * e and the QP's u in ws (read by sioc_ioc_debug). */
/* The fixed data of one IOC step (sioc_ioc_step, sioc_ioc_psi, sioc_ioc_debug): the measured
 * state at t_k, the step length, the internal model's sigma and point forces, the target and
 * the QP's weights and bounds. */
typedef struct {
  const double *qk, *pk, *sigma, *fext, *yref, *Q, *R, *umin, *umax;
  double tk, eta;
} ioc_data;

/* Counters of the iterations of one step. */
typedef struct {
  int pivots, fallbacks, limit_relaxed;
  double resnorm;
} ioc_counts;

/* Phase 1 of an iteration: F and its Jacobian at x^(j), factorized; xi1 = x - J^-1 F in xnew
 * (lagged posture Hessian, post > 0: x - J^-1 (F + B u0), the state at u = u0); the output
 * linearized at q^(j): zeta1 = y + C dx, e = zeta1 - y~. */
static int iter_linearize(sioc_ws* ws, const ioc_data* d, const double* x, double* xnew, int post,
                          const double* u0, ioc_counts* c) {
  const int N = SIOC_NX, n = SIOC_N, m = SIOC_M, r = SIOC_R;
  (void)n;
  double* e = ws->e;
  prof_mark(ws, -1);
  eval_newton(ws, d->qk, d->pk, x, d->tk, d->eta, d->sigma, d->fext, ws->F, ws->Jnz);
  prof_mark(ws, 0);
  c->resnorm = norm_inf(ws->F, N);
  if (!isfinite(c->resnorm)) return SIOC_NONFINITE;
  if (newton_factor(ws)) return SIOC_SINGULAR;
  prof_mark(ws, 1);
  for (int i = 0; i < N; i++) ws->dx[i] = -ws->F[i];
  if (post > 0)
    for (int cc = 0; cc < m; cc++)
      for (int p = ws->bptr[cc]; p < ws->bptr[cc + 1]; p++) ws->dx[ws->brow[p]] -= ws->bval[p] * u0[cc];
  newton_solve(ws, ws->dx);
  for (int i = 0; i < N; i++) xnew[i] = x[i] + ws->dx[i];
  eval_output_ws(ws, x, ws->y, ws->Yq);
  double* restrict z1 = ws->zeta1;         /* zeta1 = y + C dx, column by column */
  for (int i = 0; i < r; i++) z1[i] = ws->y[i];
#ifdef SIOC_YQ_NNZ
  /* over the structural nonzeros of C = dy/dq (columns ascending, as the dense loop: the
   * same sums, without the r n - nnz products by zero) */
  for (int t = 0; t < SIOC_YQ_NNZ; t++) {
    const int i = sioc_yq_row[t], k = sioc_yq_col[t];
    z1[i] += ws->Yq[i + k * r] * ws->dx[k];
  }
#else
  for (int k = 0; k < n; k++) {
    const double dk = ws->dx[k];
    const double* restrict yk = ws->Yq + k * r;
    for (int i = 0; i < r; i++) z1[i] += yk[i] * dk;
  }
#endif
  for (int i = 0; i < r; i++) e[i] = z1[i] - d->yref[i];
  prof_mark(ws, 2);
  return SIOC_OK;
}

/* Phase 2: zeta2 = C xi2 (eq 40) - by xi2 = J^-1 B in the reference mode, by transposed
 * solves otherwise; with the lagged posture Hessian (post > 0) only the rows outside the
 * posture rows, whose zeta1 and e move back to u = 0. */
static void iter_sensitivity(sioc_ws* ws, const ioc_data* d, int reference, int post, const double* u0) {
  const int N = SIOC_NX, n = SIOC_N, m = SIOC_M, r = SIOC_R;
  double* zeta2 = ws->zeta2; double* e = ws->e;
  if (reference) {
    memcpy(ws->xi2, ws->B, sizeof(double) * N * m);
    for (int c = 0; c < m; c++) newton_solve(ws, ws->xi2 + c * N);
    for (int i = 0; i < r; i++)
      for (int c = 0; c < m; c++) {
        double s2 = 0.0;
        for (int k = 0; k < n; k++) s2 += ws->Yq[i + k * r] * ws->xi2[k + c * N];
        zeta2[i + c * r] = s2;
      }
  } else if (post > 0) {
    const int r1 = ws->post_r0 + ws->post_k;
    posture_rhs(ws, r, d->Q, e);             /* e holds the posture rows' e at u0 */
    output_sensitivity_x(ws, ws->Yq, r, 0, ws->post_r0, zeta2, r, ws->post_c, ws->post_w);
    output_sensitivity(ws, ws->Yq, r, r1, r - r1, zeta2 + r1, r);
    for (int i = 0; i < r; i++) {            /* the other rows' zeta1, e at u = 0: + zeta2_o u0 */
      if (i >= ws->post_r0 && i < r1) continue;
      double s = 0.0;
      for (int c = 0; c < m; c++) s += zeta2[i + c * r] * u0[c];
      ws->zeta1[i] += s; e[i] += s;
    }
  } else {
    output_sensitivity(ws, ws->Yq, r, 0, r, zeta2, r);
  }
  prof_mark(ws, 3);
}

/* Phase 3: the QP's H and g - lagged posture Hessian (post > 0: H = zeta2_o' Q_o zeta2_o + R
 * + Hp over the other rows o and the cached Hp, g such that the gradient at u0 is the exact
 * one, see posture_rhs), exact refreshing the cache (post == 0 with posture rows), or plain. */
static void iter_assemble(sioc_ws* ws, const ioc_data* d, int post, const double* u0) {
  const int m = SIOC_M, r = SIOC_R;
  double *H = ws->H, *g = ws->g, *zeta2 = ws->zeta2, *e = ws->e;
  if (post > 0) {
    posture_compact(ws, r, zeta2, d->Q, e, ws->vd);
    assemble_qp(ws, r - ws->post_k, ws->zo, ws->Qo, ws->eo, ws->vdo, d->R, H, g);
    for (int a = 0; a < m; a++) {
      double s = g[a] + ws->post_w[a];
      for (int b = 0; b < m; b++) s += ws->Hp[a + b * m] * u0[b];
      g[a] = s;
    }
    for (int a = 0; a < m * m; a++) H[a] += ws->Hp[a];
  } else if (post == 0 && ws->post_k > 0) {
    posture_rows(ws, r, zeta2, d->Q, e, ws->vd);
    assemble_qp(ws, ws->post_k, ws->zo, ws->Qo, ws->eo, ws->vdo, 0, ws->Hp, ws->post_w);
    posture_compact(ws, r, zeta2, d->Q, e, ws->vd);
    assemble_qp(ws, r - ws->post_k, ws->zo, ws->Qo, ws->eo, ws->vdo, d->R, H, g);
    for (int a = 0; a < m; a++) g[a] += ws->post_w[a];
    for (int a = 0; a < m * m; a++) H[a] += ws->Hp[a];
    ws->post_valid = 1; ws->post_age = 0;
  } else {
    assemble_qp(ws, r, zeta2, d->Q, e, ws->vd, d->R, H, g);
  }
  prof_mark(ws, 4);
}

/* Phase 4: the QP (eqs 48-50 by Lemke, with the joint-limit rows when set) and u: the QP's,
 * or the safeguard's relaxed update u_prev + alpha (u_QP - u_prev) (a convex combination: the
 * bounds hold exactly).  With joint limits and the input update frozen (alpha = 0) the
 * objective of the first frozen iteration is kept and the limit rows re-linearized, so the
 * step still ends with the limits met at the converged state. */
static int iter_qp(sioc_ws* ws, const ioc_data* d, double alpha, const double* uprev, double* u,
                   ioc_counts* c) {
  const int m = SIOC_M, r = SIOC_R;
  double *H = ws->H, *g = ws->g;
  int st;
  const int frozen = ws->nlim > 0 && alpha == 0.0 && uprev && ws->qp_frozen < 2;
  if (frozen) {
    if (ws->qp_frozen) {
      memcpy(H, ws->Hfz, sizeof(double) * m * m); memcpy(g, ws->gfz, sizeof(double) * m);
    } else {
      memcpy(ws->Hfz, H, sizeof(double) * m * m); memcpy(ws->gfz, g, sizeof(double) * m);
      ws->qp_frozen = 1;
    }
  }
  if (ws->nlim > 0) {
    /* limit rows: lim_lo <= zeta1_theta - zeta2_theta u <= lim_hi, i.e. G u in [glo, ghi]
     * with G = zeta2_theta (rows r - nlim .. r - 1 of zeta2, leading dimension r) */
    const int r0 = r - ws->nlim;
    for (int i = 0; i < ws->nlim; i++) {
      ws->glo[i] = ws->zeta1[r0 + i] - ws->lim_hi[i];
      ws->ghi[i] = ws->zeta1[r0 + i] - ws->lim_lo[i];
    }
    st = sioc_ioc_qp_rows(m, H, g, d->umin, d->umax, ws->nlim, ws->zeta2 + r0, r, ws->glo, ws->ghi,
                          ws->lim_relax, 0, ws->uqp, ws->uunc, ws->z, ws->qpinfo, ws->qp_work,
                          ws->qp_iwork);
    if (ws->qpinfo[5] != 0.0) ++c->limit_relaxed;
  } else {
    st = sioc_ioc_qp(m, H, g, d->umin, d->umax, 0, ws->uqp, ws->uunc, ws->z, ws->qpinfo,
                     ws->qp_work, ws->qp_iwork);
  }
  prof_mark(ws, 5);
  c->pivots += (int)ws->qpinfo[0];
  if (ws->qpinfo[2] == 2.0) ++c->fallbacks;
  if (st != SIOC_OK) return st;
  for (int a = 0; a < m; a++) {
    double s = ws->uqp[a];
    if (alpha < 1.0 && uprev && !frozen) s = (alpha > 0.0) ? uprev[a] + alpha * (s - uprev[a]) : uprev[a];
    u[a] = s;
  }
  return SIOC_OK;
}

/* Phase 5: x^(j+1) = xi1 - xi2 u (eq 35); xi2 u = J^-1 (B u) (lagged: xi2 (u - u0)). */
static void iter_state(sioc_ws* ws, int reference, int post, const double* u, const double* u0,
                       double* xnew) {
  const int N = SIOC_NX, m = SIOC_M;
  if (reference) {
    for (int c = 0; c < m; c++) {
      const double uc = u[c];
      const double* col = ws->xi2 + c * N;
      for (int i = 0; i < N; i++) xnew[i] -= col[i] * uc;
    }
  } else {
    double* bu = ws->bu;
    for (int i = 0; i < N; i++) bu[i] = 0.0;
    for (int c = 0; c < m; c++) {
      const double uc = post > 0 ? u[c] - u0[c] : u[c];
      for (int p = ws->bptr[c]; p < ws->bptr[c + 1]; p++) bu[ws->brow[p]] += ws->bval[p] * uc;
    }
    newton_solve(ws, bu);
    for (int i = 0; i < N; i++) xnew[i] -= bu[i];
  }
  prof_mark(ws, 6);
}

/* One IOC iteration j at t_{k+1} (section IV): linearize at x^(j), zeta2, the QP, u, x^(j+1).
 * post (sioc_set_posture_rows): > 0 lagged posture Hessian, 0 exact refreshing it, < 0 exact
 * without the cache (also without posture rows and in the reference mode); u0 the input the
 * lagged Hessian linearizes at.  Leaves H, g, u_unc, z, zeta2, e, zeta1 in the workspace. */
static int ioc_iteration(sioc_ws* ws, const ioc_data* d, const double* x, double alpha,
                         const double* uprev, double* xnew, double* u, ioc_counts* c, int post,
                         const double* u0) {
  const int reference = SIOC_IOC_USE_REFERENCE(ws);
  if (reference || ws->post_k <= 0) post = -1;
  else if (post > 0 && (!ws->post_valid || !u0)) post = 0;
  const int st = iter_linearize(ws, d, x, xnew, post, u0, c);
  if (st != SIOC_OK) return st;
  iter_sensitivity(ws, d, reference, post, u0);
  iter_assemble(ws, d, post, u0);
  const int qst = iter_qp(ws, d, alpha, uprev, u, c);
  if (qst != SIOC_OK) return qst;
  iter_state(ws, reference, post, u, u0, xnew);
  return SIOC_OK;
}

/* Velocity term (extension, see sioc.controllers.ioc): with Qv' = Qv / eta^2 the cost adds
 * |(y_{k+1} - y_k)/eta - (y~_{k+1} - y~_k)/eta|^2_Qv; the caller passes Q + Qv' as Q, and
 * the constant part is vd = Qv' (y(q_k) - y~_k). */
static void set_velocity_term(sioc_ws* ws, const double* qk, const double* Qv,
                              const double* yref_k) {
  memset(ws->vd, 0, sizeof(ws->vd));
  if (!Qv || !yref_k) return;
  int any = 0;
  for (int i = 0; i < SIOC_R * SIOC_R; i++) if (Qv[i] != 0.0) { any = 1; break; }
  if (!any) return;
  eval_output_ws(ws, qk, ws->yk, ws->Yk);
  for (int i = 0; i < SIOC_R; i++) {
    double s = 0.0;
    for (int k = 0; k < SIOC_R; k++) s += Qv[i + k * SIOC_R] * (ws->yk[k] - yref_k[k]);
    ws->vd[i] = s;
  }
}

/* Input-rate term (extension, see sioc.controllers.ioc): the cost of eq (37) gains
 * (u - u_prev)' S (u - u_prev); the caller passes R_hat + S as R and here S u_prev (m),
 * which every following IOC iteration (step, psi, debug) adds to g.  NULL clears it. */
int sioc_set_input_rate(void* wsp, const double* Su_prev) {
  sioc_ws* ws = (sioc_ws*)wsp;
  for (int a = 0; a < SIOC_M1; a++) ws->gS[a] = (Su_prev && a < SIOC_M) ? Su_prev[a] : 0.0;
  return 0;
}

/* Joint limits on the next state (extension, see sioc.controllers.ioc): the last nl output
 * rows are limited joint coordinates theta with lo <= theta(q_{k+1}) <= hi (nl each, rad or
 * m, +-inf: none); relax > 0 is the relative weight of the relaxed rows when the limits and
 * the input bounds are incompatible (sioc_ioc_qp_rows).  nl = 0 switches the limits off
 * (the default of a fresh workspace).  Returns 0, or -1 for nl outside [0, r], NaN bounds
 * or relax not in (0, inf) (the workspace is then unchanged). */
int sioc_set_state_limits(void* wsp, int nl, const double* lo, const double* hi, double relax) {
  sioc_ws* ws = (sioc_ws*)wsp;
  if (nl < 0 || nl > SIOC_R) return -1;
  if (nl > 0 && (!(relax > 0.0) || !isfinite(relax))) return -1;
  for (int i = 0; i < nl; i++) if (isnan(lo[i]) || isnan(hi[i])) return -1;
  for (int i = 0; i < nl; i++) { ws->lim_lo[i] = lo[i]; ws->lim_hi[i] = hi[i]; }
  ws->nlim = nl;
  ws->lim_relax = relax;
  return 0;
}

/* x^(0) of the IOC iteration into ws->x: (q_k, lambda_k) (the paper), or with the
 * extrapolated guess (sioc_set_ioc_guess) (q_k + d, lambda_k), d = q_{k+1} - q_k of the
 * workspace's last converged step, when this q_k continues it: |q_k - q_{k+1}^last| <= |d| / 2
 * (inf-norms; a closed loop whose plant differs a little from the model), else x_k (e.g. the
 * same q_k again, a jump, another trajectory).  Forgets the last step. */
static void ioc_initial_guess(sioc_ws* ws, const double* qk, const double* lamk) {
  double* x = ws->x;
  memcpy(x, qk, sizeof(double) * SIOC_N);
  memcpy(x + SIOC_N, lamk, sizeof(double) * SIOC_S);
  if (ws->guess_mode && ws->guess_valid) {
    double dn = 0.0, jn = 0.0;
    for (int i = 0; i < SIOC_N; i++) {
      const double d = fabs(ws->guess_q1[i] - ws->guess_qk[i]), j = fabs(qk[i] - ws->guess_q1[i]);
      dn = d > dn ? d : dn; jn = j > jn ? j : (j == j ? jn : j);
    }
    if (jn <= 0.5 * dn)
      for (int i = 0; i < SIOC_N; i++) x[i] = qk[i] + (ws->guess_q1[i] - ws->guess_qk[i]);
  }
  ws->guess_valid = 0;
}

/* The end of sioc_ioc_step: info, q1, lam1 and (converged) p1, max |Phi(q1)|, and the
 * workspace's memory of this step (the extrapolated guess, the posture rows' u). */
static void ioc_finish(sioc_ws* ws, const ioc_data* d, int status, int it, double rel, double alpha,
                       int relaxations, const ioc_counts* c, const double* u, int want_phi,
                       double* q1, double* lam1, double* p1, double* info) {
  const double* x = ws->x;
  sioc_ioc_info* rec = (sioc_ioc_info*)info;
  rec->iterations = it; rec->residual = c->resnorm; rec->rel_change = rel; rec->pivots = c->pivots;
  rec->phi_max = 0.0; rec->relaxations = relaxations; rec->alpha = alpha;
  rec->qp_fallbacks = c->fallbacks; rec->lu_fallbacks = ws->lu_fallbacks;
  rec->limit_relaxed = c->limit_relaxed;
  memcpy(q1, x, sizeof(double) * SIOC_N);
  memcpy(lam1, x + SIOC_N, sizeof(double) * SIOC_S);
  if (status == SIOC_OK) {
    eval_momentum(ws, d->qk, d->pk, x, d->tk, d->eta, d->sigma, d->fext, p1);
    if (want_phi) rec->phi_max = eval_phi_max(ws, q1, d->tk + d->eta);
    memcpy(ws->guess_qk, d->qk, sizeof(double) * SIOC_N);
    memcpy(ws->guess_q1, q1, sizeof(double) * SIOC_N);
    ws->guess_valid = 1;
    memcpy(ws->post_u, u, sizeof(double) * SIOC_M);
    ws->post_uvalid = 1;
  } else {
    ws->post_uvalid = 0;
  }
  ws->post_age++;
}

/* Full IOC step at t_{k+1} = tk + eta (Newton iteration with the IOC inside).
 * info: a sioc_ioc_info (10 doubles). */
int sioc_ioc_step(void* wsp, const double* qk, const double* pk, const double* lamk, double tk,
                  double eta, const double* yref, const double* sigma, const double* fext,
                  const double* Q, const double* R, const double* umin, const double* umax,
                  double eps, int maxit, int want_phi,
                  double* q1, double* lam1, double* p1, double* u, double* info,
                  const double* Qv, const double* yref_k) {
  sioc_ws* ws = (sioc_ws*)wsp;
  const ioc_data dat = {qk, pk, sigma, fext, yref, Q, R, umin, umax, tk, eta};
  ioc_counts cnt = {0, 0, 0, NAN};
  eval_inputs_nz(ws, qk);
  build_B(ws, eta, SIOC_IOC_USE_REFERENCE(ws));
  set_velocity_term(ws, qk, Qv, yref_k);
  double* x = ws->x;
  double* xn = ws->xn;
  double* uprev = ws->uprev;
  ioc_initial_guess(ws, qk, lamk);
  ws->lu_fallbacks = 0; ws->scaled = 0; ws->qp_frozen = 0;
  int status = SIOC_NOT_CONVERGED, it = 0, relaxations = 0;
  double rel = NAN, rel_prev = INFINITY, alpha = 1.0;
  for (it = 1; it <= maxit; it++) {
    /* posture rows (sioc_set_posture_rows): the cached Hp at the first iteration of a step
     * within post_refresh steps of the last refresh (u0: the last step's u) and at the
     * second (u0: the first's u); exact, refreshing Hp, otherwise */
    int post = 0; const double* u0 = 0;
    if (it == 1 && ws->post_uvalid && ws->post_age < ws->post_refresh) { post = 1; u0 = ws->post_u; }
    else if (it == 2) { post = 1; u0 = uprev; }
    int st = ioc_iteration(ws, &dat, x, alpha, it > 1 ? uprev : 0, xn, u, &cnt, post, u0);
    if (st != SIOC_OK) { status = st; break; }
    memcpy(uprev, u, sizeof(double) * SIOC_M);
    double nd = 0.0, nx = 0.0;
    for (int i = 0; i < SIOC_NX; i++) {
      double dd = xn[i] - x[i];
      nd += dd * dd; nx += xn[i] * xn[i];
      x[i] = xn[i];
    }
    rel = sqrt(nd) / (nx > 0.0 ? sqrt(nx) : 1.0);
    if (!isfinite(rel)) { status = SIOC_NONFINITE; break; }
    if (rel < eps) { status = SIOC_OK; break; }
    /* the fixed-point map psi (Remark 2) is not contracting fast: relax the input update */
    if (it >= 3 && rel > 0.5 * rel_prev && alpha > 1.0 / 64) { alpha *= 0.5; relaxations++; }
    /* last resort: freeze u (alpha = 0) and finish with plain Newton on the dynamics, so the
     * step returns an admissible input with a converged, dynamically consistent state (with
     * joint limits: first the objective only is frozen and the limit rows stay live, see
     * iter_qp; from 3/4 of the cap on u itself, e.g. when relaxed rows keep moving it) */
    if (it >= maxit / 2 && alpha > 0.0) { alpha = 0.0; relaxations++; }
    if (ws->nlim > 0 && it >= (3 * maxit) / 4 && ws->qp_frozen < 2) { ws->qp_frozen = 2; relaxations++; }
    rel_prev = rel;
  }
  if (it > maxit) it = maxit;
  ioc_finish(ws, &dat, status, it, rel, alpha, relaxations, &cnt, u, want_phi, q1, lam1, p1, info);
  return status;
}

/* Initial guess of the IOC iteration of a workspace: mode 0 x^(0) = x_k (the paper, the
 * default of a fresh workspace), 1 the last converged step's increment added to q_k (see
 * sioc_ioc_step); either call forgets the last step.  Returns 0, or -1 for another mode. */
int sioc_set_ioc_guess(void* wsp, int mode) {
  sioc_ws* ws = (sioc_ws*)wsp;
  if (mode != 0 && mode != 1) return -1;
  ws->guess_mode = mode; ws->guess_valid = 0;
  ws->post_valid = 0; ws->post_uvalid = 0;
  return 0;
}

/* Posture rows with a lagged Hessian (extension, see sioc.controllers.ioc): output rows
 * r0 .. r0+k-1 (the posture task's joint coordinates) whose part of H, zeta2_p' Q_p zeta2_p
 * (r0 + k transposed solves and O(m^2 k) per iteration), is computed exactly at the first
 * iteration of every refresh-th step and at the third and later iterations of any step,
 * and reused in the other iterations, which then compute only the other rows of zeta2
 * plus one solve and one transposed solve for the exact gradient (posture_rhs; the solve in a free lane of the other rows' block where there is one).  A
 * converged step then meets the exact QP's KKT conditions; only the iteration's path
 * changes.  Q must have no entries between the posture rows and the others.  k = 0 or
 * refresh = 0: off (every iteration exact, the default of a fresh workspace).  Forgets the
 * cache; returns 0, or -1 for r0, k outside the outputs or refresh < 0. */
int sioc_set_posture_rows(void* wsp, int r0, int k, int refresh) {
  sioc_ws* ws = (sioc_ws*)wsp;
  if (r0 < 0 || k < 0 || r0 + k > SIOC_R || refresh < 0) return -1;
  ws->post_r0 = r0; ws->post_k = refresh > 0 ? k : 0; ws->post_refresh = refresh;
  ws->post_valid = 0; ws->post_uvalid = 0; ws->post_age = 0;
  return 0;
}

/* The closed-loop map psi of Remark 2 (eqs 52-53): one IOC iteration from x. */
int sioc_ioc_psi(void* wsp, const double* qk, const double* pk, const double* x, double tk,
                 double eta, const double* yref, const double* sigma, const double* fext,
                 const double* Q, const double* R, const double* umin, const double* umax,
                 double* xnew, double* u, const double* Qv, const double* yref_k) {
  sioc_ws* ws = (sioc_ws*)wsp;
  ioc_counts cnt = {0, 0, 0, 0.0};
  const ioc_data dat = {qk, pk, sigma, fext, yref, Q, R, umin, umax, tk, eta};
  ws->scaled = 0;
  eval_inputs_nz(ws, qk);
  build_B(ws, eta, SIOC_IOC_USE_REFERENCE(ws));
  set_velocity_term(ws, qk, Qv, yref_k);
  return ioc_iteration(ws, &dat, x, 1.0, 0, xnew, u, &cnt, -1, 0);
}

/* Debug entry point: one IOC iteration from the iterate x (as sioc_ioc_psi) exposing the
 * QP the controller solves: H = zeta2' Q zeta2 + R (m x m), g = zeta2' Q e - zeta2' vd
 * (m), u_unc = H^-1 g (m), z = [beta_upper; beta_lower; gamma_upper; gamma_lower]
 * (2m + 2r; zero for infinite bounds; the gamma of the nlim joint-limit rows), u the QP
 * solution (m), zeta2 (r x m), e = zeta1 - y~ (r), vd (r), x^(j+1) (n+s), qpinfo (8, see
 * sioc_ioc_qp_rows in iocqp.c; entries 5-7 zero without limits) and zeta1 (r).  Returns the
 * status of the iteration. */
int sioc_ioc_debug(void* wsp, const double* qk, const double* pk, const double* x, double tk,
                   double eta, const double* yref, const double* sigma, const double* fext,
                   const double* Q, const double* R, const double* umin, const double* umax,
                   const double* Qv, const double* yref_k, double* H, double* g, double* uunc,
                   double* z, double* u, double* zeta2, double* e, double* vd, double* xnew,
                   double* qpinfo, double* zeta1) {
  sioc_ws* ws = (sioc_ws*)wsp;
  memset(ws->qpinfo, 0, sizeof(ws->qpinfo));
  memset(ws->H, 0, sizeof(ws->H)); memset(ws->g, 0, sizeof(ws->g));
  memset(ws->uunc, 0, sizeof(ws->uunc)); memset(ws->z, 0, sizeof(ws->z));
  memset(ws->uqp, 0, sizeof(ws->uqp));
  double ubuf[SIOC_M1];
  ioc_counts cnt = {0, 0, 0, 0.0};
  const ioc_data dat = {qk, pk, sigma, fext, yref, Q, R, umin, umax, tk, eta};
  ws->scaled = 0;
  eval_inputs_nz(ws, qk);
  build_B(ws, eta, SIOC_IOC_USE_REFERENCE(ws));
  set_velocity_term(ws, qk, Qv, yref_k);
  const int st = ioc_iteration(ws, &dat, x, 1.0, 0, xnew, ubuf, &cnt, -1, 0);
  memcpy(H, ws->H, sizeof(double) * SIOC_M * SIOC_M);
  memcpy(g, ws->g, sizeof(double) * SIOC_M);
  memcpy(uunc, ws->uunc, sizeof(double) * SIOC_M);
  memcpy(z, ws->z, sizeof(double) * (2 * SIOC_M + 2 * SIOC_R));
  memcpy(u, ws->uqp, sizeof(double) * SIOC_M);
  memcpy(zeta2, ws->zeta2, sizeof(double) * SIOC_R * SIOC_M);
  memcpy(e, ws->e, sizeof(double) * SIOC_R);
  memcpy(vd, ws->vd, sizeof(double) * SIOC_R);
  memcpy(qpinfo, ws->qpinfo, sizeof(double) * 8);
  memcpy(zeta1, ws->zeta1, sizeof(double) * SIOC_R);
  return st;
}

/* max |Phi(q, t)| (used to decide whether a measured q needs projecting). */
double sioc_phi_max(void* wsp, const double* q, double t) {
  return eval_phi_max((sioc_ws*)wsp, q, t);
}
