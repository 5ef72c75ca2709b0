"""File readers shared by the check scripts: plain numpy, no ntm code."""
import json
import struct
from pathlib import Path

import numpy as np


def read_obj(path):
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of a triangle OBJ."""
    v, f = [], []
    for line in Path(path).read_text().splitlines():
        p = line.split()
        if p and p[0] == "v":
            v.append([float(x) for x in p[1:4]])
        elif p and p[0] == "f":
            f.append([int(x.split("/")[0]) - 1 for x in p[1:4]])
    return np.array(v, dtype=np.float64), np.array(f, dtype=np.int64)


def read_safetensors(path):
    """The float32 tensors of a safetensors file by name, and its metadata."""
    raw = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        assert info["dtype"] == "F32", info
        lo, hi = info["data_offsets"]
        out[name] = np.frombuffer(data[lo:hi], dtype="<f4").reshape(info["shape"])
    return out, header.get("__metadata__", {})
