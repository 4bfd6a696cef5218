"""hp collocation (discretization="hp", drake_stableinv.inversion.spectral): the Lobatto rule, the
exponential convergence in the degree against the exact linear inverse, the same inverse as the
Hermite-Simpson engine on the flexible joint, the two-link arm and the three-link arm, the
returned trajectories in a Drake simulation, and the options.
"""

import numpy as np
import pytest
from numpy.polynomial import legendre as leg
from pydrake.systems.primitives import LinearSystem

import drake_stableinv as dsi
from drake_stableinv.chapters import ch5, ch6
from drake_stableinv.inversion import nonlinear
from drake_stableinv.inversion.options import NonlinearOptions
from drake_stableinv.inversion.spectral import (
    _BC,
    _LGL,
    _Interpolate,
    _MakeHPGrid,
    _NewtonHP,
)
from drake_stableinv.robots.flexible_arm import FlexibleArm, ThreeLinkArmParams, TwoLinkParams
from drake_stableinv.robots.flexible_joint import FlexibleJointPlant
from tests.inversion.test_mesh import RelativeError
from tests.systems import (
    LIGHTLY_DAMPED_REF,
    THREE_LINK_MOVE,
    LightlyDampedZerosPlant,
    ThreeLinkStartContext,
)


@pytest.mark.parametrize("p", [2, 5, 12, 28])
def test_lobatto_rule_integrates_polynomials_exactly(p):
    """``A_jk = int_-1^tau_j l_k``: exact for polynomials of degree <= p; the nodes are the
    Lobatto points (p = 2: -1, 0, 1, the Hermite-Simpson nodes)."""
    tau, A, T = _LGL(p)
    rng = np.random.default_rng(p)
    c = rng.standard_normal(p + 1)  # a Legendre series of degree p
    exact = leg.legval(tau, leg.legint(c, lbnd=-1.0))
    np.testing.assert_allclose(A @ leg.legval(tau, c), exact, rtol=0, atol=1e-12 * np.abs(c).sum())
    np.testing.assert_allclose(T @ leg.legval(tau, c), c, rtol=0, atol=1e-12 * np.abs(c).sum())
    assert tau[0] == -1.0 and tau[-1] == 1.0 and np.all(np.diff(tau) > 0)
    if p == 2:
        np.testing.assert_allclose(tau, [-1.0, 0.0, 1.0], atol=1e-15)
        np.testing.assert_allclose(A[-1], [1 / 3, 4 / 3, 1 / 3], atol=1e-15)  # Simpson


@pytest.fixture(scope="module")
def lti():
    A, B, C = LightlyDampedZerosPlant()
    plant = LinearSystem(A, B, C, np.zeros((1, 1)))
    exact = dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="linear", tolerance=1e-10,
                                     time_step=5e-3)
    return plant, exact


def test_error_falls_exponentially_with_the_degree(lti):
    """On the move of an LTI plant (zero dynamics linear: the boundary conditions at t0, tf are
    exact) with two intervals, the error of z against the exact linear inverse falls
    geometrically with the degree: by at least 10x per 2 degrees from 4 to 10 (to 4e-9, near
    the accuracy of the reference)."""
    plant, exact = lti
    ref = LIGHTLY_DAMPED_REF
    context = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(context, [0.0])
    report = dsi.AnalyzeZeroDynamics(plant, context)
    opts = NonlinearOptions("sweep", tolerance=1e-12, discretization="hp")
    u_port, y_port = plant.get_input_port(0), plant.get_output_port(0)
    problem = nonlinear._Setup(plant, ref, report, u_port, y_port, context, opts)
    rd = problem.rd
    t = np.linspace(ref.t0, ref.tf, 401)
    z_exact = rd.Coordinates(np.asarray(exact.x_d.vector_values(t)))
    scale = np.abs(z_exact).max()
    errors = []
    for p in (4, 6, 8, 10):
        grid = _MakeHPGrid(ref, [0.0, 0.5, 1.0], [p, p], rd.max_order)
        it, _, _ = _NewtonHP(problem, grid, np.zeros((rd.num_states, grid.times.size)),
                             _BC(problem), 1e-13)
        errors.append(float(np.abs(_Interpolate(grid, it.z, t) - z_exact).max()) / scale)
    errors = np.array(errors)
    assert np.all(errors[1:] < 0.1 * errors[:-1]), errors
    assert errors[-1] < 1e-8, errors
    slope = np.polyfit([4, 6, 8, 10], np.log10(errors), 1)[0]
    assert slope < -0.6, (slope, errors)  # geometric, not algebraic (p + 1 would flatten)


def test_lti_hp_inverse_is_the_exact_linear_inverse(lti):
    plant, exact = lti
    r = dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="sweep", tolerance=1e-6,
                                 discretization="hp")
    assert r.info["mesh"]["kind"] == "hp" and r.info["tails"]["kind"] == "exact"
    assert RelativeError(r, exact, window=exact.window) < 1e-6
    assert r.error_estimate < 1e-5


def test_hp_with_feedback_returns_nu_d(lti):
    """With a pre-stabilizing gain: the same u_d (the sweep's inverse does not depend on it) and
    ``nu_d = u_d - gamma(x_d)`` between the samples too."""
    plant, exact = lti
    n = plant.num_continuous_states()
    K = np.full((1, n), 0.3)
    r = dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="sweep", tolerance=1e-6,
                                 discretization="hp", feedback=K)
    assert RelativeError(r, exact, window=exact.window) < 1e-6
    t = np.random.default_rng(1).uniform(r.window[0], r.window[1], 2000)
    u, x = r.u_d.vector_values(t), r.x_d.vector_values(t)
    nu = r.info["nu_d"].vector_values(t)
    np.testing.assert_allclose(nu, u + K @ x, rtol=0, atol=1e-6 * np.abs(u).max())


@pytest.fixture(scope="module")
def flexible_joint():
    plant = FlexibleJointPlant()
    ref = ch5.ThesisReference()
    context = ch5.MakeStartContext(plant, 0.0)
    kw = dict(context=context, output_port_index="y", tolerance=1e-7)
    hs = dsi.ComputeStableInverse(plant, ref, **kw)
    hp = dsi.ComputeStableInverse(plant, ref, discretization="hp", **kw)
    return plant, ref, hs, hp


def test_flexible_joint_hp_agrees_with_hermite_simpson(flexible_joint):
    """The same inverse to the tolerance (two discretizations of the same boundary-value
    problem), with fewer collocation nodes, and the returned trajectories checked a posteriori."""
    _, _, hs, hp = flexible_joint
    assert RelativeError(hp, hs) < 1e-6
    assert hp.error_estimate < 1e-6
    assert hp.info["mesh"]["nodes"] < hs.info["mesh"]["nodes"]
    assert hp.info["tails"]["junctions"] == pytest.approx(hs.info["tails"]["junctions"],
                                                         abs=0.5)


@pytest.mark.slow
def test_flexible_joint_hp_replays_in_drake(flexible_joint):
    """The feedforward u_d of the hp inverse through the plant (open loop, from x_d(t_a)) tracks
    y_d as the Hermite-Simpson one does."""
    _, ref, hs, hp = flexible_joint
    errs = []
    for r in (hs, hp):
        diagram, loggers = dsi.MakeFeedforwardDiagram(FlexibleJointPlant(), r)
        t_a, _ = r.window
        log = dsi.SimulateDiagram(diagram, loggers, start_time=t_a, end_time=ref.tf + 0.5,
                                  initial_state=r.x_d.value(t_a).ravel(), accuracy=1e-10)
        errs.append(float(max(dsi.MaxTrackingError(log.times, log.data["y"], ref, t_a))))
    assert errs[1] < max(2.0 * errs[0], 1e-6), errs


def test_two_link_hp_agrees_with_hermite_simpson():
    arm = TwoLinkParams().ToArmParams()
    plant = FlexibleArm(arm)
    ref = ch6.DefaultReference()
    kw = dict(context=ch6.MakeStartContext(plant, ref.y0), method="sweep", tolerance=1e-6,
              output_port_index="y")
    hs = dsi.ComputeStableInverse(plant, ref, **kw)
    hp = dsi.ComputeStableInverse(plant, ref, discretization="hp", **kw)
    assert RelativeError(hp, hs) < 1e-5
    assert hp.error_estimate < 1e-5
    assert hp.info["mesh"]["nodes"] < hs.info["mesh"]["nodes"]


def _ThreeLink(tol):
    plant = FlexibleArm(ThreeLinkArmParams())
    context = ThreeLinkStartContext(plant)
    kw = dict(context=context, output_port_index="y", tolerance=tol)
    return (dsi.ComputeStableInverse(plant, THREE_LINK_MOVE, **kw),
            dsi.ComputeStableInverse(plant, THREE_LINK_MOVE, discretization="hp", **kw))


def test_three_link_hp_agrees_with_hermite_simpson():
    """18 states, a window of 200 s at 1e-3: the same inverse, fewer nodes."""
    hs, hp = _ThreeLink(1e-3)
    assert RelativeError(hp, hs, num=40001) < 1e-2  # both within the tolerance of the truth
    assert hp.error_estimate < 1e-3
    assert hp.info["mesh"]["nodes"] < hs.info["mesh"]["nodes"]
    assert hp.info["collocated_window"] == pytest.approx(hs.info["collocated_window"], abs=1.0)


@pytest.mark.slow
def test_three_link_hp_at_1e_8():
    """At the default tolerance: the same inverse as Hermite-Simpson to ~ the tolerance with
    under a fifth of its collocation nodes."""
    hs, hp = _ThreeLink(1e-8)
    assert RelativeError(hp, hs, num=200001) < 1e-7
    assert hp.error_estimate < 1e-7
    assert hp.info["mesh"]["nodes"] < 0.2 * hs.info["mesh"]["nodes"]


def test_options():
    with pytest.raises(ValueError, match="discretization must be"):
        NonlinearOptions("sweep", discretization="chebyshev")
    with pytest.raises(ValueError, match="discretization='hp' is an option of method 'sweep'"):
        NonlinearOptions("min_energy", discretization="hp")
    with pytest.raises(ValueError, match="discretization='hp'"):
        NonlinearOptions("sweep", time_step=1e-3, discretization="hp")
    with pytest.raises(ValueError, match="discretization='hp'"):
        NonlinearOptions("sweep", tails="collocated", discretization="hp")


def test_hp_on_drakes_cart_pole_sdf_and_a_reference_from_data():
    """A system nobody here wrote (Drake's cart-pole SDF in a Diagram) and a reference made from
    samples (``SmoothReference``): the hp inverse agrees with the Hermite-Simpson one to the
    tolerance and passes its own a-posteriori check."""
    from drake_stableinv.trajectories import Cycloidal, SmoothReference
    from tests.inversion.multibody_systems import CART_POLE_URL, LoadPlant, Problem

    diagram, _, ctx = Problem(lambda: LoadPlant(CART_POLE_URL), ["CartSlider"], {"PolePin": np.pi})
    ts = np.linspace(0.0, 2.0, 21)
    data = SmoothReference(ts, Cycloidal(0.0, 2.0, [0.0], [0.5]).value(ts).reshape(1, -1), order=2)
    hs = dsi.ComputeStableInverse(diagram, data, context=ctx)
    hp = dsi.ComputeStableInverse(diagram, data, context=ctx, method="sweep",
                                  discretization="hp")
    check = hp.info["verification"]
    assert check["error_estimate"] <= check["bound"]
    t = np.linspace(max(hs.window[0], hp.window[0]), min(hs.window[1], hp.window[1]), 4001)
    u_hs, u_hp = hs.u_d.vector_values(t), hp.u_d.vector_values(t)
    # to the default tolerance 1e-8 (measured 2.8e-10 of the peak)
    assert np.abs(u_hp - u_hs).max() < 1e-8 * np.abs(u_hs).max()
