"""Reuse across calls (``inversion/_reuse.py``, issue 17): a repeated inverse is the same as a
fresh one, and a changed state, input, parameter or reference end is never served a stale
value.  The reference each time is an inverse computed on a fresh plant object (which shares
nothing with the cached one)."""

import functools
import gc
import weakref

import numpy as np
import pytest
from pydrake.examples import PendulumPlant
from pydrake.geometry import Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
from pydrake.systems.framework import DiagramBuilder

import drake_stableinv as dsi
from drake_stableinv.inversion import _reuse
from drake_stableinv.trajectories import Cycloidal
from tests.systems import TwoMassParams, TwoMassPlant

P = TwoMassParams()


def _Context(plant, a):
    """The chain at rest with both masses at ``a`` (spring 1 balanced by ``u = k1 a``)."""
    ctx = plant.CreateDefaultContext()
    ctx.SetContinuousState([a, a, 0.0, 0.0])
    plant.get_input_port(0).FixValue(ctx, [P.k1 * a])
    return ctx


def _Inverse(plant, a, dy, **kw):
    y0 = a * (1.0 - P.c)
    return dsi.ComputeStableInverse(plant, Cycloidal(0.0, 1.5, [y0], [y0 + dy]),
                                    context=_Context(plant, a), output_port_index="y",
                                    time_step=1e-2, **kw)


def _Same(r, s):
    assert r.iterations == s.iterations
    np.testing.assert_array_equal(r.times, s.times)
    np.testing.assert_array_equal(r.u_samples, s.u_samples)
    np.testing.assert_array_equal(r.x_samples, s.x_samples)


def test_a_repeated_inverse_is_the_fresh_one_and_changes_are_seen():
    plant = TwoMassPlant(P, True)
    first = _Inverse(plant, 0.0, 0.3)
    assert len(_reuse._StoreOf(plant)) >= 2  # the linearization and the set-up kept
    _Same(_Inverse(plant, 0.0, 0.3), first)
    _Same(first, _Inverse(TwoMassPlant(P, True), 0.0, 0.3))
    # another end of the move: another end equilibrium, as a fresh plant computes it
    other = _Inverse(plant, 0.0, 0.2)
    _Same(other, _Inverse(TwoMassPlant(P, True), 0.0, 0.2))
    assert not np.allclose(other.info["end_equilibrium"]["x"], first.info["end_equilibrium"]["x"])
    # another start (state and input of the context): another linearization and start
    moved = _Inverse(plant, 0.1, 0.3)
    _Same(moved, _Inverse(TwoMassPlant(P, True), 0.1, 0.3))
    assert moved.info["start_equilibrium"]["x"] == pytest.approx([0.1, 0.1, 0.0, 0.0])
    # a caller editing a result in place does not change what the next call gets
    first.zero_dynamics.linearization.A[:] = np.nan
    first.zero_dynamics.eigenvalues[:] = 0.0
    _Same(_Inverse(plant, 0.0, 0.3), first)
    # the other method reuses the same set-up and still gives its own result
    _Same(_Inverse(plant, 0.0, 0.3, method="min_energy"),
          _Inverse(TwoMassPlant(P, True), 0.0, 0.3, method="min_energy"))


def test_fingerprint_sees_parameters_state_time_and_inputs():
    plant = PendulumPlant()
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, [0.0])
    base = _reuse._Fingerprint(plant, ctx)
    assert base == _reuse._Fingerprint(plant, ctx.Clone())
    changes = []
    for edit in (lambda c: plant.get_mutable_parameters(c).set_mass(2.0),
                 lambda c: c.SetContinuousState([0.1, 0.0]),
                 lambda c: c.SetTime(1.0),
                 lambda c: plant.get_input_port(0).FixValue(c, [0.5])):
        c = ctx.Clone()
        edit(c)
        changes.append(_reuse._Fingerprint(plant, c))
    assert all(f is not None and f != base for f in changes)
    assert len(set(changes)) == len(changes)
    # a parameter change makes _Reused build again (it is not served the old value)
    calls = []
    c = ctx.Clone()
    for _ in range(2):
        _reuse._Reused(plant, c, ("test",), lambda: calls.append(1) or len(calls))
    plant.get_mutable_parameters(c).set_mass(3.0)
    assert _reuse._Reused(plant, c, ("test",), lambda: calls.append(1) or len(calls)) == 2
    assert len(calls) == 2


def test_nothing_is_reused_without_a_comparable_context():
    """No context (the default one), or one with an opaque abstract parameter that is read (the
    geometry state of a SceneGraph whose plant has collision geometry): always built afresh.
    (An unconstrained MultibodyPlant's context is comparable, and so is a SceneGraph nothing
    reads: tests/inversion/test_reuse_multibody.py.)"""
    builder = DiagramBuilder()
    mbp, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
    mbp.RegisterCollisionGeometry(mbp.world_body(), RigidTransform(), Sphere(1.0), "ground",
                                  CoulombFriction(0.5, 0.5))
    mbp.Finalize()
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    assert ctx.num_abstract_parameters() > 0 and _reuse._Fingerprint(diagram, ctx) is None
    assert _reuse._Fingerprint(mbp, None) is None
    calls = []
    for _ in range(3):
        _reuse._Reused(diagram, ctx, ("test",), lambda: calls.append(1))
    assert len(calls) == 3 and _reuse._StoreOf(diagram) is None


def test_a_context_of_another_system_has_no_fingerprint():
    """(The inverse then names the mistake itself, tests/test_limits.py.)"""
    plant = PendulumPlant()
    assert _reuse._Fingerprint(plant, PendulumPlant().CreateDefaultContext()) is None


def test_failures_are_not_kept():
    plant = PendulumPlant()
    ctx = plant.CreateDefaultContext()

    def fail():
        raise ValueError("no")

    for _ in range(2):
        with pytest.raises(ValueError, match="no"):
            _reuse._Reused(plant, ctx, ("failing",), fail)
    assert ("failing",) not in {k[1] for k in _reuse._StoreOf(plant) or {}}


def test_the_values_go_with_the_system():
    """A kept value that refers back to its system (as a reference dynamics does) does not keep
    the system alive (a weak-keyed table would)."""
    plant = PendulumPlant()
    ctx = plant.CreateDefaultContext()
    _reuse._Reused(plant, ctx, ("self",), functools.partial(list, [plant]), immutable=True)
    assert _reuse._StoreOf(plant)
    gone = weakref.ref(plant)
    del plant, ctx
    gc.collect()
    assert gone() is None


def test_the_kept_set_up_is_shared_read_only():
    """The set-up (start and end equilibria, boundary rows) is handed out shared, not copied: its
    arrays are read-only, so an edit in place raises instead of changing the next call."""
    plant = TwoMassPlant(P, True)
    first = _Inverse(plant, 0.0, 0.3)
    setups = [v for k, v in _reuse._StoreOf(plant).items() if k[1][0] == "setup"]
    assert len(setups) == 1
    _, start, _, C_s, end = setups[0]
    for arr in (start.z, end.z, C_s, start.ev.zdot, end.ev.u):
        assert isinstance(arr, np.ndarray) and not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr[...] = 0.0
    _Same(_Inverse(plant, 0.0, 0.3), first)
    _Same(first, _Inverse(TwoMassPlant(P, True), 0.0, 0.3))


def test_one_fingerprint_per_call_and_the_checks_share_one_evaluator(monkeypatch):
    """Inside a call the context's values are read once (every reuse of the call sees the same
    fingerprint), a new call reads them again (a context changed between calls is seen: the
    end of the move differs, and so does the inverse); the result's checks through the system
    evaluate with one evaluator kept per system and context values, and a call with it gives
    the same inverse and verification as a fresh plant."""
    from drake_stableinv.inversion.evaluation import DrakeEvaluator

    plant = TwoMassPlant(P, True)
    _Inverse(plant, 0.0, 0.3)
    reads = []
    values = _reuse._Values
    monkeypatch.setattr(_reuse, "_Values", lambda s, c: reads.append(id(c)) or values(s, c))
    shared = [v for v in _reuse._StoreOf(plant).values() if isinstance(v, DrakeEvaluator)]
    assert len(shared) == 1
    again = _Inverse(plant, 0.0, 0.3)
    assert len(reads) == 1
    fresh = _Inverse(TwoMassPlant(P, True), 0.0, 0.3)
    assert len(reads) == 2
    _Same(again, fresh)
    va, vf = dict(again.info["verification"]), dict(fresh.info["verification"])
    va.pop("runtime_s"), vf.pop("runtime_s")
    assert va == vf and again.info["output_residual"] == fresh.info["output_residual"]
    assert [v for v in _reuse._StoreOf(plant).values() if isinstance(v, DrakeEvaluator)] == shared
    moved = _Inverse(plant, 0.1, 0.3)
    assert len(reads) == 3
    _Same(moved, _Inverse(TwoMassPlant(P, True), 0.1, 0.3))
    assert len([v for v in _reuse._StoreOf(plant).values() if isinstance(v, DrakeEvaluator)]) == 2
    assert _reuse._CALL.get() is None  # the scope ends with the call


def test_the_end_equilibriums_boundary_rows_go_with_it(monkeypatch):
    """The rows (A.9) of the end equilibrium are computed once for the calls that share it (the
    same context and ends of the move): a second call computes no stable split and gives the
    fresh plant's inverse; another end of the move is another equilibrium with its own rows
    (those of its own zero dynamics, not the kept ones), and a copy of the equilibrium with
    another evaluation is not served the rows of the first."""
    import copy

    from drake_stableinv.inversion import continuation
    from drake_stableinv.inversion.sweep import SplitBoundaryRows

    splits = []
    split = continuation.SplitBoundaryRows
    monkeypatch.setattr(continuation, "SplitBoundaryRows",
                        lambda A, side: splits.append(side) or split(A, side))
    plant = TwoMassPlant(P, True)
    first = _Inverse(plant, 0.0, 0.3)
    assert splits.count("stable") == 1
    again = _Inverse(plant, 0.0, 0.3)
    assert splits.count("stable") == 1  # kept with the shared end equilibrium
    _Same(again, first)
    _Same(again, _Inverse(TwoMassPlant(P, True), 0.0, 0.3))
    assert splits.count("stable") == 2  # the fresh plant computes its own
    other = _Inverse(plant, 0.0, 0.2)
    assert splits.count("stable") == 3
    _Same(other, _Inverse(TwoMassPlant(P, True), 0.0, 0.2))
    ends = {k[1][-1]: v[4] for k, v in _reuse._StoreOf(plant).items() if k[1][0] == "setup"}
    assert len(ends) == 2
    for end in ends.values():
        ev, C_u = end.stable_rows
        assert ev is end.ev and not C_u.flags.writeable
        assert np.array_equal(C_u, SplitBoundaryRows(end.ev.zdot_z[0], "stable"))
    a, b = ends.values()
    assert not np.array_equal(a.stable_rows[1], b.stable_rows[1])
    # a copy of the equilibrium with another evaluation: its own rows
    problem = continuation._Problem(*([None] * 9), copy.copy(a), "test")
    problem.end.ev = copy.copy(b.ev)
    C_u = continuation._StableRows(problem, problem.end.ev)
    assert C_u is not a.stable_rows[1]
    assert np.array_equal(C_u, b.stable_rows[1])


def test_the_copy_handed_out_is_deepcopys():
    """A reused value not marked immutable is handed out as ``_reuse._Copy`` makes it: the same
    copy as ``copy.deepcopy`` (values, dtypes, memory order, writeable arrays, an object reached
    twice copied once, cycles through lists), sharing no mutable object with the kept value, and
    classes with copy hooks of their own (or slots, or object arrays) left to deepcopy; the
    linearization of a call is such a copy (editing it does not reach the kept one)."""
    import copy
    import dataclasses

    @dataclasses.dataclass
    class Plain:
        a: np.ndarray
        b: object = None

    @dataclasses.dataclass(frozen=True)
    class Frozen:
        a: np.ndarray

    @dataclasses.dataclass(slots=True)
    class Slotted:
        a: np.ndarray

    class Hooked(Plain):
        def __deepcopy__(self, memo):
            return "hooked"

    shared = np.asfortranarray(np.arange(12.0).reshape(3, 4))
    ring = [1.0]
    ring.append((ring, shared))
    value = (Plain(shared, [shared, Frozen(shared[::2])]), Plain(np.array([1 + 2j]), ring),
             Slotted(np.ones(2)), Hooked(np.zeros(1)), np.array([None, 1.0], dtype=object),
             {"k": shared}, (1, "a", None, 2.5))
    read_only = np.ones(3)
    read_only.flags.writeable = False
    value = (*value, read_only)
    mine, theirs = _reuse._Copy(value, {}), copy.deepcopy(value)

    def flat(v, seen):  # every object reached, in order, with the ids of repeats
        if id(v) in seen:
            return [("again", seen[id(v)])]
        seen[id(v)] = len(seen)
        if isinstance(v, np.ndarray):
            return [(type(v), v.dtype, v.shape, v.strides, v.flags.writeable, v.tolist())]
        if isinstance(v, (list, tuple)):
            return [type(v)] + sum((flat(x, seen) for x in v), [])
        if isinstance(v, dict):
            return [dict] + sum((flat(x, seen) for x in v.values()), [])
        if dataclasses.is_dataclass(v):
            return [type(v)] + sum((flat(getattr(v, f.name), seen) for f in
                                    dataclasses.fields(v)), [])
        return [v]

    assert flat(mine, {}) == flat(theirs, {})
    assert mine[3] == "hooked" and mine[-2] is value[-2]  # a hook is deepcopy's; atoms shared
    assert mine[0].a is mine[0].b[0] is mine[5]["k"] and mine[0].a is not shared
    assert mine[1].b[1][0] is mine[1].b  # the cycle through the list
    originals = {id(v) for v in (shared, ring, value[0], value[1], value[2], value[4])}
    assert not originals & {id(mine[0].a), id(mine[1].b), id(mine[0]), id(mine[1]), id(mine[2]),
                            id(mine[4])}
    # the call's linearization and report: a copy of the kept one, the same structure
    plant = TwoMassPlant(P, True)
    first = _Inverse(plant, 0.0, 0.3)
    kept = [v for k, v in _reuse._StoreOf(plant).items() if k[1][0] == "linearization"][0]
    report = first.zero_dynamics
    assert report is not kept[1] and report.linearization is not kept[0]
    assert flat(report, {}) == flat(copy.deepcopy(kept[1]), {})
    assert report.normal_form.Xi is not kept[1].normal_form.Xi
