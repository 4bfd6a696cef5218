"""Smoke test of ``benchmarks/run.py`` (issue 9): the whole pipeline at its tiny size.

Runs ``python benchmarks/run.py --tiny --json PATH --markdown PATH`` as a user would (a fresh
process: the three robots (the flexible joint, the two-link arm, Drake's MultibodyPlant
cart-pole), our four methods, DirectCollocation with SNOPT and IPOPT (not on the cart-pole), the
CasADi peer (flexible joint, cart-pole), the closed-loop simulation, the Ch. 7 planning solvers;
40-60 s on 2 loaded cores) and checks the report's
schema, that every accuracy is finite, and that the collocation baseline really solves the
tracking problem (its replayed output follows ``y_d``, its input energy matches the stable
inverse's).  The timings themselves are not checked (the tiny sizes measure overheads).
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from pydrake.solvers import IpoptSolver, SnoptSolver

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ("flexible-joint", "two-link", "cart-pole")
#: The robots with Drake's trajectory optimization in the run (not the cart-pole).
COLLOCATION_ROBOTS = ("flexible-joint", "two-link")
#: The robots of the tiny CasADi race.
CASADI_ROBOTS = ("flexible-joint", "cart-pole")
OURS = ("auto", "sweep", "min_energy", "linear")
NONLINEAR = ("auto", "sweep", "min_energy")

#: Max replayed output error [rad] of the tiny collocations (100 knots on the 17 s window of the
#: flexible joint's 2 rad move, 120 on the 13 s window of the arm's 0.5 rad moves): 1 % of the
#: flexible joint's move.  A collocation that does not track (e.g. 30 knots: 0.33 rad) fails it.
COLLOCATION_TRACKING_BOUND = 2e-2
#: Max replayed output error [rad] of our nonlinear inverses at 1/4 of the default samples.
INVERSE_TRACKING_BOUND = 1e-4
#: Max replayed cart position error [m] of the cart-pole's CasADi solve at 100 knots on its
#: 10.3 s window: 0.1 % of the 0.5 m move.
CART_POLE_CASADI_BOUND = 5e-4

pytestmark = [
    pytest.mark.solver,  # in the default run (not deselected), skipped without the solvers
    pytest.mark.skipif(
        not all(s.available() and s.enabled() for s in (SnoptSolver(), IpoptSolver())),
        reason="the benchmark's baseline needs SNOPT and IPOPT"),
]


def _Finite(x):
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _Positive(x):
    return _Finite(x) and x > 0


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    json_path, md_path = out / "report.json", out / "report.md"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--tiny", "--json", str(json_path),
         "--markdown", str(md_path)],
        cwd=out, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads(json_path.read_text())
    data["_markdown"] = md_path.read_text()
    data["_stdout"] = proc.stdout
    return data


def _Rows(report, robot, method=None, kind=None, mesh="uniform"):
    """The cases of ``robot``; ours on the uniform grids unless ``mesh`` is "adaptive" (the default
    call's series) or None (both)."""
    return [c for c in report["cases"] if c["robot"] == robot
            and (method is None or c["method"] == method) and (kind is None or c["kind"] == kind)
            and (mesh is None or c["kind"] != "inverse" or c.get("mesh", "uniform") == mesh)]


def test_report_schema(report):
    for key in ("cases", "ratios", "scaling_exponent", "scaling_exponent_per_robot", "planning",
                "goals", "versions", "command", "collocation_skipped"):
        assert key in report
    assert report["command"] == "python benchmarks/run.py --tiny"
    assert set(report["ratios"]) == set(ROBOTS)
    assert set(report["goals"]["collocation_10x"]["values"]) == set(COLLOCATION_ROBOTS)
    assert report["replay"]["cart-pole"].startswith("closed loop: LQR")
    assert all(report["replay"][r] == "open loop" for r in COLLOCATION_ROBOTS)
    for robot, r in report["ratios"].items():
        assert {"inverse_over_simulation", "collocation_over_inverse"} <= set(r), robot
    for method in OURS:
        assert method in report["scaling_exponent"]
    assert set(report["goals"]) == {"collocation_10x", "no_slower_than_one_simulation",
                                    "scaling_exponent_at_most_1_2", "casadi_5x"}
    for c in report["cases"]:
        for key in ("robot", "method", "N", "time_s", "replay_max_error", "u_l2"):
            assert key in c, (key, c)
        assert c["robot"] in ROBOTS
        assert isinstance(c["N"], int) and c["N"] > 0, c
        assert _Positive(c["time_s"]), c
        assert isinstance(c["success"], bool) and c["status"], c
        if c["success"]:
            assert _Positive(c["u_l2"]), c
        assert c["replay_max_error"] is None or _Positive(c["replay_max_error"]), c


def test_every_method_runs_at_two_sizes_and_the_finer_one_is_replayed(report):
    for robot in ROBOTS:
        for method in OURS:
            rows = sorted(_Rows(report, robot, method), key=lambda c: c["N"])
            assert len(rows) == 2 and rows[1]["N"] > rows[0]["N"], (robot, method)
            assert all(c["success"] for c in rows), rows
            assert _Positive(rows[1]["replay_max_error"]), (robot, method)
    for robot in COLLOCATION_ROBOTS:
        assert _Rows(report, robot, kind="collocation"), robot
    assert not _Rows(report, "cart-pole", kind="collocation")
    methods = {c["method"] for c in report["cases"]}
    assert {"dircol+snopt", "dircol+ipopt"} <= methods


def test_the_default_call_is_in_the_race_and_tracks_to_its_tolerance(report):
    for robot in ROBOTS:
        rows = _Rows(report, robot, "auto", mesh="adaptive")
        assert [c["tolerance"] for c in rows] == [1e-2], rows
        for c in rows:
            assert c["success"] and c["factor"] is None, c
            assert 0 < c["collocated_nodes"] <= c["N"], c
            # the replay of the default call at 1e-2 on the common window: the estimate's bound
            # (1000 x the tolerance) is far looser than what it reaches
            assert _Positive(c["replay_max_error"]) and c["replay_max_error"] < 1e-2, c


def test_collocation_tracks_and_solves_the_same_problem(report):
    for robot in COLLOCATION_ROBOTS:
        ours = [c for c in _Rows(report, robot, "auto") if c["replay_max_error"] is not None]
        assert ours
        for c in _Rows(report, robot, kind="collocation"):
            assert c["success"], c
            assert c["replay_max_error"] < COLLOCATION_TRACKING_BOUND, c
            assert c["output_residual"] < 1e-6, c  # the tracking constraints hold at the knots
            assert _Positive(c["evaluations"]), c
            # minimum input energy: within 10 % of the stable inverse's (the same optimum,
            # discretized coarsely)
            assert abs(c["u_l2"] / ours[-1]["u_l2"] - 1.0) < 0.1, (c, ours[-1])


def test_inverse_accuracy_is_measured_the_same_way(report):
    for robot in ROBOTS:
        worst = 0.0
        for method in NONLINEAR:
            err = [c["replay_max_error"] for c in _Rows(report, robot, method)
                   if c["replay_max_error"] is not None]
            assert err and max(err) < INVERSE_TRACKING_BOUND, (robot, method, err)
            worst = max(worst, *err)
        # the same replay separates the exact inverse of the linearization (not of the plant)
        lin = [c["replay_max_error"] for c in _Rows(report, robot, "linear")
               if c["replay_max_error"] is not None]
        assert min(lin) > 10 * worst, (robot, lin, worst)
        if robot in COLLOCATION_ROBOTS:  # the thesis robots' larger nonlinearity
            assert min(lin) > 10 * INVERSE_TRACKING_BOUND, (robot, lin)


def test_ratios_and_exponents_are_finite(report):
    for robot, r in report["ratios"].items():
        for key in ("inverse_s", "simulation_s", "inverse_over_simulation"):
            assert _Positive(r[key]), (robot, key, r)
        if robot not in COLLOCATION_ROBOTS:
            assert r["collocation_over_inverse"] is None, (robot, r)
            continue
        assert _Positive(r["collocation_over_inverse"]), (robot, r)
        ref = r["collocation_reference"]
        assert ref["inverse"]["replay_max_error"] <= ref["collocation"]["replay_max_error"]
    for robot, ex in report["scaling_exponent_per_robot"].items():
        for method in OURS:
            assert _Finite(ex[method]), (robot, method)


def test_planning_reaches_the_same_optimum_and_markdown(report):
    pl = report["planning"]
    if "skipped" in pl:
        pytest.skip(pl["skipped"])
    for solver in ("snopt", "ipopt"):
        assert pl[solver]["success"], pl[solver]
        assert _Positive(pl[solver]["time_s"]) and _Positive(pl[solver]["evaluations"])
    assert pl["cost_difference"] < 1e-6
    assert pl["p_difference"] < 1e-4
    md = report["_markdown"]
    assert md == report["_stdout"]
    assert "| robot | method | N | time [s]" in md and "scaling exponent" in md


@pytest.mark.parametrize("robot", CASADI_ROBOTS)
def test_casadi_peer_tracks_and_is_paired_at_equal_or_better_accuracy(report, robot):
    """The CasADi + IPOPT peer (issue 17) on the flexible joint and on the MultibodyPlant
    cart-pole (its closed-form dynamics, :mod:`benchmarks.cart_pole`): it solves the same problem
    (its replay tracks, its energy is the inverse's within 10 %), and its ratio pairs it with a
    run of ours at least as accurate; without casadi the sizes are listed as skipped with the
    reason."""
    rows = _Rows(report, robot, kind="casadi")
    if not rows:
        reasons = [s["reason"] for s in report["collocation_skipped"]
                   if s["method"] == "casadi+ipopt" and s["robot"] == robot]
        assert reasons and "casadi is not installed" in reasons[0], report["collocation_skipped"]
        pytest.skip(reasons[0])
    bound = CART_POLE_CASADI_BOUND if robot == "cart-pole" else COLLOCATION_TRACKING_BOUND
    ours = [c for c in _Rows(report, robot, "auto") if c["replay_max_error"]]
    for c in rows:
        assert c["success"] and c["output_residual"] < 1e-6, c
        assert c["dynamics_check"] < 1e-12, c  # CasADi's dynamics are the plant's
        assert c["replay_max_error"] < bound, c
        assert abs(c["u_l2"] / ours[-1]["u_l2"] - 1.0) < 0.1, (c, ours[-1])
    r = report["ratios"][robot]
    for which in ("coarsest", "finest"):
        ref = r[f"casadi_reference_{which}"]
        assert ref["inverse"]["replay_max_error"] <= ref["casadi"]["replay_max_error"], ref
        assert r[f"casadi_over_inverse_{which}"] == pytest.approx(
            ref["casadi"]["time_s"] / ref["inverse"]["time_s"])
        # timed again in turns: the same CasADi solve against a run of ours as accurate
        paired = ref["paired"]
        assert paired["casadi"]["N"] == ref["casadi"]["N"] and paired["rounds"] >= 5, paired
        assert paired["inverse"]["replay_max_error"] <= ref["casadi"]["replay_max_error"], paired
        assert _Positive(paired["casadi"]["time_s"]) and _Positive(paired["inverse"]["time_s"])
        for side in ("casadi", "inverse"):
            assert paired[side]["with_trajectories_s"] >= paired[side]["time_s"], paired
        assert r[f"casadi_over_inverse_paired_with_trajectories_{which}"] == pytest.approx(
            paired["casadi"]["with_trajectories_s"] / paired["inverse"]["with_trajectories_s"])
        assert r[f"casadi_over_inverse_paired_{which}"] == pytest.approx(
            paired["casadi"]["time_s"] / paired["inverse"]["time_s"])
        assert report["goals"]["casadi_5x"]["values"][robot][("coarsest", "finest").index(
            which)] == r[f"casadi_over_inverse_paired_{which}"]
        # the fifth of CasADi's solve against what that call of ours cannot do without
        b = paired["budget"]
        assert b["target_cpu_s"] == pytest.approx(paired["casadi"]["cpu_s"] / 5.0), b
        assert 0 < b["checks_cpu_s"] < b["call_cpu_s"], b
        assert b["iterations"] >= 1, b
        assert b["newton_floor_cpu_s"] == pytest.approx(
            b["iterations"] * (b["evaluation_cpu_s"] + b["factorization_cpu_s"])), b
        assert b["checks_cpu_s"] + b["newton_floor_cpu_s"] < 2.0 * b["call_cpu_s"], b
        assert b["floor_over_target"] == pytest.approx(
            (b["checks_cpu_s"] + b["newton_floor_cpu_s"]) / b["target_cpu_s"]), b
        assert report["goals"]["casadi_5x"]["floor_over_target"][robot][(
            "coarsest", "finest").index(which)] == b["floor_over_target"]
    assert f"| {robot} | coarsest |" in report["_markdown"]
    assert "| robot | CasADi accuracy |" in report["_markdown"]
