"""`nfatc batch` and `nfatc report`: experiment files and their expansion, determinism over worker
counts (a LocalCluster of 2 workers writes the same Parquet as 1 and as the plain loop), resume,
failing runs recorded and reproduced by `nfatc run` from their YAML, the report, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from server.batch import TABLES, TIMING_COLUMNS, run_batch
from server.cli import main
from server.experiment import (ExperimentError, build_run_scenario, bundled_experiments, expand, load_experiment,
                               parse_experiment)
from server.report import write_report

SMALL = """\
name: small
seed: 7
replicates: 2
base:
  family: sector
  params: {duration: 90, sector_radius: 40}
grid:
  n_aircraft: [3, 5]
record:
  trajectory_every: 30
"""

# a run that must lose separation (90 deg crossing, no turn, fixed speed) and one whose traffic
# cannot be built (the crossing starts outside the sector): a LoS failure and an error
FAILING = """\
name: failing
base:
  family: crossing
  params: {distance: 12, duration: 200, limits.turn_rate_max: 0.000001, limits.speed_min: 450,
           limits.speed_max: 450}
cases:
  - {}
  - {distance: 80}
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def tables(directory: Path) -> dict[str, object]:
    out = {}
    for table in TABLES:
        path = directory / f"{table}.parquet"
        if path.exists():
            t = pq.read_table(path)
            out[table] = t.drop_columns([c for c in TIMING_COLUMNS if c in t.column_names])
    return out


# --------------------------------------------------------------------------- schema and expansion
def test_expansion_is_deterministic_and_order_free():
    data = dict(name="e", seed=3, replicates=3, base=dict(family="sector"),
                grid={"n_aircraft": [4, 8], "envelope": ["default", "tight"]})
    specs = expand(parse_experiment(data))
    assert len(specs) == 12 and [s.run_id for s in specs] == sorted(s.run_id for s in specs)
    assert specs == expand(parse_experiment(data))
    swapped = dict(data, grid={"envelope": ["tight", "default"], "n_aircraft": [8, 4]})
    assert {(s.run_id, s.seed) for s in expand(parse_experiment(swapped))} == {(s.run_id, s.seed) for s in specs}
    assert len({s.seed for s in specs}) == 12                       # independent seeds per cell
    paired = {(s.replicate, s.seed) for s in expand(parse_experiment(dict(data, paired=True)))}
    assert len(paired) == 3                                         # replicate k: one seed in every cell
    grown = dict(data, grid={"n_aircraft": [4, 8, 16], "envelope": ["default", "tight"]})
    assert {s.run_id for s in specs} < {s.run_id for s in expand(parse_experiment(grown))}


def test_bundled_experiments_expand_and_build():
    bundled = bundled_experiments()
    assert {"quick", "sector_density", "mixed_classes", "faulty_crossers", "emergencies", "matched_traffic",
            "holding", "holding_aircraft", "circles"} <= set(bundled)
    for name, path in bundled.items():
        experiment, scenario = load_experiment(path)
        specs = expand(experiment, scenario)
        assert specs, name
        built = build_run_scenario(specs[0])
        assert built.name.startswith(experiment.name) and built.aircraft, name


@pytest.mark.parametrize("text, field", [
    ("name: x\nbase: {family: nope}\n", "base"),
    ("name: x\nbase: {family: sector}\ngrid: {n_aircraft: [10, 0]}\n", "grid.n_aircraft[1]"),
    ("name: x\nbase: {family: sector, params: {wingspan: 3}}\n", "base.params.wingspan"),
    ("name: x\nbase: {family: sector}\ncases: [{controller.kk: 3}]\n", "cases[0].controller.kk"),
    ("name: x\nbase: {family: sector}\nreplicate: 3\n", "replicate"),
    ("name: x\nbase: {family: sector\n", "line"),
    ("name: x\nbase: {family: sector}\ngrid: {envelope: [default, wobbly]}\n", "grid.envelope[1]"),
])
def test_bad_experiment_exits_2_naming_the_field(tmp_path, capsys, text, field):
    path = write(tmp_path, "bad", text)
    assert main(["batch", str(path), "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("nfatc batch: error:") and field in err
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- execution
def test_two_workers_same_parquet_as_one_and_as_the_plain_loop(tmp_path):
    path = write(tmp_path, "small", SMALL)
    outs = {workers: tmp_path / f"out{workers}" for workers in (0, 1, 2)}
    for workers, out in outs.items():
        result = run_batch(path, out, workers=workers, progress=False)
        assert result.runs == result.ran == 4 and result.errors == 0
    first = tables(outs[0])
    assert set(first) == {"runs", "aircraft", "trajectories"}
    assert first["runs"].num_rows == 4 and first["aircraft"].num_rows == 2 * (3 + 5)
    for workers in (1, 2):
        other = tables(outs[workers])
        for name, table in first.items():
            assert table.equals(other[name]), (workers, name)
    runs = pq.read_table(outs[2] / "runs.parquet").to_pylist()
    assert all(r["wall_s"] > 0 and r["cpu_s"] > 0 for r in runs)
    assert {r["p_n_aircraft"] for r in runs} == {3, 5} and all(r["steps"] == 90 for r in runs)


def test_resume_skips_finished_runs(tmp_path):
    path = write(tmp_path, "small", SMALL)
    out = tmp_path / "out"
    run_batch(path, out, workers=0, progress=False)
    before = tables(out)
    parts = sorted((out / "parts" / "runs").glob("*.parquet"))
    kept = {p: p.stat().st_mtime_ns for p in parts[1:]}
    parts[0].unlink()                                   # as if the batch had been killed during that run
    (out / "runs.parquet").unlink()
    again = run_batch(path, out, workers=0, progress=False)
    assert (again.ran, again.resumed) == (1, 3)
    assert all(p.stat().st_mtime_ns == mtime for p, mtime in kept.items())
    for name, table in tables(out).items():
        assert table.equals(before[name]), name
    assert run_batch(path, out, workers=0, progress=False).ran == 0


def test_failing_runs_recorded_and_reproduced_from_their_yaml(tmp_path, capsys):
    path = write(tmp_path, "failing", FAILING)
    out = tmp_path / "out"
    assert main(["batch", str(path), "--out", str(out), "--workers", "0", "--no-progress"]) == 1  # one run raised
    runs = {r["p_distance"]: r for r in pq.read_table(out / "runs.parquet").to_pylist()}
    los, error = runs[12.0], runs[80.0]
    assert los["status"] == "ok" and los["failure"] == "los" and los["los_controlled"] >= 1
    assert error["status"] == "error" and error["failure"] == "error" and "outside the sector" in error["error"]
    failures = sorted((out / "failures").glob("*.yaml"))
    assert [p.stem for p in failures] == [los["run_id"]]          # no scenario to save for the build error
    summary = tmp_path / "again.json"
    capsys.readouterr()
    assert main(["run", str(failures[0]), "--json", str(summary), "--no-progress"]) == 0
    again = json.loads(summary.read_text())
    for key in ("steps", "los_controlled", "min_clearance", "deepest_intrusion", "arrivals", "progress_median"):
        assert again[key] == pytest.approx(los[key], rel=1e-12, abs=1e-12), key


def test_report_renders(tmp_path, capsys):
    path = write(tmp_path, "small", SMALL)
    out = tmp_path / "out"
    run_batch(path, out, workers=0, progress=False)
    report = write_report(out)
    assert report.html.exists() and report.csv.exists()
    names = {p.name for p in report.pngs}
    assert {"vs_density.png", "vs_n_aircraft.png", "arrival_bound.png", "speed_change_atc.png"} <= names
    assert all(p.stat().st_size > 1000 for p in report.pngs)
    page = report.html.read_text()
    assert page.count('src="data:image/png;base64,') == len(report.pngs) and "n_aircraft=3" in page
    assert "src=\"http" not in page and "<script" not in page          # self-contained
    assert main(["report", str(out), "--out", str(tmp_path / "rep")]) == 0
    text = capsys.readouterr().out
    assert "LoS runs" in text and "n_aircraft=5" in text and (tmp_path / "rep" / "report.html").exists()
    assert main(["report", str(tmp_path / "nowhere")]) == 2


def test_report_of_an_interrupted_batch_reads_the_parts(tmp_path):
    path = write(tmp_path, "small", SMALL)
    out = tmp_path / "out"
    run_batch(path, out, workers=0, progress=False)
    for table in TABLES:
        (out / f"{table}.parquet").unlink(missing_ok=True)
    report = write_report(out)
    assert "partial" in report.html.read_text() and int(report.cells["runs"].sum()) == 4


def test_bad_parameter_of_a_scenario_base(tmp_path):
    text = "name: x\nbase: {scenario: stream_crossing}\ngrid: {n_aircraft: [3]}\n"
    with pytest.raises(ExperimentError, match=r"grid.n_aircraft\[0\]: unknown parameter of a scenario base"):
        experiment, scenario = load_experiment(write(tmp_path, "x", text))
        expand(experiment, scenario)

