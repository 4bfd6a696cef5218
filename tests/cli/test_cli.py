"""``drake-stableinv run flexible-joint`` (DESIGN.md section 3) and
``diagrams/flexible_joint_tracking.py``: the report's keys and the thesis's numbers, the plumbing
of ``--reference`` / ``--gains`` / ``--start-time`` / ``--set``, and one-line errors."""

import dataclasses
import importlib.util
import json
import pathlib

import numpy as np
import pytest

from drake_stableinv import cli
from drake_stableinv.chapters import ch5 as fj
from drake_stableinv.chapters._common import ResolveReference
from drake_stableinv.robots.flexible_joint import FlexibleJointParams, ThesisReference

ROOT = pathlib.Path(__file__).resolve().parents[2]
TABLE_5_2 = [(-1.40, 22.76), (-1.41, 22.82), (6.12, 29.84), (-9.91, 27.47)]


@pytest.fixture(scope="module")
def thesis_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli")
    path, png = out / "report.json", out / "fig.png"
    rc = cli.main(["run", "flexible-joint", "--json", str(path), "--plot", str(png), "--quiet"])
    return rc, json.loads(path.read_text()), png


def test_report_has_every_key(thesis_run):
    rc, r, png = thesis_run
    assert rc == 0
    for key in ("robot", "parameters", "reference", "versions", "zero_dynamics_eigenvalues",
                "open_loop_eigenvalues", "closed_loop_eigenvalues", "inverse", "tracking",
                "baseline"):
        assert key in r, key
    assert set(r["inverse"]) >= {"method", "iterations", "window", "u_d_peak", "u_d_l2",
                                 "preactuation_s", "postactuation_s", "runtime_s"}
    assert set(r["tracking"]) >= {"start_time", "max_error", "runtime_s"}
    assert set(r["baseline"]) >= {"name", "max_error"}
    assert set(r["versions"]) == {"package", "drake", "python"}
    assert r["robot"] == "flexible-joint"
    assert r["parameters"] == dataclasses.asdict(FlexibleJointParams())
    assert r["reference"] == {"profile": "thesis", "t0": 1.0, "tf": 2.0, "y0": [0.0],
                              "yf": [2.0]}
    assert r["gains"]["a_p"] == 30300.0 and r["gains"]["a_d"] == 1616.0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_numbers(thesis_run):
    _, r, _ = thesis_run
    zd = sorted((round(re, 2), round(im, 2)) for re, im in r["zero_dynamics_eigenvalues"] if im > 0)
    assert zd == sorted(TABLE_5_2)
    assert r["relative_degree"] == [2]
    assert len(r["open_loop_eigenvalues"]) == 10
    assert min(abs(complex(*v)) for v in r["open_loop_eigenvalues"]) < 1e-9  # free rotation
    cl = np.array(r["closed_loop_eigenvalues"])
    assert cl.shape == (10, 2) and np.all(cl[:, 0] < 0)
    inv, trk, base = r["inverse"], r["tracking"], r["baseline"]
    assert inv["requested_method"] == "auto"
    assert trk["start_time"] == 0.5 and trk["end_time"] == 3.0
    assert inv["window"][0] < 1.0 - inv["preactuation_s"][0]
    assert inv["window"][1] > 2.0 + inv["postactuation_s"][0]
    # every method is always available: auto takes the Appendix-A sweep (a MechanicalModel)
    assert inv["method"] == "sweep"
    assert abs(inv["u_d_peak"][0] - 7.440) < 5e-4  # thesis / DESIGN.md Sec. 4
    assert abs(inv["u_d_l2"] - 5.002) < 5e-4
    assert abs(inv["preactuation_s"][0] - 0.713) < 5e-4
    assert abs(inv["postactuation_s"][0] - 0.435) < 5e-4
    assert abs(trk["max_error"][0] - 1.805e-3) < 0.05 * 1.805e-3
    assert trk["max_error_from_desired_state"][0] < 1e-6
    # the inverse checked itself between its samples (inversion.verification)
    assert 0 < inv["error_estimate"] < 1e3 * 1e-8
    assert "linearization" in base["name"] and "reduced" in base["name"]
    assert 2e-3 < base["max_error"][0] < 5e-3
    assert np.all(np.array(base["closed_loop_eigenvalues"])[:, 0] < 0)
    c = r["causal_inverse"]
    assert c["diverged_at"] < 2.1 and c["max_abs_u"] > 100 * inv["u_d_peak"][0]


def test_options_reach_the_experiment(monkeypatch, tmp_path):
    seen = {}

    def fake_run(options, progress):
        seen["options"] = options
        return "experiment"

    monkeypatch.setattr(fj, "Run", fake_run)
    monkeypatch.setattr(fj, "Report", lambda exp: {"robot": "flexible-joint", "exp": exp})
    path = tmp_path / "r.json"
    rc = cli.main([
        "run", "flexible-joint", "--quiet", "--json", str(path),
        "--set", "k2=3000", "--set", "b3=0.05",
        "--reference", '{"profile": "quintic", "tf": 2.5, "yf": [1.0]}',
        "--gains", '{"a_p": 20000, "a_d": 1200}',
        "--start-time", "0.25",
    ])
    assert rc == 0
    options = seen["options"]
    assert isinstance(options, fj.Options)
    assert options.params == dataclasses.replace(FlexibleJointParams(), k2=3000.0, b3=0.05)
    assert options.reference == {"profile": "quintic", "tf": 2.5, "yf": [1.0]}
    assert options.gains == fj.FlexibleJointGains(a_p=20000.0, a_d=1200.0)
    assert options.start_time == 0.25 and options.method == "auto"
    report = json.loads(path.read_text())
    assert report["exp"] == "experiment" and "versions" in report
    # the --reference object becomes the move and the report's spec (missing keys: (5.34))
    ref, spec = ResolveReference(options.reference, ThesisReference())
    assert type(ref).__name__ == "Quintic"
    assert (ref.t0, ref.tf, list(ref.y0), list(ref.yf)) == (1.0, 2.5, [0.0], [1.0])
    assert spec == {"profile": "quintic", "t0": 1.0, "tf": 2.5, "y0": [0.0], "yf": [1.0]}


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--set", "k9=1"], "valid names: M m r0 I_l I_r I_p k1 k2 k3 b1 b2 b3 b4"),
        (["--set", "I_p=-1"], "I_p must be > 0"),
        (["--reference", '{"profile": "thesis", '], "--reference: not a JSON object"),
        (["--reference", '{"profile": "sine"}'], "unknown reference profile 'sine'"),
        (["--reference", '{"t1": 3}'], "unknown reference keys ['t1']"),
        (["--gains", "[1, 2]"], "--gains: expected a JSON object"),
        (["--gains", '{"kp": 1}'], "valid keys: ['a_p', 'a_d', 'io_poles']"),
        (["--gains", '{"a_p": "x"}'], "gain a_p must be a number"),
        (["--gains", '{"io_poles": [1, 2, 3]}'], "three finite negative"),
        (["--gains", '{"a_p": -30300}'], "is not stable"),
        (["--start-time", "3.5"], "(--start-time) must be finite and before the end"),
    ],
)
def test_errors_are_one_line(capsys, argv, needle):
    rc = cli.main(["run", "flexible-joint", "--quiet", *argv])
    err = capsys.readouterr().err
    assert rc != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("drake-stableinv: error:") and needle in lines[0]


def test_diagram_script(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location(
        "flexible_joint_tracking", ROOT / "diagrams" / "flexible_joint_tracking.py"
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    path, png = tmp_path / "numbers.json", tmp_path / "fig.png"
    assert script.main(["--accuracy", "1e-5", "--json", str(path), "--plot", str(png)]) == 0
    r = json.loads(path.read_text())
    assert r["method"] == "sweep"
    assert abs(r["u_d_peak"][0] - 7.440) < 5e-4  # DESIGN.md section 4
    assert abs(r["max_error"][0] - 1.805e-3) < 0.05 * 1.805e-3
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "max |y - y_d|" in capsys.readouterr().out


def test_flexible_joint_time_step_reaches_the_inverse(monkeypatch, capsys):
    """``--time-step`` (the step the memory and accuracy messages advise) reaches the inverse: a
    coarse uniform step is refused by the a-posteriori check in one line, before any simulation."""
    from drake_stableinv.chapters import ch5

    seen = []
    monkeypatch.setattr(ch5, "Run", lambda options, progress: seen.append(options) or "exp")
    monkeypatch.setattr(ch5, "Report", lambda exp: {"robot": "flexible-joint"})
    assert cli.main(["run", "flexible-joint", "--quiet", "--time-step", "0.002"]) == 0
    assert seen[-1].time_step == 0.002
    assert cli.main(["run", "flexible-joint", "--quiet"]) == 0
    assert seen[-1].time_step is None
    monkeypatch.undo()
    capsys.readouterr()
    assert cli.main(["run", "flexible-joint", "--quiet", "--time-step", "0.05"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not accurate" in err[0] and "time_step" in err[0], err


def test_space_robot_flags_reach_the_options(monkeypatch):
    from drake_stableinv.chapters import ch7

    seen = []
    monkeypatch.setattr(ch7, "Run", lambda options, progress: seen.append(options) or "exp")
    monkeypatch.setattr(ch7, "Report", lambda exp: {"robot": "space-robot"})
    assert cli.main(["run", "space-robot", "--quiet", "--solver", "ipopt", "--terms", "4",
                     "--plan-only", "--gains", '{"Kp": 20}']) == 0
    options = seen[-1]
    assert (options.solver, options.terms, options.plan_only) == ("ipopt", 4, True)
    assert options.gains == ch7.SpaceRobotGains(Kp=20)
    assert cli.main(["run", "space-robot", "--quiet"]) == 0
    assert (seen[-1].solver, seen[-1].terms, seen[-1].plan_only) == ("snopt", 3, False)
