"""Tests of robots.space_robot.plants: ports and sizes; AutoDiff vs central differences; scalar
conversion keeps parameters; the tip-coordinate chart (7.41)-(7.43) against the reduced dynamics."""

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Expression

from drake_stableinv.robots.space_robot import (
    ReducedForwardDynamics,
    ReducedFromTipCoordinates,
    SpaceRobotParams,
    SpaceRobotPlant,
    SpaceRobotPlant_,
    TipCoordinatePlant,
    TipCoordinatesFromReduced,
    ZeroMomentumPlant,
    ZeroMomentumPlant_,
)
from tests.robots.space_robot.common import DEG, Derivs, P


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
    f = Derivs(ad, xu[:n, 0], xu[n:, 0])
    J = ExtractGradient(f)
    np.testing.assert_allclose(ExtractValue(f)[:, 0], Derivs(plant, x, u), atol=1e-11)
    eps = 1e-6
    Jfd = np.zeros_like(J)
    for k in range(n + 2):
        e = np.zeros(n + 2)
        e[k] = eps
        xp, xm = np.concatenate([x, u]) + e, np.concatenate([x, u]) - e
        Jfd[:, k] = (Derivs(plant, xp[:n], xp[n:]) - Derivs(plant, xm[:n], xm[n:])) / (2 * eps)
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
    xdot = Derivs(tip, np.concatenate([s, sd]), u)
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
    np.testing.assert_allclose(batch[:, 1], Derivs(tip, X[:, 1], -u), atol=1e-10)
