"""Two runs of the re-entry hindcast side by side: the 3-day and 10-day rows, before and after.

    python benchmarks/hindcast_compare.py BEFORE.json AFTER.json [--label-before TEXT]
        [--label-after TEXT] [--out benchmarks/results/reentry_hindcast_compare.md]

Each JSON is what ``benchmarks/reentry_hindcast.py`` writes (``reentry_hindcast.json``). The
table gives every case at 3 and 10 days with its error in % of the remaining life, signed
(negative: early), and whether the 5-95 % window held the truth, in both runs; below it the
medians of |error| over the cases both runs scored and the mean signed error.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HORIZONS = (10, 3)


def _rows(path: Path) -> dict:
    rows = json.loads(path.read_text())
    return {(r["name"], r["h"]): r for r in rows if r.get("kind") == "horizon" and r["reach"]}


def _signed(r) -> float | None:
    if r is None or r.get("err_days") is None:
        return None
    return r["err_days"] / max(r["remaining"], 1e-3)


def _cell(r) -> str:
    s = _signed(r)
    if s is None:
        return "no date |  "
    return f"{100 * s:+.1f} % | {'yes' if r['holds'] else 'no'}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--label-before", default="before")
    ap.add_argument("--label-after", default="after")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" /
                    "reentry_hindcast_compare.md")
    args = ap.parse_args(argv)
    old, new = _rows(args.before), _rows(args.after)
    lines = ["# Re-entry hindcasts: 3 and 10 days, before and after", "",
             f"`python benchmarks/hindcast_compare.py {args.before.name} {args.after.name}`", "",
             f"- before: {args.label_before}", f"- after: {args.label_after}", "",
             ("Error: the median minus the re-entry (or its day-long window), in % of the "
             "remaining life; negative is early."), "",
             "| object | horizon | before: error | holds | after: error | holds |",
             "|---|---|---|---|---|---|"]
    summary = []
    for h in HORIZONS:
        both = []
        for key in sorted(k for k in new if k[1] == h):
            a, b = old.get(key), new[key]
            lines.append(f"| {key[0]} | {h} d | {_cell(a)} | {_cell(b)} |")
            if _signed(a) is not None and _signed(b) is not None:
                both.append((_signed(a), _signed(b)))
        if both:
            x = np.array(both)
            summary.append(f"- {h} days, {len(both)} cases scored in both: median |error| "
                           f"{100 * np.median(np.abs(x[:, 0])):.1f} % -> "
                           f"{100 * np.median(np.abs(x[:, 1])):.1f} %, mean signed error "
                           f"{100 * x[:, 0].mean():+.1f} % -> {100 * x[:, 1].mean():+.1f} %")
    text = "\n".join(lines + [""] + summary) + "\n"
    print(text)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
