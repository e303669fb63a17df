#!/usr/bin/env python3
"""Compare a replay of `transam experiment table1 --seeds 1` with the committed Table I.

Usage: compare.py REPLAY_DIR [COMMITTED_DIR]

For every setting in COMMITTED_DIR/runs (default: docs/results/table1-10seeds-term), the
seed-0 rows of its episodes.csv must equal, byte for byte, the replay's rows in the
committed file's columns (the replay's file may carry more columns: diagnostics added
after the committed run). Prints one line per setting and a summary; exits 1 on any
difference or missing setting.
"""
import csv
import io
import os
import sys

here = os.path.dirname(os.path.abspath(__file__))
replay = sys.argv[1]
committed = sys.argv[2] if len(sys.argv) > 2 else os.path.join(here, "..", "table1-10seeds-term")


def rows(path, columns=None):
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        cols = columns or reader.fieldnames
        missing = [c for c in cols if c not in reader.fieldnames]
        if missing:
            raise SystemExit(f"{path}: no column {missing}")
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(cols)
        for r in reader:
            if r["seed"] == "0":
                w.writerow([r[c] for c in cols])
        return cols, out.getvalue()


settings = sorted(os.listdir(os.path.join(committed, "runs")))
same = 0
for s in settings:
    theirs = os.path.join(committed, "runs", s, "episodes.csv")
    ours = os.path.join(replay, "runs", s, "episodes.csv")
    if not os.path.exists(ours):
        print(f"{s}: MISSING in the replay")
        continue
    cols, want = rows(theirs)
    _, got = rows(ours, cols)
    if want == got:
        same += 1
        print(f"{s}: identical ({want.count(chr(10)) - 1} episodes, {len(cols)} columns)")
    else:
        print(f"{s}: DIFFERENT")
print(f"{same} of {len(settings)} settings identical")
sys.exit(0 if same == len(settings) else 1)
