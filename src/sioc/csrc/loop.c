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

/* the step must be taken by the Python driver (see sioc_rollout_rows, sioc_ioc_endpoint_step) */
#define SIOC_LOOP_PYTHON 100
/* the IOC returned a non-finite input (the closed loop reports a RunInputError) */
#define SIOC_LOOP_BAD_U 101

/* who ended a closed-loop chunk (sioc_rollout.who) */
#define SIOC_WHO_NONE 0
#define SIOC_WHO_MEASUREMENT 1   /* step k0 + done needs the Python controller (projection) */
#define SIOC_WHO_CONTROLLER 2    /* the IOC step failed (status in the return value) */
#define SIOC_WHO_INPUT 3         /* the IOC's u is not finite */
#define SIOC_WHO_PLANT 4         /* the plant step failed at substep sioc_rollout.sub */

static int all_finite(const double* v, int n) {
  for (int i = 0; i < n; i++) if (!isfinite(v[i])) return 0;
  return 1;
}

/* Steps k0 .. k0 + nsteps - 1 of an open-loop run (sioc.integrators.simulate): step k goes
 * from rows k of Q (N+1, n), P (N+1, n), L (N+1, s) to rows k + 1, at t_k = t[k], with
 * u_{k+1} = U[k + 1] (N+1, m; NULL when m = 0), sigma = S[k + 1] (N+1, d; NULL when d = 0)
 * and the point forces FX[k - k0] (nsteps, 3 nf; NULL when nf = 0), exactly as one
 * sioc_step per step.  Writes phi[k + 1] (phi_max) and its[k + 1] (iterations) of each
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
    phi[k + 1] = ((const sioc_step_info*)info)->phi_max;
    its[k + 1] = (int)((const sioc_step_info*)info)->iterations;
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

/* A generated function of time (sioc.compiled.time_function): CasADi's
 * fn(arg, res, iw, w, 0) with arg[0] -> *t (s), res[0] -> y, res[1] -> yd (dy/dt, or NULL). */
typedef int (*sioc_casadi_fn)(const double**, double**, long long*, double*, int);
typedef struct {
  void *fn, *arg, *res, *iw, *w;
  double *t;
  const double *y, *yd;
} sioc_timefn;

static int timefn_eval(const sioc_timefn* f, double t) {
  *f->t = t;
  return ((sioc_casadi_fn)f->fn)((const double**)f->arg, (double**)f->res, (long long*)f->iw,
                                 (double*)f->w, 0);
}

/* The arguments of sioc_ioc_checked_step in one struct (pointers, then doubles, then ints;
 * mirrored by sioc.compiled.binder.IOCArgs): one ctypes argument instead of 24.
 * ref.fn != NULL: y~(t_k + eta) is evaluated here into yref (the generated reference, no soft
 * start); dist.fn != NULL: sigma(t_k + eta/2) into sigma (the first SIOC_D entries). */
typedef struct {
  void* ws;
  const double *qk, *pk, *lamk, *yref, *sigma, *fext, *Q, *R, *umin, *umax;
  double *q1, *lam1, *p1, *u, *info;
  const double *Qv, *yref_k;
  sioc_timefn ref, dist;
  double tk, eta, eps, project_tol;
  int maxit, want_phi;
} sioc_ioc_args;

int sioc_ioc_checked_step_args(const sioc_ioc_args* a) {
  if (a->ref.fn) {
    if (timefn_eval(&a->ref, a->tk + a->eta)) return SIOC_LOOP_PYTHON;
    memcpy((double*)a->yref, a->ref.y, sizeof(double) * SIOC_R);
  }
  if (a->dist.fn) {
    if (timefn_eval(&a->dist, a->tk + a->eta / 2)) return SIOC_LOOP_PYTHON;
    memcpy((double*)a->sigma, a->dist.y, sizeof(double) * SIOC_D);
  }
  return sioc_ioc_checked_step(a->ws, a->qk, a->pk, a->lamk, a->tk, a->eta, a->yref, a->sigma,
                               a->fext, a->Q, a->R, a->umin, a->umax, a->eps, a->maxit,
                               a->want_phi, a->q1, a->lam1, a->p1, a->u, a->info, a->Qv,
                               a->yref_k, a->project_tol);
}

/* One plant step of any model library: its sioc_step (same signature). */
typedef int (*sioc_step_fn)(void*, const double*, const double*, const double*, double, double,
                            const double*, const double*, const double*, double, int, int,
                            double*, double*, double*, double*);

static double loop_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}


/* ------------------------------------------------------------------ end-point velocity term
 * sioc_ioc_checked_step for the IOC's end-point output-velocity term (Qd_hat, the default of
 * IOCOptions) and look-ahead term (Qa_hat), with the soft start of the reference: everything
 * SymplecticIOC._measured / _prepare / _velocity_target compute in Python from the measured
 * state and the reference values, here in C, so that Python only evaluates the reference -
 * or nothing, when the reference (ref) and the disturbance (dist) are generated functions of
 * time (sioc.compiled.time_function), evaluated here first (endpoint_rows_c: the rows below).
 *
 * Rows of RW (5, r), raw reference values y~ at the times (computed here as in Python:
 * t1 = t_k + eta, t1 + h, t1 - h, t_k, t_k + 2 eta):
 *   0: y~(t_k + eta)            -> y~_{k+1} (blended by the soft start), written to yref
 *   1, 2: y~(t_k + eta +- h)    -> ydot~_{k+1} = (row 1 - row 2) / (2 h)  (rate_derivative = 0;
 *                                  both blended), or row 1 = ydot~_{k+1} itself (rate_derivative = 1)
 *   3: y~_k, blended (y0_raw = 1); with y0_raw = 0 row 3 is unused and y~_k is the content
 *      of yref on entry (the previous step's y~_{k+1}, already blended)
 *   4: y~(t_k + 2 eta)          (look-ahead only, blended)
 * The soft start (soft = 1): a row y at time t with tau = (t - t0)/Ts < 1 becomes
 * y + (1 - s(max(tau, 0))) (e0 + ed0 (t - t0)), s(tau) = tau^3 (10 - 15 tau + 6 tau^2).
 * Then qdot_k from (q_k, p_k) by the post-processing library's sparse KKT solve (post_fn =
 * its sioc_post_rows, on its own workspace post_ws), ydot_k = dy/dq(q_k) qdot_k and the
 * effective y~_k of the core's velocity term
 *   yref_k = y~_{k+1} - Av (y~_{k+1} - y~_k) - Ad (ydot_k + ydot~_{k+1})
 *            [- Aa (y~(t_k + 2 eta) - y(q_k) + eta ydot_k)]
 * (Av, Ad, Aa: (r, r) row-major), written with ydot_k into the caller's buffers.
 * tk: t_k (s), also stored in the step's arguments.
 * Returns SIOC_LOOP_PYTHON (the IOC step not taken, yref and yref_k unchanged) when q_k, p_k,
 * sigma or a used reference row is not finite, max |Phi(q_k)| > project_tol, or the KKT matrix
 * is singular; else the status of sioc_ioc_step.  No allocation, no static data (scratch in
 * the caller's buffers and the model workspace's yk / Yk, which sioc_ioc_step recomputes). */
typedef int (*sioc_post_rows_fn)(void*, int, const double*, const double*, const double*,
                                 double*, double*, double*, double*, double, int*);

/* The terms of the step beyond the end-point data (NULL: none), see sioc_ioc_endpoint_step.
 *
 * Known input delay (delay = d > 0, SymplecticIOC._predict): before the step the measured
 * (q_k, p_k, lambda_k) is replaced by the internal model's prediction at t_k + d eta: d calls
 * of sioc_step on the predictor's own workspace pred_ws with the pending inputs pend (d, m; a
 * ring, oldest at row head), sigma(t_j + eta/2) by dist.fn when given (known = 1), else the
 * caller's rows psig (d, d1) (known = 0: zero), the point forces pfx (d, 3 nf; NULL when nf =
 * 0); the step is then solved from there.  On success u is stored in row head, head advances.
 *
 * Joint limits whose bounds follow the state (lim_vel = 1, SymplecticIOC._velocity_limits):
 * the last nl output rows (from r0) are joint coordinates theta; from theta_k = y(q_k)[r0..]
 * and thetadot_k = ydot_k[r0..] at the state the step starts from (the predicted one with a
 * delay; without one, meas = 1: thetadot_k = dy/dq(q_k)[r0..] qdm, the measured velocity the
 * caller copied to qdm, as _measured prefers it to the one recovered from p_k), mid = theta_k + (eta/2) thetadot_k, the bounds on theta_{k+1}
 *   lo = max(lo0, mid - half_vmax), hi = min(hi0, mid + half_vmax)   [velocity]
 *   lo = max(lo, (lo0 + mid)/2), hi = min(hi, (hi0 + mid)/2)         [look-ahead, lim_lookahead]
 * go to the workspace (sioc_set_state_limits, relax) and to lim_lo / lim_hi.
 * Joint-coordinate measurements (joint = 1): see the fields below. */
typedef int (*sioc_post_momentum_fn)(void*, const double*, const double*, double, double*, double*);

typedef struct {
  void* pred_ws;
  double* pend;
  const double *psig, *pfx;
  double *pq, *pp, *pl, *pq1, *pl1, *pp1, *pinfo;     /* scratch: n, n, s1, n, s1, n, 8 */
  const double *lim_lo0, *lim_hi0, *half_vmax, *qdm;
  double *lim_lo, *lim_hi;
  double pred_eps, relax;
  int delay, head, pred_maxit, known;
  int nl, r0, lim_vel, lim_lookahead, meas;
  int pred_status;              /* out: status of the failing predictor step (0: none) */
  /* joint-coordinate measurements (joint = 1): the generated tree embedding jfn (CasADi's
   * fn(arg, res, iw, w, 0); the caller wrote theta, theta_dot into its input buffers) gives
   * q (jq) and qdot (jqd); p = M(q) qdot by sioc_post_momentum (mom_fn on mom_ws), accepted
   * when the velocity-constraint residual is at rounding level (else the caller projects);
   * qdot is the measured velocity of the limit bounds (meas) */
  void *jfn, *jarg, *jres, *jiw, *jw, *mom_fn, *mom_ws;
  const double *jq, *jqd;
  int joint;
} sioc_ioc_ext;

typedef struct {
  sioc_ioc_args* step;           /* the checked step's arguments (tk, yref, yref_k written here) */
  void* post_fn;
  void* post_ws;
  double *RW;
  const double *Av, *Ad, *Aa, *e0, *ed0;
  double *yref, *yref_k, *qdot, *ydot, *rows;   /* rows: (5, r) scratch, the blended rows */
  int* post_fb;
  sioc_ioc_ext* ext;             /* delay, state-dependent limit bounds; NULL: none */
  /* ref.fn != NULL: the reference rows RW are evaluated here (y~ and its exact rate by the
   * generated code, which the Python side also calls); dist.fn != NULL: sigma(t_k + eta/2) */
  sioc_timefn ref, dist;
  double t0, Ts, h;
  /* endpoint = 0: no end-point or look-ahead term, the core's velocity target is y~_k itself */
  int soft, rate_derivative, y0_raw, lookahead, endpoint;
} sioc_ioc_ep_args;

/* the reference rows of the caller's _endpoint_rows, by the generated y~(t): same times,
 * same arithmetic; returns the rate flag (exact derivative once the soft start is over) */
__attribute__((optimize("fp-contract=off")))
static int endpoint_rows_c(const sioc_ioc_ep_args* a, double tk, double eta) {
  const int r = SIOC_R;
  double* RW = a->RW;
  const double t1 = tk + eta;
  const int rd = !a->soft || t1 - a->h >= a->t0 + a->Ts;    /* SymplecticIOC._rate_exact */
  int bad = timefn_eval(&a->ref, t1);
  memcpy(RW, a->ref.y, sizeof(double) * r);
  if (!a->endpoint) {
    /* no end-point term: the target and (velocity term) y~_k only */
  } else if (rd) {
    memcpy(RW + r, a->ref.yd, sizeof(double) * r);
  } else {
    bad |= timefn_eval(&a->ref, t1 + a->h);
    memcpy(RW + r, a->ref.y, sizeof(double) * r);
    bad |= timefn_eval(&a->ref, t1 - a->h);
    memcpy(RW + 2 * r, a->ref.y, sizeof(double) * r);
  }
  if (a->y0_raw) { bad |= timefn_eval(&a->ref, tk); memcpy(RW + 3 * r, a->ref.y, sizeof(double) * r); }
  if (a->lookahead) {
    bad |= timefn_eval(&a->ref, tk + 2 * eta);
    memcpy(RW + 4 * r, a->ref.y, sizeof(double) * r);
  }
  return bad ? -1 : rd;
}

/* the soft start's blend of one row (the arithmetic of SymplecticIOC._target, unfused) */
__attribute__((optimize("fp-contract=off")))
static void soft_blend(const sioc_ioc_ep_args* a, const double* y, double t, double* out) {
  const int r = SIOC_R;
  double tau = (t - a->t0) / a->Ts;
  if (!a->soft || tau >= 1.0) { memcpy(out, y, sizeof(double) * r); return; }
  if (tau < 0.0) tau = 0.0;
  const double sm = pow(tau, 3.0) * (10.0 - 15.0 * tau + 6.0 * pow(tau, 2.0));
  const double w = 1.0 - sm, dt = t - a->t0;
  for (int i = 0; i < r; i++) out[i] = y[i] + w * (a->e0[i] + a->ed0[i] * dt);
}

/* y(q) and dy/dq(q) into the workspace's yk, Yk, and ydot = dy/dq(q) qdot (r,): the one
 * computation of the output rate (sioc_ioc_endpoint_step, and SymplecticIOC's full path
 * through sioc_output_rate) */
__attribute__((optimize("fp-contract=off")))
static void output_rate(sioc_ws* ws, const double* q, const double* qdot, double* ydot) {
  const int r = SIOC_R, n = SIOC_N;
  (void)n;
  eval_output_ws(ws, q, ws->yk, ws->Yk);
#ifdef SIOC_YQ_NNZ
  /* over dy/dq's structural nonzeros (columns ascending: each row summed in the order of
   * the dense loop below) */
  for (int i = 0; i < r; i++) ydot[i] = 0.0;
  for (int t = 0; t < SIOC_YQ_NNZ; t++)
    ydot[sioc_yq_row[t]] += ws->Yk[sioc_yq_row[t] + sioc_yq_col[t] * r] * qdot[sioc_yq_col[t]];
#else
  for (int i = 0; i < r; i++) {
    double acc = 0.0;
    for (int j = 0; j < n; j++) acc += ws->Yk[i + j * r] * qdot[j];
    ydot[i] = acc;
  }
#endif
}

int sioc_output_rate(void* wsp, const double* q, const double* qdot, double* ydot) {
  output_rate((sioc_ws*)wsp, q, qdot, ydot);
  return 0;
}

/* The delay's prediction (sioc_ioc_ext): d symplectic steps from the measured state at tk,
 * the result in x->pq, pp, pl.  Returns 0, or the failing step's status. */
static int predict_delay(const sioc_ioc_ep_args* a, sioc_ioc_ext* x, double tk) {
  sioc_ioc_args* s = a->step;
  const int d = x->delay;
  const double eta = s->eta;
  double sig[SIOC_D1];
  memcpy(x->pq, s->qk, sizeof(double) * SIOC_N);
  memcpy(x->pp, s->pk, sizeof(double) * SIOC_N);
  memcpy(x->pl, s->lamk, sizeof(double) * SIOC_S);
  for (int j = 0; j < d; j++) {
    const double tj = tk + j * eta;
    if (SIOC_D > 0) {
      if (x->known && a->dist.fn) {
        if (timefn_eval(&a->dist, tj + eta / 2)) return SIOC_NONFINITE;
        memcpy(sig, a->dist.y, sizeof(double) * SIOC_D);
      } else if (x->known) {
        memcpy(sig, x->psig + (long)j * SIOC_D1, sizeof(double) * SIOC_D);
      } else {
        memset(sig, 0, sizeof(sig));
      }
      if (!all_finite(sig, SIOC_D)) return SIOC_NONFINITE;
    }
    const double* u = x->pend + (long)((x->head + j) % d) * SIOC_M;
    const int st = sioc_step(x->pred_ws, x->pq, x->pp, x->pl, tj, eta, u, sig,
                             x->pfx ? x->pfx + (long)j * 3 * SIOC_NF : 0, x->pred_eps,
                             x->pred_maxit, 0, x->pq1, x->pl1, x->pp1, x->pinfo);
    if (st != SIOC_OK) return st;
    memcpy(x->pq, x->pq1, sizeof(double) * SIOC_N);
    memcpy(x->pp, x->pp1, sizeof(double) * SIOC_N);
    memcpy(x->pl, x->pl1, sizeof(double) * SIOC_S);
  }
  return SIOC_OK;
}

/* The bounds on theta_{k+1} from theta_k = ws->yk[r0..] and thetadot_k = ws->Yk[r0..] qd
 * (the output and its Jacobian at q_k already in the workspace), into the workspace and
 * lim_lo / lim_hi; -1 when qd is not finite or the workspace rejects them.  The one
 * implementation of the bounds: sioc_ioc_endpoint_step and SymplecticIOC._velocity_limits
 * (sioc_state_limit_bounds) both call it, so either path gives the same bits. */
__attribute__((optimize("fp-contract=off")))
static int limit_bounds(sioc_ioc_ext* x, sioc_ws* ws, const double* qd, double eta) {
  const double he = 0.5 * eta;
  if (!all_finite(qd, SIOC_N)) return -1;
  for (int i = 0; i < x->nl; i++) {
    double td = 0.0;
    for (int j = 0; j < SIOC_N; j++) td += ws->Yk[x->r0 + i + j * SIOC_R] * qd[j];
    const double mid = td * he + ws->yk[x->r0 + i];
    double lo = mid - x->half_vmax[i], hi = mid + x->half_vmax[i];
    lo = x->lim_lo0[i] >= lo ? x->lim_lo0[i] : lo;
    hi = x->lim_hi0[i] <= hi ? x->lim_hi0[i] : hi;
    if (x->lim_lookahead) {
      const double l2 = (x->lim_lo0[i] + mid) * 0.5, h2 = (x->lim_hi0[i] + mid) * 0.5;
      lo = lo >= l2 ? lo : l2;
      hi = hi <= h2 ? hi : h2;
    }
    x->lim_lo[i] = lo; x->lim_hi[i] = hi;
  }
  return sioc_set_state_limits(ws, x->nl, x->lim_lo, x->lim_hi, x->relax);
}

/* A joint-coordinate measurement (ext joint = 1): the generated embedding's q, qdot into the
 * step's qk and qdm, p = M(q) qdot into pk; -1 (hand back) on a failure or a velocity residual
 * above rounding level. */
__attribute__((optimize("fp-contract=off")))
static int entry_joint_state(sioc_ioc_args* s, sioc_ioc_ext* x, double tk) {
  const int n = SIOC_N;
  if (((sioc_casadi_fn)x->jfn)((const double**)x->jarg, (double**)x->jres, (long long*)x->jiw,
                               (double*)x->jw, 0))
    return -1;
  if (!all_finite(x->jq, n) || !all_finite(x->jqd, n)) return -1;
  memcpy((double*)s->qk, x->jq, sizeof(double) * n);
  memcpy(x->qdm, x->jqd, sizeof(double) * n);
  double rmax = 0.0, vmax = 0.0;
  ((sioc_post_momentum_fn)x->mom_fn)(x->mom_ws, s->qk, x->qdm, tk, (double*)s->pk, &rmax);
  for (int i = 0; i < n; i++) { const double v = fabs(x->qdm[i]); vmax = v > vmax ? v : vmax; }
  return rmax <= 1e-14 * (1.0 + vmax) ? 0 : -1;
}

/* sigma(t_k + eta/2) and the reference rows at t_k = tk (generated, or the caller's RW),
 * checked finite; returns the rate flag (exact derivative), or -1 (hand back). */
__attribute__((optimize("fp-contract=off")))
static int entry_inputs(const sioc_ioc_ep_args* a, sioc_ioc_args* s, double tk) {
  const int r = SIOC_R, nrows = a->lookahead ? 5 : 4;
  int rate_d = a->rate_derivative;
  if (a->dist.fn) {
    if (timefn_eval(&a->dist, tk + s->eta / 2)) return -1;
    memcpy(s->sigma, a->dist.y, sizeof(double) * SIOC_D);
  }
  if (a->ref.fn && (rate_d = endpoint_rows_c(a, tk, s->eta)) < 0) return -1;
  if (!all_finite(s->sigma, SIOC_D)) return -1;
  for (int k = 0; k < nrows; k++)
    if ((k != 2 || !rate_d) && (k != 3 || a->y0_raw) && (a->endpoint || k == 0 || k == 3) &&
        !all_finite(a->RW + k * r, r))
      return -1;
  return rate_d;
}

/* The blended targets into a->rows: y~_{k+1} (row 0), ydot~_{k+1} (1), y~_k (3), y~(t_k +
 * 2 eta) (4, look-ahead); -1 when one is not finite. */
__attribute__((optimize("fp-contract=off")))
static int entry_targets(const sioc_ioc_ep_args* a, const sioc_ioc_args* s, int rate_d) {
  const int r = SIOC_R;
  double* y1 = a->rows;                 /* y~_{k+1} */
  double* rate = a->rows + r;           /* ydot~_{k+1} */
  double* ym = a->rows + 2 * r;         /* scratch: the blended row 2 */
  double* y0 = a->rows + 3 * r;         /* y~_k */
  double* y2 = a->rows + 4 * r;         /* y~(t_k + 2 eta) */
  const double t1 = s->tk + s->eta;
  soft_blend(a, a->RW, t1, y1);
  if (!a->endpoint) {
    for (int i = 0; i < r; i++) rate[i] = 0.0;      /* unused */
  } else if (rate_d) {
    memcpy(rate, a->RW + r, sizeof(double) * r);
  } else {
    soft_blend(a, a->RW + r, t1 + a->h, rate);
    soft_blend(a, a->RW + 2 * r, t1 - a->h, ym);
    for (int i = 0; i < r; i++) rate[i] = (rate[i] - ym[i]) / (2 * a->h);
  }
  if (a->y0_raw) soft_blend(a, a->RW + 3 * r, s->tk, y0);
  else memcpy(y0, a->yref, sizeof(double) * r);      /* the previous step's y~_{k+1} */
  if (a->endpoint && a->lookahead) soft_blend(a, a->RW + 4 * r, s->tk + 2.0 * s->eta, y2);
  for (int i = 0; i < r; i++) if (!isfinite(y1[i]) || !isfinite(rate[i]) || !isfinite(y0[i]))
    return -1;
  return 0;
}

/* The effective y~_k of the core's velocity term (SymplecticIOC._velocity_target) from the
 * targets in a->rows, ydot_k and y(q_k) (ws->yk). */
__attribute__((optimize("fp-contract=off")))
static void entry_velocity_target(const sioc_ioc_ep_args* a, const sioc_ws* ws, double eta) {
  const int r = SIOC_R;
  const double *y1 = a->rows, *rate = a->rows + r, *y0 = a->rows + 3 * r, *y2 = a->rows + 4 * r;
  if (!a->endpoint) { memcpy(a->yref_k, y0, sizeof(double) * r); return; }
  for (int i = 0; i < r; i++) {
    double sv = 0.0, sd = 0.0;
    for (int j = 0; j < r; j++) {
      sv += a->Av[i * r + j] * (y1[j] - y0[j]);
      sd += a->Ad[i * r + j] * (a->ydot[j] + rate[j]);
    }
    a->yref_k[i] = (y1[i] - sv) - sd;
  }
  if (a->lookahead) {
    for (int i = 0; i < r; i++) {
      double sa = 0.0;
      for (int j = 0; j < r; j++) sa += a->Aa[i * r + j] * ((y2[j] - ws->yk[j]) + eta * a->ydot[j]);
      a->yref_k[i] -= sa;
    }
  }
}

__attribute__((optimize("fp-contract=off")))
int sioc_ioc_endpoint_step(const sioc_ioc_ep_args* a, double tk) {
  sioc_ioc_args* s = a->step;
  sioc_ws* ws = (sioc_ws*)s->ws;
  sioc_ioc_ext* x = a->ext;
  const int n = SIOC_N;
  /* the measurement (Python's _measured projects or raises) */
  if (x && x->joint && entry_joint_state(s, x, tk)) return SIOC_LOOP_PYTHON;
  if (!all_finite(s->qk, n) || !all_finite(s->pk, n)) return SIOC_LOOP_PYTHON;
  if (eval_phi_max(ws, s->qk, tk) > s->project_tol) return SIOC_LOOP_PYTHON;
  /* the state the step starts from: the measured one, or the delay's prediction (copied to
   * the step's qk, pk, lamk once the step is taken; a step handed back leaves them measured) */
  const double *qk = s->qk, *pk = s->pk, *lamk = s->lamk;
  if (x && x->delay > 0) {
    x->pred_status = predict_delay(a, x, tk);
    if (x->pred_status != SIOC_OK) return SIOC_LOOP_PYTHON;
    tk = tk + x->delay * s->eta;
    qk = x->pq; pk = x->pp; lamk = x->pl;
  }
  s->tk = tk;
  const int rate_d = entry_inputs(a, s, tk);
  if (rate_d < 0 || entry_targets(a, s, rate_d)) return SIOC_LOOP_PYTHON;
  /* qdot_k, ydot_k from the measured state: for the end-point terms and the limit bounds */
  if (a->endpoint || (x && x->lim_vel)) {
    const int bad = ((sioc_post_rows_fn)a->post_fn)(a->post_ws, 1, qk, pk, &tk, a->qdot,
                                                    0, 0, 0, 0.0, a->post_fb);
    if (bad || !all_finite(a->qdot, n)) return SIOC_LOOP_PYTHON;
    output_rate(ws, qk, a->qdot, a->ydot);
  }
  if (x && x->lim_vel &&
      limit_bounds(x, ws, (x->meas || x->joint) && x->delay == 0 ? x->qdm : a->qdot, s->eta))
    return SIOC_LOOP_PYTHON;
  entry_velocity_target(a, ws, s->eta);
  memcpy(a->yref, a->rows, sizeof(double) * SIOC_R);
  if (qk != s->qk) {
    memcpy((double*)s->qk, qk, sizeof(double) * SIOC_N);
    memcpy((double*)s->pk, pk, sizeof(double) * SIOC_N);
    memcpy((double*)s->lamk, lamk, sizeof(double) * SIOC_S);
  }
  const int st = sioc_ioc_step(s->ws, s->qk, s->pk, s->lamk, s->tk, s->eta, s->yref, s->sigma,
                               s->fext, s->Q, s->R, s->umin, s->umax, s->eps, s->maxit,
                               s->want_phi, s->q1, s->lam1, s->p1, s->u, s->info, s->Qv,
                               s->yref_k);
  if (st == SIOC_OK && x && x->delay > 0) {
    memcpy(x->pend + (long)x->head * SIOC_M, s->u, sizeof(double) * SIOC_M);
    x->head = (x->head + 1) % x->delay;
  }
  return st;
}

/* The joint-limit bounds of SymplecticIOC._velocity_limits (its full path) from q (n,) and
 * qd (n,): the output at q into the workspace, then limit_bounds.  Returns 0 or -1. */
int sioc_state_limit_bounds(void* wsp, void* ext, const double* q, const double* qd, double eta) {
  sioc_ws* ws = (sioc_ws*)wsp;
  sioc_ioc_ext* x = (sioc_ioc_ext*)ext;
  if (!x || !x->lim_vel) return -1;
  eval_output_ws(ws, q, ws->yk, ws->Yk);
  return limit_bounds(x, ws, qd, eta);
}

/* A chunk of a closed loop in C (sioc.experiments.rollout): the controller's one C entry
 * (sioc_ioc_endpoint_step on its own arguments, exactly as SymplecticIOC.step calls it) and a
 * plant library's sioc_step (InternalPlant.advance: substeps with u held), step by step in the
 * generic loop's order, on rows of the run's records.  What the controller's Python side does
 * around its entry is done here too: y0_raw from the time of the last target (yref_time, in/out,
 * as SymplecticIOC._endpoint_rows), the lambda warm start (as _finish).  A step the entry hands
 * back (SIOC_LOOP_PYTHON: a measurement to project) ends the chunk before it (who =
 * measurement), a failing step ends it at that step (who = controller / input / plant).
 * Pointers, then doubles, then ints (mirrored by sioc.compiled.binder.RolloutArgs). */
typedef struct {
  sioc_ioc_ep_args* centry;
  void* pfn;
  void* pws;
  double *pqk, *ppk, *plk, *pq1, *pl1, *pp1, *pu, *pinfo;
  double* plam;                 /* lambda of the plant state (ps) */
  const double *ptime, *psig, *pfx;
  const double* t;
  double *Qr, *Pr, *Ur, *phi, *cpu;
  int *its, *piv, *rel;
  double peta, peps, yref_time;
  int pmaxit, substeps, ps, pd1, pf1;
  int k0, nsteps;
  int done, who, sub, pits;
} sioc_rollout;

int sioc_rollout_rows(sioc_rollout* a) {
  sioc_ioc_ep_args* e = a->centry;
  sioc_ioc_args* c = e->step;
  const int n = SIOC_N, m = SIOC_M;
  const int d = e->ext ? e->ext->delay : 0;
  sioc_step_fn plant_step = (sioc_step_fn)a->pfn;
  int st = SIOC_OK, i = 0;
  a->who = SIOC_WHO_NONE; a->sub = 0;
  for (i = 0; i < a->nsteps; i++) {
    const long k = (long)a->k0 + i;
    const double tk = a->t[k];
    double* qk = a->Qr + k * n;
    double* pk = a->Pr + k * n;
    const double c0 = loop_now();
    /* controller.step(t_k, state) */
    const double t1 = d ? tk + d * c->eta : tk;
    e->y0_raw = a->yref_time != t1;
    memcpy((double*)c->qk, qk, sizeof(double) * n);
    memcpy((double*)c->pk, pk, sizeof(double) * n);
    st = sioc_ioc_endpoint_step(e, tk);
    if (st == SIOC_LOOP_PYTHON) { a->who = SIOC_WHO_MEASUREMENT; break; }
    if (st != SIOC_OK) { a->who = SIOC_WHO_CONTROLLER; break; }
    a->yref_time = t1 + c->eta;
    memcpy((double*)c->lamk, c->lam1, sizeof(double) * SIOC_S);    /* warm start of lambda */
    a->cpu[k + 1] = loop_now() - c0;
    if (!all_finite(c->u, m)) { st = SIOC_LOOP_BAD_U; a->who = SIOC_WHO_INPUT; break; }
    memcpy(a->Ur + (k + 1) * m, c->u, sizeof(double) * m);
    const sioc_ioc_info* rec = (const sioc_ioc_info*)c->info;
    a->its[k + 1] = (int)rec->iterations;
    a->piv[k + 1] = (int)rec->pivots;
    a->rel[k + 1] = (int)rec->relaxations;
    /* plant.advance(u): substeps with u held, as SymplecticStepper.step copies them */
    int pits = 0;
    for (int j = 0; j < a->substeps; j++) {
      const long row = (long)i * a->substeps + j;
      memcpy(a->pqk, j == 0 ? qk : a->pq1, sizeof(double) * n);
      memcpy(a->ppk, j == 0 ? pk : a->pp1, sizeof(double) * n);
      memcpy(a->plk, j == 0 ? a->plam : a->pl1, sizeof(double) * a->ps);
      memcpy(a->pu, c->u, sizeof(double) * m);
      st = plant_step(a->pws, a->pqk, a->ppk, a->plk, a->ptime[row], a->peta, a->pu,
                      a->psig + row * a->pd1, a->pfx + row * a->pf1, a->peps, a->pmaxit, 1,
                      a->pq1, a->pl1, a->pp1, a->pinfo);
      if (st != SIOC_OK) { a->who = SIOC_WHO_PLANT; a->sub = j; break; }
      pits += (int)((const sioc_step_info*)a->pinfo)->iterations;
    }
    if (st != SIOC_OK) break;
    memcpy(a->Qr + (k + 1) * n, a->pq1, sizeof(double) * n);
    memcpy(a->Pr + (k + 1) * n, a->pp1, sizeof(double) * n);
    memcpy(a->plam, a->pl1, sizeof(double) * a->ps);
    a->phi[k + 1] = ((const sioc_step_info*)a->pinfo)->phi_max;
    a->pits = pits;
  }
  a->done = i;
  return st;
}
