"""Paired analysis of TRANS-AM against "w/o adaptive agg." on the settings run at 30 seeds.

Usage: python3 analyze.py EXPERIMENT_DIR SETTING [SETTING ...]
where SETTING is "<source set>-t<target>" (e.g. m06_p06-tp03) and EXPERIMENT_DIR holds
runs/transam-SETTING/ and runs/mean-agg-SETTING/, each with a sessions.csv or episodes.csv
of seeds 0-9 (Table II) plus extra/<method>-SETTING/episodes.csv with seeds 10-29.

Prints, per setting and pooled, over seeds 0-29 and over the new seeds 10-29 alone:
mean first success over successes ± SE, never count, mean with never = 21, the paired
Wilcoxon signed-rank p (scipy: zero_method="wilcox", correction=False, method="approx"),
and the log-rank p (scipy.stats.logrank, never censored after episode 20) — the same
statistics as the tables.
"""
import csv
import math
import sys
from pathlib import Path

from scipy.stats import CensoredData, logrank, wilcoxon

EPISODES = 20


def first_successes(path):
    firsts = {}
    for row in csv.DictReader(open(path)):
        seed = int(row["seed"])
        firsts.setdefault(seed, None)
        if row["success"] == "true" and firsts[seed] is None:
            firsts[seed] = int(row["episode"])
    return firsts


def load(root, method, setting):
    firsts = first_successes(root / "runs" / f"{method}-{setting}" / "episodes.csv")
    extra = root / "extra" / f"{method}-{setting}" / "episodes.csv"
    if extra.exists():
        for seed, f in first_successes(extra).items():
            assert seed not in firsts, (method, setting, seed)
            firsts[seed] = f
    return firsts


def describe(firsts):
    ok = [f for f in firsts if f is not None]
    n = len(ok)
    mean = sum(ok) / n if n else float("nan")
    sd = math.sqrt(sum((f - mean) ** 2 for f in ok) / (n - 1)) if n > 1 else float("nan")
    censored = [f if f is not None else EPISODES + 1 for f in firsts]
    return f"{mean:.2f} ± {sd / math.sqrt(n):.2f}, never {len(firsts) - n}, never=21 mean {sum(censored) / len(censored):.2f}"


def compare(a, b):
    """a, b: lists of first successes (None = never), paired by position."""
    diffs = [(x or EPISODES + 1) - (y or EPISODES + 1) for x, y in zip(a, b)]
    earlier = sum(d < 0 for d in diffs)
    tied = sum(d == 0 for d in diffs)
    later = sum(d > 0 for d in diffs)
    nonzero = [d for d in diffs if d != 0]
    p_w = (
        wilcoxon(nonzero, zero_method="wilcox", correction=False, method="approx").pvalue
        if nonzero
        else float("nan")
    )

    def cens(fs):
        return CensoredData(
            uncensored=[f for f in fs if f is not None],
            right=[EPISODES for f in fs if f is None],
        )

    p_l = logrank(cens(a), cens(b)).pvalue
    return f"pairs {len(diffs)} earlier/tied/later {earlier}/{tied}/{later}, p Wilcoxon {p_w:.4f}, p log-rank {p_l:.4f}"


def main():
    root = Path(sys.argv[1])
    pooled = {"all": ([], []), "new": ([], [])}
    for setting in sys.argv[2:]:
        ta = load(root, "transam", setting)
        ma = load(root, "mean-agg", setting)
        seeds = sorted(set(ta) & set(ma))
        print(f"## {setting}: seeds {seeds[0]}-{seeds[-1]} ({len(seeds)})")
        for label, chosen in [("all", seeds), ("new", [s for s in seeds if s >= 10])]:
            a = [ta[s] for s in chosen]
            b = [ma[s] for s in chosen]
            pooled[label][0].extend(a)
            pooled[label][1].extend(b)
            print(f"  {label:>3}: TRANS-AM {describe(a)} | w/o adaptive agg. {describe(b)}")
            print(f"       {compare(a, b)}")
    for label, (a, b) in pooled.items():
        print(f"## pooled, {label} seeds: TRANS-AM {describe(a)} | w/o adaptive agg. {describe(b)}")
        print(f"   {compare(a, b)}")


if __name__ == "__main__":
    main()
