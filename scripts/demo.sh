#!/usr/bin/env bash
# The whole system on one machine: a coordinator (the bundled Building Forest model) and
# a 64-drone swarm, each drone its own Zenoh session, over loopback TCP. It ends by
# itself: the swarm prints its report (arrivals, collisions by the simulator's own
# continuous check, round latency percentiles) and writes $OUT/report.json and
# $OUT/flown.png. Exit status: 0 when every drone arrived without a collision.
#
#   scripts/demo.sh                 # OUT=demo-out PORT=7447 AGENTS=64 SPEEDUP=10 SEED=1
#                                   # RETARGETS=AGENTS/8 (drones sent back to their
#                                   # start in flight: the report's replan latency)
#   SECURE=1 scripts/demo.sh        # the same over the secured profile (WIRE.md, *Security*):
#                                   # credentials in $OUT/credentials, mTLS, per-drone rules
#   REGIONS=3 scripts/demo.sh       # the sky split among 3 coordinators (WIRE.md, *Regions*):
#                                   # region 0's is the router, the others connect to it
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-demo-out}
PORT=${PORT:-7447}
AGENTS=${AGENTS:-64}
SPEEDUP=${SPEEDUP:-10}
SEED=${SEED:-1}
RETARGETS=${RETARGETS:-$((AGENTS / 8))}
ENV=${ENV_NAME:-building_forest}
REGIONS=${REGIONS:-1}
if [ "$REGIONS" -gt 1 ] && [ "${SECURE:-0}" = 1 ]; then
    echo "demo.sh: REGIONS > 1 runs on the plain profile only" >&2
    exit 2
fi
REGION_FLAGS=()
[ "$REGIONS" -gt 1 ] && REGION_FLAGS=(--regions "$REGIONS" --region 0 --id region-0)

# Every target of the workspace, so that the README's test command (release profile, the
# same features) finds everything built and compiles nothing more.
cargo build --release --locked --workspace --all-targets
BIN=${CARGO_TARGET_DIR:-target}/release
mkdir -p "$OUT"

# The coordinator is the router. Secured: it runs with the router's config (TLS only,
# access control) and each drone's session with the drone's own certificate.
if [ "${SECURE:-0}" = 1 ]; then
    CREDENTIALS="$OUT/credentials"
    "$BIN/coordinator" credentials --out "$CREDENTIALS" --agents "$AGENTS" --id-prefix drone- \
        --router-endpoint "tls/127.0.0.1:$PORT"
    ENDPOINT="tls/127.0.0.1:$PORT"
    COORDINATOR_ZENOH=(--zenoh-config "$CREDENTIALS/router.json5" --listen "$ENDPOINT")
    SWARM_ZENOH=(--agent-configs "$CREDENTIALS/agents" --connect "$ENDPOINT")
else
    ENDPOINT="tcp/127.0.0.1:$PORT"
    COORDINATOR_ZENOH=(--mode router --listen "$ENDPOINT" --no-multicast-scouting)
    # Zenoh's router admits 1,000 sessions by default: room for every drone, and the other
    # coordinators and a monitor beside them.
    if [ "$AGENTS" -ge 960 ]; then
        echo "{ transport: { unicast: { max_sessions: $((AGENTS + 64)) } } }" > "$OUT/router.json5"
        COORDINATOR_ZENOH+=(--zenoh-config "$OUT/router.json5")
    fi
    SWARM_ZENOH=(--connect "$ENDPOINT" --no-multicast-scouting)
fi

"$BIN/coordinator" --env "$ENV" "${REGION_FLAGS[@]}" "${COORDINATOR_ZENOH[@]}" > "$OUT/coordinator.log" 2>&1 &
COORDINATOR=$!
COORDINATORS=("$COORDINATOR")
trap 'kill -INT "${COORDINATORS[@]}" 2>/dev/null || true; wait "${COORDINATORS[@]}" 2>/dev/null || true' EXIT

# Readiness, not a sleep: wait (at most 60 s) until the coordinator's router accepts TCP.
for _ in $(seq 600); do
    if (exec 3<>"/dev/tcp/127.0.0.1/$PORT") 2>/dev/null; then break; fi
    kill -0 $COORDINATOR 2>/dev/null || { cat "$OUT/coordinator.log"; exit 1; }
    sleep 0.1
done
# The other regions' coordinators, clients of the first one's router.
for k in $(seq 1 $((REGIONS - 1))); do
    "$BIN/coordinator" --env "$ENV" --regions "$REGIONS" --region "$k" --id "region-$k" --mode client \
        --connect "$ENDPOINT" --no-multicast-scouting > "$OUT/coordinator-$k.log" 2>&1 &
    COORDINATORS+=($!)
done

"$BIN/agent-sim" --env "$ENV" --agents "$AGENTS" --seed "$SEED" --speedup "$SPEEDUP" --retargets "$RETARGETS" "${SWARM_ZENOH[@]}" \
    --report "$OUT/report.json" --png "$OUT/flown.png" --timeout-s 300
