"""Helpers of the nonlinear inversion tests: replay through the plant, comparison of inverses,
the references of the test systems (:mod:`tests.systems`)."""


import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    Linearize,
    LogVectorOutput,
    MatrixGain,
    TrajectorySource,
)

from drake_stableinv.trajectories import Cycloidal

# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------


def Replay(plant, result, *, gain=None, accuracy=1e-10):
    """Simulate ``plant`` from ``x_d(t_a)`` over the window with ``u_d`` (or, with ``gain``, the
    pre-stabilized plant ``u = nu_d - K x`` of Approach I); max |y - y_d| on a 1 ms grid."""
    b = DiagramBuilder()
    p = b.AddSystem(plant)
    if gain is None:
        src = b.AddSystem(TrajectorySource(result.u_d))
        b.Connect(src.get_output_port(), p.get_input_port(0))
    else:
        src = b.AddSystem(TrajectorySource(result.info["nu_d"]))
        fb = b.AddSystem(MatrixGain(-np.asarray(gain)))
        add = b.AddSystem(Adder(2, 1))
        b.Connect(p.GetOutputPort("state"), fb.get_input_port())
        b.Connect(fb.get_output_port(), add.get_input_port(0))
        b.Connect(src.get_output_port(), add.get_input_port(1))
        b.Connect(add.get_output_port(), p.get_input_port(0))
    log = LogVectorOutput(p.GetOutputPort("y"), b, publish_period=1e-3)
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    t_a, t_b = result.window
    ctx.SetTime(t_a)
    p.GetMyMutableContextFromRoot(ctx).SetContinuousState(result.x_d.value(t_a).ravel())
    ResetIntegratorFromFlags(sim, "runge_kutta5", 0.02)
    sim.get_mutable_integrator().set_target_accuracy(accuracy)
    sim.AdvanceTo(t_b)
    data = log.FindLog(ctx)
    t = data.sample_times()
    return float(np.max(np.abs(data.data() - result.reference.value(t))))


def Grid(*results, num=3001):
    t_a = max(r.window[0] for r in results)
    t_b = min(r.window[1] for r in results)
    return np.linspace(t_a, t_b, num)


def PredictedError(history):
    """The stopping rule of the iterations: the last step, or rho / (1 - rho) times it with the
    contraction rate rho of the last two steps."""
    rho = history[-1] / history[-2]
    return min(history[-1], rho / (1.0 - rho) * history[-1] if rho < 0.5 else np.inf)


def RelDiff(a, b, t):
    ua, ub = a.u_d.vector_values(t), b.u_d.vector_values(t)
    return float(np.max(np.abs(ua - ub)) / np.max(np.abs(ub)))


def CartPoleGain(plant):
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, [0.0])
    lin = Linearize(plant, ctx, input_port_index=plant.get_input_port(0).get_index(),
                    output_port_index=plant.GetOutputPort("y").get_index())
    K, _ = LinearQuadraticRegulator(lin.A(), lin.B(), np.diag([10.0, 10.0, 1.0, 1.0]), np.eye(1))
    return K


CART_REF = Cycloidal(0.0, 1.5, [0.0], [1.0])
MASS_REF = Cycloidal(0.0, 2.0, [0.0], [1.0])


