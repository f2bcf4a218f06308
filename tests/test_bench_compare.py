"""bench/compare_mc.py: the paired comparison of two safety Monte-Carlo outputs (pairing by seed,
the paired standard error, the CLI's exit codes)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "bench" / "compare_mc.py"
_SPEC = importlib.util.spec_from_file_location("compare_mc", _PATH)
compare_mc = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(compare_mc)


def _record(family: str, seed: int, onsets: int, escapable: int = 0, stalled: int = 0, error: str | None = None,
            envelope: str = "default") -> dict:
    judged = [{"escape_in_traffic": i < escapable, "escape_alone": True} for i in range(max(onsets, escapable))]
    return {"family": family, "envelope": envelope, "law": "envelope", "seed": seed, "error": error,
            "metrics": {"los_controlled": onsets, "stalled": stalled}, "judged": judged}


def test_runs_pair_by_seed_and_unpaired_or_failed_runs_are_left_out():
    before = [_record("a", 1, 2), _record("a", 2, 0), _record("a", 3, 1), _record("b", 1, 5, envelope="tight")]
    after = [_record("a", 2, 1), _record("a", 1, 0), _record("a", 3, 4, error="Traceback"),
             _record("b", 1, 5, envelope="default")]
    pairs, left_out = compare_mc.pair_runs(before, after)
    assert [(a["seed"], b["seed"]) for a, b in pairs] == [(1, 1), (2, 2)]
    assert left_out == 4                     # a/3 failed after, b/1 has no partner of the same envelope (x2)
    rows = compare_mc.compare(pairs)
    assert [r["family"] for r in rows] == ["a", "all"]
    assert rows[0]["onsets"]["before"] == 2 and rows[0]["onsets"]["after"] == 1 and rows[0]["onsets"]["diff"] == -1


def test_the_standard_error_is_that_of_the_paired_differences():
    rng = np.random.default_rng(3)
    base = rng.poisson(2.0, 50)
    shift = rng.integers(-2, 3, 50)
    before = [_record("f", s, int(v)) for s, v in enumerate(base)]
    after = [_record("f", s, int(max(v + d, 0))) for s, (v, d) in enumerate(zip(base, shift))]
    row = compare_mc.compare(compare_mc.pair_runs(before, after)[0])[-1]
    diff = np.maximum(base + shift, 0) - base
    assert row["onsets"]["diff"] == diff.sum()
    assert row["onsets"]["se"] == pytest.approx(np.std(diff, ddof=1) * math.sqrt(50))
    assert row["onsets"]["z"] == pytest.approx(diff.sum() / (np.std(diff, ddof=1) * math.sqrt(50)))
    # the same run on both sides: no difference at all, z 0; a uniform shift: no spread, z infinite
    same = compare_mc.compare(compare_mc.pair_runs(before, before)[0])[-1]
    assert same["onsets"]["diff"] == 0 and same["onsets"]["z"] == 0.0 and same["onsets"]["changed"] == 0
    plus_one = [_record("f", s, int(v) + 1) for s, v in enumerate(base)]
    shifted = compare_mc.compare(compare_mc.pair_runs(before, plus_one)[0])[-1]
    assert shifted["onsets"]["diff"] == 50 and shifted["onsets"]["z"] == math.inf
    # a single run has no spread: no standard error, no verdict
    one = compare_mc.compare(compare_mc.pair_runs(before[:1], plus_one[:1])[0])[-1]
    assert one["onsets"]["diff"] == 1 and math.isnan(one["onsets"]["se"]) and math.isnan(one["onsets"]["z"])
    assert " no" in compare_mc.format_rows([one]).splitlines()[-1]


def test_the_cli_prints_the_table_and_refuses_bad_input(tmp_path, capsys):
    before = {"settings": {}, "runs": [_record("classes3", s, s % 3, escapable=s % 2, stalled=s) for s in range(6)]}
    after = [_record("classes3", s, 0, stalled=s + 1) for s in range(6)]
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(before))
    b.write_text(json.dumps(after))
    assert compare_mc.main([str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "6 paired runs" in out and "classes3" in out and "all" in out
    assert compare_mc.main([str(a), str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text(json.dumps({"table": []}))
    assert compare_mc.main([str(a), str(tmp_path / "bad.json")]) == 2
    assert "runs" in capsys.readouterr().err
    other = tmp_path / "other.json"
    other.write_text(json.dumps([_record("single60", 1, 0)]))
    assert compare_mc.main([str(a), str(other)]) == 2
    assert "no run" in capsys.readouterr().err
    (tmp_path / "fields.json").write_text(json.dumps([{"family": "classes3"}]))
    assert compare_mc.main([str(a), str(tmp_path / "fields.json")]) == 2
    assert "lacks a field" in capsys.readouterr().err


def _classed(family: str, seed: int, stretch: dict[str, list[float]], gave_way: int = 0) -> dict:
    record = _record(family, seed, 0)
    record["metrics"]["last_resort_pair_steps"] = gave_way
    record["by_class"] = {c: {"stretch": v, "progress": [1.0 / x for x in v]} for c, v in stretch.items()}
    return record


def test_per_class_figures_pair_run_means_and_skip_single_class_families():
    before = [_classed("mixed", 1, {"1": [1.0, 1.2], "2": [1.5]}, gave_way=4),
              _classed("mixed", 2, {"1": [1.1], "2": [1.3, 1.7]}, gave_way=0),
              _classed("mixed", 3, {"2": [1.4]}),                       # no class-1 arrival: not paired for class 1
              _classed("one", 1, {"1": [1.0]})]
    after = [_classed("mixed", 1, {"1": [1.3, 1.5], "2": [1.5]}, gave_way=10),
             _classed("mixed", 2, {"1": [1.2], "2": [1.5]}, gave_way=2),
             _classed("mixed", 3, {"1": [1.0], "2": [1.4]}),
             _classed("one", 1, {"1": [2.0]})]
    rows = compare_mc.compare_classes(compare_mc.pair_runs(before, after)[0])
    assert [r["family"] for r in rows] == ["mixed"] * 3           # 'one' has a single class
    first = rows[0]
    assert first["class"] == "1" and first["stretch"]["runs"] == 2
    diffs = np.array([1.4 - 1.1, 1.2 - 1.1])
    assert first["stretch"]["diff"] == pytest.approx(diffs.mean())
    assert first["stretch"]["se"] == pytest.approx(np.std(diffs, ddof=1) / math.sqrt(2))
    assert rows[1]["class"] == "2" and rows[1]["stretch"]["runs"] == 3
    gave_way = rows[2]["pair_steps"]
    assert rows[2]["class"] == "gave way" and gave_way["before"] == pytest.approx(4 / 3)
    assert gave_way["after"] == pytest.approx(4.0)
    text = compare_mc.format_class_rows(rows)
    assert "last-resort pair-steps" in text and "mixed" in text
