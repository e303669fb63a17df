# Build context: the workspace root (see docker-compose.yml).
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p transam-registry

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends curl ca-certificates \
    && rm -rf /var/lib/apt/lists/* && useradd --system --home /data registry \
    && mkdir -p /data && chown registry /data
COPY --from=build /src/target/release/transam-registry /usr/local/bin/transam-registry
USER registry
VOLUME /data
EXPOSE 8080
ENV TRANSAM_DATA=/data TRANSAM_BIND=0.0.0.0:8080
HEALTHCHECK --interval=10s --timeout=3s CMD curl -fsS http://127.0.0.1:8080/health || exit 1
CMD ["transam-registry", "serve"]
