"""The one simulation runner (:func:`SimulateDiagram`), its log and the tracking metrics.

The convention for every tracking metric (DESIGN.md section 1): the plant starts at
``start_time`` from a given state (by default at rest at the initial equilibrium), the feedforward
is truncated before it (thesis Sec. 4.2.2), and errors are evaluated on a uniform grid, also
before ``t = 0`` (where Drake's periodic loggers record nothing: the runner samples them there).
:func:`MakeFeedforwardDiagram` builds the open-loop replay ``u_d -> plant``.
"""

import logging
import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import LogVectorOutput

from drake_stableinv._limits import CheckLogBudget
from drake_stableinv.exceptions import SimulationError
from drake_stableinv.inversion.analysis import SelectPorts
from drake_stableinv.inversion.discrete_analysis import SetDiscreteStateVector

__all__ = ["MakeFeedforwardDiagram", "SimulateDiagram", "SimulationLog", "MaxTrackingError",
           "PROGRESS_PERIOD_S"]

_GRID_ANCHORS = ("zero", "start")
#: A simulation reports its progress on the ``drake_stableinv`` logger every this many seconds.
PROGRESS_PERIOD_S = 10.0
_LOG = logging.getLogger("drake_stableinv")


def MakeFeedforwardDiagram(plant, result, *, input_port=None, output_port=None, log_period=1e-3):
    """``TrajectorySource(u_d) -> plant`` with loggers of the output and the state.

    Parameters
    ----------
    plant : System
        The plant; its ``input_port`` is driven by ``u_d``.
    result : StableInverseResult
    input_port, output_port : int, str or None
        Plant ports (index or name; default as :func:`SelectPorts`).
    log_period : float
        Logger period [s] (the uniform grid of the metrics).

    Returns
    -------
    (diagram, loggers) : (Diagram, dict)
        ``loggers`` maps ``"y"`` and ``"x"`` to ``VectorLogSink`` objects.
    """
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant)
    source = builder.AddNamedSystem("u_d", result.MakeFeedforwardSource())
    u, y = SelectPorts(plant, input_port, output_port)
    builder.Connect(source.get_output_port(), u)
    builder.ExportOutput(y, "y")
    loggers = {"y": LogVectorOutput(y, builder, log_period)}
    diagram = builder.Build()
    diagram.set_name("feedforward")
    return diagram, loggers


@dataclass
class SimulationLog:
    """Logged signals on a uniform grid.

    Attributes
    ----------
    times : (N,) ndarray
        Sample times [s].
    data : dict of str to (d, N) ndarray
        Logger name -> samples, one column per time.
    runtime_s : float
        Wall time of the simulation [s].
    """

    times: np.ndarray
    data: dict
    runtime_s: float


def _LogPeriod(logger):
    """The publish period [s] of a periodic ``VectorLogSink`` (None if it logs per step)."""
    # pydrake does not bind the logger's periodic-event attributes: read the period off a tiny
    # simulation of the logger alone (no state: the simulator jumps from event to event)
    context = logger.CreateDefaultContext()
    logger.get_input_port().FixValue(context, np.zeros(logger.get_input_port().size()))
    sim = Simulator(logger, context)
    sim.Initialize()
    for horizon in (1.0, 100.0):
        sim.AdvanceTo(horizon)
        times = logger.GetLog(context).sample_times()
        if len(times) >= 2:
            return float(times[1] - times[0])
    return None


def SimulateDiagram(diagram, loggers, *, start_time, end_time, initial_state=None, plant_name="plant",
                    accuracy=1e-10, max_step=None, integrator=None, grid_anchor="zero"):
    """Run a Drake ``Simulator`` from ``start_time`` to ``end_time``: the one simulation runner.

    Drake's periodic events never fire at negative times, so a periodic logger records nothing
    before ``t = 0``.  When ``start_time < 0`` this function samples the loggers' inputs itself
    up to ``t = 0`` on a grid of the loggers' period (``grid_anchor``), so the returned log covers
    the whole run; from ``t = 0`` on the loggers' own events log on ``k * period``.

    Parameters
    ----------
    diagram : Diagram
        The closed loop (or open-loop) diagram containing ``loggers``.
    loggers : dict of VectorLogSink
        Name -> logger; each appears as a row block of :attr:`SimulationLog.data`.  Before
        ``t = 0`` the periodic ones must share one period.
    start_time, end_time : float
        Simulated interval [s].
    initial_state : (n,) ndarray, optional
        Continuous state of the subsystem ``plant_name`` at ``start_time`` (its discrete state,
        groups concatenated, for a discrete-time plant; default: its default context state).
    plant_name : str
        Name of the subsystem whose state ``initial_state`` sets.
    accuracy : float
        Integrator accuracy (error-controlled integrator).
    max_step : float, optional
        Maximum integrator step [s] (with ``integrator``: default 0.01 s).
    integrator : str, optional
        An error-controlled scheme of ``pydrake.systems.analysis.GetIntegrationSchemes()``
        (default: the ``Simulator``'s own, ``runge_kutta3``).
    grid_anchor : {"zero", "start"}
        The grid of the samples before ``t = 0``: ``"zero"``, ``k * period`` (the loggers' own
        grid continued to negative times; a ``start_time`` off that grid is not sampled);
        ``"start"``, ``start_time + k * period`` (the first sample at ``start_time``).  The
        simulator stops at every sample time, so the two grids give slightly different runs.

    Returns
    -------
    SimulationLog
        Samples over ``[start_time, end_time]``.

    Raises
    ------
    ValueError
        Not ``start_time < end_time`` (finite), an unknown ``grid_anchor``, loggers of
        different periods from a negative ``start_time``, or logs larger than the memory
        budget (:mod:`drake_stableinv._limits`; checked before the simulation starts).
    SimulationError
        The integrator failed (e.g. its step size fell below its minimum): one line with the
        time it reached.

    Notes
    -----
    A simulation that runs longer than :data:`PROGRESS_PERIOD_S` reports its progress (simulated
    time, share of the span, wall time) on the ``drake_stableinv`` logger at level INFO, every
    :data:`PROGRESS_PERIOD_S` seconds (the command line prints these lines).
    """
    if not (np.isfinite(start_time) and np.isfinite(end_time) and end_time > start_time):
        raise ValueError(f"SimulateDiagram needs finite start_time < end_time; got "
                         f"[{start_time}, {end_time}]")
    if grid_anchor not in _GRID_ANCHORS:
        raise ValueError(f"grid_anchor must be one of {_GRID_ANCHORS}, got {grid_anchor!r}")
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    ctx.SetTime(start_time)
    if initial_state is not None:
        plant_context = diagram.GetSubsystemByName(plant_name).GetMyMutableContextFromRoot(ctx)
        if plant_context.num_continuous_states() == 0 and plant_context.num_discrete_state_groups():
            SetDiscreteStateVector(plant_context, initial_state)  # a discrete-time plant
        else:
            plant_context.SetContinuousState(np.asarray(initial_state, float))
    if integrator is not None:
        integ = ResetIntegratorFromFlags(sim, integrator, 0.01 if max_step is None else max_step)
    else:
        integ = sim.get_mutable_integrator()
        if max_step is not None:
            integ.set_maximum_step_size(max_step)
    integ.set_target_accuracy(accuracy)
    periods = {name: _LogPeriod(logger) for name, logger in loggers.items()}
    _CheckLogs(loggers, periods, start_time, end_time)
    if start_time >= 0:
        periods = {}
    grid = _GridBeforeZero(periods, start_time, end_time, grid_anchor)
    tic = time.perf_counter()
    sim.set_monitor(_ProgressMonitor(start_time, end_time, tic))
    pre_times, pre_data = [], {name: [] for name in loggers}
    try:
        sim.Initialize()
        for tk in grid:
            if tk > ctx.get_time():
                sim.AdvanceTo(tk)
            pre_times.append(ctx.get_time())
            for name, logger in loggers.items():
                if periods[name] is not None:
                    pre_data[name].append(
                        np.array(logger.get_input_port().Eval(logger.GetMyContextFromRoot(ctx))))
        sim.AdvanceTo(end_time)
    except RuntimeError as err:
        raise _Failure(err, ctx.get_time(), start_time, end_time) from None
    finally:
        sim.clear_monitor()
    runtime = time.perf_counter() - tic
    data = {}
    times = None
    for name, logger in loggers.items():
        log = logger.FindLog(ctx)
        log_times, values = log.sample_times(), log.data()
        if pre_data[name]:
            log_times = np.concatenate([pre_times, log_times])
            values = np.hstack([np.array(pre_data[name]).T, values])
        times = log_times
        data[name] = values
    return SimulationLog(times=np.asarray(times), data=data, runtime_s=runtime)


def _CheckLogs(loggers, periods, start_time, end_time):
    """The loggers' samples over the span fit in memory (``ValueError`` before simulating)."""
    by_period = {}
    for name, logger in loggers.items():
        if periods.get(name):
            by_period.setdefault(periods[name], 0)
            by_period[periods[name]] += logger.get_input_port().size()
    for period, width in by_period.items():
        CheckLogBudget(start_time, end_time, period, width)


def _ProgressMonitor(start_time, end_time, tic):
    """A ``Simulator`` monitor that logs the progress every :data:`PROGRESS_PERIOD_S` seconds."""
    state = {"next": tic + PROGRESS_PERIOD_S}

    def monitor(context):
        now = time.perf_counter()
        if now >= state["next"]:
            state["next"] = now + PROGRESS_PERIOD_S
            t = context.get_time()
            share = 100.0 * (t - start_time) / (end_time - start_time)
            _LOG.info("simulating [%.6g, %.6g] s: t = %.6g s (%.0f %%) after %.0f s", start_time,
                      end_time, t, share, now - tic)
        return EventStatus.Succeeded()

    return monitor


def _Failure(err, time_reached, start_time, end_time):
    """The :class:`SimulationError` of a Drake ``RuntimeError`` raised while simulating."""
    first = next((ln.strip() for ln in str(err).splitlines() if ln.strip()), type(err).__name__)
    return SimulationError(
        f"the simulation of [{start_time:.6g}, {end_time:.6g}] s failed at t = {time_reached:.6g} s:"
        f" {first} (a move too fast, or a loop too stiff, for the integrator at this accuracy)",
        time_reached)


def _GridBeforeZero(periods, start_time, end_time, grid_anchor):
    """The sample times in ``[start_time, min(0, end_time)]`` (``t = 0`` excluded) of the loggers'
    common period, on the grid of ``grid_anchor``."""
    periodic = [p for p in periods.values() if p is not None]
    if not periodic:
        return []
    if any(abs(p - periodic[0]) > 1e-12 * periodic[0] for p in periodic):
        raise ValueError(f"SimulateDiagram: loggers with different periods {periods} cannot be "
                         "merged before t = 0; give them one period")
    period = periodic[0]
    if grid_anchor == "zero":
        k0 = int(np.ceil(start_time / period - 1e-9))
        return [k * period for k in range(k0, 0) if k * period <= end_time]
    grid = []
    while True:
        t = start_time + len(grid) * period
        if t > -1e-9 * period or t > end_time:
            return grid
        grid.append(t)


def MaxTrackingError(times, y, reference, start_time=None):
    """Per-output ``max |y - y_d|`` over the logged grid from ``start_time`` on.

    Parameters
    ----------
    times : (N,) ndarray
    y : (m, N) ndarray
    reference : Reference
    start_time : float, optional

    Returns
    -------
    list of float
    """
    times = np.asarray(times)
    mask = times >= (times[0] if start_time is None else start_time) - 1e-12
    yd = reference.value(times[mask])
    return [float(v) for v in np.max(np.abs(y[:, mask] - yd), axis=1)]
