# ROAR against a PostgreSQL container. `roar migrate` runs once as the owner
# account; the worker and the API connect with the roar_* roles it creates.
services:
  postgres:
    image: postgres:18
    environment:
      POSTGRES_USER: roar_admin
      POSTGRES_PASSWORD: roar_admin
      POSTGRES_DB: roar
      # trust for the roar_* roles on the private compose network only
      POSTGRES_HOST_AUTH_METHOD: trust
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U roar_admin -d roar"]
      interval: 2s
      timeout: 3s
      retries: 30
    volumes:
      - pgdata:/var/lib/postgresql

  migrate:
    build: .
    command: ["migrate"]
    environment:
      ROAR_DATABASE_URL: postgresql://roar_admin:roar_admin@postgres:5432/roar
    depends_on:
      postgres:
        condition: service_healthy

  worker:
    build: .
    command: ["worker"]
    environment:
      ROAR_DATABASE_URL: postgresql://roar_admin:roar_admin@postgres:5432/roar
    depends_on:
      migrate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "roar", "migrate", "--check"]
      interval: 30s
      timeout: 10s
      retries: 3

  api:
    build: .
    command: ["api", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      ROAR_DATABASE_URL: postgresql://roar_admin:roar_admin@postgres:5432/roar
    ports:
      - "8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/v1/health')"]
      interval: 10s
      timeout: 5s
      retries: 5

volumes:
  pgdata:
