"""Property tests of the control law (nav_core.control, nav_core.engine.nf_inputs)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from nav_core import control
from nav_core.engine import nf_inputs
from nav_core.generator import uniform_traffic
from nav_core.neighbours import directed_threats
from nav_core.scenario import build_simulation
from nav_core.state import controlled, in_world

finite = st.floats(-50, 50, allow_nan=False)


@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.01, 10), st.floats(1e-4, 0.1))
def test_speed_law_guarantees_decrease_and_lower_bound(P, phi_dot_others, U, eps):
    """P u + dPhi/dt <= -eps U and |u| >= U whenever the law's speed is finite (uncapped)."""
    assume(abs(P) > 1e-9)
    u = control.speed_law(np.array([P]), np.array([phi_dot_others]), np.array([U]), eps)[0]
    assert np.isfinite(u)
    assert P * u + phi_dot_others <= -eps * U + 1e-9 * max(1.0, abs(P * u))
    assert abs(u) >= U * (1 - 1e-12)


def test_speed_law_second_branch_is_exact_and_p_zero_is_unbounded():
    P = np.array([0.5, 0.0])
    dphi = np.array([0.6, 0.1])   # 0.6 > U (|P| - eps): second branch
    U = np.array([1.0, 1.0])
    u = control.speed_law(P, dphi, U, 0.01)
    assert P[0] * u[0] + dphi[0] == pytest.approx(-0.01 * U[0], abs=1e-15)
    assert np.isinf(u[1])


def test_sign_convention_zero_is_positive():
    assert control.sgn(np.array([0.0, -0.0, -1e-300, 2.0])).tolist() == [1.0, 1.0, -1.0, 1.0]


@given(st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi), st.floats(-3, 3))
def test_turn_law_branches(heading, phi_nh, phi_nh_dot):
    eps_w, k_phi = 0.1, 2.0
    w = control.turn_law(np.array([heading]), np.array([phi_nh]), np.array([phi_nh_dot]), k_phi, eps_w)[0]
    e = control.wrap_angle(np.array([heading - phi_nh]))[0]
    M = phi_nh_dot * e
    omega = -k_phi * e + phi_nh_dot
    if M > eps_w:
        assert w == 0.0
    elif M >= 0:
        assert w == pytest.approx(omega * (1 - M / eps_w) ** 4)
    else:
        assert w == pytest.approx(omega)


@given(st.floats(-3, 3), st.floats(-np.pi, np.pi), st.floats(-2, 2), st.floats(0.01, 1.0))
def test_integration_is_the_exact_arc(u, heading, w, dt):
    q0 = np.zeros((1, 2))
    q1, h1 = control.integrate(q0, np.array([heading]), np.array([u]), np.array([w]), dt)
    # fine explicit integration of x' = u cos phi, y' = u sin phi, phi' = w
    n = 4000
    tau = (np.arange(n) + 0.5) * dt / n
    phi = heading + w * tau
    expected = np.array([np.sum(u * np.cos(phi)) * dt / n, np.sum(u * np.sin(phi)) * dt / n])
    assert np.allclose(q1[0], expected, atol=1e-6)
    assert control.wrap_angle(h1 - (heading + w * dt))[0] == pytest.approx(0.0, abs=1e-12)


def _law_state(seed: int, profile: str):
    """A mid-run state of a small dense random scene, and the law's inputs for it."""
    scenario = uniform_traffic(12, seed=seed, neighbours=6.0, sensing_range=3.0, profile=profile,
                               priorities=(1, 2))
    scenario = scenario.model_copy(update={"controller": scenario.controller.model_copy(update={"law": "paper"})})
    sim = build_simulation(scenario)
    for _ in range(20):
        sim.step()
    world = sim.world
    is_controlled = controlled(world)
    present = in_world(world)
    ci, cj = sim.cache.pairs(world.position, sim.config.params.sensing_radius)
    live = present[ci] & present[cj]
    pairs = directed_threats(ci[live], cj[live], world.position, world.priority, is_controlled,
                             sim.config.params.sensing_radius)
    rows = np.flatnonzero(is_controlled)
    row_of = np.full(world.size, -1)
    row_of[rows] = np.arange(rows.size)
    J_all = control.heading_vector(world.heading)
    sensed = world.speed[:, None] * J_all
    delta = world.position[pairs.owner] - world.position[pairs.other]
    law = nf_inputs(world, rows, row_of[pairs.owner], pairs, (delta[:, 0].copy(), delta[:, 1].copy()),
                    world.radius[pairs.owner] + world.radius[pairs.other], J_all[rows], (sensed[:, 0].copy(), sensed[:, 1].copy()), sim.config)
    return sim, rows, pairs, sensed, law


def _phi_nh_after(sim, rows, agent_row, law, sensed, h, profile_forward):
    """phi_nh of one agent after moving it by h u_i J_i and every other agent by h v_j (sensed)."""
    from nav_core.field import evaluate_field_pairs

    world = sim.world
    agent = rows[agent_row]
    q = world.position + h * sensed
    q[agent] = world.position[agent] + h * law.u[agent_row] * control.heading_vector(world.heading[[agent]])[0]
    mask = np.zeros(world.size, dtype=bool)
    mask[agent] = True
    result = evaluate_field_pairs(q, world.radius, world.priority, world.target, sim.config.params, evaluated=mask)
    grad = result.grad
    return control.nonholonomic_heading(grad, q[[agent]], world.target[[agent]], world.target_heading[[agent]],
                                        np.array([profile_forward]))[0]


@pytest.mark.parametrize("profile", ["unicycle", "aircraft"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_phi_nh_dot_matches_finite_difference_along_motion(seed, profile):
    sim, rows, pairs, sensed, law = _law_state(seed, profile)
    h = 1e-6
    checked = 0
    for agent_row in range(rows.size):
        if np.hypot(*law.grad[agent_row]) < 1e-6:
            continue
        ahead = _phi_nh_after(sim, rows, agent_row, law, sensed, h, profile == "aircraft")
        behind = _phi_nh_after(sim, rows, agent_row, law, sensed, -h, profile == "aircraft")
        fd = control.wrap_angle(np.array([ahead - behind]))[0] / (2 * h)
        if abs(fd) > 1e3:        # a sgn(p_i) flip between the two probes: phi_nh jumps by pi
            continue
        assert law.phi_nh_dot[agent_row] == pytest.approx(fd, rel=1e-4, abs=1e-6)
        checked += 1
    assert checked >= rows.size // 2
    assert pairs.size > 0


def test_phi_dot_others_matches_finite_difference():
    """dPhi_i/dt from the others' sensed motion equals a finite difference of Phi_i."""
    from nav_core.field import evaluate_field_pairs

    sim, rows, pairs, sensed, law = _law_state(4, "unicycle")
    world = sim.world
    h = 1e-6
    moved = []
    for sign in (1, -1):
        phis = []
        for agent in rows:                      # the owner stays put; only the others move
            q = world.position + sign * h * sensed
            q[agent] = world.position[agent]
            mask = np.zeros(world.size, dtype=bool)
            mask[agent] = True
            result = evaluate_field_pairs(q, world.radius, world.priority, world.target, sim.config.params,
                                          evaluated=mask)
            phis.append(result.phi[0])
        moved.append(np.array(phis))
    fd = (moved[0] - moved[1]) / (2 * h)
    assert np.allclose(law.phi_dot_others, fd, rtol=1e-5, atol=1e-9)
    assert np.any(np.abs(law.phi_dot_others) > 1e-6)


def test_acceleration_limit_bounds_speed_changes_and_is_counted():
    """limits.acceleration_max (aircraft profile): |u(t+dt) - u(t)| <= a dt, and binding steps count."""
    from nav_core.scenario import parse_scenario

    from nav_core.generator import random_sector

    data = random_sector(30, seed=3).model_dump()
    data["limits"]["acceleration_max"] = 2.0            # kt/s
    data["limits"]["deceleration_max"] = 2.0
    data["controller"]["law"] = "paper"                 # the paper's law asks for jumps: the limit binds
    sim = build_simulation(parse_scenario(data))
    step = 2.0 / 3600.0 * sim.config.dt
    before = sim.world.speed.copy()
    for _ in range(60):
        sim.step()
        flying = in_world(sim.world)
        assert np.all(np.abs(sim.world.speed - before)[flying] <= step * (1 + 1e-9))
        before = sim.world.speed.copy()
    assert sim.world.speed_capped_steps.sum() > 0
