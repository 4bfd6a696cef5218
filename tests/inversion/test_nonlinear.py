"""Nonlinear stable inversion (issue 3): the "min_energy" (Sec. 3.2) and "sweep" (Appendix A)
methods on two nonlinear non-minimum-phase benchmarks written here (not the project's robots):

- a cart-pole balancing upright with the non-collocated output ``y = x_c + L theta`` (open-loop
  unstable, generic TemplateSystem: no mechanical protocol), inverted by min_energy through Drake
  AutoDiff or a batch hook, replayed through the pre-stabilized plant of Approach I;
- a 2-DOF mass-spring chain with a configuration-dependent inertia coupling ``mu(q)``, a cubic
  spring, a constant load ``G`` (drift) and the non-collocated output ``y = q1 - 2 q2``: both
  methods apply, and the decoupling matrix is singular at ``y = 2``.
"""

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import ContinuousStateIndex, DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import (
    Adder,
    Linearize,
    LogVectorOutput,
    MatrixGain,
    TrajectorySource,
)
from pydrake.systems.scalar_conversion import TemplateSystem

import drake_stableinv as dsi
from drake_stableinv.inversion.api import METHODS
from drake_stableinv.inversion.nonlinear import ScaledReference
from drake_stableinv.inversion.reference_dynamics import (
    MechanicalReferenceDynamics,
    SystemReferenceDynamics,
)
from drake_stableinv.inversion.sweep import SplitBoundaryRows
from drake_stableinv.trajectories import Cycloidal, Quintic

# ------------------------------------------------------------------------------------------
# benchmark systems
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TwoMassParams:
    """2-DOF chain: ``M(q) = [[m1, mu], [mu, m2]]``, ``mu = -kappa (q1 - 2 q2)``; springs ``k1``
    (mass 1 to ground), ``k12`` + cubic ``k3`` (between the masses); dampers ``b1``, ``b2``; a
    constant load ``G`` on mass 1; force ``u`` on mass 1; output ``y = q1 - c q2``."""

    m1: float = 1.0
    m2: float = 1.0
    k1: float = 2.0
    k12: float = 4.0
    k3: float = 1.0
    b1: float = 0.3
    b2: float = 0.2
    kappa: float = 0.25
    G: float = 0.0
    c: float = 2.0


def TwoMassMassMatrix(p, q):
    mu = -p.kappa * (q[0] - 2.0 * q[1])
    one = q[0] * 0.0 + 1.0
    return np.array([[p.m1 * one, mu], [mu, p.m2 * one]])


def TwoMassBias(p, q, v):
    """Lagrange's equations of T = 1/2 v^T M(q) v (Coriolis terms from dmu/dq)."""
    mud = -p.kappa * (v[0] - 2.0 * v[1])
    d = q[0] - q[1]
    spring = p.k12 * d + p.k3 * d * d * d
    c1 = mud * v[1] + p.kappa * v[0] * v[1] + p.k1 * q[0] + spring + p.G + p.b1 * v[0]
    c2 = mud * v[0] - 2.0 * p.kappa * v[0] * v[1] - spring + p.b2 * v[1]
    return np.array([c1, c2])


def TwoMassAccelerations(p, q, v, u):
    M = TwoMassMassMatrix(p, q)
    c = TwoMassBias(p, q, v)
    r1, r2 = u - c[0], -c[1]
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return np.array([(M[1, 1] * r1 - M[0, 1] * r2) / det, (-M[1, 0] * r1 + M[0, 0] * r2) / det])


@TemplateSystem.define("TwoMassPlant_")
def TwoMassPlant_(T):
    class Impl(LeafSystem_[T]):
        def _construct(self, params=TwoMassParams(), hooks=True, converter=None):  # noqa: B008
            LeafSystem_[T].__init__(self, converter)
            self._p = params
            self._hooks = hooks
            self.DeclareContinuousState(2, 2, 0)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareStateOutputPort("state", ContinuousStateIndex(0))
            self.DeclareVectorOutputPort("y", 1, self._CalcY,
                                         prerequisites_of_calc={self.all_state_ticket()})
            if hooks:  # the optional batch hooks of drake_stableinv.inversion.reference_dynamics
                self.MassMatrixBatch = lambda q: TwoMassMassMatrix(self._p, q)
                self.BiasTermBatch = lambda q, v: TwoMassBias(self._p, q, v)
                self.CalcTimeDerivativesBatch = self._Batch

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._p, other._hooks, converter=converter)

        def num_positions(self):
            return 2

        def MassMatrix(self, q):
            return TwoMassMassMatrix(self._p, q)

        def BiasTerm(self, q, v):
            return TwoMassBias(self._p, q, v)

        def InputMatrix(self):
            return np.array([[1.0], [0.0]])

        def OutputMatrix(self):
            return np.array([[1.0, -self._p.c]])

        def _Batch(self, x, u):
            return np.concatenate([x[2:], TwoMassAccelerations(self._p, x[:2], x[2:], u[0])])

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            a = TwoMassAccelerations(self._p, x[:2], x[2:], u)
            derivatives.get_mutable_vector().SetFromVector(np.array([x[2], x[3], a[0], a[1]]))

        def _CalcY(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            output.SetAtIndex(0, x[0] - self._p.c * x[1])

    return Impl


TwoMassPlant = TwoMassPlant_[None]


@dataclass(frozen=True)
class CartPoleParams:
    """Cart (``mc``, viscous ``bc``) with a point-mass pendulum (``mp``, length ``l``, angle
    ``theta`` from upright); output ``y = x_c + L theta`` (``sin_output``: ``x_c + L sin theta``)."""

    mc: float = 1.0
    mp: float = 0.5
    l: float = 0.5
    L: float = 0.25
    g: float = 9.81
    bc: float = 0.1
    sin_output: bool = False


def CartPoleAccelerations(p, q, v, u):
    s, c = np.sin(q[1]), np.cos(q[1])
    M11, M12, M22 = p.mc + p.mp, p.mp * p.l * c, p.mp * p.l * p.l
    r1 = u + p.mp * p.l * v[1] * v[1] * s - p.bc * v[0]
    r2 = p.mp * p.g * p.l * s
    det = M11 * M22 - M12 * M12
    return np.array([(M22 * r1 - M12 * r2) / det, (-M12 * r1 + M11 * r2) / det])


@TemplateSystem.define("CartPole_")
def CartPole_(T):
    class Impl(LeafSystem_[T]):
        def _construct(self, params=CartPoleParams(), hooks=False, converter=None):  # noqa: B008
            LeafSystem_[T].__init__(self, converter)
            self._p = params
            self._hooks = hooks
            self.DeclareContinuousState(2, 2, 0)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareStateOutputPort("state", ContinuousStateIndex(0))
            self.DeclareVectorOutputPort("y", 1, self._CalcY,
                                         prerequisites_of_calc={self.all_state_ticket()})
            if hooks:
                self.CalcTimeDerivativesBatch = self._Batch

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._p, other._hooks, converter=converter)

        def _Batch(self, x, u):
            return np.concatenate([x[2:], CartPoleAccelerations(self._p, x[:2], x[2:], u[0])])

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            a = CartPoleAccelerations(self._p, x[:2], x[2:], u)
            derivatives.get_mutable_vector().SetFromVector(np.array([x[2], x[3], a[0], a[1]]))

        def _CalcY(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            th = np.sin(x[1]) if self._p.sin_output else x[1]
            output.SetAtIndex(0, x[0] + self._p.L * th)

    return Impl


CartPole = CartPole_[None]

# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------


def Replay(plant, result, *, gain=None, accuracy=1e-10):
    """Simulate ``plant`` from ``x_d(t_a)`` over the window with ``u_d`` (or, with ``gain``, the
    pre-stabilized plant ``u = nu_d - K x`` of Approach I); max |y - y_d| on a 1 ms grid."""
    b = DiagramBuilder()
    p = b.AddSystem(plant)
    if gain is None:
        src = b.AddSystem(TrajectorySource(result.u_d))
        b.Connect(src.get_output_port(), p.get_input_port(0))
    else:
        src = b.AddSystem(TrajectorySource(result.info["nu_d"]))
        fb = b.AddSystem(MatrixGain(-np.asarray(gain)))
        add = b.AddSystem(Adder(2, 1))
        b.Connect(p.GetOutputPort("state"), fb.get_input_port())
        b.Connect(fb.get_output_port(), add.get_input_port(0))
        b.Connect(src.get_output_port(), add.get_input_port(1))
        b.Connect(add.get_output_port(), p.get_input_port(0))
    log = LogVectorOutput(p.GetOutputPort("y"), b, publish_period=1e-3)
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    t_a, t_b = result.window
    ctx.SetTime(t_a)
    p.GetMyMutableContextFromRoot(ctx).SetContinuousState(result.x_d.value(t_a).ravel())
    ResetIntegratorFromFlags(sim, "runge_kutta5", 0.02)
    sim.get_mutable_integrator().set_target_accuracy(accuracy)
    sim.AdvanceTo(t_b)
    data = log.FindLog(ctx)
    t = data.sample_times()
    return float(np.max(np.abs(data.data() - result.reference.value(t))))


def Grid(*results, num=3001):
    t_a = max(r.window[0] for r in results)
    t_b = min(r.window[1] for r in results)
    return np.linspace(t_a, t_b, num)


def PredictedError(history):
    """The stopping rule of the iterations: the last step, or rho / (1 - rho) times it with the
    contraction rate rho of the last two steps."""
    rho = history[-1] / history[-2]
    return min(history[-1], rho / (1.0 - rho) * history[-1] if rho < 0.5 else np.inf)


def RelDiff(a, b, t):
    ua, ub = a.u_d.vector_values(t), b.u_d.vector_values(t)
    return float(np.max(np.abs(ua - ub)) / np.max(np.abs(ub)))


def CartPoleGain(plant):
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, [0.0])
    lin = Linearize(plant, ctx, input_port_index=plant.get_input_port(0).get_index(),
                    output_port_index=plant.GetOutputPort("y").get_index())
    K, _ = LinearQuadraticRegulator(lin.A(), lin.B(), np.diag([10.0, 10.0, 1.0, 1.0]), np.eye(1))
    return K


CART_REF = Cycloidal(0.0, 1.5, [0.0], [1.0])
MASS_REF = Cycloidal(0.0, 2.0, [0.0], [1.0])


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


def test_methods_are_registered():
    assert {"min_energy", "sweep"} <= set(METHODS)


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


def test_min_energy_evaluation_paths_agree():
    """Batch hook (finite-difference Jacobians), compiled symbolic dynamics (symbolic Jacobians)
    and per-sample AutoDiff through a Drake context give the same inverse."""
    ref = Cycloidal(0.0, 1.5, [0.0], [0.5])
    plain = CartPole(CartPoleParams(), False)
    hooks = dsi.ComputeStableInverse(CartPole(CartPoleParams(), True), ref, method="min_energy",
                                     time_step=1e-2)
    sym = dsi.ComputeStableInverse(plain, ref, method="min_energy", time_step=1e-2)
    ad = dsi.ComputeStableInverse(plain, ref, method="min_energy", time_step=1e-2,
                                  fast_path="none")
    assert (hooks.info["fast_path"], sym.info["fast_path"], ad.info["fast_path"]) == (
        "hooks", "symbolic", "none")
    assert ad.iterations <= 6
    for r in (sym, ad):
        assert np.abs(hooks.u_samples - r.u_samples).max() < 1e-9 * np.abs(hooks.u_samples).max()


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


def test_reference_dynamics_constructions_agree():
    """Mechanical (M, c) and Drake-system (f, g by AutoDiff) reference dynamics: same Phi, U and
    Jacobians at random points, and the zero dynamics has the invariant zeros as eigenvalues."""
    rng = np.random.default_rng(3)
    plant = TwoMassPlant(TwoMassParams(G=0.7), False)
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, [0.7])
    report = dsi.AnalyzeZeroDynamics(plant, ctx)
    mech = MechanicalReferenceDynamics(plant, fast_path="none")
    syst = SystemReferenceDynamics(plant, ctx, plant.get_input_port(0), plant.GetOutputPort("y"),
                                   report, fast_path="none")
    K = 5
    Y = rng.uniform(-0.5, 0.5, (3, 1, K))
    x = mech.State(Y, rng.uniform(-0.3, 0.3, (2, K)))
    ev_m = mech.Evaluate(Y, mech.Coordinates(x), jacobian=True)
    ev_s = syst.Evaluate(Y, syst.Coordinates(x), jacobian=True, u_guess=ev_m.u)
    np.testing.assert_allclose(ev_s.x, x, atol=1e-12)
    np.testing.assert_allclose(ev_s.u, ev_m.u, rtol=1e-10, atol=1e-10)
    # the internal states differ by an orthogonal change of basis: z_m = T z_s, X_m T = X_s
    Tm = np.linalg.lstsq(mech.StateJacobian(), syst.StateJacobian(), rcond=None)[0]
    np.testing.assert_allclose(mech.StateJacobian() @ Tm, syst.StateJacobian(), atol=1e-12)
    np.testing.assert_allclose(Tm @ ev_s.zdot, ev_m.zdot, rtol=1e-9, atol=1e-9)
    for k in range(K):
        np.testing.assert_allclose(Tm @ ev_s.zdot_z[k] @ np.linalg.inv(Tm), ev_m.zdot_z[k],
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(ev_s.u_z[k] @ np.linalg.inv(Tm), ev_m.u_z[k], rtol=1e-6,
                                   atol=1e-6)
        np.testing.assert_allclose(ev_s.u_Y[k], ev_m.u_Y[k], rtol=1e-6, atol=1e-6)
    # Zero dynamics at the start equilibrium: the eigenvalues of the report (invariant zeros).
    Y0 = np.zeros((3, 1, 1))
    for rd in (mech, syst):
        ev = rd.Evaluate(Y0, rd.Coordinates(report.linearization.x0[:, None]), jacobian=True,
                         u_guess=np.array([[0.7]]))
        np.testing.assert_allclose(ev.u, [[0.7]], atol=1e-12)
        np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(ev.zdot_z[0])),
                                   np.sort_complex(report.eigenvalues), atol=1e-7)
    # One saddle: (A.6)-(A.9) keep the unstable direction at t_a and the stable one at t_b.
    A = ev.zdot_z[0]
    C_s, C_u = SplitBoundaryRows(A, "unstable"), SplitBoundaryRows(A, "stable")
    w, V = np.linalg.eig(A)
    assert C_s.shape == (1, 2) and C_u.shape == (1, 2)
    assert abs(C_s @ V[:, np.argmax(w.real)]).max() < 1e-12
    assert abs(C_u @ V[:, np.argmin(w.real)]).max() < 1e-12


def test_per_sample_paths_match_batch_hooks():
    """Without the batch hooks (compiled symbolic M and c; AutoDiff through MassMatrix /
    BiasTerm) the methods give the same inverse."""
    ref = Cycloidal(0.0, 2.0, [0.0], [0.8])
    hooks = TwoMassPlant(TwoMassParams(), True)
    plain = TwoMassPlant(TwoMassParams(), False)
    a = dsi.ComputeStableInverse(hooks, ref, method="sweep", time_step=2e-2)
    b = dsi.ComputeStableInverse(plain, ref, method="sweep", time_step=2e-2, fast_path="none")
    s = dsi.ComputeStableInverse(plain, ref, method="sweep", time_step=2e-2)
    assert (a.info["fast_path"], b.info["fast_path"], s.info["fast_path"]) == (
        "hooks", "none", "symbolic")
    for r in (b, s):
        assert np.abs(a.u_samples - r.u_samples).max() < 1e-9 * np.abs(a.u_samples).max()
    c = dsi.ComputeStableInverse(plain, ref, method="min_energy", time_step=2e-2,
                                 reference_dynamics="mechanical", fast_path="none")
    assert c.info["reference_dynamics"] == "mechanical"
    assert RelDiff(a, c, Grid(a, c)) < 1e-6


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


def test_auto_picks_a_method_and_records_it():
    r = dsi.ComputeStableInverse(TwoMassPlant(TwoMassParams(), True), MASS_REF, time_step=1e-2)
    assert r.method == "sweep" and r.info["requested_method"] == "auto"
    ref = Cycloidal(0.0, 1.5, [0.0], [0.3])
    r = dsi.ComputeStableInverse(CartPole(CartPoleParams(), True), ref, time_step=1e-2)
    assert r.method == "min_energy" and r.info["requested_method"] == "auto"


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
                                 time_step=1e-2)
    with pytest.raises(ValueError, match="MechanicalModel"):
        dsi.ComputeStableInverse(CartPole(CartPoleParams(), True), CART_REF, method="sweep",
                                 reference_dynamics="mechanical")


def test_symbolic_compiler_matches_evaluate():
    import pydrake.symbolic as sym

    from drake_stableinv.inversion.reference_dynamics import CompileExpressions

    x = sym.MakeVectorVariable(3, "x")
    exprs = [
        sym.sin(x[0]) * sym.cos(x[1]) + sym.pow(x[2], 2) - 3.0 * x[0] * x[1] / (2.0 + x[2] * x[2]),
        sym.atan2(x[0], 1.0 + x[1] * x[1]) + sym.exp(-x[2]) + sym.sqrt(1.0 + x[0] * x[0]),
        sym.min(x[0], x[1]) - sym.max(x[1], x[2]) + sym.pow(x[0] * x[0] + 1.0, x[1]),
        sym.sin(x[0]) * sym.cos(x[1]) + 1.5,  # shares a subexpression with the first
        2.0,
    ]
    f = CompileExpressions(exprs, list(x))
    rng = np.random.default_rng(5)
    X = rng.uniform(-1.0, 1.0, (3, 7))
    out = f(X)
    assert out.shape == (5, 7)
    for k in range(7):
        env = {v: X[i, k] for i, v in enumerate(x)}
        ref = [float(sym.Evaluate(np.array([e]), env)[0, 0]) if not isinstance(e, float) else e
               for e in exprs]
        np.testing.assert_allclose(out[:, k], ref, rtol=1e-14, atol=1e-14)
    # one sample runs a float program: the same values (to round-off of libm vs numpy)
    for k in range(7):
        one = f(X[:, k : k + 1])
        assert one.shape == (5, 1)
        np.testing.assert_allclose(one[:, 0], out[:, k], rtol=1e-14, atol=1e-14)
    y = sym.MakeVectorVariable(1, "y")
    with pytest.raises(ValueError, match="free variable"):
        CompileExpressions([x[0] + y[0]], list(x))


def test_symbolic_compiler_one_sample_keeps_numpy_semantics():
    """Where Python's math raises or goes complex, one sample gives numpy's inf / nan."""
    import pydrake.symbolic as sym

    from drake_stableinv.inversion.reference_dynamics import CompileExpressions

    x = sym.MakeVectorVariable(2, "x")
    f = CompileExpressions([sym.log(x[0]), 1.0 / x[0], sym.sqrt(x[1]), sym.pow(x[1], 0.5),
                            sym.min(x[0], x[1]), sym.max(x[1], x[0]), sym.exp(1000.0 * x[0] + 1.0)],
                           list(x))
    with np.errstate(all="ignore"):
        for point in ([0.0, -1.0], [np.nan, 2.0], [1.0, np.nan]):
            X = np.array(point)[:, None]
            np.testing.assert_array_equal(f(X)[:, 0], f(np.repeat(X, 3, axis=1))[:, 0])


@TemplateSystem.define("Pendulum_")
def Pendulum_(T):
    class Impl(LeafSystem_[T]):
        """A fully actuated damped pendulum, y = q: no zero dynamics (d = 0)."""

        def _construct(self, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.DeclareContinuousState(1, 1, 0)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareVectorOutputPort(
                "y", 1, lambda c, o: o.SetAtIndex(0, c.get_continuous_state_vector()[0]),
                prerequisites_of_calc={self.all_state_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, converter=converter)

        def num_positions(self):
            return 1

        def MassMatrix(self, q):
            return np.array([[1.0 + 0.0 * q[0]]])

        def BiasTerm(self, q, v):
            return np.array([np.sin(q[0]) + 0.1 * v[0]])

        def InputMatrix(self):
            return np.array([[1.0]])

        def OutputMatrix(self):
            return np.array([[1.0]])

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            derivatives.get_mutable_vector().SetFromVector(
                np.array([x[1], u - np.sin(x[0]) - 0.1 * x[1]]))

    return Impl


@pytest.mark.parametrize("method", ["sweep", "min_energy"])
def test_no_zero_dynamics_is_computed_torque(method):
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    r = dsi.ComputeStableInverse(Pendulum_[None](), ref, method=method, time_step=1e-2)
    assert r.iterations == 0 and r.window == (0.0, 1.0)
    t = np.linspace(0.0, 1.0, 101)
    Y = ref.Derivatives(t, 2)
    torque = Y[2, 0] + np.sin(Y[0, 0]) + 0.1 * Y[1, 0]
    assert np.abs(r.u_d.vector_values(t)[0] - torque).max() < 1e-6


# ------------------------------------------------------------------------------------------
# Performance-related paths (issue 3): banded assembly, default step, generic path on a robot
# ------------------------------------------------------------------------------------------


def test_sweep_matrix_band_storage_equals_dense_matrix():
    """The block-by-block band storage of the sweep matrix is the matrix [C_s; dD/dz; C_u]."""
    from drake_stableinv.inversion.sweep import SweepMatrix

    rng = np.random.default_rng(11)
    for d, ns, K in [(4, 1, 6), (3, 3, 5), (2, 0, 4)]:
        Dm = rng.standard_normal((K, d, d))
        Dp = rng.standard_normal((K, d, d))
        C_s = rng.standard_normal((ns, d))
        C_u = rng.standard_normal((d - ns, d))
        N = K + 1
        A = np.zeros((N * d, N * d))
        A[:ns, :d] = C_s
        for k in range(K):
            r = ns + k * d
            A[r : r + d, k * d : (k + 1) * d] = Dm[k]
            A[r : r + d, (k + 1) * d : (k + 2) * d] = Dp[k]
        A[ns + K * d :, K * d :] = C_u
        mat = SweepMatrix(Dm, Dp, C_s, C_u)
        b = rng.standard_normal((N * d, 3))
        np.testing.assert_allclose(mat.Solve(b), np.linalg.solve(A, b), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(mat.Solve(b[:, 0], transpose=True),
                                   np.linalg.solve(A.T, b[:, 0]), rtol=1e-9, atol=1e-9)


def test_default_time_step_is_accurate():
    """The default step h = 0.1 / max(2 pi / (tf - t0), |eig|) gives u_d to 1e-6 relative of
    an inverse on a four times finer grid, and is recorded."""
    plant = TwoMassPlant(TwoMassParams(), True)
    r = dsi.ComputeStableInverse(plant, MASS_REF, method="sweep")
    eig = np.abs(r.zero_dynamics.eigenvalues).max()
    speed = max(2.0 * np.pi / (MASS_REF.tf - MASS_REF.t0), eig)
    assert r.info["time_step"] == pytest.approx(0.1 / speed, rel=1e-12)
    fine = dsi.ComputeStableInverse(plant, MASS_REF, method="sweep",
                                    time_step=r.info["time_step"] / 4, window=r.window)
    t = Grid(r, fine)
    err = np.abs(r.u_d.vector_values(t) - fine.u_d.vector_values(t)).max()
    assert 1e-9 < err < 1e-6 * np.abs(fine.u_samples).max()


def test_system_path_of_a_mechanical_plant_solves_m_numerically():
    """Without batch hooks, the generic 'system' construction of a MechanicalModel compiles only
    M(q) and c(q, v) (not the symbolic inverse of M) and equals the mechanical construction; on the
    12-state two-link arm it finishes in seconds."""
    import time

    from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams

    plain = TwoMassPlant(TwoMassParams(), False)
    a = dsi.ComputeStableInverse(plain, MASS_REF, method="min_energy", time_step=2e-2)
    assert (a.info["reference_dynamics"], a.info["fast_path"]) == ("system", "symbolic")
    b = dsi.ComputeStableInverse(plain, MASS_REF, method="sweep", time_step=2e-2)
    assert RelDiff(a, b, Grid(a, b)) < 1e-6
    arm = FlexibleArm(TwoLinkParams().ToArmParams())
    ref = Cycloidal(0.0, 1.0, [0.0, 0.0], [0.2, 0.2])
    start = time.perf_counter()
    gen = dsi.ComputeStableInverse(arm, ref, method="min_energy", time_step=1e-2)
    elapsed = time.perf_counter() - start
    assert (gen.info["reference_dynamics"], gen.info["fast_path"]) == ("system", "symbolic")
    mech = dsi.ComputeStableInverse(arm, ref, method="sweep", time_step=1e-2)
    assert RelDiff(gen, mech, Grid(gen, mech)) < 1e-6
    assert elapsed < 30.0  # it did not finish before (symbolic M^-1, then its Jacobian)


class _CurvedBranch:
    """Reference dynamics stand-in with equilibria on two branches: ``z = y^2`` and ``z = -1``
    (``zdot = (z - y^2)(z + 1)``, one input, ``u = 0``)."""

    max_order = 0
    num_inputs = 1
    jacobian_uses_u_guess = False

    def __init__(self):
        self.calls = 0

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
        from types import SimpleNamespace

        self.calls += 1
        y2 = Y[0, 0] ** 2
        zdot = (z - y2) * (z + 1.0)
        K = z.shape[1]
        J = (2.0 * z[0] + 1.0 - y2).reshape(K, 1, 1) if jacobian else None
        return SimpleNamespace(zdot=zdot, zdot_z=J, u=np.zeros((1, K)), x=z.copy())


def test_equilibrium_shortcut_only_on_a_straight_branch(monkeypatch):
    """The end equilibrium: a direct Newton solve is kept only when the segment to it consists of
    equilibria (then it is the continuation's answer); on a curved branch the continuation runs."""
    from drake_stableinv.inversion import nonlinear as nl

    rd = _CurvedBranch()
    z, _ = nl._FindEquilibrium(rd, np.array([1.5]), np.array([0.0]), np.zeros(1), np.zeros(1), "t")
    assert z == pytest.approx([2.25], abs=1e-12)  # on z = y^2, not z = -1
    assert not nl._OnStraightBranch(rd, np.array([1.5]), np.array([0.0]), np.zeros(1),
                                    np.array([2.25]), np.zeros(1))
    # A flexible arm at rest: deflections zero for every joint angle, z affine in y.
    from drake_stableinv.inversion.analysis import ReportFromLinearization
    from drake_stableinv.inversion.reference_dynamics import MakeReferenceDynamics
    from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams

    arm = FlexibleArm(TwoLinkParams().ToArmParams())
    ctx = arm.CreateDefaultContext()
    arm.GetInputPort("u").FixValue(ctx, np.zeros(2))
    u_port, y_port = arm.GetInputPort("u"), arm.GetOutputPort("y")
    report = ReportFromLinearization(dsi.inversion.analysis.LinearizeAt(arm, ctx, u_port, y_port))
    mech = MakeReferenceDynamics(arm, report, ctx, u_port, y_port, "mechanical", "auto")
    z_a = mech.Coordinates(np.zeros((arm.num_continuous_states(), 1)))[:, 0]
    y, y0, u0 = np.array([0.5, -0.7]), np.zeros(2), np.zeros(2)
    z_fast, ev_fast = nl._FindEquilibrium(mech, y, y0, z_a, u0, "arm")
    assert np.abs(z_fast - z_a).max() > 1e-2  # not a constant branch
    assert nl._OnStraightBranch(mech, y, y0, z_a, z_fast, u0)
    monkeypatch.setattr(nl, "_OnStraightBranch", lambda *args, **kw: False)
    z_cont, ev_cont = nl._FindEquilibrium(mech, y, y0, z_a, u0, "arm")
    np.testing.assert_allclose(z_fast, z_cont, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ev_fast.zdot_z, ev_cont.zdot_z, rtol=1e-10, atol=1e-10)
    assert np.abs(ev_fast.zdot).max() < 1e-12


def test_stacked_least_squares_equals_lstsq():
    """The blocked QR least squares of the min_energy step against numpy's lstsq on the formed
    matrix (two blocks and a remainder; a badly scaled column as the boundary layers give)."""
    from drake_stableinv.inversion import min_energy

    rng = np.random.default_rng(11)
    N, m, d = 2 * min_energy._LSQ_BLOCK + 123, 2, 5
    A1 = rng.standard_normal((N, m, d))
    A1[:, :, 4] *= 1e-7
    A2 = 1e-6 * rng.standard_normal((N, d, d))
    b1, b2 = rng.standard_normal((N, m)), rng.standard_normal((N, d))
    A = np.vstack([A1.reshape(N * m, d), A2.reshape(N * d, d)])
    b = np.concatenate([b1.reshape(-1), b2.reshape(-1)])
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    got = min_energy._StackedLstsq(A1, b1, A2, b2)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=0)
