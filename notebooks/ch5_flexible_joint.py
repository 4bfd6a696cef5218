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
# # Chapter 5: output tracking of a flexible-joint robot on a wobbly platform
#
# The link angle relative to the platform, `y = theta_l - theta_p`, of a motor-driven link with a
# flexible joint, mounted on a platform that is itself held by springs, is a non-minimum-phase
# output: its zero dynamics (Table 5.2) has an unstable pair `6.12 +- 29.84j`. This notebook
# reproduces Table 5.2, the stable inverse of the reference (5.34) and Figures 5.2 and 5.3 with the
# library, and shows the divergence of the classical causal inverse.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import drake_stableinv as dsi
from drake_stableinv.chapters import ch5 as ch5
from drake_stableinv.robots.flexible_joint import FlexibleJointParams, FlexibleJointPlant

SHORT = os.environ.get("STABLEINV_SHORT") == "1"

# %% [markdown]
# ## Table 5.2: zero dynamics at rest

# %%
plant = FlexibleJointPlant(FlexibleJointParams())
zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext(), output_port_index="y")
print("relative degree", zd.relative_degree)
thesis = [-1.40 + 22.76j, -1.41 + 22.82j, 6.12 + 29.84j, -9.91 + 27.47j]
ours = [v for v in zd.eigenvalues if v.imag > 0]
for t, o in zip(sorted(thesis, key=lambda v: v.real), sorted(ours, key=lambda v: v.real), strict=True):
    print(f"thesis {t.real:+.2f} {t.imag:+.2f}j   ours {o.real:+.3f} {o.imag:+.3f}j")
print("preview time (pre, post) for 1e-8:", zd.preview_time(1e-8))

# %% [markdown]
# ## Stable inverse, tracking and the Fig. 5.3 comparator
# `ch5.Run` computes the nonlinear stable inverse (the Appendix-A sweep), simulates the PD
# loop (5.40)-(5.41) from rest at t = 0.5 s, the same loop from `x_d(0.5)`, the
# input/output-linearization comparator and the causal inverse.

# %%
exp = ch5.Run(ch5.Options(comparator=True, causal=True, from_desired_state=not SHORT))
m = exp.inverse.Metrics()
print(f"method {exp.inverse.method}, {exp.inverse.iterations} iterations, "
      f"{exp.inverse.runtime_s:.2f} s")
print(f"peak |u_d| = {m.u_d_peak[0]:.4f} N m (thesis 7.440), L2 = {m.u_d_l2:.4f} (5.002)")
print(f"pre-actuation {m.preactuation_s[0]:.3f} s (0.713), post-actuation {m.postactuation_s[0]:.3f} s (0.435)")
report = ch5.Report(exp)
print("tracking from rest:", report["tracking"]["max_error"], "rad (DESIGN.md: 1.805e-3)")
print("comparator:", report["baseline"]["max_error"], "rad")

# %% [markdown]
# ## Figures 5.2 and 5.3

# %%
ch5.Plot(exp)

# %% [markdown]
# ## The causal inverse diverges at the rate of the unstable zeros
# Integrating the reference dynamics forward from rest (classical inversion) tracks `y_d` exactly,
# but the internal state grows like `exp(6.12 t)`: the platform angle passes 1 rad shortly after
# the move.

# %%
c = exp.causal
print("causal inverse diverged at t =", c.diverged_at, "s")
fig, ax = plt.subplots(figsize=(7, 3))
ax.semilogy(c.times, np.abs(c.u) + 1e-12, label="|u| causal inverse")
tt = np.linspace(*exp.inverse.window, 4000)
ax.semilogy(tt, np.abs(exp.inverse.u_d.vector_values(tt)[0]) + 1e-12, label="|u_d| stable inverse")
ax.set_xlim(0.0, 3.0)
ax.set_ylim(1e-4, 1e4)
ax.set_xlabel("t [s]")
ax.legend()
plt.show()
