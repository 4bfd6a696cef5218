"""Benchmark: the stable inverse of the Chapter 6 default case (cycloidal tip moves on [1, 3] s)
beside one closed-loop simulation of the same experiment (Approach II with the PD law (6.69), from
rest on [0, 9] s).

::

    python benchmarks/bench_two_link.py [--repeat N] [--method auto|linear|sweep|min_energy]
                                        [--accuracy A] [--json PATH|-]

Reports the wall times (the first call, which includes one-time set-up such as compiling the
model's equations for this plant object, and the min / median of ``N`` repeats on the same plant)
at the experiment's sample step (5 ms) and at the engine's default step, and the ratio
``inverse / simulation`` of the medians.  The target (issue 5): the inverse of the
default case in at most 0.5 s.
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time

from drake_stableinv.chapters.ch6 import (
    ACCURACY,
    DEFAULT_START_TIME,
    INVERSE_TIME_STEP,
    LOG_PERIOD,
    SIMULATION_TAIL_S,
    DefaultReference,
    MakeStartContext,
    MakeTrackingDiagram,
    SimulateFromRest,
    TwoLinkGains,
)
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams

TARGET_S = 0.5


def _Stats(times):
    return {"first_s": times[0], "min_s": min(times[1:]), "median_s": statistics.median(times[1:]),
            "samples_s": times}


def Measure(repeat: int = 3, method: str = "auto", accuracy: float = ACCURACY,
            time_step: float | None = INVERSE_TIME_STEP) -> dict:
    """Time ``repeat + 1`` inverses and simulations; returns the benchmark record."""
    ref = DefaultReference()
    arm = TwoLinkParams().ToArmParams()
    plant = FlexibleArm(arm)
    context = MakeStartContext(plant, ref.y0)
    inv_times, result = [], None
    for _ in range(repeat + 1):
        tic = time.perf_counter()
        result = ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                      method=method, time_step=time_step)
        inv_times.append(time.perf_counter() - tic)
    # The engine's own default step, for comparison (same plant: its set-up is already done).
    default_times, default = [], None
    for _ in range(repeat):
        tic = time.perf_counter()
        default = ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                       method=method)
        default_times.append(time.perf_counter() - tic)
    end = ref.tf + SIMULATION_TAIL_S
    sim_times = []
    for _ in range(repeat + 1):
        td = MakeTrackingDiagram(FlexibleArm(arm), result, TwoLinkGains())
        log = SimulateFromRest(td.diagram, td.loggers, arm, ref.y0, start_time=DEFAULT_START_TIME,
                               end_time=end, accuracy=accuracy)
        sim_times.append(log.runtime_s)
    inv, sim = _Stats(inv_times), _Stats(sim_times)
    return {
        "benchmark": "two-link default case (Ch. 6)",
        "method": result.method,
        "requested_method": method,
        "iterations": int(result.iterations),
        "window": [float(result.window[0]), float(result.window[1])],
        "samples": int(result.times.size),
        "time_step": result.info.get("time_step", time_step),
        "inverse": inv,
        "inverse_default_step": {"time_step": default.info.get("time_step"),
                                 "samples": int(default.times.size),
                                 "min_s": min(default_times),
                                 "median_s": statistics.median(default_times)},
        "simulation": {**sim, "span": [DEFAULT_START_TIME, end], "integrator": "runge_kutta3",
                       "accuracy": accuracy, "grid_step": LOG_PERIOD},
        "ratio_inverse_to_simulation": inv["median_s"] / sim["median_s"],
        "target_s": TARGET_S,
        "inverse_within_target": inv["median_s"] <= TARGET_S,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed repeats after the first")
    parser.add_argument("--method", default="auto", help="inversion method (default auto)")
    parser.add_argument("--accuracy", type=float, default=ACCURACY, help="integrator accuracy")
    parser.add_argument("--time-step", type=float, default=INVERSE_TIME_STEP,
                        help=f"sample step of the inverse [s] (default {INVERSE_TIME_STEP:g}, the "
                        "experiment's)")
    parser.add_argument("--json", metavar="PATH", help="write the record (- for stdout)")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    rec = Measure(args.repeat, args.method, args.accuracy, args.time_step)
    inv, sim = rec["inverse"], rec["simulation"]
    print(f"stable inverse ({rec['method']}, {rec['iterations']} iterations, {rec['samples']} "
          f"samples): first {inv['first_s']:.3f} s, then min {inv['min_s']:.3f} s, median "
          f"{inv['median_s']:.3f} s (target {TARGET_S} s)")
    d = rec["inverse_default_step"]
    print(f"  with the engine's default step ({d['samples']} samples): min {d['min_s']:.3f} s, "
          f"median {d['median_s']:.3f} s")
    print(f"closed-loop simulation [{sim['span'][0]}, {sim['span'][1]}] s ({sim['integrator']}, "
          f"accuracy {sim['accuracy']:g}): first {sim['first_s']:.3f} s, then min "
          f"{sim['min_s']:.3f} s, median {sim['median_s']:.3f} s")
    print(f"ratio inverse / simulation (medians): {rec['ratio_inverse_to_simulation']:.3f}")
    if args.json:
        text = json.dumps(rec, indent=2)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            with open(args.json, "w", encoding="utf-8") as f:
                f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
