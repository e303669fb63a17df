#!/usr/bin/env python3
"""Compare every finished session of a re-run with the same session of a recorded run.

    python3 docs/results/replay_check.py NEW_DIR OLD_DIR

NEW_DIR and OLD_DIR are `--out` directories of `transam experiment table1` (or any study):
each finished session is `runs/SETTING/checkpoints/session-SEED.result.json`. The
`fingerprint` field is left out: it hashes the source files, which record when they were
trained. So is each episode's `foresight`, `near_limit`, `reward_optimism` or `contact` when the recorded session has
none (it was written before sessions recorded it). Prints how many sessions match to the bit, per number of sources K, and every one
that does not.
"""
import collections
import glob
import json
import os
import sys

if len(sys.argv) != 3:
    sys.exit(__doc__)
new, old = (os.path.join(d, "runs") for d in sys.argv[1:])
same, differ, per_k = 0, [], collections.Counter()
for path in sorted(glob.glob(os.path.join(new, "*", "checkpoints", "session-*.result.json"))):
    rel = os.path.relpath(path, new)
    recorded = os.path.join(old, rel)
    if not os.path.exists(recorded):
        differ.append(rel + " (no recorded session)")
        continue
    a, b = (json.load(open(p)) for p in (path, recorded))
    a.pop("fingerprint", None)
    b.pop("fingerprint", None)
    episodes = lambda x: x.get("result", {}).get("episodes", [])
    for field in ("foresight", "near_limit", "reward_optimism", "contact"):
        if not any(field in e for e in episodes(b)):
            for e in episodes(a):
                e.pop(field, None)
    setting = rel.split(os.sep)[0]
    k = 0 if setting.startswith("scratch") else setting.split("-")[1].count("_") + 1
    if a == b:
        same += 1
        per_k[k] += 1
    else:
        differ.append(rel)
print(f"identical apart from the fingerprint: {same}; different: {len(differ)}")
print("identical per K (0 = scratch):", dict(sorted(per_k.items())))
for d in differ:
    print("differs:", d)
