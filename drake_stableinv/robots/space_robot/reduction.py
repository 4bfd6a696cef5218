"""The exact zero-momentum reduction of the space robot, its tip coordinates and linearizations.

Without external forces the linear momentum and the angular momentum are conserved; from rest they
are zero, and the three momentum equations ``M_vv vdot + M_vr rdot = 0`` (``r = [theta, q]``,
``v = [x0, y0, theta0]``) eliminate the spacecraft: ``vdot = J_v(r) rdot`` in the body frame.  The
arm then obeys the mechanical system

    M_r(r) rdd + c_r(r, rd) = B u,     M_r = M_rr - M_rv M_vv^-1 M_vr,
    c_r = H_r - M_rv M_vv^-1 H_v + K q + C qd       (H at psid = (J_v rd, rd)),

which is independent of ``(x0, y0, theta0)`` (symmetry).  Also: the decoupling matrix (2.13) of the
reduced model; the chart ``s = [y, q]`` of the thesis's inverse kinematics (7.41)-(7.43), in which
the output is linear in the state; the linearization of the reduced model at a rest configuration
and the thesis's augmented-output-plus-nonholonomic-constraint construction (7.46)-(7.51)
(:func:`ThesisLinearZeroDynamics`), which it equals.
"""

from dataclasses import dataclass

import numpy as np

from drake_stableinv.robots._scalar import AsVector, ObjectMath, Solve, Solve2
from drake_stableinv.robots.space_robot.dynamics import InertialTerms, MassMatrix, _BatchInertial
from drake_stableinv.robots.space_robot.geometry import (
    InverseKinematics,
    TipJacobian,
    TipPosition,
    TipVelocityProduct,
)
from drake_stableinv.robots.space_robot.params import SpaceRobotParams, _Data

__all__ = [
    "ReducedMassMatrix",
    "ReducedBiasTerm",
    "ReducedInputMatrix",
    "ReducedForwardDynamics",
    "SpacecraftVelocityJacobian",
    "SpacecraftRates",
    "DecouplingMatrix",
    "FullStateFromReduced",
    "ReducedFromTipCoordinates",
    "TipCoordinatesFromReduced",
    "ReducedLinearization",
    "LinearZeroDynamics",
    "ThesisLinearZeroDynamics",
]


def FullStateFromReduced(params: SpaceRobotParams, r, rdot, pose=(0.0, 0.0, 0.0)):
    """``(psi, psidot)`` of the full robot with the spacecraft at ``pose = (x0, y0, theta0)`` and
    zero momentum: ``vdot = R(theta0) J_v(r) rdot`` (float).

    Parameters
    ----------
    params : SpaceRobotParams
    r, rdot : (6,) array_like of float
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and
        their rates [rad/s, m/s].
    pose : (3,) array_like of float
        Spacecraft pose ``(x0, y0, theta0)`` [m, m, rad] (default the origin).

    Returns
    -------
    psi, psidot : (9,) ndarrays
        Zero linear and angular momentum (:func:`Momentum`).
    """
    r = np.asarray(r, dtype=float)
    rdot = np.asarray(rdot, dtype=float)
    psi = np.concatenate([np.asarray(pose, dtype=float), r])
    vb = SpacecraftVelocityJacobian(params, r) @ rdot
    c, s = np.cos(pose[2]), np.sin(pose[2])
    vw = np.array([c * vb[0] - s * vb[1], s * vb[0] + c * vb[1], vb[2]])
    return psi, np.concatenate([vw, rdot])


def _PsiOfR(r):
    """``psi = [0, 0, 0, r]`` (the reduced model is invariant under the spacecraft pose)."""
    if r.ndim == 1:
        z = np.zeros(3, dtype=r.dtype)
        return np.concatenate([z, r])
    return np.concatenate([np.zeros((3,) + r.shape[1:], dtype=r.dtype), r])


def _ReducedTermsGeneric(params, r, rdot):
    """``M_r``, ``c_r``, ``J_v`` of ``(6,)`` ``r``, ``rdot`` of any scalar type."""
    psi = _PsiOfR(r)
    M0 = MassMatrix(params, psi)
    Mvv, Mvr = M0[:3, :3], M0[:3, 3:]
    Jv = -Solve(Mvv, Mvr)  # (3, 6)
    vv = Jv @ rdot
    M, H = InertialTerms(params, psi, np.concatenate([vv, rdot]))
    Mvv, Mvr, Mrr = M[:3, :3], M[:3, 3:], M[3:, 3:]
    X = Solve(Mvv, np.column_stack([Mvr, H[:3]]))
    Mr = Mrr - Mvr.T @ X[:, :6]
    data = _Data(params)
    cr = H[3:] - Mvr.T @ X[:, 6] + data.K[3:, 3:] @ r + data.C[3:, 3:] @ rdot
    return Mr, cr, Jv


def _ReducedTermsBatch(params, r, rdot, want_bias=True):
    """Batched ``M_r (K, 6, 6)``, ``c_r (6, K)``, ``J_v (K, 3, 6)`` for float ``(6, K)``."""
    psi = _PsiOfR(r)
    M0, _ = _BatchInertial(params, psi, np.zeros_like(psi), want_bias=False)
    Mvv, Mvr = M0[:, :3, :3], M0[:, :3, 3:]
    Jv = -np.linalg.solve(Mvv, Mvr)
    Mr = M0[:, 3:, 3:] + np.einsum("Kvi,Kvj->Kij", Mvr, Jv)
    if not want_bias:
        return Mr, None, Jv
    vv = np.einsum("Kvi,iK->vK", Jv, rdot)
    _, H = _BatchInertial(params, psi, np.concatenate([vv, rdot]))
    data = _Data(params)
    # c_r = H_r - Mvr^T Mvv^-1 H_v = H_r + Jv^T H_v
    cr = H[3:] + np.einsum("Kvi,vK->iK", Jv, H[:3]) + data.K[3:, 3:] @ r + data.C[3:, 3:] @ rdot
    return Mr, cr, Jv


@ObjectMath
def ReducedMassMatrix(params: SpaceRobotParams, r) -> np.ndarray:
    """``M_r(r) = M_rr - M_rv M_vv^-1 M_vr``, ``(6, 6)`` [kg m^2, kg m, kg]: the symmetric positive
    definite mass matrix of the zero-momentum reduction, independent of the spacecraft pose.

    Parameters
    ----------
    params : SpaceRobotParams
    r : (6,) array_like (float, AutoDiffXd or Expression)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m].
    """
    r = AsVector(r, 6, "r")
    return _ReducedTermsGeneric(params, r, np.zeros(6))[0]


@ObjectMath
def ReducedBiasTerm(params: SpaceRobotParams, r, rdot) -> np.ndarray:
    """``c_r(r, rdot)``, ``(6,)`` [N m, N m, N, N, N, N]: ``M_r rdd + c_r = B u`` on the
    zero-momentum manifold.

    ``c_r = H_r - M_rv M_vv^-1 H_v + K q + C qdot`` with ``H`` at ``psidot = (J_v rdot, rdot)``
    (module docstring).

    Parameters
    ----------
    params : SpaceRobotParams
    r, rdot : (6,) array_like (float, AutoDiffXd or Expression)
        Arm coordinates [rad, m] and their rates [rad/s, m/s].
    """
    r = AsVector(r, 6, "r")
    rdot = AsVector(rdot, 6, "rdot")
    return _ReducedTermsGeneric(params, r, rdot)[1]


def ReducedInputMatrix(params: SpaceRobotParams) -> np.ndarray:
    """``B = [I_2; 0]``, ``(6, 2)``, read-only: the joint-torque distribution of the zero-momentum
    reduction (the last six rows of ``B_u``).

    Parameters
    ----------
    params : SpaceRobotParams
    """
    return _Data(params).Bu[3:]


@ObjectMath
def ReducedForwardDynamics(params: SpaceRobotParams, r, rdot, u) -> np.ndarray:
    """``rdd = M_r^-1 (B u - c_r)``, ``(6,)`` [rad/s^2, m/s^2]: exact for the free-floating robot at
    zero linear and angular momentum.

    Parameters
    ----------
    params : SpaceRobotParams
    r, rdot : (6,) array_like (float, AutoDiffXd or Expression)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and
        their rates [rad/s, m/s].
    u : (2,) array_like
        Joint torques [N m].

    Raises
    ------
    ValueError
        An argument of the wrong shape.
    """
    r = AsVector(r, 6, "r")
    rdot = AsVector(rdot, 6, "rdot")
    u = AsVector(u, 2, "u")
    Mr, cr, _ = _ReducedTermsGeneric(params, r, rdot)
    return Solve(Mr, ReducedInputMatrix(params) @ u - cr)


def _ReducedForwardBatch(params, r, rdot, u):
    """Batched ``rdd (6, K)`` for float ``r, rdot (6, K)``, ``u (2, K)``."""
    Mr, cr, _ = _ReducedTermsBatch(params, r, rdot)
    rhs = (ReducedInputMatrix(params) @ u - cr).T[:, :, None]
    return np.linalg.solve(Mr, rhs)[:, :, 0].T


@ObjectMath
def SpacecraftVelocityJacobian(params: SpaceRobotParams, r) -> np.ndarray:
    """``J_v(r)``, ``(3, 6)`` [m/rad, m/m; rad/rad, rad/m]: ``[xdot0, ydot0]`` in the *body* frame
    and ``thetadot0`` from ``rdot`` at zero momentum, ``J_v = -M_vv^-1 M_vr`` at ``theta0 = 0``;
    rotate the first two rows by ``theta0`` for world-frame rates (:func:`SpacecraftRates`).

    Parameters
    ----------
    params : SpaceRobotParams
    r : (6,) array_like (float, AutoDiffXd or Expression)
        Arm coordinates [rad, m].
    """
    r = AsVector(r, 6, "r")
    return _ReducedTermsGeneric(params, r, np.zeros(6))[2]


def DecouplingMatrix(params: SpaceRobotParams, r) -> np.ndarray:
    """``beta(r) = (dy/dr) M_r(r)^-1 B`` (2.13) [(m/s^2) / (N m)] of the reduced model:
    ``ydd = beta u + ...``; ``(2, 2)``, or ``(K, 2, 2)`` for ``r (6, K)`` (float).  Singular where
    the vector relative degree (2, 2) is lost.

    Parameters
    ----------
    params : SpaceRobotParams
    r : (6,) or (6, K) array_like of float
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m].
    """
    r = np.asarray(r, dtype=float)
    single = r.ndim == 1
    R = r[:, None] if single else r
    Mr, _, _ = _ReducedTermsBatch(params, R, np.zeros_like(R), want_bias=False)
    B = np.broadcast_to(ReducedInputMatrix(params), (R.shape[1], 6, 2))
    beta = np.einsum("ijK,Kjk->Kik", TipJacobian(params, R), np.linalg.solve(Mr, B))
    return beta[0] if single else beta


def SpacecraftRates(params: SpaceRobotParams, theta0, r, rdot) -> np.ndarray:
    """World-frame spacecraft rates ``[xdot0, ydot0, thetadot0]`` at zero momentum; batched:
    ``theta0 (K,)``, ``r, rdot (6, K)`` give ``(3, K)``.

    Parameters
    ----------
    params : SpaceRobotParams
    theta0 : float or (K,) array_like
        Spacecraft attitude [rad] (orients the body-frame velocity).
    r, rdot : (6,) or (6, K) array_like of float
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and
        their rates [rad/s, m/s].

    Returns
    -------
    (3,) or (3, K) ndarray
        ``[xdot0, ydot0, thetadot0]`` [m/s, m/s, rad/s], ``R(theta0) J_v(r) rdot``.
    """
    r = np.asarray(r, dtype=float)
    rdot = np.asarray(rdot, dtype=float)
    single = r.ndim == 1
    if single:
        r, rdot, theta0 = r[:, None], rdot[:, None], np.atleast_1d(theta0)
    _, _, Jv = _ReducedTermsBatch(params, r, rdot, want_bias=False)
    vb = np.einsum("Kvi,iK->vK", Jv, rdot)
    c, s = np.cos(theta0), np.sin(theta0)
    out = np.array([c * vb[0] - s * vb[1], s * vb[0] + c * vb[1], vb[2]])
    return out[:, 0] if single else out


# --------------------------------------------------------------------------------------------
# Tip coordinates s = [y, q] (the chart of the inverse kinematics (7.41)-(7.43))
# --------------------------------------------------------------------------------------------


def ReducedFromTipCoordinates(params: SpaceRobotParams, s, sdot, out_of_reach: str = "raise"):
    """``(r, rdot)`` from ``s = [y, q]``, ``sdot`` (float, trailing sample axes allowed).

    The inverse of :func:`TipCoordinatesFromReduced`, through :func:`InverseKinematics` (elbow
    branch of (7.42)) and ``thetadot = (dy/dtheta)^-1 (ydot - (dy/dq) qdot)``.

    Parameters
    ----------
    params : SpaceRobotParams
    s, sdot : (6,) or (6, K) array_like of float
        Tip coordinates ``[y1, y2, q11, q12, q21, q22]`` [m] and their rates [m/s].
    out_of_reach : {"raise", "nan"}
        As in :func:`InverseKinematics`: raise, or return NaN joint angles and rates where ``y``
        is out of reach.

    Returns
    -------
    r, rdot : ndarrays, the shape of ``s``
        ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and rates [rad/s, m/s].

    Raises
    ------
    ValueError
        ``y`` out of reach (``out_of_reach="raise"``).
    """
    s = np.asarray(s, dtype=float)
    sdot = np.asarray(sdot, dtype=float)
    theta = InverseKinematics(params, s[:2], s[2:], out_of_reach)
    r = np.concatenate([theta, s[2:]], axis=0)
    J = TipJacobian(params, r)
    Jt, Jq = J[:, :2], J[:, 2:]
    if r.ndim == 1:
        thd = np.linalg.solve(Jt, sdot[:2] - Jq @ sdot[2:])
    else:
        rhs = sdot[:2] - np.einsum("ijK,jK->iK", Jq, sdot[2:])
        thd = np.linalg.solve(np.moveaxis(Jt, -1, 0), rhs.T[:, :, None])[:, :, 0].T
    return r, np.concatenate([thd, sdot[2:]], axis=0)


def TipCoordinatesFromReduced(params: SpaceRobotParams, r, rdot):
    """``(s, sdot)`` from ``(r, rdot)`` (float or generic, trailing sample axes allowed).

    Parameters
    ----------
    params : SpaceRobotParams
    r, rdot : (6,) or (6, K) array_like
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and
        their rates [rad/s, m/s].

    Returns
    -------
    s, sdot : ndarrays, the shape of ``r``
        ``s = [y, q]`` (:func:`TipPosition`) [m] and ``sdot = [(dy/dr) rdot, qdot]`` [m/s].
    """
    r = np.asarray(r)
    rdot = np.asarray(rdot)
    y = TipPosition(params, r)
    J = TipJacobian(params, r)
    yd = J @ rdot if r.ndim == 1 else np.einsum("ijK,jK->iK", J, rdot)
    return np.concatenate([y, r[2:]], axis=0), np.concatenate([yd, rdot[2:]], axis=0)


def _TipCoordinateDerivativesBatch(params, x, u):
    """``xdot`` of the tip-coordinate plant, ``x (12, K)``, ``u (2, K)``."""
    s, sd = x[:6], x[6:]
    with np.errstate(invalid="ignore"):
        r, rd = ReducedFromTipCoordinates(params, s, sd, out_of_reach="nan")
    bad = ~np.all(np.isfinite(r), axis=0)
    if np.any(bad):  # out of reach: NaN derivatives there (keep the linear algebra finite)
        r[:, bad] = 0.0
        rd[:, bad] = 0.0
        r[1, bad] = 1.0
    rdd = _ReducedForwardBatch(params, r, rd, u)
    J = TipJacobian(params, r)
    ydd = np.einsum("ijK,jK->iK", J, rdd) + TipVelocityProduct(params, r, rd)
    out = np.concatenate([sd, ydd, rdd[2:]], axis=0)
    out[6:, bad] = np.nan
    return out


@ObjectMath
def _TipCoordinateDerivativesGeneric(params, x, u):
    """``xdot`` of the tip-coordinate plant for one ``x (12,)``, ``u (2,)`` of any scalar type."""
    s, sd = x[:6], x[6:]
    theta = InverseKinematics(params, s[:2], s[2:])
    r = np.concatenate([theta, s[2:]])
    J = TipJacobian(params, r)
    Jt, Jq = J[:, :2], J[:, 2:]
    thd = Solve2(Jt, sd[:2] - Jq @ sd[2:])
    rd = np.concatenate([thd, sd[2:]])
    rdd = ReducedForwardDynamics(params, r, rd, u)
    ydd = J @ rdd + TipVelocityProduct(params, r, rd)
    return np.concatenate([sd, ydd, rdd[2:]])


# --------------------------------------------------------------------------------------------
# Linearizations: reduced model and the thesis's construction (7.46)-(7.51)
# --------------------------------------------------------------------------------------------


def ReducedLinearization(params: SpaceRobotParams, theta):
    """``xdot = A x + B u``, ``y - y(theta) = C x`` of the reduced model at rest at
    ``r = [theta, 0]`` (``x = [r, rdot]`` minus the rest point).

    Parameters
    ----------
    params : SpaceRobotParams
    theta : (2,) array_like of float
        Joint angles of the rest point [rad] (``q = 0``).

    Returns
    -------
    A : (12, 12), B : (12, 2), C : (2, 12) ndarrays
    """
    r0 = np.concatenate([np.asarray(theta, dtype=float), np.zeros(4)])
    Mr = ReducedMassMatrix(params, r0)
    data = _Data(params)
    K, Cd = data.K[3:, 3:], data.C[3:, 3:]
    Minv = np.linalg.inv(Mr)
    A = np.block([[np.zeros((6, 6)), np.eye(6)], [-Minv @ K, -Minv @ Cd]])
    B = np.vstack([np.zeros((6, 2)), Minv @ ReducedInputMatrix(params)])
    C = np.hstack([TipJacobian(params, r0), np.zeros((2, 6))])
    return A, B, C


@dataclass(frozen=True)
class LinearZeroDynamics:
    """Linearized zero dynamics ``M1 qdd + M2 qd + M3 q + M4 ydd_d = 0`` (7.50) and the inverse
    input ``u_d = G_q qdd + G_y ydd_d`` (linearized (7.45)), at a rest configuration.

    Attributes
    ----------
    M1, M2, M3 : (4, 4) ndarrays
    M4 : (4, 2) ndarray
    A_q : (8, 8) ndarray
        ``qbar = [q, qdot]``: ``qbar_dot = A_q qbar + B_q ydd_d`` (7.51).
    B_q : (8, 2) ndarray
    G_q, G_y : ndarrays
        ``(2, 4)`` and ``(2, 2)``.
    M_theta, M_y : ndarrays
        ``(2, 4)`` and ``(2, 2)``.  Linearized inverse kinematics
        ``theta = theta_lin + M_y (y - y_lin) + M_theta q`` (7.43).
    J_v : (3, 6) ndarray
        Spacecraft rates ``vdot = J_v rdot`` at zero momentum (world frame at ``theta0_lin``).
    theta, theta0 : tuple of float
        The linearization point [rad].
    y : (2,) ndarray
        The output there [m].
    """

    M1: np.ndarray
    M2: np.ndarray
    M3: np.ndarray
    M4: np.ndarray
    A_q: np.ndarray
    B_q: np.ndarray
    G_q: np.ndarray
    G_y: np.ndarray
    M_theta: np.ndarray
    M_y: np.ndarray
    J_v: np.ndarray
    theta: tuple
    theta0: float
    y: np.ndarray


def ThesisLinearZeroDynamics(params: SpaceRobotParams, theta_lin, theta0_lin) -> LinearZeroDynamics:
    """The thesis's construction (7.46)-(7.51) at ``q = 0``, ``theta = theta_lin``, spacecraft
    attitude ``theta0_lin``: linearize the inverse dynamics (7.44)-(7.46) of the augmented system
    (``v`` as an output, ``u_bar = 0`` as a constraint) and eliminate ``vdd`` with (7.49).

    Uses the full mass matrix ``M^0`` (9 x 9) at the linearization point and the linearized
    inverse kinematics (7.43).  (Equivalent to the linearization of the zero-momentum reduction,
    as the tests verify; the result does not depend on ``theta0_lin`` except ``J_v``.)

    Parameters
    ----------
    params : SpaceRobotParams
    theta_lin : (2,) array_like of float
        Joint angles of the linearization point [rad] (thesis: (25, 45) deg).
    theta0_lin : float
        Spacecraft attitude of the linearization point [rad] (thesis: 30 deg).

    Returns
    -------
    LinearZeroDynamics
    """
    theta_lin = np.asarray(theta_lin, dtype=float)
    psi0 = np.concatenate([[0.0, 0.0, float(theta0_lin)], theta_lin, np.zeros(4)])
    M = MassMatrix(params, psi0)
    data = _Data(params)
    r0 = psi0[3:]
    Jy = TipJacobian(params, r0)
    Jt, Jq = Jy[:, :2], Jy[:, 2:]
    M_y = np.linalg.inv(Jt)
    M_th = -M_y @ Jq
    M11, M12, M13 = M[:3, :3], M[:3, 3:5], M[:3, 5:]
    M21, M22, M23 = M[3:5, :3], M[3:5, 3:5], M[3:5, 5:]
    M31, M32, M33 = M[5:, :3], M[5:, 3:5], M[5:, 5:]
    Cq, Kq = data.C[5:, 5:], data.K[5:, 5:]
    # (7.49): vdd = -M11^-1 [(M12 M_theta + M13) qdd + M12 M_y ydd]
    Vq = -np.linalg.solve(M11, M12 @ M_th + M13)
    Vy = -np.linalg.solve(M11, M12 @ M_y)
    # (7.47) with (7.49) -> (7.50)
    M1 = M32 @ M_th + M33 + M31 @ Vq
    M4 = M32 @ M_y + M31 @ Vy
    M2, M3 = Cq.copy(), Kq.copy()
    # linearized (7.45): u = (M22 M_theta + M23) qdd + M22 M_y ydd + M21 vdd
    G_q = M22 @ M_th + M23 + M21 @ Vq
    G_y = M22 @ M_y + M21 @ Vy
    A_q = np.block([[np.zeros((4, 4)), np.eye(4)],
                    [-np.linalg.solve(M1, M3), -np.linalg.solve(M1, M2)]])
    B_q = np.vstack([np.zeros((4, 2)), -np.linalg.solve(M1, M4)])
    J_v = -np.linalg.solve(M11, M[:3, 3:])
    return LinearZeroDynamics(M1=M1, M2=M2, M3=M3, M4=M4, A_q=A_q, B_q=B_q, G_q=G_q, G_y=G_y,
                              M_theta=M_th, M_y=M_y, J_v=J_v, theta=tuple(theta_lin),
                              theta0=float(theta0_lin), y=TipPosition(params, r0))
