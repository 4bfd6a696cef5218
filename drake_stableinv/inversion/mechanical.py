"""The bridge between mechanical robot models and the inversion algorithms.

A robot model that is a mechanical system

    M(q) vdot + c(q, v) = B u,        y = C q,        x = [q, v],

with a constant input matrix ``B`` and a linear output ``y = C q`` can expose these five methods
(duck typing: a robot module never imports this one).  The ``"sweep"`` method of
:func:`drake_stableinv.ComputeStableInverse` (thesis Appendix A) then builds the reference
(internal) dynamics of the model generically, so that no robot needs hand-derived inverse dynamics.
"""

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["MechanicalModel", "IsMechanicalModel"]


@runtime_checkable
class MechanicalModel(Protocol):
    """Structural protocol of a mechanical model ``M(q) vdot + c(q, v) = B u``, ``y = C q``.

    The methods accept ``float`` or ``AutoDiffXd`` (object) arrays and return arrays of the same
    scalar type.
    """

    def num_positions(self) -> int:
        """Number of generalized coordinates ``n_q`` (the state is ``[q, v]``, size ``2 n_q``)."""
        ...

    def MassMatrix(self, q: np.ndarray) -> np.ndarray:
        """Mass matrix ``M(q)``, ``(n_q, n_q)``, symmetric positive definite.

        Parameters
        ----------
        q : (n_q,) ndarray
            Generalized coordinates.
        """
        ...

    def BiasTerm(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``c(q, v)``, ``(n_q,)``: Coriolis/centrifugal, stiffness, damping (and gravity) terms,
        on the left-hand side, so that ``M(q) vdot + c(q, v) = B u``.

        Parameters
        ----------
        q, v : (n_q,) ndarray
            Generalized coordinates and velocities.
        """
        ...

    def InputMatrix(self) -> np.ndarray:
        """Constant input matrix ``B``, ``(n_q, n_u)``."""
        ...

    def OutputMatrix(self) -> np.ndarray:
        """Constant output matrix ``C``, ``(n_y, n_q)``, with ``y = C q``."""
        ...


def IsMechanicalModel(obj) -> bool:
    """Whether ``obj`` provides the :class:`MechanicalModel` methods (all five callable).

    Parameters
    ----------
    obj : object
        E.g. a plant.

    Returns
    -------
    bool
    """
    return all(
        callable(getattr(obj, name, None))
        for name in ("num_positions", "MassMatrix", "BiasTerm", "InputMatrix", "OutputMatrix")
    )
