"""Compiled (numba) equivalents of the two hot numpy kernels, kept beside the numpy reference.

Owns:
  * the kernel selection, :func:`kernel_name`: ``NFATC_KERNEL=numpy|numba`` (unset: numba when it can
    be imported, numpy otherwise; an explicit ``numba`` without numba is an error), and the threads of
    the compiled kernels, :func:`thread_count`: ``NFATC_THREADS`` (unset or 1: the serial kernels;
    N > 1: their parallel variants on N threads; 0 or ``auto``: all cores).  Both are read at every
    call, so either can be changed in-process;
  * the field (the compiled side of ``nav_core.field``): :func:`field_forward` (Phi_i, grad_i, the
    per-pair weight of dPhi_i/dq_j and the per-row intermediates), :func:`field_rate` (the exact time
    derivative of grad_i, forward mode) and :func:`other_rate` (sum_j dPhi_i/dq_j . v_j);
  * the envelope law's per-row and per-pair arithmetic around the filter (the compiled side of
    ``nav_core.resolution``, each with the reference's signature and values): :func:`predicted_offsets`
    (the field's predicted geometry), :func:`own_path` (``resolution._own_path``, the own motion under
    each candidate) and :func:`command_cost` (``resolution._command_cost``, a candidate's cost before
    its violations);
  * the filter geometry (the compiled side of ``nav_core.resolution``): :func:`nearest_approach`, the
    same signature and return value as ``resolution.nearest_approach`` (with ``breach_time`` and
    ``_threat_displacement`` fused in), and :func:`reduce_violations`, the same as
    ``resolution.reduce_violations`` fused: per row, pair by pair, a loop over the candidates without
    branches (so it compiles to vector instructions; the threat's displacements once per distinct
    time) reduced straight into the (rows, K) Violations, with no (P, K) arrays.  Its sum of
    penalties is np.add.reduceat's, which is not a running sum: numpy 2 adds the run's first term to
    the pairwise sum of the rest (8 interleaved accumulators, split beyond 128 terms); ``_reduceat_sum``
    does the same, so the reduction agrees bit for bit.

The numpy code stays the reference: every formula here is the numpy one, written per element in
the same order of operations (fastmath off, no reassociation, sums in pair order).  The field's
per-row powers (N^k, D^(-1/k), and N^(k-1) in the rate) are computed by numpy itself, with the
reference's expressions, between the compiled passes: numpy's pow is SIMD code that differs from the
C library's (numba's) by an ulp in a few % of values, which closed-loop runs amplify.  So the field
agrees with numpy bit for bit, and the filter too wherever numpy and the C library compute sin/cos
alike (tests/test_compiled.py flies every bundled scenario on both kernels).  The field kernels make
one fused pass per owner over its run of pairs (pairs sorted by owner, slot = position in the run;
anything else falls back to numpy), with no per-pair temporaries beyond scratch of the widest row,
then numpy's powers per row, then a pass per row for Phi_i and grad_i.

Every kernel is a per-block function (rows lo..hi, or pairs lo..hi) called once over everything by the
serial driver, or from a ``numba.prange`` over blocks by the parallel driver (``*_par``,
``njit(parallel=True)``): each block writes only its own rows' (owners') output slots and runs the
same code in the same order, so the parallel results are bit-identical to the serial ones whatever
the block sizes or the threads.  Small calls run the serial driver (the field under
PARALLEL_MIN_ROWS rows, the filter under two blocks: thread wake-ups would cost more than they save),
and the threads wait passively (OMP_WAIT_POLICY=PASSIVE unless set; see ensure_compiled).

numba is imported lazily, on the first use of a compiled kernel (``import nav_core`` stays fast and
works without numba: then ``AVAILABLE`` is False and everything runs on numpy).  The kernels below
are plain Python functions until :func:`ensure_compiled` wraps them in ``numba.njit(cache=True)``
(the parallel drivers only once NFATC_THREADS asks for them); the compiled machine code is cached on
disk, so only the first process pays the compile time.
"""

from __future__ import annotations

import math
import os
import threading
from typing import Any

import numpy as np

KERNEL_ENV = "NFATC_KERNEL"
KERNELS = ("numpy", "numba")
THREADS_ENV = "NFATC_THREADS"

# work per block of the parallel drivers (any size gives the same values; these only balance the
# threads against the per-block overhead): field rows, pairs of the run check, and pair-candidate
# evaluations of the filter (its blocks of pairs, or of rows, hold about this many)
BLOCK_ROWS = 64
BLOCK_PAIRS = 2048
BLOCK_WORK = 4096
# the field runs its parallel drivers from this many rows on, the filter from two blocks on.  A field
# call launches five parallel regions for ~0.3 us of work per row, and waking a sleeping thread costs
# ~100 us on an idle VM core (passive waiting, below): measured on 2 idle cores, field + rates on two
# threads ran 0.45x one thread's speed at 1.25k rows, 1.1x at 12.5k, 1.6x at 125k; the filter (us of
# work per pair) 1.5x at 250 rows and 1.9x from 2.5k rows on
PARALLEL_MIN_ROWS = 8192

# the numpy code's constants, repeated so this module needs neither field.py nor resolution.py
CONTACT_TOLERANCE = 1e-12          # field.CONTACT_TOLERANCE
THREAT_TURN_MEMORY = 20.0          # resolution.THREAT_TURN_MEMORY
TURNING_RATE = 1e-9                # resolution._threat_displacement: |w_j| above this turns

# rows of the per-row state the forward kernel hands to the rate kernel (and to FieldResult.primal)
ROW_STATE = ("G", "dGx", "dGy", "beta", "dbeta_coef", "y", "band_scale", "in_band", "ox", "oy", "gamma",
             "f", "df", "N", "A", "D", "D_pow_m1", "a_N", "a_A", "a_G", "a_beta", "valid")
(_G, _DGX, _DGY, _BETA, _DBETA, _Y, _BAND, _INBAND, _OX, _OY, _GAMMA, _F, _DF, _N, _A, _D, _DPM1, _AN, _AA,
 _AG, _ABETA, _VALID) = range(len(ROW_STATE))
_NSTATE = len(ROW_STATE)

prange = range     # the parallel drivers' loop over blocks; numba.prange once they are compiled

_lock = threading.Lock()
_numba_status: dict[str, Any] = {"tried": False, "available": False, "error": None}


def _import_numba() -> bool:
    """Try numba once; remember why it failed."""
    if not _numba_status["tried"]:
        with _lock:
            if not _numba_status["tried"]:
                try:
                    import numba  # noqa: F401
                    _numba_status["available"] = True
                except Exception as exc:  # ImportError, or a numba built for another numpy
                    _numba_status["error"] = f"{type(exc).__name__}: {exc}"
                _numba_status["tried"] = True
    return bool(_numba_status["available"])


def __getattr__(name: str) -> Any:
    if name == "AVAILABLE":       # PEP 562: resolved (and numba imported) only when asked for
        return _import_numba()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def kernel_name() -> str:
    """The kernel selected by NFATC_KERNEL: "numpy" or "numba" (unset or empty: numba if importable)."""
    value = os.environ.get(KERNEL_ENV, "").strip().lower()
    if value == "numpy":
        return "numpy"
    if value == "numba":
        if not _import_numba():
            raise RuntimeError(f"{KERNEL_ENV}=numba, but numba cannot be imported ({_numba_status['error']}); "
                               f"install numba or set {KERNEL_ENV}=numpy")
        return "numba"
    if value:
        raise ValueError(f"{KERNEL_ENV} must be one of {', '.join(KERNELS)} (or unset), not {value!r}")
    return "numba" if _import_numba() else "numpy"


def _max_threads() -> int:
    """The most threads the parallel kernels can use: numba's NUMBA_NUM_THREADS (the cores this process
    may run on, unless set lower), os.cpu_count() when numba is missing."""
    if _import_numba():
        import numba
        return int(numba.config.NUMBA_NUM_THREADS)
    return os.cpu_count() or 1


def thread_count() -> int:
    """The threads selected by NFATC_THREADS for the compiled kernels: unset, empty or 1: 1 (the serial
    kernels); N > 1: the parallel variants on N threads; 0 or auto: all the cores numba may use.
    Ignored by the numpy kernels."""
    value = os.environ.get(THREADS_ENV, "").strip().lower()
    if value in ("", "1"):
        return 1
    if value in ("0", "auto"):
        return _max_threads()
    threads = int(value) if value.isascii() and value.isdigit() else -1
    if threads < 1:
        raise ValueError(f"{THREADS_ENV} must be a number of threads >= 1, or 0 or auto (all cores) "
                         f"(or unset: 1), not {value!r}")
    limit = _max_threads()
    if threads > limit:
        raise ValueError(f"{THREADS_ENV}={threads}, but numba can run at most {limit} threads here "
                         f"(NUMBA_NUM_THREADS); set {THREADS_ENV} to at most {limit}, or auto")
    return threads


def use_compiled() -> bool:
    """True when the compiled kernels are selected (and compiled, or loaded from the cache); checks
    NFATC_THREADS too (a bad value is an error here, not at the first parallel call)."""
    if kernel_name() != "numba":
        return False
    ensure_compiled(parallel=thread_count() > 1)
    return True


# ------------------------------------------------------------------------------------------------------
# Kernels: plain Python until ensure_compiled() turns every name in _KERNELS into a numba dispatcher.
# Helpers first: a kernel resolves its callees' global names when it is compiled.
# ------------------------------------------------------------------------------------------------------

def _np_min(a, b):
    """np.minimum: NaN wins."""
    if a != a or b != b:
        return a + b
    return a if a <= b else b


def _np_max(a, b):
    """np.maximum: NaN wins."""
    if a != a or b != b:
        return a + b
    return a if a >= b else b


def _runs_block(owner, slot, rows, lo, hi, start, count):
    """Check pairs lo..hi-1 against the layout the kernels need (pairs sorted by owner, each owner in
    one run, slot = position in the run) and record every run's start and length (each written by the
    one pair that opens or closes the run); False at the first pair out of that layout."""
    P = owner.shape[0]
    for p in range(lo, hi):
        r = owner[p]
        if r < 0 or r >= rows:
            return False
        if p == 0 or r != owner[p - 1]:          # a run opens here: a later owner, slot 0
            if p > 0 and r < owner[p - 1]:
                return False
            if slot[p] != 0:
                return False
            start[r] = p
        elif slot[p] != slot[p - 1] + 1:
            return False
        if p == P - 1 or owner[p + 1] != r:      # the run closes here
            count[r] = slot[p] + 1
    return True


def _row_runs(owner, slot, rows):
    """(ok, start, count) of every row's run of pairs; ok is False unless the pairs are sorted by
    owner and slot is the position in the run (the layout the numpy products assume)."""
    start = np.zeros(rows, dtype=np.int64)
    count = np.zeros(rows, dtype=np.int64)
    ok = _runs_block(owner, slot, rows, 0, owner.shape[0], start, count)
    return ok, start, count


def _row_runs_par(owner, slot, rows, block):
    """_row_runs over blocks of ``block`` pairs in parallel (the same start and count)."""
    start = np.zeros(rows, dtype=np.int64)
    count = np.zeros(rows, dtype=np.int64)
    P = owner.shape[0]
    blocks = (P + block - 1) // block
    good = np.empty(blocks, dtype=np.bool_)
    for b in prange(blocks):
        good[b] = _runs_block(owner, slot, rows, b * block, min(P, (b + 1) * block), start, count)
    ok = True
    for b in range(blocks):
        ok = ok and good[b]
    return ok, start, count


def _pair_terms(p, dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2):
    """x, inv_scale of pair p:  beta_ij = |q_i - q_j|^2 - r_ij^2,  x = beta_ij / (R_s^2 - r_ij^2),
    clamped to 0 at contact (then g_ij = L(0) = 0)."""
    rij = radius_sum[p] + buffer if buffer != 0.0 else radius_sum[p]     # r_ij (+ separation buffer)
    rij2 = rij * rij
    inv_scale = 1.0 / (Rs2 - rij2)                                         # 1 / (R_s^2 - r_ij^2)
    if has_dist2:
        x = dist2[p] - rij2
    else:
        x = (dx[p] * dx[p] + dy[p] * dy[p]) - rij2
    x *= inv_scale
    if x < CONTACT_TOLERANCE:
        x = 0.0
    return x, inv_scale


def _forward_block(lo, hi, start, count, px, py, tx, ty, radius, dx, dy, radius_sum, dist2, has_dist2, buffer,
                   Rs2, Rw, band_outer2, ts2, X, Y, cf2, cf3, cdf1, cdf2, weight, state):
    """Rows lo..hi-1, first pass: per row one fused pass over its run of pairs (G_i, grad G_i and per
    pair weight = loo_ij coef_ij), then the boundary, the target and the cooperation, up to N_i and
    A_i = G_i beta_i (state rows _G .. _A).  Writes only the rows' state columns and their runs'
    weights; scratch of the block's widest run."""
    width = 0
    for r in range(lo, hi):
        width = max(width, count[r])
    g_run = np.empty(width)          # g_ij of the run
    coef_run = np.empty(width)       # dg_ij/dq_i = coef (q_i - q_j)
    before = np.empty(width)         # prod of the owner's earlier slots
    for r in range(lo, hi):
        s0 = start[r]
        n = count[r]
        # --- obstacle functions: g_ij = L(x), L(x) = x^3 - 3x^2 + 3x;  L'(x) = 3 (1-x)^2 ------------
        running = 1.0
        for i in range(n):
            x, inv_scale = _pair_terms(s0 + i, dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2)
            g = x * (x * (x - 3.0) + 3.0)
            one_minus = 1.0 - x
            dL = 3.0 * one_minus * one_minus
            g_run[i] = g
            coef_run[i] = (2.0 * dL) * inv_scale     # L'(x) 2 / (R_s^2 - r_ij^2)
            before[i] = running
            running *= g
        G = running                                  # G_i = prod_j g_ij (1 with no pairs)
        # --- leave-one-out products loo_ij = prod_{l != j} g_il (never a division) -------------------
        after = 1.0
        for i in range(n - 1, -1, -1):
            weight[s0 + i] = (before[i] * after) * coef_run[i]
            after *= g_run[i]
        dGx = 0.0
        dGy = 0.0
        for i in range(n):                           # grad G_i = sum_j loo_ij coef_ij (q_i - q_j), in pair order
            p = s0 + i
            dGx += weight[p] * dx[p]
            dGy += weight[p] * dy[p]
        # --- workspace boundary beta_i ---------------------------------------------------------------
        # b0 = (R_w - r_i)^2 - |q_i|^2;  beta_i = L(b0 / ((R_w - r_i)^2 - (R_w - R_s)^2)) if |q_i| > R_w - R_s
        qx = px[r]
        qy = py[r]
        inner = Rw - radius[r]
        inner2 = inner * inner
        rho2 = qx * qx + qy * qy
        band_scale = inner2 - band_outer2
        y = (inner2 - rho2) / band_scale
        if y < CONTACT_TOLERANCE:
            y = 0.0
        in_band = rho2 > band_outer2
        if in_band:
            one_minus = 1.0 - y
            beta = y * (y * (y - 3.0) + 3.0)
            dbeta_coef = (3.0 * one_minus * one_minus) * (-2.0 / band_scale)
        else:
            beta = 1.0
            dbeta_coef = 0.0
        # --- target gamma_i = |q_i - q_di|^2 / R_w^2 and cooperation f_i(G) --------------------------
        ox = qx - tx[r]
        oy = qy - ty[r]
        gamma = (ox * ox + oy * oy) / ts2
        if G <= X:
            f = Y - cf2 * G * G + cf3 * G * G * G    # f = Y - 3Y/X^2 G^2 + 2Y/X^3 G^3
            df = cdf1 * G + cdf2 * G * G             # f' = -6Y/X^2 G + 6Y/X^3 G^2
        else:
            f = 0.0
            df = 0.0
        state[_G, r] = G
        state[_DGX, r] = dGx
        state[_DGY, r] = dGy
        state[_BETA, r] = beta
        state[_DBETA, r] = dbeta_coef
        state[_Y, r] = y
        state[_BAND, r] = band_scale
        state[_INBAND, r] = 1.0 if in_band else 0.0
        state[_OX, r] = ox
        state[_OY, r] = oy
        state[_GAMMA, r] = gamma
        state[_F, r] = f
        state[_DF, r] = df
        state[_N, r] = gamma + f                     # N = gamma + f
        state[_A, r] = G * beta                      # A = G beta


def _finish_block(lo, hi, px, py, D, D_pow, neg_inv_k, dgamma, state, phi, grad):
    """Rows lo..hi-1, second pass: Phi_i = N / (N^k + G beta)^(1/k) and grad_i from the first pass's
    state and, computed by numpy between the passes exactly as the reference computes them,
    D = N^k + A and D_pow = where(D > 0, D, 1)^(-1/k)."""
    for r in range(lo, hi):
        qx = px[r]
        qy = py[r]
        G = state[_G, r]
        beta = state[_BETA, r]
        dbeta_coef = state[_DBETA, r]
        ox = state[_OX, r]
        oy = state[_OY, r]
        df = state[_DF, r]
        N = state[_N, r]
        A = state[_A, r]
        Dr = D[r]
        valid = Dr > 0.0
        D_safe = Dr if valid else 1.0
        Dp = D_pow[r]
        phi[r] = 1.0 if A <= 0.0 else N * Dp
        D_pow_m1 = Dp / D_safe                       # D^(-1/k - 1)
        a_N = D_pow_m1 * A                           # dPhi/dN = G beta D^(-1/k-1)
        a_A = neg_inv_k * N * D_pow_m1               # dPhi/d(G beta)
        if valid:
            a_G = a_N * df + a_A * beta
            a_beta = a_A * G
        else:
            a_G = 0.0
            a_beta = 0.0
            a_N = 0.0
        grad[r, 0] = a_N * dgamma * ox + a_G * state[_DGX, r] + a_beta * dbeta_coef * qx
        grad[r, 1] = a_N * dgamma * oy + a_G * state[_DGY, r] + a_beta * dbeta_coef * qy
        state[_D, r] = D_safe
        state[_DPM1, r] = D_pow_m1
        state[_AN, r] = a_N
        state[_AA, r] = a_A
        state[_AG, r] = a_G
        state[_ABETA, r] = a_beta
        state[_VALID, r] = 1.0 if valid else 0.0


def _field_forward(px, py, tx, ty, radius, owner, slot, dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2, Rw,
                   band_outer2, ts2, X, Y, cf2, cf3, cdf1, cdf2):
    """First pass over every row (_forward_block): ok, state (rows _G .. _A filled), weight per pair, the
    row runs (start, count); ok False when the pairs are not laid out in owner runs."""
    rows = px.shape[0]
    ok, start, count = _row_runs(owner, slot, rows)
    state = np.empty((_NSTATE, rows))
    weight = np.empty(owner.shape[0])
    if ok:
        _forward_block(0, rows, start, count, px, py, tx, ty, radius, dx, dy, radius_sum, dist2, has_dist2, buffer,
                       Rs2, Rw, band_outer2, ts2, X, Y, cf2, cf3, cdf1, cdf2, weight, state)
    return ok, state, weight, start, count


def _field_forward_par(px, py, tx, ty, radius, owner, slot, dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2, Rw,
                       band_outer2, ts2, X, Y, cf2, cf3, cdf1, cdf2, block_rows, block_pairs):
    """_field_forward in parallel: the run check over blocks of pairs, the rows over blocks of owners
    (each block writes only its rows' state and its runs' weights; the same per-row code and order)."""
    rows = px.shape[0]
    ok, start, count = _row_runs_par(owner, slot, rows, block_pairs)
    state = np.empty((_NSTATE, rows))
    weight = np.empty(owner.shape[0])
    if ok:
        blocks = (rows + block_rows - 1) // block_rows
        for b in prange(blocks):
            _forward_block(b * block_rows, min(rows, (b + 1) * block_rows), start, count, px, py, tx, ty, radius,
                           dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2, Rw, band_outer2, ts2, X, Y, cf2, cf3,
                           cdf1, cdf2, weight, state)
    return ok, state, weight, start, count


def _field_finish(px, py, D, D_pow, neg_inv_k, dgamma, state):
    """Second pass over every row (_finish_block): phi (M,), grad (M, 2); the rest of state filled."""
    rows = px.shape[0]
    phi = np.empty(rows)
    grad = np.empty((rows, 2))
    _finish_block(0, rows, px, py, D, D_pow, neg_inv_k, dgamma, state, phi, grad)
    return phi, grad


def _field_finish_par(px, py, D, D_pow, neg_inv_k, dgamma, state, block_rows):
    """_field_finish over blocks of rows in parallel."""
    rows = px.shape[0]
    phi = np.empty(rows)
    grad = np.empty((rows, 2))
    blocks = (rows + block_rows - 1) // block_rows
    for b in prange(blocks):
        _finish_block(b * block_rows, min(rows, (b + 1) * block_rows), px, py, D, D_pow, neg_inv_k, dgamma, state,
                      phi, grad)
    return phi, grad


def _rate_block(lo, hi, px, py, start, count, dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2, state, vx, vy,
                dvx, dvy, Nkm1, ts2, X, cd2f1, cd2f2, k, neg_inv_k, cDpm1, dgamma, out):
    """Rows lo..hi-1 of d/dt grad_i along own velocity (vx, vy) per row and the relative velocity
    (dvx, dvy) = d/dt (q_i - q_j) per pair: forward mode through the products with dual numbers
    (a, a')(b, b') = (ab, a'b + ab'); Nkm1 = N^(k-1) per row (numpy's pow, as the reference).  Writes
    only out[lo:hi]; scratch of the block's widest run."""
    width = 0
    for r in range(lo, hi):
        width = max(width, count[r])
    t = np.empty(width)
    t_rate = np.empty(width)
    coef_run = np.empty(width)
    coef_rate_run = np.empty(width)
    before = np.empty(width)
    before_rate = np.empty(width)
    after = np.empty(width)
    after_rate = np.empty(width)
    for r in range(lo, hi):
        s0 = start[r]
        n = count[r]
        for i in range(n):
            p = s0 + i
            x, inv_scale = _pair_terms(p, dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2)
            one_minus = 1.0 - x
            dL = 3.0 * one_minus * one_minus                           # L'(x)
            # x' = 2 (q_i - q_j).(q_i - q_j)' / (R_s^2 - r_ij^2) (0 when clamped at contact); g' = L'(x) x'
            x_rate = (dx[p] * dvx[p] + dy[p] * dvy[p]) * (2.0 * inv_scale)
            if x <= 0.0:
                x_rate = 0.0
            t[i] = x * (x * (x - 3.0) + 3.0)
            t_rate[i] = dL * x_rate
            coef_run[i] = (2.0 * dL) * inv_scale
            # (dg_ij/dq_i)' = 2/(R_s^2 - r_ij^2) (L''(x) x' (q_i - q_j) + L'(x) (q_i - q_j)'),  L'' = -6 (1-x)
            coef_rate_run[i] = (2.0 * (-6.0 * (1.0 - x)) * x_rate) * inv_scale
        value = 1.0
        rate = 0.0
        for i in range(n):
            before[i] = value
            before_rate[i] = rate
            rate = rate * t[i] + value * t_rate[i]
            value *= t[i]
        value = 1.0
        rate = 0.0
        for i in range(n - 1, -1, -1):
            after[i] = value
            after_rate[i] = rate
            rate = rate * t[i] + value * t_rate[i]
            value *= t[i]
        G_rate = 0.0
        dGx_rate = 0.0
        dGy_rate = 0.0
        for i in range(n):
            p = s0 + i
            loo = before[i] * after[i]
            loo_rate = before_rate[i] * after[i] + before[i] * after_rate[i]     # d/dt prod_{l != j} g_il
            G_rate += loo * t_rate[i]
            w = loo * coef_run[i]
            w_rate = loo_rate * coef_run[i] + loo * coef_rate_run[i]
            dGx_rate += w_rate * dx[p] + w * dvx[p]
            dGy_rate += w_rate * dy[p] + w * dvy[p]
        # --- rows: boundary, target, cooperation ---------------------------------------------------------
        qx = px[r]
        qy = py[r]
        G = state[_G, r]
        dGx = state[_DGX, r]
        dGy = state[_DGY, r]
        beta = state[_BETA, r]
        dbeta_coef = state[_DBETA, r]
        y = state[_Y, r]
        band_scale = state[_BAND, r]
        in_band = state[_INBAND, r] != 0.0
        ox = state[_OX, r]
        oy = state[_OY, r]
        df = state[_DF, r]
        N = state[_N, r]
        A = state[_A, r]
        D = state[_D, r]
        D_pow_m1 = state[_DPM1, r]
        a_N = state[_AN, r]
        a_A = state[_AA, r]
        a_G = state[_AG, r]
        a_beta = state[_ABETA, r]
        valid = state[_VALID, r] != 0.0
        vxr = vx[r]
        vyr = vy[r]
        if in_band and y > 0.0:
            y_rate = -2.0 * (qx * vxr + qy * vyr) / band_scale
        else:
            y_rate = 0.0
        if in_band:
            one_minus = 1.0 - y
            beta_rate = 3.0 * one_minus * one_minus * y_rate                   # L'(y) y'
            dbeta_coef_rate = -6.0 * (1.0 - y) * y_rate * (-2.0 / band_scale)   # L''(y) y' (-2 / band)
        else:
            beta_rate = 0.0
            dbeta_coef_rate = 0.0
        gamma_rate = 2.0 * (ox * vxr + oy * vyr) / ts2
        d2f = cd2f1 + cd2f2 * G if G <= X else 0.0                            # f''(G)
        f_rate = df * G_rate
        df_rate = d2f * G_rate
        # a_N = A D^(-1/k-1), a_A = -N D^(-1/k-1)/k, a_G = a_N f' + a_A beta, a_beta = a_A G
        N_rate = gamma_rate + f_rate
        A_rate = G_rate * beta + G * beta_rate
        D_rate = k * Nkm1[r] * N_rate + A_rate                         # Nkm1 = N^(k-1) (numpy's pow)
        D_pow_m1_rate = cDpm1 * D_pow_m1 * D_rate / D
        a_N_rate = D_pow_m1_rate * A + D_pow_m1 * A_rate
        a_A_rate = neg_inv_k * (N_rate * D_pow_m1 + N * D_pow_m1_rate)
        a_G_rate = a_N_rate * df + a_N * df_rate + a_A_rate * beta + a_A * beta_rate
        a_beta_rate = a_A_rate * G + a_A * G_rate
        if not valid:
            a_N_rate = 0.0
            a_G_rate = 0.0
            a_beta_rate = 0.0
        out[r, 0] = (a_N_rate * dgamma * ox + a_N * dgamma * vxr + a_G_rate * dGx + a_G * dGx_rate
                     + a_beta_rate * dbeta_coef * qx + a_beta * (dbeta_coef_rate * qx + dbeta_coef * vxr))
        out[r, 1] = (a_N_rate * dgamma * oy + a_N * dgamma * vyr + a_G_rate * dGy + a_G * dGy_rate
                     + a_beta_rate * dbeta_coef * qy + a_beta * (dbeta_coef_rate * qy + dbeta_coef * vyr))


def _field_rate(px, py, start, count, dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2, state, vx, vy, dvx, dvy,
                Nkm1, ts2, X, cd2f1, cd2f2, k, neg_inv_k, cDpm1, dgamma):
    """d/dt grad_i (M, 2) of every row (_rate_block)."""
    rows = px.shape[0]
    out = np.empty((rows, 2))
    _rate_block(0, rows, px, py, start, count, dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2, state, vx, vy,
                dvx, dvy, Nkm1, ts2, X, cd2f1, cd2f2, k, neg_inv_k, cDpm1, dgamma, out)
    return out


def _field_rate_par(px, py, start, count, dx, dy, radius_sum, dist2, has_dist2, buffer, Rs2, state, vx, vy, dvx,
                    dvy, Nkm1, ts2, X, cd2f1, cd2f2, k, neg_inv_k, cDpm1, dgamma, block_rows):
    """_field_rate over blocks of rows in parallel."""
    rows = px.shape[0]
    out = np.empty((rows, 2))
    blocks = (rows + block_rows - 1) // block_rows
    for b in prange(blocks):
        _rate_block(b * block_rows, min(rows, (b + 1) * block_rows), px, py, start, count, dx, dy, radius_sum, dist2,
                    has_dist2, buffer, Rs2, state, vx, vy, dvx, dvy, Nkm1, ts2, X, cd2f1, cd2f2, k, neg_inv_k, cDpm1,
                    dgamma, out)
    return out


def _other_block(lo, hi, start, count, weight, dx, dy, vx, vy, a_G, out):
    """Rows lo..hi-1 of sum_j (dPhi_i/dq_j) . v_j = -dPhi/dG_i sum_j loo_ij coef_ij (q_i - q_j) . v_j."""
    for r in range(lo, hi):
        total = 0.0
        for p in range(start[r], start[r] + count[r]):
            total += weight[p] * (dx[p] * vx[p] + dy[p] * vy[p])
        out[r] = -a_G[r] * total


def _other_rate(start, count, weight, dx, dy, vx, vy, a_G):
    """sum_j (dPhi_i/dq_j) . v_j per row (_other_block)."""
    rows = start.shape[0]
    out = np.empty(rows)
    _other_block(0, rows, start, count, weight, dx, dy, vx, vy, a_G, out)
    return out


def _other_rate_par(start, count, weight, dx, dy, vx, vy, a_G, block_rows):
    """_other_rate over blocks of rows in parallel."""
    rows = start.shape[0]
    out = np.empty(rows)
    blocks = (rows + block_rows - 1) // block_rows
    for b in prange(blocks):
        _other_block(b * block_rows, min(rows, (b + 1) * block_rows), start, count, weight, dx, dy, vx, vy, a_G, out)
    return out


def _breach(rx, ry, vx, vy, length, need2):
    """One straight phase r(s) = r + v s, s in [0, length]: min |r(s)|^2 (closest point of approach)
    and the first s with |r(s)|^2 < need2 (inf if none; 0 if already inside).  Without branches (both
    outcomes computed, one selected: resolution.breach_time's values), so that a loop over candidates
    of it compiles to vector instructions; compiled with numpy's error model (a division by a zero vv
    gives inf / NaN, which is never selected)."""
    vv = vx * vx + vy * vy
    rv = rx * vx + ry * vy
    s = -rv / vv
    s = s if vv > 0.0 else 0.0
    s = _np_min(_np_max(s, 0.0), length)             # np.clip(s, 0, length)
    cx = rx + vx * s
    cy = ry + vy * s
    c = rx * rx + ry * ry - need2
    disc = rv * rv - vv * c
    enter = (-rv - math.sqrt(_np_max(disc, 0.0))) / vv
    entering = (vv > 0.0) & (disc >= 0.0) & (rv < 0.0) & (enter <= length)
    entry = enter if entering else math.inf
    entry = 0.0 if c <= 0.0 else entry
    return cx * cx + cy * cy, entry


def _threat_at(t, h, v, w, radius, cos_h, sin_h, cos_m, sin_m):
    """Where a turning threat is after t s: along its present turn for THREAT_TURN_MEMORY s at most,
    then straight (exact arc, then line); cos_m, sin_m: its heading once the turn ends."""
    if t >= THREAT_TURN_MEMORY:
        cos_f = cos_m
        sin_f = sin_m
    else:
        final = h + w * _np_min(t, THREAT_TURN_MEMORY)
        sin_f = math.sin(final)
        cos_f = math.cos(final)
    straight = v * _np_max(t - THREAT_TURN_MEMORY, 0.0)
    return radius * (sin_f - sin_h) + straight * cos_f, radius * (cos_h - cos_f) + straight * sin_f


def _threat_setup(p, has_turn, heading_terms, speed_j, w_j):
    """Per pair, what the threat's predicted displacement needs once (resolution._threat_displacement):
    turning, h, v, w, the turn radius v / w, cos/sin of the heading now and once the turn ends (read
    from heading_terms (5, P): heading, its cos and sin, cos and sin of heading + w THREAT_TURN_MEMORY)."""
    turning = False
    h = 0.0
    v = 0.0
    w = 0.0
    cos_h = 0.0
    sin_h = 0.0
    cos_m = 0.0
    sin_m = 0.0
    radius = 0.0
    if has_turn:
        h = heading_terms[0, p]
        v = speed_j[p]
        w = w_j[p]
        cos_h = heading_terms[1, p]
        sin_h = heading_terms[2, p]
        turning = abs(w) > TURNING_RATE
        if turning:
            radius = v / w
            cos_m = heading_terms[3, p]
            sin_m = heading_terms[4, p]
    return turning, h, v, w, radius, cos_h, sin_h, cos_m, sin_m


def _pair_path(r0x, r0y, n2, tm, te, TT, mx, my, ex, ey, v3x_own, v3y_own, recip, vx0, vy0, ux, uy, has_turn,
               turning, h, v, w, radius, cos_h, sin_h, cos_m, sin_m):
    """One pair under one candidate (resolution.nearest_approach, per element, in registers): best d2,
    entry time, end d2.  Own: the phase end times, the displacements at t_mid and t_end and the velocity
    on the new heading; threat: its sensed velocity (ux, uy) or its turn (_threat_setup)."""
    if recip:
        # each of an equal-class pair takes half: own change of path counts twice
        mx = 2.0 * mx - vx0 * tm
        my = 2.0 * my - vy0 * tm
        ex = 2.0 * ex - vx0 * te
        ey = 2.0 * ey - vy0 * te
        v3x_own = 2.0 * v3x_own - vx0
        v3y_own = 2.0 * v3y_own - vy0
    # the threat's displacement at the phase ends
    if not has_turn:
        j1x = ux * tm
        j1y = uy * tm
        j2x = ux * te
        j2y = uy * te
        j3x = ux * TT
        j3y = uy * TT
    elif not turning:
        j1x = (v * tm) * cos_h
        j1y = (v * tm) * sin_h
        j2x = (v * te) * cos_h
        j2y = (v * te) * sin_h
        j3x = (v * TT) * cos_h
        j3y = (v * TT) * sin_h
    else:
        j1x, j1y = _threat_at(tm, h, v, w, radius, cos_h, sin_h, cos_m, sin_m)
        j2x, j2y = _threat_at(te, h, v, w, radius, cos_h, sin_h, cos_m, sin_m)
        j3x, j3y = _threat_at(TT, h, v, w, radius, cos_h, sin_h, cos_m, sin_m)
    inv1 = 1.0 / tm if tm > 0 else 0.0
    inv2 = 1.0 / (te - tm) if te > tm else 0.0
    inv3 = 1.0 / (TT - te) if TT > te else 0.0
    # phase 1: chord 0 -> t_mid
    b, e = _breach(r0x, r0y, (mx - j1x) * inv1, (my - j1y) * inv1, tm, n2)
    # phase 2: chord t_mid -> t_end
    r1x = r0x + mx - j1x
    r1y = r0y + my - j1y
    d2, e2 = _breach(r1x, r1y, ((ex - mx) - (j2x - j1x)) * inv2, ((ey - my) - (j2y - j1y)) * inv2,
                     te - tm, n2)
    b = _np_min(b, d2)
    e = _np_min(e, tm + e2)
    # phase 3: straight on the new heading t_end -> T
    r2x = r0x + ex - j2x
    r2y = r0y + ey - j2y
    v3x = v3x_own - (j3x - j2x) * inv3
    v3y = v3y_own - (j3y - j2y) * inv3
    d2, e3 = _breach(r2x, r2y, v3x, v3y, TT - te, n2)
    fx = r2x + v3x * (TT - te)
    fy = r2y + v3y * (TT - te)
    return _np_min(b, d2), _np_min(e, te + e3), fx * fx + fy * fy


def _predicted_offsets(dx, dy, rvx, rvy, horizon, bias, has_bias, edge2):
    """resolution.predicted_offsets per pair: delta*_ij (the offset at the closest approach within the
    look-ahead, shifted right by ``bias`` when has_bias, scaled onto the eventual miss vector when
    that approach lies beyond the look-ahead, held inside the sensing edge) and |delta*|^2."""
    P = dx.shape[0]
    px_out = np.empty(P)
    py_out = np.empty(P)
    dist2_out = np.empty(P)
    for p in range(P):
        rx = rvx[p]
        ry = rvy[p]
        speed2 = rx * rx + ry * ry
        closing = -(dx[p] * rx + dy[p] * ry)
        t_cpa = _np_max(closing / speed2 if speed2 > 0.0 else 0.0, 0.0)
        t_star = _np_min(t_cpa, horizon[p])
        px = dx[p] + rx * t_star
        py = dy[p] + ry * t_star
        bx = 0.0
        by = 0.0
        if has_bias:
            inv = 1.0 / math.sqrt(speed2) if speed2 > 0.0 else 0.0
            bx = bias[p] * ry * inv
            by = -bias[p] * rx * inv
            px = px + bx
            py = py + by
        if t_cpa > horizon[p]:
            mx = dx[p] + rx * t_cpa + bx
            my = dy[p] + ry * t_cpa + by
            miss = math.hypot(mx, my)
            scale = math.hypot(px, py) / miss if miss > 0.0 else 1.0
            px = mx * scale
            py = my * scale
        dist2 = px * px + py * py
        if dist2 > edge2:
            shrink = math.sqrt(edge2 / dist2)
            px = px * shrink
            py = py * shrink
            dist2 = edge2
        px_out[p] = px
        py_out[p] = py
        dist2_out[p] = dist2
    return px_out, py_out, dist2_out


def _wrap_angle(angle):
    """control.wrap_angle per element: (angle + pi) % 2 pi - pi (Python's float modulo, numpy's too)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _own_path_rows(rows, K, heading, speed, horizon, accel_now, decel_now, turn_rate, turn_rate_now, cand_heading,
                   cand_speed, delay, keep_angle, t_mid, t_end, T_out, mid_x, mid_y, end_x, end_y, mean_out,
                   psi_end_out):
    """resolution._own_path per row and candidate (into the (R, K) outputs): the speed ramp and its
    mean over the look-ahead, the turn (resolution.turn_to), its phase end times and headings, and
    the displacements along the arc at t_mid and t_end, in the reference's order of operations."""
    for i in range(rows.shape[0]):
        r = rows[i]
        psi = heading[r]
        V = abs(speed[r])
        T = horizon[r]
        now = turn_rate_now[r]
        w_max = _np_max(turn_rate[r], 1e-9)
        cos_psi = math.cos(psi)
        sin_psi = math.sin(psi)
        for k in range(K):
            cs = cand_speed[i, k]
            accel = accel_now[r] if cs >= V else decel_now[r]
            change = cs - V
            ramp = _np_min(abs(change) / accel, T)
            ramp = ramp if math.isfinite(ramp) else 0.0
            sign = 1.0 if change > 0.0 else (-1.0 if change < 0.0 else (0.0 if change == 0.0 else change))
            signed_accel = sign * (accel if math.isfinite(accel) else 0.0)
            distance = V * ramp + 0.5 * signed_accel * ramp * ramp + cs * (T - ramp)
            mean = distance / _np_max(T, 1e-300) if T > 0 else cs
            mean = _np_max(mean, 0.0)
            turn = _turn_to(cand_heading[i, k], psi, now, keep_angle)
            te = _np_min(delay + abs(turn) / w_max, T)
            tm = _np_min(delay + 0.5 * abs(turn) / w_max, T)
            signed_rate = -w_max if turn < 0 else w_max
            psi_mid = psi + signed_rate * _np_max(tm - delay, 0.0)
            psi_end = psi + signed_rate * _np_max(te - delay, 0.0)
            radius = mean / w_max
            signed_radius = -radius if turn < 0 else radius
            lead = mean * _np_min(delay, te)
            ax = signed_radius * (math.sin(psi_mid) - sin_psi) if abs(psi_mid - psi) > 1e-12 else 0.0
            ay = signed_radius * (cos_psi - math.cos(psi_mid)) if abs(psi_mid - psi) > 1e-12 else 0.0
            mid_x[i, k] = lead * cos_psi + ax
            mid_y[i, k] = lead * sin_psi + ay
            ax = signed_radius * (math.sin(psi_end) - sin_psi) if abs(psi_end - psi) > 1e-12 else 0.0
            ay = signed_radius * (cos_psi - math.cos(psi_end)) if abs(psi_end - psi) > 1e-12 else 0.0
            end_x[i, k] = lead * cos_psi + ax
            end_y[i, k] = lead * sin_psi + ay
            t_mid[i, k] = tm
            t_end[i, k] = te
            T_out[i, k] = T
            mean_out[i, k] = mean
            psi_end_out[i, k] = psi_end


def _turn_to(candidate, heading, turn_rate_now, keep_angle):
    """resolution.turn_to per element: the shorter way round, unless a turn beyond keep_angle would
    reverse the present turn (then the long way, in the present direction)."""
    turn = _wrap_angle(candidate - heading)
    if abs(turn) > keep_angle and turn * turn_rate_now < 0.0:
        turn_sign = 1.0 if turn > 0.0 else (-1.0 if turn < 0.0 else turn)     # np.sign
        turn = turn - turn_sign * 2.0 * math.pi
    return turn


def _command_cost(rows, K, cand_heading, cand_speed, T, t_end, end_x, end_y, mean_speed, psi_end, heading,
                  previous_heading, nominal_heading, bearing, has_bearing, nominal_speed, speed, turn_rate_now, qx,
                  qy, own_radius, workspace_radius, keep_angle, nominal_weight, previous_weight, speed_weight,
                  speed_change_weight, right_preference, boundary_cost):
    """resolution._command_cost per row and candidate, in the reference's order of operations."""
    R = rows.shape[0]
    cost = np.empty((R, K))
    for i in range(R):
        r = rows[i]
        current = heading[r]
        previous = previous_heading[r]
        nominal = nominal_heading[r]
        speed_nom = nominal_speed[r]
        floor = _np_max(speed_nom, 1e-12)
        speed_now = abs(speed[r])
        now = turn_rate_now[r]
        for k in range(K):
            ch = cand_heading[i, k]
            cs = cand_speed[i, k]
            deviation = abs(_wrap_angle(ch - nominal))
            if has_bearing:
                deviation = nominal_weight * deviation + abs(_wrap_angle(ch - bearing[r]))
            turn = _turn_to(ch, current, now, keep_angle)
            c = deviation + previous_weight * abs(_wrap_angle(ch - previous)) \
                + speed_weight * abs(cs - speed_nom) / floor \
                + speed_change_weight * abs(cs - speed_now) / floor \
                - (right_preference if turn < -1e-9 else 0.0)
            straight = mean_speed[i, k] * (T[i, k] - t_end[i, k])
            fx = qx[r] + end_x[i, k] + straight * math.cos(psi_end[i, k])
            fy = qy[r] + end_y[i, k] + straight * math.sin(psi_end[i, k])
            outside = math.hypot(fx, fy) + own_radius[r] > workspace_radius
            cost[i, k] = c + (boundary_cost if outside else 0.0)
    return cost


def _own_path(rows, K, heading, speed, horizon, accel_now, decel_now, turn_rate, turn_rate_now, cand_heading,
              cand_speed, delay, keep_angle):
    """The nine (R, K) own-path columns of resolution._own_path (_own_path_rows)."""
    R = rows.shape[0]
    out = [np.empty((R, K)) for _ in range(9)]
    _own_path_rows(rows, K, heading, speed, horizon, accel_now, decel_now, turn_rate, turn_rate_now, cand_heading,
                   cand_speed, delay, keep_angle, out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7],
                   out[8])
    return out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8]


def _own_velocity_block(lo, hi, K, mean_speed, psi_end, v3x_row, v3y_row):
    """Own velocity on the new heading, rows lo..hi-1 and every candidate: V cos(psi_end), V sin(psi_end)."""
    for o in range(lo, hi):
        for k in range(K):
            speed = mean_speed[o, k]
            heading = psi_end[o, k]
            v3x_row[o, k] = speed * math.cos(heading)
            v3y_row[o, k] = speed * math.sin(heading)


def _own_velocity(R, K, mean_speed, psi_end):
    """Own velocity on the new heading, once per row and candidate (_own_velocity_block)."""
    v3x_row = np.empty((R, K))
    v3y_row = np.empty((R, K))
    _own_velocity_block(0, R, K, mean_speed, psi_end, v3x_row, v3y_row)
    return v3x_row, v3y_row


def _own_velocity_par(R, K, mean_speed, psi_end, block_rows):
    """_own_velocity over blocks of rows in parallel."""
    v3x_row = np.empty((R, K))
    v3y_row = np.empty((R, K))
    blocks = (R + block_rows - 1) // block_rows
    for b in prange(blocks):
        _own_velocity_block(b * block_rows, min(R, (b + 1) * block_rows), K, mean_speed, psi_end, v3x_row, v3y_row)
    return v3x_row, v3y_row


def _nearest_block(lo, hi, t_mid, t_end, T, mid_x, mid_y, end_x, end_y, K, owner_row, dx, dy, vjx, vjy, need2,
                   twice, has_twice, vel_x, vel_y, heading_terms, speed_j, w_j, has_turn, v3x_row, v3y_row, best, entry, end):
    """Pairs lo..hi-1 of resolution.nearest_approach, per element: best d2, entry time, end d2 (writes
    only those pairs' rows of best, entry, end)."""
    for p in range(lo, hi):
        o = owner_row[p]
        recip = has_twice and twice[p]
        vx0 = vel_x[o] if recip else 0.0
        vy0 = vel_y[o] if recip else 0.0
        turning, h, v, w, radius, cos_h, sin_h, cos_m, sin_m = _threat_setup(p, has_turn, heading_terms, speed_j, w_j)
        for k in range(K):
            best[p, k], entry[p, k], end[p, k] = _pair_path(
                dx[p], dy[p], need2[p], t_mid[o, k], t_end[o, k], T[o, k],
                mid_x[o, k], mid_y[o, k], end_x[o, k],
                end_y[o, k], v3x_row[o, k], v3y_row[o, k], recip, vx0, vy0, vjx[p], vjy[p], has_turn,
                turning, h, v, w, radius, cos_h, sin_h, cos_m, sin_m)


def _nearest_approach(t_mid, t_end, T, mid_x, mid_y, end_x, end_y, mean_speed, psi_end, K, owner_row, dx, dy,
                      vjx, vjy, need2, twice, has_twice, vel_x, vel_y, heading_terms, speed_j, w_j, has_turn):
    """(P, K) best d2, entry time, end d2 (resolution.nearest_approach, per element).  Own arrays are
    (R, K) (the wrapper repeats a (R, 1) column along the candidates)."""
    P = owner_row.shape[0]
    best = np.empty((P, K))
    entry = np.empty((P, K))
    end = np.empty((P, K))
    v3x_row, v3y_row = _own_velocity(t_mid.shape[0], K, mean_speed, psi_end)
    _nearest_block(0, P, t_mid, t_end, T, mid_x, mid_y, end_x, end_y, K, owner_row, dx, dy, vjx, vjy, need2, twice,
                   has_twice, vel_x, vel_y, heading_terms, speed_j, w_j, has_turn, v3x_row, v3y_row, best, entry, end)
    return best, entry, end


def _nearest_approach_par(t_mid, t_end, T, mid_x, mid_y, end_x, end_y, mean_speed, psi_end, K, owner_row, dx, dy,
                          vjx, vjy, need2, twice, has_twice, vel_x, vel_y, heading_terms, speed_j, w_j, has_turn, block_rows,
                          block_pairs):
    """_nearest_approach in parallel: the own velocities over blocks of rows, the pairs over blocks of pairs."""
    P = owner_row.shape[0]
    best = np.empty((P, K))
    entry = np.empty((P, K))
    end = np.empty((P, K))
    v3x_row, v3y_row = _own_velocity_par(t_mid.shape[0], K, mean_speed, psi_end, block_rows)
    blocks = (P + block_pairs - 1) // block_pairs
    for b in prange(blocks):
        _nearest_block(b * block_pairs, min(P, (b + 1) * block_pairs), t_mid, t_end, T, mid_x, mid_y, end_x, end_y, K,
                       owner_row, dx, dy, vjx, vjy, need2, twice, has_twice, vel_x, vel_y, heading_terms, speed_j, w_j,
                       has_turn, v3x_row, v3y_row, best, entry, end)
    return best, entry, end


def _pairwise_sum(a, lo, hi):
    """sum a[lo:hi] in numpy's order (DOUBLE_pairwise_sum, numpy/_core/src/umath/loops_utils.h.src):
    below 8 terms one by one from -0.0; up to 128 eight interleaved accumulators combined as
    ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)), then the rest one by one; beyond, the two halves
    (the first a multiple of 8 long) summed so and added."""
    n = hi - lo
    if n < 8:
        res = -0.0
        for i in range(lo, hi):
            res += a[i]
        return res
    if n <= 128:
        r0 = a[lo]
        r1 = a[lo + 1]
        r2 = a[lo + 2]
        r3 = a[lo + 3]
        r4 = a[lo + 4]
        r5 = a[lo + 5]
        r6 = a[lo + 6]
        r7 = a[lo + 7]
        i = 8
        while i < n - (n % 8):
            r0 += a[lo + i]
            r1 += a[lo + i + 1]
            r2 += a[lo + i + 2]
            r3 += a[lo + i + 3]
            r4 += a[lo + i + 4]
            r5 += a[lo + i + 5]
            r6 += a[lo + i + 6]
            r7 += a[lo + i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[lo + i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise_sum(a, lo, lo + n2) + _pairwise_sum(a, lo + n2, hi)


def _reduceat_sum(a, start, stop):
    """np.add.reduceat's value for the run a[start:stop] (stop > start): the first term plus the
    numpy pairwise sum of the rest (numpy 2.x's binary-reduce loop; not a plain running sum)."""
    return a[start] + _pairwise_sum(a, start + 1, stop)


def _first_equal(values, o, K, first):
    """first[k] = the first k' <= k with values[o, k'] == values[o, k] (candidates that share a phase
    end time share the threat's displacement there: computed once, copied, the same bits)."""
    for k in range(K):
        first[k] = k
        t = values[o, k]
        for q in range(k):
            if values[o, q] == t:
                first[k] = q
                break


def _turning_at(times, o, k, first, ax, ay, h, v, w, radius, cos_h, sin_h, cos_m, sin_m):
    """A turning threat's displacement at candidate k's time times[o, k] into ax[k], ay[k]: copied from
    the first candidate with the same time (first, _first_equal), else computed (_threat_at)."""
    q = first[k]
    if q < k:
        ax[k] = ax[q]
        ay[k] = ay[q]
    else:
        ax[k], ay[k] = _threat_at(times[o, k], h, v, w, radius, cos_h, sin_h, cos_m, sin_m)


def _threat_pair(p, o, K, t_mid, t_end, T, vjx, vjy, heading_terms, speed_j, w_j, has_turn, first_mid, first_end, first_T,
                 a1x, a1y, a2x, a2y, a3x, a3y):
    """One threat's displacements at the phase ends of every candidate of its owner o, into (K,)
    scratch (resolution._threat_displacement): straight at its sensed velocity, or along its
    present turn for THREAT_TURN_MEMORY s at most, then straight, with the trigonometry once per
    distinct time (first_*: _first_equal of the row)."""
    if not has_turn:
        ux = vjx[p]
        uy = vjy[p]
        for k in range(K):
            tm = t_mid[o, k]
            te = t_end[o, k]
            TT = T[o, k]
            a1x[k] = ux * tm
            a1y[k] = uy * tm
            a2x[k] = ux * te
            a2y[k] = uy * te
            a3x[k] = ux * TT
            a3y[k] = uy * TT
        return
    turning, h, v, w, radius, cos_h, sin_h, cos_m, sin_m = _threat_setup(p, True, heading_terms, speed_j, w_j)
    if not turning:
        for k in range(K):
            tm = t_mid[o, k]
            te = t_end[o, k]
            TT = T[o, k]
            a1x[k] = (v * tm) * cos_h
            a1y[k] = (v * tm) * sin_h
            a2x[k] = (v * te) * cos_h
            a2y[k] = (v * te) * sin_h
            a3x[k] = (v * TT) * cos_h
            a3y[k] = (v * TT) * sin_h
        return
    for k in range(K):
        _turning_at(t_mid, o, k, first_mid, a1x, a1y, h, v, w, radius, cos_h, sin_h, cos_m, sin_m)
        _turning_at(t_end, o, k, first_end, a2x, a2y, h, v, w, radius, cos_h, sin_h, cos_m, sin_m)
        _turning_at(T, o, k, first_T, a3x, a3y, h, v, w, radius, cos_h, sin_h, cos_m, sin_m)


def _violations_block(lo, hi, t_mid, t_end, T, mid_x, mid_y, end_x, end_y, K, owner_row, starts, dx, dy, vjx, vjy,
                      need, separation, horizon, firm, has_firm, twice, has_twice, vel_x, vel_y, heading_terms, speed_j,
                      w_j, has_turn, worst_weight, firm_weight, soon_offset, depth_offset, opening, v3x_row,
                      v3y_row, feasible, conflict_cost, firm_violated, end_ratio, clearance):
    """Rows lo..hi-1 of resolution.reduce_violations fused: per row (its run starts[r]..starts[r+1],
    every pair of it owned by the row: the wrapper checks), pair by pair, every candidate's nearest
    approach (_pair_path's arithmetic in a branch-free loop over the candidates; the row's
    per-candidate terms once per row, the threat's displacements once per pair and distinct time),
    reduced on the fly into the row's (K,) outputs in pair order; the penalties of the row's run
    kept, to be summed in np.add.reduceat's order."""
    rows = starts.shape[0]
    P = owner_row.shape[0]
    width = 1
    for r in range(lo, hi):
        stop = starts[r + 1] if r + 1 < rows else P
        width = max(width, stop - starts[r])
    penalty = np.empty((width, K))
    column = np.empty(width)
    first_mid = np.empty(K, dtype=np.int64)
    first_end = np.empty(K, dtype=np.int64)
    first_T = np.empty(K, dtype=np.int64)
    a1x = np.empty(K)
    a1y = np.empty(K)
    a2x = np.empty(K)
    a2y = np.empty(K)
    a3x = np.empty(K)
    a3y = np.empty(K)
    # per candidate of the row: the inverse phase lengths, and the own path doubled for equal-class
    # pairs that each take half (own change of path counts twice)
    inv1 = np.empty(K)
    inv2 = np.empty(K)
    inv3 = np.empty(K)
    mx2 = np.empty(K)
    my2 = np.empty(K)
    ex2 = np.empty(K)
    ey2 = np.empty(K)
    vx2 = np.empty(K)
    vy2 = np.empty(K)
    any_violated = np.empty(K, dtype=np.bool_)
    any_firm = np.empty(K, dtype=np.bool_)
    worst = np.empty(K)
    ratio_min = np.empty(K)
    clear_min = np.empty(K)
    for r in range(lo, hi):
        s0 = starts[r]
        stop = starts[r + 1] if r + 1 < rows else P
        n = stop - s0
        o = owner_row[s0]
        vx0 = vel_x[o] if has_twice else 0.0
        vy0 = vel_y[o] if has_twice else 0.0
        for k in range(K):
            tm = t_mid[o, k]
            te = t_end[o, k]
            TT = T[o, k]
            inv1[k] = 1.0 / tm if tm > 0 else 0.0
            inv2[k] = 1.0 / (te - tm) if te > tm else 0.0
            inv3[k] = 1.0 / (TT - te) if TT > te else 0.0
            mx2[k] = 2.0 * mid_x[o, k] - vx0 * tm
            my2[k] = 2.0 * mid_y[o, k] - vy0 * tm
            ex2[k] = 2.0 * end_x[o, k] - vx0 * te
            ey2[k] = 2.0 * end_y[o, k] - vy0 * te
            vx2[k] = 2.0 * v3x_row[o, k] - vx0
            vy2[k] = 2.0 * v3y_row[o, k] - vy0
            any_violated[k] = False
            any_firm[k] = False
            # _np_max(-inf, x) and _np_min(inf, x) are x (NaN included): the first pair's values
            worst[k] = -math.inf
            ratio_min[k] = math.inf
            clear_min[k] = math.inf
        shared = False
        for i in range(n):
            p = s0 + i
            if has_turn and not shared and abs(w_j[p]) > TURNING_RATE:
                _first_equal(t_mid, o, K, first_mid)
                _first_equal(t_end, o, K, first_end)
                _first_equal(T, o, K, first_T)
                shared = True
            _threat_pair(p, o, K, t_mid, t_end, T, vjx, vjy, heading_terms, speed_j, w_j, has_turn, first_mid, first_end,
                         first_T, a1x, a1y, a2x, a2y, a3x, a3y)
            recip = has_twice and twice[p]
            if recip:
                pmx, pmy, pex, pey, pvx, pvy = mx2, my2, ex2, ey2, vx2, vy2
            else:
                pmx, pmy, pex, pey, pvx, pvy = mid_x[o], mid_y[o], end_x[o], end_y[o], v3x_row[o], v3y_row[o]
            is_firm = has_firm and firm[p]
            pen_scale = firm_weight if is_firm else 1.0
            r0x = dx[p]
            r0y = dy[p]
            n_p = need[p]
            n2 = n_p * n_p
            sep = separation[p]
            Tp = horizon[p]
            d0 = r0x * r0x + r0y * r0y                          # dx ** 2 + dy ** 2
            root_d0 = math.sqrt(d0)
            inside = d0 < n2
            limit = d0 * opening
            penalty_i = penalty[i]
            _candidates_of_pair(K, r0x, r0y, n_p, n2, sep, Tp, root_d0, inside, limit, is_firm, pen_scale,
                                soon_offset, depth_offset, t_mid[o], t_end[o], T[o], inv1, inv2, inv3,
                                pmx, pmy, pex, pey, pvx, pvy, a1x, a1y, a2x, a2y, a3x, a3y,
                                penalty_i, worst, ratio_min, clear_min, any_violated, any_firm)
        for k in range(K):
            for i in range(n):
                column[i] = penalty[i, k]
            feasible[r, k] = not any_violated[k]
            firm_violated[r, k] = any_firm[k]
            conflict_cost[r, k] = _reduceat_sum(column, 0, n) + worst_weight * worst[k]
            end_ratio[r, k] = ratio_min[k]
            clearance[r, k] = clear_min[k]


def _candidates_of_pair(K, r0x, r0y, n_p, n2, sep, Tp, root_d0, inside, limit, is_firm, pen_scale, soon_offset,
                        depth_offset, tm_k, te_k, T_k, inv1, inv2, inv3, pmx, pmy, pex, pey, pvx, pvy,
                        a1x, a1y, a2x, a2y, a3x, a3y, penalty, worst, ratio_min, clear_min, any_violated, any_firm):
    """One pair under every candidate of its row (the inner loop of _violations_block, without
    branches): the three phases' nearest approach and first breach, the penalty, and the running
    reductions over the row's pairs."""
    for k in range(K):
        tm = tm_k[k]
        te = te_k[k]
        TT = T_k[k]
        mx = pmx[k]
        my = pmy[k]
        ex = pex[k]
        ey = pey[k]
        j1x = a1x[k]
        j1y = a1y[k]
        j2x = a2x[k]
        j2y = a2y[k]
        # phase 1: chord 0 -> t_mid
        best, entry = _breach(r0x, r0y, (mx - j1x) * inv1[k], (my - j1y) * inv1[k], tm, n2)
        # phase 2: chord t_mid -> t_end
        r1x = r0x + mx - j1x
        r1y = r0y + my - j1y
        d2, e2 = _breach(r1x, r1y, ((ex - mx) - (j2x - j1x)) * inv2[k], ((ey - my) - (j2y - j1y)) * inv2[k],
                                te - tm, n2)
        best = _np_min(best, d2)
        entry = _np_min(entry, tm + e2)
        # phase 3: straight on the new heading t_end -> T
        r2x = r0x + ex - j2x
        r2y = r0y + ey - j2y
        v3x = pvx[k] - (a3x[k] - j2x) * inv3[k]
        v3y = pvy[k] - (a3y[k] - j2y) * inv3[k]
        d2, e3 = _breach(r2x, r2y, v3x, v3y, TT - te, n2)
        fx = r2x + v3x * (TT - te)
        fy = r2y + v3y * (TT - te)
        best = _np_min(best, d2)
        entry = _np_min(entry, te + e3)
        end = fx * fx + fy * fy
        root_best = math.sqrt(best)
        root_end = math.sqrt(end)
        clear = root_best - sep                              # predicted nearest approach - r_ij
        ratio = root_end / sep                               # where the look-ahead leaves it
        violated_in = (end < n2) | (best < limit)
        violated_out = (entry - entry) == 0.0                # math.isfinite(entry)
        violated = violated_in if inside else violated_out
        depth_in = ((_np_max(n_p - root_end, 0.0) + root_d0) - root_best) / n_p
        depth_out = _np_max(n_p - root_best, 0.0) / n_p
        soon = 1.0 if inside else 1.0 - _np_min(entry, Tp) / Tp
        depth = depth_in if inside else depth_out
        pen = (soon_offset + soon) * (depth_offset + depth)
        pen = pen if violated else 0.0
        pen = pen * pen_scale
        penalty[k] = pen
        worst[k] = _np_max(worst[k], pen)
        ratio_min[k] = _np_min(ratio_min[k], ratio)
        clear_min[k] = _np_min(clear_min[k], clear)
        any_violated[k] = any_violated[k] | violated
        any_firm[k] = any_firm[k] | (violated & is_firm)


def _reduce_violations(t_mid, t_end, T, mid_x, mid_y, end_x, end_y, mean_speed, psi_end, K, owner_row, starts, dx,
                       dy, vjx, vjy, need, separation, horizon, firm, has_firm, twice, has_twice, vel_x, vel_y,
                       heading_terms, speed_j, w_j, has_turn, worst_weight, firm_weight, soon_offset, depth_offset,
                       opening):
    """resolution.reduce_violations fused, every row (_violations_block): (feasible, conflict_cost,
    firm_violated, end_ratio, clearance), (rows, K) each."""
    rows = starts.shape[0]
    feasible = np.empty((rows, K), dtype=np.bool_)
    conflict_cost = np.empty((rows, K))
    firm_violated = np.zeros((rows, K), dtype=np.bool_)
    end_ratio = np.empty((rows, K))
    clearance = np.empty((rows, K))
    v3x_row, v3y_row = _own_velocity(t_mid.shape[0], K, mean_speed, psi_end)
    _violations_block(0, rows, t_mid, t_end, T, mid_x, mid_y, end_x, end_y, K, owner_row, starts, dx, dy, vjx, vjy,
                      need, separation, horizon, firm, has_firm, twice, has_twice, vel_x, vel_y, heading_terms, speed_j,
                      w_j, has_turn, worst_weight, firm_weight, soon_offset, depth_offset, opening, v3x_row,
                      v3y_row, feasible, conflict_cost, firm_violated, end_ratio, clearance)
    return feasible, conflict_cost, firm_violated, end_ratio, clearance


def _reduce_violations_par(t_mid, t_end, T, mid_x, mid_y, end_x, end_y, mean_speed, psi_end, K, owner_row, starts,
                           dx, dy, vjx, vjy, need, separation, horizon, firm, has_firm, twice, has_twice, vel_x,
                           vel_y, heading_terms, speed_j, w_j, has_turn, worst_weight, firm_weight, soon_offset,
                           depth_offset, opening, block_rows):
    """_reduce_violations over blocks of rows in parallel (each block writes only its rows' outputs)."""
    rows = starts.shape[0]
    feasible = np.empty((rows, K), dtype=np.bool_)
    conflict_cost = np.empty((rows, K))
    firm_violated = np.zeros((rows, K), dtype=np.bool_)
    end_ratio = np.empty((rows, K))
    clearance = np.empty((rows, K))
    v3x_row, v3y_row = _own_velocity_par(t_mid.shape[0], K, mean_speed, psi_end, block_rows)
    blocks = (rows + block_rows - 1) // block_rows
    for b in prange(blocks):
        _violations_block(b * block_rows, min(rows, (b + 1) * block_rows), t_mid, t_end, T, mid_x, mid_y, end_x,
                          end_y, K, owner_row, starts, dx, dy, vjx, vjy, need, separation, horizon, firm, has_firm,
                          twice, has_twice, vel_x, vel_y, heading_terms, speed_j, w_j, has_turn, worst_weight, firm_weight,
                          soon_offset, depth_offset, opening, v3x_row, v3y_row, feasible, conflict_cost,
                          firm_violated, end_ratio, clearance)
    return feasible, conflict_cost, firm_violated, end_ratio, clearance


# the serial kernels and their helpers (callees first); the parallel drivers, compiled with parallel=True
# only when NFATC_THREADS asks for more than one thread.  The parallel drivers are separate functions,
# not the serial ones recompiled: numba's on-disk cache keys an entry by the function and its bytecode,
# not by the parallel flag, so one function compiled both ways would load the other's machine code.
_KERNELS = ("_np_min", "_np_max", "_runs_block", "_row_runs", "_pair_terms", "_forward_block", "_finish_block",
            "_field_forward", "_field_finish", "_rate_block", "_field_rate", "_other_block", "_other_rate", "_breach",
            "_threat_at", "_threat_setup", "_pair_path", "_predicted_offsets", "_wrap_angle", "_turn_to",
            "_command_cost", "_own_path_rows", "_own_path", "_own_velocity_block", "_own_velocity", "_nearest_block",
            "_nearest_approach", "_pairwise_sum", "_reduceat_sum", "_first_equal", "_turning_at", "_threat_pair",
            "_candidates_of_pair",
            "_violations_block", "_reduce_violations")
_PARALLEL_KERNELS = ("_row_runs_par", "_field_forward_par", "_field_finish_par", "_field_rate_par", "_other_rate_par",
                     "_own_velocity_par", "_nearest_approach_par", "_reduce_violations_par")
# per-kernel njit options beyond the common ones: the fused reduction divides as numpy does (by a
# horizon or separation of 0: inf / NaN, as in the reference, not ZeroDivisionError)
_NJIT_OPTIONS = {"_violations_block": {"error_model": "numpy"}, "_breach": {"error_model": "numpy"},
                 "_predicted_offsets": {"error_model": "numpy"}, "_wrap_angle": {"error_model": "numpy"},
                 "_turn_to": {"error_model": "numpy"},
                 "_command_cost": {"error_model": "numpy"}, "_own_path_rows": {"error_model": "numpy"},
                 "_candidates_of_pair": {"error_model": "numpy"}, "_reduce_violations": {"error_model": "numpy"},
                 "_reduce_violations_par": {"error_model": "numpy"}}
_compiled = {"done": False, "parallel": False}


def ensure_compiled(parallel: bool = False) -> None:
    """Wrap the kernels in numba.njit(cache=True) (once per process; fastmath off); with ``parallel``
    also the parallel drivers (numba.njit(parallel=True, cache=True))."""
    if _compiled["done"] and (_compiled["parallel"] or not parallel):
        return
    if not _import_numba():
        raise RuntimeError(f"numba cannot be imported ({_numba_status['error']})")
    import numba
    with _lock:
        scope = globals()
        if not _compiled["done"]:
            for name in _KERNELS:
                options = dict(cache=True, fastmath=False, nogil=True, **_NJIT_OPTIONS.get(name, {}))
                scope[name] = numba.njit(**options)(scope[name])
            _compiled["done"] = True
        if parallel and not _compiled["parallel"]:
            # GNU OpenMP (numba's threading layer when TBB is missing) spins its waiting threads for
            # ~300k pause loops (~7 ms on this 2-core VM) before sleeping.  On cores shared with other
            # work that costs about the spin per parallel region: 7.6 ms per empty region with one
            # other busy process, steps 20-30x slower on 2 threads than on 1; passive waiting (sleep at
            # once) measured 4 us per region there, and ~100 us per wake-up on idle cores (where a
            # spinning thread answers at once: field + rates 1.5x instead of 1.1x at 12.5k rows).  So
            # passive unless the user chose (OMP_WAIT_POLICY, or GOMP_SPINCOUNT for a short spin on
            # dedicated cores); libgomp reads it once, when numba loads it at the first parallel launch
            # (no effect if something in the process loaded libgomp before).
            os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
            scope["prange"] = numba.prange          # the drivers' loops over blocks (plain range until now)
            for name in _PARALLEL_KERNELS:
                options = dict(cache=True, fastmath=False, nogil=True, parallel=True, **_NJIT_OPTIONS.get(name, {}))
                scope[name] = numba.njit(**options)(scope[name])
            _compiled["parallel"] = True


def _use_parallel(items: int, minimum: int, parallel: bool | None = None) -> bool:
    """Whether a call over ``items`` rows or pairs runs a parallel driver: NFATC_THREADS > 1 and at
    least ``minimum`` items (``parallel`` True or False forces the choice; True runs on
    thread_count() threads, 1 included).  Sets numba's thread count (per calling thread) to match."""
    if parallel is False:
        return False
    threads = thread_count()
    if parallel is None and (threads <= 1 or items < minimum):
        return False
    ensure_compiled(parallel=True)
    import numba
    if numba.get_num_threads() != threads:
        numba.set_num_threads(threads)
    return True



def _field_minimum() -> int:
    """Rows from which the field runs its parallel drivers: two blocks, and PARALLEL_MIN_ROWS."""
    return max(2 * BLOCK_ROWS, PARALLEL_MIN_ROWS)


# ------------------------------------------------------------------------------------------------------
# Python-level wrappers
# ------------------------------------------------------------------------------------------------------

def _f64(a: Any) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _i64(a: Any) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.int64)


_EMPTY = np.zeros(0)
_EMPTY_TERMS = np.zeros((5, 0))


def _constants(params: Any) -> dict[str, float]:
    """The scalars of the field, computed exactly as the numpy code computes them."""
    R_w, R_s, k = params.workspace_radius, params.sensing_radius, params.k
    X, Y = params.coop_threshold, params.coop_max
    return dict(buffer=float(params.separation_buffer), Rs2=R_s * R_s, Rw=float(R_w),
                band_outer2=(R_w - R_s) ** 2, ts2=params.target_scale ** 2, X=float(X), Y=float(Y),
                cf2=3.0 * Y / X**2, cf3=2.0 * Y / X**3, cdf1=-6.0 * Y / X**2, cdf2=6.0 * Y / X**3,
                cd2f1=-6.0 * Y / X**2, cd2f2=12.0 * Y / X**3, k=float(k), neg_inv_k=-1.0 / k,
                cDpm1=-1.0 / k - 1.0, dgamma=2.0 / params.target_scale**2)


def field_forward(px: np.ndarray, py: np.ndarray, tx: np.ndarray, ty: np.ndarray, radius: np.ndarray,
                  owner: np.ndarray, slot: np.ndarray, dx: np.ndarray, dy: np.ndarray, radius_sum: np.ndarray,
                  params: Any, dist2: np.ndarray | None = None, *, parallel: bool | None = None
                  ) -> dict[str, Any] | None:
    """The compiled field_kernel_xy: a dict with phi (M,), grad (M,2), weight (P,) = loo_ij coef_ij,
    state (len(ROW_STATE), M), the row runs (start, count) and the inputs field_rate needs again;
    None when the pairs are not in owner runs (the caller then uses numpy).  ``parallel``: None picks
    the variant by NFATC_THREADS (and the size), True / False force it (the same values either way)."""
    ensure_compiled()
    c = _constants(params)
    arrays = dict(px=_f64(px), py=_f64(py), dx=_f64(dx), dy=_f64(dy), radius_sum=_f64(radius_sum),
                  dist2=_EMPTY if dist2 is None else _f64(dist2))
    has_dist2 = dist2 is not None
    rows = arrays["px"].shape[0]
    par = _use_parallel(rows, _field_minimum(), parallel)
    inputs = (arrays["px"], arrays["py"], _f64(tx), _f64(ty), _f64(radius), _i64(owner), _i64(slot), arrays["dx"],
              arrays["dy"], arrays["radius_sum"], arrays["dist2"], has_dist2, c["buffer"], c["Rs2"], c["Rw"],
              c["band_outer2"], c["ts2"], c["X"], c["Y"], c["cf2"], c["cf3"], c["cdf1"], c["cdf2"])
    if par:
        ok, state, weight, start, count = _field_forward_par(*inputs, BLOCK_ROWS, BLOCK_PAIRS)
    else:
        ok, state, weight, start, count = _field_forward(*inputs)
    if not ok:
        return None
    # The row powers by numpy, in the reference's own expressions (field.field_kernel_xy_numpy: D = N**k + A,
    # D_pow = where(D > 0, D, 1) ** (-1/k)): numpy's pow is SIMD code that differs from the C library's
    # (numba's) by an ulp in ~5 % of values on AVX-512 machines, and a closed loop amplifies that ulp to
    # visibly different trajectories within a few hundred steps.  Per row, not per pair: cheap.
    k = params.k
    D = state[_N] ** k + state[_A]
    D_pow = np.where(D > 0.0, D, 1.0) ** (-1.0 / k)
    if par:
        phi, grad = _field_finish_par(arrays["px"], arrays["py"], D, D_pow, c["neg_inv_k"], c["dgamma"], state,
                                      BLOCK_ROWS)
    else:
        phi, grad = _field_finish(arrays["px"], arrays["py"], D, D_pow, c["neg_inv_k"], c["dgamma"], state)
    return dict(arrays, phi=phi, grad=grad, weight=weight, state=state, start=start, count=count,
                has_dist2=has_dist2, constants=c)


def field_rate(forward: dict[str, Any], params: Any, vx: np.ndarray, vy: np.ndarray, dvx: np.ndarray,
               dvy: np.ndarray, *, parallel: bool | None = None) -> np.ndarray:
    """The compiled field_rate: d/dt grad_i (M,2) from what field_forward returned.  As in the numpy
    field_rate, the pair geometry is the forward evaluation's and the row constants (k, X, Y, the
    target scale) are ``params``'; N^(k-1) by numpy, as the reference computes it."""
    f, pair, c = forward, forward["constants"], _constants(params)
    Nkm1 = f["state"][_N] ** (params.k - 1.0)
    inputs = (f["px"], f["py"], f["start"], f["count"], f["dx"], f["dy"], f["radius_sum"], f["dist2"], f["has_dist2"],
              pair["buffer"], pair["Rs2"], f["state"], _f64(vx), _f64(vy), _f64(dvx), _f64(dvy), Nkm1, c["ts2"],
              c["X"], c["cd2f1"], c["cd2f2"], c["k"], c["neg_inv_k"], c["cDpm1"], c["dgamma"])
    if _use_parallel(f["px"].shape[0], _field_minimum(), parallel):
        return _field_rate_par(*inputs, BLOCK_ROWS)
    return _field_rate(*inputs)


def other_rate(forward: dict[str, Any], vx: np.ndarray, vy: np.ndarray, *, parallel: bool | None = None
               ) -> np.ndarray:
    """The compiled FieldResult.other_rate: sum_j (dPhi_i/dq_j) . v_j per row."""
    f = forward
    inputs = (f["start"], f["count"], f["weight"], f["dx"], f["dy"], _f64(vx), _f64(vy), f["state"][_AG])
    if _use_parallel(f["start"].shape[0], _field_minimum(), parallel):
        return _other_rate_par(*inputs, BLOCK_ROWS)
    return _other_rate(*inputs)


def _own_2d(a: Any, shape: tuple[int, int]) -> np.ndarray:
    """An own-path array as the kernels read it: (rows, K) float64, contiguous (a (rows, 1) column,
    or a scalar, repeated along the candidates; rows x K is small next to the pairs)."""
    a = np.asarray(a, dtype=np.float64)
    if a.shape == shape:
        return np.ascontiguousarray(a)
    return np.ascontiguousarray(np.broadcast_to(a, shape))



def _own_columns(own: tuple) -> tuple[list[np.ndarray], tuple[int, ...]]:
    """The own path of resolution._own_path as nine contiguous (rows, K) float64 columns, and (rows, K)."""
    t_mid, t_end, T, (mid_x, mid_y), (end_x, end_y), mean_speed, psi_end = own
    parts = (t_mid, t_end, T, mid_x, mid_y, end_x, end_y, mean_speed, psi_end)
    shape = np.broadcast_shapes(*(np.shape(a) for a in parts))
    if len(shape) != 2:
        raise ValueError(f"own path arrays must broadcast to (rows, candidates), not {shape}")
    return [_own_2d(a, shape) for a in parts], shape


def _reciprocal_columns(reciprocal: np.ndarray | None, velocity: tuple[np.ndarray, np.ndarray] | None
                        ) -> tuple[np.ndarray, bool, np.ndarray, np.ndarray]:
    """(twice, has_twice, vel_x, vel_y) for the kernels: the pairs planned for half each, and the rows'
    present velocity they need (empty arrays when no pair is)."""
    has_twice = reciprocal is not None and bool(np.any(reciprocal))
    if not has_twice:
        return np.zeros(0, dtype=np.bool_), False, _EMPTY, _EMPTY
    if velocity is None:
        raise ValueError("reciprocal pairs need the rows' present velocity")
    return np.ascontiguousarray(reciprocal, dtype=np.bool_), True, _f64(velocity[0]), _f64(velocity[1])


def _turn_columns(threat_turn: tuple | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """(heading_terms, speed_j, w_j, has_turn): the threats' present turn for their predicted paths, or
    empties.  heading_terms (5, P): psi_j, cos psi_j, sin psi_j, and cos, sin of psi_j + w_j
    THREAT_TURN_MEMORY (the heading once the predicted turn ends), from threat_turn's last four
    entries when it has them (the engine computes them once per aircraft and step), else here, with
    numpy, as resolution._threat_displacement computes them."""
    if threat_turn is None:
        return _EMPTY_TERMS, _EMPTY, _EMPTY, False
    psi_j, speed_j, w_j = (_f64(a) for a in threat_turn[:3])
    if len(threat_turn) == 7:
        trig = [np.asarray(a, dtype=np.float64) for a in threat_turn[3:]]
    else:
        turned = psi_j + w_j * THREAT_TURN_MEMORY
        trig = [np.cos(psi_j), np.sin(psi_j), np.cos(turned), np.sin(turned)]
    return np.ascontiguousarray(np.stack([psi_j, *trig])), speed_j, w_j, True


def predicted_offsets(dx: np.ndarray, dy: np.ndarray, rvx: np.ndarray, rvy: np.ndarray, horizon: np.ndarray,
                      sensing_radius: float, right_bias: np.ndarray | float = 0.0
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """resolution.predicted_offsets, compiled: the same arguments, the same values."""
    ensure_compiled()
    dx_ = _f64(dx)
    P = dx_.shape[0]
    full = lambda a: np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.float64), (P,)))   # noqa: E731
    return _predicted_offsets(dx_, full(dy), full(rvx), full(rvy), full(horizon), full(right_bias),
                              bool(np.any(right_bias)), (sensing_radius * (1.0 - 1e-9)) ** 2)


def own_path(heading: np.ndarray, speed: np.ndarray, turn_rate: np.ndarray, candidate_heading: np.ndarray,
             candidate_speed: np.ndarray, envelope: Any, horizon: np.ndarray, rows: np.ndarray,
             turn_rate_now: np.ndarray) -> tuple:
    """resolution._own_path, compiled: the same arguments, the same values, every array (rows, K)."""
    from . import resolution as res      # resolution imports this module: not at module level
    ensure_compiled()
    rows_ = _i64(rows)
    shape = np.broadcast_shapes(np.shape(candidate_heading), np.shape(candidate_speed))
    if len(shape) != 2 or shape[0] != rows_.shape[0]:
        raise ValueError(f"candidates must broadcast to (len(rows), K), not {shape}")
    t_mid, t_end, T, mid_x, mid_y, end_x, end_y, mean_speed, psi_end = _own_path(
        rows_, int(shape[1]), _f64(heading), _f64(speed), _f64(horizon), _f64(envelope.accel), _f64(envelope.decel),
        _f64(turn_rate), _f64(turn_rate_now), _own_2d(candidate_heading, shape), _own_2d(candidate_speed, shape),
        0.5 * float(envelope.roll_time), float(res.TURN_KEEP_ANGLE))
    return t_mid, t_end, T, (mid_x, mid_y), (end_x, end_y), mean_speed, psi_end


def command_cost(rows: np.ndarray, cand_heading: np.ndarray, cand_speed: np.ndarray, own: tuple,
                 heading: np.ndarray, previous_heading: np.ndarray, nominal_heading: np.ndarray,
                 bearing: np.ndarray | None, nominal_speed: np.ndarray, speed: np.ndarray, turn_rate_now: np.ndarray,
                 position: np.ndarray, own_radius: np.ndarray, workspace_radius: float) -> np.ndarray:
    """resolution._command_cost, compiled: the same arguments, the same values.  The weights are read
    from nav_core.resolution at every call."""
    from . import resolution as res      # resolution imports this module: not at module level
    ensure_compiled()
    (t_mid, t_end, T, mid_x, mid_y, end_x, end_y, mean_speed, psi_end), shape = _own_columns(own)
    shape = np.broadcast_shapes(shape, np.shape(cand_heading), np.shape(cand_speed))
    own2 = [_own_2d(a, shape) for a in (T, t_end, end_x, end_y, mean_speed, psi_end)]
    q = np.asarray(position, dtype=np.float64)
    return _command_cost(_i64(rows), int(shape[1]), _own_2d(cand_heading, shape), _own_2d(cand_speed, shape), *own2,
                         _f64(heading), _f64(previous_heading), _f64(nominal_heading),
                         _EMPTY if bearing is None else _f64(bearing), bearing is not None, _f64(nominal_speed),
                         _f64(speed), _f64(turn_rate_now), _f64(q[:, 0]), _f64(q[:, 1]), _f64(own_radius),
                         float(workspace_radius), float(res.TURN_KEEP_ANGLE), float(res.NOMINAL_WEIGHT),
                         float(res.PREVIOUS_COMMAND_WEIGHT), float(res.SPEED_WEIGHT), float(res.SPEED_CHANGE_WEIGHT),
                         float(res.RIGHT_TURN_PREFERENCE), float(res.BOUNDARY_COST))


def nearest_approach(own: tuple, owner_row: np.ndarray, dx: np.ndarray, dy: np.ndarray, vjx: np.ndarray,
                     vjy: np.ndarray, need2: np.ndarray, reciprocal: np.ndarray | None = None,
                     velocity: tuple[np.ndarray, np.ndarray] | None = None,
                     threat_turn: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, *,
                     parallel: bool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """resolution.nearest_approach, compiled: (P, K) squared nearest predicted distance over the
    look-ahead, the time it first drops below sqrt(need2) (inf: never within T), and the squared
    distance at the end of the look-ahead.  Same arguments, same values."""
    ensure_compiled()
    own2, shape = _own_columns(own)
    twice, has_twice, vel_x, vel_y = _reciprocal_columns(reciprocal, velocity)
    heading_terms, speed_j, w_j, has_turn = _turn_columns(threat_turn)
    owner = _i64(owner_row)
    K = int(shape[1])
    inputs = (*own2, K, owner, _f64(dx), _f64(dy), _f64(vjx), _f64(vjy), _f64(need2), twice, has_twice, vel_x, vel_y,
              heading_terms, speed_j, w_j, has_turn)
    block = max(1, BLOCK_WORK // max(K, 1))               # pairs per block: ~BLOCK_WORK pair-candidates
    if _use_parallel(owner.shape[0], 2 * block, parallel):
        return _nearest_approach_par(*inputs, BLOCK_ROWS, block)
    return _nearest_approach(*inputs)


def reduce_violations(own: tuple, owner_local: np.ndarray, starts: np.ndarray, dx: np.ndarray, dy: np.ndarray,
                      vjx: np.ndarray, vjy: np.ndarray, need: np.ndarray, separation: np.ndarray,
                      horizon: np.ndarray, firm: np.ndarray | None, reciprocal: np.ndarray | None,
                      velocity: tuple[np.ndarray, np.ndarray] | None, threat_turn: tuple | None, *,
                      parallel: bool | None = None):
    """resolution.reduce_violations, compiled and fused: the same arguments, the same Violations
    ((rows, K) each; rows = len(starts), the runs as np.*.reduceat takes them), without the (P, K)
    arrays of the numpy reference.  WORST_WEIGHT, FIRM_WEIGHT, PENALTY_OFFSET and OPENING_TOLERANCE
    are read from nav_core.resolution at every call (a change there is followed)."""
    from . import resolution as res      # resolution imports this module: not at module level
    ensure_compiled()
    own2, shape = _own_columns(own)
    R, K = int(shape[0]), int(shape[1])
    owner = _i64(owner_local)
    runs = _i64(starts)
    P = owner.shape[0]
    if runs.ndim != 1 or owner.ndim != 1:
        raise ValueError("owner_local and starts must be 1-d")
    if runs.size and (runs.min() < 0 or runs.max() >= P):
        raise IndexError(f"starts must lie in [0, {P}) (as np.add.reduceat needs)")
    if P and (owner.min() < -R or owner.max() >= R):
        raise IndexError(f"owner_local must index the {R} rows of own")
    if P and owner.min() < 0:                 # numpy's negative indices
        owner = np.where(owner < 0, owner + R, owner)
    counts = np.diff(runs, append=P)
    if runs.size and (counts.min() < 1 or not np.array_equal(owner[runs[0]:], np.repeat(owner[runs], counts))):
        # a run that does not advance (reduceat takes its first pair) or that mixes owners: the
        # kernel reads one owner per run, so the numpy reference computes these
        return res.reduce_violations(own, owner_local, starts, dx, dy, vjx, vjy, need, separation, horizon, firm,
                                     reciprocal, velocity, threat_turn)
    twice, has_twice, vel_x, vel_y = _reciprocal_columns(reciprocal, velocity)
    has_firm = firm is not None
    firm_ = np.ascontiguousarray(firm, dtype=np.bool_) if has_firm else np.zeros(0, dtype=np.bool_)
    heading_terms, speed_j, w_j, has_turn = _turn_columns(threat_turn)
    offset = float(res.PENALTY_OFFSET)
    opening = 1.0 - float(res.OPENING_TOLERANCE)
    inputs = (*own2, K, owner, runs, _f64(dx), _f64(dy), _f64(vjx), _f64(vjy), _f64(need), _f64(separation),
              _f64(horizon), firm_, has_firm, twice, has_twice, vel_x, vel_y, heading_terms, speed_j, w_j, has_turn,
              float(res.WORST_WEIGHT), float(res.FIRM_WEIGHT), offset, offset, opening)
    rows = runs.shape[0]
    # rows per block: ~BLOCK_WORK pair-candidates at the mean run length
    block = max(1, (BLOCK_WORK * max(rows, 1)) // (max(K, 1) * max(P, 1)))
    if _use_parallel(rows, 2 * block, parallel):
        result = _reduce_violations_par(*inputs, block)
    else:
        result = _reduce_violations(*inputs)
    feasible, conflict_cost, firm_violated, end_ratio, clearance = result
    return res.Violations(feasible=feasible, conflict_cost=conflict_cost, firm_violated=firm_violated,
                          end_ratio=end_ratio, clearance=clearance)


def warm_up() -> float:
    """Call every compiled kernel once on a tiny input (each type specialisation the engine uses),
    so that the compile, or the load from numba's on-disk cache, happens now and not inside the
    first step that needs the kernel: the serial kernels, and with NFATC_THREADS > 1 the parallel
    variants too (the serial ones still run calls of one block or less).  Seconds it took; 0 when
    the numpy kernels are selected."""
    if not use_compiled():
        return 0.0
    import time

    from .params import NFParams

    began = time.perf_counter()
    params = NFParams(workspace_radius=20.0, sensing_radius=3.0)
    x = np.array([0.0, 1.0])
    owner = np.array([0, 1])
    ones = np.ones((2, 1))
    own = (ones, ones, ones, (ones, ones), (ones, ones), ones, ones)
    from types import SimpleNamespace
    envelope = SimpleNamespace(accel=x + 1.0, decel=x + 1.0, roll_time=1.0)
    path = own_path(x, x, x, ones, ones, envelope, x, owner, x)
    for bearing in (x, None):
        command_cost(owner, ones, ones, path, x, x, x, bearing, x, x, x, np.zeros((2, 2)), x, 10.0)
    predicted_offsets(x, x, x, x, x, 3.0, x)
    for parallel in ((False, True) if thread_count() > 1 else (False,)):
        forward = field_forward(x, x, x, x, np.full(2, 0.3), owner, np.zeros(2, dtype=np.int64), x - 0.5, x + 0.5,
                                np.full(2, 0.6), params, parallel=parallel)
        other_rate(forward, x, x, parallel=parallel)
        field_rate(forward, params, x, x, x, x, parallel=parallel)
        nearest_approach(own, owner, x, x, x, x, x, owner > 0, (x, x), (x, x, x), parallel=parallel)
        nearest_approach(own, owner, x, x, x, x, x, parallel=parallel)
        reduce_violations(own, owner, np.array([0, 1]), x, x, x, x, x + 1, x + 1, x + 1, owner > 0, owner > 0, (x, x),
                          (x, x, x), parallel=parallel)
        reduce_violations(own, owner, np.array([0, 1]), x, x, x, x, x + 1, x + 1, x + 1, None, None, (x, x), None,
                          parallel=parallel)
    return time.perf_counter() - began
