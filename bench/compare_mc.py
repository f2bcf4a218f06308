"""Paired comparison of two safety Monte-Carlo outputs: is a difference bigger than the noise?

    python bench/compare_mc.py BEFORE.json AFTER.json [--families a,b,...]

BEFORE and AFTER are ``bench/safety_mc.py --json`` outputs (or plain lists of its per-run records)
of two versions of the controller on the same seeds.  Runs are paired by (family, envelope, law,
seed); a run missing or failed on either side is left out and counted.  Per family, and over all
paired runs, for LoS onsets involving a controlled aircraft, encounters with an escape in traffic
(the issue's target) and aircraft found stalled: the totals before and after, their difference,
and the standard error of that difference from the spread of the per-run differences
(sd x sqrt(n): the trajectories are chaotic, so a change anywhere re-rolls every run it touches,
and the paired spread is the noise such a change meets), and z = difference / SE.  ``yes`` where
|z| >= 2.

Why: on these families one run's onset count is a few LoS with a long tail, and a controller change
moves half of the runs' counts either way.  Measured on 240 runs (single60 x 60, classes3 x 90,
faulty x 60, emergency x 30), a 22 % drop in onsets (134 -> 104) is 1.9 SE; an 80-run set has
an SE of about 10 onsets, so differences of 10-20 % on such a set say nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Callable

import numpy as np

Key = tuple[str, str, str, int]

QUANTITIES: dict[str, Callable[[dict[str, Any]], int]] = {
    "onsets": lambda r: int(r["metrics"]["los_controlled"]),
    "esc-tr": lambda r: sum(1 for e in r.get("judged", []) if e["escape_in_traffic"]),
    "stalled": lambda r: int(r["metrics"]["stalled"]),
}
SIGNIFICANT_Z = 2.0


def load_runs(path: str) -> list[dict[str, Any]]:
    """The per-run records of a safety_mc --json output (or of a plain list of records)."""
    with open(path, encoding="utf-8") as handle:
        data = json.load(handle)
    runs = data.get("runs") if isinstance(data, dict) else data
    if not isinstance(runs, list):
        raise ValueError(f"{path}: neither a safety_mc --json output (with 'runs') nor a list of run records")
    return runs


def _key(record: dict[str, Any]) -> Key:
    return (str(record["family"]), str(record.get("envelope", "default")), str(record.get("law", "envelope")),
            int(record["seed"]))


def pair_runs(before: list[dict[str, Any]], after: list[dict[str, Any]]
              ) -> tuple[list[tuple[dict, dict]], int]:
    """The runs present and without error on both sides, paired by (family, envelope, law, seed),
    in key order; and how many runs of either side were left out."""
    def usable(records: list[dict[str, Any]]) -> dict[Key, dict]:
        return {_key(r): r for r in records if not r.get("error")}

    a, b = usable(before), usable(after)
    common = sorted(set(a) & set(b))
    left_out = len(before) + len(after) - 2 * len(common)
    return [(a[k], b[k]) for k in common], left_out


def paired_difference(before: np.ndarray, after: np.ndarray) -> dict[str, float]:
    """Totals, their difference and its standard error (sd of the per-run differences x sqrt(n))."""
    n = before.size
    diff = after - before
    total = float(diff.sum())
    if n < 2:                          # one run: no spread to judge by
        se = z = math.nan
    else:
        se = float(np.std(diff, ddof=1) * math.sqrt(n))
        z = total / se if se > 0 else (0.0 if total == 0 else math.copysign(math.inf, total))
    return {"before": float(before.sum()), "after": float(after.sum()), "diff": total, "se": se, "z": z,
            "changed": int(np.count_nonzero(diff))}


def compare(pairs: list[tuple[dict, dict]], families: list[str] | None = None) -> list[dict[str, Any]]:
    """One row per family (in first-seen order) and an ``all`` row: runs and, per quantity, paired_difference."""
    order: list[str] = []
    for record, _ in pairs:
        if record["family"] not in order and (families is None or record["family"] in families):
            order.append(record["family"])
    rows = []
    for family in [*order, "all"]:
        chosen = [(a, b) for a, b in pairs if (family == "all" and a["family"] in order) or a["family"] == family]
        row: dict[str, Any] = {"family": family, "runs": len(chosen)}
        for name, value in QUANTITIES.items():
            row[name] = paired_difference(np.array([value(a) for a, _ in chosen], dtype=float),
                                          np.array([value(b) for _, b in chosen], dtype=float))
        rows.append(row)
    return rows


def format_rows(rows: list[dict[str, Any]]) -> str:
    """A text table: per quantity before -> after, difference +- SE, z and whether |z| >= 2."""
    width = max([len("family"), *(len(row["family"]) for row in rows)])
    header = f"{'family':{width}s} {'runs':>5s}"
    for name in QUANTITIES:
        header += f" | {name + ' before->after':>22s} {'diff':>6s} {'+-SE':>6s} {'z':>5s} {'>2SE':>4s}"
    lines = [header, "-" * len(header)]
    for row in rows:
        line = f"{row['family']:{width}s} {row['runs']:5d}"
        for name in QUANTITIES:
            d = row[name]
            flag = "yes" if abs(d["z"]) >= SIGNIFICANT_Z else "no"
            line += (f" | {d['before']:10.0f} -> {d['after']:8.0f} {d['diff']:+6.0f} {d['se']:6.1f} "
                     f"{d['z']:+5.1f} {flag:>4s}")
        lines.append(line)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", help="safety_mc --json output of the version before")
    parser.add_argument("after", help="safety_mc --json output of the version after (same seeds)")
    parser.add_argument("--families", metavar="A,B", help="only these families (default: every paired one)")
    args = parser.parse_args(argv)
    families = args.families.split(",") if args.families else None
    try:
        before, after = load_runs(args.before), load_runs(args.after)
        pairs, left_out = pair_runs(before, after)
        if not pairs or (families and not any(a["family"] in families for a, _ in pairs)):
            print("compare_mc: no run is present, without error, in both files (same family, envelope, law and "
                  "seed)", file=sys.stderr)
            return 2
        rows = compare(pairs, families)
    except (OSError, ValueError) as exc:
        print(f"compare_mc: {exc}", file=sys.stderr)
        return 2
    except (KeyError, TypeError, AttributeError) as exc:
        print(f"compare_mc: a run record lacks a field or has the wrong type ({exc!r}); "
              "expected bench/safety_mc.py --json records", file=sys.stderr)
        return 2
    print(f"{len(pairs)} paired runs; {left_out} runs of either side without a partner or with an error left out")
    print(format_rows(rows))
    print(f"SE: sd of the per-run differences x sqrt(runs); '>2SE': |diff| >= {SIGNIFICANT_Z:g} SE")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
