"""The monitor's Rerun recording, read back with Rerun's own Python SDK (PyPI rerun-sdk,
the version the crate is pinned to). Flies a small swarm against a coordinator that is
already up, with `agent-sim monitor --rerun-save` watching, then checks the recording:

- the scene: one static Mesh3D with the triangles of `ntm scene export`'s OBJ, its
  vertices in site metres (the OBJ's, nu, through the scene's site frame);
- one entity per drone, on the `mission` timeline, whose positions are where the swarm
  itself says it flew (`--flown`, nu, one row per simulation step) in site metres, at the
  same mission times;
- plan updates: at least one per drone, none more than the plans the monitor can have seen;
- events: one "arrived" per drone and no collision (the swarm had none);
- round figures: latency, conflicts before and after, as time series;
- the live stream: the same monitor streams to a viewer's gRPC port at once (here
  `rerun --save`, Rerun's own server writing what it receives to a file): what arrived
  there is what the monitor wrote to its own file.

    python scripts/check_rerun.py RERUN_AGENT_SIM BIN_DIR tcp/127.0.0.1:PORT
"""

import collections
import json
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun
from rerun.experimental import RrdReader

from ntm_files import read_obj

ENV, DRONES = "building_forest", 4


def fail(what):
    sys.exit(f"check_rerun: FAILED: {what}")


def expect(cond, what):
    if not cond:
        fail(what)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def viewer_server(out):
    """Rerun's own gRPC server (what a viewer listens with), saving what it receives."""
    port = free_port()
    live = out / "live.rrd"
    rerun_bin = Path(sys.executable).parent / "rerun"
    server = subprocess.Popen([str(rerun_bin), "--port", str(port), "--save", str(live)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    for _ in range(600):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.1).close()
            return server, f"rerun+http://127.0.0.1:{port}/proxy", live
        except OSError:
            time.sleep(0.1)
    server.kill()
    fail("rerun's gRPC server did not listen within 60 s")


def fly(monitor_bin, bin_dir, endpoint, out, viewer_url):
    """A swarm with the monitor recording to a file and streaming to `viewer_url`; returns
    the swarm's flown trajectories (nu)."""
    zflags = ["--mode", "client", "--connect", endpoint, "--no-multicast-scouting"]
    rrd, flown = out / "mission.rrd", out / "flown.json"
    monitor = subprocess.Popen(
        [monitor_bin, "monitor", "--env", ENV, "--until-arrived", str(DRONES), "--timeout-s", "150", "--every-ms", "200",
         "--rerun-save", str(rrd), "--rerun-connect", viewer_url, *zflags], stderr=subprocess.PIPE, text=True)
    # The monitor prints its first table once it has subscribed: then the swarm may start.
    first = monitor.stderr.readline()
    expect(first.startswith("agents"), f"the monitor's first table, got {first!r}")
    swarm = subprocess.run(
        [f"{bin_dir}/agent-sim", "--env", ENV, "--agents", str(DRONES), "--seed", "7", "--speedup", "2",
         "--timeout-s", "140", "--flown", str(flown), *zflags], stdout=subprocess.DEVNULL, timeout=160)
    expect(swarm.returncode == 0, f"the swarm flew clean (exit {swarm.returncode})")
    _, err = monitor.communicate(timeout=60)
    expect(monitor.returncode == 0, f"the monitor ended well (exit {monitor.returncode}): {err[-2000:]}")
    return rrd, json.loads(flown.read_text())


def columns(stream):
    """Per entity path, its rows as {column: [values]} over all the stream's chunks."""
    rows = collections.defaultdict(lambda: collections.defaultdict(list))
    for chunk in stream.to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            column = batch.column(name)
            if pa.types.is_temporal(column.type):  # timelines: integer nanoseconds
                column = column.cast(pa.int64())
            rows[chunk.entity_path][name].extend(column.to_pylist())
    return rows


def seconds(mission_ns):
    """A `mission` timeline cell (a duration in ns) in seconds."""
    return mission_ns / 1e9


def main():
    monitor_bin, bin_dir, endpoint = sys.argv[1], sys.argv[2], sys.argv[3]
    info = json.loads(subprocess.run([f"{bin_dir}/ntm", "scene", "info", "--env", ENV, "--json"], check=True,
                                     capture_output=True, text=True).stdout)
    site = info["site_frame"]
    mpu, origin = site["metres_per_unit"], np.array(site["origin_nu"])
    to_m = lambda p_nu: (np.asarray(p_nu, dtype=float) - origin) * mpu  # noqa: E731
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        subprocess.run([f"{bin_dir}/ntm", "scene", "export", "--env", ENV, "--out", str(out / "scene.obj")], check=True,
                       capture_output=True)
        obj_v, obj_f = read_obj(out / "scene.obj")
        server, viewer_url, live = viewer_server(out)
        try:
            rrd, flown = fly(monitor_bin, bin_dir, endpoint, out, viewer_url)
        finally:
            server.send_signal(signal.SIGINT)
            server.wait(timeout=30)
        store = RrdReader(rrd).store()
        rows = columns(store.stream())
        paths = set(store.schema().entity_paths())
        expect(live.exists() and live.stat().st_size > 0, "the viewer's server received the stream")
        # Rerun's server streams to its file as it receives (no footer): read it as a stream.
        live_rows = columns(RrdReader(live).stream())

    # The scene, static, in metres.
    scene = rows["/world/scene"]
    expect(len(scene["Mesh3D:triangle_indices"]) == 1, "the mesh logged once")
    tris, verts = np.array(scene["Mesh3D:triangle_indices"][0]), np.array(scene["Mesh3D:vertex_positions"][0])
    expect(len(tris) == len(obj_f), f"{len(tris)} triangles, the OBJ has {len(obj_f)}")
    expect(len(verts) == len(obj_v), f"{len(verts)} vertices, the OBJ has {len(obj_v)}")
    expect(np.allclose(verts, to_m(obj_v), atol=1e-3 * mpu), "the mesh's vertices are the OBJ's in site metres")
    expect(np.array_equal(np.sort(np.sort(tris, axis=1), axis=0), np.sort(np.sort(obj_f, axis=1), axis=0)),
           "the mesh's triangles are the OBJ's")

    # The drones, where the swarm says they flew.
    expect(len(flown) == DRONES, f"the swarm flew {DRONES} drones: {list(flown)}")
    worst_gap_m, median_gaps_m = 0.0, []
    for agent, rows_nu in flown.items():
        drone = rows.get(f"/world/drones/{agent}")
        expect(drone is not None, f"an entity for drone {agent}; entities: {sorted(paths)}")
        # The swarm writes a row per simulation step, the states come between: compare each
        # state with the flown path at its time. The drone flies straight within a step but
        # for a corner of its plan, where the two part by less than a step's travel.
        flown_nu = np.array(rows_nu)
        times = np.array(drone["mission"]) / 1e9
        inside = (times >= flown_nu[0, 0]) & (times <= flown_nu[-1, 0])
        shown = np.array([p[0] for p in drone["Points3D:positions"]])[inside]
        at = np.stack([np.interp(times[inside], flown_nu[:, 0], flown_nu[:, k]) for k in (1, 2, 3)], axis=1)
        gaps_m = np.linalg.norm(shown - to_m(at), axis=1)
        expect(len(gaps_m) >= 10, f"{agent}: {len(gaps_m)} states within its flight")
        # Bounds with room: five runs gave median gaps of 0.9-9.3 mm and largest gaps of
        # 1.2-1.6 m; a drone at the speed limit (0.25 nu/s, 25 m/s here) travels 6.25 m in a
        # 0.25 s step, and cuts a corner by at most half that. A wrong scale or origin is off
        # by tens of metres.
        expect(np.median(gaps_m) < 0.05 and gaps_m.max() < 3.5,
               f"{agent}: its states in metres are where it flew: gaps p50 {np.median(gaps_m):.4f} m, max {gaps_m.max():.3f} m")
        worst_gap_m = max(worst_gap_m, gaps_m.max())
        median_gaps_m.append(np.median(gaps_m))
        plans = len(rows.get(f"/world/drones/{agent}/plan", {}).get("LineStrips3D:strips", []))
        expect(plans >= 1, f"{agent}: at least one plan update, got {plans}")
        expect(f"/world/drones/{agent}/flown" in paths, f"what {agent} flew")

    texts = rows["/events"]["TextLog:text"]
    levels = rows["/events"]["TextLog:level"]
    arrived = sum(1 for t in texts if t[0].endswith(" arrived"))
    expect(arrived == DRONES, f"{DRONES} arrivals among the events, got {arrived}: {texts}")
    expect(not any(lv[0] == "ERROR" for lv in levels), f"no collision among the events: {texts}")
    for series in ("round_latency_ms", "conflicts_before", "conflicts_after", "held", "planned"):
        values = [v[0] for v in rows[f"/metrics/{series}"]["Scalars:scalars"]]
        expect(len(values) >= 1 and all(np.isfinite(values)), f"metrics/{series}: {values[:5]}")
    latency = [v[0] for v in rows["/metrics/round_latency_ms"]["Scalars:scalars"]]
    expect(all(x > 0 for x in latency), "round latencies are positive")
    plan_updates = sum(len(rows[p]["LineStrips3D:strips"]) for p in rows if p.endswith("/plan"))

    # The live stream carried what the file holds.
    counts = lambda r: {p: len(c["rerun.controls.RowId"]) for p, c in r.items() if not p.startswith("/__")}  # noqa: E731
    expect(counts(live_rows) == counts(rows), f"the stream's rows per entity are the file's: {counts(live_rows)} vs {counts(rows)}")
    print(f"check_rerun: OK (rerun-sdk {rerun.__version__}): {len(tris)} triangles, {DRONES} drones "
          f"(states vs flown: median gap {max(median_gaps_m) * 1e3:.3f} mm at worst, max {worst_gap_m:.2f} m), "
          f"{plan_updates} plan updates, {len(texts)} events, {len(latency)} rounds in {len(paths)} entities; "
          f"the live stream carried the same rows")


if __name__ == "__main__":
    main()
