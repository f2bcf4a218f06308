"""`nfatc report`: the tables and plots of a batch's Parquet results.

Owns the report of one `nfatc batch` output directory: the per-cell table (runs, errors, runs with
a LoS, LoS onsets, stuck runs, aircraft still flying, progress, stretch, worst arrival / bound,
limited-step share; rates with 95 % Wilson intervals, means with 95 % Student-t intervals over the
runs), the plots (PNG: LoS rate and progress vs density and vs every varied parameter, the
arrival / bound histogram, the speed-change-rate histogram) and one self-contained HTML page with
the table and the PNGs embedded (base64).  Every aggregation is a DuckDB query over the Parquet
files; numpy only turns the aggregates into intervals.  Works on a finished batch (DIR/*.parquet)
or, when those are missing, on the parts of an interrupted one (DIR/parts/*/).
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

CONFIDENCE_Z = 1.959963984540054       # two-sided 95 % normal quantile (Wilson intervals)
DENSITY_PARAMETERS = ("n_aircraft", "density", "sector_radius")   # what moves the density of a family
MAX_PARAMETER_PLOTS = 8
FAILURE_LINES = 40


class ReportError(ValueError):
    """The directory is not a batch's output (or holds no runs)."""


@dataclass
class Report:
    html: Path
    pngs: list[Path]
    csv: Path
    text: str
    cells: dict[str, np.ndarray] = field(default_factory=dict)


# --------------------------------------------------------------------------- queries
def _sql_path(path: Path | str) -> str:
    return "'" + str(path).replace("'", "''") + "'"


def _columns(con: Any, sql: str) -> dict[str, np.ndarray]:
    """A query's result as {column: numpy array} (numbers as float with NaN for NULL)."""
    cursor = con.execute(sql)
    names = [d[0] for d in cursor.description]
    rows = cursor.fetchall()
    out: dict[str, np.ndarray] = {}
    for index, name in enumerate(names):
        values = [row[index] for row in rows]
        numeric = all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
                      or type(v).__name__ == "Decimal" for v in values)
        if numeric and values:
            out[name] = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
        else:
            out[name] = np.array(values, dtype=object)
    return out


def _open(directory: Path) -> tuple[Any, set[str]]:
    """A DuckDB connection with views runs / aircraft over the directory's Parquet; the views made."""
    import duckdb

    con = duckdb.connect()
    made: set[str] = set()
    for table in ("runs", "aircraft"):
        whole = directory / f"{table}.parquet"
        parts = directory / "parts" / table
        if whole.exists():
            source = _sql_path(whole)
        elif parts.is_dir() and any(parts.glob("*.parquet")):
            source = _sql_path(parts / "*.parquet")
        else:
            continue
        con.execute(f"CREATE VIEW {table} AS SELECT * FROM read_parquet({source})")
        made.add(table)
    return con, made


CELL_QUERY = """
SELECT cell_id,
       any_value(cell_label) AS cell, any_value(family) AS family, min(cell_index) AS cell_index,
       any_value(params) AS params, any_value(units) AS units,
       count(*) AS runs,
       count(*) FILTER (WHERE status = 'error') AS errors,
       count(*) FILTER (WHERE status = 'ok') AS ok_runs,
       count(*) FILTER (WHERE los_controlled > 0) AS los_runs,
       sum(los_controlled) AS los_events,
       count(*) FILTER (WHERE stalled > 0 OR past_bound > 0) AS stuck_runs,
       avg(still_flying) AS still_flying,
       avg(density) AS density,
       avg(progress_median) AS progress, stddev_samp(progress_median) AS progress_sd,
       count(progress_median) AS progress_n,
       avg(stretch_median) AS stretch, stddev_samp(stretch_median) AS stretch_sd, count(stretch_median) AS stretch_n,
       avg(worst_arrival_ratio) AS arrival_bound, stddev_samp(worst_arrival_ratio) AS arrival_bound_sd,
       count(worst_arrival_ratio) AS arrival_bound_n,
       avg(limited_share) AS limited, stddev_samp(limited_share) AS limited_sd, count(limited_share) AS limited_n
FROM runs GROUP BY cell_id ORDER BY cell_index
"""


def wilson(successes: np.ndarray, trials: np.ndarray, z: float = CONFIDENCE_Z) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval (low, high) of successes / trials, vectorised; NaN where trials = 0."""
    n = np.asarray(trials, dtype=float)
    k = np.asarray(successes, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return np.clip(centre - half, 0, 1), np.clip(centre + half, 0, 1)


def t_half_width(sd: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Half-width of the 95 % Student-t interval of a mean; NaN for fewer than two values."""
    from scipy.stats import t as student

    n = np.asarray(n, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        quantile = student.ppf(0.975, np.where(n > 1, n - 1, np.nan))
        return quantile * np.asarray(sd, dtype=float) / np.sqrt(n)


def cell_table(con: Any) -> dict[str, np.ndarray]:
    """One entry per cell (CELL_QUERY) plus intervals: los_rate(_low/_high), <mean>_ci."""
    cells = _columns(con, CELL_QUERY)
    trials = cells["ok_runs"]
    with np.errstate(invalid="ignore", divide="ignore"):
        cells["los_rate"] = cells["los_runs"] / trials
        cells["stuck_rate"] = cells["stuck_runs"] / trials
    cells["los_low"], cells["los_high"] = wilson(cells["los_runs"], trials)
    for name in ("progress", "stretch", "arrival_bound", "limited"):
        cells[f"{name}_ci"] = t_half_width(cells[f"{name}_sd"], cells[f"{name}_n"])
    return cells


def failing_runs(con: Any) -> dict[str, np.ndarray]:
    return _columns(con, "SELECT run_id, cell_label, seed, failure, los_controlled, stalled, past_bound, "
                         "coalesce(string_split(error, chr(10))[-1], '') AS error FROM runs "
                         "WHERE failure <> '' ORDER BY run_id")


def arrival_histogram(con: Any, has_aircraft: bool, bins: int = 40) -> dict[str, np.ndarray]:
    """Counts of arrival / bound in ``bins`` equal bins over [0, max]: every arrived aircraft (the
    aircraft table), else each run's worst."""
    source, column = ("aircraft", "arrival_ratio") if has_aircraft else ("runs", "worst_arrival_ratio")
    top = _columns(con, f"SELECT max({column}) AS top FROM {source}")["top"]
    top = float(top[0]) if top.size and np.isfinite(top[0]) and top[0] > 0 else 1.0
    width = top / bins
    hist = _columns(con, f"SELECT least(floor({column} / {width!r})::BIGINT, {bins - 1}) AS bin, count(*) AS n "
                         f"FROM {source} WHERE {column} IS NOT NULL GROUP BY bin ORDER BY bin")
    counts = np.zeros(bins)
    if hist["bin"].size:
        counts[hist["bin"].astype(np.int64)] = hist["n"]
    return {"edges": np.linspace(0.0, top, bins + 1), "counts": counts,
            "what": "arrived aircraft" if has_aircraft else "runs (worst aircraft)"}


def speed_change_histogram(con: Any) -> dict[str, dict[str, np.ndarray]]:
    """Per unit system: |du/dt| counts per bin of nav_core.engine.SPEED_CHANGE_EDGES summed over
    every run (bin b: edges[b-1]..edges[b]; bin 0 below the first edge; the last one overflow)."""
    rows = _columns(con, "SELECT units, i - 1 AS bin, sum(c) AS n FROM (SELECT units, unnest(speed_change_counts) AS c, "
                         "generate_subscripts(speed_change_counts, 1) AS i FROM runs WHERE status = 'ok') "
                         "GROUP BY units, bin HAVING sum(c) > 0 ORDER BY units, bin")
    out: dict[str, dict[str, np.ndarray]] = {}
    for units in sorted(set(rows["units"].tolist())) if rows["units"].size else []:
        mine = rows["units"] == units
        out[str(units)] = {"bin": rows["bin"][mine].astype(np.int64), "count": rows["n"][mine]}
    return out


# --------------------------------------------------------------------------- plots
def _figure_png(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def _series_keys(cells: dict[str, np.ndarray], params: list[dict[str, Any]], x_names: tuple[str, ...],
                 varied: list[str]) -> list[str]:
    """Series of a plot: the family and the varied parameters not on the x axis."""
    keys = []
    for index, p in enumerate(params):
        rest = [f"{name}={_value_text(p.get(name))}" for name in varied if name not in x_names]
        keys.append(", ".join([str(cells["family"][index] or "scenario"), *rest]))
    return keys


def _value_text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def _rate_and_progress_plot(cells: dict[str, np.ndarray], x: np.ndarray, keys: list[str], xlabel: str,
                            categorical: list[str] | None, title: str, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    for key in dict.fromkeys(keys):
        mine = np.flatnonzero(np.array(keys) == key)
        mine = mine[np.argsort(x[mine], kind="stable")]
        rate = cells["los_rate"][mine]
        low, high = cells["los_low"][mine], cells["los_high"][mine]
        left.errorbar(x[mine], rate, yerr=[rate - low, high - rate], marker="o", capsize=3, label=key)
        right.errorbar(x[mine], cells["progress"][mine], yerr=np.nan_to_num(cells["progress_ci"][mine]),
                       marker="o", capsize=3, label=key)
    left.set_ylabel("share of runs with a LoS (95 % Wilson)")
    right.set_ylabel("median progress [x u_d] (mean over runs, 95 % t)")
    for ax in (left, right):
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
        if categorical is not None:
            ax.set_xticks(range(len(categorical)), categorical, rotation=20)
    left.set_ylim(-0.02, 1.02)
    handles, labels = left.get_legend_handles_labels()
    if len(labels) > 1:
        left.legend(fontsize=7)
    fig.suptitle(title)
    return _figure_png(fig, path)


def _histogram_plot(edges: np.ndarray, counts: np.ndarray, xlabel: str, title: str, path: Path,
                    log_x: bool = False) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4))
    ax.stairs(counts, edges, fill=True, alpha=0.7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    if log_x:
        ax.set_xscale("log")
    positive = counts[counts > 0]
    if positive.size and positive.max() > 100 * positive.min():
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.set_title(title)
    return _figure_png(fig, path)


def _empty_plot(title: str, message: str, path: Path) -> Path:
    """A plot with nothing to show: its title and why (so a report always has the same figures)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 2.5))
    ax.axis("off")
    ax.text(0.5, 0.5, message, ha="center", va="center")
    ax.set_title(title)
    return _figure_png(fig, path)


def _speed_change_plots(hist: dict[str, dict[str, np.ndarray]], out: Path) -> list[Path]:
    from nav_core.engine import SPEED_CHANGE_EDGES
    from nav_core.metrics import speed_change_unit
    from nav_core.scenario import Units

    paths = []
    for units, data in hist.items():
        scale = Units(units)
        edges = np.asarray(scale.speed_out(SPEED_CHANGE_EDGES), dtype=float)
        inside = (data["bin"] >= 1) & (data["bin"] < edges.size)   # bin 0: no change; last: overflow
        zero = int(data["count"][data["bin"] == 0].sum())
        if not inside.any():
            paths.append(_empty_plot(f"speed-change rate of controlled aircraft-steps ({units})",
                                     f"no speed change in {zero} controlled aircraft-steps",
                                     out / f"speed_change_{units}.png"))
            continue
        counts = np.zeros(edges.size - 1)
        counts[data["bin"][inside] - 1] = data["count"][inside]
        used = np.flatnonzero(counts)
        lo, hi = used.min(), used.max() + 1
        paths.append(_histogram_plot(edges[lo:hi + 1], counts[lo:hi], f"|du/dt| [{speed_change_unit(scale)}]",
                                     f"speed-change rate of controlled aircraft-steps ({units}; "
                                     f"{zero} steps without a change)", out / f"speed_change_{units}.png",
                                     log_x=True))
    return paths


# --------------------------------------------------------------------------- text and HTML
def _fmt(value: float, spec: str = ".3f") -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else format(value, spec)


def _mean_ci(mean: float, ci: float, spec: str = ".3f") -> str:
    if not math.isfinite(mean):
        return "-"
    return f"{mean:{spec}} ± {ci:{spec}}" if math.isfinite(ci) else f"{mean:{spec}}"


TABLE_HEADER = ("cell", "runs", "errors", "LoS runs [95% CI]", "LoS events", "stuck runs", "still flying/run",
                "progress", "stretch", "arrival/bound (worst)", "limited steps %")


def table_rows(cells: dict[str, np.ndarray]) -> list[tuple[str, ...]]:
    rows = []
    for i in range(cells["cell_id"].size):
        rate = cells["los_rate"][i]
        los = "-" if not math.isfinite(rate) else \
            f"{int(cells['los_runs'][i])} ({100 * rate:.0f}%, {100 * cells['los_low'][i]:.0f}-{100 * cells['los_high'][i]:.0f})"
        rows.append((str(cells["cell"][i]), f"{int(cells['runs'][i])}", f"{int(cells['errors'][i])}", los,
                     _fmt(cells["los_events"][i], ".0f"), _fmt(cells["stuck_runs"][i], ".0f"),
                     _fmt(cells["still_flying"][i], ".2f"),
                     _mean_ci(cells["progress"][i], cells["progress_ci"][i]),
                     _mean_ci(cells["stretch"][i], cells["stretch_ci"][i]),
                     _mean_ci(cells["arrival_bound"][i], cells["arrival_bound_ci"][i]),
                     _mean_ci(100 * cells["limited"][i], 100 * cells["limited_ci"][i], ".1f")))
    return rows


def text_table(rows: list[tuple[str, ...]]) -> str:
    widths = [max(len(h), *(len(r[k]) for r in rows)) if rows else len(h) for k, h in enumerate(TABLE_HEADER)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(TABLE_HEADER, widths))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in rows]
    return "\n".join(lines)


def html_page(title: str, intro: str, rows: list[tuple[str, ...]], failures: dict[str, np.ndarray],
              pngs: list[Path], directory: Path) -> str:
    esc = html.escape
    head = "".join(f"<th>{esc(h)}</th>" for h in TABLE_HEADER)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>" for row in rows)
    fail = ""
    if failures["run_id"].size:
        items = "".join(
            f"<li><code>{esc(str(rid))}</code> {esc(str(kind))} ({esc(str(label))}, seed {int(seed)}): "
            f"<code>nfatc run {esc(str(directory / 'failures' / (str(rid) + '.yaml')))}</code>"
            f"{' &mdash; ' + esc(str(err)) if err else ''}</li>"
            for rid, kind, label, seed, err in list(zip(failures["run_id"], failures["failure"],
                                                        failures["cell_label"], failures["seed"],
                                                        failures["error"]))[:FAILURE_LINES])
        more = failures["run_id"].size - FAILURE_LINES
        fail = f"<h2>Failing runs ({failures['run_id'].size})</h2><ul>{items}</ul>" + \
            (f"<p>... and {more} more (runs.parquet, column failure)</p>" if more > 0 else "")
    images = "".join(
        f'<figure><img alt="{esc(p.stem)}" src="data:image/png;base64,'
        f'{base64.b64encode(p.read_bytes()).decode()}"><figcaption>{esc(p.stem)}</figcaption></figure>'
        for p in pngs)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5rem; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.85rem; }}
th, td {{ border: 1px solid #ccc; padding: 0.25rem 0.5rem; text-align: right; }}
th:first-child, td:first-child {{ text-align: left; }}
th {{ background: #f0f0f0; }}
img {{ max-width: 100%; }}
figure {{ margin: 1rem 0; }}
</style></head><body>
<h1>{esc(title)}</h1>
<p>{esc(intro)}</p>
<h2>Per cell</h2>
<p>Rates with 95 % Wilson intervals over the runs that completed; means &plusmn; the 95 % Student-t half-width over
the runs (progress and stretch: each run's median; arrival/bound: each run's worst aircraft; limited steps: share of
controlled aircraft-steps at an envelope limit). Stuck: an aircraft found stalled or flying past its time bound.</p>
<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>
{fail}
<h2>Plots</h2>
{images}
</body></html>
"""


# --------------------------------------------------------------------------- the report
def write_report(directory: str | Path, out: str | Path | None = None) -> Report:
    """Tables, PNGs and report.html of a batch output directory into ``out`` (default DIR/report)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise ReportError(f"{directory}: no such directory")
    con, views = _open(directory)
    if "runs" not in views:
        raise ReportError(f"{directory}: no runs (not an `nfatc batch` output directory, or nothing finished)")
    meta_path = directory / "batch.json"
    meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.exists() else {}
    out = Path(out) if out is not None else directory / "report"
    out.mkdir(parents=True, exist_ok=True)
    cells = cell_table(con)
    if cells["cell_id"].size == 0:
        raise ReportError(f"{directory}: the runs table is empty")
    params = [json.loads(p) for p in cells["params"]]
    varied = meta.get("varied") or [n for n in dict.fromkeys(k for p in params for k in p)
                                    if len({json.dumps(p.get(n), sort_keys=True) for p in params}) > 1]
    pngs: list[Path] = []
    density = cells["density"]
    if np.isfinite(density).any():
        keys = _series_keys(cells, params, DENSITY_PARAMETERS, varied)
        pngs.append(_rate_and_progress_plot(cells, density, keys, "density [aircraft per 1000 nm^2 (units^2)]", None,
                                            "LoS rate and progress vs density", out / "vs_density.png"))
    for name in varied[:MAX_PARAMETER_PLOTS]:
        values = [p.get(name) for p in params]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        if numeric:
            x, categories = np.array(values, dtype=float), None
        else:
            categories = list(dict.fromkeys(_value_text(v) for v in values))
            x = np.array([categories.index(_value_text(v)) for v in values], dtype=float)
        keys = _series_keys(cells, params, (name,), varied)
        safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in name)
        pngs.append(_rate_and_progress_plot(cells, x, keys, name, categories, f"LoS rate and progress vs {name}",
                                            out / f"vs_{safe}.png"))
    arrival = arrival_histogram(con, "aircraft" in views)
    if arrival["counts"].sum():
        pngs.append(_histogram_plot(arrival["edges"], arrival["counts"], "arrival time / bound 1/(u_d eps)",
                                    f"arrival / bound, {arrival['what']}", out / "arrival_bound.png"))
    else:
        pngs.append(_empty_plot("arrival / bound", "no aircraft arrived", out / "arrival_bound.png"))
    pngs += _speed_change_plots(speed_change_histogram(con), out)

    rows = table_rows(cells)
    csv_path = out / "cells.csv"
    with open(csv_path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(TABLE_HEADER)
        writer.writerows(rows)
    failures = failing_runs(con)
    runs = int(cells["runs"].sum())
    name = meta.get("experiment") or str(cells["family"][0] or "experiment")
    partial = "" if (directory / "runs.parquet").exists() else " (partial: read from the parts of an unfinished batch)"
    intro = (f"{runs} runs in {cells['cell_id'].size} cells{partial}; varied: {', '.join(varied) or 'nothing'}; "
             f"{failures['run_id'].size} failing runs, {int(cells['errors'].sum())} errors.")
    page = out / "report.html"
    page.write_text(html_page(f"nfatc batch report: {name}", intro, rows, failures, pngs, directory),
                    encoding="utf-8")
    text = f"{name}: {intro}\n\n{text_table(rows)}"
    con.close()
    return Report(html=page, pngs=pngs, csv=csv_path, text=text, cells=cells)
