"""Equations of motion of the free-floating flexible space robot (thesis (7.6)-(7.15), (7.36)).

Coordinates (7.4)-(7.5) ``psi = [x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``, state
``x = [psi, psidot]``:

    M(psi) psidd + H(psi, psid) + C psid + K psi = B_u u + B_1(theta0) u_bar,

with the inertia matrix and velocity-product terms of the spacecraft and the two-link arm
(:func:`drake_stableinv.robots.chain.ArmInertialTerms` on a
:class:`~drake_stableinv.robots.chain.FloatingBase`, the spacecraft's own mass and inertia added),
``B_u = [0; I_2; 0]`` (7.10), ``K``, ``C = alpha_d K`` (7.11)-(7.14) and ``B_1`` (7.40) the
optional spacecraft forces (along the body axes) and torque of the augmented dynamics (7.36).
Also the momenta, the energies and Appendix C's mass matrix (C.1)-(C.7).

Kinematics.  ``kinematics="exact"`` (default) uses the exact velocities of (6.9)-(6.10);
``"thesis"`` the velocities (6.11)-(6.14) that drop the ``-w phidot`` terms.  Appendix C's mass
matrix (:func:`AppendixCMassMatrix`, transcribed with its errata: ``B3`` printed transposed, ``h`` /
``d`` swapped in the prose) is the thesis-kinematics one; it equals the exact one at zero deflection.

Scalar types.  Single samples of any scalar type go through ``ArmInertialTerms``; float batches
(``(9, K)``, for simulation and inversion) through a vectorized implementation of the same
equations, checked against it in the tests.
"""

import numpy as np

from drake_stableinv.robots._scalar import AsVector, ObjectMath, Solve
from drake_stableinv.robots.chain import ArmInertialTerms
from drake_stableinv.robots.space_robot.params import SpaceRobotParams, _Data

__all__ = [
    "InertialTerms",
    "MassMatrix",
    "BiasTerm",
    "StiffnessMatrix",
    "DampingMatrix",
    "InputMatrix",
    "SpacecraftInputMatrix",
    "ForwardDynamics",
    "Momentum",
    "KineticEnergy",
    "PotentialEnergy",
    "AppendixCMassMatrix",
]


def _GenericInertial(params, psi, v):
    """``M``, ``H`` of arm and spacecraft through chain.ArmInertialTerms (any scalar)."""
    data = _Data(params)
    s = data.scaling
    M_hat, H_hat = ArmInertialTerms(data.arm, s * psi, s * v, base=data.base)
    M = s[:, None] * M_hat * s[None, :]
    H = s * H_hat
    M[0, 0] = M[0, 0] + params.m_x0
    M[1, 1] = M[1, 1] + params.m_x0
    M[2, 2] = M[2, 2] + params.i_x0
    return M, H


def _BatchInertial(params, psi, v, want_bias=True):
    """Vectorized ``M (K, 9, 9)`` and ``H (9, K)`` for float ``psi, v (9, K)``.

    The same construction as flexible_arm's ``_Inertial`` (point velocity of link ``i`` in the
    basis ``b(z) = [1, z, sigma_i1, sigma_i2]``, ``M = sum Q_kl J_k^T J_l + i_b a a^T``,
    ``H = sum Q_kl J_k^T (Jdot v)_l``), for the exact or the thesis kinematics.
    """
    data = _Data(params)
    n, Kn = psi.shape
    M = np.zeros((Kn, n, n))
    H = np.zeros((n, Kn))
    a = np.zeros(n)
    a[2] = 1.0
    c0, s0 = np.cos(psi[2]), np.sin(psi[2])
    ox, oy = params.d, params.h
    p = np.array([c0 * ox - s0 * oy, s0 * ox + c0 * oy])  # (2, K)
    J_b = np.zeros((2, n, Kn))
    J_b[0, 0] = 1.0
    J_b[1, 1] = 1.0
    J_b[0, 2] = -p[1]
    J_b[1, 2] = p[0]
    A_b = -(v[2] ** 2) * p
    D_b = np.zeros((2, n, Kn))
    exact = data.exact
    phi0 = np.pi / 2
    for i in range(2):
        th = 3 + i
        a[th] += 1.0
        cols = np.arange(5 + 2 * i, 7 + 2 * i)
        phi = phi0 + a @ psi
        phid = a @ v
        ez = np.array([np.cos(phi), np.sin(phi)])
        ew = np.array([-ez[1], ez[0]])
        qi, vi = psi[cols], v[cols]
        Jc = np.zeros((4, 2, n, Kn))
        Jc[0] = J_b
        Jc[1] = ew[:, None, :] * a[None, :, None]
        ez_a = ez[:, None, :] * a[None, :, None]
        for j in range(2):
            Jc[2 + j, :, cols[j]] = ew
            if exact:
                Jc[2 + j] -= qi[j][None, None, :] * ez_a
        Q = data.Q[i]
        QJ = np.einsum("kl,lanK->kanK", Q, Jc)
        M += np.einsum("kanK,kamK->Knm", Jc, QJ)
        M += data.i_b[i] * np.outer(a, a)[None]
        if want_bias:
            Ac = np.zeros((4, 2, Kn))
            Ac[0] = A_b
            Ac[1] = -(phid**2) * ez
            for j in range(2):
                if exact:
                    Ac[2 + j] = -(phid**2) * qi[j] * ew - 2.0 * phid * vi[j] * ez
                else:
                    Ac[2 + j] = -phid * vi[j] * ez
            H += np.einsum("kanK,kaK->nK", QJ, Ac)
            if not exact:
                Dc = np.zeros((4, 2, n, Kn))
                Dc[0] = D_b
                for j in range(2):
                    Dc[2 + j] = vi[j][None, None, :] * ez_a
                    Dc[2 + j, 0, cols[j]] -= phid * ez[0]
                    Dc[2 + j, 1, cols[j]] -= phid * ez[1]
                Vc = np.einsum("kanK,nK->kaK", Jc, v)
                H += np.einsum("kanK,kl,laK->nK", Dc, Q, Vc)
                D_b = np.einsum("k,kanK->anK", data.b_tip[i], Dc)
            A_b = np.einsum("k,kaK->aK", data.b_tip[i], Ac)
        J_b = np.einsum("k,kanK->anK", data.b_tip[i], Jc)
        a[cols] += data.slope[i]
    M[:, 0, 0] += params.m_x0
    M[:, 1, 1] += params.m_x0
    M[:, 2, 2] += params.i_x0
    return M, H


@ObjectMath
def InertialTerms(params: SpaceRobotParams, psi, v):
    """Mass matrix and velocity-product terms of the whole robot (spacecraft included).

    Parameters
    ----------
    params : SpaceRobotParams
    psi, v : (9,) arrays (float, AutoDiffXd or Expression)
        Coordinates (7.4) [m, rad] and their rates [m/s, rad/s].

    Returns
    -------
    M : (9, 9) array
        ``M(psi)`` [kg, kg m, kg m^2], symmetric positive definite (Appendix C).
    H : (9,) array
        ``H(psi, psidot)`` (7.15) [N, N m].
    """
    psi = AsVector(psi, 9, "psi")
    v = AsVector(v, 9, "v")
    return _GenericInertial(params, psi, v)


@ObjectMath
def MassMatrix(params: SpaceRobotParams, psi) -> np.ndarray:
    """``M(psi)``, ``(9, 9)`` [kg, kg m, kg m^2]: the symmetric positive definite inertia matrix of
    spacecraft and arm (Appendix C; with ``params.kinematics``), of the scalar type of ``psi``.

    Parameters
    ----------
    params : SpaceRobotParams
    psi : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m].

    Raises
    ------
    ValueError
        ``psi`` does not have shape ``(9,)``.
    """
    psi = AsVector(psi, 9, "psi")
    return _GenericInertial(params, psi, np.zeros(9))[0]


def StiffnessMatrix(params: SpaceRobotParams) -> np.ndarray:
    """``K`` (7.11)-(7.12), ``(9, 9)`` [N/m], read-only; nonzero only in the modal block
    ``K_q = diag(K_1, K_2)`` (rows/columns 5-8).

    Parameters
    ----------
    params : SpaceRobotParams
    """
    return _Data(params).K


def DampingMatrix(params: SpaceRobotParams) -> np.ndarray:
    """``C = alpha_d K`` (7.13)-(7.14), ``(9, 9)`` [N s/m], read-only.

    Parameters
    ----------
    params : SpaceRobotParams
        One damping ratio ``alpha_d`` for both links.
    """
    return _Data(params).C


def InputMatrix(params: SpaceRobotParams) -> np.ndarray:
    """Joint-torque distribution ``B_u = [0_(2x3), I_2, 0_(2x4)]^T`` (7.10), ``(9, 2)``, read-only:
    the torques ``u`` act on ``theta1, theta2``.

    Parameters
    ----------
    params : SpaceRobotParams
    """
    return _Data(params).Bu


@ObjectMath
def SpacecraftInputMatrix(params: SpaceRobotParams, psi) -> np.ndarray:
    """``[B_1(theta0); 0]`` (7.40), ``(9, 3)``: body-axis forces [N] and torque [N m] on the
    spacecraft mass centre; ``B_1(theta0)`` (the rotation by ``theta0``) in rows 0-2, zeros below.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot (the matrix does not depend on it).
    psi : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4); only ``theta0 = psi[2]`` [rad] is used.
    """
    psi = AsVector(psi, 9, "psi")
    c, s = np.cos(psi[2]), np.sin(psi[2])
    B = np.zeros((9, 3), dtype=psi.dtype)
    B[0, 0], B[0, 1] = c, -s
    B[1, 0], B[1, 1] = s, c
    B[2, 2] = 1.0
    return B


@ObjectMath
def BiasTerm(params: SpaceRobotParams, psi, v) -> np.ndarray:
    """``c = H(psi, psidot) + C psidot + K psi`` (7.9), ``(9,)`` [N, N m], with ``H`` of (7.15), so
    that ``M psidd + c = B_u u``.

    Parameters
    ----------
    params : SpaceRobotParams
    psi, v : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m] and their rates ``psidot`` [m/s, rad/s].
    """
    data = _Data(params)
    _, H = InertialTerms(params, psi, v)
    return H + data.K @ AsVector(psi, 9, "psi") + data.C @ AsVector(v, 9, "v")


@ObjectMath
def ForwardDynamics(params: SpaceRobotParams, psi, v, u, u_bar=None) -> np.ndarray:
    """``psidd = M^-1 (B_u u + B_1 u_bar - c)``, ``(9,)`` [m/s^2, rad/s^2]: the equations of motion
    (7.9), with the spacecraft forces of the augmented dynamics (7.36).

    Parameters
    ----------
    params : SpaceRobotParams
    psi, v : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) [m, rad] and their rates ``psidot`` [m/s, rad/s].
    u : (2,) array_like
        Joint torques [N m].
    u_bar : (3,) array_like, optional
        Body-axis forces [N] and torque [N m] on the spacecraft (7.40); None (default): none, the
        free-floating robot.

    Raises
    ------
    ValueError
        An argument of the wrong shape.
    """
    data = _Data(params)
    psi = AsVector(psi, 9, "psi")
    v = AsVector(v, 9, "v")
    u = AsVector(u, 2, "u")
    M, H = InertialTerms(params, psi, v)
    rhs = data.Bu @ u - (H + data.K @ psi + data.C @ v)
    if u_bar is not None:
        rhs = rhs + SpacecraftInputMatrix(params, psi) @ AsVector(u_bar, 3, "u_bar")
    return Solve(M, rhs)


@ObjectMath
def Momentum(params: SpaceRobotParams, psi, v) -> np.ndarray:
    """``[P_x, P_y, L]``: world linear momentum [kg m/s] and angular momentum about the world origin
    [kg m^2/s] of the whole robot, ``(3,)``; conserved without external forces.

    ``[P; L_c] = M[:3] psidot`` are the momenta conjugate to ``(x0, y0, theta0)`` (``L_c`` about
    the spacecraft mass centre); ``L = L_c + x0 P_y - y0 P_x``.

    Parameters
    ----------
    params : SpaceRobotParams
    psi, v : (9,) array_like (float, AutoDiffXd or Expression)
        The state ``x = [psi, psidot]`` (7.4)-(7.5) [m, rad, m/s, rad/s].
    """
    psi = AsVector(psi, 9, "psi")
    v = AsVector(v, 9, "v")
    p = MassMatrix(params, psi)[:3] @ v
    return np.array([p[0], p[1], p[2] + psi[0] * p[1] - psi[1] * p[0]])


@ObjectMath
def KineticEnergy(params: SpaceRobotParams, psi, v):
    """The kinetic energy of spacecraft and arm, ``1/2 psidot^T M(psi) psidot`` [J].

    Parameters
    ----------
    params : SpaceRobotParams
    psi, v : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates ``psi`` (7.4) [m, rad] and rates ``v = psidot`` [m/s, rad/s].
    """
    v = AsVector(v, 9, "v")
    return 0.5 * (v @ (MassMatrix(params, psi) @ v))


@ObjectMath
def PotentialEnergy(params: SpaceRobotParams, psi):
    """The strain energy of the two links ``1/2 psi^T K psi`` [J] (no gravity in orbit).

    Parameters
    ----------
    params : SpaceRobotParams
    psi : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) [m, rad]; only the modal ones contribute.
    """
    psi = AsVector(psi, 9, "psi")
    return 0.5 * (psi @ (_Data(params).K @ psi))


# --------------------------------------------------------------------------------------------
# Appendix C (transcription): the thesis-kinematics mass matrix
# --------------------------------------------------------------------------------------------


def AppendixCMassMatrix(params: SpaceRobotParams, psi) -> np.ndarray:
    """The inertia matrix of Appendix C, ``M = U Mbar U^T`` (C.1)-(C.7), float ``(9, 9)``.

    Transcribed with the readings of DESIGN.md: ``U`` has ``B3^T`` in its (3, 2) block (the printed
    ``B3`` is transposed) and ``h`` is the hub offset along the body vertical axis (the formulas,
    not the prose).  Appendix C drops the deflection terms of the rotational Jacobians, so this is
    the model with ``kinematics="thesis"``; it equals the exact one at zero deflection.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot (``params.kinematics`` is not used: always the thesis's kinematics).
    psi : (9,) array_like of float
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m].

    Returns
    -------
    (9, 9) ndarray
        [kg, kg m, kg m^2].
    """
    data = _Data(params)
    psi = np.asarray(psi, dtype=float)
    th0, th1, th2 = psi[2], psi[3], psi[4]
    q1 = psi[5:7]
    m1, m2 = data.modes
    l1 = params.l1
    sig1 = data.sig_tip[0]
    sig2 = data.sig_tip[1]
    me1, me2 = params.m_e1, params.m_e2
    mx0, ix0 = params.m_x0, params.i_x0
    mx1 = m1.mass + me1
    mx2 = m2.mass + me2
    ix1 = m1.hub_inertia + me1 * params.l1**2
    ix2 = m2.hub_inertia + me2 * params.l2**2
    iy1 = m1.static_moment + me1 * params.l1
    iy2 = m2.static_moment + me2 * params.l2
    N1 = m1.first_moment + me1 * params.l1 * sig1
    N2 = m2.first_moment + me2 * params.l2 * sig2
    N3 = m1.mass_integral + me1 * sig1
    N4 = m2.mass_integral + me2 * sig2
    M1 = m1.mass_matrix + me1 * np.outer(sig1, sig1)
    M2 = m2.mass_matrix + me2 * np.outer(sig2, sig2)
    ib1, ib2 = params.i_b1, params.i_b2
    h, d = params.h, params.d
    tb2 = th2 + data.slope[0] @ q1

    def f1(x):
        return h * np.cos(x) - d * np.sin(x)

    def f2(x):
        return h * np.cos(x) + d * np.sin(x)

    def f3(x):
        return -h * np.sin(x) + d * np.cos(x)

    c01, s01 = np.cos(th0 + th1), np.sin(th0 + th1)
    c012, s012 = np.cos(th0 + th1 + tb2), np.sin(th0 + th1 + tb2)
    cb2 = np.cos(tb2)
    A = iy1 + mx2 * l1
    Mb = np.zeros((9, 9))
    Mb[0, 0] = Mb[1, 1] = mx0 + mx1 + mx2
    Mb[0, 2] = -(mx1 + mx2) * f2(th0) - A * c01 - iy2 * c012
    Mb[0, 3] = -A * c01 - iy2 * c012
    Mb[0, 4] = -iy2 * c012
    Mb[0, 5:7] = -(N3 + mx2 * sig1) * c01
    Mb[0, 7:9] = -N4 * c012
    Mb[1, 2] = (mx1 + mx2) * f3(th0) - A * s01 - iy2 * s012
    Mb[1, 3] = -A * s01 - iy2 * s012
    Mb[1, 4] = -iy2 * s012
    Mb[1, 5:7] = -(N3 + mx2 * sig1) * s01
    Mb[1, 7:9] = -N4 * s012
    Mb[2, 2] = (ix0 + ix1 + ix2 + ib1 + ib2 + mx1 * (h * h + d * d) + mx2 * (h * h + d * d + l1 * l1)
                + 2 * A * f1(th1) + 2 * iy2 * f1(th1 + tb2) + 2 * iy2 * l1 * cb2)
    Mb[2, 3] = (ix1 + ix2 + ib1 + ib2 + mx2 * l1 * l1 + A * f1(th1) + iy2 * f1(th1 + tb2)
                + 2 * iy2 * l1 * cb2)
    Mb[2, 4] = ix2 + ib2 + iy2 * f1(th1 + tb2) + iy2 * l1 * cb2
    Mb[2, 5:7] = N1 + mx2 * l1 * sig1 + (N3 + mx2 * sig1) * f1(th1) + iy2 * sig1 * cb2
    Mb[2, 7:9] = N2 + N4 * l1 * cb2 + N4 * f1(th1 + tb2)
    Mb[3, 3] = ix1 + ix2 + ib1 + ib2 + mx2 * l1 * l1 + 2 * iy2 * l1 * cb2
    Mb[3, 4] = ix2 + ib2 + iy2 * l1 * cb2
    Mb[3, 5:7] = N1 + mx2 * l1 * sig1 + iy2 * sig1 * cb2
    Mb[3, 7:9] = N2 + N4 * l1 * cb2
    Mb[4, 4] = ix2 + ib2
    Mb[4, 5:7] = iy2 * sig1 * cb2
    Mb[4, 7:9] = N2
    Mb[5:7, 5:7] = M1 + mx2 * np.outer(sig1, sig1)
    Mb[5:7, 7:9] = np.outer(sig1, N4) * cb2
    Mb[7:9, 7:9] = M2
    Mb = np.triu(Mb) + np.triu(Mb, 1).T
    U = np.eye(9)
    U[5:7, 4] = data.slope[0]  # B3^T in the (3, 2) block
    return U @ Mb @ U.T


