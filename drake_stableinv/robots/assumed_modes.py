"""Assumed-modes admissible functions of a flexible link and their modal integrals.

The transverse deflection of an Euler-Bernoulli link of length ``l`` is approximated by
``w(z, t) = sum_j phi_j(z) q_j(t)`` (thesis (6.7), (7.1)).  Two families of admissible functions are
provided, both clamped at the hub (``phi(0) = phi'(0) = 0``):

``"polynomial"``
    ``phi_j(z) = (z / l)^(j + 1)``, ``j = 1..M`` (thesis (6.8), used in Chapter 6).
``"clamped_free"``
    the clamped-free beam eigenfunctions of thesis (7.2)-(7.3) (used in Chapter 7),

    ``phi_j(z) = k_j [(cosh b_j l + cos b_j l)(cosh b_j z - cos b_j z)
    - (sinh b_j l - sin b_j l)(sinh b_j z - sin b_j z)]``,

    with ``b_j l`` the ``j``-th positive root of ``1 + cos(b l) cosh(b l) = 0`` (computed
    numerically).  The constant ``k_j`` multiplies the whole bracket (DESIGN.md erratum of (7.2));
    the bracket equals ``(cosh b_j l + cos b_j l)`` times the textbook mode
    ``cosh - cos - kappa_j (sinh - sin)``.

The modal integrals needed by a Lagrangian model (thesis (6.15), (7.12), (C.1)-(C.3)) are exact:
closed form for the polynomials, Gauss-Legendre quadrature of high order for the eigenfunctions
(entire functions).

Units: ``l`` [m], ``rho`` [kg/m], ``EI`` [N m^2]; ``phi`` is dimensionless when the scale is
dimensionless, so the modal coordinates ``q_j`` are in metres.
"""

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.optimize import brentq

__all__ = ["LinkModes", "ClampedFreeRoots", "MODE_KINDS"]

MODE_KINDS = ("polynomial", "clamped_free")
_SCALE_NAMES = ("tip", "mean_square")
_NUM_GAUSS = 96  # Gauss-Legendre nodes of the eigenfunctions' integrals (b l up to ~40)


def _ReadOnly(*arrays):
    for a in arrays:
        a.setflags(write=False)
    return arrays


def ClampedFreeRoots(num_modes: int) -> np.ndarray:
    """The first ``num_modes`` positive roots ``x = b l`` of ``1 + cos(x) cosh(x) = 0`` (7.3).

    Parameters
    ----------
    num_modes : int
        Number of roots.

    Returns
    -------
    (num_modes,) ndarray
        ``[1.8751, 4.6941, 7.8548, 10.9955, ...]`` (dimensionless); root ``j`` lies in
        ``((j - 1) pi, j pi)``.
    """

    # cos(x) + 1 / cosh(x) has the same roots and stays O(1) for large x.
    def f(x):
        return np.cos(x) + 1.0 / np.cosh(x)

    return np.array(
        [brentq(f, (j - 1) * np.pi, j * np.pi, xtol=1e-15, rtol=4 * np.finfo(float).eps)
         for j in range(1, num_modes + 1)]
    )


@dataclass(frozen=True)
class LinkModes:
    """Admissible functions of one flexible link and their modal integrals.

    Parameters
    ----------
    kind : {"polynomial", "clamped_free"}
        Family of admissible functions: (6.8) or (7.2)-(7.3).
    num_modes : int
        Number of modes ``M >= 0``.
    l : float
        Link length [m].
    rho : float
        Mass per unit length [kg/m].
    EI : float
        Bending stiffness (Young's modulus times area moment) [N m^2].
    scale : float, tuple of float, or {"tip", "mean_square"}
        Multiplier of each raw function (a number applies to all modes).  The raw functions are
        ``(z/l)^(j+1)`` and the bracket of (7.2) (i.e. ``k_j = scale_j``).  ``"tip"`` chooses the
        multiplier so that ``phi_j(l) = 1``; ``"mean_square"`` so that ``(1/l) int phi_j^2 dz = 1``
        (for ``"clamped_free"`` this is the textbook ``cosh - cos - kappa (sinh - sin)`` mode).

    Notes
    -----
    All arrays are float (the modes are evaluated at constant points); the integrals are cached.
    ``mass_matrix``, ``stiffness_matrix``, ``first_moment`` and ``mass_integral`` exclude any tip
    mass; a model adds ``m_e phi(l) phi(l)^T`` etc. itself (thesis
    ``rho* = rho + m_e delta(z - l)``).
    """

    kind: str = "polynomial"
    num_modes: int = 2
    l: float = 1.0
    rho: float = 1.0
    EI: float = 1.0
    scale: float | tuple[float, ...] | str = 1.0

    def __post_init__(self):
        if self.kind not in MODE_KINDS:
            raise ValueError(f"LinkModes: kind must be one of {MODE_KINDS}, got {self.kind!r}")
        if int(self.num_modes) != self.num_modes or self.num_modes < 0:
            raise ValueError(f"LinkModes: num_modes must be an integer >= 0, got {self.num_modes}")
        object.__setattr__(self, "num_modes", int(self.num_modes))
        if not self.l > 0:
            raise ValueError(f"LinkModes: l must be > 0, got {self.l}")
        if isinstance(self.scale, str):
            if self.scale not in _SCALE_NAMES:
                raise ValueError(
                    f"LinkModes: scale must be a number, a tuple or one of {_SCALE_NAMES}, "
                    f"got {self.scale!r}")
        elif np.ndim(self.scale) == 1:
            object.__setattr__(self, "scale", tuple(float(s) for s in self.scale))
            if len(self.scale) != self.num_modes:
                raise ValueError(
                    f"LinkModes: scale has {len(self.scale)} entries for {self.num_modes} modes")
        else:
            object.__setattr__(self, "scale", float(self.scale))

    # ---- shape functions -------------------------------------------------------------------

    @cached_property
    def beta_l(self) -> np.ndarray:
        """``(M,)`` dimensionless ``b_j l`` (roots of (7.3)); empty for ``"polynomial"``."""
        if self.kind == "clamped_free":
            return ClampedFreeRoots(self.num_modes)
        return np.zeros(0)

    @cached_property
    def _raw_to_scaled(self) -> np.ndarray:
        """``(M,)`` multipliers ``k_j`` applied to the raw functions."""
        if self.scale == "tip":
            return 1.0 / self._Raw(np.array([self.l]), 0)[:, 0]
        if self.scale == "mean_square":
            zg, wg = self._GaussNodes()
            return 1.0 / np.sqrt((self._Raw(zg, 0) ** 2) @ wg / self.l)
        return np.broadcast_to(np.asarray(self.scale, dtype=float), (self.num_modes,)).copy()

    def _Raw(self, z: np.ndarray, order: int) -> np.ndarray:
        """Unscaled functions (order 0, 1, 2 derivative), shape ``(M, len(z))``."""
        z = np.asarray(z, dtype=float)
        M, l = self.num_modes, self.l
        if self.kind == "polynomial":
            j = np.arange(1, M + 1)[:, None]  # exponent is j + 1
            s = z[None, :] / l
            if order == 0:
                return s ** (j + 1)
            if order == 1:
                return (j + 1) * s**j / l
            return (j + 1) * j * s ** (j - 1) / l**2
        bl = self.beta_l[:, None]
        b = bl / l
        x = b * z[None, :]
        A = np.cosh(bl) + np.cos(bl)
        B = np.sinh(bl) - np.sin(bl)
        # A cosh x - B sinh x = ((A - B) e^x + (A + B) e^-x) / 2, with A - B computed without
        # cancellation (A - B = e^-bl + cos bl + sin bl): stable for high modes.
        AmB = np.exp(-bl) + np.cos(bl) + np.sin(bl)
        ApB = A + B
        ex, emx = np.exp(x), np.exp(-x)
        hyp_c = 0.5 * (AmB * ex + ApB * emx)  # A cosh - B sinh
        hyp_s = 0.5 * (AmB * ex - ApB * emx)  # A sinh - B cosh
        c, s = np.cos(x), np.sin(x)
        if order == 0:
            return hyp_c - A * c + B * s
        if order == 1:
            return b * (hyp_s + A * s + B * c)
        return b**2 * (hyp_c + A * c - B * s)

    def _Scaled(self, z, order: int) -> np.ndarray:
        """The scaled functions' derivative of ``order`` at ``z``, shape ``(M,) + shape(z)``."""
        z = np.asarray(z, dtype=float)
        out = self._raw_to_scaled[:, None] * self._Raw(z.reshape(-1), order)
        return out.reshape((self.num_modes,) + z.shape)

    def phi(self, z) -> np.ndarray:
        """Shape functions ``phi_j(z)``, shape ``(M,) + shape(z)``, dimensionless for a
        dimensionless scale.

        Parameters
        ----------
        z : float or array_like
            Positions along the link [m], ``0 <= z <= l``.
        """
        return self._Scaled(z, 0)

    def dphi(self, z) -> np.ndarray:
        """First derivatives ``phi_j'(z)`` [1/m] at the points ``z`` [m] (shapes as :meth:`phi`).

        Parameters
        ----------
        z : float or array_like
        """
        return self._Scaled(z, 1)

    def ddphi(self, z) -> np.ndarray:
        """Second derivatives ``phi_j''(z)`` [1/m^2] at the points ``z`` [m] (shapes as
        :meth:`phi`).

        Parameters
        ----------
        z : float or array_like
        """
        return self._Scaled(z, 2)

    # ---- modal integrals -------------------------------------------------------------------

    def _GaussNodes(self):
        x, w = np.polynomial.legendre.leggauss(_NUM_GAUSS)
        return 0.5 * self.l * (x + 1.0), 0.5 * self.l * w

    @cached_property
    def _polynomial_moments(self):
        # int_0^l (z/l)^p dz = l / (p + 1)
        M, l = self.num_modes, self.l
        j = np.arange(1, M + 1)
        k = self._raw_to_scaled
        mass = self.rho * l / (j[:, None] + j[None, :] + 3) * np.outer(k, k)
        if M:
            jj = j[:, None] * j[None, :]
            den = np.maximum(j[:, None] + j[None, :] - 1, 1)
            stiff = self.EI * jj * (j[:, None] + 1) * (j[None, :] + 1) / (l**3 * den)
            stiff = stiff * np.outer(k, k)
        else:
            stiff = np.zeros((0, 0))
        first = self.rho * l**2 / (j + 3) * k
        zeroth = self.rho * l / (j + 2) * k
        return _ReadOnly(mass, stiff, first, zeroth)

    @cached_property
    def _quadrature_moments(self):
        zg, wg = self._GaussNodes()
        p, pdd = self.phi(zg), self.ddphi(zg)
        mass = self.rho * (p * wg) @ p.T
        stiff = self.EI * (pdd * wg) @ pdd.T
        first = self.rho * p @ (wg * zg)
        zeroth = self.rho * p @ wg
        return _ReadOnly(0.5 * (mass + mass.T), 0.5 * (stiff + stiff.T), first, zeroth)

    def _Moments(self):
        if self.kind == "polynomial":
            return self._polynomial_moments
        return self._quadrature_moments

    @property
    def mass_matrix(self) -> np.ndarray:
        """``(M, M)`` ``int_0^l rho phi_i phi_j dz`` [kg m]."""
        return self._Moments()[0]

    @property
    def stiffness_matrix(self) -> np.ndarray:
        """``(M, M)`` ``int_0^l EI phi_i'' phi_j'' dz`` [N/m] (thesis (6.15), (7.12))."""
        return self._Moments()[1]

    @property
    def first_moment(self) -> np.ndarray:
        """``(M,)`` ``int_0^l rho z phi_j dz`` [kg m] (thesis (C.2) ``N_i`` without tip mass)."""
        return self._Moments()[2]

    @property
    def mass_integral(self) -> np.ndarray:
        """``(M,)`` ``int_0^l rho phi_j dz`` [kg] (thesis (C.2) ``N_{i+2}`` without tip mass)."""
        return self._Moments()[3]

    @cached_property
    def tip_value(self) -> np.ndarray:
        """``(M,)`` ``phi_j(l)`` (dimensionless)."""
        return _ReadOnly(self.phi(self.l))[0]

    @cached_property
    def tip_slope(self) -> np.ndarray:
        """``(M,)`` ``phi_j'(l)`` [1/m]."""
        return _ReadOnly(self.dphi(self.l))[0]

    @property
    def mass(self) -> float:
        """``int_0^l rho dz = rho l`` [kg]."""
        return self.rho * self.l

    @property
    def static_moment(self) -> float:
        """``int_0^l rho z dz = rho l^2 / 2`` [kg m]."""
        return 0.5 * self.rho * self.l**2

    @property
    def hub_inertia(self) -> float:
        """``int_0^l rho z^2 dz = rho l^3 / 3`` [kg m^2] (about the hub)."""
        return self.rho * self.l**3 / 3.0
