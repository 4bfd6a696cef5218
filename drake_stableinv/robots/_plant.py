"""The Drake system shared by the robots' plants: state, ports, accessors, mechanical protocol.

Each robot plant is a ``TemplateSystem`` whose instantiation ``Impl`` derives from
:func:`Plant_` ``(T)`` (continuous state of one vector, input port ``u``, output ports ``state``
and ``y``) or from :func:`MechanicalPlant_` ``(T)``, which adds ``x = [q, v]``, ``vdot`` from the
model's forward dynamics and the methods ``num_positions``, ``MassMatrix``, ``BiasTerm``,
``InputMatrix`` of the protocol of :mod:`drake_stableinv.inversion.mechanical` (duck typing: the
robots never import the inversion).  ``Impl`` keeps the recipe: it defines ``_construct`` (which
calls :meth:`_DeclarePlant`) and ``_construct_copy``.
"""

import functools
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from pydrake.systems.framework import ContinuousStateIndex, LeafSystem_

__all__ = ["Equations", "Plant_", "MechanicalPlant_"]


class Equations(NamedTuple):
    """A mechanical model's equations, functions of ``params`` first (one source of truth)."""

    mass_matrix: Callable  # (params, q) -> M (n, n)
    bias_term: Callable  # (params, q, v) -> c (n,)
    input_matrix: Callable  # (params) -> B (n, m)
    forward_dynamics: Callable  # (params, q, v, u) -> vdot (n,)
    output: Callable  # (params, q) -> y


@functools.cache
def Plant_(T):
    """The base class of the robots' plants for the scalar type ``T``."""

    class Plant(LeafSystem_[T]):
        """Continuous state, input ``u``, outputs ``state`` and ``y`` (from ``_Output(x)``);
        subclasses define ``_TimeDerivatives(context, x)`` and ``_Output(x)``."""

        def _DeclarePlant(self, params, converter, num_positions, num_inputs, num_outputs):
            """Initialize the LeafSystem, keep ``params``, declare ``x = [q, v]`` and the ports."""
            LeafSystem_[T].__init__(self, converter)
            self._params = params
            self._nq = num_positions
            self.DeclareContinuousState(num_positions, num_positions, 0)
            self._u_port = self.DeclareVectorInputPort("u", num_inputs)
            self._state_port = self.DeclareStateOutputPort("state", ContinuousStateIndex(0))
            self._y_port = self.DeclareVectorOutputPort(
                "y", num_outputs, self._CalcY, prerequisites_of_calc={self.all_state_ticket()})

        def get_u_input_port(self):
            """The input port ``u`` (the plant's class docstring gives its size and units)."""
            return self._u_port

        def get_state_output_port(self):
            """The output port ``state``, the whole continuous state."""
            return self._state_port

        def get_y_output_port(self):
            """The output port ``y`` (the plant's class docstring gives its size and units)."""
            return self._y_port

        def params(self):
            """The parameters (kept by scalar conversion)."""
            return self._params

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            derivatives.get_mutable_vector().SetFromVector(self._TimeDerivatives(context, x))

        def _CalcY(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            output.SetFromVector(self._Output(x))

    return Plant


@functools.cache
def MechanicalPlant_(T):
    """The base class of the mechanical plants ``M(q) vdot + c(q, v) = B u`` for the scalar type
    ``T``; a subclass sets the class attribute ``_EQUATIONS`` (:class:`Equations`)."""

    class MechanicalPlant(Plant_(T)):
        """``x = [q, v]``, ``vdot`` from ``_EQUATIONS.forward_dynamics``, ``y`` from
        ``_EQUATIONS.output``, and the mechanical protocol's methods."""

        _EQUATIONS: Equations

        def _TimeDerivatives(self, context, x):
            q, v = x[:self._nq], x[self._nq:]
            return np.concatenate([v, self._Accelerations(context, q, v)])

        def _Accelerations(self, context, q, v):
            return self._EQUATIONS.forward_dynamics(self._params, q, v, self._u_port.Eval(context))

        def _Output(self, x):
            return self._EQUATIONS.output(self._params, x[:self._nq])

        def num_positions(self) -> int:
            """The number of generalized coordinates ``n`` (the state is ``[q, v]``, ``2 n``)."""
            return self._nq

        def MassMatrix(self, q):
            """The model's mass matrix ``M(q)`` with this plant's parameters.

            Parameters
            ----------
            q : (n,) array_like (float, AutoDiffXd or Expression)
                Generalized coordinates (the plant's class docstring gives the layout and units).

            Returns
            -------
            (n, n) ndarray
                Symmetric positive definite, of the scalar type of ``q``.
            """
            return self._EQUATIONS.mass_matrix(self._params, q)

        def BiasTerm(self, q, v):
            """The model's bias term ``c(q, v)``, so that ``M(q) vdot + c(q, v) = B u``.

            Parameters
            ----------
            q, v : (n,) array_like (float, AutoDiffXd or Expression)
                Generalized coordinates and their rates.

            Returns
            -------
            (n,) ndarray
            """
            return self._EQUATIONS.bias_term(self._params, q, v)

        def InputMatrix(self):
            """The model's constant input matrix ``B``, ``(n, m)``."""
            return self._EQUATIONS.input_matrix(self._params)

    return MechanicalPlant
