"""nav_core.conflicts: the KD-tree + time-slice search finds exactly the conflicts that a brute-force
check of every pair finds (hypothesis, small inputs), with the right CPA time and distance, and
stays far from N^2 candidates in a realistic sector."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_core.conflicts import Conflicts, candidate_pairs_within_reach, closest_approach, predicted_conflicts


def brute_force(position: np.ndarray, velocity: np.ndarray, radius: np.ndarray, lookahead: float):
    """Every pair i < j, CPA by sampling densely and refining analytically: an independent reference."""
    found = {}
    n = len(position)
    for i in range(n):
        for j in range(i + 1, n):
            d0 = position[j] - position[i]
            w = velocity[j] - velocity[i]
            ww = float(w @ w)
            t = 0.0 if ww == 0.0 else min(max(-float(d0 @ w) / ww, 0.0), lookahead)
            d = float(np.linalg.norm(d0 + w * t))
            # the analytic minimum is the minimum of the sampled distances (to sampling accuracy)
            ts = np.linspace(0.0, lookahead, 401)
            sampled = np.linalg.norm(d0[None, :] + w[None, :] * ts[:, None], axis=1).min()
            assert d <= sampled + 1e-9
            if d < radius[i] + radius[j]:
                found[(i, j)] = (t, d)
    return found


coordinate = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
component = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)


@st.composite
def traffic(draw):
    n = draw(st.integers(0, 9))
    position = np.array([[draw(coordinate), draw(coordinate)] for _ in range(n)], dtype=float).reshape(-1, 2)
    still = draw(st.booleans())
    velocity = np.array([[0.0 if still and k % 3 == 0 else draw(component), draw(component)]
                         for k in range(n)], dtype=float).reshape(-1, 2)
    radius = np.array([draw(st.floats(0.0, 6.0)) for _ in range(n)], dtype=float)
    lookahead = draw(st.floats(0.0, 60.0))
    slices = draw(st.one_of(st.none(), st.integers(1, 7)))
    return position, velocity, radius, lookahead, slices


@settings(max_examples=200, deadline=None)
@given(traffic())
def test_same_conflicts_as_brute_force(case):
    position, velocity, radius, lookahead, slices = case
    got = predicted_conflicts(position, velocity, radius, lookahead, slices=slices)
    expected = brute_force(position, velocity, radius, lookahead)
    pairs = list(zip(got.first.tolist(), got.second.tolist()))
    # borderline pairs (d_cpa within rounding of the minimum) may fall either way
    def borderline(pair):
        i, j = pair
        t, d = closest_approach(position, velocity, np.array([i]), np.array([j]), lookahead)
        return abs(d[0] - (radius[i] + radius[j])) < 1e-9
    assert {p for p in pairs if not borderline(p)} == {p for p in expected if not borderline(p)}
    assert pairs == sorted(pairs) and all(i < j for i, j in pairs)
    for k, pair in enumerate(pairs):
        if pair in expected:
            t, d = expected[pair]
            assert got.time[k] == pytest.approx(t, abs=1e-9) and got.distance[k] == pytest.approx(d, abs=1e-9)
        assert 0.0 <= got.time[k] <= lookahead
        # separation is first lost at `entry` (<= the CPA): exactly at the minimum there, unless lost already
        i, j = pair
        entry, s = got.entry[k], radius[i] + radius[j]
        assert 0.0 <= entry <= got.time[k] + 1e-9
        gap = np.linalg.norm(position[j] - position[i] + (velocity[j] - velocity[i]) * entry)
        if entry > 0.0:
            assert gap == pytest.approx(s, rel=1e-6, abs=1e-6)
        else:
            assert gap < s + 1e-9


@settings(max_examples=100, deadline=None)
@given(traffic())
def test_candidates_are_a_superset(case):
    position, velocity, radius, lookahead, slices = case
    first, second = candidate_pairs_within_reach(position, velocity, radius, lookahead, slices)
    candidates = set(zip(first.tolist(), second.tolist()))
    assert set(brute_force(position, velocity, radius, lookahead)) <= candidates


def test_head_on_pair_cpa_formula():
    # two aircraft 20 apart closing at 2 units/s: CPA at t = 10 s, distance = the lateral offset 1
    position = np.array([[0.0, 0.0], [20.0, 1.0]])
    velocity = np.array([[1.0, 0.0], [-1.0, 0.0]])
    radius = np.array([1.0, 1.0])
    got = predicted_conflicts(position, velocity, radius, lookahead=60.0)
    assert got.size == 1 and (got.first[0], got.second[0]) == (0, 1)
    assert got.time[0] == pytest.approx(10.0) and got.distance[0] == pytest.approx(1.0)
    # separation (2) is lost when the gap sqrt((20 - 2t)^2 + 1) = 2: t = 10 - sqrt(3) / 2
    assert got.entry[0] == pytest.approx(10.0 - np.sqrt(3.0) / 2.0)
    # beyond the look-ahead: no conflict yet
    assert predicted_conflicts(position, velocity, radius, lookahead=5.0).size == 0
    # diverging pair already in loss of separation: a conflict now (t* = 0)
    got = predicted_conflicts(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[-1.0, 0.0], [1.0, 0.0]]), radius, 30.0)
    assert got.size == 1 and got.time[0] == 0.0 and got.distance[0] == pytest.approx(1.0)


def test_non_finite_rows_are_ignored_and_bad_input_refused():
    position = np.array([[0.0, 0.0], [np.nan, 0.0], [3.0, 0.0]])
    velocity = np.zeros((3, 2))
    radius = np.array([2.0, 2.0, 2.0])
    got = predicted_conflicts(position, velocity, radius, 10.0)
    assert list(zip(got.first, got.second)) == [(0, 2)]
    with pytest.raises(ValueError):
        predicted_conflicts(position, velocity, radius, -1.0)
    with pytest.raises(ValueError):
        predicted_conflicts(position, velocity[:2], radius, 1.0)
    assert predicted_conflicts(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), 10.0).size == 0
    assert isinstance(Conflicts.empty(), Conflicts)


def test_never_all_pairs_in_a_realistic_sector():
    """2000 aircraft at 250-450 kt in a 150 nm sector, 5 nm separation, 120 s look-ahead: the candidate
    set is a small fraction of the 2 million pairs."""
    rng = np.random.default_rng(7)
    n = 2000
    r = 150.0 * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    position = np.column_stack([r * np.cos(a), r * np.sin(a)])
    heading = rng.uniform(0, 2 * np.pi, n)
    speed = rng.uniform(250, 450, n) / 3600.0
    velocity = speed[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    radius = np.full(n, 2.5)
    first, second = candidate_pairs_within_reach(position, velocity, radius, 120.0)
    assert first.size < 0.05 * n * (n - 1) / 2
    got = predicted_conflicts(position, velocity, radius, 120.0)
    assert got.size > 0 and np.all(got.distance < 5.0)
