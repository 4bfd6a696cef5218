"""Smoke test of ``benchmarks/bench_discrete.py`` (issue 19) at its tiny size: both inverses run on
the same samples, ours is exact at the samples, the report has its keys.  Timings are not
checked."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _Bench():
    spec = importlib.util.spec_from_file_location("bench_discrete",
                                                  ROOT / "benchmarks" / "bench_discrete.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tiny_benchmark_runs_both_inverses(tmp_path, monkeypatch, capsys):
    bench = _Bench()
    out = tmp_path / "bench.json"
    monkeypatch.setattr(sys, "argv", ["bench_discrete.py", "--tiny", "--json", str(out)])
    bench.main()
    data = json.loads(out.read_text())
    assert data["mode"] == "tiny" and len(data["cases"]) == 2
    for case in data["cases"]:
        assert case["N"] >= 500
        assert case["ours_s"] > 0 and case["lifted_s"] > 0
        assert case["ours_max_error"] <= 1e-12  # exact at the samples
        for key in ("lifted_max_error", "lifted_peak_u", "u_difference_to_hold",
                    "lifted_end_deviation"):
            assert np.isfinite(case[key]), key
        assert case["ours_peak_u"] < 2.0  # bounded, at rest after the move
    assert set(data["scaling_exponent"]) == {"ours", "lifted"}
    assert "lifted/ours" in capsys.readouterr().out
