"""bench/safety_mc.py: one run's record carries the figures compare_mc pairs (metrics, the judged
encounters, progress and stretch, and the same per priority class)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from nav_core import generator

_PATH = Path(__file__).resolve().parents[1] / "bench" / "safety_mc.py"
_SPEC = importlib.util.spec_from_file_location("safety_mc", _PATH)
safety_mc = importlib.util.module_from_spec(_SPEC)
sys.modules.setdefault("safety_mc", safety_mc)
_SPEC.loader.exec_module(safety_mc)


@pytest.fixture
def small_family(monkeypatch):
    family = safety_mc.Family("tiny2", lambda s: generator.random_sector(
        8, s, sector_radius=30.0, priorities=(1, 2), duration=600.0, name=f"tiny2_s{s}", clear_seconds=60.0), "atc")
    monkeypatch.setitem(safety_mc.FAMILIES, "tiny2", family)
    return family


def test_a_run_record_has_per_class_figures_that_add_up_to_the_totals(small_family):
    record = safety_mc.run_one(("tiny2", "default", "envelope", 3))
    assert record["error"] is None, record["error"]
    by_class = record["by_class"]
    assert set(by_class) == {"1", "2"}
    assert record["stretch"] and record["progress"]          # some arrived, so the sums below are not empty
    assert sorted(v for c in by_class.values() for v in c["progress"]) == sorted(record["progress"])
    assert sorted(v for c in by_class.values() for v in c["stretch"]) == sorted(record["stretch"])
    assert "last_resort_pair_steps" in record["metrics"] and isinstance(record["judged"], list)
