"""The collocated iterate (:mod:`drake_stableinv.inversion.collocation`) and what one call of the
nonlinear inverse evaluates: the left limits patched field by field on first use, the Newton
matrices made only when read, every iterate evaluated once (its nodes and midpoints), and the
quick test of the monitor (:mod:`drake_stableinv.inversion.newton`) that lets an iterate pass only
where the located checks find nothing.
"""

import numpy as np
import pytest

import drake_stableinv as dsi
from drake_stableinv.inversion import collocation, continuation, newton, sweep
from drake_stableinv.inversion.reference_dynamics import ReferenceEvaluation
from drake_stableinv.trajectories import Cycloidal, Quintic
from tests.systems import TwoMassParams, TwoMassPlant

MOVE = Cycloidal(0.0, 2.0, [0.0], [1.0])


@pytest.fixture(scope="module")
def solved():
    """``(rd, grid, z)``: the converged sweep iterate of the two-mass system, captured."""
    plant = TwoMassPlant(TwoMassParams(), True)
    seen = {}
    orig = newton._Newton

    def spy(method, rd, grid, z, **kw):
        out = orig(method, rd, grid, z, **kw)
        seen.update(rd=rd, grid=grid, z=out[0].z)
        return out

    continuation._Newton = spy
    try:
        dsi.ComputeStableInverse(plant, MOVE, method="sweep", time_step=4e-2, mesh="uniform")
    finally:
        continuation._Newton = orig
    return plant, seen["rd"], seen["grid"], seen["z"]


def _Same(a, b):
    return a is None and b is None or (
        a is not None and b is not None and a.shape == b.shape and np.array_equal(a, b))


def test_left_limits_are_the_patched_copy_of_the_nodes(solved):
    """Where the reference has breaks, ``it.left`` equals ``nodes.Replace(idx, left_only)``
    field by field, bit for bit, and its arrays are copies (the nodes stay as they were)."""
    _, rd, grid, z = solved
    # a segment boundary in the middle of the move (t = 0.5): its left limit, evaluated just
    # before it, differs from the right one
    ref = Quintic(0.0, 1.0, [0.0], [0.5])
    times = np.linspace(-2.0, 3.0, 51)
    g = collocation._GridOn(ref, times, [0, 25, 50], rd.max_order)
    assert g.left.tolist() == [25]
    zz = np.repeat(z[:, :1], times.size, axis=1)
    it = collocation._Evaluate(rd, g, zz, True)
    eager = it.nodes.Replace(g.left, it.left_only)
    for name in ReferenceEvaluation.__dataclass_fields__:
        assert _Same(getattr(it.left, name), getattr(eager, name)), name
    before = it.nodes.zdot.copy()
    it.left.zdot[:, :] = 0.0
    assert np.array_equal(it.nodes.zdot, before)
    with pytest.raises(AttributeError):
        it.left.no_such_field  # noqa: B018


def test_newton_matrices_are_made_on_first_use_and_equal_the_eager_ones(solved):
    _, rd, grid, z = solved
    it = collocation._Evaluate(rd, grid, z, True)
    assert it._grid is grid  # not made yet
    Dm, Dp = it.Dm, it.Dp
    assert it._grid is None and it.Dm is Dm
    ref = collocation._Iterate(it.z, it.nodes, it.left, it.left_only, it.mid, it.D)
    collocation._NewtonMatrices(ref, grid)
    assert np.array_equal(ref._Dm, Dm) and np.array_equal(ref._Dp, Dp)
    # the closed form of Dm at one interval: -I - h/6 (JR + 2 Jc + h/2 Jc JR)
    k = 3
    JR, JL, h = it.nodes.zdot_z[k], it.left.zdot_z[k + 1], grid.h[k]
    Jc = 0.5 * (JR + JL)
    expect = -np.eye(z.shape[0]) - h / 6.0 * (JR + 4.0 * Jc @ (0.5 * np.eye(z.shape[0])
                                                                + h / 8.0 * JR))
    np.testing.assert_allclose(Dm[k], expect, rtol=1e-12, atol=1e-12)
    assert collocation._Evaluate(rd, grid, z, False).Dm is None  # no Jacobians, no matrices


def test_a_uniform_call_evaluates_each_iterate_once_and_factorizes_every_matrix_it_builds(
        solved, monkeypatch):
    """Counted in one call of the sweep on a uniform grid: inside the Newton iterations, two
    evaluations of the reference dynamics per evaluated iterate (its nodes with the left limits,
    its midpoints) and one per refresh of the Jacobians, nothing else; and as many
    Newton-matrix builds as banded factorizations (the converged iterate's matrices, which
    nothing reads in a uniform call, are not built)."""
    plant, rd, _, _ = solved
    count = dict.fromkeys(("rd", "iterates", "refreshes", "matrices", "factorizations"), 0)
    inside = [False]

    def counting(module, name, key, only_inside=False):
        orig = getattr(module, name)

        def wrapped(*a, **k):
            if inside[0] or not only_inside:
                count[key] += 1
            return orig(*a, **k)
        monkeypatch.setattr(module, name, wrapped)

    counting(type(rd), "Evaluate", "rd", only_inside=True)
    counting(newton, "_Evaluate", "iterates")
    counting(newton, "_WithJacobians", "refreshes")
    counting(collocation, "_NewtonMatrices", "matrices")
    counting(sweep, "_SweepMatrix", "factorizations")
    orig_newton = continuation._Newton

    def newton_inside(*a, **k):
        inside[0] = True
        try:
            return orig_newton(*a, **k)
        finally:
            inside[0] = False
    monkeypatch.setattr(continuation, "_Newton", newton_inside)
    r = dsi.ComputeStableInverse(plant, MOVE, method="sweep", time_step=4e-2, mesh="uniform")
    assert r.iterations >= 2
    assert count["iterates"] >= 1 + r.iterations  # the guess and one trial per iteration
    assert count["rd"] == 2 * count["iterates"] + count["refreshes"], count
    assert count["matrices"] == count["factorizations"] >= r.iterations - 1, count


def _Evaluation(K, d, m, rng, jac=True):
    return ReferenceEvaluation(
        zdot=rng.standard_normal((d, K)), u=rng.standard_normal((m, K)),
        x=rng.standard_normal((d + 2, K)), sigma=1.0 + rng.random(K), det_sign=np.ones(K),
        zdot_z=rng.standard_normal((K, d, d)) if jac else None, consistency=np.zeros(K))


class _It:
    def __init__(self, nodes, mid):
        self.nodes, self.mid, self.left_only = nodes, mid, None


class _G:
    def __init__(self, K):
        self.times = np.arange(K, dtype=float)
        self.tc = self.times[:-1] + 0.5
        self.left = np.zeros(0, int)


@pytest.mark.parametrize("defect", [
    ("zdot", np.nan), ("zdot", np.inf), ("u", -np.inf), ("zdot_z", np.nan), ("sigma", 1e-9),
    ("sigma", np.nan), ("det_sign", -1.0), ("det_sign", np.nan), ("chart", 1e-12),
    ("chart", np.nan), (None, None)])
def test_the_monitors_quick_test_passes_an_iterate_only_where_the_located_checks_do(defect):
    """Every kind of bad point (non-finite values or Jacobians, a small or NaN decoupling
    ratio, a flipped determinant, a failed chart) at one point of the midpoints is found (Bad is
    True, with the located checks' own answer), a clean iterate passes, and the smallest ratio
    of :meth:`_Monitor.Decoupling` is ``min(sigma / sigma0)`` (bit for bit)."""
    rng = np.random.default_rng(4)
    K, d, m = 9, 4, 1
    nodes, mid = _Evaluation(K, d, m, rng), _Evaluation(K - 1, d, m, rng, jac=False)
    for ev in (nodes, mid):
        ev.chart = 0.5 + rng.random(ev.sigma.size)
    name, value = defect
    target = nodes if name == "zdot_z" else mid
    if name == "zdot_z":
        target.zdot_z[5, 1, 2] = value
    elif name in ("zdot", "u"):
        getattr(target, name)[0, 5] = value
    elif name is not None:
        getattr(target, name)[5] = value
    monitor = newton._Monitor(1.5, 1.0, 1e-6)
    it, grid = _It(nodes, mid), _G(K)
    located = (monitor.Finite(it, grid) is not None or monitor.Chart(it, grid) is not None)
    ratio = np.concatenate([nodes.sigma, mid.sigma]) / 1.5
    located = located or bool(np.any(~(ratio >= 1e-6))) or bool(
        np.any(np.concatenate([nodes.det_sign, mid.det_sign]) != 1.0))
    assert monitor.Bad(it, grid) == located == (name is not None)
    worst, smallest = monitor.Decoupling(it, grid)
    expect = np.inf  # the formula of the located check, in its order
    for ev in (nodes, mid):
        expect = min(expect, float(np.min(ev.sigma / 1.5)))
    assert smallest == expect
    if name in ("sigma", "det_sign"):
        assert worst is not None and worst[0] == grid.tc[5]
