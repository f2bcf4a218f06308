"""The viser viewer without a browser: a real viser server on port 0 and a small fake service.

Checks the palette, the LoS highlight, the degraded mode above 2000 aircraft, selection by
instance index and by callsign, that GUI commands go through ``service.patch_aircraft`` with
``source="viewer"``, that service errors become notifications (never exceptions), and reports the
server-side push rate at N = 100 .. 5000 (printed, not asserted: machines are noisy).
"""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from nav_core.state import Mode, resolve_class
from server.viewer import OPERATOR_CONTROLS, ViserViewer
from server.viewer_scene import (CLASS_COLORS, HIGH_CLASS_COLOR, LOS_COLOR, aircraft_mesh, circle_segments,
                                 class_colors, cylinder_mesh, heading_quaternions, mesh_colors, phi_rgb,
                                 trail_segments)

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
                "phi": 0.5, "bound": 100.0, "time_left": 90.0, "threats": [], "yielding": []}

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

    def play(self):
        self.calls.append(("play",)); self.running = True

    def pause(self):
        self.calls.append(("pause",)); self.running = False

    def step(self, count=1):
        self.calls.append(("step", count)); self.advance()

    def reset(self):
        self.calls.append(("reset",))

    def set_speed(self, speed):
        self.calls.append(("set_speed", speed)); self.speed_factor = speed

    def load(self, scenario_name):
        self.calls.append(("load", scenario_name))
        if scenario_name not in self.list_scenarios():
            raise KeyError(scenario_name)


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
    # the push thread runs and follows the version
    service.advance()
    deadline = time.time() + 5
    while viewer._last_version != service.version and time.time() < deadline:
        time.sleep(0.02)
    assert viewer._last_version == service.version
    assert np.allclose(viewer._aircraft.batched_positions[:, :2], service.position[:5], atol=1e-4)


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


def test_selection_by_instance_and_commands(viewer_factory):
    service = FakeService(n=5)
    with service.lock:
        service.threat_owner = np.array([3, 3])
        service.threat_other = np.array([0, 1])
        service.version += 1
    viewer = viewer_factory(service)
    assert viewer.select_instance(3) == "A4"                 # what a click on instance 3 does
    assert viewer.selected == "A4"
    assert viewer.select_instance(99) is None and viewer.selected == "A4"
    viewer.push(force=True)
    sel = viewer._selection
    assert sel is not None and sel.visible
    threat_lines = [s for s in sel.points if np.allclose(s[0, :2], service.position[3], atol=1e-4)
                    and not np.allclose(s[1, :2], s[0, :2], atol=1e-3)
                    and np.any(np.all(np.isclose(s[1, :2], service.position[[0, 1]], atol=1e-4), axis=1))]
    assert len(threat_lines) == 2
    viewer.refresh_panel()
    assert "A4" in viewer._gui["selected"].content and "class" in viewer._gui["selected"].content
    # GUI buttons: emergency and set class, through the service with source="viewer"
    event = SimpleNamespace(client=None, client_id=None, target=None)
    viewer._guarded(event, "emergency", viewer.declare_emergency)
    assert service.calls[-1] == ("patch_aircraft", "A4", 0, "emergency", "viewer")
    viewer._gui["priority"].value = 2
    viewer._guarded(event, "set class", lambda: viewer.set_priority(int(viewer._gui["priority"].value)))
    assert service.calls[-1] == ("patch_aircraft", "A4", 2, None, "viewer")
    # the dropdown (small worlds) lists the callsigns and selects
    assert "A1" in viewer._gui["callsign"].options
    viewer.select("A1")
    assert viewer._gui["callsign"].value == "A1"
    viewer.select(None)
    viewer.push(force=True)
    assert not viewer._selection.visible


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
    assert "priority must be >= 0" in viewer._gui["message"].content
    assert viewer._guarded(event, "load", lambda: viewer._load("nope")) is None
    viewer.push(force=True)                # the viewer survives a vanished selection
    viewer.refresh_panel()
    assert "no longer" in viewer._gui["selected"].content
    assert viewer._thread.is_alive()


def test_phi_heat_map(viewer_factory):
    service = FakeService(n=3)
    viewer = viewer_factory(service)
    viewer.select("A1")
    viewer._toggle_field(True)
    viewer.refresh_field()
    assert viewer._field is not None and viewer._field.visible
    assert viewer._field.render_width == pytest.approx(40.0 * 96 / 95, rel=1e-3)
    service.patch_aircraft("A2", priority=0)
    viewer.select("A2")
    viewer.refresh_field()                 # class 0 has no field: a message, no crash
    assert "no field" in viewer._gui["field"].content
    viewer._toggle_field(False)
    assert not viewer._field.visible


def test_degrades_above_2000(viewer_factory):
    service = FakeService(n=2500, sector_radius=80.0)
    viewer = viewer_factory(service)
    assert viewer.mode == "points"
    assert viewer._aircraft.points.shape == (2500, 3)
    for _ in range(5):
        service.advance(1.0)
        viewer.push()
    assert viewer._trails is None
    assert viewer._gui["callsign"].options == ("(none)",)      # no 2500-entry dropdown
    small = FakeService(n=2000, sector_radius=80.0)
    v2 = viewer_factory(small)
    assert v2.mode == "mesh"


def _measure(n: int, pushes: int = 30, loop_seconds: float = 1.5) -> tuple[float, float, float, str]:
    """At N aircraft: (mean push ms, achievable Hz = 1000 / mean, Hz the push loop really ran at while
    a fake simulation advanced at ~100 Hz, the viewer's mode)."""
    service = FakeService(n=n, sector_radius=max(20.0, 2.0 * np.sqrt(n)))
    viewer = ViserViewer(service, port=0, rate_hz=1e-3)      # the thread idles: we push by hand
    viewer.start()
    try:
        costs = []
        for k in range(pushes):
            service.advance(0.5)
            if k == pushes // 2:
                with service.lock:
                    service.priority[: n // 10] = 2             # a recolour in the middle
                    service.version += 1
            t0 = time.perf_counter()
            viewer.push()
            costs.append((time.perf_counter() - t0) * 1000)
        mean = float(np.mean(costs[3:]))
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
        return mean, 1000.0 / mean, rate, viewer.mode
    finally:
        viewer.stop()


def test_push_rate_reported():
    lines = []
    for n in (100, 1000, 2000, 5000):
        mean_ms, capacity, rate, mode = _measure(n)
        lines.append(f"N={n:5d} ({mode:6s}): push {mean_ms:5.2f} ms (up to {capacity:6.0f} Hz); "
                     f"loop ran at {rate:4.1f} Hz (target {5 if mode == 'points' else 20})")
        assert capacity > 0 and rate > 0
    print("\nviewer push rates (server side, no browser attached):\n  " + "\n  ".join(lines))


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
    # the clock buttons and the heat map go through the service too
    viewer._clock("Step")
    assert real_service.snapshot().step == 1
    viewer.select("A1")
    viewer._toggle_field(True)
    viewer.refresh_field()
    assert viewer._field is not None and viewer._field.visible
    viewer.refresh_panel()
    assert "A1" in viewer._gui["selected"].content


def test_real_service_load_rebuilds_the_scene(viewer_factory, real_service):
    viewer = viewer_factory(real_service)
    viewer.select("A2")
    viewer._load("sector_random_50")
    viewer.push()
    assert viewer.selected is None
    assert viewer._static_key[0] == "sector_random_50" and viewer.shown_callsigns.size == 50
    viewer.refresh_panel()
    assert "sector_random_50" in viewer._gui["status"].content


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


class FakeClient:
    """A viser client as the viewer sees it: an id, a GUI to build into, notifications.  Its GUI is
    the server's here (no browser); the real per-client GUI is checked in tests/test_browser.py."""

    def __init__(self, client_id: int, gui):
        self.client_id = client_id
        self.gui = gui
        self.notifications: list[tuple] = []

    def add_notification(self, title, body, **kw):
        self.notifications.append((title, body))


def click(button) -> None:
    button.value = True           # what a press does server-side: the click callbacks run
    time.sleep(0.05)


def test_without_a_token_the_controls_are_shared(viewer_factory):
    viewer = viewer_factory(FakeService(n=2))
    assert all(name in viewer._gui for name in OPERATOR_CONTROLS)
    assert viewer.may_operate(None) and viewer.may_operate(3)


def test_with_a_token_clients_are_read_only_until_they_enter_it(viewer_factory):
    service = FakeService(n=3)
    viewer = viewer_factory(service, token=OPERATOR_TOKEN)
    # nothing shared by all clients can change the world
    assert not any(name in viewer._gui for name in OPERATOR_CONTROLS)
    reader, operator = FakeClient(1, viewer.server.gui), FakeClient(2, viewer.server.gui)
    viewer._add_operator_controls(reader)
    viewer._add_operator_controls(operator)
    mine, theirs = viewer._client_controls[2], viewer._client_controls[1]
    assert all(not controls[name].visible for controls in (mine, theirs) for name in OPERATOR_CONTROLS)
    assert mine["token"].visible and "Read-only" in mine["access"].content
    # a read-only client's commands are refused (a hidden control is only a hint) and nothing changes
    viewer.select("A2")
    for name in ("emergency", "apply", "load"):
        click(mine[name])
    mine["clock"].value = "Play"
    assert service.calls == [] and not service.running
    assert [title for title, _ in operator.notifications] == ["emergency refused", "set class refused",
                                                              "load refused", "play refused"]
    # the wrong token changes nothing; the right one shows this client's controls only
    assert viewer.enter_token(2, "not-the-operator-token") is False and not viewer.may_operate(2)
    assert "not the operator token" in mine["access"].content
    mine["token"].value = OPERATOR_TOKEN
    assert viewer.may_operate(2) and not viewer.may_operate(1)
    assert all(mine[name].visible for name in OPERATOR_CONTROLS) and not mine["token"].visible
    assert mine["token"].value == "" and "Operator" in mine["access"].content
    assert not any(theirs[name].visible for name in OPERATOR_CONTROLS)
    click(mine["emergency"])
    assert service.calls[-1] == ("patch_aircraft", "A2", 0, "emergency", "viewer")
    click(theirs["emergency"])                         # the other client is still read-only
    assert len(service.calls) == 1 and reader.notifications[-1][0] == "emergency refused"
    # the operator's controls follow the service like the shared ones do
    service.set_speed(5.0)
    viewer.push(force=True)
    viewer.refresh_panel()
    assert mine["speed"].value == theirs["speed"].value == "5"
    viewer.select("A1")
    assert mine["priority"].value == 1
    # a disconnected client's authorisation goes with it
    viewer._drop_operator_controls(operator)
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
