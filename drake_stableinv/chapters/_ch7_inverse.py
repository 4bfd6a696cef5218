"""Ch. 7: the shortest move of a planned shape that has a nonlinear stable inverse.

When the planned move ``(T, p)`` (7.35) has no inverse on the exact zero-momentum reduction (lost
relative degree or no convergence), :func:`InverseWithDurationContinuation` multiplies the duration
by ``growth`` until one exists, each move solved from scratch (the amplitude continuation of the
options); from that move the duration is continued downward with warm starts (the inverse's
``initial_guess`` option: the inverse of the shortest converged move, time-scaled), multiplied by
``step_factor`` while the inverse converges, then the bracket ``[first warm failure, last
success]`` is bisected, each midpoint warm-started from the shortest converged move.  A move solved
from scratch can fail where the warm-started one converges, so only warm failures bound the result
from below.  The engine monitors the decoupling matrix at the collocation nodes only; an inverse
whose decoupling matrix, sampled every 0.01 s, falls below the ``decoupling_tolerance`` between
the nodes counts as a failure (``RelativeDegreeError``).
"""

import time as _time
from dataclasses import dataclass

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.exceptions import (
    ConvergenceError,
    RelativeDegreeError,
    StableInversionError,
)
from drake_stableinv.planning import PlanningProblem
from drake_stableinv.robots.space_robot import DecouplingMatrix, ReducedFromTipCoordinates


def Configuration(robot, state) -> dict | None:
    """``theta_deg``, ``q`` and ``decoupling_ratio`` (to the start (0, 5) deg) of a tip-coordinate
    state ``[y, q, ydot, qdot]`` (12); None if missing, non-finite or out of reach."""
    if state is None or np.size(state) != 12 or not np.all(np.isfinite(state)):
        return None
    st = np.ravel(np.asarray(state, dtype=float))
    try:
        r, _ = ReducedFromTipCoordinates(robot, st[:6], st[6:])
    except (ValueError, np.linalg.LinAlgError):
        return None
    start = np.concatenate([PlanningProblem().theta_initial, np.zeros(4)])
    ratio = float(SigmaMin(robot, r[:, None])[0] / SigmaMin(robot, start[:, None])[0])
    return {"theta_deg": [float(v) for v in np.degrees(r[:2])], "q": [float(v) for v in r[2:]],
            "decoupling_ratio": ratio}


@dataclass
class InverseAttempt:
    """One attempt of the nonlinear inverse at a duration ``T`` [s] (a row of the report)."""

    tf_minus_t0: float  # the duration T of the move [s]
    ok: bool  # the inverse converged
    error: str | None = None  # the failure's message
    kind: str | None = None  # exception class name
    time: float | None = None  # where the relative degree was lost / the change was largest [s]
    state: list | None = None  # tip-coordinate state [y, q, ydot, qdot] there
    runtime_s: float = 0.0
    decoupling_ratio: float | None = None  # sigma_min(beta) / its start value at ``state``
    theta_deg: list | None = None  # joint angles at ``state`` [deg]
    q: list | None = None  # modal coordinates at ``state``
    warm_start: float | None = None  # duration of the inverse used as the initial guess [s]
    phase: str = "cold"  # "cold" (from scratch, growing), "step" (warm, 5 % steps), "bisect"


def InverseWithDurationContinuation(robot, problem, p, duration, *, invert, growth=1.5,
                                    max_duration=None, bisections=3, step_factor=0.95,
                                    min_duration=None, max_steps=40, progress=None, **options):
    """``(result or None, duration used or None, attempts)``: the inverse (by ``invert(robot,
    reference, **options)``) of the shortest feasible move of shape ``p`` (module docstring)."""
    if not 0.0 < step_factor < 1.0:
        raise ValueError(f"step_factor must be in (0, 1), got {step_factor}")
    progress = progress or (lambda m: None)
    max_duration = max_duration or problem.duration_bounds[1]
    min_duration = problem.duration_bounds[0] if min_duration is None else min_duration
    tol_dec = options.get("decoupling_tolerance")
    attempts = []

    def attempt(T, guess=None, T_guess=None, phase="cold"):
        ref = problem.Reference(robot, T, p)
        start = _time.perf_counter()
        how = "" if guess is None else f" (warm start from {T_guess:.4g} s)"
        opts = dict(options) if guess is None else dict(options, initial_guess=guess)
        try:
            res = invert(robot, ref, **opts)
            if tol_dec is not None and hasattr(res, "x_d"):
                # the engine monitors beta at the collocation nodes; check between them too
                _, times, r, _ = DesiredJointTrajectory(robot, res)
                ratio, t_r = DecouplingAlongInverse(robot, times, r)
                if ratio < tol_dec:
                    raise RelativeDegreeError(
                        f"the decoupling matrix becomes singular between the collocation nodes "
                        f"at t = {t_r:.6g} s: sigma_min(beta) / start = {ratio:.3g} < "
                        f"decoupling_tolerance = {tol_dec:g} (a finer time_step resolves it)",
                        time=t_r, state=res.x_d.value(t_r).ravel())
            attempts.append(InverseAttempt(T, True, runtime_s=_time.perf_counter() - start,
                                           warm_start=T_guess, phase=phase))
            progress(f"nonlinear inverse for tf - t0 = {T:.4g} s{how}: converged "
                     f"({attempts[-1].runtime_s:.1f} s)")
            return res
        except (RelativeDegreeError, ConvergenceError, StableInversionError) as err:
            st = getattr(err, "state", None)
            config = Configuration(robot, st) or {}
            attempts.append(InverseAttempt(
                T, False, error=str(err), kind=type(err).__name__,
                time=getattr(err, "time", None),
                state=None if st is None else [float(v) for v in np.ravel(st)],
                runtime_s=_time.perf_counter() - start,
                decoupling_ratio=config.get("decoupling_ratio"),
                theta_deg=config.get("theta_deg"), q=config.get("q"), warm_start=T_guess,
                phase=phase))
            progress(f"nonlinear inverse for tf - t0 = {T:.4g} s{how} failed: "
                     f"{type(err).__name__} ({attempts[-1].runtime_s:.1f} s)")
            return None

    res = attempt(duration)
    if res is not None:
        return res, duration, attempts
    hi, best = None, None
    T = duration
    while T < max_duration:
        T = min(T * growth, max_duration)
        r = attempt(T)
        if r is not None:
            hi, best = T, r
            break
    if best is None:
        return None, None, attempts
    # continuation in the duration, downward, each move from the shortest converged one
    lo = None
    for _ in range(max_steps):
        T = hi * step_factor
        if T < min_duration:
            break
        r = attempt(T, best, hi, "step")
        if r is None:
            lo = T
            break
        hi, best = T, r
    if lo is None:
        return best, hi, attempts
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        r = attempt(mid, best, hi, "bisect")
        if r is not None:
            hi, best = mid, r
        else:
            lo = mid
    return best, hi, attempts


def SigmaMin(robot, r):
    """Smallest singular value of the decoupling matrix at each column of ``r (6, K)``."""
    return np.linalg.svd(DecouplingMatrix(robot, r), compute_uv=False)[:, -1]


def DecouplingAlongInverse(robot, times, r):
    """``(min ratio, time)`` of ``sigma_min(beta(r(t))) / sigma_min(beta(r(times[0])))``."""
    sig = SigmaMin(robot, r)
    k = int(np.argmin(sig))
    return float(sig[k] / sig[0]), float(times[k])


def DesiredJointTrajectory(robot, result, num_samples=None):
    """``(joint, times, r, rdot)``: ``[theta_d; thetadot_d]`` as a cubic Hermite on the inverse's
    window (spacing <= 0.01 s, >= 2001 samples) and the arm coordinates ``(6, N)`` there."""
    t_a, t_b = result.window
    n = num_samples or max(2001, int(np.ceil((t_b - t_a) / 0.01)) + 1)
    times = np.linspace(t_a, t_b, n)
    X = np.column_stack([result.x_d.value(t).ravel() for t in times])
    r, rd = ReducedFromTipCoordinates(robot, X[:6], X[6:])
    rdd = np.gradient(rd, times, axis=1)  # only the Hermite slopes of thetadot_d
    joint = PiecewisePolynomial.CubicHermite(times, np.vstack([r[:2], rd[:2]]),
                                             np.vstack([rd[:2], rdd[:2]]))
    return joint, times, r, rd
