"""Thesis Chapter 6 end to end: zero dynamics at y = [0, 90 deg], Tables 6.2 / 6.3 beside ours,
the stable inverse of the default cycloidal tip moves, Approach II tracking with the joint PD law
(6.69), the computed-torque baseline (6.71), ``drake-stableinv run two-link`` and
``diagrams/two_link_tip_tracking.py`` (drake_stableinv.chapters.ch6,
drake_stableinv.baselines.computed_torque)."""

import base64
import dataclasses
import fcntl
import importlib.util
import json
import os
import pathlib
import re

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import FirstOrderTaylorApproximation

from drake_stableinv import cli
from drake_stableinv.baselines.computed_torque import (
    ComputedTorqueController,
    ComputedTorqueController_,
    MakeComputedTorqueDiagram,
    MakeFeedforwardTrajectory,
    RigidInverseDynamics,
    RigidModelParams,
)
from drake_stableinv.chapters import ch6 as tl
from drake_stableinv.chapters._common import ResolveReference
from drake_stableinv.exceptions import NotHyperbolicError
from drake_stableinv.inversion import AnalyzeZeroDynamics, ComputeStableInverse
from drake_stableinv.robots.flexible_arm import (
    BiasTerm,
    FlexibleArm,
    MassMatrix,
    TwoLinkParams,
)
from drake_stableinv.settings import LoadTyped
from drake_stableinv.simulation import SimulateDiagram

ROOT = pathlib.Path(__file__).resolve().parents[2]
ARM = TwoLinkParams().ToArmParams()
Y_EQ = np.array([0.0, np.pi / 2])


def _PlantLinearization(arm, y, K=None):
    """Eigenvalues of Drake's AutoDiff linearization of the ``FlexibleArm`` plant itself at rest
    at the tip angles ``y`` (of ``A - B K`` with a state gain ``K``): a computation independent of
    the chapter's hand-derived ``LinearizeAtRest``."""
    plant = FlexibleArm(arm)
    context = tl.MakeStartContext(plant, y)
    lin = FirstOrderTaylorApproximation(plant, context, plant.GetInputPort("u").get_index(),
                                        plant.GetOutputPort("y").get_index())
    A = lin.A() if K is None else lin.A() - lin.B() @ np.asarray(K, dtype=float)
    return np.linalg.eigvals(A)


def _WorkAndDissipation(result, arm, num=200001):
    """``(work of u_d, energy dissipated by the damping)`` [J] over the inverse's window, by the
    trapezoidal rule on ``x_d``, ``u_d``: the planar arm rests undeflected at both ends (no
    potential or kinetic energy change), so the two must be equal (a conservation law of the
    model, independent of the inversion)."""
    from drake_stableinv.robots.flexible_arm import DampingMatrix, InputMatrix

    t = np.linspace(*result.window, num)
    x = result.x_d.vector_values(t)
    u = result.u_d.vector_values(t)
    n = arm.num_positions
    v = x[n:]
    power_in = np.einsum("ik,ij,jk->k", v, np.asarray(InputMatrix(arm)), u)
    power_out = np.einsum("ik,ij,jk->k", v, np.asarray(DampingMatrix(arm)), v)
    return float(np.trapezoid(power_in, t)), float(np.trapezoid(power_out, t))


def _complex(pairs):
    return np.array([complex(re, im) for re, im in pairs])


def _assert_same_spectrum(a, b, tol):
    """Each of ``a`` matches a distinct entry of ``b`` within ``tol`` (absolute)."""
    a, b = list(np.asarray(a, complex)), list(np.asarray(b, complex))
    assert len(a) == len(b)
    for z in a:
        k = int(np.argmin([abs(z - w) for w in b]))
        assert abs(z - b[k]) <= tol, (z, b[k])
        b.pop(k)


def _with_conjugates(values):
    out = []
    for z in values:
        out.append(complex(z))
        if complex(z).imag != 0:
            out.append(complex(z).conjugate())
    return out


# ---------------------------------------------------------------------------------------------
# Zero dynamics and eigenvalues (Sec. 6.4.2, Tables 6.2 / 6.3)
# ---------------------------------------------------------------------------------------------


def test_zero_dynamics_at_thesis_equilibrium_is_5_stable_3_unstable():
    plant = FlexibleArm(ARM)
    zd = AnalyzeZeroDynamics(plant, tl.MakeStartContext(plant, Y_EQ), output_port_index="y")
    assert zd.relative_degree == (2, 2)
    assert zd.eigenvalues.size == 8
    assert (zd.num_stable, zd.num_unstable) == (5, 3)
    assert zd.is_hyperbolic
    assert np.min(np.abs(zd.eigenvalues.real)) > 1.0  # far from the imaginary axis
    # and at the end equilibrium of the default reference
    zd_end = AnalyzeZeroDynamics(plant, tl.MakeStartContext(plant, tl.DefaultReference().yf),
                                 output_port_index="y")
    assert (zd_end.num_stable, zd_end.num_unstable) == (5, 3)


@pytest.mark.parametrize("method", ["auto", "linear"])
def test_no_damping_is_not_hyperbolic(method):
    arm0 = TwoLinkParams(alpha_d=0.0).ToArmParams()
    plant = FlexibleArm(arm0)
    context = tl.MakeStartContext(plant, Y_EQ)
    zd = AnalyzeZeroDynamics(plant, context, output_port_index="y")
    assert not zd.is_hyperbolic
    pair = zd.imaginary_axis_eigenvalues
    assert pair.size == 2 and abs(pair[0].imag) > 1.0 and pair[0].imag == -pair[1].imag
    with pytest.raises(NotHyperbolicError, match="not hyperbolic") as info:
        ComputeStableInverse(plant, tl.DefaultReference(), context=context,
                             output_port_index="y", method=method)
    message = str(info.value)
    for v in pair:
        assert f"{v.real:.6g}{v.imag:+.6g}j" in message
    np.testing.assert_allclose(np.sort_complex(info.value.eigenvalues), np.sort_complex(pair))


def test_open_loop_eigenvalues_are_those_of_the_plant():
    """Table 6.2's "ours" (the hand-derived linearization at rest) against Drake's AutoDiff
    linearization of the nonlinear plant, and against the closed form of Rayleigh damping: with
    ``C = alpha_d K`` each undamped frequency ``w`` (``w^2`` a generalized eigenvalue of ``(K,
    M)``) gives ``lambda = -alpha_d w^2 / 2 +- j w sqrt(1 - (alpha_d w / 2)^2)``, and the two
    rigid joints four zero eigenvalues."""
    import scipy.linalg

    from drake_stableinv.robots.flexible_arm import MassMatrix, StiffnessMatrix

    ev = tl.OpenLoopEigenvalues(ARM, Y_EQ)
    assert ev.size == 12
    _assert_same_spectrum(ev, _PlantLinearization(ARM, Y_EQ), 1e-6)
    q = tl.RestState(ARM, Y_EQ)[: ARM.num_positions]
    w2 = scipy.linalg.eigh(np.asarray(StiffnessMatrix(ARM)), np.asarray(MassMatrix(ARM, q)),
                           eigvals_only=True)
    w2 = np.clip(w2, 0.0, None)
    alpha = 0.01
    closed = []
    for w in np.sqrt(w2):
        if w < 1e-9:
            closed += [0.0, 0.0]
        else:
            zeta = alpha * w / 2
            closed += [complex(-zeta * w, s * w * np.sqrt(1 - zeta**2)) for s in (1, -1)]
    _assert_same_spectrum(ev, closed, 1e-6)


def test_thesis_tables_beside_ours():
    gains = tl.TwoLinkGains()
    tables = tl.ThesisTables(ARM, gains)
    ol, cl = _complex(tables["table_6_2"]["ours"]), _complex(tables["table_6_3"]["ours"])
    _assert_same_spectrum(ol, _PlantLinearization(ARM, Y_EQ), 1e-6)
    _assert_same_spectrum(cl, _PlantLinearization(ARM, Y_EQ, gains.StateGain()), 1e-6)
    # Ours: with C = alpha_d K every damped open-loop pair has Re = -alpha_d |lambda|^2 / 2 ...
    osc = ol[np.abs(ol) > 1e-8]
    np.testing.assert_allclose(osc.real, -0.01 * np.abs(osc) ** 2 / 2, rtol=1e-9)
    # ... the thesis's printed -16.2886+-4.7029j and -0.2219+-0.6581j do not (DESIGN.md Sec. 4),
    # unless read as +-54.7029j and +-6.6581j.
    for z in (-16.2886 + 4.7029j, -0.2219 + 0.6581j):
        assert abs(z.real + 0.01 * abs(z) ** 2 / 2) > 0.1 * abs(z.real)
    for z in (-16.2886 + 54.7029j, -0.2219 + 6.6581j):
        assert abs(z.real + 0.01 * abs(z) ** 2 / 2) < 0.02 * abs(z.real)
    # the undamped frequencies are the moduli of the damped pairs' eigenvalues (C = alpha_d K)
    np.testing.assert_allclose(tables["table_6_2"]["undamped_frequencies"],
                               np.sort(np.abs(osc[osc.imag > 0])), rtol=1e-9)
    # The PD law (6.69) stabilizes: 12 eigenvalues in the open left half plane (Table 6.3's
    # count), the rigid modes moved off the origin.
    assert cl.size == 12 and np.all(cl.real < 0)
    assert np.min(np.abs(cl)) > 0.05
    assert "do not reproduce" in tables["note"]
    assert tables["table_6_3"]["gains"] == {"Kp": [[0.5, 0.0], [0.0, 0.375]],
                                            "Kd": [[0.5, 0.0], [0.0, 0.375]]}


def test_closed_loop_eigenvalues_match_the_diagrams_linearization():
    """A - B K is the linearization of the computed-torque loop (both variants, through AutoDiff
    of the whole diagram) at rest before the move."""
    gains = tl.TwoLinkGains()
    K = gains.StateGain()
    expected = tl.ClosedLoopEigenvalues(ARM, Y_EQ, K)
    ref = tl.DefaultReference()
    for feedforward in ("online", "precomputed"):
        d = MakeComputedTorqueDiagram(FlexibleArm(ARM), ref, gains.Kp, gains.Kd, t_start=0.0,
                                      t_end=4.0, feedforward=feedforward, feedforward_step=0.1)
        np.testing.assert_array_equal(d.K, K)
        context = d.diagram.CreateDefaultContext()
        context.SetTime(0.5)
        plant = d.diagram.GetSubsystemByName("plant")
        plant.GetMyMutableContextFromRoot(context).SetContinuousState(tl.RestState(ARM, Y_EQ))
        lin = FirstOrderTaylorApproximation(d.diagram, context, InputPortSelection.kNoInput,
                                            OutputPortSelection.kNoOutput)
        _assert_same_spectrum(np.linalg.eigvals(lin.A()), expected, 1e-9)


# ---------------------------------------------------------------------------------------------
# Computed torque (6.71)
# ---------------------------------------------------------------------------------------------


def test_rigid_model_is_the_joint_block_at_zero_deflection():
    rng = np.random.default_rng(6)
    rigid = RigidModelParams(ARM)
    assert rigid.num_modes == (0, 0) and rigid.l == ARM.l and rigid.m_e == ARM.m_e
    for _ in range(5):
        th, thd, thdd = rng.normal(size=(3, 2))
        q = np.concatenate([th, np.zeros(4)])
        v = np.concatenate([thd, np.zeros(4)])
        expected = MassMatrix(ARM, q)[:2, :2] @ thdd + BiasTerm(ARM, q, v)[:2]
        np.testing.assert_allclose(RigidInverseDynamics(ARM, th, thd, thdd), expected,
                                   rtol=1e-13, atol=1e-13)
    # At rest the feedforward vanishes; a pure acceleration needs M11 thdd.
    np.testing.assert_allclose(RigidInverseDynamics(ARM, Y_EQ, [0, 0], [0, 0]), 0.0, atol=1e-15)


def test_controller_law_ports_and_scalar_conversion():
    rng = np.random.default_rng(7)
    Kp, Kd = np.array([[0.7, 0.1], [0.0, 0.3]]), np.diag([0.2, 0.4])
    ctrl = ComputedTorqueController(ARM, Kp, Kd)
    assert ctrl.GetInputPort("state").size() == 12
    assert ctrl.GetInputPort("reference").size() == 6
    assert ctrl.GetOutputPort("u").size() == 2
    assert ctrl.num_continuous_states() == 0
    x = rng.normal(size=12)
    r = rng.normal(size=6)
    context = ctrl.CreateDefaultContext()
    ctrl.GetInputPort("state").FixValue(context, x)
    ctrl.GetInputPort("reference").FixValue(context, r)
    u = ctrl.GetOutputPort("u").Eval(context)
    expected = (RigidInverseDynamics(ARM, r[:2], r[2:4], r[4:]) - Kd @ (x[6:8] - r[2:4])
                - Kp @ (x[:2] - r[:2]))
    np.testing.assert_allclose(u, expected, rtol=1e-13)
    # The deflections do not enter (they are not measured).
    x2 = x.copy()
    x2[2:6] += 1.0
    x2[8:] -= 2.0
    ctrl.GetInputPort("state").FixValue(context, x2)
    np.testing.assert_allclose(ctrl.GetOutputPort("u").Eval(context), expected, rtol=1e-13)
    # Scalar conversion keeps parameters and gains.
    ad = ctrl.ToAutoDiffXd()
    assert isinstance(ad, ComputedTorqueController_[AutoDiffXd])
    assert ad.params() == ARM
    np.testing.assert_array_equal(ad.gains()[0], Kp)
    np.testing.assert_array_equal(ad.gains()[1], Kd)
    with pytest.raises(ValueError, match="Kp must have 2 diagonal entries"):
        ComputedTorqueController(ARM, [1.0, 2.0, 3.0], Kd)
    with pytest.raises(ValueError, match="finite"):
        ComputedTorqueController(ARM, Kp, [np.nan, 1.0])


def test_feedforward_trajectory_interpolates_the_rigid_inverse_dynamics():
    ref = tl.DefaultReference()
    ff = MakeFeedforwardTrajectory(ARM, ref, 0.0, 4.0)
    t = np.linspace(0.0, 4.0, 49)
    D = ref.Derivatives(t, 2)
    exact = np.column_stack([RigidInverseDynamics(ARM, D[0, :, k], D[1, :, k], D[2, :, k])
                             for k in range(t.size)])
    np.testing.assert_allclose(ff.vector_values(t), exact, atol=1e-8)
    assert np.max(np.abs(exact)) > 0.1
    np.testing.assert_allclose(ff.vector_values(np.array([0.5, 4.5])), 0.0, atol=1e-15)


def test_online_and_precomputed_computed_torque_agree():
    ref = tl.DefaultReference()
    logs = []
    for feedforward in ("online", "precomputed"):
        d = MakeComputedTorqueDiagram(FlexibleArm(ARM), ref, [0.5, 0.375], [0.5, 0.375],
                                      t_start=0.95, t_end=1.45, feedforward=feedforward,
                                      log_period=5e-3)
        logs.append(SimulateDiagram(d.diagram, d.loggers, start_time=0.95, end_time=1.45,
                                    initial_state=tl.RestState(ARM, Y_EQ), accuracy=1e-7))
    y_online, y_pre = logs[0].data["y"], logs[1].data["y"]
    assert np.max(np.abs(y_online - ref.value(logs[0].times))) > 1e-4  # it does deviate
    np.testing.assert_allclose(y_online, y_pre, atol=1e-8)
    with pytest.raises(ValueError, match="feedforward must be"):
        MakeComputedTorqueDiagram(FlexibleArm(ARM), ref, 1.0, 1.0, t_start=0.0, t_end=1.0,
                                  feedforward="later")


# ---------------------------------------------------------------------------------------------
# Gains and the Run contract (plumbing, no computation)
# ---------------------------------------------------------------------------------------------


def _LoadGains(d):
    return LoadTyped(tl.TwoLinkGains, d, name="--gains")


def test_gains_parsing():
    g = _LoadGains(None)
    assert g.Kp == ((0.5, 0.0), (0.0, 0.375)) and g.Kd == g.Kp
    g = _LoadGains({"Kp": [1, 2], "Kd": 0.5, "ct_Kp": [[1, 0.1], [0, 2]]})
    assert g.Kp == ((1.0, 0.0), (0.0, 2.0))
    assert g.Kd == ((0.5, 0.0), (0.0, 0.5))
    assert g.ct_Kp == ((1.0, 0.1), (0.0, 2.0))
    K = g.StateGain()
    assert K.shape == (2, 12)
    np.testing.assert_array_equal(K[:, :2], np.diag([1.0, 2.0]))
    np.testing.assert_array_equal(K[:, 6:8], np.diag([0.5, 0.5]))
    assert not np.any(K[:, 2:6]) and not np.any(K[:, 8:])
    assert json.loads(json.dumps(g.to_dict()))["Kp"] == [[1.0, 0.0], [0.0, 2.0]]
    with pytest.raises(ValueError, match=r"unknown keys \['kp'\]; valid keys"):
        _LoadGains({"kp": [1, 1]})
    with pytest.raises(ValueError, match="Kd"):
        _LoadGains({"Kd": [1, 2, 3]})
    with pytest.raises(ValueError, match="finite"):
        _LoadGains({"Kp": [float("inf"), 1]})
    with pytest.raises(ValueError, match="must be"):
        _LoadGains({"Kp": "high"})


def test_run_passes_the_cli_arguments(monkeypatch):
    seen = []

    def fake_run(options, progress):
        seen.append(options)
        return "experiment"

    monkeypatch.setattr(tl, "Run", fake_run)
    monkeypatch.setattr(tl, "Report", lambda exp: {"robot": "two-link", "exp": exp})
    assert cli.main(["run", "two-link", "--quiet", "--set", "EI2=0.5", "--reference",
                     '{"profile": "quintic", "tf": 4.0}', "--gains", '{"Kp": [1.0, 0.5]}',
                     "--method", "min_energy", "--compare-methods", "--no-replay",
                     "--time-step", "0.01"]) == 0
    options = seen[-1]
    assert options.params == TwoLinkParams(EI2=0.5)
    assert options.start_time is None
    assert options.gains.Kp == ((1.0, 0.0), (0.0, 0.5))
    assert options.gains.Kd == tl.THESIS_GAINS["Kd"]
    assert options.method == "min_energy" and options.compare_methods and not options.replay
    assert options.time_step == 0.01 and not options.retune
    ref, spec = ResolveReference(options.reference, tl.DefaultReference())
    assert type(ref).__name__ == "Quintic" and (ref.t0, ref.tf) == (1.0, 4.0)
    np.testing.assert_allclose(ref.yf, [np.pi / 4, np.pi / 6])
    assert spec["profile"] == "quintic"
    assert cli.main(["run", "two-link", "--quiet", "--start-time", "0.25"]) == 0
    options = seen[-1]
    assert options.start_time == 0.25 and options.method == "auto" and options.replay
    assert options.time_step == tl.INVERSE_TIME_STEP
    default = tl.DefaultReference()
    assert ResolveReference(options.reference, default)[1] == {**default.to_dict(),
                                                               "profile": "thesis"}


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--gains", '{"Kq": [1, 1]}'], "unknown keys ['Kq']"),
        (["--gains", '{"Kp": [1, 2, 3]}'], "gain Kp"),
        (["--gains", '{"Kp": [-1, -1]}'], "not stable"),
        (["--set", "EI3=1"], "valid names: l1 l2 rho1 rho2 EI1 EI2 m_e1 m_e2 i_b1 i_b2 alpha_d"),
        (["--set", "alpha_d=0"], "not hyperbolic"),
        (["--reference", '{"y0": [0]}'], "2 entries"),
        (["--start-time", "20"], "start_time"),
        (["--time-step", "-1"], "time_step must be positive"),
    ],
)
def test_cli_errors_are_one_line(argv, needle, capsys):
    rc = cli.main(["run", "two-link", "--quiet", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("drake-stableinv: error:")
    assert needle in err
    assert "Traceback" not in err


# ---------------------------------------------------------------------------------------------
# End to end: drake-stableinv run two-link (one run, its report checked)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def thesis_run(tmp_path_factory):
    """One ``drake-stableinv run two-link`` per test session, shared by the pytest-xdist workers
    (the xdist recipe: a lock file in the session's common temporary directory)."""
    base = tmp_path_factory.getbasetemp()
    out = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "two_link_cli"
    out.mkdir(exist_ok=True)
    path, png, html = out / "report.json", out / "fig.png", out / "arm.html"
    status = out / "status"
    with open(out / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not status.exists():
            rc = cli.main(["run", "two-link", "--json", str(path), "--plot", str(png),
                           "--meshcat-html", str(html), "--quiet"])
            status.write_text(str(rc))
    rc = int(status.read_text())
    return rc, json.loads(path.read_text()) if rc == 0 else None, png, html


def test_report_has_every_key(thesis_run):
    rc, r, png, html = thesis_run
    assert rc == 0
    for key in ("robot", "parameters", "reference", "versions", "zero_dynamics_eigenvalues",
                "open_loop_eigenvalues", "closed_loop_eigenvalues", "inverse", "tracking",
                "baseline", "thesis_tables"):
        assert key in r, key
    assert set(r["inverse"]) >= {"method", "iterations", "window", "u_d_peak", "u_d_l2",
                                 "preactuation_s", "runtime_s"}
    assert set(r["tracking"]) >= {"start_time", "max_error", "runtime_s"}
    assert set(r["baseline"]) >= {"name", "max_error"}
    assert set(r["versions"]) == {"package", "drake", "python"}
    assert set(r["thesis_tables"]) >= {"table_6_2", "table_6_3", "note"}
    assert r["robot"] == "two-link"
    assert r["parameters"] == dataclasses.asdict(TwoLinkParams())
    assert list(r["parameters"]) == list(TwoLinkParams.names())
    assert r["reference"] == {"profile": "thesis", "t0": 1.0, "tf": 3.0,
                              "y0": [0.0, np.pi / 2], "yf": [np.pi / 4, np.pi / 6]}
    assert r["gains"]["Kp"] == [[0.5, 0.0], [0.0, 0.375]]
    assert r["tracking"]["start_time"] == 0.0
    assert png.stat().st_size > 20_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = html.read_text()  # the Meshcat recording of the tracking run
    assert "<html" in text.lower() and len(text) > 100_000


def test_meshcat_html_records_the_tracking_run(thesis_run):
    """``--meshcat-html``: the static recording holds the two deformed links of every frame of
    the closed-loop run (0 to tf + 6 s = 9 s at 30 frames/s: frames 0..270), hubs, tips, the
    actual and the desired tip path, under ``/two_link``."""
    html = thesis_run[3].read_text(encoding="utf-8")
    chunks = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    assert chunks, "no embedded Meshcat commands in the HTML"
    payload = b"".join(base64.b64decode(c) for c in chunks)
    last = round((tl.DefaultReference().tf + tl.SIMULATION_TAIL_S) * 30.0)
    assert last == 270
    for path in ("/two_link/link1/frame_00000/centerline", "/two_link/link2/frame_00000/ribbon",
                 f"/two_link/link1/frame_{last:05d}/ribbon",
                 f"/two_link/link2/frame_{last:05d}/centerline", "/two_link/hub1", "/two_link/hub2",
                 "/two_link/tip1", "/two_link/tip2", "/two_link/tip_path",
                 "/two_link/desired_tip_path"):
        assert path.encode() in payload, path
    assert f"/two_link/link1/frame_{last + 1:05d}".encode() not in payload
    assert b".visible" in payload  # the per-frame visibility tracks


def test_report_eigenvalues(thesis_run):
    r = thesis_run[1]
    zd = _complex(r["zero_dynamics_eigenvalues"])
    assert zd.size == 8 and np.sum(zd.real < 0) == 5 and np.sum(zd.real > 0) == 3
    assert r["zero_dynamics"]["is_hyperbolic"] and r["relative_degree"] == [2, 2]
    # against Drake's AutoDiff linearization of the plant (not the report's own tables)
    _assert_same_spectrum(_complex(r["open_loop_eigenvalues"]), _PlantLinearization(ARM, Y_EQ),
                          1e-6)
    cl = _complex(r["closed_loop_eigenvalues"])
    assert cl.size == 12 and np.all(cl.real < 0)
    K = tl.TwoLinkGains().StateGain()
    _assert_same_spectrum(cl, _PlantLinearization(ARM, Y_EQ, K), 1e-6)
    yf = np.array(r["reference"]["yf"])
    _assert_same_spectrum(_complex(r["closed_loop_eigenvalues_end"]),
                          _PlantLinearization(ARM, yf, K), 1e-6)
    assert np.all(_complex(r["closed_loop_eigenvalues_end"]).real < 0)


@pytest.fixture(scope="module")
def inverse():
    """The run's inverse (the chapter's defaults), for checks the report cannot give."""
    plant = FlexibleArm(ARM)
    ref = tl.DefaultReference()
    return ComputeStableInverse(plant, ref, context=tl.MakeStartContext(plant, ref.y0),
                                output_port_index="y", time_step=tl.INVERSE_TIME_STEP)


def test_inverse_work_equals_dissipation(inverse):
    """Energy balance of (x_d, u_d): the work of u_d equals the energy the Rayleigh damping
    dissipates (rest to rest, undeflected at both ends), to the quadrature's accuracy."""
    work, dissipated = _WorkAndDissipation(inverse, ARM)
    assert dissipated > 1e-4  # the move does excite the modes
    assert abs(work - dissipated) < 1e-5 * dissipated
    assert inverse.error_estimate < 1e3 * 1e-8


def test_report_inverse(thesis_run, inverse):
    r = thesis_run[1]
    inv = r["inverse"]
    assert inv["method"] == "sweep" and inv["requested_method"] == "auto"
    # the report's metrics are those of the inverse, recomputed here by their definition (the
    # uniform grid of 20001 points of Metrics()), and near the peak of a 20x finer grid
    t = np.linspace(*inverse.window, 20001)
    u = inverse.u_d.vector_values(t)
    np.testing.assert_allclose(inv["u_d_peak"], np.abs(u).max(axis=1), rtol=1e-9)
    assert inv["u_d_l2"] == pytest.approx(np.sqrt(np.trapezoid(np.sum(u**2, axis=0), t)),
                                          rel=1e-9)
    fine = np.abs(inverse.u_d.vector_values(np.linspace(*inverse.window, 400001))).max(axis=1)
    assert np.all(inv["u_d_peak"] <= fine) and np.allclose(inv["u_d_peak"], fine, rtol=1e-4)
    assert inv["error_estimate"] == pytest.approx(inverse.error_estimate, rel=1e-6)
    # The thesis stops at a relative change of 5e-4 in q: reached at the 3rd iteration; the 4th
    # brings the change below 1e-9.
    assert inv["iterations_to_thesis_tolerance"] == 3
    assert inv["iterations"] <= 4 and inv["history"][-1] < 1e-8
    t_a, t_b = inv["window"]
    assert t_a < 1.0 - 5.0 and t_b > 3.0 + 5.0  # the unstable zeros need ~5.75 s of preview
    assert all(p > 0.5 for p in inv["preactuation_s"])  # non-minimum phase: acts before t0
    assert inv["residual"] < 1e-9
    assert inv["time_step"] <= tl.INVERSE_TIME_STEP
    # Replaying u_d open loop from x_d(t_a) reproduces the tips up to t = 4 s.
    assert inv["replay_span"] == [t_a, 4.0]
    assert max(inv["replay_max_error"]) < 1e-5
    end = _complex(r["zero_dynamics"]["end_eigenvalues"])
    assert np.sum(end.real < 0) == 5 and np.sum(end.real > 0) == 3


def _LinearizedTruncationError(inverse, K, start_time, end_time, num=2001):
    """Per-tip ``max |y - y_d|`` predicted by the closed loop linearized at the start
    equilibrium, from the initial error ``x_rest - x_d(start_time)`` (the pre-actuation truncated
    by starting at rest), ``e' = (A - B K) e``, by the matrix exponential."""
    import scipy.linalg

    plant = FlexibleArm(ARM)
    context = tl.MakeStartContext(plant, Y_EQ)
    lin = FirstOrderTaylorApproximation(plant, context, plant.GetInputPort("u").get_index(),
                                        plant.GetOutputPort("y").get_index())
    Acl = lin.A() - lin.B() @ K
    e0 = tl.RestState(ARM, Y_EQ) - inverse.x_d.value(start_time).ravel()
    t = np.linspace(start_time, end_time, num)
    step = scipy.linalg.expm(Acl * (t[1] - t[0]))
    e, peak = e0.copy(), np.abs(lin.C() @ e0)
    for _ in t[1:]:
        e = step @ e
        peak = np.maximum(peak, np.abs(lin.C() @ e))
    return peak


def test_report_tracking_and_baseline(thesis_run, inverse):
    r = thesis_run[1]
    si = np.array(r["tracking"]["max_error"])
    # Approach II from rest at t = 0: the error is the truncated pre-actuation decaying through
    # the closed loop; its linearization at the start predicts it (the move is small for the
    # error dynamics).
    K = tl.TwoLinkGains().StateGain()
    predicted = _LinearizedTruncationError(inverse, K, 0.0, r["tracking"]["end_time"])
    assert np.all(predicted > 1e-5)
    np.testing.assert_allclose(si, predicted, rtol=0.2)
    base = r["baseline"]
    assert "computed torque" in base["name"]
    tuned = base["tuned"]
    assert max(tuned["max_error"]) < max(base["max_error"])  # tuning helps the worst tip ...
    # ... but stable inversion stays at least 30x better on both tips, against both.
    assert min(np.array(base["max_error"]) / si) >= 30
    assert min(np.array(tuned["max_error"]) / si) >= 30
    assert tuned["gains"]["Kp"] == [list(row) for row in tl.TUNED_COMPUTED_TORQUE_GAINS["Kp"]]


def test_computed_torque_is_exact_on_the_rigid_arm():
    """The baseline's controller (6.71) inverts the rigid model exactly: on an arm without modes
    it tracks to the integrator's accuracy, so its error on the flexible arm is the flexibility's
    (an independent check of the baseline, not a stored number)."""
    rigid = TwoLinkParams().ToArmParams(num_modes=0)
    ref = tl.DefaultReference()
    d = MakeComputedTorqueDiagram(FlexibleArm(rigid), ref, [0.5, 0.375], [0.5, 0.375],
                                  t_start=0.0, t_end=ref.tf + 0.5, log_period=5e-3)
    log = SimulateDiagram(d.diagram, d.loggers, start_time=0.0, end_time=ref.tf + 0.5,
                          initial_state=tl.RestState(rigid, ref.y0), accuracy=1e-9)
    assert np.max(np.abs(log.data["y"] - ref.value(log.times))) < 1e-6


# ---------------------------------------------------------------------------------------------
# diagrams/two_link_tip_tracking.py
# ---------------------------------------------------------------------------------------------


def _load_script():
    path = ROOT / "diagrams" / "two_link_tip_tracking.py"
    spec = importlib.util.spec_from_file_location("two_link_tip_tracking", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_diagram_script(tmp_path, capsys, thesis_run):
    mod = _load_script()
    path, png = tmp_path / "r.json", tmp_path / "fig.png"
    assert mod.main(["--json", str(path), "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = json.loads(path.read_text())
    assert r["method"] == "sweep"
    # the script's run is the chapter's: the same tracking error as the CLI's report
    np.testing.assert_allclose(r["max_error"], thesis_run[1]["tracking"]["max_error"], rtol=1e-6)
    assert "max tip error" in capsys.readouterr().out


# ---------------------------------------------------------------------------------------------
# Slow: the two nonlinear methods agree; the tuned gains are a local optimum; other settings
# ---------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_sweep_and_min_energy_agree_and_the_time_step_is_fine_enough():
    plant = FlexibleArm(ARM)
    ref = tl.DefaultReference()
    context = tl.MakeStartContext(plant, Y_EQ)
    sweep = ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                 method="sweep", time_step=tl.INVERSE_TIME_STEP)
    # Sec. 3.2's minimum-energy method: no boundary conditions, a different problem with the same
    # solution.  On the mechanical reference dynamics (its default, AutoDiff of the whole plant,
    # takes far too long for this 12-state model).
    generic = ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                   method="min_energy", time_step=tl.INVERSE_TIME_STEP,
                                   reference_dynamics="mechanical")
    diff = tl._MethodDifference(sweep, generic)
    assert diff["relative_u_d_difference"] < 1e-6
    assert diff["max_x_d_difference"] < 1e-6
    # The engine's default step (1.54 ms) changes nothing that matters.
    fine = ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                method="sweep")
    assert fine.times.size > 3 * sweep.times.size
    t = np.linspace(-4.0, 8.0, 4001)
    assert np.max(np.abs(fine.u_d.vector_values(t) - sweep.u_d.vector_values(t))) < 1e-5
    # the metrics of the three agree (two algorithms, two steps), and each balances its energy
    ms = [res.Metrics() for res in (sweep, generic, fine)]
    for m in ms[1:]:
        np.testing.assert_allclose(m.u_d_peak, ms[0].u_d_peak, rtol=1e-5)
        assert abs(m.u_d_l2 - ms[0].u_d_l2) < 1e-5 * ms[0].u_d_l2
    for res in (sweep, generic, fine):
        work, dissipated = _WorkAndDissipation(res, ARM)
        assert abs(work - dissipated) < 1e-5 * dissipated


@pytest.mark.slow
def test_tuned_gains_are_a_local_optimum():
    """No +-10 % change of one of the four stored tuned gains lowers the worst tip error."""
    ref = tl.DefaultReference()
    end = ref.tf + tl.SIMULATION_TAIL_S
    ff = MakeFeedforwardTrajectory(ARM, ref, 0.0, end)
    diag = np.concatenate([np.diag(tl.TUNED_COMPUTED_TORQUE_GAINS["Kp"]),
                           np.diag(tl.TUNED_COMPUTED_TORQUE_GAINS["Kd"])])

    def worst(g):
        err, _ = tl.SimulateComputedTorque(ARM, ref, g[:2], g[2:], start_time=0.0, end_time=end,
                                           feedforward_trajectory=ff)
        return max(err)

    best = worst(diag)
    for i in range(4):
        for f in (0.9, 1.1):
            g = diag.copy()
            g[i] *= f
            assert worst(g) >= best * (1 - 1e-4), (i, f)


@pytest.mark.slow
def test_cli_gains_and_start_time_change_the_run(tmp_path, thesis_run):
    path = tmp_path / "r.json"
    rc = cli.main(["run", "two-link", "--gains", '{"Kp": [1.0, 0.75], "Kd": [1.0, 0.75]}',
                   "--start-time", "-2", "--no-replay", "--json", str(path), "--quiet"])
    assert rc == 0
    r = json.loads(path.read_text())
    assert r["tracking"]["start_time"] == -2.0
    assert r["gains"]["Kp"] == [[1.0, 0.0], [0.0, 0.75]]
    default = thesis_run[1]
    # Starting earlier truncates less of the pre-actuation: a smaller error than from t = 0.
    assert max(r["tracking"]["max_error"]) < 0.5 * min(default["tracking"]["max_error"])
    cl = _complex(r["closed_loop_eigenvalues"])
    K = _LoadGains({"Kp": [1.0, 0.75], "Kd": [1.0, 0.75]}).StateGain()
    _assert_same_spectrum(cl, _PlantLinearization(ARM, Y_EQ, K), 1e-6)
    # the inverse does not depend on the gains (Approach II): the default run's
    np.testing.assert_allclose(r["inverse"]["u_d_peak"], default["inverse"]["u_d_peak"], rtol=1e-9)
    # The computed-torque loop rests until the move starts at t0 = 1 s: from t = -2 s with these
    # gains it is the run from t = 0 (an independent simulation of the same loop).
    ref = tl.DefaultReference()
    err, _ = tl.SimulateComputedTorque(ARM, ref, [1.0, 0.75], [1.0, 0.75], start_time=0.0,
                                       end_time=ref.tf + tl.SIMULATION_TAIL_S)
    np.testing.assert_allclose(r["baseline"]["max_error"], err, rtol=1e-4)
