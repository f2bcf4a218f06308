"""`nfatc run`: a headless fast-time run of one scenario, with a progress bar and a summary table.

Owns the run command's I/O: loading the scenario (exit 2 with the problem on a bad one), stepping
the nav_core Simulation to the end, the optional trajectory CSV and summary JSON, and the table.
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

from nav_core.metrics import summary
from nav_core.scenario import ScenarioError, Units, build_simulation, load_scenario
from nav_core.state import MODE_NAMES, in_world


def _fail(message: str) -> int:
    print(f"nfatc run: error: {message}", file=sys.stderr)
    return 2


class ProgressBar:
    """A one-line bar on stderr, redrawn at most 10 times a second (silent when not a terminal)."""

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
        self.stream.write(f"\r[{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:5.1f}%  t={now:8.1f} s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\r" + " " * 60 + "\r")
            self.stream.flush()


def _fmt(value: Any, spec: str = ".3g") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return format(value, spec) if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def print_summary(result: dict[str, Any], units: Units, stream: TextIO | None = None) -> None:
    stream = stream if stream is not None else sys.stdout
    rows = [
        ("scenario", result["scenario"]),
        ("aircraft (controlled)", f"{result['aircraft_count']} ({result['controlled_count']})"),
        ("LoS with a controlled aircraft", result["los_controlled"]),
        ("LoS between class-0 only", result["los_uncontrolled"]),
        (f"min clearance [{units.length_name}]", _fmt(result["min_clearance"], ".3f")),
        ("arrivals", f"{result['arrivals']} / {result['controlled_count']} controlled"),
        ("worst arrival / bound", _fmt(result["worst_arrival_ratio"], ".3f")),
        ("limited steps (aircraft)", f"{result['limited_steps']} ({result['limited_aircraft']})"),
        ("max speed demand / u_d", _fmt(result["max_speed_demand"], ".3g")),
        ("stuck (not arrived)", result["stuck"]),
        ("past their bound", result["past_bound"]),
        ("simulated time [s]", _fmt(result["time"], ".1f")),
        ("wall time [s]", _fmt(result.get("wall_time"), ".2f")),
        ("real-time factor", _fmt(result.get("real_time_factor"), ".1f")),
    ]
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}", file=stream)
    print(file=stream)
    print(f"{'callsign':<10} {'class':>5} {'mode':<15} {'arrived':>8} {'t_arr':>8} {'bound':>8} "
          f"{'min_clr':>8} {'limited':>8} {'max_dev':>8}", file=stream)
    for a in result["aircraft"][:60]:
        print(f"{a['callsign']:<10} {a['priority']:>5} {a['mode']:<15} {str(a['arrived']):>8} "
              f"{_fmt(a['arrival_time'], '.1f'):>8} {_fmt(a['bound'], '.0f'):>8} {_fmt(a['min_clearance'], '.2f'):>8} "
              f"{a['limited_steps']:>8} {a['max_deviation']:>8.2f}", file=stream)
    if len(result["aircraft"]) > 60:
        print(f"... and {len(result['aircraft']) - 60} more (see --json)", file=stream)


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
        scenario = scenario.model_copy(update={"dt": args.dt})
    duration = args.duration if args.duration is not None else scenario.duration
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
        writer.writerow(["t", "callsign", "x", "y", "heading", "speed", "priority", "mode"])

    def record() -> None:
        w = sim.world
        rows = np.flatnonzero(in_world(w))
        heading = units.heading_out(w.heading[rows])
        speed = units.speed_out(w.speed[rows])
        writer.writerows(zip([round(w.time, 6)] * rows.size, w.callsign[rows], np.round(w.position[rows, 0], 5),
                             np.round(w.position[rows, 1], 5), np.round(heading, 3), np.round(speed, 3),
                             w.priority[rows], [MODE_NAMES[m] for m in w.mode[rows]]))

    bar = ProgressBar(duration, enabled=not args.no_progress)
    start = time.perf_counter()
    try:
        if writer is not None:
            record()
        end = sim.world.time + duration
        while sim.world.time < end - 1e-9:
            sim.step()
            if writer is not None:
                record()
            bar(sim.world.time, end)
    finally:
        bar.close()
        if csv_file is not None:
            csv_file.close()
    wall = time.perf_counter() - start
    result = summary(sim, wall_time=wall, scenario_name=scenario.name)
    result["units"] = scenario.units
    print_summary(result, units)
    if args.json_out:
        try:
            with open(args.json_out, "w", encoding="utf-8") as handle:
                json.dump(result, handle, indent=2)
        except OSError as error:
            return _fail(f"--json: cannot write {args.json_out}: {error}")
    return 0
