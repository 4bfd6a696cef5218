"""Reference (internal) dynamics along a reference output, for the nonlinear inverses.

Along ``y == y_d`` a control-affine system ``xdot = f(x) + g(x) u``, ``y = h(x)`` with vector
relative degree ``r`` has the state ``x = X(Y_d, z)``, where ``Y_d`` stacks the reference and its
derivatives and ``z`` (``d = n - sum(r)`` components) is the internal state, and the input is fixed
by ``y^(r) = y_d^(r)`` (2.24).  ``z`` obeys the *reference dynamics* (2.25), (2.27)

    zdot = Phi(Y_d(t), z),        u = U(Y_d(t), z),

which becomes the zero dynamics (2.28) where ``y_d`` is at rest.  The stable inverse is the solution
of (2.29) with the boundary conditions (2.30); :mod:`drake_stableinv.inversion.nonlinear` solves it.
This module provides ``Phi``, ``U`` and their Jacobians, batched over samples, through one small
protocol, :class:`ReferenceDynamics`, with two generic constructions:

- :class:`MechanicalReferenceDynamics`, for a model ``M(q) qdd + c(q, v) = B u``, ``y = C q`` with
  constant ``B`` and ``C`` (the :class:`~drake_stableinv.inversion.mechanical.MechanicalModel`
  protocol).  With ``N`` an orthonormal basis of ``ker C``, ``C^+`` the pseudo-inverse of ``C`` and
  ``B_perp`` an orthonormal basis of ``ker B^T``, ``q = C^+ y + N eta``, ``z = [eta, etadot]`` and

      eta_dd = -(B_perp^T M N)^-1 B_perp^T (M C^+ y_dd + c(q, v)),
      u      = B^+ (M (C^+ y_dd + N eta_dd) + c(q, v)),

  i.e. the rows of ``M qdd + c = B u`` that ``B`` does not reach give the internal dynamics and the
  others the inverse torque.  ``B_perp^T M N`` is singular exactly when the decoupling matrix
  ``C M^-1 B`` (2.13) is, whose smallest singular value monitors the relative degree.
- :class:`SystemReferenceDynamics`, for any Drake system that converts to AutoDiffXd, whose outputs
  and their first ``r_i - 1`` derivatives are *linear* in the state (``xi = Xi x``: every
  mechanical system with ``y = C q``, a cart-pole with ``y = x + L theta``, every LTI system).  With
  ``Xi``, ``P = Xi^+`` and ``N = ker Xi`` of the linear normal form at the start equilibrium
  ``x0``, ``x = x0 + P (xi_d - xi0) + N z`` and, with ``R`` the rows ``C_i A^(r_i - 1)`` of ``Xi``,

      u = (R g(x))^-1 (y_d^(r) - R f(x)),        zdot = N^T (f(x) + g(x) u).

  Only ``f``, ``g`` and the Jacobian ``df/dx`` are needed (no Lie derivatives of higher order).
  Whether ``xi`` really is linear is checked at every evaluation (``consistency``).

How the model is evaluated at many samples (batch hooks, compiled symbolic equations or per-sample
AutoDiff: the ``fast_path`` option) is the subject of :mod:`drake_stableinv.inversion.evaluation`.

All arrays follow one layout: samples on the last axis (``(n, K)``), stacks of matrices on the first
(``(K, a, b)``).  ``Y`` is the reference-derivative stack ``(p + 1, m, K)``, ``Y[k, i] =
y_i^(k)``, ``p = max(r)``; Jacobians with respect to ``Y`` use the flat index ``k m + i``.
"""

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from drake_stableinv.inversion._batch import (
    _BatchSigma,
    _BatchSigmaOfInverse,
    _InBlocks,
    _Lin,
    _LinBlas,
    _MatConstBlas,
    _MatMatStack,
    _MatVecStack,
    _SafeInverse,
    _SafeSolve,
    _Singular,
)
from drake_stableinv.inversion.evaluation import (
    _MechanicalMatrices,
    _MechanicalTerms,
    _SystemLinearizer,
)

__all__ = [
    "ReferenceDynamics",
    "ReferenceEvaluation",
    "MechanicalReferenceDynamics",
    "SystemReferenceDynamics",
]


@dataclass
class ReferenceEvaluation:
    """``Phi``, ``U`` (and optionally their Jacobians) at ``K`` points ``(Y, z)``.

    Attributes
    ----------
    zdot : (d, K) ndarray
        ``Phi(Y, z)``.
    u : (m, K) ndarray
        ``U(Y, z)``, the full input (not a deviation).
    x : (n, K) ndarray
        The state ``X(Y, z)``.
    sigma : (K,) ndarray
        Smallest singular value of the decoupling matrix ``beta`` (2.13) at each point.
    det_sign : (K,) ndarray
        Sign of its determinant (a change of sign along a trajectory is a loss of relative degree).
    zdot_z, u_z : (K, d, d), (K, m, d) ndarray or None
        Jacobians with respect to ``z``.
    zdot_Y, u_Y : (K, d, (p+1) m), (K, m, (p+1) m) ndarray or None
        Jacobians with respect to the flattened ``Y`` (index ``k m + i``).
    consistency : (K,) ndarray
        Residual of the assumptions of the construction at each point (0 when exact), e.g. for
        :class:`SystemReferenceDynamics` ``|Xi_k (f + g u) - xi_d^(k+1)|`` of the non-top rows.
    chart : (K,) ndarray or None
        For a nonlinear map ``x = X(Y, z)``: ``sigma_min`` of its Jacobian relative to the start
        (negative where its determinant changed sign, NaN where ``X`` could not be solved); None
        for an affine map.
    x_z, x_Y : (K, n, d), (K, n, (p+1) m) ndarray or None
        Jacobians of ``X`` with respect to ``z`` and ``Y`` for a nonlinear map (with
        ``jacobian=True``); None for an affine map (``StateJacobian`` and ``StateRate``).
    """

    zdot: np.ndarray
    u: np.ndarray
    x: np.ndarray
    sigma: np.ndarray
    det_sign: np.ndarray
    zdot_z: np.ndarray | None = None
    u_z: np.ndarray | None = None
    zdot_Y: np.ndarray | None = None
    u_Y: np.ndarray | None = None
    consistency: np.ndarray | None = None
    chart: np.ndarray | None = None
    x_z: np.ndarray | None = None
    x_Y: np.ndarray | None = None

    def Take(self, idx) -> "ReferenceEvaluation":
        """The evaluation at the points ``idx`` (an index array).

        Parameters
        ----------
        idx : int ndarray or slice
            Indices of the points to keep, along the sample axis (the last axis of ``zdot``,
            ``u``, ``x``, the first of ``sigma``, ``det_sign``, ``consistency`` and of the
            Jacobian stacks); a slice gives views of this evaluation's arrays.

        Returns
        -------
        ReferenceEvaluation
            The ``len(idx)`` points in the order of ``idx``; fields that are None stay None.
        """

        def cols(a):
            return None if a is None else a[..., idx]

        def mats(a):
            return None if a is None else a[idx]

        return ReferenceEvaluation(
            zdot=cols(self.zdot),
            u=cols(self.u),
            x=cols(self.x),
            sigma=self.sigma[idx],
            det_sign=self.det_sign[idx],
            zdot_z=mats(self.zdot_z),
            u_z=mats(self.u_z),
            zdot_Y=mats(self.zdot_Y),
            u_Y=mats(self.u_Y),
            consistency=None if self.consistency is None else self.consistency[idx],
            chart=None if self.chart is None else self.chart[idx],
            x_z=mats(self.x_z),
            x_Y=mats(self.x_Y),
        )

    def Replace(self, idx, other: "ReferenceEvaluation") -> "ReferenceEvaluation":
        """A copy with the points ``idx`` replaced by ``other`` (same fields present).

        Parameters
        ----------
        idx : int ndarray
            Indices of the points to replace, along the sample axis.
        other : ReferenceEvaluation
            The evaluation at ``len(idx)`` points, in the order of ``idx``; it must have every
            Jacobian (and ``consistency``) that this evaluation has.

        Returns
        -------
        ReferenceEvaluation
            A new evaluation (every array copied; this one is unchanged).
        """
        out = ReferenceEvaluation(**{k: None if v is None else v.copy()
                                     for k, v in self.__dict__.items()})
        for name in ("zdot", "u", "x"):
            getattr(out, name)[..., idx] = getattr(other, name)
        for name in ("sigma", "det_sign"):
            getattr(out, name)[idx] = getattr(other, name)
        for name in ("zdot_z", "u_z", "zdot_Y", "u_Y", "x_z", "x_Y"):
            if getattr(out, name) is not None:
                getattr(out, name)[idx] = getattr(other, name)
        for name in ("consistency", "chart"):
            if getattr(out, name) is not None:
                getattr(out, name)[idx] = getattr(other, name)
        return out


@dataclass
class _Values:
    """The values ``zdot (d, K)`` and ``u (m, K)`` of an evaluation (None: not computed)."""

    zdot: np.ndarray | None = None
    u: np.ndarray | None = None


def _EvaluateValues(rd, Y, z, need=("zdot", "u"), u_guess=None) -> _Values:
    """``zdot`` and/or ``u`` (the names in ``need``) of ``rd.Evaluate(Y, z, u_guess=u_guess)``,
    bit for bit, without what the caller does not use (the decoupling matrix, its singular
    values, the state, ``consistency``) where ``rd`` has a values-only path (its
    ``_ValuesBlock(Y, z, need)``, in the same blocks as :meth:`ReferenceDynamics.Evaluate`);
    otherwise from the full evaluation."""
    block = getattr(rd, "_ValuesBlock", None)
    if block is None:
        ev = rd.Evaluate(Y, z, jacobian=False, u_guess=u_guess)
        return _Values(zdot=ev.zdot if "zdot" in need else None,
                       u=ev.u if "u" in need else None)
    return _InBlocks(lambda Yb, zb, _, ub: block(Yb, zb, need, ub), Y, z, False, u_guess)


class ReferenceDynamics:
    """Protocol of a reference dynamics ``zdot = Phi(Y, z)``, ``u = U(Y, z)``, ``x = X(Y, z)``.

    A model can implement it by hand (pass it as the ``reference_dynamics`` option of
    :func:`drake_stableinv.ComputeStableInverse`); :class:`MechanicalReferenceDynamics` and
    :class:`SystemReferenceDynamics` are the generic constructions.  ``X`` must be affine in
    ``(Y, z)`` with a constant ``z`` part: ``x = X(Y, 0) + X_z z``.

    Parameters
    ----------
    num_states : int
        ``d``, the size of ``z`` (``n - sum(r)``).
    num_inputs : int
        ``m``, the number of inputs (and of outputs).
    state_size : int
        ``n``, the size of ``x``.
    relative_degree : sequence of int
        Vector relative degree ``r``, ``m`` entries.

    Attributes
    ----------
    num_states : int
        ``d``, the size of ``z``.
    num_inputs : int
        ``m``.
    state_size : int
        ``n``, the size of ``x``.
    relative_degree : tuple of int
        Vector relative degree ``r`` (``Y`` holds the orders ``0..max(r)``).
    name : str
        Short name recorded in the result (``"mechanical"``, ``"system"``).
    fast_path : str
        How many samples are evaluated: ``"hooks"``, ``"symbolic"`` or ``"none"`` (per sample).
    jacobian_uses_u_guess : bool
        Whether the Jacobians of :meth:`Evaluate` depend on ``u_guess`` (default True: the
        caller then evaluates them again at the converged input).
    """

    name = "custom"
    fast_path = "none"
    #: Whether the Jacobians of :meth:`Evaluate` depend on ``u_guess`` (then the caller
    #: re-evaluates them at the converged input).
    jacobian_uses_u_guess = True

    def __init__(self, num_states, num_inputs, state_size, relative_degree):
        self.num_states = int(num_states)
        self.num_inputs = int(num_inputs)
        self.state_size = int(state_size)
        self.relative_degree = tuple(int(k) for k in relative_degree)

    @property
    def max_order(self) -> int:
        """``p = max(r)``."""
        return max(self.relative_degree)

    def State(self, Y, z) -> np.ndarray:
        """``x = X(Y, z)``, ``(n, K)``.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack, ``Y[k, i] = y_i^(k)`` [unit of ``y_i`` / s^k].
        z : (d, K) ndarray
            Internal states.

        Returns
        -------
        (n, K) ndarray
        """
        raise NotImplementedError

    def StateRate(self, Ydot, zdot) -> np.ndarray:
        """``xdot = dX/dY Ydot + X_z zdot`` for the derivative stack ``Ydot`` (orders ``1..p+1``
        in slots ``0..p``) and ``zdot``; ``(n, K)``.

        Parameters
        ----------
        Ydot : (p+1, m, K) ndarray
            Time derivative of the stack ``Y``: ``Ydot[k, i] = y_i^(k+1)``.
        zdot : (d, K) ndarray
            Time derivative of ``z``.

        Returns
        -------
        (n, K) ndarray
            ``xdot`` along ``x = X(Y, z)``.
        """
        raise NotImplementedError

    def Coordinates(self, x) -> np.ndarray:
        """``z`` of states ``x (n, K)`` (exact on states of the form ``X(Y, z)``).

        Parameters
        ----------
        x : (n, K) ndarray
            States.

        Returns
        -------
        (d, K) ndarray
        """
        raise NotImplementedError

    def StateJacobian(self) -> np.ndarray:
        """``X_z = dX/dz``, ``(n, d)`` (constant)."""
        raise NotImplementedError

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None) -> ReferenceEvaluation:
        """``Phi``, ``U`` (with Jacobians if ``jacobian``) at ``Y (p+1, m, K)``, ``z (d, K)``.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack at the ``K`` points, ``Y[k, i] = y_i^(k)``.
        z : (d, K) ndarray
            Internal states at the ``K`` points.
        jacobian : bool
            Also compute ``zdot_z``, ``u_z``, ``zdot_Y`` and ``u_Y``.
        u_guess : (m, K) ndarray or None
            An estimate of ``U(Y, z)`` (e.g. from the previous iterate) that a construction may
            use to save evaluations of the Jacobians (only the Jacobians, never the values, may
            depend on it; see :attr:`jacobian_uses_u_guess`).

        Returns
        -------
        ReferenceEvaluation
        """
        raise NotImplementedError


# --------------------------------------------------------------------------------------------
# Mechanical systems M(q) qdd + c(q, v) = B u, y = C q
# --------------------------------------------------------------------------------------------


class MechanicalReferenceDynamics(ReferenceDynamics):
    """Reference dynamics of a :class:`~drake_stableinv.inversion.mechanical.MechanicalModel`.

    Parameters
    ----------
    model : MechanicalModel
        Provides ``num_positions()``, ``MassMatrix(q)``, ``BiasTerm(q, v)`` (float and AutoDiffXd),
        ``InputMatrix()`` (constant ``(n_q, m)``) and ``OutputMatrix()`` (constant ``(m, n_q)``);
        optionally the batch hooks ``MassMatrixBatch`` / ``BiasTermBatch``
        (:mod:`~drake_stableinv.inversion.evaluation`).
    fast_path : {"auto", "hooks", "symbolic", "none"}
        How ``M``, ``c`` and their derivatives are evaluated at many samples
        (:mod:`~drake_stableinv.inversion.evaluation`).

    Raises
    ------
    ValueError
        Inconsistent sizes, ``B`` or ``C`` rank deficient, a batch hook that disagrees with the
        per-sample method, or a requested fast path that is not available.
    """

    name = "mechanical"
    jacobian_uses_u_guess = False
    values_use_u_guess = False  # (newton: a final chord step is evaluated with Jacobians)

    def __init__(self, model, fast_path="auto"):
        nq, B, C = _MechanicalMatrices(model)
        m = B.shape[1]
        super().__init__(2 * (nq - m), m, 2 * nq, (2,) * m)
        self.model = model
        self._nq, self._ne = nq, nq - m
        self._I_ne = np.eye(nq - m)
        self._Cp = np.linalg.pinv(C)
        self._N = scipy.linalg.null_space(C) if nq > m else np.zeros((nq, 0))
        self._Bperp = scipy.linalg.null_space(B.T) if nq > m else np.zeros((nq, 0))
        self._Bplus = np.linalg.pinv(B)
        Z = np.zeros_like(self._N)
        self._Xz = np.block([[self._N, Z], [Z, self._N]])
        self._E = np.hstack([self._N, self._Cp])  # (nq, nq): q = E [eta; y]
        self._terms = _MechanicalTerms(model, nq, B, fast_path)
        self.fast_path = self._terms.fast_path
        # y = C q + d (a MechanicalView of a MultibodyPlant may have an offset d)
        offset = getattr(model, "OutputOffset", None)
        d = None if offset is None else np.asarray(offset(), dtype=float).reshape(-1)
        self._d = None if d is None or not np.any(d) else d

    def _Y0(self, Y):
        """``y_d - d``: the part ``C q`` of the output."""
        return Y[0] if self._d is None else Y[0] - self._d[:, None]

    # --- protocol ----------------------------------------------------------------------------
    def StateJacobian(self):
        """``X_z = blockdiag(N, N)``, ``(2 n_q, d)``, with ``N (n_q, n_q - m)`` the orthonormal basis
        of ``ker C`` (constant)."""
        return self._Xz

    def State(self, Y, z):
        """``x = [q; v]`` with ``q = C^+ y_d + N eta``, ``v = C^+ y_d' + N eta'``, ``z = [eta;
        eta']``.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack (``p = 2``); only ``Y[0] = y_d`` [rad, m] and ``Y[1] =
            y_d'`` [rad/s, m/s] are used.
        z : (2 (n_q - m), K) ndarray
            ``[eta; eta']``.

        Returns
        -------
        (2 n_q, K) ndarray
        """
        return self._StateOf(self._Y0(Y), Y[1], z)

    def _StateOf(self, y, yd, z):
        ne = self._ne
        q = _Lin(self._Cp, y) + _Lin(self._N, z[:ne])
        v = _Lin(self._Cp, yd) + _Lin(self._N, z[ne:])
        return np.concatenate([q, v])

    def StateRate(self, Ydot, zdot):
        """``xdot = [C^+ y_d' + N eta'; C^+ y_d'' + N eta'']``: ``X`` is linear, so this is
        :meth:`State` applied to the derivatives.

        Parameters
        ----------
        Ydot : (p+1, m, K) ndarray
            Time derivative of the stack ``Y`` (``Ydot[k] = y_d^(k+1)``; slots 0 and 1 are used).
        zdot : (2 (n_q - m), K) ndarray
            ``[eta'; eta'']``.

        Returns
        -------
        (2 n_q, K) ndarray
        """
        return self._StateOf(Ydot[0], Ydot[1], zdot)

    def Coordinates(self, x):
        """``z = [N^T q; N^T v]`` of states ``x = [q; v]`` (exact on states of the form ``X(Y,
        z)``, since ``N^T C^+ = 0``).

        Parameters
        ----------
        x : (2 n_q, K) array_like
            States.

        Returns
        -------
        (2 (n_q - m), K) ndarray
        """
        nq = self._nq
        x = np.asarray(x, dtype=float)
        return np.concatenate([_Lin(self._N.T, x[:nq]), _Lin(self._N.T, x[nq:])])

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
        """``eta''`` and ``u`` of the module docstring (``zdot = [eta'; eta'']``) at ``K`` points
        (more than 6144 points in blocks of 4096).

        The Jacobians follow from ``M``, ``c`` and ``dM/dq``, ``dc/dq``, ``dc/dv`` as evaluated by
        the fast path (compiled symbolic derivatives, central differences of the batch hooks or
        per-sample AutoDiffXd).  ``sigma`` is the smallest singular value of ``C M^-1 B`` (2.13),
        0 where ``B_perp^T M N`` is exactly singular (the values there are finite but
        meaningless); ``consistency`` is zero.

        Parameters
        ----------
        Y : (3, m, K) ndarray
            ``[y_d; y_d'; y_d'']`` [rad, m and their time derivatives].
        z : (2 (n_q - m), K) ndarray
            ``[eta; eta']``.
        jacobian : bool
            Also compute ``zdot_z``, ``u_z`` and the Jacobians ``zdot_Y``, ``u_Y`` with respect to
            the ``3 m`` entries of ``Y``.
        u_guess : (m, K) ndarray or None
            Not used (the Jacobians do not depend on it).

        Returns
        -------
        ReferenceEvaluation
            ``u`` in the units of the model's input [N m, N].
        """
        return _InBlocks(self._EvaluateBlock, Y, z, jacobian, u_guess)

    def _Accelerations(self, Y, z, jacobian, qdd=True):
        """The part of :meth:`_EvaluateBlock` that both it and :meth:`_ValuesBlock` need (the
        same operations, so the values agree bit for bit): ``(q, v, M, c, dM, cq, cv, ME, Sinv,
        singular, etadd, qdd)`` (``dM, cq, cv`` None without ``jacobian``, ``qdd`` without it)."""
        N, Cp, Bp, E = self._N, self._Cp, self._Bperp, self._E
        ne = self._ne
        # Samples on the last axis; the small products by BLAS in blocks below its threading
        # threshold (_batch._GEMM_LIMIT) and as stacked products of the K small matrices.
        q = _LinBlas(Cp, Y[0] if self._d is None else self._Y0(Y)) + _LinBlas(N, z[:ne])
        v = _LinBlas(Cp, Y[1]) + _LinBlas(N, z[ne:])
        if jacobian:
            M, c, dM, cq, cv = self._terms.Terms(q, v, True)
        else:
            (M, c), dM, cq, cv = self._terms.Terms(q, v, False), None, None, None
        ay = _LinBlas(Cp, Y[2])  # (nq, K)
        # One batched inverse of S = B_perp^T M N (ne x ne) serves the internal dynamics, the
        # Jacobians and the decoupling matrix: with x = M^-1 B = N a + C^+ b the rows B_perp^T
        # and B^+ of M x = B give a = H b, H = -S^-1 B_perp^T M C^+, and beta^-1 = B^+ M (C^+ +
        # N H), so beta = C M^-1 B = b needs no solve with the full M.
        ME = _MatConstBlas(M, E)  # M [N, C^+], (nq, nq, K)
        Sinv, singular = _SafeInverse(_LinBlas(Bp.T, ME[:, :ne]).transpose(2, 0, 1))
        Sinv = Sinv.transpose(1, 2, 0)  # (ne, ne, K)
        etadd = -_MatVecStack(Sinv, _LinBlas(Bp.T, _MatVecStack(M, ay) + c))  # (ne, K)
        qdd = ay + _LinBlas(N, etadd) if qdd else None
        return q, v, M, c, dM, cq, cv, ME, Sinv, singular, etadd, qdd

    def _ValuesBlock(self, Y, z, need, u_guess=None):
        """``_Values`` with ``zdot`` and/or ``u`` (the names in ``need``), equal bit for bit to
        :meth:`_EvaluateBlock`'s, without the decoupling matrix and its singular values."""
        del u_guess
        q, v, M, c, _, _, _, _, _, _, etadd, qdd = self._Accelerations(Y, z, False, "u" in need)
        zdot = np.concatenate([z[self._ne:], etadd]) if "zdot" in need else None
        u = _LinBlas(self._Bplus, _MatVecStack(M, qdd) + c) if "u" in need else None
        return _Values(zdot=zdot, u=u)

    def _EvaluateBlock(self, Y, z, jacobian, u_guess):
        del u_guess
        nq, ne, m = self._nq, self._ne, self.num_inputs
        Bp, Bplus, E = self._Bperp, self._Bplus, self._E
        K = z.shape[1]
        q, v, M, c, dM, cq, cv, ME, Sinv, singular, etadd, qdd = self._Accelerations(
            Y, z, jacobian)
        MN, MCp = ME[:, :ne], ME[:, ne:]
        H = -_MatMatStack(Sinv, _LinBlas(Bp.T, MCp))  # (ne, m, K)
        beta_inv = _LinBlas(Bplus, MCp + _MatMatStack(MN, H))  # (m, m, K)
        sigma, sign = _BatchSigmaOfInverse(beta_inv.transpose(2, 0, 1))
        sigma[singular] = 0.0
        u = _LinBlas(Bplus, _MatVecStack(M, qdd) + c)
        zdot = np.concatenate([z[ne:], etadd])
        x = np.concatenate([q, v])
        ev = ReferenceEvaluation(zdot=zdot, u=u, x=x, sigma=sigma, det_sign=sign,
                                 consistency=np.zeros(K))
        if not jacobian:
            return ev
        # d(M qdd + c) = Tq dq + c_v dv + M dqdd, with Tq = dM/dq . qdd + c_q; in the
        # coordinates dq = N deta + C^+ dy, dv = N detad + C^+ dyd: X = [Tq E, c_v E].
        Tq = cq.copy()
        for b in range(nq):
            Tq += dM[:, b] * qdd[b]
        X = np.concatenate([_MatConstBlas(Tq, E), _MatConstBlas(cv, E)], axis=1)  # (nq, 2 nq, K)
        WX = -_MatMatStack(Sinv, _LinBlas(Bp.T, X))  # (ne, 2 nq, K): d etadd / d[eta, y, etad, yd]
        UX = _LinBlas(Bplus, X + _MatMatStack(MN, WX))  # (m, 2 nq, K): du / d[eta, y, etad, yd]
        # WX, UX have the columns [eta, y | etad, yd]: as (K, rows, 2, nq) [eta | etad] and [y |
        # yd] are strided views, each one copy into Jacobians laid out (K, rows, 2 or 3, .)
        d = 2 * ne
        W4 = WX.reshape(ne, 2, nq, K).transpose(3, 0, 1, 2)  # (K, ne, 2, nq)
        U4 = UX.reshape(m, 2, nq, K).transpose(3, 0, 1, 2)  # (K, m, 2, nq)
        zdot_z = np.zeros((K, d, 2, ne))
        zdot_z[:, :ne, 1] = self._I_ne
        zdot_z[:, ne:] = W4[..., :ne]
        zdot_Y = np.zeros((K, d, 3, m))
        zdot_Y[:, ne:, :2] = W4[..., ne:]
        zdot_Y[:, ne:, 2] = H.transpose(2, 0, 1)
        u_z = U4[..., :ne].reshape(K, m, d)  # (a copy: U4 is a strided view)
        u_Y = np.empty((K, m, 3, m))
        u_Y[:, :, :2] = U4[..., ne:]
        u_Y[:, :, 2] = beta_inv.transpose(2, 0, 1)
        ev.zdot_z, ev.u_z = zdot_z.reshape(K, d, d), u_z
        ev.zdot_Y, ev.u_Y = zdot_Y.reshape(K, d, 3 * m), u_Y.reshape(K, m, 3 * m)
        return ev


# --------------------------------------------------------------------------------------------
# Generic Drake systems with xi linear in x
# --------------------------------------------------------------------------------------------


class SystemReferenceDynamics(ReferenceDynamics):
    """Reference dynamics of a Drake system whose ``xi = [y_i, .., y_i^(r_i - 1)]`` is linear in
    the state (see the module docstring).

    Parameters
    ----------
    system : pydrake.systems.framework.System
        Continuous-time, control-affine in the inversion input, convertible to AutoDiffXd (or
        providing ``CalcTimeDerivativesBatch``).
    context : Context or None
        The start equilibrium (state, inversion input, other inputs).
    u_port, y_port : InputPort, OutputPort
    report : ZeroDynamicsReport
        Of the linearization at ``context`` (gives ``Xi``, ``P``, ``N``, ``r``).
    fast_path : {"auto", "hooks", "symbolic", "none"}
        How ``f``, ``g`` and ``df/dx`` are evaluated at many samples
        (:mod:`~drake_stableinv.inversion.evaluation`).
    view : MechanicalView or None
        The mechanical structure of the system, if any
        (:func:`~drake_stableinv.inversion.mechanical_view.MechanicalViewOf`): its compiled
        ``M(q)``, ``c(q, v)`` serve the symbolic fast path (a ``MultibodyPlant``).

    Raises
    ------
    ValueError
        The system is not control-affine in ``u``, cannot be converted to AutoDiffXd, a batch
        hook disagrees with the Drake system, or the output is not linear in the state.
    """

    name = "system"

    @property
    def jacobian_uses_u_guess(self):
        """Per-sample AutoDiff linearizes at ``u_guess``; the fast paths at the computed input."""
        return self.fast_path == "none"

    def __init__(self, system, context, u_port, y_port, report, fast_path="auto", view=None):
        nf = report.normal_form
        lin = report.linearization
        n = lin.x0.size
        m = lin.u0.size
        r = nf.relative_degree
        super().__init__(nf.N.shape[1], m, n, r)
        self.system = system
        self._x0 = lin.x0.copy()
        self._u0 = lin.u0.copy()
        self._y0 = lin.y0.copy()
        self._Xi, self._P, self._N = nf.Xi, nf.P, nf.N
        rows = []  # (output i, order k) of each row of Xi, ordered as (2.14)
        for i, ri in enumerate(r):
            rows.extend((i, k) for k in range(ri))
        self._rows = rows
        top = np.cumsum(r) - 1
        self._R = nf.Xi[top]  # rows C_i A^(r_i - 1)
        self._low = np.array([j for j in range(len(rows)) if j not in set(top)], dtype=int)
        self._xi0 = np.array([lin.y0[i] if k == 0 else 0.0 for i, k in rows])
        self._lin = _SystemLinearizer(system, context, u_port, y_port, self._x0, self._u0,
                                      fast_path, view=view)
        self.fast_path = self._lin.fast_path
        self._CheckLinearOutput(lin)

    def _CheckLinearOutput(self, lin):
        """``ValueError`` unless ``y = y0 + C (x - x0)`` at random states near the start."""
        n = lin.x0.size
        rng = np.random.default_rng(5)
        x = lin.x0[:, None] + 0.2 * rng.standard_normal((n, 3)) * (1.0 + np.abs(lin.x0))[:, None]
        u = np.repeat(lin.u0[:, None], 3, axis=1)
        try:
            y = self._lin._eval.Output(x, u)
        except (RuntimeError, ValueError, TypeError):
            return  # not evaluable there: the checks along the inverse decide
        pred = lin.y0[:, None] + lin.C @ (x - lin.x0[:, None])
        err = np.abs(y - pred)
        scale = 1.0 + np.abs(lin.y0).max() + np.abs(pred - lin.y0[:, None]).max()
        if np.any(np.isfinite(err)) and np.nanmax(err) > 1e-9 * scale:
            raise ValueError(
                "reference_dynamics='system' needs outputs that are linear in the state (and "
                f"so their first r_i - 1 derivatives); this output deviates from its "
                f"linearization by {np.nanmax(err):.3g} near the start. Use "
                "reference_dynamics='auto' or 'normal_form' (the nonlinear normal form)")

    # --- protocol ----------------------------------------------------------------------------
    def StateJacobian(self):
        """``X_z = N``, ``(n, d)``: the orthonormal basis of ``ker Xi`` of the linear normal form
        at the start equilibrium (constant)."""
        return self._N

    def _XiFromY(self, Y, shift=0):
        return np.stack([Y[k + shift, i] for i, k in self._rows])

    def State(self, Y, z):
        """``x = x0 + P (xi_d - xi0) + N z``, with ``xi_d`` the entries ``y_i^(k)``, ``k < r_i``,
        of ``Y`` ordered as (2.14) and ``xi0`` its value at the start equilibrium.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack (the orders ``k < r_i`` of output ``i`` are used).
        z : (d, K) ndarray
            Internal states.

        Returns
        -------
        (n, K) ndarray
        """
        xi = self._XiFromY(Y)
        return self._x0[:, None] + _Lin(self._P, xi - self._xi0[:, None]) + _Lin(self._N, z)

    def StateRate(self, Ydot, zdot):
        """``xdot = P xi_d' + N zdot``.

        Parameters
        ----------
        Ydot : (p+1, m, K) ndarray
            Time derivative of the stack ``Y`` (``Ydot[k] = y_d^(k+1)``).
        zdot : (d, K) ndarray
            Time derivative of ``z``.

        Returns
        -------
        (n, K) ndarray
        """
        return _Lin(self._P, self._XiFromY(Ydot)) + _Lin(self._N, zdot)

    def Coordinates(self, x):
        """``z = N^T (x - x0)`` (exact on states of the form ``X(Y, z)``, since ``N^T P = 0``).

        Parameters
        ----------
        x : (n, K) array_like
            States.

        Returns
        -------
        (d, K) ndarray
        """
        x = np.asarray(x, dtype=float)
        return _Lin(self._N.T, x - self._x0.reshape((-1,) + (1,) * (x.ndim - 1)))

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
        """``u = (R g(x))^-1 (y_d^(r) - R f(x))`` and ``zdot = N^T (f(x) + g(x) u)`` at ``x =
        X(Y, z)`` (module docstring), at ``K`` points (more than 6144 points in blocks of 4096).

        ``f`` and ``g`` come from one evaluation of ``F(x, u_guess)`` and ``G = dF/du`` (exact
        for a control-affine system).  ``sigma`` and ``det_sign`` are those of ``beta = R g(x)``
        (2.13); where ``beta`` is singular (``sigma <= 1e-14 max |beta|``) it is replaced by the
        identity, so the values stay finite.  ``consistency`` is ``max |Xi_k (f + g u) -
        xi_d^(k+1)|`` over the rows of ``Xi`` other than ``R`` (the orders ``k < r_i - 1``).

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack, ``Y[k, i] = y_i^(k)``.
        z : (d, K) ndarray
            Internal states.
        jacobian : bool
            Also compute ``zdot_z``, ``u_z``, ``zdot_Y`` and ``u_Y`` (from ``A = dF/dx``).
        u_guess : (m, K) ndarray or None
            The input at which ``F`` and ``G`` are evaluated (None: the start equilibrium's
            input).  With ``fast_path="none"`` ``A`` comes from the same AutoDiffXd pass, i.e.
            at ``u_guess``; the fast paths evaluate ``A`` at the computed ``u``.  The values do
            not depend on it.

        Returns
        -------
        ReferenceEvaluation
        """
        return _InBlocks(self._EvaluateBlock, Y, z, jacobian, u_guess)

    def _Inputs(self, Y, z, jacobian, u_guess):
        """The part of :meth:`_EvaluateBlock` that :meth:`_ValuesBlock` shares (the same
        operations, so the values agree bit for bit): ``(x, A, G, beta, sigma, sign, bad, u,
        F)``."""
        m = self.num_inputs
        r = self.relative_degree
        K = z.shape[1]
        x = self.State(Y, z)
        vr = np.stack([Y[r[i], i] for i in range(m)])  # y^(r)
        if u_guess is None:
            u_guess = np.repeat(self._u0[:, None], K, axis=1)
        # Per sample, A comes with F and G at u_guess (one AutoDiff pass); the fast paths evaluate
        # A at the input u found below.
        per_sample = self.fast_path == "none"
        Fg, A, G = self._lin.Linearize(x, u_guess, jacobian and per_sample)
        f = Fg - (G @ u_guess.T[:, :, None])[:, :, 0].T
        beta = self._R @ G  # (K, m, m)
        sigma, sign = _BatchSigma(beta)  # (sigma also decides which beta are singular)
        bad = _Singular(sigma, beta)
        u = _SafeSolve(beta, (vr - _Lin(self._R, f)).T[:, :, None], bad)[:, :, 0].T
        F = f + (G @ u.T[:, :, None])[:, :, 0].T
        return x, A, G, beta, sigma, sign, bad, u, F

    def _ValuesBlock(self, Y, z, need, u_guess=None):
        """``_Values`` with ``zdot`` and/or ``u`` (the names in ``need``), equal bit for bit to
        :meth:`_EvaluateBlock`'s, without ``consistency``."""
        u, F = self._Inputs(Y, z, False, u_guess)[-2:]
        return _Values(zdot=_Lin(self._N.T, F) if "zdot" in need else None,
                       u=u if "u" in need else None)

    def _EvaluateBlock(self, Y, z, jacobian, u_guess):
        m = self.num_inputs
        r = self.relative_degree
        K = z.shape[1]
        per_sample = self.fast_path == "none"
        x, A, G, beta, sigma, sign, bad, u, F = self._Inputs(Y, z, jacobian, u_guess)
        zdot = _Lin(self._N.T, F)
        if self._low.size:
            xidot = self._XiFromY(Y, shift=1)[self._low]
            cons = np.abs(_Lin(self._Xi[self._low], F) - xidot).max(axis=0)
        else:
            cons = np.zeros(K)
        ev = ReferenceEvaluation(zdot=zdot, u=u, x=x, sigma=sigma, det_sign=sign,
                                 consistency=cons)
        if not jacobian:
            return ev
        if not per_sample:
            A = self._lin.Linearize(x, u, True)[1]
        Binv = _SafeSolve(beta, np.broadcast_to(np.eye(m), (K, m, m)), bad)
        RA = self._R @ A  # (K, m, n)
        u_x = -Binv @ RA
        dF = A + G @ u_x  # (I - G beta^-1 R) A
        N, P = self._N, self._P
        zdot_z = N.T @ dF @ N
        u_z = u_x @ N
        p = self.max_order
        zdot_Y = np.zeros((K, self.num_states, (p + 1) * m))
        u_Y = np.zeros((K, m, (p + 1) * m))
        zx = N.T @ dF @ P  # (K, d, rho)
        ux = u_x @ P
        for j, (i, k) in enumerate(self._rows):
            zdot_Y[:, :, k * m + i] = zx[:, :, j]
            u_Y[:, :, k * m + i] = ux[:, :, j]
        zv = N.T @ G @ Binv
        for i in range(m):
            zdot_Y[:, :, r[i] * m + i] += zv[:, :, i]
            u_Y[:, :, r[i] * m + i] += Binv[:, :, i]
        ev.zdot_z, ev.u_z, ev.zdot_Y, ev.u_Y = zdot_z, u_z, zdot_Y, u_Y
        return ev


def __getattr__(name):
    """The construction of a reference dynamics lives in
    :mod:`drake_stableinv.inversion.construction` (imported lazily: it imports this module)."""
    if name in ("MakeReferenceDynamics", "KINDS", "SYSTEM_IF_AFFINE"):
        from drake_stableinv.inversion import construction

        return getattr(construction, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
