# api + Ray head/worker + PostgreSQL with pgvector. Untested here (no Docker on the development machines).
#   GSPR_ADMIN_KEYS=... GSPR_CLIENT_KEYS=... docker compose -f docker/compose.yaml up --build
services:
  db:
    image: pgvector/pgvector:pg16
    environment:
      POSTGRES_USER: gspr
      POSTGRES_PASSWORD: gspr
      POSTGRES_DB: gspr
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U gspr"]
      interval: 5s
      retries: 20

  ray:
    build: {context: .., dockerfile: docker/Dockerfile}
    command: ["ray", "start", "--head", "--port=6379", "--ray-client-server-port=10001", "--block",
              "--dashboard-host=0.0.0.0"]
    shm_size: 2gb
    volumes: [datasets:/data/datasets:ro]   # server-side datasets must be visible to the workers

  api:
    build: {context: .., dockerfile: docker/Dockerfile}
    depends_on:
      db: {condition: service_healthy}
      ray: {condition: service_started}
    environment:
      GSPR_DATABASE_URL: postgresql+psycopg://gspr:gspr@db:5432/gspr
      GSPR_EXECUTOR: ray
      RAY_ADDRESS: ray://ray:10001
      GSPR_WORKERS: "4"
      GSPR_ADMIN_KEYS: ${GSPR_ADMIN_KEYS:?set admin keys}
      GSPR_CLIENT_KEYS: ${GSPR_CLIENT_KEYS:?set client keys}
      GSPR_DATASET_ROOTS: /data/datasets
    ports: ["8000:8000"]
    volumes: [datasets:/data/datasets:ro]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/readyz')"]
      interval: 10s

volumes:
  pgdata:
  datasets:
