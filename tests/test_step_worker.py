"""The runner's step in a child process (server.step_worker, ``nfatc serve --step-process``): the same
trajectories and events as an inline step, failures and a killed child reported, the world intact."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import pytest

from nav_core.scenario import build_simulation, load_scenario
from nav_core.state import ARRAY_FIELDS
from server.service import NonFiniteState, SimulationService
from server.step_worker import StepWorker


def wait_for(condition: Callable[[], bool], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail("condition not reached in time")
        time.sleep(0.01)


def same_world(a, b) -> bool:
    return all(np.array_equal(getattr(a, name), getattr(b, name), equal_nan=getattr(a, name).dtype.kind == "f")
               for name in ARRAY_FIELDS)


@pytest.fixture()
def worker():
    worker = StepWorker()
    yield worker
    worker.close()


@pytest.mark.parametrize("name", ["sector_random_50", "faulty_intruder"])
def test_a_step_in_the_child_is_the_inline_step(worker: StepWorker, name: str) -> None:
    inline = build_simulation(load_scenario(name))
    remote = inline.fork()
    for _ in range(40):
        inline.step()
        sent = remote
        remote = worker.step(remote)
        assert remote is not sent and sent.world.step_index == remote.world.step_index - 1   # the fork sent is kept
    assert same_world(inline.world, remote.world)
    assert remote.events == inline.events and remote.los_events_controlled == inline.los_events_controlled
    assert np.array_equal(remote.last_threat_pairs.owner, inline.last_threat_pairs.owner)
    assert worker.steps == 40 and worker.restarts == 0


def test_a_failing_step_in_the_child_comes_back_with_its_message(worker: StepWorker) -> None:
    sim = build_simulation(load_scenario("stream_crossing"))
    sim.world.speed[0] = np.nan                       # the step's state check names the aircraft
    with pytest.raises(NonFiniteState, match=r"non-finite \(first: A1\)") as raised:
        worker.step(sim)                              # what the inline step raises, as it raised it
    assert any("check_world_finite" in note for note in raised.value.__notes__)
    good = build_simulation(load_scenario("stream_crossing"))
    assert worker.step(good).world.step_index == 1    # the same child goes on


def test_the_service_steps_in_a_child_and_a_killed_child_pauses_it_until_play() -> None:
    service = SimulationService(load_scenario("stream_crossing"), speed=None, step_process=True)
    service.start_runner()
    try:
        wait_for(lambda: service.snapshot().step > 5)
        service.patch_aircraft("A3", priority=1)      # applied at once, replayed on the step in the child
        wait_for(lambda: service.snapshot().step > 15)
        assert service.aircraft_detail("A3")["priority"] == 1
        service._worker._process.kill()               # the child dies (out of memory, killed)
        wait_for(lambda: not service.snapshot().running)
        status = service.status()
        assert "StepWorkerDied" in status["error"]
        stopped = service.snapshot()
        assert np.isfinite(stopped.position).all()    # the last good world, readable
        service.clear_fault()
        service.play()                                # a new child takes over
        wait_for(lambda: service.snapshot().step > stopped.step + 5)
        assert service.status()["error"] is None and service._worker.restarts == 1
    finally:
        service.close()
    assert service._worker._process is None
