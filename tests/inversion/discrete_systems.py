"""Test systems of the discrete-time stable inversion tests (issue 19)."""

import numpy as np
import scipy.linalg
import scipy.signal
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem


def RandomDiscreteSiso(rng, order, rel_degree, num_unstable):
    """``k prod(z - zeta) / prod(z - p)`` as ``(A, B, C, zeros)``: poles with ``|p| <= 0.9``,
    ``order - rel_degree`` zeros, ``num_unstable`` of them with ``1.15 <= |zeta| <= 3``, the
    others with ``|zeta| <= 0.85`` (real or in conjugate pairs)."""
    nz = order - rel_degree
    zeros = []
    while len(zeros) < nz:
        left = num_unstable - sum(abs(z) > 1 for z in zeros)
        unstable = left > 0
        rad = rng.uniform(1.15, 3.0) if unstable else rng.uniform(0.05, 0.85)
        pair_fits = left >= 2 if unstable else nz - len(zeros) - left >= 2
        if nz - len(zeros) >= 2 and pair_fits and rng.uniform() < 0.5:
            ang = rng.uniform(0.3, 2.8)
            zeros += [rad * np.exp(1j * ang), rad * np.exp(-1j * ang)]
        else:
            zeros.append(complex(rad * rng.choice([-1.0, 1.0]), 0.0))
    poles = []
    while len(poles) < order:
        rad = rng.uniform(0.1, 0.9)
        if order - len(poles) >= 2 and rng.uniform() < 0.6:
            ang = rng.uniform(0.2, 2.5)
            poles += [rad * np.exp(1j * ang), rad * np.exp(-1j * ang)]
        else:
            poles.append(complex(rad * rng.choice([-1.0, 1.0]), 0.0))
    num = np.real(np.poly(zeros)) if zeros else np.array([1.0])
    den = np.real(np.poly(poles))
    gain = rng.uniform(0.5, 2.0) * np.sum(den) / np.sum(num)  # unit-order static gain
    A, B, C, _ = scipy.signal.tf2ss(gain * num, den)
    _, (scale, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    A = A * scale[None, :] / scale[:, None]
    return A, B / scale[:, None], C * scale[None, :], np.array(zeros)


def RandomDiscreteLti(rng, rel_degrees, orders, num_unstable):
    """MIMO from SISO blocks, inputs mixed, states in random coordinates: ``(A, B, C, zeros)``."""
    m = len(orders)
    blocks = [RandomDiscreteSiso(rng, orders[i], rel_degrees[i], num_unstable[i])
              for i in range(m)]
    n = sum(orders)
    A, B, C = np.zeros((n, n)), np.zeros((n, m)), np.zeros((m, n))
    zeros, off = [], 0
    for i, (Ai, Bi, Ci, zi) in enumerate(blocks):
        k = Ai.shape[0]
        A[off:off + k, off:off + k] = Ai
        B[off:off + k, i] = Bi[:, 0]
        C[i, off:off + k] = Ci[0]
        zeros.extend(zi)
        off += k
    if m > 1:
        B = B @ (np.eye(m) + 0.3 * rng.standard_normal((m, m)))
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    S = Q @ np.diag(rng.uniform(0.5, 2.0, n))
    Sinv = np.linalg.inv(S)
    return S @ A @ Sinv, S @ B, C @ Sinv, np.array(zeros)


def Recursion(A, B, C, D, x0, U):
    """The plant's own recursion ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` from
    ``x0``: ``(X (n, K + 1), Y (m, K))``."""
    X = np.empty((A.shape[0], U.shape[1] + 1))
    X[:, 0] = x0
    for k in range(U.shape[1]):
        X[:, k + 1] = A @ X[:, k] + B @ U[:, k]
    return X, C @ X[:, :-1] + D @ U


@TemplateSystem.define("EulerPendulum_")
def EulerPendulum_(T):
    class Impl(LeafSystem_[T]):
        """An explicit-Euler pendulum ``x[k+1] = x + h [w, -sin(th) - b w + u]`` with the
        output ``y = th + c w + a th^3`` (relative degree 1; linearized zero ``1 - h / c``,
        outside the unit circle for ``c < 0``; nonlinear zero dynamics for ``a != 0``), one
        periodic discrete update of period ``h``."""

        def _construct(self, h=0.05, b=0.5, c=-0.5, a=0.2, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self._h, self._b, self._c, self._a = h, b, c, a
            self.DeclareDiscreteState(2)
            self.DeclareVectorInputPort("u", BasicVector_[T](1))
            self.DeclarePeriodicDiscreteUpdateEvent(h, 0.0, self._Update)
            self.DeclareVectorOutputPort("y", BasicVector_[T](1), self._Output,
                                         {self.all_state_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._h, other._b, other._c, other._a, converter=converter)

        def _Update(self, context, values):
            th, w = context.get_discrete_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            h = self._h
            values.set_value(np.array([th + h * w, w + h * (-np.sin(th) - self._b * w + u)]))

        def _Output(self, context, output):
            th, w = context.get_discrete_state_vector().CopyToVector()
            output.SetFromVector(np.array([th + self._c * w + self._a * th * th * th]))

    return Impl


EulerPendulum = EulerPendulum_[None]


@TemplateSystem.define("TipPendulum_")
def TipPendulum_(T):
    class Impl(LeafSystem_[T]):
        """A continuous damped pendulum ``th'' = -sin(th) - b th' + u`` with the output
        ``y = th + c th'`` (relative degree 1, zero dynamics ``th' = -th / c``: unstable for
        ``c < 0``)."""

        def _construct(self, b=0.5, c=-0.5, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self._b, self._c = b, c
            self.DeclareContinuousState(1, 1, 0)
            self.DeclareVectorInputPort("u", BasicVector_[T](1))
            self.DeclareVectorOutputPort("y", BasicVector_[T](1), self._Output,
                                         {self.all_state_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._b, other._c, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            th, w = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            derivatives.get_mutable_vector().SetFromVector(
                np.array([w, -np.sin(th) - self._b * w + u]))

        def _Output(self, context, output):
            th, w = context.get_continuous_state_vector().CopyToVector()
            output.SetFromVector(np.array([th + self._c * w]))

    return Impl


TipPendulum = TipPendulum_[None]
