"""Stable-inversion algorithms (robot-agnostic).

:func:`ComputeStableInverse` is the entry point (the methods in :data:`METHODS`; the options of the
nonlinear ones in :class:`NonlinearOptions`; discrete-time systems and sampled data,
``sample_period=T``, in :data:`DISCRETE_METHODS`, a :class:`DiscreteStableInverseResult`);
:func:`AnalyzeZeroDynamics` reports the relative degree and the zero dynamics at an equilibrium.
A model plugs in through the :class:`MechanicalModel` methods or a hand-made
:class:`ReferenceDynamics`; a ``MultibodyPlant`` and outputs nonlinear in the state are recognized
(:class:`MechanicalOutputReferenceDynamics`, :class:`NormalFormReferenceDynamics`).  Every result
carries an a-posteriori error estimate (:class:`InverseVerification`, from between its samples).
"""

from drake_stableinv.inversion.analysis import (
    AnalyzeZeroDynamics,
    LinearNormalForm,
    ZeroDynamicsReport,
)
from drake_stableinv.inversion.api import METHODS, ComputeStableInverse
from drake_stableinv.inversion.discrete import DISCRETE_METHODS
from drake_stableinv.inversion.discrete_analysis import (
    DiscreteZeroDynamicsReport,
    GetDiscreteStateVector,
    InvariantZeros,
    SetDiscreteStateVector,
)
from drake_stableinv.inversion.discrete_result import DiscreteStableInverseResult, SimulateHeldInput
from drake_stableinv.inversion.mechanical import IsMechanicalModel, MechanicalModel
from drake_stableinv.inversion.normal_form import (
    MechanicalOutputReferenceDynamics,
    NormalFormReferenceDynamics,
)
from drake_stableinv.inversion.options import NonlinearOptions
from drake_stableinv.inversion.reference_dynamics import ReferenceDynamics, ReferenceEvaluation
from drake_stableinv.inversion.result import StableInverseResult
from drake_stableinv.inversion.verification import InverseVerification

__all__ = [
    "AnalyzeZeroDynamics",
    "ComputeStableInverse",
    "DISCRETE_METHODS",
    "DiscreteStableInverseResult",
    "DiscreteZeroDynamicsReport",
    "GetDiscreteStateVector",
    "InvariantZeros",
    "InverseVerification",
    "IsMechanicalModel",
    "LinearNormalForm",
    "METHODS",
    "MechanicalModel",
    "MechanicalOutputReferenceDynamics",
    "NonlinearOptions",
    "NormalFormReferenceDynamics",
    "ReferenceDynamics",
    "ReferenceEvaluation",
    "SetDiscreteStateVector",
    "SimulateHeldInput",
    "StableInverseResult",
    "ZeroDynamicsReport",
]
