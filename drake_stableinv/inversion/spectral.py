"""hp collocation of the reference dynamics: Legendre-Gauss-Lobatto nodes, degree per interval.

The option ``discretization="hp"`` of the ``"sweep"`` method.  The collocated span (between the
junctions of the closed-form tails, :mod:`drake_stableinv.inversion.tails`) is divided into
intervals ``[a_i, b_i]`` (the breaks of the reference among their ends); on each, ``z`` is the
polynomial of degree ``p_i`` through its values at the ``p_i + 1`` Legendre-Gauss-Lobatto nodes
``t_ij = a_i + (b_i - a_i) (1 + tau_j) / 2``, and the reference dynamics (2.29) holds at every
node in the integral form of the Lobatto IIIA method::

    z_ij - z_i0 = (b_i - a_i) / 2  sum_k A_jk Phi(Y_d(t_ik), z_ik),   j = 1 .. p_i,

``A_jk = int_-1^tau_j l_k`` (``l_k`` the Lagrange polynomials of the nodes), the last node of an
interval the first of the next (``z`` continuous; at a break of the reference the one-sided
values of ``Y_d`` on each side).  With ``p_i = 2`` this is Hermite-Simpson collocation; in general
its order is ``2 p_i`` at the interval ends and ``p_i + 1`` in between, and on an interval where
the solution is analytic its error falls exponentially with ``p_i``.  With the boundary conditions
(A.6)-(A.9) at the ends, each Newton step is one sparse LU solve of a block-banded matrix (blocks
of ``p_i d`` rows, ``(p_i + 1) d`` columns): O(nodes).

The degrees follow a spectral error estimate (:func:`_Estimates`): the Legendre coefficients
``a_k`` of ``z``, ``x = X(Y, z)`` and ``u = U(Y, z)`` on each interval (from the nodal values,
relative to their excursions) decay like ``rho^-k`` where the interval resolves the solution; the
estimate is ``max(|a_(p-1)|, |a_p|)`` and the decay rate is fitted to the upper half of the
coefficients.  An interval whose estimate is above ``_MARGIN`` times the tolerance gets the degree
the rate predicts; if that is above ``_P_MAX`` (or the coefficients do not decay) it is split in
two, each of about half that degree.  Intervals far below it get a lower degree (once, on the
first pass).  The first partition follows the time scales excited (the eigenvalues of the zero
dynamics: in the move all of them, in the tails those whose closed-form amplitude is not
negligible there).

The driver (:func:`_SolveHP`) is that of the Hermite-Simpson engine with closed-form tails
(:func:`drake_stableinv.inversion.adaptive._SolveWithTails`): the move alone first (its starting
iterate from a Hermite-Simpson solve on ``[t0, tf]`` at the tolerance ``max(tolerance, 1e-4)``,
which brings the amplitude continuation), then lengthened to the junctions the closed forms
predict, each time from the previous solution continued by the closed form.
"""

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from types import SimpleNamespace

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from numpy.polynomial import legendre as _leg

from drake_stableinv.exceptions import ConvergenceError
from drake_stableinv.inversion.mesh import _InterpolateZ
from drake_stableinv.inversion.newton import _Fmt, _RaiseDecoupling
from drake_stableinv.inversion.sweep import SplitBoundaryRows
from drake_stableinv.inversion.tails import (
    _JunctionDistance,
    _MakeTail,
)

__all__ = []

#: Lowest and highest degree of an interval.
_P_MIN, _P_MAX = 3, 28
#: The first degree of every interval.
_P_START = 14
#: ``H |lambda|`` of the first partition (``lambda`` the fastest excited eigenvalue).
_SPAN = 10.0
#: The spectral estimate of an interval is kept below this fraction of the tolerance.
_MARGIN = 0.05
#: Refinement passes after the first solve on a span.
_MAX_PASSES = 8
#: An estimate above this many tolerances after the refinements is a ConvergenceError.
_ACCEPT = 10.0
#: Lengthenings of the collocated span.
_MAX_EXTENSIONS = 4


@lru_cache(maxsize=64)
def _LGL(p):
    """``(tau (p+1,), A (p+1, p+1), T (p+1, p+1))``: the Legendre-Gauss-Lobatto nodes on [-1, 1],
    the integration matrix ``A_jk = int_-1^tau_j l_k`` and the map ``T`` from nodal values to
    Legendre coefficients."""
    c = np.zeros(p + 1)
    c[p] = 1.0
    inner = np.sort(np.real(_leg.legroots(_leg.legder(c)))) if p >= 2 else np.zeros(0)
    tau = np.concatenate([[-1.0], inner, [1.0]])
    T = np.linalg.inv(_leg.legvander(tau, p))  # coefficients = T @ values
    A = np.column_stack([_leg.legval(tau, _leg.legint(T[:, k], lbnd=-1.0)) for k in range(p + 1)])
    for a in (tau, A, T):
        a.setflags(write=False)
    return tau, A, T


@dataclass
class _HPGrid:
    """Intervals, degrees and nodes of an hp grid, with the reference derivatives at the
    evaluation points (every node of every interval: the shared ends once per side)."""

    breaks: np.ndarray  # (M+1,) interval ends
    degrees: np.ndarray  # (M,) ints
    start: np.ndarray  # (M,) global index of the first node of each interval
    times: np.ndarray  # (N,) the distinct nodes
    first: np.ndarray  # (M,) index of the first evaluation point of each interval
    eval_node: np.ndarray  # (K,) global node of each evaluation point
    eval_times: np.ndarray  # (K,)
    Y: np.ndarray  # (p+1, m, K) reference derivatives (one-sided at the interval ends)


def _MakeHPGrid(ref, breaks, degrees, order):
    """The grid of the intervals ``breaks`` (increasing) of ``degrees``; ``order`` the highest
    reference derivative the reference dynamics uses."""
    breaks = np.asarray(breaks, dtype=float)
    degrees = np.asarray(degrees, dtype=int)
    M = degrees.size
    start = np.concatenate([[0], np.cumsum(degrees)[:-1]]).astype(int)
    first = np.concatenate([[0], np.cumsum(degrees + 1)[:-1]]).astype(int)
    times = [np.array([breaks[0]])]
    eval_node, eval_times = [], []
    for i in range(M):
        a, b, p = breaks[i], breaks[i + 1], int(degrees[i])
        tau = _LGL(p)[0]
        t = a + (b - a) * (1.0 + tau) / 2.0
        t[0], t[-1] = a, b
        times.append(t[1:])
        eval_node.append(start[i] + np.arange(p + 1))
        eval_times.append(t)
    times = np.concatenate(times)
    eval_node = np.concatenate(eval_node)
    eval_times = np.concatenate(eval_times)
    Y = ref.Derivatives(eval_times, order)
    # the last node of an interval that ends at a break of the reference: the left limit
    ref_breaks = np.unique(np.concatenate([np.asarray(ref.breaks(), dtype=float),
                                           [ref.t0, ref.tf]]))
    last = first + degrees
    for i in range(M):
        b = breaks[i + 1]
        if np.any(np.abs(ref_breaks - b) <= 1e-12 * max(1.0, abs(b))):
            eps = 1e-11 * max(1.0, abs(b), ref.tf - ref.t0)
            Y[:, :, last[i]] = ref.Derivatives(np.array([b - eps]), order)[:, :, 0]
    return _HPGrid(breaks, degrees, start, times, first, eval_node, eval_times, Y)


def _Groups(grid):
    """``{p: intervals of degree p}``."""
    out = {}
    for i, p in enumerate(grid.degrees):
        out.setdefault(int(p), []).append(i)
    return {p: np.array(v) for p, v in out.items()}


def _Defects(grid, z, zdot):
    """The collocation residuals, ``(K_rows,)`` in the row order of :func:`_Jacobian` (without
    the boundary rows)."""
    d = z.shape[0]
    total = int(grid.degrees.sum())
    out = np.empty((total, d))
    for p, idx in _Groups(grid).items():
        _, A, _ = _LGL(p)
        H = (grid.breaks[idx + 1] - grid.breaks[idx])
        G = grid.start[idx][:, None] + np.arange(p + 1)[None, :]  # (n, p+1) nodes
        E = grid.first[idx][:, None] + np.arange(p + 1)[None, :]  # evaluation points
        Zg = z[:, G]  # (d, n, p+1)
        Fg = zdot[:, E]
        R = Zg[:, :, 1:] - Zg[:, :, :1] - (H / 2.0)[None, :, None] * np.einsum(
            "dnk,jk->dnj", Fg, A[1:])
        rows = grid.start[idx][:, None] + np.arange(p)[None, :]  # (n, p)
        out[rows.ravel()] = R.transpose(1, 2, 0).reshape(-1, d)
    return out.ravel()


def _Jacobian(grid, J, C_s, C_u):
    """The sparse Newton matrix ``[C_s; dR/dz; C_u]`` (CSR, built row by row without sorting)
    for the node Jacobians ``J (K, d, d)`` of ``Phi`` at the evaluation points."""
    d = J.shape[1]
    N = grid.times.size
    ns, nu = C_s.shape[0], C_u.shape[0]
    size = d * N
    # rows: [C_s (ns); interval i, node j = 1..p_i, component a; C_u (nu)], each interval row
    # with the (p_i + 1) d columns of its nodes, in increasing order
    row_nnz = np.empty(size, dtype=np.int64)
    row_nnz[:ns] = d
    row_nnz[size - nu:] = d
    row_nnz[ns : size - nu] = np.repeat((grid.degrees + 1) * d, grid.degrees * d)
    indptr = np.concatenate([[0], np.cumsum(row_nnz)])
    data = np.empty(indptr[-1])
    indices = np.empty(indptr[-1], dtype=np.int32)
    if ns:
        data[: ns * d] = C_s.ravel()
        indices[: ns * d] = np.tile(np.arange(d), ns)
    if nu:
        data[indptr[size - nu]:] = C_u.ravel()
        indices[indptr[size - nu]:] = d * (N - 1) + np.tile(np.arange(d), nu)
    eye = np.eye(d)
    for p, idx in _Groups(grid).items():
        _, A, _ = _LGL(p)
        H = (grid.breaks[idx + 1] - grid.breaks[idx])
        E = grid.first[idx][:, None] + np.arange(p + 1)[None, :]
        B = -(H / 2.0)[:, None, None, None, None] * np.einsum("jk,nkab->njakb", A[1:], J[E])
        for j in range(p):
            B[:, j, :, j + 1, :] += eye
        B[:, :, :, 0, :] -= eye
        w = (p + 1) * d  # nonzeros per row
        first_row = ns + d * grid.start[idx]  # (n,)
        offs = indptr[first_row]  # each interval's rows are consecutive
        pos = offs[:, None] + np.arange(p * d * w)[None, :]
        data[pos.ravel()] = B.ravel()
        cols = d * grid.start[idx][:, None] + np.arange(w)[None, :]  # (n, w)
        indices[pos.ravel()] = np.broadcast_to(cols[:, None, :], (idx.size, p * d, w)).ravel()
    return scipy.sparse.csr_matrix((data, indices, indptr), shape=(size, size))


class _Factor:
    """The sparse LU of a Newton matrix (SuperLU of its transpose, which is the CSR matrix read
    as CSC: no conversion), solving with the matrix itself."""

    def __init__(self, mat):
        # the natural order keeps the fill in the blocks (measured faster than COLAMD here)
        self._lu = scipy.sparse.linalg.splu(scipy.sparse.csc_matrix(
            (mat.data, mat.indices, mat.indptr), shape=mat.shape), permc_spec="NATURAL")

    def Solve(self, rhs):
        """``mat^-1 rhs``."""
        return self._lu.solve(rhs, trans="T")


@dataclass
class _HPIterate:
    """An iterate ``z (d, N)`` on an hp grid, the reference dynamics at its evaluation points and
    its residual."""

    z: np.ndarray
    ev: object  # ReferenceEvaluation at grid.eval_times
    F: np.ndarray  # the residual [r_s; R; r_u]


def _EvaluateHP(rd, grid, z, bc, jacobian, guess=None):
    """The iterate ``z`` evaluated (``bc = (C_s, z_a, C_u, z_b)``)."""
    C_s, z_a, C_u, z_b = bc
    ev = rd.Evaluate(grid.Y, z[:, grid.eval_node], jacobian=jacobian,
                     u_guess=None if guess is None else guess.ev.u)
    F = np.concatenate([C_s @ (z[:, 0] - z_a), _Defects(grid, z, ev.zdot),
                        C_u @ (z[:, -1] - z_b)])
    return _HPIterate(z, ev, F)


def _Bad(it, monitor):
    """``(kind, index)`` of the first bad evaluation point (non-finite, singular decoupling
    matrix), or None."""
    ev = it.ev
    fin = np.all(np.isfinite(ev.zdot), axis=0) & np.all(np.isfinite(ev.u), axis=0)
    if not np.all(fin):
        return "finite", int(np.argmin(fin))
    ratio = ev.sigma / monitor.sigma0
    bad = ~(ratio >= monitor.tol) | (ev.det_sign != monitor.sign0)
    if np.any(bad):
        return "decoupling", int(np.argmax(bad))
    if ev.chart is not None and not np.all(ev.chart >= monitor.tol):
        return "chart", int(np.argmax(~(ev.chart >= monitor.tol)))
    return None


def _Raise(it, grid, monitor, context, where):
    """Raise for a bad iterate (decoupling: ``RelativeDegreeError``; else ConvergenceError)."""
    kind, k = where
    t = float(grid.eval_times[k])
    x = it.ev.x[:, k].copy()
    if kind == "decoupling":
        ratio = float(it.ev.sigma[k] / monitor.sigma0)
        _RaiseDecoupling((t, x, ratio, bool(it.ev.det_sign[k] != monitor.sign0)), context)
    what = "non-finite values" if kind == "finite" else "a failed coordinate map"
    raise ConvergenceError(f"{context}: the iterate has {what} at t = {t:.6g} s, state x = "
                           f"{_Fmt(x)}", time=t, state=x)


def _NewtonHP(problem, grid, z, bc, tol):
    """Newton iterations on the hp collocation from ``z``: ``(iterate, iterations, history)``
    (the iterate's Jacobians None after a chord step)."""
    rd, monitor, opts = problem.rd, problem.monitor, problem.options
    context = problem.context + " (hp collocation)"
    it = _EvaluateHP(rd, grid, z, bc, True)
    bad = _Bad(it, monitor)
    if bad is not None:
        _Raise(it, grid, monitor, context + " (initial guess)", bad)
    z_ref = problem.start.z
    scale_min = 1e-14 * (1.0 + float(np.abs(z).max()))
    history = []
    d = z.shape[0]
    chord = None  # a kept factorization (the quadratic regime): values-only steps
    for k in range(1, opts.max_iterations + 1):
        fac = chord
        if fac is None:
            try:
                fac = _Factor(_Jacobian(grid, it.ev.zdot_z, bc[0], bc[2]))
            except RuntimeError:  # exactly singular
                j = int(np.argmax(np.abs(it.F)))
                raise ConvergenceError(
                    f"{context}: the linearized problem of iteration {k} is singular",
                    history=history,
                    time=float(grid.times[min(j // max(d, 1), grid.times.size - 1)])) from None
        dz = fac.Solve(-it.F).reshape(-1, d).T
        if not np.all(np.isfinite(dz)):
            raise ConvergenceError(f"{context}: the Newton step of iteration {k} is not finite",
                                   history=history)
        if chord is None:
            pred = float(np.abs(dz).max()) / max(float(np.abs(it.z - z_ref[:, None]).max()),
                                                 scale_min)
            if pred < 1e-2:
                chord = fac
        merit0 = 0.5 * float(it.F @ it.F)
        alpha, accepted = 1.0, None
        for _ in range(1 if chord is not None else 14):
            trial = _EvaluateHP(rd, grid, it.z + alpha * dz, bc, chord is None, guess=it)
            if _Bad(trial, monitor) is None:
                merit = 0.5 * float(trial.F @ trial.F)
                floor = (1e-13 * (1.0 + float(np.abs(trial.z).max()))) ** 2 * trial.z.size
                if np.isfinite(merit) and (merit <= (1.0 - 2e-4 * alpha) * merit0
                                           or merit <= floor):
                    accepted = trial
                    break
            alpha *= 0.5
        if accepted is None and chord is not None:  # back to Newton steps
            chord = None
            if it.ev.zdot_z is None:
                it = _EvaluateHP(rd, grid, it.z, bc, True, guess=it)
            continue
        if accepted is None:
            j = int(np.argmax(np.abs(dz).max(axis=0)))
            raise ConvergenceError(
                f"{context}: the line search of iteration {k} failed; the largest change is at "
                f"t = {grid.times[j]:.6g} s. Try continuation=<steps> or the default "
                "discretization", history=history, time=float(grid.times[j]),
                state=it.ev.x[:, 0].copy())
        scale = max(float(np.abs(accepted.z - z_ref[:, None]).max()), scale_min)
        rel = alpha * float(np.abs(dz).max()) / scale
        if chord is not None and history and rel > 0.25 * history[-1] and rel > tol:
            chord = None  # contracting too slowly
        history.append(rel)
        it = accepted
        if chord is None and it.ev.zdot_z is None:
            it = _EvaluateHP(rd, grid, it.z, bc, True, guess=it)
        rho = rel / history[-2] if len(history) >= 2 and history[-2] > 0 else 1.0
        if rel <= tol or (rho < 0.5 and rho / (1.0 - rho) * rel <= tol):
            return it, k, history  # (the Jacobians of a chord step's iterate are not needed)
    raise ConvergenceError(
        f"{context}: no convergence to {tol:g} in {opts.max_iterations} iterations (relative "
        f"changes {_Fmt(history[-6:])})", history=history)


# --------------------------------------------------------------------------------------------
# the spectral error estimate and the refinement
# --------------------------------------------------------------------------------------------


def _Scales(problem, it, x_b, u_b):
    """``(s_z, s_u, s_x)``: the excursions from the equilibria (as ``mesh._Scales``)."""
    start = problem.start

    def excursion(v, a, b):
        if not v.size:
            return 1.0
        dev = max(float(np.abs(v - a[:, None]).max()), float(np.abs(v - b[:, None]).max()),
                  float(np.abs(b - a).max()) if a.size else 0.0)
        return max(dev, 1e-300)

    return (excursion(it.z, start.z, problem.end.z), excursion(it.ev.u, start.ev.u[:, 0], u_b),
            excursion(it.ev.x, start.ev.x[:, 0], x_b))


def _Coefficients(grid, values, per_eval):
    """``{p: (idx, a (c, n, p+1))}``: the Legendre coefficients of ``values`` (``(c, N)`` at the
    nodes, or ``(c, K)`` at the evaluation points with ``per_eval``) on each interval."""
    out = {}
    for p, idx in _Groups(grid).items():
        T = _LGL(p)[2]
        base = grid.first[idx] if per_eval else grid.start[idx]
        G = base[:, None] + np.arange(p + 1)[None, :]
        out[p] = (idx, np.einsum("kj,cnj->cnk", T, values[:, G]))
    return out


def _Estimates(grid, it, scales):
    """``(estimate (M,), rate (M,))``: per interval the relative size of the last two Legendre
    coefficients of ``z``, ``x`` and ``u`` (the largest over the components, each relative to
    its excursion) and their decay rate per degree (``ln`` of the ratio per degree, negative
    where they decay; fitted to the upper half of the coefficients)."""
    s_z, s_u, s_x = scales
    M = grid.degrees.size
    est, rate = np.zeros(M), np.zeros(M)
    parts = [(it.z / s_z, False), (it.ev.x / s_x, True), (it.ev.u / s_u, True)]
    mags = {}
    for vals, per_eval in parts:
        if not vals.size:
            continue
        for p, (idx, a) in _Coefficients(grid, vals, per_eval).items():
            m = np.abs(a).max(axis=0)  # (n, p+1)
            mags[p] = (idx, m if p not in mags else np.maximum(mags[p][1], m))
    for p, (idx, m) in mags.items():
        est[idx] = np.maximum(m[:, -1], m[:, -2])
        lo = max(1, p // 2)
        k = np.arange(lo, p + 1)
        L = np.log(np.maximum(m[:, lo:], 1e-300))
        # the upper envelope: the running maximum from the top (parity: odd/even coefficients)
        L = np.maximum.accumulate(L[:, ::-1], axis=1)[:, ::-1]
        kc = k - k.mean()
        rate[idx] = (L * kc[None, :]).sum(axis=1) / (kc * kc).sum()
    return est, rate


def _Refined(grid, est, rate, tol, lower):
    """``(breaks, degrees)`` of the next grid (module docstring), or None when every estimate is
    below ``_MARGIN tol``; ``lower``: degrees may also be lowered."""
    target = _MARGIN * tol
    if np.all(est <= target) and not lower:
        return None
    breaks, degrees = [grid.breaks[0]], []
    changed = False
    for i, p in enumerate(grid.degrees):
        a, b = grid.breaks[i], grid.breaks[i + 1]
        e, r = est[i], rate[i]
        decays = r < -0.3
        if e > target:
            need = p + math.ceil(math.log(e / target) / -r) + 1 if decays else _P_MAX + 1
            if need <= _P_MAX:
                breaks.append(b)
                degrees.append(need)
            else:  # split in two, each of about half the degree the rate predicts
                half = int(np.clip(math.ceil(min(need, 2 * _P_MAX) / 2) + 2, _P_MIN, _P_MAX))
                breaks += [0.5 * (a + b), b]
                degrees += [half, half]
            changed = True
            continue
        if lower and decays and e > 0 and p > _P_MIN:
            new = max(_P_MIN, p - max(0, math.floor(math.log(target / e) / -r) - 1))
            if new < p:
                changed = True
            breaks.append(b)
            degrees.append(new)
            continue
        breaks.append(b)
        degrees.append(int(p))
    if not changed:
        return None
    return np.array(breaks), np.array(degrees)


def _Interpolate(grid, z, times):
    """The hp polynomials of the nodal values ``z (c, N)`` at ``times`` (in the grid's span)."""
    times = np.asarray(times, dtype=float)
    out = np.empty((z.shape[0], times.size))
    i_of = np.clip(np.searchsorted(grid.breaks, times, side="right") - 1, 0,
                   grid.degrees.size - 1)
    coef = _Coefficients(grid, z, False)
    for p, (idx, a) in coef.items():
        pos = np.full(grid.degrees.size, -1)
        pos[idx] = np.arange(idx.size)
        sel = np.nonzero(pos[i_of] >= 0)[0]
        if not sel.size:
            continue
        i = i_of[sel]
        s = 2.0 * (times[sel] - grid.breaks[i]) / (grid.breaks[i + 1] - grid.breaks[i]) - 1.0
        V = _leg.legvander(s, p)  # (k, p+1)
        out[:, sel] = np.einsum("kj,ckj->ck", V, a[:, pos[i], :])
    return out


# --------------------------------------------------------------------------------------------
# partitions
# --------------------------------------------------------------------------------------------


def _Partition(lo, hi, speed_of, ref_breaks):
    """Interval ends on ``[lo, hi]`` (the reference breaks inside among them) with ``H |lambda|
    <= _SPAN`` for ``lambda = speed_of(t)`` at the interval's start (nearer to the move)."""
    pts = [lo] + [b for b in np.unique(ref_breaks) if lo < b < hi] + [hi]
    out = [lo]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        t = a
        inner = []
        while True:
            H = _SPAN / max(speed_of(t), 1e-9)
            if t + 1.05 * H >= b:
                break
            t = t + H
            inner.append(t)
        out += inner + [b]
    return np.array(out)


def _MoveSpeed(problem):
    """The fastest time scale in the move [rad/s]."""
    ref = problem.ref
    eig = np.concatenate([problem.start.eig, problem.end.eig])
    return max([2.0 * np.pi / (ref.tf - ref.t0)] + [float(np.abs(eig).max())] * bool(eig.size))


def _TailSpeed(tail, scales, tol):
    """``s -> the fastest eigenvalue [rad/s]`` whose closed-form amplitude is above ``tol`` at
    the distance ``s`` from the junction of ``tail``."""
    _, s_u, s_x = scales
    lam, V, c = tail._Modes()
    if lam is None or not tail.w.size:
        mag = float(np.abs(np.linalg.eigvals(tail.T)).max()) if tail.T.size else 1.0
        return lambda s: mag
    modes = tail.Q @ (V * c[None, :])
    amp = np.maximum((np.abs(tail.Xz @ modes) / np.reshape(s_x, (-1, 1))).max(axis=0),
                     (np.abs(tail.Uz @ modes) / np.reshape(s_u, (-1, 1))).max(axis=0)
                     if tail.Uz.size else 0.0)
    slow = float(np.abs(lam).min()) if lam.size else 1.0

    def speed(s):
        a = amp * np.exp(np.real(lam) * tail.sign * s)
        live = a >= 1e-3 * tol
        return float(np.abs(lam[live]).max()) if np.any(live) else slow

    return speed


# --------------------------------------------------------------------------------------------
# one span: first grid, Newton, refinement
# --------------------------------------------------------------------------------------------


@dataclass
class _HPSolution:
    """The converged hp solution on one span and what its solves recorded."""

    grid: _HPGrid
    it: _HPIterate
    iterations: int
    history: list
    passes: int
    estimate: float
    x_b: np.ndarray
    u_b: np.ndarray
    per_step: list

    @property
    def duck(self):
        """What :func:`adaptive._TailScales`-style helpers read: ``it.z``, ``it.nodes.u``,
        ``it.nodes.x``."""
        return SimpleNamespace(z=self.it.z, nodes=SimpleNamespace(u=self.it.ev.u,
                                                                  x=self.it.ev.x))


def _BC(problem):
    """``(C_s, z_a, C_u, z_b)``: the boundary conditions (A.6)-(A.9) of the full move."""
    C_u = SplitBoundaryRows(problem.end.ev.zdot_z[0], "stable")
    return problem.C_s, problem.start.z, C_u, problem.end.z


def _SolveSpan(problem, breaks, degrees, guess, x_b, u_b, history=(), iterations=0):
    """Solve and refine on the intervals ``breaks`` of ``degrees`` from ``guess`` (``times ->
    z``)."""
    rd, tol = problem.rd, problem.options.tolerance
    bc = _BC(problem)
    grid = _MakeHPGrid(problem.ref, breaks, degrees, rd.max_order)
    it, k, hist = _NewtonHP(problem, grid, guess(grid.times), bc, 0.1 * tol)
    history, iterations = list(history) + hist, iterations + k
    passes = 0
    est = None
    for passes in range(_MAX_PASSES + 1):
        scales = _Scales(problem, it, x_b, u_b)
        est, rate = _Estimates(grid, it, scales)
        new = None if passes == _MAX_PASSES else _Refined(grid, est, rate, tol, lower=passes == 0)
        if new is None:
            break
        old_grid, old_z = grid, it.z
        grid = _MakeHPGrid(problem.ref, new[0], new[1], rd.max_order)
        it, k, hist = _NewtonHP(problem, grid, _Interpolate(old_grid, old_z, grid.times), bc,
                                0.1 * tol)
        history += hist
        iterations += k
    value = float(est.max()) if est is not None and est.size else 0.0
    if not value <= _ACCEPT * tol:
        raise ConvergenceError(
            f"{problem.context}: the hp grid does not reach the tolerance {tol:g}: estimated "
            f"relative error {value:.3g} with {grid.times.size} nodes after {passes} "
            "refinements. Use the default discretization, or a looser tolerance")
    return _HPSolution(grid, it, iterations, history, passes, value, x_b, u_b, [])


def _MoveGuess(problem):
    """``(guess, x_b, u_b, iterations, history, per_step)``: a Hermite-Simpson solution on the
    move at a loose tolerance (the amplitude continuation, the checks of the default engine)."""
    from drake_stableinv.inversion.adaptive import _SolveOn  # the default engine

    opts = problem.options
    loose = replace(opts, tolerance=max(opts.tolerance, 1e-4), discretization="hermite-simpson")
    span = (problem.ref.t0, problem.ref.tf)
    sol = _SolveOn(replace(problem, options=loose), span, span)

    def guess(times):
        return _InterpolateZ(sol.grid, sol.it, np.clip(times, span[0], span[1]))

    return guess, sol.x_b, sol.u_b, sol.iterations, list(sol.history), list(sol.per_step)


def _Tails(problem, sol):
    """``(pre, post)``: the closed forms from the ends of the collocated span."""
    rd, g, z = problem.rd, sol.grid, sol.it.z
    start, end, ref = problem.start, problem.end, problem.ref
    pre = _MakeTail("pre", g.times[0], z[:, 0], start, rd, start.ev.x[:, 0], start.ev.u[:, 0],
                    ref.y0)
    post = _MakeTail("post", g.times[-1], z[:, -1], end, rd, sol.x_b, sol.u_b, ref.yf)
    return pre, post


def _ContinuedHP(sol, pre, post):
    """``times -> z``: the solution continued by the closed forms outside its span."""
    g = sol.grid

    def z_of(times):
        times = np.asarray(times, dtype=float)
        z = _Interpolate(g, sol.it.z, np.clip(times, g.times[0], g.times[-1]))
        before, after = times < g.times[0], times > g.times[-1]
        if np.any(before):
            z[:, before] = pre.z_eq[:, None] + pre.Z(pre.t_join - times[before])
        if np.any(after):
            z[:, after] = post.z_eq[:, None] + post.Z(times[after] - post.t_join)
        return z

    return z_of


def _TailScalesHP(problem, sol):
    """``(s_z, s_u, s_x)`` with per-component ``s_u``, ``s_x`` (:func:`adaptive._TailScales`)."""
    from drake_stableinv.inversion.adaptive import _TailScales

    return _TailScales(problem, SimpleNamespace(it=sol.duck, grid=None, x_b=sol.x_b,
                                                u_b=sol.u_b))


def _FirstBreaks(problem, lo, hi, tails=None, scales=None, keep=None):
    """The first partition of ``[lo, hi]``: in the move by its fastest scale, outside by the
    modes the closed forms excite; ``keep`` an hp grid whose intervals are kept."""
    ref, tol = problem.ref, problem.options.tolerance
    move = _MoveSpeed(problem)
    if keep is None:
        b = _Partition(lo, hi, lambda t: move, ref.breaks())
        return b, np.full(b.size - 1, _P_START)
    k_lo, k_hi = float(keep.breaks[0]), float(keep.breaks[-1])
    pre, post = tails
    parts_b, parts_p = [], []
    if lo < k_lo:
        sp = _TailSpeed(pre, scales, tol)
        b = k_lo - _Partition(0.0, k_lo - lo, sp, [])[::-1]
        b[0], b[-1] = lo, k_lo
        parts_b.append(b[:-1])
        parts_p.append(np.full(b.size - 1, _P_START))
    parts_b.append(keep.breaks[:-1])
    parts_p.append(keep.degrees)
    if k_hi < hi:
        sp = _TailSpeed(post, scales, tol)
        b = k_hi + _Partition(0.0, hi - k_hi, sp, [])
        b[0], b[-1] = k_hi, hi
        parts_b.append(b[:-1])
        parts_p.append(np.full(b.size - 1, _P_START))
    breaks = np.concatenate(parts_b + [[hi]])
    return breaks, np.concatenate(parts_p).astype(int)


def _SolveHP(problem, t_a, t_b):
    """Collocate (hp) around the move, closed-form tails outside (module docstring).  Returns
    ``(solution, (pre, post), (t_a, t_b), decay, spans)``."""
    opts, ref = problem.options, problem.ref
    tol = opts.tolerance
    guess, x_b, u_b, iters, hist, per_step = _MoveGuess(problem)
    span = (ref.t0, ref.tf)
    breaks, degrees = _FirstBreaks(problem, *span)
    sol = _SolveSpan(problem, breaks, degrees, guess, x_b, u_b, hist, iters)
    spans = [list(span)]
    for _ in range(_MAX_EXTENSIONS):
        pre, post = _Tails(problem, sol)
        scales = _TailScalesHP(problem, sol)
        d_pre = _JunctionDistance(pre, span[0] - t_a, problem.start, scales, tol)
        d_post = _JunctionDistance(post, t_b - span[1], problem.end, scales, tol)
        slack = 0.05 * (span[1] - span[0])
        if d_pre <= slack and d_post <= slack:
            break
        new = (max(t_a, span[0] - 1.2 * d_pre) if d_pre > slack else span[0],
               min(t_b, span[1] + 1.2 * d_post) if d_post > slack else span[1])
        breaks, degrees = _FirstBreaks(problem, *new, tails=(pre, post), scales=scales,
                                       keep=sol.grid)
        sol = _SolveSpan(problem, breaks, degrees, _ContinuedHP(sol, pre, post), x_b, u_b,
                         sol.history, sol.iterations)
        span = new
        spans.append(list(span))
    sol.per_step = per_step
    pre, post = _Tails(problem, sol)
    s_z, s_u, s_x = _Scales(problem, sol.it, x_b, u_b)
    from drake_stableinv.inversion.adaptive import _WindowForTails

    (t_a, t_b), dev = _WindowForTails(pre, post, s_x, s_u, tol, (t_a, t_b), opts)
    return sol, (pre, post), (t_a, t_b), dev, spans
