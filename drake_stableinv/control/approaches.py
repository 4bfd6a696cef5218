"""The two equivalent tracking control systems of thesis Sec. 4.1 (Fig. 4.1), for any plant and any
static feedback ``gamma``: gains (:class:`PdGains`, a matrix ``K``) or a Drake system.

With a stabilizing feedback ``u = gamma(x) + nu`` the stabilized system is (4.1)-(4.2)

    xdot = f(x) + g(x) gamma(x) + g(x) nu,      y = h(x),

which has the same relative degree, normal form, zero dynamics and reference dynamics as the plant,
so ``(x_d, u_d)`` is the stable inverse of the plant if and only if ``(x_d, nu_d)`` is that of the
stabilized system, with ``nu_d = u_d - gamma(x_d)`` (4.3).

- **Approach I**: the stabilized system is inverted (:func:`ComputeApproachIInverse`) and driven by
  its own nominal input, ``u = nu_d + gamma(x)`` (:func:`MakeApproachIDiagram`).
- **Approach II** (4.4): the plant is inverted and the controller is feedforward plus feedback,
  ``u = u_d + gamma(x) - gamma(x_d)`` with ``u_d`` and ``x_d`` from ``TrajectorySource`` s
  (:func:`MakeApproachIIDiagram`).

Both loops have the same closed-loop dynamics.  Either diagram optionally adds the robust term
``nu_0`` of (4.31)-(4.32) (a :class:`drake_stableinv.control.robust.RobustTerm`, fed by ``x`` and
``x_d``) and a matched uncertainty ``g(x) Delta(x, t)`` of (4.29) (a system whose output ``Delta``
is added to the plant's input: :class:`drake_stableinv.control.robust.MatchedUncertainty`).

The feedback ``gamma`` is a *static* Drake system with one input (the plant's full state ``x``) and
one output (``u``-sized): for gains, the PD law on measured coordinates
``gamma(x) = -Kp S q - Kd S v`` as a ``MatrixGain`` (:func:`PdFeedback`; scalar-convertible,
linearizable).  Drake's ``PidController`` computes the same ``gamma(x) - gamma(x_d)`` but always
carries an integrator state (even with ``ki = 0``), whose eigenvalue at zero would make the
stabilized system's zero dynamics non-hyperbolic (Assumption 3) and so not invertible for
Approach I; a static gain is its equivalent here.  A nonlinear ``gamma`` (any ``LeafSystem``)
works too; it must support ``Clone()`` (scalar conversion, e.g. a ``TemplateSystem``) or be given
as a factory returning a fresh instance, because the diagrams need several copies.
"""

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, System
from pydrake.systems.primitives import (
    Adder,
    Demultiplexer,
    LinearSystem,
    LogVectorOutput,
    MatrixGain,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.inversion.analysis import SelectPorts
from drake_stableinv.inversion.api import ComputeStableInverse
from drake_stableinv.inversion.result import StableInverseResult

__all__ = [
    "PdGains",
    "TrackingDiagram",
    "PdFeedback",
    "EvalFeedback",
    "CloneSystem",
    "MakeStabilizedPlant",
    "ComputeApproachIInverse",
    "MakeApproachIDiagram",
    "MakeApproachIIDiagram",
    "MakeLinearPlant",
]


@dataclass(frozen=True)
class PdGains:
    """A PD law on measured coordinates ``z = S q`` of a mechanical state ``x = [q, v]``.

    ``gamma(x) = -Kp S q - Kd S v = -K x`` with ``K = [Kp S, Kd S]``.

    Parameters
    ----------
    S : (k, n_q) ndarray
        Selection of the measured coordinates (e.g. joint angles, or ``theta_r - theta_p``).
    Kp, Kd : (n_u, k) ndarray
        Proportional [N m / rad] and derivative [N m s / rad] gains.
    """

    S: np.ndarray
    Kp: np.ndarray
    Kd: np.ndarray

    def StateGain(self) -> np.ndarray:
        """``K = [Kp S, Kd S]`` such that ``gamma(x) = -K x``, shape ``(n_u, 2 n_q)``."""
        S = np.atleast_2d(np.asarray(self.S, dtype=float))
        Kp = np.atleast_2d(np.asarray(self.Kp, dtype=float))
        Kd = np.atleast_2d(np.asarray(self.Kd, dtype=float))
        if Kp.shape != Kd.shape or Kp.shape[1] != S.shape[0]:
            raise ValueError(
                f"gains: Kp {Kp.shape} and Kd {Kd.shape} must both be (n_u, {S.shape[0]})"
            )
        return np.hstack([Kp @ S, Kd @ S])


@dataclass
class TrackingDiagram:
    """A built tracking diagram and its loggers.

    Attributes
    ----------
    diagram : Diagram
        The closed loop, with the plant as subsystem ``plant`` and the exported output ``y``.
    loggers : dict
        ``"y"``, ``"x"`` and ``"u"`` ``VectorLogSink`` s (and ``"nu0"``, ``"delta"`` when used).
    K : (n_u, n_x) ndarray or None
        State-feedback gain of a linear ``gamma(x) = -K x`` (``None`` for a nonlinear one).
    """

    diagram: object
    loggers: dict
    K: np.ndarray | None


# --------------------------------------------------------------------------------------------
# the feedback gamma
# --------------------------------------------------------------------------------------------


def PdFeedback(gains) -> MatrixGain:
    """``gamma(x) = -K x`` as a Drake ``MatrixGain`` named ``"gamma"``.

    Parameters
    ----------
    gains : PdGains or (m, n) array_like
        A PD law on measured coordinates (``K = [Kp S, Kd S]``), or the state gain ``K``.

    Returns
    -------
    MatrixGain
        Input: the plant's state ``x`` ``(n,)``; output ``gamma(x)`` ``(m,)``.
    """
    K = _FeedbackGain(gains)
    if K is None:
        raise ValueError("PdFeedback: gains must be PdGains or a matrix K")
    system = MatrixGain(-K)
    system.set_name("gamma")
    return system


def _FeedbackGain(feedback) -> np.ndarray | None:
    """The gain ``K`` of ``gamma(x) = -K x`` for ``PdGains`` or a finite matrix; ``None`` for a
    system or a factory."""
    if isinstance(feedback, PdGains):
        return feedback.StateGain()
    if isinstance(feedback, System) or callable(feedback):
        return None
    K = np.atleast_2d(np.asarray(feedback, dtype=float))
    if K.ndim != 2 or not np.all(np.isfinite(K)):
        raise ValueError("feedback: a gain K must be a finite (m, n) matrix")
    return K


def _FeedbackFactory(feedback, num_states: int, num_inputs: int) -> Callable[[], System]:
    """A factory ``make() -> System`` of fresh, validated instances of ``gamma`` (static, one
    ``(num_states,)`` input, one ``(num_inputs,)`` output; raises ValueError otherwise)."""
    K = _FeedbackGain(feedback)
    if K is not None:
        if K.shape != (num_inputs, num_states):
            raise ValueError(
                f"feedback: the state gain must be ({num_inputs}, {num_states}), got {K.shape}")

        def make_gain():
            return PdFeedback(K)

        return make_gain
    if isinstance(feedback, System):
        template = feedback

        def make():
            # the given instance itself is never wired into a diagram
            return CloneSystem(template, "feedback")
    elif callable(feedback):
        make = feedback
    else:  # pragma: no cover - _FeedbackGain handles the remaining types
        raise ValueError(f"feedback: unsupported type {type(feedback).__name__}")

    def make_checked():
        system = make()
        if not isinstance(system, System):
            raise ValueError(f"feedback: the factory returned {type(system).__name__}, not a System")
        if system.num_input_ports() != 1 or system.num_output_ports() != 1:
            raise ValueError(
                "feedback: gamma must have exactly one input (the plant's state) and one output, "
                f"got {system.num_input_ports()} inputs and {system.num_output_ports()} outputs")
        if system.get_input_port(0).size() != num_states:
            raise ValueError(f"feedback: gamma's input must have the state size {num_states}, got "
                             f"{system.get_input_port(0).size()}")
        if system.get_output_port(0).size() != num_inputs:
            raise ValueError(f"feedback: gamma's output must have the input size {num_inputs}, "
                             f"got {system.get_output_port(0).size()}")
        ctx = system.CreateDefaultContext()
        if ctx.num_total_states() != 0:
            raise ValueError("feedback: gamma must be static (no state): gamma(x) of Sec. 4.1")
        return system

    return make_checked


def CloneSystem(system, what: str = "system") -> System:
    """A new instance of ``system`` with the same ports and parameters.

    By scalar conversion to AutoDiffXd and back (Python ``TemplateSystem`` s keep their port names
    and parameters this way; pydrake's ``Clone()`` of a Python system returns a wrapper whose
    ports are renamed ``wrapped_*``), else ``Clone()``.

    Parameters
    ----------
    system : System
    what : str
        What the system is, for the error message.

    Returns
    -------
    System

    Raises
    ------
    ValueError
        The system supports neither.
    """
    try:
        return system.ToAutoDiffXd().ToScalarType[float]()
    except (RuntimeError, TypeError):
        pass
    try:
        clone = system.Clone()
    except (RuntimeError, TypeError) as err:
        raise ValueError(
            f"{what}: the system {system.get_name()!r} cannot be copied ({err}); make it "
            "scalar-convertible (a TemplateSystem) or pass a factory returning new instances"
        ) from err
    names = [clone.get_output_port(i).get_name() for i in range(clone.num_output_ports())]
    if names != [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]:
        raise ValueError(f"{what}: the system {system.get_name()!r} cannot be copied with its port "
                         "names; make it scalar-convertible (a TemplateSystem)")
    return clone


def EvalFeedback(feedback, x) -> np.ndarray:
    """``gamma(x)`` at the columns of ``x``.

    Parameters
    ----------
    feedback : System, PdGains or (m, n) array_like
    x : (n,) or (n, N) array_like
        States.

    Returns
    -------
    (m,) or (m, N) ndarray
    """
    x = np.asarray(x, dtype=float)
    cols = np.atleast_2d(x.T).T if x.ndim == 1 else x
    K = _FeedbackGain(feedback)
    if K is not None:
        out = -K @ cols
    else:
        system = feedback if isinstance(feedback, System) else feedback()
        ctx = system.CreateDefaultContext()
        port_in, port_out = system.get_input_port(0), system.get_output_port(0)
        fixed = port_in.FixValue(ctx, cols[:, 0])
        out = np.empty((port_out.size(), cols.shape[1]))
        for k in range(cols.shape[1]):
            fixed.GetMutableData().set_value(cols[:, k])
            out[:, k] = port_out.Eval(ctx)
    return out[:, 0] if x.ndim == 1 else out


def _Ports(plant, input_port, output_port, state_port):
    """The plant's input, output and full-state output ports (ValueError without the last)."""
    u_port, y_port = SelectPorts(plant, input_port, output_port)
    if not plant.HasOutputPort(state_port):
        raise ValueError(f"the plant has no full-state output port {state_port!r}")
    x_port = plant.GetOutputPort(state_port)
    return u_port, y_port, x_port


# --------------------------------------------------------------------------------------------
# Approach I
# --------------------------------------------------------------------------------------------


def MakeStabilizedPlant(plant, feedback, *, input_port=None, output_port=None,
                        state_port: str = "state") -> Diagram:
    """The stabilized system (4.1)-(4.2): ``u = gamma(x) + nu`` around a *clone* of ``plant``.

    Parameters
    ----------
    plant : System
        Plant with input ``u``, output ``y`` and full-state output ``state_port``; it must support
        ``Clone()`` (the given instance stays free for other diagrams).
    feedback : PdGains, (m, n) array_like, System or callable
        ``gamma`` (see :func:`MakeApproachIIDiagram`).
    input_port, output_port : int, str or None
        As :func:`drake_stableinv.inversion.analysis.SelectPorts`.
    state_port : str

    Returns
    -------
    Diagram
        Named ``"stabilized_plant"``, subsystems ``plant``, ``gamma``, ``u`` (``Adder``); exported
        input ``nu`` ``(m,)``, outputs ``y`` and ``state``.  Its continuous state is the plant's.
    """
    u_port, y_port, x_port = _Ports(plant, input_port, output_port, state_port)
    make_gamma = _FeedbackFactory(feedback, x_port.size(), u_port.size())
    clone = CloneSystem(plant, "plant")
    u_port = clone.get_input_port(u_port.get_index())
    y_port = clone.get_output_port(y_port.get_index())
    x_port = clone.GetOutputPort(state_port)
    builder = DiagramBuilder()
    clone = builder.AddNamedSystem("plant", clone)
    gamma = builder.AddNamedSystem("gamma", make_gamma())
    add = builder.AddNamedSystem("u", Adder(2, u_port.size()))
    builder.Connect(x_port, gamma.get_input_port(0))
    builder.Connect(gamma.get_output_port(0), add.get_input_port(1))
    builder.Connect(add.get_output_port(), u_port)
    builder.ExportInput(add.get_input_port(0), "nu")
    builder.ExportOutput(y_port, "y")
    builder.ExportOutput(x_port, "state")
    diagram = builder.Build()
    diagram.set_name("stabilized_plant")
    return diagram


def ComputeApproachIInverse(plant, feedback, y_d, *, context=None, method: str = "linear",
                            input_port=None, output_port=None, state_port: str = "state",
                            **options) -> StableInverseResult:
    """Stable inverse ``(x_d, nu_d)`` of the stabilized system (4.1)-(4.2) (Approach I).

    Parameters
    ----------
    plant : System
        The plant (not modified; cloned into the stabilized system).
    feedback : PdGains, (m, n) array_like, System or callable
        ``gamma`` (see :func:`MakeApproachIIDiagram`).
    y_d : Reference or pydrake Trajectory
        Rest-to-rest reference output.
    context : Context of ``plant``, optional
        The start equilibrium (state and the plant's input ``u_eq``); the stabilized system rests
        there with ``nu_eq = u_eq - gamma(x_eq)``.  Default: zero state and input.
    method : {"linear", "auto", "sweep", "min_energy"}
        ``"linear"``: :func:`~drake_stableinv.ComputeStableInverse` of the stabilized *diagram*
        (its linearization is ``A - B K``).  ``"min_energy"``: the plant with the method's
        pre-stabilizing ``feedback`` option (which makes it minimize ``|nu|``, Sec. 3.2), returning
        ``nu_d``.  Other methods (``"sweep"``, ``"auto"``): the reference dynamics of the plant and
        of the stabilized plant are the same (Sec. 4.1), so the plant's ``(x_d, u_d)`` is computed
        and ``nu_d = u_d - gamma(x_d)`` (4.3) is built on the knots of ``u_d`` with the exact knot
        derivatives ``u_d' - J_gamma x_d'`` (central differences along ``x_d'`` for a nonlinear
        ``gamma``) -- what the sweep's own ``feedback`` option does, without its per-sample
        finite-difference Jacobians of ``gamma``.
    input_port, output_port, state_port
        Ports of the plant.
    **options
        Passed to :func:`~drake_stableinv.ComputeStableInverse`.

    Returns
    -------
    StableInverseResult
        ``u_d`` is ``nu_d`` (the input of the stabilized system), ``u_samples`` its samples;
        ``info["approach"] == "I"``, ``info["plant_u_d"]`` the plant's ``u_d`` (nonlinear methods;
        ``None`` for ``"linear"``), ``info["nu_d"]`` is ``u_d``.
    """
    u_port, y_port, x_port = _Ports(plant, input_port, output_port, state_port)
    n, m = x_port.size(), u_port.size()
    make_gamma = _FeedbackFactory(feedback, n, m)
    if context is None:
        context = plant.CreateDefaultContext()
        u_port.FixValue(context, np.zeros(m))
    x_eq = context.get_continuous_state_vector().CopyToVector()
    u_eq = np.asarray(u_port.Eval(context), dtype=float) if u_port.HasValue(context) else np.zeros(m)
    if method == "linear":
        stabilized = MakeStabilizedPlant(plant, feedback, input_port=u_port.get_index(),
                                         output_port=y_port.get_index(), state_port=state_port)
        ctx = stabilized.CreateDefaultContext()
        stabilized.GetSubsystemByName("plant").GetMyMutableContextFromRoot(ctx) \
            .SetContinuousState(x_eq)
        gamma_eq = EvalFeedback(make_gamma(), x_eq)
        stabilized.GetInputPort("nu").FixValue(ctx, u_eq - gamma_eq)
        result = ComputeStableInverse(stabilized, y_d, context=ctx, input_port_index="nu",
                                      output_port_index="y", method="linear", **options)
        result.info["plant_u_d"] = None
        result.info["nu_d"] = result.u_d
    elif method == "min_energy":
        # the pre-stabilizing feedback changes the minimum-energy objective (|nu| instead of |u|)
        gamma_system = make_gamma()
        K = _FeedbackGain(feedback)

        def gamma(x):
            return -K @ x if K is not None else EvalFeedback(gamma_system, x)

        result = ComputeStableInverse(plant, y_d, context=context,
                                      input_port_index=u_port.get_index(),
                                      output_port_index=y_port.get_index(), method=method,
                                      feedback=gamma, **options)
        result = _WithNu(result, result.info["nu_d"], gamma_system, K)
    else:
        # same reference dynamics (Sec. 4.1): the plant's (x_d, u_d), then nu_d = u_d - gamma(x_d)
        result = ComputeStableInverse(plant, y_d, context=context,
                                      input_port_index=u_port.get_index(),
                                      output_port_index=y_port.get_index(), method=method,
                                      **options)
        gamma_system, K = make_gamma(), _FeedbackGain(feedback)
        result = _WithNu(result, _NuTrajectory(result, gamma_system, K), gamma_system, K)
    result.info["approach"] = "I"
    return result


def _WithNu(result, nu_d, gamma_system, K):
    """The plant's inverse with ``nu_d`` as its input (the plant's ``u_d`` kept in ``info``)."""
    gam = -K @ result.x_samples if K is not None else EvalFeedback(gamma_system, result.x_samples)
    info = dict(result.info)
    info["plant_u_d"] = result.u_d
    info["nu_d"] = nu_d
    return dataclasses.replace(result, u_d=nu_d, u_samples=result.u_samples - gam, info=info)


def _GammaRate(gamma_system, K, x, xdot):
    """``d/dt gamma(x(t)) = J_gamma(x) xdot`` at the columns of ``x`` and ``xdot``."""
    # exact for a gain, else central differences along xdot (relative step 1e-7)
    if K is not None:
        return -K @ xdot
    speed = np.linalg.norm(xdot, axis=0)
    h = np.where(speed > 0, 1e-7 * (1.0 + np.linalg.norm(x, axis=0)) / np.maximum(speed, 1e-300),
                 0.0)
    plus = EvalFeedback(gamma_system, x + h * xdot)
    minus = EvalFeedback(gamma_system, x - h * xdot)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = (plus - minus) / (2.0 * h)
    rate[:, speed == 0] = 0.0
    return rate


def _NuTrajectory(result, gamma_system, K) -> PiecewisePolynomial:
    """``nu_d = u_d - gamma(x_d)`` (4.3), cubic Hermite on the knots of ``u_d``."""
    # the knot derivatives are exact, u_d' - J_gamma(x_d) x_d', one-sided at the reference's
    # breaks (where the derivatives of u_d and x_d may jump)
    u, x = result.u_d, result.x_d
    knots = np.asarray(u.get_segment_times())
    cuts = [0, knots.size - 1]
    for b in np.asarray(result.reference.breaks(), dtype=float):
        k = int(np.argmin(np.abs(knots - b)))
        if abs(knots[k] - b) <= 1e-12 * max(1.0, abs(b)) and 0 < k < knots.size - 1:
            cuts.append(k)
    cuts = sorted(set(cuts))
    du, dx = u.derivative(1), x.derivative(1)
    pieces = []
    for ia, ib in zip(cuts[:-1], cuts[1:], strict=True):
        t = knots[ia:ib + 1]
        xv = x.vector_values(t)
        udot, xdot = du.vector_values(t), dx.vector_values(t)
        # left-sided derivatives at the piece's last knot: its own last segment
        udot[:, -1] = u.slice(ib - 1, 1).EvalDerivative(t[-1], 1)[:, 0]
        xdot[:, -1] = x.slice(ib - 1, 1).EvalDerivative(t[-1], 1)[:, 0]
        gam = -K @ xv if K is not None else EvalFeedback(gamma_system, xv)
        nu = u.vector_values(t) - gam
        nudot = udot - _GammaRate(gamma_system, K, xv, xdot)
        pieces.append(PiecewisePolynomial.CubicHermite(t, nu, nudot))
    for piece in pieces[1:]:
        pieces[0].ConcatenateInTime(piece)
    return pieces[0]


def _Sources(builder, inverse, names):
    """``TrajectorySource`` s of ``u_d`` (as ``"u_d"`` or ``"nu_d"``) and ``x_d``, by name."""
    out = {}
    for name in names:
        traj = inverse.u_d if name in ("u_d", "nu_d") else inverse.x_d
        out[name] = builder.AddNamedSystem(name, TrajectorySource(traj))
    return out


def _AddRobustAndUncertainty(builder, robust, uncertainty, x_port, x_d_port, m):
    """Add the optional robust term and uncertainty: ``(nu0 or None, uncertainty or None)``."""
    nu0 = None
    if robust is not None:
        if robust.get_output_port(0).size() != m:
            raise ValueError(f"robust: nu_0 must have the input size {m}, got "
                             f"{robust.get_output_port(0).size()}")
        nu0 = builder.AddNamedSystem("nu0", robust)
        builder.Connect(x_port, nu0.GetInputPort("x"))
        builder.Connect(x_d_port, nu0.GetInputPort("x_d"))
    delta = None
    if uncertainty is not None:
        if uncertainty.GetOutputPort("delta").size() != m:
            raise ValueError(f"uncertainty: Delta must have the input size {m}")
        delta = builder.AddNamedSystem("uncertainty", uncertainty)
        builder.Connect(x_port, delta.GetInputPort("x"))
    return nu0, delta


def _Finish(builder, command, delta, u_port, y_port, x_port, nu0, name, log_period, K):
    """Connect ``command (+ Delta)`` to the plant, export ``y``, add loggers, build."""
    m = u_port.size()
    if delta is not None:
        builder.Connect(command, delta.GetInputPort("u"))
        total = builder.AddNamedSystem("plant_input", Adder(2, m))
        builder.Connect(command, total.get_input_port(0))
        builder.Connect(delta.GetOutputPort("delta"), total.get_input_port(1))
        builder.Connect(total.get_output_port(), u_port)
    else:
        builder.Connect(command, u_port)
    builder.ExportOutput(y_port, "y")
    loggers = {
        "y": LogVectorOutput(y_port, builder, log_period),
        "x": LogVectorOutput(x_port, builder, log_period),
        "u": LogVectorOutput(command, builder, log_period),
    }
    if nu0 is not None:
        loggers["nu0"] = LogVectorOutput(nu0.get_output_port(0), builder, log_period)
    if delta is not None:
        loggers["delta"] = LogVectorOutput(delta.GetOutputPort("delta"), builder, log_period)
    diagram = builder.Build()
    diagram.set_name(name)
    return TrackingDiagram(diagram, loggers, K)


def MakeApproachIDiagram(plant, feedback, inverse: StableInverseResult, *, robust=None,
                         uncertainty=None, input_port=None, output_port=None,
                         state_port: str = "state", log_period: float = 1e-3) -> TrackingDiagram:
    """Approach I (Fig. 4.1): the stabilized plant ``u = gamma(x) + nu`` driven by
    ``nu = nu_d (+ nu_0)`` (4.31).

    Parameters
    ----------
    plant : System
        The plant (wired into the diagram as subsystem ``plant``).
    feedback : PdGains, (m, n) array_like, System or callable
        The same ``gamma`` the inverse was computed with (see :func:`MakeApproachIIDiagram`).
    inverse : StableInverseResult
        From :func:`ComputeApproachIInverse` (its ``u_d`` is ``nu_d``).
    robust, uncertainty, input_port, output_port, state_port, log_period
        As :func:`MakeApproachIIDiagram` (``nu_0`` is added to ``nu_d``).

    Returns
    -------
    TrackingDiagram
        Subsystems ``plant``, ``nu_d``, ``gamma``, ``u`` (the commanded ``nu_d + gamma(x)
        (+ nu_0)``), and ``x_d``, ``nu0``, ``uncertainty``, ``plant_input`` when used.  Exported
        output ``y``; loggers ``y``, ``x``, ``u`` (commanded input), ``nu0``, ``delta``.
        ``K`` is the state gain for a linear ``gamma``, else ``None``.
    """
    if not isinstance(inverse, StableInverseResult) or inverse.info.get("approach") != "I":
        raise ValueError("MakeApproachIDiagram needs the inverse of the stabilized system "
                         "(ComputeApproachIInverse), whose nominal input is nu_d")
    u_port, y_port, x_port = _Ports(plant, input_port, output_port, state_port)
    n, m = x_port.size(), u_port.size()
    make_gamma = _FeedbackFactory(feedback, n, m)
    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    names = ["nu_d", "x_d"] if robust is not None else ["nu_d"]
    src = _Sources(builder, inverse, names)
    gamma = builder.AddNamedSystem("gamma", make_gamma())
    builder.Connect(x_port, gamma.get_input_port(0))
    nu0, delta = _AddRobustAndUncertainty(
        builder, robust, uncertainty, x_port, src["x_d"].get_output_port() if robust else None, m)
    add = builder.AddNamedSystem("u", Adder(3 if nu0 is not None else 2, m))
    builder.Connect(src["nu_d"].get_output_port(), add.get_input_port(0))
    builder.Connect(gamma.get_output_port(0), add.get_input_port(1))
    if nu0 is not None:
        builder.Connect(nu0.get_output_port(0), add.get_input_port(2))
    return _Finish(builder, add.get_output_port(), delta, u_port, y_port, x_port, nu0,
                   "approach_I", log_period, _FeedbackGain(feedback))


# --------------------------------------------------------------------------------------------
# Approach II
# --------------------------------------------------------------------------------------------


def MakeApproachIIDiagram(plant, feedback, inverse: StableInverseResult, *, robust=None,
                          uncertainty=None, input_port=None, output_port=None,
                          state_port: str = "state", log_period: float = 1e-3) -> TrackingDiagram:
    """Approach II (4.4), (4.32): ``u = u_d - gamma(x_d) + gamma(x) (+ nu_0)`` around the plant.

    With gains, ``gamma(x) = -K x`` and the law is ``u = u_d + K x_d - K x``: for
    :class:`PdGains` the PD law ``u = u_d + Kp (z_d - z) + Kd (zdot_d - zdot)`` on the measured
    coordinates ``z = S q``, built from Drake primitives (``MatrixGain``, ``Adder``) so that the
    whole diagram stays scalar-convertible and linearizable.

    Parameters
    ----------
    plant : System
        Plant with input ``u``, output ``y`` and a full-state output ``state_port`` (wired into
        the diagram as subsystem ``plant``).
    feedback : PdGains, (m, n) array_like, System or callable
        ``gamma``: gains (``K = [Kp S, Kd S]``, or the state gain ``K`` itself), a static Drake
        system with one input (the state, ``(n,)``) and one output (``(m,)``), cloned for every
        use (it must support scalar conversion or ``Clone()``), or a factory returning a new
        such system on every call.
    inverse : StableInverseResult
        Stable inverse of the *plant* (``u_d``, ``x_d`` as ``TrajectorySource`` s).
    robust : RobustTerm, optional
        ``nu_0`` of (4.38) / (4.47) (inputs ``x``, ``x_d``; output of size ``m``).
    uncertainty : MatchedUncertainty, optional
        ``Delta`` (inputs ``x``, ``u``; output ``delta``), added to the plant's input (4.29).
    input_port, output_port : int, str or None
        The plant's input / output port (index or name; default as
        :func:`~drake_stableinv.inversion.analysis.SelectPorts`).
    state_port : str
        The plant's full-state output port read by ``gamma``.
    log_period : float
        Logger period [s] (the uniform grid of the metrics).

    Returns
    -------
    TrackingDiagram
        Subsystems ``plant``, ``u_d``, ``x_d``, ``gamma_x`` (``gamma(x)``), ``minus_gamma_x_d``
        (``-gamma(x_d)``: the ``MatrixGain`` ``K`` for gains, else a sign change after
        ``gamma_x_d``), ``u`` (the commanded input, an ``Adder``), and ``nu0``, ``uncertainty``,
        ``plant_input`` when used.  Exported output ``y``; loggers ``y``, ``x``, ``u``, ``nu0``,
        ``delta``.  ``K`` is the state gain for gains, else ``None``.

    Raises
    ------
    ValueError
        ``inverse`` is not the plant's (e.g. Approach I's), wrong sizes, or a missing port.
    """
    if not isinstance(inverse, StableInverseResult):
        raise ValueError("inverse must be a StableInverseResult")
    if inverse.info.get("approach") == "I":
        raise ValueError("Approach II needs the inverse of the plant, not of the stabilized system")
    u_port, y_port, x_port = _Ports(plant, input_port, output_port, state_port)
    n, m = x_port.size(), u_port.size()
    make_gamma = _FeedbackFactory(feedback, n, m)
    K = _FeedbackGain(feedback)
    builder = DiagramBuilder()
    builder.AddNamedSystem("plant", plant)
    src = _Sources(builder, inverse, ["u_d", "x_d"])
    g_x = builder.AddNamedSystem("gamma_x", make_gamma())
    builder.Connect(x_port, g_x.get_input_port(0))
    if K is not None:  # -gamma(x_d) = K x_d in one gain
        neg = builder.AddNamedSystem("minus_gamma_x_d", MatrixGain(K))
        builder.Connect(src["x_d"].get_output_port(), neg.get_input_port())
    else:
        g_xd = builder.AddNamedSystem("gamma_x_d", make_gamma())
        neg = builder.AddNamedSystem("minus_gamma_x_d", MatrixGain(-np.eye(m)))
        builder.Connect(src["x_d"].get_output_port(), g_xd.get_input_port(0))
        builder.Connect(g_xd.get_output_port(0), neg.get_input_port())
    nu0, delta = _AddRobustAndUncertainty(builder, robust, uncertainty, x_port,
                                          src["x_d"].get_output_port(), m)
    add = builder.AddNamedSystem("u", Adder(4 if nu0 is not None else 3, m))
    builder.Connect(src["u_d"].get_output_port(), add.get_input_port(0))
    builder.Connect(neg.get_output_port(), add.get_input_port(1))
    builder.Connect(g_x.get_output_port(0), add.get_input_port(2))
    if nu0 is not None:
        builder.Connect(nu0.get_output_port(0), add.get_input_port(3))
    return _Finish(builder, add.get_output_port(), delta, u_port, y_port, x_port, nu0,
                   "approach_II", log_period, K)


def MakeLinearPlant(A, B, C, D=None) -> Diagram:
    """An LTI plant ``xdot = A x + B u``, ``y = C x + D u`` with the ports the builders expect.

    Drake's ``LinearSystem`` has ports ``u0`` / ``y0`` only; this diagram wraps one whose output is
    ``[C x + D u; x]`` and splits it.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    C : (p, n) array_like
    D : (p, m) array_like, optional
        Default zero.

    Returns
    -------
    Diagram
        Named ``"linear_plant"``: input ``u`` ``(m,)``, outputs ``y`` ``(p,)`` and ``state``
        ``(n,)``; its continuous state is ``x``.  Scalar-convertible.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.atleast_2d(np.asarray(B, dtype=float))
    C = np.atleast_2d(np.asarray(C, dtype=float))
    n, m = B.shape
    p = C.shape[0]
    D = np.zeros((p, m)) if D is None else np.atleast_2d(np.asarray(D, dtype=float))
    if A.shape != (n, n) or C.shape[1] != n or D.shape != (p, m):
        raise ValueError(f"MakeLinearPlant: inconsistent shapes A {A.shape}, B {B.shape}, "
                         f"C {C.shape}, D {D.shape}")
    builder = DiagramBuilder()
    lti = builder.AddNamedSystem("lti", LinearSystem(A, B, np.vstack([C, np.eye(n)]),
                                                     np.vstack([D, np.zeros((n, m))])))
    split = builder.AddNamedSystem("split", Demultiplexer([p, n]))
    builder.Connect(lti.get_output_port(), split.get_input_port())
    builder.ExportInput(lti.get_input_port(), "u")
    builder.ExportOutput(split.get_output_port(0), "y")
    builder.ExportOutput(split.get_output_port(1), "state")
    diagram = builder.Build()
    diagram.set_name("linear_plant")
    return diagram
