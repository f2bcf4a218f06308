"""Can a scenario be safe for its envelope?  The sensing-range arithmetic, as warnings.

Owns :func:`sensing_warnings`: for every controlled aircraft-profile aircraft, the range at which it
must see a threat closing head-on to get one separation minimum off its path in time with its own
bank-limited turn (nav_core.envelope.required_sensing_range): alone against a threat that does not
yield to it (a lower class, class 0: faulty, emergency, obstacle, or a scheduled emergency), or
half of it each against an equal class that also avoids.  Where that range exceeds the scenario's
sensing range the scenario is not rejected (a slower closure, a crossing angle or an early turn
may still save it), but the user is told, naming the field and the worst aircraft.

Pure: reads a validated Scenario, returns [{field, message}] in display units.
"""

from __future__ import annotations

import math
from typing import Any

from .envelope import required_sensing_range, turn_rate_at
from .scenario import Scenario, Units, aircraft_envelope, guard_params, motion_limits


def sensing_warnings(scenario: Scenario) -> list[dict[str, str]]:
    """Warnings on ``sensing_range`` where the envelope needs a longer view to escape head-on."""
    if scenario.units != "atc" or not scenario.aircraft:
        return []
    units, limits = Units(scenario.units), motion_limits(scenario)
    reaction = guard_params(scenario).reaction_time
    controlled = [a for a in scenario.aircraft if (a.mode or "normal") == "normal"
                  and (a.profile or scenario.profile) == "aircraft"]
    if not controlled:
        return []
    classes = {a.priority for a in controlled}
    class_zero = any((a.mode or "normal") != "normal" and a.speed > 0 for a in scenario.aircraft) or \
        any(e.priority == 0 or (e.mode not in (None, "normal")) for e in scenario.events)
    fastest = max(a.speed for a in scenario.aircraft)          # kt: the fastest possible threat
    worst: tuple[float, Any, str, float] | None = None
    for a in controlled:
        own = aircraft_envelope(a)
        bank = own["bank_angle_max"]
        bank_rad = math.radians(bank) if bank is not None else limits.bank_angle_max
        speed = float(units.speed_in(a.speed))
        turn = turn_rate_at(speed, limits.turn_rate_max, bank_rad, limits.gravity)
        separation = 2.0 * a.radius
        alone = class_zero or any(c < a.priority for c in classes)          # someone does not yield to it
        needed = required_sensing_range(speed, float(units.speed_in(fastest)),
                                        separation if alone else separation / 2.0, turn, reaction)
        if needed > scenario.sensing_range and (worst is None or needed > worst[0]):
            worst = (needed, a, "alone" if alone else "shared", math.degrees(turn))
    if worst is None:
        return []
    needed, a, how, rate = worst
    who = ("a threat that does not yield to it (a lower class or class 0)" if how == "alone"
           else "an equal-class aircraft (both turning)")
    return [{"field": "sensing_range",
             "message": f"{a.callsign} (class {a.priority}, {a.speed:g} kt, turn {rate:.2f} deg/s) must see {who} "
                        f"closing head-on at {fastest:g} kt from {needed:.1f} nm to get {2 * a.radius:g} nm off its "
                        f"path in time; sensing_range is {scenario.sensing_range:g} nm, so such an encounter may lose "
                        f"separation (raise sensing_range, or bank_angle_max / turn_rate_max)"}]
