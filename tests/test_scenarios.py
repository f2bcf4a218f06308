"""Behaviour of every bundled scenario, run to the end through the nav_core engine."""

from __future__ import annotations

import numpy as np
import pytest

from nav_core.engine import Simulation
from nav_core.metrics import summary
from nav_core.scenario import build_simulation, bundled_scenarios, load_scenario
from nav_core.state import Mode, Status


def run_to_end(name: str, record: bool = False):
    scenario = load_scenario(name)
    sim = build_simulation(scenario)
    track: list[np.ndarray] = []
    end = scenario.duration
    while sim.world.time < end - 1e-9:
        sim.step()
        if record:
            track.append(sim.world.position.copy())
    return sim, summary(sim, scenario_name=name), (np.array(track) if record else None)


@pytest.fixture(scope="module")
def results() -> dict[str, tuple[Simulation, dict]]:
    return {name: run_to_end(name)[:2] for name in bundled_scenarios()}


def test_the_paper_and_product_scenarios_are_bundled():
    assert {"stream_crossing", "stream_crossing_emergency", "three_obstacles", "faulty_intruder",
            "emergency_reassign", "sector_random_50"} <= set(bundled_scenarios())


@pytest.mark.parametrize("name", sorted(bundled_scenarios()))
def test_no_loss_of_separation_and_every_controlled_aircraft_arrives_in_time(results, name):
    sim, result = results[name]
    assert result["los_controlled"] == 0, [e for e in sim.events if e["type"] == "loss_of_separation"][:3]
    assert result["min_clearance"] is None or result["min_clearance"] > 0
    flying = [a for a in result["aircraft"] if a["mode"] in ("normal", "emergency")]
    assert flying
    for a in flying:
        assert a["arrived"], a
        assert a["arrival_time"] < a["bound"], a
    assert result["stuck"] == 0 and result["past_bound"] == 0


def _by_callsign(result):
    return {a["callsign"]: a for a in result["aircraft"]}


def test_stream_crossing_stream_flies_straight_and_the_crosser_weaves(results):
    aircraft = _by_callsign(results["stream_crossing"][1])
    for cs in ("A1", "A2", "A3", "A4"):
        assert aircraft[cs]["max_deviation"] < 0.05 * aircraft[cs]["direct_length"]
    assert aircraft["A5"]["max_deviation"] > 0.1 * aircraft["A5"]["direct_length"]


def test_stream_crossing_emergency_crosser_straight_and_the_stream_gives_way(results):
    aircraft = _by_callsign(results["stream_crossing_emergency"][1])
    assert aircraft["A5"]["max_deviation"] < 0.05 * aircraft["A5"]["direct_length"]
    assert max(aircraft[cs]["max_deviation"] / aircraft[cs]["direct_length"] for cs in ("A1", "A2", "A3", "A4")) > 0.05


def test_faulty_intruder_keeps_its_path_and_nobody_loses_separation_with_it():
    sim, result, track = run_to_end("faulty_intruder", record=True)
    faulty = int(np.flatnonzero(sim.world.callsign == "FLT1")[0])
    path = track[:, faulty, :]
    start = sim.world.start_position[faulty]
    heading = np.array([0.0, 1.0])                       # due north
    offsets = path - start
    cross_track = offsets[:, 0] * heading[1] - offsets[:, 1] * heading[0]
    assert np.max(np.abs(cross_track)) < 1e-9
    progress = np.diff(offsets @ heading)
    in_sector = np.hypot(*path[:-1].T) - sim.world.radius[faulty] <= sim.config.params.workspace_radius
    speed = sim.world.desired_speed[faulty] * sim.config.dt
    assert np.allclose(progress[in_sector], speed)      # its own speed, unchanged, until it leaves
    los_with_faulty = [e for e in sim.events if e["type"] == "loss_of_separation" and "FLT1" in e["pair"]]
    assert los_with_faulty == []
    # the flow really had to react: some eastbound aircraft came within R_s of it and deviated
    aircraft = _by_callsign(result)
    assert max(aircraft[cs]["max_deviation"] for cs in ("EB1", "EB2", "EB3", "EB4", "EB5")) > 2.0


def test_emergency_reassign_applies_the_scheduled_change(results):
    sim, result = results["emergency_reassign"]
    changes = [e for e in sim.events if e["type"] == "priority_change"]
    assert len(changes) == 1
    change = changes[0]
    assert change["callsign"] == "NB2" and change["to_priority"] == 0 and change["to_mode"] == "emergency"
    assert change["source"] == "scenario" and change["t"] == pytest.approx(120.0)
    nb2 = int(np.flatnonzero(sim.world.callsign == "NB2")[0])
    assert sim.world.mode[nb2] == Mode.EMERGENCY and sim.world.status[nb2] == Status.EXITED


def test_emergency_flies_direct_after_declaration():
    """From the step after the change, the emergency aircraft flies a straight line to its target."""
    sim, _, track = run_to_end("emergency_reassign", record=True)
    nb2 = int(np.flatnonzero(sim.world.callsign == "NB2")[0])
    dt = sim.config.dt
    after = track[int(round(120 / dt)) + 40:, nb2, :]          # allow the turn-rate-limited turn
    target = sim.world.target[nb2]
    moving = np.hypot(*(after - target).T) > sim.world.arrival_radius[nb2]
    after = after[moving]
    direction = (target - after[0]) / np.hypot(*(target - after[0]))
    cross = (after - after[0]) @ np.array([-direction[1], direction[0]])
    assert np.max(np.abs(cross)) < 0.2


def test_sector_random_50_reports_limits_honestly(results):
    sim, result = results["sector_random_50"]
    assert result["aircraft_count"] == 50
    assert result["arrivals"] == 50
    # the aircraft profile binds its limits in traffic, and the run says so
    assert result["limited_steps"] == sum(a["limited_steps"] for a in result["aircraft"])
    assert result["limited_steps"] > 0
    limit_events = [e for e in sim.events if e["type"] == "limit_binding"]
    assert limit_events
