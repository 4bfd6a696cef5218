"""Thesis Chapter 6 (Figs. 6.4, 6.6 and 6.7): tip tracking of the two-link flexible arm.

A thin front end of :func:`drake_stableinv.chapters.ch6.RunExperiment` (the same library
function as ``drake-stableinv run two-link``)::

    python diagrams/two_link_tip_tracking.py [--json PATH|-] [--plot PATH.png] [--short]
                                             [--compare-methods] [--retune]

``--short`` (or ``STABLEINV_SHORT=1``) skips the open-loop replay of ``u_d`` and the tuned
computed-torque run (the report then has the computed-torque baseline with the thesis's gains
only).  ``--compare-methods`` also computes the inverse by the minimum-energy method and reports
its difference from the sweep; ``--retune`` re-tunes the computed-torque gains (slow).
"""

import argparse
import os
import sys

import numpy as np

from drake_stableinv.chapters.ch6 import MakeReport, PlotExperiment, RunExperiment
from drake_stableinv.cli import Versions, WriteReport
from drake_stableinv.exceptions import StableInversionError


def main(argv=None) -> int:
    """Run the Chapter 6 experiment; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="write the report (- for stdout)")
    parser.add_argument("--plot", metavar="PATH.png", help="write the figure")
    parser.add_argument("--short", action="store_true",
                        help="quick mode (also STABLEINV_SHORT=1): no open-loop replay, no tuned "
                        "computed-torque run")
    parser.add_argument("--compare-methods", action="store_true",
                        help="also invert by the minimum-energy method and report the difference")
    parser.add_argument("--retune", action="store_true",
                        help="re-tune the computed-torque gains (a few hundred simulations)")
    args = parser.parse_args(argv)
    short = args.short or os.environ.get("STABLEINV_SHORT", "") not in ("", "0")

    def progress(message):
        print(f"[two_link_tip_tracking] {message}", file=sys.stderr, flush=True)

    try:
        exp = RunExperiment(replay=not short, baseline_tuned=not short or args.retune,
                            compare_methods=args.compare_methods, retune=args.retune,
                            progress=progress)
        report = MakeReport(exp)
        report["versions"] = Versions()
        if args.plot:
            PlotExperiment(exp, args.plot)
            progress(f"figure written to {args.plot}")
        if args.json:
            WriteReport(report, args.json)
        else:
            inv, trk, base = report["inverse"], report["tracking"], report["baseline"]
            print(f"zero dynamics: {report['zero_dynamics']['num_stable']} stable / "
                  f"{report['zero_dynamics']['num_unstable']} unstable")
            print(f"inverse ({inv['method']}, {inv['iterations']} iterations): peak |u_d| "
                  f"{np.round(inv['u_d_peak'], 5).tolist()} N m, L2 {inv['u_d_l2']:.4f}, "
                  f"{inv['runtime_s']:.3f} s")
            print(f"tracking from rest at {trk['start_time']} s: max tip error "
                  f"{np.array(trk['max_error']).round(7).tolist()} rad")
            print(f"computed torque (same gains): {np.round(base['max_error_deg'], 3).tolist()} deg")
            if "tuned" in base:
                print(f"computed torque (tuned): {np.round(base['tuned']['max_error_deg'], 3).tolist()}"
                      " deg")
        return 0
    except (StableInversionError, ValueError) as err:
        print(f"two_link_tip_tracking: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
