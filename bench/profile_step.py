"""Profile Simulation.step() at N = 10k (same world as bench/step_bench.py) to find the hotspots.

    python bench/profile_step.py [--n 10000] [--steps 20] [--top 25] [--out FILE.prof]

Runs a few untimed warm-up steps, then ``--steps`` steps under cProfile, and prints the top
functions by cumulative time, then by own (total) time.  Single-threaded, like the benchmark;
times are process CPU time by default (``--clock wall`` for wall time).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ[_var] = "1"   # before numpy is imported

import argparse
import cProfile
import pstats
import sys
import time

try:
    from bench.step_bench import build_scenario
except ImportError:          # run as a script: bench/ is on sys.path
    from step_bench import build_scenario

from nav_core.engine import Simulation


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10_000)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                        help="profile process CPU time (default: robust to other load) or wall time")
    parser.add_argument("--out", help="also save the raw profile (for snakeviz / pstats)")
    args = parser.parse_args(argv)
    scenario = build_scenario(args.n, steps=args.warmup + args.steps)   # nobody arrives meanwhile
    sim = Simulation(scenario.world.copy(), scenario.config)
    for _ in range(args.warmup):
        sim.step()

    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    profiler = cProfile.Profile(clock)
    start = clock()
    profiler.enable()
    for _ in range(args.steps):
        sim.step()
    profiler.disable()
    elapsed = clock() - start

    print(f"N={args.n}: {args.steps} steps in {elapsed:.3f} s ({args.clock} time) under cProfile "
          f"({elapsed / args.steps * 1e3:.1f} ms/step, {elapsed / args.steps / args.n * 1e6:.2f} us/agent-step "
          f"with profiling overhead); neighbour builds {sim.cache.builds} of {sim.cache.uses} uses; "
          f"close threat pairs per agent {sim.last_threat_pairs.size / args.n:.2f}")
    if args.out:
        profiler.dump_stats(args.out)
    stats = pstats.Stats(profiler, stream=sys.stdout).strip_dirs()
    print(f"\n=== top {args.top} by cumulative time ===")
    stats.sort_stats("cumulative").print_stats(args.top)
    print(f"\n=== top {args.top} by own time ===")
    stats.sort_stats("tottime").print_stats(args.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
