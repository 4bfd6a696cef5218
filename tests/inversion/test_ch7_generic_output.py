"""Chapter 7's exact tip output through the generic nonlinear normal form (issue 15, item 3).

The model-specific path (``ch7.NonlinearInverse``: ``TipCoordinatePlant``, the zero-momentum
reduction rewritten by hand in the tip coordinates, where the output is linear) and the generic
path (``ZeroMomentumPlant`` in the arm coordinates ``r``, ``y = h(r)`` differentiated
symbolically, ``r`` recovered by Newton; ``benchmarks/bench_ch7_output.py``) solve the same
problem in different coordinates with different collocation states, so they agree only to their
discretization errors (Hermite-Simpson, 0.1 s, decay tolerance 1e-4).  ~2-4 min: slow.
"""

import dataclasses

import numpy as np
import pytest

from benchmarks.bench_ch7_output import GenericInverse
from drake_stableinv.chapters import ch7
from drake_stableinv.robots.space_robot import ReducedFromTipCoordinates, TipPosition
from drake_stableinv.trajectories import Cycloidal


@pytest.mark.slow
def test_exact_tip_output_generic_path_matches_the_model_specific_one():
    params = ch7.SpaceRobotExperimentParams()
    problem = params.Problem()
    robot = dataclasses.replace(params.Robot(), output="exact")
    y0, yf = problem.Endpoints(robot)
    ref = Cycloidal(problem.t0, problem.t0 + 30.0, y0, yf)
    a = ch7.NonlinearInverse(robot, ref, **ch7.INVERSE_OPTIONS)
    b = GenericInverse(robot, ref, problem, **ch7.INVERSE_OPTIONS)
    assert b.info["reference_dynamics"] == "mechanical_output"
    t_a, t_b = max(a.window[0], b.window[0]), min(a.window[1], b.window[1])
    tt = np.linspace(t_a, t_b, 2001)
    ua, ub = a.u_d.vector_values(tt), b.u_d.vector_values(tt)
    # u_d: the same torques up to the two discretizations' errors (measured 8e-5 relative)
    assert np.abs(ua - ub).max() <= 1e-3 * np.abs(ua).max()
    # joint angles: the model-specific x_d mapped to the arm coordinates by the model's own map
    X = a.x_d.vector_values(tt)
    r_a, _ = ReducedFromTipCoordinates(robot, X[:6], X[6:])
    r_b = b.x_d.vector_values(tt)[:6]
    assert np.abs(r_a[:2] - r_b[:2]).max() <= 1e-5  # rad (measured 1.3e-7)
    # at its samples, the generic inverse's configuration puts the exact tip on y_d (h evaluated
    # in floats by the model's own function, not the symbolic one the normal form used)
    tip = np.asarray(TipPosition(robot, b.x_samples[:6]), dtype=float)
    y_d = np.column_stack([ref.value(t).ravel() for t in b.times])
    assert np.abs(tip - y_d).max() <= 1e-9  # m
