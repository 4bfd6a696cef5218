"""Nonlinear stable inversion (issue 3): the "min_energy" (Sec. 3.2) and "sweep" (Appendix A)
methods end to end on the benchmark systems of :mod:`tests.inversion.nonlinear_systems`.
"""

import dataclasses

import numpy as np
import pytest

import drake_stableinv as dsi
from drake_stableinv.inversion.nonlinear import ScaledReference
from drake_stableinv.trajectories import Cycloidal, Quintic
from tests.inversion.nonlinear_systems import (
    CART_REF,
    MASS_REF,
    CartPoleGain,
    Grid,
    PredictedError,
    RelDiff,
    Replay,
)
from tests.systems import CartPole, CartPoleParams, Pendulum_, TwoMassParams, TwoMassPlant


@pytest.fixture(scope="module")
def cart_pole():
    plant = CartPole(CartPoleParams(), True)
    K = CartPoleGain(plant)
    result = dsi.ComputeStableInverse(plant, CART_REF, method="min_energy", feedback=K,
                                      time_step=2e-3)
    return plant, K, result


@pytest.fixture(scope="module")
def two_mass():
    plant = TwoMassPlant(TwoMassParams(), True)
    sweep = dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", time_step=4e-3)
    min_energy = dsi.ComputeStableInverse(plant, MASS_REF, method="min_energy", time_step=4e-3)
    return plant, sweep, min_energy


# ------------------------------------------------------------------------------------------
# tests
# ------------------------------------------------------------------------------------------


def test_min_energy_cart_pole_converges_decays_and_replays_through_stabilized_plant(cart_pole):
    plant, K, r = cart_pole
    assert r.method == "min_energy" and r.info["reference_dynamics"] == "system"
    assert r.info["fast_path"] == "hooks"
    assert 3 <= r.iterations <= 5, r.history
    assert PredictedError(r.history) < 1e-8 and r.history[2] < 5e-4
    assert r.info["feedback"]["kind"] == "gain"
    # Bounded, and at rest (to the tolerance) at both window ends: x_d -> 0, u_d -> 0.
    assert np.all(np.isfinite(r.u_samples)) and np.abs(r.u_samples).max() < 10.0
    scale_x = np.abs(r.x_samples).max(axis=1)
    assert np.all(np.abs(r.x_samples[:, 0]) <= 1e-7 * scale_x)
    assert np.abs(r.x_samples[1:, -1]).max() <= 1e-7 * scale_x.max()  # theta, velocities
    assert abs(r.x_samples[0, -1] - 1.0) < 1e-7  # the cart ends at y = 1
    assert np.abs(r.u_samples[:, [0, -1]]).max() <= 1e-7 * np.abs(r.u_samples).max()
    assert max(r.info["decay"]) <= 1e-8
    # The pendulum leans up to ~0.2 rad: a real nonlinear move.
    assert 0.15 < np.abs(r.x_samples[1]).max() < 0.3
    # Pre-actuation: the input starts well before t0 (non-minimum phase).
    assert r.Metrics().preactuation_s[0] > 0.25
    # Replay through the pre-stabilized plant (open loop it is unstable).
    assert Replay(CartPole(CartPoleParams()), r, gain=K) < 1e-6
    assert r.residual < 1e-9


def test_prestabilization_changes_only_the_boundary_layers(cart_pole):
    plant, K, r_fb = cart_pole
    r = dsi.ComputeStableInverse(plant, CART_REF, method="min_energy", time_step=2e-3)
    assert r.info["nu_d"] is None and r.info["feedback"] is None
    assert RelDiff(r, r_fb, Grid(r, r_fb)) < 1e-8
    # u_d = nu_d + gamma(x_d) with gamma(x) = -K x
    t = Grid(r_fb, num=501)
    u = r_fb.info["nu_d"].vector_values(t) - K @ r_fb.x_d.vector_values(t)
    assert np.abs(u - r_fb.u_d.vector_values(t)).max() < 1e-9


def test_sweep_and_min_energy_agree_on_mechanical_benchmark(two_mass):
    plant, sweep, min_energy = two_mass
    assert sweep.info["reference_dynamics"] == "mechanical"
    assert min_energy.info["reference_dynamics"] == "system"  # an independent construction
    assert sweep.window == pytest.approx(min_energy.window, abs=1e-9)
    assert min_energy.info["solve_window"][0] < min_energy.window[0] - 1.0
    assert RelDiff(sweep, min_energy, Grid(sweep, min_energy)) < 1e-6
    t = Grid(sweep, min_energy, num=401)
    x_s, x_m = sweep.x_d.vector_values(t), min_energy.x_d.vector_values(t)
    assert np.abs(x_s - x_m).max() < 1e-6 * np.abs(x_s).max()
    # the move is nonlinear: the inverse differs from the linear one by ~15 %
    lin = dsi.ComputeStableInverse(plant, MASS_REF, method="linear")
    assert RelDiff(sweep, lin, Grid(sweep, lin)) > 0.05
    assert Replay(TwoMassPlant(TwoMassParams(), False), sweep) < 1e-6
    assert Replay(TwoMassPlant(TwoMassParams(), False), min_energy) < 1e-6


@pytest.mark.parametrize("method", ["sweep", "min_energy"])
def test_small_amplitude_equals_linear_inverse(method):
    plant = TwoMassPlant(TwoMassParams(), True)
    ref = Cycloidal(0.0, 2.0, [0.0], [1e-4])
    r = dsi.ComputeStableInverse(plant, ref, method=method, time_step=4e-3)
    lin = dsi.ComputeStableInverse(plant, ref, method="linear")
    assert r.window[0] == pytest.approx(lin.window[0], abs=1e-6)
    assert RelDiff(r, lin, Grid(r, lin)) < 1e-4
    assert r.iterations <= 3


def test_iteration_counts_and_quadratic_convergence(two_mass):
    """The thesis needed 3-4 iterations for a relative change of 5e-4; Newton on the exact
    residual needs 3 to get there and converges quadratically to 1e-8."""
    _, sweep, min_energy = two_mass
    for r in (sweep, min_energy):
        h = r.history
        assert r.iterations == len(h) == 4, h
        assert h[1] > 5e-4 > h[2]
        assert PredictedError(h) < 1e-8
        assert h[2] < 10 * h[1] ** 2 and h[3] < 10 * h[2] ** 2  # quadratic
        assert r.info["defect_history"][-1] < 1e-12


@pytest.mark.parametrize("method", ["sweep", "min_energy"])
def test_loss_of_relative_degree_raises_named_error(method):
    """beta = (m2 + 2 mu) / det M vanishes at y = m2 / (2 kappa) = 2: a move to 2.5 crosses it."""
    plant = TwoMassPlant(TwoMassParams(), True)
    ref = Cycloidal(0.0, 2.0, [0.0], [2.5])
    with pytest.raises(dsi.RelativeDegreeError, match=r"t = 1\.3\d* s.*relative degree") as err:
        dsi.ComputeStableInverse(plant, ref, method=method, time_step=4e-3)
    t_sing = ref.t0 + 2.0 * 0.6635  # y_d(t) = 2
    assert err.value.time == pytest.approx(t_sing, abs=0.01)
    q = err.value.state[:2]
    assert q[0] - 2.0 * q[1] == pytest.approx(2.0, abs=0.01)
    # below the singular output the same move converges
    r = dsi.ComputeStableInverse(plant, ScaledReference(ref, 1.9 / 2.5), method=method,
                                 time_step=4e-3)
    assert 0.01 < r.info["min_decoupling_ratio"] < 0.1


def test_drift_at_operating_point_full_input_from_context():
    """A constant load G on mass 1 is balanced by u = G at the start: u_d is the full input,
    u_d(t_b) = G - k1 yf at the end equilibrium."""
    p = TwoMassParams(G=3.0)
    plant = TwoMassPlant(p, True)
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, [3.0])
    results = []
    for method in ("sweep", "min_energy"):
        r = dsi.ComputeStableInverse(plant, MASS_REF, context=ctx, method=method, time_step=4e-3)
        assert r.u_samples[0, 0] == pytest.approx(3.0, abs=1e-6)
        assert r.u_samples[0, -1] == pytest.approx(3.0 - p.k1 * 1.0, abs=1e-6)
        assert r.info["end_equilibrium"]["u"] == pytest.approx([1.0], abs=1e-12)
        results.append(r)
    assert RelDiff(*results, Grid(*results)) < 1e-6
    assert Replay(TwoMassPlant(p, False), results[0]) < 1e-6
    with pytest.raises(ValueError, match="not an equilibrium"):
        dsi.ComputeStableInverse(plant, MASS_REF, method="sweep")  # default context: u = 0


def test_continuation_for_a_hard_move():
    """An 8 m move of the cart-pole in 0.8 s (the pendulum leans 72 deg): Newton from the
    initial guess fails; four steps in the amplitude succeed."""
    plant = CartPole(CartPoleParams(), True)
    ref = Cycloidal(0.0, 0.8, [0.0], [8.0])
    with pytest.raises(dsi.ConvergenceError) as err:
        dsi.ComputeStableInverse(plant, ref, method="min_energy", time_step=4e-3,
                                 continuation=None, max_iterations=8)
    assert err.value.time is not None and err.value.state.shape == (4,)
    r = dsi.ComputeStableInverse(plant, ref, method="min_energy", time_step=4e-3,
                                 continuation="auto", max_iterations=8)
    assert r.info["continuation_steps"] == 4
    assert len(r.info["iterations_per_step"]) == 4 and r.iterations == sum(
        r.info["iterations_per_step"])
    assert np.abs(r.x_samples[1]).max() > 1.2
    r4 = dsi.ComputeStableInverse(plant, ref, method="min_energy", time_step=4e-3, continuation=4)
    assert np.abs(r.u_samples - r4.u_samples).max() < 1e-7 * np.abs(r.u_samples).max()


@pytest.mark.parametrize("method", ["sweep", "min_energy"])
def test_warm_start_from_another_duration_converges_faster_to_the_same_inverse(two_mass, method):
    """Continuation in the duration: the inverse of the 2.1 s move, time-scaled onto the 2 s move,
    as the Newton starting iterate, converges in fewer iterations than the cold start (smoothstep
    blend of the equilibria) to the same inverse."""
    plant, sweep, min_energy = two_mass
    cold = sweep if method == "sweep" else min_energy
    longer = dsi.ComputeStableInverse(plant, Cycloidal(0.0, 2.1, [0.0], [1.0]), method=method,
                                      time_step=4e-3)
    warm = dsi.ComputeStableInverse(plant, MASS_REF, method=method, time_step=4e-3,
                                    initial_guess=longer)
    assert warm.info["initial_guess"] == [0.0, 2.1] and cold.info["initial_guess"] is None
    assert warm.info["continuation_steps"] == 1
    assert warm.iterations < cold.iterations, (warm.history, cold.history)
    assert warm.history[0] < 0.1 * cold.history[0]  # the first step is already small
    np.testing.assert_array_equal(warm.times, cold.times)
    assert np.abs(warm.u_samples - cold.u_samples).max() < 1e-8 * np.abs(cold.u_samples).max()
    assert np.abs(warm.x_samples - cold.x_samples).max() < 1e-8 * np.abs(cold.x_samples).max()


def test_warm_start_rescues_the_hard_move_without_amplitude_continuation():
    """The 8 m cart-pole move in 0.8 s fails from the cold guess without continuation; from the
    inverse of the same move in 1.2 s (time-scaled) it converges in one step."""
    plant = CartPole(CartPoleParams(), True)
    ref = Cycloidal(0.0, 0.8, [0.0], [8.0])
    slower = dsi.ComputeStableInverse(plant, Cycloidal(0.0, 1.2, [0.0], [8.0]),
                                      method="min_energy", time_step=4e-3)
    r = dsi.ComputeStableInverse(plant, ref, method="min_energy", time_step=4e-3,
                                 max_iterations=8, initial_guess=slower)
    r4 = dsi.ComputeStableInverse(plant, ref, method="min_energy", time_step=4e-3, continuation=4)
    assert r.info["continuation_steps"] == 1 and r.iterations <= 8
    assert np.abs(r.u_samples - r4.u_samples).max() < 1e-7 * np.abs(r4.u_samples).max()


def test_initial_guess_errors(two_mass):
    plant, sweep, _ = two_mass
    with pytest.raises(ValueError, match="initial_guess must be a StableInverseResult"):
        dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", initial_guess=sweep.x_samples)
    bad = dataclasses.replace(sweep, x_samples=sweep.x_samples[:2])
    with pytest.raises(ValueError, match="initial_guess has x_samples of shape"):
        dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", initial_guess=bad)
    bad = dataclasses.replace(sweep, times=sweep.times[::-1].copy())
    with pytest.raises(ValueError, match="initial_guess has non-finite"):
        dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", initial_guess=bad)


def test_quintic_and_multi_segment_references():
    """A quintic (C^2, different breaks) inverts to the same kind of result; replay holds."""
    plant = TwoMassPlant(TwoMassParams(), True)
    ref = Quintic(0.5, 2.0, [0.0], [0.7])
    r = dsi.ComputeStableInverse(plant, ref, method="sweep", time_step=4e-3)
    assert r.window[0] < 0.5 - 5.0 and r.window[1] > 2.0 + 5.0
    assert Replay(TwoMassPlant(TwoMassParams(), False), r) < 1e-6


def test_errors():
    plant = TwoMassPlant(TwoMassParams(), True)
    with pytest.raises(ValueError, match="unknown options"):
        dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", tolerence=1e-3)
    with pytest.raises(ValueError, match="feedback"):
        dsi.ComputeStableInverse(plant, MASS_REF, method="min_energy", feedback=np.ones((1, 3)))
    with pytest.raises(ValueError, match="solve_window"):
        dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", solve_window=(-20, 20))
    with pytest.raises(ValueError, match="continuation"):
        dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", continuation=0)
    with pytest.raises(dsi.PreviewWindowError) as err:
        dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", window=(-2.0, 4.0),
                                 time_step=1e-2)
    lo, hi = err.value.needed_window
    assert lo < -8.0 and hi > 7.0
    # a nonlinear output: the "system" construction (xi linear in x) does not apply
    cp = CartPole(CartPoleParams(sin_output=True), True)
    with pytest.raises(ValueError, match="linear in the state"):
        dsi.ComputeStableInverse(cp, Cycloidal(0.0, 1.5, [0.0], [1.0]), method="min_energy",
                                 time_step=1e-2, reference_dynamics="system")
    with pytest.raises(ValueError, match="MechanicalModel"):
        dsi.ComputeStableInverse(CartPole(CartPoleParams(), True), CART_REF, method="sweep",
                                 reference_dynamics="mechanical")


@pytest.mark.parametrize("method", ["sweep", "min_energy"])
def test_no_zero_dynamics_is_computed_torque(method):
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    r = dsi.ComputeStableInverse(Pendulum_[None](), ref, method=method, time_step=1e-2)
    assert r.iterations == 0 and r.window == (0.0, 1.0)
    t = np.linspace(0.0, 1.0, 101)
    Y = ref.Derivatives(t, 2)
    torque = Y[2, 0] + np.sin(Y[0, 0]) + 0.1 * Y[1, 0]
    assert np.abs(r.u_d.vector_values(t)[0] - torque).max() < 1e-6


def test_default_time_step_is_accurate():
    """The default step of the uniform grid, h = 0.1 / max(2 pi / (tf - t0), |eig|), gives u_d to
    1e-6 relative of an inverse on a four times finer grid, and is recorded."""
    plant = TwoMassPlant(TwoMassParams(), True)
    r = dsi.ComputeStableInverse(plant, MASS_REF, method="sweep", mesh="uniform")
    eig = np.abs(r.zero_dynamics.eigenvalues).max()
    speed = max(2.0 * np.pi / (MASS_REF.tf - MASS_REF.t0), eig)
    assert r.info["time_step"] == pytest.approx(0.1 / speed, rel=1e-12)
    fine = dsi.ComputeStableInverse(plant, MASS_REF, method="sweep",
                                    time_step=r.info["time_step"] / 4, window=r.window)
    t = Grid(r, fine)
    err = np.abs(r.u_d.vector_values(t) - fine.u_d.vector_values(t)).max()
    assert 1e-9 < err < 1e-6 * np.abs(fine.u_samples).max()
