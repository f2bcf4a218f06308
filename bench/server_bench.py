"""Load benchmark of the live service (not a test).

For each traffic size (1k, 10k and 100k aircraft, random entry/exit fixes, dt = 1 s, real time) it
starts `nfatc serve` as a separate process on a free loopback port (the scenario handed over as a
JSON file), lets it warm up, then drives a bounded open-loop load with httpx from worker threads:
``--rate`` requests/s for ``--duration`` seconds, mixed 50 % GET /api/aircraft/{cs}, 25 % GET
/api/simulation, 25 % PATCH priority.  It prints p50 / p99 / max latency per endpoint and the
runner's achieved step rate against real time (from /api/simulation), where a command's time went in
the service (its Server-Timing phases: waiting for the simulation's lock, applying it, its audit
row's commit), then what a viewer and a
pager pay: the live stream's frame (``/api/stream``, JSON and binary: bytes per frame and the time
between frames) and one page of ``GET /api/aircraft?limit=1000``, and the server's resident memory,
next to the targets:

    p99 < 50 ms per endpoint at 1k aircraft;  PATCH p99 < 20 ms at 10k (a command never waits for
    the step in progress);  the runner keeps real time (RTF >= 0.95) at 10k and 100k.

    python bench/server_bench.py [--quick] [--paused] [--step-process] [--json OUT] [--sizes N ...]
                                 [--rate R] [--duration S]

--quick: 1k aircraft only, 8 s of load.  --paused: the same load on a paused service (an operator
reassigning classes before play; each change asks for a checkpoint then), without the runner and
stream figures.  --step-process: the server computes its steps in a child process
(``nfatc serve --step-process``).  Loopback only (127.0.0.1); every loop is bounded.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from nav_core.generator import random_sector
from nav_core.scenario import Scenario, dump_scenario
from server.timing import server_phases_ms

REPO = Path(__file__).resolve().parent.parent
HOST = "127.0.0.1"
TARGET_P99_MS_1K = 50.0
TARGET_PATCH_P99_MS_10K = 20.0
TARGET_RTF = 0.95
STARTUP_TIMEOUT = 600.0          # 100k aircraft: generating, validating and building the world take a while
JSON_STREAM_MAX = 10_000         # the JSON stream is measured up to this size (at 100k it is ~8 MB a frame)
STREAM_FRAMES = 4
MAX_AIRCRAFT = 200_000
WARMUP_S = 3.0
WORKERS = 16
ENDPOINTS = ("GET /api/aircraft/{cs}", "GET /api/simulation", "PATCH /api/aircraft/{cs}")
MIX = (0.5, 0.25, 0.25)


@dataclass
class LoadResult:
    latencies_ms: dict[str, list[float]] = field(default_factory=lambda: {name: [] for name in ENDPOINTS})
    # the service's own share of each (its Server-Timing header): without the load generator's threads
    service_ms: dict[str, list[float]] = field(default_factory=lambda: {name: [] for name in ENDPOINTS})
    # where the service's time went (its Server-Timing phases, e.g. a command's lock / apply / store)
    phases_ms: dict[str, dict[str, list[float]]] = field(default_factory=lambda: {name: {} for name in ENDPOINTS})
    errors: dict[str, int] = field(default_factory=lambda: {name: 0 for name in ENDPOINTS})
    sent: int = 0
    wall_s: float = 0.0


def traffic(n: int, seed: int = 7) -> Scenario:
    """n aircraft crossing a sector sized for the same density as the bundled 50-aircraft one."""
    return random_sector(n, seed=seed, sector_radius=60.0 * math.sqrt(n / 50.0), duration=36_000.0,
                         name=f"bench_{n}")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((HOST, 0))
        return int(sock.getsockname()[1])


class ServerProcess:
    """`nfatc serve` in a child process, stopped with SIGTERM (killed if it does not stop)."""

    def __init__(self, scenario_path: Path, log_path: Path, paused: bool = False, step_process: bool = False):
        self.port = free_port()
        self.base = f"http://{HOST}:{self.port}"
        self.log = open(log_path, "w", encoding="utf-8")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--host", HOST, "--port", str(self.port),
             "--viewer-port", "0", "--scenario", str(scenario_path), "--speed", "1",
             # its own run store (recording on, as in service), this scenario afresh, room for 100k
             "--data-dir", str(scenario_path.parent / f"store_{scenario_path.stem}"), "--fresh",
             "--max-aircraft", str(MAX_AIRCRAFT)]
            + (["--paused"] if paused else []) + (["--step-process"] if step_process else []),
            cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def wait_ready(self) -> None:
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}")
            try:
                if httpx.get(f"{self.base}/api/health", timeout=2.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.25)
        raise RuntimeError("server did not come up")

    def rss_mb(self) -> float:
        """Resident memory of the server process (Linux /proc), MB; NaN where not available."""
        try:
            for line in Path(f"/proc/{self.process.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
        except OSError:
            pass
        return math.nan

    def stop(self) -> float:
        started = time.monotonic()
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)
        self.log.close()
        return time.monotonic() - started


def run_load(base: str, callsigns: list[str], rate: float, duration: float, seed: int = 1) -> LoadResult:
    """Open loop: request i is due at start + i / rate; workers take them in order."""
    total = int(rate * duration)
    rng = random.Random(seed)
    plan = [(rng.choices(ENDPOINTS, MIX)[0], rng.choice(callsigns), rng.randint(1, 3)) for _ in range(total)]
    result = LoadResult()
    lock = threading.Lock()
    counter = iter(range(total))
    clients = [httpx.Client(base_url=base, timeout=10.0) for _ in range(WORKERS)]
    for client in clients:                       # connect (and build every client) before timing
        client.get("/api/health")
    start = time.monotonic() + 0.2

    def worker(client: httpx.Client) -> None:
        while True:
            with lock:
                index = next(counter, None)
            if index is None:
                return
            delay = start + index / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            endpoint, callsign, priority = plan[index]
            sent = time.perf_counter()
            try:
                if endpoint == ENDPOINTS[0]:
                    response = client.get(f"/api/aircraft/{callsign}")
                elif endpoint == ENDPOINTS[1]:
                    response = client.get("/api/simulation")
                else:
                    response = client.patch(f"/api/aircraft/{callsign}", json={"priority": priority})
                ok = response.status_code == 200
                phases = server_phases_ms(response.headers.get("server-timing"))
                served_ms = phases.pop("app", None)
            except httpx.HTTPError:
                ok, served_ms, phases = False, None, {}
            elapsed_ms = 1e3 * (time.perf_counter() - sent)
            with lock:
                result.sent += 1
                if ok:
                    result.latencies_ms[endpoint].append(elapsed_ms)
                    if served_ms is not None:
                        result.service_ms[endpoint].append(served_ms)
                    for phase, ms in phases.items():
                        result.phases_ms[endpoint].setdefault(phase, []).append(ms)
                else:
                    result.errors[endpoint] += 1

    threads = [threading.Thread(target=worker, args=(client,), daemon=True) for client in clients]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(duration + 60.0)
    result.wall_s = time.monotonic() - start
    for client in clients:
        client.close()
    return result


def at_next_step(client: httpx.Client, timeout: float = 10.0) -> tuple[float, dict[str, Any]]:
    """(wall time, /api/simulation) just after the step counter changes: RTF windows that start
    and end on step boundaries are exact even when dt is large (1 s here)."""
    first = client.get("/api/simulation").json()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state = client.get("/api/simulation").json()
        if state["step"] != first["step"]:
            return time.monotonic(), state
        time.sleep(0.005)
    return time.monotonic(), client.get("/api/simulation").json()


def stream_frames(base: str, fmt: str, frames: int = STREAM_FRAMES, timeout: float = 30.0) -> dict[str, Any]:
    """Bytes per snapshot frame and seconds between frames of ``/api/stream?format=fmt``."""
    from websockets.sync.client import connect
    sizes, arrivals = [], []
    url = base.replace("http", "ws", 1) + f"/api/stream?format={fmt}"
    with connect(url, open_timeout=timeout, max_size=None) as socket:
        for _ in range(frames):
            message = socket.recv(timeout=timeout)
            arrivals.append(time.monotonic())
            sizes.append(len(message))
    gaps = np.diff(arrivals) if len(arrivals) > 1 else np.array([np.nan])
    return {"format": fmt, "frames": frames, "kind": "bytes" if isinstance(message, bytes) else "text",
            "bytes_per_frame": float(np.median(sizes)), "gap_s_median": float(np.median(gaps))}


def page_of_aircraft(client: httpx.Client, limit: int = 1000) -> dict[str, Any]:
    started = time.perf_counter()
    response = client.get("/api/aircraft", params={"offset": 0, "limit": limit})
    return {"limit": limit, "ms": 1e3 * (time.perf_counter() - started), "bytes": len(response.content),
            "total": int(response.headers.get("x-total-count", -1)), "status": response.status_code}


def bench_size(n: int, rate: float, duration: float, workdir: Path, paused: bool = False,
               step_process: bool = False) -> dict[str, Any]:
    scenario = traffic(n)
    path = workdir / f"bench_{n}.json"
    dump_scenario(scenario, path)
    callsigns = [a.callsign for a in scenario.aircraft]
    server = ServerProcess(path, workdir / f"server_{n}.log", paused, step_process)
    runner: dict[str, Any] | None = None
    streams: list[dict[str, Any]] = []
    try:
        server.wait_ready()
        time.sleep(WARMUP_S)
        with httpx.Client(base_url=server.base, timeout=10.0) as client:
            if paused:                       # no steps, no frames: the commands' latency alone
                load = run_load(server.base, callsigns, rate, duration)
            else:
                wall_before, before = at_next_step(client)
                load = run_load(server.base, callsigns, rate, duration)
                reported = client.get("/api/simulation").json()      # the service's own view, under load
                wall_after, after = at_next_step(client)
                streams = [stream_frames(server.base, "binary")]
                if n <= JSON_STREAM_MAX:
                    streams.append(stream_frames(server.base, "json"))
                span = wall_after - wall_before
                runner = {"sim_s": after["time"] - before["time"], "wall_s": span,
                          "rtf": (after["time"] - before["time"]) / span, "steps": after["step"] - before["step"],
                          "reported_rtf": reported["achieved_rtf"], "step_ms": reported["step_cost"]["ms_per_step"],
                          "us_per_agent_step": reported["step_cost"]["us_per_agent_step"],
                          "snapshot_ms": reported["step_cost"]["snapshot_ms"], "lagging": reported["lagging"],
                          "error": after["error"]}
            page = page_of_aircraft(client)
            rss = server.rss_mb()
    finally:
        stop_s = server.stop()
    endpoints = {}
    for name in ENDPOINTS:
        values = np.array(load.latencies_ms[name]) if load.latencies_ms[name] else np.array([np.nan])
        served = np.array(load.service_ms[name]) if load.service_ms[name] else np.array([np.nan])
        endpoints[name] = {"count": len(load.latencies_ms[name]), "errors": load.errors[name],
                           "p50_ms": float(np.percentile(values, 50)), "p99_ms": float(np.percentile(values, 99)),
                           "max_ms": float(np.max(values)),
                           "service_p50_ms": float(np.percentile(served, 50)),
                           "service_p99_ms": float(np.percentile(served, 99)),
                           "phases": {phase: {"p50_ms": float(np.percentile(values_ms, 50)),
                                              "p99_ms": float(np.percentile(values_ms, 99)),
                                              "max_ms": float(np.max(values_ms))}
                                      for phase, values_ms in load.phases_ms[name].items()}}
    return {
        "aircraft": n, "paused": paused, "step_process": step_process, "rate_target": rate,
        "rate_achieved": load.sent / max(load.wall_s, 1e-9), "duration_s": duration, "endpoints": endpoints,
        "runner": runner, "streams": streams, "page": page, "rss_mb": rss,
        "shutdown_s": stop_s,
    }


def print_table(results: list[dict[str, Any]]) -> None:
    print()
    print("(p50 / p99 / max: at the client, the load generator's threads included; svc p50 / p99: the\n"
          " service's own time, its Server-Timing header. The target is judged on the client's p99.)")
    print(f"{'aircraft':>8}  {'endpoint':<26} {'n':>5} {'err':>4} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} "
          f"{'svc p50':>8} {'svc p99':>8}  target")
    for r in results:
        for name, e in r["endpoints"].items():
            limit = TARGET_P99_MS_1K if r["aircraft"] <= 1000 else \
                TARGET_PATCH_P99_MS_10K if r["aircraft"] <= 10_000 and name.startswith("PATCH") else None
            target = "-" if limit is None else f"p99 < {limit:g} ms"
            verdict = "" if limit is None else ("  ok" if e["p99_ms"] < limit and not e["errors"] else "  MISS")
            if limit is not None:
                verdict += "  (svc ok)" if e.get("service_p99_ms", math.inf) < limit else "  (svc MISS)"
            print(f"{r['aircraft']:>8}  {name:<26} {e['count']:>5} {e['errors']:>4} {e['p50_ms']:>8.2f} "
                  f"{e['p99_ms']:>8.2f} {e['max_ms']:>8.2f} {e.get('service_p50_ms', math.nan):>8.2f} "
                  f"{e.get('service_p99_ms', math.nan):>8.2f}  {target}{verdict}")
    phased = [(r["aircraft"], name, e["phases"]) for r in results for name, e in r["endpoints"].items()
              if e.get("phases")]
    if phased:
        print()
        print("(where the service's time went, from its Server-Timing phases: lock = waiting for the\n"
              " simulation, apply = applying and publishing, store = its audit row being committed)")
        print(f"{'aircraft':>8}  {'endpoint':<26} {'phase':<6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}")
        for n, name, phases in phased:
            for phase, figures in phases.items():
                print(f"{n:>8}  {name:<26} {phase:<6} {figures['p50_ms']:>8.2f} {figures['p99_ms']:>8.2f} "
                      f"{figures['max_ms']:>8.2f}")
    print()
    print(f"{'aircraft':>8}  {'req/s':>6} {'sim s':>7} {'wall s':>7} {'RTF':>6} {'svc RTF':>7} {'step ms':>8} "
          f"{'us/agent':>9} {'snap ms':>8} {'lagging':>7}  target")
    for r in results:
        u = r["runner"]
        if u is None:
            print(f"{r['aircraft']:>8}  {r['rate_achieved']:>6.1f}  paused: no steps")
            continue
        verdict = "ok" if u["rtf"] >= TARGET_RTF and not u["lagging"] and u["error"] is None else "MISS"
        reported = "-" if u["reported_rtf"] is None else f"{u['reported_rtf']:.3f}"
        print(f"{r['aircraft']:>8}  {r['rate_achieved']:>6.1f} {u['sim_s']:>7.1f} {u['wall_s']:>7.2f} {u['rtf']:>6.3f} "
              f"{reported:>7} {u['step_ms']:>8.2f} {u['us_per_agent_step']:>9.2f} {u['snapshot_ms']:>8.2f} "
              f"{str(u['lagging']):>7}  RTF >= {TARGET_RTF:g} (real time)  {verdict}")
    print()
    print(f"{'aircraft':>8}  {'stream':<8} {'frame':<6} {'bytes/frame':>12} {'B/aircraft':>10} {'s between':>10}   "
          f"{'page of':>7} {'ms':>7} {'bytes':>9}   {'RSS MB':>7}")
    for r in results:
        page = r["page"]
        if not r["streams"]:
            print(f"{r['aircraft']:>8}  {'-':<8} {'-':<6} {'':>12} {'':>10} {'':>10}   {page['limit']:>7} "
                  f"{page['ms']:>7.1f} {page['bytes']:>9}   {r['rss_mb']:>7.0f}")
        for k, st in enumerate(r["streams"]):
            tail = (f"   {page['limit']:>7} {page['ms']:>7.1f} {page['bytes']:>9}   {r['rss_mb']:>7.0f}" if k == 0 else "")
            print(f"{r['aircraft']:>8}  {st['format']:<8} {st['kind']:<6} {st['bytes_per_frame']:>12.0f} "
                  f"{st['bytes_per_frame'] / r['aircraft']:>10.1f} {st['gap_s_median']:>10.2f}{tail}")
    print()
    print("shutdown after SIGTERM: " + ", ".join(f"{r['aircraft']}: {r['shutdown_s']:.2f} s" for r in results))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1k aircraft only, 8 s of load")
    parser.add_argument("--json", dest="json_out", default=None, help="write the results here")
    parser.add_argument("--rate", type=float, default=200.0, help="requests per second")
    parser.add_argument("--duration", type=float, default=None, help="seconds of load per size")
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="traffic sizes (default 1000 10000 100000)")
    parser.add_argument("--paused", action="store_true", help="load a paused service (no runner or stream figures)")
    parser.add_argument("--step-process", action="store_true", help="the server steps in a child process")
    args = parser.parse_args(argv)
    sizes = args.sizes or ((1_000,) if args.quick else (1_000, 10_000, 100_000))
    duration = args.duration or (8.0 if args.quick else 20.0)
    results = []
    with tempfile.TemporaryDirectory(prefix="nfatc-bench-") as workdir:
        for n in sizes:
            how = " (paused)" if args.paused else " (steps in a child process)" if args.step_process else ""
            print(f"{n} aircraft: {args.rate:g} req/s for {duration:g} s{how} ...", flush=True)
            results.append(bench_size(n, args.rate, duration, Path(workdir), args.paused, args.step_process))
    print_table(results)
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(results, indent=2), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
