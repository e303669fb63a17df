"""Two table runs compared session for session, row by row (Table I's rows: the baseline
and K = 1..4).

Usage: python3 paired_rows.py RUNS_A RUNS_B [--seeds 0,1,2]

RUNS_* are `runs/` directories (`<method>-<source set>-t<target>/episodes.csv`). Only the
(setting, seed) sessions present in both are used, so a 3-seed run is compared with the
same three seeds of a 10-seed one. Per row and run: the share of planned episodes (2..N)
that ended in a safety stop, in success and at the step limit; the mean first success with
a session that never succeeds counted as N + 1; the fraction of sessions that succeeded
by episode N. Then B against A on the same sessions: how many pairs B's first success came
earlier, tied and later (never = N + 1). The tests against the baseline are in each run's
own table (`transam experiment`).
"""
import collections
import csv
import sys
from pathlib import Path


def sessions(root, seeds):
    out = {}
    for f in sorted(Path(root).glob("*/episodes.csv")):
        name = f.parent.name
        prefix = name.split("-t")[0]
        method, sources = prefix.rsplit("-", 1)
        k = 0 if sources == "none" else len(sources.split("_"))
        by_seed = collections.defaultdict(list)
        for r in csv.DictReader(open(f)):
            by_seed[int(r["seed"])].append(r)
        for seed, rows in by_seed.items():
            if seeds is None or seed in seeds:
                out[(name, seed)] = (k, rows)
    return out


def first_success(rows):
    n = len(rows)
    for r in rows:
        if r["success"] == "true":
            return int(r["episode"])
    return n + 1


def main():
    args = sys.argv[1:]
    seeds = None
    if "--seeds" in args:
        i = args.index("--seeds")
        seeds = {int(s) for s in args[i + 1].split(",")}
        del args[i : i + 2]
    a, b = (sessions(p, seeds) for p in args[:2])
    common = sorted(set(a) & set(b))
    rows = collections.defaultdict(list)
    for key in common:
        rows[a[key][0]].append(key)
    print(f"A = {args[0]}\nB = {args[1]}\n{len(common)} sessions in both")
    print("| row | sessions | run | stops | successes | step limit | mean first success (never = N+1) | succeeded by N | B vs A earlier/tied/later |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k in sorted(rows):
        keys = rows[k]
        label = "Baseline" if k == 0 else f"TRANS-AM (K = {k})"
        firsts = {}
        for run, data in (("A", a), ("B", b)):
            planned = [r for key in keys for r in data[key][1] if int(r["episode"]) >= 2]
            share = lambda pred: sum(map(pred, planned)) / len(planned)
            f = [first_success(data[key][1]) for key in keys]
            n_ep = len(data[keys[0]][1])
            firsts[run] = f
            by_n = sum(x <= n_ep for x in f) / len(f)
            stops = share(lambda r: r["termination"].startswith("safety"))
            succ = share(lambda r: r["success"] == "true")
            limit = share(lambda r: r["termination"] == "step_limit")
            if run == "A":
                print(f"| {label} | {len(keys)} | A | {stops:.2f} | {succ:.2f} | {limit:.2f} | {sum(f) / len(f):.2f} | {by_n:.2f} | |")
            else:
                diffs = [y - x for x, y in zip(firsts["A"], f)]
                e = sum(d < 0 for d in diffs)
                t = sum(d == 0 for d in diffs)
                l = sum(d > 0 for d in diffs)
                print(f"| | | B | {stops:.2f} | {succ:.2f} | {limit:.2f} | {sum(f) / len(f):.2f} | {by_n:.2f} | {e}/{t}/{l} |")


main()
