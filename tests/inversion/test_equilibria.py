"""Equilibria of the reference dynamics at rest: the branch connected to the start.
"""

import numpy as np
import pytest

import drake_stableinv as dsi


class _CurvedBranch:
    """Reference dynamics stand-in with equilibria on two branches: ``z = y^2`` and ``z = -1``
    (``zdot = (z - y^2)(z + 1)``, one input, ``u = 0``)."""

    max_order = 0
    num_inputs = 1
    jacobian_uses_u_guess = False

    def __init__(self):
        self.calls = 0

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
        from types import SimpleNamespace

        self.calls += 1
        y2 = Y[0, 0] ** 2
        zdot = (z - y2) * (z + 1.0)
        K = z.shape[1]
        J = (2.0 * z[0] + 1.0 - y2).reshape(K, 1, 1) if jacobian else None
        return SimpleNamespace(zdot=zdot, zdot_z=J, u=np.zeros((1, K)), x=z.copy())


def test_equilibrium_shortcut_only_on_a_straight_branch(monkeypatch):
    """The end equilibrium: a direct Newton solve is kept only when the segment to it consists of
    equilibria (then it is the continuation's answer); on a curved branch the continuation runs."""
    from drake_stableinv.inversion import equilibria as eq

    rd = _CurvedBranch()
    z, _ = eq._FindEquilibrium(rd, np.array([1.5]), np.array([0.0]), np.zeros(1), np.zeros(1), "t")
    assert z == pytest.approx([2.25], abs=1e-12)  # on z = y^2, not z = -1
    assert not eq._OnStraightBranch(rd, np.array([1.5]), np.array([0.0]), np.zeros(1),
                                    np.array([2.25]), np.zeros(1))
    # A flexible arm at rest: deflections zero for every joint angle, z affine in y.
    from drake_stableinv.inversion.analysis import ReportFromLinearization
    from drake_stableinv.inversion.reference_dynamics import MakeReferenceDynamics
    from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams

    arm = FlexibleArm(TwoLinkParams().ToArmParams())
    ctx = arm.CreateDefaultContext()
    arm.GetInputPort("u").FixValue(ctx, np.zeros(2))
    u_port, y_port = arm.GetInputPort("u"), arm.GetOutputPort("y")
    report = ReportFromLinearization(dsi.inversion.analysis.LinearizeAt(arm, ctx, u_port, y_port))
    mech = MakeReferenceDynamics(arm, report, ctx, u_port, y_port, "mechanical", "auto")
    z_a = mech.Coordinates(np.zeros((arm.num_continuous_states(), 1)))[:, 0]
    y, y0, u0 = np.array([0.5, -0.7]), np.zeros(2), np.zeros(2)
    z_fast, ev_fast = eq._FindEquilibrium(mech, y, y0, z_a, u0, "arm")
    assert np.abs(z_fast - z_a).max() > 1e-2  # not a constant branch
    assert eq._OnStraightBranch(mech, y, y0, z_a, z_fast, u0)
    monkeypatch.setattr(eq, "_OnStraightBranch", lambda *args, **kw: False)
    z_cont, ev_cont = eq._FindEquilibrium(mech, y, y0, z_a, u0, "arm")
    np.testing.assert_allclose(z_fast, z_cont, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ev_fast.zdot_z, ev_cont.zdot_z, rtol=1e-10, atol=1e-10)
    assert np.abs(ev_fast.zdot).max() < 1e-12
