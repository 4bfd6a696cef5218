"""The robust term nu_0 of thesis Theorems 8 (4.38) and 9 (4.47) for matched uncertainty
(drake_stableinv.control.robust): the Lyapunov matrix, the formula and the inequality behind
(4.40)-(4.41), the input matrix g(x) of a mechanical plant, the linearized error dynamics (4.13),
and closed-loop tests on the two-link arm (Ch. 6, joint PD (6.70) -- low gains, so the
feedforward matters) with an input disturbance within the bound: the robust error is at least 5x
below the nominal one, and with (4.38) the error decays (asymptotic tracking) while with (4.47)
it stays at its ultimate bound."""

import numpy as np
import pytest

from drake_stableinv.chapters import ch6 as ch6
from drake_stableinv.control.approaches import (
    ComputeApproachIInverse,
    MakeApproachIDiagram,
    MakeApproachIIDiagram,
)
from drake_stableinv.control.robust import (
    InputMatrixFromSystem,
    LinearizedErrorDynamics,
    LyapunovMatrix,
    MakeRobustTerm,
    MatchedUncertainty,
    MechanicalInputMatrix,
    RobustTerm,
)
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.robots.flexible_arm import (
    FlexibleArm,
    InputMatrix,
    LinearizeAtRest,
    MassMatrix,
    TwoLinkParams,
)
from drake_stableinv.simulation import SimulateDiagram

ARM = TwoLinkParams().ToArmParams()
N_Q = ARM.num_positions
N_X = 2 * N_Q
REF = ch6.DefaultReference()
X_REST = ch6.RestState(ARM, REF.y0)
GAINS = ch6.TwoLinkGains().PdGains(N_Q)
K = GAINS.StateGain()
#: Lyapunov weight on the measured joint angles (the unmeasured, lightly damped flexible modes
#: get a small weight, which keeps the term's gain -- and the loop's stiffness -- low).
Q_THETA = np.diag(np.r_[1.0, 1.0, 1e-3 * np.ones(N_X - 2)])
RHO = 0.1  # [N m], the bound on ||Delta||
START = -1.0  # [s] from rest, T = 2 s before t0 = 1 s (truncation error ~2e-5 rad)
ACCURACY = 1e-4  # the errors measured here are 1e-3..1e-1 rad; RK3's error is below 1e-6 rad


def Disturbance(t):
    """A matched input disturbance [N m], ||d(t)|| <= 0.071 < RHO."""
    return np.array([0.04 + 0.02 * np.sin(3.0 * t), -0.03 + 0.01 * np.cos(2.0 * t)])


CONSTANT = np.array([0.05, -0.03])  # ||d|| = 0.058 < RHO


def StartContext(plant):
    return ch6.MakeStartContext(plant, REF.y0)


@pytest.fixture(scope="module")
def inverse():
    plant = FlexibleArm(ARM)
    return ComputeStableInverse(plant, REF, context=StartContext(plant), method="sweep",
                                tolerance=1e-6, output_port_index="y")


def Run(inverse, *, robust, disturbance, end, approach="II"):
    plant = FlexibleArm(ARM)
    term = None
    if robust is not None:
        eps0, beta0 = robust
        term = MakeRobustTerm(plant, GAINS, StartContext(plant), RHO, eps0=eps0, beta0=beta0,
                              Q=Q_THETA, t_ref=START)
    unc = MatchedUncertainty.InputDisturbance(N_X, disturbance)
    if approach == "II":
        td = MakeApproachIIDiagram(plant, GAINS, inverse, robust=term, uncertainty=unc,
                                   output_port="y", log_period=0.01)
    else:
        td = MakeApproachIDiagram(plant, GAINS, inverse, robust=term, uncertainty=unc,
                                  output_port="y", log_period=0.01)
    log = SimulateDiagram(td.diagram, td.loggers, start_time=START, end_time=end,
                          initial_state=X_REST, integrator="runge_kutta3", accuracy=ACCURACY,
                          grid_anchor="start")
    e_y = np.abs(log.data["y"] - REF.value(log.times))
    e_x = np.linalg.norm(log.data["x"] - inverse.x_d.vector_values(log.times), axis=0)
    return log, e_y, e_x


def WindowMax(times, e, starts):
    return np.array([e[..., (times >= a) & (times < a + 1.0)].max() for a in starts])


# ------------------------------------------------------------------------------------------
# the pieces
# ------------------------------------------------------------------------------------------


def test_lyapunov_matrix_solves_the_equation_and_rejects_bad_input():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 5)) - 4.0 * np.eye(5)
    assert np.max(np.linalg.eigvals(A).real) < 0
    Q = np.diag([1.0, 2.0, 3.0, 4.0, 5.0])
    P = LyapunovMatrix(A, Q)
    np.testing.assert_allclose(A.T @ P + P @ A, -Q, atol=1e-12)
    np.testing.assert_array_equal(P, P.T)
    assert np.min(np.linalg.eigvalsh(P)) > 0
    np.testing.assert_allclose(A.T @ LyapunovMatrix(A) + LyapunovMatrix(A) @ A, -np.eye(5),
                               atol=1e-12)
    with pytest.raises(ValueError, match="not Hurwitz"):
        LyapunovMatrix(A + 10.0 * np.eye(5))
    with pytest.raises(ValueError, match="positive definite"):
        LyapunovMatrix(A, -Q)
    with pytest.raises(ValueError, match="square"):
        LyapunovMatrix(np.ones((2, 3)))


def test_robust_term_formula_bound_and_lyapunov_inequality():
    """nu_0 = -rho mu / (|mu| + eps), mu = g^T (2 P x_e) rho (4.38)/(4.39)/(4.47); |nu_0| < rho; and
    the step of the proofs (4.40)-(4.41): dV/dx_e g (nu_0 + Delta) <= eps for every
    |Delta| <= rho."""
    rng = np.random.default_rng(1)
    n, m = 6, 2
    A = rng.standard_normal((n, n)) - 3.0 * np.eye(n)
    P = LyapunovMatrix(A)
    G = rng.standard_normal((n, m))
    rho, eps0, beta0 = 0.7, 1e-2, 0.5
    term_38 = RobustTerm(P, lambda x: G, rho, eps0=eps0, beta0=beta0)
    term_47 = RobustTerm(P, lambda x: G, rho, eps0=eps0, beta0=0.0)
    assert term_38.num_input_ports() == 2 and term_38.get_output_port(0).size() == m
    worst = -np.inf
    for _ in range(200):
        x, x_d = rng.standard_normal(n), rng.standard_normal(n)
        x_e = (x - x_d) * 10.0 ** rng.uniform(-4, 0)
        x = x_d + x_e
        t = rng.uniform(-1.0, 5.0)
        mu = G.T @ (2.0 * P @ x_e) * rho
        for term, eps in ((term_38, eps0 * np.exp(-beta0 * t)), (term_47, eps0)):
            assert term.Epsilon(t) == pytest.approx(eps, rel=1e-14)
            nu0 = term.Evaluate(x, x_d, t)
            np.testing.assert_allclose(nu0, -rho * mu / (np.linalg.norm(mu) + eps), rtol=1e-10)
            assert np.linalg.norm(nu0) < rho
            dV_g = 2.0 * x_e @ P @ G  # dV/dx_e g
            for _ in range(5):
                delta = rng.standard_normal(m)
                delta *= rho * rng.uniform(0, 1) / np.linalg.norm(delta)
                worst = max(worst, (dV_g @ (nu0 + delta)) / eps)
            delta = rho * dV_g / np.linalg.norm(dV_g)  # the worst Delta within the bound
            assert dV_g @ (nu0 + delta) <= eps * (1 + 1e-12)
    assert worst <= 1.0
    # the same through the system's ports
    ctx = term_38.CreateDefaultContext()
    ctx.SetTime(0.3)
    x, x_d = rng.standard_normal(n), rng.standard_normal(n)
    term_38.GetInputPort("x").FixValue(ctx, x)
    term_38.GetInputPort("x_d").FixValue(ctx, x_d)
    np.testing.assert_allclose(term_38.GetOutputPort("nu0").Eval(ctx),
                               term_38.Evaluate(x, x_d, 0.3), rtol=1e-15)


def test_robust_term_edge_cases_and_errors():
    P = np.eye(2)
    g = lambda x: np.array([[0.0], [1.0]])  # noqa: E731
    term = RobustTerm(P, g, 0.5, eps0=1e-3, beta0=1.0)
    np.testing.assert_array_equal(term.Evaluate(np.ones(2), np.ones(2), 0.0), [0.0])  # x_e = 0
    # eps underflows to 0 at late times: a unit vector, no NaN (and 0 at x_e = 0)
    assert term.Epsilon(1e4) == 0.0
    np.testing.assert_allclose(term.Evaluate(np.array([0.0, 1e-3]), np.zeros(2), 1e4), [-0.5])
    np.testing.assert_array_equal(term.Evaluate(np.zeros(2), np.zeros(2), 1e4), [0.0])
    rho_fn = RobustTerm(P, g, lambda x_e, t: 0.0)
    np.testing.assert_array_equal(rho_fn.Evaluate(np.ones(2), np.zeros(2), 0.0), [0.0])
    with pytest.raises(ValueError, match="eps0 > 0"):
        RobustTerm(P, g, 0.5, eps0=0.0)
    with pytest.raises(ValueError, match="beta0 >= 0"):
        RobustTerm(P, g, 0.5, beta0=-1.0)
    with pytest.raises(ValueError, match="symmetric positive definite"):
        RobustTerm(-P, g, 0.5)
    with pytest.raises(ValueError, match="rho"):
        RobustTerm(P, g, -1.0)
    with pytest.raises(ValueError, match="input_matrix"):
        RobustTerm(P, g, 0.5, num_inputs=2).Evaluate(np.ones(2), np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="rho\\(x_e, t\\)"):
        RobustTerm(P, g, lambda x_e, t: np.nan).Evaluate(np.ones(2), np.zeros(2), 0.0)


def test_input_matrix_of_the_arm_and_error_dynamics():
    plant = FlexibleArm(ARM)
    g_mech = MechanicalInputMatrix(plant)
    g_num = InputMatrixFromSystem(plant)
    rng = np.random.default_rng(2)
    B = np.asarray(InputMatrix(ARM))
    for _ in range(3):
        x = X_REST + 0.3 * rng.standard_normal(N_X)
        G = g_mech(x)
        assert G.shape == (N_X, 2)
        np.testing.assert_array_equal(G[:N_Q], 0.0)
        np.testing.assert_allclose(G[N_Q:], np.linalg.solve(MassMatrix(ARM, x[:N_Q]), B),
                                   rtol=1e-12)
        np.testing.assert_allclose(g_num(x), G, atol=1e-9 * np.abs(G).max())
    A_e = LinearizedErrorDynamics(plant, GAINS, StartContext(plant))
    A, Bl, _ = LinearizeAtRest(ARM, X_REST[:N_Q])
    np.testing.assert_allclose(A_e, A - Bl @ K, atol=1e-9 * np.abs(A).max())
    assert np.max(np.linalg.eigvals(A_e).real) < -0.2  # the PD loop is stable (slowest -0.25)
    term = MakeRobustTerm(plant, GAINS, StartContext(plant), RHO, Q=Q_THETA)
    np.testing.assert_allclose(A_e.T @ term.P + term.P @ A_e, -Q_THETA, atol=1e-9)
    with pytest.raises(ValueError, match="no method"):
        MechanicalInputMatrix(object())


def test_matched_uncertainty_models():
    n = 4
    cases = [
        (MatchedUncertainty.InputDisturbance(n, [0.1, -0.2]), [0.1, -0.2]),
        (MatchedUncertainty.InputDisturbance(n, lambda t: np.array([t, 2 * t])), [0.5, 1.0]),
        (MatchedUncertainty.ActuatorGainError(n, [1.1, 0.9]), [0.3, -0.1]),
        (MatchedUncertainty.ViscousFriction(n, [0.2, 0.4], [2, 3]), [-0.2 * 5.0, -0.4 * 6.0]),
    ]
    x, u = np.array([1.0, 2.0, 5.0, 6.0]), np.array([3.0, 1.0])
    for system, expected in cases:
        ctx = system.CreateDefaultContext()
        ctx.SetTime(0.5)
        system.GetInputPort("x").FixValue(ctx, x)
        system.GetInputPort("u").FixValue(ctx, u)
        np.testing.assert_allclose(system.GetOutputPort("delta").Eval(ctx), expected, rtol=1e-14)
    with pytest.raises(ValueError, match="one coefficient"):
        MatchedUncertainty.ViscousFriction(n, [0.1], [2, 3])


# ------------------------------------------------------------------------------------------
# closed loop on the two-link arm
# ------------------------------------------------------------------------------------------


def test_robust_term_beats_nominal_by_5x_under_input_disturbance(inverse):
    end = 6.0
    _, e_nom, _ = Run(inverse, robust=None, disturbance=Disturbance, end=end)
    log, e_rob, _ = Run(inverse, robust=(1e-3, 0.0), disturbance=Disturbance, end=end)  # (4.47)
    nominal, robust = e_nom.max(axis=1), e_rob.max(axis=1)
    # the nominal loop: steady offsets ~ Kp^-1 d (0.08 and 0.08 rad) plus the transients
    assert np.all(nominal > 0.08)
    ratio = nominal / robust
    assert np.all(ratio >= 5.0), ratio  # measured: about 20x and 27x
    assert np.max(np.linalg.norm(log.data["nu0"], axis=0)) < RHO


def test_asymptotic_tracking_with_4_38_and_ultimate_bound_with_4_47(inverse):
    """Constant matched disturbance: with eps0 exp(-beta0 (t - t_ref)) the error keeps decaying
    (Theorem 8), with a constant eps0 it settles at a nonzero ultimate bound (Theorem 9)."""
    end = 9.0
    beta0 = 0.2
    log38, e38, x38 = Run(inverse, robust=(1e-2, beta0), disturbance=lambda t: CONSTANT, end=end)
    log47, e47, x47 = Run(inverse, robust=(1e-2, 0.0), disturbance=lambda t: CONSTANT, end=end)
    windows = np.arange(3.0, end)  # after the move (t0 = 1, tf = 3 s)
    w38 = WindowMax(log38.times, e38, windows)
    w47 = WindowMax(log47.times, e47, windows)
    assert np.all(np.diff(w38) < 0), w38  # monotone decay of the tip error
    late = log38.times >= 4.0
    rate38 = -np.polyfit(log38.times[late], np.log(x38[late]), 1)[0]
    rate47 = -np.polyfit(log47.times[late], np.log(x47[late]), 1)[0]
    # |x_e| follows eps(t) through the slowest closed-loop mode (Re = -0.25): measured 0.14 /s
    assert 0.1 < rate38 <= 1.2 * beta0, rate38
    assert abs(rate47) < 0.03, rate47  # (4.47): no decay, the ultimate bound (4.52)
    assert w38[-1] < 0.5 * w47[-1]
    assert w47[-1] > 0.5 * w47[0]


def test_robust_loops_of_approaches_I_and_II_agree(inverse):
    plant = FlexibleArm(ARM)
    inv_I = ComputeApproachIInverse(plant, GAINS, REF, context=StartContext(plant),
                                    method="sweep", tolerance=1e-6, output_port="y")
    end = 1.5
    log_I, _, _ = Run(inv_I, robust=(1e-3, 0.0), disturbance=Disturbance, end=end, approach="I")
    log_II, _, _ = Run(inverse, robust=(1e-3, 0.0), disturbance=Disturbance, end=end)
    assert np.max(np.abs(log_I.data["y"] - log_II.data["y"])) < 1e-8
    assert np.max(np.abs(log_I.data["nu0"] - log_II.data["nu0"])) < 1e-8
