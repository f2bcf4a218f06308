"""`nfatc serve` as a real process: uvicorn on a free loopback port, HTTP + websocket, clean stop.

Also the argument errors of serve_command (one line, exit code 2, nothing started).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from server.cli import main

REPO = Path(__file__).resolve().parent.parent
STARTUP_TIMEOUT = 60.0
STOP_TIMEOUT = 5.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_server(*extra: str, data_dir: str | Path | None = None) -> tuple[subprocess.Popen, str]:
    """A real `nfatc serve` (its own throw-away run store unless ``data_dir`` is given)."""
    port = free_port()
    data_dir = data_dir or tempfile.mkdtemp(prefix="nfatc-serve-")
    process = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
                                "--viewer-port", "0", "--scenario", "stream_crossing", "--data-dir", str(data_dir),
                                *extra],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               env={**os.environ, "PYTHONUNBUFFERED": "1"})
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + STARTUP_TIMEOUT
    while True:
        if process.poll() is not None:
            pytest.fail(f"server exited early ({process.returncode}):\n{process.stdout.read()}")
        try:
            if httpx.get(f"{base}/api/health", timeout=2.0).status_code == 200:
                return process, base
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            process.kill()
            pytest.fail("server did not come up")
        time.sleep(0.2)


def stop_server(process: subprocess.Popen, sig: signal.Signals) -> tuple[int, str]:
    process.send_signal(sig)
    try:
        code = process.wait(timeout=STOP_TIMEOUT)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        pytest.fail(f"server did not stop within {STOP_TIMEOUT} s of {sig.name}")
    return code, process.stdout.read()


def test_real_server_http_websocket_and_sigterm() -> None:
    process, base = start_server("--speed", "max")
    try:
        with httpx.Client(base_url=base, timeout=10.0) as http:
            health = http.get("/api/health").json()
            assert health["status"] == "ok"
            state = http.get("/api/simulation").json()
            assert state["scenario"] == "stream_crossing" and state["running"] is True and state["speed"] == "max"
            patched = http.patch("/api/aircraft/A5", json={"priority": 0, "mode": "emergency"})
            assert patched.status_code == 200
            assert patched.json()["aircraft"]["mode"] == "emergency" and patched.json()["applies_at_step"] > 0
            assert http.patch("/api/aircraft/A5", json={"priority": -1}).status_code == 422
            assert http.get("/api/viewer").json() == {"port": None}
            later = http.get("/api/simulation").json()
            assert later["step"] > health["step"] and later["error"] is None
            changes = http.get("/api/events", params={"type": "priority_change"}).json()["events"]
            assert [(e["callsign"], e["source"]) for e in changes] == [("A5", "api")]

        with connect(base.replace("http", "ws") + "/api/stream", open_timeout=10) as stream:
            first = json.loads(stream.recv(timeout=10))
            second = json.loads(stream.recv(timeout=10))
            assert first["callsign"] == ["A1", "A2", "A3", "A4", "A5"] and len(first["x"]) == 5
            assert first["mode"][4] == "emergency" and second["version"] > first["version"]
    except BaseException:
        process.kill()
        raise
    code, output = stop_server(process, signal.SIGTERM)
    assert code == 0, output
    assert "stopped" in output


def test_real_server_paused_stops_on_ctrl_c() -> None:
    process, base = start_server("--paused")
    try:
        state = httpx.get(f"{base}/api/simulation", timeout=10.0).json()
        assert state["running"] is False and state["step"] == 0
        assert httpx.post(f"{base}/api/simulation/step", json={"count": 3}, timeout=10.0).json()["step"] == 3
    except BaseException:
        process.kill()
        raise
    code, output = stop_server(process, signal.SIGINT)
    assert code == 0, output


def test_real_server_with_a_token_guards_commands_and_the_stream() -> None:
    token = "real-server-operator-token-42"
    process, base = start_server("--paused", "--token", token)
    try:
        with httpx.Client(base_url=base, timeout=10.0) as http:
            assert http.get("/api/simulation").json()["step"] == 0                # reads are open
            refused = http.post("/api/simulation/step", json={"count": 2})
            assert refused.status_code == 401 and refused.json()["detail"][0]["field"] == "authorization"
            assert http.post("/api/simulation/reset", data={"x": "1"}).status_code == 401     # a form post
            done = http.post("/api/simulation/step", json={"count": 2}, headers={"X-NFATC-Token": token})
            assert done.status_code == 200 and done.json()["step"] == 2
            evil = http.post("/api/simulation/step", headers={"X-NFATC-Token": token, "Origin": "http://evil.example"})
            assert evil.status_code == 403
            assert http.get("/api/health", headers={"Host": "evil.example"}).status_code == 400
            page = http.get("/").text           # bound to loopback: the console page carries the token
            assert f'<meta name="nfatc-token" content="{token}">' in page
        stream_url = base.replace("http", "ws") + "/api/stream"
        with pytest.raises(InvalidStatus) as denied:
            with connect(stream_url, open_timeout=10):
                pass
        assert denied.value.response.status_code == 403
        with connect(f"{stream_url}?token={token}", open_timeout=10) as stream:
            assert json.loads(stream.recv(timeout=10))["step"] == 2
    except BaseException:
        process.kill()
        raise
    code, output = stop_server(process, signal.SIGTERM)
    assert code == 0, output
    assert token not in output and "/api/stream?token=***" in output    # a given token is never printed


@pytest.mark.parametrize("argv, words", [
    (["serve", "--scenario", "no_such_scenario"], "no_such_scenario"),
    (["serve", "--speed", "fast"], "--speed"),
    (["serve", "--speed", "0"], "--speed"),
    (["serve", "--port", "70000"], "--port"),
])
def test_bad_arguments_print_one_line_and_exit_2(argv: list[str], words: str, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err


def test_a_bad_kernel_setting_is_refused_before_serving(monkeypatch, capsys) -> None:
    monkeypatch.setenv("NFATC_KERNEL", "fortran")
    assert main(["serve", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "NFATC_KERNEL" in err and "fortran" in err


def test_bad_scenario_file_names_the_field(tmp_path: Path, capsys) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("name: broken\nsector_radius: 10\nsensing_range: 3\n"
                    "aircraft:\n  - {callsign: X1, x: 0, y: 0, speed: -5, radius: 0.5, target: {x: 1, y: 1}}\n")
    assert main(["serve", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "aircraft[0].speed" in err


def test_kill_9_then_restart_resumes_the_run_with_its_events_and_audit_trail(tmp_path: Path) -> None:
    """The run store: an operator's change, acknowledged, survives kill -9; the restarted service goes on
    from the last checkpoint with the same event numbering, and the audit trail says who did what."""
    process, base = start_server("--paused", data_dir=tmp_path)
    try:
        httpx.post(f"{base}/api/simulation/step", json={"count": 150}, timeout=60.0).raise_for_status()
        changed = httpx.patch(f"{base}/api/aircraft/A5", json={"priority": 0, "mode": "emergency"}, timeout=10.0)
        changed.raise_for_status()
        httpx.post(f"{base}/api/simulation/step", json={"count": 30}, timeout=60.0).raise_for_status()
        before = httpx.get(f"{base}/api/events", params={"limit": 1000}, timeout=10.0).json()
        run_id = httpx.get(f"{base}/api/runs", timeout=10.0).json()["runs"][-1]["id"]
    finally:
        process.kill()                                        # SIGKILL: no clean shutdown at all
        process.wait(timeout=STOP_TIMEOUT)
    process, base = start_server("--paused", data_dir=tmp_path)
    try:
        state = httpx.get(f"{base}/api/simulation", timeout=10.0).json()
        assert state["scenario"] == "stream_crossing" and 150 <= state["step"] <= 180     # from its last checkpoint
        a5 = httpx.get(f"{base}/api/aircraft/A5", timeout=10.0).json()
        assert (a5["priority"], a5["mode"]) == (0, "emergency")                         # the change survived
        after = httpx.get(f"{base}/api/events", params={"limit": 1000}, timeout=10.0).json()
        seqs = [event["seq"] for event in after["events"]]
        assert [e["seq"] for e in before["events"]] == seqs[: len(before["events"])]       # the log is intact
        resumed = after["events"][len(before["events"])]
        assert resumed["type"] == "resumed" and resumed["seq"] > before["next_since"]      # numbering goes on
        page = httpx.get(f"{base}/api/events", params={"since": before["next_since"]}, timeout=10.0).json()
        assert page["events"][0]["type"] == "resumed"                                     # old cursors still work
        audit = httpx.get(f"{base}/api/runs/{run_id}/commands", timeout=10.0).json()["commands"]
        patch = [c for c in audit if c["name"] == "patch_aircraft"]
        assert patch and patch[0]["params"]["callsign"] == "A5" and patch[0]["params"]["priority"] == 0
        assert patch[0]["source"] == "api" and patch[0]["client"].startswith("127.0.0.1") and patch[0]["ok"]
        httpx.post(f"{base}/api/simulation/step", json={"count": 5}, timeout=60.0).raise_for_status()
    finally:
        stop_server(process, signal.SIGTERM)
    process, base = start_server("--paused", "--fresh", data_dir=tmp_path)
    try:
        state = httpx.get(f"{base}/api/simulation", timeout=10.0).json()
        assert state["step"] == 0
        runs = httpx.get(f"{base}/api/runs", timeout=10.0).json()["runs"]
        assert [run["status"] for run in runs] == ["stopped", "live"]
    finally:
        stop_server(process, signal.SIGTERM)


def test_sigterm_stops_within_2_s_during_a_long_step_request() -> None:
    process, base = start_server("--paused")
    worker = threading.Thread(target=lambda: httpx.post(f"{base}/api/simulation/step", json={"count": 10_000},
                                                        timeout=120.0), daemon=True)
    worker.start()
    deadline = time.monotonic() + 20
    while httpx.get(f"{base}/api/simulation", timeout=10.0).json()["step"] < 20:
        assert time.monotonic() < deadline, "the long step request did not start"
        time.sleep(0.05)
    started = time.monotonic()
    code, _ = stop_server(process, signal.SIGTERM)
    assert code == 0 and time.monotonic() - started < 2.0
