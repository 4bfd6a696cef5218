"""Thesis Chapter 7: optimal motion of the flexible space robot (Figures 7.2-7.5, Table 7.1).

Plans the tip trajectory (Definition 10), computes the nonlinear stable inverse on the exact
zero-momentum model (continued in the duration when the planned move has none), simulates the
free-floating robot with joint PD feedback around it, prints a Table 7.1 analog (ours beside the
thesis's) and writes the figures.  ``--plan-only`` stops after planning.

    python diagrams/space_robot_motion.py [--solver snopt|ipopt] [--terms 3] [--plan-only]
                                          [--planning-model linear|exact]
                                          [--plot space_robot_motion.png]
"""

import argparse
import sys

from drake_stableinv.chapters import ch7


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solver", choices=["snopt", "ipopt"], default="snopt")
    parser.add_argument("--terms", type=int, default=3)
    parser.add_argument("--plan-only", action="store_true")
    parser.add_argument("--planning-model", choices=["linear", "exact"], default="linear",
                        help="linear: the thesis's method, the Table 7.1 it reproduces (default); "
                             "exact: plan on the exact model's nonlinear inverse")
    parser.add_argument("--plot", "--out", dest="out", default="space_robot_motion.png",
                        help="PNG of Figures 7.2-7.5 (default space_robot_motion.png)")
    args = parser.parse_args(argv)
    options = ch7.Options(solver=args.solver, terms=args.terms, plan_only=args.plan_only,
                          planning_model=args.planning_model)
    exp = ch7.Run(options, progress=lambda m: print(f"[space-robot] {m}", file=sys.stderr))
    report = ch7.Report(exp)
    pl = report["planning"]
    print(f"{'':30s} {'tf-t0':>7s} {'||u||':>7s} {'||q||':>7s} {'J':>7s}  feasible")
    for name, row in (("ours (optimum)", dict(pl, feasible=True)),
                      ("thesis p*, tf* on our model", pl["thesis_p_star"]),
                      ("sinusoid (7.70) on our model", pl["sinusoid"])):
        print(f"{name:30s} {row['tf_minus_t0']:7.3f} {row['u_l2']:7.3f} {row['q_l2']:7.3f} "
              f"{row['cost']:7.3f}  {'yes' if row['feasible'] else 'NO (not ranked)'}")
    for name, t in pl["thesis_table_7_1"].items():
        print(f"{'thesis Table 7.1 ' + name:30s} {t['time']:7.2f} {t['u_l2']:7.2f} "
              f"{t['q_l2']:7.2f} {t['cost']:7.2f}")
    inv = report.get("inverse", {})
    if "error" in inv:
        print(f"planned move: no inverse ({inv['error_kind']}); shortest feasible tf - t0 = "
              f"{inv['min_feasible_tf_minus_t0']} s (bracket {inv['min_feasible_bracket']})")
    if "u_d_peak" in inv:
        print(f"inverse ({inv['move']}): peak |u_d| = {inv['u_d_peak']} N m")
    if "tracking" in report:
        tr = report["tracking"]
        print(f"tracking: max |y - y_d| = {tr['max_error']} m, PD alone "
              f"{report['baseline']['max_error']} m; spacecraft final {tr['spacecraft_final']} "
              f"vs planned {tr['spacecraft_planned']}")
    ch7.Plot(exp).savefig(args.out)
    print(f"figure written to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
