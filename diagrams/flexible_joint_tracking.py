"""Thesis Ch. 5: the flexible-joint robot tracks (5.34) by stable inversion and PD (5.40)-(5.41).

Inverts the plant, composes ``u_d`` (a ``TrajectorySource``), the PD law and the plant in a
``DiagramBuilder``, simulates from rest at ``--start-time`` and plots ``y``, ``y_d`` and ``u_d``.
``drake-stableinv run flexible-joint`` is the full experiment (report, comparator, causal inverse).
"""

import argparse
import json
import sys

import numpy as np

from drake_stableinv import ComputeStableInverse
from drake_stableinv.chapters.ch5 import (
    FlexibleJointGains,
    MakeStartContext,
    MakeTrackingDiagram,
    RestState,
)
from drake_stableinv.robots.flexible_joint import FlexibleJointPlant, ThesisReference
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--start-time", type=float, default=0.5, help="plant at rest there [s]")
    parser.add_argument("--accuracy", type=float, default=1e-6, help="integrator accuracy")
    parser.add_argument("--plot", metavar="PATH.png", help="write the figure")
    parser.add_argument("--json", metavar="PATH", help="write the numbers printed (JSON)")
    args = parser.parse_args(argv)

    plant, reference = FlexibleJointPlant(), ThesisReference()
    inverse = ComputeStableInverse(plant, reference, context=MakeStartContext(plant, 0.0),
                                   output_port_index="y")
    tracking = MakeTrackingDiagram(FlexibleJointPlant(), inverse, FlexibleJointGains())
    end = reference.tf + 1.0
    log = SimulateDiagram(tracking.diagram, tracking.loggers, start_time=args.start_time,
                          end_time=end, initial_state=RestState(0.0), integrator="radau3",
                          accuracy=args.accuracy, max_step=0.01)
    error = MaxTrackingError(log.times, log.data["y"], reference, args.start_time)
    numbers = {"method": inverse.method, "window": list(inverse.window), "max_error": error,
               "u_d_peak": inverse.Metrics().u_d_peak}
    print(f"stable inverse ({inverse.method}) on [{inverse.window[0]:.3f}, "
          f"{inverse.window[1]:.3f}] s; tracking from rest at {args.start_time:g} s: "
          f"max |y - y_d| = {error[0]:.4g} rad")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(numbers, f, indent=2)
    if args.plot:
        import matplotlib.pyplot as plt

        t = np.linspace(inverse.window[0], end, 2000)
        fig, ax = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
        ax[0].plot(log.times, log.data["y"][0], label="y")
        ax[0].plot(t, reference.value(t)[0], "k--", label="y_d (5.34)")
        ax[0].set_ylabel("th_l - th_p [rad]")
        ax[0].legend()
        ax[1].plot(t, inverse.u_d.vector_values(np.clip(t, *inverse.window))[0])
        ax[1].set_ylabel("u_d [N m]")
        ax[1].set_xlabel("t [s]")
        fig.savefig(args.plot, dpi=100)
    return 0


if __name__ == "__main__":
    sys.exit(main())
