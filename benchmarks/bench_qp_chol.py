"""Benchmark: the IOC QP's Cholesky (csrc/iocqp.c ``qp_chol``) against its column-at-a-time form.

The QP of eq (37) factors H (m x m) at every IOC iteration; for a redundant arm m is the number of
joints (64 on the 64-link chain).  ``qp_chol`` subtracts a panel of four factored columns from
each trailing column in one pass; the reference below is the loop it replaced (one column at a
time, each trailing entry loaded and stored once per column).  Both give every entry its updates
in the same order, each a separate multiply-subtract, so the factors must be the same bits: the
benchmark checks that on random SPD matrices for every k = 1..80 before timing.

Built in one C program (``iocqp.c`` included, so its static functions are visible), compiled with
the package's flags (``sioc.compiled.cbuild.CFLAGS``); times both forms and the whole
``sioc_ioc_qp`` (all bounds inactive: Cholesky, one solve, the check) at k = 8, 16, 32, 64, 128,
interleaved, best of 30 samples per form and k; prints medians and ratios.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_qp_chol.py``
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

CSRC = Path(__file__).resolve().parents[1] / "src" / "sioc" / "csrc"

PROGRAM = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "iocqp.c"
#include "lemke.c"

/* the column-at-a-time right-looking Cholesky that qp_chol replaced (reference) */
static int chol_columns(double* A, int k)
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

static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }

static void spd(double* H, int k, unsigned seed)
{
    double* A = malloc(sizeof(double) * k * k);
    srand(seed);
    for (int i = 0; i < k * k; i++) A[i] = rand() / (double)RAND_MAX - 0.5;
    for (int i = 0; i < k; i++)
        for (int j = 0; j < k; j++) {
            double s = 0.0;
            for (int q = 0; q < k; q++) s += A[i + q * k] * A[j + q * k];
            H[i + j * k] = s + (i == j ? 0.1 : 0.0);
        }
    free(A);
}

int main(void)
{
    int mismatches = 0;
    for (int k = 1; k <= 80; k++) {
        double *H = malloc(8 * k * k), *L1 = malloc(8 * k * k), *L2 = malloc(8 * k * k);
        spd(H, k, 1000u + k);
        memcpy(L1, H, 8 * k * k); memcpy(L2, H, 8 * k * k);
        if (chol_columns(L1, k) != qp_chol(L2, k)) mismatches++;
        for (int j = 0; j < k; j++)
            for (int i = j; i < k; i++) if (memcmp(&L1[i + j * k], &L2[i + j * k], 8)) mismatches++;
        free(H); free(L1); free(L2);
    }
    printf("same bits as the column form, k = 1..80: %s (%d entries differ)\n", mismatches ? "NO" : "yes", mismatches);
    const int ks[] = {8, 16, 32, 64, 128};
    for (int n = 0; n < 5; n++) {
        const int k = ks[n];
        double *H = malloc(8 * k * k), *L = malloc(8 * k * k), g[128], lo[128], hi[128], u[128], uu[128], z[256], info[5];
        spd(H, k, 7u);
        for (int a = 0; a < k; a++) { g[a] = 0.01 * (a + 1); lo[a] = -1e6; hi[a] = 1e6; }
        double* w = malloc(8 * sioc_ioc_qp_work_size(k));
        int* iw = malloc(4 * sioc_ioc_qp_iwork_size(k));
        const int reps = k <= 16 ? 2000 : k <= 64 ? 200 : 40;
        double best[3] = {1e9, 1e9, 1e9};
        for (int s = 0; s < 30; s++) {
            for (int f = 0; f < 3; f++) {
                double t0 = now();
                for (int r = 0; r < reps; r++) {
                    if (f < 2) { memcpy(L, H, 8 * k * k); if (f == 0) chol_columns(L, k); else qp_chol(L, k); }
                    else sioc_ioc_qp(k, H, g, lo, hi, 0, u, uu, z, info, w, iw);
                }
                double t = (now() - t0) / reps * 1e6;
                if (t < best[f]) best[f] = t;
            }
        }
        printf("k = %3d: Cholesky column form %8.2f us, panels of four %8.2f us (ratio %.2f); "
               "sioc_ioc_qp (bounds inactive) %8.2f us\n", k, best[0], best[1], best[1] / best[0], best[2]);
        free(H); free(L); free(w); free(iw);
    }
    return mismatches != 0;
}
"""


def main() -> int:
    from sioc.compiled.cbuild import CFLAGS
    flags = [f for f in CFLAGS if f not in ("-fPIC", "-shared")]
    print(f"uptime: {os.popen('uptime').read().strip()}")
    with tempfile.TemporaryDirectory() as tmp:
        src, exe = Path(tmp) / "bench_qp_chol.c", Path(tmp) / "bench_qp_chol"
        src.write_text(PROGRAM)
        subprocess.run(["cc", *flags, f"-I{CSRC}", "-include", "stdlib.h", str(src), "-o", str(exe), "-lm"],
                       check=True)
        rc = subprocess.run([str(exe)]).returncode
    print(f"uptime: {os.popen('uptime').read().strip()}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
