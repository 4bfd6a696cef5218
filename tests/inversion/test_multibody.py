"""MultibodyPlant models (Drake's cart-pole SDF, acrobot URDF, a three-link chain built here):
evaluation of systems that cache, the compiled fast path, the output helper, LQR-stabilized
replays, and the refusals (discrete plants, quaternions, unconnected abstract ports)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import MultibodyForces_, SpatialInertia
from pydrake.systems.framework import ContinuousStateIndex, DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import Gain, MatrixGain
from pydrake.systems.scalar_conversion import TemplateSystem

import drake_stableinv as dsi
from drake_stableinv.inversion.analysis import SelectPorts
from drake_stableinv.inversion.evaluation import DrakeEvaluator, _SystemLinearizer
from drake_stableinv.multibody import (
    JointOutput,
    MakeMultibodyInversionDiagram,
    MultibodyStartContext,
    PointOutput,
)
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.multibody_systems import (
    ACROBOT_URL,
    CART_POLE_URL,
    LoadChain,
    LoadPlant,
    LqrReplay,
    Problem,
)
from tests.systems import CartPole, CartPoleParams

CART_REF = Cycloidal(0.0, 2.0, [0.0], [0.5])


def CartPoleProblem():
    return Problem(lambda: LoadPlant(CART_POLE_URL), ["CartSlider"], {"PolePin": np.pi})


def MatrixGainDiagram():
    """The issue's set-up: the SDF cart-pole with a MatrixGain of the state as the output."""
    plant = LoadPlant(CART_POLE_URL)
    b = DiagramBuilder()
    p = b.AddSystem(plant)
    g = b.AddSystem(MatrixGain(np.array([[1.0, 0.0, 0.0, 0.0]])))
    b.Connect(p.get_state_output_port(), g.get_input_port())
    b.ExportInput(p.get_actuation_input_port(), "u")
    b.ExportOutput(g.get_output_port(), "y")
    d = b.Build()
    ctx = d.CreateDefaultContext()
    p.SetPositions(p.GetMyMutableContextFromRoot(ctx), [0.0, np.pi])
    d.get_input_port(0).FixValue(ctx, [0.0])
    return d, p, ctx


def test_per_sample_evaluation_of_a_caching_system_sees_every_input():
    # MultibodyPlant caches what depends on its input: every sample must get its own value
    d, plant, ctx = MatrixGainDiagram()
    u_port, y_port = SelectPorts(d)
    rng = np.random.default_rng(3)
    x = np.array([0.0, np.pi, 0.0, 0.0])[:, None] + 0.1 * rng.standard_normal((4, 5))
    u = rng.standard_normal((1, 5))
    got = DrakeEvaluator(d, ctx, u_port, y_port).PerSampleDerivatives(x, u)
    pc = plant.CreateDefaultContext()
    for k in range(5):  # one fresh context per sample: Drake's own answer
        plant.SetPositionsAndVelocities(pc, x[:, k])
        plant.get_actuation_input_port().FixValue(pc, u[:, k])
        np.testing.assert_allclose(got[:, k], plant.EvalTimeDerivatives(pc).CopyToVector(),
                                   rtol=0, atol=1e-12)
    # and the per-sample AutoDiff linearization (the generic path), against central differences
    lin = _SystemLinearizer(d, ctx, u_port, y_port, x[:, 0], u[:, 0], "none")
    F, A, G = lin.Linearize(x, u, True)
    np.testing.assert_allclose(F, got, atol=1e-12)
    ev = DrakeEvaluator(d, ctx, u_port, y_port)
    h = 1e-6
    G_fd = (ev.PerSampleDerivatives(x, u + h) - ev.PerSampleDerivatives(x, u - h)) / (2 * h)
    np.testing.assert_allclose(G[:, :, 0].T, G_fd, atol=1e-8)
    assert np.ptp(G[:, 3, 0]) > 1e-3  # the input gain depends on the state: not a stale sample


def test_the_issue_matrix_gain_diagram_is_inverted_on_the_fast_path():
    d, _, ctx = MatrixGainDiagram()
    for method in ("sweep", "min_energy"):
        r = dsi.ComputeStableInverse(d, CART_REF, context=ctx, method=method)
        assert r.info["fast_path"] == "symbolic"
        assert r.residual < 1e-9 and r.info["output_residual"] < 1e-12
    assert dsi.ComputeStableInverse(d, CART_REF, context=ctx).method == "sweep"  # auto


def test_mbp_fast_path_matches_a_hand_written_cart_pole():
    # the SDF cart-pole is a point mass 1 kg at 0.5 m on a 10 kg cart without friction; the
    # hand-written model of tests.systems (theta from upright) is an independent implementation
    d, _, ctx = CartPoleProblem()
    hand = CartPole(CartPoleParams(mc=10.0, mp=1.0, l=0.5, L=0.0, bc=0.0))
    kw = dict(method="sweep", window=(-4.5, 6.5), time_step=5e-3)
    a = dsi.ComputeStableInverse(d, CART_REF, context=ctx, **kw)
    b = dsi.ComputeStableInverse(hand, CART_REF, **kw)
    assert a.info["reference_dynamics"] == "mechanical" and b.info["reference_dynamics"] == "system"
    t = np.linspace(-4.5, 6.5, 2001)
    ua, ub = a.u_d.vector_values(t), b.u_d.vector_values(t)
    assert np.abs(ua - ub).max() < 1e-9 * np.abs(ub).max()
    xa = a.x_d.vector_values(t)
    xb = b.x_d.vector_values(t)
    xb[1], xb[3] = np.pi - xb[1], -xb[3]  # the SDF's angle: from hanging down, the other way
    assert np.abs(xa - xb).max() < 1e-9


def test_cart_pole_sdf_lqr_replay():
    d, _, ctx = CartPoleProblem()
    r = dsi.ComputeStableInverse(d, CART_REF, context=ctx)
    assert (r.method, r.info["reference_dynamics"], r.info["fast_path"]) == (
        "sweep", "mechanical", "symbolic")
    err, _ = LqrReplay(CartPoleProblem, r)
    assert err < 1e-6  # runge_kutta3 at 1e-6; measured 1.4e-8 m


def AcrobotProblem():
    return Problem(lambda: LoadPlant(ACROBOT_URL), ["shoulder"], {"shoulder": np.pi})


def test_acrobot_urdf_lqr_replay_and_methods_agree():
    # the URDF has a massless base (Drake's symbolic algorithms divide by the mass) and joint
    # damping (in the force elements)
    d, _, ctx = AcrobotProblem()
    ref = Cycloidal(0.0, 2.0, [np.pi], [np.pi + 0.3])
    a = dsi.ComputeStableInverse(d, ref, context=ctx, method="sweep")
    b = dsi.ComputeStableInverse(d, ref, context=ctx, method="min_energy")
    assert a.info["fast_path"] == "symbolic" == b.info["fast_path"]
    t = np.linspace(max(a.window[0], b.window[0]), min(a.window[1], b.window[1]), 2001)
    assert np.abs(a.u_d.vector_values(t) - b.u_d.vector_values(t)).max() < 1e-6 * np.abs(
        a.u_d.vector_values(t)).max()
    err, _ = LqrReplay(AcrobotProblem, a)
    assert err < 1e-6  # measured 1.2e-7 rad


def ChainProblem():
    # three links, upright, the first joint passive: underactuated, two outputs
    return Problem(LoadChain, ["joint1", "joint2"], {"joint0": np.pi})


def test_three_link_chain_lqr_replay():
    d, _, ctx = ChainProblem()
    ref = Cycloidal(0.0, 2.0, [0.0, 0.0], [0.2, -0.1])
    r = dsi.ComputeStableInverse(d, ref, context=ctx)
    assert r.zero_dynamics.relative_degree == (2, 2) and r.zero_dynamics.num_unstable == 1
    assert r.info["fast_path"] == "symbolic"
    err, _ = LqrReplay(ChainProblem, r)
    assert err < 1e-6  # measured 9.1e-8 rad


def test_input_through_a_gain_is_identified():
    # B is identified from the linearization: a gain of 2 in front of the actuation halves u_d
    plant = LoadPlant(CART_POLE_URL)
    b = DiagramBuilder()
    p = b.AddSystem(plant)
    g = b.AddSystem(Gain(2.0, 1))
    b.Connect(g.get_output_port(), p.get_actuation_input_port())
    b.ExportInput(g.get_input_port(), "u")
    b.ExportOutput(p.get_state_output_port(), "state")
    b.ExportOutput(MatrixGainOutput(b, p), "y")
    d = b.Build()
    ctx = d.CreateDefaultContext()
    p.SetPositions(p.GetMyMutableContextFromRoot(ctx), [0.0, np.pi])
    d.GetInputPort("u").FixValue(ctx, [0.0])
    kw = dict(method="sweep", window=(-4.5, 6.5), time_step=1e-2)
    half = dsi.ComputeStableInverse(d, CART_REF, context=ctx, **kw)
    d, _, ctx = CartPoleProblem()
    full = dsi.ComputeStableInverse(d, CART_REF, context=ctx, **kw)
    assert half.info["fast_path"] == "symbolic"
    np.testing.assert_allclose(2.0 * half.u_samples, full.u_samples, atol=1e-9)


def MatrixGainOutput(builder, plant):
    g = builder.AddSystem(MatrixGain(np.array([[1.0, 0.0, 0.0, 0.0]])))
    builder.Connect(plant.get_state_output_port(), g.get_input_port())
    return g.get_output_port()


def test_output_helper_ports_values_and_scalar_types():
    plant = LoadPlant(ACROBOT_URL)
    d = MakeMultibodyInversionDiagram(
        plant, [JointOutput("elbow"), PointOutput("lower_link", "z", (0.0, 0.0, -1.0))])
    assert [d.get_input_port(i).get_name() for i in range(d.num_input_ports())] == ["actuation"]
    assert d.GetOutputPort("y").size() == 2 and d.GetOutputPort("state").size() == 4
    ctx = d.CreateDefaultContext()
    q = np.array([0.4, -0.7])
    pc = plant.GetMyMutableContextFromRoot(ctx)
    plant.SetPositions(pc, q)
    y = d.GetOutputPort("y").Eval(ctx)
    p_tip = plant.CalcPointsPositions(pc, plant.GetFrameByName("lower_link"),
                                      np.array([[0.0], [0.0], [-1.0]]), plant.world_frame())
    assert y[0] == q[1] and y[1] == pytest.approx(p_tip[2, 0], abs=1e-14)
    # the closed form (upper link 1 m, the point 1 m down the lower link): z = -cos(q1) -
    # cos(q1 + q2)
    assert y[1] == pytest.approx(-np.cos(q[0]) - np.cos(q[0] + q[1]), abs=1e-12)
    d.ToAutoDiffXd()
    sym = d.ToSymbolic()
    assert sym.GetOutputPort("y").size() == 2
    with pytest.raises(ValueError, match="no joint named 'wrist'"):
        MakeMultibodyInversionDiagram(LoadPlant(ACROBOT_URL), ["wrist"])
    with pytest.raises(ValueError, match="axis"):
        MakeMultibodyInversionDiagram(LoadPlant(ACROBOT_URL), [PointOutput("lower_link", "w")])


def test_joint_outputs_are_the_positions_in_every_scalar_type():
    """Joint outputs only (in the order given, not the plant's) are the entries of ``q`` bit for
    bit, with unit gradients in AutoDiffXd and the state variables themselves in Expression:
    through the Diagram's Selector and through an added MultibodyOutput alike; neither reads
    the actuation."""
    from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
    from pydrake.symbolic import Expression, MakeVectorVariable
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Selector

    from drake_stableinv.multibody import AddMultibodyOutput, MultibodyOutput

    outputs = ["elbow", JointOutput("shoulder")]
    plant = LoadPlant(ACROBOT_URL)
    made = MakeMultibodyInversionDiagram(plant, outputs)
    assert isinstance(made.GetSubsystemByName("outputs"), Selector)
    other = LoadPlant(ACROBOT_URL)
    builder = DiagramBuilder()
    builder.AddSystem(other)
    out = AddMultibodyOutput(builder, other, outputs)
    builder.ExportOutput(out.get_output_port(0), "y")
    builder.ExportInput(other.get_actuation_input_port(), "actuation")
    added = builder.Build()
    assert isinstance(out, MultibodyOutput)
    rows = [plant.GetJointByName("elbow").position_start(),
            plant.GetJointByName("shoulder").position_start()]
    x = np.array([0.4, -0.7, 1.3, -2.1])
    xs = MakeVectorVariable(4, "x")
    for d in (made, added):
        assert d.GetOutputPort("y").size() == 2
        assert not d.HasDirectFeedthrough(d.GetInputPort("actuation").get_index(),
                                          d.GetOutputPort("y").get_index())
        ctx = d.CreateDefaultContext()
        ctx.SetContinuousState(x)
        np.testing.assert_array_equal(d.GetOutputPort("y").Eval(ctx), x[rows])
        ad = d.ToAutoDiffXd()
        actx = ad.CreateDefaultContext()
        actx.SetContinuousState(InitializeAutoDiff(x).ravel())
        y = ad.GetOutputPort("y").Eval(actx)
        np.testing.assert_array_equal(ExtractValue(y).ravel(), x[rows])
        np.testing.assert_array_equal(ExtractGradient(y), np.eye(4)[rows])
        sym = d.ToSymbolic()
        sctx = sym.CreateDefaultContext()
        sctx.SetContinuousState(np.array([Expression(v) for v in xs]))
        y = sym.GetOutputPort("y").Eval(sctx)
        assert [str(e) for e in y] == [str(xs[j]) for j in rows]


def test_start_context_holds_the_configuration():
    plant = LoadChain(actuated=(0, 1, 2))
    d = MakeMultibodyInversionDiagram(plant, ["joint0", "joint1", "joint2"])
    q = np.array([0.3, -0.2, 0.5])
    ctx = MultibodyStartContext(d, plant, q)
    pc = plant.GetMyContextFromRoot(ctx)
    u = d.GetInputPort("actuation").Eval(ctx)
    # gravity compensation (plus nothing else at rest): B u = -tau_g
    np.testing.assert_allclose(u, -plant.CalcGravityGeneralizedForces(pc), atol=1e-12)
    assert np.abs(d.EvalTimeDerivatives(ctx).CopyToVector()).max() < 1e-12
    # an underactuated chain cannot hold a tilted configuration
    plant = LoadChain()
    d = MakeMultibodyInversionDiagram(plant, ["joint1", "joint2"])
    with pytest.raises(ValueError, match="cannot be held"):
        MultibodyStartContext(d, plant, [0.3, 0.0, 0.0])
    with pytest.raises(ValueError, match="n_q = 3"):
        MultibodyStartContext(d, plant, [0.3, 0.0])


def test_discrete_plant_and_quaternions_are_refused():
    plant = MultibodyPlant(1e-3)
    Parser(plant).AddModelsFromUrl(CART_POLE_URL)
    plant.Finalize()
    with pytest.raises(ValueError, match="time_step=0"):
        MakeMultibodyInversionDiagram(plant, ["CartSlider"])
    b = DiagramBuilder()
    p = b.AddSystem(plant)
    b.ExportInput(p.get_actuation_input_port(), "u")
    b.ExportOutput(MatrixGainOutput(b, p), "y")
    d = b.Build()
    with pytest.raises(ValueError, match="time_step=0"):
        dsi.AnalyzeZeroDynamics(d)
    free = MultibodyPlant(0.0)
    free.AddRigidBody("box", SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.2, 0.3))
    free.Finalize()  # a free body: a quaternion floating joint
    with pytest.raises(ValueError, match="n_q = 7"):
        MakeMultibodyInversionDiagram(free, [PointOutput("box", "x")])
    with pytest.raises(ValueError, match="quaternion"):
        dsi.AnalyzeZeroDynamics(free, None, "actuation", "state")


def test_the_multibody_check_is_kept_only_for_a_final_structure(monkeypatch):
    """``ComputeStableInverse`` refuses a discrete plant on every call (the refusal is not kept);
    a system that passed, once its plants are finalized, is not checked again; a plant still
    being built is checked on every call (and fails there until it is finalized)."""
    from drake_stableinv.inversion import api

    plant = MultibodyPlant(1e-3)
    Parser(plant).AddModelsFromUrl(CART_POLE_URL)
    plant.Finalize()
    b = DiagramBuilder()
    p = b.AddSystem(plant)
    b.ExportInput(p.get_actuation_input_port(), "u")
    b.ExportOutput(MatrixGainOutput(b, p), "y")
    d = b.Build()
    ref = Cycloidal(0.0, 1.0, [0.0], [0.1])
    for _ in range(2):
        with pytest.raises(ValueError, match="time_step=0"):
            dsi.ComputeStableInverse(d, ref)
    calls = []
    check = api.CheckMultibodyPlants
    monkeypatch.setattr(api, "CheckMultibodyPlants", lambda s: calls.append(s) or check(s))
    good = LoadPlant(CART_POLE_URL)
    for _ in range(3):
        api._CheckMultibody(good)
    assert calls == [good]
    building = MultibodyPlant(0.0)
    Parser(building).AddModelsFromUrl(CART_POLE_URL)
    for _ in range(2):  # (Drake refuses to count its positions yet)
        with pytest.raises(RuntimeError, match="Finalize"):
            api._CheckMultibody(building)
    assert calls == [good, building, building]
    building.Finalize()
    for _ in range(2):
        api._CheckMultibody(building)
    assert calls == [good, building, building, building]


def test_unconnected_abstract_ports_are_left_alone_or_named():
    # a bare plant: its geometry_query (abstract) input is not needed for its dynamics
    plant = LoadPlant(CART_POLE_URL)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, [0.0, np.pi])
    with pytest.raises(dsi.RelativeDegreeError, match="as many inputs as outputs"):
        dsi.AnalyzeZeroDynamics(plant, ctx, "actuation", "state")  # not a TypeError
    # nor when it is registered with a SceneGraph (no contact geometry)
    b = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(b, 0.0)
    Parser(plant).AddModelsFromUrl(CART_POLE_URL)
    plant.Finalize()
    b.Build()
    with pytest.raises(dsi.RelativeDegreeError, match="as many inputs as outputs"):
        dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext(), "actuation", "state")
    # a system whose dynamics needs an unconnected abstract input: the port is named
    with pytest.raises(ValueError, match="abstract input port 'table'"):
        dsi.AnalyzeZeroDynamics(AbstractInputPlant(), None, "u", "y")


@TemplateSystem.define("AbstractInputPlant_")
def AbstractInputPlant_(T):
    class Impl(LeafSystem_[T]):
        """xdot = -x + u * table, table an abstract (float) input."""

        def _construct(self, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.DeclareContinuousState(1)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareAbstractInputPort("table", AbstractValue.Make(1.0))
            self.DeclareStateOutputPort("y", ContinuousStateIndex(0))

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            gain = self.get_input_port(1).Eval(context)
            u = self.get_input_port(0).Eval(context)
            derivatives.get_mutable_vector().SetFromVector(-x + gain * u)

    return Impl


AbstractInputPlant = AbstractInputPlant_[None]


def test_gravity_compensation_helper_matches_inverse_dynamics():
    plant = LoadPlant(ACROBOT_URL)
    d = MakeMultibodyInversionDiagram(plant, ["shoulder"])
    ctx = MultibodyStartContext(d, plant, {"shoulder": np.pi})
    pc = plant.GetMyContextFromRoot(ctx)
    forces = MultibodyForces_[float](plant)
    plant.CalcForceElementsContribution(pc, forces)
    assert np.abs(plant.CalcInverseDynamics(pc, np.zeros(2), forces)).max() < 1e-12
    assert d.GetInputPort("actuation").Eval(ctx)[0] == pytest.approx(0.0, abs=1e-12)
