"""``benchmarks/bench_mesh_loop.py`` (issue 17): the mesh loop of the base commit, patched in,
gives the answer of this checkout bit for bit on a small system, its clocks split the solve from
the Newton iterations, and every patched binding is restored afterwards.  Skipped where git or the
base commit is not available (a shallow clone).
"""

import subprocess
import sys

import numpy as np
import pytest

import drake_stableinv as dsi
from benchmarks import bench_mesh_loop as bench
from drake_stableinv.inversion import adaptive, assembly, continuation, mesh, newton
from tests.inversion.nonlinear_systems import MASS_REF
from tests.systems import TwoMassParams, TwoMassPlant


@pytest.fixture(scope="module")
def patch():
    try:
        return bench.OldMeshLoop(bench.BASE)
    except (subprocess.CalledProcessError, FileNotFoundError) as err:
        pytest.skip(f"the base commit {bench.BASE} is not available: {err}")


def test_old_mesh_loop_gives_the_same_answer_and_is_restored(patch, monkeypatch):
    monkeypatch.setattr(bench, "_Call", _Call)  # the two-mass plant has no port named y
    names = {name for _, name in patch}
    assert {"_Errors", "_Truncation", "_PriorDensity", "_InitialTimes", "_Refine"} <= names
    assert not names & bench._NOT_MESH_LOOP  # the closed-form tails are never replaced
    before = {(m, a): getattr(m, a) for m in (adaptive, mesh, continuation, assembly)
              for a in dir(m) if callable(getattr(m, a))}
    plant = TwoMassPlant(TwoMassParams(), True)
    variants = {"before": patch, "after": {}}
    cont_mods = (continuation, sys.modules["drake_stableinv.inversion._bench_old_continuation"])
    best, res = bench._Measure(_Robot(plant), "1e-6", None, variants, 1, cont_mods)
    answer = bench._Compare(res["before"], res["after"])
    assert answer["same_times"] and answer["times_max_diff"] == 0.0
    assert answer["u_d_rel_diff"] == 0.0 and answer["x_d_rel_diff"] == 0.0
    assert answer["mesh_equal"] and answer["mesh_float_rel_diff"] == 0.0
    for name in variants:
        b = best[name]
        assert 0.0 < b["newton_s"] < b["solve_on_s"] < b["call_s"]
        assert b["overhead_s"] == pytest.approx(b["solve_on_s"] - b["newton_s"], abs=1e-3)
    after = {(m, a): getattr(m, a) for m in (adaptive, mesh, continuation, assembly)
             for a in dir(m) if callable(getattr(m, a))}
    assert after == before  # every binding restored
    assert continuation._Newton is newton._Newton
    # a plain call after the patching: this checkout's answer again
    again = dsi.ComputeStableInverse(plant, MASS_REF, tolerance=1e-6)
    assert np.array_equal(again.times, res["after"].times)


class _Robot:
    """The fields of ``benchmarks.run.Robot`` that ``_Call`` uses."""

    def __init__(self, plant):
        self.plant, self.reference, self.context = plant, MASS_REF, None


def _Call(robot, tol, window):
    return dsi.ComputeStableInverse(robot.plant, robot.reference, tolerance=float(tol))
