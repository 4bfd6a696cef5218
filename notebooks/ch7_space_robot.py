# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Chapter 7: optimal motion planning of a flexible space robot
#
# A two-link flexible arm on a free-floating spacecraft. The tip output relative to the spacecraft
# is non-minimum phase; the planning problem (Definition 10) trades maneuver time, control effort
# and vibration, with the inner exact-tracking problem solved by the stable inverse of the
# linearized, momentum-reduced model (Sec. 7.4). This notebook solves it with Drake's
# `MathematicalProgram` (SNOPT, and IPOPT for comparison) and puts a Table 7.1 analog beside the
# thesis's. The choices the thesis leaves open (mode normalization, hub offset, linearization
# point) are parameters of `SpaceRobotParams` / the experiment; see `DESIGN.md`.
#
# The second half computes the nonlinear stable inverse of the planned move on the exact
# zero-momentum model, explains why the planned 9.9 s move has none, finds the shortest move with
# the planned shape that has one, and tracks it on the free-floating plant (Figures 7.4-7.5). The
# short mode of the tests (`STABLEINV_SHORT=1`) stops before the nonlinear inverse.

# %%
# %matplotlib inline
import os

import numpy as np
from IPython.display import display

from drake_stableinv import planning
from drake_stableinv.chapters import ch7
from drake_stableinv.robots.space_robot import SpaceRobotParams, TipJacobian

SHORT = os.environ.get("STABLEINV_SHORT") == "1"
params = SpaceRobotParams()
print(params)

# %% [markdown]
# ## The optimum, and the thesis's p* and sinusoid evaluated on our model

# %%
problem = planning.PlanningProblem()
result = planning.PlanTrajectory(params, problem, solver="snopt")
ev = result.evaluation
print(f"SNOPT: success {result.success}, T = {ev.tf_minus_t0:.4f} s, J = {ev.cost:.6f}, "
      f"{result.runtime_s:.2f} s wall")
thesis = planning.EvaluateTrajectory(params, problem, planning.THESIS_TF_STAR_MINUS_T0,
                                     planning.NormalizedCoefficients(planning.THESIS_P_STAR))
sinus = planning.EvaluateTrajectory(params, problem, planning.THESIS_TF_STAR_MINUS_T0,
                                    planning.SinusoidCoefficients(len(planning.THESIS_P_STAR)))
if not SHORT and planning.SolverAvailable("ipopt"):
    r2 = planning.PlanTrajectory(params, problem, solver="ipopt")
    print(f"IPOPT: J = {r2.cost:.6f}, relative difference {abs(r2.cost - ev.cost) / ev.cost:.1e}")

# %% [markdown]
# ## Table 7.1 analog (ours on our model, beside the thesis's printed values)
# The thesis's norms are unsquared L2 norms (`0.5*10.60 + 0.05*14.40 + 0.45*0.57 = 6.28`). Our
# values differ because of the open modelling choices; a trajectory that violates a constraint is
# reported as infeasible, not ranked.

# %%
rows = [
    ("ours: optimum", ev),
    ("ours: thesis p* at 10.60 s", thesis),
    ("ours: sinusoid at 10.60 s", sinus),
]
print(f"{'':32s} {'T [s]':>7s} {'||u||':>7s} {'||q||':>7s} {'J':>8s}  feasible")
for name, e in rows:
    print(f"{name:32s} {e.tf_minus_t0:7.3f} {e.u_l2:7.2f} {e.q_l2:7.3f} {e.cost:8.4f}  {e.feasible}"
          + ("" if e.feasible else f"  ({'; '.join(e.violations)})"))
for name, t in planning.THESIS_TABLE_7_1.items():
    print(f"{'thesis: ' + name:32s} {t['time']:7.2f} {t['u_l2']:7.2f} {t['q_l2']:7.2f} {t['cost']:8.2f}")

# %% [markdown]
# ## Planned motion and tip trajectory (Fig. 7.2 and 7.3 analogs)
# The rigid arm at five instants along the planned tip path (spacecraft held fixed), and the tip
# trajectory (7.35).

# %%
display(ch7.PlotPlan(params, result.reference))

# %% [markdown]
# ## Why the planned move is hard: the start is 5 deg from the elbow singularity
# The planning linearizes at theta = (25, 45) deg. At the start (0, 5) deg the arm is almost
# straight: the smallest singular value of dy/dtheta is 9 times smaller, and the linear stable
# inverse of the *same* planned trajectory linearized there needs an order of magnitude more
# torque and deflection than the constraints allow.

# %%
for name, th in (("start (0, 5) deg", problem.theta_initial),
                 ("planning point (25, 45) deg", problem.theta_lin),
                 ("end (50, 80) deg", problem.theta_final)):
    J = TipJacobian(params, np.concatenate([th, np.zeros(4)]))
    at = planning.PlanningProblem(theta_lin=th)
    e = planning.EvaluateTrajectory(params, at, ev.tf_minus_t0, ev.p)
    print(f"{name:28s} sigma_min(dy/dtheta) = {np.linalg.svd(J[:, :2], compute_uv=False)[-1]:.3f} m/rad, "
          f"linear inverse: max|u| = {np.round(e.max_abs_u, 2)} N m, max|q| = {e.max_abs_q.max():.3f}")

# %% [markdown]
# ## Nonlinear inverse, shortest feasible move, tracking (Figs. 7.4-7.5)
# `ch7.Run` tries the planned move on the exact reduced model (output (7.16)-(7.17)); where the
# decoupling matrix becomes singular it reports the time and configuration, then continues in the
# duration (same shape p) to the shortest move with an inverse, verifies it on the reduced model
# and the full plant, and simulates the free-floating robot with joint PD (Kp = Kd = 50) from rest.
#
# What a full run finds: along the planned 9.93 s move the decoupling matrix of the exact reduced
# model becomes singular (the sweep raises `RelativeDegreeError` with the time and configuration in
# its message). The linear inverse at the *start* configuration of that move needs |u_d| = 45 N m
# and |q11| = 0.78 (the planning model: 5 N m, 0.125). With the true tip point of the
# assumed-modes field as the output (`output="exact"`: |l + i w| lengthens the chord by w^2 / 2l)
# the quadratic coupling of the deflection into the weak radial direction makes the reference
# dynamics depend strongly on the tip velocity and acceleration (the unstable zero-dynamics
# eigenvalue moves from 0.684 to 0.977 1/s for a radial tip speed of 3 cm/s; with (7.16)-(7.17),
# which keeps the chord length, to 0.690), a stable pair crosses into the right half plane along
# the move, the Newton iteration stalls (`ConvergenceError` with a regular decoupling matrix) and
# converged inverses carry torque spikes (47 N m at 20 s against 9.3 N m with (7.16)-(7.17); kN m
# at 12.4 s). The chord of an inextensible beam shortens by ~0.19 w^2 / l, so (7.16)-(7.17) is
# also the closer model to second order.

# %%
if SHORT:
    print("short mode: nonlinear inverse and tracking skipped (run without STABLEINV_SHORT)")
else:
    exp = ch7.Run(ch7.Options(planning_model="linear"), progress=print)
    report = ch7.Report(exp)
    inv = report["inverse"]
    print("planned move:", inv.get("error_kind"), inv.get("relative_degree_lost"))
    print("shortest feasible tf - t0:", inv["min_feasible_tf_minus_t0"], "bracket",
          inv["min_feasible_bracket"])
    print("peak |u_d| [N m]:", inv["u_d_peak"], "verification:", inv["verification"])
    tr = report["tracking"]
    print("tip error [m]:", tr["max_error"], "PD alone:", report["baseline"]["max_error"])
    print("spacecraft final:", tr["spacecraft_final"], "planned:", tr["spacecraft_planned"],
          "momentum drift:", tr["momentum_drift"])
    display(ch7.Plot(exp))

# %% [markdown]
# ## Planning on the exact model, side by side with the linear plan
# `--planning-model exact` (`ch7.Options(planning_model="exact")`) puts the nonlinear stable
# inverse of the exact zero-momentum model inside the program
# (`planning.PlanExactTrajectory`): the same decision variables (p, T), cost (7.32) and bounds
# (7.33)-(7.34), now on the exact inverse at the collocation nodes, plus a decoupling margin
# (sigma_min of the decoupling matrix at least 0.1 of its start value: the relative degree is kept
# along the move). Gradients come from the implicit-function theorem on the converged collocation
# system; a point without an inverse is answered with the margin violated, so the solver steps
# back. The run then evaluates the Table 7.1 moves on the exact model with the engine's inverse and
# tracks the planned move on the free-floating plant. What the exact model changes: the moves the
# linear model calls optimal (9.93 s, and the thesis's 10.6 s, p* and the sinusoid) have no
# inverse on it, and the linear plan's shape needs 16.97 s and 50-60 N m there. The exact optimum
# is a 12.8 s move (J = 7.08 against the linear model's 5.63) with |u1| at its bound and the
# decoupling margin active: the shortest moves the robot can follow are limited by how close the
# arm comes to losing its relative degree, which the linearized model cannot see.
# The short mode skips this section (it takes minutes).

# %%
if SHORT:
    print("short mode: planning on the exact model skipped (run without STABLEINV_SHORT)")
else:
    exp_x = ch7.Run(ch7.Options(planning_model="exact"), progress=print)
    rep_x = ch7.Report(exp_x)
    pl = rep_x["planning"]
    print(f"exact-model plan: T = {pl['tf_minus_t0']:.4f} s, J = {pl['cost']:.5f}, "
          f"{pl['runtime_s']:.1f} s wall, {pl['num_evaluations']} inverses")
    print(f"{'move':52s} {'T':>7s} {'||u||':>8s} {'||q||':>7s} {'J':>8s} feasible (exact)")
    for row in pl["table_7_1_analog"]:
        vals = [row["u_l2"], row["q_l2"], row["cost"]]
        txt = " ".join("    none" if v is None else f"{v:8.3f}" for v in vals)
        print(f"{row['move']:52s} {row['tf_minus_t0']:7.3f} {txt} {row['feasible_on_exact_model']}")
    print("constraints on the exact inverse:", rep_x["inverse"]["planning_constraints"])
    tr = rep_x["tracking"]
    print("tip error [m]:", tr["max_error"], "spacecraft final:", tr["spacecraft_final"],
          "planned:", tr["spacecraft_planned"], "momentum drift:", tr["momentum_drift"])

    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for e, name in ((exp, "linear plan, shortest invertible move"), (exp_x, "exact-model plan")):
        ref, res = e.inverse_reference, e.inverse
        tt = np.linspace(*res.window, 1500)
        y = ref.value(tt)
        axes[0].plot(y[0], y[1], label=f"{name} ({ref.tf - ref.t0:.2f} s)")
        ud = np.column_stack([res.u_d.value(t).ravel() for t in tt])
        xd = np.column_stack([res.x_d.value(t).ravel() for t in tt])
        axes[1].plot(tt - ref.t0, ud[0], label=f"u1, {name}")
        axes[1].plot(tt - ref.t0, ud[1], "--", label=f"u2, {name}")
        axes[2].plot(tt - ref.t0, np.abs(xd[2:6]).max(axis=0), label=name)
    axes[0].set(xlabel="y1 [m]", ylabel="y2 [m]", title="tip paths (body frame)")
    axes[1].axhline(5.0, color="k", lw=0.5)
    axes[1].axhline(-5.0, color="k", lw=0.5)
    axes[1].set(xlabel="t - t0 [s]", ylabel="u_d [N m]", title="torques of the exact inverses")
    axes[2].axhline(0.125, color="k", lw=0.5)
    axes[2].set(xlabel="t - t0 [s]", ylabel="max_j |q_j| [m]", title="deflections")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    plt.show()
