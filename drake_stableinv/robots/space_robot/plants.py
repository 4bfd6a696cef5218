"""The space robot's Drake systems: the full model (7.9), (7.36), its exact zero-momentum reduction
and the reduction in the tip coordinates ``s = [y, q]`` of (7.41)-(7.43).

All three are scalar-generic ``TemplateSystem`` plants on the robots' shared plant base
(:mod:`drake_stableinv.robots._plant`): input ``u`` (joint torques ``(2,)`` [N m]), outputs
``state`` and ``y`` (the tip relative to the hub of link 1 in the body frame ``(2,)`` [m],
(7.16)-(7.17)).  The output is not linear in the coordinates of the first two, so they offer
``num_positions``, ``MassMatrix``, ``BiasTerm`` and ``InputMatrix`` of the mechanical protocol but
not ``OutputMatrix``; the third has a linear output and the vectorized hooks of the nonlinear
inverse instead.
"""

import numpy as np
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_stableinv.robots._plant import Equations, MechanicalPlant_, Plant_
from drake_stableinv.robots.space_robot.dynamics import (
    BiasTerm,
    ForwardDynamics,
    InputMatrix,
    MassMatrix,
)
from drake_stableinv.robots.space_robot.geometry import TipPosition
from drake_stableinv.robots.space_robot.params import SpaceRobotParams
from drake_stableinv.robots.space_robot.reduction import (
    ReducedBiasTerm,
    ReducedForwardDynamics,
    ReducedInputMatrix,
    ReducedMassMatrix,
    _TipCoordinateDerivativesBatch,
    _TipCoordinateDerivativesGeneric,
)

__all__ = [
    "SpaceRobotPlant_",
    "SpaceRobotPlant",
    "ZeroMomentumPlant_",
    "ZeroMomentumPlant",
    "TipCoordinatePlant_",
    "TipCoordinatePlant",
]


_THESIS_PARAMS = SpaceRobotParams()  # the default robot (Sec. 7.5.1)


def _CheckParams(params):
    """TypeError unless ``params`` is a :class:`SpaceRobotParams`."""
    if not isinstance(params, SpaceRobotParams):
        raise TypeError(f"params must be SpaceRobotParams, got {type(params).__name__}")


@TemplateSystem.define("SpaceRobotPlant_")
def SpaceRobotPlant_(T):
    class Impl(MechanicalPlant_(T)):
        """Free-floating flexible space robot ``M psidd + H + C psidot + K psi = B_u u (+ B_1 u_bar)``
        (7.9), (7.18), (7.36), output (7.16)-(7.17); scalar-generic.

        .. pydrake_system::

            name: SpaceRobotPlant
            input_ports:
            - u
            - u_bar (optional)
            output_ports:
            - state
            - y

        Ports: input ``u``, joint torques ``(2,)`` [N m]; optional input ``u_bar``
        (``spacecraft_input=True``), body-axis forces [N] and torque [N m] on the spacecraft
        ``(3,)``; outputs ``state``, ``x = [psi, psidot]`` ``(18,)`` with
        ``psi = [x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m], and ``y``, the tip relative to the hub of link 1 in the
        body frame ``(2,)`` [m].  Mechanical protocol: :func:`MassMatrix`, :func:`BiasTerm`,
        :func:`InputMatrix` (no ``OutputMatrix``).

        Parameters
        ----------
        params : SpaceRobotParams
            The robot (default: Sec. 7.5.1); kept by scalar conversion.
        spacecraft_input : bool
            Declare the ``u_bar`` input port of the augmented dynamics (7.36) (default False:
            no external forces).

        Raises
        ------
        TypeError
            ``params`` is not a :class:`SpaceRobotParams`.
        """

        _EQUATIONS = Equations(mass_matrix=MassMatrix, bias_term=BiasTerm,
                               input_matrix=InputMatrix, forward_dynamics=ForwardDynamics,
                               output=TipPosition)

        def _construct(self, params: SpaceRobotParams = _THESIS_PARAMS,
                       spacecraft_input: bool = False, converter=None):
            _CheckParams(params)
            self._DeclarePlant(params, converter, num_positions=9, num_inputs=2, num_outputs=2)
            self._spacecraft_input = bool(spacecraft_input)
            self._ubar_port = (self.DeclareVectorInputPort("u_bar", 3)
                               if self._spacecraft_input else None)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, other._spacecraft_input, converter=converter)

        def get_u_bar_input_port(self):
            """The input port ``u_bar`` ``(3,)`` [N, N, N m] (7.36), or None without
            ``spacecraft_input``."""
            return self._ubar_port

        def _Accelerations(self, context, q, v):
            u = self._u_port.Eval(context)
            u_bar = self._ubar_port.Eval(context) if self._ubar_port is not None else None
            return ForwardDynamics(self._params, q, v, u, u_bar)

    return Impl


SpaceRobotPlant = SpaceRobotPlant_[None]


@TemplateSystem.define("ZeroMomentumPlant_")
def ZeroMomentumPlant_(T):
    class Impl(MechanicalPlant_(T)):
        """Zero-momentum reduction of the space robot, ``M_r(r) rdd + c_r(r, rdot) = B u``; exact for
        the full robot at zero linear and angular momentum; scalar-generic.

        .. pydrake_system::

            name: ZeroMomentumPlant
            input_ports:
            - u
            output_ports:
            - state
            - y

        Ports: input ``u``, joint torques ``(2,)`` [N m]; outputs ``state``, ``x = [r, rdot]``
        ``(12,)`` with ``r = [theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m], and
        ``y``, the tip in the body frame ``(2,)`` [m] (7.16)-(7.17).  Mechanical protocol:
        :func:`ReducedMassMatrix`, :func:`ReducedBiasTerm`, :func:`ReducedInputMatrix` (no
        ``OutputMatrix``).

        Parameters
        ----------
        params : SpaceRobotParams
            The robot (default: Sec. 7.5.1); kept by scalar conversion.

        Raises
        ------
        TypeError
            ``params`` is not a :class:`SpaceRobotParams`.
        """

        _EQUATIONS = Equations(mass_matrix=ReducedMassMatrix, bias_term=ReducedBiasTerm,
                               input_matrix=ReducedInputMatrix,
                               forward_dynamics=ReducedForwardDynamics, output=TipPosition)

        def _construct(self, params: SpaceRobotParams = _THESIS_PARAMS, converter=None):
            _CheckParams(params)
            self._DeclarePlant(params, converter, num_positions=6, num_inputs=2, num_outputs=2)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, converter=converter)

    return Impl


ZeroMomentumPlant = ZeroMomentumPlant_[None]


@TemplateSystem.define("TipCoordinatePlant_")
def TipCoordinatePlant_(T):
    class Impl(Plant_(T)):
        """The zero-momentum reduction in the tip coordinates ``s = [y, q]`` (7.41)-(7.43);
        scalar-generic.

        .. pydrake_system::

            name: TipCoordinatePlant
            input_ports:
            - u
            output_ports:
            - state
            - y

        Ports: input ``u``, joint torques ``(2,)`` [N m]; outputs ``state``,
        ``x = [y, q, ydot, qdot]`` ``(12,)``, and ``y = x[:2]`` ``(2,)`` [m] (linear in the state,
        so that the generic reference dynamics of the nonlinear inverse applies).  The chart is
        the inverse-kinematics branch with the virtual elbow angle in ``(0, pi)``.  Where ``y`` is
        out of reach (float evaluation) the time derivatives of the rates are NaN.  Vectorized
        hooks for the nonlinear inverse: :meth:`CalcTimeDerivativesBatch`,
        :meth:`CalcOutputBatch`.

        Parameters
        ----------
        params : SpaceRobotParams
            The robot (default: Sec. 7.5.1), whose ``output`` the chart inverts; kept by scalar
            conversion.

        Raises
        ------
        TypeError
            ``params`` is not a :class:`SpaceRobotParams`.
        """

        def _construct(self, params: SpaceRobotParams = _THESIS_PARAMS, converter=None):
            _CheckParams(params)
            self._DeclarePlant(params, converter, num_positions=6, num_inputs=2, num_outputs=2)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, converter=converter)

        def _TimeDerivatives(self, context, x):
            u = self._u_port.Eval(context)
            if x.dtype == object or np.asarray(u).dtype == object:
                return _TipCoordinateDerivativesGeneric(self._params, x, u)
            return _TipCoordinateDerivativesBatch(self._params, x[:, None], u[:, None])[:, 0]

        def _Output(self, x):
            return x[:2]

        def CalcTimeDerivativesBatch(self, x, u):
            """Vectorized ``xdot (12, K)`` of float ``x (12, K)``, ``u (2, K)``.

            Parameters
            ----------
            x : (12, K) array_like of float
                States ``[y, q, ydot, qdot]`` [m, m/s], one column per sample.
            u : (2, K) array_like of float
                Joint torques [N m].

            Returns
            -------
            (12, K) ndarray
                ``xdot``; the last six rows are NaN in the columns where ``y`` is out of reach.
            """
            return _TipCoordinateDerivativesBatch(self._params, np.asarray(x, dtype=float),
                                                  np.asarray(u, dtype=float))

        def CalcOutputBatch(self, x):
            """Vectorized ``y (2, K)``.

            Parameters
            ----------
            x : (12, K) array_like
                States ``[y, q, ydot, qdot]``, one column per sample.

            Returns
            -------
            (2, K) ndarray
                ``y = x[:2]`` [m] (a copy).
            """
            return np.asarray(x, dtype=float)[:2].copy()

    return Impl


TipCoordinatePlant = TipCoordinatePlant_[None]
