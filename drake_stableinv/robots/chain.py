"""Inertial terms of a planar chain of flexible links, on a fixed hub or a moving planar base.

The assumed-modes kinematics and kinetic energy of thesis Sec. 6.2, shared by the two-link arm of
Chapter 6 (:mod:`drake_stableinv.robots.flexible_arm`) and the arm of the Chapter 7 space robot
(:mod:`drake_stableinv.robots.space_robot`, on a :class:`FloatingBase`):

- a point of link ``i`` is at ``r_i(z) = r_b_i + z e_z_i + w_i(z) e_w_i`` (6.9)-(6.10) with
  ``e_z_i = (cos phi_i, sin phi_i)``, ``e_w_i = (-sin phi_i, cos phi_i)``, ``r_b_{i+1} = r_i(l_i)``
  and the hub tangent angle ``phi_i = phi_{i-1} + w_{i-1}'(l_{i-1}) + theta_i``;
- its velocity is the exact derivative of (6.9)-(6.10) (``kinematics="exact"``) or (6.11)-(6.14)
  (``kinematics="thesis"``, without the ``-w phidot e_z`` terms);
- kinetic energy (6.3), (6.17)-(6.18): ``KE = sum_i 1/2 i_b_i phidot_i^2
  + 1/2 int rho*_i |v_i(z)|^2 dz`` with ``rho*_i = rho_i + m_e_i delta(z - l_i)``.

The velocity of a point of link ``i`` is written in the basis ``b(z) = [1, z, phi_i1(z), ...,
phi_iM(z)]``: ``v_i(z) = sum_k b_k(z) J_ik v``.  Then ``M = sum_i (i_b_i a_i a_i^T + sum_kl
Q_i,kl J_ik^T J_il)`` with the exact modal Gram matrix ``Q_i = int rho*_i b b^T dz`` (the integrals
(C.1)-(C.3) of Appendix C) and ``a_i`` the constant Jacobian of ``phi_i``; the velocity-product
terms follow from the same basis coefficients (``sum Q J^T Jdot v`` plus, for the thesis's
non-exact velocities, ``sum Q (Jdot - dV/dq)^T V``).
"""

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from drake_stableinv.robots._scalar import AsVector, IsGeneric, ObjectMath
from drake_stableinv.robots.assumed_modes import LinkModes

if TYPE_CHECKING:
    from drake_stableinv.robots.flexible_arm import FlexibleArmParams

__all__ = ["FloatingBase", "ArmInertialTerms"]


@dataclass(frozen=True)
class FloatingBase:
    """A planar rigid base carrying the arm (for the Chapter 7 space robot).

    The base has its own coordinates ``(x0, y0, theta0)`` [m, m, rad] placed *before* the arm's,
    ``q = [x0, y0, theta0, theta_1, ..., q_NM]``.  The hub of link 1 is at
    ``(x0, y0) + R(theta0) offset`` and link 1's hub tangent has the absolute angle
    ``theta0 + angle + theta_1``.  The base body's own mass and inertia are *not* included by
    :func:`ArmInertialTerms` (add ``diag(m0, m0, I0)`` for a base whose reference point is its mass
    centre).

    Attributes
    ----------
    offset : tuple of float
        Hub of link 1 in the base frame [m] (Appendix C's ``(h, d)``).
    angle : float
        Angle of the ``theta_1 = 0`` direction in the base frame [rad] (``pi/2`` for Fig. 7.1's
        "from the vertical axis of the body frame").
    """

    offset: tuple[float, float] = (0.0, 0.0)
    angle: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "offset", tuple(float(x) for x in self.offset))
        object.__setattr__(self, "angle", float(self.angle))
        if len(self.offset) != 2:
            raise ValueError("FloatingBase: offset must have two entries")


@dataclass(frozen=True, eq=False)
class _LinkData:
    """Precomputed data of one link of a chain."""

    modes: LinkModes
    theta: int          # index of theta_i in q
    q0: int             # index of q_i1 in q
    M: int              # number of modes
    Q: np.ndarray       # (M+2, M+2) Gram matrix int rho* b b^T
    b_tip: np.ndarray   # (M+2,) basis at z = l
    slope: np.ndarray   # (M,) phi'(l)
    i_b: float
    alpha_d: float
    rows: np.ndarray    # (M,) basis rows 2..M+1 of the modes
    cols: np.ndarray    # (M,) their columns in q


@dataclass(frozen=True, eq=False)
class _ChainData:
    """Precomputed data of a chain (cached per parameters by :func:`_Chain`)."""

    links: tuple
    n: int
    nb: int             # number of base coordinates (0 or 3)
    N: int
    exact: bool


def _LinkGram(modes: LinkModes, l: float, m_e: float):
    """``Q = int rho* b b^T dz`` (the tip mass ``m_e`` included) and ``b(l)`` of one link, in the
    basis ``b(z) = [1, z, phi_1(z), ..., phi_M(z)]`` (the integrals (C.1)-(C.3))."""
    M = modes.num_modes
    Q = np.zeros((M + 2, M + 2))
    Q[0, 0] = modes.mass
    Q[0, 1] = Q[1, 0] = modes.static_moment
    Q[1, 1] = modes.hub_inertia
    Q[0, 2:] = Q[2:, 0] = modes.mass_integral
    Q[1, 2:] = Q[2:, 1] = modes.first_moment
    Q[2:, 2:] = modes.mass_matrix
    b_tip = np.concatenate([[1.0, l], modes.tip_value])
    return Q + m_e * np.outer(b_tip, b_tip), b_tip


@functools.lru_cache(maxsize=256)
def _Chain(params: "FlexibleArmParams", floating: bool) -> _ChainData:
    """The links' modes, Gram matrices and coordinate indices (with 3 base coordinates first if
    ``floating``)."""
    N = len(params.l)
    nb = 3 if floating else 0
    links = []
    q0 = nb + N
    for i in range(N):
        Mi = params.num_modes[i]
        modes = LinkModes(kind=params.mode_kind, num_modes=Mi, l=params.l[i], rho=params.rho[i],
                          EI=params.EI[i], scale=params.mode_scale)
        Q, b_tip = _LinkGram(modes, params.l[i], params.m_e[i])
        for arr in (Q, b_tip):
            arr.setflags(write=False)
        slope = modes.tip_slope.copy()
        slope.setflags(write=False)
        links.append(_LinkData(modes=modes, theta=nb + i, q0=q0, M=Mi, Q=Q, b_tip=b_tip,
                               slope=slope, i_b=params.i_b[i], alpha_d=params.alpha_d[i],
                               rows=np.arange(2, Mi + 2), cols=np.arange(q0, q0 + Mi)))
        q0 += Mi
    return _ChainData(links=tuple(links), n=q0, nb=nb, N=N, exact=params.kinematics == "exact")


def _Inertial(chain: _ChainData, q, v, base: FloatingBase | None, want_bias: bool):
    """Mass matrix and velocity-product terms ``H(q, v)`` of the arm (base body excluded)."""
    n = chain.n
    dt = object if IsGeneric(q, v) else float
    M = np.zeros((n, n), dtype=dt)
    h = np.zeros(n, dtype=dt)
    a = np.zeros(n)  # Jacobian of the current hub angle (constant)
    J_b = np.zeros((2, n), dtype=dt)  # velocity Jacobian of the current hub point
    A_b = np.zeros(2, dtype=dt)       # its velocity-product acceleration Jdot v
    D_b = np.zeros((2, n), dtype=dt)  # Jdot - dV/dq (nonzero only for the thesis kinematics)
    phi0 = 0.0
    if base is not None:
        a[2] = 1.0
        phi0 = base.angle
        c0, s0 = np.cos(q[2]), np.sin(q[2])
        ox, oy = base.offset
        p = np.array([c0 * ox - s0 * oy, s0 * ox + c0 * oy])
        J_b[0, 0] = 1.0
        J_b[1, 1] = 1.0
        J_b[0, 2] = -p[1]
        J_b[1, 2] = p[0]
        A_b = -(v[2] * v[2]) * p
    exact = chain.exact
    for link in chain.links:
        a[link.theta] += 1.0
        Mi, q0, K = link.M, link.q0, link.M + 2
        sl = slice(q0, q0 + Mi)
        rows, cols = link.rows, link.cols
        phi = phi0 + a @ q
        phid = a @ v
        c, s = np.cos(phi), np.sin(phi)
        ez = np.array([c, s])
        ew = np.array([-s, c])
        qi, vi = q[sl], v[sl]
        # Basis coefficients of the point velocity Jacobian, J(z) = sum_k b_k(z) Jc[k].
        Jc = np.zeros((K, 2, n), dtype=dt)
        Jc[0] = J_b
        Jc[1] = ew[:, None] * a[None, :]
        Jc[rows, 0, cols] = ew[0]
        Jc[rows, 1, cols] = ew[1]
        ez_a = ez[:, None] * a[None, :]
        if exact and Mi:
            Jc[2:] -= qi[:, None, None] * ez_a[None]
        Jf = Jc.reshape(K, 2 * n)
        QJ = (link.Q @ Jf).reshape(2 * K, n)
        M += Jc.reshape(2 * K, n).T @ QJ
        if link.i_b:
            M += link.i_b * (a[:, None] * a[None, :])
        if want_bias:
            # Velocity-product accelerations Jdot v, in the same basis.
            Ac = np.zeros((K, 2), dtype=dt)
            Ac[0] = A_b
            Ac[1] = -(phid * phid) * ez
            if Mi:
                if exact:
                    Ac[2:] = (-(phid * phid) * qi[:, None] * ew[None, :]
                              - (2.0 * phid) * vi[:, None] * ez[None, :])
                else:
                    Ac[2:] = -phid * vi[:, None] * ez[None, :]
            h += QJ.T @ Ac.reshape(2 * K)
            if not exact:
                # Thesis velocities are not exact derivatives: add (Jdot - dV/dq)^T V.
                Dc = np.zeros((K, 2, n), dtype=dt)
                Dc[0] = D_b
                if Mi:
                    Dc[2:] = vi[:, None, None] * ez_a[None]
                    Dc[rows, 0, cols] -= phid * ez[0]
                    Dc[rows, 1, cols] -= phid * ez[1]
                Df = Dc.reshape(K, 2 * n)
                Vc = (Jf.reshape(2 * K, n) @ v).reshape(K, 2)
                h += Df.reshape(2 * K, n).T @ (link.Q @ Vc).reshape(2 * K)
                D_b = (link.b_tip @ Df).reshape(2, n)
            A_b = link.b_tip @ Ac
        J_b = (link.b_tip @ Jf).reshape(2, n)
        a[sl] += link.slope
    return M, h


@ObjectMath
def ArmInertialTerms(params: "FlexibleArmParams", q, v, base: FloatingBase | None = None):
    """Mass matrix and Coriolis/centrifugal terms of the arm, optionally on a moving base.

    ``KE = 1/2 v^T M(q) v`` and ``d/dt dKE/dv - dKE/dq = M vdot + H(q, v)``.

    Parameters
    ----------
    params : FlexibleArmParams
        The arm (:class:`~drake_stableinv.robots.flexible_arm.FlexibleArmParams`).
    q, v : (n,) arrays of float, AutoDiffXd or Expression
        Coordinates and velocities; without ``base`` the arm's layout
        ``[theta_1, ..., theta_N, q_11, ..., q_NM_N]`` (thesis (6.19)), with
        ``base`` the base's ``(x0, y0, theta0)`` first: ``n = 3 + N + sum M_i``.
    base : FloatingBase or None
        ``None``: the hub of link 1 is fixed at the origin and ``theta_1`` is measured from the
        world x axis.

    Returns
    -------
    M : (n, n) array
        Symmetric positive (semi)definite mass matrix of the links, hubs and tip masses
        [kg, kg m, kg m^2] (the base body's own inertia is excluded).
    H : (n,) array
        Velocity-product terms (no stiffness, damping or input).
    """
    chain = _Chain(params, base is not None)
    q = AsVector(q, chain.n, "q")
    v = AsVector(v, chain.n, "v")
    return _Inertial(chain, q, v, base, True)


