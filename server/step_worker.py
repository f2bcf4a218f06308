"""The runner's step in a child process of its own (``nfatc serve --step-process``).

Owns the worker process and the hand-over.  The service forks the world under its lock as always
(``Simulation.fork``); instead of stepping the fork on the runner thread, it hands it to
:meth:`StepWorker.step`, which sends it to the child, where it is stepped, and returns the stepped
fork; the service adopts it as before (the commands applied meanwhile are replayed on it).  The
API threads then never share the interpreter lock with the step: the step's Python code holds it
between numpy calls, and a request that needs it a dozen times waited behind it every time.

What crosses (pickle, in a shared-memory block; only its name goes through the pipe, since a
multi-megabyte message read from a pipe in 64-KB chunks waited for the interpreter lock at every
chunk while the API threads were busy: a 1k-aircraft step took 0.2 s instead of 0.03): the fork
without its event log (the child steps it with an empty
log and sends back only the step's events, which are appended here) and without the engine's
derived candidate caches (rebuilt in the child from the neighbour cache, which crosses, so the
candidate pairs and the trajectories are the same as an inline step's).  At 10k aircraft that is
about 6 MB each way.

The child is started with multiprocessing's spawn method (never a fork of a process with threads),
which imports the parent's main module again: a script that builds the service itself needs the
usual ``if __name__ == "__main__":`` guard (``nfatc serve`` has it).

A failing step raises here what it raised in the child (its traceback there added as a note; an
exception that cannot cross the pipe comes as :class:`StepFailed`); a child that dies (killed,
out of memory) raises :class:`StepWorkerDied`, and the next step starts a new child.  Either way the service pauses and logs, and the live world is untouched.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import pickle
import threading
import traceback
from dataclasses import dataclass
from multiprocessing.shared_memory import SharedMemory
from typing import Any

from nav_core.engine import Simulation

logger = logging.getLogger(__name__)

# the engine's caches derived from the neighbour cache: rebuilt in the child, not sent
DERIVED_FIELDS = ("_directed", "_directed_source", "_eligible", "_eligible_key", "_last_resort")
START_TIMEOUT = 120.0        # s for a new child to import the engine and answer
BLOCK_MIN = 1 << 20          # bytes: the smallest shared-memory block (grown by a quarter beyond a message)
CLOSE_WAIT = 0.5             # s close() waits for a step in progress before it kills the child


class StepFailed(RuntimeError):
    """The step raised in the child an exception that could not be sent back; its type and message."""


class StepWorkerDied(RuntimeError):
    """The child process ended (or its pipe broke) before it answered."""


@dataclass
class _Failure:
    error: BaseException
    traceback: str


class _Channel:
    """One process's side of the hand-over: the shared-memory block it writes (kept from step to step,
    replaced by a larger one when a message outgrows it) and the other side's block, attached once.
    Each side writes only after the other has read (the pipe's tickets alternate), and a step costs
    two copies and two small pipe messages, not a dozen system calls, each of which waited for the
    interpreter lock again while the API threads were busy."""

    def __init__(self) -> None:
        self._own: SharedMemory | None = None
        self._other: SharedMemory | None = None

    def put(self, value: Any) -> tuple[str, int]:
        """``value`` pickled into this side's block; the ticket (name, size) the other side reads it by."""
        data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        if self._own is None or self._own.size < len(data):
            _release(self._own)
            self._own = SharedMemory(create=True, size=max(len(data) + len(data) // 4, BLOCK_MIN))
        self._own.buf[:len(data)] = data
        return self._own.name, len(data)

    def take(self, ticket: tuple[str, int]) -> Any:
        """What the other side put in its block (attached again only when it was replaced)."""
        name, size = ticket
        if self._other is None or self._other.name != name:
            if self._other is not None:
                self._other.close()
            self._other = SharedMemory(name=name)
        return pickle.loads(bytes(self._other.buf[:size]))

    def close(self, unlink_other: bool = False) -> None:
        """Unlink this side's block; detach from the other's (and unlink it: its owner died)."""
        _release(self._own)
        self._own = None
        if self._other is not None:
            self._other.close()
            if unlink_other:
                try:
                    self._other.unlink()
                except FileNotFoundError:
                    pass
            self._other = None


def _release(block: SharedMemory | None) -> None:
    if block is not None:
        block.close()
        block.unlink()


def _serve(connection: Any) -> None:
    """The child's loop: receive a fork, step it, send it back (or the failure); None stops it."""
    from nav_core import compiled
    from .service import check_world_finite      # the child imports the service's check, not its state
    try:
        compiled.warm_up()                       # before "ready": the first step does not load the kernels
    except Exception:                            # noqa: BLE001 - as the service does: run on numpy
        os.environ[compiled.KERNEL_ENV] = "numpy"
    channel = _Channel()
    connection.send("ready")
    try:
        while True:
            try:
                ticket = connection.recv()
            except (EOFError, OSError):
                return
            if ticket is None:
                return
            try:
                work = channel.take(ticket)
                work.step()
                check_world_finite(work)
                for name in DERIVED_FIELDS:
                    setattr(work, name, None)
                answer = channel.put(work)
            except Exception as error:                # noqa: BLE001 - every failure goes back to the service
                trace = traceback.format_exc(limit=8)
                try:
                    answer = channel.put(_Failure(error, trace))
                except Exception:                      # noqa: BLE001 - not picklable: its type and message
                    answer = channel.put(_Failure(StepFailed(f"{type(error).__name__}: {error}"), trace))
            connection.send(answer)
    finally:
        channel.close()


class StepWorker:
    """One child process that steps forks of the world, one at a time (the runner's thread calls it)."""

    def __init__(self) -> None:
        self._context = multiprocessing.get_context("spawn")   # never fork a process with threads
        self._lock = threading.Lock()
        self._process: Any = None
        self._connection: Any = None
        self._channel = _Channel()
        self.steps = 0
        self.restarts = 0

    def _start(self) -> None:
        parent, child = self._context.Pipe()
        process = self._context.Process(target=_serve, args=(child,), name="nfatc-step-worker", daemon=True)
        process.start()
        child.close()
        try:
            ready = parent.poll(START_TIMEOUT) and parent.recv() == "ready"
        except (EOFError, OSError):             # it died while starting (e.g. an import failed)
            ready = False
        if not ready:
            process.kill()
            process.join(2.0)
            parent.close()
            raise StepWorkerDied(f"the step worker did not start within {START_TIMEOUT:g} s (exit code "
                                 f"{process.exitcode})")
        self._process, self._connection = process, parent

    def start(self) -> None:
        """Start the child now (else at the first step): its imports and compiled kernels load once."""
        with self._lock:
            if self._process is None:
                self._start()

    def prestart(self) -> None:
        """start(), for a background thread: a failure is left to the first step to report."""
        try:
            self.start()
        except Exception:                          # noqa: BLE001 - the step that needs it raises it
            logger.warning("the step worker did not start; the first step will try again", exc_info=True)

    def step(self, work: Simulation) -> Simulation:
        """``work`` one step on, computed in the child: a new Simulation (``work`` is left as it was sent)."""
        with self._lock:
            if self._process is None:
                self._start()
            events = work.events
            derived = {name: getattr(work, name) for name in DERIVED_FIELDS}
            work.events = []
            for name in DERIVED_FIELDS:
                setattr(work, name, None)
            try:
                self._connection.send(self._channel.put(work))
                reply = self._channel.take(self._connection.recv())
            except (EOFError, OSError) as error:
                self._stop_locked()
                self.restarts += 1
                raise StepWorkerDied(f"the step worker ended during the step ({type(error).__name__})") from error
            finally:
                work.events = events
                for name, value in derived.items():
                    setattr(work, name, value)
            if isinstance(reply, _Failure):
                reply.error.add_note(f"raised in the step worker:\n{reply.traceback}")
                raise reply.error
            self.steps += 1
            stepped: Simulation = reply
            stepped.events = events + stepped.events
            excess = len(stepped.events) - stepped.max_events
            if len(stepped.events) > stepped.max_events * 1.25:     # as Simulation.log trims
                del stepped.events[:excess]
            return stepped

    def _stop_locked(self) -> None:
        process, connection = self._process, self._connection
        self._process = self._connection = None
        if connection is not None:
            try:
                connection.send(None)
            except (OSError, ValueError):
                pass
            connection.close()
        if process is not None:
            process.join(2.0)
            if process.is_alive():
                process.kill()
                process.join(2.0)
        self._channel.close(unlink_other=True)      # a child that died could not unlink its block

    def close(self) -> None:
        """Stop the child (idempotent).  A step still in progress is not waited for: the child is
        killed, and that step ends as StepWorkerDied."""
        if self._lock.acquire(timeout=CLOSE_WAIT):
            try:
                self._stop_locked()
            finally:
                self._lock.release()
            return
        process = self._process
        if process is not None:
            process.kill()
