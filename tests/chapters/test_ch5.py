"""Thesis Chapter 5 end to end: zero dynamics (Table 5.2), the stable inverse of (5.34), the
Approach II tracking diagram with the PD law (5.40)-(5.41), the causal inverse's divergence and the
Fig. 5.3 comparator (drake_stableinv.chapters.ch5,
drake_stableinv.baselines.io_linearization)."""

import dataclasses

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.systems.primitives import MatrixGain, TrajectorySource

from drake_stableinv.baselines.io_linearization import (
    IoLinearizationGains,
    MakeIoLinearizationDiagram,
    ReducedModelAccelerations,
    ReducedModelIoLinearization,
    ReducedModelIoLinearization_,
    ReducedModelOutputDerivatives,
    ReducedModelState,
)
from drake_stableinv.chapters.ch5 import (
    CausalInverse,
    ClosedLoopEigenvalues,
    FlexibleJointGains,
    GrowthRate,
    MakeDesiredRelativeRotorTrajectory,
    MakeStartContext,
    MakeTrackingDiagram,
    RestState,
)
from drake_stableinv.control.approaches import MakeApproachIIDiagram
from drake_stableinv.inversion import AnalyzeZeroDynamics, ComputeStableInverse
from drake_stableinv.robots.flexible_joint import FlexibleJointParams, FlexibleJointPlant, ThesisReference
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal, MakeReferenceDerivativeTrajectory

# Table 5.2 as printed (two decimals), im > 0.
TABLE_5_2 = [(-1.40, 22.76), (-1.41, 22.82), (6.12, 29.84), (-9.91, 27.47)]
THESIS_ERROR_FROM_REST = 1.805e-3  # DESIGN.md Sec. 4, Ch. 5 [rad]

@pytest.fixture(scope="module")
def plant():
    return FlexibleJointPlant()


@pytest.fixture(scope="module")
def ref():
    return ThesisReference()


@pytest.fixture(scope="module")
def linear_inverse(plant, ref):
    return ComputeStableInverse(plant, ref, output_port_index="y", method="linear")


@pytest.fixture(scope="module")
def sweep_inverse(plant, ref):
    return ComputeStableInverse(plant, ref, output_port_index="y", method="sweep")


def _positive_imag(ev):
    return sorted((round(float(v.real), 2), round(float(v.imag), 2)) for v in ev if v.imag > 0)


# ---------------------------------------------------------------------------------------------
# Zero dynamics and the stable inverse
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("y0", [0.0, 2.0])
def test_zero_dynamics_at_rest_table_5_2(plant, y0):
    # At the start (y = 0) and at the end (y = 2 rad) of the move: the model is invariant under a
    # rotation of the whole robot, so the eigenvalues are the same.
    zd = AnalyzeZeroDynamics(plant, MakeStartContext(plant, y0), output_port_index="y")
    assert zd.relative_degree == (2,)
    assert np.isclose(zd.decoupling_matrix[0, 0], 1.0 / FlexibleJointParams().I_p, rtol=1e-9)
    assert _positive_imag(zd.eigenvalues) == sorted(TABLE_5_2)
    assert (zd.num_stable, zd.num_unstable, zd.is_hyperbolic) == (6, 2, True)


def test_stable_inverse_thesis_numbers(sweep_inverse, ref):
    m = sweep_inverse.Metrics(num_samples=200001)  # ~1e-4 s resolution
    assert abs(m.u_d_peak[0] - 7.440) < 5e-4
    assert abs(m.u_d_l2 - 5.002) < 5e-4
    assert abs(m.preactuation_s[0] - 0.713) < 5e-4
    assert abs(m.postactuation_s[0] - 0.435) < 5e-4
    # y_d has no compact support (0 -> 2 rad); the inverse is at rest at both window ends.
    t_a, t_b = sweep_inverse.window
    assert t_a < ref.t0 - 0.713 and t_b > ref.tf + 0.435
    u_ends = sweep_inverse.u_d.vector_values(np.array([t_a, t_b]))[0]
    assert np.all(np.abs(u_ends) < 1e-6 * m.u_d_peak[0])
    np.testing.assert_allclose(sweep_inverse.x_d.value(t_b).ravel(), RestState(2.0), atol=1e-6)


def test_nonlinear_methods_agree(plant, ref, sweep_inverse):
    other = ComputeStableInverse(plant, ref, output_port_index="y", method="min_energy")
    lo = max(sweep_inverse.window[0], other.window[0])
    hi = min(sweep_inverse.window[1], other.window[1])
    t = np.linspace(lo, hi, 40001)
    du = np.abs(sweep_inverse.u_d.vector_values(t) - other.u_d.vector_values(t)).max()
    dx = np.abs(sweep_inverse.x_d.vector_values(t) - other.x_d.vector_values(t)).max()
    assert du < 1e-6 and dx < 1e-6


def test_linear_inverse_is_close_to_the_thesis_numbers(linear_inverse):
    # The inverse of the linearization (always available) is within 0.05 % of the nonlinear one.
    m = linear_inverse.Metrics()
    assert abs(m.u_d_peak[0] - 7.440) < 5e-3
    assert abs(m.u_d_l2 - 5.002) < 5e-3


# ---------------------------------------------------------------------------------------------
# The tracking diagram (5.40)-(5.41)
# ---------------------------------------------------------------------------------------------


def test_tracking_diagram_structure(plant, linear_inverse):
    gains = FlexibleJointGains()
    td = MakeTrackingDiagram(FlexibleJointPlant(), linear_inverse, gains)
    names = {td.diagram.GetSystems()[i].get_name() for i in range(len(td.diagram.GetSystems()))}
    assert {"plant", "u_d", "z_d", "measurement", "pd", "u"} <= names
    assert isinstance(td.diagram.GetSubsystemByName("u_d"), TrajectorySource)
    assert isinstance(td.diagram.GetSubsystemByName("z_d"), TrajectorySource)
    # The measurement sees theta_r - theta_p and its rate only.
    S = td.diagram.GetSubsystemByName("measurement")
    assert isinstance(S, MatrixGain)
    expected = np.zeros((2, 10))
    expected[0, 3], expected[0, 4], expected[1, 8], expected[1, 9] = 1, -1, 1, -1
    np.testing.assert_array_equal(S.D(), expected)
    np.testing.assert_array_equal(
        td.diagram.GetSubsystemByName("pd").D(), [[-30300.0, -1616.0, 30300.0, 1616.0]]
    )
    assert set(td.loggers) == {"y", "x", "u"}


def test_desired_relative_rotor_trajectory_is_exact(linear_inverse):
    z = MakeDesiredRelativeRotorTrajectory(linear_inverse)
    rng = np.random.default_rng(5)
    t = np.sort(rng.uniform(*linear_inverse.window, 200))
    x = linear_inverse.x_d.vector_values(t)
    np.testing.assert_allclose(z.vector_values(t)[0], x[3] - x[4], atol=1e-14)
    np.testing.assert_allclose(z.vector_values(t)[1], x[8] - x[9], atol=1e-14)


def test_feedback_law_is_5_41(plant, linear_inverse):
    # u = u_d - a_p [(thr - thp) - (thr - thp)_d] - a_d [(thr' - thp') - (thr' - thp')_d], and the
    # same as MakeApproachIIDiagram with PdGains(S = [0 0 0 1 -1], Kp = a_p, Kd = a_d).
    gains = FlexibleJointGains(a_p=123.0, a_d=4.5)
    ours = MakeTrackingDiagram(FlexibleJointPlant(), linear_inverse, gains)
    theirs = MakeApproachIIDiagram(FlexibleJointPlant(), gains.PdGains(), linear_inverse)
    rng = np.random.default_rng(7)
    for _ in range(5):
        t = rng.uniform(0.0, 3.0)
        x = rng.normal(size=10)
        xd = linear_inverse.x_d.value(t).ravel()
        expected = (
            linear_inverse.u_d.value(t)[0, 0]
            - gains.a_p * ((x[3] - x[4]) - (xd[3] - xd[4]))
            - gains.a_d * ((x[8] - x[9]) - (xd[8] - xd[9]))
        )
        for td, adder in ((ours, "u"), (theirs, "u")):
            ctx = td.diagram.CreateDefaultContext()
            ctx.SetTime(t)
            td.diagram.GetSubsystemByName("plant").GetMyMutableContextFromRoot(
                ctx
            ).SetContinuousState(x)
            sys = td.diagram.GetSubsystemByName(adder)
            u = sys.get_output_port().Eval(sys.GetMyContextFromRoot(ctx))[0]
            assert np.isclose(u, expected, rtol=1e-12, atol=1e-9)


def test_closed_loop_linearization_is_stable(plant, linear_inverse):
    gains = FlexibleJointGains()
    td = MakeTrackingDiagram(FlexibleJointPlant(), linear_inverse, gains)
    ev = ClosedLoopEigenvalues(td.diagram, RestState(0.0), linear_inverse.window[0] - 1.0)
    # Independently: A - B K of the plant's linearization and K = [a_p S, a_d S].
    lin = AnalyzeZeroDynamics(plant, MakeStartContext(plant, 0.0), output_port_index="y")
    A, B = lin.linearization.A, lin.linearization.B
    ev_ref = np.linalg.eigvals(A - B @ gains.PdGains().StateGain())
    np.testing.assert_allclose(np.sort_complex(ev), np.sort_complex(ev_ref), rtol=1e-8, atol=1e-8)
    assert ev.size == 10
    assert np.all(ev.real < -0.03)  # slowest: the link on its spring, -0.033 +- 3.65j
    # The stiff rotor-platform mode: -a_d (1/I_r + 1/I_p).
    p = FlexibleJointParams()
    assert np.isclose(ev.real.min(), -gains.a_d * (1 / p.I_r + 1 / p.I_p), rtol=2e-3)
    # Open loop: the rotor and link rotate freely (a zero eigenvalue); the PD law removes it.
    assert np.min(np.abs(np.linalg.eigvals(A))) < 1e-9


def test_small_move_replays_the_linear_inverse(plant):
    # For a 1e-6 rad move the linearization is exact to O(1e-12): started on x_d(0.5) the closed
    # loop replays y_d, which checks every sign and signal of the diagram without the nonlinear
    # engine.  From rest the error is the truncated feedforward's (scales with the move).
    ref = Cycloidal(1.0, 2.0, [0.0], [1e-6])
    inv = ComputeStableInverse(plant, ref, output_port_index="y", method="linear")
    td = MakeTrackingDiagram(FlexibleJointPlant(), inv, FlexibleJointGains())
    x0 = inv.x_d.value(0.5).ravel()
    log = SimulateDiagram(td.diagram, td.loggers, start_time=0.5, end_time=3.0,
                          initial_state=x0, integrator="radau3", accuracy=1e-5)
    err = MaxTrackingError(log.times, log.data["y"], ref, 0.5)[0]
    assert err < 1e-5 * 1e-6
    assert np.allclose(log.times[:3], [0.5, 0.501, 0.502])  # the uniform 1 ms grid
    assert np.isclose(log.times[-1], 3.0)


def test_tracking_thesis_case(plant, ref, sweep_inverse):
    td = MakeTrackingDiagram(FlexibleJointPlant(), sweep_inverse, FlexibleJointGains())
    rest = SimulateDiagram(td.diagram, td.loggers, start_time=0.5, end_time=3.0,
                           initial_state=RestState(0.0), integrator="radau3", accuracy=1e-5)
    err = MaxTrackingError(rest.times, rest.data["y"], ref, 0.5)[0]
    assert abs(err - THESIS_ERROR_FROM_REST) < 0.05 * THESIS_ERROR_FROM_REST
    on = SimulateDiagram(td.diagram, td.loggers, start_time=0.5, end_time=3.0,
                         initial_state=sweep_inverse.x_d.value(0.5).ravel(), integrator="radau3",
                         accuracy=1e-5)
    assert MaxTrackingError(on.times, on.data["y"], ref, 0.5)[0] < 1e-6


# ---------------------------------------------------------------------------------------------
# Classical causal inversion diverges
# ---------------------------------------------------------------------------------------------


def test_causal_inverse_diverges_at_the_unstable_zero_rate(plant):
    p = FlexibleJointParams()
    zd = AnalyzeZeroDynamics(plant, MakeStartContext(plant, 0.0), output_port_index="y")
    sigma = zd.slowest_unstable_rate  # 6.1165 1/s
    assert np.isclose(sigma, 6.1165, atol=1e-4)
    # A tiny move keeps the internal dynamics linear for a while: the platform angle grows like
    # exp(sigma t) after the move.
    small = Cycloidal(1.0, 2.0, [0.0], [1e-6])
    c = CausalInverse(p, small, t_start=0.5, t_end=3.5, num_samples=20001)
    assert c.diverged_at is None
    assert np.isclose(GrowthRate(c.times, c.eta[3], 2.2, 3.5), sigma, rtol=0.01)
    assert np.abs(c.eta[3][-1000:]).max() > 1e3 * np.abs(c.eta[3][c.times <= 2.0]).max()
    # The thesis's move: the platform angle reaches 1 rad right after the move, and the causal
    # input is hundreds of times the stable inverse's peak.
    c = CausalInverse(p, ThesisReference(), t_start=0.5, t_end=3.0)
    assert c.diverged_at is not None and c.diverged_at < 2.1
    assert np.abs(c.u).max() > 100 * 7.44
    # Up to the move the causal input is at rest (round-off aside): it is causal.
    assert np.abs(c.u[c.times < 1.0]).max() < 1e-12


# ---------------------------------------------------------------------------------------------
# The Fig. 5.3 comparator: I/O linearization of the reduced model
# ---------------------------------------------------------------------------------------------


def _random_states(rng, n):
    q = np.column_stack([rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 2))])
    v = np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-4.0, 4.0, (n, 2))])
    return q, v, rng.uniform(-10.0, 10.0, n)


def test_reduced_model_is_the_plant_with_the_platform_held(plant):
    p = plant.params()
    rng = np.random.default_rng(11)
    q, v, u = _random_states(rng, 20)
    ctx = plant.CreateDefaultContext()
    for i in range(20):
        x = np.concatenate([q[i], [0.0], v[i], [0.0]])
        ctx.SetContinuousState(x)
        plant.get_u_input_port().FixValue(ctx, [u[i]])
        full = plant.EvalTimeDerivatives(ctx).CopyToVector()[5:9]
        np.testing.assert_allclose(ReducedModelAccelerations(p, q[i], v[i], u[i]), full,
                                   rtol=1e-12, atol=1e-10)
        q_r, v_r = ReducedModelState(x)
        np.testing.assert_array_equal(np.concatenate([q_r, v_r]), np.delete(x, [4, 9]))


def test_reduced_output_derivatives_against_autodiff():
    # y''' = d/dt F(q, v) = dF/dq v + dF/dv vdot(u), with dF by AutoDiff, must equal a + b u.
    p = FlexibleJointParams()
    rng = np.random.default_rng(3)
    q, v, u = _random_states(rng, 10)
    for i in range(10):
        xa = InitializeAutoDiff(np.concatenate([q[i], v[i]])).ravel()
        F = ReducedModelAccelerations(p, xa[:4], xa[4:], 0.0)[2]  # theta_l'' (no u in it)
        grad = ExtractGradient(np.array([F]))[0]
        y, yd, ydd, a, b = ReducedModelOutputDerivatives(p, q[i], v[i])
        assert (y, yd) == (q[i][2], v[i][2])
        assert np.isclose(ydd, ExtractValue(np.array([F]))[0, 0], rtol=1e-12)
        for uu in (0.0, u[i]):
            acc = ReducedModelAccelerations(p, q[i], v[i], uu)
            assert np.isclose(grad @ np.concatenate([v[i], acc]), a + b * uu, rtol=1e-10, atol=1e-9)
    S = p.I_l - (p.m * p.r0) ** 2 / p.M
    assert np.isclose(b, p.b3 / (S * p.I_r))


def test_io_linearization_system_converts_and_rejects_b3_zero():
    sys = ReducedModelIoLinearization(FlexibleJointParams(), IoLinearizationGains((-5, -6, -7)))
    ad = sys.ToAutoDiffXd()
    assert ad.params() == sys.params() and ad.gains().poles == (-5.0, -6.0, -7.0)
    assert isinstance(ReducedModelIoLinearization_[float](), type(sys))
    with pytest.raises(ValueError, match="b3 > 0"):
        ReducedModelIoLinearization(dataclasses.replace(FlexibleJointParams(), b3=0.0))
    with pytest.raises(ValueError, match="three finite negative"):
        IoLinearizationGains((-1.0, 2.0, -3.0))
    assert IoLinearizationGains((-1.0, -2.0, -3.0)).Coefficients() == (6.0, 11.0, 6.0)


def test_reference_derivative_trajectory(ref):
    traj = MakeReferenceDerivativeTrajectory(ref, 3, 0.4, 3.1)
    t = np.linspace(0.4, 3.1, 777)
    D = ref.Derivatives(t, 3)[:, 0, :]
    scale = np.abs(D).max(axis=1)[:, None]
    assert np.all(np.abs(traj.vector_values(t) - D) <= 1e-8 * scale)
    # The jerk of (5.34) jumps at t0 and tf; the trajectory keeps the jumps.
    jerk = 8.0 * np.pi**2
    assert np.isclose(traj.value(1.0 + 1e-9)[3, 0], jerk, rtol=1e-6)
    assert np.isclose(traj.value(1.0 - 1e-9)[3, 0], 0.0, atol=1e-6)
    assert np.isclose(traj.value(2.0 + 1e-9)[3, 0], 0.0, atol=1e-6)


def test_comparator_on_the_full_plant(plant, ref):
    gains = IoLinearizationGains((-10.0, -10.0, -10.0))
    comp = MakeIoLinearizationDiagram(FlexibleJointPlant(), ref, t_start=0.4, t_end=3.1, gains=gains)
    ev = ClosedLoopEigenvalues(comp.diagram, RestState(0.0), 0.0)
    assert ev.size == 10 and np.all(ev.real < -1.0)
    p = plant.params()
    assert np.isclose(ev.real.min(), -p.k3 / p.b3, rtol=1e-3)  # the link-rotor zero
    designed = ev[np.abs(ev + 10.0) < 1.0]
    assert designed.size == 3  # the triple pole (split by round-off: +- 0.2)
    log = SimulateDiagram(comp.diagram, comp.loggers, start_time=0.5, end_time=3.0,
                          initial_state=RestState(0.0), integrator="runge_kutta3",
                          accuracy=1e-6)
    err = MaxTrackingError(log.times, log.data["y"], ref, 0.5)[0]
    x = log.data["x"]
    theta_l_err = np.abs(x[2] - ref.value(log.times)[0]).max()
    theta_p = np.abs(x[4]).max()
    # The design tracks theta_l exactly up to the neglected b4 theta_p' friction; its output error
    # is the neglected platform rotation.
    assert theta_l_err < 2e-3 * err
    assert np.isclose(err, theta_p, rtol=0.02)
    assert 2e-3 < err < 5e-3  # 3.19e-3 rad: "satisfactorily small", above ours (1.8e-3)
    # At the jerk jumps of (5.34) the relative-degree-3 law asks for a torque jump of
    # y_d''' / b = 8 pi^2 S I_r / b3.
    S = p.I_l - (p.m * p.r0) ** 2 / p.M
    assert np.isclose(np.abs(log.data["u"]).max(), 8 * np.pi**2 * S * p.I_r / p.b3, rtol=0.05)
