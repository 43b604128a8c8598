/* sioc sparse Newton solve: numeric LU of Pr J Pc on a static pattern (see
 * sioc.compiled.sparse: diagonal pivot sequence with a threshold test on the equilibrated J
 * at sample configurations, symbolic factorization, once per model at compile time; row
 * order sioc_perm, column order sioc_pcol).  Included after the generated model code, which
 * defines the tables sioc_jp/ji (J in CCS), sioc_perm, sioc_pcol, sioc_lp/li (L, strict
 * lower, unit diagonal), sioc_up/ui (U, diagonal last), the straight-line code and / or the
 * term tables of the factorization (below) and the sizes SIOC_NX, SIOC_JNZ, SIOC_LNZ, SIOC_UNZ.
 *
 * No allocation: the values live in caller-owned arrays.  Each static pivot is checked by
 * the threshold partial-pivoting test on the symmetrically equilibrated matrix D J D
 * (D from sparse_scale): tau d_i |a_ij| <= d_j |u_jj| for every i in L's pattern of column
 * j (a_ij: the entry of L before its division by the pivot), i.e. every multiplier of the scaled LU is at most 1/tau.  A failing (or zero, or
 * non-finite) pivot returns j + 1 and the caller falls back to the dense
 * partial-pivoting LU.  The scaling matters: J is a saddle-point matrix whose coordinate
 * block is ~M/eta and whose constraint blocks are ~eta Phi_q, so the unscaled test would
 * reject every multiplier pivot (Schur complement ~eta^3 Phi M^-1 Phi') although the
 * elimination is stable.
 */

/* c - a b, fused (one rounding) where the machine has FMA, so that the two factorization
 * forms below round alike whatever the compiler contracts */
#if defined(__FMA__) || defined(FP_FAST_FMA)
#define SIOC_FMS(a, b, c) fma(-(a), (b), (c))
#else
#define SIOC_FMS(a, b, c) ((c) - (a) * (b))
#endif

/* Symmetric Ruiz equilibration of J: d (NX) such that every row and column of D J D has
 * max-abs close to 1 (iters sweeps, each halves the log imbalance); r: NX scratch.
 * warm != 0 starts from the d passed in (the scale of an earlier, nearby J) instead of 1.
 * (Straight-line code for a sweep was measured no faster on the delta robot: 5.5 against
 * 5.0 us; the work, three products and two maxima per entry, is what it costs.) */
static void sparse_scale(const double* Jnz, double* d, double* r, int iters, int warm) {
  if (!warm)
    for (int i = 0; i < SIOC_NX; i++) d[i] = 1.0;
  for (int it = 0; it < iters; it++) {
    for (int i = 0; i < SIOC_NX; i++) r[i] = 0.0;
    for (int c = 0; c < SIOC_NX; c++) {
      const double dc = d[c];
      double rc = 0.0;
      for (int p = sioc_jp[c]; p < sioc_jp[c + 1]; p++) {
        const int i = sioc_ji[p];
        const double v = fabs(Jnz[p]) * d[i] * dc;
        /* branch-free maxima (a data-dependent branch mispredicts about half the time) */
        r[i] = v > r[i] ? v : r[i];
        rc = v > rc ? v : rc;
      }
      r[c] = rc > r[c] ? rc : r[c];
    }
    for (int i = 0; i < SIOC_NX; i++)
      if (r[i] > 0.0 && isfinite(r[i])) d[i] /= sqrt(r[i]);
  }
}

/* The numeric LU on the static pattern comes in two forms, the same operations in the same
 * order (so the same factors, both with fused multiply-subtracts):
 * - the straight-line form sioc_factor_gen / sioc_solve_gen with constant indices
 *   (sioc.compiled.sparse.c_straight_line): the whole factorization and solve up to
 *   sparse.SPLIT_MAX_TERMS Crout terms, beyond it the first SIOC_FACTOR_GEN_COLS columns;
 * - the table form: Crout (dot-product) form on the term tables sioc_ca / sioc_ctp / sioc_ct of
 *   sioc.compiled.sparse.crout_terms (SIOC_CT_TABLES): column by column, each U entry (rows
 *   ascending, the pivot last) and then each L entry is its J value minus its terms L_ik U_kj
 *   in ascending k, the L entries divided by the pivot.  No scatter into a work vector, whose
 *   store-to-load chains made the left-looking form it replaced latency bound.  The terms are
 *   interleaved (L index, U index) pairs, 16-bit where L and U fit.  It runs the columns
 *   after the straight-line ones; a model without them has the tables only in the diagnostics
 *   build (SIOC_DIAGNOSTICS: sioc_sparse_factor_compare, sioc_bench_phase).
 * The factorization returns 0 on success, j + 1 if pivot j fails the threshold test (or is
 * not finite).  dp: the scale d in the row order (dp[i] = d[sioc_perm[i]]). */
#ifdef SIOC_CT_TABLES
static int sparse_factor_tab(const double* Jnz, double* Lx, double* Ux, const double* dp,
                             double tau, int j0) {
  for (int j = j0; j < SIOC_NX; j++) {
    const int uend = sioc_up[j + 1] - 1;           /* diagonal entry of U(:, j) */
    for (int p = sioc_up[j]; p <= uend; p++) {
      const int a = sioc_ca[p];
      double v = a >= 0 ? Jnz[a] : 0.0;
      for (int t = sioc_ctp[p]; t < sioc_ctp[p + 1]; t++) v = SIOC_FMS(Lx[sioc_ct[2 * t]], Ux[sioc_ct[2 * t + 1]], v);
      Ux[p] = v;
    }
    double cmax = 0.0;
    for (int q = sioc_lp[j]; q < sioc_lp[j + 1]; q++) {
      const int e = SIOC_UNZ + q;
      const int a = sioc_ca[e];
      double v = a >= 0 ? Jnz[a] : 0.0;
      for (int t = sioc_ctp[e]; t < sioc_ctp[e + 1]; t++) v = SIOC_FMS(Lx[sioc_ct[2 * t]], Ux[sioc_ct[2 * t + 1]], v);
      Lx[q] = v;
      const double r = fabs(v) * dp[sioc_li[q]];
      cmax = r > cmax ? r : (r == r ? cmax : r);  /* max, NaN sticks */
    }
    const double piv = Ux[uend];
    if (!(fabs(piv) * dp[j] >= tau * cmax) || !(fabs(piv) > 0.0) || !isfinite(piv)) return j + 1;
    const double inv = 1.0 / piv;
    for (int q = sioc_lp[j]; q < sioc_lp[j + 1]; q++) Lx[q] *= inv;
  }
  return 0;
}
#endif

/* The numeric factorization in use: the straight-line columns, then the table form (w: unused
 * NX scratch). */
static int sparse_factor(const double* Jnz, double* Lx, double* Ux, double* w, const double* dp,
                         double tau) {
  (void)w;
#if !defined(SIOC_FACTOR_GEN_COLS)
  return sparse_factor_tab(Jnz, Lx, Ux, dp, tau, 0);
#elif defined(SIOC_SOLVE_GEN)                      /* straight-line throughout */
  return sioc_factor_gen(Jnz, Lx, Ux, dp, tau);
#else
  const int st = sioc_factor_gen(Jnz, Lx, Ux, dp, tau);
  return st ? st : sparse_factor_tab(Jnz, Lx, Ux, dp, tau, SIOC_FACTOR_GEN_COLS);
#endif
}

/* Solves J x = b in place: (Pr J Pc)(Pc' x) = Pr b  (w: NX scratch); the table form */
#if !defined(SIOC_SOLVE_GEN) || defined(SIOC_DIAGNOSTICS)
static void sparse_solve_tab(const double* Lx, const double* Ux, double* b, double* w) {
  for (int j = 0; j < SIOC_NX; j++) w[j] = b[sioc_perm[j]];
  for (int j = 0; j < SIOC_NX; j++) {
    const double wj = w[j];
    for (int p = sioc_lp[j]; p < sioc_lp[j + 1]; p++) w[sioc_li[p]] = SIOC_FMS(Lx[p], wj, w[sioc_li[p]]);
  }
  for (int j = SIOC_NX - 1; j >= 0; j--) {
    const int d = sioc_up[j + 1] - 1;
    const double wj = (w[j] /= Ux[d]);
    for (int p = sioc_up[j]; p < d; p++) w[sioc_ui[p]] = SIOC_FMS(Ux[p], wj, w[sioc_ui[p]]);
  }
  for (int j = 0; j < SIOC_NX; j++) b[sioc_pcol[j]] = w[j];
}
#endif

/* The solve in use: the straight-line sioc_solve_gen where the model has it, else the table form */
static void sparse_solve(const double* Lx, const double* Ux, double* b, double* w) {
#ifdef SIOC_SOLVE_GEN
  sioc_solve_gen(Lx, Ux, b, w);
#else
  sparse_solve_tab(Lx, Ux, b, w);
#endif
}

/* dense column-major copy of J (NX x NX) from its CCS values */
static void sparse_to_dense(const double* Jnz, double* Jd) {
  memset(Jd, 0, sizeof(double) * SIOC_NX * SIOC_NX);
  for (int c = 0; c < SIOC_NX; c++)
    for (int p = sioc_jp[c]; p < sioc_jp[c + 1]; p++) Jd[sioc_ji[p] + c * SIOC_NX] = Jnz[p];
}

/* Transposed solve of a block of KB right-hand sides: J' z_k = v_k, k < KB, with the LU of
 * sparse_factor.  J' = Pc U' L' Pr, so (U' L') (Pr z) = Pc' v: U' t = Pc' v is a forward
 * substitution whose row j is U's column j, L' s = t a backward one whose row j is L's
 * column j (both gather: row j is accumulated in registers), z = Pr' s.
 * W (NX x KB, row-major: W[j KB + k] is entry j of right-hand side k, in the pivot order):
 * on entry W[j KB + k] = v_k[sioc_pcol[j]]; on exit W[j KB + k] = z_k[sioc_perm[j]].
 * j0: rows j < j0 of the entry W are zero (a sparse right-hand side: U' t = 0 there, so
 * the forward pass starts at j0); j1: rows j < j1 of the result are not needed (the
 * backward pass stops there; 0 for the whole z).  Inlined with a constant KB so that the
 * k loops are fixed-length vector operations. */
static inline __attribute__((always_inline)) void sparse_solve_t_block(
    const double* Lx, const double* Ux, double* W, int j0, int j1, const int KB) {
  double acc[16];                                 /* row j, kept in registers (KB <= 16) */
  for (int j = j0; j < SIOC_NX; j++) {
    double* wj = W + (long)j * KB;
    for (int k = 0; k < KB; k++) acc[k] = wj[k];
    const int d = sioc_up[j + 1] - 1;
    for (int p = sioc_up[j]; p < d; p++) {
      const int i = sioc_ui[p];
      if (i < j0) continue;                       /* t_i = 0 */
      const double u = Ux[p];
      const double* wi = W + (long)i * KB;
      for (int k = 0; k < KB; k++) acc[k] -= u * wi[k];
    }
    const double piv = Ux[d];
    for (int k = 0; k < KB; k++) wj[k] = acc[k] / piv;
  }
  for (int j = SIOC_NX - 1; j >= j1; j--) {
    double* wj = W + (long)j * KB;
    for (int k = 0; k < KB; k++) acc[k] = wj[k];
    for (int p = sioc_lp[j]; p < sioc_lp[j + 1]; p++) {
      const double l = Lx[p];
      const double* wi = W + (long)sioc_li[p] * KB;
      for (int k = 0; k < KB; k++) acc[k] -= l * wi[k];
    }
    for (int k = 0; k < KB; k++) wj[k] = acc[k];
  }
}
