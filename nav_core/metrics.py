"""Run summaries: the figures a run is judged by, computed from a Simulation's arrays and events.

Owns :func:`summary` (the dict behind `nfatc run --json` and GET /api/simulation's metrics) and
:func:`aircraft_summary` (one entry per aircraft).  Pure reads; nothing here mutates the simulation.
Lengths are in the scenario's length unit, times in seconds.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .engine import Simulation
from .state import MODE_NAMES, STATUS_NAMES, Mode, Status, Profile


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def aircraft_summary(sim: Simulation) -> list[dict[str, Any]]:
    """Per entity: callsign, priority, mode, arrived, arrival_time, bound, min_clearance,
    limited_steps, max_deviation, and more (status, past_bound, max_speed_demand)."""
    w = sim.world
    bound = sim.bound
    elapsed = w.time - w.spawn_time
    out = []
    for i in range(w.size):
        arrived = bool(np.isfinite(w.arrival_time[i]))
        flies_to_target = w.mode[i] in (Mode.NORMAL, Mode.EMERGENCY)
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
            "stuck": bool(w.mode[i] == Mode.NORMAL and not arrived and w.status[i] == Status.ACTIVE),
            "min_clearance": _finite(w.min_clearance[i]),
            "limited_steps": int(w.limited_steps[i]),
            "speed_capped_steps": int(w.speed_capped_steps[i]),
            "turn_capped_steps": int(w.turn_capped_steps[i]),
            "max_speed_demand": _finite(w.max_speed_demand[i]),
            "max_deviation": float(w.max_deviation[i]),
            "path_length": float(np.hypot(*(w.target[i] - w.start_position[i]))),
        })
    return out


STALLED_SPEED_FRACTION = 0.01   # a controlled aircraft slower than this fraction of u_d, short of its target


def run_metrics(sim: Simulation) -> dict[str, Any]:
    """The run's scalar figures, vectorised over every row ever in the world (cheap enough to take
    after every step).  ``stuck``: controlled aircraft still flying, not arrived (at the end of a
    run: not arrived by the end); ``stalled``: of those, the ones (nearly) stopped short of their
    target; ``past_bound``: of those, the ones past 1/(u_d eps)."""
    w = sim.world
    bound = sim.bound
    arrived = np.isfinite(w.arrival_time)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = w.arrival_time[arrived] / bound[arrived]
    ratio = ratio[np.isfinite(ratio)]
    flying = (w.mode == Mode.NORMAL) & (w.status == Status.ACTIVE)
    distance = np.hypot(w.position[:, 0] - w.target[:, 0], w.position[:, 1] - w.target[:, 1])
    stalled = flying & (np.abs(w.speed) < STALLED_SPEED_FRACTION * w.desired_speed) & (distance > w.arrival_radius)
    return {
        "los_controlled": int(sim.los_events_controlled),
        "los_uncontrolled": int(sim.los_events_uncontrolled),
        "min_clearance": _finite(sim.min_clearance_controlled),
        "arrivals": int(arrived.sum()),
        "worst_arrival_ratio": float(ratio.max()) if ratio.size else None,
        "limited_steps": int(w.limited_steps.sum()),
        "limited_aircraft": int(np.count_nonzero(w.limited_steps)),
        "max_speed_demand": _finite(np.max(w.max_speed_demand, initial=0.0)),
        "past_bound": int((flying & (w.time - w.spawn_time > bound)).sum()),
        "stuck": int(flying.sum()),
        "stalled": int(stalled.sum()),
        "boundary_violations": int(sim.boundary_violations),
    }


def summary(sim: Simulation, wall_time: float | None = None, scenario_name: str | None = None) -> dict[str, Any]:
    """The run's figures (run_metrics) plus one entry per aircraft.  ``los_controlled``: LoS events
    with a controlled aircraft; ``min_clearance``: min over pairs with a controlled aircraft of
    |q_i-q_j| - r_i - r_j."""
    w = sim.world
    aircraft = aircraft_summary(sim)
    result: dict[str, Any] = {
        "scenario": scenario_name,
        "time": float(w.time),
        "steps": int(w.step_index),
        "aircraft_count": len(aircraft),
        "controlled_count": sum(a["mode"] == "normal" for a in aircraft),
        **run_metrics(sim),
        "aircraft": aircraft,
    }
    if wall_time is not None:
        result["wall_time"] = float(wall_time)
        result["real_time_factor"] = _finite(w.time / wall_time) if wall_time > 0 else None
    return result
