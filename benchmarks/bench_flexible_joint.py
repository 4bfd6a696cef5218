"""Benchmark: the stable inverse of the thesis case (Ch. 5, reference (5.34)) beside one
closed-loop simulation of the same experiment (PD law (5.41), from rest on [0.5, 3] s).

::

    python benchmarks/bench_flexible_joint.py [--repeat N] [--method auto|linear|sweep|min_energy]
                                              [--accuracy A] [--json PATH|-]

Reports the wall times (first call, and min / median of ``N`` repeats) and the ratio
``inverse / simulation`` of the medians.  The target (issue 4): the inverse in well under a second.
"""

import argparse
import json
import platform
import statistics
import sys
import time

from drake_stableinv.chapters.ch5 import (
    DEFAULT_START_TIME,
    FlexibleJointGains,
    MakeStartContext,
    MakeTrackingDiagram,
    RestState,
)
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.robots.flexible_joint import FlexibleJointPlant, ThesisReference
from drake_stableinv.simulation import SimulateDiagram


def _Stats(times):
    return {"first_s": times[0], "min_s": min(times), "median_s": statistics.median(times),
            "samples_s": times}


def Measure(repeat: int = 3, method: str = "auto", accuracy: float = 1e-6) -> dict:
    """Time ``repeat + 1`` inverses and simulations; returns the benchmark record."""
    ref = ThesisReference()
    plant = FlexibleJointPlant()
    context = MakeStartContext(plant, 0.0)
    inv_times, result = [], None
    for _ in range(repeat + 1):
        tic = time.perf_counter()
        result = ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                      method=method)
        inv_times.append(time.perf_counter() - tic)
    td = MakeTrackingDiagram(FlexibleJointPlant(), result, FlexibleJointGains())
    end = ref.tf + 1.0
    sim_times = []
    for _ in range(repeat + 1):
        log = SimulateDiagram(td.diagram, td.loggers, start_time=DEFAULT_START_TIME,
                              end_time=end, initial_state=RestState(0.0), integrator="radau3",
                              accuracy=accuracy)
        sim_times.append(log.runtime_s)
    inv, sim = _Stats(inv_times), _Stats(sim_times)
    return {
        "benchmark": "flexible-joint thesis case (Ch. 5)",
        "method": result.method,
        "requested_method": method,
        "iterations": int(result.iterations),
        "window": [float(result.window[0]), float(result.window[1])],
        "inverse": inv,
        "simulation": {**sim, "span": [DEFAULT_START_TIME, end], "integrator": "radau3",
                       "accuracy": accuracy},
        "ratio_inverse_to_simulation": inv["median_s"] / sim["median_s"],
        "inverse_under_1_s": inv["median_s"] < 1.0,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed repeats after the first")
    parser.add_argument("--method", default="auto", help="inversion method (default auto)")
    parser.add_argument("--accuracy", type=float, default=1e-6, help="integrator accuracy")
    parser.add_argument("--json", metavar="PATH", help="write the record (- for stdout)")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    rec = Measure(args.repeat, args.method, args.accuracy)
    inv, sim = rec["inverse"], rec["simulation"]
    print(f"stable inverse ({rec['method']}, {rec['iterations']} iterations): first "
          f"{inv['first_s']:.3f} s, min {inv['min_s']:.3f} s, median {inv['median_s']:.3f} s")
    print(f"closed-loop simulation [{sim['span'][0]}, {sim['span'][1]}] s ({sim['integrator']}, "
          f"accuracy {sim['accuracy']:g}): first {sim['first_s']:.3f} s, min {sim['min_s']:.3f} s, "
          f"median {sim['median_s']:.3f} s")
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
