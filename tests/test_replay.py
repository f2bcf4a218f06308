"""`nfatc replay`: frames of a recorded run (equal to the samples at sample times, interpolated between
them, headings by the shortest turn), the playback clock and seeking, the window of samples around
the playhead (never the whole run), the read-only store, the CLI's error exits and its stop on
SIGINT / SIGTERM, and the replay viewer's lack of any control that changes something."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from nav_core.scenario import Units
from nav_core.state import MODE_NAMES, STATUS_NAMES, Mode, Status
from server.cli import main
from server.replay import (EventTimeline, ReplayError, ReplaySource, ReplayViewer, event_line,
                           open_replay_store, resolve_run, wrap_angle)
from server.run_store import DATABASE_NAME, RunReader, RunStore
from server.viewer import OPERATOR_CONTROLS

PROJECT_ROOT = Path(__file__).resolve().parent.parent
SCENARIO = {"name": "synthetic", "units": "unitless", "sector_radius": 100.0, "sensing_range": 10.0, "dt": 0.5,
            "aircraft": [{"callsign": "X1", "radius": 0.5, "target": {"x": 50.0, "y": 0.0}},
                         {"callsign": "X3", "radius": 2.0, "target": {"x": -50.0, "y": 0.0}}]}


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def add_sample(store: RunStore, run_id: int, t: float, rows: list[tuple]) -> None:
    """rows: (callsign, x, y, heading rad, speed, priority, mode, status)."""
    columns = list(zip(*rows)) if rows else [[] for _ in range(8)]
    store.add_sample(run_id, t, int(round(t * 2)), np.array(columns[0], dtype=object), np.array(columns[1], float),
                     np.array(columns[2], float), np.array(columns[3], float), np.array(columns[4], float),
                     np.array(columns[5], int), np.array(columns[6], int), np.array(columns[7], int))


@pytest.fixture
def synthetic(tmp_path: Path) -> tuple[Path, int]:
    """Three samples: X1 flies east and turns through +-pi, X2 appears at t=1, X3 leaves after t=1
    and changes class at t=1."""
    path = tmp_path / DATABASE_NAME
    active, normal = int(Status.ACTIVE), int(Mode.NORMAL)
    with RunStore(path) as store:
        run_id = store.start_run("synthetic", SCENARIO, "test")
        add_sample(store, run_id, 0.0, [("X1", 0.0, 0.0, 3.0, 1.0, 1, normal, active),
                                        ("X3", 10.0, 10.0, 0.0, 2.0, 2, normal, active)])
        add_sample(store, run_id, 1.0, [("X2", 5.0, 5.0, 1.0, 1.0, 1, normal, active),
                                        ("X1", 1.0, 0.0, -3.0, 3.0, 1, normal, active),
                                        ("X3", 12.0, 10.0, 0.5, 2.0, 3, normal, active)])
        add_sample(store, run_id, 2.0, [("X1", 2.0, 1.0, -2.5, 3.0, 1, normal, int(Status.HOLDING)),
                                        ("X2", 6.0, 5.0, 1.0, 1.0, 0, int(Mode.EMERGENCY), active)])
        store.add_events(run_id, [{"seq": 1, "type": "priority_change", "t": 1.0, "step": 2, "callsign": "X3",
                                   "from_priority": 2, "to_priority": 3, "source": "api"},
                                  {"seq": 2, "type": "arrival", "t": 2.0, "step": 4, "callsign": "X1",
                                   "arrival_time": 2.0}])
        store.finish_run(run_id)
    return path, run_id


@pytest.fixture(scope="module")
def long_run(tmp_path_factory) -> tuple[Path, int]:
    """600 samples (1 Hz) of 40 aircraft flying straight lines."""
    path = tmp_path_factory.mktemp("long") / DATABASE_NAME
    callsign = np.array([f"L{i}" for i in range(40)], dtype=object)
    heading = np.linspace(-math.pi, math.pi, 40, endpoint=False)
    with RunStore(path) as store:
        run_id = store.start_run("long", {**SCENARIO, "name": "long", "aircraft": []}, "test")
        for t in range(600):
            x, y = 10 * np.cos(heading) + 0.05 * t * np.cos(heading), 10 * np.sin(heading) + 0.05 * t * np.sin(heading)
            store.add_sample(run_id, float(t), t * 2, callsign, x, y, heading, np.full(40, 0.05), np.ones(40, int),
                             np.zeros(40, int), np.zeros(40, int))
        store.finish_run(run_id)
    return path, run_id


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory) -> Path:
    """A real run recorded by `nfatc run --record` (stream_crossing, 12 s)."""
    data_dir = tmp_path_factory.mktemp("recorded")
    assert main(["run", "stream_crossing", "--duration", "12", "--record", "--data-dir", str(data_dir),
                 "--no-progress"]) == 0
    return data_dir


def source_of(path: Path, run_id: int, **options) -> ReplaySource:
    return ReplaySource(RunReader(path), run_id, **options)


# ---------------------------------------------------------------------------- frames
def test_frames_at_sample_times_equal_the_samples(recorded_run: Path) -> None:
    store = open_replay_store(recorded_run)
    info = resolve_run(store, "latest")
    source = ReplaySource(store, info.id, background=False)
    units = Units("unitless")
    times = np.unique(store.trajectories(info.id)["t"])
    assert times.size == 13 and source.t_start == times[0] and source.t_end == times[-1]
    for t in times[[0, 1, 5, 12]]:
        sample = store.trajectories(info.id, t, t)
        frame = source.frame_at(float(t))
        assert frame.time == t and list(frame.callsign) == list(sample["callsign"])
        assert np.array_equal(frame.position, np.column_stack([sample["x"], sample["y"]]))
        assert np.array_equal(frame.heading_rad, sample["heading"])
        assert np.allclose(frame.speed, units.speed_out(sample["speed"]))
        assert np.array_equal(frame.priority, sample["priority"])
        assert list(frame.mode) == [MODE_NAMES[Mode(m)] for m in sample["mode"]]
        assert list(frame.status) == [STATUS_NAMES[Status(s)] for s in sample["status"]]
        assert not frame.position.flags.writeable and frame.step == sample["step"][0]
    # what a sample does not hold comes from the scenario: radius, target fix
    frame = source.frame_at(float(times[3]))
    row = frame.row("A5")
    assert frame.radius[row] == 0.5 and tuple(frame.target[row]) == (0.0, 12.0) and frame.sector_radius == 20.0
    assert source.aircraft_detail("A5")["priority"] == 2


def test_frames_interpolate_between_samples(synthetic) -> None:
    path, run_id = synthetic
    source = source_of(path, run_id, background=False)
    frame = source.frame_at(0.25)
    assert list(frame.callsign) == ["X1", "X3"]                # X2 appears only at its sample
    x1, x3 = frame.row("X1"), frame.row("X3")
    assert np.allclose(frame.position[x1], [0.25, 0.0]) and np.allclose(frame.position[x3], [10.5, 10.0])
    # the heading turns the short way through +-pi (3.0 -> -3.0 is +0.283 rad, not -6 rad)
    turn = 2 * math.pi - 6.0
    assert frame.heading_rad[x1] == pytest.approx(3.0 + 0.25 * turn)
    assert frame.speed[x1] == pytest.approx(1.5)                # unitless: display = internal
    assert frame.priority[x3] == 2                              # the class changes at the next sample
    half = source.frame_at(1.5)
    assert sorted(half.callsign) == ["X1", "X2", "X3"]
    assert np.allclose(half.position[half.row("X3")], [12.0, 10.0])    # leaves after t=1: stays at its sample
    assert np.allclose(half.position[half.row("X1")], [1.5, 0.5])
    assert half.heading_rad[half.row("X1")] == pytest.approx(-2.75)
    assert half.priority[half.row("X3")] == 3
    end = source.frame_at(2.0)
    assert sorted(end.callsign) == ["X1", "X2"] and end.status[end.row("X1")] == "holding"
    assert end.mode[end.row("X2")] == "emergency" and end.priority[end.row("X2")] == 0
    assert source.frame_at(-5.0).time == 0.0 and source.frame_at(99.0).time == 2.0     # clamped to the run
    # radius and target from the scenario; an unknown callsign gets the median radius, no fix
    assert frame.radius[x3] == 2.0 and tuple(end.target[end.row("X1")]) == (50.0, 0.0)
    assert end.radius[end.row("X2")] == pytest.approx(1.25) and np.isnan(end.target[end.row("X2")]).all()
    assert wrap_angle(np.array([2 * math.pi + 0.1]))[0] == pytest.approx(0.1)


def test_loss_of_separation_is_found_per_sample(tmp_path: Path) -> None:
    path = tmp_path / DATABASE_NAME
    with RunStore(path) as store:
        run_id = store.start_run("los", SCENARIO, "test")
        add_sample(store, run_id, 0.0, [("X1", 0.0, 0.0, 0.0, 1.0, 1, 0, 0), ("X3", 2.0, 0.0, 0.0, 1.0, 1, 0, 0),
                                        ("X9", 40.0, 0.0, 0.0, 1.0, 1, 0, 0)])
    frame = source_of(path, run_id).frame_at(0.0)
    assert list(frame.in_los) == [True, True, False]           # 2.0 < 0.5 + 2.0; X9 is far away


def test_playback_clock_and_seek(synthetic) -> None:
    path, run_id = synthetic
    clock = FakeClock()
    source = source_of(path, run_id, speed=0.5, clock=clock)
    assert source.playhead() == 0.0 and not source.playing
    versions = {source.version}
    source.play()
    clock.now += 1.0
    assert source.playhead() == pytest.approx(0.5) and source.snapshot().running
    versions.add(source.version)
    source.set_speed(2.0)
    clock.now += 0.25
    assert source.playhead() == pytest.approx(1.0)
    source.pause()
    clock.now += 10.0
    assert source.playhead() == pytest.approx(1.0) and not source.snapshot().running
    versions.add(source.version)
    assert source.seek(1.75) == 1.75 and source.frame_at(source.playhead()).time == 1.75
    assert source.seek(-3.0) == 0.0 and source.seek(50.0) == 2.0
    versions.add(source.version)
    source.play()                                    # at the end: plays again from the start
    assert source.playhead() == 0.0
    clock.now += 5.0                                 # past the end: stops there
    assert source.playhead() == 2.0 and not source.playing
    versions.add(source.version)
    assert len(versions) == 5
    with pytest.raises(ValueError, match="speed"):
        source.set_speed(0.0)
    with pytest.raises(ValueError, match="seek"):
        source.seek(math.nan)


def test_events_before_the_playhead(synthetic) -> None:
    path, run_id = synthetic
    store = RunReader(path)
    timeline = EventTimeline(store, run_id)
    assert len(timeline) == 2 and timeline.before(0.5) == []
    assert [e["seq"] for e in timeline.before(1.0)] == [1]
    assert [e["seq"] for e in timeline.before(5.0)] == [2, 1]
    assert [e["seq"] for e in timeline.before(5.0, count=1)] == [2]
    assert event_line(timeline.before(1.0)[0]) == "X3  class 2→3 · by api"


# ---------------------------------------------------------------------------- windowing
def test_windowing_reads_around_the_playhead_only(long_run) -> None:
    path, run_id = long_run
    store = RunReader(path)
    ranges: list[tuple[float, float]] = []
    read = store.iter_samples

    def spy(run, t_from=None, t_to=None, callsign=None, page=32):
        ranges.append((t_from, t_to))
        return read(run, t_from, t_to, callsign, page)

    store.iter_samples = spy                              # type: ignore[method-assign]
    source = ReplaySource(store, run_id, window_behind=5.0, window_ahead=20.0, prefetch_margin=8.0,
                          background=False)
    assert source.t_start == 0.0 and source.t_end == 599.0
    for t in np.arange(0.0, 60.0, 0.05):                 # a minute of playback at 20 frames per sample
        frame = source.frame_at(float(t))
        assert frame.size == 40
        first, last, held = source.window()
        assert first <= t <= last and held <= 5 + 8 + 20 + 2     # behind + margin + ahead
    assert 60 <= source.samples_read <= 90
    before = source.samples_read
    frame = source.frame_at(450.5)                        # a seek far ahead: a new window there
    first, last, held = source.window()
    assert first <= 450.5 <= last and held <= 27
    assert source.samples_read - before <= 27
    assert np.allclose(frame.position, 0.5 * (source.frame_at(450.0).position + source.frame_at(451.0).position))
    assert source.samples_read < 150                      # of 600: the run was never read whole
    assert all(t_from is not None and t_to is not None and t_to - t_from <= 5.0 + 20.0 + 1e-9
               for t_from, t_to in ranges)                 # never more than behind + ahead at once


def test_prefetch_runs_in_the_background(long_run) -> None:
    path, run_id = long_run
    source = source_of(path, run_id, window_behind=2.0, window_ahead=10.0, prefetch_margin=5.0)
    source.frame_at(0.0)
    source.frame_at(6.0)                                  # within the margin of the loaded end (10 s)
    deadline = time.monotonic() + 5.0
    while source.window()[1] < 19.0 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert source.window()[1] >= 19.0


# ---------------------------------------------------------------------------- the store
def test_reader_runs_beside_the_recording_process(synthetic) -> None:
    path, run_id = synthetic
    with RunStore(path) as writer:                        # the writer holds the store's lock
        reader = RunReader(path)                     # ...and the replay still opens it
        assert reader.run_info(run_id).name == "synthetic"
        assert not hasattr(reader, "add_events")          # a reader has no writing half at all
        writer.add_events(run_id, [{"seq": 3, "type": "arrival", "t": 2.0, "step": 4, "callsign": "X2"}])
        writer.flush()
        assert len(EventTimeline(reader, run_id)) == 3    # it sees what was committed since
    with RunStore(path):                                  # and a reader never blocks the writer
        pass


# ---------------------------------------------------------------------------- the command line
def damage(data_dir: Path, how: str) -> None:
    data_dir.mkdir(parents=True, exist_ok=True)
    path = data_dir / DATABASE_NAME
    if how == "text":
        path.write_text("not a database\n" * 100)
    elif how == "pages":
        with RunStore(path) as store:
            run_id = store.start_run("big", SCENARIO, "test")
            for t in range(40):
                add_sample(store, run_id, float(t), [(f"Z{i}", float(i), 0.0, 0.0, 1.0, 1, 0, 0) for i in range(50)])
        data = bytearray(path.read_bytes())
        data[8192:len(data) - 4096] = os.urandom(len(data) - 4096 - 8192)
        path.write_bytes(bytes(data))
    elif how == "other":
        import sqlite3
        with sqlite3.connect(path) as db:
            db.execute("CREATE TABLE t (x)")


@pytest.mark.parametrize("case, words", [
    ("unknown run", "RUN: no run 7 in the run store (it holds runs 1..1)"),
    ("bad run", "RUN: must be a run id"),
    ("no store", "--data-dir: no run store in"),
    ("text", "--data-dir: run store runs.sqlite is not an SQLite database"),
    ("pages", "--data-dir: run store runs.sqlite"),
    ("other", "--data-dir: runs.sqlite is an SQLite file but not a run store"),
    ("empty store", "RUN: latest: the run store holds no runs yet"),
    ("no samples", "RUN: run 2 (empty) has no trajectory samples to replay"),
    ("bad speed", "--speed must be a number"),
    ("bad port", "--viewer-port must be in 0..65535"),
])
def test_cli_errors_exit_2_with_one_line(case: str, words: str, synthetic, tmp_path: Path, capsys) -> None:
    path, run_id = synthetic
    data_dir, run = path.parent, "latest"
    extra: list[str] = []
    if case == "unknown run":
        run = "7"
    elif case == "bad run":
        run = "first"
    elif case == "no store":
        data_dir = tmp_path / "nothing-here"
    elif case in ("text", "pages", "other"):
        data_dir = tmp_path / case
        damage(data_dir, case)
    elif case == "empty store":
        data_dir = tmp_path / "empty"
        RunStore(data_dir / DATABASE_NAME).close()
    elif case == "no samples":
        with RunStore(path) as store:
            store.start_run("empty", SCENARIO, "test")
    elif case == "bad speed":
        extra = ["--speed", "fast"]
    elif case == "bad port":
        extra = ["--viewer-port", "70000"]
    assert main(["replay", run, "--data-dir", str(data_dir), "--viewer-port", "0", *extra]) == 2
    err = capsys.readouterr().err
    assert words in err, err
    assert err.startswith("nfatc replay: ") and err.count("\n") == 1, err
    assert not (tmp_path / "nothing-here").exists()          # a replay never creates a store


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGINT])
def test_cli_stops_within_2_s(how: signal.Signals, synthetic) -> None:
    path, run_id = synthetic
    process = subprocess.Popen([sys.executable, "-m", "server.cli", "replay", str(run_id), "--data-dir",
                                str(path.parent), "--viewer-port", "0", "--speed", "0.1"],
                               cwd=PROJECT_ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = process.stderr.readline()
            lines.append(line)
            if "Ctrl-C to stop" in line or not line:
                break
        assert "run 1 (synthetic" in lines[-1] and "http://127.0.0.1:" in lines[-1], lines
        time.sleep(0.5)
        started = time.monotonic()
        process.send_signal(how)
        assert process.wait(timeout=5) == 0
        assert time.monotonic() - started < 2.0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


# ---------------------------------------------------------------------------- the viewer
def test_replay_viewer_has_no_mutating_controls(synthetic) -> None:
    path, run_id = synthetic
    source = source_of(path, run_id, speed=1.0)
    viewer = ReplayViewer(source, port=0).start()
    try:
        assert viewer.read_only and not viewer.may_operate(None) and not viewer.may_operate(1)
        assert not any(name in viewer._gui for name in OPERATOR_CONTROLS)
        assert "field_on" not in viewer._gui and "token" not in viewer._gui
        assert {"playback", "playback_speed", "seek", "events"} <= set(viewer._gui)
        assert viewer._client_controls == {}
        for name in ("patch_aircraft", "load", "step", "reset", "field", "spawn_aircraft", "remove_aircraft"):
            assert not hasattr(source, name)                 # there is no world to change
        event = SimpleNamespace(client=None, client_id=None, target=None)
        for action in (lambda: viewer.set_priority(0, "X1"), lambda: viewer.declare_emergency("X1"),
                       lambda: viewer._load("synthetic"), lambda: viewer._clock("Step")):
            with pytest.raises(ValueError, match="read-only"):
                action()
            assert viewer._guarded(event, "command", action) is None
            assert "read-only" in viewer._gui["message"].content
        # it draws the frames and the playback controls drive the source
        assert list(viewer.shown_callsigns) == ["X1", "X3"] and viewer.mode == "mesh"
        viewer.seek(1.5)
        viewer.push()
        assert sorted(viewer.shown_callsigns) == ["X1", "X2", "X3"] and viewer._snap.time == 1.5
        viewer._playback("Play")
        assert source.playing
        viewer._playback("Pause")
        assert not source.playing
        viewer._set_speed(5.0)
        assert source.speed == 5.0
        viewer.refresh_panel()
        assert "run 1 · synthetic" in viewer._gui["status"].content
        assert "priority change" in viewer._gui["events"].content
        assert viewer._gui["seek"].value == pytest.approx(source.playhead(), abs=0.1)
        viewer.select("X1")
        viewer.refresh_panel()
        assert "X1" in viewer._gui["selected"].content and viewer.errors == 0
    finally:
        viewer.stop()


def test_resolve_run(synthetic) -> None:
    path, run_id = synthetic
    store = RunReader(path)
    assert resolve_run(store, "latest").id == run_id == resolve_run(store, str(run_id)).id
    with pytest.raises(ReplayError) as error:
        resolve_run(store, "0")
    assert error.value.field == "RUN"
