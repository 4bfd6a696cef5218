"""Chapter 7's tip output through the generic nonlinear normal form, beside the model-specific path.

The space robot's tip ``y = h(r)`` (7.16)-(7.17) (``output="thesis"``) or the exact tip point
(``output="exact"``) is nonlinear in the arm coordinates ``r`` of the zero-momentum reduction.
Chapter 7 inverts it on ``TipCoordinatePlant``, the reduction rewritten by hand in the tip
coordinates ``s = [y, q]`` (then ``y`` is linear).  The generic path inverts ``ZeroMomentumPlant``
itself with :class:`drake_stableinv.inversion.normal_form.MechanicalOutputReferenceDynamics`: ``h``
differentiated symbolically, ``r`` from ``h(r) = y_d`` and ``N^T (r - r0) = eta`` by Newton.  The
reduced ``M_r``, ``c_r`` are far too large symbolically (a Schur complement), so they come from the
model's vectorized float functions with central differences (the ``"hooks"`` fast path).

For the same moves (cycloidal, between the thesis's end points, 30 s) and the same options as
Chapter 7, this prints both inverses' times and their differences (``u_d`` relative, joint angles).

    python benchmarks/bench_ch7_output.py [--duration 30] [--outputs thesis exact]
"""

import argparse
import dataclasses
import time

import numpy as np
from pydrake.symbolic import MakeVectorVariable
from pydrake.trajectories import PiecewisePolynomial

import drake_stableinv as dsi
from drake_stableinv.chapters import ch7
from drake_stableinv.inversion.mechanical_view import MechanicalView
from drake_stableinv.inversion.normal_form import MechanicalOutputReferenceDynamics
from drake_stableinv.robots.space_robot import (
    ReducedFromTipCoordinates,
    TipPosition,
    ZeroMomentumPlant,
)
from drake_stableinv.robots.space_robot.reduction import (
    ReducedBiasTerm,
    ReducedInputMatrix,
    ReducedMassMatrix,
    _ReducedTermsBatch,
)
from drake_stableinv.trajectories import Cycloidal


class _ReducedModel:
    """``M_r``, ``c_r`` of the zero-momentum reduction with vectorized float hooks."""

    def __init__(self, robot):
        self._robot = robot

    def num_positions(self):
        return 6

    def MassMatrix(self, q):
        return ReducedMassMatrix(self._robot, q)

    def BiasTerm(self, q, v):
        return ReducedBiasTerm(self._robot, q, v)

    def MassMatrixBatch(self, q):
        M, _, _ = _ReducedTermsBatch(self._robot, q, np.zeros_like(q), want_bias=False)
        return M.transpose(1, 2, 0)

    def BiasTermBatch(self, q, v):
        return _ReducedTermsBatch(self._robot, q, v)[1]


def GenericInverse(robot, reference, problem, **options):
    """The inverse on ``ZeroMomentumPlant`` through the generic nonlinear normal form."""
    plant = ZeroMomentumPlant(robot)
    ctx = plant.CreateDefaultContext()
    r0 = np.concatenate([problem.theta_initial, np.zeros(4)])
    ctx.SetContinuousState(np.concatenate([r0, np.zeros(6)]))
    plant.get_input_port(0).FixValue(ctx, np.zeros(2))
    report = dsi.AnalyzeZeroDynamics(plant, ctx)
    q = MakeVectorVariable(6, "q")
    with np.errstate(all="ignore"):
        h = np.asarray(TipPosition(robot, q), dtype=object)
    view = MechanicalView(_ReducedModel(robot), ReducedInputMatrix(robot), "model", h=h,
                          q_vars=q)
    rd = MechanicalOutputReferenceDynamics(view, report, fast_path="hooks")
    return dsi.ComputeStableInverse(plant, reference, context=ctx, method="sweep",
                                    reference_dynamics=rd, **options)


def _InArmCoordinates(robot, result):
    """``result`` (tip coordinates ``[y, q, ydot, qdot]``) with ``x_d`` in the arm coordinates
    ``[r, rdot]`` of ``ZeroMomentumPlant``, as an ``initial_guess``."""
    X = result.x_samples
    r, rd = ReducedFromTipCoordinates(robot, X[:6], X[6:])
    x = np.concatenate([r, rd])
    xdot = np.gradient(x, result.times, axis=1)
    x_d = PiecewisePolynomial.CubicHermite(result.times, x, xdot)
    return dataclasses.replace(result, x_d=x_d, x_samples=x)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--outputs", nargs="+", default=["thesis", "exact"])
    args = parser.parse_args(argv)
    params = ch7.SpaceRobotExperimentParams()
    problem = params.Problem()
    for output in args.outputs:
        robot = dataclasses.replace(params.Robot(), output=output)
        y0, yf = problem.Endpoints(robot)
        ref = Cycloidal(problem.t0, problem.t0 + args.duration, y0, yf)
        t = time.perf_counter()
        a = ch7.NonlinearInverse(robot, ref, **ch7.INVERSE_OPTIONS)
        ta = time.perf_counter() - t
        t = time.perf_counter()
        try:
            b = GenericInverse(robot, ref, problem, **ch7.INVERSE_OPTIONS)
            how = "from scratch"
        except dsi.StableInversionError as err:
            print(f"output={output}: the generic path from scratch failed: {type(err).__name__}: "
                  f"{str(err)[:160]}...")
            # warm start from the model-specific inverse, mapped to the arm coordinates
            b = GenericInverse(robot, ref, problem, initial_guess=_InArmCoordinates(robot, a),
                               **ch7.INVERSE_OPTIONS)
            how = "warm-started from the TipCoordinatePlant inverse"
        tb = time.perf_counter() - t
        t_a = max(a.window[0], b.window[0])
        t_b = min(a.window[1], b.window[1])
        tt = np.linspace(t_a, t_b, 4001)
        ua, ub = a.u_d.vector_values(tt), b.u_d.vector_values(tt)
        X = a.x_d.vector_values(tt)
        r, _ = ReducedFromTipCoordinates(robot, X[:6], X[6:])
        dr = np.abs(r[:2] - b.x_d.vector_values(tt)[:2]).max()
        print(f"output={output}: TipCoordinatePlant {ta:.2f} s ({a.iterations} iterations, "
              f"{a.times.size} samples, window {a.window[0]:.3f}..{a.window[1]:.3f}); generic "
              f"{tb:.2f} s ({b.iterations} iterations, {b.times.size} samples, "
              f"{b.info['reference_dynamics']}, {b.info['fast_path']}, {how}); max |u_a - u_b| / "
              "max |u_a| "
              f"= {np.abs(ua - ub).max() / np.abs(ua).max():.2e}; max |theta_a - theta_b| = "
              f"{dr:.2e} rad; peak |u_d| {np.abs(ua).max(axis=1).round(4).tolist()} vs "
              f"{np.abs(ub).max(axis=1).round(4).tolist()} N m")


if __name__ == "__main__":
    main()
