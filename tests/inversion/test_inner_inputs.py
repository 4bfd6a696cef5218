"""Inputs fixed on a subsystem's own context inside a Diagram (``port.FixValue(subsystem_context,
value)`` on a port the Diagram neither connects nor exports) reach the AutoDiffXd and symbolic
copies the inverses evaluate (:mod:`drake_stableinv.inversion._inputs`): before, the copies read
nothing there, and a context at rest was refused as "not an equilibrium"."""

import numpy as np
import pytest
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, Integrator, LinearSystem

import drake_stableinv as dsi
from drake_stableinv.inversion._inputs import FixInnerInputsFrom
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.multibody_systems import CART_POLE_URL, LoadPlant, Problem

REF = Cycloidal(0.0, 2.0, [0.0], [0.5])
#: A constant force [N] on the cart, held by the actuation (u lower by as much).
PUSH = 0.3


def _CartPole(push):
    """The SDF cart-pole upright at rest; with ``push``, a generalized force on the cart fixed on
    the plant's own context (a port the inversion Diagram leaves free) and the actuation that
    balances it."""
    diagram, plant, ctx = Problem(lambda: LoadPlant(CART_POLE_URL), ["CartSlider"],
                                  {"PolePin": np.pi})
    if push:
        pc = plant.GetMyMutableContextFromRoot(ctx)
        plant.get_applied_generalized_force_input_port().FixValue(pc, np.array([push, 0.0]))
        u0 = np.array(diagram.GetInputPort("actuation").Eval(ctx))
        diagram.GetInputPort("actuation").FixValue(ctx, u0 - push)
    return diagram, plant, ctx


def test_the_system_itself_is_at_rest_with_the_push():
    diagram, _, ctx = _CartPole(PUSH)
    assert np.abs(diagram.EvalTimeDerivatives(ctx).CopyToVector()).max() < 1e-12


@pytest.mark.parametrize("options", [{}, {"fast_path": "none", "time_step": 0.02}],
                         ids=["default", "per-sample"])
def test_a_pushed_cart_needs_the_same_move_and_the_push_less_input(options):
    # closed form: the push enters where the actuation does, so the state trajectory is the
    # same and u_d is lower by the push at every time
    d0, _, c0 = _CartPole(0.0)
    d1, _, c1 = _CartPole(PUSH)
    plain = dsi.ComputeStableInverse(d0, REF, context=c0, output_port_index="y", **options)
    pushed = dsi.ComputeStableInverse(d1, REF, context=c1, output_port_index="y", **options)
    assert pushed.window == pytest.approx(plain.window, abs=1e-12)
    t = np.linspace(*plain.window, 401)
    dx = np.abs(pushed.x_d.vector_values(t) - plain.x_d.vector_values(t)).max()
    du = np.abs(pushed.u_d.vector_values(t) - (plain.u_d.vector_values(t) - PUSH)).max()
    assert dx < 1e-8 and du < 1e-8, (dx, du)
    assert pushed.info["verification"]["error_estimate"] <= \
        pushed.info["verification"]["bound"]


def test_the_push_is_part_of_the_reuse_key():
    # the same diagram object, first without and then with the push: the second call must not
    # reuse the first one's linearization or equilibria
    d, plant, ctx = _CartPole(0.0)
    plain = dsi.ComputeStableInverse(d, REF, context=ctx, output_port_index="y")
    pushed_ctx = ctx.Clone()
    pc = plant.GetMyMutableContextFromRoot(pushed_ctx)
    plant.get_applied_generalized_force_input_port().FixValue(pc, np.array([PUSH, 0.0]))
    u0 = np.array(d.GetInputPort("actuation").Eval(pushed_ctx))
    d.GetInputPort("actuation").FixValue(pushed_ctx, u0 - PUSH)
    pushed = dsi.ComputeStableInverse(d, REF, context=pushed_ctx, output_port_index="y")
    t = np.linspace(*plain.window, 101)
    du = pushed.u_d.vector_values(t) - plain.u_d.vector_values(t)
    assert np.abs(du + PUSH).max() < 1e-8


def test_an_abstract_value_the_copies_cannot_take_is_named():
    diagram, plant, ctx = _CartPole(0.0)
    force = ExternallyAppliedSpatialForce()
    force.body_index = plant.GetBodyByName("Cart").index()
    force.F_Bq_W = SpatialForce(np.zeros(3), np.array([PUSH, 0.0, 0.0]))
    pc = plant.GetMyMutableContextFromRoot(ctx)
    plant.get_applied_spatial_force_input_port().FixValue(pc, [force])
    with pytest.raises(ValueError, match="'applied_spatial_force' of subsystem .* holds an "
                                         "abstract value fixed on the subsystem's own context"):
        dsi.ComputeStableInverse(diagram, REF, context=ctx, output_port_index="y")


def test_an_empty_abstract_value_is_copied():
    diagram, plant, ctx = _CartPole(0.0)
    plant.get_applied_spatial_force_input_port().FixValue(
        plant.GetMyMutableContextFromRoot(ctx), [])
    res = dsi.ComputeStableInverse(diagram, REF, context=ctx, output_port_index="y")
    assert res.info["verification"]["error_estimate"] <= res.info["verification"]["bound"]


def _Nested(d):
    """y' = u + d, two Diagrams deep: an Adder (its second input free, ``d`` fixed on the
    Adder's own context) into an Integrator."""
    inner_b = DiagramBuilder()
    add = inner_b.AddNamedSystem("add", Adder(2, 1))
    integ = inner_b.AddNamedSystem("integrator", Integrator(1))
    inner_b.Connect(add.get_output_port(), integ.get_input_port())
    inner_b.ExportInput(add.get_input_port(0), "u")
    inner_b.ExportOutput(integ.get_output_port(), "y")
    inner = inner_b.Build()
    inner.set_name("inner")
    outer_b = DiagramBuilder()
    outer_b.AddSystem(inner)
    outer_b.ExportInput(inner.get_input_port(0), "u")
    outer_b.ExportOutput(inner.get_output_port(0), "y")
    outer = outer_b.Build()
    ctx = outer.CreateDefaultContext()
    add.get_input_port(1).FixValue(add.GetMyMutableContextFromRoot(ctx), [d])
    outer.get_input_port(0).FixValue(ctx, [-d])  # at rest
    return outer, ctx


def test_nested_diagrams_and_both_scalar_types():
    outer, ctx = _Nested(0.25)
    outer.get_input_port(0).FixValue(ctx, [0.5])
    for copy in (outer.ToAutoDiffXd(), outer.ToSymbolic()):
        c = copy.CreateDefaultContext()
        copy.FixInputPortsFrom(outer, ctx, c)
        FixInnerInputsFrom(outer, ctx, copy, c)
        xdot = copy.EvalTimeDerivatives(c).CopyToVector()[0]
        value = xdot.value() if hasattr(xdot, "value") else xdot.Evaluate()
        assert value == pytest.approx(0.75), type(copy)


def test_nested_inverse_is_the_closed_form():
    # y = x, x' = u + d: u_d = y_d' - d
    d = 0.25
    outer, ctx = _Nested(d)
    res = dsi.ComputeStableInverse(outer, REF, context=ctx, output_port_index="y")
    t = np.linspace(REF.t0, REF.tf, 201)
    expected = REF.Derivatives(t, 1)[1] - d
    assert np.abs(res.u_d.vector_values(t) - expected).max() < 1e-6


@pytest.mark.parametrize("method", ["linear", "newton"])
def test_discrete_plant_behind_an_adder_with_a_fixed_input(method):
    # x+ = 0.5 x + (u + d), y = x: u_k = y_(k+1) - 0.5 y_k - d, sample by sample
    d, T = 0.25, 0.1
    b = DiagramBuilder()
    add = b.AddNamedSystem("add", Adder(2, 1))
    plant = b.AddNamedSystem("plant", LinearSystem([[0.5]], [[1.0]], [[1.0]], [[0.0]], T))
    b.Connect(add.get_output_port(), plant.get_input_port())
    b.ExportInput(add.get_input_port(0), "u")
    b.ExportOutput(plant.get_output_port(), "y")
    diagram = b.Build()
    ctx = diagram.CreateDefaultContext()
    add.get_input_port(1).FixValue(add.GetMyMutableContextFromRoot(ctx), [d])
    diagram.get_input_port(0).FixValue(ctx, [-d])  # at rest at x = 0
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    res = dsi.ComputeStableInverse(diagram, ref, context=ctx, output_port_index="y",
                                   method=method)
    y = res.y_samples[0]
    expected = y[1:] - 0.5 * y[:-1] - d
    assert np.abs(res.u_samples[0, :-1] - expected).max() < 1e-9
