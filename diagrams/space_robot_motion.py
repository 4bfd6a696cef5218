"""Thesis Chapter 7: optimal motion of the flexible space robot (Figures 7.2-7.5, Table 7.1).

Plans the tip trajectory (Definition 10) with SNOPT or IPOPT, computes the nonlinear stable inverse
on the exact zero-momentum model (continued in the duration when the planned move has none),
simulates the free-floating robot with joint PD feedback around it, and writes the figures and a
Table 7.1 analog (ours beside the thesis's).

    python diagrams/space_robot_motion.py [--solver snopt|ipopt] [--terms 3] [--plan-only]
                                          [--out space_robot_motion.png]

``--plan-only`` (the short mode used by the tests) stops after planning.
"""

import argparse
import sys

from drake_stableinv.experiments.space_robot import (
    MakeReport,
    PlotExperiment,
    RunExperiment,
    SpaceRobotExperimentParams,
)
from drake_stableinv.planning.space_robot_planning import THESIS_TABLE_7_1


def Table71(report) -> str:
    """Table 7.1 analog: our optimum and the thesis's p* / sinusoid evaluated on our model."""
    pl = report["planning"]
    rows = [("ours (optimum)", pl["tf_minus_t0"], pl["u_l2"], pl["q_l2"], pl["cost"], True),
            ("thesis p*, tf* on our model", pl["thesis_p_star"]["tf_minus_t0"],
             pl["thesis_p_star"]["u_l2"], pl["thesis_p_star"]["q_l2"], pl["thesis_p_star"]["cost"],
             pl["thesis_p_star"]["feasible"]),
            ("sinusoid (7.70) on our model", pl["sinusoid"]["tf_minus_t0"], pl["sinusoid"]["u_l2"],
             pl["sinusoid"]["q_l2"], pl["sinusoid"]["cost"], pl["sinusoid"]["feasible"])]
    for name, key in (("thesis Table 7.1 y_d*", "suboptimal"), ("thesis Table 7.1 y_s", "sinusoid")):
        t = THESIS_TABLE_7_1[key]
        rows.append((name, t["time"], t["u_l2"], t["q_l2"], t["cost"], None))
    lines = [f"{'':32s} {'tf-t0':>8s} {'||u||':>8s} {'||q||':>8s} {'J':>8s}  feasible"]
    for name, T, u, q, J, feas in rows:
        f = "-" if feas is None else ("yes" if feas else "NO (not ranked)")
        lines.append(f"{name:32s} {T:8.3f} {u:8.3f} {q:8.3f} {J:8.3f}  {f}")
    ch = pl["choices"]
    lines.append(f"choices: k = {ch['mode_constants_k']}, (h, d) = {ch['hub_offset_h_d_m']} m, "
                 f"linearization theta = {ch['linearization_theta_deg']} deg, theta0 = "
                 f"{ch['linearization_theta0_deg']} deg, kinematics {ch['kinematics']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solver", choices=["snopt", "ipopt"], default="snopt")
    parser.add_argument("--terms", type=int, default=3)
    parser.add_argument("--plan-only", action="store_true")
    parser.add_argument("--out", default="space_robot_motion.png")
    args = parser.parse_args(argv)
    exp = RunExperiment(SpaceRobotExperimentParams(), solver=args.solver, num_terms=args.terms,
                        plan_only=args.plan_only,
                        progress=lambda m: print(f"[space-robot] {m}", file=sys.stderr))
    report = MakeReport(exp)
    print(Table71(report))
    if "inverse" in report:
        inv = report["inverse"]
        if "error" in inv:
            print(f"planned move: no inverse ({inv['error'][:160]}...); shortest feasible "
                  f"tf - t0 = {inv['min_feasible_tf_minus_t0']}")
        if "tracking" in report:
            tr = report["tracking"]
            print(f"tracking ({tr['move']}): max |y - y_d| = {tr['max_error']} m, PD alone "
                  f"{report['baseline']['max_error']} m, momentum drift {tr['momentum_drift']:.3g}")
    PlotExperiment(exp, args.out)
    print(f"figure written to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
