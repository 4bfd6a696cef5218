"""The thesis's robots: scalar-generic Drake plants and their models' equations.

- :mod:`.flexible_joint`: the flexible-joint robot on a wobbly platform (Chapter 5);
- :mod:`.flexible_arm`: the planar N-link flexible arm (Chapter 6), built on the inertial terms of
  a flexible chain (:mod:`.chain`) and the admissible functions of :mod:`.assumed_modes`;
- :mod:`.space_robot`: the free-floating flexible space robot (Chapter 7, Appendix C).

Each module has a frozen parameter dataclass with the thesis's values, the model's equations as
functions of ``(params, q, v)`` and the plants; the main names are re-exported here.
"""

from drake_stableinv.robots.assumed_modes import LinkModes
from drake_stableinv.robots.flexible_arm import (
    FlexibleArm,
    FlexibleArmParams,
    ThreeLinkArmParams,
    TwoLinkParams,
)
from drake_stableinv.robots.flexible_joint import FlexibleJointParams, FlexibleJointPlant
from drake_stableinv.robots.space_robot import (
    SpaceRobotParams,
    SpaceRobotPlant,
    TipCoordinatePlant,
    ZeroMomentumPlant,
)

__all__ = [
    "FlexibleArm",
    "FlexibleArmParams",
    "FlexibleJointParams",
    "FlexibleJointPlant",
    "LinkModes",
    "SpaceRobotParams",
    "SpaceRobotPlant",
    "ThreeLinkArmParams",
    "TipCoordinatePlant",
    "TwoLinkParams",
    "ZeroMomentumPlant",
]
