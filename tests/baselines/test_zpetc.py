"""ZPETC (Tomizuka 1987), the comparator of discrete-time stable inversion (issue 19): exact for
a minimum-phase plant (and then equal to the stable inverse), zero phase error, the tracking error
of a non-minimum-phase plant equal to an independent computation, and the errors."""

import numpy as np
import pytest
import scipy.signal
from pydrake.systems.primitives import LinearSystem

import drake_stableinv as dsi
from drake_stableinv.baselines.zpetc import MakeZpetc, ZpetcInverse
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.discrete_systems import RandomDiscreteSiso, Recursion

REF = Cycloidal(0.0, 1.0, [0.0], [1.0])


def _Plant(seed, num_unstable, rel_degree=2, order=5):
    rng = np.random.default_rng(seed)
    A, B, C, zeros = RandomDiscreteSiso(rng, order, rel_degree, num_unstable)
    return LinearSystem(A, B, C, np.zeros((1, 1)), 0.1), (A, B, C), zeros


@pytest.mark.parametrize("seed", range(4))
def test_minimum_phase_plant_is_inverted_exactly_and_equals_the_stable_inverse(seed):
    plant, (A, B, C), zeros = _Plant(seed, num_unstable=0)
    zf = MakeZpetc(plant)
    assert zf.unacceptable_zeros.size == 0 and zf.preview == zf.delay == 2
    ours = dsi.ComputeStableInverse(plant, REF)
    assert ours.zero_dynamics.num_unstable == 0  # causal: ours starts r samples before the move
    z = ZpetcInverse(plant, REF, ours.window)
    _, Y = Recursion(A, B, C, np.zeros((1, 1)), z.x_start, z.u_samples)
    assert np.max(np.abs(Y - z.y_samples)) <= 1e-12
    assert np.max(np.abs(z.y_predicted - z.y_samples)) == 0.0  # the tracking filter is 1
    assert np.max(np.abs(z.u_samples - ours.u_samples)) <= 1e-10  # the same unique inverse


def _FrequencyResponse(A, B, C, omega):
    """``C (e^jw I - A)^-1 B`` by linear solves (not from the transfer-function factors)."""
    n = A.shape[0]
    return np.array([(C @ np.linalg.solve(np.exp(1j * w) * np.eye(n) - A, B))[0, 0]
                     for w in omega])


@pytest.mark.parametrize("seed", range(4))
def test_phase_error_is_zero(seed):
    plant, (A, B, C), zeros = _Plant(seed + 10, num_unstable=2, rel_degree=1)
    zf = MakeZpetc(plant)
    assert zf.unacceptable_zeros.size == 2
    omega = np.linspace(0.0, np.pi, 400)
    _, Z = scipy.signal.freqz(zf.numerator, zf.denominator, worN=omega)
    # plant x ZPETC x preview z^(d + s): real, non-negative, unit static gain
    total = _FrequencyResponse(A, B, C, omega) * Z * np.exp(1j * omega * zf.preview)
    assert np.max(np.abs(total.imag)) <= 1e-9 * np.max(np.abs(total))
    assert np.min(total.real) >= -1e-12
    assert total[0].real == pytest.approx(1.0, abs=1e-10)
    assert np.allclose(total.real, zf.TrackingResponse(omega), atol=1e-9)
    c = zf.TrackingFilter()
    assert np.allclose(c, c[::-1]) and np.sum(c) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(4))
def test_nonminimum_phase_error_matches_the_tracking_filter(seed):
    plant, (A, B, C), zeros = _Plant(seed + 20, num_unstable=1 + seed % 2)
    ours = dsi.ComputeStableInverse(plant, REF)
    z = ZpetcInverse(plant, REF, ours.window)
    _, Y = Recursion(A, B, C, np.zeros((1, 1)), z.x_start, z.u_samples)
    # simulated plant under ZPETC == the two-sided FIR B^u(z^-1) B^u(z) / B^u(1)^2 of y_d
    assert np.max(np.abs(Y - z.y_predicted)) <= 1e-11
    zpetc_error = np.max(np.abs(Y - z.y_samples))
    assert zpetc_error > 1e-4  # approximate tracking
    _, Y_ours = Recursion(A, B, C, np.zeros((1, 1)), ours.x_samples[:, 0], ours.u_samples)
    assert np.max(np.abs(Y_ours - ours.y_samples)) <= 1e-11  # exact tracking
    # an independent FIR: y(k) = sum_{i,l} b_i b_l y_d(k + l - i) / B^u(1)^2
    b = np.real(np.poly(z.filter.unacceptable_zeros))
    s = b.size - 1
    T = 0.1
    k = np.round(z.times / T).astype(int)
    fir = sum(b[i] * b[j] * REF.value((k + j - i) * T)[0] for i in range(s + 1)
              for j in range(s + 1)) / np.sum(b) ** 2
    assert np.max(np.abs(fir - z.y_predicted[0])) <= 1e-12


def test_relative_degree_3_sampling_zero_is_unacceptable():
    A, B, C, D = scipy.signal.tf2ss([6.0], [1.0, 6.0, 11.0, 6.0])
    zf = MakeZpetc(LinearSystem(A, B, C, D), sample_period=0.05)
    assert zf.delay == 1 and zf.preview == 2
    assert zf.unacceptable_zeros.real == pytest.approx([-3.4636], abs=1e-4)
    assert zf.acceptable_zeros.real == pytest.approx([-0.2485], abs=1e-4)
    # the paper's option to count a stable zero near -1 as unacceptable
    zf_r = MakeZpetc(LinearSystem(A, B, C, D), sample_period=0.05, acceptable_radius=0.2)
    assert zf_r.unacceptable_zeros.size == 2 and zf_r.preview == 3


def test_errors():
    mimo = LinearSystem(np.eye(2) * 0.5, np.eye(2), np.eye(2), np.zeros((2, 2)), 0.1)
    with pytest.raises(ValueError, match="single-input single-output"):
        MakeZpetc(mimo)
    at_one = LinearSystem(*scipy.signal.tf2ss([1.0, -1.0], np.poly([0.5, 0.2]))[:3],
                          np.zeros((1, 1)), 0.1)
    with pytest.raises(ValueError, match=r"B\^u\(1\) = 0"):
        MakeZpetc(at_one)
    plant, _, _ = _Plant(1, num_unstable=1)
    with pytest.raises(ValueError, match="acceptable_radius"):
        MakeZpetc(plant, acceptable_radius=0.0)
    with pytest.raises(ValueError, match="preview"):
        ZpetcInverse(plant, REF, (-0.1, 3.0))
    with pytest.raises(ValueError, match="needs more than preview"):
        MakeZpetc(plant).Feedforward(np.zeros(2))
