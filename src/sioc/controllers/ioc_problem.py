"""What the symplectic IOC solves, apart from how it runs: :class:`IOCProblem` (frozen) and the
model helpers of its problem
(the output sensitivity and its rank, the posture joints, the internal model's extra output
rows) and the internal references (posture rows, zero-weight limit rows, the generated form).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..compiled.functions import CompiledModel, compile_model
from ..errors import OptionsError
from .limits import resolve_limits
from .references import Reference, make_reference

if TYPE_CHECKING:
    from collections.abc import Callable

    from .ioc_options import IOCOptions
    from .limits import ResolvedLimits

__all__ = ["IOCProblem", "output_sensitivity", "output_sensitivity_rank", "posture_joints", "with_posture_outputs",
           "with_joint_outputs"]


class _DenseCall:
    """A CasADi Function evaluated into preallocated arrays (``Function.buffer``): the inputs
    are copied into fixed vectors, each output's nonzeros scattered into a dense array (no
    DM conversion, ~5 us instead of ~300 us for the delta's 49 x 49 mass matrix).  The
    returned arrays are overwritten by the next call."""

    def __init__(self, f):
        self._buf, self._eval = f.buffer()
        self._args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        self._nz, self._idx, self.out = [], [], []
        for j in range(f.n_out()):
            sp = f.sparsity_out(j)
            nz = np.zeros(sp.nnz())
            self._buf.set_res(j, memoryview(nz))
            r, c = sp.get_triplet()
            self._nz.append(nz)
            self._idx.append((np.asarray(r, dtype=np.intp), np.asarray(c, dtype=np.intp)))
            self.out.append(np.zeros((sp.size1(), sp.size2())))

    def __call__(self, *args) -> list:
        for a, v in zip(self._args, args):
            a[:] = v
        self._eval()
        for nz, (r, c), o in zip(self._nz, self._idx, self.out):
            o[r, c] = nz
        return self.out


def output_sensitivity(cm: CompiledModel, q=None, t: float = 0.0, *, factors: bool = False):
    """S (r, m) = y_q d(qdd)/du at rest at q (default: the model's reference configuration): the
    constrained accelerations per unit input (KKT [[M, Phi_q^T], [Phi_q, 0]]) seen by the output.
    zeta2 of eq (40) is S eta^2 / 2 to first order, so rank S is the rank of the one-step problem.
    ``factors``: return (y_q (r, n), d(qdd)/du (n, m)) instead of their product."""
    from ..compiled.joint_coordinates import reference_configuration
    q = reference_configuration(cm) if q is None else np.asarray(q, float)
    M = np.array(cm.mass_matrix(q)); G = np.array(cm.constraint_jacobian(q, t)).reshape(-1, q.size)
    B = np.array(cm.input_matrix(q)).reshape(q.size, -1)
    s = G.shape[0]
    K = np.block([[M, G.T], [G, np.zeros((s, s))]])
    acc = np.linalg.lstsq(K, np.vstack([B, np.zeros((s, B.shape[1]))]), rcond=None)[0][:q.size]
    Yq = np.array(cm.output_jacobian(q)).reshape(-1, q.size)
    if factors:
        return Yq, acc
    return Yq @ acc


def output_sensitivity_rank(cm: CompiledModel, q=None, t: float = 0.0, rtol: float = 1e-9,
                            samples: int = 3, seed: int = 0) -> int:
    """Numerical rank of :func:`output_sensitivity` (singular values above rtol * the largest
    and above 1e-12 of the product of its factors' norms, the rounding level).

    With ``q`` None the generic rank: the largest over the reference configuration and
    ``samples`` seeded random configurations (q_ref + N(0, 0.05^2) projected onto Phi = 0), so
    that a singular reference configuration (a stretched arm) does not lower it
    (:func:`sioc.compiled.inverse_kinematics.generic_rank`)."""
    from ..compiled.inverse_kinematics import generic_rank

    def rank(qq):
        Yq, acc = output_sensitivity(cm, qq, t, factors=True)
        sv = np.linalg.svd(Yq @ acc, compute_uv=False)
        # a singular value below 1e-12 of |y_q| |d(qdd)/du| (its bound) is rounding: an output
        # no input moves (a point on its joint's axis) has rank 0, not the rank of the noise
        floor = 1e-12 * np.linalg.norm(Yq, 2) * np.linalg.norm(acc, 2) if Yq.size and acc.size else 0.0
        return int(np.sum((sv > rtol * sv[0]) & (sv > floor))) if sv.size and sv[0] > 0 else 0
    if q is not None:
        return rank(np.asarray(q, float))
    return generic_rank(cm, rank, min(cm.sizes.r, cm.sizes.m), ("output_sensitivity", float(rtol)), t,
                        samples=samples, seed=seed)


def posture_joints(model) -> list[str]:
    """Joints of the model's JointTorque actuators on revolute / prismatic joints, in input order."""
    from ..model.forces import JointTorque
    out = []
    for a in model.actuators:
        if isinstance(a, JointTorque) and model.joint(a.joint).kind in ("revolute", "prismatic") \
                and a.joint not in out:
            out.append(a.joint)
    return out


def with_posture_outputs(model, joints=None):
    """A new (unfrozen) Model: ``model`` with one :class:`~sioc.model.JointOutput`
    ``posture_<joint>`` (rad or m, zero at q0) appended per joint (default :func:`posture_joints`)."""
    joints = posture_joints(model) if joints is None else list(joints)
    if not joints:
        raise OptionsError(f"model {model.name!r}: the posture task needs JointTorque actuators on revolute "
                           "or prismatic joints (none found); pass posture=False")
    return with_joint_outputs(model, joints, "posture")


def with_joint_outputs(model, joints, prefix: str):
    """A new (unfrozen) Model named ``<model>_<prefix>``: ``model`` with one
    :class:`~sioc.model.JointOutput` ``<prefix>_<joint>`` (rad or m, zero at q0) appended per
    joint, in order (the posture task's rows, or the joint-limit rows of
    :mod:`sioc.controllers.limits`)."""
    from ..model import JointOutput
    from ..model.assembly import _ITEM_LISTS
    new = object.__new__(type(model))
    d = dict(model.__dict__)
    for key in _ITEM_LISTS:
        d[key] = list(d[key])
    d["_names"] = set(d["_names"])
    d["gravity"] = np.array(d["gravity"], dtype=float)
    d["_frozen"] = False
    d["name"] = f"{model.name}_{prefix}"
    new.__dict__.update(d)
    for j in joints:
        new.add_output(JointOutput(f"{prefix}_{j}", j))
    return new


class _PaddedReference(Reference):
    """``inner`` (r,) followed by ``k`` zeros: the targets of zero-weight rows (the joint-limit
    coordinates carry no cost); ``derivative`` is forwarded when the inner reference has one."""

    name = "padded"

    def __init__(self, inner: Reference, k: int):
        self.inner, self.k = inner, int(k)
        self.size = inner.size + self.k
        self._zeros = np.zeros(self.k)
        if callable(getattr(inner, "derivative", None)):
            self.derivative = lambda t, order=1, _i=inner, _z=self._zeros: np.concatenate(
                [np.asarray(_i.derivative(t, order), float).ravel(), _z])

    def _eval(self, t):
        return np.concatenate([self.inner(t), self._zeros])


class _PostureReference(Reference):
    """The internal reference of the posture task: the user's y~ (r,) followed by the posture
    joints' nominal (k,) - ``nominal(t)`` for a moving one (e.g. the path's least-change inverse
    kinematics), else the controller's held array ``holder._posture_value`` (read at each call:
    reset rewrites it).  ``derivative`` (order 1) is the parts' exact rates when the user's
    reference and a moving nominal both have one (a held nominal's rate is zero), so that the
    hot path evaluates y~ twice per step (value and rate) instead of three times for a central
    difference.  ``user`` may be replaced by its generated C form (_compile_time_functions)."""

    name = "posture"

    def __init__(self, user: Reference, nominal, holder, k: int):
        self.user, self.nominal, self._holder, self.k = user, nominal, holder, int(k)
        self.size = user.size + self.k
        self.name = f"{user.name} + posture"
        self._zeros = np.zeros(self.k)
        self._nominal_eval = (nominal._eval if isinstance(nominal, Reference)
                              and type(nominal).__call__ is Reference.__call__ else nominal)
        self.set_user(user)

    def set_user(self, user: Reference) -> None:
        """Use ``user`` (same values, e.g. its compiled form) for the first rows."""
        self.user = user
        self._user_eval = (user._eval if isinstance(user, Reference)
                           and type(user).__call__ is Reference.__call__ else user)
        du = getattr(user, "derivative", None)
        dn = getattr(self.nominal, "derivative", None) if self.nominal is not None else None
        if callable(du) and (self.nominal is None or callable(dn)):
            self.derivative = self._derivative
        else:
            self.__dict__.pop("derivative", None)

    def _derivative(self, t: float, order: int = 1) -> np.ndarray:
        if order != 1:
            raise OptionsError(f"the posture task's reference has the first derivative only, not order {order!r}")
        du = np.asarray(self.user.derivative(t), float).ravel()
        dn = self._zeros if self.nominal is None else np.asarray(self.nominal.derivative(t), float).ravel()
        return np.concatenate([du, dn])

    def _eval(self, t):
        post = self._holder._posture_value if self.nominal is None else self._nominal_eval(t)
        return np.concatenate([np.asarray(self._user_eval(t), float).ravel(), np.asarray(post, float).ravel()])


class _CompiledReference(Reference):
    """The controller's internal reference as generated C (a
    :class:`sioc.compiled.time_function.CompiledTimeFunction`): values and the exact rate."""

    def __init__(self, fn, name: str):
        self._fn, self.size, self.name = fn, fn.size, name
        self._eval = fn.value

    def derivative(self, t: float, order: int = 1) -> np.ndarray:
        if order != 1:
            raise OptionsError(f"the compiled reference has the first derivative only, not order {order!r}")
        return self._fn.derivative(t)


@dataclass(frozen=True, eq=False)
class IOCProblem:
    """The frozen problem of a :class:`~sioc.controllers.ioc.SymplecticIOC` (Pinocchio's
    ``Model`` to the controller's ``Data``): the models, the resolved weights and bounds of
    eq (37) and its extensions, and which terms are on - everything that does not change while
    the controller runs.  Built once by :meth:`build`; the controller owns the workspace (C
    buffers, entry bindings, per-run state).

    Attributes
    ----------
    options : IOCOptions
    user_model : CompiledModel
        The model given (its outputs are the tracked outputs, r_user rows).
    model : CompiledModel
        The internal model: the user's outputs, then the posture rows (k), then the joint-limit
        rows (nl, zero weight).
    reference : Reference
        y~(t) (r_user,) in the units of the outputs.
    output_rank : int
        Generic rank of the output sensitivity (:func:`output_sensitivity_rank`).
    Q, R, Qv, S, Qd, Qa : ndarray
        The user's weights resolved (Q_hat, R_hat, Qv_hat, S_hat, Qd_hat, Qa_hat).
    u_min, u_max : ndarray (m,)
        Input bounds (N m or N).
    posture_joints : tuple of str
        The posture task's joints (empty: no posture task).
    posture_fun : callable or None
        A moving posture nominal t -> (k,); None: held (``posture_nominal0`` or the start's).
    posture_nominal0 : ndarray (k,) or None
        A constant nominal given in the options.
    limits : ResolvedLimits or None
    r_task : int
        Output rows with a cost (user rows and posture rows).
    Qc, Qvc : ndarray (r, r)
        Q_hat and Qv_hat over the internal model's rows (posture weights, zero limit rows).
    W, Qf, RS : ndarray
        The core's velocity-term weight W = Qv/eta^2 + 4 Qd/eta^2 + 9 Qa, its Q = Qc + W, R + S.
    Av, Ad, Aa : ndarray (r, r)
        The maps of the effective y~_k (SymplecticIOC._velocity_target).
    endpoint_term, lookahead_term, velocity_term, rate_term, lim_vel : bool
        Which terms are on (lim_vel: limit bounds that follow the state).
    half_vmax : ndarray (nl,) or None
        (eta/2) vmax of the limited joints (rad or m; inf: no velocity limit).
    delay : int
        Known input delay d (sampling periods).
    """

    options: "IOCOptions"
    user_model: CompiledModel
    model: CompiledModel
    reference: Reference
    output_rank: int
    Q: np.ndarray
    R: np.ndarray
    Qv: np.ndarray
    S: np.ndarray
    Qd: np.ndarray
    Qa: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    posture_joints: tuple
    posture_fun: Callable[[float], np.ndarray] | None
    posture_nominal0: np.ndarray | None
    limits: ResolvedLimits | None
    r_task: int
    Qc: np.ndarray
    Qvc: np.ndarray
    W: np.ndarray
    Qf: np.ndarray
    RS: np.ndarray
    Av: np.ndarray
    Ad: np.ndarray
    Aa: np.ndarray
    endpoint_term: bool
    lookahead_term: bool
    velocity_term: bool
    rate_term: bool
    lim_vel: bool
    half_vmax: np.ndarray | None
    delay: int

    @property
    def sizes(self):
        """Sizes of the internal model (n, s, m, r, d, nf)."""
        return self.model.sizes

    @classmethod
    def build(cls, model: CompiledModel, reference, options) -> "IOCProblem":
        """The problem of ``options`` on ``model`` tracking ``reference`` (OptionsError for
        bad or contradicting settings, naming them)."""
        if not isinstance(model, CompiledModel):
            raise OptionsError("SymplecticIOC needs a CompiledModel")
        o, sz = options, model.sizes
        if sz.m == 0 or sz.r == 0:
            raise OptionsError(f"model {model.model.name!r} needs actuators and outputs for IOC "
                               f"(m={sz.m}, r={sz.r})")
        Q, R, u_min, u_max, Qv = o.resolved(sz.m, sz.r)
        w = dict(Q=Q, R=R, Qv=Qv, S=o.input_rate_weight(sz.m), Qd=o.endpoint_velocity_weight(sz.r),
                 Qa=o.lookahead_weight(sz.r), u_min=u_min, u_max=u_max)
        ref = make_reference(reference, sz.r)
        rank = output_sensitivity_rank(model)
        internal, posture, Qc, Qvc = _posture_task(model, o, rank, Q, Qv)
        limits = resolve_limits(o.joint_limits, model.model)
        r_task = internal.sizes.r
        if limits is not None:
            nl = len(limits.joints)
            internal = compile_model(with_joint_outputs(internal.model, limits.joints, "limit"), base=internal)
            Qc, Qvc = np.pad(Qc, ((0, nl), (0, nl))), np.pad(Qvc, ((0, nl), (0, nl)))
        terms = _velocity_terms(Qc, Qvc, w["Qd"], w["Qa"], model.sizes.r, o.eta)
        lim_vel = bool(limits is not None and (limits.has_velocity or limits.lookahead))
        return cls(options=o, user_model=model, model=internal, reference=ref, output_rank=rank, **w,
                   **posture, limits=limits, r_task=r_task, Qc=Qc, Qvc=Qvc, **terms,
                   RS=np.asfortranarray(R + w["S"]), rate_term=bool(np.any(w["S"] != 0)), lim_vel=lim_vel,
                   half_vmax=0.5 * o.eta * limits.vmax if lim_vel else None, delay=int(o.input_delay_steps))


def _posture_task(model, o, rank, Q, Qv):
    """(internal model, posture fields, Qc, Qvc) of the posture task (off: the model itself);
    OptionsError for posture settings that contradict the task being off or its joints."""
    sz = model.sizes
    on = o.posture is True or (o.posture == "auto" and rank < sz.m)
    if not on:
        _check_posture_settings_unused(o, model, rank)
        if rank < sz.m:
            import warnings
            warnings.warn(f"model {model.model.name!r}: the output sensitivity has rank {rank} < m = {sz.m} "
                          f"inputs and the posture task is off: {sz.m - rank} input direction(s) are seen "
                          "by no output and drift (IOCOptions(posture='auto') adds it)", RuntimeWarning,
                          stacklevel=5)
        return model, dict(posture_joints=(), posture_fun=None, posture_nominal0=None), Q, Qv
    joints = posture_joints(model.model)
    k = len(joints)
    fun = o.posture_nominal if callable(o.posture_nominal) else None
    if fun is not None:
        k_fun = np.size(fun(0.0))
        if k_fun != k:
            raise OptionsError(f"posture_nominal(t) returns {k_fun} entries; the posture joints are {joints} ({k})")
    elif o.posture_nominal is not None and np.size(o.posture_nominal) != k:
        raise OptionsError(f"posture_nominal has {np.size(o.posture_nominal)} entries; the posture joints are "
                           f"{joints} ({k})")
    internal = compile_model(with_posture_outputs(model.model, joints), base=model)
    Qc = np.zeros((sz.r + k, sz.r + k)); Qc[:sz.r, :sz.r] = Q
    Qc[sz.r:, sz.r:] = o.posture_weight * np.eye(k)
    Qvc = np.zeros_like(Qc); Qvc[:sz.r, :sz.r] = Qv
    Qvc[sz.r:, sz.r:] = o.posture_damping * np.eye(k)
    nominal0 = (np.asarray(o.posture_nominal, dtype=float).copy()
                if o.posture_nominal is not None and fun is None else None)
    return internal, dict(posture_joints=tuple(joints), posture_fun=fun, posture_nominal0=nominal0), Qc, Qvc


def _check_posture_settings_unused(o, model, rank) -> None:
    """OptionsError naming both settings when posture weights or a nominal are given but the
    posture task is off (``posture=False``, or ``"auto"`` on a model with no redundancy)."""
    import dataclasses
    defaults = {f.name: f.default for f in dataclasses.fields(type(o))}
    given = [nm for nm in ("posture_weight", "posture_damping", "posture_refresh")
             if getattr(o, nm) != defaults[nm]] + (["posture_nominal"] if o.posture_nominal is not None else [])
    if given:
        why = ("posture=False" if o.posture is False else
               f"posture='auto' and model {model.model.name!r} has no redundancy (output rank {rank} = "
               f"m = {model.sizes.m})")
        raise OptionsError(f"{', '.join(given)} given but the posture task is off ({why}): drop "
                           f"{'it' if len(given) == 1 else 'them'} or set posture=True")


def _velocity_terms(Qc, Qvc, Qd, Qa, r_user: int, eta: float) -> dict:
    """The core's single velocity term of Qv, Qd, Qa.  The end-point velocity term
    |2 (y1 - y_k)/eta - ydot_k - ydot~_1|^2_Qd is, like the difference term
    |(y1 - y_k - (y~_1 - y~_k))/eta|^2_Qv, a weighted distance of y1 from a target; their sum
    is one such term with W = Qv/eta^2 + 4 Qd/eta^2 and the combined target passed to the
    core as an effective y~_k (SymplecticIOC._velocity_target).  The look-ahead term
    |3 y1 - 2 y_k - eta ydot_k - y~_2|^2_Qa = |y1 - y_k - (y~_2 - y_k + eta ydot_k)/3|^2_{9 Qa}
    is one more such term.  The C core takes Q + W and W (set_velocity_term in core.c)."""
    Qdc = np.zeros_like(Qc)                 # posture and limit rows carry no end-point term
    Qac = np.zeros_like(Qc)                 # nor a look-ahead term
    Qdc[:r_user, :r_user] = Qd
    Qac[:r_user, :r_user] = Qa
    Qv1, Qd1, Qa1 = Qvc / eta ** 2, 4.0 * Qdc / eta ** 2, 9.0 * Qac
    W = np.asfortranarray(Qv1 + Qd1 + Qa1)
    Winv = np.linalg.pinv(W)
    lookahead = bool(np.any(Qac != 0))
    endpoint = bool(np.any(Qdc != 0)) or lookahead           # both need ydot_k
    return dict(W=W, Qf=np.asfortranarray(Qc + W), Av=Winv @ Qv1, Ad=Winv @ Qd1 * (eta / 2), Aa=Winv @ Qa1 / 3.0,
                endpoint_term=endpoint, lookahead_term=lookahead,
                velocity_term=bool(np.any(Qvc != 0)) or endpoint)
