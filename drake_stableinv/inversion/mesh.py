"""Error-controlled sample grids for the Hermite-Simpson collocation of the reference dynamics.

Without a ``time_step`` the nonlinear inverses (:mod:`drake_stableinv.inversion.nonlinear`) place
their nodes where the solution needs them, so that the number of samples follows the accuracy asked
for and the time scales that are actually excited, not the length of the window:

- The first grid follows the excited time scales (:func:`_PriorDensity`): inside the move the speed
  of the move (``2 pi / (tf - t0)``) and the fastest eigenvalue of the zero dynamics at both
  equilibria; before the move only the unstable modes of the start equilibrium are excited (the
  solution lies on its unstable manifold), decaying backward at ``Re lambda``, after it only the
  stable modes of the end equilibrium.  A mode that has decayed by ``exp(-|Re lambda| d)`` at the
  distance ``d`` from the move contributes the error ``amplitude (h |lambda|)^4``, so its step may
  be ``exp(|Re lambda| d / 4)`` times longer.
- On a solution the errors are estimated (:func:`_Errors`).  The collocation polynomial of an
  interval, the cubic Hermite ``z_H`` of ``z_k, z_(k+1), Phi_k, Phi_(k+1)``, satisfies the
  reference dynamics at both nodes and at the midpoint; its residual ``r = zdot_H - Phi(Y_d,
  z_H)`` at the quarter points (``O(h^3)``) gives (a) the error of ``z_H`` inside the interval,
  ``h |r(1/4)| / 3`` at the midpoint (``int_0^(1/2)`` of the residual's cubic shape over its value
  at ``1/4``), with its effect on ``x`` and ``u``; (b) the local truncation error of the nodes,
  ``r`` carried to the interval's end by the linearized flow and integrated by Boole's rule
  (:func:`_Truncation`, ``O(h^5)``), whose propagation through the linearized two-point problem,
  one banded solve with the Newton matrix, is the global error at the nodes (defect correction).
  The returned cubic-Hermite ``u_d`` and ``x_d`` are compared with ``U(Y_d, z_H)`` and ``X(Y_d,
  z_H)`` at the quarter points and the midpoint (their interpolation error).  Every error is
  relative to the excursion of its variable over the window.
- The next grid follows the estimates (:func:`_Remesh`, :func:`_Ratios`): each interval is
  refined until its dense-output error (``~ h^4``, the largest over 5 neighbouring intervals) is
  ``theta tolerance``, and, for each large global error at the nodes, the intervals' contributions
  to it (``~ h^5``; from the adjoint of the banded system, one transposed solve) are distributed
  for the fewest nodes; at most 8 times finer per pass, neighbouring densities within a factor 2,
  the breaks of the reference kept as nodes.  While the error is above the tolerance no interval
  is coarsened.

Every grid is solved by the same Newton iterations and banded solves as a uniform one, so the
work stays ``O(N)``.  The equidistribution also predicts the number of nodes another tolerance
would need (:func:`_PredictedNodes`).
"""

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter1d

from drake_stableinv.inversion._batch import _BLOCK
from drake_stableinv.inversion.collocation import _SampleRates
from drake_stableinv.inversion.sweep import _SweepMatrix

__all__ = []

#: A remeshed grid aims at this fraction of the tolerance.
_THETA = 0.5
#: Per pass, a grid is at most this much finer / coarser than the last one.
_MAX_REFINE, _MAX_COARSEN = 8.0, 2.0
#: Densities of neighbouring intervals differ by at most this factor.
_GRADING = 2.0
#: Intervals over which a dense-output error estimate is taken as the largest.
_NEIGHBOURS = 5
#: Groups of nodes whose largest global errors the refinement follows.
_BINS = 16
#: The quarter points where the collocation polynomial is checked.
_QUARTERS = (0.25, 0.75)
#: The auxiliary points of a segment's first grid (:func:`_InitialTimes`), on ``[0, 1]``:
#: uniform, and geometric from the ends.
_UNIFORM, _GEOMETRIC = np.linspace(0, 1, 2001), np.geomspace(1e-6, 1.0, 400)


def _InitialFactor(tol):
    """``h |lambda|`` of the first grid: 0.1 at the tolerance 1e-8, ``~ tol^(1/4)``."""
    return float(np.clip(0.1 * (tol / 1e-8) ** 0.25, 0.02, 1.0))


def _PriorDensity(t, ref, eig_a, eig_b, factor, layers=None):
    """Nodes per second ``(K,)`` at the times ``t`` from the excited time scales (module
    docstring): ``eig_a``, ``eig_b`` the eigenvalues of the zero dynamics at the start and end
    equilibria, ``factor`` the target ``h |lambda|``; ``layers = (T_a, T_b)`` the ends of a solve
    window with boundary layers (``"min_energy"``: the stable modes of the start excited at
    ``T_a``, decaying forward, the unstable ones of the end at ``T_b``, decaying backward)."""
    t = np.asarray(t, dtype=float)
    eig = np.concatenate([np.asarray(eig_a), np.asarray(eig_b)])
    speed = max([2.0 * np.pi / (ref.tf - ref.t0)] + ([float(np.abs(eig).max())] if eig.size else []))
    rho = np.full(t.shape, speed / factor)
    before, after = t < ref.t0, t > ref.tf
    rho[before | after] = 0.0
    eig_a, eig_b = np.asarray(eig_a), np.asarray(eig_b)

    def decaying(lam, d, mask):  # every mode at once: the largest of their densities
        if lam.size and d.size:
            term = np.abs(lam)[:, None] * np.exp(-np.abs(lam.real)[:, None] * d / 4.0) / factor
            rho[mask] = np.maximum(rho[mask], term.max(axis=0))

    if np.any(before):
        decaying(eig_a[eig_a.real > 0], ref.t0 - t[before], before)
        if layers is not None:
            decaying(eig_a[~(eig_a.real > 0)], np.maximum(t[before] - layers[0], 0.0), before)
    if np.any(after):
        decaying(eig_b[eig_b.real < 0], t[after] - ref.tf, after)
        if layers is not None:
            decaying(eig_b[~(eig_b.real < 0)], np.maximum(layers[1] - t[after], 0.0), after)
    return rho


def _NodesOf(lo, hi, t_aux, rho_aux):
    """Nodes on ``[lo, hi]`` (both included) at equal quantiles of the density ``rho_aux`` given at
    the increasing points ``t_aux`` (from ``lo`` to ``hi``; trapezoidal rule)."""
    C = np.empty(t_aux.size)
    C[0] = 0.0
    np.cumsum(0.5 * (rho_aux[1:] + rho_aux[:-1]) * np.diff(t_aux), out=C[1:])
    n = max(1, math.ceil(C[-1] - 1e-9))
    times = np.interp(np.linspace(0.0, C[-1], n + 1), C, t_aux) if C[-1] > 0 else \
        lo + (hi - lo) * np.arange(n + 1) / n
    times[0], times[-1] = lo, hi  # a break must be a node exactly
    return times


def _Assemble(pieces):
    """``(times, seg)`` of the concatenated node arrays of consecutive segments."""
    times = [pieces[0][:1]]
    seg = [0]
    for p in pieces:
        times.append(p[1:])
        seg.append(seg[-1] + p.size - 1)
    return np.concatenate(times), seg


def _InitialTimes(span, breaks, density):
    """``(times, seg)`` on ``span = (lo, hi)`` with every break inside as a node and nodes at
    ``density(t)`` [1/s] in between (at least one interval per segment)."""
    lo, hi = span
    pts = [lo] + [b for b in np.unique(breaks) if lo < b < hi] + [hi]
    pieces = []
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        L = b - a
        # uniform points and points geometric from both ends, where the densities decay
        geo = L * _GEOMETRIC
        t_aux = _SortedUnique(np.concatenate([a + L * _UNIFORM, a + geo, b - geo]))
        t_aux = t_aux[(t_aux >= a) & (t_aux <= b)]
        pieces.append(_NodesOf(a, b, t_aux, density(t_aux)))
    return _Assemble(pieces)


def _SortedUnique(v):
    """The distinct values of ``v (K,)``, increasing (``np.unique`` by one sort: ``v`` is three
    sorted runs here)."""
    v = np.sort(v, kind="stable")
    keep = np.empty(v.size, dtype=bool)
    keep[:1] = True
    np.not_equal(v[1:], v[:-1], out=keep[1:])
    return v[keep]


def _Hermite(tau, h):
    """Cubic-Hermite basis at ``tau`` in an interval of length ``h``: values and time
    derivatives, each ``(H00, H10, H01, H11)`` (the H10, H11 terms multiply derivatives)."""
    t2, t3 = tau * tau, tau * tau * tau
    H = (2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + tau) * h, -2 * t3 + 3 * t2, (t3 - t2) * h)
    dH = ((6 * t2 - 6 * tau) / h, 3 * t2 - 4 * tau + 1, (6 * tau - 6 * t2) / h, 3 * t2 - 2 * tau)
    return H, dH


def _Cubic(H, a, da, b, db):
    """``H00 a + H10 da + H01 b + H11 db``."""
    return H[0] * a + H[1] * da + H[2] * b + H[3] * db


def _Scales(it, grid, z_a, z_b, x_a, x_b, u_a, u_b):
    """``(s_z, s_u, s_x)``: the excursions from the equilibria against which errors are relative."""
    def excursion(v, a, b):
        if not v.size:
            return 1.0
        dev = max(float(np.abs(v - a[:, None]).max()), float(np.abs(v - b[:, None]).max()),
                  float(np.abs(b - a).max()) if a.size else 0.0)
        return max(dev, 1e-300)
    return (excursion(it.z, z_a, z_b), excursion(it.nodes.u, u_a, u_b),
            excursion(it.nodes.x, x_a, x_b))


@dataclass
class _MeshError:
    """Error estimates of a solution on its grid, relative to the excursions (:func:`_Scales`)."""

    local: np.ndarray  # (N-1,) error of the returned trajectories inside each interval
    h: np.ndarray  # (N-1,) the intervals
    contribution: np.ndarray  # (N-1, c) share of each interval in c large global node errors
    nodes: float  # the largest global error at the nodes
    #: ``(it, xdot, udot, xdot_left, udot_left)``: the rates at the nodes of the iterate ``it``
    #: the estimate was made on (:func:`_NodeRates`)
    rates: tuple | None = None
    #: the parts of :func:`_Ratios` that do not depend on the tolerance (:func:`_RatioTerms`)
    ratio_terms: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def value(self) -> float:
        """The largest estimated relative error."""
        return max(float(self.local.max()) if self.local.size else 0.0, self.nodes)


def _Relative(v, s_z, Xz, Uz, s_x, s_u):
    """``max(|v| / s_z, |X_z v| / s_x, |U_z v| / s_u)`` per column of an error ``v (d, K)`` of
    ``z`` (``Uz (K, m, d)``)."""
    out = np.abs(v).max(axis=0) / s_z
    out = np.maximum(out, np.abs(Xz @ v).max(axis=0) / s_x)
    return np.maximum(out, np.abs(np.einsum("kab,bk->ak", Uz, v)).max(axis=0) / s_u)


def _NodeRates(rd, grid, it, sl, errors=None):
    """``(xdot, udot, xdot_left, udot_left)`` at the nodes ``sl`` of the iterate ``it`` (with the
    node Jacobians): :func:`collocation._SampleRates` of the right and the left limits, or those
    the error estimate ``errors`` (a :class:`_MeshError` or None) computed, when it was made on
    this iterate and ``sl`` covers the grid (the same values)."""
    rates = getattr(errors, "rates", None)
    if rates is not None and rates[0] is it and sl.indices(grid.times.size) == (
            0, grid.times.size, 1):
        return rates[1:]
    xd_r, ud_r = _SampleRates(rd, it.nodes, grid.Yn, sl)
    xd_l, ud_l = _SampleRates(rd, it.left, grid.YL, sl)
    return xd_r, ud_r, xd_l, ud_l


def _Errors(rd, ref, grid, it, bc_rows, scales, tol) -> _MeshError:
    """Error estimates of a converged iterate ``it`` (with the node Jacobians and Newton matrices)
    on ``grid``; ``bc_rows = (C_s, C_u)``, ``scales = (s_z, s_u, s_x)`` (module docstring)."""
    s_z, s_u, s_x = scales
    p = rd.max_order
    K = grid.h.size
    h = grid.h[None, :]
    z, f_r, f_l = it.z, it.nodes.zdot, it.left.zdot
    xd_r, ud_r, xd_l, ud_l = _NodeRates(rd, grid, it, slice(None))
    rates = (it, xd_r, ud_r, xd_l, ud_l)
    d, m = z.shape[0], it.nodes.u.shape[0]
    # the cubic Hermites of z, u and x on every interval, stacked (d + m + n rows): the ends and
    # their rates (right limits at the left ends, left limits at the right ends)
    ends = (np.concatenate([z[:, :-1], it.nodes.u[:, :-1], it.nodes.x[:, :-1]]),
            np.concatenate([f_r[:, :-1], ud_r[:, :-1], xd_r[:, :-1]]),
            np.concatenate([z[:, 1:], it.left.u[:, 1:], it.left.x[:, 1:]]),
            np.concatenate([f_l[:, 1:], ud_l[:, 1:], xd_l[:, 1:]]))
    zk = tuple(e[:d] for e in ends)
    # the interpolation errors of u_d and x_d at the quarter points and the midpoint (where the
    # cubic Hermite's error is largest; z_H(1/2) is the collocation midpoint, already evaluated),
    # and the error of z_H inside the interval, h |r(1/4)| / 3 at the midpoint, with its effect
    # on u and x; both quarter points in one evaluation
    Xz = rd.StateJacobian()
    bases = [_Hermite(tau, h) for tau in _QUARTERS]
    at = [_Cubic(H, *ends) for H, _ in bases]  # (d + m + n, K) at each quarter point
    tq = np.concatenate([grid.times[:-1] + tau * grid.h for tau in _QUARTERS])
    ev = rd.Evaluate(ref.Derivatives(tq, p), np.concatenate([v[:d] for v in at], axis=1),
                     jacobian=False, u_guess=np.concatenate([v[d : d + m] for v in at], axis=1))
    r_max = np.zeros_like(z[:, :-1])
    residuals, interp_u, interp_x = [], [], []
    for q, (_, dH) in enumerate(bases):
        cols = slice(q * K, (q + 1) * K)
        r = _Cubic(dH, *zk) - ev.zdot[:, cols]
        residuals.append(r)
        r_max = np.where(np.abs(r) > np.abs(r_max), r, r_max)
        interp_u.append(np.abs(at[q][d : d + m] - ev.u[:, cols]).max(axis=0))
        interp_x.append(np.abs(at[q][d + m :] - ev.x[:, cols]).max(axis=0))
    H, _ = _Hermite(0.5, h)
    mid = _Cubic(H, *ends)
    interp_u.append(np.abs(mid[d : d + m] - it.mid.u).max(axis=0))
    interp_x.append(np.abs(mid[d + m :] - it.mid.x).max(axis=0))
    interp_u = np.maximum(np.maximum(interp_u[0], interp_u[1]), interp_u[2])
    interp_x = np.maximum(np.maximum(interp_x[0], interp_x[1]), interp_x[2])
    local = np.maximum(interp_u / s_u, interp_x / s_x)
    if not z.size:
        return _MeshError(_Finite(local), grid.h, np.zeros((K, 0)), 0.0, rates)
    ez = grid.h[None, :] * r_max / 3.0
    local = np.maximum(local, np.abs(ez).max(axis=0) / s_z)
    local = np.maximum(local, (interp_x + np.abs(Xz @ ez).max(axis=0)) / s_x)
    uz = np.abs(np.einsum("kab,bk->ak", it.nodes.u_z[:-1], ez)).max(axis=0)
    local = np.maximum(local, (interp_u + uz) / s_u)
    delta = _Truncation(it, grid, residuals)
    Uz = it.nodes.u_z
    C_s, C_u = bc_rows
    S = _SweepMatrix(it.Dm, it.Dp, C_s, C_u)
    if S.singular:
        return _MeshError(_Finite(local), grid.h, np.full((K, 1), np.inf), np.inf, rates)
    ns = C_s.shape[0]
    e = S.Solve(np.concatenate([np.zeros(ns), delta.T.ravel(), np.zeros(C_u.shape[0])]))
    e = e.reshape(grid.times.size, -1).T
    # the relative error at the nodes; in each of _BINS groups of nodes where it is above
    # theta tol / 4, the contribution of each interval's truncation error to its largest value
    # (its gradient c at that node through the adjoint S^-T c, one transposed banded solve with
    # a right-hand side per group, dotted with delta)
    rows = np.concatenate([np.abs(e) / s_z, np.abs(Xz @ e) / s_x,
                           np.abs(np.einsum("kab,bk->ak", Uz, e)) / s_u])  # (d + n + m, N)
    rel = rows.max(axis=0)
    nodes = float(rel.max())
    j = _BinMaxima(rel, min(_BINS, rel.size))
    j = j[~(rel[j] < 0.25 * _THETA * tol)]
    if j.size:
        i = np.argmax(rows[:, j], axis=0)  # the largest relative error at node j: row i
        grads = np.empty((j.size, d))
        n = Xz.shape[0]
        of_z, of_x = i < d, (i >= d) & (i < d + n)
        of_u = ~(of_z | of_x)
        grads[of_z] = np.eye(d)[i[of_z]] / s_z
        grads[of_x] = Xz[i[of_x] - d] / s_x
        grads[of_u] = Uz[j[of_u], i[of_u] - d - n] / s_u
        cols = np.zeros((S.size, j.size))
        cols[j[:, None] * d + np.arange(d)[None, :], np.arange(j.size)[:, None]] = grads
        lam = S.Solve(cols, transpose=True)[ns : ns + K * d]
        lam = lam.reshape(K, d, j.size)
        contribution = np.abs(np.einsum("kdc,dk->kc", lam, delta))
    else:
        contribution = np.zeros((K, 0))
    return _MeshError(_Finite(local), grid.h, _Finite(contribution),
                      nodes if np.isfinite(nodes) else np.inf, rates)


def _BinMaxima(values, bins):
    """Index of the largest entry (the first one; NaN counts as largest) in each of ``bins``
    consecutive groups of ``values (N,)``, the groups of ``np.array_split(range(N), bins)``."""
    size, extra = divmod(values.size, bins)
    starts = np.arange(bins) * size + np.minimum(np.arange(bins), extra)
    width = size + (extra > 0)
    idx = starts[:, None] + np.arange(width)[None, :]
    inside = np.arange(width)[None, :] < (size + (np.arange(bins) < extra))[:, None]
    padded = np.where(inside, values[np.minimum(idx, values.size - 1)], -np.inf)
    return starts + np.argmax(padded, axis=1)


def _Finite(a):
    """``a`` with non-finite entries replaced by ``inf``."""
    return np.where(np.isfinite(a), a, np.inf)


def _Truncation(it, grid, residuals):
    """Local truncation errors ``(d, N-1)`` of the nodes: the residuals ``r`` of the collocation
    polynomials at the quarter points, carried to the interval's end by the flow of the linearized
    reference dynamics and integrated by Boole's rule (``r`` vanishes at the nodes and the
    midpoint): ``h 32/90 (E(3/4) r(1/4) + E(1/4) r(3/4))``, with ``E(a)`` the (2, 2) Pade
    approximant of ``exp(a h J)`` (``J``: the mean of the node Jacobians), exact to fourth order
    and bounded where ``h |lambda|`` is large.  (The term ``J int (t_(k+1) - s) r ds`` dominates
    where ``h |lambda|`` is not small: the integral of ``r`` alone misses it.)"""
    d, K = residuals[0].shape
    out = np.zeros((d, K))
    eye = np.eye(d)[None]
    for lo in range(0, K, _BLOCK):
        hi = min(K, lo + _BLOCK)
        k = hi - lo
        J = 0.5 * (it.nodes.zdot_z[lo:hi] + it.left.zdot_z[lo + 1 : hi + 1])  # (k, d, d)
        # both quarter points in one stack of 2 k systems: E(3/4) r(1/4), then E(1/4) r(3/4)
        X = np.concatenate([J * (0.75 * grid.h[lo:hi])[:, None, None],
                            J * (0.25 * grid.h[lo:hi])[:, None, None]])
        X2 = X @ X / 12.0
        v = np.concatenate([residuals[0][:, lo:hi].T, residuals[1][:, lo:hi].T])[:, :, None]
        w = np.linalg.solve(eye - 0.5 * X + X2, (eye + 0.5 * X + X2) @ v)[:, :, 0]
        out[:, lo:hi] += w[:k].T
        out[:, lo:hi] += w[k:].T
    return (32.0 / 90.0) * grid.h[None, :] * out


def _Ratios(err, tol, refine_only=False):
    """Per interval, by how much a grid for the tolerance ``tol`` must be denser than this one
    (``r_k = h_k / h_k'``): the dense-output errors (``~ h^4``) reach ``theta tol``, and for each
    large global error at the nodes the contributions ``g_k`` (``~ h^5``) of the intervals to it
    sum to ``theta tol`` with the fewest nodes, ``r_k = g_k^(1/6) (sum_j g_j^(1/6) / (theta
    tol))^(1/5)`` (the minimum of ``sum r_k`` subject to ``sum g_k r_k^-5 = theta tol``).  With
    ``refine_only`` no interval gets coarser (while the error is above the tolerance: coarsening
    where one node's error is not made would move the largest error elsewhere)."""
    # the dense-output error per h^4, its largest value over the neighbouring intervals: on an
    # oscillating solution an interval's estimate depends on the phase at its quarter points
    dh4, g6, g6_sum, finite = _RatioTerms(err)
    ratio = (dh4 / (_THETA * tol)) ** 0.25
    if g6 is not None and not finite:
        ratio = np.maximum(ratio, _MAX_REFINE)
    elif g6 is not None:
        ratio = np.maximum(ratio, (g6 * (g6_sum / (_THETA * tol)) ** 0.2).max(axis=1))
    return np.maximum(ratio, 1.0) if refine_only else ratio


def _RatioTerms(err):
    """``(density h^4, g^(1/6), its sums, finite)`` of :func:`_Ratios`: what does not depend on
    the tolerance (``g^(1/6)`` None without contributions), kept on ``err`` (the tolerance table
    asks for the ratios of one estimate at several tolerances; the same values)."""
    terms = err.ratio_terms
    if terms is None:
        h = err.h
        density = maximum_filter1d(np.maximum(err.local, 1e-300) / h**4, size=_NEIGHBOURS)
        g = np.maximum(err.contribution, 0.0)
        finite = not g.size or bool(np.all(np.isfinite(g)))
        g6 = g ** (1.0 / 6.0) if g.size and finite else (g if g.size else None)
        terms = err.ratio_terms = (density * h**4, g6,
                                   g6.sum(axis=0) if g6 is not None and finite else None, finite)
    return terms


def _Densities(grid, ratio, clip):
    """New nodes per second on each interval of ``grid`` for the refinement ``ratio``."""
    if clip:
        ratio = np.clip(ratio, 1.0 / _MAX_COARSEN, _MAX_REFINE)
    L = np.log(ratio / grid.h)
    g = math.log(_GRADING)
    k = np.arange(L.size) * g
    L = np.maximum(L, np.maximum.accumulate(L + k) - k)  # forward: rho_k >= rho_(k-1) / 2
    L = np.maximum(L, (np.maximum.accumulate((L - k)[::-1]) + k[::-1])[::-1])  # backward
    return np.exp(L)


def _Remesh(grid, err, tol):
    """``(times, seg)`` of the next grid: the errors ``err`` equidistributed for ``tol`` (module
    docstring), the segment boundaries of ``grid`` kept."""
    rho = _Densities(grid, _Ratios(err, tol, refine_only=err.value > tol), clip=True)
    pieces = []
    for a, b in zip(grid.seg[:-1], grid.seg[1:], strict=True):
        t = grid.times[a : b + 1]
        C = np.concatenate([[0.0], np.cumsum(rho[a:b] * grid.h[a:b])])
        n = max(1, math.ceil(C[-1] - 1e-9))
        new = np.interp(np.linspace(0.0, C[-1], n + 1), C, t)
        new[0], new[-1] = t[0], t[-1]
        pieces.append(new)
    return _Assemble(pieces)


def _PredictedDensities(grid, err, tol):
    """New nodes per second ``(N-1,)`` on the intervals of ``grid`` of an equidistributed grid
    for the tolerance ``tol``, unclipped (:func:`_PredictedNodes`)."""
    return _Densities(grid, _Ratios(err, tol), clip=False)


def _PredictedNodes(grid, err, tol, lo=-np.inf, hi=np.inf, rho=None):
    """Nodes of an equidistributed grid for the tolerance ``tol`` on ``[lo, hi]`` (clipped to the
    grid), from the errors ``err`` on ``grid`` (errors ``~ h^4``; at least one interval per
    segment); ``rho``: :func:`_PredictedDensities` for ``tol``, if computed."""
    if rho is None:
        rho = _PredictedDensities(grid, err, tol)
    a_t, b_t = grid.times[:-1], grid.times[1:]
    frac = np.clip((np.minimum(b_t, hi) - np.maximum(a_t, lo)) / grid.h, 0.0, 1.0)
    count = 1
    for a, b in zip(grid.seg[:-1], grid.seg[1:], strict=True):
        if frac[a:b].sum() > 0:
            count += max(1, math.ceil(float(np.sum(rho[a:b] * grid.h[a:b] * frac[a:b])) - 1e-9))
    return count


def _InterpolateZ(grid, it, times):
    """The collocation polynomials of the iterate ``it`` at ``times`` (in the grid's span):
    ``z (d, K)``, the Newton starting iterate on another grid."""
    times = np.asarray(times, dtype=float)
    k = np.clip(np.searchsorted(grid.times, times, side="right") - 1, 0, grid.h.size - 1)
    h = grid.h[k]
    H, _ = _Hermite((times - grid.times[k]) / h, h)
    z = it.z
    return _Cubic(H, z[:, k], it.nodes.zdot[:, k], z[:, k + 1], it.left.zdot[:, k + 1])
