"""Seeded random traffic: scenarios for tests and benchmarks of any size.

Owns two layouts, both returning a validated :class:`~nav_core.scenario.Scenario`:
  * ``random_sector``: aircraft enter at random fixes on a ring near the sector edge and fly to exit
    fixes across the sector (the ATC picture: everybody crosses the middle).
  * ``uniform_traffic``: constant density over a disc whose radius grows with sqrt(N), random targets
    (the benchmark layout: the mean number of aircraft within R_s stays fixed as N grows).
No overlaps at t = 0 (rejection against the already placed aircraft with a tree).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from .scenario import Scenario, parse_scenario


def _place(rng: np.random.Generator, n: int, sample, min_distance: float, tries: int = 2000) -> np.ndarray:
    """n points from ``sample(k) -> (k,2)`` with pairwise distance >= min_distance (batched rejection)."""
    points = np.zeros((0, 2))
    for _ in range(tries):
        need = n - len(points)
        if need <= 0:
            break
        batch = sample(max(min(2 * need, max(64, n // 50)), 16))   # small batches: nearly sequential
        # drop candidates too close to each other (keep the first of each close pair) or to placed points
        keep = np.ones(len(batch), dtype=bool)
        close = cKDTree(batch).query_pairs(min_distance, output_type="ndarray")
        keep[close[:, 1]] = False
        if len(points):
            dist, _ = cKDTree(points).query(batch, k=1)
            keep &= dist >= min_distance
        points = np.vstack([points, batch[keep][:need]])
    if len(points) < n:
        raise ValueError(f"could not place {n} aircraft {min_distance:g} apart; lower the density")
    return points


def random_sector(n: int = 50, seed: int = 1, sector_radius: float = 60.0, sensing_range: float = 20.0,
                  radius: float = 2.5, speed_kt: float = 450.0, speed_spread_kt: float = 30.0,
                  priorities: tuple[int, ...] = (1,), on_arrival: str = "exit", name: str | None = None,
                  duration: float = 3600.0) -> Scenario:
    """Entry fixes in the band 0.35..0.9 R_w, exit fixes on the ring at 0.85 R_w, 90..270 deg further round."""
    rng = np.random.default_rng(seed)
    ring = 0.85 * sector_radius

    def on_ring(k: int) -> np.ndarray:
        angle = rng.uniform(0, 2 * math.pi, k)
        r = rng.uniform(0.35, 0.9, k) * sector_radius   # a wide band, so dense sectors still fit
        return np.column_stack([r * np.cos(angle), r * np.sin(angle)])

    # entry fixes 1.5 separation minima apart: much closer, two aircraft meeting head-on at entry
    # cannot turn away in time (and no controller could help)
    start = _place(rng, n, on_ring, 3 * radius)
    start_angle = np.arctan2(start[:, 1], start[:, 0])
    exit_angle = start_angle + math.pi + rng.uniform(-math.pi / 2, math.pi / 2, n)
    target = np.column_stack([ring * np.cos(exit_angle), ring * np.sin(exit_angle)])
    bearing = np.degrees(np.arctan2(target[:, 0] - start[:, 0], target[:, 1] - start[:, 1])) % 360  # from north
    speed = speed_kt + rng.uniform(-speed_spread_kt, speed_spread_kt, n)
    prio = rng.choice(np.asarray(priorities), n)
    aircraft = [dict(callsign=f"RND{i + 1:04d}", x=round(float(start[i, 0]), 3), y=round(float(start[i, 1]), 3),
                     heading=round(float(bearing[i]), 2), speed=round(float(speed[i]), 1), radius=radius,
                     priority=int(prio[i]), target=dict(x=round(float(target[i, 0]), 3), y=round(float(target[i, 1]), 3)),
                     arrival_radius=max(2.0, 2 * radius), on_arrival=on_arrival) for i in range(n)]
    return parse_scenario(dict(
        name=name or f"sector_random_{n}", units="atc", profile="aircraft",
        description=f"{n} aircraft, seed {seed}: random entry/exit fixes in a {sector_radius:g} nm sector",
        sector_radius=sector_radius, sensing_range=sensing_range, dt=1.0, duration=duration,
        limits=dict(speed_min=round(0.4 * speed_kt), speed_max=round(1.25 * speed_kt), turn_rate_max=3.0),
        aircraft=aircraft))


def uniform_traffic(n: int, seed: int = 1, neighbours: float = 10.0, sensing_range: float = 3.0,
                    radius: float = 0.5, speed: float = 1.0, dt: float = 0.05,
                    priorities: tuple[int, ...] = (1,), profile: str = "aircraft") -> Scenario:
    """Constant density: ``neighbours`` aircraft within R_s on average, whatever n."""
    rng = np.random.default_rng(seed)
    density = neighbours / (math.pi * sensing_range ** 2)
    disc = math.sqrt(n / (math.pi * density))
    sector = disc + 2 * sensing_range

    def in_disc(k: int) -> np.ndarray:
        r = disc * np.sqrt(rng.uniform(0, 1, k))
        a = rng.uniform(0, 2 * math.pi, k)
        return np.column_stack([r * np.cos(a), r * np.sin(a)])

    start = _place(rng, n, in_disc, 2 * radius + 0.2)
    target = in_disc(n)
    arrival = 1.0
    aircraft = [dict(callsign=f"U{i:06d}", x=float(start[i, 0]), y=float(start[i, 1]),
                     heading=float(rng.uniform(0, 360)), speed=speed, radius=radius,
                     priority=int(rng.choice(np.asarray(priorities))), arrival_radius=arrival, on_arrival="hold",
                     target=dict(x=float(target[i, 0]), y=float(target[i, 1]))) for i in range(n)]
    return parse_scenario(dict(
        name=f"uniform_{n}", units="unitless", profile=profile, sector_radius=sector, sensing_range=sensing_range,
        dt=dt, duration=100.0, controller=dict(eps=0.8 * 2 * arrival / sector ** 2),
        description=f"{n} aircraft at constant density ({neighbours:g} within R_s), seed {seed}",
        aircraft=aircraft))
