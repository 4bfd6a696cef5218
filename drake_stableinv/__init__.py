"""drake-stableinv: stable inversion of non-minimum-phase systems on Drake.

The core API: :func:`AnalyzeZeroDynamics` (relative degree and zero dynamics at an equilibrium)
and :func:`ComputeStableInverse` (the bounded, non-causal inverse ``(x_d, u_d)`` of a reference
output), with the exceptions of :mod:`drake_stableinv.exceptions`.
"""

from drake_stableinv import trajectories
from drake_stableinv.exceptions import (
    ConvergenceError,
    NotHyperbolicError,
    PreviewWindowError,
    RelativeDegreeError,
    SolverUnavailableError,
    StableInversionError,
)
from drake_stableinv.inversion import (
    AnalyzeZeroDynamics,
    ComputeStableInverse,
    StableInverseResult,
    ZeroDynamicsReport,
)

__version__ = "0.1.0"

__all__ = [
    "AnalyzeZeroDynamics",
    "ComputeStableInverse",
    "ConvergenceError",
    "NotHyperbolicError",
    "PreviewWindowError",
    "RelativeDegreeError",
    "SolverUnavailableError",
    "StableInverseResult",
    "StableInversionError",
    "ZeroDynamicsReport",
    "trajectories",
    "__version__",
]
