"""The durable run store: checkpoint codec, SQLite store (WAL, batching, durability after kill -9,
refusal of damaged files), exports and the /runs routes."""

from __future__ import annotations

import csv
import io
import os
import pickle
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from nav_core.engine import Simulation
from nav_core.generator import uniform_traffic
from nav_core.scenario import build_simulation, load_scenario
from nav_core.state import ARRAY_FIELDS
from server.api import install_error_handlers
from server.checkpoint_codec import (FORMAT_VERSION, MAGIC, CheckpointError, decode_simulation, encode_simulation)
from server.run_store import (CHECKPOINTS_KEPT, RunReader, RunRecorder, RunStore, StoreCorruptError, StoreError,
                              _Write, bulk_path)
from server.runs_api import runs_router

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def same_world(a: Simulation, b: Simulation) -> bool:
    for name in ARRAY_FIELDS:
        left, right = getattr(a.world, name), getattr(b.world, name)
        if not np.array_equal(left, right, equal_nan=left.dtype.kind == "f"):
            return False
    return a.world.time == b.world.time and a.world.step_index == b.world.step_index


def step(sim: Simulation, count: int) -> None:
    for _ in range(count):
        sim.step()


def event(seq: int, kind: str = "arrival", t: float = 0.0, **fields: object) -> dict[str, object]:
    return {"seq": seq, "type": kind, "t": t, "step": int(round(t * 100)), **fields}


def add_sample(store: RunStore, run_id: int, t: float, rows: list[tuple]) -> None:
    """rows: (callsign, x, y, heading, speed, priority, mode, status)."""
    names, *columns = (np.array(column) for column in zip(*rows))
    store.add_sample(run_id, t, int(t), names.astype(object), *columns)


@pytest.fixture
def store(tmp_path: Path):
    with RunStore(tmp_path / "runs.sqlite") as opened:
        yield opened


# --------------------------------------------------------------------------- checkpoint codec
@pytest.mark.parametrize("name", ["stream_crossing", "emergency_reassign"])
def test_decoded_simulation_continues_bit_identically(name: str) -> None:
    original = build_simulation(load_scenario(name))
    step(original, 40)
    decoded = decode_simulation(encode_simulation(original))
    step(original, 300)
    step(decoded, 300)
    assert same_world(original, decoded)
    assert np.array_equal(original.los_keys, decoded.los_keys)
    assert original.events == decoded.events


def test_a_checkpoint_from_before_a_world_field_existed_resumes() -> None:
    """A checkpoint written by an older version lacks the per-aircraft fields added since (e.g. the
    unable report): it decodes with them at a new row's value and steps on; a missing core field is
    a clear CheckpointError."""
    from server.checkpoint_codec import capture_state, encode_state
    original = build_simulation(load_scenario("sector_random_50"))
    step(original, 20)
    state = capture_state(original)
    for name in ("unable", "unable_steps", "progress_ref_time", "command_heading", "progress_marks"):
        del state["world"].__dict__[name]               # as pickled before these fields existed
    decoded = decode_simulation(encode_state(state))
    world = decoded.world
    assert not world.unable.any() and not world.unable_steps.any() and np.isnan(world.command_heading).all()
    assert np.array_equal(world.progress_ref_time, world.spawn_time) and world.progress_marks.shape == (world.size, 7)
    assert np.isnan(world.progress_marks).all()
    step(decoded, 30)
    assert decoded.world.step_index == original.world.step_index + 30
    state = capture_state(original)
    del state["world"].__dict__["position"]
    with pytest.raises(CheckpointError, match="position"):
        decode_simulation(encode_state(state))


def test_neighbour_cache_is_kept_for_exactness() -> None:
    """100 aircraft: the checkpoint keeps the neighbour cache (its anchor and candidate list, which
    set the order of the pair products and the steps at which it is rebuilt), so the continuation
    is exact; with a cache rebuilt at the restore it is the same flight up to rounding only."""
    original = build_simulation(uniform_traffic(100, seed=3))
    step(original, 30)
    blob = encode_simulation(original)
    decoded, rebuilt = decode_simulation(blob), decode_simulation(blob)
    assert np.array_equal(original.cache.anchor, decoded.cache.anchor)
    assert np.array_equal(original.cache.i, decoded.cache.i) and np.array_equal(original.cache.j, decoded.cache.j)
    rebuilt.cache.invalidate()
    for sim in (original, decoded, rebuilt):
        step(sim, 40)
    assert same_world(original, decoded)
    assert np.allclose(original.world.position, rebuilt.world.position, rtol=0.0, atol=1e-6)


def test_codec_refuses_foreign_globals_and_other_formats() -> None:
    class Exploit:
        def __reduce__(self):
            return (os.system, ("echo owned",))

    tampered = MAGIC + FORMAT_VERSION.to_bytes(2, "big") + zlib.compress(pickle.dumps({"world": Exploit()}))
    with pytest.raises(CheckpointError, match="not allowed"):
        decode_simulation(tampered)
    good = encode_simulation(build_simulation(load_scenario("stream_crossing")))
    with pytest.raises(CheckpointError, match="format"):
        decode_simulation(good[:8] + (FORMAT_VERSION + 1).to_bytes(2, "big") + good[10:])
    with pytest.raises(CheckpointError):
        decode_simulation(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        decode_simulation(good[: len(good) // 2])


# --------------------------------------------------------------------------- the store
def test_database_is_in_wal_mode(store: RunStore) -> None:
    store.start_run("r", {}, "api")
    store.flush()
    for path in (store.path, store.bulk_path):
        with sqlite3.connect(path) as db:
            assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_events_commands_checkpoints_and_samples_round_trip(store: RunStore) -> None:
    run = store.start_run("stream_crossing", {"name": "stream_crossing", "units": "unitless"}, "startup")
    store.add_events(run, [event(1, t=0.5, callsign="A1", bound=float("inf")), event(2, "stall", t=1.0)])
    store.add_events(run, [event(3, t=1.5, pair=["A1", "A2"])])
    record = store.add_command(run, seq_hint=3, t=1.5, step=150, name="patch_aircraft", source="viewer",
                               client="10.0.0.7", params={"callsign": "A1", "priority": 2}, ok=True, message=None)
    store.add_command(run, seq_hint=3, t=1.5, step=150, name="patch_aircraft", source="api", client="10.0.0.8",
                      params={"callsign": "ZZ"}, ok=False, message="unknown callsign ZZ")
    for k in range(CHECKPOINTS_KEPT + 2):
        store.add_checkpoint(run, float(k), k * 100, f"blob{k}".encode())
    callsigns = np.array(["A1", "A2", "A3"], dtype=object)
    for k in range(3):
        store.add_sample(run, float(k), k * 100, callsigns, np.arange(3.0) + k, -np.arange(3.0), np.full(3, 0.25),
                         np.ones(3), np.array([1, 2, 0]), np.array([0, 0, 2]), np.array([0, 1, 0]))
    store.flush()

    events, next_since = store.events(run)
    assert [e["seq"] for e in events] == [1, 2, 3] and next_since == 3
    assert events[0] == {"seq": 1, "type": "arrival", "t": 0.5, "step": 50, "callsign": "A1", "bound": None}
    assert events[2]["pair"] == ["A1", "A2"]
    assert store.events(run, since=1, type="arrival") == ([events[2]], 3)
    assert store.events(run, since=0, limit=2)[1] == 2

    commands, _ = store.commands(run)
    assert commands[0] == record and commands[0].client == "10.0.0.7" and commands[0].source == "viewer"
    assert not commands[1].ok and commands[1].message == "unknown callsign ZZ"
    assert store.commands(run, since=commands[0].id)[0] == [commands[1]]

    assert store.last_checkpoint(run) == (float(CHECKPOINTS_KEPT + 1), (CHECKPOINTS_KEPT + 1) * 100,
                                          f"blob{CHECKPOINTS_KEPT + 1}".encode())
    columns = store.trajectories(run, 1.0, 2.0)
    assert columns["t"].tolist() == [1.0] * 3 + [2.0] * 3
    assert columns["callsign"].tolist() == ["A1", "A2", "A3"] * 2
    assert columns["x"].tolist() == [1.0, 2.0, 3.0, 2.0, 3.0, 4.0]
    assert columns["priority"].tolist() == [1, 2, 0] * 2 and columns["mode"].tolist() == [0, 0, 2] * 2
    assert store.trajectories(run, callsign="A2")["x"].tolist() == [1.0, 2.0, 3.0]

    summary = store.run(run)
    assert summary is not None
    assert summary.run.name == "stream_crossing" and summary.run.status == "live"
    assert summary.event_counts == {"arrival": 2, "stall": 1} and summary.commands == 2
    assert summary.checkpoints == CHECKPOINTS_KEPT and summary.samples == 3
    assert summary.run.last_t == float(CHECKPOINTS_KEPT + 1)
    assert store.run_scenario(run) == {"name": "stream_crossing", "units": "unitless"}
    store.finish_run(run, "finished")
    store.flush()
    assert store.latest_run().status == "finished"
    assert store.run(run + 1) is None


def test_seq_and_ids_continue_across_reopen(tmp_path: Path) -> None:
    path = tmp_path / "runs.sqlite"
    with RunStore(path) as first:
        run = first.start_run("a", {}, "startup")
        first.add_events(run, [event(seq) for seq in range(1, 41)])
        first.add_command(run, seq_hint=40, t=0.0, step=0, name="play", source="api", client=None, params={}, ok=True)
    with RunStore(path) as second:
        assert second.max_event_seq() == 40
        assert second.latest_run().id == run
        again = second.start_run("b", {}, "startup")
        second.add_events(again, [event(41), event(5)])       # a seq already stored is ignored
        command = second.add_command(again, seq_hint=41, t=0.0, step=0, name="pause", source="api", client=None,
                                     params={}, ok=True)
        second.flush()
        assert again == run + 1 and command.id == 2
        assert second.max_event_seq() == 41
        assert [e["seq"] for e in second.events(again)[0]] == [41]


def test_reads_run_concurrently_with_writes(store: RunStore) -> None:
    run = store.start_run("busy", {}, "api")
    store.flush()
    seen: list[int] = []
    errors: list[BaseException] = []
    done = threading.Event()

    def read() -> None:
        try:
            while not done.is_set():
                summary = store.run(run)
                seen.append(summary.events)
                store.events(run, since=max(0, summary.events - 50))
        except BaseException as error:   # surfaced below
            errors.append(error)

    reader = threading.Thread(target=read)
    reader.start()
    for chunk in range(100):
        store.add_events(run, [event(chunk * 100 + k + 1, t=chunk) for k in range(100)])
        if chunk % 10 == 0:
            store.flush()
    store.flush()
    done.set()
    reader.join()
    assert not errors
    assert seen == sorted(seen) and len(seen) > 1
    assert store.run(run).events == 10_000


def test_a_failed_write_is_reported_by_flush(store: RunStore) -> None:
    run = store.start_run("r", {}, "api")

    def broken_encoder() -> bytes:
        raise RuntimeError("encoder failed")

    store.add_checkpoint(run, 1.0, 1, broken_encoder)
    store.add_events(run, [event(1)])
    with pytest.raises(StoreError, match="encoder failed"):
        store.flush()
    store.flush()                       # reported once; the other writes of the batch committed
    assert store.events(run)[0][0]["seq"] == 1 and store.last_checkpoint(run) is None


def test_a_command_flush_does_not_wait_for_a_checkpoint_being_encoded(store: RunStore) -> None:
    run = store.start_run("r", {}, "api")
    release, encoding = threading.Event(), threading.Event()

    def slow_encoder() -> bytes:
        encoding.set()
        assert release.wait(10)
        return b"late checkpoint"

    store.add_checkpoint(run, 1.0, 1, slow_encoder)
    assert encoding.wait(5)
    store.add_command(run, seq_hint=None, t=1.0, step=1, name="patch_aircraft", source="api", client=None,
                      params={"callsign": "A1"}, ok=True)
    store.flush(timeout=5, records_only=True)          # the audit row is committed while the encoder is busy
    assert len(store.commands(run)[0]) == 1 and store.last_checkpoint(run) is None
    with pytest.raises(TimeoutError):
        store.flush(timeout=0.2)                        # a full flush waits for the checkpoint
    release.set()
    store.flush(timeout=10)
    assert store.last_checkpoint(run) == (1.0, 1, b"late checkpoint")


SAMPLE_ROW = ("INSERT INTO samples (run_id, t, step, n, callsign, x, y, heading, speed, priority, mode, status) "
              "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)")


def test_a_command_flush_does_not_wait_for_a_bulk_write_being_committed(store: RunStore) -> None:
    """A trajectory sample holding the bulk file's writer (being prepared) when an audit row comes:
    the audit row is committed in the records file and its records-only flush released meanwhile; a
    full flush waits for the sample; nothing is lost, and the sample's progress reaches the run."""
    run = store.start_run("r", {}, "api")
    store.flush()
    sample_started, release_sample = threading.Event(), threading.Event()

    def slow_sample() -> list:
        sample_started.set()
        assert release_sample.wait(10)
        return [(SAMPLE_ROW, [(run, 1.0, 1, 0, *([b""] * 8))])]

    store._submit(_Write(slow_sample, (run, 1.0, 1)), bulk=True)
    assert sample_started.wait(5)
    store.add_command(run, seq_hint=None, t=1.0, step=1, name="patch_aircraft", source="api", client=None,
                      params={"callsign": "A1"}, ok=True)
    store.flush(timeout=5, records_only=True)   # the bulk writer is still inside the sample
    assert len(store.commands(run)[0]) == 1 and store.run(run).samples == 0
    with pytest.raises(TimeoutError):
        store.flush(timeout=0.2)                # a full flush waits for the sample
    release_sample.set()
    store.flush(timeout=10)
    summary = store.run(run)
    assert summary.samples == 1 and (summary.run.last_t, summary.run.last_step) == (1.0, 1)
    with sqlite3.connect(store.bulk_path) as db:
        assert db.execute("SELECT count(*) FROM samples WHERE run_id = ?", (run,)).fetchone()[0] == 1
    with sqlite3.connect(store.path) as db:
        tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert "samples" not in tables and "checkpoints" not in tables and {"runs", "events", "commands"} <= tables


def test_a_failed_bulk_write_is_reported_at_the_next_full_flush_and_makes_no_progress(store: RunStore) -> None:
    run = store.start_run("r", {}, "api")
    store._submit(_Write(lambda: [("INSERT INTO no_such_table VALUES (?)", [(1,)])], (run, 5.0, 5)), bulk=True)
    store.add_events(run, [event(1, t=1.0)])
    store.flush(records_only=True)              # the records file's writer has nothing to report
    with pytest.raises(StoreError, match="bulk file"):
        store.flush()
    store.flush()                               # reported once
    assert store.run(run).run.last_t == 1.0     # the event's progress, not the failed sample's


def test_a_runs_progress_does_not_rewrite_its_scenario(store: RunStore) -> None:
    """Every step's events advance the run's last t; the scenario as loaded (megabytes at 10k
    aircraft and more) is in a row of its own, so that update writes a page or two to the log, not
    the whole scenario again (at 100k aircraft that made an audit row wait 0.6 s)."""
    scenario = {"name": "big", "aircraft": [{"callsign": f"A{i}", "note": "x" * 200} for i in range(20_000)]}
    run = store.start_run("big", scenario, "startup")
    store.flush()
    with sqlite3.connect(store.path) as db:
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")       # the log starts empty
        for k in range(20):
            store.add_events(run, [event(k + 1, t=float(k))])
            store.flush(records_only=True)
        frames = db.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()[1]
    assert store.run_scenario(run) == scenario and store.latest_run().last_t == 19.0
    assert 0 < frames < 200, f"{frames} pages written for 20 small commits"


def schema_1_store(path: Path) -> None:
    """A store as schema 1 wrote it: one file, the samples and checkpoints in it."""
    with RunStore(path) as store:
        run = store.start_run("old", {"name": "old"}, "startup")
        store.add_events(run, [event(1, t=1.0)])
        store.add_checkpoint(run, 1.0, 100, b"old checkpoint")
        add_sample(store, run, 1.0, [("A1", 1.0, 2.0, 0.5, 3.0, 1, 0, 0)])
    with sqlite3.connect(path) as db:
        db.execute(f"ATTACH DATABASE ? AS bulk", (str(bulk_path(path)),))
        for table in ("checkpoints", "samples"):
            schema = db.execute("SELECT sql FROM bulk.sqlite_master WHERE name = ?", (table,)).fetchone()[0]
            db.execute(schema)
            db.execute(f"INSERT INTO main.{table} SELECT * FROM bulk.{table}")
        db.execute("ALTER TABLE runs ADD COLUMN scenario TEXT")       # schema 1 kept it in the run's row
        db.execute("UPDATE runs SET scenario = (SELECT scenario FROM run_scenarios WHERE run_id = runs.id)")
        db.execute("DROP TABLE run_scenarios")
        db.execute("UPDATE meta SET value = '1' WHERE key = 'schema_version'")
        db.commit()
        db.execute("DETACH DATABASE bulk")
    for suffix in ("", "-wal", "-shm"):
        Path(str(bulk_path(path)) + suffix).unlink(missing_ok=True)


def test_a_schema_1_store_is_read_as_it_is_and_moved_to_two_files_by_a_writer(tmp_path: Path) -> None:
    path = tmp_path / "runs.sqlite"
    schema_1_store(path)
    reader = RunReader(path)                    # read as it is: nothing is moved
    assert reader.last_checkpoint(1) == (1.0, 100, b"old checkpoint") and reader.run_scenario(1) == {"name": "old"}
    assert reader.trajectories(1)["callsign"].tolist() == ["A1"] and not bulk_path(path).exists()
    with RunStore(path) as store:
        assert store.last_checkpoint(1) == (1.0, 100, b"old checkpoint")
        assert store.run(1).samples == 1 and store.run(1).events == 1 and store.run_scenario(1) == {"name": "old"}
        add_sample(store, 1, 2.0, [("A1", 2.0, 2.0, 0.5, 3.0, 1, 0, 0)])
        store.flush()
    with sqlite3.connect(path) as db:
        tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        assert db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0] == "2"
        columns = [row[1] for row in db.execute("PRAGMA table_info(runs)")]
    assert "samples" not in tables and "checkpoints" not in tables and "scenario" not in columns
    reader = RunReader(path)
    assert reader.trajectories(1)["t"].tolist() == [1.0, 2.0] and reader.run_scenario(1) == {"name": "old"}
    assert reader.latest_run().name == "old" and reader.latest_run().last_t == 2.0


def test_a_bulk_file_of_another_store_is_refused(tmp_path: Path) -> None:
    """The two files carry the store's id: one file of a pair next to another store's (a restore from
    two backups), or a new store next to an old bulk file, would mix two stores' runs."""
    first, second = tmp_path / "a" / "runs.sqlite", tmp_path / "b" / "runs.sqlite"
    for path, t in ((first, 1.0), (second, 2.0)):
        with RunStore(path) as store:
            add_sample(store, store.start_run("r", {}, "api"), t, [("A1", 1.0, 2.0, 0.5, 3.0, 1, 0, 0)])
    saved = bulk_path(first).read_bytes()
    bulk_path(first).write_bytes(bulk_path(second).read_bytes())
    for opener in (RunStore, RunReader):
        with pytest.raises(StoreCorruptError, match="runs-bulk.sqlite beside it belongs to another store"):
            opener(first)
    bulk_path(first).write_bytes(saved)
    assert RunReader(first).trajectories(1)["t"].tolist() == [1.0]       # the pair, together again
    for suffix in ("", "-wal", "-shm"):
        Path(str(second) + suffix).unlink(missing_ok=True)
    for _ in range(2):                              # a new store next to an old bulk file, every time
        with pytest.raises(StoreCorruptError, match="belongs to another store"):
            RunStore(second)


def test_a_store_without_its_bulk_file_or_with_a_damaged_one_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "runs.sqlite"
    with RunStore(path) as store:
        run = store.start_run("r", {}, "api")
        for t in range(20):
            add_sample(store, run, float(t), [(f"Z{i}", float(i), 0.0, 0.0, 1.0, 1, 0, 0) for i in range(200)])
    bulk = bulk_path(path)
    data = bulk.read_bytes()
    bulk.write_bytes(data[:len(data) // 2])
    for opener in (RunStore, RunReader):
        with pytest.raises(StoreCorruptError, match="runs-bulk.sqlite"):
            opener(path)
    bulk.unlink()
    for opener in (RunStore, RunReader):
        with pytest.raises(StoreCorruptError, match="runs-bulk.sqlite is missing"):
            opener(path)
    assert not bulk.exists()                    # a writer refusing it did not create an empty one


def test_checkpoints_waiting_behind_a_newer_one_of_the_same_run_are_not_encoded(store: RunStore) -> None:
    """A burst of command checkpoints (an operator's changes while paused) costs one encode per round:
    the superseded ones are skipped, a flush marker is a barrier, and other runs keep theirs."""
    run, other = store.start_run("r", {}, "api"), store.start_run("s", {}, "api")
    release, encoding = threading.Event(), threading.Event()
    encoded: list[str] = []

    def encoder(name: str, wait: bool = False):
        def encode() -> bytes:
            encoding.set()
            if wait:
                assert release.wait(10)
            encoded.append(name)
            return name.encode()
        return encode

    store.add_checkpoint(run, 1.0, 1, encoder("first", wait=True))      # the encoder is busy with this one
    assert encoding.wait(5)
    store.add_checkpoint(run, 2.0, 2, encoder("superseded"))
    store.add_checkpoint(other, 2.0, 2, encoder("other run"))
    store.add_checkpoint(run, 3.0, 3, encoder("before the barrier"))
    barrier = threading.Thread(target=store.flush, kwargs={"timeout": 10})
    barrier.start()                                   # its marker waits in the queue behind the three above
    deadline = time.monotonic() + 5
    while store._encodes.qsize() < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    store.add_checkpoint(run, 4.0, 4, encoder("after the barrier, superseded"))
    store.add_checkpoint(run, 5.0, 5, encoder("newest"))
    release.set()
    barrier.join(10)
    store.flush(timeout=10)
    assert encoded == ["first", "other run", "before the barrier", "newest"]
    assert store.checkpoints_coalesced == 2
    assert store.last_checkpoint(run) == (5.0, 5, b"newest")
    assert store.last_checkpoint(other) == (2.0, 2, b"other run")


CHILD = """
import os, signal, sys
from nav_core.scenario import build_simulation, load_scenario
from server.checkpoint_codec import encode_simulation
from server.run_store import RunStore

store = RunStore(sys.argv[1])
run = store.start_run("stream_crossing", {"name": "stream_crossing"}, "startup")
sim = build_simulation(load_scenario("stream_crossing"))
for _ in range(120):
    sim.step()
store.add_checkpoint(run, sim.world.time, sim.world.step_index, encode_simulation(sim))
for seq in range(1, 501):
    store.add_events(run, [{"seq": seq, "type": "tick", "t": seq * 0.01, "step": seq}])
for k in range(3):
    store.add_command(run, seq_hint=500, t=1.2, step=120, name="patch_aircraft", source="api",
                      client="client-%d" % k, params={"callsign": "A1", "priority": k + 1}, ok=True)
store.flush()
print("flushed", flush=True)
for seq in range(501, 50001):                      # mid-stream, never flushed
    store.add_events(run, [{"seq": seq, "type": "tick", "t": seq * 0.01, "step": seq}])
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_flushed_writes_survive_kill_9_and_the_run_resumes(tmp_path: Path) -> None:
    path = tmp_path / "runs.sqlite"
    child = subprocess.run([sys.executable, "-c", CHILD, str(path)], cwd=PROJECT_ROOT, capture_output=True,
                           text=True, timeout=120)
    assert child.returncode == -signal.SIGKILL, child.stderr
    assert child.stdout.strip() == "flushed"
    with RunStore(path) as store:
        run = store.latest_run()
        assert run is not None and run.status == "live"
        commands, _ = store.commands(run.id)
        assert [c.client for c in commands] == ["client-0", "client-1", "client-2"]
        stored = []
        since = 0
        while True:
            page, since = store.events(run.id, since, limit=10_000)
            stored += [e["seq"] for e in page]
            if len(page) < 10_000:
                break
        assert stored[:500] == list(range(1, 501))
        assert stored == list(range(1, len(stored) + 1))        # whole batches only: no holes
        assert store.max_event_seq() == len(stored)
        t, step_index, blob = store.last_checkpoint(run.id)
    resumed = decode_simulation(blob)
    reference = build_simulation(load_scenario("stream_crossing"))
    step(reference, 120)
    assert step_index == 120 and t == reference.world.time
    step(resumed, 200)
    step(reference, 200)
    assert same_world(resumed, reference)


def test_damaged_database_files_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "runs.sqlite"
    with RunStore(path) as store:
        run = store.start_run("r", {}, "api")
        store.add_events(run, [event(seq, detail="x" * 200) for seq in range(1, 2001)])
    data = path.read_bytes()
    truncated = tmp_path / "truncated.sqlite"
    truncated.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(StoreCorruptError, match="truncated"):
        RunStore(truncated)
    garbage = tmp_path / "garbage.sqlite"
    garbage.write_bytes(b"not a database" * 100)
    with pytest.raises(StoreCorruptError, match="not an SQLite database"):
        RunStore(garbage)
    empty = tmp_path / "empty.sqlite"
    empty.write_bytes(b"")
    with pytest.raises(StoreCorruptError):
        RunStore(empty)
    with RunStore(path) as store:                       # the original is intact
        assert store.run(1).events == 2000


def test_one_writer_per_file(store: RunStore) -> None:
    with pytest.raises(StoreError, match="another process"):
        RunStore(store.path)


def test_resume_drops_samples_after_the_checkpoint(store: RunStore) -> None:
    run = store.start_run("r", {}, "api")
    names = np.array(["A1"], dtype=object)
    for k in range(6):
        store.add_sample(run, float(k), k, names, [0.0], [0.0], [0.0], [1.0], [1], [0], [0])
    store.finish_run(run, "interrupted")
    store.resume_run(run, 3.0)
    store.flush()
    assert store.trajectories(run)["t"].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert store.run_info(run).status == "live"


def test_scenarios_table(store: RunStore) -> None:
    store.put_scenario("mine", {"name": "mine", "aircraft": []}, "upload")
    store.put_scenario("mine", {"name": "mine", "aircraft": [1]}, "upload")
    assert store.get_scenario("mine") == {"name": "mine", "aircraft": [1]}
    assert [s.name for s in store.scenarios()] == ["mine"]
    assert store.get_scenario("other") is None


def test_recorder_cadence() -> None:
    class Counting:
        def __init__(self) -> None:
            self.samples: list[float] = []
            self.checkpoints: list[float] = []
            self.events = 0

        def add_events(self, run_id, events) -> None:
            self.events += len(events)

        def add_sample(self, run_id, t, step, callsign, *columns, copy=True) -> None:
            self.samples.append(round(t, 6))

        def add_checkpoint(self, run_id, t, step, blob) -> None:
            self.checkpoints.append(round(t, 6))
            assert decode_simulation(blob()).world.step_index == step

    sim = build_simulation(load_scenario("stream_crossing"))    # dt = 0.01
    counting = Counting()
    recorder = RunRecorder(counting, 1, sim)  # type: ignore[arg-type]
    for _ in range(2100):
        sim.step()
        recorder.after_step(sim, [])
    assert counting.samples == [0.01] + [float(k) for k in range(1, 22)]
    assert counting.checkpoints == [0.01, 10.0, 20.0]


# --------------------------------------------------------------------------- the /runs routes
@pytest.fixture
def recorded(store: RunStore) -> tuple[TestClient, RunStore, int]:
    scenario = load_scenario("stream_crossing")
    sim = build_simulation(scenario)
    run = store.start_run(scenario.name, scenario.model_dump(mode="json"), "startup")
    recorder = RunRecorder(store, run, sim)
    seq = 0
    for _ in range(500):
        sim.step()
        seq += 1
        recorder.after_step(sim, [event(seq, "tick" if seq % 2 else "tock", t=sim.world.time, n=seq)])
    store.add_command(run, seq_hint=seq, t=sim.world.time, step=500, name="patch_aircraft", source="viewer",
                      client="10.1.1.1", params={"callsign": "A1", "priority": 3}, ok=True)
    store.flush()
    app = FastAPI()
    install_error_handlers(app)
    app.include_router(runs_router(lambda: store), prefix="/api")
    return TestClient(app), store, run


def test_runs_list_summary_events_and_commands(recorded) -> None:
    client, store, run = recorded
    assert [r["id"] for r in client.get("/api/runs").json()["runs"]] == [run]
    summary = client.get(f"/api/runs/{run}").json()
    assert summary["event_counts"] == {"tick": 250, "tock": 250} and summary["samples"] == 6
    assert summary["checkpoints"] == 1 and summary["commands"] == 1 and summary["last_step"] == 500
    page = client.get(f"/api/runs/{run}/events", params={"since": 10, "limit": 3}).json()
    assert [e["seq"] for e in page["events"]] == [11, 12, 13] and page["next_since"] == 13
    page = client.get(f"/api/runs/{run}/events", params={"type": "tock", "since": 490}).json()
    assert [e["seq"] for e in page["events"]] == [492, 494, 496, 498, 500] and page["next_since"] == 500
    audit = client.get(f"/api/runs/{run}/commands").json()
    assert audit["commands"][0]["client"] == "10.1.1.1" and audit["commands"][0]["params"]["priority"] == 3
    assert client.get(f"/api/runs/{run}/scenario").json()["name"] == "stream_crossing"


def test_trajectories_json(recorded) -> None:
    client, store, run = recorded
    body = client.get(f"/api/runs/{run}/trajectories", params={"from": 1, "to": 3, "callsign": "A2"}).json()
    assert body["t"] == pytest.approx([1.0, 2.0, 3.0]) and set(body["callsign"]) == {"A2"}
    assert body["mode"] == ["normal"] * 3 and not body["truncated"]
    stored = store.trajectories(run, 1, 3, callsign="A2")
    assert body["x"] == stored["x"].tolist() and body["heading_rad"] == stored["heading"].tolist()
    limited = client.get(f"/api/runs/{run}/trajectories", params={"limit": 7}).json()
    assert limited["truncated"] and limited["rows"] == 5 and limited["next_from"] == pytest.approx(1.0)


def test_csv_and_parquet_exports(recorded) -> None:
    client, store, run = recorded
    stored = store.trajectories(run)
    response = client.get(f"/api/runs/{run}/export", params={"what": "trajectories", "format": "csv"})
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/csv")
    assert f'filename="run-{run}-trajectories.csv"' in response.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(response.text)))
    assert len(rows) == stored["t"].size
    assert [float(r["x"]) for r in rows] == stored["x"].tolist() and rows[0]["status"] == "active"

    response = client.get(f"/api/runs/{run}/export", params={"what": "trajectories", "format": "parquet"})
    assert response.headers["content-type"] == "application/vnd.apache.parquet"
    table = pq.read_table(io.BytesIO(response.content))
    assert table.column("x").to_pylist() == stored["x"].tolist()
    assert table.column("callsign").to_pylist() == stored["callsign"].tolist()

    response = client.get(f"/api/runs/{run}/export", params={"what": "events", "format": "parquet", "type": "tick"})
    events = pq.read_table(io.BytesIO(response.content))
    assert events.num_rows == 250 and events.column("seq").to_pylist()[:2] == [1, 3]
    response = client.get(f"/api/runs/{run}/export", params={"what": "commands", "format": "csv"})
    assert list(csv.DictReader(io.StringIO(response.text)))[0]["client"] == "10.1.1.1"


def test_unknown_run_is_404_and_bad_values_422(recorded) -> None:
    client, _, run = recorded
    for path in ("/api/runs/99", "/api/runs/99/events", "/api/runs/99/trajectories", "/api/runs/99/export"):
        response = client.get(path)
        assert response.status_code == 404
        assert response.json() == {"detail": [{"field": "run_id", "message": "no run 99"}]}
    for params, field in (({"limit": 0}, "limit"), ({"since": -1}, "since")):
        response = client.get(f"/api/runs/{run}/events", params=params)
        assert response.status_code == 422 and response.json()["detail"][0]["field"] == field
    for params, field in (({"from": "nan"}, "from"), ({"from": 3, "to": 1}, "from"), ({"from": "soon"}, "from")):
        response = client.get(f"/api/runs/{run}/trajectories", params=params)
        assert response.status_code == 422 and response.json()["detail"][0]["field"] == field
    response = client.get(f"/api/runs/{run}/export", params={"format": "xlsx"})
    assert response.status_code == 422 and response.json()["detail"][0]["field"] == "format"


def test_routes_without_a_store() -> None:
    app = FastAPI()
    install_error_handlers(app)
    app.include_router(runs_router(lambda: None), prefix="/api")
    client = TestClient(app)
    assert client.get("/api/runs").json() == {"runs": []}
    assert client.get("/api/runs/1").status_code == 404
