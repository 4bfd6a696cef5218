"""The nonlinear stable inverse of a planned move on the exact model, and its sensitivities.

For the planning on the exact zero-momentum reduction (thesis Definition 10 with the inner stage
solved exactly instead of by the closed form of Sec. 7.4).  The inverse itself is computed by the
library (:func:`drake_stableinv.chapters.ch7.NonlinearInverse`, the ``"sweep"`` method on
:class:`~drake_stableinv.robots.space_robot.TipCoordinatePlant`); this module re-linearizes it at
the solution, independently of the engine:

- the zero dynamics in the tip coordinates, ``z = [q, qdot]``: for ``(y_d, ydot_d, ydd_d)`` and
  ``z`` the eight linear equations ``M_r rdd - B u = -c_r``, ``(dy/dr) rdd = ydd_d - (d/dt dy/dr)
  rdot`` give ``(rdd, u)`` and ``zdot = [qdot, qdd]`` (:func:`ZeroDynamics`);
- its Hermite-Simpson collocation on the engine's grid with the boundary rows (A.6)-(A.9) of the
  sweep (:func:`drake_stableinv.inversion.sweep.SplitBoundaryRows` at the rest equilibria ``z =
  0``), whose residual ``F(z, theta)`` vanishes at the engine's solution up to its tolerance;
- the implicit-function theorem: ``F_z dz/dtheta = -F_theta`` for the decision variables ``theta =
  (p, T)`` of (7.35), one sparse LU of ``F_z`` (exact block Jacobians, midpoints included, by
  forward differences of ``zdot``) and one solve per variable; ``F_theta`` by central differences
  of the residual alone (the grid moves with ``T``: the move's nodes scale, the post-actuation
  nodes shift).  The same factorization first polishes ``z`` by one Newton step.

The planning functionals of a move (:class:`MoveEvaluation`): the cost (7.32) with trapezoidal
L2 norms over the window, the constraint samples (7.33)-(7.34) at the nodes, and the decoupling
margin ``sigma_min(beta(r)) / sigma_min(beta(r_start))``, with their gradients by the chain rule
(central differences along ``(dz/dtheta_i, e_i)``).
"""

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from drake_stableinv.exceptions import ConvergenceError, RelativeDegreeError
from drake_stableinv.inversion.sweep import SplitBoundaryRows
from drake_stableinv.robots.space_robot import (
    DecouplingMatrix,
    ReducedFromTipCoordinates,
    ReducedInputMatrix,
    SpaceRobotParams,
    TipJacobian,
    TipVelocityProduct,
)
from drake_stableinv.robots.space_robot.reduction import _ReducedTermsBatch

__all__ = [
    "ZeroDynamics",
    "ExactGrid",
    "InitialZ",
    "MoveEvaluation",
    "EvaluateExactMove",
]


def ZeroDynamics(params: SpaceRobotParams, Y: np.ndarray, z: np.ndarray):
    """The zero dynamics of the exact reduced model in the tip coordinates, batched.

    Parameters
    ----------
    params : SpaceRobotParams
    Y : (3, 2, K) ndarray
        ``y_d`` [m], ``ydot_d`` [m/s], ``ydd_d`` [m/s^2] at ``K`` samples.
    z : (8, K) ndarray
        ``[q, qdot]`` [m, m/s].

    Returns
    -------
    zdot : (8, K) ndarray
        ``[qdot, qdd]``; NaN where ``y_d`` is out of reach.
    u : (2, K) ndarray
        The joint torques [N m] that keep ``y == y_d``.
    r, rdot : (6, K) ndarrays
        Arm coordinates and rates [rad, m; rad/s, m/s].
    """
    zdot, u, r, rd, _ = _ZeroDynamicsTerms(params, Y, z)
    return zdot, u, r, rd


def _ZeroDynamicsTerms(params, Y, z):
    """:func:`ZeroDynamics` plus ``(M_r (K, 6, 6), J_v (K, 3, 6), dy/dr (2, 6, K))``."""
    K = z.shape[1]
    s = np.concatenate([Y[0], z[:4]], axis=0)
    sd = np.concatenate([Y[1], z[4:]], axis=0)
    with np.errstate(invalid="ignore"):
        r, rd = ReducedFromTipCoordinates(params, s, sd, out_of_reach="nan")
    bad = ~np.all(np.isfinite(r), axis=0)
    if np.any(bad):
        r[:, bad], rd[:, bad] = 0.0, 0.0
        r[1, bad] = 1.0
    Mr, cr, Jv = _ReducedTermsBatch(params, r, rd)
    J = TipJacobian(params, r)
    a = TipVelocityProduct(params, r, rd)
    A = np.zeros((K, 8, 8))
    A[:, :6, :6] = Mr
    A[:, :6, 6:] = -ReducedInputMatrix(params)[None]
    A[:, 6:, :6] = np.moveaxis(J, -1, 0)
    rhs = np.concatenate([-cr, Y[2] - a], axis=0).T[:, :, None]
    sol = np.linalg.solve(A, rhs)[:, :, 0].T
    zdot = np.concatenate([z[4:], sol[2:6]], axis=0)
    u = sol[6:]
    if np.any(bad):
        zdot[:, bad] = np.nan
        u[:, bad] = np.nan
    return zdot, u, r, rd, (Mr, Jv, J)


class ExactGrid:
    """A collocation grid of fixed structure whose nodes move with the duration ``T``: ``n_a``
    uniform steps on the pre-actuation part ``[t0 - L_a, t0]``, ``n_m`` on the move ``[t0, t0 +
    T]`` and ``n_b`` on the post-actuation part ``[t0 + T, t0 + T + L_b]``.

    Parameters
    ----------
    t0 : float
        Start of the move [s].
    pre, post : float
        ``L_a``, ``L_b`` [s].
    n_a, n_m, n_b : int
        Steps of the three parts.
    """

    def __init__(self, t0, pre, post, n_a, n_m, n_b):
        self.t0, self.pre, self.post = float(t0), float(pre), float(post)
        self.n_a, self.n_m, self.n_b = int(n_a), int(n_m), int(n_b)

    @property
    def num_nodes(self) -> int:
        """``n_a + n_m + n_b + 1``."""
        return self.n_a + self.n_m + self.n_b + 1

    def Times(self, T):
        """The nodes for the duration ``T``; ``t0`` and ``t0 + T`` among them.

        Parameters
        ----------
        T : float
            Duration ``tf - t0`` of the move [s].

        Returns
        -------
        (N,) ndarray
            [s], increasing.
        """
        t0, tf = self.t0, self.t0 + float(T)
        a = t0 - self.pre + self.pre * np.arange(self.n_a) / self.n_a
        m = t0 + float(T) * np.arange(self.n_m + 1) / self.n_m
        m[-1] = tf
        b = tf + self.post * np.arange(1, self.n_b + 1) / self.n_b
        return np.concatenate([a, m, b])


def _Defects(params, ref, times, z):
    """Hermite-Simpson defects ``D (8, N-1)`` and the node / midpoint evaluations."""
    Yn = ref.Derivatives(times, 2)
    fn, un, rn, rdn = ZeroDynamics(params, Yn, z)
    h = np.diff(times)[None, :]
    zc = 0.5 * (z[:, :-1] + z[:, 1:]) + (h / 8.0) * (fn[:, :-1] - fn[:, 1:])
    tc = 0.5 * (times[:-1] + times[1:])
    fc, _, _, _ = ZeroDynamics(params, ref.Derivatives(tc, 2), zc)
    D = z[:, 1:] - z[:, :-1] - (h / 6.0) * (fn[:, :-1] + 4.0 * fc + fn[:, 1:])
    return D, (Yn, fn, zc, tc, fc)


def _Jacobian(params, Y, z, f, rel=1e-7):
    """``df/dz (K, 8, 8)`` of :func:`ZeroDynamics` by forward differences (one batched call)."""
    d, K = z.shape
    step = rel * (1.0 + np.abs(z))  # (8, K)
    Z = np.repeat(z[:, None, :], d, axis=1)  # (8 rows, 8 perturbations, K)
    for j in range(d):
        Z[j, j] += step[j]
    Yr = np.repeat(Y[:, :, None, :], d, axis=2).reshape(3, 2, d * K)
    fp = ZeroDynamics(params, Yr, Z.reshape(d, d * K))[0].reshape(d, d, K)
    return np.moveaxis((fp - f[:, None, :]) / step[None, :, :], -1, 0)


@dataclass
class MoveEvaluation:
    """The planning functionals of one move on its exact stable inverse, with gradients.

    Attributes
    ----------
    theta : (2 n + 1,) ndarray
        The decision variables ``[p_(1,1), p_(1,2), ..., p_(n,2), T]``.
    cost : float
        (7.32) ``w_t T + w_u ||u_d|| + w_q ||q_d||`` (L2 by the trapezoidal rule on the window).
    cost_terms : dict
        ``time``, ``control``, ``vibration`` (the three weighted terms).
    u_l2, q_l2 : float
        ``||u_d||_L2`` [N m s^1/2], ``||q_d||_L2`` [m s^1/2].
    max_abs_u, max_abs_q, max_abs_vdot : ndarrays
        Maxima over the nodes [N m], [m], [m/s, m/s, rad/s].
    decoupling_min_ratio : float
        ``min_t sigma_min(beta(r(t))) / sigma_min(beta(r_start))`` over the nodes.
    constraints : (M,) ndarray
        Normalized samples: ``u_i / eps_u``, ``q_j / eps_q``, ``vdot_k / eps_vdot`` at the nodes
        (each ``|.| <= 1``), then the decoupling ratios at the nodes (each ``>= margin``).
    num_bounded : int
        The number of the ``|.| <= 1`` rows of ``constraints`` (the others are ratios).
    cost_gradient : (2 n + 1,) ndarray or None
    constraint_jacobian : (M, 2 n + 1) ndarray or None
    iterations : int
        Newton iterations.
    residual : float
        Max-norm of the collocation residual at the solution.
    times : (N,) ndarray
    z : (8, N) ndarray
        ``[q_d, qdot_d]`` at the nodes.
    u : (2, N) ndarray
        ``u_d`` at the nodes [N m].
    """

    theta: np.ndarray
    cost: float
    cost_terms: dict
    u_l2: float
    q_l2: float
    max_abs_u: np.ndarray
    max_abs_q: np.ndarray
    max_abs_vdot: np.ndarray
    decoupling_min_ratio: float
    constraints: np.ndarray
    num_bounded: int
    cost_gradient: np.ndarray | None
    constraint_jacobian: np.ndarray | None
    iterations: int
    residual: float
    times: np.ndarray = field(repr=False)
    z: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)


def _Functionals(params, problem, ref, times, z, sigma0):
    """``(cost, terms, u_l2, q_l2, maxima, constraints, num_bounded, u, ratio)`` of ``z``."""
    Y = ref.Derivatives(times, 2)
    _, u, r, rd, (Mr, Jv, Jy) = _ZeroDynamicsTerms(params, Y, z)
    w = np.empty(times.size)
    h = np.diff(times)
    w[0], w[-1] = h[0] / 2, h[-1] / 2
    w[1:-1] = 0.5 * (h[:-1] + h[1:])
    q = z[:4]
    u_l2 = float(np.sqrt(max(np.sum(w * np.sum(u * u, axis=0)), 1e-300)))
    q_l2 = float(np.sqrt(max(np.sum(w * np.sum(q * q, axis=0)), 1e-300)))
    T = ref.tf - ref.t0
    terms = {"time": problem.w_t * T, "control": problem.w_u * u_l2,
             "vibration": problem.w_q * q_l2}
    cost = float(sum(terms.values()))
    # spacecraft rates, world frame: theta0 from the zero-momentum integral (trapezoid)
    vb = np.einsum("Kvi,iK->vK", Jv, rd)
    th0 = np.concatenate([[0.0], np.cumsum(0.5 * (vb[2, 1:] + vb[2, :-1]) * h)])
    c, s = np.cos(th0), np.sin(th0)
    vdot = np.array([c * vb[0] - s * vb[1], s * vb[0] + c * vb[1], vb[2]])
    B = np.broadcast_to(ReducedInputMatrix(params), (times.size, 6, 2))
    beta = np.einsum("ijK,Kjk->Kik", Jy, np.linalg.solve(Mr, B))  # DecouplingMatrix(params, r)
    sig = np.linalg.svd(beta, compute_uv=False)[:, -1]
    ratio = sig / sigma0
    bounded = np.concatenate([(u / np.asarray(problem.eps_u)[:, None]).ravel(),
                              (q / np.asarray(problem.eps_q)[:, None]).ravel(),
                              (vdot / np.asarray(problem.eps_vdot)[:, None]).ravel()])
    maxima = (np.abs(u).max(axis=1), np.abs(q).max(axis=1), np.abs(vdot).max(axis=1))
    return (cost, terms, u_l2, q_l2, maxima, np.concatenate([bounded, ratio]), bounded.size, u,
            ratio)


def _Reference(problem, params, theta):
    n = problem.num_terms
    p = np.asarray(theta[:-1], dtype=float).reshape(n, 2)
    # the equality sum p = [1, 1] is a constraint of the program; evaluate on its projection
    p = p + (1.0 - p.sum(axis=0)) / n
    return problem.Reference(params, float(theta[-1]), p)


def InitialZ(result, times) -> np.ndarray:
    """``[q, qdot]`` of an engine inverse at ``times``, zero outside its window (where it has
    decayed below its tolerance).

    Parameters
    ----------
    result : StableInverseResult
        An inverse on :class:`~drake_stableinv.robots.space_robot.TipCoordinatePlant` (state
        ``[y, q, ydot, qdot]``).
    times : (N,) array_like
        [s].

    Returns
    -------
    (8, N) ndarray
        [m, m/s].
    """
    t_a, t_b = result.window
    z = np.zeros((8, np.size(times)))
    for k, t in enumerate(times):
        if t_a <= t <= t_b:
            x = result.x_d.value(float(t)).ravel()
            z[:4, k], z[4:, k] = x[2:6], x[8:12]
    return z


def EvaluateExactMove(params: SpaceRobotParams, problem, theta, grid: ExactGrid, z_guess, *,
                      gradients: bool = True, sigma0: float | None = None,
                      tolerance: float = 1e-10, max_iterations: int = 10,
                      decoupling_floor: float = 1e-3) -> MoveEvaluation:
    """The exact stable inverse of the move ``theta`` on ``grid`` and its planning functionals.

    Newton iterations on the Hermite-Simpson residual with the sweep's boundary rows from
    ``z_guess`` (one LU, chord steps, a new LU when they contract slowly), then the
    implicit-function-theorem gradients with the last LU (module docstring).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot (its ``output`` is the inverse's).
    problem : PlanningProblem
        Weights and bounds (7.32)-(7.34).
    theta : (2 n + 1,) array_like
        ``[p (flattened, rows p_i), T]``; ``p`` is projected on ``sum p = [1, 1]`` (every row
        shifted by the same amount).
    grid : ExactGrid
    z_guess : (8, N) ndarray
        Initial ``[q, qdot]`` at ``grid.Times(T)`` (e.g. :func:`InitialZ` of an engine inverse,
        or the ``z`` of a previous evaluation: the grid's structure does not change with ``T``).
    gradients : bool
        Also the gradients.
    sigma0 : float, optional
        ``sigma_min(beta)`` at the start configuration (default: at the first node).
    tolerance : float
        Newton stops when ``max |dz| <= tolerance (1 + max |z|)``.
    max_iterations : int
    decoupling_floor : float
        A Newton iterate whose decoupling ratio falls below this fails (the relative degree is
        lost: :class:`RelativeDegreeError`).

    Returns
    -------
    MoveEvaluation

    Raises
    ------
    ConvergenceError
        No convergence (non-finite or growing steps, or ``max_iterations`` reached).
    RelativeDegreeError
        The decoupling matrix becomes singular along the iterate.
    """
    theta = np.asarray(theta, dtype=float).copy()
    ref = _Reference(problem, params, theta)
    times = grid.Times(theta[-1])
    z = np.array(z_guess, dtype=float)
    d, N = z.shape
    if N != times.size or d != 8:
        raise ValueError(f"z_guess must be (8, {times.size}), got {z.shape}")
    C_s, C_u = _BoundaryRows(params, ref.y0, ref.yf)
    if sigma0 is None:
        r0, _ = ReducedFromTipCoordinates(params, np.concatenate([ref.y0, np.zeros(4)]),
                                          np.zeros(6))
        sigma0 = float(np.linalg.svd(DecouplingMatrix(params, r0), compute_uv=False)[-1])

    def residual(zz, th):
        rr = _Reference(problem, params, th)
        D, ev = _Defects(params, rr, grid.Times(th[-1]), zz)
        return np.concatenate([C_s @ zz[:, 0], D.T.ravel(), C_u @ zz[:, -1]]), D, ev

    def factor(zz):
        D, (Yn, fn, zc, tc, fc) = _Defects(params, ref, times, zz)
        Fn = _Jacobian(params, Yn, zz, fn)
        Fc = _Jacobian(params, ref.Derivatives(tc, 2), zc, fc)
        h = np.diff(times)[:, None, None]
        I = np.eye(d)[None]
        Dm = -I - (h / 6.0) * (Fn[:-1] + 4.0 * Fc @ (0.5 * I + (h / 8.0) * Fn[:-1]))
        Dp = I - (h / 6.0) * (Fn[1:] + 4.0 * Fc @ (0.5 * I - (h / 8.0) * Fn[1:]))
        return scipy.sparse.linalg.splu(_Assemble(Dm, Dp, C_s, C_u))

    R, _, _ = residual(z, theta)
    lu, fresh, last, history = None, False, None, []
    moved = 0.0  # relative change of z since the last factorization
    for _ in range(max_iterations):
        if not np.all(np.isfinite(R)):
            raise ConvergenceError("exact planning inverse: non-finite residual (the move leaves "
                                   "the arm's reach or the decoupling matrix is singular)",
                                   history=history)
        if lu is None:
            try:
                lu, fresh, moved = factor(z), True, 0.0
            except RuntimeError as err:  # an exactly singular LU
                raise ConvergenceError(f"exact planning inverse: {err}", history=history) from err
        dz = -lu.solve(R).reshape(N, d).T
        step = float(np.abs(dz).max()) / (1.0 + float(np.abs(z).max()))
        if not np.isfinite(step):
            raise ConvergenceError("exact planning inverse: non-finite Newton step",
                                   history=history)
        if last is not None and step > 0.1 * last and step > tolerance:
            if not fresh:  # a chord step that contracts slowly: refactor here and retry
                lu = None
                continue
            if step > 2.0 * last:
                raise ConvergenceError(f"exact planning inverse: the Newton iteration diverges "
                                       f"(steps {history + [step]})", history=history)
        fresh = False
        z = z + dz
        moved += step
        history.append(step)
        last = step
        R, _, _ = residual(z, theta)
        if step <= tolerance:
            break
    else:
        raise ConvergenceError(f"exact planning inverse: no convergence to {tolerance:g} in "
                               f"{max_iterations} iterations (steps {history})", history=history)
    out = _Functionals(params, problem, ref, times, z, sigma0)
    cost, terms, u_l2, q_l2, maxima, g, nb, u, ratio = out
    if not np.all(np.isfinite(g)) or ratio.min() < decoupling_floor:
        k = int(np.nanargmin(np.where(np.isfinite(ratio), ratio, -1.0)))
        raise RelativeDegreeError(
            f"exact planning inverse: the decoupling matrix becomes singular at t = "
            f"{times[k]:.6g} s (sigma_min / start = {ratio[k]:.3g} < {decoupling_floor:g})",
            time=float(times[k]))
    grad = jac = None
    if gradients:
        if moved > 1e-7:  # the implicit-function theorem needs F_z at the solution
            lu = factor(z)
        m = theta.size
        S = np.empty((m, d, N))
        R0 = residual(z, theta)[0]
        steps = 1e-6 * np.maximum(1.0, np.abs(theta))
        for i in range(m):  # forward differences of the residual alone (no Newton)
            e = np.zeros(m)
            e[i] = steps[i]
            S[i] = -lu.solve((residual(z, theta + e)[0] - R0) / steps[i]).reshape(N, d).T
        grad = np.empty(m)
        jac = np.empty((g.size, m))
        for i in range(m):  # along (dz/dtheta_i, e_i)
            e = np.zeros(m)
            e[i] = steps[i]
            th = theta + e
            fo = _Functionals(params, problem, _Reference(problem, params, th),
                              grid.Times(th[-1]), z + steps[i] * S[i], sigma0)
            grad[i] = (fo[0] - cost) / steps[i]
            jac[:, i] = (fo[5] - g) / steps[i]
    return MoveEvaluation(
        theta=theta, cost=cost, cost_terms=terms, u_l2=u_l2, q_l2=q_l2, max_abs_u=maxima[0],
        max_abs_q=maxima[1], max_abs_vdot=maxima[2], decoupling_min_ratio=float(ratio.min()),
        constraints=g, num_bounded=nb, cost_gradient=grad, constraint_jacobian=jac,
        iterations=len(history), residual=float(np.abs(R).max()), times=times, z=z, u=u)


_ROWS = {}


def _BoundaryRows(params, y0, yf):
    """``(C_s, C_u)`` of the sweep at the rest equilibria ``z = 0`` at ``y0`` and ``yf``."""
    key = (params, tuple(np.round(y0, 15)), tuple(np.round(yf, 15)))
    if key not in _ROWS:
        if len(_ROWS) > 8:
            _ROWS.clear()
        _ROWS[key] = (SplitBoundaryRows(_RestJacobian(params, y0), "unstable"),
                      SplitBoundaryRows(_RestJacobian(params, yf), "stable"))
    return _ROWS[key]


def _RestJacobian(params, y):
    """``A = dzdot/dz`` of the zero dynamics at rest at ``y`` (``z = 0``), ``(8, 8)``."""
    Y = np.zeros((3, 2, 1))
    Y[0, :, 0] = y
    z = np.zeros((8, 1))
    f = ZeroDynamics(params, Y, z)[0]
    return _Jacobian(params, Y, z, f)[0]


def _Assemble(Dm, Dp, C_s, C_u):
    """The sparse (CSC) matrix ``[C_s; dD/dz; C_u]`` of the sweep (rows as in its Newton step)."""
    K, d, _ = Dm.shape
    N = K + 1
    ns = C_s.shape[0]
    rows, cols, vals = [], [], []
    rr, cc = np.meshgrid(np.arange(ns), np.arange(d), indexing="ij")
    rows.append(rr.ravel())
    cols.append(cc.ravel())
    vals.append(C_s.ravel())
    k = np.arange(K)[:, None, None]
    i = np.arange(d)[None, :, None]
    j = np.arange(d)[None, None, :]
    base_r = ns + k * d + i + 0 * j
    rows += [base_r.ravel(), base_r.ravel()]
    cols += [(k * d + j + 0 * i).ravel(), ((k + 1) * d + j + 0 * i).ravel()]
    vals += [Dm.ravel(), Dp.ravel()]
    nu = C_u.shape[0]
    rr, cc = np.meshgrid(ns + K * d + np.arange(nu), K * d + np.arange(d), indexing="ij")
    rows.append(rr.ravel())
    cols.append(cc.ravel())
    vals.append(C_u.ravel())
    return scipy.sparse.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(N * d, N * d))
