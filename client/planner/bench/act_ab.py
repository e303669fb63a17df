#!/usr/bin/env python3
"""One act(), two `transam` binaries, alternating: the A/B behind issue 17's act() floor.

Runs `transam bench planner --json --sources K --steps S --threads T` with the base binary
and the new one in turn — the order flips every round — for each K given, and prints each
run's median act() time, its ratio to the floor measured in the same process
(`median_over_floor`), the round's ratio (base / new), the median of those ratios, and
both sides' medians of `median_over_floor`. It also checks that both binaries print the
same `action_checksum` (the sum of the timed act()s' first action components: a change
that moves a bit of the plan moves it). The machine is shared and noisy: only ratios
measured here, round by round, are quoted.

    python3 client/planner/bench/act_ab.py --base BASE/release/transam \\
        --new NEW/release/transam --sources 0,4 --rounds 7 --steps 20

Builds nothing: build both binaries first (`cargo build --release -p transam`).
"""
import statistics
import sys
from pathlib import Path

# The A/B machinery shared with models/bench/train_ab.py.
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "models" / "bench"))
import ab  # noqa: E402


def run(binary: str, sources: int, steps: int, threads: int, extra: list) -> dict:
    return ab.run_json([binary, "bench", "planner", "--json", "--sources", str(sources),
                        "--steps", str(steps), "--threads", str(threads)] + extra)


def detail(rep: dict) -> str:
    e = rep["extra"]
    return (f"  /floor {e['median_over_floor']:.3f} "
            f"(peak {e['gemm_probe']['peak_gflops']:.1f} GFLOP/s)  checksum "
            f"{e['action_checksum']!r}")


def main() -> None:
    ap = ab.parser(__doc__)
    ap.add_argument("--sources", default="0,4", help="values of K, comma-separated")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    a = ab.parse(ap, "bench planner")
    ok = True
    ab.header(a, f"bench planner --json --steps {a.steps} --threads {a.threads}")
    summary = []
    for k in [int(x) for x in a.sources.split(",")]:
        ratios, reports = ab.alternate(
            a, lambda binary: run(binary, k, a.steps, a.threads, a.extra), detail, f"K={k} ")
        over = {key: [rep["extra"]["median_over_floor"] for rep in reps]
                for key, reps in reports.items()}
        same, _ = ab.identical(reports, "action_checksum")
        ok = ok and same
        line = (f"K={k}: per-round ratios (base / new): " + ", ".join(f"{x:.3f}" for x in ratios)
                + f"; median {statistics.median(ratios):.3f} over {a.rounds} rounds; "
                f"act()/floor median: base {statistics.median(over['base']):.3f}, "
                f"new {statistics.median(over['new']):.3f}; action_checksum identical: {same}")
        print(line)
        summary.append(line)
    print("summary:")
    for line in summary:
        print(line)
    if not ok:
        sys.exit(1)


if __name__ == "__main__":
    main()
