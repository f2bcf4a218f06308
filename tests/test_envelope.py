"""The flight envelope and the envelope law: limits that really bind, encounters that resolve.

Unit tests of nav_core.envelope.execute and of the envelope arithmetic, scenario tests of the
default controller (law: envelope) on the cases issue 7 names (one-sided avoidance of a higher
class and of a faulty aircraft, equal-class head-on and crossing, symmetric circles, a holding
scene), and the validation of the per-aircraft envelope.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_core.envelope import RowEnvelope, escape_time, execute, required_sensing_range, turn_rate_at
from nav_core.feasibility import sensing_warnings
from nav_core.generator import antipodal_circle, crossing_pair, holding_scene
from nav_core.metrics import run_metrics
from nav_core.scenario import ScenarioError, build_simulation, load_scenario, parse_scenario
from nav_core.state import Mode, Status

KT = 1.0 / 3600.0
G_NM = 9.80665 / 1852.0


def _envelope(n: int, bank_deg: float = 25.0, roll: float = 5.0) -> RowEnvelope:
    return RowEnvelope(speed_min=np.full(n, 180 * KT), speed_max=np.full(n, 560 * KT), accel=np.full(n, 1.0 * KT),
                       decel=np.full(n, 1.5 * KT), bank=np.full(n, math.radians(bank_deg)),
                       turn_cap=np.full(n, math.radians(3.0)), forward_only=np.ones(n, dtype=bool),
                       gravity=G_NM, roll_time=roll)


@settings(max_examples=60, deadline=None)
@given(st.floats(150, 600), st.floats(-2000, 2000), st.floats(-1, 1), st.floats(-1, 1), st.floats(0.1, 5))
def test_execute_keeps_every_limit(speed_kt, command_kt, w_command, w_previous, dt):
    env = _envelope(1)
    u0 = np.array([np.clip(speed_kt, 180, 560) * KT])
    w0 = np.array([w_previous * math.radians(3.0)])
    out = execute(np.array([command_kt * KT]), np.array([w_command]), u0, w0, env, dt)
    u, w = out.u[0], out.w[0]
    assert 180 * KT - 1e-15 <= u <= 560 * KT + 1e-15                                 # speed band
    assert -1.5 * KT * dt - 1e-15 <= u - u0[0] <= 1.0 * KT * dt + 1e-15             # decel / accel
    w_max = min(math.radians(3.0), G_NM * math.tan(math.radians(25.0)) / u)        # g tan(bank) / V
    assert abs(w) <= w_max + 1e-15
    assert abs(w - w0[0]) <= w_max * dt / 5.0 + 1e-12 or abs(w) == pytest.approx(w_max)   # roll rate
    assert out.speed_bound[0] == (abs(u - command_kt * KT) > 1e-12 * 560 * KT)


def test_bank_limited_turn_rate_matches_the_table():
    """w = g tan(bank) / V: the envelope notes' table (25 deg: 2.04 deg/s at 250 kt, 0.91 at 560)."""
    for speed, expected in ((250, 2.04), (350, 1.46), (450, 1.13), (560, 0.91)):
        rate = turn_rate_at(speed * KT, math.radians(10.0), math.radians(25.0), G_NM)
        assert math.degrees(rate) == pytest.approx(expected, abs=0.01)
    assert turn_rate_at(250 * KT, math.radians(1.5), math.radians(25.0), G_NM) == pytest.approx(math.radians(1.5))


def test_escape_time_and_sensing_range_arithmetic():
    """450 kt, 25 deg bank: ~69 s to get 5 nm off the path (the envelope notes), head-on 900 kt
    closing needs ~17 nm of that plus the separation and the reaction."""
    rate = turn_rate_at(450 * KT, math.radians(3.0), math.radians(25.0), G_NM)
    assert escape_time(450 * KT, 5.0, rate) == pytest.approx(69.0, abs=1.5)
    needed = required_sensing_range(450 * KT, 450 * KT, 5.0, rate, 0.0)
    assert needed == pytest.approx(0.25 * escape_time(450 * KT, 5.0, rate) + 5.0, rel=1e-9)


def _run(scenario, duration=None):
    sim = build_simulation(scenario)
    sim.run(duration or scenario.duration, stop_when_done=True)
    return sim, run_metrics(sim)


def _pair(angle_deg: float, priority_b: int, mode_b: str | None = None) -> dict:
    """A flies east through the origin at t = 400 s; B crosses it there at the same time."""
    v = 450 * KT
    theta = math.radians(angle_deg)
    a = dict(callsign="A", x=-v * 400, y=0.0, heading=90, speed=450, radius=2.5, priority=1,
             target=dict(x=v * 360, y=0.0), arrival_radius=3, on_arrival="exit")
    b = dict(callsign="B", x=-v * 400 * math.cos(theta), y=-v * 400 * math.sin(theta),
             heading=(90 - angle_deg) % 360, speed=450, radius=2.5, priority=priority_b,
             arrival_radius=3, on_arrival="exit")
    if mode_b:
        b["mode"] = mode_b
    else:
        b["target"] = dict(x=v * 360 * math.cos(theta), y=v * 360 * math.sin(theta))
    return dict(name="pair", units="atc", sector_radius=80, sensing_range=20, dt=1.0, duration=2400,
                limits=dict(speed_min=180, speed_max=560), aircraft=[a, b])


@pytest.mark.parametrize("angle", [30, 60, 90, 120, 150, 180])
@pytest.mark.parametrize("priority_b", [1, 2])
def test_two_aircraft_resolve_any_crossing_angle(angle, priority_b):
    """Equal classes (both avoid) and one-sided avoidance (B, class 2, yields to A)."""
    sim, m = _run(parse_scenario(_pair(angle, priority_b)))
    assert m["los_controlled"] == 0 and m["min_clearance"] > 0.0
    assert m["arrivals"] == 2 and m["still_flying"] == 0
    if priority_b == 2:
        # A has right of way: B does the avoiding; A corrects by well under a mile only in the
        # last-resort window (a head-on seen at 20 nm is too late for B alone at 450 kt)
        a, b = (int(np.flatnonzero(sim.world.callsign == c)[0]) for c in "AB")
        assert sim.world.max_deviation[a] < 0.6
        assert sim.world.max_deviation[b] > 10.0 * sim.world.max_deviation[a]


def test_strict_priority_keeps_the_right_of_way_aircraft_on_its_line():
    """last_resort_time 0: the paper's strict priority; the class-1 aircraft never leaves its line
    and the class-2 one still resolves every crossing of this geometry alone."""
    for angle in (60, 120, 180):
        scenario = _pair(angle, 2)
        scenario["controller"] = {"last_resort_time": 0, "unable_time": 0}
        sim, m = _run(parse_scenario(scenario))
        assert m["los_controlled"] == 0 and sim.last_resort_pairs == 0
        a = int(np.flatnonzero(sim.world.callsign == "A")[0])
        assert sim.world.max_deviation[a] < 1e-6


@pytest.mark.parametrize("angle", [150, 180])
def test_the_last_resort_saves_an_encounter_seen_too_late_for_the_yielder_alone(angle):
    """Sensing 15 nm, closing head-on at 900 kt: too late for the class-2 aircraft alone (the
    sensing check asks 24.7 nm), so strict priority (last_resort_time and unable_time 0) loses
    separation; with the default last resort the class-1 aircraft gives way too and nobody does."""
    outcomes = {}
    for last_resort in (0, None):
        scenario = _pair(angle, 2)
        scenario["sensing_range"] = 15
        if last_resort is not None:
            scenario["controller"] = {"last_resort_time": last_resort, "unable_time": 0}
        sim, m = _run(parse_scenario(scenario))
        outcomes[last_resort] = (m["los_controlled"], sim.last_resort_pairs, m["arrivals"])
    assert outcomes[0][0] >= 1 and outcomes[0][1] == 0
    assert outcomes[None][0] == 0 and outcomes[None][1] > 0 and outcomes[None][2] == 2


def _passing_pair(unable_time: float | None = None) -> dict:
    """A (class 1) east from the origin, B (class 2) south from (16.49, 8): at present velocities
    they pass 6.0 nm apart in 98 s, outside the filter's 5.75 nm but inside the unable test's 6.5."""
    b = dict(callsign="B", x=8.0 + 6.0 * math.sqrt(2.0), y=8.0, heading=180, speed=450, radius=2.5, priority=2,
             target=dict(x=8.0 + 6.0 * math.sqrt(2.0), y=-60.0), arrival_radius=3, on_arrival="exit")
    a = dict(callsign="A", x=0.0, y=0.0, heading=90, speed=450, radius=2.5, priority=1,
             target=dict(x=60.0, y=0.0), arrival_radius=3, on_arrival="exit")
    data = dict(name="passing", units="atc", sector_radius=80, sensing_range=20, dt=1.0, duration=600,
                limits=dict(speed_min=180, speed_max=560), aircraft=[a, b])
    if unable_time is not None:
        data["controller"] = {"unable_time": unable_time}
    return data


@pytest.mark.parametrize("reported", [False, True])
def test_a_yielder_that_reports_it_is_boxed_in_gets_help_earlier(reported):
    """The unable report (GuardParams.unable_time): the last resort's ordinary test (a breach of
    (1 + margin)(r_i + r_j) within 90 s at present velocities) does not fire on a 6.0-nm pass; once
    the class-2 aircraft reports that it found no conflict-free command, the class-1 aircraft
    weighs it too (a 6.5-nm test over 300 s).  Without the report, or with unable_time 0, it does not."""
    for unable_time, expect in ((None, 1 if reported else 0), (0.0, 0)):
        sim = build_simulation(parse_scenario(_passing_pair(unable_time)))
        b = sim.world.index_of("B")
        sim.world.unable[b] = reported
        sim.step()
        assert sim.last_resort_pairs == expect, (unable_time, reported)
        # the report is the filter's own finding of this step: B can pass behind A, so it has a plan
        assert not sim.world.unable[b] and sim.world.unable_steps[b] == 0


@pytest.mark.parametrize("unable_firm", [True, False])
def test_an_equal_class_that_reported_it_is_boxed_in_is_avoided_as_one_that_will_not_yield(monkeypatch, unable_firm):
    """GuardParams.unable_firm: A's filter weighs an equal-class B that reported (World.unable) as a
    threat that will not yield (the firm flags handed to resolve), and only then."""
    import nav_core.engine as engine
    seen = []
    real_resolve = engine.resolve

    def spy(*args, **kwargs):
        seen.append(np.array(args[-1], dtype=bool))      # firm: resolve's last positional argument
        return real_resolve(*args, **kwargs)

    monkeypatch.setattr(engine, "resolve", spy)
    for reported in (False, True):
        data = _passing_pair()
        data["aircraft"][1]["priority"] = 1                  # B (class 2 there) equal to A: both avoid
        data["controller"] = {"unable_firm": unable_firm}
        sim = build_simulation(parse_scenario(data))
        sim.world.unable[sim.world.index_of("B")] = reported
        seen.clear()
        sim.step()
        owner_is_a = sim.last_threat_pairs.owner == sim.world.index_of("A")
        firm = seen[0][owner_is_a]
        assert firm.size == 1 and bool(firm[0]) == (reported and unable_firm)


@pytest.mark.parametrize("angle", [45, 90, 135, 180])
def test_a_faulty_crosser_is_avoided(angle):
    """A faulty aircraft (class 0, keeps its speed and heading) is avoided by A alone."""
    data = _pair(angle, 0, mode_b="faulty")
    data["aircraft"] = data["aircraft"][::-1]
    sim, m = _run(parse_scenario(data), 900)
    assert m["los_controlled"] == 0 and m["min_clearance"] > 0.0
    b = int(np.flatnonzero(sim.world.callsign == "B")[0])
    assert sim.world.max_deviation[b] < 1e-6                   # the faulty flew straight


def test_bundled_faulty_and_emergency_scenarios_keep_separation():
    for name in ("faulty_intruder", "emergency_reassign"):
        sim, m = _run(load_scenario(name))
        assert m["los_controlled"] == 0, name
        assert m["min_clearance"] > 0.0, name


def test_speed_changes_stay_inside_the_envelope():
    """Every step of a random sector: |du/dt| within 1 kt/s up / 1.5 kt/s down, |w| <= g tan 25 / V."""
    from nav_core.generator import random_sector

    sim = build_simulation(random_sector(30, seed=4, duration=400))
    before = sim.world.speed.copy()
    for _ in range(300):
        sim.step()
        w = sim.world
        flying = (w.status == Status.ACTIVE) & (w.mode == Mode.NORMAL)
        change = (w.speed - before)[flying] / sim.config.dt
        assert np.all(change <= 1.0 * KT + 1e-12) and np.all(change >= -1.5 * KT - 1e-12)
        w_max = np.minimum(math.radians(3.0), G_NM * math.tan(math.radians(25.0)) / w.speed[flying])
        assert np.all(np.abs(w.turn_rate[flying]) <= w_max + 1e-12)
        before = w.speed.copy()


def test_the_filter_runs_without_a_replan_schedule():
    """resolve() called without replan_due (the engine always passes one): a head-on threat is
    resolved by a conflict-free command, no mask arithmetic on ~False (an IndexError before)."""
    from nav_core import resolution
    v = 450 * KT
    env = _envelope(1)
    out = resolution.resolve(np.array([0.0]), np.array([v]), env.turn_rate_max(np.array([v])), np.zeros((1, 2)),
                             np.array([0.0]), np.array([v]), np.array([0.0]), env, np.array([120.0]), np.array([0]),
                             np.array([-18.0]), np.array([-0.5]), np.array([-v]), np.array([0.0]), np.array([5.0]),
                             0.15, 24, 200.0, np.array([2.5]), bearing=np.array([0.0]))
    assert out.conflict[0] and out.feasible[0]
    assert out.predicted_clearance[0] >= 0.15 * 5.0 - 1e-9
    assert abs(out.heading[0]) > math.radians(5.0)                 # it turned off the collision course


def test_exact_symmetric_encounters_resolve():
    """Eight unicycles on an exact antipodal circle (the paper's saddle), twelve aircraft on one,
    and two aircraft crossing at exactly 90 deg: all arrive, nobody loses separation."""
    for scenario in (antipodal_circle(8, 0), antipodal_circle(12, 0, units="atc"), crossing_pair(0)):
        sim, m = _run(scenario)
        assert m["los_controlled"] == 0, scenario.name
        assert m["still_flying"] == 0 and m["arrivals"] == len(scenario.aircraft), scenario.name


@pytest.mark.xfail(strict=True, reason="known gap (issue 7): unicycles fly the paper's law, which loses "
                   "separation in the paper's own holding setting with classes; see the safety_mc holding family")
def test_a_holding_scene_with_classes_keeps_separation():
    sim, m = _run(holding_scene(30, 2))
    assert m["los_controlled"] == 0
    assert m["arrivals"] >= 27


def test_a_stalled_aircraft_is_reported():
    """An aircraft whose fix sits where it cannot progress (a holding obstacle on it) is found
    stalled: a stall event, stall_count and the metric."""
    data = dict(name="stall", units="unitless", profile="unicycle", sector_radius=20, sensing_range=3, dt=0.05,
                duration=30, controller=dict(stall_window=5.0),
                aircraft=[dict(callsign="A", x=-10, y=0, heading=0, speed=1, radius=0.5, priority=1,
                               target=dict(x=0, y=0), arrival_radius=0.5),
                          dict(callsign="OBS", x=0, y=0, speed=0, radius=1.0, priority=0, mode="obstacle")])
    sim, m = _run(parse_scenario(data))
    assert any(e["type"] == "stall" and e["callsign"] == "A" for e in sim.events)
    assert m["stalled"] >= 1


def test_the_stall_window_slides():
    """A stall that straddles two fixed windows is found: A closes on its fix for 150 s, holds its
    distance for 300 s, then closes again.  Every fixed 300-s block from the start has 150 s of
    progress in it; the sliding window finds the 300 s without any, once, and only then."""
    sim = build_simulation(parse_scenario(_pair(90, 1)))
    world, a = sim.world, sim.world.index_of("A")
    u = float(world.desired_speed[a])
    start = float(np.hypot(*(world.position[a] - world.target[a])))
    stalls = []
    for second in range(0, 751):
        world.time = float(second)
        progress = min(second, 150) + max(second - 450, 0)           # seconds of closure at u_d
        world.position[a] = world.target[a] - np.array([start - u * progress, 0.0])
        before = int(world.stall_count[a])
        sim._check_progress(np.isin(np.arange(world.size), [a]))
        if world.stall_count[a] > before:
            stalls.append(second)
    assert stalls == [450]
    event = [e for e in sim.events if e["type"] == "stall"][0]
    assert event["callsign"] == "A" and abs(event["progress"]) < 1e-9


def test_per_aircraft_envelope_and_types():
    base = _pair(90, 1)
    base["aircraft"][0]["type"] = "AT76"
    base["aircraft"][0]["speed"] = 260
    sim = build_simulation(parse_scenario(base))
    assert sim.world.envelope_speed_max[0] == pytest.approx(280 * KT)
    assert sim.world.envelope_accel[0] == pytest.approx(0.7 * KT)
    base["aircraft"][0]["type"] = "B999"
    with pytest.raises(ScenarioError) as error:
        parse_scenario(base)
    assert "type" in str(error.value) and "B999" in str(error.value)


def test_sensing_range_warning_names_the_field():
    data = _pair(180, 2)
    warnings = sensing_warnings(parse_scenario(data))
    assert warnings and warnings[0]["field"] == "sensing_range"
    data["sensing_range"] = 35
    assert sensing_warnings(parse_scenario(data)) == []


def test_the_paper_law_stays_selectable():
    """controller.law: paper reproduces the paper's law (the stream scenario's crosser weaves)."""
    scenario = load_scenario("stream_crossing")
    assert scenario.controller.law == "paper"
    sim = build_simulation(scenario)
    assert sim.config.guard.law == "paper"


def test_bad_envelope_values_name_the_field_once():
    data = _pair(90, 1)
    data["limits"].update(bank_angle_max=95, acceleration_max="fast")
    data["controller"] = {"law": "foo"}
    with pytest.raises(ScenarioError) as error:
        parse_scenario(data)
    fields = [p["field"] for p in error.value.problems]
    assert sorted(fields) == ["controller.law", "limits.acceleration_max", "limits.bank_angle_max"]
    bank = next(p for p in error.value.problems if p["field"] == "limits.bank_angle_max")
    assert "80" in bank["message"] and "unlimited" in bank["message"]


def test_an_emergency_turns_within_its_envelope_without_weaving():
    """Declared emergency with its fix behind it: it turns back at the bank-limited rate
    (g tan 25 deg / V), rolls in, and never weaves (the turn keeps one direction until it is
    lined up); before, it turned at 3 deg/s and flipped +-2.8 deg/s every step."""
    scenario = parse_scenario(dict(
        name="emergency_turn", units="atc", sector_radius=80, sensing_range=20, dt=1.0, duration=400,
        limits=dict(speed_min=180, speed_max=560),
        aircraft=[dict(callsign="E", x=0.0, y=0.0, heading=90, speed=450, radius=2.5, priority=1,
                       target=dict(x=60.0, y=0.0), arrival_radius=3, on_arrival="exit"),
                  dict(callsign="F", x=0.0, y=40.0, heading=90, speed=450, radius=2.5, priority=1,
                       target=dict(x=60.0, y=40.0), arrival_radius=3, on_arrival="exit")],
        events=[dict(t=10, callsign="E", priority=0, mode="emergency")]))
    sim = build_simulation(scenario)
    e = int(np.flatnonzero(sim.world.callsign == "E")[0])
    sim.world.target[e] = (-60.0, 0.0)              # its emergency fix is behind it
    rates = []
    for _ in range(300):
        sim.step()
        rates.append(float(sim.world.turn_rate[e]))
    rates = np.array(rates)
    assert sim.world.mode[e] == Mode.EMERGENCY
    bank_limited = G_NM * math.tan(math.radians(25.0)) / (450 * KT)
    assert np.abs(rates).max() <= bank_limited * (1 + 1e-9) + 1e-12
    assert np.abs(np.diff(rates)).max() <= bank_limited / 5.0 + 1e-12          # roll-in 5 s
    turning = rates[np.abs(rates) > 0.2 * bank_limited]
    assert turning.size > 60 and (np.all(turning > 0) or np.all(turning < 0))    # one way round, no weave
    to_fix = sim.world.target[e] - sim.world.position[e]
    heading_error = (sim.world.heading[e] - math.atan2(to_fix[1], to_fix[0]) + math.pi) % (2 * math.pi) - math.pi
    assert abs(heading_error) < math.radians(2.0)                                 # lined up on its fix
