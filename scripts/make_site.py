#!/usr/bin/env python3
"""Writes a synthetic site the way real exports come: open, Y-up, in centimetres, in parts.

Usage: make_site.py OUT.obj [--triangles N] [--seed S]   (numpy only)

A 120 m square site: a gently rolling ground sheet (open: no underside), buildings as
boxes without floors (open at the bottom, each its own part, some overlapping a
neighbour), a few single-sided walls (fences: one sheet, no thickness), every vertex
written once per part (duplicated where parts touch). Y is up, units are centimetres. The
ground's resolution is chosen so that the whole has about N triangles (default 100,000).
"""
import argparse
from pathlib import Path

import numpy as np

SITE_CM = 12_000.0


def ground(n):
    """A heightfield sheet of n × n cells, z-up (x, y, height), in cm."""
    xs = np.linspace(-SITE_CM / 2, SITE_CM / 2, n + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    h = 60.0 * np.sin(x / 1900.0) * np.cos(y / 2300.0) + 30.0 * np.sin((x + y) / 700.0)
    v = np.stack([x.ravel(), y.ravel(), h.ravel()], axis=1)
    i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    a, b, c, d = i.ravel(), (i + n + 1).ravel(), (i + n + 2).ravel(), (i + 1).ravel()
    # Counter-clockwise seen from above: the sheet's normal points up.
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return v, f


def open_box(cx, cy, w, d, h, base):
    """Four walls and a roof, no floor: outward, z-up, in cm."""
    x0, x1, y0, y1, z0, z1 = cx - w / 2, cx + w / 2, cy - d / 2, cy + d / 2, base, base + h
    v = np.array([[x, y, z] for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)], float)
    f = np.array([[4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4], [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2],
                  [1, 3, 7], [1, 7, 5]])
    return v, f


def fence(x0, y0, x1, y1, h, base):
    """One vertical sheet from (x0, y0) to (x1, y1), h high."""
    v = np.array([[x0, y0, base], [x1, y1, base], [x1, y1, base + h], [x0, y0, base + h]], float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--triangles", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    parts = []
    for _ in range(40):
        w, d = rng.uniform(600, 1600, 2)
        cx, cy = rng.uniform(-SITE_CM / 2 + 1000, SITE_CM / 2 - 1000, 2)
        parts.append(open_box(cx, cy, w, d, rng.uniform(800, 3500), -50.0))
    for _ in range(10):
        x0, y0 = rng.uniform(-SITE_CM / 2 + 500, SITE_CM / 2 - 500, 2)
        ang = rng.uniform(0, np.pi)
        length = rng.uniform(1000, 3000)
        parts.append(fence(x0, y0, x0 + length * np.cos(ang), y0 + length * np.sin(ang), 250.0, -20.0))
    left = max(a.triangles - sum(len(f) for _, f in parts), 2)
    parts.insert(0, ground(max(int(np.sqrt(left / 2)), 1)))
    lines, base = [], 0
    for v, f in parts:
        # z-up → y-up: (x, y, z) ↦ (x, z, -y), a rotation.
        for x, y, z in v:
            lines.append(f"v {x:.2f} {z:.2f} {-y:.2f}")
        lines.extend(f"f {p + base + 1} {q + base + 1} {r + base + 1}" for p, q, r in f)
        base += len(v)
    Path(a.out).write_text("\n".join(lines) + "\n")
    print(f"{a.out}: {sum(len(f) for _, f in parts)} triangles, {base} vertices, Y up, cm")


if __name__ == "__main__":
    main()
