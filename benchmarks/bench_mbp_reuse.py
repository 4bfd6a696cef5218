"""Fixed cost per call on Drake's MultibodyPlant models before and after the reuse of issue 17
(mbpreuse), side by side in one run.

::

    python benchmarks/bench_mbp_reuse.py [--robot cart-pole|acrobot ...] [--repeats K]
                                         [--json PATH]

For the cart-pole SDF of :mod:`benchmarks.run` and Drake's acrobot URDF (shoulder output, upright,
the move pi -> pi + 0.3 rad on [0, 2] s) at the smallest size of
:mod:`benchmarks.bench_fixed_cost` (``N/16`` samples), warm calls of ``ComputeStableInverse``
(``method="auto"``, uniform mesh), and of the default call (adaptive mesh, closed-form tails,
``tolerance=1e-3``), each in two variants, alternated call by call:

- **before**: as on main before this change: a MultibodyPlant context has no fingerprint (nothing
  reused: linearization, report, set-up and end equilibrium, the verification's linearizer
  recomputed every call), ``LinearizeAt`` through Drake's ``FirstOrderTaylorApproximation``
  (the system converted to AutoDiffXd on every call) and the verification's per-sample AutoDiff
  system converted again;
- **after**: this branch.

Reported: best-of-``K`` process CPU time per call of each, their ratio, the phases of
:func:`benchmarks.bench_fixed_cost.Phases` of each, and whether the results (times, ``u``, ``x``
samples, the Newton iterations) are equal bit for bit (``max |du|`` if not).
"""

import argparse
import contextlib
import json
import math
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import drake_stableinv as dsi  # noqa: E402
from benchmarks.bench_fixed_cost import FACTORS, Phases, _Call, _Tolerance  # noqa: E402
from benchmarks.run import MakeRobot  # noqa: E402
from drake_stableinv.inversion import _reuse, analysis, evaluation  # noqa: E402
from drake_stableinv.trajectories import Cycloidal  # noqa: E402

__all__ = ["Before", "main"]

ROBOTS = ("cart-pole", "acrobot")


def _Acrobot():
    from tests.inversion.multibody_systems import ACROBOT_URL, LoadPlant, Problem

    diagram, _, context = Problem(lambda: LoadPlant(ACROBOT_URL), ["shoulder"],
                                  {"shoulder": np.pi})
    return SimpleNamespace(name="acrobot", plant=diagram, context=context,
                           reference=Cycloidal(0.0, 2.0, [np.pi], [np.pi + 0.3]))


def _MakeRobot(name):
    return _Acrobot() if name == "acrobot" else MakeRobot(name)


def _LinearizeAtMain(system, context, u_port, y_port):
    """``analysis.LinearizeAt`` as on main: Drake's ``FirstOrderTaylorApproximation``."""
    from pydrake.systems.framework import InputPortIndex, OutputPortIndex
    from pydrake.systems.primitives import FirstOrderTaylorApproximation

    context = analysis._PrepareContext(system, context, u_port)
    affine = FirstOrderTaylorApproximation(
        system, context, input_port_index=InputPortIndex(u_port.get_index()),
        output_port_index=OutputPortIndex(y_port.get_index()))
    x0 = context.get_continuous_state_vector().CopyToVector()
    u0 = np.asarray(u_port.Eval(context), dtype=float).copy()
    y0 = np.asarray(y_port.Eval(context), dtype=float).copy()
    n, m, p = x0.size, u0.size, y0.size
    A = np.atleast_2d(affine.A()).reshape(n, n)
    B = np.atleast_2d(affine.B()).reshape(n, m)
    C = np.atleast_2d(affine.C()).reshape(p, n)
    D = np.atleast_2d(affine.D()).reshape(p, m)
    f0 = A @ x0 + B @ u0 + np.asarray(affine.f0()).reshape(n)
    return analysis.Linearization(A, B, C, D, x0, u0, y0, f0)


@contextlib.contextmanager
def Before():
    """The variant "before" (module docstring) while in the block."""
    fingerprint = _reuse._Fingerprint

    def old_fingerprint(system, context):
        if context is not None and context.num_abstract_parameters():
            return None
        return fingerprint(system, context)

    saved = [(_reuse, "_Fingerprint", fingerprint),
             (analysis, "LinearizeAt", analysis.LinearizeAt),
             (evaluation, "_AutoDiffSystem", evaluation._AutoDiffSystem)]
    _reuse._Fingerprint = old_fingerprint
    analysis.LinearizeAt = _LinearizeAtMain
    evaluation._AutoDiffSystem = lambda system: system.ToAutoDiffXd()
    try:
        yield
    finally:
        for module, name, value in saved:
            setattr(module, name, value)


def _Variant(name):
    return Before() if name == "before" else contextlib.nullcontext()


def Measure(name, repeats, progress):
    """The rows of robot ``name``: the uniform call at ``N/16`` samples (with its phases) and
    the default call (adaptive mesh, closed-form tails) at tolerance 1e-3."""
    robot = _MakeRobot(name)
    probe = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                     output_port_index="y", method="auto", mesh="uniform")
    window = tuple(float(t) for t in probe.window)
    h = float(probe.info["time_step"]) / FACTORS[0]
    tol = _Tolerance(robot, window, h)
    calls = {
        "uniform N/16": lambda: _Call(robot, window, h, tol),
        "default, tolerance 1e-3": lambda: dsi.ComputeStableInverse(
            robot.plant, robot.reference, context=robot.context, output_port_index="y",
            tolerance=1e-3),
    }
    rows = []
    for call_name, call in calls.items():
        results, best = {}, {"before": math.inf, "after": math.inf}
        for variant in best:  # warm: the caches of "after" filled
            with _Variant(variant):
                results[variant] = call()
        for _ in range(repeats):
            for variant in best:
                with _Variant(variant):
                    tic = time.process_time()
                    call()
                    best[variant] = min(best[variant], time.process_time() - tic)
        a, b = results["before"], results["after"]
        same = (a.iterations == b.iterations and np.array_equal(a.times, b.times)
                and np.array_equal(a.u_samples, b.u_samples)
                and np.array_equal(a.x_samples, b.x_samples))
        du = math.inf if a.u_samples.shape != b.u_samples.shape else float(
            np.abs(a.u_samples - b.u_samples).max())
        phases = {}
        if call_name.startswith("uniform"):
            for variant in best:
                with _Variant(variant):
                    phases[variant] = Phases(robot, window, h, tol, repeats)
        row = {"robot": name, "call": call_name, "N": int(b.times.size),
               "before_cpu_s": best["before"], "after_cpu_s": best["after"],
               "before_over_after": best["before"] / best["after"], "bit_identical": bool(same),
               "max_abs_du": du, "phases_cpu_s": phases}
        progress(f"[{name}] {call_name}, N = {row['N']}: before {best['before'] * 1e3:.2f} ms, "
                 f"after {best['after'] * 1e3:.2f} ms (CPU, best of {repeats}), ratio "
                 f"{row['before_over_after']:.2f}, bit-identical {same} (max |du| {du:.3g})")
        rows.append(row)
    return rows


def _PhaseText(phases):
    items = sorted(phases.items(), key=lambda kv: -kv[1])
    return ", ".join(f"{k} {v * 1e3:.1f}" for k, v in items if v >= 5e-5)


def Markdown(rows, load) -> str:
    lines = [f"MultibodyPlant fixed cost before / after (load {load}): "
             "`python benchmarks/bench_mbp_reuse.py`", "",
             "| robot | call | N | before CPU [ms] | after CPU [ms] | before / after | "
             "bit-identical |", "|---|---|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['robot']} | {r['call']} | {r['N']} | {r['before_cpu_s'] * 1e3:.2f} | "
                     f"{r['after_cpu_s'] * 1e3:.2f} | {r['before_over_after']:.2f} | "
                     f"{r['bit_identical']} |")
    lines += ["", "| robot | variant | phases (CPU ms) |", "|---|---|---|"]
    for r in rows:
        for variant, phases in r["phases_cpu_s"].items():
            lines.append(f"| {r['robot']} | {variant} | {_PhaseText(phases)} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", action="append", choices=ROBOTS)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    rows = [row for name in args.robot or ROBOTS
            for row in Measure(name, args.repeats, progress)]
    load = [round(v, 1) for v in os.getloadavg()]
    print(Markdown(rows, load))
    if args.json:
        args.json.write_text(json.dumps({"load": load, "rows": rows}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
