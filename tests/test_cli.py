"""The `nfatc` command line: run, figures and their error paths (exit code 2 with a message)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from server.cli import main


def test_run_writes_summary_json_and_csv(tmp_path, capsys):
    out, traj = tmp_path / "summary.json", tmp_path / "traj.csv"
    assert main(["run", "stream_crossing", "--duration", "40", "--json", str(out), "--csv", str(traj)]) == 0
    text = capsys.readouterr().out
    assert "LoS with a controlled aircraft" in text and "real-time factor" in text
    summary = json.loads(out.read_text())
    assert summary["los_controlled"] == 0
    assert summary["min_clearance"] > 0
    entry = {a["callsign"]: a for a in summary["aircraft"]}["A5"]
    for key in ("callsign", "priority", "mode", "arrived", "arrival_time", "bound", "min_clearance",
                "limited_steps", "max_deviation"):
        assert key in entry
    assert entry["arrived"] is True and entry["arrival_time"] < entry["bound"]
    lines = traj.read_text().splitlines()
    assert lines[0] == "t_s,callsign,x,y,heading_deg,speed,priority,mode"       # unitless scenario: no length unit
    assert len(lines) > 4000 * 5 // 2


def test_run_dt_and_duration_override(tmp_path):
    out = tmp_path / "s.json"
    assert main(["run", "sector_random_50", "--duration", "30", "--dt", "2", "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["steps"] == 15 and summary["time"] == pytest.approx(30)


@pytest.mark.parametrize("args, words", [
    (["run", "missing_scenario"], "no scenario file"),
    (["run", "stream_crossing", "--dt", "-1"], "--dt"),
    (["run", "stream_crossing", "--duration", "nan"], "--duration"),
])
def test_run_bad_input_exits_2_with_a_message(args, words, capsys):
    assert main(args) == 2
    assert words in capsys.readouterr().err


def test_bad_file_names_the_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nsector_radius: 10\nsensing_range: 3\naircraft:\n"
                   "  - {callsign: X1, x: 0, y: 0, speed: -3, radius: 0.5, target: {x: 1, y: 1}}\n")
    result = subprocess.run([sys.executable, "-m", "server.cli", "run", str(bad)], capture_output=True, text=True)
    assert result.returncode == 2
    assert "aircraft[0].speed" in result.stderr


def test_figures_are_written(tmp_path):
    assert main(["figures", "--out", str(tmp_path)]) == 0
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert {"shapes.png", "phi_cut.png", "phi_map.png", "stream_crossing.png",
            "stream_crossing_emergency.png"} <= set(pngs)
    assert all((tmp_path / name).stat().st_size > 10_000 for name in pngs)


def test_run_table_names_units_and_explains_its_rows(tmp_path, capsys):
    traj = tmp_path / "traj.csv"
    assert main(["run", "emergency_reassign", "--duration", "60", "--no-progress", "--csv", str(traj)]) == 0
    text = capsys.readouterr().out
    assert traj.read_text().splitlines()[0] == "t_s,callsign,x_nm,y_nm,heading_deg,speed_kt,priority,mode"
    for row in ("still flying at the end [aircraft]", "stalled at least once [aircraft]",
                "boundary violations [onsets]", "max speed demand [x u_d]", "min clearance [nm]",
                "real-time factor [sim s per wall s]"):
        assert row in text, row
    assert "notes:" in text and "before the envelope's speed limit" in text
    header = next(line for line in text.splitlines() if line.startswith("callsign"))
    for column in ("t_arr[s]", "bound[s]", "min_clr[nm]", "limited[steps]", "progress[x u_d]", "demand[x u_d]"):
        assert column in header, column


def test_summary_json_writes_unbounded_as_inf_and_undefined_as_null():
    from server.run_cli import json_ready

    out = json_ready({"max_speed_demand": float("inf"), "delay": float("nan"), "n": np.int64(3),
                      "aircraft": [{"max_speed_demand": -float("inf")}]})
    assert json.loads(json.dumps(out, allow_nan=False)) == {"max_speed_demand": "inf", "delay": None, "n": 3,
                                                            "aircraft": [{"max_speed_demand": "-inf"}]}


def test_progress_bar_shows_share_and_sim_time():
    import io

    from server.run_cli import ProgressBar

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    stream = Terminal()
    bar = ProgressBar(120.0, stream=stream)
    bar(30.0, 120.0)
    assert "25.0%" in stream.getvalue() and "t=    30.0 s of 120 s" in stream.getvalue()
    quiet = Terminal()
    ProgressBar(120.0, stream=quiet, enabled=False)(30.0, 120.0)       # --no-progress
    assert quiet.getvalue() == ""


def test_trajectory_figures_explain_their_marks(tmp_path):
    from server.figures import _colours, trajectories
    from nav_core.state import Mode

    colours = _colours(np.array([1, 1, 1, 1, 2, 0]), np.array([Mode.NORMAL] * 5 + [Mode.OBSTACLE]))
    assert len(set(colours[:4])) == 4 and colours[5] != colours[0]        # a stream is not one colour
    assert trajectories(tmp_path, "three_obstacles").stat().st_size > 10_000
