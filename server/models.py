"""Pydantic models of the REST API: every request body and every response body.

Owns the wire format only.  Request models forbid unknown keys and NaN/inf (``Strict``), so a bad
body is rejected with 422 naming the field before the service sees it; response models use
``float | None`` wherever a value can be undefined (JSON has no NaN).  Units are the scenario's
display units (atc: nm, kt, degrees clockwise from north; unitless: plain numbers, degrees CCW
from +x).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from nav_core.scenario import AircraftSpec

ModeName = Literal["normal", "faulty", "emergency", "obstacle", "moving_obstacle"]
StatusName = Literal["active", "holding"]
Finite = Annotated[float, Field(allow_inf_nan=False)]
PositiveFinite = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFinite = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Priority = Annotated[int, Field(strict=True, ge=0, le=1000, description="priority class: 0 = uncontrolled, 1..1000")]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# ---------------------------------------------------------------------------- errors
class Problem(BaseModel):
    field: str = Field(description="the offending field, e.g. 'priority', 'target.x', 'aircraft[3].speed'")
    message: str


class ErrorBody(BaseModel):
    detail: list[Problem]


# ---------------------------------------------------------------------------- requests
class Point(Strict):
    x: Finite
    y: Finite


class AircraftPatch(Strict):
    """The operator's lever.  {"priority": 0} or {"priority": 0, "mode": "emergency"} declares an
    emergency; a class >= 1 returns the aircraft to normal NF control."""

    priority: Priority | None = None
    mode: ModeName | None = None
    target: Point | None = None
    speed: NonNegativeFinite | None = Field(default=None, description="desired speed, display units")


class SpawnRequest(AircraftSpec):
    """A new aircraft (same fields and rules as a scenario's aircraft entry)."""


class ControllerPatch(Strict):
    k: Annotated[float, Field(ge=1, allow_inf_nan=False)] | None = None
    coop_threshold: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] | None = None
    coop_max: NonNegativeFinite | None = None
    eps: PositiveFinite | None = None
    eps_omega: PositiveFinite | None = None
    k_phi: PositiveFinite | None = None


class SimulationPatch(Strict):
    speed: PositiveFinite | Literal["max"] | None = Field(default=None, description="real-time factor, or 'max'")
    dt: PositiveFinite | None = Field(default=None, description="time step, s")
    controller: ControllerPatch | None = None


class StepRequest(Strict):
    count: Annotated[int, Field(strict=True, ge=1, le=10_000)] = 1


class LoadRequest(Strict):
    """Exactly one of ``scenario`` (a name from GET /api/scenarios) or ``inline`` (a scenario body)."""

    scenario: Annotated[str, Field(min_length=1, max_length=200)] | None = None
    inline: dict[str, Any] | None = None
    paused: bool | None = Field(default=None, description="start paused (true) or playing (false); default: keep")


# ---------------------------------------------------------------------------- responses
class Health(BaseModel):
    status: Literal["ok"]
    step: int
    time: float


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
    warnings: list[Problem] = Field(default_factory=list, description="what the scenario's sensing range "
                                         "cannot promise for its envelope (nav_core.feasibility)")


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
