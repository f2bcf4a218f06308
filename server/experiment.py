"""Experiment files for `nfatc batch`: the pydantic schema, the traffic families, and the expansion
of an experiment into its (cell, replicate) run specs with deterministic ids and seeds.

Owns :class:`Experiment` (one YAML file: a base -- a scenario file or a seeded traffic family with its
parameters -- times a grid and/or a list of parameter cases times ``replicates`` seeds, and what to
record), :data:`FAMILIES` (the family name -> its parameter model and its nav_core.generator builder),
:func:`load_experiment` (file -> validated experiment, or :class:`ExperimentError` naming the field),
:func:`expand` (experiment -> sorted list of :class:`RunSpec`) and :func:`build_run_scenario`
(run spec -> the validated Scenario the run flies; also the scenario written for a failing run).

A cell is one combination of parameter values.  Parameter names: the family's own (``n_aircraft``,
``sector_radius``, ...; see each ``*Params`` model), the run parameters of :class:`RunParams`
(``duration``, ``dt``, ``envelope``, ``law``, ``classes``), and dotted overrides of the scenario's
controller and limits (``controller.k``, ``limits.turn_rate_max``), validated against
:class:`nav_core.scenario.ControllerSpec` / :class:`~nav_core.scenario.LimitsSpec`.

Determinism: a cell's id is a hash of its canonical content (base, normalised parameters, experiment
seed, seeding rule), so ids do not depend on the order of the grid and a grown grid keeps the ids
(and results) of the cells it already had; a run's id is ``<cell id>-<replicate>``; its seed comes from
``numpy.random.SeedSequence([experiment seed, cell hash, replicate])`` (``paired: true``:
``[experiment seed, replicate]``, the same traffic seeds in every cell).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Callable, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, model_validator

from nav_core import generator
from nav_core.scenario import (DT_MAX, DT_MIN, MAX_DURATION, ControllerSpec, LimitsSpec, Scenario, ScenarioError,
                               load_scenario, parse_scenario, problems_of)

MAX_RUNS = 1_000_000          # runs one experiment may expand to
MAX_FAMILY_AIRCRAFT = 20_000  # aircraft one generated scenario may hold
FAILURE_KINDS = ("los", "stuck", "error")


class ExperimentError(ValueError):
    """A malformed experiment: ``field`` names the place (``grid.n_aircraft[2]``), ``message`` the problem."""

    def __init__(self, field: str, message: str, source: str | None = None):
        self.field, self.message, self.source = field, message, source
        super().__init__(f"{source + ': ' if source else ''}{field}: {message}")


class StrictModel(BaseModel):
    """No unknown keys, no NaN/inf, no coercion (YAML numbers stay numbers, "1" is not 1)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


Count = Annotated[int, Field(ge=1, le=MAX_FAMILY_AIRCRAFT)]
Length = Annotated[float, Field(gt=0, le=1e5)]
Knots = Annotated[float, Field(gt=0, le=1e4)]
KnotsRange = Annotated[tuple[Knots, Knots], Strict(False)]   # a YAML list [low, high]
Seconds = Annotated[float, Field(ge=0, le=MAX_DURATION)]
Classes = Annotated[tuple[Annotated[int, Field(ge=1, le=1000)], ...], Strict(False), Field(min_length=1)]


def _ordered(pair: tuple[float, float], name: str) -> None:
    if pair[0] > pair[1]:
        raise ValueError(f"{name}: the low end must be <= the high end")


# --------------------------------------------------------------------------- family parameters
class SectorParams(StrictModel):
    """``sector`` (generator.random_sector): entry fixes in the band 0.35..0.9 R_w, exits across the
    sector; the single-class sector (add ``classes`` for mixed classes).  ``density`` (aircraft per
    1000 nm^2 of the sector disc) instead of ``n_aircraft`` gives n = round(density pi R_w^2 / 1000)."""

    n_aircraft: Count | None = None          # default 20
    density: Annotated[float, Field(gt=0, le=1000)] | None = None
    sector_radius: Length = 60.0
    sensing_range: Length = 20.0
    radius: Length = 2.5
    speed_kt: Knots = 450.0
    speed_spread_kt: Annotated[float, Field(ge=0, le=1e3)] = 30.0
    on_arrival: Literal["exit", "hold"] = "exit"
    clear_seconds: Seconds = 60.0            # no pair predicted within 2 r within this time at t = 0

    @model_validator(mode="after")
    def _count(self) -> "SectorParams":
        if self.n_aircraft is not None and self.density is not None:
            raise ValueError("give n_aircraft or density, not both")
        return self

    def count(self) -> int:
        if self.density is None:
            return self.n_aircraft or 20
        return max(1, round(self.density * math.pi * self.sector_radius ** 2 / 1000.0))


class FaultyParams(StrictModel):
    """``faulty`` (generator.faulty_sector): the sector plus faulty crossers (class 0, straight lines)."""

    n_aircraft: Count = 40
    crossers: Annotated[int, Field(ge=0, le=1000)] | None = None    # default: 2..4 at random
    crosser_speed_kt: KnotsRange = (400.0, 500.0)
    clear_time: Seconds = 60.0
    sector_radius: Length = 60.0
    sensing_range: Length = 20.0
    radius: Length = 2.5

    @model_validator(mode="after")
    def _range(self) -> "FaultyParams":
        _ordered(self.crosser_speed_kt, "crosser_speed_kt")
        return self


class EmergencyParams(StrictModel):
    """``emergency`` (generator.emergency_sector): the sector plus scheduled mid-run emergencies at
    times uniform in ``window`` (s)."""

    n_aircraft: Count = 40
    emergencies: Annotated[int, Field(ge=0, le=1000)] | None = None  # default: 1..3 at random
    window: Annotated[tuple[Seconds, Seconds], Strict(False)] = (60.0, 600.0)
    sector_radius: Length = 60.0
    sensing_range: Length = 20.0
    radius: Length = 2.5

    @model_validator(mode="after")
    def _range(self) -> "EmergencyParams":
        _ordered(self.window, "window")
        return self


class MatchedParams(StrictModel):
    """``matched`` (generator.matched_traffic): own entry-exit chords, sector 60 sqrt(N/50) nm, fixes
    on the ring R - 5 nm, 250..450 kt (the layout of the BlueSky comparison)."""

    n_aircraft: Count = 50
    sector_radius: Length | None = None      # default 60 sqrt(n / 50) nm
    fix_inset: Annotated[float, Field(ge=0, le=1e4)] = 5.0
    speed_kt: KnotsRange = (250.0, 450.0)
    radius: Length = 2.5
    arrival_radius: Length = 5.0
    min_distance: Annotated[float, Field(ge=0, le=1e4)] = 7.5
    clear_time: Seconds = 60.0
    sensing_range: Length = 20.0

    @model_validator(mode="after")
    def _range(self) -> "MatchedParams":
        _ordered(self.speed_kt, "speed_kt")
        return self


class DenseParams(StrictModel):
    """``dense`` (generator.dense_traffic): matched chords at a fixed ``density`` (aircraft per
    1000 nm^2), the sector growing with sqrt(n)."""

    n_aircraft: Count = 200
    density: Annotated[float, Field(gt=0, le=1000)] = generator.DENSE_DENSITY * 1000.0
    speed_kt: KnotsRange = (420.0, 480.0)
    min_distance: Annotated[float, Field(ge=0, le=1e4)] = 7.5
    clear_time: Seconds = 60.0
    sensing_range: Length = 20.0
    radius: Length = 2.5

    @model_validator(mode="after")
    def _range(self) -> "DenseParams":
        _ordered(self.speed_kt, "speed_kt")
        return self


class HoldingParams(StrictModel):
    """``holding`` (generator.holding_scene): the paper's random scene, unitless unicycles that hold
    at their targets; ``priorities``: the classes drawn uniformly (the paper's 1, 2, 3)."""

    n_aircraft: Count = 30
    sector_radius: Length = 20.0
    sensing_range: Length = 3.0
    radius: Length = 0.5
    speed: Knots = 1.0
    arrival_radius: Length = 1.0
    priorities: Classes = (1, 2, 3)


class HoldingAircraftParams(StrictModel):
    """``holding_aircraft`` (generator.holding_aircraft): the holding scene in ATC units (R_w 100 nm)."""

    n_aircraft: Count = 30
    sector_radius: Length = 100.0
    sensing_range: Length = 20.0
    radius: Length = 2.5
    speed_kt: Knots = 450.0
    priorities: Classes = (1, 2, 3)


class CircleParams(StrictModel):
    """``circle`` (generator.antipodal_circle): n agents on an exact antipodal circle; the seed only
    rotates the picture.  Lengths and speeds default by ``units`` (see the generator)."""

    n_aircraft: Annotated[int, Field(ge=2, le=MAX_FAMILY_AIRCRAFT, multiple_of=2)] = 8
    units: Literal["unitless", "atc"] = "unitless"
    circle_radius: Length | None = None
    sector_radius: Length | None = None
    sensing_range: Length | None = None
    radius: Length | None = None
    speed: Knots | None = None


class CrossingParams(StrictModel):
    """``crossing`` (generator.crossing_pair): two aircraft crossing at 90 deg, meeting together."""

    distance: Length = 50.0
    speed_kt: Knots = 450.0
    sector_radius: Length = 60.0
    sensing_range: Length = 20.0
    radius: Length = 2.5


@dataclass(frozen=True)
class Family:
    """A seeded traffic family: its parameter model and its builder (params, seed) -> Scenario."""

    name: str
    params: type[StrictModel]
    build: Callable[[Any, int], Scenario]


def _sector(p: SectorParams, seed: int) -> Scenario:
    return generator.random_sector(p.count(), seed, sector_radius=p.sector_radius, sensing_range=p.sensing_range,
                                   radius=p.radius, speed_kt=p.speed_kt, speed_spread_kt=p.speed_spread_kt,
                                   on_arrival=p.on_arrival, clear_seconds=p.clear_seconds, duration=1500.0)


def _faulty(p: FaultyParams, seed: int) -> Scenario:
    return generator.faulty_sector(p.n_aircraft, seed, crossers=p.crossers, sector_radius=p.sector_radius,
                                   sensing_range=p.sensing_range, radius=p.radius,
                                   crosser_speed_kt=p.crosser_speed_kt, clear_time=p.clear_time)


def _emergency(p: EmergencyParams, seed: int) -> Scenario:
    return generator.emergency_sector(p.n_aircraft, seed, emergencies=p.emergencies, window=p.window,
                                      sector_radius=p.sector_radius, sensing_range=p.sensing_range, radius=p.radius)


def _matched(p: MatchedParams, seed: int) -> Scenario:
    return generator.matched_traffic(p.n_aircraft, seed, sector_radius=p.sector_radius, fix_inset=p.fix_inset,
                                     speed_kt=p.speed_kt, radius=p.radius, arrival_radius=p.arrival_radius,
                                     min_distance=p.min_distance, clear_time=p.clear_time,
                                     sensing_range=p.sensing_range)


def _dense(p: DenseParams, seed: int) -> Scenario:
    return generator.dense_traffic(p.n_aircraft, seed, density=p.density / 1000.0, sensing_range=p.sensing_range,
                                   radius=p.radius, speed_kt=p.speed_kt, min_distance=p.min_distance,
                                   clear_time=p.clear_time)


def _holding(p: HoldingParams, seed: int) -> Scenario:
    return generator.holding_scene(p.n_aircraft, seed, sector_radius=p.sector_radius, sensing_range=p.sensing_range,
                                   radius=p.radius, speed=p.speed, arrival_radius=p.arrival_radius,
                                   priorities=p.priorities)


def _holding_aircraft(p: HoldingAircraftParams, seed: int) -> Scenario:
    return generator.holding_aircraft(p.n_aircraft, seed, sector_radius=p.sector_radius,
                                      sensing_range=p.sensing_range, radius=p.radius, speed_kt=p.speed_kt,
                                      priorities=p.priorities)


def _circle(p: CircleParams, seed: int) -> Scenario:
    return generator.antipodal_circle(p.n_aircraft, seed, units=p.units, circle_radius=p.circle_radius,
                                      sector_radius=p.sector_radius, sensing_range=p.sensing_range, radius=p.radius,
                                      speed=p.speed)


def _crossing(p: CrossingParams, seed: int) -> Scenario:
    return generator.crossing_pair(seed, distance=p.distance, speed_kt=p.speed_kt, sector_radius=p.sector_radius,
                                   sensing_range=p.sensing_range, radius=p.radius)


FAMILIES: dict[str, Family] = {f.name: f for f in [
    Family("sector", SectorParams, _sector),
    Family("faulty", FaultyParams, _faulty),
    Family("emergency", EmergencyParams, _emergency),
    Family("matched", MatchedParams, _matched),
    Family("dense", DenseParams, _dense),
    Family("holding", HoldingParams, _holding),
    Family("holding_aircraft", HoldingAircraftParams, _holding_aircraft),
    Family("circle", CircleParams, _circle),
    Family("crossing", CrossingParams, _crossing),
]}


class RunParams(StrictModel):
    """Parameters of any run, whatever its base: the run length, the time step, a named flight
    envelope (nav_core.generator.ENVELOPES, ATC only), the controller law, and ``classes``: the
    controlled aircraft re-dealt among classes in exact shares ({class: share}, generator.with_classes)."""

    duration: Annotated[float, Field(ge=DT_MIN, le=MAX_DURATION)] | None = None
    dt: Annotated[float, Field(ge=DT_MIN, le=DT_MAX)] | None = None
    envelope: Literal[tuple(generator.ENVELOPES)] | None = None  # type: ignore[valid-type]
    law: Literal["envelope", "paper"] | None = None
    classes: dict[Annotated[int, Strict(False), Field(ge=1, le=1000)],
                  Annotated[float, Field(gt=0, le=1e6)]] | None = None


RUN_PARAMETERS = tuple(RunParams.model_fields)
OVERRIDE_SECTIONS: dict[str, type[BaseModel]] = {"controller": ControllerSpec, "limits": LimitsSpec}


# --------------------------------------------------------------------------- the experiment file
class BaseSpec(StrictModel):
    """What every run starts from: ``family`` (a key of FAMILIES) or ``scenario`` (a bundled name or
    a path, relative to the experiment file), and the parameters common to every cell."""

    family: str | None = None
    scenario: str | None = None
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _one(self) -> "BaseSpec":
        if (self.family is None) == (self.scenario is None):
            raise ValueError("give exactly one of family or scenario")
        if self.family is not None and self.family not in FAMILIES:
            raise ValueError(f"unknown family {self.family!r} (known: {', '.join(FAMILIES)})")
        return self


class RecordSpec(StrictModel):
    """Besides the one-row-per-run summary: ``aircraft`` one row per aircraft per run;
    ``trajectory_every`` a trajectory sample of every aircraft in the world every so many seconds
    (None: no trajectories)."""

    aircraft: bool = True
    trajectory_every: Annotated[float, Field(gt=0, le=MAX_DURATION)] | None = None


class Experiment(StrictModel):
    name: Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_\-]+$")]
    description: Annotated[str, Field(max_length=4000)] = ""
    seed: Annotated[int, Field(ge=0, lt=2 ** 63)] = 0
    replicates: Annotated[int, Field(ge=1, le=MAX_RUNS)] = 1
    paired: bool = False           # True: replicate k has the same traffic seed in every cell
    base: BaseSpec
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(default_factory=dict)
    cases: list[dict[str, Any]] = Field(default_factory=list)
    stop_when_done: bool = True    # end a run once every controlled aircraft and emergency is done
    record: RecordSpec = Field(default_factory=RecordSpec)
    failures: list[Literal[FAILURE_KINDS]] = Field(default_factory=lambda: list(FAILURE_KINDS))  # type: ignore[valid-type]


# --------------------------------------------------------------------------- run specs
@dataclass(frozen=True)
class RunSpec:
    """One run: everything a worker needs (plain data, picklable, no file access)."""

    run_id: str
    cell_id: str
    cell_index: int               # the cell's position in the experiment file's order
    cell_label: str               # the varied parameters, "n_aircraft=20, envelope=tight" ("base" if none)
    replicate: int
    seed: int
    experiment: str
    family: str | None
    base_scenario: dict[str, Any] | None   # the scenario base, as validated JSON data
    params: dict[str, Any]        # the cell's parameters, normalised JSON values
    stop_when_done: bool
    record_aircraft: bool
    trajectory_every: float | None
    failures: tuple[str, ...]


def canonical_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _digest(value: Any) -> str:
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()


def normalise_parameter(family: str | None, name: str, value: Any) -> Any:
    """The parameter's value validated by its model and dumped as JSON (so 60 and 60.0 are one
    value); ValueError with the reason for an unknown name or a bad value."""
    if "." in name:
        section, _, key = name.partition(".")
        model = OVERRIDE_SECTIONS.get(section)
        if model is None or key not in model.model_fields:
            known = ", ".join(f"{s}.<{'|'.join(m.model_fields)}>" for s, m in OVERRIDE_SECTIONS.items())
            raise ValueError(f"unknown parameter (dotted overrides: {known})")
    elif name in RUN_PARAMETERS:
        model, key = RunParams, name
    else:
        model, key = (FAMILIES[family].params if family else None), name
        if model is None or key not in model.model_fields:
            known = list(model.model_fields) if model is not None else []
            raise ValueError(f"unknown parameter{' of family ' + family if family else ' of a scenario base'} "
                             f"(known: {', '.join([*known, *RUN_PARAMETERS, 'controller.*', 'limits.*'])})")
    try:
        checked = model.model_validate({key: value})
    except ValidationError as error:
        raise ValueError("; ".join(p["message"] for p in problems_of(error))) from None
    return checked.model_dump(mode="json", include={key})[key]


def _split(params: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any], dict[str, dict[str, Any]]]:
    """(family parameters, run parameters, {section: overrides}) of a cell's parameters."""
    family: dict[str, Any] = {}
    run: dict[str, Any] = {}
    overrides: dict[str, dict[str, Any]] = {section: {} for section in OVERRIDE_SECTIONS}
    for name, value in params.items():
        if "." in name:
            section, _, key = name.partition(".")
            overrides[section][key] = value
        elif name in RUN_PARAMETERS:
            run[name] = value
        else:
            family[name] = value
    return family, run, overrides


def _check_cell(experiment: Experiment, params: dict[str, Any]) -> None:
    """Cross-field checks of one cell (every value is already valid on its own)."""
    family, run, overrides = _split(params)
    try:
        if experiment.base.family is not None:
            FAMILIES[experiment.base.family].params.model_validate(family)
        RunParams.model_validate(run)
        for section, values in overrides.items():
            OVERRIDE_SECTIONS[section].model_validate(values)
    except ValidationError as error:
        raise ValueError("; ".join(p["message"] for p in problems_of(error))) from None


def _seed(experiment: Experiment, cell_hash: str, replicate: int) -> int:
    entropy = [experiment.seed, replicate] if experiment.paired else [experiment.seed, int(cell_hash[:16], 16), replicate]
    return int(np.random.SeedSequence(entropy).generate_state(1, dtype=np.uint32)[0])


def _label(value: Any) -> str:
    return value if isinstance(value, str) else canonical_json(value)


def expand(experiment: Experiment, base_scenario: Scenario | None = None) -> list[RunSpec]:
    """Every (cell, replicate) of the experiment, sorted by run id.  ``base_scenario``: the loaded
    scenario of a scenario base (see :func:`load_experiment`).  ExperimentError naming the field on a
    bad parameter, a duplicate cell or too many runs."""
    family = experiment.base.family
    if experiment.base.scenario is not None and base_scenario is None:
        raise ExperimentError("base.scenario", "not loaded (use load_experiment)")

    def normalised(field: str, name: str, value: Any) -> Any:
        try:
            return normalise_parameter(family, name, value)
        except ValueError as error:
            raise ExperimentError(field, str(error)) from None

    base = {name: normalised(f"base.params.{name}", name, value) for name, value in experiment.base.params.items()}
    cases = [{name: normalised(f"cases[{i}].{name}", name, value) for name, value in case.items()}
             for i, case in enumerate(experiment.cases)] or [{}]
    axes = [[normalised(f"grid.{name}[{j}]", name, value) for j, value in enumerate(values)]
            for name, values in experiment.grid.items()]
    for (name, _), values in zip(experiment.grid.items(), axes):
        if len({canonical_json(v) for v in values}) < len(values):
            raise ExperimentError(f"grid.{name}", "a value is listed twice")
    cells = math.prod(len(a) for a in axes) * len(cases)
    if cells * experiment.replicates > MAX_RUNS:
        raise ExperimentError("replicates", f"{cells} cells x {experiment.replicates} replicates is more than "
                                            f"{MAX_RUNS} runs")
    base_key: Any = family if family is not None else _digest(base_scenario.model_dump(mode="json", exclude_none=True))
    combos: list[dict[str, Any]] = []
    origin: list[str] = []
    for case_index, case in enumerate(cases):
        for point in itertools.product(*axes):
            combos.append({**base, **case, **dict(zip(experiment.grid, point))})
            origin.append(f"cases[{case_index}]" if experiment.cases else "grid")
    varied = [name for name in dict.fromkeys(k for c in combos for k in c)
              if len({canonical_json(c.get(name)) for c in combos}) > 1]
    seen: dict[str, int] = {}
    specs: list[RunSpec] = []
    data = base_scenario.model_dump(mode="json", exclude_none=True) if base_scenario is not None else None
    for index, params in enumerate(combos):
        try:
            _check_cell(experiment, params)
        except ValueError as error:
            raise ExperimentError(origin[index], f"the cell {canonical_json(params)}: {error}") from None
        cell_hash = _digest({"base": base_key, "params": params, "seed": experiment.seed,
                             "paired": experiment.paired, "stop_when_done": experiment.stop_when_done})
        cell_id = f"c{cell_hash[:10]}"
        if cell_id in seen:
            raise ExperimentError(origin[index], f"the cell {canonical_json(params)} is listed twice")
        seen[cell_id] = index
        label = ", ".join(f"{name}={_label(params.get(name))}" for name in varied) or "base"
        for replicate in range(experiment.replicates):
            specs.append(RunSpec(
                run_id=f"{cell_id}-{replicate:04d}", cell_id=cell_id, cell_index=index, cell_label=label,
                replicate=replicate, seed=_seed(experiment, cell_hash, replicate), experiment=experiment.name,
                family=family, base_scenario=data, params=params, stop_when_done=experiment.stop_when_done,
                record_aircraft=experiment.record.aircraft, trajectory_every=experiment.record.trajectory_every,
                failures=tuple(experiment.failures)))
    return sorted(specs, key=lambda spec: spec.run_id)


def varied_parameters(specs: list[RunSpec]) -> list[str]:
    """The parameters that take more than one value over the specs, in first-seen order."""
    names = dict.fromkeys(k for s in specs for k in s.params)
    return [n for n in names if len({canonical_json(s.params.get(n)) for s in specs}) > 1]


# --------------------------------------------------------------------------- loading
def _field(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else ("." if out else "") + str(part)
    return out or "experiment"


def parse_experiment(data: Any, source: str | None = None) -> Experiment:
    """Validate parsed YAML into an Experiment; ExperimentError naming the first bad field."""
    if not isinstance(data, dict):
        raise ExperimentError("experiment", "must be a mapping of keys to values", source)
    try:
        return Experiment.model_validate(data)
    except ValidationError as error:
        item = error.errors()[0]
        message = "unknown key" if item["type"] == "extra_forbid" or item["type"] == "extra_forbidden" \
            else item["msg"].removeprefix("Value error, ")
        raise ExperimentError(_field(tuple(item["loc"])), message, source) from None


def load_experiment(path: str | Path) -> tuple[Experiment, Scenario | None]:
    """An experiment file and, for a scenario base, its scenario (a bundled name, or a path relative
    to the experiment file).  ExperimentError naming the field on any problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ExperimentError("experiment", f"cannot read {path}: {error}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "file"
        raise ExperimentError(where, f"not valid YAML ({getattr(error, 'problem', error)})", path.name) from None
    experiment = parse_experiment(data, path.name)
    scenario = None
    if experiment.base.scenario is not None:
        relative = path.parent / experiment.base.scenario
        try:
            scenario = load_scenario(relative if relative.exists() else experiment.base.scenario)
        except ScenarioError as error:
            raise ExperimentError("base.scenario", str(error), path.name) from None
    return experiment, scenario


def bundled_experiments() -> dict[str, Path]:
    """The experiment files shipped under scenarios/experiments, by stem."""
    folder = Path(__file__).resolve().parent.parent / "scenarios" / "experiments"
    return {p.stem: p for p in sorted(folder.glob("*.yaml"))}


def resolve_experiment_path(name_or_path: str) -> Path:
    """A path as given, or a bundled experiment by name."""
    path = Path(name_or_path)
    if not path.exists() and name_or_path in bundled_experiments():
        return bundled_experiments()[name_or_path]
    return path


# --------------------------------------------------------------------------- the scenario of a run
def build_run_scenario(spec: RunSpec) -> Scenario:
    """The validated scenario of one run: the family built with the run's seed (or the scenario
    base), then ``classes``, ``envelope`` / ``law``, the controller and limits overrides, ``duration``
    and ``dt``; named ``<experiment>_<run id>``.  Raises what the generator or the schema raises."""
    family_params, run_params, overrides = _split(spec.params)
    run = RunParams.model_validate(run_params, strict=False)
    if spec.family is not None:
        family = FAMILIES[spec.family]
        scenario = family.build(family.params.model_validate(family_params, strict=False), spec.seed)
    else:
        scenario = parse_scenario(spec.base_scenario)
    if run.classes:
        scenario = generator.with_classes(scenario, run.classes, spec.seed)
    if run.envelope is not None:
        scenario = generator.with_envelope(scenario, run.envelope, run.law)
    data = scenario.model_dump(mode="json", exclude_none=True)
    if run.law is not None:
        data.setdefault("controller", {})["law"] = run.law
    for section, values in overrides.items():
        if values:
            data[section] = {**data.get(section, {}), **values}
    if run.duration is not None:
        data["duration"] = run.duration
    if run.dt is not None:
        data["dt"] = run.dt
    data["name"] = f"{spec.experiment}_{spec.run_id}"
    where = f"family {spec.family}" if spec.family else f"scenario {scenario.name}"
    data["description"] = (f"nfatc batch {spec.experiment}, run {spec.run_id} ({where}, seed {spec.seed}, "
                           f"{spec.cell_label}). " + data.get("description", ""))[:4000]
    return parse_scenario(data)
