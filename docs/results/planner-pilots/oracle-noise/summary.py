"""Prints the oracle-noise runs (run.sh) as a table: kind, horizon, SD, and the outcomes."""
import glob
import json
import os

print("| error | horizon | RMS per coordinate (su) | successes | safety stops | step limit |")
print("|---|---|---|---|---|---|")
def key(p):
    kind, h, sd = os.path.basename(p)[:-5].split("-", 2)
    return (h, float(sd), kind)
for p in sorted(glob.glob(os.path.join(os.path.dirname(__file__) or ".", "*-h*-*.json")), key=key):
    kind, h, sd = key(p)[2], key(p)[0], key(p)[1]
    r = json.load(open(p))[0]
    n, s, st = r["episodes"], r["successes"], r["safety_stops"]
    label = "none (exact)" if not sd else kind if kind in ("fresh", "field") else f"field, length {kind[5:]} su"
    print(f"| {label} | {h[1:]} | {sd:g} | {s} / {n} | {st} | {n - s - st} |")
