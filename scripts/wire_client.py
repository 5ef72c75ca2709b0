"""A client written from WIRE.md alone (Zenoh's Python binding + cbor2): it declares its
liveliness token, publishes an intent, receives a plan, sends garbage, reads the
rejections, and checks that the coordinator still plans afterwards.

    python scripts/wire_client.py tcp/127.0.0.1:7447 [fleet]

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
    print("wire_client: ok")


if __name__ == "__main__":
    main()
