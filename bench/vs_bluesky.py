"""The same seeded traffic through NF-ATC and through BlueSky 1.1.1 (a benchmark, not a test).

Owns the comparison: the run of each simulator over the same matched traffic (one at a time, BlueSky
in a child process of its own), the figures both are judged by, counted the same way from 1-s
position samples, and the table with ratios.

    python bench/vs_bluesky.py [--sizes 200,1000,2000] [--duration S] [--seed K] [--quick]
                               [--compiled-at N] [--laws envelope,paper] [--bluesky-dt S]
                               [--json OUT]

BlueSky is the optional extra ``compare`` (``pip install -e '.[compare]'``, i.e.
``bluesky-simulator==1.1.1``); without it the NF-ATC side runs alone and one line says how to install it.

Traffic (seeded, identical for both): ``nav_core.generator.matched_traffic(N, seed)``: a circular
sector of radius 60 sqrt(N/50) nm; every aircraft on its own entry-exit chord between fixes on the
ring R - 5 nm, starting along it, heading for the exit fix at 250..450 kt (its nominal speed); starts
at least 7.5 nm apart and no pair predicted within 5 nm within 60 s flying straight; 5 nm separation
(r 2.5 nm); removed within 5 nm of its exit fix.  The one change here: the speed band becomes
190..463 kt, BlueSky's B744 band at FL200 in TAS, so both fly the same envelope of speeds.

NF-ATC: ``build_simulation`` of that scenario (aircraft profile, envelope law, the schema's ATC
defaults, R_s 20 nm), dt 1 s, exit on arrival.

BlueSky (``bluesky.init(mode="sim", detached=True)`` in a scratch working directory): one type, B744,
at FL200 (it flies 190..463 kt TAS there), created at the same positions and speeds (TAS, held as
CAS at constant level), a route of one waypoint, the exit fix, by ADDWPT; CDMETHOD STATEBASED, RESO
MVP, ZONER 5 nm, ZONEDH 1000 ft, DTLOOK 300 s, CD/CR every 1 s (asas_dt); its own time step
(simdt, 0.05 s shipped; ``--bluesky-dt``); each simulated second, aircraft within 5 nm of their fix
are deleted (as DEL does).  The sector's plane (x east, y north, nm) is put on the sphere by the
azimuthal equidistant projection about 52N 4E (distances within 0.2 % at 380 nm); BlueSky's
figures are measured on the sphere (R = 6371 km), NF-ATC's in its plane.
Geometry: BlueSky's shipped settings (``prefer_compiled = True``) load its compiled geometry, whose
kwikqdrdist_matrix returns a symmetric bearing matrix (the bearing from j to i equals that from i to
j), which corrupts CPA and MVP for half the pairs.  The comparison runs BlueSky with its pure-Python
geometry (``prefer_compiled = False`` in the scratch settings.cfg, read by bluesky.tools.geo at
init); ``--compiled-at N`` also runs it once at size N with the compiled geometry (0: never).

Figures, from 1-s samples of every aircraft still flying, the same code for both:
  CPU s / sim s   time.process_time() of the simulator's stepping (BlueSky: sim.step and the deletions)
                  over the simulated duration; sampling and figures are not timed
  LoS onsets      pairs entering |q_i - q_j| < 5 nm between consecutive samples (cKDTree pairs)
  min sep         the smallest pair distance seen in any sample, nm
  arrivals        aircraft removed within 5 nm of their fix
  progress        mean over all aircraft of (D0 - to_go) / (flown time x nominal speed), D0 the start's
                  distance to the fix, to_go 5 nm for an arrival (its flown time: to the first sample
                  without it) or the last sampled distance (flown time: the duration)
  stretch         mean over arrivals of flown / (D0 - 5 nm), flown = the sampled path + the last
                  sampled distance - 5 nm
NF-ATC runs once per ``--laws`` entry (envelope, the aircraft profile's default; paper, the paper's
law); the first is the ratio's.  Ratio row: NF-ATC / BlueSky for every column; "BlueSky CPU x" is
BlueSky's CPU over NF-ATC's.  Each size runs ``--duration`` simulated seconds (default 600 s at 200,
300 s at 1000, 200 s at 2000); the full bench (200, 1000, 2000 and the compiled run at 200) takes
about 17 min on 2 cores.  --quick: 200 only, 120 s.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ[_var] = "1"   # before numpy is imported: one core per simulator

import argparse
import importlib.util
import json
import math
import platform
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from nav_core.generator import matched_traffic
from nav_core.scenario import Scenario, build_simulation, parse_scenario
from nav_core.state import Status

# --------------------------------------------------------------------------- the comparison's traffic
SEPARATION_NM = 5.0            # both simulators' separation minimum (NF-ATC r_i = 2.5 nm; BlueSky ZONER 5)
ARRIVAL_RADIUS_NM = 5.0        # removal within this distance of the exit fix (matched_traffic's arrival_radius)
# BlueSky's B744 (OpenAP) envelope at FL200: 140..350 kt CAS = 190..463 kt TAS; NF-ATC gets the same band
SPEED_BAND_KT = (190.0, 463.0)
FLIGHT_LEVEL_FT = 20_000.0
BLUESKY_TYPE = "B744"
CD_LOOKAHEAD_S = 300.0
CD_VERTICAL_FT = 1000.0
ASAS_INTERVAL_S = 1.0
BLUESKY_SIMDT_S = 0.05         # BlueSky's shipped simdt

CENTRE_LAT_DEG, CENTRE_LON_DEG = 52.0, 4.0
EARTH_RADIUS_NM = 6_371_000.0 / 1852.0    # BlueSky's Rearth and nm

FULL_SIZES = (200, 1000, 2000)
QUICK_DURATION_S = 120.0
RESULT_PREFIX = "VS_BLUESKY_RESULT "


def default_duration(n_aircraft: int) -> float:
    """Simulated seconds per size: 600 s up to 200 aircraft, 300 s up to 1000, 200 s above (BlueSky's
    all-pairs ASAS costs ~2.5 CPU s per simulated second at 2000 aircraft)."""
    return 600.0 if n_aircraft <= 200 else 300.0 if n_aircraft <= 1000 else 200.0


def matched_scenario(n_aircraft: int, seed: int, duration: float) -> Scenario:
    """``nav_core.generator.matched_traffic`` with the speed band of BlueSky's B744 at FL200, re-validated."""
    data = matched_traffic(n_aircraft, seed, duration=duration).model_dump(mode="json", exclude_none=True)
    data["limits"] = {**data.get("limits", {}), "speed_min": SPEED_BAND_KT[0], "speed_max": SPEED_BAND_KT[1]}
    return parse_scenario(data)


@dataclass(frozen=True)
class Traffic:
    """The scenario's aircraft as arrays (plane, nm and kt)."""

    callsign: list[str]
    start: np.ndarray          # (N, 2) x east, y north
    exit_fix: np.ndarray       # (N, 2)
    speed_kt: np.ndarray       # (N,) nominal speed (TAS)

    @classmethod
    def of(cls, scenario: Scenario) -> "Traffic":
        return cls(callsign=[a.callsign for a in scenario.aircraft],
                   start=np.array([[a.x, a.y] for a in scenario.aircraft], dtype=float),
                   exit_fix=np.array([[a.target.x, a.target.y] for a in scenario.aircraft], dtype=float),
                   speed_kt=np.array([a.speed for a in scenario.aircraft], dtype=float))


# --------------------------------------------------------------------------- figures from 1-s samples
@dataclass
class SampledFigures:
    """Accumulates the figures of one run from its 1-s samples; ids are the scenario's aircraft indices.

    Positions may be planar (N, 2) or points on the sphere (N, 3); distances are straight-line (a
    chord, within 1e-6 of the arc at 5 nm) for pairs and path segments, given by the caller for the
    distance to the fix."""

    start_distance: np.ndarray           # (N,) D0, nm
    nominal_speed_nm_s: np.ndarray       # (N,)
    los_onsets: int = 0
    min_separation: float = math.inf
    samples: int = 0
    path: np.ndarray = field(init=False)
    last_point: np.ndarray | None = field(init=False, default=None)
    last_to_go: np.ndarray = field(init=False)
    arrival_time: np.ndarray = field(init=False)
    _los_keys: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = self.start_distance.size
        self.path = np.zeros(n)
        self.last_to_go = self.start_distance.copy()
        self.arrival_time = np.full(n, np.nan)
        self._los_keys = np.zeros(0, dtype=np.int64)

    def sample(self, t: float, ids: np.ndarray, points: np.ndarray, to_go: np.ndarray,
               arrived_ids: np.ndarray) -> None:
        """Aircraft ``ids`` flying at ``points`` with ``to_go`` to their fixes; ``arrived_ids`` removed
        at their fix since the last sample."""
        n = self.start_distance.size
        self.samples += 1
        self.arrival_time[arrived_ids] = t
        if self.last_point is None:
            self.last_point = np.full((n, points.shape[1]), np.nan)
        step = np.linalg.norm(points - self.last_point[ids], axis=1)
        self.path[ids] += np.where(np.isfinite(step), step, 0.0)
        self.last_point[ids] = points
        self.last_to_go[ids] = to_go
        if ids.size < 2:
            self._los_keys = np.zeros(0, dtype=np.int64)
            return
        tree = cKDTree(points)
        nearest, _ = tree.query(points, k=2)
        self.min_separation = min(self.min_separation, float(nearest[:, 1].min()))
        pairs = tree.query_pairs(SEPARATION_NM, output_type="ndarray")
        first, second = ids[pairs[:, 0]], ids[pairs[:, 1]]
        keys = np.unique(np.minimum(first, second).astype(np.int64) * n + np.maximum(first, second))
        self.los_onsets += int(np.count_nonzero(~np.isin(keys, self._los_keys, assume_unique=True)))
        self._los_keys = keys

    def summary(self, duration: float) -> dict[str, Any]:
        arrived = np.isfinite(self.arrival_time)
        flown_time = np.where(arrived, self.arrival_time, duration)
        to_go = np.where(arrived, ARRIVAL_RADIUS_NM, self.last_to_go)
        progress = (self.start_distance - to_go) / (flown_time * self.nominal_speed_nm_s)
        direct = self.start_distance - ARRIVAL_RADIUS_NM
        flown = self.path + np.maximum(self.last_to_go - ARRIVAL_RADIUS_NM, 0.0)
        stretch = flown[arrived] / direct[arrived]
        return dict(los_onsets=self.los_onsets, min_separation_nm=self.min_separation,
                    arrivals=int(arrived.sum()), progress=float(progress.mean()),
                    stretch=float(stretch.mean()) if stretch.size else None, samples=self.samples)


# --------------------------------------------------------------------------- NF-ATC
def with_law(scenario: Scenario, law: str) -> Scenario:
    """The scenario with ``controller.law`` set (envelope: the aircraft profile's default; paper)."""
    data = scenario.model_dump(mode="json", exclude_none=True)
    data.setdefault("controller", {})["law"] = law
    return parse_scenario(data)


def run_nfatc(scenario: Scenario, duration: float, law: str) -> dict[str, Any]:
    """Step the scenario with ``law`` at its dt (1 s) for ``duration`` s, sampling after every step."""
    traffic = Traffic.of(scenario)
    sim = build_simulation(with_law(scenario, law))
    world = sim.world
    ids = np.arange(world.size)
    figures = SampledFigures(start_distance=np.linalg.norm(traffic.exit_fix - traffic.start, axis=1),
                             nominal_speed_nm_s=traffic.speed_kt / 3600.0)
    figures.sample(0.0, ids, world.position.copy(), np.linalg.norm(world.position - world.target, axis=1),
                   np.zeros(0, dtype=np.int64))
    exited = world.status == Status.EXITED
    steps = int(round(duration / scenario.dt))
    cpu = 0.0
    for _ in range(steps):
        before = time.process_time()
        sim.step()
        cpu += time.process_time() - before
        world = sim.world
        flying = world.status == Status.ACTIVE
        now_exited = world.status == Status.EXITED
        to_go = np.linalg.norm(world.position[flying] - world.target[flying], axis=1)
        figures.sample(float(world.time), ids[flying], world.position[flying], to_go,
                       ids[now_exited & ~exited])
        exited = now_exited
    out = figures.summary(duration)
    out.update(simulator=f"NF-ATC {law}", cpu_s=cpu, cpu_per_sim_s=cpu / duration,
               engine_los_onsets=int(sim.los_events_controlled + sim.los_events_uncontrolled),
               engine_min_separation_nm=float(sim.min_clearance_controlled + SEPARATION_NM))
    return out


# --------------------------------------------------------------------------- BlueSky (child process)
def plane_to_latlon(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuthal equidistant projection about the sector centre, inverted: (x east, y north) nm -> deg."""
    lat0 = math.radians(CENTRE_LAT_DEG)
    arc = np.hypot(xy[:, 0], xy[:, 1]) / EARTH_RADIUS_NM
    azimuth = np.arctan2(xy[:, 0], xy[:, 1])
    lat = np.arcsin(math.sin(lat0) * np.cos(arc) + math.cos(lat0) * np.sin(arc) * np.cos(azimuth))
    lon = math.radians(CENTRE_LON_DEG) + np.arctan2(np.sin(azimuth) * np.sin(arc) * math.cos(lat0),
                                                    np.cos(arc) - math.sin(lat0) * np.sin(lat))
    return np.degrees(lat), np.degrees(lon)


def sphere_points(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """(N, 3) points on the sphere of radius EARTH_RADIUS_NM."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    return EARTH_RADIUS_NM * np.column_stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])


def arc_length(points: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Great-circle distances (nm) between rows of two (N, 3) arrays of sphere points."""
    chord = np.linalg.norm(points - others, axis=1)
    return 2.0 * EARTH_RADIUS_NM * np.arcsin(np.minimum(chord / (2.0 * EARTH_RADIUS_NM), 1.0))


def initial_bearing(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    """Great-circle initial bearing (deg from true north) from points 1 to points 2."""
    p1, p2, dl = np.radians(lat1), np.radians(lat2), np.radians(lon2 - lon1)
    return np.degrees(np.arctan2(np.sin(dl) * np.cos(p2),
                                 np.cos(p1) * np.sin(p2) - np.sin(p1) * np.cos(p2) * np.cos(dl))) % 360.0


def bluesky_installed() -> bool:
    return importlib.util.find_spec("bluesky") is not None


def _bluesky_settings(workdir: Path, compiled: bool, simdt: float) -> None:
    """The scratch settings.cfg: BlueSky's shipped default.cfg with the geometry, simdt and ASAS values set."""
    from importlib.resources import files

    text = (files("bluesky.resources") / "default.cfg").read_text()
    for key, value in (("prefer_compiled", str(compiled)), ("simdt", repr(simdt)),
                       ("asas_dt", repr(ASAS_INTERVAL_S)), ("asas_pzr", repr(SEPARATION_NM)),
                       ("asas_pzh", repr(CD_VERTICAL_FT)), ("asas_dtlookahead", repr(CD_LOOKAHEAD_S))):
        text, count = re.subn(rf"(?m)^{key}\s*=.*$", f"{key} = {value}", text)
        if count == 0:
            text += f"\n{key} = {value}\n"
    (workdir / "settings.cfg").write_text(text)


def run_bluesky(scenario: Scenario, duration: float, compiled: bool, simdt: float, workdir: Path) -> dict[str, Any]:
    """One BlueSky run of the scenario with its working directory in ``workdir`` (call once per
    process: BlueSky is a set of singletons)."""
    traffic = Traffic.of(scenario)
    _bluesky_settings(workdir, compiled, simdt)
    import bluesky as bs
    bs.init(mode="sim", detached=True, workdir=str(workdir))
    from bluesky.tools import geo                     # after init: bound by prefer_compiled
    from bluesky.tools.aero import ft, kts, nm, vtas2cas
    from bluesky.traffic.asas import ConflictDetection, ConflictResolution

    lat, lon = plane_to_latlon(traffic.start)
    fix_lat, fix_lon = plane_to_latlon(traffic.exit_fix)
    altitude = FLIGHT_LEVEL_FT * ft
    bs.traf.cre(list(traffic.callsign), BLUESKY_TYPE, lat, lon, initial_bearing(lat, lon, fix_lat, fix_lon),
                altitude, vtas2cas(traffic.speed_kt * kts, altitude))
    for command in ("CDMETHOD STATEBASED", "RESO MVP", f"ZONER {SEPARATION_NM:g}", f"ZONEDH {CD_VERTICAL_FT:g}",
                    f"DTLOOK {CD_LOOKAHEAD_S:g}"):
        bs.stack.stack(command)
    for callsign, wp_lat, wp_lon in zip(traffic.callsign, fix_lat, fix_lon):
        bs.stack.stack(f"ADDWPT {callsign} {wp_lat:.7f} {wp_lon:.7f}")
    bs.stack.process()
    setup = dict(geometry=geo.kwikqdrdist_matrix.__module__, cd=ConflictDetection.selected().__name__,
                 cr=ConflictResolution.selected().__name__, rpz_nm=float(np.max(bs.traf.cd.rpz) / nm),
                 hpz_ft=float(np.max(bs.traf.cd.hpz) / ft), lookahead_s=float(np.max(bs.traf.cd.dtlookahead)),
                 asas_dt_s=float(bs.traf.asastimer.dt_act), simdt_s=float(bs.sim.simdt),
                 routes=int(sum(route.nwp == 1 for route in bs.traf.ap.route)))
    expected = dict(cd="StateBased", cr="MVP", routes=len(traffic.callsign))
    wrong = {k: (setup[k], v) for k, v in expected.items() if setup[k] != v}
    if wrong:
        raise RuntimeError(f"BlueSky set-up not as intended: {wrong}")

    fix_points = sphere_points(fix_lat, fix_lon)
    start_points = sphere_points(lat, lon)
    figures = SampledFigures(start_distance=arc_length(start_points, fix_points),
                             nominal_speed_nm_s=traffic.speed_kt / 3600.0)
    row_ids = np.arange(len(traffic.callsign))      # scenario index of each BlueSky row (deletion keeps order)
    figures.sample(0.0, row_ids, start_points, figures.start_distance.copy(), np.zeros(0, dtype=np.int64))
    steps_per_second = int(round(1.0 / bs.sim.simdt))
    cpu = 0.0
    for second in range(1, int(round(duration)) + 1):
        before = time.process_time()
        for _ in range(steps_per_second):
            bs.sim.step()
        cpu += time.process_time() - before
        points = sphere_points(bs.traf.lat, bs.traf.lon)
        to_go = arc_length(points, fix_points[row_ids])
        arrived_rows = np.flatnonzero(to_go < ARRIVAL_RADIUS_NM)
        arrived_ids = row_ids[arrived_rows]
        if arrived_rows.size:
            before = time.process_time()
            bs.traf.delete(arrived_rows.tolist())
            cpu += time.process_time() - before
            keep = np.ones(row_ids.size, dtype=bool)
            keep[arrived_rows] = False
            row_ids, points, to_go = row_ids[keep], points[keep], to_go[keep]
        figures.sample(float(second), row_ids, points, to_go, arrived_ids)
    if [traffic.callsign[i] for i in row_ids] != list(bs.traf.id):
        raise RuntimeError("BlueSky's rows no longer match the bench's bookkeeping")
    lost_routes = int(np.count_nonzero(~bs.traf.swlnav))   # still flying with the route finished (fix passed)
    setup["altitude_spread_ft"] = float(np.ptp(bs.traf.alt) / ft) if bs.traf.ntraf else 0.0
    out = figures.summary(duration)
    out.update(simulator="BlueSky" + (" compiled" if compiled else ""), cpu_s=cpu, cpu_per_sim_s=cpu / duration,
               engine_los_onsets=len(bs.traf.cd.lospairs_all), past_fix_without_arrival=lost_routes,
               sim_time_s=float(bs.sim.simt), setup=setup)
    return out


def bluesky_in_child(scenario: Scenario, duration: float, compiled: bool, simdt: float) -> dict[str, Any]:
    """Run the BlueSky side in a fresh interpreter (its singletons, settings and geometry are per
    process), handing it the very scenario NF-ATC flew as a JSON file."""
    with tempfile.TemporaryDirectory(prefix="vs_bluesky_") as scratch:
        scenario_file = Path(scratch) / "scenario.json"
        scenario_file.write_text(json.dumps(scenario.model_dump(mode="json", exclude_none=True)), encoding="utf-8")
        command = [sys.executable, str(Path(__file__).resolve()), "--bluesky-child", str(scenario_file),
                   "--duration", repr(duration), "--bluesky-dt", repr(simdt)]
        if compiled:
            command.append("--child-compiled")
        done = subprocess.run(command, capture_output=True, text=True)
    n_aircraft = len(scenario.aircraft)
    lines = [line for line in done.stdout.splitlines() if line.startswith(RESULT_PREFIX)]
    if done.returncode != 0 or not lines:
        tail = "\n".join((done.stderr or done.stdout).splitlines()[-15:])
        raise RuntimeError(f"BlueSky run (N={n_aircraft}, compiled={compiled}) failed:\n{tail}")
    return json.loads(lines[-1][len(RESULT_PREFIX):])


# --------------------------------------------------------------------------- table
COLUMNS = ("N", "simulator", "CPU s/sim s", "LoS onsets", "min sep nm", "arrivals", "progress", "stretch")


def _cell(value: Any, digits: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _ratio(ours: Any, theirs: Any, digits: int = 2) -> str:
    if ours is None or theirs is None or not theirs:
        return "-"
    return f"{ours / theirs:.{digits}f}"


def table(rows: list[dict[str, Any]], reference: str) -> str:
    """Markdown table: one row per simulator run, one ratio row per size (``reference`` / BlueSky)."""
    lines = ["| " + " | ".join(COLUMNS) + " | BlueSky CPU x |", "|" + "---|" * (len(COLUMNS) + 1)]
    for n in sorted({row["n"] for row in rows}):
        group = [row for row in rows if row["n"] == n]
        for row in group:
            lines.append("| " + " | ".join([str(n), row["simulator"], _cell(row["cpu_per_sim_s"], 4),
                                            str(row["los_onsets"]), _cell(row["min_separation_nm"], 2),
                                            str(row["arrivals"]), _cell(row["progress"], 3),
                                            _cell(row["stretch"], 3)]) + " | |")
        ours = next((row for row in group if row["simulator"] == reference), None)
        theirs = next((row for row in group if row["simulator"] == "BlueSky"), None)
        if ours and theirs:
            lines.append("| " + " | ".join([str(n), f"{reference} / BlueSky",
                                            _ratio(ours["cpu_per_sim_s"], theirs["cpu_per_sim_s"], 4),
                                            _ratio(ours["los_onsets"], theirs["los_onsets"]),
                                            _ratio(ours["min_separation_nm"], theirs["min_separation_nm"]),
                                            _ratio(ours["arrivals"], theirs["arrivals"]),
                                            _ratio(ours["progress"], theirs["progress"], 3),
                                            _ratio(ours["stretch"], theirs["stretch"], 3)])
                         + f" | {theirs['cpu_per_sim_s'] / ours['cpu_per_sim_s']:.0f}x |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- main
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default=",".join(map(str, FULL_SIZES)), help="aircraft counts, comma separated")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds per size (default 600 at <= 200 aircraft, 300 above)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help=f"200 aircraft only, {QUICK_DURATION_S:g} s")
    parser.add_argument("--compiled-at", type=int, default=200, metavar="N",
                        help="also run BlueSky with its compiled geometry at this size (0: never)")
    parser.add_argument("--laws", default="envelope",
                        help="NF-ATC controller laws, comma separated (envelope, paper); the first is the ratio's")
    parser.add_argument("--bluesky-dt", type=float, default=BLUESKY_SIMDT_S, help="BlueSky's simdt, s")
    parser.add_argument("--json", metavar="OUT", help="write settings and every run's figures as JSON")
    parser.add_argument("--bluesky-child", metavar="SCENARIO_JSON", help=argparse.SUPPRESS)
    parser.add_argument("--child-compiled", action="store_true", help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    sizes = [200] if args.quick else [int(s) for s in args.sizes.split(",") if s.strip()]
    laws = [law.strip() for law in args.laws.split(",") if law.strip()]
    if not laws or any(law not in ("envelope", "paper") for law in laws):
        raise SystemExit(f"--laws: envelope and/or paper, not {args.laws!r}")
    if args.bluesky_child:
        scenario = parse_scenario(json.loads(Path(args.bluesky_child).read_text(encoding="utf-8")))
        with tempfile.TemporaryDirectory(prefix="vs_bluesky_work_") as workdir:
            result = run_bluesky(scenario, args.duration, compiled=args.child_compiled, simdt=args.bluesky_dt,
                                 workdir=Path(workdir))
        print(RESULT_PREFIX + json.dumps(result), flush=True)
        return 0

    have_bluesky = bluesky_installed()
    if not have_bluesky:
        print("BlueSky is not installed: pip install -e '.[compare]' (bluesky-simulator==1.1.1); "
              "running the NF-ATC side alone")
    rows: list[dict[str, Any]] = []
    for n in sizes:
        duration = args.duration or (QUICK_DURATION_S if args.quick else default_duration(n))
        scenario = matched_scenario(n, args.seed, duration)
        runs = [(f"NF-ATC {law}", lambda law=law: run_nfatc(scenario, duration, law)) for law in laws]
        if have_bluesky:
            runs.append(("BlueSky", lambda: bluesky_in_child(scenario, duration, False, args.bluesky_dt)))
            if n == args.compiled_at:
                runs.append(("BlueSky compiled",
                             lambda: bluesky_in_child(scenario, duration, True, args.bluesky_dt)))
        for name, run in runs:                 # one simulator at a time
            wall = time.perf_counter()
            result = run()
            result.update(n=n, duration_s=duration, sector_radius_nm=scenario.sector_radius,
                          wall_s=time.perf_counter() - wall)
            rows.append(result)
            print(f"N={n:5d} {name:17s} {duration:5.0f} s simulated: CPU {result['cpu_per_sim_s']:.4f} s/sim s, "
                  f"LoS {result['los_onsets']} (simulator's own count {result['engine_los_onsets']}), "
                  f"arrivals {result['arrivals']}, wall {result['wall_s']:.0f} s", flush=True)
    print()
    print(f"Traffic: nav_core.generator.matched_traffic, seed {args.seed}; BlueSky {BLUESKY_TYPE} at "
          f"FL{FLIGHT_LEVEL_FT / 100:.0f}, simdt {args.bluesky_dt:g} s, pure-Python geometry unless marked compiled; "
          f"{platform.python_implementation()} {platform.python_version()}")
    print(table(rows, reference=f"NF-ATC {laws[0]}"))
    if args.json:
        Path(args.json).write_text(json.dumps(dict(settings=vars(args), runs=rows), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
