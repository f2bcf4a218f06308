"""A small table of aircraft types and their flight envelopes, selectable per aircraft (``type: B738``).

Owns :data:`AIRCRAFT_TYPES`: speed band (true airspeed at a typical en-route level), longitudinal
acceleration and deceleration, and the bank angle the controller may use.  The figures are rounded
orders of magnitude of the public performance models (BADA/OpenAP-like cruise envelopes at FL300-
FL370; acceleration 0.5-1.5 kt/s, deceleration 1-2 kt/s at level flight): a scenario can override
any one of them per aircraft.  Display units: kt, kt/s, degrees.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AircraftType:
    name: str
    description: str
    speed_min: float        # kt TAS
    speed_max: float        # kt TAS
    acceleration: float     # kt/s
    deceleration: float     # kt/s
    bank: float             # deg


AIRCRAFT_TYPES: dict[str, AircraftType] = {t.name: t for t in (
    AircraftType("A320", "Airbus A320, narrow-body twin jet", 250, 470, 1.0, 1.5, 25),
    AircraftType("B738", "Boeing 737-800, narrow-body twin jet", 250, 460, 1.0, 1.5, 25),
    AircraftType("B744", "Boeing 747-400, wide-body quad jet", 270, 500, 0.7, 1.2, 25),
    AircraftType("B77W", "Boeing 777-300ER, wide-body twin jet", 270, 500, 0.8, 1.2, 25),
    AircraftType("E190", "Embraer 190, regional jet", 230, 450, 1.0, 1.5, 25),
    AircraftType("AT76", "ATR 72-600, regional turboprop", 150, 280, 0.7, 1.0, 25),
)}
