"""The simulation service: the one owner of the live world.

Owns :class:`SimulationService` and its command object; the event log (server.event_log), the
scenario catalogue (server.catalog), pacing and step measurement (server.pacing) and the errors and
value checks (server.errors) live in modules of their own.  Everything that changes the world —
REST calls, the 3D viewer's GUI, the runner's own steps — goes through one lock and one ordered
command queue; readers only ever get the latest immutable :class:`~server.snapshot.Snapshot`.

Threading model
    * A command is a closure applied under the simulation lock, in submission order, on the
      caller's own thread.  A command that raises changes nothing (the simulation is checkpointed
      first).  Only a ``step`` command sent while the runner plays, and any command sent while a
      caller's multi-step request holds the world, is queued and applied by that thread between its
      steps (the caller waits for the result or the exception).
    * The runner thread steps in real time x speed (several steps per wake-up when dt is small,
      never more than ``LAG_LIMIT`` wall seconds behind), or as fast as possible with speed None.
      It computes each step off the lock, on a fork of the world (``Simulation.fork``), and holds
      the lock only to fork and to adopt the result, so a command never waits for a step: it is
      applied to the live world at once (its answer and the snapshot show it), journaled, and
      applied again to the stepped fork when it is adopted, so the step after the one in progress
      is the first computed with it (``applies_at_step`` says which).  A load or reset during a step
      voids the step; so does a pause (the world stays where the pause found it).  A replayed
      command that no longer applies (its aircraft left the sector in that step) is logged as a
      ``command_void`` event.  An acknowledged spawn is never voided for what the step changed
      (another aircraft flying into its spot, a scheduled spawn filling the sector): a contact is
      then a loss of separation the metrics report.
    * An exception inside a step leaves the live world as it was before the step, pauses the
      simulation, logs an ``error`` event and shows in the status; the last good snapshot stays
      readable.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
import traceback
from collections import deque
from contextvars import ContextVar
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pydantic import ValidationError

from nav_core.engine import Simulation
from nav_core.field import field_on_grid
from nav_core.feasibility import sensing_warnings
from nav_core.scenario import (MODE_BY_NAME, AircraftSpec, Scenario, ScenarioError, Units, aircraft_rows,
                               build_simulation, parse_scenario, problems_of)
from nav_core.state import Mode, in_world

from .catalog import MAX_UPLOADS, ScenarioCatalog
from .checkpoint_codec import CheckpointError, decode_simulation
# the errors and helpers are re-exported: callers import them from here with the service
from .errors import (ConflictError, FieldError, InjectedFault, NotFoundError, ServiceBusy,  # noqa: F401
                     check_speed, resolve_change, validated)
from .event_log import EVENT_CAPACITY, EventLog
from .models import MAX_STEP_COUNT, AircraftPatch, SimulationPatch
from .pacing import Pacer, RunnerStats, StepMeter  # noqa: F401
from .run_store import RunRecorder, RunStore, StoreError
from .snapshot import Snapshot, build_snapshot, patch_snapshot
from .step_worker import StepWorker
from .timing import add_phase

logger = logging.getLogger("nfatc.service")

COMMAND_PICKUP_TIMEOUT = 10.0   # s a caller waits for the runner to take its command
COMMAND_RUN_TIMEOUT = 600.0     # s a caller waits for a taken command to finish (long manual steps)
COMMAND_CHECKPOINT_INTERVAL = 1.0   # s of wall time between the checkpoints commands ask for, at most
# ... and at least 1 / this x the last checkpoint's encoding time: at 100k aircraft an encode is ~0.5 s
# (13 MB), and one a second kept the store's encoder busy half the time on the machine's two cores
COMMAND_CHECKPOINT_DUTY = 0.1
MAX_BATCH_WALL = 0.1            # s of stepping before the runner re-reads the clock
REPLAYED_COMMANDS = frozenset({"patch_aircraft", "spawn", "remove", "configure"})   # change the world itself
IDLE_WAIT = 0.25                # s the paused runner sleeps between looks at its queue
RESUMABLE = ("live", "stopped")   # run states a restart goes on with (live: the process died)
# commands whose effect on the world is checkpointed at once, so a restart never loses an acknowledged change
CHECKPOINTED_COMMANDS = frozenset({"patch_aircraft", "spawn", "remove", "configure", "scenario_loaded", "reset"})
# who sent the command being submitted (set per request by the API; None for the viewer and the runner)
request_client: ContextVar[str | None] = ContextVar("nfatc_request_client", default=None)
DEFAULT_MAX_AIRCRAFT = 20_000  # aircraft in one world (nfatc serve --max-aircraft)
RUNNER_RESTARTS = 5             # runner crashes tolerated within RUNNER_CRASH_WINDOW before it stays down
RUNNER_CRASH_WINDOW = 60.0      # s of wall time
RUNNER_RESTART_DELAY = 0.5      # s between a crash and the restart
FIELD_SIZES = (8, 256)
CONTROLLER_KEYS = ("k", "coop_threshold", "coop_max", "eps", "eps_omega", "k_phi")


# ---------------------------------------------------------------------------- helpers
def simulation_of(scenario: Scenario) -> Simulation:
    """build_simulation, with a scenario that validates but cannot be built reported as a FieldError."""
    try:
        return build_simulation(scenario)
    except ScenarioError:
        raise
    except ValueError as error:
        raise FieldError("scenario", f"cannot build the simulation: {error}") from None


class NonFiniteState(ArithmeticError):
    """A step produced NaN or inf in the world (rolled back like any failing step)."""


def check_world_finite(sim: Simulation) -> None:
    """NonFiniteState naming the first aircraft whose position, heading or speed is not finite."""
    world = sim.world
    bad = ~(np.isfinite(world.position).all(axis=1) & np.isfinite(world.heading) & np.isfinite(world.speed))
    if bad.any():
        rows = np.flatnonzero(bad)
        raise NonFiniteState(f"the step made the state of {rows.size} aircraft non-finite "
                             f"(first: {world.callsign[rows[0]]}); rolled back")


def _frames(error: BaseException) -> list[str]:
    return [f"{Path(frame.filename).name}:{frame.lineno} in {frame.name}"
            for frame in traceback.extract_tb(error.__traceback__)[-6:]]


def _number(value: Any) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


# ---------------------------------------------------------------------------- commands
class Command:
    """One queued mutation: a closure, its source, and the hand-back of its result or exception."""

    __slots__ = ("name", "apply", "source", "undo", "started", "done", "result", "error", "snapshot", "params",
                 "client", "audit")

    def __init__(self, name: str, apply: Callable[[], Any], source: str, undo: bool = True,
                 params: dict[str, Any] | None = None, audit: bool = True):
        self.name, self.apply, self.source = name, apply, source
        self.params = params or {}          # what was asked, for the audit trail
        self.client = request_client.get()  # who asked (the caller's context)
        self.audit = audit
        self.undo = undo                    # checkpoint the world first, to roll back if it raises
        self.started = threading.Event()
        self.done = threading.Event()
        self.result: Any = None
        self.error: BaseException | None = None
        self.snapshot: Snapshot | None = None


class _InFlight:
    """The step the runner is computing off the lock: the world it forked, and the commands applied
    to that world meanwhile (to replay on the fork when it is adopted)."""

    __slots__ = ("base", "journal")

    def __init__(self, base: Simulation):
        self.base = base
        self.journal: list[Command] = []


# ---------------------------------------------------------------------------- the service
class SimulationService:
    """The one owner of the Simulation.  See the module docstring for the threading model."""

    def __init__(self, scenario: Scenario, speed: float | None = 1.0, paused: bool = False,
                 max_aircraft: int = DEFAULT_MAX_AIRCRAFT,
                 max_uploads: int = MAX_UPLOADS, store: RunStore | None = None, fresh: bool = False,
                 step_process: bool = False):
        """``store``: record the run (events, commands, checkpoints, samples) and, unless ``fresh``,
        resume the store's last run from its last checkpoint instead of starting ``scenario``.
        ``step_process``: the runner's steps are computed in a child process (server.step_worker),
        so they never hold this process's interpreter lock while the API answers."""
        self._lock = threading.RLock()              # the simulation: held for a step or a command
        self._queue_lock = threading.Lock()         # the queue and the runner flag; taken after _lock
        self._queue: deque[Command] = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._runner_alive = False
        self._runner_wanted = False                 # start_runner was called and stop_runner was not
        self._runner_crashes: deque[float] = deque()   # monotonic times of recent runner crashes
        self._runner_error: str | None = None       # the last crash, while it is recent or the runner is down
        self._stepper: threading.Thread | None = None  # a caller doing a multi-step request step by step
        self._in_flight: _InFlight | None = None    # the runner's step being computed off the lock
        self._worker = StepWorker() if step_process else None   # where the runner's steps are computed
        self._replaying = False                     # replaying journaled commands on an adopted fork
        self._touched: list[int] | None = None      # world rows the command being applied changed (only those)
        self._checkpoint_due = False                # a command asked for a checkpoint (coalesced)
        self._checkpoint_wall = -math.inf           # monotonic time of the last checkpoint written
        self.max_aircraft = int(max_aircraft)
        self.store = store
        self._run_id: int | None = None
        self._store_error: str | None = None       # the last failure to record (health says degraded)
        self._recorder: RunRecorder | None = None
        self.catalog = ScenarioCatalog(store, max_uploads=max_uploads)
        self._log = EventLog(last_seq=store.max_event_seq() if store is not None else 0)
        self._speed = check_speed(speed)
        self._running = not paused
        self._error: str | None = None
        self._fault_countdown: int | None = None
        self._fault_message = "injected fault"
        self.before_step: Callable[[Simulation], None] | None = None   # test hook, run before each step
        self._pacer = Pacer()
        self._meter = StepMeter()
        self._version = 0
        self._snapshot: Snapshot | None = None
        self._snapshot_of: Simulation | None = None     # the simulation the latest snapshot shows
        resumed = self._resumable() if store is not None and not fresh else None
        if resumed is None and store is not None:
            latest = store.latest_run()
            if latest is not None and latest.status == "live":     # the process that ran it died
                store.finish_run(latest.id, "interrupted")
        if resumed is None:
            self._check_size(scenario)
            sim = simulation_of(scenario)
        with self._lock:
            if resumed is not None:
                run_id, scenario, sim, checkpoint_time, events = resumed
                self._install(sim, scenario)
                self._log.preload(events)
                self._run_id, self._recorder = run_id, RunRecorder(store, run_id, sim)
                self._record([{"type": "resumed", "scenario": scenario.name, "source": "startup", "run": run_id,
                               "from_checkpoint_t": checkpoint_time}])
            else:
                self._install(sim, scenario)
                self._start_run(scenario, "startup")
                self._record([{"type": "scenario_loaded", "scenario": scenario.name, "source": "startup"}])
            self._checkpoint_now()
            self._publish()
        self._flush_store()

    # ------------------------------------------------------------------ reads (no lock)
    def snapshot(self) -> Snapshot:
        """The latest consistent snapshot (never mutated; safe to read from any thread)."""
        return self._snapshot

    @property
    def version(self) -> int:
        return self._snapshot.version

    @property
    def scenario_name(self) -> str:
        return self._snapshot.scenario

    @property
    def units(self) -> Units:
        return self._units

    @property
    def scenario(self) -> Scenario:
        """The scenario currently loaded (as loaded: reset returns to it)."""
        return self._scenario

    def runner_stats(self) -> RunnerStats:
        return self._meter.stats

    @property
    def runner_alive(self) -> bool:
        return self._runner_alive

    # ------------------------------------------------------------------ the run store
    @property
    def run_id(self) -> int | None:
        """The id of the run being recorded (None without a store)."""
        return self._run_id

    def _resumable(self) -> tuple[int, Scenario, Simulation, float, list[dict[str, Any]]] | None:
        """The store's last run, ready to go on from its last checkpoint; None to start afresh."""
        store = self.store
        latest = store.latest_run()
        if latest is None or latest.status not in RESUMABLE:
            return None
        checkpoint = store.last_checkpoint(latest.id)
        try:
            if checkpoint is None:
                raise CheckpointError("it has no checkpoint")
            scenario = parse_scenario(store.run_scenario(latest.id))
            sim = decode_simulation(checkpoint[2])
        except (CheckpointError, ScenarioError) as error:
            logger.warning("run %d cannot be resumed (%s); starting afresh", latest.id, error)
            store.finish_run(latest.id, "unresumable")
            return None
        store.resume_run(latest.id, checkpoint[0])
        last = store.max_event_seq()
        events, _ = store.events(latest.id, since=max(0, last - EVENT_CAPACITY), limit=EVENT_CAPACITY)
        logger.info("resuming run %d (%s) from its checkpoint at t = %g s", latest.id, scenario.name, checkpoint[0])
        return latest.id, scenario, sim, checkpoint[0], events

    def _start_run(self, scenario: Scenario, source: str) -> None:
        """A new recorded run for the simulation just installed (the lock is held)."""
        if self.store is None:
            return
        if self._run_id is not None:
            self.store.finish_run(self._run_id, "replaced")
        self._run_id = self.store.start_run(scenario.name, scenario.model_dump(mode="json", exclude_none=True), source)
        self._recorder = RunRecorder(self.store, self._run_id, self._sim)

    def _checkpoint_after_command(self, stepping: bool) -> None:
        """A checkpoint that includes an operator's change (lock held), so a restart after a kill -9
        does not lose it.
        - Paused (or with no runner) it is written at once, unless the store is still encoding the
          one before it (a burst of commands): then it is written as soon as the store is done (the
          paused runner looks every IDLE_WAIT s), so a burst costs one checkpoint per encode, not one
          each (at 10k aircraft a checkpoint is ~6 ms of copying under this lock and ~60 ms of the
          encoder; 50 class changes a second while paused queued up to a p50 of 457 ms each).
        - While the runner plays it is coalesced: written after the step in progress (which replays
          the change), at most once every COMMAND_CHECKPOINT_INTERVAL s, or ten times the last
          checkpoint's encoding time if that is longer (at 10k aircraft an encode is ~50 ms, at 100k
          ~0.5 s: one every ~5 s).
        A kill -9 before a coalesced checkpoint is written resumes from the checkpoint before the
        change (its audit row is kept)."""
        if stepping or (self._runner_alive and self._running):
            self._checkpoint_due = True
        elif self._runner_alive and self.store is not None and self.store.encoding:
            self._checkpoint_due = True
        else:
            self._checkpoint_now()

    def _checkpoint_if_due(self, force: bool = False) -> None:
        """Write the coalesced checkpoint a command asked for: at most every COMMAND_CHECKPOINT_INTERVAL
        wall seconds while playing (longer for a large world: the encoder spends at most
        COMMAND_CHECKPOINT_DUTY of its time on them), as soon as the store has encoded the one before
        it while paused (``force``: now, e.g. as the runner stops)."""
        if not self._checkpoint_due:
            return
        now = time.monotonic()
        idle = not self._running and not (self.store is not None and self.store.encoding)
        encode = self.store.last_encode_seconds if self.store is not None else 0.0
        interval = max(COMMAND_CHECKPOINT_INTERVAL, encode / COMMAND_CHECKPOINT_DUTY)
        if force or idle or now - self._checkpoint_wall >= interval:
            self._checkpoint_due = False
            self._checkpoint_now()

    def _checkpoint_now(self) -> None:
        self._checkpoint_wall = time.monotonic()
        self._write_checkpoint()

    def _write_checkpoint(self) -> None:
        if self._recorder is not None:
            try:
                self._recorder.checkpoint(self._sim)
            except StoreError as error:         # e.g. a runner that outlived close(): the run is already stopped
                logger.error("run store: %s", error)
                self._store_error = f"{type(error).__name__}: {error}"

    def _flush_store(self, records_only: bool = False) -> None:
        """Wait until everything recorded so far is committed (after a command: it is acknowledged;
        ``records_only``: a checkpoint being encoded may land after)."""
        if self.store is not None:
            try:
                self.store.flush(records_only=records_only)
            except Exception as error:
                logger.error("run store: %s", error)
                self._store_error = f"{type(error).__name__}: {error}"

    def _audit(self, name: str, source: str, client: str | None, params: dict[str, Any], error: BaseException | None,
               result: Any = None) -> None:
        """One row of the audit trail: who asked for what, when, and how it ended."""
        if self.store is None:
            return
        world = self._sim.world
        message = None if error is None else f"{type(error).__name__}: {error}"
        if error is None and isinstance(result, dict):
            message = json.dumps(result, default=str)[:1000]
        self.store.add_command(self._run_id, seq_hint=self._log.last_seq, t=float(world.time),
                               step=int(world.step_index), name=name, source=source, client=client,
                               params=params, ok=error is None, message=message)

    def close(self) -> None:
        """Stop the runner, write a last checkpoint and close the store (the run stays resumable)."""
        self.stop_runner()
        if self._worker is not None:
            self._worker.close()
        if self.store is None:
            return
        with self._lock:
            self._checkpoint_now()
            if self._run_id is not None:
                self.store.finish_run(self._run_id, "stopped")
        self.store.close()

    # ------------------------------------------------------------------ runner thread
    def start_runner(self) -> None:
        with self._lock:
            if self._runner_alive:
                return
            self._stop.clear()
            self._runner_wanted = True
            with self._queue_lock:
                self._runner_alive = True
            self._pacer.anchor(self._sim.world.time)
            self._meter.restart(self._sim.config.dt, self._speed)
            self._thread = threading.Thread(target=self._run, name="nfatc-runner", daemon=True)
            self._thread.start()
            if self._worker is not None:      # its child starts meanwhile (~1 s), not at the first step
                threading.Thread(target=self._worker.prestart, name="nfatc-step-worker-start", daemon=True).start()

    def request_shutdown(self) -> None:
        """The process is stopping: the runner and any multi-step request stop at the next step
        boundary (so an in-flight ``step`` request answers at once with the steps done), without
        waiting here; ``close`` finishes the job."""
        self._runner_wanted = False
        self._stop.set()
        self._wake.set()

    def stop_runner(self, timeout: float = 2.0) -> None:
        thread = self._thread
        self.request_shutdown()
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
            if thread.is_alive():
                logger.warning("runner did not stop within %.1f s", timeout)
        self._thread = None

    def _run(self) -> None:
        """The runner: plays the clock until stopped.  An exception in it never ends it silently: it is
        logged as an error event, the simulation is paused, and the loop starts again (see _crashed)."""
        try:
            while not self._stop.is_set():
                try:
                    self._run_once()
                except Exception as error:
                    if not self._crashed(error):
                        return
        except BaseException:       # never leave callers waiting on a dead runner
            logger.exception("runner thread crashed")
            raise
        finally:
            with self._lock:
                with self._queue_lock:
                    self._runner_alive = False
                self._drain_locked()
                self._checkpoint_if_due(force=True)

    def _run_once(self) -> None:
        """One look at the clock: drain commands, then step what is due (or wait)."""
        self._wake.clear()
        with self._lock:
            self._drain_locked()
            self._checkpoint_if_due()
            running, speed = self._running, self._speed
            dt, sim_time, timeline = self._sim.config.dt, self._sim.world.time, self._pacer.timeline
        if not running:
            self._wake.wait(IDLE_WAIT)
            return
        if speed is None:
            self._step_forked(lambda: self._running and self._speed is None)
            time.sleep(0)          # hand the GIL to the API threads between steps
            return
        due, wait = self._pacer.due(sim_time, dt, speed, time.monotonic())
        if due == 0:
            self._wake.wait(min(wait, IDLE_WAIT))
            return
        batch_end = time.monotonic() + MAX_BATCH_WALL
        for _ in range(due):
            if not self._step_forked(lambda: self._running and self._speed == speed
                                     and self._pacer.timeline == timeline):
                break
            if self._stop.is_set() or time.monotonic() > batch_end:
                break

    def _step_forked(self, wanted: Callable[[], bool]) -> bool:
        """One runner step: fork the world under the lock, step the fork off it, adopt it under the lock.

        ``wanted`` (read under the lock) says whether to step at all.  Returns whether a step was
        adopted; a failing step (exception, non-finite state, injected fault) leaves the live world
        as it was, pauses and logs (``_fail``)."""
        with self._lock:
            self._drain_locked()
            if not wanted():
                return False
            base = self._sim
            work = base.fork()
            flight = self._in_flight = _InFlight(base)
            hook = self.before_step
            shown = self._snapshot if self._snapshot_of is base else None
            scenario_name, units, speed = self._scenario.name, self._units, self._speed
        started = time.perf_counter()
        error: Exception | None = None
        try:
            if hook is not None:
                hook(work)
            if self._worker is not None:
                work = self._worker.step(work)      # the same step, in the child process
                work.world.share_index(base.world)  # it came back pickled, without the callsign index
            else:
                work.step()
                check_world_finite(work)
        except Exception as caught:
            error = caught
        step_s = time.perf_counter() - started
        draft: Snapshot | None = None
        if error is None:
            # the stepped fork's snapshot, built off the lock (nothing else touches the fork until it is
            # adopted): a command waits for the adoption, not for this (7-10 ms at 10k aircraft)
            try:
                draft = build_snapshot(work, version=0, running=True, sim_speed=speed, scenario=scenario_name,
                                       units=units, error=None, previous=shown)
            except Exception:               # built again under the lock, where a failure is handled
                logger.exception("the step's snapshot could not be built off the lock")
        snapshot_s = time.perf_counter() - started - step_s
        with self._lock:
            self._in_flight = None
            if self._sim is not base or self._stop.is_set():   # loaded, reset or stopping meanwhile: void
                return False
            if error is None and self._fault_countdown is not None:
                self._fault_countdown -= 1
                if self._fault_countdown <= 0:
                    self._fault_countdown = None
                    try:
                        raise InjectedFault(self._fault_message)    # raised, so it has a traceback
                    except InjectedFault as fault:
                        error = fault
            if error is not None:
                self._fail(error)
                return False
            if not self._running:                   # paused meanwhile: the world stays where the pause found it
                return False
            draft = self._adopt(work, flight.journal, draft)
            self._after_step(step_s, draft, snapshot_s)
        return True

    def _adopt(self, work: Simulation, journal: list[Command], draft: Snapshot | None = None) -> Snapshot | None:
        """Make the stepped fork the live world and replay on it the commands applied during its step
        (their events and audit rows were written when they were first applied).  ``draft``: the
        fork's snapshot built before the replay; returned patched at the rows the replayed commands
        changed, or None if they changed more than rows (then the snapshot is built afresh)."""
        if self._snapshot_of is self._sim:
            self._snapshot_of = work                # the same run, one step on
        self._sim = work
        if not journal:
            return draft
        kept, void, touched = len(work.events), [], set()
        self._replaying = True
        try:
            for command in journal:
                # a command that takes no undo copy validates before it changes anything (patch_aircraft;
                # at 10k aircraft a whole-world copy per replayed command held the lock up to 0.15 s)
                saved = work.checkpoint() if command.undo else None
                self._touched = None
                try:
                    command.apply()
                except Exception as error:          # e.g. its aircraft left the sector in that step
                    if saved is not None:
                        work.restore(saved)
                    void.append({"type": "command_void", "command": command.name, "source": command.source,
                                 "params": dict(command.params), "message": f"{type(error).__name__}: {error}"})
                if self._touched is None or saved is not None:
                    draft = None                    # it may have changed more than its rows
                else:
                    touched.update(self._touched)
                if command.name in CHECKPOINTED_COMMANDS:
                    self._checkpoint_due = True
        finally:
            self._replaying = False
            self._touched = None
            del work.events[kept:]
        if void:
            self._record(void)
        if draft is not None and touched:
            draft = patch_snapshot(draft, work, np.fromiter(touched, dtype=np.int64), version=draft.version,
                                   running=draft.running, sim_speed=draft.sim_speed, error=draft.error,
                                   units=self._units)
        return draft

    def _crashed(self, error: Exception) -> bool:
        """The runner loop raised: log it (error event, status, health), pause, and say whether to go on.

        It restarts after RUNNER_RESTART_DELAY unless it crashed RUNNER_RESTARTS times within
        RUNNER_CRASH_WINDOW; then it stays down, and status and health say so."""
        now = time.monotonic()
        self._runner_crashes.append(now)
        while self._runner_crashes and now - self._runner_crashes[0] > RUNNER_CRASH_WINDOW:
            self._runner_crashes.popleft()
        restart = len(self._runner_crashes) <= RUNNER_RESTARTS
        message = f"{type(error).__name__}: {error}"
        logger.error("runner crashed (%s); %s", message, "restarting it" if restart else "it stays down",
                     exc_info=error)
        try:
            with self._lock:
                self._running = False
                self._runner_error = message if restart else \
                    f"{message} (crashed {len(self._runner_crashes)} times in {RUNNER_CRASH_WINDOW:g} s; stopped)"
                self._record([{"type": "error", "source": "runner", "message": message, "traceback": _frames(error),
                               "runner": "restarted, simulation paused" if restart else "stopped"}])
                self._pacer.anchor(self._sim.world.time)
                self._publish()
        except Exception:           # reporting must not kill the runner either
            logger.exception("could not record the runner crash")
        if restart:
            self._stop.wait(RUNNER_RESTART_DELAY)
        return restart

    # ------------------------------------------------------------------ commands
    def _submit(self, name: str, apply: Callable[[], Any], source: str = "api",
                pickup_timeout: float = COMMAND_PICKUP_TIMEOUT, undo: bool = True,
                params: dict[str, Any] | None = None, audit: bool = True) -> tuple[Any, Snapshot]:
        """Apply ``apply`` now, under the lock, in order; return (result, snapshot after it).

        Applied here, on the caller's thread (the runner steps off the lock; see the module
        docstring), unless it must go between the steps of another thread: a ``step`` while the runner
        plays, anything while a multi-step request runs.  Then it is queued for that thread (without
        touching the simulation lock, so a slow step never blocks the caller past ``pickup_timeout``).
        """
        command = Command(name, apply, source, undo, params, audit)
        with self._queue_lock:
            me = threading.current_thread()
            queued = me is not self._thread and me is not self._stepper and (
                self._stepper is not None or (name == "step" and self._runner_alive and self._running))
            if queued:
                self._queue.append(command)
        asked = time.perf_counter()
        if queued:
            self._wake.set()
            if not command.started.wait(pickup_timeout):
                with self._queue_lock:
                    if not command.started.is_set():
                        self._queue.remove(command)
                        raise ServiceBusy(f"the simulation did not take the {name} command within "
                                          f"{pickup_timeout:g} s; nothing was changed")
            started = time.perf_counter()
            if not command.done.wait(COMMAND_RUN_TIMEOUT):
                raise ServiceBusy(f"the {name} command did not finish within {COMMAND_RUN_TIMEOUT:g} s")
        else:
            if not self._lock.acquire(timeout=pickup_timeout):
                raise ServiceBusy(f"the simulation is busy; the {name} command was not applied")
            try:
                self._drain_locked()
                started = time.perf_counter()
                command.started.set()
                self._apply_locked(command)
            finally:
                self._lock.release()
        applied = time.perf_counter()
        add_phase("lock", started - asked)          # Server-Timing: where a command's time went
        add_phase("apply", applied - started)
        if audit and self.store is not None:
            self._flush_store(records_only=True)    # an acknowledged command is on disk (its audit row)
            add_phase("store", time.perf_counter() - applied)
        if command.error is not None:
            raise command.error
        return command.result, command.snapshot

    def _drain_locked(self) -> None:
        """Apply every queued command, oldest first (the simulation lock is held)."""
        while True:
            with self._queue_lock:
                if not self._queue:
                    return
                command = self._queue.popleft()
                command.started.set()
            self._apply_locked(command)

    def _apply_locked(self, command: Command) -> None:
        sim, sim_time = self._sim, self._sim.world.time
        saved = sim.checkpoint() if command.undo else None
        try:
            command.result = command.apply()
        except Exception as error:
            if saved is not None and self._sim is sim:
                sim.restore(saved)
            command.error = error
        finally:
            self._collect_events(command.source)
            if command.audit:
                self._audit(command.name, command.source, command.client, command.params, command.error,
                            command.result if isinstance(command.result, dict) else None)
            flight = self._in_flight
            stepping = flight is not None and flight.base is self._sim
            if command.error is None and stepping and command.name in REPLAYED_COMMANDS:
                flight.journal.append(command)      # replayed on the step in progress when it is adopted
            if command.error is None and command.name in CHECKPOINTED_COMMANDS:
                self._checkpoint_after_command(stepping)
            if self._sim is not sim or self._sim.world.time != sim_time:
                self._pacer.anchor(self._sim.world.time)
                self._meter.restart(self._sim.config.dt, self._speed)
            touched, self._touched = self._touched, None
            command.snapshot = self._publish(touched if command.error is None else None)
            command.done.set()

    # ------------------------------------------------------------------ internals (lock held)
    def _install(self, sim: Simulation, scenario: Scenario) -> None:
        self._sim = sim
        self._scenario = scenario
        self._warnings = sensing_warnings(scenario)
        self._units = Units(scenario.units)
        self._error = None

    def _publish(self, changed: list[int] | None = None, draft: Snapshot | None = None) -> Snapshot:
        """A new snapshot of the live world (lock held).  ``changed``: the world rows a command changed
        and nothing else did, so the last snapshot is patched at those rows instead of rebuilt
        (``patch_snapshot``; at 100k aircraft ~5x cheaper).  ``draft``: the live world's snapshot
        already built (off the lock, by the runner), given its version and run state here."""
        previous = self._snapshot if self._snapshot_of is self._sim else None
        self._snapshot_of = self._sim
        self._version += 1
        if draft is not None:
            self._snapshot = replace(draft, version=self._version, running=self._running, sim_speed=self._speed,
                                     error=self._error, created=time.monotonic())
            return self._snapshot
        if changed is not None and previous is not None:
            patched = patch_snapshot(previous, self._sim, np.asarray(changed, dtype=np.int64), version=self._version,
                                     running=self._running, sim_speed=self._speed, error=self._error,
                                     units=self._units)
            if patched is not None:
                self._snapshot = patched
                return patched
        self._snapshot = build_snapshot(self._sim, version=self._version, running=self._running,
                                        sim_speed=self._speed, scenario=self._scenario.name, units=self._units,
                                        error=self._error, previous=previous)
        return self._snapshot

    def _record(self, events: list[dict[str, Any]]) -> None:
        """Stamp service events with the clock and add them to the log (not again for a replayed command)."""
        if self._replaying:
            return
        world = self._sim.world
        for event in events:
            event.setdefault("t", float(world.time))
            event.setdefault("step", int(world.step_index))
        self._add_to_log(events)

    def _add_to_log(self, events: list[dict[str, Any]]) -> None:
        """The one way into the event log: numbered there, and recorded in the run store."""
        self._log.extend(events)
        if self._recorder is not None and events:
            self.store.add_events(self._run_id, events)

    def _collect_events(self, source: str | None) -> None:
        """Move the engine's new events into the service log (the engine keeps none)."""
        events = self._sim.events
        if not events:
            return
        for event in events:
            event.pop("seq", None)
            if source is not None:
                event.setdefault("source", source)
        self._add_to_log(list(events))
        events.clear()

    def _step_locked(self) -> bool:
        """One step on the live simulation; on any exception: undo it, pause, log the error."""
        sim = self._sim
        saved = sim.checkpoint()
        started = time.perf_counter()
        try:
            if self.before_step is not None:
                self.before_step(sim)
            sim.step()
            check_world_finite(sim)
            if self._fault_countdown is not None:
                self._fault_countdown -= 1
                if self._fault_countdown <= 0:
                    self._fault_countdown = None
                    raise InjectedFault(self._fault_message)
        except Exception as error:
            sim.restore(saved)
            self._fail(error)
            return False
        self._after_step(time.perf_counter() - started)
        return True

    def _after_step(self, step_s: float, draft: Snapshot | None = None, draft_s: float = 0.0) -> None:
        """The bookkeeping of a step just taken (lock held): events, recording, snapshot, step meter.
        ``draft``: the new world's snapshot, built off the lock in ``draft_s`` s."""
        self._collect_events(None)
        if self._recorder is not None:
            self._recorder.after_step(self._sim, [])   # samples at 1 Hz, checkpoints every 10 s of sim time
        self._checkpoint_if_due()
        started = time.perf_counter()
        snapshot = self._publish(draft=draft)
        self._meter.record(step_s, time.perf_counter() - started + (draft_s if draft is not None else 0.0),
                           snapshot.size, snapshot.time, snapshot.step, self._pacer.last_clamp)

    def _fail(self, error: Exception) -> None:
        frames = _frames(error)
        message = f"{type(error).__name__}: {error}"
        logger.error("step %d failed, simulation paused: %s", self._sim.world.step_index + 1, message,
                     exc_info=error)
        self._running = False
        self._error = message
        self._sim.events.clear()
        self._record([{"type": "error", "source": "runner", "message": message, "traceback": frames,
                       "failed_step": int(self._sim.world.step_index) + 1}])
        self._publish()

    def _first_step_with_change(self) -> int:
        """The first step computed with a change made now (lock held): the next step, or the one after
        the step the runner is computing."""
        step = int(self._sim.world.step_index) + 1
        flight = self._in_flight
        return step + 1 if flight is not None and flight.base is self._sim else step

    def _index(self, callsign: str) -> int:
        try:
            return self._sim.world.index_of(callsign)
        except KeyError:
            raise NotFoundError("callsign", f"no aircraft {callsign!r} in the sector") from None

    def _summary(self, snapshot: Snapshot, **extra: Any) -> dict[str, Any]:
        return {"step": snapshot.step, "time": snapshot.time, "running": snapshot.running,
                "speed": "max" if snapshot.sim_speed is None else snapshot.sim_speed,
                "scenario": snapshot.scenario, "error": snapshot.error, **extra}

    # ------------------------------------------------------------------ run control
    def play(self, source: str = "api") -> dict[str, Any]:
        """Start the clock (and the runner again, if it stopped after repeated crashes)."""
        if self._runner_wanted and not self._runner_alive:
            logger.warning("starting the runner again (%s)", self._runner_error)
            self._runner_crashes.clear()
            self.start_runner()

        def apply() -> None:
            self._runner_error = None
            self._running = True
            self._error = None
            self._pacer.anchor(self._sim.world.time)
            self._meter.restart(self._sim.config.dt, self._speed)
            self._wake.set()
        _, snapshot = self._submit("play", apply, source, undo=False, params={})
        return self._summary(snapshot)

    def pause(self, source: str = "api") -> dict[str, Any]:
        def apply() -> None:
            self._running = False
        _, snapshot = self._submit("pause", apply, source, undo=False, params={})
        return self._summary(snapshot)

    def set_speed(self, speed: float | str | None, source: str = "api") -> dict[str, Any]:
        speed = check_speed(speed)

        def apply() -> None:
            self._speed = speed
            self._pacer.anchor(self._sim.world.time)
            self._meter.restart(self._sim.config.dt, speed)
        _, snapshot = self._submit("set_speed", apply, source, undo=False,
                                   params={"speed": "max" if speed is None else speed})
        return self._summary(snapshot)

    def step(self, count: int = 1, source: str = "api") -> dict[str, Any]:
        """Advance ``count`` steps now (also while playing), one step per command: other commands
        interleave between them and a shutdown stops them; the result says how many were done."""
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or not 1 <= count <= MAX_STEP_COUNT:
            raise FieldError("count", f"must be an integer 1..{MAX_STEP_COUNT}")
        failed = False

        def one_step() -> bool:
            nonlocal failed
            if done == 0:
                self._error = None
            failed = not self._step_locked()
            return not failed

        done, snapshot = 0, None
        me = threading.current_thread()
        with self._queue_lock:
            stepper = self._stepper is None and not self._runner_alive
            if stepper:
                self._stepper = me          # others queue their commands; we drain them between steps
        try:
            while done < count and not failed and not self._stop.is_set():
                ok, snapshot = self._submit("step", one_step, source, undo=False, audit=False)   # each step undoes itself
                done += int(ok)
                time.sleep(0)
        finally:
            if stepper:
                with self._lock:
                    with self._queue_lock:
                        self._stepper = None
                    self._drain_locked()
            snapshot = snapshot or self.snapshot()
            failure = RuntimeError(snapshot.error) if failed and snapshot.error else None
            with self._lock:
                self._audit("step", source, request_client.get(), {"count": int(count)}, failure,
                            {"steps_done": done})
            self._flush_store()
        return self._summary(snapshot, steps_done=done)

    def reset(self, source: str = "api") -> dict[str, Any]:
        """Back to t = 0 of the scenario currently loaded (as loaded)."""
        scenario = self._scenario
        return self._swap(scenario, simulation_of(scenario), None, "reset", source)

    def load(self, scenario: str | Scenario | dict[str, Any], paused: bool | None = None,
             source: str = "api") -> dict[str, Any]:
        """Load a scenario by name (bundled or stored), or a Scenario / scenario mapping.

        The run state (playing or paused) is kept unless ``paused`` is given.
        """
        if isinstance(scenario, str):
            scenario = self.get_scenario(scenario)
        elif isinstance(scenario, dict):
            scenario = parse_scenario(scenario)
        elif not isinstance(scenario, Scenario):
            raise FieldError("scenario", "must be a scenario name or a scenario")
        self._check_size(scenario)
        return self._swap(scenario, simulation_of(scenario), paused, "scenario_loaded", source)

    def _check_size(self, scenario: Scenario) -> None:
        if len(scenario.aircraft) > self.max_aircraft:
            raise FieldError("aircraft", f"{len(scenario.aircraft)} aircraft exceed the service's limit of "
                             f"{self.max_aircraft} (nfatc serve --max-aircraft)")

    def _swap(self, scenario: Scenario, sim: Simulation, paused: bool | None, kind: str,
              source: str) -> dict[str, Any]:
        def apply() -> None:
            self._install(sim, scenario)
            self._start_run(scenario, source)
            if paused is not None:
                self._running = not paused
            self._record([{"type": kind, "scenario": scenario.name, "source": source}])
        _, snapshot = self._submit(kind, apply, source, params={"scenario": scenario.name, "paused": paused,
                                                                "run": "new"})
        return self._summary(snapshot)

    def configure(self, dt: float | None = None, controller: dict[str, float] | None = None,
                  source: str = "api") -> dict[str, Any]:
        """Change the time step and/or controller gains of the running simulation (reset restores them)."""
        body: dict[str, Any] = {} if dt is None else {"dt": dt}
        if controller:
            body["controller"] = controller
        patch = validated(SimulationPatch, body)          # the REST body's bounds, whoever calls
        dt = patch.dt
        changes = patch.controller.model_dump(exclude_none=True) if patch.controller else {}

        def apply() -> None:
            config = self._sim.config
            try:
                params = config.params.replace(**changes)
            except ValueError as error:
                raise FieldError("controller", str(error)) from None
            self._sim.config = config.replace(params=params, dt=config.dt if dt is None else dt)
            self._record([{"type": "config_change", "source": source, "dt": self._sim.config.dt, **changes}])
        _, snapshot = self._submit("configure", apply, source, params=body)
        return self._summary(snapshot)

    # ------------------------------------------------------------------ fault injection (tests)
    def inject_fault(self, n_steps_from_now: int = 1, message: str = "injected fault") -> None:
        """Make the n-th next step raise (after the engine has already changed the world)."""
        with self._lock:
            self._fault_countdown = max(1, int(n_steps_from_now))
            self._fault_message = message

    def clear_fault(self) -> None:
        with self._lock:
            self._fault_countdown = None
            self.before_step = None

    # ------------------------------------------------------------------ aircraft
    def patch_aircraft(self, callsign: str, priority: int | None = None, mode: str | None = None,
                       target: tuple[float, float] | dict[str, float] | None = None, speed: float | None = None,
                       source: str = "api") -> dict[str, Any]:
        """The operator's lever: reassign class / mode, retarget, change the desired speed.

        priority 0 with no mode is an emergency; a class >= 1 with no mode is normal NF control.
        Speed in display units.  Returns {"aircraft": detail, "applies_at_step": k}: the change is
        in the world now and step k is the first step computed with it.  KeyError (NotFoundError)
        for an unknown callsign, ValueError (FieldError) for a bad value: nothing changed then.
        """
        if target is not None and not isinstance(target, dict):
            target = {"x": target[0], "y": target[1]} if len(target) == 2 else target
        given = {"priority": priority, "mode": mode, "target": target, "speed": speed}
        patch = validated(AircraftPatch, {key: value for key, value in given.items() if value is not None})
        priority, speed = patch.priority, patch.speed
        mode_code = None if patch.mode is None else MODE_BY_NAME[patch.mode]
        goal = None if patch.target is None else (patch.target.x, patch.target.y)

        def apply() -> int:
            index = self._index(callsign)
            world, params = self._sim.world, self._sim.config.params
            old = (int(world.priority[index]), Mode(int(world.mode[index])))
            new = resolve_change(old, priority, mode_code)
            if goal is not None and math.hypot(*goal) + float(world.radius[index]) >= params.workspace_radius:
                raise FieldError("target", f"({goal[0]:g}, {goal[1]:g}) is outside the sector "
                                 f"(|target| + radius must be < {params.workspace_radius:g})")
            desired = None if speed is None else float(self._units.speed_in(speed))
            flies = new[1] in (Mode.NORMAL, Mode.EMERGENCY)
            if flies and desired is not None and desired <= 0:
                raise FieldError("speed", f"must be > 0 for mode {new[1].name.lower()}")
            # ---- validated: change the world (nothing below raises, so no whole-world undo copy is
            # taken for this command: at 100k aircraft that copy costs more than the rest of it)
            self._touched = [index]             # this row only: the snapshot is patched, not rebuilt
            if new != old:
                self._sim.set_class(callsign, new[0], new[1], source=source)
            if goal is not None:
                self._sim.retarget(callsign, goal[0], goal[1], source=source)
            if desired is not None:
                self._sim.set_desired_speed(callsign, max(desired, 1e-12), source=source)
            return self._first_step_with_change()
        applies_at, snapshot = self._submit("patch_aircraft", apply, source, undo=False,
                                            params={"callsign": callsign, **patch.model_dump(exclude_none=True)})
        return {"aircraft": self.aircraft_detail(callsign, snapshot), "applies_at_step": applies_at}

    def spawn_aircraft(self, spec: AircraftSpec | dict[str, Any], source: str = "api") -> dict[str, Any]:
        """Add one aircraft now (FieldError: invalid / outside the sector; ConflictError: callsign
        in use or overlapping another entity).  Returns its detail."""
        if not isinstance(spec, AircraftSpec):
            try:
                spec = AircraftSpec.model_validate(spec)
            except ValidationError as error:
                raise FieldError(problems=problems_of(error)) from None

        def apply() -> None:
            params, world = self._sim.config.params, self._sim.world
            R_w, R_s = params.workspace_radius, params.sensing_radius
            if 2 * spec.radius >= R_s:
                raise FieldError("radius", f"must be < sensing range / 2 ({R_s / 2:g})")
            present = np.flatnonzero(in_world(world))
            if present.size >= self.max_aircraft and not self._replaying:   # (a scheduled spawn in the step)
                raise ConflictError("aircraft", f"the sector holds the service's limit of {self.max_aircraft} "
                                    "aircraft (nfatc serve --max-aircraft)")
            if math.hypot(spec.x, spec.y) + spec.radius >= R_w:
                raise FieldError("x", f"({spec.x:g}, {spec.y:g}) is outside the sector "
                                 f"(|q| + radius must be < sector radius {R_w:g})")
            if spec.target is not None and math.hypot(spec.target.x, spec.target.y) + spec.radius >= R_w:
                raise FieldError("target", f"({spec.target.x:g}, {spec.target.y:g}) is outside the sector")
            if np.any(world.callsign[present] == spec.callsign):
                raise ConflictError("callsign", f"an aircraft {spec.callsign!r} is already in the sector")
            gap = np.hypot(world.position[present, 0] - spec.x, world.position[present, 1] - spec.y) \
                - world.radius[present] - spec.radius
            # Replayed on the stepped fork, an acknowledged spawn is never voided for an overlap: the
            # other aircraft moved into the spot during the step that did not yet know the newcomer,
            # so the contact is a loss of separation the metrics report, not a refused command.
            if gap.size and gap.min() < 0 and not self._replaying:
                other = world.callsign[present[int(np.argmin(gap))]]
                raise ConflictError("x", f"({spec.x:g}, {spec.y:g}) overlaps {other}")
            self._sim.spawn(aircraft_rows(self._scenario, [spec], spawn_time=world.time), source=source)
        _, snapshot = self._submit("spawn", apply, source, params=spec.model_dump(mode="json", exclude_none=True))
        return self.aircraft_detail(spec.callsign, snapshot)

    def remove_aircraft(self, callsign: str, source: str = "api") -> dict[str, Any]:
        def apply() -> None:
            self._index(callsign)
            self._sim.remove(callsign, source=source)
        _, snapshot = self._submit("remove", apply, source, params={"callsign": callsign})
        return {"callsign": callsign, "step": snapshot.step}

    def aircraft_detail(self, callsign: str, snapshot: Snapshot | None = None) -> dict[str, Any]:
        """One aircraft as in GET /api/aircraft/{callsign} (display units, None for NaN)."""
        snapshot = snapshot or self.snapshot()
        row = snapshot.row(callsign)
        if row is None:
            raise NotFoundError("callsign", f"no aircraft {callsign!r} in the sector")
        return aircraft_dict(snapshot, row, snapshot.threats_of(row), snapshot.yielding_to(row))

    def aircraft_list(self, priority: int | None = None, mode: str | None = None, status: str | None = None,
                      offset: int = 0, limit: int | None = None) -> tuple[list[dict[str, Any]], int]:
        """The aircraft matching the filters, in row order: the page [offset, offset + limit) (all
        from offset when limit is None) and how many matched in all."""
        snapshot = self.snapshot()
        keep = np.ones(snapshot.size, dtype=bool)
        if priority is not None:
            keep &= snapshot.priority == priority
        if mode is not None:
            keep &= snapshot.mode == mode
        if status is not None:
            keep &= snapshot.status == status
        matched = np.flatnonzero(keep)
        rows = matched[offset:None if limit is None else offset + limit]
        if rows.size == 0:
            return [], int(matched.size)
        threats, yielding = snapshot.threat_lists(rows)
        page = [aircraft_dict(snapshot, row, mine, theirs)
                for row, mine, theirs in zip(rows.tolist(), threats, yielding)]
        return page, int(matched.size)

    def field(self, callsign: str, size: int = 64) -> dict[str, Any]:
        """Phi of one aircraft over a size x size grid covering the sector (everyone else fixed)."""
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or \
                not FIELD_SIZES[0] <= size <= FIELD_SIZES[1]:
            raise FieldError("size", f"must be an integer {FIELD_SIZES[0]}..{FIELD_SIZES[1]}")
        snapshot = self.snapshot()
        row = snapshot.row(callsign)
        if row is None:
            raise NotFoundError("callsign", f"no aircraft {callsign!r} in the sector")
        axis = np.linspace(-snapshot.sector_radius, snapshot.sector_radius, int(size))
        phi = field_on_grid(row, axis, axis, snapshot.position, snapshot.radius, snapshot.priority,
                            snapshot.target, snapshot.params)
        values = np.round(phi, 6).tolist()
        if not np.isfinite(phi).all():
            values = [[v if math.isfinite(v) else None for v in line] for line in values]
        grid = np.round(axis, 6).tolist()
        return {"callsign": callsign, "step": snapshot.step, "size": int(size), "xs": grid, "ys": grid, "phi": values}

    # ------------------------------------------------------------------ events and scenarios
    def events(self, since: int = 0, type: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        return self._log.page(since, type, limit)[0]

    def events_page(self, since: int = 0, type: str | None = None, limit: int = 100,
                    before: int | None = None) -> tuple[list[dict[str, Any]], int]:
        """Events after ``since`` (oldest first) and the ``since`` to ask with next.

        ``type``: one event type or several, comma-separated.  ``before``: instead, the newest
        ``limit`` events with seq < before (still oldest first: "load older" paging backwards from
        the oldest event a client holds); the second value is then the largest seq returned (or
        before - 1 when none), so ``since=`` of it continues forwards.
        """
        kinds = {kind.strip() for kind in (type or "").split(",") if kind.strip()} or None
        log = self._log
        if before is None and (kinds is None or len(kinds) == 1):
            return log.page(since, None if kinds is None else next(iter(kinds)), limit)
        found: list[dict[str, Any]] = []
        if before is None:                      # several types: read forwards until limit match
            cursor = since
            while True:
                page, next_since = log.page(cursor, None, max(limit, 1000))
                for event in page:
                    if event["type"] in kinds:
                        found.append(event)
                        if len(found) >= limit:
                            return found, int(event["seq"])
                if not page or next_since <= cursor:
                    return found, next_since
                cursor = next_since
        # backwards from before: windows (start, end] of seq, doubling until limit match or the start
        end, window = min(int(before) - 1, log.last_seq), max(limit, 64)
        while end > 0:
            start = max(0, end - window)
            page, _ = log.page(start, None, end - start)
            found = [event for event in page if event["seq"] <= end
                     and (kinds is None or event["type"] in kinds)] + found
            if len(found) >= limit or start == 0 or not page:
                break
            end, window = start, window * 2
        found = found[-limit:]
        return found, int(found[-1]["seq"]) if found else max(0, int(before) - 1)

    def list_scenarios(self) -> list[str]:
        return self.catalog.names()

    def scenario_catalog(self) -> list[dict[str, str]]:
        return self.catalog.entries()

    def get_scenario(self, name: str) -> Scenario:
        try:
            return self.catalog.get(name)
        except NotFoundError:
            if name == self._scenario.name:
                return self._scenario
            raise

    def add_scenario(self, scenario: Scenario | dict[str, Any]) -> dict[str, str]:
        """Store a new scenario (ScenarioError if invalid, ConflictError if the name exists)."""
        if not isinstance(scenario, Scenario):
            scenario = parse_scenario(scenario)
        simulation_of(scenario)                       # it must also build, not only validate
        return self.catalog.add(scenario)

    # ------------------------------------------------------------------ status
    def health(self) -> dict[str, Any]:
        """The body of GET /api/health: "ok", or "degraded" with the reasons."""
        snapshot = self.snapshot()
        problems = []
        if self._runner_wanted and not self._runner_alive:
            problems.append({"field": "runner", "message": "the runner is down" +
                             (f": {self._runner_error}" if self._runner_error else "")})
        elif self._runner_error and self._runner_crashes and \
                time.monotonic() - self._runner_crashes[-1] < RUNNER_CRASH_WINDOW:
            problems.append({"field": "runner", "message": f"the runner crashed and was restarted: {self._runner_error}"})
        if snapshot.error:
            problems.append({"field": "simulation", "message": f"paused after a failing step: {snapshot.error}"})
        if self._store_error:
            problems.append({"field": "store", "message": f"the run store failed to record: {self._store_error}"})
        return {"status": "degraded" if problems else "ok", "step": snapshot.step, "time": snapshot.time,
                "problems": problems}

    def status(self) -> dict[str, Any]:
        """The body of GET /api/simulation."""
        snapshot, stats = self.snapshot(), self.runner_stats()
        running = snapshot.running and self._runner_alive
        speed = snapshot.sim_speed
        achieved = stats.achieved_rtf if running else None
        lagging = bool(running and speed is not None and (
            time.monotonic() - stats.last_clamp < 2.0
            or (achieved is not None and stats.window >= 1.5 and achieved < 0.8 * speed)))
        params = snapshot.params
        return {
            **self._summary(snapshot),
            # the run is complete when no aircraft is flying to a fix any more (all arrived, exited,
            # left or removed); the clock goes on until paused
            "complete": snapshot.flying == 0,
            "version": snapshot.version, "dt": snapshot.dt, "units": snapshot.units,
            "duration": float(self._scenario.duration),
            "sector_radius": snapshot.sector_radius, "sensing_range": snapshot.sensing_radius,
            "length_unit": snapshot.length_unit, "speed_unit": snapshot.speed_unit,
            "aircraft": snapshot.size, "counts": snapshot.counts, "metrics": snapshot.metrics,
            "controller": {key: getattr(params, key) for key in CONTROLLER_KEYS},
            "step_cost": {"ms_per_step": stats.step_ms, "us_per_agent_step": stats.us_per_agent_step,
                          "snapshot_ms": stats.snapshot_ms},
            "steps_per_second": stats.steps_per_second if running else None,
            "achieved_rtf": achieved, "lagging": lagging, "runner": self._runner_alive,
            "runner_error": self._runner_error,
            "warnings": self._warnings,
        }


def aircraft_dict(snapshot: Snapshot, row: int, threats: list[str], yielding: list[str]) -> dict[str, Any]:
    """One snapshot row as a JSON-ready dict (display units; None where the value is NaN/inf)."""
    return {
        "callsign": str(snapshot.callsign[row]),
        "x": float(snapshot.position[row, 0]), "y": float(snapshot.position[row, 1]),
        "heading": float(snapshot.heading[row]), "speed": _number(snapshot.speed[row]),
        "desired_speed": _number(snapshot.desired_speed[row]),
        "priority": int(snapshot.priority[row]), "mode": str(snapshot.mode[row]), "status": str(snapshot.status[row]),
        "radius": float(snapshot.radius[row]),
        "target": {"x": float(snapshot.target[row, 0]), "y": float(snapshot.target[row, 1])},
        "phi": _number(snapshot.phi[row]), "distance_to_go": _number(snapshot.distance_to_go[row]),
        "bound": _number(snapshot.bound[row]), "time_left": _number(snapshot.time_left[row]),
        "limited_steps": int(snapshot.limited_steps[row]), "in_los": bool(snapshot.in_los[row]),
        "max_deviation": _number(snapshot.max_deviation[row]),
        "path_length": _number(snapshot.path_length[row]), "progress": _number(snapshot.progress[row]),
        "stretch": _number(snapshot.stretch[row]),
        "unable": bool(snapshot.unable[row]), "stall_count": int(snapshot.stall_count[row]),
        "threats": threats, "yielding": yielding,
    }
