#!/usr/bin/env python3
"""Independent check of an ntm dataset from the files alone.

Usage: check_dataset.py NTM_BINARY DATASET_DIR (needs `pip install libigl numpy`).
Reads DIR/meta.json and DIR/{train,val,test}.safetensors with plain numpy (no ntm code),
exports the scene's OBJ with `ntm scene export`, and checks every trajectory:
  - it starts at its start and ends at its goal, with strictly increasing times;
  - densely sampled (every safety/4 nu), libigl's signed distance from the OBJ is never
    below the safety distance, and it stays in the flyable volume;
  - the exact closest approach of every pair of agents over each common time interval is
    never below the inter-agent distance.
Exits non-zero on the first violation class found, printing counts.
"""
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import igl
import numpy as np
from ntm_files import read_obj, read_safetensors


def closest_approach(a0, a1, b0, b1):
    r0, dr = a0 - b0, (a1 - b1) - (a0 - b0)
    dd = (dr * dr).sum(-1)
    u = np.where(dd > 0, np.clip(-(r0 * dr).sum(-1) / np.where(dd > 0, dd, 1), 0, 1), 0)
    return np.linalg.norm(r0 + dr * u[..., None], axis=-1)


def main():
    ntm, ds = sys.argv[1], Path(sys.argv[2])
    meta = json.loads((ds / "meta.json").read_text())
    cfg = meta["config"]
    s_thresh = cfg["thresholds"]["safety_distance_nu"]
    d_thresh = cfg["thresholds"]["inter_distance_nu"]
    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "scene.obj"
        subprocess.run([ntm, "scene", "export", "--env", cfg["env"], "--out", obj], check=True, capture_output=True)
        info = json.loads(subprocess.run([ntm, "scene", "info", "--env", cfg["env"], "--json"], check=True, capture_output=True).stdout)
        v, f = read_obj(obj)
    assert info["fingerprint"] == cfg["fingerprint"], "dataset made for another scene"
    lo, hi = np.array(info["flyable_volume_nu"]["min"]), np.array(info["flyable_volume_nu"]["max"])
    bad = {"endpoints": 0, "time": 0, "env": 0, "bounds": 0, "inter": 0}
    total, worst_env, worst_inter = 0, np.inf, np.inf
    for split in ["train", "val", "test"]:
        t, _ = read_safetensors(ds / f"{split}.safetensors")
        starts, goals, traj = t["starts"], t["goals"], t["trajectories"]
        m, n, w, _ = traj.shape
        total += m * n
        pos = traj[..., 1:]
        bad["endpoints"] += int((np.abs(pos[:, :, 0] - starts).max(-1) > 1e-6).sum() + (np.abs(pos[:, :, -1] - goals).max(-1) > 1e-6).sum())
        bad["time"] += int((np.diff(traj[..., 0], axis=-1) <= 0).any(-1).sum())
        bad["bounds"] += int(((pos < lo) | (pos > hi)).any(-1).any(-1).sum())
        # Dense samples along every segment, at most s_thresh / 4 apart.
        seg = pos[:, :, 1:] - pos[:, :, :-1]
        k = int(np.ceil(np.linalg.norm(seg, axis=-1).max() / (s_thresh / 4))) + 1
        u = np.linspace(0, 1, k, endpoint=False)
        pts = pos[:, :, :-1, None, :] + seg[:, :, :, None, :] * u[:, None]
        flat = np.concatenate([pts.reshape(-1, 3), pos[:, :, -1].reshape(-1, 3)]).astype(np.float64)
        sd, *_ = igl.signed_distance(flat, v, f, sign_type=igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)
        per_traj = np.concatenate([sd[: pts.reshape(-1, 3).shape[0]].reshape(m, n, -1), sd[pts.reshape(-1, 3).shape[0] :].reshape(m, n, 1)], axis=-1)
        min_env = per_traj.min(-1)
        bad["env"] += int((min_env < s_thresh).sum())
        worst_env = min(worst_env, float(min_env.min()))
        for i in range(n):
            for j in range(i + 1, n):
                d = closest_approach(pos[:, i, :-1], pos[:, i, 1:], pos[:, j, :-1], pos[:, j, 1:]).min(-1)
                bad["inter"] += int((d < d_thresh).sum())
                worst_inter = min(worst_inter, float(d.min()))
    print(f"{ds}: {total} trajectories; smallest obstacle distance {worst_env:.4f} nu (>= {s_thresh}), "
          f"smallest inter-agent distance {worst_inter if n > 1 else float('nan'):.4f} nu (>= {d_thresh}); violations {bad}")
    sys.exit(0 if not any(bad.values()) else 1)


if __name__ == "__main__":
    main()
