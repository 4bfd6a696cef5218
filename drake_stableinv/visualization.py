"""Meshcat animations of the flexible arms (thesis Chapters 6 and 7).

Each link is drawn *deformed*: a polyline through the assumed-modes shape
``r_i(z) = r_b_i + z e_z_i + w_i(z) e_w_i`` (6.9)-(6.10), sampled by
:func:`~drake_stableinv.robots.flexible_arm.LinkPolylines` (the planar arm of Ch. 6) or
:func:`~drake_stableinv.robots.space_robot.ArmPolylines` (the arm of the Ch. 7 space robot, whose
spacecraft is drawn as a box of the size given by
:func:`~drake_stableinv.robots.space_robot.SpacecraftOutline`), with spheres at the hubs and tips
and the desired tip path as a static line.

How the animation is recorded.  A Meshcat animation (``MeshcatAnimation``) holds only transforms
and properties at integer frames; geometry cannot be changed in it (``SetObject`` / ``SetLine``
are not animatable).  So every recorded frame ``j`` of link ``i`` is its own object,
``{prefix}/link{i}/frame_{j:05d}`` (a centerline ``SetLine`` and a ribbon ``SetTriangleMesh``
built on the same vertices, since WebGL draws lines one pixel wide), whose ``"visible"``
property is keyframed false / true / false around its frame (the method Drake's
``MeshcatAnimation`` documentation suggests for objects that appear and disappear).  Three.js
plays boolean tracks as discrete steps, so exactly one shape per link is visible at any time
(checked in a headless browser by ``tests/test_visualization.py``).  Hubs, tips and the
spacecraft are single objects moved by keyframed transforms.

The scene is planar (world ``z = 0``); by default the camera is Meshcat's 2D (orthographic,
top-down) mode fitted to everything drawn.  The command line's ``--meshcat`` and
``--meshcat-html`` (:mod:`drake_stableinv.cli`) serve or record what a chapter's ``Animate`` draws.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Box, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_stableinv.report import WriteText
from drake_stableinv.robots import space_robot as _space_robot
from drake_stableinv.robots.flexible_arm import FlexibleArmParams, LinkPolylines

__all__ = [
    "DEFAULT_FRAMES_PER_SECOND",
    "ArmSnapshot",
    "ArmAnimation",
    "ArmGeometry",
    "TipPath",
    "SpaceRobotTipPathFromOutput",
    "AnimateArm",
    "WriteStaticHtml",
]

#: Frame rate of the recordings [1/s].
DEFAULT_FRAMES_PER_SECOND = 30.0

_LINK_COLORS = (
    Rgba(0.12, 0.47, 0.71, 1.0),
    Rgba(0.90, 0.45, 0.05, 1.0),
    Rgba(0.17, 0.63, 0.17, 1.0),
    Rgba(0.58, 0.40, 0.74, 1.0),
)
_CENTERLINE = Rgba(0.1, 0.1, 0.1, 1.0)
_HUB = Rgba(0.25, 0.25, 0.25, 1.0)
_TIP = Rgba(0.85, 0.1, 0.1, 1.0)
_DESIRED = Rgba(0.1, 0.65, 0.2, 0.8)
_TIP_TRACE = Rgba(0.85, 0.1, 0.1, 1.0)
_SPACECRAFT = Rgba(0.62, 0.66, 0.72, 1.0)


# --------------------------------------------------------------------------------------------
# Geometry of one sample
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ArmSnapshot:
    """The drawn geometry of one state.

    Attributes
    ----------
    polylines : tuple of (num_points, 2) ndarray
        World points of each deformed link, hub first [m] (the vertices of the drawn polylines).
    spacecraft_pose : (3,) ndarray or None
        ``(x0, y0, theta0)`` [m, m, rad] of the spacecraft (space robot only).
    spacecraft_side : float or None
        Side of the square spacecraft [m].
    """

    polylines: tuple
    spacecraft_pose: np.ndarray | None = None
    spacecraft_side: float | None = None

    @property
    def hubs(self) -> np.ndarray:
        """Hub positions ``(N, 2)`` [m]."""
        return np.array([p[0] for p in self.polylines])

    @property
    def tips(self) -> np.ndarray:
        """Tip positions ``(N, 2)`` [m]."""
        return np.array([p[-1] for p in self.polylines])


def _IsSpaceRobot(params) -> bool:
    return isinstance(params, _space_robot.SpaceRobotParams)


def _CheckParams(params):
    if not isinstance(params, FlexibleArmParams) and not _IsSpaceRobot(params):
        raise TypeError("params must be FlexibleArmParams (Ch. 6 arm) or SpaceRobotParams "
                        f"(Ch. 7 space robot), got {type(params).__name__}")


def _StateRows(params) -> tuple[int, ...]:
    """Accepted state sizes: positions only or ``[q, v]``."""
    if _IsSpaceRobot(params):
        n, nr = _space_robot.NUM_POSITIONS, _space_robot.NUM_REDUCED
        return (n, 2 * n, nr, 2 * nr)
    n = params.num_positions
    return (n, 2 * n)


def _NeedsPose(params, rows: int) -> bool:
    return _IsSpaceRobot(params) and rows in (_space_robot.NUM_REDUCED, 2 * _space_robot.NUM_REDUCED)


def _SpacecraftSide(params) -> float:
    corners = _space_robot.SpacecraftOutline(params, np.zeros(_space_robot.NUM_POSITIONS))
    return float(np.linalg.norm(corners[1] - corners[0]))


def ArmGeometry(params, state, base_pose=None, num_points: int = 21) -> ArmSnapshot:
    """The deformed links (and the spacecraft) of one state.

    Parameters
    ----------
    params : FlexibleArmParams or SpaceRobotParams
    state : (d,) array_like
        ``FlexibleArmParams``: ``q`` (n) or ``[q, v]`` (2 n).  ``SpaceRobotParams``: ``psi`` (9)
        or ``[psi, psidot]`` (18) of :class:`~drake_stableinv.robots.space_robot.SpaceRobotPlant`,
        or ``r`` (6) / ``[r, rdot]`` (12) of the zero-momentum models with ``base_pose``.
    base_pose : (3,) array_like, optional
        ``FlexibleArmParams``: pose ``(x, y, angle)`` [m, m, rad] of link 1's hub frame (default
        the fixed arm's, zero).  ``SpaceRobotParams`` with a reduced state: the spacecraft pose
        ``(x0, y0, theta0)`` (required); with a full state it must be None.
    num_points : int
        Points per link (``z = linspace(0, l_i, num_points)``).

    Returns
    -------
    ArmSnapshot
        ``polylines`` are exactly :func:`~drake_stableinv.robots.flexible_arm.LinkPolylines`
        ``(params, q, num_points, base_pose)`` (or ``space_robot.ArmPolylines(params, psi,
        num_points)``).
    """
    _CheckParams(params)
    if int(num_points) != num_points or num_points < 2:
        raise ValueError(f"num_points must be an integer >= 2, got {num_points}")
    num_points = int(num_points)
    x = np.asarray(state, dtype=float).ravel()
    rows = _StateRows(params)
    if x.size not in rows:
        raise ValueError(f"state has {x.size} entries; expected one of {rows} for "
                         f"{type(params).__name__}")
    if _IsSpaceRobot(params):
        if _NeedsPose(params, x.size):
            if base_pose is None:
                raise ValueError("a reduced space-robot state (r or [r, rdot]) needs base_pose, "
                                 "the spacecraft pose (x0, y0, theta0)")
            pose = _Pose(base_pose)
            psi = np.concatenate([pose, x[:_space_robot.NUM_REDUCED]])
        else:
            if base_pose is not None:
                raise ValueError("base_pose must be None for a full space-robot state (the "
                                 "spacecraft pose is psi[:3])")
            psi = x[:_space_robot.NUM_POSITIONS]
        lines = _space_robot.ArmPolylines(params, psi, num_points)
        return ArmSnapshot(polylines=tuple(np.asarray(p, dtype=float) for p in lines),
                           spacecraft_pose=psi[:3].copy(), spacecraft_side=_SpacecraftSide(params))
    q = x[:params.num_positions]
    pose = (0.0, 0.0, 0.0) if base_pose is None else tuple(_Pose(base_pose))
    lines = LinkPolylines(params, q, num_points, pose)
    return ArmSnapshot(polylines=tuple(np.asarray(p, dtype=float) for p in lines))


def _Pose(pose) -> np.ndarray:
    p = np.asarray(pose, dtype=float).ravel()
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"a base pose is (x, y, angle), 3 finite numbers; got {pose!r}")
    return p


def _Samples(times, states, params, base_poses):
    """Validated ``times (K,)``, ``states (d, K)``, ``base_poses (3, K) or None``."""
    times = np.asarray(times, dtype=float).ravel()
    states = np.asarray(states, dtype=float)
    if times.size < 1:
        raise ValueError("times is empty")
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("times must be finite and strictly increasing")
    if states.ndim == 1 and times.size == 1:
        states = states[:, None]
    rows = _StateRows(params)
    if states.ndim != 2 or states.shape[1] != times.size or states.shape[0] not in rows:
        raise ValueError(f"states must be (d, K) with K = len(times) = {times.size} samples as "
                         f"columns (Drake's log layout) and d in {rows}; got {states.shape}")
    if not np.all(np.isfinite(states)):
        raise ValueError("states contain non-finite values")
    if base_poses is not None:
        base_poses = np.asarray(base_poses, dtype=float)
        if base_poses.shape != (3, times.size):
            raise ValueError(f"base_poses must be (3, K) = (3, {times.size}), got "
                             f"{base_poses.shape}")
    return times, states, base_poses


def TipPath(params, states, *, base_poses=None) -> np.ndarray:
    """World position of the last link's tip for each column of ``states``.

    Parameters
    ----------
    params : FlexibleArmParams or SpaceRobotParams
    states : (d, K) array_like
        One state per column, as ``state`` of :func:`ArmGeometry` (for example a desired state
        ``x_d`` sampled on a grid); a ``(d,)`` vector is one sample.
    base_poses : (3, K) array_like, optional
        Per sample, as ``base_pose`` of :func:`ArmGeometry`.

    Returns
    -------
    (2, K) ndarray
        [m].
    """
    _CheckParams(params)
    states = np.asarray(states, dtype=float)
    if states.ndim == 1:
        states = states[:, None]
    K = states.shape[1]
    if base_poses is not None:
        base_poses = np.asarray(base_poses, dtype=float)
        if base_poses.shape != (3, K):
            raise ValueError(f"base_poses must be (3, {K}), got {base_poses.shape}")
    out = np.empty((2, K))
    for k in range(K):
        pose = None if base_poses is None else base_poses[:, k]
        out[:, k] = ArmGeometry(params, states[:, k], pose, num_points=2).polylines[-1][-1]
    return out


def SpaceRobotTipPathFromOutput(params, y, spacecraft_poses) -> np.ndarray:
    """World tip positions of space-robot outputs ``y`` (7.16)-(7.17) with the spacecraft at
    ``spacecraft_poses`` (for example the planned motion).

    Parameters
    ----------
    params : SpaceRobotParams
    y : (2, K) array_like
        Outputs [m] (a ``(2,)`` vector is one sample).
    spacecraft_poses : (3, K) array_like
        ``(x0, y0, theta0)`` [m, m, rad] per sample.

    Returns
    -------
    (2, K) ndarray
        [m].

    Notes
    -----
    ``y`` is the tip relative to the hub of link 1 in the body frame, ``y2`` along the body
    vertical axis and ``y1`` along the body ``-x`` axis (:mod:`drake_stableinv.robots.space_robot`):
    ``tip = (x0, y0) + R(theta0) ((d, h) + (-y1, y2))`` (exact for ``output="exact"``).
    """
    if not _IsSpaceRobot(params):
        raise TypeError(f"params must be SpaceRobotParams, got {type(params).__name__}")
    y = np.asarray(y, dtype=float)
    poses = np.asarray(spacecraft_poses, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if poses.ndim == 1:
        poses = poses[:, None]
    if y.shape[0] != 2 or poses.shape[0] != 3 or y.shape[1] != poses.shape[1]:
        raise ValueError(f"y must be (2, K) and spacecraft_poses (3, K); got {y.shape}, "
                         f"{poses.shape}")
    bx = params.d - y[0]
    by = params.h + y[1]
    c, s = np.cos(poses[2]), np.sin(poses[2])
    return np.vstack([poses[0] + c * bx - s * by, poses[1] + s * bx + c * by])


# --------------------------------------------------------------------------------------------
# Drawing
# --------------------------------------------------------------------------------------------


def _Points3(points_2n, z) -> np.ndarray:
    """``(3, N)`` vertices at height ``z`` from ``(2, N)`` points."""
    p = np.asarray(points_2n, dtype=float)
    return np.vstack([p, np.full((1, p.shape[1]), float(z))])


def _Ribbon(points, width, z):
    """Vertices ``(3, 2 N)`` and faces ``(3, 2 (N - 1))`` of a flat band of ``width`` [m] whose
    centerline is the polyline ``points (N, 2)``."""
    p = np.asarray(points, dtype=float)
    tangent = np.gradient(p, axis=0)
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    tangent = tangent / np.where(norm > 0, norm, 1.0)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    left = p + 0.5 * width * normal
    right = p - 0.5 * width * normal
    N = p.shape[0]
    vertices = np.empty((3, 2 * N))
    vertices[:2, 0::2] = left.T
    vertices[:2, 1::2] = right.T
    vertices[2] = z
    faces = []
    for j in range(N - 1):
        a, b, c, d = 2 * j, 2 * j + 1, 2 * j + 2, 2 * j + 3
        faces.append((a, b, c))
        faces.append((b, d, c))
    return vertices, np.array(faces, dtype=np.int32).T


def _PlanarTransform(x, y, angle=0.0, z=0.0) -> RigidTransform:
    return RigidTransform(RotationMatrix(RollPitchYaw(0.0, 0.0, float(angle))), [x, y, z])


@dataclass(frozen=True, eq=False)
class ArmAnimation:
    """What :func:`AnimateArm` drew.

    Attributes
    ----------
    prefix : str
        Meshcat path of the arm, e.g. ``"/stableinv"``.
    frames : (F,) ndarray of int
        Recording frame of each drawn sample.
    sample_indices : (F,) ndarray of int
        Column of ``states`` drawn at each frame (the first sample of each frame).
    times : (F,) ndarray
        Simulation time of each drawn sample [s] (recording time ``times - times[0]``).
    snapshots : tuple of ArmSnapshot
        The geometry drawn at each frame (its polylines are the vertices sent to Meshcat).
    frames_per_second : float
    paths : dict
        Meshcat paths by role: ``"links"`` (one per link), ``"link_frames"`` (per link, the
        per-frame objects), ``"hubs"``, ``"tips"``, ``"spacecraft"``, ``"desired_tip_path"``,
        ``"tip_path"`` (None where not drawn).
    bounds : (4,) ndarray
        ``xmin, xmax, ymin, ymax`` of everything drawn [m].
    """

    prefix: str
    frames: np.ndarray
    sample_indices: np.ndarray
    times: np.ndarray
    snapshots: tuple
    frames_per_second: float
    paths: dict
    bounds: np.ndarray


def _Recording(meshcat: Meshcat, frames_per_second: float):
    """The meshcat's animation at ``frames_per_second`` (a new one if its rate differs: Drake's
    ``StartRecording`` replaces the animation)."""
    rec = meshcat.get_mutable_recording()
    if rec.frames_per_second() != frames_per_second:
        meshcat.StartRecording(frames_per_second, False)
        meshcat.StopRecording()
        rec = meshcat.get_mutable_recording()
    return rec


def AnimateArm(meshcat: Meshcat, times, states, params, *, base_poses=None,
               desired_tip_path=None, prefix: str = "stableinv", num_points: int = 21,
               frames_per_second: float = DEFAULT_FRAMES_PER_SECOND, link_rgba=None,
               draw_tip_path: bool = True, set_camera: bool = True) -> ArmAnimation:
    """Draw an arm's motion in ``meshcat`` and publish it as the meshcat's animation.

    Parameters
    ----------
    meshcat : pydrake.geometry.Meshcat
    times : (K,) array_like
        Sample times [s], strictly increasing (a simulation log's grid).
    states : (d, K) array_like
        One state per column (Drake's log layout), as in :func:`ArmGeometry`.
    params : FlexibleArmParams or SpaceRobotParams
    base_poses : (3, K) array_like, optional
        Per sample, as ``base_pose`` of :func:`ArmGeometry`.
    desired_tip_path : (2, M) array_like, optional
        World points of the desired tip path [m] (e.g. :func:`TipPath` of ``x_d``), drawn as a
        static line at ``{prefix}/desired_tip_path``.
    prefix : str
        Root path of this arm's objects (``/`` added in front; what was under it is deleted);
        calls with different prefixes add arms to the same animation.
    num_points : int
        Points per link polyline.
    frames_per_second : float
        Recording rate; sample ``k`` goes to frame ``round((t_k - t_0) fps)``, the first sample
        of each frame is drawn.  All calls on one ``meshcat`` must use the same rate (another
        rate starts a new animation, dropping the earlier calls' frames).
    link_rgba : pydrake.geometry.Rgba, optional
        One color for all links (default: a color per link).
    draw_tip_path : bool
        Also draw the tip's actual path (all samples) at ``{prefix}/tip_path``.
    set_camera : bool
        Switch the meshcat to its 2D (orthographic, top-down) mode fitted to the scene
        (centered in a 4:3 pane; all visible in any pane at least that wide).

    Returns
    -------
    ArmAnimation

    Notes
    -----
    Objects: ``{prefix}/link{i}/frame_{j:05d}`` (``centerline`` line and ``ribbon`` mesh, shown
    at frame ``j`` only), ``{prefix}/hub{i}`` and ``{prefix}/tip{i}`` (spheres), and for the
    space robot ``{prefix}/spacecraft`` (a box); all at ``z = 0`` in a planar scene.  Live, the
    first sample is shown until the animation plays.
    """
    _CheckParams(params)
    if not frames_per_second > 0:
        raise ValueError(f"frames_per_second must be > 0, got {frames_per_second}")
    fps = float(frames_per_second)
    times, states, base_poses = _Samples(times, states, params, base_poses)
    if _NeedsPose(params, states.shape[0]) and base_poses is None:
        raise ValueError("reduced space-robot states need base_poses (3, K), the spacecraft poses")
    root = "/" + prefix.strip("/")
    all_frames = np.rint((times - times[0]) * fps).astype(int)
    keep = np.concatenate([[0], np.flatnonzero(np.diff(all_frames) > 0) + 1])
    frames = all_frames[keep]

    def Snapshot(k):
        pose = None if base_poses is None else base_poses[:, k]
        return ArmGeometry(params, states[:, k], pose, num_points)

    snaps = tuple(Snapshot(k) for k in keep)
    N = len(snaps[0].polylines)
    tip_trace = TipPath(params, states, base_poses=base_poses) if draw_tip_path else None
    desired = None
    if desired_tip_path is not None:
        desired = np.asarray(desired_tip_path, dtype=float)
        if desired.ndim != 2 or desired.shape[0] not in (2, 3) or desired.shape[1] < 2:
            raise ValueError(f"desired_tip_path must be (2, M) world points with M >= 2, got "
                             f"{desired.shape}")
        desired = desired[:2]

    # Scale of the drawing from the arm's length.
    length = float(sum(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))
                       for p in snaps[0].polylines))
    width = 0.015 * length
    dz = 0.002 * length

    pts = [np.vstack(s.polylines) for s in snaps]
    if desired is not None:
        pts.append(desired.T)
    if snaps[0].spacecraft_pose is not None:
        pts += [_space_robot.SpacecraftOutline(params, np.concatenate([s.spacecraft_pose,
                                                                       np.zeros(6)]))
                for s in snaps]
    pts = np.vstack(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    bounds = np.array([lo[0], hi[0], lo[1], hi[1]])

    paths = {"links": [], "link_frames": [], "hubs": [], "tips": [], "spacecraft": None,
             "desired_tip_path": None, "tip_path": None}
    meshcat.Delete(root)  # objects of an earlier drawing under this prefix
    # ---- static objects ----
    if desired is not None:
        path = f"{root}/desired_tip_path"
        meshcat.SetLine(f"{path}/centerline", _Points3(desired, -dz), 2.0, _DESIRED)
        v, f = _Ribbon(desired.T, 0.4 * width, -dz)
        meshcat.SetTriangleMesh(f"{path}/ribbon", v, f, _DESIRED)
        paths["desired_tip_path"] = path
    if tip_trace is not None:
        path = f"{root}/tip_path"
        meshcat.SetLine(path, _Points3(tip_trace, -0.5 * dz), 1.0, _TIP_TRACE)
        paths["tip_path"] = path
    # ---- per-frame links ----
    for i in range(N):
        color = link_rgba if link_rgba is not None else _LINK_COLORS[i % len(_LINK_COLORS)]
        link_path = f"{root}/link{i + 1}"
        paths["links"].append(link_path)
        frame_paths = []
        for j, snap in enumerate(snaps):
            p = snap.polylines[i]
            path = f"{link_path}/frame_{j:05d}"
            meshcat.SetLine(f"{path}/centerline", _Points3(p.T, dz), 2.0, _CENTERLINE)
            v, f = _Ribbon(p, width, 0.0)
            meshcat.SetTriangleMesh(f"{path}/ribbon", v, f, color)
            meshcat.SetProperty(path, "visible", j == 0)
            frame_paths.append(path)
        paths["link_frames"].append(frame_paths)
    # ---- moving objects ----
    for i in range(N):
        for role, radius, rgba in (("hub", 1.2 * width, _HUB),
                                   ("tip", (1.6 if i == N - 1 else 1.0) * width,
                                    _TIP if i == N - 1 else _HUB)):
            path = f"{root}/{role}{i + 1}"
            meshcat.SetObject(path, Sphere(radius), rgba)
            point = getattr(snaps[0], role + "s")[i]
            meshcat.SetTransform(path, _PlanarTransform(point[0], point[1], z=2 * dz))
            paths[role + "s"].append(path)
    if snaps[0].spacecraft_pose is not None:
        side = snaps[0].spacecraft_side
        path = f"{root}/spacecraft"
        meshcat.SetObject(path, Box(side, side, 0.05 * side), _SPACECRAFT)
        pose = snaps[0].spacecraft_pose
        meshcat.SetTransform(path, _PlanarTransform(*pose, z=-0.025 * side - 2 * dz))
        paths["spacecraft"] = path

    # ---- the animation ----
    rec = _Recording(meshcat, fps)
    for i in range(N):
        for j, path in enumerate(paths["link_frames"][i]):
            if frames[j] > 0:
                rec.SetProperty(0, path, "visible", False)
            rec.SetProperty(int(frames[j]), path, "visible", True)
            if j + 1 < len(snaps):
                rec.SetProperty(int(frames[j + 1]), path, "visible", False)
    for j, snap in enumerate(snaps):
        f = int(frames[j])
        for i in range(N):
            for role in ("hub", "tip"):
                point = getattr(snap, role + "s")[i]
                rec.SetTransform(f, f"{root}/{role}{i + 1}",
                                 _PlanarTransform(point[0], point[1], z=2 * dz))
        if snap.spacecraft_pose is not None:
            side = snap.spacecraft_side
            rec.SetTransform(f, paths["spacecraft"],
                             _PlanarTransform(*snap.spacecraft_pose, z=-0.025 * side - 2 * dz))
    meshcat.PublishRecording()
    if set_camera:
        _FitCamera(meshcat, bounds, margin=3.0 * width)
    return ArmAnimation(prefix=root, frames=frames, sample_indices=keep, times=times[keep],
                        snapshots=snaps, frames_per_second=fps, paths=paths, bounds=bounds)


def _FitCamera(meshcat: Meshcat, bounds, margin: float, aspect: float = 4.0 / 3.0):
    """Meshcat's 2D mode looking down at the plane, showing ``bounds`` (+ margin), with a
    lighting that does not depend on the scene's size.

    Meshcat keeps an orthographic camera's left, top and bottom and sets ``right`` from the
    pane's aspect; the square around the scene is centered for a pane of ``aspect``.  Meshcat's
    point lights reach 10 m from the origin (the space robot's arm is 10 m long), so they are
    switched off, and the scene is lit by the ambient light and the directional fill light
    turned to shine from above."""
    xmin, xmax, ymin, ymax = bounds
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    half = 0.5 * max(xmax - xmin, ymax - ymin) + margin
    half = max(half, 1e-3)
    X_WC = RigidTransform(RotationMatrix.MakeXRotation(-np.pi / 2), [0.0, 0.0, 100.0 * half])
    meshcat.Set2dRenderMode(X_WC, xmin=cx - aspect * half, xmax=cx + aspect * half,
                            ymin=cy - half, ymax=cy + half)
    for light in ("PointLightNegativeX", "PointLightPositiveX"):
        meshcat.SetProperty(f"/Lights/{light}", "visible", False)
    meshcat.SetProperty("/Lights/AmbientLight/<object>", "intensity", 1.5)
    meshcat.SetProperty("/Lights/FillLight/<object>", "position", [1.0, 2.0, 10.0])
    meshcat.SetProperty("/Lights/FillLight/<object>", "intensity", 2.0)


def WriteStaticHtml(meshcat: Meshcat, path) -> str:
    """Write ``meshcat.StaticHtml()`` (the scene and its animation, self-contained, viewable
    offline) to ``path``, creating its folder.

    Parameters
    ----------
    meshcat : pydrake.geometry.Meshcat
        Holds the scene and the animation (e.g. after :func:`AnimateArm`).
    path : str or path-like
        The HTML file to write.

    Returns
    -------
    str
        The absolute path written.
    """
    return WriteText(path, meshcat.StaticHtml())
