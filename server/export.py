"""Exports of a recorded run: trajectories, events and the audit trail as CSV or Parquet.

Owns the export tables (their columns and types) and their writers.  A table is produced as a
stream of column batches read from the :class:`~server.run_store.RunStore` page by page, so a large
run is never held in memory whole: CSV is yielded as byte chunks (standard ``csv`` module), Parquet
is written one row group per batch through ``pyarrow.parquet.ParquetWriter``.

Trajectory units: ``x``/``y`` in the scenario's length unit, ``heading_rad`` internal (radians CCW
from +x), ``heading`` and ``speed`` in the scenario's display units (degrees, kt or units/s) as
the rest of the API gives them; ``mode`` and ``status`` by name.
"""

from __future__ import annotations

import csv
import io
import json
from typing import IO, Any, Iterable, Iterator

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from nav_core.scenario import Scenario, Units
from nav_core.state import MODE_NAMES, STATUS_NAMES

from .run_store import RunStore

ROWS_PER_BATCH = 65_536        # trajectory rows per CSV chunk / Parquet row group (whole samples)
EVENTS_PER_BATCH = 10_000

MODE_NAME_OF_CODE = np.array([MODE_NAMES[code] for code in sorted(MODE_NAMES)], dtype=object)
STATUS_NAME_OF_CODE = np.array([STATUS_NAMES[code] for code in sorted(STATUS_NAMES)], dtype=object)

TRAJECTORY_SCHEMA = pa.schema([
    ("t", pa.float64()), ("step", pa.int64()), ("callsign", pa.string()), ("x", pa.float64()),
    ("y", pa.float64()), ("heading_rad", pa.float64()), ("heading", pa.float64()), ("speed", pa.float64()),
    ("priority", pa.int32()), ("mode", pa.string()), ("status", pa.string())])
EVENT_SCHEMA = pa.schema([("seq", pa.int64()), ("type", pa.string()), ("t", pa.float64()), ("step", pa.int64()),
                          ("data", pa.string())])
COMMAND_SCHEMA = pa.schema([
    ("id", pa.int64()), ("wall_time", pa.float64()), ("t", pa.float64()), ("step", pa.int64()),
    ("seq_hint", pa.int64()), ("name", pa.string()), ("source", pa.string()), ("client", pa.string()),
    ("params", pa.string()), ("ok", pa.bool_()), ("message", pa.string())])
SCHEMAS = {"trajectories": TRAJECTORY_SCHEMA, "events": EVENT_SCHEMA, "commands": COMMAND_SCHEMA}

Batch = dict[str, Any]         # column name -> numpy array or list, equal lengths


def run_units(store: RunStore, run_id: int) -> Units:
    """The display units of a run's scenario (the scenario model's default if it names none)."""
    scenario = store.run_scenario(run_id) or {}
    return Units(str(scenario.get("units") or Scenario.model_fields["units"].default))


def display_columns(sample: dict[str, np.ndarray], units: Units) -> Batch:
    """Stored sample columns -> the trajectory table's columns (TRAJECTORY_SCHEMA order)."""
    return {"t": sample["t"], "step": sample["step"], "callsign": sample["callsign"], "x": sample["x"],
            "y": sample["y"], "heading_rad": sample["heading"],
            "heading": np.asarray(units.heading_out(sample["heading"]), dtype=float),
            "speed": np.asarray(units.speed_out(sample["speed"]), dtype=float), "priority": sample["priority"],
            "mode": MODE_NAME_OF_CODE[sample["mode"]], "status": STATUS_NAME_OF_CODE[sample["status"]]}


def trajectory_batches(store: RunStore, run_id: int, t_from: float | None = None, t_to: float | None = None,
                       callsign: str | None = None, rows_per_batch: int = ROWS_PER_BATCH) -> Iterator[Batch]:
    """The trajectory table in batches of whole samples (about ``rows_per_batch`` rows each)."""
    units = run_units(store, run_id)
    pending: list[Batch] = []
    rows = 0
    for sample in store.iter_samples(run_id, t_from, t_to, callsign):
        pending.append(display_columns(sample, units))
        rows += sample["t"].size
        if rows >= rows_per_batch:
            yield _concatenate(pending)
            pending, rows = [], 0
    if pending:
        yield _concatenate(pending)


def _concatenate(parts: list[Batch]) -> Batch:
    return {name: np.concatenate([part[name] for part in parts]) for name in parts[0]}


def event_batches(store: RunStore, run_id: int, type: str | None = None,
                  per_batch: int = EVENTS_PER_BATCH) -> Iterator[Batch]:
    """The event table (seq, type, t, step, data = JSON of the other fields), oldest first."""
    since = 0
    while True:
        events, since = store.events(run_id, since, type, per_batch)
        if events:
            yield {"seq": [e["seq"] for e in events], "type": [e["type"] for e in events],
                   "t": [e["t"] for e in events], "step": [e["step"] for e in events],
                   "data": [json.dumps({k: v for k, v in e.items() if k not in ("seq", "type", "t", "step")},
                                       separators=(",", ":")) for e in events]}
        if len(events) < per_batch:
            return


def command_batches(store: RunStore, run_id: int, per_batch: int = EVENTS_PER_BATCH) -> Iterator[Batch]:
    """The audit trail table, oldest first."""
    since = 0
    while True:
        records, since = store.commands(run_id, since, per_batch)
        if records:
            yield {"id": [r.id for r in records], "wall_time": [r.wall_time for r in records],
                   "t": [r.t for r in records], "step": [r.step for r in records],
                   "seq_hint": [r.seq_hint for r in records], "name": [r.name for r in records],
                   "source": [r.source for r in records], "client": [r.client for r in records],
                   "params": [json.dumps(r.params, separators=(",", ":")) for r in records],
                   "ok": [r.ok for r in records], "message": [r.message for r in records]}
        if len(records) < per_batch:
            return


def table_batches(store: RunStore, run_id: int, what: str, **options: Any) -> Iterator[Batch]:
    """The batches of one export table: ``what`` is trajectories, events or commands."""
    if what == "trajectories":
        return trajectory_batches(store, run_id, **options)
    if what == "events":
        return event_batches(store, run_id, **options)
    if what == "commands":
        return command_batches(store, run_id)
    raise ValueError(f"unknown export table {what!r}")


def csv_chunks(batches: Iterable[Batch], schema: pa.Schema) -> Iterator[bytes]:
    """CSV (header, then one chunk per batch) as UTF-8 bytes; None is written as an empty field."""
    names = schema.names
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(names)
    for batch in batches:
        columns = [batch[name].tolist() if isinstance(batch[name], np.ndarray) else batch[name] for name in names]
        writer.writerows(zip(*columns))
        yield buffer.getvalue().encode("utf-8")
        buffer.seek(0)
        buffer.truncate()
    if buffer.tell():
        yield buffer.getvalue().encode("utf-8")


def write_parquet(batches: Iterable[Batch], schema: pa.Schema, sink: str | IO[bytes]) -> int:
    """Write the batches as one Parquet file (a row group per batch); the number of rows."""
    rows = 0
    with pq.ParquetWriter(sink, schema, compression="zstd") as writer:
        for batch in batches:
            table = pa.table({name: batch[name] for name in schema.names}, schema=schema)
            writer.write_table(table)
            rows += table.num_rows
    return rows
