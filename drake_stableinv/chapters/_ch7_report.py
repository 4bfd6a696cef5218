"""Ch. 7: the report's ``planning`` object and the parts of ``inverse`` the duration search adds."""

import dataclasses

import numpy as np

from drake_stableinv.planning import THESIS_TABLE_7_1

DEG = np.pi / 180.0


def SearchReport(exp):
    """The report's ``inverse`` keys of a planned move without an inverse (the duration search)."""
    inv = {"error": exp.inverse_error}
    first = exp.attempts[0] if exp.attempts else None
    inv["planned_tf_minus_t0"] = first.tf_minus_t0 if first else None
    inv["error_kind"] = first.kind if first else None
    if first is not None and first.kind == "RelativeDegreeError":
        inv["relative_degree_lost"] = {"time": first.time, "theta_deg": first.theta_deg,
                                       "q": first.q, "decoupling_ratio": first.decoupling_ratio}
    inv["min_feasible_tf_minus_t0"] = exp.min_feasible
    inv["min_feasible_bracket"] = exp.min_feasible_bracket
    inv["min_feasible_search"] = (
        "durations grown by 1.5 from the planned one, each solved from scratch (amplitude "
        "continuation), until an inverse exists; then continued downward with warm starts "
        "(initial_guess: the inverse of the shortest converged move, time-scaled) in steps "
        "of 0.95 and bisected between the first warm failure and the last success")
    inv["attempts"] = [dataclasses.asdict(a) for a in exp.attempts]
    return inv


def EvaluationKeys(ev):
    """The cost, its terms, the norms and the maxima of a planned move's evaluation (report keys
    shared by the plans on the linear and on the exact model)."""
    return {
        "cost": ev.cost,
        "cost_terms": dict(ev.cost_terms),
        "u_l2": ev.u_l2,
        "q_l2": ev.q_l2,
        "max_abs_u": ev.max_abs_u.tolist(),
        "max_abs_q": ev.max_abs_q.tolist(),
        "max_abs_vdot": ev.max_abs_vdot.tolist(),
    }


def PlanningReport(exp):
    """The report's ``planning`` object."""
    ev = exp.plan.evaluation

    def short(e):
        return {"tf_minus_t0": e.tf_minus_t0, "p": e.p.tolist(), "cost": e.cost,
                "u_l2": e.u_l2, "q_l2": e.q_l2, "feasible": bool(e.feasible),
                "violations": list(e.violations), "cost_terms": dict(e.cost_terms)}

    return {
        "solver": exp.plan.solver,
        "success": bool(exp.plan.success),
        "solution_status": exp.plan.solution_status,
        "tf_minus_t0": ev.tf_minus_t0,
        "p": ev.p.tolist(),
        **EvaluationKeys(ev),
        "residuals": dict(ev.residuals),
        "runtime_s": exp.plan.runtime_s,
        "cpu_s": exp.plan.cpu_s,
        "thesis_p_star": short(exp.thesis_eval),
        "sinusoid": short(exp.sinusoid_eval),
        "thesis_table_7_1": THESIS_TABLE_7_1,
        "choices": {
            "mode_constants_k": [exp.params.k1, exp.params.k2],
            "hub_offset_h_d_m": [exp.params.h, exp.params.d],
            "linearization_theta_deg": [exp.problem.theta_lin[0] / DEG,
                                        exp.problem.theta_lin[1] / DEG],
            "linearization_theta0_deg": exp.problem.theta0_lin / DEG,
            "kinematics": exp.params.kinematics,
            "output": exp.params.output,
            "num_terms": exp.problem.num_terms,
            "p_star_normalization": "p_1 adjusted so that sum p = [1, 1] (printed sum 0.9999)",
        },
    }


def ConstraintCheck(problem, res):
    """(7.33)-(7.34) on the nonlinear inverse: ``|u_d| <= eps_u``, ``|q_d| <= eps_q``."""
    mu = np.abs(res.u_samples).max(axis=1)
    mq = np.abs(res.x_samples[2:6]).max(axis=1)
    viol = [f"max |u{i + 1}| = {v:.4g} > {e:g}" for i, (v, e) in enumerate(
        zip(mu, problem.eps_u, strict=True)) if v > e]
    names = ("q11", "q12", "q21", "q22")
    viol += [f"max |{n}| = {v:.4g} > {e:g}" for n, v, e in zip(names, mq, problem.eps_q,
                                                                 strict=True) if v > e]
    return {"satisfied": not viol, "violations": viol}


def EigenvaluePairs(ev):
    """Eigenvalues as sorted ``[re, im]`` pairs."""
    ev = np.sort_complex(np.asarray(ev, dtype=complex))
    return [[float(v.real), float(v.imag)] for v in ev]
