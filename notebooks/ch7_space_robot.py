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

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from drake_stableinv.planning import space_robot_planning as planning
from drake_stableinv.robots.space_robot import SpaceRobotParams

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
# ## The planned tip trajectory (Fig. 7.3 analog)

# %%
ref = result.reference
t = np.linspace(ref.t0 - 2.0, ref.tf + 2.0, 600)
y = ref.value(t)
fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
ax[0].plot(t, y[0], label="y1")
ax[0].plot(t, y[1], label="y2")
ax[0].set_xlabel("t [s]")
ax[0].set_ylabel("tip position [m]")
ax[0].legend()
ax[1].plot(y[0], y[1])
ax[1].set_aspect("equal")
ax[1].set_xlabel("y1 [m]")
ax[1].set_ylabel("y2 [m]")
fig.tight_layout()
plt.close(fig) if SHORT else plt.show()
