# The secured profile (WIRE.md, *Security*) over docker-compose.yml: every session dials
# the router over mutually authenticated TLS with its own certificate (each drone's
# common name is its agent id), and the router lets each identity send and receive only
# what its role may. The credentials are written once into ./secure, then the fleet
# comes up as in the plain file:
#
#   C="-f docker-compose.yml -f docker-compose.secure.yml"
#   docker-compose $C run --rm credentials
#   docker-compose $C up --abort-on-container-exit --exit-code-from swarm
#
# (`credentials` is in a profile of its own, so `up` leaves it out: it exits when done,
# which would end an `--abort-on-container-exit` run.) `SECURE=1 scripts/docker-faults.sh`
# runs the faults on this profile.

services:
  credentials:
    image: ntm:local
    profiles: [credentials]
    command: [coordinator, credentials, --out, /secure, --agents, "64", --id-prefix, drone-,
              --coordinator, coordinator-a, --coordinator, coordinator-b, --monitor, monitor,
              --router-endpoint, "tls/router:7447", --router-listen, "tls/0.0.0.0:7447"]
    volumes:
      - ./secure:/secure

  # The router enforces the rules; its own monitor is local to it (no link to check).
  router:
    command: [agent-sim, monitor, --env, building_forest, --zenoh-config, /secure/router.json5,
              --every-ms, "5000"]
    volumes:
      - ./secure:/secure:ro

  coordinator-a:
    command: [coordinator, --env, building_forest, --id, coordinator-a, --rank, "0",
              --zenoh-config, /secure/coordinators/coordinator-a.json5]
    volumes:
      - ./secure:/secure:ro

  coordinator-b:
    command: [coordinator, --env, building_forest, --id, coordinator-b, --rank, "1",
              --zenoh-config, /secure/coordinators/coordinator-b.json5]
    volumes:
      - ./secure:/secure:ro

  swarm:
    command: [agent-sim, --env, building_forest, --agents, "64", --seed, "1", --speedup, "2",
              --agent-configs, /secure/agents,
              --report, /out/report.json, --png, /out/flown.png, --timeout-s, "300"]
    volumes:
      - ./out:/out
      - ./secure:/secure:ro

  monitor:
    command: [agent-sim, monitor, --env, building_forest, --timeout-s, "600",
              --zenoh-config, /secure/monitors/monitor.json5]
    volumes:
      - ./out:/out
      - ./secure:/secure:ro
