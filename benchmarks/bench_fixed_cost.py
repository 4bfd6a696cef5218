"""Where the time of a nonlinear inverse goes (issue 17): the fixed cost per call, the per-sample
cost against its floor, and the phases of a call.

::

    python benchmarks/bench_fixed_cost.py [--robot flexible-joint|two-link ...] [--repeats K]
                                          [--json PATH]

For each robot of :mod:`benchmarks.run` (same plant, context, reference and window) at
``N/16``, ``N/4``, ``N`` uniform samples (``N`` from the engine's default step):

- **inverse**: ``ComputeStableInverse`` (``method="auto"``), best of ``K`` warm calls (wall and
  process CPU time), its Newton iterations;  everything below is process CPU time (on a loaded
  machine the wall time is mostly waiting);
- **floor**: what one Newton iteration cannot do without, timed on the converged problem of the
  same call: one batched evaluation of the reference dynamics with its Jacobians at the nodes
  (and the values at the midpoints and break limits: the collocation defects) plus one banded LU
  factorization and solve of the sweep's linear system; ``inverse / (iterations x floor)`` says
  how far a call is from iterations of pure floor;
- **fixed cost**: the intercept of ``CPU time = a + b N`` fitted through the three sizes (``b``: the
  per-sample cost [us]);
- **phases** of one call at the smallest size (process CPU time, best of ``K``): the set-up
  (reference dynamics, both equilibria), the Newton solve, the result (trajectories, the checks
  through the Drake system, the a-posteriori verification), and the linearization / analysis
  before them.

Progress to stderr, a markdown table to stdout, the numbers to ``--json PATH``.
"""

import argparse
import collections
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import drake_stableinv as dsi  # noqa: E402
from benchmarks.run import ROBOTS, MakeRobot, TimeInverse  # noqa: E402
from drake_stableinv.exceptions import AccuracyError, PreviewWindowError  # noqa: E402
from drake_stableinv.inversion import (  # noqa: E402
    analysis,
    api,
    assembly,
    collocation,
    continuation,
    nonlinear,
    sweep,
    verification,
)

__all__ = ["Floor", "CallFloor", "Phases", "CallPhases", "main"]

FACTORS = (1 / 16, 1 / 4, 1)

#: (module, function) timed in :func:`Phases` (every module that imported the name is patched).
PHASES = (
    (analysis, "LinearizeAt"), (analysis, "ReportFromLinearization"), (api, "_ResolveMethod"),
    (nonlinear, "_Setup"), (nonlinear, "_EndEquilibrium"), (continuation, "_Newton"),
    (assembly, "_Assemble"), (assembly, "_Hermite"), (assembly, "_IndependentChecks"),
    (verification, "VerifySystemInverse"), (nonlinear, "_ToleranceTable"),
)


def _Patch(module, name, wrapper_of):
    """Replace ``module.name`` (and the same object in every drake_stableinv module) by
    ``wrapper_of(original)``; returns the undo function."""
    orig = getattr(module, name)
    new = wrapper_of(orig)
    patched = []
    for mod in list(sys.modules.values()):
        if getattr(mod, "__name__", "").startswith("drake_stableinv") and \
                getattr(mod, name, None) is orig:
            setattr(mod, name, new)
            patched.append(mod)

    def undo():
        for mod in patched:
            setattr(mod, name, orig)
    return undo


def _Call(robot, window, time_step, tolerance):
    extra = {} if tolerance is None else {"tolerance": tolerance}
    return dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                    output_port_index="y", method="auto", window=window,
                                    time_step=time_step, **extra)


def _Tolerance(robot, window, time_step):
    """The engine's default tolerance, or the looser one :mod:`benchmarks.run` retries with."""
    try:
        _Call(robot, window, time_step, None)
        return None
    except PreviewWindowError:
        tol = 1e-6
    except AccuracyError as exc:
        tol = max(1e-6, exc.error_estimate / 100.0)
    try:
        _Call(robot, window, time_step, tol)
    except AccuracyError as exc:
        tol = max(tol, exc.error_estimate / 100.0)
    return tol


def _Best(fn, repeats):
    """Best-of-``repeats`` process CPU time [s] of ``fn()`` (less sensitive to a loaded machine
    than the wall time)."""
    best = math.inf
    for _ in range(repeats):
        tic = time.process_time()
        fn()
        best = min(best, time.process_time() - tic)
    return best


def Floor(robot, window, time_step, tolerance, repeats):
    """``(evaluation_s, factorization_s)`` (process CPU time): one evaluation of an iterate with
    its Jacobians and one banded factorization + solve of the sweep step, on the converged problem
    of a call."""
    return CallFloor(lambda: _Call(robot, window, time_step, tolerance), repeats)


def CallFloor(call, repeats):
    """:func:`Floor` of any call of the collocation engine (``call()`` without arguments, e.g.
    :func:`benchmarks.run._InverseCall`), on the problem of its last Newton solve."""
    seen = {}

    def spy(orig):
        def wrapped(method, rd, grid, z, **kw):
            out = orig(method, rd, grid, z, **kw)
            seen.update(rd=rd, grid=grid, z=out[0].z, bc=kw["bc"])
            return out
        return wrapped

    undo = _Patch(continuation, "_Newton", spy)
    try:
        call()
    finally:
        undo()
    rd, grid, z, bc = seen["rd"], seen["grid"], seen["z"], seen["bc"]
    it = collocation._Evaluate(rd, grid, z, True)
    t_eval = _Best(lambda: collocation._Evaluate(rd, grid, z, True), repeats)
    C_s, z_a, C_u, z_b = bc
    r_s, r_u = C_s @ (z[:, 0] - z_a), C_u @ (z[:, -1] - z_b)
    t_fact = _Best(lambda: sweep._SolveSweepStep(it.Dm, it.Dp, it.D, C_s, r_s, C_u, r_u),
                   repeats)
    return t_eval, t_fact


def Phases(robot, window, time_step, tolerance, repeats):
    """Process CPU time [s] per phase of one call (best of ``repeats``)."""
    return CallPhases(lambda: _Call(robot, window, time_step, tolerance), repeats)


def CallPhases(call, repeats, phases=PHASES):
    """:func:`Phases` of any call (``call()`` without arguments) for the ``(module, function)``
    pairs ``phases``: ``{"module.function": s, ..., "total": s}``, each the best of ``repeats``."""
    acc = collections.defaultdict(float)
    undo = []
    for module, name in phases:
        label = f"{module.__name__.rsplit('.', 1)[-1]}.{name}"

        def timer(orig, key=label):
            def wrapped(*a, **k):
                tic = time.process_time()
                try:
                    return orig(*a, **k)
                finally:
                    acc[key] += time.process_time() - tic
            return wrapped
        undo.append(_Patch(module, name, timer))
    best = {}
    try:
        for _ in range(repeats):
            acc.clear()
            tic = time.process_time()
            call()
            acc["total"] = time.process_time() - tic
            for k, v in acc.items():
                best[k] = min(best.get(k, math.inf), v)
    finally:
        for u in undo:
            u()
    return best


def Measure(name, repeats, progress):
    robot = MakeRobot(name)
    probe = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                     output_port_index="y", method="auto", mesh="uniform")
    window = tuple(float(t) for t in probe.window)
    h0 = float(probe.info["time_step"])
    rows = []
    for f in FACTORS:
        tol = _Tolerance(robot, window, h0 / f)
        wall, cpu, res, _ = TimeInverse(robot, "auto", window, h0 / f, repeats, tol)
        t_eval, t_fact = Floor(robot, window, h0 / f, tol, repeats)
        floor = t_eval + t_fact
        row = {"N": int(res.times.size), "tolerance": tol, "time_s": wall, "cpu_s": cpu,
               "iterations": int(res.iterations), "evaluation_s": t_eval,
               "factorization_s": t_fact, "floor_s": floor,
               "inverse_over_iterations_floor": cpu / (res.iterations * floor)}
        rows.append(row)
        progress(f"[{name}] N = {row['N']:5d}  {wall * 1e3:8.2f} ms (CPU {cpu * 1e3:.2f})  iterations "
                 f"{row['iterations']}  floor {floor * 1e3:.2f} ms (evaluation "
                 f"{t_eval * 1e3:.2f}, factorization {t_fact * 1e3:.2f})  inverse / (it x floor) "
                 f"{row['inverse_over_iterations_floor']:.1f}")
    N = np.array([r["N"] for r in rows], float)
    T = np.array([r["cpu_s"] for r in rows])
    b, a = np.polyfit(N, T, 1)
    tol0 = rows[0]["tolerance"]
    phases = Phases(robot, window, h0 / FACTORS[0], tol0, repeats)
    return {"robot": name, "rows": rows, "fixed_s": float(a), "per_sample_us": float(b * 1e6),
            "phases_cpu_s": phases, "phases_N": rows[0]["N"]}


def Markdown(results, load) -> str:
    lines = [f"Fixed and per-sample cost (load {load}): `python benchmarks/bench_fixed_cost.py`",
             "", "| robot | N | wall [ms] | CPU [ms] | iterations | evaluation [ms] | "
             "factorization [ms] | inverse / (iterations x floor) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for res in results:
        for r in res["rows"]:
            lines.append(f"| {res['robot']} | {r['N']} | {r['time_s'] * 1e3:.2f} | "
                         f"{r['cpu_s'] * 1e3:.2f} | {r['iterations']} | {r['evaluation_s'] * 1e3:.2f} | "
                         f"{r['factorization_s'] * 1e3:.2f} | "
                         f"{r['inverse_over_iterations_floor']:.1f} |")
    lines += ["", "| robot | fixed cost (CPU) [ms] | per sample (CPU) [us] | phases at the "
              "smallest N (CPU ms) |", "|---|---:|---:|---|"]
    for res in results:
        ph = ", ".join(f"{k} {v * 1e3:.1f}" for k, v in
                       sorted(res["phases_cpu_s"].items(), key=lambda kv: -kv[1]))
        lines.append(f"| {res['robot']} | {res['fixed_s'] * 1e3:.1f} | "
                     f"{res['per_sample_us']:.1f} | N = {res['phases_N']}: {ph} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", action="append", choices=ROBOTS)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args(argv)

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    results = [Measure(name, args.repeats, progress) for name in (args.robot or ROBOTS)]
    load = [round(v, 1) for v in os.getloadavg()]
    sys.stdout.write(Markdown(results, load))
    if args.json:
        Path(args.json).write_text(json.dumps({"load_average": load, "results": results},
                                              indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
