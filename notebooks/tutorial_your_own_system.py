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
# # Stable inversion of your own system
#
# Part A loads a robot from a model file into a `MultibodyPlant` (Drake's cart-pole), names its
# output, computes the stable inverse of a move and tracks it. Part B writes a small
# scalar-generic `LeafSystem` by hand, analyses its zero dynamics, tracks the inverse with a PD
# loop and shows why the classical causal inverse fails.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

import drake_stableinv as dsi
from drake_stableinv.control.approaches import MakeApproachIIDiagram, PdGains
from drake_stableinv.multibody import (
    MakeMultibodyInversionDiagram,
    MultibodyStartContext,
    PointOutput,
)
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal

SHORT = os.environ.get("STABLEINV_SHORT") == "1"  # the test suite runs a shorter version

# %% [markdown]
# ## A. A MultibodyPlant from a model file
# The plant must be continuous (`time_step=0`: the inverse is computed on the continuous
# dynamics; the feedforward can then drive a discrete copy). `MakeMultibodyInversionDiagram`
# adds the output, here the cart position (joint `CartSlider`), and exports the ports `actuation`
# (input), `y` and `state`. `MultibodyStartContext` puts the pole upright (`PolePin = pi`), at
# rest, with the actuation that holds it (gravity compensation; zero here).

# %%
def CartPole():
    plant = MultibodyPlant(time_step=0.0)
    Parser(plant).AddModelsFromUrl("package://drake/examples/multibody/cart_pole/cart_pole.sdf")
    plant.Finalize()
    return plant


cart_pole = CartPole()
system = MakeMultibodyInversionDiagram(cart_pole, ["CartSlider"])
context = MultibodyStartContext(system, cart_pole, {"PolePin": np.pi})
zd = dsi.AnalyzeZeroDynamics(system, context)
print("relative degree", zd.relative_degree, "zero dynamics", zd.eigenvalues)  # +-4.43: non-minimum phase

# %% [markdown]
# The inverse of a 0.5 m move in 2 s: the library recognizes the `MultibodyPlant` inside the
# Diagram and compiles its `M(q)` and `c(q, v)` (the `"symbolic"` fast path); `auto` takes the
# Appendix-A sweep. The cart first moves *backwards* (pre-actuation) to tilt the pole.

# %%
move = Cycloidal(0.0, 2.0, [0.0], [0.5])
cart_inverse = dsi.ComputeStableInverse(system, move, context=context)
print(cart_inverse.method, cart_inverse.info["reference_dynamics"], cart_inverse.info["fast_path"],
      f"{cart_inverse.runtime_s:.3f} s", "window", np.round(cart_inverse.window, 2))

# %% [markdown]
# Tracking: feedforward `u_d` plus an LQR of the linearization at the start around `x_d`
# (Approach II, `u = u_d + K (x_d - x)`), simulated from `x_d(t_a)` with Drake's RK3.

# %%
lin = cart_inverse.zero_dynamics.linearization
K, _ = LinearQuadraticRegulator(lin.A, lin.B, 10.0 * np.eye(4), np.eye(1))
loop = MakeApproachIIDiagram(system, K, cart_inverse)
t_a, t_b = cart_inverse.window
cart_log = SimulateDiagram(loop.diagram, loop.loggers, start_time=t_a, end_time=t_b,
                           initial_state=cart_inverse.x_d.value(t_a).ravel(),
                           integrator="runge_kutta3", accuracy=1e-6)
print("max |y - y_d| [m]:", MaxTrackingError(cart_log.times, cart_log.data["y"], move))

# %% [markdown]
# A nonlinear output works the same way: the horizontal position of a point 0.25 m up the pole
# (`x_c + 0.25 sin(phi)`) goes through the nonlinear normal form (the point's position is
# differentiated symbolically, the state recovered from the outputs and the internal coordinates
# by Newton's method).

# %%
point_plant = CartPole()
point_system = MakeMultibodyInversionDiagram(point_plant, [PointOutput("Pole", "x", (0.0, 0.0, 0.25))])
point_context = MultibodyStartContext(point_system, point_plant, {"PolePin": np.pi})
point_inverse = dsi.ComputeStableInverse(point_system, move, context=point_context)
print(point_inverse.method, point_inverse.info["reference_dynamics"],
      "peak |u_d| [N]", np.round(point_inverse.Metrics().u_d_peak, 3))

# %%
fig, ax = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
ta = np.linspace(t_a, t_b, 1500)
ax[0].plot(cart_log.times, cart_log.data["y"][0], label="cart x (tracking)")
ax[0].plot(ta, move.value(ta)[0], "--", label="y_d")
ax[0].legend()
ax[1].plot(ta, cart_inverse.u_d.vector_values(ta)[0], label="u_d, cart output")
tp = np.linspace(*point_inverse.window, 1500)
ax[1].plot(tp, point_inverse.u_d.vector_values(tp)[0], label="u_d, point output")
ax[1].set_xlabel("t [s]")
ax[1].legend()
plt.close(fig) if SHORT else plt.show()

# %% [markdown]
# ## B. Your own LeafSystem
#
# The plant: a motor (inertia `J1`) drives a load (`J2`) through a torsional spring (`k`, with a
# hardening term `k3`) and damper `b`. The output is a point "beyond" the load,
# `y = (1 - c) theta1 + c theta2` with `c > 1` (like the tip of a flexible link): the transfer
# function has a real zero pair `+-sqrt(k / ((c - 1) J2))`, one of them unstable.

# %% [markdown]
# ### B1. A scalar-generic plant
# `TemplateSystem` makes the plant convert to AutoDiffXd (so the library can linearize it) and to
# symbolic Expressions. Ports are declared by name: input `u`, outputs `y` and `state`.

# %%
@TemplateSystem.define("TwoInertiaTip_")
def TwoInertiaTip_(T):
    class Impl(LeafSystem_[T]):
        def _construct(self, J1=1.0, J2=0.5, k=20.0, k3=5.0, b=0.2, c=1.5, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.p = dict(J1=J1, J2=J2, k=k, k3=k3, b=b, c=c)
            self.DeclareContinuousState(2, 2, 0)
            self.DeclareVectorInputPort("u", BasicVector_[T](1))
            self.DeclareVectorOutputPort("y", BasicVector_[T](1), self._y, {self.all_state_ticket()})
            self.DeclareVectorOutputPort("state", BasicVector_[T](4), self._x,
                                         {self.all_state_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, **other.p, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            p = self.p
            th1, th2, w1, w2 = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            d = th2 - th1
            spring = p["k"] * d + p["k3"] * d * d * d + p["b"] * (w2 - w1)
            derivatives.get_mutable_vector().SetFromVector(
                [w1, w2, (u + spring) / p["J1"], -spring / p["J2"]])

        def _y(self, context, output):
            th1, th2 = context.get_continuous_state_vector().CopyToVector()[:2]
            c = self.p["c"]
            output.SetFromVector([(1.0 - c) * th1 + c * th2])

        def _x(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    return Impl


TwoInertiaTip = TwoInertiaTip_[None]
plant = TwoInertiaTip()

# %% [markdown]
# ### B2. Zero dynamics
# Relative degree 2 (the torque reaches `y''`), and two zeros at `+-sqrt(k / ((c - 1) J2))`
# (shifted a little by the damping): one unstable, so the system is non-minimum phase. The preview
# time says how long before the move the inverse starts acting.

# %%
zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext(), output_port_index="y")
print("relative degree", zd.relative_degree)
print("zero dynamics eigenvalues", zd.eigenvalues)
print("preview time (pre, post) for 1e-8:", zd.preview_time(1e-8))

# %% [markdown]
# ### B3. The stable inverse
# A cycloidal move of `y` from 0 to 1 rad on [0, 1] s.

# %%
ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
result = dsi.ComputeStableInverse(plant, ref, output_port_index="y")
print("method", result.method, "window", result.window, "runtime", round(result.runtime_s, 3), "s")
print(result.Metrics())

# %% [markdown]
# ### B4. Tracking diagram: feedforward + PD on the motor angle (Approach II)
# `u = u_d + Kp (theta1_d - theta1) + Kd (w1_d - w1)`, simulated from rest at `t = -1` s (the
# feedforward is truncated before it).

# %%
gains = PdGains(S=[[1.0, 0.0]], Kp=[[20.0]], Kd=[[5.0]])
tracking = MakeApproachIIDiagram(plant, gains, result, output_port="y")
log = SimulateDiagram(tracking.diagram, tracking.loggers, start_time=-1.0, end_time=3.0,
                      accuracy=1e-10)
err = MaxTrackingError(log.times, log.data["y"], ref)
print("max |y - y_d| from rest at t = -1 s:", err)

# %% [markdown]
# ### B5. Why the causal inverse fails
# Integrating the reference dynamics forward from rest at `t0` (the classical inverse) excites the
# unstable zero: the input grows like `exp(lambda_u t)`.

# %%
nf = zd.normal_form
lam_u = float(np.max(zd.eigenvalues.real))
t = np.linspace(0.0, 2.0 if SHORT else 4.0, 400)
eta = np.zeros(nf.A_zd.shape[0])
u_causal = []
W = ref.Derivatives(t, 2)
for i in range(t.size):
    w = np.array([W[0, 0, i], W[1, 0, i], W[2, 0, i]])
    x = nf.P @ w[:2] + nf.N @ eta
    u_causal.append(nf.Input(x[:, None], w[2:, None])[0, 0])
    if i + 1 < t.size:
        eta = eta + (t[i + 1] - t[i]) * (nf.A_zd @ eta + nf.E @ w)
u_causal = np.array(u_causal)
print(f"causal inverse |u| at t = {t[-1]:.1f} s: {abs(u_causal[-1]):.3g} (grows like exp({lam_u:.2f} t))")

# %%
tt = np.linspace(-3.0, 3.0, 2000)
fig, ax = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
ax[0].plot(log.times, log.data["y"][0], label="y (tracking)")
ax[0].plot(tt, ref.value(tt)[0], "--", label="y_d")
ax[0].legend()
ax[1].plot(tt, result.u_d.vector_values(np.clip(tt, *result.window))[0], label="stable inverse u_d")
ax[1].plot(t, np.clip(u_causal, -20, 20), ":", label="causal inverse (clipped)")
ax[1].set_xlabel("t [s]")
ax[1].legend()
plt.show()
