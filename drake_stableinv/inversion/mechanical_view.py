"""The mechanical structure of a Drake system: ``M(q) vdot + c(q, v) = B u`` with ``y = h(q)``.

The nonlinear inverses have fast constructions for mechanical systems
(:class:`~drake_stableinv.inversion.reference_dynamics.MechanicalReferenceDynamics` for ``y = C q +
d``, :class:`~drake_stableinv.inversion.normal_form.MechanicalOutputReferenceDynamics` for a
nonlinear ``y = h(q)``) and a fast evaluation (``M`` and ``c`` compiled from ``Expression``).
:func:`MechanicalViewOf` finds that structure in

- a system with the :class:`~drake_stableinv.inversion.mechanical.MechanicalModel` methods (the
  robots of this project): ``B`` from ``InputMatrix()``, the output from ``OutputMatrix()`` or,
  without it, from the output port (``y = h(q)``);
- a ``MultibodyPlant`` (``time_step = 0``), alone or in a ``Diagram`` whose only continuous state is
  the plant's ``[q, v]`` (``n_q = n_v``): ``M(q)`` from ``CalcMassMatrix``, ``c(q, v)`` from
  ``CalcInverseDynamics`` with ``vdot = 0`` and the force elements (gravity, springs, joint
  damping), ``B`` identified from the linearization at the start (``B = M(q0) dvdot/du``: the
  inversion input may reach the actuation through gains), the output from the output port.

A view is used only after it has been checked against the system itself at random states and
inputs near the start (``xdot`` of both agree to ``1e-8``); otherwise the inverses use the
generic constructions.  The plant's massless bodies get a mass of ``1e-30`` kg in its symbolic copy
only (Drake's symbolic multibody algorithms divide by the mass); the check covers that too.
"""


import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.multibody.plant import MultibodyPlant_
from pydrake.multibody.tree import BodyIndex, MultibodyForces_, SpatialInertia_, UnitInertia_
from pydrake.symbolic import Expression, MakeVectorVariable
from pydrake.systems.framework import Diagram_

from drake_stableinv.inversion._effort import ProbeScales
from drake_stableinv.inversion._inputs import FixAllInputsFrom
from drake_stableinv.inversion.mechanical import IsMechanicalModel

__all__ = [
    "MechanicalView",
    "MechanicalViewOf",
    "FindMultibodyPlants",
    "CheckMultibodyPlants",
    "FixMasslessBodies",
    "MultibodyMechanics",
]

_MASSLESS = 1e-30  # [kg] mass of a massless body in the symbolic copy of a plant
_VIEW_TOL = 1e-8  # relative agreement of the view's xdot with the system's


def FindMultibodyPlants(system) -> list:
    """The ``MultibodyPlant`` objects in ``system`` (itself, or inside nested Diagrams).

    Parameters
    ----------
    system : pydrake.systems.framework.System

    Returns
    -------
    list of MultibodyPlant
    """
    if isinstance(system, MultibodyPlant_[float]):
        return [system]
    if isinstance(system, Diagram_[float]):
        out = []
        for sub in system.GetSystems():
            out += FindMultibodyPlants(sub)
        return out
    return []


def CheckMultibodyPlants(system) -> None:
    """Refuse the ``MultibodyPlant`` models the inverses cannot handle, with what to do.

    Parameters
    ----------
    system : pydrake.systems.framework.System

    Raises
    ------
    ValueError
        A discrete plant (``time_step > 0``), or a plant whose state is the system's and whose
        positions are not its velocities (``n_q != n_v``: quaternion floating joints).
    """
    for plant in FindMultibodyPlants(system):
        if (plant.time_step() > 0):
            raise ValueError(
                f"the MultibodyPlant {plant.get_name()!r} is discrete (time_step = "
                f"{plant.time_step():g} s): stable inversion needs a continuous-time model. Build "
                "the plant with time_step=0 (MultibodyPlant(0.0)) for the inverse; the feedforward "
                "u_d can then drive the discrete plant")
        if (plant.num_positions() != plant.num_velocities()
                and plant.num_continuous_states() == system.num_continuous_states()):
            raise ValueError(
                f"the MultibodyPlant {plant.get_name()!r} has n_q = {plant.num_positions()} "
                f"positions but n_v = {plant.num_velocities()} velocities (quaternion floating "
                "joints): the inverses need n_q = n_v. Model the floating base with joints of one "
                "position per velocity (e.g. RpyFloatingJoint, or prismatic and revolute joints)")


def FixMasslessBodies(plant, plant_context, symbolic_plant, symbolic_context):
    """Give every massless body of a symbolic copy of ``plant`` a mass of ``1e-30`` kg (and unit
    inertia ``I``) in ``symbolic_context``: Drake's symbolic multibody algorithms divide by the
    mass.  The float plant and its context are unchanged.

    Parameters
    ----------
    plant : MultibodyPlant
    plant_context : Context
        A context of ``plant`` (the masses).
    symbolic_plant : MultibodyPlant_[Expression]
        ``plant.ToSymbolic()``.
    symbolic_context : Context_[Expression]
        Its context, changed in place.
    """
    E = Expression
    for i in range(1, plant.num_bodies()):
        body = plant.get_body(BodyIndex(i))
        if body.get_mass(plant_context) == 0.0:
            si = SpatialInertia_[Expression](
                E(_MASSLESS), np.array([E(0.0), E(0.0), E(0.0)]),
                UnitInertia_[Expression](E(1.0), E(1.0), E(1.0)))
            symbolic_plant.get_body(BodyIndex(i)).SetSpatialInertiaInBodyFrame(
                symbolic_context, si)


class MultibodyMechanics:
    """``M(q)``, ``c(q, v)`` and ``B`` of a continuous ``MultibodyPlant`` (the MechanicalModel
    methods without ``OutputMatrix``), for float, AutoDiffXd and Expression arguments.

    Parameters
    ----------
    plant : MultibodyPlant
        Continuous (``time_step = 0``), ``n_q = n_v``.
    plant_context : Context
        The plant's context in the system's context (parameters: masses, damping, gravity).
    B : (n_v, m) ndarray
        Generalized force per unit of the inversion input.
    tau_ext : (n_v,) ndarray
        A constant generalized force from the other inputs (subtracted from ``c``).
    """

    def __init__(self, plant, plant_context, B, tau_ext):
        self._plant = plant
        self._float_context = plant.CreateDefaultContext()  # (a subcontext cannot be cloned)
        self._float_context.SetTimeStateAndParametersFrom(plant_context)
        self._B = np.asarray(B, dtype=float)
        self._tau_ext = np.asarray(tau_ext, dtype=float)
        self._nq = plant.num_positions()
        self._scalar = {}
        self._forces = {}
        self._has_tau_ext = bool(np.any(self._tau_ext))

    def _For(self, arrays):
        """``(plant, context, T)`` of the scalar type of ``arrays``."""
        kind = float
        for a in arrays:
            a = np.asarray(a)
            if a.dtype == object and a.size:
                first = a.ravel()[0]
                kind = AutoDiffXd if isinstance(first, AutoDiffXd) else Expression
                break
        if kind is float:
            return self._plant, self._float_context, float
        if kind not in self._scalar:
            plant = (self._plant.ToAutoDiffXd() if kind is AutoDiffXd
                     else self._plant.ToSymbolic())
            ctx = plant.CreateDefaultContext()
            ctx.SetTimeStateAndParametersFrom(self._float_context)
            if kind is Expression:
                self._FixMassless(plant, ctx)
            self._scalar[kind] = (plant, ctx)
        plant, ctx = self._scalar[kind]
        return plant, ctx, kind

    def _FixMassless(self, plant, ctx):
        """Give the massless bodies of the symbolic copy a tiny mass (module docstring)."""
        FixMasslessBodies(self._plant, self._float_context, plant, ctx)

    def num_positions(self):
        """``n_q``."""
        return self._nq

    def MassMatrix(self, q):
        """``M(q)`` ``(n_q, n_q)`` from ``CalcMassMatrix``.

        Parameters
        ----------
        q : (n_q,) ndarray
            Positions [rad, m] (float, AutoDiffXd or Expression).

        Returns
        -------
        (n_q, n_q) ndarray
            Of the scalar type of ``q``.
        """
        plant, ctx, _ = self._For([q])
        plant.SetPositions(ctx, np.asarray(q).reshape(-1))
        return plant.CalcMassMatrix(ctx)

    def BiasTerm(self, q, v):
        """``c(q, v)`` ``(n_q,)``: ``C(q, v) v`` minus the force elements' generalized forces
        (gravity, springs, joint damping) minus the constant ``tau_ext``.

        Parameters
        ----------
        q, v : (n_q,) ndarray
            Positions and velocities (float, AutoDiffXd or Expression).

        Returns
        -------
        (n_q,) ndarray
            [N m, N], of the scalar type of the arguments.
        """
        plant, ctx, T = self._For([q, v])
        plant.SetPositions(ctx, np.asarray(q).reshape(-1))
        plant.SetVelocities(ctx, np.asarray(v).reshape(-1))
        if T not in self._forces:  # per scalar type, reused (overwritten by each call)
            zero = np.zeros(self._nq) if T is float else np.array([T(0.0)] * self._nq)
            self._forces[T] = (MultibodyForces_[T](plant), zero)
        forces, zero = self._forces[T]
        plant.CalcForceElementsContribution(ctx, forces)  # sets the forces (zeroes them first)
        c = plant.CalcInverseDynamics(ctx, zero, forces)
        if self._has_tau_ext:
            c = c - self._tau_ext
        return c

    def InputMatrix(self):
        """``B`` ``(n_q, m)``."""
        return self._B


class MechanicalView:
    """``M(q) vdot + c(q, v) = B u`` and ``y = h(q)`` of a system (the MechanicalModel methods).

    Parameters
    ----------
    model : object
        Provides ``num_positions()``, ``MassMatrix(q)``, ``BiasTerm(q, v)`` (float, AutoDiffXd and,
        for the symbolic fast path, Expression arguments).
    B : (n_q, m) array_like
        Constant input matrix.
    kind : {"model", "multibody"}
        Where the equations come from.
    C, d : (m, n_q), (m,) ndarray, optional
        A linear output ``y = C q + d``.
    h : (m,) ndarray of Expression, optional
        A nonlinear output ``y = h(q)`` (instead of ``C``, ``d``).
    q_vars : (n_q,) ndarray of Variable, optional
        The variables of ``h``.

    Attributes
    ----------
    model : object
        Provides ``num_positions``, ``MassMatrix``, ``BiasTerm`` (the system itself for a
        MechanicalModel, else a :class:`MultibodyMechanics`).
    linear_output : bool
        ``y = C q + d`` (then ``OutputMatrix()`` and ``OutputOffset()``), else ``y = h(q)``
        (``output_expressions`` of the variables ``output_variables``).
    kind : str
        ``"model"`` (the system's own methods) or ``"multibody"``.
    """

    def __init__(self, model, B, kind, C=None, d=None, h=None, q_vars=None):
        self.model = model
        self.kind = kind
        self._B = np.asarray(B, dtype=float)
        self.linear_output = C is not None
        self._C = C
        self._d = d
        self.output_expressions = h
        self.output_variables = q_vars

    def num_positions(self):
        """``n_q``."""
        return int(self.model.num_positions())

    def MassMatrix(self, q):
        """``M(q)`` of the model.

        Parameters
        ----------
        q : (n_q,) ndarray
            Positions.

        Returns
        -------
        (n_q, n_q) ndarray
        """
        return self.model.MassMatrix(q)

    def BiasTerm(self, q, v):
        """``c(q, v)`` of the model.

        Parameters
        ----------
        q, v : (n_q,) ndarray
            Positions and velocities.

        Returns
        -------
        (n_q,) ndarray
        """
        return self.model.BiasTerm(q, v)

    def InputMatrix(self):
        """``B`` ``(n_q, m)``."""
        return self._B

    def OutputMatrix(self):
        """``C`` ``(m, n_q)`` of a linear output (``ValueError`` for a nonlinear one)."""
        if not self.linear_output:
            raise ValueError("the output is nonlinear in q: it has no OutputMatrix")
        return self._C

    def OutputOffset(self):
        """``d`` ``(m,)`` of a linear output ``y = C q + d``."""
        return self._d




def MechanicalViewOf(system, context, u_port, y_port, lin):
    """The mechanical structure of ``system`` (module docstring), or None.

    Parameters
    ----------
    system : System
    context : Context or None
        The start (parameters, other inputs).
    u_port, y_port : InputPort, OutputPort
    lin : Linearization
        At the start (``B`` of a MultibodyPlant is identified from it).

    Returns
    -------
    MechanicalView or None
        Cached per system and start values.
    """
    from drake_stableinv.inversion._reuse import _PerObject
    from drake_stableinv.inversion.evaluation import DrakeEvaluator, _ContextKey

    evaluator = DrakeEvaluator(system, context, u_port, y_port)
    key = (u_port.get_index(), y_port.get_index(), _ContextKey(system, evaluator.context),
           lin.x0.tobytes(), lin.u0.tobytes())
    return _PerObject(system, ("view", *key), lambda: _MakeView(system, evaluator, lin))


def _MakeView(system, evaluator, lin):
    """The view of :func:`MechanicalViewOf`, checked, or None."""
    n = lin.x0.size
    if IsMechanicalModel(system):
        nq = int(system.num_positions())
        if 2 * nq != n:
            return None
        C = np.asarray(system.OutputMatrix(), dtype=float)
        return MechanicalView(system, system.InputMatrix(), "model", C=C, d=np.zeros(C.shape[0]))
    if all(callable(getattr(system, name, None))
           for name in ("num_positions", "MassMatrix", "BiasTerm", "InputMatrix")):
        model, B, kind = system, np.asarray(system.InputMatrix(), dtype=float), "model"
        if 2 * int(model.num_positions()) != n:
            return None
    else:
        found = _MultibodyModel(system, evaluator, lin)
        if found is None:
            return None
        model, B = found
        kind = "multibody"
    nq = n // 2
    if not _AgreesWithSystem(model, B, evaluator, lin):
        return None
    out = _Output(system, evaluator, lin, nq)
    if out is None:
        return None
    if out[0] == "linear":
        return MechanicalView(model, B, kind, C=out[1], d=out[2])
    return MechanicalView(model, B, kind, h=out[1], q_vars=out[2])


def _MultibodyModel(system, evaluator, lin):
    """``(MultibodyMechanics, B)`` of the plant whose state is the system's, or None."""
    plants = [p for p in FindMultibodyPlants(system)
              if p.num_continuous_states() == system.num_continuous_states()]
    if len(plants) != 1:
        return None
    plant = plants[0]
    nq = plant.num_positions()
    if (plant.time_step() > 0) or nq != plant.num_velocities() or 2 * nq != lin.x0.size:
        return None
    ctx = evaluator.context
    pc = ctx if plant is system else plant.GetMyContextFromRoot(ctx)
    # the system's state is the plant's
    probe = lin.x0 + np.arange(1, lin.x0.size + 1) * 1e-3
    saved = ctx.get_continuous_state_vector().CopyToVector()
    ctx.SetContinuousState(probe)
    same = np.array_equal(plant.GetPositionsAndVelocities(pc), probe)
    ctx.SetContinuousState(saved)
    if not same:
        return None
    G = lin.B
    if np.abs(G[:nq]).max(initial=0.0) > 1e-12 * (1.0 + np.abs(G).max()):
        return None  # the input reaches the positions' rates directly: not a mechanical input
    plain = MultibodyMechanics(plant, pc, np.zeros((nq, G.shape[1])), np.zeros(nq))
    q0, v0 = lin.x0[:nq], lin.x0[nq:]
    M0 = np.asarray(plain.MassMatrix(q0), dtype=float)
    B = M0 @ G[nq:]
    # generalized force of the other inputs at the start: M a0 + c - B u0
    a0 = lin.f0[nq:]
    tau_ext = M0 @ a0 + np.asarray(plain.BiasTerm(q0, v0), dtype=float) - B @ lin.u0
    scale = 1.0 + np.abs(M0 @ a0).max() + np.abs(B @ lin.u0).max(initial=0.0)
    if np.abs(tau_ext).max() <= 1e-12 * scale:
        tau_ext = np.zeros(nq)
    return MultibodyMechanics(plant, pc, B, tau_ext), B


def _AgreesWithSystem(model, B, evaluator, lin):
    """Whether ``[v; M^-1 (B u - c)]`` equals the system's ``xdot`` near the start."""
    n, m = lin.x0.size, lin.u0.size
    nq = n // 2
    rng = np.random.default_rng(7)
    x = lin.x0[:, None] + 0.1 * rng.standard_normal((n, 3)) * (1.0 + np.abs(lin.x0))[:, None]
    s = ProbeScales(evaluator.system, evaluator._u_port, lin.u0)  # inside the effort limits
    u = lin.u0[:, None] + s[:, None] * rng.standard_normal((m, 3))
    try:
        ref = evaluator.PerSampleDerivatives(x, u)
        for k in range(3):
            q, v = x[:nq, k], x[nq:, k]
            M = np.asarray(model.MassMatrix(q), dtype=float)
            c = np.asarray(model.BiasTerm(q, v), dtype=float).reshape(nq)
            a = np.linalg.solve(M, B @ u[:, k] - c)
            err = max(np.abs(ref[:nq, k] - v).max(), np.abs(ref[nq:, k] - a).max())
            if not err <= _VIEW_TOL * (1.0 + np.abs(ref[:, k]).max()):
                return False
    except (RuntimeError, ValueError, TypeError, np.linalg.LinAlgError):
        return False
    return True


def _Output(system, evaluator, lin, nq):
    """``("linear", C, d)`` when ``y = C q + d`` exactly at random states, ``("nonlinear", h,
    q_vars)`` with ``h`` symbolic in ``q`` only, or None (the output depends on ``v`` or does not
    convert to Expression)."""
    C = lin.C
    y_scale = 1.0 + np.abs(lin.y0).max()
    if np.abs(C[:, nq:]).max(initial=0.0) <= 1e-14 * (1.0 + np.abs(C).max()):
        rng = np.random.default_rng(11)
        x = lin.x0[:, None] + 0.3 * rng.standard_normal((lin.x0.size, 3)) * (
            1.0 + np.abs(lin.x0))[:, None]
        u = np.repeat(lin.u0[:, None], 3, axis=1)
        try:
            y = evaluator.Output(x, u)
            pred = lin.y0[:, None] + C @ (x - lin.x0[:, None])
            if np.abs(y - pred).max() <= 1e-11 * (y_scale + np.abs(y).max()):
                Cq = C[:, :nq].copy()
                return "linear", Cq, lin.y0 - Cq @ lin.x0[:nq]
        except (RuntimeError, ValueError, TypeError):
            return None
    h = _SymbolicOutput(system, evaluator, lin, nq)
    if h is None:
        return None
    return ("nonlinear",) + h


def _SymbolicOutput(system, evaluator, lin, nq):
    """``(h, q)``: the output as Expressions of the positions ``q`` (None if it depends on the
    velocities or the input, or does not convert)."""
    from drake_stableinv.inversion.codegen import _AsExpressions

    try:
        sym = system.ToSymbolic()
        ctx = sym.CreateDefaultContext()
        FixAllInputsFrom(system, evaluator.context, sym, ctx)
        ctx.SetTimeStateAndParametersFrom(evaluator.context)
        q = MakeVectorVariable(nq, "q")
        v = MakeVectorVariable(nq, "v")
        ctx.SetContinuousState(_AsExpressions(np.concatenate([q, v])))
        m = lin.u0.size
        u = MakeVectorVariable(m, "u")
        port = sym.get_input_port(evaluator._u_port.get_index())
        port.FixValue(ctx, _AsExpressions(u))
        with np.errstate(all="ignore"):
            y_port = sym.get_output_port(evaluator._y_index)
            h = _AsExpressions(y_port.Eval(ctx))
    except (RuntimeError, ValueError, TypeError):
        return None
    ids = {var.get_id() for var in q}
    for e in h:
        if any(var.get_id() not in ids for var in e.GetVariables()):
            return None
    if h.size != lin.y0.size:
        return None
    return h, q
