"""`nfatc figures`: PNGs of the paper's figures, computed with nav_core (matplotlib, Agg backend).

Owns the plots only: g_ij and beta_i shapes (Figs. 1-2), the cut of G_i, beta_i, gamma_i and Phi_i
along y = 0 with three obstacles (Fig. 3), the Phi map of one agent with three obstacles and limited
sensing (Fig. 4), and the trajectories of both stream-crossing scenarios (Figs. 5-6).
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

CLASS_COLOURS = ["#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#7f7f7f"]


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
    axes[0].plot(d, g, color="#1f77b4")
    axes[0].axvline(rij, ls=":", c="grey")
    axes[0].axvline(R_s, ls="--", c="grey")
    axes[0].set(xlabel=r"$\|q_i - q_j\|$", ylabel=r"$g_{ij}$", title=r"obstacle function ($r_{ij}$=1, $R_s$=3)")
    axes[1].plot(rho, beta, color="#2ca02c")
    axes[1].axvline(R_w - R_s, ls="--", c="grey")
    axes[1].axvline(R_w - r, ls=":", c="grey")
    axes[1].set(xlabel=r"$\|q_i\|$", ylabel=r"$\beta_i$", title=r"workspace boundary ($R_w$=20)")
    for ax in axes:
        ax.grid(alpha=0.3)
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
        ax.axvspan(w.position[j, 0] - w.radius[j], w.position[j, 0] + w.radius[j], color="#d62728", alpha=0.08)
    ax.set(xlabel="x (y = 0)", ylim=(-0.05, 1.6), title="three obstacles, limited sensing: the field along y = 0")
    ax.legend(loc="upper right", ncol=4)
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


def trajectories(out: Path, name: str) -> Path:
    """The paths of a scenario run to its end (Figs. 5 and 6 for the stream scenarios)."""
    scenario = load_scenario(name)
    sim = build_simulation(scenario)
    track = [sim.world.position.copy()]
    while sim.world.time < scenario.duration - 1e-9:
        sim.step()
        track.append(sim.world.position.copy())
    track = np.array(track)
    w = sim.world
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    for i in range(w.size):
        colour = CLASS_COLOURS[min(int(w.priority[i]), len(CLASS_COLOURS) - 1)]
        ax.plot(track[:, i, 0], track[:, i, 1], c=colour, lw=1.4, label=f"{w.callsign[i]} (class {w.priority[i]})")
        ax.plot(*track[0, i], "o", c=colour, ms=4)
        ax.plot(*w.target[i], "x", c=colour, ms=7)
    R = nf_params(scenario).workspace_radius
    lim = 1.05 * max(np.abs(track).max(), 1.0)
    ax.set(xlim=(-lim, lim), ylim=(-lim, lim), title=f"{name}: trajectories", xlabel="x", ylabel="y")
    ax.add_patch(plt.Circle((0, 0), R, fill=False, ec="grey", ls="--"))
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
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
