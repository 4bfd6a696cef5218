"""drake-stableinv: stable inversion of non-minimum-phase systems on Drake.

The core API: :func:`AnalyzeZeroDynamics` (relative degree and zero dynamics at an equilibrium),
:func:`ComputeStableInverse` (the bounded, non-causal inverse ``(x_d, u_d)`` of a reference
output, a :class:`StableInverseResult`), references (:class:`Cycloidal`, :class:`Quintic`, any
Drake ``Trajectory``, :func:`drake_stableinv.trajectories.SmoothReference` of samples), outputs of a
``MultibodyPlant`` (:mod:`drake_stableinv.multibody`), the feedforward diagram and the simulation runner
(:func:`MakeFeedforwardDiagram`, :func:`SimulateDiagram`), and the exceptions.  The thesis's
robots are in :mod:`drake_stableinv.robots`, the tracking controllers in
:mod:`drake_stableinv.control`, the chapters' experiments in :mod:`drake_stableinv.chapters`.
"""

from drake_stableinv import multibody, trajectories
from drake_stableinv.exceptions import (
    ConvergenceError,
    CoordinateChartError,
    NotHyperbolicError,
    PreviewWindowError,
    ReferenceSmoothnessError,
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
from drake_stableinv.simulation import MakeFeedforwardDiagram, MaxTrackingError, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal, Quintic

__version__ = "0.1.0"

__all__ = [
    "AnalyzeZeroDynamics",
    "ComputeStableInverse",
    "StableInverseResult",
    "ZeroDynamicsReport",
    "Cycloidal",
    "Quintic",
    "MakeFeedforwardDiagram",
    "SimulateDiagram",
    "MaxTrackingError",
    "ConvergenceError",
    "CoordinateChartError",
    "NotHyperbolicError",
    "PreviewWindowError",
    "ReferenceSmoothnessError",
    "RelativeDegreeError",
    "SolverUnavailableError",
    "StableInversionError",
    "multibody",
    "trajectories",
    "__version__",
]
