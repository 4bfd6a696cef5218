"""Tests of drake_stableinv.visualization: the Meshcat animation of the deformed arms.

The geometry tests run everywhere.  The browser tests open the static HTML in headless Chromium
(Debian's ``chromium`` package, ``bash scripts/install_chromium.sh``) and skip, saying so, when
it is absent: one takes a screenshot and checks that the arm was rendered, one queries the live
three.js scene (object paths, which per-frame shape is visible at a given animation time, and its
vertices).
"""

import argparse
import base64
import io
import json
import os
import re
import shutil
import signal
import subprocess

import numpy as np
import pytest
from pydrake.geometry import Meshcat, Rgba
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_stableinv import cli
from drake_stableinv.robots import space_robot
from drake_stableinv.robots.flexible_arm import (
    FlexibleArm,
    FlexibleArmParams,
    LinkModesOf,
    LinkPolylines,
    TipPositions,
)
from drake_stableinv.visualization import (
    AnimateArm,
    ArmGeometry,
    SpaceRobotTipPathFromOutput,
    TipPath,
    WriteStaticHtml,
)

PARAMS = FlexibleArmParams()
N_Q = PARAMS.num_positions
LOG_PERIOD = 0.01
SIM_END = 1.0


# --------------------------------------------------------------------------------------------
# Fixtures
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def simulation():
    """1 s of the default two-link arm from rest at theta = (0, 90 deg) under constant joint
    torques (1, 0.3) N m: the links bend by a few cm.  Returns ``(times (K,), x (12, K))``."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(FlexibleArm(PARAMS))
    torque = builder.AddSystem(ConstantVectorSource([1.0, 0.3]))
    builder.Connect(torque.get_output_port(), plant.GetInputPort("u"))
    logger = LogVectorOutput(plant.GetOutputPort("state"), builder, LOG_PERIOD)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    x0 = np.zeros(2 * N_Q)
    x0[1] = np.pi / 2
    plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(x0)
    sim.AdvanceTo(SIM_END)
    log = logger.FindLog(ctx)
    return log.sample_times().copy(), log.data().copy()


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def _Desired(times, states):
    """A stand-in desired tip path: the simulated tip path shifted by 5 cm in x."""
    return TipPath(PARAMS, states) + np.array([[0.05], [0.0]])


def _ChordDeviation(points):
    """Distance of the middle point of a polyline from the chord hub-tip [m]."""
    a, b, m = points[0], points[-1], points[len(points) // 2]
    d = b - a
    return abs(d[0] * (m - a)[1] - d[1] * (m - a)[0]) / np.linalg.norm(d)


# --------------------------------------------------------------------------------------------
# Geometry (no browser)
# --------------------------------------------------------------------------------------------


def test_link_shape_is_the_assumed_modes_deflection():
    # q = [theta1, theta2, q11, q12, q21, q22]; modes (6.8) phi_j = (z/l)^(j+1).
    q = np.array([0.3, 0.0, 0.1, 0.0, 0.0, 0.0])
    snap = ArmGeometry(PARAMS, q, num_points=21)
    link1 = snap.polylines[0]
    np.testing.assert_array_equal(link1, LinkPolylines(PARAMS, q, 21)[0])
    # Perpendicular offset from the hub tangent (angle 0.3) at z = l/2: w(l/2) = 0.1 (1/2)^2.
    normal = np.array([-np.sin(0.3), np.cos(0.3)])
    offsets = (link1 - link1[0]) @ normal
    z = np.linspace(0.0, PARAMS.l[0], 21)
    np.testing.assert_allclose(offsets, 0.1 * (z / PARAMS.l[0]) ** 2, atol=1e-14)
    assert offsets[10] == pytest.approx(0.025, abs=1e-14)
    # Bent, so not a straight stick: the middle point is off the chord by ~1.3 cm.
    assert _ChordDeviation(link1) > 0.01
    # Link 2 is straight (no deflection) but leaves link 1's tip along its tip tangent (6.9).
    link2 = snap.polylines[1]
    np.testing.assert_allclose(link2[0], link1[-1], atol=1e-15)
    slope = LinkModesOf(PARAMS)[0].tip_slope @ q[2:4]
    direction = (link2[-1] - link2[0]) / PARAMS.l[1]
    np.testing.assert_allclose(direction, [np.cos(0.3 + slope), np.sin(0.3 + slope)], atol=1e-14)
    assert _ChordDeviation(link2) < 1e-14
    np.testing.assert_allclose(snap.tips, TipPositions(PARAMS, q), atol=1e-15)
    # A base pose moves the whole arm.
    moved = ArmGeometry(PARAMS, q, base_pose=(1.0, 2.0, 0.5))
    np.testing.assert_array_equal(moved.polylines[1],
                                  LinkPolylines(PARAMS, q, 21, (1.0, 2.0, 0.5))[1])


def test_animation_draws_link_polylines_of_the_simulated_states(simulation, meshcat):
    times, states = simulation
    anim = AnimateArm(meshcat, times, states, PARAMS, desired_tip_path=_Desired(times, states),
                      prefix="geometry", num_points=17)
    fps = anim.frames_per_second
    # One drawn sample per recording frame, the first of each frame.
    assert fps == 30.0
    assert np.all(np.diff(anim.frames) > 0)
    assert anim.frames[0] == 0 and anim.frames[-1] == round(SIM_END * fps)
    assert len(anim.frames) == round(SIM_END * fps) + 1
    np.testing.assert_array_less(np.abs(anim.times - anim.frames / fps), 0.5 / fps + 1e-12)
    np.testing.assert_array_equal(anim.times, times[anim.sample_indices])
    # The drawn vertices are LinkPolylines of the logged state, sample by sample (to rounding:
    # numpy's kernels may differ in the last bit between a column view and a copy).
    for k, snap in zip(anim.sample_indices, anim.snapshots, strict=True):
        expected = LinkPolylines(PARAMS, states[:N_Q, k], 17)
        assert len(snap.polylines) == 2
        for drawn, exact in zip(snap.polylines, expected, strict=True):
            assert drawn.shape == (17, 2)
            np.testing.assert_allclose(drawn, exact, rtol=0, atol=1e-13)
    # Deformed, not rigid sticks: at rest straight, during the move bent by centimetres.
    dev = np.array([[_ChordDeviation(p) for p in s.polylines] for s in anim.snapshots])
    assert dev[0].max() < 1e-12
    assert dev[:, 0].max() > 0.015 and dev[:, 1].max() > 0.02
    # Paths of the objects.
    assert anim.paths["links"] == ["/geometry/link1", "/geometry/link2"]
    assert anim.paths["link_frames"][1][3] == "/geometry/link2/frame_00003"
    assert anim.paths["tips"] == ["/geometry/tip1", "/geometry/tip2"]
    assert anim.paths["desired_tip_path"] == "/geometry/desired_tip_path"
    assert anim.paths["spacecraft"] is None
    # Bounds contain every drawn point.
    allpts = np.vstack([np.vstack(s.polylines) for s in anim.snapshots])
    assert np.all(allpts.min(axis=0) >= anim.bounds[[0, 2]] - 1e-12)
    assert np.all(allpts.max(axis=0) <= anim.bounds[[1, 3]] + 1e-12)


def test_tip_path_is_the_last_tip(simulation):
    times, states = simulation
    path = TipPath(PARAMS, states[:, ::10])
    assert path.shape == (2, states[:, ::10].shape[1])
    for j, k in enumerate(range(0, states.shape[1], 10)):
        np.testing.assert_allclose(path[:, j], TipPositions(PARAMS, states[:N_Q, k])[-1],
                                   rtol=0, atol=1e-14)


def test_space_robot_geometry_and_tip_from_output():
    robot = space_robot.SpaceRobotParams()
    rng = np.random.default_rng(7)
    K = 5
    psi = np.zeros((9, K))
    psi[0:2] = rng.uniform(-1.0, 1.0, (2, K))
    psi[2] = rng.uniform(-0.5, 0.5, K)
    psi[3:5] = rng.uniform(-0.8, 0.8, (2, K))
    psi[5:9] = rng.uniform(-0.3, 0.3, (4, K))
    # The tip from the (exact) output y and the spacecraft pose equals the drawn tip.
    y = space_robot.TipPosition(robot, psi[3:])
    np.testing.assert_allclose(SpaceRobotTipPathFromOutput(robot, y, psi[:3]),
                               TipPath(robot, psi), atol=1e-12)
    snap = ArmGeometry(robot, np.concatenate([psi[:, 0], np.zeros(9)]))
    for drawn, exact in zip(snap.polylines, space_robot.ArmPolylines(robot, psi[:, 0]),
                            strict=True):
        np.testing.assert_allclose(drawn, exact, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(snap.spacecraft_pose, psi[:3, 0])
    assert snap.spacecraft_side == pytest.approx(np.sqrt(6 * robot.i_x0 / robot.m_x0))  # 3 m
    # Reduced states need the spacecraft pose; full states take it from psi.
    reduced = ArmGeometry(robot, psi[3:, 0], base_pose=psi[:3, 0])
    np.testing.assert_allclose(np.vstack(reduced.polylines), np.vstack(snap.polylines),
                               atol=1e-15)
    with pytest.raises(ValueError, match="needs base_pose"):
        ArmGeometry(robot, psi[3:, 0])
    with pytest.raises(ValueError, match="must be None"):
        ArmGeometry(robot, psi[:, 0], base_pose=(0.0, 0.0, 0.0))


def test_space_robot_animation_moves_the_spacecraft(meshcat):
    robot = space_robot.SpaceRobotParams()
    times = np.linspace(0.0, 2.0, 41)
    x = np.zeros((18, times.size))
    x[0] = 0.2 * times
    x[2] = 0.1 * times
    x[3] = np.radians(25.0)
    x[4] = np.radians(45.0) + 0.3 * times
    x[5] = 0.2 * np.sin(np.pi * times)
    anim = AnimateArm(meshcat, times, x, robot, prefix="space", set_camera=False)
    assert anim.paths["spacecraft"] == "/space/spacecraft"
    np.testing.assert_allclose(anim.snapshots[-1].spacecraft_pose, [0.4, 0.0, 0.2])
    for k, snap in zip(anim.sample_indices, anim.snapshots, strict=True):
        for drawn, exact in zip(snap.polylines, space_robot.ArmPolylines(robot, x[:9, k]),
                                strict=True):
            np.testing.assert_allclose(drawn, exact, rtol=0, atol=1e-13)
    with pytest.raises(ValueError, match="base_poses"):
        AnimateArm(meshcat, times, x[3:9], robot, prefix="space2")


def test_input_validation(simulation, meshcat):
    times, states = simulation
    with pytest.raises(ValueError, match="Drake's log layout"):
        AnimateArm(meshcat, times, states.T, PARAMS)
    with pytest.raises(ValueError, match="strictly increasing"):
        AnimateArm(meshcat, times[::-1], states, PARAMS)
    with pytest.raises(TypeError, match="FlexibleArmParams"):
        AnimateArm(meshcat, times, states, object())
    with pytest.raises(ValueError, match="desired_tip_path"):
        AnimateArm(meshcat, times, states, PARAMS, desired_tip_path=np.zeros((5, 2)))
    with pytest.raises(ValueError, match="entries"):
        ArmGeometry(PARAMS, np.zeros(5))


def _HtmlPayload(html: str) -> bytes:
    """The Meshcat commands embedded in a static HTML (base64 msgpack; strings stay raw)."""
    chunks = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    assert chunks, "no embedded Meshcat commands in the HTML"
    return b"".join(base64.b64decode(c) for c in chunks)


def test_static_html_and_command_line(simulation, tmp_path, monkeypatch):
    """``--meshcat-html`` / ``--meshcat`` of the command line (``cli._Animate``) on a chapter
    whose ``Animate`` draws the simulated arm."""
    times, states = simulation

    class Chapter:
        @staticmethod
        def Animate(exp, meshcat):
            AnimateArm(meshcat, exp[0], exp[1], PARAMS, desired_tip_path=_Desired(*exp))

    html = tmp_path / "sub" / "arm.html"
    messages = []
    args = argparse.Namespace(meshcat=False, meshcat_html=str(html))
    assert cli._Animate(Chapter, (times, states), args, messages.append) is not None
    assert html.is_file()
    assert messages == [f"Meshcat animation written to {html}"]
    text = html.read_text(encoding="utf-8")
    assert text.lstrip().startswith("<!DOCTYPE html>")
    payload = _HtmlPayload(text)
    for path in ("/stableinv/link1/frame_00000/centerline", "/stableinv/link1/frame_00030/ribbon",
                 "/stableinv/link2/frame_00030", "/stableinv/hub1", "/stableinv/tip2",
                 "/stableinv/desired_tip_path", "/stableinv/tip_path"):
        assert path.encode() in payload, path
    assert b"/stableinv/link1/frame_00031" not in payload
    assert b".visible" in payload  # the per-frame visibility tracks of the animation
    assert not list(html.parent.glob(".*.tmp"))  # the atomic write left no temporary file
    # Live: served on localhost, no waiting without a terminal.
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    messages.clear()
    live = argparse.Namespace(meshcat=True, meshcat_html=None)
    mc = cli._Animate(Chapter, (times[:11], states[:, :11]), live, messages.append)
    assert mc.web_url().startswith("http://localhost:")
    assert messages[0] == f"Meshcat animation served at {mc.web_url()}"
    assert "not waiting" in messages[1]
    # WriteStaticHtml returns the absolute path.
    assert WriteStaticHtml(mc, tmp_path / "live.html") == str(tmp_path / "live.html")


# --------------------------------------------------------------------------------------------
# Headless Chromium
# --------------------------------------------------------------------------------------------


def _Chromium():
    for candidate in ("/usr/bin/chromium", shutil.which("chromium")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    return None


CHROMIUM = _Chromium()
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="headless Chromium not found at /usr/bin/chromium (install Debian's chromium package: "
    "bash scripts/install_chromium.sh)")


def _RunChromium(tmp_path, url, *extra):
    """Run headless Chromium on ``url`` (60 s bound, its process group killed on timeout);
    returns stdout."""
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
           "--disable-dev-shm-usage",
           "--disable-quic", "--no-first-run", "--disable-background-networking",
           "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'chromium-profile'}", "--window-size=800,600",
           "--virtual-time-budget=5000", *extra, url]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail("headless Chromium did not finish within 60 s")
    assert proc.returncode == 0, err.decode(errors="replace")[-2000:]
    return out.decode(errors="replace")


def _BendingAnimation(meshcat, simulation, **kwargs):
    """The simulated move, ending bent (the last drawn frame is mid-move)."""
    times, states = simulation
    keep = times <= 0.5 + 1e-9
    return AnimateArm(meshcat, times[keep], states[:, keep], PARAMS,
                      desired_tip_path=_Desired(times, states), **kwargs)


@needs_chromium
def test_static_html_renders_in_headless_chromium(simulation, tmp_path):
    from PIL import Image

    mc = Meshcat()
    anim = _BendingAnimation(mc, simulation)
    assert max(_ChordDeviation(p) for p in anim.snapshots[-1].polylines) > 0.02
    html = WriteStaticHtml(mc, tmp_path / "arm.html")
    png = tmp_path / "arm.png"
    _RunChromium(tmp_path, f"file://{html}", f"--screenshot={png}")
    assert png.is_file() and png.stat().st_size > 0
    img = np.asarray(Image.open(png).convert("RGB")).astype(float)
    assert img.shape == (600, 800, 3)
    scene = img[30:]  # below Meshcat's "Open Controls" bar
    assert scene.var() > 100.0, "the screenshot is blank"
    r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
    link1 = np.count_nonzero((b > r + 60) & (b > g + 20))            # blue ribbon
    link2 = np.count_nonzero((r > 180) & (g > 70) & (g < 190) & (b < 90))  # orange ribbon
    tip = np.count_nonzero((r > 150) & (g < 80) & (b < 80))           # red tip sphere
    desired = np.count_nonzero((g > r + 40) & (g > b + 40))          # green desired path
    assert min(link1, link2, tip, desired) > 200, (link1, link2, tip, desired)


_DUMP_SCRIPT = """
<script>
(function () {
  var SEEK = %(seek)r, LAST = %(last)r, LINKS = %(links)s;
  function node(path) {
    var n = viewer.scene_tree;
    var parts = path.split("/").filter(function (p) { return p.length > 0; });
    for (var i = 0; i < parts.length; i++) {
      if (!(parts[i] in n.children)) { return null; }
      n = n.children[parts[i]];
    }
    return n;
  }
  function names(n, prefix, out) {
    for (var k in n.children) {
      if (k === "<object>") { continue; }
      out.push(prefix + "/" + k);
      names(n.children[k], prefix + "/" + k, out);
    }
    return out;
  }
  var tries = 0;
  var timer = setInterval(function () {
    tries += 1;
    var ready = viewer.animator.actions.length > 0 && node(LAST) !== null;
    if (!ready && tries < 60) { return; }
    clearInterval(timer);
    viewer.animator.pause();
    viewer.animator.seek(SEEK);
    var out = {ready: ready, paths: names(viewer.scene_tree, "", []), visible: {}, vertices: {}};
    LINKS.forEach(function (link) {
      var frames = node(link);
      out.visible[link] = [];
      for (var k in frames.children) {
        if (frames.children[k].object.visible) {
          out.visible[link].push(k);
          var line = node(link + "/" + k + "/centerline/<object>").object;
          out.vertices[link] = Array.from(line.geometry.attributes.position.array);
        }
      }
    });
    var pre = document.createElement("pre");
    pre.id = "stableinv-dump";
    pre.textContent = JSON.stringify(out);
    document.body.appendChild(pre);
  }, 50);
})();
</script>
"""


@needs_chromium
def test_browser_scene_shows_one_deformed_frame_at_a_time(simulation, tmp_path):
    mc = Meshcat()
    anim = _BendingAnimation(mc, simulation, num_points=11)
    # A second arm in the same animation (another prefix), drawn one link length lower.
    times, states = simulation
    keep = times <= 0.5 + 1e-9
    poses = np.tile([[0.0], [-1.0], [0.0]], (1, np.count_nonzero(keep)))
    other = AnimateArm(mc, times[keep], states[:, keep], PARAMS, base_poses=poses,
                       prefix="second", link_rgba=Rgba(0.5, 0.5, 0.5, 1.0), num_points=11)
    j = 7  # seek to the middle of frame 7
    seek = (anim.frames[j] + 0.5) / anim.frames_per_second
    links = anim.paths["links"] + other.paths["links"]
    html = WriteStaticHtml(mc, tmp_path / "arm.html")
    probe = tmp_path / "probe.html"
    script = _DUMP_SCRIPT % {"seek": float(seek), "last": anim.paths["link_frames"][1][-1],
                             "links": json.dumps(links)}
    with open(html, encoding="utf-8") as f:
        probe.write_text(f.read().replace("</body>", script + "</body>"), encoding="utf-8")
    dom = _RunChromium(tmp_path, f"file://{probe}", "--dump-dom")
    found = re.search(r'<pre id="stableinv-dump">(.*?)</pre>', dom, re.S)
    assert found, "the probe script did not report (scene not loaded?)"
    out = json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&")
                     .replace("&lt;", "<").replace("&gt;", ">"))
    assert out["ready"]
    for path in ("/stableinv/link1", "/stableinv/link2", "/stableinv/link1/frame_00000",
                 "/stableinv/hub1", "/stableinv/tip2", "/stableinv/desired_tip_path",
                 "/stableinv/tip_path", "/second/link1", "/second/tip2"):
        assert path in out["paths"], path
    frames_drawn = len(anim.frames)
    assert f"/stableinv/link1/frame_{frames_drawn - 1:05d}" in out["paths"]
    assert f"/stableinv/link1/frame_{frames_drawn:05d}" not in out["paths"]
    # Exactly one shape per link is visible: frame j, whose vertices are LinkPolylines.
    for i, link in enumerate(anim.paths["links"]):
        assert out["visible"][link] == [f"frame_{j:05d}"]
        drawn = np.array(out["vertices"][link]).reshape(-1, 3)
        np.testing.assert_allclose(drawn[:, :2], anim.snapshots[j].polylines[i], atol=1e-6)
    for i, link in enumerate(other.paths["links"]):
        assert out["visible"][link] == [f"frame_{j:05d}"]
        drawn = np.array(out["vertices"][link]).reshape(-1, 3)
        np.testing.assert_allclose(drawn[:, :2], other.snapshots[j].polylines[i], atol=1e-6)
        np.testing.assert_allclose(drawn[:, :2] - [0.0, -1.0], anim.snapshots[j].polylines[i],
                                   atol=1e-6)
