"""Test ladder of drake_stableinv.robots.flexible_arm (thesis Chapter 6).

1. structure (ports, sizes, parameters) and M(q) symmetric positive definite; M against independent
   transcriptions of (6.13)-(6.18) (thesis kinematics) and of the positions (6.9)-(6.10) (exact);
   c(q, v) against the Christoffel symbols of M
2. energy conservation (undamped) and power balance (damped, driven) in Drake's Simulator
3. rigid limit against a MultibodyPlant double pendulum
4. AutoDiff Jacobians against central differences; scalar conversion keeps the parameters
5. 1-3 links with 1-3 modes
6. the symbolic results of Sec. 6.3 ((6.55)-(6.58), (6.63))
7. open-loop eigenvalues and invariant zeros at y = [0, 90 deg]
"""

import dataclasses
import itertools
from fractions import Fraction

import numpy as np
import pytest
import scipy.linalg
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    RevoluteJoint,
    SpatialInertia,
    UnitInertia,
)
from pydrake.symbolic import Expression, Variable
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Integrator, Linearize, LinearSystem, Sine

from drake_stableinv.inversion.mechanical import IsMechanicalModel
from drake_stableinv.robots.chain import ArmInertialTerms, FloatingBase
from drake_stableinv.robots.flexible_arm import (
    BiasTerm,
    DampingMatrix,
    FlexibleArm,
    FlexibleArm_,
    FlexibleArmParams,
    ForwardDynamics,
    InputMatrix,
    KineticEnergy,
    LinearizeAtRest,
    LinearizedZeroDynamicsMatrices,
    LinkModesOf,
    LinkPolylines,
    MassMatrix,
    OutputMatrix,
    PotentialEnergy,
    StiffnessMatrix,
    TipAngles,
    TipPositions,
    TwoLinkParams,
)

THESIS = FlexibleArmParams()
EXACT = dataclasses.replace(THESIS, kinematics="exact")
Y_EQ = np.array([0.0, np.pi / 2])
Q_EQ = np.array([0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0])


def random_state(rng, params, q_scale=0.1):
    N, n = params.num_links, params.num_positions
    q = np.concatenate([rng.uniform(-np.pi, np.pi, N), q_scale * rng.standard_normal(n - N)])
    v = rng.standard_normal(n)
    return q, v


# ---------------------------------------------------------------------------------------------
# Independent transcriptions of the thesis model (two links, polynomial modes (6.8))
# ---------------------------------------------------------------------------------------------


def _sigma(z, l, M):
    """(6.8) and its slope, written out independently of the library."""
    j = np.arange(1, M + 1)
    return (z / l) ** (j + 1), (j + 1) * z**j / l ** (j + 1)


def thesis_kinetic_energy(p, psi, psid):
    """KE of (6.13)-(6.18), two links, polynomial modes, Gauss quadrature (exact here)."""
    (l1, l2), (r1, r2), (me1, me2), (ib1, ib2) = p.l, p.rho, p.m_e, p.i_b
    M1, M2 = p.num_modes
    th1, th2 = psi[:2]
    q1 = psi[2:2 + M1]  # the thesis's KE does not depend on q2
    th1d, th2d = psid[:2]
    q1d, q2d = psid[2:2 + M1], psid[2 + M1:]
    s1l, ds1l = _sigma(l1, l1, M1)
    w1l_d = s1l @ q1d
    w1p = ds1l @ q1
    w1p_d = ds1l @ q1d
    x, wq = np.polynomial.legendre.leggauss(12)

    def integrate(f, l, rho, me):
        z = 0.5 * l * (x + 1)
        return sum(0.5 * l * wk * rho * f(zk) for zk, wk in zip(z, wq, strict=True)) + me * f(l)

    def v1sq(z):  # (6.13)
        return (z * th1d + _sigma(z, l1, M1)[0] @ q1d) ** 2

    Om = th1d + th2d + w1p_d
    a = l1 * th1d + w1l_d

    def v2sq(z):  # (6.14)
        b = z * Om + _sigma(z, l2, M2)[0] @ q2d
        return a**2 + b**2 + 2 * b * a * np.cos(th2 + w1p)

    ke1 = 0.5 * ib1 * th1d**2 + 0.5 * integrate(v1sq, l1, r1, me1)  # (6.17)
    ke2 = 0.5 * ib2 * Om**2 + 0.5 * integrate(v2sq, l2, r2, me2)  # (6.18)
    return ke1 + ke2


def quadratic_form_matrix(ke, n):
    """M with ke(v) = 1/2 v^T M v, by polarization."""
    E = np.eye(n)
    M = np.zeros((n, n))
    for i in range(n):
        M[i, i] = 2 * ke(E[i])
    for i, j in itertools.combinations(range(n), 2):
        M[i, j] = M[j, i] = ke(E[i] + E[j]) - 0.5 * (M[i, i] + M[j, j])
    return M


def world_points(p, q, zs_per_link):
    """Exact positions (6.9)-(6.10) for N links (independent recursion); returns lists of points
    and the hub angles."""
    modes = LinkModesOf(p)
    N = p.num_links
    rb = np.zeros(2)
    phi = 0.0
    k = N
    pts, angles = [], []
    for i in range(N):
        phi = phi + q[i]
        qi = q[k:k + p.num_modes[i]]
        k += p.num_modes[i]
        ez = np.array([np.cos(phi), np.sin(phi)])
        ew = np.array([-np.sin(phi), np.cos(phi)])
        pts.append([rb + z * ez + (modes[i].phi(z) @ qi) * ew for z in zs_per_link[i]])
        angles.append(phi)
        rb = rb + p.l[i] * ez + (modes[i].tip_value @ qi) * ew
        phi = phi + modes[i].tip_slope @ qi
    return pts, angles


def exact_mass_matrix_fd(p, q, h=1e-6):
    """M = sum int rho* J^T J + i_b a a^T with J from central differences of the positions."""
    n = p.num_positions
    x, wq = np.polynomial.legendre.leggauss(30)
    zs, ws = [], []
    for i in range(p.num_links):
        zs.append(list(0.5 * p.l[i] * (x + 1)) + [p.l[i]])
        ws.append(list(0.5 * p.l[i] * wq * p.rho[i]) + [p.m_e[i]])
    M = np.zeros((n, n))
    Jp = [[np.zeros((2, n)) for _ in z] for z in zs]
    Ja = [np.zeros(n) for _ in zs]
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        pp, ap = world_points(p, q + e, zs)
        pm, am = world_points(p, q - e, zs)
        for i in range(p.num_links):
            Ja[i][k] = (ap[i] - am[i]) / (2 * h)
            for j in range(len(zs[i])):
                Jp[i][j][:, k] = (pp[i][j] - pm[i][j]) / (2 * h)
    for i in range(p.num_links):
        M += p.i_b[i] * np.outer(Ja[i], Ja[i])
        for j in range(len(zs[i])):
            M += ws[i][j] * Jp[i][j].T @ Jp[i][j]
    return M


def christoffel_bias(p, q, v):
    """H_i = sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) v_j v_k with dM/dq from AutoDiff."""
    n = p.num_positions
    q_ad = InitializeAutoDiff(q).reshape(-1)
    M_ad = MassMatrix(p, q_ad)
    dM = ExtractGradient(M_ad.reshape(-1)).reshape(n, n, n)  # [i, j, k] = dM_ij / dq_k
    return np.einsum("ijk,j,k->i", dM, v, v) - 0.5 * np.einsum("jki,j,k->i", dM, v, v)


# ---------------------------------------------------------------------------------------------
# 1. Structure, M(q), c(q, v)
# ---------------------------------------------------------------------------------------------


def test_ports_sizes_and_protocol():
    plant = FlexibleArm()
    assert plant.num_input_ports() == 1 and plant.num_output_ports() == 2
    assert plant.GetInputPort("u").size() == 2
    assert plant.GetOutputPort("state").size() == 12
    assert plant.GetOutputPort("y").size() == 2
    assert plant.get_u_input_port().get_name() == "u"
    assert plant.get_y_output_port().get_name() == "y"
    assert plant.get_state_output_port().get_name() == "state"
    context = plant.CreateDefaultContext()
    assert context.num_continuous_states() == 12
    assert context.get_continuous_state().num_q() == 6
    assert context.get_continuous_state().num_v() == 6
    assert plant.params() == THESIS
    assert IsMechanicalModel(plant)
    assert plant.num_positions() == 6
    np.testing.assert_array_equal(plant.InputMatrix(), np.vstack([np.eye(2), np.zeros((4, 2))]))
    np.testing.assert_array_equal(plant.OutputMatrix(),
                                  [[1, 0, 1, 1, 0, 0], [0, 1, 0, 0, 1, 1]])  # (6.33), l = 1
    # Outputs at a state.
    rng = np.random.default_rng(0)
    q, v = random_state(rng, THESIS)
    context.SetContinuousState(np.concatenate([q, v]))
    np.testing.assert_allclose(plant.GetOutputPort("state").Eval(context), np.r_[q, v])
    np.testing.assert_allclose(plant.GetOutputPort("y").Eval(context),
                               [q[0] + q[2] + q[3], q[1] + q[4] + q[5]], rtol=1e-15)
    # y does not depend on u (no algebraic loop).
    assert not plant.HasDirectFeedthrough(0, 1)


def test_parameters_two_link_names_and_validation():
    assert TwoLinkParams.names() == ("l1", "l2", "rho1", "rho2", "EI1", "EI2", "m_e1", "m_e2",
                                     "i_b1", "i_b2", "alpha_d")
    assert TwoLinkParams().ToArmParams() == THESIS
    tl = TwoLinkParams(EI1=2.0, i_b2=0.1, alpha_d=0.0)
    p = tl.ToArmParams(kinematics="exact", num_modes=(1, 3))
    assert p.EI == (2.0, 0.4375) and p.i_b == (0.2, 0.1) and p.alpha_d == (0.0, 0.0)
    assert p.num_modes == (1, 3) and p.num_positions == 6 and p.kinematics == "exact"
    assert TwoLinkParams.FromArmParams(p) == tl
    assert THESIS.num_modes == (2, 2) and THESIS.alpha_d == (0.01, 0.01)
    assert FlexibleArmParams(l=[1, 2], rho=[1, 1], EI=[1, 1], m_e=[0, 0], i_b=[0, 0]).l == (1., 2.)
    with pytest.raises(ValueError, match="rho has 1"):
        FlexibleArmParams(rho=(0.3,))
    with pytest.raises(ValueError, match="kinematics"):
        FlexibleArmParams(kinematics="approx")
    with pytest.raises(ValueError, match="output"):
        FlexibleArmParams(output="tip")
    with pytest.raises(ValueError, match="num_modes"):
        FlexibleArmParams(num_modes=-1)
    with pytest.raises(ValueError, match="l must"):
        FlexibleArmParams(l=(1.0, 0.0))
    with pytest.raises(ValueError, match="scale"):
        FlexibleArmParams(mode_scale="unit")
    with pytest.raises(TypeError):
        FlexibleArm(TwoLinkParams())


@pytest.mark.parametrize("params", [THESIS, EXACT], ids=["thesis", "exact"])
def test_mass_matrix_spd_on_grid(params):
    rng = np.random.default_rng(1)
    for _ in range(50):
        q, _ = random_state(rng, params, q_scale=0.3)
        M = MassMatrix(params, q)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-15)
        assert np.linalg.eigvalsh(M).min() > 1e-5


def test_mass_matrix_matches_thesis_equations_6_13_to_6_18():
    rng = np.random.default_rng(2)
    for params in [THESIS, dataclasses.replace(THESIS, l=(0.7, 1.3), num_modes=(3, 1))]:
        n = params.num_positions
        for _ in range(5):
            q, _ = random_state(rng, params, q_scale=0.2)
            M_ref = quadratic_form_matrix(
                lambda vd, q=q, p=params: thesis_kinetic_energy(p, q, vd), n)
            np.testing.assert_allclose(MassMatrix(params, q), M_ref, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("params", [
    EXACT,
    FlexibleArmParams(l=(0.6, 0.9, 1.1), rho=(0.5, 0.3, 0.2), EI=(3, 2, 1), m_e=(0.1, 0.2, 0.05),
                      i_b=(0.01, 0.02, 0.03), num_modes=(2, 1, 3), mode_kind="clamped_free",
                      mode_scale="tip", kinematics="exact"),
], ids=["default", "3link_clamped_free"])
def test_exact_mass_matrix_matches_position_jacobians(params):
    rng = np.random.default_rng(3)
    for _ in range(3):
        q, _ = random_state(rng, params, q_scale=0.2)
        np.testing.assert_allclose(MassMatrix(params, q), exact_mass_matrix_fd(params, q),
                                   rtol=1e-7, atol=1e-8)
    # The two kinematics agree at zero deflection (DESIGN.md).
    q[params.num_links:] = 0.0
    np.testing.assert_allclose(MassMatrix(params, q),
                               MassMatrix(dataclasses.replace(params, kinematics="thesis"), q),
                               rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("params", [
    THESIS, EXACT,
    FlexibleArmParams(l=(0.6, 0.9, 1.1), rho=(0.5, 0.3, 0.2), EI=(3, 2, 1), m_e=(0.1, 0.2, 0.05),
                      i_b=(0.01, 0.02, 0.03), num_modes=(2, 1, 3), mode_kind="clamped_free",
                      mode_scale="tip"),
], ids=["thesis", "exact", "3link_thesis"])
def test_bias_term_is_lagrangian(params):
    """c = Christoffel(M) v v + K q + C v: the bias is that of the Lagrangian 1/2 v^T M v - PE."""
    rng = np.random.default_rng(4)
    K, C = StiffnessMatrix(params), DampingMatrix(params)
    for _ in range(10):
        q, v = random_state(rng, params, q_scale=0.3)
        ref = christoffel_bias(params, q, v) + K @ q + C @ v
        np.testing.assert_allclose(BiasTerm(params, q, v), ref, rtol=1e-12,
                                   atol=1e-12 * np.abs(ref).max())


def test_stiffness_damping_io_and_energies():
    K, C = StiffnessMatrix(THESIS), DampingMatrix(THESIS)
    Kq = np.zeros((4, 4))
    Kq[:2, :2] = 3.9375 * np.array([[4, 6], [6, 12]])
    Kq[2:, 2:] = 0.4375 * np.array([[4, 6], [6, 12]])
    np.testing.assert_allclose(K[2:, 2:], Kq, rtol=1e-15)
    assert np.all(K[:2] == 0) and np.all(K[:, :2] == 0)
    np.testing.assert_allclose(C, 0.01 * K, rtol=1e-15)
    np.testing.assert_array_equal(InputMatrix(THESIS), np.vstack([np.eye(2), np.zeros((4, 2))]))
    rng = np.random.default_rng(5)
    q, v = random_state(rng, THESIS)
    assert KineticEnergy(THESIS, q, v) == pytest.approx(0.5 * v @ MassMatrix(THESIS, q) @ v,
                                                        rel=1e-14)
    assert PotentialEnergy(THESIS, q) == pytest.approx(0.5 * q @ K @ q, rel=1e-14)
    u = np.array([0.3, -0.2])
    vdot = ForwardDynamics(THESIS, q, v, u)
    np.testing.assert_allclose(MassMatrix(THESIS, q) @ vdot + BiasTerm(THESIS, q, v),
                               InputMatrix(THESIS) @ u, atol=1e-12)


def test_outputs_and_geometry():
    rng = np.random.default_rng(6)
    p_atan = dataclasses.replace(THESIS, output="arctan", l=(0.8, 1.2))
    q, _ = random_state(rng, p_atan, q_scale=0.2)
    w1, w2 = q[2] + q[3], q[4] + q[5]  # (z/l)^(j+1) = 1 at the tip
    np.testing.assert_allclose(TipAngles(p_atan, q),
                               [q[0] + np.arctan(w1 / 0.8), q[1] + np.arctan(w2 / 1.2)], rtol=1e-14)
    p_lin = dataclasses.replace(p_atan, output="linear")
    np.testing.assert_allclose(TipAngles(p_lin, q), OutputMatrix(p_lin) @ q, rtol=1e-15)
    # Geometry: the polylines end at the tips; straight links at q_flex = 0.
    tips = TipPositions(p_lin, q)
    lines = LinkPolylines(p_lin, q, num_points=11)
    assert len(lines) == 2 and lines[0].shape == (11, 2)
    np.testing.assert_allclose(lines[0][-1], tips[0], atol=1e-15)
    np.testing.assert_allclose(lines[1][0], tips[0], atol=1e-15)
    np.testing.assert_allclose(lines[1][-1], tips[1], atol=1e-15)
    np.testing.assert_allclose(lines[0][0], [0, 0], atol=1e-15)
    pts, _ = world_points(p_lin, q, [[0.8], [0.6]])
    np.testing.assert_allclose(tips[0], pts[0][0], atol=1e-14)
    np.testing.assert_allclose(lines[1][5], pts[1][0], atol=1e-14)
    q0 = np.array([0.0, np.pi / 2, 0, 0, 0, 0])
    np.testing.assert_allclose(TipPositions(p_lin, q0), [[0.8, 0], [0.8, 1.2]], atol=1e-15)
    # The tip angle of the small-deflection output (6.31) is the angle of the chord.
    q_small = q0.copy()
    q_small[4:] = [1e-4, -3e-5]
    ang = np.arctan2(*(TipPositions(p_lin, q_small)[1] - [0.8, 0])[::-1])
    assert TipAngles(p_lin, q_small)[1] == pytest.approx(ang, abs=1e-8)
    # A base pose moves everything rigidly.
    X = (0.3, -0.2, 0.4)
    R = np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
    np.testing.assert_allclose(TipPositions(p_lin, q, base_pose=X), tips @ R.T + X[:2],
                               atol=1e-14)


# ---------------------------------------------------------------------------------------------
# 2. Energy and power
# ---------------------------------------------------------------------------------------------


def _energy(params, x):
    n = params.num_positions
    return KineticEnergy(params, x[:n], x[n:]) + PotentialEnergy(params, x[:n])


def simulate_energy_drift(params, x0, t_final, accuracy=1e-10, num_samples=5):
    plant = FlexibleArm(params)
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    plant.GetInputPort("u").FixValue(context, np.zeros(params.num_links))
    context.SetContinuousState(x0)
    integrator = ResetIntegratorFromFlags(simulator, "runge_kutta5", 0.1)
    integrator.set_target_accuracy(accuracy)
    E0 = _energy(params, x0)
    drift = 0.0
    for t in np.linspace(0, t_final, num_samples + 1)[1:]:
        simulator.AdvanceTo(t)
        x = context.get_continuous_state_vector().CopyToVector()
        drift = max(drift, abs(_energy(params, x) - E0) / E0)
    moved = np.linalg.norm(x - x0)
    return drift, moved


@pytest.mark.parametrize("kinematics", ["thesis", "exact"])
def test_undamped_energy_conservation(kinematics):
    params = dataclasses.replace(THESIS, alpha_d=0.0, kinematics=kinematics)
    x0 = np.array([0.3, 0.8, 0.02, -0.01, 0.05, -0.03, 1.0, -0.5, 0.1, 0.2, -0.3, 0.1])
    drift, moved = simulate_energy_drift(params, x0, 1.0)
    assert moved > 0.5
    assert drift < 1e-9


class _Power(LeafSystem):
    """p = u . thetadot - v^T C v (the rate of change of KE + PE)."""

    def __init__(self, params):
        super().__init__()
        self._p = params
        n, N = params.num_positions, params.num_links
        self._x = self.DeclareVectorInputPort("state", 2 * n)
        self._u = self.DeclareVectorInputPort("u", N)
        self.DeclareVectorOutputPort("p", 1, self._Calc)

    def _Calc(self, context, out):
        n, N = self._p.num_positions, self._p.num_links
        x, u = self._x.Eval(context), self._u.Eval(context)
        v = x[n:]
        out.SetFromVector([u @ v[:N] - v @ DampingMatrix(self._p) @ v])


@pytest.mark.parametrize("kinematics", ["thesis", "exact"])
def test_power_balance_with_damping_and_input(kinematics):
    params = dataclasses.replace(THESIS, alpha_d=0.02, kinematics=kinematics)
    builder = DiagramBuilder()
    plant = builder.AddSystem(FlexibleArm(params))
    torque = builder.AddSystem(Sine([0.2, -0.1], [3.0, 5.0], [0.0, 0.5]))
    power = builder.AddSystem(_Power(params))
    work = builder.AddSystem(Integrator(1))
    builder.Connect(torque.get_output_port(0), plant.GetInputPort("u"))
    builder.Connect(torque.get_output_port(0), power.GetInputPort("u"))
    builder.Connect(plant.GetOutputPort("state"), power.GetInputPort("state"))
    builder.Connect(power.GetOutputPort("p"), work.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 0.1).set_target_accuracy(1e-10)
    context = simulator.get_mutable_context()
    x0 = np.array([0.1, 0.5, 0.01, -0.02, 0.03, 0.0, 0.5, -0.2, 0.0, 0.1, 0.0, -0.1])
    plant_context = plant.GetMyContextFromRoot(context)
    plant_context.SetContinuousState(x0)
    E0 = _energy(params, x0)
    simulator.AdvanceTo(1.5)
    x = plant_context.get_continuous_state_vector().CopyToVector()
    W = work.GetMyContextFromRoot(context).get_continuous_state_vector().GetAtIndex(0)
    dE = _energy(params, x) - E0
    assert abs(dE) > 0.05  # the input and the damping do change the energy
    # The quadrature state W is the least accurately integrated one (its error is ~1e-7 relative
    # at this accuracy, 4e-9 at 1e-12); the pointwise identity below is exact.
    assert dE == pytest.approx(W, rel=1e-6)


@pytest.mark.parametrize("params", [THESIS, EXACT, dataclasses.replace(THESIS, num_modes=(3, 1),
                                                                      mode_kind="clamped_free")],
                         ids=["thesis", "exact", "clamped_free"])
def test_power_balance_pointwise(params):
    """dE/dt = grad E(x) . f(x, u) equals u . thetadot - v^T C v at every state."""
    n, N = params.num_positions, params.num_links
    rng = np.random.default_rng(12)
    C = DampingMatrix(params)
    for _ in range(10):
        q, v = random_state(rng, params, q_scale=0.3)
        u = rng.standard_normal(N)
        x_ad = InitializeAutoDiff(np.r_[q, v]).reshape(-1)
        E = KineticEnergy(params, x_ad[:n], x_ad[n:]) + PotentialEnergy(params, x_ad[:n])
        gradE = E.derivatives()
        f = np.r_[v, ForwardDynamics(params, q, v, u)]
        power = u @ v[:N] - v @ C @ v
        assert gradE @ f == pytest.approx(power, abs=1e-11 * np.abs(gradE).max())


# ---------------------------------------------------------------------------------------------
# 3. Rigid limit against MultibodyPlant
# ---------------------------------------------------------------------------------------------


def _rigid_body_inertia(mass, com_x, izz_about_origin):
    # Planar rotation about z: only the mass, the COM and Izz matter; Iyy = Izz, small Ixx keep
    # the inertia physically valid.
    G = izz_about_origin / mass
    return SpatialInertia(mass, [com_x, 0.0, 0.0], UnitInertia(1e-3 * G, G, G))


def make_rigid_double_pendulum(p):
    plant = MultibodyPlant(0.0)
    bodies = []
    for i in range(2):
        l, rho, me, ib = p.l[i], p.rho[i], p.m_e[i], p.i_b[i]
        mass = rho * l + me
        com = (rho * l * l / 2 + me * l) / mass
        izz = ib + rho * l**3 / 3 + me * l**2
        bodies.append(plant.AddRigidBody(f"link{i + 1}", _rigid_body_inertia(mass, com, izz)))
    j1 = plant.AddJoint(RevoluteJoint("theta1", plant.world_frame(), bodies[0].body_frame(),
                                      [0, 0, 1]))
    elbow = plant.AddFrame(FixedOffsetFrame("elbow", bodies[0].body_frame(),
                                            RigidTransform([p.l[0], 0, 0])))
    j2 = plant.AddJoint(RevoluteJoint("theta2", elbow, bodies[1].body_frame(), [0, 0, 1]))
    plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
    plant.Finalize()
    return plant, j1, j2


def test_rigid_limit_matches_multibody_plant():
    p = dataclasses.replace(THESIS, num_modes=0, l=(1.1, 0.7))
    plant, j1, j2 = make_rigid_double_pendulum(p)
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(7)
    for _ in range(30):
        q = rng.uniform(-np.pi, np.pi, 2)
        v = rng.standard_normal(2) * 3
        j1.set_angle(context, q[0])
        j2.set_angle(context, q[1])
        j1.set_angular_rate(context, v[0])
        j2.set_angular_rate(context, v[1])
        idx = [j1.velocity_start(), j2.velocity_start()]
        M_mbp = plant.CalcMassMatrix(context)[np.ix_(idx, idx)]
        c_mbp = plant.CalcBiasTerm(context)[idx]
        for kin in ("thesis", "exact"):
            pk = dataclasses.replace(p, kinematics=kin)
            np.testing.assert_allclose(MassMatrix(pk, q), M_mbp, rtol=1e-12, atol=1e-10)
            np.testing.assert_allclose(BiasTerm(pk, q, v), c_mbp, rtol=1e-12, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# 4. AutoDiff and scalar conversion
# ---------------------------------------------------------------------------------------------


def _xdot(plant, context, x, u):
    context.SetContinuousState(x)
    plant.GetInputPort("u").FixValue(context, u)
    return plant.EvalTimeDerivatives(context).CopyToVector()


@pytest.mark.parametrize("params", [THESIS, EXACT], ids=["thesis", "exact"])
def test_autodiff_jacobians_match_central_differences(params):
    n, N = params.num_positions, params.num_links
    plant = FlexibleArm(params)
    plant_ad = plant.ToAutoDiffXd()
    ctx, ctx_ad = plant.CreateDefaultContext(), plant_ad.CreateDefaultContext()
    rng = np.random.default_rng(8)
    for _ in range(3):
        q, v = random_state(rng, params, q_scale=0.1)
        x, u = np.r_[q, v], rng.standard_normal(N)
        xu = InitializeAutoDiff(np.r_[x, u]).reshape(-1)
        ctx_ad.SetContinuousState(xu[:2 * n])
        plant_ad.GetInputPort("u").FixValue(ctx_ad, xu[2 * n:])
        f_ad = plant_ad.EvalTimeDerivatives(ctx_ad).CopyToVector()
        J_ad = ExtractGradient(f_ad)
        h = 1e-6
        J_fd = np.zeros_like(J_ad)
        for k in range(2 * n + N):
            e = np.zeros(2 * n + N)
            e[k] = h
            fp = _xdot(plant, ctx, (x + e[:2 * n]), u + e[2 * n:])
            fm = _xdot(plant, ctx, (x - e[:2 * n]), u - e[2 * n:])
            J_fd[:, k] = (fp - fm) / (2 * h)
        scale = np.abs(J_ad).max()
        np.testing.assert_allclose(J_ad, J_fd, rtol=0, atol=1e-7 * scale)
        # The values agree with the float plant.
        f = _xdot(plant, ctx, x, u)
        np.testing.assert_allclose([fi.value() for fi in f_ad], f, rtol=0,
                                   atol=1e-12 * np.abs(f).max())


def test_scalar_conversion_keeps_parameters():
    params = FlexibleArmParams(l=(0.9, 1.2), rho=(0.4, 0.2), EI=(2.0, 1.0), m_e=(0.3, 0.05),
                               i_b=(0.1, 0.02), alpha_d=0.03, num_modes=(1, 2),
                               mode_kind="clamped_free", mode_scale="tip", kinematics="exact",
                               output="arctan")
    plant = FlexibleArm(params)
    ad, sym = plant.ToAutoDiffXd(), plant.ToSymbolic()
    assert ad.params() == params and sym.params() == params
    assert ad.ToSymbolic().params() == params
    assert sym.GetInputPort("u").size() == 2 and sym.GetOutputPort("y").size() == 2
    # Symbolic evaluation at a numeric state equals the float result.
    rng = np.random.default_rng(9)
    q, v = random_state(rng, params)
    u = np.array([0.2, -0.4])
    ctx_f = plant.CreateDefaultContext()
    ref = _xdot(plant, ctx_f, np.r_[q, v], u)
    ctx_s = sym.CreateDefaultContext()
    ctx_s.SetContinuousState([Expression(x) for x in np.r_[q, v]])
    sym.GetInputPort("u").FixValue(ctx_s, [Expression(x) for x in u])
    f_s = sym.EvalTimeDerivatives(ctx_s).CopyToVector()
    np.testing.assert_allclose([f.Evaluate() for f in f_s], ref, rtol=1e-12, atol=1e-12)
    ctx_f.SetContinuousState(np.r_[q, v])
    y_s = sym.GetOutputPort("y").Eval(ctx_s)
    np.testing.assert_allclose([y.Evaluate() for y in y_s],
                               plant.GetOutputPort("y").Eval(ctx_f), rtol=1e-14)


def test_symbolic_model_with_variables():
    """One link, one mode, exact kinematics: the symbolic xdot evaluates to the float one."""
    params = FlexibleArmParams(l=(1.0,), rho=(0.5,), EI=(2.0,), m_e=(0.1,), i_b=(0.05,),
                               num_modes=1, kinematics="exact")
    sym = FlexibleArm_[Expression](params)
    xs = [Variable(f"x{i}") for i in range(4)]
    us = Variable("u")
    ctx = sym.CreateDefaultContext()
    ctx.SetContinuousState([Expression(x) for x in xs])
    sym.GetInputPort("u").FixValue(ctx, [Expression(us)])
    f = sym.EvalTimeDerivatives(ctx).CopyToVector()
    vals = {xs[0]: 0.3, xs[1]: 0.05, xs[2]: -1.0, xs[3]: 0.4, us: 0.7}
    num = [fi.Evaluate(vals) for fi in f]
    ref = ForwardDynamics(params, np.array([0.3, 0.05]), np.array([-1.0, 0.4]), np.array([0.7]))
    np.testing.assert_allclose(num, np.r_[-1.0, 0.4, ref], rtol=1e-12)


def test_drake_linearize_matches_linearize_at_rest():
    plant = FlexibleArm()
    context = plant.CreateDefaultContext()
    context.SetContinuousState(np.r_[Q_EQ, np.zeros(6)])
    plant.GetInputPort("u").FixValue(context, np.zeros(2))
    lin = Linearize(plant, context, input_port_index=plant.GetInputPort("u").get_index(),
                    output_port_index=plant.GetOutputPort("y").get_index())
    A, B, C = LinearizeAtRest(THESIS, Q_EQ)
    np.testing.assert_allclose(lin.A(), A, rtol=0, atol=1e-12 * np.abs(A).max())
    np.testing.assert_allclose(lin.B(), B, atol=1e-12)
    np.testing.assert_allclose(lin.C(), C, atol=1e-15)
    assert isinstance(lin, LinearSystem)


# ---------------------------------------------------------------------------------------------
# 5. Other sizes
# ---------------------------------------------------------------------------------------------


def _arm(N, M, kind, kinematics):
    rho = (0.4, 0.2, 0.1)[:N]
    return FlexibleArmParams(l=(1.0, 0.8, 0.6)[:N], rho=rho, EI=(2.0, 1.0, 0.5)[:N],
                             m_e=(0.1, 0.05, 0.02)[:N], i_b=(0.05, 0.02, 0.01)[:N], alpha_d=0.0,
                             num_modes=M, mode_kind=kind, mode_scale="tip",
                             kinematics=kinematics)


CASES = [(1, 1, "polynomial", "thesis"), (1, 2, "polynomial", "exact"),
         (1, 3, "clamped_free", "exact"), (2, 2, "clamped_free", "exact"),
         (2, 1, "clamped_free", "thesis"), (2, 3, "polynomial", "exact"),
         (3, 1, "polynomial", "exact"), (3, 2, "clamped_free", "thesis"),
         (3, (1, 3, 2), "clamped_free", "exact"),
         pytest.param(3, 3, "polynomial", "thesis", marks=pytest.mark.slow)]


@pytest.mark.parametrize("N,M,kind,kinematics", CASES)
def test_other_arms_spd_and_energy(N, M, kind, kinematics):
    params = _arm(N, M, kind, kinematics)
    n = params.num_positions
    assert n == N + (sum(M) if isinstance(M, tuple) else N * M)
    plant = FlexibleArm(params)
    assert plant.GetInputPort("u").size() == N and plant.GetOutputPort("state").size() == 2 * n
    rng = np.random.default_rng(10 + N)
    for _ in range(10):
        q, _ = random_state(rng, params, q_scale=0.2)
        assert np.linalg.eigvalsh(MassMatrix(params, q)).min() > 0
    q, v = random_state(rng, params, q_scale=0.02)
    drift, moved = simulate_energy_drift(params, np.r_[q, 0.5 * v], 0.1, num_samples=2)
    assert moved > 0.03
    assert drift < 1e-9


def test_floating_base_terms():
    """Arm on a moving base: fixing the base recovers the fixed arm; the mass matrix is that of
    the exact kinematics of the moved points; momentum-like invariance under base translation."""
    params = dataclasses.replace(EXACT, num_modes=(2, 1), mode_kind="clamped_free",
                                 mode_scale="tip")
    base = FloatingBase(offset=(0.3, -0.1), angle=np.pi / 2)
    rng = np.random.default_rng(11)
    n = params.num_positions
    for _ in range(5):
        q, v = random_state(rng, params, q_scale=0.2)
        xb = np.r_[rng.standard_normal(2), rng.uniform(-np.pi, np.pi)]
        qf = np.r_[xb, q]
        Mf, Hf = ArmInertialTerms(params, qf, np.r_[np.zeros(3), v], base)
        # Base at rest: the arm rows/columns equal the fixed arm with theta_1 shifted.
        q_shift = q.copy()
        q_shift[0] += xb[2] + np.pi / 2
        M0, H0 = ArmInertialTerms(params, q_shift, v)
        np.testing.assert_allclose(Mf[3:, 3:], M0, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Hf[3:], H0, rtol=1e-12, atol=1e-12)
        # Base translation block: total arm mass.
        m_tot = sum(r * l + me for r, l, me in zip(params.rho, params.l, params.m_e, strict=True))
        np.testing.assert_allclose(Mf[:2, :2], m_tot * np.eye(2), rtol=1e-13)
        # Lagrangian structure with a moving base too (Christoffel check with AutoDiff).
        vf = np.r_[rng.standard_normal(3), v]
        qa = InitializeAutoDiff(qf).reshape(-1)
        dM = ExtractGradient(ArmInertialTerms(params, qa, vf, base)[0].reshape(-1))
        dM = dM.reshape(n + 3, n + 3, n + 3)
        ref = np.einsum("ijk,j,k->i", dM, vf, vf) - 0.5 * np.einsum("jki,j,k->i", dM, vf, vf)
        np.testing.assert_allclose(ArmInertialTerms(params, qf, vf, base)[1], ref, rtol=1e-11,
                                   atol=1e-11 * np.abs(ref).max())
    assert isinstance(Mf[0, 0], float)


# ---------------------------------------------------------------------------------------------
# 6. The symbolic results of Sec. 6.3
# ---------------------------------------------------------------------------------------------


def thesis_A1(m, me, ib, l):
    """(6.55) with i_b/12 read as i_b/l^2."""
    r = ib / l**2
    return np.array([
        [37 / 60 * m + 2 * me + 2 * r, 5 / 4 * m + 4 * me + 4 * r, -m / 6 - 2 * r,
         -4 / 15 * m - 2 * r],
        [29 / 30 * m + 3 * me + 3 * r, 68 / 35 * m + 6 * me + 6 * r, -m / 4 - 3 * r,
         -2 / 5 * m - 3 * r],
        [m / 4 + me, m / 2 + 2 * me, -m / 20, -m / 12],
        [m / 5 + me, 2 / 5 * m + 2 * me, -m / 30, -2 / 35 * m],
    ])


def identical_links(m, e, me, ib, l, me1=0.37, ib1=0.11, alpha_d=0.01):
    """Two identical links (Sec. 6.4.2): m = rho l, e = EI; m_e, i_b of link two; link one's own
    tip mass and hub inertia are arbitrary (they do not enter A1)."""
    return FlexibleArmParams(l=(l, l), rho=(m / l, m / l), EI=(e, e), m_e=(me1, me), i_b=(ib1, ib),
                             alpha_d=alpha_d)


PARAM_SETS = [(1.0, 1.0, 0.0, 0.0, 1.0), (0.3, 3.9375, 0.15, 0.2, 1.0),
              (0.7, 2.0, 0.4, 0.05, 1.6), (2.0, 0.5, 0.1, 0.3, 0.5)]


@pytest.mark.parametrize("m,e,me,ib,l", PARAM_SETS)
def test_A1_A3_and_determinants(m, e, me, ib, l):
    p = identical_links(m, e, me, ib, l)
    A1, A2, A3 = LinearizedZeroDynamicsMatrices(p, Y_EQ)
    np.testing.assert_allclose(A1, thesis_A1(m, me, ib, l), rtol=1e-13, atol=1e-15)
    blk = e / l**3 * np.array([[4.0, 6.0], [6.0, 12.0]])
    np.testing.assert_allclose(A3, scipy.linalg.block_diag(blk, blk), rtol=1e-14)  # (6.56)
    np.testing.assert_allclose(A2, 0.01 * A3, rtol=1e-14)
    assert np.linalg.det(A3) == pytest.approx(144 * e**4 / l**12, rel=1e-12)  # (6.57)
    r = ib / l**2
    det_658 = -(m**4 / 13230000 + 13 / 10584000 * m**3 * me + 13 / 529200 * m**3 * r
                + 13 / 44100 * m**2 * me * r)
    assert np.linalg.det(A1) == pytest.approx(det_658, rel=1e-10)  # (6.58), corrected
    if r > 0:  # the printed 13/5292000 does not match
        det_printed = det_658 + (13 / 529200 - 13 / 5292000) * m**3 * r
        assert abs(np.linalg.det(A1) - det_printed) > 1e-3 * abs(det_658)
    assert np.linalg.det(A1) < 0


def test_A1_independent_of_link_one_tip_mass_and_hub():
    A1a = LinearizedZeroDynamicsMatrices(identical_links(0.3, 1, 0.1, 0.2, 1, 0.0, 0.0), Y_EQ)[0]
    A1b = LinearizedZeroDynamicsMatrices(identical_links(0.3, 1, 0.1, 0.2, 1, 0.9, 0.4), Y_EQ)[0]
    np.testing.assert_allclose(A1a, A1b, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("m,e", [(1.0, 1.0), (0.3, 3.9375), (2.5, 0.2)])
def test_characteristic_polynomial_6_63(m, e):
    p = identical_links(m, e, 0.0, 0.0, 1.0)
    A1, _, A3 = LinearizedZeroDynamicsMatrices(p, Y_EQ)
    coeffs = np.poly(e / m * A1 @ np.linalg.inv(A3))
    ref = [1, -Fraction(61, 420), -Fraction(331, 2116800), Fraction(127, 42336000),
           -Fraction(1, 1905120000)]
    np.testing.assert_allclose(coeffs, [float(c) for c in ref], rtol=1e-10, atol=1e-17)
    roots = np.roots([float(c) for c in ref])
    assert np.all(np.abs(roots.imag) < 1e-12)  # all four roots real: hyperbolic for alpha_d > 0


# ---------------------------------------------------------------------------------------------
# 7. Open-loop eigenvalues and invariant zeros at y = [0, 90 deg]
# ---------------------------------------------------------------------------------------------

OPEN_LOOP_REF = [-31.563 + 72.914j, -10.695 + 44.995j, -0.444 + 9.416j, -0.155 + 5.560j]


def assert_same_spectrum(a, b, tol):
    """Each value of ``a`` matches a distinct value of ``b`` within ``tol`` (relative)."""
    a, b = list(np.asarray(a)), list(np.asarray(b))
    assert len(a) == len(b)
    for z in a:
        k = int(np.argmin([abs(z - w) for w in b]))
        assert abs(z - b[k]) <= tol * max(1.0, abs(z)), (z, b[k])
        b.pop(k)


def test_open_loop_eigenvalues():
    A, _, _ = LinearizeAtRest(THESIS, Q_EQ)
    ev = np.linalg.eigvals(A)
    assert np.sum(np.abs(ev) < 1e-8) == 4
    osc = ev[np.abs(ev) >= 1e-8]
    ref = np.array(OPEN_LOOP_REF + [z.conjugate() for z in OPEN_LOOP_REF])
    # Printed to 3 decimals (5.560 is 5.55946 rounded twice, via 5.5595).
    assert np.max(np.abs(np.sort_complex(osc) - np.sort_complex(ref))) < 1e-3
    # With C = alpha_d K every damped pair has Re = -alpha_d |lambda|^2 / 2 (DESIGN.md).
    np.testing.assert_allclose(osc.real, -0.01 * np.abs(osc) ** 2 / 2, rtol=1e-9)
    # Undamped frequencies 79.45, 46.25, 9.43, 5.56 rad/s.
    A0, _, _ = LinearizeAtRest(dataclasses.replace(THESIS, alpha_d=0.0), Q_EQ)
    w = np.sort(np.abs(np.linalg.eigvals(A0)))[4::2]
    np.testing.assert_allclose(w, [5.56, 9.43, 46.25, 79.45], atol=5e-3)


def invariant_zeros(A, B, C):
    """Finite generalized eigenvalues of the Rosenbrock pencil [[A - sI, B], [C, 0]]."""
    n, m = B.shape
    p = C.shape[0]
    P = np.block([[A, B], [C, np.zeros((p, m))]])
    E = scipy.linalg.block_diag(np.eye(n), np.zeros((p, m)))
    w = scipy.linalg.eig(P, E, right=False)
    return w[np.isfinite(w) & (np.abs(w) < 1e8)]


def test_invariant_zeros_and_zero_dynamics():
    A, B, C = LinearizeAtRest(THESIS, Q_EQ)
    z = invariant_zeros(A, B, C)
    assert len(z) == 8  # 12 states - relative degree (2, 2)
    assert np.sum(z.real < 0) == 5 and np.sum(z.real > 0) == 3
    # The zeros are the eigenvalues of the linearized zero dynamics (6.54).
    A1, A2, A3 = LinearizedZeroDynamicsMatrices(THESIS, Y_EQ)
    Z = np.block([[np.zeros((4, 4)), np.eye(4)],
                  [-np.linalg.solve(A1, A3), -np.linalg.solve(A1, A2)]])
    assert_same_spectrum(z, np.linalg.eigvals(Z), 1e-8)
    # alpha_d = 0: a pair on the imaginary axis (not hyperbolic), the rest real +- pairs.
    A0, B0, C0 = LinearizeAtRest(dataclasses.replace(THESIS, alpha_d=0.0), Q_EQ)
    z0 = invariant_zeros(A0, B0, C0)
    assert len(z0) == 8
    on_axis = z0[np.abs(z0.real) < 1e-6 * np.abs(z0).max()]
    assert len(on_axis) == 2 and np.all(np.abs(on_axis.imag) > 1.0)
    assert np.sum(z0.real > 1e-3) == 3 and np.sum(z0.real < -1e-3) == 3
