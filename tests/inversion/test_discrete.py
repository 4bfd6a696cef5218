"""Discrete-time stable inversion (issue 19): exact tracking at every sample (the plant's own
recursion and Drake simulations), decay at both window ends, sampled data (the intersample error
against a continuous Drake simulation), agreement with the continuous inverse as T -> 0, Drake's
negative-time rule, the named errors and bad input."""

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
from pydrake.systems.analysis import DiscreteTimeApproximation
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import AffineSystem, LinearSystem

import drake_stableinv as dsi
from drake_stableinv.inversion.discrete_analysis import DiscretizeZeroOrderHold, InvariantZeros
from drake_stableinv.inversion.discrete_result import DiscreteStableInverseResult, SimulateHeldInput
from drake_stableinv.simulation import MakeFeedforwardDiagram, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal, SmoothPolynomial
from tests.inversion.discrete_systems import RandomDiscreteLti, Recursion, TipPendulum

TOL = 1e-8


def _Tf(num, den, T=None):
    """A LinearSystem of the transfer function ``num / den`` (in s, or in z with period T)."""
    A, B, C, D = scipy.signal.tf2ss(num, den)
    return LinearSystem(A, B, C, D) if T is None else LinearSystem(A, B, C, D, T)


def _NmpRd1():
    """``G(s) = (1 - s) / ((s + 2)(s + 3))``: relative degree 1, zero at s = +1."""
    return _Tf([-1.0, 1.0], [1.0, 5.0, 6.0])


def _Rd3():
    """``G(s) = 6 / ((s + 1)(s + 2)(s + 3))``: minimum phase, sampling zero near -3.73."""
    return _Tf([6.0], [1.0, 6.0, 11.0, 6.0])


@pytest.mark.parametrize("seed", range(16))
def test_exact_at_every_sample_by_the_plants_own_recursion(seed):
    rng = np.random.default_rng(seed)
    m = 1 + seed % 2
    r = [int(v) for v in rng.integers(1, 4, m)]
    orders = [ri + int(rng.integers(1, 4)) for ri in r]
    nu = [int(rng.integers(1 if i == 0 else 0, o - ri + 1))
          for i, (o, ri) in enumerate(zip(orders, r, strict=True))]
    A, B, C, zeros = RandomDiscreteLti(rng, r, orders, nu)
    T = 0.1
    plant = LinearSystem(A, B, C, np.zeros((m, m)), T)
    yf = rng.uniform(0.5, 1.5, m) * rng.choice([-1.0, 1.0], m)
    ref = Cycloidal(0.0, rng.uniform(0.5, 2.0), np.zeros(m), yf)
    result = dsi.ComputeStableInverse(plant, ref, tolerance=TOL)
    assert isinstance(result, DiscreteStableInverseResult) and result.method == "linear"
    # the samples are the reference at k T
    assert np.allclose(result.times, result.sample_indices * T, rtol=0, atol=1e-12)
    assert np.array_equal(result.y_samples, ref.value(result.times))
    # the plant's own recursion from x_d(t_a) reproduces every sample
    _, Y = Recursion(A, B, C, np.zeros((m, m)), result.x_d.value(result.window[0]).ravel(),
                     result.u_samples)
    amp = float(np.max(np.abs(yf)))
    assert np.max(np.abs(Y - result.y_samples)) <= 1e-10 * amp, (seed, zeros)
    assert result.residual <= 1e-11 * amp
    # decay at both ends: x_d(t_a) at the start equilibrium (0), u_d(t_a) at 0, the end at rest
    x, u = result.x_samples, result.u_samples
    sx = np.max(np.abs(x))
    su = max(np.max(np.abs(u)), np.max(np.abs(u - u[:, -1:])))
    assert np.max(np.abs(x[:, 0])) <= TOL * sx and np.max(np.abs(u[:, 0])) <= TOL * su
    x_b, u_b = x[:, -1], u[:, -1]
    assert np.max(np.abs(A @ x_b + B @ u_b - x_b)) <= 1e-6 * sx
    assert np.allclose(C @ x_b, yf, atol=1e-6 * amp)
    # non-minimum phase: pre-actuation before the r samples the move needs
    assert result.window[0] < ref.t0 - (max(r) + 2) * T
    assert result.info["decay"][0] <= TOL and result.info["decay"][1] <= TOL


def test_drake_simulation_of_a_discrete_plant_tracks_every_sample():
    T = 0.05
    plant = DiscreteTimeApproximation(_NmpRd1(), T)  # Drake's own zero-order hold
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    result = dsi.ComputeStableInverse(plant, ref)
    assert result.window[0] < -15.0  # the unstable zero exp(T) needs ~18 s of pre-actuation
    with pytest.raises(ValueError, match=r"before t = 0 s.*result\.Shifted\(\)"):
        result.MakeFeedforwardSource()
    shifted = result.Shifted()
    t_a, t_b = shifted.window
    assert 0.0 <= t_a < T and shifted.info["time_shift"] == pytest.approx(-result.window[0],
                                                                          abs=T)
    diagram, loggers = MakeFeedforwardDiagram(plant, shifted, log_period=T)
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b + 2.0,
                          initial_state=shifted.x_d.value(t_a).ravel())
    # the logger publishes at k T, before the update at k T: y[k] = C x[k]
    assert np.allclose(log.times, np.round(log.times / T) * T, atol=1e-12)
    y_d = shifted.reference.value(log.times)
    inside = log.times <= t_b + 1e-9
    assert np.max(np.abs(log.data["y"][:, inside] - y_d[:, inside])) <= 1e-10
    assert np.max(np.abs(log.data["y"] - y_d)) <= 10 * TOL  # after t_b: at rest (tolerance)
    # the same samples as the unshifted inverse, delayed
    assert np.array_equal(shifted.u_samples, result.u_samples)
    k = np.arange(shifted.times.size)
    assert np.allclose(shifted.u_d.vector_values(shifted.times)[:, k],
                       result.u_d.vector_values(result.times)[:, k], atol=0)


def test_shifted_needs_whole_samples_and_accumulates():
    plant = DiscreteTimeApproximation(_NmpRd1(), 0.1)
    result = dsi.ComputeStableInverse(plant, Cycloidal(0.0, 1.0, [0.0], [1.0]))
    with pytest.raises(ValueError, match="whole number of samples"):
        result.Shifted(0.35)
    with pytest.raises(ValueError, match="whole number of samples"):
        result.Shifted(np.nan)
    once = result.Shifted(30.0)
    twice = once.Shifted(-0.5)
    assert twice.info["time_shift"] == pytest.approx(29.5)
    assert twice.window[0] == pytest.approx(result.window[0] + 29.5)
    assert twice.reference.t0 == pytest.approx(29.5)
    assert np.allclose(twice.reference.value(twice.times), result.y_samples, atol=1e-12)
    assert twice.MakeFeedforwardSource().get_name() == "u_d"
    assert result.Shifted(0.0).window == result.window
    # a discrete source may start at t = 0 exactly, a negative one only after the shift
    late = result.Shifted()
    assert late.window[0] >= 0.0 and late.MakeDesiredStateSource().get_name() == "x_d"


def test_both_tails_decay_at_the_rates_of_the_zeros():
    # zeros 1.5 (unstable, backward before the move) and 0.6 (stable, forward after it)
    plant = _Tf(np.poly([1.5, 0.6]), np.poly([0.5, 0.3, 0.2]), T=0.1)
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    result = dsi.ComputeStableInverse(plant, ref)
    u = result.u_samples[0]
    k = result.sample_indices
    before = u[k <= -5]
    ratio = before[1:] / before[:-1]
    assert np.allclose(ratio, 1.5, rtol=1e-6)
    u_end = np.polyval(np.poly([0.5, 0.3, 0.2]), 1.0) / np.polyval(np.poly([1.5, 0.6]), 1.0)
    assert u[-1] == pytest.approx(u_end, rel=1e-7)  # the static inverse of the end rest
    after = (u - u_end)[(k >= 14) & (k <= 30)]
    assert np.allclose(after[1:] / after[:-1], 0.6, rtol=1e-6)
    pre, post = result.zero_dynamics.preview_samples(TOL)
    assert pre == int(np.ceil(np.log(1e8) / np.log(1.5)))
    assert post == int(np.ceil(np.log(1e8) / -np.log(0.6)))


def test_defective_zeros_lengthen_the_default_window_and_a_short_window_raises():
    # a double unstable zero decays as k 1.5^-k: the spectral estimate of the preview is short
    plant = _Tf(np.poly([1.5, 1.5]), np.poly([0.5, 0.3, 0.2]), T=0.1)
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    result = dsi.ComputeStableInverse(plant, ref)
    pre, _ = result.info["preview_samples"]
    assert result.sample_indices[0] < -pre - 1  # lengthened beyond the estimate
    assert result.info["decay"][0] <= TOL
    with pytest.raises(dsi.PreviewWindowError) as err:
        dsi.ComputeStableInverse(plant, ref, extend_window=False)
    assert "not decayed" in str(err.value)
    t_a, t_b = result.window
    with pytest.raises(dsi.PreviewWindowError, match="A window of at least") as err:
        dsi.ComputeStableInverse(plant, ref, window=(t_a + 1.0, t_b))
    needed = err.value.needed_window
    assert needed[0] <= t_a + 1.0 - 0.1 and needed[1] >= t_b - 1e-9
    ok = dsi.ComputeStableInverse(plant, ref, window=needed)
    assert ok.info["decay"][0] <= TOL


def test_sampled_data_intersample_error_matches_a_continuous_drake_simulation():
    T = 0.1
    plant = _Rd3()
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    result = dsi.ComputeStableInverse(plant, ref, sample_period=T)
    assert result.sampled_data and result.zero_dynamics.num_unstable == 1  # the sampling zero
    assert result.window[0] < -1.0  # pre-actuation for a continuous minimum-phase plant
    # the continuous plant under the held u_d, from x_d(t_a), in a Drake simulation (the
    # continuous plant runs at negative times: no shift needed)
    diagram, loggers = MakeFeedforwardDiagram(plant, result, log_period=T / 8)
    t_a, t_b = result.window
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b,
                          initial_state=result.x_d.value(t_a).ravel(), accuracy=1e-12,
                          max_step=T / 8)
    times, y = result.HeldInputResponse(points_per_sample=8)
    on_log = np.searchsorted(times, log.times - 1e-12)
    assert np.max(np.abs(times[on_log] - log.times)) <= 1e-9
    assert np.max(np.abs(y[:, on_log] - log.data["y"])) <= 1e-8  # exact response = Drake's
    err = np.abs(log.data["y"] - ref.value(log.times))
    at_samples = np.abs(log.times / T - np.round(log.times / T)) < 1e-6
    assert np.max(err[:, at_samples]) <= 1e-8
    assert 1e-5 < np.max(err[:, ~at_samples]) <= result.intersample_error[0] + 1e-8
    # the reported intersample error is the maximum over its 16 points per period
    times16, y16 = result.HeldInputResponse(points_per_sample=16)
    between = np.ones(times16.size, bool)
    between[::16] = False
    assert result.intersample_error[0] == pytest.approx(
        np.max(np.abs(y16 - ref.value(times16))[:, between]), rel=1e-9)


def test_converges_to_the_continuous_inverse_as_the_period_shrinks():
    # relative degree 1: no sampling zeros. The held u[k] approximates u_c(t_k + T/2) and
    # x[k] approximates x_c(t_k) to second order in T (midpoint rule on each period)
    plant = _NmpRd1()
    ref = SmoothPolynomial(0.0, 1.0, [0.0], [1.0], smoothness=3)
    cont = dsi.ComputeStableInverse(plant, ref, time_step=1e-3)
    errs = []
    for T in (0.04, 0.02, 0.01):
        d = dsi.ComputeStableInverse(plant, ref, sample_period=T)
        t = d.times
        mask = (t >= cont.window[0]) & (t + T <= cont.window[1])
        eu = np.max(np.abs(d.u_samples[:, mask] - cont.u_d.vector_values(t[mask] + T / 2)))
        ex = np.max(np.abs(d.x_samples[:, mask] - cont.x_d.vector_values(t[mask])))
        errs.append((eu, ex, d.intersample_error[0]))
    errs = np.array(errs)
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all((orders > 1.8) & (orders < 2.2)), orders
    assert errs[-1, 0] < 1e-3 * np.max(np.abs(cont.u_samples))


def test_unit_circle_zeros_raise_not_hyperbolic():
    double_integrator = LinearSystem(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                                     np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    with pytest.raises(dsi.NotHyperbolicError, match=r"unit circle.*z = -1 is the sampling "
                                                     r"zero of a relative-degree-2") as err:
        dsi.ComputeStableInverse(double_integrator, ref, sample_period=0.1)
    assert np.allclose(err.value.eigenvalues, [-1.0])
    # zeros exp(+-j pi/3) on the unit circle, no sampling zero
    plant = _Tf([1.0, -1.0, 1.0], np.poly([0.5, 0.4, 0.3]), T=0.1)
    with pytest.raises(dsi.NotHyperbolicError, match="unit circle") as err:
        dsi.ComputeStableInverse(plant, ref)
    assert "-1 is the sampling" not in str(err.value)
    assert np.allclose(np.abs(err.value.eigenvalues), 1.0)


def test_relative_degree_errors():
    A = np.diag([0.5, 0.3])
    unreachable = LinearSystem(A, np.array([[1.0], [0.0]]), np.array([[0.0, 1.0]]),
                               np.zeros((1, 1)), 0.1)
    with pytest.raises(dsi.RelativeDegreeError, match="relative degree is not defined"):
        dsi.ComputeStableInverse(unreachable, Cycloidal(0.0, 1.0, [0.0], [1.0]))


def test_feedthrough_affine_and_mimo_plants_are_exact():
    ref1 = Cycloidal(0.0, 1.0, [0.0], [1.0])
    # relative degree 0 (D != 0): u[k] = D^-1 (y_d[k] - C x[k]), zero dynamics the whole state
    A = np.array([[0.5, 0.2], [-0.3, 0.4]])
    B = np.array([[1.0], [0.5]])
    C = np.array([[1.0, -2.0]])
    D = np.array([[0.4]])
    result = dsi.ComputeStableInverse(LinearSystem(A, B, C, D, 0.1), ref1)
    assert result.zero_dynamics.relative_degree == (0,)
    _, Y = Recursion(A, B, C, D, result.x_samples[:, 0], result.u_samples)
    assert np.max(np.abs(Y - result.y_samples)) <= 1e-12
    # an affine discrete plant at an operating point: the full input is returned
    f0 = np.array([0.5, 0.8])
    aff = AffineSystem(A, B, f0, C, np.zeros((1, 1)), np.array([0.1]), 0.1)
    ctx = aff.CreateDefaultContext()
    u0 = 2.0
    x0 = np.linalg.solve(np.eye(2) - A, B[:, 0] * u0 + f0)
    ctx.SetDiscreteState(x0)
    aff.get_input_port().FixValue(ctx, [u0])
    y0 = (C @ x0 + 0.1).item()
    ref = Cycloidal(0.0, 1.0, [y0], [y0 + 1.0])
    result = dsi.ComputeStableInverse(aff, ref, context=ctx)
    assert result.u_samples[0, 0] == pytest.approx(u0, abs=1e-7)
    X = np.empty_like(result.x_samples)
    X[:, 0] = result.x_samples[:, 0]
    for k in range(X.shape[1] - 1):
        X[:, k + 1] = A @ X[:, k] + B @ result.u_samples[:, k] + f0
    assert np.max(np.abs(C @ X + 0.1 - result.y_samples)) <= 1e-11
    # MIMO with vector relative degree (1, 2), simulated in Drake
    rng = np.random.default_rng(11)
    A, B, C, _ = RandomDiscreteLti(rng, [1, 2], [3, 3], [1, 1])
    plant = LinearSystem(A, B, C, np.zeros((2, 2)), 0.1)
    ref2 = Cycloidal(0.0, 1.0, [0.0, 0.0], [1.0, -0.5])
    result = dsi.ComputeStableInverse(plant, ref2).Shifted()
    assert result.zero_dynamics.relative_degree == (1, 2)
    diagram, loggers = MakeFeedforwardDiagram(plant, result, log_period=0.1)
    t_a, t_b = result.window
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b,
                          initial_state=result.x_d.value(t_a).ravel())
    assert np.max(np.abs(log.data["y"] - result.reference.value(log.times))) <= 1e-10


def test_diagram_of_discrete_systems_is_inverted_on_its_recursion():
    A1, B1, C1 = np.array([[0.5, 1.0], [0.0, 0.2]]), np.array([[0.0], [1.0]]), np.array([[1.0, -3.0]])
    A2, B2, C2 = np.array([[0.3]]), np.array([[1.0]]), np.array([[1.0]])
    builder = DiagramBuilder()
    s1 = builder.AddSystem(LinearSystem(A1, B1, C1, np.zeros((1, 1)), 0.1))
    s2 = builder.AddSystem(LinearSystem(A2, B2, C2, np.zeros((1, 1)), 0.1))
    builder.Connect(s1.get_output_port(), s2.get_input_port())
    builder.ExportInput(s1.get_input_port(), "u")
    builder.ExportOutput(s2.get_output_port(), "y")
    diagram = builder.Build()
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    result = dsi.ComputeStableInverse(diagram, ref)  # auto: Newton on the recursion
    assert result.method == "newton"
    A = np.block([[A1, np.zeros((2, 1))], [B2 @ C1, A2]])
    B = np.vstack([B1, np.zeros((1, 1))])
    C = np.hstack([np.zeros((1, 2)), C2])
    assembled = LinearSystem(A, B, C, np.zeros((1, 1)), 0.1)
    linear = dsi.ComputeStableInverse(assembled, ref, window=result.window)
    assert np.max(np.abs(result.u_samples - linear.u_samples)) <= 1e-10
    shifted = result.Shifted()
    dgm, loggers = MakeFeedforwardDiagram(diagram, shifted, log_period=0.1)
    t_a, t_b = shifted.window
    log = SimulateDiagram(dgm, loggers, start_time=t_a, end_time=t_b,
                          initial_state=shifted.x_d.value(t_a).ravel())  # two state groups
    assert np.max(np.abs(log.data["y"] - shifted.reference.value(log.times))) <= 1e-10


def test_simulate_held_input_is_the_exact_flow():
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    U = np.array([[1.0, -0.5, 0.25]])
    times, x, y = SimulateHeldInput(A, B, C, np.zeros((1, 1)), 0.2, [0.1, 0.0], U,
                                    t_start=1.0, points_per_sample=4)
    assert times.size == 13 and times[0] == 1.0 and times[-1] == pytest.approx(1.6)
    sol = scipy.integrate.solve_ivp(
        lambda t, s: A @ s + B[:, 0] * U[0, min(int((t - 1.0) / 0.2), 2)], (1.0, 1.6),
        [0.1, 0.0], t_eval=times, rtol=1e-12, atol=1e-13, max_step=0.01, method="DOP853")
    assert np.max(np.abs(sol.y - x)) <= 1e-9
    assert np.allclose(y, C @ x)
    with pytest.raises(ValueError, match="points_per_sample"):
        SimulateHeldInput(A, B, C, np.zeros((1, 1)), 0.2, [0.0, 0.0], U, points_per_sample=0)


def test_bad_input_raises_value_errors_naming_the_problem():
    disc = DiscreteTimeApproximation(_NmpRd1(), 0.1)
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    with pytest.raises(ValueError, match="y_d has 2 components"):
        dsi.ComputeStableInverse(disc, Cycloidal(0.0, 1.0, [0.0, 0.0], [1.0, 1.0]))
    with pytest.raises(ValueError, match="time_step does not apply"):
        dsi.ComputeStableInverse(disc, ref, time_step=0.01)
    with pytest.raises(ValueError, match=r"unknown options.*\['taylor_degree'\]"):
        dsi.ComputeStableInverse(disc, ref, taylor_degree=3)
    with pytest.raises(ValueError, match="not a discrete-time method"):
        dsi.ComputeStableInverse(disc, ref, method="sweep")
    with pytest.raises(ValueError, match="sample_period=0.2 s differs"):
        dsi.ComputeStableInverse(disc, ref, sample_period=0.2)
    for bad in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="sample_period must be positive"):
            dsi.ComputeStableInverse(_NmpRd1(), ref, sample_period=bad)
    for bad in (0.0, 1.0, 2.0):
        with pytest.raises(ValueError, match="tolerance must be in"):
            dsi.ComputeStableInverse(disc, ref, tolerance=bad)
    with pytest.raises(ValueError, match="intersample_points"):
        dsi.ComputeStableInverse(_NmpRd1(), ref, sample_period=0.1, intersample_points=0)
    ctx = disc.CreateDefaultContext()
    ctx.SetDiscreteState([1.0, 0.0])
    with pytest.raises(ValueError, match="not an equilibrium"):
        dsi.ComputeStableInverse(disc, ref, context=ctx)
    ctx.SetDiscreteState([np.nan, 0.0])
    with pytest.raises(ValueError, match="non-finite"):
        dsi.ComputeStableInverse(disc, ref, context=ctx)
    with pytest.raises(ValueError, match="y_d starts at"):
        dsi.ComputeStableInverse(disc, Cycloidal(0.0, 1.0, [0.5], [1.0]))
    with pytest.raises(ValueError, match="must contain the samples of the move"):
        dsi.ComputeStableInverse(disc, ref, window=(0.5, 5.0))
    with pytest.raises(ValueError, match="window must be finite"):
        dsi.ComputeStableInverse(disc, ref, window=(-np.inf, 5.0))
    with pytest.raises(ValueError, match="a pair"):
        dsi.ComputeStableInverse(disc, ref, window=3.0)
    # a nonlinear continuous plant with sample_period: the alternatives are named
    with pytest.raises(ValueError, match=r"method='linear'.*DiscreteTimeApproximation"):
        dsi.ComputeStableInverse(TipPendulum(), ref, sample_period=0.1)
    with pytest.raises(ValueError, match="own recursion"):
        dsi.ComputeStableInverse(_NmpRd1(), ref, sample_period=0.1, method="newton")
    with pytest.raises(ValueError, match="a discrete-time plant has only its samples"):
        dsi.ComputeStableInverse(disc, ref).HeldInputResponse()
    # the inverse of the linearization of the nonlinear plant, sampled
    lin = dsi.ComputeStableInverse(TipPendulum(), ref, sample_period=0.1, method="linear")
    assert lin.sampled_data and lin.method == "linear"
    Phi, Gamma = DiscretizeZeroOrderHold([[0.0, 1.0], [-1.0, -0.5]], [[0.0], [1.0]], 0.1)
    expected = InvariantZeros(Phi, Gamma, [[1.0, -0.5]], num_zeros=1)  # the hand linearization
    assert np.allclose(lin.zero_dynamics.eigenvalues, expected, rtol=1e-10)
    assert abs(expected[0] - np.exp(0.2)) < 2 * 0.1**3  # exp(2 T) + O(T^3), from s = 2
