# ntm: the coordinator and the simulator in one image.
#   docker build -t ntm .
# The image runs `coordinator ...` or `agent-sim ...` (see docker-compose.yml).

FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p ntm-coordinator -p ntm-agent-sim

FROM debian:bookworm-slim
COPY --from=build /src/target/release/coordinator /src/target/release/agent-sim /usr/local/bin/
# The bundled models, where the binaries look first after $NTM_WEIGHTS_DIR: weights/ beside them.
COPY --from=build /src/models/weights /usr/local/bin/weights
WORKDIR /out
CMD ["coordinator", "--help"]
