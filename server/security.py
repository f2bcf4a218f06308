"""Access control of the service: who may change the simulation, from which page, through which Host.

Owns :class:`AccessPolicy` (the operator token, whether it is required, the browser origins allowed
to send commands, the trusted ``Host`` names), the policy's defaults for a bind address
(:func:`build_policy`), :func:`install_security` (the ASGI middleware that enforces a policy on every
HTTP request and websocket, and the console page that hands the token to a loopback operator),
:func:`token_matches` (the one constant-time token comparison, also used by the 3D viewer) and
:func:`mutating_routes` (every route the guard must cover, enumerated for tests).

The layers, outermost first (every refusal is the project's JSON error body
``{"detail": [{"field": ..., "message": ...}]}``):

1. Host (Starlette's ``TrustedHostMiddleware``): a ``Host`` header not in ``trusted_hosts`` gets
   400, field ``host`` -- this defeats DNS rebinding.
2. Origin: a request that carries an ``Origin`` which is neither allowed nor the page's own origin
   (the trusted ``Host`` it was sent to) is refused with 403, field ``origin``, when it is a
   mutation, a CORS preflight or a websocket.  Reads from foreign pages pass but get no CORS headers.
3. CORS (Starlette's ``CORSMiddleware``): only ``allowed_origins`` get CORS headers.
4. Token and CSRF: a mutating request (any method but GET/HEAD/OPTIONS) needs
   ``Authorization: Bearer <token>`` or ``X-NFATC-Token: <token>`` when the token is required
   (else 401, field ``authorization``); a presented but wrong token is always 401.  Without the
   token header a mutation must be JSON (``application/json`` or ``+json``) or have no body at all,
   so a cross-site form post is refused with 415, field ``content-type``.  Only POST, PUT, PATCH and
   DELETE count as mutations; another method gets the app's 405.  A websocket needs the token (``?token=`` or
   the header) when it is required, else its handshake is refused (403, field ``token``).

Reads (GET/HEAD) never need the token: read-only clients see everything.
"""

from __future__ import annotations

import hmac
import html
import ipaddress
import logging
import re
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

from fastapi.routing import iter_route_contexts
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from starlette.datastructures import Headers
from starlette.middleware.cors import CORSMiddleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse
from starlette.routing import BaseRoute, Mount, Route, WebSocketRoute
from starlette.types import ASGIApp, Message, Receive, Scope, Send

LOOPBACK_HOSTS: tuple[str, ...] = ("localhost", "127.0.0.1", "::1")
WILDCARD_HOSTS: tuple[str, ...] = ("0.0.0.0", "::", "")
SAFE_METHODS: frozenset[str] = frozenset({"GET", "HEAD", "OPTIONS"})
# the methods that change something; any other method no route takes gets its 405 from the app
MUTATING_METHODS: frozenset[str] = frozenset({"POST", "PUT", "PATCH", "DELETE"})
TOKEN_HEADER = "x-nfatc-token"
TOKEN_QUERY = "token"
MIN_TOKEN_LENGTH = 16
CORS_METHODS: tuple[str, ...] = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")
CORS_HEADERS: tuple[str, ...] = ("authorization", "content-type", TOKEN_HEADER)
_HOST_PASSED = "nfatc.trusted_host"       # scope key: the request got past the Host check


# ---------------------------------------------------------------------------- the policy
class AccessPolicy(BaseModel):
    """Who may change the simulation (see the module docstring for how it is enforced)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    token: str | None = Field(default=None, repr=False)
    require_token: bool = False
    allowed_origins: list[str] = Field(default_factory=list)
    trusted_hosts: list[str] = Field(default_factory=lambda: list(LOOPBACK_HOSTS))
    console_reveals_token: bool = False
    """The console page rendered by the server carries the token (only for a loopback server)."""

    @field_validator("token")
    @classmethod
    def _token_is_usable(cls, token: str | None) -> str | None:
        if token is not None:
            check_token(token)
        return token

    @field_validator("allowed_origins")
    @classmethod
    def _origins_are_origins(cls, origins: list[str]) -> list[str]:
        return [normalise_origin(origin) for origin in origins]

    @field_validator("trusted_hosts")
    @classmethod
    def _hosts_are_names(cls, hosts: list[str]) -> list[str]:
        out: list[str] = []
        for host in hosts:
            name = host.strip().lower().removeprefix("[").removesuffix("]")
            if not name or name == "*" or any(c.isspace() or c in "/@" for c in name) or "*" in name[1:] \
                    or (name.startswith("*") and not name.startswith("*.")):
                raise ValueError(f"trusted host {host!r} is not a host name, an IP address or '*.domain'")
            out.append(name)
        return out

    @model_validator(mode="after")
    def _required_token_is_set(self) -> "AccessPolicy":
        if self.require_token and self.token is None:
            raise ValueError("require_token needs a token")
        return self

    def origin_allowed(self, origin: str, own_origin: str | None) -> bool:
        """An Origin may command: it is allowed, or it is the origin of this very server (same origin)."""
        origin = origin.strip().lower().rstrip("/")
        return origin in self.allowed_origins or (own_origin is not None and origin == own_origin)


def check_token(token: str) -> str:
    """The token, or ValueError when it is too short or not printable ASCII without spaces."""
    if len(token) < MIN_TOKEN_LENGTH:
        raise ValueError(f"the access token must have at least {MIN_TOKEN_LENGTH} characters")
    if not all("!" <= c <= "~" for c in token):
        raise ValueError("the access token must be printable ASCII without spaces")
    return token


def normalise_origin(origin: str) -> str:
    """``scheme://host[:port]`` in lower case, or ValueError (no path, no wildcard)."""
    text = origin.strip().lower().rstrip("/")
    scheme, sep, rest = text.partition("://")
    if not sep or scheme not in ("http", "https") or not rest or any(c in rest for c in "/?#*@ "):
        raise ValueError(f"allowed origin {origin!r} must look like http://host:port (no path, no wildcard)")
    return text


def token_matches(presented: str | None, expected: str | None) -> bool:
    """Constant-time comparison of a presented token with the configured one (False if either is None)."""
    if presented is None or expected is None:
        return False
    return hmac.compare_digest(presented.encode("utf-8"), expected.encode("utf-8"))


def is_loopback(host: str) -> bool:
    """Whether a bind address or host name only reaches this machine."""
    name = host.strip().lower().removeprefix("[").removesuffix("]")
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def origins_of(host: str, port: int | None) -> list[str]:
    """The ``http://host:port`` origins a browser uses for a server bound to ``host``: the loopback
    forms for a loopback or wildcard bind, the host itself otherwise."""
    if not port:
        return []
    name = host.strip().lower()
    names = list(LOOPBACK_HOSTS) if is_loopback(name) or name in WILDCARD_HOSTS else [name]
    if is_loopback(name) and name not in names:
        names.append(name)
    return [f"http://{_url_host(n)}:{port}" for n in names]


def build_policy(*, host: str, port: int, viewer_host: str | None = None, viewer_port: int | None = None,
                 token: str | None = None, require_token: bool = False, trusted_hosts: Iterable[str] = (),
                 allowed_origins: Iterable[str] = ()) -> AccessPolicy:
    """The policy for a server bound to ``host:port`` (and a viewer on ``viewer_host:viewer_port``).

    Trusted hosts: localhost, 127.0.0.1, ::1, the bound host(s) (not a wildcard) and ``trusted_hosts``.
    Allowed origins: the server's and the viewer's own ``http://host:port`` forms and ``allowed_origins``.
    The console page carries the token only when the API is bound to loopback."""
    viewer_host = host if viewer_host is None else viewer_host
    hosts = list(LOOPBACK_HOSTS)
    for name in (host, viewer_host, *trusted_hosts):
        name = name.strip().lower().removeprefix("[").removesuffix("]")
        if name not in WILDCARD_HOSTS and name not in hosts:
            hosts.append(name)
    origins: list[str] = []
    for origin in (*origins_of(host, port), *origins_of(viewer_host, viewer_port), *allowed_origins):
        origin = normalise_origin(origin)
        if origin not in origins:
            origins.append(origin)
    return AccessPolicy(token=token, require_token=require_token, allowed_origins=origins, trusted_hosts=hosts,
                        console_reveals_token=token is not None and is_loopback(host))


# ---------------------------------------------------------------------------- refusals
def _refusal(status: int, field: str, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(status_code=status, content={"detail": [{"field": field, "message": message}]},
                        headers=headers)


async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, field: str, message: str,
                  headers: dict[str, str] | None = None) -> None:
    """Answer with the JSON error; a websocket handshake is denied with it (or closed with 1008, policy
    violation, when the server cannot send a denial response)."""
    if scope["type"] == "websocket" and "websocket.http.response" not in scope.get("extensions", {}):
        await send({"type": "websocket.close", "code": 1008, "reason": f"{field}: {message}"[:120]})
        return
    await _refusal(status, field, message, headers)(scope, receive, send)


def _own_origin(scope: Scope, headers: Headers) -> str | None:
    """The origin of a page served by this server through the Host this request was sent to."""
    host = headers.get("host")
    if not host:
        return None
    scheme = {"ws": "http", "wss": "https"}.get(scope.get("scheme", "http"), scope.get("scheme", "http"))
    return f"{scheme}://{host.strip().lower()}"


def presented_token(headers: Headers) -> str | None:
    """The token a request carries: ``X-NFATC-Token`` or ``Authorization: Bearer`` (None: neither)."""
    token = headers.get(TOKEN_HEADER)
    if token is not None:
        return token.strip()
    scheme, _, credentials = headers.get("authorization", "").strip().partition(" ")
    if scheme.lower() == "bearer" and credentials.strip():
        return credentials.strip()
    return None


def _bodiless(headers: Headers) -> bool:
    """No body and no content type: ``curl -X POST .../pause``.  Not a cross-site form (an HTML form
    always sends a content type), and a script on another page is stopped by the Origin check."""
    return "content-type" not in headers and "transfer-encoding" not in headers and \
        headers.get("content-length", "0").strip() == "0"


def _is_json(content_type: str | None) -> bool:
    media = (content_type or "").split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


# ---------------------------------------------------------------------------- middleware
class _MarkHostPassed:
    """Inside the Host check: marks the request as having passed it."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        scope[_HOST_PASSED] = True
        await self.app(scope, receive, send)


class HostCheck:
    """Starlette's TrustedHostMiddleware, with its plain-text refusal replaced by the JSON error."""

    def __init__(self, app: ASGIApp, trusted_hosts: Sequence[str]) -> None:
        patterns = [_url_host(host) for host in trusted_hosts]      # IPv6 literals are matched bracketed
        self._checked = TrustedHostMiddleware(_MarkHostPassed(app), allowed_hosts=patterns, www_redirect=False)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self._checked(scope, receive, send)
            return
        refused = False

        async def pass_or_swallow(message: Message) -> None:
            nonlocal refused
            if scope.get(_HOST_PASSED):
                await send(message)
            else:                   # the Host check answered: its plain-text reply is replaced below
                refused = True

        await self._checked(scope, receive, pass_or_swallow)
        if refused:
            host = Headers(scope=scope).get("host", "")[:100]
            await _refuse(scope, receive, send, 400, "host",
                          f"Host {host!r} is not a trusted host of this server (nfatc serve --trusted-host NAME)")


class OriginCheck:
    """Refuses mutations, CORS preflights and websockets from a page whose Origin is not allowed."""

    def __init__(self, app: ASGIApp, policy: AccessPolicy) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket" or (scope["type"] == "http" and scope["method"] not in ("GET", "HEAD")):
            headers = Headers(scope=scope)
            origin = headers.get("origin")
            if origin is not None and not self.policy.origin_allowed(origin, _own_origin(scope, headers)):
                await _refuse(scope, receive, send, 403, "origin",
                              f"requests from the page at {origin[:100]!r} may not change the simulation "
                              "(nfatc serve --allowed-origin ORIGIN)")
                return
        await self.app(scope, receive, send)


class OperatorCheck:
    """The token (when required, or when one is presented) and the CSRF rule for mutations; the token
    for websockets when required."""

    def __init__(self, app: ASGIApp, policy: AccessPolicy) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] in MUTATING_METHODS:
            headers = Headers(scope=scope)
            token = presented_token(headers)
            if token is not None and self.policy.token is not None and not token_matches(token, self.policy.token):
                await _refuse(scope, receive, send, 401, "authorization", "the operator token is wrong",
                              {"WWW-Authenticate": "Bearer"})
                return
            if self.policy.require_token and token is None:
                await _refuse(scope, receive, send, 401, "authorization",
                              "changing the simulation needs the operator token (header "
                              "'Authorization: Bearer <token>' or 'X-NFATC-Token: <token>'); reading does not",
                              {"WWW-Authenticate": "Bearer"})
                return
            if token is None and not _is_json(headers.get("content-type")) and not _bodiless(headers):
                await _refuse(scope, receive, send, 415, "content-type",
                              "a request that changes the simulation must be JSON (content-type: "
                              "application/json) or carry the X-NFATC-Token header; form posts are refused")
                return
        elif scope["type"] == "websocket" and self.policy.require_token:
            token = presented_token(Headers(scope=scope))
            if token is None:
                query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
                token = (query.get(TOKEN_QUERY) or [None])[0]
            if not token_matches(token, self.policy.token):
                await _refuse(scope, receive, send, 403, "token",
                              "this stream needs the operator token (?token=<token> or the X-NFATC-Token header)")
                return
        await self.app(scope, receive, send)


# ---------------------------------------------------------------------------- the console page
def console_page(index_html: str, policy: AccessPolicy) -> str:
    """The console's index.html with the access meta tags: whether the token is required and, for a
    loopback server only, the token itself."""
    tags = [f'<meta name="nfatc-access" content="{"token" if policy.require_token else "open"}">']
    if policy.console_reveals_token and policy.token is not None:
        tags.append(f'<meta name="nfatc-token" content="{html.escape(policy.token, quote=True)}">')
    return index_html.replace("</head>", "  " + "\n  ".join(tags) + "\n</head>", 1)


def _console_route(path: str, index_file: Path, policy: AccessPolicy) -> Route:
    async def console(_: Request) -> HTMLResponse:
        return HTMLResponse(console_page(index_file.read_text(encoding="utf-8"), policy),
                            headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer",
                                     "Content-Security-Policy": "frame-ancestors 'none'"})

    return Route(path, console, methods=["GET"], include_in_schema=False)


# ---------------------------------------------------------------------------- logs
_TOKEN_IN_QUERY = re.compile(r"([?&]" + TOKEN_QUERY + r"=)[^&\s\"']+")


class TokenRedactingFilter(logging.Filter):
    """Replaces ``?token=...`` in log records (uvicorn logs websocket paths with their query) by ``***``."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        redacted = _TOKEN_IN_QUERY.sub(r"\1***", text)
        if redacted != text:
            record.msg, record.args = redacted, ()
        return True


# ---------------------------------------------------------------------------- wiring
def install_security(app: Any, policy: AccessPolicy, *, console_index: Path | None = None) -> None:
    """Enforce ``policy`` on ``app`` (a Starlette/FastAPI app, before it starts serving).

    With ``console_index`` (the console's index.html), ``/`` and ``/index.html`` are rendered with the
    access meta tags (see :func:`console_page`) ahead of any static mount."""
    app.state.access_policy = policy
    if console_index is not None and console_index.is_file():
        for position, path in enumerate(("/", "/index.html")):
            app.router.routes.insert(position, _console_route(path, console_index, policy))
    # add_middleware puts each new layer outside the previous ones: innermost first
    app.add_middleware(OperatorCheck, policy=policy)
    app.add_middleware(CORSMiddleware, allow_origins=list(policy.allowed_origins), allow_methods=CORS_METHODS,
                       allow_headers=CORS_HEADERS, allow_credentials=False, expose_headers=["X-Total-Count"])
    app.add_middleware(OriginCheck, policy=policy)
    app.add_middleware(HostCheck, trusted_hosts=list(policy.trusted_hosts))


def _routes_of(routes: Sequence[BaseRoute], prefix: str = "") -> Iterator[tuple[str, set[str] | None, BaseRoute]]:
    """(full path, methods, route) of every route, through FastAPI's included routers and mounts."""
    for context in iter_route_contexts(routes):
        route = context.original_route
        if isinstance(route, Mount):
            yield from _routes_of(route.routes, prefix + route.path)
        else:
            yield prefix + (context.path or ""), context.methods, route


def mutating_routes(app: Any) -> list[tuple[str, str]]:
    """Every (method, path) of ``app`` with a mutating method (POST/PUT/PATCH/DELETE), mounts included."""
    found = {(method, path) for path, methods, _ in _routes_of(app.routes)
             for method in (methods or ()) if method in MUTATING_METHODS}
    return sorted(found, key=lambda item: (item[1], item[0]))


def websocket_routes(app: Any) -> list[str]:
    """The paths of every websocket route of ``app``."""
    return sorted(path for path, _, route in _routes_of(app.routes) if isinstance(route, WebSocketRoute))
