"""How many evaluations of the reference dynamics one call of the nonlinear inverse makes, where
they come from, and what one costs (issue 17: the fixed cost per call).

::

    python benchmarks/bench_evaluations.py [--robot flexible-joint|two-link|cart-pole ...]
                                           [--factor F ...] [--tolerance TOL ...] [--repeats K]

For each robot of :mod:`benchmarks.run` (same plant, context, reference and window): a uniform
call at ``F`` times the engine's default number of samples (``--factor``, default 1/16, the
coarse end of the race) and the default call (adaptive mesh, closed-form tails) at each
``--tolerance``.  Every evaluation of the reference dynamics in one call is counted by its
origin (the innermost functions of the library that asked for it: the Newton iterate or its line
search, a refresh of the Jacobians, the mesh's error estimate, the tails, the tolerance table),
with or without Jacobians, and its number of points; with the number of Newton-matrix builds
and banded factorizations of the sweep.  Then, on the converged iterate of the uniform call,
the process CPU time (best of ``K``) of one evaluation at the nodes with Jacobians, one at the
midpoints (values), one iterate (both, the defects and the Newton matrices) and one
factorization.
"""

import argparse
import collections
import sys
import traceback
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import drake_stableinv as dsi  # noqa: E402
from benchmarks.bench_fixed_cost import _Best, _Call, _Patch, _Tolerance  # noqa: E402
from benchmarks.run import ROBOTS, MakeRobot  # noqa: E402
from drake_stableinv.inversion import (  # noqa: E402
    collocation,
    continuation,
    reference_dynamics,
    sweep,
)

__all__ = ["Count", "main"]

#: Library functions that only pass an evaluation on (left out of its origin).
_PLUMBING = {"Evaluate", "_InBlocks", "_EvaluateValues", "<lambda>", "_EvaluateBlock",
             "_ValuesBlock", "_EvaluateNodes", "wrapped"}


def _Origin(depth=3):
    """The innermost ``depth`` library functions of the current stack, innermost first."""
    names = [f.name for f in traceback.extract_stack()[:-2]
             if "drake_stableinv" in f.filename and f.name not in _PLUMBING]
    return " < ".join(reversed(names[-depth:]))


def Count(call):
    """``(counter, builds, factorizations)`` of one ``call()``: the evaluations by ``(origin,
    kind, points)`` (kind ``"jacobian"``, ``"values"`` or ``"values only (zdot/u)"``)."""
    counts = collections.Counter()
    extra = collections.Counter()
    undo = []
    classes = (reference_dynamics.MechanicalReferenceDynamics,
               reference_dynamics.SystemReferenceDynamics)

    def spy_block(orig, values_only):
        def wrapped(self, Y, z, flag, *rest):
            kind = ("values only (" + "/".join(flag) + ")" if values_only else
                    "jacobian" if flag else "values")
            counts[(_Origin(), kind, int(z.shape[1]))] += 1
            return orig(self, Y, z, flag, *rest)
        return wrapped

    for cls in classes:
        for name, values_only in (("_EvaluateBlock", False), ("_ValuesBlock", True)):
            orig = cls.__dict__.get(name)
            if orig is not None:
                setattr(cls, name, spy_block(orig, values_only))
                undo.append(lambda cls=cls, name=name, orig=orig: setattr(cls, name, orig))

    def counter(key):
        def wrapper_of(orig):
            def wrapped(*a, **k):
                extra[key] += 1
                return orig(*a, **k)
            return wrapped
        return wrapper_of

    undo.append(_Patch(collocation, "_NewtonMatrices", counter("builds")))
    undo.append(_Patch(sweep, "_SweepMatrix", counter("factorizations")))
    try:
        result = call()
    finally:
        for u in reversed(undo):
            u()
    return result, counts, extra["builds"], extra["factorizations"]


def _Converged(call):
    """``(rd, grid, it, bc)``: the converged iterate of the last Newton solve of ``call()``."""
    seen = {}

    def spy(orig):
        def wrapped(method, rd, grid, z, **kw):
            out = orig(method, rd, grid, z, **kw)
            seen.update(rd=rd, grid=grid, it=out[0], bc=kw["bc"])
            return out
        return wrapped

    undo = _Patch(continuation, "_Newton", spy)
    try:
        call()
    finally:
        undo()
    return seen["rd"], seen["grid"], seen["it"], seen["bc"]


def _Costs(call, repeats):
    """Process CPU time [s] of the pieces of one Newton iteration on the converged iterate."""
    rd, grid, it, (C_s, z_a, C_u, z_b) = _Converged(call)
    p, z = rd.max_order, it.z
    nodes = collocation._NodeStack(grid, p) if grid.left.size else grid.Yn[: p + 1]
    zz = z if not grid.left.size else np.concatenate([z, z[:, grid.left]], axis=1)
    r_s, r_u = C_s @ (z[:, 0] - z_a), C_u @ (z[:, -1] - z_b)
    return {
        "nodes with Jacobians": _Best(lambda: rd.Evaluate(nodes, zz, jacobian=True), repeats),
        "midpoints (values)": _Best(lambda: rd.Evaluate(grid.Yc, z[:, 1:]), repeats),
        "iterate (both, defects, Newton matrices)": _Best(
            lambda: collocation._Evaluate(rd, grid, z, True).Dm, repeats),
        "banded factorization + solve": _Best(
            lambda: sweep._SolveSweepStep(it.Dm, it.Dp, it.D, C_s, r_s, C_u, r_u), repeats),
    }


def _Calls(name, factors, tolerances):
    """``[(label, call), ...]``: the uniform calls at ``factors`` and the default calls at
    ``tolerances`` of the robot ``name``."""
    robot = MakeRobot(name)
    probe = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                     output_port_index="y", method="auto", mesh="uniform")
    window = tuple(float(t) for t in probe.window)
    h0 = float(probe.info["time_step"])

    def uniform(f):
        tol = _Tolerance(robot, window, h0 / f)
        return lambda: _Call(robot, window, h0 / f, tol)

    def default(tol):
        return lambda: dsi.ComputeStableInverse(
            robot.plant, robot.reference, context=robot.context, output_port_index="y",
            window=window, tolerance=tol)

    return ([(f"uniform, {f:g} x the default samples", uniform(f)) for f in factors]
            + [(f"default call, tolerance {tol:g}", default(tol)) for tol in tolerances])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", action="append", choices=ROBOTS)
    parser.add_argument("--factor", action="append", type=float)
    parser.add_argument("--tolerance", action="append", type=float)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args(argv)
    for name in args.robot or ("flexible-joint", "cart-pole"):
        calls = _Calls(name, args.factor or (1 / 16,), args.tolerance or (1e-4,))
        for label, call in calls:
            call()  # warm (the kept set-up)
            result, counts, builds, facts = Count(call)
            total = sum(counts.values())
            points = sum(n * k[2] for k, n in counts.items())
            print(f"\n{name}, {label}: {result.times.size} samples, {result.iterations} "
                  f"iterations; {total} evaluations of the reference dynamics ({points} points), "
                  f"{builds} Newton-matrix builds, {facts} banded factorizations")
            print("| evaluations | kind | points | from |\n|---:|---|---:|---|")
            for (origin, kind, K), n in counts.items():
                print(f"| {n} | {kind} | {K} | {origin} |")
        costs = _Costs(calls[0][1], args.repeats)
        print(f"\n{name}, {calls[0][0]}: one Newton iteration's pieces (process CPU, best of "
              f"{args.repeats})")
        for what, t in costs.items():
            print(f"- {what}: {t * 1e3:.3f} ms")


if __name__ == "__main__":
    main()
