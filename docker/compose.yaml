# Three replicas of the planning service on one PostgreSQL.
#   docker compose -f docker/compose.yaml up -d --build
#   docker compose -f docker/compose.yaml run --rm api-1 tpvp keys create --tenant greenhouse-1
#   curl -H "Authorization: Bearer <key>" http://127.0.0.1:8001/v1/plants
# The replicas share the database; the first to start creates the schema (the others wait on a
# PostgreSQL advisory lock). Put any HTTP load balancer in front of ports 8001-8003.

x-tpvp: &tpvp
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: tpvp:latest
  restart: unless-stopped
  depends_on:
    db:
      condition: service_healthy
  environment:
    # Every variable is a field of service.core.config.Settings (docs/service.md lists them).
    TPVP_HOST: 0.0.0.0
    TPVP_PORT: "8000"
    TPVP_WORKERS: "1"
    TPVP_AUTH: "true"
    TPVP_DATA_DIR: /data
    TPVP_DATABASE_URL: postgresql+psycopg://tpvp:tpvp@db:5432/tpvp
    TPVP_COMPUTE_WORKERS: "1"
    TPVP_QUEUE_SIZE: "4"
    TPVP_QUEUE_TIMEOUT_S: "60"
    TPVP_REQUEST_TIMEOUT_S: "120"
    TPVP_RETRY_AFTER_S: "5"
    TPVP_MAX_BODY_BYTES: "67108864"
    TPVP_MAX_POINTS: "500000"
    TPVP_MAX_JSON_POINTS: "100000"
    TPVP_MAX_VIEWS: "512"
    TPVP_MAX_EXTENT_M: "5.0"
    TPVP_WARM_WORKERS: "true"
    TPVP_IDEMPOTENCY_TTL_S: "86400"
  healthcheck:
    test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8000/readyz"]
    interval: 10s
    timeout: 3s
    start_period: 30s
    retries: 3

services:
  db:
    image: postgres:15
    restart: unless-stopped
    environment:
      POSTGRES_USER: tpvp
      POSTGRES_PASSWORD: tpvp
      POSTGRES_DB: tpvp
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U tpvp -d tpvp"]
      interval: 5s
      timeout: 3s
      retries: 10

  api-1:
    <<: *tpvp
    ports: ["127.0.0.1:8001:8000"]

  api-2:
    <<: *tpvp
    ports: ["127.0.0.1:8002:8000"]

  api-3:
    <<: *tpvp
    ports: ["127.0.0.1:8003:8000"]

volumes:
  pgdata:
