"""References from Drake trajectories and data (drake_stableinv.trajectories): derivatives of any
Trajectory or a clear refusal, breaks, jumps of y_d^(r) handled exactly with one-sided limits, jumps
below the relative degree a named error, and the smooth reference from samples."""

import numpy as np
import pytest
from pydrake.math import BsplineBasis
from pydrake.systems.primitives import LinearSystem
from pydrake.trajectories import BsplineTrajectory, FunctionHandleTrajectory, PiecewisePolynomial

import drake_stableinv as dsi
from drake_stableinv.trajectories import (
    CheckReferenceSmoothness,
    Cycloidal,
    SmoothReference,
    TrajectoryReference,
)
from tests.inversion.nonlinear_systems import MASS_REF
from tests.systems import TwoMassParams, TwoMassPlant

# the README's system: zero at s = +1 (no stable zeros: no post-actuation), relative degree 2
A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])
B = np.array([[0.0], [0.0], [1.0]])
C = np.array([[1.0, -1.0, 0.0]])
TS = np.linspace(0.0, 2.0, 9)
YS = Cycloidal(0.0, 2.0, [0.0], [1.0]).value(TS)


def Plant():
    return LinearSystem(A, B, C, np.zeros((1, 1)))


def LinearReplay(result):
    diagram, loggers = dsi.MakeFeedforwardDiagram(Plant(), result)
    t_a, t_b = result.window
    log = dsi.SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b + 1.0,
                              initial_state=result.x_d.value(t_a).ravel(), accuracy=1e-12)
    return float(np.max(dsi.MaxTrackingError(log.times, log.data["y"], result.reference)))


def test_a_jump_of_the_relative_degree_derivative_is_tracked_exactly():
    # C^1 splines of samples: y'' jumps at every knot (and at t0, tf), u_d jumps there
    shape = PiecewisePolynomial.CubicShapePreserving(TS, YS, True)
    r = dsi.ComputeStableInverse(Plant(), shape)
    d2 = TrajectoryReference(shape).Derivatives(np.array([0.5 - 1e-9, 0.5 + 1e-9]), 2)[2, 0]
    assert abs(d2[1] - d2[0]) > 0.1  # the jump is there
    assert LinearReplay(r) < 1e-9  # measured 8.6e-11 (5e-3 before the one-sided limits)
    # u_d takes both one-sided limits at a knot: beta^-1 (y''(t+-) - L x)
    nf = r.zero_dynamics.normal_form
    x = r.x_d.value(0.5)
    for t, y2 in ((0.5 - 1e-9, d2[0]), (0.5 + 1e-9, d2[1])):
        assert r.u_d.value(t)[0, 0] == pytest.approx(nf.Input(x, np.array([[y2]]))[0, 0],
                                                      abs=1e-6)


def test_a_jump_at_the_end_without_post_actuation_is_held_at_the_equilibrium():
    # C^2 spline with zero end slopes: y''(tf-) != 0, and the system has no stable zeros
    spline = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        TS, YS, np.zeros((1, 1)), np.zeros((1, 1)))
    r = dsi.ComputeStableInverse(Plant(), spline)
    assert r.window[1] > 2.0  # one step at rest after tf
    # the end equilibrium: x = A^-1 ... with y = 1 at rest: u = 6 x1, x1 = y (x2 = x3 = 0)
    assert r.u_d.value(r.window[1] + 1.0)[0, 0] == pytest.approx(6.0, abs=1e-9)
    assert LinearReplay(r) < 1e-9  # measured 1.5e-11 (5e-6 before)


def test_a_jump_below_the_relative_degree_is_a_named_error():
    zoh = PiecewisePolynomial.ZeroOrderHold(TS, YS)
    with pytest.raises(dsi.ReferenceSmoothnessError, match=r"y_d\^\(0\) jumps") as err:
        dsi.ComputeStableInverse(Plant(), zoh)
    assert err.value.order == 0 and err.value.time == pytest.approx(0.25)
    # a first-order hold padded flat: at rest at the ends, the slope jumps at the knots
    foh = PiecewisePolynomial.FirstOrderHold([0.0, 0.5, 1.5, 2.0], [[0.0, 0.0, 1.0, 1.0]])
    with pytest.raises(dsi.ReferenceSmoothnessError, match=r"y_d\^\(1\) jumps") as err:
        dsi.ComputeStableInverse(Plant(), foh)
    assert err.value.order == 1 and err.value.time == pytest.approx(0.5)
    with pytest.raises(dsi.ReferenceSmoothnessError) as err:  # also from the nonlinear methods
        dsi.ComputeStableInverse(TwoMassPlant(TwoMassParams(), True), foh, method="sweep")
    assert isinstance(err.value, ValueError) and err.value.order == 1
    # the same check, for a relative degree 3: the cubic spline's y'' jumps
    shape = TrajectoryReference(PiecewisePolynomial.CubicShapePreserving(TS, YS, True))
    CheckReferenceSmoothness(shape, 2)
    with pytest.raises(dsi.ReferenceSmoothnessError) as err:
        CheckReferenceSmoothness(shape, 3)
    assert err.value.order == 2 and err.value.time == pytest.approx(0.0)  # at t0: not at rest


def test_nonlinear_inverse_with_a_c1_reference_replays_exactly():
    shape = PiecewisePolynomial.CubicShapePreserving(np.linspace(0.0, 2.0, 9),
                                                     MASS_REF.value(np.linspace(0.0, 2.0, 9)),
                                                     True)
    from tests.inversion.nonlinear_systems import Replay

    errors = []
    for h in (0.01, 0.005):
        r = dsi.ComputeStableInverse(TwoMassPlant(TwoMassParams(), True), shape, method="sweep",
                                     time_step=h)
        errors.append(Replay(TwoMassPlant(TwoMassParams(), True), r))
    assert errors[1] < 1e-8  # measured 1.0e-9
    # the error is Hermite-Simpson's O(h^4), not an O(h) or O(1) error at the knots
    assert errors[0] / errors[1] > 8.0  # measured 30


def test_function_handle_trajectories():
    f = FunctionHandleTrajectory(lambda t: np.array([[t]]), 1, 1, 0.0, 1.0)
    with pytest.raises(ValueError, match="without derivatives"):  # never Drake's abort
        dsi.ComputeStableInverse(Plant(), f)
    move = Cycloidal(0.0, 2.0, [0.0], [1.0])
    g = FunctionHandleTrajectory(lambda t: move.value(t).reshape(1, 1), 1, 1, 0.0, 2.0)
    g.set_derivative(lambda t, k: move.Derivatives(np.array([t]), k)[k].reshape(1, 1))
    a = dsi.ComputeStableInverse(Plant(), g, time_step=1e-2, taylor_degree=5)
    b = dsi.ComputeStableInverse(Plant(), move, time_step=1e-2, taylor_degree=5)
    assert np.abs(a.u_samples - b.u_samples).max() < 1e-12


def test_bspline_breaks_are_its_knots():
    basis = BsplineBasis(4, 8)  # cubic, 8 control points: clamped uniform knots on [0, 1]
    traj = BsplineTrajectory(basis, [np.array([[v]]) for v in (0, 0, 0, 0.3, 0.7, 1, 1, 1)])
    ref = TrajectoryReference(traj)
    assert np.allclose(ref.breaks(), np.unique(basis.knots()))
    d = ref.Derivatives(np.linspace(0.05, 0.95, 5), 2)
    h = 1e-6
    fd = (ref.Derivatives(np.linspace(0.05, 0.95, 5) + h, 0)[0]
          - ref.Derivatives(np.linspace(0.05, 0.95, 5) - h, 0)[0]) / (2 * h)
    assert np.allclose(fd, d[1], atol=1e-6)


def test_smooth_reference_from_samples():
    t = np.array([0.0, 0.4, 1.1, 1.5, 2.0])
    y = np.array([[0.0, 0.3, 0.2, 0.9, 1.0], [1.0, 1.0, 0.5, 0.0, 0.0]])
    for order in (1, 2, 4):
        ref = SmoothReference(t, y, order=order)
        k = ref.degree
        assert k == max(3, 2 * order - 1) and k % 2 == 1
        np.testing.assert_allclose(ref.value(t), y, atol=1e-12)  # interpolates
        ends = ref.Derivatives(np.array([0.0, 2.0 - 1e-12]), (k - 1) // 2)
        assert np.abs(ends[1:]).max() < 1e-9  # at rest at both ends
        knots = t[1:-1]
        jumps = ref.Derivatives(knots + 1e-9, k - 1) - ref.Derivatives(knots - 1e-9, k - 1)
        scale = np.abs(ref.Derivatives(np.linspace(0.0, 2.0, 101), k - 1)).max(axis=(1, 2))
        assert np.all(np.abs(jumps).max(axis=(1, 2)) < 1e-6 * (1.0 + scale))  # C^(k-1)
        CheckReferenceSmoothness(ref, order)  # ready for relative degree `order`
        assert np.allclose(ref.Derivatives(np.array([-1.0, 3.0]), 1)[0], y[:, [0, -1]])
    with pytest.raises(ValueError, match="odd"):
        SmoothReference(t, y, order=2, degree=4)
    with pytest.raises(ValueError, match="increasing"):
        SmoothReference(t[::-1], y, order=2)
    with pytest.raises(ValueError, match="N = 5"):
        SmoothReference(t, y[:, :3], order=2)
    # a smooth reference of the samples is inverted exactly by the linear and nonlinear methods
    smooth = SmoothReference(TS, YS, order=2)
    assert LinearReplay(dsi.ComputeStableInverse(Plant(), smooth)) < 1e-9


def test_derivatives_are_the_rests_and_the_move_at_every_time():
    """``Reference.Derivatives``: the rest values before ``t0`` and from ``tf`` on, the move's
    derivatives inside, for times all inside, all outside, mixed and unsorted, none; the move
    gets a copy of the times (what it does with them never reaches the caller); and the
    cycloid's shape is its closed form at every order."""
    from drake_stableinv.trajectories import Cycloidal

    seen = []

    class Probe(Cycloidal):
        def _inner_derivatives(self, t, order):
            seen.append(t)
            out = super()._inner_derivatives(t, order)
            t[...] = np.nan  # a move that scribbles on its argument
            return out

    ref = Probe(0.5, 2.0, [0.1, -1.0], [0.6, 2.0])
    plain = Cycloidal(0.5, 2.0, [0.1, -1.0], [0.6, 2.0])
    T, w = 1.5, 2.0 * np.pi
    for times in (np.linspace(0.5, 1.99, 7), np.array([-1.0, 0.0]), np.array([2.0, 3.0]),
                  np.array([3.0, 0.7, -1.0, 2.0, 1.2, 0.5]), np.zeros(0), np.float64(1.1)):
        t = np.atleast_1d(np.array(times, dtype=float))
        kept = t.copy()
        got = ref.Derivatives(t, 4)
        assert np.array_equal(t, kept)  # the caller's times untouched
        assert got.shape == (5, 2, t.size)
        for j, tj in enumerate(kept):
            if tj < 0.5 or tj >= 2.0:
                want = np.zeros((5, 2))
                want[0] = [0.1, -1.0] if tj < 0.5 else [0.6, 2.0]
            else:
                tau = (tj - 0.5) / T
                s = [tau - np.sin(w * tau) / w, (1.0 - np.cos(w * tau)) / T]
                s += [-(w ** (k - 1)) * np.sin(w * tau + k * np.pi / 2.0) / T**k
                      for k in range(2, 5)]
                want = np.outer(s, [0.5, 3.0])
                want[0] += [0.1, -1.0]
            np.testing.assert_allclose(got[:, :, j], want, rtol=1e-13, atol=1e-13)
        assert np.array_equal(plain.Derivatives(kept, 4), got)
    assert seen and all(s.flags.writeable for s in seen)
    assert all(s.size for s in seen)  # no times inside: the move is not asked (as before)


def test_smoothness_check_finds_inner_breaks_in_any_form():
    """A break inside the move is checked however ``breaks()`` gives it (a nested list, with
    NaN, repeats and times outside the move among them); without one the check passes."""
    from drake_stableinv.exceptions import ReferenceSmoothnessError
    from drake_stableinv.trajectories import CheckReferenceSmoothness, Cycloidal

    class Kinked(Cycloidal):  # the cycloid with its slope doubled after t = 1.2
        listed = [[0.0], [1.2], [2.0], [float("nan")], [-5.0], [1.2]]

        def breaks(self):
            return self.listed

        def _inner_derivatives(self, t, order):
            out = super()._inner_derivatives(t, order)
            late = t >= 1.2
            out[1:, :, late] *= 2.0
            return out

    ref = Kinked(0.0, 2.0, [0.0], [1.0])
    with pytest.raises(ReferenceSmoothnessError, match="jumps by") as err:
        CheckReferenceSmoothness(ref, 2)
    assert err.value.time == pytest.approx(1.2) and err.value.order == 1
    Kinked.listed = [[0.0], [2.0], [float("nan")], [-5.0], [7.0]]  # none inside: not looked at
    CheckReferenceSmoothness(ref, 2)
