"""``ComputeStableInverse``: the dispatch on ``method``.
"""

import re

import numpy as np
import pytest

import drake_stableinv as dsi
from drake_stableinv.inversion.api import METHODS
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.nonlinear_systems import MASS_REF
from tests.systems import CartPole, CartPoleParams, TwoMassParams, TwoMassPlant


def test_methods_are_a_plain_dispatch():
    """The methods are a constant of the api (no registration by an import side effect); an
    unknown method or option is an error naming the valid ones."""
    assert {"min_energy", "sweep"} <= set(METHODS)
    assert METHODS == ("auto", "linear", "min_energy", "sweep") == dsi.inversion.METHODS
    plant = TwoMassPlant(TwoMassParams(), True)
    with pytest.raises(ValueError, match=re.escape(
            "unknown method 'newton'; valid methods: ['auto', 'linear', 'min_energy', 'sweep']")):
        dsi.ComputeStableInverse(plant, MASS_REF, method="newton")
    with pytest.raises(ValueError, match=re.escape(
            "unknown options ['tolerence']; valid options of the nonlinear methods: ['continuation', "
            "'decoupling_tolerance', 'extend_window', 'fast_path', 'feedback', 'initial_guess', "
            "'max_iterations', 'mesh', 'reference_dynamics', 'solve_window', 'tails']")):
        dsi.ComputeStableInverse(plant, MASS_REF, method="min_energy", tolerence=1e-3)
    with pytest.raises(ValueError, match=re.escape("unknown options for method 'linear': ['feedback']")):
        dsi.ComputeStableInverse(plant, MASS_REF, method="linear", feedback=np.ones((1, 4)))


def test_auto_picks_a_method_and_records_it():
    r = dsi.ComputeStableInverse(TwoMassPlant(TwoMassParams(), True), MASS_REF, time_step=1e-2)
    assert r.method == "sweep" and r.info["requested_method"] == "auto"
    ref = Cycloidal(0.0, 1.5, [0.0], [0.3])
    r = dsi.ComputeStableInverse(CartPole(CartPoleParams(), True), ref, time_step=1e-2)
    assert r.method == "min_energy" and r.info["requested_method"] == "auto"
