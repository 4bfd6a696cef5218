"""Parameters of the flexible space robot (thesis Sec. 7.5.1) and the model data derived from them.

:class:`SpaceRobotParams` holds the thesis's values; the model data (the clamped-free admissible
functions (7.2)-(7.3) of both links with the constants ``k_j``, their Gram matrices, the stiffness
and damping matrices (7.11)-(7.14) and the input matrix (7.10)) are computed once per parameters.

Geometry (Appendix C, Fig. 7.1).  ``theta1`` is measured from the spacecraft's body *vertical*
axis, counter-clockwise, so the hub tangent of link 1 has the world angle
``pi/2 + theta0 + theta1``; the hub of link 1 is at ``(d, h)`` in the body frame.  These are the
readings under which Appendix C's formulas hold (``f_1(theta1) = h cos theta1 - d sin theta1`` is
the hub offset projected on link 1: ``h`` is along the vertical axis, although the prose calls it
horizontal; DESIGN.md erratum).  The offset is not given in the thesis: it is a parameter.

Mode normalization.  The thesis's constants ``k_j`` of (7.2) multiply the whole bracket
(``k = (1, 0.01)``, Sec. 7.5.1).
"""

import functools
from dataclasses import dataclass, fields

import numpy as np

from drake_stableinv.robots._scalar import Frozen
from drake_stableinv.robots.assumed_modes import LinkModes
from drake_stableinv.robots.chain import FloatingBase, _LinkGram
from drake_stableinv.robots.flexible_arm import FlexibleArmParams

__all__ = ["SpaceRobotParams", "NUM_POSITIONS", "NUM_REDUCED"]

NUM_POSITIONS = 9  #: ``psi`` = [x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]
NUM_REDUCED = 6  #: ``r`` = [theta1, theta2, q11, q12, q21, q22]
_KINEMATICS = ("exact", "thesis")
_OUTPUTS = ("exact", "thesis")


@dataclass(frozen=True)
class SpaceRobotParams:
    """Parameters of the flexible space robot (defaults: thesis Sec. 7.5.1).

    Attributes
    ----------
    m_x0 : float
        Spacecraft mass [kg].  100.
    i_x0 : float
        Spacecraft moment of inertia about its mass centre [kg m^2].  150.
    l1, l2 : float
        Link lengths [m].  5, 5.
    rho1, rho2 : float
        Mass per unit length [kg/m].  0.2, 0.2.
    EI1, EI2 : float
        Bending stiffness ``e_i`` [N m^2] (the thesis prints N/m^2).  40, 40.
    m_e1, m_e2 : float
        Tip masses [kg].  0.1, 0.1.
    i_b1, i_b2 : float
        Hub inertias [kg m^2].  20, 20.
    alpha_d : float
        Damping ratio of both links, ``C_i = alpha_d K_i`` [s] (7.14).  0.025.
    k1, k2 : float
        Constants of the admissible functions (7.2), multiplying the whole bracket (dimensionless).
        1, 0.01 (Sec. 7.5.1).
    h, d : float
        Hub of link 1 in the spacecraft body frame [m]: ``h`` along the body vertical axis (the
        ``theta1 = 0`` direction), ``d`` along the body ``x`` axis (Appendix C's formulas).  Not
        given by the thesis; default ``h = 1.5, d = 0``: the centre of the top face of a uniform
        square spacecraft with the thesis's mass and inertia (side ``sqrt(6 i_x0 / m_x0) = 3`` m).
    kinematics : {"exact", "thesis"}
        Exact velocities of (6.9)-(6.10) (default) or (6.11)-(6.14) (Appendix C's model).
    output : {"exact", "thesis"}
        The true tip position (default) or (7.16)-(7.17).
    """

    m_x0: float = 100.0
    i_x0: float = 150.0
    l1: float = 5.0
    l2: float = 5.0
    rho1: float = 0.2
    rho2: float = 0.2
    EI1: float = 40.0
    EI2: float = 40.0
    m_e1: float = 0.1
    m_e2: float = 0.1
    i_b1: float = 20.0
    i_b2: float = 20.0
    alpha_d: float = 0.025
    k1: float = 1.0
    k2: float = 0.01
    h: float = 1.5
    d: float = 0.0
    kinematics: str = "exact"
    output: str = "exact"

    def __post_init__(self):
        for f in fields(self):
            if f.name in ("kinematics", "output"):
                continue
            value = getattr(self, f.name)
            try:
                value = float(value)
            except (TypeError, ValueError) as err:
                raise ValueError(f"SpaceRobotParams: {f.name} must be a number") from err
            if not np.isfinite(value):
                raise ValueError(f"SpaceRobotParams: {f.name} must be finite, got {value}")
            object.__setattr__(self, f.name, value)
        for name in ("m_x0", "i_x0", "l1", "l2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SpaceRobotParams: {name} must be > 0, got {getattr(self, name)}")
        for name in ("rho1", "rho2", "EI1", "EI2", "m_e1", "m_e2", "i_b1", "i_b2", "alpha_d"):
            if getattr(self, name) < 0:
                raise ValueError(f"SpaceRobotParams: {name} must be >= 0, got {getattr(self, name)}")
        if self.k1 == 0 or self.k2 == 0:
            raise ValueError("SpaceRobotParams: k1 and k2 must be nonzero")
        if self.kinematics not in _KINEMATICS:
            raise ValueError(f"SpaceRobotParams: kinematics must be one of {_KINEMATICS}")
        if self.output not in _OUTPUTS:
            raise ValueError(f"SpaceRobotParams: output must be one of {_OUTPUTS}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Field names (the ``--set`` names of the command line)."""
        return tuple(f.name for f in fields(cls))

    def ArmParams(self) -> FlexibleArmParams:
        """The arm as :class:`FlexibleArmParams` with *unit* mode constants (the constants
        ``k_j`` are applied by the change of coordinates ``scaling * psi`` of the model data)."""
        return FlexibleArmParams(
            l=(self.l1, self.l2), rho=(self.rho1, self.rho2), EI=(self.EI1, self.EI2),
            m_e=(self.m_e1, self.m_e2), i_b=(self.i_b1, self.i_b2), alpha_d=self.alpha_d,
            num_modes=2, mode_kind="clamped_free", mode_scale=1.0, kinematics=self.kinematics,
            output="linear")

    def Base(self) -> FloatingBase:
        """The spacecraft as the arm's :class:`FloatingBase`: hub at ``(d, h)``, angle ``pi/2``."""
        return FloatingBase(offset=(self.d, self.h), angle=np.pi / 2)

    def Modes(self) -> tuple[LinkModes, LinkModes]:
        """The admissible functions (7.2) of both links, with the constants ``(k1, k2)``."""
        return _Data(self).modes


@dataclass(frozen=True, eq=False)
class _Model:
    """The model data of a :class:`SpaceRobotParams` (cached by :func:`_Data`)."""

    modes: tuple
    Q: tuple            # per link (4, 4) Gram matrix int rho* b b^T, b = [1, z, sigma_1, sigma_2]
    b_tip: tuple        # per link (4,) basis at z = l
    sig_tip: tuple      # per link (2,) sigma(l)
    slope: tuple        # per link (2,) sigma'(l)
    l: tuple
    i_b: tuple
    K: np.ndarray       # (9, 9)
    C: np.ndarray       # (9, 9)
    Bu: np.ndarray      # (9, 2)
    scaling: np.ndarray  # (9,) coordinates of ArmInertialTerms = scaling * psi
    exact: bool
    exact_output: bool
    arm: FlexibleArmParams
    base: FloatingBase


@functools.lru_cache(maxsize=64)
def _Data(params: SpaceRobotParams) -> _Model:
    """The model data of ``params`` (computed once per parameters)."""
    modes, Q, b_tip, sig, slope = [], [], [], [], []
    per = ((params.l1, params.rho1, params.EI1, params.m_e1),
           (params.l2, params.rho2, params.EI2, params.m_e2))
    for l, rho, EI, me in per:
        m = LinkModes(kind="clamped_free", num_modes=2, l=l, rho=rho, EI=EI,
                      scale=(params.k1, params.k2))
        q, bt = _LinkGram(m, l, me)
        modes.append(m)
        Q.append(Frozen(q))
        b_tip.append(Frozen(bt))
        sig.append(Frozen(m.tip_value.copy()))
        slope.append(Frozen(m.tip_slope.copy()))
    K = np.zeros((9, 9))
    K[5:7, 5:7] = modes[0].stiffness_matrix
    K[7:9, 7:9] = modes[1].stiffness_matrix
    Bu = np.zeros((9, 2))
    Bu[3, 0] = Bu[4, 1] = 1.0
    scaling = np.array([1, 1, 1, 1, 1, params.k1, params.k2, params.k1, params.k2], dtype=float)
    return _Model(modes=tuple(modes), Q=tuple(Q), b_tip=tuple(b_tip), sig_tip=tuple(sig),
                  slope=tuple(slope), l=(params.l1, params.l2), i_b=(params.i_b1, params.i_b2),
                  K=Frozen(K), C=Frozen(params.alpha_d * K), Bu=Frozen(Bu),
                  scaling=Frozen(scaling), exact=params.kinematics == "exact",
                  exact_output=params.output == "exact", arm=params.ArmParams(),
                  base=params.Base())

