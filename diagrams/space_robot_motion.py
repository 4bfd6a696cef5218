"""Thesis Chapter 7: optimal motion of the flexible space robot (Figures 7.2-7.5, Table 7.1).

Plans the tip trajectory (Definition 10) with SNOPT or IPOPT, computes the nonlinear stable inverse
on the exact zero-momentum model (continued in the duration when the planned move has none),
simulates the free-floating robot with joint PD feedback around it, and writes the figures and a
Table 7.1 analog (ours beside the thesis's).

    python diagrams/space_robot_motion.py [--solver snopt|ipopt] [--terms 3] [--plan-only]
                                          [--plot space_robot_motion.png]

``--plan-only`` (the short mode used by the tests) stops after planning (Figures 7.2 and 7.3 and
the planning's linear ``u_d``).  ``--out`` is an alias of ``--plot``.
"""

import argparse
import sys

from drake_stableinv.chapters.ch7 import (
    MakeReport,
    PlotExperiment,
    RunExperiment,
    SpaceRobotExperimentParams,
)
from drake_stableinv.planning.space_robot import THESIS_TABLE_7_1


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
                 f"linearization theta = {[round(v, 6) for v in ch['linearization_theta_deg']]} "
                 f"deg, theta0 = {ch['linearization_theta0_deg']:.6g} deg, kinematics "
                 f"{ch['kinematics']}, output {ch['output']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solver", choices=["snopt", "ipopt"], default="snopt")
    parser.add_argument("--terms", type=int, default=3)
    parser.add_argument("--plan-only", action="store_true")
    parser.add_argument("--plot", "--out", dest="out", default="space_robot_motion.png",
                        help="PNG of Figures 7.2-7.5 (default space_robot_motion.png)")
    args = parser.parse_args(argv)
    exp = RunExperiment(SpaceRobotExperimentParams(), solver=args.solver, num_terms=args.terms,
                        plan_only=args.plan_only,
                        progress=lambda m: print(f"[space-robot] {m}", file=sys.stderr))
    report = MakeReport(exp)
    print(Table71(report))
    if "inverse" in report:
        inv = report["inverse"]
        if "error" in inv:
            print(f"planned move (tf - t0 = {inv['planned_tf_minus_t0']:.4g} s): no inverse, "
                  f"{inv['error_kind']}")
            lost = inv.get("relative_degree_lost")
            if lost is not None:
                print(f"  relative degree lost at t = {lost['time']:.4g} s, theta = "
                      f"{[round(v, 2) for v in lost['theta_deg']]} deg, q = "
                      f"{[round(v, 4) for v in lost['q']]}")
            print(f"  shortest feasible tf - t0 = {inv['min_feasible_tf_minus_t0']} s "
                  f"(bracket {inv['min_feasible_bracket']})")
        if "u_d_peak" in inv:
            print(f"inverse ({inv['move']}, tf - t0 = {inv['tf_minus_t0']:.4g} s): peak |u_d| = "
                  f"{[round(v, 4) for v in inv['u_d_peak']]} N m, ||u_d|| = {inv['u_d_l2']:.4g}, "
                  f"planning constraints {inv['planning_constraints']}")
            ver = inv.get("verification", {})
            if ver:
                print(f"  replay: reduced model {ver['reduced_model_residual']:.2e}, full plant "
                      f"{ver['full_plant_residual']:.2e}, output {ver['output_residual_m']:.2e} m, "
                      f"open loop on the zero-momentum model over "
                      f"{ver['open_loop_replay']['horizon_s']:g} s windows "
                      f"{ver['open_loop_replay']['max_error_m']:.2e} m")
        if "tracking" in report:
            tr = report["tracking"]
            print(f"tracking: max |y - y_d| = {tr['max_error']} m, PD alone "
                  f"{report['baseline']['max_error']} m, momentum drift "
                  f"{tr['momentum_drift']:.3g}, spacecraft final {tr['spacecraft_final']} vs "
                  f"planned {tr['spacecraft_planned']}")
    PlotExperiment(exp, args.out)
    print(f"figure written to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
