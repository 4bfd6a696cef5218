"""drake_stableinv.inversion.verification: every inverse checks itself between its samples.

The issue's silent wrong answers on the README's system (a zero at s = +1) now fail loudly, the
estimate is calibrated against an independent replay of ``u_d`` through a Drake simulation, falls
like ``h^4``, and is reported in ``Metrics()`` and the report."""

import numpy as np
import pytest
from pydrake.systems.primitives import LinearSystem
from pydrake.trajectories import PiecewisePolynomial

import drake_stableinv as dsi
from drake_stableinv.inversion.verification import ErrorBound

A = np.array([[0, 1, 0], [0, 0, 1], [-6, -11, -6]], dtype=float)
B = np.array([[0], [0], [1]], dtype=float)
C = np.array([[1, -1, 0]], dtype=float)
MOVE = dsi.Cycloidal(0.0, 1.0, [0.0], [1.0])


def _Plant():
    return LinearSystem(A, B, C, np.zeros((1, 1)))


def _ReplayError(result):
    """Relative max |y - y_d| of u_d replayed open loop from x_d(t_a) (the plant is stable)."""
    diagram, loggers = dsi.MakeFeedforwardDiagram(_Plant(), result)
    t_a, t_b = result.window
    log = dsi.SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b + 1.0,
                              initial_state=result.x_d.value(t_a).ravel(), accuracy=1e-12)
    return dsi.MaxTrackingError(log.times, log.data["y"], result.reference)[0]


def test_default_inverse_passes_with_a_small_estimate():
    result = dsi.ComputeStableInverse(_Plant(), MOVE)
    check = result.info["verification"]
    assert 0 < result.error_estimate < 1e-8
    assert check["error_estimate"] == result.error_estimate
    assert check["model"] == "linearization" and check["check_points"] == 2 * (result.times.size - 1)
    assert check["bound"] == ErrorBound(1e-8) == pytest.approx(1e-5)
    assert result.Metrics().error_estimate == result.error_estimate
    assert result.ReportDict()["error_estimate"] == result.error_estimate


@pytest.mark.parametrize("time_step", [100.0, 0.5])
def test_too_coarse_a_time_step_fails_loudly(time_step):
    """The issue: time_step=100 gave 3 samples and a replay error of 43 on a unit move, 0.5 gave
    0.134; both were returned without a word."""
    with pytest.raises(dsi.AccuracyError, match="not accurate") as info:
        dsi.ComputeStableInverse(_Plant(), MOVE, time_step=time_step)
    err = info.value
    assert err.error_estimate > 0.1 and err.bound == pytest.approx(1e-5)
    assert err.time_step is not None and err.time_step < time_step
    assert "time_step of about" in str(err)


@pytest.mark.parametrize(("trajectory", "order"), [
    (PiecewisePolynomial.ZeroOrderHold([0.0, 0.5, 1.0], np.array([[0.0, 1.0, 1.0]])), 0),
    (PiecewisePolynomial.FirstOrderHold([0.0, 0.5, 1.0, 1.5], np.array([[0.0, 0.0, 1.0, 1.0]])),
     1),
])
def test_references_not_smooth_enough_fail_loudly(trajectory, order):
    """A step (replay error 1.0) and a kinked first-order hold (0.53): the relative degree 2
    needs y_d and y_d' continuous.  The check names the jump; no time step cures it."""
    with pytest.raises(dsi.ReferenceSmoothnessError) as info:  # checked before any solve
        dsi.ComputeStableInverse(_Plant(), trajectory)
    message = str(info.value)
    assert f"y_d^({order}) jumps" in message and "t = 0.5 s" in message
    assert "SmoothReference" in message  # what to do
    assert info.value.order == order and info.value.time == pytest.approx(0.5)


def test_estimate_is_an_upper_estimate_of_the_replay_error_and_falls_like_h4():
    """Against an independent measure (the replay through a Drake simulation of the plant): the
    estimate bounds the replay's relative error and is within 30x of it; halving the step
    divides it by about 16."""
    estimates = []
    for h in (0.04, 0.02):
        result = dsi.ComputeStableInverse(_Plant(), MOVE, time_step=h, tolerance=1e-2)
        replay = _ReplayError(result)
        assert replay < result.error_estimate < 30 * replay, (h, replay, result.error_estimate)
        estimates.append(result.error_estimate)
    assert 10 < estimates[0] / estimates[1] < 24


def test_nonlinear_methods_check_through_the_drake_system():
    """A nonlinear inverse (the flexible joint, sweep) is checked through the system's own
    dynamics between the collocation nodes; a too coarse step fails, naming a better one."""
    from drake_stableinv.chapters import ch5
    from drake_stableinv.robots.flexible_joint import FlexibleJointPlant, ThesisReference

    plant = FlexibleJointPlant()
    context = ch5.MakeStartContext(plant, 0.0)
    result = dsi.ComputeStableInverse(plant, ThesisReference(), context=context,
                                      output_port_index="y", time_step=0.01)
    check = result.info["verification"]
    assert check["model"].startswith("system")
    assert 1e-8 < result.error_estimate < 1e-5
    with pytest.raises(dsi.AccuracyError) as info:
        dsi.ComputeStableInverse(plant, ThesisReference(), context=context,
                                 output_port_index="y", time_step=0.02)
    step = info.value.time_step
    assert 0.005 < step < 0.02
    again = dsi.ComputeStableInverse(plant, ThesisReference(), context=context,
                                     output_port_index="y", time_step=step)
    assert again.error_estimate <= ErrorBound(1e-8)


def _BadOutputTwoMass(eps):
    """The two-mass chain whose output port adds ``eps v1^2`` to its ``OutputMatrix() q`` (a
    model whose port and output matrix disagree during the move only), counting its
    evaluations."""
    from tests.systems import TwoMassParams, TwoMassPlant

    class BadOutput(TwoMassPlant):
        calls = 0

        def _CalcY(self, context, output):
            BadOutput.calls += 1
            x = context.get_continuous_state_vector().CopyToVector()
            output.SetAtIndex(0, x[0] - self._p.c * x[1] + eps * x[2] ** 2)

    return BadOutput(TwoMassParams(), False)


def test_a_mechanical_models_output_port_is_checked_at_a_few_well_spread_points():
    """For a MechanicalModel ``OutputMatrix() q`` is checked at every check point and the output
    port itself at 32 of them (the 8 worst steps and 8 spread ones, both Gauss points) and where
    each state component is extreme: a port that disagrees with ``C q`` during the move is still
    caught, with an output residual within a factor 1.2 of the largest disagreement over all
    3552 check points (32 spread points alone: 1.37)."""
    from drake_stableinv.inversion.verification import VerifySystemInverse, _CheckPoints
    from tests.inversion.nonlinear_systems import MASS_REF
    from tests.systems import TwoMassParams, TwoMassPlant

    result = dsi.ComputeStableInverse(TwoMassPlant(TwoMassParams(), False), MASS_REF,
                                      time_step=1e-2)
    assert result.times.size > 100 and result.error_estimate < 1e-6
    eps = 1e-2
    bad = _BadOutputTwoMass(eps)
    tau, _ = _CheckPoints(result.times)
    v1 = result.x_d.vector_values(tau)[2]
    y_d = MASS_REF.value(tau)
    scale = max(float(np.ptp(y_d)), float(np.max(np.abs(MASS_REF.yf - MASS_REF.y0))))
    worst = eps * float(np.max(v1**2)) / scale
    assert worst > 100 * ErrorBound(1e-8)
    type(bad).calls = 0
    with pytest.raises(dsi.AccuracyError, match="output residual") as info:
        VerifySystemInverse(result, bad, None, bad.GetInputPort("u"), bad.GetOutputPort("y"),
                            1e-8)
    assert type(bad).calls <= 32 + 2 * 4
    assert worst / 1.2 < info.value.error_estimate <= worst * (1 + 1e-9)


def test_a_multibody_inverse_is_checked_with_its_mechanical_view():
    """A MultibodyPlant in a Diagram (the cart-pole SDF): the check takes the view's compiled
    ``M``, ``c`` (as a symbolic system's program) instead of the plant one sample at a time, with
    the same estimate, and still fails an input off by 0.1 %, with and without the view."""
    import dataclasses

    from drake_stableinv.inversion.mechanical_view import MechanicalViewOf
    from drake_stableinv.inversion.verification import VerifySystemInverse
    from tests.inversion.multibody_systems import CART_POLE_URL, LoadPlant, Problem

    diagram, _, ctx = Problem(lambda: LoadPlant(CART_POLE_URL), ["CartSlider"], {"PolePin": np.pi})
    result = dsi.ComputeStableInverse(diagram, MOVE, context=ctx)
    assert result.info["verification"]["model"] == "system (symbolic)"
    u_port, y_port = diagram.get_input_port(0), diagram.GetOutputPort("y")
    plain = VerifySystemInverse(result, diagram, ctx, u_port, y_port, 1e-8)
    assert plain.info["verification"]["model"] == "system (per sample)"
    assert plain.error_estimate == pytest.approx(result.error_estimate, rel=1e-5)

    class Scaled:
        def __init__(self, traj, k):
            self._traj, self._k = traj, k

        def vector_values(self, t):
            return self._k * self._traj.vector_values(t)

    bad = dataclasses.replace(result, u_d=Scaled(result.u_d, 1.001))
    view = MechanicalViewOf(diagram, ctx, u_port, y_port, result.zero_dynamics.linearization)
    assert view is not None
    for kwargs in ({}, {"view": view}):
        with pytest.raises(dsi.AccuracyError, match="not accurate"):
            VerifySystemInverse(bad, diagram, ctx, u_port, y_port, 1e-8, **kwargs)


def test_the_port_samples_are_the_worst_and_spread_steps_and_the_extremes():
    """``_PortSamples``: both Gauss points of the ``limit / 4`` steps with the largest relative
    defect and of ``limit / 4`` equally spaced steps (from the first to the last), and the points
    where each state component is largest and smallest, in increasing order, each once (here
    written out with Python sets); every point when there are few steps."""
    from drake_stableinv.inversion.verification import _PortSamples

    rng = np.random.default_rng(8)
    for steps, n, limit in ((500, 4, 32), (77, 3, 32), (300, 2, 256), (16, 2, 32)):
        rel = rng.random((n, steps))
        x = rng.standard_normal((n, 2 * steps))
        got = _PortSamples(rel, 2 * steps, limit, x)
        if 2 * steps <= limit:
            np.testing.assert_array_equal(got, np.arange(2 * steps))
            continue
        per_step = rel.max(axis=0)
        worst = sorted(range(steps), key=lambda k: per_step[k])[-limit // 4 :]
        spread = [int(k) for k in np.linspace(0, steps - 1, limit // 4)]
        expected = {p for k in set(worst) | set(spread) for p in (2 * k, 2 * k + 1)}
        expected |= {int(np.argmax(x[i])) for i in range(n)} | {int(np.argmin(x[i])) for i in range(n)}
        assert got.tolist() == sorted(expected)
        assert got.size <= limit + 2 * n
        assert got.tolist() == _PortSamples(rel, 2 * steps, limit, x).tolist()  # cached spread
