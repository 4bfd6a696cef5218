"""This tree's uniform nonlinear inverses against another commit's, side by side in one process:
process CPU time of alternating calls and whether every answer is the same, bit for bit.

::

    python benchmarks/bench_side_by_side.py [--base main] [--repeats K]
                                            [--case ROBOT:FACTOR ...]

The other commit (``--base``, default ``main``) is taken with ``git archive`` into a temporary
directory and imported as the package ``drake_stableinv_base`` (every ``drake_stableinv`` in its
sources renamed, so that its caches, kept on the system objects under attribute names that
contain the package's name, stay apart from this tree's).  Each case is a robot of
:mod:`benchmarks.run` at the uniform step ``h0 / FACTOR`` (``h0`` the engine's default step, the
calls of ``/work/tools/prof/fj.py``): ``ComputeStableInverse(plant, ref, context=...,
output_port_index="y", method="auto", window=W, time_step=h)`` with the tolerance
:mod:`benchmarks.bench_fixed_cost` picks.  Both packages invert the same plant and context
(the reference rebuilt from its class name and move for the other package), the calls
alternate ``K`` times after a warm-up, and each line reports the best and median CPU time of
each side, the median of the paired differences, and whether the samples, the trajectories on
1999 points and ``info`` (the verification without its run time) are the same bit for bit.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(ROOT))

import drake_stableinv as dsi  # noqa: E402
from benchmarks.bench_fixed_cost import _Tolerance  # noqa: E402
from benchmarks.run import MakeRobot  # noqa: E402

CASES = (("cart-pole", 2.0), ("cart-pole", 0.125), ("flexible-joint", 0.0625))


def _ImportBase(commit, where):
    """The package of ``commit`` as ``drake_stableinv_base`` (its sources extracted to
    ``where`` and renamed)."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "drake_stableinv"],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(where)], input=archive, check=True)
    (where / "drake_stableinv").rename(where / "drake_stableinv_base")
    for path in (where / "drake_stableinv_base").rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        path.write_text(text.replace("drake_stableinv", "drake_stableinv_base"), encoding="utf-8")
    sys.path.insert(0, str(where))
    import drake_stableinv_base

    return drake_stableinv_base


def _Call(package, robot, reference, window, step, tolerance):
    extra = {} if tolerance is None else {"tolerance": tolerance}
    return package.ComputeStableInverse(robot.plant, reference, context=robot.context,
                                        output_port_index="y", method="auto", window=window,
                                        time_step=step, **extra)


def _Same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _Info(result):
    info = {k: v for k, v in result.info.items() if k != "verification"}
    check = {k: v for k, v in result.info.get("verification", {}).items() if k != "runtime_s"}
    return json.loads(json.dumps([info, check], default=repr))


def Compare(base, name, factor, repeats):
    """One line of the comparison for the robot ``name`` at ``h0 / factor``."""
    robot = MakeRobot(name)
    probe = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                     output_port_index="y", method="auto", mesh="uniform")
    window = tuple(float(t) for t in probe.window)
    step = float(probe.info["time_step"]) / factor
    tol = _Tolerance(robot, window, step)
    ref = robot.reference
    ref_base = getattr(base.trajectories, type(ref).__name__)(ref.t0, ref.tf, np.array(ref.y0),
                                                              np.array(ref.yf))
    sides = ((base, ref_base), (dsi, ref))
    for _ in range(3):
        for package, reference in sides:
            _Call(package, robot, reference, window, step, tol)
    times = ([], [])
    for _ in range(repeats):
        for k, (package, reference) in enumerate(sides):
            tic = time.process_time()
            _Call(package, robot, reference, window, step, tol)
            times[k].append(time.process_time() - tic)
    old, new = (_Call(p, robot, r, window, step, tol) for p, r in sides)
    grid = np.linspace(old.window[0], old.window[1], 1999)
    bitwise = all(_Same(getattr(old, a), getattr(new, a))
                  for a in ("times", "u_samples", "x_samples")) and all(
        _Same(getattr(old, a).vector_values(grid), getattr(new, a).vector_values(grid))
        for a in ("u_d", "x_d"))
    info = _Info(old) == _Info(new) and old.error_estimate == new.error_estimate
    t_old, t_new = np.array(times[0]) * 1e3, np.array(times[1]) * 1e3
    return (f"{name:15s} N={new.times.size:5d}  base best {t_old.min():.3f} ms (median "
            f"{np.median(t_old):.3f})  this {t_new.min():.3f} ms (median {np.median(t_new):.3f})"
            f"  paired median saving {np.median(t_old - t_new):.3f} ms  bitwise={bitwise} "
            f"info={info}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", default="main", help="the commit to compare with")
    parser.add_argument("--repeats", type=int, default=15, help="alternating calls per side")
    parser.add_argument("--case", action="append", default=None,
                        help="ROBOT:FACTOR (default: the three of /work/tools/prof/fj.py)")
    args = parser.parse_args(argv)
    cases = CASES if args.case is None else [
        (c.split(":")[0], float(c.split(":")[1])) for c in args.case]
    with tempfile.TemporaryDirectory(prefix="stableinv-base-") as tmp:
        base = _ImportBase(args.base, Path(tmp))
        for name, factor in cases:
            print(Compare(base, name, factor, args.repeats), flush=True)


if __name__ == "__main__":
    main()
