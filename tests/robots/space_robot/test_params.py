"""Tests of robots.space_robot.params: the thesis's values (Sec. 7.5.1), validation, the modes
(7.2)-(7.3)."""

import numpy as np
import pytest

from drake_stableinv.robots.space_robot import SpaceRobotParams
from tests.robots.space_robot.common import P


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
