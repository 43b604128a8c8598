"""Benchmark: how compile time and step cost grow with the robot (issue 11).

Models: a spatial N-link chain (all revolute, all actuated, public model API) for
N = 2 ... 64, a planar ladder of N four-bar loops, the delta robot, UR5 and Panda
(``sioc.load_urdf`` on example-robot-data).  Per model, side by side in one run:

* compile time: ``compile_model`` + the C library (fresh cache directory, so gcc runs), wall
  clock and CPU time (this process and its compilers: the generated units compile in
  parallel, so on a loaded machine the wall clock depends on the load), size of the generated
  model code, fill (nnz of L + U) of the static-pivot sparse LU;
* symplectic step: ``sioc_step`` through its pre-bound ctypes call (C, ~0.3 us ctypes);
* IOC step: ``sioc_ioc_step`` the same way, replayed on the states of a closed-loop run,
  side by side with the reference mode of the same library (xi2 = J^-1 B by m solves, the
  implementation before the transposed output sensitivity), its split per IOC iteration
  (``ioc_profile``) and the LCP pivots;
* MuJoCo: ``mj_step`` with the RK4 integrator at the same eta on ``sioc.plants`` MJCF
  export, ``nstep`` steps per call (no per-step Python);
* Pinocchio: ABA + classical RK4 (4 ``pin.aba`` calls + numpy) from Python, open chains only;
  the Python call overhead is reported (time of ``pin.aba`` on a 1-dof model).

Then the chains' IOC step (defaults) and symplectic step are timed again, every chain once per
round (``--interleave-rounds``, default 3), so that the exponents of these medians are
side-by-side figures: the rows above are minutes apart, and this VM's speed changes by 1.5-2x
within a minute.  ``--n`` picks the chain sizes, ``--skip-delta`` drops the delta.

Prints medians, ratios and the fitted exponents (N = 8 ... 64) and writes
results/bench/scaling.png (time vs N, log-log).  ``--opt-levels`` instead measures the
gcc optimisation level of the large generated units (compile and run time at -Og/-O1/-O2/-O3, N=16).

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/bench_scaling.py [--max-n 64] [--opt-levels]``.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from sioc.robots import spatial_chain

import sys
sys.path.insert(0, str(Path(__file__).parent))
from _replay import median_us, replay_ioc, replay_modes  # noqa: E402

os.environ.setdefault("SIOC_DIAGNOSTICS", "1")   # the diagnostics build of the model libraries (bench_phase, ioc_profile, ...)

ETA = 0.002


# ------------------------------------------------------------------ models


def _bar(name, P, Q, mass=1.0):
    from sioc.model import RigidBody
    from sioc.model import quaternion as quat
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    d = (Q - P) / np.linalg.norm(Q - P)
    axis = np.cross([0.0, 0.0, 1.0], d)
    e = quat.from_axis_angle(axis / np.linalg.norm(axis), np.pi / 2)
    return RigidBody.cylinder(name, mass, np.linalg.norm(Q - P), 0.02, (P + Q) / 2, e)


def ladder(k: int, h: float = 0.4, w: float = 0.5, slant: float = 0.3):
    """Planar ladder of k four-bar loops (slanted parallelograms) standing on the ground:
    rails L_i -> L_{i+1}, R_i -> R_{i+1}, rungs L_i -> R_i (i >= 1), revolutes about Z,
    gravity -Y, one motor per loop; output: the top rung's left end (x, y).  k dof."""
    from sioc.model import JointTorque, Model, PointOutput
    d = np.array([np.sin(slant), np.cos(slant), 0.0]) * h
    L = [i * d for i in range(k + 1)]
    R = [i * d + np.array([w, 0, 0]) for i in range(k + 1)]
    m = Model(f"ladder{k}", gravity=(0, -9.81, 0))
    for i in range(k):
        m.add_body(_bar(f"rl{i}", L[i], L[i + 1]))
        m.add_body(_bar(f"rr{i}", R[i], R[i + 1]))
        m.add_body(_bar(f"g{i + 1}", L[i + 1], R[i + 1]))
    z = (0, 0, 1)
    m.revolute("jl0", None, "rl0", point=L[0], axis=z)
    m.revolute("jr0", None, "rr0", point=R[0], axis=z)
    for i in range(1, k + 1):
        m.revolute(f"jlg{i}", f"rl{i - 1}", f"g{i}", point=L[i], axis=z)
        m.revolute(f"jrg{i}", f"rr{i - 1}", f"g{i}", point=R[i], axis=z)
        if i < k:
            m.revolute(f"jll{i}", f"rl{i - 1}", f"rl{i}", point=L[i], axis=z)
            m.revolute(f"jrr{i}", f"rr{i - 1}", f"rr{i}", point=R[i], axis=z)
        m.add_actuator(JointTorque(f"M{i}", joint=f"jlg{i}" if i > 1 else "jl0"))
    m.add_output(PointOutput("top", f"g{k}", (0, 0, w / 2), components=(0, 1)))
    return m


def _robots_dir():
    from sioc.model.urdf import example_robot_file
    return example_robot_file()


def urdf_robot(which: str):
    import sioc
    from sioc.model import PointOutput
    path = _robots_dir() / {"ur5": "ur_description/urdf/ur5_robot.urdf",
                            "panda": "panda_description/urdf/panda.urdf"}[which]
    kw = {"locked_joints": ["panda_finger_joint1", "panda_finger_joint2"]} if which == "panda" else {}
    m = sioc.load_urdf(str(path), **kw)
    last = list(m.bodies)[-1]
    m.add_output(PointOutput("tool", getattr(last, "name", last), (0, 0, 0), components=(0, 1, 2)))
    return m, path


# ------------------------------------------------------------------ measurements
def _median_us(fn, reps: int, rounds: int = 5) -> float:
    best = []
    for _ in range(rounds):
        t0 = time.perf_counter_ns()
        for _ in range(reps):
            fn()
        best.append((time.perf_counter_ns() - t0) / reps / 1e3)
    return float(np.median(best))


def phase_medians(profiles) -> dict:
    """Median over the profiled IOC steps of each phase's time per iteration (us); a median,
    since on a loaded machine a preemption inflates single calls by milliseconds."""
    keys = [k for k in profiles[0] if k != "iterations"]
    return {k: float(np.median([p[k] / max(1, p["iterations"]) for p in profiles])) / 1e3 for k in keys}


def time_steps(st, res, s0):
    """The C symplectic step on the states of a recorded loop, 3 calls per state (ns each),
    and the dense-LU fallbacks counted."""
    m = st.model.sizes.m
    step_t, sfb = [], 0
    lam = s0.lam.copy()
    for k in range(len(res.t) - 1):
        st._qk[:] = res.q[k]; st._pk[:] = res.p[k]; st._lk[:] = lam
        st._u[:m] = res.u[k + 1] if len(res.u) > k + 1 else 0.0
        args = list(st._hot.args); args[4] = res.t[k]
        for _ in range(3):
            a = time.perf_counter_ns(); st._hot.func(*args); step_t.append(time.perf_counter_ns() - a)
        sfb += int(st._info[4])
        lam = st._l1.copy()
    return step_t, sfb


def interleaved(rows, rounds: int) -> None:
    """The IOC step (defaults) and the symplectic step of every chain again, every model's
    pass (its recorded loop's states in order) once per round for ``rounds`` rounds (the rows
    above are measured one model after the other, minutes apart, and this VM's speed changes
    by 1.5-2x within a minute), and the exponents of these side-by-side medians.  Whole passes,
    not state by state (``_replay.replay_ioc_interleaved``): between two calls of one model
    the other models' calls would evict its code and data, and the small models' cost would
    be that of cold calls (N = 2: 57 against 20 us), biasing the exponent low."""
    rr = [r for r in rows if r["family"] == "chain" and "_keep" in r]
    if rounds <= 0 or len(rr) < 2:
        return
    ioc, step = {r["N"]: [] for r in rr}, {r["N"]: [] for r in rr}
    for _ in range(rounds):
        for r in rr:
            k = r["_keep"]
            ioc[r["N"]] += replay_ioc(k["ctrl"], k["res"], k["s0"])["times"]
            step[r["N"]] += time_steps(k["stepper"], k["steps_res"], k["s0"])[0]
    N = [r["N"] for r in rr]
    ti = [median_us(ioc[n]) for n in N]
    ts = [median_us(step[n]) for n in N]
    for r, a, b in zip(rr, ti, ts):          # plotted beside the sequential rows
        r["ioc_il_us"], r["step_il_us"] = a, b
    print(f"\ninterleaved ({rounds} rounds, every chain once per round): " + ", ".join(
        f"N = {n}: IOC {a:.1f} us, step {b:.1f} us" for n, a, b in zip(N, ti, ts)))
    print(f"chain, interleaved: fitted exponent (N >= 8): step {fit_exponent(N, ts):.2f}, "
          f"IOC {fit_exponent(N, ti):.2f}", flush=True)


def measure_sioc(mdl, t_final=0.2):
    """Compile time, code size, fill, C symplectic step and C IOC step (medians, us)."""
    from sioc.compiled import compile_model, consistent_initial_state
    from sioc.controllers.ioc import IOCOptions, SymplecticIOC
    from sioc.experiments.closed_loop import run_closed_loop
    from sioc.integrators import StepOptions
    from sioc.integrators.symplectic import SymplecticStepper
    from sioc.plants import InternalPlant
    import resource

    def cpu():
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime
    t0, c0 = time.perf_counter(), cpu()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cm = compile_model(mdl)
    t1 = time.perf_counter()
    lib = cm.library("midpoint")
    t2 = time.perf_counter()
    out = {"n": cm.sizes.n, "s": cm.sizes.s, "m": cm.sizes.m, "nx": cm.sizes.n + cm.sizes.s,
           "compile_s": t2 - t0, "compile_cpu_s": cpu() - c0, "casadi_s": t1 - t0, "gen_kb": lib.lib.sioc_generated_bytes / 1024,
           "jnz": lib.jnz, "lu_nnz": lib.lnz + lib.unz, "flops": lib.lib.sioc_symbolic.flops}
    s0 = consistent_initial_state(cm)
    y0 = np.asarray(cm.output(s0.q), dtype=float).ravel()
    r = len(y0)
    amp = 0.03

    def ref(t):
        return y0 + amp * np.array([np.sin(3 * t), 1 - np.cos(3 * t), 0.5 * np.sin(2 * t)])[:r]

    eps = plant_eps(out["nx"])
    out["plant_eps"] = eps
    # the IOC step as sioc runs it: the defaults (end-point velocity term, soft start,
    # extrapolated initial guess) and, side by side, the paper's method; each recorded state
    # of the closed loop replayed in order through the controller's Python side, only the C
    # call timed (one pass per sensitivity mode, 3 rounds interleaved: benchmarks/_replay.py);
    # "auto" is the mode in use, "reference" xi2 = J^-1 B by m solves, "transposed" the blocked
    # transposed solves
    w = dict(eta=ETA, Q_hat=1e8, R_hat=1.0, u_min=-50.0, u_max=50.0)
    # and the defaults without the posture task (r = the tip's 3 rows instead of 3 + m: zeta2
    # by 3 transposed solves, H of rank 3 + R), to separate the O(r m) sensitivity from the rest
    for label, opts in (("paper", IOCOptions.paper(**w)), ("defaults", IOCOptions(**w)),
                        ("no_posture", IOCOptions(posture=False, **w))):
        ctrl = SymplecticIOC(cm, ref, opts)
        plant = InternalPlant(cm, StepOptions(eta=ETA, eps=eps))
        res = run_closed_loop(ctrl, plant, t_final, check_eta=False)
        rep = replay_modes(ctrl, res, s0, rounds=3)
        if label == "defaults":
            keep = dict(ctrl=ctrl, res=res)
            out["ioc_phase_us"] = phase_medians(replay_ioc(ctrl, res, s0, profile=True)["phases"])
            out["ioc_ref_us"] = median_us(rep["reference"])
            out["ioc_transposed_us"] = median_us(rep["transposed"])
            out["lcp_pivots_max"], out["lcp_steps"] = int(max(rep["pivots"])), sum(v > 0 for v in rep["pivots"])
            out.update(ioc_us=median_us(rep["auto"]), ioc_its=float(np.median(rep["iterations"])),
                       status=res.status, py_ioc_us=float(np.nanmedian(res.cpu_s)) * 1e6)
            fb = rep["fallbacks"]
        elif label == "paper":
            out.update(ioc_paper_us=median_us(rep["auto"]),
                       ioc_paper_its=float(np.median(rep["iterations"])), status_paper=res.status)
        else:
            out.update(ioc_noposture_us=median_us(rep["auto"]),
                       ioc_noposture_its=float(np.median(rep["iterations"])))
    st = SymplecticStepper(cm, StepOptions(eta=ETA, eps=eps))
    step_t, sfb = time_steps(st, res, s0)
    out.update(step_us=float(np.median(step_t)) / 1e3, fallbacks=fb + sfb)
    out["_keep"] = dict(keep, stepper=st, steps_res=res, s0=s0, m=cm.sizes.m)
    # in-C split of one iteration (no ctypes): model evaluation, sparse solve, dense solve
    ws = lib.workspace()
    q, p = res.q[len(res.t) // 2], res.p[len(res.t) // 2]
    x = np.concatenate([q, ctrl._l1])
    reps = max(20, int(2e5 // max(out["nx"], 1) ** 1.5))
    out["eval_us"] = lib.bench_phase(ws, 0, reps, q, p, x, 0.0, ETA) / 1e3
    out["sparse_us"] = lib.bench_phase(ws, 1, reps, q, p, x, 0.0, ETA) / 1e3
    out["dense_us"] = lib.bench_phase(ws, 2, max(3, reps // 50), q, p, x, 0.0, ETA) / 1e3
    # SciPy SuperLU on the same J (factor + solve, Python call included)
    import scipy.sparse.linalg as spla
    F, J = lib.eval_newton_sparse(ws, q, p, x, 0.0, ETA)
    out["splu_us"] = _median_us(lambda: spla.splu(J).solve(F), 20, 3)
    return cm, out


def measure_mujoco(cm, reps=500):
    """mj_step (RK4, timestep eta) on the exported MJCF, nstep steps per call (us/step)."""
    import mujoco
    from sioc.plants.mjcf_writer import build_mujoco
    mj_model, _, _ = build_mujoco(cm, timestep=ETA, integrator="RK4")
    data = mujoco.MjData(mj_model)

    def run():
        mujoco.mj_resetData(mj_model, data)       # unforced motion from qpos0, 1 s of it
        mujoco.mj_step(mj_model, data, nstep=reps)
    return _median_us(run, 1, 5) / reps, mj_model.nv


def _pin_rk4(model, data, q, v, tau, dt):
    import pinocchio as pin
    a1 = pin.aba(model, data, q, v, tau)
    q2 = pin.integrate(model, q, 0.5 * dt * v); v2 = v + 0.5 * dt * a1
    a2 = pin.aba(model, data, q2, v2, tau)
    q3 = pin.integrate(model, q, 0.5 * dt * v2); v3 = v + 0.5 * dt * a2
    a3 = pin.aba(model, data, q3, v3, tau)
    q4 = pin.integrate(model, q, dt * v3); v4 = v + dt * a3
    a4 = pin.aba(model, data, q4, v4, tau)
    qn = pin.integrate(model, q, dt / 6 * (v + 2 * v2 + 2 * v3 + v4))
    return qn, v + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


def measure_pinocchio(model):
    """(ABA + RK4 step from Python, us; one pin.aba call, us)."""
    import pinocchio as pin
    data = model.createData()
    q = pin.neutral(model); v = np.zeros(model.nv); tau = np.zeros(model.nv)
    step = _median_us(lambda: _pin_rk4(model, data, q, v, tau, ETA), 300)
    aba = _median_us(lambda: pin.aba(model, data, q, v, tau), 2000)
    return step, aba


def pin_call_overhead():
    """pin.aba on a 1-dof pendulum: the Python -> C++ call floor (us)."""
    import pinocchio as pin
    m = pin.Model()
    j = m.addJoint(0, pin.JointModelRX(), pin.SE3.Identity(), "j")
    m.appendBodyToJoint(j, pin.Inertia.FromCylinder(1.0, 0.02, 0.3), pin.SE3.Identity())
    d = m.createData()
    q = np.zeros(1); v = np.zeros(1)
    return _median_us(lambda: pin.aba(m, d, q, v, v), 5000)


def pin_model_for(name, mj_xml=None, urdf=None):
    import pinocchio as pin
    if urdf is not None:
        return pin.buildModelFromUrdf(str(urdf))
    with tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False) as f:
        f.write(mj_xml)
    try:
        return pin.buildModelFromMJCF(f.name)
    finally:
        os.unlink(f.name)


# ------------------------------------------------------------------ driver
def fit_exponent(ns, ts):
    ns, ts = np.asarray(ns, float), np.asarray(ts, float)
    ok = (ns >= 8) & np.isfinite(ts)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(ns[ok]), np.log(ts[ok]), 1)[0])


def run_models(max_n: int, ladder_max: int, skip_urdf: bool, chain_n=None, skip_delta=False):
    from sioc.plants import to_mjcf
    rows = []
    overhead = pin_call_overhead()
    chain_n = [k for k in (2, 4, 8, 16, 32, 64) if k <= max_n] if chain_n is None else chain_n
    jobs = [("chain", k, lambda k=k: spatial_chain(k)) for k in chain_n]
    jobs += [("ladder", k, lambda k=k: ladder(k)) for k in (1, 2, 4, 8, 16) if k <= ladder_max]
    from sioc.robots import delta_robot
    if not skip_delta:
        jobs += [("delta", 3, lambda: delta_robot(variant="translational"))]
    if not skip_urdf:
        jobs += [("ur5", 6, lambda: urdf_robot("ur5")), ("panda", 7, lambda: urdf_robot("panda"))]
    for fam, k, make in jobs:
        urdf = None
        mdl = make()
        if isinstance(mdl, tuple):
            mdl, urdf = mdl
        row = {"model": f"{fam}{k}" if fam in ("chain", "ladder") else fam, "family": fam, "N": k}
        try:
            cm, out = measure_sioc(mdl)
            row.update(out)
        except Exception as exc:              # noqa: BLE001 - report and go on
            row["error"] = f"sioc: {type(exc).__name__}: {exc}"[:200]
            rows.append(row); _print_row(row); continue
        try:
            row["mj_us"], row["mj_nv"] = measure_mujoco(cm)
        except Exception as exc:              # noqa: BLE001
            row["mj_err"] = f"{type(exc).__name__}: {exc}"[:120]
        if fam in ("chain", "ur5", "panda"):
            try:
                pm = pin_model_for(row["model"], to_mjcf(cm, timestep=ETA) if urdf is None else None, urdf)
                row["pin_us"], row["pin_aba_us"] = measure_pinocchio(pm)
            except Exception as exc:          # noqa: BLE001
                row["pin_err"] = f"{type(exc).__name__}: {exc}"[:120]
        rows.append(row)
        _print_row(row)
    return rows, overhead


def _f(v, fmt="8.1f"):
    return format(v, fmt) if isinstance(v, (int, float)) and np.isfinite(v) else " " * 5 + "n/a"


def _print_row(r):
    if "error" in r:
        print(f"{r['model']:>9}: {r['error']}", flush=True)
        return
    ph = "  ".join(f"{k} {v:.1f}" for k, v in r["ioc_phase_us"].items())
    print(f"{r['model']:>9} n={r['n']} s={r['s']} m={r['m']}: IOC step (defaults) {r['ioc_us']:.1f} us "
          f"({r['ioc_its']:.0f} it; paper's method {r['ioc_paper_us']:.1f} us, {r['ioc_paper_its']:.0f} it; "
          f"defaults without posture rows {r['ioc_noposture_us']:.1f} us, {r['ioc_noposture_its']:.0f} it), "
          f"sensitivity modes: reference (xi2 by m solves) {r['ioc_ref_us']:.1f} us, transposed "
          f"{r['ioc_transposed_us']:.1f} us; "
          f"LCP solved on {r['lcp_steps']} steps, max {r['lcp_pivots_max']} pivots per step; "
          f"per iteration (us): {ph}", flush=True)
    ratio = r["ioc_us"] / r["mj_us"] if "mj_us" in r else float("nan")
    print(f"{r['model']:>9} nx={r['nx']:4d} compile {r['compile_s']:6.1f} s (cpu {r['compile_cpu_s']:6.1f} s)  "
          f"code {r['gen_kb']:7.0f} kB  "
          f"J nnz {r['jnz']:5d} LU nnz {r['lu_nnz']:6d} | step {_f(r['step_us'])} us  IOC {_f(r['ioc_us'])} us "
          f"({r['ioc_its']:.0f} it, fb {r['fallbacks']}) | eval {_f(r['eval_us'], '6.1f')} sparse "
          f"{_f(r['sparse_us'], '6.1f')} dense {_f(r['dense_us'], '8.1f')} splu {_f(r['splu_us'], '7.1f')} us | "
          f"MuJoCo RK4 {_f(r.get('mj_us', np.nan), '7.1f')} us  Pin ABA+RK4 {_f(r.get('pin_us', np.nan), '7.1f')} us"
          f" | IOC/MuJoCo {_f(ratio, '5.2f')}  [{r['status']}]", flush=True)


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for fam, mk in (("chain", "o"), ("ladder", "s")):
        rr = [r for r in rows if r["family"] == fam and "error" not in r]
        if not rr:
            continue
        N = [r["N"] for r in rr]
        ax = axes[0]
        for key, lab in (("step_us", "symplectic step (C)"), ("ioc_us", "IOC step (C)"),
                         ("mj_us", "MuJoCo mj_step RK4"), ("pin_us", "Pinocchio ABA+RK4 (Python)"),
                         ("step_il_us", "symplectic step (C), interleaved"),
                         ("ioc_il_us", "IOC step (C), interleaved")):
            v = [r.get(key, np.nan) for r in rr]
            if np.any(np.isfinite(v)):
                color = {"step": "C0", "ioc": "C1", "mj": "C2", "pin": "C3"}[key.split("_")[0]]
                ax.loglog(N, v, marker=mk, color=color, label=f"{fam}: {lab}",
                          ls=":" if key.endswith("_il_us") else "-" if fam == "chain" else "--")
        axes[1].loglog(N, [r["compile_s"] for r in rr], marker=mk, label=f"{fam}: compile time")
    from matplotlib.ticker import FixedLocator, NullLocator, ScalarFormatter
    ticks = sorted({r["N"] for r in rows if r["family"] in ("chain", "ladder") and "error" not in r})
    for ax in axes:                            # N as plain numbers at the measured sizes
        ax.xaxis.set_major_locator(FixedLocator(ticks))
        ax.xaxis.set_minor_locator(NullLocator())
        ax.xaxis.set_major_formatter(ScalarFormatter())
    axes[0].set_xlabel("N (links / loops)"); axes[0].set_ylabel("time per step (µs)")
    axes[0].legend(fontsize=6); axes[0].grid(True, which="both", alpha=0.3)
    axes[1].set_xlabel("N (links / loops)"); axes[1].set_ylabel("compile time (s)")
    axes[1].legend(fontsize=7); axes[1].grid(True, which="both", alpha=0.3)
    fig.suptitle(f"sioc scaling (issue 11): time per step and compile time vs N, eta = {ETA * 1e3:.0f} ms, "
                 f"{os.uname().nodename} (load {os.getloadavg()[0]:.1f})", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def opt_levels(k=16):
    from sioc.compiled import compile_model
    from sioc.compiled import functions as fn
    keep = fn.GEN_OPT_LEVEL
    try:
        import resource
        for lvl in ("Og", "O1", "O2", "O3"):
            fn.GEN_OPT_LEVEL = lvl
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cm = compile_model(spatial_chain(k))
            c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter(); lib = cm.library("midpoint"); tc = time.perf_counter() - t0
            c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            gcc = c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime
            from sioc.compiled import consistent_initial_state
            s0 = consistent_initial_state(cm)
            ws = lib.workspace(); x = np.concatenate([s0.q, s0.lam])
            ev = min(lib.bench_phase(ws, 0, 2000, s0.q, s0.p, x, 0.0, ETA) for _ in range(5)) / 1e3
            print(f"chain{k}: generated code at -{lvl}: compile {tc:6.1f} s (gcc CPU {gcc:6.1f} s), model evaluation F, J "
                  f"{ev:7.2f} us (min of 5)", flush=True)
    finally:
        fn.GEN_OPT_LEVEL = keep


def plant_eps(nx: int) -> float:
    """The plant's Newton tolerance in the benchmarks: 1e-10, but 1e-9 beyond 200 unknowns,
    where the relative change of the iterate stalls at 1.1-1.5e-10 from rounding in some
    steps (64-link chain: |F| = 2.5e-13; the 32-link chain's defaults loop at its 24th step:
    |F| = 2.2e-13, change 1.15e-10; the 16-link chain in a scratch loop)."""
    return 1e-10 if nx <= 200 else 1e-9


def yardstick() -> str:
    """The VM's speed at this moment: median time of scipy's lu_factor of a 26 x 26 matrix (the
    size of the serial arm's J; ``bench_step.py`` prints the same on the arm's J), 7.5 us on a
    fast day of this 2-core VM and 2-6x that in its slow states."""
    import timeit
    import scipy.linalg as sla
    A = np.random.default_rng(0).standard_normal((26, 26)) + 26.0 * np.eye(26)
    t = np.median(timeit.repeat(lambda: sla.lu_factor(A, check_finite=False), number=500, repeat=9)) / 500
    # and a cache-bound one: the 64-link chain's loop works on ~2 MB of code and tables, and
    # its phases slow down 2x at moments when the small LU above does not (the shared L3)
    rng = np.random.default_rng(1)
    v = rng.standard_normal(1 << 18)                     # 2 MB
    idx = rng.integers(0, len(v), 1 << 16)
    tg = np.median(timeit.repeat(lambda: v[idx].sum(), number=50, repeat=9)) / 50
    return (f"yardstick: scipy lu_factor 26x26 {t * 1e6:.1f} us, gather of 65536 random "
            f"doubles from 2 MB {tg * 1e6:.1f} us")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-n", type=int, default=64)
    ap.add_argument("--n", type=int, nargs="+", help="the chain's N (default: 2, 4, ... up to --max-n)")
    ap.add_argument("--skip-delta", action="store_true")
    ap.add_argument("--interleave-rounds", type=int, default=3,
                    help="rounds of the chains' IOC and step timed again side by side (0: off)")
    ap.add_argument("--ladder-max", type=int, default=16)
    ap.add_argument("--skip-urdf", action="store_true")
    ap.add_argument("--opt-levels", action="store_true")
    ap.add_argument("--keep-cache", action="store_true", help="reuse the library cache (no compile)")
    ap.add_argument("--plot-from", help="only re-plot (and fit) the rows printed in this log file")
    args = ap.parse_args()
    if args.plot_from:
        rows = parse_log(args.plot_from)
        _fits(rows)
        out = Path(__file__).resolve().parents[1] / "results" / "bench" / "scaling.png"
        plot(rows, out)
        print(f"plot: {out}")
        return
    if not args.keep_cache:
        os.environ["SIOC_CACHE_DIR"] = tempfile.mkdtemp(prefix="sioc_bench_scaling_")
    print(f"uptime: {os.popen('uptime').read().strip()}; {yardstick()}", flush=True)
    if args.opt_levels:
        opt_levels()
        return
    rows, overhead = run_models(args.max_n, args.ladder_max, args.skip_urdf, args.n, args.skip_delta)
    print(f"\nPinocchio: pin.aba on a 1-dof model from Python = {overhead:.2f} us per call "
          f"(the RK4 step makes 4 aba + 4 integrate calls: ~{8 * overhead:.1f} us of it is call overhead)")
    _fits(rows)
    print(yardstick(), flush=True)
    interleaved(rows, args.interleave_rounds)     # before the plot, which draws its medians too
    print(yardstick(), flush=True)
    out = Path(__file__).resolve().parents[1] / "results" / "bench" / "scaling.png"
    plot(rows, out)
    print(f"plot: {out}")
    print(f"uptime: {os.popen('uptime').read().strip()}; {yardstick()}")


def parse_log(path):
    """Rows back from the lines printed by _print_row."""
    import re
    rows = []
    num = r"([0-9.]+|n/a)"
    pat = re.compile(r"^\s*(\w+?)(\d*) nx=\s*(\d+) compile\s+([0-9.]+) s(?: \(cpu\s+[0-9.]+ s\))?\s+code\s+"
                     r"([0-9.]+) kB.*?step\s+"
                     + num + r" us\s+IOC\s+" + num + r" us.*?MuJoCo RK4\s+" + num
                     + r" us\s+Pin ABA\+RK4\s+" + num)
    for line in Path(path).read_text().splitlines():
        m = pat.match(line)
        if not m:
            continue
        f = lambda v: float("nan") if v == "n/a" else float(v)
        fam, k = m.group(1), m.group(2)
        rows.append({"model": fam + k, "family": fam, "N": int(k) if k else 0, "nx": int(m.group(3)),
                     "compile_s": float(m.group(4)), "gen_kb": float(m.group(5)),
                     "step_us": f(m.group(6)), "ioc_us": f(m.group(7)), "mj_us": f(m.group(8)),
                     "pin_us": f(m.group(9))})
    return rows


def _fits(rows):
    for fam in ("chain", "ladder"):
        rr = [r for r in rows if r["family"] == fam and "error" not in r]
        if len(rr) >= 2:
            N = [r["N"] for r in rr]
            print(f"{fam}: fitted exponent (N >= 8): step {fit_exponent(N, [r['step_us'] for r in rr]):.2f}, "
                  f"IOC {fit_exponent(N, [r['ioc_us'] for r in rr]):.2f} "
                  f"(reference {fit_exponent(N, [r.get('ioc_ref_us', np.nan) for r in rr]):.2f}; paper's "
                  f"method {fit_exponent(N, [r.get('ioc_paper_us', np.nan) for r in rr]):.2f}; without posture "
                  f"rows {fit_exponent(N, [r.get('ioc_noposture_us', np.nan) for r in rr]):.2f}), "
                  f"compile {fit_exponent(N, [r['compile_s'] for r in rr]):.2f}, "
                  f"code size {fit_exponent(N, [r['gen_kb'] for r in rr]):.2f}, "
                  f"MuJoCo {fit_exponent(N, [r.get('mj_us', np.nan) for r in rr]):.2f}")


if __name__ == "__main__":
    main()
