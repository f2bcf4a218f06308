"""Seeded random traffic: scenarios for tests and benchmarks of any size.

Owns the layouts below, every one returning a validated :class:`~nav_core.scenario.Scenario` (built
with :func:`~nav_core.scenario.parse_scenario`) and deterministic for its arguments (a given seed
gives the same scenario, on any machine):
  * ``random_sector``: aircraft enter at random fixes on a ring near the sector edge and fly to exit
    fixes across the sector (the ATC picture: everybody crosses the middle).
  * ``uniform_traffic``: constant density over a disc whose radius grows with sqrt(N), random targets
    (the benchmark layout: the mean number of aircraft within R_s stays fixed as N grows).
  * ``faulty_sector``: ``random_sector`` plus faulty crossers (class 0, no target) flying straight
    lines through the sector from its edge.
  * ``emergency_sector``: ``random_sector`` plus scheduled mid-run emergencies (scenario ``events``).
  * ``dense_traffic``: matched traffic at a fixed density: every aircraft on its own entry-exit chord,
    nobody in conflict within the first minute when flying straight.
  * ``matched_traffic``: the matched layout shared with the BlueSky comparison (60 sqrt(N/50) nm
    sector, fixes on the ring R - 5 nm, 250..450 kt, exit within 5 nm of the fix).
  * ``holding_scene`` / ``holding_aircraft``: the paper's random scene of agents that hold at their
    targets (unitless unicycles; the same picture scaled to ATC units with the aircraft profile).
  * ``antipodal_circle`` / ``crossing_pair``: deterministic symmetric encounters.
and :func:`with_envelope`, which gives any ATC scenario one of the named flight envelopes of
:data:`ENVELOPES` (and a controller law), and :func:`with_classes`, which re-deals the controlled
aircraft among priority classes in given shares.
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
                  duration: float = 3600.0, clear_seconds: float = 0.0) -> Scenario:
    """Entry fixes in the band 0.35..0.9 R_w, exit fixes on the ring at 0.85 R_w, 90..270 deg further round.

    clear_seconds > 0: no two aircraft are predicted within one separation minimum (2 radius) of each
    other within that time flying straight from their entries (an aircraft in such a pair draws a
    new entry fix), so no encounter starts already lost."""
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
    for _ in range(200 if clear_seconds > 0 else 0):
        velocity = _atc_velocity(bearing, speed)
        reach = 3 * radius + 2.0 * (speed_kt + speed_spread_kt) / 3600.0 * clear_seconds
        pairs = cKDTree(start).query_pairs(reach, output_type="ndarray")
        bad = pairs[_in_conflict(start[pairs[:, 0]] - start[pairs[:, 1]], velocity[pairs[:, 0]] - velocity[pairs[:, 1]],
                                 3 * radius, 2 * radius, clear_seconds)] if len(pairs) else pairs
        if not len(bad):
            break
        redo = np.unique(bad[:, 1])
        keep = np.ones(n, dtype=bool)
        keep[redo] = False
        fresh = on_ring(4 * redo.size)
        dist, _ = cKDTree(start[keep]).query(fresh, k=1)
        fresh = fresh[dist >= 3 * radius][:redo.size]
        start[redo[:len(fresh)]] = fresh
        angle = np.arctan2(start[redo, 1], start[redo, 0]) + math.pi + rng.uniform(-math.pi / 2, math.pi / 2, redo.size)
        target[redo] = np.column_stack([ring * np.cos(angle), ring * np.sin(angle)])
        bearing = np.degrees(np.arctan2(target[:, 0] - start[:, 0], target[:, 1] - start[:, 1])) % 360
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


# --------------------------------------------------------------------------- flight envelopes
RATE_FIELDS = ("turn_rate_max", "acceleration_max", "deceleration_max", "bank_angle_max", "roll_time")
ENVELOPES: dict[str, dict[str, float | str]] = {
    # the schema's ATC defaults (an airliner's: 1 kt/s up, 1.5 kt/s down, bank 25 deg, <= 3 deg/s, roll-in 5 s)
    "default": {},
    # a sluggish aircraft: half the speed-change rates, at most 1.5 deg/s (bank and roll-in as default)
    "tight": dict(turn_rate_max=1.5, acceleration_max=0.5, deceleration_max=0.5),
    # what the product flew before the envelope work: instant speed changes, 3 deg/s at any speed
    "legacy": dict(acceleration_max="unlimited", deceleration_max="unlimited", bank_angle_max="unlimited",
                   turn_rate_max=3.0, roll_time=0.0),
}


def with_envelope(scenario: Scenario, envelope: str = "default", law: str | None = None) -> Scenario:
    """The scenario with the rate limits of ``ENVELOPES[envelope]`` (ATC scenarios only: the rate
    fields of ``limits`` are replaced, the speed band is kept; a unitless scenario keeps its limits)
    and, when given, ``controller.law`` set to ``law``.  Re-validated."""
    if envelope not in ENVELOPES:
        raise ValueError(f"unknown envelope {envelope!r} (known: {', '.join(ENVELOPES)})")
    data = scenario.model_dump(mode="json", exclude_none=True)
    if scenario.units == "atc":
        limits = {key: value for key, value in data.get("limits", {}).items() if key not in RATE_FIELDS}
        limits.update(ENVELOPES[envelope])
        data["limits"] = limits
    if law is not None:
        data.setdefault("controller", {})["law"] = law
    return parse_scenario(data)


def with_classes(scenario: Scenario, shares: dict[int, float], seed: int) -> Scenario:
    """The scenario with its controlled aircraft (mode normal) re-dealt among the classes of
    ``shares`` ({class >= 1: share}, shares > 0, normalised): exact counts by the largest remainder
    of share x count, dealt to a seeded random permutation of the aircraft (stream [seed, 0xC1]).
    Class-0 entities (faulty, emergency, obstacles) keep theirs.  Re-validated."""
    if not shares or any(int(c) < 1 for c in shares) or any(not (v > 0) for v in shares.values()):
        raise ValueError("classes: every class must be >= 1 with a share > 0")
    data = scenario.model_dump(mode="json", exclude_none=True)
    controlled = np.flatnonzero([a.get("mode", "normal") == "normal" for a in data["aircraft"]])
    classes = np.array(sorted(int(c) for c in shares))
    weight = np.array([float(shares[c]) for c in sorted(shares, key=int)])
    ideal = weight / weight.sum() * controlled.size
    counts = np.floor(ideal).astype(np.int64)
    short = controlled.size - int(counts.sum())
    counts[np.argsort(-(ideal - counts), kind="stable")[:short]] += 1
    dealt = np.repeat(classes, counts)
    order = np.random.default_rng([seed, 0xC1]).permutation(controlled.size)
    for row, priority in zip(controlled[order].tolist(), dealt.tolist()):
        data["aircraft"][row]["priority"] = int(priority)
    return parse_scenario(data)


# --------------------------------------------------------------------------- helpers
def _bearing(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """ATC heading (deg clockwise from north) of the vector (dx, dy)."""
    return np.degrees(np.arctan2(dx, dy)) % 360.0


def _atc_velocity(heading_deg: np.ndarray, speed_kt: np.ndarray) -> np.ndarray:
    """(vx, vy) in nm/s of ATC headings and speeds in kt."""
    h = np.radians(np.asarray(heading_deg, dtype=float))
    v = np.asarray(speed_kt, dtype=float) / 3600.0
    return np.column_stack([v * np.sin(h), v * np.cos(h)])


def closest_approach(dp: np.ndarray, dv: np.ndarray, horizon: float) -> np.ndarray:
    """Smallest distance within [0, horizon] of pairs with relative positions ``dp`` and relative
    velocities ``dv`` (both (k, 2)) flying straight: the predicted closest approach."""
    dp, dv = np.atleast_2d(dp), np.atleast_2d(dv)
    vv = np.einsum("ij,ij->i", dv, dv)
    pv = np.einsum("ij,ij->i", dp, dv)
    t = np.clip(np.divide(-pv, vv, out=np.zeros_like(vv), where=vv > 0), 0.0, horizon)
    return np.hypot(dp[:, 0] + dv[:, 0] * t, dp[:, 1] + dv[:, 1] * t)


def _aircraft_state(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (nm/s) at t = 0 of an ATC scenario's aircraft."""
    position = np.array([[a.x, a.y] for a in scenario.aircraft], dtype=float).reshape(-1, 2)
    velocity = _atc_velocity([a.heading for a in scenario.aircraft], [a.speed for a in scenario.aircraft])
    return position, velocity.reshape(-1, 2)


def _sector_data(scenario: Scenario) -> dict:
    return scenario.model_dump(mode="json", exclude_none=True)


# --------------------------------------------------------------------------- faulty crossers
def faulty_sector(n: int = 40, seed: int = 1, crossers: int | None = None, sector_radius: float = 60.0,
                  sensing_range: float = 20.0, radius: float = 2.5,
                  crosser_speed_kt: tuple[float, float] = (400.0, 500.0), clear_time: float = 60.0, priorities: tuple[int, ...] = (1,), duration: float = 1500.0,
                  name: str | None = None) -> Scenario:
    """``random_sector(n, seed)`` plus 2..4 (or ``crossers``) faulty aircraft: class 0, mode faulty,
    no target, flying straight lines through the sector at 400..500 kt.

    Each crosser starts at the edge (|q| = R_w - r - 0.5) heading for a random point within 0.5 R_w of
    the centre, so its line crosses the sector.  Rejection keeps every start fair: at least 3 r
    (1.5 separation minima, the entry rule of ``random_sector``) from every aircraft and crosser, and
    no pair with a crosser predicted to come within 2 r within ``clear_time`` seconds when everyone
    flies straight at the initial velocities (an encounter no controller could resolve); the same
    holds between the aircraft themselves (``random_sector``'s ``clear_seconds`` = ``clear_time``)."""
    base = random_sector(n, seed, sector_radius=sector_radius, sensing_range=sensing_range, radius=radius,
                         priorities=priorities, on_arrival="exit", duration=duration, clear_seconds=clear_time)
    rng = np.random.default_rng([seed, 0xFA])
    count = int(rng.integers(2, 5)) if crossers is None else int(crossers)
    position, velocity = _aircraft_state(base)
    edge = sector_radius - radius - 0.5
    added = []
    for index in range(count):
        for _ in range(10_000):
            angle = rng.uniform(0, 2 * math.pi)
            start = edge * np.array([math.cos(angle), math.sin(angle)])
            aim_r, aim_a = 0.5 * sector_radius * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            aim = aim_r * np.array([math.cos(aim_a), math.sin(aim_a)])
            heading = float(_bearing(aim[0] - start[0], aim[1] - start[1]))
            speed = float(rng.uniform(*crosser_speed_kt))
            v = _atc_velocity([heading], [speed])[0]
            dp, dv = start - position, v - velocity
            if np.all(np.hypot(dp[:, 0], dp[:, 1]) >= 3 * radius) and \
                    np.all(closest_approach(dp, dv, clear_time) >= 2 * radius):
                break
        else:
            raise ValueError(f"could not place faulty crosser {index + 1} of {count}; lower the traffic")
        position, velocity = np.vstack([position, start]), np.vstack([velocity, v])
        added.append(dict(callsign=f"FLT{index + 1:02d}", x=float(start[0]), y=float(start[1]), heading=heading,
                          speed=round(speed, 1), radius=radius, priority=0, mode="faulty"))
    data = _sector_data(base)
    data["aircraft"] += added
    data["name"] = name or f"faulty_{n}_s{seed}"
    data["description"] = f"{base.description}; {count} faulty crossers (class 0, straight, no target)"
    return parse_scenario(data)


# --------------------------------------------------------------------------- scheduled emergencies
def emergency_sector(n: int = 40, seed: int = 1, emergencies: int | None = None,
                     window: tuple[float, float] = (60.0, 600.0), sector_radius: float = 60.0,
                     sensing_range: float = 20.0, radius: float = 2.5, priorities: tuple[int, ...] = (1,),
                     duration: float = 1500.0, name: str | None = None, clear_seconds: float = 60.0) -> Scenario:
    """``random_sector(n, seed)`` plus 1..3 (or ``emergencies``) scheduled emergencies: scenario
    events {t, callsign, priority: 0, mode: emergency} at t uniform in ``window`` (s).  The start is
    fair as in the other families: no pair predicted within 2 r within ``clear_seconds``.

    Each event picks, among the aircraft not yet picked, one whose straight flight to its exit fix
    takes at least t + 60 s, so it is still flying when its emergency starts (a random one, not the
    longest); the events are listed in time order."""
    base = random_sector(n, seed, sector_radius=sector_radius, sensing_range=sensing_range, radius=radius,
                         priorities=priorities, on_arrival="exit", duration=duration, clear_seconds=clear_seconds)
    rng = np.random.default_rng([seed, 0xE])
    count = int(rng.integers(1, 4)) if emergencies is None else int(emergencies)
    flight = np.array([math.hypot(a.target.x - a.x, a.target.y - a.y) / (a.speed / 3600.0) for a in base.aircraft])
    chosen: set[int] = set()
    events = []
    for index in range(count):
        for _ in range(1000):
            t = round(float(rng.uniform(*window)), 1)
            candidates = [i for i in np.flatnonzero(flight >= t + 60.0) if i not in chosen]
            if candidates:
                break
        else:
            raise ValueError("no aircraft flies long enough for an emergency in the window")
        pick = int(rng.choice(candidates))
        chosen.add(pick)
        events.append(dict(t=t, callsign=base.aircraft[pick].callsign, priority=0, mode="emergency"))
    data = _sector_data(base)
    data["events"] = sorted(events, key=lambda e: e["t"])
    data["name"] = name or f"emergency_{n}_s{seed}"
    data["description"] = f"{base.description}; {count} scheduled emergencies"
    return parse_scenario(data)


# --------------------------------------------------------------------------- dense matched traffic
DENSE_DENSITY = 7.0e-3   # aircraft per nm^2 over the sector disc (~7 per 1000 nm^2; ~9 others within 20 nm)


def dense_radius(n: int, density: float = DENSE_DENSITY) -> float:
    """Sector radius holding n aircraft at ``density`` per unit area: sqrt(n / (pi density))."""
    return math.sqrt(n / (math.pi * density))


def dense_traffic(n: int = 200, seed: int = 1, density: float = DENSE_DENSITY, sensing_range: float = 20.0,
                  radius: float = 2.5, speed_kt: tuple[float, float] = (420.0, 480.0), min_distance: float = 7.5,
                  clear_time: float = 60.0, duration: float | None = None, name: str | None = None) -> Scenario:
    """Dense matched traffic: n aircraft at ``density`` in a sector of radius sqrt(n / (pi density))
    (60 nm ~ 79 aircraft, 95 nm at 200, 213 nm at 1000), class 1, exit on arrival.

    Every aircraft has its own entry-exit chord: entry and exit fixes on the ring at 0.9 R_w, the
    exit 90..270 deg further round; it starts at a uniform fraction 0..0.75 along its chord, heading
    along it to the exit fix, at 420..480 kt.  Rejection (batched, with a tree; a rejected aircraft
    gets a whole new chord): every start at least ``min_distance`` (7.5 nm) from every other, and no
    pair predicted to come within 2 r (one separation minimum) within ``clear_time`` (60 s) when
    flying straight at the initial velocities.  Duration: 600 s up to 200 aircraft, 300 s beyond
    (``duration`` overrides)."""
    rng = np.random.default_rng([seed, n, 0xD])
    sector = dense_radius(n, density)
    pos, exit_fix, speed = _chord_starts(rng, n, 0.9 * sector, speed_kt, radius, min_distance, clear_time)
    if len(pos) < n:
        raise ValueError(f"could not place {n} aircraft at density {density:g}; lower the density")
    heading = _bearing(exit_fix[:, 0] - pos[:, 0], exit_fix[:, 1] - pos[:, 1])
    aircraft = [dict(callsign=f"DNS{i + 1:04d}", x=float(pos[i, 0]), y=float(pos[i, 1]), heading=float(heading[i]),
                     speed=float(speed[i]), radius=radius, priority=1,
                     target=dict(x=float(exit_fix[i, 0]), y=float(exit_fix[i, 1])),
                     arrival_radius=max(2.0, 2 * radius), on_arrival="exit") for i in range(n)]
    mean_speed = 0.5 * (speed_kt[0] + speed_kt[1])
    return parse_scenario(dict(
        name=name or f"dense_{n}_s{seed}", units="atc", profile="aircraft",
        description=(f"{n} aircraft, seed {seed}: matched chords at {density * 1000:g} per 1000 nm^2 in a "
                     f"{sector:.1f} nm sector, starts >= {min_distance:g} nm apart, "
                     f"no conflict within {clear_time:g} s"),
        sector_radius=sector, sensing_range=sensing_range, dt=1.0,
        duration=duration if duration is not None else (600.0 if n <= 200 else 300.0),
        limits=dict(speed_min=round(0.4 * mean_speed), speed_max=round(1.25 * mean_speed)),
        aircraft=aircraft))


def _in_conflict(dp: np.ndarray, dv: np.ndarray, min_distance: float, separation: float, horizon: float) -> np.ndarray:
    """Pairs closer than min_distance now, or predicted within ``separation`` within ``horizon``."""
    return (np.hypot(dp[:, 0], dp[:, 1]) < min_distance) | (closest_approach(dp, dv, horizon) < separation)


def _chord_starts(rng: np.random.Generator, n: int, ring: float, speed_kt: tuple[float, float], radius: float,
                  min_distance: float, clear_time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Up to n (start, exit fix, speed kt) on their own entry-exit chords of the ring of radius ``ring``.

    Entry and exit fixes on the ring, the exit 90..270 deg further round; the start at a uniform
    fraction 0..0.75 along the chord, heading along it, at a speed uniform in ``speed_kt``.
    Rejection (batched, with a tree; a rejected aircraft gets a whole new chord): every start at
    least ``min_distance`` from every other, and no pair predicted within 2 ``radius`` within
    ``clear_time`` s when flying straight at the initial velocities.  Fewer than n rows when the
    ring is too crowded (the caller raises)."""
    v_max = speed_kt[1] / 3600.0
    reach = max(min_distance, 2 * radius + 2 * v_max * clear_time)   # farther apart: no conflict possible
    pos = np.zeros((0, 2))
    vel = np.zeros((0, 2))
    exit_fix = np.zeros((0, 2))
    speed = np.zeros(0)
    for _ in range(5000):
        need = n - len(pos)
        if need <= 0:
            break
        k = max(min(2 * need, max(64, n // 20)), 16)
        a = rng.uniform(0, 2 * math.pi, k)
        b = a + math.pi + rng.uniform(-math.pi / 2, math.pi / 2, k)
        entry = ring * np.column_stack([np.cos(a), np.sin(a)])
        out = ring * np.column_stack([np.cos(b), np.sin(b)])
        chord = out - entry
        start = entry + rng.uniform(0, 0.75, k)[:, None] * chord
        s = rng.uniform(*speed_kt, k)
        v = chord / np.hypot(chord[:, 0], chord[:, 1])[:, None] * (s / 3600.0)[:, None]
        keep = np.ones(k, dtype=bool)
        # within the batch: drop the second of every pair too close or in conflict
        pairs = cKDTree(start).query_pairs(reach, output_type="ndarray")
        if pairs.size:
            i, j = pairs[:, 0], pairs[:, 1]
            bad = _in_conflict(start[i] - start[j], v[i] - v[j], min_distance, 2 * radius, clear_time)
            keep[j[bad]] = False
        # against the aircraft already placed
        if len(pos):
            hits = cKDTree(pos).query_ball_point(start, reach)
            lengths = np.fromiter((len(h) for h in hits), dtype=np.int64, count=k)
            if lengths.sum():
                cand = np.repeat(np.arange(k), lengths)
                other = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits if h])
                bad = _in_conflict(start[cand] - pos[other], v[cand] - vel[other], min_distance, 2 * radius,
                                   clear_time)
                keep[cand[bad]] = False
        # kept candidates are only checked against each other within this batch, so take them all
        # or, if more than needed, the first ones (a subset of a conflict-free set is conflict-free)
        take = np.flatnonzero(keep)[:need]
        pos, vel = np.vstack([pos, start[take]]), np.vstack([vel, v[take]])
        exit_fix, speed = np.vstack([exit_fix, out[take]]), np.concatenate([speed, s[take]])
    return pos, exit_fix, speed


# --------------------------------------------------------------------------- matched traffic
MATCHED_REFERENCE_AIRCRAFT = 50     # 60 nm sector at 50 aircraft; the radius grows with sqrt(n)
MATCHED_REFERENCE_RADIUS = 60.0     # nm


def matched_radius(n_aircraft: int) -> float:
    """The matched-traffic sector radius: 60 sqrt(n / 50) nm (constant density, ~4.4 per 1000 nm^2)."""
    return MATCHED_REFERENCE_RADIUS * math.sqrt(n_aircraft / MATCHED_REFERENCE_AIRCRAFT)


def matched_traffic(n_aircraft: int, seed: int, *, sector_radius: float | None = None, fix_inset: float = 5.0,
                    speed_kt: tuple[float, float] = (250.0, 450.0), radius: float = 2.5,
                    arrival_radius: float = 5.0, min_distance: float = 7.5, clear_time: float = 60.0,
                    sensing_range: float = 20.0, priorities: tuple[int, ...] = (1,),
                    duration: float | None = None, name: str | None = None) -> Scenario:
    """Matched traffic (the layout shared with the BlueSky comparison, bench/vs_bluesky.py).

    A circular sector of radius 60 sqrt(n / 50) nm (``sector_radius`` overrides); entry and exit
    fixes on the ring R - ``fix_inset`` (5 nm), the exit 90..270 deg further round; every aircraft
    starts on its own entry-exit chord (a uniform fraction 0..0.75 along it) heading for its exit
    fix at a speed uniform in 250..450 kt; starts at least 7.5 nm apart and no pair predicted in
    LoS (closer than 2 r = 5 nm: radius 2.5 nm each) within 60 s flying straight; removed within
    5 nm of the fix (on_arrival exit, arrival_radius 5).  Classes drawn from ``priorities`` (all
    class 1 by default).  Speed band 0.4 x the lowest to 1.25 x the highest speed.  Duration: the
    slowest straight flight to the fix plus 50 %, rounded up to a minute (``duration`` overrides).
    Deterministic for (n_aircraft, seed, the other arguments)."""
    if n_aircraft < 1:
        raise ValueError("n_aircraft must be >= 1")
    rng = np.random.default_rng([seed, n_aircraft, 0x4D])
    sector = matched_radius(n_aircraft) if sector_radius is None else float(sector_radius)
    ring = sector - fix_inset
    if ring <= radius:
        raise ValueError(f"sector_radius {sector:g} leaves no ring for the fixes (fix_inset {fix_inset:g})")
    pos, exit_fix, speed = _chord_starts(rng, n_aircraft, ring, speed_kt, radius, min_distance, clear_time)
    if len(pos) < n_aircraft:
        raise ValueError(f"could not place {n_aircraft} aircraft in a {sector:g} nm sector; lower the count")
    heading = _bearing(exit_fix[:, 0] - pos[:, 0], exit_fix[:, 1] - pos[:, 1])
    prio = rng.choice(np.asarray(priorities), n_aircraft)
    flight = np.hypot(*(exit_fix - pos).T) / (speed / 3600.0)
    width = max(4, len(str(n_aircraft)))
    aircraft = [dict(callsign=f"MT{i + 1:0{width}d}", x=float(pos[i, 0]), y=float(pos[i, 1]),
                     heading=float(heading[i]), speed=float(speed[i]), radius=radius, priority=int(prio[i]),
                     target=dict(x=float(exit_fix[i, 0]), y=float(exit_fix[i, 1])),
                     arrival_radius=arrival_radius, on_arrival="exit") for i in range(n_aircraft)]
    return parse_scenario(dict(
        name=name or f"matched_{n_aircraft}_s{seed}", units="atc", profile="aircraft",
        description=(f"{n_aircraft} aircraft, seed {seed}: matched chords in a {sector:.1f} nm sector, fixes on the "
                     f"{ring:.1f} nm ring, {speed_kt[0]:g}-{speed_kt[1]:g} kt, starts >= {min_distance:g} nm apart, "
                     f"no LoS within {clear_time:g} s"),
        sector_radius=sector, sensing_range=sensing_range, dt=1.0,
        duration=duration if duration is not None else 60.0 * math.ceil(1.5 * float(flight.max()) / 60.0),
        limits=dict(speed_min=round(0.4 * speed_kt[0]), speed_max=round(1.25 * speed_kt[1])),
        aircraft=aircraft))


# --------------------------------------------------------------------------- holding scenes
def _random_trips(rng: np.random.Generator, n: int, disc: float, spacing: float,
                  min_trip: float) -> tuple[np.ndarray, np.ndarray]:
    """n starts and n targets, uniform in a disc, each set ``spacing`` apart, every trip >= min_trip
    (targets re-dealt among the aircraft until every trip is long enough)."""

    def in_disc(k: int) -> np.ndarray:
        r = disc * np.sqrt(rng.uniform(0, 1, k))
        a = rng.uniform(0, 2 * math.pi, k)
        return np.column_stack([r * np.cos(a), r * np.sin(a)])

    start = _place(rng, n, in_disc, spacing)
    target = _place(rng, n, in_disc, spacing)
    for _ in range(1000):
        short = np.flatnonzero(np.hypot(*(target - start).T) < min_trip)
        if short.size == 0:
            return start, target
        for i in short:          # swap with a random partner (keeps the target set, hence its spacing)
            j = int(rng.integers(n))
            target[[i, j]] = target[[j, i]]
    raise ValueError("could not deal targets far enough from their starts")


def holding_scene(n: int = 30, seed: int = 1, dt: float = 0.05, sector_radius: float = 20.0,
                  sensing_range: float = 3.0, radius: float = 0.5, speed: float = 1.0, arrival_radius: float = 1.0,
                  priorities: tuple[int, ...] = (1, 2, 3), duration: float = 100.0,
                  name: str | None = None) -> Scenario:
    """The paper's random holding scene (unitless, unicycle profile): n agents with random starts
    and random targets in the disc of radius 0.8 R_w, each set 3 r apart (so holders never overlap),
    trips at least 0.25 R_w long, classes drawn from ``priorities``, heading for the target, holding
    there on arrival.  R_w 20, R_s 3, r 0.5, u_d 1, d 1 and eps by the schema's rule (0.004, the
    paper's); dt 0.05 by default (the paper used 0.01)."""
    rng = np.random.default_rng([seed, 0x40])
    start, target = _random_trips(rng, n, 0.8 * sector_radius, 3 * radius, 0.25 * sector_radius)
    heading = np.degrees(np.arctan2(target[:, 1] - start[:, 1], target[:, 0] - start[:, 0])) % 360.0
    prio = rng.choice(np.asarray(priorities), n)
    aircraft = [dict(callsign=f"H{i + 1:03d}", x=float(start[i, 0]), y=float(start[i, 1]), heading=float(heading[i]),
                     speed=speed, radius=radius, priority=int(prio[i]),
                     target=dict(x=float(target[i, 0]), y=float(target[i, 1])), arrival_radius=arrival_radius,
                     on_arrival="hold") for i in range(n)]
    return parse_scenario(dict(
        name=name or f"holding_{n}_s{seed}", units="unitless", profile="unicycle",
        description=f"{n} agents, seed {seed}: random starts and targets, classes {priorities}, hold on arrival",
        sector_radius=sector_radius, sensing_range=sensing_range, dt=dt, duration=duration, aircraft=aircraft))


def holding_aircraft(n: int = 30, seed: int = 1, sector_radius: float = 100.0, sensing_range: float = 20.0,
                     radius: float = 2.5, speed_kt: float = 450.0, priorities: tuple[int, ...] = (1, 2, 3),
                     duration: float = 1800.0, name: str | None = None) -> Scenario:
    """``holding_scene`` in ATC units with the aircraft profile: the same picture scaled by 5 (R_w
    100 nm, r 2.5 nm, starts and targets within 80 nm, 7.5 nm apart, trips >= 25 nm, d 5 nm), R_s
    20 nm, 450 kt, dt 1 s, hold on arrival (a holding aircraft with nobody near is parked by the
    engine), classes drawn from ``priorities``."""
    rng = np.random.default_rng([seed, 0x41])
    start, target = _random_trips(rng, n, 0.8 * sector_radius, 3 * radius, 0.25 * sector_radius)
    heading = _bearing(target[:, 0] - start[:, 0], target[:, 1] - start[:, 1])
    prio = rng.choice(np.asarray(priorities), n)
    aircraft = [dict(callsign=f"HA{i + 1:03d}", x=float(start[i, 0]), y=float(start[i, 1]), heading=float(heading[i]),
                     speed=speed_kt, radius=radius, priority=int(prio[i]),
                     target=dict(x=float(target[i, 0]), y=float(target[i, 1])), arrival_radius=2 * radius,
                     on_arrival="hold") for i in range(n)]
    return parse_scenario(dict(
        name=name or f"holding_aircraft_{n}_s{seed}", units="atc", profile="aircraft",
        description=f"{n} aircraft, seed {seed}: random starts and targets, classes {priorities}, hold on arrival",
        sector_radius=sector_radius, sensing_range=sensing_range, dt=1.0, duration=duration,
        limits=dict(speed_min=round(0.4 * speed_kt), speed_max=round(1.25 * speed_kt)), aircraft=aircraft))


# --------------------------------------------------------------------------- symmetric encounters
CIRCLE_ROTATION_DEG = 0.5   # per unit of seed: the only thing a seed changes in the symmetric scenes


def antipodal_circle(n: int = 8, seed: int = 0, units: str = "unitless", circle_radius: float | None = None,
                     sector_radius: float | None = None, sensing_range: float | None = None,
                     radius: float | None = None, speed: float | None = None, name: str | None = None) -> Scenario:
    """n class-1 agents (n even) evenly spaced on a circle, each flying to the exactly antipodal
    point: target_k = -start_k, and start_{k + n/2} = -start_k (negated, not recomputed, so the
    symmetry is exact in floating point).  Deterministic: the seed only rotates the whole picture by
    seed x 0.5 deg (seed 0: the first agent on the +x axis).

    unitless (the paper's set-up): unicycles, circle 10 in R_w 20, R_s 3, r 0.5, u_d 1, d 1, hold on
    arrival, dt 0.05, 60 s.  atc: aircraft, circle 40 nm in a 60 nm sector, R_s 20 nm, r 2.5 nm,
    450 kt, d 5 nm, exit on arrival, dt 1 s, 1500 s."""
    if n < 2 or n % 2:
        raise ValueError("n must be even and >= 2")
    atc = units == "atc"
    circle = circle_radius if circle_radius is not None else (40.0 if atc else 10.0)
    sector = sector_radius if sector_radius is not None else (60.0 if atc else 20.0)
    R_s = sensing_range if sensing_range is not None else (20.0 if atc else 3.0)
    r = radius if radius is not None else (2.5 if atc else 0.5)
    u = speed if speed is not None else (450.0 if atc else 1.0)
    rotation = math.radians(CIRCLE_ROTATION_DEG * seed)
    angle = rotation + 2 * math.pi * np.arange(n // 2) / n
    half = circle * np.column_stack([np.cos(angle), np.sin(angle)])
    start = np.vstack([half, -half])
    target = -start
    if atc:
        heading = _bearing(target[:, 0] - start[:, 0], target[:, 1] - start[:, 1])
    else:
        heading = np.degrees(np.arctan2(target[:, 1] - start[:, 1], target[:, 0] - start[:, 0])) % 360.0
    aircraft = [dict(callsign=f"C{k + 1:02d}", x=float(start[k, 0]), y=float(start[k, 1]), heading=float(heading[k]),
                     speed=u, radius=r, priority=1, target=dict(x=float(target[k, 0]), y=float(target[k, 1])),
                     arrival_radius=2 * r if atc else 1.0, on_arrival="exit" if atc else "hold") for k in range(n)]
    data = dict(name=name or f"circle_{units}_{n}_s{seed}", units=units,
                profile="aircraft" if atc else "unicycle", sector_radius=sector, sensing_range=R_s,
                description=f"{n} agents on an exact antipodal circle of radius {circle:g}, "
                            f"rotated {CIRCLE_ROTATION_DEG * seed:g} deg",
                dt=1.0 if atc else 0.05, duration=1500.0 if atc else 60.0, aircraft=aircraft)
    if atc:
        data["limits"] = dict(speed_min=round(0.4 * u), speed_max=round(1.25 * u))
    return parse_scenario(data)


def crossing_pair(seed: int = 0, distance: float = 50.0, speed_kt: float = 450.0, sector_radius: float = 60.0,
                  sensing_range: float = 20.0, radius: float = 2.5, name: str | None = None) -> Scenario:
    """Two class-1 aircraft crossing at exactly 90 deg and meeting at the same time: X1 from
    (-distance, 0) east to (distance, 0), X2 from (0, -distance) north to (0, distance), same speed,
    so both reach the origin together.  Deterministic: the seed only rotates the whole picture by
    seed x 0.5 deg."""
    rotation = math.radians(CIRCLE_ROTATION_DEG * seed)
    c, s = math.cos(rotation), math.sin(rotation)
    rot = np.array([[c, -s], [s, c]])
    start = np.array([[-distance, 0.0], [0.0, -distance]]) @ rot.T
    target = -start
    heading = _bearing(target[:, 0] - start[:, 0], target[:, 1] - start[:, 1])
    aircraft = [dict(callsign=f"X{k + 1}", x=float(start[k, 0]), y=float(start[k, 1]), heading=float(heading[k]),
                     speed=speed_kt, radius=radius, priority=1,
                     target=dict(x=float(target[k, 0]), y=float(target[k, 1])),
                     arrival_radius=2 * radius, on_arrival="exit") for k in range(2)]
    return parse_scenario(dict(
        name=name or f"crossing90_s{seed}", units="atc", profile="aircraft", sector_radius=sector_radius,
        sensing_range=sensing_range, dt=1.0, duration=1500.0,
        description=f"two aircraft crossing at 90 deg, meeting at the origin together, "
                    f"rotated {CIRCLE_ROTATION_DEG * seed:g} deg",
        limits=dict(speed_min=round(0.4 * speed_kt), speed_max=round(1.25 * speed_kt)), aircraft=aircraft))
