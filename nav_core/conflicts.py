"""Predicted conflicts: pairs whose straight-line closest point of approach breaks separation.

Owns :func:`predicted_conflicts` (and its two halves, :func:`candidate_pairs_within_reach` and
:func:`closest_approach`): a pure, vectorised function of positions, velocities, radii and a
look-ahead time, with no simulation state, no I/O and never all N^2 pairs.  Used by the 3D viewer
to draw a line between the two aircraft of every predicted conflict (and of every loss of
separation, which is a conflict at t = 0).

Model (the usual short-term conflict alert): both entities keep their present velocity.  For a pair
(i, j) with relative position d0 = q_j - q_i and relative velocity w = v_j - v_i,

    d(t)   = d0 + w t                                   separation vector at time t
    t*     = clip(-(d0 . w) / (w . w), 0, T)            time of the closest point of approach (CPA)
                                                        within the look-ahead [0, T]; t* = 0 if w = 0
    d_cpa  = |d0 + w t*|                                distance at the CPA

and the pair is in conflict when d_cpa < s = r_i + r_j (the separation minimum of the pair, the same
rule as a loss of separation: |q_i - q_j| < r_i + r_j).  A pair already in loss of separation is a
conflict with t* >= 0 and d_cpa <= |d0|.  The time separation is first lost solves
|d0 + w t|^2 = s^2, i.e. (w . w) t^2 + 2 (d0 . w) t + |d0|^2 - s^2 = 0:

    t_los  = (-(d0 . w) - sqrt((d0 . w)^2 - (w . w)(|d0|^2 - s^2))) / (w . w)     (0 if |d0| < s)

Never all pairs: the look-ahead is cut into K slices of length tau = T / K.  A pair that comes
closer than s_ij during slice k (times t_k .. t_k + tau) was, at the slice start, within

    |d(t_k)| < s_ij + |w| tau  <=  2 r_max + 2 v_max tau          (triangle inequality)

of each other, so a KD-tree (scipy's cKDTree) over the positions extrapolated to t_k, queried with
that reach, finds every candidate of slice k; the union over k is exact (no conflict is missed) and
its size is proportional to the pairs that pass near each other, not to N^2.  K is chosen so that
the slice reach stays about four times the largest separation minimum (at most MAX_SLICES).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

MAX_SLICES = 16            # cap on the look-ahead slices (more only shrinks the candidate set)


@dataclass(frozen=True)
class Conflicts:
    """Pairs (first[k] < second[k], indices into the input arrays) in conflict within the
    look-ahead, with the time (s, in [0, T]) and distance of their closest point of approach and the
    time separation is first lost (0 for a pair in loss of separation now)."""

    first: np.ndarray       # (K,) int64
    second: np.ndarray      # (K,) int64
    time: np.ndarray        # (K,) float64, t* of the CPA
    distance: np.ndarray    # (K,) float64, d_cpa
    entry: np.ndarray       # (K,) float64, t_los <= t*

    @property
    def size(self) -> int:
        return int(self.first.size)

    @staticmethod
    def empty() -> "Conflicts":
        index = np.zeros(0, dtype=np.int64)
        value = np.zeros(0, dtype=np.float64)
        return Conflicts(index, index.copy(), value, value.copy(), value.copy())


def closest_approach(position: np.ndarray, velocity: np.ndarray, first: np.ndarray, second: np.ndarray,
                     lookahead: float) -> tuple[np.ndarray, np.ndarray]:
    """(t*, d_cpa) of each pair (first[k], second[k]) within [0, lookahead] (see the module docstring)."""
    d0 = position[second] - position[first]                 # relative position, (P, 2)
    w = velocity[second] - velocity[first]                   # relative velocity, (P, 2)
    ww = np.einsum("ij,ij->i", w, w)                         # |w|^2
    dw = np.einsum("ij,ij->i", d0, w)                        # d0 . w
    moving = ww > 0.0
    # t* = -(d0 . w) / |w|^2, clamped to the look-ahead; a pair without relative motion keeps its distance
    t_star = np.zeros(first.size, dtype=np.float64)
    np.divide(-dw, ww, out=t_star, where=moving)
    t_star = np.clip(t_star, 0.0, float(lookahead))
    gap = d0 + w * t_star[:, None]                           # d(t*) = d0 + w t*
    return t_star, np.hypot(gap[:, 0], gap[:, 1])


def candidate_pairs_within_reach(position: np.ndarray, velocity: np.ndarray, radius: np.ndarray,
                                 lookahead: float, slices: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (i < j) that could come closer than r_i + r_j within [0, lookahead], found with one
    KD-tree query per look-ahead slice (a superset of the conflicts; see the module docstring)."""
    n = position.shape[0]
    empty = np.zeros(0, dtype=np.int64)
    if n < 2:
        return empty, empty.copy()
    speed = np.hypot(velocity[:, 0], velocity[:, 1])
    v_max = float(speed.max())
    s_max = 2.0 * float(radius.max())                        # largest separation minimum r_i + r_j
    horizon = max(float(lookahead), 0.0)
    if slices is None:
        # slice length tau with 2 v_max tau ~ 3 s_max: a reach of about 4 s_max balances the trees
        # built (one per slice) against the candidate pairs (which grow with the reach squared)
        tau = 1.5 * s_max / v_max if v_max > 0.0 and s_max > 0.0 else horizon
        slices = 1 if horizon == 0.0 or tau <= 0.0 else max(1, math.ceil(min(horizon / tau, MAX_SLICES)))
    tau = horizon / slices
    # |d(t_k)| < s_ij + |w| tau <= s_max + 2 v_max tau  (the reach of one slice); a hair more for rounding
    reach = (s_max + 2.0 * v_max * tau) * (1.0 + 1e-9) + 1e-12
    keys = []
    for k in range(slices):                  # slice k covers t_k = k tau .. t_k + tau; together [0, T]
        moved = position + velocity * (k * tau)
        found = cKDTree(moved).query_pairs(reach, output_type="ndarray")
        if found.size:
            keys.append(found[:, 0].astype(np.int64) * n + found[:, 1].astype(np.int64))   # i < j: one key a pair
    if not keys:
        return empty, empty.copy()
    keys = np.sort(np.concatenate(keys))
    unique = keys[np.concatenate([[True], keys[1:] != keys[:-1]])]     # a pair found in several slices once
    return unique // n, unique % n


def predicted_conflicts(position: np.ndarray, velocity: np.ndarray, radius: np.ndarray, lookahead: float,
                        slices: int | None = None) -> Conflicts:
    """Pairs whose straight-line CPA within ``lookahead`` seconds is closer than r_i + r_j.

    position, velocity: (N, 2) in one length unit and that unit per second; radius: (N,) the
    protected radius of each entity; rows with a non-finite value take no part.  Pairs are ordered
    by (first, second)."""
    position = np.asarray(position, dtype=np.float64).reshape(-1, 2)
    velocity = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    radius = np.asarray(radius, dtype=np.float64).reshape(-1)
    if not (position.shape[0] == velocity.shape[0] == radius.shape[0]):
        raise ValueError("position, velocity and radius must describe the same entities")
    if not math.isfinite(lookahead) or lookahead < 0.0:
        raise ValueError(f"lookahead must be a finite time >= 0, not {lookahead!r}")
    usable = np.flatnonzero(np.isfinite(position).all(axis=1) & np.isfinite(velocity).all(axis=1)
                            & np.isfinite(radius) & (radius >= 0.0))
    if usable.size < 2:
        return Conflicts.empty()
    p, v, r = position[usable], velocity[usable], radius[usable]
    first, second = candidate_pairs_within_reach(p, v, r, lookahead, slices)
    if first.size == 0:
        return Conflicts.empty()
    t_star, d_cpa = closest_approach(p, v, first, second, lookahead)
    conflict = d_cpa < r[first] + r[second]                 # closer than the separation minimum r_i + r_j
    first, second, t_star, d_cpa = first[conflict], second[conflict], t_star[conflict], d_cpa[conflict]
    # d(t*) < s, so separation is lost by t* at the latest: the clamp only absorbs rounding in the root
    entry = np.minimum(loss_of_separation_time(p, v, r[first] + r[second], first, second), t_star)
    return Conflicts(usable[first], usable[second], t_star, d_cpa, entry)


def loss_of_separation_time(position: np.ndarray, velocity: np.ndarray, separation: np.ndarray,
                            first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """t_los of each pair (the earlier root of |d0 + w t| = s; 0 when already closer than s; +inf
    when the pair never comes closer than s)."""
    d0 = position[second] - position[first]
    w = velocity[second] - velocity[first]
    ww = np.einsum("ij,ij->i", w, w)
    dw = np.einsum("ij,ij->i", d0, w)
    gap2 = np.einsum("ij,ij->i", d0, d0) - separation * separation     # |d0|^2 - s^2
    disc = dw * dw - ww * gap2                                         # (d0 . w)^2 - |w|^2 (|d0|^2 - s^2)
    entry = np.full(first.size, np.inf)
    closing = (ww > 0.0) & (disc >= 0.0)
    np.divide(-dw - np.sqrt(np.where(closing, disc, 0.0)), ww, out=entry, where=closing)
    entry = np.where(gap2 < 0.0, 0.0, np.where(entry < 0.0, np.inf, entry))
    return entry
