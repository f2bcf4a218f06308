"""The decentralised navigation function Phi_i and its exact gradients (spec: "Obstacle" .. "Potential").

Owns the maths of the potential, nothing else: given every evaluated agent's own position, target and
radius, and the list of (owner, threat) pairs of its close threat set, it returns Phi_i, dPhi_i/dq_i
and, per pair, dPhi_i/dq_j.  All of it is vectorised over agents and over pairs; the kernel is written
so that ``field_rate`` can reuse its intermediates for the exact time derivative of the gradient
along the motion (forward mode), which the control law needs for phi_nh_dot.

Two implementations of the kernel: the numpy code below (``field_kernel_xy_numpy``,
``field_rate_numpy``: the reference) and the numba one in ``nav_core.compiled``.  ``field_kernel_xy``
and ``field_rate`` run the one ``nav_core.compiled.kernel_name()`` selects (NFATC_KERNEL=numpy|numba;
unset: numba when importable); both return the same FieldResult.  Non-float64 inputs (the
extended-precision checks) always run on numpy.

Public entry points:
    evaluate_field(q, radius, priority, target, params) -> (phi, grad)
    evaluate_field_pairs(...)                           -> FieldResult (phi, grad, pairs, dPhi_i/dq_j)
    field_at_points(agent, points, ...)                 -> FieldResult of one agent placed at each point
    field_on_grid(agent, xs, ys, q, radius, priority, target, params) -> Phi_agent over a grid (Fig. 4)
    shaping(x), cooperation(G, params)                  -> the paper's L(x) and f_i(G)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scipy.spatial import cKDTree

from .neighbours import PairList, sort_into_rows, threat_pairs
from .params import NFParams


# x = beta_ij / (R_s^2 - r_ij^2) below this is contact: |q_i - q_j| = r_ij computed in floating point
# lands within a few ulps of it, and Phi must read exactly 1 there (not 1 - O(x / N^k)).
CONTACT_TOLERANCE = 1e-12


def shaping(x: np.ndarray) -> np.ndarray:
    """L(x) = x^3 - 3x^2 + 3x = 1 - (1-x)^3."""
    return x * (x * (x - 3.0) + 3.0)


def shaping_derivative(x: np.ndarray) -> np.ndarray:
    """L'(x) = 3 (1-x)^2."""
    one_minus = 1.0 - x
    return 3.0 * one_minus * one_minus


def shaping_second_derivative(x: np.ndarray) -> np.ndarray:
    """L''(x) = -6 (1-x)."""
    return -6.0 * (1.0 - x)


def cooperation(G: np.ndarray, params: NFParams) -> tuple[np.ndarray, np.ndarray]:
    """f_i(G) = Y - 3Y/X^2 G^2 + 2Y/X^3 G^3 for G <= X, else 0; and f_i'(G)."""
    X, Y = params.coop_threshold, params.coop_max
    active = G <= X
    f = Y - (3.0 * Y / X**2) * G * G + (2.0 * Y / X**3) * G * G * G
    df = (-6.0 * Y / X**2) * G + (6.0 * Y / X**3) * G * G
    zero = np.zeros_like(f)
    return np.where(active, f, zero), np.where(active, df, zero)


@dataclass
class FieldResult:
    """Phi_i and its gradients for the evaluated rows, plus what the time derivative reuses."""

    phi: np.ndarray               # (M,)   Phi_i
    grad: np.ndarray              # (M,2)  dPhi_i/dq_i
    obstacle_product: np.ndarray  # (M,)   G_i
    boundary: np.ndarray          # (M,)   beta_i
    pairs: PairList | None = None
    primal: "_Primal | None" = None   # intermediates for field_rate and the pair gradients

    def other_rate(self, vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
        """sum_j (dPhi_i/dq_j) . v_j per row, for per-pair threat velocities (vx, vy).

        dPhi_i/dq_j = -dPhi/dG_i * loo_ij * dg_ij/dq_i, and dPhi/dG_i is per row: it leaves the sum."""
        p = self.primal
        if isinstance(p, _CompiledPrimal):
            from . import compiled
            return compiled.other_rate(p.forward, vx, vy)
        return -p.a_G * _segment_sum(p.weight * (p.dx * vx + p.dy * vy), p.owner, p.px.shape[0])

    @property
    def grad_other(self) -> np.ndarray:
        """(P,2) dPhi_i/dq_j for pair p = (owner i, threat j)."""
        p = self.primal
        factor = -p.a_G[p.owner] * p.weight
        return np.column_stack([factor * p.dx, factor * p.dy])


@dataclass
class _Primal:
    """Intermediates of one field evaluation, kept for the forward-mode time derivative."""

    owner: np.ndarray
    row_products: RowProducts
    px: np.ndarray
    py: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    inv_scale: np.ndarray         # 1 / (R_s^2 - r_ij^2)
    x: np.ndarray
    g: np.ndarray
    dL: np.ndarray                # L'(x)
    coef: np.ndarray              # dg_ij/dq_i = coef * (q_i - q_j)
    loo: np.ndarray
    weight: np.ndarray            # loo * coef: grad G_i = sum weight * (q_i - q_j)
    G: np.ndarray
    dGx: np.ndarray
    dGy: np.ndarray
    in_band: np.ndarray
    y: np.ndarray
    band_scale: np.ndarray
    beta: np.ndarray
    dbeta_coef: np.ndarray        # dbeta/dq_i = dbeta_coef * q_i
    ox: np.ndarray                # q_i - q_di
    oy: np.ndarray
    gamma: np.ndarray
    f: np.ndarray
    df: np.ndarray
    N: np.ndarray
    A: np.ndarray
    D: np.ndarray
    D_pow_m1: np.ndarray
    a_N: np.ndarray
    a_A: np.ndarray
    a_G: np.ndarray
    a_beta: np.ndarray
    valid: np.ndarray             # D > 0


class _CompiledPrimal:
    """What the compiled kernel keeps of one field evaluation (nav_core.compiled.field_forward): the
    pair inputs, weight = loo * coef per pair, and the per-row intermediates, read by the names of
    _Primal (G, beta, gamma, a_G, ...; in_band and valid as bool).  The per-pair intermediates that
    only the numpy rate needs (x, g, loo, coef, ...) are recomputed inside the compiled rate kernel."""

    _BOOL = ("in_band", "valid")

    def __init__(self, forward: dict, owner: np.ndarray):
        self.forward = forward
        self.owner = owner
        self.px, self.py = forward["px"], forward["py"]
        self.dx, self.dy = forward["dx"], forward["dy"]
        self.weight = forward["weight"]

    def __getattr__(self, name: str):
        from .compiled import ROW_STATE
        if name in ROW_STATE:
            value = self.forward["state"][ROW_STATE.index(name)]
            return value != 0.0 if name in self._BOOL else value
        raise AttributeError(f"{name!r}: not kept by the compiled field kernel (NFATC_KERNEL=numpy keeps it)")


def _segment_sum(values: np.ndarray, owner: np.ndarray, rows: int) -> np.ndarray:
    """Sum per owner of pair values (P,); bincount for float64, add.at for other precisions."""
    if values.dtype == np.float64:
        return np.bincount(owner, weights=values, minlength=rows)
    out = np.zeros(rows, dtype=values.dtype)     # other precisions (extended-precision checks)
    np.add.at(out, owner, values)
    return out


class RowProducts:
    """Leave-one-out products of each owner's factors, without ever dividing by a factor.

    The pairs are laid out slot-major: owners ranked by how many pairs they have (most first),
    then slot k of every owner with more than k pairs forms one contiguous run of n_k entries.
    Prefix and suffix products walk those runs (one numpy call per slot: a loop over neighbour
    slots, never over agents), so the work is O(pairs) on contiguous memory.  ``products`` gives
    loo_p = prod_{l != p} g_l and G_i = prod g; ``rates`` the time derivative of loo_p by dual
    numbers, (a, a')(b, b') = (ab, a'b + ab').
    """

    def __init__(self, owner: np.ndarray, slot: np.ndarray, rows: int, width: int,
                 counts: np.ndarray | None = None):
        self.rows, self.width = rows, width
        if counts is None:
            counts = np.bincount(owner, minlength=rows) if owner.size else np.zeros(rows, dtype=np.int64)
        order = np.argsort(-counts.astype(np.int16 if width < 32000 else np.int64), kind="stable")
        rank = np.empty(rows, dtype=np.int64)
        rank[order] = np.arange(rows)
        self.rank_of_row = rank
        ranked = counts[order]
        # n_k = #(counts > k) = rows - #(counts <= k)
        runs = (rows - np.cumsum(np.bincount(ranked, minlength=width + 1)))[:width]
        self.runs = runs.tolist()
        self.offsets = (np.cumsum(runs) - runs).tolist()
        # slot-major position of every pair
        self.position = (np.cumsum(runs) - runs).take(slot) + rank.take(owner) if owner.size else np.zeros(0, dtype=np.int64)

    def _slot_major(self, values: np.ndarray) -> np.ndarray:
        out = np.empty_like(values)
        out[self.position] = values
        return out

    def products(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.width == 0:
            return np.ones(0, dtype=g.dtype), np.ones(self.rows, dtype=g.dtype)
        t = self._slot_major(g)
        before = np.empty_like(t)                  # prod of the owner's earlier slots
        after = np.empty_like(t)                   # prod of its later slots
        running = np.ones(self.runs[0], dtype=g.dtype)
        for start, n in zip(self.offsets, self.runs):
            before[start:start + n] = running[:n]
            running[:n] *= t[start:start + n]
        G_ranked = running
        running = np.ones(self.runs[0], dtype=g.dtype)
        for start, n in zip(reversed(self.offsets), reversed(self.runs)):
            after[start:start + n] = running[:n]
            running[:n] *= t[start:start + n]
        self._t, self._before, self._after = t, before, after
        G = np.ones(self.rows, dtype=g.dtype)
        present = self.rank_of_row < self.runs[0]
        G[present] = G_ranked[self.rank_of_row[present]]
        return (before * after)[self.position], G

    def rates(self, g_rate: np.ndarray) -> np.ndarray:
        """d/dt of loo_p given g' per pair (after ``products``)."""
        if self.width == 0:
            return np.zeros(0, dtype=g_rate.dtype)
        t, before, after = self._t, self._before, self._after
        dt = self._slot_major(g_rate)
        before_rate = np.empty_like(dt)
        after_rate = np.empty_like(dt)
        value = np.ones(self.runs[0], dtype=dt.dtype)
        rate = np.zeros(self.runs[0], dtype=dt.dtype)
        for start, n in zip(self.offsets, self.runs):
            before_rate[start:start + n] = rate[:n]
            rate[:n] = rate[:n] * t[start:start + n] + value[:n] * dt[start:start + n]
            value[:n] *= t[start:start + n]
        value = np.ones(self.runs[0], dtype=dt.dtype)
        rate = np.zeros(self.runs[0], dtype=dt.dtype)
        for start, n in zip(reversed(self.offsets), reversed(self.runs)):
            after_rate[start:start + n] = rate[:n]
            rate[:n] = rate[:n] * t[start:start + n] + value[:n] * dt[start:start + n]
            value[:n] *= t[start:start + n]
        return (before_rate * after + before * after_rate)[self.position]


def field_kernel_xy_numpy(px: np.ndarray, py: np.ndarray, tx: np.ndarray, ty: np.ndarray, radius: np.ndarray,
                    owner: np.ndarray, slot: np.ndarray, width: int, dx: np.ndarray, dy: np.ndarray,
                    radius_sum: np.ndarray, params: NFParams, dist2: np.ndarray | None = None,
                    counts: np.ndarray | None = None) -> FieldResult:
    """Phi_i, dPhi_i/dq_i and dPhi_i/dq_j on component arrays: the numpy reference of field_kernel_xy.

    px, py: q_i of the M rows; tx, ty: q_di; radius: r_i; per pair: owner row, slot (< width),
    dx, dy = q_i - q_j, radius_sum = r_i + r_j, optionally dist2 = |q_i - q_j|^2 and the pairs per
    row (counts) when the caller has them.  Pairs must already be close (|q_i - q_j| < R_s).
    """
    rows = px.shape[0]
    R_w, R_s, k = params.workspace_radius, params.sensing_radius, params.k
    row_products = RowProducts(owner, slot, rows, width, counts)

    # --- obstacle functions over the close threat set ---------------------------------------
    # beta_ij = |q_i - q_j|^2 - r_ij^2 ;  g_ij = L(x), x = beta_ij / (R_s^2 - r_ij^2)
    rij = radius_sum + params.separation_buffer if params.separation_buffer else radius_sum
    rij2 = rij * rij
    inv_scale = 1.0 / (R_s * R_s - rij2)
    x = ((dx * dx + dy * dy) if dist2 is None else dist2) - rij2
    x *= inv_scale
    x[x < CONTACT_TOLERANCE] = 0.0                    # contact/overlap (to rounding): g_ij = 0
    g = shaping(x)
    dL = shaping_derivative(x)
    coef = (2.0 * dL) * inv_scale                     # dg_ij/dq_i = L'(x) 2 (q_i - q_j) / (R_s^2 - r_ij^2)

    # --- G_i = prod_j g_ij and grad G_i (leave-one-out products) --------------------------------
    loo, G = row_products.products(g)
    weight = loo * coef
    dGx = _segment_sum(weight * dx, owner, rows)
    dGy = _segment_sum(weight * dy, owner, rows)

    # --- workspace boundary beta_i ----------------------------------------------------------------
    # b0 = (R_w - r_i)^2 - |q_i|^2 ; beta_i = L(b0 / ((R_w - r_i)^2 - (R_w - R_s)^2)) if |q_i| > R_w - R_s
    inner2 = (R_w - radius) ** 2
    rho2 = px * px + py * py
    band_scale = inner2 - (R_w - R_s) ** 2
    y = (inner2 - rho2) / band_scale
    y[y < CONTACT_TOLERANCE] = 0.0                    # touching the boundary (to rounding): beta_i = 0
    in_band = rho2 > (R_w - R_s) ** 2
    beta = np.where(in_band, shaping(y), 1.0)
    dbeta_coef = np.where(in_band, shaping_derivative(y) * (-2.0 / band_scale), 0.0)

    # --- target gamma_i and cooperation f_i ---------------------------------------------------------
    ox, oy = px - tx, py - ty
    gamma = (ox * ox + oy * oy) / params.target_scale**2                         # gamma_i = |q_i - q_di|^2 / R_w^2
    f, df = cooperation(G, params)                                               # f_i, f_i'(G)

    # --- Phi_i = N / (N^k + G beta)^(1/k),  N = gamma + f ----------------------------------------------
    N = gamma + f
    A = G * beta
    D = N**k + A
    valid = D > 0.0
    D_safe = np.where(valid, D, 1.0)
    D_pow = D_safe ** (-1.0 / k)
    phi = np.where(A <= 0.0, 1.0, N * D_pow)
    D_pow_m1 = D_pow / D_safe                       # D^(-1/k - 1)
    a_N = D_pow_m1 * A                              # dPhi/dN  = G beta D^(-1/k-1)
    a_A = (-1.0 / k) * N * D_pow_m1                 # dPhi/d(G beta)
    a_G = np.where(valid, a_N * df + a_A * beta, 0.0)
    a_beta = np.where(valid, a_A * G, 0.0)
    a_N = np.where(valid, a_N, 0.0)
    dgamma = 2.0 / params.target_scale**2
    grad_x = a_N * dgamma * ox + a_G * dGx + a_beta * dbeta_coef * px
    grad_y = a_N * dgamma * oy + a_G * dGy + a_beta * dbeta_coef * py
    primal = _Primal(owner=owner, row_products=row_products, px=px, py=py, dx=dx, dy=dy,
                     inv_scale=inv_scale, x=x, g=g, dL=dL, coef=coef, loo=loo, weight=weight, G=G, dGx=dGx,
                     dGy=dGy, in_band=in_band, y=y, band_scale=band_scale, beta=beta, dbeta_coef=dbeta_coef, ox=ox,
                     oy=oy, gamma=gamma, f=f, df=df, N=N, A=A, D=D_safe, D_pow_m1=D_pow_m1, a_N=a_N, a_A=a_A,
                     a_G=a_G, a_beta=a_beta, valid=valid)
    # dPhi_i/dq_j = dPhi/dG * prod_{l != j} g_il * dg_ij/dq_j (FieldResult.grad_other, .other_rate)
    return FieldResult(phi=phi, grad=np.column_stack([grad_x, grad_y]), obstacle_product=G, boundary=beta,
                       primal=primal)


def field_rate_numpy(result: FieldResult, params: NFParams, vx: np.ndarray, vy: np.ndarray, dvx: np.ndarray,
               dvy: np.ndarray) -> np.ndarray:
    """d/dt of grad_i (M,2) along a motion: own velocity (vx, vy) per row, and per pair the
    relative velocity (dvx, dvy) = d/dt (q_i - q_j).  Forward-mode derivative of field_kernel_xy,
    reusing its intermediates (exact to rounding; checked against finite differences in tests).
    The numpy reference of field_rate (needs a result of field_kernel_xy_numpy)."""
    p = result.primal
    rows = p.px.shape[0]
    k, X, Y = params.k, params.coop_threshold, params.coop_max
    owner = p.owner

    # pairs: x' = 2 (q_i - q_j).(q_i - q_j)' / (R_s^2 - r_ij^2), g' = L'(x) x'
    x_rate = (p.dx * dvx + p.dy * dvy) * (2.0 * p.inv_scale)
    x_rate[p.x <= 0.0] = 0.0                                 # clamped at contact
    g_rate = p.dL * x_rate
    # (dg_ij/dq_i)' = 2/(R_s^2 - r_ij^2) (L''(x) x' (q_i - q_j) + L'(x) (q_i - q_j)')
    coef_rate = (2.0 * shaping_second_derivative(p.x) * x_rate) * p.inv_scale
    loo_rate = p.row_products.rates(g_rate)                 # d/dt prod_{l != p} g_l
    G_rate = _segment_sum(p.loo * g_rate, owner, rows)
    w_rate = loo_rate * p.coef + p.loo * coef_rate
    w = p.weight
    dGx_rate = _segment_sum(w_rate * p.dx + w * dvx, owner, rows)
    dGy_rate = _segment_sum(w_rate * p.dy + w * dvy, owner, rows)

    # rows: boundary, target, cooperation
    y_rate = np.where(p.in_band & (p.y > 0.0), -2.0 * (p.px * vx + p.py * vy) / p.band_scale, 0.0)
    beta_rate = np.where(p.in_band, shaping_derivative(p.y) * y_rate, 0.0)
    dbeta_coef_rate = np.where(p.in_band, shaping_second_derivative(p.y) * y_rate * (-2.0 / p.band_scale), 0.0)
    gamma_rate = 2.0 * (p.ox * vx + p.oy * vy) / params.target_scale**2
    coop = p.G <= X
    d2f = np.where(coop, -6.0 * Y / X**2 + 12.0 * Y / X**3 * p.G, 0.0)          # f''(G)
    f_rate = p.df * G_rate
    df_rate = d2f * G_rate

    # Phi's coefficients: a_N = A D^(-1/k-1), a_A = -N D^(-1/k-1)/k, a_G = a_N f' + a_A beta, a_beta = a_A G
    N_rate = gamma_rate + f_rate
    A_rate = G_rate * p.beta + p.G * beta_rate
    D_rate = k * p.N ** (k - 1.0) * N_rate + A_rate
    D_pow_m1_rate = (-1.0 / k - 1.0) * p.D_pow_m1 * D_rate / p.D
    a_N_rate = D_pow_m1_rate * p.A + p.D_pow_m1 * A_rate
    a_A_rate = (-1.0 / k) * (N_rate * p.D_pow_m1 + p.N * D_pow_m1_rate)
    a_G_rate = a_N_rate * p.df + p.a_N * df_rate + a_A_rate * p.beta + p.a_A * beta_rate
    a_beta_rate = a_A_rate * p.G + p.a_A * G_rate
    valid = p.valid
    a_N_rate = np.where(valid, a_N_rate, 0.0)
    a_G_rate = np.where(valid, a_G_rate, 0.0)
    a_beta_rate = np.where(valid, a_beta_rate, 0.0)
    dgamma = 2.0 / params.target_scale**2
    rate_x = (a_N_rate * dgamma * p.ox + p.a_N * dgamma * vx + a_G_rate * p.dGx + p.a_G * dGx_rate
              + a_beta_rate * p.dbeta_coef * p.px + p.a_beta * (dbeta_coef_rate * p.px + p.dbeta_coef * vx))
    rate_y = (a_N_rate * dgamma * p.oy + p.a_N * dgamma * vy + a_G_rate * p.dGy + p.a_G * dGy_rate
              + a_beta_rate * p.dbeta_coef * p.py + p.a_beta * (dbeta_coef_rate * p.py + p.dbeta_coef * vy))
    return np.column_stack([rate_x, rate_y])


def _compiled_selected(*arrays: np.ndarray | None) -> bool:
    """The compiled kernel is selected (nav_core.compiled.kernel_name) and every array is float64."""
    from . import compiled
    if not compiled.use_compiled():
        return False
    return all(a is None or (isinstance(a, np.ndarray) and a.dtype == np.float64) for a in arrays)


def field_kernel_xy(px: np.ndarray, py: np.ndarray, tx: np.ndarray, ty: np.ndarray, radius: np.ndarray,
                    owner: np.ndarray, slot: np.ndarray, width: int, dx: np.ndarray, dy: np.ndarray,
                    radius_sum: np.ndarray, params: NFParams, dist2: np.ndarray | None = None,
                    counts: np.ndarray | None = None) -> FieldResult:
    """Phi_i, dPhi_i/dq_i and dPhi_i/dq_j on component arrays (the engine's fast path).

    px, py: q_i of the M rows; tx, ty: q_di; radius: r_i; per pair: owner row, slot (< width),
    dx, dy = q_i - q_j, radius_sum = r_i + r_j, optionally dist2 = |q_i - q_j|^2 and the pairs per
    row (counts) when the caller has them.  Pairs must already be close (|q_i - q_j| < R_s).
    Runs the selected kernel (compiled: pairs sorted by owner, slot = position in the owner's run;
    any other layout, or non-float64 input, runs on numpy).
    """
    if _compiled_selected(px, py, tx, ty, radius, dx, dy, radius_sum, dist2):
        from . import compiled
        forward = compiled.field_forward(px, py, tx, ty, radius, owner, slot, dx, dy, radius_sum, params, dist2)
        if forward is not None:
            primal = _CompiledPrimal(forward, owner)
            state = forward["state"]
            return FieldResult(phi=forward["phi"], grad=forward["grad"],
                               obstacle_product=state[compiled.ROW_STATE.index("G")],
                               boundary=state[compiled.ROW_STATE.index("beta")], primal=primal)
    return field_kernel_xy_numpy(px, py, tx, ty, radius, owner, slot, width, dx, dy, radius_sum, params,
                                 dist2=dist2, counts=counts)


def field_rate(result: FieldResult, params: NFParams, vx: np.ndarray, vy: np.ndarray, dvx: np.ndarray,
               dvy: np.ndarray) -> np.ndarray:
    """d/dt of grad_i (M,2) along a motion: own velocity (vx, vy) per row, and per pair the
    relative velocity (dvx, dvy) = d/dt (q_i - q_j).  Forward-mode derivative of field_kernel_xy
    by the kernel that evaluated ``result`` (compiled or numpy)."""
    if isinstance(result.primal, _CompiledPrimal):
        from . import compiled
        return compiled.field_rate(result.primal.forward, params, vx, vy, dvx, dvy)
    return field_rate_numpy(result, params, vx, vy, dvx, dvy)


def field_kernel(position: np.ndarray, target: np.ndarray, radius: np.ndarray,
                 owner: np.ndarray, slot: np.ndarray, width: int,
                 delta: np.ndarray, radius_sum: np.ndarray, params: NFParams) -> FieldResult:
    """Phi_i, dPhi_i/dq_i and dPhi_i/dq_j for M rows and P (owner, threat) pairs.

    position (M,2) q_i, target (M,2) q_di, radius (M,) r_i; per pair: owner row, slot (column of the
    pair within its owner's row, < width), delta = q_i - q_j (P,2), radius_sum r_ij = r_i + r_j (P,).
    Pairs must already be close (|q_i - q_j| < R_s).
    """
    position = np.asarray(position)
    target = np.asarray(target)
    delta = np.asarray(delta).reshape(-1, 2)
    return field_kernel_xy(np.ascontiguousarray(position[:, 0]), np.ascontiguousarray(position[:, 1]),
                           np.ascontiguousarray(target[:, 0]), np.ascontiguousarray(target[:, 1]),
                           np.asarray(radius), owner, slot, width, np.ascontiguousarray(delta[:, 0]),
                           np.ascontiguousarray(delta[:, 1]), np.asarray(radius_sum), params)


def evaluate_field_pairs(q: np.ndarray, radius: np.ndarray, priority: np.ndarray, target: np.ndarray,
                         params: NFParams, evaluated: np.ndarray | None = None) -> FieldResult:
    """Phi_i and gradients of every agent (or of the ``evaluated`` mask), each over its own close
    threat set T_i = {j != i : c_j <= c_i, |q_i - q_j| < R_s}; also returns the pairs used."""
    q = np.asarray(q, dtype=float)
    radius = np.asarray(radius, dtype=float)
    priority = np.asarray(priority)
    target = np.asarray(target, dtype=float)
    n = q.shape[0]
    owner_mask = np.ones(n, dtype=bool) if evaluated is None else np.asarray(evaluated, dtype=bool)
    pairs = threat_pairs(q, priority, owner_mask, params.sensing_radius)
    rows = np.flatnonzero(owner_mask)
    row_of = np.full(n, -1, dtype=np.int64)
    row_of[rows] = np.arange(rows.size)
    result = field_kernel(q[rows], target[rows], radius[rows], row_of[pairs.owner], pairs.slot, pairs.width,
                          q[pairs.owner] - q[pairs.other], radius[pairs.owner] + radius[pairs.other], params)
    result.pairs = pairs
    return result


def evaluate_field(q: np.ndarray, radius: np.ndarray, priority: np.ndarray, target: np.ndarray,
                   params: NFParams) -> tuple[np.ndarray, np.ndarray]:
    """phi (N,) = Phi_i and grad (N,2) = dPhi_i/dq_i of every agent, each with its own close threat set.

    q (N,2), radius (N,), priority (N,) int >= 0, target (N,2).  Pure function.
    """
    result = evaluate_field_pairs(q, radius, priority, target, params)
    return result.phi, result.grad


def field_at_points(agent: int, points: np.ndarray, q: np.ndarray, radius: np.ndarray, priority: np.ndarray,
                    target: np.ndarray, params: NFParams) -> FieldResult:
    """Phi of one agent (and G_i, beta_i) if it stood at each of the points, everyone else fixed.

    Cost is O(points * close threats): a tree finds the threats within R_s of each point.
    """
    q = np.asarray(q, dtype=float)
    radius = np.asarray(radius, dtype=float)
    priority = np.asarray(priority)
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    m = points.shape[0]
    threat = np.flatnonzero((priority <= priority[agent]) & (np.arange(q.shape[0]) != agent)) \
        if priority[agent] > 0 else np.zeros(0, dtype=np.int64)
    if threat.size:
        close = cKDTree(points).sparse_distance_matrix(cKDTree(q[threat]), params.sensing_radius,
                                                       output_type="ndarray")
        close = close[close["v"] < params.sensing_radius]
        pairs = sort_into_rows(close["i"].astype(np.int64), threat[close["j"]].astype(np.int64))
    else:
        pairs = sort_into_rows(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    result = field_kernel(points, np.broadcast_to(np.asarray(target, dtype=float)[agent], points.shape),
                          np.full(m, radius[agent]), pairs.owner, pairs.slot, pairs.width,
                          points[pairs.owner] - q[pairs.other], radius[agent] + radius[pairs.other], params)
    result.pairs = pairs
    return result


def field_on_grid(agent: int, xs: np.ndarray, ys: np.ndarray, q: np.ndarray, radius: np.ndarray,
                  priority: np.ndarray, target: np.ndarray, params: NFParams) -> np.ndarray:
    """Phi of one agent over the grid xs x ys (shape (len(ys), len(xs))), everyone else fixed (Fig. 4).

    Cells outside the workspace, or inside another agent's disc, read 1 (the collision value).
    """
    gx, gy = np.meshgrid(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float))
    cells = np.column_stack([gx.ravel(), gy.ravel()])
    phi = field_at_points(agent, cells, q, radius, priority, target, params).phi.copy()
    outside = np.hypot(cells[:, 0], cells[:, 1]) + np.asarray(radius, dtype=float)[agent] >= params.workspace_radius
    phi[outside] = 1.0
    return phi.reshape(gx.shape)
