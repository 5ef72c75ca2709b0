#!/usr/bin/env bash
# Faults across containers (docker-compose.yml, image ntm:local from scripts/docker-image.sh):
# the fleet comes up with two coordinators; mid-mission the active coordinator is killed
# with SIGKILL (`docker kill`), then the coordinator that took over is frozen for 2 s
# (`docker pause`); in between, the swarm's container is cut off the network for 2 s
# (`docker network disconnect`, every drone's link at once; PARTITION=0 leaves it out).
# Exit status: the swarm's (0 = every drone arrived, no collision). Fault times are wall
# seconds after the swarm starts. FAULT_LOG=FILE keeps every container's log.
set -euo pipefail
cd "$(dirname "$0")/.."
export COMPOSE_PROJECT_NAME=${COMPOSE_PROJECT_NAME:-ntmfaults}
# SECURE=1: the same over the secured profile (docker-compose.secure.yml; credentials
# written afresh into ./secure first).
files=(-f docker-compose.yml)
[ "${SECURE:-0}" = 1 ] && files+=(-f docker-compose.secure.yml)
compose() { docker-compose "${files[@]}" "$@"; }
cleanup() { compose logs --no-color > "${FAULT_LOG:-/dev/null}" 2>&1 || true; compose down -v --remove-orphans >/dev/null 2>&1 || true; }
trap cleanup EXIT
mkdir -p out
if [ "${SECURE:-0}" = 1 ]; then
    rm -rf secure
    compose run --rm credentials >/dev/null 2>&1 || { compose run --rm credentials; exit 1; }
fi

compose up -d router coordinator-a coordinator-b monitor >/dev/null 2>&1
# Readiness: a coordinator says it is active (the first up; the lower rank if both come
# up at once). The other is the standby.
active=""
for _ in $(seq 300); do
    for c in coordinator-a coordinator-b; do
        compose logs "$c" 2>/dev/null | grep -q " active " && active=$c
    done
    [ -n "$active" ] && break
    sleep 0.2
done
[ -n "$active" ] || { compose logs; exit 1; }
standby=coordinator-b; [ "$active" = coordinator-b ] && standby=coordinator-a

compose up -d swarm >/dev/null 2>&1
swarm=$(compose ps -q swarm)
network=$(docker inspect -f '{{range $k, $v := .NetworkSettings.Networks}}{{$k}}{{end}}' "$swarm")
sleep 1.5
echo "kill -9 $active (active)"
docker kill --signal KILL "$(compose ps -q "$active")" >/dev/null
sleep 1
if [ "${PARTITION:-1}" != 0 ]; then
echo "disconnect the swarm for 2 s"
docker network disconnect "$network" "$swarm"
sleep 2
docker network connect --alias swarm "$network" "$swarm"
fi
sleep 1
echo "pause $standby (active since the kill) for 2 s"
docker pause "$(compose ps -q "$standby")" >/dev/null
sleep 2
docker unpause "$(compose ps -q "$standby")" >/dev/null
status=$(docker wait "$swarm")
compose logs swarm | sed 's/^[^|]*| //' | grep -E "arrivals|collisions|plans|mission|intent"
compose logs "$standby" | grep -E " active | standing by" | sed 's/^[^|]*| //' || true
echo "swarm exit status $status"
exit "$status"
