# TRANS-AM registry. Docker cannot run on the development machine, so this file is
# validated structurally by server/tests/compose.rs only.
#
#   docker compose up -d registry
#   docker compose exec registry transam-registry token create --scope admin --name ops --data /data
services:
  registry:
    build:
      context: .
      dockerfile: server/Dockerfile
    image: transam-registry:latest
    command: ["transam-registry", "serve"]
    environment:
      TRANSAM_DATA: /data
      TRANSAM_BIND: 0.0.0.0:8080
      TRANSAM_MAX_BODY_BYTES: "67108864"
      RUST_LOG: info
    ports:
      - "8080:8080"
    volumes:
      - registry-data:/data
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/health"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 5s
    restart: unless-stopped
    stop_signal: SIGTERM

  # A simulated cell: the demo flow (two source lines push, the target cell pulls K=2,
  # learns with TRANS-AM on the simulator, reports) against the registry service. Mint its
  # token first: docker compose exec registry transam-registry token create
  #   --scope models:read,models:write,runs:write --name cell --data /data
  # then TRANSAM_CELL_TOKEN=tam_... docker compose run --rm cell
  cell:
    build:
      context: .
      dockerfile: client/Dockerfile
    image: transam-cell:latest
    command: ["transam", "demo", "--registry", "http://registry:8080", "--no-serve"]
    environment:
      TRANSAM_TOKEN: ${TRANSAM_CELL_TOKEN:-}
    depends_on:
      registry:
        condition: service_healthy
    volumes:
      - cell-cache:/home/cell/.cache/transam
    restart: "no"

volumes:
  registry-data: {}
  cell-cache: {}
