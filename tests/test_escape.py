"""nav_core.escape: the counterfactual "did an escape exist?" behind the safety target.

Unit tests on hand-built geometry (a head-on threat seen early or too late, a threat that ends
every way out, traffic that closes the escape the threat alone leaves open) and on a recorded
run (the yielder is the lower class; a judged encounter's task starts when the threat came into
range).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_core.envelope import RowEnvelope
from nav_core.escape import Recording, escape_exists, judge_encounters

KT = 1.0 / 3600.0
G_NM = 9.80665 / 1852.0


def _envelope(n: int = 1) -> RowEnvelope:
    return RowEnvelope(speed_min=np.full(n, 180 * KT), speed_max=np.full(n, 560 * KT), accel=np.full(n, 1.0 * KT),
                       decel=np.full(n, 1.5 * KT), bank=np.full(n, math.radians(25.0)),
                       turn_cap=np.full(n, math.radians(3.0)), forward_only=np.ones(n, dtype=bool),
                       gravity=G_NM, roll_time=5.0)


def _head_on(range_nm: float, steps: int = 300, speed_kt: float = 450.0, offset_nm: float = 0.0) -> np.ndarray:
    """A threat flying straight at 450 kt toward the origin along -x, starting range_nm ahead of
    an aircraft at the origin heading +x; (1, S, 2) positions at t = 1..S s."""
    t = np.arange(1, steps + 1, dtype=float)
    return np.stack([range_nm - speed_kt * KT * t, np.full(steps, offset_nm)], axis=1)[None]


def _check(path: np.ndarray, separation: float = 5.0, speed_kt: float = 450.0):
    valid = np.ones(path.shape[:-1], dtype=bool)
    return escape_exists(np.zeros((1, 2)), np.zeros(1), np.array([speed_kt * KT]), np.zeros(1), _envelope(),
                         path, valid, np.array([separation]), 1.0)


def test_head_on_seen_early_has_an_escape_and_seen_late_has_none():
    """The envelope notes' arithmetic: ~69 s to get 5 nm off the path at 450 kt, i.e. ~17 nm of
    head-on closure at 900 kt; seen at 40 nm there is time, at 8 nm there is none."""
    early = _check(_head_on(40.0))
    assert early.exists[0] and early.best_clearance[0] > 0.0
    late = _check(_head_on(8.0))
    assert not late.exists[0] and late.best_clearance[0] < 0.0


def test_a_threat_already_inside_separation_has_no_escape():
    stuck = _check(_head_on(3.0, steps=30))
    assert not stuck.exists[0]


def test_traffic_closes_the_escape_the_threat_alone_leaves():
    """A head-on threat at 560 kt seen at 30 nm can be passed; a wall of such threats that do not
    yield, flying parallel every 7 nm to each side (faster than the yielder can run away), leaves
    no single manoeuvre clear of them all."""
    alone = _check(_head_on(30.0, speed_kt=560.0))
    assert alone.exists[0]
    offsets = 7.0 * np.arange(-6, 7)
    paths = np.concatenate([_head_on(30.0, offset_nm=offset, speed_kt=560.0) for offset in offsets])[None]
    valid = np.ones(paths.shape[:-1], dtype=bool)
    boxed = escape_exists(np.zeros((1, 2)), np.zeros(1), np.array([450 * KT]), np.zeros(1), _envelope(), paths,
                          valid, np.full((1, offsets.size), 5.0), 1.0)
    assert not boxed.exists[0]
    assert boxed.best_clearance[0] < alone.best_clearance[0]


@settings(max_examples=25, deadline=None)
@given(st.floats(-60.0, 60.0), st.floats(10.0, 40.0))
def test_a_threat_that_never_comes_close_is_always_escaped(offset_nm, range_nm):
    """Doing nothing is among the manoeuvres: a threat passing wider than separation plus its
    own drift never makes an encounter unescapable, and invalid samples never count."""
    far = abs(offset_nm) > 12.0
    path = _head_on(range_nm, offset_nm=offset_nm)
    result = _check(path)
    if far:
        assert result.exists[0]
    valid = np.zeros(path.shape[:-1], dtype=bool)                  # nothing known: nothing to avoid
    blind = escape_exists(np.zeros((1, 2)), np.zeros(1), np.array([450 * KT]), np.zeros(1), _envelope(), path,
                          valid, np.array([5.0]), 1.0)
    assert blind.exists[0] and math.isinf(blind.best_clearance[0])


def _straight_crossing(classes: tuple[float, float]) -> Recording:
    """Two aircraft flying straight at 450 kt, one east along y = 0 from x = -60 nm, one north
    along x = 0 from y = -60 nm: they collide at t = 480 s.  One sample per second."""
    t = np.arange(0, 700, dtype=float)
    travelled = 450 * KT * t
    position = np.zeros((t.size, 2, 2))
    position[:, 0, 0] = -60.0 + travelled
    position[:, 1, 1] = -60.0 + travelled
    heading = np.tile([0.0, math.pi / 2], (t.size, 1))
    speed = np.full((t.size, 2), 450 * KT)
    return Recording(position=position, heading=heading, speed=speed, turn_rate=np.zeros((t.size, 2)),
                     rank=np.tile(np.asarray(classes, dtype=float), (t.size, 1)),
                     present=np.ones((t.size, 2), dtype=bool), t0=0.0, dt=1.0)


def test_judge_encounters_names_the_lower_class_as_yielder():
    """A crossing flown straight into LoS by classes 1 and 2: the class-2 aircraft is the one
    judged, its task starts when the other came within R_s, and seen at 40 nm it had an escape;
    seen at 10 nm it had none."""
    rec = _straight_crossing((1.0, 2.0))
    gap = np.hypot(*(rec.position[:, 0] - rec.position[:, 1]).T)
    onset = int(np.argmax(gap < 5.0))
    envelope = _envelope(2)
    verdict = judge_encounters(rec, np.array([0]), np.array([1]), np.array([onset]), np.full(2, 2.5), envelope,
                               sensing_radius=40.0)
    assert verdict.yielder.tolist() == [1] and verdict.threat.tolist() == [0]
    assert verdict.one_sided.tolist() == [True] and verdict.index.tolist() == [0]
    start = int(verdict.start_step[0])
    assert gap[start] <= 40.0 < gap[start - 1]
    assert verdict.escape_alone[0] and verdict.escape_in_traffic[0]         # nobody else there
    late = judge_encounters(rec, np.array([0]), np.array([1]), np.array([onset]), np.full(2, 2.5), envelope,
                            sensing_radius=8.0)
    assert not late.escape_alone[0]


def test_judge_encounters_starts_the_task_at_a_class_change():
    """Equal classes until an emergency (class 0) is declared 20 s before the onset: the task of
    the other aircraft starts at the declaration, too late to escape; a class-0 side is never judged."""
    rec = _straight_crossing((1.0, 1.0))
    gap = np.hypot(*(rec.position[:, 0] - rec.position[:, 1]).T)
    onset = int(np.argmax(gap < 5.0))
    rec.rank[onset - 20:, 0] = 0.0
    verdict = judge_encounters(rec, np.array([0]), np.array([1]), np.array([onset]), np.full(2, 2.5), _envelope(2),
                               sensing_radius=40.0)
    assert verdict.yielder.tolist() == [1]
    assert int(verdict.start_step[0]) == onset - 20
    assert not verdict.escape_alone[0]
