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

import importlib

__version__ = "0.1.0"

#: Public name -> the module that defines it.  The names are imported on first use (PEP 562), so
#: that ``import drake_stableinv.cli`` is light: the command line starts, and answers Ctrl-C with
#: one line, before pydrake and scipy are loaded.
_EXPORTS = {
    "AnalyzeZeroDynamics": "drake_stableinv.inversion",
    "ComputeStableInverse": "drake_stableinv.inversion",
    "StableInverseResult": "drake_stableinv.inversion",
    "ZeroDynamicsReport": "drake_stableinv.inversion",
    "Cycloidal": "drake_stableinv.trajectories",
    "Quintic": "drake_stableinv.trajectories",
    "MakeFeedforwardDiagram": "drake_stableinv.simulation",
    "SimulateDiagram": "drake_stableinv.simulation",
    "MaxTrackingError": "drake_stableinv.simulation",
    "AccuracyError": "drake_stableinv.exceptions",
    "ConvergenceError": "drake_stableinv.exceptions",
    "CoordinateChartError": "drake_stableinv.exceptions",
    "EffortLimitError": "drake_stableinv.exceptions",
    "NotHyperbolicError": "drake_stableinv.exceptions",
    "PreviewWindowError": "drake_stableinv.exceptions",
    "ReferenceSmoothnessError": "drake_stableinv.exceptions",
    "RelativeDegreeError": "drake_stableinv.exceptions",
    "SolverUnavailableError": "drake_stableinv.exceptions",
    "StableInversionError": "drake_stableinv.exceptions",
    "TimeVaryingSystemError": "drake_stableinv.exceptions",
}

__all__ = [*_EXPORTS, "multibody", "trajectories", "__version__"]


def __getattr__(name):
    """The public names (and the subpackages and modules) of the package, imported on first use."""
    home = _EXPORTS.get(name)
    if home is not None:
        value = getattr(importlib.import_module(home), name)
    elif not name.startswith("_"):
        try:
            value = importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
