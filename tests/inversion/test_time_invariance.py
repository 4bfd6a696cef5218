"""Systems that read the clock are refused (:mod:`drake_stableinv.inversion._invariance`): the
inverse treats ``f``, ``g``, ``h`` as functions of the state and input, so a Diagram with a
``Sine`` or ``TrajectorySource`` inside was inverted frozen at the start time, silently (its
own checks agreed with the frozen system)."""

import numpy as np
import pytest
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, LinearSystem, Sine, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

import drake_stableinv as dsi
from drake_stableinv.inversion._invariance import CheckTimeInvariant
from drake_stableinv.trajectories import Cycloidal

REF = Cycloidal(0.0, 2.0, [0.0], [0.5])
#: x1' = x2, x2' = 2 x1 + u, y = x1 - 0.3 x2: a non-minimum-phase zero at 1/0.3.
A, B, C = [[0.0, 1.0], [2.0, 0.0]], [[0.0], [1.0]], [[1.0, -0.3]]


def _Disturbed(source, period=0.0):
    """The plant above (continuous, or discrete with ``period``) with ``source`` added to its
    input inside the Diagram; input ``u``, output ``y``."""
    b = DiagramBuilder()
    add = b.AddNamedSystem("add", Adder(2, 1))
    plant = b.AddNamedSystem("plant", LinearSystem(A, B, C, [[0.0]], period))
    b.Connect(add.get_output_port(), plant.get_input_port())
    if source is not None:
        src = b.AddNamedSystem("disturbance", source)
        b.Connect(src.get_output_port(0), add.get_input_port(1))
    b.ExportInput(add.get_input_port(0), "u")
    b.ExportOutput(plant.get_output_port(), "y")
    diagram = b.Build()
    ctx = diagram.CreateDefaultContext()
    diagram.get_input_port(0).FixValue(ctx, [0.0])
    if source is None:
        add.get_input_port(1).FixValue(add.GetMyMutableContextFromRoot(ctx), [0.0])
    return diagram, ctx


def _Trajectory():
    t = np.linspace(-10.0, 10.0, 201)
    return TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, 0.5 * np.sin(3.0 * t)[None, :]))


@pytest.mark.parametrize("source", [lambda: Sine(0.5, 3.0, 0.0, 1), _Trajectory],
                         ids=["Sine", "TrajectorySource"])
def test_a_clock_source_inside_a_diagram_is_refused(source):
    diagram, ctx = _Disturbed(source())
    with pytest.raises(dsi.TimeVaryingSystemError, match="time-varying: its dynamics"):
        dsi.ComputeStableInverse(diagram, REF, context=ctx, output_port_index="y")


def test_a_discrete_plant_behind_a_clock_source_is_refused():
    diagram, ctx = _Disturbed(Sine(0.5, 3.0, 0.0, 1), period=0.1)
    with pytest.raises(ValueError, match="time-varying"):
        dsi.ComputeStableInverse(diagram, REF, context=ctx, output_port_index="y")


class _TimeCoefficient(LeafSystem):
    """x' = -(1 + 0.5 sin t) x + u, y = x + eps sin t: time only through a coefficient of x
    (invisible at the equilibrium x = 0) and, with ``eps``, in the output."""

    def __init__(self, eps=0.0):
        super().__init__()
        self._eps = eps
        self.DeclareContinuousState(1)
        self.DeclareVectorInputPort("u", 1)
        self.DeclareVectorOutputPort("y", 1, self._Output)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().GetAtIndex(0)
        u = self.get_input_port(0).Eval(context)[0]
        a = 1.0 + 0.5 * np.sin(context.get_time())
        derivatives.get_mutable_vector().SetAtIndex(0, -a * x + u)

    def _Output(self, context, output: BasicVector):
        x = context.get_continuous_state_vector().GetAtIndex(0)
        output.SetAtIndex(0, x + self._eps * np.sin(context.get_time()))


def test_a_time_varying_coefficient_is_found_away_from_the_equilibrium():
    system = _TimeCoefficient()
    ctx = system.CreateDefaultContext()
    system.get_input_port(0).FixValue(ctx, [0.0])
    with pytest.raises(dsi.TimeVaryingSystemError, match="its dynamics"):
        CheckTimeInvariant(system, ctx, system.get_input_port(0), system.get_output_port(0))
    # the context itself is unchanged (a clone was probed)
    assert ctx.get_time() == 0.0 and ctx.get_continuous_state_vector().GetAtIndex(0) == 0.0


def test_an_output_that_reads_the_clock_is_found():
    class _OutputOnly(_TimeCoefficient):
        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().GetAtIndex(0)
            derivatives.get_mutable_vector().SetAtIndex(
                0, -x + self.get_input_port(0).Eval(context)[0])

    system = _OutputOnly(eps=1e-3)
    ctx = system.CreateDefaultContext()
    system.get_input_port(0).FixValue(ctx, [0.0])
    with pytest.raises(dsi.TimeVaryingSystemError, match="its output"):
        CheckTimeInvariant(system, ctx, system.get_input_port(0), system.get_output_port(0))


def test_a_time_invariant_system_at_a_late_context_time_is_inverted_as_at_zero():
    diagram, ctx = _Disturbed(None)
    at_zero = dsi.ComputeStableInverse(diagram, REF, context=ctx, output_port_index="y")
    late = ctx.Clone()
    late.SetTime(5.0)
    at_five = dsi.ComputeStableInverse(diagram, REF, context=late, output_port_index="y")
    t = np.linspace(*at_zero.window, 101)
    assert np.array_equal(at_five.u_d.vector_values(t), at_zero.u_d.vector_values(t))
