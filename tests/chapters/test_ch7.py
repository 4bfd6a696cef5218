"""Tests of the Chapter 7 nonlinear inverse and tracking (drake_stableinv.chapters.ch7 and its
``_ch7_*`` modules).

1. why the planned move is hard: the start configuration is 5 deg from the elbow singularity, and
   the exact tip output (``|l + i w|``) couples the deflection quadratically into the weak radial
   direction (velocity-dependent reference dynamics), while (7.16)-(7.17) does not
2. the planned move loses the relative degree: RelativeDegreeError with time and configuration
3. the continuation in the duration brackets the shortest feasible move (logic, with a stand-in)
4. an inverse of a feasible move replays through the reduced model and the full plant, and the
   joint PD (6.69) around it tracks the tip on the free-floating plant from rest, far better than
   PD alone, with conserved momentum and the planned spacecraft drift
"""

import dataclasses

import numpy as np
import pytest

from drake_stableinv.chapters import _ch7_inverse, _ch7_tracking
from drake_stableinv.chapters import ch7 as exp_mod
from drake_stableinv.exceptions import ConvergenceError, RelativeDegreeError
from drake_stableinv.inversion.analysis import LinearizeAt, ReportFromLinearization, SelectPorts
from drake_stableinv.inversion.reference_dynamics import MakeReferenceDynamics
from drake_stableinv.planning import (
    EvaluateTrajectory,
    LinearInverseModel,
    PlanTrajectory,
    SolverAvailable,
)
from drake_stableinv.robots.space_robot import (
    SpaceRobotParams,
    TipCoordinatePlant,
    TipJacobian,
)

PARAMS = exp_mod.SpaceRobotExperimentParams()
ROBOT = PARAMS.Robot()
PROBLEM = PARAMS.Problem()


@pytest.fixture(scope="module")
def plan():
    for name in ("snopt", "ipopt"):
        if SolverAvailable(name):
            return PlanTrajectory(ROBOT, PROBLEM, solver=name)
    pytest.skip("neither SNOPT nor IPOPT is available in this Drake build")


def test_experiment_uses_the_thesis_output_and_exact_kinematics():
    assert ROBOT.output == "thesis" and ROBOT.kinematics == "exact"
    assert SpaceRobotParams().output == "exact"  # the robot module's own default is unchanged


# ---- 1. the cause ----------------------------------------------------------------------------


def test_start_is_near_the_elbow_singularity_and_the_planning_model_underestimates(plan):
    def sigma_min(theta):
        J = TipJacobian(ROBOT, np.concatenate([theta, np.zeros(4)]))
        return np.linalg.svd(J[:, :2], compute_uv=False)[-1]

    s_start, s_lin = sigma_min(PROBLEM.theta_initial), sigma_min(PROBLEM.theta_lin)
    assert s_start < 0.2 and s_lin > 8 * s_start
    # the planned trajectory on the linear inverse linearized at the start configuration
    at_start = dataclasses.replace(PROBLEM, theta_lin=PROBLEM.theta_initial)
    ev = EvaluateTrajectory(ROBOT, at_start, plan.tf_minus_t0, plan.p,
                            model=LinearInverseModel(ROBOT, at_start))
    assert plan.evaluation.feasible and not ev.feasible
    assert ev.max_abs_u.max() > 5 * max(PROBLEM.eps_u)
    assert ev.max_abs_q.max() > 4 * max(PROBLEM.eps_q)


def _ReferenceDynamics(robot):
    plant = TipCoordinatePlant(robot)
    y0, _ = PROBLEM.Endpoints(robot)
    ctx = plant.CreateDefaultContext()
    x0 = np.zeros(12)
    x0[:2] = y0
    ctx.SetContinuousState(x0)
    plant.get_input_port(0).FixValue(ctx, np.zeros(2))
    u_port, y_port = SelectPorts(plant, None, None)
    report = ReportFromLinearization(LinearizeAt(plant, ctx, u_port, y_port))
    return MakeReferenceDynamics(plant, report, ctx, u_port, y_port, "system", "auto"), y0


def test_exact_tip_output_makes_the_reference_dynamics_velocity_dependent():
    """At the start, a radial tip speed of 3 cm/s moves the unstable zero-dynamics eigenvalue by
    more than 0.2 1/s with the exact tip point, by less than 0.02 1/s with (7.16)-(7.17)."""
    shift = {}
    for output in ("exact", "thesis"):
        rd, y0 = _ReferenceDynamics(dataclasses.replace(ROBOT, output=output))
        Y = np.zeros((rd.max_order + 1, 2, 2))
        Y[0] = y0[:, None]
        Y[1, 1, 1] = 0.03  # radial (y2) tip speed [m/s] at the second sample
        ev = rd.Evaluate(Y, np.zeros((rd.num_states, 2)), jacobian=True)
        lam = [np.linalg.eigvals(A).real.max() for A in ev.zdot_z]
        assert lam[0] == pytest.approx(0.684, abs=5e-3)  # same zero dynamics at rest
        shift[output] = lam[1] - lam[0]
    assert shift["exact"] > 0.2
    assert abs(shift["thesis"]) < 0.02


# ---- 2. loss of relative degree ----------------------------------------------------------------


def test_planned_move_loses_relative_degree_with_time_and_configuration(plan):
    ref = PROBLEM.Reference(ROBOT, plan.tf_minus_t0, plan.p)
    with pytest.raises(RelativeDegreeError) as info:
        exp_mod.NonlinearInverse(ROBOT, ref, **exp_mod.INVERSE_OPTIONS)
    err = info.value
    assert ref.t0 <= err.time <= ref.tf
    assert "theta = [" in str(err) and "q = [" in str(err)
    config = _ch7_inverse.Configuration(ROBOT, err.state)
    # the reported state is the grid sample (0.1 s step) nearest the point where det(beta) changes
    # sign or sigma_min(beta) falls below the tolerance: nearly singular, not exactly
    assert config["decoupling_ratio"] < 0.05
    assert np.all(np.abs(config["q"]) < 1.0) and len(config["theta_deg"]) == 2


def test_configuration_of_bad_states_is_none():
    assert _ch7_inverse.Configuration(ROBOT, None) is None
    assert _ch7_inverse.Configuration(ROBOT, np.full(12, np.nan)) is None
    far = np.zeros(12)
    far[:2] = [30.0, 0.0]  # out of reach
    assert _ch7_inverse.Configuration(ROBOT, far) is None


# ---- 3. continuation in the duration -----------------------------------------------------------


def test_duration_continuation_brackets_the_threshold():
    """Stand-in inverse: from scratch it fails below 21 s (an artifact of the cold start), warm
    started below 19 s.  The search grows the duration cold until 22.275 s converges, steps down
    warm by 0.95 to the first failure, then bisects: the bracket is the warm threshold's."""
    cold_threshold, warm_threshold = 21.0, 19.0
    calls = []

    def fake(robot, ref, **options):
        T = ref.tf - ref.t0
        guess = options.get("initial_guess")
        calls.append((T, guess))
        if T < (cold_threshold if guess is None else warm_threshold):
            raise ConvergenceError("stand-in: no inverse", time=ref.t0, state=None)
        return ("inverse", T)

    p = np.array([[1.0, 1.0]])
    res, T_used, attempts = _ch7_inverse.InverseWithDurationContinuation(
        ROBOT, PROBLEM, p, 9.9, invert=fake, growth=1.5, bisections=3)
    assert res == ("inverse", T_used)
    assert [a.phase for a in attempts] == ["cold"] * 3 + ["step"] * 4 + ["bisect"] * 3
    assert [a.ok for a in attempts[:7]] == [False, False, True, True, True, True, False]
    first_fail = 22.275 * 0.95**4  # 18.14 s
    last_step = 22.275 * 0.95**3  # 19.10 s
    assert attempts[6].tf_minus_t0 == pytest.approx(first_fail)
    lo = max(a.tf_minus_t0 for a in attempts if not a.ok and a.warm_start is not None)
    assert lo < warm_threshold <= T_used < cold_threshold
    assert T_used - lo == pytest.approx((last_step - first_fail) / 8)  # three halvings
    # every warm start comes from the shortest converged longer move, and is its result
    for k, (T, guess) in enumerate(calls):
        done = [a.tf_minus_t0 for a in attempts[:k] if a.ok and a.tf_minus_t0 > T]
        if attempts[k].phase == "cold":
            assert guess is None and attempts[k].warm_start is None
        else:
            assert attempts[k].warm_start == min(done)
            assert guess[0] == "inverse" and guess[1] == pytest.approx(min(done), abs=1e-9)
    assert not attempts[0].ok and attempts[0].kind == "ConvergenceError"
    # the planned move itself feasible: one attempt
    calls.clear()
    res, T_used, attempts = _ch7_inverse.InverseWithDurationContinuation(
        ROBOT, PROBLEM, p, 25.0, invert=fake)
    assert T_used == 25.0 and len(calls) == 1 and attempts[0].ok
    # warm starts converge down to min_duration: stop there, no bisection
    calls.clear()
    res, T_used, attempts = _ch7_inverse.InverseWithDurationContinuation(
        ROBOT, PROBLEM, p, 20.0, invert=fake, growth=1.5, min_duration=27.0)
    assert [a.phase for a in attempts] == ["cold", "cold", "step", "step"]
    assert all(a.ok for a in attempts[1:]) and T_used == pytest.approx(30.0 * 0.95**2)
    # nothing feasible up to the maximum
    res, T_used, _ = _ch7_inverse.InverseWithDurationContinuation(
        ROBOT, PROBLEM, p, 9.9, invert=fake, max_duration=15.0)
    assert res is None and T_used is None
    with pytest.raises(ValueError, match="step_factor"):
        _ch7_inverse.InverseWithDurationContinuation(
            ROBOT, PROBLEM, p, 9.9, invert=fake, step_factor=1.0)


# ---- 4. replay and tracking --------------------------------------------------------------------

LONG = 25.0  # [s], a move with an inverse (the planned shape p)


@pytest.fixture(scope="module")
def long_inverse(plan):
    ref = PROBLEM.Reference(ROBOT, LONG, plan.p)
    return exp_mod.NonlinearInverse(ROBOT, ref, **exp_mod.INVERSE_OPTIONS), ref


def test_inverse_replays_through_the_reduced_model_and_the_full_plant(long_inverse):
    res, ref = long_inverse
    ver = _ch7_tracking.VerifyInverse(ROBOT, res, ref)
    assert ver["num_samples"] >= 200
    assert ver["reduced_model_residual"] < 1e-9
    assert ver["full_plant_residual"] < 1e-9
    assert ver["output_residual_m"] < 1e-9
    assert ver["momentum_rate"] < 1e-9
    # the decoupling matrix stays regular along it
    _, times, r, _ = _ch7_inverse.DesiredJointTrajectory(ROBOT, res)
    ratio, _ = _ch7_inverse.DecouplingAlongInverse(ROBOT, times, r)
    assert 0.05 < ratio <= 1.0


def test_verification_detects_a_wrong_feedforward(long_inverse):
    res, ref = long_inverse
    bad = dataclasses.replace(res, u_samples=res.u_samples * 1.01)
    assert _ch7_tracking.VerifyInverse(ROBOT, bad, ref)["reduced_model_residual"] > 1e-4


def test_pd_around_the_inverse_tracks_on_the_free_floating_plant(long_inverse):
    res, ref = long_inverse
    gains = exp_mod.SpaceRobotGains()
    joint, times, r, rd = _ch7_inverse.DesiredJointTrajectory(ROBOT, res)
    planned = _ch7_tracking.PlannedSpacecraftMotion(ROBOT, times, r, rd)
    t_a, t_b = res.window
    ts, y, x, _, _ = _ch7_tracking.SimulateTracking(ROBOT, res.u_d, joint, gains, start_time=t_a,
                                                    end_time=t_b, theta_start=PROBLEM.theta_initial)
    err = np.abs(y - ref.value(ts)).max(axis=1)
    assert err.max() < 1e-4  # [m], from rest
    rigid = _ch7_tracking.RigidJointTrajectory(ROBOT, ref, t_a, t_b)
    _, yb, _, _, _ = _ch7_tracking.SimulateTracking(ROBOT, None, rigid, gains, start_time=t_a,
                                                    end_time=t_b, theta_start=PROBLEM.theta_initial)
    assert np.abs(yb - ref.value(ts)).max() > 1000 * err.max()
    assert _ch7_tracking.MomentumDrift(ROBOT, x) < 1e-6
    assert np.abs(x[:3, -1] - planned[:, -1]).max() < 1e-4
    assert np.abs(planned[2, -1]) > 0.1  # the spacecraft does turn [rad]


def test_feedforward_replays_open_loop_on_the_zero_momentum_model(long_inverse):
    """u_d alone drives ZeroMomentumPlant (joint coordinates) along y_d over 1 s windows."""
    res, ref = long_inverse
    out = _ch7_tracking.ReplayOpenLoop(ROBOT, res, ref, num_windows=3, horizon=1.0)
    assert len(out["starts"]) == 3 and out["starts"][0] == ref.t0
    assert out["max_error_m"] < 1e-5  # [m]; the Hermite-Simpson error of the 0.1 s step


def test_warm_start_continues_the_inverse_in_the_duration(long_inverse, plan):
    """The 25 s inverse, time-scaled, as the initial guess: the 23.75 s move (one 0.95 step)
    converges in fewer iterations than from scratch (4 amplitude steps) to the same inverse
    (to the tolerance 1e-4), and the 19 s move, which the cold-start bisection had bracketed as
    infeasible ([19.56, 20.49] s), converges and verifies on the reduced model and the full plant."""
    res, _ = long_inverse
    opts = exp_mod.INVERSE_OPTIONS
    ref = PROBLEM.Reference(ROBOT, 0.95 * LONG, plan.p)
    warm = exp_mod.NonlinearInverse(ROBOT, ref, initial_guess=res, **opts)
    cold = exp_mod.NonlinearInverse(ROBOT, ref, **opts)
    assert warm.info["continuation_steps"] == 1 and cold.info["continuation_steps"] == 4
    assert warm.iterations < cold.iterations
    np.testing.assert_array_equal(warm.times, cold.times)
    assert np.abs(warm.u_samples - cold.u_samples).max() < opts["tolerance"] * np.abs(
        cold.u_samples).max()
    ref19 = PROBLEM.Reference(ROBOT, 19.0, plan.p)
    r19 = exp_mod.NonlinearInverse(ROBOT, ref19, initial_guess=warm, **opts)
    assert r19.info["initial_guess"] == [pytest.approx(ref.t0), pytest.approx(ref.tf)]
    ver = _ch7_tracking.VerifyInverse(ROBOT, r19, ref19)
    assert ver["full_plant_residual"] < 1e-9 and ver["output_residual_m"] < 1e-9
