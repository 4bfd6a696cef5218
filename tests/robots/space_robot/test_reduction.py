"""Tests of robots.space_robot.reduction: the zero-momentum reduction is exact against the full
simulation and pose invariant; its linearization equals the thesis's construction (7.46)-(7.51)."""

import numpy as np
import pytest
from pydrake.systems.primitives import Sine

from drake_stableinv import AnalyzeZeroDynamics
from drake_stableinv.robots.space_robot import (
    ForwardDynamics,
    MassMatrix,
    Momentum,
    ReducedBiasTerm,
    ReducedForwardDynamics,
    ReducedInputMatrix,
    ReducedLinearization,
    ReducedMassMatrix,
    SpacecraftRates,
    SpacecraftVelocityJacobian,
    SpaceRobotParams,
    SpaceRobotPlant,
    ThesisLinearZeroDynamics,
    ZeroMomentumPlant,
)
from drake_stableinv.robots.space_robot.reduction import _ReducedTermsBatch
from tests.robots.space_robot.common import DEG, P, RandomState, Simulate


def test_reduced_model_is_exact_against_the_full_simulation():
    params = SpaceRobotParams(h=1.5, d=0.4)
    x0 = np.zeros(18)
    x0[2:5] = [0.6, 0.0, 5 * DEG]
    torque = Sine(np.array([2.0, -1.5]), np.array([2.0, 3.0]), np.array([0.0, 1.0]))
    t, x = Simulate(SpaceRobotPlant(params), x0, 2.0, torque)
    torque2 = Sine(np.array([2.0, -1.5]), np.array([2.0, 3.0]), np.array([0.0, 1.0]))
    tr, xr = Simulate(ZeroMomentumPlant(params), np.concatenate([x0[3:9], x0[12:]]), 2.0, torque2)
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
