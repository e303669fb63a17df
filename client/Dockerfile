# Build context: the workspace root (see docker-compose.yml, service `cell`).
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
# The cell speaks to the compose registry over HTTP: no embedded registry (ARCHITECTURE.md).
RUN cargo build --release --locked -p transam --no-default-features

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates \
    && rm -rf /var/lib/apt/lists/* && useradd --system --create-home --home /home/cell cell
COPY --from=build /src/target/release/transam /usr/local/bin/transam
USER cell
WORKDIR /home/cell
CMD ["transam", "--help"]
