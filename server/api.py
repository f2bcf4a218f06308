"""The REST API and websocket stream under /api, plus the static operator console at /.

Owns HTTP only: routing, request/response models (from :mod:`server.models`), the mapping of
service errors to status codes, and the JSON shape of every error:
``{"detail": [{"field": "priority", "message": "..."}]}``.  Handlers call the one
:class:`~server.service.SimulationService`; they never touch the Simulation.

    404 unknown callsign / scenario      409 duplicate, overlap, name taken
    422 invalid value (names the field)  503 the runner did not take the command in time
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Body, Depends, FastAPI, Header, Query, Request, Response, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError, WebSocketRequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount

from nav_core.scenario import Scenario, ScenarioError

from .models import (ERRORS, AircraftPatch, AircraftPatchResult, AircraftState, EventsPage, FieldGrid, Health,
                     LoadRequest, ModeName, Removed, RunState, ScenarioInfo, SimulationPatch, SimulationState,
                     SpawnRequest, StatusName, StepRequest, ViewerInfo)
from .asgi import HTTPMiddleware
from .errors import validation_problems
from .limits import DEFAULT_MAX_BODY, BodySizeLimit
from .runs_api import runs_router
from .service import ConflictError, FieldError, NotFoundError, ServiceBusy, SimulationService, request_client
from .security import AccessPolicy, install_security
from .snapshot import Snapshot
from .stream_codec import BinaryStreamEncoder, detail_summary
from .timing import ServerTiming

logger = logging.getLogger("nfatc.api")
WEB_DIR = Path(__file__).resolve().parent.parent / "web"
STREAM_MAX_HZ = 10.0
STREAM_BINARY_ABOVE = 2000         # format=auto: JSON frames up to this many aircraft, binary above
StreamFormat = Literal["json", "binary", "auto"]
EVENT_SEQ_MAX = 2**53 - 1          # event numbers a client may name (exact in a JavaScript number)


# ---------------------------------------------------------------------------- error bodies
def _error(status: int, problems: list[dict[str, str]]) -> JSONResponse:
    return JSONResponse(status_code=status, content={"detail": problems})


HTTP_ERROR_FIELDS = {400: "body", 401: "authorization", 403: "origin", 404: "path", 405: "method", 413: "body",
                     415: "content-type"}


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(Exception)
    async def unexpected(request: Request, error: Exception) -> JSONResponse:
        """A bug, not a bad request: logged with its traceback, answered in the same JSON shape."""
        logger.error("%s %s failed", request.method, request.url.path, exc_info=error)
        return _error(500, [{"field": "server", "message": f"internal error ({type(error).__name__}); "
                             "the simulation is unchanged and the error is logged"}])

    @app.exception_handler(StarletteHTTPException)
    async def http_error(_: Request, error: StarletteHTTPException) -> JSONResponse:
        """Starlette's and FastAPI's own errors (a body that is not JSON at all, an unknown path, a
        wrong method) in the same {field, message} shape as every other error."""
        detail = error.detail
        if error.status_code == 400 and detail == "There was an error parsing the body":
            cause = error.__cause__ or error.__context__
            detail = "not a JSON document the server can read" + (f" ({cause})" if cause else "")
        problems = detail if isinstance(detail, list) else \
            [{"field": HTTP_ERROR_FIELDS.get(error.status_code, "request"), "message": str(detail)}]
        response = _error(error.status_code, problems)
        for key, value in (error.headers or {}).items():
            response.headers[key] = value
        return response

    @app.exception_handler(RequestValidationError)
    async def invalid_request(_: Request, error: RequestValidationError) -> JSONResponse:
        return _error(422, validation_problems(list(error.errors())))

    @app.exception_handler(WebSocketRequestValidationError)
    async def invalid_websocket_request(websocket: WebSocket, error: WebSocketRequestValidationError) -> None:
        """A bad query parameter of a websocket (``/api/stream?format=xml``): the handshake is denied
        with the same 422 JSON as a REST request, or, when the server cannot send a denial response,
        closed with 1008 (policy violation) and a reason naming the field (``format: ...``)."""
        problems = validation_problems(list(error.errors()))
        if "websocket.http.response" in websocket.scope.get("extensions", {}):
            await websocket.send_denial_response(_error(422, problems))
            return
        reason = "; ".join(f"{p['field']}: {p['message']}" for p in problems)
        await websocket.close(code=1008, reason=reason.encode("utf-8")[:120].decode("utf-8", errors="ignore"))

    @app.exception_handler(FieldError)
    async def invalid_value(_: Request, error: FieldError) -> JSONResponse:
        return _error(422, error.problems)

    @app.exception_handler(ScenarioError)
    async def invalid_scenario(_: Request, error: ScenarioError) -> JSONResponse:
        return _error(422, error.problems)

    @app.exception_handler(NotFoundError)
    async def not_found(_: Request, error: NotFoundError) -> JSONResponse:
        return _error(404, [{"field": error.field, "message": error.message}])

    @app.exception_handler(ConflictError)
    async def conflict(_: Request, error: ConflictError) -> JSONResponse:
        return _error(409, [{"field": error.field, "message": error.message}])

    @app.exception_handler(ServiceBusy)
    async def busy(_: Request, error: ServiceBusy) -> JSONResponse:
        return _error(503, [{"field": "simulation", "message": str(error)}])


def json_safe(value: Any) -> Any:
    """Plain JSON values: NaN/inf -> None, numpy scalars -> Python, recursively."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return str(value)


# ---------------------------------------------------------------------------- stream
class StreamEncoder:
    """The compact JSON websocket frame of a snapshot, encoded once per snapshot version (the binary
    frame is :class:`server.stream_codec.BinaryStreamEncoder`)."""

    def __init__(self) -> None:
        self._version = -1
        self._text = ""

    def encode(self, snapshot: Snapshot) -> str:
        if snapshot.version != self._version:
            self._text = json.dumps({
                "type": "snapshot", "version": snapshot.version, "step": snapshot.step,
                "time": round(snapshot.time, 3), "running": snapshot.running, "scenario": snapshot.scenario,
                "callsign": snapshot.callsign.tolist(),
                "x": snapshot.position[:, 0].round(4).tolist(), "y": snapshot.position[:, 1].round(4).tolist(),
                "heading": snapshot.heading.round(1).tolist(), "speed": snapshot.speed.round(1).tolist(),
                "priority": snapshot.priority.tolist(), "mode": snapshot.mode.tolist(),
                "status": snapshot.status.tolist(), "in_los": snapshot.in_los.tolist(),
                "unable": snapshot.unable.tolist(),
            }, allow_nan=False)
            self._version = snapshot.version
        return self._text


# ---------------------------------------------------------------------------- routes
SOURCE_HEADER = "X-NFATC-Source"
CLIENT_SOURCES = ("api", "console")     # the sources a client may name; anything else is "api"


def command_source(source: Annotated[str | None, Header(
        alias=SOURCE_HEADER, description="who sends the command, for the event log and the audit trail: "
        "'console' (the operator console) or 'api' (the default; any other value counts as 'api')")] = None) -> str:
    """The ``source=`` a command is recorded with (events, audit trail)."""
    return source if source in CLIENT_SOURCES else "api"


Source = Annotated[str, Depends(command_source)]


def _simulation_router(service: SimulationService) -> APIRouter:
    router = APIRouter(tags=["simulation"], responses=ERRORS)

    @router.get("/health", response_model=Health)
    async def health() -> dict[str, Any]:
        """Liveness: "ok", or "degraded" naming what is wrong (the process still answers)."""
        return json_safe(service.health())

    router.add_api_route("/health", health, methods=["HEAD"], include_in_schema=False)

    @router.get("/simulation", response_model=SimulationState)
    async def simulation() -> dict[str, Any]:
        return json_safe(service.status())

    @router.patch("/simulation", response_model=SimulationState)
    def patch_simulation(body: SimulationPatch, source: Source) -> dict[str, Any]:
        """Change speed ("max" = as fast as possible), dt and controller gains (partial)."""
        controller = body.controller.model_dump(exclude_none=True) if body.controller else None
        if body.dt is not None or controller:
            service.configure(dt=body.dt, controller=controller, source=source)
        if body.speed is not None:
            service.set_speed(body.speed, source=source)
        return json_safe(service.status())

    @router.post("/simulation/load", response_model=RunState)
    def load(body: LoadRequest, source: Source) -> dict[str, Any]:
        """Load a scenario by name ({"scenario": name}) or inline ({"inline": {...}})."""
        if (body.scenario is None) == (body.inline is None):
            raise FieldError("scenario", "give exactly one of scenario (a name) or inline (a scenario)")
        if body.scenario is not None:
            return service.load(body.scenario, paused=body.paused, source=source)
        try:
            return service.load(body.inline, paused=body.paused, source=source)
        except ScenarioError as error:
            raise FieldError(problems=[{"field": f"inline.{p['field']}", "message": p["message"]}
                                       for p in error.problems]) from None

    @router.post("/simulation/start", response_model=RunState)
    def start(source: Source) -> dict[str, Any]:
        return service.play(source=source)

    @router.post("/simulation/pause", response_model=RunState)
    def pause(source: Source) -> dict[str, Any]:
        return service.pause(source=source)

    @router.post("/simulation/reset", response_model=RunState)
    def reset(source: Source) -> dict[str, Any]:
        return service.reset(source=source)

    @router.post("/simulation/step", response_model=RunState)
    def step(source: Source, body: Annotated[StepRequest | None, Body()] = None) -> dict[str, Any]:
        """Advance count steps now (1..10000); the response says how many were done."""
        return service.step((body or StepRequest()).count, source=source)

    @router.get("/events", response_model=EventsPage)
    async def events(since: Annotated[int, Query(ge=0, le=EVENT_SEQ_MAX)] = 0,
                     type: Annotated[str | None, Query(max_length=256, description=(
                         "one event type or several, comma-separated"))] = None,
                     limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                     before: Annotated[int | None, Query(ge=1, le=EVENT_SEQ_MAX, description=(
                         "instead of since: the newest `limit` events with seq < before (paging "
                         "backwards: 'load older')"))] = None) -> dict[str, Any]:
        """Events after ``since`` (oldest first): loss_of_separation, arrival, exit, priority_change,
        spawn, removed, left_sector, limit_binding, error, scenario_loaded, reset, ... ; ask again
        with ``since=next_since``.  With ``before``: the newest ``limit`` events before that seq,
        oldest first (``next_since`` is then the largest seq returned).  Live clients can get every
        event pushed instead: ``/api/stream?events=true``."""
        page, next_since = service.events_page(since, type, limit, before=before)
        return {"events": json_safe(page), "next_since": next_since}

    return router


def _scenario_router(service: SimulationService) -> APIRouter:
    router = APIRouter(prefix="/scenarios", tags=["scenarios"], responses=ERRORS)

    @router.get("", response_model=list[ScenarioInfo])
    def list_scenarios() -> list[dict[str, str]]:
        return service.scenario_catalog()

    @router.get("/{name}")
    def get_scenario(name: str) -> dict[str, Any]:
        return json_safe(service.get_scenario(name).model_dump(mode="json", exclude_none=True))

    @router.post("", response_model=ScenarioInfo, status_code=201)
    def add_scenario(body: Annotated[dict[str, Any], Body(description="a scenario, as in scenarios/*.yaml")]) \
            -> dict[str, str]:
        return service.add_scenario(body)

    return router


def _aircraft_router(service: SimulationService) -> APIRouter:
    router = APIRouter(prefix="/aircraft", tags=["aircraft"], responses=ERRORS)

    @router.get("", response_model=list[AircraftState])
    def list_aircraft(response: Response, priority: Annotated[int | None, Query(ge=0, le=1000)] = None,
                      mode: ModeName | None = None, status: StatusName | None = None,
                      offset: Annotated[int, Query(ge=0, le=10_000_000, description="first matching aircraft to return")] = 0,
                      limit: Annotated[int | None, Query(ge=1, le=100_000, description="page size (all when absent)")] = None
                      ) -> list[dict[str, Any]]:
        """The aircraft matching the filters, in a stable order; with offset/limit one page of them.
        ``X-Total-Count`` says how many matched in all."""
        page, total = service.aircraft_list(priority=priority, mode=mode, status=status, offset=offset, limit=limit)
        response.headers["X-Total-Count"] = str(total)
        return page

    @router.post("", response_model=AircraftState, status_code=201)
    def spawn(body: SpawnRequest, source: Source) -> dict[str, Any]:
        return service.spawn_aircraft(body, source=source)

    @router.get("/{callsign}", response_model=AircraftState)
    async def detail(callsign: str) -> dict[str, Any]:
        return service.aircraft_detail(callsign)

    @router.patch("/{callsign}", response_model=AircraftPatchResult)
    def patch(callsign: str, body: AircraftPatch, source: Source) -> dict[str, Any]:
        target = None if body.target is None else (body.target.x, body.target.y)
        return service.patch_aircraft(callsign, priority=body.priority, mode=body.mode, target=target,
                                      speed=body.speed, source=source)

    @router.delete("/{callsign}", response_model=Removed)
    def remove(callsign: str, source: Source) -> dict[str, Any]:
        return service.remove_aircraft(callsign, source=source)

    @router.get("/{callsign}/field", response_model=FieldGrid)
    def field(callsign: str, size: Annotated[int, Query(ge=8, le=256)] = 64) -> dict[str, Any]:
        """Phi of this aircraft over a size x size grid of the sector (heat map)."""
        return service.field(callsign, size)

    return router


def _stream_route(app: FastAPI, service: SimulationService) -> None:
    """``/api/stream``: snapshot frames and, on request, the detail the console's table shows and
    the event log as it grows (see the route's docstring for the frames)."""
    encoder = StreamEncoder()
    binary = BinaryStreamEncoder()
    detailed: dict[str, Any] = {"version": -1, "text": ""}
    event_frame_max = 1000        # events per frame; a full frame is followed at once by the next
    event_lag_max = 20_000        # events a client may fall behind before it skips ahead (and is told)
    event_backlog = 200           # events of the current run a new client gets first
    run_markers = "scenario_loaded,reset,resumed"

    def encode_detailed(snapshot: Snapshot) -> str:
        """The snapshot frame plus Phi, time left, the LoS/arrival metrics, the counts and whether the
        run is complete: everything the console shows of one instant, from that one snapshot."""
        if snapshot.version != detailed["version"]:
            extra = json.dumps({
                "phi": json_safe(snapshot.phi.round(4).tolist()),
                "time_left": json_safe(snapshot.time_left.round(1).tolist()),
                **detail_summary(snapshot),
            }, allow_nan=False)
            detailed.update(version=snapshot.version, text=encoder.encode(snapshot)[:-1] + ", " + extra[1:])
        return detailed["text"]

    def newest_seq() -> int:
        page, _ = service.events_page(limit=1, before=EVENT_SEQ_MAX)
        return int(page[-1]["seq"]) if page else 0

    def backlog() -> dict[str, Any]:
        """The first events frame of a new client: the present, i.e. the newest events of the run
        loaded now (from its scenario_loaded / reset / resumed marker on)."""
        marker, _ = service.events_page(type=run_markers, limit=1, before=EVENT_SEQ_MAX)
        first = int(marker[-1]["seq"]) if marker else 0
        recent, _ = service.events_page(limit=event_backlog, before=EVENT_SEQ_MAX)
        page = [event for event in recent if event["seq"] >= first]
        return {"type": "events", "events": page, "next_since": int(recent[-1]["seq"]) if recent else 0,
                "backlog": True, "run_start": first or None,
                "older": bool(page) and int(page[0]["seq"]) > first}

    @app.websocket("/api/stream")
    async def stream(websocket: WebSocket, hz: float = STREAM_MAX_HZ, detail: bool = False,
                     events: bool = False, since: int | None = None,
                     format: Annotated[StreamFormat, Query(description=(
                         "snapshot frames as JSON text, as binary messages, or auto (the default): JSON up "
                         f"to {STREAM_BINARY_ABOVE} aircraft, binary above"))] = "auto") -> None:
        """Compact snapshots of all aircraft, at most ``hz`` (<= 10) per second, only when changed.

        A snapshot frame is ``{"type": "snapshot", "version", "step", "time", "running",
        "scenario", "callsign": [...], "x", "y", "heading", "speed", "priority", "mode",
        "status", "in_los", "unable"}`` (one list entry per aircraft, the same order in every list).
        ``format``: ``json`` (every snapshot frame is that JSON text), ``binary`` (every snapshot
        frame is one binary message: a 12-byte prefix ``NFAT``, format version, header length; a
        JSON header with the scalars, the code tables of mode and status and the column layout;
        then little-endian float32/int16/uint8 columns, 4-byte aligned; the callsigns only when
        they differ from the last list this connection got, named by ``callsigns_id``; the full
        layout and a reference decoder are in ``server/stream_codec.py``), or ``auto`` (the
        default): JSON while the sector holds at most 2000 aircraft (``STREAM_BINARY_ABOVE``),
        binary above, decided per frame, so an auto client must read both.  Any other value is
        refused (422 naming ``format``, or a close with 1008 ``format: ...``).  Event frames are
        always JSON text.
        ``detail=true``: each snapshot frame also has ``phi``, ``time_left``, ``counts``, ``metrics``
        (LoS, minimum clearance, arrivals) and ``complete`` of the same instant (binary: phi and
        time_left as float32 columns, NaN for null; the rest in the header).
        ``events=true``: also ``{"type": "events", "events": [...], "next_since": n}`` frames with
        every new event (oldest first, up to 1000 a frame, as fast as they come), starting with the
        newest 200 of the current run (``"backlog": true``, ``"older"``: there are more, see
        ``GET /api/events?before=``), or from ``since`` when given.  A client more than 20000
        events behind skips ahead: the frame says ``"skipped": k``."""
        period = 1.0 / min(max(hz, 0.1), STREAM_MAX_HZ) if math.isfinite(hz) else 1.0 / STREAM_MAX_HZ
        await websocket.accept()
        closed = asyncio.Event()

        async def watch() -> None:
            try:
                while (await websocket.receive())["type"] != "websocket.disconnect":
                    pass
            except Exception:
                pass
            finally:
                closed.set()

        def send_events(frame: dict[str, Any]) -> Any:
            frame["events"] = json_safe(frame["events"])
            return websocket.send_text(json.dumps(frame, allow_nan=False))

        def send_snapshot(snapshot: Snapshot) -> Any:
            nonlocal names_sent
            if format == "binary" or (format == "auto" and snapshot.size > STREAM_BINARY_ABOVE):
                message, names_sent = binary.encode(snapshot, detail=detail, known_callsigns=names_sent)
                return websocket.send_bytes(message)
            return websocket.send_text(encode_detailed(snapshot) if detail else encoder.encode(snapshot))

        watcher = asyncio.create_task(watch())
        sent = -1
        names_sent: str | None = None      # callsigns_id of the last callsign list this connection got
        cursor: int | None = None
        try:
            if events:
                if since is None or since < 0:
                    first = backlog()
                    cursor = int(first["next_since"])
                    await send_events(first)
                else:
                    cursor = int(since)
            while not closed.is_set():
                snapshot = service.snapshot()
                if snapshot.version != sent:
                    await send_snapshot(snapshot)
                    sent = snapshot.version
                behind = False
                if cursor is not None:
                    skipped, newest = 0, newest_seq()
                    if newest - cursor > event_lag_max:
                        skipped, cursor = newest - event_frame_max - cursor, newest - event_frame_max
                    page, next_since = service.events_page(cursor, None, event_frame_max)
                    if page or skipped:
                        frame: dict[str, Any] = {"type": "events", "events": page, "next_since": next_since}
                        if skipped:
                            frame["skipped"] = skipped
                        await send_events(frame)
                    behind = len(page) >= event_frame_max
                    cursor = next_since
                if behind:
                    await asyncio.sleep(0)
                    continue
                try:
                    await asyncio.wait_for(closed.wait(), timeout=period)
                except asyncio.TimeoutError:
                    pass
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass
        finally:
            watcher.cancel()


class ClientIdentity(HTTPMiddleware):
    """ASGI middleware: the address of the client sending a request, for the service's audit trail
    (``request_client``; the routes' worker threads see it through the copied context)."""

    async def handle(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        client = scope.get("client")
        token = request_client.set(f"{client[0]}:{client[1]}" if client else None)
        try:
            await self.app(scope, receive, send)
        finally:
            request_client.reset(token)


def _document_scenario_bodies(app: FastAPI) -> None:
    """State the Scenario schema where a scenario is sent (POST /api/scenarios, the ``inline`` of a
    load).  Those bodies are taken as plain JSON and validated by the service on a worker thread (a
    20k-aircraft scenario must not hold the event loop), so FastAPI would otherwise document them as
    free-form objects and clients could not know the rules."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = build()
        scenario = Scenario.model_json_schema(ref_template="#/components/schemas/{model}")
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        components.update(scenario.pop("$defs", {}))
        components["Scenario"] = scenario
        reference = {"$ref": "#/components/schemas/Scenario"}
        body = schema["paths"]["/api/scenarios"]["post"]["requestBody"]["content"]["application/json"]
        body["schema"] = {**reference, "description": "a scenario, as in scenarios/*.yaml"}
        components["LoadRequest"]["properties"]["inline"] = {**reference, "description": "a scenario body"}
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _api_fallback(app: FastAPI) -> None:
    """Requests under /api that no route takes: 405 with the path's real Allow header when the path
    exists with other methods, else 404; never handed to the static console mount."""
    methods = ["GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS", "TRACE"]

    @app.api_route("/api/{rest:path}", methods=methods, include_in_schema=False)
    async def unmatched(request: Request, rest: str) -> JSONResponse:
        allowed: set[str] = set()
        routes = [route for route in app.router.routes if route is not unmatched_route and not isinstance(route, Mount)]
        for method in methods:
            scope = {"type": "http", "path": request.url.path, "method": method, "root_path": "", "headers": []}
            if any(route.matches(scope)[0] == Match.FULL for route in routes):
                allowed.add(method)
        if allowed:
            allow = ", ".join(sorted(allowed))
            return JSONResponse(status_code=405, headers={"Allow": allow}, content={"detail": [
                {"field": "method", "message": f"{request.method} is not allowed on {request.url.path} (allowed: {allow})"}]})
        return _error(404, [{"field": "path", "message": f"no API endpoint {request.url.path}"}])

    unmatched_route = app.router.routes[-1]


def create_app(service: SimulationService, viewer_port: int | None = None,
               policy: AccessPolicy | None = None, max_body: int = DEFAULT_MAX_BODY) -> FastAPI:
    """The FastAPI app around one service.  ``app.state.viewer_port`` may be set later.

    ``policy`` is enforced by :func:`server.security.install_security` (token, CSRF, Origin, Host);
    without one (tests, embedding) the app has no access control -- ``nfatc serve`` always gives one."""
    # FastAPIOffline: /docs and /redoc with Swagger UI and ReDoc served from the package (no CDN)
    app = FastAPIOffline(title="NF-ATC", version="0.1.0",
                         description="Live air-traffic-control simulation with decentralised, prioritised "
                                     "navigation functions.  Display units are the scenario's.")
    app.state.service = service
    app.state.viewer_port = viewer_port
    install_error_handlers(app)
    app.add_middleware(ClientIdentity)
    app.add_middleware(BodySizeLimit, max_bytes=max_body)

    api = APIRouter(prefix="/api")
    api.include_router(_simulation_router(service))
    api.include_router(_scenario_router(service))
    api.include_router(_aircraft_router(service))
    api.include_router(runs_router(lambda: service.store))

    @api.get("/viewer", response_model=ViewerInfo, tags=["viewer"])
    async def viewer(request: Request) -> dict[str, Any]:
        """The port of the 3D viewer (viser) on this host, or null if it is not running."""
        return {"port": request.app.state.viewer_port}

    app.include_router(api)
    _stream_route(app, service)
    _api_fallback(app)
    _document_scenario_bodies(app)
    if policy is not None:
        install_security(app, policy, console_index=WEB_DIR / "index.html")
    app.add_middleware(ServerTiming)          # outermost: every layer and the route inside its clock
    if WEB_DIR.is_dir():
        app.mount("/", StaticFiles(directory=WEB_DIR, html=True), name="console")
    return app
