"""One synchronous simulation step (sense -> control -> integrate -> events) and the run loop.

Owns :class:`Simulation`: the world (struct of arrays), the step configuration, the neighbour cache,
the event log and the scheduled changes.  It is a plain object with no globals: the server makes one
per loaded scenario and is the only caller that mutates it (under its own lock); the CLI and the
benchmarks drive it directly.

Step API
    sim = Simulation(world, config, scheduled=[ScheduledChange(...)])
    report = sim.step()            # one step of config.dt; returns a StepReport
    sim.run(duration, progress=cb) # many steps
    sim.set_class(callsign, priority, mode)   sim.spawn(rows)   sim.remove(callsign)
    sim.events                     # list of dicts, oldest first, each with a sequence number "seq"

Stability and limits.  The raw law can ask for |u| >> u_d when P_i -> 0.  The engine never
integrates an unbounded speed: the unicycle profile caps |u| <= speed_cap_factor * u_d, the aircraft
profile clips u to [speed_min, speed_max]; both clip |w| <= turn_rate_max.  Motion over a step is the
exact arc for the applied (u, w).  Every step in which a limit binds is counted per aircraft
(limited_steps, speed_capped_steps, turn_capped_steps) and the largest demand |u_law| / u_d is kept
(max_speed_demand), because the paper's guarantees assume the law's own speed.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields
from typing import Any, Callable

import numpy as np

from . import compiled, control
from .encounters import EncounterTable, encounter_kind
from .field import field_kernel_xy, field_rate
from .neighbours import DirectedCandidates, NeighbourCache, PairList, directed_candidates, rows_and_slots
from .envelope import execute, lookahead_time, row_envelope, turn_command
from .params import StepConfig
from .resolution import RIGHT_PASS_BIAS, THREAT_TURN_MEMORY, breach_time, predicted_offsets, resolve, turn_to
from .state import (MODE_NAMES, STALL_MARKS, Mode, Profile, Status, World, concat, controlled, effective_priority,
                    in_world, resolve_class)



PAIR_KEY = np.int64(1) << 32   # LoS pair (i, j), i < j, is remembered as i * PAIR_KEY + j
# Speed-change-rate histogram |du/dt| (internal length/s^2): 40 log bins per decade over [1e-9, 1e6];
# bin 0 holds rates below 1e-9 (no change), the last bin rates above 1e6.
SPEED_CHANGE_EDGES = np.logspace(-9.0, 6.0, 15 * 40 + 1)


@dataclass
class ScheduledChange:
    """A change applied at the first step with t >= time (scenario ``events``)."""

    time: float
    callsign: str
    priority: int | None = None
    mode: Mode | None = None


@dataclass
class StepReport:
    time: float
    step_index: int
    controlled: int
    pairs: int
    limited: int
    new_events: int


def time_bound(desired_speed: np.ndarray, eps: float) -> np.ndarray:
    """t_i,max = 1 / (u_di eps)."""
    with np.errstate(divide="ignore"):
        return 1.0 / (np.asarray(desired_speed, dtype=float) * eps)


@dataclass
class FilterPairs:
    """Pairs the envelope law's safety filter weighs beyond the paper's threat sets (sorted by
    owner row): the last-resort pairs, a lower-class aircraft still closing on one with right of way."""

    owner_row: np.ndarray     # (Q,) index into the controlled rows
    other: np.ndarray         # (Q,) world row
    dx: np.ndarray            # (Q,) q_i - q_j
    dy: np.ndarray
    radius_sum: np.ndarray    # (Q,) r_i + r_j

    @property
    def size(self) -> int:
        return int(self.owner_row.size)

    def take(self, index: np.ndarray, owner_offset: int = 0) -> "FilterPairs":
        return FilterPairs(self.owner_row[index] - owner_offset, self.other[index], self.dx[index], self.dy[index],
                           self.radius_sum[index])


def no_filter_pairs() -> FilterPairs:
    empty = np.zeros(0)
    return FilterPairs(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), empty, empty, empty)


@dataclass
class NFInputs:
    """The law's quantities for the controlled rows of one step (all (M,) or (M,2)).

    For the envelope law, u_law / w_law are the commanded speed and turn rate, phi_nh the nominal
    heading from the field, P and phi_dot_others are not used (0), and demand is u_command / u_d."""

    phi: np.ndarray
    grad: np.ndarray
    P: np.ndarray
    phi_dot_others: np.ndarray
    u_law: np.ndarray
    u: np.ndarray
    phi_nh: np.ndarray
    phi_nh_dot: np.ndarray
    w_law: np.ndarray
    w: np.ndarray
    speed_bound: np.ndarray
    turn_bound: np.ndarray
    demand: np.ndarray
    at_speed_bound: np.ndarray    # the applied speed sits at an end of the band
    command_heading: np.ndarray   # envelope law: psi_c (NaN for the paper's law)
    conflict: np.ndarray          # envelope law: the nominal command was predicted to lose separation
    unable: np.ndarray            # envelope law: in conflict, and no conflict-free command was found


REPLAN_EVERY = 4    # envelope law: a held resolution is searched afresh every this many steps (staggered by row)
ORBIT_SLACK = 0.8   # envelope law: an orbit that comes no closer than 0.8 d_i to the fix cannot reach it
BLOCK_ROWS = 4096   # rows per block of the field evaluation: keeps a block's pair arrays in cache


def nf_inputs(world: World, rows: np.ndarray, owner_row: np.ndarray, pairs: PairList,
              delta: tuple[np.ndarray, np.ndarray], radius_sum: np.ndarray, J: np.ndarray,
              sensed_velocity: tuple[np.ndarray, np.ndarray], config: StepConfig,
              dist2: np.ndarray | None = None, counts: np.ndarray | None = None,
              extra: FilterPairs | None = None, traffic: "Traffic | None" = None) -> NFInputs:
    """u_i and w_i of the controlled rows, with the envelope applied: the envelope law for aircraft
    rows (``guard.law = "envelope"``, the default), the paper's law for unicycles (always) and for
    every row with ``guard.law = "paper"``.

    rows: world rows of the controlled agents; owner_row: per pair, the owner's index into rows
    (pairs sorted by owner); delta = (dx, dy) = q_i - q_j and radius_sum = r_i + r_j per pair
    (dist2 = |q_i - q_j|^2 and counts = pairs per row if known); J = J_i of the rows;
    sensed_velocity = (vx, vy) of every world row (last inputs at current headings); extra = the
    envelope filter's last-resort pairs (FilterPairs, owner rows among ``rows``), if any;
    traffic = traffic_of(world): what the envelope law's pairs read of every world row (computed here
    if not given).

    The rows are processed in blocks of BLOCK_ROWS with their contiguous run of pairs: the same
    arithmetic, on arrays small enough to stay in cache (a loop over blocks, not over agents).
    """
    dx, dy = delta
    if dist2 is None:
        dist2 = dx * dx + dy * dy
    if counts is None:
        counts = np.bincount(owner_row, minlength=rows.size)
    if extra is None:
        extra = no_filter_pairs()
    aircraft = world.profile[rows] == Profile.AIRCRAFT
    if config.guard.law != "envelope" or not aircraft.any():
        return _blocks(_paper_block, world, rows, owner_row, pairs, (dx, dy), radius_sum, J, sensed_velocity, config,
                       dist2, counts, no_filter_pairs(), None)
    if traffic is None:
        traffic = traffic_of(world)
    if aircraft.all():
        return _blocks(_envelope_block, world, rows, owner_row, pairs, (dx, dy), radius_sum, J, sensed_velocity,
                       config, dist2, counts, extra, traffic)
    # mixed profiles: the envelope law for aircraft rows, the paper's for unicycles, then merged
    parts = []
    for law_block, mask in ((_envelope_block, aircraft), (_paper_block, ~aircraft)):
        sub_rows = np.flatnonzero(mask)
        local = np.full(rows.size, -1, dtype=np.int64)
        local[sub_rows] = np.arange(sub_rows.size)
        keep = np.flatnonzero(mask[owner_row])
        sub_owner = local[owner_row[keep]]
        slot, width, sub_counts = rows_and_slots(sub_owner, sub_rows.size)
        sub_pairs = PairList(pairs.owner[keep], pairs.other[keep], slot, width)
        keep_extra = np.flatnonzero(mask[extra.owner_row])
        sub_extra = extra.take(keep_extra)
        sub_extra.owner_row = local[sub_extra.owner_row]
        parts.append((sub_rows, _blocks(law_block, world, rows[sub_rows], sub_owner, sub_pairs, (dx[keep], dy[keep]),
                                        radius_sum[keep], J[sub_rows], sensed_velocity, config, dist2[keep],
                                        sub_counts, sub_extra, traffic)))
    merged = {}
    for name in NFInputs.__dataclass_fields__:
        first = getattr(parts[0][1], name)
        out = np.empty((rows.size,) + first.shape[1:], dtype=np.result_type(first, getattr(parts[1][1], name)))
        for sub_rows, part in parts:
            out[sub_rows] = getattr(part, name)
        merged[name] = out
    return NFInputs(**merged)


@dataclass(frozen=True)
class Traffic:
    """What the envelope law's pairs read of every world row, once per step (a block of rows gathers
    from these; computed per block, they cost O(N) each, O(N^2 / BLOCK_ROWS) a step)."""

    rank: np.ndarray             # (N,) c_i as the threat sets use it (state.effective_priority)
    speed: np.ndarray            # (N,) present speed, 0 for rows not in the world
    heading_terms: np.ndarray    # (4, N) cos, sin of psi_j and of psi_j + w_j THREAT_TURN_MEMORY


def traffic_of(world: World, J: np.ndarray | None = None) -> Traffic:
    """The Traffic of a world (J = J_i of every row, if known).  heading_terms: cos and sin of every
    row's heading, and of its heading once its present turn has gone on for THREAT_TURN_MEMORY s:
    what the filter's prediction of each threat needs, once per aircraft and step instead of once
    per pair and kernel call (at 10k aircraft, 4 of the ~8 sines and cosines per pair of the first
    pass)."""
    if J is None:
        J = control.heading_vector(world.heading)
    turned = world.heading + world.turn_rate * THREAT_TURN_MEMORY
    return Traffic(rank=effective_priority(world), speed=np.where(in_world(world), world.speed, 0.0),
                   heading_terms=np.stack([J[:, 0], J[:, 1], np.cos(turned), np.sin(turned)]))


def _blocks(block, world: World, rows: np.ndarray, owner_row: np.ndarray, pairs: PairList,
            delta: tuple[np.ndarray, np.ndarray], radius_sum: np.ndarray, J: np.ndarray,
            sensed_velocity: tuple[np.ndarray, np.ndarray], config: StepConfig, dist2: np.ndarray,
            counts: np.ndarray, extra: FilterPairs, traffic: Traffic | None) -> NFInputs:
    """One law over its rows, BLOCK_ROWS rows at a time with their contiguous run of pairs."""
    dx, dy = delta
    edges = np.arange(0, rows.size + BLOCK_ROWS, BLOCK_ROWS).clip(max=rows.size)
    bounds = np.searchsorted(owner_row, edges)
    extra_bounds = np.searchsorted(extra.owner_row, edges)
    parts = []
    for b in range(len(bounds) - 1):
        r0, r1 = b * BLOCK_ROWS, min((b + 1) * BLOCK_ROWS, rows.size)
        if r0 >= r1:
            break
        p0, p1 = int(bounds[b]), int(bounds[b + 1])
        block_counts = counts[r0:r1]
        width = int(block_counts.max()) if p1 > p0 else 0
        block_pairs = PairList(pairs.owner[p0:p1], pairs.other[p0:p1], pairs.slot[p0:p1], width)
        block_extra = extra.take(np.arange(extra_bounds[b], extra_bounds[b + 1]), owner_offset=r0)
        parts.append(block(world, rows[r0:r1], owner_row[p0:p1] - r0, block_pairs, (dx[p0:p1], dy[p0:p1]),
                           radius_sum[p0:p1], J[r0:r1], sensed_velocity, config, dist2[p0:p1], block_counts,
                           block_extra, traffic))
    if len(parts) == 1:
        return parts[0]
    return NFInputs(**{name: np.concatenate([getattr(part, name) for part in parts], axis=0)
                       for name in NFInputs.__dataclass_fields__})


def _parked(world: World, rows: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """An arrived agent holding at its target with no close threat is parked: the law's demand
    there (|u| ~ eps u_d R_w^2 / (2 d) as P_i -> 0) is a discrete-time artefact that would make it
    chatter around the fix.  A threat in range wakes it up again."""
    return (world.status[rows] == Status.HOLDING) & (counts == 0)


def guidance_radius(params, guard, radius_sum: np.ndarray) -> float:
    """The shaping radius of the envelope law's field: the paper's formulas with R_s replaced by the
    guidance radius (default 2 x the largest r_i + r_j in range, never above R_s), so that only a
    predicted miss closer than it shapes the nominal heading; sensing (the threat set) stays R_s."""
    if guard.guidance_radius is not None:
        return min(guard.guidance_radius, params.sensing_radius)
    largest = float(radius_sum.max(initial=0.0)) + params.separation_buffer
    return min(params.sensing_radius, max(2.0 * largest, 1e-9)) if largest > 0 else params.sensing_radius


def guidance_params(params, guard, radius_sum: np.ndarray):
    """NFParams of the guidance field: R_s -> the guidance radius, gamma_i measured in 2 R_w."""
    return params.replace(sensing_radius=guidance_radius(params, guard, radius_sum),
                          target_distance_scale=2.0 * params.workspace_radius)


def _paper_block(world: World, rows: np.ndarray, owner_row: np.ndarray, pairs: PairList,
                 delta: tuple[np.ndarray, np.ndarray], radius_sum: np.ndarray, J: np.ndarray,
                 sensed_velocity: tuple[np.ndarray, np.ndarray], config: StepConfig,
                 dist2: np.ndarray, counts: np.ndarray, extra: FilterPairs | None = None,
                 traffic: Traffic | None = None) -> NFInputs:
    """The paper's law (spec "Control") for one block of rows, then the envelope (``extra`` and
    ``traffic`` unused)."""
    params = config.params
    position, heading = world.position, world.heading
    q, target = position[rows], world.target[rows]
    qx, qy = np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1])
    dx, dy = delta
    field = field_kernel_xy(qx, qy, np.ascontiguousarray(target[:, 0]), np.ascontiguousarray(target[:, 1]),
                            world.radius[rows], owner_row, pairs.slot, pairs.width, dx, dy, radius_sum, params,
                            dist2=dist2, counts=counts)
    grad = field.grad
    P = J[:, 0] * grad[:, 0] + J[:, 1] * grad[:, 1]                      # P_i = J_i . grad_i
    # dPhi_i/dt = sum_j (dPhi_i/dq_j) . v_j over the close threat set
    vjx, vjy = sensed_velocity[0].take(pairs.other), sensed_velocity[1].take(pairs.other)
    phi_dot_others = field.other_rate(vjx, vjy)
    desired = world.desired_speed[rows]
    distance = np.hypot(qx - target[:, 0], qy - target[:, 1])
    U = control.reference_speed(distance, desired, world.arrival_radius[rows])   # U_i
    u_law = control.speed_law(P, phi_dot_others, U, params.eps)

    forward_only = world.profile[rows] == Profile.AIRCRAFT
    env = row_envelope(world, rows, config.limits)
    # speed first (the turn-rate limit depends on it): executed with w = 0, the turn comes below
    u = execute(u_law, np.zeros_like(u_law), world.speed[rows], world.turn_rate[rows], env, config.dt).u
    parked = _parked(world, rows, counts)
    u = np.where(parked, 0.0, u)
    with np.errstate(invalid="ignore"):
        demand = np.where(np.isfinite(u_law), np.abs(u_law), np.inf) / desired

    # phi_nh_dot: the exact derivative of grad_i along the motion of i (u_i just computed) and of
    # its close threats (sensed velocities), by forward mode through the field's intermediates.
    vx, vy = u * J[:, 0], u * J[:, 1]
    grad_dot = field_rate(field, params, vx, vy, vx.take(owner_row) - vjx, vy.take(owner_row) - vjy)
    phi_nh = control.nonholonomic_heading(grad, q, target, world.target_heading[rows], forward_only)
    phi_nh_dot = control.heading_rate(grad, grad_dot)
    w_law = control.turn_law(heading[rows], phi_nh, phi_nh_dot, params.k_phi, params.eps_omega)
    applied = execute(u_law, w_law, world.speed[rows], world.turn_rate[rows], env, config.dt)
    w = np.where(parked, 0.0, applied.w)
    nan = np.full(rows.shape, np.nan)
    return NFInputs(phi=field.phi, grad=grad, P=P, phi_dot_others=phi_dot_others, u_law=u_law, u=u,
                    phi_nh=phi_nh, phi_nh_dot=phi_nh_dot, w_law=w_law, w=w,
                    speed_bound=applied.speed_bound & ~parked, turn_bound=applied.turn_bound & ~parked,
                    demand=np.where(parked, 0.0, demand), at_speed_bound=applied.at_speed_bound & ~parked,
                    command_heading=nan, conflict=np.zeros(rows.shape, dtype=bool),
                    unable=np.zeros(rows.shape, dtype=bool))


def _envelope_block(world: World, rows: np.ndarray, owner_row: np.ndarray, pairs: PairList,
                    delta: tuple[np.ndarray, np.ndarray], radius_sum: np.ndarray, J: np.ndarray,
                    sensed_velocity: tuple[np.ndarray, np.ndarray], config: StepConfig,
                    dist2: np.ndarray, counts: np.ndarray, extra: FilterPairs | None = None,
                    traffic: Traffic | None = None) -> NFInputs:
    """The envelope law for one block of rows (traffic: traffic_of the world, else computed here).

    1. Guidance: the paper's Phi_i on predicted relative geometry (each close threat where it will
       be nearest within the look-ahead, delta*_ij); nominal heading = the descent direction of
       Phi_i, nominal speed = U_i (u_di, slowing inside d_i) within the band.
    2. Safety filter (nav_core.resolution): the flyable (heading, speed) nearest the nominal whose
       predicted nearest approach keeps separation from every close threat (and from the
       last-resort pairs in ``extra``: lower classes that have not yielded, GuardParams.last_resort_time).
    3. Execution within the envelope: heading error -> turn rate (bank-limited, roll-rate-limited),
       speed toward the commanded one at the acceleration limits.
    """
    params, guard, dt = config.params, config.guard, config.dt
    heading = world.heading[rows]
    q, target = world.position[rows], world.target[rows]
    qx, qy = np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1])
    dx, dy = delta
    env = row_envelope(world, rows, config.limits)
    speed = world.speed[rows]
    turn_rate_max = env.turn_rate_max(np.maximum(np.abs(speed), 1e-12))
    desired = world.desired_speed[rows]
    horizon = lookahead_time(desired, turn_rate_max, params.sensing_radius, guard.reaction_time, guard.lookahead)

    # --- 1. guidance: Phi_i on predicted geometry ------------------------------------------------------
    vjx, vjy = sensed_velocity[0].take(pairs.other), sensed_velocity[1].take(pairs.other)
    vix, viy = speed * J[:, 0], speed * J[:, 1]
    rvx, rvy = vix.take(owner_row) - vjx, viy.take(owner_row) - vjy        # v_i - v_j
    guidance = guidance_params(params, guard, radius_sum)
    offsets = compiled.predicted_offsets if compiled.use_compiled() else predicted_offsets   # NFATC_KERNEL
    pdx, pdy, pdist2 = offsets(dx, dy, rvx, rvy, horizon.take(owner_row), guidance.sensing_radius,
                                         RIGHT_PASS_BIAS * radius_sum)
    field = field_kernel_xy(qx, qy, np.ascontiguousarray(target[:, 0]), np.ascontiguousarray(target[:, 1]),
                            world.radius[rows], owner_row, pairs.slot, pairs.width, pdx, pdy, radius_sum, guidance,
                            dist2=pdist2, counts=counts)
    grad = field.grad
    nominal_heading = np.arctan2(-grad[:, 1], -grad[:, 0])                  # descent direction of Phi_i
    distance = np.hypot(qx - target[:, 0], qy - target[:, 1])
    U = control.reference_speed(distance, desired, world.arrival_radius[rows])   # U_i
    holding = world.status[rows] == Status.HOLDING
    nominal_speed = np.clip(np.where(holding, 0.0, U), np.maximum(env.speed_min, 0.0), env.speed_max)
    # the field's turn away from the bearing to the fix (its choice of side) is kept, softly
    # saturated: limit tanh(turn / limit); the default limit pi only compresses turns near 180 deg
    # (a 45 deg hard limit lost separation more often)
    bearing = np.arctan2(target[:, 1] - qy, target[:, 0] - qx)
    limit = guard.guidance_deviation
    turn_away = control.wrap_angle(nominal_heading - bearing)
    nominal_heading = np.where(env.forward_only, bearing + limit * np.tanh(turn_away / limit), nominal_heading)
    no_gradient = ~(grad[:, 0] ** 2 + grad[:, 1] ** 2 > 0.0)
    nominal_heading = np.where(no_gradient, np.where(distance > 0, bearing, heading), nominal_heading)
    # a fix inside the turning circle cannot be reached by turning toward it (it would be orbited
    # for ever): the nominal turns the other way round, which brings it ahead
    radius_turn = np.abs(speed) / np.maximum(turn_rate_max, 1e-12)
    side = np.where(control.wrap_angle(nominal_heading - heading) >= 0.0, 1.0, -1.0)   # +1: left (CCW)
    centre_x = qx - side * radius_turn * np.sin(heading)
    centre_y = qy + side * radius_turn * np.cos(heading)
    # the orbit of radius R about centre c passes within d_i of the fix iff |c - q_d| >= R - d_i;
    # ORBIT_SLACK d_i of slack, so that an orbit that only grazes the arrival circle counts too
    unreachable = env.forward_only & (world.status[rows] == Status.ACTIVE) & \
        (np.hypot(target[:, 0] - centre_x, target[:, 1] - centre_y)
         < radius_turn - ORBIT_SLACK * world.arrival_radius[rows])
    nominal_heading = np.where(unreachable, heading - side * (np.pi / 2), nominal_heading)

    # --- 2. safety filter ------------------------------------------------------------------------------
    previous = world.command_heading[rows]
    previous = np.where(np.isnan(previous), heading, previous)
    if traffic is None:
        traffic = traffic_of(world)
    rank = traffic.rank
    other, owner = pairs.other, pairs.owner
    filter_owner_row, filter_dx, filter_dy, filter_sum = owner_row, dx, dy, radius_sum
    # will not yield: a higher class, class 0, or an equal class that reported at its last step that it
    # found no conflict-free command (World.unable: it cannot get out of the way; equal-class LoS on three
    # classes 99 -> 25 encounters, single60 onsets 27 -> 12 on paired runs)
    firm = (rank.take(other) < rank.take(owner)) | (world.mode.take(other) != Mode.NORMAL)
    if guard.unable_firm:
        firm = firm | world.unable.take(other)
    if extra is not None and extra.size:
        # the last-resort pairs join the filter (not the field): merged into the owner-sorted order
        order = np.argsort(np.concatenate([owner_row, extra.owner_row]), kind="stable")
        filter_owner_row = np.concatenate([owner_row, extra.owner_row])[order]
        other = np.concatenate([other, extra.other])[order]
        owner = rows.take(filter_owner_row)
        filter_dx, filter_dy = np.concatenate([dx, extra.dx])[order], np.concatenate([dy, extra.dy])[order]
        filter_sum = np.concatenate([radius_sum, extra.radius_sum])[order]
        firm = np.concatenate([firm, np.zeros(extra.size, dtype=bool)])[order]
        vjx, vjy = sensed_velocity[0].take(other), sensed_velocity[1].take(other)
    reciprocal = (guard.reciprocal & (rank.take(other) == rank.take(owner))
                  & (world.mode.take(other) == Mode.NORMAL)) if guard.reciprocal else None
    plan = resolve(heading, speed, turn_rate_max, q, nominal_heading, nominal_speed, previous, env, horizon,
                   filter_owner_row, filter_dx, filter_dy, vjx, vjy, filter_sum, guard.margin, guard.headings,
                   params.workspace_radius, world.radius[rows], reciprocal, world.turn_rate[rows],
                   (rows + world.step_index) % REPLAN_EVERY == 0, np.where(env.forward_only, bearing, nominal_heading),
                   (world.heading.take(other), traffic.speed.take(other), world.turn_rate.take(other),
                    *traffic.heading_terms.take(other, axis=1)),
                   firm)

    # --- 3. execution: heading error -> turn rate, speed toward the command ---------------------------
    # the heading error left once the present turn rate is rolled out (w roll_time / 2 of it)
    w_command = turn_command(turn_to(plan.heading, heading, world.turn_rate[rows]), world.turn_rate[rows], env,
                             params.k_phi, dt)
    u_command = plan.speed
    applied = execute(u_command, w_command, speed, world.turn_rate[rows], env, dt)
    parked = _parked(world, rows, counts) & ~env.forward_only
    u = np.where(parked, 0.0, applied.u)
    w = np.where(parked, 0.0, applied.w)
    zeros = np.zeros(rows.shape)
    return NFInputs(phi=field.phi, grad=grad, P=zeros, phi_dot_others=zeros, u_law=u_command, u=u,
                    phi_nh=nominal_heading, phi_nh_dot=zeros, w_law=w_command, w=w,
                    speed_bound=applied.speed_bound & ~parked, turn_bound=applied.turn_bound & ~parked,
                    demand=np.where(parked, 0.0, np.abs(u_command) / desired),
                    at_speed_bound=applied.at_speed_bound & ~parked, command_heading=plan.heading,
                    conflict=plan.conflict, unable=plan.conflict & ~plan.feasible)


@dataclass
class Simulation:
    world: World
    config: StepConfig
    scheduled: list[ScheduledChange] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    cache: NeighbourCache | None = None
    los_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # pairs now in LoS
    los_events_controlled: int = 0
    los_events_uncontrolled: int = 0
    boundary_violations: int = 0
    max_events: int = 200_000                      # the log keeps the newest; counters keep totals
    min_clearance_controlled: float = float("inf")
    encounters: EncounterTable = field(default_factory=EncounterTable)   # LoS spells merged per pair
    # |du/dt| of every controlled aircraft-step, counts per bin of SPEED_CHANGE_EDGES (internal units)
    speed_change_counts: np.ndarray = field(
        default_factory=lambda: np.zeros(SPEED_CHANGE_EDGES.size + 1, dtype=np.int64))
    speed_change_max: float = 0.0                 # largest |du/dt| seen, length/s^2
    arrival_distance: np.ndarray | None = None    # per row: distance to the fix when it arrived (NaN before)
    arrival_path_length: np.ndarray | None = None  # per row: path flown when it arrived (NaN before)
    boundary_flags: np.ndarray | None = None
    last_limited: np.ndarray | None = None
    last_threat_pairs: Any = None
    _directed: Any = None
    _directed_source: Any = None
    _eligible: Any = None
    _eligible_key: Any = None
    _last_resort: Any = None
    last_resort_pairs: int = 0                     # pair-steps in which right of way gave way (last resort)
    last_limit_event: np.ndarray | None = None   # sim time of each aircraft's last limit_binding event
    limit_event_interval: float = 60.0            # at most one limit_binding event per aircraft per this
    _seq: int = 0

    def __post_init__(self) -> None:
        if self.cache is None:
            skin = self.config.neighbour_skin
            self.cache = NeighbourCache(skin=0.25 * self.config.params.sensing_radius if skin is None else skin)
        self.scheduled = sorted(self.scheduled, key=lambda change: change.time)
        self._resize_flags()

    # ------------------------------------------------------------------ bookkeeping
    def _resize_flags(self) -> None:
        n = self.world.size
        for name, fill in (("boundary_flags", False), ("last_limited", False), ("last_limit_event", np.nan),
                           ("arrival_distance", np.nan), ("arrival_path_length", np.nan)):
            old = getattr(self, name)
            new = np.full(n, fill, dtype=bool if fill is False else float)
            if old is not None:
                new[: min(n, old.size)] = old[: min(n, old.size)]
            setattr(self, name, new)

    def log(self, kind: str, **data: Any) -> dict[str, Any]:
        self._seq += 1
        event = {"seq": self._seq, "type": kind, "t": float(self.world.time), "step": int(self.world.step_index)}
        event.update(data)
        self.events.append(event)
        if len(self.events) > self.max_events * 1.25:
            del self.events[: len(self.events) - self.max_events]
        return event

    def log_many(self, kind: str, rows: list[dict[str, Any]]) -> None:
        """Log one event per dict of ``rows`` (same type, same instant): the bulk path for onsets."""
        if not rows:
            return
        t, step = float(self.world.time), int(self.world.step_index)
        seq = self._seq
        for data in rows:
            seq += 1
            data.update(seq=seq, type=kind, t=t, step=step)
        self._seq = seq
        self.events.extend(rows)
        if len(self.events) > self.max_events * 1.25:
            del self.events[: len(self.events) - self.max_events]

    def los_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Row indices (i, j), i < j, of the pairs in loss of separation after the last step."""
        return self.los_keys // PAIR_KEY, self.los_keys % PAIR_KEY

    @property
    def los_pairs(self) -> set[tuple[int, int]]:
        """The same as a set of (i, j) tuples."""
        i, j = self.los_rows()
        return set(zip(i.tolist(), j.tolist()))

    @property
    def bound(self) -> np.ndarray:
        return time_bound(self.world.desired_speed, self.config.params.eps)

    # ------------------------------------------------------------------ operator changes
    def set_class(self, callsign: str, priority: int, mode: Mode | None = None, source: str = "api") -> dict[str, Any]:
        """Reassign a priority class / mode (validated; KeyError for an unknown callsign)."""
        index = self.world.index_of(callsign)
        priority, mode = resolve_class(int(priority), None if mode is None else Mode(mode))
        old_priority, old_mode = int(self.world.priority[index]), Mode(int(self.world.mode[index]))
        self.world.priority[index] = priority
        self.world.mode[index] = mode
        if mode == Mode.OBSTACLE:
            self.world.speed[index] = 0.0
        if mode in (Mode.OBSTACLE, Mode.MOVING_OBSTACLE):
            self.world.turn_rate[index] = 0.0
        if mode in (Mode.NORMAL, Mode.EMERGENCY) and self.world.profile[index] == Profile.AIRCRAFT:
            self.world.speed[index] = max(float(self.world.speed[index]), 0.0)
        return self.log("priority_change", callsign=callsign, source=source,
                        from_priority=old_priority, to_priority=priority,
                        from_mode=MODE_NAMES[old_mode], to_mode=MODE_NAMES[mode])

    def spawn(self, rows: World, source: str = "api") -> None:
        """Append new entities (the caller validated them); the neighbour cache is rebuilt."""
        rows.spawn_time[:] = self.world.time
        self.world = concat(self.world, rows)
        self.cache.invalidate()
        self._resize_flags()
        for callsign in rows.callsign:
            self.log("spawn", callsign=str(callsign), source=source)

    def remove(self, callsign: str, reason: str = "deleted", source: str = "api") -> None:
        index = self.world.index_of(callsign)
        self.world.status[index] = Status.REMOVED
        self._forget_los(index)
        self.log("removed", callsign=callsign, reason=reason, source=source)

    def retarget(self, callsign: str, x: float, y: float, heading: float | None = None,
                 source: str = "api") -> dict[str, Any]:
        """A new target fix (and target heading; default: the bearing to it).  The straight line
        for max_deviation restarts here; a holding aircraft sent elsewhere flies again."""
        w = self.world
        index = w.index_of(callsign)
        w.target[index] = (x, y)
        w.start_position[index] = w.position[index]
        w.target_heading[index] = heading if heading is not None else \
            np.arctan2(y - w.position[index, 1], x - w.position[index, 0])
        if w.status[index] == Status.HOLDING and np.hypot(x - w.position[index, 0], y - w.position[index, 1]) \
                > w.arrival_radius[index]:
            w.status[index] = Status.ACTIVE
            w.arrival_time[index] = np.nan
        return self.log("aircraft_change", callsign=callsign, source=source, target={"x": float(x), "y": float(y)})

    def set_desired_speed(self, callsign: str, speed: float, source: str = "api") -> dict[str, Any]:
        """A new u_d (internal units, > 0); the time bound 1/(u_d eps) follows it."""
        if not speed > 0:
            raise ValueError("speed must be > 0")
        index = self.world.index_of(callsign)
        self.world.desired_speed[index] = speed
        return self.log("aircraft_change", callsign=callsign, source=source, desired_speed=float(speed))

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> dict[str, Any]:
        """Copies of every mutable field, to undo a failed step or command with ``restore``.

        A read-only array is shared, not copied: it cannot change in place.  (``_directed_source`` is
        the neighbour cache's candidate array, compared by identity; at 100k aircraft it is 4.8 MB
        that a fork under the service's lock no longer copies.)"""
        saved: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray) and not value.flags.writeable:
                pass
            elif isinstance(value, (World, np.ndarray, EncounterTable)):
                value = value.copy()
            elif isinstance(value, (list, set, dict)):
                value = copy.copy(value)
            saved[f.name] = value
        return saved

    def fork(self) -> "Simulation":
        """An independent twin to step while this one stays readable and commandable.

        Every mutable field is copied as ``checkpoint`` copies it; the neighbour cache is shallow-copied
        (its arrays are replaced on a rebuild, never written in place), so the twin reuses the current
        candidate pairs and a command on this one (which may invalidate its cache) never touches the
        twin's.  The service steps the twin off its lock and adopts it (``server.service``)."""
        twin = copy.copy(self)
        for name, value in self.checkpoint().items():
            setattr(twin, name, value)
        twin.cache = copy.copy(self.cache)
        return twin

    def restore(self, saved: dict[str, Any]) -> None:
        for name, value in saved.items():
            setattr(self, name, value)
        self.cache.invalidate()
        self._eligible_key = None

    def _forget_los(self, index: int) -> None:
        keys = self.los_keys
        self.los_keys = keys[(keys // PAIR_KEY != index) & (keys % PAIR_KEY != index)]

    def _apply_scheduled(self) -> None:
        while self.scheduled and self.scheduled[0].time <= self.world.time + 1e-9:
            change = self.scheduled.pop(0)
            try:
                priority = change.priority if change.priority is not None else int(
                    self.world.priority[self.world.index_of(change.callsign)])
                self.set_class(change.callsign, priority, change.mode, source="scenario")
            except (KeyError, ValueError) as error:
                self.log("error", source="scenario", callsign=change.callsign, message=str(error))

    # ------------------------------------------------------------------ the step
    def step(self) -> StepReport:
        """Advance the world by one dt, synchronously for every entity."""
        self._apply_scheduled()
        world, params, dt = self.world, self.config.params, self.config.dt
        n_events = len(self.events)
        present = in_world(world)
        is_controlled = controlled(world)
        position, heading = world.position, world.heading

        # --- sense: close threat pairs (owner controlled, threat present) -------------------
        ci, cj = self.cache.pairs(position, params.sensing_radius)
        dc = self._eligible_candidates(ci, cj, present, is_controlled)
        px, py = np.ascontiguousarray(position[:, 0]), np.ascontiguousarray(position[:, 1])
        dx_u, dy_u = px.take(ci) - px.take(cj), py.take(ci) - py.take(cj)
        dist2_u = dx_u * dx_u + dy_u * dy_u
        close = (dist2_u < params.sensing_radius ** 2) & present.take(ci) & present.take(cj)
        keep = np.flatnonzero(close[dc.pair])
        owner, other, pair, sign = dc.owner.take(keep), dc.other.take(keep), dc.pair.take(keep), dc.sign.take(keep)
        rows = np.flatnonzero(is_controlled)
        row_of = np.full(world.size, -1, dtype=np.int64)
        row_of[rows] = np.arange(rows.size)
        owner_row = row_of.take(owner)
        slot, width, counts = rows_and_slots(owner_row, rows.size)
        pairs = PairList(owner, other, slot, width)
        self.last_threat_pairs = pairs
        J_all = control.heading_vector(heading)
        moving_speed = np.where(present, world.speed, 0.0)
        sensed_velocity = (moving_speed * J_all[:, 0], moving_speed * J_all[:, 1])   # v_j: last inputs, current headings

        u_new = world.speed.copy()
        w_new = world.turn_rate.copy()
        limited = np.zeros(world.size, dtype=bool)
        at_speed_bound = np.zeros(world.size, dtype=bool)

        if rows.size:
            extra = self._last_resort_pairs(close, dx_u, dy_u, row_of, sensed_velocity)
            if extra is not None:
                self.last_resort_pairs += extra.size
            law = nf_inputs(world, rows, owner_row, pairs, (dx_u.take(pair) * sign, dy_u.take(pair) * sign),
                            world.radius.take(owner) + world.radius.take(other), J_all[rows], sensed_velocity,
                            self.config, dist2=dist2_u.take(pair), counts=counts, extra=extra,
                            traffic=traffic_of(world, J_all) if self.config.guard.law == "envelope" else None)
            u_new[rows], w_new[rows] = law.u, law.w
            world.phi[rows] = law.phi
            world.speed_capped_steps[rows] += law.speed_bound
            world.turn_capped_steps[rows] += law.turn_bound
            world.limited_steps[rows] += law.speed_bound | law.turn_bound
            limited[rows] = law.speed_bound | law.turn_bound
            at_speed_bound[rows] = law.at_speed_bound
            world.max_speed_demand[rows] = np.maximum(world.max_speed_demand[rows], law.demand)
            world.command_heading[rows] = law.command_heading
            world.conflict_steps[rows] += law.conflict
            world.unable_steps[rows] += law.unable
            world.unable[:] = False
            world.unable[rows] = law.unable

        self._uncontrolled_inputs(present, u_new, w_new)
        moving = present & ~((world.status == Status.HOLDING) & (world.mode != Mode.NORMAL))
        position_before, speed_before = position, world.speed.copy()
        new_position, new_heading = control.integrate(position, heading, u_new, w_new, dt, J_all)
        world.position = np.where(moving[:, None], new_position, position)
        world.heading = np.where(moving, new_heading, heading)
        world.speed = np.where(moving, u_new, world.speed)
        world.turn_rate = np.where(moving, w_new, world.turn_rate)
        world.time += dt
        world.step_index += 1

        self._record_motion(position_before, speed_before, at_speed_bound, is_controlled & (world.status == Status.ACTIVE))
        sensed = np.flatnonzero(close)
        max_move = float(np.max(np.abs(np.where(moving, u_new, 0.0)), initial=0.0)) * dt
        self._detect_events(ci.take(sensed), cj.take(sensed), dist2_u.take(sensed), max_move, is_controlled, limited)
        self._check_progress(is_controlled)
        return StepReport(time=world.time, step_index=world.step_index, controlled=int(rows.size),
                          pairs=pairs.size, limited=int(limited.sum()), new_events=len(self.events) - n_events)

    def _eligible_candidates(self, ci: np.ndarray, cj: np.ndarray, present: np.ndarray,
                             is_controlled: np.ndarray) -> DirectedCandidates:
        """Directed candidates (owner controlled, threat present with c_j <= c_i), sorted by owner;
        c is the effective class (a stalled aircraft's temporary boost included).  Alongside, the
        last-resort candidates (owner a controlled aircraft, other controlled with c_j > c_i).

        Rebuilt only when the candidates or anybody's class, mode or status changed; a step then
        only masks by distance, which keeps the order (no sort in the step)."""
        priority = effective_priority(self.world)
        key = self._eligible_key
        if key is None or key[0] is not ci or not (np.array_equal(key[1], priority)
                                                   and np.array_equal(key[2], is_controlled)
                                                   and np.array_equal(key[3], present)):
            if self._directed_source is not ci:
                self._directed = directed_candidates(ci, cj)
                self._directed_source = ci
            dc = self._directed
            keep = is_controlled[dc.owner] & present[dc.other] & (priority[dc.other] <= priority[dc.owner])
            self._eligible = DirectedCandidates(dc.owner[keep], dc.other[keep], dc.pair[keep], dc.sign[keep])
            lower = is_controlled[dc.owner] & is_controlled[dc.other] & (priority[dc.other] > priority[dc.owner]) \
                & (self.world.profile[dc.owner] == Profile.AIRCRAFT)
            self._last_resort = DirectedCandidates(dc.owner[lower], dc.other[lower], dc.pair[lower], dc.sign[lower])
            self._eligible_key = (ci, priority.copy(), is_controlled.copy(), present.copy())
        return self._eligible

    def _last_resort_pairs(self, close: np.ndarray, dx_u: np.ndarray, dy_u: np.ndarray, row_of: np.ndarray,
                           velocity: tuple[np.ndarray, np.ndarray]) -> FilterPairs | None:
        """The last-resort pairs of this step (GuardParams.last_resort_time): an aircraft i and a
        controlled aircraft j of a lower class (c_j > c_i) within R_s that, at their present
        velocities, would come within (1 + margin)(r_i + r_j) in less than last_resort_time s
        (or are inside it already): j has not got out of the way yet.  None when there are none.
        (Predicting j along the heading it has selected instead, its intent, lost separation
        7x more often on three-class traffic: a selected heading is not yet a flown path.)

        Also (GuardParams.unable_time) when j reported at its last step that it had no
        conflict-free command (World.unable) and they would come within (1 + unable_margin)(r_i + r_j)
        within unable_time s: j is boxed in, and waiting until it visibly fails to yield is too late
        for the envelope (three classes: LoS onsets 253 -> 136 on 240 paired runs).  A yielder that
        can escape never reports, so a plain crossing keeps strict priority."""
        guard, world = self.config.guard, self.world
        if guard.law != "envelope" or (guard.last_resort_time <= 0 and guard.unable_time <= 0) \
                or self._last_resort is None:
            return None
        dc = self._last_resort
        near = np.flatnonzero(close.take(dc.pair))
        if near.size == 0:
            return None
        owner, other, pair, sign = dc.owner.take(near), dc.other.take(near), dc.pair.take(near), dc.sign.take(near)
        dx, dy = dx_u.take(pair) * sign, dy_u.take(pair) * sign
        vx, vy = velocity                                   # the sensed velocities of the step
        rvx, rvy = vx.take(owner) - vx.take(other), vy.take(owner) - vy.take(other)
        radius_sum = world.radius.take(owner) + world.radius.take(other)
        need = (1.0 + guard.margin) * radius_sum
        _, entry = breach_time(dx, dy, rvx, rvy, np.full(dx.shape, guard.last_resort_time), need * need)
        hit = np.isfinite(entry) & (guard.last_resort_time > 0)
        reported = np.flatnonzero(world.unable.take(other)) if guard.unable_time > 0 else np.zeros(0, dtype=np.int64)
        if reported.size:
            # the unable test: a wider margin over a longer time, only for the pairs whose yielder reported
            need_unable = (1.0 + guard.unable_margin) * radius_sum.take(reported)
            _, entry_unable = breach_time(dx.take(reported), dy.take(reported), rvx.take(reported), rvy.take(reported),
                                          np.full(reported.shape, guard.unable_time), need_unable * need_unable)
            hit[reported] |= np.isfinite(entry_unable)
        imminent = np.flatnonzero(hit)
        if imminent.size == 0:
            return None
        return FilterPairs(row_of.take(owner.take(imminent)), other.take(imminent), dx.take(imminent),
                           dy.take(imminent), radius_sum.take(imminent))

    def _fold_clearance(self, ci: np.ndarray, cj: np.ndarray, clearance: np.ndarray,
                        is_controlled: np.ndarray) -> None:
        """Fold pair clearances into the per-aircraft minima and the controlled-pairs minimum."""
        if clearance.size == 0:
            return
        best = self.world.min_clearance
        closer = np.flatnonzero((clearance < best.take(ci)) | (clearance < best.take(cj)))
        if closer.size:
            np.minimum.at(best, ci.take(closer), clearance.take(closer))
            np.minimum.at(best, cj.take(closer), clearance.take(closer))
            with_controlled = is_controlled.take(ci.take(closer)) | is_controlled.take(cj.take(closer))
            if with_controlled.any():
                self.min_clearance_controlled = min(self.min_clearance_controlled,
                                                    float(clearance.take(closer)[with_controlled].min()))

    def _uncontrolled_inputs(self, present: np.ndarray, u: np.ndarray, w: np.ndarray) -> None:
        """Class 0 entities: obstacle still, moving obstacle straight, faulty keeps (u, w),
        emergency flies direct to its target at its own speed, within its envelope: the heading
        error (less the roll-out of the present turn) -> turn rate, through envelope.execute (bank,
        roll rate, acceleration), so that it neither turns faster than it could nor weaves (a
        weaving emergency made every prediction of it wrong and cost separation)."""
        world, limits, k_phi = self.world, self.config.limits, self.config.params.k_phi
        dt = self.config.dt
        mode = world.mode
        still = present & (mode == Mode.OBSTACLE)
        u[still], w[still] = 0.0, 0.0
        straight = present & (mode == Mode.MOVING_OBSTACLE)
        w[straight] = 0.0
        emergency = np.flatnonzero(present & (mode == Mode.EMERGENCY))
        if emergency.size:
            to_target = world.target[emergency] - world.position[emergency]
            bearing = np.arctan2(to_target[:, 1], to_target[:, 0])
            env = row_envelope(world, emergency, limits)
            turn_rate = world.turn_rate[emergency]
            w_command = turn_command(control.wrap_angle(bearing - world.heading[emergency]), turn_rate, env, k_phi, dt)
            applied = execute(world.desired_speed[emergency], w_command, world.speed[emergency], turn_rate, env, dt)
            holding = world.status[emergency] == Status.HOLDING
            w[emergency] = np.where(holding, 0.0, applied.w)
            u[emergency] = np.where(holding, 0.0, applied.u)

    def _record_motion(self, position_before: np.ndarray, speed_before: np.ndarray, at_bound: np.ndarray,
                       flying: np.ndarray) -> None:
        """Flight statistics of the step just integrated (world.position / world.speed are the new
        state): flown path length, time and steps flown under control, steps at a bound, and the
        speed-change-rate histogram.  at_bound: per row, a speed or rate limit bound this step;
        flying: controlled rows that were active at the start of the step."""
        world = self.world
        step = np.hypot(world.position[:, 0] - position_before[:, 0], world.position[:, 1] - position_before[:, 1])
        world.path_length += step
        world.flown_time += np.where(flying, self.config.dt, 0.0)
        world.controlled_steps += flying
        world.at_bound_steps += flying & at_bound
        rows = np.flatnonzero(flying)
        if rows.size:
            rate = np.abs(world.speed.take(rows) - speed_before.take(rows)) / self.config.dt   # |du/dt|
            bins = np.searchsorted(SPEED_CHANGE_EDGES, rate, side="right")
            self.speed_change_counts += np.bincount(bins, minlength=self.speed_change_counts.size)
            self.speed_change_max = max(self.speed_change_max, float(np.nanmax(rate)))

    def _detect_events(self, ci: np.ndarray, cj: np.ndarray, dist2_before: np.ndarray, max_move: float,
                       is_controlled: np.ndarray, limited: np.ndarray) -> None:
        """Events and metrics after a step.  ci, cj: the pairs within R_s before the step, with
        their squared distances then; max_move: the largest distance anybody moved in the step."""
        world, params = self.world, self.config.params
        t = world.time
        present = in_world(world)
        # --- clearance |q_i - q_j| - r_i - r_j ------------------------------------------------------
        # Every state is measured: the one before this step over all sensed pairs (the state after
        # it is measured at the next step), and the one after it exactly for the pairs that could
        # have come within 2 max_move of touching, so no loss of separation is missed or delayed.
        radius = world.radius
        radius_sum = radius.take(ci) + radius.take(cj)
        clearance = np.sqrt(dist2_before) - radius_sum
        near = np.flatnonzero(clearance < 2.0 * max_move + 1e-9)
        ni, nj = ci.take(near), cj.take(near)
        px, py = world.position[:, 0], world.position[:, 1]
        dx, dy = px.take(ni) - px.take(nj), py.take(ni) - py.take(nj)
        distance = np.sqrt(dx * dx + dy * dy)
        near_sum = radius_sum.take(near)
        clearance_after = distance - near_sum
        self._fold_clearance(ci, cj, clearance, is_controlled)
        self._fold_clearance(ni, nj, clearance_after, is_controlled)
        with_controlled = is_controlled.take(ni) | is_controlled.take(nj)
        in_los = np.flatnonzero(clearance_after < 0.0)
        keys = ni.take(in_los).astype(np.int64) * PAIR_KEY + nj.take(in_los)
        is_onset = ~np.isin(keys, self.los_keys)
        onsets = in_los[is_onset]
        self.los_keys = np.sort(keys)
        # encounters: every pair in LoS deepens its encounter; an onset continues one or starts one
        los_i, los_j = ni.take(in_los), nj.take(in_los)
        encounter, new_encounter = self.encounters.update(
            t, keys, -clearance_after.take(in_los), is_onset,
            encounter_kind(is_controlled.take(los_i), is_controlled.take(los_j)))
        if onsets.size:
            ctrl = with_controlled[onsets]
            self.los_events_controlled += int(ctrl.sum())
            self.los_events_uncontrolled += int(onsets.size - ctrl.sum())
            callsign = world.callsign
            self.log_many("loss_of_separation", [
                {"pair": [a, b], "distance": d, "separation": r, "controlled": c, "intrusion": r - d,
                 "encounter": e, "new_encounter": fresh, "encounter_intrusion": deepest}
                for a, b, d, r, c, e, fresh, deepest in zip(
                    callsign[ni[onsets]].tolist(), callsign[nj[onsets]].tolist(), distance[onsets].tolist(),
                    near_sum[onsets].tolist(), ctrl.tolist(), encounter.tolist(), new_encounter.tolist(),
                    self.encounters.depth.take(encounter).tolist())])

        # --- deviation from the straight start-target segment (component arrays, all rows; rows
        # not in the world do not move, so their maximum cannot change) ---------------------------
        sx, sy = world.start_position[:, 0], world.start_position[:, 1]
        ex, ey = world.target[:, 0] - sx, world.target[:, 1] - sy
        ox, oy = px - sx, py - sy
        seg_len2 = ex * ex + ey * ey
        along = np.clip(np.divide(ox * ex + oy * ey, seg_len2, out=np.zeros_like(seg_len2), where=seg_len2 > 0),
                        0.0, 1.0)
        np.maximum(world.max_deviation, np.hypot(ox - along * ex, oy - along * ey), out=world.max_deviation)

        # --- boundary: |q_i| + r_i > R_w ------------------------------------------------------
        rho = np.hypot(px, py)
        outside = present & (rho + radius > params.workspace_radius)
        for index in np.flatnonzero(outside & ~self.boundary_flags & is_controlled):
            self.boundary_violations += 1
            self.log("boundary_violation", callsign=str(world.callsign[index]))
        self.boundary_flags = outside
        gone = np.flatnonzero(present & ~is_controlled & (world.mode != Mode.EMERGENCY)
                              & (rho - radius > params.workspace_radius))
        for index in gone:
            world.status[index] = Status.REMOVED
            self.log("left_sector", callsign=str(world.callsign[index]), mode=MODE_NAMES[Mode(int(world.mode[index]))])

        # --- arrivals (NF-controlled and emergencies) ---------------------------------------
        flying = (world.status == Status.ACTIVE) & ((world.mode == Mode.NORMAL) | (world.mode == Mode.EMERGENCY))
        distance_to_go = np.hypot(px - world.target[:, 0], py - world.target[:, 1])
        arrived = np.flatnonzero(flying & (distance_to_go <= world.arrival_radius))
        self.arrival_distance[arrived] = distance_to_go[arrived]
        self.arrival_path_length[arrived] = world.path_length[arrived]
        bound = self.bound
        for index in arrived:
            elapsed = t - float(world.spawn_time[index])
            world.arrival_time[index] = elapsed
            exits = bool(world.exit_on_arrival[index])
            world.status[index] = Status.EXITED if exits else Status.HOLDING
            self.log("arrival", callsign=str(world.callsign[index]), arrival_time=elapsed,
                     bound=float(bound[index]), ratio=elapsed / float(bound[index]))
            if exits:
                self._forget_los(int(index))
                self.log("exit", callsign=str(world.callsign[index]))

        # --- passing the time bound without arriving, and limits starting to bind -----------
        elapsed = t - world.spawn_time
        late = np.flatnonzero(is_controlled & (world.status == Status.ACTIVE) & (elapsed > bound)
                              & (elapsed - self.config.dt <= bound))
        for index in late:
            self.log("past_bound", callsign=str(world.callsign[index]), bound=float(bound[index]))
        # a limit starting to bind: one event per aircraft per limit_event_interval (the counters
        # limited_steps / speed_capped_steps / turn_capped_steps keep every step)
        starting = limited & ~self.last_limited
        if starting.any():
            last = self.last_limit_event
            due = np.flatnonzero(starting & ~(t - last < self.limit_event_interval))
            demand = world.max_speed_demand[due]
            self.log_many("limit_binding", [
                {"callsign": callsign, "limited_steps": steps, "speed_demand": value if np.isfinite(value) else "inf"}
                for callsign, steps, value in zip(world.callsign[due].tolist(), world.limited_steps[due].tolist(),
                                                  demand.tolist())])
            last[due] = t
        self.last_limited = limited

    def _check_progress(self, is_controlled: np.ndarray) -> None:
        """Liveness: a controlled aircraft that closed less than stall_progress x u_d x window on its
        fix over a stall_window is stalled (an orbit, a deadlock, a local minimum, a detour away from
        the fix).  The window slides: the distance to the fix is marked every window / STALL_MARKS s
        (World.progress_marks) and every window that ends at a mark is tested, so a stall that
        straddles two fixed blocks is found too (fixed 300-s blocks missed a third of the stalled
        aircraft in the dense single-class sector).  After a detection the marks restart, so one
        stall is counted once per window it lasts.  A ``stall`` event is logged and (unicycles
        always, aircraft with guard.boost_aircraft; an aircraft boosted without warning to the others
        cost separation in the Monte-Carlo runs) the stalled agent gets temporary right of way for
        boost_time: its effective class drops just below its own (World.boost_level in (0.5, 0.95),
        distinct and ordered by row within one instant, so a deadlocked group becomes a strict order:
        the paper's temporary class reassignment); a ``boost_end`` event when it expires.  Vectorised."""
        world, guard = self.world, self.config.guard
        t = world.time
        marks = world.progress_marks
        flying = is_controlled & (world.status == Status.ACTIVE)
        distance = np.hypot(world.position[:, 0] - world.target[:, 0], world.position[:, 1] - world.target[:, 1])
        # a window covers controlled flight only: it restarts after any time out of it
        lapsed = ~flying & ~np.isnan(marks[:, -1])
        if lapsed.any():
            marks[lapsed] = np.nan
        fresh = flying & np.isnan(marks[:, -1])
        marks[fresh, -1] = distance[fresh]
        world.progress_ref_time[fresh] = t
        interval = guard.stall_window / STALL_MARKS
        due = np.flatnonzero(flying & (t - world.progress_ref_time >= interval - 1e-9))
        if due.size:
            shifted = np.empty((due.size, marks.shape[1]))
            shifted[:, :-1] = marks[due, 1:]
            shifted[:, -1] = distance[due]
            marks[due] = shifted
            world.progress_ref_time[due] = t
            window = guard.stall_window
            closed = shifted[:, 0] - distance[due]          # NaN until a whole window is marked
            stalled = closed < guard.stall_progress * world.desired_speed[due] * window
            rows, closed_rows = due[stalled], closed[stalled]
            if rows.size:
                marks[rows, :-1] = np.nan                   # the next detection needs a whole new window
                world.stall_count[rows] += 1
                boost = rows[(world.profile[rows] == Profile.UNICYCLE) | guard.boost_aircraft]
                world.boost_until[boost] = t + guard.boost_time
                world.boost_level[boost] = 0.5 + 0.45 * (boost.size - np.arange(boost.size)) / max(boost.size, 1)
                self.log_many("stall", [
                    {"callsign": callsign, "progress": float(c / (u * window)), "distance_to_go": float(d),
                     "boost_until": float(u_b) if np.isfinite(u_b) and u_b > t else None,
                     "effective_priority": float(p - b) if np.isfinite(u_b) and u_b > t else float(p)}
                    for callsign, c, u, d, p, b, u_b in zip(
                        world.callsign[rows].tolist(), closed_rows.tolist(), world.desired_speed[rows].tolist(),
                        distance[rows].tolist(), world.priority[rows].tolist(),
                        world.boost_level[rows].tolist(), world.boost_until[rows].tolist())])
        ended = np.flatnonzero((world.boost_until <= t) & (world.boost_until > t - self.config.dt - 1e-9))
        if ended.size:
            self.log_many("boost_end", [{"callsign": callsign} for callsign in world.callsign[ended].tolist()])

    # ------------------------------------------------------------------ run loop
    def run(self, duration: float, progress: Callable[[float, float], None] | None = None,
            stop_when_done: bool = False) -> None:
        """Step until world.time >= start + duration (or everyone controlled is done)."""
        end = self.world.time + duration
        while self.world.time < end - 1e-9:
            self.step()
            if progress is not None:
                progress(self.world.time, end)
            if stop_when_done and not np.any(controlled(self.world) & (self.world.status == Status.ACTIVE)) \
                    and not np.any(in_world(self.world) & (self.world.mode == Mode.EMERGENCY)
                                   & (self.world.status == Status.ACTIVE)):
                break
