"""How long the service took over each HTTP request, told to the client (``Server-Timing``).

A client's own clock includes its network, its scheduling and, for a load generator sharing the
machine, its own threads; the service's share of a request's latency is what it is accountable for.
:class:`ServerTiming` is the outermost ASGI layer: it starts its clock when the request reaches the
app and adds ``Server-Timing: app;dur=<ms>`` (W3C Server Timing) to the response's headers when they
are sent, so every middleware, the route, its worker thread and the service's lock are inside it
(a streamed body's later chunks are not).  It also sets the GIL switch interval the live service
runs with (:func:`tune_interpreter`).
"""

from __future__ import annotations

import sys
import time

from starlette.types import Message, Receive, Scope, Send

from .asgi import HTTPMiddleware

# s a thread holding the interpreter lock keeps it while another waits (CPython's default is 5 ms).
# The runner's step is numpy and Python between compiled kernels; a request needs the lock a dozen
# times (event loop, worker thread, back), so at 5 ms each a request waited up to ~0.1 s behind a
# step.  At 0.5 ms the p99 of GET /api/aircraft/{cs} at 10k aircraft under load fell 88 -> 14-24 ms
# with no measurable cost to the step (docs/benchmarks.md).
SWITCH_INTERVAL_S = 0.0005
TIMING_HEADER = b"server-timing"


def tune_interpreter(switch_interval: float = SWITCH_INTERVAL_S) -> None:
    """Set the interpreter's thread switch interval for a serving process (process-wide)."""
    sys.setswitchinterval(switch_interval)


class ServerTiming(HTTPMiddleware):
    """ASGI middleware: ``Server-Timing: app;dur=<ms>`` on every HTTP response (see the module)."""

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        started = time.perf_counter()

        async def timed_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                elapsed_ms = 1e3 * (time.perf_counter() - started)
                headers = [(name, value) for name, value in message.get("headers", [])
                           if name.lower() != TIMING_HEADER]
                headers.append((TIMING_HEADER, f"app;dur={elapsed_ms:.2f}".encode("ascii")))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, timed_send)


def server_duration_ms(header: str | None) -> float | None:
    """The ``app`` duration (ms) of a ``Server-Timing`` header value, or None if it has none."""
    if not header:
        return None
    for metric in header.split(","):
        name, *parameters = (part.strip() for part in metric.split(";"))
        if name != "app":
            continue
        for parameter in parameters:
            key, _, value = parameter.partition("=")
            if key.strip() == "dur":
                try:
                    return float(value.strip().strip('"'))
                except ValueError:
                    return None
    return None
