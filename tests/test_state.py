"""World.index_of: the row of a callsign still in the world, by an index built once per World."""

from __future__ import annotations

import numpy as np
import pytest

from nav_core.state import Status, World, concat, make_rows


def rows(names: list[str]) -> World:
    n = len(names)
    return make_rows(n, callsign=np.array(names, dtype=object), position=np.zeros((n, 2)), heading=0.0, radius=0.5,
                     priority=1, mode=0, target=np.ones((n, 2)), desired_speed=1.0, arrival_radius=0.5)


def reference_index(world: World, callsign: str) -> int:
    hits = np.flatnonzero((world.callsign == callsign) & (world.status <= Status.HOLDING))
    if hits.size == 0:
        raise KeyError(callsign)
    return int(hits[0])


def test_index_of_follows_status_reuse_and_appended_rows() -> None:
    world = rows(["A", "B", "C"])
    assert [world.index_of(c) for c in "ABC"] == [0, 1, 2]
    with pytest.raises(KeyError):
        world.index_of("D")
    world.status[1] = Status.EXITED                       # B left: no longer in the world
    with pytest.raises(KeyError):
        world.index_of("B")
    world = concat(world, rows(["B", "D"]))               # B comes back under the same callsign
    assert world.index_of("B") == 3 and world.index_of("D") == 4
    world.status[0] = Status.HOLDING                      # holding is still in the world
    assert world.index_of("A") == 0
    world.callsign = np.array(["X", "B", "C", "B", "D"], dtype=object)   # an array replaced: re-indexed
    assert world.index_of("X") == 0
    with pytest.raises(KeyError):
        world.index_of("A")


def test_index_of_agrees_with_a_scan_on_random_worlds() -> None:
    rng = np.random.default_rng(5)
    names = [f"C{k}" for k in rng.integers(0, 40, size=200)]   # many reused callsigns
    world = rows(names)
    world.status[:] = rng.choice([Status.ACTIVE, Status.HOLDING, Status.EXITED], size=200)
    for name in {f"C{k}" for k in range(45)}:
        try:
            expected = reference_index(world, name)
        except KeyError:
            with pytest.raises(KeyError):
                world.index_of(name)
        else:
            assert world.index_of(name) == expected


def test_a_copy_keeps_the_index_and_a_pickle_drops_it() -> None:
    import pickle

    world = rows(["A", "B", "C"])
    assert world.index_of("C") == 2
    twin = world.copy()
    assert "_rows_by_callsign" in twin.__dict__            # handed on: the copy does not index again
    twin.status[2] = Status.EXITED                        # statuses are the copy's own
    with pytest.raises(KeyError):
        twin.index_of("C")
    assert world.index_of("C") == 2
    twin.callsign = np.array(["C", "B", "A"], dtype=object)   # replaced on the copy: re-indexed there only
    assert twin.index_of("C") == 0 and world.index_of("A") == 0 and world.index_of("C") == 2
    restored = pickle.loads(pickle.dumps(world))
    assert "_rows_by_callsign" not in restored.__dict__      # not in checkpoints or the step process's frames
    restored.share_index(world)                             # the same callsigns: the index is taken back
    assert restored.rows_by_callsign() is world.rows_by_callsign() and restored.index_of("B") == 1
    other = rows(["A", "X", "C"])
    other.share_index(world)                                # other callsigns: not taken
    assert "_rows_by_callsign" not in other.__dict__ and other.index_of("X") == 1
    assert "_rows_by_callsign" not in rows(["A"]).copy().__dict__   # nothing to hand on before a lookup


def test_concat_extends_the_index_without_touching_the_old_one() -> None:
    world = rows(["A", "B"])
    assert world.index_of("B") == 1
    world.status[1] = Status.EXITED
    joined = concat(world, rows(["B", "C"]))
    assert "_rows_by_callsign" in joined.__dict__            # extended, not rebuilt
    assert joined.rows_by_callsign() == {"A": [0], "B": [1, 2], "C": [3]}
    assert joined.index_of("B") == 2 and joined.index_of("C") == 3
    assert world.rows_by_callsign() == {"A": [0], "B": [1]}    # the old world's own index is unchanged
    with pytest.raises(KeyError):
        world.index_of("C")
    fresh = concat(rows(["A"]), rows(["A"]))                # nothing to extend: indexed on first use
    assert "_rows_by_callsign" not in fresh.__dict__ and fresh.index_of("A") == 0
