"""Speed-up of `nfatc batch` on Dask: one experiment of short runs (200 by default) run three ways
into fresh directories -- the plain in-process loop (``workers=0``, no Dask), a LocalCluster of 1
worker and one of 2 -- timed end to end (cluster start, every run, Parquet parts, consolidation).

    python bench/batch_bench.py [--runs 200] [--aircraft 8] [--duration 240] [--workers 1,2] [--keep DIR]

Prints a table: wall time, runs per second, speed-up over the plain loop and over 1 worker, the
CPU seconds the runs took (sum of each run's cpu_s), the cores the runs effectively had (CPU / wall)
and whether every mode wrote the same Parquet (timing columns excluded).  The runs are the ``sector`` family (60 nm, class 1, exit on arrival),
half with ``--aircraft`` and half with twice as many, ``--duration`` simulated seconds each.
On a machine shared with other work expect noise of 10 % or more.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"   # the plain loop as single-threaded as the Dask workers (before numpy is imported)

import argparse
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from server.batch import TABLES, TIMING_COLUMNS, run_batch


def experiment_text(runs: int, aircraft: int, duration: float) -> str:
    replicates = max(1, runs // 2)
    return (f"name: batch_bench\nseed: 11\nreplicates: {replicates}\nbase:\n  family: sector\n"
            f"  params: {{duration: {duration:g}}}\ngrid:\n  n_aircraft: [{aircraft}, {2 * aircraft}]\n")


def same_tables(first: Path, other: Path) -> bool:
    for table in TABLES:
        a, b = first / f"{table}.parquet", other / f"{table}.parquet"
        if a.exists() != b.exists():
            return False
        if not a.exists():
            continue
        ta, tb = pq.read_table(a), pq.read_table(b)
        drop = [c for c in TIMING_COLUMNS if c in ta.column_names]
        if not ta.drop_columns(drop).equals(tb.drop_columns(drop)):
            return False
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--aircraft", type=int, default=8, help="aircraft of the smaller cell (the other has 2x)")
    parser.add_argument("--duration", type=float, default=240.0, help="simulated seconds per run")
    parser.add_argument("--workers", default="1,2", help="LocalCluster sizes to time besides the plain loop")
    parser.add_argument("--keep", default=None, metavar="DIR", help="keep the output directories here")
    args = parser.parse_args(argv)
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="nfatc-batch-bench-"))
    root.mkdir(parents=True, exist_ok=True)
    experiment = root / "batch_bench.yaml"
    experiment.write_text(experiment_text(args.runs, args.aircraft, args.duration), encoding="utf-8")
    modes = [("plain loop", 0)] + [(f"dask {n} worker{'s' if n > 1 else ''}", n)
                                  for n in (int(w) for w in args.workers.split(","))]
    print(f"nfatc batch bench: {2 * max(1, args.runs // 2)} runs (sector, {args.aircraft} and {2 * args.aircraft} "
          f"aircraft, {args.duration:g} s each); python {platform.python_version()}, {os.cpu_count()} cores",
          flush=True)
    results = []
    for name, workers in modes:
        out = root / f"out_{workers}"
        shutil.rmtree(out, ignore_errors=True)
        began = time.perf_counter()
        result = run_batch(experiment, out, workers=workers, progress=False)
        wall = time.perf_counter() - began
        cpu = sum(v for v in pq.read_table(out / "runs.parquet", columns=["cpu_s"])["cpu_s"].to_pylist() if v)
        results.append((name, workers, wall, cpu, result.runs, out))
        print(f"  {name}: {wall:.1f} s", flush=True)
    plain = results[0][2]
    one = next((r[2] for r in results if r[1] == 1), None)
    print(f"\n{'mode':<16} {'wall [s]':>9} {'runs/s':>8} {'vs loop':>8} {'vs 1 wkr':>9} {'run CPU [s]':>12} "
          f"{'cores used':>11} {'same Parquet':>13}")
    for name, workers, wall, cpu, runs, out in results:
        same = "yes" if same_tables(results[0][5], out) else "NO"
        print(f"{name:<16} {wall:>9.1f} {runs / wall:>8.2f} {plain / wall:>8.2f}x "
              f"{(one / wall if one else float('nan')):>8.2f}x {cpu:>12.1f} {cpu / wall:>11.2f} {same:>13}")
    print("cores used = the runs' CPU seconds / wall: below the worker count, the machine was busy with other work")
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":     # the guard the Dask worker processes (spawned) need
    sys.exit(main())
