"""Test ladder of the flexible-joint robot (thesis Ch. 5): structure, an independent
Euler-Lagrange derivation, power balance, AutoDiff Jacobians, scalar conversion, linearization and
the zero dynamics (Table 5.2), and the reference dynamics (5.27)."""

import dataclasses

import numpy as np
import pytest
import scipy.linalg
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Evaluate, Expression, Jacobian, MakeVectorVariable, cos, sin
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Linearize, Sine

from drake_stableinv.inversion.mechanical import IsMechanicalModel
from drake_stableinv.robots.flexible_joint import (
    BiasTerm,
    CoordinateTransformation,
    DissipationPower,
    FlexibleJointParams,
    FlexibleJointPlant,
    FlexibleJointPlant_,
    InputMatrix,
    KineticEnergy,
    MassMatrix,
    OutputMatrix,
    PotentialEnergy,
    ThesisReferenceDynamics,
)

# Table 5.2 as printed by DESIGN.md (the thesis prints two decimals): (re, im), im > 0.
TABLE_5_2 = [(-1.400, 22.76), (-1.409, 22.82), (6.117, 29.84), (-9.910, 27.47)]

# Parameters that differ from Table 5.1 in every field that enters the dynamics.
MODIFIED = FlexibleJointParams(
    M=4.0, m=0.7, r0=0.25, I_l=0.5, I_r=0.08, I_p=3.0, k1=2000.0, k2=2500.0, k3=12.0,
    b1=10.0, b2=11.0, b3=0.06, b4=0.02,
)  # fmt: skip


def _random_points(rng, n):
    """n seeded samples of (q, v, u), angles over a full turn."""
    q = np.column_stack([rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 3))])
    v = np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-4.0, 4.0, (n, 3))])
    u = rng.uniform(-10.0, 10.0, n)
    return q, v, u


def _derivatives(plant, x, u):
    context = plant.CreateDefaultContext()
    context.SetContinuousState(x)
    plant.get_u_input_port().FixValue(context, np.atleast_1d(u))
    return plant.EvalTimeDerivatives(context).CopyToVector()


def _finite_zeros(A, B, C, D):
    """Invariant zeros: finite generalized eigenvalues of the Rosenbrock pencil."""
    n = A.shape[0]
    S = np.block([[A, B], [C, D]])
    E = scipy.linalg.block_diag(np.eye(n), np.zeros_like(D))
    (alpha, beta) = scipy.linalg.eig(S, E, right=False, homogeneous_eigvals=True)
    finite = np.abs(beta) > 1e-8 * np.abs(alpha)
    return np.sort_complex(alpha[finite] / beta[finite])


def _assert_matches_table_5_2(eigenvalues):
    eigenvalues = np.asarray(eigenvalues)
    assert eigenvalues.shape == (8,)
    upper = sorted((z for z in eigenvalues if z.imag > 0), key=lambda z: z.imag)
    assert len(upper) == 4
    # Conjugate pairs.
    for z in upper:
        assert np.min(np.abs(eigenvalues - np.conj(z))) < 1e-9 * abs(z)
    expected = sorted(TABLE_5_2, key=lambda z: z[1])
    for z, (re, im) in zip(upper, expected, strict=True):
        assert round(z.real, 3) == pytest.approx(re, abs=1e-12), (z, re, im)
        assert round(z.imag, 2) == pytest.approx(im, abs=1e-12), (z, re, im)
    # Non-minimum phase: exactly one unstable pair.
    assert np.sum(eigenvalues.real > 0) == 2


# 1. Structure ---------------------------------------------------------------------------------


def test_params_are_table_5_1():
    p = FlexibleJointParams()
    names = [f.name for f in dataclasses.fields(p)]
    assert names == "M m r0 I_l I_r I_p k1 k2 k3 b1 b2 b3 b4".split()
    assert dataclasses.astuple(p) == (
        5.0, 0.5, 0.3, 0.6, 0.05, 5.0, 2600.0, 2960.0, 8.0, 14.0, 15.0, 0.04, 0.007
    )  # fmt: skip
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.M = 1.0


@pytest.mark.parametrize(
    "change",
    [{"M": 0.0}, {"I_p": -1.0}, {"k2": -1.0}, {"b4": -0.1}, {"m": 6.0}, {"I_l": 0.01},
     {"r0": float("nan")}],
)  # fmt: skip
def test_params_reject_unphysical_values(change):
    with pytest.raises(ValueError, match="FlexibleJointParams"):
        dataclasses.replace(FlexibleJointParams(), **change)


def test_ports_and_sizes():
    plant = FlexibleJointPlant(params=FlexibleJointParams())
    assert plant.num_input_ports() == 1
    assert plant.num_output_ports() == 2
    assert plant.GetInputPort("u").size() == 1
    assert plant.GetOutputPort("state").size() == 10
    assert plant.GetOutputPort("y").size() == 1
    assert plant.get_u_input_port().get_name() == "u"
    assert plant.get_state_output_port().get_name() == "state"
    assert plant.get_y_output_port().get_name() == "y"
    assert plant.num_continuous_states() == 10
    context = plant.CreateDefaultContext()
    assert context.get_continuous_state().get_generalized_position().size() == 5
    assert context.get_continuous_state().get_generalized_velocity().size() == 5
    assert context.num_discrete_state_groups() == 0
    # No direct feedthrough (PD feedback closes loops through this plant).
    assert not plant.HasAnyDirectFeedthrough()
    # Output values: y = theta_l - theta_p, state = [q, v].
    x = np.arange(1.0, 11.0) / 10.0
    context.SetContinuousState(x)
    np.testing.assert_array_equal(plant.GetOutputPort("state").Eval(context), x)
    assert plant.GetOutputPort("y").Eval(context)[0] == pytest.approx(0.3 - 0.5, abs=1e-15)
    with pytest.raises(TypeError):
        FlexibleJointPlant(params={"M": 5.0})


def test_mechanical_protocol_and_matrices():
    plant = FlexibleJointPlant(params=MODIFIED)
    assert plant.params() is MODIFIED
    assert IsMechanicalModel(plant)
    assert IsMechanicalModel(plant.ToAutoDiffXd())
    assert plant.num_positions() == 5
    np.testing.assert_array_equal(plant.InputMatrix(), [[0], [0], [0], [1], [-1]])
    np.testing.assert_array_equal(plant.OutputMatrix(), [[0, 0, 1, 0, -1]])
    assert InputMatrix(MODIFIED).shape == (5, 1)
    assert OutputMatrix(MODIFIED).shape == (1, 5)
    rng = np.random.default_rng(1)
    q, v, u = _random_points(rng, 10)
    for i in range(10):
        Mq = plant.MassMatrix(q[i])
        np.testing.assert_array_equal(Mq, MassMatrix(MODIFIED, q[i]))
        np.testing.assert_array_equal(Mq, Mq.T)
        assert np.min(np.linalg.eigvalsh(Mq)) > 0.0
        np.testing.assert_array_equal(plant.BiasTerm(q[i], v[i]), BiasTerm(MODIFIED, q[i], v[i]))
        # M vdot + c = B u for the plant's own derivatives (the structured solve is exact).
        xdot = _derivatives(plant, np.concatenate([q[i], v[i]]), u[i])
        np.testing.assert_array_equal(xdot[:5], v[i])
        residual = Mq @ xdot[5:] + plant.BiasTerm(q[i], v[i]) - plant.InputMatrix()[:, 0] * u[i]
        assert np.max(np.abs(residual)) < 1e-12 * (1.0 + np.max(np.abs(Mq @ xdot[5:])))
        # The kinetic energy is the quadratic form of the mass matrix.
        assert KineticEnergy(MODIFIED, q[i], v[i]) == pytest.approx(
            0.5 * v[i] @ Mq @ v[i], rel=1e-13
        )


# 2. Time derivatives vs an independent Euler-Lagrange derivation ------------------------------


def _independent_lagrange_equations(p):
    """Euler-Lagrange equations from the kinematics (not from (5.1)), with pydrake.symbolic.

    Returns symbolic variables and ``(Msym, rest)`` with ``Msym a + rest = 0`` the equations.
    numpy products of Expression arrays raise the FP "invalid" flag with drake 1.58 (a spurious
    RuntimeWarning), hence the errstate."""
    with np.errstate(invalid="ignore"):
        return _lagrange_equations(p)


def _lagrange_equations(p):
    q = MakeVectorVariable(5, "q")
    v = MakeVectorVariable(5, "v")
    a = MakeVectorVariable(5, "a")
    u = MakeVectorVariable(1, "u")[0]
    xp, yp, thl, thr, thp = q
    # Platform + rotor (mass M - m) at (xp, yp); link center of mass r0 from it along theta_l,
    # inertia about its own center I_l - m r0^2 (Table 5.1: I_l is about (xp, yp)).
    link_com = np.array([xp + p.r0 * cos(thl), yp + p.r0 * sin(thl)])
    link_vel = Jacobian(link_com, q) @ v
    T = (
        0.5 * (p.M - p.m) * (v[0] ** 2 + v[1] ** 2)
        + 0.5 * p.m * (link_vel @ link_vel)
        + 0.5 * (p.I_l - p.m * p.r0**2) * v[2] ** 2
        + 0.5 * p.I_r * v[3] ** 2
        + 0.5 * p.I_p * v[4] ** 2
    )
    V = 0.5 * p.k1 * (xp**2 + yp**2) + 0.5 * p.k2 * thp**2 + 0.5 * p.k3 * (thl - thr) ** 2
    rayleigh = 0.5 * (
        p.b1 * (v[0] ** 2 + v[1] ** 2)
        + p.b2 * v[4] ** 2
        + p.b3 * (v[2] - v[3]) ** 2
        + p.b4 * (v[3] - v[4]) ** 2
    )
    L = T - V
    L_v = Jacobian([L], v)[0]
    L_q = Jacobian([L], q)[0]
    ddt_L_v = Jacobian(L_v, q) @ v + Jacobian(L_v, v) @ a
    # Virtual work of the motor torque: u (delta theta_r - delta theta_p).
    Q = u * Jacobian([thr - thp], q)[0]
    lhs = ddt_L_v - L_q + Jacobian([rayleigh], v)[0] - Q
    Msym = Jacobian(lhs, a)
    rest = np.array([e.Substitute({ai: 0.0 for ai in a}) for e in lhs])
    return q, v, u, Msym, rest


@pytest.mark.parametrize("params", [FlexibleJointParams(), MODIFIED], ids=["table5.1", "modified"])
def test_derivatives_match_independent_lagrangian(params):
    qs, vs, us, Msym, rest = _independent_lagrange_equations(params)
    plant = FlexibleJointPlant(params=params)
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(2)
    q, v, u = _random_points(rng, 30)
    for i in range(30):
        env = dict(zip(qs, q[i], strict=True)) | dict(zip(vs, v[i], strict=True)) | {us: u[i]}
        Mi = Evaluate(Msym, env)
        ri = Evaluate(rest, env)[:, 0]
        expected = np.linalg.solve(Mi, -ri)
        np.testing.assert_allclose(Mi, MassMatrix(params, q[i]), rtol=0, atol=1e-13)
        context.SetContinuousState(np.concatenate([q[i], v[i]]))
        plant.get_u_input_port().FixValue(context, [u[i]])
        xdot = plant.EvalTimeDerivatives(context).CopyToVector()
        np.testing.assert_array_equal(xdot[:5], v[i])
        err = np.abs(xdot[5:] - expected)
        assert np.all(err <= 1e-10 * (1.0 + np.abs(expected))), (i, err)


# 3. Energy and power balance ------------------------------------------------------------------


def _energy(p, x):
    return KineticEnergy(p, x[:5], x[5:]) + PotentialEnergy(p, x[:5])


def test_power_balance_pointwise():
    """dE/dt (AutoDiff gradient of T + V along xdot) = u (thr' - thp') - dissipation."""
    p = MODIFIED
    plant = FlexibleJointPlant(params=p)
    rng = np.random.default_rng(3)
    q, v, u = _random_points(rng, 20)
    for i in range(20):
        x = np.concatenate([q[i], v[i]])
        xdot = _derivatives(plant, x, u[i])
        x_ad = InitializeAutoDiff(x)[:, 0]
        grad_E = ExtractGradient(np.array([_energy(p, x_ad)]))[0]
        dEdt = grad_E @ xdot
        diss = DissipationPower(p, v[i])
        assert diss >= 0.0
        expected = u[i] * (v[i][3] - v[i][4]) - diss
        assert dEdt == pytest.approx(expected, abs=1e-10 * (1.0 + abs(grad_E) @ abs(xdot)))
    # Each friction acts on its own coordinate: b1 on x_p, y_p; b2 on theta_p; b3 on
    # theta_l - theta_r; b4 on theta_r - theta_p.
    for vel, expected in [
        ([1, 0, 0, 0, 0], p.b1),
        ([0, 1, 0, 0, 0], p.b1),
        ([0, 0, 1, 0, 0], p.b3),
        ([0, 0, 0, 1, 0], p.b3 + p.b4),
        ([0, 0, 0, 0, 1], p.b2 + p.b4),
        ([0, 0, 1, 1, 1], p.b2),
    ]:
        assert DissipationPower(p, np.array(vel, float)) == pytest.approx(expected, rel=1e-15)


class _PowerIntegrator(LeafSystem):
    """Integrates the input power u (thr' - thp') and the friction dissipation."""

    def __init__(self, params):
        super().__init__()
        self._params = params
        self._state = self.DeclareVectorInputPort("state", 10)
        self._u = self.DeclareVectorInputPort("u", 1)
        self.DeclareContinuousState(2)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = self._state.Eval(context)
        u = self._u.Eval(context)[0]
        derivatives.get_mutable_vector().SetFromVector(
            [u * (x[8] - x[9]), DissipationPower(self._params, x[5:])]
        )


def test_power_balance_simulated():
    """E(t) - E(0) = integral of (input power - dissipation), Drake Simulator, tight accuracy."""
    p = FlexibleJointParams()
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", FlexibleJointPlant(params=p))
    torque = builder.AddNamedSystem("torque", Sine(4.0, 9.0, 0.3, 1))
    power = builder.AddNamedSystem("power", _PowerIntegrator(p))
    builder.Connect(torque.GetOutputPort("y0"), plant.GetInputPort("u"))
    builder.Connect(torque.GetOutputPort("y0"), power.GetInputPort("u"))
    builder.Connect(plant.GetOutputPort("state"), power.GetInputPort("state"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 1e-3)
    simulator.get_mutable_integrator().set_target_accuracy(1e-12)
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyContextFromRoot(context)
    power_context = power.GetMyContextFromRoot(context)
    x0 = np.array([0.01, -0.02, 0.3, 0.1, 0.02, 0.1, -0.05, 1.0, 2.0, -0.3])
    plant_context.SetContinuousState(x0)
    E0 = _energy(p, x0)
    scale = E0
    worst = 0.0
    for t in np.linspace(0.2, 2.0, 10):
        simulator.AdvanceTo(t)
        x = plant_context.get_continuous_state_vector().CopyToVector()
        work_in, dissipated = power_context.get_continuous_state_vector().CopyToVector()
        E = _energy(p, x)
        scale = max(scale, E, abs(work_in), dissipated)
        worst = max(worst, abs((E - E0) - (work_in - dissipated)))
    # The balance is not trivial: both terms are of the order of the energy.
    assert abs(work_in) > 1e-2 * E0
    assert dissipated > 0.5 * E0
    assert worst <= 1e-9 * scale, (worst, scale)


# 4. AutoDiff Jacobians vs central differences -------------------------------------------------


def test_autodiff_jacobian_matches_central_differences():
    plant = FlexibleJointPlant(params=FlexibleJointParams())
    plant_ad = plant.ToAutoDiffXd()
    context_ad = plant_ad.CreateDefaultContext()
    rng = np.random.default_rng(4)
    q, v, u = _random_points(rng, 8)
    eps = np.finfo(float).eps
    for i in range(8):
        z = np.concatenate([q[i], v[i], [u[i]]])
        z_ad = InitializeAutoDiff(z)[:, 0]
        context_ad.SetContinuousState(z_ad[:10])
        plant_ad.get_u_input_port().FixValue(context_ad, z_ad[10:])
        f_ad = plant_ad.EvalTimeDerivatives(context_ad).CopyToVector()
        f0 = _derivatives(plant, z[:10], z[10])
        np.testing.assert_array_equal(ExtractValue(f_ad)[:, 0], f0)
        J = ExtractGradient(f_ad)
        assert J.shape == (10, 11)
        fscale = 1.0 + np.max(np.abs(f0))
        for j in range(11):
            h = eps ** (1.0 / 3.0) * max(1.0, abs(z[j]))
            zp, zm = z.copy(), z.copy()
            zp[j] += h
            zm[j] -= h
            fd = (_derivatives(plant, zp[:10], zp[10]) - _derivatives(plant, zm[:10], zm[10])) / (
                2.0 * h
            )
            # Truncation O(h^2 |f'''|) plus rounding O(eps |f| / h), with a factor of safety.
            tol = 10.0 * (h**2 * fscale + eps * fscale / h)
            assert np.max(np.abs(fd - J[:, j])) <= tol, (i, j, np.max(np.abs(fd - J[:, j])), tol)
    # The tolerance resolves the Jacobian: entries are O(100), the tolerance O(1e-8).
    assert tol < 1e-6 * np.max(np.abs(J))


# 5. Scalar conversion keeps the parameters ----------------------------------------------------


def test_scalar_conversion_keeps_parameters():
    plant = FlexibleJointPlant(params=MODIFIED)
    plant_ad = plant.ToAutoDiffXd()
    plant_sym = plant.ToSymbolic()
    assert isinstance(plant_ad, FlexibleJointPlant_[AutoDiffXd])
    assert isinstance(plant_sym, FlexibleJointPlant_[Expression])
    assert plant_ad.params() == MODIFIED
    assert plant_sym.params() == MODIFIED
    assert plant_ad.ToScalarType[float]().params() == MODIFIED
    default_plant = FlexibleJointPlant(params=FlexibleJointParams())
    rng = np.random.default_rng(5)
    q, v, u = _random_points(rng, 5)
    for i in range(5):
        x = np.concatenate([q[i], v[i]])
        f = _derivatives(plant, x, u[i])
        f_ad = ExtractValue(_derivatives(plant_ad, x.astype(AutoDiffXd), u[i]))[:, 0]
        f_sym = np.array([e.Evaluate() for e in _derivatives(plant_sym, x, u[i])])
        np.testing.assert_allclose(f_ad, f, rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(f_sym, f, rtol=1e-14, atol=1e-12)
        # ... and differs from the default parameters' derivatives.
        assert np.max(np.abs(f - _derivatives(default_plant, x, u[i]))) > 1.0


def test_symbolic_plant_with_symbolic_state():
    """The Expression path (symbolic state and input) evaluates to the float derivatives."""
    plant = FlexibleJointPlant(params=MODIFIED)
    plant_sym = plant.ToSymbolic()
    xs = MakeVectorVariable(10, "x")
    us = MakeVectorVariable(1, "u")
    context = plant_sym.CreateDefaultContext()
    context.SetContinuousState(xs)
    plant_sym.get_u_input_port().FixValue(context, us)
    f_sym = plant_sym.EvalTimeDerivatives(context).CopyToVector()
    rng = np.random.default_rng(6)
    q, v, u = _random_points(rng, 5)
    for i in range(5):
        x = np.concatenate([q[i], v[i]])
        env = dict(zip(xs, x, strict=True)) | {us[0]: u[i]}
        np.testing.assert_allclose(
            Evaluate(f_sym, env)[:, 0], _derivatives(plant, x, u[i]), rtol=1e-13, atol=1e-11
        )


# 6. Linearization at rest: relative degree and zero dynamics ----------------------------------


def _linearization_at_rest(params):
    plant = FlexibleJointPlant(params=params)
    context = plant.CreateDefaultContext()
    plant.get_u_input_port().FixValue(context, [0.0])
    return Linearize(
        plant,
        context,
        input_port_index=plant.get_u_input_port().get_index(),
        output_port_index=plant.get_y_output_port().get_index(),
    )


def test_relative_degree_two_with_coefficient_one_over_I_p():
    p = FlexibleJointParams()
    lin = _linearization_at_rest(p)
    A, B, C, D = lin.A(), lin.B(), lin.C(), lin.D()
    assert A.shape == (10, 10) and B.shape == (10, 1) and C.shape == (1, 10)
    assert np.all(D == 0.0)
    assert abs((C @ B)[0, 0]) < 1e-15
    assert (C @ A @ B)[0, 0] == pytest.approx(1.0 / p.I_p, rel=1e-14)
    # Nonlinear: y'' = alpha(q, v) + u / I_p at any state (5.19), also for other parameters.
    for params in (p, MODIFIED):
        plant = FlexibleJointPlant(params=params)
        rng = np.random.default_rng(7)
        q, v, _ = _random_points(rng, 10)
        for i in range(10):
            x = np.concatenate([q[i], v[i]])
            f0 = _derivatives(plant, x, 0.0)
            f1 = _derivatives(plant, x, 1.0)
            # y' = theta_l' - theta_p' does not depend on u ...
            assert f1[2] - f1[4] == f0[2] - f0[4]
            # ... and the coefficient of u in y'' is exactly 1 / I_p.
            assert (f1[7] - f1[9]) - (f0[7] - f0[9]) == pytest.approx(1.0 / params.I_p, rel=1e-12)


def test_zero_dynamics_eigenvalues_table_5_2():
    lin = _linearization_at_rest(FlexibleJointParams())
    zeros = _finite_zeros(lin.A(), lin.B(), lin.C(), lin.D())
    _assert_matches_table_5_2(zeros)
    # Hyperbolic: 6 stable, 2 unstable, none near the imaginary axis.
    assert np.min(np.abs(zeros.real)) > 1.0


def _reference_dynamics_jacobian(params, y=0.0):
    """A_eta of (5.35): the linearization of the reference dynamics at rest, by AutoDiff."""
    z = InitializeAutoDiff(np.zeros(8))[:, 0]
    eta_ddot, u = ThesisReferenceDynamics(params, y, 0.0, 0.0, z[:4], z[4:])
    A_eta = np.zeros((8, 8))
    A_eta[:4, 4:] = np.eye(4)
    A_eta[4:, :] = ExtractGradient(eta_ddot)
    return A_eta, ExtractValue(eta_ddot)[:, 0], u.value()


def test_zero_dynamics_from_reference_dynamics():
    p = FlexibleJointParams()
    A_eta, eta_ddot, u = _reference_dynamics_jacobian(p)
    np.testing.assert_array_equal(eta_ddot, np.zeros(4))
    assert u == 0.0
    eigenvalues = np.sort_complex(np.linalg.eigvals(A_eta))
    _assert_matches_table_5_2(eigenvalues)
    lin = _linearization_at_rest(p)
    zeros = _finite_zeros(lin.A(), lin.B(), lin.C(), lin.D())
    np.testing.assert_allclose(eigenvalues, zeros, rtol=1e-9)


def test_reference_dynamics_consistent_with_plant():
    """Placing the plant at M_phi^-1 [y, y', eta, eta'] with the reference dynamics' u gives
    y'' = yddot and eta'' as returned (5.26)-(5.27), (5.32)-(5.33)."""
    M_phi = CoordinateTransformation()
    assert M_phi.shape == (10, 10)
    M_phi_inv = np.linalg.inv(M_phi)
    rng = np.random.default_rng(8)
    for params in (FlexibleJointParams(), MODIFIED):
        plant = FlexibleJointPlant(params=params)
        for _ in range(20):
            y, ydot, yddot = rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0), rng.uniform(-20, 20)
            eta = np.concatenate([rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.5, 0.5, 2)])
            etadot = np.concatenate([rng.uniform(-0.5, 0.5, 2), rng.uniform(-3.0, 3.0, 2)])
            eta_ddot, u = ThesisReferenceDynamics(params, y, ydot, yddot, eta, etadot)
            x = M_phi_inv @ np.concatenate([[y, ydot], eta, etadot])
            np.testing.assert_allclose(M_phi @ x, np.concatenate([[y, ydot], eta, etadot]))
            xdot = _derivatives(plant, x, u)
            zdot = M_phi @ xdot  # [y', y'', eta', eta'']
            assert zdot[0] == pytest.approx(ydot, abs=1e-13)
            assert zdot[1] == pytest.approx(yddot, abs=1e-10 * (1.0 + abs(yddot)))
            np.testing.assert_allclose(zdot[2:6], etadot, atol=1e-13)
            np.testing.assert_allclose(zdot[6:], eta_ddot, rtol=1e-11, atol=1e-10)
