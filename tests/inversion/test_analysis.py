"""Zero-dynamics analysis, references and the demo CLI (issue 2)."""

import json

import numpy as np
import pytest
from pydrake.systems.primitives import AffineSystem, LinearSystem
from pydrake.trajectories import PiecewisePolynomial

import drake_stableinv as dsi
from drake_stableinv import cli
from drake_stableinv.robots.flexible_joint import ThesisReference
from drake_stableinv.trajectories import (
    Cycloidal,
    Quintic,
    ReferenceFromSpec,
    SmoothPolynomial,
    TrajectoryReference,
)
from tests.systems import InvariantZeros, RandomLti


@pytest.mark.parametrize("seed", range(12))
def test_zero_dynamics_eigenvalues_equal_invariant_zeros(seed):
    rng = np.random.default_rng(100 + seed)
    m = 1 + seed % 2
    if m == 1:
        r = 1 + seed % 3
        A, B, C, zeros = RandomLti(rng, 1, [r], [r + 3], [1])
        expected_r = (r,)
    else:
        A, B, C, zeros = RandomLti(rng, 2, [1, 2], [3, 4], [1, 1])
        expected_r = (1, 2)
    plant = LinearSystem(A, B, C, np.zeros((m, m)))
    zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    assert zd.relative_degree == expected_r
    ours = zd.eigenvalues
    rosenbrock = InvariantZeros(A, B, C)
    assert len(ours) == len(zeros) == len(rosenbrock)
    for other in (zeros, rosenbrock):
        # every eigenvalue has a partner (the sets agree; no sorting ambiguity for pairs)
        dist = np.abs(ours[:, None] - np.asarray(other)[None, :])
        assert np.max(dist.min(axis=1)) < 1e-6 and np.max(dist.min(axis=0)) < 1e-6
    assert zd.num_unstable == int(np.sum(zeros.real > 0))
    assert zd.num_stable + zd.num_unstable == len(zeros)
    assert zd.is_hyperbolic


def test_affine_system_and_preview_time():
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    C = np.array([[2.0, -1.0, 0.0]])  # zero at s = +2
    plant = AffineSystem(A, B, np.zeros(3), C, np.zeros((1, 1)), np.zeros(1))
    zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext())
    assert zd.relative_degree == (2,)
    assert np.allclose(zd.eigenvalues, [2.0])
    assert zd.decoupling_matrix[0, 0] == pytest.approx(-1.0)
    assert zd.preview_time(1e-6) == (pytest.approx(np.log(1e6) / 2.0), 0.0)
    with pytest.raises(ValueError, match=r"tol"):
        zd.preview_time(2.0)


def test_nonzero_operating_point_gives_full_input():
    """An affine system at rest with a constant input: u_d is the full input, not a deviation."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    C = np.array([[2.0, -1.0, 0.0]])
    f0 = np.array([0.0, 0.0, -3.0])  # a drift balanced by u0 = 3
    plant = AffineSystem(A, B, f0, C, np.zeros((1, 1)), np.zeros(1))
    ctx = plant.CreateDefaultContext()
    plant.get_input_port().FixValue(ctx, [3.0])
    result = dsi.ComputeStableInverse(plant, Cycloidal(0.0, 1.0, [0.0], [0.5]), context=ctx)
    assert result.u_samples[0, 0] == pytest.approx(3.0, abs=1e-7)
    # end equilibrium: A x + B u + f0 = 0 with y = 0.5; u_eq = 3 + 0.5 * 6 / 2
    assert result.u_samples[0, -1] == pytest.approx(3.0 + 0.5 * 6.0 / 2.0, rel=1e-8)


def test_reference_derivatives_match_finite_differences():
    refs = [
        Cycloidal(0.5, 2.0, [0.0, 1.0], [2.0, -1.0]),
        Quintic(0.0, 1.0, [0.0], [1.0]),
        SmoothPolynomial(0.0, 2.0, [1.0], [0.0], smoothness=4),
        TrajectoryReference(Quintic(0.0, 1.0, [0.0], [1.0]).ToPiecewisePolynomial(50)),
    ]
    h = 1e-5
    for ref in refs:
        t = np.linspace(ref.t0 + 0.05, ref.tf - 0.05, 7)
        d = ref.Derivatives(t, 3)
        for k in range(3):
            fd = (ref.Derivatives(t + h, k)[k] - ref.Derivatives(t - h, k)[k]) / (2 * h)
            scale = max(1.0, np.max(np.abs(d[k + 1])))
            if isinstance(ref, TrajectoryReference) and k >= 1:
                continue  # cubic pieces: only the first derivative is smooth
            assert np.allclose(fd, d[k + 1], atol=1e-5 * scale), (type(ref).__name__, k)
        # at rest outside the move
        out = ref.Derivatives(np.array([ref.t0 - 1.0, ref.tf + 1.0]), 3)
        assert np.allclose(out[0][:, 0], ref.y0) and np.allclose(out[0][:, 1], ref.yf)
        assert np.allclose(out[1:], 0.0)


def test_thesis_reference_is_equation_5_34():
    ref = ThesisReference()
    t = np.linspace(1.0, 2.0, 11)
    expected = 2.0 * (t - 1.0) - np.sin(2.0 * np.pi * (t - 1.0)) / np.pi
    assert np.allclose(ref.value(t)[0], expected, atol=1e-14)
    assert ref.value(0.0)[0] == 0.0 and ref.value(3.0)[0] == 2.0


def test_reference_spec_validation():
    default = Cycloidal(1.0, 2.0, [0.0], [2.0])
    ref = ReferenceFromSpec({"profile": "quintic", "tf": 3.0}, default)
    assert isinstance(ref, Quintic) and ref.tf == 3.0 and ref.t0 == 1.0
    with pytest.raises(ValueError, match=r"unknown reference keys"):
        ReferenceFromSpec({"duration": 1.0}, default)
    with pytest.raises(ValueError, match=r"profile"):
        ReferenceFromSpec({"profile": "spline"}, default)
    with pytest.raises(ValueError, match=r"1 entries"):
        ReferenceFromSpec({"y0": [0.0, 1.0]}, default)
    with pytest.raises(ValueError, match=r"cols"):
        TrajectoryReference(PiecewisePolynomial(np.zeros((2, 2))))


def test_demo_cli_writes_report(tmp_path, capsys):
    path = tmp_path / "report.json"
    png = tmp_path / "fig.png"
    assert cli.main(["demo", "--quiet", "--json", str(path), "--plot", str(png)]) == 0
    report = json.loads(path.read_text())
    for key in ("robot", "parameters", "reference", "versions", "zero_dynamics_eigenvalues",
                "inverse", "tracking", "baseline"):
        assert key in report
    assert np.allclose(sorted(v[1] for v in report["zero_dynamics_eigenvalues"]),
                       [-np.sqrt(3.75), np.sqrt(3.75)])
    assert report["inverse"]["method"] == "linear"
    assert report["tracking"]["max_error"][0] < 1e-6
    # the steady state needs u = 1 / G(0) = 225 / 40
    assert report["inverse"]["u_d_peak"][0] == pytest.approx(225.0 / 40.0, rel=1e-6)
    assert report["inverse"]["preactuation_s"][0] > 1.0
    assert png.stat().st_size > 10_000


def test_cli_errors_are_one_line(capsys):
    assert cli.main(["run", "flexible-joint", "--set", "nonsense=1"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "valid names" in err[0]


def test_simulation_log_covers_negative_start_times():
    """Drake's periodic loggers skip t < 0; SimulateDiagram samples that part itself, on the same
    grid, so metrics over a non-causal window see the pre-actuation interval."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Integrator, LogVectorOutput

    from drake_stableinv.simulation import SimulateDiagram

    builder = DiagramBuilder()
    rate = builder.AddSystem(ConstantVectorSource([1.5, -2.0]))
    plant = builder.AddNamedSystem("plant", Integrator(2))
    builder.Connect(rate.get_output_port(), plant.get_input_port())
    loggers = {"x": LogVectorOutput(plant.get_output_port(), builder, 0.05),
               "rate": LogVectorOutput(rate.get_output_port(), builder, 0.05)}
    log = SimulateDiagram(builder.Build(), loggers, start_time=-0.42, end_time=0.31,
                          initial_state=[1.0, 0.0])
    expected_times = 0.05 * np.arange(-8, 7)  # -0.40 ... 0.30; -0.42 is off the grid
    np.testing.assert_allclose(log.times, expected_times, atol=1e-12)
    exact = np.array([1.0, 0.0])[:, None] + np.outer([1.5, -2.0], expected_times + 0.42)
    np.testing.assert_allclose(log.data["x"], exact, atol=1e-9)
    assert log.data["rate"].shape == (2, len(expected_times))
    with pytest.raises(ValueError, match="start_time < end_time"):
        SimulateDiagram(None, {}, start_time=1.0, end_time=0.0)
