# The Dibble service, its workers and a volume for the data directory.
#
#   export DIBBLE_TOKEN=$(python -c "import secrets; print(secrets.token_urlsafe(24))")
#   docker compose -f docker/compose.yaml up --build --scale worker=3
#   DIBBLE_URL=http://127.0.0.1:8000 dibble submit aor --fidelity quick --wait
#
# The service runs no workers of its own (--workers 0); each `worker` container runs
# `dibble worker` on the shared volume. SQLite in WAL mode is safe between containers of
# one host sharing a local volume, not over a network file system: to use more machines,
# start the `dask` profile (or an existing Dask cluster) and pass --executor to the workers.
#
# Status: written, not run (no Docker engine on the development machines).
name: dibble

x-image: &image
  image: dibble:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      EXTRAS: ${DIBBLE_EXTRAS:-}
  volumes:
    - dibble-data:/data
  environment:
    DIBBLE_TOKEN: ${DIBBLE_TOKEN:?set DIBBLE_TOKEN}
    DIBBLE_DATA: /data
  stop_grace_period: 30s     # SIGTERM puts running jobs back in the queue
  restart: unless-stopped

services:
  service:
    <<: *image
    command: ["dibble", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0",
              "--data", "/data"]
    ports:
      - "127.0.0.1:8000:8000"  # loopback of the host only; put a TLS proxy in front otherwise

  worker:
    <<: *image
    command: ["dibble", "worker", "--data", "/data", "--processes", "1",
              "--executor", "${DIBBLE_EXECUTOR:-local}"]
    depends_on:
      - service
    healthcheck:
      disable: true

  # Optional Dask cluster (build with DIBBLE_EXTRAS=cluster, run with --profile dask and
  # DIBBLE_EXECUTOR=dask://scheduler:8786).
  scheduler:
    <<: *image
    profiles: ["dask"]
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786"]
    healthcheck:
      disable: true

  dask-worker:
    <<: *image
    profiles: ["dask"]
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1"]
    depends_on:
      - scheduler
    healthcheck:
      disable: true

volumes:
  dibble-data:
