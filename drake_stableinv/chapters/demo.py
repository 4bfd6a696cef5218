"""Demonstration of the exact linear stable inverse on a non-minimum-phase LTI system.

The plant is ``G(s) = 10 (s^2 - s + 4) / ((s^2 + 0.4 s + 9)(s^2 + 0.6 s + 25))``: relative
degree 2 and a pair of unstable zeros ``0.5 +- 1.936j``, so the classical causal inverse diverges
like ``exp(0.5 t)``.  The stable inverse of a cycloidal move of the output from 0 to 1 on
``[0, 2]`` s starts acting before ``t0`` (pre-actuation) and replays the output exactly.
"""

from dataclasses import dataclass

import numpy as np
import scipy.signal
from pydrake.systems.primitives import LinearSystem

from drake_stableinv.inversion import AnalyzeZeroDynamics, ComputeStableInverse
from drake_stableinv.simulation import MakeFeedforwardDiagram, MaxTrackingError, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal

__all__ = ["MakeDemoPlant", "DemoExperiment", "Run", "Report", "Plot"]


def MakeDemoPlant() -> LinearSystem:
    """The demo plant as a Drake ``LinearSystem`` (controllable canonical form)."""
    num = 10.0 * np.array([1.0, -1.0, 4.0])
    den = np.polymul([1.0, 0.4, 9.0], [1.0, 0.6, 25.0])
    A, B, C, D = scipy.signal.tf2ss(num, den)
    plant = LinearSystem(A, B, C, D)
    plant.set_name("nmp_demo")
    return plant


@dataclass
class DemoExperiment:
    """Everything :func:`Run` computed.

    Attributes
    ----------
    plant : LinearSystem
    reference : Cycloidal
    zero_dynamics : ZeroDynamicsReport
    inverse : StableInverseResult
    log : SimulationLog
        The open-loop replay of ``u_d`` from ``x_d(t_a)``.
    causal_times, causal_u : (N,) ndarray
        The causal inverse from rest (forward Euler) [s], and its input.
    """

    plant: LinearSystem
    reference: Cycloidal
    zero_dynamics: object
    inverse: object
    log: object
    causal_times: np.ndarray
    causal_u: np.ndarray


def Run(progress=None) -> DemoExperiment:
    """Analyse, invert and replay the linear demo plant (``drake-stableinv demo``).

    The plant ``10 (s^2 - s + 4) / ((s^2 + 0.4 s + 9)(s^2 + 0.6 s + 25))`` (non-minimum phase),
    a cycloidal move ``0 -> 1`` on ``[0, 2]`` s, the open-loop replay of ``u_d`` from ``x_d(t_a)``
    and the diverging causal inverse (forward Euler from rest).

    Parameters
    ----------
    progress : callable(str), optional
        Receives progress messages.

    Returns
    -------
    DemoExperiment
    """
    progress = progress or (lambda message: None)
    plant = MakeDemoPlant()
    ref = Cycloidal(0.0, 2.0, [0.0], [1.0])
    zd = AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    progress(f"zero dynamics: {zd.eigenvalues}, relative degree {zd.relative_degree}")
    result = ComputeStableInverse(plant, ref, tolerance=1e-8)
    progress(f"inverse on window {result.window} in {result.runtime_s * 1e3:.1f} ms")
    diagram, loggers = MakeFeedforwardDiagram(plant, result, log_period=1e-3)
    t_a, t_b = result.window
    end = t_b + 3.0
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=end,
                          initial_state=result.x_d.value(t_a).ravel(), accuracy=1e-12)
    err = MaxTrackingError(log.times, log.data["y"], ref)
    progress(f"replay: max |y - y_d| = {err[0]:.3g}")
    # Classical causal inverse: the same reference dynamics integrated forward from rest at t0.
    nf = zd.normal_form
    A = plant.A()
    t = np.linspace(0.0, 6.0, 601)
    x = np.zeros(A.shape[0])
    W = ref.Derivatives(t, 2)
    u_causal = np.zeros(t.size)
    for i in range(t.size):
        xi = np.array([W[0, 0, i], W[1, 0, i]])
        eta = nf.N.T @ x
        x = nf.P @ xi + nf.N @ eta
        u_causal[i] = nf.Input(x[:, None], W[2:3, 0, i : i + 1])[0, 0]
        if i + 1 < t.size:
            h = t[i + 1] - t[i]
            x = x + h * (A @ x + plant.B()[:, 0] * u_causal[i])
    return DemoExperiment(plant, ref, zd, result, log, t, u_causal)


def Report(exp: DemoExperiment) -> dict:
    """The report object of DESIGN.md section 3 (``versions`` is added by the caller).

    Parameters
    ----------
    exp : DemoExperiment

    Returns
    -------
    dict
    """
    ref, result, zd, log = exp.reference, exp.inverse, exp.zero_dynamics, exp.log
    A = exp.plant.A()
    err = MaxTrackingError(log.times, log.data["y"], ref)
    report = {
        "robot": "linear-demo",
        "parameters": {"numerator": [10.0, -10.0, 40.0], "denominator": list(
            np.polymul([1.0, 0.4, 9.0], [1.0, 0.6, 25.0]))},
        "reference": ref.to_dict(),
        "zero_dynamics_eigenvalues": zd.to_list(),
        "open_loop_eigenvalues": [[float(v.real), float(v.imag)] for v in np.linalg.eigvals(A)],
        "closed_loop_eigenvalues": [[float(v.real), float(v.imag)] for v in np.linalg.eigvals(A)],
        "inverse": result.ReportDict(),
        "tracking": {"start_time": result.window[0], "max_error": err,
                     "runtime_s": log.runtime_s},
        "baseline": {
            "name": "causal inverse from rest (Euler, diverges)",
            "growth_rate_per_s": float(np.max(zd.eigenvalues.real)),
            "max_abs_u": float(np.max(np.abs(exp.causal_u))),
        },
    }
    report["inverse"]["preactuation_s"] = result.Metrics().preactuation_s
    return report


def Plot(exp: DemoExperiment):
    """The replayed output against ``y_d``, and ``u_d`` against the diverging causal inverse.

    Parameters
    ----------
    exp : DemoExperiment

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    ref, result, log = exp.reference, exp.inverse, exp.log
    t = np.linspace(ref.t0 - 6.0, ref.tf + 4.0, 4000)
    fig = Figure(figsize=(7, 5))
    ax = fig.subplots(2, 1, sharex=True)
    ax[0].plot(log.times, log.data["y"][0], label="y (replay of u_d)")
    ax[0].plot(t, ref.value(t)[0], "--", label="y_d")
    ax[0].set_ylabel("output")
    ax[0].legend()
    ax[1].plot(t, result.u_d.vector_values(np.clip(t, *result.window))[0], label="stable inverse u_d")
    ax[1].plot(exp.causal_times, np.clip(exp.causal_u, -50, 50), ":",
               label="causal inverse (clipped)")
    ax[1].axvline(ref.t0, color="k", lw=0.5)
    ax[1].axvline(ref.tf, color="k", lw=0.5)
    ax[1].set_ylabel("input")
    ax[1].set_xlabel("t [s]")
    ax[1].set_xlim(ref.t0 - 6, ref.tf + 4)
    ax[1].legend()
    fig.suptitle("Stable inversion of a non-minimum-phase LTI system")
    fig.tight_layout()
    fig.set_dpi(110)  # the resolution of the saved figure
    return fig
