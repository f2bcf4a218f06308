"""Property tests of the navigation function (nav_core.field) on random valid configurations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from nav_core import NFParams, evaluate_field, evaluate_field_pairs, field_on_grid
from nav_core.field import cooperation, field_kernel, shaping
from nav_core.neighbours import threat_pairs

R_W = 20.0


@st.composite
def configurations(draw, min_agents: int = 2, max_agents: int = 7, max_class: int = 3):
    """Non-overlapping agents inside the workspace, targets inside, R_s > 2 max r."""
    n = draw(st.integers(min_agents, max_agents))
    sensing = draw(st.floats(2.0, 6.0))
    k = draw(st.sampled_from([2.0, 4.0, 8.0]))
    params = NFParams(workspace_radius=R_W, sensing_radius=sensing, k=k, coop_threshold=0.3, coop_max=0.05,
                      eps=0.004, eps_omega=0.1, k_phi=2.0)
    radius = np.array(draw(st.lists(st.floats(0.2, min(0.9, sensing / 2 - 0.05)), min_size=n, max_size=n)))
    # cluster agents so that many sense each other; allow some near the boundary
    centre = np.array(draw(st.tuples(st.floats(-14, 14), st.floats(-14, 14))))
    offsets = np.array(draw(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=n, max_size=n)))
    q = centre + offsets
    target = np.array(draw(st.lists(st.tuples(st.floats(-15, 15), st.floats(-15, 15)), min_size=n, max_size=n)))
    priority = np.array(draw(st.lists(st.integers(0, max_class), min_size=n, max_size=n)), dtype=np.int64)
    assume(np.all(np.hypot(q[:, 0], q[:, 1]) + radius < R_W - 1e-3))
    gap = np.hypot(*(q[:, None, :] - q[None, :, :]).transpose(2, 0, 1)) - (radius[:, None] + radius[None, :])
    np.fill_diagonal(gap, np.inf)
    assume(gap.min() > 1e-3)
    return q, radius, priority, target, params


def phi_long(q, radius, priority, target, params):
    """Phi of every agent in extended precision (for finite differences): float64 pairs, longdouble maths."""
    pairs = threat_pairs(q.astype(float), priority, np.ones(len(q), dtype=bool), params.sensing_radius)
    ql = q.astype(np.longdouble)
    res = field_kernel(ql, target.astype(np.longdouble), radius.astype(np.longdouble), pairs.owner, pairs.slot,
                       pairs.width, ql[pairs.owner] - ql[pairs.other],
                       (radius[pairs.owner] + radius[pairs.other]).astype(np.longdouble), params)
    return res.phi


def finite_difference(q, radius, priority, target, params, agent, axis, h=1e-4):
    """dPhi/dq_agent,axis for every agent: 4th-order central differences in long double."""
    def at(offset):
        moved = q.astype(np.longdouble).copy()
        moved[agent, axis] += offset
        pairs_q = moved.astype(float)
        pairs = threat_pairs(pairs_q, priority, np.ones(len(q), dtype=bool), params.sensing_radius)
        res = field_kernel(moved, target.astype(np.longdouble), radius.astype(np.longdouble), pairs.owner,
                           pairs.slot, pairs.width, moved[pairs.owner] - moved[pairs.other],
                           (radius[pairs.owner] + radius[pairs.other]).astype(np.longdouble), params)
        return res.phi
    h = np.longdouble(h)
    return (8 * (at(h) - at(-h)) - (at(2 * h) - at(-2 * h))) / (12 * h)


def near_switch(q, radius, params, agent) -> bool:
    """True where a finite difference would straddle a non-smooth point (sensing edge, band edge)."""
    d = np.hypot(*(q - q[agent]).T)
    d[agent] = np.inf
    rho = np.hypot(*q.T)
    return bool(np.any(np.abs(d - params.sensing_radius) < 1e-3)
                or np.any(np.abs(rho - (R_W - params.sensing_radius)) < 1e-3))


@given(configurations())
def test_phi_in_unit_interval(config):
    q, radius, priority, target, params = config
    phi, grad = evaluate_field(q, radius, priority, target, params)
    assert np.all(np.isfinite(phi)) and np.all(np.isfinite(grad))
    assert np.all(phi >= 0.0) and np.all(phi <= 1.0 + 1e-12)


@given(configurations(), st.data())
def test_gradient_matches_finite_differences(config, data):
    """dPhi_i/dq_i and dPhi_i/dq_j against 4th-order central differences (rel. error < 1e-6)."""
    q, radius, priority, target, params = config
    agent = data.draw(st.integers(0, len(q) - 1))
    assume(not near_switch(q, radius, params, agent))
    result = evaluate_field_pairs(q, radius, priority, target, params)
    pairs = result.pairs
    for axis in (0, 1):
        fd = finite_difference(q, radius, priority, target, params, agent, axis).astype(float)
        analytic = np.zeros(len(q))
        analytic[agent] = result.grad[agent, axis]                    # dPhi_i/dq_i
        moved_by = pairs.other == agent                               # dPhi_i/dq_j, j = agent
        np.add.at(analytic, pairs.owner[moved_by], result.grad_other[moved_by, axis])
        significant = np.abs(analytic) > 1e-6
        error = np.abs(fd - analytic)
        assert np.all(error[significant] <= 1e-6 * np.abs(analytic[significant])), (axis, fd, analytic)
        assert np.all(error[~significant] <= 1e-9)


@given(configurations(min_agents=2, max_agents=5, max_class=2), st.data())
def test_phi_is_one_on_contact(config, data):
    q, radius, priority, target, params = config
    i = data.draw(st.integers(0, len(q) - 1))
    j = (i + 1) % len(q)
    priority = priority.copy()
    priority[i] = max(1, priority[i])
    priority[j] = priority[i]                    # j is a threat of i
    angle = data.draw(st.floats(0, 2 * np.pi))
    q = q.copy()
    q[j] = q[i] + (radius[i] + radius[j]) * np.array([np.cos(angle), np.sin(angle)])
    assume(np.hypot(*q[j]) + radius[j] < R_W)
    phi, _ = evaluate_field(q, radius, priority, target, params)
    assert phi[i] == pytest.approx(1.0, abs=1e-9)
    assert phi[j] == pytest.approx(1.0, abs=1e-9)


@given(st.floats(0, 2 * np.pi), st.floats(0.2, 1.0), st.floats(2.5, 6.0))
def test_phi_is_one_on_the_boundary(angle, radius, sensing):
    params = NFParams(workspace_radius=R_W, sensing_radius=sensing)
    q = (R_W - radius) * np.array([[np.cos(angle), np.sin(angle)]])
    phi, _ = evaluate_field(q, np.array([radius]), np.array([1]), np.zeros((1, 2)), params)
    assert phi[0] == pytest.approx(1.0, abs=1e-9)


@given(configurations(min_agents=1, max_agents=4))
def test_phi_is_zero_at_target_without_threats(config):
    q, radius, priority, target, params = config
    # agent 0 sits on its target; everyone else is moved out of its sensing range
    q = q.copy()
    target = target.copy()
    target[0] = q[0]
    far = np.hypot(*(q[1:] - q[0]).T) >= params.sensing_radius
    assume(np.all(far))
    phi, grad = evaluate_field(q, radius, priority, target, params)
    assert phi[0] == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(grad[0], 0.0, atol=1e-12)


@given(configurations(min_agents=3, max_agents=7), st.data())
def test_lower_priority_agents_never_change_phi(config, data):
    """An agent of a higher class number (lower priority) is not in T_i: moving it changes nothing."""
    q, radius, priority, target, params = config
    i = data.draw(st.integers(0, len(q) - 1))
    priority = priority.copy()
    others = [j for j in range(len(q)) if j != i]
    lower_one = data.draw(st.sampled_from(others))
    priority[lower_one] = max(priority[lower_one], priority[i] + 1)   # at least one lower-priority agent
    lower = np.flatnonzero(priority > priority[i])
    phi, grad = evaluate_field(q, radius, priority, target, params)
    moved = q.copy()
    shift = np.array(data.draw(st.tuples(st.floats(-2, 2), st.floats(-2, 2))))
    # move them (overlaps with i allowed: a lower-priority agent is invisible to i) but keep them
    # inside the workspace by shrinking the shift where needed
    moved[lower] += shift
    outside = np.hypot(*moved.T) + radius >= R_W
    moved[outside] = q[outside]
    phi2, grad2 = evaluate_field(moved, radius, priority, target, params)
    assert phi2[i] == phi[i]
    assert np.array_equal(grad2[i], grad[i])


@given(configurations(min_agents=2, max_agents=7))
def test_mutual_sensing_iff_equal_nonzero_class(config):
    q, radius, priority, target, params = config
    pairs = threat_pairs(q, priority, np.ones(len(q), dtype=bool), params.sensing_radius)
    directed = set(zip(pairs.owner.tolist(), pairs.other.tolist()))
    for i in range(len(q)):
        for j in range(len(q)):
            if i == j:
                continue
            close = np.hypot(*(q[i] - q[j])) < params.sensing_radius
            expected = close and priority[i] > 0 and priority[j] <= priority[i]
            assert ((i, j) in directed) == expected
            if close:
                assert (((i, j) in directed) and ((j, i) in directed)) == (priority[i] == priority[j] != 0)


@given(configurations(min_agents=2, max_agents=6), st.data())
def test_agents_beyond_sensing_range_are_ignored(config, data):
    q, radius, priority, target, params = config
    i = data.draw(st.integers(0, len(q) - 1))
    j = (i + 1) % len(q)
    phi, grad = evaluate_field(q, radius, priority, target, params)
    far = np.hypot(*(q[j] - q[i])) >= params.sensing_radius
    assume(far)
    moved = q.copy()
    direction = (q[j] - q[i]) / np.hypot(*(q[j] - q[i]))
    # strictly beyond R_s (a point placed at exactly R_s lands on either side of it by rounding)
    moved[j] = q[i] + direction * data.draw(st.floats(params.sensing_radius * (1 + 1e-9), params.sensing_radius + 10))
    assume(np.hypot(*moved[j]) + radius[j] < R_W)
    gap = np.hypot(*(moved - moved[j]).T) - radius - radius[j]
    gap[j] = np.inf
    assume(gap.min() > 0)
    phi2, grad2 = evaluate_field(moved, radius, priority, target, params)
    assert phi2[i] == phi[i]
    assert np.array_equal(grad2[i], grad[i])


def test_shaping_and_cooperation_endpoints():
    x = np.array([0.0, 1.0])
    assert np.allclose(shaping(x), [0.0, 1.0])
    params = NFParams(workspace_radius=20, sensing_radius=3, coop_threshold=0.3, coop_max=0.05)
    f, df = cooperation(np.array([0.0, 0.3, 0.5]), params)
    assert np.allclose(f, [0.05, 0.0, 0.0]) and np.allclose(df, [0.0, 0.0, 0.0], atol=1e-15)


def test_field_on_grid_matches_pointwise_evaluation():
    params = NFParams(workspace_radius=20, sensing_radius=3)
    q = np.array([[-10.0, 0.0], [-5.0, 0.5], [2.0, -1.0], [6.0, 1.5]])
    radius = np.array([0.5, 1.0, 1.0, 1.0])
    priority = np.array([1, 0, 0, 0])
    target = np.array([[12.0, 0.0]] * 4)
    xs = np.linspace(-19, 19, 23)
    ys = np.linspace(-6, 6, 7)
    grid = field_on_grid(0, xs, ys, q, radius, priority, target, params)
    assert grid.shape == (7, 23)
    for r, y in enumerate(ys):
        for c, x in enumerate(xs):
            probe = q.copy()
            probe[0] = (x, y)
            inside = np.any(np.hypot(*(probe[1:] - probe[0]).T) < radius[1:] + radius[0])
            if inside or np.hypot(x, y) + radius[0] >= 20:
                assert grid[r, c] == pytest.approx(1.0)
                continue
            phi, _ = evaluate_field(probe, radius, priority, target, params)
            assert grid[r, c] == pytest.approx(phi[0], rel=1e-12, abs=1e-14)
