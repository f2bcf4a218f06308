"""The shape the service's own ASGI middlewares share: HTTP requests are handled, anything else
(the live stream's websocket, lifespan) passes through untouched."""

from __future__ import annotations

from starlette.types import ASGIApp, Receive, Scope, Send


class HTTPMiddleware:
    """Pure ASGI middleware over HTTP requests only: subclasses implement :meth:`handle` (no
    ``BaseHTTPMiddleware``: it buffers the response and breaks context variables across it)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        await self.handle(scope, receive, send)

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        raise NotImplementedError
