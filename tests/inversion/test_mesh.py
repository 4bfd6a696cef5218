"""Error-controlled grids of the nonlinear inverses (drake_stableinv.inversion.mesh, adaptive):
the error estimate against the actual error (a uniform grid eight times finer than the finest
interval as the reference), the tolerance delivered, the samples following the accuracy and not
the window, the prediction of the samples other tolerances need, and the uniform path unchanged.
"""

import numpy as np
import pytest
from pydrake.systems.primitives import LinearSystem

import drake_stableinv as dsi
from drake_stableinv.chapters import ch5
from drake_stableinv.inversion import adaptive, mesh, nonlinear
from drake_stableinv.inversion.analysis import LinearizeAt, ReportFromLinearization, SelectPorts
from drake_stableinv.inversion.options import NonlinearOptions
from drake_stableinv.inversion.sweep import SplitBoundaryRows
from drake_stableinv.robots.flexible_joint import FlexibleJointPlant
from tests.inversion.nonlinear_systems import MASS_REF
from tests.systems import (
    LIGHTLY_DAMPED_REF,
    LightlyDampedZerosPlant,
    TwoMassParams,
    TwoMassPlant,
)


def RelativeError(result, reference, num=40001, window=None):
    """``max(|u_d - u_ref| / s_u, |x_d - x_ref| / s_x)`` on a uniform grid of the common part of
    ``window`` (default: ``result``'s) and ``result``'s window, ``s`` the excursions of the
    reference (as the tolerance is relative)."""
    lo, hi = result.window if window is None else window
    t = np.linspace(max(lo, result.window[0]), min(hi, result.window[1]), num)
    ua, ub = result.u_d.vector_values(t), reference.u_d.vector_values(t)
    xa, xb = result.x_d.vector_values(t), reference.x_d.vector_values(t)
    s_u = max(np.abs(ub - ub[:, :1]).max(), np.abs(ub - ub[:, -1:]).max())
    s_x = max(np.abs(xb - xb[:, :1]).max(), np.abs(xb - xb[:, -1:]).max())
    return max(np.abs(ua - ub).max() / s_u, np.abs(xa - xb).max() / s_x)


def Fine(plant, ref, result, tol, **kw):
    """The inverse on a uniform grid 8 times finer than ``result``'s finest interval, collocated
    tails, on ``result``'s window."""
    return dsi.ComputeStableInverse(plant, ref, method="sweep", tolerance=tol,
                                    time_step=result.info["mesh"]["min_step"] / 8,
                                    tails="collocated", window=result.window, **kw)


@pytest.fixture(scope="module")
def two_mass():
    plant = TwoMassPlant(TwoMassParams(), True)
    out = {tol: dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", tolerance=tol)
           for tol in (1e-4, 1e-6, 1e-8)}
    return plant, out


def test_accuracy_follows_the_tolerance(two_mass):
    plant, results = two_mass
    for tol, r in results.items():
        m = r.info["mesh"]
        assert m["kind"] == "adaptive" and r.info["tails"]["kind"] == "exact"
        err = RelativeError(r, Fine(plant, MASS_REF, r, tol))
        # the estimate is the error (within 30 %; a factor 2 on the coarse grid of 1e-4, before
        # the asymptotic regime), and the error is the tolerance asked for
        band = 2.0 if tol >= 1e-4 else 1.3
        assert err / band < m["estimated_error"] < band * err
        assert err < (1.3 if tol >= 1e-4 else 1.0) * tol
    n = {tol: r.info["mesh"]["nodes"] for tol, r in results.items()}
    # a fourth-order method: ~100^(1/4) = 3.2 times the nodes per two decades
    assert 2.0 < n[1e-6] / n[1e-4] < 5.0 and 2.0 < n[1e-8] / n[1e-6] < 5.0


def test_predicted_samples_of_other_tolerances(two_mass):
    _, results = two_mass
    table = {row["tolerance"]: row for row in results[1e-8].info["tolerance_table"]}
    assert sorted(table) == [1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3]
    for tol in (1e-4, 1e-6):
        actual = results[tol].info["mesh"]["nodes"]
        assert 0.7 * actual < table[tol]["samples"] < 1.5 * actual
        np.testing.assert_allclose(table[tol]["window"], results[tol].window, rtol=0, atol=1e-9)
    counts = [table[tol]["samples"] for tol in sorted(table, reverse=True)]
    assert all(a < b for a, b in zip(counts[:-1], counts[1:], strict=True))
    metrics = results[1e-8].Metrics()
    assert metrics.num_samples == results[1e-8].times.size
    assert metrics.tolerance_table == results[1e-8].info["tolerance_table"]


def test_samples_follow_the_accuracy_not_the_window():
    """Zeros -0.05 +- 2j: a post-actuation of 276 s at 1e-6.  With the tails collocated, the
    error-controlled grid follows the decaying oscillation (against the exact linear inverse, an
    independent algorithm); the uniform default step samples the whole window."""
    plant = LinearSystem(*LightlyDampedZerosPlant(), np.zeros((1, 1)))
    ref = LIGHTLY_DAMPED_REF
    r = dsi.ComputeStableInverse(plant, ref, method="sweep", tolerance=1e-6, tails="collocated")
    uniform = dsi.ComputeStableInverse(plant, ref, method="sweep", tolerance=1e-6,
                                       mesh="uniform", tails="collocated")
    exact = dsi.ComputeStableInverse(plant, ref, method="linear", tolerance=1e-6, time_step=1e-2)
    assert r.window[1] - r.window[0] > 250.0
    assert r.info["mesh"]["nodes"] < 0.25 * uniform.times.size
    assert RelativeError(r, exact, window=exact.window) < 1e-6
    assert uniform.info["mesh"] == {"kind": "uniform", "time_step": uniform.info["time_step"],
                                    "passes": 0, "nodes": uniform.times.size}
    # closed-form tails: only the move is collocated
    tails = dsi.ComputeStableInverse(plant, ref, method="sweep", tolerance=1e-6)
    assert tails.info["collocated_window"] == (ref.t0, ref.tf)
    assert tails.info["mesh"]["nodes"] < 0.02 * uniform.times.size
    assert RelativeError(tails, exact, window=exact.window) < 1e-6


def test_global_error_estimate_is_the_actual_error_of_the_nodes():
    """The defect-correction estimate (truncation errors of the quarter-point residuals,
    propagated by one banded solve) against the difference to a solution 4 times finer, on the
    flexible joint's uniform default grid: within 5 % at every node."""
    plant = FlexibleJointPlant()
    ref = ch5.ThesisReference()
    context = ch5.MakeStartContext(plant, 0.0)
    u_port, y_port = SelectPorts(plant, None, "y")
    report = ReportFromLinearization(LinearizeAt(plant, context, u_port, y_port))
    opts = NonlinearOptions.FromKeywords("sweep", tolerance=1e-8, window=None, time_step=None,
                                         mesh="uniform", tails="collocated")
    problem = nonlinear._Setup(plant, ref, report, u_port, y_port, context, opts)
    (t_a, t_b), _ = nonlinear._ReturnedWindow(problem)
    sol = adaptive._SolveOn(problem, (t_a, t_b), (t_a, t_b))
    C_u = SplitBoundaryRows(problem.end.ev.zdot_z[0], "stable")
    scales = adaptive._ScalesOf(problem, sol)
    err = mesh._Errors(problem.rd, ref, sol.grid, sol.it, (problem.C_s, C_u), scales, 1e-8)
    h = sol.mesh["time_step"]
    fine = dsi.ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                    time_step=h / 4, window=(t_a, t_b))
    _, s_u, s_x = scales
    u = sol.it.nodes.u.copy()
    u[:, -1] = sol.it.left.u[:, -1]
    t = sol.grid.times
    actual = max(np.abs(sol.it.nodes.x - fine.x_d.vector_values(t)).max() / s_x,
                 np.abs(u - fine.u_d.vector_values(t)).max() / s_u)
    assert err.nodes == pytest.approx(actual, rel=0.05)
    assert 1e-8 < actual < 1e-6  # the uniform default grid: about 2e-7 here


def test_remesh_keeps_the_breaks_and_only_refines_above_the_tolerance(two_mass):
    _, results = two_mass
    r = results[1e-8]
    for b in (MASS_REF.t0, MASS_REF.tf):
        assert np.min(np.abs(r.times - b)) == 0.0  # the breaks are nodes, exactly
    assert r.info["mesh"]["estimated_error"] <= 1e-8
    h = np.diff(r.times)
    assert np.all(h > 0) and np.isclose(r.times[0], r.window[0]) and r.times[-1] == r.window[1]
