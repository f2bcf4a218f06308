"""`nfatc run`: a headless fast-time run of one scenario, with a progress bar and a summary table.

Owns the run command's I/O: loading the scenario (exit 2 with the problem on a bad one), stepping
the nav_core Simulation to the end, the optional trajectory CSV and summary JSON, and the table.

Progress: while it runs, a one-line bar on stderr shows the share of the duration simulated and the
sim time reached (only when stderr is a terminal; ``--no-progress`` turns it off there too).  The
summary goes to stdout: every figure names its unit in brackets, and the notes under the table say
what the less obvious rows mean.  The trajectory CSV's columns name their units (``t_s``,
``x_nm`` / ``x`` for unitless scenarios, ...).  In the JSON an unbounded value is the string
``"inf"`` (never null: null means "not defined", e.g. no arrival yet).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from typing import Any, TextIO

import numpy as np

from nav_core.feasibility import sensing_warnings
from nav_core.metrics import summary
from nav_core.scenario import ScenarioError, Units, build_simulation, load_scenario, parse_scenario
from nav_core.state import MODE_NAMES, in_world


def _fail(message: str) -> int:
    print(f"nfatc run: error: {message}", file=sys.stderr)
    return 2


class ProgressBar:
    """A one-line bar on stderr, redrawn at most 10 times a second (silent when not a terminal or with
    --no-progress): ``[#####.....]  42.0%  t=   756.0 s of 1800 s``."""

    def __init__(self, total: float, stream: TextIO | None = None, enabled: bool = True):
        self.total, self.stream = total, stream if stream is not None else sys.stderr
        self.enabled = enabled and self.stream.isatty()
        self.last = 0.0

    def __call__(self, now: float, end: float) -> None:
        if not self.enabled or time.monotonic() - self.last < 0.1:
            return
        self.last = time.monotonic()
        fraction = min(1.0, now / end) if end > 0 else 1.0
        filled = int(30 * fraction)
        self.stream.write(f"\r[{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:5.1f}%  t={now:8.1f} s "
                          f"of {self.total:g} s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\r" + " " * 72 + "\r")
            self.stream.flush()


def _fmt(value: Any, spec: str = ".3g") -> str:
    """A table cell: numbers by ``spec``, an infinite value (or the JSON string "inf") as "inf",
    undefined values (None, NaN) as "-"."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return format(value, spec) if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def _pair(first: Any, second: Any, spec: str = ".3g") -> str:
    return f"{_fmt(first, spec)}, {_fmt(second, spec)}"


def _percent(share: float | None) -> str:
    return "-" if share is None else f"{100.0 * share:.1f}"


def _demand(value: Any) -> str:
    """The largest speed the NF law asked for, as a multiple of the aircraft's desired speed u_d."""
    if value in ("inf", math.inf):
        return "inf (unbounded: the law's speed had no finite limit at some step)"
    return _fmt(value, ".3g")


def summary_rows(result: dict[str, Any], units: Units) -> list[tuple[str, Any]]:
    """The summary table's (name with unit, value) rows."""
    length = units.length_name
    rate_unit = result.get("speed_change_unit") or f"{units.speed_name}/s"
    return [
        ("scenario", result["scenario"]),
        ("aircraft (of them NF-controlled)", f"{result['aircraft_count']} ({result['controlled_count']})"),
        ("LoS with a controlled aircraft [onsets]", result["los_controlled"]),
        ("LoS between class-0 only [onsets]", result["los_uncontrolled"]),
        ("LoS encounters: controlled-controlled, controlled-class 0",
         f"{result['encounters_controlled_controlled']}, {result['encounters_controlled_class0']}"),
        (f"deepest intrusion [{length}]", _fmt(result["deepest_intrusion"], ".3f")),
        (f"min clearance [{length}]", _fmt(result["min_clearance"], ".3f")),
        ("arrivals [aircraft]", f"{result['arrivals']} of {result['controlled_count']} controlled"),
        ("worst arrival time / its bound [ratio]", _fmt(result["worst_arrival_ratio"], ".3f")),
        ("progress: median, mean [x u_d]", _pair(result["progress_median"], result["progress_mean"], ".3f")),
        ("stretch: median, p95 [flown / direct length]", _pair(result["stretch_median"], result["stretch_p95"], ".3f")),
        ("delay vs direct flight: median, max [s]", _pair(result["delay_median"], result["delay_max"], ".1f")),
        (f"speed change |du/dt|: p50, p99 [{rate_unit}]",
         _pair(result["speed_change_p50"], result["speed_change_p99"], ".3g")),
        (f"speed change |du/dt|: max [{rate_unit}]", _fmt(result["speed_change_max"], ".3g")),
        ("steps at a bound [%]", _percent(result["at_bound_share"])),
        ("limited steps [aircraft-steps] (aircraft)", f"{result['limited_steps']} ({result['limited_aircraft']})"),
        ("max speed demand [x u_d] (see notes)", _demand(result["max_speed_demand"])),
        ("still flying at the end [aircraft]", result["still_flying"]),
        ("stalled at least once [aircraft]", result["stalled"]),
        ("past their time bound, still flying [aircraft]", result["past_bound"]),
        ("boundary violations [onsets]", result["boundary_violations"]),
        ("right of way gave way (last resort) [pair-steps]", result["last_resort_pair_steps"]),
        ("no conflict-free command found [aircraft-steps]", result["unable_steps"]),
        ("simulated time [s]", _fmt(result["time"], ".1f")),
        ("wall time [s]", _fmt(result.get("wall_time"), ".2f")),
        ("real-time factor [sim s per wall s]", _fmt(result.get("real_time_factor"), ".1f")),
    ]


AIRCRAFT_LINES = 60   # per-aircraft lines printed (the rest is in --json)
NOTES = [
    "notes:",
    "  still flying: NF-controlled aircraft not arrived when the duration ended (not a fault by itself);",
    "    stalled: found making no progress toward its fix at some point (an orbit, a deadlock).",
    "  max speed demand: the largest speed the navigation-function law asked for, / the aircraft's",
    "    desired speed u_d, before the envelope's speed limit (large near a conflict: the limit binds).",
    "  limited steps: steps in which a speed or turn-rate limit clipped the law's command.",
    "  boundary violations: an NF-controlled aircraft's disc crossing the sector edge.",
]


def print_summary(result: dict[str, Any], units: Units, stream: TextIO | None = None) -> None:
    """The run's figures as a two-column table, then one line per aircraft (the first 60)."""
    stream = stream if stream is not None else sys.stdout
    rows = summary_rows(result, units)
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}", file=stream)
    for line in NOTES:
        print(line, file=stream)
    print(file=stream)
    length = units.length_name
    print(f"{'callsign':<10} {'class':>5} {'mode':<15} {'arrived':>8} {'t_arr[s]':>9} {'bound[s]':>9} "
          f"{'min_clr[' + length + ']':>12} {'limited[steps]':>14} {'max_dev[' + length + ']':>12} "
          f"{'flown[' + length + ']':>10} {'progress[x u_d]':>15} {'stretch[ratio]':>14} {'demand[x u_d]':>13}",
          file=stream)
    for a in result["aircraft"][:AIRCRAFT_LINES]:
        print(f"{a['callsign']:<10} {a['priority']:>5} {a['mode']:<15} {str(a['arrived']):>8} "
              f"{_fmt(a['arrival_time'], '.1f'):>9} {_fmt(a['bound'], '.0f'):>9} {_fmt(a['min_clearance'], '.2f'):>12} "
              f"{a['limited_steps']:>14} {a['max_deviation']:>12.2f} {_fmt(a['path_length'], '.1f'):>10} "
              f"{_fmt(a['progress'], '.3f'):>15} {_fmt(a['stretch'], '.3f'):>14} "
              f"{_fmt(a.get('max_speed_demand'), '.3g'):>13}", file=stream)
    if len(result["aircraft"]) > AIRCRAFT_LINES:
        print(f"... and {len(result['aircraft']) - AIRCRAFT_LINES} more (see --json)", file=stream)


def json_ready(value: Any) -> Any:
    """The summary as strict JSON: an infinite number as the string "inf" / "-inf" (unbounded, not
    unknown), NaN as null (undefined), numpy scalars as Python numbers."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        return {key: json_ready(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(item) for item in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def csv_header(units: Units) -> list[str]:
    """The trajectory CSV's columns, each naming its unit: t_s, x_nm, heading_deg, speed_kt, ...
    (a unitless scenario's lengths and speeds have none: x, y, speed)."""
    length, speed = units.length_name, units.speed_name
    suffix = (lambda unit: "" if unit in ("", "units", "units/s") else "_" + unit.replace("/", "_per_"))
    return ["t_s", "callsign", f"x{suffix(length)}", f"y{suffix(length)}", "heading_deg", f"speed{suffix(speed)}",
            "priority", "mode"]


def run_command(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        return _fail(str(error))
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        return _fail("--duration must be a positive number of seconds")
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        return _fail("--dt must be a positive number of seconds")
    if args.dt is not None:
        try:                                     # validated like the file: the dt bounds hold here too
            scenario = parse_scenario({**scenario.model_dump(mode="json", exclude_none=True), "dt": args.dt})
        except ScenarioError as error:
            return _fail(f"--dt: {error}")
    duration = args.duration if args.duration is not None else scenario.duration
    warnings = sensing_warnings(scenario)
    for warning in warnings:
        print(f"nfatc run: warning: {warning['field']}: {warning['message']}", file=sys.stderr)
    sim = build_simulation(scenario)
    units = Units(scenario.units)

    writer = None
    csv_file = None
    if args.csv_out:
        try:
            csv_file = open(args.csv_out, "w", newline="", encoding="utf-8")
        except OSError as error:
            return _fail(f"--csv: cannot write {args.csv_out}: {error}")
        writer = csv.writer(csv_file)
        writer.writerow(csv_header(units))

    def record() -> None:
        w = sim.world
        rows = np.flatnonzero(in_world(w))
        heading = units.heading_out(w.heading[rows])
        speed = units.speed_out(w.speed[rows])
        writer.writerows(zip([round(w.time, 6)] * rows.size, w.callsign[rows], np.round(w.position[rows, 0], 5),
                             np.round(w.position[rows, 1], 5), np.round(heading, 3), np.round(speed, 3),
                             w.priority[rows], [MODE_NAMES[m] for m in w.mode[rows]]))

    store = recorder = None
    if args.record:
        from .run_store import RunRecorder, StoreError
        from .runtime import open_store
        try:
            store = open_store(args)
        except (StoreError, OSError) as error:
            return _fail(f"--record: cannot open the run store: {error}")
        run_id = store.start_run(scenario.name, scenario.model_dump(mode="json", exclude_none=True), "run")
        recorder, next_seq = RunRecorder(store, run_id, sim), store.max_event_seq()

    def record_run() -> None:
        """The step's events, renumbered after the store's (seq is unique across runs), and the cadence."""
        nonlocal next_seq
        events = list(sim.events)
        sim.events.clear()
        for event in events:
            next_seq += 1
            event["seq"] = next_seq
            event.setdefault("source", "run")
        recorder.after_step(sim, events)

    bar = ProgressBar(duration, enabled=not args.no_progress)
    start = time.perf_counter()
    status = "interrupted"
    try:
        if writer is not None:
            record()
        if recorder is not None:
            record_run()
        end = sim.world.time + duration
        while sim.world.time < end - 1e-9:
            sim.step()
            if writer is not None:
                record()
            if recorder is not None:
                record_run()
            bar(sim.world.time, end)
        status = "finished"
    finally:
        bar.close()
        if csv_file is not None:
            csv_file.close()
        if store is not None:
            recorder.checkpoint(sim)
            store.finish_run(run_id, status)
            store.close()
            print(f"nfatc run: recorded as run {run_id} in {store.path}", file=sys.stderr)
    wall = time.perf_counter() - start
    result = summary(sim, wall_time=wall, scenario_name=scenario.name, units=units)
    result["units"] = scenario.units
    result["warnings"] = warnings
    print_summary(result, units)
    if args.json_out:
        try:
            with open(args.json_out, "w", encoding="utf-8") as handle:
                json.dump(json_ready(result), handle, indent=2, allow_nan=False)
        except OSError as error:
            return _fail(f"--json: cannot write {args.json_out}: {error}")
    return 0
