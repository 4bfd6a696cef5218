"""Stable-inversion algorithms (robot-agnostic).

:func:`ComputeStableInverse` is the entry point (the methods in :data:`METHODS`; the options of the
nonlinear ones in :class:`NonlinearOptions`); :func:`AnalyzeZeroDynamics` reports the relative
degree and the zero dynamics at an equilibrium.  A model plugs in through the
:class:`MechanicalModel` methods or a hand-made :class:`ReferenceDynamics`.  Every result carries
an a-posteriori error estimate (:class:`InverseVerification`, from between its samples).
"""

from drake_stableinv.inversion.analysis import (
    AnalyzeZeroDynamics,
    LinearNormalForm,
    ZeroDynamicsReport,
)
from drake_stableinv.inversion.api import METHODS, ComputeStableInverse
from drake_stableinv.inversion.mechanical import IsMechanicalModel, MechanicalModel
from drake_stableinv.inversion.options import NonlinearOptions
from drake_stableinv.inversion.reference_dynamics import ReferenceDynamics, ReferenceEvaluation
from drake_stableinv.inversion.result import StableInverseResult
from drake_stableinv.inversion.verification import InverseVerification

__all__ = [
    "AnalyzeZeroDynamics",
    "ComputeStableInverse",
    "InverseVerification",
    "IsMechanicalModel",
    "LinearNormalForm",
    "METHODS",
    "MechanicalModel",
    "NonlinearOptions",
    "ReferenceDynamics",
    "ReferenceEvaluation",
    "StableInverseResult",
    "ZeroDynamicsReport",
]
