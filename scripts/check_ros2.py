"""The ROS 2 bridge from the outside, as a ROS 2 node on rmw_zenoh would see it, with an
independent CDR implementation (PyPI rosbags, its ROS 2 Jazzy type store) and Zenoh's
Python binding. Starts `agent-sim ros-bridge` and a small swarm against a coordinator
that is already up, then checks:

- the graph tokens (`@ros2_lv/...`): the bridge's node, a publisher per drone's plan and
  for the fleet's markers, a subscription per drone's goal_pose, with rosbags' type
  hashes and the QoS rmw_zenoh writes;
- a plan as nav_msgs/msg/Path and the fleet as visualization_msgs/msg/MarkerArray: their
  attachments (sequence number, time, gid) and their CDR bytes (rosbags deserializes them,
  and serializes what it read back to the very same bytes);
- a goal sent as geometry_msgs/msg/PoseStamped (rosbags' bytes) redirects its drone: the
  drone's next path ends there.

    python scripts/check_ros2.py BIN_DIR tcp/127.0.0.1:PORT METRES_PER_NU
"""

import struct
import subprocess
import sys
import time

import zenoh
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
PATH, MARKERS, POSE = "nav_msgs/msg/Path", "visualization_msgs/msg/MarkerArray", "geometry_msgs/msg/PoseStamped"


def fail(what):
    sys.exit(f"check_ros2: FAILED: {what}")


def expect(cond, what):
    if not cond:
        fail(what)


def dds(t):
    pkg, _, name = t.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def key(topic, t):
    return f"0/{topic.lstrip('/')}/{dds(t)}/{TS.hash_rihs01(t)}"


def wait_for(what, timeout_s, poll):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = poll()
        if got is not None:
            return got
        time.sleep(0.05)
    fail(f"no {what} within {timeout_s} s")


def check_sample(sample, t, now_ns):
    """The attachment and the CDR bytes of one sample; returns the message."""
    att = sample.attachment
    expect(att is not None, f"an attachment on {sample.key_expr}")
    a = att.to_bytes()
    expect(len(a) == 33, f"a 33-byte attachment (seq, time, gid), got {len(a)}")
    seq, stamp_ns, gid_len = struct.unpack_from("<qqB", a)
    expect(seq >= 1 and gid_len == 16, f"seq {seq} >= 1 and a 16-byte gid ({gid_len})")
    expect(abs(stamp_ns - now_ns) < 60e9, f"the attachment's time is now: {stamp_ns} vs {now_ns}")
    payload = sample.payload.to_bytes()
    msg = TS.deserialize_cdr(payload, t)
    expect(TS.serialize_cdr(msg, t) == payload, f"rosbags writes the same bytes for the {t} it read")
    return msg


def main():
    bin_dir, endpoint, mpu = sys.argv[1], sys.argv[2], float(sys.argv[3])
    zflags = ["--mode", "client", "--connect", endpoint, "--no-multicast-scouting"]
    bridge = subprocess.Popen([f"{bin_dir}/agent-sim", "ros-bridge", "--env", "building_forest", "--timeout-s", "150",
                               *zflags])
    swarm = subprocess.Popen([f"{bin_dir}/agent-sim", "--env", "building_forest", "--agents", "3", "--seed", "4",
                              "--speedup", "1", "--timeout-s", "140", *zflags], stdout=subprocess.DEVNULL)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    try:
        with zenoh.open(conf) as s:
            paths = s.declare_subscriber(key("/ntm/*/plan", PATH))
            markers = s.declare_subscriber(key("/ntm/fleet", MARKERS))

            # A path per drone; its attachment and bytes.
            path_sample = wait_for("nav_msgs/Path", 60, paths.try_recv)
            path = check_sample(path_sample, PATH, time.time_ns())
            drone = str(path_sample.key_expr).split("/")[2]
            expect(path.header.frame_id == "map" and len(path.poses) >= 2, f"a path in map: {path.header}")
            stamps = [p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec for p in path.poses]
            expect(all(b > a for a, b in zip(stamps, stamps[1:])), "poses stamped in increasing mission time")
            for p in path.poses:
                q = p.pose.position
                expect(abs(q.x) <= mpu and abs(q.y) <= mpu and 0 <= q.z <= mpu,
                       f"poses in metres in the flyable volume: {q}")
            print(f"path of {drone}: {len(path.poses)} poses, t {stamps[0]:.2f} .. {stamps[-1]:.2f} s, "
                  f"{len(path_sample.payload.to_bytes())} bytes")

            # The fleet's markers.
            fleet = check_sample(wait_for("MarkerArray", 30, markers.try_recv), MARKERS, time.time_ns())
            kinds = sorted({m.type for m in fleet.markers})
            expect(len(fleet.markers) >= 3 and 2 in kinds and 4 in kinds, f"spheres and line strips: {kinds}")
            print(f"fleet markers: {len(fleet.markers)} (types {kinds})")

            # The graph: node, publishers, subscriptions, as rmw_zenoh's tokens.
            tokens = [str(r.ok.key_expr) for r in s.liveliness().get("@ros2_lv/0/**", timeout=10.0) if r.ok]
            node = [t for t in tokens if t.split("/")[5:6] == ["NN"] and t.endswith("/ntm_bridge")]
            expect(len(node) == 1, f"one node token of ntm_bridge: {tokens}")
            zid = node[0].split("/")[2]
            qos = "::,10:,:,:,,"
            for kind, topic, t in [("MP", f"%ntm%{drone}%plan", PATH), ("MP", "%ntm%fleet", MARKERS),
                                   ("MS", f"%ntm%{drone}%goal_pose", POSE)]:
                want = f"/{kind}/%/%/ntm_bridge/{topic}/{dds(t)}/{TS.hash_rihs01(t)}/{qos}"
                found = [x for x in tokens if x.startswith(f"@ros2_lv/0/{zid}/0/") and x.endswith(want)]
                expect(len(found) == 1, f"the token ...{want}: {tokens}")
            print(f"graph: {len(tokens)} tokens, node ntm_bridge on {zid}")

            # A goal from ROS: the drone's next path ends there.
            goal_m = (0.8 * mpu, 0.8 * mpu, 0.85 * mpu)  # above the roofs: free
            Header, Time = TS.types["std_msgs/msg/Header"], TS.types["builtin_interfaces/msg/Time"]
            Pose, Point, Quat = (TS.types[n] for n in
                                 ["geometry_msgs/msg/Pose", "geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion"])
            msg = TS.types[POSE](header=Header(stamp=Time(sec=0, nanosec=0), frame_id="map"),
                                 pose=Pose(position=Point(x=goal_m[0], y=goal_m[1], z=goal_m[2]),
                                           orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)))
            goal_key = key(f"/ntm/{drone}/goal_pose", POSE)
            attachment = struct.pack("<qqB", 1, time.time_ns(), 16) + b"\x01" * 16
            s.put(goal_key, bytes(TS.serialize_cdr(msg, POSE)), attachment=attachment)
            own = s.declare_subscriber(key(f"/ntm/{drone}/plan", PATH))

            def redirected():
                sample = own.try_recv()
                if sample is None:
                    return None
                end = TS.deserialize_cdr(sample.payload.to_bytes(), PATH).poses[-1].pose.position
                done = all(abs(a - b) < 0.01 * mpu for a, b in zip((end.x, end.y, end.z), goal_m))
                return end if done else None

            end = wait_for(f"a path of {drone} to the ROS goal {goal_m}", 60, redirected)
            print(f"goal from ROS: {drone} now flies to ({end.x:.2f}, {end.y:.2f}, {end.z:.2f}) m")
    finally:
        for p in (swarm, bridge):
            p.terminate()
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    print("check_ros2: ok")


if __name__ == "__main__":
    main()
