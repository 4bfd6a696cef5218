"""Tests of robots.space_robot.dynamics: the equations of motion (7.6)-(7.15), (7.36), Appendix C.

1. M symmetric positive definite; the constant matrices
2. two implementations of M, H (chain.ArmInertialTerms and the vectorized one); H against the
   Christoffel symbols of M; the symbolic mass matrix
3. Appendix C: equal to the model at zero deflection (1e-10); equal to the thesis-kinematics model
   everywhere; different from the exact model at first order in the deflection
4. momentum conserved along a simulated trajectory with joint torques (1e-9); the spacecraft
   input changes it at the rate of the applied force; energy / power balance
"""

import dataclasses

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.symbolic import Expression
from pydrake.systems.primitives import ConstantVectorSource, Sine

from drake_stableinv.robots.chain import ArmInertialTerms
from drake_stableinv.robots.space_robot import (
    AppendixCMassMatrix,
    BiasTerm,
    DampingMatrix,
    ForwardDynamics,
    InertialTerms,
    InputMatrix,
    KineticEnergy,
    MassMatrix,
    Momentum,
    PotentialEnergy,
    SpacecraftInputMatrix,
    SpaceRobotParams,
    SpaceRobotPlant,
    StiffnessMatrix,
)
from drake_stableinv.robots.space_robot.dynamics import _BatchInertial
from tests.robots.space_robot.common import DEG, P, RandomState, Simulate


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


def test_momentum_conserved_with_joint_torques():
    params = SpaceRobotParams(h=1.5, d=0.5)
    x0 = np.zeros(18)
    x0[:5] = [0.3, -0.2, 0.4, 10 * DEG, 5 * DEG]
    torque = Sine(np.array([3.0, -2.0]), np.array([1.3, 2.1]), np.array([0.0, 0.5]))
    t, x = Simulate(SpaceRobotPlant(params), x0, 3.0, torque)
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
    t, x = Simulate(SpaceRobotPlant(params), x0, 2.0,
                     ConstantVectorSource(np.zeros(2)), accuracy=1e-12)

    def E(k):
        return KineticEnergy(params, x[:9, k], x[9:, k]) + PotentialEnergy(params, x[:9, k])

    E0 = E(0)
    assert max(abs(E(k) - E0) for k in range(t.size)) < 1e-9 * max(1.0, E0)
