"""How long the service took over each HTTP request, told to the client (``Server-Timing``).

A client's own clock includes its network, its scheduling and, for a load generator sharing the
machine, its own threads; the service's share of a request's latency is what it is accountable for.
:class:`ServerTiming` is the outermost ASGI layer: it starts its clock when the request reaches the
app and adds ``Server-Timing: app;dur=<ms>`` (W3C Server Timing) to the response's headers when they
are sent, so every middleware, the route, its worker thread and the service's lock are inside it
(a streamed body's later chunks are not).  It also sets the GIL switch interval the live service
runs with (:func:`tune_interpreter`).

Phases.  Code that serves a request may say where its time went with :func:`add_phase` (the service
does for a command: ``lock`` waiting for the simulation, ``apply`` applying it and publishing the new
snapshot, ``store`` waiting for its audit row to be committed); each phase is one more metric in the
same header, e.g. ``app;dur=9.61, lock;dur=3.02, apply;dur=1.20, store;dur=5.10``.  The phases are
gathered in a per-request dict held by a context variable, which the worker thread of a synchronous
route shares (its context is a copy that refers to the same dict).
"""

from __future__ import annotations

import sys
import time
from contextvars import ContextVar

from starlette.types import Message, Receive, Scope, Send

from .asgi import HTTPMiddleware

# s a thread holding the interpreter lock keeps it while another waits (CPython's default is 5 ms).
# The runner's step is numpy and Python between compiled kernels; a request needs the lock a dozen
# times (event loop, worker thread, back), so at 5 ms each a request waited up to ~0.1 s behind a
# step.  At 0.5 ms the p99 of GET /api/aircraft/{cs} at 10k aircraft under load fell 88 -> 14-24 ms
# with no measurable cost to the step (docs/benchmarks.md).
SWITCH_INTERVAL_S = 0.0005
TIMING_HEADER = b"server-timing"
_phases: ContextVar[dict[str, float] | None] = ContextVar("server_timing_phases", default=None)


def add_phase(name: str, seconds: float) -> None:
    """Add ``seconds`` to the phase ``name`` of the request being served (nothing outside one)."""
    phases = _phases.get()
    if phases is not None:
        phases[name] = phases.get(name, 0.0) + seconds


def tune_interpreter(switch_interval: float = SWITCH_INTERVAL_S) -> None:
    """Set the interpreter's thread switch interval for a serving process (process-wide)."""
    sys.setswitchinterval(switch_interval)


class ServerTiming(HTTPMiddleware):
    """ASGI middleware: ``Server-Timing: app;dur=<ms>`` on every HTTP response (see the module)."""

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        started = time.perf_counter()
        phases: dict[str, float] = {}
        token = _phases.set(phases)

        async def timed_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                elapsed_ms = 1e3 * (time.perf_counter() - started)
                headers = [(name, value) for name, value in message.get("headers", [])
                           if name.lower() != TIMING_HEADER]
                metrics = [f"app;dur={elapsed_ms:.2f}"]
                metrics += [f"{name};dur={1e3 * seconds:.2f}" for name, seconds in phases.items()]
                headers.append((TIMING_HEADER, ", ".join(metrics).encode("ascii")))
                message = {**message, "headers": headers}
            await send(message)

        try:
            await self.app(scope, receive, timed_send)
        finally:
            _phases.reset(token)


def server_phases_ms(header: str | None) -> dict[str, float]:
    """Every metric with a duration in a ``Server-Timing`` header value: name -> ms."""
    found: dict[str, float] = {}
    for metric in (header or "").split(","):
        name, *parameters = (part.strip() for part in metric.split(";"))
        for parameter in parameters:
            key, _, value = parameter.partition("=")
            if name and key.strip() == "dur":
                try:
                    found[name] = float(value.strip().strip('"'))
                except ValueError:
                    pass
    return found


def server_duration_ms(header: str | None) -> float | None:
    """The ``app`` duration (ms) of a ``Server-Timing`` header value, or None if it has none."""
    return server_phases_ms(header).get("app")
