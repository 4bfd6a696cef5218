"""The N-link flexible arm as a first-class model at N = 3 (robots.flexible_arm.ThreeLinkArmParams,
18 states with two modes per link): the test ladder of STYLE.md, then the inverse.

1. structure: ports, sizes, parameters kept by scalar conversion; M(q) against the exact kinematics
   (position Jacobians by central differences), c(q, v) against the Christoffel symbols of M
2. energy conservation (undamped) and power balance (damped, driven) in Drake's Simulator, and
   the pointwise identity dE/dt = u . thetadot - v^T C v
3. rigid limit against a MultibodyPlant three-link chain parsed from a URDF string
4. AutoDiff Jacobians of the plant against central differences; Drake's Linearize against
   LinearizeAtRest
5. the zero dynamics: AnalyzeZeroDynamics against the quadratic eigenvalue problem (6.54) of
   LinearizedZeroDynamicsMatrices, and Re = -alpha_d |lambda|^2 / 2 of every damped pair
6. the stable inverse of a 1.5 s move of the three tip angles, replayed in closed loop
"""

import dataclasses

import numpy as np
import pytest
import scipy.linalg
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Integrator, Linearize, Sine

import drake_stableinv as dsi
from drake_stableinv.control.approaches import MakeApproachIIDiagram
from drake_stableinv.exceptions import NotHyperbolicError
from drake_stableinv.robots.flexible_arm import (
    BiasTerm,
    DampingMatrix,
    FlexibleArm,
    FlexibleArmParams,
    ForwardDynamics,
    KineticEnergy,
    LinearizeAtRest,
    LinearizedZeroDynamicsMatrices,
    MassMatrix,
    PotentialEnergy,
    ThreeLinkArmParams,
)
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal
from tests.robots.test_flexible_arm import (
    _energy,
    _Power,
    _xdot,
    christoffel_bias,
    exact_mass_matrix_fd,
    random_state,
    simulate_energy_drift,
)
from tests.systems import THREE_LINK_MOVE, ThreeLinkStartContext

ARM = ThreeLinkArmParams()
EXACT = dataclasses.replace(ARM, kinematics="exact")
Y0 = THREE_LINK_MOVE.y0


# ---------------------------------------------------------------------------------------------
# 1. Structure, M(q), c(q, v)
# ---------------------------------------------------------------------------------------------


def test_structure_and_parameters():
    assert ARM.num_links == 3 and ARM.num_positions == 9
    plant = FlexibleArm(ARM)
    assert plant.num_continuous_states() == 18
    assert plant.GetInputPort("u").size() == 3
    assert plant.GetOutputPort("y").size() == 3 and plant.GetOutputPort("state").size() == 18
    ad, sym = plant.ToAutoDiffXd(), plant.ToSymbolic()
    assert ad.params() == ARM and sym.params() == ARM
    assert ARM.l == (1.0, 1.0, 0.8) and ARM.alpha_d == (0.01,) * 3 and ARM.num_modes == (2,) * 3
    with pytest.raises(ValueError, match="rho has 2 entries"):
        FlexibleArmParams(l=(1.0, 1.0, 1.0), rho=(0.3, 0.2), EI=(1, 1, 1), m_e=(0, 0, 0),
                          i_b=(0.1, 0.1, 0.1))


def test_mass_matrix_is_the_exact_kinematics_and_bias_is_lagrangian():
    rng = np.random.default_rng(31)
    for _ in range(3):
        q, v = random_state(rng, EXACT, q_scale=0.1)
        M = MassMatrix(EXACT, q)
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 0
        np.testing.assert_allclose(M, exact_mass_matrix_fd(EXACT, q), rtol=0,
                                   atol=1e-7 * np.abs(M).max())
    for params in (ARM, EXACT):
        q, v = random_state(rng, params, q_scale=0.2)
        K, C = (np.asarray(a) for a in (dsi.robots.flexible_arm.StiffnessMatrix(params),
                                        DampingMatrix(params)))
        np.testing.assert_allclose(BiasTerm(params, q, v), christoffel_bias(params, q, v)
                                   + K @ q + C @ v, rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# 2. Energy and power
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kinematics", ["thesis", "exact"])
def test_undamped_energy_conservation(kinematics):
    params = dataclasses.replace(ARM, alpha_d=0.0, kinematics=kinematics)
    rng = np.random.default_rng(32)
    q, v = random_state(rng, params, q_scale=0.02)
    drift, moved = simulate_energy_drift(params, np.r_[q, 0.5 * v], 0.3, num_samples=3)
    assert moved > 0.1
    assert drift < 1e-9


def test_power_balance_with_damping_and_input():
    params = dataclasses.replace(ARM, alpha_d=0.02)
    builder = DiagramBuilder()
    plant = builder.AddSystem(FlexibleArm(params))
    torque = builder.AddSystem(Sine([0.2, -0.1, 0.05], [3.0, 5.0, 7.0], [0.0, 0.5, 1.0]))
    power = builder.AddSystem(_Power(params))
    work = builder.AddSystem(Integrator(1))
    builder.Connect(torque.get_output_port(0), plant.GetInputPort("u"))
    builder.Connect(torque.get_output_port(0), power.GetInputPort("u"))
    builder.Connect(plant.GetOutputPort("state"), power.GetInputPort("state"))
    builder.Connect(power.GetOutputPort("p"), work.get_input_port())
    simulator = Simulator(builder.Build())
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 0.1).set_target_accuracy(1e-10)
    context = simulator.get_mutable_context()
    rng = np.random.default_rng(33)
    q, v = random_state(rng, params, q_scale=0.01)
    x0 = np.r_[q, 0.3 * v]
    plant.GetMyContextFromRoot(context).SetContinuousState(x0)
    E0 = _energy(params, x0)
    simulator.AdvanceTo(0.5)
    x = plant.GetMyContextFromRoot(context).get_continuous_state_vector().CopyToVector()
    W = work.GetMyContextFromRoot(context).get_continuous_state_vector().GetAtIndex(0)
    dE = _energy(params, x) - E0
    assert abs(dE) > 1e-3  # the input and the damping do change the energy
    assert dE == pytest.approx(W, rel=1e-6)


@pytest.mark.parametrize("params", [ARM, EXACT], ids=["thesis", "exact"])
def test_power_balance_pointwise(params):
    n, N = params.num_positions, params.num_links
    rng = np.random.default_rng(34)
    C = DampingMatrix(params)
    for _ in range(5):
        q, v = random_state(rng, params, q_scale=0.3)
        u = rng.standard_normal(N)
        x_ad = InitializeAutoDiff(np.r_[q, v]).reshape(-1)
        E = KineticEnergy(params, x_ad[:n], x_ad[n:]) + PotentialEnergy(params, x_ad[:n])
        gradE = E.derivatives()
        f = np.r_[v, ForwardDynamics(params, q, v, u)]
        assert gradE @ f == pytest.approx(u @ v[:N] - v @ C @ v, abs=1e-11 * np.abs(gradE).max())


# ---------------------------------------------------------------------------------------------
# 3. Rigid limit against a MultibodyPlant parsed from URDF
# ---------------------------------------------------------------------------------------------


def _urdf(p):
    """A planar three-link chain: link i of mass rho_i l_i + m_e_i, its inertia about the hub
    i_b_i + rho_i l_i^3 / 3 + m_e_i l_i^2, revolute joints about z at the link tips."""
    links, joints = [], []
    for i in range(3):
        l, rho, me, ib = p.l[i], p.rho[i], p.m_e[i], p.i_b[i]
        mass = rho * l + me
        com = (rho * l * l / 2 + me * l) / mass
        izz = ib + rho * l**3 / 3 + me * l**2 - mass * com**2  # about the COM
        links.append(
            f'<link name="link{i + 1}"><inertial><origin xyz="{com!r} 0 0"/>'
            f'<mass value="{mass!r}"/><inertia ixx="{1e-3 * izz!r}" ixy="0" ixz="0" '
            f'iyy="{izz!r}" iyz="0" izz="{izz!r}"/></inertial></link>')
        parent = "world" if i == 0 else f"link{i}"
        offset = 0.0 if i == 0 else p.l[i - 1]
        joints.append(
            f'<joint name="theta{i + 1}" type="continuous"><parent link="{parent}"/>'
            f'<child link="link{i + 1}"/><origin xyz="{offset!r} 0 0"/><axis xyz="0 0 1"/>'
            "</joint>")
    return ('<?xml version="1.0"?><robot name="chain3"><link name="world"/>'
            + "".join(links) + "".join(joints) + "</robot>")


def test_rigid_limit_matches_multibody_plant_from_urdf():
    p = dataclasses.replace(ARM, num_modes=0, l=(1.1, 0.7, 0.9))
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(_urdf(p), "urdf")
    plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
    plant.Finalize()
    assert plant.num_positions() == 3
    joints = [plant.GetJointByName(f"theta{i + 1}") for i in range(3)]
    idx = [j.velocity_start() for j in joints]
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(35)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 3)
        v = 3.0 * rng.standard_normal(3)
        for j, qi, vi in zip(joints, q, v, strict=True):
            j.set_angle(context, qi)
            j.set_angular_rate(context, vi)
        M_mbp = plant.CalcMassMatrix(context)[np.ix_(idx, idx)]
        c_mbp = plant.CalcBiasTerm(context)[idx]
        for kin in ("thesis", "exact"):
            pk = dataclasses.replace(p, kinematics=kin)
            np.testing.assert_allclose(MassMatrix(pk, q), M_mbp, rtol=1e-12, atol=1e-10)
            np.testing.assert_allclose(BiasTerm(pk, q, v), c_mbp, rtol=1e-12, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# 4. AutoDiff and linearization
# ---------------------------------------------------------------------------------------------


def test_autodiff_jacobian_matches_central_differences():
    n, N = ARM.num_positions, ARM.num_links
    plant = FlexibleArm(ARM)
    plant_ad = plant.ToAutoDiffXd()
    ctx, ctx_ad = plant.CreateDefaultContext(), plant_ad.CreateDefaultContext()
    rng = np.random.default_rng(36)
    for _ in range(2):
        q, v = random_state(rng, ARM, q_scale=0.1)
        x, u = np.r_[q, v], rng.standard_normal(N)
        xu = InitializeAutoDiff(np.r_[x, u]).reshape(-1)
        ctx_ad.SetContinuousState(xu[:2 * n])
        plant_ad.GetInputPort("u").FixValue(ctx_ad, xu[2 * n:])
        J_ad = ExtractGradient(plant_ad.EvalTimeDerivatives(ctx_ad).CopyToVector())
        h = 1e-6
        J_fd = np.zeros_like(J_ad)
        for k in range(2 * n + N):
            e = np.zeros(2 * n + N)
            e[k] = h
            J_fd[:, k] = (_xdot(plant, ctx, x + e[:2 * n], u + e[2 * n:])
                          - _xdot(plant, ctx, x - e[:2 * n], u - e[2 * n:])) / (2 * h)
        np.testing.assert_allclose(J_ad, J_fd, rtol=0, atol=1e-7 * np.abs(J_ad).max())


def test_drake_linearize_matches_linearize_at_rest():
    plant = FlexibleArm(ARM)
    context = ThreeLinkStartContext(plant)
    lin = Linearize(plant, context, input_port_index=plant.GetInputPort("u").get_index(),
                    output_port_index=plant.GetOutputPort("y").get_index())
    A, B, C = LinearizeAtRest(ARM, np.r_[Y0, np.zeros(6)])
    np.testing.assert_allclose(lin.A(), A, rtol=0, atol=1e-12 * np.abs(A).max())
    np.testing.assert_allclose(lin.B(), B, atol=1e-12 * np.abs(B).max())
    np.testing.assert_allclose(lin.C(), C, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# 5. Zero dynamics
# ---------------------------------------------------------------------------------------------


def test_zero_dynamics_against_the_quadratic_eigenproblem():
    plant = FlexibleArm(ARM)
    report = dsi.AnalyzeZeroDynamics(plant, ThreeLinkStartContext(plant), output_port_index="y")
    assert report.relative_degree == (2, 2, 2)
    A1, A2, A3 = LinearizedZeroDynamicsMatrices(ARM, Y0)
    m = A1.shape[0]
    # A1 qdd + A2 qd + A3 q = 0 as a generalized eigenvalue problem of the first-order form
    L = np.block([[np.zeros((m, m)), np.eye(m)], [-A3, -A2]])
    R = np.block([[np.eye(m), np.zeros((m, m))], [np.zeros((m, m)), A1]])
    ref = scipy.linalg.eigvals(L, R)
    ev = report.eigenvalues
    assert ev.size == 12 == ref.size
    for lam in ref:
        assert np.min(np.abs(ev - lam)) < 1e-8 * np.abs(lam)
    # C = alpha_d K: A1 q'' + alpha_d K q' + K q = 0, so mu = lambda^2 / (1 + alpha_d lambda) is an
    # eigenvalue of -A1^-1 K; where mu = -omega^2 is real (a mode of the undamped problem) the pair
    # is lambda^2 + alpha_d omega^2 lambda + omega^2 = 0: Re = -alpha_d |lambda|^2 / 2.  A1 is not
    # symmetric: the other mu are complex (the unstable pair) or positive (a real pair).
    alpha = ARM.alpha_d[0]
    mu = ev**2 / (1.0 + alpha * ev)
    modal = (np.abs(mu.imag) <= 1e-9 * np.abs(mu)) & (mu.real < 0)
    assert modal.sum() == 6
    np.testing.assert_allclose(ev[modal].real, -alpha * np.abs(ev[modal]) ** 2 / 2,
                               rtol=0, atol=1e-9 * np.abs(ev).max())
    assert int(np.sum(ev.real > 0)) == 3 and report.is_hyperbolic
    assert not np.any(modal & (ev.real > 0))  # the non-minimum-phase zeros are not modes
    slow = ev[np.argmin(np.abs(ev))]
    assert modal[np.argmin(np.abs(ev))] and -0.1 < slow.real < 0  # a lightly damped pair


# ---------------------------------------------------------------------------------------------
# 6. The stable inverse and a closed-loop replay
# ---------------------------------------------------------------------------------------------


def _LqrGain(plant, context):
    """A gentle LQR (Q = I, R = 10 I) on the linearization at ``context``."""
    lin = Linearize(plant, context, input_port_index=plant.GetInputPort("u").get_index(),
                    output_port_index=plant.GetOutputPort("y").get_index())
    A, B = lin.A(), lin.B()
    R = 10.0 * np.eye(B.shape[1])
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(A.shape[0]), R)
    return np.linalg.solve(R, B.T @ P)


def _Replay(result, span, accuracy=1e-6):
    """Max tip-angle error [rad] of Approach II with the LQR from ``x_d(span[0])``."""
    plant = FlexibleArm(ARM)
    K = _LqrGain(plant, ThreeLinkStartContext(plant))
    td = MakeApproachIIDiagram(FlexibleArm(ARM), K, result, output_port="y", log_period=0.01)
    log = SimulateDiagram(td.diagram, td.loggers, start_time=span[0], end_time=span[1],
                          initial_state=np.asarray(result.x_d.value(span[0])).ravel(),
                          accuracy=accuracy, integrator="runge_kutta3", max_step=0.1)
    return max(MaxTrackingError(log.times, log.data["y"], result.reference, span[0]))


def test_move_between_equilibria_of_different_splits_is_not_hyperbolic():
    """Along y0 + s (0.5, 0.5, 0.5) the unstable pair of the zero dynamics crosses into the
    stable half plane near s = 0.6: a move to s = 0.6 has no stable inverse."""
    plant = FlexibleArm(ARM)
    ref = Cycloidal(0.0, 1.5, Y0, Y0 + 0.3)
    with pytest.raises(NotHyperbolicError, match="3 unstable eigenvalues at the start .* but"):
        dsi.ComputeStableInverse(plant, ref, context=ThreeLinkStartContext(plant),
                                 output_port_index="y")


def test_inverse_and_closed_loop_replay_at_1e_4():
    plant = FlexibleArm(ARM)
    r = dsi.ComputeStableInverse(plant, THREE_LINK_MOVE, context=ThreeLinkStartContext(plant),
                                 output_port_index="y", tolerance=1e-4)
    assert r.method == "sweep" and r.x_samples.shape[0] == 18
    assert r.info["tails"]["kind"] == "exact" and r.info["mesh"]["estimated_error"] <= 1e-4
    t_a, t_b = r.window
    lo, hi = r.info["collocated_window"]
    assert t_a < lo < 0.0 and 1.5 < hi < t_b and t_b - t_a > 250.0  # long, mostly closed form
    assert r.info["mesh"]["nodes"] < 5000
    assert r.info["preview_zeros"]["postactuation"][0] == pytest.approx(-0.036, abs=5e-4)
    # the feedforward tracks in closed loop (from x_d at the start of the replay)
    assert _Replay(r, (-2.0, 8.0)) < 2e-4


@pytest.mark.slow
@pytest.mark.timeout(1800)  # a 530 s closed-loop replay: ~2 min CPU, 600 s is too short under load
def test_default_inverse_replays_over_its_window_to_1e_6():
    """The issue's goal: the default inverse (tolerance 1e-8, a window of 530 s) replayed in
    closed loop from x_d(t_a) over its whole window (runge_kutta3 at 1e-6) tracks to 1e-6 rad;
    the samples are a fraction of a uniform grid's."""
    plant = FlexibleArm(ARM)
    r = dsi.ComputeStableInverse(plant, THREE_LINK_MOVE, context=ThreeLinkStartContext(plant),
                                 output_port_index="y")
    assert r.window[1] - r.window[0] > 500.0
    assert r.info["mesh"]["estimated_error"] <= 1e-8
    h_uniform = 0.1 / np.abs(r.zero_dynamics.eigenvalues).max()
    assert r.times.size < 0.15 * (r.window[1] - r.window[0]) / h_uniform
    assert _Replay(r, r.window) < 1e-6
