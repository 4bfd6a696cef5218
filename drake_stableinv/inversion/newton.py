"""Newton iterations on the collocated reference dynamics, with the checks of every iterate.

One solve on one grid (:mod:`drake_stableinv.inversion.collocation`):

- ``"sweep"`` (Appendix A): Newton on the residual ``[C_s (z_0 - z_eq,a); D; C_u (z_(N-1) -
  z_eq,b)]`` of the boundary conditions (A.6)-(A.9) and the defects, each step one banded solve
  (:mod:`drake_stableinv.inversion.sweep`), merit ``1/2 |residual|^2``.  Once the iteration is in
  its quadratic regime the banded factorization is kept (chord steps, values only) until a step
  contracts too little: this changes the convergence rate, never the solution.
- ``"min_energy"`` (Sec. 3.2): Gauss-Newton (SQP) steps of ``min 1/2 sum_k w_k |nu_k -
  nu_ref,k|^2`` subject to ``D = 0`` (:mod:`drake_stableinv.inversion.min_energy`), with the l1
  merit function ``J + mu |D|_1``.

Both take a backtracking line search on their merit function and stop when the relative change of
``z`` (or the change still to come, predicted from the contraction rate of the last two steps) is
below the tolerance.  Along every iterate the decoupling matrix (2.13) is monitored: a singular one
(smallest singular value below ``decoupling_tolerance`` times its value at the start equilibrium, or
a change of sign of its determinant) raises
:class:`~drake_stableinv.exceptions.RelativeDegreeError` with the time and the state; a failed
iteration raises :class:`~drake_stableinv.exceptions.ConvergenceError` with the time and state of
the largest change.
"""

import math
from dataclasses import dataclass

import numpy as np

from drake_stableinv.exceptions import (
    ConvergenceError,
    CoordinateChartError,
    RelativeDegreeError,
)
from drake_stableinv.inversion.collocation import _Evaluate, _Points, _WithJacobians
from drake_stableinv.inversion.min_energy import _SolveMinEnergyStep
from drake_stableinv.inversion.sweep import _SolveSweepStep

__all__ = []


def _Fmt(v):
    """``[a, b, ...]`` with 6 significant digits."""
    return "[" + ", ".join(f"{float(a):.6g}" for a in np.ravel(v)) + "]"


_MAX, _MIN = np.maximum.reduce, np.minimum.reduce


def _AllFinite(a):
    """Whether every entry of the float array ``a`` is finite (its largest and smallest are: a
    NaN propagates through both; no temporary array, no floating-point warning)."""
    return not a.size or (math.isfinite(_MAX(a, axis=None)) and math.isfinite(_MIN(a, axis=None)))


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
            if ev.sigma.size and self.sigma0 > 0:  # quick: min(sigma / sigma0) is
                # min(sigma) / sigma0 exactly (a monotone division); NaN fails the test
                low = float(ev.sigma.min()) / self.sigma0
                sign = ev.det_sign
                if low >= self.tol and float(sign.min()) == float(sign.max()) == self.sign0:
                    smallest = min(smallest, low)
                    continue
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

    def Chart(self, it, grid):
        """``(t, x, ratio)`` of the earliest point where a nonlinear map ``x = X(Y, z)`` is not a
        local diffeomorphism (``chart`` NaN, negative or below the tolerance), or None."""
        first = None
        for times, ev in _Points(it, grid):
            if ev.chart is None:
                continue
            bad = ~(ev.chart >= self.tol)
            if np.any(bad):
                k = int(np.nonzero(bad)[0][np.argmin(times[bad])])
                if first is None or times[k] < first[0]:
                    first = (float(times[k]), ev.x[:, k].copy(), float(ev.chart[k]))
        return first

    def _Clean(self, ev):
        """A quick sufficient test that no point of ``ev`` is bad (True: every value finite,
        every ``sigma / sigma0 >= tol`` with the start's determinant sign, the chart regular);
        False only says "look closer" (:meth:`Bad` then runs the exact tests)."""
        if not ev.sigma.size:
            return True
        if not (_AllFinite(ev.zdot) and _AllFinite(ev.u)):
            return False
        if ev.zdot_z is not None and not _AllFinite(ev.zdot_z):
            return False
        # min(sigma) / sigma0 is min(sigma / sigma0) exactly (division by sigma0 > 0 is
        # monotone); a NaN fails the comparison
        if not (self.sigma0 > 0 and float(_MIN(ev.sigma)) / self.sigma0 >= self.tol):
            return False
        sign = ev.det_sign
        if not _MIN(sign) == _MAX(sign) == self.sign0:
            return False
        return ev.chart is None or _MIN(ev.chart) >= self.tol

    def Bad(self, it, grid):
        """Whether the iterate has a non-finite point, a singular decoupling matrix or a failed
        coordinate map."""
        if all(self._Clean(ev) for _, ev in _Points(it, grid)):
            return False
        return (self.Finite(it, grid) is not None or self.Decoupling(it, grid)[0] is not None
                or self.Chart(it, grid) is not None)

    def Raise(self, it, grid, context):
        """Raise for a bad accepted iterate."""
        chart = self.Chart(it, grid)
        if chart is not None:
            _RaiseChart(chart, context)
        fin = self.Finite(it, grid)
        dec, _ = self.Decoupling(it, grid)
        if dec is not None and (fin is None or dec[0] <= fin[0]):
            _RaiseDecoupling(dec, context)
        if fin is not None:
            t, x = fin
            raise ConvergenceError(
                f"{context}: the iterate has non-finite values at t = {t:.6g} s, state x = "
                f"{_Fmt(x)}", time=t, state=x)


def _RaiseChart(chart, context):
    """Raise ``CoordinateChartError`` for the point ``chart = (t, x, ratio)``."""
    t, x, ratio = chart
    why = ("the solve for x failed (no state with these outputs and internal coordinates near "
           "the start's chart)" if not np.isfinite(ratio) else
           "its Jacobian changes orientation" if ratio < 0 else
           f"the smallest singular value of its Jacobian is {ratio:.3g} of the value at the start")
    raise CoordinateChartError(
        f"{context}: the map x = X(xi, z) of the normal-form coordinates is not a local "
        f"diffeomorphism at t = {t:.6g} s ({why}), state x = {_Fmt(x)}. The internal coordinates "
        "z chosen at the start equilibrium do not reach this part of the move: reduce its "
        "amplitude, or choose outputs that stay away from singular configurations",
        time=t, state=x)


def _RaiseDecoupling(dec, context):
    """Raise ``RelativeDegreeError`` for the singular point ``dec = (t, x, ratio, flipped)``."""
    t, x, ratio, flipped = dec
    why = ("its determinant changes sign" if flipped else
           f"its smallest singular value is {ratio:.3g} of the value at the start equilibrium")
    raise RelativeDegreeError(
        f"{context}: the decoupling matrix beta(x) (thesis (2.13)) becomes singular along the "
        f"iterate at t = {t:.6g} s ({why}), state x = {_Fmt(x)}: the relative degree is lost. "
        "The move is too large or too fast for this output; reduce its amplitude or lengthen it",
        time=t, state=x)


@dataclass
class _Cost:
    """Minimum-energy cost ``1/2 sum_k w_k |nu_k - nu_ref,k|^2``."""

    w: np.ndarray  # (N,)
    nu_ref: np.ndarray  # (m, N)
    gamma: object  # None or (gamma(x), gamma_x(x))
    Xz: np.ndarray  # (n, d)

    def Terms(self, it, jacobian):
        """``(e, J)``: the deviations ``nu - nu_ref (m, N)`` and (if ``jacobian``) ``de/dz``."""
        u = it.nodes.u
        x = it.nodes.x
        nu = u if self.gamma is None else u - self.gamma[0](x)
        e = nu - self.nu_ref
        J = None
        if jacobian:
            J = it.nodes.u_z
            if self.gamma is not None:
                Xz = self.Xz if it.nodes.x_z is None else it.nodes.x_z  # nonlinear X: per sample
                J = J - self.gamma[1](x) @ Xz
        return e, J

    def Value(self, it):
        """The cost of the iterate."""
        e, _ = self.Terms(it, False)
        return 0.5 * float(np.sum(self.w * np.sum(e * e, axis=0)))


class _SweepMerit:
    """Newton steps of the sweep, merit ``1/2 |residual|^2``; ``bc = (C_s, z_a, C_u, z_b)``."""

    def __init__(self, bc):
        self.bc = bc

    def _Boundary(self, zz):
        """The residuals ``C_s (z_0 - z_a)``, ``C_u (z_(N-1) - z_b)``."""
        C_s, z_a, C_u, z_b = self.bc
        return C_s @ (zz[:, 0] - z_a), C_u @ (zz[:, -1] - z_b)

    def Step(self, it, chord):
        """``(dz or None, banded matrix, merit, slope)`` (with ``chord``: its factorization)."""
        D = it.D
        r_s, r_u = self._Boundary(it.z)
        mat = None
        if chord is not None:
            dz = chord.Solve(-np.concatenate([r_s, D.T.ravel(), r_u])).reshape(-1, it.z.shape[0]).T
        else:
            dz, mat = _SolveSweepStep(it.Dm, it.Dp, D, self.bc[0], r_s, self.bc[2], r_u)
        merit0 = 0.5 * ((D * D).sum() + r_s @ r_s + r_u @ r_u)
        return dz, mat, merit0, -2.0 * merit0

    def Trial(self, trial, zt, merit0):
        """``(merit, floor)`` of a trial point ``zt``."""
        rs, ru = self._Boundary(zt)
        merit = 0.5 * ((trial.D * trial.D).sum() + rs @ rs + ru @ ru)
        return merit, (1e-13 * (1.0 + float(np.abs(zt).max()))) ** 2 * zt.size


class _MinEnergyMerit:
    """Gauss-Newton steps of the minimum-energy problem, l1 merit ``J + mu |D|_1``."""

    def __init__(self, cost, bc):
        self.cost, self.bc = cost, bc
        self.mu = 0.0

    def Step(self, it, chord):
        """``(dz or None, None, merit, slope)``; raises the penalty ``mu`` as the multipliers need."""
        del chord
        cost, D = self.cost, it.D
        e, J = cost.Terms(it, True)
        g = (cost.w[:, None, None] * np.swapaxes(J, 1, 2) @ e.T[:, :, None])[:, :, 0].T
        dz, lam = _SolveMinEnergyStep(J, cost.w, e, it.Dm, it.Dp, D, *self.bc)
        if dz is None:
            return None, None, None, None
        self.mu = max(self.mu, 2.0 * float(np.abs(lam).max()) + 1e-300)
        merit0 = cost.Value(it) + self.mu * float(np.abs(D).sum())
        slope = float(np.sum(g * dz)) - self.mu * float(np.abs(D).sum())
        return dz, None, merit0, slope

    def Trial(self, trial, zt, merit0):
        """``(merit, floor)`` of a trial point."""
        del zt
        merit = self.cost.Value(trial) + self.mu * float(np.abs(trial.D).sum())
        return merit, 1e-13 * (abs(merit0) + 1e-300)


def _Newton(method, rd, grid, z, *, z_ref, bc, cost, tol, max_iterations, monitor, context):
    """Newton (sweep) or Gauss-Newton (min_energy) iterations from ``z`` (module docstring).
    Returns (iterate with node Jacobians, iterations, history, defect history)."""
    it = _Evaluate(rd, grid, z, True)
    if monitor.Bad(it, grid):
        monitor.Raise(it, grid, context + " (initial guess)")
    merit = _SweepMerit(bc) if method == "sweep" else _MinEnergyMerit(cost, bc)
    history, defects = [], []
    z_scale_min = 1e-14 * (1.0 + float(np.abs(z).max()))
    chord = None  # frozen banded factorization of the sweep
    dz = np.zeros_like(z)
    for k in range(1, max_iterations + 1):
        dz, mat, merit0, slope = merit.Step(it, chord)
        if dz is None or not np.all(np.isfinite(dz)):
            _RaiseSingular(it, grid, k, history, context)
        if method == "sweep" and chord is None:
            # in the quadratic regime: keep this factorization for the next (chord) steps
            pred = float(np.abs(dz).max()) / max(float(np.abs(it.z - z_ref[:, None]).max()),
                                                 z_scale_min)
            if pred < 1e-2:
                chord = mat
        # a chord step that will end the iteration if accepted is evaluated with the Jacobians
        # the solution needs (instead of values now and the Jacobians at the same point next);
        # only where no value depends on u_guess (the previous iterate's input here, the new
        # one's in _WithJacobians: the same values to rounding, which must not change)
        final = chord is not None and not getattr(rd, "values_use_u_guess", True) and _Converged(
            _RelativeStep(it.z + dz, dz, 1.0, z_ref, z_scale_min), history, tol)
        accepted, alpha, last_trial = _LineSearch(rd, grid, it, dz, merit, merit0, slope,
                                                  monitor, chord is not None, final)
        if accepted is None and chord is not None:
            chord = None
            it = _WithJacobians(rd, grid, it)
            continue
        if accepted is None:
            _FailNewton(it, last_trial, dz, grid, monitor, history, context,
                        f"the line search of iteration {k} failed")
        rel = _RelativeStep(accepted.z, dz, alpha, z_ref, z_scale_min)
        if chord is not None and history and rel > 0.25 * history[-1] and rel > tol:
            chord = None  # contracting too slowly: back to Newton from the accepted point
            accepted = _WithJacobians(rd, grid, accepted)
        history.append(rel)
        defects.append(float(np.abs(accepted.D).max()) if accepted.D.size else 0.0)
        it = accepted
        if _Converged(rel, history[:-1], tol):
            if it.nodes.zdot_z is None:  # Jacobians at the solution (for du_d/dt)
                it = _WithJacobians(rd, grid, it)
            return it, k, history, defects
        if k >= 6 and rel > 10.0 * history[-6] and rel > 1e-3:
            _FailNewton(it, None, dz, grid, monitor, history, context, "the iteration diverges")
    _FailNewton(it, None, dz, grid, monitor, history, context,
                f"no convergence to {tol:g} in {max_iterations} iterations")


def _RelativeStep(z_new, dz, alpha, z_ref, z_scale_min):
    """The relative change ``alpha max |dz| / max |z_new - z_ref|`` of a step."""
    scale = max(float(np.abs(z_new - z_ref[:, None]).max()), z_scale_min)
    return alpha * float(np.abs(dz).max()) / scale


def _Converged(rel, history, tol):
    """Whether a step of relative change ``rel`` after the steps ``history`` ends the iteration:
    it is below the tolerance, or (with a contraction rate rho from the last two steps) the
    predicted remaining error ``rho / (1 - rho) * rel`` is."""
    rho = rel / history[-1] if history and history[-1] > 0 else 1.0
    return rel <= tol or (rho < 0.5 and rho / (1.0 - rho) * rel <= tol)


def _LineSearch(rd, grid, it, dz, merit, merit0, slope, monitor, chord, final=False):
    """Backtracking on the merit function: ``(accepted iterate or None, alpha, last trial)``; a
    ``chord`` step is tried once (values only, unless it is the ``final`` one)."""
    alpha = 1.0
    trial = None
    for _ in range(14):
        zt = it.z + alpha * dz
        trial = _Evaluate(rd, grid, zt, not chord or final, guess=it)
        if not monitor.Bad(trial, grid):
            value, floor = merit.Trial(trial, zt, merit0)
            if np.isfinite(value) and (value <= merit0 + 1e-4 * alpha * min(slope, 0.0)
                                       or value <= floor):
                return trial, alpha, trial
        if chord:
            break  # a chord step that does not decrease the merit: refresh the Jacobian
        alpha *= 0.5
    return None, alpha, trial


def _RaiseSingular(it, grid, k, history, context):
    """Raise ``ConvergenceError`` for a singular linearized problem at iteration ``k``."""
    D = it.D
    j = int(np.argmax(np.abs(D).max(axis=0))) if D.size else 0
    x = it.nodes.x[:, j]
    raise ConvergenceError(
        f"{context}: the linearized problem of iteration {k} is singular (near t = "
        f"{grid.times[j]:.6g} s, state x = {_Fmt(x)})", history=history,
        time=float(grid.times[j]), state=x)


def _FailNewton(it, trial, dz, grid, monitor, history, context, what):
    """Raise for a failed iteration: ``RelativeDegreeError`` where the decoupling matrix became
    (nearly) singular, else ``ConvergenceError`` at the largest change."""
    for cand in (trial, it):
        if cand is None:
            continue
        chart = monitor.Chart(cand, grid)
        if chart is not None:
            _RaiseChart(chart, context)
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
