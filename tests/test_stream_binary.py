"""Binary snapshot frames of /api/stream (server/stream_codec.py) and the choice of format.

The codec round-trips any snapshot to float32 precision, sends the callsigns only when a connection
does not have the list yet, and stays under a fixed number of bytes per aircraft at 100k aircraft.
Over the real websocket (TestClient): format=binary and format=auto above the threshold deliver
bytes, format=json and auto below it deliver today's JSON text, event frames stay text, and a bad
format is refused naming the field.  The console's decoder (web/app.js, run by node when present)
turns a binary frame into the same object as the JSON frame of the same instant.
"""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import json
import shutil
import subprocess
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from starlette.testclient import WebSocketDenialResponse

import server.api as api
from nav_core.scenario import load_scenario
from server.api import WEB_DIR, create_app
from server.service import SimulationService
from server.snapshot import Snapshot
from server.stream_codec import (FORMAT_VERSION, MAGIC, MODE_CODES, PREFIX, STATUS_CODES, BinaryStreamEncoder,
                                 StreamDecoder, decode_frame, decode_header)

JSON_KEYS = {"type", "version", "step", "time", "running", "scenario", "callsign", "x", "y", "heading", "speed",
             "priority", "mode", "status", "in_los", "unable"}
DETAIL_KEYS = {"phi", "time_left", "counts", "complete", "dt", "metrics"}


BASE = SimulationService(load_scenario("stream_crossing"), paused=True).snapshot()


def with_rows(n: int, *, version: int = 1, callsign: np.ndarray | None = None, seed: int = 0,
              **arrays: Any) -> Snapshot:
    """The stream_crossing snapshot with n synthetic rows (only what a stream frame shows)."""
    rng = np.random.default_rng(seed)
    rows: dict[str, Any] = {
        "callsign": np.array([f"RND{i + 1:04d}" for i in range(n)], dtype=object) if callsign is None else callsign,
        "position": rng.uniform(-3000, 3000, (n, 2)), "heading": rng.uniform(0, 360, n),
        "speed": rng.uniform(300, 500, n), "priority": rng.integers(0, 1001, n),
        "mode": np.asarray(MODE_CODES, dtype=object)[rng.integers(0, len(MODE_CODES), n)],
        "status": np.asarray(STATUS_CODES[:2], dtype=object)[rng.integers(0, 2, n)],
        "in_los": rng.random(n) < 0.05, "unable": rng.random(n) < 0.05, "phi": np.where(rng.random(n) < 0.1, np.nan, rng.normal(size=n)),
        "time_left": rng.uniform(-100, 5000, n),
    }
    rows.update(arrays)
    return dataclasses.replace(BASE, version=version, **rows)


def assert_frame_is(frame: dict[str, Any], snapshot: Snapshot, *, detail: bool) -> None:
    assert frame["type"] == "snapshot" and frame["format_version"] == FORMAT_VERSION
    assert (frame["version"], frame["step"], frame["running"], frame["scenario"], frame["n"]) == \
        (snapshot.version, snapshot.step, snapshot.running, snapshot.scenario, snapshot.size)
    for name, values in (("x", snapshot.position[:, 0]), ("y", snapshot.position[:, 1]),
                         ("heading", snapshot.heading), ("speed", snapshot.speed)):
        assert frame[name].dtype == np.float32
        np.testing.assert_array_equal(frame[name], np.asarray(values, dtype=np.float32))
    np.testing.assert_array_equal(frame["priority"], snapshot.priority)
    assert frame["mode"].tolist() == snapshot.mode.tolist() and frame["status"].tolist() == snapshot.status.tolist()
    np.testing.assert_array_equal(frame["in_los"], snapshot.in_los)
    assert frame["unable"].dtype == bool
    np.testing.assert_array_equal(frame["unable"], snapshot.unable)
    if detail:
        np.testing.assert_array_equal(frame["phi"], snapshot.phi.astype(np.float32))        # NaN == NaN here
        np.testing.assert_array_equal(frame["time_left"], snapshot.time_left.astype(np.float32))
        assert {"counts", "complete", "dt", "metrics"} <= set(frame)
    else:
        assert not DETAIL_KEYS & set(frame)


# ---------------------------------------------------------------------------- the codec
names = st.text(min_size=1, max_size=16)          # any text: non-ASCII, NUL and all


@st.composite
def snapshots(draw: Any) -> Snapshot:
    n = draw(st.integers(0, 40))
    finite = st.floats(-1e6, 1e6, allow_nan=False)
    maybe_nan = finite | st.just(float("nan"))
    return with_rows(
        n, version=draw(st.integers(1, 2 ** 40)),
        callsign=np.array(draw(st.lists(names, min_size=n, max_size=n, unique=True)), dtype=object),
        position=draw(hnp.arrays(np.float64, (n, 2), elements=finite)),
        heading=draw(hnp.arrays(np.float64, n, elements=st.floats(0, 360))),
        speed=draw(hnp.arrays(np.float64, n, elements=st.floats(0, 2000))),
        priority=draw(hnp.arrays(np.int64, n, elements=st.integers(0, 1000))),
        mode=np.array(draw(st.lists(st.sampled_from(MODE_CODES), min_size=n, max_size=n)), dtype=object),
        status=np.array(draw(st.lists(st.sampled_from(STATUS_CODES[:2]), min_size=n, max_size=n)), dtype=object),
        in_los=draw(hnp.arrays(np.bool_, n)),
        unable=draw(hnp.arrays(np.bool_, n)),
        phi=draw(hnp.arrays(np.float64, n, elements=maybe_nan)),
        time_left=draw(hnp.arrays(np.float64, n, elements=maybe_nan)))


@given(snapshots(), st.booleans())
def test_round_trip_equals_the_snapshot_to_float32(snapshot: Snapshot, detail: bool) -> None:
    message, names_id = BinaryStreamEncoder().encode(snapshot, detail=detail)
    frame = decode_frame(message)
    assert_frame_is(frame, snapshot, detail=detail)
    assert frame["callsigns_included"] and frame["callsigns_id"] == names_id
    assert frame["callsign"].tolist() == snapshot.callsign.tolist()


def test_layout_prefix_header_and_alignment() -> None:
    snapshot = with_rows(7)
    message, _ = BinaryStreamEncoder().encode(snapshot, detail=True)
    magic, version, flags, length = PREFIX.unpack_from(message)
    assert (magic, version, flags) == (MAGIC, FORMAT_VERSION, 0)
    header, start = decode_header(message)
    assert start == PREFIX.size + length and start % 4 == 0
    assert header["codes"] == {"mode": list(MODE_CODES), "status": list(STATUS_CODES)}
    layout = {c["name"]: (c["dtype"], c["offset"], c["length"]) for c in header["columns"]}
    assert list(layout) == ["x", "y", "heading", "speed", "priority", "mode", "status", "in_los", "unable",
                            "phi", "time_left", "callsign_offsets", "callsign_blob"]
    assert all(offset % 4 == 0 for _, offset, _ in layout.values())
    assert layout["x"] == ("<f4", 0, 7) and layout["priority"][0] == "<i2" and layout["mode"][0] == "|u1"
    assert layout["callsign_offsets"][2] == 8 and layout["callsign_blob"][2] == 7 * len("RND0001")
    end = start + layout["callsign_blob"][1] + layout["callsign_blob"][2]
    assert len(message) == end + (-end % 4)
    with pytest.raises(ValueError, match="magic"):
        decode_frame(b"JUNK" + message[4:])
    with pytest.raises(ValueError, match="format 9"):
        decode_frame(message[:4] + (9).to_bytes(2, "little") + message[6:])
    with pytest.raises(ValueError, match="past the end"):
        decode_frame(message[:start + 8])


def test_callsigns_only_when_the_list_changed() -> None:
    encoder, decoder = BinaryStreamEncoder(), StreamDecoder()
    first = with_rows(5)
    message, names_id = encoder.encode(first)
    assert decoder.decode(message)["callsigns_included"]
    later = dataclasses.replace(first, version=2, position=first.position + 1.0)   # the same callsign array
    again, same_id = encoder.encode(later, known_callsigns=names_id)
    frame = decoder.decode(again)
    assert same_id == names_id and not frame["callsigns_included"] and frame["callsigns_id"] == names_id
    assert frame["callsign"].tolist() == first.callsign.tolist()
    assert len(again) < len(message) - 5 * len("RND0001")
    assert decode_frame(again)["callsign"] is None                       # stateless: the list is not there
    # a new client (knows no list) gets it in the same version's frame
    assert decode_frame(encoder.encode(later)[0])["callsign"].tolist() == first.callsign.tolist()
    # an equal list in a new array has the same id: not sent again
    copied = dataclasses.replace(later, version=3, callsign=first.callsign.copy())
    assert not decode_frame(encoder.encode(copied, known_callsigns=names_id)[0])["callsigns_included"]
    changed = dataclasses.replace(later, version=4, callsign=np.array(["A", "B", "C", "D", "NEW1"], dtype=object))
    message, new_id = encoder.encode(changed, known_callsigns=names_id)
    assert new_id != names_id and decoder.decode(message)["callsign"].tolist()[-1] == "NEW1"
    with pytest.raises(ValueError, match="reconnect"):
        StreamDecoder().decode(again)                                    # a frame naming a list it never got


def test_frame_size_at_100k_aircraft_is_bounded() -> None:
    n = 100_000
    snapshot = with_rows(n)
    encoder = BinaryStreamEncoder()
    full, names_id = encoder.encode(snapshot)
    plain, _ = encoder.encode(snapshot, known_callsigns=names_id)
    detailed, _ = encoder.encode(snapshot, detail=True, known_callsigns=names_id)
    assert len(plain) / n < 23              # 4 x float32 + int16 + 4 x uint8 = 22 bytes, + padding and header
    assert len(detailed) / n < 31           # + phi, time_left
    assert len(full) - len(plain) < n * (4 + len("RND100000")) + 16      # offsets + names, once per list
    json_bytes = len(api.StreamEncoder().encode(snapshot).encode("utf-8"))
    assert len(plain) * 3 < json_bytes          # JSON: ~80 bytes an aircraft


# ---------------------------------------------------------------------------- over the websocket
def receive_snapshot(socket: Any) -> dict[str, Any]:
    """The next message as {'text': ...} or {'bytes': ...} (event frames skipped)."""
    while True:
        message = socket.receive()
        if "text" in message and message["text"] is not None:
            if json.loads(message["text"])["type"] == "events":
                continue
            return {"text": message["text"]}
        return {"bytes": message["bytes"]}


def binary_frame_at(socket: Any, decoder: StreamDecoder, step: int) -> dict[str, Any]:
    """The first binary frame of ``step`` (a multi-step request publishes every step it makes, so the
    stream may show some of them on the way)."""
    for _ in range(1000):
        frame = decoder.decode(receive_snapshot(socket)["bytes"])
        if frame["step"] >= step:
            assert frame["step"] == step
            return frame
    raise AssertionError(f"no frame of step {step}")


def test_binary_stream_sends_callsigns_again_after_a_spawn_and_a_removal(client: TestClient,
                                                                         service: SimulationService) -> None:
    decoder = StreamDecoder()
    with client.websocket_connect("/api/stream?format=binary") as socket:
        frame = decoder.decode(receive_snapshot(socket)["bytes"])
        assert frame["callsigns_included"] and frame["callsign"].tolist() == ["A1", "A2", "A3", "A4", "A5"]
        assert_frame_is(frame, service.snapshot(), detail=False)
        client.post("/api/simulation/step", json={"count": 10})
        frame = binary_frame_at(socket, decoder, 10)
        assert not frame["callsigns_included"]
        assert frame["callsign"].tolist() == ["A1", "A2", "A3", "A4", "A5"]
        assert frame["x"][0] == pytest.approx(-11.9, abs=1e-3)
        body = {"callsign": "NEW1", "x": 5.0, "y": 10.0, "heading": 180, "speed": 1.0, "radius": 0.5,
                "priority": 1, "target": {"x": 5.0, "y": -10.0}, "on_arrival": "hold"}
        assert client.post("/api/aircraft", json=body).status_code == 201
        frame = decoder.decode(receive_snapshot(socket)["bytes"])
        assert frame["callsigns_included"] and frame["callsign"].tolist()[-1] == "NEW1"
        with client.websocket_connect("/api/stream?format=binary") as other:          # its own connection
            assert decode_frame(receive_snapshot(other)["bytes"])["callsigns_included"]
        client.post("/api/simulation/step", json={"count": 1})
        frame = decoder.decode(receive_snapshot(socket)["bytes"])
        assert not frame["callsigns_included"] and frame["n"] == 6
        assert client.delete("/api/aircraft/A2").status_code == 200
        frame = decoder.decode(receive_snapshot(socket)["bytes"])
        assert frame["callsigns_included"] and frame["callsign"].tolist() == ["A1", "A3", "A4", "A5", "NEW1"]
        assert_frame_is(frame, service.snapshot(), detail=False)


def test_auto_is_json_up_to_the_threshold_and_binary_above(client: TestClient, service: SimulationService,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    assert api.STREAM_BINARY_ABOVE == 2000
    with client.websocket_connect("/api/stream") as socket:                      # auto is the default
        assert set(json.loads(receive_snapshot(socket)["text"])) == JSON_KEYS
    monkeypatch.setattr(api, "STREAM_BINARY_ABOVE", 5)                           # 5 aircraft: at most -> JSON
    with client.websocket_connect("/api/stream?format=auto") as socket:
        assert "text" in receive_snapshot(socket)
    monkeypatch.setattr(api, "STREAM_BINARY_ABOVE", 4)
    with client.websocket_connect("/api/stream?format=auto&detail=true&events=true") as socket:
        first = socket.receive_json()
        assert first["type"] == "events" and first["backlog"] is True            # events stay JSON text
        frame = decode_frame(receive_snapshot(socket)["bytes"])
        assert_frame_is(frame, service.snapshot(), detail=True)
        assert frame["counts"]["by_status"]["active"] == 5 and frame["complete"] is False
        assert frame["metrics"]["arrivals"] == 0 and frame["dt"] == service.snapshot().dt
        client.patch("/api/aircraft/A5", json={"priority": 3})
        kinds = set()
        while "events" not in kinds or "bytes" not in kinds:
            message = socket.receive()
            if message.get("text") is not None:
                assert json.loads(message["text"])["type"] == "events"      # text: only event frames
                kinds.add("events")
            elif decode_frame(message["bytes"])["priority"][-1] == 3:
                kinds.add("bytes")
        assert client.delete("/api/aircraft/A1").status_code == 200          # 4 aircraft: JSON again
        while (message := receive_snapshot(socket)).get("text") is None:
            pass
        assert set(json.loads(message["text"])) == JSON_KEYS | DETAIL_KEYS


def test_format_json_is_unchanged(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    client.post("/api/simulation/step", json={"count": 3})
    with client.websocket_connect("/api/stream") as socket:
        default = receive_snapshot(socket)["text"]
    monkeypatch.setattr(api, "STREAM_BINARY_ABOVE", 0)                           # json even above the threshold
    with client.websocket_connect("/api/stream?format=json") as socket:
        assert receive_snapshot(socket)["text"] == default
    with client.websocket_connect("/api/stream?format=json&detail=true") as socket:
        frame = json.loads(receive_snapshot(socket)["text"])
    assert set(frame) == JSON_KEYS | DETAIL_KEYS and frame["callsign"] == ["A1", "A2", "A3", "A4", "A5"]
    assert frame["step"] == 3 and len(frame["phi"]) == 5 and frame["counts"]["by_status"]["active"] == 5


def test_a_bad_format_is_refused_naming_the_field(client: TestClient) -> None:
    for value in ("xml", "JSON", ""):
        with pytest.raises(WebSocketDenialResponse) as denied:
            with client.websocket_connect(f"/api/stream?format={value}"):
                pass
        assert denied.value.status_code == 422
        problems = denied.value.json()["detail"]
        assert [p["field"] for p in problems] == ["format"] and "'binary'" in problems[0]["message"]


def test_a_bad_format_closes_with_1008_when_the_server_cannot_deny(service: SimulationService) -> None:
    """Without the websocket.http.response extension the handshake is closed: 1008, 'format: ...'."""
    app = create_app(service)
    scope = {"type": "websocket", "path": "/api/stream", "raw_path": b"/api/stream", "query_string": b"format=xml",
             "headers": [(b"host", b"testserver")], "scheme": "ws", "client": ("127.0.0.1", 5000),
             "server": ("testserver", 80), "subprotocols": [], "extensions": {}, "root_path": "",
             "asgi": {"version": "3.0"}}
    sent: list[dict[str, Any]] = []

    async def run() -> None:
        inbox = [{"type": "websocket.connect"}]

        async def receive() -> dict[str, Any]:
            if inbox:
                return inbox.pop(0)
            await asyncio.sleep(3600)
            return {"type": "websocket.disconnect", "code": 1000}

        async def send(message: dict[str, Any]) -> None:
            sent.append(message)

        await asyncio.wait_for(app(scope, receive, send), 10)

    asyncio.run(run())
    assert [m["type"] for m in sent] == ["websocket.close"]
    assert sent[0]["code"] == 1008 and sent[0]["reason"].startswith("format: 'xml'")


# ---------------------------------------------------------------------------- the console's decoder
def console_decoder() -> str:
    """The binary-frame decoder of web/app.js (the section before '// ---- the stream')."""
    app = (WEB_DIR / "app.js").read_text(encoding="utf-8")
    start = app.index("// ---- binary snapshot frames")
    return app[start:app.index("// ---- the stream", start)]


def run_console_decoder(messages: list[bytes]) -> list[dict[str, Any]]:
    """Decode ``messages`` in order, on one connection, with the console's own code (node)."""
    script = console_decoder() + """
const input = JSON.parse(require("fs").readFileSync(0, "utf-8"));
const names = { id: null, list: [] };
const out = input.map((b64) => {
  const bytes = Buffer.from(b64, "base64");
  const buffer = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
  try {
    return decodeBinaryFrame(buffer, names);
  } catch (error) {
    return { error: error.message, unsupported: error.unsupported };
  }
});
process.stdout.write(JSON.stringify(out));
"""
    done = subprocess.run(["node", "-e", script], input=json.dumps([base64.b64encode(m).decode() for m in messages]),
                          capture_output=True, text=True, timeout=60, check=True)
    return json.loads(done.stdout)


def assert_same_frame(decoded: dict[str, Any], expected: dict[str, Any]) -> None:
    assert set(decoded) == set(expected)
    for key, value in expected.items():
        if key in ("x", "y", "heading", "speed", "phi", "time_left"):
            assert [v is None for v in decoded[key]] == [v is None for v in value], key
            assert [v for v in decoded[key] if v is not None] == \
                pytest.approx([v for v in value if v is not None], abs=2e-3), key
        elif key == "time":
            assert decoded[key] == pytest.approx(value, abs=1e-3)
        else:
            assert decoded[key] == value, key


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_the_console_decodes_a_binary_frame_into_the_json_frame(client: TestClient) -> None:
    client.post("/api/simulation/step", json={"count": 120})
    with client.websocket_connect("/api/stream?format=json&detail=true") as socket:
        expected = json.loads(receive_snapshot(socket)["text"])
    with client.websocket_connect("/api/stream?format=binary&detail=true") as socket:
        first = receive_snapshot(socket)["bytes"]
        client.post("/api/simulation/step", json={"count": 1})
        second = receive_snapshot(socket)["bytes"]
    assert not decode_frame(second)["callsigns_included"]
    unicode = with_rows(3, callsign=np.array(["Ä1", "航空2", "🛩3"], dtype=object), seed=3)
    third, _ = BinaryStreamEncoder().encode(unicode)
    broken = first[:4] + (2).to_bytes(2, "little") + first[6:]
    decoded = run_console_decoder([first, second, third, broken])
    assert_same_frame(decoded[0], expected)
    assert decoded[1]["step"] == expected["step"] + 1 and decoded[1]["callsign"] == expected["callsign"]
    assert decoded[2]["callsign"] == ["Ä1", "航空2", "🛩3"]
    assert decoded[2]["mode"] == unicode.mode.tolist() and decoded[2]["priority"] == unicode.priority.tolist()
    assert decoded[3]["unsupported"] is True and "format 2" in decoded[3]["error"]


# ---------------------------------------------------------------------------- the console in a browser
TABLE_TEXT = """() => [...document.querySelectorAll('#aircraft-body tr')].map(
    r => [...r.querySelectorAll('td')].map(td => td.textContent.trim()).join('|')).sort()"""


@pytest.mark.browser
def test_the_console_shows_the_same_table_from_binary_frames(monkeypatch: pytest.MonkeyPatch) -> None:
    """The real console on a real uvicorn: the same table from JSON frames and from binary ones
    (threshold 0), rows following a spawn and a removal (the callsign list sent again)."""
    import os
    import socket as sockets
    import tempfile
    import threading
    import time

    import httpx

    chromium = os.environ.get("NFATC_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if sync_playwright is None or not os.path.exists(chromium):
        if os.environ.get("NFATC_REQUIRE_BROWSER"):
            pytest.fail("browser tests required (NFATC_REQUIRE_BROWSER) but chromium or playwright is missing")
        pytest.skip("chromium or the playwright package is missing")
    import uvicorn

    from server.security import build_policy

    with sockets.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    service = SimulationService(load_scenario("stream_crossing"), paused=True)
    service.step(150)
    app = create_app(service, policy=build_policy(host="127.0.0.1", port=port, viewer_port=None))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{port}"
    http = httpx.Client(base_url=base, timeout=10.0, headers={"content-type": "application/json"})
    profile = tempfile.mkdtemp(prefix="nfatc-chromium-")
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                if http.get("/api/health").status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)
        with sync_playwright() as p:
            browser = p.chromium.launch_persistent_context(profile, executable_path=chromium, headless=True,
                                                           args=["--no-sandbox", "--disable-gpu", "--no-first-run"])
            try:
                page = browser.new_page()
                urls: list[str] = []
                warnings: list[str] = []
                binary_frames: list[int] = []

                def opened(ws: Any) -> None:
                    urls.append(ws.url)
                    ws.on("framereceived", lambda payload: binary_frames.append(len(payload))
                          if isinstance(payload, bytes) else None)

                page.on("websocket", opened)
                page.on("console", lambda message: warnings.append(message.text) if "stream:" in message.text else None)

                def table() -> list[str]:
                    page.goto(base + "/")
                    page.wait_for_selector('tr[data-callsign="A5"]', timeout=15000)
                    page.wait_for_function("document.querySelector('#m-state').textContent === 'paused'")
                    return page.evaluate(TABLE_TEXT)

                from_json = table()
                assert not binary_frames
                monkeypatch.setattr(api, "STREAM_BINARY_ABOVE", 0)
                from_binary = table()
                assert binary_frames and len(from_binary) == 5 and from_binary == from_json
                assert page.locator("#m-count").inner_text() == "5"
                frames = len(binary_frames)
                assert http.post("/api/simulation/step", json={"count": 1}).status_code == 200     # no callsigns
                page.wait_for_function("document.querySelector('#m-time').title === 'step 151'", timeout=10000)
                assert len(binary_frames) > frames and not warnings
                body = {"callsign": "NEW1", "x": 5.0, "y": 10.0, "heading": 180, "speed": 1.0, "radius": 0.5,
                        "priority": 1, "target": {"x": 5.0, "y": -10.0}, "on_arrival": "hold"}
                assert http.post("/api/aircraft", json=body).status_code == 201
                page.wait_for_selector('tr[data-callsign="NEW1"]', timeout=10000)
                assert http.delete("/api/aircraft/A2").status_code == 200
                page.wait_for_function("!document.querySelector('tr[data-callsign=\"A2\"]')", timeout=10000)
                page.wait_for_function("document.querySelector('#m-count').textContent === '5'", timeout=10000)
                assert urls and all("format=auto" in url for url in urls) and not warnings
            finally:
                browser.close()
    finally:
        http.close()
        server.should_exit = True
        thread.join(5.0)
        shutil.rmtree(profile, ignore_errors=True)
