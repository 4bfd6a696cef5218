"""Input/output-linearization tracking of the flexible-joint robot's reduced model (thesis Fig. 5.3).

The comparator of thesis Sec. 5.4.2 (Freeman and Kokotovic's design): neglect the rotation of the
platform, ``theta_p = 0``, which leaves a minimum-phase model of order 8 (two less than the plant),

    q_r = [x_p, y_p, theta_l, theta_r],   x_r = [q_r, v_r],   y_r = theta_l,

whose equations are rows 1-4 of (5.11) (corrected as in ``DESIGN.md`` Sec. 4) with
``theta_p = theta_p' = 0``: :func:`ReducedModelAccelerations`.  Then design an exact input/output
linearization of that model with full-state feedback and apply it to the full plant.

Relative degree of the reduced model.  The link acceleration does not depend on ``u``:
``theta_l'' = F(x_r)`` (the centrifugal terms cancel in the Schur complement of (5.15))

    F = [-b3 (thl' - thr') - k3 (thl - thr) + (m r0 / M) (-sin thl (b1 xp' + k1 xp)
         + cos thl (b1 yp' + k1 yp))] / S,        S = I_l - (m r0)^2 / M,

and since ``dF/dthr' = b3 / S`` the input appears in the third derivative,
``y''' = a(x_r) + b u`` with ``b = b3 / (S I_r)``: relative degree 3 for ``b3 > 0`` (4 for
``b3 = 0``, not implemented: :class:`ReducedModelIoLinearization` raises).  The zero dynamics
(the platform translation and the link-rotor damper, ``lambda ~ -k3 / b3``) is stable: the reduced
model is minimum phase.  The control law

    u = (y_d''' - c2 (F - y_d'') - c1 (y' - y_d') - c0 (y - y_d) - a(x_r)) / b

makes the tracking error of the reduced model obey ``e''' + c2 e'' + c1 e' + c0 e = 0``; by
default a triple pole at ``-10`` 1/s (:class:`IoLinearizationGains`).  The law feeds ``y_d'''``
through: where the jerk of the reference jumps (at ``t0`` and ``tf`` of (5.34)), the torque jumps
by ``y_d''' / b``.

On the full plant the controller measures the full state and uses ``q_r = [x_p, y_p, theta_l,
theta_r]`` (absolute angles: the model that neglects the platform's rotation does not distinguish
``theta_l`` from ``theta_l - theta_p``).  Rows 1-4 of (5.11) involve ``theta_p`` only through the
rotor-platform friction ``b4 theta_p'``, so the law tracks ``theta_l`` almost exactly, and the
output error ``y - y_d = (theta_l - y_d) - theta_p`` is essentially the neglected platform
rotation ``-theta_p``, whatever the poles.  (Feeding the angles relative to the platform instead
makes the neglected rotation act inside the loop.)

The reference ``[y_d, y_d', y_d'', y_d''']`` reaches the controller through a ``TrajectorySource``
(:func:`drake_stableinv.trajectories.MakeReferenceDerivativeTrajectory`).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.math import cos, sin
from pydrake.systems.framework import DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_stableinv.control.approaches import TrackingDiagram
from drake_stableinv.robots.flexible_joint import FlexibleJointParams
from drake_stableinv.trajectories import MakeReferenceDerivativeTrajectory

__all__ = [
    "IoLinearizationGains",
    "ReducedModelAccelerations",
    "ReducedModelOutputDerivatives",
    "ReducedModelState",
    "ReducedModelIoLinearization_",
    "ReducedModelIoLinearization",
    "MakeIoLinearizationDiagram",
]


@dataclass(frozen=True)
class IoLinearizationGains:
    """Closed-loop poles of the linearized tracking error of the reduced model.

    Parameters
    ----------
    poles : tuple of float
        The three (real, negative) poles [1/s] of the error dynamics
        ``e''' + c2 e'' + c1 e' + c0 e = 0``.  The thesis does not give them; default
        ``(-10, -10, -10)``.

    Raises
    ------
    ValueError
        Not three finite negative poles.
    """

    poles: tuple = (-10.0, -10.0, -10.0)

    def __post_init__(self):
        poles = tuple(float(p) for p in np.atleast_1d(np.asarray(self.poles, dtype=float)))
        if len(poles) != 3 or not all(np.isfinite(p) and p < 0.0 for p in poles):
            raise ValueError(
                f"IoLinearizationGains.poles must be three finite negative numbers [1/s], got "
                f"{list(self.poles)}"
            )
        object.__setattr__(self, "poles", poles)

    def Coefficients(self):
        """``(c0, c1, c2)`` of ``s^3 + c2 s^2 + c1 s + c0 = prod (s - p_i)``."""
        c = np.poly(self.poles).real  # [1, c2, c1, c0]
        return float(c[3]), float(c[2]), float(c[1])


def _Schur(p):
    return p.I_l - (p.m * p.r0) ** 2 / p.M


def _LinkAcceleration(p, q, v):
    """``theta_l'' = F(x_r)`` of the reduced model (independent of ``u``)."""
    mr = p.m * p.r0
    s, c = sin(q[2]), cos(q[2])
    f_lr = p.b3 * (v[2] - v[3]) + p.k3 * (q[2] - q[3])
    gx = p.b1 * v[0] + p.k1 * q[0]
    gy = p.b1 * v[1] + p.k1 * q[1]
    return (-f_lr + (mr / p.M) * (-s * gx + c * gy)) / _Schur(p)


def ReducedModelAccelerations(params: FlexibleJointParams, q, v, u):
    """Accelerations of the reduced model (``theta_p = theta_p' = 0``), any scalar type.

    Rows 1-4 of (5.11) (corrected) with the platform held: ``M(q) vdot + c(q, v) = B u`` restricted
    to ``[x_p, y_p, theta_l, theta_r]``, the rotor-platform friction acting on ``theta_r'``.

    Parameters
    ----------
    params : FlexibleJointParams
    q : (4,) array [m, m, rad, rad]
        ``[x_p, y_p, theta_l, theta_r]``.
    v : (4,) array [m/s, m/s, rad/s, rad/s]
    u : scalar [N m]

    Returns
    -------
    (4,) ndarray [m/s^2, m/s^2, rad/s^2, rad/s^2]
    """
    p = params
    mr = p.m * p.r0
    s, c = sin(q[2]), cos(q[2])
    w2 = v[2] * v[2]
    a_l = _LinkAcceleration(p, q, v)
    a_x = (mr * (a_l * s + w2 * c) - p.b1 * v[0] - p.k1 * q[0]) / p.M
    a_y = (-mr * (a_l * c - w2 * s) - p.b1 * v[1] - p.k1 * q[1]) / p.M
    f_lr = p.b3 * (v[2] - v[3]) + p.k3 * (q[2] - q[3])
    a_r = (u + f_lr - p.b4 * v[3]) / p.I_r
    return np.array([a_x, a_y, a_l, a_r])


def ReducedModelOutputDerivatives(params: FlexibleJointParams, q, v):
    """Output derivatives of the reduced model, ``y = theta_l``: ``y''' = a + b u``.

    Parameters
    ----------
    params : FlexibleJointParams
    q : (4,) array [m, m, rad, rad]
    v : (4,) array [m/s, m/s, rad/s, rad/s]

    Returns
    -------
    (y, ydot, yddot, a, b) : scalars
        ``y`` [rad], ``ydot`` [rad/s], ``yddot = F`` [rad/s^2], ``a`` [rad/s^3] and
        ``b = b3 / (S I_r)`` [rad/(s^3 N m)] with ``S = I_l - (m r0)^2 / M``.
    """
    p = params
    mr = p.m * p.r0
    S = _Schur(p)
    s, c = sin(q[2]), cos(q[2])
    F = _LinkAcceleration(p, q, v)
    acc0 = ReducedModelAccelerations(p, q, v, 0.0)
    gx = p.b1 * v[0] + p.k1 * q[0]
    gy = p.b1 * v[1] + p.k1 * q[1]
    k = mr / (p.M * S)
    # dF/dq . v + dF/dv . vdot(u = 0); the u-term is (b3 / S) (u / I_r).
    dF_dx, dF_dy = -k * s * p.k1, k * c * p.k1
    dF_dl = -p.k3 / S + k * (-c * gx - s * gy)
    dF_dr = p.k3 / S
    dF_dvx, dF_dvy = -k * s * p.b1, k * c * p.b1
    dF_dvl, dF_dvr = -p.b3 / S, p.b3 / S
    a = (
        dF_dx * v[0]
        + dF_dy * v[1]
        + dF_dl * v[2]
        + dF_dr * v[3]
        + dF_dvx * acc0[0]
        + dF_dvy * acc0[1]
        + dF_dvl * acc0[2]
        + dF_dvr * acc0[3]
    )
    b = p.b3 / (S * p.I_r)
    return q[2], v[2], F, a, b


def ReducedModelState(x):
    """The reduced model's state read from the full state ``x = [q, v]`` (10,):
    ``q_r = [x_p, y_p, theta_l, theta_r]`` and their rates (the platform's rotation dropped).

    Parameters
    ----------
    x : (10,) array_like
        ``[x_p, y_p, theta_l, theta_r, theta_p]`` and their rates [m, rad, m/s, rad/s].

    Returns
    -------
    q_r, v_r : (4,) ndarrays
    """
    return np.array([x[0], x[1], x[2], x[3]]), np.array([x[5], x[6], x[7], x[8]])


@TemplateSystem.define("ReducedModelIoLinearization_")
def ReducedModelIoLinearization_(T):
    class Impl(LeafSystem_[T]):
        """Input/output-linearizing tracking law of the reduced model, with full-state feedback.

        .. pydrake_system::

            name: ReducedModelIoLinearization
            input_ports:
            - state
            - y_d
            output_ports:
            - u

        - ``state`` (10): the plant's full state ``[q, v]``.
        - ``y_d`` (4): ``[y_d, y_d', y_d'', y_d''']`` [rad, rad/s, rad/s^2, rad/s^3].
        - ``u`` (1): motor torque [N m] (direct feedthrough from both inputs).

        Parameters
        ----------
        params : FlexibleJointParams, optional
            The model the law is designed on (default: Table 5.1).
        gains : IoLinearizationGains

        Raises
        ------
        ValueError
            ``b3 == 0`` (the reduced model then has relative degree 4; not implemented).
        """

        def _construct(self, params=None, gains=IoLinearizationGains(), converter=None):
            LeafSystem_[T].__init__(self, converter)
            if params is None:
                params = FlexibleJointParams()
            if not isinstance(params, FlexibleJointParams):
                raise TypeError(f"params must be a FlexibleJointParams, got {type(params).__name__}")
            if not isinstance(gains, IoLinearizationGains):
                raise TypeError(f"gains must be IoLinearizationGains, got {type(gains).__name__}")
            if not params.b3 > 0.0:
                raise ValueError(
                    "the input/output linearization of the reduced model needs b3 > 0 (relative "
                    f"degree 3); with b3 = {params.b3} the relative degree is 4 (not implemented)"
                )
            self._params = params
            self._gains = gains
            self._c = gains.Coefficients()
            self._x_port = self.DeclareVectorInputPort("state", 10)
            self._yd_port = self.DeclareVectorInputPort("y_d", 4)
            self._u_port = self.DeclareVectorOutputPort("u", 1, self._CalcU)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, other._gains, converter=converter)

        def params(self):
            """The :class:`FlexibleJointParams` of the design model."""
            return self._params

        def gains(self):
            """The :class:`IoLinearizationGains`."""
            return self._gains

        def get_state_input_port(self):
            """The ``state`` input port (10)."""
            return self._x_port

        def get_reference_input_port(self):
            """The ``y_d`` input port (4)."""
            return self._yd_port

        def get_u_output_port(self):
            """The ``u`` output port (1)."""
            return self._u_port

        def _CalcU(self, context, output):
            x = self._x_port.Eval(context)
            r = self._yd_port.Eval(context)
            q_r, v_r = ReducedModelState(x)
            y, yd, ydd, a, b = ReducedModelOutputDerivatives(self._params, q_r, v_r)
            c0, c1, c2 = self._c
            nu = r[3] - c2 * (ydd - r[2]) - c1 * (yd - r[1]) - c0 * (y - r[0])
            output.SetAtIndex(0, (nu - a) / b)

    return Impl


ReducedModelIoLinearization = ReducedModelIoLinearization_[None]


def MakeIoLinearizationDiagram(plant, reference, *, t_start: float, t_end: float,
                               gains: IoLinearizationGains = IoLinearizationGains(),
                               design_params: FlexibleJointParams | None = None,
                               log_period: float = 1e-3) -> TrackingDiagram:
    """The Fig. 5.3 comparator: reduced-model I/O linearization driving the full plant.

    Parameters
    ----------
    plant : FlexibleJointPlant
        The full plant (ports ``u``, ``state``, ``y``).
    reference : Reference
        The desired output ``y_d`` (needs three derivatives).
    t_start, t_end : float
        Span [s] of the reference source (held constant outside).
    gains : IoLinearizationGains
    design_params : FlexibleJointParams, optional
        The model of the design (default: the plant's parameters).
    log_period : float
        Logger period [s].

    Returns
    -------
    TrackingDiagram
        Subsystems ``plant``, ``y_d`` (``TrajectorySource`` of ``[y_d, y_d', y_d'', y_d''']``),
        ``io_linearization``; exported output ``y``; loggers ``"y"``, ``"x"``, ``"u"``; ``K`` is
        ``None`` (not a linear state feedback).
    """
    if design_params is None:
        design_params = plant.params()
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant)
    traj = MakeReferenceDerivativeTrajectory(reference, 3, t_start, t_end)
    source = builder.AddNamedSystem("y_d", TrajectorySource(traj))
    ctrl = builder.AddNamedSystem(
        "io_linearization", ReducedModelIoLinearization(design_params, gains)
    )
    builder.Connect(plant.GetOutputPort("state"), ctrl.get_state_input_port())
    builder.Connect(source.get_output_port(), ctrl.get_reference_input_port())
    builder.Connect(ctrl.get_u_output_port(), plant.GetInputPort("u"))
    builder.ExportOutput(plant.GetOutputPort("y"), "y")
    loggers = {
        "y": LogVectorOutput(plant.GetOutputPort("y"), builder, log_period),
        "x": LogVectorOutput(plant.GetOutputPort("state"), builder, log_period),
        "u": LogVectorOutput(ctrl.get_u_output_port(), builder, log_period),
    }
    diagram = builder.Build()
    diagram.set_name("io_linearization_comparator")
    return TrackingDiagram(diagram, loggers, None)
