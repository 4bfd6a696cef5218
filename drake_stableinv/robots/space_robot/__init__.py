"""Planar free-floating flexible space robot (thesis Chapter 7, Appendix C).

A rigid spacecraft (mass ``m_x0``, inertia ``i_x0`` about its mass centre) carries the two-link
flexible arm of :mod:`drake_stableinv.robots.flexible_arm` (its inertial terms
:func:`~drake_stableinv.robots.chain.ArmInertialTerms` on a
:class:`~drake_stableinv.robots.chain.FloatingBase`), with the clamped-free admissible functions
(7.2)-(7.3), two per link.

Coordinates (7.4)-(7.5): ``psi = [x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]`` (world
position of the spacecraft mass centre [m], its attitude [rad], joint angles [rad], modal
coordinates [m]); state ``x = [psi, psidot]`` (18).  Equations of motion (7.6)-(7.15), (7.36):

    M(psi) psidd + H(psi, psid) + C psid + K psi = B_u u + B_1(theta0) u_bar.

The modules:

- :mod:`.params`: :class:`SpaceRobotParams` (Sec. 7.5.1) and the model data derived from them;
- :mod:`.dynamics`: ``M``, ``H``, ``K``, ``C``, ``B_u``, ``B_1``, forward dynamics, momenta,
  energies, Appendix C's mass matrix (C.1)-(C.7);
- :mod:`.geometry`: the output (7.16)-(7.17), its Jacobian and velocity product, the inverse
  kinematics (7.41)-(7.43), outlines for drawing;
- :mod:`.reduction`: the exact zero-momentum reduction ``M_r(r) rdd + c_r(r, rd) = B u``
  (``r = [theta1, theta2, q11, q12, q21, q22]``), the spacecraft rates, the decoupling matrix, the
  tip coordinates ``s = [y, q]``, the linearizations and the thesis's construction (7.46)-(7.51);
- :mod:`.plants`: :class:`SpaceRobotPlant` (the full 18-state model), :class:`ZeroMomentumPlant`
  (the reduced 12-state model) and :class:`TipCoordinatePlant` (the reduced model in ``s``, where
  the output is linear in the state, for the nonlinear inverse).
"""

from drake_stableinv.robots.space_robot.dynamics import (
    AppendixCMassMatrix,
    BiasTerm,
    DampingMatrix,
    ForwardDynamics,
    InertialTerms,
    InputMatrix,
    KineticEnergy,
    MassMatrix,
    Momentum,
    PotentialEnergy,
    SpacecraftInputMatrix,
    StiffnessMatrix,
)
from drake_stableinv.robots.space_robot.geometry import (
    ArmPolylines,
    InverseKinematics,
    SpacecraftOutline,
    TipJacobian,
    TipPosition,
    TipVelocityProduct,
)
from drake_stableinv.robots.space_robot.params import NUM_POSITIONS, NUM_REDUCED, SpaceRobotParams
from drake_stableinv.robots.space_robot.plants import (
    SpaceRobotPlant,
    SpaceRobotPlant_,
    TipCoordinatePlant,
    TipCoordinatePlant_,
    ZeroMomentumPlant,
    ZeroMomentumPlant_,
)
from drake_stableinv.robots.space_robot.reduction import (
    DecouplingMatrix,
    FullStateFromReduced,
    LinearZeroDynamics,
    ReducedBiasTerm,
    ReducedForwardDynamics,
    ReducedFromTipCoordinates,
    ReducedInputMatrix,
    ReducedLinearization,
    ReducedMassMatrix,
    SpacecraftRates,
    SpacecraftVelocityJacobian,
    ThesisLinearZeroDynamics,
    TipCoordinatesFromReduced,
)

__all__ = [
    "NUM_POSITIONS",
    "NUM_REDUCED",
    "AppendixCMassMatrix",
    "ArmPolylines",
    "BiasTerm",
    "DampingMatrix",
    "DecouplingMatrix",
    "ForwardDynamics",
    "FullStateFromReduced",
    "InertialTerms",
    "InputMatrix",
    "InverseKinematics",
    "KineticEnergy",
    "LinearZeroDynamics",
    "MassMatrix",
    "Momentum",
    "PotentialEnergy",
    "ReducedBiasTerm",
    "ReducedForwardDynamics",
    "ReducedFromTipCoordinates",
    "ReducedInputMatrix",
    "ReducedLinearization",
    "ReducedMassMatrix",
    "SpaceRobotParams",
    "SpaceRobotPlant",
    "SpaceRobotPlant_",
    "SpacecraftInputMatrix",
    "SpacecraftOutline",
    "SpacecraftRates",
    "SpacecraftVelocityJacobian",
    "StiffnessMatrix",
    "ThesisLinearZeroDynamics",
    "TipCoordinatePlant",
    "TipCoordinatePlant_",
    "TipCoordinatesFromReduced",
    "TipJacobian",
    "TipPosition",
    "TipVelocityProduct",
    "ZeroMomentumPlant",
    "ZeroMomentumPlant_",
]
