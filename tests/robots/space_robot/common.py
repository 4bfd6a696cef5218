"""Shared data and helpers of the space-robot tests."""

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_stableinv.robots.space_robot import SpaceRobotParams

P = SpaceRobotParams()
DEG = np.pi / 180


def RandomState(rng, scale_q=0.1):
    psi = np.concatenate([rng.normal(size=2), rng.uniform(-np.pi, np.pi, 3), scale_q * rng.normal(size=4)])
    v = rng.normal(size=9)
    return psi, v


def Simulate(plant, x0, t_end, u_source, ubar=None, accuracy=1e-12):
    builder = DiagramBuilder()
    plant = builder.AddSystem(plant)
    src = builder.AddSystem(u_source)
    builder.Connect(src.get_output_port(0), plant.GetInputPort("u"))
    if ubar is not None:
        s2 = builder.AddSystem(ubar)
        builder.Connect(s2.get_output_port(0), plant.GetInputPort("u_bar"))
    log = LogVectorOutput(plant.GetOutputPort("state"), builder, 0.05)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ResetIntegratorFromFlags(sim, "runge_kutta5", 0.05)
    sim.get_mutable_integrator().set_target_accuracy(accuracy)
    ctx = sim.get_mutable_context()
    ctx.SetContinuousState(x0)
    sim.AdvanceTo(t_end)
    lg = log.FindLog(ctx)
    return lg.sample_times(), lg.data()


def Derivs(system, x, u):
    ctx = system.CreateDefaultContext()
    ctx.SetContinuousState(x)
    system.get_input_port(0).FixValue(ctx, u)
    return system.EvalTimeDerivatives(ctx).CopyToVector()
