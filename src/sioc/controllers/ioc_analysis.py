"""Analysis of the symplectic IOC's step: the closed-loop map psi of Remark 2 (eqs 52-53) and
its Jacobian, and the QP the C core solves (:class:`IOCQPDebug`, checked against BVLS and
qpOASES in the tests).  A part of :class:`~sioc.controllers.ioc.SymplecticIOC`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConvergenceError, OptionsError
from ..integrators.symplectic import STATUS_MESSAGES, StepStatus

__all__ = ["IOCAnalysis", "IOCQPDebug"]


class IOCAnalysis:
    """psi (Remark 2) and the QP of the last step (a part of SymplecticIOC)."""

    def _psi_c(self, t: float, x) -> np.ndarray:
        """psi(x) (Remark 2) as the C core computes it, with the last step's data."""
        o = self.options
        st, xo, _ = self.lib.ioc_psi(self._ws, self._qk, self._pk, np.asarray(x, float), t, o.eta,
                                     self._yref, self._sig, self._fext, self._Qf, self._Rf, self._lo,
                                     self._hi, self._Qvf, self._yref_k)
        if st != 0:
            raise ConvergenceError(f"psi evaluation failed at t = {t}: {STATUS_MESSAGES[StepStatus(st)]}")
        return xo

    def psi_jacobian(self, t: float, x=None, *, exact: bool = True, rel_step: float = 1e-6) -> np.ndarray:
        """Jacobian d psi / dx (n+s, n+s) of the closed-loop map psi (Remark 2, eqs 52-53).

        Parameters
        ----------
        t : float
            Sampling time t_k (s) of the last :meth:`step` (its q_k, p_k, reference,
            disturbance and u_prev are used).
        x : array_like (n+s,), optional
            Iterate (q, lambda); default the last converged x* = (q_{k+1}, lambda_{k+1}).
        exact : bool
            True (default): implicit function theorem through the Newton system and the QP's
            active set at x, by CasADi AD (:mod:`sioc.analysis.psi`).  False: central finite
            differences of the C core's psi with step ``rel_step * max(1, |x_i|)``.

        With ``input_delay_steps = d`` the last step's problem was solved at t + d eta (from the
        predicted state); psi is evaluated there.
        """
        sz, o = self.sizes, self.options
        t = t + self._delay * o.eta
        x0 = np.concatenate([self._q1, self._l1]) if x is None else np.asarray(x, float)
        if x0.shape != (sz.n + sz.s,):
            raise OptionsError(f"x must have shape ({sz.n + sz.s},), got {x0.shape}")
        if exact and self.limits is not None:
            raise OptionsError("the exact psi Jacobian (sioc.analysis.psi) knows the input bounds only, not the "
                               "joint-limit rows of joint_limits; use exact=False (finite differences)")
        if exact:
            from .psi import psi_jacobian_at
            out = self.lib.ioc_debug(self._ws, self._qk, self._pk, x0, t, o.eta, self._yref, self._sig,
                                     self._fext, self._Qf, self._Rf, self._lo, self._hi, self._Qvf,
                                     self._yref_k)
            if out["status"] != 0:
                raise ConvergenceError(f"psi evaluation failed at t = {t}: "
                                       f"{STATUS_MESSAGES[StepStatus(out['status'])]}")
            _, Jp, _ = psi_jacobian_at(
                self.model, o.variant, qk=self._qk, pk=self._pk, x=x0, tk=t, eta=o.eta,
                sigma=self._sig[:sz.d], fext=self._fext[:3 * sz.nf], yref=self._yref, Q=self._Qf,
                R=self._Rf, vd=out["vd"], gS=self._gS.copy(), u_qp=out["u"], u_min=self._lo,
                u_max=self._hi)
            return Jp
        N = sz.n + sz.s
        Jpsi = np.zeros((N, N))
        for i in range(N):
            h = rel_step * max(1.0, abs(x0[i]))
            xp = x0.copy(); xp[i] += h
            xm = x0.copy(); xm[i] -= h
            Jpsi[:, i] = (self._psi_c(t, xp) - self._psi_c(t, xm)) / (2 * h)
        return Jpsi

    def psi_spectral_radius(self, t: float, rel_step: float = 1e-6, *, exact: bool = True) -> float:
        """Spectral radius of d psi / dx (Remark 2, eqs 52-53) at the last converged x*:
        exact by default, by central differences with ``exact=False`` (see :meth:`psi_jacobian`)."""
        return float(np.abs(np.linalg.eigvals(self.psi_jacobian(t, exact=exact, rel_step=rel_step))).max())

    def debug_qp(self, t: float, state, x=None, u_prev=None) -> "IOCQPDebug":
        """The IOC QP of eq (37) exactly as the C core forms and solves it at one iterate.

        Parameters
        ----------
        t : float
            Sampling time t_k (s).
        state : PlantState
            Measured state at t_k (processed as by :meth:`step`: projection, momentum).
        x : array_like (n+s,), optional
            Newton iterate x^(j) = (q^(j), lambda^(j)); default x^(0) = (q_k, lambda_k).
        u_prev : array_like (m,), optional
            Previous input of the input-rate term (used only when ``S_hat`` != 0; default:
            the controller's own, none before the first step, i.e. S off).

        Returns
        -------
        IOCQPDebug
            H, g, u_unc, z, u and the data zeta2, e, vd of that iteration.  Overwrites the
            controller's measurement buffers (like :meth:`step`) but does not advance it.
            The QP is formed at ``state`` itself (no delay prediction, whatever
            ``input_delay_steps``).
        """
        sz, o = self.sizes, self.options
        self._measured(t, state)
        yref = np.array(self._target(t + o.eta), dtype=float).reshape(sz.r)
        yref_k = self._velocity_target(t, yref, np.array(self._target(t), dtype=float).reshape(sz.r))
        sig = np.zeros(max(1, sz.d))
        if sz.d and o.disturbance_known and self.disturbance is not None:
            sig[:sz.d] = self._dist_fun(t + o.eta / 2)
        fext = np.zeros(max(1, 3 * sz.nf))
        if sz.nf:
            fext[:3 * sz.nf] = self.model.point_force_values(t + o.eta / 2)
        if x is None:
            x = np.concatenate([self._qk, self._lk])
        x = np.asarray(x, dtype=float)
        if x.shape != (sz.n + sz.s,):
            raise OptionsError(f"x must have shape ({sz.n + sz.s},), got {x.shape}")
        saved = (self._gS.copy(), self._Rf.copy())
        if self._rate_term:
            up = self._u_prev if u_prev is None else np.asarray(u_prev, float).reshape(sz.m)
            if up is None:
                self._gS[:] = 0.0; np.copyto(self._Rf, self.R)
            else:
                np.dot(self.S, up, out=self._gS); np.copyto(self._Rf, self._RSf)
            self._set_rate()
        try:
            out = self.lib.ioc_debug(self._ws, self._qk, self._pk, x, t, o.eta, yref, sig, fext,
                                     self._Qf, self._Rf, self._lo, self._hi, self._Qvf, yref_k)
            R_used, gS_used = np.array(self._Rf), self._gS.copy()
        finally:
            if self._rate_term:
                self._gS[:] = saved[0]; np.copyto(self._Rf, saved[1]); self._set_rate()
        info = out["qpinfo"]
        nl = 0 if self.limits is None else len(self.limits.joints)
        return IOCQPDebug(
            status=StepStatus(out["status"]), H=out["H"], g=out["g"], u_unc=out["u_unc"],
            z=out["z"], u=out["u"], zeta2=out["zeta2"], e=out["e"], vd=out["vd"],
            x_new=out["x_new"], Q=np.array(self._Qf), Qv=np.array(self._Qvf), R=R_used,
            u_min=self._lo.copy(), u_max=self._hi.copy(), q_k=self._qk.copy(), y_ref=yref,
            y_ref_k=yref_k, pivots=int(info[0]), lcp_rows=int(info[1]),
            method=("unconstrained", "lemke", "dual-active-set" if nl else "active-set")[int(info[2])],
            gS=gS_used, zeta1=out["zeta1"],
            limit_joints=() if not nl else self.limits.joints,
            limit_lo=None if not nl else self._lim_lo.copy(),
            limit_hi=None if not nl else self._lim_hi.copy(),
            z_limits=None if not nl else np.concatenate([out["z_rows"][:nl], out["z_rows"][nl:2 * nl]]),
            limits_relaxed=bool(info[5]), limit_violation=float(info[6]))


@dataclass(frozen=True)
class IOCQPDebug:
    """One IOC iteration's QP as solved by the C core (from :meth:`SymplecticIOC.debug_qp`).

    The QP is  min_u u' H u - 2 g' u  s.t.  u_min <= u <= u_max, i.e. eq (37) with the
    velocity term:  |e - zeta2 u|^2_{Q - Qv} + |e - d_k - zeta2 u|^2_{Qv} + |u|^2_R_hat
    + |u - u_prev|^2_S  with ``Q`` here the core's Q_hat + Qv (Qv = Qv_hat / eta^2),
    Qv d_k = vd, ``R`` = R_hat + S and ``gS`` = S u_prev.

    Attributes
    ----------
    status : StepStatus
    H : ndarray (m, m)       zeta2' Q zeta2 + R   (R = R_hat + S)
    g : ndarray (m,)         zeta2' Q e - zeta2' vd + gS
    u_unc : ndarray (m,)     H^-1 g, the unconstrained optimum
    z : ndarray (2m,)        [beta_upper; beta_lower] (zero for infinite bounds)
    u : ndarray (m,)         the QP solution (before any relaxation of the input update)
    zeta2 : ndarray (r, m)   output sensitivity (eq 40) at the iterate
    e : ndarray (r,)         zeta1 - y~_{k+1} (eq 39), m
    vd : ndarray (r,)        Qv (y(q_k) - y~_k) of the velocity term (zero when Qv = 0)
    x_new : ndarray (n+s,)   x^(j+1) = xi1 - xi2 u (eq 35)
    Q, Qv, R, u_min, u_max   the weights and bounds the core used
    q_k, y_ref, y_ref_k      measured q_k, y~(t_k + eta), y~(t_k)
    pivots : int             Lemke pivots
    lcp_rows : int           rows of the LCP (finite bounds only, plus the finite limit rows)
    method : str             "unconstrained", "lemke" or "active-set" (verified fallback; with
                             joint limits "dual-active-set", Goldfarb-Idnani, see iocqp.c)
    zeta1 : ndarray (r,)     zeta1 of every output row (eq 40), the limit rows included

    With ``joint_limits`` (:mod:`sioc.controllers.limits`) the last nl rows of zeta1, zeta2 and
    e are the limited joint coordinates theta (zero weight in Q), and the QP has the rows
    limit_lo <= zeta1_theta - zeta2_theta u <= limit_hi (:attr:`limit_rows`):

    limit_joints : tuple of str           the limited joints (nl)
    limit_lo, limit_hi : ndarray (nl,)    bounds on theta(q_{k+1}) (rad or m) of this QP
    z_limits : ndarray (2 nl,)            multipliers [gamma_upper; gamma_lower] of the rows
                                          zeta2_theta u <= zeta1_theta - limit_lo (upper) and
                                          -zeta2_theta u <= limit_hi - zeta1_theta (lower)
    limits_relaxed : bool                 the rows were incompatible with the input bounds and
                                          were relaxed (the input bounds still hold exactly)
    limit_violation : float               largest violation of a limit row (rad or m; 0 if none)
    """

    status: StepStatus
    H: np.ndarray
    g: np.ndarray
    u_unc: np.ndarray
    z: np.ndarray
    u: np.ndarray
    zeta2: np.ndarray
    e: np.ndarray
    vd: np.ndarray
    x_new: np.ndarray
    Q: np.ndarray
    Qv: np.ndarray
    R: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    q_k: np.ndarray
    y_ref: np.ndarray
    y_ref_k: np.ndarray
    pivots: int
    lcp_rows: int
    method: str
    gS: np.ndarray | None = None   # (m,) S u_prev of the input-rate term (zero when S = 0)
    zeta1: np.ndarray | None = None
    limit_joints: tuple = ()
    limit_lo: np.ndarray | None = None
    limit_hi: np.ndarray | None = None
    z_limits: np.ndarray | None = None
    limits_relaxed: bool = False
    limit_violation: float = 0.0

    @property
    def limit_rows(self):
        """(G (nl, m), glo (nl,), ghi (nl,)) with the limit rows glo <= G u <= ghi of this QP:
        G = zeta2_theta (the theta rows of zeta2), glo = zeta1_theta - limit_hi, ghi =
        zeta1_theta - limit_lo (rad or m); None without limits."""
        nl = len(self.limit_joints)
        if not nl:
            return None
        th1 = self.zeta1[-nl:]
        return self.zeta2[-nl:].copy(), th1 - self.limit_hi, th1 - self.limit_lo

