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

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import control
from .field import _segment_sum, field_kernel
from .neighbours import NeighbourCache, PairList, directed_threats
from .params import StepConfig
from .state import (MODE_NAMES, Mode, Profile, Status, World, concat, controlled, in_world,
                    resolve_class)

COMPLEX_STEP = 1e-20   # h of the complex-step derivative of the gradient along the motion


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
class NFInputs:
    """The law's quantities for the controlled rows of one step (all (M,) or (M,2))."""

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


def nf_inputs(world: World, rows: np.ndarray, owner_row: np.ndarray, pairs: PairList, delta: np.ndarray,
              radius_sum: np.ndarray, J: np.ndarray, sensed_velocity: np.ndarray, config: StepConfig) -> NFInputs:
    """u_i and w_i of the controlled rows (spec "Control"), with the motion limits applied.

    rows: world rows of the controlled agents; owner_row: per pair, the owner's index into rows;
    delta = q_i - q_j and radius_sum = r_i + r_j per pair; J = J_i of the rows; sensed_velocity: v_j
    of every world row (last inputs at current headings).
    """
    params, limits = config.params, config.limits
    position, heading = world.position, world.heading
    q, target = position[rows], world.target[rows]
    field = field_kernel(q, target, world.radius[rows], owner_row, pairs.slot, pairs.width, delta, radius_sum, params)
    grad = field.grad
    P = np.einsum("ij,ij->i", J, grad)                                   # P_i = J_i . grad_i
    # dPhi_i/dt = sum_j (dPhi_i/dq_j) . v_j over the close threat set
    phi_dot_others = _segment_sum(np.einsum("ij,ij->i", field.grad_other, sensed_velocity[pairs.other]),
                                  owner_row, rows.size)
    desired = world.desired_speed[rows]
    distance = np.hypot(q[:, 0] - target[:, 0], q[:, 1] - target[:, 1])
    U = control.reference_speed(distance, desired, world.arrival_radius[rows])   # U_i
    u_law = control.speed_law(P, phi_dot_others, U, params.eps)

    forward_only = world.profile[rows] == Profile.AIRCRAFT
    cap = limits.speed_cap_factor * desired
    low = np.where(forward_only, limits.speed_min if limits.speed_min is not None else 0.5 * desired, -cap)
    high = np.where(forward_only, limits.speed_max if limits.speed_max is not None else cap, cap)
    u = np.clip(u_law, low, high)
    speed_bound = np.abs(u - u_law) > 1e-12 * np.maximum(desired, 1e-300)
    # An arrived agent holding at its target with no close threat is parked: the law's demand there
    # (|u| ~ eps u_d R_w^2 / (2 d) as P_i -> 0) is a discrete-time artefact that would make it
    # chatter around the fix.  A threat in range wakes it up again.
    parked = (world.status[rows] == Status.HOLDING) & (np.bincount(owner_row, minlength=rows.size) == 0)
    u = np.where(parked, 0.0, u)
    with np.errstate(invalid="ignore"):
        demand = np.where(np.isfinite(u_law), np.abs(u_law), np.inf) / desired

    # phi_nh_dot: complex-step derivative of grad_i along the motion of i (u_i just computed) and
    # of its close threats (sensed velocities): exact to rounding, no hand-written Hessian.
    v_self = u[:, None] * J
    h = COMPLEX_STEP
    field_c = field_kernel(q + 1j * h * v_self, target, world.radius[rows], owner_row, pairs.slot, pairs.width,
                           delta + 1j * h * (v_self[owner_row] - sensed_velocity[pairs.other]), radius_sum, params)
    grad_dot = field_c.grad.imag / h
    phi_nh = control.nonholonomic_heading(grad, q, target, world.target_heading[rows], forward_only)
    phi_nh_dot = control.heading_rate(grad, grad_dot)
    w_law = control.turn_law(heading[rows], phi_nh, phi_nh_dot, params.k_phi, params.eps_omega)
    w = np.clip(w_law, -limits.turn_rate_max, limits.turn_rate_max)
    turn_bound = np.abs(w - w_law) > 1e-12

    w = np.where(parked, 0.0, w)
    return NFInputs(phi=field.phi, grad=grad, P=P, phi_dot_others=phi_dot_others, u_law=u_law, u=u,
                    phi_nh=phi_nh, phi_nh_dot=phi_nh_dot, w_law=w_law, w=w, speed_bound=speed_bound & ~parked,
                    turn_bound=turn_bound & ~parked, demand=np.where(parked, 0.0, demand))


@dataclass
class Simulation:
    world: World
    config: StepConfig
    scheduled: list[ScheduledChange] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    cache: NeighbourCache | None = None
    los_pairs: set[tuple[int, int]] = field(default_factory=set)
    los_events_controlled: int = 0
    los_events_uncontrolled: int = 0
    min_clearance_controlled: float = float("inf")
    boundary_flags: np.ndarray | None = None
    last_limited: np.ndarray | None = None
    last_threat_pairs: Any = None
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
        for name in ("boundary_flags", "last_limited"):
            old = getattr(self, name)
            new = np.zeros(n, dtype=bool)
            if old is not None:
                new[: min(n, old.size)] = old[: min(n, old.size)]
            setattr(self, name, new)

    def log(self, kind: str, **data: Any) -> dict[str, Any]:
        self._seq += 1
        event = {"seq": self._seq, "type": kind, "t": float(self.world.time), "step": int(self.world.step_index)}
        event.update(data)
        self.events.append(event)
        return event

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

    def spawn(self, rows: World) -> None:
        """Append new entities (the caller validated them); the neighbour cache is rebuilt."""
        rows.spawn_time[:] = self.world.time
        self.world = concat(self.world, rows)
        self.cache.invalidate()
        self._resize_flags()
        for callsign in rows.callsign:
            self.log("spawn", callsign=str(callsign))

    def remove(self, callsign: str, reason: str = "deleted") -> None:
        index = self.world.index_of(callsign)
        self.world.status[index] = Status.REMOVED
        self._forget_los(index)
        self.log("removed", callsign=callsign, reason=reason)

    def _forget_los(self, index: int) -> None:
        self.los_pairs = {pair for pair in self.los_pairs if index not in pair}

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
        world, params, limits, dt = self.world, self.config.params, self.config.limits, self.config.dt
        n_events = len(self.events)
        present = in_world(world)
        is_controlled = controlled(world)
        position, heading = world.position, world.heading

        # --- sense: close threat pairs (owner controlled, threat present) -------------------
        ci, cj = self.cache.pairs(position, params.sensing_radius)
        live = present[ci] & present[cj]
        ci, cj = ci[live], cj[live]
        pairs = directed_threats(ci, cj, position, world.priority, is_controlled, params.sensing_radius)
        self.last_threat_pairs = pairs
        rows = np.flatnonzero(is_controlled)
        row_of = np.full(world.size, -1, dtype=np.int64)
        row_of[rows] = np.arange(rows.size)
        owner_row = row_of[pairs.owner]
        delta = position[pairs.owner] - position[pairs.other]
        radius_sum = world.radius[pairs.owner] + world.radius[pairs.other]
        J_all = control.heading_vector(heading)
        sensed_velocity = world.speed[:, None] * J_all        # v_j: last inputs, current headings
        sensed_velocity[~present] = 0.0

        u_new = world.speed.copy()
        w_new = world.turn_rate.copy()
        limited = np.zeros(world.size, dtype=bool)

        if rows.size:
            law = nf_inputs(world, rows, owner_row, pairs, delta, radius_sum, J_all[rows], sensed_velocity, self.config)
            u_new[rows], w_new[rows] = law.u, law.w
            world.phi[rows] = law.phi
            world.speed_capped_steps[rows] += law.speed_bound
            world.turn_capped_steps[rows] += law.turn_bound
            world.limited_steps[rows] += law.speed_bound | law.turn_bound
            limited[rows] = law.speed_bound | law.turn_bound
            world.max_speed_demand[rows] = np.maximum(world.max_speed_demand[rows], law.demand)

        self._uncontrolled_inputs(present, u_new, w_new)
        moving = present & ~((world.status == Status.HOLDING) & (world.mode != Mode.NORMAL))
        new_position, new_heading = control.integrate(position, heading, u_new, w_new, dt)
        world.position = np.where(moving[:, None], new_position, position)
        world.heading = np.where(moving, new_heading, heading)
        world.speed = np.where(moving, u_new, world.speed)
        world.turn_rate = np.where(moving, w_new, world.turn_rate)
        world.time += dt
        world.step_index += 1

        self._detect_events(ci, cj, is_controlled, limited)
        return StepReport(time=world.time, step_index=world.step_index, controlled=int(rows.size),
                          pairs=pairs.size, limited=int(limited.sum()), new_events=len(self.events) - n_events)

    def _uncontrolled_inputs(self, present: np.ndarray, u: np.ndarray, w: np.ndarray) -> None:
        """Class 0 entities: obstacle still, moving obstacle straight, faulty keeps (u, w),
        emergency flies direct to its target at its own speed (turn-rate limited)."""
        world, limits, k_phi = self.world, self.config.limits, self.config.params.k_phi
        mode = world.mode
        still = present & (mode == Mode.OBSTACLE)
        u[still], w[still] = 0.0, 0.0
        straight = present & (mode == Mode.MOVING_OBSTACLE)
        w[straight] = 0.0
        emergency = np.flatnonzero(present & (mode == Mode.EMERGENCY))
        if emergency.size:
            to_target = world.target[emergency] - world.position[emergency]
            bearing = np.arctan2(to_target[:, 1], to_target[:, 0])
            error = control.wrap_angle(bearing - world.heading[emergency])
            holding = world.status[emergency] == Status.HOLDING
            w[emergency] = np.where(holding, 0.0, np.clip(k_phi * error, -limits.turn_rate_max, limits.turn_rate_max))
            u[emergency] = np.where(holding, 0.0, world.desired_speed[emergency])

    def _detect_events(self, ci: np.ndarray, cj: np.ndarray, is_controlled: np.ndarray, limited: np.ndarray) -> None:
        world, params = self.world, self.config.params
        t = world.time
        present = in_world(world)
        # --- separation: |q_i - q_j| < r_i + r_j over present candidate pairs ---------------
        delta = world.position[ci] - world.position[cj]
        distance = np.hypot(delta[:, 0], delta[:, 1])
        radius_sum = world.radius[ci] + world.radius[cj]
        clearance = distance - radius_sum
        sensed = distance < params.sensing_radius
        np.minimum.at(world.min_clearance, ci[sensed], clearance[sensed])
        np.minimum.at(world.min_clearance, cj[sensed], clearance[sensed])
        with_controlled = is_controlled[ci] | is_controlled[cj]
        if with_controlled.any():
            self.min_clearance_controlled = min(self.min_clearance_controlled,
                                                float(np.min(clearance[with_controlled], initial=np.inf)))
        in_los = np.flatnonzero(clearance < 0.0)
        current = {(int(ci[p]), int(cj[p])) for p in in_los}
        for p in in_los:
            pair = (int(ci[p]), int(cj[p]))
            if pair in self.los_pairs:
                continue
            is_ctrl = bool(with_controlled[p])
            if is_ctrl:
                self.los_events_controlled += 1
            else:
                self.los_events_uncontrolled += 1
            self.log("loss_of_separation", pair=[str(world.callsign[pair[0]]), str(world.callsign[pair[1]])],
                     distance=float(distance[p]), separation=float(radius_sum[p]), controlled=is_ctrl)
        self.los_pairs = current

        # --- deviation from the straight start-target segment ------------------------------
        idx = np.flatnonzero(present)
        start, end, q = world.start_position[idx], world.target[idx], world.position[idx]
        seg = end - start
        seg_len2 = np.einsum("ij,ij->i", seg, seg)
        s = np.clip(np.divide(np.einsum("ij,ij->i", q - start, seg), seg_len2, out=np.zeros(idx.size),
                              where=seg_len2 > 0), 0.0, 1.0)
        off = q - (start + s[:, None] * seg)
        world.max_deviation[idx] = np.maximum(world.max_deviation[idx], np.hypot(off[:, 0], off[:, 1]))

        # --- boundary: |q_i| + r_i > R_w ------------------------------------------------------
        outside = present & (np.hypot(world.position[:, 0], world.position[:, 1]) + world.radius > params.workspace_radius)
        for index in np.flatnonzero(outside & ~self.boundary_flags & is_controlled):
            self.log("boundary_violation", callsign=str(world.callsign[index]))
        self.boundary_flags = outside
        gone = np.flatnonzero(present & ~is_controlled & (world.mode != Mode.EMERGENCY)
                              & (np.hypot(world.position[:, 0], world.position[:, 1]) - world.radius
                                 > params.workspace_radius))
        for index in gone:
            world.status[index] = Status.REMOVED
            self.log("left_sector", callsign=str(world.callsign[index]), mode=MODE_NAMES[Mode(int(world.mode[index]))])

        # --- arrivals (NF-controlled and emergencies) ---------------------------------------
        flying = (world.status == Status.ACTIVE) & ((world.mode == Mode.NORMAL) | (world.mode == Mode.EMERGENCY))
        distance_to_go = np.hypot(*(world.position - world.target).T)
        arrived = np.flatnonzero(flying & (distance_to_go <= world.arrival_radius))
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
        for index in np.flatnonzero(limited & ~self.last_limited):
            self.log("limit_binding", callsign=str(world.callsign[index]),
                     speed_demand=float(min(world.max_speed_demand[index], 1e300)))
        self.last_limited = limited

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
