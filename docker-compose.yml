# TRANS-AM registry. Docker cannot run on the development machine, so this file is
# validated structurally by server/tests/compose.rs only.
#
#   docker compose up -d registry
#   docker compose exec registry transam-registry token create --scope admin --principal ops --data /data
#
# The `scale` profile (docs/registry.md, "Operating several replicas"): PostgreSQL for the
# metadata, MinIO for the model bytes, two stateless registry replicas and nginx in front
# on port 8090. Set POSTGRES_PASSWORD and MINIO_ROOT_PASSWORD (the defaults are for a
# laptop only), then
#
#   docker compose --profile scale up -d lb
#   docker compose --profile scale run --rm registry-migrate token create --scope admin --principal ops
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
  # learns with TRANS-AM on the simulator, reports) against the registry service. It mints
  # a token for each line and for the cell, so give it an admin token: docker compose exec
  #   registry transam-registry token create --scope admin --principal ops --data /data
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

  # ---- profile `scale`: several replicas behind one address ----------------------------
  postgres:
    profiles: ["scale"]
    image: postgres:16-bookworm
    environment:
      POSTGRES_USER: transam
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-transam-dev}
      POSTGRES_DB: registry
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "transam", "-d", "registry"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  minio:
    profiles: ["scale"]
    image: minio/minio:RELEASE.2025-04-22T22-12-26Z
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: transam
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-transam-dev-secret}
    volumes:
      - minio-data:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  # Creates the bucket once (the registry refuses to start on a bucket that does not exist).
  minio-init:
    profiles: ["scale"]
    image: minio/mc:RELEASE.2025-04-16T18-13-26Z
    entrypoint: ["/bin/sh", "-c"]
    command:
      - mc alias set store http://minio:9000 transam "$${MINIO_ROOT_PASSWORD}" && mc mb --ignore-existing store/transam-models
    environment:
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-transam-dev-secret}
    depends_on:
      minio:
        condition: service_healthy
    restart: "no"

  # Applies the schema once before the replicas start (replicas also migrate on start,
  # which sqlx serialises with an advisory lock; this makes the order explicit). Also the
  # container to run `token` commands from.
  registry-migrate:
    profiles: ["scale"]
    image: transam-registry:latest
    build:
      context: .
      dockerfile: server/Dockerfile
    command: ["transam-registry", "migrate"]
    environment: &scale-env
      TRANSAM_DATA: /tmp/registry
      TRANSAM_DATABASE_URL: postgres://transam:${POSTGRES_PASSWORD:-transam-dev}@postgres:5432/registry
      TRANSAM_BLOB_STORE: s3://transam-models/models
      AWS_ENDPOINT_URL: http://minio:9000
      AWS_ALLOW_HTTP: "true"
      AWS_REGION: us-east-1
      AWS_ACCESS_KEY_ID: transam
      AWS_SECRET_ACCESS_KEY: ${MINIO_ROOT_PASSWORD:-transam-dev-secret}
      RUST_LOG: info
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  registry-a: &replica
    profiles: ["scale"]
    image: transam-registry:latest
    command: ["transam-registry", "serve"]
    environment:
      <<: *scale-env
      TRANSAM_BIND: 0.0.0.0:8080
      TRANSAM_MAX_BODY_BYTES: "67108864"
    depends_on:
      registry-migrate:
        condition: service_completed_successfully
      minio-init:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/health"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 5s
    restart: unless-stopped
    stop_signal: SIGTERM

  registry-b: *replica

  # One address for the cells: round robin over the replicas, a replica that fails its
  # connection is skipped (server/deploy/nginx.conf).
  lb:
    profiles: ["scale"]
    image: nginx:1.27-bookworm
    volumes:
      - ./server/deploy/nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8090:8090"
    depends_on:
      registry-a:
        condition: service_healthy
      registry-b:
        condition: service_healthy
    restart: unless-stopped

volumes:
  registry-data: {}
  cell-cache: {}
  postgres-data: {}
  minio-data: {}
