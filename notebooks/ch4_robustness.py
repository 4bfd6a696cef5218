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
# # Chapter 4: tracking control systems, error analysis and robustness
#
# Thesis Chapter 4 turns a stable inverse `(x_d, u_d)` into a tracking controller with a
# stabilizing feedback `gamma(x)`, in two equivalent ways (Fig. 4.1): **Approach I** inverts the
# stabilized system `u = gamma(x) + nu` and drives it with `nu_d = u_d - gamma(x_d)` (4.3);
# **Approach II** feeds `u = u_d + gamma(x) - gamma(x_d)` (4.4) to the plant. Sec. 4.2 bounds the
# error of a truncated feedforward (`~ exp(-beta T)`, Theorem 6) and of a perturbed one
# (Theorem 7); Sec. 4.3 adds a robust term `nu_0` for matched uncertainty (Theorems 8 and 9).
#
# This notebook shows all of it on the two-link flexible arm of Chapter 6 (joint PD gains (6.70),
# low enough that the feedforward matters) and on a linear non-minimum-phase plant, and ends with
# a robustness study: the tip errors of stable inversion and of computed torque (6.71) under
# +-10 % uncertainty of the arm's masses, stiffnesses and damping (box plot).
# `STABLEINV_SHORT=1` runs a shortened version (fewer samples, shorter and coarser simulations).

# %%
import os

import matplotlib.pyplot as plt
import numpy as np
import scipy.signal

from drake_stableinv.chapters import ch6 as ch6
from drake_stableinv.control import approaches, robust
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams
from drake_stableinv.simulation import SimulateDiagram
from drake_stableinv.studies import ProgressPrinter, RunStudy, TruncationErrorScan, TwoLinkStudy
from drake_stableinv.trajectories import Cycloidal

SHORT = os.environ.get("STABLEINV_SHORT") == "1"
ARM = TwoLinkParams().ToArmParams()
N_X = 2 * ARM.num_positions
REF = ch6.DefaultReference()  # y1: 0 -> 45 deg, y2: 90 -> 30 deg, cycloidal on [1, 3] s
X_REST = ch6.RestState(ARM, REF.y0)
GAINS = ch6.TwoLinkGains().PdGains(ARM.num_positions)  # gamma(x) = -Kp theta - Kd theta'


def StartContext(plant):
    return ch6.MakeStartContext(plant, REF.y0)


# %% [markdown]
# ## Fig. 4.1: Approach I and Approach II give the same closed loop
# Approach I needs the inverse of the *stabilized* system; with the linear method it is computed
# on the stabilized Drake diagram itself (its linearization is `A - B K`). Both loops start from
# rest at `t = 0` (the feedforward before it truncated, `T = 1 s`).

# %%
plant = FlexibleArm(ARM)
ctx = StartContext(plant)
inv_II = ComputeStableInverse(plant, REF, context=ctx, method="sweep", output_port_index="y",
                              tolerance=1e-6)
inv_I = approaches.ComputeApproachIInverse(plant, GAINS, REF, context=ctx, method="sweep",
                                           output_port="y", tolerance=1e-6)
end = 4.0
logs = {}
for name, td in (
    ("Approach I", approaches.MakeApproachIDiagram(FlexibleArm(ARM), GAINS, inv_I,
                                                   output_port="y", log_period=5e-3)),
    ("Approach II", approaches.MakeApproachIIDiagram(FlexibleArm(ARM), GAINS, inv_II,
                                                    output_port="y", log_period=5e-3)),
):
    logs[name] = SimulateDiagram(td.diagram, td.loggers, start_time=0.0, end_time=end,
                                 initial_state=X_REST, integrator="runge_kutta3", accuracy=1e-6)
diff = np.max(np.abs(logs["Approach I"].data["y"] - logs["Approach II"].data["y"]))
print(f"max |y_I - y_II| = {diff:.2e} rad")
fig, ax = plt.subplots(1, 2, figsize=(11, 3.5))
t = logs["Approach II"].times
for name, log in logs.items():
    ax[0].plot(t, np.degrees(log.data["y"].T), label=[f"{name}: y1", f"{name}: y2"])
ax[0].plot(t, np.degrees(REF.value(t).T), "k:", lw=1)
ax[0].set_ylabel("tip angles [deg]")
ax[0].legend(fontsize=7)
ax[1].plot(t, logs["Approach II"].data["y"].T - REF.value(t).T)
ax[1].set_ylabel("y - y_d [rad]")
for a in ax:
    a.set_xlabel("t [s]")
fig.tight_layout()

# %% [markdown]
# ## Sec. 4.2: the truncation error falls like exp(-beta T)
# A linear plant with unstable zeros at 1.5 and 4 1/s: `beta = 1.5`. The plant starts at rest at
# `t0 - T`, the feedforward truncated before it.

# %%
zeros, poles = (1.5, 4.0, -2.0), (-1.0, -2.5, -1.0 + 2.0j, -1.0 - 2.0j, -3.0)
num, den = np.real(np.poly(zeros)), np.real(np.poly(poles))
A, B, C, _ = scipy.signal.tf2ss(num * den[-1] / num[-1], den)
lti = approaches.MakeLinearPlant(A, B, C)
K_lti = scipy.signal.place_poles(A, B, [-2.0, -3.0, -4.0, -5.0, -6.0]).gain_matrix
lti_ctx = lti.CreateDefaultContext()
lti.GetInputPort("u").FixValue(lti_ctx, [0.0])
lti_ref = Cycloidal(0.0, 2.0, [0.0], [1.0])
lti_inv = ComputeStableInverse(lti, lti_ref, context=lti_ctx, method="linear", tolerance=1e-12)
T = np.linspace(1.0, 8.0, 8)
scan = TruncationErrorScan(lti, K_lti, lti_inv, T, rest_state=np.zeros(5),
                           integrator="runge_kutta5", accuracy=1e-11, log_period=5e-3)
print(f"fitted beta = {scan.fitted_rate:.3f} 1/s, predicted min Re(unstable zeros) = "
      f"{scan.predicted_rate:.3f} 1/s")
fig, ax = plt.subplots(figsize=(5, 3.5))
ax.semilogy(T, scan.max_error[:, 0], "o", label="max |y - y_d|")
ax.semilogy(T, scan.max_error[0, 0] * np.exp(-scan.predicted_rate * (T - T[0])), "--",
            label="exp(-1.5 T)")
ax.set_xlabel("truncation time T [s]")
ax.legend()
fig.tight_layout()

# %% [markdown]
# ## Sec. 4.3: the robust term under a matched input disturbance
# A disturbance `d(t)` within the bound `rho = 0.1 N m` acts on the joint torques of the arm. The
# robust term (4.47) uses `V = x_e^T P x_e` from the Lyapunov equation of the linearized error
# dynamics, weighted on the measured joint angles.

# %%
rho = 0.1
Q = np.diag(np.r_[1.0, 1.0, 1e-3 * np.ones(N_X - 2)])


def Disturbance(t):
    return np.array([0.04 + 0.02 * np.sin(3.0 * t), -0.03 + 0.01 * np.cos(2.0 * t)])


start, end = -1.0, (4.0 if SHORT else 6.0)
errors = {}
for name, eps0 in (("nominal", None), ("robust (4.47)", 1e-3)):
    p = FlexibleArm(ARM)
    term = None if eps0 is None else robust.MakeRobustTerm(p, GAINS, StartContext(p), rho,
                                                          eps0=eps0, Q=Q, t_ref=start)
    td = approaches.MakeApproachIIDiagram(
        p, GAINS, inv_II, robust=term, output_port="y", log_period=0.01,
        uncertainty=robust.MatchedUncertainty.InputDisturbance(N_X, Disturbance))
    log = SimulateDiagram(td.diagram, td.loggers, start_time=start, end_time=end,
                          initial_state=X_REST, integrator="runge_kutta3", accuracy=1e-4,
                          grid_anchor="start")
    errors[name] = (log.times, log.data["y"] - REF.value(log.times))
for name, (_, e) in errors.items():
    print(f"{name:14s} max tip errors {np.abs(e).max(axis=1).round(5)} rad")
fig, ax = plt.subplots(figsize=(7, 3.5))
for name, (t, e) in errors.items():
    ax.plot(t, e.T, label=[f"{name}: y1", f"{name}: y2"])
ax.set_xlabel("t [s]")
ax.set_ylabel("y - y_d [rad]")
ax.legend(fontsize=7)
fig.tight_layout()

# %% [markdown]
# ## Robustness study: stable inversion vs computed torque under +-10 % uncertainty
# Each sample multiplies the arm's masses, inertias, stiffnesses and damping by independent
# factors in `[0.9, 1.1]`; both controllers are designed on the nominal model (the nominal stable
# inverse, the nominal rigid-model feedforward of (6.71)). The same study runs on a process pool or
# a Dask cluster (`backend="process"` / `"dask"`) with identical rows.

# %%
if SHORT:
    case = TwoLinkStudy(start_time=0.5, end_time=3.0, accuracy=1e-3, log_period=0.01)
    samples = 6
else:
    case = TwoLinkStudy()  # the run report's settings: from rest at 0 s to tf + 6 s
    samples = 40
result = RunStudy(case, samples=samples, spread=0.1, seed=0, progress=ProgressPrinter())
print("nominal:", result.nominal)
summary = result.summary
print("median max error, stable inversion:", np.round(summary["max_error"]["median"], 5))
print("median max error, computed torque: ", np.round(summary["baseline_max_error"]["median"], 5))

# %%
try:
    table = result.ToDataFrame()
except ImportError:  # pandas is optional
    table = None
fig, ax = plt.subplots(figsize=(7, 4))
data, labels = [], []
for i in range(2):
    for key, controller in (("max_error", "stable inversion"), ("baseline_max_error",
                                                                "computed torque")):
        if table is not None:
            col = "stable_inversion" if key == "max_error" else "baseline"
            values = table[(table.controller == col) & (table.output == i)]["max_error"]
            values = np.degrees(values.to_numpy())
        else:
            values = np.degrees([r[key][i] for r in result.rows if r["error"] is None])
        data.append(values)
        labels.append(f"y{i + 1}\n{controller}")
ax.boxplot(data)
ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
ax.set_yscale("log")
ax.set_ylabel("max |y - y_d| [deg]")
ax.set_title(f"two-link arm, {samples} samples, +-10 % parameter uncertainty")
fig.tight_layout()
