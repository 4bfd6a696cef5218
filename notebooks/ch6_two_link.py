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
# # Chapter 6: tip-trajectory tracking of a two-link flexible manipulator
#
# Two flexible links in a horizontal plane, driven by torques at their hubs. With the joint angles
# as output the system is minimum phase; with the *tip angles* `y = theta + D_2 q` (6.30)-(6.33)
# it is not: the zero dynamics has unstable eigenvalues, and the classical (causal) inverse of a
# tip move blows up. This notebook reproduces the chapter with the library:
#
# 1. the assumed-modes model (Sec. 6.2) and its admissible functions (6.8);
# 2. the zero dynamics at `y = [0, 90 deg]` (Sec. 6.4.2: 5 stable / 3 unstable, hyperbolic only
#    with structural damping) and the thesis's Tables 6.2 / 6.3 beside ours;
# 3. the stable inverse of the thesis's move (Appendix-A sweep on the reference dynamics
#    (6.38)-(6.41)) and Fig. 6.4;
# 4. Approach II tracking with the joint PD law (6.69) (Fig. 6.6) against computed torque (6.71)
#    on the rigid model (Fig. 6.7).
#
# `STABLEINV_SHORT=1` (the test suite) skips the open-loop replay and the tuned computed-torque
# run.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import drake_stableinv as dsi
from drake_stableinv.chapters import ch6 as ch6
from drake_stableinv.robots.assumed_modes import LinkModes
from drake_stableinv.robots.flexible_arm import (
    FlexibleArm,
    LinearizedZeroDynamicsMatrices,
    LinkPolylines,
    MassMatrix,
    TwoLinkParams,
)

SHORT = os.environ.get("STABLEINV_SHORT") == "1"


def show(fig):
    """Display a figure (inline in Jupyter and in the rendered notebook; nothing under Agg)."""
    plt.show()
    plt.close(fig)


# %% [markdown]
# ## The model and its assumed modes
#
# Table 6.1 (the thesis prints `rho` in kg/m^2, `EI` in N/m^2 and `i_b` in kg m; the units that
# make the equations consistent are kg/m, N m^2 and kg m^2), structural damping `alpha_d = 0.01`
# (`C = alpha_d K`, (6.25)-(6.27)), two admissible functions per link, `phi_j(z) = (z/l)^(j+1)`
# (6.8). Generalized coordinates `q = [theta_1, theta_2, q_11, q_12, q_21, q_22]` (6.19), state
# `x = [q, v]`; `theta_2` is measured from the tangent at the tip of link 1.

# %%
params = TwoLinkParams()
arm = params.ToArmParams()  # num_modes=2, polynomial modes, the thesis's kinematics, y = theta + D2 q
print(params)
print("positions n =", arm.num_positions, " state size =", 2 * arm.num_positions)
plant = FlexibleArm(arm)
print("ports: input", plant.get_input_port(0).get_name(), plant.get_input_port(0).size(),
      "| outputs", [(plant.get_output_port(i).get_name(), plant.get_output_port(i).size())
                    for i in range(plant.num_output_ports())])

z = np.linspace(0.0, 1.0, 101)
fig, ax = plt.subplots(1, 2, figsize=(9, 3))
for i in range(2):
    modes = LinkModes(kind="polynomial", num_modes=2, l=arm.l[i], rho=arm.rho[i], EI=arm.EI[i])
    for j, phi in enumerate(modes.phi(z * arm.l[i])):
        ax[i].plot(z * arm.l[i], phi, label=f"phi_{i + 1}{j + 1} = (z/l)^{j + 2}")
    ax[i].set_xlabel(f"z_{i + 1} [m]")
    ax[i].set_ylabel("phi [-]")
    ax[i].set_title(f"link {i + 1}: admissible functions (6.8)")
    ax[i].legend()
    print(f"link {i + 1}: modal stiffness K_q (6.15)-(6.16) [N/m]:\n",
          np.round(modes.stiffness_matrix, 4))
fig.tight_layout()
show(fig)

y_eq = np.array(ch6.THESIS_EQUILIBRIUM)
q_eq = ch6.RestState(arm, y_eq)[:arm.num_positions]
np.set_printoptions(precision=4, suppress=True, linewidth=110)
print("M(q) at theta = [0, 90 deg], q_flex = 0 (6.21):\n", MassMatrix(arm, q_eq))

# %% [markdown]
# ## Zero dynamics at `y = [0, 90 deg]` (Sec. 6.4.2)
#
# `AnalyzeZeroDynamics` linearizes the plant (through Drake's AutoDiff) and computes the vector
# relative degree and the invariant zeros. The same eigenvalues follow from the thesis's form
# (6.54) `A1 q'' + A2 q' + A3 q = 0` with `A1 = M_22 - M_21 D_2`, `A2 = alpha_d A3`,
# `A3 = K_q`: we check that the two agree.

# %%
context = ch6.MakeStartContext(plant, y_eq)
zd = dsi.AnalyzeZeroDynamics(plant, context, output_port_index="y")
print("relative degree", zd.relative_degree, "| stable / unstable:", zd.num_stable, "/",
      zd.num_unstable, "| hyperbolic:", zd.is_hyperbolic)
for v in zd.eigenvalues:
    print(f"  {v.real:+10.4f} {v.imag:+10.4f}j  1/s")

A1, A2, A3 = LinearizedZeroDynamicsMatrices(arm, y_eq)
m = A1.shape[0]
A_zd = np.block([[np.zeros((m, m)), np.eye(m)],
                 [-np.linalg.solve(A1, A3), -np.linalg.solve(A1, A2)]])
ev_654 = np.sort_complex(np.linalg.eigvals(A_zd))
assert np.allclose(ev_654, np.sort_complex(zd.eigenvalues), rtol=1e-8, atol=1e-8)
print("(6.54) gives the same eigenvalues; det A1 =", f"{np.linalg.det(A1):.4g}",
      "< 0 and det A3 =", f"{np.linalg.det(A3):.4g}", "> 0: an odd number of real positive "
      "eigenvalues (the thesis's argument (6.57)-(6.58))")
assert np.linalg.det(A1) < 0 < np.linalg.det(A3)
assert np.prod(zd.eigenvalues).real < 0  # the product of the 8 eigenvalues is det(A1^-1 A3)
assert (zd.num_stable, zd.num_unstable) == (5, 3) and zd.is_hyperbolic

T_pre, T_post = zd.preview_time(1e-8)
print(f"preview for a decay to 1e-8: pre-actuation {T_pre:.2f} s, post-actuation {T_post:.2f} s "
      f"(slowest unstable rate {zd.slowest_unstable_rate:.3f} 1/s)")

# Without structural damping the zero dynamics is not hyperbolic (an undamped pair on the
# imaginary axis): the thesis notes (6.59)-(6.63) cannot decide this case; the inverse refuses it.
plant0 = FlexibleArm(TwoLinkParams(alpha_d=0.0).ToArmParams())
zd0 = dsi.AnalyzeZeroDynamics(plant0, ch6.MakeStartContext(plant0, y_eq), output_port_index="y")
print("alpha_d = 0: hyperbolic", zd0.is_hyperbolic, "| on the imaginary axis:",
      np.round(zd0.imaginary_axis_eigenvalues, 4))
assert not zd0.is_hyperbolic

fig, ax = plt.subplots(figsize=(5, 3.5))
ax.plot(zd.eigenvalues.real, zd.eigenvalues.imag, "o", label="alpha_d = 0.01")
ax.plot(zd0.eigenvalues.real, zd0.eigenvalues.imag, "x", label="alpha_d = 0")
ax.axvline(0.0, color="k", lw=0.5)
ax.set_xlabel("Re [1/s]")
ax.set_ylabel("Im [1/s]")
ax.set_title("zero dynamics at y = [0, 90 deg]")
ax.legend()
show(fig)

# %% [markdown]
# ## Tables 6.2 and 6.3, beside ours
#
# Eigenvalues of the forward dynamics (6.29) linearized at `theta = [0, 90 deg]`, `q = 0`, open
# loop (Table 6.2) and with the joint PD law (6.69), `Kp = Kd = diag(0.5, 0.375)` (Table 6.3).
# They do **not** reproduce from Table 6.1 (DESIGN.md section 4): with `C = alpha_d K` every
# damped pair satisfies `Re = -alpha_d |lambda|^2 / 2`; ours do, two of the thesis's printed pairs
# do not, and the printed values imply a stiffer arm than Table 6.1.

# %%
gains = ch6.TwoLinkGains()
tables = ch6.ThesisTables(arm, gains)


def pairs(values):
    return [complex(re, im) for re, im in values]


for key, title in (("table_6_2", "Table 6.2 (open loop)"), ("table_6_3", "Table 6.3 (PD 6.69)")):
    thesis = sorted(pairs(tables[key]["thesis"]), key=lambda v: (v.real, v.imag))
    ours = pairs(tables[key]["ours"])
    print(f"{title}: thesis | ours [1/s]")
    for a, b in zip(thesis, ours, strict=True):
        print(f"  {a.real:+9.4f} {a.imag:+9.4f}j  |  {b.real:+9.4f} {b.imag:+9.4f}j")
print("undamped frequencies of Table 6.1 [rad/s]:",
      np.round(tables["table_6_2"]["undamped_frequencies"], 2))
ours_ol = np.array(pairs(tables["table_6_2"]["ours"]))
osc = ours_ol[np.abs(ours_ol) > 1e-8]
assert np.allclose(osc.real, -0.01 * np.abs(osc) ** 2 / 2, rtol=1e-9)
print(tables["note"])

# %% [markdown]
# ## The stable inverse of the thesis's move and Fig. 6.4
#
# The reference (Fig. 6.3, "a similar profile for link one"): cycloidal tip moves
# `y1: 0 -> 45 deg`, `y2: 90 -> 30 deg` on `[1, 3] s`. `ch6.Run` analyses both end
# equilibria, computes the stable inverse `(x_d, u_d)` of the nonlinear reference dynamics
# (6.38)-(6.41) by the Appendix-A sweep, simulates the Approach II loop (Fig. 6.5) from rest at
# `t = 0` and the computed-torque loop (6.71).

# %%
exp = ch6.Run(ch6.Options(replay=not SHORT, baseline_tuned=not SHORT), progress=print)
inv = exp.inverse
report = ch6.Report(exp)
metrics = inv.Metrics(num_samples=200001)
print(f"method {inv.method}, {inv.iterations} iterations, history {np.array(inv.history)}")
print(f"window [{inv.window[0]:.3f}, {inv.window[1]:.3f}] s, {inv.runtime_s:.2f} s wall")
print(f"peak |u_d| = {np.round(metrics.u_d_peak, 5)} N m, L2 = {metrics.u_d_l2:.4f} N m s^0.5")
print(f"pre-actuation {np.round(metrics.preactuation_s, 3)} s, post-actuation "
      f"{np.round(metrics.postactuation_s, 3)} s")
print("iterations to the thesis's 5e-4:", report["inverse"]["iterations_to_thesis_tolerance"])
if exp.replay_error is not None:
    print("open-loop replay of u_d from x_d(t_a): max tip error", exp.replay_error, "rad")
assert np.all(np.array(metrics.preactuation_s) > 0.5)  # non-minimum phase: acts before t0

ref = exp.reference
t_u = np.linspace(inv.window[0], inv.window[1], 4000)
u_d = inv.u_d.vector_values(t_u)
x_d = inv.x_d.vector_values(t_u)
fig, ax = plt.subplots(2, 2, figsize=(10, 5.5), sharex=True)
for i in range(2):
    ax[0, i].plot(t_u, u_d[i])
    ax[0, i].set_ylabel(f"u_d{i + 1} [N m]")
    ax[0, i].set_title(f"Fig. 6.4: nominal joint torque {i + 1}")
    ax[1, i].plot(t_u, np.degrees(x_d[i]), label="theta_d (6.37)")
    ax[1, i].plot(t_u, np.degrees(ref.value(t_u)[i]), "k--", lw=1, label="y_d")
    ax[1, i].set_ylabel(f"angle {i + 1} [deg]")
    ax[1, i].set_xlabel("t [s]")
    ax[1, i].legend(fontsize=8)
    for a in ax[:, i]:
        a.axvspan(ref.t0, ref.tf, color="0.9")
fig.tight_layout()
show(fig)

# %% [markdown]
# The links are pre-shaped before the tips start to move: the desired deflections `q_d` (here the
# tip deflections `w_i(l_i) = phi_i(l_i)^T q_i`) and the deformed arm drawn from `x_d` at a few
# times (deflections magnified).

# %%
n = arm.num_positions
w_tip = np.vstack([x_d[2] + x_d[3], x_d[4] + x_d[5]])  # phi_ij(l) = 1 for (6.8)
fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
for i in range(2):
    ax[0].plot(t_u, 1e3 * w_tip[i], label=f"w_{i + 1}(l_{i + 1})")
ax[0].axvspan(ref.t0, ref.tf, color="0.9")
ax[0].set_xlabel("t [s]")
ax[0].set_ylabel("desired tip deflection [mm]")
ax[0].legend()
magnify = 2.0
for k, t in enumerate((0.8, 1.5, 2.0, 2.5, 3.2)):
    x = inv.x_d.value(t).ravel()
    q = x[:n].copy()
    q[2:] *= magnify
    for j, line in enumerate(LinkPolylines(arm, q, 21)):
        ax[1].plot(line[:, 0], line[:, 1], color=f"C{k}", lw=2 if j == 0 else 1.2,
                   label=f"t = {t} s" if j == 0 else None)
ax[1].set_aspect("equal")
ax[1].set_xlabel("x [m]")
ax[1].set_ylabel("y [m]")
ax[1].set_title(f"x_d, deflections x{magnify:g}")
ax[1].legend(fontsize=8)
fig.tight_layout()
show(fig)

# %% [markdown]
# ## Fig. 6.6 and Fig. 6.7: stable inversion + PD against computed torque
#
# Approach II, `u = u_d - Kp (theta - theta_d) - Kd (theta' - theta_d')` (6.69), from rest at
# `t = 0` (the feedforward before `t = 0` is truncated: the only source of error, Sec. 4.2.2),
# against computed torque (6.71) on the rigid model with `theta_d = y_d`, with the same gains
# (and, in the full run, with gains tuned for the smallest tip error).

# %%
t = exp.log.times
y_si = exp.log.data["y"]
y_ct = exp.ct_log.data["y"]
fig, ax = plt.subplots(3, 2, figsize=(10, 8), sharex=True)
for i in range(2):
    yd = np.degrees(ref.value(t)[i])
    ax[0, i].plot(t, yd, "k--", lw=1, label="y_d")
    ax[0, i].plot(t, np.degrees(y_si[i]), label="stable inversion + PD (6.69)")
    ax[0, i].set_title(f"Fig. 6.6: tip {i + 1}")
    ax[1, i].plot(t, yd, "k--", lw=1, label="y_d")
    ax[1, i].plot(exp.ct_log.times, np.degrees(y_ct[i]), "C1", label="computed torque (6.71)")
    if exp.ct_tuned_log is not None:
        ax[1, i].plot(exp.ct_tuned_log.times, np.degrees(exp.ct_tuned_log.data["y"][i]), "C2-.",
                      label="computed torque, tuned gains")
    ax[1, i].set_title(f"Fig. 6.7: tip {i + 1}")
    for a in ax[:2, i]:
        a.set_ylabel(f"y{i + 1} [deg]")
        a.legend(fontsize=8)
    ax[2, i].semilogy(t, np.abs(y_si[i] - ref.value(t)[i]) + 1e-12, label="stable inversion")
    ax[2, i].semilogy(exp.ct_log.times, np.abs(y_ct[i] - ref.value(exp.ct_log.times)[i]) + 1e-12,
                      "C1", label="computed torque")
    ax[2, i].set_ylim(1e-7, 1.0)
    ax[2, i].set_ylabel(f"|y{i + 1} - y_d{i + 1}| [rad]")
    ax[2, i].set_xlabel("t [s]")
    ax[2, i].legend(fontsize=8)
fig.tight_layout()
show(fig)

trk, base = report["tracking"], report["baseline"]
print(f"{'':38s} {'tip 1':>10s} {'tip 2':>10s}")
print(f"{'stable inversion + PD, max error [rad]':38s} {trk['max_error'][0]:10.3g} "
      f"{trk['max_error'][1]:10.3g}")
print(f"{'computed torque, same gains [rad]':38s} {base['max_error'][0]:10.3g} "
      f"{base['max_error'][1]:10.3g}")
if "tuned" in base:
    print(f"{'computed torque, tuned gains [rad]':38s} {base['tuned']['max_error'][0]:10.3g} "
          f"{base['tuned']['max_error'][1]:10.3g}")
print("computed torque / stable inversion (same gains):",
      np.round(base["improvement"]["same_gains"], 1))
assert min(base["improvement"]["same_gains"]) > 10

# %% [markdown]
# The figure of `diagrams/two_link_tip_tracking.py --plot` (and `drake-stableinv run two-link
# --plot`) is the same library function:

# %%
ch6.Plot(exp)

# %% [markdown]
# ## Meshcat animation (not in the short mode)
#
# The tracking run with the deformed links and the desired tip path; the same as
# `drake-stableinv run two-link --meshcat` (`--meshcat-html PATH` writes a static recording).

# %%
if not SHORT:
    from pydrake.geometry import StartMeshcat

    meshcat = StartMeshcat()
    ch6.Animate(exp, meshcat)
    print("open", meshcat.web_url(), "and press play")
