"""Conflict resolution inside the flight envelope: the decentralised safety filter of the envelope law.

Owns :func:`predicted_offsets` (the paper's field evaluated on predicted relative geometry: each
close threat placed where it will be nearest within the look-ahead) and :func:`resolve`, which
turns the navigation function's nominal command into the flyable command that keeps separation.

Model.  Each candidate command is a heading psi_c and a speed V_c.  Own motion under it is predicted
with the envelope: a roll-in delay of roll_time / 2 on the present heading, a turn at the
bank-limited rate w_max(V) through wrap(psi_c - psi_i), then straight flight; the speed moves toward
V_c at the acceleration limit (its mean over the look-ahead is used).  The turn is followed by two
chords (sagitta < R (1 - cos(turn / 4)), i.e. < 8 % of the turn radius for a 90 deg turn), so each
of the three phases is a straight relative motion; the threat is predicted along its present turn
for THREAT_TURN_MEMORY s, then straight, and followed by the chord between its positions at the same
phase ends.  The nearest approach of each phase is exact (closest point of approach, clipped to it).

Responsibility by class comes from the threat sets: a pair is in i's set iff c_j <= c_i, so a
lower class takes all of the avoidance against a higher one, equal classes both avoid (each as if
the other held its course; ``reciprocal`` lets each plan for half instead), class 0 avoids nobody.
A threat that will not yield (a higher class, class 0, or an equal class that reported it found
no conflict-free command: ``firm``) weighs more in the violation cost than an equal class that
also avoids, and only against such a threat are the band-end speeds searched.  Beyond the threat sets, the engine hands the filter
(never the field) the last-resort pairs: a lower class that, at present velocities, would breach
the margin within GuardParams.last_resort_time s has not got out of the way, and the aircraft with
right of way then avoids it too (the rules of the air; on three-class traffic this cut LoS from
151 to 9 in 12 runs); and, earlier, a lower class that reported at its last step that this filter
found it no conflict-free command (``Resolution.feasible`` False, World.unable; GuardParams.unable_time).

Selection.  First the nominal command (and the previous one) is checked against every close
threat: a nominal that keeps (1 + margin + RETURN_MARGIN)(r_i + r_j) over the look-ahead is flown;
else a previous resolution that still keeps (1 + margin)(r_i + r_j) is held (re-planned anyway
every few steps, ``replan_due``); else every candidate (headings every 360/headings deg around the
nominal and fine offsets next to it, each at the nominal speed, the band floor and the ceiling;
the present and previous headings with slow and fast variants) is scored: distance from the field's nominal and from the bearing to the fix, commitment to the
previous command, speed changes, a preference for turning right (the rules of the air; it also
breaks exact symmetries), leaving the sector, and a graded cost for every predicted violation
(sooner and deeper costs more, the worst one more again).  A conflict-free candidate always beats
one with a violation; a pair already inside the margin counts as resolved by a candidate that
opens the distance.  Rows where nothing is conflict-free are reported (``conflict`` without
``feasible``).

Vectorised over rows x candidates and pairs x candidates; pairs come sorted by owner row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import compiled
from .control import wrap_angle
from .envelope import RowEnvelope

RIGHT_TURN_PREFERENCE = 0.03     # rad of heading cost a right-hand candidate is spared
WORST_WEIGHT = 3.0               # the worst single predicted violation counts this much more than the rest
NOMINAL_WEIGHT = 0.5             # weight of the field's nominal heading against the bearing to the fix
FINE_OFFSETS = np.radians([-10.0, -5.0, 5.0, 10.0])   # small resolutions, next to the nominal
THREAT_TURN_MEMORY = 20.0        # s a threat is predicted to keep its present turn rate
TURN_KEEP_ANGLE = 2.618          # rad (150 deg): beyond this a turn keeps its present direction
SPEED_CHANGE_WEIGHT = 1.0        # cost per unit of |V_c - V_now| / V_nom (no speed flip-flops)
RIGHT_PASS_BIAS = 0.1            # fraction of r_i + r_j the predicted offset is shifted to pass right
PREVIOUS_COMMAND_WEIGHT = 1.0    # heading cost per rad away from the previous command (commitment)
SPEED_WEIGHT = 3.0               # heading-cost rad per unit of |V_c - V_nom| / V_nom (speed is the slow lever)
CONFLICT_WEIGHT = 40.0           # cost per unit of urgency-and-depth-weighted predicted violation
VIOLATION_COST = 5.0             # any predicted violation at all
ESCAPE_WEIGHT = 2.0             # cost per separation of distance at the end of the look-ahead (gets out of a margin)
RETURN_MARGIN = 0.1              # extra margin (fraction of r_i + r_j) the nominal needs to be taken back
FIRM_WEIGHT = 3.0                # a violation against a threat that will not yield (higher class, class 0) weighs this much more
FIRM_VIOLATION_COST = 10.0       # any predicted violation against such a threat
BOUNDARY_COST = 2.0              # cost of a candidate whose predicted position leaves the sector
PENALTY_OFFSET = 0.25            # a violation's penalty is (PENALTY_OFFSET + soon)(PENALTY_OFFSET + depth)
OPENING_TOLERANCE = 1e-6         # inside the margin, a candidate must not close by more than this fraction of d^2


def predicted_offsets(dx: np.ndarray, dy: np.ndarray, rvx: np.ndarray, rvy: np.ndarray,
                      horizon: np.ndarray, sensing_radius: float,
                      right_bias: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """delta*_ij = delta_ij + v_rel t*, t* = argmin over [0, T] of |delta_ij + v_rel t|
    (delta = q_i - q_j, v_rel = v_i - v_j, T per pair); returned with |delta*|^2, held just inside
    R_s so the field sees it as a close threat whose g_ij tends to 1 at the sensing edge.

    right_bias (length) shifts delta* to the right of v_rel: where the predicted encounter is a
    direct hit (delta* ~ 0, no preferred side) the field then pushes i to pass the threat on its
    right, the same way on both sides of a symmetric encounter (rules of the air)."""
    speed2 = rvx * rvx + rvy * rvy
    closing = -(dx * rvx + dy * rvy)
    t_cpa = np.maximum(np.divide(closing, speed2, out=np.zeros_like(speed2), where=speed2 > 0.0), 0.0)
    t_star = np.minimum(t_cpa, horizon)
    px, py = dx + rvx * t_star, dy + rvy * t_star
    bx = by = 0.0
    if np.any(right_bias):
        inv = np.divide(1.0, np.sqrt(speed2), out=np.zeros_like(speed2), where=speed2 > 0.0)
        bx, by = right_bias * rvy * inv, -right_bias * rvx * inv    # right of (a, b) is (b, -a)
        px, py = px + bx, py + by
    # a closest approach beyond the look-ahead: as close as the look-ahead says, but in the direction
    # of the eventual miss vector (widen the miss, as MVP does), not along the approach, which only
    # delays the meeting and, mirrored on both sides, made two crossing aircraft fly side by side
    # for minutes (crossing90: stretch 1.33 -> 1.02)
    late = t_cpa > horizon
    if np.any(late):
        mx, my = dx + rvx * t_cpa + bx, dy + rvy * t_cpa + by
        scale = np.divide(np.hypot(px, py), np.hypot(mx, my), out=np.ones_like(px), where=np.hypot(mx, my) > 0.0)
        px, py = np.where(late, mx * scale, px), np.where(late, my * scale, py)
    dist2 = px * px + py * py
    edge2 = (sensing_radius * (1.0 - 1e-9)) ** 2
    far = dist2 > edge2
    if far.any():
        shrink = np.sqrt(edge2 / dist2[far])
        px[far] *= shrink
        py[far] *= shrink
        dist2[far] = edge2
    return px, py, dist2


@dataclass
class Resolution:
    """The commands of the M rows, with what the filter found (each (M,))."""

    heading: np.ndarray            # psi_c commanded
    speed: np.ndarray              # V_c commanded
    conflict: np.ndarray           # the nominal command was predicted to lose separation
    feasible: np.ndarray           # a conflict-free candidate was found (True where no conflict)
    predicted_clearance: np.ndarray  # predicted nearest approach - (r_i + r_j) of the flown command (inf: no threat)


def turn_to(candidate_heading: np.ndarray, heading: np.ndarray, turn_rate_now: np.ndarray) -> np.ndarray:
    """The signed turn that takes ``heading`` to ``candidate_heading``: the shorter way, except that
    a turn of more than 150 deg keeps the way the aircraft is already turning (a command near
    180 deg behind must not flip the turn from one step to the next).  The controller predicts
    and flies the same turn."""
    turn = wrap_angle(candidate_heading - heading)
    against = (np.abs(turn) > TURN_KEEP_ANGLE) & (turn * turn_rate_now < 0.0)
    return np.where(against, turn - np.sign(turn) * 2.0 * np.pi, turn)


def _own_path(heading: np.ndarray, speed: np.ndarray, turn_rate: np.ndarray, candidate_heading: np.ndarray,
              candidate_speed: np.ndarray, envelope: RowEnvelope, horizon: np.ndarray, rows: np.ndarray,
              turn_rate_now: np.ndarray):
    """Own predicted motion under each candidate (rows x K): the phase end times t1 < t2 < T and
    the velocities of the three phases (chord, chord, straight)."""
    psi = heading[rows][:, None]
    V = np.abs(speed[rows])[:, None]
    T = horizon[rows][:, None]
    accel = np.where(candidate_speed >= V, envelope.accel[rows][:, None], envelope.decel[rows][:, None])
    # mean speed over [0, T] moving toward V_c at the rate limit
    change = candidate_speed - V
    with np.errstate(invalid="ignore", divide="ignore"):
        ramp = np.minimum(np.abs(change) / accel, T)
    ramp = np.where(np.isfinite(ramp), ramp, 0.0)
    # distance over [0, T] = V ramp + sign(change) a ramp^2 / 2 + V_c (T - ramp); mean = distance / T
    limited = np.isfinite(accel)
    signed_accel = np.sign(change) * np.where(limited, accel, 0.0)
    distance = V * ramp + 0.5 * signed_accel * ramp * ramp + candidate_speed * (T - ramp)
    mean_speed = np.where(T > 0, distance / np.maximum(T, 1e-300), candidate_speed)
    mean_speed = np.maximum(mean_speed, 0.0)

    turn = turn_to(candidate_heading, psi, turn_rate_now[rows][:, None])
    w_max = np.maximum(turn_rate[rows], 1e-9)[:, None]
    delay = 0.5 * envelope.roll_time
    t_end = np.minimum(delay + np.abs(turn) / w_max, T)
    t_mid = np.minimum(delay + 0.5 * np.abs(turn) / w_max, T)
    # heading reached at the phase ends (the turn may be cut by the horizon)
    signed_rate = np.where(turn < 0, -w_max, w_max)
    psi_mid = psi + signed_rate * np.maximum(t_mid - delay, 0.0)
    psi_end = psi + signed_rate * np.maximum(t_end - delay, 0.0)
    radius = mean_speed / w_max

    def arc(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Displacement along the arc from psi to theta (signed turn), after the straight delay."""
        turning = np.abs(theta - psi) > 1e-12
        ax = np.where(turning, np.where(turn < 0, -radius, radius) * (np.sin(theta) - np.sin(psi)), 0.0)
        ay = np.where(turning, np.where(turn < 0, -radius, radius) * (np.cos(psi) - np.cos(theta)), 0.0)
        lead = mean_speed * np.minimum(delay, t_end)
        return lead * np.cos(psi) + ax, lead * np.sin(psi) + ay

    mid_x, mid_y = arc(psi_mid)
    end_x, end_y = arc(psi_end)
    return t_mid, t_end, T, (mid_x, mid_y), (end_x, end_y), mean_speed, psi_end


def breach_time(rx: np.ndarray, ry: np.ndarray, vx: np.ndarray, vy: np.ndarray, length: np.ndarray,
                need2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One straight phase r(s) = r + v s, s in [0, length]: min |r(s)|^2 (closest point of approach)
    and the first s with |r(s)|^2 < need2 (inf if none; 0 if already inside)."""
    vv = vx * vx + vy * vy
    rv = rx * vx + ry * vy
    s = np.clip(np.divide(-rv, vv, out=np.zeros_like(vv), where=vv > 0.0), 0.0, length)
    px, py = rx + vx * s, ry + vy * s
    c = rx * rx + ry * ry - need2
    disc = rv * rv - vv * c
    with np.errstate(invalid="ignore", divide="ignore"):
        enter = (-rv - np.sqrt(np.maximum(disc, 0.0))) / vv
    entering = (vv > 0.0) & (disc >= 0.0) & (rv < 0.0) & (enter <= length)
    entry = np.where(c <= 0.0, 0.0, np.where(entering, enter, np.inf))
    return px * px + py * py, entry


def nearest_approach(own: tuple, owner_row: np.ndarray, dx: np.ndarray, dy: np.ndarray, vjx: np.ndarray,
                     vjy: np.ndarray, need2: np.ndarray, reciprocal: np.ndarray | None = None,
                     velocity: tuple[np.ndarray, np.ndarray] | None = None,
                     threat_turn: tuple[np.ndarray, ...] | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, K) squared nearest predicted distance over the look-ahead for every pair and candidate,
    the predicted time the distance first drops below sqrt(need2) (inf: never within T), and the
    squared distance at the end of the look-ahead.

    reciprocal (P,) marks pairs of equal class, where the other aircraft resolves the same conflict
    from its side: each takes half, so own change of path (against holding the present velocity,
    ``velocity`` per row) counts twice in the relative motion.  threat_turn = (heading, speed, turn
    rate) per pair, optionally followed by cos and sin of the heading and of heading + turn rate x
    THREAT_TURN_MEMORY (engine.traffic_of; the compiled kernel reads them, this reference
    computes the same values itself): the threat is predicted along its present turn (else straight)."""
    t_mid, t_end, T, (mid_x, mid_y), (end_x, end_y), mean_speed, psi_end = own
    o = owner_row
    tm, te, TT = t_mid[o], t_end[o], T[o]
    mx, my, ex, ey = mid_x[o], mid_y[o], end_x[o], end_y[o]
    speed = mean_speed[o]
    heading = psi_end[o]
    v3x_own, v3y_own = speed * np.cos(heading), speed * np.sin(heading)
    if reciprocal is not None and reciprocal.any():
        vx0, vy0 = velocity[0][o][:, None], velocity[1][o][:, None]
        twice = reciprocal[:, None]
        mx, my = np.where(twice, 2.0 * mx - vx0 * tm, mx), np.where(twice, 2.0 * my - vy0 * tm, my)
        ex, ey = np.where(twice, 2.0 * ex - vx0 * te, ex), np.where(twice, 2.0 * ey - vy0 * te, ey)
        v3x_own = np.where(twice, 2.0 * v3x_own - vx0, v3x_own)
        v3y_own = np.where(twice, 2.0 * v3y_own - vy0, v3y_own)
    r0x, r0y = dx[:, None], dy[:, None]
    n2 = need2[:, None]
    # the threat's displacement at the phase ends: straight at its sensed velocity, or (threat_turn)
    # along its present turn for up to THREAT_TURN_MEMORY s, then straight
    if threat_turn is None:
        vx_j, vy_j = vjx[:, None], vjy[:, None]
        j1x, j1y, j2x, j2y, j3x, j3y = vx_j * tm, vy_j * tm, vx_j * te, vy_j * te, vx_j * TT, vy_j * TT
    else:
        psi_j, speed_j, w_j = (a[:, None] for a in threat_turn[:3])   # (the trigonometry, if given, is the same)
        j1x, j1y = _threat_displacement(psi_j, speed_j, w_j, tm)
        j2x, j2y = _threat_displacement(psi_j, speed_j, w_j, te)
        j3x, j3y = _threat_displacement(psi_j, speed_j, w_j, TT)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv1 = np.where(tm > 0, 1.0 / tm, 0.0)
        inv2 = np.where(te > tm, 1.0 / (te - tm), 0.0)
        inv3 = np.where(TT > te, 1.0 / (TT - te), 0.0)
    # phase 1: chord 0 -> t_mid (roll-in delay and the first half of the turn)
    best, entry = breach_time(r0x, r0y, (mx - j1x) * inv1, (my - j1y) * inv1, tm, n2)
    # phase 2: chord t_mid -> t_end
    r1x, r1y = r0x + mx - j1x, r0y + my - j1y
    d2, e2 = breach_time(r1x, r1y, ((ex - mx) - (j2x - j1x)) * inv2, ((ey - my) - (j2y - j1y)) * inv2, te - tm, n2)
    np.minimum(best, d2, out=best)
    np.minimum(entry, tm + e2, out=entry)
    # phase 3: straight on the new heading t_end -> T
    r2x, r2y = r0x + ex - j2x, r0y + ey - j2y
    v3x, v3y = v3x_own - (j3x - j2x) * inv3, v3y_own - (j3y - j2y) * inv3
    d2, e3 = breach_time(r2x, r2y, v3x, v3y, TT - te, n2)
    np.minimum(best, d2, out=best)
    np.minimum(entry, te + e3, out=entry)
    fx, fy = r2x + v3x * (TT - te), r2y + v3y * (TT - te)
    return best, entry, fx * fx + fy * fy


@dataclass
class Violations:
    """Per (row, candidate) of a search, reduced over the row's pairs (each (rows, K))."""

    feasible: np.ndarray        # no pair predicted to breach (1 + margin)(r_i + r_j)
    conflict_cost: np.ndarray   # sum of the pair penalties + WORST_WEIGHT x the largest
    firm_violated: np.ndarray   # a breach against a threat that will not yield
    end_ratio: np.ndarray       # min over pairs of distance at the end of the look-ahead / (r_i + r_j)
    clearance: np.ndarray       # min over pairs of predicted nearest approach - (r_i + r_j)


def reduce_violations(own: tuple, owner_local: np.ndarray, starts: np.ndarray, dx: np.ndarray, dy: np.ndarray,
                      vjx: np.ndarray, vjy: np.ndarray, need: np.ndarray, separation: np.ndarray,
                      horizon: np.ndarray, firm: np.ndarray | None, reciprocal: np.ndarray | None,
                      velocity: tuple[np.ndarray, np.ndarray], threat_turn: tuple | None) -> Violations:
    """The predicted violations of every candidate (the numpy reference).  Pairs (P,) sorted by
    owner_local (rows of ``own``), ``starts`` the first pair of each row (every row has one);
    need = (1 + margin)(r_i + r_j), separation = r_i + r_j, horizon = the owner's look-ahead T.

    A pair breaches when its predicted distance drops below the margin within T; a pair already
    inside the margin cannot be kept out of it, so there a candidate must open the distance (no
    closer than now, outside the margin by the end of the look-ahead).  Its penalty grows with how
    soon and how deep: (PENALTY_OFFSET + soon)(PENALTY_OFFSET + depth), x FIRM_WEIGHT against a firm threat."""
    need2 = need * need
    approach = compiled.nearest_approach if compiled.use_compiled() else nearest_approach   # NFATC_KERNEL
    d2, entry, d2_end = approach(own, owner_local, dx, dy, vjx, vjy, need2, reciprocal, velocity, threat_turn)
    sep = separation[:, None]
    clearance = np.sqrt(d2) - sep                                      # predicted nearest approach - r_ij
    end_ratio = np.minimum.reduceat(np.sqrt(d2_end) / sep, starts, axis=0)   # where the look-ahead leaves it
    d0 = dx ** 2 + dy ** 2
    need_pairs = need[:, None]
    inside = (d0 < need2)[:, None]
    violated = np.where(inside, (d2_end < need2[:, None]) | (d2 < d0[:, None] * (1.0 - OPENING_TOLERANCE)), np.isfinite(entry))
    feasible = ~np.logical_or.reduceat(violated, starts, axis=0)
    T_pairs = horizon[:, None]
    soon = np.where(inside, 1.0, 1.0 - np.minimum(entry, T_pairs) / T_pairs)
    depth = np.where(inside, np.maximum(need_pairs - np.sqrt(d2_end), 0.0) + np.sqrt(d0)[:, None] - np.sqrt(d2),
                     np.maximum(need_pairs - np.sqrt(d2), 0.0)) / need_pairs
    penalty = np.where(violated, (PENALTY_OFFSET + soon) * (PENALTY_OFFSET + depth), 0.0)
    if firm is not None:
        firm_pairs = firm[:, None]
        penalty = penalty * np.where(firm_pairs, FIRM_WEIGHT, 1.0)
        firm_violated = np.logical_or.reduceat(violated & firm_pairs, starts, axis=0)
    else:
        firm_violated = np.zeros_like(feasible)
    conflict_cost = np.add.reduceat(penalty, starts, axis=0) + WORST_WEIGHT * np.maximum.reduceat(penalty, starts, axis=0)
    return Violations(feasible=feasible, conflict_cost=conflict_cost, firm_violated=firm_violated,
                      end_ratio=end_ratio, clearance=np.minimum.reduceat(clearance, starts, axis=0))


def _threat_displacement(heading: np.ndarray, speed: np.ndarray, turn_rate: np.ndarray,
                         t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where a threat is after t s if it keeps its present turn for THREAT_TURN_MEMORY s at most,
    then flies straight (exact arc, then line).  heading, speed, turn_rate (P, 1), t (P, K); the
    trigonometry of the arc only for the pairs whose threat is turning."""
    shape = np.broadcast_shapes(heading.shape, t.shape)
    cos_h, sin_h = np.cos(heading), np.sin(heading)
    travelled = speed * t
    x = np.broadcast_to(travelled * cos_h, shape).copy()      # straight flyers: v t
    y = np.broadcast_to(travelled * sin_h, shape).copy()
    turning = np.flatnonzero(np.abs(turn_rate[:, 0]) > 1e-9)
    if turning.size:
        h, v, w = heading[turning], speed[turning], turn_rate[turning]
        tk = np.broadcast_to(t, shape)[turning]
        final = h + w * np.minimum(tk, THREAT_TURN_MEMORY)
        sin_f, cos_f = np.sin(final), np.cos(final)
        straight = v * np.maximum(tk - THREAT_TURN_MEMORY, 0.0)
        radius = v / w
        x[turning] = radius * (sin_f - sin_h[turning]) + straight * cos_f
        y[turning] = radius * (cos_h[turning] - cos_f) + straight * sin_f
    return x, y


def _command_cost(rows: np.ndarray, cand_heading: np.ndarray, cand_speed: np.ndarray, own: tuple,
                  heading: np.ndarray, previous_heading: np.ndarray, nominal_heading: np.ndarray,
                  bearing: np.ndarray | None, nominal_speed: np.ndarray, speed: np.ndarray, turn_rate_now: np.ndarray,
                  position: np.ndarray, own_radius: np.ndarray, workspace_radius: float) -> np.ndarray:
    """The (rows, K) cost of the candidate commands of ``rows`` before their predicted violations
    (the numpy reference): distance from the field's nominal heading (and the bearing to the fix),
    from the previous command, speed away from the nominal and from the present speed, the
    preference for turning right, and leaving the sector by the end of the look-ahead (``own``: the
    candidates' own paths, _own_path)."""
    current = heading[rows][:, None]
    previous = previous_heading[rows][:, None]
    speed_nom = nominal_speed[rows][:, None]
    deviation = np.abs(wrap_angle(cand_heading - nominal_heading[rows][:, None]))
    if bearing is not None:   # anchored on the fix too: the field's nominal can swing from step to step
        deviation = NOMINAL_WEIGHT * deviation + np.abs(wrap_angle(cand_heading - bearing[rows][:, None]))
    right = turn_to(cand_heading, current, turn_rate_now[rows][:, None]) < -1e-9   # clockwise (to the right)
    cost = deviation + PREVIOUS_COMMAND_WEIGHT * np.abs(wrap_angle(cand_heading - previous)) \
        + SPEED_WEIGHT * np.abs(cand_speed - speed_nom) / np.maximum(speed_nom, 1e-12) \
        + SPEED_CHANGE_WEIGHT * np.abs(cand_speed - np.abs(speed[rows])[:, None]) / np.maximum(speed_nom, 1e-12) \
        - RIGHT_TURN_PREFERENCE * right
    # keep inside the sector: the predicted position at the end of the look-ahead
    t_mid, t_end, T, _, (end_x, end_y), mean_speed, psi_end = own
    fx = position[rows, 0][:, None] + end_x + mean_speed * (T - t_end) * np.cos(psi_end)
    fy = position[rows, 1][:, None] + end_y + mean_speed * (T - t_end) * np.sin(psi_end)
    outside = np.hypot(fx, fy) + own_radius[rows][:, None] > workspace_radius
    return cost + BOUNDARY_COST * outside


def _pairs_of(sel: np.ndarray, pair_row: np.ndarray, rows: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pairs of the rows ``sel`` (sorted indices into ``rows`` rows; pairs sorted by pair_row): their
    indices, their row as an index into sel, and the first pair of each of sel's rows."""
    wanted = np.zeros(rows, dtype=bool)
    wanted[sel] = True
    keep = np.flatnonzero(wanted[pair_row])
    remap = np.full(rows, -1, dtype=np.int64)
    remap[sel] = np.arange(sel.size)
    local = remap[pair_row[keep]]
    return keep, local, np.searchsorted(local, np.arange(sel.size))


def resolve(heading: np.ndarray, speed: np.ndarray, turn_rate_max: np.ndarray, position: np.ndarray,
            nominal_heading: np.ndarray, nominal_speed: np.ndarray, previous_heading: np.ndarray,
            envelope: RowEnvelope, horizon: np.ndarray, owner_row: np.ndarray, dx: np.ndarray, dy: np.ndarray,
            vjx: np.ndarray, vjy: np.ndarray, separation: np.ndarray, margin: float, headings: int,
            workspace_radius: float, own_radius: np.ndarray, reciprocal: np.ndarray | None = None,
            turn_rate_now: np.ndarray | None = None, replan_due: np.ndarray | None = None,
            bearing: np.ndarray | None = None,
            threat_turn: tuple[np.ndarray, ...] | None = None,
            firm: np.ndarray | None = None) -> Resolution:
    """Commands (psi_c, V_c) for M rows.  Per row: heading, |speed|, w_max at that speed, position;
    the nominal command from the field; the previous command; the look-ahead.  Per pair (sorted by
    owner_row): delta = q_i - q_j, the threat's sensed velocity, r_i + r_j, and whether the threat
    shares the avoidance (equal class, controlled)."""
    M = heading.shape[0]
    if turn_rate_now is None:
        turn_rate_now = np.zeros(M)
    out = Resolution(heading=nominal_heading.copy(), speed=nominal_speed.copy(), conflict=np.zeros(M, dtype=bool),
                     feasible=np.ones(M, dtype=bool), predicted_clearance=np.full(M, np.inf))
    if owner_row.size == 0:
        return out
    has_pairs = np.zeros(M, dtype=bool)
    has_pairs[owner_row] = True
    rows = np.flatnonzero(has_pairs)
    local = np.full(M, -1, dtype=np.int64)
    local[rows] = np.arange(rows.size)
    pair_local = local[owner_row]
    starts = np.searchsorted(pair_local, np.arange(rows.size))
    need = separation * (1.0 + margin)
    need2 = need * need
    back2 = (separation * (1.0 + margin + RETURN_MARGIN)) ** 2

    # --- first pass: is the nominal command conflict-free?  Is the previous one still? ----------------
    velocity = (np.abs(speed) * np.cos(heading), np.abs(speed) * np.sin(heading))
    approach = compiled.nearest_approach if compiled.use_compiled() else nearest_approach   # NFATC_KERNEL
    own_path = compiled.own_path if compiled.use_compiled() else _own_path                  # NFATC_KERNEL
    command_cost = compiled.command_cost if compiled.use_compiled() else _command_cost      # NFATC_KERNEL

    def nearest(sel: np.ndarray, pairs_sel: np.ndarray | slice, local_sel: np.ndarray, cand_heading: np.ndarray,
                cand_speed: np.ndarray) -> np.ndarray:
        """(pairs, K) squared nearest predicted distance of the candidates of rows[sel] (own path and
        nearest approach per element: a row's values do not depend on which other rows are asked)."""
        rows_sel = rows[sel]
        own = own_path(heading, speed, turn_rate_max, cand_heading, cand_speed, envelope, horizon, rows_sel,
                        turn_rate_now)
        d2, _, _ = approach(own, local_sel, dx[pairs_sel], dy[pairs_sel], vjx[pairs_sel], vjy[pairs_sel],
                            back2[pairs_sel], None if reciprocal is None else reciprocal[pairs_sel],
                            (velocity[0][rows_sel], velocity[1][rows_sel]),
                            None if threat_turn is None else tuple(a[pairs_sel] for a in threat_turn))
        return d2

    d2 = nearest(np.arange(rows.size), slice(None), pair_local, nominal_heading[rows][:, None], nominal_speed[rows][:, None])
    nominal_ok = np.minimum.reduceat(d2[:, 0] - back2, starts) >= 0.0
    out.predicted_clearance[rows] = np.minimum.reduceat(np.sqrt(d2[:, 0]) - separation, starts)
    out.conflict[rows[~nominal_ok]] = True
    # a resolution in progress that still keeps separation is held (commitment; no re-plan needed)
    # (every replan_due row re-plans anyway, so a held command is improved now and then); the previous
    # command is predicted only for the rows it could be held on (at 100k aircraft 9 in 10 fly the nominal)
    due = replan_due[rows] if replan_due is not None else np.zeros(rows.size, dtype=bool)
    hold = np.zeros(rows.size, dtype=bool)
    check = np.flatnonzero(~nominal_ok & ~due)
    if check.size:
        pairs_check, local_check, starts_check = _pairs_of(check, pair_local, rows.size)
        rows_check = rows[check]
        d2 = nearest(check, pairs_check, local_check, previous_heading[rows_check][:, None],
                     np.abs(speed[rows_check])[:, None])
        previous_ok = np.minimum.reduceat(d2[:, 0] - need2[pairs_check], starts_check) >= 0.0
        hold[check[previous_ok]] = True
        held = rows_check[previous_ok]
        out.heading[held] = previous_heading[held]
        out.speed[held] = np.abs(speed[held])
        clear = np.sqrt(d2[:, 0]) - separation[pairs_check]
        out.predicted_clearance[held] = np.minimum.reduceat(clear, starts_check)[previous_ok]
    replan = ~nominal_ok & ~hold
    conflicted = rows[replan]
    if conflicted.size == 0:
        return out
    nominal_ok = ~replan                     # below: the rows that need a full search are ~nominal_ok

    # --- full search over candidates for the conflicted rows ------------------------------------------
    sub_pairs = np.flatnonzero(~nominal_ok[pair_local])
    sub_local = np.full(rows.size, -1, dtype=np.int64)
    sub_local[~nominal_ok] = np.arange(conflicted.size)
    pair_sub = sub_local[pair_local[sub_pairs]]
    sub_starts = np.searchsorted(pair_sub, np.arange(conflicted.size))

    offsets = np.concatenate([np.linspace(-np.pi, np.pi, headings, endpoint=False), FINE_OFFSETS])
    nom_all = nominal_heading[:, None]

    def score(sel: np.ndarray, cand_heading: np.ndarray, cand_speed: np.ndarray):
        """Score the candidates (len(sel) x K) of the search rows ``sel`` (indices into conflicted):
        (score, feasible, predicted clearance) for each candidate."""
        rows_sel = conflicted[sel]
        if sel.size == conflicted.size:
            pairs_sel, local_sel, starts_sel = sub_pairs, pair_sub, sub_starts
        else:
            keep, local_sel, starts_sel = _pairs_of(sel, pair_sub, conflicted.size)
            pairs_sel = sub_pairs[keep]
        own = own_path(heading, speed, turn_rate_max, cand_heading, cand_speed, envelope, horizon, rows_sel,
                        turn_rate_now)
        pair_inputs = (dx[pairs_sel], dy[pairs_sel], vjx[pairs_sel], vjy[pairs_sel], need[pairs_sel],
                       separation[pairs_sel], horizon[rows_sel][local_sel],
                       None if firm is None else firm[pairs_sel],
                       None if reciprocal is None else reciprocal[pairs_sel],
                       (velocity[0][rows_sel], velocity[1][rows_sel]),
                       None if threat_turn is None else tuple(a[pairs_sel] for a in threat_turn))
        reduce = compiled.reduce_violations if compiled.use_compiled() else reduce_violations   # NFATC_KERNEL
        found = reduce(own, local_sel, starts_sel, *pair_inputs)
        feasible = found.feasible
        cost = command_cost(rows_sel, cand_heading, cand_speed, own, heading, previous_heading, nominal_heading,
                            bearing, nominal_speed, speed, turn_rate_now, position, own_radius, workspace_radius)
        # every predicted violation costs, the more the sooner and the deeper it is (a conflict far in
        # the look-ahead may still be resolved later, or by the other aircraft); a conflict-free
        # candidate always beats one with a violation
        if firm is not None:
            cost = cost + FIRM_VIOLATION_COST * found.firm_violated
        total = cost + CONFLICT_WEIGHT * found.conflict_cost + np.where(feasible, 0.0, VIOLATION_COST) \
            - ESCAPE_WEIGHT * np.where(feasible, 0.0, np.minimum(found.end_ratio, 2.0))
        return total, feasible, found.clearance

    best_score = np.full(conflicted.size, np.inf)

    def choose(sel: np.ndarray, cand_heading: np.ndarray, cand_speed: np.ndarray) -> np.ndarray:
        """Fly the best candidate of each row of ``sel`` where it beats what that row already has
        (strictly: an earlier stage wins ties); returns which rows now fly a conflict-free one."""
        total, feasible, clearance = score(sel, cand_heading, cand_speed)
        best = np.argmin(total, axis=1)
        pick = np.arange(sel.size)
        better = total[pick, best] < best_score[sel]
        best_score[sel] = np.where(better, total[pick, best], best_score[sel])
        rows_sel = conflicted[sel]
        take = rows_sel[better]
        out.heading[take] = wrap_angle(cand_heading[pick, best][better])
        out.speed[take] = cand_speed[pick, best][better]
        out.feasible[take] = feasible[pick, best][better]
        out.predicted_clearance[take] = clearance[pick, best][better]     # under the chosen command
        return out.feasible[rows_sel]

    # stage 1: every heading at the nominal speed, and the present / previous / nominal headings
    # slow and fast; stage 2, for the rows where nothing was conflict-free and a threat will not
    # yield: every heading also at the band's floor and its ceiling (the escapes from a threat that
    # does not yield are often a wide turn at a band end: without them, twice the LoS on mixed-class,
    # faulty and emergency traffic; against equal classes, which avoid too, they made no difference
    # or worse), compared with stage 1's best
    everyone = np.arange(conflicted.size)
    grid = nom_all[conflicted] + offsets[None, :]
    current = heading[conflicted][:, None]
    previous = previous_heading[conflicted][:, None]
    nom = nom_all[conflicted]
    speed_nom = nominal_speed[conflicted][:, None]
    slow = np.maximum(envelope.speed_min[conflicted], 0.0)[:, None]
    fast = envelope.speed_max[conflicted][:, None]
    first_heading = np.hstack([grid, current, previous, nom, nom, current, current, previous, previous])
    first_speed = np.hstack([np.repeat(speed_nom, offsets.size, axis=1), speed_nom, speed_nom, slow, fast, slow, fast,
                             slow, fast])
    found = choose(everyone, first_heading, first_speed)
    if firm is not None:           # stage 2 only against a threat that will not yield (see above)
        firm_rows = np.zeros(conflicted.size, dtype=bool)
        firm_rows[pair_sub[firm[sub_pairs]]] = True
        found = found | ~firm_rows
    again = np.flatnonzero(~found)
    if again.size:
        n_off = offsets.size
        choose(again, np.hstack([grid[again], grid[again]]),
               np.hstack([np.repeat(slow[again], n_off, axis=1), np.repeat(fast[again], n_off, axis=1)]))
    return out
