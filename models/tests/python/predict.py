#!/usr/bin/env python3
"""Load a TRANS-AM model file with the Python `safetensors` package (as a numpy user
would, following docs/model-format.md) and predict next states for random rows.

    python3 predict.py MODEL.safetensors OUT.json

OUT.json has the layout of write_model.py's predictions.json. The Rust test
`models/tests/format_interop.rs` uses it to check files written by Rust. Needs
`pip install safetensors numpy`.
"""

import json
import sys

try:
    import numpy as np
    from safetensors import safe_open
    from safetensors.numpy import load_file
except ImportError as e:  # The Rust test shows this message.
    sys.exit(f"missing Python module ({e}): pip install safetensors numpy")

from write_model import predict


def load(path):
    with safe_open(path, framework="np") as f:
        meta = f.metadata()
    t = load_file(path)
    # Version 1, or 2 (a source, or an aggregate's auxiliary ensemble: the same layout).
    assert meta["transam.format_version"] in ("1", "2"), meta
    assert all(v.dtype == np.float32 for v in t.values())
    hidden = json.loads(meta["transam.hidden"])
    members = []
    for e in range(int(meta["transam.ensemble_size"])):
        layers = [(t[f"member.{e}.layer.{l}.weight"], t[f"member.{e}.layer.{l}.bias"])
                  for l in range(len(hidden) + 1)]
        bns = [tuple(t[f"member.{e}.bn.{l}.{s}"]
                     for s in ("gamma", "beta", "running_mean", "running_var"))
               for l in range(len(hidden))]
        members.append({"layers": layers, "bns": bns})
    norm = [t[k] for k in ("input_norm.mean", "input_norm.std",
                           "target_norm.mean", "target_norm.std")]
    return meta, members, norm


def main(path, out_path):
    meta, members, norm = load(path)
    d, a = int(meta["transam.state_dim"]), int(meta["transam.action_dim"])
    eps = float(meta["transam.bn_eps"])
    rng = np.random.default_rng(7)
    states = rng.uniform(-2, 2, (12, d)).astype(np.float32).astype(np.float64)
    actions = rng.uniform(-1, 1, (12, a)).astype(np.float32).astype(np.float64)
    as64 = lambda v: np.asarray(v, dtype=np.float64)
    m64 = [{"layers": [(as64(w), as64(b)) for w, b in m["layers"]],
            "bns": [tuple(as64(v) for v in bn) for bn in m["bns"]]} for m in members]
    per_member = [predict(m, *[as64(v) for v in norm], states, actions, eps) for m in m64]
    with open(out_path, "w") as out:
        json.dump({
            "states": states.tolist(),
            "actions": actions.tolist(),
            "members": [p.tolist() for p in per_member],
            "mean": np.mean(per_member, axis=0).tolist(),
            "metadata": meta,
        }, out)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: predict.py MODEL.safetensors OUT.json")
    main(sys.argv[1], sys.argv[2])
