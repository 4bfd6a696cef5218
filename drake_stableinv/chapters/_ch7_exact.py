"""Ch. 7 on the exact model: the planning report and the Table 7.1 analog on the exact inverse.

Every row of the table is one move evaluated on the *exact* zero-momentum reduction by the
engine's nonlinear inverse (:func:`drake_stableinv.chapters.ch7.NonlinearInverse`; from scratch
with amplitude continuation, or warm-started): ``T``, ``||u_d||``, ``||q_d||`` (trapezoidal L2 on
the inverse's window), ``J`` (7.32) and the constraints (7.33)-(7.34) on that inverse's
interpolants sampled uniformly (:func:`SampledConstraintCheck`: the peaks between the nodes
count); a move without an inverse is infeasible on the exact model.
"""

import time as _time

import numpy as np

from drake_stableinv.chapters._ch7_inverse import InverseWithDurationContinuation
from drake_stableinv.chapters._ch7_report import EvaluationKeys
from drake_stableinv.exceptions import StableInversionError


def InverseNorms(res):
    """``(u_l2, q_l2)`` of an inverse in the tip coordinates (trapezoid on its nodes)."""
    t = np.asarray(res.times, dtype=float)
    u = np.asarray(res.u_samples, dtype=float)
    q = np.asarray(res.x_samples, dtype=float)[2:6]
    return (float(np.sqrt(np.trapezoid(np.sum(u * u, axis=0), t))),
            float(np.sqrt(np.trapezoid(np.sum(q * q, axis=0), t))))


def SampledConstraintCheck(problem, res, num_samples: int = 20001):
    """(7.33)-(7.34) on the inverse's interpolants ``u_d(t)``, ``q_d(t)`` sampled uniformly on its
    window (the peaks between the nodes included; :func:`ConstraintCheck` checks the nodes)."""
    t = np.linspace(*res.window, num_samples)
    mu = np.abs(res.u_d.vector_values(t)).max(axis=1)
    mq = np.abs(res.x_d.vector_values(t)[2:6]).max(axis=1)
    viol = [f"max |u{i + 1}| = {v:.5g} > {e:g}" for i, (v, e) in enumerate(
        zip(mu, problem.eps_u, strict=True)) if v > e]
    names = ("q11", "q12", "q21", "q22")
    viol += [f"max |{n}| = {v:.5g} > {e:g}" for n, v, e in zip(names, mq, problem.eps_q,
                                                                 strict=True) if v > e]
    return {"satisfied": not viol, "violations": viol, "max_abs_u": mu.tolist(),
            "max_abs_q": mq.tolist(), "num_samples": int(num_samples)}


def ExactRow(problem, label, T, p, res, error=None, runtime_s=0.0, check=None):
    """One row of the Table 7.1 analog (``res`` None: no inverse, with ``error``)."""
    row = {"move": label, "tf_minus_t0": float(T), "p": np.asarray(p).tolist(),
           "has_inverse": res is not None, "runtime_s": float(runtime_s)}
    if res is None:
        row.update({"u_l2": None, "q_l2": None, "cost": None, "feasible_on_exact_model": False,
                    "error": error})
        return row
    u_l2, q_l2 = InverseNorms(res)
    cost = problem.w_t * T + problem.w_u * u_l2 + problem.w_q * q_l2
    row.update({"u_l2": u_l2, "q_l2": q_l2, "cost": float(cost),
                "max_abs_u": check["max_abs_u"], "max_abs_q": check["max_abs_q"],
                "feasible_on_exact_model": bool(check["satisfied"]),
                "violations": list(check["violations"])})
    return row


def EvaluateOnExactModel(robot, problem, label, T, p, *, invert, check, options,
                         initial_guess=None, progress=None):
    """The row of the move ``(T, p)``: its engine inverse (warm from ``initial_guess`` if
    given, else from scratch) and ``check(problem, res)`` of (7.33)-(7.34)."""
    progress = progress or (lambda m: None)
    ref = problem.Reference(robot, T, p)
    opts = dict(options)
    if initial_guess is not None:
        opts.pop("continuation", None)
        opts["initial_guess"] = initial_guess
    start = _time.perf_counter()
    try:
        res = invert(robot, ref, **opts)
    except StableInversionError as err:
        progress(f"Table 7.1 analog: {label} (T = {T:.4g} s) has no inverse on the exact model "
                 f"({type(err).__name__})")
        return ExactRow(problem, label, T, p, None, error=f"{type(err).__name__}: {err}",
                        runtime_s=_time.perf_counter() - start), None
    row = ExactRow(problem, label, T, p, res, runtime_s=_time.perf_counter() - start,
                   check=check(problem, res))
    progress(f"Table 7.1 analog: {label} (T = {T:.4g} s): J = {row['cost']:.5g}, feasible "
             f"{row['feasible_on_exact_model']}")
    return row, res


def ExactPlanningReport(plan):
    """The report's ``planning`` keys of a plan on the exact model."""
    ev = plan.evaluation
    return {
        "solver": plan.solver,
        "success": bool(plan.success),
        "solution_status": plan.solution_status,
        "tf_minus_t0": plan.tf_minus_t0,
        "p": plan.p.tolist(),
        **EvaluationKeys(ev),
        "decoupling_min_ratio": ev.decoupling_min_ratio,
        "decoupling_margin": plan.margin,
        "bound_fraction": plan.bound_fraction,
        "runtime_s": plan.runtime_s,
        "cpu_s": plan.cpu_s,
        "start_inverse_runtime_s": plan.start_runtime_s,
        "num_evaluations": plan.num_evaluations,
        "num_failed_evaluations": plan.num_failed,
        "constraint_rounds": plan.rounds,
        "gradients": "implicit-function theorem on the converged collocation system "
                     "(planning.exact_inverse)",
        "start": {"tf_minus_t0": float(plan.initial.theta[-1]),
                  "p": plan.initial.theta[:-1].reshape(-1, 2).tolist(),
                  "cost": plan.initial.cost},
        "grid": {"pre_s": plan.grid.pre, "post_s": plan.grid.post,
                 "steps": [plan.grid.n_a, plan.grid.n_m, plan.grid.n_b]},
    }


def InvertExactPlan(exp, invert, progress):
    """The engine's inverse of the move planned on the exact model (warm from the planning's
    start inverse, else from scratch) and the Table 7.1 analog on the exact model."""
    robot, problem, plan = exp.params.Robot(), exp.problem, exp.exact_plan
    opts = exp.inverse_options
    row, res = EvaluateOnExactModel(robot, problem, "exact-model optimum", plan.tf_minus_t0,
                                    plan.p, invert=invert, check=SampledConstraintCheck,
                                    options=opts, initial_guess=plan.start_inverse,
                                    progress=progress)
    if res is None:
        row, res = EvaluateOnExactModel(robot, problem, "exact-model optimum", plan.tf_minus_t0,
                                        plan.p, invert=invert, check=SampledConstraintCheck,
                                        options=opts, progress=progress)
    rows = [row]
    if res is not None:
        exp.inverse, exp.inverse_reference = res, problem.Reference(robot, plan.tf_minus_t0,
                                                                    plan.p)
    else:
        exp.inverse_error = row["error"]
    lin = exp.plan
    rows.append(EvaluateOnExactModel(robot, problem, "linear-model plan", lin.tf_minus_t0, lin.p,
                                     invert=invert, check=SampledConstraintCheck,
                                     options=opts, progress=progress)[0])
    if not rows[-1]["has_inverse"]:
        progress("the linear-model plan's shape: the shortest duration with an inverse")
        res_l, T_l, attempts = InverseWithDurationContinuation(
            robot, problem, lin.p, lin.tf_minus_t0 * 1.5, invert=invert,
            progress=progress, max_duration=3.0 * lin.tf_minus_t0, **opts)
        if res_l is not None:
            r = ExactRow(problem, "linear-model plan, shortest duration with an inverse", T_l,
                         lin.p, res_l, check=SampledConstraintCheck(problem, res_l),
                         runtime_s=sum(a.runtime_s for a in attempts))
            rows.append(r)
    for label, ev in (("thesis p* (7.64)", exp.thesis_eval), ("sinusoid (7.70)",
                                                                exp.sinusoid_eval)):
        rows.append(EvaluateOnExactModel(robot, problem, label, ev.tf_minus_t0, ev.p,
                                         invert=invert, check=SampledConstraintCheck,
                                         options=opts, progress=progress)[0])
    exp.exact_table = rows
