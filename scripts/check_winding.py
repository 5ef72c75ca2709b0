#!/usr/bin/env python3
"""Independent check of ntm's inside/outside on meshes that are not watertight.

Usage: check_winding.py NTM_BINARY (needs `pip install libigl numpy`).
Writes meshes that `--env FILE` once refused — a box with a missing face, two overlapping
boxes, a single-sided wall, a triangle soup with duplicated and unreferenced vertices, two
boxes wound opposite ways, and a Y-up open box in centimetres — imports each with
`ntm scene export` (the scene frame) and `ntm scene sdf` at random points, and compares:
the sign with libigl's `fast_winding_number` on the exported OBJ (inside when |w| > 1/2),
the magnitude with libigl's point-to-mesh distance. Points where libigl's |w| lies within
0.05 of 1/2 (beside a hole, where either answer is defensible) are counted and skipped.
Exits non-zero on any sign disagreement or a distance off by more than 1e-4.
"""
import subprocess
import sys
import tempfile
from pathlib import Path

import igl
import numpy as np
from ntm_files import read_obj


def box(centre, half):
    """The 8 corners and 12 outward triangles of an axis-aligned box."""
    c, h = np.asarray(centre, float), np.asarray(half, float)
    v = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], float) * h + c
    f = np.array([
        [0, 2, 3], [0, 3, 1],  # bottom (-z)
        [4, 5, 7], [4, 7, 6],  # top (+z)
        [0, 1, 5], [0, 5, 4],  # -y
        [2, 6, 7], [2, 7, 3],  # +y
        [0, 4, 6], [0, 6, 2],  # -x
        [1, 3, 7], [1, 7, 5],  # +x
    ])
    return v, f


def merged(*parts):
    vs, fs, base = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + base)
        base += len(v)
    return np.vstack(vs), np.vstack(fs)


def write_obj(path, v, f):
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    Path(path).write_text("\n".join(lines) + "\n")


def meshes():
    """(name, vertices, triangles, extra `ntm scene` flags), in file units."""
    v, f = box([0, 0, 1], [1, 1, 1])
    yield "box without its top", v, f[[0, 1] + list(range(4, 12))], []
    yield "two overlapping boxes", *merged(box([-0.5, 0, 1], [1, 1, 1]), box([0.5, 0.3, 1.2], [1, 1, 1])), []
    wall_v = np.array([[0, -1, 0], [0, 1, 0], [0, 1, 2], [0, -1, 2]], float)
    wall_f = np.array([[0, 1, 2], [0, 2, 3]])
    yield "single-sided wall and a box", *merged((wall_v, wall_f), box([1.2, 0, 0.5], [0.4, 0.4, 0.5])), []
    sv, sf = merged(box([-1, 0, 0.5], [0.6, 0.6, 0.5]), box([1, 0, 0.5], [0.6, 0.6, 0.5]))
    soup_v = np.vstack([sv[sf.reshape(-1)], np.full((5, 3), 7.0)])  # every corner repeated, 5 unused
    yield "triangle soup, duplicated and unreferenced vertices", soup_v, np.arange(len(sf) * 3).reshape(-1, 3), []
    a, b = box([-1, 0, 0.5], [0.6, 0.6, 0.5]), box([1, 0, 0.5], [0.6, 0.6, 0.5])
    yield "two boxes wound opposite ways", *merged(a, (b[0], b[1][:, ::-1])), []
    # Y-up, centimetres: the open box stood on its side, 300 cm wide.
    v, f = box([0, 0, 100], [150, 150, 100])
    yield "Y-up open box in cm", v[:, [0, 2, 1]] * [1, 1, -1], f[2:][:, ::-1], ["--up-axis", "y", "--units", "cm"]


def main():
    ntm = sys.argv[1]
    rng = np.random.default_rng(3)
    failed = False
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, v, f, flags) in enumerate(meshes()):
            mesh, obj, pts, out = (Path(tmp) / f"{k}.{ext}" for ext in ("in.obj", "obj", "csv", "out"))
            write_obj(mesh, v, f)
            env = ["--env", str(mesh), *flags]
            subprocess.run([ntm, "scene", "export", *env, "--out", obj], check=True, capture_output=True)
            ev, ef = read_obj(obj)
            lo, hi = ev.min(axis=0), ev.max(axis=0)
            p = rng.uniform(lo - 0.15, hi + 0.15, size=(4000, 3)).astype(np.float32)
            np.savetxt(pts, p, delimiter=",", fmt="%.9g")
            subprocess.run([ntm, "scene", "sdf", *env, "--points", pts, "--out", out], check=True, capture_output=True)
            ours = np.loadtxt(out)
            q = p.astype(np.float64)
            w = igl.fast_winding_number(ev, ef, q)
            sq, *_ = igl.point_mesh_squared_distance(q, ev, ef)
            clear = np.abs(np.abs(w) - 0.5) > 0.05
            disagree = int(((ours < 0) != (np.abs(w) > 0.5))[clear].sum())
            worst = float(np.abs(np.abs(ours) - np.sqrt(sq)).max())
            inside = int((np.abs(w) > 0.5).sum())
            print(
                f"{name}: {len(p)} points ({inside} inside by libigl, {int((~clear).sum())} beside |w| = 1/2 skipped), "
                f"{disagree} sign disagreements, max | |ntm| - libigl distance | = {worst:.3g}"
            )
            failed |= disagree > 0 or worst > 1e-4
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
