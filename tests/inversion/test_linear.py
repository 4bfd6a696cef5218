"""The exact linear stable inverse (issue 2): replay, decay, FFT cross-check, minimum energy,
errors, and Drake integration."""

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LinearSystem, LogVectorOutput
from pydrake.trajectories import PiecewisePolynomial

import drake_stableinv as dsi
from drake_stableinv.simulation import MakeFeedforwardDiagram, MaxTrackingError, SimulateDiagram
from drake_stableinv.trajectories import Cycloidal, SmoothPolynomial
from tests.systems import RandomLti


@st.composite
def lti_cases(draw):
    """(A, B, C, zeros, relative degrees) with n <= 8, m in {1, 2}, r_i in 1..3, >= 1 unstable zero."""
    m = draw(st.sampled_from([1, 2]))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    if m == 1:
        r = draw(st.integers(1, 3))
        n = draw(st.integers(r + 1, 8))
        nu = draw(st.integers(1, n - r))
        return RandomLti(rng, 1, [r], [n], [nu]) + (seed,)
    r1 = draw(st.integers(1, 3))
    r2 = draw(st.integers(1, 3))
    n1 = draw(st.integers(r1 + 1, min(8 - r2 - 1, r1 + 3)))
    n2 = draw(st.integers(r2 + 1, 8 - n1))
    nu1 = draw(st.integers(1, n1 - r1))
    nu2 = draw(st.integers(0, n2 - r2))
    return RandomLti(rng, 2, [r1, r2], [n1, n2], [nu1, nu2]) + (seed,)


def _reference(rng, m, smoothness, t0=0.0):
    dur = rng.uniform(1.0, 3.0)
    y0 = np.zeros(m)
    yf = rng.uniform(-1.0, 1.0, m)
    yf[np.abs(yf) < 0.2] = 0.5
    return SmoothPolynomial(t0, t0 + dur, y0, yf, smoothness=smoothness)


@settings(max_examples=120)
@given(lti_cases())
def test_replay_reproduces_output_and_inverse_decays(case):
    A, B, C, zeros, seed = case
    rng = np.random.default_rng(seed + 1)
    m = B.shape[1]
    plant = LinearSystem(A, B, C, np.zeros((m, m)))
    zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    r = max(zd.relative_degree)
    ref = _reference(rng, m, smoothness=r + 1)
    tol = 1e-8
    result = dsi.ComputeStableInverse(plant, ref, tolerance=tol)
    t_a, t_b = result.window
    # Replay u_d open loop (the blocks are stable) from x_d(t_a) with a tight Drake integrator.
    diagram, loggers = MakeFeedforwardDiagram(plant, result, log_period=0.01)
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b,
                          initial_state=result.x_d.value(t_a).ravel(), accuracy=1e-12)
    amplitude = float(np.max(np.abs(ref.yf - ref.y0)))
    err = np.max(MaxTrackingError(log.times, log.data["y"], ref))
    assert err <= 1e-6 * amplitude, f"replay error {err:.3g} (seed {seed}), zeros {zd.eigenvalues}"
    # Decay to the tolerance at both window ends (relative to the move's scale).
    u = result.u_samples
    x = result.x_samples
    su = np.max(np.abs(u - u[:, :1]))
    sx = np.max(np.abs(x))
    assert np.max(np.abs(u[:, 0])) <= 1.01 * tol * max(su, 1e-300) + 1e-14
    assert np.max(np.abs(x[:, 0])) <= 1.01 * tol * sx + 1e-14
    # at t_b the inverse sits at the end equilibrium (A x + B u = 0, C x = yf)
    xb, ub = x[:, -1], u[:, -1]
    assert np.max(np.abs(A @ xb + B @ ub)) <= 1e-6 * max(np.max(np.abs(A @ x + B @ u)), 1e-12)
    assert np.allclose(C @ xb, ref.yf, atol=1e-9 * amplitude)


def _FftInverse(A, B, C, t, y, y_r, r):
    """Non-causal inverse in the frequency domain, ``U(jw) = G(jw)^-1 Y(jw)`` on a periodic grid.

    Written as ``G(jw)^-1 diag(jw)^-r_i`` applied to the spectrum of ``y^(r)`` (bounded at high
    frequency, so the round-off of ``y`` is not amplified like ``w^r``), and ``G(0)^-1 Y(0)`` at DC.
    """
    n, m = B.shape
    N = t.size
    dt = t[1] - t[0]
    Y = np.fft.fft(y, axis=1)
    Yr = np.fft.fft(y_r, axis=1)
    w = 2.0 * np.pi * np.fft.fftfreq(N, dt)
    resolvent = (1j * w)[:, None, None] * np.eye(n)[None] - A[None]
    G = C[None] @ np.linalg.solve(resolvent, np.broadcast_to(B, (N, n, m)))
    rhs = np.empty((N, m), dtype=complex)
    nz = w != 0
    rhs[nz] = Yr.T[nz] / (1j * w[nz, None]) ** np.asarray(r)[None, :]
    rhs[~nz] = Y.T[~nz]
    U = np.linalg.solve(G, rhs[:, :, None])[:, :, 0].T
    return np.real(np.fft.ifft(U, axis=1))


@settings(max_examples=80)
@given(lti_cases())
def test_agrees_with_frequency_domain_inverse(case):
    A, B, C, zeros, seed = case
    rng = np.random.default_rng(seed + 2)
    m = B.shape[1]
    plant = LinearSystem(A, B, C, np.zeros((m, m)))
    zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    ref = _reference(rng, m, smoothness=max(zd.relative_degree) + 3)
    result = dsi.ComputeStableInverse(plant, ref, tolerance=1e-10)
    t_a, t_b = result.window
    # An up-and-back move y(t) - y(t - S) has compact support; by linearity its inverse is
    # u(t) - u(t - S) + u_eq terms that cancel. Compare on one period of a periodic grid.
    S = (t_b - t_a) + 1.0
    P = 2.0 * S + 2.0
    N = 2**15
    t = t_a - 1.0 + P * np.arange(N) / N
    y = ref.value(t) - ref.value(t - S)
    r = zd.relative_degree
    d1 = ref.Derivatives(t, max(r))
    d2 = ref.Derivatives(t - S, max(r))
    y_r = np.stack([d1[ri, i] - d2[ri, i] for i, ri in enumerate(r)])
    u_fft = _FftInverse(A, B, C, t, y, y_r, r)

    def u_of(tt):
        out = result.u_d.vector_values(np.clip(tt, t_a, t_b))
        return out

    u_ours = u_of(t) - u_of(t - S)
    scale = np.max(np.abs(u_ours))
    err = np.max(np.abs(u_fft - u_ours))
    assert err <= 1e-4 * scale, f"FFT mismatch {err / scale:.3g} (seed {seed})"


def _NmpPlant(zeros, poles, gain=1.0):
    import scipy.signal

    num = np.real(np.poly(zeros))
    den = np.real(np.poly(poles))
    A, B, C, D = scipy.signal.tf2ss(gain * num * den[-1] / num[-1], den)
    return LinearSystem(A, B, C, D), (A, B, C)


def test_minimum_energy_property():
    """Theorem 5 / Corollary 1: every other exact-tracking input (another initial state of the
    zero dynamics) has a larger L2 norm on a long window; the causal inverse from rest diverges."""
    plant, (A, B, C) = _NmpPlant([1.0, -2.0], [-1.0, -1.5 + 2j, -1.5 - 2j, -3.0])
    ref = Cycloidal(0.0, 2.0, [0.0], [1.0])
    result = dsi.ComputeStableInverse(plant, ref, tolerance=1e-10)
    zd = result.zero_dynamics
    nf = zd.normal_form
    t = result.times
    dt = np.diff(t)

    def l2(u):
        sq = np.sum(u**2, axis=0)
        return float(np.sqrt(np.sum(0.5 * (sq[1:] + sq[:-1]) * dt)))

    l2_d = l2(result.u_samples)
    eta_d = nf.N.T @ result.x_samples
    scale = np.max(np.abs(eta_d))
    rng = np.random.default_rng(5)
    ratios = []
    for _ in range(20):
        c = rng.standard_normal(nf.A_zd.shape[0])
        c *= 1e-3 * scale / np.linalg.norm(c)
        d_eta = np.stack([scipy.linalg.expm(nf.A_zd * (ti - ref.t0)) @ c for ti in t[::10]], axis=1)
        du = -np.linalg.solve(nf.beta, nf.L @ (nf.N @ d_eta))
        u_other = result.u_samples[:, ::10] + du
        sq = np.sum(u_other**2, axis=0)
        l2_other = float(np.sqrt(np.sum(0.5 * (sq[1:] + sq[:-1]) * np.diff(t[::10]))))
        ratios.append(l2_other / l2_d)
    # a 1e-3 perturbation of the zero dynamics' state grows without bound in one time direction
    assert min(ratios) > 10.0, ratios
    # the classical causal inverse from rest at t0 (eta(t0) = 0) reproduces y_d too
    i0 = int(np.searchsorted(t, ref.t0))
    c_causal = -eta_d[:, i0]
    d_eta = np.stack(
        [scipy.linalg.expm(nf.A_zd * (ti - ref.t0)) @ c_causal if ti >= ref.t0 else -eta_d[:, j]
         for j, ti in enumerate(t)], axis=1)
    du = -np.linalg.solve(nf.beta, nf.L @ (nf.N @ d_eta))
    u_causal = result.u_samples + du
    assert np.allclose(u_causal[:, : i0 - 1], 0.0, atol=1e-12)
    assert l2(u_causal) > 1e3 * l2_d


def test_not_hyperbolic_raises_with_eigenvalues_in_message():
    plant, _ = _NmpPlant([2j, -2j], [-1.0, -2.0, -3.0, -4.0])
    zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    assert not zd.is_hyperbolic
    assert np.allclose(sorted(zd.eigenvalues.imag), [-2.0, 2.0], atol=1e-9)
    with pytest.raises(dsi.NotHyperbolicError, match=r"imaginary axis") as info:
        dsi.ComputeStableInverse(plant, Cycloidal(0.0, 1.0, [0.0], [1.0]))
    assert "2j" in str(info.value) or "+2" in str(info.value)
    assert len(info.value.eigenvalues) == 2


def test_short_window_raises_preview_error_naming_needed_window():
    plant, _ = _NmpPlant([0.5], [-1.0, -2.0, -3.0])
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    T_pre, T_post = zd.preview_time(1e-8)
    assert T_pre == pytest.approx(np.log(1e8) / 0.5)
    assert T_post == 0.0
    with pytest.raises(dsi.PreviewWindowError, match=r"window of at least") as info:
        dsi.ComputeStableInverse(plant, ref, window=(-5.0, 2.0), tolerance=1e-8)
    t_a_needed = info.value.needed_window[0]
    assert t_a_needed < -0.9 * T_pre
    # the window it names is enough
    ok = dsi.ComputeStableInverse(plant, ref, window=info.value.needed_window, tolerance=1e-8)
    assert ok.info["decay"][0] <= 1e-8


def test_singular_decoupling_matrix_raises_relative_degree_error():
    A = np.diag([-1.0, -2.0, -3.0, -4.0])
    b = np.array([[1.0], [1.0], [1.0], [1.0]])
    B = np.hstack([b, 2.0 * b])  # both inputs act along the same direction
    C = np.array([[1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 1.0]])
    plant = LinearSystem(A, B, C, np.zeros((2, 2)))
    with pytest.raises(dsi.RelativeDegreeError, match=r"decoupling matrix"):
        dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    with pytest.raises(dsi.RelativeDegreeError):
        dsi.ComputeStableInverse(plant, Cycloidal(0.0, 1.0, [0.0, 0.0], [1.0, 1.0]))


def test_feedthrough_and_nonsquare_raise_relative_degree_error():
    A = -np.eye(2)
    plant = LinearSystem(A, np.ones((2, 1)), np.ones((1, 2)), np.ones((1, 1)))
    with pytest.raises(dsi.RelativeDegreeError, match=r"feedthrough"):
        dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    plant = LinearSystem(A, np.ones((2, 1)), np.eye(2), np.zeros((2, 1)))
    with pytest.raises(dsi.RelativeDegreeError, match=r"as many inputs as outputs"):
        dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())


def test_bad_arguments_raise_value_errors_naming_the_argument():
    plant, _ = _NmpPlant([1.0], [-1.0, -2.0, -3.0])
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    with pytest.raises(ValueError, match=r"output_port_index"):
        dsi.ComputeStableInverse(plant, ref, output_port_index=3)
    with pytest.raises(ValueError, match=r"y_d has 2 components"):
        dsi.ComputeStableInverse(plant, Cycloidal(0.0, 1.0, [0.0, 0.0], [1.0, 1.0]))
    with pytest.raises(ValueError, match=r"y_d must be"):
        dsi.ComputeStableInverse(plant, np.zeros(3))
    with pytest.raises(ValueError, match=r"method"):
        dsi.ComputeStableInverse(plant, ref, method="magic")
    ctx = plant.CreateDefaultContext()
    ctx.SetContinuousState([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"non-finite"):
        dsi.ComputeStableInverse(plant, ref, context=ctx)
    ctx = plant.CreateDefaultContext()
    ctx.SetContinuousState([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"not an equilibrium"):
        dsi.ComputeStableInverse(plant, ref, context=ctx)
    # a trajectory that does not end at rest (slope 1 at its end)
    pp = PiecewisePolynomial.FirstOrderHold([0.0, 1.0], np.array([[0.0, 1.0]]))
    with pytest.raises(ValueError, match=r"at rest"):
        dsi.ComputeStableInverse(plant, pp)
    with pytest.raises(ValueError, match=r"t0 < tf"):
        Cycloidal(1.0, 1.0, [0.0], [1.0])


def test_piecewise_polynomial_reference_is_exact():
    """A PiecewisePolynomial reference (degree 5, several segments) is discretized exactly: the
    result does not depend on the sample step."""
    plant, (A, B, C) = _NmpPlant([1.0], [-1.0, -2.0, -3.0])
    ref = SmoothPolynomial(0.0, 2.0, [0.0], [1.0], smoothness=2)
    pp = ref.ToPiecewisePolynomial(num_segments=7)  # cubic Hermite pieces, C^1
    coarse = dsi.ComputeStableInverse(plant, pp, time_step=0.05, window=(-40.0, 2.0))
    fine = dsi.ComputeStableInverse(plant, pp, time_step=0.005, window=(-40.0, 2.0))
    t = coarse.times
    assert np.max(np.abs(coarse.x_samples - fine.x_d.vector_values(t))) < 1e-10


def test_drake_diagram_tracks_from_desired_initial_state():
    plant, _ = _NmpPlant([1.5, -0.5], [-1.0, -2.0 + 1j, -2.0 - 1j, -3.0])
    ref = Cycloidal(0.0, 1.5, [0.0], [0.7])
    result = dsi.ComputeStableInverse(plant, ref)
    builder = DiagramBuilder()
    plant = builder.AddSystem(plant)
    source = builder.AddSystem(result.MakeFeedforwardSource())
    builder.Connect(source.get_output_port(), plant.get_input_port())
    logger = LogVectorOutput(plant.get_output_port(), builder, 1e-3)
    diagram = builder.Build()
    from pydrake.systems.analysis import Simulator

    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    t_a, t_b = result.window
    ctx.SetTime(t_a)
    plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(result.x_d.value(t_a).ravel())
    sim.get_mutable_integrator().set_target_accuracy(1e-12)
    sim.AdvanceTo(t_b + 2.0)
    log = logger.FindLog(ctx)
    err = np.max(np.abs(log.data()[0] - ref.value(log.sample_times())[0]))
    assert err < 1e-6
    # the desired-state source is consistent with the output
    xs = result.MakeDesiredStateSource()
    assert xs.get_output_port().size() == 4


def test_time_grid_has_every_break_exactly():
    """Each segment ends exactly on its break (``t_a + (0 - t_a) k / k`` is -1.8e-15 on this
    window, and a break that is not a node loses its left limit: seen as a wrong u_d slope
    after t0 by an Approach I inverse on such a window)."""
    from drake_stableinv.inversion.linear import _MakeTimeGrid

    window = (-10.254788431675646, 8.907755278982144)
    times, seg = _MakeTimeGrid(window, [0.0, 2.0], 0.025)
    assert times[0] == window[0] and times[-1] == window[1]
    assert [times[i] for i in seg] == [window[0], 0.0, 2.0, window[1]]
    assert np.all(np.diff(times) > 0) and np.diff(times).max() <= 0.025 * (1 + 1e-12)
