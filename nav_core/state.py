"""The simulated world as a struct of arrays: one numpy array per quantity, one row per entity.

Owns: the row layout (:class:`World`), the integer codes for modes, profiles and statuses, and the
pure helpers that make, join and select rows and resolve an operator's (class, mode) change.  Rows
are never reordered during a run (an exited aircraft keeps its row with status EXITED), so indices
stay valid between steps.

Internal units: lengths in the scenario's length unit, time in seconds, speeds in length/s,
headings and turn rates in radians (counter-clockwise from +x).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any

import numpy as np


class Mode(IntEnum):
    NORMAL = 0            # class >= 1, steered by the NF law
    FAULTY = 1            # class 0: keeps its last speed and turn rate, cannot steer
    EMERGENCY = 2         # class 0: flies direct to its target at its own speed, ignoring everyone
    OBSTACLE = 3          # class 0: static
    MOVING_OBSTACLE = 4   # class 0: constant velocity


class Profile(IntEnum):
    UNICYCLE = 0          # the paper's law exactly: bidirectional, sgn(p_i) heading rule
    AIRCRAFT = 1          # forward flight in [u_min, u_max], |w| <= w_max


class Status(IntEnum):
    ACTIVE = 0            # flying (or standing, for obstacles)
    HOLDING = 1           # arrived, on_arrival: hold (stays in the world, still sensed)
    EXITED = 2            # arrived, on_arrival: exit (handed off, out of the world)
    REMOVED = 3           # deleted by an operator, or left the sector (uncontrolled)


STALL_MARKS = 6      # a stall window is tested every stall_window / STALL_MARKS s (World.progress_marks)
MODE_NAMES = {m: m.name.lower() for m in Mode}
PROFILE_NAMES = {p: p.name.lower() for p in Profile}
STATUS_NAMES = {Status.ACTIVE: "active", Status.HOLDING: "holding", Status.EXITED: "exited",
                Status.REMOVED: "removed"}


@dataclass
class World:
    """All entities as parallel arrays (length N), plus the clock."""

    callsign: np.ndarray        # (N,) object (str)
    position: np.ndarray        # (N,2) q_i
    heading: np.ndarray         # (N,) phi_i
    speed: np.ndarray           # (N,) u_i applied at the last step (signed for the unicycle)
    turn_rate: np.ndarray       # (N,) w_i applied at the last step
    radius: np.ndarray          # (N,) r_i
    priority: np.ndarray        # (N,) c_i, int64 >= 0
    mode: np.ndarray            # (N,) Mode
    profile: np.ndarray         # (N,) Profile
    status: np.ndarray          # (N,) Status
    target: np.ndarray          # (N,2) q_di
    target_heading: np.ndarray  # (N,) phi_di
    desired_speed: np.ndarray   # (N,) u_di
    arrival_radius: np.ndarray  # (N,) d_i
    exit_on_arrival: np.ndarray  # (N,) bool
    start_position: np.ndarray  # (N,2) where it entered (for the deviation metric)
    spawn_time: np.ndarray      # (N,) s
    arrival_time: np.ndarray    # (N,) s since spawn, NaN until arrived
    phi: np.ndarray             # (N,) Phi_i at the last step (NaN for class 0)
    limited_steps: np.ndarray   # (N,) steps in which a speed or turn limit bound
    speed_capped_steps: np.ndarray  # (N,) steps in which the speed limit bound
    turn_capped_steps: np.ndarray   # (N,) steps in which the turn-rate limit bound
    max_speed_demand: np.ndarray  # (N,) largest |u_law| / u_d seen
    min_clearance: np.ndarray   # (N,) min over sensed pairs of |q_i - q_j| - r_i - r_j
    max_deviation: np.ndarray   # (N,) max distance from the straight start-target segment
    # per-aircraft flight envelope (aircraft profile); NaN = the scenario's MotionLimits
    envelope_speed_min: np.ndarray   # (N,) length/s
    envelope_speed_max: np.ndarray   # (N,) length/s
    envelope_accel: np.ndarray       # (N,) length/s^2, speed increase
    envelope_decel: np.ndarray       # (N,) length/s^2, speed decrease
    envelope_bank: np.ndarray        # (N,) rad, bank angle limit
    # flight statistics (metrics): flown path, time and steps flown under control, steps at a bound
    path_length: np.ndarray     # (N,) length actually flown since spawn
    flown_time: np.ndarray      # (N,) s flown as a controlled, active aircraft
    controlled_steps: np.ndarray  # (N,) steps flown as a controlled, active aircraft
    at_bound_steps: np.ndarray  # (N,) of those, steps with the speed at a band end or a rate limit binding
    # liveness: progress reference for stall detection, temporary right of way of a stalled aircraft
    # the distance to the fix at the last STALL_MARKS + 1 marks, one every stall_window / STALL_MARKS s,
    # oldest first (NaN: none yet), so that every window ending at a mark is tested: a sliding window
    progress_marks: np.ndarray  # (N, STALL_MARKS + 1)
    progress_ref_time: np.ndarray      # (N,) when the newest mark was taken
    stall_count: np.ndarray     # (N,) how many times the aircraft was found stalled
    boost_until: np.ndarray     # (N,) s; while time < boost_until the aircraft has temporary right of way
    boost_level: np.ndarray     # (N,) in (0, 1): effective class = priority - boost_level while boosted
    command_heading: np.ndarray  # (N,) the envelope law's last commanded heading (NaN: none yet)
    conflict_steps: np.ndarray  # (N,) steps in which the nominal command was predicted to lose separation
    unable_steps: np.ndarray    # (N,) of those, steps in which no conflict-free command was found
    unable: np.ndarray          # (N,) bool: the last step found none (the report the last resort reads)
    time: float = 0.0
    step_index: int = 0

    @property
    def size(self) -> int:
        return int(self.position.shape[0])

    def index_of(self, callsign: str) -> int:
        """Row of a callsign still in the world (not exited/removed); KeyError if none.  O(1) per
        lookup, by :meth:`rows_by_callsign`."""
        for row in self.rows_by_callsign().get(callsign, ()):
            if self.status[row] <= Status.HOLDING:          # in_world
                return row
        raise KeyError(callsign)

    def rows_by_callsign(self) -> dict[str, list[int]]:
        """Every row of each callsign (a callsign may come back after its aircraft left), indexed on
        first use.  Read-only: worlds share it.  ``copy`` hands it on and ``concat`` extends a copy,
        so a world stepped from a copy, or with aircraft spawned, does not index its 100k callsigns
        again (44 ms); a callsign array replaced in place re-indexes."""
        index = self.__dict__.get(_CALLSIGN_INDEX)
        if index is None or index[0] is not self.callsign or index[1] != self.callsign.shape[0]:
            rows: dict[str, list[int]] = {}
            for row, name in enumerate(self.callsign.tolist()):
                rows.setdefault(name, []).append(row)
            index = (self.callsign, self.callsign.shape[0], rows)
            self.__dict__[_CALLSIGN_INDEX] = index
        return index[2]

    def _indexed(self) -> dict[str, list[int]] | None:
        """The callsign index if it is built and still this world's (without building it)."""
        index = self.__dict__.get(_CALLSIGN_INDEX)
        if index is not None and index[0] is self.callsign and index[1] == self.callsign.shape[0]:
            return index[2]
        return None

    def _adopt_index(self, rows: dict[str, list[int]]) -> None:
        self.__dict__[_CALLSIGN_INDEX] = (self.callsign, self.callsign.shape[0], rows)

    def share_index(self, other: "World") -> None:
        """Take ``other``'s callsign index if it has one and this world has the same callsigns in the
        same rows (a world that came back pickled from a step in another process)."""
        index = other._indexed()
        if index is not None and self._indexed() is None and np.array_equal(self.callsign, other.callsign):
            self._adopt_index(index)

    def copy(self) -> "World":
        values = {}
        for f in fields(self):
            value = getattr(self, f.name)
            values[f.name] = value.copy() if isinstance(value, np.ndarray) else value
        twin = World(**values)
        index = self._indexed()
        if index is not None:            # the same callsigns in the same rows: shared (read-only)
            twin._adopt_index(index)
        return twin

    def __getstate__(self) -> dict[str, Any]:
        """Pickled (checkpoints, the step process) without the callsign index: rebuilt on first use."""
        state = self.__dict__.copy()
        state.pop(_CALLSIGN_INDEX, None)
        return state


_CALLSIGN_INDEX = "_rows_by_callsign"     # World.__dict__ key of index_of's (callsign array, size, rows)


ARRAY_FIELDS = tuple(f.name for f in fields(World) if f.name not in ("time", "step_index"))
FLOAT_EXTRA_FIELDS = ("envelope_speed_min", "envelope_speed_max", "envelope_accel", "envelope_decel", "envelope_bank",
                      "path_length", "flown_time", "progress_marks", "progress_ref_time", "boost_until",
                      "boost_level", "command_heading")
INT_EXTRA_FIELDS = ("controlled_steps", "at_bound_steps", "stall_count", "conflict_steps", "unable_steps")
BOOL_EXTRA_FIELDS = ("unable",)


# what make_rows gives a new row in each extra field (progress_ref_time: the row's spawn time)
_EXTRA_FIELD_FILL = {"path_length": 0.0, "flown_time": 0.0, "boost_level": 0.0}
_EXTRA_FIELD_SHAPE = {"progress_marks": (STALL_MARKS + 1,)}


def missing_fields(world: World) -> list[str]:
    """The World fields an object unpickled from an older version lacks (a field added since)."""
    return [f.name for f in fields(World) if f.name not in world.__dict__]


def fill_missing_fields(world: World) -> list[str]:
    """Give a World unpickled from an older version the extra fields added since, at the value a new
    row gets (make_rows); returns their names.  ValueError for a missing field that is not an extra
    one (such a world cannot be stepped)."""
    missing = missing_fields(world)
    core = [name for name in missing if name not in (*FLOAT_EXTRA_FIELDS, *INT_EXTRA_FIELDS, *BOOL_EXTRA_FIELDS)]
    if core:
        raise ValueError(f"the world lacks the fields {', '.join(core)}")
    n = int(world.position.shape[0])
    for name in missing:
        if name == "progress_ref_time":
            value = np.array(world.spawn_time, dtype=float)
        elif name in INT_EXTRA_FIELDS:
            value = np.zeros(n, dtype=np.int64)
        elif name in BOOL_EXTRA_FIELDS:
            value = np.zeros(n, dtype=bool)
        else:
            value = np.full((n, *_EXTRA_FIELD_SHAPE.get(name, ())), _EXTRA_FIELD_FILL.get(name, np.nan))
        object.__setattr__(world, name, value)
    return missing


def empty_world() -> World:
    z = np.zeros
    return World(callsign=np.zeros(0, dtype=object), position=z((0, 2)), heading=z(0), speed=z(0),
                 turn_rate=z(0), radius=z(0), priority=z(0, dtype=np.int64), mode=z(0, dtype=np.int8),
                 profile=z(0, dtype=np.int8), status=z(0, dtype=np.int8), target=z((0, 2)),
                 target_heading=z(0), desired_speed=z(0), arrival_radius=z(0),
                 exit_on_arrival=z(0, dtype=bool), start_position=z((0, 2)), spawn_time=z(0),
                 arrival_time=z(0), phi=z(0), limited_steps=z(0, dtype=np.int64),
                 speed_capped_steps=z(0, dtype=np.int64), turn_capped_steps=z(0, dtype=np.int64),
                 max_speed_demand=z(0), min_clearance=z(0), max_deviation=z(0),
                 **{name: z((0, *_EXTRA_FIELD_SHAPE.get(name, ()))) for name in FLOAT_EXTRA_FIELDS},
                 **{name: z(0, dtype=np.int64) for name in INT_EXTRA_FIELDS},
                 **{name: z(0, dtype=bool) for name in BOOL_EXTRA_FIELDS})


def make_rows(n: int, *, callsign, position, heading, radius, priority, mode, target, desired_speed,
              arrival_radius, target_heading=None, speed=None, turn_rate=None, profile=Profile.UNICYCLE,
              exit_on_arrival=False, spawn_time: float = 0.0, envelope_speed_min=None, envelope_speed_max=None,
              envelope_accel=None, envelope_decel=None, envelope_bank=None) -> World:
    """A World of n new rows; scalars broadcast.  The caller validates the values."""

    def arr(value, dtype=float, shape=(n,)):
        return np.array(np.broadcast_to(np.asarray(value, dtype=dtype), shape), dtype=dtype)

    position = arr(position, shape=(n, 2))
    desired_speed = arr(desired_speed)
    return World(
        callsign=np.array(np.broadcast_to(np.asarray(callsign, dtype=object), (n,)), dtype=object),
        position=position, heading=arr(heading),
        speed=arr(desired_speed if speed is None else speed), turn_rate=arr(0.0 if turn_rate is None else turn_rate),
        radius=arr(radius), priority=arr(priority, np.int64), mode=arr(mode, np.int8),
        profile=arr(profile, np.int8), status=arr(Status.ACTIVE, np.int8), target=arr(target, shape=(n, 2)),
        target_heading=arr(0.0 if target_heading is None else target_heading), desired_speed=desired_speed,
        arrival_radius=arr(arrival_radius), exit_on_arrival=arr(exit_on_arrival, bool),
        start_position=position.copy(), spawn_time=arr(spawn_time), arrival_time=arr(np.nan),
        phi=arr(np.nan), limited_steps=arr(0, np.int64), speed_capped_steps=arr(0, np.int64),
        turn_capped_steps=arr(0, np.int64), max_speed_demand=arr(0.0), min_clearance=arr(np.inf),
        max_deviation=arr(0.0),
        envelope_speed_min=arr(np.nan if envelope_speed_min is None else envelope_speed_min),
        envelope_speed_max=arr(np.nan if envelope_speed_max is None else envelope_speed_max),
        envelope_accel=arr(np.nan if envelope_accel is None else envelope_accel),
        envelope_decel=arr(np.nan if envelope_decel is None else envelope_decel),
        envelope_bank=arr(np.nan if envelope_bank is None else envelope_bank),
        path_length=arr(0.0), flown_time=arr(0.0), controlled_steps=arr(0, np.int64), at_bound_steps=arr(0, np.int64),
        progress_marks=arr(np.nan, shape=(n, STALL_MARKS + 1)), progress_ref_time=arr(spawn_time),
        stall_count=arr(0, np.int64),
        boost_until=arr(np.nan), boost_level=arr(0.0), command_heading=arr(np.nan), conflict_steps=arr(0, np.int64),
        unable_steps=arr(0, np.int64), unable=arr(False, bool))


def concat(world: World, rows: World) -> World:
    """The world with rows appended (a new World; the clock is the first one's)."""
    values = {name: np.concatenate([getattr(world, name), getattr(rows, name)]) for name in ARRAY_FIELDS}
    joined = World(**values, time=world.time, step_index=world.step_index)
    index = world._indexed()
    if index is not None:                # extend a copy (the old world's index stays as it was)
        extended = dict(index)
        for row, name in enumerate(rows.callsign.tolist(), start=world.size):
            extended[name] = [*extended.get(name, ()), row]
        joined._adopt_index(extended)
    return joined


def in_world(world: World) -> np.ndarray:
    """Rows that are present in the sector: active or holding."""
    return world.status <= Status.HOLDING


def effective_priority(world: World) -> np.ndarray:
    """c_i as the threat sets use it: the class, less the temporary boost of a stalled aircraft
    (so a boosted aircraft ranks just ahead of its own class and behind the class below)."""
    boosted = world.boost_until > world.time
    return world.priority - np.where(boosted, world.boost_level, 0.0)


def controlled(world: World) -> np.ndarray:
    """Rows steered by the NF law: present, class >= 1, normal mode."""
    return in_world(world) & (world.priority >= 1) & (world.mode == Mode.NORMAL)


def resolve_class(priority: int, mode: Mode | None) -> tuple[int, Mode]:
    """The (class, mode) pair an operator's change means; ValueError if inconsistent.

    priority 0 with no mode is an emergency; class >= 1 with no mode is normal NF control;
    every non-normal mode is class 0.
    """
    if priority < 0:
        raise ValueError("priority must be >= 0")
    if mode is None:
        mode = Mode.EMERGENCY if priority == 0 else Mode.NORMAL
    if priority == 0 and mode == Mode.NORMAL:
        raise ValueError("priority 0 needs a class-0 mode (emergency, faulty, obstacle, moving_obstacle)")
    if priority >= 1 and mode != Mode.NORMAL:
        raise ValueError(f"mode {MODE_NAMES[Mode(mode)]} is class 0: priority must be 0")
    return priority, Mode(mode)
