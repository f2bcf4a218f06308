"""SimulationService without HTTP: snapshots, commands, faults, pacing logic, scenario store.

No assertion depends on how fast the machine is: waits on the runner are bounded polls.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from nav_core.scenario import ScenarioError, load_scenario, parse_scenario
from nav_core.state import Mode
from server.run_store import RunStore
from server.service import (ConflictError, EventLog, FieldError, NotFoundError, Pacer, ServiceBusy,
                            SimulationService, resolve_change)
from server.snapshot import RowIndex, Snapshot, build_snapshot


def wait_for(condition: Callable[[], bool], timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail("condition not reached in time")
        time.sleep(0.01)


@pytest.fixture()
def running_service():
    service = SimulationService(load_scenario("stream_crossing"), speed=None)
    service.start_runner()
    yield service
    service.stop_runner()


def same_world(a: Snapshot, b: Snapshot) -> bool:
    return (a.step == b.step and a.callsign.tolist() == b.callsign.tolist() and np.array_equal(a.position, b.position)
            and np.array_equal(a.heading_rad, b.heading_rad) and np.array_equal(a.priority, b.priority)
            and a.mode.tolist() == b.mode.tolist() and a.status.tolist() == b.status.tolist()
            and np.array_equal(a.target, b.target) and np.array_equal(a.desired_speed, b.desired_speed))


# ---------------------------------------------------------------------------- snapshots
def test_snapshot_is_immutable_and_versioned(service: SimulationService) -> None:
    first = service.snapshot()
    assert first.size == 5 and first.row("A5") == 4 and first.row("nope") is None
    assert first.units == "unitless" and first.length_unit == "units" and first.sim_speed == 1.0
    assert first.position.shape == (5, 2) and first.mode.tolist() == ["normal"] * 5
    with pytest.raises(ValueError):
        first.position[0, 0] = 99.0
    with pytest.raises(AttributeError):
        first.step = 7                                           # frozen dataclass
    service.step(3)
    later = service.snapshot()
    assert later.version > first.version == service.version - (later.version - first.version)
    assert later.step == 3 and first.step == 0 and first.position[0, 0] == -12.0


def test_snapshot_threat_pairs_index_its_rows(service: SimulationService) -> None:
    service.step(1)
    snapshot = service.snapshot()
    owners = set(snapshot.callsign[snapshot.threat_owner].tolist())
    assert owners <= {"A1", "A2", "A3", "A4", "A5"}
    threats, yielding = snapshot.threat_lists(np.arange(snapshot.size))
    # A5 (class 2) senses nobody at t = 0 (all > R_s away); the stream's neighbours are 3.5 apart
    assert threats[snapshot.row("A5")] == []


def test_a_pages_threat_lists_are_its_rows_lists_in_its_order() -> None:
    service = SimulationService(load_scenario("sector_random_50"), paused=True)
    service.step(5)
    snapshot = service.snapshot()
    everyone = np.arange(snapshot.size)
    threats, yielding = snapshot.threat_lists(everyone)
    for row in everyone:
        assert threats[row] == snapshot.callsign[snapshot.threat_other[snapshot.threat_owner == row]].tolist()
        assert yielding[row] == snapshot.callsign[snapshot.threat_owner[snapshot.threat_other == row]].tolist()
        assert threats[row] == snapshot.threats_of(row) and yielding[row] == snapshot.yielding_to(row)
    assert sum(map(len, threats)) == snapshot.threat_owner.size > 0
    page = everyone[::-3]
    assert snapshot.threat_lists(page) == ([threats[row] for row in page], [yielding[row] for row in page])
    listed, matched = service.aircraft_list(offset=10, limit=7)
    assert matched == snapshot.size and [a["threats"] for a in listed] == threats[10:17]


def test_snapshot_drops_finished_rows(service: SimulationService) -> None:
    service.remove_aircraft("A1")
    snapshot = service.snapshot()
    assert snapshot.callsign.tolist() == ["A2", "A3", "A4", "A5"]
    assert snapshot.counts["by_status"]["removed"] == 1 and snapshot.counts["by_status"]["active"] == 4


# ---------------------------------------------------------------------------- commands
def test_paused_commands_apply_at_once(service: SimulationService) -> None:
    service.step(5)
    result = service.patch_aircraft("A5", priority=0)
    assert result["applies_at_step"] == 6 and result["aircraft"]["mode"] == "emergency"
    snapshot = service.snapshot()
    assert snapshot.step == 5 and snapshot.mode[snapshot.row("A5")] == "emergency"


def test_resolve_change_rules() -> None:
    normal, emergency = (2, Mode.NORMAL), (0, Mode.EMERGENCY)
    assert resolve_change(normal, 0, None) == (0, Mode.EMERGENCY)
    assert resolve_change(normal, 5, None) == (5, Mode.NORMAL)
    assert resolve_change(normal, None, Mode.FAULTY) == (0, Mode.FAULTY)
    assert resolve_change(normal, None, Mode.NORMAL) == normal
    assert resolve_change(emergency, 1, None) == (1, Mode.NORMAL)
    assert resolve_change(normal, None, None) == normal
    with pytest.raises(FieldError, match="priority"):
        resolve_change(emergency, None, Mode.NORMAL)
    with pytest.raises(FieldError):
        resolve_change(normal, 3, Mode.OBSTACLE)


def test_bad_changes_raise_and_change_nothing(service: SimulationService) -> None:
    service.step(2)
    before = service.snapshot()
    with pytest.raises(KeyError):
        service.patch_aircraft("NOPE", priority=1)
    bad_calls = [dict(priority=-1), dict(priority=1.5), dict(priority="1"), dict(priority=True), dict(mode="bogus"),
                 dict(priority=1, mode="emergency"), dict(target=(float("nan"), 0.0)), dict(target=(40.0, 0.0)),
                 dict(speed=float("inf")), dict(speed=-1.0), dict(priority=0, target=(99.0, 0.0)), dict()]
    for kwargs in bad_calls:
        with pytest.raises(ValueError):
            service.patch_aircraft("A3", **kwargs)
    with pytest.raises(ValueError):
        service.set_speed(0)
    with pytest.raises(ValueError):
        service.step(0)
    with pytest.raises(ValueError):
        service.configure(controller={"k": 0.1})
    with pytest.raises(ValueError):
        service.configure(dt=float("nan"))
    with pytest.raises(KeyError):
        service.load("no_such_scenario")
    assert same_world(before, service.snapshot())
    assert service.events(type="priority_change") == []


def test_failing_command_is_rolled_back(service: SimulationService) -> None:
    before = service.snapshot()

    def half_done() -> None:
        service._sim.world.position[:] = 0.0
        service._sim.set_class("A1", 0, Mode.OBSTACLE, source="test")
        raise RuntimeError("half way")
    with pytest.raises(RuntimeError, match="half way"):
        service._submit("broken", half_done, "test")
    assert same_world(before, service.snapshot())
    assert service.events(type="priority_change") == []


def test_spawn_remove_and_conflicts(service: SimulationService) -> None:
    spec = {"callsign": "S1", "x": 0.0, "y": 5.0, "heading": 0, "speed": 1.0, "radius": 0.5,
            "target": {"x": 10.0, "y": 5.0}}
    detail = service.spawn_aircraft(spec, source="viewer")
    assert detail["callsign"] == "S1" and detail["priority"] == 1 and detail["mode"] == "normal"
    with pytest.raises(ConflictError):
        service.spawn_aircraft(spec)
    with pytest.raises(ConflictError):
        service.spawn_aircraft(dict(spec, callsign="S2", x=0.4))
    with pytest.raises(FieldError):
        service.spawn_aircraft(dict(spec, callsign="S3", x=19.8))
    with pytest.raises(FieldError):
        service.spawn_aircraft(dict(spec, callsign="S4", speed=float("nan")))
    assert service.snapshot().size == 6
    service.remove_aircraft("S1", source="viewer")
    with pytest.raises(KeyError):
        service.remove_aircraft("S1")
    kinds = [(e["type"], e["source"]) for e in service.events(limit=1000) if e["type"] in ("spawn", "removed")]
    assert kinds == [("spawn", "viewer"), ("removed", "viewer")]


def test_retargeting_a_holding_aircraft_makes_it_fly_again() -> None:
    scenario = load_scenario("three_obstacles")
    service = SimulationService(scenario, paused=True)
    service.patch_aircraft("AG1", target=(-14.5, 0.5))                 # right where it is: arrives at once
    service.step(2)
    assert service.aircraft_detail("AG1")["status"] == "holding"
    service.patch_aircraft("AG1", target=(15.0, 0.0), speed=2.0)
    detail = service.aircraft_detail("AG1")
    assert detail["status"] == "active" and detail["desired_speed"] == 2.0
    service.step(5)
    assert service.aircraft_detail("AG1")["x"] > detail["x"]


def test_configure_and_speed(service: SimulationService) -> None:
    service.configure(dt=0.05, controller={"eps": 0.002})
    assert service.step(2)["time"] == pytest.approx(0.1)
    assert service.snapshot().params.eps == 0.002 and service.snapshot().bound[0] == pytest.approx(500.0)
    assert service.set_speed("max")["speed"] == "max" and service.snapshot().sim_speed is None
    assert service.set_speed(8.0)["speed"] == 8.0
    assert service.reset()["step"] == 0
    assert service.snapshot().dt == 0.01 and service.snapshot().params.eps == 0.004   # reset: as loaded


def test_field_grid(service: SimulationService) -> None:
    grid = service.field("A1", size=8)
    assert np.array(grid["phi"]).shape == (8, 8) and grid["xs"][0] == -20.0
    with pytest.raises(ValueError):
        service.field("A1", size=4)
    with pytest.raises(KeyError):
        service.field("NOPE")


# ---------------------------------------------------------------------------- events
def test_event_log_paging_and_capacity() -> None:
    log = EventLog(capacity=50)
    log.extend([{"type": "a" if i % 2 else "b", "i": i} for i in range(120)])
    page, next_since = log.page(0, None, 10)
    assert page[0]["seq"] > 1 and len(page) == 10 and next_since == page[-1]["seq"]    # oldest dropped
    page, next_since = log.page(115, None, 100)
    assert [e["seq"] for e in page] == [116, 117, 118, 119, 120] and next_since == 120
    page, next_since = log.page(100, "a", 3)
    assert all(e["type"] == "a" for e in page) and len(page) == 3
    assert log.page(120, None, 10) == ([], 120)
    page[0]["type"] = "changed"
    assert log.page(100, "a", 3)[0][0]["type"] == "a"                                 # copies handed out


def test_scheduled_scenario_events_are_logged_with_their_source() -> None:
    scenario = load_scenario("stream_crossing").model_copy(update={"events": []})
    data = scenario.model_dump()
    data["events"] = [{"t": 0.05, "callsign": "A5", "priority": 0}]
    service = SimulationService(parse_scenario(data), paused=True)
    service.step(10)
    changes = service.events(type="priority_change")
    assert [(e["callsign"], e["source"], e["to_mode"]) for e in changes] == [("A5", "scenario", "emergency")]


# ---------------------------------------------------------------------------- faults
def test_fault_in_a_step_pauses_keeps_the_last_good_state(service: SimulationService) -> None:
    service.step(10)
    good = service.snapshot()
    service.inject_fault(3, "boom")
    result = service.step(10)
    assert result["steps_done"] == 2 and result["running"] is False and "boom" in result["error"]
    snapshot = service.snapshot()
    assert snapshot.step == 12 and snapshot.error == "InjectedFault: boom"
    errors = service.events(type="error")
    assert len(errors) == 1 and errors[0]["failed_step"] == 13 and errors[0]["traceback"]
    assert all("/" not in frame for frame in errors[0]["traceback"])
    reference = SimulationService(load_scenario("stream_crossing"), paused=True)
    reference.step(12)
    assert same_world(reference.snapshot(), snapshot)               # the half-done step was undone
    assert good.step == 10
    assert service.status()["error"] == "InjectedFault: boom"
    assert service.step(1)["error"] is None and service.snapshot().step == 13


def test_fault_while_running_pauses_and_play_resumes(running_service: SimulationService) -> None:
    service = running_service
    wait_for(lambda: service.snapshot().step > 5)
    calls = {"n": 0}

    def flaky(sim) -> None:
        calls["n"] += 1
        if calls["n"] == 3:
            raise ZeroDivisionError("bad step")
    service.before_step = flaky
    wait_for(lambda: not service.snapshot().running)
    status = service.status()
    assert status["running"] is False and status["error"] == "ZeroDivisionError: bad step"
    stopped_at = service.snapshot().step
    assert service.aircraft_detail("A1")["x"] > -12.0                # last good state readable
    service.clear_fault()
    service.play()
    wait_for(lambda: service.snapshot().step > stopped_at + 10)
    assert service.status()["error"] is None and service.status()["running"] is True


# ---------------------------------------------------------------------------- the runner
def test_runner_applies_commands_in_order(running_service: SimulationService) -> None:
    service = running_service
    wait_for(lambda: service.snapshot().step > 0)
    results = [service.patch_aircraft("A5", priority=p) for p in (3, 4, 5)]
    steps = [r["applies_at_step"] for r in results]
    assert steps == sorted(steps)
    assert [e["to_priority"] for e in service.events(type="priority_change")] == [3, 4, 5]
    assert service.aircraft_detail("A5")["priority"] == 5
    service.pause()
    paused_at = service.snapshot().step
    time.sleep(0.05)
    assert service.snapshot().step == paused_at and not service.snapshot().running
    assert service.step(5)["step"] == paused_at + 5


def test_a_command_does_not_wait_for_the_step_in_progress(running_service: SimulationService) -> None:
    """The runner steps a fork off the lock: a command is applied at once, and replayed on the step."""
    service = running_service
    release, inside = threading.Event(), threading.Event()

    def stuck(sim) -> None:
        inside.set()
        release.wait(10)
    wait_for(lambda: service.snapshot().step > 2)
    service.before_step = stuck                                     # the runner is stuck inside a step
    assert inside.wait(5)
    at = service.snapshot().step
    started = time.monotonic()
    result = service.patch_aircraft("A5", priority=0)
    assert time.monotonic() - started < 1.0                         # did not wait for the stuck step
    assert result["aircraft"]["priority"] == 0 and result["applies_at_step"] == at + 2
    assert service.snapshot().step == at                            # the step in progress is not adopted yet
    service.before_step = None
    release.set()
    wait_for(lambda: service.snapshot().step > at + 1)
    assert service.aircraft_detail("A5")["priority"] == 0           # replayed on the adopted step
    changes = [e for e in service.events(type="priority_change") if e.get("callsign") == "A5"]
    assert len(changes) == 1 and changes[0]["step"] == at           # logged once, when it was applied


def same_snapshot(shown: Snapshot, fresh: Snapshot) -> list[str]:
    """The fields in which two snapshots of one world differ (version and creation time aside)."""
    from dataclasses import fields

    def same(a, b) -> bool:
        if isinstance(a, np.ndarray):
            return a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        if isinstance(a, RowIndex):
            return same(a.world_rows, b.world_rows) and same(a.callsign, b.callsign)
        if hasattr(a, "__dataclass_fields__"):
            return all(same(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        return a == b or (isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b))
    return [f.name for f in fields(shown) if f.name not in ("version", "created", "pairs")   # pairs: of threat_*
            and not same(getattr(shown, f.name), getattr(fresh, f.name))]


def test_the_snapshot_built_off_the_lock_is_the_adopted_worlds_with_the_replayed_commands(
        running_service: SimulationService) -> None:
    """The runner builds a stepped world's snapshot before it takes the lock and patches it at the
    rows of the commands replayed on adoption: what it publishes is what a fresh build of the
    adopted world gives (checked from the next step's hook, which sees the live world's fork)."""
    service = running_service
    release, inside = threading.Event(), threading.Event()
    compared: list[list[str]] = []

    def stuck(sim) -> None:
        inside.set()
        release.wait(10)

    def compare(sim) -> None:                       # the fork of the world the last step adopted
        shown = service.snapshot()
        fresh = build_snapshot(sim, version=shown.version, running=shown.running, sim_speed=shown.sim_speed,
                               scenario=shown.scenario, units=service.units, error=shown.error)
        compared.append(same_snapshot(shown, fresh))
    wait_for(lambda: service.snapshot().step > 2)
    service.before_step = stuck
    assert inside.wait(5)
    at = service.snapshot().step
    service.patch_aircraft("A5", priority=0)
    service.patch_aircraft("A3", priority=3, speed=0.5)
    service.before_step = compare
    release.set()
    wait_for(lambda: len(compared) >= 3)
    service.before_step = None
    assert service.aircraft_detail("A5")["priority"] == 0 and service.snapshot().step > at + 1
    assert compared[:3] == [[], [], []]


def test_a_replayed_command_that_no_longer_applies_is_logged_void(running_service: SimulationService) -> None:
    service = running_service
    release, inside = threading.Event(), threading.Event()

    def leaves(sim) -> None:                                        # A5 leaves the sector in this step
        sim.remove("A5", source="test")
        inside.set()
        release.wait(10)
    wait_for(lambda: service.snapshot().step > 2)
    service.before_step = leaves
    assert inside.wait(5)
    service.patch_aircraft("A5", priority=2)                        # still in the live world: applied
    service.before_step = None
    release.set()
    wait_for(lambda: service.events(type="command_void"))
    void = service.events(type="command_void")[-1]
    assert void["command"] == "patch_aircraft" and void["params"]["callsign"] == "A5"
    assert "A5" in void["message"]
    assert "A5" not in service.snapshot().callsign.tolist() or \
        service.aircraft_detail("A5")["status"] != "active"


def test_an_acknowledged_spawn_survives_the_step_in_progress(running_service: SimulationService) -> None:
    """A spawn acknowledged during a step is kept when that step is adopted, even if another aircraft
    moved into its spot meanwhile (the step did not know the newcomer): the contact is a reported
    loss of separation, never a lost aircraft."""
    service = running_service
    release, inside = threading.Event(), threading.Event()
    spot = (3.0, 9.0)

    def moves_in(sim) -> None:                                      # A4 flies into the spot in this step
        row = sim.world.index_of("A4")
        sim.world.position[row] = spot
        inside.set()
        release.wait(10)
    wait_for(lambda: service.snapshot().step > 2)
    service.before_step = moves_in
    assert inside.wait(5)
    body = {"callsign": "NEW1", "x": spot[0], "y": spot[1], "heading": 0, "speed": 1.0, "radius": 0.3,
            "priority": 2, "target": {"x": -3.0, "y": -9.0}}
    assert service.spawn_aircraft(body)["callsign"] == "NEW1"      # free in the live world: acknowledged
    at = service.snapshot().step
    service.before_step = None
    release.set()
    wait_for(lambda: service.snapshot().step > at + 1)
    assert not [e for e in service.events(type="command_void") if e["command"] == "spawn"]
    assert service.aircraft_detail("NEW1")["status"] == "active"   # still there on the adopted world
    assert service.remove_aircraft("NEW1")["callsign"] == "NEW1"    # and a DELETE finds it


def test_a_step_in_flight_when_the_service_closes_is_void(tmp_path: Path, monkeypatch) -> None:
    """close() does not wait for a long step: the step ends void and never writes to the closed store."""
    crashes = []
    monkeypatch.setattr(threading, "excepthook", lambda args: crashes.append(args.exc_value))
    service = SimulationService(load_scenario("stream_crossing"), speed=None, store=RunStore(tmp_path / "runs.sqlite"))
    release, inside = threading.Event(), threading.Event()

    def long_step(sim) -> None:
        inside.set()
        release.wait(10)
    service.start_runner()
    wait_for(lambda: service.snapshot().step > 2)
    service.before_step = long_step
    assert inside.wait(5)
    runner = service._thread
    at = service.snapshot().step
    service.stop_runner(timeout=0.2)                                # gives up waiting: the step is still running
    service.close()
    release.set()
    runner.join(10)
    assert not runner.is_alive() and crashes == [] and service.snapshot().step == at
    reopened = RunStore(tmp_path / "runs.sqlite")
    try:
        assert reopened.latest_run().status == "stopped"
    finally:
        reopened.close()


def test_a_burst_of_changes_while_paused_is_checkpointed_at_once_then_together(tmp_path: Path, monkeypatch) -> None:
    """Paused, a change is checkpointed at once (a kill -9 keeps it), unless the store is still encoding
    the one before it: then the rest of the burst together, once it is done, with the last change."""
    import server.run_store as run_store_module
    encode = run_store_module.encode_state

    def slow_encode(state):
        time.sleep(0.3)                                       # a large world's encode
        return encode(state)
    monkeypatch.setattr(run_store_module, "encode_state", slow_encode)
    service = SimulationService(load_scenario("stream_crossing"), paused=True, store=RunStore(tmp_path / "runs.sqlite"))
    written: list[int] = []
    write = service._write_checkpoint

    def counted() -> None:
        world = service._sim.world
        written.append(int(world.priority[world.index_of("A3")]))
        write()
    monkeypatch.setattr(service, "_write_checkpoint", counted)
    service.start_runner()
    try:
        wait_for(lambda: not service.store.encoding)          # the start's checkpoint is written
        for priority in (1, 2, 3, 1, 2):
            service.patch_aircraft("A3", priority=priority)
        assert written == [1]                                 # the first change at once
        wait_for(lambda: len(written) == 2, timeout=10)
        assert written == [1, 2]                              # the others in one, the last change included
        wait_for(lambda: not service.store.encoding)
        time.sleep(0.6)
        assert len(written) == 2                              # nothing else was due
        service.patch_aircraft("A3", priority=3)
        assert written == [1, 2, 3]                           # the store is idle: at once again
    finally:
        service.close()


def test_a_large_worlds_command_checkpoints_are_spaced_by_their_encoding_time(tmp_path: Path, monkeypatch) -> None:
    """While playing, the checkpoint a command asks for waits COMMAND_CHECKPOINT_INTERVAL (1 s) after
    the last one, or 1 / COMMAND_CHECKPOINT_DUTY x the last encode's time if that is longer (a 100k
    world's 0.5-s encode: 5 s), so the encoder is not kept busy by a stream of class changes."""
    from server.service import COMMAND_CHECKPOINT_DUTY, COMMAND_CHECKPOINT_INTERVAL
    service = SimulationService(load_scenario("stream_crossing"), paused=True, store=RunStore(tmp_path / "runs.sqlite"))
    written: list[float] = []
    monkeypatch.setattr(service, "_write_checkpoint", lambda: written.append(time.monotonic()))
    try:
        def due_after(seconds_ago: float, encode_s: float) -> bool:
            service.store.last_encode_seconds = encode_s
            with service._lock:
                service._running, service._checkpoint_due = True, True
                service._checkpoint_wall = time.monotonic() - seconds_ago
                before = len(written)
                service._checkpoint_if_due()
                service._running, service._checkpoint_due = False, False
            return len(written) > before
        small, large = 0.5 * COMMAND_CHECKPOINT_INTERVAL * COMMAND_CHECKPOINT_DUTY, 0.5
        assert due_after(1.1 * COMMAND_CHECKPOINT_INTERVAL, small)           # a small world: every second
        assert not due_after(0.9 * COMMAND_CHECKPOINT_INTERVAL, small)
        assert not due_after(0.9 * large / COMMAND_CHECKPOINT_DUTY, large)   # a large one: 10 x its encode
        assert due_after(1.1 * large / COMMAND_CHECKPOINT_DUTY, large)
    finally:
        service.close()


def test_a_step_the_runner_does_not_take_in_time_is_dropped(running_service: SimulationService) -> None:
    service = running_service
    release = threading.Event()
    service.before_step = lambda sim: release.wait(10)            # the runner is stuck inside a step
    wait_for(lambda: service.runner_alive)
    time.sleep(0.05)
    applied = []
    with pytest.raises(ServiceBusy):                                # a step goes between the runner's steps
        service._submit("step", lambda: applied.append(1), "test", pickup_timeout=0.2)
    service.before_step = None
    release.set()
    service.pause()
    assert applied == []


def test_runner_real_time_and_stop() -> None:
    service = SimulationService(load_scenario("stream_crossing"), speed=2.0)
    service.start_runner()
    try:
        wait_for(lambda: service.snapshot().time > 0.2)
        assert service.status()["runner"] is True and service.status()["step_cost"]["ms_per_step"] > 0
        service.set_speed(None)
        wait_for(lambda: service.snapshot().time > 2.0)
    finally:
        service.stop_runner()
    assert not service.runner_alive
    assert service.patch_aircraft("A1", priority=2)["aircraft"]["priority"] == 2   # applied inline now


def test_commands_from_many_threads_while_running(running_service: SimulationService) -> None:
    service = running_service
    errors: list[BaseException] = []

    def worker(k: int) -> None:
        try:
            for i in range(20):
                service.patch_aircraft(f"A{1 + (k + i) % 4}", priority=1 + i % 3, source="viewer")
        except BaseException as error:
            errors.append(error)
    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    assert not errors
    assert sorted(service.snapshot().callsign.tolist()) == ["A1", "A2", "A3", "A4", "A5"]


def test_pacer_keeps_time_and_caps_the_lag() -> None:
    pacer = Pacer()
    pacer.anchor_wall, pacer.anchor_sim = 100.0, 0.0
    assert pacer.due(0.0, 0.01, 1.0, 100.0) == (0, pytest.approx(0.01))
    assert pacer.due(0.0, 0.01, 1.0, 100.05)[0] == 5
    assert pacer.due(0.0, 1.0, 10.0, 100.25)[0] == 2               # fast time: 2.5 s of sim due
    due, _ = pacer.due(0.0, 0.01, 1.0, 105.0)                      # 5 s behind: clamp to 1 s
    assert due == 100 and pacer.last_clamp == 105.0
    assert pacer.due(0.5, 0.01, 1.0, 105.0)[0] == 50


# ---------------------------------------------------------------------------- scenarios
def test_uploaded_scenarios_are_kept_in_the_run_store(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "runs.sqlite")
    service = SimulationService(load_scenario("stream_crossing"), paused=True, store=store)
    scenario = load_scenario("three_obstacles").model_copy(update={"name": "stored_one"})
    info = service.add_scenario(scenario.model_dump())
    assert info == {"name": "stored_one", "description": scenario.description, "source": "stored"}
    assert store.get_scenario("stored_one")["name"] == "stored_one"
    with pytest.raises(ConflictError):
        service.add_scenario(scenario)
    with pytest.raises(ScenarioError):
        service.add_scenario({"name": "x"})
    service.close()
    again = SimulationService(load_scenario("stream_crossing"), paused=True, store=RunStore(tmp_path / "runs.sqlite"))
    assert "stored_one" in again.list_scenarios()
    assert again.load("stored_one")["scenario"] == "stored_one"
    with pytest.raises(NotFoundError):
        again.get_scenario("nope")
