"""Optimal tip-trajectory planning for the flexible space robot (thesis Chapter 7, Definition 10).

The trajectory family (7.35), the problem's data and the closed-form linear stable inverse that
evaluates a trajectory (:mod:`~drake_stableinv.planning.linear_inverse`), and the program on
``MathematicalProgram`` with SNOPT or IPOPT (:mod:`~drake_stableinv.planning.space_robot`); the
same program on the exact model's nonlinear inverse (:mod:`~drake_stableinv.planning.exact`,
with the re-linearized inverse and its implicit-function-theorem gradients in
:mod:`~drake_stableinv.planning.exact_inverse`).
"""

from drake_stableinv.planning.exact import (
    EXACT_DURATION_BOUNDS,
    ExactPlanningResult,
    PlanExactTrajectory,
)
from drake_stableinv.planning.exact_inverse import (
    EvaluateExactMove,
    ExactGrid,
    MoveEvaluation,
)
from drake_stableinv.planning.linear_inverse import (
    THESIS_P_STAR,
    THESIS_TABLE_7_1,
    THESIS_TF_STAR_MINUS_T0,
    EvaluateTrajectory,
    LinearInverseModel,
    NormalizedCoefficients,
    PlanningProblem,
    SeriesReference,
    SinusoidCoefficients,
    TrajectoryEvaluation,
)
from drake_stableinv.planning.space_robot import PlanningResult, PlanTrajectory, SolverAvailable

__all__ = [
    "PlanningProblem",
    "SeriesReference",
    "LinearInverseModel",
    "TrajectoryEvaluation",
    "EvaluateTrajectory",
    "PlanningResult",
    "PlanTrajectory",
    "SolverAvailable",
    "SinusoidCoefficients",
    "NormalizedCoefficients",
    "THESIS_P_STAR",
    "THESIS_TF_STAR_MINUS_T0",
    "THESIS_TABLE_7_1",
    "PlanExactTrajectory",
    "ExactPlanningResult",
    "EXACT_DURATION_BOUNDS",
    "EvaluateExactMove",
    "ExactGrid",
    "MoveEvaluation",
]
