# Server + Redis session store (several workers share sessions) + PostgreSQL label store.
#   docker compose -f docker/compose.yaml up --build
services:
  server:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      SPECTATOR_SESSION_STORE: redis://redis:6379/0
      SPECTATOR_LABEL_STORE: postgresql://postgres:spectator@postgres:5432/spectator
      SPECTATOR_WORKERS: "2"
      # SPECTATOR_API_TOKENS: set one (16+ characters) before exposing the port
    depends_on:
      redis:
        condition: service_healthy
      postgres:
        condition: service_healthy
    restart: unless-stopped
  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10
    volumes:
      - redis-data:/data
  postgres:
    image: postgres:15-alpine
    environment:
      POSTGRES_PASSWORD: spectator
      POSTGRES_DB: spectator
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U postgres"]
      interval: 5s
      retries: 10
    volumes:
      - pg-data:/var/lib/postgresql/data
volumes:
  redis-data:
  pg-data:
