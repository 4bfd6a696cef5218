"""Ch. 7 planning on the exact model: the re-linearized inverse, its IFT gradients, the program."""

import numpy as np
import pytest

from drake_stableinv.exceptions import StableInversionError
from drake_stableinv.planning import PlanningProblem, SinusoidCoefficients
from drake_stableinv.planning.exact_inverse import (
    EvaluateExactMove,
    ExactGrid,
    InitialZ,
    ZeroDynamics,
)
from drake_stableinv.robots.space_robot import (
    DecouplingMatrix,
    ReducedForwardDynamics,
    ReducedFromTipCoordinates,
    SpaceRobotParams,
    TipJacobian,
    TipVelocityProduct,
)

ROBOT = SpaceRobotParams(output="thesis")
PROBLEM = PlanningProblem()


def test_zero_dynamics_keeps_the_output_on_the_reduced_model():
    """``u`` of :func:`ZeroDynamics` drives the reduced model (its generic, per-point path) to
    ``ydd == ydd_d`` with the returned ``qdd``."""
    rng = np.random.default_rng(3)
    K = 5
    Y = np.zeros((3, 2, K))
    Y[0] = np.array([[5.5], [5.0]]) + 0.5 * rng.standard_normal((2, K))
    Y[1] = 0.3 * rng.standard_normal((2, K))
    Y[2] = 0.2 * rng.standard_normal((2, K))
    z = np.vstack([0.05 * rng.standard_normal((4, K)), 0.1 * rng.standard_normal((4, K))])
    zdot, u, r, rd = ZeroDynamics(ROBOT, Y, z)
    for k in range(K):
        rdd = ReducedForwardDynamics(ROBOT, r[:, k], rd[:, k], u[:, k])
        np.testing.assert_allclose(rdd[2:], zdot[4:, k], rtol=1e-9, atol=1e-9)
        ydd = TipJacobian(ROBOT, r[:, k]) @ rdd + TipVelocityProduct(ROBOT, r[:, k], rd[:, k])
        np.testing.assert_allclose(ydd, Y[2, :, k], rtol=1e-9, atol=1e-9)
    s, sd = np.vstack([Y[0], z[:4]]), np.vstack([Y[1], z[4:]])
    r2, rd2 = ReducedFromTipCoordinates(ROBOT, s, sd)
    np.testing.assert_allclose(r, r2, atol=1e-12)
    np.testing.assert_allclose(zdot[:4], z[4:], atol=0)


def test_grid_keeps_its_structure_and_moves_with_the_duration():
    g = ExactGrid(10.0, 3.0, 4.0, 30, 100, 40)
    for T in (12.0, 20.0):
        t = g.Times(T)
        assert t.size == g.num_nodes == 171
        assert t[0] == pytest.approx(7.0) and t[30] == 10.0 and t[130] == 10.0 + T
        assert t[-1] == pytest.approx(14.0 + T) and np.all(np.diff(t) > 0)


@pytest.fixture(scope="module")
def start():
    """The engine's inverse of the sinusoid (7.70) at T = 20 s and the exact evaluation there."""
    from drake_stableinv.chapters.ch7 import INVERSE_OPTIONS, NonlinearInverse

    T = 20.0
    p = SinusoidCoefficients(3)
    res = NonlinearInverse(ROBOT, PROBLEM.Reference(ROBOT, T, p), **INVERSE_OPTIONS)
    t0 = PROBLEM.t0
    pre, post = t0 - res.window[0], res.window[1] - t0 - T
    grid = ExactGrid(t0, pre, post, int(np.ceil(pre / 0.1)), 250, int(np.ceil(post / 0.1)))
    theta = np.concatenate([p.ravel(), [T]])
    ev = EvaluateExactMove(ROBOT, PROBLEM, theta, grid, InitialZ(res, grid.Times(T)))
    return res, grid, theta, ev


def test_exact_inverse_agrees_with_the_engine(start):
    """The same collocation on a finer grid of the move: u_d and q_d agree with the engine's
    (a different implementation: reference dynamics of the Drake system) to the discretization
    error; the residual vanishes."""
    res, grid, theta, ev = start
    assert ev.residual < 1e-9
    inside = (ev.times >= res.window[0]) & (ev.times <= res.window[1])
    ud = np.column_stack([res.u_d.value(t).ravel() for t in ev.times[inside]])
    qd = np.column_stack([res.x_d.value(t).ravel()[2:6] for t in ev.times[inside]])
    assert np.abs(ev.u[:, inside] - ud).max() < 2e-2 * np.abs(ud).max()
    assert np.abs(ev.z[:4, inside] - qd).max() < 2e-2 * np.abs(qd).max()
    # the margin rows are sigma_min of DecouplingMatrix relative to the start configuration
    ref = PROBLEM.Reference(ROBOT, theta[-1], theta[:-1].reshape(3, 2))
    Y = ref.Derivatives(ev.times, 1)
    r, _ = ReducedFromTipCoordinates(ROBOT, np.vstack([Y[0], ev.z[:4]]),
                                     np.vstack([Y[1], ev.z[4:]]))
    sig = np.linalg.svd(DecouplingMatrix(ROBOT, r), compute_uv=False)[:, -1]
    r0 = np.concatenate([PROBLEM.theta_initial, np.zeros(4)])
    sig0 = np.linalg.svd(DecouplingMatrix(ROBOT, r0), compute_uv=False)[-1]
    assert ev.decoupling_min_ratio == pytest.approx(sig.min() / sig0, rel=1e-9)
    # the bounds hold at T = 20 s for the sinusoid on the exact model (start of the planning)
    assert ev.max_abs_u.max() < 5.0 and ev.max_abs_q.max() < 0.125
    assert 0.1 < ev.decoupling_min_ratio < 1.0


def test_ift_gradients_equal_differences_of_whole_inverses(start):
    """The implicit-function-theorem gradients of the cost and of every constraint row against
    central differences of two converged inverses per variable (p_(2,1), p_(3,2) and T)."""
    _, grid, theta, ev = start
    for i, h in ((2, 1e-4), (5, 1e-4), (6, 1e-3)):
        e = np.zeros(theta.size)
        e[i] = h
        plus = EvaluateExactMove(ROBOT, PROBLEM, theta + e, grid, ev.z, gradients=False)
        minus = EvaluateExactMove(ROBOT, PROBLEM, theta - e, grid, ev.z, gradients=False)
        fd = (plus.cost - minus.cost) / (2 * h)
        assert ev.cost_gradient[i] == pytest.approx(fd, rel=1e-4, abs=1e-6)
        jfd = (plus.constraints - minus.constraints) / (2 * h)
        scale = np.abs(jfd).max()
        assert np.abs(ev.constraint_jacobian[:, i] - jfd).max() < 1e-3 * scale


def test_a_move_without_inverse_is_stepped_back(start):
    """No inverse at a point (the sinusoid at 9 s): the evaluator does not raise; it answers
    with the first-order model of the nearest converged evaluation and the margin rows violated."""
    from drake_stableinv.planning.exact import _FAILED, _Evaluator

    _, grid, theta, ev = start
    bad = theta.copy()
    bad[-1] = 9.0
    with pytest.raises(StableInversionError):
        EvaluateExactMove(ROBOT, PROBLEM, bad, grid, ev.z, gradients=False)
    evaluator = _Evaluator(ROBOT, PROBLEM, grid, ev, margin=0.1, fraction=1.0)
    J, grad, g, jac, ok = evaluator.At(bad)
    assert not ok and evaluator.failed == 1
    assert J == pytest.approx(ev.cost + ev.cost_gradient @ (bad - theta))
    assert np.all(g[ev.num_bounded:] == _FAILED)
    np.testing.assert_array_equal(grad, ev.cost_gradient)
    # and a good point answers with its own evaluation
    J2, _, g2, _, ok2 = evaluator.At(theta)
    assert ok2 and J2 == pytest.approx(ev.cost, rel=1e-9)


def test_bad_arguments_are_rejected(start):
    from drake_stableinv.planning.exact import PlanExactTrajectory

    _, grid, theta, ev = start
    with pytest.raises(ValueError, match="z_guess"):
        EvaluateExactMove(ROBOT, PROBLEM, theta, grid, ev.z[:, :-1])
    with pytest.raises(ValueError, match="margin"):
        PlanExactTrajectory(ROBOT, PROBLEM, margin=1.5)
    with pytest.raises(ValueError, match="duration_bounds"):
        PlanExactTrajectory(ROBOT, PROBLEM, duration_bounds=(10.0, 5.0))


def test_planning_model_option_is_checked():
    from drake_stableinv.chapters import ch7

    assert ch7.Options().planning_model == "exact"  # issue 18: the default once it works
    with pytest.raises(ValueError, match="planning model"):
        ch7.Run(ch7.Options(planning_model="thesis"))


def test_cli_rejects_an_unknown_planning_model(capsys):
    from drake_stableinv.cli import main

    rc = main(["run", "space-robot", "--planning-model", "nonlinear", "--plan-only"])
    err = capsys.readouterr().err
    assert rc == 2 and "--planning-model" in err and "invalid choice" in err
    assert len(err.strip().splitlines()) == 1


def _solver(name):
    from drake_stableinv.planning import SolverAvailable

    if not SolverAvailable(name):
        pytest.skip(f"{name} not available")


@pytest.fixture(scope="module")
def exact_plans():
    from drake_stableinv.planning.exact import PlanExactTrajectory

    _solver("snopt")
    _solver("ipopt")
    return {s: PlanExactTrajectory(ROBOT, PROBLEM, solver=s) for s in ("snopt", "ipopt")}


@pytest.mark.slow
def test_exact_plan_is_feasible_on_the_engine_inverse_and_solvers_agree(exact_plans):
    """SNOPT's optimum satisfies every row; IPOPT reaches the same J within 1e-3; the engine's
    own inverse of the planned move (warm from the planning's start) satisfies (7.33)-(7.34)."""
    from drake_stableinv.chapters._ch7_exact import SampledConstraintCheck
    from drake_stableinv.chapters.ch7 import INVERSE_OPTIONS, NonlinearInverse

    sn, ip = exact_plans["snopt"], exact_plans["ipopt"]
    assert sn.success, sn.solution_status
    assert abs(sn.cost - ip.cost) < 1e-3
    ev = sn.evaluation
    assert ev.max_abs_u.max() <= 5.0 and ev.max_abs_q.max() <= 0.125
    assert ev.decoupling_min_ratio >= 0.1 - 1e-6
    # the optimum is better than the feasible start and shorter than the sinusoid's 20 s
    assert sn.cost < sn.initial.cost and sn.tf_minus_t0 < 20.0
    opts = dict(INVERSE_OPTIONS)
    opts.pop("continuation")
    res = NonlinearInverse(ROBOT, sn.reference, initial_guess=sn.start_inverse, **opts)
    assert SampledConstraintCheck(PROBLEM, res)["satisfied"]


@pytest.mark.slow
@pytest.mark.solver
def test_full_run_on_the_exact_model(tmp_path):
    """``--planning-model exact``: the planned move satisfies (7.33)-(7.34) on the engine's
    inverse, the Table 7.1 analog has the four moves (the linear model's and the thesis's have no
    inverse at their durations), and the free-floating plant tracks the move within 1 mm with
    conserved momentum and the spacecraft on its planned path."""
    _solver("snopt")
    import json

    from drake_stableinv.cli import main

    out = tmp_path / "exact.json"
    rc = main(["run", "space-robot", "--planning-model", "exact", "--json", str(out), "--quiet"])
    assert rc == 0
    report = json.loads(out.read_text())
    pl = report["planning"]
    assert pl["model"] == "exact" and pl["success"] is True
    assert pl["linear_plan"]["tf_minus_t0"] == pytest.approx(9.934, abs=1e-3)
    assert pl["decoupling_min_ratio"] >= pl["decoupling_margin"] - 1e-6
    rows = {r["move"]: r for r in pl["table_7_1_analog"]}
    assert rows["exact-model optimum"]["feasible_on_exact_model"] is True
    for name in ("linear-model plan", "thesis p* (7.64)", "sinusoid (7.70)"):
        assert rows[name]["has_inverse"] is False and rows[name]["feasible_on_exact_model"] is False
    assert rows["exact-model optimum"]["cost"] == pytest.approx(pl["cost"], rel=1e-2)
    inv = report["inverse"]
    assert inv["move"] == "the planned move"
    assert inv["planning_constraints"]["satisfied"], inv["planning_constraints"]
    ver = inv["verification"]
    assert max(ver["reduced_model_residual"], ver["full_plant_residual"]) < 1e-9
    tr = report["tracking"]
    assert max(tr["max_error"]) < 1e-3
    assert tr["momentum_drift"] < 1e-6
    assert max(tr["spacecraft_max_deviation"]) < 1e-3
