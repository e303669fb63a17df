"""What the A/B bench scripts share (`models/bench/train_ab.py`,
`client/planner/bench/act_ab.py`): two `transam` binaries run in turn, the order flipping
every round, each run's JSON report read, the load printed beside it, and the round's
ratio (base / new) taken; and the check that both sides printed one and the same value
of a field that must not move.
"""
import argparse
import json
import subprocess


def run_json(cmd: list) -> dict:
    """Runs `cmd`, which must succeed: its last output line, as JSON."""
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def load() -> str:
    """The 1, 5 and 15 minute load averages, or `?`."""
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return "?"


def parser(doc: str) -> argparse.ArgumentParser:
    """The arguments every A/B takes: the two binaries, their labels, the rounds."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--base", required=True, help="the binary before the change")
    ap.add_argument("--new", required=True, help="the binary with the change")
    ap.add_argument("--base-label", default="base")
    ap.add_argument("--new-label", default="new")
    ap.add_argument("--rounds", type=int, default=7)
    return ap


def parse(ap: argparse.ArgumentParser, bench: str) -> argparse.Namespace:
    """Adds `--extra` (more `transam <bench>` arguments) and parses: `a.extra` is a list."""
    ap.add_argument("--extra", default="", help=f"more `{bench}` arguments, space-separated")
    a = ap.parse_args()
    a.extra = a.extra.split()
    return a


def header(a: argparse.Namespace, command: str) -> None:
    """Prints the command every run runs and which binary is which."""
    print(f"# transam {command} {' '.join(a.extra)}".rstrip())
    print(f"# base = {a.base_label}, new = {a.new_label}; order flips every round")


def alternate(a: argparse.Namespace, run, detail, prefix: str = ""):
    """`a.rounds` rounds of `run(binary)` on both binaries, base first in even rounds.

    Prints a line a run (`prefix`, the round, the side, the median and the minimum,
    `detail(report)`, the load before it) and a line a round (its ratio base / new).
    Returns the rounds' ratios and each side's reports, in order.
    """
    sides = [("base", a.base, a.base_label), ("new", a.new, a.new_label)]
    ratios, reports = [], {"base": [], "new": []}
    for r in range(a.rounds):
        order = sides if r % 2 == 0 else sides[::-1]
        got = {}
        for key, binary, label in order:
            before = load()
            rep = run(binary)
            got[key] = rep["median_ms"]
            reports[key].append(rep)
            print(f"{prefix}round {r + 1} {key:4} ({label}): median {rep['median_ms']:.2f} ms "
                  f"min {rep['min_ms']:.2f}{detail(rep)}  load {before}")
        ratio = got["base"] / got["new"]
        ratios.append(ratio)
        print(f"{prefix}round {r + 1} ratio base/new {ratio:.3f}")
    return ratios, reports


def identical(reports: dict, field: str):
    """Whether every report of both sides has one and the same `extra[field]`; each
    side's set of values."""
    values = {key: {rep["extra"][field] for rep in reps} for key, reps in reports.items()}
    return values["base"] == values["new"] and len(values["base"]) == 1, values
