"""Per pilot folder: how the planned episodes (2..N) ended, over all sessions and per seed.

Usage: python3 an.py DIR [DIR ...]   (every episodes.csv under each DIR)
Prints the shares of planned episodes that ended in a safety stop, in success and at the
step limit, then per seed its stop share and first success ('-': never)."""
import csv
import glob
import sys

for d in sys.argv[1:]:
    for f in glob.glob(d + "/**/episodes.csv", recursive=True):
        rows = list(csv.DictReader(open(f)))
        planned = [x for x in rows if int(x["episode"]) >= 2]
        n = max(1, len(planned))
        stops = sum(x["termination"].startswith("safety") for x in planned)
        successes = sum(x["success"] == "true" for x in planned)
        limits = sum(x["termination"] == "step_limit" for x in planned)
        out = []
        for s in sorted({r["seed"] for r in rows}, key=int):
            r = [x for x in planned if x["seed"] == s]
            sf = sum(x["termination"].startswith("safety") for x in r)
            first = [x["episode"] for x in rows if x["seed"] == s and x["success"] == "true"]
            out.append("s%s: safety %.2f first %s n=%d" % (s, sf / max(1, len(r)), first[0] if first else "-", len(r)))
        print(f, "TOTAL safety %.2f success %.2f step limit %.2f;" % (stops / n, successes / n, limits / n), "; ".join(out))
