"""Compares the source model files of two experiment directories: tensors and every
metadata key but the creation time must be equal.

    python3 docs/results/compare_sources.py OLD_DIR NEW_DIR
"""
import json
import os
import struct
import sys


def parts(path):
    data = open(path, "rb").read()
    n = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8 : 8 + n])
    return header.pop("__metadata__", {}), header, data[8 + n :]


old, new = (os.path.join(d, "sources") for d in sys.argv[1:3])
for name in sorted(os.listdir(old)):
    m1, h1, d1 = parts(os.path.join(old, name))
    m2, h2, d2 = parts(os.path.join(new, name))
    keys = sorted(k for k in set(m1) | set(m2) if m1.get(k) != m2.get(k))
    same = "tensors identical" if (h1, d1) == (h2, d2) else "TENSORS DIFFER"
    print(f"{name}: {same}; metadata keys that differ: {keys}")
