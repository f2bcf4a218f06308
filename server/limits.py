"""Resource limits at the HTTP edge: the request body size.

Owns :class:`BodySizeLimit`, an ASGI middleware that refuses a request body larger than
``max_bytes`` with 413 and the project's error body, before any route parses it: by its declared
``Content-Length`` at once, and by counting what arrives for a chunked body (which is buffered up
to the limit and then handed on unchanged).  The other limits (uploads, aircraft per world, steps
per request) belong to the service and the scenario catalogue that enforce them.
"""

from __future__ import annotations

import json

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .asgi import HTTPMiddleware

DEFAULT_MAX_BODY = 16 * 1024 * 1024     # bytes: an inline scenario of 20k aircraft is about 4 MB of JSON


class BodySizeLimit(HTTPMiddleware):
    """413 for an HTTP request whose body exceeds ``max_bytes`` (declared or counted)."""

    def __init__(self, app: ASGIApp, max_bytes: int = DEFAULT_MAX_BODY):
        super().__init__(app)
        self.max_bytes = int(max_bytes)

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        declared = _content_length(scope)
        if declared is not None and declared > self.max_bytes:
            await self._refuse(send, f"{declared} bytes declared")
            return
        if declared is not None:                  # the server stops at Content-Length: nothing to count
            await self.app(scope, receive, send)
            return
        messages: list[Message] = []
        received = 0
        while True:
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":
                break
            received += len(message.get("body", b""))
            if received > self.max_bytes:
                await self._refuse(send, f"more than {self.max_bytes} bytes sent")
                return
            if not message.get("more_body", False):
                break

        async def replay() -> Message:
            return messages.pop(0) if messages else await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, send: Send, what: str) -> None:
        body = json.dumps({"detail": [{"field": "body", "message": f"request body too large ({what}; the limit is "
                                       f"{self.max_bytes} bytes, nfatc serve --max-body-mb)"}]}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


def _content_length(scope: Scope) -> int | None:
    for key, value in scope.get("headers", ()):
        if key == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None
