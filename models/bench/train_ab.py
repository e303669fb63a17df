#!/usr/bin/env python3
"""One training epoch, two `transam` binaries, alternating: the A/B behind issue 17's epoch.

Runs `transam bench train --json` (2,000 transitions, 5 members, hidden 200, batch 32; one
thread) with the base binary and the new one in turn — the order flips every round — and
prints each round's medians, the round's ratio (base / new), the median of those ratios,
and both sides' medians of medians. It also checks that both binaries print the same
`final_loss` (the change must not move a bit). The machine is shared and noisy: only
ratios measured here, round by round, are quoted.

    python3 models/bench/train_ab.py --base BASE/release/transam --new NEW/release/transam \\
        --rounds 7 --epochs 10

Builds nothing: build both binaries first (`cargo build --release -p transam`).
"""
import statistics
import sys

import ab


def run(binary: str, epochs: int, extra: list) -> dict:
    return ab.run_json([binary, "bench", "train", "--json", "--epochs", str(epochs)] + extra)


def main() -> None:
    ap = ab.parser(__doc__)
    ap.add_argument("--epochs", type=int, default=10)
    a = ab.parse(ap, "bench train")
    ab.header(a, f"bench train --json --epochs {a.epochs}")
    ratios, reports = ab.alternate(
        a, lambda binary: run(binary, a.epochs, a.extra),
        lambda rep: f" max {rep['max_ms']:.2f}  final_loss {rep['extra']['final_loss']!r}")
    med = {key: [rep["median_ms"] for rep in reps] for key, reps in reports.items()}
    print("per-round ratios (base / new): " + ", ".join(f"{x:.3f}" for x in ratios))
    print(f"median ratio {statistics.median(ratios):.3f} over {a.rounds} rounds")
    print(f"median of medians: base {statistics.median(med['base']):.2f} ms, "
          f"new {statistics.median(med['new']):.2f} ms")
    same, loss = ab.identical(reports, "final_loss")
    print(f"final_loss identical: {same} (base {sorted(loss['base'])}, new {sorted(loss['new'])})")
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
