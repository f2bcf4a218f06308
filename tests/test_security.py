"""Access control (server.security) through FastAPI's TestClient, and the policy `nfatc serve` builds.

Token, CSRF, Origin and Host rules on the real app and service (stream_crossing, paused); every
mutating route is enumerated from ``app.routes`` (``mutating_routes``), so a route added later is
checked here without editing this file.  The CLI's policy is built from parsed arguments
(``policy_from_args``) without binding a socket.
"""

from __future__ import annotations

import re
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse

from server.api import create_app
from server.cli import _parser, main
from server.runtime import TOKEN_ENV, policy_from_args
from server.security import (AccessPolicy, build_policy, is_loopback, mutating_routes, token_matches,
                             websocket_routes)
from server.service import SimulationService

TOKEN = "operator-token-for-tests-0123"
JSON = {"content-type": "application/json"}
WITH_TOKEN = {"x-nfatc-token": TOKEN}
TEST_HOSTS = ["localhost", "127.0.0.1", "::1", "testserver"]     # TestClient sends Host: testserver
GOOD_ORIGIN = "http://127.0.0.1:8000"
EVIL_ORIGIN = "http://evil.example"


def guarded_app(service: SimulationService, **changes: Any) -> FastAPI:
    settings: dict[str, Any] = {"token": TOKEN, "require_token": True, "trusted_hosts": TEST_HOSTS,
                                "allowed_origins": [GOOD_ORIGIN]}
    settings.update(changes)
    return create_app(service, viewer_port=8123, policy=AccessPolicy(**settings))


@pytest.fixture()
def client(service: SimulationService) -> TestClient:
    return TestClient(guarded_app(service))


@pytest.fixture()
def open_client(service: SimulationService) -> TestClient:
    """No token configured (a loopback `nfatc serve`): CSRF, Origin and Host rules still apply."""
    return TestClient(guarded_app(service, token=None, require_token=False))


def concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "A1", path)


def world(client: TestClient) -> tuple[Any, ...]:
    state = client.get("/api/simulation").json()
    return (state["step"], state["running"], state["speed"], state["scenario"],
            [(a["callsign"], a["priority"], a["mode"]) for a in client.get("/api/aircraft").json()])


def field_of(response: Any) -> str:
    detail = response.json()["detail"]
    assert isinstance(detail, list) and len(detail) == 1 and set(detail[0]) == {"field", "message"}
    return detail[0]["field"]


# ---------------------------------------------------------------------------- the route list
def test_mutating_routes_are_enumerated_from_the_app(client: TestClient) -> None:
    routes = mutating_routes(client.app)
    for expected in [("POST", "/api/simulation/reset"), ("POST", "/api/simulation/start"),
                     ("POST", "/api/simulation/pause"), ("POST", "/api/simulation/step"),
                     ("POST", "/api/simulation/load"), ("PATCH", "/api/simulation"),
                     ("PATCH", "/api/aircraft/{callsign}"), ("DELETE", "/api/aircraft/{callsign}"),
                     ("POST", "/api/aircraft"), ("POST", "/api/scenarios")]:
        assert expected in routes
    assert all(method not in ("GET", "HEAD", "OPTIONS") for method, _ in routes)
    assert websocket_routes(client.app) == ["/api/stream"]


def test_every_mutating_route_needs_the_token(client: TestClient) -> None:
    routes = mutating_routes(client.app)
    assert len(routes) >= 10
    before = world(client)
    for method, path in routes:
        url = concrete(path)
        for headers in ({**JSON}, {**JSON, "x-nfatc-token": "not-the-token-at-all"},
                        {**JSON, "authorization": f"Basic {TOKEN}"}):
            response = client.request(method, url, headers=headers, json={})
            assert response.status_code == 401, (method, path, headers, response.text)
            assert field_of(response) == "authorization"
            assert response.headers["www-authenticate"] == "Bearer"
        assert world(client) == before, (method, path)          # nothing was applied
    for method, path in routes:
        for headers in ({**JSON, **WITH_TOKEN}, {**JSON, "authorization": f"Bearer {TOKEN}"}):
            response = client.request(method, concrete(path), headers=headers, json={})
            assert response.status_code != 401, (method, path, response.text)


def test_a_route_added_later_is_guarded_too(service: SimulationService) -> None:
    app = guarded_app(service)

    def added() -> dict[str, str]:
        return {"ok": "yes"}

    app.router.routes.insert(0, APIRoute("/api/added-later", added, methods=["POST"]))   # ahead of the "/" mount
    assert ("POST", "/api/added-later") in mutating_routes(app)
    client = TestClient(app)
    assert client.post("/api/added-later", headers=JSON).status_code == 401
    assert client.post("/api/added-later", headers=WITH_TOKEN).json() == {"ok": "yes"}


def test_reads_need_no_token(client: TestClient) -> None:
    for path in ("/api/health", "/api/simulation", "/api/aircraft", "/api/aircraft/A1", "/api/events",
                 "/api/scenarios", "/api/viewer", "/openapi.json", "/", "/index.html", "/app.js"):
        response = client.get(path)
        assert response.status_code == 200, (path, response.text[:200])
    assert client.head("/api/health").status_code in (200, 405)        # never 401


def test_the_token_is_compared_in_constant_time_and_exactly() -> None:
    assert token_matches(TOKEN, TOKEN)
    assert not token_matches(TOKEN + "x", TOKEN) and not token_matches(TOKEN.upper(), TOKEN)
    assert not token_matches(None, TOKEN) and not token_matches(TOKEN, None)


# ---------------------------------------------------------------------------- CSRF
@pytest.mark.parametrize("headers, body", [
    ({"content-type": "application/x-www-form-urlencoded"}, b"confirm=1"),
    ({"content-type": "multipart/form-data; boundary=xyz"}, b"--xyz\r\n\r\nx\r\n--xyz--\r\n"),
    ({"content-type": "text/plain"}, b"{}"),
    ({"content-length": "3"}, b"x=1"),
])
def test_form_style_post_is_refused_and_the_world_is_unchanged(open_client: TestClient, headers: dict[str, str],
                                                              body: bytes) -> None:
    assert open_client.post("/api/simulation/step", headers=JSON, json={"count": 5}).json()["step"] == 5
    before = world(open_client)
    response = open_client.post("/api/simulation/reset", headers=headers, content=body)
    assert response.status_code == 415, response.text
    assert field_of(response) == "content-type"
    assert world(open_client) == before and before[0] == 5
    # the same request as JSON, or with the token header, goes through
    assert open_client.post("/api/simulation/reset", headers=JSON).json()["step"] == 0


def test_form_post_without_the_token_is_refused_when_it_is_required(client: TestClient) -> None:
    assert client.post("/api/simulation/step", headers=WITH_TOKEN, json={"count": 3}).json()["step"] == 3
    before = world(client)
    response = client.post("/api/simulation/reset", headers={"content-type": "application/x-www-form-urlencoded"},
                           content=b"x=1")
    assert response.status_code == 401 and field_of(response) == "authorization"
    assert world(client) == before
    # a bodiless command with the token header needs no content type
    assert client.post("/api/simulation/reset", headers=WITH_TOKEN).json()["step"] == 0


def test_a_bodiless_command_needs_no_content_type_but_a_foreign_page_cannot_send_it(open_client: TestClient) -> None:
    """An HTML form always sends a content type; a script on another page sends its Origin."""
    assert open_client.post("/api/simulation/step", headers=JSON, json={"count": 2}).json()["step"] == 2
    response = open_client.post("/api/simulation/reset", headers={"origin": "http://evil.example"})
    assert response.status_code == 403 and field_of(response) == "origin"
    assert open_client.post("/api/simulation/reset").json()["step"] == 0          # curl -X POST .../reset


def test_methods_no_route_takes_get_405_not_a_csrf_refusal(open_client: TestClient) -> None:
    response = open_client.request("TRACE", "/api/viewer")
    assert response.status_code == 405 and response.headers["allow"] == "GET"


def test_json_subtypes_count_as_json(open_client: TestClient) -> None:
    response = open_client.post("/api/simulation/step", headers={"content-type": "application/vnd.nfatc+json"},
                                content=b'{"count": 2}')
    assert response.status_code != 415


# ---------------------------------------------------------------------------- Origin and CORS
def test_a_bad_origin_cannot_post(client: TestClient) -> None:
    before = world(client)
    response = client.post("/api/simulation/start", headers={**JSON, **WITH_TOKEN, "origin": EVIL_ORIGIN})
    assert response.status_code == 403 and field_of(response) == "origin"
    assert "access-control-allow-origin" not in response.headers
    assert world(client) == before
    for origin in ("null", "http://127.0.0.1:8001", "https://127.0.0.1:8000"):
        assert client.post("/api/simulation/pause", headers={**JSON, **WITH_TOKEN, "origin": origin}).status_code == 403
    # the allow-listed origin gets CORS headers, the server's own origin needs none
    allowed = client.post("/api/simulation/pause", headers={**JSON, **WITH_TOKEN, "origin": GOOD_ORIGIN})
    assert allowed.status_code == 200 and allowed.headers["access-control-allow-origin"] == GOOD_ORIGIN
    assert client.post("/api/simulation/pause", headers={**JSON, **WITH_TOKEN, "origin": "http://testserver"}
                       ).status_code == 200


def test_cors_headers_only_for_allowed_origins(client: TestClient) -> None:
    read = client.get("/api/simulation", headers={"origin": EVIL_ORIGIN})
    assert read.status_code == 200 and "access-control-allow-origin" not in read.headers
    preflight = {"access-control-request-method": "PATCH", "access-control-request-headers": "x-nfatc-token"}
    refused = client.options("/api/aircraft/A1", headers={**preflight, "origin": EVIL_ORIGIN})
    assert refused.status_code == 403 and field_of(refused) == "origin"
    ok = client.options("/api/aircraft/A1", headers={**preflight, "origin": GOOD_ORIGIN})
    assert ok.status_code == 200 and ok.headers["access-control-allow-origin"] == GOOD_ORIGIN
    assert "x-nfatc-token" in ok.headers["access-control-allow-headers"].lower()


def test_stream_needs_the_token_and_a_good_origin(client: TestClient) -> None:
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect("/api/stream"):
            pass
    assert denied.value.status_code == 403 and field_of(denied.value) == "token"
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect("/api/stream?token=wrong-token-wrong-token"):
            pass
    assert denied.value.status_code == 403
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect(f"/api/stream?token={TOKEN}", headers={"origin": EVIL_ORIGIN}):
            pass
    assert denied.value.status_code == 403 and field_of(denied.value) == "origin"
    with client.websocket_connect(f"/api/stream?token={TOKEN}", headers={"origin": GOOD_ORIGIN}) as stream:
        assert stream.receive_json()["callsign"] == ["A1", "A2", "A3", "A4", "A5"]
    with client.websocket_connect("/api/stream", headers=WITH_TOKEN) as stream:
        assert stream.receive_json()["type"] == "snapshot"


def test_open_stream_still_checks_the_origin(open_client: TestClient) -> None:
    with open_client.websocket_connect("/api/stream") as stream:
        assert stream.receive_json()["type"] == "snapshot"
    with pytest.raises(WebSocketDenialResponse) as denied:
        with open_client.websocket_connect("/api/stream", headers={"origin": EVIL_ORIGIN}):
            pass
    assert denied.value.status_code == 403 and field_of(denied.value) == "origin"


# ---------------------------------------------------------------------------- Host
def test_an_untrusted_host_gets_400(client: TestClient) -> None:
    for host in ("evil.example", "evil.example:8000", "127.0.0.2", "0.0.0.0:8000"):
        response = client.get("/api/health", headers={"host": host})
        assert response.status_code == 400, host
        assert field_of(response) == "host"
    assert client.post("/api/simulation/start", headers={**JSON, **WITH_TOKEN, "host": "evil.example"}).status_code == 400
    for host in ("localhost:8000", "127.0.0.1", "[::1]:8000", "testserver"):
        assert client.get("/api/health", headers={"host": host}).status_code == 200, host
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect(f"/api/stream?token={TOKEN}", headers={"host": "evil.example"}):
            pass
    assert denied.value.status_code == 400 and field_of(denied.value) == "host"


# ---------------------------------------------------------------------------- the console page
def test_console_carries_the_token_only_when_the_policy_says_so(service: SimulationService) -> None:
    revealing = TestClient(guarded_app(service, console_reveals_token=True))
    for path in ("/", "/index.html"):
        page = revealing.get(path)
        assert page.status_code == 200 and page.headers["cache-control"] == "no-store"
        assert f'<meta name="nfatc-token" content="{TOKEN}">' in page.text
        assert '<meta name="nfatc-access" content="token">' in page.text
        assert "frame-ancestors 'none'" in page.headers["content-security-policy"]
    asking = TestClient(guarded_app(service)).get("/").text
    assert TOKEN not in asking and '<meta name="nfatc-access" content="token">' in asking
    assert '<meta name="nfatc-access" content="open">' in TestClient(guarded_app(
        service, token=None, require_token=False)).get("/").text
    odd = "a<b>\"quoted\"&token-123"
    text = TestClient(guarded_app(service, token=odd, console_reveals_token=True)).get("/").text
    assert odd not in text and "a&lt;b&gt;&quot;quoted&quot;&amp;token-123" in text


def test_without_a_policy_the_app_is_unguarded(service: SimulationService) -> None:
    client = TestClient(create_app(service))
    assert client.post("/api/simulation/pause").status_code == 200
    assert "nfatc-access" not in client.get("/").text


# ---------------------------------------------------------------------------- the policy of nfatc serve
def serve_args(*argv: str) -> Any:
    return _parser().parse_args(["serve", *argv])


def test_beyond_loopback_a_token_is_generated_and_printed_once(capsys, monkeypatch) -> None:
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    policy = policy_from_args(serve_args("--host", "0.0.0.0"))
    err = capsys.readouterr().err
    assert policy.require_token and policy.token is not None and len(policy.token) >= 32
    assert err == f"nfatc serve: access token: {policy.token}\n"
    assert not policy.console_reveals_token                  # beyond loopback the console asks for it
    assert set(policy.trusted_hosts) == {"localhost", "127.0.0.1", "::1"}
    assert "http://localhost:8000" in policy.allowed_origins and "http://127.0.0.1:8080" in policy.allowed_origins
    assert policy.token not in repr(policy)
    other = policy_from_args(serve_args("--host", "10.1.2.3", "--viewer-port", "0"))
    assert other.token != policy.token and "10.1.2.3" in other.trusted_hosts
    assert "http://10.1.2.3:8000" in other.allowed_origins
    capsys.readouterr()


def test_loopback_needs_no_token_unless_asked(capsys, monkeypatch) -> None:
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    policy = policy_from_args(serve_args())
    assert policy.token is None and not policy.require_token and capsys.readouterr().err == ""
    assert {"http://127.0.0.1:8000", "http://localhost:8000", "http://127.0.0.1:8080"} <= set(policy.allowed_origins)
    required = policy_from_args(serve_args("--require-token"))
    assert required.require_token and required.console_reveals_token
    assert capsys.readouterr().err == f"nfatc serve: access token: {required.token}\n"
    given = policy_from_args(serve_args("--token", TOKEN))
    assert given.token == TOKEN and given.require_token and capsys.readouterr().err == ""
    monkeypatch.setenv(TOKEN_ENV, TOKEN)
    from_env = policy_from_args(serve_args("--host", "0.0.0.0"))
    assert from_env.token == TOKEN and from_env.require_token and capsys.readouterr().err == ""
    assert policy_from_args(serve_args("--no-token")).token is None          # --no-token ignores the env


def test_the_viewer_host_counts_for_loopback(monkeypatch, capsys) -> None:
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    policy = policy_from_args(serve_args("--viewer-host", "0.0.0.0"))
    assert policy.require_token and policy.console_reveals_token        # the API itself is on loopback
    assert "nfatc serve: access token:" in capsys.readouterr().err
    assert not policy_from_args(serve_args("--viewer-host", "0.0.0.0", "--viewer-port", "0")).require_token


def test_trusted_hosts_and_origins_from_the_command_line(monkeypatch) -> None:
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    policy = policy_from_args(serve_args("--trusted-host", "atc.example.lan", "--trusted-host", "ATC2.lan",
                                         "--allowed-origin", "https://ops.example.lan:9443/"))
    assert {"atc.example.lan", "atc2.lan"} <= set(policy.trusted_hosts)
    assert "https://ops.example.lan:9443" in policy.allowed_origins


@pytest.mark.parametrize("argv, words", [
    (["--host", "0.0.0.0", "--no-token"], "--no-token"),
    (["--no-token", "--require-token"], "--no-token"),
    (["--token", "short"], "at least 16"),
    (["--token", "has a space in the token"], "printable"),
    (["--allowed-origin", "ops.example.lan"], "http://host:port"),
    (["--allowed-origin", "*"], "http://host:port"),
    (["--trusted-host", "*"], "trusted host"),
])
def test_bad_access_arguments_are_refused(argv: list[str], words: str, monkeypatch, capsys) -> None:
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    with pytest.raises(ValueError, match=re.escape(words)):
        policy_from_args(serve_args(*argv))
    assert main(["serve", "--scenario", "stream_crossing", *argv]) == 2       # one line, nothing started
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err


def test_policy_defaults() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1") and is_loopback("[::1]")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4") and not is_loopback("atc.lan")
    with pytest.raises(ValueError):
        AccessPolicy(require_token=True)
    policy = build_policy(host="::1", port=8000, viewer_port=8080)
    assert "http://[::1]:8000" in policy.allowed_origins and "::1" in policy.trusted_hosts
