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


def paired_mean(before: list[float], after: list[float]) -> dict[str, float]:
    """Means of per-run values and the standard error of their mean difference (sd / sqrt(n))."""
    b, a = np.asarray(before, dtype=float), np.asarray(after, dtype=float)
    n = b.size
    diff = float(np.mean(a - b)) if n else math.nan
    if n < 2:
        se = z = math.nan
    else:
        se = float(np.std(a - b, ddof=1) / math.sqrt(n))
        z = diff / se if se > 0 else (0.0 if diff == 0 else math.copysign(math.inf, diff))
    return {"before": float(np.mean(b)) if n else math.nan, "after": float(np.mean(a)) if n else math.nan,
            "diff": diff, "se": se, "z": z, "runs": n}


def compare_classes(pairs: list[tuple[dict, dict]], families: list[str] | None = None) -> list[dict[str, Any]]:
    """Per family with more than one priority class, per class: the run's mean stretch and progress of
    that class's aircraft, paired run by run (runs where the class has figures on both sides), and the
    pair-steps in which right of way gave way (the last resort) per run.  Priority costs show here:
    a change that makes class 1 help more raises class 1's stretch."""
    rows: list[dict[str, Any]] = []
    order: list[str] = []
    for record, _ in pairs:
        if record["family"] not in order and (families is None or record["family"] in families):
            order.append(record["family"])
    for family in order:
        chosen = [(a, b) for a, b in pairs if a["family"] == family and "by_class" in a and "by_class" in b]
        classes = sorted({c for a, b in chosen for c in (*a["by_class"], *b["by_class"])}, key=int)
        if len(classes) < 2:
            continue
        for cls in classes:
            row: dict[str, Any] = {"family": family, "class": cls}
            for name in ("stretch", "progress"):
                b_vals, a_vals = [], []
                for a, b in chosen:
                    va, vb = a["by_class"].get(cls, {}).get(name), b["by_class"].get(cls, {}).get(name)
                    if va and vb:
                        b_vals.append(float(np.mean(va)))
                        a_vals.append(float(np.mean(vb)))
                row[name] = paired_mean(b_vals, a_vals)
            rows.append(row)
        gave_way = [(a["metrics"].get("last_resort_pair_steps", 0), b["metrics"].get("last_resort_pair_steps", 0))
                    for a, b in chosen]
        rows.append({"family": family, "class": "gave way",
                     "pair_steps": paired_mean([g[0] for g in gave_way], [g[1] for g in gave_way])})
    return rows


def format_class_rows(rows: list[dict[str, Any]]) -> str:
    """A text table of compare_classes: per family and class, mean stretch and progress before -> after."""
    width = max([len("family"), *(len(row["family"]) for row in rows)])
    header = (f"{'family':{width}s} {'class':>8s} {'runs':>5s} | {'stretch before->after':>21s} {'+-SE':>6s} {'z':>5s}"
              f" | {'progress before->after':>22s} {'+-SE':>6s} {'z':>5s}")
    lines = [header, "-" * len(header)]
    for row in rows:
        if "pair_steps" in row:
            d = row["pair_steps"]
            lines.append(f"{row['family']:{width}s} {row['class']:>8s} {d['runs']:5d} | last-resort pair-steps per run "
                         f"{d['before']:.1f} -> {d['after']:.1f} ({d['diff']:+.1f} +- {d['se']:.1f}, z {d['z']:+.1f})")
            continue
        line = f"{row['family']:{width}s} {row['class']:>8s} {row['stretch']['runs']:5d}"
        for name, w in (("stretch", 21), ("progress", 22)):
            d = row[name]
            line += f" | {d['before']:{w - 12}.4f} -> {d['after']:6.4f} {d['se']:6.4f} {d['z']:+5.1f}"
        lines.append(line)
    return "\n".join(lines)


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
    class_rows = compare_classes(pairs, families)
    if class_rows:
        print()
        print("per priority class (families with several): mean over runs of each run's mean for the class")
        print(format_class_rows(class_rows))
        print("SE: sd of the per-run differences / sqrt(runs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
