"""REST API tests through FastAPI's TestClient, on a paused service driven with /step.

Covers every endpoint's success and error paths, that rejected requests change nothing, and the
emergency behaviour of the stream-crossing scenario (paper Fig. 5 -> Fig. 6 at run time).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from nav_core.scenario import load_scenario
from server.api import WEB_DIR, create_app, validation_problems
from server.service import SimulationService
from server.timing import server_duration_ms, server_phases_ms

JSON = {"content-type": "application/json"}


@pytest.fixture()
def client(service: SimulationService) -> TestClient:
    return TestClient(create_app(service, viewer_port=8123))


def fields_of(response) -> list[str]:
    return [problem["field"] for problem in response.json()["detail"]]


def world(client: TestClient) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """What a rejected request must leave unchanged: every aircraft and the run state."""
    simulation = client.get("/api/simulation").json()
    kept = {key: simulation[key] for key in ("step", "time", "running", "speed", "dt", "counts", "metrics",
                                             "controller", "scenario")}
    return client.get("/api/aircraft").json(), kept


def spawn_body(**changes: Any) -> dict[str, Any]:
    body = {"callsign": "NEW1", "x": 5.0, "y": 10.0, "heading": 180, "speed": 1.0, "radius": 0.5, "priority": 1,
            "target": {"x": 5.0, "y": -10.0}, "on_arrival": "hold"}
    body.update(changes)
    return body


# ---------------------------------------------------------------------------- reads
def test_every_response_says_how_long_the_service_took(client: TestClient) -> None:
    """Server-Timing: app;dur=<ms> on answers, errors and the fallback alike (one header each)."""
    callsign = client.get("/api/aircraft").json()[0]["callsign"]
    for response in (client.get("/api/health"), client.patch(f"/api/aircraft/{callsign}", json={"priority": 2}),
                     client.patch("/api/aircraft/NOPE", json={"priority": 2}), client.get("/api/no/such/path"),
                     client.patch(f"/api/aircraft/{callsign}", json={"priority": -1})):
        values = response.headers.get_list("server-timing")
        assert len(values) == 1, (response.status_code, values)
        duration = server_duration_ms(values[0])
        assert duration is not None and 0.0 <= duration < 60_000.0, values
    assert server_duration_ms(None) is None and server_duration_ms("db;dur=3") is None
    assert server_duration_ms('db;dur=3, app;desc="x";dur="12.5"') == 12.5
    assert server_duration_ms("app;dur=abc") is None


def test_a_command_says_where_its_time_went(tmp_path) -> None:
    """A command's Server-Timing has its phases (waiting for the simulation, applying it, its audit
    row's commit with a run store), each within the whole; a read has none."""
    from nav_core.scenario import load_scenario
    from server.run_store import RunStore
    for store in (None, RunStore(tmp_path / "runs.sqlite")):
        service = SimulationService(load_scenario("stream_crossing"), paused=True, store=store)
        client = TestClient(create_app(service))
        callsign = client.get("/api/aircraft").json()[0]["callsign"]
        phases = server_phases_ms(client.patch(f"/api/aircraft/{callsign}", json={"priority": 2})
                                  .headers["server-timing"])
        expected = {"app", "lock", "apply"} | ({"store"} if store is not None else set())
        assert set(phases) == expected, phases
        assert all(0.0 <= phases[name] <= phases["app"] for name in expected - {"app"})
        assert sum(phases[name] for name in expected - {"app"}) <= phases["app"] + 0.05   # rounding
        assert set(server_phases_ms(client.get("/api/simulation").headers["server-timing"])) == {"app"}
        service.close()


def test_health_and_viewer_and_docs(client: TestClient) -> None:
    assert client.get("/api/health").json() == {"status": "ok", "step": 0, "time": 0.0, "problems": []}
    assert client.get("/api/viewer").json() == {"port": 8123}
    client.app.state.viewer_port = None
    assert client.get("/api/viewer").json() == {"port": None}
    schema = client.get("/openapi.json").json()
    for path in ("/api/aircraft/{callsign}", "/api/simulation", "/api/events", "/api/scenarios"):
        assert path in schema["paths"]
    assert client.get("/docs").status_code == 200


def test_simulation_state(client: TestClient) -> None:
    state = client.get("/api/simulation").json()
    assert state["scenario"] == "stream_crossing" and state["units"] == "unitless"
    assert state["step"] == 0 and state["running"] is False and state["speed"] == 1.0 and state["dt"] == 0.01
    assert state["counts"]["by_class"] == {"1": 4, "2": 1}
    assert state["counts"]["by_status"]["active"] == 5 and state["counts"]["by_mode"] == {"normal": 5}
    assert {"los_controlled", "los_uncontrolled", "min_clearance", "arrivals", "worst_arrival_ratio",
            "limited_steps_total", "past_bound", "stuck", "still_flying", "stalled", "encounters_controlled",
            "encounters_controlled_controlled", "encounters_controlled_class0", "deepest_intrusion",
            "progress_median", "progress_mean", "stretch_median", "stretch_p95", "delay_median", "delay_max",
            "speed_change_p50", "speed_change_p99", "speed_change_max", "speed_change_unit", "at_bound_share",
            "max_speed_demand", "boundary_violations"} <= set(state["metrics"])
    assert state["metrics"]["stuck"] == state["metrics"]["still_flying"] == 5   # stuck: deprecated alias
    assert state["metrics"]["stalled"] == 0 and state["metrics"]["speed_change_unit"] == "units/s^2"
    assert state["metrics"]["min_clearance"] is None      # no step yet: inf is never sent
    assert state["error"] is None and state["lagging"] is False
    assert {"ms_per_step", "us_per_agent_step", "snapshot_ms"} <= set(state["step_cost"])


def test_aircraft_list_filters_and_detail(client: TestClient) -> None:
    client.post("/api/simulation/step", json={"count": 10})
    everyone = client.get("/api/aircraft").json()
    assert [a["callsign"] for a in everyone] == ["A1", "A2", "A3", "A4", "A5"]
    assert [a["callsign"] for a in client.get("/api/aircraft", params={"priority": 2}).json()] == ["A5"]
    assert len(client.get("/api/aircraft", params={"mode": "normal", "status": "active"}).json()) == 5
    assert client.get("/api/aircraft", params={"status": "holding"}).json() == []
    a5 = client.get("/api/aircraft/A5").json()
    assert a5 == next(a for a in everyone if a["callsign"] == "A5")
    assert a5["priority"] == 2 and a5["mode"] == "normal" and a5["target"] == {"x": 0.0, "y": 12.0}
    assert math.isclose(a5["heading"], 90.0, abs_tol=1.0) and a5["speed"] > 0
    assert a5["bound"] == pytest.approx(250.0) and a5["time_left"] == pytest.approx(250.0 - 0.1)
    assert a5["phi"] is not None and 0 < a5["phi"] < 1 and a5["limited_steps"] == 0
    assert a5["path_length"] == pytest.approx(0.1, rel=0.05)       # flown: 10 steps of 0.01 s at speed 1
    assert a5["progress"] is not None and 0.5 < a5["progress"] <= 1.0 + 1e-9 and a5["stretch"] is None
    assert client.get("/api/aircraft").headers["x-total-count"] == "5"
    page = client.get("/api/aircraft", params={"offset": 1, "limit": 2})
    assert [a["callsign"] for a in page.json()] == ["A2", "A3"] and page.headers["x-total-count"] == "5"
    assert [a["callsign"] for a in client.get("/api/aircraft", params={"offset": 4, "limit": 10}).json()] == ["A5"]
    assert client.get("/api/aircraft", params={"offset": 9}).json() == []
    assert client.get("/api/aircraft", params={"mode": "normal", "limit": 1}).headers["x-total-count"] == "5"
    for bad, field in (({"priority": -1}, "priority"), ({"mode": "bogus"}, "mode"), ({"status": "gone"}, "status"),
                       ({"limit": 0}, "limit"), ({"offset": -1}, "offset"), ({"limit": "many"}, "limit")):
        response = client.get("/api/aircraft", params=bad)
        assert response.status_code == 422 and field in fields_of(response)


def test_unknown_callsign_is_404_everywhere(client: TestClient) -> None:
    before = world(client)
    for method, url, body in (("GET", "/api/aircraft/NOPE", None), ("PATCH", "/api/aircraft/NOPE", {"priority": 1}),
                              ("DELETE", "/api/aircraft/NOPE", None), ("GET", "/api/aircraft/NOPE/field", None)):
        response = client.request(method, url, json=body)
        assert response.status_code == 404, (method, url)
        assert fields_of(response) == ["callsign"]
    assert world(client) == before


def test_field_heat_map(client: TestClient) -> None:
    client.post("/api/simulation/step", json={"count": 1})
    grid = client.get("/api/aircraft/A5/field", params={"size": 16}).json()
    assert grid["callsign"] == "A5" and grid["step"] == 1 and grid["size"] == 16
    assert len(grid["xs"]) == len(grid["ys"]) == 16 and grid["xs"][0] == -20.0 and grid["xs"][-1] == 20.0
    phi = np.array(grid["phi"], dtype=float)
    assert phi.shape == (16, 16) and np.all((phi >= 0) & (phi <= 1))
    assert len(client.get("/api/aircraft/A1/field").json()["phi"]) == 64
    for size in (7, 257, "x"):
        response = client.get("/api/aircraft/A5/field", params={"size": size})
        assert response.status_code == 422 and fields_of(response) == ["size"]


# ---------------------------------------------------------------------------- run control
def test_step_start_pause_reset(client: TestClient) -> None:
    assert client.post("/api/simulation/step").json()["step"] == 1            # no body: one step
    result = client.post("/api/simulation/step", json={"count": 99}).json()
    assert result["step"] == 100 and result["steps_done"] == 99 and result["time"] == pytest.approx(1.0)
    for count in (0, 10_001, 1.5, "3", None):
        response = client.post("/api/simulation/step", json={"count": count})
        assert response.status_code == 422 and fields_of(response) == ["count"], count
    assert client.post("/api/simulation/step", json={"count": 1, "extra": 1}).status_code == 422
    assert client.post("/api/simulation/start").json()["running"] is True
    assert client.get("/api/simulation").json()["running"] is True
    assert client.post("/api/simulation/pause").json()["running"] is False
    reset = client.post("/api/simulation/reset").json()
    assert reset["step"] == 0 and reset["time"] == 0.0 and reset["scenario"] == "stream_crossing"
    assert [e["type"] for e in client.get("/api/events", params={"type": "reset"}).json()["events"]] == ["reset"]


def test_patch_simulation_speed_dt_controller(client: TestClient) -> None:
    state = client.patch("/api/simulation", json={"speed": "max"}).json()
    assert state["speed"] == "max"
    state = client.patch("/api/simulation", json={"speed": 4, "dt": 0.02, "controller": {"k_phi": 3.0}}).json()
    assert state["speed"] == 4.0 and state["dt"] == 0.02 and state["controller"]["k_phi"] == 3.0
    assert state["controller"]["k"] == 4.0                                      # partial: the rest kept
    assert client.post("/api/simulation/step", json={"count": 1}).json()["time"] == pytest.approx(0.02)
    before = world(client)
    for body, field in (({"speed": 0}, "speed"), ({"speed": -1}, "speed"), ({"speed": "fast"}, "speed"),
                        ({"dt": 0}, "dt"), ({"dt": "NaN"}, "dt"), ({"controller": {"k": 0.5}}, "controller.k"),
                        ({"controller": {"coop_threshold": 1.5}}, "controller.coop_threshold"),
                        ({"controller": {"nope": 1}}, "controller.nope"), ({"warp": 9}, "warp")):
        response = client.patch("/api/simulation", json=body)
        assert response.status_code == 422 and field in fields_of(response), body
    response = client.patch("/api/simulation", content='{"speed": NaN, "dt": Infinity}', headers=JSON)
    assert response.status_code == 422 and set(fields_of(response)) == {"speed", "dt"}
    assert world(client) == before


def test_load_by_name_inline_and_errors(client: TestClient) -> None:
    result = client.post("/api/simulation/load", json={"scenario": "three_obstacles"}).json()
    assert result["scenario"] == "three_obstacles" and result["step"] == 0 and result["running"] is False
    assert {a["mode"] for a in client.get("/api/aircraft").json()} == {"normal", "obstacle"}
    inline = client.get("/api/scenarios/stream_crossing").json()
    inline["name"] = "inline_copy"
    inline["aircraft"] = inline["aircraft"][:2]
    result = client.post("/api/simulation/load", json={"inline": inline, "paused": True}).json()
    assert result["scenario"] == "inline_copy"
    assert [a["callsign"] for a in client.get("/api/aircraft").json()] == ["A1", "A2"]
    assert client.get("/api/scenarios/inline_copy").status_code == 200        # the loaded one is readable

    before = world(client)
    response = client.post("/api/simulation/load", json={"scenario": "no_such_thing"})
    assert response.status_code == 404 and fields_of(response) == ["scenario"]
    for body in ({}, {"scenario": "stream_crossing", "inline": inline}):
        response = client.post("/api/simulation/load", json=body)
        assert response.status_code == 422 and fields_of(response) == ["scenario"]
    bad = dict(inline, aircraft=[dict(inline["aircraft"][0], speed=-1)])
    response = client.post("/api/simulation/load", json={"inline": bad})
    assert response.status_code == 422 and "inline.aircraft[0].speed" in fields_of(response)
    assert world(client) == before


# ---------------------------------------------------------------------------- scenarios
def test_scenarios_list_get_upload(client: TestClient) -> None:
    listed = {s["name"]: s for s in client.get("/api/scenarios").json()}
    assert {"stream_crossing", "three_obstacles", "sector_random_50"} <= set(listed)
    assert listed["stream_crossing"]["source"] == "bundled" and "Fig. 5" in listed["stream_crossing"]["description"]
    body = client.get("/api/scenarios/stream_crossing").json()
    assert body["name"] == "stream_crossing" and len(body["aircraft"]) == 5 and body["sensing_range"] == 3
    response = client.get("/api/scenarios/nope")
    assert response.status_code == 404 and fields_of(response) == ["scenario"]

    body["name"] = "uploaded_one"
    body["description"] = "an uploaded copy"
    created = client.post("/api/scenarios", json=body)
    assert created.status_code == 201 and created.json() == {"name": "uploaded_one", "description": "an uploaded copy",
                                                            "source": "uploaded"}
    assert client.get("/api/scenarios/uploaded_one").json()["aircraft"] == body["aircraft"]
    assert "uploaded_one" in {s["name"] for s in client.get("/api/scenarios").json()}
    assert client.post("/api/simulation/load", json={"scenario": "uploaded_one"}).json()["scenario"] == "uploaded_one"
    for name in ("uploaded_one", "stream_crossing"):
        response = client.post("/api/scenarios", json=dict(body, name=name))
        assert response.status_code == 409 and fields_of(response) == ["name"]


def test_bad_scenario_upload_names_the_fields(client: TestClient) -> None:
    before = client.get("/api/scenarios").json()
    bad = {"name": "bad_one", "sector_radius": 10, "sensing_range": 20,
           "aircraft": [{"callsign": "X1", "x": 0, "y": 0, "speed": -1, "radius": 1, "target": {"x": 1, "y": 1}}]}
    response = client.post("/api/scenarios", json=bad)
    assert response.status_code == 422
    assert "aircraft[0].speed" in fields_of(response)
    response = client.post("/api/scenarios", json={"name": "bad_two", "sector_radius": 10, "sensing_range": 3,
                                                   "wind": 5})
    assert response.status_code == 422 and fields_of(response) == ["wind"]
    response = client.post("/api/scenarios", content='{"name": "nan", "sector_radius": NaN, "sensing_range": 3}',
                           headers=JSON)
    assert response.status_code == 422 and fields_of(response) == ["sector_radius"]
    response = client.post("/api/scenarios", content="{not json", headers=JSON)
    assert response.status_code == 422 and fields_of(response) == ["body"]
    assert client.post("/api/scenarios", json=[1, 2]).status_code == 422
    assert client.get("/api/scenarios").json() == before


# ---------------------------------------------------------------------------- aircraft changes
def test_patch_aircraft_class_target_speed(client: TestClient) -> None:
    client.post("/api/simulation/step", json={"count": 5})
    result = client.patch("/api/aircraft/A5", json={"priority": 0}).json()      # 0 without mode: emergency
    assert result["applies_at_step"] == 6
    assert result["aircraft"]["priority"] == 0 and result["aircraft"]["mode"] == "emergency"
    assert result["aircraft"]["phi"] is None and result["aircraft"]["time_left"] is None
    result = client.patch("/api/aircraft/A5", json={"priority": 3}).json()      # back to normal NF control
    assert (result["aircraft"]["priority"], result["aircraft"]["mode"]) == (3, "normal")
    result = client.patch("/api/aircraft/A1", json={"priority": 0, "mode": "faulty"}).json()
    assert (result["aircraft"]["priority"], result["aircraft"]["mode"]) == (0, "faulty")
    result = client.patch("/api/aircraft/A1", json={"mode": "normal", "priority": 1}).json()
    assert (result["aircraft"]["priority"], result["aircraft"]["mode"]) == (1, "normal")
    result = client.patch("/api/aircraft/A2", json={"target": {"x": 10, "y": 0}, "speed": 1.5}).json()
    assert result["aircraft"]["target"] == {"x": 10.0, "y": 0.0} and result["aircraft"]["desired_speed"] == 1.5
    changes = client.get("/api/events", params={"type": "priority_change"}).json()["events"]
    assert [(e["callsign"], e["from_priority"], e["to_priority"], e["to_mode"], e["source"]) for e in changes] == [
        ("A5", 2, 0, "emergency", "api"), ("A5", 0, 3, "normal", "api"), ("A1", 1, 0, "faulty", "api"),
        ("A1", 0, 1, "normal", "api")]
    assert client.get("/api/events", params={"type": "aircraft_change"}).json()["events"][0]["callsign"] == "A2"


def test_rejected_patches_change_nothing(client: TestClient) -> None:
    client.post("/api/simulation/step", json={"count": 3})
    before = world(client)
    cases = [({"priority": -1}, "priority"), ({"priority": 1001}, "priority"), ({"priority": 1.5}, "priority"),
             ({"priority": "1"}, "priority"), ({"priority": True}, "priority"), ({"mode": "bogus"}, "mode"),
             ({"priority": 2, "mode": "emergency"}, "mode"), ({"priority": 0, "mode": "normal"}, "mode"),
             ({"target": {"x": 50, "y": 0}}, "target"), ({"target": {"x": 1}}, "target.y"),
             ({"speed": -1}, "speed"), ({"speed": 0}, "speed"), ({"color": "red"}, "color"), ({}, "body"),
             ({"priority": 0, "target": {"x": 99, "y": 99}}, "target")]
    for body, field in cases:
        response = client.patch("/api/aircraft/A3", json=body)
        assert response.status_code == 422, body
        assert field in fields_of(response), (body, response.json())
    for text, field in (('{"priority": NaN}', "priority"), ('{"speed": NaN}', "speed"),
                        ('{"target": {"x": NaN, "y": 0}}', "target.x"), ('{"speed": Infinity}', "speed")):
        response = client.patch("/api/aircraft/A3", content=text, headers=JSON)
        assert response.status_code == 422 and field in fields_of(response), text
    assert world(client) == before
    assert client.get("/api/events", params={"type": "priority_change"}).json()["events"] == []


def test_spawn_and_delete(client: TestClient) -> None:
    created = client.post("/api/aircraft", json=spawn_body())
    assert created.status_code == 201
    assert created.json()["callsign"] == "NEW1" and created.json()["heading"] == pytest.approx(180.0)
    assert len(client.get("/api/aircraft").json()) == 6
    client.post("/api/simulation/step", json={"count": 2})
    assert client.get("/api/aircraft/NEW1").json()["y"] < 10.0
    spawned = client.get("/api/events", params={"type": "spawn"}).json()["events"]
    assert [(e["callsign"], e["source"]) for e in spawned] == [("NEW1", "api")]
    removed = client.delete("/api/aircraft/NEW1")
    assert removed.status_code == 200 and removed.json() == {"callsign": "NEW1", "step": 2}
    assert client.get("/api/aircraft/NEW1").status_code == 404
    assert client.get("/api/simulation").json()["counts"]["by_status"]["removed"] == 1
    assert client.delete("/api/aircraft/NEW1").status_code == 404
    assert client.post("/api/aircraft", json=spawn_body()).status_code == 201     # the callsign is free again


def test_rejected_spawns_change_nothing(client: TestClient) -> None:
    before = world(client)
    conflicts = [(spawn_body(callsign="A1"), "callsign"), (spawn_body(x=-12.0, y=-5.0), "x")]
    for body, field in conflicts:
        response = client.post("/api/aircraft", json=body)
        assert response.status_code == 409 and fields_of(response) == [field], body
    invalid = [(spawn_body(x=30.0), "x"), (spawn_body(target={"x": 0, "y": 25}), "target"),
               (spawn_body(radius=2.0), "radius"), (spawn_body(priority=-1), "priority"),
               (spawn_body(mode="bogus"), "mode"), (spawn_body(speed=-2), "speed"), (spawn_body(wings=2), "wings"),
               (spawn_body(callsign="bad callsign!"), "callsign")]
    for body, field in invalid:
        response = client.post("/api/aircraft", json=body)
        assert response.status_code == 422 and field in fields_of(response), (body, response.json())
    response = client.post("/api/aircraft", content=json.dumps(spawn_body()).replace('"x": 5.0', '"x": NaN', 1),
                           headers=JSON)
    assert response.status_code == 422 and fields_of(response) == ["x"]
    response = client.post("/api/aircraft", json=spawn_body(priority=2, mode="emergency"))
    assert response.status_code == 422
    assert world(client) == before
    assert client.get("/api/events", params={"type": "spawn"}).json()["events"] == []


# ---------------------------------------------------------------------------- events and stream
def test_events_paging(client: TestClient, service: SimulationService) -> None:
    for priority in (3, 4, 5, 6):
        client.patch("/api/aircraft/A5", json={"priority": priority})
    first = client.get("/api/events", params={"limit": 2}).json()
    assert [e["type"] for e in first["events"]] == ["scenario_loaded", "priority_change"]
    seqs = [e["seq"] for e in first["events"]]
    assert seqs == sorted(seqs) and first["next_since"] == seqs[-1]
    rest = client.get("/api/events", params={"since": first["next_since"]}).json()
    assert [e["to_priority"] for e in rest["events"]] == [4, 5, 6]
    assert client.get("/api/events", params={"since": rest["next_since"]}).json()["events"] == []
    typed = client.get("/api/events", params={"type": "priority_change", "limit": 1}).json()
    assert typed["events"][0]["to_priority"] == 3
    nothing = client.get("/api/events", params={"type": "arrival"}).json()
    assert nothing == {"events": [], "next_since": rest["next_since"]}
    for params in ({"since": -1}, {"limit": 0}, {"limit": 1001}):
        assert client.get("/api/events", params=params).status_code == 422


def test_websocket_stream(client: TestClient) -> None:
    with client.websocket_connect("/api/stream") as socket:
        frame = socket.receive_json()
        assert frame["step"] == 0 and frame["callsign"] == ["A1", "A2", "A3", "A4", "A5"]
        assert {"x", "y", "heading", "speed", "priority", "mode", "status", "time"} <= set(frame)
        client.post("/api/simulation/step", json={"count": 10})
        frame = socket.receive_json()
        while frame["step"] < 10:               # a multi-step request publishes every step it takes
            frame = socket.receive_json()
        assert frame["step"] == 10 and frame["x"][0] == pytest.approx(-11.9, abs=1e-3)


def test_static_console_does_not_shadow_the_api(client: TestClient) -> None:
    assert client.get("/api/health").status_code == 200
    if (WEB_DIR / "index.html").exists():
        response = client.get("/")
        assert response.status_code == 200 and "html" in response.headers["content-type"]


def test_validation_problems_merge_union_branches() -> None:
    errors = [{"loc": ("body", "speed", "constrained-float"), "msg": "Input should be a finite number",
               "type": "finite_number"},
              {"loc": ("body", "speed", "literal['max']"), "msg": "Input should be 'max'", "type": "literal_error"},
              {"loc": ("body", "aircraft", 3, "x"), "msg": "Field required", "type": "missing"},
              {"loc": ("query", "size"), "msg": "too big", "type": "less_than_equal"}]
    assert validation_problems(errors) == [
        {"field": "speed", "message": "Input should be a finite number or Input should be 'max'"},
        {"field": "aircraft[3].x", "message": "Field required"}, {"field": "size", "message": "too big"}]


# ---------------------------------------------------------------------------- behaviour: run-time emergency
def test_declared_emergency_flies_straight_and_the_stream_yields(client: TestClient) -> None:
    """stream_crossing: at t = 8 s the operator declares A5 an emergency.  From the next step the
    others treat it as a threat and it flies direct; they deviate, keep separation and arrive."""
    client.post("/api/simulation/step", json={"count": 800})
    a5 = client.get("/api/aircraft/A5").json()
    start = np.array([a5["x"], a5["y"]])
    goal = np.array([a5["target"]["x"], a5["target"]["y"]])
    result = client.patch("/api/aircraft/A5", json={"priority": 0, "mode": "emergency"}).json()
    assert result["applies_at_step"] == 801 and result["aircraft"]["mode"] == "emergency"

    def within_range(states: dict[str, dict[str, Any]]) -> set[str]:
        me = states["A5"]
        return {cs for cs in ("A1", "A2", "A3", "A4")
                if math.hypot(states[cs]["x"] - me["x"], states[cs]["y"] - me["y"]) < 3.0}

    client.post("/api/simulation/step", json={"count": 1})
    line = (goal - start) / np.linalg.norm(goal - start)
    normal = np.array([-line[1], line[0]])
    deviation, yielded, stream_start = 0.0, set(), None
    for _ in range(400):
        states = {a["callsign"]: a for a in client.get("/api/aircraft").json()}
        if stream_start is None:
            stream_start = {cs: (states[cs]["x"], states[cs]["y"]) for cs in ("A1", "A2", "A3", "A4")}
        close = within_range(states)
        assert set(states["A5"]["yielding"]) == close
        for cs in close:
            assert "A5" in states[cs]["threats"]
        yielded |= close
        deviation = max(deviation, abs(float((np.array([states["A5"]["x"], states["A5"]["y"]]) - start) @ normal)))
        if all(a["status"] == "holding" for a in states.values()):
            break
        client.post("/api/simulation/step", json={"count": 10})
    else:
        pytest.fail("not everyone arrived")

    assert yielded, "A5 never came within sensing range of the stream"
    assert deviation < 0.05 * np.linalg.norm(goal - start)
    assert max(states[cs]["max_deviation"] for cs in ("A1", "A2", "A3", "A4")) > 0.5
    simulation = client.get("/api/simulation").json()
    assert simulation["metrics"]["los_controlled"] == 0
    assert simulation["metrics"]["arrivals"] == 5 and simulation["counts"]["by_status"]["holding"] == 5
    changes = client.get("/api/events", params={"type": "priority_change"}).json()["events"]
    assert [(e["callsign"], e["to_priority"], e["to_mode"], e["source"], e["step"]) for e in changes] == [
        ("A5", 0, "emergency", "api", 800)]
    arrivals = client.get("/api/events", params={"type": "arrival"}).json()["events"]
    assert sorted(e["callsign"] for e in arrivals) == ["A1", "A2", "A3", "A4", "A5"]


# ---------------------------------------------------------------------------- faults through the API
def test_fault_in_the_runner_pauses_and_the_api_stays_up() -> None:
    service = SimulationService(load_scenario("stream_crossing"), speed=None)
    service.start_runner()
    try:
        with TestClient(create_app(service)) as client:
            wait_until(lambda: client.get("/api/simulation").json()["step"] > 5)
            service.inject_fault(2, "sensor exploded")
            wait_until(lambda: client.get("/api/simulation").json()["running"] is False)
            state = client.get("/api/simulation").json()
            assert state["error"] == "InjectedFault: sensor exploded"
            errors = client.get("/api/events", params={"type": "error"}).json()["events"]
            assert len(errors) == 1 and errors[0]["message"] == state["error"] and errors[0]["traceback"]
            assert errors[0]["failed_step"] == state["step"] + 1
            assert len(client.get("/api/aircraft").json()) == 5                 # last good state readable
            assert client.get("/api/aircraft/A1").json()["x"] > -12.0
            assert client.get("/api/health").json()["step"] == state["step"]
            assert client.patch("/api/aircraft/A2", json={"priority": 2}).status_code == 200   # applied paused
            service.clear_fault()
            assert client.post("/api/simulation/start").json()["error"] is None
            wait_until(lambda: client.get("/api/simulation").json()["step"] > state["step"] + 10)
            assert client.get("/api/simulation").json()["running"] is True
    finally:
        service.stop_runner()


def wait_until(condition, timeout: float = 20.0) -> None:
    import time
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail("condition not reached in time")
        time.sleep(0.01)


# ---------------------------------------------------------------------------- console source, events paging, stream events
CONSOLE = {"content-type": "application/json", "X-NFATC-Source": "console"}


def test_commands_name_their_source(client: TestClient) -> None:
    """X-NFATC-Source: console is recorded as the source of the command's events; any other value
    (or none) is "api"."""
    assert client.patch("/api/aircraft/A5", json={"priority": 3}, headers=CONSOLE).status_code == 200
    assert client.patch("/api/aircraft/A4", json={"priority": 3},
                        headers={**JSON, "X-NFATC-Source": "viewer"}).status_code == 200
    assert client.patch("/api/aircraft/A3", json={"priority": 3}).status_code == 200
    changes = client.get("/api/events", params={"type": "priority_change"}).json()["events"]
    assert [(e["callsign"], e["source"]) for e in changes] == [("A5", "console"), ("A4", "api"), ("A3", "api")]
    assert client.post("/api/simulation/reset", headers=CONSOLE).json()["step"] == 0
    assert client.get("/api/events", params={"type": "reset"}).json()["events"][-1]["source"] == "console"
    header = client.get("/openapi.json").json()["paths"]["/api/aircraft/{callsign}"]["patch"]["parameters"]
    assert any(p["name"] == "X-NFATC-Source" and p["in"] == "header" for p in header)


def test_events_before_and_several_types(client: TestClient) -> None:
    for priority in (3, 4, 5, 6):
        client.patch("/api/aircraft/A5", json={"priority": priority})
    client.post("/api/simulation/reset")
    everything = client.get("/api/events", params={"limit": 1000}).json()["events"]
    seqs = [e["seq"] for e in everything]
    assert [e["type"] for e in everything] == ["scenario_loaded"] + ["priority_change"] * 4 + ["reset"]
    # the newest two before the last event, oldest first; next_since = the largest returned
    page = client.get("/api/events", params={"before": seqs[-1], "limit": 2}).json()
    assert [e["seq"] for e in page["events"]] == seqs[-3:-1] and page["next_since"] == seqs[-2]
    older = client.get("/api/events", params={"before": page["events"][0]["seq"], "limit": 10}).json()
    assert [e["seq"] for e in older["events"]] == seqs[:-3]
    assert client.get("/api/events", params={"before": 1}).json() == {"events": [], "next_since": 0}
    markers = client.get("/api/events", params={"type": "scenario_loaded,reset", "before": 2**53 - 1,
                                                "limit": 1}).json()["events"]
    assert [e["type"] for e in markers] == ["reset"]
    both = client.get("/api/events", params={"type": "reset, scenario_loaded"}).json()["events"]
    assert [e["type"] for e in both] == ["scenario_loaded", "reset"]
    for params in ({"before": 0}, {"before": 2**53}, {"since": 2**53}):
        assert client.get("/api/events", params=params).status_code == 422
    query = {p["name"]: p for p in client.get("/openapi.json").json()["paths"]["/api/events"]["get"]["parameters"]}
    assert query["before"]["schema"]["anyOf"][0]["minimum"] == 1


def test_stream_sends_events_and_detail(client: TestClient) -> None:
    client.patch("/api/aircraft/A5", json={"priority": 3})
    with client.websocket_connect("/api/stream?events=true&detail=true") as socket:
        backlog = socket.receive_json()            # the present run's events first
        assert backlog["type"] == "events" and backlog["backlog"] is True and backlog["older"] is False
        assert [e["type"] for e in backlog["events"]] == ["scenario_loaded", "priority_change"]
        assert backlog["next_since"] == backlog["events"][-1]["seq"] == backlog["run_start"] + 1
        frame = socket.receive_json()
        assert frame["type"] == "snapshot" and frame["complete"] is False
        assert len(frame["phi"]) == len(frame["time_left"]) == len(frame["callsign"]) == 5
        assert frame["metrics"]["arrivals"] == 0 and frame["counts"]["by_status"]["active"] == 5
        client.post("/api/simulation/reset", headers=CONSOLE)
        seen: list[dict[str, Any]] = []
        while not any(e["type"] == "reset" for e in seen):
            frame = socket.receive_json()
            if frame["type"] == "events":
                seen += frame["events"]
                assert frame["next_since"] == frame["events"][-1]["seq"]
        assert seen[-1]["source"] == "console"
    # a client after the reset starts at it (the earlier run's events are not replayed)
    with client.websocket_connect("/api/stream?events=true") as socket:
        assert [e["type"] for e in socket.receive_json()["events"]] == ["reset"]
    with client.websocket_connect("/api/stream?events=true&since=0") as socket:
        first = socket.receive_json()
        assert first["type"] == "snapshot"
        assert [e["type"] for e in socket.receive_json()["events"]][:1] == ["scenario_loaded"]


def test_run_complete_when_no_aircraft_flies(client: TestClient) -> None:
    assert client.get("/api/simulation").json()["complete"] is False
    for callsign in ("A1", "A2", "A3", "A4"):
        assert client.delete(f"/api/aircraft/{callsign}").status_code == 200
    assert client.get("/api/simulation").json()["complete"] is False
    assert client.delete("/api/aircraft/A5", headers=CONSOLE).status_code == 200
    state = client.get("/api/simulation").json()
    assert state["complete"] is True and state["aircraft"] == 0
    removed = client.get("/api/events", params={"type": "removed"}).json()["events"]
    assert [e["source"] for e in removed] == ["api"] * 4 + ["console"]


def test_docs_work_offline(client: TestClient) -> None:
    """/docs and /redoc load Swagger UI and ReDoc from this server, not from a CDN."""
    for path in ("/docs", "/redoc"):
        page = client.get(path)
        assert page.status_code == 200
        sources = [part.split('"')[0] for part in page.text.split('src="')[1:]] + \
                  [part.split('"')[0] for part in page.text.split('href="')[1:]]
        assert sources and all(src.startswith("/") for src in sources), sources
        for src in sources:
            asset = client.get(src)
            assert asset.status_code == 200 and len(asset.content) > 1000, src


def _boxed_in() -> dict[str, Any]:
    """B (class 2) flies east from the origin; three class-1 aircraft converge on it, head-on and from
    both sides, at 450 kt in a 180-560 kt band: no manoeuvre within B's envelope clears them all."""
    def aircraft(callsign: str, x: float, y: float, heading: float, priority: int, tx: float, ty: float) -> dict:
        return dict(callsign=callsign, x=x, y=y, heading=heading, speed=450, radius=2.5, priority=priority,
                    target=dict(x=tx, y=ty), arrival_radius=3, on_arrival="exit")
    return dict(name="boxed_in", units="atc", sector_radius=80, sensing_range=20, dt=1.0, duration=300,
                limits=dict(speed_min=180, speed_max=560),
                aircraft=[aircraft("B", 0, 0, 90, 2, 60, 0), aircraft("H", 19, 0, 270, 1, -60, 0),
                          aircraft("N", 9, 12, 217, 1, -30, -40), aircraft("S", 9, -12, 323, 1, -30, 40)])


def test_an_aircraft_that_reports_unable_shows_it_in_the_api_and_the_stream() -> None:
    """World.unable reaches the operator: GET /api/aircraft/{cs}, the list and both stream frames."""
    from nav_core.scenario import parse_scenario
    from server.stream_codec import decode_frame

    service = SimulationService(parse_scenario(_boxed_in()), paused=True)
    with TestClient(create_app(service)) as client:
        before = client.get("/api/aircraft/B").json()
        assert before["unable"] is False and before["stall_count"] == 0
        client.post("/api/simulation/step", json={"count": 1})
        detail = client.get("/api/aircraft/B").json()
        assert detail["unable"] is True
        listed = {a["callsign"]: a["unable"] for a in client.get("/api/aircraft").json()}
        assert listed == {"B": True, "H": False, "N": False, "S": False}     # right of way never reports
        with client.websocket_connect("/api/stream?format=json") as socket:
            frame = json.loads(socket.receive_text())
            while frame.get("type") != "snapshot":
                frame = json.loads(socket.receive_text())
        assert dict(zip(frame["callsign"], frame["unable"])) == listed
        with client.websocket_connect("/api/stream?format=binary") as socket:
            message = socket.receive()
            while "bytes" not in message or message["bytes"] is None:
                message = socket.receive()
        binary = decode_frame(message["bytes"])
        assert dict(zip(binary["callsign"].tolist(), binary["unable"].tolist())) == listed
