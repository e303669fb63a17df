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
import argparse
import json
import statistics
import subprocess
import sys


def run(binary: str, sources: int, steps: int, threads: int, extra: list) -> dict:
    cmd = [binary, "bench", "planner", "--json", "--sources", str(sources),
           "--steps", str(steps), "--threads", str(threads)] + extra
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
    ap.add_argument("--sources", default="0,4", help="values of K, comma-separated")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--extra", default="", help="more `bench planner` arguments, space-separated")
    a = ap.parse_args()
    extra = a.extra.split()
    sides = [("base", a.base, a.base_label), ("new", a.new, a.new_label)]
    ok = True
    print(f"# transam bench planner --json --steps {a.steps} --threads {a.threads} "
          f"{' '.join(extra)}".rstrip())
    print(f"# base = {a.base_label}, new = {a.new_label}; order flips every round")
    summary = []
    for k in [int(x) for x in a.sources.split(",")]:
        ratios, over = [], {"base": [], "new": []}
        sums = {"base": set(), "new": set()}
        for r in range(a.rounds):
            order = sides if r % 2 == 0 else sides[::-1]
            got = {}
            for key, binary, label in order:
                before = load()
                rep = run(binary, k, a.steps, a.threads, extra)
                e = rep["extra"]
                got[key] = rep["median_ms"]
                over[key].append(e["median_over_floor"])
                sums[key].add(e["action_checksum"])
                print(f"K={k} round {r + 1} {key:4} ({label}): median {rep['median_ms']:.2f} ms "
                      f"min {rep['min_ms']:.2f}  /floor {e['median_over_floor']:.3f} "
                      f"(peak {e['gemm_probe']['peak_gflops']:.1f} GFLOP/s)  checksum "
                      f"{e['action_checksum']!r}  load {before}")
            ratio = got["base"] / got["new"]
            ratios.append(ratio)
            print(f"K={k} round {r + 1} ratio base/new {ratio:.3f}")
        same = sums["base"] == sums["new"] and len(sums["base"]) == 1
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
