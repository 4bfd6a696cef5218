"""drake_stableinv.inversion.assembly: the independent checks of a nonlinear inverse through the
Drake system itself, one sample at a time on a few well-chosen nodes."""

import dataclasses
import re

import numpy as np
import pytest

import drake_stableinv as dsi
from drake_stableinv.inversion.assembly import _SPREAD_NODES, _CheckNodes
from tests.inversion.nonlinear_systems import MASS_REF
from tests.systems import TwoMassParams, TwoMassPlant


def _WrongModel(k3):
    """The two-mass chain whose MechanicalModel methods (what the inverse uses) have the cubic
    spring ``k3`` while its dynamics keep the default: the same linearization at rest, a model
    that disagrees with the system once the spring deflects."""

    class WrongBias(TwoMassPlant):
        def BiasTerm(self, q, v):
            from tests.systems import TwoMassBias

            return TwoMassBias(dataclasses.replace(self._p, k3=k3), q, v)

    return WrongBias(TwoMassParams(), False)


def test_the_checked_nodes_follow_the_motion_and_include_every_extreme():
    """Equally spaced in arc length: a trajectory at rest for 900 of its 1000 nodes gets all but
    the end nodes in its 100 moving ones; every component's maximum and minimum is a node."""
    t = np.linspace(0.0, 10.0, 1000)
    move = np.clip(t - 4.5, 0.0, 1.0)
    x = np.stack([move, np.sin(np.pi * move), move**2, -move])
    u = np.cos(np.pi * move)[None]
    idx = _CheckNodes(x, u)
    assert np.all(np.diff(idx) > 0) and idx[0] == 0 and idx[-1] == 999
    assert idx.size <= _SPREAD_NODES + 2 + 2 * 5
    inside = (t[idx] >= 4.5) & (t[idx] <= 5.5 + 1e-9)
    assert np.count_nonzero(inside) >= _SPREAD_NODES - 2
    for v in np.concatenate([x, u]):
        assert np.argmax(v) in idx and np.argmin(v) in idx
    assert np.array_equal(_CheckNodes(x[:, :5], u[:, :5]), np.arange(5))


def _Residual(k3):
    with pytest.raises(ValueError, match="disagrees with the system's dynamics") as info:
        dsi.ComputeStableInverse(_WrongModel(k3), MASS_REF, time_step=1e-2)
    return float(re.search(r"relative residual ([0-9.e+-]+)\)", str(info.value)).group(1))


def test_a_model_that_disagrees_with_the_system_along_the_move_is_refused(monkeypatch):
    """A MechanicalModel whose BiasTerm has another cubic spring than the system's dynamics: the
    start equilibrium, its linearization and the compiled model agree, so only the check through
    the system's own CalcTimeDerivatives along the inverse sees it, on at most 16 + 2 + 2 (n +
    m) = 28 of the ~1800 nodes, with a residual within 10% of the one over every node (2.00e-3
    against 2.03e-3; 8 nodes in arc length would give 1.26e-3); the same model with the
    system's spring passes."""
    from drake_stableinv.inversion import assembly

    right = dsi.ComputeStableInverse(_WrongModel(TwoMassParams().k3), MASS_REF, time_step=1e-2)
    assert right.residual < 1e-9 and right.times.size > 1000
    k3 = 1.5 * TwoMassParams().k3
    few = _Residual(k3)
    monkeypatch.setattr(assembly, "_CheckNodes", lambda x, u: np.arange(x.shape[1]))
    every = _Residual(k3)
    assert 1e-4 < 0.9 * every <= few <= every
