"""``ComputeStableInverse``: the dispatch on ``method``.
"""

import re

import numpy as np
import pytest

import drake_stableinv as dsi
from drake_stableinv.inversion.api import METHODS
from drake_stableinv.trajectories import Cycloidal, SmoothPolynomial
from tests.inversion.nonlinear_systems import MASS_REF
from tests.systems import CartPole, CartPoleParams, TwoMassParams, TwoMassPlant


def test_methods_are_a_plain_dispatch():
    """The methods are a constant of the api (no registration by an import side effect); an
    unknown method or option is an error naming the valid ones."""
    assert {"min_energy", "sweep"} <= set(METHODS)
    assert METHODS == ("auto", "linear", "min_energy", "sweep") == dsi.inversion.METHODS
    plant = TwoMassPlant(TwoMassParams(), True)
    with pytest.raises(ValueError, match=re.escape(
            "unknown method 'newton'; valid methods: ['auto', 'linear', 'min_energy', 'sweep']")):
        dsi.ComputeStableInverse(plant, MASS_REF, method="newton")
    with pytest.raises(ValueError, match=re.escape(
            "unknown options ['tolerence']; valid options of the nonlinear methods: ['continuation', "
            "'decoupling_tolerance', 'discretization', 'extend_window', 'fast_path', 'feedback', "
            "'initial_guess', "
            "'max_iterations', 'mesh', 'reference_dynamics', 'solve_window', 'tails']")):
        dsi.ComputeStableInverse(plant, MASS_REF, method="min_energy", tolerence=1e-3)
    with pytest.raises(ValueError, match=re.escape("unknown options for method 'linear': ['feedback']")):
        dsi.ComputeStableInverse(plant, MASS_REF, method="linear", feedback=np.ones((1, 4)))


def test_auto_picks_a_method_and_records_it():
    r = dsi.ComputeStableInverse(TwoMassPlant(TwoMassParams(), True), MASS_REF, time_step=1e-2)
    assert r.method == "sweep" and r.info["requested_method"] == "auto"
    ref = Cycloidal(0.0, 1.5, [0.0], [0.3])
    r = dsi.ComputeStableInverse(CartPole(CartPoleParams(), True), ref, time_step=1e-2)
    assert r.method == "min_energy" and r.info["requested_method"] == "auto"


def _Replay(plant, result):
    diagram, loggers = dsi.MakeFeedforwardDiagram(plant, result)
    t_a, t_b = result.window
    log = dsi.SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b + 1.0,
                              initial_state=result.x_d.value(t_a).ravel(), accuracy=1e-12)
    return float(np.max(dsi.MaxTrackingError(log.times, log.data["y"], result.reference)))


def _GainDiagram():
    """A Gain in front of the README's LTI system (zero at +1), as a Diagram."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Gain, LinearSystem

    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])
    b = DiagramBuilder()
    lti = b.AddSystem(LinearSystem(A, np.array([[0.0], [0.0], [1.0]]),
                                   np.array([[1.0, -1.0, 0.0]]), np.zeros((1, 1))))
    g = b.AddSystem(Gain(2.5, 1))
    b.Connect(g.get_output_port(), lti.get_input_port())
    b.ExportInput(g.get_input_port(), "u")
    b.ExportOutput(lti.get_output_port(), "y")
    return b.Build()


def test_auto_takes_the_exact_linear_inverse_for_affine_diagrams():
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    r = dsi.ComputeStableInverse(_GainDiagram(), ref)
    assert r.method == "linear" and r.info["requested_method"] == "auto"
    assert _Replay(_GainDiagram(), r) < 1e-9  # measured 4e-11 (min_energy before: 2.4e-7)


def test_auto_takes_the_linear_inverse_for_an_affine_multibody_plant():
    """Two carts on prismatic joints with springs (constant M, c affine): exactly linear; the
    output is the far cart's position (relative degree 3: the joint damping couples it)."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import PrismaticJoint, PrismaticSpring, SpatialInertia

    from drake_stableinv.multibody import (
        MakeMultibodyInversionDiagram,
        MultibodyStartContext,
        PointOutput,
    )

    def Load():
        plant = MultibodyPlant(0.0)
        carts = [plant.AddRigidBody(f"cart{i}", SpatialInertia.SolidBoxWithMass(
            1.0 + i, 0.1, 0.1, 0.1)) for i in range(2)]
        j0 = plant.AddJoint(PrismaticJoint("x0", plant.world_frame(), carts[0].body_frame(),
                                           [1.0, 0.0, 0.0], damping=0.2))
        j1 = plant.AddJoint(PrismaticJoint("x1", carts[0].body_frame(), carts[1].body_frame(),
                                           [1.0, 0.0, 0.0], damping=0.1))
        plant.AddForceElement(PrismaticSpring(j0, 0.0, 3.0))
        plant.AddForceElement(PrismaticSpring(j1, 0.0, 5.0))
        plant.AddJointActuator("push", j0)
        plant.Finalize()
        return plant

    plant = Load()
    far = [PointOutput("cart1", "x")]
    d = MakeMultibodyInversionDiagram(plant, far)
    ref = SmoothPolynomial(0.0, 2.0, [0.0], [0.4], smoothness=3)  # C^3: u_d continuous
    r = dsi.ComputeStableInverse(d, ref, context=MultibodyStartContext(d, plant))
    assert r.method == "linear" and r.zero_dynamics.relative_degree == (3,)  # damping: not 4
    # the tolerance 1e-8 of the decay at the window end (0.4 m move): measured 2.0e-9 m
    assert _Replay(MakeMultibodyInversionDiagram(Load(), far), r) < 1e-8


def test_the_linear_method_records_whether_it_is_exact():
    ref = Cycloidal(0.0, 1.0, [0.0], [0.2])
    assert dsi.ComputeStableInverse(_GainDiagram(), ref, method="linear").info["exact"] is True
    r = dsi.ComputeStableInverse(CartPole(CartPoleParams(), True), ref, method="linear")
    assert r.info["exact"] is False  # the inverse of the linearization at the start
