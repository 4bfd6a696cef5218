"""Preview windows and the accuracy trade-off (drake_stableinv.inversion.windows, tradeoff):
which zeros set the pre- and post-actuation times, the windows and samples for 1e-3 .. 1e-8 from
AnalyzeZeroDynamics and from a result's Metrics(), and the report key."""

import math

import numpy as np
import pytest
from pydrake.systems.primitives import LinearSystem

import drake_stableinv as dsi
from drake_stableinv.inversion.windows import TOLERANCES
from tests.systems import LIGHTLY_DAMPED_REF, LightlyDampedZerosPlant


def test_preview_table_of_the_zero_dynamics():
    A = np.array([[0, 1, 0], [0, 0, 1], [-6, -11, -6]])
    B = np.array([[0], [0], [1]])
    C = np.array([[1, -1, 0]])  # a zero at +1 only
    plant = LinearSystem(A, B, C, np.zeros((1, 1)))
    zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    rows = zd.preview_table()
    assert [r["tolerance"] for r in rows] == list(TOLERANCES)
    for r in rows:
        assert r["preactuation_s"] == pytest.approx(math.log(1.0 / r["tolerance"]), rel=1e-12)
        assert r["postactuation_s"] == 0.0
        assert r["preview_zeros"] == {"preactuation": [pytest.approx(1.0), 0.0],
                                      "postactuation": None}
    lti = LinearSystem(*LightlyDampedZerosPlant(), np.zeros((1, 1)))
    zd = dsi.AnalyzeZeroDynamics(lti, lti.CreateDefaultContext())
    (row,) = zd.preview_table([1e-6])
    assert row["postactuation_s"] == pytest.approx(math.log(1e6) / 0.05, rel=1e-9)
    pre, post = row["preview_zeros"]["preactuation"], row["preview_zeros"]["postactuation"]
    assert pre == [pytest.approx(1.0), pytest.approx(0.0, abs=1e-12)]
    assert post[0] == pytest.approx(-0.05) and post[1] == pytest.approx(np.sqrt(4 - 0.05**2))
    with pytest.raises(ValueError, match="tol must be in"):
        zd.preview_table([2.0])


def test_metrics_and_report_give_the_trade_off():
    lti = LinearSystem(*LightlyDampedZerosPlant(), np.zeros((1, 1)))
    for method in ("linear", "sweep"):
        r = dsi.ComputeStableInverse(lti, LIGHTLY_DAMPED_REF, method=method, tolerance=1e-6)
        m = r.Metrics()
        assert m.num_samples == r.times.size
        table = {row["tolerance"]: row for row in m.tolerance_table}
        assert sorted(table) == sorted(TOLERANCES)
        for tol, row in table.items():
            pre, post = r.zero_dynamics.preview_time(tol)
            assert row["window"][0] <= LIGHTLY_DAMPED_REF.t0 - pre + 1e-9
            assert row["window"][1] >= LIGHTLY_DAMPED_REF.tf + post - 1e-9
        lengths = [table[t]["window"][1] - table[t]["window"][0] for t in sorted(TOLERANCES)]
        assert lengths == sorted(lengths, reverse=True)  # longer for smaller tolerances
        if method == "linear":  # a uniform grid: the window over the step
            h = r.info["time_step"]
            n = table[1e-6]["samples"]
            assert abs(n - (table[1e-6]["window"][1] - table[1e-6]["window"][0]) / h) <= 4
        else:  # closed-form tails: the move is collocated at every tolerance
            for row in table.values():
                assert row["collocated_window"] == [0.0, 1.0]
            counts = [table[t]["samples"] for t in sorted(TOLERANCES, reverse=True)]
            assert counts == sorted(counts) and counts[-1] < 2000
        rep = r.ReportDict()
        assert rep["preview_zeros"]["preactuation"][0] == pytest.approx(1.0)
        assert rep["preview_zeros"]["postactuation"][0] == pytest.approx(-0.05)


def test_uniform_table_counts_the_nodes_of_the_uniform_grid():
    """Each row's samples are the nodes ``_MakeTimeGrid`` makes on its collocated window, for a
    reference whose breaks come repeated, unsorted and with a NaN (they are made distinct once
    per table, not per row) and fall inside some windows and outside others."""
    from drake_stableinv.inversion.linear import _MakeTimeGrid
    from drake_stableinv.inversion.windows import _UniformTable

    class Ref:
        t0, tf = 0.5, 2.0

        def breaks(self):
            return np.array([2.0, 1.25, 0.5, np.nan, 1.25, 2.0, 0.875])

    ref = Ref()
    for step, extend in ((0.05, (0.0, 0.0)), (0.0313, (0.7, 1.9)), (0.4, (0.0, 0.3))):
        rows = _UniformTable(ref, 3.0, 1.5, step, extend)
        assert [row["tolerance"] for row in rows] == [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8]
        for row in rows:
            lo, hi = row["collocated_window"]
            times, _ = _MakeTimeGrid((lo, hi), [2.0, 1.25, 0.5, 0.875], step)
            assert row["samples"] == times.size
            assert np.isin([0.875, 1.25], times).all()
