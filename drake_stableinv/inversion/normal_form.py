"""The nonlinear normal form (thesis (2.14)-(2.25)) for outputs that are nonlinear in the state.

For ``xdot = f(x) + g(x) u``, ``y = h(x)`` with vector relative degree ``r`` the coordinates are
``xi = (h_i, L_f h_i, .., L_f^(r_i - 1) h_i)`` (2.14) and internal coordinates ``z``; along ``y =
y_d`` the state is ``x = X(xi_d, z)``, the input (2.24) ``u = beta(x)^-1 (y_d^(r) - L_f^r h(x))``
with the decoupling matrix ``beta = L_g L_f^(r-1) h`` (2.13), and ``zdot`` is the reference dynamics
(2.25).  Two constructions of the
:class:`~drake_stableinv.inversion.reference_dynamics.ReferenceDynamics` protocol:

- :class:`NormalFormReferenceDynamics`, for any system that converts to ``Expression``: the Lie
  derivatives are computed symbolically from the system itself
  (:mod:`~drake_stableinv.inversion.symbolic_model`), ``z = N^T (x - x0)`` with ``N`` an orthonormal
  basis of ``ker dxi/dx (x0)`` at the start equilibrium (a complement of the output
  directions), and ``x = X(xi, z)`` is the solution of ``[xi(x) - xi_d; N^T (x - x0) - z] = 0`` on
  the start's branch: by Newton's method along the straight segment from the start's ``(xi0, 0)``
  (continuation, so that the solution is the one connected to ``x0``).
- :class:`MechanicalOutputReferenceDynamics`, for ``M(q) vdot + c(q, v) = B u``, ``y = h(q)`` (a
  :class:`~drake_stableinv.inversion.mechanical_view.MechanicalView`: the robots' models,
  ``MultibodyPlant``): ``r = 2``, ``eta = N^T (q - q0)`` with ``N`` a basis of ``ker J(q0)``, ``q`` from
  ``h(q) = y_d``, ``N^T (q - q0) = eta`` (Newton), ``v`` from ``J(q) v = ydot_d``, ``N^T v =
  etadot``, and ``(vdot, u)`` from ``M vdot - B u = -c``, ``J vdot = yddot_d - Jdot v``; only the
  output ``h(q)`` is differentiated symbolically (``M`` and ``c`` as for the linear output).

The Jacobians of ``Phi`` and ``U`` with respect to ``z`` and ``Y`` follow from the implicit-function
theorem (``dx/d(xi, z) = T^-1``, ``T = [dxi/dx; N^T]``).  ``X`` is not affine here, so the
evaluations carry ``x_z``, ``x_Y`` (per sample) for the engine.  The map must be a local
diffeomorphism along the whole inverse: every evaluation reports ``chart = sigma_min(T) /
sigma_min(T(x0))`` (negative where ``det T`` has changed sign, NaN where the Newton solve failed),
which the engine monitors (:class:`~drake_stableinv.exceptions.CoordinateChartError`).
"""

import numpy as np
import scipy.linalg
from pydrake.symbolic import Jacobian, MakeVectorVariable

from drake_stableinv.inversion._batch import _BatchSigma, _BatchSigmaOfInverse, _InBlocks
from drake_stableinv.inversion.codegen import CompileExpressions, _CheckTreeSize
from drake_stableinv.inversion.evaluation import _Cached, _ContextKey, _MechanicalTerms
from drake_stableinv.inversion.reference_dynamics import ReferenceDynamics, ReferenceEvaluation

__all__ = ["NormalFormReferenceDynamics", "MechanicalOutputReferenceDynamics"]

_CHART_TOL = 1e-12  # relative residual of the Newton solve for X
_CHART_ITERATIONS = 40


def _NewtonChart(fn, target, z, N, w0, w, final=True):
    """Damped Newton for ``phi(w) = target``, ``N^T (w - w0) = z`` from ``w`` (all samples at
    once; to ``1e-12`` relative, ``1e-8`` at an intermediate point of a continuation with
    ``final=False``): ``(w, phi, dphi, T, converged)``."""
    K = target.shape[1]
    Nt = np.broadcast_to(N.T, (K,) + N.T.shape)

    def residual(w, phi):
        return np.concatenate([phi - target, N.T @ (w - w0[:, None]) - z])

    scale = 1.0 + np.abs(target).max(axis=0) + np.abs(z).max(axis=0, initial=0.0)
    tol = (_CHART_TOL if final else 1e-8) * scale
    phi, dphi = fn(w)
    R = residual(w, phi)
    nr = np.abs(R).max(axis=0)
    ok = nr <= tol
    for _ in range(_CHART_ITERATIONS):
        if np.all(ok):
            break
        T = np.concatenate([dphi, Nt], axis=1)
        with np.errstate(all="ignore"):
            step = np.linalg.solve(_Regular(T), R.T[:, :, None])[:, :, 0].T
        alpha = np.where(ok, 0.0, 1.0)
        for _ in range(12):
            wt = w - alpha[None, :] * step
            with np.errstate(all="ignore"):
                phit, dphit = fn(wt)
            Rt = residual(wt, phit)
            nrt = np.abs(Rt).max(axis=0)
            better = ok | (np.isfinite(nrt) & (nrt < nr))
            if np.all(better):
                break
            alpha = np.where(better, alpha, 0.5 * alpha)
        take = better & ~ok
        if not np.any(take):
            break
        w = np.where(take[None, :], wt, w)
        phi = np.where(take[None, :], phit, phi)
        dphi = np.where(take[:, None, None], dphit, dphi)
        R = np.where(take[None, :], Rt, R)
        nr = np.where(take, nrt, nr)
        ok = ok | (nr <= tol)
    return w, phi, dphi, np.concatenate([dphi, Nt], axis=1), ok


def _Regular(T):
    """``T`` with its singular or non-finite matrices replaced by the identity."""
    bad = ~np.all(np.isfinite(T), axis=(1, 2))
    sign, logdet = np.linalg.slogdet(np.where(bad[:, None, None], 0.0, T))
    bad |= ~np.isfinite(logdet)
    if np.any(bad):
        T = T.copy()
        T[bad] = np.eye(T.shape[1])
    return T


_HOMOTOPY_STEPS = (8, 64)


def _SolveChart(fn, target, z, N, w0, sign0, base):
    """``x = X(xi, z)``: the solution of ``phi(w) = target``, ``N^T (w - w0) = z`` on the start's
    branch.

    ``X`` is defined by continuation from the start ``(base, 0) -> w0`` along the straight
    segment to ``(target, z)``: Newton from the previous point at each of 8 steps (64 where that
    fails), with ``det T`` keeping the start's sign ``sign0`` (a direct Newton solve from a linear
    guess can land on another branch, e.g. the other elbow of an arm).  Returns ``(w, phi,
    dphi, T, ok)`` (``ok``: reached on the start's branch).
    """
    K = target.shape[1]
    w, phi, dphi, T, ok = None, None, None, None, np.zeros(K, dtype=bool)
    todo = np.arange(K)
    for steps in _HOMOTOPY_STEPS:
        tb, zb = target[:, todo], z[:, todo]
        wb = np.repeat(w0[:, None], todo.size, axis=1)
        good = np.ones(todo.size, dtype=bool)
        for j in range(1, steps + 1):
            s = j / steps
            wb, pb, db, Tb, okb = _NewtonChart(fn, base[:, None] + s * (tb - base[:, None]),
                                               s * zb, N, w0, wb, final=j == steps)
            good &= okb & (_Orientation(Tb) == sign0)
        if w is None:
            w, phi, dphi, T = wb, pb, db, Tb
        else:
            w[:, todo], phi[:, todo], dphi[todo], T[todo] = wb, pb, db, Tb
        ok[todo] = good
        todo = np.nonzero(~ok)[0]
        if not todo.size:
            break
    return w, phi, dphi, T, ok


def _Orientation(T):
    """The signs of ``det T`` of a stack (0 where not finite)."""
    finite = np.all(np.isfinite(T), axis=(1, 2))
    sign, _ = np.linalg.slogdet(np.where(finite[:, None, None], T, 0.0))
    return np.where(finite, sign, 0.0)


def _ChartRatio(T, sigma0, sign0, ok):
    """``sigma_min(T) / sigma0`` (negative where ``det T`` changed sign, NaN where not ``ok``)."""
    sigma, sign = _BatchSigma(T)
    ratio = sigma / sigma0 * np.where(sign == sign0, 1.0, -1.0)
    return np.where(ok & np.isfinite(ratio), ratio, np.nan)


def _SafeInv(T):
    """Inverses of a stack (exactly singular ones replaced by the identity: flagged elsewhere)."""
    try:
        return np.linalg.inv(T)
    except np.linalg.LinAlgError:
        out = np.empty_like(T)
        for k in range(T.shape[0]):
            try:
                out[k] = np.linalg.inv(T[k])
            except np.linalg.LinAlgError:
                out[k] = np.eye(T.shape[1])
        return out


class _NonlinearMap(ReferenceDynamics):
    """What both constructions share: ``X`` is nonlinear (per-sample ``x_Y``, ``x_z``)."""

    jacobian_uses_u_guess = False

    def StateJacobian(self):
        """``dX/dz`` at the start equilibrium, ``(n, d)`` (the map is nonlinear: the evaluations
        carry the per-sample ``x_z``)."""
        return self._Xz0

    def StateRate(self, Ydot, zdot):
        """Not available without the point (``X`` is nonlinear): use ``x_Y`` and ``x_z`` of an
        evaluation with ``jacobian=True``.

        Parameters
        ----------
        Ydot : (p+1, m, K) ndarray
        zdot : (d, K) ndarray

        Raises
        ------
        NotImplementedError
        """
        raise NotImplementedError(
            f"the {self.name} reference dynamics has a nonlinear X(Y, z): xdot = x_Y Ydot + x_z "
            "zdot with the Jacobians of an evaluation")


# --------------------------------------------------------------------------------------------
# any system that converts to Expression: symbolic Lie derivatives
# --------------------------------------------------------------------------------------------


class NormalFormReferenceDynamics(_NonlinearMap):
    """Reference dynamics from the symbolic Lie derivatives of the system (module docstring).

    Parameters
    ----------
    system : System
        Continuous-time, control-affine in the inversion input.
    model : SymbolicModel
        Of ``system`` at the start (:func:`~drake_stableinv.inversion.symbolic_model.SymbolicModelOf`).
    context : Context
        The start (other inputs and parameters; the compiled functions are cached per values).
    report : ZeroDynamicsReport
        At the start equilibrium (relative degree, ``x0``, ``u0``).

    Raises
    ------
    ValueError
        An expression without a numpy equivalent (the compile fails), or ``dxi/dx`` rank
        deficient at the start.
    """

    name = "normal_form"
    fast_path = "symbolic"

    def __init__(self, system, model, context, report):
        lin = report.linearization
        r = tuple(int(k) for k in report.relative_degree)
        n, m = lin.x0.size, lin.u0.size
        rho = sum(r)
        super().__init__(n - rho, m, n, r)
        self._x0, self._u0 = lin.x0.copy(), lin.u0.copy()
        key = ("normal_form", r, _ContextKey(system, context))
        self._chart_fn, self._dyn_fn = _Cached(system, key, lambda: self._Compile(model, r))
        rows = []
        for i, ri in enumerate(r):
            rows.extend((i, k) for k in range(ri))
        self._rows = rows
        self._top = np.cumsum(r) - 1
        self._low = np.array([j for j in range(rho) if j not in set(self._top)], dtype=int)
        xi0, dxi0 = self._Chart(self._x0[:, None])
        self._xi0 = xi0[:, 0]
        if np.linalg.matrix_rank(dxi0[0]) < rho:
            raise ValueError("the normal-form coordinates xi(x) are dependent at the start")
        self._N = scipy.linalg.null_space(dxi0[0]) if rho < n else np.zeros((n, 0))
        T0 = np.concatenate([dxi0[0], self._N.T])
        self._T0inv = np.linalg.inv(T0)
        self._Xz0 = self._T0inv[:, rho:]
        s0, g0 = _BatchSigma(T0[None])
        self._sigma0, self._sign0 = float(s0[0]), float(g0[0])

    def _Compile(self, model, r):
        _CheckTreeSize(model.F)
        xi, psi = model.LieDerivatives(r)
        _CheckTreeSize(list(xi) + list(psi))
        x, u = model.x, model.u
        dxi = Jacobian(xi, x)
        chart = CompileExpressions(list(xi) + list(dxi.ravel()), list(x))
        F = model.F
        G = Jacobian(F, u)
        A = Jacobian(F, x)
        psi_x = Jacobian(psi, x)
        beta = Jacobian(psi, u)
        exprs = (list(F) + list(G.ravel()) + list(A.ravel()) + list(psi) + list(psi_x.ravel())
                 + list(beta.ravel()))
        dyn = CompileExpressions(exprs, list(x) + list(u))
        return chart, dyn

    def _Chart(self, x):
        """``xi (rho, K)`` and ``dxi/dx (K, rho, n)``."""
        rho, n = len(self._rows), self.state_size
        out = self._chart_fn(x)
        return out[:rho], out[rho:].T.reshape(-1, rho, n)

    def _Dynamics(self, x, u):
        """``F, G, A, psi, psi_x, beta`` at ``(x, u)``: ``(n, K)``, stacks ``(K, ., .)``."""
        n, m = self.state_size, self.num_inputs
        K = x.shape[1]
        out = self._dyn_fn(np.concatenate([x, u]))
        a = 0
        parts = []
        for rows, cols in ((n, 0), (n, m), (n, n), (m, 0), (m, n), (m, m)):
            size = rows * max(cols, 1)
            block = out[a : a + size]
            parts.append(block if cols == 0 else block.T.reshape(K, rows, cols))
            a += size
        return parts

    def Coordinates(self, x):
        """``z = N^T (x - x0)``.

        Parameters
        ----------
        x : (n, K) array_like

        Returns
        -------
        (d, K) ndarray
        """
        x = np.asarray(x, dtype=float)
        return self._N.T @ (x - self._x0.reshape((-1,) + (1,) * (x.ndim - 1)))

    def State(self, Y, z):
        """``x = X(xi_d, z)`` by Newton's method.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
        z : (d, K) ndarray

        Returns
        -------
        (n, K) ndarray
            NaN in the columns where the solve failed.
        """
        x, _, _, _, ok = self._Solve(Y, z)
        return np.where(ok[None, :], x, np.nan)

    def _Solve(self, Y, z):
        xi = np.stack([Y[k, i] for i, k in self._rows])
        return _SolveChart(self._Chart, xi, z, self._N, self._x0, self._sign0, self._xi0)

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
        """``Phi``, ``U`` (and the Jacobians) at ``Y (p+1, m, K)``, ``z (d, K)`` (module docstring).

        ``sigma``, ``det_sign`` are those of ``beta(x)``; ``consistency`` is ``max |L_g L_f^k h_i|``
        over ``k < r_i - 1`` (Assumption 1) at the point; ``chart`` monitors the map.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack.
        z : (d, K) ndarray
            Internal coordinates.
        jacobian : bool
            Also ``zdot_z``, ``u_z``, ``zdot_Y``, ``u_Y``, ``x_z``, ``x_Y``.
        u_guess : (m, K) ndarray or None
            Where ``F`` is first evaluated (values do not depend on it).

        Returns
        -------
        ReferenceEvaluation
        """
        return _InBlocks(self._EvaluateBlock, Y, z, jacobian, u_guess)

    def _EvaluateBlock(self, Y, z, jacobian, u_guess):
        m, n, d = self.num_inputs, self.state_size, self.num_states
        r, rows = self.relative_degree, self._rows
        K = z.shape[1]
        x, _, dxi, T, ok = self._Solve(Y, z)
        x = np.where(ok[None, :], x, self._x0[:, None])  # finite values where the solve failed
        chart = _ChartRatio(T, self._sigma0, self._sign0, ok)
        ug = np.repeat(self._u0[:, None], K, axis=1) if u_guess is None else u_guess
        F, G, A, psi, psi_x, beta = self._Dynamics(x, ug)
        vr = np.stack([Y[r[i], i] for i in range(m)])
        alpha = psi - (beta @ ug.T[:, :, None])[:, :, 0].T
        sigma, sign = _BatchSigma(beta)
        bad = ~(sigma > 1e-14 * np.abs(beta).max(axis=(1, 2)))
        beta_s = np.where(bad[:, None, None], np.eye(m), beta)
        Binv = np.linalg.inv(beta_s)
        u = (Binv @ (vr - alpha).T[:, :, None])[:, :, 0].T
        if jacobian:
            F, G, A, psi, psi_x, beta = self._Dynamics(x, u)
        else:
            F = F + (G @ (u - ug).T[:, :, None])[:, :, 0].T
        zdot = self._N.T @ F
        zdot[:, ~ok] = np.nan  # no state on the start's branch: the point is not usable
        u[:, ~ok] = np.nan
        if self._low.size:
            cons = np.abs(dxi[:, self._low] @ G).max(axis=(1, 2))
        else:
            cons = np.zeros(K)
        ev = ReferenceEvaluation(zdot=zdot, u=u, x=x, sigma=sigma, det_sign=sign,
                                 consistency=cons, chart=chart)
        if not jacobian:
            return ev
        p = self.max_order
        S = (p + 1) * m
        Tinv = _SafeInv(T)  # (K, n, n): dx / d[xi; z]
        u_x = -Binv @ psi_x
        zx = self._N.T @ (A + G @ u_x)  # (K, d, n)
        x_s, u_s, z_s = Tinv, u_x @ Tinv, zx @ Tinv
        rho = len(rows)
        x_Y = np.zeros((K, n, S))
        u_Y = np.zeros((K, m, S))
        zdot_Y = np.zeros((K, d, S))
        for j, (i, k) in enumerate(rows):
            x_Y[:, :, k * m + i] = x_s[:, :, j]
            u_Y[:, :, k * m + i] = u_s[:, :, j]
            zdot_Y[:, :, k * m + i] = z_s[:, :, j]
        zv = self._N.T @ G @ Binv
        for i in range(m):
            u_Y[:, :, r[i] * m + i] += Binv[:, :, i]
            zdot_Y[:, :, r[i] * m + i] += zv[:, :, i]
        ev.x_Y, ev.x_z = x_Y, x_s[:, :, rho:].copy()
        ev.u_Y, ev.u_z = u_Y, u_s[:, :, rho:].copy()
        ev.zdot_Y, ev.zdot_z = zdot_Y, z_s[:, :, rho:].copy()
        return ev


# --------------------------------------------------------------------------------------------
# mechanical systems with y = h(q)
# --------------------------------------------------------------------------------------------


class MechanicalOutputReferenceDynamics(_NonlinearMap):
    """Reference dynamics of ``M(q) vdot + c(q, v) = B u``, ``y = h(q)`` (module docstring).

    Parameters
    ----------
    view : MechanicalView
        With a nonlinear output (``output_expressions`` of ``output_variables``).
    report : ZeroDynamicsReport
        At the start equilibrium (``x0 = [q0, v0]``, ``u0``).
    fast_path : {"auto", "hooks", "symbolic", "none"}
        How ``M``, ``c`` and their derivatives are evaluated
        (:mod:`~drake_stableinv.inversion.evaluation`); ``h`` is always compiled.

    Raises
    ------
    ValueError
        The output does not compile, or its Jacobian has not full rank at the start.
    """

    name = "mechanical_output"

    def __init__(self, view, report, fast_path="auto"):
        lin = report.linearization
        nq = view.num_positions()
        B = np.asarray(view.InputMatrix(), dtype=float)
        m = B.shape[1]
        super().__init__(2 * (nq - m), m, 2 * nq, (2,) * m)
        self._nq, self._ne = nq, nq - m
        self._B = B
        self._terms = _MechanicalTerms(view.model, nq, B, fast_path)
        self.fast_path = self._terms.fast_path
        key = ("mechanical_output", nq)
        self._chart_fn, self._dyn_fn = _Cached(view, key, lambda: self._Compile(view))
        self._q0, self._x0 = lin.x0[:nq].copy(), lin.x0.copy()
        h0, J0 = self._Chart(self._q0[:, None])
        self._y0 = h0[:, 0]
        if np.linalg.matrix_rank(J0[0]) < m:
            raise ValueError("the output Jacobian dh/dq is rank deficient at the start")
        self._N = scipy.linalg.null_space(J0[0]) if nq > m else np.zeros((nq, 0))
        T0 = np.concatenate([J0[0], self._N.T])
        self._T0inv = np.linalg.inv(T0)
        Z = np.zeros((nq, self._ne))
        Ti = self._T0inv[:, m:]
        self._Xz0 = np.block([[Ti, Z], [Z, Ti]])
        s0, g0 = _BatchSigma(T0[None])
        self._sigma0, self._sign0 = float(s0[0]), float(g0[0])

    @staticmethod
    def _Compile(view):
        h = view.output_expressions
        q = view.output_variables
        _CheckTreeSize(h)
        nq = q.size
        v = MakeVectorVariable(nq, "v")
        with np.errstate(all="ignore"):
            J = Jacobian(h, q)
            H = Jacobian(J.ravel(), q)  # (m nq, nq): H[i nq + a, b] = d2 h_i / dq_a dq_b
            Jv = J @ v
            a = Jacobian(Jv, q) @ v  # Jdot v
            a_q = Jacobian(a, q)
            a_v = Jacobian(a, v)
        chart = CompileExpressions(list(h) + list(J.ravel()), list(q))
        dyn = CompileExpressions(list(a) + list(a_q.ravel()) + list(a_v.ravel())
                                 + list(H.ravel()), list(q) + list(v))
        return chart, dyn

    def _Chart(self, q):
        """``h (m, K)`` and ``J (K, m, n_q)``."""
        m, nq = self.num_inputs, self._nq
        out = self._chart_fn(q)
        return out[:m], out[m:].T.reshape(-1, m, nq)

    def _OutputTerms(self, q, v):
        """``a = Jdot v (m, K)``, ``a_q``, ``a_v (K, m, n_q)``, ``H (K, m, n_q, n_q)``."""
        m, nq = self.num_inputs, self._nq
        K = q.shape[1]
        out = self._dyn_fn(np.concatenate([q, v]))
        a = out[:m]
        o = m
        a_q = out[o : o + m * nq].T.reshape(K, m, nq)
        o += m * nq
        a_v = out[o : o + m * nq].T.reshape(K, m, nq)
        o += m * nq
        H = out[o:].T.reshape(K, m, nq, nq)
        return a, a_q, a_v, H

    def Coordinates(self, x):
        """``z = [N^T (q - q0); N^T v]``.

        Parameters
        ----------
        x : (2 n_q, K) array_like

        Returns
        -------
        (2 (n_q - m), K) ndarray
        """
        x = np.asarray(x, dtype=float)
        nq = self._nq
        q0 = self._q0.reshape((-1,) + (1,) * (x.ndim - 1))
        return np.concatenate([self._N.T @ (x[:nq] - q0), self._N.T @ x[nq:]])

    def _Solve(self, Y, z):
        return _SolveChart(self._Chart, Y[0], z[: self._ne], self._N, self._q0, self._sign0,
                           self._y0)

    def State(self, Y, z):
        """``x = [q; v]`` with ``h(q) = y_d``, ``N^T (q - q0) = eta``, ``J v = ydot_d``, ``N^T v =
        etadot``.

        Parameters
        ----------
        Y : (3, m, K) ndarray
        z : (2 (n_q - m), K) ndarray

        Returns
        -------
        (2 n_q, K) ndarray
            NaN where the solve failed.
        """
        q, _, _, T, ok = self._Solve(Y, z)
        v = np.linalg.solve(T, np.concatenate([Y[1], z[self._ne:]]).T[:, :, None])[:, :, 0].T
        return np.where(ok[None, :], np.concatenate([q, v]), np.nan)

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
        """``Phi``, ``U`` (and the Jacobians) at ``Y (3, m, K)``, ``z (2 (n_q - m), K)``.

        ``sigma`` and ``det_sign`` are those of ``beta = J M^-1 B`` (2.13); ``consistency`` is the
        residual of the map (``|h(q) - y_d|``, ``|J v - ydot_d|``); ``chart`` monitors it.

        Parameters
        ----------
        Y : (3, m, K) ndarray
            ``[y_d; ydot_d; yddot_d]``.
        z : (2 (n_q - m), K) ndarray
            ``[eta; etadot]``.
        jacobian : bool
            Also ``zdot_z``, ``u_z``, ``zdot_Y``, ``u_Y``, ``x_z``, ``x_Y``.
        u_guess : (m, K) ndarray or None
            Not used.

        Returns
        -------
        ReferenceEvaluation
        """
        return _InBlocks(self._EvaluateBlock, Y, z, jacobian, u_guess)

    def _EvaluateBlock(self, Y, z, jacobian, u_guess):
        del u_guess
        nq, ne, m = self._nq, self._ne, self.num_inputs
        K = z.shape[1]
        q, h, J, T, ok = self._Solve(Y, z)
        q = np.where(ok[None, :], q, self._q0[:, None])
        chart = _ChartRatio(T, self._sigma0, self._sign0, ok)
        Tinv = _SafeInv(T)  # (K, nq, nq)
        v = (Tinv @ np.concatenate([Y[1], z[ne:]]).T[:, :, None])[:, :, 0].T
        if jacobian:
            M, c, dM, cq, cv = self._terms.Terms(q, v, True)
        else:
            M, c = self._terms.Terms(q, v, False)
        a, a_q, a_v, H = self._OutputTerms(q, v)
        Mk = M.transpose(2, 0, 1)
        Kmat = np.zeros((K, nq + m, nq + m))
        Kmat[:, :nq, :nq] = Mk
        Kmat[:, :nq, nq:] = -self._B
        Kmat[:, nq:, :nq] = J
        Kinv = _SafeInv(Kmat)
        rhs = np.concatenate([-c, Y[2] - a])
        w = (Kinv @ rhs.T[:, :, None])[:, :, 0].T
        vd, u = w[:nq], w[nq:]
        sigma, sign = _BatchSigmaOfInverse(Kinv[:, nq:, nq:])
        sigma = np.where(np.isfinite(sigma), sigma, 0.0)
        zdot = np.concatenate([z[ne:], self._N.T @ vd])
        zdot[:, ~ok] = np.nan  # no state on the start's branch: the point is not usable
        u = np.where(ok[None, :], u, np.nan)
        cons = np.maximum(np.abs(h - Y[0]).max(axis=0),
                          np.abs((J @ v.T[:, :, None])[:, :, 0].T - Y[1]).max(axis=0))
        ev = ReferenceEvaluation(zdot=zdot, u=u, x=np.concatenate([q, v]), sigma=sigma,
                                 det_sign=sign, consistency=cons, chart=chart)
        if not jacobian:
            return ev
        S = 3 * m + 2 * ne  # [y, ydot, yddot, eta, etadot]
        Ty, Te = Tinv[:, :, :m], Tinv[:, :, m:]
        Q = np.zeros((K, nq, S))
        Q[:, :, 0:m] = Ty
        Q[:, :, 3 * m : 3 * m + ne] = Te
        Jv_q = np.einsum("kiab,ka->kib", H, v.T)
        V = np.zeros((K, nq, S))
        V[:, :, m : 2 * m] = Ty
        V[:, :, 3 * m + ne :] = Te
        V -= Ty @ (Jv_q @ Q)
        cqk, cvk = cq.transpose(2, 0, 1), cv.transpose(2, 0, 1)
        Mq_vd = np.einsum("abjk,bk->kaj", dM, vd)
        Hvd = np.einsum("kiab,ka->kib", H, vd.T)
        top = -(cqk @ Q + cvk @ V) - Mq_vd @ Q
        bottom = -(a_q @ Q + a_v @ V) - Hvd @ Q
        bottom[:, :, 2 * m : 3 * m] += np.eye(m)
        dW = Kinv @ np.concatenate([top, bottom], axis=1)  # (K, nq + m, S)
        Z = np.zeros((K, 2 * ne, S))
        Z[:, :ne, 3 * m + ne :] = np.eye(ne)
        Z[:, ne:] = self._N.T @ dW[:, :nq]
        X = np.concatenate([Q, V], axis=1)
        U = dW[:, nq:]
        ev.x_Y, ev.x_z = X[:, :, : 3 * m].copy(), X[:, :, 3 * m :].copy()
        ev.u_Y, ev.u_z = U[:, :, : 3 * m].copy(), U[:, :, 3 * m :].copy()
        ev.zdot_Y, ev.zdot_z = Z[:, :, : 3 * m].copy(), Z[:, :, 3 * m :].copy()
        return ev
