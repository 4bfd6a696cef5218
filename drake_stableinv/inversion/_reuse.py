"""Reuse across calls of what depends only on the system and the values in its context.

A second inverse of the same system from the same start (another reference, window, step or
tolerance) repeats work that depends on neither: the linearization and zero-dynamics report at
the start, the reference dynamics, the start equilibrium, the end equilibrium of a move to the
same output, the linearizer the a-posteriori verification builds.  :func:`_Reused` keeps such
values in an attribute of the system object (so they go with it: a reference dynamics refers back
to its system, which a weak-keyed table would then keep alive forever) under a key of *values*,
never of object identities:

- the context's :func:`_Fingerprint`: time, continuous and discrete state, the values of the fixed
  input ports (the system's, and those fixed on a subsystem's own context inside a Diagram) and
  of the numeric parameters (as bytes), and the abstract parameters of every leaf system
  (:func:`_AbstractParameterValues`): those Python can read as a number, bool or string by value;
  the two opaque constraint maps of a continuous ``MultibodyPlant`` without constraints by the
  proof given there; a ``SceneGraph``'s context not at all when nothing reads it
  (:func:`_UnreadSceneGraph`: it feeds only MultibodyPlants without collision geometry).  A
  context holding anything else (abstract state, another opaque parameter, an abstract value
  fixed on an input), or no context (the default one), has no fingerprint: nothing is reused
  for it, since what it holds cannot be compared by value;
- whatever else the value depends on (ports, options, the output ends of the move), as given by
  the caller.

A changed parameter, state or input is therefore a different key (computed afresh), never a
stale value.  Values are handed out as deep copies unless the caller marks them immutable, so
that a caller editing a result in place cannot change what the next call gets.  Exceptions are
not cached (the next call raises again).  Each system keeps at most :data:`_MAX_ENTRIES` values
(least recently used dropped first).

Inside one call of :func:`~drake_stableinv.ComputeStableInverse` (:func:`_CallScope`) the
fingerprint of its context is taken once: the call never changes the context it is given (every
evaluation works on a clone of it), so every reuse within the call sees the same values.
"""

import contextlib
import contextvars
import copy
import copyreg
import dataclasses
import functools
from collections import OrderedDict

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, InputPortIndex, OutputPortIndex, PortDataType

__all__ = []

#: Values kept per system object.
_MAX_ENTRIES = 16

#: The attribute of a system that holds its values.
_ATTRIBUTE = "_drake_stableinv_reuse"


def _StoreOf(system, create=False):
    """The values kept for ``system`` (an ``OrderedDict``; None if there are none, or it takes
    no attributes)."""
    store = getattr(system, _ATTRIBUTE, None)
    if store is None and create:
        store = OrderedDict()
        try:
            setattr(system, _ATTRIBUTE, store)
        except (AttributeError, TypeError):  # a system without a __dict__
            return None
    return store


#: The fingerprints taken in the current call (:func:`_CallScope`), or None outside one.
_CALL = contextvars.ContextVar("drake_stableinv_call_fingerprints", default=None)


@contextlib.contextmanager
def _CallScope():
    """Within it, :func:`_Fingerprint` of a ``(system, context)`` pair is computed once (kept
    with the two objects, so that their ids cannot be taken by others meanwhile) and forgotten
    at its end; for one call of the library, which does not change the context it is given.
    Nested scopes share the outermost one's; each thread has its own."""
    token = _CALL.set({}) if _CALL.get() is None else None
    try:
        yield
    finally:
        if token is not None:
            _CALL.reset(token)


def _Fingerprint(system, context):
    """Bytes of every value in ``context`` a cached result may depend on, or None when the
    context holds values that cannot be compared (abstract state, an opaque abstract parameter
    other than an unconstrained MultibodyPlant's constraint maps, an abstract fixed input).

    ``context`` None (the system's default context, whose values the caller does not see) has
    none either.  Taken once per :func:`_CallScope`."""
    if context is None:
        return None
    memo = _CALL.get()
    if memo is not None:
        kept = memo.get((id(system), id(context)))
        if kept is not None and kept[0] is system and kept[1] is context:
            return kept[2]
    try:
        fingerprint = _Values(system, context)
    except (RuntimeError, ValueError, TypeError):  # e.g. a context of another system: the
        fingerprint = None  # caller's own checks name what is wrong
    if memo is not None:
        memo[(id(system), id(context))] = (system, context, fingerprint)
    return fingerprint


def _Values(system, context):
    """The bytes of :func:`_Fingerprint` (raises for a context that is not ``system``'s)."""
    system.ValidateContext(context)
    if context.num_abstract_states():
        return None
    parts = [np.float64(context.get_time()).tobytes(),
             context.get_continuous_state_vector().CopyToVector().tobytes()]
    for i in range(context.num_discrete_state_groups()):
        parts.append(context.get_discrete_state(i).value().tobytes())
    numeric = context.get_numeric_parameter
    for i in range(context.num_numeric_parameter_groups()):  # (the values' bytes, no copy first)
        parts.append(numeric(i).value().tobytes())
    for i in range(system.num_input_ports()):
        value = _InputValue(system.get_input_port(i), context)
        if value is None:
            return None
        parts.append(value)
    inner = _InnerValues(system, context)
    if inner is None:
        return None
    parts.extend(inner)
    return b"|".join(parts)


def _InputValue(port, context):
    """The bytes of the value of ``port`` in ``context`` (``b"-"`` without one), or None for an
    abstract value (not comparable by value)."""
    if not port.HasValue(context):
        return b"-"
    if port.get_data_type() != PortDataType.kVectorValued:
        return None
    return np.asarray(port.Eval(context), dtype=float).tobytes()


def _InnerValues(system, context):
    """What a Diagram's subsystems hold beyond the root context's state and numeric parameters
    (which aggregate theirs): the values fixed on input ports of a subsystem that the Diagram
    neither connects nor exports (``port.FixValue(subsystem_context, ...)``), and the abstract
    parameters of each leaf (:func:`_AbstractParameterValues`).  A list of bytes, or None when
    one of them cannot be compared by value."""
    parts = []
    stack = [(system, context)]
    while stack:
        s, c = stack.pop()
        if not isinstance(s, Diagram):
            values = _AbstractParameterValues(s, c)
            if values is None:
                return None
            parts.extend(values)
            continue
        layout = _PerObject(s, ("layout",), functools.partial(_Layout, s))
        for sub, (free, unread) in zip(s.GetSystems(), layout, strict=True):
            sub_context = s.GetSubsystemContext(sub, c)
            for i in free:
                value = _InputValue(sub.get_input_port(i), sub_context)
                if value is None:
                    return None
                parts.append(value)
            if not unread:
                stack.append((sub, sub_context))
    return parts


def _Layout(diagram):
    """Per subsystem of ``diagram`` (in the order of ``GetSystems()``): the indices of its input
    ports that the Diagram neither connects nor exports, and whether nothing of the Diagram
    reads what its context holds (:func:`_UnreadSceneGraph`).  The Diagram's structure, fixed
    when it is built (a tuple of pairs)."""
    bound = {(sub.get_name(), int(i)) for sub, i in diagram.connection_map()}
    for k in range(diagram.num_input_ports()):
        bound.update((sub.get_name(), int(i))
                     for sub, i in diagram.GetInputPortLocators(InputPortIndex(k)))
    return tuple(
        (tuple(i for i in range(sub.num_input_ports()) if (sub.get_name(), i) not in bound),
         _UnreadSceneGraph(diagram, sub))
        for sub in diagram.GetSystems())


def _UnreadSceneGraph(diagram, sub):
    """Whether ``sub`` is a SceneGraph whose context (its geometry state and configuration,
    opaque abstract parameters that ``AssignRole``, ``ChangeShape`` or ``RegisterGeometry``
    change in a context) cannot affect anything the inverses evaluate: its outputs are not
    exported by ``diagram`` and go only to the ``geometry_query`` input of continuous
    MultibodyPlants without collision geometry.  Such a plant never reads the query for a
    value (Drake's ``multibody_plant.cc``: ``CalcGeometryContactData`` and the hydroelastic
    forces return before evaluating it when ``num_collision_geometries() == 0``; the point-pair
    contact results take the inspector but loop over no pairs); the geometry it registers goes
    the other way (its pose output into SceneGraph)."""
    if not isinstance(sub, SceneGraph):
        return False
    name = sub.get_name()
    for k in range(diagram.num_output_ports()):
        source, _ = diagram.get_output_port_locator(OutputPortIndex(k))
        if source.get_name() == name:
            return False
    for (target, i), (source, _) in diagram.connection_map().items():
        if source.get_name() != name:
            continue
        if not isinstance(target, MultibodyPlant) or target.time_step() != 0 \
                or target.num_collision_geometries() != 0 \
                or int(i) != target.get_geometry_query_input_port().get_index():
            return False
    return True


#: What pydrake names (in the error of ``AbstractValue.get_value``) as the C++ types of a
#: MultibodyPlant's two opaque abstract parameters, the constraint maps.
_CONSTRAINT_MAPS = ("drake::multibody::internal::ConstraintActiveStatusMap",
                    "drake::multibody::internal::DistanceConstraintParamsMap")


def _AbstractParameterValues(system, context):
    """The abstract parameters of the leaf ``system`` as bytes, or None when one of them can
    neither be read nor shown constant.

    A value Python reads as a ``bool``, ``int``, ``float`` or ``str`` (a MultibodyPlant's joint
    locks, ``Joint.Lock`` / ``Unlock``) goes in by value.  The only opaque ones accepted are the
    two constraint maps of a continuous MultibodyPlant with ``num_constraints() == 0``
    (``ConstraintActiveStatusMap``, ``DistanceConstraintParamsMap``), which are then empty and
    irrelevant (Drake's ``multibody_plant.cc``): they are made at ``Finalize`` from the plant's
    constraint specifications, and ``SetConstraintActiveStatus`` / ``SetDistanceConstraintParams``
    throw for an id the plant does not have, and constraints can only be added before
    ``Finalize``; their readers (the discrete update manager, the convex integrator, inverse
    kinematics) look up the ids of the plant's specifications, of which there are none, and the
    continuous time derivatives and output ports of the plant do not read them at all.  Anything
    else opaque (a ``SceneGraph``'s geometry state, which ``AssignRole`` or ``ChangeShape``
    change in a context) gives None."""
    n = context.num_abstract_parameters()
    if n == 0:
        return []
    opaque = _PerObject(system, ("opaque parameters",),
                        functools.partial(_OpaqueParameters, system, context))
    if opaque is None:
        return None
    parts = []
    for i in range(n):
        if i in opaque:
            continue
        value = context.get_abstract_parameter(i).get_value()
        if not isinstance(value, bool | int | float | str | np.bool_ | np.number):
            return None
        parts.append(repr((type(value).__name__, value)).encode())
    return parts


def _OpaqueParameters(system, context):
    """The indices of the abstract parameters of ``system`` that pydrake cannot read (their C++
    types, fixed by the system's declarations, are the same in every context of it), as a
    frozenset, when they are the proven-constant ones of :func:`_EmptyConstraintMaps`; else
    None."""
    opaque, errors = [], []
    for i in range(context.num_abstract_parameters()):
        try:
            context.get_abstract_parameter(i).get_value()
        except RuntimeError as err:  # a C++ type pydrake does not bind
            opaque.append(i)
            errors.append(str(err))
    if errors and not _EmptyConstraintMaps(system, errors):
        return None
    return frozenset(opaque)


def _EmptyConstraintMaps(system, errors):
    """Whether the opaque abstract parameters of ``system`` (the ``get_value`` errors
    ``errors`` that name their C++ types) are exactly the constraint maps of a continuous
    MultibodyPlant without constraints (see :func:`_AbstractParameterValues`)."""
    if not isinstance(system, MultibodyPlant) or system.time_step() != 0 \
            or system.num_constraints() != 0 or len(errors) != len(_CONSTRAINT_MAPS):
        return False
    named = [[name for name in _CONSTRAINT_MAPS if f"drake::Value<{name}>" in e] for e in errors]
    return sorted(sum(named, [])) == sorted(_CONSTRAINT_MAPS) and all(len(k) == 1 for k in named)


#: The attribute of an object that holds :func:`_PerObject` values.
_PER_OBJECT = "_drake_stableinv_cache"


class _Failed:
    """What a :func:`_PerObject` build raised (one of ``failures``), raised again on reuse."""

    def __init__(self, err):
        self.kind, self.args = type(err), err.args

    def Raise(self):
        raise self.kind(*self.args)


def _PerObject(obj, key, build, failures=()):
    """``build()`` kept on ``obj`` under ``key`` (any hashable), computed once per object.

    The values live in an attribute of ``obj``, not in a weak-keyed table: a value that refers
    back to its object (a compiled program holding its system, a view holding its plant) would
    keep a table's key alive forever; on the object, the two go together.  Nothing is kept for an
    object that takes no attributes.  An exception of a type in ``failures`` is kept too (type and
    arguments, not the traceback with its frames) and raised again by every later call: a build
    that fails for the object's structure (a system that does not convert to Expression) would
    otherwise be attempted, and fail, on every call."""
    store = getattr(obj, _PER_OBJECT, None)
    if store is None:
        store = {}
        try:
            setattr(obj, _PER_OBJECT, store)
        except (AttributeError, TypeError):  # no __dict__: computed every time
            return build()
    if key not in store:
        try:
            store[key] = build()
        except failures as err:
            store[key] = _Failed(err)
            raise
    value = store[key]
    if isinstance(value, _Failed):
        value.Raise()
    return value


def _Key(*parts):
    """A hashable key of numbers, strings, bytes and arrays (arrays by shape and bytes)."""
    out = []
    for p in parts:
        if isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p, dtype=float)
            out.append((a.shape, a.tobytes()))
        elif isinstance(p, list | tuple):
            out.append(_Key(*p))
        else:
            out.append(p)
    return tuple(out)


def _Reused(system, context, key, build, *, immutable=False):
    """``build()``, or the value it returned before for ``system`` with the same context values
    (:func:`_Fingerprint`) and ``key`` (a deep copy of it unless ``immutable``).

    Nothing is kept when the context has no fingerprint or the system takes no attributes."""
    fingerprint = _Fingerprint(system, context)
    store = None if fingerprint is None else _StoreOf(system, create=True)
    if store is None:
        return build()
    full = (fingerprint, key)
    if full in store:
        store.move_to_end(full)
        value = store[full]
    else:
        value = build()
        store[full] = value
        while len(store) > _MAX_ENTRIES:
            store.popitem(last=False)
    return value if immutable else _Copy(value, {})


#: Types whose values are their own copies.
_ATOMS = frozenset((type(None), bool, int, float, complex, str, bytes))

#: Per class: whether :func:`_Copy` may copy its instances field by field (:func:`_Plain`).
_PLAIN = {}


def _Plain(cls):
    """Whether ``copy.deepcopy`` copies instances of ``cls`` as a new object of the class with a
    deep copy of its ``__dict__``: a dataclass without ``__slots__`` and without copy or pickle
    hooks of its own (``__deepcopy__``, ``__reduce__``, ``__reduce_ex__``, ``__getstate__``,
    ``__setstate__``, a ``copyreg`` entry)."""
    plain = _PLAIN.get(cls)
    if plain is None:
        plain = (dataclasses.is_dataclass(cls) and "__slots__" not in dir(cls)
                 and not hasattr(cls, "__deepcopy__") and not hasattr(cls, "__setstate__")
                 and cls.__reduce_ex__ is object.__reduce_ex__
                 and cls.__reduce__ is object.__reduce__
                 and getattr(cls, "__getstate__", object.__getstate__) is object.__getstate__
                 and cls not in copyreg.dispatch_table)
        _PLAIN[cls] = plain
    return plain


def _Copy(value, memo):
    """``copy.deepcopy(value, memo)``, the same copy made faster for what the reused values are
    built of (the linearization and its report: dataclasses of small arrays): numeric arrays
    (copied in their own memory order, as ``ndarray.__deepcopy__`` does), tuples, lists and
    plain dataclass instances (:func:`_Plain`) are copied here, recursively, an object
    reached twice copied once; anything else by ``copy.deepcopy`` with the same ``memo``."""
    kind = type(value)
    if kind in _ATOMS:
        return value
    key = id(value)
    if key in memo:
        return memo[key]
    if kind is np.ndarray and value.dtype.kind in "biufc":
        out = value.copy(order="K")
    elif kind is tuple:
        items = tuple(_Copy(v, memo) for v in value)
        if key in memo:  # made while copying its items (reached again through a list)
            return memo[key]
        # as deepcopy: a tuple whose items are their own copies is itself
        out = value if all(a is b for a, b in zip(items, value, strict=True)) else items
    elif kind is list:
        out = []
        memo[key] = out
        out.extend(_Copy(v, memo) for v in value)
    elif _Plain(kind):
        out = kind.__new__(kind)
        memo[key] = out
        out.__dict__.update({name: _Copy(v, memo) for name, v in value.__dict__.items()})
    else:
        return copy.deepcopy(value, memo)
    memo[key] = out
    return out


# --------------------------------------------------------------------------------------------
# what the inverses reuse
# --------------------------------------------------------------------------------------------


def _ReusedLinearization(system, context, u_port, y_port):
    """``(lin, report)``: :func:`~drake_stableinv.inversion.analysis.LinearizeAt` and
    :func:`~drake_stableinv.inversion.analysis.ReportFromLinearization` at ``context`` (checked by
    ``CheckLinearization`` in between: every linearization handed out, made now or a copy of
    a kept one, has passed it)."""
    from drake_stableinv._limits import CheckLinearization
    from drake_stableinv.inversion.analysis import LinearizeAt, ReportFromLinearization

    def build():
        lin = LinearizeAt(system, context, u_port, y_port)
        CheckLinearization(lin)
        return lin, ReportFromLinearization(lin)

    key = ("linearization", u_port.get_index(), y_port.get_index())
    return _Reused(system, context, key, build)


def _ReusedSetup(system, context, u_port, y_port, report, request, fast_path, y0, yf,
                 decoupling_tol, build):
    """``build()`` of the nonlinear inverse's set-up that depends on the system, the context (and
    the linearization ``report`` there: part of the key) and the output ends ``y0``, ``yf`` of the
    move: ``(rd, start, monitor, C_s, end)``.

    Shared, not copied: the reference dynamics ``rd`` is not changed after it is made, and the
    arrays of the rest (internal to the inverse, never handed to the caller) are made read-only
    when they are kept, so that an edit in place would raise instead of changing the next call's
    set-up.  A hand-made ``request`` (a ``ReferenceDynamics`` object) is not reused."""
    if not isinstance(request, str) or not isinstance(fast_path, str):
        return build()
    lin = report.linearization
    key = ("setup", u_port.get_index(), y_port.get_index(), request, fast_path,
           float(decoupling_tol), report.relative_degree,
           _Key(np.asarray(y0, dtype=float), np.asarray(yf, dtype=float), lin.A, lin.B, lin.C,
                lin.D, lin.x0, lin.u0))

    def frozen():
        rd, *rest = build()
        _Freeze(rest)
        return (rd, *rest)

    return _Reused(system, context, key, frozen, immutable=True)


def _Freeze(value, _seen=None):
    """Make every numpy array reachable from ``value`` (through lists, tuples, dicts and the
    fields of dataclass instances) read-only, in place."""
    seen = set() if _seen is None else _seen
    if id(value) in seen:
        return
    seen.add(id(value))
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif isinstance(value, list | tuple):
        for v in value:
            _Freeze(v, seen)
    elif isinstance(value, dict):
        for v in value.values():
            _Freeze(v, seen)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            _Freeze(getattr(value, f.name), seen)


def _ReusedLinearizer(system, context, u_port, y_port, x0, u0, build, view=None):
    """``build()`` of the verification's ``_SystemLinearizer`` at ``(x0, u0)`` with the
    mechanical ``view`` (or None) it is built on (shared: it keeps only its own scratch context
    between evaluations).  The view is part of the key by identity: the kept linearizer holds it,
    so that its ``id`` cannot be taken by another object while the entry lives."""
    key = ("linearizer", u_port.get_index(), y_port.get_index(), _Key(x0, u0),
           None if view is None else id(view))
    return _Reused(system, context, key, build, immutable=True)


def _ReusedAffinity(system, context, u_port, y_port, lin, build):
    """``build()`` of ``api._IsAffineSystem`` at the start ``lin.x0``, ``lin.u0``: ``(affine,
    view)`` (shared: the view is itself kept per system object and not changed after it is
    made)."""
    key = ("affinity", u_port.get_index(), y_port.get_index(), _Key(lin.x0, lin.u0))
    return _Reused(system, context, key, build, immutable=True)
