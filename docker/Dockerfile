# The cartpole binary and its shipped models. Build from the repository root:
#   docker build -f docker/Dockerfile -t cartpole .
# Run a node (DDS needs the containers on one network with multicast, e.g. compose's default):
#   docker run --rm cartpole node camera-sim

FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src ./src
COPY benches ./benches
COPY tests ./tests
COPY msgs ./msgs
RUN cargo build --release --locked --bin cartpole

FROM debian:bookworm-slim AS runtime
# DDS Security links OpenSSL (the build stage's image has its headers).
RUN apt-get update \
    && apt-get install -y --no-install-recommends libssl3 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home --uid 1000 cartpole
WORKDIR /opt/cartpole
COPY --from=build /src/target/release/cartpole /usr/local/bin/cartpole
# The binary looks for the shipped models where it was built unless told otherwise.
COPY models ./models
ENV CARTPOLE_MODELS=/opt/cartpole/models
USER cartpole
ENTRYPOINT ["/usr/local/bin/cartpole"]
CMD ["launch"]
