"""Benchmark of one whole simulation step of nav_core (not a test).

One step = neighbour search (cKDTree + Verlet skin cache) + field + control law (the envelope law,
the aircraft profile's default: field on predicted geometry and the conflict filter) + integration
+ event detection, i.e. ``Simulation.step()``.  A second table times the same worlds with the
paper's law (``law: paper``) next to the envelope law and prints the ratio; a third the numpy
reference against the compiled kernels (NFATC_KERNEL); a fourth the compiled kernels on one thread
against their parallel variants on every core numba may use (NFATC_THREADS), both laws, with the
speed-up 1 -> N threads.

Worlds are built at constant density (about ``--neighbours`` others within R_s on average), so the
work per agent should stay constant and the per-step time should grow linearly with N.  Next to the
cKDTree engine, a naive engine (same maths, neighbour search by a dense all-pairs distance matrix,
O(N^2), recomputed every step) is timed at small N.

    python bench/step_bench.py [--quick] [--json OUT] [--world stress|sector]

--quick stops at N = 10k.  Runs single-threaded (the targets are "on one core"), except the
thread-scaling section (--no-thread-scaling skips it, --thread-scaling-only runs just it).
Targets: <= 2 us per agent-step at N = 10k (the numpy step's), <= 0.5 (the compiled kernel's, to
beat RVO2's link-time-optimised build); t(100k) / t(10k) <= 12 (near-linear scaling).

World (seeded): N aircraft (profile AIRCRAFT, class 1, r = 0.5, u_d = 1) in a disc of radius
R_w = R_s sqrt(N / 10) (density 10 / (pi R_s^2), R_s = 3), uniform random positions relaxed
until every gap exceeds 2r + 0.2, headings towards uniform random targets in the disc that are too
far to reach in the steps a world copy is used for (exit_on_arrival false: N stays constant);
eps = 2 d / R_w^2 (eps R_w^2 / (2 d) = 1), dt = 0.05.  Every copy starts from the same layout,
runs a few untimed warm-up steps, then timed steps (time.perf_counter and time.process_time);
the reported figure is the median step time / N.  On a shared machine the wall times pick up
other load; the CPU-time column does much less.

``--world sector`` times ATC traffic instead: bench/server_bench.py's (nav_core.generator.random_sector,
seed 7, a sector of radius 60 sqrt(N / 50) nm: the density of the bundled 50-aircraft sector,
5-nm separation, 20-nm sensing, dt 1 s, aircraft leaving at their fixes), flown 30 s before the
copies are taken, where about one aircraft in ten is in conflict at a step, against the stress
world above, where nearly all are.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ[_var] = "1"   # before numpy is imported

import argparse
import json
import math
import platform
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from nav_core import compiled
from nav_core.engine import Simulation
from nav_core.generator import random_sector
from nav_core.scenario import build_simulation
from nav_core.params import GuardParams, MotionLimits, NFParams, StepConfig
from nav_core.state import Mode, Profile, World, make_rows

# --------------------------------------------------------------------------- world parameters
RADIUS = 0.5            # r_i
SENSING_RADIUS = 3.0    # R_s
DESIRED_SPEED = 1.0     # u_d
DT = 0.05
ARRIVAL_RADIUS = 0.5    # d_i
MARGIN = 0.2            # minimum initial gap beyond r_i + r_j
ROUND_STEPS = 15        # steps per fresh world (warm-up + timed): same state mix at every N, bounds the flight
SEED = 20240607

FULL_NS = (100, 1_000, 10_000, 100_000)
QUICK_NS = (100, 1_000, 10_000)
NAIVE_NS = (100, 1_000, 5_000)
LAW_NS = (1_000, 10_000, 100_000)

TARGET_US_AT_10K = 2.0            # the first numpy step's target
TARGET_US_COMPILED_AT_10K = 0.5   # the compiled kernel's (issue 11: beat RVO2's link-time-optimised build)
TARGET_RATIO_100K_10K = 12.0


@dataclass
class Scenario:
    world: World
    config: StepConfig
    workspace_radius: float


def disc_radius_for(n: int, neighbours: float) -> float:
    """Disc radius giving ``neighbours`` others within R_s on average: density = k / (pi R_s^2)."""
    density = neighbours / (math.pi * SENSING_RADIUS**2)
    return math.sqrt(n / (math.pi * density))


def separated_points(n: int, radius: float, min_distance: float, rng: np.random.Generator,
                     max_iterations: int = 1000) -> np.ndarray:
    """n points in the disc |q| <= radius with every pairwise distance > min_distance.

    Uniform random points, then relaxation: every pair closer than min_distance is pushed apart
    along its line (each by half the overlap, plus 5 %), points pushed out of the disc are put back
    on its rim, until no pair is too close.  Converges in a few tens of sweeps at these densities
    (area fraction of the hard discs ~0.4), and keeps the counts within R_s close to a uniform
    random layout (a jittered lattice would not: at R_s / spacing ~ 2 it has ~8 neighbours, not 10).
    """
    rho = radius * np.sqrt(rng.uniform(size=n))
    angle = rng.uniform(0.0, 2.0 * math.pi, size=n)
    q = np.column_stack([rho * np.cos(angle), rho * np.sin(angle)])
    goal = 1.05 * min_distance
    for _ in range(max_iterations):
        close = cKDTree(q).query_pairs(min_distance, output_type="ndarray")
        if close.size == 0:
            return q
        i, j = close[:, 0], close[:, 1]
        d = q[i] - q[j]
        dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
        push = (0.5 * (goal - dist) / dist)[:, None] * d
        for c in range(2):
            q[:, c] += np.bincount(i, weights=push[:, c], minlength=n) - np.bincount(j, weights=push[:, c], minlength=n)
        r = np.hypot(q[:, 0], q[:, 1])
        out = r > radius
        q[out] *= (radius / r[out])[:, None]
    raise RuntimeError("could not separate the initial positions")


def random_targets(start: np.ndarray, radius: float, min_distance: float, rng: np.random.Generator) -> np.ndarray:
    """Uniform targets in the disc |q| <= radius, each at least min_distance from its start."""
    n = start.shape[0]
    target = np.empty_like(start)
    todo = np.arange(n)
    for _ in range(1000):
        if todo.size == 0:
            break
        rho = radius * np.sqrt(rng.uniform(size=todo.size))
        angle = rng.uniform(0.0, 2.0 * math.pi, size=todo.size)
        target[todo] = np.column_stack([rho * np.cos(angle), rho * np.sin(angle)])
        gap = np.hypot(*(target[todo] - start[todo]).T)
        todo = todo[gap < min_distance]
    if todo.size:
        raise RuntimeError("could not place targets far enough from their starts")
    return target


def build_scenario(n: int, *, neighbours: float = 10.0, mixed_priority: bool = False,
                   seed: int = SEED, steps: int = ROUND_STEPS) -> Scenario:
    """Constant-density world of n aircraft (profile AIRCRAFT, class 1 or a mix of 1..3), laid out
    so that nobody can reach its target within ``steps`` steps."""
    rng = np.random.default_rng([seed, n])
    R_w = disc_radius_for(n, neighbours)
    inner = R_w - RADIUS - MARGIN                      # nobody starts touching the boundary
    position = separated_points(n, inner, 2.0 * RADIUS + MARGIN, rng)
    # nobody can arrive while a world is in use: |u| <= speed_cap_factor * u_d over the steps
    limits = MotionLimits()
    flown = limits.speed_cap_factor * DESIRED_SPEED * steps * DT
    target = random_targets(position, inner, ARRIVAL_RADIUS + flown + 1.0, rng)
    heading = np.arctan2(target[:, 1] - position[:, 1], target[:, 0] - position[:, 0])
    priority = rng.integers(1, 4, size=n) if mixed_priority else 1
    world = make_rows(n, callsign=np.array([f"AC{i:06d}" for i in range(n)], dtype=object),
                      position=position, heading=heading, radius=RADIUS, priority=priority, mode=Mode.NORMAL,
                      target=target, desired_speed=DESIRED_SPEED, arrival_radius=ARRIVAL_RADIUS,
                      profile=Profile.AIRCRAFT, exit_on_arrival=False)
    eps = 2.0 * ARRIVAL_RADIUS / R_w**2                # eps R_w^2 / (2 d) <= 1
    params = NFParams(workspace_radius=R_w, sensing_radius=SENSING_RADIUS, eps=eps)
    return Scenario(world=world, config=StepConfig(params=params, limits=limits, dt=DT), workspace_radius=R_w)


SECTOR_LEAD_STEPS = 30  # the sector traffic is flown this long before it is timed (conflicts under way)


def sector_scenario(n: int, seed: int = 7) -> Scenario:
    """bench/server_bench.py's traffic of n aircraft (--world sector), SECTOR_LEAD_STEPS s into its flight."""
    sim = build_simulation(random_sector(n, seed=seed, sector_radius=60.0 * math.sqrt(n / 50.0), duration=36_000.0,
                                         name=f"sector_{n}"))
    for _ in range(SECTOR_LEAD_STEPS):
        sim.step()
    return Scenario(world=sim.world.copy(), config=sim.config, workspace_radius=sim.config.params.workspace_radius)


def check_separation(position: np.ndarray, min_distance: float) -> None:
    close = cKDTree(position).query_pairs(min_distance, output_type="ndarray")
    if close.size:
        raise AssertionError(f"{close.shape[0]} initial pairs closer than {min_distance}")


# --------------------------------------------------------------------------- naive neighbours
class AllPairsNeighbours:
    """Drop-in for NeighbourCache: every step, all pairs from a dense distance matrix, O(N^2).

    ``pairs(position, cutoff)`` returns the undirected pairs (i < j) with |q_i - q_j| <= cutoff as
    int64 arrays (no skin, no reuse).  The matrix is formed in row blocks (each block against all
    later rows, i.e. the upper triangle) only to bound the memory; the work is still N^2 / 2.
    """

    def __init__(self, block_elements: int = 4_000_000) -> None:
        self.block_elements = block_elements
        self.builds = 0
        self.uses = 0

    def invalidate(self) -> None:
        pass

    def pairs(self, position: np.ndarray, sensing_radius: float) -> tuple[np.ndarray, np.ndarray]:
        n = position.shape[0]
        cutoff2 = sensing_radius * sensing_radius
        x, y = position[:, 0], position[:, 1]
        block = max(1, self.block_elements // max(n, 1))
        found_i, found_j = [], []
        for start in range(0, n, block):
            stop = min(n, start + block)
            dx = x[start:stop, None] - x[None, start:]
            dy = y[start:stop, None] - y[None, start:]
            d2 = dx * dx + dy * dy
            # keep j > i only: column c of this block is row start + c
            d2[np.tri(stop - start, n - start, 0, dtype=bool)] = np.inf
            bi, bj = np.nonzero(d2 <= cutoff2)
            found_i.append(bi + start)
            found_j.append(bj + start)
        self.builds += 1
        self.uses += 1
        if not found_i:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty.copy()
        return np.concatenate(found_i).astype(np.int64), np.concatenate(found_j).astype(np.int64)


# --------------------------------------------------------------------------- timing
def measure(scenario: Scenario, make_cache: Callable[[], object] | None, *, min_time: float, min_steps: int,
            warmup: int, max_steps: int = 5000) -> dict:
    """Median and mean wall time of Simulation.step() over fresh copies of the world.

    Each copy runs ``warmup`` untimed steps then timed steps, ROUND_STEPS in all, so nobody gets
    near its target; copies are used until both min_time and min_steps are reached.
    """
    n = scenario.world.size
    times: list[float] = []
    cpu_times: list[float] = []
    neighbours: list[float] = []
    within: list[float] = []
    builds = arrivals = los = 0
    limited: list[float] = []
    R_s2 = scenario.config.params.sensing_radius ** 2
    while (len(times) < min_steps or sum(times) < min_time) and len(times) < max_steps:
        cache = make_cache() if make_cache is not None else None
        sim = Simulation(scenario.world.copy(), scenario.config, cache=cache)
        for _ in range(warmup):
            sim.step()
        for _ in range(ROUND_STEPS - warmup):
            start, cpu_start = time.perf_counter(), time.process_time()
            sim.step()
            times.append(time.perf_counter() - start)
            cpu_times.append(time.process_time() - cpu_start)
            if len(times) >= min_steps and sum(times) >= min_time:
                break
        neighbours.append(sim.last_threat_pairs.size / n)
        # others strictly within R_s (any class) at the end, from a fresh tree (untimed)
        close = cKDTree(sim.world.position).query_pairs(scenario.config.params.sensing_radius, output_type="ndarray")
        delta = sim.world.position[close[:, 0]] - sim.world.position[close[:, 1]]
        within.append(2.0 * np.count_nonzero(np.einsum("ij,ij->i", delta, delta) < R_s2) / n)
        builds += sim.cache.builds
        arrivals += sum(1 for event in sim.events if event["type"] == "arrival")
        los += sim.los_events_controlled + sim.los_events_uncontrolled
        limited.append(float(np.mean(sim.last_limited)))
    steps = np.asarray(times)
    median, mean = float(np.median(steps)), float(np.mean(steps))
    cpu_median = float(np.median(cpu_times))
    return {
        "n": n,
        "us_per_agent_step": median / n * 1e6,
        "us_per_agent_step_mean": mean / n * 1e6,
        "step_ms": median * 1e3,
        "step_ms_mean": mean * 1e3,
        "step_ms_min": float(steps.min()) * 1e3,
        "cpu_us_per_agent_step": cpu_median / n * 1e6,   # median process CPU time: robust to a busy machine
        "mean_neighbours": float(np.mean(neighbours)),
        "mean_within_rs": float(np.mean(within)),
        "steps_timed": int(steps.size),
        "neighbour_builds": int(builds),
        "arrivals": int(arrivals),
        "limited_fraction": float(np.mean(limited)),   # aircraft whose speed or turn limit bound (last step)
        "los_events": int(los),                        # loss-of-separation events over all copies
        "workspace_radius": scenario.workspace_radius,
    }


def naive_agreement(scenario: Scenario, steps: int = 5) -> float:
    """Max |position difference| between the tree and naive engines after a few steps."""
    tree = Simulation(scenario.world.copy(), scenario.config)
    naive = Simulation(scenario.world.copy(), scenario.config, cache=AllPairsNeighbours())
    for _ in range(steps):
        tree.step()
        naive.step()
    return float(np.max(np.abs(tree.world.position - naive.world.position)))


def plan(n: int) -> dict:
    """Warm-up and minimum timed steps: at least 2 s and 10 steps; just 10 steps at large N."""
    if n >= 50_000:
        return {"min_time": 0.0, "min_steps": 10, "warmup": 3}
    return {"min_time": 2.0, "min_steps": 10, "warmup": 3}


def naive_plan(n: int) -> dict:
    if n >= 2_000:
        return {"min_time": 0.0, "min_steps": 5, "warmup": 3}
    return {"min_time": 1.0, "min_steps": 5, "warmup": 3}


# --------------------------------------------------------------------------- report
def fmt_row(row: dict, extra: str = "") -> str:
    return (f"{row['n']:>7d}  {row['us_per_agent_step']:>10.2f}  {row['us_per_agent_step_mean']:>10.2f}  "
            f"{row['cpu_us_per_agent_step']:>8.2f}  "
            f"{row['step_ms']:>10.2f}  {row['mean_neighbours']:>8.2f}  {row['mean_within_rs']:>8.2f}  "
            f"{row['steps_timed']:>5d}  {row['neighbour_builds']:>6d}  {100 * row['limited_fraction']:>5.0f}%  "
            f"{row['los_events']:>5d}{extra}")


HEADER = (f"{'n':>7}  {'us/ag-step':>10}  {'(mean)':>10}  {'(cpu)':>8}  {'step_ms':>10}  {'threats':>8}  {'in R_s':>8}  "
          f"{'steps':>5}  {'builds':>6}  {'limit':>6}  {'LoS':>5}")


def with_env(values: dict[str, str], run: Callable[[], dict]) -> dict:
    """Run ``run()`` with these environment variables set (nav_core reads NFATC_KERNEL and
    NFATC_THREADS on every call), then restore them."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        return run()
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def with_kernel(name: str, run: Callable[[], dict]) -> dict:
    """Run ``run()`` with NFATC_KERNEL=name (and one thread), then restore them."""
    return with_env({compiled.KERNEL_ENV: name, compiled.THREADS_ENV: "1"}, run)


def compare_kernels(ns: list[int], scenario: Callable[[int], Scenario], scenarios: dict) -> list[dict]:
    """The numpy reference against the compiled kernels (nav_core.compiled), both laws, same worlds,
    side by side in one process (the compile is done before timing: warm-up steps)."""
    if not compiled.AVAILABLE:
        print("\nkernels: numba is not installed, only the numpy reference runs")
        return []

    def first_steps() -> dict:
        began = time.perf_counter()
        for law in ("paper", "envelope"):
            small = scenario(ns[0])
            Simulation(small.world.copy(), small.config.replace(guard=GuardParams(law=law))).step()
        return {"s": time.perf_counter() - began}

    compile_s = with_kernel("numba", first_steps)["s"]
    print(f"\nkernels: numpy reference vs numba (NFATC_KERNEL), same worlds; first numba steps (compile, or load from the cache) {compile_s:.2f} s")
    print(f"{'N':>8}  {'law':>8}  {'numpy us':>9}  {'(cpu)':>7}  {'numba us':>9}  {'(cpu)':>7}  {'numpy/numba':>11}  {'(cpu)':>6}")
    out = []
    for n in ns:
        world = scenario(n)
        for law in ("paper", "envelope"):
            case = Scenario(world.world, world.config.replace(guard=GuardParams(law=law)), world.workspace_radius)
            reference = with_kernel("numpy", lambda: measure(case, None, **plan(n)))
            fast = with_kernel("numba", lambda: measure(case, None, **plan(n)))
            row = {"n": n, "law": law, "numpy": reference, "numba": fast,
                   "ratio": reference["us_per_agent_step"] / fast["us_per_agent_step"],
                   "ratio_cpu": reference["cpu_us_per_agent_step"] / fast["cpu_us_per_agent_step"]}
            out.append(row)
            print(f"{n:>8}  {law:>8}  {reference['us_per_agent_step']:>9.2f}  {reference['cpu_us_per_agent_step']:>7.2f}  "
                  f"{fast['us_per_agent_step']:>9.2f}  {fast['cpu_us_per_agent_step']:>7.2f}  {row['ratio']:>11.2f}  "
                  f"{row['ratio_cpu']:>6.2f}", flush=True)
        if n not in (1_000, 10_000):
            scenarios.pop(n, None)
    return out


def compare_threads(ns: list[int], scenario: Callable[[int], Scenario], scenarios: dict) -> list[dict]:
    """The compiled kernels on one thread (NFATC_THREADS=1, the serial kernels) against their parallel
    variants on every thread numba may use (NFATC_THREADS=N), both laws, same worlds, side by side in
    one process.  Only the kernels run in parallel: the neighbour search, the control law's numpy
    parts and the integration stay on one thread, so the step's speed-up is below the kernels'.  And
    the engine evaluates the law in blocks of engine.BLOCK_ROWS rows, fewer than the field's
    compiled.PARALLEL_MIN_ROWS: inside a step the field stays on the serial kernels (the paper's law
    gains nothing by design), the envelope law's filter runs in parallel."""
    from nav_core import engine
    if not compiled.AVAILABLE:
        print("\nthread scaling: numba is not installed, nothing to compare")
        return []
    import numba

    threads = int(numba.config.NUMBA_NUM_THREADS)
    if threads < 2:
        print(f"\nthread scaling: numba may use one thread here (NUMBA_NUM_THREADS=1, {os.cpu_count()} cores), "
              "nothing to compare")
        return []
    serial = {compiled.KERNEL_ENV: "numba", compiled.THREADS_ENV: "1"}
    parallel = {compiled.KERNEL_ENV: "numba", compiled.THREADS_ENV: str(threads)}

    def first_steps() -> dict:
        began = time.perf_counter()
        for law in ("paper", "envelope"):
            small = scenario(min(max(ns), 10_000))    # big enough for the parallel drivers to run
            Simulation(small.world.copy(), small.config.replace(guard=GuardParams(law=law))).step()
        return {"s": time.perf_counter() - began}

    compile_s = with_env(parallel, first_steps)["s"]
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"\nthread scaling: the compiled kernels on 1 thread vs {threads} threads (NFATC_THREADS; "
          f"{os.cpu_count()} cores, numba threading layer {numba.threading_layer()}), same worlds; first parallel "
          f"steps (compile, or load from the cache) {compile_s:.2f} s; load average {load[0]:.2f}")
    print(f"{'N':>8}  {'law':>8}  {'1 thr us':>9}  {'(cpu)':>7}  {f'{threads} thr us':>9}  {'(cpu)':>7}  "
          f"{f'1->{threads} speed-up':>16}  {'cpu ratio':>9}  {'load':>5}")
    out = []
    for n in ns:
        world = scenario(n)
        for law in ("paper", "envelope"):
            case = Scenario(world.world, world.config.replace(guard=GuardParams(law=law)), world.workspace_radius)
            one = with_env(serial, lambda: measure(case, None, **plan(n)))
            many = with_env(parallel, lambda: measure(case, None, **plan(n)))
            row = {"n": n, "law": law, "threads": threads, "one": one, "many": many,
                   "speedup": one["us_per_agent_step"] / many["us_per_agent_step"],
                   "cpu_ratio": many["cpu_us_per_agent_step"] / one["cpu_us_per_agent_step"],
                   "load_average": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
            out.append(row)
            print(f"{n:>8}  {law:>8}  {one['us_per_agent_step']:>9.2f}  {one['cpu_us_per_agent_step']:>7.2f}  "
                  f"{many['us_per_agent_step']:>9.2f}  {many['cpu_us_per_agent_step']:>7.2f}  {row['speedup']:>16.2f}  "
                  f"{row['cpu_ratio']:>9.2f}  {row['load_average'] or float('nan'):>5.2f}", flush=True)
        if n not in (1_000, 10_000):
            scenarios.pop(n, None)
    print(f"  the engine evaluates the law {engine.BLOCK_ROWS} rows at a time and the field's parallel drivers "
          f"start at {compiled.PARALLEL_MIN_ROWS} rows:\n  in a step only the envelope law's filter runs on the "
          "threads (the paper's law: ~1 by design)")
    print("  (cpu) = process CPU time over all threads / N: its ratio shows what the threads add in total;\n"
          "  load = 1-min load average after the row: above ~1 on these cores other work holds the core the second\n"
          "  thread needs (expect ~1x, or below: each parallel region then waits for it to be scheduled)")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="stop at N = 10k")
    parser.add_argument("--json", metavar="OUT", help="write the results as JSON")
    parser.add_argument("--neighbours", type=float, default=10.0, help="mean others within R_s (density)")
    parser.add_argument("--mixed-priority", action="store_true", help="classes 1..3 at random instead of all 1")
    parser.add_argument("--world", choices=("stress", "sector"), default="stress",
                        help="stress: everybody in conflict (default); sector: the server bench's ATC traffic")
    parser.add_argument("--no-naive", action="store_true", help="skip the all-pairs comparison")
    parser.add_argument("--no-law-comparison", action="store_true", help="skip envelope law vs paper's law")
    parser.add_argument("--no-kernel-comparison", action="store_true",
                        help="skip the numpy reference against the compiled (numba) kernels")
    parser.add_argument("--no-thread-scaling", action="store_true",
                        help="skip the compiled kernels on 1 thread against all cores (NFATC_THREADS)")
    parser.add_argument("--thread-scaling-only", action="store_true",
                        help="run only the thread-scaling section")
    args = parser.parse_args(argv)
    if args.thread_scaling_only:
        args.no_naive = args.no_law_comparison = args.no_kernel_comparison = True

    ns = QUICK_NS if args.quick else FULL_NS
    began = time.perf_counter()
    if args.world == "sector":
        print("nav_core step benchmark: the server bench's ATC traffic (random_sector, seed 7, the bundled sector's "
              "density; 5-nm separation, 20-nm sensing, dt 1 s), single thread")
    else:
        print(f"nav_core step benchmark: r={RADIUS} R_s={SENSING_RADIUS} u_d={DESIRED_SPEED} dt={DT} "
              f"d={ARRIVAL_RADIUS}, ~{args.neighbours:g} others within R_s, "
              f"{'classes 1..3' if args.mixed_priority else 'class 1'}, profile aircraft, single thread")
    print(f"python {platform.python_version()}, numpy {np.__version__}, "
          f"scipy {__import__('scipy').__version__}, {platform.machine()}")
    print(f"each world copy runs {ROUND_STEPS} steps (warm-up, then timed) from the initial layout; columns:")
    print("  us/ag-step = median step time / N;  (mean) = mean step time / N, Verlet rebuild steps included;\n"
          "  (cpu) = median process CPU time / N (less sensitive to other load on the machine);\n"
          "  threats = close threat pairs per agent (sim.last_threat_pairs.size / N);  in R_s = others within R_s;\n"
          "  builds = neighbour searches (tree builds or all-pairs matrices) and LoS = loss-of-separation events,\n"
          "  both over all steps run, warm-up included;  limit = share of aircraft on a speed/turn limit at the end")

    scenarios: dict[int, Scenario] = {}

    def scenario(n: int) -> Scenario:
        if n not in scenarios and args.world == "sector":
            scenarios[n] = sector_scenario(n)
        elif n not in scenarios:
            scenarios[n] = build_scenario(n, neighbours=args.neighbours, mixed_priority=args.mixed_priority)
            check_separation(scenarios[n].world.position, 2.0 * RADIUS + MARGIN)
        return scenarios[n]

    rows = []
    if not args.thread_scaling_only:
        print("\ncKDTree + Verlet cache (nav_core as is)")
        print(HEADER)
        for n in ns:
            row = measure(scenario(n), None, **plan(n))
            rows.append(row)
            print(fmt_row(row), flush=True)
            if n != 10_000 and n != 1_000:
                scenarios.pop(n, None)   # keep memory low; 1k and 10k are reused below

    naive_rows = []
    agreement = None
    if not args.no_naive:
        print("\nnaive all-pairs neighbours (dense distance matrix every step, same maths otherwise)")
        print(HEADER + f"  {'tree_ms':>9}  {'naive/tree':>10}  {'(cpu)':>6}")
        tree_by_n = {row["n"]: row for row in rows}
        for n in NAIVE_NS:
            row = measure(scenario(n), AllPairsNeighbours, **naive_plan(n))
            tree = tree_by_n.get(n) or measure(scenario(n), None, **plan(n))
            row["tree_step_ms"] = tree["step_ms"]
            row["naive_over_tree"] = row["step_ms"] / tree["step_ms"]
            row["naive_over_tree_cpu"] = row["cpu_us_per_agent_step"] / tree["cpu_us_per_agent_step"]
            naive_rows.append(row)
            print(fmt_row(row, f"  {tree['step_ms']:>9.2f}  {row['naive_over_tree']:>10.2f}  "
                               f"{row['naive_over_tree_cpu']:>6.2f}"), flush=True)
        agreement = naive_agreement(scenario(NAIVE_NS[1]))
        print(f"agreement: max |q_tree - q_naive| after 5 steps at N={NAIVE_NS[1]}: {agreement:.3g}")

    law_rows = []
    if not args.no_law_comparison:
        print("\nthe envelope law (default for aircraft) against the paper's law (law: paper), same worlds")
        print(f"{'N':>8}  {'paper us':>9}  {'(cpu)':>7}  {'envelope us':>11}  {'(cpu)':>7}  {'envelope/paper':>14}  {'(cpu)':>6}")
        for n in LAW_NS if not args.quick else LAW_NS[:2]:
            world = scenario(n)
            paper = measure(Scenario(world.world, world.config.replace(guard=GuardParams(law="paper")),
                                     world.workspace_radius), None, **plan(n))
            envelope = measure(world, None, **plan(n))
            law_rows.append({"n": n, "paper": paper, "envelope": envelope,
                             "ratio": envelope["us_per_agent_step"] / paper["us_per_agent_step"],
                             "ratio_cpu": envelope["cpu_us_per_agent_step"] / paper["cpu_us_per_agent_step"]})
            print(f"{n:>8}  {paper['us_per_agent_step']:>9.2f}  {paper['cpu_us_per_agent_step']:>7.2f}  "
                  f"{envelope['us_per_agent_step']:>11.2f}  {envelope['cpu_us_per_agent_step']:>7.2f}  "
                  f"{law_rows[-1]['ratio']:>14.2f}  {law_rows[-1]['ratio_cpu']:>6.2f}", flush=True)
            if n not in (1_000, 10_000):
                scenarios.pop(n, None)

    kernel_rows = []
    if not args.no_kernel_comparison:
        kernel_rows = compare_kernels([n for n in LAW_NS if not args.quick or n <= 10_000], scenario, scenarios)

    thread_rows = []
    if not args.no_thread_scaling:
        thread_rows = compare_threads([n for n in LAW_NS if not args.quick or n <= 10_000], scenario, scenarios)

    by_n = {row["n"]: row for row in rows}
    both = 100_000 in by_n and 10_000 in by_n
    ratio = by_n[100_000]["step_ms"] / by_n[10_000]["step_ms"] if both else None
    ratio_mean = by_n[100_000]["step_ms_mean"] / by_n[10_000]["step_ms_mean"] if both else None
    ratio_cpu = (10.0 * by_n[100_000]["cpu_us_per_agent_step"] / by_n[10_000]["cpu_us_per_agent_step"]
                 if both else None)
    us_10k = by_n[10_000]["us_per_agent_step"] if 10_000 in by_n else None
    targets = {
        "us_per_agent_step_at_10k": {"target": TARGET_US_AT_10K, "measured": us_10k,
                                     "met": None if us_10k is None else us_10k <= TARGET_US_AT_10K},
        "compiled_us_per_agent_step_at_10k": {"target": TARGET_US_COMPILED_AT_10K, "measured": us_10k,
                                              "met": None if us_10k is None else us_10k <= TARGET_US_COMPILED_AT_10K},
        "ratio_100k_10k": {"target": TARGET_RATIO_100K_10K, "measured": ratio,
                           "met": None if ratio is None else ratio <= TARGET_RATIO_100K_10K},
    }
    print("\ntargets")
    if us_10k is not None:
        print(f"  us per agent-step at N=10k: {us_10k:.2f}  (target <= {TARGET_US_AT_10K:g})  "
              f"{'met' if targets['us_per_agent_step_at_10k']['met'] else 'NOT met'}  "
              f"(CPU time: {by_n[10_000]['cpu_us_per_agent_step']:.2f})")
        print(f"  the compiled kernel's target: <= {TARGET_US_COMPILED_AT_10K:g}  "
              f"{'met' if targets['compiled_us_per_agent_step_at_10k']['met'] else 'NOT met'}")
    if ratio is not None:
        print(f"  t(100k)/t(10k) per step:    {ratio:.2f}  (target <= {TARGET_RATIO_100K_10K:g}, linear = 10)  "
              f"{'met' if targets['ratio_100k_10k']['met'] else 'NOT met'}")
        print(f"  (same ratio from the mean step times, rebuild steps included: {ratio_mean:.2f}; "
              f"from the median CPU times: {ratio_cpu:.2f})")
    else:
        print("  t(100k)/t(10k): not measured (--quick or --thread-scaling-only)")
    for row in law_rows:
        print(f"  envelope law / paper's law at N={row['n']}: {row['ratio']:.2f} (cpu {row['ratio_cpu']:.2f}; "
              f"issue 7 target <= 1.5: {'met' if row['ratio'] <= 1.5 else 'NOT met'})")
    for row in thread_rows:
        print(f"  {row['law']} law at N={row['n']}: {row['threads']} threads {row['speedup']:.2f}x one thread's "
              f"speed ({row['many']['us_per_agent_step']:.2f} vs {row['one']['us_per_agent_step']:.2f} "
              "us per agent-step)")
    if any(row["arrivals"] for row in rows + naive_rows):
        print("  warning: some aircraft arrived during the timed window")
    elapsed = time.perf_counter() - began
    print(f"\ntotal benchmark time {elapsed:.1f} s")

    if args.json:
        result = {"world": args.world, "rows": rows, "naive_rows": naive_rows, "law_rows": law_rows, "ratio_100k_10k": ratio,
                  "ratio_100k_10k_mean": ratio_mean, "ratio_100k_10k_cpu": ratio_cpu, "targets": targets,
                  "naive_agreement_max_position_diff": agreement, "kernel_rows": kernel_rows,
                  "thread_rows": thread_rows,
                  "settings": {"radius": RADIUS, "sensing_radius": SENSING_RADIUS, "desired_speed": DESIRED_SPEED,
                               "dt": DT, "arrival_radius": ARRIVAL_RADIUS, "neighbours": args.neighbours,
                               "mixed_priority": args.mixed_priority, "quick": args.quick, "seed": SEED,
                               "numpy": np.__version__, "python": platform.python_version()},
                  "elapsed_s": elapsed}
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump(result, out, indent=2)
            out.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
