"""Discrete-time zero dynamics (issue 19): Markov-parameter relative degree, invariant zeros,
the sampling zeros of the zero-order hold, the unit-circle dichotomy, linearization of discrete
Drake systems, and bad input."""

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
from pydrake.systems.analysis import DiscreteTimeApproximation
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import AffineSystem, LinearSystem

import drake_stableinv as dsi
from drake_stableinv.inversion.discrete_analysis import (
    DiscreteZeroDynamicsReport,
    DiscretizeZeroOrderHold,
    GetDiscreteStateVector,
    InvariantZeros,
    IsDiscreteTimeSystem,
    MakeDiscreteNormalForm,
    SetDiscreteStateVector,
)
from tests.inversion.discrete_systems import EulerPendulum, RandomDiscreteLti
from tests.systems import InvariantZeros as PencilZerosOfTheTests

ROOT3 = np.sqrt(3.0)


def _Chain(n):
    """``1 / s^n`` as a chain of integrators."""
    A = np.diag(np.ones(n - 1), 1)
    B = np.zeros((n, 1))
    B[-1] = 1.0
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    return LinearSystem(A, B, C, np.zeros((1, 1)))


def _Sorted(z):
    """Sorted by real part rounded to 1e-9, then imaginary part (conjugate pairs whose real
    parts differ by round-off keep one order)."""
    z = np.asarray(z, dtype=complex)
    return z[np.lexsort((z.imag, np.round(z.real, 9)))]


@pytest.mark.parametrize("T", [0.01, 0.1, 1.0])
def test_triple_integrator_has_the_euler_frobenius_sampling_zeros(T):
    # ZOH of 1/s^3 is T^3/6 (z^2 + 4 z + 1) / (z - 1)^3 for every T (Astrom, Hagander, Sternby
    # 1984): zeros -2 -+ sqrt(3), the first outside the unit circle
    zd = dsi.AnalyzeZeroDynamics(_Chain(3), sample_period=T)
    assert isinstance(zd, DiscreteZeroDynamicsReport)
    assert zd.relative_degree == (1,)
    assert np.allclose(zd.eigenvalues, [-2.0 - ROOT3, -2.0 + ROOT3], atol=1e-9)
    assert (zd.num_stable, zd.num_unstable, zd.is_hyperbolic) == (1, 1, True)
    assert zd.decoupling_matrix[0, 0] == pytest.approx(T**3 / 6.0, rel=1e-9)


def test_sampling_zero_of_a_relative_degree_3_plant_tends_to_minus_3_73():
    # G(s) = 6 / ((s + 1)(s + 2)(s + 3)): minimum phase in continuous time, but sampled its
    # zeros tend to -2 -+ sqrt(3) as T -> 0, at first order in T
    A, B, C, D = scipy.signal.tf2ss([6.0], [1.0, 6.0, 11.0, 6.0])
    plant = LinearSystem(A, B, C, D)
    errors = []
    for T in (0.1, 0.05, 0.025, 0.0125):
        zd = dsi.AnalyzeZeroDynamics(plant, sample_period=T)
        assert zd.num_unstable == 1 and zd.eigenvalues[0].real < -3.2
        # the same zeros from the Rosenbrock pencil of the discretization (independent code)
        lin = zd.linearization
        assert np.allclose(_Sorted(PencilZerosOfTheTests(lin.A, lin.B, lin.C)),
                           _Sorted(zd.eigenvalues), atol=1e-8)
        errors.append(abs(zd.eigenvalues[0] - (-2.0 - ROOT3)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(ratios > 1.9) and np.all(ratios < 2.1), ratios  # O(T)
    assert errors[-1] < 0.07


def test_double_integrator_sampling_zero_is_on_the_unit_circle():
    zd = dsi.AnalyzeZeroDynamics(_Chain(2), sample_period=0.1)
    assert not zd.is_hyperbolic
    assert np.allclose(zd.unit_circle_eigenvalues, [-1.0], atol=1e-12)
    assert np.allclose(zd.imaginary_axis_eigenvalues, [-1.0], atol=1e-12)
    assert zd.preview_time(1e-8) == (np.inf, np.inf)
    with pytest.raises(ValueError, match="unit circle"):
        zd.preview_samples(1e-8)


def test_continuous_zeros_map_to_exp_zT_for_relative_degree_one():
    # G(s) = (s - 1)(s + 2) / ((s + 1)(s + 3)(s + 4)): no sampling zeros; z = exp(s_0 T) + O(T^2)
    num = np.poly([1.0, -2.0])
    den = np.poly([-1.0, -3.0, -4.0])
    A, B, C, D = scipy.signal.tf2ss(num, den)
    plant = LinearSystem(A, B, C, D)
    prev = None
    for T in (0.02, 0.01):
        zd = dsi.AnalyzeZeroDynamics(plant, sample_period=T)
        expected = _Sorted(np.exp(np.array([-2.0, 1.0]) * T))
        err = np.max(np.abs(zd.eigenvalues - expected))
        assert err < 2.0 * T**2
        if prev is not None:
            assert prev / err > 3.5  # at least second order (third here)
        prev = err
        assert zd.slowest_unstable_rate == pytest.approx(1.0, rel=0.05)  # ln|z| / T -> 1 1/s


@pytest.mark.parametrize("seed", range(12))
def test_zero_dynamics_eigenvalues_are_the_invariant_zeros(seed):
    rng = np.random.default_rng(seed)
    m = 1 + seed % 2
    r = [int(v) for v in rng.integers(1, 4, m)]
    orders = [ri + int(rng.integers(1, 4)) for ri in r]
    nu = [int(rng.integers(0, o - ri + 1)) for o, ri in zip(orders, r, strict=True)]
    A, B, C, zeros = RandomDiscreteLti(rng, r, orders, nu)
    plant = LinearSystem(A, B, C, np.zeros((m, m)), 0.1)
    zd = dsi.AnalyzeZeroDynamics(plant)
    assert zd.relative_degree == tuple(r)
    assert np.allclose(_Sorted(zd.eigenvalues), _Sorted(zeros), atol=1e-7)
    n = A.shape[0]
    assert np.allclose(_Sorted(InvariantZeros(A, B, C, num_zeros=n - sum(r))), _Sorted(zeros),
                       atol=1e-7)
    assert zd.num_unstable == sum(nu) and zd.is_hyperbolic
    assert zd.sample_period == 0.1


def test_relative_degree_from_markov_parameters_and_the_normal_form_identities():
    rng = np.random.default_rng(3)
    A, B, C, _ = RandomDiscreteLti(rng, [2, 1], [4, 3], [1, 1])
    nf = MakeDiscreteNormalForm(A, B, C)
    assert nf.relative_degree == (2, 1)
    # y_i[k + r_i] = L_i x[k] + beta_i u[k] on a random trajectory of the recursion
    x = rng.standard_normal(7)
    us = rng.standard_normal((2, 3))
    xs = [x]
    for k in range(3):
        xs.append(A @ xs[-1] + B @ us[:, k])
    lhs = np.array([(C @ xs[2])[0], (C @ xs[1])[1]])
    assert np.allclose(lhs, nf.L @ xs[0] + nf.beta @ us[:, 0], atol=1e-12)
    # eta[k+1] = A_zd eta[k] + E w[k] with w = [y_1[k], y_1[k+1], y_2[k], y_1[k+2], y_2[k+1]]
    u = nf.Input(xs[0][:, None], lhs[:, None])[:, 0]
    x1 = A @ xs[0] + B @ u
    w = np.array([(C @ xs[0])[0], (C @ xs[1])[0], (C @ xs[0])[1], lhs[0], lhs[1]])
    assert np.allclose(nf.N.T @ x1, nf.A_zd @ (nf.N.T @ xs[0]) + nf.E @ w, atol=1e-12)


def test_direct_feedthrough_is_relative_degree_zero():
    rng = np.random.default_rng(5)
    A, B, C, _ = RandomDiscreteLti(rng, [1], [3], [1])
    D = np.array([[0.7]])
    nf = MakeDiscreteNormalForm(A, B, C, D)
    assert nf.relative_degree == (0,)
    # the zero dynamics is the whole state under u = D^-1 (y - C x)
    assert np.allclose(_Sorted(np.linalg.eigvals(nf.A_zd)),
                       _Sorted(np.linalg.eigvals(A - B @ C / 0.7)), atol=1e-10)
    assert np.allclose(_Sorted(np.linalg.eigvals(nf.A_zd)),
                       _Sorted(InvariantZeros(A, B, C, D, num_zeros=3)), atol=1e-8)


def test_undefined_relative_degree_raises():
    A = np.diag([0.5, 0.3])
    B = np.array([[1.0], [0.0]])
    C = np.array([[0.0, 1.0]])  # the input never reaches the output
    with pytest.raises(dsi.RelativeDegreeError, match="not affected by any input"):
        dsi.AnalyzeZeroDynamics(LinearSystem(A, B, C, np.zeros((1, 1)), 0.1))
    # singular decoupling matrix: both outputs see the input through the same direction
    A = np.diag([0.5, 0.3, 0.2])
    B = np.array([[1.0, 2.0], [0.0, 0.0], [0.0, 0.0]])
    C = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    with pytest.raises(dsi.RelativeDegreeError, match="decoupling matrix"):
        dsi.AnalyzeZeroDynamics(LinearSystem(A, B, C, np.zeros((2, 2)), 0.1))
    with pytest.raises(dsi.RelativeDegreeError, match="as many inputs as outputs"):
        MakeDiscreteNormalForm(np.eye(2) * 0.5, np.ones((2, 1)), np.eye(2))


def test_exact_zero_order_hold_matches_drake_discretization():
    rng = np.random.default_rng(7)
    A = rng.standard_normal((4, 4)) - 2.0 * np.eye(4)
    B = rng.standard_normal((4, 2))
    C = rng.standard_normal((2, 4))
    cont = LinearSystem(A, B, C, np.zeros((2, 2)))
    drake = DiscreteTimeApproximation(cont, 0.07)
    Phi, Gamma = DiscretizeZeroOrderHold(A, B, 0.07)
    assert np.allclose(Phi, drake.A(), atol=1e-13) and np.allclose(Gamma, drake.B(), atol=1e-13)
    # and the flow of the ODE under a held input (an independent integration)
    x0, u = rng.standard_normal(4), rng.standard_normal(2)
    sol = scipy.integrate.solve_ivp(lambda t, x: A @ x + B @ u, (0.0, 0.07), x0, rtol=1e-12,
                                    atol=1e-13, method="DOP853")
    assert np.allclose(sol.y[:, -1], Phi @ x0 + Gamma @ u, atol=1e-10)
    zd = dsi.AnalyzeZeroDynamics(cont, sample_period=0.07)
    zd_drake = dsi.AnalyzeZeroDynamics(drake)
    assert np.allclose(_Sorted(zd.eigenvalues), _Sorted(zd_drake.eigenvalues), atol=1e-9)


def test_diagram_of_discrete_systems_and_operating_point():
    # two discrete LinearSystems in series (two discrete state groups): the linearization is the
    # series interconnection, assembled here by hand
    A1, B1, C1 = np.array([[0.5, 1.0], [0.0, 0.2]]), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])
    A2, B2, C2 = np.array([[0.3]]), np.array([[1.0]]), np.array([[1.0]])
    builder = DiagramBuilder()
    s1 = builder.AddSystem(LinearSystem(A1, B1, C1, np.zeros((1, 1)), 0.1))
    s2 = builder.AddSystem(LinearSystem(A2, B2, C2, np.zeros((1, 1)), 0.1))
    builder.Connect(s1.get_output_port(), s2.get_input_port())
    builder.ExportInput(s1.get_input_port(), "u")
    builder.ExportOutput(s2.get_output_port(), "y")
    diagram = builder.Build()
    assert IsDiscreteTimeSystem(diagram) and not IsDiscreteTimeSystem(_Chain(2))
    zd = dsi.AnalyzeZeroDynamics(diagram)
    A = np.block([[A1, np.zeros((2, 1))], [B2 @ C1, A2]])
    B = np.vstack([B1, np.zeros((1, 1))])
    C = np.hstack([np.zeros((1, 2)), C2])
    assert np.allclose(zd.linearization.A, A) and np.allclose(zd.linearization.B, B)
    assert np.allclose(zd.linearization.C, C)
    assert zd.relative_degree == (3,) and zd.eigenvalues.size == 0
    context = diagram.CreateDefaultContext()
    SetDiscreteStateVector(context, [1.0, 2.0, 3.0])
    assert np.allclose(GetDiscreteStateVector(context), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="3 entries"):
        SetDiscreteStateVector(context, [1.0, 2.0])
    # an affine discrete system at an operating point: x0 = A x0 + B u0 + f0
    aff = AffineSystem(A1, B1, np.array([0.5, 0.8]), C1, np.zeros((1, 1)), np.array([0.1]), 0.1)
    ctx = aff.CreateDefaultContext()
    u0 = 2.0
    x0 = np.linalg.solve(np.eye(2) - A1, B1[:, 0] * u0 + np.array([0.5, 0.8]))
    ctx.SetDiscreteState(x0)
    aff.get_input_port().FixValue(ctx, [u0])
    zd = dsi.AnalyzeZeroDynamics(aff, ctx)
    assert np.allclose(zd.linearization.f0, 0.0, atol=1e-12)
    assert zd.linearization.y0 == pytest.approx(C1 @ x0 + 0.1)


def test_nonlinear_discrete_leaf_system_is_linearized_by_autodiff():
    plant = EulerPendulum(h=0.05, b=0.5, c=-0.5, a=0.2)
    zd = dsi.AnalyzeZeroDynamics(plant)
    h = 0.05
    assert np.allclose(zd.linearization.A, [[1.0, h], [-h, 1.0 - 0.5 * h]])
    assert np.allclose(zd.linearization.B, [[0.0], [h]])
    assert np.allclose(zd.linearization.C, [[1.0, -0.5]])
    assert np.allclose(zd.eigenvalues, [1.0 + h / 0.5])  # zero 1 - h / c


def test_bad_input_raises_value_errors():
    cont = _Chain(3)
    for bad in (0.0, -0.1, np.nan, np.inf, "fast"):
        with pytest.raises(ValueError, match="sample_period"):
            dsi.AnalyzeZeroDynamics(cont, sample_period=bad)
    disc = LinearSystem(np.array([[0.5]]), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), 0.1)
    with pytest.raises(ValueError, match="period 0.1 s; sample_period=0.2 s differs"):
        dsi.AnalyzeZeroDynamics(disc, sample_period=0.2)
    assert dsi.AnalyzeZeroDynamics(disc, sample_period=0.1).sample_period == 0.1
    # a hybrid diagram (continuous and discrete state)
    builder = DiagramBuilder()
    a = builder.AddSystem(LinearSystem(np.array([[-1.0]]), np.ones((1, 1)), np.ones((1, 1)),
                                       np.zeros((1, 1))))
    b = builder.AddSystem(disc)
    builder.Connect(a.get_output_port(), b.get_input_port())
    builder.ExportInput(a.get_input_port(), "u")
    builder.ExportOutput(b.get_output_port(), "y")
    with pytest.raises(ValueError, match="hybrid"):
        dsi.AnalyzeZeroDynamics(builder.Build())
    ctx = disc.CreateDefaultContext()
    ctx.SetDiscreteState([np.nan])
    with pytest.raises(ValueError, match="non-finite"):
        dsi.AnalyzeZeroDynamics(disc, ctx)
    with pytest.raises(ValueError, match="hyperbolicity_tolerance"):
        dsi.AnalyzeZeroDynamics(disc, hyperbolicity_tolerance=-1.0)


def test_discrete_time_systems_are_told_by_their_declarations_as_by_their_contexts():
    """``IsDiscreteTimeSystem`` reads the system's discrete state groups without making a
    context: the same answer as a default context's groups for leaf systems, Diagrams of them
    (one, two groups, none), a discrete and a continuous MultibodyPlant and the test plants."""
    from pydrake.multibody.plant import MultibodyPlant

    from tests.inversion.discrete_systems import EulerPendulum_
    from tests.systems import CartPole_, TwoMassParams, TwoMassPlant

    systems = [LinearSystem(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)), 0.1),
               LinearSystem(-np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1))),
               _Chain(2), EulerPendulum_[None](), CartPole_[None](), TwoMassPlant(TwoMassParams(), False)]
    for dt in (0.0, 1e-3):
        plant = MultibodyPlant(dt)
        plant.Finalize()
        systems.append(plant)
    for n in (1, 2):
        builder = DiagramBuilder()
        for _ in range(n):
            builder.AddSystem(LinearSystem(np.eye(1), np.ones((1, 1)), np.ones((1, 1)),
                                           np.zeros((1, 1)), 0.2))
        systems.append(builder.Build())
    answers = [IsDiscreteTimeSystem(s) for s in systems]
    assert answers == [s.CreateDefaultContext().num_discrete_state_groups() > 0 for s in systems]
    assert answers == [True, False, False, True, False, False, False, True, True, True]
