"""The input values a scalar-converted copy of a Diagram needs from the original's context.

The inverses evaluate a system on AutoDiffXd and symbolic copies of it (``ToAutoDiffXd()``,
``ToSymbolic()``), on contexts made with ``SetTimeStateAndParametersFrom`` and
``FixInputPortsFrom``.  Neither copies a value fixed on an input port of a *subsystem* that the
Diagram neither connects nor exports (``port.FixValue(subsystem_context, value)``, e.g. a
constant generalized force on a ``MultibodyPlant`` inside the Diagram): the copy would read
nothing there (zero, or an error), and the system would look different to the linearization and
the compiled dynamics than to its own ``CalcTimeDerivatives``.  :func:`FixInnerInputsFrom` copies
them; :func:`FixAllInputsFrom` copies the root's and theirs.
"""

import functools

import numpy as np
from pydrake.systems.framework import Diagram, PortDataType

from drake_stableinv.inversion._reuse import _Layout, _PerObject

__all__ = ["FixAllInputsFrom", "FixInnerInputsFrom"]


def FixAllInputsFrom(system, context, other, other_context):
    """``other.FixInputPortsFrom(system, context, other_context)`` (the root's input ports) and
    :func:`FixInnerInputsFrom` (those fixed on a subsystem's own context).

    Parameters
    ----------
    system, context, other, other_context
        As for :func:`FixInnerInputsFrom`.
    """
    other.FixInputPortsFrom(system, context, other_context)
    FixInnerInputsFrom(system, context, other, other_context)


def FixInnerInputsFrom(system, context, other, other_context):
    """Fix on ``other_context`` the values ``context`` holds on the free input ports of
    ``system``'s subsystems (at any depth: ports the enclosing Diagram neither connects nor
    exports, fixed on the subsystem's own context).

    Parameters
    ----------
    system : System
        The original (nothing to do unless it is a Diagram).
    context : Context
        A context of ``system``.
    other : System
        A scalar-converted copy of ``system`` (same structure: ``ToAutoDiffXd()``,
        ``ToSymbolic()``).
    other_context : Context
        A context of ``other``; its root input ports are the caller's (``FixInputPortsFrom``).

    Raises
    ------
    ValueError
        A free port of a subsystem holds an abstract value the copy's port cannot take (its type
        depends on the scalar, e.g. a ``MultibodyPlant``'s list of
        ``ExternallyAppliedSpatialForce``); an abstract value whose type does not (an empty list,
        a Python object) is copied.
    """
    if not isinstance(system, Diagram):
        return
    stack = [(system, context, other, other_context)]
    while stack:
        s, c, o, oc = stack.pop()
        layout = _PerObject(s, ("layout",), functools.partial(_Layout, s))
        for sub, osub, (free, _) in zip(s.GetSystems(), o.GetSystems(), layout, strict=True):
            sub_context = s.GetSubsystemContext(sub, c)
            other_sub = None
            for i in free:
                port = sub.get_input_port(i)
                if not port.HasValue(sub_context):
                    continue
                if other_sub is None:
                    other_sub = o.GetMutableSubsystemContext(osub, oc)
                target = osub.get_input_port(i)
                if port.get_data_type() == PortDataType.kVectorValued:
                    target.FixValue(other_sub,
                                    np.asarray(port.Eval(sub_context), dtype=float).copy())
                    continue
                try:  # an abstract value of a type that does not depend on the scalar
                    target.FixValue(other_sub, port.Eval(sub_context))
                except (TypeError, RuntimeError) as err:
                    raise ValueError(
                        f"input port {port.get_name()!r} of subsystem {sub.get_name()!r} holds an "
                        "abstract value fixed on the subsystem's own context that the "
                        "AutoDiffXd / symbolic copy of the Diagram cannot take "
                        f"({str(err).splitlines()[0]}); connect a "
                        "source system to the port (one that converts to AutoDiffXd and "
                        "Expression), or use a plant whose dynamics reads a vector input "
                        "instead") from err
            if isinstance(sub, Diagram):
                stack.append((sub, sub_context, osub, o.GetMutableSubsystemContext(osub, oc)))
