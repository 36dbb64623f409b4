# The autolabel stack: Postgres (Prefect's database), the Prefect server, a Prefect worker that
# runs the project's flows, and the HTTP API; the worker and the API share the data volume.
#   cp .env.example .env   # then set POSTGRES_PASSWORD
#   docker compose up -d --build
#   docker compose exec api autolabel keys create --scope write --name me
# The flows' deployments ('<flow>/<AUTOLABEL_PREFECT_DEPLOYMENT>') are registered on the server
# with `prefect deploy` from the worker container.
name: autolabel

x-autolabel-image: &autolabel-image
  image: autolabel:latest
  build:
    context: .
    args:
      TORCH_INDEX_URL: ${TORCH_INDEX_URL:-}

services:
  postgres:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-prefect}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
      POSTGRES_DB: ${POSTGRES_DB:-prefect}
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U $${POSTGRES_USER} -d $${POSTGRES_DB}"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

  prefect-server:
    <<: *autolabel-image
    command: ["prefect", "server", "start", "--host", "0.0.0.0", "--port", "4200"]
    environment:
      PREFECT_API_DATABASE_CONNECTION_URL: postgresql+asyncpg://${POSTGRES_USER:-prefect}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}@postgres:5432/${POSTGRES_DB:-prefect}
      PREFECT_UI_API_URL: http://localhost:${PREFECT_PORT:-4200}/api
    ports:
      - "127.0.0.1:${PREFECT_PORT:-4200}:4200"
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:4200/api/health', timeout=4)"]
      interval: 10s
      timeout: 5s
      retries: 12
      start_period: 20s
    restart: unless-stopped

  prefect-worker:
    <<: *autolabel-image
    command: ["prefect", "worker", "start", "--pool", "${AUTOLABEL_WORK_POOL:-autolabel}", "--type", "process", "--with-healthcheck"]
    environment:
      PREFECT_API_URL: http://prefect-server:4200/api
      PREFECT_WORKER_WEBSERVER_PORT: "8080"
      AUTOLABEL_STORE_ROOT: /data/store
      AUTOLABEL_DATA_ROOTS: /data
    volumes:
      - autolabel-data:/data
    depends_on:
      prefect-server:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8080/health', timeout=4)"]
      interval: 15s
      timeout: 5s
      retries: 5
      start_period: 30s
    restart: unless-stopped

  api:
    <<: *autolabel-image
    command: ["autolabel", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      AUTOLABEL_STORE_ROOT: /data/store
      AUTOLABEL_DATA_ROOTS: /data
      PREFECT_API_URL: http://prefect-server:4200/api
      AUTOLABEL_PREFECT_DEPLOYMENT: ${AUTOLABEL_PREFECT_DEPLOYMENT:-autolabel}
      AUTOLABEL_CORS_ORIGINS: ${AUTOLABEL_CORS_ORIGINS:-}
      AUTOLABEL_MAX_QUEUED_RUNS: ${AUTOLABEL_MAX_QUEUED_RUNS:-8}
      AUTOLABEL_RUNS_PER_MINUTE: ${AUTOLABEL_RUNS_PER_MINUTE:-6}
      AUTOLABEL_RUN_BURST: ${AUTOLABEL_RUN_BURST:-3}
      AUTOLABEL_MAX_BODY_BYTES: ${AUTOLABEL_MAX_BODY_BYTES:-1048576}
      AUTOLABEL_PUBLIC_DOCS: ${AUTOLABEL_PUBLIC_DOCS:-false}
    ports:
      - "127.0.0.1:${API_PORT:-8000}:8000"
    volumes:
      - autolabel-data:/data
    depends_on:
      prefect-server:
        condition: service_started  # the API serves labels without Prefect; only POST /runs needs it
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/health', timeout=4)"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 10s
    restart: unless-stopped

volumes:
  postgres-data:
  autolabel-data:
