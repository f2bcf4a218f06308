"""Many concurrent PATCH / POST / DELETE / GET requests while the runner steps at speed "max".

Checks that nothing raises, no request gets a 5xx, no aircraft is lost or duplicated, and the final
population is exactly the initial one plus the spawns that succeeded minus the deletes that did.
"""

from __future__ import annotations

import random
import threading
from collections import Counter

import pytest
from fastapi.testclient import TestClient

from nav_core.scenario import load_scenario
from server.api import create_app
from server.service import SimulationService

THREADS = 8
REQUESTS_PER_THREAD = 50
INITIAL = ["A1", "A2", "A3", "A4", "A5"]


def spawn_position(thread: int, index: int) -> tuple[float, float]:
    """A distinct point per (thread, request) on a 21 x 21 grid well inside the 20-unit sector."""
    cell = thread * REQUESTS_PER_THREAD + index
    return -12.0 + 1.2 * (cell % 21), -12.0 + 1.2 * (cell // 21 % 21)


@pytest.fixture()
def client():
    service = SimulationService(load_scenario("stream_crossing"), speed=None)
    service.start_runner()
    with TestClient(create_app(service)) as client:
        yield client
    service.stop_runner()


def test_concurrent_mutations_while_running_at_max_speed(client: TestClient) -> None:
    start_step = client.get("/api/simulation").json()["step"]
    outcomes: list[tuple[str, str, int]] = []
    failures: list[str] = []
    lock = threading.Lock()

    def worker(thread: int) -> None:
        rng = random.Random(thread)
        mine: list[str] = []
        for index in range(REQUESTS_PER_THREAD):
            op = index % 5
            try:
                if op in (0, 3):
                    callsign = f"T{thread}N{index}"
                    x, y = spawn_position(thread, index)
                    body = {"callsign": callsign, "x": x, "y": y, "heading": 0, "speed": 1.0, "radius": 0.3,
                            "priority": rng.randint(1, 5), "target": {"x": -x, "y": -y}, "on_arrival": "hold"}
                    response = client.post("/api/aircraft", json=body)
                    if response.status_code == 201:
                        mine.append(callsign)
                    record = ("spawn", callsign, response.status_code)
                elif op == 1:
                    callsign = rng.choice(INITIAL + mine)
                    response = client.patch(f"/api/aircraft/{callsign}", json={"priority": rng.randint(1, 5)})
                    record = ("patch", callsign, response.status_code)
                elif op == 2 and mine:
                    callsign = mine.pop(rng.randrange(len(mine)))
                    response = client.delete(f"/api/aircraft/{callsign}")
                    record = ("delete", callsign, response.status_code)
                else:
                    callsign = rng.choice(INITIAL)
                    response = client.get(f"/api/aircraft/{callsign}")
                    assert client.get("/api/simulation").status_code == 200
                    record = ("get", callsign, response.status_code)
                with lock:
                    outcomes.append(record)
            except Exception as error:      # any exception is a failure of the server under load
                with lock:
                    failures.append(f"{type(error).__name__}: {error}")

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(THREADS)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120)
    assert not any(thread.is_alive() for thread in threads)
    assert not failures, failures[:5]
    assert len(outcomes) == THREADS * REQUESTS_PER_THREAD

    codes = Counter((kind, code) for kind, _, code in outcomes)
    assert all(code < 500 for _, code in codes), codes
    allowed = {"spawn": {201, 409}, "patch": {200}, "delete": {200}, "get": {200}}
    for kind, callsign, code in outcomes:
        assert code in allowed[kind], (kind, callsign, code)

    spawned = {cs for kind, cs, code in outcomes if kind == "spawn" and code == 201}
    deleted = {cs for kind, cs, code in outcomes if kind == "delete" and code == 200}
    assert spawned and deleted and deleted <= spawned

    present = [a["callsign"] for a in client.get("/api/aircraft").json()]
    assert len(present) == len(set(present)), "duplicated aircraft"
    assert set(present) == set(INITIAL) | (spawned - deleted), "lost or extra aircraft"

    state = client.get("/api/simulation").json()
    assert state["error"] is None and state["running"] is True and state["step"] > start_step
    assert state["counts"]["by_status"]["removed"] == len(deleted)
    assert state["counts"]["by_status"]["active"] + state["counts"]["by_status"]["holding"] == len(present)
    events = client.get("/api/events", params={"type": "spawn", "limit": 1000}).json()["events"]
    assert sorted(e["callsign"] for e in events) == sorted(spawned)
    events = client.get("/api/events", params={"type": "removed", "limit": 1000}).json()["events"]
    assert sorted(e["callsign"] for e in events) == sorted(deleted)
    patches = sum(1 for kind, _, code in outcomes if kind == "patch" and code == 200)
    changes = client.get("/api/events", params={"type": "priority_change", "limit": 1000}).json()["events"]
    assert len(changes) <= patches                       # unchanged priorities log nothing
