# The auvpilot image the Kubernetes Jobs run: the release binary, the missions and the vehicle
# files (missions refer to ../sim/vehicles/), and the fonts campaign.png is drawn with.
#   docker build -f deploy/k8s/Dockerfile -t REGISTRY/auvpilot:0.1.0 .
# Any stable Rust at or above the workspace's rust-version builds it.
FROM rust:1-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin auvpilot

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends fontconfig fonts-dejavu-core \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/auvpilot /usr/local/bin/auvpilot
COPY missions /opt/auvpilot/missions
COPY sim/vehicles /opt/auvpilot/sim/vehicles
WORKDIR /results
