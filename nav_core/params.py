"""Parameters of the navigation function, the control law and the motion limits.

Owns: :class:`NFParams` (the paper's globals R_w, R_s, k, X, Y, eps, eps_w, k_phi) and
:class:`MotionLimits` (what real aircraft can do: speed band, acceleration, bank-limited turn rate, the
unicycle speed cap) and :class:`GuardParams` (the envelope controller and the liveness rules).
Both are frozen dataclasses of plain floats, in the scenario's internal units (length, seconds,
radians); nothing here knows about files or units of display.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field, replace
from typing import Any


@dataclass(frozen=True)
class NFParams:
    """Globals of the decentralised navigation function (spec: "Globals").

    workspace_radius  R_w   disc workspace centred at the origin
    sensing_radius    R_s   an agent senses others strictly closer than this
    k                 k     exponent of the potential Phi = N / (N^k + G beta)^(1/k)
    coop_threshold    X     cooperation f_i acts while G_i <= X
    coop_max          Y     f_i(0) = Y
    eps               eps   rate margin: dPhi_i/dt <= -eps U_i   (units 1/length)
    eps_omega         eps_w width of the heading-switch band for M_i
    k_phi             k_phi heading gain
    separation_buffer       added to r_i + r_j inside the field only (not to the LoS test): the
                            margin real speed and turn limits need, since the paper's guarantee
                            assumes unbounded speed (0 = the paper's field exactly)
    target_distance_scale   gamma_i = |q_i - q_di|^2 / scale^2; None = R_w (the paper).  The envelope
                            law's guidance field uses 2 R_w so gamma_i <= 1 for any target in the
                            sector: with gamma up to 4 (exit fixes across the sector) N^k swamps
                            G_i beta_i and the target's pull all but vanishes against any threat
    """

    workspace_radius: float
    sensing_radius: float
    k: float = 4.0
    coop_threshold: float = 0.3
    coop_max: float = 0.05
    eps: float = 0.004
    eps_omega: float = 0.1
    k_phi: float = 2.0
    separation_buffer: float = 0.0
    target_distance_scale: float | None = None

    @property
    def target_scale(self) -> float:
        """The length gamma_i is measured in: R_w (the paper), or target_distance_scale."""
        return self.workspace_radius if self.target_distance_scale is None else self.target_distance_scale

    def __post_init__(self) -> None:
        problems = []
        if not self.workspace_radius > 0:
            problems.append("workspace_radius must be > 0")
        if not 0 < self.sensing_radius < self.workspace_radius:
            problems.append("sensing_radius must be in (0, workspace_radius)")
        if not self.k >= 1:
            problems.append("k must be >= 1")
        if not 0 < self.coop_threshold < 1:
            problems.append("coop_threshold must be in (0, 1)")
        if not self.coop_max >= 0:
            problems.append("coop_max must be >= 0")
        if not self.eps > 0:
            problems.append("eps must be > 0")
        if not self.eps_omega > 0:
            problems.append("eps_omega must be > 0")
        if not self.k_phi > 0:
            problems.append("k_phi must be > 0")
        if self.target_distance_scale is not None and not self.target_distance_scale > 0:
            problems.append("target_distance_scale must be > 0")
        if not 0 <= self.separation_buffer < self.sensing_radius:
            problems.append("separation_buffer must be in [0, sensing_radius)")
        if problems:
            raise ValueError("; ".join(problems))

    def replace(self, **changes: Any) -> "NFParams":
        return replace(self, **changes)


@dataclass(frozen=True)
class MotionLimits:
    """What the vehicles can physically do (the flight envelope); per-aircraft values in the World
    (``World.envelope_*``, NaN = these defaults) override them row by row.

    unicycle profile: |u| <= speed_cap_factor * u_d, |w| <= turn_rate_max (bidirectional motion),
    the paper's model exactly.
    aircraft profile: speed_min <= u <= speed_max (forward only); speed rises at most
    acceleration_max and falls at most deceleration_max per second; the turn rate is bank-limited,
    |w| <= min(turn_rate_max, gravity tan(bank_angle_max) / V) (coordinated turn at true airspeed V),
    and needs roll_time seconds to go from level to the full rate (|dw/dt| <= w_max / roll_time).
    ``None`` for the aircraft band means "use the unicycle cap relative to u_d" (speed_min 0 is
    then replaced by 0.5 u_d so an aircraft never stops); ``None`` for a rate limit means unlimited;
    ``gravity`` None (unitless scenarios) means no bank rule, only turn_rate_max.
    """

    speed_cap_factor: float = 2.0
    turn_rate_max: float = 4.0
    speed_min: float | None = None
    speed_max: float | None = None
    acceleration_max: float | None = None   # aircraft profile: du/dt <= a_up (length/s^2); None = unlimited
    deceleration_max: float | None = None   # aircraft profile: -du/dt <= a_down; None = acceleration_max
    bank_angle_max: float | None = None     # rad; with gravity, w_max = g tan(bank) / V
    gravity: float | None = None            # length/s^2 (atc: 9.80665 m/s^2 in nm/s^2)
    roll_time: float = 0.0                  # s from wings level to the full turn rate (0 = instant)

    @property
    def deceleration(self) -> float | None:
        return self.acceleration_max if self.deceleration_max is None else self.deceleration_max

    def replace(self, **changes: Any) -> "MotionLimits":
        return replace(self, **changes)


@dataclass(frozen=True)
class GuardParams:
    """The envelope controller (``law = "envelope"``, the aircraft profile's default) and the
    liveness rules (both laws).

    law            "envelope": the paper's field on predicted geometry, filtered so that only
                   flyable, conflict-free (heading, speed) commands are flown; "paper": the
                   paper's law clipped to the limits (unicycle rows always fly the paper's law)
    lookahead      s; conflicts are predicted this far ahead (None: from the envelope, the time a
                   90 deg turn takes plus the reaction time, at least 120 s)
    margin         fraction of r_i + r_j added to the separation the filter keeps
    reaction_time  s added to the look-ahead (scenarios: 10 s for atc, 0 for unitless)
    headings       number of candidate headings the filter weighs (spread over +-180 deg)
    guidance_radius the shaping radius of the field that gives the nominal heading (the paper's
                   formulas with R_s -> this, on predicted geometry); None: 2 x the largest r_i + r_j
                   in range, at most R_s.  Sensing (who is in the threat set) stays R_s
    guidance_deviation  rad; aircraft: the nominal heading's turn away from the bearing to the fix is
                   softly saturated, limit tanh(turn / limit) (the field still picks the side)
    reciprocal     equal classes share a conflict: each aircraft plans as if the other takes half
                   (False: each takes all of it, as if the other held its course)
    stall_window   s over which progress toward the fix is measured for stall detection
    stall_progress a controlled aircraft that closed less than this fraction of u_d * window is stalled
    boost_time     s a stalled aircraft keeps its temporary right of way
    boost_aircraft also boost stalled aircraft-profile rows (unicycles always are); off by default:
                   a sudden right of way gives the others no time to react within the envelope
    last_resort_time  s; envelope law: an aircraft with right of way still avoids a controlled
                   aircraft of a lower class (higher number) once, at their present velocities, they
                   would breach the filter's separation within this time, i.e. when the one that
                   should have yielded has not (the rules of the air: right of way never relieves
                   anyone of avoiding a collision).  Only in the safety filter: the field and its
                   threat sets stay the paper's.  Class 0 never manoeuvres.  0: strict priority
    unable_time    s; envelope law, the same for a lower class that reported at its last step that it
                   had no conflict-free command ("unable", as a pilot tells ATC): the aircraft with
                   right of way avoids it too once, at present velocities, they would come within
                   (1 + unable_margin)(r_i + r_j) within this time.  Only in the safety filter.
                   0: never on that report (a plain crossing, where the yielder can escape, keeps
                   strict priority either way)
    unable_margin  fraction of r_i + r_j of that test
    unable_firm    an equal class that reported is treated as a threat that will not yield (it
                   cannot get out of the way): weighed as a higher class is, band-end speeds searched
    """

    law: str = "envelope"
    lookahead: float | None = None
    margin: float = 0.15
    reaction_time: float = 0.0
    headings: int = 24
    guidance_radius: float | None = None
    reciprocal: bool = False
    guidance_deviation: float = 3.14159   # rad: a soft limit (a 45 deg limit lost separation more often)
    stall_window: float = 300.0
    stall_progress: float = 0.05
    boost_time: float = 180.0
    boost_aircraft: bool = False
    last_resort_time: float = 0.0
    unable_time: float = 0.0
    unable_margin: float = 0.3
    unable_firm: bool = True

    def __post_init__(self) -> None:
        problems = []
        if self.law not in ("envelope", "paper"):
            problems.append("law must be 'envelope' or 'paper'")
        if self.lookahead is not None and not self.lookahead > 0:
            problems.append("lookahead must be > 0")
        if not 0 <= self.margin <= 2:
            problems.append("margin must be in [0, 2]")
        if not self.reaction_time >= 0:
            problems.append("reaction_time must be >= 0")
        if not 4 <= self.headings <= 180:
            problems.append("headings must be in [4, 180]")
        if self.guidance_radius is not None and not self.guidance_radius > 0:
            problems.append("guidance_radius must be > 0")
        if not 0 < self.guidance_deviation <= 3.1416:
            problems.append("guidance_deviation must be in (0, pi]")
        if not self.stall_window > 0:
            problems.append("stall_window must be > 0")
        if not 0 < self.stall_progress < 1:
            problems.append("stall_progress must be in (0, 1)")
        if not 0 <= self.last_resort_time < math.inf:
            problems.append("last_resort_time must be >= 0 and finite")
        if not 0 <= self.unable_time < math.inf:
            problems.append("unable_time must be >= 0 and finite")
        if not 0 <= self.unable_margin <= 2:
            problems.append("unable_margin must be in [0, 2]")
        if not self.boost_time > 0:
            problems.append("boost_time must be > 0")
        if problems:
            raise ValueError("; ".join(problems))

    def replace(self, **changes: Any) -> "GuardParams":
        return replace(self, **changes)


@dataclass(frozen=True)
class StepConfig:
    """Everything the engine needs besides the world: the field, the limits and the time step."""

    params: NFParams
    limits: MotionLimits = field(default_factory=MotionLimits)
    dt: float = 0.01
    guard: GuardParams = field(default_factory=GuardParams)
    neighbour_skin: float | None = None  # Verlet skin (length); None: 0.25 * R_s

    def replace(self, **changes: Any) -> "StepConfig":
        return replace(self, **changes)
