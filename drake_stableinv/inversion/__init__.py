"""Stable-inversion algorithms (robot-agnostic)."""

from drake_stableinv.inversion.analysis import (
    AnalyzeZeroDynamics,
    LinearNormalForm,
    ZeroDynamicsReport,
)
from drake_stableinv.inversion.api import ComputeStableInverse
from drake_stableinv.inversion.mechanical import IsMechanicalModel, MechanicalModel
from drake_stableinv.inversion.result import StableInverseResult

__all__ = [
    "AnalyzeZeroDynamics",
    "ComputeStableInverse",
    "IsMechanicalModel",
    "LinearNormalForm",
    "MechanicalModel",
    "StableInverseResult",
    "ZeroDynamicsReport",
]

# Registers the nonlinear methods "min_energy" and "sweep" of ComputeStableInverse.
from drake_stableinv.inversion import nonlinear  # noqa: E402, F401
