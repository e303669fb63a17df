#!/usr/bin/env python3
"""Our act() against mbrl-lib's PETS act(), side by side on this machine, now.

Runs `transam bench planner --json` and `pets_step.py` (beside this script) alternately (the
order flips every round), N rounds of each configuration, and prints every round's ratio
(mbrl-lib time / ours) and their median. `--optimizer SPEC` (transam's spelling: `cem`,
`icem`, `mppi:gamma=10`, ...) runs that optimiser on both sides, with the same parameters
(pets_step.py's defaults are transam's; the spec's keys are passed to it with --set). The machine is shared and noisy: a figure from
another run is not a ratio, so only ratios measured here, round by round, are quoted.

    python3 client/planner/bench/side_by_side.py --rounds 5 --out docs/results/side-by-side

`--versus-cem SPEC` asks instead whether SPEC buys its smaller population back as time: three
sides per round — our act() with SPEC, our act() with CEM (the default), mbrl-lib's act()
with its CEMOptimizer at the same sizes — in an order that reverses every round, so each
pair of sides swaps places from one round to the next. It reports, per round and as medians,
ours-CEM / ours-SPEC and mbrl-CEM / ours-SPEC (issue 37: iCEM at ¼ of CEM's evaluations
≥ 3.5× faster than our CEM, ≥ 10× than mbrl-lib's at K = 0, ≥ 7× at K = 4).

Installs mbrl-lib 0.2.0 and PyTorch into a venv ($XDG_CACHE_HOME/transam/mbrl-venv, or
--venv) when it is missing; builds nothing: pass --binary or build
`cargo build --release -p transam` first. Both sides run on one thread.
"""
import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
# mbrl-lib's PETS act(), timed by our driver beside this script.
ANCHOR = Path(__file__).resolve().parent / "pets_step.py"


def cpu_model() -> str | None:
    """The CPU's model name: figures from machines with other cores are not comparable."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def venv_python(venv: Path) -> Path:
    python = venv / "bin" / "python"
    probe = [str(python), "-c", "import mbrl, torch, hydra, omegaconf, gymnasium"]
    if python.exists() and subprocess.run(probe, capture_output=True).returncode == 0:
        return python
    print(f"installing mbrl-lib 0.2.0 and torch into {venv} (once)", file=sys.stderr)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = [str(python), "-m", "pip", "install", "-q"]
    # Two steps: mbrl 0.2.0 pins an old omegaconf, which the anchor's hydra then upgrades.
    subprocess.run(pip + ["torch", "mbrl==0.2.0", "gymnasium"], check=True)
    subprocess.run(pip + ["hydra-core>=1.3", "omegaconf>=2.3"], check=True)
    return python


def split_spec(spec: str) -> tuple[str, dict]:
    """`icem:population=75,alpha=0.2` → ("icem", {"population": "75", "alpha": "0.2"})."""
    name, _, params = spec.partition(":")
    pairs = {}
    for item in filter(None, (p.strip() for p in params.split(","))):
        key, sep, value = item.partition("=")
        if not sep:
            sys.exit(f"--optimizer: {item!r} is not KEY=VALUE")
        pairs[key.strip()] = value.strip()
    return name.strip(), pairs


def ours(binary: str, sources: int, particles: int, steps: int, threads: int,
         optimizer: str) -> dict:
    cmd = [binary, "bench", "planner", "--json", "--sources", str(sources),
           "--particles", str(particles), "--steps", str(steps), "--threads", str(threads),
           "--optimizer", optimizer]
    if particles > 1:
        cmd += ["--propagation", "ts-inf"]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def theirs(python: Path, models: int, particles: int, steps: int, optimizer: str) -> float:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    name, params = split_spec(optimizer)
    cmd = [str(python), str(ANCHOR), "--models", str(models), "--particles", str(particles),
           "--steps", str(steps), "--threads", "1", "--optimizer", name]
    if particles > 1:
        cmd += ["--propagation", "tsinf"]
    population = params.pop("population", params.pop("population_size", None))
    if population is not None:
        cmd += ["--population", population]
    for key, value in params.items():
        cmd += ["--set", f"{key}={value}"]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env).stdout
    return float(out.strip().splitlines()[-1]) * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=20, help="timed act() calls per run, each side")
    p.add_argument("--binary", default=str(ROOT / "target" / "release" / "transam"))
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    p.add_argument("--venv", type=Path, default=cache / "transam" / "mbrl-venv")
    p.add_argument("--configs", default="0x1,4x1",
                   help="comma-separated KxPARTICLES (K sources; particles > 1 use TS-inf)")
    p.add_argument("--threads", default="1",
                   help="comma-separated thread counts for our act() (mbrl-lib always runs on 1)")
    p.add_argument("--optimizer", default="cem",
                   help="transam's --optimizer SPEC, run on both sides (cem, icem, mppi:gamma=10, ...)")
    p.add_argument("--versus-cem", metavar="SPEC",
                   help="three sides: our act() with SPEC, ours with CEM, mbrl-lib's with CEM "
                        "(replaces --optimizer)")
    p.add_argument("--no-anchor", action="store_true",
                   help="time only our act() (its fraction of the floor), not mbrl-lib's")
    p.add_argument("--out", type=Path, help="directory for rounds.json and summary.md")
    args = p.parse_args()
    if args.rounds < 1 or args.steps < 1:
        sys.exit("--rounds and --steps must be at least 1")
    if not Path(args.binary).exists():
        sys.exit(f"no binary at {args.binary}: run `cargo build --release -p transam` or pass --binary")
    configs = []
    for c in args.configs.split(","):
        try:
            k, parts = (int(v) for v in c.split("x"))
        except ValueError:
            sys.exit(f"--configs: '{c}' is not KxPARTICLES (e.g. 4x1)")
        configs.append((k, parts))
    try:
        threads = [int(t) for t in args.threads.split(",")]
    except ValueError:
        sys.exit(f"--threads: '{args.threads}' is not a list of whole numbers (e.g. 1,2)")
    if args.versus_cem is not None:
        if args.no_anchor or args.optimizer != "cem":
            sys.exit("--versus-cem SPEC times SPEC against both CEMs: drop --no-anchor and --optimizer")
        versus_cem(args, configs, threads, venv_python(args.venv))
        return
    python = None if args.no_anchor else venv_python(args.venv)
    rows = []
    for r in range(args.rounds):
        for k, parts in configs:
            for t in threads:
                order = ["ours", "theirs"] if r % 2 == 0 else ["theirs", "ours"]
                got = {}
                for side in order:
                    if side == "ours":
                        got["ours"] = ours(args.binary, k, parts, args.steps, t, args.optimizer)
                    elif python is not None:
                        got["theirs"] = theirs(python, k + 1, parts, args.steps, args.optimizer)
                o = got["ours"]
                extra = o.get("extra", {})
                mbrl = got.get("theirs")
                row = {
                    "optimizer": args.optimizer, "round": r, "sources": k, "particles": parts, "threads": t,
                    "first": order[0], "ours_ms": o["median_ms"], "mbrl_ms": mbrl,
                    "ratio": None if mbrl is None else mbrl / o["median_ms"],
                    "act_gflop": extra.get("act_gflop"),
                    "floor_ms": extra.get("floor_ms"),
                    "ours_over_floor": extra.get("median_over_floor"),
                    "gemm_probe": extra.get("gemm_probe"),
                    "load_avg_1m": o.get("load_avg_1m"),
                }
                rows.append(row)
                vs = "" if mbrl is None else f", mbrl-lib {mbrl:.2f} ms, ratio {row['ratio']:.2f}x"
                print(f"round {r} K={k} particles={parts} threads={t}: ours {row['ours_ms']:.2f} ms"
                      f"{vs} (ours {row['ours_over_floor']:.2f}x its floor)", flush=True)
    if python is not None:
        # mbrl-lib's time over our floor: the ratio a kernel running at this machine's GEMM
        # peak would reach, so the most any change of ours could show.
        lines = ["| K | particles | our threads | rounds | per-round ratio (mbrl-lib / ours) | median ratio | ours / floor (median) | ratio at the floor (median) |",
                 "|---|---|---|---|---|---|---|---|"]
    else:
        lines = ["| K | particles | threads | rounds | GFLOP per act() | act() median of rounds (ms) | floor (ms) | act() / floor (median) |",
                 "|---|---|---|---|---|---|---|---|"]
    for k, parts in configs:
        for t in threads:
            sel = [x for x in rows if (x["sources"], x["particles"], x["threads"]) == (k, parts, t)]
            floors = [x["ours_over_floor"] for x in sel]
            if python is not None:
                ratios = [x["ratio"] for x in sel]
                ceilings = [x["mbrl_ms"] / x["floor_ms"] for x in sel]
                lines.append(f"| {k} | {parts} | {t} | {len(sel)} | {', '.join(f'{v:.2f}' for v in ratios)} | "
                             f"**{statistics.median(ratios):.2f}×** | {statistics.median(floors):.2f} | "
                             f"{statistics.median(ceilings):.2f}× |")
            else:
                ms = statistics.median(x["ours_ms"] for x in sel)
                fl = statistics.median(x["floor_ms"] for x in sel)
                lines.append(f"| {k} | {parts} | {t} | {len(sel)} | {sel[0]['act_gflop']:.2f} | {ms:.1f} | "
                             f"{fl:.1f} | {statistics.median(floors):.2f} |")
    write_out(args.out, rows, "\n".join(lines))


def write_out(out: Path | None, rows: list, summary: str, **meta_extra) -> None:
    """Print the table; with --out, write it (summary.md) and every round (rounds.json)."""
    print(summary)
    if out:
        out.mkdir(parents=True, exist_ok=True)
        probe = rows[0].get("gemm_probe") if rows else None
        meta = {"when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "machine": platform.processor() or platform.machine(),
                "cpu": cpu_model(),
                "kernel": probe.get("kernel") if probe else None,
                "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
                **meta_extra}
        (out / "rounds.json").write_text(json.dumps({"meta": meta, "rounds": rows}, indent=1) + "\n")
        (out / "summary.md").write_text(summary + "\n")


def versus_cem(args, configs: list, threads: list, python: Path) -> None:
    """`--versus-cem SPEC`: our SPEC against our CEM and mbrl-lib's CEM, round by round."""
    spec = args.versus_cem
    load_before = os.getloadavg()
    rows = []
    for r in range(args.rounds):
        for k, parts in configs:
            for t in threads:
                order = ["spec", "cem", "mbrl"]
                if r % 2:
                    order.reverse()
                got = {}
                for side in order:
                    if side == "spec":
                        got[side] = ours(args.binary, k, parts, args.steps, t, spec)
                    elif side == "cem":
                        got[side] = ours(args.binary, k, parts, args.steps, t, "cem")
                    else:
                        got[side] = theirs(python, k + 1, parts, args.steps, "cem")
                s, c, m = got["spec"], got["cem"], got["mbrl"]
                row = {
                    "spec": spec, "round": r, "sources": k, "particles": parts, "threads": t,
                    "order": order,
                    "ours_spec_ms": s["median_ms"], "ours_cem_ms": c["median_ms"], "mbrl_cem_ms": m,
                    "ours_cem_over_spec": c["median_ms"] / s["median_ms"],
                    "mbrl_cem_over_spec": m / s["median_ms"],
                    # Model evaluations are proportional to GFLOP at fixed sizes: CEM's over SPEC's.
                    "work_cem_over_spec": c["extra"]["act_gflop"] / s["extra"]["act_gflop"],
                    "spec_over_floor": s["extra"].get("median_over_floor"),
                    "cem_over_floor": c["extra"].get("median_over_floor"),
                    "gemm_probe": s["extra"].get("gemm_probe"),
                    "load_avg_1m": [s.get("load_avg_1m"), c.get("load_avg_1m")],
                }
                rows.append(row)
                print(f"round {r} K={k} particles={parts} threads={t} ({' '.join(order)}): "
                      f"ours {spec} {row['ours_spec_ms']:.2f} ms, ours cem {row['ours_cem_ms']:.2f} ms, "
                      f"mbrl-lib cem {m:.2f} ms; cem/spec {row['ours_cem_over_spec']:.2f}x, "
                      f"mbrl/spec {row['mbrl_cem_over_spec']:.2f}x", flush=True)
    lines = [f"Our act() with `{spec}` against our CEM and mbrl-lib's CEMOptimizer (population 300, "
             "5 iterations, 100 elites), the same sizes; ratios are the other side's time over ours-SPEC.",
             "",
             "| K | particles | our threads | rounds | CEM's work / SPEC's | ours-CEM / ours-SPEC per round | median | min | "
             "mbrl-CEM / ours-SPEC per round | median | min | ours-SPEC ms (median) | ours-CEM ms | mbrl-CEM ms |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for k, parts in configs:
        for t in threads:
            sel = [x for x in rows if (x["sources"], x["particles"], x["threads"]) == (k, parts, t)]
            ours_r = [x["ours_cem_over_spec"] for x in sel]
            mbrl_r = [x["mbrl_cem_over_spec"] for x in sel]
            med = lambda key: statistics.median(x[key] for x in sel)
            lines.append(
                f"| {k} | {parts} | {t} | {len(sel)} | {sel[0]['work_cem_over_spec']:.2f} | "
                f"{', '.join(f'{v:.2f}' for v in ours_r)} | **{statistics.median(ours_r):.2f}×** | {min(ours_r):.2f}× | "
                f"{', '.join(f'{v:.2f}' for v in mbrl_r)} | **{statistics.median(mbrl_r):.2f}×** | {min(mbrl_r):.2f}× | "
                f"{med('ours_spec_ms'):.2f} | {med('ours_cem_ms'):.2f} | {med('mbrl_cem_ms'):.2f} |")
    write_out(args.out, rows, "\n".join(lines), versus_cem=spec,
              load_avg_before=load_before, load_avg_after=os.getloadavg())


if __name__ == "__main__":
    main()
