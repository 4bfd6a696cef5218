"""The closed-form tails and the tolerance table of the default nonlinear call computed without
repetition (drake_stableinv.inversion.tails, tradeoff, assembly._JoinTails): the table that
continues the solve's junction profile against the table profiled afresh, the tails' dynamics
check through the compiled model against the Drake system sample by sample, the pieces against
the fourth-derivative envelope, and the blocked complex products against one product."""

import numpy as np
import pytest

import drake_stableinv as dsi
from benchmarks.cart_pole import MakeCartPole
from drake_stableinv.chapters import ch5
from drake_stableinv.inversion import adaptive, assembly, nonlinear, tails, tradeoff
from drake_stableinv.inversion.evaluation import DrakeEvaluator
from drake_stableinv.inversion.windows import TOLERANCES, _DefaultWindow
from drake_stableinv.robots.flexible_joint import FlexibleJointPlant
from drake_stableinv.trajectories import Cycloidal


def _Spy(monkeypatch, module, name, seen):
    """Record the arguments of ``module.name`` (by name in ``seen``) and call it."""
    orig = getattr(module, name)

    def spy(*args, **kwargs):
        seen.setdefault(name, []).append(args)
        return orig(*args, **kwargs)

    monkeypatch.setattr(module, name, spy)


def _SameRows(a, b):
    """Tolerance tables equal: the same samples, the windows to rounding."""
    assert [r["tolerance"] for r in a] == [r["tolerance"] for r in b]
    assert [r["samples"] for r in a] == [r["samples"] for r in b]
    for key in ("window", "collocated_window"):
        np.testing.assert_allclose([r[key] for r in a], [r[key] for r in b], rtol=1e-14, atol=0)


def _DefaultCall(monkeypatch, plant, ref, context, **kw):
    """The default call, with the arguments of its table and its tails' join."""
    seen = {}
    _Spy(monkeypatch, nonlinear, "_ToleranceTable", seen)
    _Spy(monkeypatch, assembly, "_JoinTails", seen)
    result = dsi.ComputeStableInverse(plant, ref, context=context, output_port_index="y", **kw)
    return result, seen


@pytest.fixture(scope="module")
def flexible_joint():
    plant = FlexibleJointPlant()
    ref = ch5.ThesisReference()
    return plant, ref, ch5.MakeStartContext(plant, 0.0)


@pytest.mark.parametrize("tol", [1e-2, 1e-3, 1e-6])
def test_table_continuing_the_solve_profile_equals_the_fresh_table(monkeypatch, flexible_joint,
                                                                   tol):
    """With the window of the smallest tolerance given (as benchmarks/run.py calls it) the
    solve's junction criterion profiles the closed form as far as the table does; the table
    continues those offsets over the collocated nodes.  Against the table of fresh closed forms
    of the same solution (profiled, evaluated and integrated again on the merged grid): the same
    rows, the criterion the same to rounding."""
    plant, ref, context = flexible_joint
    probe = dsi.ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                     method="auto", mesh="uniform")
    window = tuple(float(t) for t in probe.window)
    result, seen = _DefaultCall(monkeypatch, plant, ref, context, tolerance=tol, window=window)
    problem, sol, kept = seen["_ToleranceTable"][0]
    # the table profiles from the junctions to the window of the smallest tolerance, the given
    # one: the final tails keep only the solve's profile, after a lengthening too
    assert [len(vars(t)["_profiles"]) for t in kept] == [1, 1]
    if tol == 1e-6:
        assert len(sol.mesh["collocated_spans"]) > 1  # lengthened
    fresh = adaptive._Tails(problem, sol)
    assert not any("_profiles" in vars(t) for t in fresh)
    _SameRows(tradeoff._ToleranceTable(problem, sol, fresh), result.info["tolerance_table"])
    # the profiles themselves: continued from the solve's, and evaluated afresh
    scales = adaptive._ScalesOf(problem, sol)
    continued = 0
    for side, k in (("pre", 0), ("post", 1)):
        inside = tradeoff._Inside(problem, sol, kept[k], side)
        t_a, c_a = tradeoff._JunctionProfile(side, kept[k], problem, scales, inside)
        t_b, c_b = tradeoff._JunctionProfile(side, fresh[k], problem, scales, inside)
        np.testing.assert_allclose(t_a, t_b, rtol=0, atol=1e-12)
        big = c_b > 1e-12 * c_b.max()
        np.testing.assert_allclose(c_a[big], c_b[big], rtol=1e-8)
        continued += any("q" in prof for _, prof in vars(kept[k]).get("_profiles", []))
    assert continued == 2  # both sides continued the solve's profile


def test_table_without_a_window_is_profiled_as_before(monkeypatch, flexible_joint):
    """The default window of a loose tolerance is shorter than the table's: the table profiles
    its own closed form (the rows as of fresh tails)."""
    plant, ref, context = flexible_joint
    result, seen = _DefaultCall(monkeypatch, plant, ref, context, tolerance=1e-2)
    problem, sol, _ = seen["_ToleranceTable"][0]
    assert result.window[0] > _DefaultWindow(ref, problem.start.lam_u, problem.end.mu_s,
                                             min(TOLERANCES))[0]
    _SameRows(tradeoff._ToleranceTable(problem, sol, adaptive._Tails(problem, sol)),
              result.info["tolerance_table"])


def _TailSamples(seen):
    """``(rd, system, context, u_port, y_port, [(x, u, xdot) of each tail])`` of a join."""
    system, context, u_port, y_port, problem, sol, (pre, post), window = \
        seen["_JoinTails"][0][:8]
    _, s_u, s_x = adaptive._TailScales(problem, sol)
    tol = problem.options.tolerance
    samples = []
    for tail, end in ((pre, window[0]), (post, window[1])):
        pieces = tails._TailPieces(tail, end, s_x, s_u, tol)
        if pieces is not None:
            samples.append(pieces[4:7])
    return problem.rd, system, context, u_port, y_port, samples


def test_tail_check_through_the_model_agrees_with_the_drake_system(monkeypatch,
                                                                    flexible_joint):
    """The tails' xdot batched through the compiled model of the reference dynamics (the
    flexible joint's M, c; Drake's cart-pole SDF through its mechanical view) against the Drake
    system's CalcTimeDerivatives one sample at a time, at every tail sample; the residual
    recorded in info is that of the closed form against them."""
    plant, ref, context = flexible_joint
    cart = MakeCartPole()
    cases = [(plant, ref, context, {}),
             (plant, ref, context, {"reference_dynamics": "system"}),
             (cart[0], Cycloidal(0.0, 2.0, [0.0], [0.5]), cart[2], {})]
    for system, reference, ctx, kw in cases:
        monkeypatch.undo()
        result, seen = _DefaultCall(monkeypatch, system, reference, ctx, tolerance=1e-3, **kw)
        rd, system, ctx, u_port, y_port, samples = _TailSamples(seen)
        assert rd.fast_path != "none"
        checker = DrakeEvaluator(system, ctx, u_port, y_port)
        assert not checker.has_batch  # else the batch hook is used, as before
        worst = 0.0
        for x, u, xdot in samples:
            model = tails._ModelDerivatives(rd, x, u)
            drake = checker.PerSampleDerivatives(x, u)
            scale = np.abs(drake).max()
            np.testing.assert_allclose(model, drake, rtol=0, atol=1e-12 * scale)
            worst = max(worst, float(np.abs(drake - xdot).max()))
        xdot_scale = seen["_JoinTails"][0][10]
        assert result.info["tails"]["residual"] == pytest.approx(worst / xdot_scale, rel=1e-6)


def test_model_derivatives_need_a_fast_path(flexible_joint):
    """Without a fast path (per-sample evaluation) the check goes through the system."""
    plant, ref, context = flexible_joint
    result = dsi.ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                      tolerance=1e-3, fast_path="none")
    assert result.info["fast_path"] == "none" and result.info["tails"]["residual"] < 1e-3

    class Other:
        fast_path = "symbolic"

    assert tails._ModelDerivatives(Other(), np.zeros((4, 2)), np.zeros((1, 2))) is None


def test_pieces_follow_the_fourth_derivative_envelope(monkeypatch, flexible_joint):
    """The piece lengths of the tails: ``H^4 / 384 B(s) = 0.1 tol`` with ``B`` the fourth-order
    envelope of x and u (:meth:`_Tail.Envelope`, mode by mode) at the piece's end nearer the
    junction; the last piece shorter."""
    plant, ref, context = flexible_joint
    _, seen = _DefaultCall(monkeypatch, plant, ref, context, tolerance=1e-3)
    _, _, _, _, problem, sol, pair, window = seen["_JoinTails"][0][:8]
    _, s_u, s_x = adaptive._TailScales(problem, sol)
    for tail, end in zip(pair, window, strict=True):
        length = abs(end - tail.t_join)
        s = tails._PieceLengths(tail, length, s_x, s_u, 1e-3)
        assert s[0] == 0.0 and s[-1] == length and np.all(np.diff(s) > 0)
        B = np.maximum(tails._RowMax(tail.Envelope(s[:-1], tail.Xz, 4), s_x),
                       tails._RowMax(tail.Envelope(s[:-1], tail.Uz, 4), s_u))
        err = np.diff(s) ** 4 / 384.0 * B
        target = tails._PIECE_MARGIN * 1e-3
        np.testing.assert_allclose(err[:-1], target, rtol=1e-9)
        assert err[-1] <= target * (1 + 1e-9)


def test_blocked_complex_products_equal_one_product():
    rng = np.random.default_rng(7)
    for a, b, K in ((8, 8, 5000), (8, 4, 2529), (3, 2, 7), (10, 8, 1)):
        A = rng.normal(size=(a, b)) + 1j * rng.normal(size=(a, b))
        B = rng.normal(size=(b, K)) + 1j * rng.normal(size=(b, K))
        ref = np.einsum("ij,jk->ik", A, B)
        np.testing.assert_allclose(tails._Product(A, B), ref, rtol=0,
                                   atol=1e-14 * np.abs(ref).max())
        R = rng.normal(size=(b, K))
        np.testing.assert_allclose(tails._Product(A, R), np.einsum("ij,jk->ik", A, R), rtol=0,
                                   atol=1e-14 * np.abs(ref).max())
        np.testing.assert_allclose(tails._Product(A.real, R), np.einsum("ij,jk->ik", A.real, R),
                                   rtol=0, atol=1e-14 * np.abs(ref).max())
