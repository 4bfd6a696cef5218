"""Thesis Ch. 6: the two-link flexible arm tracks its tip reference by stable inversion + joint PD.

Inverts the assumed-modes arm (Appendix-A sweep), composes ``u_d`` and ``x_d``
(``TrajectorySource``s), the joint PD law (6.69)-(6.70) and the arm in a ``DiagramBuilder``
(Approach II, Fig. 6.5), simulates from rest at t = 0 and plots the tips against ``y_d``.
``drake-stableinv run two-link`` is the full experiment (computed-torque baseline, report).
"""

import argparse
import json
import sys

import numpy as np

from drake_stableinv import ComputeStableInverse
from drake_stableinv.chapters.ch6 import (
    INVERSE_TIME_STEP,
    DefaultReference,
    MakeStartContext,
    MakeTrackingDiagram,
    RestState,
    TwoLinkGains,
)
from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", default="auto", help="inversion method (default: the sweep)")
    parser.add_argument("--plot", metavar="PATH.png", help="write the figure")
    parser.add_argument("--json", metavar="PATH", help="write the numbers printed (JSON)")
    args = parser.parse_args(argv)

    arm = TwoLinkParams().ToArmParams()
    plant, reference = FlexibleArm(arm), DefaultReference()
    inverse = ComputeStableInverse(plant, reference, context=MakeStartContext(plant, reference.y0),
                                   output_port_index="y", method=args.method,
                                   time_step=INVERSE_TIME_STEP)
    tracking = MakeTrackingDiagram(FlexibleArm(arm), inverse, TwoLinkGains())
    end = reference.tf + 6.0
    log = SimulateDiagram(tracking.diagram, tracking.loggers, start_time=0.0, end_time=end,
                          initial_state=RestState(arm, reference.y0), accuracy=1e-6)
    error = MaxTrackingError(log.times, log.data["y"], reference, 0.0)
    numbers = {"method": inverse.method, "iterations": inverse.iterations,
               "u_d_peak": inverse.Metrics().u_d_peak, "max_error": error}
    print(f"stable inverse ({inverse.method}, {inverse.iterations} iterations); tracking from "
          f"rest at 0 s: max tip error {np.round(error, 7).tolist()} rad")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(numbers, f, indent=2)
    if args.plot:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
        for i in range(2):
            ax[i].plot(log.times, np.degrees(log.data["y"][i]), label=f"y{i + 1}")
            ax[i].plot(log.times, np.degrees(reference.value(log.times)[i]), "k--", label="y_d")
            ax[i].set_ylabel(f"tip {i + 1} [deg]")
            ax[i].legend()
        ax[1].set_xlabel("t [s]")
        fig.savefig(args.plot, dpi=100)
    return 0


if __name__ == "__main__":
    sys.exit(main())
