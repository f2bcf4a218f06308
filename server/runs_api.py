"""HTTP replay and export of recorded runs: the ``/runs`` routes over the run store.

Owns :func:`runs_router` and its response models.  The routes only read the store; the app mounts
the router (``api.include_router(runs_router(lambda: service.run_store))``).  A missing run is a
:class:`~server.errors.NotFoundError` (404), a bad query value a :class:`~server.errors.FieldError`
(422); the app's handlers turn both into ``{"detail": [{"field": ..., "message": ...}]}``.
"""

from __future__ import annotations

import math
import tempfile
from typing import Annotated, Any, Callable, Iterator, Literal

import numpy as np
from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse
from pydantic import BaseModel

from .errors import FieldError, NotFoundError
from .models import ERRORS
from .export import SCHEMAS, csv_chunks, display_columns, run_units, table_batches, write_parquet
from .run_store import RunInfo, RunStore

MAX_PAGE = 10_000               # events or commands per page
MAX_TRAJECTORY_ROWS = 1_000_000
DEFAULT_TRAJECTORY_ROWS = 100_000
EXPORT_CHUNK = 1 << 20          # bytes per chunk of a Parquet download
MEDIA_TYPES = {"csv": "text/csv; charset=utf-8", "parquet": "application/vnd.apache.parquet"}


class RunModel(BaseModel):
    id: int
    name: str
    source: str
    started: float               # wall clock, s since the epoch
    finished: float | None
    status: str
    last_t: float | None
    last_step: int | None


class RunList(BaseModel):
    runs: list[RunModel]


class RunSummaryModel(RunModel):
    event_counts: dict[str, int]
    events: int
    first_seq: int | None
    last_seq: int | None
    commands: int
    checkpoints: int
    samples: int
    first_sample_t: float | None
    last_sample_t: float | None


class EventPage(BaseModel):
    run_id: int
    events: list[dict[str, Any]]
    next_since: int


class CommandModel(BaseModel):
    id: int
    seq_hint: int | None
    wall_time: float
    t: float | None
    step: int | None
    name: str
    source: str
    client: str | None
    params: dict[str, Any]
    ok: bool
    message: str | None


class CommandPage(BaseModel):
    run_id: int
    commands: list[CommandModel]
    next_since: int


class TrajectoryColumns(BaseModel):
    """Sample rows as columns (one entry per aircraft per sample time), oldest first."""

    run_id: int
    length_unit: str
    speed_unit: str
    rows: int
    truncated: bool               # more samples match: ask again with from = next_from
    next_from: float | None
    t: list[float]
    step: list[int]
    callsign: list[str]
    x: list[float]
    y: list[float]
    heading_rad: list[float]
    heading: list[float]
    speed: list[float]
    priority: list[int]
    mode: list[str]
    status: list[str]


# the query parameters' bounds, stated in the OpenAPI schema
Since = Annotated[int, Query(ge=0, le=2 ** 62, description="the next_since of the previous page")]
PageLimit = Annotated[int, Query(ge=1, le=MAX_PAGE)]
From = Annotated[float | None, Query(alias="from", allow_inf_nan=False, description="sim time, s")]
To = Annotated[float | None, Query(alias="to", allow_inf_nan=False, description="sim time, s")]
Callsign = Annotated[str | None, Query(max_length=16)]


def _run_model(info: RunInfo) -> dict[str, Any]:
    return {"id": info.id, "name": info.name, "source": info.source, "started": info.started,
            "finished": info.finished, "status": info.status, "last_t": info.last_t, "last_step": info.last_step}


def _json_list(values: np.ndarray) -> list[Any]:
    """A column as JSON values (NaN and infinities as null)."""
    if values.dtype.kind == "f" and not np.isfinite(values).all():
        return [v if math.isfinite(v) else None for v in values.tolist()]
    return values.tolist()


def runs_router(store_provider: Callable[[], RunStore | None]) -> APIRouter:
    """The ``/runs`` routes over the store ``store_provider()`` returns (None: recording is off)."""
    router = APIRouter(prefix="/runs", tags=["runs"], responses=ERRORS)

    def store_of(run_id: int | None = None) -> RunStore:
        store = store_provider()
        if store is None:
            raise NotFoundError("run_id", "no run store: this service records nothing (nfatc serve --no-record)")
        if run_id is not None and store.run_info(run_id) is None:
            raise NotFoundError("run_id", f"no run {run_id}")
        return store

    @router.get("", response_model=RunList)
    def list_runs() -> dict[str, Any]:
        store = store_provider()
        return {"runs": [] if store is None else [_run_model(info) for info in store.runs()]}

    @router.get("/{run_id}", response_model=RunSummaryModel)
    def run_summary(run_id: int) -> dict[str, Any]:
        summary = store_of().run(run_id)
        if summary is None:
            raise NotFoundError("run_id", f"no run {run_id}")
        return {**_run_model(summary.run), "event_counts": summary.event_counts, "events": summary.events,
                "first_seq": summary.first_seq, "last_seq": summary.last_seq, "commands": summary.commands,
                "checkpoints": summary.checkpoints, "samples": summary.samples,
                "first_sample_t": summary.first_sample_t, "last_sample_t": summary.last_sample_t}

    @router.get("/{run_id}/scenario")
    def run_scenario(run_id: int) -> dict[str, Any]:
        """The scenario the run was started with, as loaded."""
        scenario = store_of().run_scenario(run_id)
        if scenario is None:
            raise NotFoundError("run_id", f"no run {run_id}")
        return scenario

    @router.get("/{run_id}/events", response_model=EventPage)
    def run_events(run_id: int, since: Since = 0, type: Annotated[str | None, Query(max_length=64)] = None,
                   limit: PageLimit = 100) -> dict[str, Any]:
        events, next_since = store_of(run_id).events(run_id, since, type, limit)
        return {"run_id": run_id, "events": events, "next_since": next_since}

    @router.get("/{run_id}/commands", response_model=CommandPage)
    def run_commands(run_id: int, since: Since = 0, limit: PageLimit = 100) -> dict[str, Any]:
        records, next_since = store_of(run_id).commands(run_id, since, limit)
        return {"run_id": run_id, "next_since": next_since,
                "commands": [{name: getattr(r, name) for name in CommandModel.model_fields} for r in records]}

    @router.get("/{run_id}/trajectories", response_model=TrajectoryColumns)
    def run_trajectories(run_id: int, t_from: From = None, t_to: To = None, callsign: Callsign = None,
                         limit: Annotated[int, Query(ge=1, le=MAX_TRAJECTORY_ROWS)] = DEFAULT_TRAJECTORY_ROWS) \
            -> dict[str, Any]:
        if t_from is not None and t_to is not None and t_from > t_to:
            raise FieldError("from", "must be <= to")
        store = store_of(run_id)
        units = run_units(store, run_id)
        parts: list[dict[str, Any]] = []
        rows, next_from = 0, None
        for sample in store.iter_samples(run_id, t_from, t_to, callsign):
            size = sample["t"].size
            if parts and rows + size > limit:      # whole samples only; the first one always
                next_from = float(sample["t"][0]) if size else None
                break
            parts.append(display_columns(sample, units))
            rows += size
        names = list(SCHEMAS["trajectories"].names)
        columns = {name: _json_list(np.concatenate([part[name] for part in parts])) if parts else []
                   for name in names}
        return {"run_id": run_id, "length_unit": units.length_name, "speed_unit": units.speed_name, "rows": rows,
                "truncated": next_from is not None, "next_from": next_from, **columns}

    @router.get("/{run_id}/export")
    def run_export(run_id: int, what: Literal["trajectories", "events", "commands"] = "trajectories",
                   format: Literal["csv", "parquet"] = "csv", t_from: From = None, t_to: To = None,
                   callsign: Callsign = None, type: Annotated[str | None, Query(max_length=64)] = None) \
            -> StreamingResponse:
        """A whole table of the run as a CSV or Parquet download (what = trajectories, events or
        commands; from / to / callsign filter trajectories, type filters events)."""
        store = store_of(run_id)
        options: dict[str, Any] = {}
        if what == "trajectories":
            options = {"t_from": t_from, "t_to": t_to, "callsign": callsign}
        elif what == "events":
            options = {"type": type}
        batches = table_batches(store, run_id, what, **options)
        headers = {"Content-Disposition": f'attachment; filename="run-{run_id}-{what}.{format}"'}
        if format == "csv":
            return StreamingResponse(csv_chunks(batches, SCHEMAS[what]), media_type=MEDIA_TYPES["csv"],
                                     headers=headers)
        spool = tempfile.TemporaryFile()        # Parquet needs its footer last: written whole, then sent
        try:
            write_parquet(batches, SCHEMAS[what], spool)
            headers["Content-Length"] = str(spool.tell())
            spool.seek(0)
        except BaseException:
            spool.close()
            raise
        return StreamingResponse(_chunks_of(spool), media_type=MEDIA_TYPES["parquet"], headers=headers)

    return router


def _chunks_of(spool: Any) -> Iterator[bytes]:
    """The spooled file in chunks; closed (and so deleted) at the end."""
    try:
        while chunk := spool.read(EXPORT_CHUNK):
            yield chunk
    finally:
        spool.close()
