# ntm on one Docker host: a Zenoh router, the coordinator and a 64-drone swarm, plus a
# monitor. Docker networks have no UDP multicast, so every session connects to the
# router by an explicit tcp endpoint with multicast scouting off.
#
#   docker-compose up --build        # the swarm writes out/report.json and out/flown.png
#
# Key expressions, messages and timing: ARCHITECTURE.md and WIRE.md.

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    command: ["-l", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"
    restart: unless-stopped

  coordinator:
    build: .
    image: ntm:latest
    command:
      - coordinator
      - --env
      - building_forest
      - --mode
      - client
      - --connect
      - tcp/zenoh-router:7447
      - --no-multicast-scouting
    depends_on:
      - zenoh-router
    restart: unless-stopped

  swarm:
    image: ntm:latest
    command:
      - agent-sim
      - --env
      - building_forest
      - --agents
      - "64"
      - --seed
      - "1"
      - --speedup
      - "5"
      - --connect
      - tcp/zenoh-router:7447
      - --no-multicast-scouting
      - --report
      - /out/report.json
      - --png
      - /out/flown.png
    volumes:
      - ./out:/out
    depends_on:
      - coordinator

  monitor:
    image: ntm:latest
    command:
      - agent-sim
      - monitor
      - --env
      - building_forest
      - --until-arrived
      - "64"
      - --connect
      - tcp/zenoh-router:7447
      - --no-multicast-scouting
      - --png
      - /out/monitor.png
    volumes:
      - ./out:/out
    depends_on:
      - coordinator
