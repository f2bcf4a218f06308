"""Benchmark of the run store's recording cost next to the step itself (not a test).

For each N, two simulations of the same world (bench/step_bench.py's constant-density builder)
run in alternating blocks of one sample interval (1 s of sim time; a change of machine load hits
both alike): one only steps, the other steps and records as the service does (every step's events,
a sample of every aircraft each 1 s of sim time, a checkpoint each 10 s, through
:class:`server.run_store.RunRecorder` into a fresh database), and each of its blocks ends with
``RunStore.flush()`` inside the timed span, so the writer thread's work is paid for, whether it ran
alongside the steps or was waited for.  Overhead = recorded time / bare time - 1 over whole
checkpoint periods, in wall time and in process CPU time (all threads; steadier on a busy machine).

Two time steps: dt = 0.05 s (step_bench's; 20 steps per sample, 200 per checkpoint) and dt = 1 s
(the ATC scenarios' step: a sample every step, a checkpoint every 10 steps, the dearest cadence).

    python bench/store_bench.py [--ns 1000 10000] [--dts 0.05 1.0] [--min-steps 100]

Target: overhead < 10 % at 1k and 10k aircraft.  Single-threaded numpy, as step_bench.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ[_var] = "1"   # before numpy is imported

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

from step_bench import build_scenario

from nav_core.engine import Simulation
from server.run_store import CHECKPOINT_INTERVAL, SAMPLE_INTERVAL, RunRecorder, RunStore

TARGET_OVERHEAD = 0.10


class EventNumbering:
    """The service's part: move the engine's new events out, numbered by a log-wide seq."""

    def __init__(self) -> None:
        self.seq = 0

    def take(self, sim: Simulation) -> list[dict]:
        events = sim.events[:]
        sim.events.clear()
        for event in events:
            self.seq += 1
            event["seq"] = self.seq
        return events


def measure(n: int, dt: float, periods: int, directory: Path) -> dict:
    """Bare and recorded copies of one world, alternating blocks of one sample interval (1 s of
    sim time) so that a change of machine load hits both alike; every recorded block ends with a
    flush, inside its timing (conservative: the service flushes only after commands)."""
    scenario = build_scenario(n)
    config = scenario.config.replace(dt=dt)
    bare = Simulation(scenario.world.copy(), config)
    recorded = Simulation(scenario.world.copy(), config)
    store = RunStore(directory / f"bench-{n}-{dt:g}.sqlite")
    run = store.start_run(f"bench_{n}", {"name": f"bench_{n}", "aircraft": n}, "bench")
    recorder = RunRecorder(store, run, recorded)
    numbering_bare, numbering = EventNumbering(), EventNumbering()
    for sim in (bare, recorded):          # warm-up (first tree build, caches); not timed
        sim.step()
    recorder.after_step(recorded, numbering.take(recorded))
    numbering_bare.take(bare)
    store.flush()
    block_steps = max(1, round(SAMPLE_INTERVAL / dt))
    blocks = periods * max(1, round(CHECKPOINT_INTERVAL / SAMPLE_INTERVAL))
    wall = {"bare": 0.0, "recorded": 0.0}
    cpu = {"bare": 0.0, "recorded": 0.0}
    events = 0
    for _ in range(blocks):
        start, cpu_start = time.perf_counter(), time.process_time()
        for _ in range(block_steps):
            bare.step()
            numbering_bare.take(bare)
        wall["bare"] += time.perf_counter() - start
        cpu["bare"] += time.process_time() - cpu_start
        start, cpu_start = time.perf_counter(), time.process_time()
        for _ in range(block_steps):
            recorded.step()
            new = numbering.take(recorded)
            events += len(new)
            recorder.after_step(recorded, new)
        store.flush()
        wall["recorded"] += time.perf_counter() - start
        cpu["recorded"] += time.process_time() - cpu_start   # the writer thread's CPU time included
    summary = store.run(run)
    checkpoint = store.last_checkpoint(run)
    store.close()
    size = sum(path.stat().st_size for path in directory.glob(f"bench-{n}-{dt:g}.sqlite*"))
    total = blocks * block_steps
    return {"n": n, "dt": dt, "steps": total, "events_per_step": events / total,
            "bare_ms": 1e3 * wall["bare"] / total, "recorded_ms": 1e3 * wall["recorded"] / total,
            "overhead": wall["recorded"] / wall["bare"] - 1.0, "cpu_overhead": cpu["recorded"] / cpu["bare"] - 1.0,
            "samples": summary.samples, "checkpoints": summary.checkpoints,
            "checkpoint_mb": len(checkpoint[2]) / 1e6 if checkpoint else math.nan, "database_mb": size / 1e6}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ns", type=int, nargs="+", default=[1_000, 10_000])
    parser.add_argument("--dts", type=float, nargs="+", default=[0.05, 1.0])
    parser.add_argument("--min-steps", type=int, default=100, help="timed steps per copy at least (whole "
                        "checkpoint periods of 10 s of sim time)")
    args = parser.parse_args(argv)
    print("recording cost: step alone vs step + recording (events every step, a sample each 1 s of sim time, "
          "a checkpoint each 10 s), per step")
    header = (f"{'N':>7} {'dt s':>5} {'steps':>6} {'events/step':>11} {'step ms':>9} {'step+rec ms':>11} "
              f"{'overhead':>9} {'(cpu)':>7} {'samples':>7} {'ckpts':>5} {'ckpt MB':>8} {'db MB':>7}")
    print(header)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for n in args.ns:
            for dt in args.dts:
                periods = max(1, math.ceil(args.min_steps / max(1, round(CHECKPOINT_INTERVAL / dt))))
                row = measure(n, dt, periods, Path(scratch))
                rows.append(row)
                print(f"{row['n']:>7} {row['dt']:>5g} {row['steps']:>6} {row['events_per_step']:>11.1f} "
                      f"{row['bare_ms']:>9.2f} {row['recorded_ms']:>11.2f} {100 * row['overhead']:>8.1f}% {100 * row['cpu_overhead']:>6.1f}% "
                      f"{row['samples']:>7} {row['checkpoints']:>5} {row['checkpoint_mb']:>8.2f} "
                      f"{row['database_mb']:>7.1f}", flush=True)
    worst = max(row["overhead"] for row in rows)
    worst_cpu = max(row["cpu_overhead"] for row in rows)
    print(f"\nworst overhead {100 * worst:.1f} % wall, {100 * worst_cpu:.1f} % CPU (target < "
          f"{100 * TARGET_OVERHEAD:.0f} %): {'met' if max(worst, worst_cpu) < TARGET_OVERHEAD else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
