#!/usr/bin/env bash
# Faults across containers (docker-compose.yml, image ntm:local from scripts/docker-image.sh):
# the fleet comes up with two coordinators; mid-mission the active coordinator is killed
# with SIGKILL (`docker kill`), then the coordinator that took over is frozen for 2 s
# (`docker pause`). With PARTITION=1 the swarm's container is also cut off the network for
# 2 s (`docker network disconnect`, every drone's link at once) — a run that, measured
# once here, did not recover within the swarm's 300 s timeout (open: see the README).
# Exit status: the swarm's (0 = every drone arrived, no collision). Fault times are wall
# seconds after the swarm starts. FAULT_LOG=FILE keeps every container's log.
set -euo pipefail
cd "$(dirname "$0")/.."
export COMPOSE_PROJECT_NAME=${COMPOSE_PROJECT_NAME:-ntmfaults}
compose() { docker-compose -f docker-compose.yml "$@"; }
cleanup() { compose logs > "${FAULT_LOG:-/dev/null}" 2>&1 || true; compose down -v --remove-orphans >/dev/null 2>&1 || true; }
trap cleanup EXIT
mkdir -p out

compose up -d router coordinator-a coordinator-b monitor >/dev/null 2>&1
# Readiness: the rank-0 coordinator says it is active.
for _ in $(seq 300); do
    compose logs coordinator-a 2>/dev/null | grep -q " active " && break
    sleep 0.2
done
compose logs coordinator-a | grep -q " active " || { compose logs; exit 1; }

compose up -d swarm >/dev/null 2>&1
swarm=$(compose ps -q swarm)
network=$(docker inspect -f '{{range $k, $v := .NetworkSettings.Networks}}{{$k}}{{end}}' "$swarm")
sleep 1.5
echo "kill -9 coordinator-a"
docker kill --signal KILL "$(compose ps -q coordinator-a)" >/dev/null
sleep 1
if [ -n "${PARTITION:-}" ]; then
echo "disconnect the swarm for 2 s"
docker network disconnect "$network" "$swarm"
sleep 2
docker network connect --alias swarm "$network" "$swarm"
fi
sleep 1
echo "pause coordinator-b for 2 s"
docker pause "$(compose ps -q coordinator-b)" >/dev/null
sleep 2
docker unpause "$(compose ps -q coordinator-b)" >/dev/null
status=$(docker wait "$swarm")
compose logs swarm | sed 's/^[^|]*| //' | grep -E "arrivals|collisions|plans|mission|intent"
compose logs coordinator-b | grep -E " active | standing by" | sed 's/^[^|]*| //' || true
echo "swarm exit status $status"
exit "$status"
