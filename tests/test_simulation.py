"""drake_stableinv.simulation.SimulateDiagram: an integrator failure is one named error with the
time reached, logs that would not fit in memory are refused before simulating, and a long
simulation reports its progress on the ``drake_stableinv`` logger."""

import logging

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, Integrator, LogVectorOutput

from drake_stableinv import simulation
from drake_stableinv.exceptions import SimulationError


class _BlowUp(LeafSystem):
    """``xdot = x^2`` from ``x(0) = 1``: ``x = 1 / (1 - t)`` escapes to infinity at ``t = 1``."""

    def __init__(self):
        super().__init__()
        state = self.DeclareContinuousState(1)
        self.DeclareStateOutputPort("x", state)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().GetAtIndex(0)
        derivatives.get_mutable_vector().SetAtIndex(0, x * x)


def _Diagram(system, period=1e-3):
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", system)
    loggers = {"y": LogVectorOutput(plant.get_output_port(0), builder, period)}
    return builder.Build(), loggers


def test_an_integrator_failure_is_one_named_error():
    diagram, loggers = _Diagram(_BlowUp())
    with pytest.raises(SimulationError) as info:
        simulation.SimulateDiagram(diagram, loggers, start_time=0.0, end_time=2.0,
                                   initial_state=[1.0], integrator="runge_kutta3",
                                   accuracy=1e-6, max_step=0.1)
    err = info.value
    message = str(err)
    assert "\n" not in message and "failed at t = " in message
    assert err.time is not None and 0.9 < err.time < 1.01  # it got up to the escape time


def test_logs_too_large_for_memory_are_refused_before_simulating(monkeypatch):
    monkeypatch.setenv("STABLEINV_MAX_MEMORY", "1M")
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.ones(3)))
    loggers = {"y": LogVectorOutput(source.get_output_port(), builder, 1e-3)}
    diagram = builder.Build()
    with pytest.raises(ValueError, match=r"start_time=-1000 s, end_time=3 s: logging"):
        simulation.SimulateDiagram(diagram, loggers, start_time=-1000.0, end_time=3.0)


def test_a_long_simulation_reports_its_progress(monkeypatch, caplog):
    monkeypatch.setattr(simulation, "PROGRESS_PERIOD_S", 0.0)  # a line after every step
    builder = DiagramBuilder()
    integ = builder.AddNamedSystem("plant", Integrator(1))
    source = builder.AddSystem(ConstantVectorSource([1.0]))
    builder.Connect(source.get_output_port(), integ.get_input_port())
    loggers = {"y": LogVectorOutput(integ.get_output_port(), builder, 0.1)}
    diagram = builder.Build()
    with caplog.at_level(logging.INFO, logger="drake_stableinv"):
        log = simulation.SimulateDiagram(diagram, loggers, start_time=0.0, end_time=1.0,
                                         initial_state=[0.0], integrator="runge_kutta3",
                                         max_step=0.25)
    lines = [r.getMessage() for r in caplog.records if r.name == "drake_stableinv"]
    assert lines and all(line.startswith("simulating [0, 1] s: t = ") for line in lines)
    assert "(100 %)" in lines[-1]
    np.testing.assert_allclose(log.data["y"][0], log.times, atol=1e-9)  # unchanged by the monitor
