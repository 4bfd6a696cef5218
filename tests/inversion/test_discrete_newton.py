"""Newton's method on the recursion of a nonlinear discrete-time system (issue 19): the linear
case equals the exact linear inverse, quadratic convergence, exact tracking at every sample in a
Drake simulation of the nonlinear plant, agreement with the linear inverse at small amplitudes,
a DiscreteTimeApproximation of a continuous plant, and the errors."""

import numpy as np
import pytest
import scipy.signal
from pydrake.systems.analysis import DiscreteTimeApproximation, SimulatorConfig
from pydrake.systems.primitives import LinearSystem

import drake_stableinv as dsi
from drake_stableinv.simulation import MakeFeedforwardDiagram, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.discrete_systems import EulerPendulum, TipPendulum

REF = Cycloidal(0.0, 2.0, [0.0], [1.0])


def _Replay(plant, result, extra=1.0):
    """Drake simulation of ``plant`` driven by the (shifted) inverse from ``x_d(t_a)``:
    ``(times, y, y_d)`` on the sample grid."""
    shifted = result.Shifted()
    T = shifted.sample_period
    diagram, loggers = MakeFeedforwardDiagram(plant, shifted, log_period=T)
    t_a, t_b = shifted.window
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b + extra,
                          initial_state=shifted.x_d.value(t_a).ravel())
    return log.times, log.data["y"], shifted.reference.value(log.times), t_b


def test_newton_on_a_linear_system_is_the_linear_inverse():
    A, B, C, D = scipy.signal.tf2ss(np.poly([1.4, 0.5]), np.poly([0.6, 0.3, -0.2]))
    plant = LinearSystem(A, B, C, D, 0.1)
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    linear = dsi.ComputeStableInverse(plant, ref)
    # three amplitude steps: the first starts at the linear inverse of its amplitude, the other
    # two at the previous amplitude's solution, and for a linear system one Newton step each
    # reaches round-off
    newton = dsi.ComputeStableInverse(plant, ref, method="newton", window=linear.window,
                                      continuation=3)
    assert newton.method == "newton" and newton.iterations == 2
    assert np.max(np.abs(newton.u_samples - linear.u_samples)) <= 1e-10
    assert np.max(np.abs(newton.x_samples - linear.x_samples)) <= 1e-10
    assert newton.residual <= 1e-12


def test_nonlinear_discrete_plant_tracks_every_sample_in_drake():
    plant = EulerPendulum(h=0.05, b=0.5, c=-0.5, a=0.2)
    result = dsi.ComputeStableInverse(plant, REF)
    assert result.method == "newton" and not result.sampled_data
    h = np.array(result.history)
    assert h[-1] <= 1e-12 and np.all(h[1:-1] < h[:-2])
    # quadratic convergence: each residual at most about the square of the last one
    assert np.all(h[2:][h[1:-1] < 1e-3] <= 50.0 * h[1:-1][h[1:-1] < 1e-3] ** 2 + 1e-15)
    times, y, y_d, t_b = _Replay(plant, result)
    inside = times <= t_b + 1e-9
    assert np.max(np.abs(y[:, inside] - y_d[:, inside])) <= 1e-10
    assert np.max(np.abs(y - y_d)) <= 1e-7
    # decay at both ends to the tolerance (the start and end equilibria)
    x, u = result.x_samples, result.u_samples
    x_b, u_b = result.info["end_equilibrium"]
    sx = np.max(np.abs(x))
    su = max(np.max(np.abs(u)), np.max(np.abs(u - u_b[:, None])))
    assert np.max(np.abs(x[:, 0])) <= 1e-8 * sx and np.max(np.abs(u[:, 0])) <= 1e-8 * su
    assert np.max(np.abs(x[:, -1] - x_b)) <= 1e-8 * sx
    # the end equilibrium of y = th + c w + a th^3 = 1 with w = 0: th + 0.2 th^3 = 1
    th = x_b[0]
    assert th + 0.2 * th**3 == pytest.approx(1.0, abs=1e-12) and abs(x_b[1]) < 1e-12
    assert u_b[0] == pytest.approx(np.sin(th), abs=1e-12)


def test_small_moves_agree_with_the_linear_inverse():
    plant = EulerPendulum(h=0.05, b=0.5, c=-0.5, a=0.2)
    diffs = []
    for amp in (0.1, 0.05):
        ref = Cycloidal(0.0, 2.0, [0.0], [amp])
        nonlinear = dsi.ComputeStableInverse(plant, ref)
        linear = dsi.ComputeStableInverse(plant, ref, method="linear", window=nonlinear.window)
        diffs.append(np.max(np.abs(nonlinear.u_samples - linear.u_samples)) / amp)
    # the nonlinearities are odd (sin th, th^3): the relative difference is O(amplitude^2)
    assert 3.6 < diffs[0] / diffs[1] < 4.4
    assert diffs[1] < 2e-3


def test_discrete_time_approximation_of_a_nonlinear_plant():
    # a fixed-step integrator makes DiscreteTimeApproximation a smooth map
    config = SimulatorConfig(integration_scheme="runge_kutta3", max_step_size=0.025,
                             use_error_control=False)
    plant = DiscreteTimeApproximation(TipPendulum(b=0.5, c=-0.5), 0.05, config)
    zd = dsi.AnalyzeZeroDynamics(plant, output_port_index="y")
    assert zd.num_unstable == 1 and abs(zd.eigenvalues[0] - np.exp(0.1)) < 1e-3  # s = 2
    result = dsi.ComputeStableInverse(plant, REF, output_port_index="y")
    assert result.method == "newton" and result.residual <= 1e-12
    shifted = result.Shifted()
    diagram, loggers = MakeFeedforwardDiagram(plant, shifted, output_port="y", log_period=0.05)
    t_a, t_b = shifted.window
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b,
                          initial_state=shifted.x_d.value(t_a).ravel())
    assert np.max(np.abs(log.data["y"] - shifted.reference.value(log.times))) <= 1e-9


def test_errors_of_the_newton_method():
    plant = EulerPendulum()
    result = dsi.ComputeStableInverse(plant, REF)
    t_a, t_b = result.window
    with pytest.raises(dsi.PreviewWindowError, match="not decayed") as err:
        dsi.ComputeStableInverse(plant, REF, window=(t_a + 3.0, t_b))
    assert err.value.needed_window[0] < t_a + 3.0
    with pytest.raises(dsi.ConvergenceError, match="did not converge in 1 iterations") as err:
        dsi.ComputeStableInverse(plant, REF, max_iterations=1)
    assert len(err.value.history) == 2
    with pytest.raises(ValueError, match=r"unknown options for discrete method 'newton'"):
        dsi.ComputeStableInverse(plant, REF, intersample_points=4)
    with pytest.raises(ValueError, match="continuation"):
        dsi.ComputeStableInverse(plant, REF, continuation=0)
    with pytest.raises(ValueError, match="max_iterations"):
        dsi.ComputeStableInverse(plant, REF, max_iterations=0)
    # a large move (dy[k+1]/du[k] = c h never vanishes) converges with continuation
    big = dsi.ComputeStableInverse(plant, Cycloidal(0.0, 2.0, [0.0], [3.0]), continuation=4)
    assert big.residual <= 1e-11
