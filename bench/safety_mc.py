"""Safety Monte Carlo of the controller over seeded traffic families (a benchmark, not a test).

The runs go in-process, in parallel over the cores, and are judged by nav_core.metrics.

    python bench/safety_mc.py [--quick] [--json OUT] [--law envelope|paper]
                              [--envelope default|tight|legacy|all] [--families a,b,...]
                              [--runs-scale X] [--runs A=N,B=M] [--workers N]

Every run is one seeded scenario from nav_core.generator, given a flight envelope (ATC families:
nav_core.generator.ENVELOPES, i.e. ``default`` = the schema's ATC defaults, ``tight`` = 1.5 deg/s,
0.5 kt/s up and down, ``legacy`` = unlimited speed changes and bank, 3 deg/s, no roll-in, which with
``--law paper`` is the product as it was before the envelope work) and a controller law, then run with
``Simulation.run(duration, stop_when_done=True)`` (it stops once every controlled aircraft and every
emergency is done).  The figures are nav_core.metrics.summary's (speed changes in display units:
kt/s, or units/s^2 unitless); the step cost is the worker's CPU time (time.process_time) over the run
loop only.  Runs go to a ProcessPoolExecutor (``--workers``, default os.cpu_count()), each worker
single-threaded numpy.

Families (``--families``, comma separated; ``circle`` = circle8,circle12,crossing90; default all):
  single20 single40 single60  random_sector(n, seed): 60 nm sector, r 2.5 nm (5 nm separation), R_s 20 nm,
                     class 1, exit on arrival, 1500 s at dt 1 s
  classes3           the same with 40 aircraft of classes 1-3 mixed
  faulty             40 aircraft + 2-4 faulty crossers (faulty_sector)
  emergency          40 aircraft + 1-3 scheduled emergencies at t in 60..600 s (emergency_sector)
  dense200 dense1000 matched chords at 7 aircraft per 1000 nm^2 (dense_traffic), 600 s / 300 s
  holding            the paper's holding scene, unitless unicycles, 30 agents, classes 1-3, dt 0.05, 100 s
  holding_aircraft   the same picture in ATC units (R_w 100 nm), aircraft profile, 1800 s
  circle8            8 unicycles on an exact antipodal circle (unitless)        } deterministic: the seed
  circle12           12 aircraft on an exact antipodal circle of 40 nm          } only rotates the picture
  crossing90         two aircraft crossing at 90 deg, meeting at the same time  } by seed x 0.5 deg
Unitless families (holding, circle8) ignore the envelope: they run once, with their units' default
limits, and are listed (and checked) under ``default``.  ``--envelope all`` runs every ATC family
with each envelope at the same counts and seeds (paired), so it takes about three times as long.

Table per (family, envelope): runs; runs with a LoS involving a controlled aircraft; onsets of such
LoS (los_controlled); encounters controlled-controlled and controlled-class 0 (re-entries of a pair
within 120 s are one encounter); how many of those encounters had an escape (nav_core.escape, from
the run's recorded paths: one manoeuvre within the envelope of the aircraft that had to give way,
from the moment its task began, clear of the threat alone and clear of all non-yielding traffic); deepest intrusion (nm, or units); aircraft found stalled; controlled
aircraft still flying at the end; progress and stretch (medians over the aircraft of all runs, with
metrics' inclusion rules); speed-change p99 and max over the runs (kt/s); share of controlled steps
with the speed at a band end (at_bound_share); step cost.  One totals row per envelope (deepest
intrusion and speed changes over the ATC families only).  Then the targets, PASS/FAIL: over every run
with the default envelope no LoS involving a controlled aircraft, none where an escape existed
(clear of all non-yielding traffic), nobody stalled, median progress
>= 0.85, median stretch <= 1.10; in every run with finite rate limits the largest speed change
within max(acceleration_max, deceleration_max) + 1e-9.

Run counts: full mode gives >= 1000 random runs with the default envelope (see FULL_RUNS), sized to
finish in about 25 min on 2 cores with the costs measured when this was written (COST_S); --quick a
few runs per family (about 3 min on 2 cores).  --runs-scale multiplies every count (at least one
run per family); --runs NAME=COUNT,... runs only those families, COUNT seeds each from the family's
first, e.g. the 240-run A/B set of docs/envelope_controller.md: single60=60,classes3=90,faulty=60,
emergency=30 (compare two such outputs with bench/compare_mc.py: the noise is large).
--json writes {settings, runs: [one record per run], table, checks}.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ[_var] = "1"   # before numpy is imported (the workers inherit it)

import argparse
import json
import math
import platform
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from nav_core import generator, metrics
from nav_core.engine import PAIR_KEY
from nav_core.envelope import row_envelope
from nav_core.escape import Recorder, judge_encounters
from nav_core.scenario import Scenario, Units, build_simulation, resolved_limits
from nav_core.state import in_world


# --------------------------------------------------------------------------- families
@dataclass(frozen=True)
class Family:
    name: str
    build: Callable[[int], Scenario]
    units: str              # "atc" (runs with every envelope asked for) or "unitless" (envelope ignored)
    random: bool = True     # seeded random layout (counts toward the >= 1000 random runs)
    first_seed: int = 1


CLEAR_START = 60.0   # s: no pair starts predicted within one separation minimum in this time (as the dense family)

FAMILIES: dict[str, Family] = {f.name: f for f in [
    Family("single20", lambda s: generator.random_sector(20, s, duration=1500.0, name=f"single20_s{s}",
                                                                 clear_seconds=CLEAR_START), "atc"),
    Family("single40", lambda s: generator.random_sector(40, s, duration=1500.0, name=f"single40_s{s}",
                                                                 clear_seconds=CLEAR_START), "atc"),
    Family("single60", lambda s: generator.random_sector(60, s, duration=1500.0, name=f"single60_s{s}",
                                                                 clear_seconds=CLEAR_START), "atc"),
    Family("classes3", lambda s: generator.random_sector(40, s, priorities=(1, 2, 3), duration=1500.0,
                                                         name=f"classes3_s{s}", clear_seconds=CLEAR_START), "atc"),
    Family("faulty", lambda s: generator.faulty_sector(40, s), "atc"),
    Family("emergency", lambda s: generator.emergency_sector(40, s), "atc"),
    Family("dense200", lambda s: generator.dense_traffic(200, s), "atc"),
    Family("dense1000", lambda s: generator.dense_traffic(1000, s), "atc"),
    Family("holding", lambda s: generator.holding_scene(30, s), "unitless"),
    Family("holding_aircraft", lambda s: generator.holding_aircraft(30, s), "atc"),
    Family("circle8", lambda s: generator.antipodal_circle(8, s), "unitless", random=False, first_seed=0),
    Family("circle12", lambda s: generator.antipodal_circle(12, s, units="atc"), "atc", random=False, first_seed=0),
    Family("crossing90", lambda s: generator.crossing_pair(s), "atc", random=False, first_seed=0),
]}
GROUPS = {"circle": ("circle8", "circle12", "crossing90")}
ENVELOPE_ORDER = ("default", "tight", "legacy")

# runs per family and envelope; full: 1008 random runs with the default envelope, ~3200 s CPU
FULL_RUNS = {"single20": 260, "single40": 125, "single60": 100, "classes3": 110, "faulty": 110, "emergency": 110,
             "dense200": 10, "dense1000": 3, "holding": 150, "holding_aircraft": 30,
             "circle8": 1, "circle12": 1, "crossing90": 1}
QUICK_RUNS = {"single20": 10, "single40": 10, "single60": 10, "classes3": 10, "faulty": 10, "emergency": 10,
              "dense200": 2, "dense1000": 1, "holding": 6, "holding_aircraft": 4,
              "circle8": 1, "circle12": 1, "crossing90": 1}
# CPU seconds per run (envelope law, default envelope) measured when the counts were chosen (the
# lead's controller still changing; 2-core machine shared with other jobs): the plan's estimate only
COST_S = {"single20": 2.11, "single40": 3.36, "single60": 4.56, "classes3": 3.86, "faulty": 3.58, "emergency": 3.71,
          "dense200": 5.73, "dense1000": 20.2, "holding": 1.19, "holding_aircraft": 3.16,
          "circle8": 1.0, "circle12": 1.5, "crossing90": 1.5}

# the metrics' keys this bench reads (one place to follow a rename)
KEY_ONSETS = "los_controlled"
KEY_ENC_CC = "encounters_controlled_controlled"
KEY_ENC_C0 = "encounters_controlled_class0"
TARGET_PROGRESS = 0.85
TARGET_STRETCH = 1.10
SPEED_CHANGE_TOLERANCE = 1e-9
PROGRESS_MIN_FLOWN_TIME = getattr(metrics, "PROGRESS_MIN_FLOWN_TIME", 60.0)


# --------------------------------------------------------------------------- one run (in a worker)
def _rate(value: Any) -> float | None:
    """A resolved rate limit in display units; None = unlimited."""
    return None if value is None or value == "unlimited" else float(value)


def _speed_change_limit(record: dict) -> float:
    """max(acceleration_max, deceleration_max) of a run (inf if either is unlimited)."""
    a, d = record["acceleration_max"], record["deceleration_max"]
    return math.inf if a is None or d is None else max(a, d)


def _jsonable(value: Any) -> Any:
    """JSON has no infinity: +-inf -> "inf" / "-inf", NaN -> None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _judge(sim, recorder: Recorder) -> list[dict[str, Any]]:
    """Every LoS encounter involving a controlled aircraft, judged by nav_core.escape: could the
    aircraft that had to give way have kept separation with one manoeuvre within its envelope,
    from the threat alone and from all the traffic that would not yield to it?"""
    table = sim.encounters
    if table.pair.size == 0:
        return []
    rec = recorder.recording(sim.config.dt)
    first, second = table.pair // PAIR_KEY, table.pair % PAIR_KEY
    keep = np.flatnonzero(table.kind != 0)                           # not class 0 vs class 0
    onset = np.clip(np.round((table.start[keep] - rec.t0) / rec.dt).astype(np.int64), 0, rec.position.shape[0] - 1)
    world = sim.world
    envelope = row_envelope(world, np.arange(world.size), sim.config.limits)
    verdict = judge_encounters(rec, first[keep], second[keep], onset, world.radius, envelope,
                               sim.config.params.sensing_radius)
    out = []
    for k in range(verdict.yielder.size):
        e = keep[verdict.index[k]]
        out.append({"depth": float(table.depth[e]), "onsets": int(table.onsets[e]), "t": float(table.start[e]),"yielder": str(world.callsign[verdict.yielder[k]]), "threat": str(world.callsign[verdict.threat[k]]),
                    "one_sided": bool(verdict.one_sided[k]), "start_s": float(verdict.start_step[k] * rec.dt),
                    "escape_alone": bool(verdict.escape_alone[k]),
                    "escape_in_traffic": bool(verdict.escape_in_traffic[k]),
                    "clearance_alone": float(verdict.clearance_alone[k]),
                    "clearance_in_traffic": float(verdict.clearance_in_traffic[k])})
    return out


def run_one(task: tuple[str, str, str, int]) -> dict[str, Any]:
    """Build, run and summarise one (family, envelope, law, seed); never raises (errors are recorded)."""
    family_name, envelope, law, seed = task
    record: dict[str, Any] = {"family": family_name, "envelope": envelope, "law": law, "seed": seed, "error": None}
    try:
        family = FAMILIES[family_name]
        scenario = generator.with_envelope(family.build(seed), envelope if family.units == "atc" else "default", law)
        limits = resolved_limits(scenario)
        sim = build_simulation(scenario)
        counts: list[int] = []
        world_rows = lambda: int(np.count_nonzero(in_world(sim.world)))   # noqa: E731
        first = world_rows()

        recorder = Recorder()
        recorder.append(sim.world)

        def count(_now: float, _end: float) -> None:
            counts.append(world_rows())
            recorder.append(sim.world)

        wall0, cpu0 = time.perf_counter(), time.process_time()
        sim.run(scenario.duration, progress=count, stop_when_done=True)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        judged = _judge(sim, recorder)
        steps = int(sim.world.step_index)
        aircraft_steps = first + sum(counts[:-1])        # entities in the world at the start of each step
        result = metrics.summary(sim, wall_time=wall, scenario_name=scenario.name, units=Units(scenario.units))
        aircraft = result.pop("aircraft")
        result.pop("encounters", None)
        normal = [a for a in aircraft if a["mode"] == "normal"]
        progress = [a["progress"] for a in normal if a.get("progress") is not None
                    and (a["arrived"] or a.get("flown_time", 0.0) >= PROGRESS_MIN_FLOWN_TIME)]
        stretch = [a["stretch"] for a in normal if a["arrived"] and a.get("stretch") is not None]
        by_class: dict[str, dict[str, list[float]]] = {}   # the same figures per priority class (at the end)
        for a in normal:
            entry = by_class.setdefault(str(a["priority"]), {"progress": [], "stretch": []})
            if a.get("progress") is not None and (a["arrived"] or a.get("flown_time", 0.0) >= PROGRESS_MIN_FLOWN_TIME):
                entry["progress"].append(round(float(a["progress"]), 5))
            if a["arrived"] and a.get("stretch") is not None:
                entry["stretch"].append(round(float(a["stretch"]), 5))
        record.update(
            scenario=scenario.name, units=scenario.units, aircraft=len(scenario.aircraft), steps=steps,
            sim_time=float(sim.world.time), duration=float(scenario.duration), cpu_s=cpu, wall_s=wall,
            aircraft_steps=int(aircraft_steps),
            ms_per_step=1e3 * cpu / steps if steps else None,
            us_per_aircraft_step=1e6 * cpu / aircraft_steps if aircraft_steps else None,
            acceleration_max=_rate(limits.get("acceleration_max")),
            deceleration_max=_rate(limits.get("deceleration_max")),
            controlled_steps=int(sum(a.get("controlled_steps", 0) for a in aircraft)),
            metrics=result,
            progress=[round(float(v), 5) for v in progress], stretch=[round(float(v), 5) for v in stretch],
            by_class=by_class, judged=judged)
    except Exception:   # a bench run must not kill the others
        record["error"] = traceback.format_exc(limit=8)
    return record


# --------------------------------------------------------------------------- plan
def family_names(spec: str | None) -> list[str]:
    if not spec or spec == "all":
        return list(FAMILIES)
    names: list[str] = []
    for part in (p.strip() for p in spec.split(",") if p.strip()):
        expanded = GROUPS.get(part, (part,))
        for name in expanded:
            if name not in FAMILIES:
                raise ValueError(f"--families: unknown family {name!r} (known: {', '.join([*FAMILIES, *GROUPS])})")
            if name not in names:
                names.append(name)
    return names


def run_counts(spec: str) -> dict[str, int]:
    """--runs NAME=COUNT,...: the families to run and how many seeds of each (first_seed on)."""
    counts: dict[str, int] = {}
    for part in (p.strip() for p in spec.split(",") if p.strip()):
        name, _, count = part.partition("=")
        name = name.strip()
        if name not in FAMILIES:
            raise ValueError(f"--runs: unknown family {name!r} (known: {', '.join(FAMILIES)})")
        if not count.strip().isdigit() or int(count) < 1:
            raise ValueError(f"--runs: {part!r} needs a count >= 1 (NAME=COUNT)")
        counts[name] = int(count)
    if not counts:
        raise ValueError("--runs: give NAME=COUNT,... (e.g. classes3=90,faulty=60)")
    return counts


def plan(names: list[str], envelopes: list[str], law: str, quick: bool,
         scale: float, counts: dict[str, int] | None = None) -> list[tuple[str, str, str, int]]:
    """The tasks, costliest families first (better load balance over the pool); ``counts`` (from
    --runs) overrides the mode's run count of a family (and is not scaled)."""
    runs = QUICK_RUNS if quick else FULL_RUNS
    tasks = []
    for name in sorted(names, key=lambda n: -COST_S[n]):
        family = FAMILIES[name]
        count = counts[name] if counts and name in counts else max(1, round(runs[name] * scale))
        for envelope in (envelopes if family.units == "atc" else ["default"]):
            tasks += [(name, envelope, law, family.first_seed + k) for k in range(count)]
    return tasks


# --------------------------------------------------------------------------- table
def _values(records: list[dict], key: str) -> list[Any]:
    return [r["metrics"].get(key) for r in records]


def _sum(values: list[Any]) -> int | None:
    return None if not values or any(v is None for v in values) else int(sum(values))


def _max(values: list[Any]) -> float | None:
    present = [float(v) for v in values if v is not None and v != "inf"]
    if any(v == "inf" for v in values):
        return math.inf
    return max(present) if present else None


def aggregate(records: list[dict], family: str, envelope: str) -> dict[str, Any]:
    """One table row from the records of a (family, envelope)."""
    ok = [r for r in records if r["error"] is None]
    atc = [r for r in ok if r["units"] == "atc"]
    unit_runs = atc if family == "total" else ok
    onsets = _values(ok, KEY_ONSETS)
    progress = [v for r in ok for v in r["progress"]]
    stretch = [v for r in ok for v in r["stretch"]]
    weights = [(r["metrics"].get("at_bound_share"), r["controlled_steps"]) for r in ok]
    weighted = [(s, w) for s, w in weights if s is not None and w]
    deepest = [r["metrics"].get("deepest_intrusion") for r in unit_runs]
    cpu, steps, aircraft_steps = (sum(r[k] for r in ok) for k in ("cpu_s", "steps", "aircraft_steps"))
    return {
        "family": family, "envelope": envelope, "runs": len(ok), "errors": len(records) - len(ok),
        "los_runs": sum(1 for v in onsets if v), "los_onsets": _sum(onsets),
        "encounters_cc": _sum(_values(ok, KEY_ENC_CC)), "encounters_c0": _sum(_values(ok, KEY_ENC_C0)),
        "escapable_alone": sum(1 for r in ok for e in r.get("judged", []) if e["escape_alone"]),
        "escapable_in_traffic": sum(1 for r in ok for e in r.get("judged", []) if e["escape_in_traffic"]),
        # no LoS anywhere -> 0 (the metric is None when there is no encounter)
        "deepest_intrusion": _max(deepest) if any(v is not None for v in deepest) else (0.0 if unit_runs else None),
        "stalled": _sum(_values(ok, "stalled")), "still_flying": _sum(_values(ok, "still_flying")),
        "progress_median": float(np.median(progress)) if progress else None,
        "stretch_median": float(np.median(stretch)) if stretch else None,
        "speed_change_p99": _max([r["metrics"].get("speed_change_p99") for r in unit_runs]),
        "speed_change_max": _max([r["metrics"].get("speed_change_max") for r in unit_runs]),
        "at_bound_share": (sum(s * w for s, w in weighted) / sum(w for _, w in weighted)) if weighted else None,
        "ms_per_step": 1e3 * cpu / steps if steps else None,
        "us_per_aircraft_step": 1e6 * cpu / aircraft_steps if aircraft_steps else None,
        "cpu_s": cpu, "cpu_s_per_run": cpu / len(ok) if ok else None,
        "length_unit": "nm" if unit_runs and all(r["units"] == "atc" for r in unit_runs) else
        ("units" if unit_runs and all(r["units"] == "unitless" for r in unit_runs) else "mixed"),
    }


def build_table(records: list[dict], names: list[str], envelopes: list[str]) -> list[dict]:
    rows = []
    for envelope in ENVELOPE_ORDER:
        group = [r for r in records if r["envelope"] == envelope]
        if not group:
            continue
        for name in names:
            mine = [r for r in group if r["family"] == name]
            if mine:
                rows.append(aggregate(mine, name, envelope))
        rows.append(aggregate(group, "total", envelope))
    return rows


COLUMNS = [("family", 16, "s"), ("envelope", 8, "s"), ("runs", 5, "d"), ("los_runs", 7, "d"), ("los_onsets", 6, "d"),
           ("encounters_cc", 6, "d"), ("encounters_c0", 6, "d"), ("escapable_alone", 6, "d"),
           ("escapable_in_traffic", 6, "d"), ("deepest_intrusion", 7, ".2f"),
           ("stalled", 7, "d"), ("still_flying", 6, "d"), ("progress_median", 8, ".3f"),
           ("stretch_median", 7, ".3f"), ("speed_change_p99", 6, ".2f"), ("speed_change_max", 6, ".2f"),
           ("at_bound_share", 6, ".3f"), ("ms_per_step", 7, ".2f"), ("us_per_aircraft_step", 8, ".1f")]
HEADER = ["family", "envelope", "runs", "LoS-rn", "onset", "enc-cc", "enc-c0", "esc-1", "esc-tr", "deepest", "stalled", "flying",
          "progress", "stretch", "dv-p99", "dv-max", "@bound", "ms/step", "us/ac-st"]


def _cell(value: Any, width: int, fmt: str) -> str:
    if value is None:
        return f"{'-':>{width}}"
    if fmt == "s":
        return f"{value:<{width}}"
    if isinstance(value, float) and math.isinf(value):
        return f"{'inf':>{width}}"
    return f"{value:>{width}{fmt}}"


def format_table(rows: list[dict]) -> str:
    lines = ["  ".join(f"{h:<{w}}" if f == "s" else f"{h:>{w}}" for h, (_, w, f) in zip(HEADER, COLUMNS))]
    for row in rows:
        if row["family"] == "total":
            lines.append("  ".join("-" * w for _, w, _ in COLUMNS))
        lines.append("  ".join(_cell(row[k], w, f) for k, w, f in COLUMNS)
                     + (f"  ({row['errors']} errors)" if row["errors"] else ""))
        if row["family"] == "total":
            lines.append("")
    return "\n".join(lines)


LEGEND = """columns: runs; LoS-rn = runs with a LoS involving a controlled aircraft; onset = onsets of such LoS
  (los_controlled); enc-cc / enc-c0 = LoS encounters controlled-controlled / controlled-class 0 (re-entries
  within 120 s merged); esc-1 / esc-tr = of those encounters, how many the aircraft that had to give way
  could have escaped with one manoeuvre within its envelope (nav_core.escape: a turn through any angle, then
  hold, at the band floor, present speed or ceiling, flown through the simulation's own execution) from the
  moment its task began (the threat in sensing range, or the class change that made it non-yielding): from
  the threat's flown path alone (esc-1), and from the threat plus all the traffic that would not yield to it
  (esc-tr; for an equal-class pair the better side; that pair's flown path is a proxy); deepest = deepest
  intrusion r_i + r_j - |q_i - q_j| (nm; units for unitless families; 0 = no LoS); stalled = aircraft found stalled; flying = controlled aircraft still flying at the end;
  progress / stretch = medians over every aircraft of the runs; dv-p99 / dv-max = speed-change |du/dt| p99 and
  max, worst run (kt/s; units/s^2 unitless); @bound = share of controlled steps with the speed at a band end;
  ms/step and us/ac-st = worker CPU time per step and per aircraft-step (entities in the world).
  totals: deepest and dv over the ATC families only.  '-' = the metric is not available."""


# --------------------------------------------------------------------------- targets
def checks(records: list[dict], quick: bool, scale: float) -> list[dict]:
    out = []

    def add(name: str, ok: bool | None, detail: str) -> None:
        out.append({"check": name, "result": "SKIP" if ok is None else ("PASS" if ok else "FAIL"), "detail": detail})

    errors = [r for r in records if r["error"] is not None]
    add("every run completed", not errors, f"{len(errors)} of {len(records)} runs raised")
    default = [r for r in records if r["envelope"] == "default" and r["error"] is None]
    if default:
        row = aggregate(default, "total", "default")
        n = len(default)
        onsets = row["los_onsets"]
        add("default envelope: no LoS involving a controlled aircraft", None if onsets is None else onsets == 0,
            f"{onsets} onsets in {row['los_runs']} of {n} runs")
        add("default envelope: no LoS where an escape existed (one manoeuvre, clear of all non-yielding traffic)",
            row["escapable_in_traffic"] == 0,
            f"{row['escapable_in_traffic']} such encounters ({row['escapable_alone']} escapable from the threat alone) "
            f"of {(row['encounters_cc'] or 0) + (row['encounters_c0'] or 0)}")
        stalled = row["stalled"]
        add("default envelope: nobody stalled", None if stalled is None else stalled == 0,
            f"{stalled} aircraft found stalled over {n} runs")
        p = row["progress_median"]
        add(f"default envelope: median progress >= {TARGET_PROGRESS:g}", None if p is None else p >= TARGET_PROGRESS,
            "-" if p is None else f"{p:.3f}")
        s = row["stretch_median"]
        add(f"default envelope: median stretch <= {TARGET_STRETCH:g}", None if s is None else s <= TARGET_STRETCH,
            "-" if s is None else f"{s:.3f}")
        random_runs = sum(1 for r in default if FAMILIES[r["family"]].random)
        if not quick and scale >= 1.0:
            add("default envelope: >= 1000 random runs", random_runs >= 1000, f"{random_runs} random runs")
    # speed changes within the envelope, every run with finite rate limits
    bounded = [r for r in records if r["error"] is None and math.isfinite(_speed_change_limit(r))]
    measured = [r for r in bounded if r["metrics"].get("speed_change_max") is not None]
    worst = [(r["metrics"]["speed_change_max"] - _speed_change_limit(r), r) for r in measured]
    over = [(excess, r) for excess, r in worst if excess > SPEED_CHANGE_TOLERANCE]
    if not bounded:
        add("speed changes within the envelope", None, "no run with finite rate limits")
    elif not measured:
        add("speed changes within the envelope", None, "speed_change_max not available")
    else:
        excess, r = max(worst, key=lambda item: item[0])
        add("speed changes within the envelope", not over,
            f"{len(over)} of {len(measured)} runs over max(accel, decel) + {SPEED_CHANGE_TOLERANCE:g}; worst "
            f"{r['metrics']['speed_change_max']:.4g} vs {_speed_change_limit(r):g} "
            f"{r['metrics'].get('speed_change_unit', '')} ({r['family']}/{r['envelope']} seed {r['seed']})")
    return out


# --------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few runs per family (~3 min on 2 cores)")
    parser.add_argument("--json", metavar="OUT", help="write settings, per-run records, table and checks as JSON")
    parser.add_argument("--law", choices=("envelope", "paper"), default="envelope", help="controller.law of every run")
    parser.add_argument("--envelope", choices=(*ENVELOPE_ORDER, "all"), default="default",
                        help="flight envelope of the ATC families (unitless families ignore it)")
    parser.add_argument("--families", metavar="A,B",
                        help=f"families to run (default all; 'circle' = {','.join(GROUPS['circle'])})")
    parser.add_argument("--runs-scale", type=float, default=1.0, metavar="X", help="multiply every run count")
    parser.add_argument("--runs", metavar="A=N,B=M",
                        help="only these families, N seeds each from the family's first (for paired A/B runs "
                             "compared with bench/compare_mc.py)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="worker processes (default: cores)")
    args = parser.parse_args(argv)
    if not args.runs_scale > 0:
        parser.error("--runs-scale must be > 0")

    try:
        counts = run_counts(args.runs) if args.runs else None
        names = list(counts) if counts else family_names(args.families)
    except ValueError as exc:
        parser.error(str(exc))
    envelopes = list(ENVELOPE_ORDER) if args.envelope == "all" else [args.envelope]
    tasks = plan(names, envelopes, args.law, args.quick, args.runs_scale, counts)
    workers = max(1, min(args.workers, len(tasks)))
    estimate = sum(COST_S[t[0]] for t in tasks)
    began = time.perf_counter()
    print(f"nav_core safety Monte Carlo: law {args.law}, envelope {args.envelope}, {len(tasks)} runs, "
          f"{workers} workers (single-threaded numpy); {'quick' if args.quick else 'full'} mode, "
          f"runs x {args.runs_scale:g}")
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} cores; estimate ~{estimate / workers / 60:.1f} min (at the costs measured when the "
          f"counts were set)")
    per_family = {}
    for name, envelope, _, _ in tasks:
        per_family[(name, envelope)] = per_family.get((name, envelope), 0) + 1
    print("runs: " + ", ".join(f"{n}/{e} {c}" for (n, e), c in per_family.items()), flush=True)

    records: list[dict] = []
    left = dict(per_family)

    def finished(record: dict) -> None:
        records.append(record)
        key = (record["family"], record["envelope"])
        left[key] -= 1
        if record["error"]:
            print(f"  ERROR {record['family']}/{record['envelope']} seed {record['seed']}:\n{record['error']}",
                  flush=True)
        if left[key] == 0:
            mine = [r for r in records if (r["family"], r["envelope"]) == key and r["error"] is None]
            cpu = sum(r["cpu_s"] for r in mine)
            print(f"  done {key[0]}/{key[1]}: {len(mine)} runs, {cpu / max(len(mine), 1):.2f} s CPU per run; "
                  f"{len(records)}/{len(tasks)} runs after {time.perf_counter() - began:.0f} s", flush=True)

    if workers == 1:
        for task in tasks:
            finished(run_one(task))
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(run_one, task) for task in tasks]
            try:
                for future in as_completed(futures):
                    finished(future.result())
            except KeyboardInterrupt:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    elapsed = time.perf_counter() - began

    rows = build_table(records, names, envelopes)
    print()
    print(format_table(rows))
    print(LEGEND)
    results = checks(records, args.quick, args.runs_scale)
    print("\ntargets")
    for c in results:
        print(f"  {c['result']}  {c['check']}: {c['detail']}")
    cpu = sum(r.get("cpu_s", 0.0) for r in records)
    print(f"\n{len(records)} runs, {cpu:.0f} s CPU in the run loops, {elapsed:.0f} s wall on {workers} workers")

    if args.json:
        order = {name: i for i, name in enumerate(FAMILIES)}
        records.sort(key=lambda r: (ENVELOPE_ORDER.index(r["envelope"]), order[r["family"]], r["seed"]))
        out = {"settings": {"law": args.law, "envelope": args.envelope, "families": names, "quick": args.quick,
                            "runs_scale": args.runs_scale, "workers": workers, "python": platform.python_version(),
                            "numpy": np.__version__, "envelopes": generator.ENVELOPES},
               "runs": records, "table": rows, "checks": results, "elapsed_s": elapsed}
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(_jsonable(out), handle, indent=1, allow_nan=False, default=str)
            handle.write("\n")
    return 1 if any(r["error"] for r in records) else 0


if __name__ == "__main__":
    sys.exit(main())
