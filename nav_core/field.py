"""The decentralised navigation function Phi_i and its exact gradients (spec: "Obstacle" .. "Potential").

Owns the maths of the potential, nothing else: given every evaluated agent's own position, target and
radius, and the list of (owner, threat) pairs of its close threat set, it returns Phi_i, dPhi_i/dq_i
and, per pair, dPhi_i/dq_j.  All of it is vectorised over agents and over pairs; the kernel is written
so that it also runs on complex arrays, which the control law uses for an exact complex-step
derivative of the gradient along the motion (phi_nh_dot) without hand-written Hessians.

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


def shaping(x: np.ndarray) -> np.ndarray:
    """L(x) = x^3 - 3x^2 + 3x = 1 - (1-x)^3."""
    return x * (x * (x - 3.0) + 3.0)


def shaping_derivative(x: np.ndarray) -> np.ndarray:
    """L'(x) = 3 (1-x)^2."""
    one_minus = 1.0 - x
    return 3.0 * one_minus * one_minus


def cooperation(G: np.ndarray, params: NFParams) -> tuple[np.ndarray, np.ndarray]:
    """f_i(G) = Y - 3Y/X^2 G^2 + 2Y/X^3 G^3 for G <= X, else 0; and f_i'(G)."""
    X, Y = params.coop_threshold, params.coop_max
    active = G.real <= X
    f = Y - (3.0 * Y / X**2) * G * G + (2.0 * Y / X**3) * G * G * G
    df = (-6.0 * Y / X**2) * G + (6.0 * Y / X**3) * G * G
    zero = np.zeros_like(f)
    return np.where(active, f, zero), np.where(active, df, zero)


@dataclass
class FieldResult:
    """Phi_i and its gradients for the evaluated rows, plus the pair list they were computed over."""

    phi: np.ndarray            # (M,)   Phi_i
    grad: np.ndarray           # (M,2)  dPhi_i/dq_i
    grad_other: np.ndarray     # (P,2)  dPhi_i/dq_j for pair p = (owner i, threat j)
    obstacle_product: np.ndarray  # (M,) G_i
    boundary: np.ndarray       # (M,)   beta_i
    pairs: PairList | None = None


def _segment_sum(values: np.ndarray, owner: np.ndarray, rows: int) -> np.ndarray:
    """Sum per owner of pair values (P,) or (P,2); complex-safe (bincount takes real weights)."""
    if values.ndim == 2:
        return np.stack([_segment_sum(values[:, c], owner, rows) for c in range(values.shape[1])], axis=1)
    if values.dtype == np.complex128:
        return (np.bincount(owner, weights=values.real, minlength=rows)
                + 1j * np.bincount(owner, weights=values.imag, minlength=rows))
    if values.dtype == np.float64:
        return np.bincount(owner, weights=values, minlength=rows)
    out = np.zeros(rows, dtype=values.dtype)     # other precisions (extended-precision checks)
    np.add.at(out, owner, values)
    return out


def leave_one_out_products(g: np.ndarray, owner: np.ndarray, slot: np.ndarray, rows: int,
                           width: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pair, the product of the owner's other factors; per row, the product of all (G_i).

    Uses prefix and suffix products over a padded (rows, width) table, never a division by g_ij
    (g_ij = 0 at contact).
    """
    if width == 0:
        return np.ones(0, dtype=g.dtype), np.ones(rows, dtype=g.dtype)
    table = np.ones((rows, width), dtype=g.dtype)
    table[owner, slot] = g
    prefix = np.cumprod(table, axis=1)
    suffix = np.cumprod(table[:, ::-1], axis=1)[:, ::-1]
    before = np.ones_like(table)
    before[:, 1:] = prefix[:, :-1]
    after = np.ones_like(table)
    after[:, :-1] = suffix[:, 1:]
    return before[owner, slot] * after[owner, slot], prefix[:, -1]


def field_kernel(position: np.ndarray, target: np.ndarray, radius: np.ndarray,
                 owner: np.ndarray, slot: np.ndarray, width: int,
                 delta: np.ndarray, radius_sum: np.ndarray, params: NFParams) -> FieldResult:
    """Phi_i, dPhi_i/dq_i and dPhi_i/dq_j for M rows and P (owner, threat) pairs.

    position (M,2) q_i, target (M,2) q_di, radius (M,) r_i; per pair: owner row, slot (column of the
    pair within its owner's row, < width), delta = q_i - q_j (P,2), radius_sum r_ij = r_i + r_j (P,).
    Pairs must already be close (|q_i - q_j| < R_s).  Real or complex position/delta.
    """
    rows = position.shape[0]
    R_w, R_s, k = params.workspace_radius, params.sensing_radius, params.k

    # --- obstacle functions g_ij over the close threat set ---------------------------------
    # beta_ij = |q_i - q_j|^2 - r_ij^2 ;  g_ij = L(beta_ij / (R_s^2 - r_ij^2))
    rij2 = radius_sum * radius_sum
    scale = R_s * R_s - rij2
    dist2 = delta[:, 0] * delta[:, 0] + delta[:, 1] * delta[:, 1]
    x = (dist2 - rij2) / scale
    x = np.where(x.real <= 0.0, 0.0 * x, x)          # contact/overlap: g_ij = 0
    g = shaping(x)
    # dg_ij/dq_i = L'(x) * 2 (q_i - q_j) / (R_s^2 - r_ij^2)  ( = -dg_ij/dq_j )
    dg_dqi = (shaping_derivative(x) * (2.0 / scale))[:, None] * delta

    # --- G_i = prod_j g_ij and its gradient (leave-one-out products) -----------------------
    loo, G = leave_one_out_products(g, owner, slot, rows, width)
    dG_dqi = _segment_sum(loo[:, None] * dg_dqi, owner, rows) if owner.size else np.zeros_like(position)

    # --- workspace boundary beta_i ----------------------------------------------------------
    # b0 = (R_w - r_i)^2 - |q_i|^2 ; beta_i = L(b0 / ((R_w - r_i)^2 - (R_w - R_s)^2)) if |q_i| > R_w - R_s
    inner = R_w - radius
    rho2 = position[:, 0] * position[:, 0] + position[:, 1] * position[:, 1]
    band_scale = inner * inner - (R_w - R_s) ** 2
    y = (inner * inner - rho2) / band_scale
    y = np.where(y.real <= 0.0, 0.0 * y, y)
    in_band = rho2.real > (R_w - R_s) ** 2
    beta = np.where(in_band, shaping(y), 1.0 + 0.0 * y)
    dbeta = np.where(in_band[:, None], (shaping_derivative(y) * (-2.0 / band_scale))[:, None] * position,
                     0.0 * position)

    # --- target gamma_i and cooperation f_i -------------------------------------------------
    offset = position - target
    gamma = (offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1]) / R_w**2   # gamma_i
    dgamma = (2.0 / R_w**2) * offset
    f, df = cooperation(G, params)                                                # f_i, f_i'(G)

    # --- Phi_i = N / (N^k + G beta)^(1/k),  N = gamma + f ------------------------------------
    N = gamma + f
    A = G * beta
    D = N**k + A
    collided = A.real <= 0.0
    D_safe = np.where(D.real > 0.0, D, 1.0 + 0.0 * D)
    D_pow = D_safe ** (-1.0 / k)
    phi = np.where(collided, 1.0 + 0.0 * N, N * D_pow)
    D_pow_m1 = D_pow / D_safe                       # D^(-1/k - 1)
    dphi_dN = D_pow_m1 * A                          # dPhi/dN  = G beta D^(-1/k-1)
    dphi_dA = (-1.0 / k) * N * D_pow_m1             # dPhi/d(G beta)
    dphi_dG = dphi_dN * df + dphi_dA * beta
    dphi_dbeta = dphi_dA * G
    grad = dphi_dN[:, None] * dgamma + dphi_dG[:, None] * dG_dqi + dphi_dbeta[:, None] * dbeta
    grad = np.where((D.real > 0.0)[:, None], grad, 0.0 * grad)
    # dPhi_i/dq_j = dPhi/dG * prod_{l != j} g_il * dg_ij/dq_j
    if owner.size:
        grad_other = -(dphi_dG[owner] * loo)[:, None] * dg_dqi
    else:
        grad_other = np.zeros((0, 2), dtype=grad.dtype)
    return FieldResult(phi=phi, grad=grad, grad_other=grad_other, obstacle_product=G, boundary=beta)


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
