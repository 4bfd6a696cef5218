"""Benchmark of the exact linear stable inverse: time for N = 1e3, 1e4, 1e5 samples, and its ratio
to one Drake simulation of the same system over the same window.

Run: ``python benchmarks/bench_linear.py [--json PATH]``.
"""

import argparse
import json
import time

import numpy as np

from drake_stableinv.chapters.demo import MakeDemoPlant
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.simulation import MakeFeedforwardDiagram, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal


def Measure(num_samples, repeats=3):
    plant = MakeDemoPlant()
    ref = Cycloidal(0.0, 2.0, [0.0], [1.0])
    probe = ComputeStableInverse(plant, ref)
    t_a, t_b = probe.window
    step = (t_b - t_a) / num_samples
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        result = ComputeStableInverse(plant, ref, time_step=step, window=probe.window)
        best = min(best, time.perf_counter() - start)
    diagram, loggers = MakeFeedforwardDiagram(plant, result, log_period=(t_b - t_a) / 1000)
    sim_best = np.inf
    for _ in range(repeats):
        log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b,
                              initial_state=result.x_d.value(t_a).ravel(), accuracy=1e-10)
        sim_best = min(sim_best, log.runtime_s)
    return {"N": int(result.times.size), "inverse_s": best, "simulation_s": sim_best,
            "inverse_over_simulation": best / sim_best}


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--quick", action="store_true", help="N = 1e3 and 1e4 only")
    args = parser.parse_args()
    sizes = [1_000, 10_000] if args.quick else [1_000, 10_000, 100_000]
    rows = [Measure(n) for n in sizes]
    t = np.array([r["inverse_s"] for r in rows])
    n = np.array([r["N"] for r in rows], dtype=float)
    exponent = float(np.polyfit(np.log(n), np.log(t), 1)[0])
    print(f"{'N':>8} {'inverse [s]':>12} {'simulation [s]':>15} {'ratio':>8}")
    for r in rows:
        print(f"{r['N']:>8d} {r['inverse_s']:>12.4f} {r['simulation_s']:>15.4f} "
              f"{r['inverse_over_simulation']:>8.3f}")
    print(f"fitted scaling exponent: {exponent:.2f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"cases": rows, "scaling_exponent": exponent}, f, indent=2)


if __name__ == "__main__":
    main()
