"""The coordinator's memory under a flood of bad payloads, in its own process.

    coordinator --env building_forest --mode router --listen tcp/127.0.0.1:7447 \
        --no-multicast-scouting &
    python3 scripts/fuzz_rss.py tcp/127.0.0.1:7447 $! 100000

Publishes three floods of N random byte strings (seeded) on an agent's intent and state
keys and prints the coordinator's resident memory (VmRSS, KiB) before and 8 s after each:
memory that keeps growing flood after flood is a leak; memory that comes back is queues
and allocator slack. Needs Zenoh's Python binding (eclipse-zenoh).
"""
import sys, time, zenoh, random
ep, pid, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
def rss():
    for l in open(f"/proc/{pid}/status"):
        if l.startswith("VmRSS:"): return int(l.split()[1])
conf = zenoh.Config()
conf.insert_json5("mode", '"client"'); conf.insert_json5("connect/endpoints", f'["{ep}"]')
conf.insert_json5("scouting/multicast/enabled", "false")
rnd = random.Random(1)
with zenoh.open(conf) as s:
    pubi = s.declare_publisher("ntm/v1/default/agent/fz/intent")
    pubs = s.declare_publisher("ntm/v1/default/agent/fz/state")
    time.sleep(1); r0 = rss(); print("rss before", r0)
    for rnd_ in range(3):
        for k in range(n):
            b = bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 40)))
            (pubi if k % 2 else pubs).put(b)
        time.sleep(8); print("after flood", rnd_ + 1, rss(), flush=True)
