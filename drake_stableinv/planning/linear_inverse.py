"""The inner stage of the Ch. 7 trajectory planning (thesis Sec. 7.3-7.4, Definition 10).

The tip trajectories (7.35)

    y_d(t) = y0 + (yf - y0) tau - (yf - y0) (*) sum_i p_i / (2 pi i) sin(2 pi i tau),
    tau = (t - t0) / (tf - t0),       p_1 + ... + p_n = [1, 1],

the problem's data (7.62)-(7.63), and the cost (7.32) ``J = w_t (tf - t0) + w_u ||u_d||_L2 +
w_q ||q_d||_L2`` (unsquared L2 norms over the whole time axis, pre- and post-actuation included)
and constraints (7.33)-(7.34) ``|u_d,i| <= eps_u``, ``|q_d,j| <= eps_q``, ``|vdot_d,k| <=
eps_vdot`` (component-wise infinity norms) of one trajectory, where ``(q_d, u_d)`` is the stable
inverse of ``y_d`` and ``vdot_d`` the spacecraft rates.

The inverse is the exact stable inverse of the *linearized* zero dynamics (7.50)-(7.51) at a
linearization point (thesis: ``theta = [25, 45] deg``, ``q = 0``, spacecraft attitude 30 deg), in
closed form.  In modal coordinates ``z = V^-1 [q; qdot]`` (``A_q = V Lambda V^-1``) every mode obeys
``zdot = lambda z + b . ydd_d`` and for ``ydd_d = a sin(nu s)`` on ``0 <= s = t - t0 <= T``
(``nu T = 2 pi i``) its bounded solution is, with ``D = lambda^2 + nu^2``,

    stable modes:    z(s) = (nu e^{lambda s} - lambda sin nu s - nu cos nu s) a.b / D,   0 <= s <= T,
                     z(s) = z(T) e^{lambda (s - T)} after, 0 before;
    unstable modes:  z(s) = (nu e^{lambda (s - T)} - lambda sin nu s - nu cos nu s) a.b / D,
                     z(s) = z(0) e^{lambda s} before, 0 after,

the modal form of (7.57)-(7.61).  ``u_d = G_q qdd + G_y ydd`` (linearized (7.45)) and
``vdot = J_v rdot`` (the integral of (7.49): zero momentum).  Everything is linear in ``p`` for a
fixed ``T = tf - t0``, so the norms are ``sqrt(p^T Q(T) p)``; their integrals are Gauss-Legendre
quadrature on ``[t0, tf]`` (smooth there) plus the exact modal Gramians of the exponential tails.
The constraints are imposed on samples of ``[t0, tf]`` and of both tails.
:func:`EvaluateTrajectory` evaluates any ``(T, p)`` (e.g. the thesis's ``p*``, ``tf*`` (7.64) and
the sinusoid (7.70)); a trajectory violating a constraint is infeasible.
"""

import dataclasses
from dataclasses import dataclass

import numpy as np

from drake_stableinv.robots.space_robot import (
    SpaceRobotParams,
    ThesisLinearZeroDynamics,
    TipPosition,
)
from drake_stableinv.trajectories import Reference

__all__ = [
    "SeriesReference",
    "PlanningProblem",
    "LinearInverseModel",
    "TrajectoryEvaluation",
    "EvaluateTrajectory",
    "THESIS_P_STAR",
    "THESIS_TF_STAR_MINUS_T0",
    "THESIS_TABLE_7_1",
    "SinusoidCoefficients",
    "NormalizedCoefficients",
]

DEG = np.pi / 180.0

#: The thesis's optimum (7.64) as printed.  Its second components sum to 0.9999, not 1:
#: :func:`NormalizedCoefficients` moves the residual into ``p_1``.
THESIS_P_STAR = ((0.6616, 0.8795), (0.2211, -0.0046), (0.1173, 0.1250))
#: (7.64) prints ``tf* = 10.60 (second)`` with ``t0 = 10``, but Table 7.1 lists ``tf - t0 = 10.60``
#: and its cost ``0.5 * 10.60 + 0.05 * 14.40 + 0.45 * 0.57 = 6.28`` uses 10.60 as the duration:
#: we follow the table.
THESIS_TF_STAR_MINUS_T0 = 10.60

#: Table 7.1 of the thesis (suboptimal y_d*, sinusoid y_s).
THESIS_TABLE_7_1 = {
    "suboptimal": {"time": 10.60, "u_l2": 14.40, "q_l2": 0.57, "cost": 6.28},
    "sinusoid": {"time": 10.60, "u_l2": 16.27, "q_l2": 0.65, "cost": 6.41},
}


def SinusoidCoefficients(num_terms: int = 1) -> np.ndarray:
    """The sinusoidal-acceleration profile (7.70), ``p_1 = [1, 1]`` (other terms zero).

    Parameters
    ----------
    num_terms : int
        Number ``n`` of terms of (7.35) (rows of the result).

    Returns
    -------
    (num_terms, 2) ndarray
    """
    p = np.zeros((num_terms, 2))
    p[0] = 1.0
    return p


def NormalizedCoefficients(p) -> np.ndarray:
    """``p`` with ``p_1`` adjusted so that ``sum_i p_i = [1, 1]`` exactly (rest to rest).

    Parameters
    ----------
    p : array_like, reshapeable to (n, 2)
        Coefficients of (7.35), one row ``p_i`` per term (e.g. :data:`THESIS_P_STAR`).

    Returns
    -------
    (n, 2) ndarray
        A new array; only its first row differs from ``p``.
    """
    p = np.array(p, dtype=float).reshape(-1, 2)
    p[0] += 1.0 - p.sum(axis=0)
    return p


# --------------------------------------------------------------------------------------------
# The reference (7.35)
# --------------------------------------------------------------------------------------------


class SeriesReference(Reference):
    """The tip trajectory (7.35): a ramp minus ``n`` sine terms, rest to rest when
    ``sum_i p_i = [1, 1]`` (C^2: the jerk jumps at ``t0`` and ``tf``).

    Parameters
    ----------
    t0, tf : float
        Start and end [s].
    y0, yf : (2,) array_like
        Start and end tip positions [m].
    p : (n, 2) array_like
        Coefficients ``p_i`` (one row per term); must satisfy ``sum p = [1, 1]`` (1e-9).
    """

    profile = "series"

    def __init__(self, t0, tf, y0, yf, p):
        t0, tf = float(t0), float(tf)
        if not (np.isfinite(t0) and np.isfinite(tf)) or not tf > t0:
            raise ValueError(f"SeriesReference: needs finite t0 < tf, got {t0}, {tf}")
        self.t0, self.tf = t0, tf
        self.y0 = np.array(y0, dtype=float).reshape(-1)
        self.yf = np.array(yf, dtype=float).reshape(-1)
        p = np.array(p, dtype=float)
        if p.ndim != 2 or p.shape[1] != self.y0.size or self.yf.size != self.y0.size:
            raise ValueError(f"SeriesReference: p must be (n, {self.y0.size}), got {p.shape}")
        if np.abs(p.sum(axis=0) - 1.0).max() > 1e-9:
            raise ValueError(
                f"SeriesReference: p_1 + ... + p_n must be [1, 1] (7.35), got {p.sum(axis=0)}")
        self.p = p
        for a in (self.y0, self.yf, self.p):
            a.setflags(write=False)

    def _inner_derivatives(self, t, order):
        T = self.tf - self.t0
        tau = (np.asarray(t, dtype=float) - self.t0) / T
        dy = self.yf - self.y0
        n = self.p.shape[0]
        w = 2.0 * np.pi * np.arange(1, n + 1)
        out = np.zeros((order + 1, dy.size, tau.size))
        # s(tau) = tau - sum_i p_i sin(w_i tau) / w_i, per component
        for k in range(order + 1):
            if k == 0:
                base = np.tile(tau, (dy.size, 1))
            elif k == 1:
                base = np.ones((dy.size, tau.size))
            else:
                base = np.zeros((dy.size, tau.size))
            # d^k/dtau^k sin(w tau) / w = w^(k-1) sin(w tau + k pi / 2)
            terms = np.sin(w[:, None] * tau[None, :] + k * np.pi / 2) * (w ** (k - 1))[:, None]
            base = base - self.p.T @ terms
            out[k] = dy[:, None] * base / T**k
        out[0] += self.y0[:, None]
        return out

    def to_dict(self) -> dict:
        """The reference as the CLI / report object: the base keys plus ``p`` (list of rows)."""
        out = super().to_dict()
        out["p"] = self.p.tolist()
        return out


# --------------------------------------------------------------------------------------------
# Problem
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlanningProblem:
    """Definition 10 with the thesis's data (Sec. 7.5.1) as defaults.

    Attributes
    ----------
    theta_initial, theta_final : (2,) tuple
        Arm configurations at ``t0`` and ``tf`` [rad]: (0, 5) deg and (50, 80) deg (7.62).
    t0 : float
        Start of the move [s] (10).
    num_terms : int
        ``n`` of (7.35) (3).
    w_t, w_u, w_q : float
        Weights of (7.32): 0.5 [1/s], 0.05 [1/(N m s^1/2)], 0.45 [1/(m s^1/2)].
    eps_u : (2,) tuple
        ``|u_i| <= eps_u`` [N m] (5, 5) (7.63).
    eps_q : (4,) tuple
        ``|q_j| <= eps_q`` [m] (0.125 each).
    eps_vdot : (3,) tuple
        ``|vdot| <= eps_vdot``: spacecraft rates ``(xdot0, ydot0, thetadot0)`` [m/s, m/s, rad/s]
        (0.25, 0.5, 0.75).
    theta_lin : (2,) tuple
        Joint angles of the linearization point [rad] ((25, 45) deg, Sec. 7.4.2; ``q = 0``).
    theta0_lin : float
        Spacecraft attitude of the linearization point [rad] (30 deg); it only orients the
        world-frame spacecraft velocities ``(xdot0, ydot0)`` of the constraint.
    duration_bounds : (2,) tuple
        Bounds on ``T = tf - t0`` [s] (2, 60).
    num_samples : int
        Constraint samples on ``[t0, tf]`` (uniform in tau, ends included) (201).
    tail_step : float
        Spacing [s] of the constraint samples on the pre- and post-actuation tails (0.05).
    tail_tolerance : float
        The tails are sampled until the slowest mode has decayed to this fraction (1e-4).
    num_quadrature : int
        Gauss-Legendre nodes for the norms on ``[t0, tf]`` (160).
    """

    theta_initial: tuple = (0.0, 5.0 * DEG)
    theta_final: tuple = (50.0 * DEG, 80.0 * DEG)
    t0: float = 10.0
    num_terms: int = 3
    w_t: float = 0.5
    w_u: float = 0.05
    w_q: float = 0.45
    eps_u: tuple = (5.0, 5.0)
    eps_q: tuple = (0.125, 0.125, 0.125, 0.125)
    eps_vdot: tuple = (0.25, 0.5, 0.75)
    theta_lin: tuple = (25.0 * DEG, 45.0 * DEG)
    theta0_lin: float = 30.0 * DEG
    duration_bounds: tuple = (2.0, 60.0)
    num_samples: int = 201
    tail_step: float = 0.05
    tail_tolerance: float = 1e-4
    num_quadrature: int = 160

    def __post_init__(self):
        for name, size in (("theta_initial", 2), ("theta_final", 2), ("eps_u", 2), ("eps_q", 4),
                           ("eps_vdot", 3), ("theta_lin", 2), ("duration_bounds", 2)):
            value = tuple(float(x) for x in np.atleast_1d(getattr(self, name)))
            if len(value) != size:
                raise ValueError(f"PlanningProblem: {name} must have {size} entries")
            object.__setattr__(self, name, value)
        if int(self.num_terms) < 1:
            raise ValueError("PlanningProblem: num_terms must be >= 1")
        object.__setattr__(self, "num_terms", int(self.num_terms))
        lo, hi = self.duration_bounds
        if not 0 < lo < hi:
            raise ValueError("PlanningProblem: duration_bounds must satisfy 0 < lo < hi")
        if min(self.eps_u + self.eps_q + self.eps_vdot) <= 0:
            raise ValueError("PlanningProblem: constraint bounds must be > 0")

    def Endpoints(self, params: SpaceRobotParams):
        """Tip positions ``y_d(t0)``, ``y_d(tf)`` [m] of the rigid configurations (``q = 0``).

        Parameters
        ----------
        params : SpaceRobotParams
            The robot: its output (:func:`~drake_stableinv.robots.space_robot.TipPosition`) at
            ``theta_initial`` and ``theta_final``.

        Returns
        -------
        y0, yf : (2,) ndarrays
            [m], body frame.
        """
        y0 = TipPosition(params, np.concatenate([self.theta_initial, np.zeros(4)]))
        yf = TipPosition(params, np.concatenate([self.theta_final, np.zeros(4)]))
        return y0, yf

    def Reference(self, params: SpaceRobotParams, duration: float, p) -> SeriesReference:
        """The trajectory (7.35) of duration ``T = tf - t0`` and coefficients ``p``.

        Parameters
        ----------
        params : SpaceRobotParams
            The robot.  Gives the end points (:meth:`Endpoints`).
        duration : float
            ``T = tf - t0`` [s]; the move starts at ``self.t0``.
        p : (n, 2) array_like
            Coefficients ``p_i``, ``sum_i p_i = [1, 1]``.

        Returns
        -------
        SeriesReference

        Raises
        ------
        ValueError
            ``duration <= 0`` or ``p`` of the wrong shape or not summing to ``[1, 1]``.
        """
        y0, yf = self.Endpoints(params)
        return SeriesReference(self.t0, self.t0 + duration, y0, yf, p)


# --------------------------------------------------------------------------------------------
# The closed-form linear stable inverse
# --------------------------------------------------------------------------------------------


class LinearInverseModel:
    """The closed-form (modal) stable inverse of the linearized zero dynamics, Sec. 7.4.

    Parameters
    ----------
    params : SpaceRobotParams
    problem : PlanningProblem

    Notes
    -----
    :meth:`Basis` gives, for a duration ``T``, the response of every signal to each coefficient
    ``p_(i,c)`` (flattened ``k = 2 i + c``): constraint samples and the Gram matrices of the norms.
    """

    SIGNALS = ("u1", "u2", "q11", "q12", "q21", "q22", "xdot0", "ydot0", "thetadot0")

    def __init__(self, params: SpaceRobotParams, problem: PlanningProblem):
        self.params = params
        self.problem = problem
        Z = ThesisLinearZeroDynamics(params, problem.theta_lin, problem.theta0_lin)
        self.zero_dynamics = Z
        lam, V = np.linalg.eig(Z.A_q)
        if np.min(np.abs(lam.real)) < 1e-9:
            raise ValueError("LinearInverseModel: the linearized zero dynamics is not hyperbolic")
        if np.linalg.cond(V) > 1e10:
            raise ValueError("LinearInverseModel: the zero dynamics is not diagonalizable")
        self.lam = lam
        self.V = V
        self.b = np.linalg.solve(V, Z.B_q.astype(complex))  # (8, 2)
        self.stable = lam.real < 0
        # u = Gx qbar + Gyy ydd ; vdot = Vy ydot + Vq qdot
        self.Gx = Z.G_q @ Z.A_q[4:]
        self.Gyy = Z.G_q @ Z.B_q[4:] + Z.G_y
        Jth, Jq = Z.J_v[:, :2], Z.J_v[:, 2:]
        self.Vy = Jth @ Z.M_y
        self.Vq = Jth @ Z.M_theta + Jq
        y0, yf = problem.Endpoints(params)
        self.y0, self.yf = y0, yf
        self.dy = yf - y0
        n = problem.num_terms
        self.omega = 2.0 * np.pi * np.arange(1, n + 1)
        su = lam.real[~self.stable].min()
        ss = -lam.real[self.stable].max()
        self.rates = (float(su), float(ss))
        L = np.log(1.0 / problem.tail_tolerance)
        h = problem.tail_step
        self.pre_offsets = -h * np.arange(1, int(np.ceil(L / su / h)) + 1)
        self.post_offsets = h * np.arange(1, int(np.ceil(L / ss / h)) + 1)
        xg, wg = np.polynomial.legendre.leggauss(problem.num_quadrature)
        self._gl = (0.5 * (xg + 1.0), 0.5 * wg)
        self.scales = np.concatenate([problem.eps_u, problem.eps_q, problem.eps_vdot])
        # Tail Gramians: int_0^inf of |W V_m e^{lambda s} z|^2, W = [Gx; Iq] restricted
        self._tail = {}
        for name, W in (("u", self.Gx), ("q", np.hstack([np.eye(4), np.zeros((4, 4))]))):
            WV = W @ V
            G = WV.conj().T @ WV
            S = lam.conj()[:, None] + lam[None, :]
            self._tail[name] = G / S  # int_{-inf}^0 e^{S s} = 1/S (unstable); stable: -1/S

    @property
    def num_coefficients(self) -> int:
        """``2 n``: the flattened coefficients ``p_(i,c)``, ``k = 2 i + c``."""
        return 2 * self.problem.num_terms

    def _Modal(self, s, T):
        """Modal responses ``(8, K, 2n)`` at offsets ``s = t - t0`` and the inputs there.

        Returns z (8, K, 2n) complex, ydd (2, K, 2n), ydot (2, K, 2n)."""
        s = np.asarray(s, dtype=float)
        lam = self.lam[:, None, None]
        n = self.problem.num_terms
        K = s.size
        z = np.zeros((8, K, 2 * n), dtype=complex)
        ydd = np.zeros((2, K, 2 * n))
        ydot = np.zeros((2, K, 2 * n))
        inside = (s >= 0) & (s <= T)
        before = s < 0
        after = s > T
        st = self.stable[:, None]
        for i, w in enumerate(self.omega):
            nu = w / T
            D = self.lam**2 + nu**2
            for c in range(2):
                k = 2 * i + c
                a = self.dy[c] * w / T**2  # ydd = a sin(nu s) e_c
                g = self.b[:, c] * a / D  # (8,)
                si = s[inside]
                sn, cs = np.sin(nu * si), np.cos(nu * si)
                zs = nu * np.exp(lam[:, 0, 0][:, None] * si[None, :])
                zu = nu * np.exp(lam[:, 0, 0][:, None] * (si[None, :] - T))
                zin = np.where(st, zs, zu) - self.lam[:, None] * sn[None, :] - nu * cs[None, :]
                z[:, inside, k] = g[:, None] * zin
                # tails
                zT = g * nu * (np.exp(self.lam * T) - 1.0)  # stable modes at s = T
                z0 = g * nu * (np.exp(-self.lam * T) - 1.0)  # unstable modes at s = 0
                if np.any(after):
                    e = np.exp(self.lam[:, None] * (s[after][None, :] - T))
                    z[:, after, k] = np.where(st, zT[:, None] * e, 0.0)
                if np.any(before):
                    e = np.exp(self.lam[:, None] * s[before][None, :])
                    z[:, before, k] = np.where(st, 0.0, z0[:, None] * e)
                ydd[c, inside, k] = a * sn
                ydot[c, inside, k] = self.dy[c] / T * (1.0 - cs)
        return z, ydd, ydot

    def _Responses(self, s, T):
        """``(qbar (8, K, 2n), u (2, K, 2n), ydot (2, K, 2n))`` at offsets ``s``."""
        z, ydd, ydot = self._Modal(s, T)
        qbar = np.real(np.einsum("mj,jKk->mKk", self.V, z))
        u = np.einsum("ij,jKk->iKk", self.Gx, qbar) + np.einsum("ij,jKk->iKk", self.Gyy, ydd)
        return qbar, u, ydot

    def Signals(self, s, T):
        """Responses of the 9 signals :attr:`SIGNALS` to each coefficient, ``(9, K, 2n)``.

        Parameters
        ----------
        s : (K,) array_like
            Offsets ``t - t0`` [s] (negative: pre-actuation; beyond ``T``: post-actuation).
        T : float
            Duration ``tf - t0`` [s].

        Returns
        -------
        (9, K, 2n) ndarray
            ``S[:, :, k]`` for the flattened coefficient ``k = 2 i + c``: ``u1, u2`` [N m],
            ``q11 .. q22`` [m], ``xdot0, ydot0`` [m/s] (world frame at ``theta0_lin``),
            ``thetadot0`` [rad/s].  The signals of a move are ``S @ p.reshape(-1)`` when
            ``sum_i p_i = [1, 1]`` (the ramp's velocity ``dy / T`` is shared among the terms).
        """
        qbar, u, ydot = self._Responses(s, T)
        vdot = np.einsum("ij,jKk->iKk", self.Vy, ydot) + np.einsum("ij,jKk->iKk", self.Vq, qbar[4:])
        return np.concatenate([u, qbar[:4], vdot], axis=0)

    def SampleOffsets(self, T):
        """Constraint sample offsets ``t - t0`` [s]: pre-tail, ``[0, T]``, post-tail.

        Parameters
        ----------
        T : float
            Duration ``tf - t0`` [s].

        Returns
        -------
        (K,) ndarray
            Increasing offsets: the pre-actuation tail (step ``tail_step``), ``num_samples``
            uniform samples of ``[0, T]``, the post-actuation tail.
        """
        inner = T * np.linspace(0.0, 1.0, self.problem.num_samples)
        return np.concatenate([self.pre_offsets[::-1], inner, T + self.post_offsets])

    def Grams(self, T):
        """Gram matrices ``Q_u, Q_q`` ``(2n, 2n)``: ``||u_d||^2 = p^T Q_u p`` etc.

        Squared L2 norms over the whole time axis: Gauss-Legendre quadrature on ``[t0, tf]``
        plus the exact modal Gramians of the tails.

        Parameters
        ----------
        T : float
            Duration ``tf - t0`` [s].

        Returns
        -------
        Q_u, Q_q : (2n, 2n) ndarrays
            Symmetric; ``p^T Q_u p`` [N^2 m^2 s] and ``p^T Q_q p`` [m^2 s] for ``p`` flattened.
        """
        xg, wg = self._gl
        s = T * xg
        qbar, u, _ = self._Responses(s, T)
        w = T * wg
        Qu = np.einsum("iKa,K,iKb->ab", u, w, u)
        Qq = np.einsum("iKa,K,iKb->ab", qbar[:4], w, qbar[:4])
        # exact tails (modal Gramians)
        zend, _, _ = self._Modal(np.array([0.0, T]), T)
        for name, Q in (("u", Qu), ("q", Qq)):
            G = self._tail[name]
            st = self.stable
            z0 = zend[:, 0, :]
            zT = zend[:, 1, :]
            # before t0: unstable modes from z(0) backward: int_{-inf}^0 = G / S
            zu = np.where(st[:, None], 0.0, z0)
            zs = np.where(st[:, None], zT, 0.0)
            Q += np.real(zu.conj().T @ G @ zu) + np.real(zs.conj().T @ (-G) @ zs)
        return 0.5 * (Qu + Qu.T), 0.5 * (Qq + Qq.T)

    def Basis(self, T: float):
        """``(S, Q_u, Q_q)`` at duration ``T``: ``S (9, K, 2n)`` the constraint samples (cached).

        Parameters
        ----------
        T : float
            Duration ``tf - t0`` [s].

        Returns
        -------
        S : (9, K, 2n) ndarray
            :meth:`Signals` at :meth:`SampleOffsets`.
        Q_u, Q_q : (2n, 2n) ndarrays
            :meth:`Grams`.
        """
        T = float(T)
        cache = self.__dict__.setdefault("_basis_cache", {})
        if T not in cache:
            if len(cache) > 32:
                cache.clear()
            S = self.Signals(self.SampleOffsets(T), T)
            cache[T] = (S, *self.Grams(T))
        return cache[T]


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


@dataclass
class TrajectoryEvaluation:
    """Cost (7.32) and constraints (7.33)-(7.34) of one trajectory ``(T, p)`` on the linear inverse.

    Attributes
    ----------
    tf_minus_t0 : float
        ``T`` [s].
    p : (n, 2) ndarray
    cost : float
    cost_terms : dict
        ``time``, ``control``, ``vibration``: the three weighted terms.
    u_l2, q_l2 : float
        ``||u_d||_L2`` [N m s^1/2], ``||q_d||_L2`` [m s^1/2] over the whole time axis.
    max_abs_u, max_abs_q, max_abs_vdot : ndarrays
        ``(2,)`` [N m], ``(4,)`` [m], ``(3,)`` [m/s, m/s, rad/s]: maxima of ``|u_d|``, ``|q_d|``,
        ``|vdot_d|`` over the samples (tails included).
    residuals : dict
        Per constraint group, ``max(|g| / eps) - 1`` (<= 0 when satisfied).
    feasible : bool
    violations : list of str
    """

    tf_minus_t0: float
    p: np.ndarray
    cost: float
    cost_terms: dict
    u_l2: float
    q_l2: float
    max_abs_u: np.ndarray
    max_abs_q: np.ndarray
    max_abs_vdot: np.ndarray
    residuals: dict
    feasible: bool
    violations: list

    def to_dict(self) -> dict:
        """The evaluation as plain floats and lists (JSON); ``residuals`` is not included."""
        return {
            "tf_minus_t0": float(self.tf_minus_t0),
            "p": self.p.tolist(),
            "cost": float(self.cost),
            "cost_terms": {k: float(v) for k, v in self.cost_terms.items()},
            "u_l2": float(self.u_l2),
            "q_l2": float(self.q_l2),
            "max_abs_u": self.max_abs_u.tolist(),
            "max_abs_q": self.max_abs_q.tolist(),
            "max_abs_vdot": self.max_abs_vdot.tolist(),
            "feasible": bool(self.feasible),
            "violations": list(self.violations),
        }


_FEAS_TOL = 1e-6


def _Evaluate(model: LinearInverseModel, T, p):
    prob = model.problem
    p = np.asarray(p, dtype=float).reshape(prob.num_terms, 2)
    S, Qu, Qq = model.Basis(float(T))
    x = p.reshape(-1)
    sig = np.einsum("iKk,k->iK", S, x)
    u_l2 = float(np.sqrt(max(x @ Qu @ x, 0.0)))
    q_l2 = float(np.sqrt(max(x @ Qq @ x, 0.0)))
    terms = {"time": prob.w_t * T, "control": prob.w_u * u_l2, "vibration": prob.w_q * q_l2}
    mx = np.abs(sig).max(axis=1)
    groups = {"u": (slice(0, 2), prob.eps_u), "q": (slice(2, 6), prob.eps_q),
              "vdot": (slice(6, 9), prob.eps_vdot)}
    residuals, violations = {}, []
    for name, (sl, eps) in groups.items():
        ratio = mx[sl] / np.asarray(eps)
        residuals[name] = float(ratio.max() - 1.0)
        for j, rr in enumerate(ratio):
            if rr > 1.0 + _FEAS_TOL:
                label = model.SIGNALS[sl.start + j]
                violations.append(f"max |{label}| = {mx[sl.start + j]:.4g} > {eps[j]:.4g}")
    if abs(p.sum(axis=0) - 1.0).max() > 1e-9:
        violations.append(f"sum of p is {p.sum(axis=0).tolist()}, not [1, 1]")
    return TrajectoryEvaluation(
        tf_minus_t0=float(T), p=p.copy(), cost=float(sum(terms.values())), cost_terms=terms,
        u_l2=u_l2, q_l2=q_l2, max_abs_u=mx[0:2], max_abs_q=mx[2:6], max_abs_vdot=mx[6:9],
        residuals=residuals, feasible=not violations, violations=violations)


def EvaluateTrajectory(params: SpaceRobotParams, problem: PlanningProblem, tf_minus_t0: float,
                       p, model: LinearInverseModel | None = None) -> TrajectoryEvaluation:
    """Cost and constraints of the trajectory ``(T, p)`` on the closed-form linear inverse.

    ``p`` with fewer rows than ``problem.num_terms`` is padded with zeros (e.g. the sinusoid).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    problem : PlanningProblem
        Weights, bounds and linearization point; ``num_terms`` is raised to the rows of ``p``
        if ``p`` has more.
    tf_minus_t0 : float
        Duration ``T`` [s].
    p : array_like, reshapeable to (n, 2)
        Coefficients of (7.35).
    model : LinearInverseModel, optional
        A precomputed closed form, used if it matches ``params`` and ``problem`` (else a new one
        is built).

    Returns
    -------
    TrajectoryEvaluation
        Infeasible (with a violation message) if ``sum p != [1, 1]``.
    """
    p = np.asarray(p, dtype=float).reshape(-1, 2)
    if p.shape[0] > problem.num_terms:
        problem = dataclasses.replace(problem, num_terms=p.shape[0])
        model = None
    elif p.shape[0] < problem.num_terms:
        p = np.vstack([p, np.zeros((problem.num_terms - p.shape[0], 2))])
    if model is None or model.problem != problem or model.params != params:
        model = LinearInverseModel(params, problem)
    return _Evaluate(model, float(tf_minus_t0), p)
