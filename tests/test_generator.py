"""The seeded traffic generators of nav_core.generator (the safety bench's families): deterministic,
valid, no overlaps at t = 0, and each family's own layout rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from nav_core import generator as g
from nav_core.scenario import Scenario, build_simulation, parse_scenario, resolved_limits

BUILDERS = {
    "faulty": lambda seed: g.faulty_sector(40, seed),
    "emergency": lambda seed: g.emergency_sector(40, seed),
    "dense": lambda seed: g.dense_traffic(200, seed),
    "holding": lambda seed: g.holding_scene(30, seed),
    "holding_aircraft": lambda seed: g.holding_aircraft(30, seed),
    "circle_unitless": lambda seed: g.antipodal_circle(8, seed),
    "circle_atc": lambda seed: g.antipodal_circle(12, seed, units="atc"),
    "crossing": lambda seed: g.crossing_pair(seed),
}


def positions(scenario: Scenario) -> np.ndarray:
    return np.array([[a.x, a.y] for a in scenario.aircraft])


def velocities(scenario: Scenario) -> np.ndarray:
    """Initial velocities in length/s (headings per the scenario's units)."""
    heading = np.radians([a.heading for a in scenario.aircraft])
    speed = np.array([a.speed for a in scenario.aircraft])
    if scenario.units == "atc":
        return np.column_stack([np.sin(heading), np.cos(heading)]) * (speed / 3600.0)[:, None]
    return np.column_stack([np.cos(heading), np.sin(heading)]) * speed[:, None]


def min_gap(scenario: Scenario) -> float:
    """min over pairs of |q_i - q_j| - r_i - r_j."""
    q = positions(scenario)
    r = np.array([a.radius for a in scenario.aircraft])
    pairs = cKDTree(q).query_pairs(4 * r.max() + 1e-9, output_type="ndarray")
    if pairs.size == 0:
        return math.inf
    d = np.hypot(*(q[pairs[:, 0]] - q[pairs[:, 1]]).T)
    return float(np.min(d - r[pairs[:, 0]] - r[pairs[:, 1]]))


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_deterministic_valid_no_overlap(name):
    build = BUILDERS[name]
    a, b = build(3), build(3)
    assert isinstance(a, Scenario) and a == b
    assert build(4) != a                       # circle / crossing: the seed rotates the picture
    again = parse_scenario(a.model_dump(mode="json", exclude_none=True))
    assert again == a                          # the dump validates back to the same scenario
    assert min_gap(a) > 0.0
    sim = build_simulation(a)                  # runnable
    sim.step()


def test_dense_starts_apart_and_clear_for_a_minute():
    for n, seed in ((200, 1), (200, 2), (400, 5)):
        s = g.dense_traffic(n, seed)
        q, v = positions(s), velocities(s)
        r = s.aircraft[0].radius
        assert len(s.aircraft) == n and all(a.on_arrival == "exit" and a.priority == 1 for a in s.aircraft)
        assert all(420.0 <= a.speed <= 480.0 for a in s.aircraft)
        i, j = np.triu_indices(n, 1)
        dp, dv = q[i] - q[j], v[i] - v[j]
        assert np.hypot(*dp.T).min() >= 7.5
        assert g.closest_approach(dp, dv, 60.0).min() >= 2 * r - 1e-9
        # every start lies on its own entry-exit chord, heading along it to the exit fix
        for a in s.aircraft:
            bearing = math.degrees(math.atan2(a.target.x - a.x, a.target.y - a.y)) % 360.0
            assert abs((a.heading - bearing + 180.0) % 360.0 - 180.0) < 1e-9
            assert math.hypot(a.target.x, a.target.y) == pytest.approx(0.9 * s.sector_radius)
    # density kept: the sector radius grows with sqrt(N)
    assert g.dense_traffic(800, 1).sector_radius == pytest.approx(2 * g.dense_traffic(200, 1).sector_radius)
    assert g.dense_traffic(200, 1).duration == 600.0 and g.dense_traffic(1000, 1).duration == 300.0


def test_closest_approach():
    # head-on at 1 unit/s each, 10 apart: meet at t = 5
    dp, dv = np.array([[10.0, 0.0]]), np.array([[-2.0, 0.0]])
    assert g.closest_approach(dp, dv, 60.0)[0] == pytest.approx(0.0)
    assert g.closest_approach(dp, dv, 2.0)[0] == pytest.approx(6.0)
    assert g.closest_approach(dp, -dv, 60.0)[0] == pytest.approx(10.0)       # diverging: now
    assert g.closest_approach(np.array([[3.0, 4.0]]), np.zeros((1, 2)), 60.0)[0] == pytest.approx(5.0)


def test_faulty_crossers():
    counts = set()
    for seed in range(1, 9):
        s = g.faulty_sector(40, seed)
        crossers = [a for a in s.aircraft if a.mode == "faulty"]
        counts.add(len(crossers))
        assert 2 <= len(crossers) <= 4 and len(s.aircraft) == 40 + len(crossers)
        q, v = positions(s), velocities(s)
        for a in crossers:
            index = s.aircraft.index(a)
            assert a.priority == 0 and a.target is None
            assert 400.0 <= a.speed <= 500.0
            assert math.hypot(a.x, a.y) == pytest.approx(s.sector_radius - a.radius - 0.5)   # at the edge
            assert float(v[index] @ -q[index]) > 0.0                                         # flying inward
            others = np.arange(len(s.aircraft)) != index
            dp, dv = q[index] - q[others], v[index] - v[others]
            assert np.hypot(*dp.T).min() >= 3 * a.radius
            assert g.closest_approach(dp, dv, 60.0).min() >= 2 * a.radius
        assert all(a.priority >= 1 and a.mode == "normal" for a in s.aircraft if a.mode != "faulty")
    assert counts <= {2, 3, 4} and len(counts) > 1
    assert len([a for a in g.faulty_sector(40, 1, crossers=4).aircraft if a.mode == "faulty"]) == 4


def test_emergency_events_reference_existing_callsigns():
    sizes = set()
    for seed in range(1, 11):
        s = g.emergency_sector(40, seed)
        callsigns = {a.callsign for a in s.aircraft}
        sizes.add(len(s.events))
        assert 1 <= len(s.events) <= 3
        assert [e.t for e in s.events] == sorted(e.t for e in s.events)
        assert len({e.callsign for e in s.events}) == len(s.events)
        for e in s.events:
            assert e.callsign in callsigns and e.priority == 0 and e.mode == "emergency"
            assert 60.0 <= e.t <= 600.0
            a = next(a for a in s.aircraft if a.callsign == e.callsign)
            assert math.hypot(a.target.x - a.x, a.target.y - a.y) / (a.speed / 3600.0) >= e.t + 60.0  # still flying
    assert len(sizes) > 1


def test_circle_starts_exactly_antipodal():
    for scenario in (g.antipodal_circle(8, 0), g.antipodal_circle(8, 5), g.antipodal_circle(12, 0, units="atc"),
                     g.antipodal_circle(12, 3, units="atc")):
        q = positions(scenario)
        t = np.array([[a.target.x, a.target.y] for a in scenario.aircraft])
        n = len(q)
        assert np.array_equal(q[n // 2:], -q[: n // 2])       # exact, not approximate
        assert np.array_equal(t, -q)
        radius = 40.0 if scenario.units == "atc" else 10.0
        assert np.allclose(np.hypot(*q.T), radius)
        assert all(a.priority == 1 for a in scenario.aircraft)
        # everyone heads for the centre
        v = velocities(scenario)
        cos = np.einsum("ij,ij->i", v, -q) / (np.hypot(*v.T) * np.hypot(*q.T))
        assert np.allclose(cos, 1.0)
    unitless = g.antipodal_circle(8)
    assert unitless.units == "unitless" and unitless.profile == "unicycle" and unitless.sector_radius == 20.0
    assert unitless.sensing_range == 3.0 and unitless.aircraft[0].radius == 0.5
    atc = g.antipodal_circle(12, units="atc")
    assert atc.sector_radius == 60.0 and atc.aircraft[0].radius == 2.5
    assert g.antipodal_circle(8, 0).aircraft[0].x == 10.0 and g.antipodal_circle(8, 0).aircraft[0].y == 0.0
    with pytest.raises(ValueError):
        g.antipodal_circle(7)


def test_crossing_pair_meets_at_right_angles_at_the_same_time():
    for seed in (0, 7):
        s = g.crossing_pair(seed)
        q, v = positions(s), velocities(s)
        assert [a.priority for a in s.aircraft] == [1, 1]
        assert abs(float(v[0] @ v[1])) < 1e-12 * float(np.hypot(*v[0]) * np.hypot(*v[1]))    # 90 deg
        # both lines pass through the origin, reached after the same time
        times = [float(-(q[k] @ v[k]) / (v[k] @ v[k])) for k in range(2)]
        assert times[0] == pytest.approx(times[1], rel=1e-12)
        for k in range(2):
            assert np.allclose(q[k] + v[k] * times[k], 0.0, atol=1e-9)
    s = g.crossing_pair(0)
    assert (s.aircraft[0].x, s.aircraft[0].y, s.aircraft[1].x, s.aircraft[1].y) == (-50.0, 0.0, 0.0, -50.0)


def test_holding_scenes():
    s = g.holding_scene(30, 2)
    assert s.units == "unitless" and s.profile == "unicycle" and s.dt == 0.05 and s.duration == 100.0
    assert (s.sector_radius, s.sensing_range) == (20.0, 3.0)
    assert all(a.on_arrival == "hold" and a.radius == 0.5 and a.speed == 1.0 and a.arrival_radius == 1.0
               for a in s.aircraft)
    assert {a.priority for a in s.aircraft} == {1, 2, 3}
    targets = np.array([[a.target.x, a.target.y] for a in s.aircraft])
    assert cKDTree(targets).query_pairs(1.5 - 1e-9) == set()          # holders 3 r apart: never overlapping
    assert np.hypot(*(targets - positions(s)).T).min() >= 5.0
    a = g.holding_aircraft(30, 2)
    assert a.units == "atc" and a.profile == "aircraft" and a.sector_radius == 100.0
    assert all(x.on_arrival == "hold" for x in a.aircraft)


def test_with_envelope():
    base = g.random_sector(20, 1)
    default = g.with_envelope(base, "default")
    assert all(getattr(default.limits, key) is None for key in g.RATE_FIELDS)
    assert default.limits.speed_min == base.limits.speed_min and default.limits.speed_max == base.limits.speed_max
    assert resolved_limits(default)["acceleration_max"] == 1.0
    tight = g.with_envelope(base, "tight", law="paper")
    assert (tight.limits.turn_rate_max, tight.limits.acceleration_max, tight.limits.deceleration_max) == (1.5, 0.5, 0.5)
    assert tight.controller.law == "paper" and tight.aircraft == base.aircraft
    legacy = g.with_envelope(base, "legacy")
    assert legacy.limits.acceleration_max == "unlimited" and legacy.limits.bank_angle_max == "unlimited"
    assert legacy.limits.roll_time == 0.0 and legacy.limits.turn_rate_max == 3.0
    unitless = g.holding_scene(10, 1)
    assert g.with_envelope(unitless, "tight").limits == unitless.limits    # unitless: limits kept
    with pytest.raises(ValueError):
        g.with_envelope(base, "nonsense")


def test_matched_traffic_layout():
    for n, seed in ((50, 1), (200, 3)):
        s = g.matched_traffic(n, seed)
        assert s == g.matched_traffic(n, seed) and s != g.matched_traffic(n, seed + 1)
        assert s.sector_radius == pytest.approx(60.0 * math.sqrt(n / 50))
        q, v = positions(s), velocities(s)
        assert len(s.aircraft) == n
        assert all(a.on_arrival == "exit" and a.arrival_radius == 5.0 and a.radius == 2.5 and a.priority == 1
                   for a in s.aircraft)
        assert all(250.0 <= a.speed <= 450.0 for a in s.aircraft)
        fixes = np.array([[a.target.x, a.target.y] for a in s.aircraft])
        assert np.allclose(np.hypot(*fixes.T), s.sector_radius - 5.0)       # exit fixes on the ring R - 5 nm
        i, j = np.triu_indices(n, 1)
        dp, dv = q[i] - q[j], v[i] - v[j]
        assert np.hypot(*dp.T).min() >= 7.5
        assert g.closest_approach(dp, dv, 60.0).min() >= 5.0 - 1e-9        # no LoS within 60 s flying straight
        bearing = np.degrees(np.arctan2(fixes[:, 0] - q[:, 0], fixes[:, 1] - q[:, 1])) % 360.0
        heading = np.array([a.heading for a in s.aircraft])
        assert np.abs((heading - bearing + 180.0) % 360.0 - 180.0).max() < 1e-9   # along its chord
    assert g.matched_traffic(20, 1, sector_radius=50.0).sector_radius == 50.0


def test_with_classes_deals_exact_shares_to_controlled_aircraft():
    base = g.faulty_sector(40, 2, crossers=3)
    mixed = g.with_classes(base, {1: 0.5, 2: 0.3, 3: 0.2}, seed=7)
    controlled = [a.priority for a in mixed.aircraft if a.mode == "normal"]
    assert sorted(controlled).count(1) == 20 and controlled.count(2) == 12 and controlled.count(3) == 8
    assert [a.priority for a in mixed.aircraft if a.mode != "normal"] == [0, 0, 0]
    assert mixed == g.with_classes(base, {1: 0.5, 2: 0.3, 3: 0.2}, seed=7)
    assert [(a.x, a.y) for a in mixed.aircraft] == [(a.x, a.y) for a in base.aircraft]
    with pytest.raises(ValueError):
        g.with_classes(base, {0: 1.0}, seed=1)
