"""Prequential model error, TRANS-AM (K = 2) against "w/o adaptive agg." and "w/o aux",
paired on (source set, target, seed): per session the geometric mean over episodes 2-20
of `model_error` (episodes.csv), then the paired log-ratio and the Wilcoxon signed-rank
test on it (scipy, two-sided). Usage: python3 model_error_paired.py EXPERIMENT_DIR"""
import csv
import math
import sys
from pathlib import Path

from scipy.stats import wilcoxon

root = Path(sys.argv[1]) / "runs"
SETS = ["m06_p06", "m03_p03", "m06_m03"]


def session_errors(method, setting):
    out = {}
    for r in csv.DictReader(open(root / f"{method}-{setting}" / "episodes.csv")):
        e = int(r["episode"])
        if e >= 2 and r["model_error"]:
            out.setdefault(int(r["seed"]), []).append(math.log(float(r["model_error"])))
    return {s: sum(v) / len(v) for s, v in out.items()}


settings = sorted(
    p.name[len("transam-"):]
    for p in root.glob("transam-*")
    if p.name[len("transam-"):].rsplit("-t", 1)[0] in SETS
)
for other in ["mean-agg", "no-aux"]:
    diffs = []
    by_episode = {}
    for setting in settings:
        a = session_errors("transam", setting)
        b = session_errors(other, setting)
        diffs += [a[s] - b[s] for s in sorted(a) if s in b]
    lower = sum(d < 0 for d in diffs)
    p = wilcoxon(diffs, zero_method="wilcox", correction=False, method="approx").pvalue
    ratio = math.exp(sum(diffs) / len(diffs))
    print(
        f"TRANS-AM vs {other}: {len(diffs)} pairs, TRANS-AM's error lower in {lower}, "
        f"geometric-mean ratio {ratio:.3f}, p Wilcoxon {p:.2g}"
    )
