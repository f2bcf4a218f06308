"""Scenario files: the pydantic schema, YAML/JSON load and save, unit conversion, and the
conversion of a validated scenario into a :class:`~nav_core.engine.Simulation`.

Owns the only I/O in nav_core (reading and writing scenario files).  Every rejection names the
field: ``aircraft[3].speed: must be >= 0`` and is raised as :class:`ScenarioError`, which carries
the list of {field, message} problems for the API and a one-line text for the CLI.

Units: ``atc`` lengths in nm, speeds in kt, headings in degrees clockwise from north, time in s;
``unitless`` lengths and speeds plain numbers, headings in degrees counter-clockwise from +x.  Turn
rates are in degrees per second in both.  Internally: length, length/s, radians counter-clockwise
from +x.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from .engine import ScheduledChange, Simulation
from .params import MotionLimits, NFParams, StepConfig
from .aircraft_types import AIRCRAFT_TYPES
from .params import GuardParams
from .state import Mode, Profile, World, empty_world, make_rows

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
KNOTS_TO_NM_PER_S = 1.0 / 3600.0

# ---------------------------------------------------------------------------- physical bounds
# Every number that reaches the engine is bounded here, in display units, so that it is stated in the
# schema (and so in the REST API's OpenAPI) and no accepted value can overflow a float, freeze the
# clock or turn the state into NaN.  The bounds are generous for real traffic and far from trouble.
MAX_LENGTH = 1e5            # nm (atc) or units: positions, fixes, sector and sensing radii
MIN_RADIUS = 1e-6           # nm or units: the smallest separation radius r_i
MAX_SPEED = 1e4             # kt (atc) or units/s: u_d, band ends
MIN_SPEED = 1e-6            # the smallest speed that is not zero (a band end, u_d of a flying aircraft)
MAX_RATE = 1e3              # kt/s (atc) or units/s^2: acceleration limits; deg/s for turn rates
MIN_RATE = 1e-6
DT_MIN, DT_MAX = 1e-4, 60.0  # s: the time step (the clock must advance, a step must stay a step)
MAX_DURATION = 1e7          # s (about 116 days)
MAX_AIRCRAFT = 100_000      # entries of one scenario file (the service has its own, lower, world limit)
MAX_EVENTS = 100_000
MAX_DESCRIPTION = 4000      # characters


def integral_number(value: Any) -> Any:
    """JSON Schema's integer admits 4799.0; accept an integral float as that integer (never a bool or a string)."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 2 ** 53:
        return int(value)
    return value


AircraftTypeName = Literal[tuple(AIRCRAFT_TYPES)]  # type: ignore[valid-type]
Coordinate = Annotated[float, Field(ge=-MAX_LENGTH, le=MAX_LENGTH, allow_inf_nan=False)]
Length = Annotated[float, Field(ge=MIN_RADIUS, le=MAX_LENGTH, allow_inf_nan=False)]
Radius = Annotated[float, Field(ge=MIN_RADIUS, le=MAX_LENGTH, allow_inf_nan=False)]
Speed = Annotated[float, Field(ge=0, le=MAX_SPEED, allow_inf_nan=False)]
PositiveSpeed = Annotated[float, Field(ge=MIN_SPEED, le=MAX_SPEED, allow_inf_nan=False)]
Rate = Annotated[float, Field(ge=MIN_RATE, le=MAX_RATE, allow_inf_nan=False)]
HeadingDeg = Annotated[float, Field(ge=-3600, le=3600, allow_inf_nan=False)]
TimeStep = Annotated[float, Field(ge=DT_MIN, le=DT_MAX, allow_inf_nan=False)]
Duration = Annotated[float, Field(ge=DT_MIN, le=MAX_DURATION, allow_inf_nan=False)]
Instant = Annotated[float, Field(ge=0, le=MAX_DURATION, allow_inf_nan=False)]
Seconds = Annotated[float, Field(ge=DT_MIN, le=MAX_DURATION, allow_inf_nan=False)]
PriorityClass = Annotated[int, Field(strict=True, ge=0, le=1000), BeforeValidator(integral_number)]
ModeName = Literal["normal", "faulty", "emergency", "obstacle", "moving_obstacle"]
MODE_BY_NAME = {"normal": Mode.NORMAL, "faulty": Mode.FAULTY, "emergency": Mode.EMERGENCY,
                "obstacle": Mode.OBSTACLE, "moving_obstacle": Mode.MOVING_OBSTACLE}


class ScenarioError(ValueError):
    """A scenario (file or body) that does not validate; ``problems`` = [{field, message}]."""

    def __init__(self, problems: list[dict[str, str]], source: str | None = None):
        self.problems = problems
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(where + "; ".join(f"{p['field']}: {p['message']}" for p in problems))


class Strict(BaseModel):
    """No unknown keys, no NaN/inf, no coercion (a bool is not a number, "1" is not 1)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class ControllerSpec(Strict):
    k: Annotated[float, Field(ge=1, le=20, allow_inf_nan=False)] = 4.0
    coop_threshold: Annotated[float, Field(ge=1e-3, lt=1, allow_inf_nan=False)] = 0.3   # X (divides f_i)
    coop_max: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.05
    eps: Annotated[float, Field(ge=1e-9, le=100, allow_inf_nan=False)] | None = None          # 1/length; None: 0.8 * 2 min(d_i) / R_w^2 (spec's rule)
    eps_omega: Annotated[float, Field(ge=1e-6, le=10, allow_inf_nan=False)] = 0.1
    k_phi: Annotated[float, Field(ge=1e-6, le=100, allow_inf_nan=False)] = 2.0
    separation_buffer: Annotated[float, Field(ge=0, le=MAX_LENGTH, allow_inf_nan=False)] = 0.0   # length added to r_i + r_j in the field only
    # the envelope controller (aircraft profile) and the liveness rules; see nav_core.params.GuardParams
    law: Literal["envelope", "paper"] = "envelope"
    lookahead: Annotated[float, Field(ge=DT_MIN, le=3600, allow_inf_nan=False)] | None = None      # s; None: from the envelope (90 deg turn + reaction, >= 120 s)
    margin: Annotated[float, Field(ge=0, le=2, allow_inf_nan=False)] = 0.15   # fraction of r_i + r_j
    reaction_time: Annotated[float, Field(ge=0, le=600, allow_inf_nan=False)] | None = None   # s; None: 10 (atc), 0 (unitless)
    headings: Annotated[int, Field(strict=True, ge=4, le=180), BeforeValidator(integral_number)] = 24
    guidance_radius: Length | None = None   # length; None: 2 x the largest r_i + r_j (at most R_s)
    reciprocal: bool = False               # True: equal classes plan to share each conflict half and half
    stall_window: Seconds | None = None   # s; None: 300 s (atc: about one full orbit), 5 s (unitless)
    stall_progress: Annotated[float, Field(ge=1e-6, lt=1, allow_inf_nan=False)] = 0.05
    boost_time: Seconds | None = None     # s; None: 1.5 x stall_window
    boost_aircraft: bool = False           # also give stalled aircraft-profile rows temporary right of way
    # s; an aircraft with right of way avoids a lower class that has not yielded within this time
    # of a breach (envelope law, filter only); None: 90 s (atc), 0 (unitless); 0: strict priority
    last_resort_time: Annotated[float, Field(ge=0, le=600, allow_inf_nan=False)] | None = None
    # s; the same for a lower class that reported it had no conflict-free command ("unable"), tested at
    # (1 + unable_margin)(r_i + r_j); None: 300 s (atc), 0 (unitless); 0: not on that report
    unable_time: Annotated[float, Field(ge=0, le=1800, allow_inf_nan=False)] | None = None
    unable_margin: Annotated[float, Field(ge=0, le=2, allow_inf_nan=False)] = 0.3
    unable_firm: bool = True               # an equal class that reported is avoided as one that will not yield


Unlimited = Literal["unlimited"]


class LimitsSpec(Strict):
    """The flight envelope.  ``None`` takes the default of the scenario's units: for ``atc`` an
    airliner's (1 kt/s up, 1.5 kt/s down, bank 25 deg, at most 3 deg/s, roll-in 5 s); for
    ``unitless`` the paper's (4 rad/s, no acceleration or bank limit).  ``unlimited`` switches a
    rate limit off."""

    speed_min: Speed | None = None     # aircraft profile (display speed units)
    speed_max: PositiveSpeed | None = None
    turn_rate_max: Rate | None = None    # deg/s
    acceleration_max: Rate | Unlimited | None = None   # speed units per second (kt/s for atc)
    deceleration_max: Rate | Unlimited | None = None
    bank_angle_max: Annotated[float, Field(ge=0.1, lt=80, allow_inf_nan=False)] | Unlimited | None = None  # deg
    roll_time: Annotated[float, Field(ge=0, le=600, allow_inf_nan=False)] | None = None     # s from wings level to the full turn rate
    speed_cap_factor: Annotated[float, Field(ge=1, le=100, allow_inf_nan=False)] = 2.0

    @model_validator(mode="after")
    def _band(self) -> "LimitsSpec":
        if self.speed_min is not None and self.speed_max is not None and self.speed_min > self.speed_max:
            raise ValueError("speed_min must be <= speed_max")
        return self


class TargetSpec(Strict):
    x: Coordinate
    y: Coordinate
    heading: HeadingDeg | None = None        # phi_di; default: the bearing from start to target


class AircraftSpec(Strict):
    callsign: Annotated[str, Field(min_length=1, max_length=16, pattern=r"^[A-Za-z0-9_\-]+$")]
    x: Coordinate
    y: Coordinate
    heading: HeadingDeg = 0.0
    speed: Speed                          # u_d (and the initial speed)
    radius: Radius
    priority: PriorityClass = 1
    mode: ModeName | None = None          # default: normal for class >= 1, emergency for class 0
    target: TargetSpec | None = None
    arrival_radius: Length | None = None
    on_arrival: Literal["hold", "exit"] = "hold"
    profile: Literal["unicycle", "aircraft"] | None = None
    # per-aircraft envelope (aircraft profile): a bundled type, and/or single values over it
    type: AircraftTypeName | None = None  # a key of nav_core.aircraft_types.AIRCRAFT_TYPES
    speed_min: Speed | None = None
    speed_max: PositiveSpeed | None = None
    acceleration_max: Rate | None = None
    deceleration_max: Rate | None = None
    bank_angle_max: Annotated[float, Field(ge=0.1, lt=80, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "AircraftSpec":
        mode = self.mode or ("emergency" if self.priority == 0 else "normal")
        if mode == "normal" and self.priority == 0:
            raise ValueError("priority 0 needs a class-0 mode (emergency, faulty, obstacle, moving_obstacle)")
        if mode != "normal" and self.priority != 0:
            raise ValueError(f"mode {mode} is class 0: priority must be 0")
        if mode in ("normal", "emergency"):
            if self.target is None:
                raise ValueError(f"target is required for mode {mode}")
            if self.speed <= 0:
                raise ValueError(f"speed must be > 0 for mode {mode}")
        self.mode = mode
        return self


class EventSpec(Strict):
    t: Instant
    callsign: Annotated[str, Field(min_length=1, max_length=16)]
    priority: PriorityClass | None = None
    mode: ModeName | None = None

    @model_validator(mode="after")
    def _something(self) -> "EventSpec":
        if self.priority is None and self.mode is None:
            raise ValueError("an event needs priority or mode")
        return self


class Scenario(Strict):
    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_\-]+$")]
    description: Annotated[str, Field(max_length=MAX_DESCRIPTION)] = ""
    units: Literal["atc", "unitless"] = "atc"
    sector_radius: Length                # R_w
    sensing_range: Length                # R_s
    dt: TimeStep = 1.0
    duration: Duration = 1800.0
    profile: Literal["unicycle", "aircraft"] = "aircraft"
    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    limits: LimitsSpec = Field(default_factory=LimitsSpec)
    aircraft: list[AircraftSpec] = Field(default_factory=list, max_length=MAX_AIRCRAFT)
    events: list[EventSpec] = Field(default_factory=list, max_length=MAX_EVENTS)

    @model_validator(mode="after")
    def _geometry(self) -> "Scenario":
        problems: list[tuple[str, str]] = []
        R_w, R_s = self.sector_radius, self.sensing_range
        if R_s >= R_w:
            problems.append(("sensing_range", f"must be < sector_radius ({R_w:g})"))
        if self.aircraft:
            radius = np.array([a.radius for a in self.aircraft])
            need = 2 * radius.max() + self.controller.separation_buffer
            if R_s <= need:
                problems.append(("sensing_range", f"must be > 2 * max radius"
                                 f"{' + separation_buffer' if self.controller.separation_buffer else ''} ({need:g})"))
        seen: dict[str, int] = {}
        for index, a in enumerate(self.aircraft):
            if a.callsign in seen:
                problems.append((f"aircraft[{index}].callsign", f"duplicate callsign {a.callsign!r} "
                                 f"(also aircraft[{seen[a.callsign]}])"))
            seen.setdefault(a.callsign, index)
            if math.hypot(a.x, a.y) + a.radius >= R_w:
                problems.append((f"aircraft[{index}]", f"{a.callsign} at ({a.x:g}, {a.y:g}) is outside the sector "
                                 f"(|q| + radius must be < sector_radius {R_w:g})"))
            if a.target is not None and math.hypot(a.target.x, a.target.y) + a.radius >= R_w:
                problems.append((f"aircraft[{index}].target", f"target ({a.target.x:g}, {a.target.y:g}) of "
                                 f"{a.callsign} is outside the sector"))
        problems += [(f"aircraft[{i}]", message) for i, message in overlaps(self.aircraft)]
        for index, event in enumerate(self.events):
            if event.callsign not in seen:
                problems.append((f"events[{index}].callsign", f"unknown callsign {event.callsign!r}"))
        if problems:
            raise ScenarioError([{"field": f, "message": m} for f, m in problems])
        return self


def overlaps(aircraft: list[AircraftSpec]) -> list[tuple[int, str]]:
    """Pairs overlapping at t = 0 (|q_i - q_j| < r_i + r_j), found with a tree, not all pairs."""
    if len(aircraft) < 2:
        return []
    from scipy.spatial import cKDTree

    q = np.array([[a.x, a.y] for a in aircraft])
    radius = np.array([a.radius for a in aircraft])
    found = cKDTree(q).query_pairs(2 * radius.max(), output_type="ndarray")
    out = []
    for i, j in found[:20]:
        d = float(np.hypot(*(q[i] - q[j])))
        if d < radius[i] + radius[j]:
            out.append((int(j), f"{aircraft[j].callsign} overlaps {aircraft[i].callsign} at t=0 "
                        f"(distance {d:g} < {radius[i] + radius[j]:g})"))
    return out


# ---------------------------------------------------------------------------- errors and loading
def _field_name(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "scenario"


def problems_of(error: ValidationError) -> list[dict[str, str]]:
    problems = []
    for item in error.errors():
        cause = item.get("ctx", {}).get("error")
        if isinstance(cause, ScenarioError):
            problems += cause.problems
            continue
        message = item["msg"].removeprefix("Value error, ")
        if item["type"] == "extra_forbidden":
            message = "unknown key"
        elif item["type"] == "literal_error" and "input" in item:
            message = f"{item.get('input')!r}: {message[0].lower()}{message[1:]}"
        loc = tuple(part for part in item["loc"] if not _is_union_member(part))
        field = _field_name(loc)
        if loc != tuple(item["loc"]):
            # a value that fits no member of a union (a number or "unlimited"): one problem, not one per member
            earlier = next((p for p in problems if p.get("union") and p["field"] == field), None)
            if earlier is not None:
                earlier["message"] += f", or {message[0].lower()}{message[1:]}"
                continue
            problems.append({"field": field, "message": message, "union": True})
            continue
        problems.append({"field": field, "message": message})
    return [{"field": p["field"], "message": p["message"]} for p in problems]


def _is_union_member(part: Any) -> bool:
    """pydantic names the member of a union it tried in the error location (``constrained-float``,
    ``literal['unlimited']``); no field of the schema is spelt like that."""
    return isinstance(part, str) and ("[" in part or "-" in part or part in ("float", "int", "str", "bool"))


def parse_scenario(data: Any, source: str | None = None) -> Scenario:
    """Validate a mapping (already parsed YAML/JSON) into a Scenario, or raise ScenarioError."""
    if not isinstance(data, dict):
        raise ScenarioError([{"field": "scenario", "message": "must be a mapping of keys to values"}], source)
    try:
        return Scenario.model_validate(data)
    except ValidationError as error:
        raise ScenarioError(problems_of(error), source) from None
    except ScenarioError as error:
        raise ScenarioError(error.problems, source) from None


# libyaml's loader and dumper when PyYAML has them (~10x faster: a 100k-aircraft file loads in seconds,
# not minutes); the pure-Python ones otherwise.  Same YAML, same results.
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def _json_mapping(text: str) -> dict[str, Any] | None:
    """The mapping of a JSON document (the fast path for big generated files), or None: not JSON, or
    not strictly JSON (NaN, Infinity), which the YAML parser then reads as YAML reads it."""
    if not text.lstrip().startswith("{"):
        return None
    try:
        data = json.loads(text, parse_constant=_refuse_constant)
    except ValueError:
        return None
    return data if isinstance(data, dict) else None


def parse_scenario_text(text: str, source: str | None = None) -> Scenario:
    data = _json_mapping(text)
    if data is not None:
        return parse_scenario(data, source)
    try:
        data = yaml.load(text, Loader=_YAML_LOADER)        # JSON is YAML too
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "file"
        raise ScenarioError([{"field": where, "message": f"not valid YAML/JSON ({getattr(error, 'problem', error)})"}],
                            source) from None
    return parse_scenario(data, source)


def bundled_scenarios() -> dict[str, Path]:
    return {p.stem: p for p in sorted(SCENARIO_DIR.glob("*.yaml"))}


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A bundled scenario by name, or a YAML/JSON file by path."""
    path = Path(name_or_path)
    bundled = bundled_scenarios()
    if not path.exists() and str(name_or_path) in bundled:
        path = bundled[str(name_or_path)]
    if not path.exists():
        raise ScenarioError([{"field": "scenario", "message": f"no scenario file or bundled scenario named "
                              f"{str(name_or_path)!r} (bundled: {', '.join(bundled)})"}])
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ScenarioError([{"field": "scenario", "message": f"cannot read {path.name}: {error}"}]) from None
    return parse_scenario_text(text, source=path.name)


def dump_scenario(scenario: Scenario, path: str | Path | None = None) -> str:
    """YAML (or JSON for a .json path) text of a scenario; written to path when given."""
    data = scenario.model_dump(mode="json", exclude_none=True)
    text = json.dumps(data, indent=2) if path is not None and str(path).endswith(".json") else \
        yaml.dump(data, Dumper=_YAML_DUMPER, sort_keys=False)
    if path is not None:
        Path(path).write_text(text, encoding="utf-8")
    return text


# ---------------------------------------------------------------------------- unit conversion
class Units:
    """Display <-> internal conversion for one scenario's unit system."""

    def __init__(self, system: str):
        self.system = system
        self.speed_scale = KNOTS_TO_NM_PER_S if system == "atc" else 1.0

    def heading_in(self, degrees: np.ndarray | float) -> np.ndarray:
        """Display heading (deg) -> internal radians CCW from +x."""
        d = np.asarray(degrees, dtype=float)
        return np.radians(90.0 - d) if self.system == "atc" else np.radians(d)

    def heading_out(self, radians: np.ndarray | float) -> np.ndarray:
        r = np.degrees(np.asarray(radians, dtype=float))
        return np.mod(90.0 - r, 360.0) if self.system == "atc" else np.mod(r, 360.0)

    def speed_in(self, value):
        return np.asarray(value, dtype=float) * self.speed_scale

    def speed_out(self, value):
        return np.asarray(value, dtype=float) / self.speed_scale

    @property
    def length_name(self) -> str:
        return "nm" if self.system == "atc" else "units"

    @property
    def speed_name(self) -> str:
        return "kt" if self.system == "atc" else "units/s"


def default_eps(scenario: Scenario) -> float:
    """eps by the spec's rule eps * R_w^2 / (2 d) <= 1, with a 0.8 margin, over every aircraft's d_i."""
    arrival = [a.arrival_radius or default_arrival_radius(scenario, a) for a in scenario.aircraft] or \
        [0.05 * scenario.sector_radius]
    return 0.8 * 2.0 * min(arrival) / scenario.sector_radius ** 2


def default_arrival_radius(scenario: Scenario, aircraft: AircraftSpec) -> float:
    return max(2.0 * aircraft.radius, 0.025 * scenario.sector_radius)


def nf_params(scenario: Scenario) -> NFParams:
    c = scenario.controller
    return NFParams(workspace_radius=scenario.sector_radius, sensing_radius=scenario.sensing_range, k=c.k,
                    coop_threshold=c.coop_threshold, coop_max=c.coop_max,
                    eps=c.eps if c.eps is not None else default_eps(scenario), eps_omega=c.eps_omega, k_phi=c.k_phi,
                    separation_buffer=c.separation_buffer)


GRAVITY_M_S2 = 9.80665
METRES_PER_NM = 1852.0
ATC_DEFAULT_LIMITS = dict(turn_rate_max=3.0, acceleration_max=1.0, deceleration_max=1.5, bank_angle_max=25.0,
                          roll_time=5.0)
UNITLESS_DEFAULT_LIMITS = dict(turn_rate_max=229.18, acceleration_max="unlimited", deceleration_max="unlimited",
                               bank_angle_max="unlimited", roll_time=0.0)


def resolved_limits(scenario: Scenario) -> dict[str, Any]:
    """The scenario's limits in display units with every default of its units filled in
    (``unlimited`` stays as the string)."""
    defaults = ATC_DEFAULT_LIMITS if scenario.units == "atc" else UNITLESS_DEFAULT_LIMITS
    given = scenario.limits.model_dump()
    return {key: (defaults[key] if given.get(key) is None and key in defaults else given.get(key)) for key in given}


def motion_limits(scenario: Scenario) -> MotionLimits:
    units, lim = Units(scenario.units), resolved_limits(scenario)

    def rate(value: Any) -> float | None:
        return None if value is None or value == "unlimited" else float(units.speed_in(value))

    bank = lim["bank_angle_max"]
    return MotionLimits(speed_cap_factor=lim["speed_cap_factor"], turn_rate_max=math.radians(lim["turn_rate_max"]),
                        speed_min=None if lim["speed_min"] is None else float(units.speed_in(lim["speed_min"])),
                        speed_max=None if lim["speed_max"] is None else float(units.speed_in(lim["speed_max"])),
                        acceleration_max=rate(lim["acceleration_max"]), deceleration_max=rate(lim["deceleration_max"]),
                        bank_angle_max=None if bank == "unlimited" else math.radians(bank),
                        gravity=GRAVITY_M_S2 / METRES_PER_NM if scenario.units == "atc" else None,
                        roll_time=float(lim["roll_time"]))


LAST_RESORT_ATC = 90.0   # s: measured on three-class traffic (bench/safety_mc.py): 0 s 151 LoS in 12 runs,
                         # 60 s 24, 90 s 9; class 1 still flies the most direct paths (stretch 1.09 vs 1.46)
UNABLE_ATC = 300.0       # s: three classes x 240 paired runs (bench/compare_mc.py), with unable_margin 0.3:
                         # LoS onsets 253 -> 136 (z -6.3), with unable_firm 83; class-1 stretch within
                         # 1 SE (docs/envelope_controller.md); 0.15 over 180 s: 231 (z -1.1)


def guard_params(scenario: Scenario) -> GuardParams:
    c = scenario.controller
    window = c.stall_window if c.stall_window is not None else (300.0 if scenario.units == "atc" else 5.0)
    reaction = c.reaction_time if c.reaction_time is not None else (10.0 if scenario.units == "atc" else 0.0)
    return GuardParams(law=c.law, lookahead=c.lookahead, margin=c.margin, reaction_time=reaction,
                       headings=c.headings, guidance_radius=c.guidance_radius, reciprocal=c.reciprocal,
                       stall_window=window, stall_progress=c.stall_progress,
                       boost_time=c.boost_time if c.boost_time is not None else 1.5 * window,
                       boost_aircraft=c.boost_aircraft,
                       last_resort_time=(LAST_RESORT_ATC if scenario.units == "atc" else 0.0)
                       if c.last_resort_time is None else c.last_resort_time,
                       unable_time=(UNABLE_ATC if scenario.units == "atc" else 0.0)
                       if c.unable_time is None else c.unable_time,
                       unable_margin=c.unable_margin, unable_firm=c.unable_firm)


def step_config(scenario: Scenario) -> StepConfig:
    return StepConfig(params=nf_params(scenario), limits=motion_limits(scenario), dt=scenario.dt,
                      guard=guard_params(scenario))


def aircraft_envelope(aircraft: AircraftSpec) -> dict[str, float | None]:
    """One aircraft's own envelope in display units (its type, then its single values over it);
    None where the scenario's limits apply."""
    kind = AIRCRAFT_TYPES.get(aircraft.type) if aircraft.type else None

    def pick(own: float | None, typed: float | None) -> float | None:
        return own if own is not None else typed

    return dict(speed_min=pick(aircraft.speed_min, kind.speed_min if kind else None),
                speed_max=pick(aircraft.speed_max, kind.speed_max if kind else None),
                acceleration_max=pick(aircraft.acceleration_max, kind.acceleration if kind else None),
                deceleration_max=pick(aircraft.deceleration_max, kind.deceleration if kind else None),
                bank_angle_max=pick(aircraft.bank_angle_max, kind.bank if kind else None))


def aircraft_rows(scenario: Scenario, aircraft: list[AircraftSpec], spawn_time: float = 0.0) -> World:
    """World rows for aircraft specs (already validated against the scenario)."""
    if not aircraft:
        return empty_world()
    units = Units(scenario.units)
    n = len(aircraft)
    position = np.array([[a.x, a.y] for a in aircraft], dtype=float)
    heading = units.heading_in([a.heading for a in aircraft])
    target = np.array([[a.target.x, a.target.y] if a.target else [a.x, a.y] for a in aircraft], dtype=float)
    # a moving entity with no target (faulty, moving obstacle): its straight line ends where its
    # initial heading is well past the sector edge, so max_deviation measures how far it strayed from that line
    for i, a in enumerate(aircraft):
        if a.target is None and a.mode in ("faulty", "moving_obstacle") and a.speed > 0:
            direction = np.array([math.cos(heading[i]), math.sin(heading[i])])
            along = float(position[i] @ direction)
            reach = -along + math.sqrt(along * along - float(position[i] @ position[i]) + (1.5 * scenario.sector_radius) ** 2)
            target[i] = position[i] + reach * direction
    bearing = np.arctan2(target[:, 1] - position[:, 1], target[:, 0] - position[:, 0])
    target_heading = np.array([float(units.heading_in(a.target.heading)) if a.target and a.target.heading is not None
                               else bearing[i] for i, a in enumerate(aircraft)])
    modes = [MODE_BY_NAME[a.mode or "normal"] for a in aircraft]
    profile = [Profile.AIRCRAFT if (a.profile or scenario.profile) == "aircraft" else Profile.UNICYCLE for a in aircraft]
    speed = units.speed_in([a.speed for a in aircraft])
    initial = np.where(np.array(modes) == Mode.OBSTACLE, 0.0, speed)
    own = [aircraft_envelope(a) for a in aircraft]

    def column(key: str, convert) -> np.ndarray:
        return np.array([np.nan if e[key] is None else float(convert(e[key])) for e in own])
    return make_rows(
        n, callsign=[a.callsign for a in aircraft], position=position,
        heading=heading, radius=[a.radius for a in aircraft],
        priority=[a.priority for a in aircraft], mode=modes, target=target, target_heading=target_heading,
        desired_speed=np.maximum(speed, 1e-12), speed=initial,
        arrival_radius=[a.arrival_radius or default_arrival_radius(scenario, a) for a in aircraft],
        profile=profile, exit_on_arrival=[a.on_arrival == "exit" for a in aircraft], spawn_time=spawn_time,
        envelope_speed_min=column("speed_min", units.speed_in), envelope_speed_max=column("speed_max", units.speed_in),
        envelope_accel=column("acceleration_max", units.speed_in),
        envelope_decel=column("deceleration_max", units.speed_in), envelope_bank=column("bank_angle_max", math.radians))


def build_simulation(scenario: Scenario) -> Simulation:
    """A ready-to-step Simulation of a validated scenario (t = 0)."""
    scheduled = [ScheduledChange(time=e.t, callsign=e.callsign, priority=e.priority,
                                 mode=None if e.mode is None else MODE_BY_NAME[e.mode]) for e in scenario.events]
    return Simulation(world=aircraft_rows(scenario, scenario.aircraft), config=step_config(scenario), scheduled=scheduled)
