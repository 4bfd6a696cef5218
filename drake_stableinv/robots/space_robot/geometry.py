"""Geometry of the space robot: the output (7.16)-(7.17), its derivatives, the inverse kinematics
(7.41)-(7.43) and the outlines for drawing.

The output is the tip position relative to the hub of link 1 in the body frame,
``y = [y1, y2]`` with ``y2`` along the body vertical axis and ``y1`` along the direction a positive
joint rotation moves the tip (the body ``-x`` axis, as (7.16) prints ``y1 = l1 sin(...) + ...``):

- ``output="exact"`` (default): the true tip ``r_2(l2)`` of the kinematics (6.9)-(6.10),
  ``Y = e^{i phi1} (l1 + i w1(l1)) + e^{i phi2} (l2 + i w2(l2))`` (``Y = y2 + i y1``);
- ``output="thesis"``: (7.16)-(7.17), ``Y = l1 e^{i(theta1 + w1/l1)} + l2 e^{i(phi2 + w2/l2)}``.

The two agree to first order in the deflection.  The functions take the arm coordinates
``r = [theta1, theta2, q11, q12, q21, q22]`` (or the full ``psi``) with optional trailing sample
axes.
"""

import numpy as np

from drake_stableinv.robots._scalar import IsGeneric, ObjectMath
from drake_stableinv.robots.space_robot.params import SpaceRobotParams, _Data

__all__ = [
    "TipPosition",
    "TipJacobian",
    "TipVelocityProduct",
    "InverseKinematics",
    "ArmPolylines",
    "SpacecraftOutline",
]

# Planar vectors are pairs (re, im) of "Y = y2 + i y1" (real axis: the body vertical axis).


def _Rot(phi, re, im):
    """``e^{i phi} (re + i im)``."""
    c, s = np.cos(phi), np.sin(phi)
    return c * re - s * im, s * re + c * im


def _Dot(vec, x):
    """``vec @ x`` over the first axis of ``x`` (trailing sample axes allowed)."""
    return vec @ x if x.ndim == 1 else np.tensordot(vec, x, 1)


def _Arm(params, r):
    """Pieces of the output: per link ``(angle, (re, im) of the link's tip vector)``.

    ``r`` is ``[theta1, theta2, q11, q12, q21, q22]`` (any trailing shape)."""
    data = _Data(params)
    th1, th2 = r[0], r[1]
    q1, q2 = r[2:4], r[4:6]
    w1 = _Dot(data.sig_tip[0], q1)
    w2 = _Dot(data.sig_tip[1], q2)
    s1 = _Dot(data.slope[0], q1)
    l1, l2 = data.l
    phi1 = th1
    phi2 = th1 + th2 + s1
    if data.exact_output:
        Y1 = _Rot(phi1, l1, w1)
        Y2 = _Rot(phi2, l2, w2)
    else:
        Y1 = _Rot(phi1 + w1 / l1, l1, 0.0)
        Y2 = _Rot(phi2 + w2 / l2, l2, 0.0)
    return (phi1, Y1, w1), (phi2, Y2, w2)


def _Reduced(x):
    """``r`` from ``psi`` (9) or ``r`` (6)."""
    x = np.asarray(x)
    return x[3:] if x.shape[0] == 9 else x


@ObjectMath
def TipPosition(params: SpaceRobotParams, r) -> np.ndarray:
    """Output ``y = [y1, y2]`` [m] (7.16)-(7.17) of ``r`` (6) or ``psi`` (9); trailing sample axes
    allowed (``(6, K)`` gives ``(2, K)``).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot; ``params.output`` selects the exact tip or (7.16)-(7.17).
    r : (6,) or (6, K) array_like, or (9,) / (9, K)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m], or the
        full ``psi`` (its spacecraft pose is not used: the output is in the body frame).

    Returns
    -------
    (2,) or (2, K) ndarray
        The tip relative to the hub of link 1 in the body frame [m].
    """
    r = _Reduced(r)
    (_, Y1, _), (_, Y2, _) = _Arm(params, r)
    return np.array([Y1[1] + Y2[1], Y1[0] + Y2[0]])


@ObjectMath
def TipJacobian(params: SpaceRobotParams, r) -> np.ndarray:
    """``dy/dr``, ``(2, 6)`` (or ``(2, 6, K)``) [m/rad, m/m]: the Jacobian of :func:`TipPosition`
    with respect to the arm coordinates, columns in the order of ``r``.

    Parameters
    ----------
    params : SpaceRobotParams
    r : (6,) or (6, K) array_like, or (9,) / (9, K)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] (or
        ``psi``, whose first three entries are ignored).
    """
    data = _Data(params)
    r = _Reduced(r)
    (phi1, Y1, _), (phi2, Y2, _) = _Arm(params, r)
    Yre, Yim = Y1[0] + Y2[0], Y1[1] + Y2[1]
    cols = []
    # d/dtheta1: i Y ; d/dtheta2: i Y2  (i (re, im) = (-im, re))
    cols.append((-Yim, Yre))
    cols.append((-Y2[1], Y2[0]))
    l1, l2 = data.l
    for j in range(2):
        sj, dj = data.sig_tip[0][j], data.slope[0][j]
        if data.exact_output:
            e = _Rot(phi1, 0.0, sj)  # e^{i phi1} i sigma
        else:
            e = (-Y1[1] * sj / l1, Y1[0] * sj / l1)  # i Y1 sigma / l1
        cols.append((e[0] - dj * Y2[1], e[1] + dj * Y2[0]))
    for j in range(2):
        sj = data.sig_tip[1][j]
        if data.exact_output:
            e = _Rot(phi2, 0.0, sj)
        else:
            e = (-Y2[1] * sj / l2, Y2[0] * sj / l2)
        cols.append(e)
    shape = np.shape(Yre)
    dt = object if IsGeneric(r) else float
    J = np.zeros((2, 6) + shape, dtype=dt)
    for k, (re, im) in enumerate(cols):
        J[0, k] = im
        J[1, k] = re
    return J


@ObjectMath
def TipVelocityProduct(params: SpaceRobotParams, r, rdot) -> np.ndarray:
    """``d/dt(dy/dr) rdot`` [m/s^2], the velocity-product part of the tip acceleration
    ``ydd = (dy/dr) rdd + TipVelocityProduct``; ``(2,)`` (or ``(2, K)``).

    Parameters
    ----------
    params : SpaceRobotParams
    r, rdot : (6,) or (6, K) array_like, or (9,) / (9, K)
        Arm coordinates [rad, m] (or ``psi``, whose first three entries are ignored) and their
        rates [rad/s, m/s].
    """
    data = _Data(params)
    r = _Reduced(r)
    rdot = _Reduced(rdot)
    (phi1, Y1, _), (phi2, Y2, _) = _Arm(params, r)
    phid1 = rdot[0]
    phid2 = rdot[0] + rdot[1] + _Dot(data.slope[0], rdot[2:4])
    wd1 = _Dot(data.sig_tip[0], rdot[2:4])
    wd2 = _Dot(data.sig_tip[1], rdot[4:6])
    l1, l2 = data.l
    if data.exact_output:
        e1 = _Rot(phi1, 1.0, 0.0)
        e2 = _Rot(phi2, 1.0, 0.0)
        re = -(phid1**2) * Y1[0] - 2.0 * phid1 * wd1 * e1[0] - (phid2**2) * Y2[0] \
            - 2.0 * phid2 * wd2 * e2[0]
        im = -(phid1**2) * Y1[1] - 2.0 * phid1 * wd1 * e1[1] - (phid2**2) * Y2[1] \
            - 2.0 * phid2 * wd2 * e2[1]
    else:
        a1 = phid1 + wd1 / l1
        a2 = phid2 + wd2 / l2
        re = -(a1**2) * Y1[0] - (a2**2) * Y2[0]
        im = -(a1**2) * Y1[1] - (a2**2) * Y2[1]
    return np.array([im, re])


@ObjectMath
def InverseKinematics(params: SpaceRobotParams, y, q, out_of_reach: str = "raise") -> np.ndarray:
    """Joint angles ``theta`` with ``TipPosition([theta, q]) = y`` (thesis (7.41)-(7.43)).

    The branch with the (virtual) elbow angle in ``(0, pi)`` (``theta2 > 0`` for the rigid arm),
    as (7.42).  Trailing sample axes allowed.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot; ``params.output`` selects the output that is inverted.
    y : (2,) array [m]
    q : (4,) array [m]
    out_of_reach : {"raise", "nan"}
        For float inputs out of reach: raise, or return NaN there (the dynamics of
        :class:`TipCoordinatePlant` do, so that the inversion's monitor reports it).

    Returns
    -------
    theta : (2,) array [rad]

    Raises
    ------
    ValueError
        ``y`` out of reach (float inputs, ``out_of_reach="raise"``).
    """
    data = _Data(params)
    y = np.asarray(y)
    q = np.asarray(q)
    w1 = _Dot(data.sig_tip[0], q[0:2])
    w2 = _Dot(data.sig_tip[1], q[2:4])
    s1 = _Dot(data.slope[0], q[0:2])
    l1, l2 = data.l
    if data.exact_output:
        a = np.sqrt(l1 * l1 + w1 * w1)
        b = np.sqrt(l2 * l2 + w2 * w2)
        beta1 = np.arctan2(w1, l1 + 0.0 * w1)
        beta2 = np.arctan2(w2, l2 + 0.0 * w2)
    else:
        a, b = l1, l2
        beta1, beta2 = w1 / l1, w2 / l2
    rho2 = y[0] * y[0] + y[1] * y[1]
    cg = (rho2 - a * a - b * b) / (2.0 * a * b)
    if not IsGeneric(y, q):
        bad = ~(np.abs(cg) <= 1.0)
        if np.any(bad):
            if out_of_reach == "raise":
                raise ValueError("InverseKinematics: tip position out of reach")
            cg = np.where(bad, np.nan, cg)
    gamma = np.arccos(cg)
    direction = np.arctan2(y[0], y[1])
    alpha1 = direction - np.arctan2(b * np.sin(gamma), a + b * np.cos(gamma))
    theta1 = alpha1 - beta1
    theta2 = alpha1 + gamma - beta2 - theta1 - s1
    return np.array([theta1, theta2])


# --------------------------------------------------------------------------------------------
# Outlines for drawing
# --------------------------------------------------------------------------------------------


def _BodyToWorld(psi, pts):
    c, s = np.cos(psi[2]), np.sin(psi[2])
    return np.column_stack([psi[0] + c * pts[:, 0] - s * pts[:, 1],
                            psi[1] + s * pts[:, 0] + c * pts[:, 1]])


def ArmPolylines(params: SpaceRobotParams, psi, num_points: int = 21) -> list[np.ndarray]:
    """World points ``(num_points, 2)`` [m] of each deformed link (6.9)-(6.10).

    Parameters
    ----------
    params : SpaceRobotParams
    psi : (9,) array_like of float
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m].
    num_points : int
        Points per link, uniform in ``z`` from hub to tip.

    Returns
    -------
    list of two (num_points, 2) ndarrays
        Links 1 and 2, world ``(x, y)`` [m] (for drawing).
    """
    data = _Data(params)
    psi = np.asarray(psi, dtype=float)
    base = np.array([[params.d, params.h]])
    hub = _BodyToWorld(psi, base)[0]
    phi = np.pi / 2 + psi[2] + psi[3]
    out = []
    for i in range(2):
        qi = psi[5 + 2 * i:7 + 2 * i]
        m = data.modes[i]
        z = np.linspace(0.0, m.l, num_points)
        w = m.phi(z).T @ qi
        ez = np.array([np.cos(phi), np.sin(phi)])
        ew = np.array([-ez[1], ez[0]])
        pts = hub[None, :] + z[:, None] * ez[None, :] + w[:, None] * ew[None, :]
        out.append(pts)
        hub = pts[-1]
        phi = phi + data.slope[i] @ qi + (psi[4] if i == 0 else 0.0)
    return out


def SpacecraftOutline(params: SpaceRobotParams, psi) -> np.ndarray:
    """World corners ``(5, 2)`` [m] of a square spacecraft of side ``sqrt(6 i_x0 / m_x0)`` (closed
    polygon, for drawing).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot (its ``m_x0``, ``i_x0``).
    psi : (9,) array_like of float
        Coordinates (7.4); only the pose ``(x0, y0, theta0)`` [m, m, rad] is used.

    Returns
    -------
    (5, 2) ndarray
        World ``(x, y)`` [m], the first corner repeated.
    """
    a = 0.5 * np.sqrt(6.0 * params.i_x0 / params.m_x0)
    pts = np.array([[-a, -a], [a, -a], [a, a], [-a, a], [-a, -a]])
    return _BodyToWorld(np.asarray(psi, dtype=float), pts)


