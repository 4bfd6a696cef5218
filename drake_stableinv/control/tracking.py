"""Stable-inversion tracking controllers as Drake diagrams (thesis Sec. 4.1, Fig. 4.1).

Approach II: ``u = u_d + gamma(x) - gamma(x_d)`` with the feedforward ``u_d`` and the desired
state ``x_d`` from ``TrajectorySource``s.  With a linear feedback on measured coordinates,
``gamma(x) = -K x`` with ``K = [Kp S_q, Kd S_v]`` (a PD law on ``z = S_q q`` and its rate), this is

    u = u_d + Kp (z_d - z) + Kd (zdot_d - zdot),

built from Drake primitives (``MatrixGain``, ``Adder``) so that the whole diagram stays
scalar-convertible and linearizable.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput, MatrixGain

from drake_stableinv.inversion.analysis import SelectPorts

__all__ = ["PdGains", "MakeApproachIIDiagram", "TrackingDiagram"]


@dataclass(frozen=True)
class PdGains:
    """A PD law on measured coordinates ``z = S q`` of a mechanical state ``x = [q, v]``.

    Parameters
    ----------
    S : (k, n_q) ndarray
        Selection of the measured coordinates (e.g. joint angles, or ``theta_r - theta_p``).
    Kp, Kd : (n_u, k) ndarray
        Proportional [N m / rad] and derivative [N m s / rad] gains.
    """

    S: np.ndarray
    Kp: np.ndarray
    Kd: np.ndarray

    def StateGain(self) -> np.ndarray:
        """``K = [Kp S, Kd S]`` such that ``gamma(x) = -K x``, shape ``(n_u, 2 n_q)``."""
        S = np.atleast_2d(np.asarray(self.S, dtype=float))
        Kp = np.atleast_2d(np.asarray(self.Kp, dtype=float))
        Kd = np.atleast_2d(np.asarray(self.Kd, dtype=float))
        if Kp.shape != Kd.shape or Kp.shape[1] != S.shape[0]:
            raise ValueError(
                f"gains: Kp {Kp.shape} and Kd {Kd.shape} must both be (n_u, {S.shape[0]})"
            )
        return np.hstack([Kp @ S, Kd @ S])


@dataclass
class TrackingDiagram:
    """A built tracking diagram and its loggers.

    Attributes
    ----------
    diagram : Diagram
        Subsystems ``plant``, ``u_d``, ``x_d``, ``feedback``; exported output ``y``.
    loggers : dict
        ``"y"``, ``"x"`` and ``"u"`` ``VectorLogSink``s.
    K : (n_u, n_x) ndarray
        State-feedback gain of ``gamma``.
    """

    diagram: object
    loggers: dict
    K: np.ndarray


def MakeApproachIIDiagram(plant, result, gains, *, input_port=None, output_port=None,
                          state_port="state", log_period=1e-3) -> TrackingDiagram:
    """Approach II (4.4): ``u = u_d - K (x - x_d)`` around the plant.

    Parameters
    ----------
    plant : System
        Plant with input ``u``, output ``y`` and a full-state output ``state_port``.
    result : StableInverseResult
        Supplies ``u_d`` and ``x_d`` as ``TrajectorySource``s.
    gains : PdGains or (n_u, n_x) ndarray
        The feedback; a matrix is used as ``K`` directly.
    input_port, output_port : int, str or None
        As :func:`drake_stableinv.inversion.analysis.SelectPorts`.
    state_port : str
        Name of the plant's full-state output.
    log_period : float
        Logger period [s].

    Returns
    -------
    TrackingDiagram
    """
    K = gains.StateGain() if isinstance(gains, PdGains) else np.atleast_2d(np.asarray(gains, float))
    u_port, y_port = SelectPorts(plant, input_port, output_port)
    x_port = plant.GetOutputPort(state_port)
    if K.shape != (u_port.size(), x_port.size()):
        raise ValueError(
            f"gains: the state feedback must be ({u_port.size()}, {x_port.size()}), got {K.shape}"
        )
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant)
    u_d = builder.AddNamedSystem("u_d", result.MakeFeedforwardSource())
    x_d = builder.AddNamedSystem("x_d", result.MakeDesiredStateSource())
    gain_d = builder.AddNamedSystem("gamma_x_d", MatrixGain(K))
    gain_x = builder.AddNamedSystem("gamma_x", MatrixGain(-K))
    add = builder.AddNamedSystem("feedback", Adder(3, u_port.size()))
    builder.Connect(x_d.get_output_port(), gain_d.get_input_port())
    builder.Connect(x_port, gain_x.get_input_port())
    builder.Connect(u_d.get_output_port(), add.get_input_port(0))
    builder.Connect(gain_d.get_output_port(), add.get_input_port(1))
    builder.Connect(gain_x.get_output_port(), add.get_input_port(2))
    builder.Connect(add.get_output_port(), u_port)
    builder.ExportOutput(y_port, "y")
    loggers = {
        "y": LogVectorOutput(y_port, builder, log_period),
        "x": LogVectorOutput(x_port, builder, log_period),
        "u": LogVectorOutput(add.get_output_port(), builder, log_period),
    }
    diagram = builder.Build()
    diagram.set_name("approach_II")
    return TrackingDiagram(diagram, loggers, K)
