"""The durable run store: every live run recorded in an embedded SQLite database of two files.

Owns the database files under ``--data-dir``: their schema, their writers, their readers, and the
check that refuses a damaged file.  A run is the scenario as loaded, its events (numbered by the
service-wide ``seq``, which keeps increasing across restarts: :meth:`RunStore.max_event_seq`), its
operator commands (the audit trail: who changed what, from where, with what result), periodic
checkpoints of the world (:mod:`server.checkpoint_codec` bytes) and trajectory samples.  Uploaded
scenarios live here too.  :class:`RunRecorder` holds the recording cadence (a sample every 1 s of
sim time, a checkpoint every 10 s) for the service's runner.

Two files.  The records (runs, events, the audit trail, scenarios) are in ``runs.sqlite``; the
bulk data (samples and checkpoints: at 10k aircraft a sample is ~0.2 MB a second and a checkpoint
~1.3 MB, at 100k ten times that) in ``runs-bulk.sqlite`` beside it, each file with its own writer
connection and thread.  SQLite lets one transaction at a time write a file, so in one file an
operator's command waited for its audit row behind whatever blob was being committed, and behind
the write-ahead log being copied back into the file when that blob filled it; in two files the
records are committed while a blob is.  Readers attach the bulk file, so every query sees the
tables of both.  Both files carry the store's random id (``store_id``, from its creation): a
bulk file beside the wrong records file (a new store next to an old bulk file, two backups mixed)
is refused, never read as that store's samples.  A run's scenario as loaded is a row of
``run_scenarios``, not a column of its ``runs`` row: every step's events advance the run's
``last_t``, and SQLite writes an updated row whole, so with the scenario in it each of those
commits wrote the scenario again (2 MB at 10k aircraft, 20 MB at 100k, where an audit row waited
0.6 s behind them).  A store of schema 1 (one file, the scenario in the run's row) is read as it
is and moved when a writer opens it (the bulk tables copied to the second file, then dropped from
the first and the scenarios moved out of the runs' rows: a crash in between leaves a store that
reopens and finishes the move).

Why the standard library's ``sqlite3`` and no ORM: nine tables in two files, a handful of fixed statements and one
schema version in a ``meta`` row; an ORM or a migrations framework would add a dependency and a layer
of indirection over SQL that is shorter written out.

Durability.  ``journal_mode=WAL`` with ``synchronous=NORMAL``: a transaction is committed when its
frames are appended to the write-ahead log; the log is fsynced only at WAL checkpoints.  A process
that dies (``kill -9``, a crash) loses nothing that was committed, because the frames are in the
operating system's page cache and SQLite replays the log on the next open.  A power loss or a kernel
crash may lose the last transactions committed since the previous fsync (never corrupts the file);
``synchronous=FULL`` would close that window at the cost of an fsync per commit.  Every batch of
writes of a file is one transaction: it lands completely or not at all.

One process writes a store at a time: an exclusive lock on ``<file>.lock`` is held while it is open
(the ids of runs and commands are allocated in that process); the OS releases it if the process dies.

Threads.  Each file has one writer connection, owned by a background thread fed by a bounded
queue: the ``add_*`` calls only enqueue (they block when a queue is full, slowing the producer
instead of growing memory), and the thread commits whatever has queued up as one transaction.
Encoding of sample columns (zlib) runs on the bulk writer, outside the transaction; a checkpoint's
encoder (pickle and zlib of the whole world: ~100 ms at 10k aircraft) runs on a third thread, which
queues the encoded checkpoint for the bulk writer; of the checkpoints of one run waiting for it,
only the newest is encoded (a run resumes from its newest).  A committed bulk write hands the run's
progress (``last_t``, ``last_step``) to the records writer.  :meth:`RunStore.flush` waits until
everything submitted before it is committed, in both files, checkpoints included;
``flush(records_only=True)`` (an operator's command being acknowledged) only for the records, events
and audit rows.  Reads open their own read-only connections: WAL lets them run concurrently with the
writers and see only committed transactions.

Samples are stored one row per sample time with each column (callsign, x, y, heading, speed,
priority, mode, status) a zlib-compressed little-endian numpy buffer: one INSERT per sample, not
one per aircraft, so recording 10k aircraft costs one row a second.

A file that is not a whole SQLite database (truncated, overwritten, failing ``PRAGMA quick_check``)
is refused with :class:`StoreCorruptError` at open: it is never read as a smaller data set.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import sqlite3
import struct
import threading
import time
import uuid
import zlib
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Callable, Iterator

import numpy as np

try:
    import fcntl
except ImportError:            # not on Windows: no cross-process lock there
    fcntl = None  # type: ignore[assignment]

from nav_core.engine import Simulation
from nav_core.state import in_world

from .checkpoint_codec import capture_state, encode_state

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 2             # 1: one file (its bulk tables are moved out when a writer opens it)
READABLE_SCHEMAS = (1, 2)
CHECKPOINTS_KEPT = 5           # newest checkpoints kept per run
QUEUE_LIMIT = 10_000           # writes waiting for the writer thread; add_* blocks beyond
ENCODE_QUEUE_LIMIT = 8          # checkpoints waiting to be encoded at most (the producer blocks beyond)
BATCH_LIMIT = 2_000            # writes per transaction at most
WAL_CHECKPOINT_BYTES = 4 << 20  # a file's write-ahead log is copied back into it beyond this (SQLite's default)
WAL_CHECK_INTERVAL = 0.5       # s between looks at the logs' sizes
SAMPLE_COMPRESSION = 1         # zlib level of sample columns
TIME_TOLERANCE = 1e-9         # relative slack of the sample time range bounds
EVENT_CORE_FIELDS = ("seq", "type", "t", "step")
SAMPLE_DTYPES: dict[str, str] = {"x": "<f8", "y": "<f8", "heading": "<f8", "speed": "<f8",
                                 "priority": "<i4", "mode": "|i1", "status": "|i1"}
SAMPLE_FIELDS = ("callsign",) + tuple(SAMPLE_DTYPES)
_SQLITE_MAGIC = b"SQLite format 3\x00"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY, name TEXT NOT NULL, source TEXT NOT NULL,
    started REAL NOT NULL, finished REAL, status TEXT NOT NULL, last_t REAL, last_step INTEGER);
CREATE TABLE IF NOT EXISTS run_scenarios (run_id INTEGER PRIMARY KEY, scenario TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS events (
    seq INTEGER PRIMARY KEY, run_id INTEGER NOT NULL, type TEXT NOT NULL, t REAL, step INTEGER,
    data TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS events_by_run ON events (run_id, seq);
CREATE INDEX IF NOT EXISTS events_by_run_type ON events (run_id, type, seq);
CREATE TABLE IF NOT EXISTS commands (
    id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL, seq_hint INTEGER, wall_time REAL NOT NULL,
    t REAL, step INTEGER, name TEXT NOT NULL, source TEXT NOT NULL, client TEXT, params TEXT NOT NULL,
    ok INTEGER NOT NULL, message TEXT);
CREATE INDEX IF NOT EXISTS commands_by_run ON commands (run_id, id);
CREATE TABLE IF NOT EXISTS scenarios (
    name TEXT PRIMARY KEY, source TEXT NOT NULL, scenario TEXT NOT NULL, created REAL NOT NULL,
    updated REAL NOT NULL);
"""
_BULK_TABLES = ("checkpoints", "samples")
_BULK_SCHEMA = """
CREATE TABLE IF NOT EXISTS bulk_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS checkpoints (
    id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL, t REAL NOT NULL, step INTEGER NOT NULL,
    blob BLOB NOT NULL);
CREATE INDEX IF NOT EXISTS checkpoints_by_run ON checkpoints (run_id, id);
CREATE TABLE IF NOT EXISTS samples (
    id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL, t REAL NOT NULL, step INTEGER NOT NULL,
    n INTEGER NOT NULL, callsign BLOB NOT NULL, x BLOB NOT NULL, y BLOB NOT NULL, heading BLOB NOT NULL,
    speed BLOB NOT NULL, priority BLOB NOT NULL, mode BLOB NOT NULL, status BLOB NOT NULL);
CREATE INDEX IF NOT EXISTS samples_by_run_time ON samples (run_id, t, id);
"""


DATABASE_NAME = "runs.sqlite"
BULK_SUFFIX = "-bulk"          # runs.sqlite -> runs-bulk.sqlite: the samples and checkpoints


def default_data_dir() -> Path:
    """The user's data directory for NF-ATC (platformdirs: e.g. ~/.local/share/nfatc on Linux)."""
    import platformdirs

    return platformdirs.user_data_path("nfatc", appauthor=False)


def store_path(data_dir: str | os.PathLike[str] | None = None) -> Path:
    """The run store file inside ``data_dir`` (default: :func:`default_data_dir`)."""
    return Path(data_dir if data_dir is not None else default_data_dir()) / DATABASE_NAME


def bulk_path(path: str | os.PathLike[str]) -> Path:
    """The file beside the run store ``path`` that holds its samples and checkpoints."""
    path = Path(path)
    return path.with_name(path.stem + BULK_SUFFIX + path.suffix)


class StoreError(RuntimeError):
    """A write that did not commit, or a store used after close."""


class StoreCorruptError(StoreError):
    """The database file is damaged or not a run store; it is refused, never read."""


@dataclass(frozen=True)
class RunInfo:
    id: int
    name: str
    source: str
    started: float               # wall clock, s since the epoch
    finished: float | None
    status: str                  # live, finished, interrupted, ...
    last_t: float | None         # sim time of the newest record
    last_step: int | None


@dataclass(frozen=True)
class RunSummary:
    run: RunInfo
    event_counts: dict[str, int]  # by type
    events: int
    first_seq: int | None
    last_seq: int | None
    commands: int
    checkpoints: int
    samples: int
    first_sample_t: float | None
    last_sample_t: float | None


@dataclass(frozen=True)
class CommandRecord:
    """One audit-trail row: an operator command and its result."""

    id: int
    run_id: int
    seq_hint: int | None          # the event seq when the command ran (links it to the event log)
    wall_time: float
    t: float | None
    step: int | None
    name: str
    source: str                   # api, viewer, scenario, startup
    client: str | None            # who: the client's address or identity
    params: dict[str, Any]
    ok: bool
    message: str | None


@dataclass(frozen=True)
class ScenarioRecord:
    name: str
    source: str
    created: float
    updated: float


@dataclass
class _Write:
    """One queued write: ``prepare`` (run on the writer thread, outside the transaction) returns the
    statements; ``progress`` (run_id, t, step) advances the run's last t/step."""

    prepare: Callable[[], list[tuple[str, list[tuple[Any, ...]]]]]
    progress: tuple[int, float, int] | None = None


@dataclass
class _Flush:
    done: threading.Event
    error: StoreError | None = None


_STOP = object()


class _Writer:
    """One file's writer: its connection, its bounded queue and the thread that commits from it."""

    def __init__(self, db: sqlite3.Connection, name: str):
        self.db = db
        self.name = name
        self.queue: queue.Queue[Any] = queue.Queue(QUEUE_LIMIT)
        self.pending_error: StoreError | None = None    # a failed write, told to the next flush
        self.thread: threading.Thread | None = None

    def release(self, markers: list[_Flush]) -> None:
        for marker in markers:
            marker.error, self.pending_error = self.pending_error, None
            marker.done.set()


def _json(value: Any) -> str:
    """Strict JSON (NaN and infinities as null, numpy scalars and arrays as plain values)."""
    try:
        return json.dumps(value, separators=(",", ":"), allow_nan=False, default=_plain)
    except ValueError:
        return json.dumps(_finite(value), separators=(",", ":"), allow_nan=False, default=_plain)


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _finite(value: Any) -> Any:
    value = _plain(value) if isinstance(value, (np.generic, np.ndarray)) else value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def check_database_file(path: Path) -> None:
    """StoreCorruptError unless ``path`` is absent or a whole SQLite file (header, page count).

    The page count is checked only when there is no write-ahead log to replay: a process killed
    while copying the log into the file may have written the new header before the last pages, and
    the replay on open completes it (``PRAGMA quick_check`` then checks the result)."""
    if not path.exists():
        return
    size = path.stat().st_size
    with open(path, "rb") as handle:
        header = handle.read(100)
    if size == 0 or len(header) < 100 or not header.startswith(_SQLITE_MAGIC):
        raise StoreCorruptError(f"run store {path.name} is not an SQLite database (empty, truncated or "
                                f"overwritten): refusing to open it; move it away to start a new store")
    page_size = struct.unpack_from(">H", header, 16)[0]
    page_size = 65536 if page_size == 1 else page_size
    pages, change_counter, valid_for = (struct.unpack_from(">I", header, offset)[0] for offset in (28, 24, 92))
    wal = path.with_name(path.name + "-wal")
    if wal.exists() and wal.stat().st_size > 0:
        return
    if size % page_size or (pages and change_counter == valid_for and size < pages * page_size):
        raise StoreCorruptError(f"run store {path.name} is truncated ({size} bytes, the header promises "
                                f"{pages} pages of {page_size}): refusing to open it")


def _quick_check(db: sqlite3.Connection, schema: str, path: Path) -> None:
    problems = [row[0] for row in db.execute(f"PRAGMA {schema}.quick_check")]
    if problems != ["ok"]:
        raise StoreCorruptError(f"run store {path.name} fails its integrity check ({'; '.join(problems[:3])}): "
                                "refusing to open it")


def _tables(db: sqlite3.Connection, schema: str) -> set[str]:
    return {row[0] for row in db.execute(f"SELECT name FROM {schema}.sqlite_master WHERE type = 'table'")}


def check_store_contents(db: sqlite3.Connection, path: Path, created: bool) -> int | None:
    """The schema version of the open run store (``main``), or None for a new empty file;
    StoreCorruptError unless it passes ``PRAGMA quick_check`` and is a run store this version reads
    (``created``: the writer may be about to create the tables of a new file)."""
    _quick_check(db, "main", path)
    tables = _tables(db, "main")
    if not tables and created:
        return None
    version = db.execute("SELECT value FROM main.meta WHERE key = 'schema_version'").fetchone() \
        if "meta" in tables else None
    if not {"runs", "events"} <= tables or version is None:
        raise StoreCorruptError(f"{path.name} is an SQLite file but not a run store (no runs table)")
    if int(version[0]) not in READABLE_SCHEMAS:
        raise StoreError(f"run store {path.name} has schema {version[0]}, this version reads "
                         f"{', '.join(map(str, READABLE_SCHEMAS))}")
    if int(version[0]) == 1 and not set(_BULK_TABLES) <= tables:
        raise StoreCorruptError(f"{path.name} is an SQLite file but not a run store (no samples table)")
    return int(version[0])


def check_bulk_contents(db: sqlite3.Connection, schema: str, path: Path, created: bool) -> None:
    """StoreCorruptError unless the store's bulk file (attached or opened as ``schema``) passes
    ``PRAGMA quick_check`` and holds the samples and checkpoints tables (``created``: or is new)."""
    _quick_check(db, schema, path)
    tables = _tables(db, schema)
    if not tables and created:
        return
    if not {"bulk_meta", *_BULK_TABLES} <= tables:
        raise StoreCorruptError(f"{path.name} is an SQLite file but not a run store's samples and checkpoints")


def _meta_value(db: sqlite3.Connection, table: str, key: str) -> str | None:
    """A value of a meta table (``schema.table``), or None if the table or the key is not there."""
    try:
        row = db.execute(f"SELECT value FROM {table} WHERE key = ?", (key,)).fetchone()
    except sqlite3.OperationalError:
        return None
    return None if row is None else str(row[0])


def check_pair(path: Path, store_id: str | None, bulk_id: str | None) -> None:
    """StoreCorruptError if the bulk file beside ``path`` was made for another store: both files
    carry the store's random id from its creation (a new store next to an old bulk file, or one file
    of a pair restored from another backup, would mix two stores' runs)."""
    if bulk_id is not None and bulk_id != store_id:
        raise StoreCorruptError(f"run store {path.name}: {bulk_path(path).name} beside it belongs to another store "
                                f"(store id {bulk_id}, this one's {store_id or 'none yet'}): refusing to open it; "
                                "keep or move the two files together")


def _missing_bulk(path: Path) -> StoreCorruptError:
    return StoreCorruptError(f"run store {path.name}: its samples and checkpoints file {bulk_path(path).name} "
                             "is missing: refusing to open it")


def _connect(path: Path) -> sqlite3.Connection:
    """A writer connection to ``path`` (transactions are explicit)."""
    return sqlite3.connect(path, isolation_level=None, check_same_thread=False, timeout=30)


def _use_wal(db: sqlite3.Connection, path: Path) -> None:
    """WAL mode with ``synchronous=NORMAL`` (see Durability), or StoreError."""
    mode = db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
    if mode != "wal":
        raise StoreError(f"run store {path.name}: the file system does not allow WAL (got {mode})")
    db.execute("PRAGMA synchronous=NORMAL")


def _lock(path: Path) -> IO[bytes]:
    """An exclusive lock on ``path`` held while the store is open: one writing process per file
    (the ids of runs and commands are allocated in this process).  Released by the OS if it dies."""
    handle = open(path, "ab")
    if fcntl is not None:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            raise StoreError(f"run store {path.name[:-5]} is open in another process") from None
    return handle


def _pack(values: np.ndarray, dtype: str) -> bytes:
    return zlib.compress(np.ascontiguousarray(values, dtype=dtype).tobytes(), SAMPLE_COMPRESSION)


def _unpack(blob: bytes, dtype: str, n: int) -> np.ndarray:
    values = np.frombuffer(zlib.decompress(blob), dtype=dtype)
    if values.size != n:
        raise StoreCorruptError(f"a sample column holds {values.size} values, its row says {n}")
    return values


class RunReader:
    """The reading half of a run store: every query, over an existing store file, with no writer and
    no lock (WAL readers never block the process that records, nor does it block them).  The file is
    checked at open like the writer checks it.  ``nfatc replay`` and other readers use it directly."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"no run store {self.path.name} in {self.path.parent}")
        check_database_file(self.path)
        self._read_uri = self.path.resolve().as_uri() + "?mode=ro"
        self._bulk_uri: str | None = None       # schema 1: the bulk tables are in the first file
        bulk = bulk_path(self.path)
        try:
            with self._reading() as db:
                version = check_store_contents(db, self.path, created=False)
            self._schema = version or SCHEMA_VERSION
            if version is not None and version >= 2:
                if not bulk.is_file():
                    raise _missing_bulk(self.path)
                check_database_file(bulk)
                self._bulk_uri = bulk.resolve().as_uri() + "?mode=ro"
                with self._reading() as db:
                    check_bulk_contents(db, "bulk", bulk, created=False)
                    store_id = _meta_value(db, "main.meta", "store_id")
                    if store_id is not None:
                        check_pair(self.path, store_id, _meta_value(db, "bulk.bulk_meta", "store_id"))
        except sqlite3.DatabaseError as error:
            raise StoreCorruptError(f"run store {self.path.name} cannot be read ({error}): refusing to open it") \
                from None

    def close(self, timeout: float | None = None) -> None:
        """Nothing to release: every read opens and closes its own connection."""

    def __enter__(self) -> "RunReader":
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ reading
    @contextmanager
    def _reading(self) -> Iterator[sqlite3.Connection]:
        """A read-only connection with the bulk file attached, in one read transaction (a consistent
        snapshot of each file; a table's name needs no file: the first file is searched first)."""
        db = sqlite3.connect(self._read_uri, uri=True, isolation_level=None, timeout=30, check_same_thread=False)
        try:
            if self._bulk_uri is not None:
                db.execute("ATTACH DATABASE ? AS bulk", (self._bulk_uri,))
            db.execute("BEGIN")
            yield db
        finally:
            db.close()

    @staticmethod
    def _run_info(row: tuple[Any, ...]) -> RunInfo:
        return RunInfo(*row)

    _RUN_COLUMNS = "id, name, source, started, finished, status, last_t, last_step"

    def runs(self) -> list[RunInfo]:
        with self._reading() as db:
            return [self._run_info(row) for row in db.execute(f"SELECT {self._RUN_COLUMNS} FROM runs ORDER BY id")]

    def latest_run(self) -> RunInfo | None:
        with self._reading() as db:
            row = db.execute(f"SELECT {self._RUN_COLUMNS} FROM runs ORDER BY id DESC LIMIT 1").fetchone()
        return None if row is None else self._run_info(row)

    def run_info(self, run_id: int) -> RunInfo | None:
        with self._reading() as db:
            row = db.execute(f"SELECT {self._RUN_COLUMNS} FROM runs WHERE id = ?", (run_id,)).fetchone()
        return None if row is None else self._run_info(row)

    def run(self, run_id: int) -> RunSummary | None:
        """The run's summary, or None if there is no such run."""
        with self._reading() as db:
            row = db.execute(f"SELECT {self._RUN_COLUMNS} FROM runs WHERE id = ?", (run_id,)).fetchone()
            if row is None:
                return None
            counts = dict(db.execute("SELECT type, COUNT(*) FROM events WHERE run_id = ? GROUP BY type ORDER BY type",
                                     (run_id,)).fetchall())
            first_seq, last_seq = db.execute("SELECT MIN(seq), MAX(seq) FROM events WHERE run_id = ?",
                                             (run_id,)).fetchone()
            commands = db.execute("SELECT COUNT(*) FROM commands WHERE run_id = ?", (run_id,)).fetchone()[0]
            checkpoints = db.execute("SELECT COUNT(*) FROM checkpoints WHERE run_id = ?", (run_id,)).fetchone()[0]
            samples, first_t, last_t = db.execute("SELECT COUNT(*), MIN(t), MAX(t) FROM samples WHERE run_id = ?",
                                                  (run_id,)).fetchone()
        return RunSummary(self._run_info(row), counts, sum(counts.values()), first_seq, last_seq, commands,
                          checkpoints, samples, first_t, last_t)

    def run_scenario(self, run_id: int) -> dict[str, Any] | None:
        """The scenario the run was started with, or None if there is no such run."""
        with self._reading() as db:
            table = "runs WHERE id" if self._schema == 1 else "run_scenarios WHERE run_id"
            row = db.execute(f"SELECT scenario FROM {table} = ?", (run_id,)).fetchone()
        return None if row is None else json.loads(row[0])

    def last_checkpoint(self, run_id: int) -> tuple[float, int, bytes] | None:
        """(t, step, bytes) of the run's newest checkpoint, or None."""
        with self._reading() as db:
            row = db.execute("SELECT t, step, blob FROM checkpoints WHERE run_id = ? ORDER BY id DESC LIMIT 1",
                             (run_id,)).fetchone()
        return None if row is None else (float(row[0]), int(row[1]), bytes(row[2]))

    def max_event_seq(self) -> int:
        """The largest event seq stored in any run (0 if none): the service's log continues after it."""
        with self._reading() as db:
            return int(db.execute("SELECT COALESCE(MAX(seq), 0) FROM events").fetchone()[0])

    def events(self, run_id: int, since: int = 0, type: str | None = None,
               limit: int = 100) -> tuple[list[dict[str, Any]], int]:
        """Events of the run with seq > since (of one type if given), oldest first, and the next
        ``since``: the last seq returned, or the run's last seq once nothing more matches."""
        where, args = "run_id = ? AND seq > ?", [run_id, since]
        if type is not None:
            where, args = where + " AND type = ?", args + [type]
        with self._reading() as db:
            rows = db.execute(f"SELECT seq, type, t, step, data FROM events WHERE {where} ORDER BY seq LIMIT ?",
                              (*args, limit)).fetchall()
            last = db.execute("SELECT MAX(seq) FROM events WHERE run_id = ?", (run_id,)).fetchone()[0]
        events = [{"seq": seq, "type": kind, "t": t, "step": step, **json.loads(data)}
                  for seq, kind, t, step, data in rows]
        if len(rows) >= limit:
            return events, rows[-1][0]
        return events, max(since, last or 0)

    def commands(self, run_id: int, since: int = 0, limit: int = 100) -> tuple[list[CommandRecord], int]:
        """The run's audit trail after command id ``since``, oldest first, and the next ``since``."""
        with self._reading() as db:
            rows = db.execute("SELECT id, run_id, seq_hint, wall_time, t, step, name, source, client, params, ok, "
                              "message FROM commands WHERE run_id = ? AND id > ? ORDER BY id LIMIT ?",
                              (run_id, since, limit)).fetchall()
        records = [CommandRecord(*row[:9], json.loads(row[9]), bool(row[10]), row[11]) for row in rows]
        return records, (records[-1].id if records else since)

    def iter_samples(self, run_id: int, t_from: float | None = None, t_to: float | None = None,
                     callsign: str | None = None, page: int = 32) -> Iterator[dict[str, np.ndarray]]:
        """The run's samples in [t_from, t_to], oldest first, one dict of columns per sample time
        (``t`` and ``step`` repeated per row), read ``page`` samples per short read transaction."""
        # the bounds are widened by a relative 1e-9: the "3 s" sample may sit at t = 2.9999999999996
        lower = -math.inf if t_from is None else float(t_from) - TIME_TOLERANCE * max(1.0, abs(float(t_from)))
        upper = math.inf if t_to is None else float(t_to) + TIME_TOLERANCE * max(1.0, abs(float(t_to)))
        last_t, last_id = lower, -1
        columns = ", ".join(SAMPLE_FIELDS)
        while True:
            with self._reading() as db:
                rows = db.execute(f"SELECT id, t, step, n, {columns} FROM samples WHERE run_id = ? AND t <= ? "
                                  f"AND (t > ? OR (t = ? AND id > ?)) ORDER BY t, id LIMIT ?",
                                  (run_id, upper, last_t, last_t, last_id, page)).fetchall()
            for row in rows:
                yield self._decode_sample(row, callsign)
            if len(rows) < page:
                return
            last_id, last_t = rows[-1][0], rows[-1][1]

    @staticmethod
    def _decode_sample(row: tuple[Any, ...], callsign: str | None) -> dict[str, np.ndarray]:
        _, t, step, n = row[:4]
        text = zlib.decompress(row[4]).decode("utf-8")
        names = np.array(text.split("\n") if n else [], dtype=object)
        if names.size != n:
            raise StoreCorruptError(f"a sample's callsign column holds {names.size} names, its row says {n}")
        sample = {"callsign": names, **{name: _unpack(blob, dtype, n)
                                         for (name, dtype), blob in zip(SAMPLE_DTYPES.items(), row[5:])}}
        if callsign is not None:
            keep = np.flatnonzero(names == callsign)
            sample = {name: values[keep] for name, values in sample.items()}
        rows = sample["callsign"].size
        return {"t": np.full(rows, float(t)), "step": np.full(rows, int(step), dtype=np.int64), **sample}

    def trajectories(self, run_id: int, t_from: float | None = None, t_to: float | None = None,
                     callsign: str | None = None) -> dict[str, np.ndarray]:
        """Every sample row in [t_from, t_to] as columns (t, step, callsign, x, y, heading, speed,
        priority, mode, status), oldest first."""
        parts = list(self.iter_samples(run_id, t_from, t_to, callsign))
        if not parts:
            return {"t": np.zeros(0), "step": np.zeros(0, dtype=np.int64), "callsign": np.zeros(0, dtype=object),
                    **{name: np.zeros(0, dtype=dtype) for name, dtype in SAMPLE_DTYPES.items()}}
        return {name: np.concatenate([part[name] for part in parts]) for name in parts[0]}

    def get_scenario(self, name: str) -> dict[str, Any] | None:
        with self._reading() as db:
            row = db.execute("SELECT scenario FROM scenarios WHERE name = ?", (name,)).fetchone()
        return None if row is None else json.loads(row[0])

    def scenarios(self) -> list[ScenarioRecord]:
        with self._reading() as db:
            return [ScenarioRecord(*row) for row in
                    db.execute("SELECT name, source, created, updated FROM scenarios ORDER BY name")]


class RunStore(RunReader):
    """The run database at ``path`` (created if absent), read and written.  Thread-safe; one per file
    and process."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock_file = _lock(self.path.with_name(self.path.name + ".lock"))
        try:
            self._open()
        except BaseException:
            self._lock_file.close()
            raise
        self._read_uri = self.path.resolve().as_uri() + "?mode=ro"
        self._bulk_uri = self.bulk_path.resolve().as_uri() + "?mode=ro"
        self._ids = threading.Lock()
        self._closed = False
        self._records, self._bulk = _Writer(self._db, "records"), _Writer(self._bulk_db, "bulk")
        for writer, then in ((self._records, None), (self._bulk, self._records)):
            writer.thread = threading.Thread(target=self._write_loop, args=(writer, then),
                                             name=f"run-store-{writer.name}-writer", daemon=True)
            writer.thread.start()
        self._encodes: queue.Queue[Any] = queue.Queue(maxsize=ENCODE_QUEUE_LIMIT)
        self.checkpoints_coalesced = 0   # checkpoints not encoded: a newer one of the run was waiting
        self._encoding = 0               # checkpoints handed to the encoder and not yet encoded or skipped
        self.last_encode_seconds = 0.0   # wall time the last checkpoint took to encode
        self._encoding_lock = threading.Lock()
        self._encoder = threading.Thread(target=self._encode_loop, name="run-store-encoder", daemon=True)
        self._encoder.start()
        self._stopping = threading.Event()
        self._checkpointer = threading.Thread(target=self._checkpoint_loop, name="run-store-wal-checkpointer",
                                              daemon=True)
        self._checkpointer.start()

    def _open(self) -> None:
        """Check both files, open their writer connections (WAL), create or check the schema, and
        move a schema-1 store's bulk tables to the bulk file."""
        self.bulk_path = bulk_path(self.path)
        check_database_file(self.path)
        check_database_file(self.bulk_path)
        created = [path for path in (self.path, self.bulk_path) if not path.exists()]
        self._db = _connect(self.path)
        self._bulk_db: sqlite3.Connection | None = None
        try:
            try:
                version = check_store_contents(self._db, self.path, created=True)
            except sqlite3.DatabaseError as error:
                raise StoreCorruptError(f"run store {self.path.name} cannot be read ({error}): refusing to open it") \
                    from None
            if version is not None and version >= 2 and not self.bulk_path.exists():
                raise _missing_bulk(self.path)
            self._bulk_db = _connect(self.bulk_path)
            try:
                check_bulk_contents(self._bulk_db, "main", self.bulk_path, created=True)
            except sqlite3.DatabaseError as error:
                raise StoreCorruptError(f"run store {self.bulk_path.name} cannot be read ({error}): refusing to "
                                        "open it") from None
            store_id = None if version is None else _meta_value(self._db, "main.meta", "store_id")
            bulk_id = _meta_value(self._bulk_db, "main.bulk_meta", "store_id")
            check_pair(self.path, store_id, bulk_id)
            for db, path in ((self._db, self.path), (self._bulk_db, self.bulk_path)):
                _use_wal(db, path)
                db.execute("PRAGMA wal_autocheckpoint=0")     # the checkpointer thread does it
        except BaseException:
            for db in (self._db, self._bulk_db):
                if db is not None:
                    db.close()
            for path in created:            # a refused open leaves no new file behind
                for suffix in ("", "-wal", "-shm"):
                    Path(str(path) + suffix).unlink(missing_ok=True)
            raise
        self._bulk_db.executescript(_BULK_SCHEMA)
        self._bulk_db.execute("INSERT OR IGNORE INTO bulk_meta (key, value) VALUES ('schema_version', ?)",
                              (str(SCHEMA_VERSION),))
        if version == 1:
            self._move_bulk_tables()
        self._schema = SCHEMA_VERSION
        self._db.executescript(_SCHEMA)
        if version is None:
            self._db.execute("INSERT INTO meta (key, value) VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        if store_id is None:            # this file first: a crash between the two leaves a pair that reopens
            store_id = uuid.uuid4().hex
            self._db.execute("INSERT INTO meta (key, value) VALUES ('store_id', ?)", (store_id,))
        if bulk_id is None:
            self._bulk_db.execute("INSERT INTO bulk_meta (key, value) VALUES ('store_id', ?)", (store_id,))
        self._next_run_id = 1 + self._db.execute("SELECT COALESCE(MAX(id), 0) FROM runs").fetchone()[0]
        self._next_command_id = 1 + self._db.execute("SELECT COALESCE(MAX(id), 0) FROM commands").fetchone()[0]

    def _move_bulk_tables(self) -> None:
        """Schema 1 -> 2: copy the samples and checkpoints to the bulk file (one transaction there),
        then, in one transaction here, drop them, move each run's scenario out of its ``runs`` row
        into ``run_scenarios`` and say schema 2.  Interrupted after the first, the next open copies
        again (the same ids replace the same rows) and finishes."""
        db = self._db
        db.execute("ATTACH DATABASE ? AS bulk", (str(self.bulk_path),))
        try:
            db.execute("BEGIN IMMEDIATE")
            for table in _BULK_TABLES:
                db.execute(f"INSERT OR REPLACE INTO bulk.{table} SELECT * FROM main.{table}")
            db.execute("COMMIT")
            db.execute("BEGIN IMMEDIATE")
            for table in _BULK_TABLES:
                db.execute(f"DROP TABLE main.{table}")
            db.execute("CREATE TABLE main.run_scenarios (run_id INTEGER PRIMARY KEY, scenario TEXT NOT NULL)")
            db.execute("INSERT INTO main.run_scenarios (run_id, scenario) SELECT id, scenario FROM main.runs")
            db.execute("ALTER TABLE main.runs DROP COLUMN scenario")
            db.execute("UPDATE main.meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION),))
            db.execute("COMMIT")
        except sqlite3.Error:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
        finally:
            db.execute("DETACH DATABASE bulk")

    # ------------------------------------------------------------------ writing
    def _submit(self, write: _Write, bulk: bool = False) -> None:
        """Queue ``write`` for the records file's writer (``bulk``: the bulk file's)."""
        if self._closed:
            raise StoreError("the run store is closed")
        (self._bulk if bulk else self._records).queue.put(write)

    def start_run(self, name: str, scenario: dict[str, Any], source: str) -> int:
        """A new live run of ``scenario`` (the scenario as loaded, JSON-able); its id."""
        with self._ids:
            run_id, self._next_run_id = self._next_run_id, self._next_run_id + 1
        row = (run_id, name, source, time.time(), "live")
        self._submit(_Write(lambda: [("INSERT INTO runs (id, name, source, started, status) VALUES (?, ?, ?, ?, ?)",
                                      [row]),
                                     ("INSERT INTO run_scenarios (run_id, scenario) VALUES (?, ?)",
                                      [(run_id, _json(scenario))])]))
        return run_id

    def finish_run(self, run_id: int, status: str = "finished") -> None:
        row = (status, time.time(), run_id)
        self._submit(_Write(lambda: [("UPDATE runs SET status = ?, finished = ? WHERE id = ?", [row])]))

    def resume_run(self, run_id: int, t: float) -> None:
        """The run goes on from its checkpoint at sim time ``t``: live again, and the samples after
        ``t`` are dropped (the resumed simulation records them afresh).  Events and commands stay."""
        self._submit(_Write(lambda: [
            ("UPDATE runs SET status = 'live', finished = NULL, last_t = ? WHERE id = ?", [(t, run_id)])]))
        self._submit(_Write(lambda: [
            ("DELETE FROM samples WHERE run_id = ? AND t > ?", [(run_id, t)]),
            ("DELETE FROM checkpoints WHERE run_id = ? AND t > ?", [(run_id, t)])]), bulk=True)

    def add_events(self, run_id: int, events: list[dict[str, Any]]) -> None:
        """Events with their ``seq`` (unique across runs; a seq already stored is ignored, so a
        re-sent event is harmless).  The dicts must not be changed after the call."""
        if not events:
            return
        last = events[-1]

        def prepare() -> list[tuple[str, list[tuple[Any, ...]]]]:
            rows = [(int(event["seq"]), run_id, str(event["type"]), event.get("t"), event.get("step"),
                     _json({k: v for k, v in event.items() if k not in EVENT_CORE_FIELDS})) for event in events]
            return [("INSERT OR IGNORE INTO events (seq, run_id, type, t, step, data) VALUES (?, ?, ?, ?, ?, ?)",
                     rows)]

        progress = None if last.get("t") is None or last.get("step") is None else \
            (run_id, float(last["t"]), int(last["step"]))
        self._submit(_Write(prepare, progress))

    def add_command(self, run_id: int, *, seq_hint: int | None, t: float | None, step: int | None, name: str,
                    source: str, client: str | None, params: dict[str, Any], ok: bool,
                    message: str | None = None) -> CommandRecord:
        """One audit-trail row (call :meth:`flush` before acknowledging the command)."""
        with self._ids:
            command_id, self._next_command_id = self._next_command_id, self._next_command_id + 1
        record = CommandRecord(command_id, run_id, seq_hint, time.time(), t, step, name, source, client,
                               dict(params), bool(ok), message)
        row = (record.id, run_id, seq_hint, record.wall_time, t, step, name, source, client, _json(record.params),
               int(record.ok), message)
        self._submit(_Write(lambda: [("INSERT INTO commands (id, run_id, seq_hint, wall_time, t, step, name, source, "
                                      "client, params, ok, message) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                                      [row])]))
        return record

    def add_checkpoint(self, run_id: int, t: float, step: int, blob: bytes | Callable[[], bytes]) -> None:
        """A checkpoint (bytes, or a function that makes them, called on the encoder thread); the
        newest CHECKPOINTS_KEPT of the run are kept."""
        if callable(blob):
            if self._closed:
                raise StoreError("the run store is closed")
            with self._encoding_lock:
                self._encoding += 1
            self._encodes.put((run_id, t, step, blob))
            return
        self._submit(self._checkpoint_write(run_id, t, step, blob), bulk=True)

    @property
    def encoding(self) -> bool:
        """Whether a checkpoint is waiting for the encoder or being encoded."""
        return self._encoding > 0

    def _checkpoint_write(self, run_id: int, t: float, step: int, data: bytes) -> _Write:
        def prepare() -> list[tuple[str, list[tuple[Any, ...]]]]:
            return [("INSERT INTO checkpoints (run_id, t, step, blob) VALUES (?, ?, ?, ?)",
                     [(run_id, float(t), int(step), sqlite3.Binary(data))]),
                    ("DELETE FROM checkpoints WHERE run_id = ? AND id NOT IN "
                     "(SELECT id FROM checkpoints WHERE run_id = ? ORDER BY id DESC LIMIT ?)",
                     [(run_id, run_id, CHECKPOINTS_KEPT)])]

        return _Write(prepare, (run_id, float(t), int(step)))

    def _encode_loop(self) -> None:
        """The checkpoint encoder: encodes in order and hands each result (and each flush marker, so
        a full flush waits for the checkpoints before it) to the bulk writer.

        It takes everything waiting at once, and a checkpoint with a newer one of the same run
        behind it (before the next flush marker) is not encoded: the newer one holds every change
        the older one holds, and a run only ever resumes from its newest.  So a burst of operator
        commands while paused (each asks for a checkpoint, ~60 ms of encoding at 10k aircraft)
        costs one encode per round, not one each, and the queue does not fill and block them."""
        while True:
            batch = [self._encodes.get()]
            while True:
                try:
                    batch.append(self._encodes.get_nowait())
                except queue.Empty:
                    break
            for position, item in enumerate(batch):
                if item is _STOP or isinstance(item, _Flush):
                    self._bulk.queue.put(item)
                    if item is _STOP:
                        return
                    continue
                try:
                    if _superseded(batch, position):
                        self.checkpoints_coalesced += 1
                        continue
                    run_id, t, step, encode = item
                    started = time.perf_counter()
                    data = encode()
                    self.last_encode_seconds = time.perf_counter() - started
                    self._bulk.queue.put(self._checkpoint_write(run_id, t, step, data))
                except Exception as error:      # a failing encoder: that checkpoint only
                    self._bulk.pending_error = StoreError(f"a checkpoint was dropped: {error!r}")
                finally:
                    with self._encoding_lock:
                        self._encoding -= 1

    def add_sample(self, run_id: int, t: float, step: int, callsign: np.ndarray, x: np.ndarray, y: np.ndarray,
                   heading: np.ndarray, speed: np.ndarray, priority: np.ndarray, mode: np.ndarray,
                   status: np.ndarray, copy: bool = True) -> None:
        """One trajectory sample: equal-length columns, one row per aircraft (internal units:
        heading in radians CCW from +x, speed in length/s).  Copied here (``copy=False``: the caller
        hands over arrays nobody else holds, taken as they are where their type fits); encoded on
        the writer."""
        columns = {"x": x, "y": y, "heading": heading, "speed": speed, "priority": priority, "mode": mode,
                   "status": status}
        n = len(callsign)
        if any(len(values) != n for values in columns.values()):
            raise ValueError("sample columns differ in length")
        take = np.array if copy else np.asarray
        copies = {name: take(values, dtype=SAMPLE_DTYPES[name]) for name, values in columns.items()}
        names = take(callsign, dtype=object)

        def prepare() -> list[tuple[str, list[tuple[Any, ...]]]]:
            packed = [_pack(copies[name], dtype) for name, dtype in SAMPLE_DTYPES.items()]
            callsigns = zlib.compress("\n".join(names.tolist()).encode("utf-8"), SAMPLE_COMPRESSION)
            return [(f"INSERT INTO samples (run_id, t, step, n, {', '.join(SAMPLE_FIELDS)}) "
                     f"VALUES ({', '.join('?' * (4 + len(SAMPLE_FIELDS)))})",
                     [(run_id, float(t), int(step), n, callsigns, *packed)])]

        self._submit(_Write(prepare, (run_id, float(t), int(step))), bulk=True)

    def put_scenario(self, name: str, scenario: dict[str, Any], source: str) -> None:
        """Store (or replace) a scenario by name; returns once it is committed."""
        now = time.time()
        row = (name, source, _json(scenario), now, now)
        self._submit(_Write(lambda: [("INSERT INTO scenarios (name, source, scenario, created, updated) "
                                      "VALUES (?, ?, ?, ?, ?) ON CONFLICT (name) DO UPDATE SET "
                                      "source = excluded.source, scenario = excluded.scenario, "
                                      "updated = excluded.updated", [row])]))
        self.flush()

    def flush(self, timeout: float | None = 30.0, records_only: bool = False) -> None:
        """Block until everything submitted before this call is committed (``records_only``: only
        the records, events and audit rows, not the samples and checkpoints).  Raises StoreError if a
        write failed since the last flush, TimeoutError if the writers did not get there in time."""
        if self._closed:
            raise StoreError("the run store is closed")
        deadline = None if timeout is None else time.monotonic() + timeout
        error: StoreError | None = None
        # through the encoder (the checkpoints before it), then the bulk writer, which hands the runs'
        # progress to the records writer before it releases the marker; then the records writer
        for queue_ in ((self._encodes,) if not records_only else ()) + (self._records.queue,):
            marker = _Flush(threading.Event())
            queue_.put(marker)
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not marker.done.wait(left):
                raise TimeoutError(f"run store writes not committed within {timeout} s")
            error = error or marker.error
        if error is not None:
            raise error

    def close(self, timeout: float | None = 60.0) -> None:
        """Commit what is queued, stop the writers, close the files (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._encodes.put(_STOP)    # the encoder passes it to the bulk writer, that to the records writer
        self._encoder.join(timeout)
        for writer in (self._bulk, self._records):
            assert writer.thread is not None
            writer.thread.join(timeout)
        self._stopping.set()
        self._checkpointer.join(timeout)
        if not any(writer.thread is not None and writer.thread.is_alive() for writer in (self._bulk, self._records)):
            self._bulk_db.close()
            self._db.close()
            self._lock_file.close()

    def __enter__(self) -> "RunStore":
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()

    def _checkpoint_loop(self) -> None:
        """Copy each file's write-ahead log back into it once the log holds WAL_CHECKPOINT_BYTES, on
        this thread's own connections (a passive checkpoint runs alongside the writers).  SQLite's
        automatic checkpoint ran on the committing writer: the records commit that crossed the
        threshold paid for copying the log and an fsync (up to 60 ms at 10k aircraft)."""
        files = [(path, Path(str(path) + "-wal")) for path in (self.path, self.bulk_path)]
        connections = {path: sqlite3.connect(path, isolation_level=None, check_same_thread=False, timeout=30)
                       for path, _ in files}
        try:
            while not self._stopping.wait(WAL_CHECK_INTERVAL):
                for path, wal in files:
                    try:
                        if wal.exists() and wal.stat().st_size >= WAL_CHECKPOINT_BYTES:
                            connections[path].execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()
                    except (OSError, sqlite3.Error) as error:      # busy, or the file went: next time
                        logger.debug("run store: WAL checkpoint of %s skipped: %s", path.name, error)
        finally:
            for db in connections.values():
                db.close()

    def _write_loop(self, writer: _Writer, then: _Writer | None) -> None:
        """``writer``'s thread: commit what has queued up (up to a flush marker) as one transaction,
        release the markers; ``then``: the writer the committed runs' progress and the stop go to."""
        stop = False
        while not stop:
            items = [writer.queue.get()]
            while len(items) < BATCH_LIMIT and not isinstance(items[-1], _Flush) and items[-1] is not _STOP:
                try:                            # a flush waits for no later write
                    items.append(writer.queue.get_nowait())
                except queue.Empty:
                    break
            stop = items[-1] is _STOP
            progress = self._commit_writes(writer, [item for item in items if isinstance(item, _Write)],
                                           with_progress=then is None)
            if then is not None:
                for run_id, (t, step) in progress.items():
                    then.queue.put(_Write(lambda: [], (run_id, t, step)))
            writer.release([item for item in items if isinstance(item, _Flush)])
        if then is not None:
            then.queue.put(_STOP)

    def _commit_writes(self, writer: _Writer, writes: list[_Write],
                       with_progress: bool) -> dict[int, tuple[float, int]]:
        """Prepare ``writes`` (a failing one is dropped and reported at the next flush) and commit
        them in one transaction, with the runs' progress if ``with_progress`` (the records file).
        Returns the progress the committed writes made (nothing if the transaction failed)."""
        statements: list[tuple[str, list[tuple[Any, ...]]]] = []
        progress: dict[int, tuple[float, int]] = {}
        for write in writes:
            try:
                statements.extend(write.prepare())
            except Exception as error:   # a bad value or a failing encoder: that write only
                writer.pending_error = StoreError(f"a run store write was dropped: {error!r}")
                continue
            if write.progress is not None:
                run_id, t, step = write.progress
                if run_id not in progress or t >= progress[run_id][0]:
                    progress[run_id] = (t, step)
        if with_progress and progress:
            statements.append(("UPDATE runs SET last_t = ?, last_step = ? WHERE id = ? AND "
                               "(last_t IS NULL OR last_t <= ?)",
                               [(t, step, run_id, t) for run_id, (t, step) in progress.items()]))
        if not statements:
            return progress
        return progress if self._commit(writer, statements) else {}

    @staticmethod
    def _commit(writer: _Writer, statements: list[tuple[str, list[tuple[Any, ...]]]]) -> bool:
        db = writer.db
        try:
            db.execute("BEGIN IMMEDIATE")
            for sql, rows in statements:
                db.executemany(sql, rows)
            db.execute("COMMIT")
            return True
        except sqlite3.Error as error:
            if db.in_transaction:
                db.execute("ROLLBACK")
            writer.pending_error = StoreError(f"run store transaction of {len(statements)} writes failed "
                                              f"({writer.name} file): {error}")
            return False


SAMPLE_INTERVAL = 1.0          # s of sim time between trajectory samples
CHECKPOINT_INTERVAL = 10.0     # s of sim time between checkpoints


class RunRecorder:
    """The recording cadence of one live run: call :meth:`after_step` under the simulation's lock
    after every step (and after a command, with its events).  It enqueues the events, a sample of the
    rows in the world every ``sample_interval`` s of sim time and a checkpoint every
    ``checkpoint_interval`` s; on the caller's thread it only copies arrays (the checkpoint is
    pickled and compressed by the store's writer)."""

    def __init__(self, store: RunStore, run_id: int, sim: Simulation,
                 sample_interval: float = SAMPLE_INTERVAL, checkpoint_interval: float = CHECKPOINT_INTERVAL):
        self.store, self.run_id = store, run_id
        self.sample_interval, self.checkpoint_interval = sample_interval, checkpoint_interval
        now = float(sim.world.time)
        self.next_sample = now            # the first call records a sample and a checkpoint
        self.next_checkpoint = now

    def after_step(self, sim: Simulation, events: list[dict[str, Any]]) -> None:
        world = sim.world
        self.store.add_events(self.run_id, events)
        t, step = float(world.time), int(world.step_index)
        tolerance = 1e-6 * max(sim.config.dt, 1e-9)
        if t >= self.next_sample - tolerance:
            rows = np.flatnonzero(in_world(world))
            position = world.position[rows]       # every column a fresh gather: handed over, not copied again
            self.store.add_sample(self.run_id, t, step, world.callsign[rows], position[:, 0], position[:, 1],
                                  world.heading[rows], world.speed[rows], world.priority[rows], world.mode[rows],
                                  world.status[rows], copy=False)
            self.next_sample = _next_multiple(t, self.sample_interval, tolerance)
        if t >= self.next_checkpoint - tolerance:
            state = capture_state(sim)
            self.store.add_checkpoint(self.run_id, t, step, lambda: encode_state(state))
            self.next_checkpoint = _next_multiple(t, self.checkpoint_interval, tolerance)


    def checkpoint(self, sim: Simulation) -> None:
        """A checkpoint now, off the cadence (after an operator's change, at a stop); the next periodic
        one stays on its grid."""
        state = capture_state(sim)
        self.store.add_checkpoint(self.run_id, float(sim.world.time), int(sim.world.step_index),
                                  lambda: encode_state(state))


def _superseded(batch: list[Any], position: int) -> bool:
    """Whether the checkpoint at ``position`` of the encoder's batch has a newer one of the same run
    behind it before the next flush marker (or the stop)."""
    run_id = batch[position][0]
    for later in batch[position + 1:]:
        if later is _STOP or isinstance(later, _Flush):
            return False
        if later[0] == run_id:
            return True
    return False


def _next_multiple(t: float, interval: float, tolerance: float) -> float:
    """The first multiple of ``interval`` after ``t`` (on a fixed grid, so no drift)."""
    return (math.floor((t + tolerance) / interval) + 1) * interval
