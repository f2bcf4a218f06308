"""The live 3D viewer: a viser server that draws the simulation service's snapshots.

Owns :class:`ViserViewer`: its viser server (own port, own thread), the scene (one batched node per
kind of object), the operator panel, and a daemon push thread.  It only *reads* snapshots
(``service.snapshot()``) and *sends commands* through the service (the same path as the REST API,
``source="viewer"``); it never touches the simulated world.

    viewer = ViserViewer(service, host="127.0.0.1", port=8080, token=None)
    viewer.start()            # viser server + push thread; viewer.port is the real port
    viewer.stats()            # {"push_rate_hz", "last_push_ms", "mean_push_ms", "mode", ...}
    viewer.stop()

Scene: z up, ground plane z = 0, 1 scene unit = 1 length unit.  Aircraft are one batched mesh
(a delta-wing arrow oriented by heading, coloured by priority class, magenta in loss of separation);
obstacles one batched cylinder node; targets, trails, LoS rings and the selection (its ring, its
sensing ring and lines to its close threat set) one line-segments node each; the Phi heat map of the
selected aircraft an image on the ground plane.  Colours for meshes and lines are given in linear
RGB (viser's convention), so the palette of viewer_scene is what appears on screen.  Above
``MESH_LIMIT`` aircraft the viewer degrades: aircraft become a point cloud, trails are dropped and
the push rate is lowered.  A push is skipped when ``service.version`` did not change.

Operator access: without a token every client may use the controls that change the world (scenario
load, clock, speed, class, emergency), shared by all clients as before.  With a token those controls
are built per client (viser's client-scoped GUI, nested in the shared folders), hidden until that
client types the token into its own "Operator token" field, and every such command checks the
client's authorisation again on the server (a hidden control is only a hint).  Read-only clients
still see the scene, the metrics and the selected aircraft's detail.

Read-only mode (``read_only=True``, used by the replay of a recorded run, :mod:`server.replay`):
no control that changes anything is built for anyone (no operator token field, no Phi heat map:
there is no world to ask), :meth:`ViserViewer.may_operate` is always False and the command methods
refuse.  The source then only needs ``version``, ``snapshot()`` and ``aircraft_detail()``.  A
subclass adds its own panel through :meth:`ViserViewer._build_source_panel` and its own status
lines through :meth:`ViserViewer._status_text` / :meth:`ViserViewer._metrics_text`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Any, Callable

import numpy as np

from .security import token_matches
from .viewer_scene import (BOUNDARY_COLOR, LOS_COLOR, OBSTACLE_COLOR, OBSTACLE_MODES, SELECT_COLOR, SENSING_COLOR,
                           THREAT_COLOR, aircraft_mesh, circle_segments, class_colors, cylinder_mesh,
                           display_size, heading_quaternions, legend_html, mesh_colors, phi_rgb, star_segments,
                           trail_segments)

log = logging.getLogger(__name__)

SPEED_CHOICES = ("0.1", "0.25", "0.5", "1", "2", "5", "10", "50", "max")
NO_SELECTION = "(none)"
OPERATOR_CONTROLS = ("scenario", "load", "clock", "speed", "priority", "apply", "emergency")
READ_ONLY_TEXT = "**Read-only view.** Enter the operator token to load scenarios, drive the clock or change classes."
OPERATOR_TEXT = "**Operator:** the controls are enabled for this browser tab."
DROPDOWN_LIMIT = 500          # callsign dropdown only for worlds up to this size (else: type it)


def _fmt(value: Any, digits: int = 3, unit: str = "") -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "–" if value is None else str(value)
    if math.isnan(v):
        return "–"
    if math.isinf(v):
        return "∞" if v > 0 else "-∞"
    text = f"{v:.{digits}g}" if abs(v) < 10 ** digits else f"{v:.0f}"
    return f"{text} {unit}".strip()


def _rgb(color) -> tuple[int, int, int]:
    """A palette colour for viser's meshes and lines, which take linear RGB (see mesh_colors)."""
    return tuple(int(v) for v in mesh_colors(color))


def _sim_speed(snap) -> float | None:
    """The real-time factor of a snapshot (None = as fast as possible).  ``speed`` is the per-aircraft
    array; the clock's factor may be published as ``sim_speed`` / ``speed_factor`` or a scalar ``speed``."""
    for name in ("sim_speed", "speed_factor", "time_scale"):
        if hasattr(snap, name):
            value = getattr(snap, name)
            break
    else:
        value = getattr(snap, "speed", None)
        if value is not None and np.ndim(value) != 0:
            return 1.0
    if value is None or value == "max":
        return None
    value = float(value)
    return None if math.isinf(value) or value <= 0 else value


def _error_text(error: BaseException) -> str:
    if isinstance(error, KeyError):
        name = error.args[0] if error.args else ""
        return f"unknown callsign {name}" if isinstance(name, str) and " " not in name else str(name)
    return str(error) or error.__class__.__name__


class ViserViewer:
    """Live viser view of a simulation service (see the module docstring)."""

    MESH_LIMIT = 2000          # above this many aircraft: point cloud, no trails, lower rate
    TRAIL_SAMPLES = 20
    PANEL_TITLE = "Simulation"  # the first folder of the panel

    def __init__(self, service: Any, host: str = "127.0.0.1", port: int = 8080, *, rate_hz: float = 20.0,
                 degraded_rate_hz: float = 5.0, panel_hz: float = 2.0, field_hz: float = 1.0,
                 field_size: int = 96, label: str = "NF-ATC viewer", token: str | None = None,
                 read_only: bool = False):
        self.service = service
        self.token = token                      # None: every client may operate
        self.read_only = bool(read_only)        # True: nobody may operate (a replay: there is no world)
        self.host = host
        self.requested_port = port
        self.rate_hz = float(rate_hz)
        self.degraded_rate_hz = float(degraded_rate_hz)
        self.panel_period = 1.0 / panel_hz
        self.field_period = 1.0 / field_hz
        self.field_size = int(field_size)
        self.label = label
        self.server = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._lock = threading.RLock()          # viewer state shared with GUI callbacks
        self._push_lock = threading.RLock()     # scene mutations: one at a time (thread, callbacks, tests)
        # statistics
        self.pushes = 0
        self.skipped = 0
        self.errors = 0
        self.last_push_ms = 0.0
        self.mean_push_ms = 0.0
        self.last_error: str | None = None
        self._push_times: deque[float] = deque(maxlen=256)
        # scene state
        self.mode: str | None = None            # "mesh" | "points"
        self._last_version: int | None = None
        self._dirty = True
        self._static_key: tuple | None = None
        self._sector_radius = 1.0
        self._aircraft = None
        self._aircraft_n = -1
        self._aircraft_rows = np.zeros(0, dtype=np.int64)
        self.shown_callsigns = np.zeros(0, dtype=object)    # callsign of each aircraft instance
        self.aircraft_colors = np.zeros((0, 3), dtype=np.uint8)
        self._last_colors: np.ndarray | None = None
        self._last_scales: np.ndarray | None = None
        self._obstacles = None
        self._obstacle_key: tuple | None = None
        self._obstacle_callsigns = np.zeros(0, dtype=object)
        self._targets = None
        self._target_key: tuple | None = None
        self._trails = None
        self._trail_hist: np.ndarray | None = None
        self._trail_valid: np.ndarray | None = None
        self._trail_cs: np.ndarray | None = None
        self._trail_last_t = -math.inf
        self._trail_dt = 1.0
        self._pushes_since_trail = 0
        self._alerts = None
        self._selection = None
        self._label = None
        self._field = None
        # selection and panel
        self.selected: str | None = None
        self.field_on = False
        self._last_panel = 0.0
        self._last_field = 0.0
        self._gui: dict[str, Any] = {}
        self._folders: dict[str, Any] = {}
        self._client_controls: dict[int, dict[str, Any]] = {}      # client id -> its own controls (token mode)
        self._operators: set[int] = set()                           # client ids that entered the token
        self._client_gui_lock = threading.Lock()                    # one client's controls built at a time
        self._dropdown_callsigns: tuple[str, ...] = ()
        self._panel_cache: dict[str, str] = {}
        self._snap = None
        self._symbol = 1.0
        self._rows = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int | None:
        """The port the viser server really listens on (viser may take the next free one)."""
        return None if self.server is None else int(self.server.get_port())

    @property
    def push_rate_hz(self) -> float:
        """Measured pushes per second over the last ~2 s (0 when idle)."""
        now = time.perf_counter()
        times = [t for t in self._push_times if now - t <= 2.0]
        if len(times) < 2:
            return 0.0
        span = max(times[-1] - times[0], 1e-9)
        if now - times[-1] > 1.0:
            return 0.0
        return (len(times) - 1) / span

    def stats(self) -> dict[str, Any]:
        return {"push_rate_hz": round(self.push_rate_hz, 2), "last_push_ms": round(self.last_push_ms, 3),
                "mean_push_ms": round(self.mean_push_ms, 3), "pushes": self.pushes, "skipped": self.skipped,
                "errors": self.errors, "mode": self.mode, "aircraft": int(self.shown_callsigns.size),
                "clients": 0 if self.server is None else len(self.server.get_clients()),
                "port": self.port, "last_error": self.last_error}

    def start(self) -> "ViserViewer":
        import viser

        if self.server is not None:
            return self
        self.server = viser.ViserServer(host=self.host, port=self.requested_port, label=self.label, verbose=False)
        scene = self.server.scene
        scene.set_up_direction("+z")
        # even, reflection-free lighting: a class colour must read the same anywhere on screen
        scene.configure_environment_map(None, environment_intensity=0.0)
        scene.configure_default_lights(False, cast_shadow=False)
        scene.add_light_ambient("/light/ambient", intensity=math.pi)   # x albedo/pi = the palette
        self._build_gui()
        self._stop.clear()
        try:
            self.push(force=True)
        except Exception as error:     # a broken first snapshot must not stop the server from starting
            self._record_error(error)
        self._thread = threading.Thread(target=self._run, name="viser-push", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self.server is not None:
            try:
                self.server.stop()
            finally:
                self.server = None

    def __enter__(self) -> "ViserViewer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ push loop
    def _run(self) -> None:
        while not self._stop.is_set():
            started = time.perf_counter()
            try:
                self.push()
            except Exception as error:     # never let the thread die
                self._record_error(error)
            now = time.perf_counter()
            try:
                if now - self._last_panel >= self.panel_period:
                    self._last_panel = now
                    self.refresh_panel()
                if self.field_on and now - self._last_field >= self.field_period:
                    self._last_field = now
                    self.refresh_field()
            except Exception as error:
                self._record_error(error)
            # steady rate (the push's own cost included); a GUI command wakes the loop early
            period = 1.0 / (self.degraded_rate_hz if self.mode == "points" else self.rate_hz)
            self._wake.wait(timeout=max(0.0, started + period - time.perf_counter()))
            self._wake.clear()

    def _record_error(self, error: BaseException) -> None:
        self.errors += 1
        text = f"{error.__class__.__name__}: {error}"
        if text != self.last_error:
            log.exception("viewer: %s", text)
        self.last_error = text

    def push(self, force: bool = False) -> bool:
        """Draw the latest snapshot; returns False (skipped) when nothing changed since the last push."""
        if self.server is None:
            return False
        with self._push_lock:
            version = self.service.version
            with self._lock:
                dirty = self._dirty
                self._dirty = False
            if not force and not dirty and version == self._last_version:
                self.skipped += 1
                return False
            snap = self.service.snapshot()
            t0 = time.perf_counter()
            self._rows = self._split(snap)          # (aircraft rows, obstacle rows) of this snapshot
            with self.server.atomic():
                self._update_static(snap)
                self._update_aircraft(snap)
                self._update_obstacles(snap)
                self._update_targets(snap)
                self._update_trails(snap)
                self._update_alerts(snap)
                self._update_selection(snap)
            cost = (time.perf_counter() - t0) * 1000.0
            self._last_version = version
            self.last_push_ms = cost
            self.mean_push_ms = cost if self.pushes == 0 else 0.9 * self.mean_push_ms + 0.1 * cost
            self.pushes += 1
            self._push_times.append(time.perf_counter())
            self._snap = snap
            return True

    def request_redraw(self) -> None:
        with self._lock:
            self._dirty = True
        self._wake.set()

    def reset_trails(self) -> None:
        """Forget the trail history (the clock jumped: a seek in a replay), so no trail joins the
        positions before and after the jump."""
        with self._push_lock:
            self._trail_hist = self._trail_valid = self._trail_cs = None
            self._trail_last_t = -math.inf
            if self._trails is not None:
                self._trails.visible = False

    # ------------------------------------------------------------------ scene parts
    def _update_static(self, snap) -> None:
        R = float(snap.sector_radius)
        key = (snap.scenario, R, float(snap.sensing_radius))
        if key == self._static_key:
            return
        first = self._static_key is None
        self._static_key = key
        self._sector_radius = R
        scene = self.server.scene
        scene.add_grid("/ground", width=2.2 * R, height=2.2 * R, plane="xy", cell_size=R / 10,
                       section_size=R / 2, cell_color=(38, 48, 60), section_color=(58, 72, 90),
                       plane_color=(14, 19, 26), plane_opacity=1.0, fade_distance=12 * R,
                       infinite_grid=False, shadow_opacity=0.0, position=(0.0, 0.0, -0.002 * R))
        scene.add_line_segments("/boundary", circle_segments(np.zeros(2), R, 180, z=0.004 * R),
                                _rgb(BOUNDARY_COLOR), thickness=0.004 * R)
        # looking down at ~50 degrees from the south; aimed a little right of the centre so the
        # sector sits clear of the control panel (which floats over the right of the canvas)
        look_at, position = (0.22 * R, -0.05 * R, 0.0), (0.22 * R, -1.1 * R, 1.4 * R)
        camera = self.server.initial_camera
        camera.up = (0.0, 0.0, 1.0)
        camera.position = position
        camera.look_at = look_at
        camera.near = 0.005 * R
        camera.far = 30.0 * R
        if not first:           # a new scenario: move the connected clients' cameras too
            for client in self.server.get_clients().values():
                try:
                    client.camera.position = position     # position first: it moves the camera rigidly
                    client.camera.look_at = look_at
                except Exception:
                    pass
        # everything drawn from the old scenario goes
        for name in ("_aircraft", "_obstacles", "_targets", "_trails", "_alerts", "_selection", "_label", "_field"):
            handle = getattr(self, name)
            if handle is not None:
                try:
                    handle.remove()
                except Exception:
                    pass
                setattr(self, name, None)
        self.mode = None
        self._aircraft_n = -1
        self._obstacle_key = None
        self._target_key = None
        self._trail_hist = self._trail_valid = self._trail_cs = None
        self._trail_last_t = -math.inf
        self._last_colors = self._last_scales = None
        speed = np.abs(np.atleast_1d(np.asarray(snap.speed, dtype=float)))
        if str(getattr(snap, "speed_unit", "")) == "kt":       # display knots -> nm per second
            speed = speed / 3600.0
        moving = speed[np.isfinite(speed) & (speed > 0)]
        size = float(np.median(display_size(snap.radius, R))) if len(snap.radius) else 0.02 * R
        typical = float(np.median(moving)) if moving.size else 0.0
        self._trail_dt = max(float(snap.dt), 0.8 * size / typical) if typical > 0 else 20 * float(snap.dt)
        self._symbol = size

    @staticmethod
    def _split(snap) -> tuple[np.ndarray, np.ndarray]:
        obstacle = np.isin(np.asarray(snap.mode, dtype=object), OBSTACLE_MODES)
        return np.flatnonzero(~obstacle), np.flatnonzero(obstacle)

    def _lines(self, attr: str, name: str, segments: np.ndarray, colors, thickness: float) -> None:
        """One line-segments node kept in ``self.<attr>``: updated in place when its shape allows
        (a new node costs far more than new points), re-created otherwise."""
        colors = np.asarray(colors, dtype=np.uint8)
        # pad to a power-of-two capacity with zero-length segments (on an existing vertex), so that a
        # changing count (LoS pairs, threats, trails) rarely changes the node's shape
        n = segments.shape[0]
        capacity = max(16, 1 << max(0, n - 1).bit_length())
        if n and capacity > n:
            pad = np.repeat(segments[:1, :1, :], 2, axis=1)
            segments = np.concatenate([segments, np.repeat(pad, capacity - n, axis=0)])
            if colors.ndim == 3:
                colors = np.concatenate([colors, np.repeat(colors[:1], capacity - n, axis=0)])
        handle = getattr(self, attr)
        if handle is not None and handle.points.shape == segments.shape and handle.colors.shape == colors.shape:
            handle.points = segments
            if not np.array_equal(handle.colors, colors):
                handle.colors = colors
            if not handle.visible:
                handle.visible = True
            return
        if handle is not None:
            handle.remove()
        setattr(self, attr, self.server.scene.add_line_segments(name, segments, colors, thickness=thickness,
                                                                thickness_units="screen"))

    def _update_aircraft(self, snap) -> None:
        rows = self._rows[0]
        self._aircraft_rows = rows
        n = rows.size
        mode = "points" if n > self.MESH_LIMIT else "mesh"
        R = self._sector_radius
        pos2 = np.asarray(snap.position, dtype=np.float64)[rows]
        scales = display_size(np.asarray(snap.radius)[rows], R)
        holding = np.asarray(snap.status, dtype=object)[rows] == "holding"
        colors = class_colors(np.asarray(snap.priority)[rows], np.asarray(snap.in_los, dtype=bool)[rows], holding)
        positions = np.empty((n, 3), dtype=np.float32)
        positions[:, :2] = pos2
        self.shown_callsigns = np.asarray(snap.callsign, dtype=object)[rows]
        self.aircraft_colors = colors          # the palette colour of each instance, as shown on screen
        scene = self.server.scene
        if mode != self.mode or n != self._aircraft_n:
            if self._aircraft is not None:
                self._aircraft.remove()
            if mode == "mesh":
                positions[:, 2] = 0.08 * scales
                vertices, faces = aircraft_mesh()
                self._aircraft = scene.add_batched_meshes_simple(
                    "/aircraft", vertices, faces, batched_wxyzs=heading_quaternions(np.asarray(snap.heading_rad)[rows]),
                    batched_positions=positions, batched_scales=scales, batched_colors=mesh_colors(colors), lod="off",
                    cast_shadow=False, receive_shadow=False, side="double")
                self._aircraft.on_click(self._on_aircraft_click)
            else:
                positions[:, 2] = 0.01 * R
                self._aircraft = scene.add_point_cloud(
                    "/aircraft", positions, colors, point_size=float(2.0 * np.median(scales)) if n else 1.0,
                    point_shape="circle", precision="float32", point_shading="flat")
            self.mode, self._aircraft_n = mode, n
            self._last_colors, self._last_scales = colors, scales
            return
        if mode == "mesh":
            positions[:, 2] = 0.08 * scales
            self._aircraft.batched_positions = positions
            self._aircraft.batched_wxyzs = heading_quaternions(np.asarray(snap.heading_rad)[rows])
            if self._last_scales is None or not np.array_equal(scales, self._last_scales):
                self._aircraft.batched_scales = scales
                self._last_scales = scales
            if self._last_colors is None or not np.array_equal(colors, self._last_colors):
                self._aircraft.batched_colors = mesh_colors(colors)
                self._last_colors = colors
        else:
            positions[:, 2] = 0.01 * R
            self._aircraft.points = positions
            if self._last_colors is None or not np.array_equal(colors, self._last_colors):
                self._aircraft.colors = colors
                self._last_colors = colors

    def _update_obstacles(self, snap) -> None:
        rows = self._rows[1]
        self._obstacle_callsigns = np.asarray(snap.callsign, dtype=object)[rows]
        R = self._sector_radius
        radius = np.asarray(snap.radius, dtype=np.float64)[rows]
        positions = np.zeros((rows.size, 3), dtype=np.float32)
        positions[:, :2] = np.asarray(snap.position, dtype=np.float64)[rows]
        key = (rows.size, radius.tobytes())
        if rows.size == 0:
            if self._obstacles is not None:
                self._obstacles.remove()
                self._obstacles = None
            self._obstacle_key = key
            return
        if key != self._obstacle_key or self._obstacles is None:
            if self._obstacles is not None:
                self._obstacles.remove()
            height = np.maximum(0.6 * radius, 0.01 * R)
            scales = np.column_stack([radius, radius, height]).astype(np.float32)
            vertices, faces = cylinder_mesh()
            self._obstacles = self.server.scene.add_batched_meshes_simple(
                "/obstacles", vertices, faces, batched_wxyzs=np.tile(np.float32([1, 0, 0, 0]), (rows.size, 1)),
                batched_positions=positions, batched_scales=scales, batched_colors=mesh_colors(OBSTACLE_COLOR), lod="off",
                cast_shadow=False, receive_shadow=False)
            self._obstacles.on_click(self._on_obstacle_click)
            self._obstacle_key = key
        else:
            self._obstacles.batched_positions = positions

    def _update_targets(self, snap) -> None:
        rows = self._rows[0]
        flying = np.isin(np.asarray(snap.mode, dtype=object)[rows], ("normal", "emergency"))
        flying &= np.isfinite(np.asarray(snap.target, dtype=np.float64)[rows]).all(axis=1)   # unknown fix: none
        rows = rows[flying]
        target = np.asarray(snap.target, dtype=np.float64)[rows]
        priority = np.asarray(snap.priority)[rows]
        key = (target.tobytes(), priority.tobytes())
        if key == self._target_key:
            return
        self._target_key = key
        if self._targets is not None:
            self._targets.remove()
            self._targets = None
        if rows.size == 0:
            return
        # a small "+" per target, in the dimmed class colour (distinct from the aircraft symbols)
        arm = 0.45 * self._symbol
        segments = np.zeros((rows.size, 2, 2, 3), dtype=np.float32)
        segments[:, 0, 0, :2] = target - [arm, 0.0]
        segments[:, 0, 1, :2] = target + [arm, 0.0]
        segments[:, 1, 0, :2] = target - [0.0, arm]
        segments[:, 1, 1, :2] = target + [0.0, arm]
        segments[..., 2] = 0.003 * self._sector_radius
        colors = mesh_colors((class_colors(priority).astype(np.float32) * 0.75).astype(np.uint8))
        colors = np.ascontiguousarray(np.broadcast_to(colors[:, None, None, :], (rows.size, 2, 2, 3)))
        self._targets = self.server.scene.add_line_segments(
            "/targets", segments.reshape(-1, 2, 3), colors.reshape(-1, 2, 3), thickness=1.5,
            thickness_units="screen")

    def _update_trails(self, snap) -> None:
        if self.mode != "mesh":
            if self._trails is not None:
                self._trails.remove()
                self._trails = None
            self._trail_hist = self._trail_valid = self._trail_cs = None
            return
        self._pushes_since_trail += 1
        t = float(snap.time)
        if t < self._trail_last_t:                     # the clock went back (reset)
            self._trail_hist = None
            self._trail_last_t = -math.inf
        if t - self._trail_last_t < self._trail_dt or self._pushes_since_trail < 3:
            return
        self._trail_last_t = t
        self._pushes_since_trail = 0
        cs = self.shown_callsigns
        pos = np.asarray(snap.position, dtype=np.float32)[self._aircraft_rows]
        K = self.TRAIL_SAMPLES
        if self._trail_hist is None:
            self._trail_hist = np.zeros((0, cs.size, 2), dtype=np.float32)
            self._trail_valid = np.zeros((0, cs.size), dtype=bool)
            self._trail_cs = cs
        elif not (cs is self._trail_cs or np.array_equal(cs, self._trail_cs)):
            # the row layout changed (exits / spawns): carry trails over by callsign
            old_index = {c: i for i, c in enumerate(self._trail_cs)}
            new_i = [i for i, c in enumerate(cs) if c in old_index]
            old_i = [old_index[cs[i]] for i in new_i]
            hist = np.zeros((self._trail_hist.shape[0], cs.size, 2), dtype=np.float32)
            valid = np.zeros((self._trail_hist.shape[0], cs.size), dtype=bool)
            hist[:, new_i] = self._trail_hist[:, old_i]
            valid[:, new_i] = self._trail_valid[:, old_i]
            self._trail_hist, self._trail_valid, self._trail_cs = hist, valid, cs
        self._trail_hist = np.concatenate([self._trail_hist, pos[None]], axis=0)[-K:]
        self._trail_valid = np.concatenate([self._trail_valid, np.ones((1, cs.size), dtype=bool)], axis=0)[-K:]
        segments = trail_segments(self._trail_hist, self._trail_valid, z=0.002 * self._sector_radius)
        if segments.shape[0] == 0:
            return
        self._lines("_trails", "/trails", segments, _rgb((110, 140, 170)), 1.2)

    def _update_alerts(self, snap) -> None:
        in_los = np.flatnonzero(np.asarray(snap.in_los, dtype=bool))
        if in_los.size == 0:
            if self._alerts is not None:
                self._alerts.visible = False
            return
        R = self._sector_radius
        pos = np.asarray(snap.position, dtype=np.float64)[in_los]
        ring = display_size(np.asarray(snap.radius)[in_los], R) * 1.6
        segments = circle_segments(pos, ring, 24, z=0.01 * R)
        self._lines("_alerts", "/alerts", segments, _rgb(LOS_COLOR), 2.5)

    def _update_selection(self, snap) -> None:
        with self._lock:
            callsign = self.selected
        row = None if callsign is None else snap.row(callsign)
        if row is None:
            for handle in (self._selection, self._label):
                if handle is not None:
                    handle.visible = False
            return
        R = self._sector_radius
        q = np.asarray(snap.position, dtype=np.float64)[row]
        size = float(display_size(np.asarray(snap.radius)[row:row + 1], R)[0])
        owner, other = np.asarray(snap.threat_owner), np.asarray(snap.threat_other)
        threats = other[owner == row] if owner.size else np.zeros(0, dtype=np.int64)
        parts = [circle_segments(q, 1.7 * size, 32, z=0.012 * R),
                 circle_segments(q, float(snap.sensing_radius), 96, z=0.006 * R),
                 star_segments(q, np.asarray(snap.position, dtype=np.float64)[threats], z=0.01 * R)]
        colors = [np.broadcast_to(mesh_colors(c), (p.shape[0], 2, 3))
                  for p, c in zip(parts, (SELECT_COLOR, SENSING_COLOR, THREAT_COLOR))]
        segments = np.concatenate(parts)
        color = np.ascontiguousarray(np.concatenate(colors))
        self._lines("_selection", "/selection", segments, color, 2.0)
        text = f"{callsign}  c{int(np.asarray(snap.priority)[row])}"
        position = (float(q[0]), float(q[1]), 0.05 * R)
        if self._label is None or self._label.text != text:
            if self._label is not None:
                self._label.remove()
            self._label = self.server.scene.add_label("/selection_label", text, position=position,
                                                      anchor="bottom-left", font_screen_scale=0.9)
        else:
            self._label.position = position
            self._label.visible = True

    # ------------------------------------------------------------------ heat map
    def refresh_field(self) -> None:
        with self._push_lock:
            self._refresh_field()

    def _refresh_field(self) -> None:
        with self._lock:
            callsign, on = self.selected, self.field_on
        if not on or callsign is None:
            if self._field is not None:
                self._field.visible = False
            return
        try:
            grid = self.service.field(callsign, size=self.field_size)
        except (KeyError, ValueError) as error:
            self._set_panel("field", f"Phi map: {_error_text(error)}")
            if self._field is not None:
                self._field.visible = False
            return
        xs, ys = np.asarray(grid["xs"], dtype=float), np.asarray(grid["ys"], dtype=float)
        phi = np.asarray(grid["phi"], dtype=float)
        if phi.ndim != 2 or xs.size < 2 or ys.size < 2:
            return
        dx, dy = (xs[-1] - xs[0]) / (xs.size - 1), (ys[-1] - ys[0]) / (ys.size - 1)
        if ys[0] > ys[-1]:
            phi = phi[::-1]
        if xs[0] > xs[-1]:
            phi = phi[:, ::-1]
        xs, ys = np.sort(xs), np.sort(ys)
        gx, gy = np.meshgrid(xs, ys)
        inside = np.hypot(gx, gy) <= self._sector_radius
        rgb = phi_rgb(phi, mask=inside, equalize=True)
        # transparent outside the sector (Phi is 1 there by definition: nothing to see)
        alpha = np.where(inside, 235, 0).astype(np.uint8)
        # rows in increasing y: viser lays image row 0 along the plane's -y edge (checked on screen)
        rgba = np.concatenate([rgb, alpha[..., None]], axis=2)
        width, height = abs(xs[-1] - xs[0]) + abs(dx), abs(ys[-1] - ys[0]) + abs(dy)
        center = (float(xs.mean()), float(ys.mean()), 0.001 * self._sector_radius)
        self._field = self.server.scene.add_image("/phi_field", rgba, width, height, format="png",
                                                  position=center, cast_shadow=False, receive_shadow=False)
        finite = phi[np.isfinite(phi)]
        self._set_panel("field", f"Phi map of **{callsign}** ({phi.shape[1]}×{phi.shape[0]}, coloured by rank: "
                                 f"dark = low): min {_fmt(finite.min() if finite.size else float('nan'))}, "
                                 f"median {_fmt(np.median(finite) if finite.size else float('nan'))}")

    # ------------------------------------------------------------------ selection (also used by tests)
    def select(self, callsign: str | None) -> None:
        callsign = None if callsign in (None, "", NO_SELECTION) else str(callsign)
        with self._lock:
            self.selected = callsign
            self._last_field = 0.0
        dropdown = self._gui.get("callsign")
        if dropdown is not None:
            value = callsign if callsign in dropdown.options else NO_SELECTION
            if dropdown.value != value:
                dropdown.value = value
        if callsign is not None:
            try:
                detail = self.service.aircraft_detail(callsign)
                for number in self._control_handles("priority"):
                    number.value = int(detail.get("priority", 1))
            except (KeyError, ValueError):
                pass
        self._last_panel = 0.0
        self.request_redraw()

    def select_instance(self, index: int | None) -> str | None:
        """Select the aircraft drawn as instance ``index`` of the batched mesh (a click)."""
        if index is None or not 0 <= int(index) < self.shown_callsigns.size:
            return None
        callsign = str(self.shown_callsigns[int(index)])
        self.select(callsign)
        return callsign

    def select_at(self, ray_origin, ray_direction) -> str | None:
        """Select the aircraft nearest to where a click ray meets the ground (within a few symbol
        sizes); used when the client reports a click on the aircraft node without an instance."""
        origin, direction = np.asarray(ray_origin, dtype=float), np.asarray(ray_direction, dtype=float)
        snap = self._snap
        if snap is None or abs(direction[2]) < 1e-9 or self._aircraft_rows.size == 0:
            return None
        t = -origin[2] / direction[2]
        if t <= 0:
            return None
        ground = origin[:2] + t * direction[:2]
        pos = np.asarray(snap.position, dtype=float)[self._aircraft_rows]
        distance = np.hypot(pos[:, 0] - ground[0], pos[:, 1] - ground[1])
        best = int(np.argmin(distance))
        if distance[best] > 3.0 * float(display_size(np.asarray(snap.radius)[self._aircraft_rows][best:best + 1],
                                                      self._sector_radius)[0]):
            return None
        return self.select_instance(best)

    def _on_aircraft_click(self, event) -> None:
        def pick():
            if event.instance_index is not None:
                return self.select_instance(event.instance_index)
            return self.select_at(event.ray_origin, event.ray_direction)
        self._guarded(event, "select", pick)

    def _on_obstacle_click(self, event) -> None:
        def pick():
            index = event.instance_index
            if index is not None and 0 <= index < self._obstacle_callsigns.size:
                self.select(str(self._obstacle_callsigns[index]))
        self._guarded(event, "select", pick)

    # ------------------------------------------------------------------ commands (through the service)
    def _refuse_if_read_only(self, what: str) -> None:
        if self.read_only:
            raise ValueError(f"{what}: this view is read-only (a recorded run is replayed; nothing can change)")

    def set_priority(self, priority: int, callsign: str | None = None) -> dict:
        self._refuse_if_read_only("set class")
        callsign = callsign or self.selected
        if callsign is None:
            raise ValueError("no aircraft selected")
        result = self.service.patch_aircraft(callsign, priority=int(priority), source="viewer")
        self.request_redraw()
        self._last_panel = 0.0
        return result

    def declare_emergency(self, callsign: str | None = None) -> dict:
        self._refuse_if_read_only("emergency")
        callsign = callsign or self.selected
        if callsign is None:
            raise ValueError("no aircraft selected")
        result = self.service.patch_aircraft(callsign, priority=0, mode="emergency", source="viewer")
        self.request_redraw()
        self._last_panel = 0.0
        return result

    def notify(self, title: str, body: str, client=None, error: bool = True) -> None:
        """A viser notification to one client (or every client) and the panel's message line."""
        self._set_panel("message", f"**{title}:** {body}" if body else "")
        if self.server is None:
            return
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                c.add_notification(title, body, auto_close_seconds=6.0, color="red" if error else "blue")
            except Exception:
                pass

    def _guarded(self, event, what: str, action: Callable[[], Any]) -> Any:
        """Run a GUI action; service errors become a notification, never an exception in viser's pool."""
        client = getattr(event, "client", None)
        try:
            result = action()
        except (KeyError, ValueError) as error:
            self.notify(f"{what} refused", _error_text(error), client)
            return None
        except Exception as error:          # noqa: BLE001 - reported, not raised
            self._record_error(error)
            self.notify(f"{what} failed", _error_text(error), client)
            return None
        self._set_panel("message", "")
        return result

    # ------------------------------------------------------------------ panel
    def _build_gui(self) -> None:
        gui = self.server.gui
        try:
            gui.configure_theme(dark_mode=True, show_share_button=False, control_width="medium",
                                brand_color=(60, 135, 255))
        except TypeError:
            gui.configure_theme(dark_mode=True)
        g = self._gui
        shared_controls = self.token is None and not self.read_only
        with self._lock:                        # a restarted viewer: the old clients are gone
            self._client_controls.clear()
            self._operators.clear()
        with gui.add_folder(self.PANEL_TITLE) as folder:
            self._folders["simulation"] = folder
            g["status"] = gui.add_markdown("…")
            g["metrics"] = gui.add_markdown("")
            self._build_source_panel(gui, g)
            if shared_controls:
                self._add_simulation_controls(gui, g)
        with gui.add_folder("Selected aircraft") as folder:
            self._folders["selected"] = folder
            g["callsign"] = gui.add_dropdown("Callsign", (NO_SELECTION,), initial_value=NO_SELECTION)
            g["callsign_text"] = gui.add_text("Find", "", hint="type a callsign and press enter")
            g["selected"] = gui.add_markdown("Click an aircraft or pick its callsign.")
            if shared_controls:
                self._add_aircraft_controls(gui, g)
            if not self.read_only:              # the field needs a world to evaluate
                g["field_on"] = gui.add_checkbox("Phi heat map", False,
                                                 hint="the selected aircraft's field (paper Fig. 4)")
                g["field"] = gui.add_markdown("")
        g["message"] = gui.add_markdown("")
        with gui.add_folder("Legend", expand_by_default=True):
            gui.add_html(legend_html())
        with gui.add_folder("Viewer", expand_by_default=False):
            g["perf"] = gui.add_markdown("")

        g["callsign"].on_update(lambda e: e.client is not None and self._guarded(
            e, "select", lambda: self.select(e.target.value)))
        g["callsign_text"].on_update(lambda e: e.client is not None and self._guarded(
            e, "select", lambda: self._find(e.target.value)))
        if "field_on" in g:
            g["field_on"].on_update(lambda e: self._toggle_field(bool(e.target.value)))
        if shared_controls:
            self._wire_controls(g, may_operate=lambda: True)
        elif not self.read_only:
            self.server.on_client_connect(self._add_operator_controls)
            self.server.on_client_disconnect(self._drop_operator_controls)

    def _build_source_panel(self, gui: Any, into: dict[str, Any]) -> None:
        """Extra controls and lines under the status lines of the first folder (none here; the
        replay adds its playback controls)."""

    # ------------------------------------------------------------------ controls that change the world
    def _scenario_choices(self) -> tuple[list[str], str]:
        try:
            scenarios = list(self.service.list_scenarios()) or [str(self.service.scenario_name)]
        except Exception:
            scenarios = [str(getattr(self.service, "scenario_name", "scenario"))]
        current = str(self._snap.scenario) if self._snap is not None else \
            str(getattr(self.service, "scenario_name", scenarios[0]))
        if current not in scenarios:
            scenarios.append(current)
        return scenarios, current

    def _add_simulation_controls(self, gui: Any, into: dict[str, Any], visible: bool = True) -> None:
        scenarios, current = self._scenario_choices()
        speed = _sim_speed(self._snap) if self._snap is not None else 1.0
        choice = "max" if speed is None else next((c for c in SPEED_CHOICES if c != "max"
                                                   and abs(float(c) - speed) < 1e-9), "1")
        into["scenario"] = gui.add_dropdown("Scenario", scenarios, initial_value=current, visible=visible)
        into["load"] = gui.add_button("Load scenario", icon=None, visible=visible)
        into["clock"] = gui.add_button_group("Clock", ("Play", "Pause", "Step", "Reset"), visible=visible)
        into["speed"] = gui.add_dropdown("Speed", SPEED_CHOICES, initial_value=choice, visible=visible)

    def _add_aircraft_controls(self, gui: Any, into: dict[str, Any], visible: bool = True,
                               orders: tuple[float | None, ...] = (None, None, None)) -> None:
        priority = 1
        if self.selected is not None:
            try:
                priority = int(self.service.aircraft_detail(self.selected).get("priority", 1))
            except (KeyError, ValueError):
                pass
        into["priority"] = gui.add_number("Class", priority, min=0, max=1000, step=1, visible=visible, order=orders[0])
        into["apply"] = gui.add_button("Set class", visible=visible, order=orders[1])
        into["emergency"] = gui.add_button("Declare emergency", color="red", visible=visible, order=orders[2])

    def _wire_controls(self, controls: dict[str, Any], may_operate: Callable[[], bool], client: Any = None) -> None:
        """The callbacks of one set of world-changing controls; each checks ``may_operate`` first."""
        def command(what: str, action: Callable[[], Any]) -> Callable[[Any], Any]:
            return lambda e: self._operate(e, what, may_operate, action, client)

        controls["load"].on_click(command("load", lambda: self._load(controls["scenario"].value)))
        controls["clock"].on_click(lambda e: self._operate(e, e.target.value.lower(), may_operate,
                                                           lambda: self._clock(e.target.value), client))
        controls["speed"].on_update(lambda e: e.client is not None and self._operate(
            e, "speed", may_operate,
            lambda: self.service.set_speed(None if e.target.value == "max" else float(e.target.value)), client))
        controls["apply"].on_click(command("set class", lambda: self.set_priority(int(controls["priority"].value))))
        controls["emergency"].on_click(command("emergency", self.declare_emergency))

    def _operate(self, event: Any, what: str, may_operate: Callable[[], bool], action: Callable[[], Any],
                 client: Any = None) -> Any:
        """A world-changing GUI command: refused (a notification to that client only) unless the client
        may operate; otherwise run through :meth:`_guarded`."""
        if not may_operate():
            target = client if client is not None else getattr(event, "client", None)
            if target is not None:
                try:
                    target.add_notification(f"{what} refused", "read-only view: enter the operator token first",
                                            auto_close_seconds=6.0, color="red")
                except Exception:
                    pass
            return None
        return self._guarded(event, what, action)

    def _add_operator_controls(self, client: Any) -> None:
        """Token mode, for each new client: its own world-changing controls, hidden, and its own
        "Operator token" field (client-scoped, so what one client types is never sent to another)."""
        client_id = int(client.client_id)
        controls: dict[str, Any] = {}
        gui = client.gui
        with self._client_gui_lock:
            with self._folders["simulation"]:
                controls["token"] = gui.add_text("Operator token", "", hint="the token printed by nfatc serve; "
                                                 "without it this view is read-only")
                controls["access"] = gui.add_markdown(READ_ONLY_TEXT)
                self._add_simulation_controls(gui, controls, visible=False)
            with self._folders["selected"]:
                low = float(self._gui["selected"].order)
                step = (float(self._gui["field_on"].order) - low) / 4.0
                self._add_aircraft_controls(gui, controls, visible=False,
                                            orders=(low + step, low + 2 * step, low + 3 * step))
        with self._lock:
            self._client_controls[client_id] = controls
        self._wire_controls(controls, may_operate=lambda: self.may_operate(client_id), client=client)
        controls["token"].on_update(lambda e: self.enter_token(client_id, str(e.target.value)))

    def _drop_operator_controls(self, client: Any) -> None:
        client_id = int(client.client_id)
        with self._lock:
            self._client_controls.pop(client_id, None)
            self._operators.discard(client_id)

    def may_operate(self, client_id: int | None) -> bool:
        """Whether this client may change the world from the viewer (always, without a token;
        never in read-only mode)."""
        if self.read_only:
            return False
        if self.token is None:
            return True
        with self._lock:
            return client_id in self._operators

    def enter_token(self, client_id: int, text: str) -> bool:
        """A client typed into its "Operator token" field: the right token shows its controls."""
        with self._lock:
            controls = self._client_controls.get(client_id)
        if controls is None or not text or self.token is None:
            return False
        if not token_matches(text.strip(), self.token):
            controls["access"].content = READ_ONLY_TEXT + " (that is not the operator token)"
            return False
        with self._lock:
            self._operators.add(client_id)
        for name in OPERATOR_CONTROLS:
            controls[name].visible = True
        controls["token"].visible = False
        controls["token"].value = ""           # its callback comes back here with "": no-op
        controls["access"].content = OPERATOR_TEXT
        return True

    def _control_handles(self, name: str) -> list[Any]:
        """The shared control ``name`` (no token) or every client's own one (token mode)."""
        with self._lock:
            handles = [controls[name] for controls in self._client_controls.values() if name in controls]
        shared = self._gui.get(name)
        return ([shared] if shared is not None else []) + handles

    def _toggle_field(self, on: bool) -> None:
        on = on and not self.read_only
        with self._lock:
            self.field_on = on
            self._last_field = 0.0
        checkbox = self._gui.get("field_on")
        if checkbox is not None and checkbox.value != on:
            checkbox.value = on           # (its callback comes back here with the same value: no-op)
        if not on:
            with self._push_lock:
                if self._field is not None:
                    self._field.visible = False
            self._set_panel("field", "")
        self._wake.set()

    def _find(self, text: str) -> None:
        text = text.strip()
        if not text:
            return
        try:
            detail = self.service.aircraft_detail(text)
        except KeyError:                 # typing in progress: no notification per keystroke
            self._set_panel("selected", f"no aircraft **{text}** in the sector")
            return
        self.select(str(detail.get("callsign", text)))

    def _load(self, name: str) -> None:
        self._refuse_if_read_only("load")
        self.service.load(name)
        self.select(None)
        self.request_redraw()

    def _clock(self, what: str) -> None:
        self._refuse_if_read_only(what.lower())
        action = {"Play": self.service.play, "Pause": self.service.pause,
                  "Step": lambda: self.service.step(1), "Reset": self.service.reset}[what]
        action()
        self.request_redraw()

    def _set_panel(self, key: str, content: str) -> None:
        handle = self._gui.get(key)
        if handle is None or self._panel_cache.get(key) == content:
            return
        self._panel_cache[key] = content
        handle.content = content

    def refresh_panel(self) -> None:
        """Sim time, metrics, the selected aircraft's detail and the viewer's own figures (~2 Hz)."""
        if self.server is None:
            return
        snap = getattr(self, "_snap", None) or self.service.snapshot()
        speed = _sim_speed(snap)
        speed_text = "max" if speed is None else f"{speed:g}×"
        self._set_panel("status", self._status_text(snap))
        n = len(snap.callsign)
        self._set_panel("metrics", self._metrics_text(snap))
        # the speed dropdown follows the service (without calling set_speed back)
        choice = "max" if speed_text == "max" else next((c for c in SPEED_CHOICES if c != "max" and
                                                          abs(float(c) - float(speed)) < 1e-9), None)
        for dropdown in self._control_handles("speed"):
            if choice is not None and dropdown.value != choice:
                dropdown.value = choice
        scenario = str(snap.scenario)
        for dropdown in self._control_handles("scenario"):
            if scenario in dropdown.options and dropdown.value != scenario \
                    and self._panel_cache.get("_scenario") != scenario:
                dropdown.value = scenario
        self._panel_cache["_scenario"] = scenario
        # callsign dropdown (small worlds only)
        callsigns = tuple(sorted(str(c) for c in snap.callsign)) if n <= DROPDOWN_LIMIT else ()
        if callsigns != self._dropdown_callsigns:
            self._dropdown_callsigns = callsigns
            dropdown = self._gui["callsign"]
            dropdown.options = (NO_SELECTION,) + callsigns
            value = self.selected if self.selected in callsigns else NO_SELECTION
            if dropdown.value != value:
                dropdown.value = value
        self._set_panel("selected", self._selected_text())
        self._set_panel("perf", f"{self.mode or '–'} · push {self.push_rate_hz:.1f} Hz · "
                                f"last {self.last_push_ms:.2f} ms · mean {self.mean_push_ms:.2f} ms · "
                                f"clients {len(self.server.get_clients())}")

    def _status_text(self, snap: Any) -> str:
        """The panel's first line: sim time, clock state, speed, scenario (and an error)."""
        speed = _sim_speed(snap)
        speed_text = "max" if speed is None else f"{speed:g}×"
        state = "running" if snap.running else "paused"
        status = f"**t = {_fmt(snap.time, 5)} s** · {state} · speed {speed_text} · {snap.scenario}"
        if getattr(snap, "error", None):
            status += f"\n\n⚠ **{snap.error}**"
        return status

    def _metrics_text(self, snap: Any) -> str:
        """The panel's second line: the run metrics of the snapshot."""
        metrics = dict(getattr(snap, "metrics", {}) or {})
        unit = getattr(snap, "length_unit", "")
        return " · ".join([
            f"LoS: **{metrics.get('los_controlled', '–')}**",
            f"min clearance: **{_fmt(metrics.get('min_clearance'), 3, unit)}**",
            f"arrivals: **{metrics.get('arrivals', '–')}**", f"entities: {len(snap.callsign)}"])

    def _selected_text(self) -> str:
        callsign = self.selected
        if callsign is None:
            return "Click an aircraft or pick its callsign."
        try:
            d = self.service.aircraft_detail(callsign)
        except KeyError:
            return f"**{callsign}** is no longer in the sector."
        except ValueError as error:
            return f"**{callsign}**: {_error_text(error)}"
        threats = d.get("threats") or []
        yielding = d.get("yielding") or []
        lines = [f"**{d.get('callsign', callsign)}** · class **{d.get('priority', '–')}** · {d.get('mode', '–')} "
                 f"· {d.get('status', '–')}",
                 f"Phi **{_fmt(d.get('phi'), 3)}** · bound {_fmt(d.get('bound'), 4, 's')} · "
                 f"time left {_fmt(d.get('time_left'), 4, 's')}",
                 f"threats ({len(threats)}): {', '.join(map(str, threats[:8])) or '–'}"
                 + (" …" if len(threats) > 8 else "")]
        if yielding:
            lines.append(f"yielded to by ({len(yielding)}): {', '.join(map(str, yielding[:8]))}"
                         + (" …" if len(yielding) > 8 else ""))
        return "\n\n".join(lines)
