"""Parameters of the navigation function, the control law and the motion limits.

Owns: :class:`NFParams` (the paper's globals R_w, R_s, k, X, Y, eps, eps_w, k_phi) and
:class:`MotionLimits` (what real aircraft can do: speed band, turn rate, the unicycle speed cap).
Both are frozen dataclasses of plain floats, in the scenario's internal units (length, seconds,
radians); nothing here knows about files or units of display.
"""

from __future__ import annotations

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
        if not 0 <= self.separation_buffer < self.sensing_radius:
            problems.append("separation_buffer must be in [0, sensing_radius)")
        if problems:
            raise ValueError("; ".join(problems))

    def replace(self, **changes: Any) -> "NFParams":
        return replace(self, **changes)


@dataclass(frozen=True)
class MotionLimits:
    """What the vehicles can physically do; applied after the law, and counted when they bind.

    unicycle profile: |u| <= speed_cap_factor * u_d, |w| <= turn_rate_max (bidirectional motion).
    aircraft profile: speed_min <= u <= speed_max (forward only), |w| <= turn_rate_max.
    Speeds are absolute (length/s); ``None`` for the aircraft band means "use the unicycle cap
    relative to u_d" (speed_min 0 is then replaced by 0.5 u_d so an aircraft never stops).
    acceleration_max bounds how fast an aircraft's speed may change from one step to the next.
    """

    speed_cap_factor: float = 2.0
    turn_rate_max: float = 4.0
    speed_min: float | None = None
    speed_max: float | None = None
    acceleration_max: float | None = None   # aircraft profile: |du/dt| (length/s^2); None = unlimited

    def replace(self, **changes: Any) -> "MotionLimits":
        return replace(self, **changes)


@dataclass(frozen=True)
class StepConfig:
    """Everything the engine needs besides the world: the field, the limits and the time step."""

    params: NFParams
    limits: MotionLimits = field(default_factory=MotionLimits)
    dt: float = 0.01
    neighbour_skin: float | None = None  # Verlet skin (length); None: 0.25 * R_s

    def replace(self, **changes: Any) -> "StepConfig":
        return replace(self, **changes)
