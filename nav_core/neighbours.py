"""Neighbour search: which agents sense which, without ever forming all N^2 pairs.

Owns: candidate pairs within a cut-off (scipy's cKDTree, O(N log N) build, output proportional to
the pairs found), the Verlet-style cache that reuses candidates while nobody has moved more than
half the skin, and the threat-set filter that turns candidates into the directed close threat
pairs (owner i, threat j) of the spec:  j in T_i  iff  j != i and c_j <= c_i, and |q_i - q_j| < R_s;
a class-0 entity avoids nobody (its threat set is empty), so sensing is mutual iff c_i == c_j != 0.
Pairs come sorted by owner with a slot number (the pair's column within its owner's row), which is
the layout the field kernel's leave-one-out products use.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree


@dataclass
class PairList:
    """Directed pairs sorted by owner.  owner/other index the same agent arrays."""

    owner: np.ndarray   # (P,) int64
    other: np.ndarray   # (P,) int64
    slot: np.ndarray    # (P,) int64, column of the pair within its owner's row
    width: int          # max pairs per owner (0 if none)

    @property
    def size(self) -> int:
        return int(self.owner.size)


def candidate_pairs(position: np.ndarray, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """Undirected pairs (i < j) with |q_i - q_j| <= cutoff, as two int64 arrays."""
    if position.shape[0] < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy()
    tree = cKDTree(position)
    found = tree.query_pairs(cutoff, output_type="ndarray")
    return found[:, 0].astype(np.int64), found[:, 1].astype(np.int64)


def sort_into_rows(owner: np.ndarray, other: np.ndarray) -> PairList:
    """Order directed pairs by owner (then threat) and number them within each owner's row.

    The order fixes the order of the products G_i = prod g_ij, so the same configuration gives
    bit-identical Phi whatever order the tree reported the pairs in."""
    order = np.lexsort((other, owner))      # by owner, then threat: a deterministic product order
    owner, other = owner[order], other[order]
    if owner.size == 0:
        return PairList(owner, other, np.zeros(0, dtype=np.int64), 0)
    first = np.ones(owner.size, dtype=bool)
    first[1:] = owner[1:] != owner[:-1]
    starts = np.flatnonzero(first)
    run_start = np.repeat(starts, np.diff(np.append(starts, owner.size)))
    slot = np.arange(owner.size, dtype=np.int64) - run_start
    return PairList(owner, other, slot, int(slot.max()) + 1)


def directed_threats(i: np.ndarray, j: np.ndarray, position: np.ndarray, priority: np.ndarray,
                     owner_mask: np.ndarray, sensing_radius: float) -> PairList:
    """From undirected candidates, the directed close threat pairs (owner, threat) of the spec.

    Owner must be in ``owner_mask`` (the agents whose field is evaluated); the threat j of owner i
    satisfies c_j <= c_i and the strict |q_i - q_j| < R_s.
    """
    delta = position[i] - position[j]
    close = np.einsum("ij,ij->i", delta, delta) < sensing_radius * sensing_radius
    i, j = i[close], j[close]
    a = np.concatenate([i, j])
    b = np.concatenate([j, i])
    keep = owner_mask[a] & (priority[a] > 0) & (priority[b] <= priority[a])   # class 0 avoids nobody
    return sort_into_rows(a[keep], b[keep])


@dataclass
class DirectedCandidates:
    """Both directions of every undirected candidate, sorted by owner once per neighbour build.

    ``pair`` indexes the undirected arrays; ``sign`` is +1 where owner is the pair's first index
    (so q_owner - q_other = sign * (q_i - q_j)).  Masking keeps the order, so a step needs no sort.
    """

    owner: np.ndarray
    other: np.ndarray
    pair: np.ndarray
    sign: np.ndarray


def stable_order(keys: np.ndarray) -> np.ndarray:
    """argsort(keys, kind="stable") for non-negative int keys < 2^32, as two 16-bit radix passes
    (numpy radix-sorts 16-bit keys in O(n); a comparison sort of ~10^5 random keys is 3x slower)."""
    keys = np.asarray(keys, dtype=np.int64)
    low = np.argsort((keys & 0xFFFF).astype(np.uint16), kind="stable")
    if keys.size == 0 or keys.max() < 0x10000:
        return low
    high = np.argsort((keys[low] >> 16).astype(np.uint16), kind="stable")
    return low[high]


def directed_candidates(i: np.ndarray, j: np.ndarray) -> DirectedCandidates:
    pair = np.arange(i.size, dtype=np.int64)
    owner = np.concatenate([i, j])
    order = stable_order(owner)
    return DirectedCandidates(owner=owner[order], other=np.concatenate([j, i])[order],
                              pair=np.concatenate([pair, pair])[order],
                              sign=np.concatenate([np.ones(i.size), -np.ones(i.size)])[order])


def rows_and_slots(owner_row: np.ndarray, rows: int) -> tuple[np.ndarray, int, np.ndarray]:
    """Slot of each pair within its owner's row (pairs sorted by owner), the widest row, and the
    number of pairs per row."""
    counts = np.bincount(owner_row, minlength=rows) if owner_row.size else np.zeros(rows, dtype=np.int64)
    if owner_row.size == 0:
        return np.zeros(0, dtype=np.int64), 0, counts
    starts = np.cumsum(counts) - counts
    return np.arange(owner_row.size, dtype=np.int64) - starts.take(owner_row), int(counts.max()), counts


def threat_pairs(position: np.ndarray, priority: np.ndarray, owner_mask: np.ndarray,
                 sensing_radius: float) -> PairList:
    """Directed close threat pairs of a whole configuration (one fresh tree)."""
    i, j = candidate_pairs(position, sensing_radius)
    return directed_threats(i, j, position, priority, owner_mask, sensing_radius)


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


@dataclass
class NeighbourCache:
    """Candidate pairs within R_s + skin, reused until some agent has moved more than skin / 2.

    Indices refer to the agent rows at the time of the build; the engine invalidates the cache
    whenever rows are added or removed (``invalidate``).
    """

    skin: float
    i: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    j: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    anchor: np.ndarray | None = None      # positions at build time, (N,2)
    rows: int = -1
    builds: int = 0
    uses: int = 0

    def invalidate(self) -> None:
        self.anchor = None

    def pairs(self, position: np.ndarray, sensing_radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Undirected candidates guaranteed to contain every pair closer than R_s."""
        n = position.shape[0]
        stale = self.anchor is None or self.rows != n
        if not stale:
            moved = position - self.anchor
            stale = bool(np.max(np.einsum("ij,ij->i", moved, moved), initial=0.0) > (0.5 * self.skin) ** 2)
        if stale:
            # replaced, never written into (read-only): a checkpoint shares them (server.checkpoint_codec)
            self.i, self.j = (_read_only(pairs) for pairs in candidate_pairs(position, sensing_radius + self.skin))
            self.anchor = _read_only(position.copy())
            self.rows = n
            self.builds += 1
        self.uses += 1
        return self.i, self.j
