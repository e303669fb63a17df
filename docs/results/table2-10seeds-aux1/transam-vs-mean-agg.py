"""TRANS-AM (K = 2, aux row from 1) against "w/o adaptive agg." on the same 15 settings:
two-sided Mann-Whitney U over first successes (never = 21) and the per-setting means.
Run from the repository root: python3 docs/results/table2-10seeds-aux1/transam-vs-mean-agg.py
(needs scipy). TRANS-AM's runs are Table I's (table1-10seeds-aux1/runs/transam-<pair>-*);
the ablation does not depend on the aux row's start, so its runs are table2-10seeds/runs."""
import glob
import json
import os

from scipy.stats import mannwhitneyu

ROOT = "docs/results"
NEVER = 21


def firsts(path):
    with open(path) as f:
        return [NEVER if x is None else x for x in json.load(f)["first_success"]]


transam, mean_agg = [], []
for pair in ["m03_p03", "m06_m03", "m06_p06"]:
    for path in sorted(glob.glob(f"{ROOT}/table1-10seeds-aux1/runs/transam-{pair}-t*/summary.json")):
        setting = os.path.basename(os.path.dirname(path))[len("transam-"):]
        a = firsts(path)
        b = firsts(f"{ROOT}/table2-10seeds/runs/mean-agg-{setting}/summary.json")
        transam += a
        mean_agg += b
        print(f"{setting:16} TRANS-AM {sum(a) / len(a):5.1f}  w/o adaptive agg. {sum(b) / len(b):5.1f}")
test = mannwhitneyu(transam, mean_agg, alternative="two-sided")
print(f"{len(transam)} vs {len(mean_agg)} sessions: means {sum(transam) / len(transam):.2f} vs "
      f"{sum(mean_agg) / len(mean_agg):.2f}, U = {test.statistic:.1f}, p = {test.pvalue:.2f}")
