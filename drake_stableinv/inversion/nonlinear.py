"""Nonlinear stable inversion: minimum-energy exact tracking (Sec. 3.2) and the iterated sweep
(Appendix A), registered as the ``"min_energy"`` and ``"sweep"`` methods of
:func:`drake_stableinv.ComputeStableInverse`.

Both methods solve the two-point boundary-value problem (2.29)-(2.30) of the reference dynamics

    zdot = Phi(Y_d(t), z),      u_d = U(Y_d(t), z),      x_d = X(Y_d(t), z)

(:mod:`drake_stableinv.inversion.reference_dynamics`), on a window ``[t_a, t_b]``, by Newton
iterations on the exact nonlinear residual of one and the same discretization, so where both apply
they converge to the same ``(x_d, u_d)``:

- The discretization is Hermite-Simpson collocation (the 3-stage Lobatto IIIA method, order 4) of
  ``zdot = Phi``: per step ``D_k = z_(k+1) - z_k - h/6 (Phi_k + 4 Phi_c + Phi_(k+1)) = 0`` with the
  midpoint ``z_c = (z_k + z_(k+1))/2 + h/8 (Phi_k - Phi_(k+1))``.  The residual is always the
  exact one; the Newton matrix uses the Jacobians of ``Phi`` at the nodes (at the midpoints their
  mean), and the sweep keeps its factorization once the iteration is in its quadratic regime
  (chord steps): this changes the convergence rate, never the solution.  The breaks of the reference are
  nodes (one-sided values at them), and ``x_d``, ``u_d`` are returned as cubic-Hermite
  ``PiecewisePolynomial`` with the exact derivatives at the nodes.  Because ``y == y_d`` (and its
  first ``r_i - 1`` derivatives) holds by construction in these coordinates and ``u`` is eliminated
  by (2.24), the discrete problem has exactly the ``d = n - sum(r)`` degrees of freedom of the
  continuous one.  (Collocating the full state with only ``y_k = y_d(t_k)`` imposed, as (3.42) does,
  leaves ``sum(r)`` spurious degrees of freedom whose parasitic solutions limit the accuracy of
  ``u`` to low order.)
- ``"sweep"`` (Appendix A): the boundary conditions are (A.6)-(A.9), ``z(t_a) - z_eq,a`` in the
  unstable subspace of the zero dynamics at the start equilibrium and ``z(t_b) - z_eq,b`` in the
  stable subspace at the end equilibrium, each from its own ordered real Schur split; each Newton
  step is one banded solve (:mod:`drake_stableinv.inversion.sweep`).
- ``"min_energy"`` (Sec. 3.2): no boundary conditions; among all solutions on a solve window
  ``[T_a, T_b]`` the iteration picks the one that minimizes ``sum_k w_k |nu_k - nu_ref,k|^2``
  (``nu = u``, or ``u - gamma(x)`` with a pre-stabilizing feedback, Sec. 4.1 Approach I), i.e. the
  discretized (OCP I) / (OCD) (3.41)-(3.42), by Gauss-Newton (SQP) steps with an l1 merit function,
  each an O(N) banded null-space solve (:mod:`drake_stableinv.inversion.min_energy`).  ``nu_ref`` is the
  equilibrium input ``nu`` of the start equilibrium before the middle of the move and of the end
  equilibrium after it (for the thesis's systems, which rest at ``x = 0, u = 0`` at both ends, this
  is ``|u|^2`` itself).  The finite window adds boundary layers (Lemmas 1-2: ``u* = u_d`` only away
  from the window ends): the stable modes are wrong at ``T_a`` and decay forward at the slowest stable
  rate of the start equilibrium, the unstable ones at ``T_b``, decaying backward.  The solve window
  is therefore longer than the returned one, ``T_a = t0 - ln(1/tol) / min(lambda_u, |lambda_s|)`` at
  the start equilibrium (and the mirror image at the end), so that on the returned window the
  boundary layers are below ``tolerance``; it is recorded as ``info["solve_window"]``.

The default (returned) window is ``[t0 - ln(1/tol)/min Re(lambda_u), tf + ln(1/tol)/min
|Re(lambda_s)|]`` with the rates of the zero dynamics at the start and at the end equilibrium; the
result is checked to have decayed to ``tolerance`` at both ends (the window is lengthened, or, for a
user window, :class:`~drake_stableinv.exceptions.PreviewWindowError` is raised).

The default sample step is ``h = 0.1 / max(2 pi / (tf - t0), |lambda|)`` over the eigenvalues
``lambda`` of the zero dynamics at both equilibria: the error of Hermite-Simpson collocation grows
like ``(h |lambda|)^4``, and at ``h |lambda| = 0.1`` the relative error of ``u_d`` is 2e-7 to 6e-7 on
the benchmark systems (against a four times finer grid; ``benchmarks/bench_nonlinear.py``).  Pass
``time_step`` for more (or less) accuracy; the cost is linear in the number of samples.

Along every iterate the decoupling matrix (2.13) is monitored; a singular one (smallest singular
value below ``decoupling_tolerance`` times its value at the start, or a change of sign of its
determinant) raises :class:`~drake_stableinv.exceptions.RelativeDegreeError` with the time and the
state; a failed or non-converging iteration raises
:class:`~drake_stableinv.exceptions.ConvergenceError` with the time and state of the largest
change.  No NaN is ever returned.  Hard moves can be solved by continuation in the amplitude of the
move (``continuation=k`` steps, or ``"auto"``: retried with 4 and 16 steps after a failure).

Options (keyword arguments of :func:`drake_stableinv.ComputeStableInverse`)
-----------------------------------------------------------------------------
feedback : (m, n) array_like or callable, optional
    Pre-stabilizing feedback of Approach I (Sec. 4.1): a gain ``K`` for ``gamma(x) = -K (x -
    x_eq,a)``, or a callable ``gamma(x)`` of one state ``(n,)`` returning ``(m,)``.  The reference
    dynamics of the plant and of the stabilized plant are identical (Sec. 4.1), so the inverse is the
    same; ``"min_energy"`` then minimizes ``|nu|`` instead of ``|u|``.  ``u_d`` is always the full
    input ``nu_d + gamma(x_d)``; ``info["nu_d"]`` is ``nu_d`` for driving the stabilized plant.
continuation : None, int or "auto"
    Steps in the amplitude of the move (default ``"auto"``).
max_iterations : int
    Newton iterations per continuation step (default 30).
reference_dynamics : "auto", "mechanical", "system" or ReferenceDynamics
    Construction of the reference dynamics (see :func:`~drake_stableinv.inversion.
    reference_dynamics.MakeReferenceDynamics`).  Default: ``"auto"`` (mechanical when the system
    provides the MechanicalModel methods) for ``"sweep"``, ``"system"`` (Drake AutoDiff) for
    ``"min_energy"``.
fast_path : {"auto", "hooks", "symbolic", "none"}
    How the model is evaluated at many samples (see :mod:`~drake_stableinv.inversion.
    reference_dynamics`): ``"hooks"`` the model's vectorized batch methods, ``"symbolic"`` the
    model's own equations converted to ``Expression`` once and compiled to vectorized numpy (with
    symbolic Jacobians), ``"none"`` per-sample AutoDiff through a Drake context; ``"auto"``
    (default) the first available of these.  Recorded as ``info["fast_path"]``.
decoupling_tolerance : float
    See above (default 1e-8).
extend_window : bool
    With the default window, lengthen it when the inverse has not decayed (default True).
solve_window : (T_a, T_b), optional
    ``"min_energy"`` only: the window of the optimization (must contain the returned window).
initial_guess : StableInverseResult, optional
    A previous inverse of the same system and output (e.g. of a move of another duration) as the
    Newton starting iterate, mapped onto the new grid by affine time scaling of the move and of
    the tails; replaces the amplitude continuation (continuation in the duration).
"""

import math
import time as _time
from dataclasses import dataclass

import numpy as np

from drake_stableinv.exceptions import (
    ConvergenceError,
    NotHyperbolicError,
    PreviewWindowError,
    RelativeDegreeError,
)
from drake_stableinv.inversion.api import RegisterMethod
from drake_stableinv.inversion.linear import CheckRestToRest, MakeTimeGrid
from drake_stableinv.inversion.min_energy import SolveMinEnergyStep
from drake_stableinv.inversion.reference_dynamics import (
    _BLOCK,
    DrakeEvaluator,
    MakeReferenceDynamics,
    ReferenceEvaluation,
)
from drake_stableinv.inversion.result import HermiteFromSamples, StableInverseResult
from drake_stableinv.inversion.sweep import SolveSweepStep, SplitBoundaryRows
from drake_stableinv.trajectories import Reference

__all__ = ["ComputeNonlinearStableInverse", "ScaledReference"]

#: Default sample step: ``_STEP_FACTOR / max(2 pi / (tf - t0), |eigenvalues of the zero dynamics|)``.
_STEP_FACTOR = 0.1

_OPTIONS = {
    "fast_path",
    "feedback",
    "continuation",
    "max_iterations",
    "reference_dynamics",
    "decoupling_tolerance",
    "extend_window",
    "solve_window",
    "initial_guess",
}


class ScaledReference(Reference):
    """The move ``y0 + s (y_d(t) - y0)`` of amplitude ``s`` (for continuation).

    Parameters
    ----------
    ref : Reference
    s : float
        Amplitude factor.
    """

    def __init__(self, ref: Reference, s: float):
        self._ref = ref
        self._s = float(s)
        self.t0, self.tf = ref.t0, ref.tf
        self.y0 = np.asarray(ref.y0, dtype=float)
        self.yf = self.y0 + self._s * (np.asarray(ref.yf, dtype=float) - self.y0)
        self.polynomial_degree = ref.polynomial_degree
        self.profile = getattr(ref, "profile", "scaled")

    def breaks(self):
        """Times [s] where the reference may lose smoothness: those of the unscaled reference
        (scaling the amplitude does not move them)."""
        return self._ref.breaks()

    def _inner_derivatives(self, t, order):
        D = np.array(self._ref._inner_derivatives(t, order), dtype=float)
        D[0] = self.y0[:, None] + self._s * (D[0] - self.y0[:, None])
        D[1:] *= self._s
        return D


# --------------------------------------------------------------------------------------------
# grid and evaluation of an iterate
# --------------------------------------------------------------------------------------------


@dataclass
class _Grid:
    times: np.ndarray  # (N,)
    h: np.ndarray  # (N-1,)
    seg: list  # node indices of the smooth-segment boundaries
    Yn: np.ndarray  # (p+2, m, N) reference derivatives at the nodes (right limits)
    YL: np.ndarray  # (p+2, m, N) left limits
    left: np.ndarray  # nodes whose left limit differs
    tc: np.ndarray  # (N-1,) midpoints
    Yc: np.ndarray  # (p+1, m, N-1)


def _MakeGrid(ref, window, extra_breaks, time_step, p):
    times, seg = MakeTimeGrid(window, np.concatenate([ref.breaks(), extra_breaks]), time_step)
    Yn = ref.Derivatives(times, p + 1)
    YL = Yn.copy()
    for b in seg[1:]:
        t = times[b]
        eps = 1e-11 * max(1.0, abs(t), ref.tf - ref.t0)
        YL[:, :, b] = ref.Derivatives(np.array([t - eps]), p + 1)[:, :, 0]
    diff = np.abs(YL[: p + 1] - Yn[: p + 1]).max(axis=(0, 1))
    left = np.nonzero(diff > 0.0)[0]
    left = left[left > 0]
    tc = 0.5 * (times[:-1] + times[1:])
    Yc = ref.Derivatives(tc, p)
    return _Grid(times, np.diff(times), list(seg), Yn, YL, left, tc, Yc)


@dataclass
class _Iterate:
    z: np.ndarray
    nodes: ReferenceEvaluation  # right limits at the nodes
    left: ReferenceEvaluation  # left limits at the nodes (== nodes except at grid.left)
    left_only: ReferenceEvaluation | None
    mid: ReferenceEvaluation
    D: np.ndarray
    Dm: np.ndarray | None = None
    Dp: np.ndarray | None = None


def _EvaluateNodes(rd, grid, z, jacobian, u_guess):
    """``(nodes, left_only, left)``: the reference dynamics at the nodes (right limits) and at
    the left limits of the break nodes, in one call; ``u_guess`` None or ``(u_nodes, u_left)``."""
    p = rd.max_order
    K = z.shape[1]
    idx = grid.left
    if not idx.size:
        nodes = rd.Evaluate(grid.Yn[: p + 1], z, jacobian=jacobian,
                            u_guess=None if u_guess is None else u_guess[0])
        return nodes, None, nodes
    Y = np.concatenate([grid.Yn[: p + 1], grid.YL[: p + 1][:, :, idx]], axis=2)
    zz = np.concatenate([z, z[:, idx]], axis=1)
    ug = None if u_guess is None else np.concatenate([u_guess[0], u_guess[1][:, idx]], axis=1)
    both = rd.Evaluate(Y, zz, jacobian=jacobian, u_guess=ug)
    nodes = both.Take(slice(0, K))  # views
    left_only = both.Take(slice(K, None))
    return nodes, left_only, nodes.Replace(idx, left_only)


def _Evaluate(rd, grid, z, jacobian, guess=None):
    """Evaluate the iterate ``z``: reference dynamics at the nodes (with Jacobians if
    ``jacobian``), at the left limits of the break nodes, at the Hermite-Simpson midpoints (values
    only: for the Newton matrix the midpoint Jacobian is the mean of the two node Jacobians, an
    O(h^2) approximation that only affects the convergence rate), and the defects."""
    nodes, left_only, left = _EvaluateNodes(
        rd, grid, z, jacobian, None if guess is None else (guess.nodes.u, guess.left.u))
    h = grid.h[None, :]
    PhiR = nodes.zdot[:, :-1]
    PhiL = left.zdot[:, 1:]
    zc = 0.5 * (z[:, :-1] + z[:, 1:]) + (h / 8.0) * (PhiR - PhiL)
    mid = rd.Evaluate(grid.Yc, zc, jacobian=False,
                      u_guess=None if guess is None else guess.mid.u)
    D = z[:, 1:] - z[:, :-1] - (h / 6.0) * (PhiR + 4.0 * mid.zdot + PhiL)
    it = _Iterate(z, nodes, left, left_only, mid, D)
    if jacobian:
        _NewtonMatrices(it, grid)
    return it


def _NewtonMatrices(it, grid):
    """``Dm``, ``Dp`` of the iterate from the node Jacobians (set in place)."""
    d = it.z.shape[0]
    I = np.eye(d)[None]
    K = grid.h.size
    it.Dm = np.empty((K, d, d))
    it.Dp = np.empty((K, d, d))
    # In blocks: temporaries of the full length (tens of MB at 10^4 - 10^5 samples) would be
    # mapped and page-faulted afresh by the allocator on every call.
    for a in range(0, K, _BLOCK):
        b = min(K, a + _BLOCK)
        hh = grid.h[a:b, None, None]
        JR = it.nodes.zdot_z[a:b]
        JL = it.left.zdot_z[a + 1 : b + 1]
        # Dm = -I - h/6 (JR + 4 Jc (I/2 + h/8 JR)), Dp = I - h/6 (JL + 4 Jc (I/2 - h/8 JL)),
        # Jc = (JR + JL) / 2
        Jc2 = JR + JL  # 2 Jc
        it.Dm[a:b] = (hh / -6.0) * (JR + Jc2 + (0.25 * hh) * (Jc2 @ JR)) - I
        it.Dp[a:b] = (hh / -6.0) * (JL + Jc2 - (0.25 * hh) * (Jc2 @ JL)) + I


def _WithJacobians(rd, grid, it):
    """The iterate ``it`` (evaluated without Jacobians) with the node Jacobians and the Newton
    matrices: only the nodes are evaluated again (the midpoints and the defects are values)."""
    if it.nodes.zdot_z is not None:
        return it
    nodes, left_only, left = _EvaluateNodes(rd, grid, it.z, True, (it.nodes.u, it.left.u))
    out = _Iterate(it.z, nodes, left, left_only, it.mid, it.D)
    _NewtonMatrices(out, grid)
    return out


def _Points(it, grid):
    """(times, evaluation) of every evaluated point of an iterate."""
    pts = [(grid.times, it.nodes), (grid.tc, it.mid)]
    if it.left_only is not None:
        pts.append((grid.times[grid.left], it.left_only))
    return pts


def _Fmt(v):
    return "[" + ", ".join(f"{float(a):.6g}" for a in np.ravel(v)) + "]"


class _Monitor:
    """Checks of an iterate: finite values and a regular decoupling matrix."""

    def __init__(self, sigma0, sign0, tol):
        self.sigma0, self.sign0, self.tol = sigma0, sign0, tol

    def Decoupling(self, it, grid):
        """``(t, x, ratio, flipped)`` of the earliest singular point, or None; and the smallest
        ratio ``sigma / sigma0`` along the iterate."""
        worst = None
        smallest = np.inf
        for times, ev in _Points(it, grid):
            ratio = ev.sigma / self.sigma0
            smallest = min(smallest, float(np.min(ratio)) if ratio.size else np.inf)
            bad = ~(ratio >= self.tol) | (ev.det_sign != self.sign0)
            if np.any(bad):
                k = int(np.nonzero(bad)[0][np.argmin(times[bad])])
                cand = (float(times[k]), ev.x[:, k].copy(), float(ratio[k]),
                        bool(ev.det_sign[k] != self.sign0))
                if worst is None or cand[0] < worst[0]:
                    worst = cand
        return worst, smallest

    def Finite(self, it, grid):
        """``(t, x)`` of the earliest non-finite point, or None."""
        first = None
        for times, ev in _Points(it, grid):
            bad = ~(np.all(np.isfinite(ev.zdot), axis=0) & np.all(np.isfinite(ev.u), axis=0))
            if ev.zdot_z is not None:
                bad |= ~np.all(np.isfinite(ev.zdot_z), axis=(1, 2))
            if np.any(bad):
                k = int(np.nonzero(bad)[0][np.argmin(times[bad])])
                if first is None or times[k] < first[0]:
                    first = (float(times[k]), ev.x[:, k].copy())
        return first

    def Bad(self, it, grid):
        return self.Finite(it, grid) is not None or self.Decoupling(it, grid)[0] is not None

    def Raise(self, it, grid, context):
        """Raise for a bad accepted iterate."""
        fin = self.Finite(it, grid)
        dec, _ = self.Decoupling(it, grid)
        if dec is not None and (fin is None or dec[0] <= fin[0]):
            _RaiseDecoupling(dec, context)
        if fin is not None:
            t, x = fin
            raise ConvergenceError(
                f"{context}: the iterate has non-finite values at t = {t:.6g} s, state x = "
                f"{_Fmt(x)}", time=t, state=x)


def _RaiseDecoupling(dec, context):
    t, x, ratio, flipped = dec
    why = ("its determinant changes sign" if flipped else
           f"its smallest singular value is {ratio:.3g} of the value at the start equilibrium")
    raise RelativeDegreeError(
        f"{context}: the decoupling matrix beta(x) (thesis (2.13)) becomes singular along the "
        f"iterate at t = {t:.6g} s ({why}), state x = {_Fmt(x)}: the relative degree is lost. "
        "The move is too large or too fast for this output; reduce its amplitude or lengthen it",
        time=t, state=x)


# --------------------------------------------------------------------------------------------
# Newton iterations
# --------------------------------------------------------------------------------------------


@dataclass
class _Cost:
    """Minimum-energy cost ``1/2 sum_k w_k |nu_k - nu_ref,k|^2``."""

    w: np.ndarray  # (N,)
    nu_ref: np.ndarray  # (m, N)
    gamma: object  # None or (gamma(x), gamma_x(x))
    Xz: np.ndarray  # (n, d)

    def Terms(self, it, jacobian):
        u = it.nodes.u
        x = it.nodes.x
        nu = u if self.gamma is None else u - self.gamma[0](x)
        e = nu - self.nu_ref
        J = None
        if jacobian:
            J = it.nodes.u_z
            if self.gamma is not None:
                J = J - self.gamma[1](x) @ self.Xz
        return e, J

    def Value(self, it):
        e, _ = self.Terms(it, False)
        return 0.5 * float(np.sum(self.w * np.sum(e * e, axis=0)))


def _Newton(method, rd, grid, z, *, z_ref, bc, cost, tol, max_iterations, monitor, context):
    """Newton (sweep) or Gauss-Newton (min_energy) iterations from ``z``, with a backtracking line
    search on a merit function (``1/2 |residual|^2``; for min_energy the l1 merit ``J + mu
    |D|_1``).  Once the sweep converges (relative change below 1e-3) its banded factorization is
    kept (chord steps, values only) until a step contracts too little; the fixed point is the
    same.  Returns (iterate with node Jacobians, iterations, history, defect history).
    """
    it = _Evaluate(rd, grid, z, True)
    if monitor.Bad(it, grid):
        monitor.Raise(it, grid, context + " (initial guess)")
    history, defects = [], []
    mu = 0.0
    z_scale_min = 1e-14 * (1.0 + float(np.abs(z).max()))
    last_trial = None
    chord = None  # frozen banded factorization of the sweep
    dz = np.zeros_like(z)

    def sweep_residual(zz, D):
        C_s, z_a, C_u, z_b = bc
        return C_s @ (zz[:, 0] - z_a), C_u @ (zz[:, -1] - z_b), D

    for k in range(1, max_iterations + 1):
        D = it.D
        if method == "sweep":
            r_s, r_u, _ = sweep_residual(it.z, D)
            if chord is not None:
                dz = chord.Solve(-np.concatenate([r_s, D.T.ravel(), r_u])).reshape(-1, z.shape[0]).T
                singular = False
            else:
                dz, mat = SolveSweepStep(it.Dm, it.Dp, D, bc[0], r_s, bc[2], r_u)
                singular = dz is None
            merit0 = 0.5 * (np.sum(D * D) + r_s @ r_s + r_u @ r_u)
            slope = -2.0 * merit0
        else:
            e, J = cost.Terms(it, True)
            g = (cost.w[:, None, None] * np.swapaxes(J, 1, 2) @ e.T[:, :, None])[:, :, 0].T
            dz, lam = SolveMinEnergyStep(J, cost.w, e, it.Dm, it.Dp, D, *bc)
            singular = dz is None
            if not singular:
                mu = max(mu, 2.0 * float(np.abs(lam).max()) + 1e-300)
                merit0 = cost.Value(it) + mu * float(np.abs(D).sum())
                slope = float(np.sum(g * dz)) - mu * float(np.abs(D).sum())
        if singular or not np.all(np.isfinite(dz)):
            j = int(np.argmax(np.abs(D).max(axis=0))) if D.size else 0
            x = it.nodes.x[:, j]
            raise ConvergenceError(
                f"{context}: the linearized problem of iteration {k} is singular (near t = "
                f"{grid.times[j]:.6g} s, state x = {_Fmt(x)})", history=history,
                time=float(grid.times[j]), state=x)
        if method == "sweep" and chord is None:
            # in the quadratic regime: keep this factorization for the next (chord) steps
            pred = float(np.abs(dz).max()) / max(float(np.abs(it.z - z_ref[:, None]).max()),
                                                 z_scale_min)
            if pred < 1e-2:
                chord = mat
        want_jac = chord is None
        alpha = 1.0
        accepted = None
        for _ in range(14):
            zt = it.z + alpha * dz
            trial = _Evaluate(rd, grid, zt, want_jac, guess=it)
            last_trial = trial
            if not monitor.Bad(trial, grid):
                if method == "sweep":
                    rs, ru, _ = sweep_residual(zt, trial.D)
                    merit = 0.5 * (np.sum(trial.D * trial.D) + rs @ rs + ru @ ru)
                    floor = (1e-13 * (1.0 + float(np.abs(zt).max()))) ** 2 * zt.size
                else:
                    merit = cost.Value(trial) + mu * float(np.abs(trial.D).sum())
                    floor = 1e-13 * (abs(merit0) + 1e-300)
                if np.isfinite(merit) and (merit <= merit0 + 1e-4 * alpha * min(slope, 0.0)
                                           or merit <= floor):
                    accepted = trial
                    break
            if chord is not None:
                break  # a chord step that does not decrease the merit: refresh the Jacobian
            alpha *= 0.5
        if accepted is None and chord is not None:
            chord = None
            it = _WithJacobians(rd, grid, it)
            continue
        if accepted is None:
            _FailNewton(it, last_trial, dz, grid, monitor, history, context,
                        f"the line search of iteration {k} failed")
        scale = max(float(np.abs(accepted.z - z_ref[:, None]).max()), z_scale_min)
        rel = alpha * float(np.abs(dz).max()) / scale
        if chord is not None and history and rel > 0.25 * history[-1] and rel > tol:
            chord = None  # contracting too slowly: back to Newton from the accepted point
            accepted = _WithJacobians(rd, grid, accepted)
        history.append(rel)
        defects.append(float(np.abs(accepted.D).max()) if accepted.D.size else 0.0)
        it = accepted
        # converged: the step is below the tolerance, or (with a contraction rate rho from the
        # last two steps) the predicted remaining error rho / (1 - rho) * rel is
        rho = rel / history[-2] if len(history) >= 2 and history[-2] > 0 else 1.0
        if rel <= tol or (rho < 0.5 and rho / (1.0 - rho) * rel <= tol):
            if it.nodes.zdot_z is None:  # Jacobians at the solution (for du_d/dt)
                it = _WithJacobians(rd, grid, it)
            return it, k, history, defects
        if k >= 6 and rel > 10.0 * history[-6] and rel > 1e-3:
            _FailNewton(it, None, dz, grid, monitor, history, context, "the iteration diverges")
    _FailNewton(it, None, dz, grid, monitor, history, context,
                f"no convergence to {tol:g} in {max_iterations} iterations")


def _FailNewton(it, trial, dz, grid, monitor, history, context, what):
    for cand in (trial, it):
        if cand is None:
            continue
        dec, smallest = monitor.Decoupling(cand, grid)
        if dec is not None:
            _RaiseDecoupling(dec, context)
        if smallest < math.sqrt(monitor.tol):
            # the iterate came close to a singular decoupling matrix: report that point
            best = None
            for times, ev in _Points(cand, grid):
                ratio = ev.sigma / monitor.sigma0
                j = int(np.argmin(ratio))
                if best is None or ratio[j] < best[2]:
                    best = (float(times[j]), ev.x[:, j].copy(), float(ratio[j]), False)
            _RaiseDecoupling(best, context)
    j = int(np.argmax(np.abs(dz).max(axis=0)))
    t = float(grid.times[j])
    x = it.nodes.x[:, j].copy()
    raise ConvergenceError(
        f"{context}: {what} (relative changes {_Fmt(history[-6:])}); the largest change is at "
        f"t = {t:.6g} s, state x = {_Fmt(x)}. Try continuation=<steps> or a longer move",
        history=history, time=t, state=x)


# --------------------------------------------------------------------------------------------
# equilibria, feedback, windows
# --------------------------------------------------------------------------------------------


def _RestStack(rd, y):
    Y = np.zeros((rd.max_order + 1, rd.num_inputs, 1))
    Y[0, :, 0] = y
    return Y


def _FindEquilibrium(rd, y, y_guess, z_guess, u_guess, context):
    """Equilibrium ``Phi(rest at y, z) = 0`` connected to ``z_guess`` (an equilibrium for the output
    ``y_guess``) by continuation in the output (damped Newton at each step); a direct Newton solve
    at ``y`` is taken instead when the straight segment to it consists of equilibria
    (:func:`_OnStraightBranch`: the continuation would end there too).  Returns ``(z,
    evaluation with Jacobians)``."""

    def solve(yt, z, u, final=True):
        Yt = _RestStack(rd, yt)
        ev = rd.Evaluate(Yt, z[:, None], jacobian=True, u_guess=u[:, None])
        tol = 1e-13 if final else 1e-9  # intermediate points only predict the next one
        for _ in range(60):
            res = ev.zdot[:, 0]
            scale = 1.0 + float(np.abs(z).max())
            if not (np.all(np.isfinite(res)) and np.all(np.isfinite(ev.zdot_z))):
                return None
            if float(np.abs(res).max()) <= tol * scale:
                break
            try:
                step = np.linalg.solve(ev.zdot_z[0], -res)
            except np.linalg.LinAlgError:
                return None
            if float(np.abs(step).max()) <= 1e-13 * scale:  # converged to round-off
                break
            alpha = 1.0
            for _ in range(20):
                zt = z + alpha * step
                evt = rd.Evaluate(Yt, zt[:, None], jacobian=True, u_guess=ev.u)
                nt = np.linalg.norm(evt.zdot)
                if np.isfinite(nt) and (nt <= (1 - 1e-4 * alpha) * np.linalg.norm(res)
                                        or nt <= 1e-13 * scale):
                    break
                alpha *= 0.5
            else:
                return None
            z, ev = zt, evt
            if alpha * float(np.abs(step).max()) <= 1e-15 * scale:
                break
        else:
            return None
        if not final or not getattr(rd, "jacobian_uses_u_guess", True):
            return z, ev  # an intermediate point, or Jacobians that do not depend on u_guess
        # Jacobian at the converged input (matters for the AutoDiff construction)
        return z, rd.Evaluate(Yt, z[:, None], jacobian=True, u_guess=ev.u)

    if np.size(z_guess) == 0:  # no zero dynamics: the equilibrium is fixed by y alone
        z0 = np.zeros(0)
        return z0, rd.Evaluate(_RestStack(rd, y), z0[:, None], jacobian=True,
                               u_guess=np.asarray(u_guess, dtype=float)[:, None])
    # Follow the branch of equilibria from y_guess to y (a direct Newton iteration could land on
    # another branch, e.g. a pendulum hanging down), with a secant predictor and step halving.
    y = np.asarray(y, dtype=float)
    y_guess = np.asarray(y_guess, dtype=float)
    z, u, s, ds = np.asarray(z_guess, dtype=float), np.asarray(u_guess, dtype=float), 0.0, 1.0 / 8
    dz_ds = None
    out = None
    if np.array_equal(y, y_guess):
        s = 1.0
        out = (z, None)
    else:  # a direct Newton solve, kept if the straight branch to it holds
        direct = solve(y, z, u)
        if direct is not None and _OnStraightBranch(rd, y, y_guess, z, direct[0], u):
            s = 1.0
            out = direct
    while s < 1.0:
        ds = min(ds, 1.0 - s)
        pred = z if dz_ds is None else z + ds * dz_ds
        res = solve(y_guess + (s + ds) * (y - y_guess), pred, u, final=s + ds >= 1.0)
        if res is None:
            ds *= 0.5
            if ds < 1e-4:
                out = None
                break
            continue
        z_new, ev = res
        dz_ds = (z_new - z) / ds
        z, u, s = z_new, ev.u[:, 0], s + ds
        out = res
        ds = min(2.0 * ds, 1.0 / 8)
    if out is not None and out[1] is None:
        out = solve(y, z, u)
    if out is None:
        raise ConvergenceError(
            f"{context}: no equilibrium of the zero dynamics found for y = {_Fmt(y)} (Newton from "
            "the start equilibrium failed)")
    return out


def _OnStraightBranch(rd, y, y_guess, z_guess, z, u, steps=8):
    """Whether the segment from the equilibrium ``z_guess`` (output ``y_guess``) to the
    equilibrium ``z`` (output ``y``) consists of equilibria, at the ``steps`` points the
    continuation of :func:`_FindEquilibrium` visits first (to its intermediate tolerance).

    Then that continuation, whose secant predictor is exact on a straight branch, would end at
    ``z`` too: one evaluation of all the points replaces its ``steps`` Newton solves (e.g. at
    rest the deflections are zero for every joint angle, so ``z`` is affine in ``y``)."""
    s = np.arange(1, steps) / steps
    Y = np.zeros((rd.max_order + 1, rd.num_inputs, s.size))
    Y[0] = y_guess[:, None] + s[None, :] * (y - y_guess)[:, None]
    Z = z_guess[:, None] + s[None, :] * (z - z_guess)[:, None]
    ev = rd.Evaluate(Y, Z, jacobian=False, u_guess=np.repeat(u[:, None], s.size, axis=1))
    res = np.abs(ev.zdot).max(axis=0)
    scale = 1.0 + np.abs(Z).max(axis=0)
    return bool(np.all(np.isfinite(res)) and np.all(res <= 1e-9 * scale))


def _Rates(A):
    ev = np.linalg.eigvals(A) if A.size else np.zeros(0, dtype=complex)
    re = ev.real
    tol = 1e-8 * max(1.0, np.linalg.norm(A, 2) if A.size else 1.0)
    lam_u = float(re[re > tol].min()) if np.any(re > tol) else np.inf
    mu_s = float((-re[re < -tol]).min()) if np.any(re < -tol) else np.inf
    return ev, lam_u, mu_s, ev[np.abs(re) <= tol]


def _MakeFeedback(feedback, x_eq, n, m):
    if feedback is None:
        return None, None
    if callable(feedback):
        def gamma(x):
            return np.column_stack([np.asarray(feedback(x[:, k]), dtype=float).reshape(m)
                                    for k in range(x.shape[1])])

        def gamma_x(x):
            K = x.shape[1]
            out = np.empty((K, m, n))
            for j in range(n):
                hx = 1e-6 * (1.0 + np.abs(x[j]))
                dx = np.zeros_like(x)
                dx[j] = hx
                out[:, :, j] = ((gamma(x + dx) - gamma(x - dx)) / (2 * hx)).T
            return out

        return (gamma, gamma_x), {"kind": "callable"}
    Kfb = np.asarray(feedback, dtype=float)
    if Kfb.shape != (m, n):
        raise ValueError(f"feedback: a gain K must have shape (m, n) = ({m}, {n}), got {Kfb.shape}")
    if not np.all(np.isfinite(Kfb)):
        raise ValueError("feedback: the gain must be finite")

    def gamma(x):
        return -Kfb @ (x - x_eq[:, None])

    def gamma_x(x):
        return np.broadcast_to(-Kfb, (x.shape[1], m, n))

    return (gamma, gamma_x), {"kind": "gain", "K": Kfb.tolist()}


def _Decay(x, u, x_a, x_b, u_a, u_b):
    dx = x - x_a[:, None]
    sx = max(float(np.abs(dx).max()), float(np.abs(x_b - x_a).max()), 1e-300)
    su = max(float(np.abs(u - u[:, :1]).max()), float(np.abs(u - u[:, -1:]).max()), 1e-300)
    dev_a = max(float(np.abs(x[:, 0] - x_a).max()) / sx, float(np.abs(u[:, 0] - u_a).max()) / su)
    dev_b = max(float(np.abs(x[:, -1] - x_b).max()) / sx, float(np.abs(u[:, -1] - u_b).max()) / su)
    return dev_a, dev_b


# --------------------------------------------------------------------------------------------
# the method
# --------------------------------------------------------------------------------------------


def ComputeNonlinearStableInverse(
    system,
    ref,
    *,
    method,
    report,
    u_port,
    y_port,
    context,
    window,
    tolerance,
    time_step,
    feedback=None,
    continuation="auto",
    max_iterations=30,
    reference_dynamics=None,
    decoupling_tolerance=1e-8,
    extend_window=True,
    solve_window=None,
    fast_path="auto",
    initial_guess=None,
) -> StableInverseResult:
    """Nonlinear stable inverse by ``method`` (``"min_energy"`` or ``"sweep"``); see the module
    docstring for the algorithms and the options.

    Registered as the methods ``"min_energy"`` and ``"sweep"`` of
    :func:`drake_stableinv.ComputeStableInverse`, which passes ``system`` .. ``time_step``; the
    options after them are its extra keyword arguments (an unknown one is a ``ValueError``).

    Parameters
    ----------
    system : pydrake.systems.framework.System
        Continuous-time system, control-affine in the inversion input (``xdot = f(x) + g(x) u``).
        Besides the reference dynamics built from it, its own ``CalcTimeDerivatives`` and output
        port check the result: a relative dynamics residual above 1e-6 or ``max |y - y_d|`` above
        1e-6 times the scale of the move is a ``ValueError``.
    ref : Reference
        The reference output ``y_d`` (:class:`~drake_stableinv.trajectories.Reference`), a
        rest-to-rest move on ``[t0, tf]``: its derivatives of order ``1 .. max(r) - 1`` must vanish
        at ``t0`` and ``tf``, and ``ref.y0`` must be the output at the start equilibrium.
    method : {"min_energy", "sweep"}
        ``"min_energy"``: the minimum-energy problem (OCD) (3.41)-(3.42) of Sec. 3.2 on a longer
        solve window, by Gauss-Newton (SQP) steps; ``"sweep"``: the two-point problem
        (2.29)-(2.30) with the boundary conditions (A.6)-(A.9) of Appendix A, by Newton steps.
    report : ZeroDynamicsReport
        Zero dynamics of the linearization at ``context``; it must be hyperbolic
        (``NotHyperbolicError`` otherwise) and its relative degree must be that of the reference
        dynamics.
    u_port, y_port : InputPort, OutputPort
        The inversion input ``u`` (``m`` components) and output ``y`` (``m`` components).
    context : Context or None
        The start equilibrium: state ``x_eq,a``, input ``u_eq,a`` and the values of any other
        input ports (``None``: the default context, unconnected inputs zero).  It must be an
        equilibrium (``|xdot| <= 1e-8`` relative), else ``ValueError``.
    window : (t_a, t_b) or None
        Returned time span [s]; it must contain ``[t0, tf]``.  ``None``: ``[t0 - ln(1/tolerance) /
        min Re(lambda_u), tf + ln(1/tolerance) / min |Re(lambda_s)|]`` with the slowest unstable
        rate of the zero dynamics at the start equilibrium and the slowest stable one at the end
        equilibrium (a side without such modes gets no preview; see ``extend_window``).  A user
        window on which the inverse has not decayed to ``tolerance`` raises ``PreviewWindowError``.
    tolerance : float
        In ``(0, 1)``.  Convergence tolerance of the iteration (relative change of ``z`` per
        step, or the remaining change predicted from the contraction rate) and the relative
        deviation of ``(x_d, u_d)`` from the equilibria allowed at both ends of the window.
    time_step : float or None
        Largest sample step [s] (each smooth segment of the reference is divided uniformly).
        ``None``: ``0.1 / max(2 pi / (tf - t0), |lambda|)`` over the eigenvalues ``lambda`` of
        the zero dynamics at both equilibria (module docstring).  Recorded as
        ``info["time_step"]``.
    feedback : (m, n) array_like, callable or None
        Pre-stabilizing feedback ``gamma(x)`` of Approach I (Sec. 4.1): a gain ``K`` for
        ``gamma(x) = -K (x - x_eq,a)``, or a callable of one state ``(n,)`` returning ``(m,)``
        (its Jacobian by central differences, step ``1e-6 (1 + |x_j|)``); a gain of another shape
        or with non-finite entries is a ``ValueError``.  ``"min_energy"`` then minimizes ``sum_k
        w_k |nu_k - nu_ref,k|^2`` with ``nu = u - gamma(x)`` instead of ``nu = u`` (module
        docstring); ``"sweep"`` computes the same inverse with or without it.  ``u_d`` is always
        the full input; ``info["nu_d"]`` is the ``PiecewisePolynomial`` ``nu_d = u_d - gamma(x_d)``
        (None without feedback) and ``info["feedback"]`` describes the feedback.  Default None.
    continuation : None, int or "auto"
        Continuation in the amplitude of the move: ``k`` steps solve the moves ``y0 + (j/k) (y_d -
        y0)``, ``j = 1 .. k`` (:class:`ScaledReference`), the first from a smoothstep blend of the
        two equilibria, the others from a secant prediction from the previous solutions (the last
        solution when the prediction has a singular decoupling matrix); the intermediate ones are
        solved to ``max(tolerance, 1e-4)``.  ``None`` or 1: no continuation.  ``"auto"``
        (default): 1 step, after a ``ConvergenceError`` 4, then 16 (the last error is raised).
        Anything else is a ``ValueError``.  Recorded as ``info["continuation_steps"]`` and
        ``info["iterations_per_step"]``.
    max_iterations : int
        Positive; the most Newton (Gauss-Newton) iterations per continuation step (default 30);
        ``ConvergenceError`` when they do not reach ``tolerance``.
    reference_dynamics : {"auto", "mechanical", "system"}, ReferenceDynamics or None
        Construction of the reference dynamics
        (:func:`~drake_stableinv.inversion.reference_dynamics.MakeReferenceDynamics`):
        ``"mechanical"`` (``MechanicalReferenceDynamics``: the system must provide the
        MechanicalModel methods), ``"system"`` (``SystemReferenceDynamics``, through the Drake
        system itself), ``"auto"`` (mechanical when available, else system), or a hand-made
        ``ReferenceDynamics`` used as is.  ``None`` (default): ``"system"`` for ``"min_energy"``,
        ``"auto"`` for ``"sweep"``.  Its ``name`` is recorded as ``info["reference_dynamics"]``.
    decoupling_tolerance : float
        In ``(0, 1)`` (default 1e-8).  A point of an iterate where the smallest singular value of
        the decoupling matrix ``beta`` (2.13) is below ``decoupling_tolerance`` times its value at
        the start equilibrium, or where its determinant has the other sign, raises
        ``RelativeDegreeError`` with the time and the state; so does a failed iteration that came
        below ``sqrt(decoupling_tolerance)``.  The smallest ratio on the solution is
        ``info["min_decoupling_ratio"]``.
    extend_window : bool
        With ``window=None``: when ``(x_d, u_d)`` has not decayed to ``tolerance`` at an end of the
        window, lengthen that side (by ``1.2 ln(deviation / tolerance)`` over the slowest unstable
        rate at the start / stable rate at the end, plus 5 % of that side's preview) and solve
        again, at most 5 windows in all (default True).  False: raise ``PreviewWindowError`` with
        the window needed instead.  No effect on a user window.
    solve_window : (T_a, T_b) or None
        ``"min_energy"`` only (``ValueError`` with ``"sweep"``): the window [s] of the optimization,
        which must contain the returned window.  ``None``: ``T_a = min(t_a, t0 - ln(1000 /
        tolerance) / min(lambda_u, |lambda_s|))`` with the slowest unstable and stable rates at
        the start equilibrium (``t0 - ln(1 / tolerance) / lambda_u`` in place of the second term
        without stable modes there) and the mirror image at the end, so that the boundary layers
        of the finite window have decayed on the returned window.  Recorded as
        ``info["solve_window"]`` (for ``"sweep"`` the window itself).
    fast_path : {"auto", "hooks", "symbolic", "none"}
        How the model is evaluated at many samples (module docstring of
        :mod:`~drake_stableinv.inversion.reference_dynamics`): the model's batch hooks, its
        equations compiled from ``Expression``, or per-sample AutoDiffXd; ``"auto"`` (default)
        the first available.  A requested path that is not available is a ``ValueError``; a
        hand-made ``reference_dynamics`` ignores it.  The path used is ``info["fast_path"]``.
    initial_guess : StableInverseResult or None
        Warm start (continuation in the duration): a previous result of this function for the
        same ``system``, ports and output, possibly of a move with another ``[t0, tf]`` and window.
        Its state ``x_d`` is mapped onto the new grid by affine time scaling: the old move
        ``[t0', tf']`` onto ``[t0, tf]``, the old tails ``[t_a', t0']`` and ``[tf', t_b']`` onto
        the new ones ``[t_a, t0]`` and ``[tf, t_b]`` (held constant beyond them, e.g. on a longer
        ``"min_energy"`` solve window); its internal coordinates ``z`` are the Newton starting
        iterate, solved in one step: ``continuation`` is then ignored and a failure is a
        ``ConvergenceError`` (retry without the guess for the amplitude continuation).  Not a
        ``StableInverseResult``, or samples of the wrong shape (``x_samples`` not ``(n, N)`` with
        ``N`` sample times, non-finite values, a reference without ``tf > t0``): ``ValueError``.
        Recorded as ``info["initial_guess"]`` (the old ``[t0', tf']`` [s], or None).
        Default None.

    Returns
    -------
    StableInverseResult
        ``info`` holds ``reference_dynamics``, ``fast_path``, ``time_step``, ``solve_window``,
        ``preview_time``, ``decay``, ``continuation_steps``, ``iterations_per_step``,
        ``defect_history``, ``collocation_defect``, ``output_residual``, ``start_equilibrium`` /
        ``end_equilibrium`` (``x``, ``u``), ``end_zero_dynamics_eigenvalues``,
        ``min_decoupling_ratio``, ``feedback`` and ``nu_d``.

    Raises
    ------
    NotHyperbolicError
        The zero dynamics has eigenvalues on the imaginary axis at the start or the end
        equilibrium.
    RelativeDegreeError
        The decoupling matrix is singular at the start equilibrium or becomes singular along
        the move (see ``decoupling_tolerance``), or the reference dynamics has another relative
        degree than the linearization.
    PreviewWindowError
        The inverse has not decayed to ``tolerance`` at the ends of a user window (or with
        ``extend_window=False``); the exception holds the window needed.
    ConvergenceError
        No end equilibrium found, or the iteration failed (singular linear problem, failed line
        search, divergence, ``max_iterations`` reached) with every continuation tried; it holds
        the time and state where the iteration failed.
    ValueError
        A bad option or argument, a context that is not an equilibrium or whose output is not
        ``ref.y0``, a reference not at rest at its ends, or a reference dynamics that disagrees
        with the system.
    """
    start = _time.perf_counter()
    if method not in ("min_energy", "sweep"):
        raise ValueError(f"unknown nonlinear method {method!r}")
    if not 0.0 < tolerance < 1.0:
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance}")
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise ValueError(f"max_iterations must be a positive int, got {max_iterations!r}")
    if not 0.0 < decoupling_tolerance < 1.0:
        raise ValueError(f"decoupling_tolerance must be in (0, 1), got {decoupling_tolerance}")
    if continuation is None:
        steps_list = [1]
    elif continuation == "auto":
        steps_list = [1, 4, 16]
    elif isinstance(continuation, int) and not isinstance(continuation, bool) and continuation >= 1:
        steps_list = [continuation]
    else:
        raise ValueError(f"continuation must be None, 'auto' or a positive int, got {continuation!r}")
    if solve_window is not None and method != "min_energy":
        raise ValueError("solve_window is an option of method 'min_energy' only")
    if initial_guess is not None:
        _CheckGuess(initial_guess, system.num_continuous_states())
        steps_list = [1]
    if reference_dynamics is None:
        reference_dynamics = "system" if method == "min_energy" else "auto"

    lin = report.linearization
    if not report.is_hyperbolic:
        bad = report.imaginary_axis_eigenvalues
        raise NotHyperbolicError(
            "the zero dynamics is not hyperbolic at the start equilibrium: eigenvalues "
            + ", ".join(f"{v.real:.6g}{v.imag:+.6g}j" for v in bad)
            + " lie on the imaginary axis (thesis Assumption 3)", bad)
    if np.linalg.norm(lin.f0) > 1e-8 * max(1.0, np.linalg.norm(lin.A @ lin.x0) + 1.0):
        raise ValueError(
            f"context is not an equilibrium: |xdot| = {np.linalg.norm(lin.f0):.3g}. The move must "
            "start at rest; set the context's state and input (e.g. the input that balances "
            "gravity) to an equilibrium")
    scale_y = max(1.0, float(np.max(np.abs(ref.y0))))
    if np.max(np.abs(ref.y0 - lin.y0)) > 1e-9 * scale_y:
        raise ValueError(
            f"y_d starts at {ref.y0.tolist()} but the output at the start equilibrium (context) is "
            f"{lin.y0.tolist()}; start the move where the system rests")

    rd = MakeReferenceDynamics(system, report, context, u_port, y_port, reference_dynamics,
                               fast_path)
    p = rd.max_order
    CheckRestToRest(ref, p)
    n, m, d = rd.state_size, rd.num_inputs, rd.num_states
    gamma, fb_info = _MakeFeedback(feedback, lin.x0, n, m)
    context_msg = f"method {method!r}"

    # Start equilibrium (from the context) and its zero dynamics.
    z_a = rd.Coordinates(lin.x0[:, None])[:, 0]
    ev_a = rd.Evaluate(_RestStack(rd, ref.y0), z_a[:, None], jacobian=True,
                       u_guess=lin.u0[:, None])
    u_err = float(np.abs(ev_a.u[:, 0] - lin.u0).max())
    if u_err > 1e-7 * (1.0 + float(np.abs(lin.u0).max())) or not np.all(np.isfinite(ev_a.zdot)):
        raise ValueError(
            f"the {rd.name} reference dynamics disagrees with the system at the start equilibrium: "
            f"it needs u = {_Fmt(ev_a.u[:, 0])} to hold it, the context's input is "
            f"{_Fmt(lin.u0)} (do the model's MassMatrix/BiasTerm/InputMatrix match its dynamics?)")
    A_a = ev_a.zdot_z[0]
    eig_a, lam_ua, mu_sa, _ = _Rates(A_a)
    if d and report.eigenvalues.size == d:
        dist = max(float(np.min(np.abs(report.eigenvalues - e))) for e in eig_a)
        if dist > 1e-6 * max(1.0, float(np.abs(report.eigenvalues).max())):
            raise ValueError(
                f"the {rd.name} reference dynamics has zero-dynamics eigenvalues "
                f"{np.round(eig_a, 6).tolist()} at the start equilibrium, the linearization of the "
                f"system {np.round(report.eigenvalues, 6).tolist()}: the model's methods disagree "
                "with its dynamics")
    sigma0 = float(ev_a.sigma[0])
    sign0 = float(ev_a.det_sign[0])
    if not sigma0 > 0:
        raise RelativeDegreeError("the decoupling matrix is singular at the start equilibrium")
    monitor = _Monitor(sigma0, sign0, decoupling_tolerance)
    C_s = SplitBoundaryRows(A_a, "unstable")

    # End equilibrium of the full move (windows are set from it).
    z_b, ev_b = _FindEquilibrium(rd, ref.yf, ref.y0, z_a, lin.u0, context_msg)
    _CheckEnd(ev_b, monitor, ref, context_msg, rd, z_a, z_b)
    eig_b, lam_ub, mu_sb, bad_b = _Rates(ev_b.zdot_z[0])
    if bad_b.size:
        raise NotHyperbolicError(
            "the zero dynamics is not hyperbolic at the end equilibrium (y = "
            f"{_Fmt(ref.yf)}): eigenvalues " + ", ".join(f"{v.real:.6g}{v.imag:+.6g}j" for v in bad_b)
            + " lie on the imaginary axis", bad_b)

    L = math.log(1.0 / tolerance)
    T_pre = L / lam_ua if np.isfinite(lam_ua) else 0.0
    T_post = L / mu_sb if np.isfinite(mu_sb) else 0.0
    user_window = window is not None
    if user_window:
        t_a, t_b = float(window[0]), float(window[1])
        if not (np.isfinite(t_a) and np.isfinite(t_b)) or t_a > ref.t0 or t_b < ref.tf:
            raise ValueError(f"window {window} must contain the move [t0, tf] = [{ref.t0}, {ref.tf}]")
    else:
        t_a, t_b = ref.t0 - T_pre, ref.tf + T_post
    speeds = [2.0 * np.pi / (ref.tf - ref.t0)]
    if d:
        speeds += [float(np.abs(eig_a).max()), float(np.abs(eig_b).max())]
    if time_step is None:
        # h * max(speed) = 0.1: relative error of u_d ~ 2e-7 .. 6e-7 on the benchmark systems
        # (Hermite-Simpson, error ~ (h * speed)^4); a finer step costs proportionally more
        time_step = min(_STEP_FACTOR / max(speeds), (ref.tf - ref.t0) / 50.0)
    if not (np.isfinite(time_step) and time_step > 0):
        raise ValueError(f"time_step must be positive, got {time_step}")

    def solve_windows(t_a, t_b):
        if method == "sweep":
            return t_a, t_b
        if solve_window is not None:
            Ta, Tb = float(solve_window[0]), float(solve_window[1])
            if Ta > t_a or Tb < t_b:
                raise ValueError(f"solve_window {solve_window} must contain the window "
                                 f"[{t_a}, {t_b}]")
            return Ta, Tb
        # boundary layers: stable modes at T_a (none without stable zeros), unstable ones at T_b
        Lm = L + math.log(1000.0)
        pre = Lm / min(lam_ua, mu_sa) if np.isfinite(mu_sa) else T_pre
        post = Lm / min(mu_sb, lam_ub) if np.isfinite(lam_ub) else T_post
        return min(t_a, ref.t0 - pre), max(t_b, ref.tf + post)

    info_common = {
        "reference_dynamics": rd.name,
        "fast_path": rd.fast_path,
        "time_step": float(time_step),
        "preview_time": (float(T_pre), float(T_post)),
        "feedback": fb_info,
        "start_equilibrium": {"x": lin.x0.tolist(), "u": lin.u0.tolist()},
        "end_zero_dynamics_eigenvalues": [[float(v.real), float(v.imag)] for v in
                                          np.sort_complex(eig_b)],
    }

    for _attempt in range(5):
        Ta, Tb = solve_windows(t_a, t_b)
        last_err = None
        guess = None
        if initial_guess is not None:
            guess = _GuessMap(initial_guess, rd, ref, (t_a, t_b))
        for steps in steps_list:
            try:
                sol = _SolveWithContinuation(
                    method, rd, ref, (Ta, Tb), (t_a, t_b), time_step, steps, z_a, (z_b, ev_b), lin,
                    C_s, monitor, gamma, tolerance, max_iterations, context_msg, guess)
                break
            except ConvergenceError as err:
                last_err = err
        else:
            tried = "" if len(steps_list) == 1 else f" (also tried {steps_list[1:]} continuation steps)"
            raise ConvergenceError(str(last_err) + tried, history=last_err.history,
                                   time=last_err.time, state=last_err.state) from last_err
        grid, it, iterations, history, defects, per_step, x_b, u_b, ia, ib = sol
        x = it.nodes.x[:, ia : ib + 1]
        u = it.nodes.u[:, ia : ib + 1].copy()
        u[:, -1] = it.left.u[:, ib]
        dev_a, dev_b = _Decay(x, u, lin.x0, x_b, lin.u0, u_b)
        if dev_a <= tolerance and dev_b <= tolerance:
            break
        new_a, new_b = t_a, t_b
        if dev_a > tolerance and np.isfinite(lam_ua):
            new_a = t_a - 1.2 * math.log(dev_a / tolerance) / lam_ua - 0.05 * (ref.t0 - t_a)
        if dev_b > tolerance and np.isfinite(mu_sb):
            new_b = t_b + 1.2 * math.log(dev_b / tolerance) / mu_sb + 0.05 * (t_b - ref.tf)
        if user_window or not extend_window:
            raise PreviewWindowError(
                f"the stable inverse has not decayed to the tolerance {tolerance:g} at the window "
                f"ends: relative deviation {dev_a:.3g} at t_a = {t_a:g} s and {dev_b:.3g} at "
                f"t_b = {t_b:g} s. A window of at least [{new_a:.6g}, {new_b:.6g}] s is needed",
                (new_a, new_b))
        t_a, t_b = new_a, new_b
    else:  # pragma: no cover
        raise PreviewWindowError("could not find a window long enough", (t_a, t_b))

    result = _Assemble(system, context, u_port, y_port, rd, grid, it, ia, ib, gamma, ref,
                       report, method)
    result.iterations = iterations
    result.history = history
    result.info.update(info_common)
    result.info.update({
        "solve_window": (float(grid.times[0]), float(grid.times[-1])),
        "decay": (float(dev_a), float(dev_b)),
        "continuation_steps": len(per_step),
        "iterations_per_step": per_step,
        "defect_history": defects,
        "end_equilibrium": {"x": x_b.tolist(), "u": u_b.tolist()},
        "initial_guess": None if initial_guess is None else [
            float(initial_guess.reference.t0), float(initial_guess.reference.tf)],
    })
    _, smallest = monitor.Decoupling(it, grid)
    result.info["min_decoupling_ratio"] = float(smallest)
    result.runtime_s = _time.perf_counter() - start
    return result


def _Blend(times, ref, z_a, z_b):
    """Initial guess: ``z_a`` before the move, ``z_b`` after, a smoothstep in between."""
    tau = np.clip((times - ref.t0) / (ref.tf - ref.t0), 0.0, 1.0)
    s = tau * tau * (3.0 - 2.0 * tau)
    return z_a[:, None] + s[None, :] * (z_b - z_a)[:, None]


def _CheckEnd(ev_b, monitor, ref, context, rd, z_a, z_b):
    """The end equilibrium must have a regular decoupling matrix of the start's sign; if not,
    name the first singular point along the move (on the initial guess)."""
    ratio = float(ev_b.sigma[0]) / monitor.sigma0
    flipped = bool(ev_b.det_sign[0] != monitor.sign0)
    if ratio >= monitor.tol and not flipped:
        return
    times = np.linspace(ref.t0, ref.tf, 2001)
    ev = rd.Evaluate(ref.Derivatives(times, rd.max_order), _Blend(times, ref, z_a, z_b))
    bad = ~(ev.sigma / monitor.sigma0 >= monitor.tol) | (ev.det_sign != monitor.sign0)
    if np.any(bad):
        k = int(np.argmax(bad))
        if k > 0 and ev.sigma[k - 1] < ev.sigma[k]:
            k -= 1  # the sample nearer to the singular point
        _RaiseDecoupling((float(times[k]), ev.x[:, k].copy(), float(ev.sigma[k] / monitor.sigma0),
                          bool(np.any(ev.det_sign[: k + 2] != monitor.sign0))), context)
    _RaiseDecoupling((float(ref.tf), ev_b.x[:, 0].copy(), ratio, flipped),
                     context + " (at the end equilibrium)")


def _CheckGuess(guess, n):
    """Validate the ``initial_guess`` option (``ValueError`` naming it)."""
    if not isinstance(guess, StableInverseResult):
        raise ValueError("initial_guess must be a StableInverseResult (a previous inverse of the "
                         f"same system and output), got {type(guess).__name__}")
    times = np.asarray(guess.times, dtype=float)
    x = np.asarray(guess.x_samples, dtype=float)
    if times.ndim != 1 or times.size < 2 or x.shape != (n, times.size):
        raise ValueError(
            f"initial_guess has x_samples of shape {np.shape(guess.x_samples)} and "
            f"{np.size(guess.times)} sample times; the system has {n} states, so (n, N) = "
            f"({n}, N) with N >= 2 sample times is needed (a result of another system?)")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(x)) and np.all(np.diff(times) > 0)):
        raise ValueError("initial_guess has non-finite samples or non-increasing sample times")
    ref = guess.reference
    t0, tf = getattr(ref, "t0", None), getattr(ref, "tf", None)
    if t0 is None or tf is None or not (np.isfinite(t0) and np.isfinite(tf) and tf > t0):
        raise ValueError("initial_guess must have a reference with a move [t0, tf], tf > t0")


def _GuessMap(guess, rd, ref, ret_win):
    """``times -> z``: the internal coordinates of the previous inverse ``guess`` at the times
    mapped affinely (move onto move, tails onto tails, clamped to its window)."""
    o0, of = float(guess.reference.t0), float(guess.reference.tf)
    w0, w1 = float(guess.times[0]), float(guess.times[-1])
    t_a, t_b = ret_win
    t0, tf = ref.t0, ref.tf

    def mapped(t):
        s = o0 + (t - t0) * ((of - o0) / (tf - t0))
        pre, post = t < t0, t > tf
        if t0 > t_a:
            s = np.where(pre, w0 + (t - t_a) * ((o0 - w0) / (t0 - t_a)), s)
        if t_b > tf:
            s = np.where(post, of + (t - tf) * ((w1 - of) / (t_b - tf)), s)
        return np.clip(s, w0, w1)

    def z_of(times):
        s = mapped(np.asarray(times, dtype=float))
        x = np.asarray(guess.x_d.vector_values(s), dtype=float)
        return rd.Coordinates(x)

    return z_of


def _SolveWithContinuation(method, rd, ref, solve_win, ret_win, time_step, steps, z_a, end,
                           lin, C_s, monitor, gamma, tol, max_iterations, context, guess=None):
    t_a, t_b = ret_win
    extra = np.array([t_a, t_b]) if method == "min_energy" else np.zeros(0)
    iterations, history, defects, per_step = 0, [], [], []
    z = None
    z_b, y_b, u_b = z_a, ref.y0, lin.u0
    for j in range(1, steps + 1):
        s = j / steps
        ref_s = ref if j == steps else ScaledReference(ref, s)
        grid = _MakeGrid(ref_s, solve_win, extra, time_step, rd.max_order)
        if j == steps:  # the end equilibrium of the full move, found (and checked) before
            z_b, ev_b = end
        else:
            z_prev = z_b
            z_b, ev_b = _FindEquilibrium(rd, ref_s.yf, y_b, z_b, u_b, context)
            y_b = ref_s.yf
            _CheckEnd(ev_b, monitor, ref_s, context, rd, z_prev, z_b)
        u_b = ev_b.u[:, 0]
        x_b = ev_b.x[:, 0]
        if z is None and guess is not None:
            z = guess(grid.times)  # warm start (steps == 1)
        elif z is None:
            z = _Blend(grid.times, ref, z_a, z_b)
            z_last = np.repeat(z_a[:, None], z.shape[1], axis=1)  # the solution for s = 0
        else:  # secant predictor in the amplitude
            pred = 2.0 * z - z_last
            if monitor.Bad(_Evaluate(rd, grid, pred, False), grid):
                pred = z  # the secant overshoots into a singular region: restart from the last solution
            z, z_last = pred, z
        cost = None
        C_u = SplitBoundaryRows(ev_b.zdot_z[0], "stable")
        if method == "sweep":
            bc = (C_s, z_a, C_u, z_b)
        else:
            bc = (C_s, C_u)  # only to parameterize the boundary layers (min_energy.py)
            N = grid.times.size
            w = np.empty(N)
            w[0], w[-1] = grid.h[0] / 2, grid.h[-1] / 2
            w[1:-1] = 0.5 * (grid.h[:-1] + grid.h[1:])
            x_a = lin.x0
            nu_a = lin.u0 if gamma is None else lin.u0 - gamma[0](x_a[:, None])[:, 0]
            nu_b = u_b if gamma is None else u_b - gamma[0](x_b[:, None])[:, 0]
            t_mid = 0.5 * (ref.t0 + ref.tf)
            nu_ref = np.where(grid.times[None, :] < t_mid, nu_a[:, None], nu_b[:, None])
            # normalize: the weights only scale the problem
            u_scale = max(float(np.abs(nu_b - nu_a).max()), 1e-3 * (1.0 + float(np.abs(nu_a).max())))
            w = w / ((grid.times[-1] - grid.times[0]) * u_scale**2)
            cost = _Cost(w, nu_ref, gamma, rd.StateJacobian())
        if rd.num_states == 0:
            it = _Evaluate(rd, grid, z, True)
            k, hist, dfs = 0, [], []
        else:
            # intermediate continuation steps need not be solved to the final tolerance
            tol_j = tol if j == steps else max(tol, 1e-4)
            it, k, hist, dfs = _Newton(method, rd, grid, z, z_ref=z_a, bc=bc, cost=cost, tol=tol_j,
                                       max_iterations=max_iterations, monitor=monitor,
                                       context=context + (f" (continuation step {j}/{steps})"
                                                          if steps > 1 else ""))
        z = it.z
        iterations += k
        history += hist
        defects += dfs
        per_step.append(k)
    ia = int(np.searchsorted(grid.times, t_a - 1e-12 * max(1.0, abs(t_a))))
    ib = int(np.searchsorted(grid.times, t_b + 1e-12 * max(1.0, abs(t_b)))) - 1
    return grid, it, iterations, history, defects, per_step, x_b, u_b, ia, ib


def _Assemble(system, context, u_port, y_port, rd, grid, it, ia, ib, gamma, ref, report, method):
    p = rd.max_order
    m = rd.num_inputs
    sl = slice(ia, ib + 1)
    times = grid.times[sl]
    K = times.size
    x = it.nodes.x[:, sl]
    uR = it.nodes.u[:, sl]
    uL = it.left.u[:, sl]
    u = uR.copy()
    u[:, -1] = uL[:, -1]

    def rates(ev, Y):
        Yd = Y[1:, :, sl]  # orders 1..p+1 in slots 0..p
        xdot = rd.StateRate(Yd, ev.zdot[:, sl])
        flat = Yd.reshape((p + 1) * m, K)
        udot = (np.einsum("kab,bk->ak", ev.u_Y[sl], flat)
                + np.einsum("kab,bk->ak", ev.u_z[sl], ev.zdot[:, sl]))
        return xdot, udot

    xdR, udR = rates(it.nodes, grid.Yn)
    xdL, udL = rates(it.left, grid.YL)
    segs = sorted({ia, ib} | {s for s in grid.seg if ia <= s <= ib})
    segs = [s - ia for s in segs]

    def pp(values_r, values_l, dR, dL):
        pieces = []
        for a, b in zip(segs[:-1], segs[1:], strict=True):
            v = values_r[:, a : b + 1].copy()
            v[:, -1] = values_l[:, b]
            pieces.append((times[a : b + 1], v, dL[:, a : b + 1], dR[:, a : b + 1]))
        return HermiteFromSamples(pieces)

    x_d = pp(x, x, xdR, xdL)
    u_d = pp(uR, uL, udR, udL)
    info = {}
    if gamma is not None:
        gR = gamma[0](x)
        gx = gamma[1](x)
        nuR, nuL = uR - gR, uL - gR
        nudR = udR - np.einsum("kab,bk->ak", gx, xdR)
        nudL = udL - np.einsum("kab,bk->ak", gx, xdL)
        info["nu_d"] = pp(nuR, nuL, nudR, nudL)
    else:
        info["nu_d"] = None

    # Independent checks through the Drake system on (a subsample of) the nodes: the plant's
    # xdot at (x_d, u_d) against the derivative of x_d, and its output against y_d.
    checker = DrakeEvaluator(system, context, u_port, y_port)
    sub = np.unique(np.linspace(0, K - 1, min(K, 64)).astype(int))
    idx = np.arange(K) if checker.has_batch else sub
    fx = checker.Derivatives(x[:, idx], uR[:, idx])
    xdot_scale = max(float(np.abs(xdR).max()), 1e-300)
    dyn = float(np.abs(fx - xdR[:, idx]).max()) / xdot_scale
    idy = np.arange(K) if checker.has_output_batch else sub
    y = checker.Output(x[:, idy], uR[:, idy])
    y_res = float(np.abs(y - grid.Yn[0][:, sl][:, idy]).max())
    y_scale = 1.0 + float(np.abs(ref.yf - ref.y0).max()) + float(np.abs(ref.y0).max())
    if y_res > 1e-6 * y_scale:
        raise ValueError(
            f"the {rd.name} reference dynamics does not reproduce the system's output: max |y - "
            f"y_d| = {y_res:.3g} on the inverse. "
            + ("The 'system' construction needs outputs whose first r_i - 1 derivatives are linear "
               "in the state (e.g. y = C q of a mechanical system)" if rd.name == "system" else
               "Does OutputMatrix() match the output port?"))
    cons = max(float(np.max(it.nodes.consistency)), float(np.max(it.mid.consistency)))
    if cons > 1e-6 * (1.0 + float(np.abs(grid.Yn[1 : p + 1]).max())):
        raise ValueError(
            "the output derivatives y_i^(k), k < r_i, are not linear in the state along the inverse "
            f"(residual {cons:.3g}); the 'system' reference dynamics does not apply. Use a "
            "MechanicalModel (reference_dynamics='mechanical') or a hand-made ReferenceDynamics")
    if dyn > 1e-6:
        raise ValueError(
            f"the {rd.name} reference dynamics disagrees with the system's dynamics along the "
            f"inverse (relative residual {dyn:.3g})")
    info["collocation_defect"] = float(np.abs(it.D).max()) if it.D.size else 0.0
    info["output_residual"] = y_res
    return StableInverseResult(
        u_d=u_d,
        x_d=x_d,
        window=(float(times[0]), float(times[-1])),
        method=method,
        iterations=0,
        history=[],
        residual=dyn,
        times=times.copy(),
        x_samples=x.copy(),
        u_samples=u,
        reference=ref,
        zero_dynamics=report,
        info=info,
    )


def _Check(options):
    unknown = set(options) - _OPTIONS
    if unknown:
        raise ValueError(
            f"unknown options {sorted(unknown)}; valid options of the nonlinear methods: "
            f"{sorted(_OPTIONS)}")


@RegisterMethod("min_energy")
def _MinEnergyMethod(system, ref, *, report, u_port, y_port, context, window, tolerance,
                     time_step, **options):
    _Check(options)
    return ComputeNonlinearStableInverse(
        system, ref, method="min_energy", report=report, u_port=u_port, y_port=y_port,
        context=context, window=window, tolerance=tolerance, time_step=time_step, **options)


@RegisterMethod("sweep")
def _SweepMethod(system, ref, *, report, u_port, y_port, context, window, tolerance, time_step,
                 **options):
    _Check(options)
    return ComputeNonlinearStableInverse(
        system, ref, method="sweep", report=report, u_port=u_port, y_port=y_port,
        context=context, window=window, tolerance=tolerance, time_step=time_step, **options)
