"""The flight envelope: what each row can fly, and the rate-limited execution of a command.

Owns the per-row limits (the scenario's :class:`~nav_core.params.MotionLimits`, overridden row by
row by ``World.envelope_*``), the bank-limited turn rate w_max = min(turn_rate_max, g tan(bank) / V)
of a coordinated turn at true airspeed V, and :func:`execute`, the one place where a commanded speed
and turn rate become the applied (u, w): speed band, acceleration/deceleration, turn rate and roll
rate, each binding counted.  Both laws (the paper's and the envelope controller) go through it.
Also owns the envelope arithmetic the controller and the scenario check need: the time to turn
through an angle, the time to get one separation minimum off a straight path, and the look-ahead.

Unicycle rows keep the paper's model: |u| <= speed_cap_factor u_d (either sign), |w| <=
turn_rate_max, no rate limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import MotionLimits
from .state import Profile, World


@dataclass
class RowEnvelope:
    """The limits of M rows, as arrays (M,): everything :func:`execute` and the controller need."""

    speed_min: np.ndarray      # length/s (negative for unicycles: they may reverse)
    speed_max: np.ndarray      # length/s
    accel: np.ndarray          # length/s^2 (inf = unlimited)
    decel: np.ndarray          # length/s^2 (inf = unlimited)
    bank: np.ndarray           # rad (nan = no bank rule)
    turn_cap: np.ndarray       # rad/s, the turn-rate ceiling whatever the speed
    forward_only: np.ndarray   # bool: aircraft profile
    gravity: float | None
    roll_time: float

    def turn_rate_max(self, speed: np.ndarray) -> np.ndarray:
        """w_max(V) = min(turn_rate_max, g tan(bank) / |V|) (the bank rule only with gravity and a bank)."""
        if self.gravity is None:
            return self.turn_cap
        with np.errstate(divide="ignore", invalid="ignore"):
            banked = self.gravity * np.tan(self.bank) / np.abs(speed)
        return np.where(np.isfinite(banked) & self.forward_only, np.minimum(self.turn_cap, banked), self.turn_cap)


def row_envelope(world: World, rows: np.ndarray, limits: MotionLimits) -> RowEnvelope:
    """The limits of ``rows``: per-aircraft values where set, the scenario's limits elsewhere."""
    desired = world.desired_speed[rows]
    forward_only = world.profile[rows] == Profile.AIRCRAFT
    cap = limits.speed_cap_factor * desired

    def own(name: str, default: float | None, fallback: np.ndarray | float) -> np.ndarray:
        values = getattr(world, name)[rows]
        base = np.broadcast_to(np.asarray(fallback if default is None else default, dtype=float), rows.shape)
        return np.where(np.isnan(values), base, values)

    band_low = own("envelope_speed_min", limits.speed_min, 0.5 * desired)
    band_high = own("envelope_speed_max", limits.speed_max, cap)
    accel = own("envelope_accel", limits.acceleration_max, np.inf)
    decel = own("envelope_decel", limits.deceleration, np.inf)
    bank = own("envelope_bank", limits.bank_angle_max, np.nan)
    return RowEnvelope(
        speed_min=np.where(forward_only, band_low, -cap), speed_max=np.where(forward_only, band_high, cap),
        accel=np.where(forward_only, accel, np.inf), decel=np.where(forward_only, decel, np.inf),
        bank=bank, turn_cap=np.full(rows.shape, limits.turn_rate_max), forward_only=forward_only,
        gravity=limits.gravity, roll_time=float(limits.roll_time))


@dataclass
class Executed:
    """Applied inputs and which limit bound (each (M,))."""

    u: np.ndarray
    w: np.ndarray
    speed_bound: np.ndarray    # the band or a rate limit changed the commanded speed
    turn_bound: np.ndarray     # the turn-rate or roll-rate limit changed the commanded turn rate
    at_speed_bound: np.ndarray  # the applied speed sits at an end of the band


def execute(u_command: np.ndarray, w_command: np.ndarray, previous_speed: np.ndarray,
            previous_turn_rate: np.ndarray, envelope: RowEnvelope, dt: float) -> Executed:
    """Apply the envelope to commanded (u, w): speed band, then acceleration/deceleration from the
    previous speed; turn rate within +-w_max(V) at the new speed, then the roll rate
    |dw/dt| <= w_max / roll_time from the previous turn rate."""
    scale = np.maximum(np.abs(envelope.speed_max), 1e-300)
    u = np.clip(u_command, envelope.speed_min, envelope.speed_max)
    with np.errstate(invalid="ignore"):
        u = np.clip(u, previous_speed - envelope.decel * dt, previous_speed + envelope.accel * dt)
    u = np.clip(u, envelope.speed_min, envelope.speed_max)   # a previous speed outside the band returns to it
    w_max = envelope.turn_rate_max(u)
    w = np.clip(w_command, -w_max, w_max)
    if envelope.roll_time > 0:
        roll = w_max * (dt / envelope.roll_time)
        w = np.where(envelope.forward_only, np.clip(w, previous_turn_rate - roll, previous_turn_rate + roll), w)
        w = np.clip(w, -w_max, w_max)      # the bank limit holds even when the previous rate was above it
    with np.errstate(invalid="ignore"):
        speed_bound = ~(np.abs(u - u_command) <= 1e-12 * scale)     # an infinite demand binds too
        turn_bound = ~(np.abs(w - w_command) <= 1e-12)
    at_band = envelope.forward_only & ((u <= envelope.speed_min * (1 + 1e-12)) | (u >= envelope.speed_max * (1 - 1e-12)))
    return Executed(u=u, w=w, speed_bound=speed_bound, turn_bound=turn_bound, at_speed_bound=at_band)


def turn_command(heading_error: np.ndarray, turn_rate: np.ndarray, envelope: RowEnvelope, k_phi: float,
                 dt: float) -> np.ndarray:
    """The turn-rate command toward a heading error: the error left once the present turn is rolled
    out (w roll_time / 2 for aircraft rows), times min(k_phi, 0.8 / dt) (no overshoot in one step).
    The envelope law, emergencies and the escape check all steer this way; execute bounds it."""
    roll_out = np.where(envelope.forward_only, turn_rate * (0.5 * envelope.roll_time), 0.0)
    return min(k_phi, 0.8 / dt) * (heading_error - roll_out)


# ---------------------------------------------------------------------------- envelope arithmetic
def turn_rate_at(speed: float, turn_rate_max: float, bank: float | None, gravity: float | None) -> float:
    """Scalar w_max(V) for the scenario check."""
    if gravity is None or bank is None or speed <= 0:
        return turn_rate_max
    return min(turn_rate_max, gravity * math.tan(bank) / speed)


def escape_time(speed: float, separation: float, turn_rate: float) -> float:
    """Seconds a straight flyer at ``speed`` needs to get ``separation`` off its path turning at
    ``turn_rate``: R (1 - cos w t) = s while the turn lasts (R = V / w), straight after 90 deg."""
    if turn_rate <= 0 or speed <= 0:
        return math.inf
    radius = speed / turn_rate
    if separation <= radius:
        return math.acos(1.0 - separation / radius) / turn_rate
    return (math.pi / 2) / turn_rate + (separation - radius) / speed


def required_sensing_range(own_speed: float, threat_speed: float, separation: float, turn_rate: float,
                           reaction_time: float) -> float:
    """Range at which a yielding aircraft must see a non-yielding threat closing head-on to escape
    alone: closing speed x (escape time + reaction) + the separation itself."""
    return (own_speed + threat_speed) * (escape_time(own_speed, separation, turn_rate) + reaction_time) + separation


def lookahead_time(speed: np.ndarray, turn_rate: np.ndarray, sensing_radius: float, reaction_time: float,
                   given: float | None = None) -> np.ndarray:
    """How far ahead the controller predicts, per row: a 90 deg turn at w_max plus the reaction
    time, and at least the time a head-on threat at the edge of sensing needs to arrive (R_s / 2V);
    ``given`` (the scenario's lookahead) wins."""
    speed = np.asarray(speed, dtype=float)
    if given is not None:
        return np.full(speed.shape, float(given))
    turn_rate = np.asarray(turn_rate, dtype=float)
    turn = np.where(turn_rate > 0, (np.pi / 2) / np.maximum(turn_rate, 1e-12), 0.0)
    return np.maximum(turn + reaction_time, sensing_radius / (2.0 * np.maximum(speed, 1e-12)))
