"""Stable-inversion problems on a ``MultibodyPlant``: outputs by name, the start context.

A ``MultibodyPlant`` has no output port of the size of a reference, and a move starts at rest in a
configuration held by some input.  This module builds both:

- :class:`JointOutput` (a joint's position, [rad] or [m]) and :class:`PointOutput` (a component of
  the position of a point fixed in a frame, in the world frame, [m]) name the outputs;
  :func:`AddMultibodyOutput` adds a scalar-generic system computing them from the plant's state to
  a ``DiagramBuilder`` (so nonlinear outputs convert to AutoDiffXd and Expression);
  :func:`MakeMultibodyInversionDiagram` builds the Diagram with the ports Drake users expect:
  input ``actuation`` (the plant's), outputs ``y`` and ``state`` (joint outputs only: Drake's own
  ``Selector`` of the positions);
- :func:`MultibodyStartContext` gives a context of that Diagram at a configuration, at rest, with
  the actuation that holds it (gravity compensation where the actuators can provide it).

The inverses recognize a ``MultibodyPlant`` inside a Diagram
(:mod:`drake_stableinv.inversion.mechanical_view`): ``M(q)`` and ``c(q, v)`` are compiled from the
plant's symbolic form, a nonlinear output goes through the nonlinear normal form
(:mod:`drake_stableinv.inversion.normal_form`).  The plant must be continuous (``time_step = 0``):
the feedforward ``u_d`` can then drive a discrete copy of it.
"""

import weakref
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.multibody.plant import MultibodyPlant_
from pydrake.multibody.tree import MultibodyForces_
from pydrake.symbolic import Expression
from pydrake.systems.framework import BasicVector_, DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import Selector, SelectorParams
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_stableinv.exceptions import EffortLimitError
from drake_stableinv.inversion._effort import ActuatorLimits
from drake_stableinv.inversion.mechanical_view import FixMasslessBodies

__all__ = [
    "JointOutput",
    "PointOutput",
    "MultibodyOutput_",
    "MultibodyOutput",
    "AddMultibodyOutput",
    "MakeMultibodyInversionDiagram",
    "MultibodyStartContext",
    "CheckMultibodyOutputs",
]

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class JointOutput:
    """The position of a one-degree-of-freedom joint ([rad] revolute, [m] prismatic).

    Parameters
    ----------
    joint : str
        The joint's name (``plant.GetJointByName``).
    """

    joint: str


@dataclass(frozen=True)
class PointOutput:
    """One world-frame component [m] of the position of a point fixed in a frame.

    Parameters
    ----------
    frame : str
        A frame's name (``plant.GetFrameByName``) or a body's name (its body frame).
    axis : {"x", "y", "z"}
        The world-frame component.
    point : (3,) tuple of float
        The point's coordinates in ``frame`` [m] (default its origin).

    Notes
    -----
    The point is computed from the plant's default parameters; an inverse refuses a context
    whose plant parameters move it (:func:`CheckMultibodyOutputs`).
    """

    frame: str
    axis: str
    point: tuple = (0.0, 0.0, 0.0)


def _CheckPlant(plant):
    if not isinstance(plant, MultibodyPlant_[float]):
        raise ValueError(f"plant must be a MultibodyPlant, got {type(plant).__name__}")
    if not plant.is_finalized():
        raise ValueError("the MultibodyPlant must be finalized (plant.Finalize())")
    if plant.time_step() > 0:
        raise ValueError(
            f"the MultibodyPlant is discrete (time_step = {plant.time_step():g} s): stable "
            "inversion needs a continuous-time model. Build the plant with time_step=0 "
            "(MultibodyPlant(0.0)) for the inverse; the feedforward u_d can then drive the "
            "discrete plant")
    if plant.num_positions() != plant.num_velocities():
        raise ValueError(
            f"the MultibodyPlant has n_q = {plant.num_positions()} positions but n_v = "
            f"{plant.num_velocities()} velocities (quaternion floating joints): the inverses need "
            "n_q = n_v (model a floating base with RpyFloatingJoint, or prismatic and revolute "
            "joints)")


def _Resolve(plant, outputs):
    """``[("joint", position index) | ("point", frame index, point (3,), axis index)]``."""
    if isinstance(outputs, JointOutput | PointOutput | str):
        outputs = [outputs]
    outputs = list(outputs)
    if not outputs:
        raise ValueError("outputs must name at least one output")
    spec = []
    for out in outputs:
        if isinstance(out, str):
            out = JointOutput(out)
        if isinstance(out, JointOutput):
            if not plant.HasJointNamed(out.joint):
                names = [plant.get_joint(j).name() for j in plant.GetJointIndices()]
                raise ValueError(f"no joint named {out.joint!r}; joints: {names}")
            joint = plant.GetJointByName(out.joint)
            if joint.num_positions() != 1:
                raise ValueError(f"joint {out.joint!r} has {joint.num_positions()} positions; a "
                                 "JointOutput needs a one-degree-of-freedom joint")
            spec.append(("joint", joint.position_start()))
        elif isinstance(out, PointOutput):
            if out.axis not in _AXES:
                raise ValueError(f"PointOutput axis must be 'x', 'y' or 'z', got {out.axis!r}")
            if plant.HasFrameNamed(out.frame):
                frame = plant.GetFrameByName(out.frame)
            elif plant.HasBodyNamed(out.frame):
                frame = plant.GetBodyByName(out.frame).body_frame()
            else:
                raise ValueError(f"no frame or body named {out.frame!r} in the plant")
            point = np.asarray(out.point, dtype=float).reshape(-1)
            if point.size != 3 or not np.all(np.isfinite(point)):
                raise ValueError(f"PointOutput point must be 3 finite numbers, got {out.point}")
            spec.append(("point", frame.index(), point, _AXES[out.axis]))
        else:
            raise ValueError(f"outputs: expected JointOutput, PointOutput or a joint name, got "
                             f"{type(out).__name__}")
    return spec


@TemplateSystem.define("MultibodyOutput_")
def MultibodyOutput_(T):
    class Impl(LeafSystem_[T]):
        """Outputs of a ``MultibodyPlant`` computed from its state; scalar-generic.

        .. pydrake_system::

            name: MultibodyOutput
            input_ports:
            - state
            output_ports:
            - y

        Ports: input ``state``, the plant's ``[q, v]`` ``(2 n_q,)``; output ``y``, one entry per
        output (joint positions [rad, m], point coordinates [m]).

        Parameters
        ----------
        plant : MultibodyPlant
            Finalized, continuous, ``n_q = n_v`` (float; converted for other scalar types).
        outputs : sequence of JointOutput, PointOutput or str
            The outputs in order (a string names a joint).

        Raises
        ------
        ValueError
            An unknown joint or frame, a joint with several positions, a bad axis or point.
        """

        def _construct(self, plant, outputs, converter=None):
            LeafSystem_[T].__init__(self, converter)
            _CheckPlant(plant)
            # a converted copy refers to the float plant only weakly: a symbolic or AutoDiff
            # copy of the diagram lives on in whatever the caller keeps (ports of the copy, the
            # programs compiled from it), and a strong reference back to the original plant
            # would keep the original diagram alive with it
            self._plant = plant if T is float else weakref.ref(plant)
            self._outputs = list(outputs) if not isinstance(outputs, str) else [outputs]
            self._spec = _Resolve(plant, self._outputs)
            self._nq = plant.num_positions()
            # joint outputs only: y is q at these positions, no kinematics
            joints = [s[1] for s in self._spec if s[0] == "joint"]
            self._joint_rows = (np.array(joints, dtype=int) if len(joints) == len(self._spec)
                                else None)
            if T is float:
                self._plant_T = plant
            elif T is AutoDiffXd:
                self._plant_T = plant.ToAutoDiffXd()
            else:
                self._plant_T = plant.ToSymbolic()
            self._ctx_T = self._plant_T.CreateDefaultContext()
            if T is Expression:
                FixMasslessBodies(plant, plant.CreateDefaultContext(), self._plant_T, self._ctx_T)
            self.DeclareVectorInputPort("state", 2 * self._nq)
            self.DeclareVectorOutputPort("y", BasicVector_[T](len(self._spec)), self._CalcY)

        def _construct_copy(self, other, converter=None):
            plant = other._plant if isinstance(other._plant, MultibodyPlant_[float]) else (
                other._plant())
            if plant is None:
                raise RuntimeError(
                    "MultibodyOutput: the float MultibodyPlant this copy was converted from no "
                    "longer exists; convert the original (float) diagram instead")
            Impl._construct(self, plant, other._outputs, converter=converter)

        def _CalcY(self, context, output):
            if self._joint_rows is not None:  # the entries of q themselves
                output.SetFromVector(
                    self.get_input_port(0).EvalBasicVector(context).get_value()[self._joint_rows])
                return
            x = self.get_input_port(0).Eval(context)
            q = x[: self._nq]
            plant, ctx = self._plant_T, self._ctx_T
            plant.SetPositions(ctx, q)  # a point output among them: the kinematics
            values = []
            for s in self._spec:
                if s[0] == "joint":
                    values.append(q[s[1]])
                else:
                    _, index, point, axis = s
                    p = plant.CalcPointsPositions(ctx, plant.get_frame(index),
                                                  point.reshape(3, 1), plant.world_frame())
                    values.append(p[axis, 0])
            output.SetFromVector(np.array(values, dtype=object if T is not float else float))

    return Impl


MultibodyOutput = MultibodyOutput_[None]


def AddMultibodyOutput(builder, plant, outputs, name="outputs"):
    """Add a :class:`MultibodyOutput` of ``plant`` to ``builder``, its ``state`` input connected.

    Parameters
    ----------
    builder : DiagramBuilder
        Holds ``plant``.
    plant : MultibodyPlant
        Finalized, continuous, ``n_q = n_v``.
    outputs : sequence of JointOutput, PointOutput or str
    name : str
        The new system's name.

    Returns
    -------
    MultibodyOutput
        Its output port ``y`` is to be exported (``builder.ExportOutput(sys.get_output_port(),
        "y")``).

    Raises
    ------
    ValueError
        A bad plant or output (see :class:`MultibodyOutput_`).
    """
    out = builder.AddSystem(MultibodyOutput(plant, outputs))
    out.set_name(name)
    builder.Connect(plant.get_state_output_port(), out.get_input_port(0))
    return out


def _JointSelector(plant, positions):
    """Drake's ``Selector`` (C++, every scalar type) with input ``state`` ``(2 n_q,)`` and output
    ``y``: the entries ``positions`` of ``q``, copied (the values of :class:`MultibodyOutput` for
    joint outputs, without a Python call per evaluation)."""
    params = SelectorParams()
    state = SelectorParams.InputPortParams()
    state.name, state.size = "state", 2 * plant.num_positions()
    params.inputs = [state]
    y = SelectorParams.OutputPortParams()
    y.name = "y"
    selections = []
    for j in positions:
        sel = SelectorParams.OutputSelection()
        sel.input_port_index, sel.input_offset = 0, int(j)
        selections.append(sel)
    y.selections = selections
    params.outputs = [y]
    return Selector(params)


def MakeMultibodyInversionDiagram(plant, outputs):
    """A Diagram of ``plant`` with the outputs ``outputs``, ready for the inverses.

    Parameters
    ----------
    plant : MultibodyPlant
        Finalized, continuous (``time_step = 0``), ``n_q = n_v``, not yet in a Diagram (for a
        plant with a SceneGraph, use :func:`AddMultibodyOutput` in its own builder).
    outputs : sequence of JointOutput, PointOutput or str
        As many as the plant has actuators (a string names a joint).

    Returns
    -------
    Diagram
        Input ``actuation`` ``(n_u,)`` [N m, N] (the plant's), outputs ``y`` (the outputs) and
        ``state`` ``(2 n_q,)``.  The subsystem ``outputs`` computing ``y`` is a
        :class:`MultibodyOutput`, or Drake's ``Selector`` of the positions when every output is
        a joint's (the same values, each evaluation without a call into Python).

    Raises
    ------
    ValueError
        A discrete plant (use ``time_step=0`` for the inverse), quaternion joints, an unknown
        joint or frame.
    """
    _CheckPlant(plant)
    spec = _Resolve(plant, outputs)
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    if all(s[0] == "joint" for s in spec):
        out = builder.AddSystem(_JointSelector(plant, [s[1] for s in spec]))
        out.set_name("outputs")
        builder.Connect(plant.get_state_output_port(), out.get_input_port(0))
    else:
        out = AddMultibodyOutput(builder, plant, outputs)
    builder.ExportInput(plant.get_actuation_input_port(), "actuation")
    builder.ExportOutput(out.get_output_port(0), "y")
    builder.ExportOutput(plant.get_state_output_port(), "state")
    diagram = builder.Build()
    diagram.set_name(f"{plant.get_name()}_inversion")
    return diagram


def MultibodyStartContext(diagram, plant, positions=None, *, hold=True):
    """A context of ``diagram`` at rest at ``positions``, with the actuation that holds them.

    Parameters
    ----------
    diagram : Diagram
        Contains ``plant`` (e.g. from :func:`MakeMultibodyInversionDiagram`); its input
        ``actuation`` (or its only input) is fixed.
    plant : MultibodyPlant
    positions : (n_q,) array_like or dict, optional
        The configuration ``q`` [rad, m], or ``{joint name: position}`` for one-degree-of-freedom
        joints (the others at their default positions).  Default: the default positions.
    hold : bool
        Fix the actuation to ``u = B^+ c(q, 0)``, the input that balances gravity and the force
        elements at rest (default True); else zero.

    Returns
    -------
    Context
        Velocities zero.

    Raises
    ------
    ValueError
        Positions of the wrong size or an unknown joint; with ``hold``, a configuration the
        actuators cannot hold (the residual on the unactuated coordinates is named).
    EffortLimitError
        With ``hold``, an actuator would need more than its effort limit.
    """
    _CheckPlant(plant)
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(context)
    q = plant.GetPositions(pc).copy()
    if isinstance(positions, dict):
        for name, value in positions.items():
            if not plant.HasJointNamed(name):
                raise ValueError(f"positions: no joint named {name!r}")
            joint = plant.GetJointByName(name)
            if joint.num_positions() != 1:
                raise ValueError(f"positions: joint {name!r} has {joint.num_positions()} positions")
            q[joint.position_start()] = float(value)
    elif positions is not None:
        q = np.asarray(positions, dtype=float).reshape(-1)
        if q.size != plant.num_positions():
            raise ValueError(f"positions must have n_q = {plant.num_positions()} entries, got "
                             f"{q.size}")
    plant.SetPositions(pc, q)
    plant.SetVelocities(pc, np.zeros(plant.num_velocities()))
    u = np.zeros(plant.MakeActuationMatrix().shape[1])
    if hold:
        forces = MultibodyForces_[float](plant)
        plant.CalcForceElementsContribution(pc, forces)
        tau = plant.CalcInverseDynamics(pc, np.zeros(plant.num_velocities()), forces)
        B = plant.MakeActuationMatrix()
        u = np.linalg.lstsq(B, tau, rcond=None)[0]
        res = B @ u - tau
        if np.abs(res).max() > 1e-9 * (1.0 + np.abs(tau).max()):
            raise ValueError(
                f"the configuration q = {q.tolist()} cannot be held at rest by the actuators: the "
                f"unactuated coordinates need the generalized forces {(-res).tolist()} (choose an "
                "equilibrium, e.g. upright or hanging)")
        limits, names = ActuatorLimits(plant)
        if limits.size == u.size and np.any(np.abs(u) > limits):
            j = int(np.argmax(np.abs(u) - limits))
            raise EffortLimitError(
                f"holding q = {q.tolist()} at rest needs actuator {names[j]!r} at {u[j]:.6g}, beyond "
                f"its effort limit {limits[j]:.6g} (the plant clamps it there): choose another "
                "configuration or raise the limit")
    port = (diagram.GetInputPort("actuation") if diagram.HasInputPort("actuation")
            else diagram.get_input_port(0))
    port.FixValue(context, u)
    return context


def CheckMultibodyOutputs(system, context):
    """Refuse a context whose plant parameters move a :class:`PointOutput`'s point.

    A :class:`MultibodyOutput` computes its points from the *default* parameters of its plant (it
    sees only the plant's state), while the plant's dynamics use the parameters in the context.
    Where the context changes parameters that move a point (e.g. a ``FixedOffsetFrame``'s pose,
    ``frame.SetPoseInParentFrame(plant_context, X)``), the output port would not be that plant's
    point, and an inverse would track the wrong one, exactly and silently.  Parameters that do
    not move a point (masses, inertias, damping) are fine.

    Parameters
    ----------
    system : System
        Checked when it is a Diagram containing a :class:`MultibodyOutput` with point outputs
        and that output's plant (at any depth).
    context : Context
        A context of ``system``.

    Raises
    ------
    ValueError
        A point moves by more than ``1e-12 (1 + |p|)`` [m] at the context's configuration or at two
        others near it; the message names the output and says what to do.
    """
    from pydrake.systems.framework import Diagram

    if not isinstance(system, Diagram) or context is None:
        return
    stack = [system]
    while stack:
        diagram = stack.pop()
        for sub in diagram.GetSystems():
            if isinstance(sub, Diagram):
                stack.append(sub)
            elif isinstance(sub, MultibodyOutput_[float]):
                _CheckPoints(sub, context)


def _CheckPoints(output, root_context):
    """:func:`CheckMultibodyOutputs` for one output system."""
    points = [(k, s) for k, s in enumerate(output._spec) if s[0] == "point"]
    if not points:
        return
    plant = output._plant
    try:
        plant_context = plant.GetMyContextFromRoot(root_context)
    except RuntimeError:  # the plant is not in this Diagram: nothing to compare with
        return
    default = plant.CreateDefaultContext()
    same = all(
        np.array_equal(plant_context.get_numeric_parameter(i).get_value(),
                       default.get_numeric_parameter(i).get_value())
        for i in range(plant_context.num_numeric_parameter_groups()))
    if same:
        return
    actual = plant.CreateDefaultContext()
    actual.SetTimeStateAndParametersFrom(plant_context)
    q0 = plant.GetPositions(plant_context)
    rng = np.random.default_rng(0)
    for q in (q0, q0 + 0.1 * rng.standard_normal(q0.size), q0 - 0.1 * rng.standard_normal(q0.size)):
        plant.SetPositions(actual, q)
        plant.SetPositions(default, q)
        for k, (_, index, point, axis) in points:
            frame = plant.get_frame(index)
            p = plant.CalcPointsPositions(actual, frame, point.reshape(3, 1), plant.world_frame())
            p_default = plant.CalcPointsPositions(default, frame, point.reshape(3, 1),
                                                  plant.world_frame())
            moved = float(abs(p[axis, 0] - p_default[axis, 0]))
            if moved > 1e-12 * (1.0 + float(np.abs(p).max())):
                raise ValueError(
                    f"output {k} ({output._outputs[k]!r}) of {output.get_name()!r} is computed "
                    "from the plant's default parameters, but the context's plant parameters "
                    f"move that point by {moved:.3g} m (at q = {np.round(q, 6).tolist()}): the "
                    "output port would not be this plant's point. Give the plant these "
                    "parameters before it is finalized (e.g. in its model file), or use a "
                    "JointOutput")
