"""The live 3D view of the arm in a browser: its state and its scene, with no ROS.

:class:`ViewState` holds what the view's follower (``apps/view.py``, the rclpy side) hears
from the stack, under a lock; :class:`ArmView` serves the page with viser (its built web
client ships inside the wheel: nothing is fetched at run time) and draws the latest state
at a fixed rate, so that 200 Hz of ``tendon_states`` cost the browser nothing.  It sends
only what a person could see change: geometry that moved by at least
``ArmView.tolerance_m`` (1 mm, a third of a pixel from the initial camera) and the panel's
text at most ``panel_rate`` times a second, so that an arm at rest, with its sensors'
noise, costs the browser no frames at all (a software-WebGL browser on a loaded machine
otherwise spends its time redrawing sub-pixel noise).

What it shows (docs/ros.md, "The live view"): the TF frames (the mount's parent, the base,
each section's end, the tip), the model's backbone (the fk node's ``backbone``), the
measured markers and the measured tip (motion capture), the tip's trail, the planned path
and the requested one, each tendon's tension against its limit, the last plan's status
and the driver's state (faults, link losses).  Everything is placed through the TF tree:
what the stack publishes in ``tendon_arm_base`` is drawn where the mount puts the base.
"""

from __future__ import annotations

import contextlib
import html
import io
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from tendon_arm_ros import interfaces as api
from tendon_arm_ros.model.frames import quaternion_to_rotation
from tendon_arm_ros.model.kinematics import rotation_to_quaternion

#: RGB of each thing drawn (the legend in the page says which is which).
COLOURS: dict[str, tuple[int, int, int]] = {
    "backbone": (255, 110, 0),      # the model's backbone (fk node)
    "measured": (0, 120, 255),      # measured markers and the line through them
    "measured_tip": (0, 60, 200),
    "trail": (20, 170, 60),         # the tip's trail (fk node tip_pose)
    "planned": (150, 40, 200),      # the ik node's planned (achieved) tip path
    "requested": (110, 110, 110),   # the requested waypoints
}

#: Driver status levels, as diagnostic_msgs/DiagnosticStatus numbers them.
OK, WARN, ERROR, STALE = 0, 1, 2, 3


@dataclass(frozen=True)
class Transform:
    """One TF edge: ``translation`` (m) and ``quaternion`` (x, y, z, w) of a child frame in
    ``parent``."""

    parent: str
    translation: np.ndarray
    quaternion: np.ndarray


def root_poses(transforms: Mapping[str, Transform], frame: str = api.FRAME_ID
               ) -> tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """The root of ``frame``'s tree and the pose (position, rotation matrix) in that root
    of every frame whose chain reaches it, as a tf2 lookup composes them."""
    root = frame
    seen = {root}
    while root in transforms and transforms[root].parent not in seen:
        root = transforms[root].parent
        seen.add(root)
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {root: (np.zeros(3), np.eye(3))}

    def pose(name: str, depth: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
        if name in poses:
            return poses[name]
        edge = transforms.get(name)
        if edge is None or depth > 64:  # unknown parent, or a loop
            return None
        up = pose(edge.parent, depth + 1)
        if up is None:
            return None
        p, R = up
        out = (p + R @ edge.translation, R @ quaternion_to_rotation(edge.quaternion))
        poses[name] = out
        return out

    for name in transforms:
        pose(name)
    return root, poses


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """(N, 3) points as the (N - 1, 2, 3) segments of a polyline (viser draws segments)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < 2:
        return np.zeros((0, 2, 3))
    return np.stack([p[:-1], p[1:]], axis=1)


def tension_colour(fraction: float) -> str:
    """The bar colour of a tension at ``fraction`` of its limit."""
    if not np.isfinite(fraction) or fraction >= 0.95:
        return "red"
    return "orange" if fraction >= 0.8 else "green"


@dataclass
class ViewState:
    """The latest of everything the view shows, written by the follower's callbacks and
    read by the drawing thread (every setter takes the lock and bumps ``version``)."""

    tension_limit: float = 300.0
    trail_length: int = 600
    trail_step_m: float = 0.002          # a trail point every 2 mm of tip motion
    joint_names: tuple[str, ...] = api.JOINT_NAMES
    transforms: dict[str, Transform] = field(default_factory=dict)
    backbone: np.ndarray | None = None    # (N, 3) in tendon_arm_base (the model's)
    markers: np.ndarray | None = None     # (K, 3) measured markers, tendon_arm_base
    measured_tip: np.ndarray | None = None
    trail: deque = field(default_factory=deque)
    planned: np.ndarray | None = None
    requested: np.ndarray | None = None
    tensions: np.ndarray | None = None    # (9,) N, in joint_names order
    plan: tuple[int, str] | None = None   # (code, text)
    driver: tuple[int, str] | None = None  # (level, text)
    link_losses: int | None = None
    updated: dict[str, float] = field(default_factory=dict)  # what -> time.monotonic()
    version: int = 0

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self.trail = deque(maxlen=self.trail_length)

    def _set(self, what: str, **values: object) -> None:
        with self._lock:
            for k, v in values.items():
                setattr(self, k, v)
            self.updated[what] = time.monotonic()
            self.version += 1

    def set_transforms(self, transforms: Mapping[str, Transform]) -> None:
        """Add or replace TF edges (child frame -> Transform)."""
        with self._lock:
            self.transforms = {**self.transforms, **transforms}
            self.updated["tf"] = time.monotonic()
            self.version += 1

    def set_backbone(self, points: np.ndarray) -> None:
        self._set("backbone", backbone=np.asarray(points, dtype=float).reshape(-1, 3))

    def set_markers(self, points: np.ndarray) -> None:
        self._set("markers", markers=np.asarray(points, dtype=float).reshape(-1, 3))

    def set_measured_tip(self, point: np.ndarray) -> None:
        self._set("measured_tip", measured_tip=np.asarray(point, dtype=float).reshape(3))

    def add_tip(self, point: np.ndarray) -> None:
        """The model's tip (fk node); kept in the trail every ``trail_step_m`` of motion."""
        p = np.asarray(point, dtype=float).reshape(3)
        with self._lock:
            if not self.trail or np.linalg.norm(p - self.trail[-1]) >= self.trail_step_m:
                self.trail.append(p)
                self.updated["trail"] = time.monotonic()
                self.version += 1

    def set_planned(self, points: np.ndarray) -> None:
        self._set("planned", planned=np.asarray(points, dtype=float).reshape(-1, 3))

    def set_requested(self, points: np.ndarray) -> None:
        self._set("requested", requested=np.asarray(points, dtype=float).reshape(-1, 3))

    def set_tensions(self, names: Sequence[str], values: Sequence[float]) -> None:
        """Tensions by joint name (any order); joints not named keep their last value."""
        with self._lock:
            t = np.full(len(self.joint_names), np.nan) if self.tensions is None \
                else self.tensions.copy()
            for n, v in zip(names, values, strict=False):
                if n in self.joint_names:
                    t[self.joint_names.index(n)] = float(v)
            self.tensions = t
            self.updated["tensions"] = time.monotonic()
            self.version += 1

    def set_plan(self, code: int, text: str) -> None:
        self._set("plan", plan=(int(code), text))

    def set_driver(self, level: int, text: str, link_losses: int | None = None) -> None:
        self._set("driver", driver=(int(level), text),
                  link_losses=self.link_losses if link_losses is None else link_losses)

    def snapshot(self) -> dict[str, object]:
        """A consistent copy of every field, for one drawing."""
        with self._lock:
            return {"transforms": dict(self.transforms), "backbone": self.backbone,
                    "markers": self.markers, "measured_tip": self.measured_tip,
                    "trail": np.array(self.trail).reshape(-1, 3), "planned": self.planned,
                    "requested": self.requested,
                    "tensions": None if self.tensions is None else self.tensions.copy(),
                    "plan": self.plan, "driver": self.driver,
                    "link_losses": self.link_losses, "updated": dict(self.updated),
                    "version": self.version}


def _wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    x, y, z, w = rotation_to_quaternion(R)
    return (float(w), float(x), float(y), float(z))


_FRAME_LABELS = {api.FRAME_ID: "base", api.TIP_FRAME: "tip",
                 **{f: f"section {i} end" for i, f in enumerate(api.SECTION_FRAMES, 1)}}


class ArmView:
    """The page: a viser server on ``host``:``port`` (0 = any free port) drawing
    ``state`` ``rate`` times a second in a thread of its own, until :meth:`close`."""

    def __init__(self, state: ViewState, *, host: str = "127.0.0.1", port: int = 8080,
                 rate: float = 15.0, panel_rate: float = 2.0, tolerance_m: float = 1e-3,
                 title: str = "tendon arm: live view") -> None:
        import viser

        if not rate > 0 or not panel_rate > 0:
            raise ValueError(f"the view's drawing rates must be > 0 Hz, got {rate}, "
                             f"{panel_rate}")
        if not tolerance_m >= 0:
            raise ValueError(f"the view's tolerance must be >= 0 m, got {tolerance_m}")
        self.state = state
        self.period = 1.0 / rate
        self.panel_period = 1.0 / panel_rate
        self.tolerance_m = float(tolerance_m)
        self._sent: dict[str, np.ndarray] = {}  # what -> the values last sent
        self._panel_at = -np.inf
        self._panel_version = -1
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: we print the URL
            self.server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
        self.host = host
        self.port = self.server.get_port()
        self._drawn_version = -1
        self._frames: dict[str, object] = {}
        self._labels: dict[str, tuple[object, bool]] = {}  # name -> (label, of the root)
        self._build()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="view drawing", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}/"

    # ------------------------------------------------------------------ set-up
    def _build(self) -> None:
        s = self.server
        s.gui.configure_theme(control_width="medium", show_share_button=False,
                              show_logo=False)
        s.gui.main_panel.dock_right()  # the panel beside the scene, not over it
        # from above the mount, slightly to the side: the hanging arm fills the picture
        s.initial_camera.position = (1.3, -1.6, 0.05)
        s.initial_camera.look_at = (0.1, 0.0, -0.72)
        s.initial_camera.fov = float(np.radians(52.0))
        s.initial_camera.up = (0.0, 0.0, 1.0)
        scene = s.scene
        scene.set_up_direction("+z")
        scene.add_grid("/root_grid", width=2.0, height=2.0, cell_size=0.25, section_size=1.0)
        # the base and everything the stack publishes in tendon_arm_base hang from /arm,
        # placed where TF puts the base in the root frame
        self.arm = scene.add_frame("/arm", show_axes=False)
        thick = {"thickness": 4.0, "thickness_units": "screen"}
        empty = np.zeros((0, 2, 3))
        self.backbone = scene.add_line_segments("/arm/backbone", empty, COLOURS["backbone"],
                                                thickness=7.0, thickness_units="screen")
        self.measured_line = scene.add_line_segments("/arm/measured_line", empty,
                                                     COLOURS["measured"], **thick)
        self.markers = scene.add_point_cloud("/arm/markers", np.zeros((0, 3)),
                                             COLOURS["measured"], point_size=0.028,
                                             point_shape="circle")
        self.measured_tip = scene.add_icosphere("/arm/measured_tip", radius=0.022,
                                                color=COLOURS["measured_tip"], visible=False)
        self.trail = scene.add_line_segments("/arm/trail", empty, COLOURS["trail"], **thick)
        self.planned = scene.add_line_segments("/arm/planned", empty, COLOURS["planned"],
                                               thickness=3.0, thickness_units="screen")
        self.requested = scene.add_point_cloud("/arm/requested", np.zeros((0, 3)),
                                               COLOURS["requested"], point_size=0.012,
                                               point_shape="circle")
        gui = s.gui

        def swatch(name: str, text: str) -> str:
            r, g, b = COLOURS[name]
            return (f"<span style='display:inline-block;width:1.6em;height:0.55em;"
                    f"background:rgb({r},{g},{b});margin-right:0.4em'></span>{text}")

        self.status = gui.add_html(self._status_html(None, None, None))
        self.legend = gui.add_html(
            "<div style='font-size:0.8em;line-height:1.5em'>"
            + "<br>".join([swatch("backbone", "backbone (model, fk_node)"),
                           swatch("measured", "measured markers (motion capture)"),
                           swatch("trail", "tip trail (fk_node tip_pose)"),
                           swatch("planned", "planned path (ik_node)"),
                           swatch("requested", "requested waypoints")])
            + "<br>frames: TF (/tf, /tf_static), x red, y green, z blue</div>")
        self.tension_rows = []
        limit = self.state.tension_limit
        with gui.add_folder(f"tensions (limit {limit:g} N)"):
            gui.add_html("<div style='font-size:0.75em;color:gray'>bars: green below 80 %, "
                         "orange below 95 %, red from 95 % of the limit</div>")
            for name in self.state.joint_names:
                label = gui.add_html(self._tension_html(name, float("nan")))
                bar = gui.add_progress_bar(0.0, color="green")
                self.tension_rows.append((name, label, bar))

    @staticmethod
    def _status_html(plan: tuple[int, str] | None, driver: tuple[int, str] | None,
                     link_losses: int | None) -> str:
        def line(title: str, colour: str, text: str) -> str:
            return (f"<div style='font-size:0.85em'><b>{title}</b> "
                    f"<span style='color:{colour}'>{html.escape(text)}</span></div>")

        if plan is None:
            plan_line = line("plan", "gray", "none yet")
        else:
            code, text = plan
            colour = "green" if code == 0 else ("darkorange" if code > 0 else "red")
            plan_line = line("plan", colour, text)
        if driver is None:
            driver_line = line("driver", "gray", "no /diagnostics yet")
        else:
            level, text = driver
            colour = {OK: "green", WARN: "darkorange"}.get(level, "red")
            driver_line = line("driver", colour, text)
        losses = "" if link_losses is None else line(
            "link losses", "red" if link_losses else "green", str(link_losses))
        return plan_line + driver_line + losses

    @staticmethod
    def _tension_html(name: str, value: float) -> str:
        text = "—" if not np.isfinite(value) else f"{value:6.1f} N"
        return (f"<div style='font-size:0.8em;display:flex;justify-content:space-between'>"
                f"<span>{name}</span><span>{text}</span></div>")

    # ------------------------------------------------------------------ drawing
    def _loop(self) -> None:
        while not self._stop.wait(self.period):
            try:
                self.draw()
            except Exception:  # a client that went away mid-update; the next draw retries
                if self._stop.is_set():
                    break

    def draw(self, now: float | None = None) -> None:
        """Push what visibly changed since the last drawing to the browser(s)."""
        snap = self.state.snapshot()
        version = int(snap["version"])
        now = time.monotonic() if now is None else now
        # the panel once per panel period, and the last state also once nothing comes
        panel = version != self._panel_version and now - self._panel_at >= self.panel_period
        if version == self._drawn_version and not panel:
            return
        with self.server.atomic():
            if version != self._drawn_version:
                self._draw_frames(snap["transforms"])
                self._draw_geometry(snap)
                self._drawn_version = version
            if panel:
                self._draw_gui(snap)
                self._panel_at, self._panel_version = now, version

    def _moved(self, what: str, values: np.ndarray, tolerance: float | None = None) -> bool:
        """Whether ``values`` differ visibly from what was last sent as ``what`` (a new
        shape, or an element by ``tolerance``, default ``tolerance_m``); if so they are
        recorded as sent."""
        values = np.asarray(values, dtype=float)
        last = self._sent.get(what)
        tol = self.tolerance_m if tolerance is None else tolerance
        if last is not None and last.shape == values.shape and (
                values.size == 0 or np.max(np.abs(values - last)) < tol):
            return False
        self._sent[what] = values.copy()
        return True

    def _draw_frames(self, transforms: Mapping[str, Transform]) -> None:
        root, poses = root_poses(transforms)
        scene = self.server.scene
        for name, (p, R) in poses.items():
            big = name == root
            handle = self._frames.get(name)
            if handle is None:
                handle = scene.add_frame(f"/frames/{len(self._frames)}", axes_length=0.2 if big
                                         else 0.12, axes_radius=0.007 if big else 0.006,
                                         origin_radius=0.014)
                self._frames[name] = handle
            label = self._labels.get(name)
            if label is None or label[1] != big:
                # the root above its origin, the others beside theirs (a mount at the
                # identity puts the base on the root).  The base is the root until the
                # mount's /tf_static arrives: its label moves when the mount's parent
                # takes over, or the two would be drawn over each other
                if label is not None:
                    label[0].remove()
                    handle.axes_length = 0.2 if big else 0.12
                    handle.axes_radius = 0.007 if big else 0.006
                path = f"{handle.name}/label"
                self._labels[name] = (scene.add_label(
                    path, _FRAME_LABELS.get(name, name),
                    position=(0.0, 0.0, 0.12) if big else
                    (0.0, 0.0, -0.07) if name == api.TIP_FRAME else (0.03, 0.0, 0.0),
                    font_screen_scale=0.7), big)
            # a frame's axes are 0.2 m: 1 mm at their ends is 5 mrad
            if self._moved(f"frame {name}", np.concatenate([p, 0.2 * R.ravel()])):
                handle.position = tuple(float(v) for v in p)
                handle.wxyz = _wxyz(R)
        base = poses.get(api.FRAME_ID)
        if base is not None and self._moved("arm", np.concatenate([base[0], base[1].ravel()])):
            self.arm.position = tuple(float(v) for v in base[0])
            self.arm.wxyz = _wxyz(base[1])

    def _draw_geometry(self, snap: Mapping[str, object]) -> None:
        backbone = snap["backbone"]
        if backbone is not None and self._moved("backbone", backbone):
            self.backbone.points = polyline_segments(backbone)
        markers = snap["markers"]
        if markers is not None and self._moved("markers", markers):
            self.markers.points = markers  # one colour for all (viser broadcasts it)
            # the measured backbone: from the base through the markers
            self.measured_line.points = polyline_segments(np.vstack([np.zeros(3), markers]))
        tip = snap["measured_tip"]
        if tip is not None and self._moved("measured_tip", tip):
            self.measured_tip.position = tuple(float(v) for v in tip)
            self.measured_tip.visible = True
        if self._moved("trail", snap["trail"]):
            self.trail.points = polyline_segments(snap["trail"])
        if snap["planned"] is not None and self._moved("planned", snap["planned"]):
            self.planned.points = polyline_segments(snap["planned"])
        requested = snap["requested"]
        if requested is not None and self._moved("requested", requested):
            self.requested.points = requested

    def _draw_gui(self, snap: Mapping[str, object]) -> None:
        self.status.content = self._status_html(snap["plan"], snap["driver"],
                                                snap["link_losses"])
        tensions = snap["tensions"]
        if tensions is None:
            return
        limit = self.state.tension_limit
        for (name, label, bar), value in zip(self.tension_rows, tensions, strict=True):
            label.content = self._tension_html(name, float(value))
            fraction = float(value) / limit if np.isfinite(value) else float("nan")
            bar.value = float(np.clip(100.0 * fraction, 0.0, 100.0)) if np.isfinite(
                fraction) else 0.0
            bar.color = tension_colour(fraction)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
