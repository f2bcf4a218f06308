"""The viser viewer without a browser: a real viser server on port 0, a small fake service and fake
browser tabs (a client id, the server's GUI and scene, a camera), plus the real service.

Checks the palette and the plan-view geometry helpers, the data-block layout (no two labels overlap;
the selected aircraft always has its block), per-tab state (selection, Find, class box, camera,
labels, messages), that typed values are validated like the REST API (a bad class is refused, never
clamped), that class 0 and emergencies ask for a confirmation and are disabled where they mean
nothing, the LoS / predicted-conflict lines, stale trails, the console link (state, select, the
router with its access control), the degraded mode above 2000 aircraft, and reports the server-side
push and label costs at 50, 500 and 2000 aircraft (printed, not asserted: machines are noisy).
"""

from __future__ import annotations

import math
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from nav_core.state import Mode, resolve_class
from server import viewer as viewer_module
from server.errors import FieldError
from server.viewer import (BLOCK_MODES, NO_SELECTION, OPERATOR_CONTROLS, ViserViewer, connection_link_id,
                           parse_typed_class)
from server.viewer_scene import (CLASS_COLORS, CONFLICT_COLOR, HIGH_CLASS_COLOR, LOS_COLOR, CameraPose,
                                 aircraft_mesh, camera_wxyz, circle_segments, class_colors, cylinder_mesh,
                                 data_block_texts, declutter, heading_quaternions, label_size_px, mesh_colors,
                                 nice_length, north_marker_segments, phi_rgb, project, range_ring_radii,
                                 ring_mesh, scale_bar_segments, speed_vector_mesh, trail_segments)

MODE_BY_NAME = {"normal": Mode.NORMAL, "faulty": Mode.FAULTY, "emergency": Mode.EMERGENCY,
                "obstacle": Mode.OBSTACLE, "moving_obstacle": Mode.MOVING_OBSTACLE}


class FakeService:
    """The service contract the viewer codes against, over plain numpy arrays (no simulation)."""

    def __init__(self, n: int = 5, obstacles: int = 0, sector_radius: float = 20.0, seed: int = 0):
        rng = np.random.default_rng(seed)
        m = n + obstacles
        self.scenario_name = f"fake_{n}"
        self.sector_radius = sector_radius
        self.callsign = np.array([f"A{i + 1}" for i in range(n)] + [f"OB{i + 1}" for i in range(obstacles)], dtype=object)
        r = 0.8 * sector_radius * np.sqrt(rng.uniform(0, 1, m))
        a = rng.uniform(0, 2 * np.pi, m)
        self.position = np.column_stack([r * np.cos(a), r * np.sin(a)])
        self.heading_rad = rng.uniform(-np.pi, np.pi, m)
        self.speed = np.where(np.arange(m) < n, 1.0, 0.0)
        self.priority = np.where(np.arange(m) < n, 1, 0).astype(np.int64)
        self.mode = np.array(["normal"] * n + ["obstacle"] * obstacles, dtype=object)
        self.status = np.array(["active"] * m, dtype=object)
        self.radius = np.full(m, 0.5)
        self.target = -self.position
        self.in_los = np.zeros(m, dtype=bool)
        self.threat_owner = np.zeros(0, dtype=np.int64)
        self.threat_other = np.zeros(0, dtype=np.int64)
        self.version = 1
        self.time = 0.0
        self.running = False
        self.speed_factor: float | None = 1.0
        self.calls: list[tuple] = []
        self.lock = threading.Lock()

    # -- reading
    def snapshot(self):
        with self.lock:
            cs = self.callsign
            rows = {c: i for i, c in enumerate(cs)}
            return SimpleNamespace(
                step=self.version, time=self.time, running=self.running, sim_speed=self.speed_factor, dt=0.01,
                units="unitless", scenario=self.scenario_name, sector_radius=self.sector_radius, sensing_radius=3.0,
                length_unit="units", speed_unit="units/s", callsign=cs.copy(), position=self.position.copy(),
                heading_rad=self.heading_rad.copy(), heading=np.degrees(self.heading_rad) % 360,
                speed=self.speed.copy(), priority=self.priority.copy(), mode=self.mode.copy(),
                status=self.status.copy(), radius=self.radius.copy(), target=self.target.copy(),
                phi=np.where(self.priority > 0, 0.5, np.nan), in_los=self.in_los.copy(),
                limited_steps=np.zeros(len(cs), dtype=np.int64), bound=np.full(len(cs), 100.0),
                time_left=np.full(len(cs), 90.0), distance_to_go=np.ones(len(cs)),
                threat_owner=self.threat_owner.copy(), threat_other=self.threat_other.copy(),
                metrics={"los_controlled": int(self.in_los.sum()), "min_clearance": 0.4, "arrivals": 0},
                error=None, row=lambda c, _rows=rows: _rows.get(c))

    def advance(self, dt: float = 0.1) -> None:
        with self.lock:
            self.position = self.position + dt * self.speed[:, None] * np.column_stack(
                [np.cos(self.heading_rad), np.sin(self.heading_rad)])
            self.heading_rad = self.heading_rad + 0.01
            self.time += dt
            self.version += 1

    def list_scenarios(self):
        return [self.scenario_name, "other"]

    def aircraft_detail(self, callsign):
        i = self._index(callsign)
        return {"callsign": callsign, "priority": int(self.priority[i]), "mode": self.mode[i], "status": "active",
                "phi": 0.5, "bound": 100.0, "time_left": 90.0, "threats": [], "yielding": [], "speed": 1.0,
                "heading": 90.0}

    def field(self, callsign, size=64):
        i = self._index(callsign)
        if self.priority[i] == 0:
            raise ValueError(f"{callsign} is class 0: it has no field")
        xs = np.linspace(-self.sector_radius, self.sector_radius, size)
        gx, gy = np.meshgrid(xs, xs)
        phi = np.clip(np.hypot(gx - self.target[i, 0], gy - self.target[i, 1]) / (2 * self.sector_radius), 0, 1)
        return {"xs": xs.tolist(), "ys": xs.tolist(), "phi": phi.tolist()}

    # -- commands
    def _index(self, callsign):
        hits = np.flatnonzero(self.callsign == callsign)
        if hits.size == 0:
            raise KeyError(callsign)
        return int(hits[0])

    def patch_aircraft(self, callsign, priority=None, mode=None, target=None, speed=None, source="api"):
        self.calls.append(("patch_aircraft", callsign, priority, mode, source))
        i = self._index(callsign)
        p, m = resolve_class(int(priority if priority is not None else self.priority[i]),
                             None if mode is None else MODE_BY_NAME[mode])
        with self.lock:
            self.priority[i] = p
            self.mode[i] = m.name.lower()
            self.version += 1
        return {"callsign": callsign, "priority": p, "mode": m.name.lower()}

    def remove(self, callsign):
        with self.lock:
            keep = self.callsign != callsign
            for name in ("callsign", "position", "heading_rad", "speed", "priority", "mode", "status", "radius",
                         "target", "in_los"):
                setattr(self, name, getattr(self, name)[keep])
            self.version += 1

    def play(self, source="api"):
        self.calls.append(("play", source)); self.running = True

    def pause(self, source="api"):
        self.calls.append(("pause", source)); self.running = False

    def step(self, count=1, source="api"):
        self.calls.append(("step", count, source)); self.advance()

    def reset(self, source="api"):
        self.calls.append(("reset", source))

    def set_speed(self, speed, source="api"):
        self.calls.append(("set_speed", speed, source)); self.speed_factor = speed

    def load(self, scenario_name, source="api"):
        self.calls.append(("load", scenario_name, source))
        if scenario_name not in self.list_scenarios():
            raise KeyError(scenario_name)


class FakeCamera:
    """A tab's camera as viser reports it: a position moves look-at with it (as viser's does)."""

    def __init__(self, position=(0.0, -0.02, 50.0), look_at=(0.0, 0.0, 0.0), width=1200, height=800,
                 fov=math.radians(50)):
        self._position = np.asarray(position, dtype=float)
        self._look_at = np.asarray(look_at, dtype=float)
        self.up_direction = np.array([0.0, 0.0, 1.0])
        self.fov, self.image_width, self.image_height = fov, width, height
        self.callbacks = []

    @property
    def position(self):
        return self._position

    @position.setter
    def position(self, value):
        value = np.asarray(value, dtype=float)
        self._look_at = self._look_at + (value - self._position)
        self._position = value

    @property
    def look_at(self):
        return self._look_at

    @look_at.setter
    def look_at(self, value):
        self._look_at = np.asarray(value, dtype=float)

    @property
    def wxyz(self):
        return camera_wxyz(self._position, self._look_at, self.up_direction)

    def on_update(self, callback):
        self.callbacks.append(callback)


class FakeClient:
    """A browser tab as the viewer sees it: an id, a GUI and a scene to build into, a camera,
    notifications.  Its GUI and scene are the server's here (no browser); the real per-tab GUI and
    scene are checked in tests/test_browser.py."""

    def __init__(self, client_id: int, server, camera: FakeCamera | None = None):
        self.client_id = client_id
        self.gui = server.gui
        self.scene = server.scene
        self.camera = camera or FakeCamera()
        self.notifications: list[tuple] = []
        self._server = server

    def atomic(self):
        return self._server.atomic()

    def add_notification(self, title, body, **kw):
        self.notifications.append((title, body))


def plan_camera(viewer: ViserViewer, width: int = 1200, height: int = 800) -> FakeCamera:
    position, look_at = viewer._camera_pose_for("plan", viewer._sector_radius, np.zeros(3),
                                                1.15 * viewer._sector_radius / math.tan(math.radians(25)))
    return FakeCamera(position, look_at, width, height)


def tab(viewer: ViserViewer, client_id: int, camera: FakeCamera | None = None):
    client = FakeClient(client_id, viewer.server, camera or plan_camera(viewer))
    return client, viewer._connect_client(client)


def click(button) -> None:
    button.value = True           # what a press does server-side: the click callbacks run
    time.sleep(0.05)


@pytest.fixture
def viewer_factory():
    made = []

    def make(service, **kw):
        viewer = ViserViewer(service, port=0, **kw)
        made.append(viewer)
        return viewer.start()

    yield make
    for viewer in made:
        viewer.stop()


# ---------------------------------------------------------------------------- pure helpers
def test_palette_by_class_and_los_override():
    colors = class_colors(np.array([0, 1, 2, 3, 4, 5, 9]))
    assert [tuple(c) for c in colors[:5]] == [CLASS_COLORS[k] for k in range(5)]
    assert tuple(colors[5]) == tuple(colors[6]) == HIGH_CLASS_COLOR
    assert tuple(colors[0]) == CLASS_COLORS[0] and colors[0][0] > 200 and colors[0][2] < 80    # class 0 red
    assert len({tuple(c) for c in colors[:6]}) == 6                                            # all distinct
    los = class_colors(np.array([1, 2]), in_los=np.array([True, False]))
    assert tuple(los[0]) == LOS_COLOR and tuple(los[1]) == CLASS_COLORS[2]
    dim = class_colors(np.array([1]), holding=np.array([True]))
    assert np.all(dim[0] < np.array(CLASS_COLORS[1]) + 1) and dim[0].sum() < sum(CLASS_COLORS[1])


def test_geometry_helpers():
    v, f = aircraft_mesh()
    assert v.shape[1] == 3 and f.max() < len(v) and v[:, 0].argmax() == 0           # nose along +x
    v, f = cylinder_mesh(16)
    assert f.max() < len(v)
    for v, f in (speed_vector_mesh(), ring_mesh()):
        assert v.shape[1] == 3 and f.max() < len(v)
    v, _ = ring_mesh()
    assert np.isclose(np.hypot(v[:, 0], v[:, 1]).max(), 1.0)
    q = heading_quaternions(np.array([0.0, np.pi / 2]))
    assert np.allclose(q[0], [1, 0, 0, 0]) and np.allclose(q[1], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-6)
    seg = circle_segments(np.array([[0, 0], [5, 5]]), np.array([1.0, 2.0]), 8)
    assert seg.shape == (16, 2, 3)
    assert np.allclose(np.hypot(seg[:8, 0, 0], seg[:8, 0, 1]), 1.0, atol=1e-6)
    hist = np.zeros((3, 2, 2), dtype=np.float32)
    valid = np.array([[True, False], [True, True], [True, True]])
    assert trail_segments(hist, valid).shape == (3, 2, 3)
    rgb = phi_rgb(np.array([[0.0, 1.0], [np.nan, 0.5]]))
    assert rgb.shape == (2, 2, 3) and rgb.dtype == np.uint8 and rgb[0, 0].sum() < rgb[0, 1].sum()


def test_plan_view_furniture():
    assert [nice_length(x) for x in (0.7, 1.0, 3.3, 7.0, 14.0, 260.0)] == [0.5, 1.0, 2.0, 5.0, 10.0, 200.0]
    assert range_ring_radii(60.0).tolist() == [20.0, 40.0] and range_ring_radii(20.0).tolist() == [5.0, 10.0, 15.0]
    north = north_marker_segments(60.0)
    assert north.shape == (3, 2, 3) and np.all(north[:, :, 1] > 60.0)          # just north of the boundary
    assert north[0, 1, 1] > north[0, 0, 1] and north[0, 0, 0] == north[0, 1, 0] == 0.0   # points to +y
    bar = scale_bar_segments(np.array([1.0, 2.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), 10.0, 0.5)
    assert np.allclose(bar[0, :, :2], [[1, 2], [11, 2]])


def test_camera_convention_matches_viser():
    import viser.transforms as tf

    position, look_at = np.array([3.0, -4.0, 6.0]), np.array([1.0, 1.0, 0.0])
    rotation = tf.SO3(camera_wxyz(position, look_at)).as_matrix()
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    assert np.allclose(rotation[:, 2], forward)                    # column 3: forward
    assert rotation[2, 1] < 0                                      # column 2: down (world z up)
    camera = CameraPose(camera_wxyz(position, look_at), position, look_at, math.radians(50), 800, 600)
    u, v, depth = project(np.array([look_at]), camera)
    assert np.allclose([u[0], v[0]], [400, 300]) and depth[0] > 0  # the look-at point is the centre
    assert np.allclose(camera.ground_point(400, 300), look_at)
    # plan view: east is right, north is up on screen
    plan = CameraPose(camera_wxyz((0, -0.01, 10), (0, 0, 0)), (0, -0.01, 10), (0, 0, 0), math.radians(50), 800, 600)
    u, v, _ = project(np.array([[1.0, 0, 0], [0, 1.0, 0]]), plan)
    assert u[0] > 400 and abs(v[0] - 300) < 1 and v[1] < 300 and abs(u[1] - 400) < 1


def test_declutter_never_overlaps_and_keeps_the_forced():
    rng = np.random.default_rng(3)
    for n in (50, 500, 3000):
        u, v = rng.uniform(0, 1200, n), rng.uniform(0, 800, n)
        order = np.argsort(np.hypot(u - 600, v - 400))
        forced = np.zeros(n, dtype=bool)
        forced[order[[3, 4]]] = True
        chars = np.full(n, 11)
        tags = np.full(n, 6)
        b, bl, bb, t, tl, tb = declutter(u, v, order, forced, chars, tags, max_blocks=60, max_tags=300)
        assert set(order[[3, 4]]) <= set(b) and b.size <= 60 + 2 and t.size <= 300
        assert not set(b) & set(t)
        bw, bh = label_size_px(chars[b], 2)
        tw, th = label_size_px(tags[t], 1)
        x0, y1 = np.concatenate([bl, tl]), np.concatenate([bb, tb])
        x1, y0 = x0 + np.concatenate([bw, tw]), y1 - np.concatenate([bh, th])
        overlap = (x0[:, None] < x1[None, :]) & (x0[None, :] < x1[:, None]) & (y0[:, None] < y1[None, :]) \
            & (y0[None, :] < y1[:, None])
        np.fill_diagonal(overlap, False)
        overlap[np.ix_(np.flatnonzero(forced[b]), np.flatnonzero(forced[b]))] = False   # forced may touch
        assert not overlap.any(), n
        if n == 50:
            assert b.size + t.size >= 45          # at 50 aircraft nearly every one is labelled


def test_data_block_texts():
    text = data_block_texts(np.array(["A1", "RND0002", "OB1"], dtype=object), np.array([2, 0, 0]),
                            np.array(["normal", "emergency", "obstacle"], dtype=object), np.array([250.4, 420.0, 0]),
                            np.array([5.2, 359.7, 0.0]), "kt")
    assert text.tolist() == ["A1 c2\n250 kt 005°", "RND0002 EMRG\n420 kt 000°", "OB1 OBST\n0 kt 000°"]
    with_altitude = data_block_texts(np.array(["A1"]), np.array([1]), np.array(["normal"]), np.array([1.0]),
                                     np.array([90.0]), "units/s", altitude=np.array([35000.0]))
    assert with_altitude[0] == "A1 c1\n1.00 u/s 090°\nFL350"
    marked = data_block_texts(np.array(["A1", "B2"]), np.array([2, 1]), np.array(["normal", "normal"]),
                              np.array([450.0, 450.0]), np.array([90.0, 90.0]), "kt", unable=np.array([True, False]))
    assert marked.tolist() == ["A1 c2 UNABLE\n450 kt 090°", "B2 c1\n450 kt 090°"]


def test_typed_class_is_validated_like_the_rest_api():
    assert parse_typed_class("2") == 2 and parse_typed_class(" 7 ") == 7 and parse_typed_class(3) == 3
    for bad in ("-3", "1001", "2.5", "abc", "", True):
        with pytest.raises(FieldError) as error:
            parse_typed_class(bad)
        assert error.value.problems[0]["field"] == "priority"


def test_typed_class_error_reads_like_the_rest_apis_422():
    from fastapi.testclient import TestClient

    from nav_core.scenario import load_scenario
    from server.api import create_app
    from server.service import SimulationService

    service = SimulationService(load_scenario("stream_crossing"), speed=1.0, paused=True)
    try:
        with TestClient(create_app(service)) as http:
            for typed, body in (("-3", -3), ("2.5", 2.5), ("abc", "abc")):
                response = http.patch("/api/aircraft/A1", json={"priority": body})
                assert response.status_code == 422
                with pytest.raises(FieldError) as error:
                    parse_typed_class(typed)
                assert error.value.problems == response.json()["detail"]
    finally:
        service.close()


# ---------------------------------------------------------------------------- live viewer
def test_viewer_starts_on_port_0_and_draws(viewer_factory):
    service = FakeService(n=5, obstacles=2)
    viewer = viewer_factory(service)
    assert isinstance(viewer.port, int) and viewer.port > 0
    assert viewer.mode == "mesh"
    assert viewer._aircraft.batched_positions.shape == (5, 3)
    assert list(viewer.shown_callsigns) == ["A1", "A2", "A3", "A4", "A5"]
    assert viewer._obstacles is not None and viewer._obstacles.batched_positions.shape == (2, 3)
    colors = viewer.aircraft_colors
    assert all(tuple(c) == CLASS_COLORS[1] for c in colors)
    # viser's batched meshes take linear RGB: the node holds the linearised palette
    assert np.array_equal(viewer._aircraft.batched_colors, mesh_colors(colors))
    # predicted-track vectors: speed x vector_seconds long; separation circles: the protected radius
    assert viewer._vectors.batched_scales.shape == (5, 3)
    assert np.allclose(viewer._vectors.batched_scales[:, 0], 1.0 * viewer.vector_seconds)
    assert np.allclose(viewer._separation.batched_scales, 0.5)
    assert viewer.server.initial_camera.position[2] > 2 * service.sector_radius      # plan view: from above
    # the push thread runs and follows the version
    service.advance()
    deadline = time.time() + 5
    while viewer._last_version != service.version and time.time() < deadline:
        time.sleep(0.02)
    assert viewer._last_version == service.version
    assert np.allclose(viewer._aircraft.batched_positions[:, :2], service.position[:5], atol=1e-4)
    assert np.allclose(viewer._vectors.batched_positions[:, :2], service.position[:5], atol=1e-4)


def test_push_is_skipped_when_version_unchanged(viewer_factory):
    service = FakeService(n=3)
    viewer = viewer_factory(service, rate_hz=1000.0)
    time.sleep(0.2)
    assert viewer.skipped > 0
    pushes = viewer.pushes
    time.sleep(0.1)
    assert viewer.pushes == pushes              # nothing changed, nothing pushed
    assert viewer.push(force=False) is False
    service.advance()
    assert viewer.push() in (True, False)       # either we or the thread drew it
    assert viewer._last_version == service.version


def test_priority_change_and_los_recolour(viewer_factory):
    service = FakeService(n=4)
    viewer = viewer_factory(service)
    viewer.set_priority(0, "A2")               # through the service, as the viewer
    assert service.calls[-1] == ("patch_aircraft", "A2", 0, None, "viewer")
    viewer.push(force=True)
    colors = viewer.aircraft_colors
    assert tuple(colors[1]) == CLASS_COLORS[0]
    viewer.set_priority(3, "A3")
    with service.lock:
        service.in_los[0] = True
        service.version += 1
    viewer.push(force=True)
    colors = viewer.aircraft_colors
    assert tuple(colors[0]) == LOS_COLOR and tuple(colors[2]) == CLASS_COLORS[3]
    assert viewer._alerts is not None and viewer._alerts.visible


def test_lines_join_every_los_pair_and_every_predicted_conflict(viewer_factory):
    service = FakeService(n=4, sector_radius=30.0)
    with service.lock:
        service.position = np.array([[0.0, 0.0], [0.6, 0.0], [-10.0, 10.0], [10.0, 10.3]])   # A1-A2 in LoS
        service.heading_rad = np.array([-np.pi / 2, -np.pi / 2, 0.0, np.pi])                # A3, A4 head-on
        service.version += 1
    viewer = viewer_factory(service, conflict_lookahead_s=30.0)
    viewer.refresh_conflicts()                 # (its own thread does this at conflict_hz)
    viewer.push(force=True)
    c = viewer.conflicts
    pairs = {(int(i), int(j)) for i, j in zip(c.first, c.second)}
    assert pairs == {(0, 1), (2, 3)} and viewer.los_pairs == 1 and viewer.predicted_pairs == 1
    lines = viewer._pair_lines
    drawn = lines.points[:2]
    assert {tuple(np.round(p[:, :2].astype(float).ravel(), 3).tolist()) for p in drawn} == \
        {(0.0, 0.0, 0.6, 0.0), (-10.0, 10.0, 10.0, 10.3)}
    colors = {tuple(lines.colors[k, 0]) for k in range(2)}
    assert colors == {tuple(mesh_colors(LOS_COLOR)), tuple(mesh_colors(CONFLICT_COLOR))}
    # the metrics line counts them; the selected aircraft's panel explains its conflict
    viewer.refresh_panel()
    assert "predicted conflicts (30 s): **1**" in viewer._gui["metrics"].content
    viewer.select("A3")
    assert "A4 LoS in" in viewer._gui["selected"].content and "CPA" in viewer._gui["selected"].content


def test_trails_of_aircraft_that_left_go_at_once(viewer_factory):
    service = FakeService(n=3)
    viewer = viewer_factory(service, rate_hz=1e-3)
    for _ in range(12):
        service.advance(1.0)
        viewer.push()
    assert viewer._trails is not None and viewer._trails.visible
    service.remove("A2")
    viewer.push()                              # no new trail sample is due: it is redrawn anyway
    segments = viewer._trails.points
    a2 = np.array(viewer._trail_hist)          # the history now has two columns (A1, A3)
    assert a2.shape[1] == 2 and list(viewer._trail_cs) == ["A1", "A3"]
    far = np.all(np.hypot(segments[:, :, 0] - service.position[1, 0], segments[:, :, 1] - service.position[1, 1]) > 0)
    assert far


def test_each_tab_has_its_own_selection_panel_and_labels(viewer_factory):
    service = FakeService(n=6)
    viewer = viewer_factory(service, rate_hz=1e-3)
    one_client, one = tab(viewer, 1)
    two_client, two = tab(viewer, 2)
    viewer.select_instance(2, client_id=1)                  # a click in tab 1
    assert one.selected == "A3" and two.selected is None and viewer._default.selected is None
    viewer.push(force=True)
    assert one.selection_lines is not None and one.selection_lines.visible
    assert two.selection_lines is None or not two.selection_lines.visible
    viewer.refresh_panel()
    assert "A3" in one.gui["selected"].content and "A3" not in two.gui["selected"].content
    # a find in tab 2 selects and centres there only
    viewer._find("A5", two)
    assert two.selected == "A5" and one.selected == "A3"
    assert np.allclose(two_client.camera.look_at[:2], service.position[4], atol=1e-6)
    # labels: each tab shows its own selection's block
    viewer.refresh_labels()
    assert "A3" in one.block_callsigns and "A5" in two.block_callsigns
    assert any(text.startswith("A3 c1\n") for text in one.block_texts)
    # the camera: plan (straight down, north up) and 3D (oblique), and the reset
    viewer._set_camera(one, "3d")
    assert one.camera_mode == "3d" and one_client.camera.position[2] < np.linalg.norm(
        one_client.camera.position[:2] - one_client.camera.look_at[:2]) * 1.5
    viewer._set_camera(one, "plan", reset=True)
    assert np.allclose(one_client.camera.position[:2], one_client.camera.look_at[:2], atol=0.1)
    # programmatic select (no client): every tab, and the default of a new tab
    viewer.select("A1")
    assert one.selected == two.selected == "A1"
    _, three = tab(viewer, 3)
    assert three.selected == "A1"
    viewer._disconnect_client(one_client)
    assert 1 not in viewer._views


def test_data_blocks_are_legible_at_50_and_500_aircraft(viewer_factory):
    for n, radius in ((50, 60.0), (500, 60.0)):
        service = FakeService(n=n, sector_radius=radius, seed=n)
        viewer = viewer_factory(service, rate_hz=1e-3)
        _, view = tab(viewer, 1)
        viewer.select("A7")
        viewer.push(force=True)
        viewer.refresh_labels()
        labelled = set(view.block_callsigns) | set(view.tag_callsigns)
        assert "A7" in view.block_callsigns
        assert view.block_callsigns.size <= viewer.MAX_BLOCKS + 1 and view.tag_callsigns.size <= viewer.MAX_TAGS
        boxes = view.label_boxes
        overlap = (boxes[:, None, 0] < boxes[None, :, 2]) & (boxes[None, :, 0] < boxes[:, None, 2]) & \
            (boxes[:, None, 1] < boxes[None, :, 3]) & (boxes[None, :, 1] < boxes[:, None, 3])
        np.fill_diagonal(overlap, False)
        assert not overlap.any()
        shown = [label for label, on in zip(view.labels, view.label_visible) if on]
        assert len(shown) == len(labelled) and view.leaders.visible
        if n == 50:
            assert len(labelled) >= 45 and view.block_callsigns.size >= 30      # nearly all, mostly blocks
        else:                                  # the whole sector at once: a legible subset ...
            assert view.block_callsigns.size >= 15 and len(labelled) >= 140
            camera = view.client.camera           # ... and zoomed in (a third of the distance): more blocks
            camera.position = camera.look_at + (camera.position - camera.look_at) / 3.0
            viewer.refresh_labels()
            assert view.block_callsigns.size >= 40
            camera.position = camera.look_at + (camera.position - camera.look_at) * 3.0
        assert view.scale_text.endswith("units") and view.scale_lines.visible
        # "callsigns" and "off" modes
        viewer._set_blocks_mode(view, "callsigns")
        viewer.refresh_labels()
        assert view.block_callsigns.tolist() == ["A7"] and view.tag_callsigns.size > 0
        viewer._set_blocks_mode(view, "off")
        viewer.refresh_labels()
        assert view.block_callsigns.tolist() == ["A7"] and view.tag_callsigns.size == 0
        assert sum(view.label_visible) == 1
        viewer.stop()


def test_class_box_validates_asks_before_an_emergency_and_follows_the_aircraft(viewer_factory):
    service = FakeService(n=3)
    viewer = viewer_factory(service, rate_hz=1e-3)
    client, view = tab(viewer, 1)
    controls = view.controls
    assert controls["emergency"].disabled and controls["apply"].disabled        # nothing selected
    viewer.select("A2", client_id=1)
    assert controls["priority"].value == "1" and not controls["emergency"].disabled
    # a typo is refused with the REST API's message, and nothing is sent
    controls["priority"].value = "-3"
    click(controls["apply"])
    assert service.calls == []
    assert "priority" in view.gui["message"].content and "greater than or equal to 0" in view.gui["message"].content
    assert client.notifications[-1][0] == "set class refused"
    controls["priority"].value = "2"
    click(controls["apply"])
    assert service.calls[-1] == ("patch_aircraft", "A2", 2, None, "viewer")
    # 0 in the class box is an emergency: it asks first; the confirmation acts on the aircraft named
    controls["priority"].value = "0"
    click(controls["apply"])
    assert len(service.calls) == 1 and view.modal is not None
    viewer.select("A3", client_id=1)                     # the selection moves while the modal is open
    assert view.gui["confirm"].label == "Confirm emergency"
    click(view.gui["confirm"])
    assert service.calls[-1] == ("patch_aircraft", "A2", 0, "emergency", "viewer") and view.modal is None
    # the class box follows the aircraft (0 after the emergency) and the button is disabled for class 0
    viewer.select("A2", client_id=1)
    viewer.refresh_panel()
    assert controls["priority"].value == "0" and controls["emergency"].disabled
    with pytest.raises(ValueError, match="already class 0"):
        viewer.declare_emergency("A2")
    # the emergency button asks too
    viewer.select("A1", client_id=1)
    click(controls["emergency"])
    assert service.calls[-1][1] == "A2" and view.modal is not None


def test_selection_survives_a_load_only_if_the_callsign_exists(viewer_factory):
    service = FakeService(n=4)
    viewer = viewer_factory(service, rate_hz=1e-3)
    _, one = tab(viewer, 1)
    _, two = tab(viewer, 2)
    viewer.select("A2", client_id=1)
    viewer.select("A4", client_id=2)
    one.gui["find"].value = "A2"
    viewer.notify("set class refused", "something", view=one)
    with service.lock:                      # another scenario: A4 is gone, A2 still there
        service.scenario_name = "other"
        service.callsign = np.array(["A1", "A2", "A3", "B4"], dtype=object)
        service.version += 1
    viewer.push()
    assert one.selected == "A2" and two.selected is None and two.origin == "load"
    assert one.gui["find"].value == "" and one.gui["message"].content == ""


def test_service_errors_are_notified_not_raised(viewer_factory):
    service = FakeService(n=2)
    viewer = viewer_factory(service)
    event = SimpleNamespace(client=None, client_id=None, target=None)
    viewer.select("A1")
    with service.lock:                     # the aircraft disappears behind the viewer's back
        service.callsign = np.array(["X1", "A2"], dtype=object)
        service.version += 1
    assert viewer._guarded(event, "emergency", viewer.declare_emergency) is None
    assert "unknown callsign A1" in viewer._gui["message"].content
    assert viewer._guarded(event, "set class", lambda: viewer.set_priority(-1, "A2")) is None
    assert "priority: Input should be greater than or equal to 0" in viewer._gui["message"].content
    assert viewer._guarded(event, "load", lambda: viewer._load("nope")) is None
    viewer.push(force=True)                # the viewer survives a vanished selection
    viewer.refresh_panel()
    assert "no longer" in viewer._gui["selected"].content
    assert viewer._thread.is_alive()


def test_phi_heat_map_per_tab(viewer_factory):
    service = FakeService(n=3)
    viewer = viewer_factory(service)
    _, view = tab(viewer, 1)
    viewer.select("A1", client_id=1)
    viewer._toggle_field(True, client_id=1)
    viewer.refresh_field()
    assert view.field_image is not None and view.field_image.visible
    assert view.field_image.render_width == pytest.approx(40.0 * 96 / 95, rel=1e-3)
    service.patch_aircraft("A2", priority=0)
    viewer.select("A2", client_id=1)
    viewer.refresh_field()                 # class 0 has no field: a message, no crash
    assert "no field" in view.gui["field"].content
    viewer._toggle_field(False, client_id=1)
    assert not view.field_image.visible


def test_degrades_above_2000(viewer_factory):
    service = FakeService(n=2500, sector_radius=80.0)
    viewer = viewer_factory(service)
    assert viewer.mode == "points"
    assert viewer._aircraft.points.shape == (2500, 3)
    assert viewer._vectors is None and viewer._separation is None
    for _ in range(5):
        service.advance(1.0)
        viewer.push()
    assert viewer._trails is None
    viewer.refresh_panel()
    assert viewer._default.gui["callsign"].options == (NO_SELECTION,)    # no 2500-entry dropdown
    _, view = tab(viewer, 1)
    viewer.select("A9", client_id=1)
    viewer.refresh_labels()
    assert view.block_callsigns.tolist() == ["A9"] and view.tag_callsigns.size == 0   # the selected only
    small = FakeService(n=2000, sector_radius=80.0)
    v2 = viewer_factory(small)
    assert v2.mode == "mesh"


def _measure(n: int, pushes: int = 30, loop_seconds: float = 1.5) -> dict[str, float | str]:
    """At N aircraft, one tab in plan view over the whole sector: mean push ms (shared scene), mean
    label refresh ms (that tab's data blocks, leaders, scale bar), conflict search ms, the Hz the push
    loop really ran at while a fake simulation advanced at ~100 Hz, and the mode."""
    service = FakeService(n=n, sector_radius=max(20.0, 2.0 * np.sqrt(n)))
    viewer = ViserViewer(service, port=0, rate_hz=1e-3)      # the thread idles: we push by hand
    viewer.start()
    try:
        _, view = tab(viewer, 1)
        costs, labels, conflicts = [], [], []
        for k in range(pushes):
            service.advance(0.5)
            if k == pushes // 2:
                with service.lock:
                    service.priority[: n // 10] = 2             # a recolour in the middle
                    service.version += 1
            t0 = time.perf_counter()
            viewer.push()
            costs.append((time.perf_counter() - t0) * 1000)
            viewer.refresh_conflicts()                          # (on its own thread, at most 4 Hz, when live)
            conflicts.append(viewer.last_conflict_ms)
            labels.append(viewer.refresh_labels())
        mean, label_ms = float(np.mean(costs[3:])), float(np.mean(labels[3:]))
        shown = int(sum(view.label_visible))
        # now the real loop (20 Hz target; 5 Hz in the degraded mode)
        viewer.rate_hz = 20.0
        viewer._push_times.clear()           # forget the hand-made pushes above
        stop = threading.Event()

        def sim():
            while not stop.is_set():
                service.advance(0.05)
                time.sleep(0.01)

        thread = threading.Thread(target=sim, daemon=True)
        thread.start()
        viewer._wake.set()
        time.sleep(loop_seconds)
        rate = viewer.push_rate_hz
        stop.set()
        thread.join()
        return {"push": mean, "labels": label_ms, "conflicts": float(np.mean(conflicts[3:])), "rate": rate,
                "mode": viewer.mode, "shown": shown}
    finally:
        viewer.stop()


def test_push_and_label_costs_reported():
    lines = []
    for n in (50, 500, 2000, 5000):
        m = _measure(n)
        lines.append(f"N={n:5d} ({m['mode']:6s}): push {m['push']:5.2f} ms · conflict search {m['conflicts']:5.2f} ms"
                     f" · labels {m['labels']:5.2f} ms for {m['shown']:3d} labels (one tab, 4 Hz)"
                     f" · loop {m['rate']:4.1f} Hz (target {5 if m['mode'] == 'points' else 20})")
        assert m["push"] > 0 and m["rate"] > 0
    print("\nviewer costs (server side, no browser attached):\n  " + "\n  ".join(lines))


def test_colours_are_sent_only_when_they_change(viewer_factory):
    service = FakeService(n=10)
    viewer = viewer_factory(service)
    viewer.push(force=True)
    before = viewer._last_colors
    service.advance()
    viewer.push()
    assert viewer._last_colors is before                   # same classes: no colour update sent
    service.patch_aircraft("A3", priority=4)
    viewer.push()
    assert viewer._last_colors is not before and tuple(viewer.aircraft_colors[2]) == CLASS_COLORS[4]


# ---------------------------------------------------------------------------- the console link
def test_link_id_comes_from_the_websocket_path():
    def server_with(path):
        connection = SimpleNamespace(request=SimpleNamespace(path=path))
        return SimpleNamespace(_websock_server=SimpleNamespace(_live_connections={7: connection}))

    assert connection_link_id(server_with("/nfatc-link/abcdefghijklmnop1234"), 7) == "abcdefghijklmnop1234"
    assert connection_link_id(server_with("/nfatc-link/abcdefghijklmnop1234?x=1"), 7) == "abcdefghijklmnop1234"
    assert connection_link_id(server_with("/"), 7) is None
    assert connection_link_id(server_with("/nfatc-link/short"), 7) is None
    assert connection_link_id(server_with("/nfatc-link/bad$chars-0123456789"), 7) is None
    assert connection_link_id(SimpleNamespace(), 7) is None            # another viser: no link, no crash


def test_link_state_and_select(viewer_factory, monkeypatch):
    service = FakeService(n=4)
    viewer = viewer_factory(service, rate_hz=1e-3)
    link = "console-tab-0123456789ab"
    monkeypatch.setattr(viewer_module, "connection_link_id", lambda server, cid: link if cid == 5 else None)
    assert viewer.link_state(link) == {"link": link, "connected": False, "selected": None, "seq": 0, "origin": "none"}
    client, linked = tab(viewer, 5)
    _, other = tab(viewer, 6)
    state = viewer.link_select(link, "A3")
    assert state["connected"] and state["selected"] == "A3" and state["origin"] == "console" and state["seq"] == 1
    assert linked.selected == "A3" and other.selected is None
    assert np.allclose(client.camera.look_at[:2], service.position[2])              # centred
    viewer.select_instance(0, client_id=5)                                            # a click in that tab
    assert viewer.link_state(link)["selected"] == "A1" and viewer.link_state(link)["origin"] == "viewer"
    from server.errors import NotFoundError
    with pytest.raises(NotFoundError) as error:
        viewer.link_select(link, "NOPE")
    assert error.value.field == "callsign"
    with pytest.raises(NotFoundError) as error:
        viewer.link_select("unknown-link-0123456789", "A1")
    assert error.value.field == "link"
    assert viewer.link_select(link, None)["selected"] is None
    viewer._disconnect_client(client)
    assert viewer.link_state(link)["connected"] is False


def test_viewer_link_router(viewer_factory, monkeypatch):
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from server.security import build_policy, install_security
    from server.viewer_api import install_viewer_link, viewer_link_router

    service = FakeService(n=3)
    viewer = viewer_factory(service, rate_hz=1e-3)
    link = "router-test-link-0123456789"
    monkeypatch.setattr(viewer_module, "connection_link_id", lambda server, cid: link)
    tab(viewer, 1)
    app = FastAPI()
    app.include_router(viewer_link_router(lambda: viewer))
    with TestClient(app) as http:
        assert http.get(f"/api/viewer/links/{link}").json()["connected"] is True
        response = http.post(f"/api/viewer/links/{link}/select", json={"callsign": "A2"})
        assert response.status_code == 200 and response.json()["selected"] == "A2"
        assert viewer.view(1).selected == "A2"
        # waits for a change after `after` (long poll), answers at once when there is one
        seq = response.json()["seq"]
        started = time.monotonic()
        assert http.get(f"/api/viewer/links/{link}", params={"after": seq, "wait": 0.3}).json()["seq"] == seq
        assert time.monotonic() - started >= 0.25
        assert http.get(f"/api/viewer/links/{link}", params={"after": seq - 1, "wait": 5}).json()["seq"] == seq
        missing = http.post(f"/api/viewer/links/{link}/select", json={"callsign": "NOPE"})
        assert missing.status_code == 404 and missing.json()["detail"][0]["field"] == "callsign"
        assert http.post("/api/viewer/links/not-linked-0123456789/select", json={"callsign": "A1"}).status_code == 404
        assert http.get("/api/viewer/links/bad$link").status_code == 422
        assert http.post(f"/api/viewer/links/{link}/select", json={"callsign": 3}).status_code == 422
    # no viewer running: reads say "not connected", selections 404
    lonely = FastAPI()
    lonely.include_router(viewer_link_router(None))
    with TestClient(lonely) as http:
        assert http.get(f"/api/viewer/links/{link}").json()["connected"] is False
        assert http.post(f"/api/viewer/links/{link}/select", json={"callsign": "A1"}).status_code == 404
    # wired into the real app: ahead of the /api fallback, behind the access control
    from nav_core.scenario import load_scenario
    from server.api import create_app
    from server.service import SimulationService

    real = SimulationService(load_scenario("stream_crossing"), speed=1.0, paused=True)
    try:
        token = "router-operator-token-0123456789"
        policy = build_policy(host="127.0.0.1", port=8000, token=token, require_token=True)
        app = create_app(real, policy=policy)
        install_viewer_link(app, viewer)
        with TestClient(app, base_url="http://127.0.0.1:8000") as http:
            assert http.get(f"/api/viewer/links/{link}").status_code == 200
            refused = http.post(f"/api/viewer/links/{link}/select", json={"callsign": "A1"})
            assert refused.status_code == 401 and refused.json()["detail"][0]["field"] == "authorization"
            allowed = http.post(f"/api/viewer/links/{link}/select", json={"callsign": "A1"},
                                headers={"X-NFATC-Token": token})
            assert allowed.status_code == 200 and viewer.view(1).selected == "A1"
            assert ("POST", "/api/viewer/links/{link}/select") in __import__(
                "server.security", fromlist=["mutating_routes"]).mutating_routes(app)
    finally:
        real.close()
    del install_security


# ---------------------------------------------------------------------------- with the real service
@pytest.fixture
def real_service():
    from nav_core.scenario import load_scenario
    from server.service import SimulationService

    service = SimulationService(load_scenario("stream_crossing"), speed=1.0, paused=True)
    service.start_runner()
    yield service
    service.stop_runner()


def test_real_service_commands_are_marked_viewer(viewer_factory, real_service):
    viewer = viewer_factory(real_service)
    assert viewer.mode == "mesh" and sorted(viewer.shown_callsigns) == ["A1", "A2", "A3", "A4", "A5"]
    index = list(viewer.shown_callsigns).index("A5")
    assert viewer.select_instance(index) == "A5"
    viewer.set_priority(3)
    viewer.push()
    assert tuple(viewer.aircraft_colors[index]) == CLASS_COLORS[3]
    viewer.declare_emergency()
    viewer.push()
    assert tuple(viewer.aircraft_colors[index]) == CLASS_COLORS[0]
    changes = [e for e in real_service.events(type="priority_change")]
    assert [(e["callsign"], e["to_priority"], e["source"]) for e in changes] == [("A5", 3, "viewer"), ("A5", 0, "viewer")]
    # errors from the real service: unknown callsign (KeyError) and a bad value (ValueError)
    event = SimpleNamespace(client=None, client_id=None, target=None)
    assert viewer._guarded(event, "set class", lambda: viewer.set_priority(2, "NOPE")) is None
    assert "NOPE" in viewer._gui["message"].content
    assert viewer._guarded(event, "set class", lambda: viewer.set_priority(-4, "A1")) is None
    assert "priority" in viewer._gui["message"].content
    assert viewer._guarded(event, "emergency", lambda: viewer.declare_emergency("A5")) is None
    assert "already class 0" in viewer._gui["message"].content
    # the clock buttons and the heat map go through the service too
    viewer._clock("Step")
    assert real_service.snapshot().step == 1
    _, view = tab(viewer, 1)
    viewer.select("A1", client_id=1)
    viewer._toggle_field(True, client_id=1)
    viewer.refresh_field()
    assert view.field_image is not None and view.field_image.visible
    viewer.refresh_panel()
    assert "A1" in view.gui["selected"].content


def test_real_service_load_rebuilds_the_scene(viewer_factory, real_service):
    viewer = viewer_factory(real_service)
    viewer.select("A2")
    viewer._load("sector_random_50")
    viewer.push()
    assert viewer.selected is None
    assert viewer._static_key[0] == "sector_random_50" and viewer.shown_callsigns.size == 50
    assert viewer.lookahead_s == 120.0 and viewer.vector_seconds == 60.0           # atc: 2 min, 1 min
    viewer.refresh_panel()
    assert "sector_random_50" in viewer._gui["status"].content
    assert "aircraft: **50** (50 flying)" in viewer._gui["metrics"].content


def test_push_rate_with_real_service_running_at_max_speed():
    """N=2000 with the real runner stepping as fast as it can in the same process (a reported figure)."""
    from nav_core.generator import uniform_traffic
    from server.service import SimulationService

    service = SimulationService(uniform_traffic(2000, seed=3), speed=None, paused=False)
    service.start_runner()
    viewer = ViserViewer(service, port=0).start()
    try:
        time.sleep(3.0)
        rate, steps = viewer.push_rate_hz, service.snapshot().step
        print(f"\nN=2000, real runner at max speed ({steps} steps in 3 s): viewer {rate:.1f} Hz, "
              f"mean push {viewer.mean_push_ms:.2f} ms")
        assert viewer.pushes > 1 and viewer.errors == 0
    finally:
        viewer.stop()
        service.stop_runner()


# ---------------------------------------------------------------------------- operator token
OPERATOR_TOKEN = "viewer-operator-token-0001"


def test_without_a_token_every_tab_may_operate(viewer_factory):
    viewer = viewer_factory(FakeService(n=2))
    assert not any(name in viewer._gui for name in OPERATOR_CONTROLS)     # nothing world-changing is shared
    _, view = tab(viewer, 1)
    assert all(view.controls[name].visible for name in OPERATOR_CONTROLS)
    assert viewer.may_operate(None) and viewer.may_operate(3)
    view.controls["clock"].value = "Step"                  # every world command is the viewer's
    view.controls["load"].value = True
    time.sleep(0.05)
    assert viewer.service.calls[-2:] == [("step", 1, "viewer"), ("load", "fake_2", "viewer")]


def test_with_a_token_clients_are_read_only_until_they_enter_it(viewer_factory):
    service = FakeService(n=3)
    viewer = viewer_factory(service, token=OPERATOR_TOKEN)
    # nothing shared by all clients can change the world
    assert not any(name in viewer._gui for name in OPERATOR_CONTROLS)
    reader, theirs_view = tab(viewer, 1)
    operator, mine_view = tab(viewer, 2)
    mine, theirs = viewer._client_controls[2], viewer._client_controls[1]
    assert all(not controls[name].visible for controls in (mine, theirs) for name in OPERATOR_CONTROLS)
    assert mine["token"].visible and "Read-only" in mine["access"].content
    # a read-only client's commands are refused (a hidden control is only a hint) and nothing changes
    viewer.select("A2")
    mine["priority"].value = "2"
    for name in ("apply", "load"):
        click(mine[name])
    mine["clock"].value = "Play"
    assert service.calls == [] and not service.running
    assert [title for title, _ in operator.notifications] == ["set class refused", "load refused", "play refused"]
    assert mine["emergency"].disabled                           # and the emergency means nothing here
    # the wrong token changes nothing; the right one shows this client's controls only
    assert viewer.enter_token(2, "not-the-operator-token") is False and not viewer.may_operate(2)
    assert "not the operator token" in mine["access"].content
    mine["token"].value = OPERATOR_TOKEN
    assert viewer.may_operate(2) and not viewer.may_operate(1)
    assert all(mine[name].visible for name in OPERATOR_CONTROLS) and not mine["token"].visible
    assert mine["token"].value == "" and "Operator" in mine["access"].content
    assert not any(theirs[name].visible for name in OPERATOR_CONTROLS)
    assert not mine["emergency"].disabled and theirs["emergency"].disabled
    mine["priority"].value = "3"
    click(mine["apply"])
    assert service.calls[-1] == ("patch_aircraft", "A2", 3, None, "viewer")
    theirs["priority"].value = "4"
    click(theirs["apply"])                              # the other client is still read-only
    assert len(service.calls) == 1 and reader.notifications[-1][0] == "set class refused"
    # the operator's controls follow the service
    service.set_speed(5.0)
    viewer.push(force=True)
    viewer.refresh_panel()
    assert mine["speed"].value == theirs["speed"].value == "5"
    viewer.select("A1", client_id=2)
    assert mine["priority"].value == "1"
    # a disconnected client's authorisation goes with it
    viewer._disconnect_client(operator)
    assert not viewer.may_operate(2) and 2 not in viewer._client_controls


def test_click_without_instance_selects_the_nearest_aircraft(viewer_factory):
    service = FakeService(n=4)
    viewer = viewer_factory(service)
    x, y = service.position[2]
    # a ray from above, slightly off the aircraft, as a click on the node without an instance index
    assert viewer.select_at((x + 0.2, y - 1.0, 5.0), (0.0, 0.2, -1.0)) == "A3"
    assert viewer.selected == "A3"
    assert viewer.select_at((100.0, 100.0, 5.0), (0.0, 0.0, -1.0)) is None       # nothing near
    assert viewer.select_at((0.0, 0.0, 5.0), (0.0, 0.0, 1.0)) is None            # looking up


def test_block_modes_are_known():
    assert BLOCK_MODES == ("auto", "callsigns", "off")
