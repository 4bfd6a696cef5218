"""drake_stableinv.inversion.result: u_d and x_d of a nonlinear inverse are built when first
read; the checks inside the call evaluate the same cubic-Hermite polynomials from the samples,
bit for bit as Drake evaluates the built PiecewisePolynomial."""

import copy
import math
import pickle

import numpy as np
import pytest
from pydrake.trajectories import PiecewisePolynomial

import drake_stableinv as dsi
from drake_stableinv.inversion.api import SelectPorts
from drake_stableinv.inversion.result import _LazyHermite, _Powers, _StepTerms
from drake_stableinv.inversion.verification import VerifySystemInverse
from tests.inversion.nonlinear_systems import MASS_REF
from tests.systems import TwoMassParams, TwoMassPlant

_GAUSS = np.array([0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0])


def test_the_values_from_the_samples_are_drakes_bit_for_bit():
    """Random knots (start times from -12 to 1000, steps 1e-4 .. 0.3 s), values from 1e-8 to
    1e5, smooth segments with jumps of value and derivative at their ends, rows of zeros and
    constants: every Gauss point of every step, sign of zero included, as
    ``Build().vector_values``, in its memory layout (a batch hook's numpy reductions and products
    can round differently for another one); a point outside its step is left to the built
    trajectory."""
    rng = np.random.default_rng(7)
    total = 0
    for trial in range(120):
        K = int(rng.integers(2, 30))
        times = rng.choice([0.0, -12.25, 1e3]) + np.cumsum(rng.uniform(1e-4, 0.3, K))
        scale = rng.choice([1e-8, 1.0, 1e5])
        vr, vl = rng.normal(size=(2, 3, K)) * scale
        dr, dl = rng.normal(size=(2, 3, K))
        if trial % 4 == 0:
            vr[0] = vl[0] = dr[0] = dl[0] = 0.0
        if trial % 5 == 0:
            vr[1] = vl[1] = 1.5
            dr[1] = dl[1] = -0.0
        inner = sorted(set(rng.integers(1, K - 1, size=2).tolist())) if K > 2 else []
        segs = [0, *inner, K - 1]
        lazy = _LazyHermite(times, segs, vr, vl, dr, dl)
        h = np.diff(times)
        tau = (times[:-1, None] + h[:, None] * _GAUSS).ravel()
        mine = lazy.StepValues(tau)
        drake = lazy.Build().vector_values(tau)
        assert np.array_equal(mine, drake)
        # with the powers and step terms shared by a result's trajectories: the same arrays
        shared = lazy.StepValues(tau, _Powers(times, tau), _StepTerms(times))
        assert shared.tobytes() == mine.tobytes() and shared.strides == mine.strides
        assert np.array_equal(np.signbit(mine), np.signbit(drake))
        assert mine.strides == drake.strides and mine.flags.f_contiguous  # and its layout
        total += mine.size
        ends = np.repeat(times[1:], 2)  # at the step's end: left to the built trajectory
        assert lazy.StepValues(ends) is None and lazy.StepValues(tau[:-1]) is None
    assert total > 5000


def test_the_powers_of_the_offsets_are_the_c_librarys_of_each_offset():
    """``_Powers`` computes ``pow`` once per distinct offset and hands it to every offset equal
    to it: on uniform grids (a few distinct offsets, each repeated hundreds of times, neighbours
    an ulp apart) and on random steps, every entry is ``math.pow`` of its own offset, bit for bit
    (a wrong lookup would give a neighbouring offset's power)."""
    rng = np.random.default_rng(11)
    grids = {"uniform": np.linspace(-3.0, 5.0, 917), "short": np.linspace(0.1, 7.3, 61),
             "random": np.cumsum(rng.uniform(1e-4, 0.3, 300)) - 12.25,
             "two steps": np.concatenate([np.linspace(-1.0, 0.0, 40),
                                          np.linspace(0.0, 2.0, 900)[1:]])}
    for kind, times in grids.items():
        h = np.diff(times)
        tau = (times[:-1, None] + h[:, None] * _GAUSS).ravel()
        s2, s3, s = _Powers(times, tau)
        offsets = tau.reshape(-1, 2).T - times[:-1]
        assert np.array_equal(s, offsets)
        if kind != "random":  # offsets repeated: the lookup is exercised
            assert np.unique(s).size < s.size / 10
        flat = s.ravel().tolist()
        assert s2.ravel().tolist() == [math.pow(v, 2) for v in flat]
        assert s3.ravel().tolist() == [math.pow(v, 3) for v in flat]
        assert s2.shape == s3.shape == s.shape == (2, times.size - 1)
    assert _Powers(times, tau[:-1]) == (None, None, None)


def test_a_result_builds_its_trajectories_once_on_first_read_and_copies_share_them():
    """The two-mass chain (sweep, uniform step): before any read neither trajectory is built;
    the first read gives a PiecewisePolynomial (the same object every time and in a shallow
    copy), pickling and deep copies keep the values, and the a-posteriori check run again on
    the built trajectories gives the same verification, number for number."""
    plant = TwoMassPlant(TwoMassParams(), False)
    res = dsi.ComputeStableInverse(plant, MASS_REF, time_step=2e-2)
    assert "u_d" not in vars(res) and "x_d" not in vars(res)
    shallow = copy.copy(res)
    u_d = res.u_d
    assert isinstance(u_d, PiecewisePolynomial) and isinstance(res.x_d, PiecewisePolynomial)
    assert res.u_d is u_d and shallow.u_d is u_d
    tau = np.linspace(res.window[0], res.window[1], 777)
    u = u_d.vector_values(tau)
    assert np.array_equal(u_d.vector_values(res.times), res.u_samples)
    assert np.array_equal(pickle.loads(pickle.dumps(shallow)).x_d.vector_values(tau),
                          res.x_d.vector_values(tau))
    assert np.array_equal(copy.deepcopy(res).u_d.vector_values(tau), u)
    before = dict(res.info["verification"])
    u_port, y_port = SelectPorts(plant, None, None)
    VerifySystemInverse(res, plant, None, u_port, y_port, 1e-8)
    after = dict(res.info["verification"])
    before.pop("runtime_s"), after.pop("runtime_s")
    assert after == before and before["check_points"] == 2 * (res.times.size - 1)
    fresh = dsi.ComputeStableInverse(plant, MASS_REF, time_step=2e-2)
    with pytest.raises(AttributeError, match="nothing"):
        getattr(fresh, "nothing")  # noqa: B009
    assert not hasattr(fresh, "nothing") and "u_d" not in vars(fresh)
