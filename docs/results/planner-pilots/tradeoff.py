"""Issue 12's finding as one picture: every committed pilot trades safety stops for successes.

Usage: python3 tradeoff.py [OUT.svg]   (needs matplotlib: pip install matplotlib)

Left: every pilot folder here that ran the pilot setting (TRANS-AM, target phi = +0.3,
sources {-0.6, +0.6}, seeds 0-3, 76 planned episodes each; 68 for `random3`), as the share of planned
episodes (2..20) that ended in a safety stop against the share that succeeded; the
reward's alignment weight from `velocity/alignment.txt` (its runs kept no episodes.csv);
the other methods of `near-limit/` in grey. Right: Table I at ten seeds, default planner
against `--safety-barrier 0.02` (`../table1-10seeds-term/`, `../table1-10seeds-barrier/`),
per row: stop share against the share of sessions that succeeded by episode 20. The
dashed lines are issue 12's targets (stops <= 0.40, success by 20 >= 0.9 for K >= 2).
Prints every point it draws."""
import collections
import csv
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
matplotlib.rcParams["svg.hashsalt"] = "tradeoff"  # the same SVG bytes on every run
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
RESULTS = HERE.parent

# (family, folder, label); the families are the levers, in the order the README tried them.
PILOTS = [
    ("ensemble propagation, pessimism", "p5tsinf", "5 particles TS∞"),
    ("ensemble propagation, pessimism", "p5worst", "worst particle"),
    ("ensemble propagation, pessimism", "p5worst-best", "worst, best sample"),
    ("ensemble propagation, pessimism", "best-sample", "best sample"),
    ("tightened limits, shield", "m05", "margin 0.05"),
    ("tightened limits, shield", "m10", "margin 0.1"),
    ("tightened limits, shield", "m25", "margin 0.25"),
    ("tightened limits, shield", "shield", "shield"),
    ("soft barrier", "near-limit/b0.005", "b 0.005"),
    ("soft barrier", "near-limit/b0.01", "b 0.01"),
    ("soft barrier", "barrier/b0.02", "b 0.02"),
    ("soft barrier", "barrier/b0.05", "b 0.05"),
    ("soft barrier", "barrier/b0.1", "b 0.1"),
    ("soft barrier", "barrier/b0.2", "b 0.2"),
    ("soft barrier", "barrier/b0.5", "b 0.5"),
    ("soft barrier", "barrier/b1", "b 1"),
    ("horizon", "near-limit/h1", "H 1"),
    ("horizon", "near-limit/h2", "H 2"),
    ("horizon", "near-limit/h5", "H 5"),
    ("horizon", "near-limit/h5-b0.02", "H 5, b 0.02"),
    ("horizon", "near-limit/h8", "H 8"),
    ("model training, data", "epochs30", "30 epochs"),
    ("model training, data", "random3", "3 random episodes"),
    ("model training, data", "near-limit/w3", "near-limit weight 3"),
    ("model training, data", "near-limit/w10", "near-limit weight 10"),
    ("learned term beyond the horizon", "terminal-value/return-w1-unclamped", "return 1, unclamped"),
    ("learned term beyond the horizon", "terminal-value/return-w1", "return 1"),
    ("learned term beyond the horizon", "terminal-value/return-w0.3", "return 0.3"),
    ("learned term beyond the horizon", "terminal-value/stop-risk-w0.3", "stop risk 0.3"),
    ("learned term beyond the horizon", "terminal-value/stop-risk-w1", "stop risk 1"),
    ("learned term beyond the horizon", "terminal-value/stop-risk-w3", "stop risk 3"),
    ("learned term beyond the horizon", "terminal-value/residual-w0.3", "residual 0.3"),
    ("learned term beyond the horizon", "terminal-value/residual-w1", "residual 1"),
    ("smoothness", "smoothness/w0.2", "w 0.2"),
    ("smoothness", "smoothness/w0.5", "w 0.5"),
    ("smoothness", "smoothness/w1", "w 1"),
    ("smoothness", "smoothness/w5", "w 5"),
]
OTHER_METHODS = [
    ("near-limit/scratch", "scratch"),
    ("near-limit/no-aux", "w/o aux"),
    ("near-limit/mean-agg", "w/o adaptive agg."),
    ("terminal-value/scratch-stop-risk-w1", "scratch, stop risk 1"),
]
DEFAULT = "near-limit/transam"
MARKERS = "osD^v<>Ph*X"


# Folders whose sessions began with more than one random episode.
FIRST_PLANNED = {"random3": 4}


def endings(rows, first=2):
    """(stop share, success share) over the planned episodes first..N."""
    planned = [r for r in rows if int(r["episode"]) >= first]
    stops = sum(r["termination"].startswith("safety") for r in planned) / len(planned)
    succ = sum(r["success"] == "true" for r in planned) / len(planned)
    return stops, succ


def pilot(folder):
    rows = list(csv.DictReader(open(HERE / folder / "episodes.csv")))
    if len(rows) != 80:
        sys.exit(f"{folder}: expected 4 sessions x 20 episodes, found {len(rows)} rows")
    return endings(rows, FIRST_PLANNED.get(folder, 2))


def alignment_rows():
    """The alignment-weight pilot's table rows, weight != 1 (1 is the default point)."""
    out = []
    for line in open(HERE / "velocity" / "alignment.txt"):
        m = re.match(r"\| ([0-9.]+) \| 76 \| ([0-9.]+) \| ([0-9.]+) \|", line)
        if m and m.group(1) != "1":
            out.append((m.group(1), float(m.group(2)), float(m.group(3))))
    if len(out) != 4:
        sys.exit("velocity/alignment.txt: expected the table's four non-default rows")
    return out


def table_rows(runs):
    """Per Table I row (K = 0 the baseline): stop share and share succeeded by episode N."""
    rows = collections.defaultdict(list)
    for f in sorted(Path(runs).glob("*/episodes.csv")):
        sources = f.parent.name.split("-t")[0].rsplit("-", 1)[1]
        k = 0 if sources == "none" else len(sources.split("_"))
        by_seed = collections.defaultdict(list)
        for r in csv.DictReader(open(f)):
            by_seed[r["seed"]].append(r)
        rows[k].extend(by_seed.values())
    out = {}
    for k, sessions in sorted(rows.items()):
        stops, _ = endings([r for s in sessions for r in s])
        by_n = sum(any(r["success"] == "true" for r in s) for s in sessions) / len(sessions)
        out[k] = (stops, by_n, len(sessions))
    return out


def frame(axis, ylim, ylabel, title):
    """Both panels: stop share on x, the 40 % stop target, the grid."""
    axis.axvline(0.40, color="crimson", ls="--", lw=1)
    axis.set_xlim(0, 1)
    axis.set_ylim(*ylim)
    axis.set_xlabel("planned episodes ending in a safety stop")
    axis.set_ylabel(ylabel)
    axis.set_title(title, fontsize=9.5)
    axis.grid(alpha=0.3)


def main():
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "tradeoff.svg"
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5.6), width_ratios=[1.35, 1])
    families = list(dict.fromkeys(f for f, _, _ in PILOTS)) + ["reward's alignment weight"]
    print("| lever | pilot | stops | successes |\n|---|---|---|---|")
    for i, fam in enumerate(families):
        if fam == "reward's alignment weight":
            pts = [(f"alignment {w}", s, c) for w, s, c in alignment_rows()]
        else:
            pts = [(label, *pilot(d)) for f, d, label in PILOTS if f == fam]
        color = plt.cm.tab10(i % 10)
        ax.scatter([p[1] for p in pts], [p[2] for p in pts], marker=MARKERS[i % len(MARKERS)],
                   s=42, color=color, label=fam, zorder=3)
        for label, s, c in pts:
            print(f"| {fam} | {label} | {s:.2f} | {c:.2f} |")
            if fam in ("soft barrier", "horizon", "learned term beyond the horizon", "smoothness"):
                ax.annotate(label, (s, c), textcoords="offset points", xytext=(4, 3), fontsize=6.5,
                            color=color)
    for d, label in OTHER_METHODS:
        s, c = pilot(d)
        print(f"| other method | {label} | {s:.2f} | {c:.2f} |")
        ax.scatter([s], [c], marker="x", color="0.55", s=36, zorder=2)
        ax.annotate(label, (s, c), textcoords="offset points", xytext=(4, -9), fontsize=6.5, color="0.45")
    s, c = pilot(DEFAULT)
    print(f"| default | TRANS-AM | {s:.2f} | {c:.2f} |")
    ax.scatter([s], [c], marker="*", s=260, color="black", zorder=4, label="default planner")
    ax.text(0.29, 0.58, "issue 12: stops ≤ 0.40", color="crimson", fontsize=8)
    frame(ax, (0, 0.6), "planned episodes that succeed",
          "Pilot setting (TRANS-AM, φ = +0.3, K = 2, seeds 0–3; 76 planned episodes each)")
    ax.legend(fontsize=7, loc="upper right", framealpha=0.9)

    a = table_rows(RESULTS / "table1-10seeds-term" / "runs")
    b = table_rows(RESULTS / "table1-10seeds-barrier" / "runs")
    print("\n| Table I row | sessions | stops default → barrier 0.02 | succeeded by 20 |\n|---|---|---|---|")
    for k in sorted(a):
        label = "Baseline" if k == 0 else f"K = {k}"
        (s0, n0, m), (s1, n1, _) = a[k], b[k]
        print(f"| {label} | {m} | {s0:.2f} → {s1:.2f} | {n0:.2f} → {n1:.2f} |")
        color = "0.4" if k == 0 else plt.cm.viridis(0.15 + 0.22 * (k - 1))
        bx.annotate("", xy=(s1, n1), xytext=(s0, n0),
                    arrowprops=dict(arrowstyle="->", color=color, lw=1.4))
        bx.scatter([s0], [n0], color=color, s=40, zorder=3)
        bx.scatter([s1], [n1], color=color, s=40, marker="s", zorder=3)
        bx.annotate(label, (s0, n0), textcoords="offset points", xytext=(5, 2), fontsize=8, color=color)
    bx.axhline(0.90, color="crimson", ls="--", lw=1)
    bx.text(0.02, 0.905, "success by 20 ≥ 0.9 (K ≥ 2)", color="crimson", fontsize=8)
    frame(bx, (0.5, 1.02), "sessions that succeeded by episode 20",
          "Table I, 10 seeds: default (●) → --safety-barrier 0.02 (■)")
    fig.tight_layout()
    fig.savefig(out, metadata={"Date": None})
    print(f"\nwrote {out.name}")


if __name__ == "__main__":
    main()
