"""The vectorized pieces of the error-controlled mesh loop (drake_stableinv.inversion.mesh,
continuation, adaptive) against plain references: the bins of the node errors against
``np.array_split``, the first grid's prior density against a loop over the modes, the sorted
distinct auxiliary points against ``np.unique``, the batched truncation errors against the matrix
exponential, the end equilibrium's boundary rows computed once per problem, and the node rates the
error estimate hands to the assembly of the result.
"""

import copy
import math

import numpy as np
import pytest
import scipy.linalg
from pydrake.systems.primitives import LinearSystem

import drake_stableinv as dsi
from drake_stableinv.inversion import adaptive, continuation, mesh, nonlinear
from drake_stableinv.inversion.analysis import LinearizeAt, ReportFromLinearization, SelectPorts
from drake_stableinv.inversion.collocation import _SampleRates
from drake_stableinv.inversion.options import NonlinearOptions
from drake_stableinv.inversion.sweep import SplitBoundaryRows
from tests.inversion.nonlinear_systems import MASS_REF
from tests.systems import TwoMassParams, TwoMassPlant


def _SplitMaxima(values, bins):
    """The first largest entry of each group of ``np.array_split`` (NaN largest), by a loop."""
    out = []
    for idx in np.array_split(np.arange(values.size), bins):
        out.append(int(idx[np.argmax(values[idx])]))
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 15, 16, 17, 31, 33, 100, 257])
def test_bin_maxima_are_those_of_the_groups_of_array_split(n):
    rng = np.random.default_rng(n)
    for trial in range(4):
        v = rng.random(n)
        if trial == 1:
            v = np.round(v, 1)  # ties: the first one
        if trial == 2 and n > 4:
            v[n // 3] = np.nan  # NaN counts as the largest, as argmax has it
        if trial == 3:
            v[:] = 0.0
        bins = min(mesh._BINS, n)
        assert list(mesh._BinMaxima(v, bins)) == _SplitMaxima(v, bins)


class _Ref:
    t0, tf = 1.0, 3.0


def _PriorByLoop(t, eig_a, eig_b, factor, layers):
    """The density of mesh._PriorDensity point by point, mode by mode (math)."""
    eig = list(eig_a) + list(eig_b)
    speed = max([2.0 * np.pi / (_Ref.tf - _Ref.t0)] + [max(abs(complex(e)) for e in eig)])
    out = []
    for s in t:
        if _Ref.t0 <= s <= _Ref.tf:
            out.append(speed / factor)
            continue
        rho = 0.0
        modes = []
        if s < _Ref.t0:
            for lam in eig_a:
                if lam.real > 0:
                    modes.append((lam, _Ref.t0 - s))
                elif layers is not None:
                    modes.append((lam, max(s - layers[0], 0.0)))
        else:
            for lam in eig_b:
                if lam.real < 0:
                    modes.append((lam, s - _Ref.tf))
                elif layers is not None:
                    modes.append((lam, max(layers[1] - s, 0.0)))
        for lam, d in modes:
            rho = max(rho, abs(lam) * math.exp(-abs(lam.real) * d / 4.0) / factor)
        out.append(rho)
    return np.array(out)


@pytest.mark.parametrize("layers", [None, (-2.0, 6.0)])
def test_prior_density_is_the_largest_density_of_the_excited_modes(layers):
    eig_a = np.array([2.0 + 30.0j, 2.0 - 30.0j, -9.9 + 27.0j, -9.9 - 27.0j, 0.5, -1.4])
    eig_b = np.array([6.1 + 29.8j, 6.1 - 29.8j, -1.4 + 22.8j, -1.4 - 22.8j, -0.3, 3.0])
    t = np.concatenate([np.linspace(-2.0, 6.0, 801), [_Ref.t0, _Ref.tf]])
    got = mesh._PriorDensity(t, _Ref, eig_a, eig_b, 0.05, layers)
    assert np.allclose(got, _PriorByLoop(t, eig_a, eig_b, 0.05, layers), rtol=1e-14, atol=0.0)
    # inside the move: the fastest of the move and the modes, nothing decays
    inside = np.linspace(_Ref.t0, _Ref.tf, 11)
    fastest = max(abs(complex(e)) for e in np.concatenate([eig_a, eig_b]))
    assert np.allclose(mesh._PriorDensity(inside, _Ref, eig_a, eig_b, 0.05), fastest / 0.05,
                       rtol=1e-15, atol=0.0)
    # modes of one equilibrium only: the other side has nothing to decay
    one = mesh._PriorDensity(t, _Ref, eig_a, np.zeros(0), 0.05, layers)
    assert np.allclose(one, _PriorByLoop(t, eig_a, [], 0.05, layers), rtol=1e-14, atol=0.0)
    assert np.all(one[t > _Ref.tf] == 0.0)


@pytest.mark.parametrize("span", [(1.0, 2.0), (-3.3, 0.7), (0.0, 1e-3), (-0.1866, 3.7515)])
def test_sorted_unique_is_np_unique_bit_for_bit(span):
    a, b = span
    L = b - a
    v = np.concatenate([a + L * mesh._UNIFORM, a + L * mesh._GEOMETRIC, b - L * mesh._GEOMETRIC])
    want, got = np.unique(v), mesh._SortedUnique(v)
    assert got.shape == want.shape and np.array_equal(got.view(np.int64), want.view(np.int64))
    assert np.array_equal(mesh._SortedUnique(np.array([3.0, 1.0, 3.0, 2.0, 1.0])), [1, 2, 3])


@pytest.mark.parametrize("K", [7, mesh._BLOCK + 905])
def test_truncation_errors_are_boole_on_the_exponential_flow(K):
    """h 32/90 (E(3/4) r(1/4) + E(1/4) r(3/4)) with E(a) ~ expm(a h J), J the mean of the node
    Jacobians; the (2, 2) Pade approximant is exact to O((h |J|)^5): here h |J| ~ 0.03.  Also
    across a block boundary of the batched solve."""
    rng = np.random.default_rng(K)
    d = 3
    h = 0.01 * (1.0 + rng.random(K))
    Jn = rng.normal(size=(K + 1, d, d))
    Jl = Jn + 0.1 * rng.normal(size=(K + 1, d, d))
    it = type("It", (), {})()
    it.nodes = type("Ev", (), {"zdot_z": Jn})()
    it.left = type("Ev", (), {"zdot_z": Jl})()
    grid = type("Grid", (), {"h": h})()
    r = [rng.normal(size=(d, K)), rng.normal(size=(d, K))]
    got = mesh._Truncation(it, grid, r)
    for k in (0, 1, K // 2, K - 1):
        J = 0.5 * (Jn[k] + Jl[k + 1])
        want = h[k] * 32.0 / 90.0 * (scipy.linalg.expm(0.75 * h[k] * J) @ r[0][:, k]
                                     + scipy.linalg.expm(0.25 * h[k] * J) @ r[1][:, k])
        assert np.allclose(got[:, k], want, rtol=1e-8, atol=1e-10 * np.abs(want).max())


@pytest.fixture(scope="module")
def solved():
    """A two-mass problem solved on its first error-controlled grid of the move."""
    plant = TwoMassPlant(TwoMassParams(), True)
    context = plant.CreateDefaultContext()
    u_port, y_port = SelectPorts(plant, None, None)
    report = ReportFromLinearization(LinearizeAt(plant, context, u_port, y_port))
    opts = NonlinearOptions.FromKeywords("sweep", tolerance=1e-6, window=None, time_step=None)
    problem = nonlinear._Setup(plant, MASS_REF, report, u_port, y_port, context, opts)
    span = (MASS_REF.t0, MASS_REF.tf)
    sol = adaptive._SolveOn(problem, span, span)
    return problem, sol


def test_stable_rows_are_computed_once_per_end_equilibrium(solved):
    problem, _ = solved
    ev = problem.end.ev
    first = continuation._StableRows(problem, ev)
    assert np.array_equal(first, SplitBoundaryRows(ev.zdot_z[0], "stable"))
    assert continuation._StableRows(problem, ev) is first  # kept
    with pytest.raises(ValueError):
        first[0, 0] = 1.0  # shared by the solves: read-only
    other = copy.copy(ev)  # another evaluation (a continuation step's equilibrium)
    other.zdot_z = ev.zdot_z.copy()
    other.zdot_z[0] = other.zdot_z[0] + np.diag(np.linspace(0.1, 0.2, other.zdot_z.shape[1]))
    again = continuation._StableRows(problem, other)
    assert again is not first
    assert np.array_equal(again, SplitBoundaryRows(other.zdot_z[0], "stable"))
    # back at the end equilibrium: its rows, kept with it (problem.end), not recomputed
    assert continuation._StableRows(problem, ev) is first
    assert problem.end.stable_rows[0] is ev and problem.end.stable_rows[1] is first


def test_node_rates_of_the_error_estimate_serve_the_result_of_the_same_iterate(solved):
    problem, sol = solved
    rd, grid, it = problem.rd, sol.grid, sol.it
    err = sol.errors
    assert err is not None and err.rates[0] is it
    fresh = (*_SampleRates(rd, it.nodes, grid.Yn, slice(None)),
             *_SampleRates(rd, it.left, grid.YL, slice(None)))
    N = grid.times.size
    for sl in (slice(None), slice(0, N)):
        got = mesh._NodeRates(rd, grid, it, sl, err)
        assert all(g is c for g, c in zip(got, err.rates[1:], strict=True))  # reused
        assert all(np.array_equal(g, f) for g, f in zip(got, fresh, strict=True))
    part = slice(1, N - 1)  # a returned window inside the grid: computed for it
    got = mesh._NodeRates(rd, grid, it, part, err)
    assert all(np.array_equal(g, f[:, part]) for g, f in zip(got, fresh, strict=True))
    other = copy.copy(it)  # another iterate: never the estimate's rates
    got = mesh._NodeRates(rd, grid, other, slice(None), err)
    assert not any(g is c for g, c in zip(got, err.rates[1:], strict=True))
    assert all(np.array_equal(g, f) for g, f in zip(got, fresh, strict=True))
    assert mesh._NodeRates(rd, grid, it, slice(None), None)[0] is not err.rates[1]


@pytest.mark.parametrize("tol", [1e-3, 1e-6])
def test_a_system_without_zero_dynamics_gets_an_error_controlled_grid(tol):
    """A double integrator with its position as output (relative degree 2 = n: no internal
    dynamics, d = 0): the inverse is u = y_d'' in closed form.  The grid is refined on the
    interpolation error of u_d and x_d alone (it used to fail on the empty spectrum), which the
    estimate predicts and the tolerance bounds."""
    plant = LinearSystem(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                         np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    ref = dsi.Cycloidal(0.0, 1.0, [0.0], [1.0])
    r = dsi.ComputeStableInverse(plant, ref, method="sweep", tolerance=tol)
    t = np.linspace(r.window[0], r.window[1], 4001)
    D = ref.Derivatives(t, 2)[:, 0]
    actual = np.abs(r.u_d.vector_values(t)[0] - D[2]).max() / np.abs(D[2]).max()
    mesh_info = r.info["mesh"]
    assert mesh_info["kind"] == "adaptive" and mesh_info["passes"] >= 1
    assert actual <= tol
    assert mesh_info["estimated_error"] == pytest.approx(actual, rel=0.2)
    assert np.abs(r.x_d.vector_values(t) - D[:2]).max() <= tol * np.abs(D[:2]).max()
