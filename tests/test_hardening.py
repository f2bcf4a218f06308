"""Regression tests of the service hardening (issue 8, validation and limits): no accepted value can kill
the runner, freeze the clock or put NaN into a snapshot; malformed bodies get the field list; wrong
methods get 405 with the real Allow header; a crash in the runner is logged, shown in status and
health, and the runner comes back; multi-step requests let other commands interleave and stop on
shutdown; the world-size limit holds.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_core.scenario import DT_MAX, DT_MIN, load_scenario
from server.api import create_app
from server.models import SPEED_FACTOR_MAX, SPEED_FACTOR_MIN, ControllerPatch
from server.service import RUNNER_RESTARTS, SimulationService

JSON = {"content-type": "application/json"}


def fields_of(response) -> list[str]:
    return [problem["field"] for problem in response.json()["detail"]]


def snapshot_is_finite(service: SimulationService) -> bool:
    snap = service.snapshot()
    return bool(np.isfinite(snap.position).all() and np.isfinite(snap.heading).all() and np.isfinite(snap.speed).all())


def wait_until(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


# ---------------------------------------------------------------------------- values that used to break it
@pytest.mark.parametrize("body, field", [
    ({"dt": 5e-324}, "dt"), ({"dt": 1e9}, "dt"), ({"dt": 1e-300}, "dt"), ({"speed": 1e308}, "speed"),
    ({"speed": 1e-300}, "speed"), ({"dt": "1"}, "dt"), ({"dt": True}, "dt"), ({"controller": {"coop_max": False}},
                                                                                   "controller.coop_max"),
    ({"controller": {"coop_max": 1e308}}, "controller.coop_max"), ({}, "body"), ({"speed": None}, "speed"),
    ({"controller": {}}, "controller"), ({"controller": {"k": 1e308}}, "controller.k"),
])
def test_simulation_patch_refuses_values_that_break_the_world(client: TestClient, service: SimulationService,
                                                               body: dict[str, Any], field: str) -> None:
    before = client.get("/api/simulation").json()
    response = client.patch("/api/simulation", json=body)
    assert response.status_code == 422, response.text
    assert fields_of(response) == [field]
    after = client.get("/api/simulation").json()
    assert (after["dt"], after["speed"], after["controller"]) == (before["dt"], before["speed"], before["controller"])


@pytest.mark.parametrize("body, field", [
    ({"priority": "3"}, "priority"), ({"priority": 1.5}, "priority"), ({"priority": True}, "priority"),
    ({"speed": 1e308}, "speed"), ({"speed": 0}, "speed"), ({"target": {"x": 1e308, "y": 0}}, "target.x"),
    ({"priority": None}, "priority"), ({}, "body"),
])
def test_aircraft_patch_is_strict_and_bounded(client: TestClient, body: dict[str, Any], field: str) -> None:
    response = client.patch("/api/aircraft/A3", json=body)
    assert response.status_code == 422, response.text
    assert fields_of(response) == [field]


def test_spawn_is_strict_and_names_the_right_field(client: TestClient) -> None:
    base = {"callsign": "NEW1", "x": 5.0, "y": 10.0, "speed": 1.0, "radius": 0.5, "target": {"x": 5.0, "y": -10.0}}
    for changes, field in (({"priority": "3"}, "priority"), ({"radius": 5e-324}, "radius"),
                           ({"radius": 1e6}, "radius"), ({"speed": 1e308}, "speed"), ({"x": True}, "x")):
        response = client.post("/api/aircraft", json={**base, **changes})
        assert response.status_code == 422, (changes, response.text)
        assert fields_of(response) == [field], (changes, response.json())
    response = client.post("/api/aircraft", json={**base, "radius": 2.0})        # valid number, too big here
    assert response.status_code == 422 and fields_of(response) == ["radius"]


def test_integral_floats_are_integers_as_json_schema_says(client: TestClient) -> None:
    response = client.post("/api/simulation/step", json={"count": 7.0})
    assert response.status_code == 200 and response.json()["steps_done"] == 7
    assert client.post("/api/simulation/step", json={"count": 7.5}).status_code == 422


def test_uploaded_scenario_with_absurd_dt_is_refused(client: TestClient) -> None:
    scenario = client.get("/api/scenarios/stream_crossing").json()
    for dt in (5e-324, 1e9):
        response = client.post("/api/simulation/load", json={"inline": {**scenario, "name": "x", "dt": dt}})
        assert response.status_code == 422 and fields_of(response) == ["inline.dt"]
        response = client.post("/api/scenarios", json={**scenario, "name": "y", "dt": dt})
        assert response.status_code == 422 and fields_of(response) == ["dt"]


@pytest.mark.parametrize("content", [b"1" + b"0" * 5000, b"[" * 100_000, b'{"dt": "\xff"}', b"{", b"\x00"])
def test_malformed_bodies_get_the_field_list(client: TestClient, content: bytes) -> None:
    response = client.patch("/api/simulation", content=content, headers=JSON)
    assert 400 <= response.status_code < 500
    detail = response.json()["detail"]
    assert isinstance(detail, list) and detail[0]["field"] == "body" and detail[0]["message"]


def test_wrong_methods_get_405_with_the_real_allow_header(client: TestClient) -> None:
    for method, path, allow in (("PUT", "/api/simulation", "GET, PATCH"), ("DELETE", "/api/simulation/step", "POST"),
                                ("POST", "/api/aircraft/A1", "DELETE, GET, PATCH")):
        response = client.request(method, path)
        assert response.status_code == 405 and response.headers["allow"] == allow
        assert fields_of(response) == ["method"]
    response = client.get("/api/no_such_endpoint")
    assert response.status_code == 404 and fields_of(response) == ["path"]
    assert client.head("/api/health").status_code == 200


def test_openapi_states_the_cross_field_rules(client: TestClient) -> None:
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    assert schemas["SimulationPatch"]["minProperties"] == 1
    assert schemas["AircraftPatch"]["minProperties"] == 1
    assert schemas["SimulationPatch"]["properties"]["dt"]["minimum"] == DT_MIN
    assert {"required": ["target"]} == {"required": schemas["SpawnRequest"]["allOf"][0]["else"]["required"]}
    assert schemas["StepRequest"]["properties"]["count"]["type"] == "integer"
    assert schemas["LoadRequest"]["oneOf"] == [{"required": ["scenario"]}, {"required": ["inline"]}]


# ---------------------------------------------------------------------------- the runner cannot die silently
def test_non_finite_step_is_rolled_back_and_reported(service: SimulationService) -> None:
    service.step(2)
    before = service.snapshot()

    def poison(sim) -> None:
        sim.world.speed[0] = np.inf

    service.before_step = poison
    result = service.step(3)
    assert result["steps_done"] == 0 and "non-finite" in result["error"]
    assert service.snapshot().step == before.step and snapshot_is_finite(service)
    errors = service.events(type="error")
    assert errors and "non-finite" in errors[-1]["message"]
    assert service.health()["status"] == "degraded"
    service.before_step = None
    assert service.step(1)["steps_done"] == 1 and service.health()["status"] == "ok"


def test_a_runner_crash_is_logged_shown_and_the_runner_restarts(service: SimulationService, monkeypatch) -> None:
    client = TestClient(create_app(service))
    original = service._pacer.due
    crashes = {"left": 1}

    def broken(*args, **kwargs):
        if crashes["left"] > 0:
            crashes["left"] -= 1
            raise OverflowError("cannot convert float infinity to integer")
        return original(*args, **kwargs)

    monkeypatch.setattr(service._pacer, "due", broken)
    service.start_runner()
    try:
        service.play()
        assert wait_until(lambda: service.status()["runner_error"] is not None)
        health = client.get("/api/health").json()
        assert health["status"] == "degraded" and health["problems"][0]["field"] == "runner"
        status = client.get("/api/simulation").json()
        assert "OverflowError" in status["runner_error"] and status["running"] is False
        assert any(e.get("runner") for e in service.events(type="error"))
        assert wait_until(lambda: service.runner_alive)                  # it came back
        step = service.snapshot().step
        client.post("/api/simulation/start")                             # and plays again
        assert wait_until(lambda: service.snapshot().step > step)
        assert client.get("/api/health").json()["status"] == "ok"
    finally:
        service.stop_runner()


def test_a_runner_that_keeps_crashing_stays_down_and_start_revives_it(service: SimulationService,
                                                                      monkeypatch) -> None:
    import server.service as service_module

    monkeypatch.setattr(service_module, "RUNNER_RESTART_DELAY", 0.01)
    original = service._run_once
    crashes = {"left": RUNNER_RESTARTS + 1}

    def broken() -> None:
        if crashes["left"] > 0:
            crashes["left"] -= 1
            raise RuntimeError("runner bug")
        original()

    monkeypatch.setattr(service, "_run_once", broken)
    service.start_runner()
    try:
        service.play()
        assert wait_until(lambda: not service.runner_alive)
        health = service.health()
        assert health["status"] == "degraded" and "down" in health["problems"][0]["message"]
        assert "stopped" in service.status()["runner_error"]
        service.play()                                                   # the operator starts it again
        assert service.runner_alive
        step = service.snapshot().step
        assert wait_until(lambda: service.snapshot().step > step)
        assert service.health()["status"] == "ok"
    finally:
        service.stop_runner()


def _bounded_floats(low: float, high: float, exclude_low: bool = False, exclude_high: bool = False):
    return st.one_of(st.sampled_from([v for v in (low, high) if not ((v == low and exclude_low) or
                                                                      (v == high and exclude_high))] or [0.5]),
                     st.floats(low, high, exclude_min=exclude_low, exclude_max=exclude_high, allow_nan=False))


def _controller_strategy():
    """Every gain over its whole accepted range (read from the OpenAPI schema), extremes included."""
    strategies = {}
    for name, prop in ControllerPatch.model_json_schema()["properties"].items():
        low = prop.get("minimum", prop.get("exclusiveMinimum"))
        high = prop.get("maximum", prop.get("exclusiveMaximum"))
        strategies[name] = _bounded_floats(low, high, "exclusiveMinimum" in prop, "exclusiveMaximum" in prop)
    return st.fixed_dictionaries({}, optional=strategies).filter(bool)


PATCH_BODIES = st.fixed_dictionaries({}, optional={
    "dt": _bounded_floats(DT_MIN, DT_MAX),
    "speed": st.one_of(st.just("max"), _bounded_floats(SPEED_FACTOR_MIN, SPEED_FACTOR_MAX)),
    "controller": _controller_strategy(),
}).filter(bool)
AIRCRAFT_BODIES = st.fixed_dictionaries({}, optional={
    "priority": st.integers(0, 1000), "speed": _bounded_floats(0.0, 1e4, exclude_low=True),
    "target": st.fixed_dictionaries({"x": st.floats(-19.0, 19.0), "y": st.floats(-19.0, 19.0)}),
}).filter(bool)


@settings(max_examples=25, deadline=None)
@given(simulation=PATCH_BODIES, aircraft=AIRCRAFT_BODIES)
def test_no_accepted_value_kills_the_runner_or_reaches_a_snapshot_as_nan(simulation: dict[str, Any],
                                                                       aircraft: dict[str, Any]) -> None:
    service = SimulationService(load_scenario("stream_crossing"), speed=None, paused=True)
    client = TestClient(create_app(service))
    service.start_runner()
    try:
        assert client.patch("/api/simulation", json=simulation).status_code == 200
        accepted = client.patch("/api/aircraft/A1", json=aircraft).status_code
        assert accepted in (200, 422)                    # 422: e.g. a class-0 target outside the sector
        result = client.post("/api/simulation/step", json={"count": 5}).json()
        client.post("/api/simulation/start")
        time.sleep(0.05)
        client.post("/api/simulation/pause")
        assert service.runner_alive
        assert snapshot_is_finite(service)
        status = client.get("/api/simulation").json()
        assert status["runner_error"] is None
        if result["steps_done"] < 5:                     # a step may fail, but then it says so
            assert result["error"] and service.events(type="error")
        assert math.isfinite(status["time"])
        with client.websocket_connect("/api/stream") as websocket:
            assert websocket.receive_json()["type"] == "snapshot"     # every client still gets frames
    finally:
        service.stop_runner()


# ---------------------------------------------------------------------------- multi-step requests and limits
def test_a_long_step_request_lets_other_commands_interleave(service: SimulationService) -> None:
    done: dict[str, Any] = {}
    worker = threading.Thread(target=lambda: done.update(service.step(1000)))
    worker.start()
    assert wait_until(lambda: service.snapshot().step > 20)
    started = time.monotonic()
    changed = service.patch_aircraft("A3", priority=0)
    waited = time.monotonic() - started
    worker.join(60)
    assert done["steps_done"] == 1000
    applied = changed["applies_at_step"]
    assert 20 < applied < 1000 and waited < 2.0


def test_shutdown_stops_a_long_step_request(service: SimulationService) -> None:
    done: dict[str, Any] = {}
    worker = threading.Thread(target=lambda: done.update(service.step(10_000)))
    worker.start()
    assert wait_until(lambda: service.snapshot().step > 10)
    started = time.monotonic()
    service.stop_runner()
    worker.join(5)
    assert not worker.is_alive() and time.monotonic() - started < 2.0
    assert done["steps_done"] < 10_000


def test_the_world_size_limit_holds() -> None:
    scenario = load_scenario("stream_crossing")
    service = SimulationService(scenario, paused=True, max_aircraft=len(scenario.aircraft))
    client = TestClient(create_app(service))
    body = {"callsign": "NEW1", "x": 5.0, "y": 10.0, "speed": 1.0, "radius": 0.5, "target": {"x": 5.0, "y": -10.0}}
    response = client.post("/api/aircraft", json=body)
    assert response.status_code == 409 and fields_of(response) == ["aircraft"]
    inline = client.get("/api/scenarios/stream_crossing").json()
    inline = {**inline, "name": "bigger", "aircraft": inline["aircraft"] + [
        {**inline["aircraft"][0], "callsign": "EXTRA", "x": 0.0, "y": 15.0}]}
    response = client.post("/api/simulation/load", json={"inline": inline})
    assert response.status_code == 422 and fields_of(response) == ["aircraft"]
    with pytest.raises(ValueError):
        SimulationService(load_scenario("stream_crossing"), max_aircraft=2)


def test_request_bodies_beyond_the_limit_get_413_before_parsing(service: SimulationService) -> None:
    client = TestClient(create_app(service, max_body=10_000))
    big = {"inline": {"name": "x", "description": "d" * 20_000}}
    response = client.post("/api/simulation/load", json=big)
    assert response.status_code == 413 and fields_of(response) == ["body"]

    def chunks():                                          # no Content-Length: counted as it arrives
        yield b'{"inline": {"description": "'
        for _ in range(20):
            yield b"d" * 1000
        yield b'"}}'

    response = client.post("/api/simulation/load", content=chunks(), headers=JSON)
    assert response.status_code == 413 and fields_of(response) == ["body"]
    assert client.patch("/api/simulation", json={"dt": 0.02}).status_code == 200      # small ones pass


def test_uploads_are_limited_in_size_and_number(client: TestClient, service: SimulationService) -> None:
    scenario = client.get("/api/scenarios/stream_crossing").json()
    service.catalog.max_uploads, service.catalog.max_upload_bytes = 2, 20_000
    for index in range(2):
        assert client.post("/api/scenarios", json={**scenario, "name": f"up{index}"}).status_code == 201
    response = client.post("/api/scenarios", json={**scenario, "name": "up3"})
    assert response.status_code == 409 and "limit" in response.json()["detail"][0]["message"]
    service.catalog.max_uploads = 10
    response = client.post("/api/scenarios", json={**scenario, "name": "big", "description": "d" * 3000,
                                                   "aircraft": scenario["aircraft"] * 1})
    assert response.status_code == 201
    many = [{**scenario["aircraft"][0], "callsign": f"C{i}", "x": -15 + (i % 30), "y": -12 + 3 * (i // 30)}
            for i in range(200)]
    response = client.post("/api/scenarios", json={**scenario, "name": "huge", "aircraft": many})
    assert response.status_code == 422 and fields_of(response) == ["body"]
    assert "huge" not in [entry["name"] for entry in client.get("/api/scenarios").json()]
