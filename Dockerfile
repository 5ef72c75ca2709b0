# ntm: the coordinator and the simulator in one image, built from nothing (no registry,
# no base image): scripts/docker-image.sh stages the release binaries, the bundled models
# and exactly the shared libraries the binaries link (with the dynamic loader) into a
# folder, and builds this file in it.
#
#   scripts/docker-image.sh          # → image ntm:local
#
# The image runs `coordinator ...` or `agent-sim ...` (see docker-compose.yml).
FROM scratch
COPY rootfs/ /
ENV PATH=/usr/local/bin
WORKDIR /out
CMD ["coordinator", "--help"]
