"""Test systems shared by the tests and the benchmarks (not the project's robots).

- random LTI systems with prescribed invariant zeros (the linear stable-inverse tests);
- a cart-pole balancing upright with the non-collocated output ``y = x_c + L theta`` (open-loop
  unstable, generic TemplateSystem: no mechanical protocol), also for float and AutoDiffXd only
  (``NumericCartPole``: no symbolic form, the inverse's per-sample fallback);
- a 2-DOF mass-spring chain with a configuration-dependent inertia coupling ``mu(q)``, a cubic
  spring, a constant load ``G`` (drift) and the non-collocated output ``y = q1 - 2 q2``: both
  nonlinear methods apply, and the decoupling matrix is singular at ``y = 2``;
- a fully actuated pendulum (no zero dynamics);
- an LTI plant with a lightly damped stable zero pair ``-0.05 +- 2j`` and an unstable zero ``+1``
  (a window of hundreds of seconds);
- the move of the three-link flexible arm (``robots.flexible_arm.ThreeLinkArmParams``) of the
  long-window benchmark: the three tip angles from ``(0, pi/2, 0)`` by ``(0.5, -0.5, 0.5)`` rad in
  1.5 s (the zero dynamics keeps three unstable zeros along it).
"""

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import ContinuousStateIndex, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_stableinv.trajectories import Cycloidal


def RandomSisoBlock(rng, order, rel_degree, num_unstable):
    """A stable SISO block ``k prod(s - z) / prod(s - p)`` as ``(A, B, C, zeros)``.

    Zeros: ``order - rel_degree`` of them, ``num_unstable`` in the right half plane, all with
    ``0.3 <= |Re| <= 3`` (real or in conjugate pairs).
    """
    nz = order - rel_degree
    zeros = []
    while len(zeros) < nz:
        sign = 1.0 if sum(z.real > 0 for z in zeros) < num_unstable else -1.0
        re = sign * rng.uniform(0.3, 3.0)
        if nz - len(zeros) >= 2 and rng.uniform() < 0.5:
            im = rng.uniform(0.5, 4.0)
            zeros += [complex(re, im), complex(re, -im)]
        else:
            zeros.append(complex(re, 0.0))
    poles = []
    while len(poles) < order:
        re = -rng.uniform(0.5, 4.0)
        if order - len(poles) >= 2 and rng.uniform() < 0.6:
            im = rng.uniform(0.5, 6.0)
            poles += [complex(re, im), complex(re, -im)]
        else:
            poles.append(complex(re, 0.0))
    num = np.real(np.poly(zeros)) if zeros else np.array([1.0])
    den = np.real(np.poly(poles))
    gain = rng.uniform(0.5, 2.0) * den[-1] / num[-1]
    A, B, C, D = scipy.signal.tf2ss(gain * num, den)
    # balance the companion form (its entries span orders of magnitude)
    _, (scale, perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    A = A * scale[None, :] / scale[:, None]
    return A, B / scale[:, None], C * scale[None, :], np.array(zeros)


def RandomLti(rng, m, rel_degrees, orders, num_unstable):
    """MIMO system from SISO blocks with a random input mixing and a random change of state
    coordinates (the zeros are the union of the blocks' zeros).

    Returns ``(A, B, C, zeros)`` with ``zeros`` the prescribed invariant zeros.
    """
    blocks = [
        RandomSisoBlock(rng, orders[i], rel_degrees[i], num_unstable[i]) for i in range(m)
    ]
    n = sum(orders)
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    C = np.zeros((m, n))
    zeros = []
    off = 0
    for i, (Ai, Bi, Ci, zi) in enumerate(blocks):
        k = Ai.shape[0]
        A[off : off + k, off : off + k] = Ai
        B[off : off + k, i] = Bi[:, 0]
        C[i, off : off + k] = Ci[0]
        zeros.extend(zi)
        off += k
    if m == 2:
        # mix the inputs (a coupling of the blocks' states could make the decoupling matrix
        # singular); the similarity transform below hides the block structure
        mix = np.eye(2) + 0.4 * rng.standard_normal((2, 2))
        while abs(np.linalg.det(mix)) < 0.3:
            mix = np.eye(2) + 0.4 * rng.standard_normal((2, 2))
        B = B @ mix
    # a well-conditioned random change of state coordinates
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    S = Q @ np.diag(rng.uniform(0.5, 2.0, n))
    Sinv = np.linalg.inv(S)
    return S @ A @ Sinv, S @ B, C @ Sinv, np.array(zeros)


def InvariantZeros(A, B, C):
    """Finite generalized eigenvalues of the Rosenbrock pencil (an independent zero computation)."""
    n, m = B.shape
    p = C.shape[0]
    S = np.block([[A, B], [C, np.zeros((p, m))]])
    E = np.block([[np.eye(n), np.zeros((n, m))], [np.zeros((p, n)), np.zeros((p, m))]])
    import scipy.linalg

    w = scipy.linalg.eig(S, E, right=False, homogeneous_eigvals=True)
    alpha, beta = w[0], w[1]
    finite = np.abs(beta) > 1e-9 * np.abs(alpha)
    return alpha[finite] / beta[finite]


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


# ---------------------------------------------------------------------------------------------
# A long window: lightly damped stable zeros
# ---------------------------------------------------------------------------------------------


def LightlyDampedZerosPlant():
    """``(A, B, C)`` of ``G(s) = 9/4 (s - 1)(s^2 + 0.1 s + 4) / ((s + 1)(s + 2)(s + 3)(s^2 + s +
    9))`` (relative degree 2, unit DC gain magnitude): zeros ``1`` and ``-0.05 +- 2j``."""
    num = np.polymul([1.0, -1.0], [1.0, 0.1, 4.0])
    den = np.polymul(np.polymul([1.0, 1.0], [1.0, 2.0]), np.polymul([1.0, 3.0], [1.0, 1.0, 9.0]))
    A, B, C, _ = scipy.signal.tf2ss(9.0 * num / 4.0, den)
    return A, B, C


#: A unit move in 1 s for :func:`LightlyDampedZerosPlant`.
LIGHTLY_DAMPED_REF = Cycloidal(0.0, 1.0, np.array([0.0]), np.array([1.0]))


# ---------------------------------------------------------------------------------------------
# The three-link arm's move (benchmarks/bench_long_windows.py)
# ---------------------------------------------------------------------------------------------


#: The three tip angles from (0, pi/2, 0) by (0.5, -0.5, 0.5) rad on [0, 1.5] s.
THREE_LINK_MOVE = Cycloidal(0.0, 1.5, np.array([0.0, np.pi / 2, 0.0]),
                            np.array([0.5, np.pi / 2 - 0.5, 0.5]))


def ThreeLinkStartContext(plant, y0=None):
    """A context of a :class:`~drake_stableinv.robots.FlexibleArm` at rest with the tip angles
    ``y0`` (default: the start of :data:`THREE_LINK_MOVE`), undeflected, zero torque."""
    y0 = THREE_LINK_MOVE.y0 if y0 is None else np.asarray(y0, dtype=float)
    N = y0.size
    n = plant.num_continuous_states() // 2
    context = plant.CreateDefaultContext()
    context.SetContinuousState(np.r_[y0, np.zeros(n - N), np.zeros(n)])
    plant.GetInputPort("u").FixValue(context, np.zeros(N))
    return context


# ---------------------------------------------------------------------------------------------
# A plant without a symbolic form (the per-sample fallback of the nonlinear inverses)
# ---------------------------------------------------------------------------------------------


@TemplateSystem.define("NumericCartPole_", T_list=(float, AutoDiffXd))
def NumericCartPole_(T):
    """The cart-pole of ``tests.systems.CartPole`` for float and AutoDiffXd only: no symbolic
    form, so the inverse evaluates it one sample at a time."""

    class Impl(LeafSystem_[T]):
        def _construct(self, params=CartPoleParams(), converter=None):  # noqa: B008
            LeafSystem_[T].__init__(self, converter)
            self._p = params
            self.DeclareContinuousState(2, 2, 0)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareStateOutputPort("state", ContinuousStateIndex(0))
            self.DeclareVectorOutputPort("y", 1, self._CalcY,
                                         prerequisites_of_calc={self.all_state_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._p, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            a = CartPoleAccelerations(self._p, x[:2], x[2:], u)
            derivatives.get_mutable_vector().SetFromVector(np.array([x[2], x[3], a[0], a[1]]))

        def _CalcY(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            output.SetAtIndex(0, x[0] + self._p.L * x[1])

    return Impl


NumericCartPole = NumericCartPole_[None]
