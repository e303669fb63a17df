#!/usr/bin/env python3
"""Export a TRANS-AM source model from numpy, exactly as docs/model-format.md describes,
and compute reference next-state predictions with a plain numpy forward pass.

    python3 write_model.py OUT_DIR

writes OUT_DIR/model.safetensors and OUT_DIR/predictions.json:
{"states": [[..]], "actions": [[..]], "members": [[[..]] per member], "mean": [[..]]}.
The Rust test `models/tests/format_interop.rs` loads the model and checks that it predicts
the same within 1e-5. Needs `pip install safetensors numpy`.
"""

import json
import os
import sys

try:
    import numpy as np
    from safetensors.numpy import save_file
except ImportError as e:  # The Rust test shows this message.
    sys.exit(f"missing Python module ({e}): pip install safetensors numpy")


def ensemble_tensors(members, input_mean, input_std, target_mean, target_std):
    """The tensors of an ensemble (a source's, or an aggregate's auxiliary ensemble).

    members: list of dicts, one per ensemble member, with
      "layers": [(W, b), ...]  W of shape [out, in], b of shape [out];
                                one more dense layer than hidden layers
      "bns":    [(gamma, beta, running_mean, running_var), ...]  one per hidden layer
    input_mean/std: [D + A]; target_mean/std: [D] (statistics of next_state - state).
    """
    f32 = lambda x: np.ascontiguousarray(x, dtype=np.float32)
    tensors = {}
    for e, member in enumerate(members):
        for l, (w, b) in enumerate(member["layers"]):
            tensors[f"member.{e}.layer.{l}.weight"] = f32(w)
            tensors[f"member.{e}.layer.{l}.bias"] = f32(b)
        for l, (gamma, beta, mean, var) in enumerate(member["bns"]):
            tensors[f"member.{e}.bn.{l}.gamma"] = f32(gamma)
            tensors[f"member.{e}.bn.{l}.beta"] = f32(beta)
            tensors[f"member.{e}.bn.{l}.running_mean"] = f32(mean)
            tensors[f"member.{e}.bn.{l}.running_var"] = f32(var)
    tensors["input_norm.mean"] = f32(input_mean)
    tensors["input_norm.std"] = f32(input_std)
    tensors["target_norm.mean"] = f32(target_mean)
    tensors["target_norm.std"] = f32(target_std)
    return tensors


def ensemble_metadata(members, input_mean, target_mean, env, created_at, trainer,
                      bn_eps=1e-5, extra=None):
    """The metadata of an ensemble file: a source's (format version 1), which an aggregate
    extends with its own keys.

    env: {"driver": str, "phi": float, "params": {...}}.
    """
    state_dim = len(target_mean)
    hidden = [int(w.shape[0]) for w, _ in members[0]["layers"][:-1]]
    return {
        "transam.format_version": "1",
        "transam.state_dim": str(state_dim),
        "transam.action_dim": str(len(input_mean) - state_dim),
        "transam.hidden": json.dumps(hidden),
        "transam.ensemble_size": str(len(members)),
        "transam.bn_eps": repr(float(bn_eps)),
        "transam.env": json.dumps(env),
        "transam.created_at": created_at,
        "transam.trainer": trainer,
        **(extra or {}),
    }


def export(path, members, input_mean, input_std, target_mean, target_std,
           env, created_at, trainer, bn_eps=1e-5, extra=None):
    """Write a source model file: the ensemble_tensors and ensemble_metadata of the
    arguments."""
    tensors = ensemble_tensors(members, input_mean, input_std, target_mean, target_std)
    metadata = ensemble_metadata(members, input_mean, target_mean, env, created_at, trainer,
                                 bn_eps, extra)
    save_file(tensors, path, metadata=metadata)


def predict(member, input_mean, input_std, target_mean, target_std, states, actions,
            bn_eps=1e-5):
    """Next states for rows of (state, action), batch norm in eval mode, in float64."""
    x = (np.concatenate([states, actions], axis=1) - input_mean) / input_std
    for (w, b), (gamma, beta, mean, var) in zip(member["layers"], member["bns"]):
        x = x @ w.T + b
        x = gamma * (x - mean) / np.sqrt(var + bn_eps) + beta
        x = np.maximum(x, 0.0)
    w, b = member["layers"][-1]
    z = x @ w.T + b
    return states + target_mean + target_std * z


def random_members(rng, state_dim, action_dim, hidden, ensemble_size):
    widths = [state_dim + action_dim, *hidden, state_dim]
    u = lambda lo, hi, *shape: rng.uniform(lo, hi, shape).astype(np.float32)
    return [
        {
            "layers": [(u(-0.5, 0.5, o, i), u(-0.1, 0.1, o)) for i, o in zip(widths, widths[1:])],
            "bns": [(u(0.5, 1.5, h), u(-0.2, 0.2, h), u(-0.3, 0.3, h), u(0.5, 2.0, h))
                    for h in hidden],
        }
        for _ in range(ensemble_size)
    ]


def main(out_dir):
    rng = np.random.default_rng(2026)
    state_dim, action_dim, hidden, ensemble_size = 8, 3, [32, 24], 3
    members = random_members(rng, state_dim, action_dim, hidden, ensemble_size)
    f = lambda lo, hi, n: rng.uniform(lo, hi, n).astype(np.float32)
    input_mean, input_std = f(-1, 1, state_dim + action_dim), f(0.5, 2, state_dim + action_dim)
    target_mean, target_std = f(-0.1, 0.1, state_dim), f(0.05, 0.5, state_dim)

    os.makedirs(out_dir, exist_ok=True)
    export(os.path.join(out_dir, "model.safetensors"), members, input_mean, input_std,
           target_mean, target_std,
           env={"driver": "sim", "phi": -0.3, "params": {"seed": 3}},
           created_at="2026-12-14T04:05:06Z",
           trainer="numpy reference exporter (models/tests/python/write_model.py)",
           extra={"description": "random weights for the interop test"})

    states = f(-2, 2, (16, state_dim))
    actions = f(-1, 1, (16, action_dim))
    as64 = lambda a: np.asarray(a, dtype=np.float64)
    m64 = [{"layers": [(as64(w), as64(b)) for w, b in m["layers"]],
            "bns": [tuple(as64(v) for v in bn) for bn in m["bns"]]} for m in members]
    norm = [as64(v) for v in (input_mean, input_std, target_mean, target_std)]
    per_member = [predict(m, *norm, as64(states), as64(actions)) for m in m64]
    with open(os.path.join(out_dir, "predictions.json"), "w") as out:
        json.dump({
            "states": states.astype(np.float64).tolist(),
            "actions": actions.astype(np.float64).tolist(),
            "members": [p.tolist() for p in per_member],
            "mean": np.mean(per_member, axis=0).tolist(),
        }, out)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: write_model.py OUT_DIR")
    main(sys.argv[1])
