"""A MultibodyPlant's parameters in the context and the outputs of
:mod:`drake_stableinv.multibody`: a :class:`~drake_stableinv.multibody.PointOutput` is computed
from the plant's default parameters, so a context whose parameters move its point is refused by
name (before, the output port silently gave the default plant's point and the inverse tracked
it); parameters that move no point (a mass) are used by the dynamics as given."""

import numpy as np
import pytest
from pydrake.math import RigidTransform

import drake_stableinv as dsi
from drake_stableinv.multibody import (
    CheckMultibodyOutputs,
    MakeMultibodyInversionDiagram,
    MultibodyStartContext,
    PointOutput,
)
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.multibody_systems import CART_POLE_URL, LoadPlant

TIP = PointOutput("Pole", "x", (0.0, 0.0, 0.25))


def _Problem(outputs):
    plant = LoadPlant(CART_POLE_URL)
    diagram = MakeMultibodyInversionDiagram(plant, outputs)
    return diagram, plant, MultibodyStartContext(diagram, plant, {"PolePin": np.pi})


def _MovePin(plant, ctx):
    pc = plant.GetMyMutableContextFromRoot(ctx)
    frame = plant.GetFrameByName("PolePin_Cart_F")  # where the pin is on the cart
    X = frame.GetPoseInParentFrame(pc)
    frame.SetPoseInParentFrame(pc, RigidTransform(X.rotation(), X.translation() + [0.1, 0, 0]))
    return pc


def test_a_moved_frame_under_a_point_output_is_refused_by_name():
    diagram, plant, ctx = _Problem([TIP])
    pc = _MovePin(plant, ctx)
    # the port and the plant disagree about where the point is: what the refusal prevents
    port = float(diagram.GetOutputPort("y").Eval(ctx)[0])
    true = plant.CalcPointsPositions(pc, plant.GetFrameByName("Pole"),
                                     np.array([[0.0], [0.0], [0.25]]), plant.world_frame())[0, 0]
    assert abs(port - true) > 0.05
    with pytest.raises(ValueError, match=r"output 0 \(PointOutput\(frame='Pole'.* default "
                                         "parameters.*move that point"):
        dsi.ComputeStableInverse(diagram, Cycloidal(0.0, 2.0, [port], [port + 0.5]),
                                 context=ctx, output_port_index="y")


def test_a_joint_output_is_not_affected_by_frame_parameters():
    diagram, plant, ctx = _Problem(["CartSlider"])
    _MovePin(plant, ctx)
    CheckMultibodyOutputs(diagram, ctx)  # a joint position does not depend on them
    res = dsi.ComputeStableInverse(diagram, Cycloidal(0.0, 2.0, [0.0], [0.5]), context=ctx,
                                   output_port_index="y")
    assert res.info["verification"]["error_estimate"] <= res.info["verification"]["bound"]


def test_a_heavier_pole_is_used_and_moves_no_point():
    ref = Cycloidal(0.0, 2.0, [0.0], [0.1])
    diagram, plant, ctx = _Problem([TIP])
    plain = dsi.ComputeStableInverse(diagram, ref, context=ctx, output_port_index="y")
    heavy_ctx = ctx.Clone()
    plant.GetBodyByName("Pole").SetMass(plant.GetMyMutableContextFromRoot(heavy_ctx), 2.0)
    CheckMultibodyOutputs(diagram, heavy_ctx)
    heavy = dsi.ComputeStableInverse(diagram, ref, context=heavy_ctx, output_port_index="y")
    assert heavy.info["verification"]["error_estimate"] <= heavy.info["verification"]["bound"]
    t = np.linspace(ref.t0, ref.tf, 51)
    assert np.abs(heavy.u_d.vector_values(t) - plain.u_d.vector_values(t)).max() > 1e-3
