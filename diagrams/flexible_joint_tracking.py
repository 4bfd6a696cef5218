"""Thesis Chapter 5 (Figs. 5.2 and 5.3): stable-inversion tracking of the flexible-joint robot.

A thin front end of :func:`drake_stableinv.chapters.ch5.RunExperiment` (the same
library function as ``drake-stableinv run flexible-joint``)::

    python diagrams/flexible_joint_tracking.py [--json PATH|-] [--plot PATH.png] [--short]

``--short`` (or ``STABLEINV_SHORT=1``) skips the run from ``x_d(0.5)`` and the causal inverse and
loosens the integrator accuracy to 1e-5 (the errors change by about 1e-9 rad).
"""

import argparse
import os
import sys

from drake_stableinv.chapters.ch5 import MakeReport, PlotExperiment, RunExperiment
from drake_stableinv.cli import Versions, WriteReport
from drake_stableinv.exceptions import StableInversionError


def main(argv=None) -> int:
    """Run the Chapter 5 experiment; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="write the report (- for stdout)")
    parser.add_argument("--plot", metavar="PATH.png", help="write the figure")
    parser.add_argument("--short", action="store_true",
                        help="quick mode (also STABLEINV_SHORT=1): no run from x_d, no causal "
                        "inverse, integrator accuracy 1e-5")
    args = parser.parse_args(argv)
    short = args.short or os.environ.get("STABLEINV_SHORT", "") not in ("", "0")

    def progress(message):
        print(f"[flexible_joint_tracking] {message}", file=sys.stderr, flush=True)

    try:
        exp = RunExperiment(from_desired_state=not short, causal=not short,
                            accuracy=1e-5 if short else 1e-6, progress=progress)
        report = MakeReport(exp)
        report["versions"] = Versions()
        if args.plot:
            PlotExperiment(exp, args.plot)
            progress(f"figure written to {args.plot}")
        if args.json:
            WriteReport(report, args.json)
        else:
            inv, trk, base = report["inverse"], report["tracking"], report["baseline"]
            print(f"inverse ({inv['method']}): peak |u_d| {inv['u_d_peak'][0]:.4f} N m, "
                  f"L2 {inv['u_d_l2']:.4f}, pre-actuation {inv['preactuation_s'][0]:.3f} s, "
                  f"post-actuation {inv['postactuation_s'][0]:.3f} s, {inv['runtime_s']:.3f} s")
            print(f"tracking from rest at {trk['start_time']} s: max |y - y_d| = "
                  f"{trk['max_error'][0]:.4g} rad")
            if base["max_error"] is not None:
                print(f"comparator (I/O linearization): max |y - y_d| = "
                      f"{base['max_error'][0]:.4g} rad")
        return 0
    except (StableInversionError, ValueError) as err:
        print(f"flexible_joint_tracking: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
