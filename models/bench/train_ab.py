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
import argparse
import json
import os
import statistics
import subprocess
import sys


def run(binary: str, epochs: int, extra: list) -> dict:
    cmd = [binary, "bench", "train", "--json", "--epochs", str(epochs)] + extra
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def load() -> str:
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the binary before the change")
    ap.add_argument("--new", required=True, help="the binary with the change")
    ap.add_argument("--base-label", default="base")
    ap.add_argument("--new-label", default="new")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--extra", default="", help="more `bench train` arguments, space-separated")
    a = ap.parse_args()
    extra = a.extra.split()
    sides = [("base", a.base, a.base_label), ("new", a.new, a.new_label)]
    med = {"base": [], "new": []}
    loss = {"base": set(), "new": set()}
    ratios = []
    print(f"# transam bench train --json --epochs {a.epochs} {' '.join(extra)}".rstrip())
    print(f"# base = {a.base_label}, new = {a.new_label}; order flips every round")
    for r in range(a.rounds):
        order = sides if r % 2 == 0 else sides[::-1]
        got = {}
        for key, binary, label in order:
            before = load()
            rep = run(binary, a.epochs, extra)
            got[key] = rep["median_ms"]
            med[key].append(rep["median_ms"])
            loss[key].add(rep["extra"]["final_loss"])
            print(f"round {r + 1} {key:4} ({label}): median {rep['median_ms']:.2f} ms "
                  f"min {rep['min_ms']:.2f} max {rep['max_ms']:.2f}  final_loss "
                  f"{rep['extra']['final_loss']!r}  load {before}")
        ratio = got["base"] / got["new"]
        ratios.append(ratio)
        print(f"round {r + 1} ratio base/new {ratio:.3f}")
    print("per-round ratios (base / new): " + ", ".join(f"{x:.3f}" for x in ratios))
    print(f"median ratio {statistics.median(ratios):.3f} over {a.rounds} rounds")
    print(f"median of medians: base {statistics.median(med['base']):.2f} ms, "
          f"new {statistics.median(med['new']):.2f} ms")
    same = loss["base"] == loss["new"] and len(loss["base"]) == 1
    print(f"final_loss identical: {same} (base {sorted(loss['base'])}, new {sorted(loss['new'])})")
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
