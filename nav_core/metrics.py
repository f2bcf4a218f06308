"""Run summaries: the figures a run is judged by, computed from a Simulation's arrays and events.

Owns :func:`flight_figures` (per-row progress, stretch, delay, share of steps at a bound),
:func:`run_metrics` (the scalar figures behind GET /api/simulation's metrics), :func:`summary` (the
dict behind `nfatc run --json`) and :func:`aircraft_summary` (one entry per aircraft).  Pure reads;
nothing here mutates the simulation.

Units: lengths in the scenario's length unit, times in seconds, progress and stretch are ratios.
Speed-change rates |du/dt| are in internal units (length/s^2) unless a ``units`` (a
:class:`nav_core.scenario.Units`) is passed, then in the scenario's speed unit per second (kt/s for
atc scenarios).  JSON has no infinity: an unbounded speed demand is the string ``"inf"``; values that
are undefined (no arrival yet, no step flown) are None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .encounters import ENCOUNTER_CLASS0_ONLY, ENCOUNTER_CONTROLLED_CLASS0, ENCOUNTER_CONTROLLED_CONTROLLED, \
    ENCOUNTER_KIND_NAMES
from .engine import PAIR_KEY, SPEED_CHANGE_EDGES, Simulation
from .state import MODE_NAMES, STATUS_NAMES, Mode, Profile, Status

if TYPE_CHECKING:
    from .scenario import Units

PROGRESS_MIN_FLOWN_TIME = 60.0   # s: the run's progress figures cover aircraft that flew this long (or arrived)
INFINITE = "inf"                 # JSON spelling of an unbounded value (speed demand)


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _unbounded(value: float) -> float | str | None:
    """A value that may legitimately be infinite: +inf -> "inf", NaN -> None, else the float."""
    value = float(value)
    if value == math.inf:
        return INFINITE
    return value if math.isfinite(value) else None


def _stat(values: np.ndarray, reduce: Any) -> float | None:
    """reduce(values) over the finite values, None if there are none."""
    values = values[np.isfinite(values)]
    return float(reduce(values)) if values.size else None


@dataclass(frozen=True)
class FlightFigures:
    """Per-row flight figures, all (N,) floats, NaN where undefined.

    direct_length   |q_d - q_start| - d_i: the straight flight to the arrival circle (NaN if <= 0)
    distance_to_go  distance to the fix now; at arrival for an arrived aircraft
    progress        (|q_d - q_start| - distance_to_go) / flown_time / u_d: mean closure rate toward
                    the fix as a fraction of the desired speed (1 = flew straight at u_d); NaN before
                    any controlled flight
    flown_to_arrival path flown until arrival (arrived) or until now
    stretch         flown_to_arrival / direct_length, arrived aircraft only
    delay           arrival_time - direct_length / u_d, s, arrived aircraft only
    at_bound_share  at_bound_steps / controlled_steps (NaN before any controlled step)
    """

    controlled: np.ndarray     # (N,) bool: mode normal (class >= 1), whatever its status now
    arrived: np.ndarray        # (N,) bool
    direct_length: np.ndarray
    distance_to_go: np.ndarray
    progress: np.ndarray
    flown_to_arrival: np.ndarray
    stretch: np.ndarray
    delay: np.ndarray
    at_bound_share: np.ndarray


def flight_figures(sim: Simulation, rows: np.ndarray | None = None) -> FlightFigures:
    """Progress, stretch, delay and share of steps at a bound of every row (or of ``rows`` only, in
    that order), vectorised."""
    w = sim.world

    def at(values: np.ndarray) -> np.ndarray:
        return values if rows is None else values[rows]
    target, start, position = at(w.target), at(w.start_position), at(w.position)
    arrival_time, arrival_radius, desired_speed = at(w.arrival_time), at(w.arrival_radius), at(w.desired_speed)
    arrival_distance, arrival_path_length = at(sim.arrival_distance), at(sim.arrival_path_length)
    flown_time, controlled_steps = at(w.flown_time), at(w.controlled_steps)
    arrived = np.isfinite(arrival_time)
    start_distance = np.hypot(target[:, 0] - start[:, 0], target[:, 1] - start[:, 1])
    direct = start_distance - arrival_radius
    direct = np.where(direct > 0.0, direct, np.nan)
    now = np.hypot(position[:, 0] - target[:, 0], position[:, 1] - target[:, 1])
    at_arrival = np.where(np.isnan(arrival_distance), arrival_radius, arrival_distance)
    to_go = np.where(arrived, at_arrival, now)
    flown = np.where(arrived & np.isfinite(arrival_path_length), arrival_path_length, at(w.path_length))
    with np.errstate(invalid="ignore", divide="ignore"):
        progress = np.where(flown_time > 0.0, (start_distance - to_go) / (flown_time * desired_speed), np.nan)
        stretch = np.where(arrived, flown / direct, np.nan)
        delay = np.where(arrived, arrival_time - direct / desired_speed, np.nan)
        at_bound = np.where(controlled_steps > 0, at(w.at_bound_steps) / controlled_steps, np.nan)
    return FlightFigures(controlled=at(w.mode) == Mode.NORMAL, arrived=arrived, direct_length=direct,
                         distance_to_go=to_go, progress=progress, flown_to_arrival=flown, stretch=stretch,
                         delay=delay, at_bound_share=at_bound)


def histogram_quantile(counts: np.ndarray, q: float, maximum: float) -> float | None:
    """The q-quantile of the speed-change histogram (bins of SPEED_CHANGE_EDGES), None if empty.

    Resolution: a bin's geometric centre (40 bins per decade, within 3 %); bin 0 (below the first
    edge) is 0; the overflow bin, and any value above it, is ``maximum``."""
    total = int(counts.sum())
    if total == 0:
        return None
    b = int(np.searchsorted(np.cumsum(counts), q * total, side="left"))
    if b == 0:
        return 0.0
    if b >= SPEED_CHANGE_EDGES.size:
        return float(maximum)
    return min(float(np.sqrt(SPEED_CHANGE_EDGES[b - 1] * SPEED_CHANGE_EDGES[b])), float(maximum))


def speed_change_unit(units: Units | None) -> str:
    """The unit of the speed-change figures: kt/s (atc), units/s^2 (unitless), length/s^2 (internal)."""
    if units is None:
        return "length/s^2"
    name = units.speed_name
    return f"{name}^2" if name.endswith("/s") else f"{name}/s"


def speed_change_figures(sim: Simulation, units: Units | None = None) -> dict[str, Any]:
    """|du/dt| over every controlled aircraft-step: p50, p99 and max, with their unit."""
    def out(value: float | None) -> float | None:
        return None if value is None else float(units.speed_out(value)) if units is not None else value

    counts = sim.speed_change_counts
    any_steps = counts.sum() > 0
    return {"speed_change_p50": out(histogram_quantile(counts, 0.50, sim.speed_change_max)),
            "speed_change_p99": out(histogram_quantile(counts, 0.99, sim.speed_change_max)),
            "speed_change_max": out(float(sim.speed_change_max)) if any_steps else None,
            "speed_change_unit": speed_change_unit(units)}


def aircraft_summary(sim: Simulation) -> list[dict[str, Any]]:
    """Per entity: callsign, class, mode, status, arrival (time, bound, ratio), clearance, limits,
    deviation, and the flight figures: ``path_length`` (flown since spawn), ``direct_length``,
    ``stretch``, ``progress``, ``delay``, ``at_bound_share``, ``still_flying``, ``stall_count``.
    ``stuck`` is a deprecated alias of ``still_flying``."""
    w = sim.world
    bound = sim.bound
    elapsed = w.time - w.spawn_time
    figures = flight_figures(sim)
    out = []
    for i in range(w.size):
        arrived = bool(figures.arrived[i])
        flies_to_target = w.mode[i] in (Mode.NORMAL, Mode.EMERGENCY)
        still_flying = bool(w.mode[i] == Mode.NORMAL and not arrived and w.status[i] == Status.ACTIVE)
        out.append({
            "callsign": str(w.callsign[i]),
            "priority": int(w.priority[i]),
            "mode": MODE_NAMES[Mode(int(w.mode[i]))],
            "profile": Profile(int(w.profile[i])).name.lower(),
            "status": STATUS_NAMES[Status(int(w.status[i]))],
            "arrived": arrived,
            "arrival_time": _finite(w.arrival_time[i]) if arrived else None,
            "bound": _finite(bound[i]) if flies_to_target else None,
            "arrival_ratio": _finite(w.arrival_time[i] / bound[i]) if arrived else None,
            "past_bound": bool(flies_to_target and not arrived and elapsed[i] > bound[i]),
            "still_flying": still_flying,
            "stuck": still_flying,
            "stall_count": int(w.stall_count[i]),
            "stalled": bool(w.stall_count[i] > 0),
            "min_clearance": _finite(w.min_clearance[i]),
            "limited_steps": int(w.limited_steps[i]),
            "speed_capped_steps": int(w.speed_capped_steps[i]),
            "turn_capped_steps": int(w.turn_capped_steps[i]),
            "at_bound_steps": int(w.at_bound_steps[i]),
            "controlled_steps": int(w.controlled_steps[i]),
            "at_bound_share": _finite(figures.at_bound_share[i]),
            "max_speed_demand": _unbounded(w.max_speed_demand[i]),
            "max_deviation": float(w.max_deviation[i]),
            "path_length": float(w.path_length[i]),
            "direct_length": _finite(figures.direct_length[i]),
            "flown_time": float(w.flown_time[i]),
            "progress": _finite(figures.progress[i]),
            "stretch": _finite(figures.stretch[i]),
            "delay": _finite(figures.delay[i]),
        })
    return out


def run_metrics(sim: Simulation, units: Units | None = None, figures: FlightFigures | None = None) -> dict[str, Any]:
    """The run's scalar figures, vectorised over every row ever in the world (cheap enough to take
    after every step).

    LoS: ``los_controlled`` / ``los_uncontrolled`` count onsets (every entry into LoS) of pairs with
    / without a controlled aircraft; ``encounters_*`` count encounters (re-entries of one pair within
    the merge window, 120 s, are one encounter) by kind; ``deepest_intrusion`` is the largest
    r_i + r_j - |q_i - q_j| of an encounter with a controlled aircraft (None: no LoS).
    Liveness: ``still_flying``: controlled aircraft active, not arrived (at the end of a run: not
    arrived by the end); ``stalled``: aircraft found stalled at least once (World.stall_count > 0);
    ``past_bound``: controlled aircraft still flying past 1/(u_d eps); ``stuck``: deprecated alias
    of ``still_flying``.
    Flight: ``progress_median`` / ``progress_mean`` over controlled aircraft that flew at least
    PROGRESS_MIN_FLOWN_TIME s or arrived; ``stretch_median`` / ``stretch_p95`` and ``delay_median`` /
    ``delay_max`` (s) over arrived controlled aircraft; ``at_bound_share``: steps at a bound / steps
    flown under control, over all aircraft; ``speed_change_p50`` / ``_p99`` / ``_max`` in
    ``speed_change_unit``; ``max_speed_demand``: largest |u_law| / u_d, "inf" if unbounded.
    Priority: ``last_resort_pair_steps``: pair-steps in which an aircraft with right of way also
    avoided a lower class that had not got out of its way, or that reported it was boxed in
    (GuardParams.last_resort_time, unable_time); ``unable_steps``: aircraft-steps in which the envelope
    law found no conflict-free command (the reports)."""
    w = sim.world
    bound = sim.bound
    figures = flight_figures(sim) if figures is None else figures     # the caller may have them already
    arrived = figures.arrived
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = w.arrival_time[arrived] / bound[arrived]
    ratio = ratio[np.isfinite(ratio)]
    still_flying = (w.mode == Mode.NORMAL) & (w.status == Status.ACTIVE)
    controlled = figures.controlled
    progressed = controlled & ((w.flown_time >= PROGRESS_MIN_FLOWN_TIME) | arrived)
    landed = controlled & arrived
    encounters = sim.encounters
    by_kind = encounters.counts_by_kind()
    with_controlled = encounters.kind != ENCOUNTER_CLASS0_ONLY
    controlled_steps = int(w.controlled_steps.sum())
    return {
        "los_controlled": int(sim.los_events_controlled),
        "los_uncontrolled": int(sim.los_events_uncontrolled),
        "encounters_controlled": int(by_kind[ENCOUNTER_CONTROLLED_CONTROLLED] + by_kind[ENCOUNTER_CONTROLLED_CLASS0]),
        "encounters_controlled_controlled": int(by_kind[ENCOUNTER_CONTROLLED_CONTROLLED]),
        "encounters_controlled_class0": int(by_kind[ENCOUNTER_CONTROLLED_CLASS0]),
        "encounters_class0_only": int(by_kind[ENCOUNTER_CLASS0_ONLY]),
        "deepest_intrusion": _finite(encounters.depth[with_controlled].max()) if with_controlled.any() else None,
        "min_clearance": _finite(sim.min_clearance_controlled),
        "arrivals": int(arrived.sum()),
        "worst_arrival_ratio": float(ratio.max()) if ratio.size else None,
        "progress_median": _stat(figures.progress[progressed], np.median),
        "progress_mean": _stat(figures.progress[progressed], np.mean),
        "stretch_median": _stat(figures.stretch[landed], np.median),
        "stretch_p95": _stat(figures.stretch[landed], lambda v: np.percentile(v, 95)),
        "delay_median": _stat(figures.delay[landed], np.median),
        "delay_max": _stat(figures.delay[landed], np.max),
        **speed_change_figures(sim, units),
        "at_bound_share": float(w.at_bound_steps.sum()) / controlled_steps if controlled_steps else None,
        "limited_steps": int(w.limited_steps.sum()),
        "limited_aircraft": int(np.count_nonzero(w.limited_steps)),
        "max_speed_demand": _unbounded(np.max(w.max_speed_demand, initial=0.0)),
        "past_bound": int((still_flying & (w.time - w.spawn_time > bound)).sum()),
        "still_flying": int(still_flying.sum()),
        "stalled": int(np.count_nonzero(w.stall_count)),
        "stuck": int(still_flying.sum()),
        "boundary_violations": int(sim.boundary_violations),
        "last_resort_pair_steps": int(sim.last_resort_pairs),
        "unable_steps": int(w.unable_steps.sum()),
    }


def encounter_summary(sim: Simulation) -> list[dict[str, Any]]:
    """One entry per LoS encounter: id, pair (callsigns), kind, start (s), onsets, deepest intrusion."""
    e = sim.encounters
    first, second = sim.world.callsign[e.pair // PAIR_KEY], sim.world.callsign[e.pair % PAIR_KEY]
    return [{"id": index, "pair": [str(a), str(b)], "kind": ENCOUNTER_KIND_NAMES[int(kind)], "start": start,
             "onsets": onsets, "deepest_intrusion": depth}
            for index, (a, b, kind, start, onsets, depth) in enumerate(zip(
                first.tolist(), second.tolist(), e.kind.tolist(), e.start.tolist(), e.onsets.tolist(),
                e.depth.tolist()))]


def summary(sim: Simulation, wall_time: float | None = None, scenario_name: str | None = None,
            units: Units | None = None) -> dict[str, Any]:
    """The run's figures (run_metrics, see there for every key) plus one entry per aircraft
    (``aircraft``) and one per LoS encounter (``encounters``).  ``min_clearance``: min over pairs
    with a controlled aircraft of |q_i-q_j| - r_i - r_j.  ``units``: report speed-change rates in
    the scenario's display units (else internal length/s^2)."""
    w = sim.world
    aircraft = aircraft_summary(sim)
    result: dict[str, Any] = {
        "scenario": scenario_name,
        "time": float(w.time),
        "steps": int(w.step_index),
        "aircraft_count": len(aircraft),
        "controlled_count": sum(a["mode"] == "normal" for a in aircraft),
        **run_metrics(sim, units),
        "aircraft": aircraft,
        "encounters": encounter_summary(sim),
    }
    if wall_time is not None:
        result["wall_time"] = float(wall_time)
        result["real_time_factor"] = _finite(w.time / wall_time) if wall_time > 0 else None
    return result
