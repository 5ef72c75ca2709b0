"""A client written from WIRE.md alone (Zenoh's Python binding + cbor2): it declares its
liveliness token, publishes an intent, receives a plan, sends garbage, reads the
rejections, and checks that the coordinator still plans afterwards. With a site frame
given (metres per nu, and the coordinator's --geo-origin), a second drone speaks metres
and WGS84 (*Frames and units*), its conversions made by pymap3d, not by ntm.

    python scripts/wire_client.py tcp/127.0.0.1:7447 [fleet [METRES_PER_NU LAT,LON,ALT]]

Exits non-zero with a message when anything in the contract does not hold.
"""

import math
import sys
import time

import cbor2
import zenoh


def expect(cond, what):
    if not cond:
        sys.exit(f"wire_client: FAILED: {what}")


def recv(sub, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sample = sub.try_recv()
        if sample is not None:
            return cbor2.loads(sample.payload.to_bytes())
        time.sleep(0.01)
    sys.exit(f"wire_client: FAILED: no {what} within {timeout_s} s")


def main():
    endpoint = sys.argv[1]
    fleet = sys.argv[2] if len(sys.argv) > 2 else "default"
    root = f"ntm/v1/{fleet}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as s:
        # WIRE.md: intents go out once the coordinator's token is up (it has not seen
        # anything published before it started).
        alive = s.liveliness().declare_subscriber(f"{root}/alive/coordinator", history=True)
        deadline = time.monotonic() + 60
        while alive.try_recv() is None:
            expect(time.monotonic() < deadline, "the coordinator's liveliness token within 60 s")
            time.sleep(0.05)
        rejections = s.declare_subscriber(f"{root}/coordinator/rejection")
        agent = "py-1"
        token = s.liveliness().declare_token(f"{root}/alive/agent/{agent}")
        plans = s.declare_subscriber(f"{root}/agent/{agent}/plan")
        start, goal = [-0.9, -0.9, 0.9], [0.9, 0.9, 0.9]  # above the roofs: free
        s.put(f"{root}/agent/{agent}/intent", cbor2.dumps({
            "v": 1, "agent": agent, "seq": 1, "time_base_s": 0.0,
            "start": start, "goal": goal, "grounded": True,
            "trajectory": [[0.0] + start, [1.0] + start],
        }))
        plan = recv(plans, 30, "plan")
        expect(plan["v"] == 1 and plan["agent"] == agent, f"a plan for {agent}: {plan}")
        expect(plan["action"] == "follow" and plan["valid"] is True, f"a valid follow plan: {plan['action']}")
        last = plan["trajectory"][-1]
        expect(all(abs(a - b) < 1e-4 for a, b in zip(last[1:], goal)), "the plan ends at the goal")
        print(f"plan: {plan['action']}, {len(plan['trajectory'])} rows, from t = {plan['time_base_s']:.2f} s")

        garbage = [
            ("junk", b"\xff\x00 not cbor", "malformed"),
            ("old", cbor2.dumps({"v": 7, "agent": "old"}), "unsupported_version"),
            ("nan", cbor2.dumps({"v": 1, "agent": "nan", "seq": 1, "time_base_s": 0.0, "start": start,
                                 "goal": goal, "trajectory": [[0.0] + start, [1.0, math.nan, 0.0, 0.5]]}), "non_finite"),
            ("far", cbor2.dumps({"v": 1, "agent": "far", "seq": 1, "time_base_s": 0.0, "start": start,
                                 "goal": [9.0, 9.0, 9.0], "trajectory": [[0.0] + start, [1.0] + start]}), "out_of_bounds"),
            ("short", cbor2.dumps({"v": 1, "agent": "short", "seq": 1, "time_base_s": 0.0, "start": start,
                                   "goal": goal, "trajectory": [[0.0] + start]}), "wrong_length"),
        ]
        for agent_id, payload, _ in garbage:
            s.put(f"{root}/agent/{agent_id}/intent", payload)
        wanted = {(f"{root}/agent/{a}/intent", r) for a, _, r in garbage}
        # A state must name the agent of its key.
        s.put(f"{root}/agent/{agent}/state", cbor2.dumps({
            "v": 1, "agent": "py-other", "seq": 1, "t_s": 0.0, "position": start,
            "velocity_nu_per_s": [0.0, 0.0, 0.0], "mode": "waiting"}))
        wanted.add((f"{root}/agent/{agent}/state", "inconsistent"))
        # An intent whose liveliness token never comes is dropped after 5 s, and told.
        s.put(f"{root}/agent/py-ghost/intent", cbor2.dumps({
            "v": 1, "agent": "py-ghost", "seq": 1, "time_base_s": 0.0, "start": [-0.9, 0.9, 0.9],
            "goal": goal, "grounded": True, "trajectory": [[0.0, -0.9, 0.9, 0.9], [1.0, -0.9, 0.9, 0.9]]}))
        wanted.add((f"{root}/agent/py-ghost/intent", "no_token"))
        while wanted:
            r = recv(rejections, 30, "rejection")
            expect((r["key"], r["reason"]) in wanted, f"an expected rejection, got {r}")
            wanted.discard((r["key"], r["reason"]))
            print(f"rejected: {r['key']} ({r['reason']}): {r['detail']}")

        # Still up: the plan service answers.
        replies = s.get(f"{root}/coordinator/plan_service", payload=cbor2.dumps({
            "v": 1, "starts": [[-0.9, 0.9, 0.9]], "goals": [[0.9, -0.9, 0.9]]}), timeout=30.0)
        reply = next(iter(replies))
        expect(reply.ok is not None, "an ok reply from the plan service")
        answer = cbor2.loads(reply.ok.payload.to_bytes())
        expect(answer["valid"] == [True], f"a valid one-shot plan: {answer['valid']}")
        print(f"plan service: {answer['planner']}, {len(answer['trajectories'][0])} rows, {answer['latency_ms']:.1f} ms")
        token.undeclare()
        if len(sys.argv) > 4:
            site_frame_client(s, root, float(sys.argv[3]), [float(x) for x in sys.argv[4].split(",")])
    print("wire_client: ok")


def site_frame_client(s, root, metres_per_nu, geo_origin):
    """A drone in metres east-north-up and WGS84, on a built-in scene (site origin = the
    scene frame's)."""
    import pymap3d

    lat0, lon0, alt0 = geo_origin
    agent = "py-si"
    # Declared first: by the time the refused intents go out (after two answers from the
    # coordinator), the router has it.
    rejections = s.declare_subscriber(f"{root}/coordinator/rejection")
    token = s.liveliness().declare_token(f"{root}/alive/agent/{agent}")
    plans = s.declare_subscriber(f"{root}/agent/{agent}/plan")
    start_m = [-0.9 * metres_per_nu, 0.6 * metres_per_nu, 0.9 * metres_per_nu]
    goal_m = [0.9 * metres_per_nu, -0.6 * metres_per_nu, 0.9 * metres_per_nu]
    start_wgs84 = list(pymap3d.enu2geodetic(*start_m, lat0, lon0, alt0))
    s.put(f"{root}/agent/{agent}/intent", cbor2.dumps({
        "v": 1, "agent": agent, "seq": 1, "time_base_s": 0.0,
        "start_wgs84": start_wgs84, "goal_m": goal_m, "grounded": True,
        "trajectory_m": [[0.0] + start_m, [1.0] + start_m],
    }))
    plan = recv(plans, 30, "plan for the drone in metres")
    while plan["action"] != "follow":
        plan = recv(plans, 30, "follow plan for the drone in metres")
    rows_nu, rows_m = plan["trajectory"], plan["trajectory_m"]
    expect(len(rows_nu) == len(rows_m), "trajectory_m has a row for each row of trajectory")
    for nu, m in zip(rows_nu, rows_m):
        expect(abs(nu[0] - m[0]) < 1e-6, f"same times: {nu} vs {m}")
        expect(all(abs(a * metres_per_nu - b) < 1e-3 * (1 + abs(b)) for a, b in zip(nu[1:], m[1:])),
               f"trajectory_m = trajectory x {metres_per_nu} m: {nu} vs {m}")
    first, last = rows_m[0], rows_m[-1]
    expect(all(abs(a - b) < 0.01 for a, b in zip(first[1:], start_m)), f"starts at the WGS84 start: {first}")
    expect(all(abs(a - b) < 0.01 for a, b in zip(last[1:], goal_m)), f"ends at the goal in metres: {last}")
    lat, lon, alt = pymap3d.enu2geodetic(*last[1:], lat0, lon0, alt0)
    print(f"plan in metres: {len(rows_m)} rows, ends at {last[1:]} m = ({lat:.7f}, {lon:.7f}, {alt:.2f} m)")

    # The plan service asked in WGS84 answers in metres only.
    goal_wgs84 = list(pymap3d.enu2geodetic(*goal_m, lat0, lon0, alt0))
    replies = s.get(f"{root}/coordinator/plan_service", payload=cbor2.dumps({
        "v": 1, "starts_wgs84": [start_wgs84], "goals_wgs84": [goal_wgs84]}), timeout=30.0)
    reply = next(iter(replies))
    expect(reply.ok is not None, "an ok reply to a request in WGS84")
    answer = cbor2.loads(reply.ok.payload.to_bytes())
    expect("trajectories_m" in answer and "trajectories" not in answer, f"a reply in metres: {list(answer)}")
    end = answer["trajectories_m"][0][-1]
    expect(all(abs(a - b) < 0.01 for a, b in zip(end[1:], goal_m)), f"the reply ends at the goal: {end}")
    print(f"plan service in WGS84: {answer['valid']}, ends at {end[1:]} m")

    # Two forms that disagree, and WGS84 out of range, are refused with their reasons.
    bad = {
        "py-twins": ({"start": [-0.9, 0.6, 0.9], "start_m": [start_m[0] + 5.0] + start_m[1:]}, "inconsistent"),
        "py-pole": ({"start_wgs84": [95.0, lon0, alt0]}, "out_of_bounds"),
    }
    for a, (start, _) in bad.items():
        s.put(f"{root}/agent/{a}/intent", cbor2.dumps({
            "v": 1, "agent": a, "seq": 1, "time_base_s": 0.0, "goal_m": goal_m, "grounded": True,
            "trajectory_m": [[0.0] + start_m, [1.0] + start_m], **start}))
    wanted = {(f"{root}/agent/{a}/intent", r) for a, (_, r) in bad.items()}
    while wanted:
        r = recv(rejections, 30, "rejection of a site-frame intent")
        if (r["key"], r["reason"]) in wanted:
            wanted.discard((r["key"], r["reason"]))
            print(f"rejected: {r['key']} ({r['reason']}): {r['detail']}")
    token.undeclare()


if __name__ == "__main__":
    main()
