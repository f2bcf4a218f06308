"""Honest run metrics: progress, flown path and stretch, delay, speed-change rates, steps at a bound,
LoS onsets vs encounters, still flying vs stalled, unbounded demands, and how the CLI and the API
show them."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from nav_core.encounters import ENCOUNTER_CONTROLLED_CLASS0, ENCOUNTER_CONTROLLED_CONTROLLED, EncounterTable
from nav_core.engine import Simulation
from nav_core.metrics import run_metrics, summary
from nav_core.scenario import Units, build_simulation, load_scenario, parse_scenario
from nav_core.state import controlled
from server.cli import main
from server.models import Metrics
from server.run_cli import print_summary
from server.snapshot import run_metrics as api_run_metrics


def straight_flight(profile: str) -> tuple[Simulation, Units]:
    """One aircraft in an empty sector, pointed at its fix, flown to arrival (exit)."""
    if profile == "unicycle":
        data = {"name": "straight", "units": "unitless", "sector_radius": 20, "sensing_range": 3, "dt": 0.05,
                "duration": 30, "profile": "unicycle", "limits": {"speed_cap_factor": 2.0, "turn_rate_max": 229.18},
                "aircraft": [{"callsign": "S1", "x": -10, "y": 0, "heading": 0, "speed": 1, "radius": 0.5,
                              "priority": 1, "target": {"x": 10, "y": 0, "heading": 0}, "arrival_radius": 1,
                              "on_arrival": "exit"}]}
    else:
        data = {"name": "straight_atc", "units": "atc", "sector_radius": 60, "sensing_range": 15, "dt": 1.0,
                "duration": 900, "profile": "aircraft", "controller": {"law": "paper"},
                "limits": {"speed_min": 180, "speed_max": 560},
                "aircraft": [{"callsign": "S1", "x": 0, "y": -40, "heading": 0, "speed": 450, "radius": 2.5,
                              "priority": 1, "target": {"x": 0, "y": 40, "heading": 0}, "arrival_radius": 2,
                              "on_arrival": "exit"}]}
    scenario = parse_scenario(data)
    sim = build_simulation(scenario)
    sim.run(scenario.duration, stop_when_done=True)
    return sim, Units(scenario.units)


@pytest.mark.parametrize("profile", ["unicycle", "aircraft"])
def test_straight_flight_in_free_space_has_progress_one_stretch_one_no_delay(profile):
    sim, units = straight_flight(profile)
    result = summary(sim, units=units)
    json.dumps(result, allow_nan=False)                      # strict JSON: no NaN, no inf
    (a,) = result["aircraft"]
    assert a["arrived"] and a["status"] == "exited"
    dt = sim.config.dt
    direct = (20.0 - 1.0) if profile == "unicycle" else (80.0 - 2.0)
    assert a["direct_length"] == pytest.approx(direct)
    assert a["path_length"] == pytest.approx(direct, rel=0.01)          # the flown path, not the direct one
    assert a["progress"] == pytest.approx(1.0, abs=0.01)
    assert a["stretch"] == pytest.approx(1.0, abs=0.01) and a["stretch"] >= 1.0 - 1e-9
    assert abs(a["delay"]) <= 2 * dt
    assert a["flown_time"] == pytest.approx(a["arrival_time"])
    assert result["progress_median"] == pytest.approx(a["progress"])
    assert result["progress_mean"] == pytest.approx(a["progress"])
    assert result["stretch_median"] == pytest.approx(a["stretch"]) == result["stretch_p95"]
    assert result["delay_median"] == pytest.approx(a["delay"]) == result["delay_max"]
    assert result["still_flying"] == 0 and result["stuck"] == 0 and result["stalled"] == 0
    assert result["los_controlled"] == 0 and result["encounters_controlled"] == 0
    assert result["deepest_intrusion"] is None
    assert result["speed_change_max"] is not None and result["speed_change_max"] < 0.05
    assert result["speed_change_unit"] == ("units/s^2" if profile == "unicycle" else "kt/s")


def test_progress_of_an_aircraft_flying_away_is_negative_and_counts_after_60_s():
    data = {"name": "away", "units": "atc", "sector_radius": 60, "sensing_range": 15, "dt": 1.0, "duration": 60,
            "profile": "aircraft", "controller": {"law": "paper"}, "limits": {"speed_min": 180, "speed_max": 560},
            "aircraft": [{"callsign": "S1", "x": 0, "y": 0, "heading": 180, "speed": 450, "radius": 2.5,
                          "priority": 1, "target": {"x": 0, "y": 40, "heading": 0}, "arrival_radius": 2}]}
    sim = build_simulation(parse_scenario(data))
    sim.run(30.0)
    early = run_metrics(sim)
    assert early["progress_median"] is None                  # flew 30 s < 60 s: not in the run's figure
    sim.run(30.0)
    late = run_metrics(sim)
    (a,) = summary(sim)["aircraft"]
    assert a["progress"] < 0.5 and late["progress_median"] == pytest.approx(a["progress"])
    assert a["stretch"] is None and a["delay"] is None and late["stretch_median"] is None
    assert late["still_flying"] == 1 and late["stuck"] == 1


def _world_with_three() -> Simulation:
    """A, B controlled (class 1), C a class-0 moving obstacle; targets far away (no arrival)."""
    data = {"name": "pairs", "units": "unitless", "sector_radius": 100, "sensing_range": 10, "dt": 1.0,
            "duration": 10, "profile": "unicycle",
            "aircraft": [
                {"callsign": "A", "x": 0, "y": 0, "heading": 0, "speed": 1, "radius": 1, "priority": 1,
                 "target": {"x": 90, "y": 0}},
                {"callsign": "B", "x": 0, "y": 5, "heading": 0, "speed": 1, "radius": 1, "priority": 1,
                 "target": {"x": 90, "y": 5}},
                {"callsign": "C", "x": 0, "y": -5, "heading": 0, "speed": 1, "radius": 1, "priority": 0,
                 "mode": "moving_obstacle", "target": {"x": 90, "y": -5}}]}
    return build_simulation(parse_scenario(data))


def _detect_at(sim: Simulation, t: float, positions: dict[str, tuple[float, float]]) -> None:
    """Place entities and run the engine's event detection for every pair, as after a step at t."""
    world = sim.world
    world.time = t
    world.step_index += 1
    for callsign, xy in positions.items():
        world.position[world.index_of(callsign)] = xy
    ci, cj = np.array([0, 0, 1]), np.array([1, 2, 2])
    d = world.position[ci] - world.position[cj]
    sim._detect_events(ci, cj, (d * d).sum(axis=1), 0.0, controlled(world), np.zeros(world.size, dtype=bool))


def test_los_reentries_within_120_s_are_one_encounter_and_later_ones_a_new_one():
    sim = _world_with_three()
    far = {"A": (0.0, 0.0), "B": (0.0, 5.0), "C": (0.0, -5.0)}
    _detect_at(sim, 1.0, {**far, "B": (0.0, 1.5)})            # A-B 0.5 inside the 2.0 separation: onset
    _detect_at(sim, 2.0, {**far, "B": (0.0, 1.0)})            # still in LoS, deeper (1.0)
    _detect_at(sim, 3.0, far)                                 # clear
    _detect_at(sim, 50.0, {**far, "B": (0.0, 1.8)})           # re-entry 48 s later: same encounter
    _detect_at(sim, 51.0, far)
    _detect_at(sim, 200.0, {**far, "B": (0.0, 1.9)})          # 150 s after the last LoS: a new encounter
    _detect_at(sim, 201.0, {**far, "C": (0.0, -1.25)})        # A-C: controlled vs class 0 (0.75 deep)
    los = [e for e in sim.events if e["type"] == "loss_of_separation"]
    assert [e["pair"] for e in los] == [["A", "B"]] * 3 + [["A", "C"]]
    assert [e["encounter"] for e in los] == [0, 0, 1, 2]
    assert [e["new_encounter"] for e in los] == [True, False, True, True]
    assert los[0]["intrusion"] == pytest.approx(0.5) and los[1]["intrusion"] == pytest.approx(0.2)
    assert los[1]["encounter_intrusion"] == pytest.approx(1.0)   # the deepest of encounter 0 so far
    m = run_metrics(sim)
    assert m["los_controlled"] == 4 and m["los_uncontrolled"] == 0            # onsets
    assert m["encounters_controlled"] == 3
    assert m["encounters_controlled_controlled"] == 2 and m["encounters_controlled_class0"] == 1
    assert m["deepest_intrusion"] == pytest.approx(1.0)
    assert m["min_clearance"] == pytest.approx(-1.0)
    encounters = summary(sim)["encounters"]
    assert [(e["id"], e["pair"], e["kind"], e["onsets"]) for e in encounters] == [
        (0, ["A", "B"], "controlled_controlled", 2), (1, ["A", "B"], "controlled_controlled", 1),
        (2, ["A", "C"], "controlled_class0", 1)]
    assert [e["deepest_intrusion"] for e in encounters] == pytest.approx([1.0, 0.1, 0.75])


def test_encounters_are_undone_by_restore():
    sim = _world_with_three()
    saved = sim.checkpoint()
    _detect_at(sim, 1.0, {"B": (0.0, 1.5)})
    assert sim.encounters.size == 1
    sim.restore(saved)
    assert sim.encounters.size == 0 and sim.encounters.open_keys.size == 0


def test_encounter_table_vectorised_update():
    table = EncounterTable(merge_window=120.0)
    kinds = np.array([ENCOUNTER_CONTROLLED_CONTROLLED, ENCOUNTER_CONTROLLED_CLASS0], dtype=np.int8)
    ids, new = table.update(0.0, np.array([5, 9]), np.array([0.1, 0.2]), np.array([True, True]), kinds)
    assert ids.tolist() == [0, 1] and new.tolist() == [True, True]
    ids, new = table.update(1.0, np.array([9]), np.array([0.5]), np.array([False]), kinds[1:])   # ongoing
    assert ids.size == 0 and table.depth.tolist() == [0.1, 0.5]
    ids, new = table.update(100.0, np.array([5, 9]), np.array([0.3, 0.1]), np.array([True, True]), kinds)
    assert ids.tolist() == [0, 1] and new.tolist() == [False, False]
    ids, new = table.update(400.0, np.array([5]), np.array([0.3]), np.array([True]), kinds[:1])
    assert ids.tolist() == [2] and new.tolist() == [True]
    assert table.onsets.tolist() == [2, 2, 1] and table.open_keys.tolist() == [5]
    assert table.counts_by_kind().tolist() == [0, 2, 1]


def test_speed_change_histogram_reports_p50_p99_max_in_kt_per_s():
    sim = build_simulation(load_scenario("sector_random_50"))
    world, n = sim.world, sim.world.size
    units = Units("atc")
    rates_kt_s = np.linspace(0.02, 2.0, n)                    # one aircraft-step each, kt/s
    speed_before = world.speed.copy()
    world.speed = speed_before + units.speed_in(rates_kt_s) * sim.config.dt
    sim._record_motion(world.position.copy(), speed_before, np.zeros(n, dtype=bool), np.ones(n, dtype=bool))
    m = run_metrics(sim, units)
    assert m["speed_change_unit"] == "kt/s"
    assert m["speed_change_p50"] == pytest.approx(np.quantile(rates_kt_s, 0.5), rel=0.05)
    assert m["speed_change_p99"] == pytest.approx(np.quantile(rates_kt_s, 0.99), rel=0.05)
    assert m["speed_change_max"] == pytest.approx(2.0)
    internal = run_metrics(sim)
    assert internal["speed_change_unit"] == "length/s^2"
    assert internal["speed_change_max"] == pytest.approx(2.0 / 3600.0)


def test_steps_at_a_bound_share_overall_and_per_aircraft():
    sim = _world_with_three()
    world = sim.world
    world.controlled_steps[:] = [10, 4, 0]
    world.at_bound_steps[:] = [5, 1, 0]
    result = summary(sim)
    assert result["at_bound_share"] == pytest.approx(6 / 14)
    assert [a["at_bound_share"] for a in result["aircraft"]] == [0.5, 0.25, None]


def test_still_flying_and_stalled_are_separate_and_the_api_stuck_means_still_flying():
    sim = _world_with_three()
    sim.world.stall_count[1] = 2
    m = run_metrics(sim)
    assert m["still_flying"] == 2 and m["stuck"] == 2 and m["stalled"] == 1
    api = api_run_metrics(sim, Units("unitless"))
    assert api["still_flying"] == 2 and api["stuck"] == 2 and api["stalled"] == 1
    Metrics.model_validate(api)
    entries = {a["callsign"]: a for a in summary(sim)["aircraft"]}
    assert entries["B"]["stalled"] and entries["B"]["stall_count"] == 2 and entries["B"]["still_flying"]
    assert not entries["A"]["stalled"] and not entries["C"]["still_flying"]


def test_an_infinite_speed_demand_is_reported_as_inf():
    sim = _world_with_three()
    sim.step()
    sim.world.max_speed_demand[0] = np.inf
    result = summary(sim)
    text = json.dumps(result, allow_nan=False)                # strict JSON still
    assert result["max_speed_demand"] == "inf" and result["aircraft"][0]["max_speed_demand"] == "inf"
    assert json.loads(text)["max_speed_demand"] == "inf"
    api = api_run_metrics(sim, Units("unitless"))
    assert Metrics.model_validate(api).max_speed_demand == "inf"
    out = io.StringIO()
    print_summary(result, Units("unitless"), out)
    assert any(line.startswith("max speed demand [x u_d]") and " inf (unbounded" in line
               for line in out.getvalue().splitlines())


def test_cli_table_shows_the_new_rows_with_units(tmp_path, capsys):
    out = tmp_path / "summary.json"
    assert main(["run", "sector_random_50", "--duration", "120", "--dt", "2", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    for row in ("LoS with a controlled aircraft [onsets]", "LoS encounters: controlled-controlled, controlled-class 0",
                "deepest intrusion [nm]", "progress: median, mean [x u_d]", "stretch: median, p95 [flown / direct length]",
                "delay vs direct flight: median, max [s]", "speed change |du/dt|: p50, p99 [kt/s]",
                "steps at a bound [%]", "still flying at the end [aircraft]", "stalled at least once [aircraft]",
                "boundary violations [onsets]"):
        assert row in text, row
    header = next(line for line in text.splitlines() if line.startswith("callsign"))
    for column in ("t_arr[s]", "min_clr[nm]", "flown[nm]", "progress[x u_d]", "stretch[ratio]"):
        assert column in header
    result = json.loads(out.read_text())
    assert result["speed_change_unit"] == "kt/s" and result["still_flying"] == result["stuck"]
    a = result["aircraft"][0]
    assert a["path_length"] == pytest.approx(a["flown_time"] * 0.125, rel=0.5)   # ~450 kt for 120 s: flown
    progress_line = next(line for line in text.splitlines() if line.startswith("progress"))
    assert f"{result['progress_median']:.3f}" in progress_line
