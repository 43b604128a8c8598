"""MuJoCo co-simulation plant: the paper's virtual experiment (Fig 5) with MuJoCo for V-rep.

At every sampling instant t_k the plant reports the MuJoCo state mapped to sioc
coordinates (optionally with measurement noise); the controller returns u_{k+1};
MuJoCo advances over [t_k, t_k + eta] in ``substeps`` steps of its own integrator
(RK4 by default, or implicitfast / implicit / Euler) with u held constant
(zero-order hold; MuJoCo clamps ctrl to the actuator's ctrlrange).

Robustness knobs (all affect the plant only; the controller keeps its model):

* ``mass_scale``: every body's mass and inertia times this factor (e.g. 0.9, 1.1).
* ``noise_std`` (m): Gaussian noise on the measured centroid positions; the
  orientation gets a random rotation of standard deviation noise_std / noise_length
  rad per axis (body frame), linear velocities noise_std / noise_time m/s, angular
  velocities noise_std / (noise_length noise_time) rad/s (defaults: noise_length
  1 m, noise_time 0.1 s, i.e. the noise of a velocity estimate filtered over 0.1 s).
  Seeded by ``seed``; the noise sequence restarts at every reset.
* ``actuator_scale`` with ``u_bound``: the actuator saturates at
  actuator_scale * u_bound (ctrlrange), e.g. 80 % of the controller's bound.
* ``friction`` (N m): dry friction (MuJoCo frictionloss) on every joint dof of the
  mechanism; ``damping`` (N m s/rad): viscous damping on the same dofs.
* ``disturbance``: sigma(t) (d,) of the model's disturbance inputs, applied on
  the joints through qfrc_applied (other kinds through xfrc_applied) at the
  midpoint of every MuJoCo step.

The true state is recorded at every sampling instant (:attr:`MujocoPlant.true_q`,
:meth:`MujocoPlant.history`), so tracking errors can be measured on the true and
not only on the measured output.  A MuJoCo state that leaves the model (non-finite
qpos/qvel/qacc, or max |Phi(q)| of the sioc constraints above ``max_violation``:
a broken loop) raises :class:`PlantDivergenceError`, a
:class:`~sioc.errors.ConvergenceError`, which :func:`~sioc.experiments.closed_loop.run_closed_loop`
turns into a failed partial result.
"""
from __future__ import annotations

import time

import numpy as np

from ..compiled.functions import CompiledModel
from ..compiled.initial_state import InitialState, consistent_initial_state
from ..interfaces import PlantState, StepStats, disturbance_value
from ..errors import ConvergenceError, OptionsError, ShapeError
from ..model import quaternion as quat
from .mjcf_writer import INTEGRATORS, build_mujoco

__all__ = ["MujocoPlant", "PlantDivergenceError"]


class PlantDivergenceError(ConvergenceError):
    """The co-simulated plant left the model: non-finite state or a broken kinematic loop."""


def _rotvec_quat(v: np.ndarray) -> np.ndarray:
    """Euler parameters (B, 4) of rotation vectors v (B, 3)."""
    th = np.linalg.norm(v, axis=1)
    s = np.where(th > 1e-300, np.sin(th / 2) / np.where(th > 0, th, 1.0), 0.5)
    return np.concatenate([np.cos(th / 2)[:, None], v * s[:, None]], axis=1)


class MujocoPlant:
    """A sioc model co-simulated in MuJoCo (plant interface of :mod:`sioc.controllers.base`).

    Parameters
    ----------
    cm : CompiledModel
        The (nominal) model; the MJCF is generated from it (:func:`sioc.plants.mjcf_writer.to_mjcf`).
    eta : float
        Sampling period (s).
    substeps : int
        MuJoCo steps per sampling period (MuJoCo timestep = eta / substeps).
    integrator : {"RK4", "implicitfast", "implicit", "Euler"}
        MuJoCo integrator.
    disturbance : callable, optional
        True disturbance sigma(t) (d,) (N m).
    mass_scale : float
        Plant masses and inertias relative to the model's.
    friction, damping : float
        Dry friction (N m or N) and viscous damping (N m s/rad) of the plant's joints.
    noise_std, noise_length, noise_time : float
        Measurement noise (see the module docstring).
    actuator_scale : float
        The plant's actuators saturate at actuator_scale * u_bound.
    u_bound : float or array (m,)
        Nominal actuator bound (N m); inf: no saturation in the plant.
    seed : int
        Seed of the measurement noise.
    initial_state : InitialState, optional
        Default: the model's q0 at rest, projected.
    max_violation : float
        Largest admissible max |Phi(q)| (m) of the true state; above: broken loop.
    solref_timeconst : float, optional
        Time constant of MuJoCo's equality constraints (default 2 * MuJoCo timestep).
    """

    name = "mujoco"

    def __init__(self, cm: CompiledModel, *, eta: float = 0.002, substeps: int = 10,
                 integrator: str = "RK4", disturbance=None, mass_scale: float = 1.0,
                 friction: float = 0.0, damping: float = 0.0, noise_std: float = 0.0,
                 noise_length: float = 1.0, noise_time: float = 0.1, actuator_scale: float = 1.0,
                 u_bound=np.inf, seed: int = 0, initial_state: InitialState | None = None,
                 max_violation: float = 1e-3, solref_timeconst: float | None = None):
        import mujoco
        if not isinstance(cm, CompiledModel):
            raise OptionsError("MujocoPlant needs a CompiledModel")
        if not (np.isfinite(eta) and eta > 0):
            raise OptionsError(f"eta must be a positive sampling period in seconds, got {eta!r}")
        if int(substeps) != substeps or substeps < 1:
            raise OptionsError(f"substeps must be a positive integer, got {substeps!r}")
        if integrator not in INTEGRATORS:
            raise OptionsError(f"unknown MuJoCo integrator {integrator!r}; valid: {INTEGRATORS}")
        for nm, val in (("friction", friction), ("damping", damping), ("noise_std", noise_std)):
            if not (np.isfinite(val) and val >= 0):
                raise OptionsError(f"{nm} must be finite and >= 0, got {val!r}")
        if not (np.isfinite(mass_scale) and mass_scale > 0):
            raise OptionsError(f"mass_scale must be positive, got {mass_scale!r}")
        if not (np.isfinite(actuator_scale) and actuator_scale > 0):
            raise OptionsError(f"actuator_scale must be positive, got {actuator_scale!r}")
        if noise_length <= 0 or noise_time <= 0:
            raise OptionsError("noise_length and noise_time must be positive")
        self._mj = mujoco
        self.model = cm
        sz = cm.sizes
        self.eta = float(eta)
        self.substeps = int(substeps)
        self.h = self.eta / self.substeps
        self.integrator = integrator
        self.disturbance = disturbance
        self.noise_std, self.noise_length, self.noise_time = float(noise_std), float(noise_length), float(noise_time)
        self.seed = int(seed)
        self.max_violation = float(max_violation)
        self.initial = initial_state if initial_state is not None else consistent_initial_state(cm)
        bound = np.broadcast_to(np.asarray(u_bound, float), (sz.m,)) * actuator_scale
        ctrl = None if np.all(np.isinf(bound)) else (-bound, bound)
        self.ctrl_bound = bound.copy()
        self.options = dict(eta=self.eta, substeps=self.substeps, integrator=integrator,
                            mass_scale=float(mass_scale), friction=float(friction), damping=float(damping),
                            noise_std=self.noise_std, noise_length=self.noise_length,
                            noise_time=self.noise_time, actuator_scale=float(actuator_scale),
                            u_bound=np.broadcast_to(np.asarray(u_bound, float), (sz.m,)).tolist(),
                            seed=self.seed, max_violation=self.max_violation)
        self.mj_model, self.map, self.xml = build_mujoco(
            cm, q=self.initial.q, timestep=self.h, integrator=integrator, mass_scale=mass_scale,
            ctrl_range=ctrl, friction=friction, damping=damping, solref_timeconst=solref_timeconst)
        self.data = mujoco.MjData(self.mj_model)
        self._dist_items = list(cm.model.disturbances)
        # fast path: every disturbance is a torque on a tree joint -> qfrc_applied[dof]
        from ..model.forces import JointTorque
        fast = all(isinstance(it, JointTorque) and it.joint in self.map.dof_sign for it in self._dist_items)
        self._dist_dofs = (np.array([self.map.dof_sign[it.joint][0] for it in self._dist_items], int),
                           np.array([self.map.dof_sign[it.joint][1] for it in self._dist_items])) if fast else None
        self._rows = cm.constraint_rows()     # owners of the kept rows of cm.constraints
        self.phi_max = 0.0
        self.iterations = 0
        self.k = 0
        self.t = self.initial.t
        self.true_q: list[np.ndarray] = []
        self.true_qdot: list[np.ndarray] = []
        self.times: list[float] = []
        self.applied_u: list[np.ndarray] = []
        self.advance_s: list[float] = []
        self._q_prev = self.initial.q.copy()

    # ------------------------------------------------------------------ interface
    @property
    def stats(self) -> StepStats:
        """Counters of the last period (iterations = MuJoCo substeps)."""
        return StepStats(iterations=self.substeps if self.k else 0)

    def reset(self) -> PlantState:
        """Put MuJoCo at the initial state; return the measured state at t0."""
        mj = self._mj
        mj.mj_resetData(self.mj_model, self.data)
        st = self.initial
        self.map.set_state(self.data, st.q, st.qdot, st.t)
        self.t = st.t
        self.k = 0
        self.rng = np.random.default_rng(self.seed)
        self._q_prev = st.q.copy()
        self.true_q, self.true_qdot, self.times, self.applied_u, self.advance_s = [], [], [], [], []
        q, qd = self._read()
        return self._measure(q, qd)

    def advance(self, u) -> PlantState:
        """Hold ``u`` (m,) over one sampling period; return the measured state at t + eta."""
        c0 = time.perf_counter()
        mj = self._mj
        sz = self.model.sizes
        u = np.asarray(u, dtype=float)
        if u.shape != (sz.m,) or not np.all(np.isfinite(u)):
            raise ShapeError(f"input u must be {sz.m} finite numbers, got shape {u.shape}")
        m, d = self.mj_model, self.data
        d.ctrl[:] = u
        dist = self.disturbance if self._dist_items else None
        pf = bool(self.model.model.point_forces)
        for i in range(self.substeps):
            if dist is not None or pf:
                tm = self.t + (i + 0.5) * self.h
                d.qfrc_applied[:] = 0.0
                if dist is not None:
                    sig = disturbance_value(dist, tm, sz.d, owner="MujocoPlant", step=self.k)
                    if self._dist_dofs is not None:
                        d.qfrc_applied[self._dist_dofs[0]] = self._dist_dofs[1] * sig
                    else:
                        d.xfrc_applied[:] = 0.0
                        self.map.applied_forces(d, self._dist_items, sig)
                if pf:
                    if dist is None or self._dist_dofs is not None:
                        d.xfrc_applied[:] = 0.0
                    self.map.point_forces(d, tm)
            mj.mj_step(m, d)
        self.k += 1
        self.t = self.initial.t + self.k * self.eta
        q, qd = self._read()
        self.applied_u.append(np.clip(u, -self.ctrl_bound, self.ctrl_bound))
        meas = self._measure(q, qd)
        self.advance_s.append(time.perf_counter() - c0)
        return meas

    # ------------------------------------------------------------------ helpers
    def _fail(self, what: str):
        raise PlantDivergenceError(
            f"MuJoCo co-simulation of {self.model.model.name!r} stopped at step {self.k} "
            f"(t = {self.t:.6g} s): {what}", step=self.k, time=self.t, residual=float(self.phi_max))

    def _read(self):
        d = self.data
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)) and np.all(np.isfinite(d.qacc))):
            bad = np.flatnonzero(~np.isfinite(d.qpos)).tolist() + np.flatnonzero(~np.isfinite(d.qvel)).tolist()
            self.phi_max = float("nan")
            self._fail(f"the MuJoCo state became non-finite (qpos/qvel entries {bad[:6]}); "
                       "the plant diverged")
        warn = d.warning[self._mj.mjtWarning.mjWARN_BADQACC].number
        if warn:
            self._fail(f"MuJoCo reported {warn} bad-acceleration warning(s) (mjWARN_BADQACC)")
        self.map.refresh(d)
        q, qd = self.map.sioc_state(d, self._q_prev)
        phi = np.array(self.model.constraints(q, self.t)).ravel()
        self.phi_max = float(np.abs(phi).max()) if phi.size else 0.0
        if not np.isfinite(self.phi_max) or self.phi_max > self.max_violation:
            k = int(np.nanargmax(np.abs(phi)))
            row = self._rows[k]
            self._fail(f"kinematic loop broken: max |Phi(q)| = {self.phi_max:.3e} > {self.max_violation:g} "
                       f"at {row.owner} ({row.kind} row {row.index})")
        self._q_prev = q
        self.true_q.append(q); self.true_qdot.append(qd); self.times.append(self.t)
        return q, qd

    def _measure(self, q, qd) -> PlantState:
        if self.noise_std == 0.0:
            return PlantState(self.t, q.copy(), qd.copy(), None)
        rng = self.rng
        B = q.size // 7
        s, L, T = self.noise_std, self.noise_length, self.noise_time
        Q = q.reshape(B, 7).copy()
        V = qd.reshape(B, 7).copy()
        E = Q[:, 3:]
        # angular velocity of the true state (global), then noise in body axes
        Lm = np.stack([quat.L_matrix(e) for e in E])
        w = 2 * np.einsum("bij,bj->bi", Lm, V[:, 3:])
        Q[:, :3] += s * rng.standard_normal((B, 3))
        dq = _rotvec_quat((s / L) * rng.standard_normal((B, 3)))
        En = quat.product(E, dq)
        En /= np.linalg.norm(En, axis=1, keepdims=True)
        Q[:, 3:] = En
        V[:, :3] += (s / T) * rng.standard_normal((B, 3))
        w = w + (s / (L * T)) * rng.standard_normal((B, 3))
        Ln = np.stack([quat.L_matrix(e) for e in En])
        V[:, 3:] = 0.5 * np.einsum("bij,bi->bj", Ln, w)
        return PlantState(self.t, Q.ravel(), V.ravel(), None)

    def history(self) -> dict:
        """True states recorded at the sampling instants: t (N+1,), q, qdot (N+1, n),
        y (N+1, r) true outputs, u_applied (N, m) inputs after the plant's saturation."""
        q = np.array(self.true_q)
        y = np.array(self.model.output.map(len(q))(q.T)).T if len(q) else np.zeros((0, self.model.sizes.r))
        return {"t": np.array(self.times), "q": q, "qdot": np.array(self.true_qdot), "y": y,
                "u_applied": np.array(self.applied_u).reshape(-1, self.model.sizes.m)}
