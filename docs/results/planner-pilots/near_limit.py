"""The prequential one-step error near the safety limits against the rest, per run folder.

Usage: python3 near_limit.py DIR [DIR ...]   (each DIR an `--out` of `transam run`)

From each folder's episodes.csv, over the planned episodes (2..N) — each judged by the
model it was planned with, trained on the episodes before it — pools the squared errors:
  near: the transitions whose true next state the driver's predicate flags at the
        near-limit margin (columns near_limit_rows, near_limit_error), and the share of
        them whose predicted next state it flags too (near_limit_predicted: did the model
        see the load coming?);
  free: all the others (from model_error × steps less the near part).
Prints rows and MSE of each, their ratio, the near MSE per seed, and for episodes 2–7
against 8–N (does the near error fall as the session learns?). Where recorded, also the
reward optimism per step (the reward of the model's prediction less the true one; > 0:
the model expected more progress than came), over all planned steps and near the limits,
and on the steps in contact: their share, MSE and optimism, the optimism on the steps that
enter contact, and the contact runs per planned episode."""
import csv
import os
import sys

D = 8  # state dimensions (the simulator's)


def pooled(rows):
    near_sse = near_n = free_sse = free_n = 0.0
    seen = 0
    for x in rows:
        steps = int(x["steps"])
        total = float(x["model_error"]) * steps * D
        k = int(x["near_limit_rows"] or 0)
        seen += int(x.get("near_limit_predicted") or 0)
        near = float(x["near_limit_error"]) * k * D if k else 0.0
        near_sse += near
        near_n += k
        free_sse += total - near
        free_n += steps - k
    mse = lambda sse, n: sse / (n * D) if n else float("nan")
    return int(near_n), mse(near_sse, near_n), int(free_n), mse(free_sse, free_n), seen


for d in sys.argv[1:]:
    if not os.path.isfile(os.path.join(d, "episodes.csv")):
        continue  # e.g. the pilots' script beside their folders
    rows = [x for x in csv.DictReader(open(d + "/episodes.csv")) if int(x["episode"]) >= 2]
    if not rows or "near_limit_rows" not in rows[0]:
        print(d, ": no near-limit columns (written before they were recorded)")
        continue
    nn, nm, fn, fm, seen = pooled(rows)
    seeds = sorted({x["seed"] for x in rows}, key=int)
    per_seed = " ".join("s%s %.2e" % (s, pooled([x for x in rows if x["seed"] == s])[1]) for s in seeds)
    early = pooled([x for x in rows if int(x["episode"]) <= 7])
    late = pooled([x for x in rows if int(x["episode"]) >= 8])
    optimism = ""
    if "reward_optimism" in rows[0]:
        steps = sum(int(x["steps"]) for x in rows)
        total = sum(float(x["reward_optimism"]) * int(x["steps"]) for x in rows)
        near = sum(float(x["near_limit_optimism"]) * int(x["near_limit_rows"])
                   for x in rows if x["near_limit_optimism"])
        optimism = " | optimism/step %+.4f, near %+.4f" % (total / steps, near / max(1, nn))
    if "contact_rows" in rows[0]:
        touching = sum(int(x["contact_rows"]) for x in rows)
        entries = sum(int(x["contact_entries"]) for x in rows)
        sse = sum(float(x["contact_error"]) * int(x["contact_rows"]) for x in rows if x["contact_error"])
        gain = sum(float(x["contact_optimism"]) * int(x["contact_rows"]) for x in rows if x["contact_optimism"])
        entry = sum(float(x["entry_optimism"]) * int(x["contact_entries"]) for x in rows if x["entry_optimism"])
        optimism += " | contact %.0f%% of steps, MSE %.2e, optimism %+.4f, entering %+.4f, %.1f runs/episode" % (
            100 * touching / max(1, nn + fn), sse / max(1, touching), gain / max(1, touching),
            entry / max(1, entries), entries / len(rows))
    print(
        "%-10s near %4d rows (%.0f%%), predicted near %.0f%%, MSE %.2e | free %5d rows MSE %.2e | "
        "near/free %.1f | near MSE ep 2-7 %.2e, 8- %.2e%s | %s"
        % (d, nn, 100 * nn / (nn + fn), 100 * seen / max(1, nn), nm, fn, fm, nm / fm, early[1], late[1], optimism, per_seed)
    )
