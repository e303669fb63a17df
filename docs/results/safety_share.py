"""Share of episodes 2..N that ended in a safety stop, per row of a committed table.

Usage: python3 safety_share.py RUNS_DIR [RUNS_DIR ...]
Groups the settings `runs/<method>-<source set>-t<target>/episodes.csv` by method and by
the number of sources K, over every directory given."""
import collections
import csv
import sys
from pathlib import Path

counts = collections.defaultdict(lambda: [0, 0])
for root in sys.argv[1:]:
    for f in sorted(Path(root).glob("*/episodes.csv")):
        method, sources = f.parent.name.split("-t")[0].rsplit("-", 1) if f.parent.name.count("-") > 1 else (f.parent.name, "")
        k = 0 if sources == "none" else len(sources.split("_"))
        for r in csv.DictReader(open(f)):
            if int(r["episode"]) < 2:
                continue
            c = counts[(method, k)]
            c[0] += 1
            c[1] += r["termination"].startswith("safety")
for (method, k), (n, s) in sorted(counts.items()):
    print(f"{method} K={k}: {s} of {n} episodes ({s / n:.0%})")
