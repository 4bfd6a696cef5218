"""Tests of robots.space_robot.geometry: the output (7.16)-(7.17), its Jacobian and velocity
product, the inverse kinematics (7.41)-(7.43), the conventions of the body frame."""

import numpy as np
import pytest

from drake_stableinv.robots.space_robot import (
    InverseKinematics,
    SpaceRobotParams,
    TipJacobian,
    TipPosition,
    TipVelocityProduct,
)
from tests.robots.space_robot.common import DEG, P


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
