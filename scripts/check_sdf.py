#!/usr/bin/env python3
"""Independent check of `ntm scene sdf`: signed distance from the exported OBJ with libigl.

Usage: check_sdf.py NTM_BINARY [SCENE ...] (needs `pip install libigl numpy`).
Exports each scene, draws random points in its flyable volume, asks `ntm scene sdf`,
computes libigl's winding-number signed distance from the OBJ alone, and reports the
largest difference. Exits non-zero if any exceeds 1e-4.
"""
import subprocess
import sys
import tempfile
from pathlib import Path

import igl
import numpy as np
from ntm_files import read_obj


def main():
    ntm = sys.argv[1]
    scenes = sys.argv[2:] or ["stonehenge", "ice_forest", "building_forest"]
    worst_all = 0.0
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        for scene in scenes:
            obj, pts, out = (Path(tmp) / f"{scene}.{ext}" for ext in ("obj", "csv", "out"))
            subprocess.run([ntm, "scene", "export", "--env", scene, "--out", obj], check=True, capture_output=True)
            v, f = read_obj(obj)
            lo, hi = v.min(axis=0), v.max(axis=0)
            lo[2] = 0.0
            p = rng.uniform(lo - 0.1, hi + 0.1, size=(5000, 3)).astype(np.float32)
            np.savetxt(pts, p, delimiter=",", fmt="%.9g")
            subprocess.run([ntm, "scene", "sdf", "--env", scene, "--points", pts, "--out", out], check=True, capture_output=True)
            ours = np.loadtxt(out)
            theirs, *_ = igl.signed_distance(p.astype(np.float64), v, f, sign_type=igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)
            worst = float(np.abs(ours - theirs).max())
            inside = int((theirs < 0).sum())
            print(f"{scene}: {len(p)} points ({inside} inside), max |ntm - libigl| = {worst:.3g}")
            worst_all = max(worst_all, worst)
    sys.exit(0 if worst_all <= 1e-4 else 1)


if __name__ == "__main__":
    main()
