"""Loss-of-separation encounters: one pair's LoS spells, merged while they recur within a window.

Owns :class:`EncounterTable`.  A loss of separation is counted twice over a run: as *onsets* (every
step a pair enters LoS, the engine's ``los_events_*`` counters) and as *encounters*: a pair that
re-enters LoS within ``merge_window`` seconds of the last step it was seen in LoS continues the
same encounter, so a pair that chatters across the separation minimum is one encounter with several
onsets.  Each encounter keeps its pair, its kind (from its first onset), its start, its number of
onsets and its deepest intrusion ``r_i + r_j - |q_i - q_j|`` (= -clearance) over all its spells.

Everything is vectorised over the pairs in LoS in one step (searchsorted into the sorted pair keys
of the encounters that can still merge); the table only grows when a new encounter starts.
Pure numpy, no I/O; the engine owns one table per Simulation and copies it in its checkpoints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ENCOUNTER_CLASS0_ONLY = 0            # neither aircraft controlled (class 0 vs class 0)
ENCOUNTER_CONTROLLED_CONTROLLED = 1  # both aircraft NF-controlled (class >= 1)
ENCOUNTER_CONTROLLED_CLASS0 = 2      # a controlled aircraft and a class-0 entity
ENCOUNTER_KIND_NAMES = {ENCOUNTER_CLASS0_ONLY: "class0_only",
                        ENCOUNTER_CONTROLLED_CONTROLLED: "controlled_controlled",
                        ENCOUNTER_CONTROLLED_CLASS0: "controlled_class0"}
DEFAULT_MERGE_WINDOW = 120.0         # s


def _ints(dtype: type = np.int64) -> np.ndarray:
    return np.zeros(0, dtype=dtype)


def _floats() -> np.ndarray:
    return np.zeros(0, dtype=float)


def encounter_kind(controlled_i: np.ndarray, controlled_j: np.ndarray) -> np.ndarray:
    """Kind code (ENCOUNTER_*) of pairs from whether each side is NF-controlled."""
    return np.where(controlled_i & controlled_j, ENCOUNTER_CONTROLLED_CONTROLLED,
                    np.where(controlled_i | controlled_j, ENCOUNTER_CONTROLLED_CLASS0,
                             ENCOUNTER_CLASS0_ONLY)).astype(np.int8)


@dataclass
class EncounterTable:
    """Every LoS encounter of a run (index = encounter id), and the open ones that can still merge.

    Per encounter (E,): ``pair`` (pair key i * PAIR_KEY + j), ``kind`` (ENCOUNTER_*), ``start`` (time
    of its first onset), ``last_los`` (last time its pair was seen in LoS), ``onsets``, ``depth``
    (deepest intrusion r_i + r_j - |q_i - q_j| over its spells).  ``open_keys`` (sorted) /
    ``open_ids``: the encounters whose pair is in LoS or left it at most ``merge_window`` s ago.
    """

    merge_window: float = DEFAULT_MERGE_WINDOW
    pair: np.ndarray = field(default_factory=_ints)
    kind: np.ndarray = field(default_factory=lambda: _ints(np.int8))
    start: np.ndarray = field(default_factory=_floats)
    last_los: np.ndarray = field(default_factory=_floats)
    onsets: np.ndarray = field(default_factory=_ints)
    depth: np.ndarray = field(default_factory=_floats)
    open_keys: np.ndarray = field(default_factory=_ints)
    open_ids: np.ndarray = field(default_factory=_ints)

    @property
    def size(self) -> int:
        """Number of encounters so far."""
        return int(self.pair.size)

    def copy(self) -> "EncounterTable":
        return EncounterTable(self.merge_window, self.pair.copy(), self.kind.copy(), self.start.copy(),
                              self.last_los.copy(), self.onsets.copy(), self.depth.copy(), self.open_keys.copy(),
                              self.open_ids.copy())

    def counts_by_kind(self) -> np.ndarray:
        """Encounters per kind code: (3,) int, indexed by ENCOUNTER_*."""
        return np.bincount(self.kind.astype(np.int64), minlength=len(ENCOUNTER_KIND_NAMES))

    def update(self, time: float, keys: np.ndarray, intrusion: np.ndarray, is_onset: np.ndarray,
               kind: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fold in the pairs in LoS after one step.

        keys: (K,) unique pair keys in LoS at ``time``; intrusion: (K,) r_i + r_j - distance;
        is_onset: (K,) the pair was not in LoS after the previous step; kind: (K,) ENCOUNTER_* code
        of each pair now (used only when it starts a new encounter).
        Returns (encounter id, new_encounter) of the onsets, in the order of ``keys[is_onset]``.
        """
        if keys.size == 0 and self.open_keys.size == 0:
            return _ints(), np.zeros(0, dtype=bool)
        open_keys, open_ids = self.open_keys, self.open_ids
        ids = np.full(keys.size, -1, dtype=np.int64)
        if open_keys.size and keys.size:
            at = np.searchsorted(open_keys, keys).clip(max=open_keys.size - 1)
            candidate = open_ids.take(at)
            # an ongoing spell always continues its encounter; a re-entry only within the window
            merges = (open_keys.take(at) == keys) & (
                ~is_onset | (time - self.last_los.take(candidate) <= self.merge_window + 1e-9))
            ids[merges] = candidate[merges]
        fresh = ids < 0
        count = int(fresh.sum())
        if count:
            ids[fresh] = self.size + np.arange(count)
            self.pair = np.concatenate([self.pair, keys[fresh]])
            self.kind = np.concatenate([self.kind, kind[fresh].astype(np.int8)])
            self.start = np.concatenate([self.start, np.full(count, float(time))])
            self.last_los = np.concatenate([self.last_los, np.full(count, float(time))])
            self.onsets = np.concatenate([self.onsets, np.zeros(count, dtype=np.int64)])
            self.depth = np.concatenate([self.depth, np.full(count, -np.inf)])
        # ids are unique (one per pair), so plain fancy indexing accumulates correctly
        self.onsets[ids] += is_onset
        self.depth[ids] = np.maximum(self.depth.take(ids), intrusion)
        self.last_los[ids] = time
        # open table: the pairs in LoS now, plus the earlier ones still inside the merge window
        keep = ~np.isin(open_keys, keys)
        keep &= time - self.last_los.take(open_ids) <= self.merge_window + 1e-9
        merged_keys = np.concatenate([open_keys[keep], keys])
        merged_ids = np.concatenate([open_ids[keep], ids])
        order = np.argsort(merged_keys, kind="stable")
        self.open_keys, self.open_ids = merged_keys[order], merged_ids[order]
        return ids[is_onset], fresh[is_onset]
