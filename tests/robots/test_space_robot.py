"""Test ladder of drake_stableinv.robots.space_robot (thesis Chapter 7, Appendix C).

1. structure: ports, sizes, parameters; M symmetric positive definite
2. two implementations of M, H (flexible_arm.ArmInertialTerms and the vectorized one); H against the
   Christoffel symbols of M
3. Appendix C: equal to the model at zero deflection (1e-10); equal to the thesis-kinematics model
   everywhere; different from the exact model at first order in the deflection
4. momentum conserved along a simulated trajectory with joint torques (1e-9); the spacecraft
   input changes it at the rate of the applied force; energy / power balance
5. AutoDiff vs central differences; scalar conversion keeps parameters
6. output (7.16)-(7.17): Jacobian, velocity product, inverse kinematics
7. zero-momentum reduction: exact against the full simulation; pose invariance; its linearization
   equals the thesis's construction (7.46)-(7.51); the tip-coordinate chart
"""

import dataclasses

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Expression
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, Sine

from drake_stableinv import AnalyzeZeroDynamics
from drake_stableinv.robots.chain import ArmInertialTerms
from drake_stableinv.robots.space_robot import (
    AppendixCMassMatrix,
    BiasTerm,
    DampingMatrix,
    ForwardDynamics,
    InertialTerms,
    InputMatrix,
    InverseKinematics,
    KineticEnergy,
    MassMatrix,
    Momentum,
    PotentialEnergy,
    ReducedBiasTerm,
    ReducedForwardDynamics,
    ReducedFromTipCoordinates,
    ReducedInputMatrix,
    ReducedLinearization,
    ReducedMassMatrix,
    SpacecraftInputMatrix,
    SpacecraftRates,
    SpacecraftVelocityJacobian,
    SpaceRobotParams,
    SpaceRobotPlant,
    SpaceRobotPlant_,
    StiffnessMatrix,
    ThesisLinearZeroDynamics,
    TipCoordinatePlant,
    TipCoordinatesFromReduced,
    TipJacobian,
    TipPosition,
    TipVelocityProduct,
    ZeroMomentumPlant,
    ZeroMomentumPlant_,
)
from drake_stableinv.robots.space_robot.dynamics import _BatchInertial
from drake_stableinv.robots.space_robot.reduction import _ReducedTermsBatch

P = SpaceRobotParams()
DEG = np.pi / 180


def RandomState(rng, scale_q=0.1):
    psi = np.concatenate([rng.normal(size=2), rng.uniform(-np.pi, np.pi, 3), scale_q * rng.normal(size=4)])
    v = rng.normal(size=9)
    return psi, v


# ---- 1. structure ------------------------------------------------------------------------


def test_ports_and_sizes():
    plant = SpaceRobotPlant(P)
    assert plant.num_input_ports() == 1
    assert plant.GetInputPort("u").size() == 2
    assert plant.GetOutputPort("state").size() == 18
    assert plant.GetOutputPort("y").size() == 2
    assert plant.num_continuous_states() == 18
    aug = SpaceRobotPlant(P, spacecraft_input=True)
    assert aug.GetInputPort("u_bar").size() == 3
    red = ZeroMomentumPlant(P)
    assert red.num_continuous_states() == 12
    assert red.GetInputPort("u").size() == 2 and red.GetOutputPort("y").size() == 2
    tip = TipCoordinatePlant(P)
    assert tip.num_continuous_states() == 12 and tip.GetOutputPort("y").size() == 2
    # The output is nonlinear: no OutputMatrix (so the linear-output inversion path is not used)
    assert not hasattr(plant, "OutputMatrix") and not hasattr(red, "OutputMatrix")


def test_parameters_are_the_thesis_values_and_validated():
    assert (P.m_x0, P.i_x0, P.l1, P.rho1, P.EI1, P.alpha_d, P.m_e1, P.i_b1) == (
        100.0, 150.0, 5.0, 0.2, 40.0, 0.025, 0.1, 20.0)
    assert (P.k1, P.k2) == (1.0, 0.01)
    assert "h" in SpaceRobotParams.names() and "d" in SpaceRobotParams.names()
    with pytest.raises(ValueError, match="l1"):
        SpaceRobotParams(l1=-1.0)
    with pytest.raises(ValueError, match="kinematics"):
        SpaceRobotParams(kinematics="fast")
    with pytest.raises(ValueError, match="k1"):
        SpaceRobotParams(k1=0.0)
    modes = P.Modes()
    # (7.2) with k = (1, 0.01) multiplying the whole bracket: tip values 6.0756, -1.0927
    np.testing.assert_allclose(modes[0].tip_value, [6.0755712, -1.0927198], rtol=1e-6)
    np.testing.assert_allclose(modes[0].beta_l, [1.8751041, 4.6940911], rtol=1e-7)


def test_mass_matrix_symmetric_positive_definite():
    rng = np.random.default_rng(0)
    for _ in range(5):
        psi, _ = RandomState(rng)
        M = MassMatrix(P, psi)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0
        # the spacecraft's own mass and inertia are in: total mass = 100 + 2 (0.2 * 5 + 0.1)
        assert M[0, 0] == pytest.approx(102.2, rel=1e-14)
    K = StiffnessMatrix(P)
    np.testing.assert_allclose(DampingMatrix(P), 0.025 * K)
    assert np.all(K[:5] == 0) and np.linalg.eigvalsh(K[5:, 5:]).min() > 0
    np.testing.assert_array_equal(InputMatrix(P)[3:5], np.eye(2))
    psi, v = RandomState(rng)
    u = rng.normal(size=2)
    np.testing.assert_allclose(
        MassMatrix(P, psi) @ ForwardDynamics(P, psi, v, u) + BiasTerm(P, psi, v),
        InputMatrix(P) @ u, atol=1e-10)


# ---- 2. two implementations, Christoffel symbols -----------------------------------------------


@pytest.mark.parametrize("kinematics", ["exact", "thesis"])
def test_vectorized_terms_equal_arm_inertial_terms(kinematics):
    params = SpaceRobotParams(kinematics=kinematics, h=0.7, d=-0.4)
    rng = np.random.default_rng(1)
    states = [RandomState(rng, 0.3) for _ in range(6)]
    Psi = np.column_stack([s[0] for s in states])
    V = np.column_stack([s[1] for s in states])
    Mb, Hb = _BatchInertial(params, Psi, V)
    for k, (psi, v) in enumerate(states):
        M, H = InertialTerms(params, psi, v)
        np.testing.assert_allclose(Mb[k], M, atol=1e-10 * np.abs(M).max())
        np.testing.assert_allclose(Hb[:, k], H, atol=1e-10 * max(1.0, np.abs(H).max()))
        # and directly against flexible_arm with the coordinates scaled by k
        s = np.array([1, 1, 1, 1, 1, params.k1, params.k2, params.k1, params.k2])
        Ma, Ha = ArmInertialTerms(params.ArmParams(), s * psi, s * v, base=params.Base())
        Ma = s[:, None] * Ma * s[None, :]
        Ma[[0, 1, 2], [0, 1, 2]] += [params.m_x0, params.m_x0, params.i_x0]
        np.testing.assert_allclose(M, Ma, atol=1e-12 * np.abs(M).max())
        np.testing.assert_allclose(H, s * Ha, atol=1e-12 * max(1.0, np.abs(H).max()))


def test_bias_term_equals_christoffel_symbols_of_mass_matrix():
    rng = np.random.default_rng(2)
    psi, v = RandomState(rng, 0.2)
    eps = 1e-6
    dM = np.zeros((9, 9, 9))
    for k in range(9):
        e = np.zeros(9)
        e[k] = eps
        dM[:, :, k] = (MassMatrix(P, psi + e) - MassMatrix(P, psi - e)) / (2 * eps)
    # H_i = sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) v_j v_k   (7.15)
    H_ref = np.einsum("ijk,j,k->i", dM, v, v) - 0.5 * np.einsum("jki,j,k->i", dM, v, v)
    _, H = InertialTerms(P, psi, v)
    np.testing.assert_allclose(H, H_ref, atol=1e-6 * np.abs(H_ref).max())


# ---- 3. Appendix C -----------------------------------------------------------------------------


def test_appendix_c_equals_model_at_zero_deflection():
    rng = np.random.default_rng(3)
    for params in (P, SpaceRobotParams(h=1.2, d=0.8), SpaceRobotParams(h=-0.5, d=2.0, m_e1=0.7)):
        for _ in range(4):
            psi, _ = RandomState(rng)
            psi[5:] = 0.0
            M = MassMatrix(params, psi)
            MC = AppendixCMassMatrix(params, psi)
            assert np.abs(M - MC).max() <= 1e-10 * np.abs(M).max()


def test_appendix_c_is_the_thesis_kinematics_model_and_differs_from_exact_at_first_order():
    rng = np.random.default_rng(4)
    thesis = SpaceRobotParams(kinematics="thesis", h=1.2, d=0.8)
    exact = dataclasses.replace(thesis, kinematics="exact")
    psi, _ = RandomState(rng)
    direction = rng.normal(size=4)
    diffs = []
    for delta in (0.02, 0.04, 0.08):
        x = psi.copy()
        x[5:] = delta * direction
        MC = AppendixCMassMatrix(thesis, x)
        # Appendix C (deflection terms of the rotational Jacobians dropped) == thesis kinematics
        assert np.abs(MassMatrix(thesis, x) - MC).max() <= 1e-10 * np.abs(MC).max()
        diffs.append(np.abs(MassMatrix(exact, x) - MC).max())
    # ... and differs from the exact model at first order in the deflection
    assert diffs[0] > 1e-3
    assert diffs[1] / diffs[0] == pytest.approx(2.0, rel=0.05)
    assert diffs[2] / diffs[1] == pytest.approx(2.0, rel=0.05)


# ---- 4. momentum, energy -------------------------------------------------------------------------


def _Simulate(plant, x0, t_end, u_source, ubar=None, accuracy=1e-12):
    builder = DiagramBuilder()
    plant = builder.AddSystem(plant)
    src = builder.AddSystem(u_source)
    builder.Connect(src.get_output_port(0), plant.GetInputPort("u"))
    if ubar is not None:
        s2 = builder.AddSystem(ubar)
        builder.Connect(s2.get_output_port(0), plant.GetInputPort("u_bar"))
    log = LogVectorOutput(plant.GetOutputPort("state"), builder, 0.05)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ResetIntegratorFromFlags(sim, "runge_kutta5", 0.05)
    sim.get_mutable_integrator().set_target_accuracy(accuracy)
    ctx = sim.get_mutable_context()
    ctx.SetContinuousState(x0)
    sim.AdvanceTo(t_end)
    lg = log.FindLog(ctx)
    return lg.sample_times(), lg.data()


def test_momentum_conserved_with_joint_torques():
    params = SpaceRobotParams(h=1.5, d=0.5)
    x0 = np.zeros(18)
    x0[:5] = [0.3, -0.2, 0.4, 10 * DEG, 5 * DEG]
    torque = Sine(np.array([3.0, -2.0]), np.array([1.3, 2.1]), np.array([0.0, 0.5]))
    t, x = _Simulate(SpaceRobotPlant(params), x0, 3.0, torque)
    h0 = Momentum(params, x0[:9], x0[9:])
    drift = max(np.abs(Momentum(params, x[:9, k], x[9:, k]) - h0).max() for k in range(t.size))
    assert drift < 1e-9
    # the arm did move (joint angles changed by more than 0.1 rad, spacecraft turned)
    assert np.abs(x[3:5, -1] - x0[3:5]).max() > 0.1
    assert abs(x[2, -1] - x0[2]) > 1e-3


def test_spacecraft_input_changes_momentum_at_the_applied_rate():
    rng = np.random.default_rng(5)
    psi, v = RandomState(rng)
    u = rng.normal(size=2)
    ubar = rng.normal(size=3)
    vdot = ForwardDynamics(P, psi, v, u, ubar)
    # d/dt of the momenta by AutoDiff along (v, vdot)
    x = InitializeAutoDiff(np.concatenate([psi, v]), np.concatenate([v, vdot])[:, None])
    h = Momentum(P, x[:9, 0], x[9:, 0])
    rate = ExtractGradient(h)[:, 0]
    c, s = np.cos(psi[2]), np.sin(psi[2])
    force = np.array([c * ubar[0] - s * ubar[1], s * ubar[0] + c * ubar[1]])
    # dP/dt = F (world), dL_O/dt = torque + r0 x F
    torque = ubar[2] + psi[0] * force[1] - psi[1] * force[0]
    np.testing.assert_allclose(rate, [force[0], force[1], torque], atol=1e-10)
    # and without u_bar the rates vanish
    vdot0 = ForwardDynamics(P, psi, v, u)
    x = InitializeAutoDiff(np.concatenate([psi, v]), np.concatenate([v, vdot0])[:, None])
    assert np.abs(ExtractGradient(Momentum(P, x[:9, 0], x[9:, 0]))).max() < 1e-10


def test_power_balance():
    rng = np.random.default_rng(6)
    for params in (P, SpaceRobotParams(kinematics="thesis")):
        psi, v = RandomState(rng, 0.3)
        u = rng.normal(size=2)
        ubar = rng.normal(size=3)
        vdot = ForwardDynamics(params, psi, v, u, ubar)
        x = InitializeAutoDiff(np.concatenate([psi, v]), np.concatenate([v, vdot])[:, None])
        E = KineticEnergy(params, x[:9, 0], x[9:, 0]) + PotentialEnergy(params, x[:9, 0])
        dE = ExtractGradient(np.array([E]))[0, 0]
        power = v @ (InputMatrix(params) @ u + SpacecraftInputMatrix(params, psi) @ ubar) \
            - v @ DampingMatrix(params) @ v
        assert dE == pytest.approx(power, abs=1e-10 * max(1.0, abs(power)))


def test_energy_conserved_when_undamped_and_unforced():
    params = SpaceRobotParams(alpha_d=0.0)
    rng = np.random.default_rng(7)
    psi, v = RandomState(rng, 0.05)
    v *= 0.3
    x0 = np.concatenate([psi, v])
    t, x = _Simulate(SpaceRobotPlant(params), x0, 2.0,
                     ConstantVectorSource(np.zeros(2)), accuracy=1e-12)

    def E(k):
        return KineticEnergy(params, x[:9, k], x[9:, k]) + PotentialEnergy(params, x[:9, k])

    E0 = E(0)
    assert max(abs(E(k) - E0) for k in range(t.size)) < 1e-9 * max(1.0, E0)


# ---- 5. AutoDiff, scalar conversion -----------------------------------------------------------------


def _Derivs(system, x, u):
    ctx = system.CreateDefaultContext()
    ctx.SetContinuousState(x)
    system.get_input_port(0).FixValue(ctx, u)
    return system.EvalTimeDerivatives(ctx).CopyToVector()


@pytest.mark.parametrize("make", [SpaceRobotPlant, ZeroMomentumPlant])
def test_autodiff_jacobian_matches_central_differences(make):
    plant = make(P)
    n = plant.num_continuous_states()
    rng = np.random.default_rng(8)
    x = 0.2 * rng.normal(size=n)
    x[n // 2 - 5] = 5 * DEG if n == 12 else x[n // 2 - 5]
    u = rng.normal(size=2)
    ad = plant.ToAutoDiffXd()
    xu = InitializeAutoDiff(np.concatenate([x, u]))
    f = _Derivs(ad, xu[:n, 0], xu[n:, 0])
    J = ExtractGradient(f)
    np.testing.assert_allclose(ExtractValue(f)[:, 0], _Derivs(plant, x, u), atol=1e-11)
    eps = 1e-6
    Jfd = np.zeros_like(J)
    for k in range(n + 2):
        e = np.zeros(n + 2)
        e[k] = eps
        xp, xm = np.concatenate([x, u]) + e, np.concatenate([x, u]) - e
        Jfd[:, k] = (_Derivs(plant, xp[:n], xp[n:]) - _Derivs(plant, xm[:n], xm[n:])) / (2 * eps)
    # central differences: error ~ eps^2 f''' + eps_mach |f| / eps
    tol = 1e-6 * max(1.0, np.abs(J).max())
    np.testing.assert_allclose(J, Jfd, atol=tol)


def test_scalar_conversion_keeps_parameters():
    params = SpaceRobotParams(h=0.3, d=0.2, k2=0.02, kinematics="thesis")
    plant = SpaceRobotPlant(params, spacecraft_input=True)
    for converted in (plant.ToAutoDiffXd(), plant.ToSymbolic()):
        assert converted.params() == params
        assert converted.GetInputPort("u_bar").size() == 3
    red = ZeroMomentumPlant(params)
    assert red.ToAutoDiffXd().params() == params
    assert isinstance(SpaceRobotPlant_[Expression], type)
    assert ZeroMomentumPlant_[float] is ZeroMomentumPlant


def test_symbolic_mass_matrix_evaluates_to_float():
    from pydrake.symbolic import Variable

    thv = [Variable(f"t{i}") for i in range(9)]
    psi = np.array([Expression(t) for t in thv])
    M = MassMatrix(P, psi)
    rng = np.random.default_rng(9)
    val, _ = RandomState(rng)
    env = {t: float(x) for t, x in zip(thv, val, strict=True)}
    Mv = np.array([[M[i, j].Evaluate(env) for j in range(9)] for i in range(9)])
    np.testing.assert_allclose(Mv, MassMatrix(P, val), atol=1e-10)


# ---- 6. output ----------------------------------------------------------------------------------


@pytest.mark.parametrize("output", ["exact", "thesis"])
def test_output_jacobian_velocity_product_and_inverse_kinematics(output):
    params = SpaceRobotParams(output=output)
    rng = np.random.default_rng(10)
    r = np.array([0.3, 0.8, 0.05, 0.2, -0.03, 0.1])
    rd, rdd = rng.normal(size=6), rng.normal(size=6)
    J = TipJacobian(params, r)
    eps = 1e-6
    Jfd = np.column_stack([(TipPosition(params, r + eps * e) - TipPosition(params, r - eps * e))
                           / (2 * eps) for e in np.eye(6)])
    np.testing.assert_allclose(J, Jfd, atol=1e-8)
    # second time derivative along r(t) = r + rd t + rdd t^2 / 2 by AutoDiff twice is awkward:
    # use a fourth-order central difference
    def f(t):
        return TipPosition(params, r + rd * t + 0.5 * rdd * t * t)

    hh = 1e-3
    ydd = (-f(2 * hh) + 16 * f(hh) - 30 * f(0) + 16 * f(-hh) - f(-2 * hh)) / (12 * hh * hh)
    np.testing.assert_allclose(J @ rdd + TipVelocityProduct(params, r, rd), ydd, atol=1e-6)
    th = InverseKinematics(params, TipPosition(params, r), r[2:])
    np.testing.assert_allclose(th, r[:2], atol=1e-13)
    # batched evaluation agrees
    R = np.column_stack([r, 0.5 * r])
    np.testing.assert_allclose(TipPosition(params, R)[:, 1], TipPosition(params, 0.5 * r))
    with pytest.raises(ValueError, match="reach"):
        InverseKinematics(params, np.array([0.0, 10.5]), np.zeros(4))


def test_output_values_and_conventions():
    # rigid: y = (l1 sin th1 + l2 sin(th1 + th2), l1 cos th1 + l2 cos(th1 + th2))  (7.16)-(7.17)
    th = np.array([50 * DEG, 80 * DEG])
    y = TipPosition(P, np.concatenate([th, np.zeros(4)]))
    np.testing.assert_allclose(y, [5 * np.sin(th[0]) + 5 * np.sin(th.sum()),
                                   5 * np.cos(th[0]) + 5 * np.cos(th.sum())], atol=1e-14)
    # the exact and the thesis outputs agree to first order in the deflection
    thesis = SpaceRobotParams(output="thesis")
    r = np.array([0.2, 0.5, 0.0, 0.0, 0.0, 0.0])
    d = np.array([0, 0, 1.0, 0.5, -1.0, 0.7])
    e1 = np.abs(TipPosition(P, r + 1e-3 * d) - TipPosition(thesis, r + 1e-3 * d)).max()
    e2 = np.abs(TipPosition(P, r + 2e-3 * d) - TipPosition(thesis, r + 2e-3 * d)).max()
    assert e1 < 1e-4 and e2 / e1 == pytest.approx(4.0, rel=0.05)
    # the output is the tip relative to the hub in the body frame (y1 along body -x): check with
    # the drawn geometry
    from drake_stableinv.robots.space_robot import ArmPolylines

    psi = np.concatenate([[1.0, 2.0, 0.7], r + 0.01 * d])
    links = ArmPolylines(P, psi)
    rel = links[1][-1] - links[0][0]
    c, s = np.cos(psi[2]), np.sin(psi[2])
    body = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])
    np.testing.assert_allclose(TipPosition(P, psi), [-body[0], body[1]], atol=1e-12)


# ---- 7. zero-momentum reduction ------------------------------------------------------------------


def test_reduced_model_is_exact_against_the_full_simulation():
    params = SpaceRobotParams(h=1.5, d=0.4)
    x0 = np.zeros(18)
    x0[2:5] = [0.6, 0.0, 5 * DEG]
    torque = Sine(np.array([2.0, -1.5]), np.array([2.0, 3.0]), np.array([0.0, 1.0]))
    t, x = _Simulate(SpaceRobotPlant(params), x0, 2.0, torque)
    torque2 = Sine(np.array([2.0, -1.5]), np.array([2.0, 3.0]), np.array([0.0, 1.0]))
    tr, xr = _Simulate(ZeroMomentumPlant(params), np.concatenate([x0[3:9], x0[12:]]), 2.0, torque2)
    np.testing.assert_allclose(xr[:, -1], np.concatenate([x[3:9, -1], x[12:, -1]]), atol=1e-8)
    # the spacecraft rates are J_v rdot (zero momentum)
    for k in (5, t.size - 1):
        np.testing.assert_allclose(SpacecraftRates(params, x[2, k], x[3:9, k], x[12:, k]),
                                   x[9:12, k], atol=1e-10)


def test_reduced_terms_are_pose_invariant_schur_complements():
    rng = np.random.default_rng(11)
    psi, v = RandomState(rng, 0.2)
    r, rd = psi[3:], v[3:]
    Mr = ReducedMassMatrix(P, r)
    for pose in ([0, 0, 0], [3.0, -1.0, 1.1]):
        M = MassMatrix(P, np.concatenate([pose, r]))
        S = M[3:, 3:] - M[3:, :3] @ np.linalg.solve(M[:3, :3], M[:3, 3:])
        np.testing.assert_allclose(S, Mr, atol=1e-11 * np.abs(Mr).max())
    # reduced dynamics == full dynamics on the zero-momentum manifold, at any pose
    u = rng.normal(size=2)
    rdd = ReducedForwardDynamics(P, r, rd, u)
    for pose in ([0, 0, 0], [3.0, -1.0, 1.1]):
        from drake_stableinv.robots.space_robot import FullStateFromReduced

        q, qd = FullStateFromReduced(P, r, rd, pose)
        np.testing.assert_allclose(Momentum(P, q, qd)[:2], 0.0, atol=1e-12)
        np.testing.assert_allclose(ForwardDynamics(P, q, qd, u)[3:], rdd, atol=1e-10)
    # batched terms agree
    Mb, cb, Jb = _ReducedTermsBatch(P, r[:, None], rd[:, None])
    np.testing.assert_allclose(Mb[0], Mr, atol=1e-11)
    np.testing.assert_allclose(cb[:, 0], ReducedBiasTerm(P, r, rd), atol=1e-10)
    np.testing.assert_allclose(Jb[0], SpacecraftVelocityJacobian(P, r), atol=1e-13)
    np.testing.assert_array_equal(ReducedInputMatrix(P), np.vstack([np.eye(2), np.zeros((4, 2))]))


@pytest.mark.parametrize("theta0", [0.0, 30 * DEG, 100 * DEG])
def test_reduced_linearization_equals_thesis_construction(theta0):
    th = np.array([25 * DEG, 45 * DEG])
    Z = ThesisLinearZeroDynamics(P, th, theta0)
    # zero dynamics of the linearized reduced model through the generic analysis (Drake AutoDiff)
    plant = ZeroMomentumPlant(P)
    ctx = plant.CreateDefaultContext()
    ctx.SetContinuousState(np.concatenate([th, np.zeros(10)]))
    plant.get_input_port(0).FixValue(ctx, np.zeros(2))
    rep = AnalyzeZeroDynamics(plant, ctx)
    assert rep.relative_degree == (2, 2)
    ev_thesis = np.sort_complex(np.linalg.eigvals(Z.A_q))
    ev_reduced = np.sort_complex(rep.eigenvalues)
    np.testing.assert_allclose(ev_reduced, ev_thesis, rtol=1e-9)
    assert (rep.num_stable, rep.num_unstable) == (6, 2)
    # the matrices of (7.50) from the reduced mass matrix:  A1 qdd + C qd + K q + A4 ydd = 0
    Mr = ReducedMassMatrix(P, np.concatenate([th, np.zeros(4)]))
    A1 = Mr[2:, :2] @ Z.M_theta + Mr[2:, 2:]
    A4 = Mr[2:, :2] @ Z.M_y
    np.testing.assert_allclose(Z.M1, A1, atol=1e-11 * np.abs(A1).max())
    np.testing.assert_allclose(Z.M4, A4, atol=1e-11 * np.abs(A4).max())
    np.testing.assert_allclose(Z.G_q, Mr[:2, :2] @ Z.M_theta + Mr[:2, 2:], atol=1e-10)
    np.testing.assert_allclose(Z.G_y, Mr[:2, :2] @ Z.M_y, atol=1e-10)
    # the reduced linearization's invariant zeros are those of A_q
    A, B, C = ReducedLinearization(P, th)
    assert np.linalg.matrix_rank(C @ np.linalg.matrix_power(A, 1) @ B) == 2
    # J_v in the world frame at theta0
    c, s = np.cos(theta0), np.sin(theta0)
    Jb = SpacecraftVelocityJacobian(P, np.concatenate([th, np.zeros(4)]))
    np.testing.assert_allclose(Z.J_v[:2], np.array([[c, -s], [s, c]]) @ Jb[:2], atol=1e-12)


def test_tip_coordinate_plant_matches_reduced_dynamics():
    rng = np.random.default_rng(12)
    r = np.array([20 * DEG, 40 * DEG, 0.02, 0.1, -0.01, 0.05])
    rd = 0.3 * rng.normal(size=6)
    u = rng.normal(size=2)
    s, sd = TipCoordinatesFromReduced(P, r, rd)
    r2, rd2 = ReducedFromTipCoordinates(P, s, sd)
    np.testing.assert_allclose(r2, r, atol=1e-13)
    np.testing.assert_allclose(rd2, rd, atol=1e-12)
    tip = TipCoordinatePlant(P)
    xdot = _Derivs(tip, np.concatenate([s, sd]), u)
    # d/dt s along the reduced dynamics, by a central difference in time
    rdd = ReducedForwardDynamics(P, r, rd, u)
    dt = 1e-5

    def sd_at(t):
        return TipCoordinatesFromReduced(P, r + rd * t + 0.5 * rdd * t * t, rd + rdd * t)[1]

    np.testing.assert_allclose(xdot[6:], (sd_at(dt) - sd_at(-dt)) / (2 * dt), atol=1e-7)
    np.testing.assert_allclose(xdot[:6], sd, atol=1e-14)
    X = np.column_stack([np.concatenate([s, sd]), np.concatenate([s, 0.5 * sd])])
    U = np.column_stack([u, -u])
    batch = tip.CalcTimeDerivativesBatch(X, U)
    np.testing.assert_allclose(batch[:, 0], xdot, atol=1e-10)
    np.testing.assert_allclose(batch[:, 1], _Derivs(tip, X[:, 1], -u), atol=1e-10)
