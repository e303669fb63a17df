"""TRANS-AM (K = 2) against scratch within one optimiser's runs, as Table I tests it: per
(target, seed) the K = 2 sessions' first successes (never = 21) averaged over the source
sets, paired with the scratch session of the same target and seed (paired Wilcoxon), and
the log-rank of the two rows over the targets the K = 2 row uses.

    python3 transfer.py RUNS [RUNS ...]
"""
import collections
import sys

from compare import logrank, sessions, wilcoxon

for root in sys.argv[1:]:
    s = sessions(root)
    k2 = collections.defaultdict(list)
    scratch = {}
    for (name, seed), (k, first, _, _, episodes) in s.items():
        target = name.rsplit("-t", 1)[1]
        f = first if first is not None else episodes + 1
        if k == 2:
            k2[(target, seed)].append((f, first))
        elif k == 0:
            scratch[(target, seed)] = (f, first)
    keys = sorted(set(k2) & set(scratch))
    d = [sum(f for f, _ in k2[key]) / len(k2[key]) - scratch[key][0] for key in keys]
    p, *_ = wilcoxon(d)
    event = lambda first: (first, True) if first is not None else (20, False)
    a = [event(first) for key in keys for _, first in k2[key]]
    b = [event(scratch[key][1]) for key in keys]
    pairs = f"{sum(v < 0 for v in d)}/{sum(v == 0 for v in d)}/{sum(v > 0 for v in d)}"
    print(f"{root}: {len(keys)} (target, seed) pairs, K = 2 earlier/tied/later {pairs}, "
          f"paired Wilcoxon p = {p:.3g}, log-rank p = {logrank(a, b):.3g}")
