"""A client of the secured profile written from WIRE.md (*Security*) alone, in Python
(Zenoh's binding + cbor2): over mutually authenticated TLS, drone `py-1` is planned
like any drone; with its own certificate it then forges an intent for drone `py-2` and a
plan to it, and neither reaches anyone (a monitor and py-2 itself listen); a client
without a certificate, and one with a certificate of another CA, cannot connect.

    python scripts/secure_client.py tls/127.0.0.1:7447 CREDENTIALS_DIR OTHER_CA_DIR [fleet]

CREDENTIALS_DIR is what `coordinator credentials --agent py-1 --agent py-2` wrote (with
a monitor `monitor`); OTHER_CA_DIR the same for another CA. Exits non-zero with a
message when anything in the contract does not hold.
"""

import json
import sys
import time

import cbor2
import zenoh


def expect(cond, what):
    if not cond:
        sys.exit(f"secure_client: FAILED: {what}")


def config(path, endpoint, drop_certificate=False):
    # The files are json5 with a comment line; their body is plain JSON.
    with open(path) as f:
        body = json.loads("".join(line for line in f if not line.lstrip().startswith("//")))
    if drop_certificate:
        tls = body["transport"]["link"]["tls"]
        del tls["connect_certificate_base64"], tls["connect_private_key_base64"]
    body["connect"] = {"endpoints": [endpoint]}
    return zenoh.Config.from_json5(json.dumps(body))


def cannot_open(conf, what):
    try:
        session = zenoh.open(conf)
    except Exception as e:  # zenoh.ZError; the binding's class names vary between versions
        print(f"refused: {what} ({type(e).__name__})")
        return
    session.close()
    sys.exit(f"secure_client: FAILED: {what} connected")


def wait_for(cond, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not cond():
        expect(time.monotonic() < deadline, f"{what} within {timeout_s} s")
        time.sleep(0.02)


def main():
    endpoint, creds, other = sys.argv[1], sys.argv[2], sys.argv[3]
    fleet = sys.argv[4] if len(sys.argv) > 4 else "default"
    root = f"ntm/v1/{fleet}"
    start, goal = [-0.9, -0.9, 0.9], [0.9, 0.9, 0.9]  # above the roofs: free

    def intent(agent, seq, goal):
        return cbor2.dumps({"v": 1, "agent": agent, "seq": seq, "time_base_s": 0.0, "start": start,
                            "goal": goal, "grounded": True, "trajectory": [[0.0] + start, [1.0] + start]})

    cannot_open(config(f"{creds}/monitors/monitor.json5", endpoint, drop_certificate=True), "no certificate")
    cannot_open(config(f"{other}/agents/py-1.json5", endpoint), "another CA's certificate")

    heard = {"py-1 intent": 0, "py-2 intent": 0, "py-2 plan at the monitor": 0, "py-2 plan at py-2": 0}

    def counter(name):
        def on_sample(_sample):
            heard[name] += 1
        return on_sample

    with zenoh.open(config(f"{creds}/monitors/monitor.json5", endpoint)) as monitor, \
            zenoh.open(config(f"{creds}/agents/py-1.json5", endpoint)) as drone, \
            zenoh.open(config(f"{creds}/agents/py-2.json5", endpoint)) as victim:
        alive = monitor.liveliness().declare_subscriber(f"{root}/alive/coordinator", history=True)
        wait_for(lambda: alive.try_recv() is not None, 60, "the coordinator's liveliness token")
        subs = [
            monitor.declare_subscriber(f"{root}/agent/py-1/intent", counter("py-1 intent")),
            monitor.declare_subscriber(f"{root}/agent/py-2/intent", counter("py-2 intent")),
            monitor.declare_subscriber(f"{root}/agent/py-2/plan", counter("py-2 plan at the monitor")),
            victim.declare_subscriber(f"{root}/agent/py-2/plan", counter("py-2 plan at py-2")),
        ]

        # py-1 is planned as any drone is.
        token = drone.liveliness().declare_token(f"{root}/alive/agent/py-1")
        plans = drone.declare_subscriber(f"{root}/agent/py-1/plan")
        drone.put(f"{root}/agent/py-1/intent", intent("py-1", 1, goal))
        deadline = time.monotonic() + 30
        sample = None
        while sample is None:
            expect(time.monotonic() < deadline, "a plan for py-1 within 30 s")
            sample = plans.try_recv()
            time.sleep(0.01)
        plan = cbor2.loads(sample.payload.to_bytes())
        expect(plan["agent"] == "py-1" and plan["action"] == "follow" and plan["valid"], f"a valid plan: {plan}")
        print(f"plan over mTLS: {plan['action']}, {len(plan['trajectory'])} rows")

        # With its own certificate, py-1 forges for py-2, and speaks as itself in between.
        forged_plan = dict(plan, agent="py-2", term=2**62, coordinator="forger")
        for seq in range(2, 22):
            drone.put(f"{root}/agent/py-2/intent", intent("py-2", 2**64 - 1, [0.9, -0.9, 0.9]))
            drone.put(f"{root}/agent/py-2/plan", cbor2.dumps(forged_plan))
            drone.put(f"{root}/agent/py-1/intent", intent("py-1", seq, goal))
            time.sleep(0.05)
        wait_for(lambda: heard["py-1 intent"] >= 20, 10, "the monitor hearing py-1's own intents")
        time.sleep(0.5)
        print("heard:", heard)
        for name in ("py-2 intent", "py-2 plan at the monitor", "py-2 plan at py-2"):
            expect(heard[name] == 0, f"a forgery got through: {name} {heard[name]}")
        token.undeclare()
        del subs
    print("secure_client: ok")


if __name__ == "__main__":
    main()
