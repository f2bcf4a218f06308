"""`nfatc batch`: every (cell, replicate) run of an experiment as a task on Dask distributed, the
results as Parquet, resumable.

Owns the execution of a batch: :func:`execute_run` (one run in a worker: build its scenario, fly it
with ``Simulation.run`` -- the loop `nfatc run` steps -- judge it with nav_core.metrics.summary;
never raises: an exception is recorded as the run's error), the Dask client (a ``LocalCluster`` of
single-threaded worker processes on this machine by default, or an existing scheduler), the
progress bar, the incremental output and the consolidated tables.

Layout of the output directory::

    DIR/experiment.yaml         the experiment file of the last batch (a copy)
    DIR/parts/runs/ID.parquet   one part per finished run (its row of the runs table, written last)
    DIR/parts/aircraft/ID.parquet, DIR/parts/trajectories/ID.parquet   (when recorded)
    DIR/runs.parquet            one row per run, sorted by run id: identity, parameters (p_<name>),
                                seed, status, failure, error, every summary metric, wall_s, cpu_s
    DIR/aircraft.parquet        one row per aircraft per run (nav_core.metrics.aircraft_summary)
    DIR/trajectories.parquet    samples every record.trajectory_every s (display units)
    DIR/failures/ID.yaml        the scenario of every failing run, which `nfatc run DIR/failures/ID.yaml`
                                reproduces (same steps, same figures): ``los`` a LoS involving a
                                controlled aircraft; ``stuck`` an aircraft found stalled (World.stall_count)
                                or still flying past its time bound 1/(u_d eps); ``error`` the run raised
                                (no file when the scenario itself could not be built)
    DIR/batch.json              what the report needs: varied parameters, parameter columns, counts

Resume: a run whose part exists is not run again (``retry_errors``: runs recorded with an error
are); the parts are written as runs finish, so a killed batch loses only the runs in flight.

Determinism: a run depends on its spec alone (seeded generators, single-threaded numpy per
worker), and the consolidated tables are sorted by run id, so one worker and many give the same
Parquet except ``wall_s`` / ``cpu_s`` (:data:`TIMING_COLUMNS`).

Clusters: start ``dask scheduler`` on one machine and ``dask worker tcp://HOST:8786 --nthreads 1``
on each of the others (one per core), with this project installed in every worker's environment
(``pip install`` of the same version: the workers import ``server.batch`` and ``nav_core``), then
``nfatc batch EXPERIMENT.yaml --out DIR --scheduler tcp://HOST:8786``.  Results travel back to the
client, which alone writes DIR (no shared file system needed).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, TextIO

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from nav_core.engine import SPEED_CHANGE_EDGES
from nav_core.metrics import summary
from nav_core.scenario import Units, build_simulation, dump_scenario, parse_scenario
from nav_core.state import MODE_NAMES, in_world

from .experiment import RunSpec, build_run_scenario, canonical_json, expand, load_experiment, varied_parameters

TIMING_COLUMNS = ("wall_s", "cpu_s")   # the only columns that differ between two batches of one file
TABLES = ("runs", "aircraft", "trajectories")
ERROR_TRACEBACK_FRAMES = 6

# --------------------------------------------------------------------------- table schemas
IDENTITY_FIELDS = [
    ("run_id", pa.string()), ("cell_id", pa.string()), ("cell_index", pa.int32()), ("cell_label", pa.string()),
    ("replicate", pa.int32()), ("seed", pa.int64()), ("experiment", pa.string()), ("family", pa.string()),
    ("params", pa.string()),
]
INT_METRICS = ("los_controlled", "los_uncontrolled", "encounters_controlled", "encounters_controlled_controlled",
               "encounters_controlled_class0", "encounters_class0_only", "arrivals", "limited_steps",
               "limited_aircraft", "past_bound", "still_flying", "stalled", "boundary_violations",
               "last_resort_pair_steps", "unable_steps")
FLOAT_METRICS = ("deepest_intrusion", "min_clearance", "worst_arrival_ratio", "progress_median", "progress_mean",
                 "stretch_median", "stretch_p95", "delay_median", "delay_max", "speed_change_p50",
                 "speed_change_p99", "speed_change_max", "at_bound_share", "max_speed_demand")
DROPPED_METRICS = ("stuck", "scenario", "aircraft", "encounters", "wall_time", "real_time_factor", "time", "steps",
                   "aircraft_count", "controlled_count", "speed_change_unit")
RUN_FIELDS = [
    *IDENTITY_FIELDS,
    ("status", pa.string()), ("failure", pa.string()), ("error", pa.string()),
    ("scenario", pa.string()), ("units", pa.string()), ("sector_radius", pa.float64()),
    ("aircraft_count", pa.int64()), ("controlled_count", pa.int64()), ("density", pa.float64()),
    ("duration", pa.float64()), ("time", pa.float64()), ("steps", pa.int64()),
    *[(k, pa.int64()) for k in INT_METRICS], *[(k, pa.float64()) for k in FLOAT_METRICS],
    ("speed_change_unit", pa.string()), ("controlled_steps", pa.int64()), ("limited_share", pa.float64()),
    ("speed_change_counts", pa.list_(pa.int64())),
    ("wall_s", pa.float64()), ("cpu_s", pa.float64()),
]
RUN_SCHEMA = pa.schema(RUN_FIELDS)
AIRCRAFT_SCHEMA = pa.schema([
    ("run_id", pa.string()), ("cell_id", pa.string()), ("index", pa.int32()), ("callsign", pa.string()),
    ("priority", pa.int32()), ("mode", pa.string()), ("profile", pa.string()), ("status", pa.string()),
    ("arrived", pa.bool_()), ("arrival_time", pa.float64()), ("bound", pa.float64()),
    ("arrival_ratio", pa.float64()), ("past_bound", pa.bool_()), ("still_flying", pa.bool_()),
    ("stall_count", pa.int64()), ("min_clearance", pa.float64()), ("limited_steps", pa.int64()),
    ("speed_capped_steps", pa.int64()), ("turn_capped_steps", pa.int64()), ("at_bound_steps", pa.int64()),
    ("controlled_steps", pa.int64()), ("at_bound_share", pa.float64()), ("max_speed_demand", pa.float64()),
    ("max_deviation", pa.float64()), ("path_length", pa.float64()), ("direct_length", pa.float64()),
    ("flown_time", pa.float64()), ("progress", pa.float64()), ("stretch", pa.float64()), ("delay", pa.float64()),
])
TRAJECTORY_SCHEMA = pa.schema([
    ("run_id", pa.string()), ("t", pa.float64()), ("callsign", pa.string()), ("x", pa.float64()),
    ("y", pa.float64()), ("heading", pa.float64()), ("speed", pa.float64()), ("priority", pa.int32()),
    ("mode", pa.string()),
])
SCHEMAS = {"runs": RUN_SCHEMA, "aircraft": AIRCRAFT_SCHEMA, "trajectories": TRAJECTORY_SCHEMA}
MODE_NAME_OF_CODE = np.array([MODE_NAMES[code] for code in sorted(MODE_NAMES)], dtype=object)


def _number(value: Any) -> float | None:
    """A metric as a float: the JSON spelling "inf" -> inf, None stays None."""
    if value is None:
        return None
    return math.inf if value == "inf" else float(value)


# --------------------------------------------------------------------------- one run (in a worker)
class TrajectorySampler:
    """A ``Simulation.run`` progress callback taking a sample of every entity in the world every
    ``every`` s of simulated time (display units, as `nfatc run --csv`)."""

    def __init__(self, sim: Any, units: Units, every: float):
        self.sim, self.units, self.every = sim, units, every
        self.next_time = sim.world.time
        self.parts: list[dict[str, np.ndarray]] = []
        self(sim.world.time, sim.world.time)

    def __call__(self, now: float, _end: float) -> None:
        if now + 1e-9 < self.next_time:
            return
        self.next_time += self.every * max(1.0, math.floor((now + 1e-9 - self.next_time) / self.every) + 1.0)
        w = self.sim.world
        rows = np.flatnonzero(in_world(w))
        self.parts.append(dict(t=np.full(rows.size, float(w.time)), callsign=w.callsign[rows].astype(object),
                               x=w.position[rows, 0].astype(float), y=w.position[rows, 1].astype(float),
                               heading=np.asarray(self.units.heading_out(w.heading[rows]), dtype=float),
                               speed=np.asarray(self.units.speed_out(w.speed[rows]), dtype=float),
                               priority=w.priority[rows].astype(np.int32),
                               mode=MODE_NAME_OF_CODE[w.mode[rows].astype(np.int64)]))

    def columns(self) -> dict[str, np.ndarray]:
        if not self.parts:
            return {name: np.zeros(0) for name in TRAJECTORY_SCHEMA.names if name != "run_id"}
        return {key: np.concatenate([p[key] for p in self.parts]) for key in self.parts[0]}


def _identity(spec: RunSpec) -> dict[str, Any]:
    return dict(run_id=spec.run_id, cell_id=spec.cell_id, cell_index=spec.cell_index, cell_label=spec.cell_label,
                replicate=spec.replicate, seed=spec.seed, experiment=spec.experiment, family=spec.family,
                params=canonical_json(spec.params))


def _error_text(error: BaseException) -> str:
    lines = traceback.format_exception(type(error), error, error.__traceback__, limit=-ERROR_TRACEBACK_FRAMES)
    return "".join(lines).strip()


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Build, fly and summarise one run; never raises.  Returns {run: the runs-table row,
    aircraft: rows or None, trajectories: columns or None, scenario_yaml: the reproducing scenario of
    a failing run or None}.  Timing (wall, CPU) covers building, flying and summarising."""
    row: dict[str, Any] = {**_identity(spec), "status": "ok", "failure": "", "error": None}
    out: dict[str, Any] = {"run": row, "aircraft": None, "trajectories": None, "scenario_yaml": None}
    wall0, cpu0 = time.perf_counter(), time.process_time()
    scenario = sim = None
    try:
        scenario = build_run_scenario(spec)
        units = Units(scenario.units)
        sim = build_simulation(scenario)
        sampler = TrajectorySampler(sim, units, spec.trajectory_every) if spec.trajectory_every else None
        sim.run(scenario.duration, progress=sampler, stop_when_done=spec.stop_when_done)
        result = summary(sim, scenario_name=scenario.name, units=units)
        controlled_steps = int(sim.world.controlled_steps.sum())
        area = math.pi * scenario.sector_radius ** 2
        row.update(scenario=scenario.name, units=scenario.units, sector_radius=float(scenario.sector_radius),
                   aircraft_count=result["aircraft_count"], controlled_count=result["controlled_count"],
                   density=1000.0 * len(scenario.aircraft) / area, duration=float(scenario.duration),
                   time=result["time"], steps=result["steps"], speed_change_unit=result["speed_change_unit"],
                   controlled_steps=controlled_steps,
                   limited_share=result["limited_steps"] / controlled_steps if controlled_steps else None,
                   speed_change_counts=sim.speed_change_counts.astype(np.int64).tolist())
        row.update({k: result[k] for k in INT_METRICS})
        row.update({k: _number(result[k]) for k in FLOAT_METRICS})
        if spec.record_aircraft:
            out["aircraft"] = [{**a, "max_speed_demand": _number(a["max_speed_demand"]), "index": index}
                               for index, a in enumerate(result["aircraft"])]
        if sampler is not None:
            out["trajectories"] = sampler.columns()
        stuck = row["stalled"] > 0 or row["past_bound"] > 0
        failure = [kind for kind, hit in (("los", row["los_controlled"] > 0), ("stuck", stuck))
                   if hit and kind in spec.failures]
        row["failure"] = ",".join(failure)
    except Exception as error:     # a run that raises is a result, never the end of the batch
        row.update(status="error", failure="error" if "error" in spec.failures else "", error=_error_text(error))
        if scenario is not None:
            row.update(scenario=scenario.name, units=scenario.units, sector_radius=float(scenario.sector_radius),
                       aircraft_count=len(scenario.aircraft), duration=float(scenario.duration))
    row["wall_s"], row["cpu_s"] = time.perf_counter() - wall0, time.process_time() - cpu0
    if row["failure"] and scenario is not None:
        out["scenario_yaml"] = failure_yaml(spec, scenario, row, sim)
    return out


def failure_yaml(spec: RunSpec, scenario: Any, row: dict[str, Any], sim: Any) -> str:
    """The run's scenario as YAML, its duration cut to the simulated time the run reached when it
    stopped early (so `nfatc run` flies exactly the same steps), with a comment header."""
    data = scenario.model_dump(mode="json", exclude_none=True)
    if row["status"] == "ok" and sim is not None and sim.world.time < scenario.duration - 1e-9:
        data["duration"] = float(sim.world.time)
    header = (f"# nfatc batch {spec.experiment}: run {spec.run_id} ({spec.cell_label}, seed {spec.seed}) "
              f"failed: {row['failure']}\n# reproduce: nfatc run <this file>\n")
    return header + dump_scenario(parse_scenario(data))


# --------------------------------------------------------------------------- output directory
@dataclass
class BatchDir:
    """The paths of one output directory."""

    root: Path

    def part(self, table: str, run_id: str) -> Path:
        return self.root / "parts" / table / f"{run_id}.parquet"

    def table(self, table: str) -> Path:
        return self.root / f"{table}.parquet"

    def failure(self, run_id: str) -> Path:
        return self.root / "failures" / f"{run_id}.yaml"

    def prepare(self) -> None:
        for table in TABLES:
            (self.root / "parts" / table).mkdir(parents=True, exist_ok=True)
        (self.root / "failures").mkdir(parents=True, exist_ok=True)


def _write_atomic(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _write_table(path: Path, table: pa.Table) -> None:
    _write_atomic(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))


def write_outcome(directory: BatchDir, outcome: dict[str, Any]) -> None:
    """One finished run's parts (aircraft and trajectories first, its runs row last: a run is done
    once its runs part exists) and its failure scenario."""
    run = outcome["run"]
    run_id = run["run_id"]
    if outcome["scenario_yaml"] is not None:
        text = outcome["scenario_yaml"]
        _write_atomic(directory.failure(run_id), lambda tmp: tmp.write_text(text, encoding="utf-8"))
    if outcome["aircraft"] is not None:
        rows = [{**a, "run_id": run_id, "cell_id": run["cell_id"]} for a in outcome["aircraft"]]
        _write_table(directory.part("aircraft", run_id), pa.Table.from_pylist(rows, schema=AIRCRAFT_SCHEMA))
    if outcome["trajectories"] is not None:
        columns = outcome["trajectories"]
        arrays = {"run_id": pa.array([run_id] * len(columns["t"]), pa.string()),
                  **{name: pa.array(columns[name], TRAJECTORY_SCHEMA.field(name).type) for name in columns}}
        _write_table(directory.part("trajectories", run_id), pa.table(arrays, schema=TRAJECTORY_SCHEMA))
    _write_table(directory.part("runs", run_id), pa.Table.from_pylist([run], schema=RUN_SCHEMA))


def finished_runs(directory: BatchDir, retry_errors: bool = False) -> set[str]:
    """Run ids with a runs part (without those recorded with an error, when retrying them)."""
    paths = sorted((directory.root / "parts" / "runs").glob("*.parquet"))
    if not paths:
        return set()
    done = {p.stem for p in paths}
    if retry_errors:
        table = ds.dataset([str(p) for p in paths], format="parquet").to_table(columns=["run_id", "status"])
        errored = {rid for rid, status in zip(table["run_id"].to_pylist(), table["status"].to_pylist())
                   if status == "error"}
        done -= errored
    return done


def parameter_columns(specs: list[RunSpec]) -> dict[str, tuple[str, pa.DataType]]:
    """{parameter: (column name p_<name>, arrow type)}: bool, int64 (all integers), float64 (all
    numbers), string; lists and mappings as canonical JSON strings."""
    out: dict[str, tuple[str, pa.DataType]] = {}
    names = dict.fromkeys(name for spec in specs for name in spec.params)
    for name in names:
        values = [spec.params[name] for spec in specs if name in spec.params]
        if all(isinstance(v, bool) for v in values):
            kind = pa.bool_()
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            kind = pa.int64()
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            kind = pa.float64()
        elif all(isinstance(v, str) for v in values):
            kind = pa.string()
        else:
            kind = pa.string()
        out[name] = ("p_" + name.replace(".", "_"), kind)
    return out


def _parameter_value(value: Any, kind: pa.DataType) -> Any:
    if value is None:
        return None
    if kind == pa.string() and not isinstance(value, str):
        return canonical_json(value)
    return value


def consolidate(directory: BatchDir, specs: list[RunSpec]) -> dict[str, int]:
    """Write runs/aircraft/trajectories.parquet from the parts of ``specs`` (parts of other
    experiments' runs in the directory are left out), sorted by run id; rows per table."""
    wanted = sorted(spec.run_id for spec in specs)
    columns = parameter_columns(specs)
    by_id = {spec.run_id: spec for spec in specs}
    counts: dict[str, int] = {}
    for table_name in TABLES:
        paths = [directory.part(table_name, rid) for rid in wanted]
        paths = [str(p) for p in paths if p.exists()]
        target = directory.table(table_name)
        if not paths:
            target.unlink(missing_ok=True)
            counts[table_name] = 0
            continue
        table = ds.dataset(paths, format="parquet", schema=SCHEMAS[table_name]).to_table()
        order = [("run_id", "ascending")] + ([("index", "ascending")] if table_name == "aircraft" else []) + \
            ([("t", "ascending"), ("callsign", "ascending")] if table_name == "trajectories" else [])
        table = table.sort_by(order)
        if table_name == "runs":
            ids = table["run_id"].to_pylist()
            for name, (column, kind) in columns.items():
                table = table.append_column(pa.field(column, kind), pa.array(
                    [_parameter_value(by_id[rid].params.get(name), kind) for rid in ids], kind))
        _write_table(target, table)
        counts[table_name] = table.num_rows
    return counts


# --------------------------------------------------------------------------- progress
class BatchProgress:
    """Runs done of the total, failures, errors and the ETA on one line of stderr: redrawn at most
    ten times a second on a terminal, else a line at every tenth of the runs."""

    def __init__(self, total: int, skipped: int, stream: TextIO | None = None, enabled: bool = True):
        self.total, self.skipped = total, skipped
        self.stream = stream if stream is not None else sys.stderr
        self.tty = enabled and self.stream.isatty()
        self.enabled = enabled
        self.done = self.failed = self.errors = 0
        self.began = time.monotonic()
        self.last_draw = 0.0
        self.last_tenth = -1

    def line(self) -> str:
        count = self.skipped + self.done
        fraction = count / self.total if self.total else 1.0
        left = self.total - count
        elapsed = time.monotonic() - self.began
        eta = f"{elapsed / self.done * left:.0f} s" if self.done and left else ("-" if left else "0 s")
        bar = "#" * int(24 * fraction) + "." * (24 - int(24 * fraction))
        return (f"[{bar}] {count}/{self.total} runs ({self.skipped} resumed), {self.failed} failing, "
                f"{self.errors} errors, elapsed {elapsed:.0f} s, ETA {eta}")

    def update(self, run: dict[str, Any]) -> None:
        self.done += 1
        self.failed += bool(run["failure"])
        self.errors += run["status"] == "error"
        if not self.enabled:
            return
        if self.tty:
            if time.monotonic() - self.last_draw >= 0.1 or self.skipped + self.done == self.total:
                self.last_draw = time.monotonic()
                self.stream.write("\r" + self.line())
                self.stream.flush()
            return
        tenth = int(10 * (self.skipped + self.done) / max(self.total, 1))
        if tenth != self.last_tenth:
            self.last_tenth = tenth
            print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


# --------------------------------------------------------------------------- execution
def _in_process(specs: list[RunSpec]) -> Iterator[dict[str, Any]]:
    """The plain loop: every run in this process, one after the other (``workers=0``)."""
    for spec in specs:
        yield execute_run(spec)


def _on_dask(specs: list[RunSpec], scheduler: str | None, workers: int | None) -> Iterator[dict[str, Any]]:
    """Every run as a Dask task (as they finish): on ``scheduler`` when given, else on a LocalCluster
    of ``workers`` single-threaded processes (default: one per core).  A task lost with its
    worker is recorded as that run's error."""
    import dask
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        # no dashboard, so no use for the workers' statistical profiler (it samples the stack 100
        # times a second, taking the GIL from the run: a few per cent)
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
        client = Client(cluster)
    try:
        futures = {client.submit(execute_run, spec, key=f"nfatc-run-{spec.experiment}-{spec.run_id}", pure=False):
                   spec for spec in specs}
        pending = set(futures)
        try:
            for future in as_completed(futures):
                spec = futures[future]
                try:
                    outcome = future.result()
                except Exception as error:        # the task itself never raises: the worker died
                    outcome = {"run": {**_identity(spec), "status": "error", "failure": "error",
                                       "error": f"task lost: {_error_text(error)}"},
                               "aircraft": None, "trajectories": None, "scenario_yaml": None}
                pending.discard(future)
                future.release()
                yield outcome
        finally:
            if pending:                           # interrupted: drop what has not run yet
                client.cancel(list(pending))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@dataclass
class BatchResult:
    runs: int                    # runs of the experiment
    resumed: int                 # skipped: finished before
    ran: int                     # run now
    failing: int                 # among all runs: LoS, stuck or error
    errors: int                  # among all runs
    wall_s: float
    tables: dict[str, int] = field(default_factory=dict)


def run_batch(experiment_path: str | Path, out: str | Path, scheduler: str | None = None,
              workers: int | None = None, retry_errors: bool = False, progress: bool = True,
              stream: TextIO | None = None) -> BatchResult:
    """Run (or resume) an experiment into ``out``.  ``workers=0``: the plain in-process loop (no
    Dask); ``scheduler``: an existing Dask scheduler's address.  Raises ExperimentError on a bad file."""
    began = time.perf_counter()
    path = Path(experiment_path)
    experiment, base_scenario = load_experiment(path)
    specs = expand(experiment, base_scenario)
    directory = BatchDir(Path(out))
    directory.prepare()
    (directory.root / "experiment.yaml").write_text(path.read_text(encoding="utf-8"), encoding="utf-8")
    done = finished_runs(directory, retry_errors)
    todo = [spec for spec in specs if spec.run_id not in done]
    bar = BatchProgress(len(specs), len(specs) - len(todo), stream, enabled=progress)
    try:
        if todo:
            outcomes: Iterable[dict[str, Any]] = _in_process(todo) if workers == 0 else \
                _on_dask(todo, scheduler, workers)
            for outcome in outcomes:
                write_outcome(directory, outcome)
                bar.update(outcome["run"])
    finally:
        bar.close()
    tables = consolidate(directory, specs)
    runs = pq.read_table(directory.table("runs"), columns=["failure", "status"])
    failing = sum(1 for f in runs["failure"].to_pylist() if f)
    errors = sum(1 for s in runs["status"].to_pylist() if s == "error")
    result = BatchResult(runs=len(specs), resumed=len(specs) - len(todo), ran=len(todo), failing=failing,
                         errors=errors, wall_s=time.perf_counter() - began, tables=tables)
    write_metadata(directory, experiment.name, path.name, specs, result, scheduler, workers)
    return result


def write_metadata(directory: BatchDir, name: str, source: str, specs: list[RunSpec], result: BatchResult,
                   scheduler: str | None, workers: int | None) -> None:
    """batch.json: what the report reads besides the tables."""
    columns = parameter_columns(specs)
    meta = {"experiment": name, "source": source, "runs": len(specs),
            "cells": len({spec.cell_id for spec in specs}),
            "varied": varied_parameters(specs),
            "parameter_columns": {name: column for name, (column, _) in columns.items()},
            "speed_change_edges_internal": SPEED_CHANGE_EDGES.tolist(),
            "tables": result.tables,
            "last_batch": {"ran": result.ran, "resumed": result.resumed, "wall_s": round(result.wall_s, 3),
                           "scheduler": scheduler, "workers": workers}}
    text = json.dumps(meta, indent=1)
    _write_atomic(directory.root / "batch.json", lambda tmp: tmp.write_text(text, encoding="utf-8"))
