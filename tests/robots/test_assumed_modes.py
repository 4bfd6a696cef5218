"""Tests of drake_stableinv.robots.assumed_modes: shape functions (6.8), (7.2)-(7.3) and the
modal integrals, against closed forms and independent quadrature."""

import numpy as np
import pytest
from scipy.integrate import quad

from drake_stableinv.robots.assumed_modes import ClampedFreeRoots, LinkModes

# Known roots of 1 + cos(x) cosh(x) = 0 (e.g. Meirovitch, Elements of Vibration Analysis).
KNOWN_ROOTS = [1.875104068711961, 4.694091132974175, 7.854757438237613, 10.995540734875467,
               14.137168391046471]


def test_clamped_free_roots():
    x = ClampedFreeRoots(5)
    np.testing.assert_allclose(x, KNOWN_ROOTS, rtol=1e-13)
    np.testing.assert_allclose(1.0 + np.cos(x) * np.cosh(x), 0.0, atol=1e-9)
    # Asymptotically (2j - 1) pi / 2.
    x20 = ClampedFreeRoots(20)
    assert abs(x20[-1] - 39 * np.pi / 2) < 1e-12
    assert np.all(np.diff(x20) > 2.8)


@pytest.mark.parametrize("kind", ["polynomial", "clamped_free"])
def test_clamped_boundary_conditions_and_derivatives(kind):
    m = LinkModes(kind=kind, num_modes=3, l=1.7, rho=0.4, EI=2.0)
    np.testing.assert_allclose(m.phi(0.0), 0.0, atol=1e-12)
    np.testing.assert_allclose(m.dphi(0.0), 0.0, atol=1e-12)
    z = np.linspace(0.05, 1.65, 9)
    h = 1e-5
    scale = np.max(np.abs(m.ddphi(z)))
    np.testing.assert_allclose((m.phi(z + h) - m.phi(z - h)) / (2 * h), m.dphi(z),
                               atol=1e-8 * scale)
    np.testing.assert_allclose((m.dphi(z + h) - m.dphi(z - h)) / (2 * h), m.ddphi(z),
                               atol=1e-7 * scale)
    assert m.phi(z).shape == (3, 9)
    assert m.phi(0.3).shape == (3,)
    np.testing.assert_allclose(m.tip_value, m.phi(1.7), rtol=1e-15)
    np.testing.assert_allclose(m.tip_slope, m.dphi(1.7), rtol=1e-15)


def test_polynomial_closed_forms():
    l, rho, EI = 1.3, 0.7, 2.5
    m = LinkModes("polynomial", 3, l, rho, EI)
    z = np.linspace(0, l, 7)
    for j in range(3):
        np.testing.assert_allclose(m.phi(z)[j], (z / l) ** (j + 2), rtol=1e-14)
    # Independent adaptive quadrature of every integral.
    def sig(j, z):
        return (z / l) ** (j + 2)

    def sig2(j, z):
        return (j + 2) * (j + 1) * z**j / l ** (j + 2)

    for i in range(3):
        for j in range(3):
            mij = quad(lambda z, i=i, j=j: rho * sig(i, z) * sig(j, z), 0, l)[0]
            kij = quad(lambda z, i=i, j=j: EI * sig2(i, z) * sig2(j, z), 0, l)[0]
            assert m.mass_matrix[i, j] == pytest.approx(mij, rel=1e-13)
            assert m.stiffness_matrix[i, j] == pytest.approx(kij, rel=1e-13)
        assert m.first_moment[i] == pytest.approx(quad(lambda z, i=i: rho * z * sig(i, z), 0, l)[0],
                                                  rel=1e-13)
        assert m.mass_integral[i] == pytest.approx(quad(lambda z, i=i: rho * sig(i, z), 0, l)[0],
                                                   rel=1e-13)
    np.testing.assert_allclose(m.tip_value, 1.0)
    np.testing.assert_allclose(m.tip_slope, np.array([2.0, 3.0, 4.0]) / l)
    # Two modes: the kernel of (6.15) is EI/l^3 [[4, 6], [6, 12]] (A3 of (6.56)).
    m2 = LinkModes("polynomial", 2, l, rho, EI)
    np.testing.assert_allclose(m2.stiffness_matrix, EI / l**3 * np.array([[4, 6], [6, 12]]),
                               rtol=1e-14)
    np.testing.assert_allclose(m2.mass_matrix, rho * l * np.array([[1 / 5, 1 / 6], [1 / 6, 1 / 7]]),
                               rtol=1e-14)
    assert m.mass == pytest.approx(rho * l)
    assert m.static_moment == pytest.approx(rho * l**2 / 2)
    assert m.hub_inertia == pytest.approx(rho * l**3 / 3)


def test_clamped_free_eigenfunction_properties():
    l, rho, EI = 0.8, 0.25, 1.5
    m = LinkModes("clamped_free", 6, l, rho, EI, scale="mean_square")
    b = m.beta_l / l
    # Free end: phi''(l) = phi'''(l) = 0 (third derivative by central differences).
    h = 1e-6
    d3 = (m.ddphi(l) - m.ddphi(l - h)) / h
    assert np.all(np.abs(m.ddphi(l)) < 1e-9 * b**2)
    assert np.all(np.abs(d3) < 1e-3 * b**3)
    # Orthogonality and the textbook normalization (1/l) int phi^2 = 1, |phi(l)| = 2.
    np.testing.assert_allclose(m.mass_matrix, rho * l * np.eye(6), atol=1e-12)
    np.testing.assert_allclose(np.abs(m.tip_value), 2.0, rtol=1e-12)
    # Stiffness: int EI phi_i'' phi_j'' = EI b_j^4 int phi_i phi_j.
    np.testing.assert_allclose(m.stiffness_matrix, EI * np.diag(b**4) * l, rtol=1e-11,
                               atol=1e-9 * EI * b[-1] ** 4 * l)
    # First moments against adaptive quadrature.
    for j in range(6):
        fz = quad(lambda z, j=j: rho * z * m.phi(z)[j], 0, l, epsabs=1e-14, limit=200)[0]
        f0 = quad(lambda z, j=j: rho * m.phi(z)[j], 0, l, epsabs=1e-14, limit=200)[0]
        assert m.first_moment[j] == pytest.approx(fz, rel=1e-10, abs=1e-14)
        assert m.mass_integral[j] == pytest.approx(f0, rel=1e-10, abs=1e-14)


def test_clamped_free_thesis_bracket_and_scales():
    l = 1.2
    raw = LinkModes("clamped_free", 3, l, 1.0, 1.0)  # k_j = 1: the bracket of (7.2)
    z = np.linspace(0, l, 11)
    bl = raw.beta_l
    b = bl / l
    x = b[:, None] * z[None, :]
    bracket = ((np.cosh(bl) + np.cos(bl))[:, None] * (np.cosh(x) - np.cos(x))
               - (np.sinh(bl) - np.sin(bl))[:, None] * (np.sinh(x) - np.sin(x)))
    np.testing.assert_allclose(raw.phi(z), bracket, rtol=1e-10, atol=1e-10 * np.abs(bracket).max())
    # The bracket is (cosh bl + cos bl) times the textbook mode.
    ms = LinkModes("clamped_free", 3, l, 1.0, 1.0, scale="mean_square")
    np.testing.assert_allclose(raw.phi(z), (np.cosh(bl) + np.cos(bl))[:, None] * ms.phi(z),
                               rtol=1e-10, atol=1e-12)
    tip = LinkModes("clamped_free", 3, l, 1.0, 1.0, scale="tip")
    np.testing.assert_allclose(tip.tip_value, 1.0, rtol=1e-14)
    tup = LinkModes("clamped_free", 3, l, 1.0, 1.0, scale=(2.0, -1.0, 0.5))
    np.testing.assert_allclose(tup.phi(z), np.array([2.0, -1.0, 0.5])[:, None] * raw.phi(z),
                               rtol=1e-14)
    k = np.array([2.0, -1.0, 0.5])
    np.testing.assert_allclose(tup.mass_matrix, np.outer(k, k) * raw.mass_matrix,
                               rtol=1e-12, atol=1e-12)


def test_high_modes_are_numerically_stable():
    m = LinkModes("clamped_free", 10, 1.0, 1.0, 1.0, scale="mean_square")
    np.testing.assert_allclose(m.mass_matrix, np.eye(10), atol=1e-10)
    assert np.all(np.isfinite(m.phi(np.linspace(0, 1, 50))))
    np.testing.assert_allclose(np.abs(m.tip_value), 2.0, rtol=1e-9)


def test_zero_modes_and_validation():
    m = LinkModes("clamped_free", 0, 1.0, 1.0, 1.0)
    assert m.mass_matrix.shape == (0, 0) and m.stiffness_matrix.shape == (0, 0)
    assert m.tip_value.shape == (0,) and m.first_moment.shape == (0,)
    assert LinkModes("polynomial", 0).mass_matrix.shape == (0, 0)
    with pytest.raises(ValueError, match="kind"):
        LinkModes("fourier", 2)
    with pytest.raises(ValueError, match="num_modes"):
        LinkModes("polynomial", -1)
    with pytest.raises(ValueError, match="entries"):
        LinkModes("polynomial", 2, scale=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="scale"):
        LinkModes("polynomial", 2, scale="unit")
    with pytest.raises(ValueError, match="l must"):
        LinkModes("polynomial", 2, l=0.0)
    assert hash(LinkModes()) == hash(LinkModes())
