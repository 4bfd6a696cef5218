"""The robustness study (drake_stableinv.studies.robustness): seeded sampling of parameter uncertainty, the
batch runner on the serial, process-pool and Dask backends (identical rows for the same seed),
the tidy table, the summary, the progress callback, the ``study`` command (RunStudyCommand) and
its command line.

The closed loops are the run report's (two-link arm: stable inversion + joint PD (6.69) against
computed torque (6.71) designed on the nominal rigid model), shortened for the tests: from rest
at 0.5 s to 3 s at integrator accuracy 1e-3 (the identity of the backends does not depend on
the accuracy; the errors here are 1e-3..1e-1 rad)."""

import dataclasses
import io
import json

import numpy as np
import pytest

from drake_stableinv import cli
from drake_stableinv.robots.flexible_arm import TwoLinkParams
from drake_stableinv.robots.flexible_joint import FlexibleJointParams
from drake_stableinv.studies import (
    STUDY_ROBOTS,
    FlexibleJointStudy,
    MakeStudyCase,
    ProgressPrinter,
    RunStudy,
    RunStudyCommand,
    SampleParameters,
    Summarize,
    TwoLinkStudy,
)

SHORT = {"start_time": 0.5, "end_time": 3.0, "accuracy": 1e-3, "log_period": 0.01}


@pytest.fixture(scope="module")
def case():
    return TwoLinkStudy(**SHORT)


@pytest.fixture(scope="module")
def prepared(case):
    return case.Prepare()


@pytest.fixture(scope="module")
def serial(case, prepared):
    calls = []
    result = RunStudy(case, samples=20, spread=0.1, seed=7, prepared=prepared,
                      progress=lambda done, total: calls.append((done, total)))
    return result, calls


def test_sampling_is_seeded_bounded_and_prefix_stable():
    nominal = TwoLinkParams()
    names = ("rho1", "EI2", "alpha_d")
    a = SampleParameters(nominal, names, 50, 0.1, seed=3)
    b = SampleParameters(nominal, names, 10, 0.1, seed=3)
    assert a[:10] == b  # sample i does not depend on N
    assert SampleParameters(nominal, names, 10, 0.1, seed=4) != b
    for p in a:
        for f in dataclasses.fields(nominal):
            ratio = getattr(p, f.name) / getattr(nominal, f.name)
            if f.name in names:
                assert 0.9 <= ratio <= 1.1
            else:
                assert ratio == 1.0
    ratios = np.array([[getattr(p, n) / getattr(nominal, n) for n in names] for p in a])
    assert ratios.min() < 0.92 and ratios.max() > 1.08  # the whole +-10 % range is used
    assert SampleParameters(nominal, names, 3, 0.0, seed=1) == [nominal] * 3
    for bad in ({"samples": 0}, {"spread": 1.5}, {"seed": -1}):
        kw = {"samples": 2, "spread": 0.1, "seed": 0, **bad}
        with pytest.raises(ValueError):
            SampleParameters(nominal, names, kw["samples"], kw["spread"], kw["seed"])
    with pytest.raises(ValueError, match="valid names"):
        SampleParameters(nominal, ("rho9",), 2, 0.1, 0)


def test_cases_and_their_errors():
    assert set(STUDY_ROBOTS) == {"two-link", "flexible-joint"}
    c = MakeStudyCase("flexible-joint", start_time=None, accuracy=1e-5)
    assert isinstance(c, FlexibleJointStudy) and c.accuracy == 1e-5
    assert c.nominal == FlexibleJointParams() and "r0" not in c.parameters
    assert "l1" not in TwoLinkStudy().parameters
    with pytest.raises(ValueError, match="supports the robots"):
        MakeStudyCase("space-robot")
    with pytest.raises(ValueError, match="unknown study settings"):
        MakeStudyCase("two-link", gains=1)
    with pytest.raises(ValueError, match="valid names"):
        TwoLinkStudy(parameters=("mass",))
    with pytest.raises(ValueError, match="backend"):
        RunStudy(TwoLinkStudy(), samples=1, backend="gpu")
    with pytest.raises(ValueError, match="Client"):
        RunStudy(TwoLinkStudy(), samples=1, backend="dask")


def test_summary_of_rows():
    rows = [{"sample": i, "max_error": [0.1 * (i + 1), 1.0], "baseline_max_error": [1.0, 2.0],
             "error": None} for i in range(4)]
    rows.append({"sample": 4, "max_error": None, "baseline_max_error": None, "error": "x"})
    s = Summarize(rows)
    assert s["num_ok"] == 4 and s["num_failed"] == 1
    np.testing.assert_allclose(s["max_error"]["mean"], [0.25, 1.0])
    np.testing.assert_allclose(s["max_error"]["max"], [0.4, 1.0])
    np.testing.assert_allclose(s["baseline_over_stable_inversion"]["median"],
                               [np.median([10.0, 5.0, 10.0 / 3.0, 2.5]), 2.0])
    assert s["baseline_over_stable_inversion"]["min"] == pytest.approx([2.5, 2.0])


def test_serial_study_rows_summary_and_progress(serial, case):
    result, calls = serial
    assert result.robot == "two-link" and result.samples == 20 and result.backend == "serial"
    assert [r["sample"] for r in result.rows] == list(range(20))
    assert calls[-1] == (20, 20) and len(calls) == 20
    assert all(r["error"] is None for r in result.rows)
    si = np.array([r["max_error"] for r in result.rows])
    ct = np.array([r["baseline_max_error"] for r in result.rows])
    assert si.shape == ct.shape == (20, 2)
    # stable inversion stays far better than computed torque under +-10 % uncertainty
    assert np.all(ct > si)
    assert np.all(np.median(ct / si, axis=0) > 3.0)
    nominal = result.nominal
    assert nominal["error"] is None
    assert np.all(np.array(nominal["max_error"]) < np.median(si, axis=0))
    s = result.summary
    assert s["num_ok"] == 20
    np.testing.assert_allclose(s["max_error"]["median"], np.median(si, axis=0))
    report = result.ToReport()
    assert {"robot", "samples", "seed", "backend", "rows", "summary"} <= set(report)
    assert set(report["rows"][0]) == {"sample", "parameters", "max_error", "baseline_max_error",
                                      "error"}
    json.dumps(report, allow_nan=False)
    assert report["settings"]["start_time"] == 0.5


def test_tidy_table(serial):
    pytest.importorskip("pandas")
    result, _ = serial
    df = result.ToDataFrame()
    assert len(df) == 20 * 2 * 2
    assert {"sample", "controller", "output", "max_error", "rho1", "alpha_d"} <= set(df.columns)
    assert set(df["controller"]) == {"stable_inversion", "baseline"}
    si = df[(df.controller == "stable_inversion") & (df.output == 1)]["max_error"].to_numpy()
    np.testing.assert_array_equal(si, [r["max_error"][1] for r in result.rows])
    wide = result.ToDataFrame(tidy=False)
    assert len(wide) == 20 and "baseline_max_error_0" in wide.columns


def test_dask_local_cluster_gives_identical_rows(serial, case, prepared):
    distributed = pytest.importorskip("dask.distributed")
    result, _ = serial
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        dask_result = RunStudy(case, samples=20, spread=0.1, seed=7, prepared=prepared,
                               backend="dask", client=client, include_nominal=False)
    assert dask_result.backend == "dask"
    assert dask_result.rows == result.rows  # bit for bit
    assert dask_result.summary["max_error"] == result.summary["max_error"]


def test_process_pool_gives_identical_rows(serial, case, prepared):
    result, _ = serial
    pool = RunStudy(case, samples=2, spread=0.1, seed=7, prepared=prepared, backend="process",
                    workers=1, include_nominal=False)
    assert pool.rows == result.rows[:2]


def test_progress_printer_throttles():
    stream = io.StringIO()
    p = ProgressPrinter("demo", interval=0.0, stream=stream)
    for k in range(1, 4):
        p(k, 3)
    lines = stream.getvalue().strip().splitlines()
    assert len(lines) == 3 and lines[-1].startswith("[drake-stableinv] demo: 3/3 samples")
    quiet = io.StringIO()
    q = ProgressPrinter("demo", interval=1e6, stream=quiet)
    q(1, 2)
    q(2, 2)
    assert quiet.getvalue() == ""  # a short run prints nothing


def test_study_command_returns_the_report_the_cli_writes(tmp_path, capsys):
    report = RunStudyCommand("two-link", samples=2, spread=0.05, seed=11, start_time=0.5,
                             end_time=2.0, accuracy=1e-3, method="linear",
                             parameters=("rho1", "EI2"), include_nominal=False, quiet=True)
    json.dumps(report, allow_nan=False)
    path = tmp_path / "study.json"
    assert cli.main([
        "study", "two-link", "--samples", "2", "--spread", "0.05", "--seed", "11",
        "--start-time", "0.5", "--end-time", "2.0", "--accuracy", "1e-3", "--method", "linear",
        "--parameters", "rho1,EI2", "--no-nominal", "--json", str(path), "--quiet"]) == 0
    written = json.loads(path.read_text())
    assert written["rows"] == report["rows"] and written["summary"] == report["summary"]
    report = written
    assert report["robot"] == "two-link" and report["samples"] == 2 and report["seed"] == 11
    assert report["backend"] == "serial" and report["sampled_parameters"] == ["rho1", "EI2"]
    assert len(report["rows"]) == 2
    row = report["rows"][1]
    assert row["sample"] == 1 and len(row["max_error"]) == 2 and len(row["baseline_max_error"]) == 2
    assert row["parameters"]["l1"] == 1.0 and row["parameters"]["rho1"] != 0.3
    assert len(report["summary"]["max_error"]["max"]) == 2
    assert report["settings"]["inverse_method"] == "linear" and report["nominal"] is None
    assert "versions" in report
    assert capsys.readouterr().err == ""


def test_study_command_errors_and_cli_errors_are_one_line(capsys):
    for argv, kwargs, match in (
            (["study", "two-link", "--samples", "0"], {"samples": 0}, "--samples"),
            (["study", "two-link", "--samples", "1", "--scheduler", "tcp://x:1"],
             {"samples": 1, "scheduler": "tcp://x:1"}, "--scheduler needs --backend dask"),
            (["study", "two-link", "--samples", "1", "--parameters", "mass"],
             {"samples": 1, "parameters": ("mass",)}, "valid names")):
        with pytest.raises(ValueError, match=match):
            RunStudyCommand("two-link", quiet=True, **kwargs)
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and match in err, err
    assert cli.main(["study", "space-robot", "--samples", "1"]) == 2  # argparse: one line
    assert "invalid choice: 'space-robot'" in capsys.readouterr().err


def test_flexible_joint_case():
    """The Ch. 5 case: the nominal run reproduces the run report (DESIGN.md: 1.805e-3 rad), and
    the design is sensitive to the link spring k3 (the link is not in the PD loop)."""
    case = FlexibleJointStudy(end_time=2.2, accuracy=1e-5, parameters=("k3",))
    result = RunStudy(case, samples=1, spread=0.05, seed=0)
    assert result.nominal["max_error"][0] == pytest.approx(1.805e-3, rel=0.01)
    row = result.rows[0]
    assert row["error"] is None and row["parameters"]["k3"] != 8.0
    assert row["max_error"][0] > 5.0 * result.nominal["max_error"][0]
    assert len(row["baseline_max_error"]) == 1


def test_console_script_dispatches_study(tmp_path):
    """``drake-stableinv study`` goes through the package's entry point, not just the sub-parser."""
    path = tmp_path / "study.json"
    status = cli.main(["study", "two-link", "--samples", "1", "--spread", "0.05", "--seed", "3",
                       "--start-time", "0.5", "--end-time", "1.5", "--accuracy", "1e-3",
                       "--method", "linear", "--parameters", "EI2", "--no-nominal",
                       "--json", str(path), "--quiet"])
    assert status == 0
    report = json.loads(path.read_text())
    assert report["robot"] == "two-link" and len(report["rows"]) == 1
    assert cli.main(["study", "two-link", "--samples", "0", "--quiet"]) == 2
