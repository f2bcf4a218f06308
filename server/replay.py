"""`nfatc replay`: a recorded run played back into the 3D viewer, read-only.

Owns the replay of one run of the run store (read through :class:`~server.run_store.RunReader`,
without the writer's lock, so a replay can run beside the ``nfatc serve`` that records into the same
file, and never creating a store): :class:`ReplaySource` (the playhead and the frames),
:class:`EventTimeline` (the run's events by sim time), :class:`ReplayViewer` (the viewer in its
read-only mode with a playback panel) and :func:`replay_command` (the CLI).

Frames.  The store keeps a trajectory sample every second of sim time.  A frame at time t is built
from the sample A at or before t and the next one B: aircraft in both are interpolated linearly
(position and speed; the heading by the shortest turn), aircraft only in A stay at A until B's time,
aircraft only in B appear at B's time; class, mode and status change at B's time.  At a sample's
time the frame equals the sample.  A frame is a :class:`~server.snapshot.Snapshot` (what the viewer
draws); what a sample does not hold is NaN (Phi, bounds, desired speed) or taken from the run's
scenario and its audit trail (each aircraft's radius and first target fix).  Aircraft in loss of
separation (distance < r_i + r_j) are found per sample with a k-d tree.

Windowing.  Only the samples within ``window_behind`` s before and ``window_ahead`` s after the
playhead are held; a background read fetches the next ``window_ahead`` s when the playhead comes
within ``prefetch_margin`` s of the loaded end, and a seek outside the window reads a new one.  A
multi-hour run of 10k aircraft is never in memory at once.

Playback clock: ``t = anchor_t + (now - anchor_wall) * speed`` while playing; it stops at the run's
last sample.  ``version`` changes with the playhead (per millisecond) and with every play, pause,
speed change or seek, so the viewer pushes exactly when the frame changes.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sqlite3
import sys
import threading
import time
from dataclasses import dataclass, field
from types import FrameType
from typing import Any, Callable

import numpy as np
from scipy.spatial import cKDTree

from nav_core.params import NFParams
from nav_core.scenario import Scenario, Units

from .run_store import RunInfo, RunReader, StoreError, store_path
from .security import is_loopback
from .snapshot import MODE_NAME_TABLE, STATUS_NAME_TABLE, RowIndex, Snapshot
from .viewer import ViserViewer, _fmt

WINDOW_BEHIND = 5.0            # s of samples kept before the playhead
WINDOW_AHEAD = 30.0            # s of samples read ahead of the playhead
PREFETCH_MARGIN = 12.0         # read the next window when the playhead is this close to the loaded end
SAME_TIME = 1e-6               # s: samples closer than this are one sample (the first is kept)
VERSION_STRIDE = 10 ** 12      # version = generation * stride + playhead in ms
EVENT_PAGE = 10_000            # events per read while indexing the run's events
EVENTS_SHOWN = 6               # events listed before the playhead
SPEED_CHOICES = ("0.25", "0.5", "1", "2", "5", "10", "20", "50", "100")
MAX_SPEED = 10_000.0
SPAN_REFRESH_S = 5.0           # a live run's time span is re-read this often (wall s)
STOP_POLL_S = 0.2              # the CLI's main thread checks for Ctrl-C / SIGTERM this often


class ReplayError(ValueError):
    """A replay that cannot start: ``field`` names the argument, the message the problem."""

    def __init__(self, field_name: str, message: str):
        super().__init__(f"{field_name}: {message}")
        self.field = field_name
        self.message = message


# ---------------------------------------------------------------------------- the store, read-only
def open_replay_store(data_dir: str | os.PathLike[str] | None) -> RunReader:
    """The run store of ``--data-dir`` (else $NFATC_DATA_DIR, else the user's data directory),
    read-only; ReplayError naming --data-dir when there is none or it is damaged."""
    chosen = data_dir or os.environ.get("NFATC_DATA_DIR") or None
    path = store_path(chosen)
    where = str(chosen) if chosen else f"the default data directory ({path.parent})"
    if not path.is_file():
        raise ReplayError("--data-dir", f"no run store in {where} (no {path.name}; nfatc serve or "
                                        f"nfatc run --record make one)")
    try:
        return RunReader(path)
    except (StoreError, OSError) as error:
        raise ReplayError("--data-dir", str(error)) from None


def resolve_run(store: RunReader, run: str) -> RunInfo:
    """The run named by ``RUN`` (an id or ``latest``); ReplayError naming RUN otherwise."""
    text = str(run).strip()
    if text.lower() == "latest":
        info = store.latest_run()
        if info is None:
            raise ReplayError("RUN", "latest: the run store holds no runs yet")
        return info
    try:
        run_id = int(text)
    except ValueError:
        raise ReplayError("RUN", f"must be a run id (a whole number) or 'latest', not {text!r}") from None
    info = store.run_info(run_id) if run_id > 0 else None
    if info is None:
        runs = store.runs()
        known = f"runs {runs[0].id}..{runs[-1].id}" if runs else "no runs"
        raise ReplayError("RUN", f"no run {run_id} in the run store (it holds {known})")
    return info


# ---------------------------------------------------------------------------- samples and frames
@dataclass(eq=False)
class ReplaySample:
    """One stored sample, ready for frames: columns in internal units, the callsigns sorted for
    matching with the next sample, and what the scenario tells about each aircraft."""

    t: float
    step: int
    callsign: np.ndarray           # (n,) object, as stored
    names: np.ndarray              # (n,) str: the callsigns for searchsorted
    order: np.ndarray              # argsort(names)
    position: np.ndarray           # (n, 2)
    heading: np.ndarray            # (n,) rad CCW from +x
    speed: np.ndarray              # (n,) length/s
    priority: np.ndarray           # (n,) int64
    mode: np.ndarray               # (n,) int64 codes (nav_core.state.Mode)
    status: np.ndarray             # (n,) int64 codes (nav_core.state.Status)
    radius: np.ndarray             # (n,) from the scenario / spawn commands
    target: np.ndarray             # (n, 2), NaN where unknown
    in_los: np.ndarray             # (n,) bool: closer than r_i + r_j to someone
    _index: RowIndex | None = field(default=None, repr=False)

    @property
    def size(self) -> int:
        return int(self.callsign.size)

    @property
    def index(self) -> RowIndex:
        if self._index is None:
            self._index = RowIndex(_frozen(np.arange(self.size)), _frozen(self.callsign))
        return self._index


def _frozen(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi): the shortest turn."""
    return np.mod(np.asarray(angle, dtype=float) + math.pi, 2.0 * math.pi) - math.pi


def los_flags(position: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Per row: closer than r_i + r_j to another row (pairs from a k-d tree, never all pairs)."""
    flags = np.zeros(position.shape[0], dtype=bool)
    if position.shape[0] < 2:
        return flags
    pairs = cKDTree(position).query_pairs(2.0 * float(radius.max()), output_type="ndarray")
    if pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        gap = np.hypot(position[i, 0] - position[j, 0], position[i, 1] - position[j, 1]) - radius[i] - radius[j]
        hit = gap < 0.0
        flags[i[hit]] = True
        flags[j[hit]] = True
    return flags


class AircraftTable:
    """What a sample does not hold, by callsign: each aircraft's radius and target fix, from the
    run's scenario and its successful spawn commands (the first definition of a callsign wins)."""

    def __init__(self, scenario: dict[str, Any], spawns: list[dict[str, Any]]):
        radius: dict[str, float] = {}
        target: dict[str, tuple[float, float]] = {}
        for spec in list(scenario.get("aircraft") or []) + spawns:      # once per definition, at start
            name = str(spec.get("callsign", ""))
            if not name or name in radius:
                continue
            radius[name] = float(spec.get("radius") or math.nan)
            fix = spec.get("target")
            target[name] = (float(fix["x"]), float(fix["y"])) if isinstance(fix, dict) else (math.nan, math.nan)
        names = np.array(sorted(radius), dtype=str)
        self.names = names
        self.radius = np.array([radius[n] for n in names.tolist()], dtype=float)
        self.target = np.array([target[n] for n in names.tolist()], dtype=float).reshape(-1, 2)
        known = self.radius[np.isfinite(self.radius)]
        sector = float(scenario.get("sector_radius") or 1.0)
        self.default_radius = float(np.median(known)) if known.size else 0.01 * sector

    def lookup(self, names: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(radius, target) of each callsign in ``names`` (defaults where unknown)."""
        n = names.size
        radius = np.full(n, self.default_radius)
        target = np.full((n, 2), np.nan)
        if self.names.size and n:
            at = np.clip(np.searchsorted(self.names, names), 0, self.names.size - 1)
            found = self.names[at] == names
            radius[found] = self.radius[at[found]]
            target[found] = self.target[at[found]]
            radius = np.where(np.isfinite(radius), radius, self.default_radius)
        return radius, target


class EventTimeline:
    """The run's events indexed by sim time (seq and t of each; the events themselves stay in the
    store and are read a few at a time)."""

    def __init__(self, store: RunReader, run_id: int):
        self.store, self.run_id = store, run_id
        seqs: list[int] = []
        times: list[float] = []
        since = 0
        while True:                                          # once, at start: seq and t only are kept
            page, next_since = store.events(run_id, since=since, limit=EVENT_PAGE)
            seqs.extend(int(e["seq"]) for e in page)
            times.extend(-math.inf if e.get("t") is None else float(e["t"]) for e in page)
            if len(page) < EVENT_PAGE:
                break
            since = next_since
        order = np.argsort(np.array(times, dtype=float), kind="stable")
        self.t = np.array(times, dtype=float)[order]
        self.seq = np.array(seqs, dtype=np.int64)[order]
        self._cache: tuple[int, int, list[dict[str, Any]]] | None = None

    def __len__(self) -> int:
        return int(self.seq.size)

    def before(self, t: float, count: int = EVENTS_SHOWN) -> list[dict[str, Any]]:
        """The last ``count`` events at or before sim time t, newest first."""
        end = int(np.searchsorted(self.t, t + SAME_TIME, side="right"))
        if self._cache is not None and self._cache[:2] == (end, count):
            return self._cache[2]
        wanted = self.seq[max(0, end - count):end]
        events: list[dict[str, Any]] = []
        if wanted.size:
            low, high = int(wanted.min()), int(wanted.max())
            page, _ = self.store.events(self.run_id, since=low - 1, limit=min(high - low + 1, 1000))
            by_seq = {int(e["seq"]): e for e in page}
            events = [by_seq[s] for s in wanted[::-1].tolist() if s in by_seq]
        self._cache = (end, count, events)
        return events


def event_line(event: dict[str, Any]) -> str:
    """One event as a short line: who and what (as the console's events list)."""
    kind = str(event.get("type", "event"))
    pair = event.get("pair")
    who = " ↔ ".join(map(str, pair)) if isinstance(pair, list) else str(event.get("callsign") or "")
    extra: list[str] = []
    if kind == "priority_change":
        extra.append(f"class {event.get('from_priority')}→{event.get('to_priority')}")
        if event.get("to_mode") and event.get("to_mode") != event.get("from_mode"):
            extra.append(str(event["to_mode"]))
        if event.get("source"):
            extra.append(f"by {event['source']}")
    elif kind == "loss_of_separation" and "distance" in event:
        extra.append(f"d {_fmt(event.get('distance'))} < {_fmt(event.get('separation'))}")
    elif kind == "arrival" and event.get("arrival_time") is not None:
        extra.append(f"after {_fmt(event.get('arrival_time'), 4)} s")
    else:
        extra += [str(event[k]) for k in ("message", "reason", "mode", "scenario") if event.get(k) is not None]
    return "  ".join(part for part in (who, " · ".join(extra)) if part)


class ReplaySource:
    """The playhead over one recorded run and its frames (see the module docstring); the viewer's
    source (``version``, ``snapshot()``, ``aircraft_detail()``).  Thread-safe."""

    def __init__(self, store: RunReader, run_id: int, *, speed: float = 1.0, window_behind: float = WINDOW_BEHIND,
                 window_ahead: float = WINDOW_AHEAD, prefetch_margin: float = PREFETCH_MARGIN,
                 clock: Callable[[], float] = time.monotonic, background: bool = True):
        summary = store.run(run_id)
        if summary is None:
            raise ReplayError("RUN", f"no run {run_id} in the run store")
        if not summary.samples:
            raise ReplayError("RUN", f"run {run_id} ({summary.run.name}) has no trajectory samples to replay")
        self.store, self.run_id = store, run_id
        self.run: RunInfo = summary.run
        self.window_behind, self.window_ahead = float(window_behind), float(window_ahead)
        self.prefetch_margin = min(float(prefetch_margin), 0.9 * self.window_ahead)
        self.background = background
        self._clock = clock
        scenario = store.run_scenario(run_id) or {}
        self.scenario_name = str(scenario.get("name") or summary.run.name)
        self.units = Units(str(scenario.get("units") or Scenario.model_fields["units"].default))
        self.sector_radius = float(scenario.get("sector_radius") or 1.0)
        self.sensing_radius = float(scenario.get("sensing_range") or 0.5 * self.sector_radius)
        self.dt = float(scenario.get("dt") or 1.0)
        try:
            self.params = NFParams(workspace_radius=self.sector_radius, sensing_radius=self.sensing_radius)
        except ValueError:
            self.params = NFParams(workspace_radius=self.sector_radius, sensing_radius=0.5 * self.sector_radius)
        self.aircraft = AircraftTable(scenario, self._spawned(store, run_id))
        self.events = EventTimeline(store, run_id)
        self.t_start = float(summary.first_sample_t)
        self.t_end = float(summary.last_sample_t)
        self.error: str | None = None
        # playback clock
        self._lock = threading.RLock()
        self._playing = False
        self._speed = self._checked_speed(speed)
        self._anchor_t = self.t_start
        self._anchor_wall = clock()
        self._generation = 0
        # the window of samples around the playhead
        self._window_lock = threading.RLock()
        self._samples: list[ReplaySample] = []
        self._times = np.zeros(0)
        self._loaded_from = math.inf
        self._loaded_to = -math.inf
        self._window_generation = 0
        self._prefetching = False
        self._match_cache: tuple[ReplaySample, ReplaySample, np.ndarray, np.ndarray] | None = None
        self._last_snapshot: Snapshot | None = None
        self._last_span_refresh = clock()
        self.samples_read = 0          # samples decoded from the store so far (windowing is tested on it)

    @staticmethod
    def _spawned(store: RunReader, run_id: int) -> list[dict[str, Any]]:
        """The aircraft specs of the run's successful spawn commands (radius, target)."""
        specs: list[dict[str, Any]] = []
        since = 0
        while True:
            records, since = store.commands(run_id, since=since, limit=EVENT_PAGE)
            specs += [r.params for r in records if r.ok and r.name == "spawn"]
            if len(records) < EVENT_PAGE:
                return specs

    # ------------------------------------------------------------------ playback clock
    @staticmethod
    def _checked_speed(speed: float) -> float:
        speed = float(speed)
        if not (math.isfinite(speed) and 0 < speed <= MAX_SPEED):
            raise ValueError(f"speed must be a number in (0, {MAX_SPEED:g}], not {speed!r}")
        return speed

    def playhead(self) -> float:
        """The sim time being shown (stops at the run's last sample)."""
        with self._lock:
            if not self._playing:
                return self._anchor_t
            now = self._clock()
            t = self._anchor_t + (now - self._anchor_wall) * self._speed
            if t >= self.t_end:
                self._playing, self._anchor_t, self._anchor_wall = False, self.t_end, now
                self._generation += 1
                return self.t_end
            return t

    @property
    def playing(self) -> bool:
        self.playhead()                    # reaching the end pauses
        return self._playing

    @property
    def speed(self) -> float:
        return self._speed

    def _reanchor(self, t: float) -> None:
        self._anchor_t, self._anchor_wall = min(max(float(t), self.t_start), self.t_end), self._clock()
        self._generation += 1

    def play(self) -> None:
        with self._lock:
            t = self.playhead()
            if not self._playing:
                self._reanchor(self.t_start if t >= self.t_end else t)
                self._playing = True

    def pause(self) -> None:
        with self._lock:
            t = self.playhead()
            self._playing = False
            self._reanchor(t)

    def set_speed(self, speed: float) -> None:
        with self._lock:
            speed = self._checked_speed(speed)
            self._reanchor(self.playhead())
            self._speed = speed

    def seek(self, t: float) -> float:
        """Move the playhead to sim time t (clamped to the run); returns where it is."""
        if not math.isfinite(float(t)):
            raise ValueError(f"seek: the time must be a finite number of seconds, not {t!r}")
        with self._lock:
            self._reanchor(t)
            return self._anchor_t

    def _version_at(self, t: float) -> int:
        return self._generation * VERSION_STRIDE + int(round((t - self.t_start) * 1000.0))

    @property
    def version(self) -> int:
        """Changes when the frame does: with the playhead (per ms) and every play, pause, speed, seek."""
        with self._lock:
            return self._version_at(self.playhead())

    def refresh_span(self) -> None:
        """A run still being recorded grows: re-read its last sample time (at most every few s)."""
        now = self._clock()
        if self.run.status != "live" or now - self._last_span_refresh < SPAN_REFRESH_S:
            return
        self._last_span_refresh = now
        summary = self.store.run(self.run_id)
        if summary is not None and summary.last_sample_t is not None:
            with self._lock:
                self.run = summary.run
                self.t_end = max(self.t_end, float(summary.last_sample_t))

    # ------------------------------------------------------------------ the window
    def _prepare(self, sample: dict[str, np.ndarray]) -> ReplaySample:
        callsign = sample["callsign"]
        names = callsign.astype(str)
        position = np.column_stack([sample["x"], sample["y"]]).astype(float)
        radius, target = self.aircraft.lookup(names)
        return ReplaySample(
            t=float(sample["t"][0]) if sample["t"].size else math.nan,
            step=int(sample["step"][0]) if sample["step"].size else 0,
            callsign=callsign, names=names, order=np.argsort(names, kind="stable"), position=position,
            heading=sample["heading"].astype(float), speed=sample["speed"].astype(float),
            priority=sample["priority"].astype(np.int64), mode=sample["mode"].astype(np.int64),
            status=sample["status"].astype(np.int64), radius=radius, target=target,
            in_los=los_flags(position, radius))

    def _read(self, t_from: float, t_to: float) -> list[ReplaySample]:
        """The samples with t in [t_from, t_to] (empty samples of an empty sector included)."""
        out: list[ReplaySample] = []
        for sample in self.store.iter_samples(self.run_id, t_from, t_to, page=16):
            self.samples_read += 1
            if not sample["t"].size:          # nobody in the sector: the time is the row's, lost here
                continue
            prepared = self._prepare(sample)
            if out and prepared.t - out[-1].t < SAME_TIME:
                continue
            out.append(prepared)
        return out

    def _merge(self, samples: list[ReplaySample], t_from: float, t_to: float) -> None:
        """Add samples read for [t_from, t_to] to the window (the lock is held)."""
        known = self._samples
        merged = sorted(known + [s for s in samples if not self._has(s.t)], key=lambda s: s.t)
        self._samples = merged
        self._times = np.array([s.t for s in merged], dtype=float)
        self._loaded_from = min(self._loaded_from, t_from)
        self._loaded_to = max(self._loaded_to, t_to)

    def _has(self, t: float) -> bool:
        times = self._times
        if not times.size:
            return False
        at = int(np.searchsorted(times, t))
        return any(0 <= k < times.size and abs(times[k] - t) < SAME_TIME for k in (at - 1, at))

    def _reload(self, t: float) -> None:
        """A fresh window around t (after a seek or at the start): [t - behind, t + ahead], widened
        back until it holds a sample at or before t."""
        self._window_generation += 1
        self._samples, self._times = [], np.zeros(0)
        self._loaded_from, self._loaded_to = math.inf, -math.inf
        self._match_cache = None
        low, high = max(self.t_start, t - self.window_behind), min(self.t_end, t + self.window_ahead)
        self._merge(self._read(low, high), low, high)
        reach = max(self.window_behind, 1.0)
        while (not self._times.size or self._times[0] > t + SAME_TIME) and low > self.t_start:
            reach *= 4.0
            earlier = max(self.t_start, t - reach)
            self._merge(self._read(earlier, low), earlier, low)
            low = earlier

    def _extend(self) -> None:
        """Read the next ``window_ahead`` s after the loaded end, here (the lock is held)."""
        low = self._loaded_to
        high = min(self.t_end, low + self.window_ahead)
        self._merge(self._read(low, high), low, high)

    def _prefetch(self) -> None:
        """Read the next window on a background thread (one at a time)."""
        if self._prefetching:
            return
        self._prefetching = True
        generation, low = self._window_generation, self._loaded_to
        high = min(self.t_end, low + self.window_ahead)

        def read() -> None:
            try:
                samples = self._read(low, high)
                with self._window_lock:
                    if generation == self._window_generation:
                        self._merge(samples, low, high)
            except Exception as error:          # noqa: BLE001 - shown in the panel, retried on demand
                self.error = f"reading samples {low:g}..{high:g} s: {error}"
            finally:
                self._prefetching = False

        if self.background:
            threading.Thread(target=read, name="replay-prefetch", daemon=True).start()
        else:
            read()

    def _trim(self, t: float) -> None:
        """Drop the samples more than ``window_behind`` s before t (keeping the one at or before t)."""
        keep_from = int(np.searchsorted(self._times, t - self.window_behind, side="right")) - 1
        keep_from = min(max(keep_from, 0), int(np.searchsorted(self._times, t + SAME_TIME, side="right")) - 1)
        if keep_from > 0:
            self._samples = self._samples[keep_from:]
            self._times = self._times[keep_from:]
            self._loaded_from = float(self._times[0])

    def _pair(self, t: float) -> tuple[ReplaySample, ReplaySample | None]:
        """(A, B): the sample at or before t and the one after it (None at a sample's time or the end)."""
        with self._window_lock:
            has_earlier = self._times.size and (self._times[0] <= t + SAME_TIME or self._loaded_from <= self.t_start)
            if not (has_earlier and self._loaded_from <= t + SAME_TIME and t <= self._loaded_to):
                self._reload(t)
            while self._times.size and t > self._times[-1] + SAME_TIME and self._loaded_to < self.t_end - SAME_TIME:
                self._extend()                  # the next sample is not there yet: wait for it here
            if not self._times.size:             # only empty samples (nobody in the sector) near t
                return self._empty_sample(t), None
            self._trim(t)
            if self._loaded_to < self.t_end - SAME_TIME and t + self.prefetch_margin > self._loaded_to:
                self._prefetch()
            at = int(np.searchsorted(self._times, t + SAME_TIME, side="right")) - 1
            at = max(at, 0)
            first = self._samples[at]
            if t <= first.t + SAME_TIME or at + 1 >= len(self._samples):
                return first, None
            return first, self._samples[at + 1]

    def _empty_sample(self, t: float) -> ReplaySample:
        empty = np.zeros(0)
        return ReplaySample(t=t, step=0, callsign=np.zeros(0, dtype=object), names=np.zeros(0, dtype=str),
                            order=np.zeros(0, dtype=np.int64), position=np.zeros((0, 2)), heading=empty,
                            speed=empty, priority=np.zeros(0, dtype=np.int64), mode=np.zeros(0, dtype=np.int64),
                            status=np.zeros(0, dtype=np.int64), radius=empty, target=np.zeros((0, 2)),
                            in_los=np.zeros(0, dtype=bool))

    def window(self) -> tuple[float, float, int]:
        """(first, last sample time held, samples held): what the window holds now."""
        with self._window_lock:
            if not self._times.size:
                return math.nan, math.nan, 0
            return float(self._times[0]), float(self._times[-1]), int(self._times.size)

    # ------------------------------------------------------------------ frames
    def _match(self, first: ReplaySample, second: ReplaySample) -> tuple[np.ndarray, np.ndarray]:
        """(rows of ``first`` also in ``second``, their rows in ``second``); cached per pair."""
        cache = self._match_cache
        if cache is not None and cache[0] is first and cache[1] is second:
            return cache[2], cache[3]
        sorted_names = second.names[second.order]
        if sorted_names.size and first.size:
            at = np.clip(np.searchsorted(sorted_names, first.names), 0, sorted_names.size - 1)
            found = sorted_names[at] == first.names
            rows_first, rows_second = np.flatnonzero(found), second.order[at[found]]
        else:
            rows_first = rows_second = np.zeros(0, dtype=np.int64)
        self._match_cache = (first, second, rows_first, rows_second)
        return rows_first, rows_second

    def frame_at(self, t: float, version: int | None = None) -> Snapshot:
        """The frame at sim time t (clamped to the run) as a read-only Snapshot."""
        t = min(max(float(t), self.t_start), self.t_end)
        first, second = self._pair(t)
        position, heading, speed = first.position.copy(), first.heading.copy(), first.speed.copy()
        if second is not None:             # between two samples: the aircraft in both move on
            fraction = (t - first.t) / (second.t - first.t)
            rows, rows_next = self._match(first, second)
            position[rows] += fraction * (second.position[rows_next] - first.position[rows])
            heading[rows] += fraction * wrap_angle(second.heading[rows_next] - first.heading[rows])
            speed[rows] += fraction * (second.speed[rows_next] - first.speed[rows])
        return self._snapshot(t, first, position, heading, speed, version)

    def _snapshot(self, t: float, sample: ReplaySample, position: np.ndarray, heading: np.ndarray,
                  speed: np.ndarray, version: int | None) -> Snapshot:
        n = sample.size
        units = self.units

        def nan(*shape: int) -> np.ndarray:
            return _frozen(np.full(shape or (n,), np.nan))

        distance = np.hypot(position[:, 0] - sample.target[:, 0], position[:, 1] - sample.target[:, 1])
        with self._lock:
            playing, rate = self._playing, self._speed
        return Snapshot(
            version=self.version if version is None else version, step=sample.step, time=float(t),
            running=playing, sim_speed=rate, dt=self.dt, units=units.system, scenario=self.scenario_name,
            sector_radius=self.sector_radius, sensing_radius=self.sensing_radius,
            length_unit=units.length_name, speed_unit=units.speed_name,
            callsign=sample.index.callsign, position=_frozen(position), heading_rad=_frozen(heading),
            heading=_frozen(np.asarray(units.heading_out(heading), dtype=float)),
            speed=_frozen(np.asarray(units.speed_out(speed), dtype=float)), desired_speed=nan(),
            priority=_frozen(sample.priority.copy()), mode=_frozen(MODE_NAME_TABLE[sample.mode]),
            status=_frozen(STATUS_NAME_TABLE[sample.status]), radius=_frozen(sample.radius.copy()),
            target=_frozen(sample.target.copy()), phi=nan(), in_los=_frozen(sample.in_los.copy()),
            limited_steps=_frozen(np.zeros(n, dtype=np.int64)), bound=nan(), time_left=nan(),
            distance_to_go=_frozen(distance), max_deviation=nan(), path_length=nan(), progress=nan(),
            stretch=nan(), threat_owner=_frozen(np.zeros(0, dtype=np.int64)),
            # a recording holds positions, not the filter's reports: nobody reads as unable or stalled
            unable=_frozen(np.zeros(n, dtype=bool)), stall_count=_frozen(np.zeros(n, dtype=np.int64)),
            threat_other=_frozen(np.zeros(0, dtype=np.int64)),
            metrics={"aircraft": n, "in_los": int(sample.in_los.sum())}, counts={}, params=self.params,
            error=self.error, created=time.monotonic(), index=sample.index)

    def snapshot(self) -> Snapshot:
        """The frame at the playhead (what the viewer draws)."""
        with self._lock:
            t = self.playhead()
            version = self._version_at(t)
        snap = self.frame_at(t, version)
        self._last_snapshot = snap
        return snap

    def aircraft_detail(self, callsign: str) -> dict[str, Any]:
        """One aircraft of the last frame, as the live service describes it (KeyError if absent)."""
        from .service import aircraft_dict

        snap = self._last_snapshot or self.snapshot()
        row = snap.row(callsign)
        if row is None:
            raise KeyError(callsign)
        return aircraft_dict(snap, row, [], [])


# ---------------------------------------------------------------------------- the viewer
class ReplayViewer(ViserViewer):
    """The viewer in read-only mode over a :class:`ReplaySource`, with a playback panel: play /
    pause, a speed choice, a seek slider over the run's time span, the run's name and id, the sim
    time and the events just before it."""

    PANEL_TITLE = "Replay"

    def __init__(self, source: ReplaySource, host: str = "127.0.0.1", port: int = 8080, **options: Any):
        options.setdefault("label", f"NF-ATC replay · run {source.run_id}")
        super().__init__(source, host=host, port=port, read_only=True, **options)
        self.source = source

    def _slider_step(self) -> float:
        span = self.source.t_end - self.source.t_start
        return 0.1 if span <= 1000 else 1.0

    def _build_source_panel(self, gui: Any, into: dict[str, Any]) -> None:
        source = self.source
        speed = f"{source.speed:g}"
        choices = SPEED_CHOICES if speed in SPEED_CHOICES else tuple(sorted(SPEED_CHOICES + (speed,), key=float))
        into["playback"] = gui.add_button_group("Playback", ("Play", "Pause"))
        into["playback_speed"] = gui.add_dropdown("Speed", choices, initial_value=speed)
        high = max(source.t_end, source.t_start + 1e-3)
        into["seek"] = gui.add_slider("Time [s]", min=source.t_start, max=high, step=self._slider_step(),
                                      initial_value=source.t_start, hint="drag to seek")
        into["events"] = gui.add_markdown("")
        into["playback"].on_click(lambda e: self._guarded(e, e.target.value.lower(), lambda: self._playback(
            e.target.value)))
        into["playback_speed"].on_update(lambda e: e.client is not None and self._guarded(
            e, "speed", lambda: self._set_speed(float(e.target.value))))
        into["seek"].on_update(lambda e: e.client is not None and self._guarded(
            e, "seek", lambda: self.seek(float(e.target.value))))

    def _playback(self, what: str) -> None:
        (self.source.play if what == "Play" else self.source.pause)()
        self.request_redraw()
        self._last_panel = 0.0

    def _set_speed(self, speed: float) -> None:
        self.source.set_speed(speed)
        self.request_redraw()

    def seek(self, t: float) -> float:
        """Move the playhead (no trail joins the positions before and after the jump)."""
        where = self.source.seek(t)
        self.reset_trails()
        self.request_redraw()
        self._last_panel = 0.0
        return where

    def _status_text(self, snap: Any) -> str:
        source = self.source
        state = "playing" if snap.running else "paused"
        status = (f"**run {source.run_id} · {source.run.name}** ({source.run.status})\n\n"
                  f"**t = {_fmt(snap.time, 6)} s** of {_fmt(source.t_start, 6)}–{_fmt(source.t_end, 6)} s · "
                  f"{state} · {_fmt(snap.sim_speed)}×")
        if getattr(snap, "error", None):
            status += f"\n\n⚠ **{snap.error}**"
        return status

    def _metrics_text(self, snap: Any) -> str:
        metrics = dict(getattr(snap, "metrics", {}) or {})
        return (f"aircraft: **{metrics.get('aircraft', len(snap.callsign))}** · in LoS: "
                f"**{metrics.get('in_los', '–')}** · step {snap.step} · {len(self.source.events)} events")

    def _events_text(self, t: float) -> str:
        events = self.source.events.before(t)
        if not events:
            return "_no events yet_"
        lines = [f"`{_fmt(e.get('t'), 6):>7} s` **{str(e.get('type', '')).replace('_', ' ')}** {event_line(e)}"
                 for e in events]
        return "**Events up to now** (newest first)\n\n" + "\n\n".join(lines)

    def refresh_panel(self) -> None:
        super().refresh_panel()
        if self.server is None:
            return
        source = self.source
        source.refresh_span()
        t = source.playhead()
        slider = self._gui.get("seek")
        if slider is not None:
            if slider.max < source.t_end:
                slider.max = source.t_end
            if abs(float(slider.value) - t) >= 0.5 * self._slider_step():
                slider.value = min(max(t, float(slider.min)), float(slider.max))   # client None: no seek
        self._set_panel("events", self._events_text(t))


# ---------------------------------------------------------------------------- the command
def _fail(message: str, code: int = 2) -> int:
    print(f"nfatc replay: {' '.join(message.split())}", file=sys.stderr)
    return code


def replay_command(args: argparse.Namespace) -> int:
    """Play a recorded run into the viewer until Ctrl-C / SIGTERM: 0 on a clean stop, 2 on a bad
    argument (an unknown run, no store, a damaged store), 1 if the viewer cannot start."""
    try:
        speed = float(args.speed)
        ReplaySource._checked_speed(speed)
    except ValueError:
        return _fail(f"--speed must be a number in (0, {MAX_SPEED:g}], not {args.speed!r}")
    if not 0 <= args.viewer_port <= 65535:
        return _fail(f"--viewer-port must be in 0..65535 (0: any free port), not {args.viewer_port}")
    if not str(args.host).strip():
        return _fail("--host must not be empty")
    try:
        store = open_replay_store(args.data_dir)
        info = resolve_run(store, args.run)
        source = ReplaySource(store, info.id, speed=speed)
        source.snapshot()                 # reads the first window: a damaged sample is found here
    except ReplayError as error:
        return _fail(str(error))
    except (StoreError, sqlite3.DatabaseError) as error:
        return _fail(f"--data-dir: the run store cannot be read: {error}")
    except KeyboardInterrupt:              # Ctrl-C while the store is checked and indexed
        return _fail("interrupted before the replay started", code=130)
    if not is_loopback(str(args.host)):
        print(f"nfatc replay: warning: --host {args.host} is beyond loopback: whoever reaches it sees the "
              f"recorded run (nothing can be changed from the replay)", file=sys.stderr)

    stop = threading.Event()

    def request_stop(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    viewer = ReplayViewer(source, host=str(args.host), port=int(args.viewer_port))
    try:
        try:
            viewer.start()
        except Exception as error:         # noqa: BLE001 - a port in use, a bad address
            return _fail(f"the viewer did not start on {args.host}:{args.viewer_port}: {error}", code=1)
        source.play()
        print(f"nfatc replay: run {info.id} ({info.name}, {info.status}, t {source.t_start:g}..{source.t_end:g} s) "
              f"on http://{args.host}:{viewer.port}/ at {speed:g}x; Ctrl-C to stop", file=sys.stderr, flush=True)
        while not stop.wait(STOP_POLL_S):
            pass
    finally:
        viewer.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
