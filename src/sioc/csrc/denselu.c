/* Dense partial-pivoting LU (column-major a, N x N, in place; piv the row swaps) and its
 * solve: the fallback of the sparse Newton solve (core.c) and of the post-processing KKT
 * solve (post.c).  Included by both; needs <math.h>. */
static int lu_factor(double* a, int* piv, int N) {
  for (int k = 0; k < N; k++) {
    int p = k;
    double amax = fabs(a[k + k * N]);
    for (int i = k + 1; i < N; i++) {
      double v = fabs(a[i + k * N]);
      if (v > amax) { amax = v; p = i; }
    }
    piv[k] = p;
    if (!(amax > 0.0)) return k + 1;
    if (p != k) {
      for (int j = 0; j < N; j++) {
        double t = a[k + j * N]; a[k + j * N] = a[p + j * N]; a[p + j * N] = t;
      }
    }
    const double inv = 1.0 / a[k + k * N];
    double* colk = a + k * N;
    for (int i = k + 1; i < N; i++) colk[i] *= inv;
    for (int j = k + 1; j < N; j++) {
      double* colj = a + j * N;
      const double akj = colj[k];
      if (akj != 0.0) {
        for (int i = k + 1; i < N; i++) colj[i] -= colk[i] * akj;
      }
    }
  }
  return 0;
}

static void lu_solve(const double* a, const int* piv, double* b, int N) {
  for (int k = 0; k < N; k++) {
    int p = piv[k];
    if (p != k) { double t = b[k]; b[k] = b[p]; b[p] = t; }
  }
  for (int j = 0; j < N; j++) {
    const double bj = b[j];
    if (bj != 0.0) {
      const double* col = a + j * N;
      for (int i = j + 1; i < N; i++) b[i] -= col[i] * bj;
    }
  }
  for (int j = N - 1; j >= 0; j--) {
    const double* col = a + j * N;
    b[j] /= col[j];
    const double bj = b[j];
    for (int i = 0; i < j; i++) b[i] -= col[i] * bj;
  }
}
