"""Evaluation of a model at many samples: batch hooks, compiled symbolic equations and per-sample
AutoDiff give the same inverse.
"""

import numpy as np

import drake_stableinv as dsi
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.nonlinear_systems import MASS_REF, Grid, RelDiff
from tests.systems import CartPole, CartPoleParams, TwoMassParams, TwoMassPlant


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


# --- the per-sample fallback (fast_path="none") ---------------------------------------------


def _SdfCartPole():
    from tests.inversion.multibody_systems import CART_POLE_URL, LoadPlant, Problem

    return Problem(lambda: LoadPlant(CART_POLE_URL), ["CartSlider"], {"PolePin": np.pi})


def test_fallback_values_from_float_evaluations_equal_autodiff():
    """The values-only evaluations of the fallback (F and G = dF/du from 1 + m float evaluations
    through the context) equal one AutoDiff pass, on a Python plant and on a Diagram of Drake's
    cart-pole SDF (a MultibodyPlant, which caches on its input), whose F is also checked against
    a fresh context per sample."""
    from drake_stableinv.inversion.analysis import SelectPorts
    from drake_stableinv.inversion.evaluation import _SystemLinearizer

    rng = np.random.default_rng(7)
    plant = CartPole(CartPoleParams(), False)
    d, mbp, ctx = _SdfCartPole()
    for system, context, x0 in ((plant, None, np.zeros(4)),
                                (d, ctx, np.array([0.0, np.pi, 0.0, 0.0]))):
        u_port, y_port = SelectPorts(system)
        lin = _SystemLinearizer(system, context, u_port, y_port, x0, np.zeros(1), "none")
        x = x0[:, None] + 0.2 * rng.standard_normal((4, 7))
        u = 3.0 * rng.standard_normal((1, 7))
        F, A, G = lin.Linearize(x, u, False)
        F_ad, A_ad, G_ad = lin.Linearize(x, u, True)
        assert A is None and A_ad.shape == (7, 4, 4)
        np.testing.assert_allclose(F, F_ad, rtol=0, atol=1e-13)
        np.testing.assert_allclose(G, G_ad, rtol=0, atol=1e-12 * np.abs(G_ad).max())
        assert np.ptp(G[:, 3, 0]) > 1e-3  # G depends on the state: every sample its own
    pc = mbp.CreateDefaultContext()
    for k in range(7):  # the last system: Drake's answer from a fresh context per sample
        mbp.SetPositionsAndVelocities(pc, x[:, k])
        mbp.get_actuation_input_port().FixValue(pc, u[:, k])
        np.testing.assert_allclose(F[:, k], mbp.EvalTimeDerivatives(pc).CopyToVector(),
                                   rtol=0, atol=1e-12)


def test_fallback_agrees_with_the_fast_path_on_the_cart_pole_sdf():
    """Per-sample evaluation (fast_path="none") and the compiled symbolic fast path give the same
    inverse of Drake's cart-pole SDF, through the mechanical construction and with the Diagram
    inverted as a generic system; the a-posteriori error estimate is below its bound."""
    d, _, ctx = _SdfCartPole()
    ref = Cycloidal(0.0, 2.0, [0.0], [0.5])
    for kind in ("mechanical", "system"):
        fast = dsi.ComputeStableInverse(d, ref, context=ctx, reference_dynamics=kind)
        slow = dsi.ComputeStableInverse(d, ref, context=ctx, reference_dynamics=kind,
                                        fast_path="none")
        assert (fast.info["fast_path"], slow.info["fast_path"]) == ("symbolic", "none")
        assert slow.info["reference_dynamics"] == kind
        t = np.linspace(max(fast.window[0], slow.window[0]), min(fast.window[1],
                                                                  slow.window[1]), 3001)
        u_f, u_s = fast.u_d.vector_values(t), slow.u_d.vector_values(t)
        # to the default tolerance 1e-8 (measured 3e-13 and 1.2e-10 of a peak 8.4 N; the grids of
        # the "system" construction differ by up to 1.6e-5 s, as with the AutoDiff values before)
        assert np.abs(u_s - u_f).max() < 1e-8 * np.abs(u_f).max()
        check = slow.info["verification"]
        assert check["error_estimate"] <= check["bound"]
        assert check["model"] == "system (per sample)"  # through the Drake system itself


def test_multibody_bias_term_reused_forces_equal_drakes_forward_dynamics():
    """MultibodyMechanics.BiasTerm reuses its MultibodyForces across calls: c(q, v) at states
    visited in turn (float and AutoDiffXd) equals -M(q) vdot from Drake's forward dynamics at zero
    input (a damped chain: joint damping is a force element), at every visit."""
    from pydrake.autodiffutils import ExtractValue, InitializeAutoDiff

    from drake_stableinv.inversion.mechanical_view import MultibodyMechanics
    from tests.inversion.multibody_systems import LoadChain

    plant = LoadChain(damping=0.3)
    ctx = plant.CreateDefaultContext()
    plant.get_actuation_input_port().FixValue(ctx, np.zeros(plant.num_actuators()))
    mech = MultibodyMechanics(plant, ctx, np.zeros((3, 2)), np.zeros(3))
    rng = np.random.default_rng(2)
    states = [rng.standard_normal(6) for _ in range(3)]
    for x in states + states[::-1]:
        plant.SetPositionsAndVelocities(ctx, x)
        vdot = plant.EvalTimeDerivatives(ctx).CopyToVector()[3:]
        ref = -plant.CalcMassMatrix(ctx) @ vdot
        np.testing.assert_allclose(mech.BiasTerm(x[:3], x[3:]), ref, rtol=0, atol=1e-12)
        ad = ExtractValue(mech.BiasTerm(InitializeAutoDiff(x[:3]).ravel(),
                                        InitializeAutoDiff(x[3:]).ravel())).ravel()
        np.testing.assert_allclose(ad, ref, rtol=0, atol=1e-12)


def test_multibody_fallback_derivatives_by_differences_match_autodiff():
    """For a MultibodyPlant the fallback's derivatives of M and c on more than a few samples are
    central differences of the float ones (its AutoDiffXd evaluation costs ~25 float ones); they
    equal the AutoDiffXd derivatives to 1e-9 relative (measured 5e-11 on the cart-pole SDF and a
    damped chain); a few samples (the equilibria) keep AutoDiffXd."""
    from drake_stableinv.inversion.evaluation import _MechanicalTerms
    from drake_stableinv.inversion.mechanical_view import MultibodyMechanics
    from tests.inversion.multibody_systems import CART_POLE_URL, LoadChain, LoadPlant

    rng = np.random.default_rng(4)
    for plant in (LoadPlant(CART_POLE_URL), LoadChain(damping=0.3)):
        nq = plant.num_positions()
        B = np.eye(nq)[:, :1]
        terms = _MechanicalTerms(MultibodyMechanics(plant, plant.CreateDefaultContext(), B,
                                                    np.zeros(nq)), nq, B, "none")
        q, v = rng.standard_normal((nq, 12)), 2.0 * rng.standard_normal((nq, 12))
        diff = terms.Terms(q, v, True)
        ad = terms._AutoDiffTerms(q, v, True)
        for a, b, c in zip(diff, ad, terms._DifferenceTerms(q, v), strict=True):
            assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max()
            np.testing.assert_array_equal(a, c)
        for a, b in zip(terms.Terms(q[:, :3], v[:, :3], True),
                        terms._AutoDiffTerms(q[:, :3], v[:, :3], True), strict=True):
            np.testing.assert_array_equal(a, b)


# --- the checks' evaluations one sample at a time through the context -------------------------


def _FeedthroughPlant():
    """``xdot = -x + u``, ``y = x + u`` (2 states): an output that reads the input."""
    from pydrake.systems.framework import LeafSystem

    class Feedthrough(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareContinuousState(2)
            self.DeclareVectorInputPort("u", 2)
            self.DeclareVectorOutputPort("y", 2, self._CalcY)

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            derivatives.get_mutable_vector().SetFromVector(-x + self.get_input_port(0).Eval(context))

        def _CalcY(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            output.SetFromVector(x + self.get_input_port(0).Eval(context))

    return Feedthrough()


def _FreshAnswers(system, context, u_port, y_port, x, u):
    """``xdot``, ``y`` at each sample from a fresh copy of ``context`` (Drake alone)."""
    xdot, y = np.empty(x.shape), np.empty((y_port.size(), x.shape[1]))
    for k in range(x.shape[1]):
        c = context.Clone()
        c.SetContinuousState(x[:, k])
        u_port.FixValue(c, u[:, k])
        xdot[:, k] = system.EvalTimeDerivatives(c).CopyToVector()
        y[:, k] = y_port.Eval(c)
    return xdot, y


def test_check_samples_equal_drakes_fresh_evaluations_bitwise():
    """The one-loop evaluation of the checks (``DrakeEvaluator.Samples``: state set and input
    fixed afresh per sample on the evaluator's own context, the input left alone for an output
    that does not read it; xdot there too for a MultibodyPlant, else on a copy) gives exactly
    what a fresh context per sample gives, and exactly ``BatchEvalTimeDerivatives`` on a copy:
    on a Diagram of Drake's cart-pole SDF (a
    MultibodyPlant, which caches what depends on its state and input; a PointOutput, nonlinear in
    the state) and on a Python system whose output reads the input.  Samples repeat the state
    with another input and the input with another state, so a stale cache would show."""
    from drake_stableinv.inversion.analysis import SelectPorts
    from drake_stableinv.inversion.evaluation import DrakeEvaluator
    from drake_stableinv.multibody import PointOutput
    from tests.inversion.multibody_systems import CART_POLE_URL, LoadPlant, Problem

    rng = np.random.default_rng(3)
    d, _, ctx = Problem(lambda: LoadPlant(CART_POLE_URL),
                        [PointOutput("Pole", "x", (0.0, 0.0, -0.5))], {"PolePin": np.pi})
    ft = _FeedthroughPlant()
    for system, context, feedthrough in ((d, ctx, False), (ft, ft.CreateDefaultContext(), True)):
        u_port, y_port = SelectPorts(system)
        n, m = context.num_continuous_states(), u_port.size()
        x = rng.standard_normal((n, 9))
        u = rng.standard_normal((m, 9))
        x[:, 3], u[:, 5] = x[:, 2], u[:, 4]  # same state, other input; same input, other state
        ev = DrakeEvaluator(system, context, u_port, y_port)
        assert ev._y_reads_u is feedthrough
        assert ev._copy_is_costly is not feedthrough  # xdot in the loop / on a copy
        xdot, y = _FreshAnswers(system, ev.context, u_port, y_port, x, u)
        got_xdot, got_y = ev.Samples(x, u, True, True)
        np.testing.assert_array_equal(got_xdot, xdot)
        np.testing.assert_array_equal(got_y, y)
        np.testing.assert_array_equal(ev.PerSampleDerivatives(x, u), xdot)
        # the output alone, the context left at another input by the last evaluation
        ev.Samples(x[:, :1], -u[:, :1], True, False)
        assert ev.Samples(x, u, False, True)[0] is None
        np.testing.assert_array_equal(ev.Samples(x, u, False, True)[1], y)
        np.testing.assert_array_equal(ev.Output(x, u), y)
        assert ev.Samples(x, u, True, False)[1] is None
        np.testing.assert_array_equal(ev.Samples(x, u, True, False)[0], xdot)
        assert np.ptp(y) > 0.1 and np.ptp(xdot) > 0.1
        assert ev.Samples(x, u, True, True)[1].flags.c_contiguous  # as Output's always was
