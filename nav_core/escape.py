"""Did an escape exist?  The counterfactual check behind the safety target.

Owns :func:`escape_exists` and :func:`judge_encounters` (with :class:`Recorder`, the per-step
record of a run it reads).  escape_exists: given a yielding aircraft's state when a threat came into sensing range
and the path the threat then actually flew, is there a single manoeuvre within the aircraft's
flight envelope that keeps separation from it?  The manoeuvres tried are the simplest an ATC
controller would issue: turn through a signed angle theta (every ``turn_step`` from -270 deg to
+270 deg, 0 included) at the bank-limited rate with the roll-in of the envelope, then hold the new
heading, while the speed moves toward V_c in {band floor, present speed, band ceiling} at the
acceleration limits.  Each is flown step by step through nav_core.envelope.execute and
nav_core.control.integrate (the same execution and integration as the simulation), so what is
"possible" here is exactly what the simulation could have flown.

It is a one-threat check: other traffic is ignored.  For a threat that does not yield (a higher
class, class 0) the threat's flown path does not depend on the yielder, so the check is exact up
to the candidate set: an escape found here existed.  For an equal-class pair the other aircraft's
path is the one it flew in the run (its own avoidance included), a good proxy only.

Vectorised over encounters x candidates; the loop is over time steps only.  Pure numpy; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .control import integrate
from .envelope import RowEnvelope, execute, turn_command


@dataclass
class EscapeCheck:
    """Per encounter (E,): whether a manoeuvre kept separation, the best clearance found (nearest
    approach - separation; >= 0: kept), and that manoeuvre (signed turn in rad, speed)."""

    exists: np.ndarray
    best_clearance: np.ndarray
    turn: np.ndarray
    speed: np.ndarray


def _select(envelope: RowEnvelope, rows: np.ndarray) -> RowEnvelope:
    """The limits of ``rows`` (an index array: repeats allowed)."""
    values = {}
    for f in fields(RowEnvelope):
        value = getattr(envelope, f.name)
        values[f.name] = value[rows] if isinstance(value, np.ndarray) else value
    return RowEnvelope(**values)


def escape_exists(position: np.ndarray, heading: np.ndarray, speed: np.ndarray, turn_rate: np.ndarray,
                  envelope: RowEnvelope, threat_path: np.ndarray, valid: np.ndarray, separation: np.ndarray,
                  dt: float, turn_step: float = np.radians(5.0)) -> EscapeCheck:
    """E encounters: the yielder's position (E,2), heading, speed, turn rate (E,) at the start and
    its envelope (E rows); the threats' positions at the S steps after the start (step k at
    t0 + (k + 1) dt), threat_path (E, J, S, 2) for J threats each (or (E, S, 2) for one), valid
    (E, J, S) (or (E, S)) where a position is known and counts; the separation r_i + r_j (E, J)
    (or (E,)).  A manoeuvre keeps separation when its distance to every threat at every valid step
    is >= that pair's separation."""
    if threat_path.ndim == 3:
        threat_path, valid, separation = threat_path[:, None], valid[:, None], np.asarray(separation)[:, None]
    E, J, S = threat_path.shape[:3]
    turns = np.arange(-1.5 * np.pi, 1.5 * np.pi + 1e-9, turn_step)
    band_speeds = np.column_stack([np.maximum(envelope.speed_min, 0.0), np.abs(speed), envelope.speed_max])
    K = turns.size * 3
    cand_turn = np.tile(np.repeat(turns, 3), E)                       # (E K,)
    cand_speed = np.tile(band_speeds, (1, turns.size)).reshape(-1)         # (E K,), same order
    rows_env = _select(envelope, np.repeat(np.arange(E), K))
    pos = np.repeat(position, K, axis=0).astype(float)
    psi = np.repeat(heading, K).astype(float)
    u = np.repeat(np.abs(speed), K).astype(float)
    w = np.repeat(turn_rate, K).astype(float)
    turned = np.zeros(E * K)
    need = np.repeat(separation, K, axis=0)                           # (E K, J)
    worst = np.full(E * K, np.inf)
    path = np.repeat(threat_path, K, axis=0)                          # (E K, J, S, 2)
    ok = np.repeat(valid, K, axis=0)
    for k in range(S):
        applied = execute(cand_speed, turn_command(cand_turn - turned, w, rows_env, np.inf, dt), u, w, rows_env, dt)
        new_pos, new_psi = integrate(pos, psi, applied.u, applied.w, dt)
        turned += applied.w * dt
        pos, psi, u, w = new_pos, new_psi, applied.u, applied.w
        gap = np.hypot(pos[:, 0, None] - path[:, :, k, 0], pos[:, 1, None] - path[:, :, k, 1]) - need
        gap = np.where(ok[:, :, k], gap, np.inf).min(axis=1)
        np.minimum(worst, gap, out=worst)
    worst = worst.reshape(E, K)
    best = np.argmax(worst, axis=1)
    pick = np.arange(E)
    best_clearance = worst[pick, best]
    return EscapeCheck(exists=best_clearance >= 0.0, best_clearance=best_clearance,
                       turn=cand_turn.reshape(E, K)[pick, best], speed=cand_speed.reshape(E, K)[pick, best])


# ----------------------------------------------------------------------------- judging a run's encounters
@dataclass
class Recording:
    """What a run flew, step by step: (S+1, N) arrays of the world's rows (row set fixed over the
    recording), sample k at time t0 + k dt.  rank: the class the threat sets used (0 for class 0
    and for every non-normal mode)."""

    position: np.ndarray     # (S+1, N, 2)
    heading: np.ndarray      # (S+1, N)
    speed: np.ndarray
    turn_rate: np.ndarray
    rank: np.ndarray
    present: np.ndarray      # bool
    t0: float
    dt: float


class Recorder:
    """Appends one sample of a world per call (before the first step and after every step)."""

    def __init__(self) -> None:
        self._samples: list[tuple[np.ndarray, ...]] = []
        self.t0: float | None = None

    def append(self, world) -> None:
        from .state import effective_priority, in_world   # local: state imports nothing from here
        if self.t0 is None:
            self.t0 = float(world.time)
        rank = np.where(world.mode == 0, effective_priority(world), 0.0)
        self._samples.append((world.position.copy(), world.heading.copy(), world.speed.copy(),
                              world.turn_rate.copy(), rank, in_world(world).copy()))

    def recording(self, dt: float) -> Recording:
        columns = [np.stack(c) for c in zip(*self._samples)]
        return Recording(*columns, t0=float(self.t0 or 0.0), dt=dt)


@dataclass
class EncounterJudgement:
    """Per judged encounter (E,): the yielding side (world row; for an equal-class pair the side
    whose escape was better), the threat, the step the yielder's task began (the threat came into
    sensing range, or a class change made it non-yielding, whichever is later), whether a
    manoeuvre within the yielder's envelope kept separation from the threat alone and from the
    threat plus all the traffic that would not yield to it (a lower class number or class 0,
    within 2 R_s then), and the best clearances found."""

    index: np.ndarray          # which of the input encounters (a class-0-only side is not judged)
    yielder: np.ndarray
    threat: np.ndarray
    start_step: np.ndarray
    one_sided: np.ndarray
    escape_alone: np.ndarray
    escape_in_traffic: np.ndarray
    clearance_alone: np.ndarray
    clearance_in_traffic: np.ndarray


def _task_start(rec: Recording, y: int, j: int, onset: int, sensing_radius: float) -> int:
    """First step of the present spell in which j is within R_s of y, moved later to the last class
    change of either before the onset."""
    gap = np.hypot(*(rec.position[:onset + 1, y] - rec.position[:onset + 1, j]).T)
    outside = np.flatnonzero((gap > sensing_radius) | ~rec.present[:onset + 1, j] | ~rec.present[:onset + 1, y])
    start = int(outside[-1]) + 1 if outside.size else 0
    changed = np.flatnonzero(np.diff(rec.rank[:onset + 1, [y, j]], axis=0).any(axis=1))
    if changed.size:
        start = max(start, int(changed[-1]) + 1)
    return min(start, onset)


def judge_encounters(rec: Recording, first: np.ndarray, second: np.ndarray, onset_step: np.ndarray,
                     radius: np.ndarray, envelope: RowEnvelope, sensing_radius: float,
                     follow: float = 120.0) -> EncounterJudgement:
    """Judge E encounters (world rows ``first``, ``second``, the step index of the first onset) of
    a recorded run: could the aircraft that had to give way have kept separation?  The yielder is
    the side with the higher class number at the onset; for equal classes both sides are tried and
    the better kept.  Separation must hold from the task start to ``follow`` s after the onset
    (the end of the recording at most).  ``envelope``: the limits of every world row."""
    out = {name: [] for name in EncounterJudgement.__dataclass_fields__}
    last = rec.position.shape[0] - 1
    for index, (a, b, onset) in enumerate(zip(first.tolist(), second.tolist(), onset_step.tolist())):
        ra, rb = rec.rank[onset, a], rec.rank[onset, b]
        sides = [(a, b)] if ra > rb else [(b, a)] if rb > ra else [(a, b), (b, a)]
        best = None
        for y, j in sides:
            if rec.rank[onset, y] == 0:           # class 0 yields to nobody: nothing to judge on its side
                continue
            start = _task_start(rec, y, j, onset, sensing_radius)
            end = min(onset + int(round(follow / rec.dt)), last)
            if end <= start:
                continue
            near = np.hypot(*(rec.position[start] - rec.position[start, y]).T) < 2.0 * sensing_radius
            firm = np.flatnonzero(near & rec.present[start] & (rec.rank[start] < rec.rank[start, y]))
            traffic = np.concatenate([[j], firm[(firm != j) & (firm != y)]])
            env = _select(envelope, np.array([y]))
            results = []
            for group in (traffic[:1], traffic):
                path = np.transpose(rec.position[start + 1:end + 1][:, group], (1, 0, 2))[None]
                valid = rec.present[start + 1:end + 1][:, group].T[None]
                check = escape_exists(rec.position[start, y][None], rec.heading[start, y:y + 1],
                                      rec.speed[start, y:y + 1], rec.turn_rate[start, y:y + 1], env, path, valid,
                                      (radius[y] + radius[group])[None], rec.dt)
                results.append(float(check.best_clearance[0]))
            if best is None or results[1] > best[3]:
                best = (y, j, start, results[1], results[0])
        if best is None:
            continue
        y, j, start, in_traffic, alone = best
        out["index"].append(index)
        out["yielder"].append(y)
        out["threat"].append(j)
        out["start_step"].append(start)
        out["one_sided"].append(ra != rb)
        out["escape_alone"].append(alone >= 0.0)
        out["escape_in_traffic"].append(in_traffic >= 0.0)
        out["clearance_alone"].append(alone)
        out["clearance_in_traffic"].append(in_traffic)
    return EncounterJudgement(**{k: np.asarray(v) for k, v in out.items()})
