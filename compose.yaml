# API and workers on separate containers sharing one PostgreSQL: the scale-out layout of
# docs/architecture.md. `docker compose up --scale worker=4` adds worker hosts.
# The API listens on 0.0.0.0 inside its container, so it requires API keys and refuses to start
# without one: create the first with `docker compose run --rm api keys create --name admin --admin`.
services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: sep
      POSTGRES_PASSWORD: sep
      POSTGRES_DB: sepengine
    volumes: ["pgdata:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U sep -d sepengine"]
      interval: 5s
      retries: 20
  api:
    build: .
    command: ["serve", "--workers", "0"]
    environment:
      SEP_DATABASE_URL: postgresql+psycopg://sep:sep@db:5432/sepengine
    ports: ["8000:8000"]
    depends_on:
      db: {condition: service_healthy}
  worker:
    build: .
    command: ["worker"]
    environment:
      SEP_DATABASE_URL: postgresql+psycopg://sep:sep@db:5432/sepengine
    depends_on:
      db: {condition: service_healthy}
volumes:
  pgdata: {}
