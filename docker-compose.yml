# Persona on a team's servers: the API, job workers that run on a Ray cluster, PostgreSQL.
# Everything is wired by environment variables (see service/config.py).
# Blobs (demonstrations, controllers, plots) live in the shared "data" volume, which every
# service that runs jobs mounts at the same path.
x-persona: &persona
  build: .
  image: persona:latest
  environment: &persona-env
    PERSONA_DATABASE_URL: postgresql+psycopg://persona:persona@postgres:5432/persona
    PERSONA_DATA_DIR: /data
    PERSONA_ADMIN_KEY: ${PERSONA_ADMIN_KEY:?set PERSONA_ADMIN_KEY in the environment or .env}
    # Ray >= 2.61 requires a shared token on the head, its workers and every client.
    RAY_AUTH_MODE: token
    RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN (e.g. openssl rand -hex 32) in the environment or .env}
  volumes:
    - data:/data
  depends_on:
    postgres:
      condition: service_healthy

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: persona
      POSTGRES_PASSWORD: persona
      POSTGRES_DB: persona
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U persona -d persona"]
      interval: 5s
      timeout: 5s
      retries: 20

  api:
    <<: *persona
    command: ["serve"]
    environment:
      <<: *persona-env
      PERSONA_EXECUTOR: "none"
      PERSONA_HOST: 0.0.0.0
      PERSONA_PORT: "8000"
    ports:
      - "8000:8000"

  worker:
    <<: *persona
    command: ["worker"]
    environment:
      <<: *persona-env
      PERSONA_EXECUTOR: ray
      PERSONA_RAY_ADDRESS: ray-head:6379
      PERSONA_WORKERS: "4"
    depends_on:
      postgres:
        condition: service_healthy
      ray-head:
        condition: service_started

  ray-head:
    <<: *persona
    entrypoint: ["ray"]
    command: ["start", "--head", "--block", "--port=6379", "--num-cpus=0",
              "--dashboard-host=0.0.0.0", "--disable-usage-stats"]
    ports:
      - "8265:8265"

  ray-worker:
    <<: *persona
    entrypoint: ["ray"]
    command: ["start", "--address=ray-head:6379", "--block", "--disable-usage-stats"]
    depends_on:
      - ray-head
    deploy:
      replicas: 2

volumes:
  data:
  pgdata:
