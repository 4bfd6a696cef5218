"""The error analysis of thesis Sec. 4.2 (drake_stableinv.studies.error_analysis): the tracking
error of Approach II against the truncation time T falls like exp(-beta T) with beta the slowest
unstable zero-dynamics rate (Theorem 6, (4.26)-(4.27)), and against a perturbation delta of u_d it
is proportional to delta (Theorem 7, (4.28)).  On a non-minimum-phase LTI plant with two unstable
real zeros (1.5 and 4 1/s: beta = 1.5), on the two-link arm (Ch. 6), and (slow) on the
flexible-joint robot (Ch. 5, beta = 6.117)."""

import numpy as np
import pytest
import scipy.signal

from drake_stableinv.chapters import ch5 as ch5
from drake_stableinv.chapters import ch6 as ch6
from drake_stableinv.control.approaches import MakeLinearPlant
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams
from drake_stableinv.robots.flexible_joint import FlexibleJointParams, FlexibleJointPlant, ThesisReference
from drake_stableinv.studies.error_analysis import (
    ErrorScan,
    FeedforwardPerturbationScan,
    FitExponentialRate,
    FitPowerLaw,
    TruncationErrorScan,
)
from drake_stableinv.trajectories import Cycloidal

ZEROS = (1.5, 4.0, -2.0)
POLES = (-1.0, -2.5, -1.0 + 2.0j, -1.0 - 2.0j, -3.0)


def LtiMatrices():
    num = np.real(np.poly(ZEROS))
    den = np.real(np.poly(POLES))
    num = num * den[-1] / num[-1]  # unit DC gain
    A, B, C, D = scipy.signal.tf2ss(num, den)
    assert np.allclose(D, 0)
    return A, B, C


@pytest.fixture(scope="module")
def lti():
    A, B, C = LtiMatrices()
    plant = MakeLinearPlant(A, B, C)  # Drake's LinearSystem with ports u, y, state
    K = scipy.signal.place_poles(A, B, [-2.0, -3.0, -4.0, -5.0, -6.0]).gain_matrix
    ref = Cycloidal(0.0, 2.0, [0.0], [1.0])
    ctx = plant.CreateDefaultContext()
    plant.GetInputPort("u").FixValue(ctx, [0.0])
    inverse = ComputeStableInverse(plant, ref, context=ctx, method="linear", tolerance=1e-12)
    return plant, K, inverse


def test_lti_zero_dynamics_and_window(lti):
    plant, K, inverse = lti
    zd = inverse.zero_dynamics
    np.testing.assert_allclose(np.sort(zd.eigenvalues.real), np.sort(ZEROS), atol=1e-8)
    assert zd.slowest_unstable_rate == pytest.approx(1.5, rel=1e-8)
    assert inverse.window[0] < -15.0  # ln(1e12) / 1.5 = 18.4 s of pre-actuation window


def test_truncation_error_decays_like_exp_minus_beta_T_lti(lti):
    plant, K, inverse = lti
    T = np.linspace(2.0, 8.0, 7)
    scan = TruncationErrorScan(plant, K, inverse, T, rest_state=np.zeros(5),
                               integrator="runge_kutta5", accuracy=1e-11, log_period=5e-3)
    assert isinstance(scan, ErrorScan)
    e = scan.max_error[:, 0]
    assert np.all(np.diff(e) < 0) and e[0] > 1e-2 and e[-1] < 1e-5
    assert scan.predicted_rate == pytest.approx(1.5)
    # measured slope against the predicted rate, within 20 % (measured: 1.50)
    assert scan.relative_deviation < 0.2, (scan.fitted_rate, scan.predicted_rate)
    assert scan.relative_deviation < 0.02  # in fact the other zero (4) is e^-5 below at T = 2


def test_feedforward_perturbation_error_is_proportional_lti(lti):
    plant, K, inverse = lti
    start = -3.0
    x0 = inverse.x_d.value(start).ravel()
    deltas = np.array([1e-4, 1e-3, 1e-2, 1e-1])
    scan = FeedforwardPerturbationScan(plant, K, inverse, deltas, lambda t: [np.sin(3.0 * t)],
                                       start_time=start, initial_state=x0,
                                       integrator="runge_kutta5", accuracy=1e-11, log_period=5e-3)
    assert scan.predicted_rate == 1.0
    assert scan.relative_deviation < 0.2, scan.fitted_rate  # measured: 1.000
    gains = scan.max_error[:, 0] / deltas
    assert np.ptp(gains) < 1e-3 * gains.mean()  # linear: the error bound scales with delta


@pytest.fixture(scope="module")
def two_link():
    arm = TwoLinkParams().ToArmParams()
    plant = FlexibleArm(arm)
    ref = ch6.DefaultReference()
    inverse = ComputeStableInverse(plant, ref, context=ch6.MakeStartContext(plant, ref.y0),
                                   method="sweep", tolerance=1e-8, output_port_index="y")
    return arm, plant, inverse, ch6.TwoLinkGains().PdGains(arm.num_positions)


def test_feedforward_perturbation_two_link(two_link):
    """Theorem 7 on the nonlinear arm: from x_d(start), error ~ delta (slope 1 within 20 %)."""
    arm, plant, inverse, gains = two_link
    start, end = 0.0, 4.0
    x0 = inverse.x_d.value(start).ravel()
    deltas = np.array([0.0, 3e-3, 1e-2, 3e-2])

    def p(t):
        return np.array([np.sin(2.0 * t), np.cos(3.0 * t)])

    scan = FeedforwardPerturbationScan(plant, gains, inverse, deltas[1:], p, start_time=start,
                                       initial_state=x0, end_time=end, accuracy=1e-6,
                                       output_port="y", log_period=5e-3)
    assert scan.relative_deviation < 0.2, scan.fitted_rate  # measured: 1.003
    exact = FeedforwardPerturbationScan(plant, gains, inverse, [1e-12], p, start_time=start,
                                        initial_state=x0, end_time=end, accuracy=1e-6,
                                        output_port="y", log_period=5e-3)
    # with u_hat_d -> u_d the error -> 0 (here: the inverse's and the integrator's accuracy)
    assert exact.max_error.max() < 1e-6 * scan.max_error.max() / deltas[1]
    assert scan.max_error.max() / deltas[-1] > 0.5  # rad per N m: the low PD gains


def test_truncation_error_two_link(two_link):
    """Unstable zeros 3.20 +- 5.07j (and 64.7): beta = 3.20; the complex pair modulates the
    error, the fit over several T still recovers beta within 20 %."""
    arm, plant, inverse, gains = two_link
    assert inverse.zero_dynamics.slowest_unstable_rate == pytest.approx(3.203, abs=2e-3)
    T = np.linspace(1.0, 3.0, 5)
    scan = TruncationErrorScan(plant, gains, inverse, T,
                               rest_state=ch6.RestState(arm, inverse.reference.y0),
                               end_time=4.0, accuracy=1e-6, output_port="y", log_period=5e-3)
    e = scan.max_error.max(axis=1)
    assert np.all(np.diff(e) < 0) and e[0] < 1e-3 and e[-1] < 3e-6
    # measured 2.91 against 3.20 (9 %)
    assert scan.relative_deviation < 0.2, (scan.fitted_rate, scan.predicted_rate)


@pytest.mark.slow
def test_truncation_error_flexible_joint():
    """beta = 6.117 (the pair 6.117 +- 29.84j of Table 5.2).  The thesis's move (5.34) shifted
    by 1 s, so that every start time t0 - T is >= 0 (Drake's implicit integrators require
    non-negative times)."""
    plant = FlexibleJointPlant(FlexibleJointParams())
    thesis = ThesisReference()
    ref = Cycloidal(thesis.t0 + 1.0, thesis.tf + 1.0, thesis.y0, thesis.yf)
    inverse = ComputeStableInverse(plant, ref, context=ch5.MakeStartContext(plant, 0.0),
                                   output_port_index="y", tolerance=1e-10)
    T = np.linspace(0.3, 1.5, 9)
    scan = TruncationErrorScan(plant, ch5.FlexibleJointGains().PdGains(), inverse, T,
                               rest_state=ch5.RestState(0.0), end_time=ref.tf + 0.5,
                               integrator="radau3", accuracy=1e-7, output_port="y")
    assert scan.predicted_rate == pytest.approx(6.117, abs=1e-3)
    assert scan.relative_deviation < 0.2, (scan.fitted_rate, scan.predicted_rate)


def test_fits():
    T = np.linspace(0, 3, 7)
    assert FitExponentialRate(T, 2.0 * np.exp(-1.7 * T)) == pytest.approx(1.7, rel=1e-12)
    d = np.logspace(-3, 0, 5)
    assert FitPowerLaw(d, 3.0 * d**1.25) == pytest.approx(1.25, rel=1e-12)
    with pytest.raises(ValueError):
        FitExponentialRate([1.0], [1.0])
    with pytest.raises(ValueError):
        FitPowerLaw([1.0, 2.0], [0.0, 1.0])
