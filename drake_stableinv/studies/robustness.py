"""Robustness studies: Monte-Carlo closed-loop runs over sampled parameters (thesis Ch. 4).

Robustness study
----------------
:func:`RunStudy` runs ``N`` closed-loop simulations of a robot whose physical parameters are
sampled around their nominal values (each chosen parameter multiplied by an independent
``1 + spread * U(-1, 1)``), with the controllers designed on the *nominal* model: the stable inverse
``(x_d, u_d)`` is computed once from the nominal model (the study is about the closed loop under
plant uncertainty), and so is the chapter's comparator (the baseline of the run report).  Each
sample records the per-output ``max |y - y_d|`` of stable inversion + PD feedback
(``max_error``) and of the baseline (``baseline_max_error``) on the run report's uniform grid.

The samples are drawn in the calling process from ``numpy.random.default_rng(seed)`` (row ``i``
does not depend on ``N``) and each simulation is deterministic, so the rows are the same, bit for
bit, whatever the backend: ``"serial"``, ``"process"`` (a local ``concurrent.futures`` process pool,
``spawn`` context) or ``"dask"`` (a ``dask.distributed.Client``: the optional ``distributed``
extra).  Progress is reported through a callback (:class:`ProgressPrinter` prints to stderr at
most every few seconds).  :meth:`StudyResult.ToDataFrame` returns a tidy ``pandas`` table (the
optional ``pandas`` dependency); :meth:`StudyResult.ToReport` the JSON object of the
``drake-stableinv study`` command (:func:`AddStudyParser`, :func:`RunStudyCli`).

A study case is any picklable object with the attributes ``name`` (str), ``nominal`` (a frozen
parameter dataclass), ``parameters`` (names of the sampled fields), ``num_outputs`` and the methods
``Prepare() -> prepared`` (picklable: computed once, shipped to the workers) and
``Simulate(prepared, params) -> {"max_error": [...], "baseline_max_error": [...]}``.  Built in:
:class:`TwoLinkStudy` (Ch. 6: stable inversion + joint PD (6.69) vs computed torque (6.71) on the
nominal rigid model) and :class:`FlexibleJointStudy` (Ch. 5: stable inversion + PD (5.41) vs the
reduced-model input/output linearization of Fig. 5.3 designed on the nominal model).

"""

import concurrent.futures
import dataclasses
import multiprocessing
import os
import sys
import time as _time
import uuid
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from drake_stableinv.report import Versions
from drake_stableinv.simulation import MaxTrackingError, SimulationLog

__all__ = [
    "BACKENDS",
    "STUDY_ROBOTS",
    "TwoLinkStudy",
    "FlexibleJointStudy",
    "MakeStudyCase",
    "SampleParameters",
    "ProgressPrinter",
    "StudyResult",
    "RunStudy",
    "Summarize",
    "RunStudyCommand",
    "SimulateTracking",
]

BACKENDS = ("serial", "process", "dask")


# --------------------------------------------------------------------------------------------
# simulation helper
# --------------------------------------------------------------------------------------------


def SimulateTracking(diagram, loggers, *, start_time: float, end_time: float, initial_state,
                     integrator: str = "runge_kutta3", accuracy: float = 1e-6,
                     grid_step: float | None = None, plant_name: str = "plant") -> SimulationLog:
    """Drake ``Simulator`` run of a closed-loop diagram from ``initial_state`` at ``start_time``.

    Parameters
    ----------
    diagram : Diagram
    loggers : dict of VectorLogSink
    start_time, end_time : float
        [s].
    initial_state : (n,) ndarray
        State of the subsystem ``plant_name`` at ``start_time``.
    integrator : str
        A scheme of ``pydrake.systems.analysis.GetIntegrationSchemes()`` (error controlled).
    accuracy : float
        Target accuracy.
    grid_step : float, optional
        The loggers' period [s]; required when ``start_time < 0``.  Drake's periodic events
        happen at ``k * period`` for ``k >= 0`` only, so a periodic logger records nothing
        before ``t = 0``: from a negative start the grid ``start_time + k * grid_step`` up to
        ``t = 0`` is logged by forced publishes (``VectorLogSink``'s default triggers include
        ``kForced``), and the periodic events take over from ``t = 0``.
    plant_name : str
        Name of the subsystem whose state ``initial_state`` sets.

    Returns
    -------
    SimulationLog

    Raises
    ------
    ValueError
        ``start_time >= end_time``, or a negative ``start_time`` without ``grid_step``.
    """
    if not end_time > start_time:
        raise ValueError(f"the simulation needs start_time < end_time, got {start_time}, {end_time}")
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    ctx.SetTime(start_time)
    diagram.GetSubsystemByName(plant_name).GetMyMutableContextFromRoot(ctx).SetContinuousState(
        np.asarray(initial_state, dtype=float))
    integ = ResetIntegratorFromFlags(sim, integrator, 0.01)
    integ.set_target_accuracy(accuracy)
    sim.Initialize()
    tic = _time.perf_counter()
    if start_time < 0.0:
        if grid_step is None or not grid_step > 0:
            raise ValueError("a simulation from a negative start_time needs grid_step (Drake's "
                             "periodic loggers publish at t = k * period >= 0 only)")
        k = 0
        while True:
            t = start_time + k * grid_step
            if t > -1e-9 * grid_step or t > end_time:
                break
            sim.AdvanceTo(t)
            diagram.ForcedPublish(ctx)
            k += 1
    sim.AdvanceTo(end_time)
    runtime = _time.perf_counter() - tic
    data, times = {}, None
    for name, logger in loggers.items():
        log = logger.FindLog(ctx)
        times = np.asarray(log.sample_times())
        data[name] = np.asarray(log.data())
    return SimulationLog(times=times, data=data, runtime_s=runtime)


def _Lightweight(result):
    """The inverse without its sample arrays and extras (what the closed loop needs: ``u_d``,
    ``x_d``, the reference, the window)."""
    empty = np.zeros((0, 0))
    return dataclasses.replace(result, times=np.zeros(0), x_samples=empty, u_samples=empty,
                               info={}, history=list(result.history))


@dataclass(frozen=True)
class _PackedTrajectory:
    """A piecewise-cubic ``PiecewisePolynomial`` as numpy arrays: the breaks and the Taylor
    coefficients of every segment at its start (pickling the ``PiecewisePolynomial`` itself
    costs seconds and tens of MB for the ~1e4 segments of an inverse)."""

    breaks: np.ndarray
    taylor: np.ndarray  # (4, rows, segments): value and derivatives 1..3 at the segment starts


def _PackTrajectory(pp):
    n = pp.get_number_of_segments()
    if pp.cols() != 1 or any(pp.getSegmentPolynomialDegree(i) > 3 for i in range(n)):
        return pp  # not piecewise cubic: pickled as is
    breaks = np.asarray(pp.get_segment_times(), dtype=float)
    starts = breaks[:-1]
    taylor = np.stack([pp.vector_values(starts)] + [pp.derivative(k).vector_values(starts)
                                                    for k in (1, 2, 3)])
    return _PackedTrajectory(breaks, taylor)


def _UnpackTrajectory(packed):
    """Rebuild the cubic segments exactly: cubic Hermite on runs of segments that join with a
    continuous value and derivative, concatenated where they do not."""
    from pydrake.trajectories import PiecewisePolynomial

    if not isinstance(packed, _PackedTrajectory):
        return packed
    b, (v, d, s2, s3) = packed.breaks, packed.taylor
    h = np.diff(b)
    v_end = v + d * h + s2 * h**2 / 2.0 + s3 * h**3 / 6.0
    d_end = d + s2 * h + s3 * h**2 / 2.0
    scale_v = max(float(np.abs(v).max()), 1e-300)
    scale_d = max(float(np.abs(d).max()), 1e-300)
    jump = ((np.abs(v_end[:, :-1] - v[:, 1:]).max(axis=0) > 1e-12 * scale_v)
            | (np.abs(d_end[:, :-1] - d[:, 1:]).max(axis=0) > 1e-9 * scale_d))
    cuts = [0, *list(np.nonzero(jump)[0] + 1), h.size]
    pp = None
    for a, e in zip(cuts[:-1], cuts[1:], strict=True):
        values = np.column_stack([v[:, a:e], v_end[:, e - 1]])
        derivs = np.column_stack([d[:, a:e], d_end[:, e - 1]])
        piece = PiecewisePolynomial.CubicHermite(b[a:e + 1], values, derivs)
        if pp is None:
            pp = piece
        else:
            pp.ConcatenateInTime(piece)
    return pp


def _Pack(prepared):
    """``prepared`` with its trajectories packed (``PiecewisePolynomial`` s and the ``u_d``,
    ``x_d`` of ``StableInverseResult`` s), recursively through dicts."""
    from pydrake.trajectories import PiecewisePolynomial

    from drake_stableinv.inversion.result import StableInverseResult

    if isinstance(prepared, dict):
        return {k: _Pack(v) for k, v in prepared.items()}
    if isinstance(prepared, PiecewisePolynomial):
        return _PackTrajectory(prepared)
    if isinstance(prepared, StableInverseResult):
        light = _Lightweight(prepared)
        return ("StableInverseResult", light.reference, light.zero_dynamics, {
            f.name: (_PackTrajectory(getattr(light, f.name)) if f.name in ("u_d", "x_d")
                     else getattr(light, f.name))
            for f in dataclasses.fields(light) if f.name not in ("reference", "zero_dynamics")})
    return prepared


def _Unpack(packed):
    """Inverse of :func:`_Pack`."""
    from drake_stableinv.inversion.result import StableInverseResult

    if isinstance(packed, dict):
        return {k: _Unpack(v) for k, v in packed.items()}
    if isinstance(packed, _PackedTrajectory):
        return _UnpackTrajectory(packed)
    if isinstance(packed, tuple) and len(packed) == 4 and packed[0] == "StableInverseResult":
        _, reference, zero_dynamics, fields = packed
        values = {k: _UnpackTrajectory(v) for k, v in fields.items()}
        return StableInverseResult(reference=reference, zero_dynamics=zero_dynamics, **values)
    return packed


# --------------------------------------------------------------------------------------------
# study cases
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TwoLinkStudy:
    """The two-link flexible arm of Ch. 6 under parameter uncertainty.

    Stable inversion + joint PD (6.69) (Approach II, the run report's tracking) against the
    computed-torque baseline (6.71) with the same gains, whose feedforward
    ``M11(y_d) y_d'' + H1(y_d, y_d')`` is that of the *nominal* rigid model.  Both from rest at
    ``start_time`` on the run report's grid; the inverse (``method``) of the nominal model.

    Attributes
    ----------
    nominal : TwoLinkParams
        Nominal arm (Table 6.1).
    parameters : tuple of str
        Sampled fields: masses, inertias, stiffnesses and damping (not the lengths, which define
        the output).
    reference : Reference or None
        Default: :func:`drake_stableinv.chapters.ch6.DefaultReference`.
    start_time, end_time : float or None
        [s]; default the run report's (``0``, ``tf + 6``).
    accuracy, log_period : float or None
        Integrator accuracy and grid step [s]; default the run report's (``1e-6``, ``5e-3``).
    method : str
        Inversion method of the nominal inverse.
    num_modes : int
        Assumed modes per link.
    name : str
        Robot name (as on the command line, the report's ``robot``).
    num_outputs : int
        Outputs of the robot (entries of each ``max_error``).
    baseline_name : str
        The comparator, for the report.
    """

    nominal: object = None
    parameters: tuple = ("rho1", "rho2", "EI1", "EI2", "m_e1", "m_e2", "i_b1", "i_b2", "alpha_d")
    reference: object = None
    start_time: float | None = None
    end_time: float | None = None
    accuracy: float | None = None
    log_period: float | None = None
    method: str = "auto"
    num_modes: int = 2
    name: str = "two-link"
    num_outputs: int = 2
    baseline_name: str = "computed torque (6.71) on the nominal rigid model, same PD gains"

    def __post_init__(self):
        from drake_stableinv.robots.flexible_arm import TwoLinkParams

        if self.nominal is None:
            object.__setattr__(self, "nominal", TwoLinkParams())
        _CheckParameterNames(self.nominal, self.parameters)

    def _Settings(self):
        from drake_stableinv.chapters import ch6 as ch6

        ref = self.reference if self.reference is not None else ch6.DefaultReference()
        start = ch6.DEFAULT_START_TIME if self.start_time is None else float(self.start_time)
        end = float(ref.tf + ch6.SIMULATION_TAIL_S) if self.end_time is None else float(
            self.end_time)
        acc = ch6.ACCURACY if self.accuracy is None else float(self.accuracy)
        period = ch6.LOG_PERIOD if self.log_period is None else float(self.log_period)
        if not start < end:
            raise ValueError(f"start_time {start} must be before end_time {end}")
        return ch6, ref, start, end, acc, period

    def Prepare(self) -> dict:
        """The nominal inverse and the nominal computed-torque feedforward (computed once,
        shared by all samples).

        Returns
        -------
        dict
            ``{"inverse", "feedforward", "method"}``.
        """
        from drake_stableinv.baselines.computed_torque import MakeFeedforwardTrajectory
        from drake_stableinv.inversion import ComputeStableInverse
        from drake_stableinv.robots.flexible_arm import FlexibleArm

        ch6, ref, start, end, _, _ = self._Settings()
        arm = self.nominal.ToArmParams(num_modes=self.num_modes)
        plant = FlexibleArm(arm)
        inverse = ComputeStableInverse(plant, ref, context=ch6.MakeStartContext(plant, ref.y0),
                                       output_port_index="y", method=self.method)
        t_lo = min(start, ref.t0)
        ff = MakeFeedforwardTrajectory(arm, ref, t_lo, max(end, ref.tf))
        return {"inverse": _Lightweight(inverse), "feedforward": ff, "method": inverse.method}

    def Simulate(self, prepared, params) -> dict:
        """Both closed loops on one sampled arm.

        Parameters
        ----------
        prepared : dict
            From :meth:`Prepare`.
        params : TwoLinkParams
            The sampled arm.

        Returns
        -------
        dict
            ``{"max_error", "baseline_max_error"}``, per output [rad].
        """
        from drake_stableinv.baselines.computed_torque import MakeComputedTorqueDiagram
        from drake_stableinv.robots.flexible_arm import FlexibleArm

        ch6, ref, start, end, acc, period = self._Settings()
        arm = params.ToArmParams(num_modes=self.num_modes)
        gains = ch6.TwoLinkGains()
        x0 = ch6.RestState(arm, ref.y0)
        si = ch6.MakeTrackingDiagram(FlexibleArm(arm), prepared["inverse"], gains,
                                     log_period=period)
        log = SimulateTracking(si.diagram, si.loggers, start_time=start, end_time=end,
                               initial_state=x0, accuracy=acc, grid_step=period)
        ct = MakeComputedTorqueDiagram(FlexibleArm(arm), ref, gains.Kp, gains.Kd,
                                       t_start=min(start, ref.t0), t_end=max(end, ref.tf),
                                       feedforward_trajectory=prepared["feedforward"],
                                       log_period=period)
        log_ct = SimulateTracking(ct.diagram, ct.loggers, start_time=start, end_time=end,
                                  initial_state=x0, accuracy=acc, grid_step=period)
        return {"max_error": MaxTrackingError(log.times, log.data["y"], ref, start),
                "baseline_max_error": MaxTrackingError(log_ct.times, log_ct.data["y"], ref, start)}

    def Settings(self) -> dict:
        """The resolved simulation settings (for the report)."""
        _, ref, start, end, acc, period = self._Settings()
        return {"reference": ref.to_dict(), "start_time": start, "end_time": end,
                "accuracy": acc, "grid_step": period, "method": self.method,
                "num_modes": self.num_modes, "baseline": self.baseline_name}


@dataclass(frozen=True)
class FlexibleJointStudy:
    """The flexible-joint robot of Ch. 5 under parameter uncertainty.

    Stable inversion + PD (5.41) on ``theta_r - theta_p`` (the run report's tracking, from rest at
    ``start_time``, ``radau3``) against the Fig. 5.3 comparator (input/output linearization of the
    reduced model, designed on the *nominal* parameters).

    Attributes
    ----------
    nominal : FlexibleJointParams
    parameters : tuple of str
        Default: masses and inertias, springs and dampers (not the geometry ``r0``).
    reference : Reference or None
        Default: the thesis's (5.34).
    start_time, end_time : float or None
        [s]; default the run report's (``0.5``, ``tf + 1``).
    accuracy : float
        Integrator accuracy (run report: 1e-6).
    log_period : float
        Grid step [s] (run report: 1e-3).
    method : str
        Inversion method of the nominal inverse.
    name : str
        Robot name (as on the command line, the report's ``robot``).
    num_outputs : int
        Outputs of the robot (entries of each ``max_error``).
    baseline_name : str
        The comparator, for the report.
    """

    nominal: object = None
    parameters: tuple = ("M", "m", "I_l", "I_r", "I_p", "k1", "k2", "k3", "b1", "b2", "b3", "b4")
    reference: object = None
    start_time: float | None = None
    end_time: float | None = None
    accuracy: float = 1e-6
    log_period: float = 1e-3
    method: str = "auto"
    name: str = "flexible-joint"
    num_outputs: int = 1
    baseline_name: str = ("input/output linearization of the nominal reduced model theta_p = 0 "
                          "(Fig. 5.3)")

    def __post_init__(self):
        from drake_stableinv.robots.flexible_joint import FlexibleJointParams

        if self.nominal is None:
            object.__setattr__(self, "nominal", FlexibleJointParams())
        _CheckParameterNames(self.nominal, self.parameters)

    def _Settings(self):
        from drake_stableinv.chapters import ch5 as ch5
        from drake_stableinv.robots.flexible_joint import ThesisReference

        ref = self.reference if self.reference is not None else ThesisReference()
        start = ch5.DEFAULT_START_TIME if self.start_time is None else float(self.start_time)
        end = float(ref.tf + ch5.SIMULATION_TAIL_S) if self.end_time is None else float(
            self.end_time)
        if not start < end:
            raise ValueError(f"start_time {start} must be before end_time {end}")
        return ch5, ref, start, end

    def Prepare(self) -> dict:
        """The nominal inverse (computed once, shared by all samples).

        Returns
        -------
        dict
            ``{"inverse", "method"}``.
        """
        from drake_stableinv.inversion import ComputeStableInverse
        from drake_stableinv.robots.flexible_joint import FlexibleJointPlant

        ch5, ref, _, _ = self._Settings()
        plant = FlexibleJointPlant(self.nominal)
        inverse = ComputeStableInverse(plant, ref, context=ch5.MakeStartContext(plant, ref.y0[0]),
                                       output_port_index="y", method=self.method)
        return {"inverse": _Lightweight(inverse), "method": inverse.method}

    def Simulate(self, prepared, params) -> dict:
        """Both closed loops on one sampled robot.

        Parameters
        ----------
        prepared : dict
            From :meth:`Prepare`.
        params : FlexibleJointParams
            The sampled robot.

        Returns
        -------
        dict
            ``{"max_error", "baseline_max_error"}``, per output [rad].
        """
        from drake_stableinv.baselines.io_linearization import MakeIoLinearizationDiagram
        from drake_stableinv.robots.flexible_joint import FlexibleJointPlant

        ch5, ref, start, end = self._Settings()
        gains = ch5.FlexibleJointGains()
        x0 = ch5.RestState(ref.y0[0])
        si = ch5.MakeTrackingDiagram(FlexibleJointPlant(params), prepared["inverse"], gains,
                                     log_period=self.log_period)
        log = SimulateTracking(si.diagram, si.loggers, start_time=start, end_time=end,
                               initial_state=x0, integrator="radau3", accuracy=self.accuracy,
                               grid_step=self.log_period)
        comp = MakeIoLinearizationDiagram(FlexibleJointPlant(params), ref,
                                          t_start=min(start, ref.t0) - 0.1, t_end=end + 0.1,
                                          gains=gains.IoLinearizationGains(),
                                          design_params=self.nominal, log_period=self.log_period)
        log_c = SimulateTracking(comp.diagram, comp.loggers, start_time=start, end_time=end,
                                 initial_state=x0, integrator="runge_kutta3",
                                 accuracy=self.accuracy, grid_step=self.log_period)
        return {"max_error": MaxTrackingError(log.times, log.data["y"], ref, start),
                "baseline_max_error": MaxTrackingError(log_c.times, log_c.data["y"], ref, start)}

    def Settings(self) -> dict:
        """The resolved simulation settings (for the report)."""
        _, ref, start, end = self._Settings()
        return {"reference": ref.to_dict(), "start_time": start, "end_time": end,
                "accuracy": self.accuracy, "grid_step": self.log_period, "method": self.method,
                "baseline": self.baseline_name}


#: Robot name (as on the command line) -> study case class.
STUDY_ROBOTS = {"two-link": TwoLinkStudy, "flexible-joint": FlexibleJointStudy}


def _CheckParameterNames(nominal, names):
    valid = [f.name for f in dataclasses.fields(nominal)]
    unknown = [n for n in names if n not in valid]
    if unknown or not names:
        raise ValueError(f"unknown or no parameters to sample {unknown}; valid names: "
                         f"{' '.join(valid)}")
    for n in names:
        value = getattr(nominal, n)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"parameter {n!r} is not a number and cannot be sampled")


def MakeStudyCase(robot: str, **settings):
    """The built-in study case of ``robot`` (``"two-link"`` or ``"flexible-joint"``).

    Parameters
    ----------
    robot : str
    **settings
        Fields of the case (``nominal``, ``parameters``, ``start_time``, ...); ``None`` values are
        ignored.

    Raises
    ------
    ValueError
        Unknown robot (the message lists the supported ones) or settings.
    """
    if robot not in STUDY_ROBOTS:
        raise ValueError(f"the study supports the robots {sorted(STUDY_ROBOTS)}, not {robot!r}")
    cls = STUDY_ROBOTS[robot]
    valid = {f.name for f in dataclasses.fields(cls)} - {"name", "num_outputs", "baseline_name"}
    unknown = sorted(set(settings) - valid)
    if unknown:
        raise ValueError(f"unknown study settings {unknown}; valid: {sorted(valid)}")
    return cls(**{k: v for k, v in settings.items() if v is not None})


# --------------------------------------------------------------------------------------------
# sampling, running, summarizing
# --------------------------------------------------------------------------------------------


def SampleParameters(nominal, names, samples: int, spread: float, seed: int) -> list:
    """``samples`` parameter sets: each field of ``names`` times ``1 + spread * U(-1, 1)``.

    The draws come from ``numpy.random.default_rng(seed)`` as one ``(samples, len(names))`` array,
    so sample ``i`` is the same for every ``samples > i``.

    Parameters
    ----------
    nominal : dataclass instance
        The nominal parameters.
    names : sequence of str
        Fields of ``nominal`` to sample.
    samples : int
        Number of parameter sets, ``>= 1``.
    spread : float
        Relative half-width, ``0 <= spread < 1``.
    seed : int
        Seed of the generator, ``>= 0``.

    Returns
    -------
    list of dataclass instances (``dataclasses.replace`` of ``nominal``)
    """
    if isinstance(samples, bool) or int(samples) != samples or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    if not (np.isfinite(spread) and 0.0 <= spread < 1.0):
        raise ValueError(f"spread must be in [0, 1), got {spread!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    _CheckParameterNames(nominal, names)
    rng = np.random.default_rng(int(seed))
    factors = 1.0 + float(spread) * rng.uniform(-1.0, 1.0, size=(int(samples), len(names)))
    out = []
    for row in factors:
        out.append(dataclasses.replace(
            nominal, **{n: float(getattr(nominal, n)) * float(f) for n, f in zip(names, row,
                                                                                   strict=True)}))
    return out


def _RunOne(case, prepared, index: int, params) -> dict:
    """One row (never raises for a failing sample: the error is recorded)."""
    row = {"sample": int(index), "parameters": dataclasses.asdict(params),
           "max_error": None, "baseline_max_error": None, "error": None}
    try:
        out = case.Simulate(prepared, params)
    except (ValueError, RuntimeError, ArithmeticError) as err:
        row["error"] = f"{type(err).__name__}: {err}"
        return row
    row["max_error"] = [float(v) for v in out["max_error"]]
    row["baseline_max_error"] = [float(v) for v in out["baseline_max_error"]]
    return row


# process-pool workers keep the case and the prepared data (sent once, by the initializer)
_WORKER = {}


def _InitWorker(case, packed):
    _WORKER["case"] = case
    _WORKER["prepared"] = _Unpack(packed)


def _RunInWorker(index, params):
    return _RunOne(_WORKER["case"], _WORKER["prepared"], index, params)


def _RunDaskTask(case, shipped, index, params):
    token, packed = shipped
    entry = _WORKER.get("dask")  # (token, unpacked): one atomic read / write (worker threads)
    if entry is None or entry[0] != token:  # unpack once per worker and study
        entry = (token, _Unpack(packed))
        _WORKER["dask"] = entry
    return _RunOne(case, entry[1], index, params)


class ProgressPrinter:
    """A progress callback ``(done, total)`` that prints one line to ``stream`` at most every
    ``interval`` seconds (and at the end, if it printed before), with an estimate of the time
    left.  Short runs print nothing.

    Parameters
    ----------
    label : str
        Prefix of the lines.
    interval : float
        Least time between lines [s].
    stream : file-like, optional
        Default: ``sys.stderr`` (at the time of printing).
    """

    def __init__(self, label: str = "study", interval: float = 2.0, stream=None):
        self._label = label
        self._interval = float(interval)
        self._stream = stream
        self._start = _time.perf_counter()
        self._last = self._start
        self._printed = False

    def __call__(self, done: int, total: int):
        now = _time.perf_counter()
        if (now - self._last < self._interval) and not (done == total and self._printed):
            return
        elapsed = now - self._start
        left = elapsed / done * (total - done) if done else float("nan")
        stream = self._stream if self._stream is not None else sys.stderr
        print(f"[drake-stableinv] {self._label}: {done}/{total} samples, {elapsed:.1f} s elapsed"
              + (f", ~{left:.0f} s left" if done < total else ""), file=stream, flush=True)
        self._last = now
        self._printed = True


@dataclass
class StudyResult:
    """The rows of a robustness study and their summary.

    Attributes
    ----------
    robot : str
    samples, seed : int
    spread : float
    backend : str
    parameter_names : tuple of str
    nominal_parameters : dict
    rows : list of dict
        One per sample, ordered by ``sample``: ``{"sample", "parameters", "max_error",
        "baseline_max_error", "error"}`` (``error`` is ``None`` or the failure message).
    nominal : dict or None
        ``{"max_error", "baseline_max_error"}`` of the nominal model.
    summary : dict
        :func:`Summarize` of the rows.
    settings : dict
        The case's simulation settings.
    runtime_s : float
        Wall time [s] (not part of the rows).
    """

    robot: str
    samples: int
    seed: int
    spread: float
    backend: str
    parameter_names: tuple
    nominal_parameters: dict
    rows: list
    nominal: dict | None
    summary: dict
    settings: dict = field(default_factory=dict)
    runtime_s: float = 0.0

    def ToReport(self) -> dict:
        """The ``drake-stableinv study`` JSON object."""
        return {
            "robot": self.robot,
            "samples": self.samples,
            "seed": self.seed,
            "spread": self.spread,
            "backend": self.backend,
            "sampled_parameters": list(self.parameter_names),
            "nominal_parameters": self.nominal_parameters,
            "settings": self.settings,
            "nominal": self.nominal,
            "rows": self.rows,
            "summary": self.summary,
            "runtime_s": self.runtime_s,
        }

    def ToDataFrame(self, tidy: bool = True):
        """The rows as a ``pandas.DataFrame``.

        Parameters
        ----------
        tidy : bool
            ``True``: one row per (sample, controller, output) with columns ``sample``,
            ``controller`` (``"stable_inversion"`` / ``"baseline"``), ``output``, ``max_error``
            and the sampled parameters.  ``False``: one row per sample, columns
            ``max_error_<i>``, ``baseline_max_error_<i>``, the sampled parameters and ``error``.

        Raises
        ------
        ImportError
            pandas is not installed (``pip install pandas``).
        """
        try:
            import pandas as pd
        except ImportError as err:  # pragma: no cover - exercised without pandas only
            raise ImportError("StudyResult.ToDataFrame needs pandas (pip install pandas, or the "
                              "'distributed' extra of drake-stableinv)") from err
        records = []
        for row in self.rows:
            params = {n: row["parameters"][n] for n in self.parameter_names}
            if tidy:
                for key, controller in (("max_error", "stable_inversion"),
                                        ("baseline_max_error", "baseline")):
                    values = row[key] if row[key] is not None else [np.nan] * self._Outputs()
                    for i, v in enumerate(values):
                        records.append({"sample": row["sample"], "controller": controller,
                                        "output": i, "max_error": v, **params})
            else:
                rec = {"sample": row["sample"], **params, "error": row["error"]}
                for key in ("max_error", "baseline_max_error"):
                    values = row[key] if row[key] is not None else [np.nan] * self._Outputs()
                    for i, v in enumerate(values):
                        rec[f"{key}_{i}"] = v
                records.append(rec)
        return pd.DataFrame.from_records(records)

    def _Outputs(self):
        for row in self.rows:
            if row["max_error"] is not None:
                return len(row["max_error"])
        return 1


def _Stats(values):
    a = np.asarray(values, dtype=float)  # (k, p)
    return {
        "mean": [float(v) for v in a.mean(axis=0)],
        "std": [float(v) for v in a.std(axis=0)],
        "min": [float(v) for v in a.min(axis=0)],
        "median": [float(v) for v in np.median(a, axis=0)],
        "p95": [float(v) for v in np.percentile(a, 95, axis=0)],
        "max": [float(v) for v in a.max(axis=0)],
    }


def Summarize(rows, nominal=None) -> dict:
    """Per-output statistics over the successful rows.

    Parameters
    ----------
    rows : list of dict
        Rows of the study (``max_error``, ``baseline_max_error`` per output, ``error`` None on
        success).
    nominal : dict, optional
        The nominal plant's row, copied into the summary.

    Returns
    -------
    dict
        ``{"num_ok", "num_failed", "max_error": {"mean", "std", "min", "median", "p95", "max"},
        "baseline_max_error": {...}, "baseline_over_stable_inversion": {"median", "min"},
        "nominal": ...}``, every statistic a per-output list.
    """
    ok = [r for r in rows if r["error"] is None]
    out = {"num_ok": len(ok), "num_failed": len(rows) - len(ok), "nominal": nominal}
    if ok:
        si = np.array([r["max_error"] for r in ok])
        bl = np.array([r["baseline_max_error"] for r in ok])
        out["max_error"] = _Stats(si)
        out["baseline_max_error"] = _Stats(bl)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = bl / si
        out["baseline_over_stable_inversion"] = {
            "median": [float(v) for v in np.median(ratio, axis=0)],
            "min": [float(v) for v in ratio.min(axis=0)],
        }
    return out


def _Report(progress, done, total):
    if progress is not None:
        progress(done, total)


def RunStudy(case, *, samples: int, spread: float = 0.1, seed: int = 0, backend: str = "serial",
             client=None, workers: int | None = None, prepared=None, include_nominal: bool = True,
             progress=None) -> StudyResult:
    """Run a robustness study (see the module docstring).

    Parameters
    ----------
    case : TwoLinkStudy, FlexibleJointStudy or any study case
    samples : int
        Number of sampled plants ``N``.
    spread : float
        Relative half-width of the uniform distribution of each sampled parameter (0.1: +-10 %).
    seed : int
    backend : {"serial", "process", "dask"}
    client : dask.distributed.Client, optional
        Required for ``"dask"``.
    workers : int, optional
        Processes of the ``"process"`` pool (default ``os.cpu_count()``).  The pool uses the
        ``spawn`` start method (safe with the threads of pydrake), so a script that runs it must
        guard its entry point with ``if __name__ == "__main__":``.  Dask workers must be able to
        import ``drake_stableinv`` (and the case's class).
    prepared : object, optional
        ``case.Prepare()`` computed before (reused across calls).
    include_nominal : bool
        Also simulate the nominal plant (``result.nominal``).
    progress : callable(done, total), optional
        E.g. :class:`ProgressPrinter`.

    Returns
    -------
    StudyResult

    Raises
    ------
    ValueError
        Bad arguments, an unknown backend, or ``"dask"`` without a client.
    ImportError
        ``"dask"`` without dask.distributed installed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {list(BACKENDS)}")
    if backend == "dask" and client is None:
        raise ValueError("the dask backend needs a dask.distributed.Client (client=...)")
    tic = _time.perf_counter()
    draws = SampleParameters(case.nominal, case.parameters, samples, spread, seed)
    if prepared is None:
        prepared = case.Prepare()
    # every backend simulates with the same trajectories, rebuilt from the same packed arrays
    # (bit-identical rows); the packed form is also what is shipped to the workers
    packed = _Pack(prepared)
    prepared = _Unpack(packed)
    nominal = None
    if include_nominal:
        row = _RunOne(case, prepared, -1, case.nominal)
        nominal = {"max_error": row["max_error"], "baseline_max_error": row["baseline_max_error"],
                   "error": row["error"]}
    rows = {}
    total = len(draws)
    if backend == "serial":
        for i, params in enumerate(draws):
            rows[i] = _RunOne(case, prepared, i, params)
            _Report(progress, len(rows), total)
    elif backend == "process":
        ctx = multiprocessing.get_context("spawn")
        n_workers = min(total, workers or os.cpu_count() or 1)
        with concurrent.futures.ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx,
                                                    initializer=_InitWorker,
                                                    initargs=(case, packed)) as pool:
            futures = {pool.submit(_RunInWorker, i, p): i for i, p in enumerate(draws)}
            for fut in concurrent.futures.as_completed(futures):
                rows[futures[fut]] = fut.result()
                _Report(progress, len(rows), total)
    else:
        from dask.distributed import as_completed

        prepared_future = client.scatter((uuid.uuid4().hex, packed), broadcast=True)
        futures = [client.submit(_RunDaskTask, case, prepared_future, i, p, pure=False)
                   for i, p in enumerate(draws)]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            rows[index[fut.key]] = fut.result()
            _Report(progress, len(rows), total)
    ordered = [rows[i] for i in range(total)]
    settings = case.Settings() if hasattr(case, "Settings") else {}
    if isinstance(prepared, dict) and "method" in prepared:
        settings = {**settings, "inverse_method": prepared["method"]}
    return StudyResult(
        robot=case.name, samples=total, seed=int(seed), spread=float(spread), backend=backend,
        parameter_names=tuple(case.parameters),
        nominal_parameters=dataclasses.asdict(case.nominal), rows=ordered, nominal=nominal,
        summary=Summarize(ordered, nominal), settings=settings,
        runtime_s=_time.perf_counter() - tic)


# --------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------


def RunStudyCommand(robot: str, *, samples: int, spread: float = 0.1, seed: int = 0,
                    backend: str = "serial", scheduler: str | None = None,
                    workers: int | None = None, parameters: tuple | None = None,
                    start_time: float | None = None, end_time: float | None = None,
                    accuracy: float | None = None, method: str | None = None,
                    include_nominal: bool = True, quiet: bool = False) -> dict:
    """``drake-stableinv study``: run a study and return its report (with ``versions``).

    Parameters
    ----------
    robot : str
        One of :data:`STUDY_ROBOTS`.
    samples : int
        Sampled plants, ``>= 1``.
    spread : float
        Relative half-width of the uniform distribution.
    seed : int
        Seed of the samples.
    backend : str
        One of :data:`BACKENDS`.
    scheduler : str or None
        Dask scheduler address (``backend="dask"`` only; default a LocalCluster).
    workers : int or None
        Processes of the process pool / local Dask cluster (default: CPUs).
    parameters : tuple of str or None
        Parameters to sample (default: the case's).
    start_time, end_time, accuracy : float or None
        Simulation span [s] and integrator accuracy (default: the case's).
    method : str or None
        Inversion method of the nominal inverse.
    include_nominal : bool
        Also run the nominal plant.
    quiet : bool
        No progress messages on stderr.

    Returns
    -------
    dict
        The report (:meth:`StudyResult.ToReport` and ``versions``).

    Raises
    ------
    ValueError
        Bad arguments.
    """
    if samples < 1:
        raise ValueError(f"--samples must be >= 1, got {samples}")
    settings = {"start_time": start_time, "end_time": end_time, "method": method}
    if accuracy is not None:
        if not (np.isfinite(accuracy) and accuracy > 0):
            raise ValueError(f"--accuracy must be > 0, got {accuracy}")
        settings["accuracy"] = accuracy
    if parameters:
        settings["parameters"] = tuple(parameters)
    case = MakeStudyCase(robot, **settings)
    if scheduler and backend != "dask":
        raise ValueError("--scheduler needs --backend dask")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    progress = None if quiet else ProgressPrinter(f"study {robot}")
    if not quiet:
        print(f"[drake-stableinv] study {robot}: nominal inverse and {samples} "
              f"samples ({backend})", file=sys.stderr, flush=True)
    client, cluster = None, None
    if backend == "dask":
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as err:
            raise ValueError("--backend dask needs dask.distributed: pip install "
                             "'drake-stableinv[distributed]'") from err
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                   threads_per_worker=1, dashboard_address=None)
            client = Client(cluster)
    try:
        result = RunStudy(case, samples=samples, spread=spread, seed=seed, backend=backend,
                          client=client, workers=workers, include_nominal=include_nominal,
                          progress=progress)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    report = result.ToReport()
    report["versions"] = Versions()
    return report
