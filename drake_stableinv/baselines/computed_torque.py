"""Computed-torque tracking of a flexible arm designed on its rigid model (thesis (6.71)).

The baseline of thesis Sec. 6.4.3: the joint torques are computed from the *rigid* model of the
arm (the flexibility is ignored, ``theta_d = y_d``) plus a PD law on the measured joint angles,

    tau = M11(theta_d) theta_d'' + H1(theta_d, theta_d') - Kd (theta' - theta_d')
          - Kp (theta - theta_d),                                                     (6.71)

(with the erratum of DESIGN.md: ``(thetadot - thetadot)_d`` is ``thetadot - thetadot_d``).
``M11`` and ``H1`` are the joint rows and columns of the arm's mass matrix and velocity-product
terms (6.34) at zero deflection, ``q_flex = 0, q_flex' = 0``; these are exactly the mass matrix
and Coriolis/centrifugal terms of the same arm with rigid links (``num_modes = 0``:
:func:`RigidModelParams`), which is how they are evaluated here (:func:`RigidInverseDynamics`).
At zero deflection the stiffness and damping forces vanish, so ``H1`` has no other terms.

Only the joint angles and rates are fed back (the flexible modes are not measured).  The
controller is a scalar-generic Drake ``LeafSystem`` (:class:`ComputedTorqueController`) with inputs
``state`` (the plant's full state, of which it reads ``theta`` and ``theta'`` only) and
``reference`` (``[theta_d; theta_d'; theta_d'']`` from a ``TrajectorySource``), and output ``u``;
:func:`MakeComputedTorqueDiagram` builds the closed loop around a
:class:`~drake_stableinv.robots.flexible_arm.FlexibleArm`.
"""

import contextlib
import dataclasses
import functools

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import Adder, LogVectorOutput, MatrixGain, TrajectorySource
from pydrake.systems.scalar_conversion import TemplateSystem
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.control.approaches import TrackingDiagram
from drake_stableinv.robots.flexible_arm import BiasTerm, FlexibleArmParams, MassMatrix
from drake_stableinv.trajectories import MakeReferenceDerivativeTrajectory

__all__ = [
    "RigidModelParams",
    "RigidInverseDynamics",
    "ComputedTorqueController_",
    "ComputedTorqueController",
    "MakeFeedforwardTrajectory",
    "MakeComputedTorqueDiagram",
]


@functools.lru_cache(maxsize=64)
def RigidModelParams(params: FlexibleArmParams) -> FlexibleArmParams:
    """The same arm with rigid links (``num_modes = 0``), the model of the computed-torque design.

    Its mass matrix and velocity-product terms are ``M11`` and ``H1`` of the flexible arm at zero
    deflection (the deflection coordinates and rates set to zero).
    """
    return dataclasses.replace(params, num_modes=0)


def RigidInverseDynamics(params: FlexibleArmParams, theta, thetadot, thetaddot) -> np.ndarray:
    """``M11(theta) theta'' + H1(theta, theta')`` of the rigid model (the feedforward of (6.71)).

    Parameters
    ----------
    params : FlexibleArmParams
        The flexible arm (its rigid model is :func:`RigidModelParams`).
    theta, thetadot, thetaddot : (N,) arrays of float, AutoDiffXd or Expression
        Joint angles [rad], rates [rad/s] and accelerations [rad/s^2].

    Returns
    -------
    (N,) ndarray
        Joint torques [N m].
    """
    rigid = RigidModelParams(params)
    theta, thetadot, thetaddot = np.asarray(theta), np.asarray(thetadot), np.asarray(thetaddot)
    if object in (theta.dtype, thetadot.dtype, thetaddot.dtype):
        # numpy checks IEEE flags after object loops, which Drake's scalars may leave set
        # (spurious "invalid value" warnings; see robots._scalar.ObjectMath).
        with np.errstate(all="ignore"):
            return MassMatrix(rigid, theta) @ thetaddot + BiasTerm(rigid, theta, thetadot)
    return MassMatrix(rigid, theta) @ thetaddot + BiasTerm(rigid, theta, thetadot)


def _GainMatrix(value, N, name):
    K = np.asarray(value, dtype=float)
    if K.ndim == 0:
        K = K * np.eye(N)
    elif K.ndim == 1:
        if K.size != N:
            raise ValueError(f"{name} must have {N} diagonal entries, got {K.size}")
        K = np.diag(K)
    if K.shape != (N, N):
        raise ValueError(f"{name} must be ({N}, {N}), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"{name} must be finite")
    K = K.copy()
    K.setflags(write=False)
    return K


@TemplateSystem.define("ComputedTorqueController_")
def ComputedTorqueController_(T):
    """The computed-torque law (6.71) on the rigid model, with joint PD feedback.

    .. pydrake_system::

        name: ComputedTorqueController
        input_ports:
        - state
        - reference
        output_ports:
        - u

    Ports: ``state`` the plant's ``x = [q, v]`` ``(2n,)`` (only ``theta = q[:N]`` and
    ``theta' = v[:N]`` are used); ``reference`` ``[theta_d; theta_d'; theta_d'']`` ``(3N,)``
    [rad, rad/s, rad/s^2]; ``u`` joint torques ``(N,)`` [N m].

    Parameters
    ----------
    params : FlexibleArmParams
        The arm (the controller uses its rigid model).
    Kp, Kd : float, (N,) or (N, N) array_like
        Proportional [N m/rad] and derivative [N m s/rad] gains (a scalar or a diagonal is
        expanded).
    """

    class Impl(LeafSystem_[T]):
        """The computed-torque law (6.71) on the rigid model, with joint PD feedback.

        ``u = M11(theta_d) theta_d'' + H1(theta_d, theta_d') - Kd (theta' - theta_d')
        - Kp (theta - theta_d)``, no state, direct feedthrough.  Ports: inputs ``state``, the
        plant's ``x = [q, v]`` ``(2 n,)`` (only ``theta = q[:N]`` and ``theta' = v[:N]`` are
        used), and ``reference``, ``[theta_d; theta_d'; theta_d'']`` ``(3 N,)`` [rad, rad/s,
        rad/s^2]; output ``u``, joint torques ``(N,)`` [N m].

        Parameters
        ----------
        params : FlexibleArmParams, optional
            The arm (the controller uses its rigid model); default Table 6.1.
        Kp, Kd : float, (N,) or (N, N) array_like
            Proportional [N m/rad] and derivative [N m s/rad] gains (a scalar or a diagonal is
            expanded).

        Raises
        ------
        TypeError
            ``params`` is not a :class:`FlexibleArmParams`.
        ValueError
            Gains of the wrong shape or not finite.
        """

        def _construct(self, params: FlexibleArmParams | None = None, Kp=0.0, Kd=0.0,
                       converter=None):
            LeafSystem_[T].__init__(self, converter)
            if params is None:
                params = FlexibleArmParams()
            if not isinstance(params, FlexibleArmParams):
                raise TypeError("ComputedTorqueController: params must be FlexibleArmParams")
            self._params = params
            self._N = N = params.num_links
            self._n = n = params.num_positions
            self._Kp = _GainMatrix(Kp, N, "Kp")
            self._Kd = _GainMatrix(Kd, N, "Kd")
            self._state_port = self.DeclareVectorInputPort("state", 2 * n)
            self._ref_port = self.DeclareVectorInputPort("reference", 3 * N)
            self._u_port = self.DeclareVectorOutputPort("u", N, self._CalcU)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, other._Kp, other._Kd, converter=converter)

        def get_state_input_port(self):
            """The input port ``state``, the plant's ``x = [q, v]`` ``(2 n,)``."""
            return self._state_port

        def get_reference_input_port(self):
            """The input port ``reference``, ``[theta_d; theta_d'; theta_d'']`` ``(3 N,)``."""
            return self._ref_port

        def get_u_output_port(self):
            """The output port ``u``, joint torques ``(N,)`` [N m]."""
            return self._u_port

        def params(self) -> FlexibleArmParams:
            """The arm's parameters (kept by scalar conversion)."""
            return self._params

        def gains(self):
            """``(Kp, Kd)``, each ``(N, N)``."""
            return self._Kp, self._Kd

        def _CalcU(self, context, output):
            N, n = self._N, self._n
            x = self._state_port.Eval(context)
            r = self._ref_port.Eval(context)
            theta, thetadot = x[:N], x[n:n + N]
            th_d, thd_d, thdd_d = r[:N], r[N:2 * N], r[2 * N:]
            with np.errstate(all="ignore") if x.dtype == object else contextlib.nullcontext():
                tau = (RigidInverseDynamics(self._params, th_d, thd_d, thdd_d)
                       - self._Kd @ (thetadot - thd_d) - self._Kp @ (theta - th_d))
            output.SetFromVector(tau)

    return Impl


ComputedTorqueController = ComputedTorqueController_[None]


def MakeFeedforwardTrajectory(params: FlexibleArmParams, reference, t_start: float, t_end: float,
                              step: float = 1e-3) -> PiecewisePolynomial:
    """The feedforward ``M11(y_d) y_d'' + H1(y_d, y_d')`` of (6.71) as a ``PiecewisePolynomial``.

    Cubic Hermite on ``[t_start, t_end]`` with knots at most ``step`` apart and at the
    reference's breaks (where its derivative may jump), the knot derivatives by central
    differences (one-sided at a break) of :func:`RigidInverseDynamics` along the reference.

    Parameters
    ----------
    params : FlexibleArmParams
        The arm (its rigid model).
    reference : Reference
        ``theta_d = y_d``, ``(N,)`` [rad].
    t_start, t_end : float
        Span [s], ``t_start < t_end``.
    step : float
        Largest knot spacing [s].

    Returns
    -------
    PiecewisePolynomial
        ``(N,)`` torques [N m].
    """
    if not t_end > t_start:
        raise ValueError(f"need t_start < t_end, got {t_start}, {t_end}")
    N = params.num_links
    if reference.num_outputs != N:
        raise ValueError(f"the reference has {reference.num_outputs} outputs, the arm {N} joints")

    def tau(t):
        D = reference.Derivatives(t, 2)
        return np.column_stack([RigidInverseDynamics(params, D[0, :, k], D[1, :, k], D[2, :, k])
                                for k in range(D.shape[2])])

    pts = [t_start] + [b for b in np.unique(reference.breaks()) if t_start < b < t_end] + [t_end]
    pieces = []
    for lo, hi in zip(pts[:-1], pts[1:], strict=True):
        at_rest = hi <= reference.t0 or lo >= reference.tf  # constant torque there
        k = 1 if at_rest else max(1, int(np.ceil((hi - lo) / step - 1e-9)))
        t = lo + (hi - lo) * np.arange(k + 1) / k
        t[-1] = hi  # exactly on the break (the product can miss it by an ulp)
        h = 1e-5 * (hi - lo) / k
        # Evaluate inside the segment: one-sided values and differences at its ends.
        eps = 1e-12 * max(1.0, abs(hi), abs(lo))
        te = t.copy()
        te[0] += eps
        te[-1] -= eps
        values = tau(te)
        lo_t, hi_t = np.maximum(te - h, lo + eps), np.minimum(te + h, hi - eps)
        derivs = (tau(hi_t) - tau(lo_t)) / (hi_t - lo_t)
        pieces.append(PiecewisePolynomial.CubicHermite(t, values, derivs))
    for piece in pieces[1:]:
        pieces[0].ConcatenateInTime(piece)
    return pieces[0]


def MakeComputedTorqueDiagram(plant, reference, Kp, Kd, *, t_start: float, t_end: float,
                              feedforward: str = "precomputed", reference_step: float = 1e-3,
                              feedforward_step: float = 1e-2, feedforward_trajectory=None,
                              log_period: float = 1e-3) -> TrackingDiagram:
    """The computed-torque closed loop (6.71) around a flexible arm, ``theta_d = y_d``.

    Two equivalent constructions (they agree to the interpolation error of the trajectories):

    ``feedforward="online"``
        Subsystems ``plant``; ``reference`` (``TrajectorySource`` of ``[y_d; y_d'; y_d'']``);
        ``controller`` (:class:`ComputedTorqueController`, which evaluates the rigid model at
        every step).
    ``feedforward="precomputed"`` (default, about twice as fast to simulate)
        ``plant``; ``feedforward`` (``TrajectorySource`` of ``M11(y_d) y_d'' + H1(y_d, y_d')``,
        :func:`MakeFeedforwardTrajectory`); ``reference`` (``TrajectorySource`` of
        ``[y_d; y_d']``); ``pd_reference`` / ``pd_state`` (``MatrixGain`` s ``[Kp, Kd]`` and
        ``-K``); ``controller`` (``Adder``).

    The trajectories are cubic Hermite with knots every ``reference_step`` (``feedforward_step``)
    and at the reference's breaks, held constant outside ``[t_start, t_end]``.  Exported output ``y``;
    loggers ``"y"``, ``"x"``, ``"u"``.

    Parameters
    ----------
    plant : FlexibleArm
    reference : drake_stableinv.trajectories.Reference
        Tip-angle reference ``y_d`` ``(N,)`` [rad] (used as ``theta_d``).
    Kp, Kd : float, (N,) or (N, N) array_like
        Gains of (6.71).
    t_start, t_end : float
        Time span of the sources [s] (cover the simulation).
    feedforward : {"precomputed", "online"}
    reference_step : float
        Knot spacing of the reference trajectory [s] (interpolation error ``O(step^4)``).
    feedforward_step : float
        Knot spacing of the precomputed feedforward [s] (each knot costs three evaluations of the
        rigid model; the default 10 ms interpolates the thesis case to about 1e-9 N m).
    feedforward_trajectory : PiecewisePolynomial, optional
        A precomputed :func:`MakeFeedforwardTrajectory` of the same arm and reference (reused
        across gains, e.g. when tuning them).
    log_period : float
        Logger period [s].

    Returns
    -------
    TrackingDiagram
        With ``K = [Kp, 0, Kd, 0]``: the linear state feedback of the PD part (the closed loop's
        linearization at rest is ``A - B K``).
    """
    if feedforward not in ("precomputed", "online"):
        raise ValueError(f"feedforward must be 'precomputed' or 'online', got {feedforward!r}")
    params = plant.params()
    N, n = params.num_links, params.num_positions
    if reference.num_outputs != N:
        raise ValueError(f"the reference has {reference.num_outputs} outputs, the arm {N} joints")
    Kp_m, Kd_m = _GainMatrix(Kp, N, "Kp"), _GainMatrix(Kd, N, "Kd")
    K = np.zeros((N, 2 * n))
    K[:, :N] = Kp_m
    K[:, n:n + N] = Kd_m
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant)
    if feedforward == "online":
        traj = MakeReferenceDerivativeTrajectory(reference, 2, t_start, t_end, step=reference_step)
        source = builder.AddNamedSystem("reference", TrajectorySource(traj))
        ctrl = builder.AddNamedSystem("controller", ComputedTorqueController(params, Kp_m, Kd_m))
        builder.Connect(plant.GetOutputPort("state"), ctrl.GetInputPort("state"))
        builder.Connect(source.get_output_port(), ctrl.GetInputPort("reference"))
        u_out = ctrl.GetOutputPort("u")
    else:
        traj = MakeReferenceDerivativeTrajectory(reference, 1, t_start, t_end, step=reference_step)
        ff = feedforward_trajectory
        if ff is None:
            ff = MakeFeedforwardTrajectory(params, reference, t_start, t_end, step=feedforward_step)
        elif ff.rows() != N or ff.cols() != 1:
            raise ValueError(f"feedforward_trajectory must be ({N}, 1), got ({ff.rows()}, {ff.cols()})")
        source = builder.AddNamedSystem("reference", TrajectorySource(traj))
        ff_src = builder.AddNamedSystem("feedforward", TrajectorySource(ff))
        pd_ref = builder.AddNamedSystem("pd_reference", MatrixGain(np.hstack([Kp_m, Kd_m])))
        pd_x = builder.AddNamedSystem("pd_state", MatrixGain(-K))
        ctrl = builder.AddNamedSystem("controller", Adder(3, N))
        builder.Connect(source.get_output_port(), pd_ref.get_input_port())
        builder.Connect(plant.GetOutputPort("state"), pd_x.get_input_port())
        builder.Connect(ff_src.get_output_port(), ctrl.get_input_port(0))
        builder.Connect(pd_ref.get_output_port(), ctrl.get_input_port(1))
        builder.Connect(pd_x.get_output_port(), ctrl.get_input_port(2))
        u_out = ctrl.get_output_port()
    builder.Connect(u_out, plant.GetInputPort("u"))
    builder.ExportOutput(plant.GetOutputPort("y"), "y")
    loggers = {
        "y": LogVectorOutput(plant.GetOutputPort("y"), builder, log_period),
        "x": LogVectorOutput(plant.GetOutputPort("state"), builder, log_period),
        "u": LogVectorOutput(u_out, builder, log_period),
    }
    diagram = builder.Build()
    diagram.set_name("computed_torque")
    return TrackingDiagram(diagram, loggers, K)
