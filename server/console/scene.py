"""The console's live 3D view: :class:`RobotScene`, a viser scene of the robot as it is.

The scene is drawn once from the robot file's real geometry (the README's Conventions,
"Frames"): the base plate, three rails at θ_i = 0°, 120°, 240° about z at radius g with their
stroke marked, the sliders, the rods (revolute axis to spherical joint), the spherical joints,
the platform with its frame axes, a semi-transparent ghost of the reference pose and an
optional trail of the platform origin; z up. A second, hidden robot (``/replay``, drawn apart
from the live one and labelled) shows a recorded run's measured pose and reference ghost while
a replay is loaded (:meth:`RobotScene.set_replay`, fed by
:class:`~server.console.replay.ReplayManager`); the live robot keeps updating. Afterwards a thread updates poses only
(position + wxyz, never a mesh), at most ``rate`` times a second and only when the sample
changed, each frame inside ``server.atomic()`` so that a browser applies it at once.

viser is not ASGI: its server owns a loopback port on its own thread. The console's one
port reaches it through :func:`server.console.relay.mount_viser`. viser has no
authentication and any client may ask it for a public share tunnel, so the share button is
hidden and :class:`_LoopbackViserServer` refuses the request even from a direct client.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import viser
import viser.transforms as vtf
from viser import _messages as viser_messages

from server.console.replay import ReplayPose
from server.control.link.sample import Sample
from server.errors import ConfigError, KinematicsError, SceneError
from server.model import kinematics
from server.model.params import Geometry
from server.model.robot import Robot

__all__ = ["RAIL_ANGLES", "REPLAY_OFFSET", "RobotFrame", "RobotScene", "robot_frame"]

_log = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]
Vector3 = tuple[float, float, float]

RAIL_ANGLES = np.radians([0.0, 120.0, 240.0])
"""θ_i of rails 1, 2, 3 about the base z axis [rad] (the README's Conventions, "Frames")."""

_RATE_RANGE = (0.1, 240.0)
_TRAIL_POINTS = 240
_TRAIL_STEP = 0.002  # [m] a new trail point when the origin moved this far: a still robot adds none

# Sizes of the drawn parts [m]; not in the robot file (they carry no kinematics).
_ROD_RADIUS = 0.006
_RAIL_RADIUS = 0.005
_JOINT_RADIUS = 0.013
_SLIDER_SIZE = (0.036, 0.05, 0.03)   # radial, tangential, vertical
_PLATE_THICKNESS = 0.012
# The plate hangs just below the joint plane, so the joints sit on it and its frame axes show on top.
_PLATE_LIFT = -(_PLATE_THICKNESS / 2.0 + 0.3 * _JOINT_RADIUS)

_STEEL = (150, 156, 166)
_SLIDER = (235, 140, 40)
_ROD = (200, 205, 215)
_JOINT = (60, 170, 235)
_PLATFORM = (70, 120, 200)
_STOP = (220, 60, 60)
_GHOST = (120, 220, 160)
_TRAIL = (250, 210, 70)
_REPLAY = (170, 110, 210)  # the replay robot's platform: told apart from the live one at a glance
REPLAY_OFFSET = 2.7
"""The replay robot stands this many base reaches (base radius + 5 cm) from the live one, to the
left of the initial view (perpendicular to its line of sight)."""
_AMBIENT = 0.7   # hemisphere light intensity (three.js units) in place of the environment map's ambient
_SEGMENTS = 16   # faces round a cylinder: these are a few pixels wide on screen, viser's default 32 is wasted


@dataclass(frozen=True)
class RobotFrame:
    """Where every moving body is drawn at one pose (base frame, [m]).

    Attributes:
        platform_position: platform origin (x, y, heave), the parasitic x, y included [m].
        platform_wxyz: platform orientation R = Rz(yaw)·Ry(pitch)·Rx(roll) as a unit quaternion.
        joints: spherical-joint centres P_i, one row per leg [m].
        rod_bases: revolute-axis points (g·cos θ_i, g·sin θ_i, s_i) of each rod [m].
        rod_centres: rod midpoints [m].
        rod_wxyz: rotation taking +z onto each rod (base to joint), one row per leg.
        sliders: slider heights s_i the pose needs [m].
    """

    platform_position: Array
    platform_wxyz: Array
    joints: Array
    rod_bases: Array
    rod_centres: Array
    rod_wxyz: Array
    sliders: Array


def robot_frame(geometry: Geometry, pose: Vector3 | kinematics.Pose) -> RobotFrame:
    """Poses of the platform, rods and joints at a task-space pose, from the kinematics.

    The full platform pose (parasitic x, y, yaw) and the joints come from
    :func:`server.model.kinematics.inverse_kinematics`; each rod joins its slider's revolute
    axis to its spherical joint, so its length is the robot file's rod length.

    Args:
        geometry: robot dimensions.
        pose: (heave [m], roll [rad], pitch [rad]).

    Raises:
        KinematicsError: the pose is not finite or cannot be assembled.
    """
    ik = kinematics.inverse_kinematics(geometry, *pose)
    x, y, heave, roll, pitch, yaw = (float(v) for v in ik.pose6)
    wxyz = vtf.SO3.from_rpy_radians(roll, pitch, yaw).wxyz
    g = geometry.base_radius
    bases = np.column_stack([g * np.cos(RAIL_ANGLES), g * np.sin(RAIL_ANGLES), ik.sliders])
    joints = np.array(ik.joints)
    return RobotFrame(np.array([x, y, heave]), np.asarray(wxyz, dtype=np.float64), joints, bases,
                      0.5 * (bases + joints), np.array([_z_onto(p - b) for b, p in zip(bases, joints, strict=True)]),
                      np.array(ik.sliders))


def _z_onto(direction: Array) -> Array:
    """Shortest-arc unit quaternion (w, x, y, z) rotating +z onto ``direction``."""
    d = direction / np.linalg.norm(direction)
    w = 1.0 + d[2]
    if w < 1e-9:  # pointing straight down: any half-turn about a horizontal axis
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([w, -d[1], d[0], 0.0])  # (1 + z·d, z × d), normalised below
    return q / np.linalg.norm(q)


def _yaw_wxyz(angle: float) -> Array:
    return np.array([math.cos(angle / 2.0), 0.0, 0.0, math.sin(angle / 2.0)])


def _prism(radius: float, thickness: float, angles: Array) -> tuple[Array, npt.NDArray[np.int32]]:
    """Vertices and faces of a flat prism whose corners are at ``radius`` and ``angles`` [m, rad]."""
    ring = np.column_stack([radius * np.cos(angles), radius * np.sin(angles), np.zeros(len(angles))])
    n = len(angles)
    lift = np.array([0.0, 0.0, thickness / 2.0])
    top, bottom = ring + lift, ring - lift
    vertices = np.vstack([top, bottom])
    faces = [(0, i, i + 1) for i in range(1, n - 1)] + [(n, n + i + 1, n + i) for i in range(1, n - 1)]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, n + i, n + j), (i, n + j, j)]
    return vertices, np.array(faces, dtype=np.int32)


class _LoopbackViserServer(viser.ViserServer):
    """A viser server that never opens its public share tunnel, whoever asks."""

    def request_share_url(self, verbose: bool = True) -> str | None:
        """Refuse: a share tunnel would publish the console to the internet without any login."""
        _log.warning("refused a viser share-tunnel request: the 3D view is reached through the console only")
        return None


class _Handles:
    """The scene nodes whose poses change, created once by :meth:`RobotScene._build`."""

    def __init__(self) -> None:
        self.platform: Any = None
        self.sliders: list[Any] = []
        self.rods: list[Any] = []
        self.joints: list[Any] = []
        self.ghost: Any = None
        self.ghost_rods: list[Any] = []
        self.trail_root: Any = None
        self.trail: list[Any] = []
        self.replay: Any = None           # the replay robot's root frame (offset from the live robot)
        self.replay_label: Any = None
        self.replay_platform: Any = None
        self.replay_sliders: list[Any] = []
        self.replay_rods: list[Any] = []
        self.replay_ghost: Any = None
        self.replay_ghost_rods: list[Any] = []


class RobotScene:
    """Live viser scene of one robot, fed by a sample source.

    Args:
        robot: the robot whose geometry is drawn.
        source: returns the loop's latest sample (e.g. ``LoopClient.snapshot``), or ``None``
            while the loop is starting: the robot is then shown at its home pose.
        rate: most pose updates per second [Hz], in [0.1, 240].
        dark: dark theme (False: light).

    Call :meth:`start` before serving the relay and :meth:`stop` when done; ``port`` is the
    loopback port viser bound.
    """

    def __init__(self, robot: Robot, source: Callable[[], Sample | None], *, rate: float = 60.0,
                 dark: bool = True) -> None:
        if not (math.isfinite(rate) and _RATE_RANGE[0] <= rate <= _RATE_RANGE[1]):
            raise ConfigError(f"scene rate must be in [{_RATE_RANGE[0]:g}, {_RATE_RANGE[1]:g}] Hz, got {rate!r}")
        self.robot = robot
        self.rate = float(rate)
        self.dark = dark
        self._source = source
        self._server: _LoopbackViserServer | None = None
        self._handles = _Handles()
        self._lock = threading.Lock()  # handles' trail state: set_trail() runs on the caller's thread
        self._update_lock = threading.Lock()  # the pose thread and a direct update() never interleave
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_key: tuple[Any, ...] | None = None
        self._trail_enabled = False
        self._trail_next = 0
        self._trail_last: Array | None = None
        self.frames = 0
        """Pose frames sent since :meth:`start` (a changed sample each)."""
        self._replay_source: Callable[[], ReplayPose | None] | None = None
        self._replay_key: tuple[Any, ...] | None = None
        self._replay_label = ""
        self.replay_frames = 0
        """Replay-robot frames sent since :meth:`start`."""

    # -- lifecycle ---------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """Loopback TCP port of the viser server (read from viser: it may differ from the asked one)."""
        if self._server is None:
            raise SceneError("RobotScene.port: the scene is not started")
        return self._server.get_port()

    @property
    def server(self) -> viser.ViserServer:
        """The viser server (started)."""
        if self._server is None:
            raise SceneError("RobotScene.server: the scene is not started")
        return self._server

    def start(self) -> None:
        """Start viser on 127.0.0.1 (a free port), draw the robot and start the pose thread."""
        if self._server is not None:
            raise SceneError("RobotScene.start: already started")
        self._stop.clear()
        self._handles, self._last_key, self.frames = _Handles(), None, 0
        self._replay_key, self._replay_label, self.replay_frames = None, "", 0
        # Port 0: the OS picks a free port; viser reports the one it bound (get_port()).
        # viser prints a banner with its own (loopback) URL; the console prints the one to use.
        with contextlib.redirect_stdout(io.StringIO()):
            server = _LoopbackViserServer(host="127.0.0.1", port=0, verbose=False)
        # Belt and braces: viser's own handler would call request_share_url on a pool thread;
        # replace it so a share request is dropped before it reaches any viser code.
        connection = server._websock_server
        connection.unregister_handler(viser_messages.ShareUrlRequest)
        connection.register_handler(viser_messages.ShareUrlRequest, self._refuse_share)
        self._server = server
        server.gui.configure_theme(dark_mode=self.dark, show_share_button=False, show_logo=False)
        server.gui.main_panel.minimize()  # the console has its own controls; viser's panel stays a bar
        # The view's own option, in viser's panel (shared by every client of the 3D view, as the scene is)
        trail = server.gui.add_checkbox("Trail", initial_value=self._trail_enabled,
                                        hint="draw the path of the platform origin")
        trail.on_update(lambda event: self.set_trail(bool(event.target.value)))
        self._build(server)
        try:
            self.update()
        except Exception:  # a source failing at start-up must not stop the console; the thread retries
            _log.exception("3D scene: the first update failed")
        self._thread = threading.Thread(target=self._run, name="prs3-scene", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the pose thread and the viser server (its port is freed). Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self._server.stop()
            self._server = None

    def __enter__(self) -> RobotScene:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @staticmethod
    def _refuse_share(client_id: int, message: object) -> None:
        _log.warning("refused a viser share-tunnel request from viser client %s", client_id)

    # -- trail -------------------------------------------------------------------------------
    def set_trail(self, enabled: bool) -> None:
        """Show (and start recording) or hide (and clear) the trail of the platform origin."""
        with self._lock:
            self._trail_enabled = bool(enabled)
            self._trail_last = None
            self._trail_next = 0
            handles = self._handles
            if handles.trail_root is None:
                return
            handles.trail_root.visible = self._trail_enabled
            if not self._trail_enabled:
                for point in handles.trail:
                    point.visible = False

    # -- drawing -----------------------------------------------------------------------------
    def _build(self, server: viser.ViserServer) -> None:
        """Send every mesh once: the fixed parts, then the moving ones at the home pose."""
        geometry = self.robot.geometry
        g, h, rod = geometry.base_radius, geometry.platform_radius, geometry.rod_length
        lo, hi = geometry.stroke
        scene = server.scene
        scene.set_up_direction("+z")
        # What a frame costs a browser without a GPU (software GL: SwiftShader, measured with
        # `prs3 bench console`): no shadow maps (each light's extra depth pass per frame), and no
        # environment map, whose image-based lighting made every frame about 40 % dearer and
        # kept the page's own main thread waiting on it. The default key and fill lights stay; a
        # hemisphere light gives the faces they miss the ambient the environment map gave.
        scene.configure_default_lights(True, cast_shadow=False)
        scene.configure_environment_map(None)
        scene.add_light_hemisphere("/light/sky", sky_color=(235, 240, 255), ground_color=(90, 90, 100),
                                   intensity=_AMBIENT)
        # A three-quarter view from the front right of rail 1, the whole stroke in the frame.
        reach = g + 0.05
        server.initial_camera.fov = math.radians(45.0)
        position, look_at = self._camera(False)
        server.initial_camera.position = position
        server.initial_camera.look_at = look_at
        server.initial_camera.up = (0.0, 0.0, 1.0)
        size = round(6.0 * reach, 1)
        # Just under the base plate (whose top is the base plane z = 0): no z-fighting with it.
        scene.add_grid("/grid", size, size, plane="xy", cell_size=0.05, section_size=0.25, position=(0.0, 0.0, -0.011),
                       cell_color=(128, 132, 140), section_color=(150, 154, 162))  # reads on either theme
        scene.add_frame("/base_frame", axes_length=0.1, axes_radius=0.003)
        plate_v, plate_f = _prism(g + 0.05, 0.01, np.linspace(0.0, 2.0 * math.pi, 48, endpoint=False))
        scene.add_mesh_simple("/base", plate_v, plate_f, color=_STEEL, flat_shading=True, position=(0.0, 0.0, -0.005))
        rail_top = hi + 0.04
        handles = self._handles
        for i, theta in enumerate(RAIL_ANGLES):
            c, s = math.cos(theta), math.sin(theta)
            scene.add_cylinder(f"/rail{i + 1}", _RAIL_RADIUS, rail_top, _STEEL, radial_segments=_SEGMENTS,
                               position=(g * c, g * s, rail_top / 2.0))
            # The stroke: a red stop at each hard limit and a lighter sleeve between them.
            for name, z in (("low", lo), ("high", hi)):
                scene.add_box(f"/rail{i + 1}/stop_{name}", _STOP, (0.03, 0.03, 0.004),
                              position=(0.0, 0.0, z - rail_top / 2.0), wxyz=_yaw_wxyz(theta))
            scene.add_cylinder(f"/rail{i + 1}/stroke", _RAIL_RADIUS * 1.6, hi - lo, (235, 235, 240),
                               radial_segments=_SEGMENTS, opacity=0.35,
                               position=(0.0, 0.0, (lo + hi) / 2.0 - rail_top / 2.0))
            slider = scene.add_box(f"/slider{i + 1}", _SLIDER, _SLIDER_SIZE, wxyz=_yaw_wxyz(theta),
                                   position=(g * c, g * s, float(self.robot.home.sliders[i])))
            # The revolute axis: a pin along the rail's tangent, carried by its slider.
            scene.add_cylinder(f"/slider{i + 1}/pin", 0.004, _SLIDER_SIZE[1] * 1.3, _STEEL, radial_segments=_SEGMENTS,
                               wxyz=vtf.SO3.from_x_radians(math.pi / 2.0).wxyz)
            handles.sliders.append(slider)
            handles.rods.append(scene.add_cylinder(f"/rod{i + 1}", _ROD_RADIUS, rod, _ROD,
                                                  radial_segments=_SEGMENTS))
        handles.platform = scene.add_frame("/platform", show_axes=False)
        plate_v, plate_f = _prism(1.25 * h, _PLATE_THICKNESS, RAIL_ANGLES)
        scene.add_mesh_simple("/platform/plate", plate_v, plate_f, color=_PLATFORM, flat_shading=True,
                              position=(0.0, 0.0, _PLATE_LIFT))
        scene.add_frame("/platform/axes", axes_length=0.08, axes_radius=0.003)
        # The joints ride on the platform frame at h·(cos θ_i, sin θ_i, 0): only the platform moves.
        handles.joints = [scene.add_icosphere(f"/platform/joint{i + 1}", _JOINT_RADIUS, _JOINT, subdivisions=2,
                                              position=(h * math.cos(theta), h * math.sin(theta), 0.0))
                          for i, theta in enumerate(RAIL_ANGLES)]
        handles.ghost = scene.add_frame("/ghost", show_axes=False)
        scene.add_mesh_simple("/ghost/plate", plate_v, plate_f, color=_GHOST, opacity=0.3, side="double",
                              position=(0.0, 0.0, _PLATE_LIFT))
        scene.add_frame("/ghost/axes", axes_length=0.06, axes_radius=0.002)
        for i in range(3):
            handles.ghost_rods.append(scene.add_cylinder(f"/ghost_rod{i + 1}", _ROD_RADIUS * 0.9, rod, _GHOST,
                                                         opacity=0.3, radial_segments=_SEGMENTS))
        self._build_replay(server)
        handles.trail_root = scene.add_frame("/trail", show_axes=False, visible=self._trail_enabled)
        handles.trail = [scene.add_icosphere(f"/trail/p{k}", 0.004, _TRAIL, subdivisions=1, visible=False,
                                             cast_shadow=False, receive_shadow=False)
                         for k in range(_TRAIL_POINTS)]

    def _camera(self, both: bool) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(position, look-at) of the view: the live robot alone, or (``both``) beside the replay robot."""
        geometry = self.robot.geometry
        reach = geometry.base_radius + 0.05
        look = np.array([0.0, 0.0, 0.45 * geometry.home_heave])
        eye = np.array([3.9 * reach, -3.3 * reach, geometry.home_heave + 2.5 * reach]) - look
        if both:
            look = look + self.replay_offset / 2.0
            eye = eye * 1.25  # back off: both robots in the frame
        return tuple(float(v) for v in look + eye), tuple(float(v) for v in look)  # type: ignore[return-value]

    def _frame_view(self, server: viser.ViserServer, both: bool) -> None:
        """Point every client's camera (and a new client's) at the live robot, or at both robots."""
        position, look_at = self._camera(both)
        server.initial_camera.position = position
        server.initial_camera.look_at = look_at
        for client in server.get_clients().values():
            with contextlib.suppress(Exception):  # a client that just left
                with client.atomic():
                    client.camera.position = position  # viser moves look_at with the position: set it after
                    client.camera.look_at = look_at

    @property
    def replay_offset(self) -> Array:
        """Where the replay robot's base stands in the live robot's base frame [m]."""
        reach = self.robot.geometry.base_radius + 0.05
        # the initial camera looks along (-3.9, 3.3): its left is -(3.3, 3.9) normalised
        left = -np.array([3.3, 3.9]) / math.hypot(3.3, 3.9)
        return np.array([*(REPLAY_OFFSET * reach * left), 0.0])

    def _build_replay(self, server: viser.ViserServer) -> None:
        """The replay robot: base, rails, sliders, rods, platform and ghost under ``/replay`` (hidden)."""
        geometry = self.robot.geometry
        g, h, rod = geometry.base_radius, geometry.platform_radius, geometry.rod_length
        hi = geometry.stroke[1]
        scene = server.scene
        handles = self._handles
        handles.replay = scene.add_frame("/replay", show_axes=False, position=self.replay_offset, visible=False)
        plate_v, plate_f = _prism(g + 0.05, 0.01, np.linspace(0.0, 2.0 * math.pi, 48, endpoint=False))
        scene.add_mesh_simple("/replay/base", plate_v, plate_f, color=_STEEL, flat_shading=True,
                              position=(0.0, 0.0, -0.005))
        rail_top = hi + 0.04
        for i, theta in enumerate(RAIL_ANGLES):
            c, s = math.cos(theta), math.sin(theta)
            scene.add_cylinder(f"/replay/rail{i + 1}", _RAIL_RADIUS, rail_top, _STEEL, radial_segments=_SEGMENTS,
                               position=(g * c, g * s, rail_top / 2.0))
            handles.replay_sliders.append(scene.add_box(f"/replay/slider{i + 1}", _SLIDER, _SLIDER_SIZE,
                                                        wxyz=_yaw_wxyz(theta),
                                                        position=(g * c, g * s, float(self.robot.home.sliders[i]))))
            handles.replay_rods.append(scene.add_cylinder(f"/replay/rod{i + 1}", _ROD_RADIUS, rod, _ROD,
                                                          radial_segments=_SEGMENTS))
            handles.replay_ghost_rods.append(scene.add_cylinder(f"/replay/ghost_rod{i + 1}", _ROD_RADIUS * 0.9, rod,
                                                                _GHOST, opacity=0.3, radial_segments=_SEGMENTS))
        handles.replay_platform = scene.add_frame("/replay/platform", show_axes=False)
        plate_v, plate_f = _prism(1.25 * h, _PLATE_THICKNESS, RAIL_ANGLES)
        scene.add_mesh_simple("/replay/platform/plate", plate_v, plate_f, color=_REPLAY, flat_shading=True,
                              position=(0.0, 0.0, _PLATE_LIFT))
        scene.add_frame("/replay/platform/axes", axes_length=0.08, axes_radius=0.003)
        for i, theta in enumerate(RAIL_ANGLES):
            scene.add_icosphere(f"/replay/platform/joint{i + 1}", _JOINT_RADIUS, _JOINT, subdivisions=2,
                                position=(h * math.cos(theta), h * math.sin(theta), 0.0))
        handles.replay_ghost = scene.add_frame("/replay/ghost", show_axes=False)
        scene.add_mesh_simple("/replay/ghost/plate", plate_v, plate_f, color=_GHOST, opacity=0.3, side="double",
                              position=(0.0, 0.0, _PLATE_LIFT))
        self._replay_label = ""

    def set_replay(self, source: Callable[[], ReplayPose | None] | None) -> None:
        """Feed the replay robot from ``source`` (None, or a source answering None: it is hidden)."""
        self._replay_source = source

    @property
    def replay_visible(self) -> bool:
        """The replay robot is shown."""
        root = self._handles.replay
        return bool(root is not None and root.visible)

    def update_replay(self) -> bool:
        """Draw the replay source's pose if it changed (hide the robot when there is none); True if sent.

        The pose thread calls this after :meth:`update`; tests call it directly.
        """
        with self._update_lock:
            return self._update_replay()

    def _update_replay(self) -> bool:
        server = self._server
        if server is None:
            raise SceneError("RobotScene.update_replay: the scene is not started")
        handles = self._handles
        source = self._replay_source
        shown = source() if source is not None else None
        if shown is None:
            if handles.replay is not None and handles.replay.visible:
                handles.replay.visible = False
                self._replay_key = None
                self._frame_view(server, False)
                server.flush()
                return True
            return False
        key = (shown.key, shown.label)
        if key == self._replay_key:
            return False
        try:
            frame = robot_frame(self.robot.geometry, shown.pose)
        except KinematicsError:  # a NaN pose (not homed in that run): keep the last picture
            self._replay_key = key
            return False
        try:
            ghost: RobotFrame | None = robot_frame(self.robot.geometry, shown.pose_ref)
        except KinematicsError:
            ghost = None
        with self._lock, server.atomic():
            if shown.label != self._replay_label:
                if handles.replay_label is not None:
                    handles.replay_label.remove()
                top = self.robot.geometry.stroke[1] + 0.09
                handles.replay_label = server.scene.add_label("/replay/label", shown.label, position=(0.0, 0.0, top),
                                                              anchor="bottom-center")
                self._replay_label = shown.label
            # sliders and rods from the inverse kinematics of the recorded pose
            _pose_robot(frame, ghost, frame.sliders, handles.replay_platform, handles.replay_sliders,
                        handles.replay_rods, handles.replay_ghost, handles.replay_ghost_rods)
            appears = not handles.replay.visible
            if appears:
                handles.replay.visible = True
        if appears:
            self._frame_view(server, True)
        server.flush()
        self._replay_key = key
        self.replay_frames += 1
        return True

    # -- updates -----------------------------------------------------------------------------
    def update(self) -> bool:
        """Draw the source's latest sample if it changed; True if a frame was sent.

        The pose thread calls this at ``rate``; tests call it directly.
        """
        with self._update_lock:
            return self._update()

    def _update(self) -> bool:
        server = self._server
        if server is None:
            raise SceneError("RobotScene.update: the scene is not started")
        sample = self._source()
        home = self.robot.home
        if sample is None:
            key: tuple[Any, ...] = ("home",)
            pose: Vector3 = home.pose
            ref, sliders = pose, tuple(float(s) for s in home.sliders)
        else:
            pose, ref, sliders = sample.pose, sample.pose_ref, sample.sliders
            key = (sample.index, pose, ref, sliders)
        if key == self._last_key:
            return False
        try:
            frame = robot_frame(self.robot.geometry, pose)
        except KinematicsError:  # a NaN or unassembled measurement: keep the last good picture
            self._last_key = key
            return False
        try:
            ghost: RobotFrame | None = robot_frame(self.robot.geometry, ref)
        except KinematicsError:
            ghost = None
        with self._lock, server.atomic():
            self._apply(frame, ghost, sliders)
        server.flush()  # even frame spacing instead of viser's 1/60 s window
        self._last_key = key
        self.frames += 1
        return True

    def _apply(self, frame: RobotFrame, ghost: RobotFrame | None, sliders: Vector3 | tuple[float, ...]) -> None:
        handles = self._handles
        _pose_robot(frame, ghost, sliders, handles.platform, handles.sliders, handles.rods, handles.ghost,
                    handles.ghost_rods)
        if self._trail_enabled:
            self._extend_trail(frame.platform_position)

    def _extend_trail(self, origin: Array) -> None:
        last = self._trail_last
        if last is not None and np.linalg.norm(origin - last) < _TRAIL_STEP:
            return
        point = self._handles.trail[self._trail_next]
        point.position = origin
        point.visible = True
        self._trail_next = (self._trail_next + 1) % len(self._handles.trail)
        self._trail_last = origin.copy()

    def _run(self) -> None:
        period = 1.0 / self.rate
        failing = False
        while not self._stop.wait(period):
            try:
                self.update()
                if self._replay_source is not None:
                    self.update_replay()
                failing = False
            except Exception:  # the view must outlive a bad sample or source; the loop is unaffected
                if not failing:  # once per outage, not `rate` times a second
                    _log.exception("3D scene update failed (logged once until it recovers)")
                failing = True


def _pose_robot(frame: RobotFrame, ghost: RobotFrame | None, sliders: Any, platform: Any, slider_nodes: Any,
                rods: Any, ghost_platform: Any, ghost_rods: Any) -> None:
    """Put one drawn robot (the live one or the replay's) at ``frame``, its reference ghost at ``ghost``
    (hidden if None); ``sliders`` are the slider heights drawn [m] (a NaN one stays where it is)."""
    platform.position = frame.platform_position
    platform.wxyz = frame.platform_wxyz
    for i in range(3):
        height = float(sliders[i])
        if math.isfinite(height):
            slider_nodes[i].position = (float(frame.rod_bases[i, 0]), float(frame.rod_bases[i, 1]), height)
        rods[i].position = frame.rod_centres[i]
        rods[i].wxyz = frame.rod_wxyz[i]
    ghost_platform.visible = ghost is not None
    if ghost is not None:
        ghost_platform.position = ghost.platform_position
        ghost_platform.wxyz = ghost.platform_wxyz
    for i, rod in enumerate(ghost_rods):
        rod.visible = ghost is not None
        if ghost is not None:
            rod.position = ghost.rod_centres[i]
            rod.wxyz = ghost.rod_wxyz[i]
