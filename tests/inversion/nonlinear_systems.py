"""Nonlinear non-minimum-phase benchmark systems of the inversion tests (not the project's robots).

- a cart-pole balancing upright with the non-collocated output ``y = x_c + L theta`` (open-loop
  unstable, generic TemplateSystem: no mechanical protocol), inverted by min_energy through Drake
  AutoDiff or a batch hook, replayed through the pre-stabilized plant of Approach I;
- a 2-DOF mass-spring chain with a configuration-dependent inertia coupling ``mu(q)``, a cubic
  spring, a constant load ``G`` (drift) and the non-collocated output ``y = q1 - 2 q2``: both
  methods apply, and the decoupling matrix is singular at ``y = 2``;
- a fully actuated pendulum (no zero dynamics);

and the helpers of the tests (replay through the plant, comparison of inverses).
"""

from dataclasses import dataclass

import numpy as np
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

from drake_stableinv.trajectories import Cycloidal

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
