"""numpy vs numba (nav_core.compiled) on the two hot kernels, per call and per pair.

    python bench/kernel_bench.py [--quick] [--no-compile-time] [--no-threads]

Kernels:
  field        field_kernel_xy: Phi_i, grad_i (and per pair the weight of dPhi_i/dq_j)
  field+rate   field_kernel_xy + other_rate + field_rate, as the paper's law uses them per step
  filter       resolution.nearest_approach (the safety filter's geometry), K candidates per pair
  violations   resolution.reduce_violations (the full search's scoring: geometry + per-row reduction),
               numpy against the fused compiled.reduce_violations; the note gives the present path
               with NFATC_KERNEL=numba before the fused kernel (compiled geometry, numpy reduction)

at 1e3, 1e4, 1e5 and 1e6 pairs (about 8 pairs per owner row; the filter has 4 pairs per row and
K = 16 candidates, 1e6 pairs at K = 2, the first pass's shape; violations 4 pairs per row, every row
with one at least, K = 36 candidates, the full search's shape, up to 1e5 pairs).  Then the compiled
kernels on one thread against their parallel variants (NFATC_THREADS = all the threads numba may use;
the same values bit for bit), and the first-call compile time (a fresh numba cache directory) and the
load time from that cache, each in a fresh subprocess, for the serial kernels and for the parallel
variants.
Every loop is bounded (at most REPEATS calls or TARGET_TIME s per case); the whole run takes about a
minute on one core.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nav_core import NFParams, compiled, resolution  # noqa: E402
from nav_core import field as nf  # noqa: E402
from nav_core.envelope import RowEnvelope  # noqa: E402

REPEATS = 30          # calls per case at most
TARGET_TIME = 1.0     # s per case and kernel at most (after the first call)
PAIRS_PER_ROW = 8
FILTER_PAIRS_PER_ROW = 4
CANDIDATES = 16
SEARCH_CANDIDATES = 36   # the full search: 32 headings + 4 fine offsets
VIOLATION_SIZES = (1_000, 10_000, 100_000)


def timed(call, repeats: int = REPEATS, budget: float = TARGET_TIME) -> float:
    """Best time per call (s): one warm-up call, then up to ``repeats`` calls within ``budget`` s."""
    call()
    best = np.inf
    start = time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - t0)
        if time.perf_counter() - start > budget:
            break
    return best


def field_case(P: int, seed: int = 0) -> tuple[tuple, NFParams, tuple]:
    """Rows and owner-sorted pairs within R_s, like a dense sector."""
    rng = np.random.default_rng(seed)
    M = max(1, P // PAIRS_PER_ROW)
    params = NFParams(workspace_radius=100.0, sensing_radius=8.0, k=4.0)
    rho = np.sqrt(rng.random(M)) * 95.0
    ang = rng.uniform(-np.pi, np.pi, M)
    px, py = rho * np.cos(ang), rho * np.sin(ang)
    tx, ty = rng.uniform(-90, 90, (2, M))
    radius = rng.uniform(0.5, 1.5, M)
    counts = rng.multinomial(P, np.full(M, 1.0 / M))
    owner = np.repeat(np.arange(M), counts).astype(np.int64)
    slot = np.arange(P, dtype=np.int64) - (np.cumsum(counts) - counts).repeat(counts)
    radius_sum = radius[owner] + rng.uniform(0.5, 1.5, P)
    dist = rng.uniform(radius_sum + 0.1, params.sensing_radius)
    theta = rng.uniform(-np.pi, np.pi, P)
    dx, dy = dist * np.cos(theta), dist * np.sin(theta)
    args = (px, py, tx, ty, radius, owner, slot, int(counts.max()), dx, dy, radius_sum)
    motion = (rng.normal(0, 1, M), rng.normal(0, 1, M), rng.normal(0, 1, P), rng.normal(0, 1, P),
              rng.normal(0, 1, P), rng.normal(0, 1, P))
    return args, params, (counts, dx * dx + dy * dy, motion)


def field_calls(P: int):
    args, params, (counts, dist2, (vx, vy, vjx, vjy, dvx, dvy)) = field_case(P)

    def numpy_field():
        return nf.field_kernel_xy_numpy(*args, params, dist2=dist2, counts=counts)

    def numba_field():
        forward = compiled.field_forward(*args[:7], *args[8:], params, dist2=dist2)
        return nf.FieldResult(phi=forward["phi"], grad=forward["grad"], obstacle_product=forward["state"][0],
                              boundary=forward["state"][3], primal=nf._CompiledPrimal(forward, args[5]))

    def with_rate(kernel, rate):
        def call():
            result = kernel()
            result.other_rate(vjx, vjy)
            return rate(result, params, vx, vy, dvx, dvy)
        return call

    return ((numpy_field, numba_field),
            (with_rate(numpy_field, nf.field_rate_numpy), with_rate(numba_field, nf.field_rate)))


def filter_case(P: int, K: int, seed: int = 1) -> tuple:
    rng = np.random.default_rng(seed)
    R = max(1, P // FILTER_PAIRS_PER_ROW)
    heading = rng.uniform(-np.pi, np.pi, R)
    speed = rng.uniform(120, 250, R)
    env = RowEnvelope(speed_min=np.full(R, 100.0), speed_max=np.full(R, 280.0), accel=np.full(R, 1.0),
                      decel=np.full(R, 1.5), bank=np.full(R, np.nan), turn_cap=np.full(R, 0.05),
                      forward_only=np.ones(R, bool), gravity=None, roll_time=4.0)
    horizon = rng.uniform(60, 240, R)
    cand_heading = heading[:, None] + np.linspace(-np.pi, np.pi, K, endpoint=False)[None, :]
    cand_speed = np.full((R, K), 200.0)
    own = resolution._own_path(heading, speed, env.turn_cap, cand_heading, cand_speed, env, horizon, np.arange(R),
                               rng.normal(0, 0.01, R))
    owner = np.sort(rng.integers(0, R, P))
    dist = rng.uniform(2000, 40000, P)
    theta = rng.uniform(-np.pi, np.pi, P)
    vjx, vjy = rng.normal(0, 200, (2, P))
    need2 = np.full(P, 9260.0**2)
    reciprocal = rng.random(P) < 0.5
    velocity = (speed * np.cos(heading), speed * np.sin(heading))
    turn = np.where(rng.random(P) < 0.3, rng.normal(0, 0.03, P), 0.0)
    threat_turn = (rng.uniform(-np.pi, np.pi, P), rng.uniform(120, 250, P), turn)
    return (own, owner, dist * np.cos(theta), dist * np.sin(theta), vjx, vjy, need2, reciprocal, velocity,
            threat_turn)


def filter_calls(P: int, K: int):
    case = filter_case(P, K)
    return (lambda: resolution.nearest_approach(*case)), (lambda: compiled.nearest_approach(*case))


def violations_case(P: int, K: int, seed: int = 2) -> tuple:
    """reduce_violations' arguments: rows of >= 1 owner-sorted pairs (4 on average), candidate headings
    all round, threats straight and turning, half the pairs reciprocal, a third firm."""
    rng = np.random.default_rng(seed)
    R = max(1, P // FILTER_PAIRS_PER_ROW)
    counts = 1 + rng.multinomial(P - R, np.full(R, 1.0 / R))
    heading = rng.uniform(-np.pi, np.pi, R)
    speed = rng.uniform(120, 250, R)
    env = RowEnvelope(speed_min=np.full(R, 100.0), speed_max=np.full(R, 280.0), accel=np.full(R, 1.0),
                      decel=np.full(R, 1.5), bank=np.full(R, np.nan), turn_cap=np.full(R, 0.05),
                      forward_only=np.ones(R, bool), gravity=None, roll_time=4.0)
    horizon = rng.uniform(60, 240, R)
    cand_heading = heading[:, None] + np.linspace(-np.pi, np.pi, K, endpoint=False)[None, :]
    cand_speed = np.full((R, K), 200.0)
    own = resolution._own_path(heading, speed, env.turn_cap, cand_heading, cand_speed, env, horizon, np.arange(R),
                               rng.normal(0, 0.01, R))
    owner = np.repeat(np.arange(R), counts).astype(np.int64)
    starts = (np.cumsum(counts) - counts).astype(np.int64)
    dist = rng.uniform(2000, 40000, P)
    theta = rng.uniform(-np.pi, np.pi, P)
    vjx, vjy = rng.normal(0, 200, (2, P))
    separation = np.full(P, 9260.0)
    need = 1.1 * separation
    firm = rng.random(P) < 0.3
    reciprocal = rng.random(P) < 0.5
    velocity = (speed * np.cos(heading), speed * np.sin(heading))
    turn = np.where(rng.random(P) < 0.3, rng.normal(0, 0.03, P), 0.0)
    threat_turn = (rng.uniform(-np.pi, np.pi, P), rng.uniform(120, 250, P), turn)
    return (own, owner, starts, dist * np.cos(theta), dist * np.sin(theta), vjx, vjy, need, separation,
            horizon[owner], firm, reciprocal, velocity, threat_turn)


def on_kernel(kernel: str, call):
    """call() with NFATC_KERNEL=kernel (resolution.reduce_violations picks its geometry by it)."""
    def run():
        saved = os.environ.get(compiled.KERNEL_ENV)
        os.environ[compiled.KERNEL_ENV] = kernel
        try:
            return call()
        finally:
            if saved is None:
                os.environ.pop(compiled.KERNEL_ENV, None)
            else:
                os.environ[compiled.KERNEL_ENV] = saved
    return run


def violations_calls(P: int, K: int):
    case = violations_case(P, K)
    return (on_kernel("numpy", lambda: resolution.reduce_violations(*case)),
            on_kernel("numba", lambda: resolution.reduce_violations(*case)),
            lambda: compiled.reduce_violations(*case))


def row(kernel: str, P: int, t_np: float, t_nb: float, note: str = "") -> str:
    return (f"{kernel:<12} {P:>9,d} {t_np * 1e3:>11.3f} {t_nb * 1e3:>11.3f} {t_np / P * 1e9:>10.1f} "
            f"{t_nb / P * 1e9:>10.1f} {t_np / t_nb:>7.1f}x  {note}")


COMPILE_SCRIPT = """
import sys, time
sys.path.insert(0, {root!r})
par = {parallel!r}                              # True: the parallel variants (NFATC_THREADS > 1)
t0 = time.perf_counter()
import numpy as np
from nav_core import NFParams, compiled
t1 = time.perf_counter()
compiled.ensure_compiled(parallel=par)          # imports numba, wraps the kernels in njit
t2 = time.perf_counter()
p = NFParams(workspace_radius=20.0, sensing_radius=3.0)
x = np.array([0.0, 1.0]); o = np.array([0, 1]); s = np.zeros(2, dtype=np.int64)
f = compiled.field_forward(x, x, x, x, np.full(2, 0.3), o, s, x - 0.5, x + 0.5, np.full(2, 0.6), p, parallel=par)
compiled.other_rate(f, x, x, parallel=par)
compiled.field_rate(f, p, x, x, x, x, parallel=par)
t3 = time.perf_counter()
own = (np.ones((2, 1)), np.ones((2, 1)), np.ones((2, 1)), (np.ones((2, 1)), np.ones((2, 1))),
       (np.ones((2, 1)), np.ones((2, 1))), np.ones((2, 1)), np.ones((2, 1)))
compiled.nearest_approach(own, o, x, x, x, x, x, o > 0, (x, x), (x, x, x), parallel=par)
compiled.nearest_approach(own, o, x, x, x, x, x, parallel=par)
starts = np.array([0, 1])
compiled.reduce_violations(own, o, starts, x, x, x, x, x + 1, x + 1, x + 1, o > 0, o > 0, (x, x), (x, x, x),
                           parallel=par)
t4 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, t4 - t3)
"""


def compile_times(threads: int) -> list[tuple[str, tuple[float, ...]]]:
    """(import nav_core, import numba, field kernels' first call, filter kernels' first call) in a fresh
    process each, one fresh numba cache directory for all: the serial kernels with the cache empty
    (compiles), then loaded from it; then (threads > 1) the parallel variants compiled (their serial
    per-block helpers are in the cache by then), then loaded."""
    runs = [("serial, empty cache (compile)", False), ("serial, cached (load)", False)]
    if threads > 1:
        runs += [(f"parallel x{threads}, compile", True), (f"parallel x{threads}, cached (load)", True)]
    out = []
    with tempfile.TemporaryDirectory(prefix="nfatc-numba-cache-") as cache:
        for label, parallel in runs:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache, NFATC_KERNEL="numba",
                       NFATC_THREADS=str(threads if parallel else 1))
            done = subprocess.run([sys.executable, "-c", COMPILE_SCRIPT.format(root=str(ROOT), parallel=parallel)],
                                  env=env, capture_output=True, text=True, timeout=600, check=True)
            out.append((label, tuple(float(v) for v in done.stdout.split())))
    return out


def thread_rows(sizes: list[int], threads: int) -> None:
    """The compiled kernels on one thread against their parallel variants on ``threads`` threads (the
    same calls, parallel=False / True; the values are the same bit for bit)."""
    print(f"\nparallel variants: {threads} threads (NFATC_THREADS={threads}) against one, best of up to {REPEATS} "
          f"calls; load average {os.getloadavg()[0]:.2f}")
    print(f"{'kernel':<12} {'pairs':>9} {'1 thr ms':>11} {f'{threads} thr ms':>11} {'speed-up':>9}")
    saved = os.environ.get(compiled.THREADS_ENV)
    os.environ[compiled.THREADS_ENV] = str(threads)
    try:
        for P in sizes:
            args, params, (counts, dist2, (vx, vy, vjx, vjy, dvx, dvy)) = field_case(P)

            def field_rate(parallel):
                def call():
                    f = compiled.field_forward(*args[:7], *args[8:], params, dist2=dist2, parallel=parallel)
                    compiled.other_rate(f, vjx, vjy, parallel=parallel)
                    return compiled.field_rate(f, params, vx, vy, dvx, dvy, parallel=parallel)
                return call

            K = CANDIDATES if P < 1_000_000 else 2
            filt = filter_case(P, K)
            cases = [("field+rate", field_rate(False), field_rate(True), ""),
                     ("filter", lambda: compiled.nearest_approach(*filt, parallel=False),
                      lambda: compiled.nearest_approach(*filt, parallel=True), f"K={K}")]
            if P in VIOLATION_SIZES:
                viol = violations_case(P, SEARCH_CANDIDATES)
                cases.append(("violations", lambda: compiled.reduce_violations(*viol, parallel=False),
                              lambda: compiled.reduce_violations(*viol, parallel=True), f"K={SEARCH_CANDIDATES}"))
            for name, one, many, note in cases:
                t1, tn = timed(one), timed(many)
                print(f"{name:<12} {P:>9,d} {t1 * 1e3:>11.3f} {tn * 1e3:>11.3f} {t1 / tn:>8.2f}x  {note}", flush=True)
    finally:
        if saved is None:
            os.environ.pop(compiled.THREADS_ENV, None)
        else:
            os.environ[compiled.THREADS_ENV] = saved


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only 1e3 and 1e4 pairs")
    parser.add_argument("--no-compile-time", action="store_true", help="skip the compile/cache subprocesses")
    parser.add_argument("--no-threads", action="store_true", help="skip the parallel variants (NFATC_THREADS)")
    args = parser.parse_args()
    if not compiled.AVAILABLE:
        sys.exit("numba is not installed: nothing to compare")
    import numba
    threads = 1 if args.no_threads else int(numba.config.NUMBA_NUM_THREADS)
    compiled.ensure_compiled(parallel=threads > 1)
    sizes = [1_000, 10_000] if args.quick else [1_000, 10_000, 100_000, 1_000_000]
    print(f"numpy {np.__version__}, numba {__import__('numba').__version__}; best of up to {REPEATS} calls "
          f"(<= {TARGET_TIME:.0f} s per case)")
    print(f"{'kernel':<12} {'pairs':>9} {'numpy ms':>11} {'numba ms':>11} {'np ns/pr':>10} {'nb ns/pr':>10} "
          f"{'ratio':>8}")
    for P in sizes:
        (np_field, nb_field), (np_rate, nb_rate) = field_calls(P)
        print(row("field", P, timed(np_field), timed(nb_field)))
        print(row("field+rate", P, timed(np_rate), timed(nb_rate)))
        K = CANDIDATES if P < 1_000_000 else 2
        np_filter, nb_filter = filter_calls(P, K)
        t_np, t_nb = timed(np_filter, repeats=REPEATS if P * K < 2e6 else 3), timed(nb_filter)
        print(row("filter", P, t_np, t_nb, f"K={K} ({P * K:,d} pair-candidates)"))
        if P in VIOLATION_SIZES:
            K = SEARCH_CANDIDATES
            np_viol, mixed_viol, nb_viol = violations_calls(P, K)
            small = P * K < 2e6
            t_np, t_mixed = timed(np_viol, repeats=REPEATS if small else 3), timed(mixed_viol, repeats=REPEATS if small else 3)
            t_nb = timed(nb_viol)
            print(row("violations", P, t_np, t_nb, f"K={K}; compiled geometry + numpy reduction {t_mixed * 1e3:.3f} ms "
                                                   f"({t_mixed / t_nb:.1f}x the fused)"))
        sys.stdout.flush()
    if threads > 1:
        thread_rows(sizes, threads)
    elif not args.no_threads:
        print("\nparallel variants: numba may use one thread here (NUMBA_NUM_THREADS=1), nothing to compare")
    if not args.no_compile_time:
        print()
        for label, (imp, numba_t, field_t, filter_t) in compile_times(threads):
            print(f"first call, {label:<30}: field+rate {field_t:6.2f} s, filter + violations {filter_t:6.2f} s, "
                  f"total {field_t + filter_t:6.2f} s  (fresh process; import nav_core {imp:.2f} s, "
                  f"import numba {numba_t:.2f} s)")


if __name__ == "__main__":
    main()
