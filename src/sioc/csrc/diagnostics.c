/* sioc diagnostics: entry points of the benchmarks and of the tests that compare the forms of
 * the sparse LU, compiled only into the diagnostics build of a model library
 * (-DSIOC_DIAGNOSTICS: CompiledModel.library(variant, diagnostics=True) or
 * SIOC_DIAGNOSTICS=1, see sioc.compiled.functions), never into a user's.  Included after
 * core.c (its workspace, model calls and solvers); the phase profile of the IOC iteration
 * (prof_mark, sioc_set_ioc_mode's profile flag) is part of core.c in this build. */

int sioc_noop(void) { return 0; }

/* J x = b by the dense partial-pivoting LU (J: NX x NX column-major, overwritten). */
int sioc_lu_solve(void* wsp, double* J, double* b) {
  sioc_ws* ws = (sioc_ws*)wsp;
  if (lu_factor(J, ws->piv, SIOC_NX)) return SIOC_SINGULAR;
  lu_solve(J, ws->piv, b, SIOC_NX);
  return 0;
}

/* Accumulated phase times (ns) of the IOC iterations since the last reset: out[0] model
 * evaluation F, J; [1] factorization; [2] xi1 solve, output evaluation and zeta1;
 * [3] zeta2; [4] QP assembly (QZ, H, g); [5] the QP (iocqp.c); [6] state update; [7]
 * iterations timed.  reset != 0 clears them. */
int sioc_ioc_profile(void* wsp, double* out, int reset) {
  sioc_ws* ws = (sioc_ws*)wsp;
  const double f = ws->tick_ns > 0.0 ? 1.0 / ws->tick_ns : 0.0;
  for (int k = 0; k < 7; k++) out[k] = ws->prof[k] * f;
  out[7] = ws->prof_iters;
  if (reset) { memset(ws->prof, 0, sizeof(ws->prof)); ws->prof_iters = 0.0; }
  return 0;
}

/* The factorization in use against the table form on J (CCS values Jnz) with the workspace's
 * threshold (the two forms of sparse.c): out[0], out[1] their return codes (0, or the failing
 * pivot + 1), out[2] max |difference| of their L and U, out[3] the form in use (1 straight-line,
 * 2 straight-line columns then the table form, 0 the table form), out[4] max |difference|
 * between the solve in use and the table form's.  Uses the dense-LU buffer as scratch. */
int sioc_sparse_factor_compare(void* wsp, const double* Jnz, double* out) {
  sioc_ws* ws = (sioc_ws*)wsp;
  const double tau = ws->tau > 0.0 ? ws->tau : SIOC_PIVOT_TAU;
  memcpy(ws->Jnz, Jnz, sizeof(double) * SIOC_JNZ);
  sparse_scale(ws->Jnz, ws->dscale, ws->wcol, 6, 0);
  for (int j = 0; j < SIOC_NX; j++) ws->dperm[j] = ws->dscale[sioc_perm[j]];
  double* L2 = ws->J;
  double* U2 = ws->J + SIOC_LNZ;
  memset(ws->Lx, 0, sizeof(ws->Lx)); memset(ws->Ux, 0, sizeof(ws->Ux));
  memset(L2, 0, sizeof(double) * (SIOC_LNZ + SIOC_UNZ));
  out[0] = sparse_factor(ws->Jnz, ws->Lx, ws->Ux, ws->wcol, ws->dperm, tau);
  out[1] = sparse_factor_tab(ws->Jnz, L2, U2, ws->dperm, tau, 0);
  out[2] = 0.0;
  for (int q = 0; q < SIOC_LNZ; q++) { double d = fabs(ws->Lx[q] - L2[q]); if (!(d <= out[2])) out[2] = d; }
  for (int p = 0; p < SIOC_UNZ; p++) { double d = fabs(ws->Ux[p] - U2[p]); if (!(d <= out[2])) out[2] = d; }
#if !defined(SIOC_FACTOR_GEN_COLS)
  out[3] = 0.0;
#elif defined(SIOC_SOLVE_GEN)
  out[3] = 1.0;
#else
  out[3] = 2.0;
#endif
  /* the solve in use against the table form, on b = (1, 2, ..., NX) */
  out[4] = 0.0;
  if (out[0] == 0.0) {
    double* b1 = ws->dx; double* b2 = ws->bu;
    for (int i = 0; i < SIOC_NX; i++) b1[i] = b2[i] = 1.0 + i;
    sparse_solve(ws->Lx, ws->Ux, b1, ws->wcol);
    sparse_solve_tab(ws->Lx, ws->Ux, b2, ws->wcol);
    for (int i = 0; i < SIOC_NX; i++) { double d = fabs(b1[i] - b2[i]); if (!(d <= out[4])) out[4] = d; }
  }
  ws->scaled = 0;
  return 0;
}

/* Mean time (ns) of `reps` calls of one phase inside C, free of interpreter overhead.
 * kind 0: model evaluation (F, J); 1: the Newton solve in use (sparse LU factor + solve unless
 * it falls back); 2: dense LU factor + solve; 3: zeta2 = C J^-1 B by output_sensitivity
 * (C = dy/dq at x, B at qk, J factored once); 4: the same zeta2 by the reference (m solves for
 * xi2, then C xi2); 5: sparse numeric factorization only; 6: sparse solve only; 7: the Ruiz
 * scaling of J (once per step); 9: the table form of the factorization (5 is the form in use);
 * 10: the table form of the sparse solve (6 is the form in use). */
double sioc_bench_phase(void* wsp, int kind, int reps, const double* qk, const double* pk,
                        const double* x, double tk, double eta, const double* sigma,
                        const double* fext) {
  sioc_ws* ws = (sioc_ws*)wsp;
  struct timespec t0, t1;
  eval_newton(ws, qk, pk, x, tk, eta, sigma, fext, ws->F, ws->Jnz);
  ws->scaled = 0;
  if (kind >= 3) {
    eval_inputs_nz(ws, qk);
    build_B(ws, eta, 1);
    eval_output_ws(ws, x, ws->y, ws->Yq);
    newton_factor(ws);
  }
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (int k = 0; k < reps; k++) {
    if (kind == 0) {
      eval_newton(ws, qk, pk, x, tk, eta, sigma, fext, ws->F, ws->Jnz);
    } else if (kind == 1) {
      newton_factor(ws);
      for (int i = 0; i < SIOC_NX; i++) ws->dx[i] = ws->F[i];
      newton_solve(ws, ws->dx);
    } else if (kind == 2) {
      sparse_to_dense(ws->Jnz, ws->J);
      lu_factor(ws->J, ws->piv, SIOC_NX);
      for (int i = 0; i < SIOC_NX; i++) ws->dx[i] = ws->F[i];
      lu_solve(ws->J, ws->piv, ws->dx, SIOC_NX);
    } else if (kind == 3) {
      output_sensitivity(ws, ws->Yq, SIOC_R, 0, SIOC_R, ws->zeta2, SIOC_R);
    } else if (kind == 5) {
      sparse_factor(ws->Jnz, ws->Lx, ws->Ux, ws->wcol, ws->dperm, SIOC_PIVOT_TAU);
    } else if (kind == 6) {
      for (int i = 0; i < SIOC_NX; i++) ws->dx[i] = ws->F[i];
      sparse_solve(ws->Lx, ws->Ux, ws->dx, ws->wcol);
    } else if (kind == 10) {
      for (int i = 0; i < SIOC_NX; i++) ws->dx[i] = ws->F[i];
      sparse_solve_tab(ws->Lx, ws->Ux, ws->dx, ws->wcol);
    } else if (kind == 9) {
      sparse_factor_tab(ws->Jnz, ws->Lx, ws->Ux, ws->dperm, SIOC_PIVOT_TAU, 0);
    } else if (kind == 7) {
      sparse_scale(ws->Jnz, ws->dscale, ws->wcol, 6, 0);
    } else if (kind == 4) {
      memcpy(ws->xi2, ws->B, sizeof(double) * SIOC_NX * SIOC_M);
      for (int c = 0; c < SIOC_M; c++) newton_solve(ws, ws->xi2 + c * SIOC_NX);
      for (int i = 0; i < SIOC_R; i++)
        for (int c = 0; c < SIOC_M; c++) {
          double s2 = 0.0;
          for (int q = 0; q < SIOC_N; q++) s2 += ws->Yq[i + q * SIOC_R] * ws->xi2[q + c * SIOC_NX];
          ws->zeta2[i + c * SIOC_R] = s2;
        }
    }
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  return ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / (double)reps;
}
