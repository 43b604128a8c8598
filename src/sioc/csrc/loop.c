/* sioc loops: chunks of steps run in C, without the interpreter between steps (issue 11).
 *
 * Included after core.c (same translation unit: the static model calls are visible).  Each
 * entry point repeats exactly what the per-step Python drivers do around one core call
 * (sioc_step / sioc_ioc_step), on rows of caller-owned trajectory arrays, so a chunk gives
 * bit-identical trajectories: the same core function on the same numbers.  Everything a
 * Python callable provides (inputs u(t), disturbances sigma(t), point forces, the reference
 * y~(t)) is evaluated by the driver before the chunk into per-step rows.  A step the C loop
 * cannot take the way the Python driver would (a failing core call, a measurement that needs
 * projecting, a non-finite input) ends the chunk at that step; the driver then reports it
 * or runs that step itself.  No allocation, no static data.
 */

/* the step must be taken by the Python driver (see sioc_ioc_loop_rows, sioc_ioc_checked_step) */
#define SIOC_LOOP_PYTHON 100
/* the IOC returned a non-finite input (the closed loop reports a RunInputError) */
#define SIOC_LOOP_BAD_U 101

/* who ended a closed-loop chunk (sioc_loop.who) */
#define SIOC_WHO_NONE 0
#define SIOC_WHO_MEASUREMENT 1   /* step k0 + done needs the Python controller (projection) */
#define SIOC_WHO_CONTROLLER 2    /* the IOC step failed (status in the return value) */
#define SIOC_WHO_INPUT 3         /* the IOC's u is not finite */
#define SIOC_WHO_PLANT 4         /* the plant step failed at substep sioc_loop.sub */

static int all_finite(const double* v, int n) {
  for (int i = 0; i < n; i++) if (!isfinite(v[i])) return 0;
  return 1;
}

/* Steps k0 .. k0 + nsteps - 1 of an open-loop run (sioc.integrators.simulate): step k goes
 * from rows k of Q (N+1, n), P (N+1, n), L (N+1, s) to rows k + 1, at t_k = t[k], with
 * u_{k+1} = U[k + 1] (N+1, m; NULL when m = 0), sigma = S[k + 1] (N+1, d; NULL when d = 0)
 * and the point forces FX[k - k0] (nsteps, 3 nf; NULL when nf = 0), exactly as one
 * sioc_step per step.  Writes phi[k + 1] (info[3]) and its[k + 1] (iterations) of each
 * completed step.  Returns SIOC_OK or the status of the first failing step, *done = the
 * number of completed steps; info (8) holds the last (failing) step's info. */
int sioc_step_rows(void* wsp, double* Q, double* P, double* L, const double* t,
                   const double* U, const double* S, const double* FX, double eta, double eps,
                   int maxit, int want_phi, int k0, int nsteps, double* phi, int* its,
                   double* info, int* done) {
  int st = SIOC_OK, i = 0;
  for (i = 0; i < nsteps; i++) {
    const long k = (long)k0 + i;
    st = sioc_step(wsp, Q + k * SIOC_N, P + k * SIOC_N, L + k * SIOC_S, t[k], eta,
                   U ? U + (k + 1) * SIOC_M : 0, S ? S + (k + 1) * SIOC_D : 0,
                   FX ? FX + (long)i * 3 * SIOC_NF : 0, eps, maxit, want_phi,
                   Q + (k + 1) * SIOC_N, L + (k + 1) * SIOC_S, P + (k + 1) * SIOC_N, info);
    if (st != SIOC_OK) break;
    phi[k + 1] = info[3];
    its[k + 1] = (int)info[0];
  }
  *done = i;
  return st;
}

/* sioc_ioc_step on a measurement already in qk, pk, with the checks of
 * SymplecticIOC._measured done in C: SIOC_LOOP_PYTHON (nothing computed) when q_k, p_k, y~ or
 * sigma has a non-finite entry or max |Phi(q_k, t_k)| > project_tol (the Python controller
 * then projects or raises the typed error), else the status of sioc_ioc_step.  Same
 * arguments as sioc_ioc_step plus project_tol. */
int sioc_ioc_checked_step(void* wsp, const double* qk, const double* pk, const double* lamk,
                          double tk, double eta, const double* yref, const double* sigma,
                          const double* fext, const double* Q, const double* R,
                          const double* umin, const double* umax, double eps, int maxit,
                          int want_phi, double* q1, double* lam1, double* p1, double* u,
                          double* info, const double* Qv, const double* yref_k,
                          double project_tol) {
  sioc_ws* ws = (sioc_ws*)wsp;
  if (!all_finite(qk, SIOC_N) || !all_finite(pk, SIOC_N) || !all_finite(yref, SIOC_R) ||
      !all_finite(sigma, SIOC_D))
    return SIOC_LOOP_PYTHON;
  if (eval_phi_max(ws, qk, tk) > project_tol) return SIOC_LOOP_PYTHON;
  return sioc_ioc_step(wsp, qk, pk, lamk, tk, eta, yref, sigma, fext, Q, R, umin, umax, eps,
                       maxit, want_phi, q1, lam1, p1, u, info, Qv, yref_k);
}

/* The arguments of sioc_ioc_checked_step in one struct (pointers, then doubles, then ints;
 * mirrored by sioc.compiled.binder.IOCArgs): one ctypes argument instead of 24. */
typedef struct {
  void* ws;
  const double *qk, *pk, *lamk, *yref, *sigma, *fext, *Q, *R, *umin, *umax;
  double *q1, *lam1, *p1, *u, *info;
  const double *Qv, *yref_k;
  double tk, eta, eps, project_tol;
  int maxit, want_phi;
} sioc_ioc_args;

int sioc_ioc_checked_step_args(const sioc_ioc_args* a) {
  return sioc_ioc_checked_step(a->ws, a->qk, a->pk, a->lamk, a->tk, a->eta, a->yref, a->sigma,
                               a->fext, a->Q, a->R, a->umin, a->umax, a->eps, a->maxit,
                               a->want_phi, a->q1, a->lam1, a->p1, a->u, a->info, a->Qv,
                               a->yref_k, a->project_tol);
}

/* One plant step of any model library: its sioc_step (same signature). */
typedef int (*sioc_step_fn)(void*, const double*, const double*, const double*, double, double,
                            const double*, const double*, const double*, double, int, int,
                            double*, double*, double*, double*);

/* A chunk of the closed loop IOC + internal plant (sioc.experiments.run_closed_loop).
 * Pointers first, then doubles, then ints (mirrored by sioc.compiled.binder.LoopArgs). */
typedef struct {
  /* controller: the SymplecticIOC's workspace, weights and own buffers */
  void* cws;
  const double *Qw, *Rw, *lo, *hi, *Qv;
  double *cqk, *cpk, *clk, *cq1, *cl1, *cp1, *cu, *cinfo;
  /* per-step rows of the chunk (row i: step k0 + i): y~(t_k + eta) (r), the effective
   * y~_k of the velocity term (r), sigma (d1), point forces (f1) of the internal model */
  const double *yref, *yrefk, *csig, *cfx;
  /* plant: its library's sioc_step, workspace and the stepper's buffers */
  void* pfn;
  void* pws;
  double *pqk, *ppk, *plk, *pq1, *pl1, *pp1, *pu, *pinfo;
  double* plam;                 /* lambda of the plant state (ps) */
  /* per-substep rows (row i * substeps + j): time, sigma (pd1), point forces (pf1) */
  const double *ptime, *psig, *pfx;
  /* records of the run (row k of arrays of N + 1 rows) */
  const double* t;
  double *Qr, *Pr, *Ur, *phi, *cpu;
  int *its, *piv, *rel;
  /* scalars */
  double eta, eps, project_tol, peta, peps;
  int maxit, pmaxit, substeps, ps, pd1, pf1, cd1, cf1;
  int k0, nsteps;
  /* outputs */
  int done, who, sub, pits;
} sioc_loop;

static double loop_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

/* Steps k0 .. k0 + nsteps - 1 of the closed loop: per step k, what run_closed_loop does with a
 * SymplecticIOC (controller.step: the measurement checks of _measured on q_k = Qr[k],
 * p_k = Pr[k], the IOC step from the controller's lambda warm start, lambda_k <- lambda_{k+1})
 * and an InternalPlant (advance: `substeps` sioc_step calls of the plant library with u held),
 * recording U[k+1], iterations, pivots, relaxations, cpu (controller time, s), phi_max and the
 * plant's q, p in rows k + 1.  Returns SIOC_OK or the status that ended the chunk early
 * (a->who says whose; SIOC_LOOP_PYTHON for a measurement the Python controller must take),
 * a->done = completed steps. */
int sioc_ioc_loop_rows(sioc_loop* a) {
  const int n = SIOC_N, s = SIOC_S, m = SIOC_M, r = SIOC_R;
  sioc_step_fn plant_step = (sioc_step_fn)a->pfn;
  int st = SIOC_OK, i = 0;
  a->who = SIOC_WHO_NONE; a->sub = 0;
  for (i = 0; i < a->nsteps; i++) {
    const long k = (long)a->k0 + i;
    const double tk = a->t[k];
    double* qk = a->Qr + k * n;
    double* pk = a->Pr + k * n;
    const double c0 = loop_now();
    /* controller.step: the measurement */
    if (!all_finite(qk, n) || !all_finite(pk, n) ||
        eval_phi_max((sioc_ws*)a->cws, qk, tk) > a->project_tol) {
      st = SIOC_LOOP_PYTHON; a->who = SIOC_WHO_MEASUREMENT; break;
    }
    memcpy(a->cqk, qk, sizeof(double) * n);
    memcpy(a->cpk, pk, sizeof(double) * n);
    st = sioc_ioc_step(a->cws, a->cqk, a->cpk, a->clk, tk, a->eta, a->yref + (long)i * r,
                       a->csig + (long)i * a->cd1, a->cfx + (long)i * a->cf1, a->Qw, a->Rw,
                       a->lo, a->hi, a->eps, a->maxit, 1, a->cq1, a->cl1, a->cp1, a->cu,
                       a->cinfo, a->Qv, a->yrefk + (long)i * r);
    if (st != SIOC_OK) { a->who = SIOC_WHO_CONTROLLER; break; }
    memcpy(a->clk, a->cl1, sizeof(double) * s);       /* warm start of lambda */
    a->cpu[k + 1] = loop_now() - c0;
    if (!all_finite(a->cu, m)) { st = SIOC_LOOP_BAD_U; a->who = SIOC_WHO_INPUT; break; }
    memcpy(a->Ur + (k + 1) * m, a->cu, sizeof(double) * m);
    a->its[k + 1] = (int)a->cinfo[0];
    a->piv[k + 1] = (int)a->cinfo[3];
    a->rel[k + 1] = (int)a->cinfo[5];
    /* plant.advance(u): substeps with u held, as SymplecticStepper.step copies them */
    int pits = 0;
    for (int j = 0; j < a->substeps; j++) {
      const long row = (long)i * a->substeps + j;
      memcpy(a->pqk, j == 0 ? qk : a->pq1, sizeof(double) * n);
      memcpy(a->ppk, j == 0 ? pk : a->pp1, sizeof(double) * n);
      memcpy(a->plk, j == 0 ? a->plam : a->pl1, sizeof(double) * a->ps);
      memcpy(a->pu, a->cu, sizeof(double) * m);
      st = plant_step(a->pws, a->pqk, a->ppk, a->plk, a->ptime[row], a->peta, a->pu,
                      a->psig + row * a->pd1, a->pfx + row * a->pf1, a->peps, a->pmaxit, 1,
                      a->pq1, a->pl1, a->pp1, a->pinfo);
      if (st != SIOC_OK) { a->who = SIOC_WHO_PLANT; a->sub = j; break; }
      pits += (int)a->pinfo[0];
    }
    if (st != SIOC_OK) break;
    memcpy(a->Qr + (k + 1) * n, a->pq1, sizeof(double) * n);
    memcpy(a->Pr + (k + 1) * n, a->pp1, sizeof(double) * n);
    memcpy(a->plam, a->pl1, sizeof(double) * a->ps);
    a->phi[k + 1] = a->pinfo[3];
    a->pits = pits;
  }
  a->done = i;
  return st;
}
