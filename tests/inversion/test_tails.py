"""Closed-form tails of the nonlinear inverse (drake_stableinv.inversion.tails, adaptive):
against the exact linear inverse (an LTI plant: the junctions are the move's ends) and against
the inverse with collocated tails (the flexible joint), the returned trajectories in Drake
diagrams and simulations, window checks on the closed form, and the options.
"""

import numpy as np
import pytest
import scipy.linalg
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LinearSystem, LogVectorOutput, TrajectorySource

import drake_stableinv as dsi
from drake_stableinv.chapters import ch5
from drake_stableinv.exceptions import PreviewWindowError
from drake_stableinv.inversion.tails import _Tail
from drake_stableinv.robots.flexible_joint import FlexibleJointPlant
from tests.inversion.test_mesh import RelativeError
from tests.systems import LIGHTLY_DAMPED_REF, LightlyDampedZerosPlant


@pytest.fixture(scope="module")
def lti():
    A, B, C = LightlyDampedZerosPlant()
    plant = LinearSystem(A, B, C, np.zeros((1, 1)))
    result = dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="sweep", tolerance=1e-6)
    exact = dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="linear", tolerance=1e-6,
                                     time_step=1e-2)
    return plant, (A, B, C), result, exact


@pytest.fixture(scope="module")
def flexible_joint():
    plant = FlexibleJointPlant()
    ref = ch5.ThesisReference()
    context = ch5.MakeStartContext(plant, 0.0)
    kw = dict(context=context, output_port_index="y", tolerance=1e-7)
    exact = dsi.ComputeStableInverse(plant, ref, **kw)
    collocated = dsi.ComputeStableInverse(plant, ref, tails="collocated", **kw)
    return plant, ref, exact, collocated


def test_lti_tails_are_the_exact_linear_inverse(lti):
    _, (A, B, C), r, exact = lti
    info = r.info["tails"]
    assert info["kind"] == "exact" and info["junctions"] == [0.0, 1.0]  # R = 0: the move only
    assert min(info["pieces"]) > 0 and r.info["collocated_window"] == (0.0, 1.0)
    assert RelativeError(r, exact, window=exact.window) < 1e-6
    # in the tails x_d is a solution of the plant: xdot = A x + B u, y = y_d (at rest)
    t = np.concatenate([np.linspace(r.window[0], -0.01, 500), np.linspace(1.01, 50.0, 500)])
    x, u = r.x_d.vector_values(t), r.u_d.vector_values(t)
    xdot = r.x_d.derivative(1).vector_values(t)
    scale = np.abs(exact.x_d.derivative(1).vector_values(np.linspace(0, 1, 101))).max()
    assert np.abs(xdot - (A @ x + B @ u)).max() < 1e-5 * scale
    np.testing.assert_allclose(C @ x, LIGHTLY_DAMPED_REF.value(t), rtol=0, atol=1e-9)


def test_nonlinear_tails_agree_with_collocated_tails(flexible_joint):
    """Two algorithms on the same window: the closed form from the junctions on, and the
    collocation of the whole window."""
    _, ref, exact, collocated = flexible_joint
    assert exact.window == pytest.approx(collocated.window, abs=0)  # the default window
    j0, j1 = exact.info["tails"]["junctions"]
    t_a, t_b = exact.window
    assert t_a < j0 < ref.t0 and ref.tf < j1 < t_b  # nonlinear: the junctions are outside
    # fewer collocated nodes (0.87x at tol 1e-7; it was 0.6x while the junctions held the
    # bearing's small states only to ~1e-4 of their own size, see test_fast_moves.py)
    assert exact.info["mesh"]["nodes"] < collocated.info["mesh"]["nodes"]
    assert RelativeError(exact, collocated, num=100001) < 2e-7  # both within 1e-7
    assert exact.info["tails"]["residual"] < 1e-6
    # the decay at the window ends is that of the closed form, below the tolerance
    assert max(exact.info["decay"]) <= 1e-7


def test_tails_in_drake_diagrams_and_simulations(lti):
    plant, (A, B, C), r, _ = lti
    diagram, loggers = dsi.MakeFeedforwardDiagram(plant, r)
    t_a, t_b = r.window
    log = dsi.SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b,
                              initial_state=r.x_d.value(t_a).ravel(), accuracy=1e-10)
    assert log.times[0] < t_a + 0.01 and log.times[-1] == pytest.approx(t_b)
    assert max(dsi.MaxTrackingError(log.times, log.data["y"], r.reference)) < 1e-6
    # the sources: values, a derivative output, AutoDiff and symbolic conversion, Clone
    builder = DiagramBuilder()
    u_src = builder.AddSystem(r.MakeFeedforwardSource())
    x_src = builder.AddSystem(r.MakeDesiredStateSource())
    xdot_src = builder.AddSystem(TrajectorySource(r.x_d, output_derivative_order=1))
    logger = LogVectorOutput(xdot_src.get_output_port(), builder, 0.5)
    d = builder.Build()
    sim = Simulator(d)
    sim.AdvanceTo(60.0)
    data = logger.FindLog(sim.get_context()).data()
    t_log = logger.FindLog(sim.get_context()).sample_times()
    tail = t_log > 1.0  # the post tail: xdot_d = A x_d + B u_d of the closed form
    xs = r.x_d.vector_values(t_log[tail])
    us = r.u_d.vector_values(t_log[tail])
    np.testing.assert_allclose(data[5:, tail], A @ xs + B @ us, rtol=0,
                               atol=1e-5 * np.abs(data[5:]).max())
    ad = d.ToAutoDiffXd()
    ctx = ad.CreateDefaultContext()
    ctx.SetTime(-3.0)
    u_ad = ad.GetSubsystemByName(u_src.get_name()).get_output_port().Eval(
        ad.GetSubsystemContext(ad.GetSubsystemByName(u_src.get_name()), ctx))
    assert u_ad[0].value() == pytest.approx(r.u_d.value(-3.0)[0, 0], rel=1e-14)
    assert d.ToSymbolic() is not None
    clone = x_src.Clone()
    c_ctx = clone.CreateDefaultContext()
    c_ctx.SetTime(100.0)
    np.testing.assert_array_equal(clone.get_output_port().Eval(c_ctx), r.x_d.value(100.0).ravel())


def test_short_user_window_names_the_window_the_tails_need(flexible_joint):
    plant, ref, exact, _ = flexible_joint
    kw = dict(context=ch5.MakeStartContext(plant, 0.0), output_port_index="y", tolerance=1e-7)
    with pytest.raises(PreviewWindowError, match="has not decayed") as info:
        dsi.ComputeStableInverse(plant, ref, window=(ref.t0 - 1.0, ref.tf + 2.0), **kw)
    lo, hi = info.value.needed_window
    assert lo < ref.t0 - 1.0 and hi > ref.tf + 2.0
    r = dsi.ComputeStableInverse(plant, ref, window=(lo, hi), **kw)
    assert max(r.info["decay"]) <= 1e-7 and r.window == (lo, hi)


def test_closed_form_of_ill_conditioned_modes():
    """The eigenvector path and the matrix-exponential path of a tail agree (a Jordan-like
    block forces the latter)."""
    T = np.array([[-1.0, 1.0], [0.0, -1.0 - 1e-12]])
    Q = np.eye(2)
    w = np.array([0.3, -0.2])
    tail = _Tail("post", 0.0, np.zeros(2), np.zeros(2), np.zeros(1), Q, T, w, np.eye(2),
                 np.ones((1, 2)), None, np.zeros(1))
    s = np.array([0.0, 0.5, 2.0, 7.0])
    ref = np.column_stack([scipy.linalg.expm(T * si) @ w for si in s])
    np.testing.assert_allclose(tail.Z(s), ref, rtol=1e-12, atol=1e-15)
    assert tail._Modes()[0] is None
    assert np.all(tail.Envelope(s, np.eye(2)) >= np.abs(ref) - 1e-15)


def test_options_of_the_grid_and_the_tails():
    A, B, C = LightlyDampedZerosPlant()
    plant = LinearSystem(A, B, C, np.zeros((1, 1)))
    with pytest.raises(ValueError, match="tails='exact' is an option of method 'sweep'"):
        dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="min_energy", tails="exact")
    with pytest.raises(ValueError, match="mesh='adaptive' places its own nodes"):
        dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="sweep", mesh="adaptive",
                                 time_step=0.01)
    with pytest.raises(ValueError, match="mesh must be"):
        dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="sweep", mesh="fine")
    with pytest.raises(ValueError, match="tails must be"):
        dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="sweep", tails="closed")
    # a time_step keeps the uniform grid and the collocated tails (the behaviour before)
    r = dsi.ComputeStableInverse(plant, LIGHTLY_DAMPED_REF, method="sweep", tolerance=1e-4,
                                 time_step=0.05)
    assert r.info["mesh"]["kind"] == "uniform" and r.info["tails"] == {"kind": "collocated"}
    assert r.info["time_step"] == 0.05


def test_the_blocked_backward_recurrence_equals_the_loop():
    """``_BackwardRecurrence`` (blocks, one cumulative sum each) against the plain loop
    ``c_j = exp(mu (s_(j+1) - s_j)) c_(j+1) + inc_j``, with the arm's zero-dynamics rates
    (slow lightly damped to fast) over a 500 s profile: many blocks for the fast modes."""
    from drake_stableinv.inversion.tails import _BackwardRecurrence

    rng = np.random.default_rng(3)
    K = 2500
    s = np.sort(np.concatenate([[0.0], rng.uniform(0.0, 500.0, K - 1)]))
    mu = np.array([-0.036 + 2.70j, -0.036 - 2.70j, -27.3 + 68.6j, -65.3, -0.78 + 6.57j])
    inc = (rng.normal(size=(mu.size, K - 1)) + 1j * rng.normal(size=(mu.size, K - 1))) * np.exp(
        -0.05 * s[:-1])[None, :]
    ref = np.empty((mu.size, K), dtype=complex)
    ref[:, -1] = rng.normal(size=mu.size)
    E = np.exp(mu[:, None] * np.diff(s)[None, :])
    for j in range(K - 2, -1, -1):
        ref[:, j] = E[:, j] * ref[:, j + 1] + inc[:, j]
    out = np.empty_like(ref)
    out[:, -1] = ref[:, -1]
    _BackwardRecurrence(out, mu, s, inc)
    scale = np.abs(ref).max(axis=1, keepdims=True)
    assert np.max(np.abs(out - ref) / scale) < 1e-12
