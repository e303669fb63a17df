"""Per row of selection-rows.json: the geometric mean over episodes 2..N of the row's
per-episode mean prequential model error. Usage: python3 model_error_summary.py"""
import json
import math

rows, _ = json.load(open("selection-rows.json"))
for r in rows:
    errors = [e for e in r["model_error_mean"][1:] if e]
    g = math.exp(sum(math.log(e) for e in errors) / len(errors))
    print(f"{r['name']}: {g:.3e}")
