"""The snapshot an operator's change publishes: patched at the changed rows, equal to a rebuild."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nav_core.scenario import Units, build_simulation, load_scenario
from nav_core.state import Mode, in_world
from server.snapshot import ROW_FIELDS, PairIndex, build_snapshot, patch_snapshot

SCENARIOS = ("sector_random_50", "stream_crossing", "three_obstacles")
MODES = (None, Mode.NORMAL, Mode.EMERGENCY, Mode.FAULTY, Mode.OBSTACLE)


def world_after(name: str, steps: int):
    scenario = load_scenario(name)
    sim = build_simulation(scenario)
    for _ in range(steps):
        sim.step()
    return sim, Units(scenario.units)


def snapshot_of(sim, units, version, previous=None):
    return build_snapshot(sim, version=version, running=True, sim_speed=1.0, scenario="s", units=units,
                          error=None, previous=previous)


def same(a, b) -> None:
    for name in ROW_FIELDS + ("callsign", "in_los", "threat_owner", "threat_other"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.dtype == y.dtype, name
        assert np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"), name
        assert not x.flags.writeable, name
    assert a.counts == b.counts
    assert a.metrics.keys() == b.metrics.keys()
    for key, value in a.metrics.items():
        other = b.metrics[key]
        if isinstance(value, float) and math.isnan(value):
            assert isinstance(other, float) and math.isnan(other), key
        else:
            assert value == other, key


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(SCENARIOS), steps=st.integers(0, 60),
       changes=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 4), st.sampled_from(MODES),
                                  st.booleans(), st.floats(0.3, 1.5)), min_size=1, max_size=4))
def test_a_patched_snapshot_equals_a_rebuilt_one(name, steps, changes) -> None:
    sim, units = world_after(name, steps)
    previous = snapshot_of(sim, units, 1)
    rows = np.flatnonzero(in_world(sim.world))
    touched = []
    for pick, priority, mode, retarget, speed_factor in changes:
        row = int(rows[pick % rows.size])
        callsign = str(sim.world.callsign[row])
        if mode in (Mode.FAULTY, Mode.OBSTACLE, Mode.EMERGENCY):
            priority = 0
        elif priority == 0 and mode is None:
            mode = Mode.EMERGENCY
        elif priority == 0:
            priority = 1
        sim.set_class(callsign, priority, mode)
        if retarget:
            x, y = sim.world.position[row] * 0.5
            sim.retarget(callsign, float(x), float(y))
        sim.set_desired_speed(callsign, float(sim.world.desired_speed[row] * speed_factor))
        touched.append(row)
    patched = patch_snapshot(previous, sim, np.array(touched), version=2, running=True, sim_speed=1.0,
                             error=None, units=units)
    assert patched is not None
    same(patched, snapshot_of(sim, units, 2, previous))
    untouched = [n for n in ("position", "heading", "path_length") if getattr(patched, n) is getattr(previous, n)]
    assert untouched == ["position", "heading", "path_length"]      # what a change cannot touch is shared


def test_a_patch_does_not_apply_across_a_step_or_a_change_of_rows() -> None:
    sim, units = world_after("sector_random_50", 5)
    previous = snapshot_of(sim, units, 1)
    sim.step()
    assert patch_snapshot(previous, sim, np.array([0]), version=2, running=True, sim_speed=1.0, error=None,
                          units=units) is None
    previous = snapshot_of(sim, units, 2)
    sim.remove(str(sim.world.callsign[3]))
    assert patch_snapshot(previous, sim, np.array([0]), version=3, running=True, sim_speed=1.0, error=None,
                          units=units) is None


@settings(max_examples=200, deadline=None)
@given(pairs=st.lists(st.tuples(st.integers(0, 12), st.integers(0, 12)), max_size=60), row=st.integers(0, 13))
def test_the_pair_index_lists_a_rows_partners_as_a_pass_over_every_pair_does(pairs, row) -> None:
    """An aircraft's threats and the aircraft yielding to it, by binary search in the sorted pairs:
    the same callsigns in the same (pair) order as the mask over every pair."""
    owner = np.array([a for a, _ in pairs], dtype=np.int64)
    other = np.array([b for _, b in pairs], dtype=np.int64)
    index = PairIndex(owner, other)
    assert index.partners(row, by_owner=True).tolist() == other[owner == row].tolist()
    assert index.partners(row, by_owner=False).tolist() == owner[other == row].tolist()
    assert index.partners(row, by_owner=True).tolist() == other[owner == row].tolist()    # from the cache


def test_a_snapshots_threat_lists_come_from_its_pair_index() -> None:
    sim, units = world_after("sector_random_50", 120)
    snapshot = snapshot_of(sim, units, 1)
    assert snapshot.pairs is not None and snapshot.threat_owner.size > 0
    owner, other, names = snapshot.threat_owner, snapshot.threat_other, snapshot.callsign
    for row in range(snapshot.size):
        assert snapshot.threats_of(row) == names[other[owner == row]].tolist()
        assert snapshot.yielding_to(row) == names[owner[other == row]].tolist()
