# ntm on one Docker host, each part its own container with its own address: a Zenoh
# router, two coordinators (the first up is active, the lower rank if both come up at
# once; the other is a hot standby: WIRE.md, *Failover*), a 64-drone swarm and a monitor. The image is built from nothing (no
# registry, no base image): first
#
#   scripts/docker-image.sh                                        # → ntm:local
#   docker-compose up --abort-on-container-exit --exit-code-from swarm
#
# The swarm writes out/report.json and out/flown.png and exits 0 when every drone
# arrived without a collision. Docker networks have no UDP multicast, so every session
# connects to the router by an explicit tcp endpoint with multicast scouting off.
# `scripts/docker-faults.sh` kills the active coordinator mid-mission.
# Key expressions, messages and timing: ARCHITECTURE.md and WIRE.md.

x-ntm: &ntm
  image: ntm:local
  init: true

services:
  # The router is a monitor of the fleet in router mode: the project's own Zenoh build,
  # so nothing is pulled; it only listens and prints the fleet table.
  router:
    <<: *ntm
    command: [agent-sim, monitor, --env, building_forest, --mode, router, --listen, "tcp/0.0.0.0:7447",
              --no-multicast-scouting, --every-ms, "5000"]
    ports:
      - "7447:7447"

  coordinator-a:
    <<: *ntm
    command: [coordinator, --env, building_forest, --id, coordinator-a, --rank, "0",
              --mode, client, --connect, "tcp/router:7447", --no-multicast-scouting]
    depends_on: [router]

  coordinator-b:
    <<: *ntm
    command: [coordinator, --env, building_forest, --id, coordinator-b, --rank, "1",
              --mode, client, --connect, "tcp/router:7447", --no-multicast-scouting]
    depends_on: [router]

  swarm:
    <<: *ntm
    command: [agent-sim, --env, building_forest, --agents, "64", --seed, "1", --speedup, "2",
              --connect, "tcp/router:7447", --no-multicast-scouting,
              --report, /out/report.json, --png, /out/flown.png, --timeout-s, "300"]
    volumes:
      - ./out:/out
    depends_on: [coordinator-a, coordinator-b]

  monitor:
    <<: *ntm
    command: [agent-sim, monitor, --env, building_forest, --timeout-s, "600",
              --connect, "tcp/router:7447", --no-multicast-scouting]
    volumes:
      - ./out:/out
    depends_on: [router]
