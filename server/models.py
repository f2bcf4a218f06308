"""Pydantic models of the REST API: every request body and every response body.

Owns the wire format only.  Request models forbid unknown keys and NaN/inf (``Strict``), so a bad
body is rejected with 422 naming the field before the service sees it; response models use
``float | None`` wherever a value can be undefined (JSON has no NaN).  Units are the scenario's
display units (atc: nm, kt, degrees clockwise from north; unitless: plain numbers, degrees CCW
from +x).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from nav_core.scenario import (DT_MAX, DT_MIN, AircraftSpec, ControllerSpec, Coordinate, PositiveSpeed, PriorityClass,
                               Strict, integral_number)

ModeName = Literal["normal", "faulty", "emergency", "obstacle", "moving_obstacle"]
StatusName = Literal["active", "holding"]
Priority = Annotated[PriorityClass, Field(description="priority class: 0 = uncontrolled, 1..1000")]
SPEED_FACTOR_MIN, SPEED_FACTOR_MAX = 1e-3, 1e4     # real-time factors the runner can pace
MAX_STEP_COUNT = 10_000
AT_LEAST_ONE = {"minProperties": 1}                 # a PATCH must change something (in the schema too)


def _optional_without_null(schema: dict[str, Any]) -> None:
    """Schema of a partial body: an optional field may be left out, but not sent as null."""
    for prop in schema.get("properties", {}).values():
        branches = prop.get("anyOf")
        if branches and {"type": "null"} in branches:
            rest = [b for b in branches if b != {"type": "null"}]
            del prop["anyOf"]
            if len(rest) == 1:
                prop.update(rest[0])
            else:
                prop["anyOf"] = rest
        if prop.get("default", 0) is None:
            del prop["default"]


def _not_null(value: Any, info: ValidationInfo) -> Any:
    if value is None:
        raise ValueError("must not be null (leave the field out to keep it)")
    return value


class PartialBody(Strict):
    """A body whose fields are all optional: leave a field out to keep it; null and {} are refused, as in
    the schema (``minProperties: 1``, no null branch)."""

    _reject_null = field_validator("*", mode="before")(_not_null)

    @model_validator(mode="before")
    @classmethod
    def _something(cls, data: Any) -> Any:
        if isinstance(data, dict) and not data:
            raise ValueError(f"give at least one of {', '.join(cls.model_fields)}")
        return data


def _partial_schema(schema: dict[str, Any]) -> None:
    _optional_without_null(schema)
    schema.update(AT_LEAST_ONE)


def _field_of(spec: type[BaseModel], name: str) -> Any:
    """The annotation of one ControllerSpec field, made optional: one source for bounds and meaning."""
    info = spec.model_fields[name]
    return Annotated[info.annotation, *info.metadata] if info.metadata else info.annotation


# ---------------------------------------------------------------------------- errors
class Problem(BaseModel):
    field: str = Field(description="the offending field, e.g. 'priority', 'target.x', 'aircraft[3].speed'")
    message: str


class ErrorBody(BaseModel):
    detail: list[Problem]


# every error a route can answer with, so that clients generated from the OpenAPI schema know them all
ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorBody, "description": "the body is not a JSON document (bad bytes, too deep, too long a number)"},
    401: {"model": ErrorBody, "description": "a mutation without the operator token (when one is required)"},
    403: {"model": ErrorBody, "description": "a mutation from a page whose Origin is not allowed"},
    404: {"model": ErrorBody, "description": "unknown callsign, scenario or run"},
    409: {"model": ErrorBody, "description": "duplicate, overlap, name taken, a limit reached"},
    413: {"model": ErrorBody, "description": "request body larger than the limit"},
    415: {"model": ErrorBody, "description": "a mutation that is not JSON and carries no token (cross-site form)"},
    422: {"model": ErrorBody, "description": "an invalid value (names the field)"},
    503: {"model": ErrorBody, "description": "the simulation did not take the command in time; nothing changed"},
}


# ---------------------------------------------------------------------------- requests
class Point(Strict):
    x: Coordinate
    y: Coordinate


# AircraftPatch's rule, in JSON Schema: a class-0 mode goes with priority 0, normal with a class >= 1
PATCH_RULES = {"allOf": [
    {"if": {"required": ["mode"], "properties": {"mode": {"enum": ["faulty", "emergency", "obstacle", "moving_obstacle"]}}},
     "then": {"properties": {"priority": {"const": 0}}}},
    {"if": {"required": ["mode"], "properties": {"mode": {"const": "normal"}}},
     "then": {"properties": {"priority": {"minimum": 1}}}},
]}


def _patch_schema(schema: dict[str, Any]) -> None:
    _partial_schema(schema)
    schema.update(PATCH_RULES)


class AircraftPatch(PartialBody):
    """The operator's lever.  {"priority": 0} or {"priority": 0, "mode": "emergency"} declares an
    emergency; a class >= 1 returns the aircraft to normal NF control.  At least one field."""

    model_config = ConfigDict(json_schema_extra=_patch_schema)

    priority: Priority | None = None
    mode: ModeName | None = None
    target: Point | None = None
    speed: PositiveSpeed | None = Field(default=None, description="desired speed u_d, display units")


CLASS0_MODES_WITHOUT_FIX = ["faulty", "obstacle", "moving_obstacle"]
# AircraftSpec's cross-field rules, in JSON Schema (OpenAPI 3.1) so generated clients know them:
# a faulty aircraft or an obstacle is class 0 and needs no fix; everything else needs a target and a
# speed > 0, an emergency is class 0 and normal control class >= 1.
SPAWN_RULES = {"allOf": [{
    "if": {"required": ["mode"], "properties": {"mode": {"enum": CLASS0_MODES_WITHOUT_FIX}}},
    "then": {"required": ["priority"], "properties": {"priority": {"const": 0}}},
    "else": {"required": ["target"], "properties": {"speed": {"exclusiveMinimum": 0}}, "allOf": [
        {"if": {"required": ["mode"], "properties": {"mode": {"const": "emergency"}}},
         "then": {"required": ["priority"], "properties": {"priority": {"const": 0}}}},
        {"if": {"anyOf": [{"not": {"required": ["mode"]}}, {"properties": {"mode": {"const": "normal"}}}]},
         "then": {"properties": {"priority": {"minimum": 1}}}},
    ]},
}]}


def _spawn_schema(schema: dict[str, Any]) -> None:
    _optional_without_null(schema)
    schema.update(SPAWN_RULES)


class SpawnRequest(AircraftSpec):
    """A new aircraft (same fields and rules as a scenario's aircraft entry)."""

    model_config = ConfigDict(json_schema_extra=_spawn_schema)

    _reject_null = field_validator("*", mode="before")(_not_null)


class ControllerPatch(PartialBody):
    """Controller gains to change (the bounds are the scenario file's, nav_core.scenario.ControllerSpec)."""

    model_config = ConfigDict(json_schema_extra=_partial_schema)

    k: _field_of(ControllerSpec, "k") | None = None
    coop_threshold: _field_of(ControllerSpec, "coop_threshold") | None = None
    coop_max: _field_of(ControllerSpec, "coop_max") | None = None
    eps: _field_of(ControllerSpec, "eps") = None
    eps_omega: _field_of(ControllerSpec, "eps_omega") | None = None
    k_phi: _field_of(ControllerSpec, "k_phi") | None = None


class SimulationPatch(PartialBody):
    """Speed, time step and/or controller gains.  At least one field."""

    model_config = ConfigDict(json_schema_extra=_partial_schema)

    speed: Annotated[float, Field(ge=SPEED_FACTOR_MIN, le=SPEED_FACTOR_MAX, allow_inf_nan=False)] | Literal["max"] \
        | None = Field(default=None, description="real-time factor, or 'max'")
    dt: Annotated[float, Field(ge=DT_MIN, le=DT_MAX, allow_inf_nan=False)] | None = Field(
        default=None, description="time step, s")
    controller: ControllerPatch | None = None


class StepRequest(Strict):
    count: Annotated[int, Field(strict=True, ge=1, le=MAX_STEP_COUNT), BeforeValidator(integral_number)] = 1


def _load_schema(schema: dict[str, Any]) -> None:
    _optional_without_null(schema)
    schema["oneOf"] = [{"required": ["scenario"]}, {"required": ["inline"]}]


class LoadRequest(Strict):
    """Exactly one of ``scenario`` (a name from GET /api/scenarios) or ``inline`` (a scenario body);
    the route checks that rule (field ``scenario``), the schema states it (``oneOf``)."""

    model_config = ConfigDict(json_schema_extra=_load_schema)
    _reject_null = field_validator("*", mode="before")(_not_null)

    scenario: Annotated[str, Field(min_length=1, max_length=200)] | None = None
    inline: dict[str, Any] | None = None
    paused: bool | None = Field(default=None, description="start paused (true) or playing (false); default: keep")


# ---------------------------------------------------------------------------- responses
class Health(BaseModel):
    status: Literal["ok", "degraded"] = Field(description='"degraded": the runner crashed or is down, or the '
                                              "simulation paused after a failing step (see problems)")
    step: int
    time: float
    problems: list[Problem] = Field(default_factory=list)


class ScenarioInfo(BaseModel):
    name: str
    description: str
    source: Literal["bundled", "uploaded", "stored"]


class PointOut(BaseModel):
    x: float
    y: float


class AircraftState(BaseModel):
    callsign: str
    x: float
    y: float
    heading: float
    speed: float | None
    desired_speed: float | None
    priority: int
    mode: ModeName
    status: StatusName
    radius: float
    target: PointOut
    phi: float | None = Field(description="Phi_i at the last step; null for class 0")
    distance_to_go: float | None
    bound: float | None = Field(description="t_max = 1 / (u_d eps), s")
    time_left: float | None = Field(description="bound - time since spawn (at arrival if holding); null for class 0")
    limited_steps: int
    in_los: bool
    max_deviation: float | None
    path_length: float | None = Field(default=None, description="length flown since spawn")
    progress: float | None = Field(default=None, description="mean closure rate toward the fix / desired speed "
                                   "(1 = straight at u_d); null before any controlled flight")
    stretch: float | None = Field(default=None, description="flown / direct length at arrival; null until arrived")
    unable: bool = Field(default=False, description="in conflict, and its safety filter found no conflict-free "
                         "command at the last step (the envelope law's 'unable' report)")
    stall_count: int = Field(default=0, description="times it was found stalled (no progress toward its fix over "
                             "the stall window)")
    threats: list[str] = Field(description="callsigns in its close threat set (those it yields to)")
    yielding: list[str] = Field(description="callsigns that have it in their close threat set (yield to it)")


class AircraftPatchResult(BaseModel):
    aircraft: AircraftState
    applies_at_step: int = Field(description="the first step computed with the change")


class Removed(BaseModel):
    callsign: str
    step: int


class Counts(BaseModel):
    by_status: dict[str, int]
    by_class: dict[str, int]
    by_mode: dict[str, int]


class Metrics(BaseModel):
    """The run's figures (nav_core.metrics.run_metrics).  Lengths in the scenario's length unit,
    speed changes in ``speed_change_unit`` (kt/s for atc), times in s; null where undefined."""

    los_controlled: int = Field(description="LoS onsets (entries into LoS) of pairs with a controlled aircraft")
    los_uncontrolled: int = Field(description="LoS onsets of class-0-only pairs")
    encounters_controlled: int | None = Field(default=None, description="LoS encounters with a controlled aircraft "
                                              "(one pair's re-entries within 120 s are one encounter)")
    encounters_controlled_controlled: int | None = Field(default=None, description="of those, both controlled")
    encounters_controlled_class0: int | None = Field(default=None, description="of those, against class 0")
    encounters_class0_only: int | None = Field(default=None, description="encounters between class-0 entities")
    deepest_intrusion: float | None = Field(default=None, description="largest r_i + r_j - |q_i - q_j| of an "
                                            "encounter with a controlled aircraft; null without LoS")
    min_clearance: float | None
    arrivals: int
    worst_arrival_ratio: float | None = Field(description="max arrival time / bound")
    progress_median: float | None = Field(default=None, description="median closure rate toward the fix / u_d over "
                                          "controlled aircraft that flew >= 60 s or arrived")
    progress_mean: float | None = None
    stretch_median: float | None = Field(default=None, description="flown / direct path, arrived aircraft")
    stretch_p95: float | None = None
    delay_median: float | None = Field(default=None, description="arrival time - direct length / u_d, s")
    delay_max: float | None = None
    speed_change_p50: float | None = Field(default=None, description="|du/dt| over controlled aircraft-steps")
    speed_change_p99: float | None = None
    speed_change_max: float | None = None
    speed_change_unit: str | None = Field(default=None, description="kt/s (atc) or units/s^2 (unitless)")
    at_bound_share: float | None = Field(default=None, description="steps at a speed or rate bound / steps flown")
    limited_steps_total: int
    limited_aircraft: int | None = None
    max_speed_demand: float | Literal["inf"] | None = Field(
        default=None, description='largest |u_law| / u_d; the string "inf" when the law asked for unbounded speed')
    past_bound: int = Field(description="controlled aircraft flying past their time bound")
    still_flying: int | None = Field(default=None, description="controlled aircraft active, not arrived")
    stalled: int | None = Field(default=None, description="aircraft found stalled at least once")
    stuck: int = Field(description="deprecated alias of still_flying")
    boundary_violations: int | None = None
    last_resort_pair_steps: int | None = Field(default=None, description="pair-steps in which an aircraft with right "
                                               "of way also avoided a lower class that had not got out of its way")
    unable_steps: int | None = Field(default=None, description="aircraft-steps in which the envelope law found no "
                                     "conflict-free command (the aircraft reported it was boxed in)")


class StepCost(BaseModel):
    ms_per_step: float | None
    us_per_agent_step: float | None
    snapshot_ms: float | None


class RunState(BaseModel):
    step: int
    time: float
    running: bool
    speed: float | Literal["max"]
    scenario: str
    error: str | None
    steps_done: int | None = None


class SimulationState(RunState):
    version: int
    dt: float
    units: Literal["atc", "unitless"]
    duration: float
    sector_radius: float
    sensing_range: float
    length_unit: str
    speed_unit: str
    aircraft: int
    counts: Counts
    metrics: Metrics
    controller: dict[str, float]
    step_cost: StepCost
    steps_per_second: float | None
    achieved_rtf: float | None
    lagging: bool
    runner: bool
    runner_error: str | None = Field(default=None, description="the runner's last crash (it restarts, paused), "
                                     "until the next start")
    warnings: list[Problem] = Field(default_factory=list, description="what the scenario's sensing range "
                                         "cannot promise for its envelope (nav_core.feasibility)")
    complete: bool = Field(default=False, description="no aircraft flies to a fix any more (every one "
                           "arrived, exited, left the sector or was removed); the clock runs on until paused")


class EventsPage(BaseModel):
    events: list[dict[str, Any]]
    next_since: int = Field(description="pass as ?since= to get the events after these")


class FieldGrid(BaseModel):
    callsign: str
    step: int
    size: int
    xs: list[float]
    ys: list[float]
    phi: list[list[float | None]] = Field(description="phi[row = y index][column = x index]")


class ViewerInfo(BaseModel):
    port: int | None
