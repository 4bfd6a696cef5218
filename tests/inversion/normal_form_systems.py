"""An independent model for the nonlinear-output tests: the cart-pole of :mod:`tests.systems`
written in the coordinates ``s = [p, theta]`` where ``p = x_c + L sin(theta)`` is the tracked
point, so that the nonlinear output ``y = x_c + L sin(theta)`` of the original becomes the linear
output ``y = p`` here.

Lagrange's equations in ``s`` (derived by hand from ``T = 1/2 (mc + mp) xdot^2 + mp l xdot
thetadot cos(theta) + 1/2 mp l^2 thetadot^2``, ``V = mp g l cos(theta)``, ``xdot = pdot - L
cos(theta) thetadot``): with ``a = mc + mp``, ``k = mp l - a L``,

    M = [[a, k c], [k c, mp l^2 + c^2 (a L^2 - 2 mp l L)]],
    c_s = [-k s thetadot^2 + bc xdot,
           -c s (a L^2 - 2 mp l L) thetadot^2 - mp g l s - L c bc xdot],
    B(s) = [1, -L c]^T            (the cart force u does the work u xdot),

``c = cos(theta)``, ``s = sin(theta)``.  The input matrix depends on the configuration, so the
mechanical construction does not apply; the inverse goes through the system's own linear-output
construction, independent of the normal-form code under test.
"""

import numpy as np
from pydrake.systems.framework import ContinuousStateIndex, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from tests.systems import CartPoleParams


def PointCoordinateAccelerations(p, s, sd, u):
    """``[pdd, thetadd]`` of the cart-pole in the coordinates ``[p, theta]``."""
    th, thd = s[1], sd[1]
    sn, cs = np.sin(th), np.cos(th)
    a = p.mc + p.mp
    k = p.mp * p.l - a * p.L
    w = a * p.L * p.L - 2.0 * p.mp * p.l * p.L
    xdot = sd[0] - p.L * cs * thd
    M11, M12, M22 = a, k * cs, p.mp * p.l * p.l + cs * cs * w
    c1 = -k * sn * thd * thd + p.bc * xdot
    c2 = -cs * sn * w * thd * thd - p.mp * p.g * p.l * sn - p.L * cs * p.bc * xdot
    r1 = u - c1
    r2 = -p.L * cs * u - c2
    det = M11 * M22 - M12 * M12
    return np.array([(M22 * r1 - M12 * r2) / det, (-M12 * r1 + M11 * r2) / det])


@TemplateSystem.define("PointCoordinateCartPole_")
def PointCoordinateCartPole_(T):
    class Impl(LeafSystem_[T]):
        """State ``[p, theta, pdot, thetadot]``, input ``u`` (cart force), output ``y = p``."""

        def _construct(self, params=CartPoleParams(), converter=None):  # noqa: B008
            LeafSystem_[T].__init__(self, converter)
            self._p = params
            self.DeclareContinuousState(2, 2, 0)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareStateOutputPort("state", ContinuousStateIndex(0))
            self.DeclareVectorOutputPort(
                "y", 1, lambda c, o: o.SetAtIndex(0, c.get_continuous_state_vector()[0]),
                prerequisites_of_calc={self.all_state_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._p, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            a = PointCoordinateAccelerations(self._p, x[:2], x[2:], u)
            derivatives.get_mutable_vector().SetFromVector(np.array([x[2], x[3], a[0], a[1]]))

    return Impl


PointCoordinateCartPole = PointCoordinateCartPole_[None]


def ToCartCoordinates(p, x):
    """The original state ``[x_c, theta, x_c dot, thetadot]`` of states ``[p, theta, pdot,
    thetadot]`` ``(4, K)``."""
    th, thd = x[1], x[3]
    return np.array([x[0] - p.L * np.sin(th), th, x[2] - p.L * np.cos(th) * thd, thd])
