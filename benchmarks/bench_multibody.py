"""Cost of the stable inverse of Drake's MultibodyPlant models against one closed-loop simulation.

Models (``tests/inversion/multibody_systems.py``, shared with the tests): Drake's cart-pole SDF
upright (output: the cart position; and, nonlinear, the horizontal position of a point 0.25 m up
the pole), Drake's acrobot URDF upright (output: the shoulder angle) and a three-link chain upright
with a passive first joint (outputs: the two other joint angles), each wrapped by
:func:`drake_stableinv.multibody.MakeMultibodyInversionDiagram`.  For each, side by side in one
process:

- the inverse (``method="auto"``) on its default step: the first call on a fresh Diagram (it
  compiles the plant's ``M(q)`` and ``c(q, v)``) and the best of ``--repeat`` later calls on the
  same Diagram; with ``--autodiff`` also the per-sample AutoDiff evaluation (``fast_path="none"``,
  what every MultibodyPlant got before);
- one closed-loop simulation of the same window: plant + LQR around ``x_d`` + feedforward
  ``u_d``, Drake's ``runge_kutta3`` at accuracy 1e-6, from ``x_d(t_a)`` (best of ``--repeat``),
  and its tracking error ``max |y - y_d|``.

The goal (issue 15): the inverse costs at most one such simulation (ratio <= 1).

    python benchmarks/bench_multibody.py [--repeat R] [--autodiff] [--json PATH]
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: the repository root holds tests/ and benchmarks/
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import drake_stableinv as dsi  # noqa: E402
from drake_stableinv.multibody import PointOutput  # noqa: E402
from drake_stableinv.trajectories import Cycloidal  # noqa: E402
from tests.inversion.multibody_systems import (  # noqa: E402
    ACROBOT_URL,
    CART_POLE_URL,
    LoadChain,
    LoadPlant,
    LqrReplay,
    Problem,
)


def _Cases():
    cart = lambda: LoadPlant(CART_POLE_URL)  # noqa: E731
    return {
        "cart-pole (cart x)": (lambda: Problem(cart, ["CartSlider"], {"PolePin": np.pi}),
                               Cycloidal(0.0, 2.0, [0.0], [0.5])),
        "cart-pole (point on the pole, nonlinear)": (
            lambda: Problem(cart, [PointOutput("Pole", "x", (0.0, 0.0, 0.25))],
                            {"PolePin": np.pi}),
            Cycloidal(0.0, 2.0, [0.0], [0.5])),
        "acrobot (shoulder)": (
            lambda: Problem(lambda: LoadPlant(ACROBOT_URL), ["shoulder"], {"shoulder": np.pi}),
            Cycloidal(0.0, 2.0, [np.pi], [np.pi + 0.3])),
        "3-link chain (joints 1, 2)": (
            lambda: Problem(LoadChain, ["joint1", "joint2"], {"joint0": np.pi}),
            Cycloidal(0.0, 2.0, [0.0, 0.0], [0.2, -0.1])),
    }


def Measure(make, ref, repeat, autodiff):
    """One row: times [s], samples, tracking error, ratios."""
    diagram, _, ctx = make()
    t = time.perf_counter()
    result = dsi.ComputeStableInverse(diagram, ref, context=ctx)
    first = time.perf_counter() - t
    warm = []
    for _ in range(repeat):
        t = time.perf_counter()
        result = dsi.ComputeStableInverse(diagram, ref, context=ctx)
        warm.append(time.perf_counter() - t)
    sims, err = [], None
    for _ in range(repeat):
        err, runtime = LqrReplay(make, result, extra=0.0)
        sims.append(runtime)
    row = {
        "method": result.method, "reference_dynamics": result.info["reference_dynamics"],
        "fast_path": result.info["fast_path"], "samples": int(result.times.size),
        "window": [float(w) for w in result.window], "inverse_first_s": first,
        "inverse_s": min(warm), "simulation_s": min(sims), "tracking_error": err,
    }
    row["ratio"] = row["inverse_s"] / row["simulation_s"]
    row["ratio_first"] = first / row["simulation_s"]
    if autodiff:
        diagram, _, ctx = make()
        t = time.perf_counter()
        dsi.ComputeStableInverse(diagram, ref, context=ctx, fast_path="none")
        row["inverse_autodiff_s"] = time.perf_counter() - t
        row["ratio_autodiff"] = row["inverse_autodiff_s"] / row["simulation_s"]
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--autodiff", action="store_true",
                        help="also time the per-sample AutoDiff path (slow)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    rows = {}
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores)")
    head = ("| model | method, construction | N | inverse first / warm [s] | one simulation [s] "
            "| inverse / simulation (warm, first) | tracking error |")
    print(head + ("" if not args.autodiff else " AutoDiff inverse [s] (ratio) |"))
    print("|" + "---|" * (7 + bool(args.autodiff)))
    for name, (make, ref) in _Cases().items():
        r = Measure(make, ref, args.repeat, args.autodiff)
        rows[name] = r
        line = (f"| {name} | {r['method']}, {r['reference_dynamics']} ({r['fast_path']}) | "
                f"{r['samples']} | {r['inverse_first_s']:.3f} / {r['inverse_s']:.3f} | "
                f"{r['simulation_s']:.3f} | {r['ratio']:.3f}, {r['ratio_first']:.3f} | "
                f"{r['tracking_error']:.2e} |")
        if args.autodiff:
            line += f" {r['inverse_autodiff_s']:.2f} ({r['ratio_autodiff']:.2f}) |"
        print(line, flush=True)
    met = all(r["ratio"] <= 1.0 for r in rows.values())
    print(f"goal inverse <= one simulation: {'met' if met else 'NOT met'} "
          f"(load average {os.getloadavg()[0]:.2f})")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
