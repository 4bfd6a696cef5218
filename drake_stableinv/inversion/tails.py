"""Exact tails of the nonlinear stable inverse: the closed-form solution where the reference rests.

Before the move the reference rests at ``y0`` and the solution of the reference dynamics lies on
the unstable manifold of the start equilibrium ``z_a`` (it tends to ``z_a`` backward in time);
after the move it lies on the stable manifold of the end equilibrium ``z_b``.  Near an equilibrium
the zero dynamics is linear to first order, so there the solution is the decaying solution of the
zero dynamics linearized at the equilibrium, in closed form as in the exact linear inverse
(:mod:`drake_stableinv.inversion.linear`):

    z(t) = z_a + Q_u exp(T_u (t - t_1)) w_1  (t <= t_1),
    z(t) = z_b + Q_s exp(T_s (t - t_2)) w_2  (t >= t_2),

with ``Q_u, T_u`` (``Q_s, T_s``) the invariant-subspace part of an ordered real Schur decomposition
of the linearized zero dynamics (the same subspaces as the boundary conditions (A.6)-(A.9)), and
``x = X(Y_rest, z)``, ``u = U(Y_rest, z)`` of the reference dynamics at rest.  Only the part
``[t_1, t_2]`` around the move is collocated, with the boundary conditions at the junctions.

The junctions are where the nonlinear part is below the tolerance (:func:`_JunctionDistance`): along
the closed form the remainder ``R = Phi(z) - A (z - z_eq)`` (``O(|z - z_eq|^2)``, the curvature of
the reference dynamics) is evaluated, and the error of a linear tail from a candidate junction on
is estimated by the response of the linearized zero dynamics to ``R`` (:func:`_Offsets`): in the
modes that the junction's boundary condition sets to zero (the stable ones before the move, the
unstable ones after it) the true solution is offset by the integral of ``R`` carried by those
modes from beyond the junction; in the others the quasi-static ``R / lambda``.  The junction is
the innermost point from which on that error, in ``z``, ``x = X(Y, z)`` and ``u = U(Y, z)``, stays
below ``0.1`` times the tolerance relative to their excursions (the input in the tails is ``U`` of
the closed-form ``z``).  The collocated solution starts on ``[t0, tf]`` and is lengthened to the
junctions the closed form predicts.

The tails are returned as cubic-Hermite pieces in the same ``PiecewisePolynomial`` as the
collocated part (:func:`_TailPieces`), with the closed form's values and derivatives at their
breaks and lengths from the interpolation error bound ``H^4 / 384 max |f^(4)|`` (the fourth
derivative bounded by the modes' amplitudes): they reproduce the closed form to ``0.1`` times the
tolerance and grow as the tails decay.  (Drake's ``ExponentialPlusPiecewisePolynomial`` evaluates
the closed form itself but has no derivatives or slices, which Approach I and the Chapter 7
tracking use; a Python ``Trajectory`` subclass would call back into Python at every evaluation of
a ``TrajectorySource``; cubic-Hermite pieces keep ``result.times`` a sampling on which the
trajectories can be resampled, as ``control.approaches`` does.)  The window ends are checked on
the closed form: a default window on which the tails have not decayed to the tolerance is
lengthened without solving again.
"""

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.inversion._batch import _KFirst, _LinBlas
from drake_stableinv.inversion.equilibria import _RestStack
from drake_stableinv.inversion.reference_dynamics import (
    MechanicalReferenceDynamics,
    SystemReferenceDynamics,
    _EvaluateValues,
)

__all__ = []

#: The linear tail's error is kept below this fraction of the tolerance.
_JUNCTION_MARGIN = 0.1
#: The cubic-Hermite pieces reproduce the closed form to this fraction of the tolerance.
_PIECE_MARGIN = 0.1


@dataclass
class _Tail:
    """The closed form on one side of the move: ``z(t) = z_eq + Q exp(T (t - t_join)) w``."""

    side: str  # "pre" (before the move, t <= t_join) or "post" (t >= t_join)
    t_join: float
    z_eq: np.ndarray  # (d,)
    x_eq: np.ndarray  # (n,)
    u_eq: np.ndarray  # (m,)
    Q: np.ndarray  # (d, k) orthonormal basis of the invariant subspace
    T: np.ndarray  # (k, k)
    w: np.ndarray  # (k,)
    Xz: np.ndarray  # (n, d)
    Uz: np.ndarray  # (m, d) at the equilibrium
    rd: object  # the ReferenceDynamics: u = U(rest at y_eq, z)
    y_eq: np.ndarray  # (m,) the output at rest

    @property
    def sign(self) -> float:
        """``+1`` after the move (time runs away from the junction), ``-1`` before it."""
        return 1.0 if self.side == "post" else -1.0

    def Z(self, s) -> np.ndarray:
        """``z - z_eq`` at the distances ``s >= 0`` from the junction, ``(d, K)``."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if not self.w.size:
            return np.zeros((self.z_eq.size, s.size))
        lam, V, c = self._Modes()
        if lam is not None:
            W = np.real(_Product(V, c[:, None] * np.exp(np.outer(lam, self.sign * s))))
        else:
            W = np.column_stack([scipy.linalg.expm(self.T * (self.sign * si)) @ self.w
                                 for si in s])
        return _LinBlas(self.Q, W)

    def XU(self, s, rates=False):
        """``(x (n, K), u (m, K))`` at the distances ``s`` from the junction (with ``rates`` also
        ``(xdot, udot)``): ``x`` affine in ``z``, ``u = U(rest, z)`` of the reference dynamics."""
        dz = self.Z(s)
        x = self.x_eq[:, None] + _LinBlas(self.Xz, dz)
        K = dz.shape[1]
        Y = np.repeat(_RestStack(self.rd, self.y_eq), K, axis=2)
        u_guess = self.u_eq[:, None] + self.Uz @ dz
        if not rates:  # the values only (bit for bit those of the full evaluation)
            return x, _EvaluateValues(self.rd, Y, self.z_eq[:, None] + dz, ("u",), u_guess).u
        ev = self.rd.Evaluate(Y, self.z_eq[:, None] + dz, jacobian=True, u_guess=u_guess)
        zdot = _LinBlas(self.Q, self.T @ _LinBlas(self.Q.T, dz))
        return x, ev.u, _LinBlas(self.Xz, zdot), np.einsum("kab,bk->ak", ev.u_z, zdot)

    def _Modes(self):
        """``(lambda, V, c)`` with ``T = V diag(lambda) V^-1``, ``c = V^-1 w`` (None when ``V`` is
        ill conditioned: then ``Z`` uses matrix exponentials)."""
        if not hasattr(self, "_modes"):
            key = (self.T.shape, self.T.tobytes())
            hit = _EIG.get(key)
            if hit is None:
                lam, V = np.linalg.eig(self.T)
                lam.setflags(write=False)  # shared by the tails of equal T
                V.setflags(write=False)
                hit = (lam, V, np.linalg.cond(V) < 1e8)
                if len(_EIG) >= _MODES_KEPT:
                    _EIG.clear()
                _EIG[key] = hit
            lam, V, ok = hit
            self._modes = (lam, V, np.linalg.solve(V, self.w.astype(complex))) if ok else \
                (None, None, None)
        return self._modes

    def Density(self, s, sx, su, tol) -> np.ndarray:
        """Nodes per second ``(K,)`` that collocation needs at the distances ``s`` to follow this
        closed form to ``tol`` relative to ``(sx, su)``: for each mode of amplitude ``a``, the
        phase error of Hermite-Simpson ``a (h |lambda|)^4 |lambda| / (720 |Re lambda|)``
        accumulated over its decay time (the error constant of the (2, 2) Pade approximant)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if not self.w.size:
            return np.zeros(s.size)
        lam, V, c = self._Modes()
        if lam is None:
            lam = np.linalg.eigvals(self.T)
            amp = np.full(lam.size, np.linalg.norm(self.w))
        else:
            modes = self.Q @ (V * c[None, :])
            amp = np.maximum(_RowMax(self.Xz @ modes, sx), _RowMax(self.Uz @ modes, su))
        mag = np.maximum(np.abs(lam), 1e-300)
        damp = np.maximum(np.abs(lam.real), 1e-6 * mag)
        a = amp[:, None] * np.exp(np.outer(lam.real * self.sign, s))  # (k, K)
        rho = mag[:, None] * (a * mag[:, None] / (720.0 * damp[:, None] * tol)) ** 0.25
        return rho.max(axis=0)

    def Envelope(self, s, K, order=0) -> np.ndarray:
        """A bound ``(K_rows,)`` per row of ``|d^order/ds^order K (z - z_eq)|`` at the distances ``s``
        on (mode by mode, for each row: ``sum_j |K Q v_j c_j| |lambda_j|^order exp(Re(lambda_j)
        sign s)``)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if not self.w.size:
            return np.zeros((K.shape[0], s.size))
        lam, V, c = self._Modes()
        if lam is None:  # a crude bound through the norm of the exponential
            rate = float(np.max(np.real(np.linalg.eigvals(self.T)) * self.sign))
            nrm = np.abs(K @ self.Q).sum(axis=1)[:, None] * np.linalg.norm(self.w)
            return nrm * (np.linalg.norm(self.T, 2) ** order) * 10.0 * np.exp(rate * s)[None, :]
        G = np.abs((K @ self.Q) @ (V * c[None, :]))  # (rows, k)
        decay = np.exp(np.outer(np.real(lam) * self.sign, s))  # (k, K)
        return G @ ((np.abs(lam) ** order)[:, None] * decay)


def _RowMax(v, scale) -> np.ndarray:
    """``max_i |v_i| / scale_i`` per column of ``v (rows, K)``: ``scale`` a number or one per row
    (:func:`~drake_stableinv.inversion.adaptive._TailScales`: each state against its own
    excursion, so that a small component, e.g. a stiff bearing's deflection next to a motor's
    speed, is followed to the tolerance of its own size)."""
    v = np.abs(np.asarray(v))
    if v.ndim == 1:
        v = v[:, None]
    return (v / np.reshape(np.asarray(scale, dtype=float), (-1, 1))).max(axis=0) if v.size else \
        np.zeros(v.shape[1])


#: Largest ``a b K`` of one complex product ``(a, b) @ (b, K)`` of :func:`_Product`: a larger one
#: wakes OpenBLAS's threads (its complex threshold is lower than the real one of
#: :data:`~drake_stableinv.inversion._batch._GEMM_LIMIT`), which costs milliseconds (more on a
#: loaded machine) where the product costs microseconds.
_COMPLEX_GEMM_LIMIT = 1 << 15


def _Product(A, B) -> np.ndarray:
    """``A @ B`` of ``A (a, b)`` and ``B (b, K)`` in blocks of columns under the threading
    thresholds (real: :func:`~drake_stableinv.inversion._batch._LinBlas`): each column is the
    same product as in one call, so the values are those of ``A @ B``."""
    if not (np.iscomplexobj(A) or np.iscomplexobj(B)):
        return _LinBlas(A, B)
    a, b = A.shape
    K = B.shape[1]
    step = max(1, _COMPLEX_GEMM_LIMIT // max(1, a * b))
    if K <= step:
        return A @ B
    out = np.empty((a, K), dtype=np.result_type(A, B))
    for s in range(0, K, step):
        np.matmul(A, B[:, s : s + step], out=out[:, s : s + step])
    return out


#: Modal decompositions of the linearized zero dynamics (:func:`_ModesOf`), by value.
_MODES = {}
#: Eigendecompositions of the tails' ``T`` (:meth:`_Tail._Modes`), by value.
_EIG = {}
_MODES_KEPT = 32


def _ModesOf(A):
    """``(lambda, V)`` of ``A = V diag(lambda) V^-1``, or ``(lambda, None)`` when ``V`` is ill
    conditioned (``cond > 1e8``); kept by the value of ``A`` (the same two equilibria serve every
    criterion of a call)."""
    return _ModalData(A)[:2]


def _ModalData(A):
    """``(lambda, V, sel, weight, W)``: :func:`_ModesOf`, the modes ``sel`` that represent a real
    ``V diag(.) V^-1 R`` (one of each conjugate pair, of weight 2, and the real ones, of weight
    1: ``V c = Re(V[:, sel] (weight c[sel]))`` for the modal coefficients of a real vector) and
    their rows ``W = (V^-1)[sel]``; kept by the value of ``A``."""
    key = (A.shape, A.tobytes())
    hit = _MODES.get(key)
    if hit is None:
        lam, V = np.linalg.eig(A)
        if np.linalg.cond(V) > 1e8:
            hit = (lam, None, None, None, None)
        else:
            sel = np.arange(lam.size)
            if np.iscomplexobj(V):  # eig pairs a complex eigenvalue with its conjugate next
                upper = np.nonzero(lam.imag > 0)[0]
                paired = upper.size and upper[-1] + 1 < lam.size and np.all(
                    lam[upper + 1] == np.conj(lam[upper])) and np.all(
                    V[:, upper + 1] == np.conj(V[:, upper]))
                if paired:
                    sel = np.nonzero(lam.imag >= 0)[0]
            weight = np.where(lam[sel].imag > 0, 2.0, 1.0) if sel.size < lam.size else \
                np.ones(sel.size)
            hit = (lam, V, sel, weight, np.linalg.inv(V)[sel])
        if len(_MODES) >= _MODES_KEPT:
            _MODES.clear()
        _MODES[key] = hit
    return hit


def _RealOfModes(V, sel, weight, c):
    """``Re(V[:, sel] (weight c))`` ``(d, K)`` by real products (:func:`_ModalData`)."""
    Vs = V[:, sel]
    wc = weight[:, None] * c
    out = _LinBlas(np.ascontiguousarray(Vs.real), np.ascontiguousarray(wc.real))
    if np.iscomplexobj(Vs):
        out -= _LinBlas(np.ascontiguousarray(Vs.imag), np.ascontiguousarray(wc.imag))
    return out


def _ModalOf(W, R):
    """``W R`` ``(k, K)`` of complex rows ``W (k, d)`` and a real ``R (d, K)`` by real products."""
    R = np.ascontiguousarray(R, dtype=float)
    out = np.empty((W.shape[0], R.shape[1]), dtype=complex)
    out.real = _LinBlas(np.ascontiguousarray(W.real), R)
    out.imag = _LinBlas(np.ascontiguousarray(W.imag), R)
    return out


def _SchurPart(A, side):
    """``(Q (d, k), T (k, k))``: the unstable (``"pre"``) or stable (``"post"``) invariant subspace
    of ``A`` from an ordered real Schur decomposition."""
    d = A.shape[0]
    if d == 0:
        return np.zeros((0, 0)), np.zeros((0, 0))
    key = (side, A.shape, A.tobytes())
    hit = _SCHUR.get(key)
    if hit is None:
        Tfull, Q, k = scipy.linalg.schur(A, output="real", sort="rhp" if side == "pre" else "lhp")
        hit = (Q[:, :k].copy(), Tfull[:k, :k].copy())
        if len(_SCHUR) >= _MODES_KEPT:
            _SCHUR.clear()
        _SCHUR[key] = hit
    return hit[0].copy(), hit[1].copy()


#: Invariant subspaces (:func:`_SchurPart`) by the value of the matrix and the side: the same
#: equilibria serve every lengthening of the collocated span and every call on them.
_SCHUR = {}


def _MakeTail(side, t_join, z_join, eq, rd, x_eq, u_eq, y_eq):
    """The closed form through ``z_join`` at ``t_join``, projected on the invariant subspace of
    the equilibrium ``eq`` (an ``_Equilibrium`` at rest at ``y_eq``)."""
    A = eq.ev.zdot_z[0]
    Q, T = _SchurPart(A, side)
    w = Q.T @ (np.asarray(z_join, dtype=float) - eq.z)
    Uz = eq.ev.u_z[0] if eq.ev.u_z is not None else np.zeros((u_eq.size, eq.z.size))
    # a nonlinear map x = X(Y, z) (nonlinear outputs): its Jacobian at this equilibrium
    Xz = eq.ev.x_z[0] if eq.ev.x_z is not None else rd.StateJacobian()
    return _Tail(side, float(t_join), eq.z.copy(), np.asarray(x_eq, float).copy(),
                 np.asarray(u_eq, float).copy(), Q, T, w, Xz, Uz, rd,
                 np.asarray(y_eq, dtype=float).copy())


def _Remainder(dz, tail, eq):
    """``R = Phi(rest, z_eq + dz) - Phi(rest, z_eq) - A dz`` ``(d, K)``: the nonlinear part."""
    K = dz.shape[1]
    zdot = _EvaluateValues(tail.rd, np.repeat(_RestStack(tail.rd, tail.y_eq), K, axis=2),
                           eq.z[:, None] + dz, ("zdot",), tail.u_eq[:, None] + tail.Uz @ dz).zdot
    return zdot - eq.ev.zdot[:, :1] - _LinBlas(eq.ev.zdot_z[0], dz)


def _Offsets(side, s, R, eq, modal=False):
    """The error ``(d, K)`` of a linear tail from each distance ``s_j`` (increasing) on, for the
    remainders ``R (d, K)`` at the distances ``s``: in the modes the junction's boundary condition
    fixes (before the move the stable ones, after it the unstable ones) the response of the
    linearized zero dynamics to ``R`` from beyond ``s_j``, ``int_(s_j)^inf exp(mu (s - s_j)) R
    ds`` (``mu = lambda`` forward from the past, ``-lambda`` backward from the future; ``R``
    piecewise linear), which the boundary condition leaves out; in the other modes the
    quasi-static response ``R / lambda``.  Ill-conditioned eigenvectors: ``|R| / min |lambda|``
    in every component.  With ``modal``: ``(q, c)``, ``c (d, K)`` the offsets in the modes (None
    for ill-conditioned eigenvectors)."""
    lam, V, sel, weight, W = _ModalData(eq.ev.zdot_z[0])
    if V is None:
        q = np.abs(R) / max(float(np.min(np.abs(lam))), 1e-12)
        return (q, None) if modal else q
    # the modal remainders of one mode of each conjugate pair (R is real)
    c = _ModalOffsets(side, s, _ModalOf(W, R), lam[sel])
    q = _RealOfModes(V, sel, weight, c)
    return (q, c) if modal else q


def _ModalOffsets(side, s, g, lam, end=None):
    """The offsets ``c (d, K)`` in the modes of :func:`_Offsets` for the modal remainders ``g
    (d, K)`` at the distances ``s``; ``end``: those of the modes the boundary condition fixes
    at the last distance (None: a constant remainder beyond it)."""
    pick = lam.real < 0 if side == "pre" else lam.real > 0
    mu = np.where(side == "pre", lam, -lam)[pick][:, None]
    c = -g / lam[:, None]
    gp = g[pick]
    if gp.size:
        cp = np.empty_like(gp)
        # beyond the profile: a constant remainder
        cp[:, -1] = gp[:, -1] / -mu[:, 0] if end is None else end
        D = np.diff(s)[None, :]
        z = mu * D
        E = np.exp(z)
        small = np.abs(z) < 1e-4
        if small.any():
            zs = np.where(small, 1.0, z)
            I0 = np.where(small, D * (1 + z / 2), D * np.expm1(zs) / zs)  # int_0^D e^(mu t) dt
            I1 = np.where(small, D * D * (0.5 + z / 3), D * D * (E * (zs - 1) + 1) / (zs * zs))
        else:  # the same values without the series of the short steps
            I0 = D * np.expm1(z) / z
            I1 = D * D * (E * (z - 1) + 1) / (z * z)
        slope = (gp[:, 1:] - gp[:, :-1]) / D
        inc = gp[:, :-1] * I0 + slope * I1
        _BackwardRecurrence(cp, mu[:, 0], s, inc)
        c[pick] = cp
    return c


def _JoinedOffsets(side, s_in, R_in, s_out, profile, eq):
    """The offsets :func:`_Offsets` ``(d, K_in + K_out - 1)`` on the distances ``s_in``
    (increasing, the last one ``s_out[0]``) followed by ``s_out[1:]``, with the remainders
    ``R_in`` at ``s_in`` and a closed-form profile (:func:`_ClosedForm`, its offsets computed)
    at ``s_out``: beyond ``s_out[0]`` the offsets depend on the remainders there only, so they
    are the profile's (its recurrence continued over ``s_in``)."""
    q_out, c_out, R_out = profile["q"], profile["c"], profile["R"]
    lam, V, sel, weight, W = _ModalData(eq.ev.zdot_z[0])
    if V is None:
        q_in = np.abs(R_in) / max(float(np.min(np.abs(lam))), 1e-12)
        return np.concatenate([q_in, q_out[:, 1:]], axis=1)
    lam = lam[sel]
    pick = lam.real < 0 if side == "pre" else lam.real > 0
    s = np.concatenate([s_in, s_out[1:2]])
    g = _ModalOf(W, np.concatenate([R_in, R_out[:, 1:2]], axis=1))
    c = _ModalOffsets(side, s, g, lam, end=c_out[pick, 1])
    return np.concatenate([_RealOfModes(V, sel, weight, c[:, :-1]), q_out[:, 1:]], axis=1)


#: Largest ``|Re mu| (s_b - s_a)`` of a block of :func:`_BackwardRecurrence`: its scaled
#: exponentials stay within ``exp(+-64)``, far from overflow.
_BLOCK_DECAY = 64.0


def _BackwardRecurrence(cp, mu, s, inc):
    """Fill ``cp[:, :-1]`` from ``cp[:, -1]`` by ``cp_j = exp(mu (s_(j+1) - s_j)) cp_(j+1) +
    inc_j`` (``Re mu <= 0``) without a loop over ``j``: ``cp_j = exp(mu (s_b - s_j)) cp_b +
    sum_(j <= k < b) exp(mu (s_k - s_j)) inc_k`` in blocks ``[a, b]`` short enough that the
    exponentials scaled to ``s_a`` stay finite (:data:`_BLOCK_DECAY`), one reverse cumulative sum
    per block."""
    K = s.size
    rate = max(float(np.max(np.abs(mu.real))) if mu.size else 0.0, 1e-300)
    b = K - 1
    while b > 0:
        a = int(np.searchsorted(s, s[b] - _BLOCK_DECAY / rate, side="left"))
        a = min(max(a, 0), b - 1)
        d = s[a:b + 1] - s[a]  # (L + 1,) from the block's start
        w = np.exp(mu[:, None] * d[None, :])  # exp(mu (s_k - s_a))
        terms = w[:, :-1] * inc[:, a:b]
        tail = np.cumsum(terms[:, ::-1], axis=1)[:, ::-1]  # sum over a <= j <= k < b
        cp[:, a:b] = (tail + w[:, -1:] * cp[:, b:b + 1]) / w[:, :-1]
        b = a


def _CriterionAt(side, s, dz, tail, eq, scales, R=None):
    """Estimated relative error ``(K,)`` of the closed form (module docstring) from the
    distances ``s`` from the move (increasing) on, for the deviations ``dz (d, K)`` from the
    equilibrium ``eq`` there: ``max(|q| / s_z, |X_z q| / s_x, |U_z q| / s_u)`` of the
    offsets ``q`` (:func:`_Offsets`) of the remainders ``R (d, K)`` there (None: evaluated,
    :func:`_Remainder`)."""
    if R is None:
        R = _Remainder(dz, tail, eq)
    return _CriterionOf(_Offsets(side, np.asarray(s, dtype=float), R, eq), tail, scales)


def _CriterionOf(q, tail, scales):
    """``max(|q| / s_z, |X_z q| / s_x, |U_z q| / s_u)`` ``(K,)`` of the offsets ``q (d, K)``."""
    s_z, s_u, s_x = scales
    out = np.maximum(np.abs(q).max(axis=0) / s_z, _RowMax(_LinBlas(tail.Uz, q), s_u))
    out = np.maximum(out, _RowMax(_LinBlas(tail.Xz, q), s_x))
    return np.where(np.isfinite(out), out, np.inf)


def _ProfileGrid(tail, length, max_points=8000):
    """Distances ``0 .. length`` that resolve the excited modes' oscillations (and their
    quadratic products): steps ``0.25 / (2 max |lambda|)`` over the modes within 1e-6 of the
    largest amplitude there, at most ``length / 400`` (at most ``max_points`` points)."""
    lam, V, c = tail._Modes()
    if lam is None or not tail.w.size or length <= 0:
        return np.linspace(0.0, max(length, 0.0), 401)
    amp = np.abs(tail.Q @ (V * c[None, :])).max(axis=0)
    s = np.linspace(0.0, length, 4001)
    mag, rate = np.abs(lam), np.real(lam) * tail.sign
    if mag.min() == mag.max() and np.all(np.isfinite(amp)) and np.all(rate <= 0):
        # one speed (a real mode, a conjugate pair): the largest amplitude is excited
        om = np.full(s.size, 2.0 * mag[0])
    else:
        a = amp[:, None] * np.exp(np.outer(rate, s))  # (k, K)
        excited = a >= 1e-6 * a.max(axis=0)[None, :]
        om = 2.0 * np.max(np.where(excited, mag[:, None], 0.0), axis=0)
    rho = np.maximum(400.0 / length, 4.0 * om)  # points per unit distance
    C = np.concatenate([[0.0], np.cumsum(0.5 * (rho[1:] + rho[:-1]) * np.diff(s))])
    n = int(min(max_points - 1, max(400, np.ceil(C[-1]))))
    out = np.interp(np.linspace(0.0, C[-1], n + 1), C, s)
    out[0], out[-1] = 0.0, length
    return out


#: Closed-form profiles kept per tail (:func:`_ClosedForm`).
_PROFILES_KEPT = 4


def _ClosedForm(tail, length, eq):
    """``{"s", "dz", "R"}``: the distances ``s = _ProfileGrid(tail, length)``, the closed form's
    ``z - z_eq`` and the remainders :func:`_Remainder` there (and ``"q"``, ``"c"``, the offsets
    of :func:`_Offsets`, once :func:`_CriterionProfile` computed them); the last few are kept on
    the tail (the tolerance table profiles the closed form of the final tails again, up to the
    window of the smallest tolerance: the same profile when the junction criterion of the solve
    went as far, a window of that tolerance given)."""
    kept = tail.__dict__.setdefault("_profiles", [])
    for key, prof in kept:
        if key == (length, id(eq)):
            return prof
    s = _ProfileGrid(tail, length)
    dz = tail.Z(s)
    prof = {"s": s, "dz": dz, "R": _Remainder(dz, tail, eq)}
    kept.append(((length, id(eq)), prof))
    del kept[:-_PROFILES_KEPT]
    return prof


def _KeptLength(tail, length, eq):
    """A length of a profile kept on ``tail`` (:func:`_ClosedForm`) that equals ``length`` to
    rounding (a window end minus the move's end against the window's own length), else
    ``length``."""
    for (L, eq_id), _ in tail.__dict__.get("_profiles", []):
        if eq_id == id(eq) and abs(L - length) <= 8.0 * np.finfo(float).eps * abs(length):
            return L
    return length


def _CriterionProfile(tail, length, eq, scales):
    """``(s, c)``: the estimated relative error ``c`` of the linear tail from the distances ``s``
    from ``tail.t_join`` (up to ``length``) on, on the closed form."""
    prof = _ClosedForm(tail, length, eq)
    if "q" not in prof:
        prof["q"], prof["c"] = _Offsets(tail.side, prof["s"], prof["R"], eq, modal=True)
    return prof["s"], _CriterionOf(prof["q"], tail, scales)


def _DistanceOf(s, c, tol):
    """The distance beyond which ``c <= _JUNCTION_MARGIN tol`` on the profile ``(s, c)``: 0 when
    it holds everywhere, ``s[-1]`` when it fails at the end."""
    bad = np.nonzero(c > _JUNCTION_MARGIN * tol)[0]
    if not bad.size:
        return 0.0
    j = bad[-1]
    return float(s[j + 1]) if j + 1 < s.size else float(s[-1])


def _JunctionDistance(tail, length, eq, scales, tol):
    """The distance from ``tail.t_join`` (at most ``length``) beyond which the linear tail's
    estimated error stays below ``_JUNCTION_MARGIN tol`` on the closed form: 0 when it holds
    from the junction on, ``length`` when it never does."""
    if length <= 0 or not tail.w.size:
        return 0.0
    return _DistanceOf(*_CriterionProfile(tail, length, eq, scales), tol)


def _Deviation(tail, s, sx, su):
    """Relative deviation ``(K,)`` of the tail from its equilibrium at the distances ``s``."""
    x, u = tail.XU(s)
    return np.maximum(np.abs(x - tail.x_eq[:, None]).max(axis=0) / sx,
                      np.abs(u - tail.u_eq[:, None]).max(axis=0) / su)


def _DecayedDistance(tail, sx, su, tol, start):
    """A distance from the junction (at least ``start``) where the tail's envelope has decayed to
    half of ``tol`` relative to ``(sx, su)`` and stays there: the exact window needed."""
    if not tail.w.size:
        return start
    s = max(start, 1e-3) * 1.05 ** np.arange(600)  # up to 5e12 times start
    env = np.maximum(tail.Envelope(s, tail.Xz).max(axis=0) / sx,
                     tail.Envelope(s, tail.Uz).max(axis=0) / su)
    bad = np.nonzero(env > 0.5 * tol)[0]
    if not bad.size:
        return float(max(start, 1e-3)) if start > 0 else 0.0
    return float(s[min(bad[-1] + 1, s.size - 1)])


def _PieceLengths(tail, length, sx, su, tol):
    """Increasing distances ``0 = s_0 < ... < s_P = length`` of the cubic-Hermite pieces (module
    docstring): ``H^4 / 384 max |f^(4)| <= _PIECE_MARGIN tol`` relative to ``(sx, su)``, the
    fourth derivative bounded at the piece's end nearer to the junction."""
    target = _PIECE_MARGIN * tol
    s = 0.0
    out = [0.0]
    bound = _FourthDerivativeBound(tail, sx, su)
    while s < length * (1 - 1e-12):
        B = max(bound(s), 1e-300)
        H = (384.0 * target / B) ** 0.25
        s = min(length, s + max(H, 1e-9 * max(1.0, length)))
        out.append(s)
    return np.array(out)


def _FourthDerivativeBound(tail, sx, su):
    """``B(s)``: ``max`` of :meth:`_Tail.Envelope` of order 4 of ``x`` and ``u`` relative to
    ``(sx, su)`` at one distance ``s``, with the modal gains computed once (the same numbers as
    the envelope; :func:`_PieceLengths` asks for it once per piece)."""
    lam, V, c = tail._Modes()
    if lam is None:
        return lambda s: max(float(_RowMax(tail.Envelope(s, tail.Xz, 4), sx).max()),
                             float(_RowMax(tail.Envelope(s, tail.Uz, 4), su).max()))
    Gx = np.abs((tail.Xz @ tail.Q) @ (V * c[None, :]))
    Gu = np.abs((tail.Uz @ tail.Q) @ (V * c[None, :]))
    # one product for the rows of x and u, each against its own scale (the gains are >= 0)
    G = np.vstack([Gx, Gu])
    scale = np.concatenate([np.broadcast_to(np.asarray(sx, dtype=float).ravel(), Gx.shape[:1]),
                            np.broadcast_to(np.asarray(su, dtype=float).ravel(), Gu.shape[:1])])
    rate, gain = np.real(lam) * tail.sign, np.abs(lam) ** 4
    if not G.shape[0]:
        return lambda s: 0.0

    def bound(s):
        return float((G @ (gain * np.exp(rate * float(s))) / scale).max())

    return bound


def _TailPieces(tail, t_end, sx, su, tol, gamma=None):
    """``(x_pp, u_pp, nu_pp or None, times, x, u, xdot)``: cubic-Hermite ``PiecewisePolynomial``
    of the tail between the junction and the window end ``t_end``, with the closed form's values
    and derivatives at the ``times`` (increasing); None for an empty tail.  ``nu = u - gamma(x)``
    with a feedback ``gamma = (gamma(x), gamma_x(x))``."""
    length = abs(t_end - tail.t_join)
    if length <= 0:
        return None
    s = _PieceLengths(tail, length, sx, su, tol)
    if tail.side == "pre":
        s = s[::-1]
    times = tail.t_join + tail.sign * s
    if tail.side == "post":
        times[0], times[-1] = tail.t_join, t_end  # exactly: the pieces are concatenated
    else:
        times[0], times[-1] = t_end, tail.t_join
    x, u, xdot, udot = tail.XU(s, rates=True)
    x_pp = PiecewisePolynomial.CubicHermite(times, x, xdot)
    u_pp = PiecewisePolynomial.CubicHermite(times, u, udot)
    nu_pp = None
    if gamma is not None:
        nu = u - gamma[0](x)
        nudot = udot - np.einsum("kab,bk->ak", gamma[1](x), xdot)
        nu_pp = PiecewisePolynomial.CubicHermite(times, nu, nudot)
    return x_pp, u_pp, nu_pp, times, x, u, xdot


def _ModelDerivatives(rd, x, u):
    """``xdot (n, K)`` at the states ``x (n, K)`` and inputs ``u (m, K)`` of the model the
    reference dynamics ``rd`` evaluates, batched on its fast path: ``[v; M^-1 (B u - c)]`` of a
    mechanical model (its compiled or batch-hook ``M``, ``c``), ``F(x, u)`` of a Drake system's;
    None on the per-sample path (``fast_path="none"``) or for another reference dynamics."""
    if getattr(rd, "fast_path", "none") == "none":
        return None
    if isinstance(rd, MechanicalReferenceDynamics):
        terms = rd._terms
        nq = terms.num_positions
        M, c = terms.Terms(x[:nq], x[nq:], False)
        rhs = _LinBlas(terms.B, u) - c
        a = np.linalg.solve(_KFirst(M), rhs.T[:, :, None])[:, :, 0].T
        return np.concatenate([x[nq:], a])
    if isinstance(rd, SystemReferenceDynamics):
        return rd._lin.Linearize(x, u, False)[0]
    return None
