"""What one exact-model evaluation of a Ch. 7 move costs, and the planning on the exact model.

Side by side in one process (ratios are what counts on a loaded machine; CPU seconds too):

1. the engine's inverse of a move from scratch (amplitude continuation) and warm-started from a
   neighbouring move;
2. the planning's evaluation of a neighbouring move (Newton on the fixed grid from the previous
   solution) without and with the implicit-function-theorem gradients of the cost and of every
   constraint row, against the gradients by central differences of whole inverses (two warm
   evaluations per variable);
3. optionally (``--plan``) the whole planning with SNOPT and IPOPT: wall and CPU seconds, the
   number of inverses, J and the solvers' difference.

    python benchmarks/bench_ch7_exact_planning.py [--plan] [--duration 20]
"""

import argparse
import os
import time

import numpy as np

from drake_stableinv.chapters.ch7 import INVERSE_OPTIONS, NonlinearInverse
from drake_stableinv.planning import PlanningProblem, SinusoidCoefficients
from drake_stableinv.planning.exact import PlanExactTrajectory
from drake_stableinv.planning.exact_inverse import EvaluateExactMove, ExactGrid, InitialZ
from drake_stableinv.robots.space_robot import SpaceRobotParams


def _Timed(f):
    w, c = time.perf_counter(), time.process_time()
    out = f()
    return out, time.perf_counter() - w, time.process_time() - c


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="T of the sinusoid [s]")
    parser.add_argument("--plan", action="store_true", help="also the whole planning")
    args = parser.parse_args(argv)
    robot, problem = SpaceRobotParams(output="thesis"), PlanningProblem()
    T, p = args.duration, SinusoidCoefficients(3)
    print(f"load: {os.getloadavg()}")
    res, w, c = _Timed(lambda: NonlinearInverse(robot, problem.Reference(robot, T, p),
                                                **INVERSE_OPTIONS))
    print(f"engine inverse from scratch (T = {T} s): {w:.2f} s wall, {c:.2f} s CPU")
    opts = dict(INVERSE_OPTIONS)
    opts.pop("continuation")
    _, w, c = _Timed(lambda: NonlinearInverse(robot, problem.Reference(robot, T * 0.99, p),
                                              initial_guess=res, **opts))
    print(f"engine inverse warm-started (T = {0.99 * T:.4g} s): {w:.2f} s wall, {c:.2f} s CPU")
    t0 = problem.t0
    pre, post = t0 - res.window[0], res.window[1] - t0 - T
    grid = ExactGrid(t0, pre, post, int(np.ceil(pre / 0.1)), 300, int(np.ceil(post / 0.1)))
    theta = np.concatenate([p.ravel(), [T]])
    ev = EvaluateExactMove(robot, problem, theta, grid, InitialZ(res, grid.Times(T)))
    near = theta.copy()
    near[2] += 0.02
    near[0] -= 0.02
    near[-1] *= 0.99
    _, w0, c0 = _Timed(lambda: EvaluateExactMove(robot, problem, near, grid, ev.z,
                                                 gradients=False))
    e1, w1, c1 = _Timed(lambda: EvaluateExactMove(robot, problem, near, grid, ev.z))
    print(f"planning evaluation, warm: {w0:.2f} s wall / {c0:.2f} s CPU without gradients, "
          f"{w1:.2f} s / {c1:.2f} s with the IFT gradients ({theta.size} variables, "
          f"{e1.constraints.size} constraint rows)")

    def differences():
        grad = np.empty(theta.size)
        for i in range(theta.size):
            h = 1e-4 * max(1.0, abs(near[i]))
            e = np.zeros(theta.size)
            e[i] = h
            a = EvaluateExactMove(robot, problem, near + e, grid, e1.z, gradients=False)
            b = EvaluateExactMove(robot, problem, near - e, grid, e1.z, gradients=False)
            grad[i] = (a.cost - b.cost) / (2 * h)
        return grad

    g_fd, w2, c2 = _Timed(differences)
    print(f"gradients by central differences of whole inverses: {w2:.2f} s wall, {c2:.2f} s CPU "
          f"(IFT / differences: {c1 / c2:.2f} in CPU); max |IFT - differences| of dJ: "
          f"{np.abs(g_fd - e1.cost_gradient).max():.2e} (|dJ| {np.abs(g_fd).max():.3g})")
    if args.plan:
        out = {}
        for s in ("snopt", "ipopt"):
            r, w, c = _Timed(lambda s=s: PlanExactTrajectory(robot, problem, solver=s))
            out[s] = r
            print(f"{s.upper()}: success {r.success} ({r.solution_status}), T = "
                  f"{r.tf_minus_t0:.4f} s, J = {r.cost:.6f}, {w:.1f} s wall, {c:.1f} s CPU, "
                  f"{r.num_evaluations} inverses ({r.num_failed} without inverse)")
        print(f"|J_snopt - J_ipopt| = {abs(out['snopt'].cost - out['ipopt'].cost):.2e}")


if __name__ == "__main__":
    main()
