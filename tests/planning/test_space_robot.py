"""Tests of drake_stableinv.planning (thesis Sec. 7.3-7.5, Definition 10).

1. the series reference (7.35): rest to rest, derivatives against finite differences
2. the closed-form linear inverse against the engine's exact linear inverse of the linearized
   zero-momentum model; quadrature convergence; decay of the tails
3. evaluation of the thesis's p*, tf* (7.64) and of the sinusoid (7.70)
4. MathematicalProgram with SNOPT and IPOPT: success, the same optimum, boundary conditions,
   residuals; optimality against an independent convex scan over T (Clarabel SOCPs)
"""

import dataclasses

import numpy as np
import pytest
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from pydrake.systems.primitives import LinearSystem

from drake_stableinv import ComputeStableInverse, SolverUnavailableError
from drake_stableinv.planning import (
    THESIS_P_STAR,
    THESIS_TF_STAR_MINUS_T0,
    EvaluateTrajectory,
    LinearInverseModel,
    NormalizedCoefficients,
    PlanningProblem,
    PlanTrajectory,
    SeriesReference,
    SinusoidCoefficients,
    SolverAvailable,
)
from drake_stableinv.planning.space_robot import _Normalized
from drake_stableinv.robots.space_robot import ReducedLinearization, SpaceRobotParams
from drake_stableinv.trajectories import Reference

P = SpaceRobotParams()
PROBLEM = PlanningProblem()
DEG = np.pi / 180


@pytest.fixture(scope="module")
def model():
    return LinearInverseModel(P, PROBLEM)


def _skip_unless(name):
    if not SolverAvailable(name):
        pytest.skip(f"{name.upper()} is not available in this Drake build")


@pytest.fixture(scope="module")
def snopt_result(model):
    _skip_unless("snopt")
    return PlanTrajectory(P, PROBLEM, solver="snopt", model=model)


@pytest.fixture(scope="module")
def ipopt_result(model):
    _skip_unless("ipopt")
    return PlanTrajectory(P, PROBLEM, solver="ipopt", model=model)


# ---- 1. reference -------------------------------------------------------------------------------


def test_series_reference_is_rest_to_rest_with_consistent_derivatives():
    rng = np.random.default_rng(0)
    p = NormalizedCoefficients(rng.normal(size=(3, 2)))
    ref = SeriesReference(10.0, 19.5, [0.4, 9.9], [7.6, 0.0], p)
    D = ref.Derivatives(np.array([10.0, 19.5 - 1e-12]), 2)
    np.testing.assert_allclose(D[0][:, 0], [0.4, 9.9], atol=1e-12)
    np.testing.assert_allclose(D[0][:, 1], [7.6, 0.0], atol=1e-9)
    np.testing.assert_allclose(D[1:], 0.0, atol=1e-9)  # velocity, acceleration vanish at both ends
    t = np.linspace(10.3, 19.2, 7)
    h = 1e-5
    D = ref.Derivatives(t, 3)
    for k in range(3):
        fd = (ref.Derivatives(t + h, k)[k] - ref.Derivatives(t - h, k)[k]) / (2 * h)
        np.testing.assert_allclose(D[k + 1], fd, atol=1e-6 * max(1.0, np.abs(D[k + 1]).max()))
    # the sinusoid (7.70) is the cycloid
    ys = SeriesReference(0.0, 2.0, [0.0, 0.0], [1.0, 2.0], SinusoidCoefficients(1))
    tau = 0.3
    np.testing.assert_allclose(ys.value(0.6), np.array([1.0, 2.0]) * (tau - np.sin(2 * np.pi * tau)
                                                                      / (2 * np.pi)))
    assert isinstance(ref, Reference) and ref.to_dict()["profile"] == "series"
    with pytest.raises(ValueError, match="p_1"):
        SeriesReference(0.0, 1.0, [0, 0], [1, 1], [[0.5, 0.5], [0.2, 0.5]])


def test_endpoints_are_the_thesis_configurations():
    y0, yf = PROBLEM.Endpoints(P)
    np.testing.assert_allclose(y0, [5 * np.sin(5 * DEG), 5 + 5 * np.cos(5 * DEG)], atol=1e-14)
    np.testing.assert_allclose(yf, [5 * np.sin(50 * DEG) + 5 * np.sin(130 * DEG), 0.0], atol=1e-14)


# ---- 2. closed form -------------------------------------------------------------------------------


class _Shifted(Reference):
    """``y_d - y_lin`` for the linear system (deviation output)."""

    def __init__(self, ref, y_lin):
        self._ref, self._y = ref, y_lin
        self.t0, self.tf = ref.t0, ref.tf
        self.y0, self.yf = ref.y0 - y_lin, ref.yf - y_lin

    def breaks(self):
        return self._ref.breaks()

    def _inner_derivatives(self, t, order):
        D = np.array(self._ref._inner_derivatives(t, order))
        D[0] -= self._y[:, None]
        return D


def test_closed_form_equals_engine_linear_inverse(model):
    T = 9.9
    p = NormalizedCoefficients([[0.93, 0.79], [0.01, 0.04], [0.06, 0.16]])
    ref = PROBLEM.Reference(P, T, p)
    A, B, C = ReducedLinearization(P, PROBLEM.theta_lin)
    sys = LinearSystem(A, B, C, np.zeros((2, 2)))
    ctx = sys.CreateDefaultContext()
    x0 = np.zeros(12)
    x0[:2] = model.zero_dynamics.M_y @ (ref.y0 - model.zero_dynamics.y)
    ctx.SetContinuousState(x0)
    sys.get_input_port(0).FixValue(ctx, np.zeros(2))
    res = ComputeStableInverse(sys, _Shifted(ref, model.zero_dynamics.y), context=ctx,
                               method="linear", tolerance=1e-7, time_step=0.02)
    ts = np.linspace(res.window[0] + 0.1, res.window[1] - 0.1, 301)
    ud = np.column_stack([res.u_d.value(t).ravel() for t in ts])
    xd = np.column_stack([res.x_d.value(t).ravel() for t in ts])
    sig = np.einsum("iKk,k->iK", model.Signals(ts - PROBLEM.t0, T), p.reshape(-1))
    assert np.abs(sig[:2] - ud).max() < 1e-6 * np.abs(ud).max()
    assert np.abs(sig[2:6] - xd[2:6]).max() < 1e-6 * np.abs(xd[2:6]).max()
    # spacecraft rates: vdot = J_v rdot (world frame at theta0_lin)
    assert np.abs(sig[6:] - model.zero_dynamics.J_v @ xd[6:]).max() < 1e-8
    # the L2 norm over the window equals the Gram form (window long enough for 1e-7)
    u_l2 = np.sqrt(p.reshape(-1) @ model.Grams(T)[0] @ p.reshape(-1))
    assert res.Metrics().u_d_l2 == pytest.approx(u_l2, rel=1e-4)


def test_quadrature_converged_and_tails_decayed(model):
    fine = LinearInverseModel(P, dataclasses.replace(PROBLEM, num_quadrature=400))
    for T in (6.0, 10.6, 30.0):
        for a, b in zip(model.Grams(T), fine.Grams(T), strict=True):
            assert np.abs(a - b).max() <= 1e-10 * np.abs(b).max()
    # the sampled tails reach tail_tolerance of the slowest mode
    su, ss = model.rates
    assert -model.pre_offsets.min() * su >= np.log(1 / PROBLEM.tail_tolerance)
    assert model.post_offsets.max() * ss >= np.log(1 / PROBLEM.tail_tolerance)
    # hyperbolic zero dynamics at the linearization point: 6 stable, 2 unstable
    assert model.stable.sum() == 6


def test_signals_continuous_at_t0_and_tf(model):
    T = 10.0
    p = NormalizedCoefficients(THESIS_P_STAR).reshape(-1)
    e = 1e-9
    S = model.Signals(np.array([-e, 0.0, e, T - e, T, T + e]), T)
    sig = np.einsum("iKk,k->iK", S, p)
    # q, qdot (hence vdot) are continuous; u is continuous too (ydd is)
    np.testing.assert_allclose(sig[:, 0], sig[:, 1], atol=1e-7)
    np.testing.assert_allclose(sig[:, 3], sig[:, 5], atol=1e-7)


# ---- 3. evaluations --------------------------------------------------------------------------------


def test_thesis_optimum_and_sinusoid_on_our_model(model):
    thesis = EvaluateTrajectory(P, PROBLEM, THESIS_TF_STAR_MINUS_T0,
                                NormalizedCoefficients(THESIS_P_STAR), model=model)
    sinus = EvaluateTrajectory(P, PROBLEM, THESIS_TF_STAR_MINUS_T0, SinusoidCoefficients(1),
                               model=model)
    # on our model the thesis's p* is feasible (just: |q11| peaks at 0.1237 < 0.125) ...
    assert thesis.feasible, thesis.violations
    assert thesis.max_abs_q[0] == pytest.approx(0.12371, abs=2e-5)
    assert thesis.cost == pytest.approx(5.91357, abs=1e-4)
    # ... and the sinusoid with the same duration is not (|q11| = 0.1585)
    assert not sinus.feasible
    assert any("q11" in v for v in sinus.violations)
    assert sinus.u_l2 < thesis.u_l2 * 1.0 and sinus.q_l2 > thesis.q_l2
    # the cost is the sum of its terms
    assert thesis.cost == pytest.approx(sum(thesis.cost_terms.values()), rel=1e-14)
    assert thesis.cost_terms["time"] == pytest.approx(0.5 * 10.6)


def test_printed_p_star_does_not_sum_to_one():
    p = np.array(THESIS_P_STAR)
    np.testing.assert_allclose(p.sum(axis=0), [1.0, 0.9999], atol=1e-12)
    np.testing.assert_allclose(NormalizedCoefficients(p).sum(axis=0), [1.0, 1.0], atol=1e-15)
    ev = EvaluateTrajectory(P, PROBLEM, 10.6, p)
    assert not ev.feasible and "not [1, 1]" in ev.violations[-1]


# ---- 4. optimization ------------------------------------------------------------------------------------


@pytest.mark.solver
def test_snopt_finds_feasible_optimum_fast(snopt_result):
    r = snopt_result
    assert r.success, r.solution_status
    # "within 5 s": CPU time of the solve (wall time depends on the load of a shared machine)
    assert r.cpu_s < 5.0
    ev = r.evaluation
    assert ev.feasible and max(ev.residuals.values()) <= 1e-6
    # the vibration constraint |q11| <= 0.125 is active
    assert ev.residuals["q"] == pytest.approx(0.0, abs=1e-6)
    # boundary conditions of the planned reference
    ref = r.reference
    y0, yf = PROBLEM.Endpoints(P)
    D = ref.Derivatives(np.array([ref.t0, ref.tf - 1e-12]), 2)
    np.testing.assert_allclose(D[0][:, 0], y0, atol=1e-12)
    np.testing.assert_allclose(D[0][:, 1], yf, atol=1e-9)
    np.testing.assert_allclose(D[1:], 0.0, atol=1e-8)
    np.testing.assert_allclose(r.p.sum(axis=0), [1.0, 1.0], atol=1e-12)
    assert ref.t0 == PROBLEM.t0
    # our optimum beats the thesis's p* and the (infeasible) sinusoid on our model
    thesis = EvaluateTrajectory(P, PROBLEM, 10.6, NormalizedCoefficients(THESIS_P_STAR))
    assert ev.cost < thesis.cost
    assert ev.cost == pytest.approx(5.6311149, abs=1e-6)
    assert ev.tf_minus_t0 == pytest.approx(9.934478, abs=1e-5)


@pytest.mark.solver
def test_snopt_and_ipopt_reach_the_same_optimum(snopt_result, ipopt_result):
    assert ipopt_result.success, ipopt_result.solution_status
    a, b = snopt_result.evaluation, ipopt_result.evaluation
    assert abs(a.cost - b.cost) <= 1e-6 * a.cost
    assert a.tf_minus_t0 == pytest.approx(b.tf_minus_t0, abs=1e-5)
    np.testing.assert_allclose(a.p, b.p, atol=1e-5)


@pytest.mark.solver
def test_optimum_matches_convex_scan_over_duration(model, snopt_result):
    """For fixed T the problem is a second-order cone program in p (norms of linear maps, linear
    constraints): solve it with Clarabel on a grid of T around the optimum."""

    def inner(T):
        S, Qu, Qq = model.Basis(T)
        A = _Normalized(model, S)
        prog = MathematicalProgram()
        c = prog.NewContinuousVariables(6)
        t = prog.NewContinuousVariables(2)
        for k, Q in enumerate((Qu, Qq)):
            L = np.linalg.cholesky(Q + 1e-14 * np.eye(6)).T
            sel = np.zeros((1, 2))
            sel[0, k] = 1.0
            prog.AddLorentzConeConstraint(
                np.vstack([np.hstack([np.zeros((1, 6)), sel]), np.hstack([L, np.zeros((6, 2))])]),
                np.zeros(7), np.concatenate([c, t]))
        prog.AddLinearConstraint(A, -np.ones(A.shape[0]), np.ones(A.shape[0]), c)
        Aeq = np.zeros((2, 6))
        Aeq[0, 0::2] = Aeq[1, 1::2] = 1.0
        prog.AddLinearEqualityConstraint(Aeq, np.ones(2), c)
        prog.AddLinearCost(PROBLEM.w_u * t[0] + PROBLEM.w_q * t[1])
        res = ClarabelSolver().Solve(prog)
        return PROBLEM.w_t * T + res.get_optimal_cost() if res.is_success() else np.inf

    T_star = snopt_result.tf_minus_t0
    J_star = snopt_result.cost
    assert inner(T_star - 0.05) == np.inf  # shorter moves are infeasible
    for T in (T_star + 0.02, T_star + 0.2, T_star + 1.0):
        assert inner(T) > J_star
    assert inner(T_star + 1e-6) == pytest.approx(J_star, abs=1e-5)


def test_unknown_or_unavailable_solver():
    with pytest.raises(ValueError, match="unknown solver"):
        PlanTrajectory(P, PROBLEM, solver="cplex")
    assert isinstance(SolverAvailable("ipopt"), bool)
    assert issubclass(SolverUnavailableError, RuntimeError)


# ---- 5. command line (plan only) and the diagram script -----------------------------------------------

PLANNING_KEYS = {"solver", "success", "tf_minus_t0", "p", "cost", "cost_terms", "u_l2", "q_l2",
                 "max_abs_u", "max_abs_q", "max_abs_vdot", "runtime_s", "thesis_p_star",
                 "sinusoid"}


@pytest.mark.solver
def test_cli_plan_only_report(tmp_path):
    _skip_unless("snopt")
    import json

    from drake_stableinv.cli import main

    out = tmp_path / "plan.json"
    rc = main(["run", "space-robot", "--planning-model", "linear", "--plan-only", "--json", str(out),
               "--quiet"])
    assert rc == 0
    report = json.loads(out.read_text())
    assert report["robot"] == "space-robot"
    pl = report["planning"]
    assert PLANNING_KEYS <= set(pl)
    assert pl["solver"] == "snopt" and pl["success"] is True
    assert len(pl["p"]) == 3 and all(len(row) == 2 for row in pl["p"])
    assert set(pl["cost_terms"]) == {"time", "control", "vibration"}
    assert len(pl["max_abs_u"]) == 2 and len(pl["max_abs_q"]) == 4 and len(pl["max_abs_vdot"]) == 3
    for key in ("thesis_p_star", "sinusoid"):
        assert {"cost", "u_l2", "q_l2", "feasible", "violations"} <= set(pl[key])
        assert isinstance(pl[key]["feasible"], bool) and isinstance(pl[key]["violations"], list)
    assert pl["sinusoid"]["feasible"] is False and pl["thesis_p_star"]["feasible"] is True
    assert pl["cost"] < pl["thesis_p_star"]["cost"]
    assert "inverse" not in report and "tracking" not in report
    # the choices that differ from the thesis are reported, with the parameters used
    assert report["parameters"]["h"] == 1.5 and report["parameters"]["k2"] == 0.01
    assert pl["choices"]["linearization_theta_deg"] == pytest.approx([25.0, 45.0])
    assert len(report["zero_dynamics_eigenvalues"]) == 8


@pytest.mark.solver
def test_cli_ipopt_with_two_terms_and_settings(tmp_path):
    _skip_unless("ipopt")
    import json

    from drake_stableinv.cli import main

    out = tmp_path / "plan.json"
    rc = main(["run", "space-robot", "--planning-model", "linear", "--plan-only", "--solver",
               "ipopt", "--terms", "2", "--set", "h=1.0", "--json", str(out), "--quiet"])
    assert rc == 0
    pl = json.loads(out.read_text())["planning"]
    assert pl["solver"] == "ipopt" and pl["success"] is True and len(pl["p"]) == 2
    np.testing.assert_allclose(np.sum(pl["p"], axis=0), [1.0, 1.0], atol=1e-9)


def test_cli_errors_are_one_line(capsys):
    from drake_stableinv.cli import main

    assert main(["run", "space-robot", "--set", "nonsense=1", "--plan-only"]) == 2
    err = capsys.readouterr().err
    assert "unknown parameter" in err and "theta_lin1" in err and "Traceback" not in err
    assert main(["run", "space-robot", "--plan-only", "--reference",
                 '{"profile": "thesis", "tf": 20}']) == 2
    assert "only 't0'" in capsys.readouterr().err


def test_options_defaults_are_the_command_line_defaults():
    from drake_stableinv.chapters.ch7 import Options, SpaceRobotExperimentParams, SpaceRobotGains

    options = Options()
    assert (options.solver, options.terms, options.plan_only) == ("snopt", 3, False)
    assert options.params == SpaceRobotExperimentParams() and options.gains == SpaceRobotGains()
    assert options.reference is None and options.start_time is None


def test_gains_take_a_number_or_a_pair_per_joint():
    from drake_stableinv.chapters.ch7 import SpaceRobotGains

    gains = SpaceRobotGains(Kp=30, Kd=[10.0, 20.0])
    assert gains.Kp == (30.0, 30.0) and gains.Kd == (10.0, 20.0)
    assert SpaceRobotGains(Kd=5.0).Kp == (50.0, 50.0)
    np.testing.assert_array_equal(gains.Matrix(), [[30, 0, 10, 0], [0, 30, 0, 20]])
    with pytest.raises(ValueError, match="gains: Kp must be positive and finite"):
        SpaceRobotGains(Kp=-1.0)
    with pytest.raises(ValueError, match="gains: Kd must be positive and finite"):
        SpaceRobotGains(Kd=[1.0, float("inf")])


# ---- 6. nonlinear inverse and tracking (slow) ---------------------------------------------------------


#: The README's Chapter 7 numbers (``drake-stableinv run space-robot``): the planned move has no
#: nonlinear inverse (the relative degree is lost near t = 17.35 s); the shortest feasible move of
#: the planned shape, its torques and its tracking on the free-floating plant.
README_CH7 = {
    "planned_tf_minus_t0": 9.934,
    "lost_time": 17.35, "lost_theta_deg": [-1.8, 96.9],
    "min_feasible_tf_minus_t0": 16.97, "min_feasible_bracket": [16.86, 16.97],
    "u_d_peak": [62.8, 5.70], "start_time": -3.46,
    "max_error": [7.7e-5, 1.8e-4], "pd_alone_max_error": [1.20, 2.14],
    "momentum_drift": 4.1e-7, "spacecraft_max_deviation": 8.5e-6,
}


@pytest.mark.slow
@pytest.mark.solver
def test_full_run_inverse_and_tracking(tmp_path):
    """The whole experiment: planning, nonlinear inverse on the exact reduced model (continued in
    the duration when the planned move has none), tracking on the free-floating plant; the
    README's numbers, and the checks that do not depend on them (the inverse replayed through the
    reduced model and the full plant, momentum conservation, PD alone far worse)."""
    _skip_unless("snopt")
    import json

    from drake_stableinv.cli import main

    out = tmp_path / "run.json"
    rc = main(["run", "space-robot", "--planning-model", "linear", "--json", str(out), "--quiet", "--plot",
               str(tmp_path / "fig.png")])
    assert rc == 0
    report = json.loads(out.read_text())
    inv, readme = report["inverse"], README_CH7
    # the planned move has no inverse: reported, with where the relative degree is lost
    assert report["planning"]["tf_minus_t0"] == pytest.approx(readme["planned_tf_minus_t0"],
                                                               abs=1e-3)
    assert "error" in inv and inv["error_kind"] == "RelativeDegreeError"
    assert inv["planned_tf_minus_t0"] == pytest.approx(report["planning"]["tf_minus_t0"])
    lost = inv["relative_degree_lost"]
    t0 = report["reference"]["t0"]
    assert t0 <= lost["time"] <= t0 + inv["planned_tf_minus_t0"]
    assert lost["time"] == pytest.approx(readme["lost_time"], abs=0.01)
    np.testing.assert_allclose(lost["theta_deg"], readme["lost_theta_deg"], atol=0.1)
    # the grid sample (0.1 s) nearest the singular point: nearly, not exactly, singular
    assert lost["decoupling_ratio"] < 0.05 and len(lost["theta_deg"]) == 2
    # the shortest feasible move of the planned shape
    assert "shortest feasible" in inv["move"]
    assert inv["min_feasible_tf_minus_t0"] == pytest.approx(readme["min_feasible_tf_minus_t0"],
                                                            abs=0.005)
    lo, hi = inv["min_feasible_bracket"]
    assert lo < hi == inv["min_feasible_tf_minus_t0"]
    np.testing.assert_allclose([lo, hi], readme["min_feasible_bracket"], atol=0.005)
    assert inv["tf_minus_t0"] == inv["min_feasible_tf_minus_t0"]
    np.testing.assert_allclose(inv["u_d_peak"], readme["u_d_peak"], rtol=2e-3)
    for key in ("method", "iterations", "window", "u_d_l2", "preactuation_s", "runtime_s"):
        assert key in inv
    assert inv["window"][0] == pytest.approx(readme["start_time"], abs=0.005)
    # the inverse checked itself between its samples, within what its tolerance promises
    assert 0 < inv["error_estimate"] < 1e3 * inv["options"]["tolerance"]
    # the inverse replays through the reduced model and the full plant (independent checks)
    ver = inv["verification"]
    assert max(ver["reduced_model_residual"], ver["full_plant_residual"]) < 1e-9
    tr = report["tracking"]
    for key in ("start_time", "max_error", "runtime_s", "momentum_drift", "spacecraft_final",
                "spacecraft_planned"):
        assert key in tr
    assert tr["start_time"] == pytest.approx(inv["window"][0])
    np.testing.assert_allclose(tr["max_error"], readme["max_error"], rtol=0.05)
    np.testing.assert_allclose(report["baseline"]["max_error"], readme["pd_alone_max_error"],
                               rtol=0.01)
    assert tr["momentum_drift"] < 1e-6  # conserved (the README: 4.1e-7)
    assert tr["momentum_drift"] == pytest.approx(readme["momentum_drift"], rel=0.1)
    assert max(tr["spacecraft_max_deviation"]) == pytest.approx(
        readme["spacecraft_max_deviation"], rel=0.1)
    # feedforward + PD tracks better than PD alone, and the spacecraft drifts as planned
    assert max(tr["max_error"]) < 1e-3 * max(report["baseline"]["max_error"])
    assert np.allclose(tr["spacecraft_final"], tr["spacecraft_planned"], atol=1e-4)
    assert (tmp_path / "fig.png").stat().st_size > 10_000
