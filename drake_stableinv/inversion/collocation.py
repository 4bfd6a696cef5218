"""Hermite-Simpson collocation of the reference dynamics, for the nonlinear inverses.

The reference dynamics ``zdot = Phi(Y_d(t), z)`` (:mod:`drake_stableinv.inversion.reference_dynamics`)
is discretized by Hermite-Simpson collocation (the 3-stage Lobatto IIIA method, order 4): per step
``h_k = t_(k+1) - t_k`` the defect

    D_k = z_(k+1) - z_k - h_k/6 (Phi_k + 4 Phi_c + Phi_(k+1)),
    z_c = (z_k + z_(k+1))/2 + h_k/8 (Phi_k - Phi_(k+1)),

vanishes, ``Phi_c`` evaluated at the midpoint ``z_c``.  The breaks of the reference are nodes, with
one-sided values there (``Phi_k`` from the right, ``Phi_(k+1)`` from the left).  The residual is
always the exact one; the Newton matrices ``Dm_k = dD_k/dz_k``, ``Dp_k = dD_k/dz_(k+1)`` use the
Jacobians of ``Phi`` at the nodes and, at the midpoints, their mean (an ``O(h^2)`` approximation
that changes the convergence rate of the iterations, never their solution).

Because ``y == y_d`` (and its first ``r_i - 1`` derivatives) holds by construction in these
coordinates and ``u`` is eliminated by (2.24), the discrete problem has exactly the ``d = n -
sum(r)`` degrees of freedom of the continuous one.  (Collocating the full state with only ``y_k =
y_d(t_k)`` imposed, as (3.42) does, leaves ``sum(r)`` spurious degrees of freedom whose parasitic
solutions limit the accuracy of ``u`` to low order.)
"""

from dataclasses import dataclass

import numpy as np

from drake_stableinv.inversion._batch import _BLOCK
from drake_stableinv.inversion.linear import _MakeTimeGrid
from drake_stableinv.inversion.reference_dynamics import ReferenceEvaluation

__all__ = []


@dataclass
class _Grid:
    """Collocation grid of a window and the reference derivatives on it."""

    times: np.ndarray  # (N,)
    h: np.ndarray  # (N-1,)
    seg: list  # node indices of the smooth-segment boundaries
    Yn: np.ndarray  # (p+2, m, N) reference derivatives at the nodes (right limits)
    YL: np.ndarray  # (p+2, m, N) left limits
    left: np.ndarray  # nodes whose left limit differs
    tc: np.ndarray  # (N-1,) midpoints
    Yc: np.ndarray  # (p+1, m, N-1)


def _MakeGrid(ref, window, extra_breaks, time_step, p):
    """The uniform grid of ``window`` with the breaks of ``ref`` and ``extra_breaks`` as nodes."""
    times, seg = _MakeTimeGrid(window, np.concatenate([ref.breaks(), extra_breaks]), time_step)
    return _GridOn(ref, times, seg, p)


def _GridOn(ref, times, seg, p):
    """The grid of the nodes ``times`` (increasing; the breaks of ``ref`` inside among them) with
    the smooth-segment boundaries ``seg`` (node indices, first 0 and last ``N - 1``)."""
    # one call of the reference for the nodes, the left limits at the segment boundaries and
    # the midpoints (each time's values do not depend on the others evaluated with it)
    N = times.size
    ends = list(seg[1:])
    span = ref.tf - ref.t0
    t_left = [times[b] - 1e-11 * max(1.0, abs(times[b]), span) for b in ends]
    tc = 0.5 * (times[:-1] + times[1:])
    Y = ref.Derivatives(np.concatenate([times, np.array(t_left, dtype=float), tc]), p + 1)
    Yn = Y[:, :, :N].copy()
    YL = Yn.copy()
    YL[:, :, ends] = Y[:, :, N : N + len(ends)]
    Yc = Y[: p + 1, :, N + len(ends) :].copy()
    diff = np.abs(YL[: p + 1] - Yn[: p + 1]).max(axis=(0, 1))
    left = np.nonzero(diff > 0.0)[0]
    left = left[left > 0]
    return _Grid(times, np.diff(times), list(seg), Yn, YL, left, tc, Yc)


def _TrapezoidWeights(grid):
    """Weights ``(N,)`` of the trapezoidal rule on the nodes."""
    w = np.empty(grid.times.size)
    w[0], w[-1] = grid.h[0] / 2, grid.h[-1] / 2
    w[1:-1] = 0.5 * (grid.h[:-1] + grid.h[1:])
    return w


def _Blend(times, ref, z_a, z_b):
    """Initial guess: ``z_a`` before the move, ``z_b`` after, a smoothstep in between."""
    tau = np.clip((times - ref.t0) / (ref.tf - ref.t0), 0.0, 1.0)
    s = tau * tau * (3.0 - 2.0 * tau)
    return z_a[:, None] + s[None, :] * (z_b - z_a)[:, None]


class _Iterate:
    """An iterate ``z (d, N)``, the reference dynamics on it and its defects ``D (d, N-1)``;
    with the node Jacobians, the Newton matrices ``Dm``, ``Dp`` (made on first use from them:
    a converged iterate whose matrices nothing reads does not pay for them).

    ``nodes``: right limits at the nodes; ``left``: left limits (``nodes`` except at
    ``grid.left``, a :class:`_LeftLimits` where they differ); ``left_only``: the left limits at
    ``grid.left`` alone (None without breaks); ``mid``: the midpoints.
    """

    def __init__(self, z, nodes, left, left_only, mid, D, grid=None):
        self.z, self.nodes, self.left, self.left_only, self.mid, self.D = (
            z, nodes, left, left_only, mid, D)
        self._grid = grid  # the grid of the Newton matrices still to be made
        self._Dm = self._Dp = None

    def _Matrices(self):
        if self._grid is not None:
            _NewtonMatrices(self, self._grid)
            self._grid = None
        return self._Dm, self._Dp

    @property
    def Dm(self):
        """``(N-1, d, d)`` ndarray or None: ``dD_k / dz_k``."""
        return self._Matrices()[0]

    @property
    def Dp(self):
        """``(N-1, d, d)`` ndarray or None: ``dD_k / dz_(k+1)``."""
        return self._Matrices()[1]


#: The fields of a :class:`ReferenceEvaluation`.
_FIELDS = frozenset(ReferenceEvaluation.__dataclass_fields__)


class _LeftLimits:
    """``nodes.Replace(idx, left_only)`` (the evaluation at the left limits of the nodes), each
    field copied and patched on its first use: the Newton iterations read only ``zdot``,
    ``zdot_z`` and ``u`` of it (the same values as the eager copy, since no evaluation is changed
    in place once made)."""

    _COLUMNS = frozenset(("zdot", "u", "x"))  # samples last; the other fields: samples first

    def __init__(self, nodes, idx, left_only):
        self._parts = (nodes, idx, left_only)

    def __getattr__(self, name):  # only for the fields not built yet
        if name not in _FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        nodes, idx, left_only = self._parts
        value = getattr(nodes, name)
        if value is not None:
            value = value.copy()
            if name in self._COLUMNS:
                value[..., idx] = getattr(left_only, name)
            else:
                value[idx] = getattr(left_only, name)
        setattr(self, name, value)
        return value


def _NodeStack(grid, p):
    """The reference stack ``(p+1, m, N + len(grid.left))`` of the nodes (right limits) and the
    left limits at ``grid.left``, made once per grid."""
    cached = grid.__dict__.get("_node_stack")
    if cached is None or cached[0] != p:
        Y = np.concatenate([grid.Yn[: p + 1], grid.YL[: p + 1][:, :, grid.left]], axis=2)
        cached = grid._node_stack = (p, Y)
    return cached[1]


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
    Y = _NodeStack(grid, p)
    zz = np.concatenate([z, z[:, idx]], axis=1)
    ug = None if u_guess is None else np.concatenate([u_guess[0], u_guess[1][:, idx]], axis=1)
    both = rd.Evaluate(Y, zz, jacobian=jacobian, u_guess=ug)
    nodes = both.Take(slice(0, K))  # views
    left_only = both.Take(slice(K, None))
    return nodes, left_only, _LeftLimits(nodes, idx, left_only)


def _UsesGuess(rd):
    """Whether an evaluation of ``rd`` depends on ``u_guess`` at all (its values or Jacobians)."""
    return getattr(rd, "values_use_u_guess", True) or getattr(rd, "jacobian_uses_u_guess", True)


def _StepFractions(grid):
    """``(h / 8, h / 6)`` as ``(1, N-1)`` rows, made once per grid."""
    cached = grid.__dict__.get("_step_fractions")
    if cached is None:
        h = grid.h[None, :]
        cached = grid._step_fractions = (h / 8.0, h / 6.0)
    return cached


def _Evaluate(rd, grid, z, jacobian, guess=None):
    """Evaluate the iterate ``z``: reference dynamics at the nodes (with Jacobians if
    ``jacobian``), at the left limits of the break nodes, at the midpoints (values only), and the
    defects."""
    if guess is not None and not _UsesGuess(rd):
        guess = None  # (the evaluation does not depend on it)
    nodes, left_only, left = _EvaluateNodes(
        rd, grid, z, jacobian, None if guess is None else (guess.nodes.u, guess.left.u))
    h8, h6 = _StepFractions(grid)
    PhiR = nodes.zdot[:, :-1]
    PhiL = left.zdot[:, 1:]
    zc = 0.5 * (z[:, :-1] + z[:, 1:]) + h8 * (PhiR - PhiL)
    mid = rd.Evaluate(grid.Yc, zc, jacobian=False,
                      u_guess=None if guess is None else guess.mid.u)
    D = z[:, 1:] - z[:, :-1] - h6 * (PhiR + 4.0 * mid.zdot + PhiL)
    return _Iterate(z, nodes, left, left_only, mid, D, grid if jacobian else None)


def _NewtonMatrices(it, grid):
    """``Dm``, ``Dp`` of the iterate from the node Jacobians (set in place)."""
    d = it.z.shape[0]
    K = grid.h.size
    Dm = it._Dm = np.empty((K, d, d))
    Dp = it._Dp = np.empty((K, d, d))
    # In blocks: temporaries of the full length (tens of MB at 10^4 - 10^5 samples) would be
    # mapped and page-faulted afresh by the allocator on every call.
    for a, b, q, c in _MatrixBlocks(grid):
        JR = it.nodes.zdot_z[a:b]
        JL = it.left.zdot_z[a + 1 : b + 1]
        # Dm = -I - h/6 (JR + 4 Jc (I/2 + h/8 JR)), Dp = I - h/6 (JL + 4 Jc (I/2 - h/8 JL)),
        # Jc = (JR + JL) / 2
        Jc2 = JR + JL  # 2 Jc
        # the same operations in the same order as (hh / -6) * (JR + Jc2 + (hh / 4) (Jc2 JR))
        # - I, in place (fewer temporaries of the block's size); q = hh / 4, c = hh / -6
        for out, J, sign in ((Dm, JR, -1.0), (Dp, JL, 1.0)):
            T = J + Jc2
            P = Jc2 @ J
            P *= q
            if sign < 0:
                T += P
            else:
                T -= P
            T *= c
            np.add(T, _SignedIdentity(d, sign), out=out[a:b])


def _MatrixBlocks(grid):
    """``[(a, b, 0.25 h, h / -6), ...]`` (steps ``(b - a, 1, 1)``) of the blocks of
    :func:`_NewtonMatrices`, made once per grid."""
    cached = grid.__dict__.get("_matrix_blocks")
    if cached is None:
        K = grid.h.size
        cached = []
        for a in range(0, K, _BLOCK):
            b = min(K, a + _BLOCK)
            hh = grid.h[a:b, None, None]
            cached.append((a, b, 0.25 * hh, hh / -6.0))
        grid._matrix_blocks = cached
    return cached


_IDENTITIES = {}


def _SignedIdentity(d, sign):
    """``sign * I`` as a ``(1, d, d)`` array (read-only, made once per size)."""
    key = (d, sign)
    I = _IDENTITIES.get(key)
    if I is None:
        I = sign * np.eye(d)[None]
        I.flags.writeable = False
        I = _IDENTITIES.setdefault(key, I)
    return I


def _WithJacobians(rd, grid, it):
    """The iterate ``it`` (evaluated without Jacobians) with the node Jacobians and the Newton
    matrices: only the nodes are evaluated again (the midpoints and the defects are values)."""
    if it.nodes.zdot_z is not None:
        return it
    guess = (it.nodes.u, it.left.u) if _UsesGuess(rd) else None
    nodes, left_only, left = _EvaluateNodes(rd, grid, it.z, True, guess)
    return _Iterate(it.z, nodes, left, left_only, it.mid, it.D, grid)


def _Points(it, grid):
    """(times, evaluation) of every evaluated point of an iterate."""
    pts = [(grid.times, it.nodes), (grid.tc, it.mid)]
    if it.left_only is not None:
        pts.append((grid.times[grid.left], it.left_only))
    return pts


def _SampleRates(rd, ev, Y, sl):
    """``(xdot, udot)`` at the samples ``sl`` of an evaluation ``ev`` (with Jacobians) at the stack
    ``Y`` (orders ``0 .. p+1``)."""
    p, m = rd.max_order, rd.num_inputs
    Yd = Y[1:, :, sl]  # orders 1..p+1 in slots 0..p
    K = Yd.shape[2]
    flat = Yd.reshape((p + 1) * m, K)
    if ev.x_Y is not None:  # a nonlinear map x = X(Y, z): its per-sample Jacobians
        xdot = (np.einsum("kab,bk->ak", ev.x_Y[sl], flat)
                + np.einsum("kab,bk->ak", ev.x_z[sl], ev.zdot[:, sl]))
    else:
        xdot = rd.StateRate(Yd, ev.zdot[:, sl])
    udot = (np.einsum("kab,bk->ak", ev.u_Y[sl], flat)
            + np.einsum("kab,bk->ak", ev.u_z[sl], ev.zdot[:, sl]))
    return xdot, udot
