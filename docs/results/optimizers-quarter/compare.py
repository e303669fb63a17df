"""Issue 37 item 3: an optimiser against CEM on the same sessions (same setting, same seed).

    python3 compare.py rows CEM_RUNS X_RUNS [X_RUNS ...]   # Table I rows (K = 0 and K = 2)
    python3 compare.py pilot CEM.json X.json [X.json ...]   # `transam sim difficulty --json`

`rows`: RUNS are `runs/` directories of `<method>-<source set>-t<target>/episodes.csv`
(`transam experiment` or `transam run --out RUNS/<setting>`). Only (setting, seed) sessions
present in both are paired; the scratch row is K = 0, the K = 2 row the settings with two
sources. `pilot`: the `per_phi[*].first_success` lists of two `sim difficulty --json`
outputs, paired by (φ, seed).

Per row: mean first success with a session that never succeeded counted as N + 1 (21), the
paired difference X − CEM, the paired Wilcoxon signed-rank test on those first successes
(zero differences dropped, tie-corrected normal approximation, no continuity correction:
`client/src/stats.rs` `wilcoxon_of_differences`, scipy's `zero_method="wilcox",
correction=False`), the log-rank test (a session that never succeeded censored after episode
N: `stats.rs` `logrank`), success by episode N, and the share of planned episodes (2..N) that
ended in a safety stop. The pre-registered verdict "X at 1/4 the work is as good as CEM":
|paired difference| <= 0.5 episodes, Wilcoxon p > 0.05, and success by N no lower than
CEM's - 0.03.
"""
import collections
import csv
import json
import math
import sys
from pathlib import Path


def normal_sf(z):
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def wilcoxon(d):
    """(p, W+, W-, nonzero, zeros) of the paired differences d."""
    zeros = sum(1 for v in d if v == 0)
    nz = sorted((v for v in d if v != 0), key=abs)
    n = len(nz)
    w_plus = w_minus = tie = 0.0
    i = 0
    while i < n:
        j = i
        while j + 1 < n and abs(nz[j + 1]) == abs(nz[i]):
            j += 1
        avg = (i + j + 2) / 2.0
        t = j - i + 1
        tie += t**3 - t
        for v in nz[i : j + 1]:
            if v > 0:
                w_plus += avg
            else:
                w_minus += avg
        i = j + 1
    var = (n * (n + 1) * (2 * n + 1) - tie / 2.0) / 24.0
    if var <= 0:
        return 1.0, w_plus, w_minus, n, zeros
    z = (w_plus - n * (n + 1) / 4.0) / math.sqrt(var)
    return min(1.0, 2 * normal_sf(abs(z))), w_plus, w_minus, n, zeros


def logrank(a, b):
    """Two-sided log-rank p of samples of (time, event) pairs."""
    pooled = a + b
    times = sorted({t for t, e in pooled if e})
    observed = sum(1 for _, e in a if e)
    expected = var = 0.0
    for t in times:
        n = sum(1 for s, _ in pooled if s >= t)
        d = sum(1 for s, e in pooled if e and s == t)
        n_a = sum(1 for s, _ in a if s >= t)
        expected += n_a * d / n
        if n > 1:
            var += n_a * (n - n_a) * d * (n - d) / (n * n * (n - 1))
    if var <= 0:
        return 1.0
    z = (observed - expected) / math.sqrt(var)
    return math.erfc(abs(z) / math.sqrt(2.0))  # P(chi2_1 > z^2)


def summary(cem, x, episodes):
    """cem, x: lists of (first success or None, planned episodes, safety stops), paired."""
    never = episodes + 1
    fc = [f if f is not None else never for f, _, _ in cem]
    fx = [f if f is not None else never for f, _, _ in x]
    d = [b - a for a, b in zip(fc, fx)]
    p, w_plus, w_minus, _, _ = wilcoxon(d)
    to_event = lambda fs: [(f, True) if f is not None else (episodes, False) for f, _, _ in fs]
    by_n = lambda fs: sum(1 for f, _, _ in fs if f is not None) / len(fs)
    stops = lambda fs: (sum(s for _, _, s in fs), sum(n for _, n, _ in fs))
    mean = lambda v: sum(v) / len(v)
    diff = mean(fx) - mean(fc)
    sd = math.sqrt(sum((v - diff) ** 2 for v in d) / (len(d) - 1)) if len(d) > 1 else float("nan")
    out = {
        "pairs": len(d),
        "cem_mean": mean(fc),
        "x_mean": mean(fx),
        "diff": diff,
        "diff_se": sd / math.sqrt(len(d)),
        "earlier": sum(v < 0 for v in d),
        "tied": sum(v == 0 for v in d),
        "later": sum(v > 0 for v in d),
        "wilcoxon_p": p,
        "logrank_p": logrank(to_event(x), to_event(cem)),
        "cem_by_n": by_n(cem),
        "x_by_n": by_n(x),
        "cem_stops": stops(cem),
        "x_stops": stops(x),
    }
    out["as_good"] = (
        abs(diff) <= 0.5 and p > 0.05 and out["x_by_n"] >= out["cem_by_n"] - 0.03 - 1e-12
    )
    return out


def sessions(root):
    """{(setting, seed): (K, first success, planned episodes, safety stops, episodes)}."""
    out = {}
    for f in sorted(Path(root).glob("*/episodes.csv")):
        name = f.parent.name
        sources = name.split("-t")[0].rsplit("-", 1)[1]
        k = 0 if sources == "none" else len(sources.split("_"))
        by_seed = collections.defaultdict(list)
        for r in csv.DictReader(open(f)):
            by_seed[int(r["seed"])].append(r)
        for seed, rs in by_seed.items():
            first = next((int(r["episode"]) for r in rs if r["success"] == "true"), None)
            planned = [r for r in rs if int(r["episode"]) >= 2]
            stops = sum(r["termination"].startswith("safety") for r in planned)
            out[(name, seed)] = (k, first, len(planned), stops, len(rs))
    return out


def share(part, whole):
    return f"{part / whole:.2f}" if whole else "—"


def fmt_row(label, s):
    cs, cn = s["cem_stops"]
    xs, xn = s["x_stops"]
    return (
        f"| {label} | {s['pairs']} | {s['cem_mean']:.2f} | {s['x_mean']:.2f} | "
        f"{s['diff']:+.2f} ± {s['diff_se']:.2f} | {s['earlier']}/{s['tied']}/{s['later']} | "
        f"{s['wilcoxon_p']:.3g} | {s['logrank_p']:.3g} | {s['cem_by_n']:.2f} | {s['x_by_n']:.2f} | "
        f"{share(cs, cn)} | {share(xs, xn)} | "
        f"{'**yes**' if s['as_good'] else 'no'} |"
    )


HEADER = (
    "| row | pairs | CEM mean first success (never = 21) | X | X − CEM (± SE) | X earlier/tied/later |"
    " p Wilcoxon | p log-rank | CEM success by 20 | X | CEM safety stops | X | as good? |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def rows(cem_root, x_roots):
    cem = sessions(cem_root)
    print(HEADER)
    for x_root in x_roots:
        x = sessions(x_root)
        common = sorted(set(cem) & set(x))
        for k, label in ((2, "TRANS-AM (K = 2)"), (0, "Baseline (scratch)")):
            keys = [key for key in common if cem[key][0] == k]
            if not keys:
                continue
            episodes = cem[keys[0]][4]
            pick = lambda d: [(d[key][1], d[key][2], d[key][3]) for key in keys]
            s = summary(pick(cem), pick(x), episodes)
            print(fmt_row(f"{label}, {Path(x_root).parent.name}", s))


def pilot(cem_json, x_jsons):
    def load(path):
        data = json.load(open(path))
        return {
            (row["phi"], seed): f
            for row in data["per_phi"]
            for seed, f in enumerate(row["first_success"])
        }

    cem = load(cem_json)
    print(HEADER)
    for path in x_jsons:
        x = load(path)
        keys = sorted(set(cem) & set(x))
        pick = lambda d: [(d[key], 0, 0) for key in keys]
        print(fmt_row(Path(path).stem, summary(pick(cem), pick(x), 20)))


if __name__ == "__main__":
    mode, first, *rest = sys.argv[1:]
    {"rows": rows, "pilot": pilot}[mode](first, rest)
