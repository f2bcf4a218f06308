"""Immutable, read-only pictures of the simulation, one per step or applied command.

Owns :class:`Snapshot` (the only thing readers — REST handlers, the websocket stream, the 3D viewer —
ever look at) and :func:`build_snapshot`, which copies the rows currently in the world (status
active or holding) out of a live :class:`~nav_core.engine.Simulation` into fresh numpy arrays that
are flagged read-only.  Also owns the run metrics (:func:`run_metrics`), because they are computed
from the same arrays at the same instant.

Units: positions, radii, targets and distances in the scenario's length unit; headings both as
internal radians (CCW from +x, ``heading_rad``) and display degrees (``heading``); speeds in display
units; times in seconds.
"""

from __future__ import annotations

import time as wallclock
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from nav_core import metrics as nav_metrics
from nav_core.engine import Simulation, time_bound
from nav_core.params import NFParams
from nav_core.scenario import Units
from nav_core.state import MODE_NAMES, STATUS_NAMES, Mode, Status, controlled, in_world

MODE_NAME_TABLE = np.array([MODE_NAMES[m] for m in sorted(MODE_NAMES)], dtype=object)
STATUS_NAME_TABLE = np.array([STATUS_NAMES[s] for s in sorted(STATUS_NAMES)], dtype=object)


class RowIndex:
    """callsign -> row for one set of world rows; shared by every snapshot taken while the set of
    rows in the world did not change (most of them).  With the world's own callsign index
    (World.rows_by_callsign, read-only and handed on from step to step) a lookup is a binary search
    in world_rows; without it, a dict is built on first use (0.04 s at 100k aircraft, once per new
    set of rows, i.e. at every step where an aircraft arrived or entered)."""

    def __init__(self, world_rows: np.ndarray, callsign: np.ndarray,
                 world_index: dict[str, list[int]] | None = None):
        self.world_rows = world_rows
        self.callsign = callsign
        self._world_index = world_index
        self._rows: dict[str, int] | None = None

    def get(self, callsign: str) -> int | None:
        if self._world_index is not None:
            for world_row in self._world_index.get(callsign, ()):
                row = int(np.searchsorted(self.world_rows, world_row))
                if row < self.world_rows.size and self.world_rows[row] == world_row:
                    return row
            return None
        rows = self._rows
        if rows is None:
            rows = self._rows = {str(name): index for index, name in enumerate(self.callsign.tolist())}
        return rows.get(callsign)


@dataclass(frozen=True, eq=False)
class Snapshot:
    """The world at one step boundary.  Rows = entities in the world; arrays are read-only.

    ``sim_speed`` is the run rate (real-time factor; None = as fast as possible); ``speed`` is the
    per-aircraft speed array.  ``threat_owner`` / ``threat_other`` index rows of this snapshot: the
    close threat pairs of the last step (the owner is a controlled aircraft that yields to other).
    """

    version: int
    step: int
    time: float
    running: bool
    sim_speed: float | None
    dt: float
    units: str
    scenario: str
    sector_radius: float
    sensing_radius: float
    length_unit: str
    speed_unit: str
    callsign: np.ndarray
    position: np.ndarray
    heading_rad: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    desired_speed: np.ndarray
    priority: np.ndarray
    mode: np.ndarray
    status: np.ndarray
    radius: np.ndarray
    target: np.ndarray
    phi: np.ndarray
    in_los: np.ndarray
    limited_steps: np.ndarray
    bound: np.ndarray
    time_left: np.ndarray
    distance_to_go: np.ndarray
    max_deviation: np.ndarray
    path_length: np.ndarray       # length flown since spawn
    progress: np.ndarray          # mean closure rate toward the fix / u_d (NaN before any controlled flight)
    stretch: np.ndarray           # flown / direct length at arrival (NaN until arrived)
    unable: np.ndarray            # its safety filter found no conflict-free command at the last step (envelope law)
    stall_count: np.ndarray       # times it was found stalled (no progress toward its fix over the stall window)
    threat_owner: np.ndarray
    threat_other: np.ndarray
    metrics: dict[str, Any]
    counts: dict[str, dict[str, int]]
    params: NFParams
    error: str | None
    created: float
    index: RowIndex
    figures: nav_metrics.FlightFigures | None = field(default=None, repr=False)   # of every world row
    pairs: "PairIndex | None" = field(default=None, repr=False)   # threat_owner / threat_other grouped

    @property
    def size(self) -> int:
        return int(self.callsign.shape[0])

    def row(self, callsign: str) -> int | None:
        """Row of a callsign in this snapshot, or None if it is not in the world."""
        return self.index.get(callsign)

    @cached_property
    def flying(self) -> int:
        """Aircraft active in normal or emergency mode, still flying to a fix (none: the run is
        complete); counted once per snapshot, not at every GET /api/simulation."""
        return int(np.count_nonzero((self.status == "active") & ((self.mode == "normal") | (self.mode == "emergency"))))

    def threats_of(self, row: int) -> list[str]:
        """Callsigns in the close threat set of the aircraft at ``row`` (those it yields to)."""
        if self.pairs is not None:
            return self.callsign[self.pairs.partners(row, by_owner=True)].tolist()
        return self.callsign[self.threat_other[self.threat_owner == row]].tolist()

    def yielding_to(self, row: int) -> list[str]:
        """Callsigns of the aircraft that have ``row`` in their close threat set (yield to it)."""
        if self.pairs is not None:
            return self.callsign[self.pairs.partners(row, by_owner=False)].tolist()
        return self.callsign[self.threat_owner[self.threat_other == row]].tolist()

    def threat_lists(self, rows: np.ndarray) -> tuple[list[list[str]], list[list[str]]]:
        """(threats, yielding) of each of ``rows``, in the order given: grouped once over the pairs of
        those rows only, so a page of aircraft costs its own pairs (at 100k aircraft grouping every
        row took 0.8 s for a page of 1000)."""
        return _group(self.threat_owner, self.threat_other, self.callsign, rows), \
            _group(self.threat_other, self.threat_owner, self.callsign, rows)


class PairIndex:
    """A snapshot's threat pairs grouped by owner and by other (a stable sort of each, made on first
    use), so one aircraft's threats are a binary search, not a pass over every pair (1 ms per
    aircraft detail at 100k aircraft).  Shared by the snapshots a command patches (same pairs)."""

    def __init__(self, owner: np.ndarray, other: np.ndarray):
        self._owner, self._other = owner, other
        self._sorted: dict[bool, tuple[np.ndarray, np.ndarray]] = {}

    def partners(self, row: int, by_owner: bool) -> np.ndarray:
        """The other ends of ``row``'s pairs as owner (``by_owner``) or as other, in pair order."""
        found = self._sorted.get(by_owner)
        if found is None:
            key = self._owner if by_owner else self._other
            order = np.argsort(key, kind="stable")
            found = self._sorted[by_owner] = (key[order], order)
        keys, order = found
        lo, hi = np.searchsorted(keys, row, side="left"), np.searchsorted(keys, row, side="right")
        return (self._other if by_owner else self._owner)[order[lo:hi]]


def _group(key: np.ndarray, value: np.ndarray, names: np.ndarray, rows: np.ndarray) -> list[list[str]]:
    """names[value] of the pairs whose key is each of ``rows``, a list per row (pair order kept)."""
    wanted = np.zeros(names.shape[0], dtype=bool)
    wanted[rows] = True
    pick = np.flatnonzero(wanted[key])
    keys = key[pick]
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    labels = names[value[pick[order]]].tolist()
    lo = np.searchsorted(keys, rows, side="left").tolist()
    hi = np.searchsorted(keys, rows, side="right").tolist()
    return [labels[a:b] for a, b in zip(lo, hi)]


def _frozen(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def run_metrics(sim: Simulation, units: Units | None = None,
                figures: nav_metrics.FlightFigures | None = None) -> dict[str, Any]:
    """GET /api/simulation's metrics: nav_core's run metrics (see nav_core.metrics.run_metrics for
    every key), speed changes in the scenario's display units, ``limited_steps`` named
    ``limited_steps_total``.  ``still_flying``: controlled aircraft active, not arrived;
    ``stalled``: aircraft found stalled at least once; ``stuck`` = ``still_flying`` (deprecated
    alias, kept for old clients; it used to mean an aircraft nearly stopped short of its target)."""
    m = nav_metrics.run_metrics(sim, units, figures)
    m["limited_steps_total"] = m.pop("limited_steps")
    return m


COUNTED = {"by_status": "status", "by_class": "priority", "by_mode": "mode"}   # counts group -> row field


def _ordered_counts(by_status: dict[str, int], by_class: dict[str, int],
                    by_mode: dict[str, int]) -> dict[str, dict[str, int]]:
    """The counts in their published form: every status in table order, the classes and modes
    present (count > 0), classes ascending, modes in table order."""
    return {
        "by_status": {str(name): int(by_status.get(str(name), 0)) for name in STATUS_NAME_TABLE},
        "by_class": {key: int(by_class[key]) for key in sorted(by_class, key=int) if by_class[key] > 0},
        "by_mode": {str(name): int(by_mode[str(name)]) for name in MODE_NAME_TABLE if by_mode.get(str(name), 0) > 0},
    }


def _patched_counts(previous: dict[str, dict[str, int]], before: dict[str, np.ndarray],
                    after: dict[str, np.ndarray]) -> dict[str, dict[str, int]]:
    """``previous`` counts with the changed rows' values ``before`` taken out and ``after`` put in
    (COUNTED fields of those rows): what ``_counts`` gives afresh, without a pass over every row."""
    groups = {}
    for group, name in COUNTED.items():
        tally = dict(previous[group])
        for value in before[name].tolist():
            tally[str(value)] = tally.get(str(value), 0) - 1
        for value in after[name].tolist():
            tally[str(value)] = tally.get(str(value), 0) + 1
        groups[group] = tally
    return _ordered_counts(**groups)


def _counts(world_status: np.ndarray, priority: np.ndarray, mode_code: np.ndarray) -> dict[str, dict[str, int]]:
    """Counts by status over every row ever in the world; by class and by mode over those in it."""
    by_status = np.bincount(world_status.astype(np.int64), minlength=len(STATUS_NAME_TABLE))
    by_class = np.bincount(priority, minlength=1) if priority.size else np.zeros(0, dtype=np.int64)
    by_mode = np.bincount(mode_code, minlength=len(MODE_NAME_TABLE))
    return _ordered_counts({str(STATUS_NAME_TABLE[i]): int(by_status[i]) for i in range(len(STATUS_NAME_TABLE))},
                           {str(int(c)): int(by_class[c]) for c in np.flatnonzero(by_class)},
                           {str(MODE_NAME_TABLE[m]): int(by_mode[m]) for m in np.flatnonzero(by_mode)})


# the per-row arrays of a snapshot, as _row_arrays computes them for any set of world rows
ROW_FIELDS = ("position", "heading_rad", "heading", "speed", "desired_speed", "priority", "mode", "status",
              "radius", "target", "phi", "limited_steps", "bound", "time_left", "distance_to_go",
              "max_deviation", "path_length", "progress", "stretch", "unable", "stall_count")


def _row_arrays(sim: Simulation, rows: np.ndarray, units: Units, figures: nav_metrics.FlightFigures,
                everyone: bool = False) -> dict[str, np.ndarray]:
    """Every ROW_FIELDS array of the world rows ``rows`` (``figures``: of those rows, in that order;
    ``everyone``: rows is every row of the world, in order, so plain copies do)."""
    world = sim.world

    def pick(array: np.ndarray) -> np.ndarray:
        """The rows, as a new array (a plain copy when every row is in it)."""
        return array.copy() if everyone else array[rows]

    mode_code = pick(world.mode).astype(np.int64)
    priority = pick(world.priority).astype(np.int64)
    is_controlled = controlled(world)[rows]
    class_zero = priority == 0
    still = (mode_code == Mode.OBSTACLE) | (mode_code == Mode.MOVING_OBSTACLE)
    position = pick(world.position)
    target = pick(world.target)
    bound = time_bound(pick(world.desired_speed), sim.config.params.eps)     # sim.bound of the rows only
    bound = np.where(still, np.nan, bound)
    elapsed = world.time - pick(world.spawn_time)
    holding = pick(world.status) == Status.HOLDING
    used = np.where(holding & np.isfinite(pick(world.arrival_time)), pick(world.arrival_time), elapsed)
    heading_rad = pick(world.heading)
    return {
        "position": position, "heading_rad": heading_rad,
        "heading": np.asarray(units.heading_out(heading_rad), dtype=float),
        "speed": np.asarray(units.speed_out(pick(world.speed)), dtype=float),
        "desired_speed": np.asarray(units.speed_out(pick(world.desired_speed)), dtype=float),
        "priority": priority, "mode": MODE_NAME_TABLE[mode_code],
        "status": STATUS_NAME_TABLE[pick(world.status).astype(np.int64)],
        "radius": pick(world.radius), "target": target,
        "phi": np.where(is_controlled, pick(world.phi), np.nan),
        "limited_steps": pick(world.limited_steps).astype(np.int64),
        "bound": bound, "time_left": np.where(class_zero, np.nan, bound - used),
        "distance_to_go": np.hypot(position[:, 0] - target[:, 0], position[:, 1] - target[:, 1]),
        "max_deviation": pick(world.max_deviation), "path_length": pick(world.path_length),
        "progress": figures.progress.copy(), "stretch": figures.stretch.copy(),
        "unable": pick(world.unable) & is_controlled, "stall_count": pick(world.stall_count).astype(np.int64),
    }


def build_snapshot(sim: Simulation, *, version: int, running: bool, sim_speed: float | None, scenario: str,
                   units: Units, error: str | None, previous: Snapshot | None = None) -> Snapshot:
    """Copy the rows in the world out of ``sim`` into a new read-only Snapshot.

    ``previous``: the last snapshot of the same simulation; its callsign index is reused when the
    rows in the world are the same.
    """
    world, params = sim.world, sim.config.params
    rows = np.flatnonzero(in_world(world))
    everyone = rows.size == world.size
    if previous is not None and np.array_equal(previous.index.world_rows, rows):
        index = previous.index
    else:
        index = RowIndex(_frozen(rows), _frozen(world.callsign[rows]), world.rows_by_callsign())
    row_of = np.full(world.size, -1, dtype=np.int64)
    row_of[rows] = np.arange(rows.size)

    in_los = np.zeros(rows.size, dtype=bool)
    if sim.los_pairs:
        pair_rows = row_of[np.array(sorted(sim.los_pairs), dtype=np.int64).ravel()]
        in_los[pair_rows[pair_rows >= 0]] = True

    pairs = sim.last_threat_pairs
    if pairs is not None and pairs.size and everyone:
        threat_owner, threat_other = pairs.owner.copy(), pairs.other.copy()
    elif pairs is not None and pairs.size:
        owner, other = row_of[pairs.owner], row_of[pairs.other]
        keep = (owner >= 0) & (other >= 0)
        threat_owner, threat_other = owner[keep], other[keep]
    else:
        threat_owner = threat_other = np.zeros(0, dtype=np.int64)

    owner_rows = np.ascontiguousarray(threat_owner, dtype=np.int64)
    other_rows = np.ascontiguousarray(threat_other, dtype=np.int64)
    figures = nav_metrics.flight_figures(sim)
    in_world_figures = figures if everyone else nav_metrics.flight_figures(sim, rows)
    arrays = {name: _frozen(value) for name, value in
              _row_arrays(sim, rows, units, in_world_figures, everyone).items()}
    return Snapshot(
        version=version, step=int(world.step_index), time=float(world.time), running=running,
        sim_speed=sim_speed, dt=float(sim.config.dt), units=units.system, scenario=scenario,
        sector_radius=float(params.workspace_radius), sensing_radius=float(params.sensing_radius),
        length_unit=units.length_name, speed_unit=units.speed_name,
        callsign=index.callsign,
        in_los=_frozen(in_los),
        threat_owner=_frozen(owner_rows),
        threat_other=_frozen(other_rows),
        pairs=PairIndex(owner_rows, other_rows),
        metrics=run_metrics(sim, units, figures),
        counts=_counts(world.status, arrays["priority"], world.mode[rows].astype(np.int64)),
        params=params,
        error=error,
        created=wallclock.monotonic(),
        index=index,
        figures=figures,
        **arrays,
    )


def patch_snapshot(previous: Snapshot, sim: Simulation, changed: np.ndarray, *, version: int, running: bool,
                   sim_speed: float | None, error: str | None, units: Units) -> Snapshot | None:
    """``previous`` with the world rows ``changed`` (an operator's change to those aircraft, nothing
    else) read again: what ``build_snapshot`` would give, for a fraction of its cost at large N.

    Every per-row array whose values at those rows did not change is shared with ``previous`` (they
    are read-only); the others are copied and updated; the counts and run metrics are recomputed.
    None when it does not apply (another step, other rows in the world, no figures to patch): then
    build the snapshot afresh."""
    world = sim.world
    if previous.figures is None or previous.step != int(world.step_index) or previous.time != float(world.time):
        return None
    rows = previous.index.world_rows
    changed = np.unique(np.asarray(changed, dtype=np.int64))
    inside = in_world(world)
    if previous.figures.arrived.size != world.size or rows.size != int(np.count_nonzero(inside)) \
            or not np.all(inside[rows]):
        return None
    positions = np.searchsorted(rows, changed)
    if np.any(positions >= rows.size) or np.any(rows[np.minimum(positions, rows.size - 1)] != changed):
        return None                         # a changed row is not in the world
    fresh = nav_metrics.flight_figures(sim, changed)
    figures = replace(previous.figures, **{name: _updated(getattr(previous.figures, name), changed, value)
                                           for name, value in vars(fresh).items()})
    values = _row_arrays(sim, changed, units, fresh)
    counts = _patched_counts(previous.counts, {name: getattr(previous, name)[positions] for name in COUNTED.values()},
                             {name: values[name] for name in COUNTED.values()})
    arrays = {name: _updated(getattr(previous, name), positions, value) for name, value in values.items()}
    return replace(previous, version=version, running=running, sim_speed=sim_speed, error=error,
                   metrics=run_metrics(sim, units, figures), counts=counts,
                   created=wallclock.monotonic(), figures=figures, **arrays)


def _updated(array: np.ndarray, at: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``array`` itself when ``array[at]`` already holds ``values``, else a read-only copy that does."""
    current = array[at]
    same = np.array_equal(current, values, equal_nan=True) if current.dtype.kind in "fc" else \
        np.array_equal(current, values)
    if same:
        return array
    copy = array.copy()
    copy[at] = values
    return _frozen(copy)
