"""The chapters' comparators: robot-specific tracking controllers that stable inversion is measured
against (they know their robot's model; :mod:`drake_stableinv.control` does not).

- :mod:`~drake_stableinv.baselines.computed_torque`: computed torque on the rigid model of the
  flexible arm (thesis (6.71), Ch. 6).
- :mod:`~drake_stableinv.baselines.io_linearization`: input/output linearization of the
  flexible-joint robot's reduced model (thesis Fig. 5.3, Ch. 5).
- :mod:`~drake_stableinv.baselines.zpetc`: Tomizuka's zero phase error tracking controller (1987),
  the comparator of discrete-time stable inversion.
"""

from drake_stableinv.baselines.computed_torque import (
    ComputedTorqueController,
    ComputedTorqueController_,
    MakeComputedTorqueDiagram,
    MakeFeedforwardTrajectory,
    RigidInverseDynamics,
    RigidModelParams,
)
from drake_stableinv.baselines.io_linearization import (
    IoLinearizationGains,
    MakeIoLinearizationDiagram,
    ReducedModelAccelerations,
    ReducedModelIoLinearization,
    ReducedModelIoLinearization_,
    ReducedModelOutputDerivatives,
    ReducedModelState,
)
from drake_stableinv.baselines.zpetc import MakeZpetc, ZpetcFilter, ZpetcInverse, ZpetcResult

__all__ = [
    "ComputedTorqueController",
    "ComputedTorqueController_",
    "IoLinearizationGains",
    "MakeComputedTorqueDiagram",
    "MakeFeedforwardTrajectory",
    "MakeIoLinearizationDiagram",
    "MakeZpetc",
    "ReducedModelAccelerations",
    "ReducedModelIoLinearization",
    "ReducedModelIoLinearization_",
    "ReducedModelOutputDerivatives",
    "ReducedModelState",
    "RigidInverseDynamics",
    "RigidModelParams",
    "ZpetcFilter",
    "ZpetcInverse",
    "ZpetcResult",
]
