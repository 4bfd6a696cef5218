"""What the default nonlinear call keeps instead of computing again (mesh._RatioTerms, the
scales kept on a solution, tails._SchurPart and _Tail._Modes by value, the one-speed profile
grid, _ModalOffsets without the short-step series): each against the formula it replaces,
written out here, bit for bit."""

import numpy as np
import pytest
import scipy.linalg
from scipy.ndimage import maximum_filter1d

from drake_stableinv.inversion import mesh, tails


def _OldRatios(err, tol):
    """mesh._Ratios as it was: everything computed for the one tolerance."""
    h = err.h
    density = maximum_filter1d(np.maximum(err.local, 1e-300) / h**4, size=mesh._NEIGHBOURS)
    ratio = (density * h**4 / (mesh._THETA * tol)) ** 0.25
    g = np.maximum(err.contribution, 0.0)
    if g.size and not np.all(np.isfinite(g)):
        ratio = np.maximum(ratio, mesh._MAX_REFINE)
    elif g.size:
        g6 = g ** (1.0 / 6.0)
        ratio = np.maximum(ratio, (g6 * (g6.sum(axis=0) / (mesh._THETA * tol)) ** 0.2).max(axis=1))
    return ratio


@pytest.mark.parametrize("contribution", ["finite", "empty", "infinite"])
def test_ratios_of_one_estimate_at_many_tolerances_equal_the_fresh_ones(contribution):
    """The tolerance table asks for the ratios of one estimate at six tolerances: with the
    tolerance-independent parts kept on the estimate, each is the one computed from scratch,
    bit for bit (and so are the predicted densities and node counts)."""
    rng = np.random.default_rng(7)
    K = 57
    h = rng.uniform(1e-3, 5e-2, K)
    local = rng.uniform(0.0, 1e-4, K) * h**4 / 1e-8
    local[3] = 0.0  # floored at 1e-300
    g = {"finite": rng.uniform(0.0, 1e-6, (K, 4)), "empty": np.zeros((K, 0)),
         "infinite": np.where(np.arange(K)[:, None] == 5, np.inf, rng.uniform(0, 1e-6, (K, 2)))}
    err = mesh._MeshError(local, h, g[contribution], 1e-5)
    times = np.concatenate([[0.0], np.cumsum(h)])

    class Grid:
        pass

    grid = Grid()
    grid.times, grid.h, grid.seg = times, h, [0, 20, K]
    for tol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-3):
        fresh = _OldRatios(err, tol)
        np.testing.assert_array_equal(mesh._Ratios(err, tol), fresh)
        np.testing.assert_array_equal(mesh._Ratios(err, tol, refine_only=True),
                                      np.maximum(fresh, 1.0))
        rho = mesh._Densities(grid, fresh, clip=False)
        np.testing.assert_array_equal(mesh._PredictedDensities(grid, err, tol), rho)
        lo, hi = times[4] + 0.3 * h[4], times[40]
        assert mesh._PredictedNodes(grid, err, tol, lo, hi, rho) == \
            mesh._PredictedNodes(grid, mesh._MeshError(local, h, g[contribution], 1e-5), tol,
                                 lo, hi)
    assert err.ratio_terms is not None


def test_schur_parts_by_value_are_fresh_copies():
    """_SchurPart kept by the matrix's value: the same subspaces as scipy's ordered Schur form,
    for both sides, and each call a copy of its own (an edit does not reach the next tail)."""
    rng = np.random.default_rng(11)
    A = rng.normal(size=(5, 5))
    for side, sort in (("pre", "rhp"), ("post", "lhp")):
        T, Q, k = scipy.linalg.schur(A, output="real", sort=sort)
        Q1, T1 = tails._SchurPart(A.copy(), side)
        np.testing.assert_array_equal(Q1, Q[:, :k])
        np.testing.assert_array_equal(T1, T[:k, :k])
        Q1[:] = 0.0
        T1[:] = 0.0
        Q2, T2 = tails._SchurPart(A, side)
        np.testing.assert_array_equal(Q2, Q[:, :k])
        np.testing.assert_array_equal(T2, T[:k, :k])


def _Tail(T, w, side="pre"):
    d = T.shape[0]
    z = np.zeros(d)
    return tails._Tail(side, 0.0, z, z, np.zeros(1), np.eye(d), T, w, np.eye(d),
                       np.ones((1, d)), None, np.zeros(1))


def test_modes_by_value_and_the_one_speed_profile_grid():
    """Two tails of the same ``T`` share its eigendecomposition (read-only) and keep their own
    modal coefficients; the profile grid of a tail with one speed (a real mode, a conjugate
    pair) equals the grid through the amplitudes of every mode, as it was computed before."""
    T = np.array([[0.8, 3.0], [-3.0, 0.8]])  # a conjugate pair, one speed
    a, b = _Tail(T, np.array([1.0, 0.5])), _Tail(T.copy(), np.array([-2.0, 0.1]))
    lam_a, V_a, c_a = a._Modes()
    lam_b, V_b, c_b = b._Modes()
    lam, V = np.linalg.eig(T)
    np.testing.assert_array_equal(lam_a, lam)
    np.testing.assert_array_equal(V_b, V)
    np.testing.assert_array_equal(c_b, np.linalg.solve(V, b.w.astype(complex)))
    assert not c_a.tolist() == c_b.tolist()
    with pytest.raises(ValueError):
        lam_a[0] = 0.0
    for tail, length in ((a, 7.3), (_Tail(np.array([[2.5]]), np.array([0.3])), 4.1),
                         (_Tail(np.array([[-1.5]]), np.array([0.3]), "post"), 0.7)):
        lam_t, V_t, c_t = tail._Modes()
        amp = np.abs(tail.Q @ (V_t * c_t[None, :])).max(axis=0)
        s = np.linspace(0.0, length, 4001)
        e = amp[:, None] * np.exp(np.outer(np.real(lam_t) * tail.sign, s))
        excited = e >= 1e-6 * e.max(axis=0)[None, :]
        om = 2.0 * np.max(np.where(excited, np.abs(lam_t)[:, None], 0.0), axis=0)
        rho = np.maximum(400.0 / length, 4.0 * om)
        C = np.concatenate([[0.0], np.cumsum(0.5 * (rho[1:] + rho[:-1]) * np.diff(s))])
        n = int(min(7999, max(400, np.ceil(C[-1]))))
        ref = np.interp(np.linspace(0.0, C[-1], n + 1), C, s)
        ref[0], ref[-1] = 0.0, length
        np.testing.assert_array_equal(tails._ProfileGrid(tail, length), ref)


@pytest.mark.parametrize("short", [False, True])
def test_modal_offsets_without_short_steps_equal_the_series_form(short):
    """Without a step with ``|mu D| < 1e-4`` the offsets skip the series of the short steps:
    the same values as through ``np.where`` of both forms (and with one, that form)."""
    rng = np.random.default_rng(5)
    K = 300
    s = np.concatenate([[0.0], np.cumsum(rng.uniform(1e-3, 2e-2, K - 1))])
    if short:
        s[10] = s[9] + 1e-7
    lam = np.array([-3.0 + 8.0j, 2.0 + 0.0j, -0.5 + 0.0j])
    g = rng.normal(size=(3, K)) + 1j * rng.normal(size=(3, K))
    for side in ("pre", "post"):
        pick = lam.real < 0 if side == "pre" else lam.real > 0
        mu = np.where(side == "pre", lam, -lam)[pick][:, None]
        gp = g[pick]
        ref = -g / lam[:, None]
        cp = np.empty_like(gp)
        cp[:, -1] = gp[:, -1] / -mu[:, 0]
        D = np.diff(s)[None, :]
        z = mu * D
        E = np.exp(z)
        small = np.abs(z) < 1e-4
        assert small.any() == short
        zs = np.where(small, 1.0, z)
        I0 = np.where(small, D * (1 + z / 2), D * np.expm1(zs) / zs)
        I1 = np.where(small, D * D * (0.5 + z / 3), D * D * (E * (zs - 1) + 1) / (zs * zs))
        slope = (gp[:, 1:] - gp[:, :-1]) / D
        tails._BackwardRecurrence(cp, mu[:, 0], s, gp[:, :-1] * I0 + slope * I1)
        ref[pick] = cp
        np.testing.assert_array_equal(tails._ModalOffsets(side, s, g, lam), ref)
