"""Planar N-link flexible manipulator by the assumed-modes method (thesis Chapter 6).

Model (thesis Sec. 6.2, (6.1)-(6.33)), generalized from two links to ``N`` links with ``M_i``
modes each:

- link ``i`` is an Euler-Bernoulli beam of length ``l_i``, mass per length ``rho_i``, stiffness
  ``EI_i``, with a rigid hub of inertia ``i_b_i`` at its base and a point mass ``m_e_i`` (no rotary
  inertia) at its tip, moving in a horizontal plane (no gravity);
- its deflection is ``w_i(z, t) = sum_j phi_ij(z) q_ij(t)`` (6.7) with the admissible functions of
  :mod:`drake_stableinv.robots.assumed_modes` (default: the polynomials (6.8));
- ``theta_1`` is the angle of link 1's hub tangent from the world x axis; ``theta_i``
  (``i >= 2``) is the joint rotation measured from the tangent at the tip of link ``i - 1``, so
  the hub tangent of link ``i`` has the absolute angle
  ``phi_i = phi_{i-1} + w_{i-1}'(l_{i-1}) + theta_i``;
- positions (6.9)-(6.10), velocities and kinetic energy (6.3), (6.17)-(6.18): the chain's inertial
  terms of :mod:`drake_stableinv.robots.chain`; elastic energy (6.4), (6.15)-(6.16):
  ``PE = 1/2 q^T K q``;
- equations of motion (6.24)-(6.29) in the form ``M(q) vdot + c(q, v) = B u`` with
  ``c = H(q, v) + K q + C v`` (Coriolis/centrifugal ``H``, stiffness, Rayleigh damping
  ``C = alpha_d K`` (6.25)-(6.27)); ``B = [I_N; 0]`` (joint torques);
- output (6.30) ``y_i = theta_i + arctan(w_i(l_i) / l_i)``, by default its small-deflection form
  (6.31)-(6.33) ``y = C q = theta + D_2 q``.

Kinematics.  ``kinematics="thesis"`` (default) uses the velocities (6.11)-(6.14), which drop the
``-w phidot e_z`` terms of the exact derivative of (6.9)-(6.10) (second order in the deflection);
``kinematics="exact"`` keeps them.  Both define a kinetic energy ``1/2 v^T M(q) v`` and the
Lagrange equations of either conserve ``KE + PE`` when undamped; they agree at ``q_flex = 0``.
(With the thesis kinematics ``M`` depends on ``q`` only through the relative link angles.)

Coordinates: ``q = [theta_1, ..., theta_N, q_11, ..., q_1M_1, q_21, ..., q_NM_N]`` (thesis (6.19)),
state ``x = [q, v]`` with ``v = qdot``; units rad and m (modal coordinates are tip-deflection-like
lengths when the modes are dimensionless).

Also: the linearized zero-dynamics matrices ``A1 = M_22 - M_21 D_2``, ``A2 = M_2 = C_q``,
``A3 = M_3 = K_q`` of (6.54)-(6.56) at a configuration, from (6.38)-(6.40).
"""

import functools
from dataclasses import dataclass, fields

import numpy as np
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_stableinv.robots._plant import Equations, MechanicalPlant_
from drake_stableinv.robots._scalar import AsVector, ObjectMath, Solve
from drake_stableinv.robots.assumed_modes import MODE_KINDS, LinkModes
from drake_stableinv.robots.chain import _Chain, _Inertial

__all__ = [
    "FlexibleArmParams",
    "TwoLinkParams",
    "ThreeLinkArmParams",
    "FlexibleArm_",
    "FlexibleArm",
    "LinkModesOf",
    "MassMatrix",
    "BiasTerm",
    "InputMatrix",
    "OutputMatrix",
    "StiffnessMatrix",
    "DampingMatrix",
    "ForwardDynamics",
    "TipAngles",
    "KineticEnergy",
    "PotentialEnergy",
    "TipPositions",
    "LinkPolylines",
    "LinearizeAtRest",
    "LinearizedZeroDynamicsMatrices",
]

_KINEMATICS = ("thesis", "exact")
_OUTPUTS = ("linear", "arctan")


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


def _FloatTuple(name, value):
    try:
        out = tuple(float(x) for x in np.atleast_1d(np.asarray(value, dtype=float)))
    except (TypeError, ValueError) as err:
        raise ValueError(f"FlexibleArmParams: {name} must be a sequence of numbers") from err
    return out


@dataclass(frozen=True)
class FlexibleArmParams:
    """Parameters of the planar N-link flexible arm (defaults: thesis Table 6.1, two links).

    Per-link fields are tuples of length ``N`` (link 1 first).  ``alpha_d`` and ``num_modes``
    accept a single value for all links and are stored as per-link tuples.

    Attributes
    ----------
    l : tuple of float
        Link lengths ``l_i`` [m].  Table 6.1: (1.0, 1.0).
    rho : tuple of float
        Mass per unit length ``rho_i`` [kg/m] (Table 6.1 prints kg/m^2).  (0.3, 0.1).
    EI : tuple of float
        Bending stiffness ``e_i`` [N m^2] (Table 6.1 prints N/m^2).  (3.9375, 0.4375).
    m_e : tuple of float
        Tip (end) point masses ``m_e_i`` [kg].  (0.15, 0.10).
    i_b : tuple of float
        Hub inertias ``i_b_i`` [kg m^2] (Table 6.1 prints kg m).  (0.200, 0.067).
    alpha_d : float or tuple of float
        Structural damping ratio, ``C_i = alpha_d_i K_i`` [s] (6.26)-(6.27).  0.01 (Sec. 6.4.1).
    num_modes : int or tuple of int
        Assumed modes per link ``M_i >= 0`` (0 gives a rigid link).  2 (Sec. 6.2.1).
    mode_kind : {"polynomial", "clamped_free"}
        Admissible functions: (6.8) or (7.2)-(7.3).
    mode_scale : float or {"tip", "mean_square"}
        Scale of the admissible functions, see
        :class:`~drake_stableinv.robots.assumed_modes.LinkModes` (1.0: ``(z/l)^(j+1)`` exactly
        as (6.8)).
    kinematics : {"thesis", "exact"}
        Velocities (6.11)-(6.14) (default) or the exact derivative of (6.9)-(6.10).
    output : {"linear", "arctan"}
        ``y = theta + D_2 q`` (6.32) (default) or ``y_i = theta_i + arctan(w_i(l_i)/l_i)`` (6.30).
    """

    l: tuple[float, ...] = (1.0, 1.0)
    rho: tuple[float, ...] = (0.3, 0.1)
    EI: tuple[float, ...] = (3.9375, 0.4375)
    m_e: tuple[float, ...] = (0.15, 0.10)
    i_b: tuple[float, ...] = (0.200, 0.067)
    alpha_d: float | tuple[float, ...] = 0.01
    num_modes: int | tuple[int, ...] = 2
    mode_kind: str = "polynomial"
    mode_scale: float | str = 1.0
    kinematics: str = "thesis"
    output: str = "linear"

    def __post_init__(self):
        per_link = ("l", "rho", "EI", "m_e", "i_b")
        for name in per_link:
            object.__setattr__(self, name, _FloatTuple(name, getattr(self, name)))
        N = len(self.l)
        if N < 1:
            raise ValueError("FlexibleArmParams: at least one link is needed")
        for name in per_link:
            if len(getattr(self, name)) != N:
                raise ValueError(
                    f"FlexibleArmParams: {name} has {len(getattr(self, name))} entries, l has {N}")
        for name in ("alpha_d", "num_modes"):
            value = getattr(self, name)
            if np.ndim(value) == 0:
                value = (value,) * N
            value = tuple(value)
            if len(value) != N:
                raise ValueError(f"FlexibleArmParams: {name} has {len(value)} entries, l has {N}")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "alpha_d", tuple(float(a) for a in self.alpha_d))
        if any(int(m) != m or m < 0 for m in self.num_modes):
            raise ValueError(
                f"FlexibleArmParams: num_modes must be integers >= 0: {self.num_modes}")
        object.__setattr__(self, "num_modes", tuple(int(m) for m in self.num_modes))
        if any(x <= 0 for x in self.l):
            raise ValueError(f"FlexibleArmParams: l must be > 0: {self.l}")
        for name in ("rho", "EI", "m_e", "i_b", "alpha_d"):
            if any(x < 0 for x in getattr(self, name)):
                raise ValueError(f"FlexibleArmParams: {name} must be >= 0: {getattr(self, name)}")
        if self.mode_kind not in MODE_KINDS:
            raise ValueError(f"FlexibleArmParams: mode_kind must be one of {MODE_KINDS}")
        if self.kinematics not in _KINEMATICS:
            raise ValueError(f"FlexibleArmParams: kinematics must be one of {_KINEMATICS}")
        if self.output not in _OUTPUTS:
            raise ValueError(f"FlexibleArmParams: output must be one of {_OUTPUTS}")
        if not isinstance(self.mode_scale, str):
            try:
                object.__setattr__(self, "mode_scale", float(self.mode_scale))
            except TypeError as err:
                raise ValueError("FlexibleArmParams: mode_scale must be a number or a name of "
                                 "LinkModes' scales") from err
        # Build the modes once (validates mode_scale); the result is cached.
        _Chain(self, False)

    @property
    def num_links(self) -> int:
        """Number of links ``N``."""
        return len(self.l)

    @property
    def num_positions(self) -> int:
        """Number of generalized coordinates ``n = N + sum_i M_i``."""
        return len(self.l) + sum(self.num_modes)


@dataclass(frozen=True)
class TwoLinkParams:
    """The two-link arm of thesis Table 6.1 with flat, CLI-facing field names.

    The fields are the thesis's symbols (``--set NAME=VALUE`` of the command line); the model
    options (number and kind of modes, kinematics, output) are arguments of
    :meth:`ToArmParams`.  Units as in :class:`FlexibleArmParams`: ``l`` [m], ``rho`` [kg/m],
    ``EI`` [N m^2], ``m_e`` [kg], ``i_b`` [kg m^2], ``alpha_d`` [s].

    Attributes
    ----------
    l1, l2 : float
        Link lengths [m].  Table 6.1: 1.0, 1.0.
    rho1, rho2 : float
        Mass per unit length [kg/m].  0.3, 0.1.
    EI1, EI2 : float
        Bending stiffness [N m^2].  3.9375, 0.4375.
    m_e1, m_e2 : float
        Tip point masses [kg].  0.15, 0.10.
    i_b1, i_b2 : float
        Hub inertias [kg m^2].  0.200, 0.067.
    alpha_d : float
        Structural damping ratio of both links, ``C = alpha_d K`` [s].  0.01.
    """

    l1: float = 1.0
    l2: float = 1.0
    rho1: float = 0.3
    rho2: float = 0.1
    EI1: float = 3.9375
    EI2: float = 0.4375
    m_e1: float = 0.15
    m_e2: float = 0.10
    i_b1: float = 0.200
    i_b2: float = 0.067
    alpha_d: float = 0.01

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The field names, in order: ``l1 l2 rho1 rho2 EI1 EI2 m_e1 m_e2 i_b1 i_b2 alpha_d``."""
        return tuple(f.name for f in fields(cls))

    def ToArmParams(self, *, num_modes: int | tuple[int, int] = 2,
                    mode_kind: str = "polynomial", mode_scale: float | str = 1.0,
                    kinematics: str = "thesis", output: str = "linear") -> FlexibleArmParams:
        """The general :class:`FlexibleArmParams` of this two-link arm.

        Parameters
        ----------
        num_modes : int or (int, int)
            Assumed modes per link (2: the thesis's).
        mode_kind : {"polynomial", "clamped_free"}
            Admissible functions (6.8) or (7.2)-(7.3).
        mode_scale : float or {"tip", "mean_square"}
            Scale of the admissible functions (:class:`FlexibleArmParams`).
        kinematics : {"thesis", "exact"}
            Velocities (6.11)-(6.14) or the exact ones.
        output : {"linear", "arctan"}
            Output (6.32) or (6.30).

        Returns
        -------
        FlexibleArmParams
        """
        return FlexibleArmParams(
            l=(self.l1, self.l2), rho=(self.rho1, self.rho2), EI=(self.EI1, self.EI2),
            m_e=(self.m_e1, self.m_e2), i_b=(self.i_b1, self.i_b2), alpha_d=self.alpha_d,
            num_modes=num_modes, mode_kind=mode_kind, mode_scale=mode_scale,
            kinematics=kinematics, output=output)

    @classmethod
    def FromArmParams(cls, params: FlexibleArmParams) -> "TwoLinkParams":
        """The flat parameters of a two-link :class:`FlexibleArmParams` (one ``alpha_d``).

        Parameters
        ----------
        params : FlexibleArmParams
            Two links with a common ``alpha_d`` (the model options are dropped).

        Returns
        -------
        TwoLinkParams

        Raises
        ------
        ValueError
            Not two links, or different ``alpha_d`` per link.
        """
        if params.num_links != 2 or params.alpha_d[0] != params.alpha_d[1]:
            raise ValueError("TwoLinkParams: needs two links with a common alpha_d")
        return cls(l1=params.l[0], l2=params.l[1], rho1=params.rho[0], rho2=params.rho[1],
                   EI1=params.EI[0], EI2=params.EI[1], m_e1=params.m_e[0], m_e2=params.m_e[1],
                   i_b1=params.i_b[0], i_b2=params.i_b[1], alpha_d=params.alpha_d[0])


def ThreeLinkArmParams(*, alpha_d: float = 0.01, num_modes: int | tuple[int, ...] = 2,
                       **options) -> FlexibleArmParams:
    """A three-link arm with parameters in the range of Table 6.1 (two modes per link: 18 states).

    Links 1 and 3 are those of Table 6.1's links 1 and 2 (link 3 shortened to 0.8 m); the middle
    link is heavier and stiffer: ``l = (1, 1, 0.8)`` m, ``rho = (0.3, 0.5, 0.1)`` kg/m, ``EI =
    (3.9375, 1.25, 0.4375)`` N m^2, ``m_e = (0.15, 0.15, 0.1)`` kg, ``i_b = (0.2, 0.05, 0.067)``
    kg m^2.  Bent at ``theta = (0, pi/2, 0)`` its zero dynamics (tip-angle outputs) has a lightly
    damped stable pair (with ``C = alpha_d K`` every damped pair has ``Re = -alpha_d |lambda|^2 /
    2``), fast stable modes and three unstable zeros: a long post-actuation and a stiff
    collocation, the case of the error-controlled grids and closed-form tails of the nonlinear
    inverse.

    Parameters
    ----------
    alpha_d : float
        Structural damping ratio of all links [s] (default 0.01, Sec. 6.4.1).
    num_modes : int or tuple of int
        Assumed modes per link (default 2).
    **options
        Other :class:`FlexibleArmParams` fields (``mode_kind``, ``mode_scale``, ``kinematics``,
        ``output``).

    Returns
    -------
    FlexibleArmParams
    """
    return FlexibleArmParams(l=(1.0, 1.0, 0.8), rho=(0.3, 0.5, 0.1), EI=(3.9375, 1.25, 0.4375),
                             m_e=(0.15, 0.15, 0.1), i_b=(0.2, 0.05, 0.067), alpha_d=alpha_d,
                             num_modes=num_modes, **options)


def LinkModesOf(params: FlexibleArmParams) -> tuple[LinkModes, ...]:
    """The :class:`~drake_stableinv.robots.assumed_modes.LinkModes` of each link (cached).

    Parameters
    ----------
    params : FlexibleArmParams

    Returns
    -------
    tuple of LinkModes
        Link 1 first; ``LinkModes(mode_kind, num_modes[i], l[i], rho[i], EI[i], mode_scale)``.
    """
    return tuple(link.modes for link in _Chain(params, False).links)


# --------------------------------------------------------------------------------------------
# The model's equations, functions of (params, q, v)
# --------------------------------------------------------------------------------------------


@ObjectMath
def MassMatrix(params: FlexibleArmParams, q) -> np.ndarray:
    """Mass matrix ``M(q)`` (6.21), symmetric positive definite.

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like of float, AutoDiffXd or Expression
        Generalized coordinates ``[theta, q_flex]`` [rad, m].

    Returns
    -------
    (n, n) ndarray
        [kg m^2 on the angles, kg on the modal coordinates, kg m mixed].
    """
    chain = _Chain(params, False)
    q = AsVector(q, chain.n, "q")
    return _Inertial(chain, q, np.zeros(chain.n), None, False)[0]


@functools.lru_cache(maxsize=256)
def _ConstantMatrices(params: FlexibleArmParams):
    """Read-only ``K``, ``C`` ``(n, n)``, ``B_u`` ``(n, N)`` and ``D`` ``(N, n)`` of ``params``."""
    chain = _Chain(params, False)
    K = np.zeros((chain.n, chain.n))
    C = np.zeros((chain.n, chain.n))
    B = np.zeros((chain.n, chain.N))
    Cy = np.zeros((chain.N, chain.n))
    for i, link in enumerate(chain.links):
        sl = slice(link.q0, link.q0 + link.M)
        K[sl, sl] = link.modes.stiffness_matrix
        C[sl, sl] = link.alpha_d * link.modes.stiffness_matrix
        B[link.theta, i] = 1.0
        Cy[i, link.theta] = 1.0
        Cy[i, sl] = link.modes.tip_value / link.modes.l
    for a in (K, C, B, Cy):
        a.setflags(write=False)
    return K, C, B, Cy


def StiffnessMatrix(params: FlexibleArmParams) -> np.ndarray:
    """Stiffness matrix ``K`` (6.22)-(6.23), ``(n, n)`` read-only [N/m on the modal coordinates]:
    zero on the joint angles, ``K_q`` (6.15)-(6.16) blocks.

    Parameters
    ----------
    params : FlexibleArmParams
    """
    return _ConstantMatrices(params)[0]


def DampingMatrix(params: FlexibleArmParams) -> np.ndarray:
    """Rayleigh damping matrix ``C = alpha_d K`` (6.26)-(6.27), ``(n, n)`` read-only [N s/m on the
    modal coordinates].

    Parameters
    ----------
    params : FlexibleArmParams
        Its ``alpha_d`` per link.
    """
    return _ConstantMatrices(params)[1]


@ObjectMath
def BiasTerm(params: FlexibleArmParams, q, v) -> np.ndarray:
    """``c(q, v) = H(q, v) + K q + C v`` so that ``M(q) vdot + c(q, v) = B u`` (6.29).

    Parameters
    ----------
    params : FlexibleArmParams
    q, v : (n,) array_like of float, AutoDiffXd or Expression
        Coordinates [rad, m] and their rates [rad/s, m/s].

    Returns
    -------
    (n,) ndarray
        [N m on the joint angles, N on the modal coordinates].
    """
    chain = _Chain(params, False)
    q = AsVector(q, chain.n, "q")
    v = AsVector(v, chain.n, "v")
    K, C = _ConstantMatrices(params)[:2]
    return _Inertial(chain, q, v, None, True)[1] + K @ q + C @ v


def InputMatrix(params: FlexibleArmParams) -> np.ndarray:
    """Torque distribution matrix ``B_u = [I_N; 0]`` (6.24), ``(n, N)`` read-only.

    Parameters
    ----------
    params : FlexibleArmParams
    """
    return _ConstantMatrices(params)[2]


def OutputMatrix(params: FlexibleArmParams) -> np.ndarray:
    """Output matrix ``D = [I_N, D_2]`` of the small-deflection output (6.32)-(6.33), ``(N, n)``
    read-only [1/m on the modal coordinates].

    ``D_2`` holds ``phi_ij(l_i) / l_i`` (the tip deflection over the link length).

    Parameters
    ----------
    params : FlexibleArmParams
    """
    return _ConstantMatrices(params)[3]


@ObjectMath
def TipAngles(params: FlexibleArmParams, q) -> np.ndarray:
    """The output ``y``: (6.32) ``theta + D_2 q`` for ``output="linear"``, (6.30) for ``"arctan"``.

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like of float, AutoDiffXd or Expression
        Generalized coordinates [rad, m].

    Returns
    -------
    (N,) ndarray
        Tip angles [rad].
    """
    chain = _Chain(params, False)
    q = AsVector(q, chain.n, "q")
    Cy = OutputMatrix(params)
    if params.output == "linear":
        return Cy @ q
    theta = q[chain.nb:chain.nb + chain.N]
    ratio = Cy[:, chain.N:] @ q[chain.N:]
    return theta + np.arctan(ratio)


@ObjectMath
def ForwardDynamics(params: FlexibleArmParams, q, v, u) -> np.ndarray:
    """Accelerations ``vdot = M(q)^-1 (B u - c(q, v))`` (6.29).

    Parameters
    ----------
    params : FlexibleArmParams
    q, v : (n,) array_like of float, AutoDiffXd or Expression
        Coordinates [rad, m] and rates [rad/s, m/s].
    u : (N,) array_like
        Joint torques [N m].

    Returns
    -------
    (n,) ndarray
        [rad/s^2, m/s^2].
    """
    chain = _Chain(params, False)
    q = AsVector(q, chain.n, "q")
    v = AsVector(v, chain.n, "v")
    u = AsVector(u, chain.N, "u")
    K, C = _ConstantMatrices(params)[:2]
    M, h = _Inertial(chain, q, v, None, True)
    rhs = InputMatrix(params) @ u - (h + K @ q + C @ v)
    return Solve(M, rhs)


@ObjectMath
def KineticEnergy(params: FlexibleArmParams, q, v):
    """Kinetic energy ``1/2 v^T M(q) v`` (6.21).

    Parameters
    ----------
    params : FlexibleArmParams
    q, v : (n,) array_like
        Coordinates [rad, m] and rates [rad/s, m/s].

    Returns
    -------
    scalar
        [J].
    """
    v = AsVector(v, _Chain(params, False).n, "v")
    return 0.5 * (v @ (MassMatrix(params, q) @ v))


@ObjectMath
def PotentialEnergy(params: FlexibleArmParams, q):
    """Elastic energy ``1/2 q^T K q`` (6.20); there is no gravity.

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like
        Generalized coordinates [rad, m].

    Returns
    -------
    scalar
        [J].
    """
    q = AsVector(q, _Chain(params, False).n, "q")
    return 0.5 * (q @ (StiffnessMatrix(params) @ q))


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------


def _Frames(params, q, base_pose):
    """Per link: hub position, hub tangent angle; the positions (6.9)-(6.10)."""
    chain = _Chain(params, False)
    q = AsVector(q, chain.n, "q")
    rb = np.array([base_pose[0], base_pose[1]], dtype=q.dtype if q.dtype == object else float)
    phi = base_pose[2]
    out = []
    for link in chain.links:
        phi = phi + q[link.theta]
        qi = q[link.q0:link.q0 + link.M]
        out.append((rb, phi, qi, link))
        ez = np.array([np.cos(phi), np.sin(phi)])
        ew = np.array([-np.sin(phi), np.cos(phi)])
        w_tip = link.modes.tip_value @ qi
        rb = rb + link.modes.l * ez + w_tip * ew
        phi = phi + link.slope @ qi
    return out, rb


@ObjectMath
def TipPositions(params: FlexibleArmParams, q, base_pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    """World positions of the link tips ``r_i(l_i)`` (6.9)-(6.10).

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like
        Generalized coordinates [rad, m].
    base_pose : (3,) array_like
        ``(x, y, angle)`` [m, m, rad] of link 1's hub frame (``theta_1`` is measured from
        ``angle``); the default is the fixed arm's.

    Returns
    -------
    (N, 2) ndarray
        [m], link 1 first.
    """
    frames, last = _Frames(params, q, base_pose)
    tips = [f[0] for f in frames[1:]] + [last]
    return np.array(tips)


@ObjectMath
def LinkPolylines(params: FlexibleArmParams, q, num_points: int = 21,
                  base_pose=(0.0, 0.0, 0.0)) -> list[np.ndarray]:
    """Deformed shape of each link (6.9)-(6.10), for drawing and Meshcat.

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like
        Generalized coordinates [rad, m].
    num_points : int
        Points per link, at ``z = linspace(0, l_i, num_points)``.
    base_pose : (3,) array_like
        ``(x, y, angle)`` [m, m, rad] of link 1's hub frame.

    Returns
    -------
    list of (num_points, 2) ndarray
        World points ``r_i(z)`` [m] of each link, hub first.
    """
    frames, _ = _Frames(params, q, base_pose)
    out = []
    for rb, phi, qi, link in frames:
        z = np.linspace(0.0, link.modes.l, num_points)
        w = link.modes.phi(z).T @ qi if link.M else np.zeros(num_points)
        ez = np.array([np.cos(phi), np.sin(phi)])
        ew = np.array([-np.sin(phi), np.cos(phi)])
        out.append(rb[None, :] + z[:, None] * ez[None, :] + w[:, None] * ew[None, :])
    return out


# --------------------------------------------------------------------------------------------
# Linearizations
# --------------------------------------------------------------------------------------------


def LinearizeAtRest(params: FlexibleArmParams, q0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linearization ``xdot = A x + B u``, ``y = C x`` about rest at ``q0`` (``v = 0``, ``u = 0``).

    ``q0`` must be an equilibrium (undeflected, ``q_flex = 0``, any ``theta``).  At rest the
    velocity-product terms have zero derivative, so ``A = [[0, I], [-M^-1 K, -M^-1 C]]``,
    ``B = [0; M^-1 B_u]`` and ``C = [dy/dq, 0]``.

    Parameters
    ----------
    params : FlexibleArmParams
    q0 : (n,) array_like
        Joint angles [rad] followed by zero deflections.

    Returns
    -------
    A : (2n, 2n) ndarray
    B : (2n, N) ndarray
    C : (N, 2n) ndarray

    Raises
    ------
    ValueError
        Non-zero deflection coordinates in ``q0``.
    """
    chain = _Chain(params, False)
    q0 = AsVector(q0, chain.n, "q0")
    if np.any(q0[chain.N:] != 0):
        raise ValueError("LinearizeAtRest: q0 must have zero deflection coordinates")
    n = chain.n
    M = MassMatrix(params, q0)
    K, C = _ConstantMatrices(params)[:2]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    B = np.vstack([np.zeros((n, chain.N)), Minv @ InputMatrix(params)])
    Cx = np.hstack([OutputMatrix(params), np.zeros((chain.N, n))])  # arctan: same slope at q=0
    return A, B, Cx


def LinearizedZeroDynamicsMatrices(params: FlexibleArmParams, y):
    """Matrices of the linearized zero dynamics ``A1 qddot + A2 qdot + A3 q = 0`` (6.54).

    From the reference dynamics (6.38)-(6.40) at the output equilibrium ``y`` (all derivatives
    zero, ``q = 0``, so ``theta = y``): ``A1 = M_1 = M_22 - M_21 D_2`` (6.39), ``A2 = M_2 = C_q``,
    ``A3 = M_3 = K_q`` (6.55)-(6.56).  ``A1`` is not symmetric.

    Parameters
    ----------
    params : FlexibleArmParams
    y : (N,) array_like
        Output (tip-angle) equilibrium [rad], e.g. ``[0, pi/2]``.

    Returns
    -------
    A1, A2, A3 : (m, m) ndarrays, ``m = sum_i M_i``
    """
    chain = _Chain(params, False)
    N = chain.N
    y = AsVector(y, N, "y")
    q = np.concatenate([y, np.zeros(chain.n - N)])
    M = MassMatrix(params, q)
    K, C = _ConstantMatrices(params)[:2]
    D2 = OutputMatrix(params)[:, N:]
    A1 = M[N:, N:] - M[N:, :N] @ D2
    return A1, C[N:, N:].copy(), K[N:, N:].copy()


# --------------------------------------------------------------------------------------------
# The Drake system
# --------------------------------------------------------------------------------------------


@TemplateSystem.define("FlexibleArm_")
def FlexibleArm_(T):
    class Impl(MechanicalPlant_(T)):
        """Planar flexible arm ``M(q) vdot + c(q, v) = B u`` (thesis (6.29), (6.32)), scalar-generic.

        .. pydrake_system::

            name: FlexibleArm
            input_ports:
            - u
            output_ports:
            - state
            - y

        Ports: input ``u``, joint torques ``(N,)`` [N m]; outputs ``state``, ``x = [q, v]``
        ``(2 n,)``, and ``y``, tip angles ``(N,)`` [rad] (:func:`TipAngles`).  Continuous state
        ``x = [q, v]``, ``q = [theta, q_flex]`` [rad, m].  Implements the mechanical protocol of
        :mod:`drake_stableinv.inversion.mechanical` with :func:`MassMatrix`, :func:`BiasTerm`,
        :func:`InputMatrix` and :func:`OutputMatrix`.

        Parameters
        ----------
        params : FlexibleArmParams
            The arm (default: Table 6.1, two modes per link); kept by scalar conversion.

        Raises
        ------
        TypeError
            ``params`` is not a :class:`FlexibleArmParams` (e.g. a :class:`TwoLinkParams`:
            use its ``ToArmParams()``).
        """

        _EQUATIONS = Equations(mass_matrix=MassMatrix, bias_term=BiasTerm,
                               input_matrix=InputMatrix, forward_dynamics=ForwardDynamics,
                               output=TipAngles)

        def _construct(self, params: FlexibleArmParams = FlexibleArmParams(), converter=None):
            if not isinstance(params, FlexibleArmParams):
                raise TypeError(
                    "FlexibleArm: params must be FlexibleArmParams (use TwoLinkParams.ToArmParams)")
            self._DeclarePlant(params, converter, num_positions=params.num_positions,
                               num_inputs=params.num_links, num_outputs=params.num_links)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, converter=converter)

        def OutputMatrix(self):
            """:func:`OutputMatrix` ``D`` ``(N, n)`` of this arm (the output's slope at
            ``q_flex = 0`` for ``output="arctan"``)."""
            return OutputMatrix(self._params)

    return Impl


FlexibleArm = FlexibleArm_[None]
