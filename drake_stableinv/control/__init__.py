"""Tracking control around a stable inverse (thesis Ch. 4): Approach I and II, the robust term.

- :mod:`~drake_stableinv.control.approaches`: the tracking diagrams of Sec. 4.1 (Fig. 4.1) for any
  plant and any static feedback ``gamma`` (gains or a Drake system).
- :mod:`~drake_stableinv.control.robust`: the robust term ``nu_0`` for matched uncertainty
  (Sec. 4.3, Theorems 8 and 9) and test uncertainties.
"""

from drake_stableinv.control.approaches import (
    CloneSystem,
    ComputeApproachIInverse,
    EvalFeedback,
    MakeApproachIDiagram,
    MakeApproachIIDiagram,
    MakeLinearPlant,
    MakeStabilizedPlant,
    PdFeedback,
    PdGains,
    TrackingDiagram,
)
from drake_stableinv.control.robust import (
    InputMatrixFromSystem,
    LinearizedErrorDynamics,
    LyapunovMatrix,
    MakeRobustTerm,
    MatchedUncertainty,
    MechanicalInputMatrix,
    RobustTerm,
)

__all__ = [
    "CloneSystem",
    "ComputeApproachIInverse",
    "EvalFeedback",
    "InputMatrixFromSystem",
    "LinearizedErrorDynamics",
    "LyapunovMatrix",
    "MakeApproachIDiagram",
    "MakeApproachIIDiagram",
    "MakeLinearPlant",
    "MakeRobustTerm",
    "MakeStabilizedPlant",
    "MatchedUncertainty",
    "MechanicalInputMatrix",
    "PdFeedback",
    "PdGains",
    "RobustTerm",
    "TrackingDiagram",
]
