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
# # Discrete-time stable inversion vs ZPETC
#
# A digital controller applies its feedforward through a zero-order hold (ZOH) of period `T`.
# `ComputeStableInverse(plant, y_d, sample_period=T)` computes the held input `u[k]` for which the
# sampled plant tracks `y_d(k T)` **exactly at every sample**: the zeros of the exact ZOH
# discretization are split at the unit circle, the part inside runs forward from the start, the
# part outside backward from the end. Tomizuka's ZPETC (1987), the usual digital-control answer,
# cancels the zeros inside the unit circle and replaces those outside by a zero-phase mirror: it
# tracks with zero phase error but a gain error.
#
# We compare both on two sampled plants, at the samples and between them (the continuous plant
# under the held input, computed exactly), and check both in Drake simulations.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np
import scipy.signal
from pydrake.systems.analysis import DiscreteTimeApproximation
from pydrake.systems.primitives import LinearSystem

import drake_stableinv as dsi
from drake_stableinv.baselines.zpetc import ZpetcInverse
from drake_stableinv.inversion import SimulateHeldInput
from drake_stableinv.simulation import MakeFeedforwardDiagram, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal

SHORT = os.environ.get("STABLEINV_SHORT") == "1"  # the test suite runs a shorter version


def Tf(num, den):
    """A continuous LinearSystem of the transfer function num / den."""
    return LinearSystem(*scipy.signal.tf2ss(num, den))


# %% [markdown]
# ## 1. Sampling zeros
# `G(s) = 6 / ((s + 1)(s + 2)(s + 3))` is minimum phase. Behind a ZOH its relative degree is 1 and
# it has two *sampling zeros* that tend to the roots of `z^2 + 4 z + 1`, `-2 -+ sqrt(3)`, as `T -> 0`
# (Astrom, Hagander and Sternby 1984): `-3.73` lies outside the unit circle, so the sampled plant
# is non-minimum phase. `AnalyzeZeroDynamics(plant, sample_period=T)` finds them.

# %%
rd3 = Tf([6.0], [1.0, 6.0, 11.0, 6.0])
for T in (0.2, 0.1, 0.05, 0.01):
    zd = dsi.AnalyzeZeroDynamics(rd3, sample_period=T)
    print(f"T = {T:5.2f} s: relative degree {zd.relative_degree}, zeros {np.round(zd.eigenvalues.real, 4)}, "
          f"unstable {zd.num_unstable}")
print("limit -2 -+ sqrt(3):", np.round([-2 - np.sqrt(3), -2 + np.sqrt(3)], 4))

# %% [markdown]
# ## 2. Errors at and between the samples
# `Compare` inverts a plant both ways on the same window and drives the continuous plant with
# each held input from the inverse's start state (ZPETC: from rest). `HeldInputResponse` /
# `SimulateHeldInput` give the continuous output between the samples exactly (matrix
# exponentials of each sub-step).


# %%
def Compare(plant, ref, T, points=16):
    ours = dsi.ComputeStableInverse(plant, ref, sample_period=T, intersample_points=points)
    z = ZpetcInverse(plant, ref, ours.window, sample_period=T)
    lin = ours.zero_dynamics.linearization.continuous
    t_o, y_o = ours.HeldInputResponse(points)
    t_z, x_z, y_z = SimulateHeldInput(lin.A, lin.B, lin.C, lin.D, T, np.zeros(lin.A.shape[0]),
                                      z.u_samples - lin.u0[0], t_start=z.times[0],
                                      points_per_sample=points)
    y_z = y_z + lin.y0[:, None]
    on = np.zeros(t_o.size, bool)
    on[::points] = True
    e_o = np.abs(y_o - ref.value(t_o))[0]
    e_z = np.abs(y_z - ref.value(t_z))[0]
    row = {
        "ours at samples": e_o[on].max(), "ours between": e_o[~on].max(),
        "ZPETC at samples": e_z[on].max(), "ZPETC between": e_z[~on].max(),
        "ours peak |u|": np.abs(ours.u_samples).max(), "ZPETC peak |u|": np.abs(z.u_samples).max(),
        "pre-actuation ours [s]": ref.t0 - ours.window[0],
        "preview ZPETC [s]": z.filter.preview * T,
    }
    return ours, z, (t_o, y_o, t_z, y_z), row


def Show(row):
    for key, value in row.items():
        print(f"  {key:24s} {value:.3g}")


# %% [markdown]
# ### Case A: a sampled non-minimum-phase plant
# `G(s) = 6 (1 - s) / ((s + 2)(s + 3))`, zero `s = +1`, sampled at `T = 0.05` s (discrete zero
# near `exp(T) = 1.05`), a cycloidal move of 1 in 1 s.

# %%
nmp = Tf([-6.0, 6.0], [1.0, 5.0, 6.0])
ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
T = 0.05
ours_a, zpetc_a, curves_a, row_a = Compare(nmp, ref, T)
print("zeros of the sampled plant:", dsi.AnalyzeZeroDynamics(nmp, sample_period=T).eigenvalues)
Show(row_a)

# %% [markdown]
# ### Case B: the relative-degree-3 plant and its sampling zero

# %%
ours_b, zpetc_b, curves_b, row_b = Compare(rd3, ref, T)
print("ZPETC: unacceptable zeros", zpetc_b.filter.unacceptable_zeros, "cancelled",
      zpetc_b.filter.acceptable_zeros)
Show(row_b)

# %% [markdown]
# Our inverse is exact at the samples in both cases (round-off); between the samples the held
# input leaves a ripple (`O(T^2)` here). ZPETC's error at the samples is its gain error
# `|B^u(e^-jw)|^2 / B^u(1)^2 - 1`; for one real unacceptable zero `zeta` that is
# `2 zeta (1 - cos w) / (zeta - 1)^2`, i.e. `y[k] = y_d[k] - zeta / (zeta - 1)^2 (second
# difference of y_d)`. It is small for the sampling zero near `-3.7` (the factor is `-0.17`) and
# large for a zero near `z = +1`: the slow non-minimum-phase zero `zeta = exp(a T)` of case A
# gives `1.05 / 0.051^2 = 400` times the second difference of the move (`T^2 y_d''`, 0.016 here),
# an error of 6 on a move of 1. It shrinks as the zero moves away from the unit circle
# (larger `a`), while our pre-actuation shrinks as `ln(1/tol) / a`. Measured, for
# `G(s) = 6 (a - s) / (a (s + 2)(s + 3))`:

# %%
for a in ((0.5, 2.0, 8.0) if SHORT else (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)):
    plant = Tf([-6.0 / a, 6.0], [1.0, 5.0, 6.0])
    *_, row = Compare(plant, ref, T, points=4)
    print(f"a = {a:5.2f} 1/s (zeta = {np.exp(a * T):.3f}): ZPETC at samples {row['ZPETC at samples']:.3g}, "
          f"ours {row['ours at samples']:.1e}, pre-actuation {row['pre-actuation ours [s]']:.1f} s")

# %% [markdown]
# ## 3. In Drake
# The discrete plant (`DiscreteTimeApproximation`, Drake's own ZOH) driven by `MakeFeedforwardSource()`:
# Drake runs no periodic update before `t = 0`, so the inverse (which starts before the move) is
# shifted by whole samples with `Shifted()`; the logger at period `T` sees `y[k]` before each
# update.

# %%
plant_d = DiscreteTimeApproximation(nmp, T)
inverse = dsi.ComputeStableInverse(plant_d, ref)
try:
    inverse.MakeFeedforwardSource()
except ValueError as err:
    print("ValueError:", str(err)[:160], "...")
shifted = inverse.Shifted()
diagram, loggers = MakeFeedforwardDiagram(plant_d, shifted, log_period=T)
t_a, t_b = shifted.window
log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b,
                      initial_state=shifted.x_d.value(t_a).ravel())
print(f"discrete plant in Drake, max |y[k] - y_d(kT)| over {log.times.size} samples:",
      np.max(np.abs(log.data["y"] - shifted.reference.value(log.times))))

# the continuous plant behind the same held input (no shift needed: it runs at negative times)
diagram, loggers = MakeFeedforwardDiagram(nmp, ours_a, log_period=T / 8)
t_a, t_b = ours_a.window
log_c = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b,
                        initial_state=ours_a.x_d.value(t_a).ravel(), accuracy=1e-12, max_step=T / 8)
err_c = np.abs(log_c.data["y"] - ref.value(log_c.times))[0]
at_k = np.abs(log_c.times / T - np.round(log_c.times / T)) < 1e-6
print(f"continuous plant in Drake: max error at the samples {err_c[at_k].max():.2e}, between "
      f"{err_c[~at_k].max():.3g} (reported intersample error {ours_a.intersample_error[0]:.3g})")

# %% [markdown]
# ## 4. As `T -> 0` the sampled inverse tends to the continuous one
# For case A (relative degree 1, no sampling zeros) the held `u[k]` approaches the continuous
# stable inverse at the middle of each period, at second order in `T`.

# %%
cont = dsi.ComputeStableInverse(nmp, ref, time_step=1e-3)
for T_k in ((0.04, 0.02) if SHORT else (0.08, 0.04, 0.02, 0.01, 0.005)):
    d = dsi.ComputeStableInverse(nmp, ref, sample_period=T_k)
    mask = (d.times >= cont.window[0]) & (d.times + T_k <= cont.window[1])
    e = np.max(np.abs(d.u_samples[0, mask] - cont.u_d.vector_values(d.times[mask] + T_k / 2)[0]))
    print(f"T = {T_k:6.3f} s: max |u[k] - u_c(kT + T/2)| = {e:.3g}, intersample error "
          f"{d.intersample_error[0]:.3g}")

# %%
fig, ax = plt.subplots(3, 2, figsize=(11, 7), sharex="col")
for col, (name, ours, z, curves) in enumerate((("A: non-minimum phase", ours_a, zpetc_a, curves_a),
                                                ("B: relative degree 3", ours_b, zpetc_b, curves_b))):
    t_o, y_o, t_z, y_z = curves
    span = (-1.0, 2.0)
    ax[0, col].plot(t_o, ref.value(t_o)[0], "k--", lw=1, label="y_d")
    ax[0, col].plot(t_o, y_o[0], label="ours (continuous plant)")
    ax[0, col].plot(t_z, y_z[0], label="ZPETC")
    ax[0, col].set_title(name)
    ax[0, col].legend(fontsize=8)
    ax[1, col].semilogy(t_o, np.abs(y_o - ref.value(t_o))[0] + 1e-17, label="ours")
    ax[1, col].semilogy(t_z, np.abs(y_z - ref.value(t_z))[0] + 1e-17, label="ZPETC")
    ax[1, col].semilogy(ours.times, np.abs(ours.HeldInputResponse(1)[1][0, :-1] - ours.y_samples[0])
                        + 1e-17, ".", ms=3, label="ours at the samples")
    ax[1, col].set_ylabel("|y - y_d|")
    ax[1, col].legend(fontsize=8)
    ax[2, col].step(ours.times, ours.u_samples[0], where="post", label="ours u[k]")
    ax[2, col].step(z.times, z.u_samples[0], where="post", label="ZPETC u[k]")
    ax[2, col].set_xlim(*span)
    ax[2, col].set_xlabel("t [s]")
    ax[2, col].legend(fontsize=8)
fig.tight_layout()
plt.close(fig) if SHORT else plt.show()
