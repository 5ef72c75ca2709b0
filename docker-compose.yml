# ntm deployment. For now only the Zenoh router; the coordinator and an agent-sim swarm
# (built from the project's Dockerfile, explicit tcp endpoints since Docker has no UDP
# multicast) join it in the distributed-system issue.
services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    command: ["-l", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"
    restart: unless-stopped
