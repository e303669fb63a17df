#!/usr/bin/env python3
"""Read a TRANS-AM aggregate with its parent closure, predict with it in numpy, and write it
back from numpy, exactly as docs/model-format.md "Aggregates" describes.

    python3 aggregate.py MODELS_DIR ROOT_DIGEST OUT_DIR

MODELS_DIR holds model files named DIGEST.safetensors (DIGEST = the file's sha256, as the
registry addresses it). Writes OUT_DIR/predictions.json (write_model.py's layout, every
member of the root and the mean, float64) and OUT_DIR/roundtrip.safetensors: the root
aggregate re-exported by `export_aggregate` from the numpy arrays read. The Rust test
`models/tests/format_interop.rs` checks both. Needs `pip install safetensors numpy`.
"""

import hashlib
import json
import os
import sys

try:
    import numpy as np
    from safetensors.numpy import load_file, save_file
except ImportError as e:  # The Rust test shows this message.
    sys.exit(f"missing Python module ({e}): pip install safetensors numpy")

from predict import load
from write_model import ensemble_metadata, ensemble_tensors, predict as predict_member


def export_aggregate(path, parents, theta, members, input_mean, input_std, target_mean,
                     target_std, env, created_at, trainer, mode="full", bn_eps=1e-5,
                     extra=None):
    """Write an aggregate file.

    parents: the sha256 hex digests of the parents' model files, in theta's row order.
    theta: [K + 1, D], row k weights parent k, the last row the auxiliary ensemble.
    members, the four normalisation vectors, env, created_at, trainer, bn_eps, extra:
      the auxiliary ensemble and the file's provenance, as write_model.export takes them.
    mode: "full", "no_aux" (then theta's last row must be 0) or "mean_agg".
    """
    theta = np.ascontiguousarray(theta, dtype=np.float32)
    assert theta.shape == (len(parents) + 1, len(target_mean)), theta.shape
    tensors = ensemble_tensors(members, input_mean, input_std, target_mean, target_std)
    tensors["theta_agg"] = theta
    metadata = {
        **ensemble_metadata(members, input_mean, target_mean, env, created_at, trainer,
                            bn_eps, extra),
        "transam.format_version": "2",
        "transam.kind": "aggregate",
        "transam.parents": json.dumps(list(parents)),
        "transam.aggregation_mode": mode,
    }
    save_file(tensors, path, metadata=metadata)


def read_model(path):
    """A model file of either kind as a dict of metadata and float64 arrays (exact: every
    float32 is a float64, so converting back gives the file's values)."""
    meta, members, norm = load(path)
    as64 = lambda v: np.asarray(v, dtype=np.float64)
    version = meta["transam.format_version"]
    kind = meta["transam.kind"] if version == "2" else "source"
    model = {
        "kind": kind,
        "meta": meta,
        "members": [{"layers": [(as64(w), as64(b)) for w, b in e["layers"]],
                     "bns": [tuple(as64(v) for v in bn) for bn in e["bns"]]} for e in members],
        "norm": [as64(v) for v in norm],
        "bn_eps": float(meta["transam.bn_eps"]),
    }
    if kind == "aggregate":
        model["parents"] = json.loads(meta["transam.parents"])
        model["mode"] = meta["transam.aggregation_mode"]
        model["theta"] = as64(load_file(path)["theta_agg"])
    return model


def load_closure(models_dir, digest, closure=None):
    """The model `digest` and, recursively, its parents: {digest: model}; every file's
    sha256 is checked against the digest it was asked for."""
    closure = {} if closure is None else closure
    if digest in closure:
        return closure
    path = os.path.join(models_dir, f"{digest}.safetensors")
    with open(path, "rb") as f:
        actual = hashlib.sha256(f.read()).hexdigest()
    assert actual == digest, f"{path} has sha256 {actual}"
    closure[digest] = model = read_model(path)
    for parent in model.get("parents", []):
        load_closure(models_dir, parent, closure)
    return closure


def ensemble_size(closure, digest):
    m = closure[digest]
    if m["kind"] == "aggregate" and m["mode"] == "no_aux":
        return max(ensemble_size(closure, p) for p in m["parents"])
    return len(m["members"])


def predict(closure, digest, states, actions, member=None):
    """Next states of model `digest` for member `member` (None: the mean prediction):
    member m of an aggregate is
        s + sum_k theta[k] * (g_k(s, a; m mod E_k) - s) + theta[K] * delta_aux(s, a; m),
    where a parent with one member (E_k = 1) gives its mean prediction, and the mean
    prediction of an aggregate uses every parent's mean and the auxiliary members' mean
    delta (no auxiliary term in no_aux)."""
    m = closure[digest]
    own = lambda e: predict_member(m["members"][e], *m["norm"], states, actions, m["bn_eps"])
    if m["kind"] == "source":
        if member is None or len(m["members"]) == 1:
            return np.mean([own(e) for e in range(len(m["members"]))], axis=0)
        return own(member)
    theta, k = m["theta"], len(m["parents"])
    out = states.copy()
    for row, parent in enumerate(m["parents"]):
        size = ensemble_size(closure, parent)
        sub = None if member is None or size == 1 else member % size
        out += theta[row] * (predict(closure, parent, states, actions, sub) - states)
    if m["mode"] != "no_aux":
        aux = (np.mean([own(e) for e in range(len(m["members"]))], axis=0)
               if member is None else own(member))
        out += theta[k] * (aux - states)
    return out


def main(models_dir, root, out_dir):
    closure = load_closure(models_dir, root)
    m = closure[root]
    assert m["kind"] == "aggregate", m["kind"]
    d, a = int(m["meta"]["transam.state_dim"]), int(m["meta"]["transam.action_dim"])
    rng = np.random.default_rng(11)
    states = rng.uniform(-1.5, 1.5, (10, d)).astype(np.float32).astype(np.float64)
    actions = rng.uniform(-1, 1, (10, a)).astype(np.float32).astype(np.float64)
    size = ensemble_size(closure, root)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "predictions.json"), "w") as out:
        json.dump({
            "states": states.tolist(),
            "actions": actions.tolist(),
            "members": [predict(closure, root, states, actions, e).tolist()
                        for e in range(size)],
            "mean": predict(closure, root, states, actions).tolist(),
            "metadata": m["meta"],
        }, out)

    meta = m["meta"]
    own_keys = {"transam.format_version", "transam.kind", "transam.parents",
                "transam.aggregation_mode", "transam.state_dim", "transam.action_dim",
                "transam.hidden", "transam.ensemble_size", "transam.bn_eps", "transam.env",
                "transam.created_at", "transam.trainer"}
    export_aggregate(os.path.join(out_dir, "roundtrip.safetensors"), m["parents"], m["theta"],
                     m["members"], *m["norm"], env=json.loads(meta["transam.env"]),
                     created_at=meta["transam.created_at"], trainer=meta["transam.trainer"],
                     mode=m["mode"], bn_eps=float(meta["transam.bn_eps"]),
                     extra={k: v for k, v in meta.items() if k not in own_keys})


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit("usage: aggregate.py MODELS_DIR ROOT_DIGEST OUT_DIR")
    main(*sys.argv[1:])
