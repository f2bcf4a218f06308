"""The live 3D viewer: a viser server that draws the simulation service's snapshots.

Owns :class:`ViserViewer`: its viser server (own port, own thread), the shared scene (one batched
node per kind of object), the shared panel (sim time, metrics, legend, the viewer's own figures), one
:class:`ClientView` per browser tab (its own selection, Find box, class box, messages, camera, data
blocks, scale bar and Phi heat map) and a daemon push thread.  It only *reads* snapshots
(``service.snapshot()``) and *sends commands* through the service (the same path as the REST API,
``source="viewer"``, typed values validated with the REST API's own model, so errors read the same);
it never touches the simulated world.

    viewer = ViserViewer(service, host="127.0.0.1", port=8080, token=None)
    viewer.start()            # viser server + push thread; viewer.port is the real port
    viewer.stats()            # {"push_rate_hz", "last_push_ms", "label_ms", "mode", "views", ...}
    viewer.stop()

Scene: z up, ground plane z = 0, 1 scene unit = 1 length unit, +y north.  Shared by every tab (the
simulation is shared): aircraft (a batched delta-wing arrow oriented by heading, coloured by priority
class, magenta in loss of separation), their predicted-track vectors (a batched bar of length
speed x ``vector_seconds``, moved by the aircraft's own transforms), their separation circles (a
batched ring of the protected radius; each tab shows or hides it for itself), obstacles, targets,
trails, LoS rings, the lines joining every LoS pair and every predicted conflict (closest point of
approach under the separation minimum within the look-ahead, :mod:`nav_core.conflicts`), range rings
with their labels and the north marker.  Each tab's own (client-scoped) nodes: its selection (ring,
sensing ring, lines to its close threat set), its data blocks and leader lines, its scale bar and its
Phi heat map.  Above ``MESH_LIMIT`` aircraft the viewer degrades: aircraft become a point cloud,
trails, vectors and separation circles are dropped, only the selected aircraft gets a data block,
only losses of separation get lines and the push rate is lowered.  A push is skipped when
``service.version`` did not change.

Data blocks (labels cost one scene node each, ~0.03 ms per update): a pool of labels per tab,
refreshed at ``label_hz`` (lower than the position rate) and when the tab's camera moves.  Each
refresh projects the aircraft with the tab's camera and places labels so that none overlap
(:func:`server.viewer_scene.declutter`): full blocks (callsign, class; speed, heading) for the
selected aircraft, its threats and conflicts, then the aircraft nearest the camera target up to
``MAX_BLOCKS``, callsign tags in the remaining space up to ``MAX_TAGS``.

Per-tab state: viser gives every connection a client handle with its own GUI, scene and camera
(:meth:`viser.ViserServer.on_client_connect`); a :class:`ClientView` is built for each and dropped
when the tab goes.  Every GUI element that holds UI state is client-scoped, nested in the shared
folders; the headless view (``client_id=None``) is what programmatic callers (tests, a replay) see,
and the defaults a new tab starts from.

The console link: the console embeds the viewer in an iframe whose URL carries
``?websocket=ws://host:port/nfatc-link/<link id>`` (``web/viewer_link.js`` picks a random link id
per console tab), so that tab's viser connection is opened on that path; the viewer reads the path
of each new connection (viser 1.1.1 keeps it on its websocket connection; see
:func:`connection_link_id`) and files the view under the link id.  :meth:`ViserViewer.link_select`
and :meth:`ViserViewer.link_state` serve :mod:`server.viewer_api`.

Operator access: without a token every tab may use the controls that change the world (scenario,
clock, speed, class, emergency).  With a token those controls are hidden in each tab until it types
the token into its own "Operator token" field, and every command checks that tab's authorisation
again on the server (a hidden control is only a hint).  A typed class is validated like the REST
API's PATCH body; class 0 and "Declare emergency" ask for a confirmation, and the emergency button
is disabled where it means nothing (nothing selected, a class-0 aircraft, a read-only tab).

Read-only mode (``read_only=True``, used by the replay of a recorded run, :mod:`server.replay`):
no control that changes anything is built for anyone (no operator token field, no Phi heat map:
there is no world to ask), :meth:`ViserViewer.may_operate` is always False and the command methods
refuse.  The source then only needs ``version``, ``snapshot()`` and ``aircraft_detail()``.  A
subclass adds its own panel through :meth:`ViserViewer._build_source_panel` and its own status
lines through :meth:`ViserViewer._status_text` / :meth:`ViserViewer._metrics_text`.
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import time
from collections import deque
from typing import Any, Callable

import numpy as np

from nav_core.conflicts import Conflicts, predicted_conflicts

from .errors import FieldError, NotFoundError, validated
from .models import AircraftPatch
from .security import token_matches
from .viewer_scene import (BOUNDARY_COLOR, CONFLICT_COLOR, LEADER_COLOR, LOS_COLOR, NORTH_COLOR, OBSTACLE_COLOR,
                           OBSTACLE_MODES, RING_COLOR, SCALE_COLOR, SELECT_COLOR, SENSING_COLOR, THREAT_COLOR,
                           UNABLE_SUFFIX, CameraPose, Occupancy, aircraft_mesh, circle_segments, class_colors,
                           cylinder_mesh, data_block_texts, declutter, display_size, fixed_occupancy,
                           heading_quaternions, label_size_px, legend_html, mesh_colors, nice_length,
                           north_marker_segments, pair_segments, phi_rgb, project, range_ring_radii, ring_mesh,
                           scale_bar_segments, screen_offset_points, speed_vector_mesh, star_segments, trail_segments)

log = logging.getLogger(__name__)

SPEED_CHOICES = ("0.1", "0.25", "0.5", "1", "2", "5", "10", "50", "max")
NO_SELECTION = "(none)"
OPERATOR_CONTROLS = ("scenario", "load", "clock", "speed", "priority", "apply", "emergency")
READ_ONLY_TEXT = "**Read-only view.** Enter the operator token to load scenarios, drive the clock or change classes."
OPERATOR_TEXT = "**Operator:** the controls are enabled for this browser tab."
DROPDOWN_LIMIT = 500          # callsign dropdown only for worlds up to this size (else: type it)
LINK_PATH_PREFIX = "/nfatc-link/"
LINK_ID = re.compile(r"^[A-Za-z0-9_-]{16,64}$")
BLOCK_MODES = ("auto", "callsigns", "off")
BLOCK_MODE_TEXT = {"auto": "data blocks + callsigns", "callsigns": "callsigns only", "off": "selected only"}
CAMERA_BUTTONS = ("Plan", "3D", "Reset view")
OBLIQUE_ELEVATION = math.radians(50.0)      # the 3D view looks down at 50 degrees from the south
CAMERA_FOV = math.radians(50.0)
MAX_CONFLICT_LINES = 400
LABEL_SCALE = 1.0                           # font_screen_scale of every label (see viewer_scene.CHAR_PX)
LAYOUT_REUSE_S = 1.0                        # a tab's label layout is redone at least this often ...
LAYOUT_REUSE_PX = 6.0                       # ... or when a labelled aircraft moved this far on screen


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


def speeds_per_second(snap: Any) -> np.ndarray:
    """Ground speeds in length units per second (the snapshot's are display units: kt for atc)."""
    speed = np.nan_to_num(np.abs(np.asarray(snap.speed, dtype=np.float64)), nan=0.0, posinf=0.0)
    return speed / 3600.0 if str(getattr(snap, "speed_unit", "")) == "kt" else speed


def velocities(snap: Any) -> np.ndarray:
    """(N, 2) velocity of every row: speed along the heading (radians CCW from +x)."""
    heading = np.asarray(snap.heading_rad, dtype=np.float64)
    return speeds_per_second(snap)[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])


def parse_typed_class(text: Any) -> int:
    """A class typed into the viewer, validated exactly like the REST API's ``PATCH`` body
    (:class:`server.models.AircraftPatch`): FieldError naming ``priority`` otherwise.  The text is
    read as the JSON value it would be in the body ("2" -> 2, "-3" -> -3, "2.5" -> 2.5, "x" -> "x"),
    so "-3" is refused, never clamped."""
    value = text
    if isinstance(text, str):
        stripped = text.strip()
        if not stripped:
            raise FieldError("priority", "type a class (0 = emergency, 1 .. 1000)")
        try:
            value = json.loads(stripped)
        except ValueError:
            value = stripped
    return int(validated(AircraftPatch, {"priority": value}).priority)


def connection_link_id(server: Any, client_id: int) -> str | None:
    """The console link id a viser connection was opened with (``/nfatc-link/<id>`` as its
    websocket path), or None.  viser 1.1.1 exposes no connection details on its client handle; its
    websocket server keeps each live ``websockets`` connection, whose ``request.path`` is the path the
    browser asked for.  A viser upgrade that moves it makes this None (the console link then says
    "not linked"; tests/test_viewer.py checks it against a real browser connection)."""
    try:
        connection = server._websock_server._live_connections.get(client_id)
        path = str(connection.request.path)
    except Exception:          # noqa: BLE001 - internals of a pinned dependency; absent means "no link"
        return None
    path = path.partition("?")[0]
    if not path.startswith(LINK_PATH_PREFIX):
        return None
    link = path[len(LINK_PATH_PREFIX):].strip("/")
    return link if LINK_ID.match(link) else None


class _TextSlot:
    """Stands in for a GUI element in the headless view (no browser): it keeps what would be shown."""

    def __init__(self, content: str = "", value: Any = None, options: tuple = ()):
        self.content = content
        self.value = value
        self.options = options
        self.visible = True
        self.disabled = False


class ClientView:
    """One browser tab's own view of the shared simulation (or the headless view, ``client=None``).

    UI state (under ``lock``): ``selected`` (callsign or None) with a sequence number ``seq``
    incremented on every change and its ``origin`` ("viewer", "console", "api", "load"); the camera
    mode ("plan" / "3d"), the data-block mode (``BLOCK_MODES``), the separation-circle and Phi
    switches, whether the tab entered the operator token.  Handles: ``gui`` (its panel elements),
    ``controls`` (its world-changing controls) and its client-scoped scene nodes."""

    def __init__(self, client: Any, link_id: str | None = None):
        self.client = client
        self.client_id: int | None = None if client is None else int(client.client_id)
        self.link_id = link_id
        self.lock = threading.RLock()
        self.selected: str | None = None
        self.seq = 0
        self.origin = "none"
        self.camera_mode = "plan"
        self.blocks_mode = "auto"
        self.separation_on = False
        self.field_on = False
        self.operator = False
        self.gui: dict[str, Any] = {}
        self.controls: dict[str, Any] = {}
        self.modal: Any = None
        self.panel_cache: dict[str, Any] = {}
        self.shown_priority: int | None = None        # the class the class box last showed
        self.prefix = "/tab" if client is None else f"/tab{self.client_id}"
        # client-scoped scene nodes
        self.selection_lines: Any = None
        self.leaders: Any = None
        self.scale_lines: Any = None
        self.scale_label: Any = None
        self.field_image: Any = None
        self.separation_shadow: Any = None
        self.labels: list[Any] = []                   # the label pool
        self.label_texts: list[str] = []
        self.label_visible: list[bool] = []
        self.label_positions = np.zeros((0, 3))      # where each label of the pool was last sent
        self.labels_dirty = True
        self.last_labels = 0.0
        self.last_field = 0.0
        # what the last label refresh showed (for tests and the docs)
        self.block_callsigns = np.zeros(0, dtype=object)
        self.tag_callsigns = np.zeros(0, dtype=object)
        self.block_texts = np.zeros(0, dtype=str)
        self.label_boxes = np.zeros((0, 4))           # left, top, right, bottom px of every label shown
        self.scale_text = ""
        self.layout: dict[str, Any] | None = None     # the last label layout (kept while nothing moved much)

    @property
    def headless(self) -> bool:
        return self.client is None

    @property
    def scene(self) -> Any:
        return None if self.client is None else self.client.scene

    def camera_pose(self) -> CameraPose | None:
        """The tab's camera as last reported by its browser (None before the first report)."""
        camera = getattr(self.client, "camera", None)
        if camera is None:
            return None
        try:
            pose = CameraPose(camera.wxyz, camera.position, camera.look_at, camera.fov, camera.image_width,
                              camera.image_height)
        except (AssertionError, AttributeError, TypeError, ValueError):
            return None
        if not (np.all(np.isfinite(pose.wxyz)) and np.all(np.isfinite(pose.position)) and pose.fov > 0):
            return None
        return pose

    def set_selected(self, callsign: str | None, origin: str) -> bool:
        """Change the selection; True if it changed (then ``seq`` moves on)."""
        with self.lock:
            if callsign == self.selected:
                return False
            self.selected = callsign
            self.seq += 1
            self.origin = origin
            self.labels_dirty = True
            self.last_field = 0.0
            self.shown_priority = None
            return True

    def state(self) -> dict[str, Any]:
        """The link's view of this tab (see :mod:`server.viewer_api`)."""
        with self.lock:
            return {"link": self.link_id, "connected": True, "selected": self.selected, "seq": self.seq,
                    "origin": self.origin}


class ViserViewer:
    """Live viser view of a simulation service (see the module docstring)."""

    MESH_LIMIT = 2000          # above this many aircraft: point cloud, no trails, lower rate
    TRAIL_SAMPLES = 20
    MAX_BLOCKS = 60            # full data blocks per tab (the selected aircraft and its threats come first)
    MAX_TAGS = 300             # callsign-only tags per tab
    PANEL_TITLE = "Simulation"  # the first folder of the panel

    def __init__(self, service: Any, host: str = "127.0.0.1", port: int = 8080, *, rate_hz: float = 20.0,
                 degraded_rate_hz: float = 5.0, panel_hz: float = 2.0, field_hz: float = 1.0,
                 label_hz: float = 4.0, conflict_hz: float = 4.0, field_size: int = 96,
                 conflict_lookahead_s: float | None = None, vector_seconds: float | None = None,
                 label: str = "NF-ATC viewer", token: str | None = None, read_only: bool = False):
        self.service = service
        self.token = token                      # None: every client may operate
        self.read_only = bool(read_only)        # True: nobody may operate (a replay: there is no world)
        self.host = host
        self.requested_port = port
        self.rate_hz = float(rate_hz)
        self.degraded_rate_hz = float(degraded_rate_hz)
        self.panel_period = 1.0 / panel_hz
        self.field_period = 1.0 / field_hz
        self.label_period = 1.0 / label_hz
        self.conflict_period = 1.0 / conflict_hz
        self.field_size = int(field_size)
        self.requested_lookahead = conflict_lookahead_s
        self.requested_vector_seconds = vector_seconds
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
        self.last_label_ms = 0.0
        self.mean_label_ms = 0.0
        self.last_conflict_ms = 0.0
        self.last_error: str | None = None
        self._push_times: deque[float] = deque(maxlen=256)
        # shared scene state
        self.mode: str | None = None            # "mesh" | "points"
        self._last_version: int | None = None
        self._dirty = True
        self._static_key: tuple | None = None
        self._last_time = -math.inf
        self._sector_radius = 1.0
        self.lookahead_s = 120.0
        self.vector_seconds = 60.0
        self._aircraft = None
        self._vectors = None
        self._separation = None
        self._aircraft_n = -1
        self._aircraft_rows = np.zeros(0, dtype=np.int64)
        self.shown_callsigns = np.zeros(0, dtype=object)    # callsign of each aircraft instance
        self.aircraft_colors = np.zeros((0, 3), dtype=np.uint8)
        self._last_colors: np.ndarray | None = None
        self._last_scales: np.ndarray | None = None
        self._last_vector_scales: np.ndarray | None = None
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
        self._pair_lines = None
        self._furniture: list[Any] = []         # range rings, their labels, the north marker
        self._furniture_labels = (np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
        self.conflicts: Conflicts = Conflicts.empty()
        self._conflict_callsigns: np.ndarray | None = None
        self._conflict_at = -math.inf
        self._conflict_version: Any = None
        self._drawn_conflicts: Conflicts = Conflicts.empty()   # the conflicts as rows of the last snapshot drawn
        self._conflict_thread: threading.Thread | None = None
        self.los_pairs = 0
        self.predicted_pairs = 0
        # views and panel
        self._default = ClientView(None)        # the headless view: programmatic callers, new tabs' defaults
        self._default.gui.update(selected=_TextSlot("Click an aircraft or pick its callsign."), message=_TextSlot(),
                                 field=_TextSlot(), callsign=_TextSlot(value=NO_SELECTION, options=(NO_SELECTION,)),
                                 find=_TextSlot(value=""), priority=_TextSlot(value=""))
        self._views: dict[int, ClientView] = {}
        self._links: dict[str, ClientView] = {}
        self._operators: set[int] = set()       # client ids that entered the token
        self._client_gui_lock = threading.Lock()
        self._last_selected: str | None = None
        self._last_panel = 0.0
        self._last_labels = 0.0
        self._last_field = 0.0
        self._gui: dict[str, Any] = {"selected": self._default.gui["selected"],
                                     "message": self._default.gui["message"]}
        self._folders: dict[str, Any] = {}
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
    def selected(self) -> str | None:
        """The last selection made in any view (tests and diagnostics; each tab has its own)."""
        return self._last_selected

    @property
    def field_on(self) -> bool:
        return self._default.field_on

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
                "mean_push_ms": round(self.mean_push_ms, 3), "label_ms": round(self.mean_label_ms, 3),
                "conflict_ms": round(self.last_conflict_ms, 3), "pushes": self.pushes, "skipped": self.skipped,
                "errors": self.errors, "mode": self.mode, "aircraft": int(self.shown_callsigns.size),
                "views": len(self._views), "linked": len(self._links),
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
        self.server.on_client_connect(self._connect_client)
        self.server.on_client_disconnect(self._disconnect_client)
        self._stop.clear()
        try:
            self.push(force=True)
        except Exception as error:     # a broken first snapshot must not stop the server from starting
            self._record_error(error)
        self._thread = threading.Thread(target=self._run, name="viser-push", daemon=True)
        self._thread.start()
        self._conflict_thread = threading.Thread(target=self._run_conflicts, name="viser-conflicts", daemon=True)
        self._conflict_thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        for name in ("_thread", "_conflict_thread"):
            thread = getattr(self, name)
            if thread is not None:
                thread.join(timeout=5.0)
                setattr(self, name, None)
        if self.server is not None:
            try:
                self.server.stop()
            finally:
                self.server = None
                with self._lock:
                    self._views.clear()
                    self._links.clear()
                    self._operators.clear()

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
                # labels at label_hz, sooner for a tab that moved its camera; never more than about a
                # sixth of the thread's time (the period grows with their cost)
                label_period = max(self.label_period, 5.0 * self.last_label_ms / 1000.0)
                if now - self._last_labels >= label_period or self._labels_wanted(now):
                    self.refresh_labels()
                if now - self._last_panel >= self.panel_period:
                    self._last_panel = now
                    self.refresh_panel()
                if now - self._last_field >= min(self.field_period, 0.25):
                    self._last_field = now
                    self.refresh_field(due_only=True)
            except Exception as error:
                self._record_error(error)
            # steady rate (the push's own cost included); a GUI command wakes the loop early
            period = 1.0 / (self.degraded_rate_hz if self.mode == "points" else self.rate_hz)
            self._wake.wait(timeout=max(0.0, started + period - time.perf_counter()))
            self._wake.clear()

    def _labels_wanted(self, now: float) -> bool:
        """A tab whose camera moved or whose selection changed gets its labels sooner (<= 10 Hz)."""
        if now - self._last_labels < max(0.1, 5.0 * self.last_label_ms / 1000.0):
            return False
        return any(view.labels_dirty for view in self.views())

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
                world_changed = self._update_static(snap)
                self._update_aircraft(snap)
                self._update_obstacles(snap)
                self._update_targets(snap)
                self._update_trails(snap)
                self._update_conflicts(snap)
                self._update_alerts(snap)
            self._snap = snap
            if world_changed:
                self._world_changed(snap, new_sector=world_changed == 2)
            for view in self.views():
                if view.client_id in self._views:        # (a tab that went meanwhile gets nothing)
                    self._update_selection(view, snap)
            cost = (time.perf_counter() - t0) * 1000.0
            self._last_version = version
            self.last_push_ms = cost
            self.mean_push_ms = cost if self.pushes == 0 else 0.9 * self.mean_push_ms + 0.1 * cost
            self.pushes += 1
            self._push_times.append(time.perf_counter())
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

    # ------------------------------------------------------------------ views (one per browser tab)
    def views(self) -> list[ClientView]:
        """The connected tabs' views."""
        with self._lock:
            return list(self._views.values())

    def view(self, client_id: int | None) -> ClientView:
        """The view of a tab (KeyError if it is not connected); None: the headless view."""
        if client_id is None:
            return self._default
        with self._lock:
            return self._views[int(client_id)]

    def _view_of(self, event: Any) -> ClientView:
        client = getattr(event, "client", None)
        client_id = getattr(client, "client_id", None)
        if client_id is None:
            return self._default
        with self._lock:
            return self._views.get(int(client_id), self._default)

    @property
    def _client_controls(self) -> dict[int, dict[str, Any]]:
        """client id -> that tab's world-changing controls (empty in read-only mode)."""
        with self._lock:
            return {cid: view.controls for cid, view in self._views.items() if view.controls}

    def _connect_client(self, client: Any) -> ClientView:
        """A new tab: its view (starting from the headless view's defaults), its panel, its scene
        nodes; filed under its console link id when it has one."""
        link = connection_link_id(self.server, int(client.client_id)) if self.server is not None else None
        view = ClientView(client, link)
        default = self._default
        with default.lock:
            view.selected, view.field_on = default.selected, default.field_on
            view.blocks_mode, view.separation_on = default.blocks_mode, default.separation_on
        with self._lock:
            self._views[view.client_id] = view
            if link is not None:
                self._links[link] = view
        self._build_view_gui(view)
        camera = getattr(client, "camera", None)
        if camera is not None and hasattr(camera, "on_update"):
            camera.on_update(lambda _camera, v=view: self._camera_moved(v))
        self._show_separation(view, view.separation_on)
        self.request_redraw()
        return view

    def _disconnect_client(self, client: Any) -> None:
        client_id = int(client.client_id)
        with self._lock:
            view = self._views.pop(client_id, None)
            self._operators.discard(client_id)
            if view is not None and view.link_id is not None and self._links.get(view.link_id) is view:
                del self._links[view.link_id]

    def _camera_moved(self, view: ClientView) -> None:
        with view.lock:
            view.labels_dirty = True

    # ------------------------------------------------------------------ scene parts
    def _update_static(self, snap) -> int:
        """The sector's furniture, rebuilt when the scenario changes.  Returns 2 for another scenario,
        1 for the same one loaded or reset again (the clock went back), 0 otherwise."""
        R = float(snap.sector_radius)
        key = (snap.scenario, R, float(snap.sensing_radius))
        went_back = float(snap.time) < self._last_time - 1e-9
        self._last_time = float(snap.time)
        if key == self._static_key:
            return int(went_back)
        first = self._static_key is None
        self._static_key = key
        self._sector_radius = R
        scene = self.server.scene
        scene.add_grid("/ground", width=2.4 * R, height=2.4 * R, plane="xy", cell_size=R / 10,
                       section_size=R / 2, cell_color=(30, 38, 48), section_color=(44, 55, 68),
                       plane_color=(14, 19, 26), plane_opacity=1.0, fade_distance=12 * R,
                       infinite_grid=False, shadow_opacity=0.0, position=(0.0, 0.0, -0.002 * R))
        scene.add_line_segments("/boundary", circle_segments(np.zeros(2), R, 180, z=0.004 * R),
                                _rgb(BOUNDARY_COLOR), thickness=0.004 * R)
        for handle in self._furniture:
            try:
                handle.remove()
            except Exception:
                pass
        self._furniture = []
        unit = str(getattr(snap, "length_unit", ""))
        radii = range_ring_radii(R)
        if radii.size:
            self._furniture.append(scene.add_line_segments(
                "/range_rings", circle_segments(np.zeros((radii.size, 2)), radii, 120, z=0.003 * R),
                _rgb(RING_COLOR), thickness=1.0, thickness_units="screen"))
            for k, radius in enumerate(radii):        # a handful of static labels, once per scenario
                at = radius * np.array([math.cos(math.radians(40)), math.sin(math.radians(40))])
                self._furniture.append(scene.add_label(f"/range_labels/{k}", f"{radius:g} {unit}".strip(),
                                                       position=(float(at[0]), float(at[1]), 0.004 * R),
                                                       anchor="bottom-left", font_screen_scale=0.75))
        self._furniture.append(scene.add_line_segments("/north", north_marker_segments(R, z=0.004 * R),
                                                       _rgb(NORTH_COLOR), thickness=2.0, thickness_units="screen"))
        self._furniture.append(scene.add_label("/north_label", "N", position=(0.0, 1.15 * R, 0.004 * R),
                                               anchor="bottom-center", font_screen_scale=1.1))
        # where those labels are, for the data-block layout: (anchors, characters, centred)
        ring_at = radii[:, None] * np.array([math.cos(math.radians(40)), math.sin(math.radians(40))])
        texts = [f"{radius:g} {unit}".strip() for radius in radii] + ["N"]
        anchors = np.zeros((len(texts), 3))
        anchors[:radii.size, :2] = ring_at
        anchors[-1, :2] = (0.0, 1.15 * R)
        self._furniture_labels = (anchors, np.array([len(t) for t in texts]), np.arange(len(texts)) == len(texts) - 1)
        # the default camera of a new tab: the plan view of the whole sector, north up
        position, look_at = self._camera_pose_for("plan", R, None)
        camera = self.server.initial_camera
        camera.up = (0.0, 0.0, 1.0)
        camera.fov = CAMERA_FOV
        camera.position = position
        camera.look_at = look_at
        camera.near = 0.005 * R
        camera.far = 30.0 * R
        # everything drawn from the old scenario goes
        for name in ("_aircraft", "_vectors", "_separation", "_obstacles", "_targets", "_trails", "_alerts",
                     "_pair_lines"):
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
        self._last_colors = self._last_scales = self._last_vector_scales = None
        with self._lock:
            self.conflicts, self._conflict_callsigns, self._conflict_at = Conflicts.empty(), None, -math.inf
            self._drawn_conflicts = Conflicts.empty()
        speed = speeds_per_second(snap)
        moving = speed[np.isfinite(speed) & (speed > 0)]
        size = float(np.median(display_size(snap.radius, R))) if len(snap.radius) else 0.02 * R
        typical = float(np.median(moving)) if moving.size else 0.0
        self._trail_dt = max(float(snap.dt), 0.8 * size / typical) if typical > 0 else 20 * float(snap.dt)
        self._symbol = size
        atc = str(getattr(snap, "speed_unit", "")) == "kt"
        sensing = float(snap.sensing_radius)
        # look-ahead of the conflict lines and length of the speed vectors: 2 min / 1 min for atc (the
        # usual short-term conflict alert horizon); else the time to fly 4 / 1 sensing ranges
        crossing = sensing / typical if typical > 0 else 10.0
        self.lookahead_s = float(self.requested_lookahead if self.requested_lookahead is not None
                                 else 120.0 if atc else 4.0 * crossing)
        self.vector_seconds = float(self.requested_vector_seconds if self.requested_vector_seconds is not None
                                    else 60.0 if atc else crossing)
        legend = self._gui.get("legend")
        if legend is not None:
            legend.content = legend_html(self.vector_seconds)
        return 0 if first else 2

    def _camera_pose_for(self, mode: str, R: float, target: np.ndarray | None,
                         distance: float | None = None) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(position, look_at) of the plan view (straight down, north up) or of the 3D view (50
        degrees down from the south).  Without a target: the whole sector, aimed a little right of
        the centre so that it sits clear of the control panel (which floats over the right)."""
        if target is None:
            target = np.array([0.2 * R, 0.02 * R, 0.0])
            # fits 1.2 R above and below the target (the north marker included)
            distance = 1.2 * R / math.tan(0.5 * CAMERA_FOV)
        distance = float(distance if distance is not None else 1.2 * R / math.tan(0.5 * CAMERA_FOV))
        x, y = float(target[0]), float(target[1])
        if mode == "3d":
            position = (x, y - distance * math.cos(OBLIQUE_ELEVATION), distance * math.sin(OBLIQUE_ELEVATION))
        else:                      # a hair south of straight down: the screen's up is north
            position = (x, y - 1e-3 * distance, distance)
        return position, (x, y, 0.0)

    @staticmethod
    def _split(snap) -> tuple[np.ndarray, np.ndarray]:
        obstacle = np.isin(np.asarray(snap.mode, dtype=object), OBSTACLE_MODES)
        return np.flatnonzero(~obstacle), np.flatnonzero(obstacle)

    def _set_lines(self, owner: Any, attr: str, scene: Any, name: str, segments: np.ndarray, colors,
                   thickness: float) -> None:
        """One line-segments node kept in ``owner.<attr>``: updated in place when its shape allows
        (a new node costs far more than new points), re-created otherwise; hidden when empty."""
        handle = getattr(owner, attr)
        n = segments.shape[0]
        if n == 0:
            if handle is not None and handle.visible:
                handle.visible = False
            return
        colors = np.asarray(colors, dtype=np.uint8)
        # pad to a power-of-two capacity with zero-length segments (on an existing vertex), so that a
        # changing count (LoS pairs, threats, trails) rarely changes the node's shape
        capacity = max(16, 1 << max(0, n - 1).bit_length())
        if capacity > n:
            pad = np.repeat(segments[:1, :1, :], 2, axis=1)
            segments = np.concatenate([segments, np.repeat(pad, capacity - n, axis=0)])
            if colors.ndim == 3:
                colors = np.concatenate([colors, np.repeat(colors[:1], capacity - n, axis=0)])
        if handle is not None and handle.points.shape == segments.shape and handle.colors.shape == colors.shape:
            handle.points = segments
            if not np.array_equal(handle.colors, colors):
                handle.colors = colors
            if not handle.visible:
                handle.visible = True
            return
        if handle is not None:
            handle.remove()
        setattr(owner, attr, scene.add_line_segments(name, segments, colors, thickness=thickness,
                                                     thickness_units="screen"))

    def _lines(self, attr: str, name: str, segments: np.ndarray, colors, thickness: float) -> None:
        self._set_lines(self, attr, self.server.scene, name, segments, colors, thickness)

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
        rebuild = mode != self.mode or n != self._aircraft_n
        if mode == "mesh":
            positions[:, 2] = 0.08 * scales
            wxyzs = heading_quaternions(np.asarray(snap.heading_rad)[rows])
            vector_scales = self._vector_scales(snap, rows, scales)
            if rebuild:
                for name in ("_aircraft", "_vectors", "_separation"):
                    if getattr(self, name) is not None:
                        getattr(self, name).remove()
                vertices, faces = aircraft_mesh()
                self._aircraft = scene.add_batched_meshes_simple(
                    "/aircraft", vertices, faces, batched_wxyzs=wxyzs, batched_positions=positions,
                    batched_scales=scales, batched_colors=mesh_colors(colors), lod="off", cast_shadow=False,
                    receive_shadow=False, side="double")
                self._aircraft.on_click(self._on_aircraft_click)
                under = positions.copy()
                under[:, 2] = 0.004 * R
                vertices, faces = speed_vector_mesh()
                self._vectors = scene.add_batched_meshes_simple(
                    "/vectors", vertices, faces, batched_wxyzs=wxyzs, batched_positions=under,
                    batched_scales=vector_scales, batched_colors=mesh_colors(colors), lod="off",
                    cast_shadow=False, receive_shadow=False, side="double")
                vertices, faces = ring_mesh()
                ring_scales = np.maximum(np.asarray(snap.radius, dtype=np.float32)[rows], 1e-6)
                self._separation = scene.add_batched_meshes_simple(
                    "/separation", vertices, faces, batched_wxyzs=wxyzs, batched_positions=under,
                    batched_scales=ring_scales, batched_colors=mesh_colors(colors), lod="off",
                    cast_shadow=False, receive_shadow=False, side="double", opacity=0.8)
                self.mode, self._aircraft_n = mode, n
                self._last_colors, self._last_scales, self._last_vector_scales = colors, scales, vector_scales
                return
            under = positions.copy()
            under[:, 2] = 0.004 * R
            self._aircraft.batched_positions = positions
            self._aircraft.batched_wxyzs = wxyzs
            self._vectors.batched_positions = under
            self._vectors.batched_wxyzs = wxyzs
            self._separation.batched_positions = under
            if self._last_scales is None or not np.array_equal(scales, self._last_scales):
                self._aircraft.batched_scales = scales
                self._separation.batched_scales = np.maximum(np.asarray(snap.radius, dtype=np.float32)[rows], 1e-6)
                self._last_scales = scales
            last = self._last_vector_scales
            if last is None or np.max(np.abs(vector_scales[:, 0] - last[:, 0]), initial=0.0) > 0.01 * self._symbol:
                self._vectors.batched_scales = vector_scales     # only when a vector grew or shrank visibly
                self._last_vector_scales = vector_scales
            if self._last_colors is None or not np.array_equal(colors, self._last_colors):
                linear = mesh_colors(colors)
                self._aircraft.batched_colors = linear
                self._vectors.batched_colors = linear
                self._separation.batched_colors = linear
                self._last_colors = colors
            return
        positions[:, 2] = 0.01 * R
        if rebuild:
            for name in ("_aircraft", "_vectors", "_separation"):
                if getattr(self, name) is not None:
                    getattr(self, name).remove()
                    setattr(self, name, None)
            self._aircraft = scene.add_point_cloud(
                "/aircraft", positions, colors, point_size=float(2.0 * np.median(scales)) if n else 1.0,
                point_shape="circle", precision="float32", point_shading="flat")
            self.mode, self._aircraft_n = mode, n
            self._last_colors, self._last_scales = colors, scales
            return
        self._aircraft.points = positions
        if self._last_colors is None or not np.array_equal(colors, self._last_colors):
            self._aircraft.colors = colors
            self._last_colors = colors

    def _vector_scales(self, snap, rows: np.ndarray, scales: np.ndarray) -> np.ndarray:
        """(M, 3) per-axis scales of the predicted-track bars: speed x vector_seconds long, a tenth
        of the symbol wide."""
        out = np.empty((rows.size, 3), dtype=np.float32)
        out[:, 0] = np.maximum(speeds_per_second(snap)[rows] * self.vector_seconds, 1e-6)
        out[:, 1] = 0.09 * scales
        out[:, 2] = 1.0
        return out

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
        flying &= np.asarray(snap.status, dtype=object)[rows] != "holding"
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
        cs = self.shown_callsigns
        relaid = self._trail_hist is not None and not (cs is self._trail_cs or np.array_equal(cs, self._trail_cs))
        if relaid:
            # the row layout changed (exits / spawns): carry trails over by callsign, and redraw now,
            # so that the trail of an aircraft that left goes with it
            _, new_i, old_i = np.intersect1d(cs.astype(str), self._trail_cs.astype(str), return_indices=True)
            hist = np.zeros((self._trail_hist.shape[0], cs.size, 2), dtype=np.float32)
            valid = np.zeros((self._trail_hist.shape[0], cs.size), dtype=bool)
            hist[:, new_i] = self._trail_hist[:, old_i]
            valid[:, new_i] = self._trail_valid[:, old_i]
            self._trail_hist, self._trail_valid, self._trail_cs = hist, valid, cs
        due = t - self._trail_last_t >= self._trail_dt and self._pushes_since_trail >= 3
        if not due and not relaid:
            return
        if due:
            self._trail_last_t = t
            self._pushes_since_trail = 0
            pos = np.asarray(snap.position, dtype=np.float32)[self._aircraft_rows]
            K = self.TRAIL_SAMPLES
            if self._trail_hist is None:
                self._trail_hist = np.zeros((0, cs.size, 2), dtype=np.float32)
                self._trail_valid = np.zeros((0, cs.size), dtype=bool)
                self._trail_cs = cs
            self._trail_hist = np.concatenate([self._trail_hist, pos[None]], axis=0)[-K:]
            self._trail_valid = np.concatenate([self._trail_valid, np.ones((1, cs.size), dtype=bool)], axis=0)[-K:]
        segments = trail_segments(self._trail_hist, self._trail_valid, z=0.002 * self._sector_radius)
        self._lines("_trails", "/trails", segments, _rgb((110, 140, 170)), 1.2)

    def refresh_conflicts(self, snap: Any = None) -> Conflicts:
        """Search the predicted conflicts of a snapshot (default: the last one drawn) and keep them
        with the snapshot's callsigns.  Runs on its own thread (:meth:`_run_conflicts`), so that a
        search over thousands of aircraft never delays the position pushes; tests call it directly."""
        snap = snap if snap is not None else self._snap
        if snap is None:
            return self.conflicts
        t0 = time.perf_counter()
        # above MESH_LIMIT only the losses of separation (a look-ahead of 0)
        lookahead = 0.0 if self.mode == "points" else self.lookahead_s
        found = predicted_conflicts(np.asarray(snap.position, dtype=np.float64), velocities(snap),
                                    np.asarray(snap.radius, dtype=np.float64), lookahead)
        with self._lock:
            self.conflicts, self._conflict_callsigns = found, np.asarray(snap.callsign)
            self._conflict_version = getattr(snap, "version", self._last_version)
            self._conflict_at = time.perf_counter()
        self.last_conflict_ms = (time.perf_counter() - t0) * 1000.0
        with self._lock:
            self._dirty = True                 # drawn by the next regular push
        return found

    def _run_conflicts(self) -> None:
        """The conflict search's own loop: at most ``conflict_hz``, and never more than about a
        sixth of one core (the period grows with the search's cost)."""
        searched = None
        while not self._stop.is_set():
            period = max(self.conflict_period, 5.0 * self.last_conflict_ms / 1000.0)
            snap = self._snap
            version = None if snap is None else (getattr(snap, "version", None), getattr(snap, "time", None),
                                                  self._static_key)
            if snap is not None and version != searched:
                try:
                    self.refresh_conflicts(snap)
                    searched = version
                except Exception as error:     # never let the thread die
                    self._record_error(error)
            self._stop.wait(period)

    def _conflicts_for(self, snap) -> Conflicts:
        """The last conflict search, as rows of this snapshot (remapped by callsign when aircraft
        came or went since; pairs with an aircraft that left are dropped)."""
        with self._lock:
            c, cached = self.conflicts, self._conflict_callsigns
        callsign = np.asarray(snap.callsign)
        if cached is None or c.size == 0:
            return Conflicts.empty()
        if cached is callsign or (cached.shape == callsign.shape and np.array_equal(cached, callsign)):
            return c
        names = callsign.astype(str)
        if names.size == 0:
            return Conflicts.empty()
        order = np.argsort(names, kind="stable")
        sorted_names, cached_names = names[order], cached.astype(str)

        def rows_of(old_rows: np.ndarray) -> np.ndarray:
            """Rows of this snapshot with the callsigns of those rows of the searched one (-1: gone)."""
            wanted = cached_names[old_rows]
            at = np.minimum(np.searchsorted(sorted_names, wanted), sorted_names.size - 1)
            return np.where(sorted_names[at] == wanted, order[at], -1)

        first, second = rows_of(c.first), rows_of(c.second)
        keep = (first >= 0) & (second >= 0)
        return Conflicts(first[keep], second[keep], c.time[keep], c.distance[keep], c.entry[keep])

    def _update_conflicts(self, snap) -> None:
        """The lines joining every LoS pair (magenta) and every predicted conflict (orange), at the
        present positions, from the last conflict search."""
        c = self._conflicts_for(snap)
        position = np.asarray(snap.position, dtype=np.float64)
        radius = np.asarray(snap.radius, dtype=np.float64)
        gap = np.hypot(*(position[c.second] - position[c.first]).T) if c.size else np.zeros(0)
        los = gap < radius[c.first] + radius[c.second]
        predicted = np.flatnonzero(~los)
        predicted = predicted[np.argsort(c.entry[predicted], kind="stable")][:MAX_CONFLICT_LINES]
        keep = np.concatenate([np.flatnonzero(los), predicted])
        self.los_pairs, self.predicted_pairs = int(los.sum()), int((~los).sum())
        self._drawn_conflicts = c
        segments = pair_segments(position, c.first[keep], c.second[keep], z=0.012 * self._sector_radius)
        colors = np.where(los[keep][:, None, None], np.array(_rgb(LOS_COLOR)), np.array(_rgb(CONFLICT_COLOR)))
        self._lines("_pair_lines", "/conflict_lines", segments,
                    np.ascontiguousarray(np.broadcast_to(colors, (keep.size, 2, 3)), dtype=np.uint8), 2.0)

    def _update_alerts(self, snap) -> None:
        in_los = np.flatnonzero(np.asarray(snap.in_los, dtype=bool))
        R = self._sector_radius
        pos = np.asarray(snap.position, dtype=np.float64)[in_los]
        ring = display_size(np.asarray(snap.radius)[in_los], R) * 1.6
        segments = circle_segments(pos, ring, 24, z=0.01 * R) if in_los.size else np.zeros((0, 2, 3), np.float32)
        self._lines("_alerts", "/alerts", segments, _rgb(LOS_COLOR), 2.5)

    def _update_selection(self, view: ClientView, snap) -> None:
        """The tab's selection: its ring, its sensing ring and lines to its close threat set."""
        scene = view.scene
        if scene is None:
            return
        with view.lock:
            callsign = view.selected
        row = None if callsign is None else snap.row(callsign)
        if row is None:
            if view.selection_lines is not None and view.selection_lines.visible:
                view.selection_lines.visible = False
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
        self._set_lines(view, "selection_lines", scene, f"{view.prefix}/selection", np.concatenate(parts),
                        np.ascontiguousarray(np.concatenate(colors)), 2.0)

    def _show_separation(self, view: ClientView, on: bool) -> None:
        """Show or hide the shared separation circles for one tab only: a client-scoped empty node
        of the same name shadows the shared one for that tab (viser's scoping rule); removing it
        shows the shared node again."""
        with view.lock:
            view.separation_on = bool(on)
        scene = view.scene
        if scene is None or self.server is None or scene is self.server.scene:
            return
        if not on and view.separation_shadow is None:
            view.separation_shadow = scene.add_frame("/separation", show_axes=False)
        elif on and view.separation_shadow is not None:
            view.separation_shadow.remove()
            view.separation_shadow = None

    # ------------------------------------------------------------------ data blocks, scale bar (per tab)
    def refresh_labels(self, views: list[ClientView] | None = None) -> float:
        """Lay out and send every tab's data blocks, leader lines and scale bar; returns the cost in ms."""
        snap = self._snap
        if self.server is None or snap is None:
            return 0.0
        t0 = time.perf_counter()
        with self._push_lock:
            for view in (self.views() if views is None else views):
                if view.client_id not in self._views:        # the tab went meanwhile
                    continue
                try:
                    self._refresh_view_labels(view, snap)
                except Exception as error:      # one tab's trouble never stops the others
                    self._record_error(error)
        self._last_labels = time.perf_counter()
        cost = (self._last_labels - t0) * 1000.0
        self.last_label_ms = cost
        self.mean_label_ms = cost if self.mean_label_ms == 0.0 else 0.9 * self.mean_label_ms + 0.1 * cost
        return cost

    def _related_rows(self, view: ClientView, snap) -> np.ndarray:
        """Snapshot rows that matter to this tab's selection: the selected aircraft, its close
        threats and its predicted conflicts (labelled before any other)."""
        with view.lock:
            callsign = view.selected
        row = None if callsign is None else snap.row(callsign)
        if row is None:
            return np.zeros(0, dtype=np.int64)
        owner, other = np.asarray(snap.threat_owner), np.asarray(snap.threat_other)
        threats = other[owner == row] if owner.size else np.zeros(0, dtype=np.int64)
        c = self._drawn_conflicts
        partners = np.concatenate([c.second[c.first == row], c.first[c.second == row]]) if c.size else threats[:0]
        return np.unique(np.concatenate([[row], threats, partners]).astype(np.int64))

    def _refresh_view_labels(self, view: ClientView, snap) -> None:
        scene = view.scene
        with view.lock:
            view.labels_dirty = False
            mode = view.blocks_mode
            callsign = view.selected
        if scene is None:
            return
        camera = view.camera_pose()
        rows = self._aircraft_rows
        if camera is None or rows.size == 0:
            self._show_labels(view, np.zeros(0, dtype=str), np.zeros((0, 3)), np.zeros((0, 2, 3), np.float32))
            return
        R = self._sector_radius
        z = 0.02 * R
        points = np.zeros((rows.size, 3))
        points[:, :2] = np.asarray(snap.position, dtype=np.float64)[rows]
        points[:, 2] = z
        u, v, depth = project(points, camera)
        margin = 40.0
        visible = (depth > 0) & (u > -margin) & (u < camera.width + margin) & (v > -margin) & (v < camera.height + margin)
        # the tab's selection always gets its block; its threats and conflicts come first after it
        position_of_row = np.full(len(snap.callsign), -1, dtype=np.int64)
        position_of_row[rows] = np.arange(rows.size)
        row = None if callsign is None else snap.row(callsign)
        forced = np.zeros(rows.size, dtype=bool)
        if row is not None and position_of_row[row] >= 0 and visible[position_of_row[row]]:
            forced[position_of_row[row]] = True
        related = np.zeros(rows.size, dtype=bool)
        related_index = position_of_row[self._related_rows(view, snap)]
        related[related_index[related_index >= 0]] = True
        if mode == "off" or self.mode == "points":       # the selected aircraft only
            candidates = np.flatnonzero(forced)
        else:
            candidates = np.flatnonzero(visible)
        # importance: the selection's threats and conflicts, then nearest to where the camera looks
        target = camera.look_at[:2]
        distance = np.hypot(points[candidates, 0] - target[0], points[candidates, 1] - target[1])
        order = candidates[np.lexsort((distance, ~related[candidates]))]
        callsigns = np.asarray(snap.callsign).astype(str)[rows]
        tag_chars = np.char.str_len(callsigns)
        unable = getattr(snap, "unable", None)
        unable = np.zeros(rows.size, dtype=bool) if unable is None else np.asarray(unable, dtype=bool)[rows]
        block_chars = np.maximum(tag_chars + 5 + len(UNABLE_SUFFIX) * unable, 11)
        lines = 3 if getattr(snap, "altitude", None) is not None else 2
        # the layout is kept (labels just follow their aircraft) while the camera, the selection, the
        # mode and the aircraft shown stay the same, for up to LAYOUT_REUSE_S and LAYOUT_REUSE_PX
        key = (camera.wxyz.tobytes(), camera.position.tobytes(), camera.width, camera.height, callsign, mode,
               self.mode)
        kept = view.layout
        now = time.perf_counter()
        reuse = kept is not None and kept["key"] == key and now - kept["at"] < LAYOUT_REUSE_S and \
            kept["callsigns"].shape == callsigns.shape and np.array_equal(kept["callsigns"], callsigns)
        if reuse:
            chosen = np.concatenate([kept["blocks"], kept["tags"]])
            moved = np.max(np.abs(np.concatenate([u[chosen] - kept["u"], v[chosen] - kept["v"]])), initial=0.0)
            reuse = bool(moved < LAYOUT_REUSE_PX)
        if reuse:
            blocks, tags = kept["blocks"], kept["tags"]
            b_left, b_bottom = u[blocks] + kept["dx"][:blocks.size], v[blocks] + kept["dy"][:blocks.size]
            t_left, t_bottom = u[tags] + kept["dx"][blocks.size:], v[tags] + kept["dy"][blocks.size:]
        else:
            blocks, b_left, b_bottom, tags, t_left, t_bottom = declutter(
                u, v, order, forced, block_chars, tag_chars, block_lines=lines, max_blocks=self.MAX_BLOCKS,
                max_tags=0 if mode == "off" or self.mode == "points" else self.MAX_TAGS, blocks=mode == "auto",
                occupied=self._furniture_cells(camera))
            chosen = np.concatenate([blocks, tags])
            view.layout = {"key": key, "at": now, "callsigns": callsigns, "blocks": blocks, "tags": tags,
                           "u": u[chosen], "v": v[chosen], "dx": np.concatenate([b_left, t_left]) - u[chosen],
                           "dy": np.concatenate([b_bottom, t_bottom]) - v[chosen]}
        block_rows = rows[blocks]
        altitude = getattr(snap, "altitude", None)
        texts = np.concatenate([
            data_block_texts(callsigns[blocks], np.asarray(snap.priority)[block_rows],
                             np.asarray(snap.mode)[block_rows], np.asarray(snap.speed)[block_rows],
                             np.asarray(snap.heading)[block_rows], str(getattr(snap, "speed_unit", "")),
                             None if altitude is None else np.asarray(altitude)[block_rows],
                             unable[blocks]),
            callsigns[tags]]) if blocks.size + tags.size else np.zeros(0, dtype=str)
        chosen = np.concatenate([blocks, tags])
        left = np.concatenate([b_left, t_left])
        bottom = np.concatenate([b_bottom, t_bottom])
        # the label's bottom-left corner in the world: the same screen offset at the aircraft's depth
        anchors = screen_offset_points(points[chosen], camera, depth[chosen], left - u[chosen], v[chosen] - bottom)
        # leader: from the aircraft to the label's nearest corner
        block_w, block_h = label_size_px(block_chars[blocks], lines)
        tag_w, tag_h = label_size_px(tag_chars[tags], 1)
        widths, heights = np.concatenate([block_w, tag_w]), np.concatenate([block_h, tag_h])
        corner_x = np.where(left >= u[chosen], left, left + widths)
        corner_y = np.where(bottom <= v[chosen], bottom, bottom - heights)
        ends = screen_offset_points(points[chosen], camera, depth[chosen], corner_x - u[chosen], v[chosen] - corner_y)
        leaders = np.empty((chosen.size, 2, 3), dtype=np.float32)
        leaders[:, 0] = points[chosen]
        leaders[:, 1] = ends
        self._show_labels(view, texts, anchors, leaders, tolerance=0.5 * float(camera.world_per_pixel(camera.distance)))
        view.block_callsigns = callsigns[blocks].astype(object)
        view.tag_callsigns = callsigns[tags].astype(object)
        view.block_texts = texts[:blocks.size]
        view.label_boxes = np.column_stack([left, bottom - heights, left + widths, bottom])
        self._update_scale_bar(view, camera, snap)

    def _furniture_cells(self, camera: CameraPose) -> Occupancy:
        """The screen cells under the range-ring labels and the north marker's "N", for this camera."""
        anchors, chars, centred = self._furniture_labels
        if anchors.shape[0] == 0:
            return Occupancy()
        u, v, depth = project(anchors, camera)
        width, height = label_size_px(chars, 1)
        left = np.where(centred, u - 0.5 * width, u)
        good = depth > 0
        return fixed_occupancy(np.where(good, left, np.nan), v - height, left + width, v)

    def _show_labels(self, view: ClientView, texts: np.ndarray, anchors: np.ndarray, leaders: np.ndarray,
                     tolerance: float = 0.0) -> None:
        """Send a tab's labels through its pool: a label node is created only when the pool grows;
        otherwise only the texts that changed, the positions that moved by more than ``tolerance``
        (scene units: about half a pixel) and the visibilities that changed are sent.  (Labels are
        one viser node each: this loop runs over the labels that changed, at the label rate.)"""
        scene = view.scene
        needed = int(texts.size)
        client = view.client
        texts = texts.astype(str)
        pool = len(view.labels)
        if view.label_positions.shape[0] < max(needed, pool):
            grown = np.full((max(needed, pool), 3), np.nan)
            grown[:view.label_positions.shape[0]] = view.label_positions
            view.label_positions = grown
        sent = view.label_positions[:needed]
        moved = ~(np.abs(sent - anchors).max(axis=1, initial=0.0) <= tolerance) if needed else np.zeros(0, bool)
        shown = np.asarray(view.label_visible[:min(needed, pool)] + [False] * max(0, needed - pool), dtype=bool)
        old_texts = np.asarray(view.label_texts[:min(needed, pool)] + [""] * max(0, needed - pool), dtype=object)
        changed = old_texts.astype(str) != texts if needed else np.zeros(0, bool)
        atomic = client.atomic() if hasattr(client, "atomic") else self.server.atomic()
        with atomic:
            for k in range(pool, needed):                    # grow the pool (rare: add_label is the costly call)
                view.labels.append(scene.add_label(f"{view.prefix}/blocks/{k}", texts[k],
                                                   position=tuple(anchors[k]), anchor="bottom-left",
                                                   font_screen_scale=LABEL_SCALE))
                view.label_texts.append(texts[k])
                view.label_visible.append(True)
            for k in np.flatnonzero(changed[:pool]):         # labels in use: texts that changed
                view.labels[k].text = texts[k]
                view.label_texts[k] = texts[k]
            for k in np.flatnonzero(moved[:pool]):           # positions that moved
                view.labels[k].position = anchors[k]
            for k in np.flatnonzero(~shown[:pool]):
                view.labels[k].visible = True
                view.label_visible[k] = True
            for k in range(needed, pool):                    # the rest of the pool: hidden
                if view.label_visible[k]:
                    view.labels[k].visible = False
                    view.label_visible[k] = False
            view.label_positions[:needed] = anchors
            self._set_lines(view, "leaders", scene, f"{view.prefix}/leaders", leaders, _rgb(LEADER_COLOR), 1.0)

    def _update_scale_bar(self, view: ClientView, camera: CameraPose, snap) -> None:
        """A bar of a round length near the bottom-left corner of the tab's canvas, on the ground."""
        scene = view.scene
        corner = camera.ground_point(0.06 * camera.width, 0.9 * camera.height)
        if corner is None:
            if view.scale_lines is not None:
                view.scale_lines.visible = False
            if view.scale_label is not None:
                view.scale_label.visible = False
            return
        rotation = camera.rotation
        along = rotation[:2, 0]
        if np.linalg.norm(along) < 1e-6:
            return
        along = along / np.linalg.norm(along)
        across = np.array([-along[1], along[0]])                 # 90 degrees left of the bar: "up" on screen
        depth = float((corner - camera.position) @ rotation[:, 2])
        per_pixel = float(camera.world_per_pixel(depth))
        length = nice_length(160.0 * per_pixel)                  # at most ~160 px long
        unit = str(getattr(snap, "length_unit", ""))
        R = self._sector_radius
        segments = scale_bar_segments(corner[:2], along, across, length, 6.0 * per_pixel, z=0.01 * R)
        self._set_lines(view, "scale_lines", scene, f"{view.prefix}/scale_bar", segments, _rgb(SCALE_COLOR), 2.0)
        text = f"{length:g} {unit}".strip()
        middle = corner[:2] + 0.5 * length * along + 9.0 * per_pixel * across
        position = (float(middle[0]), float(middle[1]), 0.01 * R)
        if view.scale_label is None:
            view.scale_label = scene.add_label(f"{view.prefix}/scale_label", text, position=position,
                                               anchor="bottom-center", font_screen_scale=LABEL_SCALE)
        else:
            if view.scale_label.text != text:
                view.scale_label.text = text
            view.scale_label.position = position
            if not view.scale_label.visible:
                view.scale_label.visible = True
        view.scale_text = text

    # ------------------------------------------------------------------ heat map (per tab)
    def refresh_field(self, due_only: bool = False) -> None:
        """The Phi heat map of every tab that has it on (``due_only``: those not refreshed for a
        field period)."""
        now = time.perf_counter()
        with self._push_lock:
            for view in self.views():
                with view.lock:
                    on = view.field_on
                if due_only and (not on or now - view.last_field < self.field_period):
                    if not on and view.field_image is not None and view.field_image.visible:
                        view.field_image.visible = False
                    continue
                view.last_field = now
                try:
                    self._refresh_field(view)
                except Exception as error:
                    self._record_error(error)

    def _refresh_field(self, view: ClientView) -> None:
        with view.lock:
            callsign, on = view.selected, view.field_on and not self.read_only
        scene = view.scene
        if not on or callsign is None or scene is None:
            if view.field_image is not None:
                view.field_image.visible = False
            if not on:
                self._set_view_text(view, "field", "")
            return
        try:
            grid = self.service.field(callsign, size=self.field_size)
        except (KeyError, ValueError) as error:
            self._set_view_text(view, "field", f"Phi map: {_error_text(error)}")
            if view.field_image is not None:
                view.field_image.visible = False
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
        view.field_image = scene.add_image(f"{view.prefix}/phi_field", rgba, width, height, format="png",
                                           position=center, cast_shadow=False, receive_shadow=False)
        finite = phi[np.isfinite(phi)]
        self._set_view_text(view, "field", f"Phi map of **{callsign}** ({phi.shape[1]}×{phi.shape[0]}, coloured by "
                            f"rank: dark = low): min {_fmt(finite.min() if finite.size else float('nan'))}, "
                            f"median {_fmt(np.median(finite) if finite.size else float('nan'))}")

    def _toggle_field(self, on: bool, client_id: int | None = None) -> None:
        """The Phi heat map on or off in one tab (``client_id=None``: the headless view, every tab and
        the default of new tabs)."""
        on = bool(on) and not self.read_only
        views = [self.view(client_id)] if client_id is not None else [self._default, *self.views()]
        for view in views:
            with view.lock:
                view.field_on = on
                view.last_field = 0.0
            checkbox = view.gui.get("field_on")
            if checkbox is not None and checkbox.value != on:
                checkbox.value = on           # (its callback comes back here with the same value: no-op)
            if not on:
                with self._push_lock:
                    if view.field_image is not None:
                        view.field_image.visible = False
                self._set_view_text(view, "field", "")
        self._last_field = 0.0
        self._wake.set()

    # ------------------------------------------------------------------ selection
    def select(self, callsign: str | None, client_id: int | None = None, *, origin: str = "api",
               centre: bool = False) -> None:
        """Select an aircraft in one tab (``client_id``), or -- ``client_id=None``, a programmatic
        call -- in the headless view and every tab (the default for tabs that connect later)."""
        callsign = None if callsign in (None, "", NO_SELECTION) else str(callsign)
        views = [self.view(client_id)] if client_id is not None else [self._default, *self.views()]
        for view in views:
            self._select_in(view, callsign, origin, centre)
        self._last_selected = callsign
        self._last_panel = 0.0
        self.request_redraw()

    def _select_in(self, view: ClientView, callsign: str | None, origin: str, centre: bool = False) -> None:
        view.set_selected(callsign, origin)
        self._last_selected = callsign
        dropdown = view.gui.get("callsign")
        if dropdown is not None:
            value = callsign if callsign in dropdown.options else NO_SELECTION
            if dropdown.value != value:
                dropdown.value = value
        self._refresh_view_panel(view, self._snap)
        if centre and callsign is not None:
            self._centre_on(view, callsign)
        self._wake.set()

    def _centre_on(self, view: ClientView, callsign: str) -> None:
        """Move the tab's camera rigidly so that it looks at the aircraft (same height and angle)."""
        snap = self._snap
        row = None if snap is None else snap.row(callsign)
        camera = getattr(view.client, "camera", None)
        if row is None or camera is None:
            return
        target = np.zeros(3)
        target[:2] = np.asarray(snap.position, dtype=np.float64)[row]
        try:
            offset = np.asarray(camera.position) - np.asarray(camera.look_at)
            camera.position = target + offset        # moves position and look-at together
            camera.look_at = target
        except (AssertionError, ValueError):        # no camera report yet
            pass

    def select_instance(self, index: int | None, client_id: int | None = None) -> str | None:
        """Select the aircraft drawn as instance ``index`` of the batched mesh (a click)."""
        if index is None or not 0 <= int(index) < self.shown_callsigns.size:
            return None
        callsign = str(self.shown_callsigns[int(index)])
        if client_id is None:
            self.select(callsign, origin="viewer")
        else:
            self._select_in(self.view(client_id), callsign, "viewer")
            self._last_panel = 0.0
            self.request_redraw()
        return callsign

    def select_at(self, ray_origin, ray_direction, client_id: int | None = None) -> str | None:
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
        return self.select_instance(best, client_id)

    def _on_aircraft_click(self, event) -> None:
        client_id = getattr(event, "client_id", None)
        if client_id is not None and client_id not in self._views:
            client_id = None

        def pick():
            if event.instance_index is not None:
                return self.select_instance(event.instance_index, client_id)
            return self.select_at(event.ray_origin, event.ray_direction, client_id)
        self._guarded(event, "select", pick)

    def _on_obstacle_click(self, event) -> None:
        view = self._view_of(event)

        def pick():
            index = event.instance_index
            if index is not None and 0 <= index < self._obstacle_callsigns.size:
                if view.headless:
                    self.select(str(self._obstacle_callsigns[index]), origin="viewer")
                else:
                    self._select_in(view, str(self._obstacle_callsigns[index]), "viewer")
                    self.request_redraw()
        self._guarded(event, "select", pick)

    def _find(self, text: str, view: ClientView | None = None) -> None:
        view = view or self._default
        text = text.strip()
        if not text:
            return
        try:
            detail = self.service.aircraft_detail(text)
        except KeyError:                 # typing in progress: no notification per keystroke
            self._set_view_text(view, "selected", f"no aircraft **{text}** in the sector")
            return
        name = str(detail.get("callsign", text))
        if view.headless:
            self.select(name, origin="viewer")
        else:
            self._select_in(view, name, "viewer", centre=True)

    def _world_changed(self, snap, new_sector: bool) -> None:
        """Another scenario (or the same one again): every tab keeps its selection only if that
        callsign is still in the sector; Find boxes and messages are cleared; cameras go to the new
        sector's default view when the sector changed."""
        present = set(np.asarray(snap.callsign).astype(str).tolist())
        for view in [self._default, *self.views()]:
            with view.lock:
                callsign = view.selected
            if callsign is not None and callsign not in present:
                view.set_selected(None, "load")
                if view is self._default or self._last_selected == callsign:
                    self._last_selected = None
            find = view.gui.get("find")
            if find is not None and find.value:
                find.value = ""
            self._set_view_text(view, "message", "")
            view.panel_cache.pop("options", None)
            if new_sector and not view.headless:
                self._set_camera(view, view.camera_mode, reset=True)
        self._last_panel = 0.0

    # ------------------------------------------------------------------ the link with a console tab
    def link_state(self, link_id: str) -> dict[str, Any]:
        """What a console tab's viewer shows: {"link", "connected", "selected", "seq", "origin"};
        ``connected`` is False while no viewer tab is linked to it (yet)."""
        with self._lock:
            view = self._links.get(link_id)
        if view is None:
            return {"link": link_id, "connected": False, "selected": None, "seq": 0, "origin": "none"}
        return view.state()

    def link_select(self, link_id: str, callsign: str | None, centre: bool = True) -> dict[str, Any]:
        """A row clicked in a console tab: select (and centre) that aircraft in its linked viewer
        tab.  NotFoundError (HTTP 404) for an unknown link or a callsign not in the sector."""
        with self._lock:
            view = self._links.get(link_id)
        if view is None:
            raise NotFoundError("link", f"no viewer tab is linked to console link {link_id!r} (yet)")
        if callsign is not None:
            snap = self._snap if self._snap is not None else self.service.snapshot()
            if snap.row(callsign) is None:
                raise NotFoundError("callsign", f"no aircraft {callsign!r} in the sector")
        self._select_in(view, callsign, "console", centre=centre)
        self._last_panel = 0.0
        self.request_redraw()
        return view.state()

    # ------------------------------------------------------------------ camera (per tab)
    def _set_camera(self, view: ClientView, mode: str, reset: bool = False) -> None:
        """The tab's camera in plan view (straight down, north up) or 3D view (50 degrees down from
        the south), around where it looks now; ``reset``: the whole sector."""
        mode = "3d" if mode.lower() in ("3d", "oblique") else "plan"
        with view.lock:
            view.camera_mode = mode
            view.labels_dirty = True
        camera = getattr(view.client, "camera", None)
        if camera is None:
            return
        R = self._sector_radius
        target, distance = None, None
        if not reset:
            try:
                target = np.asarray(camera.look_at, dtype=np.float64).copy()
                distance = float(np.linalg.norm(np.asarray(camera.position) - target))
                target[2] = 0.0
            except (AssertionError, AttributeError):
                target = None
        position, look_at = self._camera_pose_for(mode, R, target, distance)
        try:
            camera.up_direction = (0.0, 0.0, 1.0)
            camera.position = position          # rigid move first, then aim
            camera.look_at = look_at
        except (AssertionError, ValueError):    # the tab has not reported its camera yet
            pass

    # ------------------------------------------------------------------ commands (through the service)
    def _refuse_if_read_only(self, what: str) -> None:
        if self.read_only:
            raise ValueError(f"{what}: this view is read-only (a recorded run is replayed; nothing can change)")

    def _selected_of(self, client_id: int | None) -> str | None:
        view = self.view(client_id) if client_id is None or client_id in self._views else self._default
        with view.lock:
            return view.selected

    def set_priority(self, priority: int | str, callsign: str | None = None, client_id: int | None = None) -> dict:
        """Set the class of an aircraft (default: the tab's selection); the value is validated like
        the REST API's PATCH body (FieldError naming ``priority``), never clamped."""
        self._refuse_if_read_only("set class")
        callsign = callsign or self._selected_of(client_id)
        if callsign is None:
            raise ValueError("no aircraft selected")
        value = parse_typed_class(priority)
        result = self.service.patch_aircraft(callsign, priority=value, source="viewer")
        self.request_redraw()
        self._last_panel = 0.0
        return result

    def _check_emergency_means_something(self, callsign: str | None) -> dict[str, Any]:
        """The aircraft's detail; ValueError unless ``callsign`` names one that is not class 0 already."""
        if callsign is None:
            raise ValueError("no aircraft selected")
        detail = self.service.aircraft_detail(callsign)
        if int(detail.get("priority", 1)) == 0:
            raise ValueError(f"{callsign} is already class 0 ({detail.get('mode', 'uncontrolled')}): "
                             "an emergency changes nothing")
        return detail

    def declare_emergency(self, callsign: str | None = None, client_id: int | None = None) -> dict:
        """Class 0 / emergency for an aircraft (default: the tab's selection); refused for an
        aircraft that is already class 0 (emergency, faulty, obstacle): it would mean nothing."""
        self._refuse_if_read_only("emergency")
        callsign = callsign or self._selected_of(client_id)
        self._check_emergency_means_something(callsign)
        result = self.service.patch_aircraft(callsign, priority=0, mode="emergency", source="viewer")
        self.request_redraw()
        self._last_panel = 0.0
        return result

    def notify(self, title: str, body: str, client=None, error: bool = True, view: ClientView | None = None) -> None:
        """A viser notification to one client (or every client) and that tab's message line."""
        target = view or (self._views.get(int(client.client_id)) if client is not None and
                          getattr(client, "client_id", None) in self._views else self._default)
        self._set_view_text(target, "message", f"**{title}:** {body}" if body else "")
        if self.server is None:
            return
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                c.add_notification(title, body, auto_close_seconds=6.0, color="red" if error else "blue")
            except Exception:
                pass

    def _guarded(self, event, what: str, action: Callable[[], Any], view: ClientView | None = None) -> Any:
        """Run a GUI action; service errors become a notification and the tab's message line, never
        an exception in viser's pool.  ``view``: the tab the action belongs to (default: the event's)."""
        view = view or self._view_of(event)
        client = getattr(event, "client", None) or view.client
        try:
            result = action()
        except (KeyError, ValueError) as error:
            self.notify(f"{what} refused", _error_text(error), client, view=view)
            return None
        except Exception as error:          # noqa: BLE001 - reported, not raised
            self._record_error(error)
            self.notify(f"{what} failed", _error_text(error), client, view=view)
            return None
        self._set_view_text(view, "message", "")
        return result

    def _operate(self, event: Any, what: str, may_operate: Callable[[], bool], action: Callable[[], Any],
                 client: Any = None, view: ClientView | None = None) -> Any:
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
        return self._guarded(event, what, action, view)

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
            view = self._views.get(client_id)
        controls = None if view is None else view.controls
        if not controls or not text or self.token is None:
            return False
        if not token_matches(text.strip(), self.token):
            controls["access"].content = READ_ONLY_TEXT + " (that is not the operator token)"
            return False
        with self._lock:
            self._operators.add(client_id)
        with view.lock:
            view.operator = True
        for name in OPERATOR_CONTROLS:
            controls[name].visible = True
        controls["token"].visible = False
        controls["token"].value = ""           # its callback comes back here with "": no-op
        controls["access"].content = OPERATOR_TEXT
        view.panel_cache.pop("buttons", None)
        self._refresh_view_panel(view, self._snap)
        return True

    def _load(self, name: str) -> None:
        self._refuse_if_read_only("load")
        self.service.load(name, source="viewer")
        self.request_redraw()

    def _clock(self, what: str) -> None:
        self._refuse_if_read_only(what.lower())
        action = {"Play": lambda: self.service.play(source="viewer"),
                  "Pause": lambda: self.service.pause(source="viewer"),
                  "Step": lambda: self.service.step(1, source="viewer"),
                  "Reset": lambda: self.service.reset(source="viewer")}[what]
        action()
        self.request_redraw()

    def _set_run_speed(self, choice: str) -> None:
        self._refuse_if_read_only("speed")
        self.service.set_speed(None if choice == "max" else float(choice), source="viewer")

    def _ask_emergency(self, view: ClientView, callsign: str | None, via: str) -> None:
        """Class 0 is an emergency: ask the tab to confirm (a modal naming the aircraft) before the
        command is sent; the confirmation acts on the aircraft named, not on a later selection."""
        detail = self._check_emergency_means_something(callsign)
        client = view.client
        if client is None or not hasattr(client.gui, "add_modal"):
            self.declare_emergency(callsign)
            return
        if view.modal is not None:
            try:
                view.modal.close()
            except Exception:
                pass
        gui = client.gui
        view.modal = gui.add_modal(f"Declare an emergency for {callsign}?")
        with view.modal:
            gui.add_markdown(f"**{callsign}** (class {detail.get('priority', '–')}, {detail.get('mode', '–')}) "
                             f"becomes **class 0**: it flies direct to its exit and every other aircraft avoids "
                             f"it.  Asked from {via}.")
            confirm = gui.add_button("Confirm emergency", color="red")
            cancel = gui.add_button("Cancel")
        view.gui["confirm"], view.gui["cancel"] = confirm, cancel
        modal = view.modal

        def close() -> None:
            try:
                modal.close()
            except Exception:
                pass
            if view.modal is modal:
                view.modal = None

        def confirmed(event: Any) -> None:
            close()
            self._operate(event, "emergency", lambda: self.may_operate(view.client_id),
                          lambda: self.declare_emergency(callsign, client_id=view.client_id), client, view)

        confirm.on_click(confirmed)
        cancel.on_click(lambda _event: close())

    def _apply_class(self, view: ClientView, text: Any) -> Any:
        """The "Set class" button: validated like the REST API; class 0 goes through the emergency
        confirmation."""
        with view.lock:
            callsign = view.selected
        if callsign is None:
            raise ValueError("no aircraft selected")
        value = parse_typed_class(text)
        if value == 0:
            return self._ask_emergency(view, callsign, "the class box (0 = emergency)")
        return self.set_priority(value, callsign, client_id=view.client_id)

    # ------------------------------------------------------------------ panel: shared part
    def _build_gui(self) -> None:
        gui = self.server.gui
        try:
            gui.configure_theme(dark_mode=True, show_share_button=False, control_width="medium",
                                brand_color=(60, 135, 255))
        except TypeError:
            gui.configure_theme(dark_mode=True)
        g = self._gui
        with self._lock:                        # a restarted viewer: the old clients are gone
            self._views.clear()
            self._links.clear()
            self._operators.clear()
        with gui.add_folder(self.PANEL_TITLE, order=10) as folder:
            self._folders["simulation"] = folder
            g["status"] = gui.add_markdown("…")
            g["metrics"] = gui.add_markdown("")
            self._build_source_panel(gui, g)
        # these two hold only each tab's own elements (client-scoped, nested in the shared folders);
        # the camera buttons come right after the simulation's lines, not at the bottom
        self._folders["view"] = gui.add_folder("View", order=15)
        self._folders["selected"] = gui.add_folder("Selected aircraft", order=20)
        with gui.add_folder("Legend", order=40, expand_by_default=True):
            g["legend"] = gui.add_html(legend_html(self.vector_seconds))
        with gui.add_folder("Viewer", order=50, expand_by_default=False):
            g["perf"] = gui.add_markdown("")

    def _build_source_panel(self, gui: Any, into: dict[str, Any]) -> None:
        """Extra controls and lines under the status lines of the first folder (none here; the
        replay adds its playback controls)."""

    # ------------------------------------------------------------------ panel: one tab's part
    def _build_view_gui(self, view: ClientView) -> None:
        """A new tab's own elements: its world-changing controls (hidden until it enters the token,
        in token mode; none in read-only mode), its selection panel and its view settings."""
        client = view.client
        gui = client.gui
        g, controls = view.gui, view.controls
        operate = not self.read_only
        token_mode = self.token is not None
        with view.lock:
            selected, field_on = view.selected, view.field_on
            blocks_mode, separation_on = view.blocks_mode, view.separation_on
        options = (NO_SELECTION,) + self._dropdown_callsigns
        with self._client_gui_lock:
            if operate:
                with self._folders["simulation"]:
                    if token_mode:
                        controls["token"] = gui.add_text("Operator token", "", hint="the token printed by nfatc "
                                                         "serve; without it this view is read-only")
                        controls["access"] = gui.add_markdown(READ_ONLY_TEXT)
                    self._add_simulation_controls(gui, controls, visible=not token_mode)
            with self._folders["selected"]:
                g["callsign"] = gui.add_dropdown("Callsign", options, initial_value=selected
                                                 if selected in options else NO_SELECTION)
                g["find"] = gui.add_text("Find", "", hint="type a callsign and press enter: selects and centres it")
                g["selected"] = gui.add_markdown("Click an aircraft or pick its callsign.")
                if operate:
                    controls["priority"] = gui.add_text("Class", "", visible=not token_mode,
                                                        hint="1 = highest right of way .. 1000; 0 = emergency "
                                                             "(asks to confirm). Checked like the REST API.")
                    controls["apply"] = gui.add_button("Set class", visible=not token_mode, disabled=True)
                    controls["emergency"] = gui.add_button("Declare emergency", color="red", visible=not token_mode,
                                                           disabled=True, hint="class 0: flies direct to its exit, "
                                                                               "everyone avoids it (asks to confirm)")
                    g["field_on"] = gui.add_checkbox("Phi heat map", field_on,
                                                     hint="the selected aircraft's field (paper Fig. 4)")
                    g["field"] = gui.add_markdown("")
                g["message"] = gui.add_markdown("")
            with self._folders["view"]:
                g["camera"] = gui.add_button_group("Camera", CAMERA_BUTTONS)
                g["blocks"] = gui.add_dropdown("Labels", BLOCK_MODES, initial_value=blocks_mode,
                                               hint="auto: data blocks near the camera target and callsigns where "
                                                    "they fit; callsigns only; off: the selected aircraft only")
                g["separation"] = gui.add_checkbox("Separation circles", separation_on,
                                                   hint="each aircraft's protected radius: overlapping circles = "
                                                        "loss of separation")
                g["link"] = gui.add_markdown("linked to a console tab: rows and this view select together"
                                             if view.link_id else "")
        g["callsign"].on_update(lambda e: e.client is not None and self._guarded(
            e, "select", lambda: self._select_in(view, None if e.target.value == NO_SELECTION else e.target.value,
                                                 "viewer", centre=True), view))
        g["find"].on_update(lambda e: e.client is not None and self._guarded(
            e, "select", lambda: self._find(str(e.target.value), view), view))
        if "field_on" in g:
            g["field_on"].on_update(lambda e: e.client is not None and self._toggle_field(
                bool(e.target.value), view.client_id))
        g["camera"].on_click(lambda e: self._guarded(e, "camera", lambda: self._set_camera(
            view, "plan" if e.target.value == "Plan" else "3d" if e.target.value == "3D" else view.camera_mode,
            reset=e.target.value == "Reset view"), view))
        g["blocks"].on_update(lambda e: e.client is not None and self._set_blocks_mode(view, str(e.target.value)))
        g["separation"].on_update(lambda e: e.client is not None and self._show_separation(view, bool(e.target.value)))
        if operate:
            self._wire_controls(view)
            if token_mode:
                controls["token"].on_update(lambda e: self.enter_token(view.client_id, str(e.target.value)))
        self._refresh_view_panel(view, self._snap)

    def _set_blocks_mode(self, view: ClientView, mode: str) -> None:
        with view.lock:
            view.blocks_mode = mode if mode in BLOCK_MODES else "auto"
            view.labels_dirty = True
        self._wake.set()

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

    def _wire_controls(self, view: ClientView) -> None:
        """The callbacks of one tab's world-changing controls; each checks that tab's authorisation."""
        controls, client = view.controls, view.client

        def may_operate() -> bool:
            return self.may_operate(view.client_id)

        def command(what: str, action: Callable[[], Any]) -> Callable[[Any], Any]:
            return lambda e: self._operate(e, what, may_operate, action, client, view)

        def selected() -> str | None:
            with view.lock:
                return view.selected

        controls["load"].on_click(command("load", lambda: self._load(controls["scenario"].value)))
        controls["clock"].on_click(lambda e: self._operate(e, e.target.value.lower(), may_operate,
                                                           lambda: self._clock(e.target.value), client, view))
        controls["speed"].on_update(lambda e: e.client is not None and self._operate(
            e, "speed", may_operate, lambda: self._set_run_speed(str(e.target.value)), client, view))
        controls["apply"].on_click(command("set class", lambda: self._apply_class(view, controls["priority"].value)))
        controls["emergency"].on_click(command("emergency", lambda: self._ask_emergency(
            view, selected(), "the Declare emergency button")))

    # ------------------------------------------------------------------ panel refresh
    def _set_panel(self, key: str, content: str) -> None:
        handle = self._gui.get(key)
        if handle is None or self._panel_cache.get(key) == content:
            return
        self._panel_cache[key] = content
        handle.content = content

    def _set_view_text(self, view: ClientView, key: str, content: str) -> None:
        handle = view.gui.get(key)
        if handle is None or view.panel_cache.get(key) == content:
            return
        view.panel_cache[key] = content
        handle.content = content

    def refresh_panel(self) -> None:
        """Sim time, metrics and the viewer's own figures (shared), and every tab's selection panel
        and controls (~2 Hz)."""
        if self.server is None:
            return
        snap = getattr(self, "_snap", None) or self.service.snapshot()
        self._set_panel("status", self._status_text(snap))
        self._set_panel("metrics", self._metrics_text(snap))
        n = len(snap.callsign)
        self._dropdown_callsigns = tuple(sorted(str(c) for c in snap.callsign)) if n <= DROPDOWN_LIMIT else ()
        for view in [self._default, *self.views()]:
            try:
                self._refresh_view_panel(view, snap)
            except Exception as error:
                self._record_error(error)
        self._set_panel("perf", f"{self.mode or '–'} · push {self.push_rate_hz:.1f} Hz · "
                                f"last {self.last_push_ms:.2f} ms · mean {self.mean_push_ms:.2f} ms · labels "
                                f"{self.mean_label_ms:.2f} ms · conflicts {self.last_conflict_ms:.2f} ms · "
                                f"tabs {len(self._views)}")

    def _refresh_view_panel(self, view: ClientView, snap: Any) -> None:
        """One tab's panel: its selection's details, the class box (following the aircraft's class),
        which buttons mean something now, its callsign list and the world controls' values."""
        if snap is None:
            return
        with view.lock:
            callsign, operator = view.selected, view.operator or self.token is None
        detail = None
        if callsign is not None:
            try:
                detail = self.service.aircraft_detail(callsign)
            except (KeyError, ValueError):
                detail = None
        self._set_view_text(view, "selected", self._selected_text(callsign, detail, snap))
        g, controls = view.gui, view.controls
        options = (NO_SELECTION,) + self._dropdown_callsigns
        dropdown = g.get("callsign")
        if dropdown is not None and view.panel_cache.get("options") != options:
            view.panel_cache["options"] = options
            dropdown.options = options
            value = callsign if callsign in options else NO_SELECTION
            if dropdown.value != value:
                dropdown.value = value
        if not controls:
            return
        priority = None if detail is None else int(detail.get("priority", 1))
        box = controls.get("priority")
        if box is not None and priority != view.shown_priority:
            view.shown_priority = priority        # the box follows the aircraft (an emergency shows 0)
            box.value = "" if priority is None else str(priority)
        may = not self.read_only and (self.token is None or operator)
        emergency_means_something = may and priority is not None and priority != 0
        buttons = (may and detail is not None, emergency_means_something)
        if view.panel_cache.get("buttons") != buttons:
            view.panel_cache["buttons"] = buttons
            if "apply" in controls:
                controls["apply"].disabled = not buttons[0]
            if "emergency" in controls:
                controls["emergency"].disabled = not buttons[1]
        # the world controls follow the service (without calling it back)
        speed = _sim_speed(snap)
        choice = "max" if speed is None else next((c for c in SPEED_CHOICES if c != "max" and
                                                   abs(float(c) - float(speed)) < 1e-9), None)
        dropdown = controls.get("speed")
        if dropdown is not None and choice is not None and dropdown.value != choice:
            dropdown.value = choice
        scenario = str(snap.scenario)
        dropdown = controls.get("scenario")
        if dropdown is not None and view.panel_cache.get("scenario") != scenario:
            view.panel_cache["scenario"] = scenario
            if scenario in dropdown.options and dropdown.value != scenario:
                dropdown.value = scenario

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
        """The panel's second line: the run metrics, and what is in the sector counted as the
        console counts it (every entity in the world: aircraft flying or arrived, and obstacles)."""
        metrics = dict(getattr(snap, "metrics", {}) or {})
        unit = getattr(snap, "length_unit", "")
        n = len(snap.callsign)
        obstacles = int(np.isin(np.asarray(snap.mode, dtype=object), OBSTACLE_MODES).sum())
        arrived = int((np.asarray(snap.status, dtype=object) == "holding").sum())
        parts = [f"{n - obstacles - arrived} flying"] + ([f"{arrived} arrived"] if arrived else []) + \
            ([f"{obstacles} obstacles"] if obstacles else [])
        return " · ".join([
            f"aircraft: **{n}** ({', '.join(parts)})",
            f"LoS: **{metrics.get('los_controlled', '–')}** (now {self.los_pairs} pairs)",
            f"predicted conflicts ({self.lookahead_s:g} s): **{self.predicted_pairs}**",
            f"min clearance: **{_fmt(metrics.get('min_clearance'), 3, unit)}**",
            f"arrivals: **{metrics.get('arrivals', '–')}**"])

    def _selected_text(self, callsign: str | None, detail: dict[str, Any] | None, snap: Any) -> str:
        if callsign is None:
            return "Click an aircraft or pick its callsign."
        if detail is None:
            return f"**{callsign}** is no longer in the sector."
        d = detail
        threats = d.get("threats") or []
        yielding = d.get("yielding") or []
        speed_unit = str(getattr(snap, "speed_unit", ""))
        lines = [f"**{d.get('callsign', callsign)}** · class **{d.get('priority', '–')}** · {d.get('mode', '–')} "
                 f"· {d.get('status', '–')} · {_fmt(d.get('speed'), 3, speed_unit)} · heading "
                 f"{_fmt(d.get('heading'), 3)}°",
                 f"Phi **{_fmt(d.get('phi'), 3)}** · bound {_fmt(d.get('bound'), 4, 's')} · "
                 f"time left {_fmt(d.get('time_left'), 4, 's')}",
                 f"threats ({len(threats)}): {', '.join(map(str, threats[:8])) or '–'}"
                 + (" …" if len(threats) > 8 else "")]
        if yielding:
            lines.append(f"yielded to by ({len(yielding)}): {', '.join(map(str, yielding[:8]))}"
                         + (" …" if len(yielding) > 8 else ""))
        row = snap.row(callsign)
        c = self._drawn_conflicts
        if row is not None and c.size:
            mine = np.flatnonzero((c.first == row) | (c.second == row))
            if mine.size:
                mine = mine[np.argsort(c.entry[mine], kind="stable")][:6]
                other = np.where(c.first[mine] == row, c.second[mine], c.first[mine])
                unit = str(getattr(snap, "length_unit", ""))
                names = np.asarray(snap.callsign).astype(str)[other]
                items = [f"{name} " + ("**in LoS**" if entry <= 0 else f"LoS in {entry:.0f} s")
                         + f" (CPA {_fmt(distance, 2, unit)} at {time_:.0f} s)"
                         for name, entry, distance, time_ in zip(names, c.entry[mine], c.distance[mine], c.time[mine])]
                lines.append(f"conflicts within {self.lookahead_s:g} s: " + "; ".join(items))
        return "\n\n".join(lines)
