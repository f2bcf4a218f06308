"""The console <-> 3D viewer link: the REST endpoints a console tab uses to talk to its embedded viewer.

Owns :func:`viewer_link_router` (an APIRouter factory) and :func:`install_viewer_link` (which puts
that router into an app ahead of the app's ``/api`` fallback route).  The link itself lives in the
viewer (:meth:`server.viewer.ViserViewer.link_state` / ``link_select``); this module is HTTP only.

A console tab picks a random link id and embeds the viewer with its websocket on
``/nfatc-link/<link id>`` (``web/viewer_link.js``), so the viewer knows which of its tabs belongs to
which console tab, robustly across several consoles and plain viewer tabs:

    GET  /api/viewer/links/{link}?after=<seq>&wait=<s>   the linked viewer tab's selection
         -> {"link", "connected", "selected", "seq", "origin"}; with ``after``, waits up to ``wait``
         seconds (<= 25; <= 1 while no viewer tab is on the link) for ``seq`` to move past it (a long
         poll: a click in the viewer reaches the console at once).  ``connected`` is false until that
         viewer tab is open.
    POST /api/viewer/links/{link}/select  {"callsign": "A5" | null, "centre": true}
         -> the same state, after selecting (and centring) that aircraft in the linked viewer tab;
         404 ``link`` when no viewer tab is linked (yet), 404 ``callsign`` when it is not in the
         sector, 422 for a bad body or link id.

The POST goes through the app's access control like every other mutation (the operator token when
one is required, JSON only, allowed origins); reads never need the token.  Errors have the
project's shape ``{"detail": [{"field": ..., "message": ...}]}`` whichever app includes the router.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any, Callable, Literal

from fastapi import APIRouter, Body, FastAPI, Path, Query
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.routing import Mount

from .errors import NotFoundError
from .models import ERRORS

LINK_PATTERN = r"^[A-Za-z0-9_-]{16,64}$"
MAX_WAIT_S = 25.0
UNLINKED_WAIT_S = 1.0
POLL_S = 0.05

LinkId = Annotated[str, Path(pattern=LINK_PATTERN, description="the console tab's link id (16-64 of A-Z a-z 0-9 _ -)")]


class LinkState(BaseModel):
    link: str
    connected: bool = Field(description="a viewer tab is open on this link")
    selected: str | None = Field(description="the callsign selected in that viewer tab, or null")
    seq: int = Field(description="moves on with every change of that selection")
    origin: Literal["none", "viewer", "console", "api", "load"] = Field(
        description="who made the last change: a click / the panel in the viewer, the console, a "
                    "programmatic call, a scenario load that removed the aircraft")


class LinkSelect(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    callsign: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(
        description="the aircraft to select, or null to clear the selection")
    centre: bool = Field(default=True, description="also move that viewer tab's camera onto it")


def _problem(status: int, field: str, message: str) -> JSONResponse:
    return JSONResponse(status_code=status, content={"detail": [{"field": field, "message": message}]})


def viewer_link_router(viewer: Any | Callable[[], Any] | None) -> APIRouter:
    """The link endpoints over a viewer (a :class:`~server.viewer.ViserViewer`, a callable returning
    one or None, or None when the service runs without a viewer)."""
    router = APIRouter(prefix="/api/viewer/links", tags=["viewer"], responses=ERRORS)

    def current() -> Any | None:
        return viewer() if callable(viewer) and not hasattr(viewer, "link_state") else viewer

    def state_of(link: str) -> dict[str, Any]:
        found = current()
        if found is None:
            return {"link": link, "connected": False, "selected": None, "seq": 0, "origin": "none"}
        return found.link_state(link)

    @router.get("/{link}", response_model=LinkState)
    async def link_state(link: LinkId,
                         after: Annotated[int | None, Query(ge=0, description="wait for seq > after")] = None,
                         wait: Annotated[float, Query(ge=0, le=MAX_WAIT_S)] = 20.0) -> dict[str, Any]:
        """The linked viewer tab's selection (a long poll with ``after``)."""
        state = state_of(link)
        if after is None:
            return state
        loop = asyncio.get_running_loop()
        # a link no viewer tab is on yet waits at most a second (the console asks again)
        deadline = loop.time() + (wait if state["connected"] else min(wait, UNLINKED_WAIT_S))
        connected = state["connected"]
        while state["seq"] <= after and state["connected"] == connected and loop.time() < deadline:
            await asyncio.sleep(POLL_S)
            state = state_of(link)
        return state

    @router.post("/{link}/select", response_model=LinkState,
                 responses={404: {"description": "no viewer tab on this link, or the callsign is not in the sector"}})
    def link_select(link: LinkId, body: Annotated[LinkSelect, Body()]) -> Any:
        """Select (and centre) an aircraft in the viewer tab linked to this console tab."""
        found = current()
        if found is None:
            return _problem(404, "link", "no 3D viewer is running")
        try:
            return found.link_select(link, body.callsign, centre=body.centre)
        except NotFoundError as error:
            return _problem(404, error.field, error.message)

    return router


def install_viewer_link(app: FastAPI, viewer: Any | Callable[[], Any] | None) -> None:
    """Add the link endpoints to ``app`` (made by :func:`server.api.create_app`) ahead of its
    ``/api/{rest:path}`` fallback and its static mount, which would otherwise take their paths."""
    routes = app.router.routes
    before = len(routes)
    app.include_router(viewer_link_router(viewer))
    added = routes[before:]
    del routes[before:]
    at = next((k for k, route in enumerate(routes)
               if getattr(route, "path", None) == "/api/{rest:path}" or isinstance(route, Mount)), len(routes))
    routes[at:at] = added
    app.openapi_schema = None
