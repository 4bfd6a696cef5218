"""Actuator effort limits of a ``MultibodyPlant`` whose actuation input is the inversion input.

A continuous ``MultibodyPlant`` clamps each actuator's input to its effort limit (a URDF's
``<limit effort="...">``, ``JointActuator::effort_limit()``): inside the limits the plant is
control-affine and the inverses apply; beyond them it saturates and no input tracks ``y_d``
exactly.  :func:`EffortLimits` finds the limits of the inversion input (when it is the plant's
actuation input, on the plant or exported from a Diagram), :func:`ProbeScales` keeps the
structure checks' test inputs inside them, and :func:`CheckEffortLimits` refuses an inverse
whose ``u_d`` leaves them, naming the actuator.
"""

import functools

import numpy as np
from pydrake.multibody.plant import MultibodyPlant_
from pydrake.systems.framework import Diagram_, InputPortIndex

from drake_stableinv.exceptions import EffortLimitError
from drake_stableinv.inversion._reuse import _PerObject

__all__ = ["ActuatorLimits", "EffortLimits", "ProbeScales", "CheckEffortLimits"]

#: Test inputs of the structure checks stay within this fraction of the room to the limits
#: (standard-normal deviations: 3 sigma is 0.3 of the room, and the affinity test doubles them).
_PROBE_FRACTION = 0.1


def EffortLimits(system, u_port):
    """``(limits (m,), names)`` of the inversion input ``u_port`` when it is a continuous
    ``MultibodyPlant``'s actuation input (the plant's own port, or a Diagram's input exported from
    it at any depth) and some actuator has a finite effort limit; else None.

    Parameters
    ----------
    system : System
    u_port : InputPort
        An input port of ``system``.

    Returns
    -------
    tuple of ((m,) ndarray, list of str) or None
        The limits [N m or N] in the order of the port (``inf`` where an actuator has none) and
        the actuators' names.
    """
    return _PerObject(system, ("effort_limits", int(u_port.get_index())),
                      functools.partial(_Find, system, int(u_port.get_index())))


def _Find(system, index):
    while isinstance(system, Diagram_[float]):
        locators = system.GetInputPortLocators(InputPortIndex(index))
        if len(locators) != 1:
            return None
        system, index = locators[0][0], int(locators[0][1])
    if not isinstance(system, MultibodyPlant_[float]) or system.time_step() > 0:
        return None
    if index != int(system.get_actuation_input_port().get_index()):
        return None
    limits, names = ActuatorLimits(system)
    if not np.any(np.isfinite(limits)):
        return None
    return limits, names


def ActuatorLimits(plant):
    """``(limits (n_u,), names)``: the effort limits [N m or N] of ``plant``'s actuators in the
    order of its actuation input (``inf`` where there is none) and the actuators' names."""
    actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
    return np.array([float(a.effort_limit()) for a in actuators]), [a.name() for a in actuators]


def ProbeScales(system, u_port, u0):
    """``(m,)`` scales of the random test inputs ``u0 + s * N(0, 1)`` that keep them inside the
    effort limits (ones without limits).

    Raises
    ------
    EffortLimitError
        ``u0`` itself is at or beyond a limit (the start needs a saturated actuator).
    """
    u0 = np.asarray(u0, dtype=float).reshape(-1)
    found = EffortLimits(system, u_port)
    if found is None or found[0].size != u0.size:
        return np.ones(u0.size)
    limits, names = found
    room = limits - np.abs(u0)
    if np.any(room <= 0):
        j = int(np.argmin(room))
        raise EffortLimitError(
            f"the start needs actuator {names[j]!r} at {u0[j]:.6g}, at or beyond its effort limit "
            f"{limits[j]:.6g}: the plant saturates there. Start where the actuators can hold "
            "the plant, or raise the limit (the model's effort limit)")
    return np.minimum(1.0, _PROBE_FRACTION * room)


def CheckEffortLimits(system, u_port, times, u):
    """Refuse samples ``u (m, K)`` at ``times (K,)`` [s] beyond the effort limits.

    Raises
    ------
    EffortLimitError
        Some ``|u_j|`` exceeds actuator ``j``'s limit: the plant saturates there, and the
        inverse of the unsaturated plant is not what it does.
    """
    found = EffortLimits(system, u_port)
    if found is None:
        return
    limits, names = found
    u = np.asarray(u, dtype=float)
    if u.shape[0] != limits.size:
        return
    finite = np.isfinite(limits)
    if not np.any(np.abs(u[finite]) > limits[finite, None]):
        return
    rel = np.full(u.shape, -np.inf)
    rel[finite] = np.abs(u[finite]) / limits[finite, None]
    j, k = np.unravel_index(int(np.argmax(rel)), rel.shape)
    over = np.nonzero(rel[j] > 1.0)[0]
    times = np.asarray(times, dtype=float)
    end = "; holding the end of the move needs it" if over[-1] == u.shape[1] - 1 else ""
    raise EffortLimitError(
        f"u_d exceeds the effort limit of actuator {names[j]!r}: |u| = {abs(u[j, k]):.6g} at "
        f"t = {times[k]:.6g} s (limit {limits[j]:.6g}, exceeded from {times[over[0]]:.6g} s to "
        f"{times[over[-1]]:.6g} s{end}); the plant saturates there and no "
        "input tracks y_d exactly. Use a slower or smaller move, or raise the limit (the model's "
        "effort limit)")
