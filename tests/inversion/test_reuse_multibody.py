"""Reuse across calls for MultibodyPlant contexts (``inversion/_reuse.py``, issue 17): Drake's
cart-pole SDF and acrobot URDF, whose contexts hold abstract parameters (the joint locks and two
opaque constraint maps).  A repeated inverse equals the fresh one bit for bit, and a changed mass,
joint lock, fixed input, state or constraint status is never served a stale value: every
reference is the inverse of a fresh diagram (which shares nothing with the cached one) with the
same edit."""

import numpy as np
import pytest
from pydrake.geometry import ProximityProperties, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

import drake_stableinv as dsi
from drake_stableinv.exceptions import NotHyperbolicError
from drake_stableinv.inversion import _reuse
from drake_stableinv.multibody import AddMultibodyOutput, MultibodyStartContext
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.multibody_systems import ACROBOT_URL, CART_POLE_URL, LoadPlant, Problem

CART_REF = Cycloidal(0.0, 2.0, [0.0], [0.5])
KW = dict(output_port_index="y", time_step=2e-2, window=(-4.5, 6.5))


def _CartPole():
    return Problem(lambda: LoadPlant(CART_POLE_URL), ["CartSlider"], {"PolePin": np.pi})


def _Inverse(diagram, context, ref=CART_REF, **kw):
    return dsi.ComputeStableInverse(diagram, ref, context=context, **{**KW, **kw})


def _Same(r, s):
    assert r.iterations == s.iterations
    np.testing.assert_array_equal(r.times, s.times)
    np.testing.assert_array_equal(r.u_samples, s.u_samples)
    np.testing.assert_array_equal(r.x_samples, s.x_samples)
    np.testing.assert_array_equal(r.zero_dynamics.eigenvalues, s.zero_dynamics.eigenvalues)
    assert r.info["start_equilibrium"] == s.info["start_equilibrium"]
    assert r.info["end_equilibrium"] == s.info["end_equilibrium"]


def _Edited(make, edit):
    """A fresh ``(diagram, plant, context)`` with ``edit(diagram, plant, context)`` applied."""
    diagram, plant, context = make()
    edit(diagram, plant, context)
    return diagram, context


def _Mass(mass):
    def edit(diagram, plant, context):
        plant.GetBodyByName("Pole").SetMass(plant.GetMyMutableContextFromRoot(context), mass)
    return edit


def test_a_multibody_context_is_fingerprinted_and_sees_every_edit():
    diagram, plant, ctx = _CartPole()
    base = _reuse._Fingerprint(diagram, ctx)
    assert base is not None and ctx.num_abstract_parameters() == 5
    assert base == _reuse._Fingerprint(diagram, ctx.Clone())

    def lock(d, p, c):
        p.GetJointByName("PolePin").Lock(p.GetMyMutableContextFromRoot(c))

    def force(d, p, c):  # fixed on the plant's own context, not exported by the Diagram
        p.get_applied_generalized_force_input_port().FixValue(
            p.GetMyMutableContextFromRoot(c), [0.1, 0.0])

    edits = [_Mass(0.2), lock, force,
             lambda d, p, c: d.get_input_port(0).FixValue(c, [0.3]),
             lambda d, p, c: c.SetContinuousState([0.1, np.pi, 0.0, 0.0]),
             lambda d, p, c: c.SetTime(1.0)]
    prints = []
    for edit in edits:
        c = ctx.Clone()
        edit(diagram, plant, c)
        prints.append(_reuse._Fingerprint(diagram, c))
    assert all(f is not None and f != base for f in prints)
    assert len(set(prints)) == len(prints)
    # a lock undone is the start again (the lock is a value, not an identity)
    c = ctx.Clone()
    joint = plant.GetJointByName("PolePin")
    joint.Lock(plant.GetMyMutableContextFromRoot(c))
    joint.Unlock(plant.GetMyMutableContextFromRoot(c))
    assert _reuse._Fingerprint(diagram, c) == base


@pytest.mark.parametrize("kind", ["distance", "coupler"])
def test_a_plant_with_a_constraint_has_no_fingerprint(kind):
    """Its constraint maps can change in the context (``SetConstraintActiveStatus``) and cannot
    be read from Python: nothing is reused; each call fails as on a fresh plant (Drake: a
    continuous plant does not support constraints), before and after a status change."""

    def load():
        plant = MultibodyPlant(0.0)
        Parser(plant).AddModelsFromUrl(CART_POLE_URL)
        if kind == "distance":
            plant.AddDistanceConstraint(plant.GetBodyByName("Cart"), [0, 0, 0],
                                        plant.GetBodyByName("Pole"), [0, 0, 0], 0.5)
        else:
            plant.AddCouplerConstraint(plant.GetJointByName("CartSlider"),
                                       plant.GetJointByName("PolePin"), 0.0, np.pi)
        plant.Finalize()
        return plant

    def make():
        return Problem(load, ["CartSlider"], {"PolePin": np.pi})

    diagram, plant, ctx = make()
    assert plant.num_constraints() == 1 and _reuse._Fingerprint(diagram, ctx) is None
    fresh_diagram, _, fresh_ctx = make()
    with pytest.raises(ValueError) as fresh:
        _Inverse(fresh_diagram, fresh_ctx)
    assert "does not support constraints" in str(fresh.value)
    for status in (True, False):
        plant.SetConstraintActiveStatus(plant.GetMyMutableContextFromRoot(ctx),
                                        plant.GetConstraintIds()[0], status)
        assert _reuse._Fingerprint(diagram, ctx) is None
        with pytest.raises(ValueError) as err:
            _Inverse(diagram, ctx)
        assert str(err.value).split(":", 1)[1] == str(fresh.value).split(":", 1)[1]
    assert _reuse._StoreOf(diagram) is None


def test_cart_pole_repeated_is_fresh_and_edits_are_seen():
    diagram, plant, ctx = _CartPole()
    first = _Inverse(diagram, ctx)
    assert len(_reuse._StoreOf(diagram)) >= 2  # the linearization and the set-up kept
    _Same(_Inverse(diagram, ctx), first)  # cached
    _Same(first, _Inverse(*_Edited(_CartPole, lambda *a: None)))  # uncached, a fresh diagram

    # the pole's mass (a numeric parameter of the plant)
    heavy = ctx.Clone()
    _Mass(0.2)(diagram, plant, heavy)
    moved = _Inverse(diagram, heavy)
    _Same(moved, _Inverse(*_Edited(_CartPole, _Mass(0.2))))
    assert np.abs(moved.u_samples - first.u_samples).max() > 1e-2
    _Same(_Inverse(diagram, ctx), first)  # and back: the old entry, still the same

    # another state: the cart elsewhere on its rail (the move and its inverse shift with it)
    def shift(d, p, c):
        c.SetContinuousState([0.1, np.pi, 0.0, 0.0])

    shifted = ctx.Clone()
    shift(diagram, plant, shifted)
    ref = Cycloidal(0.0, 2.0, [0.1], [0.6])
    other = _Inverse(diagram, shifted, ref)
    _Same(other, _Inverse(*_Edited(_CartPole, shift), ref))
    assert other.info["start_equilibrium"]["x"][0] == pytest.approx(0.1)

    # a joint lock: the zero dynamics loses its hyperbolic zeros, as on a fresh plant
    def lock(d, p, c):
        p.GetJointByName("PolePin").Lock(p.GetMyMutableContextFromRoot(c))

    locked = ctx.Clone()
    lock(diagram, plant, locked)
    with pytest.raises(NotHyperbolicError) as fresh:
        _Inverse(*_Edited(_CartPole, lock))
    for _ in range(2):
        with pytest.raises(NotHyperbolicError) as err:
            _Inverse(diagram, locked)
        assert str(err.value) == str(fresh.value)
    plant.GetJointByName("PolePin").Unlock(plant.GetMyMutableContextFromRoot(locked))
    _Same(_Inverse(diagram, locked), first)


def _DisturbedCartPole():
    """The cart-pole with a second input ``disturbance`` (the plant's generalized forces),
    exported, so that a fixed value of it and a balancing actuation are another equilibrium."""
    plant = LoadPlant(CART_POLE_URL)
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    out = AddMultibodyOutput(builder, plant, ["CartSlider"])
    builder.ExportInput(plant.get_actuation_input_port(), "actuation")
    builder.ExportInput(plant.get_applied_generalized_force_input_port(), "disturbance")
    builder.ExportOutput(out.get_output_port(0), "y")
    diagram = builder.Build()
    ctx = MultibodyStartContext(diagram, plant, {"PolePin": np.pi})
    diagram.GetInputPort("disturbance").FixValue(ctx, [0.0, 0.0])
    return diagram, plant, ctx


def test_a_new_fixed_input_value_is_seen():
    def push(d, p, c):  # a new value fixed (never an old one edited in place), balanced
        d.GetInputPort("disturbance").FixValue(c, [-0.3, 0.0])
        d.GetInputPort("actuation").FixValue(c, [0.3])

    diagram, plant, ctx = _DisturbedCartPole()
    kw = dict(input_port_index="actuation")
    first = _Inverse(diagram, ctx, **kw)
    pushed = ctx.Clone()
    push(diagram, plant, pushed)
    other = _Inverse(diagram, pushed, **kw)
    _Same(other, _Inverse(*_Edited(_DisturbedCartPole, push), **kw))
    # the actuation now also balances the constant push on the cart
    np.testing.assert_allclose(other.u_samples, first.u_samples + 0.3, atol=1e-9)
    _Same(_Inverse(diagram, ctx, **kw), first)


def test_acrobot_urdf_repeated_is_fresh_and_a_mass_change_is_seen():
    def make():
        return Problem(lambda: LoadPlant(ACROBOT_URL), ["shoulder"], {"shoulder": np.pi})

    def mass(d, p, c):
        p.GetBodyByName("lower_link").SetMass(p.GetMyMutableContextFromRoot(c), 1.2)

    ref = Cycloidal(0.0, 2.0, [np.pi], [np.pi + 0.3])
    kw = dict(time_step=2e-2, window=None, method="sweep")
    diagram, plant, ctx = make()
    assert _reuse._Fingerprint(diagram, ctx) is not None
    first = _Inverse(diagram, ctx, ref, **kw)
    _Same(_Inverse(diagram, ctx, ref, **kw), first)
    _Same(first, _Inverse(*make()[::2], ref, **kw))
    heavy = ctx.Clone()  # upright: still at rest with the same (zero) input
    mass(diagram, plant, heavy)
    moved = _Inverse(diagram, heavy, ref, **kw)
    _Same(moved, _Inverse(*_Edited(make, mass), ref, **kw))
    t = np.linspace(0.0, 2.0, 101)
    assert np.abs(moved.u_d.vector_values(t) - first.u_d.vector_values(t)).max() > 1e-2


def _SceneGraphCartPole(collision=False, export_query=False):
    """The cart-pole registered with a SceneGraph (its visual geometry only, or also a collision
    ball on the pole; optionally the query output exported)."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    Parser(plant).AddModelsFromUrl(CART_POLE_URL)
    if collision:
        plant.RegisterCollisionGeometry(plant.GetBodyByName("Pole"), RigidTransform(),
                                        Sphere(0.05), "ball", CoulombFriction(0.5, 0.5))
    plant.Finalize()
    out = AddMultibodyOutput(builder, plant, ["CartSlider"])
    builder.ExportInput(plant.get_actuation_input_port(), "actuation")
    builder.ExportOutput(out.get_output_port(0), "y")
    if export_query:
        builder.ExportOutput(scene_graph.get_query_output_port(), "query")
    diagram = builder.Build()
    return diagram, plant, MultibodyStartContext(diagram, plant, {"PolePin": np.pi})


def _Proximity(diagram, plant, context):
    """Every geometry of the plant made proximity geometry in ``context`` only (SceneGraph's
    ``AssignRole`` on its context): SceneGraph then reports the pole's point mass and rod in
    contact, but the plant, which has no collision geometry of its own, never asks."""
    scene_graph = diagram.GetSubsystemByName("scene_graph")
    sg_context = scene_graph.GetMyMutableContextFromRoot(context)
    for geometry in scene_graph.model_inspector().GetAllGeometryIds():
        scene_graph.AssignRole(sg_context, plant.get_source_id(), geometry, ProximityProperties())


def test_a_scene_graph_that_feeds_only_a_plant_without_collision_geometry_is_not_read():
    diagram, plant, ctx = _SceneGraphCartPole()
    assert _reuse._Fingerprint(diagram, ctx) is not None
    first = _Inverse(diagram, ctx)
    assert _reuse._StoreOf(diagram)
    _Same(_Inverse(diagram, ctx), first)
    _Same(first, _Inverse(*_SceneGraphCartPole()[::2]))
    _Same(first, _Inverse(*_CartPole()[::2]))  # the same plant without a SceneGraph
    # the proof's premise, checked: contact in SceneGraph's context changes no derivative
    touching = ctx.Clone()
    _Proximity(diagram, plant, touching)
    plant_context = plant.GetMyContextFromRoot(touching)
    query = plant.get_geometry_query_input_port().Eval(plant_context)
    assert len(query.ComputePointPairPenetration()) >= 1
    for k, x in enumerate(np.random.default_rng(3).standard_normal((3, 4))):
        a, b = ctx.Clone(), touching.Clone()
        for c in (a, b):
            c.SetContinuousState(x)
            plant.get_actuation_input_port().FixValue(plant.GetMyMutableContextFromRoot(c), [k])
        np.testing.assert_array_equal(
            plant.EvalTimeDerivatives(plant.GetMyContextFromRoot(a)).CopyToVector(),
            plant.EvalTimeDerivatives(plant.GetMyContextFromRoot(b)).CopyToVector())
    assert _reuse._Fingerprint(diagram, touching) == _reuse._Fingerprint(diagram, ctx)
    _Same(_Inverse(diagram, touching), first)
    _Same(first, _Inverse(*_Edited(_SceneGraphCartPole, _Proximity)))  # uncached


@pytest.mark.parametrize("case", ["collision geometry", "query exported"])
def test_a_scene_graph_that_is_read_has_no_fingerprint(case):
    diagram, _, ctx = _SceneGraphCartPole(collision=case == "collision geometry",
                                          export_query=case == "query exported")
    assert _reuse._Fingerprint(diagram, ctx) is None
    if case == "collision geometry":
        first = _Inverse(diagram, ctx)
        assert _reuse._StoreOf(diagram) is None
        _Same(first, _Inverse(*_SceneGraphCartPole(collision=True)[::2]))


def test_the_autodiff_conversion_is_kept_unless_contact_settings_can_change():
    """``analysis._AutoDiffSystem``: once per diagram of a plant without collision geometry;
    afresh for one with (its penetration allowance and stiction tolerance can be set after
    ``Finalize``, outside the context, and a kept conversion would keep the old values)."""
    from drake_stableinv.inversion.analysis import _AutoDiffSystem

    diagram = _CartPole()[0]
    assert _AutoDiffSystem(diagram) is _AutoDiffSystem(diagram)
    touchy = _SceneGraphCartPole(collision=True)[0]
    assert _AutoDiffSystem(touchy) is not _AutoDiffSystem(touchy)
    assert _AutoDiffSystem(_SceneGraphCartPole()[0]) is not None


@pytest.mark.parametrize("case", ["cart-pole", "cart-pole with SceneGraph", "acrobot",
                                  "flexible joint"])
def test_linearize_at_is_drakes_first_order_taylor_approximation_bit_for_bit(case):
    """``analysis.LinearizeAt`` on the AutoDiffXd system converted once equals Drake's
    ``FirstOrderTaylorApproximation`` (which converts on every call) bit for bit and in memory
    order (column-major: the normal form's products depend on it), at two starts in turn;
    ``f0`` is the time derivative itself (Drake's ``f0 + A x0 + B u0`` to rounding)."""
    from pydrake.systems.framework import InputPortIndex, OutputPortIndex
    from pydrake.systems.primitives import FirstOrderTaylorApproximation

    from drake_stableinv.inversion.analysis import LinearizeAt, SelectPorts, _PrepareContext

    if case == "flexible joint":
        from drake_stableinv.robots import FlexibleJointPlant

        system = FlexibleJointPlant()
        contexts = [system.CreateDefaultContext() for _ in range(2)]
        x = np.random.default_rng(5).standard_normal(system.num_continuous_states())
        contexts[1].SetContinuousState(0.1 * x)
        for context, u in zip(contexts, (0.0, 0.7), strict=True):
            system.get_input_port(0).FixValue(context, [u])
    else:
        make = {"cart-pole": _CartPole, "cart-pole with SceneGraph": _SceneGraphCartPole,
                "acrobot": lambda: Problem(lambda: LoadPlant(ACROBOT_URL), ["shoulder"],
                                           {"shoulder": np.pi})}[case]
        system, plant, ctx = make()
        moved = ctx.Clone()
        plant.SetPositions(plant.GetMyMutableContextFromRoot(moved), [0.2, 3.0])
        contexts = [ctx, moved]
    u_port, y_port = SelectPorts(system, None, "y")
    for context in contexts:
        ours = LinearizeAt(system, context, u_port, y_port)
        full = _PrepareContext(system, context, u_port)
        drake = FirstOrderTaylorApproximation(
            system, full, input_port_index=InputPortIndex(u_port.get_index()),
            output_port_index=OutputPortIndex(y_port.get_index()))
        for name in "ABCD":
            mine, theirs = getattr(ours, name), np.atleast_2d(getattr(drake, name)())
            np.testing.assert_array_equal(mine, theirs)
            assert mine.flags.f_contiguous == theirs.flags.f_contiguous
        f0 = ours.A @ ours.x0 + ours.B @ ours.u0 + drake.f0()
        np.testing.assert_allclose(ours.f0, f0, rtol=0, atol=1e-12 * (1 + np.abs(ours.A).max()))
