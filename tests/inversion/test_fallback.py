"""The per-sample fallback (``fast_path="none"``) on plants whose dynamics are Python code without
symbolic support: the same inverse as the compiled symbolic path of the same plant, the exact
linear inverse of an LTI plant, each repeated sample evaluated once, and the batch evaluation
at one state with several inputs seen by a MultibodyPlant's caches."""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.primitives import LinearSystem
from pydrake.systems.scalar_conversion import TemplateSystem

import drake_stableinv as dsi
from drake_stableinv.inversion.analysis import SelectPorts
from drake_stableinv.inversion.evaluation import _MechanicalTerms, _SystemLinearizer
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.nonlinear_systems import Grid, RelDiff
from tests.systems import CartPole, CartPoleParams, NumericCartPole, TwoMassParams, TwoMassPlant

# the README's LTI plant: a zero at s = +1 (non-minimum phase), relative degree 2
_A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])
_B = np.array([[0.0], [0.0], [1.0]])
_C = np.array([[1.0, -1.0, 0.0]])


@TemplateSystem.define("NumericLti_", T_list=(float, AutoDiffXd))
def NumericLti_(T):
    """``xdot = A x + B u``, ``y = C x`` as Python code (float and AutoDiffXd only)."""

    class Impl(LeafSystem_[T]):
        def _construct(self, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.DeclareContinuousState(3)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareVectorOutputPort("y", 1, self._CalcY,
                                         prerequisites_of_calc={self.all_state_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)
            derivatives.get_mutable_vector().SetFromVector(_A @ x + _B @ u)

        def _CalcY(self, context, output):
            output.SetFromVector(_C @ context.get_continuous_state_vector().CopyToVector())

    return Impl


NumericLti = NumericLti_[None]


def test_python_plant_without_symbolic_support_matches_the_symbolic_path():
    """The cart-pole as Python code without a symbolic form falls back to per-sample evaluation
    and gives the inverse of the same plant through its compiled symbolic equations (the engine's
    default grid, and the default call with a tolerance and closed-form tails), checked through
    the system one sample at a time."""
    ref = Cycloidal(0.0, 1.5, [0.0], [1.0])
    plain, numeric = CartPole(CartPoleParams(), False), NumericCartPole()
    for options in ({}, {"output_port_index": "y", "tolerance": 1e-6}):
        fast = dsi.ComputeStableInverse(plain, ref, **options)
        slow = dsi.ComputeStableInverse(numeric, ref, **options)
        assert (fast.info["fast_path"], slow.info["fast_path"]) == ("symbolic", "none")
        # measured 1.4e-11 of the peak (default grid) and 1.2e-10 (tolerance 1e-6)
        assert RelDiff(slow, fast, Grid(slow, fast)) < 1e-9
        np.testing.assert_allclose(slow.window, fast.window, rtol=0, atol=1e-9)
        check = slow.info["verification"]
        assert check["model"] == "system (per sample)"
        assert check["error_estimate"] <= check["bound"]


def test_python_lti_plant_matches_the_exact_linear_inverse():
    """An LTI plant written as Python code (no symbolic form: the nonlinear inverse on the
    per-sample fallback) gives the exact linear stable inverse of the same LinearSystem."""
    ref = Cycloidal(0.0, 1.0, [0.0], [1.0])
    exact = dsi.ComputeStableInverse(LinearSystem(_A, _B, _C, np.zeros((1, 1))), ref)
    slow = dsi.ComputeStableInverse(NumericLti(), ref)
    assert exact.method == "linear" and slow.method != "linear"
    assert slow.info["fast_path"] == "none"
    t = Grid(slow, exact)
    u, x = exact.u_d.vector_values(t), exact.x_d.vector_values(t)
    # to the default tolerance 1e-8 of the peaks (measured 4.4e-9 for u_d, whose estimated
    # error is 4.2e-9, and 4.2e-9 for x_d)
    assert np.abs(slow.u_d.vector_values(t) - u).max() < 1e-8 * np.abs(u).max()
    assert np.abs(slow.x_d.vector_values(t) - x).max() < 1e-8 * np.abs(x).max()
    assert slow.info["verification"]["error_estimate"] <= slow.info["verification"]["bound"]


def _Counting(obj, name, counts):
    """Wrap the method ``name`` of ``obj`` (on the instance) to record its number of samples."""
    method = getattr(obj, name)

    def counted(*args):
        counts.append(args[0].shape[1])
        return method(*args)

    setattr(obj, name, counted)


def test_repeated_samples_are_evaluated_once():
    """Samples that repeat bit for bit (the equilibria of an initial guess) are evaluated once;
    every sample's values and Jacobians equal those of evaluating it alone."""
    rng = np.random.default_rng(3)
    system = NumericCartPole()
    u_port, y_port = SelectPorts(system)
    lin = _SystemLinearizer(system, None, u_port, y_port, np.zeros(4), np.zeros(1), "none")
    assert lin.fast_path == "none"
    base_x = 0.2 * rng.standard_normal((4, 3))
    base_u = rng.standard_normal((1, 3))
    pick = np.array([0, 1, 0, 2, 1, 0, 0])
    x, u = base_x[:, pick], base_u[:, pick]
    x[:, 5] = x[:, 0] + np.array([0.0, 0.0, 0.0, 1e-12])  # close, not equal: its own sample
    counts = []
    _Counting(lin, "_FloatAffine", counts)
    _Counting(lin, "_ADJacobians", counts)
    for with_x in (False, True):
        counts.clear()
        F, A, G = lin.Linearize(x, u, with_x)
        assert counts == [4]
        for k in range(x.shape[1]):
            Fk, Ak, Gk = lin.Linearize(x[:, k : k + 1], u[:, k : k + 1], with_x)
            assert np.array_equal(F[:, k], Fk[:, 0]) and np.array_equal(G[k], Gk[0])
            assert (A is None and Ak is None) or np.array_equal(A[k], Ak[0])
    # the mechanical terms of a Python model, per sample
    terms = _MechanicalTerms(TwoMassPlant(TwoMassParams(), False), 2, np.eye(2, 1), "none")
    q, v = 0.3 * rng.standard_normal((2, 3))[:, pick], rng.standard_normal((2, 3))[:, pick]
    counts = []
    _Counting(terms, "_AutoDiffTerms", counts)
    for derivs in (False, True):
        counts.clear()
        out = terms.Terms(q, v, derivs)
        assert counts == [3]
        for k in range(q.shape[1]):
            alone = terms.Terms(q[:, k : k + 1], v[:, k : k + 1], derivs)
            assert all(np.array_equal(a[..., k], b[..., 0]) for a, b in zip(out, alone, strict=True))


def test_batch_evaluation_at_one_state_sees_every_input_of_a_multibody_plant():
    """The fallback evaluates the plant at many samples in one Drake batch (one context, the
    input fixed afresh per sample): a MultibodyPlant, which caches what depends on its input,
    sees every input at one state (Drake's answer from a fresh context per sample)."""
    from tests.inversion.multibody_systems import CART_POLE_URL, LoadPlant, Problem

    diagram, mbp, ctx = Problem(lambda: LoadPlant(CART_POLE_URL), ["CartSlider"],
                                {"PolePin": np.pi})
    u_port, y_port = SelectPorts(diagram)
    x0 = np.array([0.0, np.pi, 0.0, 0.0])
    lin = _SystemLinearizer(diagram, ctx, u_port, y_port, x0, np.zeros(1), "none")
    x = np.repeat(x0[:, None] + np.array([[0.1], [0.2], [0.3], [-0.4]]), 4, axis=1)
    u = np.array([[0.0, 1.0, -2.0, 5.0]])  # one state, four inputs
    pc = mbp.CreateDefaultContext()
    fresh = np.empty((4, 4))
    for k in range(4):
        mbp.SetPositionsAndVelocities(pc, x[:, k])
        mbp.get_actuation_input_port().FixValue(pc, u[:, k])
        fresh[:, k] = mbp.EvalTimeDerivatives(pc).CopyToVector()
    assert np.ptp(fresh[2]) > 0.5  # the inputs matter
    np.testing.assert_allclose(lin._eval.PerSampleDerivatives(x, u), fresh, rtol=0, atol=1e-12)
    for with_x in (False, True):
        F, _, G = lin.Linearize(x, u, with_x)
        np.testing.assert_allclose(F, fresh, rtol=0, atol=1e-12)
        slope = (fresh[:, 3] - fresh[:, 2]) / 7.0  # F is affine in u
        np.testing.assert_allclose(G[:, :, 0], np.tile(slope, (4, 1)), rtol=0, atol=1e-11)
