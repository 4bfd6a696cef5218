"""The options of the nonlinear methods: one frozen dataclass, validated when it is made."""

import dataclasses

import pytest

from drake_stableinv.inversion.options import NONLINEAR_METHODS, NonlinearOptions


def test_defaults_and_resolved_values():
    assert NONLINEAR_METHODS == ("min_energy", "sweep")
    sweep = NonlinearOptions("sweep")
    assert (sweep.tolerance, sweep.max_iterations, sweep.decoupling_tolerance) == (1e-8, 30, 1e-8)
    assert sweep.continuation_steps == [1, 4, 16] and sweep.reference_dynamics_kind == "auto"
    assert NonlinearOptions("min_energy").reference_dynamics_kind == "system"
    assert NonlinearOptions("sweep", reference_dynamics="system").reference_dynamics_kind == "system"
    assert NonlinearOptions("sweep", continuation=None).continuation_steps == [1]
    assert NonlinearOptions("sweep", continuation=3).continuation_steps == [3]
    with pytest.raises(dataclasses.FrozenInstanceError):
        sweep.tolerance = 1e-3


@pytest.mark.parametrize("bad, match", [
    ({"tolerance": 0.0}, "tolerance must be in"),
    ({"tolerance": 1.0}, "tolerance must be in"),
    ({"max_iterations": 0}, "max_iterations must be a positive int"),
    ({"max_iterations": 2.0}, "max_iterations must be a positive int"),
    ({"decoupling_tolerance": 1.0}, "decoupling_tolerance must be in"),
    ({"continuation": 0}, "continuation must be"),
    ({"continuation": True}, "continuation must be"),
    ({"continuation": "always"}, "continuation must be"),
    ({"solve_window": (-20.0, 20.0)}, "solve_window is an option of method 'min_energy' only"),
    ({"initial_guess": 1.0}, "initial_guess must be a StableInverseResult"),
])
def test_bad_values_are_rejected_when_made(bad, match):
    with pytest.raises(ValueError, match=match):
        NonlinearOptions("sweep", **bad)


def test_unknown_method_and_options():
    with pytest.raises(ValueError, match="unknown nonlinear method 'linear'"):
        NonlinearOptions("linear")
    with pytest.raises(ValueError, match=r"unknown options \['tolerence'\]; valid options"):
        NonlinearOptions.FromKeywords("sweep", tolerance=1e-8, window=None, time_step=None,
                                      tolerence=1e-3)
    opts = NonlinearOptions.FromKeywords("min_energy", tolerance=1e-6, window=(-5.0, 7.0),
                                         time_step=1e-2, solve_window=(-9.0, 11.0))
    assert (opts.tolerance, opts.window, opts.time_step, opts.solve_window) == (
        1e-6, (-5.0, 7.0), 1e-2, (-9.0, 11.0))
