"""Actuator effort limits of a MultibodyPlant (a URDF's ``<limit effort="...">``;
:mod:`drake_stableinv.inversion._effort`).  The continuous plant clamps its actuation there.
Before, any finite limit made the structure checks' random test inputs saturate, and the chain
below was refused as "not control-affine" even when its inverse needs far less than the limit;
an inverse beyond the limit was refused by a residual that did not say why."""

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Gain

import drake_stableinv as dsi
from drake_stableinv.inversion._effort import CheckEffortLimits, EffortLimits, ProbeScales
from drake_stableinv.multibody import MakeMultibodyInversionDiagram, MultibodyStartContext
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.multibody_systems import ChainUrdf

REF = Cycloidal(0.0, 2.0, [0.0, 0.0], [0.2, -0.1])
#: The largest |u| of motor1 the move above needs on the hanging chain (measured: 0.961 N m).
NEEDED = 0.961


def _Chain(limit=None, actuated=(1, 2)):
    """The hanging three-link chain, ``joint1`` with an effort ``limit`` [N m] (None: none)."""
    urdf = ChainUrdf(actuated=actuated)
    if limit is not None:
        urdf = urdf.replace('<joint name="joint1" type="continuous">',
                            f'<joint name="joint1" type="revolute"><limit effort="{limit}" '
                            'lower="-10" upper="10"/>')
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(urdf, "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"))
    plant.Finalize()
    return plant


def _Problem(limit):
    plant = _Chain(limit)
    diagram = MakeMultibodyInversionDiagram(plant, ["joint1", "joint2"])
    return diagram, MultibodyStartContext(diagram, plant)


def test_the_plant_clamps_at_the_limit():
    # what the module is about: beyond the limit the continuous plant's xdot stops changing
    plant = _Chain(1.2)
    ctx = plant.CreateDefaultContext()
    xdot = []
    for u in (5.0, 50.0):
        plant.get_actuation_input_port().FixValue(ctx, [u, 0.0])
        xdot.append(plant.EvalTimeDerivatives(ctx).CopyToVector())
    assert np.array_equal(xdot[0], xdot[1])


def test_an_inverse_inside_the_limits_is_that_of_the_unlimited_plant():
    d0, c0 = _Problem(None)
    d1, c1 = _Problem(1.2)
    free = dsi.ComputeStableInverse(d0, REF, context=c0)
    limited = dsi.ComputeStableInverse(d1, REF, context=c1)
    assert NEEDED < np.abs(limited.u_samples[0]).max() < 1.2
    assert np.array_equal(limited.u_samples, free.u_samples)
    assert np.array_equal(limited.x_samples, free.x_samples)


def test_an_inverse_beyond_a_limit_names_the_actuator():
    diagram, ctx = _Problem(0.5)
    with pytest.raises(dsi.EffortLimitError,
                       match=r"effort limit of actuator 'motor1': \|u\| = 0\.96.*\(limit 0\.5"):
        dsi.ComputeStableInverse(diagram, REF, context=ctx)


def test_holding_a_configuration_beyond_a_limit_is_refused():
    plant = _Chain(0.5, actuated=(0, 1, 2))
    diagram = MakeMultibodyInversionDiagram(plant, ["joint0", "joint1", "joint2"])
    MultibodyStartContext(diagram, plant, {"joint1": 0.02})  # 0.2 N m: held
    with pytest.raises(dsi.EffortLimitError, match="'motor1' at .* beyond its effort limit 0.5"):
        MultibodyStartContext(diagram, plant, {"joint1": 1.0})


def test_limits_are_found_only_on_the_plants_actuation_input():
    diagram, ctx = _Problem(1.2)
    limits, names = EffortLimits(diagram, diagram.GetInputPort("actuation"))
    assert names == ["motor1", "motor2"] and limits[0] == 1.2 and np.isinf(limits[1])
    free, _ = _Problem(None)
    assert EffortLimits(free, free.GetInputPort("actuation")) is None
    # through a Gain the input is not the actuation itself: not claimed
    b = DiagramBuilder()
    plant = b.AddSystem(_Chain(1.2))
    gain = b.AddSystem(Gain(2.0, 2))
    b.Connect(gain.get_output_port(), plant.get_actuation_input_port())
    b.ExportInput(gain.get_input_port(), "u")
    d = b.Build()
    assert EffortLimits(d, d.get_input_port(0)) is None


def test_probe_scales_and_samples_against_the_limits():
    diagram, _ = _Problem(1.2)
    port = diagram.GetInputPort("actuation")
    assert np.array_equal(ProbeScales(diagram, port, [0.0, 0.0]), [0.12, 1.0])
    with pytest.raises(dsi.EffortLimitError, match="the start needs actuator 'motor1'"):
        ProbeScales(diagram, port, [1.2, 0.0])
    t = np.array([0.0, 1.0, 2.0])
    CheckEffortLimits(diagram, port, t, [[1.0, -1.2, 0.0], [9.0, 9.0, 9.0]])  # at the limit: ok
    with pytest.raises(dsi.EffortLimitError, match="exceeded from 1 s to 2 s; holding the end"):
        CheckEffortLimits(diagram, port, t, [[0.0, 1.3, -1.25], [0.0, 0.0, 0.0]])
