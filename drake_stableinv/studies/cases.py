"""The built-in cases of the robustness study (:mod:`drake_stableinv.studies.robustness`): the
chapters' closed loops on a sampled plant, with the controllers designed on the nominal model.

A study case is any picklable object with the attributes ``name`` (str), ``nominal`` (a frozen
parameter dataclass), ``parameters`` (names of the sampled fields), ``num_outputs`` and the methods
``Prepare() -> prepared`` (picklable: computed once, shipped to the workers) and
``Simulate(prepared, params) -> {"max_error": [...], "baseline_max_error": [...]}``.  Built in:
:class:`TwoLinkStudy` (Ch. 6: stable inversion + joint PD (6.69) vs computed torque (6.71) on the
nominal rigid model) and :class:`FlexibleJointStudy` (Ch. 5: stable inversion + PD (5.41) vs the
reduced-model input/output linearization of Fig. 5.3 designed on the nominal model).
"""

import dataclasses
from dataclasses import dataclass

from drake_stableinv.baselines.computed_torque import (
    MakeComputedTorqueDiagram,
    MakeFeedforwardTrajectory,
)
from drake_stableinv.baselines.io_linearization import MakeIoLinearizationDiagram
from drake_stableinv.chapters import ch5, ch6
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams
from drake_stableinv.robots.flexible_joint import (
    FlexibleJointParams,
    FlexibleJointPlant,
    ThesisReference,
)
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram
from drake_stableinv.studies._transport import Lightweight

__all__ = ["TwoLinkStudy", "FlexibleJointStudy", "STUDY_ROBOTS", "MakeStudyCase"]


def _TrackingError(tracking, reference, *, start, end, initial_state, integrator, accuracy):
    """Per-output ``max |y - y_d|`` of one closed loop from ``initial_state`` at ``start``."""
    # the study's grid before t = 0 starts at `start` (the run report's is k * period)
    log = SimulateDiagram(tracking.diagram, tracking.loggers, start_time=start, end_time=end,
                          initial_state=initial_state, integrator=integrator, accuracy=accuracy,
                          grid_anchor="start")
    return MaxTrackingError(log.times, log.data["y"], reference, start)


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
        if self.nominal is None:
            object.__setattr__(self, "nominal", TwoLinkParams())
        _CheckParameterNames(self.nominal, self.parameters)

    def _Settings(self):
        """``(reference, start, end, accuracy, period)`` with the run report's defaults."""
        ref = self.reference if self.reference is not None else ch6.DefaultReference()
        start = ch6.DEFAULT_START_TIME if self.start_time is None else float(self.start_time)
        end = float(ref.tf + ch6.SIMULATION_TAIL_S) if self.end_time is None else float(
            self.end_time)
        acc = ch6.ACCURACY if self.accuracy is None else float(self.accuracy)
        period = ch6.LOG_PERIOD if self.log_period is None else float(self.log_period)
        if not start < end:
            raise ValueError(f"start_time {start} must be before end_time {end}")
        return ref, start, end, acc, period

    def Prepare(self) -> dict:
        """The nominal inverse and the nominal computed-torque feedforward (computed once,
        shared by all samples).

        Returns
        -------
        dict
            ``{"inverse", "feedforward", "method"}``.
        """
        ref, start, end, _, _ = self._Settings()
        arm = self.nominal.ToArmParams(num_modes=self.num_modes)
        plant = FlexibleArm(arm)
        inverse = ComputeStableInverse(plant, ref, context=ch6.MakeStartContext(plant, ref.y0),
                                       output_port_index="y", method=self.method)
        t_lo = min(start, ref.t0)
        ff = MakeFeedforwardTrajectory(arm, ref, t_lo, max(end, ref.tf))
        return {"inverse": Lightweight(inverse), "feedforward": ff, "method": inverse.method}

    def Simulate(self, prepared, params) -> dict:
        """Both closed loops on one sampled plant.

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
        ref, start, end, acc, period = self._Settings()
        arm = params.ToArmParams(num_modes=self.num_modes)
        gains = ch6.TwoLinkGains()
        x0 = ch6.RestState(arm, ref.y0)
        si = ch6.MakeTrackingDiagram(FlexibleArm(arm), prepared["inverse"], gains,
                                     log_period=period)
        ct = MakeComputedTorqueDiagram(FlexibleArm(arm), ref, gains.Kp, gains.Kd,
                                       t_start=min(start, ref.t0), t_end=max(end, ref.tf),
                                       feedforward_trajectory=prepared["feedforward"],
                                       log_period=period)
        run = {"start": start, "end": end, "initial_state": x0, "accuracy": acc}
        return {"max_error": _TrackingError(si, ref, integrator="runge_kutta3", **run),
                "baseline_max_error": _TrackingError(ct, ref, integrator="runge_kutta3", **run)}

    def Settings(self) -> dict:
        """The resolved simulation settings (for the report)."""
        ref, start, end, acc, period = self._Settings()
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
    name, num_outputs, baseline_name
        As :class:`TwoLinkStudy`.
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
        if self.nominal is None:
            object.__setattr__(self, "nominal", FlexibleJointParams())
        _CheckParameterNames(self.nominal, self.parameters)

    def _Settings(self):
        """``(reference, start, end)`` with the run report's defaults."""
        ref = self.reference if self.reference is not None else ThesisReference()
        start = ch5.DEFAULT_START_TIME if self.start_time is None else float(self.start_time)
        end = float(ref.tf + ch5.SIMULATION_TAIL_S) if self.end_time is None else float(
            self.end_time)
        if not start < end:
            raise ValueError(f"start_time {start} must be before end_time {end}")
        return ref, start, end

    def Prepare(self) -> dict:
        """The nominal inverse (computed once, shared by all samples).

        Returns
        -------
        dict
            ``{"inverse", "method"}``.
        """
        ref, _, _ = self._Settings()
        plant = FlexibleJointPlant(self.nominal)
        inverse = ComputeStableInverse(plant, ref, context=ch5.MakeStartContext(plant, ref.y0[0]),
                                       output_port_index="y", method=self.method)
        return {"inverse": Lightweight(inverse), "method": inverse.method}

    def Simulate(self, prepared, params) -> dict:
        """Both closed loops on one sampled plant (as :meth:`TwoLinkStudy.Simulate`).

        Parameters
        ----------
        prepared, params
            From :meth:`Prepare`; the sampled :class:`FlexibleJointParams`.
        """
        ref, start, end = self._Settings()
        gains = ch5.FlexibleJointGains()
        x0 = ch5.RestState(ref.y0[0])
        si = ch5.MakeTrackingDiagram(FlexibleJointPlant(params), prepared["inverse"], gains,
                                     log_period=self.log_period)
        comp = MakeIoLinearizationDiagram(FlexibleJointPlant(params), ref,
                                          t_start=min(start, ref.t0) - 0.1, t_end=end + 0.1,
                                          gains=gains.IoLinearizationGains(),
                                          design_params=self.nominal, log_period=self.log_period)
        run = {"start": start, "end": end, "initial_state": x0, "accuracy": self.accuracy}
        # the PD loop is stiff (radau3), the comparator is not
        return {"max_error": _TrackingError(si, ref, integrator="radau3", **run),
                "baseline_max_error": _TrackingError(comp, ref, integrator="runge_kutta3", **run)}

    def Settings(self) -> dict:
        """The resolved simulation settings (for the report)."""
        ref, start, end = self._Settings()
        return {"reference": ref.to_dict(), "start_time": start, "end_time": end,
                "accuracy": self.accuracy, "grid_step": self.log_period, "method": self.method,
                "baseline": self.baseline_name}


#: Robot name (as on the command line) -> study case class.
STUDY_ROBOTS = {"two-link": TwoLinkStudy, "flexible-joint": FlexibleJointStudy}


def _CheckParameterNames(nominal, names):
    """ValueError unless ``names`` are numeric fields of the dataclass ``nominal``."""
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

    Returns
    -------
    TwoLinkStudy or FlexibleJointStudy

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
