"""Scenario files: every rejection names the field and the problem; good files round-trip."""

from __future__ import annotations

import copy
import json
import math

import pytest
import yaml

from nav_core.generator import random_sector, uniform_traffic
from nav_core.scenario import (ScenarioError, build_simulation, bundled_scenarios, dump_scenario, load_scenario,
                               parse_scenario, parse_scenario_text)

BASE = {
    "name": "tiny", "units": "atc", "sector_radius": 40, "sensing_range": 10, "dt": 1.0, "duration": 60,
    "profile": "aircraft",
    "aircraft": [
        {"callsign": "AAL1", "x": -30, "y": 0, "heading": 90, "speed": 450, "radius": 2.5, "priority": 1,
         "target": {"x": 30, "y": 0, "heading": 90}, "arrival_radius": 2, "on_arrival": "exit"},
        {"callsign": "BAW2", "x": 0, "y": -30, "heading": 0, "speed": 420, "radius": 2.5, "priority": 2,
         "target": {"x": 0, "y": 30}, "arrival_radius": 2},
    ],
    "events": [{"t": 30, "callsign": "BAW2", "priority": 0, "mode": "emergency"}],
}


def variant(edit) -> dict:
    data = copy.deepcopy(BASE)
    edit(data)
    return data


def rejection(data) -> ScenarioError:
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(data)
    return caught.value


def test_base_is_valid_and_builds():
    sim = build_simulation(parse_scenario(BASE))
    assert sim.world.size == 2
    assert sim.world.desired_speed[0] == pytest.approx(450 / 3600)          # kt -> nm/s
    assert sim.world.heading[0] == pytest.approx(0.0)                      # 090 (east) -> +x
    assert sim.world.heading[1] == pytest.approx(math.pi / 2)              # 000 (north) -> +y


CASES = [
    ("unknown key", lambda d: d.update(wind=3), "wind", "unknown key"),
    ("unknown aircraft key", lambda d: d["aircraft"][0].update(altitude=300), "aircraft[0].altitude", "unknown key"),
    ("NaN", lambda d: d["aircraft"][1].update(x=float("nan")), "aircraft[1].x", "finite"),
    ("inf", lambda d: d.update(sector_radius=float("inf")), "sector_radius", "finite"),
    ("outside the sector", lambda d: d["aircraft"][0].update(x=-39), "aircraft[0]", "outside the sector"),
    ("overlap", lambda d: d["aircraft"][1].update(x=-27, y=1), "aircraft[1]", "overlaps AAL1"),
    ("target outside", lambda d: d["aircraft"][0]["target"].update(x=45), "aircraft[0].target", "outside the sector"),
    ("sensing too small", lambda d: d.update(sensing_range=5), "sensing_range", "2 * max radius"),
    ("negative speed", lambda d: d["aircraft"][0].update(speed=-10), "aircraft[0].speed", "greater than or equal to 0"),
    ("duplicate callsign", lambda d: d["aircraft"][1].update(callsign="AAL1"), "aircraft[1].callsign", "duplicate"),
    ("event unknown callsign", lambda d: d["events"][0].update(callsign="XXX9"), "events[0].callsign", "unknown callsign"),
    ("priority out of range", lambda d: d["aircraft"][0].update(priority=-1), "aircraft[0].priority", "greater than or equal to 0"),
    ("unknown mode", lambda d: d["aircraft"][0].update(mode="hover"), "aircraft[0].mode", "normal"),
    ("class-0 mode with class 1", lambda d: d["aircraft"][0].update(mode="faulty"), "aircraft[0]", "priority must be 0"),
    ("missing target", lambda d: d["aircraft"][0].pop("target"), "aircraft[0]", "target is required"),
    ("wrong type", lambda d: d.update(dt="fast"), "dt", "valid number"),
    ("bad units", lambda d: d.update(units="metric"), "units", "atc"),
    ("missing field", lambda d: d.pop("sector_radius"), "sector_radius", "required"),
]


@pytest.mark.parametrize("label, edit, field, words", CASES, ids=[c[0] for c in CASES])
def test_rejections_name_the_field_and_the_problem(label, edit, field, words):
    error = rejection(variant(edit))
    fields = [p["field"] for p in error.problems]
    assert field in fields, (label, error.problems)
    message = next(p["message"] for p in error.problems if p["field"] == field)
    assert words.lower() in message.lower(), (label, message)
    assert field in str(error)


def test_malformed_yaml_and_non_mapping():
    with pytest.raises(ScenarioError, match="not valid YAML"):
        parse_scenario_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="must be a mapping"):
        parse_scenario_text("- just\n- a list\n")


def test_unknown_scenario_name_lists_the_bundled_ones():
    with pytest.raises(ScenarioError, match="stream_crossing"):
        load_scenario("no_such_scenario")


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_round_trip_through_files(tmp_path, suffix):
    scenario = parse_scenario(BASE)
    path = tmp_path / f"tiny{suffix}"
    dump_scenario(scenario, path)
    if suffix == ".json":
        json.loads(path.read_text())
    else:
        yaml.safe_load(path.read_text())
    again = load_scenario(path)
    assert again == scenario


@pytest.mark.parametrize("constant", ["NaN", "Infinity", "-Infinity"])
def test_json_text_with_non_finite_constants_is_refused_naming_the_field(constant):
    document = json.loads(json.dumps(BASE))
    document["aircraft"][1]["x"] = "@@"
    text = json.dumps(document).replace('"@@"', constant)    # not strict JSON: read as YAML reads it
    with pytest.raises(ScenarioError) as caught:
        parse_scenario_text(text)
    assert "aircraft[1].x" in [p["field"] for p in caught.value.problems], caught.value.problems


def test_json_and_yaml_text_give_the_same_scenario():
    assert parse_scenario_text(json.dumps(BASE)) == parse_scenario_text(yaml.safe_dump(BASE)) == parse_scenario(BASE)


@pytest.mark.parametrize("name", sorted(bundled_scenarios()))
def test_bundled_files_are_valid(name):
    scenario = load_scenario(name)
    assert scenario.name == name


def test_generator_is_seeded_and_valid():
    a, b = random_sector(80, seed=7, sector_radius=80), random_sector(80, seed=7, sector_radius=80)
    assert a == b and len(a.aircraft) == 80
    assert random_sector(80, seed=8, sector_radius=80) != a
    big = uniform_traffic(3000, seed=3)
    assert len(big.aircraft) == 3000            # validation (overlaps, sector) passed
