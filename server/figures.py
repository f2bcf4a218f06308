"""`nfatc figures`: PNGs of the paper's figures, computed with nav_core (matplotlib, Agg backend).

Owns the plots only: g_ij and beta_i shapes (Figs. 1-2), the cut of G_i, beta_i, gamma_i and Phi_i
along y = 0 with three obstacles (Fig. 3), the Phi map of one agent with three obstacles and limited
sensing (Fig. 4), and the trajectories of both stream-crossing scenarios (Figs. 5-6) and of
three_obstacles.  Every line style, band and marker is named in a legend; trajectory plots give each
aircraft its own colour (a shade of its class colour), tick marks with the sim time every few
seconds, and the discs of the aircraft at one instant so separation can be judged by eye.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nav_core.field import field_at_points, field_on_grid, shaping  # noqa: E402
from nav_core.scenario import build_simulation, load_scenario, nf_params  # noqa: E402
from nav_core.state import Mode  # noqa: E402

CLASS_COLOURS = ["#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#7f7f7f"]
# shades within one class: the members of a stream share the class hue but not one colour
CLASS_SHADES = {0: ["#d62728", "#8c1515", "#ff6f61", "#e7298a", "#67000d"],
                1: ["#1f77b4", "#17becf", "#6a3d9a", "#0b3d91", "#4c9be8"],
                2: ["#2ca02c", "#98df8a", "#1b5e20", "#bcbd22", "#00a087"],
                3: ["#ff7f0e", "#b35806", "#fdb863", "#8c510a", "#f46d43"],
                4: ["#9467bd", "#c5b0d5", "#54278f", "#e377c2", "#3f007d"]}
OBSTACLE_COLOUR = "#7f7f7f"


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _world_of(name: str):
    scenario = load_scenario(name)
    return scenario, build_simulation(scenario)


def shapes(out: Path) -> Path:
    """g_ij against the distance and beta_i against |q_i| (the paper's Figs. 1 and 2)."""
    R_s, R_w, r = 3.0, 20.0, 0.5
    rij = 2 * r
    d = np.linspace(0, 4.0, 400)
    x = np.clip((d**2 - rij**2) / (R_s**2 - rij**2), 0, None)
    g = np.where(d < R_s, shaping(np.minimum(x, 1.0)), 1.0)
    rho = np.linspace(0, R_w, 400)
    b0 = (R_w - r) ** 2 - rho**2
    y = np.clip(b0 / ((R_w - r) ** 2 - (R_w - R_s) ** 2), 0, None)
    beta = np.where(rho > R_w - R_s, shaping(y), 1.0)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot(d, g, color="#1f77b4", label=r"$g_{ij}$")
    axes[0].axvline(rij, ls=":", c="grey", label=r"$r_{ij} = r_i + r_j$ (contact: $g_{ij} = 0$)")
    axes[0].axvline(R_s, ls="--", c="grey", label=r"$R_s$ sensing range (beyond: $g_{ij} = 1$)")
    axes[0].set(xlabel=r"distance $\|q_i - q_j\|$ (length units)", ylabel=r"$g_{ij}$ (dimensionless)",
                title=r"obstacle function ($r_{ij}$=1, $R_s$=3)")
    axes[1].plot(rho, beta, color="#2ca02c", label=r"$\beta_i$")
    axes[1].axvline(R_w - R_s, ls="--", c="grey", label=r"$R_w - R_s$ (inside: $\beta_i = 1$)")
    axes[1].axvline(R_w - r, ls=":", c="grey", label=r"$R_w - r_i$ (disc touches the edge: $\beta_i = 0$)")
    axes[1].set(xlabel=r"distance from the centre $\|q_i\|$ (length units)", ylabel=r"$\beta_i$ (dimensionless)",
                title=r"workspace boundary ($R_w$=20, $r_i$=0.5)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    return _save(fig, out / "shapes.png")


def phi_cut(out: Path) -> Path:
    """G_i, beta_i, gamma_i and Phi_i of the agent of three_obstacles along y = 0 (Fig. 3)."""
    scenario, sim = _world_of("three_obstacles")
    w, params = sim.world, sim.config.params
    xs = np.linspace(-params.workspace_radius + 0.6, params.workspace_radius - 0.6, 1200)
    points = np.column_stack([xs, np.zeros_like(xs)])
    res = field_at_points(0, points, w.position, w.radius, w.priority, w.target, params)
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(xs, res.obstacle_product, label=r"$G_i$")
    ax.plot(xs, res.boundary, label=r"$\beta_i$")
    ax.plot(xs, res.primal.gamma, label=r"$\gamma_i$")
    ax.plot(xs, res.phi, label=r"$\Phi_i$", lw=2.2, c="k")
    for j in range(1, w.size):
        # the x extent of each obstacle disc; the line y = 0 crosses only those with |y_j| < r_j
        ax.axvspan(w.position[j, 0] - w.radius[j], w.position[j, 0] + w.radius[j], color="#d62728", alpha=0.08,
                   label="x extent of an obstacle disc (at its own y)" if j == 1 else None)
    ax.axvline(w.target[0, 0], ls="--", c="gold", lw=1.2, label="the agent's target")
    ax.set(xlabel="x along the line y = 0 (length units)", ylabel="value (dimensionless)", ylim=(-0.05, 1.6),
           title="three obstacles, limited sensing: the field along y = 0")
    ax.legend(loc="upper right", ncol=3, fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, out / "phi_cut.png")


def phi_map(out: Path, size: int = 300) -> Path:
    """Phi of the agent of three_obstacles over the workspace (Fig. 4)."""
    scenario, sim = _world_of("three_obstacles")
    w, params = sim.world, sim.config.params
    R = params.workspace_radius
    xs = np.linspace(-R, R, size)
    phi = field_on_grid(0, xs, xs, w.position, w.radius, w.priority, w.target, params)
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    mesh = ax.pcolormesh(xs, xs, phi, cmap="viridis", shading="auto", vmin=0, vmax=1)
    ax.contour(xs, xs, phi, levels=np.linspace(0.05, 0.95, 12), colors="white", linewidths=0.4, alpha=0.6)
    for j in range(1, w.size):
        ax.add_patch(plt.Circle(w.position[j], w.radius[j], fc="#d62728", ec="k"))
        ax.add_patch(plt.Circle(w.position[j], params.sensing_radius, fill=False, ls=":", ec="w", lw=0.6))
    ax.plot(*w.target[0], marker="*", ms=14, c="gold", mec="k")
    ax.add_patch(plt.Circle((0, 0), R, fill=False, ec="w"))
    ax.set_aspect("equal")
    ax.set(title=r"$\Phi_i$ with three obstacles and limited sensing", xlabel="x", ylabel="y")
    fig.colorbar(mesh, ax=ax, label=r"$\Phi_i$")
    return _save(fig, out / "phi_map.png")


def _colours(priority: np.ndarray, mode: np.ndarray) -> list[str]:
    """One colour per entity: obstacles grey, aircraft a shade of their class colour (each member of
    a class its own shade)."""
    used: dict[int, int] = {}
    out = []
    for p, m in zip(priority.tolist(), mode.tolist()):
        if m in (Mode.OBSTACLE, Mode.MOVING_OBSTACLE):
            out.append(OBSTACLE_COLOUR)
            continue
        shades = CLASS_SHADES.get(int(p), [CLASS_COLOURS[min(int(p), len(CLASS_COLOURS) - 1)]])
        out.append(shades[used.get(int(p), 0) % len(shades)])
        used[int(p)] = used.get(int(p), 0) + 1
    return out


def trajectories(out: Path, name: str) -> Path:
    """The paths of a scenario run to its end (Figs. 5 and 6 for the stream scenarios): each aircraft
    its own colour, a dot with the sim time every ``mark`` seconds, its disc (true radius) at the
    instant of the closest approach of any two, obstacles as discs, the whole sector boundary."""
    scenario = load_scenario(name)
    sim = build_simulation(scenario)
    times, track = [0.0], [sim.world.position.copy()]
    while sim.world.time < scenario.duration - 1e-9:
        sim.step()
        times.append(sim.world.time)
        track.append(sim.world.position.copy())
    times, track = np.array(times), np.array(track)
    w = sim.world
    R = nf_params(scenario).workspace_radius
    moving = ~np.isin(w.mode, (Mode.OBSTACLE, Mode.MOVING_OBSTACLE))
    colours = _colours(w.priority, w.mode)
    # the instant of the closest approach between two entities (edge to edge), for the discs
    gaps = np.full(len(times), np.inf)
    for i in range(w.size):
        for j in range(i + 1, w.size):
            gap = np.hypot(*(track[:, i] - track[:, j]).T) - w.radius[i] - w.radius[j]
            gaps = np.minimum(gaps, gap)
    closest = int(np.argmin(gaps)) if w.size > 1 else 0
    # time marks while anything moves (arrived aircraft hold still: no pile of marks at the fix)
    step_moves = np.hypot(*np.diff(track, axis=0).transpose(2, 0, 1)) > 1e-9        # (steps, entities)
    moving_until = np.array([times[1:][col].max() if col.any() else 0.0 for col in step_moves.T])
    span = max(float(moving_until.max()) if moving_until.size else 0.0, float(scenario.dt))
    mark = next((m for m in (1, 2, 5, 10, 20, 30, 60, 120, 300) if span / m <= 10), 600)
    marks = np.flatnonzero(np.isclose(np.mod(times + 1e-9, mark), 0, atol=0.5 * float(scenario.dt) + 1e-9))
    marks = marks[times[marks] > 0]

    fig, ax = plt.subplots(figsize=(7.2, 6.6))
    for i in range(w.size):
        colour = colours[i]
        if not moving[i]:
            ax.add_patch(plt.Circle(track[0, i], w.radius[i], fc=colour, ec="k", alpha=0.8,
                                    label="obstacle (true size)" if not any(~moving[:i]) else None))
            continue
        ax.plot(track[:, i, 0], track[:, i, 1], c=colour, lw=1.4, label=f"{w.callsign[i]} (class {w.priority[i]})")
        ax.plot(*track[0, i], "o", c=colour, ms=4)
        ax.plot(*w.target[i], "x", c=colour, ms=8, mew=2)
        own = marks[times[marks] <= moving_until[i] + mark]
        ax.plot(track[own, i, 0], track[own, i, 1], ".", c=colour, ms=6)
        for k in own:
            ax.annotate(f"{times[k]:g}", track[k, i], textcoords="offset points", xytext=(2, 3), fontsize=6,
                        color=colour)
        ax.add_patch(plt.Circle(track[closest, i], w.radius[i], fc=colour, ec="k", lw=0.6, alpha=0.35))
    ax.add_patch(plt.Circle((0, 0), R, fill=False, ec="grey", ls="--"))
    # the legend's key to the markers
    ax.plot([], [], "o", c="k", ms=4, label="start")
    ax.plot([], [], "x", c="k", ms=8, mew=2, label="target (fix)")
    ax.plot([], [], ".", c="k", ms=5, label=f"position every {mark:g} s (numbers: sim time, s)")
    ax.add_patch(plt.Circle((np.nan, np.nan), 1, fc="k", alpha=0.35,
                            label=f"aircraft discs at t = {times[closest]:g} s (closest approach, gap "
                                  f"{gaps[closest]:.2f})"))
    ax.plot([], [], ls="--", c="grey", label=f"sector boundary (R = {R:g})")
    lim = 1.04 * max(R, float(np.abs(track).max()), 1.0)      # the whole boundary is in the picture
    unit = "nm" if scenario.units == "atc" else "length units"
    ax.set(xlim=(-lim, lim), ylim=(-lim, lim), title=f"{name}: trajectories", xlabel=f"x ({unit})",
           ylabel=f"y ({unit})")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", framealpha=0.85)
    return _save(fig, out / f"{name}.png")


def figures_command(args: argparse.Namespace) -> int:
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        print(f"nfatc figures: error: --out: cannot create {out}: {error}", file=__import__("sys").stderr)
        return 2
    for path in (shapes(out), phi_cut(out), phi_map(out), trajectories(out, "stream_crossing"),
                 trajectories(out, "stream_crossing_emergency"), trajectories(out, "three_obstacles")):
        print(path)
    return 0
