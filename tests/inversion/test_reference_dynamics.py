"""The two constructions of the reference dynamics (mechanical and Drake system) agree.
"""

import numpy as np

import drake_stableinv as dsi
from drake_stableinv.inversion.reference_dynamics import (
    MechanicalReferenceDynamics,
    SystemReferenceDynamics,
)
from drake_stableinv.inversion.sweep import SplitBoundaryRows
from tests.systems import TwoMassParams, TwoMassPlant


def test_reference_dynamics_constructions_agree():
    """Mechanical (M, c) and Drake-system (f, g by AutoDiff) reference dynamics: same Phi, U and
    Jacobians at random points, and the zero dynamics has the invariant zeros as eigenvalues."""
    rng = np.random.default_rng(3)
    plant = TwoMassPlant(TwoMassParams(G=0.7), False)
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, [0.7])
    report = dsi.AnalyzeZeroDynamics(plant, ctx)
    mech = MechanicalReferenceDynamics(plant, fast_path="none")
    syst = SystemReferenceDynamics(plant, ctx, plant.get_input_port(0), plant.GetOutputPort("y"),
                                   report, fast_path="none")
    K = 5
    Y = rng.uniform(-0.5, 0.5, (3, 1, K))
    x = mech.State(Y, rng.uniform(-0.3, 0.3, (2, K)))
    ev_m = mech.Evaluate(Y, mech.Coordinates(x), jacobian=True)
    ev_s = syst.Evaluate(Y, syst.Coordinates(x), jacobian=True, u_guess=ev_m.u)
    np.testing.assert_allclose(ev_s.x, x, atol=1e-12)
    np.testing.assert_allclose(ev_s.u, ev_m.u, rtol=1e-10, atol=1e-10)
    # the internal states differ by an orthogonal change of basis: z_m = T z_s, X_m T = X_s
    Tm = np.linalg.lstsq(mech.StateJacobian(), syst.StateJacobian(), rcond=None)[0]
    np.testing.assert_allclose(mech.StateJacobian() @ Tm, syst.StateJacobian(), atol=1e-12)
    np.testing.assert_allclose(Tm @ ev_s.zdot, ev_m.zdot, rtol=1e-9, atol=1e-9)
    for k in range(K):
        np.testing.assert_allclose(Tm @ ev_s.zdot_z[k] @ np.linalg.inv(Tm), ev_m.zdot_z[k],
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(ev_s.u_z[k] @ np.linalg.inv(Tm), ev_m.u_z[k], rtol=1e-6,
                                   atol=1e-6)
        np.testing.assert_allclose(ev_s.u_Y[k], ev_m.u_Y[k], rtol=1e-6, atol=1e-6)
    # Zero dynamics at the start equilibrium: the eigenvalues of the report (invariant zeros).
    Y0 = np.zeros((3, 1, 1))
    for rd in (mech, syst):
        ev = rd.Evaluate(Y0, rd.Coordinates(report.linearization.x0[:, None]), jacobian=True,
                         u_guess=np.array([[0.7]]))
        np.testing.assert_allclose(ev.u, [[0.7]], atol=1e-12)
        np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(ev.zdot_z[0])),
                                   np.sort_complex(report.eigenvalues), atol=1e-7)
    # One saddle: (A.6)-(A.9) keep the unstable direction at t_a and the stable one at t_b.
    A = ev.zdot_z[0]
    C_s, C_u = SplitBoundaryRows(A, "unstable"), SplitBoundaryRows(A, "stable")
    w, V = np.linalg.eig(A)
    assert C_s.shape == (1, 2) and C_u.shape == (1, 2)
    assert abs(C_s @ V[:, np.argmax(w.real)]).max() < 1e-12
    assert abs(C_u @ V[:, np.argmin(w.real)]).max() < 1e-12
