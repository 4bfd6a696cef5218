"""Stable inversion of a nonlinear discrete-time system ``x[k+1] = f(x[k], u[k])``,
``y[k] = h(x[k], u[k])`` by Newton's method on the recursion.

The unknowns are the states and inputs at the ``K`` samples of the window; the equations are the
recursion ``x[k+1] = f(x[k], u[k])`` (``k < K - 1``), the output ``h(x[k], u[k]) = y_d(t_k)`` at
every sample, and ``n`` boundary conditions, the discrete counterpart of thesis (2.30):

- at the start, the components of ``x[0] - x_a`` along the stable zero dynamics of the start
  equilibrium vanish (``n_s`` rows: the inverse leaves ``x_a`` along its unstable manifold);
- at the end, the components of ``x[K-1] - x_b`` along the unstable zero dynamics of the end
  equilibrium vanish (``n_u`` rows);
- the outputs the last state and input fix beyond the window equal the rest value:
  ``y_i[K - 1 + j] = y_d`` for ``j = 1 .. r_i`` (``rho`` rows, by composing ``f``).

``n_s + n_u + rho = n``: the system is square, its Jacobian (AutoDiffXd of the Drake system at
every sample) is block-bidiagonal and is solved by a sparse LU in ``O(K)``.  For a linear system
its solution is the exact linear discrete inverse (one Newton step); the initial iterate is the
linear inverse of the start linearization, with optional continuation in the amplitude.
"""

import math

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from drake_stableinv.exceptions import (
    ConvergenceError,
    NotHyperbolicError,
    PreviewWindowError,
    RelativeDegreeError,
)
from drake_stableinv.inversion._inputs import FixInnerInputsFrom
from drake_stableinv.inversion.analysis import _ContextWithInputs
from drake_stableinv.inversion.discrete import (
    _CheckEquilibrium,
    _CheckReferenceStart,
    _LinearDiscreteSolver,
    _NotOnUnitCircle,
    _SampleBounds,
    _UserWindow,
)
from drake_stableinv.inversion.discrete_analysis import (
    DiscreteLinearization,
    DiscreteReportFromLinearization,
)
from drake_stableinv.inversion.discrete_result import _BuildResult

__all__ = ["ComputeNewtonDiscreteStableInverse"]


class _DiscreteModel:
    """``f`` and ``h`` of a discrete Drake system with their Jacobians (AutoDiffXd)."""

    def __init__(self, system, context, u_port, y_port):
        try:
            self.ad = system.ToAutoDiffXd()
        except RuntimeError as err:
            raise ValueError(f"method 'newton' needs a system that converts to AutoDiffXd: "
                             f"{err}") from err
        self.context = self.ad.CreateDefaultContext()
        self.context.SetTimeStateAndParametersFrom(context)
        for i in range(system.num_input_ports()):
            if i != u_port.get_index():
                self.ad.get_input_port(i).FixValue(self.context,
                                                   system.get_input_port(i).Eval(context))
        FixInnerInputsFrom(system, context, self.ad, self.context)
        self.u_port = self.ad.get_input_port(u_port.get_index())
        self.y_port = self.ad.get_output_port(y_port.get_index())
        self.sizes = [context.get_discrete_state(i).size()
                      for i in range(context.num_discrete_state_groups())]
        self.n = sum(self.sizes)
        self.m = u_port.size()
        self.p = y_port.size()

    def _Set(self, t, x, u):
        self.context.SetTime(t)
        offset = 0
        for i, size in enumerate(self.sizes):
            self.context.SetDiscreteState(i, x[offset:offset + size])
            offset += size
        self.u_port.FixValue(self.context, u)

    def _Next(self):
        values = self.ad.EvalUniquePeriodicDiscreteUpdate(self.context)
        return np.concatenate([values.get_vector(i).CopyToVector()
                               for i in range(values.num_groups())])

    def Evaluate(self, times, X, U):
        """``f``, ``h`` and their Jacobians at every sample: ``F (n, K)``, ``H (p, K)``,
        ``Fx (K, n, n)``, ``Fu (K, n, m)``, ``Hx (K, p, n)``, ``Hu (K, p, m)``."""
        n, m, p = self.n, self.m, self.p
        K = X.shape[1]
        F, H = np.empty((n, K)), np.empty((p, K))
        Fx, Fu = np.empty((K, n, n)), np.empty((K, n, m))
        Hx, Hu = np.empty((K, p, n)), np.empty((K, p, m))
        for k in range(K):
            xu = InitializeAutoDiff(np.concatenate([X[:, k], U[:, k]]))[:, 0]
            self._Set(times[k], xu[:n], xu[n:])
            nxt = self._Next()
            y = self.y_port.Eval(self.context)
            F[:, k] = ExtractValue(nxt).reshape(n)
            H[:, k] = ExtractValue(y).reshape(p)
            Jf = _Jac(nxt, n + m)
            Jh = _Jac(y, n + m)
            Fx[k], Fu[k] = Jf[:, :n], Jf[:, n:]
            Hx[k], Hu[k] = Jh[:, :n], Jh[:, n:]
        return F, H, Fx, Fu, Hx, Hu

    def Ahead(self, t, x, u, r, T):
        """``[y_i[k + j] for j = 1 .. r_i]`` after ``x[k] = x``, ``u[k] = u`` (the same ``u``
        held: by the relative degree later inputs do not reach these outputs), with the
        Jacobian with respect to ``[x; u]``: ``(rho,)``, ``(rho, n + m)``."""
        n = self.n
        xu = InitializeAutoDiff(np.concatenate([x, u]))[:, 0]
        state, uu = xu[:n], xu[n:]
        rows = {}
        for j in range(1, max(r) + 1):
            self._Set(t + (j - 1) * T, state, uu)
            state = self._Next()
            self._Set(t + j * T, state, uu)
            y = self.y_port.Eval(self.context)
            for i in range(len(r)):
                if j <= r[i]:
                    rows[(i, j)] = y[i]
        order = [(i, j) for i in range(len(r)) for j in range(1, r[i] + 1)]
        vals = np.array([rows[key] for key in order], dtype=object)
        if not order:
            return np.zeros(0), np.zeros((0, n + self.m))
        return np.asarray(ExtractValue(vals), float).reshape(-1), _Jac(vals, n + self.m)


def _Jac(values, size):
    values = np.asarray(values).reshape(-1)
    J = np.asarray(ExtractGradient(values), dtype=float)
    if J.size == 0:
        return np.zeros((values.size, size))
    return J.reshape(values.size, size)


def _Equilibrium(model, t, x0, u0, y_target, max_iterations=50):
    """Newton on ``f(x, u) = x``, ``h(x, u) = y_target`` from ``(x0, u0)``, continued in the
    output in up to 64 steps; ``(x, u)`` or None."""
    n, m = model.n, model.m
    x, u = x0.copy(), u0.copy()
    _, h0, *_ = model.Evaluate(np.array([t]), x[:, None], u[:, None])
    y_start = h0[:, 0]
    for steps in (1, 4, 16, 64):
        x, u = x0.copy(), u0.copy()
        ok = True
        for s in np.arange(1, steps + 1) / steps:
            y = y_start + s * (y_target - y_start)
            for _ in range(max_iterations):
                F, H, Fx, Fu, Hx, Hu = model.Evaluate(np.array([t]), x[:, None], u[:, None])
                g = np.concatenate([F[:, 0] - x, H[:, 0] - y])
                J = np.block([[Fx[0] - np.eye(n), Fu[0]], [Hx[0], Hu[0]]])
                try:
                    d = np.linalg.solve(J, -g)
                except np.linalg.LinAlgError:
                    ok = False
                    break
                x, u = x + d[:n], u + d[n:m + n]
                if np.max(np.abs(d)) <= 1e-13 * (1.0 + np.max(np.abs(np.concatenate([x, u])))):
                    break
            else:
                ok = False
            if not ok or not np.all(np.isfinite(x)):
                ok = False
                break
        if ok:
            return x, u
    return None


class _Problem:
    """The square system of Newton's method on the window's ``K`` samples."""

    def __init__(self, model, times, Y, r, T, x_a, S_a, x_b, S_b, Y_after):
        self.model, self.times, self.Y, self.r, self.T = model, times, Y, r, T
        self.x_a, self.S_a, self.x_b, self.S_b = x_a, S_a, x_b, S_b
        self.Y_after = Y_after  # (rho,) the outputs y_i[K - 1 + j] beyond the window

    def Residual(self, X, U, jacobian=True):
        model = self.model
        n, m, p = model.n, model.m, model.p
        K = X.shape[1]
        F, H, Fx, Fu, Hx, Hu = model.Evaluate(self.times, X, U)
        ahead, J_ahead = model.Ahead(self.times[-1], X[:, -1], U[:, -1], self.r, self.T)
        ns, nu = self.S_a.shape[0], self.S_b.shape[0]
        parts = [self.S_a @ (X[:, 0] - self.x_a)]
        out = H - self.Y
        dyn = X[:, 1:] - F[:, :-1]
        per = np.concatenate([out[:, :-1], dyn], axis=0)  # (p + n, K - 1)
        parts.append(per.T.reshape(-1))
        parts.append(out[:, -1])
        parts.append(self.S_b @ (X[:, -1] - self.x_b))
        parts.append(ahead - self.Y_after)
        g = np.concatenate(parts)
        if not jacobian:
            return g, None
        w = n + m
        rows, cols, vals = [], [], []

        def block(r0, c0, M):
            M = np.asarray(M)
            if M.size == 0:
                return
            ii, jj = np.nonzero(np.ones(M.shape, dtype=bool))
            rows.append(r0 + ii)
            cols.append(c0 + jj)
            vals.append(M.reshape(-1))

        block(0, 0, self.S_a)
        base = ns
        stride = p + n
        # per sample k < K - 1: output rows (p) on [x_k, u_k]; dynamics rows (n) on x_{k+1}, [x_k, u_k]
        k = np.arange(K - 1)
        r0 = base + k * stride
        c0 = k * w
        HxHu = np.concatenate([Hx[:-1], Hu[:-1]], axis=2)  # (K-1, p, w)
        ii, jj = np.meshgrid(np.arange(p), np.arange(w), indexing="ij")
        rows.append((r0[:, None, None] + ii).reshape(-1))
        cols.append((c0[:, None, None] + jj).reshape(-1))
        vals.append(HxHu.reshape(-1))
        FxFu = -np.concatenate([Fx[:-1], Fu[:-1]], axis=2)  # (K-1, n, w)
        ii, jj = np.meshgrid(np.arange(n), np.arange(w), indexing="ij")
        rows.append((r0[:, None, None] + p + ii).reshape(-1))
        cols.append((c0[:, None, None] + jj).reshape(-1))
        vals.append(FxFu.reshape(-1))
        rows.append((r0[:, None] + p + np.arange(n)).reshape(-1))
        cols.append(((c0 + w)[:, None] + np.arange(n)).reshape(-1))
        vals.append(np.ones((K - 1) * n))
        last = base + (K - 1) * stride
        cK = (K - 1) * w
        block(last, cK, np.concatenate([Hx[-1], Hu[-1]], axis=1))
        block(last + p, cK, self.S_b)
        block(last + p + nu, cK, J_ahead)
        size = K * w
        J = scipy.sparse.csc_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                             np.concatenate(cols))),
                                    shape=(size, size))
        return g, J


def _Unpack(v, n, m, K):
    Z = v.reshape(K, n + m).T
    return Z[:n].copy(), Z[n:].copy()


def _Newton(problem, X, U, max_iterations, label):
    """Damped Newton from ``(X, U)``: ``(X, U, history)``; ``ConvergenceError`` on failure."""
    n, m = X.shape[0], U.shape[0]
    K = X.shape[1]
    history = []
    scale_y = max(1.0, float(np.max(np.abs(problem.Y))))
    g, J = problem.Residual(X, U)
    for it in range(max_iterations):
        res = float(np.max(np.abs(g)))
        history.append(res)
        if res <= 1e-12 * scale_y:
            return X, U, history
        try:
            d = scipy.sparse.linalg.splu(J).solve(-g)
        except RuntimeError as err:
            raise ConvergenceError(
                f"Newton's method on the recursion ({label}): the Jacobian is singular at "
                f"iteration {it} ({err}); the relative degree may be lost along the iterate",
                history) from err
        dX, dU = _Unpack(d, n, m, K)
        alpha = 1.0
        for _ in range(12):
            Xn, Un = X + alpha * dX, U + alpha * dU
            gn, Jn = problem.Residual(Xn, Un)
            if np.all(np.isfinite(gn)) and np.max(np.abs(gn)) < res * (1 - 1e-4 * alpha):
                break
            alpha *= 0.5
        else:
            if res <= 1e-9 * scale_y:  # round-off floor reached
                return X, U, history
            raise ConvergenceError(
                f"Newton's method on the recursion ({label}) stalled at residual {res:.3g} after "
                f"{it} iterations; try continuation=8 or a slower move", history)
        step = float(np.max(np.abs(d))) * alpha
        X, U, g, J = Xn, Un, gn, Jn
        if alpha == 1.0 and step <= 1e-13 * (1.0 + float(np.max(np.abs(X)))):
            history.append(float(np.max(np.abs(g))))
            return X, U, history
    res = float(np.max(np.abs(g)))
    history.append(res)
    if res <= 1e-9 * scale_y:
        return X, U, history
    raise ConvergenceError(
        f"Newton's method on the recursion ({label}) did not converge in {max_iterations} "
        f"iterations (residual {res:.3g}); raise max_iterations or use continuation", history)


def _Selectors(report):
    """Rows of ``z = Vinv N^T (x - x_eq)`` at the report's equilibrium: ``(S_stable,
    S_unstable)``."""
    _, Vinv, A_s, _ = report.split()
    ns = A_s.shape[0]
    S = Vinv @ report.normal_form.N.T
    return S[:ns], S[ns:]


def ComputeNewtonDiscreteStableInverse(system, ref, *, report, u_port, y_port, context, window,
                                       tolerance=1e-8, extend_window=True, max_iterations=30,
                                       continuation=None):
    """Stable inverse of a nonlinear discrete-time system by Newton's method on its recursion.

    Parameters
    ----------
    system : System
        Discrete-time, one periodic update, AutoDiffXd-convertible (e.g.
        ``DiscreteTimeApproximation(plant, T, integrator_config)`` with a fixed-step integrator,
        so that the map is smooth, or a ``LeafSystem`` with ``DeclarePeriodicDiscreteUpdateEvent``).
    ref : Reference
        Rest-to-rest reference, tracked at the samples.
    report : DiscreteZeroDynamicsReport
        Of the linearization at the start equilibrium (``context``).
    u_port, y_port : InputPort, OutputPort
        Ports of ``system``.
    context : Context or None
        The start equilibrium (default: zero state and input).
    window : (t_a, t_b) or None
        Time span [s]; default from the decay of the zeros of the start (before the move) and
        end (after it) equilibria.
    tolerance : float
        Relative decay required at both window ends.
    extend_window : bool
        With the default window, lengthen it when the converged inverse has not decayed.
    max_iterations : int
        Newton iterations per continuation step.
    continuation : int or None
        Steps in the amplitude of the move (``None``: one).

    Returns
    -------
    DiscreteStableInverseResult
        ``method = "newton"``; ``info["end_equilibrium"] = (x_b, u_b)``,
        ``info["end_zero_dynamics"]`` the report at the end equilibrium.

    Raises
    ------
    NotHyperbolicError
        Zeros on the unit circle at the start or end equilibrium, or a different number of
        unstable zeros there.
    RelativeDegreeError
        Relative degrees that differ between the start and end equilibria.
    PreviewWindowError
        A given window is too short for the tolerance.
    ConvergenceError
        Newton's method (or the search of the end equilibrium) did not converge.
    ValueError
        Not an equilibrium, bad options, a reference of the wrong size or start.
    """
    lin = report.linearization
    if not report.is_hyperbolic:
        raise _NotOnUnitCircle(report)
    if not 0.0 < tolerance < 1.0:
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance}")
    max_iterations = int(max_iterations)
    if max_iterations < 1:
        raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
    steps = 1 if continuation is None else int(continuation)
    if steps < 1:
        raise ValueError(f"continuation must be None or a positive number of steps, got "
                         f"{continuation}")
    _CheckEquilibrium(lin, False)
    r = report.relative_degree
    m = len(r)
    _CheckReferenceStart(ref, lin, m)
    context = _ContextWithInputs(system, context)
    model = _DiscreteModel(system, context, u_port, y_port)
    T, offset = report.sample_period, report.sample_offset
    rmax = max(r)
    k0, kf = _SampleBounds(ref, T, offset)
    k_lo = k0 - rmax
    x_a, u_a = lin.x0, lin.u0

    # the end equilibrium and its zero dynamics
    t_end = offset + kf * T
    eq = _Equilibrium(model, t_end, x_a, u_a, np.asarray(ref.yf, float))
    if eq is None:
        raise ConvergenceError(f"no equilibrium with output y = {ref.yf.tolist()} was found "
                               "(Newton on f(x, u) = x, h(x, u) = y_f, continued from the start)")
    x_b, u_b = eq
    F, H, Fx, Fu, Hx, Hu = model.Evaluate(np.array([t_end]), x_b[:, None], u_b[:, None])
    lin_b = DiscreteLinearization(Fx[0], Fu[0], Hx[0], Hu[0], x_b, u_b, H[:, 0], F[:, 0] - x_b,
                                  sample_period=T, sample_offset=offset)
    report_b = DiscreteReportFromLinearization(lin_b)
    if not report_b.is_hyperbolic:
        raise _NotOnUnitCircle(report_b)
    if report_b.relative_degree != r:
        raise RelativeDegreeError(
            f"the relative degree changes along the move: {r} at the start equilibrium, "
            f"{report_b.relative_degree} at the end equilibrium")
    if report_b.num_stable != report.num_stable:
        raise NotHyperbolicError(
            f"the number of zeros inside the unit circle changes along the move ({report.num_stable}"
            f" at the start, {report_b.num_stable} at the end equilibrium): a zero crosses the "
            "unit circle", report_b.eigenvalues)
    S_a, _ = _Selectors(report)
    _, S_b = _Selectors(report_b)

    user_window = window is not None
    K_pre, _ = report.preview_samples(tolerance)
    _, K_post = report_b.preview_samples(tolerance)
    if user_window:
        k_a, k_b = _UserWindow(window, T, offset, k_lo, kf)
    else:
        k_a, k_b = k_lo - K_pre, kf + max(K_post, 1)

    solver = _LinearDiscreteSolver(report)
    history_all = []
    iterations = 0
    X = U = None
    pad_a = pad_b = 0
    for _attempt in range(6):
        ks = np.arange(k_a, k_b + rmax + 1)
        Yfull = ref.Derivatives(offset + ks.astype(float) * T, 0)[0]
        K = k_b - k_a + 1
        times = offset + ks[:K].astype(float) * T
        if X is None:
            dY = (Yfull - lin.y0[:, None]) / steps
            _, dx, du = solver.Solve(dY, solver.EndEquilibrium(dY[:, -1])[1])
            X, U = x_a[:, None] + dx, u_a[:, None] + du
        else:  # a longer window: pad the previous solution with the equilibria
            X = np.hstack([np.repeat(x_a[:, None], pad_a, 1), X,
                           np.repeat(x_b[:, None], pad_b, 1)])
            U = np.hstack([np.repeat(u_a[:, None], pad_a, 1), U,
                           np.repeat(u_b[:, None], pad_b, 1)])
        for s in (np.arange(1, steps + 1) / steps if _attempt == 0 else [1.0]):
            Ys = lin.y0[:, None] + s * (Yfull - lin.y0[:, None])
            if s < 1.0:  # the end of a partial move, and its unstable directions
                eq_s = _Equilibrium(model, t_end, x_a, u_a, lin.y0 + s * (ref.yf - lin.y0))
                if eq_s is None:
                    raise ConvergenceError(f"no equilibrium at the amplitude {s:.3g} of the move")
                xs_b = eq_s[0]
                Fs, Hs, Fxs, Fus, Hxs, Hus = model.Evaluate(np.array([t_end]), xs_b[:, None],
                                                            eq_s[1][:, None])
                _, Sb_s = _Selectors(DiscreteReportFromLinearization(DiscreteLinearization(
                    Fxs[0], Fus[0], Hxs[0], Hus[0], xs_b, eq_s[1], Hs[:, 0], Fs[:, 0] - xs_b,
                    sample_period=T, sample_offset=offset)))
            else:
                xs_b, Sb_s = x_b, S_b
            Ya = np.array([Ys[i, K - 1 + j] for i in range(m) for j in range(1, r[i] + 1)])
            problem = _Problem(model, times, Ys[:, :K], r, T, x_a, S_a, xs_b, Sb_s, Ya)
            X, U, hist = _Newton(problem, X, U, max_iterations, f"amplitude {s:.3g}")
            history_all.extend(hist)
            iterations += len(hist) - 1
        # decay at both ends, relative to the move's scale
        dx, du = X - x_a[:, None], U - u_a[:, None]
        sx = max(float(np.max(np.abs(dx))), 1e-300)
        su = max(float(np.max(np.abs(du))), float(np.max(np.abs(U - u_b[:, None]))), 1e-300)
        dev_a = max(np.max(np.abs(dx[:, 0])) / sx, np.max(np.abs(du[:, 0])) / su)
        dev_b = max(np.max(np.abs(X[:, -1] - x_b)) / sx, np.max(np.abs(U[:, -1] - u_b)) / su)
        if dev_a <= tolerance and dev_b <= tolerance:
            break
        mag = np.abs(report.eigenvalues)
        zu = mag[mag > 1.0]
        mag_b = np.abs(report_b.eigenvalues)
        zs = mag_b[mag_b < 1.0]
        pad_a = (int(math.ceil(math.log(dev_a / tolerance) / math.log(zu.min()))) + 2
                 if dev_a > tolerance and zu.size else 0)
        pad_b = (int(math.ceil(math.log(dev_b / tolerance) / -math.log(max(zs.max(), 1e-300))))
                 + 2 if dev_b > tolerance and zs.size else 0)
        if user_window or not extend_window:
            ta, tb = offset + (k_a - pad_a) * T, offset + (k_b + pad_b) * T
            raise PreviewWindowError(
                f"the stable inverse has not decayed to the tolerance {tolerance:g} at the window "
                f"ends: relative deviation {dev_a:.3g} at t_a = {offset + k_a * T:g} s and "
                f"{dev_b:.3g} at t_b = {offset + k_b * T:g} s. A window of about [{ta:.6g}, "
                f"{tb:.6g}] s is needed", (ta, tb))
        k_a, k_b = k_a - pad_a, k_b + pad_b
    else:
        raise PreviewWindowError("could not find a window long enough",
                                 (offset + k_a * T, offset + k_b * T))
    g, _ = problem.Residual(X, U, jacobian=False)
    return _BuildResult(
        ks=np.arange(k_a, k_b + 1), x=X, u=U, T=T, offset=offset, continuous=None,
        reference=ref,
        info={"preview_samples": (K_pre, K_post), "decay": (float(dev_a), float(dev_b)),
              "end_equilibrium": (x_b, u_b), "end_zero_dynamics": report_b,
              "continuation": steps},
        method="newton", iterations=iterations, history=history_all,
        residual=float(np.max(np.abs(g))), zero_dynamics=report, y_samples=Yfull[:, :K],
        intersample_error=None)
