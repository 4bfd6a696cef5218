"""Approach I and Approach II of thesis Sec. 4.1 (Fig. 4.1) for any plant and any feedback gamma
given as a Drake system (drake_stableinv.control.approaches): structure of the stabilized plant,
the feedback factory's checks, the inverse of the stabilized system against (4.3), and the same
closed-loop trajectory from both approaches (1e-8) on the two-link arm (linear inverse of the
stabilized *diagram*; nonlinear sweep with a nonlinear gamma) and on the flexible-joint robot."""

import numpy as np
import pytest
import scipy.signal
from pydrake.systems.controllers import PidController
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.primitives import LinearSystem, MatrixGain
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_stableinv.chapters import ch5 as ch5
from drake_stableinv.chapters import ch6 as ch6
from drake_stableinv.control.approaches import (
    CloneSystem,
    ComputeApproachIInverse,
    EvalFeedback,
    MakeApproachIDiagram,
    MakeApproachIIDiagram,
    MakeLinearPlant,
    MakeStabilizedPlant,
    PdFeedback,
    PdGains,
    _FeedbackFactory,
    _FeedbackGain,
)
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.inversion.analysis import LinearizeAt
from drake_stableinv.robots.flexible_arm import FlexibleArm, LinearizeAtRest, TwoLinkParams
from drake_stableinv.robots.flexible_joint import FlexibleJointParams, FlexibleJointPlant, ThesisReference
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal

ARM = TwoLinkParams().ToArmParams()
N_Q = ARM.num_positions
REF = ch6.DefaultReference()
X_REST = ch6.RestState(ARM, REF.y0)
GAINS = ch6.TwoLinkGains().PdGains(N_Q)  # (6.70): Kp = Kd = diag(0.5, 0.375) on theta
K = GAINS.StateGain()


def StartContext(plant):
    return ch6.MakeStartContext(plant, REF.y0)


@TemplateSystem.define("CubicPd_")
def CubicPd_(T):
    """A nonlinear static feedback ``gamma(x) = -K x - c (S q)^3`` (scalar-generic)."""

    class Impl(LeafSystem_[T]):
        def _construct(self, K=None, c=0.0, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self._K = np.asarray(K, dtype=float)
            self._c = float(c)
            self.DeclareVectorInputPort("x", self._K.shape[1])
            self.DeclareVectorOutputPort("gamma", self._K.shape[0], self._Calc)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._K, other._c, converter=converter)

        def _Calc(self, context, output):
            x = self.get_input_port(0).Eval(context)
            m, n = self._K.shape
            out = []  # element-wise (numpy matmul on symbolic Expressions warns)
            for i in range(m):
                acc = -self._c * x[i] * x[i] * x[i]
                for j in range(n):
                    if self._K[i, j] != 0.0:
                        acc = acc - float(self._K[i, j]) * x[j]
                out.append(acc)
            output.SetFromVector(np.array(out))

    return Impl


CubicPd = CubicPd_[None]


def Simulate(td, start, end, x0, *, accuracy, integrator="runge_kutta3"):
    return SimulateDiagram(td.diagram, td.loggers, start_time=start, end_time=end,
                           initial_state=x0, integrator=integrator, accuracy=accuracy)


def MaxDiff(a, b, key):
    assert a.data[key].shape == b.data[key].shape
    return float(np.max(np.abs(a.data[key] - b.data[key])))


# ------------------------------------------------------------------------------------------
# structure and checks
# ------------------------------------------------------------------------------------------


def test_stabilized_plant_ports_state_and_linearization():
    plant = FlexibleArm(ARM)
    stab = MakeStabilizedPlant(plant, GAINS)
    assert stab.get_name() == "stabilized_plant"
    assert stab.num_input_ports() == 1 and stab.get_input_port(0).get_name() == "nu"
    assert stab.GetInputPort("nu").size() == 2
    assert stab.GetOutputPort("y").size() == 2 and stab.GetOutputPort("state").size() == 2 * N_Q
    assert stab.CreateDefaultContext().num_continuous_states() == 2 * N_Q
    # the given plant was cloned, not used: it can still go into another diagram
    other = FlexibleArm(ARM)
    MakeApproachIIDiagram(plant, GAINS, ComputeStableInverse(
        other, REF, context=StartContext(other), method="linear", tolerance=1e-4))
    # (4.1): the linearization at rest is A - B K (gamma = -K x)
    ctx = stab.CreateDefaultContext()
    stab.GetSubsystemByName("plant").GetMyMutableContextFromRoot(ctx).SetContinuousState(X_REST)
    stab.GetInputPort("nu").FixValue(ctx, K @ X_REST)  # nu_eq = u_eq - gamma(x_eq), u_eq = 0
    lin = LinearizeAt(stab, ctx, stab.GetInputPort("nu"), stab.GetOutputPort("y"))
    A, B, _ = LinearizeAtRest(ARM, X_REST[:N_Q])
    np.testing.assert_allclose(lin.A, A - B @ K, atol=1e-9 * np.abs(A).max())
    np.testing.assert_allclose(lin.B, B, atol=1e-12)
    assert np.max(np.abs(lin.f0)) < 1e-12  # an equilibrium


def test_feedback_factory_and_evaluation():
    n, m = 2 * N_Q, 2
    make = _FeedbackFactory(GAINS, n, m)
    a, b = make(), make()
    assert a is not b and isinstance(a, MatrixGain) and a.get_name() == "gamma"
    np.testing.assert_array_equal(_FeedbackGain(GAINS), K)
    np.testing.assert_array_equal(_FeedbackGain(K), K)
    assert _FeedbackGain(PdFeedback(K)) is None
    rng = np.random.default_rng(4)
    x = rng.standard_normal((n, 5))
    np.testing.assert_allclose(EvalFeedback(GAINS, x), -K @ x, rtol=1e-15)
    np.testing.assert_allclose(EvalFeedback(PdFeedback(K), x), -K @ x, rtol=1e-14)
    np.testing.assert_allclose(EvalFeedback(GAINS, x[:, 0]), -K @ x[:, 0], rtol=1e-15)
    cubic = CubicPd(K, 0.1)
    clone = _FeedbackFactory(cubic, n, m)()
    assert clone is not cubic
    np.testing.assert_allclose(EvalFeedback(clone, x), -K @ x - 0.1 * x[:2] ** 3, rtol=1e-14)
    with pytest.raises(ValueError, match="state gain must be"):
        _FeedbackFactory(np.ones((2, 3)), n, m)
    with pytest.raises(ValueError, match="one input"):  # estimated and desired state
        _FeedbackFactory(lambda: PidController(np.ones(1), np.zeros(1), np.ones(1)), 2, 1)()
    with pytest.raises(ValueError, match="static"):  # a dynamic controller is not gamma(x)
        _FeedbackFactory(lambda: LinearSystem([[-1.0]], [[1.0, 0.0]], [[1.0]], [[0.0, 0.0]]),
                        2, 1)()
    with pytest.raises(ValueError, match="state size"):
        _FeedbackFactory(MatrixGain(np.ones((2, 3))), n, m)()
    with pytest.raises(ValueError, match="not a System"):
        _FeedbackFactory(lambda: 3.0, n, m)()
    with pytest.raises(ValueError, match="finite"):
        _FeedbackGain(np.array([[np.nan]]))


def test_clone_keeps_ports_and_parameters():
    plant = FlexibleArm(ARM)
    clone = CloneSystem(plant)
    assert clone is not plant and clone.params() == ARM
    assert [clone.get_output_port(i).get_name() for i in range(2)] == ["state", "y"]
    assert clone.get_input_port(0).get_name() == "u"
    g = CloneSystem(MatrixGain(np.eye(2)))
    assert isinstance(g, MatrixGain)


def test_builder_errors():
    plant = FlexibleArm(ARM)
    inv = ComputeStableInverse(plant, REF, context=StartContext(plant), method="linear",
                               tolerance=1e-4)
    with pytest.raises(ValueError, match="stabilized system"):
        MakeApproachIDiagram(FlexibleArm(ARM), GAINS, inv)
    inv_I = ComputeApproachIInverse(plant, GAINS, REF, context=StartContext(plant),
                                    tolerance=1e-4)
    with pytest.raises(ValueError, match="inverse of the plant"):
        MakeApproachIIDiagram(FlexibleArm(ARM), GAINS, inv_I)
    with pytest.raises(ValueError, match="full-state output"):
        MakeApproachIIDiagram(FlexibleArm(ARM), GAINS, inv, state_port="x")


# ------------------------------------------------------------------------------------------
# the same closed loop
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def two_link_linear():
    plant = FlexibleArm(ARM)
    ctx = StartContext(plant)
    inv_II = ComputeStableInverse(plant, REF, context=ctx, method="linear", tolerance=1e-6)
    inv_I = ComputeApproachIInverse(plant, GAINS, REF, context=ctx, method="linear",
                                    tolerance=1e-6)
    return inv_I, inv_II


def test_inverse_of_stabilized_system_satisfies_4_3(two_link_linear):
    """(x_d, nu_d) of the stabilized diagram is (x_d, u_d - gamma(x_d)) of the plant."""
    inv_I, inv_II = two_link_linear
    assert inv_I.info["approach"] == "I" and inv_I.method == "linear"
    np.testing.assert_allclose(inv_I.window, inv_II.window, atol=1e-9)
    t = np.linspace(max(inv_I.window[0], inv_II.window[0]), min(inv_I.window[1],
                                                              inv_II.window[1]), 4001)
    x_I, x_II = inv_I.x_d.vector_values(t), inv_II.x_d.vector_values(t)
    assert np.max(np.abs(x_I - x_II)) < 1e-9 * np.max(np.abs(x_II))
    nu = inv_II.u_d.vector_values(t) + K @ x_II  # (4.3)
    assert np.max(np.abs(inv_I.u_d.vector_values(t) - nu)) < 1e-9 * np.max(np.abs(nu))


def test_approaches_I_and_II_same_trajectory_two_link_linear(two_link_linear):
    inv_I, inv_II = two_link_linear
    start, end = 0.0, 3.5
    log_I = Simulate(MakeApproachIDiagram(FlexibleArm(ARM), GAINS, inv_I, log_period=5e-3),
                     start, end, X_REST, accuracy=1e-6)
    log_II = Simulate(MakeApproachIIDiagram(FlexibleArm(ARM), GAINS, inv_II, log_period=5e-3),
                      start, end, X_REST, accuracy=1e-6)
    assert MaxDiff(log_I, log_II, "y") < 1e-8
    assert MaxDiff(log_I, log_II, "x") < 1e-8
    assert MaxDiff(log_I, log_II, "u") < 1e-8
    # and the chapter's special case (Fig. 6.5), the same loop
    td = ch6.MakeTrackingDiagram(FlexibleArm(ARM), inv_II, ch6.TwoLinkGains(), log_period=5e-3)
    log_t = Simulate(td, start, end, X_REST, accuracy=1e-6)
    assert MaxDiff(log_t, log_II, "y") < 1e-8
    # the linear inverse on the nonlinear arm: a real tracking error, the same in both
    err = MaxTrackingError(log_I.times, log_I.data["y"], REF, start)
    assert 0.01 < max(err) < 0.3


def test_approaches_I_and_II_same_trajectory_two_link_sweep_nonlinear_gamma():
    """Nonlinear gamma (PD + cubic term) as a Drake system; nonlinear inverse (sweep)."""
    plant = FlexibleArm(ARM)
    ctx = StartContext(plant)
    gamma = CubicPd(K, 0.2)
    # the uniform grid: nu_d = u_d - gamma(x_d) of Approach I is a cubic Hermite on the knots
    # of u_d, as dense as the experiment's (an error-controlled grid at 1e-6 is coarser)
    inv_II = ComputeStableInverse(plant, REF, context=ctx, method="sweep", tolerance=1e-6,
                                  output_port_index="y", mesh="uniform")
    inv_I = ComputeApproachIInverse(plant, gamma, REF, context=ctx, method="sweep",
                                    tolerance=1e-6, output_port="y", mesh="uniform")
    assert inv_I.info["approach"] == "I" and inv_I.info["plant_u_d"] is not None
    t = inv_II.times
    nu = inv_II.u_d.vector_values(t) - EvalFeedback(gamma, inv_II.x_d.vector_values(t))
    assert np.max(np.abs(inv_I.u_d.vector_values(t) - nu)) < 1e-8 * np.max(np.abs(nu))
    start, end = 0.0, 3.5
    log_I = Simulate(MakeApproachIDiagram(FlexibleArm(ARM), gamma, inv_I, output_port="y",
                                          log_period=5e-3), start, end, X_REST, accuracy=1e-6)
    log_II = Simulate(MakeApproachIIDiagram(FlexibleArm(ARM), gamma, inv_II,
                                            output_port="y", log_period=5e-3),
                      start, end, X_REST, accuracy=1e-6)
    assert MaxDiff(log_I, log_II, "y") < 1e-8
    assert MaxDiff(log_I, log_II, "x") < 1e-8
    # the nonlinear inverse tracks (truncation at T = 1 s only, DESIGN / issue 5: ~1e-3 rad)
    err = MaxTrackingError(log_I.times, log_I.data["y"], REF, start)
    assert max(err) < 3e-3


def test_approaches_I_and_II_same_trajectory_flexible_joint():
    """Ch. 5 robot, PD (5.41) on theta_r - theta_p, the stiff loop integrated with radau3."""
    params = FlexibleJointParams()
    plant = FlexibleJointPlant(params)
    ctx = ch5.MakeStartContext(plant, 0.0)
    ref = ThesisReference()
    pd = ch5.FlexibleJointGains().PdGains()
    inv_II = ComputeStableInverse(plant, ref, context=ctx, method="sweep", output_port_index="y")
    inv_I = ComputeApproachIInverse(plant, pd, ref, context=ctx, method="sweep", output_port="y")
    start, end = ch5.DEFAULT_START_TIME, ref.tf + 0.5
    x0 = ch5.RestState(0.0)
    log_I = Simulate(MakeApproachIDiagram(FlexibleJointPlant(params), pd, inv_I, output_port="y"),
                     start, end, x0, accuracy=1e-6, integrator="radau3")
    log_II = Simulate(MakeApproachIIDiagram(FlexibleJointPlant(params), pd, inv_II,
                                            output_port="y"),
                      start, end, x0, accuracy=1e-6, integrator="radau3")
    assert MaxDiff(log_I, log_II, "y") < 1e-8
    assert MaxDiff(log_I, log_II, "x") < 1e-8
    # DESIGN.md: 1.805e-3 rad from rest at 0.5 s (the move ends at 2 s; the max is inside it)
    err = MaxTrackingError(log_II.times, log_II.data["y"], ref, start)
    assert err[0] == pytest.approx(1.805e-3, rel=0.01)


def test_pd_gains_helper_matches_state_gain():
    g = PdGains(S=np.eye(2), Kp=np.diag([2.0, 3.0]), Kd=np.diag([0.5, 0.25]))
    sys_ = PdFeedback(g)
    np.testing.assert_array_equal(sys_.D(), -g.StateGain())


def test_linear_plant_and_approach_I_by_min_energy():
    """MakeLinearPlant (Drake's LinearSystem with ports u, y, state) and the min_energy branch of
    ComputeApproachIInverse (the method's pre-stabilizing feedback) against the exact linear
    inverse of the stabilized diagram, on a non-minimum-phase LTI plant (zeros 1.5, 4, -2)."""
    num = np.real(np.poly([1.5, 4.0, -2.0]))
    den = np.real(np.poly([-1.0, -2.5, -1.0 + 2.0j, -1.0 - 2.0j, -3.0]))
    A, B, C, _ = scipy.signal.tf2ss(num * den[-1] / num[-1], den)
    lti = MakeLinearPlant(A, B, C)
    assert [lti.get_output_port(i).get_name() for i in range(2)] == ["y", "state"]
    assert lti.get_input_port(0).get_name() == "u"
    ctx = lti.CreateDefaultContext()
    lti.GetInputPort("u").FixValue(ctx, [0.0])
    ctx.SetContinuousState(np.arange(5.0))
    np.testing.assert_allclose(lti.GetOutputPort("state").Eval(ctx), np.arange(5.0))
    np.testing.assert_allclose(lti.GetOutputPort("y").Eval(ctx), C @ np.arange(5.0))
    ctx.SetContinuousState(np.zeros(5))
    K_lti = scipy.signal.place_poles(A, B, [-2.0, -3.0, -4.0, -5.0, -6.0]).gain_matrix
    ref = Cycloidal(0.0, 2.0, [0.0], [1.0])
    me = ComputeApproachIInverse(lti, K_lti, ref, context=ctx, method="min_energy",
                                 tolerance=1e-6)
    lin = ComputeApproachIInverse(lti, K_lti, ref, context=ctx, method="linear", tolerance=1e-6)
    assert me.info["approach"] == lin.info["approach"] == "I"
    t = np.linspace(-5.0, 5.0, 1001)
    nu = lin.u_d.vector_values(t)
    assert np.max(np.abs(me.u_d.vector_values(t) - nu)) < 1e-6 * np.max(np.abs(nu))
    # nu_d = u_d - gamma(x_d) (4.3) with the plant's u_d the method returned
    np.testing.assert_allclose(me.u_d.vector_values(t),
                               me.info["plant_u_d"].vector_values(t)
                               + K_lti @ me.x_d.vector_values(t), atol=1e-9)
    with pytest.raises(ValueError, match="inconsistent shapes"):
        MakeLinearPlant(A, B, np.ones((1, 3)))
