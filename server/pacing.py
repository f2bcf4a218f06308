"""Real-time pacing of the runner and the measurement of what a step costs.

Owns :class:`Pacer` (wall time -> sim time at a speed, never more than LAG_LIMIT behind),
:class:`StepMeter` and its :class:`RunnerStats` (step ms, us per agent-step, achieved real-time factor).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

LAG_LIMIT = 1.0                 # wall seconds the runner may fall behind before dropping time
MAX_DUE = 100_000               # steps handed out at once (the runner re-reads the clock after MAX_BATCH_WALL)


class Pacer:
    """Maps wall time to sim time (sim = anchor_sim + (wall - anchor_wall) x speed)."""

    def __init__(self) -> None:
        self.anchor_wall = time.monotonic()
        self.anchor_sim = 0.0
        self.last_clamp = -math.inf
        self.timeline = 0           # bumped on every re-anchor, so a running batch knows to stop

    def anchor(self, sim_time: float) -> None:
        self.anchor_wall, self.anchor_sim = time.monotonic(), sim_time
        self.timeline += 1

    def due(self, sim_time: float, dt: float, speed: float, now: float) -> tuple[int, float]:
        """(steps due now, wall seconds until the next one is due when none is)."""
        backlog = self.anchor_sim + (now - self.anchor_wall) * speed - sim_time
        limit = LAG_LIMIT * speed
        if backlog > limit + dt:
            self.anchor_wall, self.anchor_sim = now, sim_time + limit   # drop the excess
            self.last_clamp = now
            backlog = limit
        if not (math.isfinite(backlog) and dt > 0 and math.isfinite(dt) and speed > 0):
            self.anchor_wall, self.anchor_sim = now, sim_time      # nothing sensible to catch up: start over
            return 0, 0.01
        if backlog + 1e-9 * dt >= dt:
            return int(min(math.floor(backlog / dt + 1e-9), MAX_DUE)), 0.0
        return 0, min((dt - backlog) / speed, 1.0)


@dataclass(frozen=True)
class RunnerStats:
    step_ms: float | None = None            # moving average of one Simulation.step()
    us_per_agent_step: float | None = None
    snapshot_ms: float | None = None        # moving average of building one snapshot
    steps_per_second: float | None = None   # achieved, over the last few seconds of wall time
    achieved_rtf: float | None = None       # sim seconds per wall second, same window
    window: float = 0.0                     # wall seconds the achieved figures cover
    last_clamp: float = -math.inf           # monotonic time the pacer last dropped time


class StepMeter:
    """Moving averages of step cost and the achieved rate (written by one thread only)."""

    ALPHA = 0.1

    def __init__(self) -> None:
        self.stats = RunnerStats()
        self._samples: deque[tuple[float, float, int]] = deque()
        self._window = 2.0

    def restart(self, dt: float, speed: float | None) -> None:
        self._samples.clear()
        self._window = max(2.0, 3.0 * dt / speed) if speed else 2.0
        self.stats = RunnerStats(step_ms=self.stats.step_ms, us_per_agent_step=self.stats.us_per_agent_step,
                                 snapshot_ms=self.stats.snapshot_ms, last_clamp=self.stats.last_clamp)

    def record(self, step_s: float, snapshot_s: float, agents: int, sim_time: float, step: int,
               last_clamp: float) -> None:
        now = time.monotonic()
        old = self.stats

        def ema(previous: float | None, value: float) -> float:
            return value if previous is None else previous + self.ALPHA * (value - previous)

        step_ms = ema(old.step_ms, 1e3 * step_s)
        self._samples.append((now, sim_time, step))
        while len(self._samples) > 2 and now - self._samples[1][0] >= self._window:
            self._samples.popleft()
        first = self._samples[0]
        span = now - first[0]
        rate = rtf = None
        if span > 0.2:
            rate, rtf = (step - first[2]) / span, (sim_time - first[1]) / span
        self.stats = RunnerStats(step_ms=step_ms, us_per_agent_step=1e3 * step_ms / agents if agents else None,
                                 snapshot_ms=ema(old.snapshot_ms, 1e3 * snapshot_s), steps_per_second=rate,
                                 achieved_rtf=rtf, window=span, last_clamp=last_clamp)
