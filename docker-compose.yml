# The facecloning service on containers: API, Celery workers (scale with `--scale worker=N`), Redis,
# PostgreSQL, the hardware gateway with the simulated head, and the frontend.
# Secrets come from the environment (or an .env file beside this one): FACECLONING_SECRET_KEY,
# POSTGRES_PASSWORD, REDIS_PASSWORD (it sits in a URL: letters and digits, e.g. `openssl rand -hex 32`),
# GATEWAY_TOKEN. Blobs and checkpoints live on the shared `data` volume, which
# every backend and worker container mounts (workers on other machines need the same shared storage).
x-python: &python
  build:
    context: .
    dockerfile: docker/service.Dockerfile
  image: facecloning-service:0.1.0
  environment: &python-env
    FACECLONING_ENVIRONMENT: production
    FACECLONING_SECRET_KEY: ${FACECLONING_SECRET_KEY:?set FACECLONING_SECRET_KEY}
    FACECLONING_DATA_DIR: /data
    DATABASE_URL: postgresql+psycopg://facecloning:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/facecloning
    # Whoever can queue a message makes a worker run it: Redis requires a password.
    REDIS_URL: redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD}@redis:6379/0
    FACECLONING_CORS_ORIGINS: ${FACECLONING_CORS_ORIGINS:-http://localhost:8080}
  volumes:
    - data:/data
  restart: unless-stopped

services:
  backend:
    <<: *python
    # A container past its memory limit is killed instead of starving the machine; uploads are bounded
    # (docs/api.md), a bundle's geometry check is what needs the most here.
    mem_limit: ${FACECLONING_API_MEMORY:-4g}
    command: ["uvicorn", "backend.main:app", "--host", "0.0.0.0", "--port", "8000", "--proxy-headers"]
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health')"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  worker:
    <<: *python
    # A step that takes its worker past this is killed (as an out-of-memory kill would) and retried up
    # to FACECLONING_MAX_STEP_ATTEMPTS times, on a fresh worker each time.
    mem_limit: ${FACECLONING_WORKER_MEMORY:-16g}
    command: ["celery", "-A", "worker.celery_app", "worker", "--pool", "prefork", "--concurrency", "1",
              "-Q", "facecloning", "--without-gossip", "--without-mingle", "--loglevel", "info"]
    environment:
      <<: *python-env
      FACECLONING_AUTO_MIGRATE: "false"
    depends_on:
      backend:
        condition: service_healthy
    # Celery's own ping over the broker: answers only when this worker is connected and consuming.
    healthcheck:
      test: ["CMD-SHELL", "celery -A worker.celery_app inspect ping -d celery@$$HOSTNAME --timeout 5"]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 30s
    # A job may run for hours: give a stopping worker time to finish (its message is not acked early).
    stop_grace_period: 2m

  redis:
    image: redis:7.0-alpine
    # Its own user: the image drops root only when the command is redis-server itself, and here it
    # is a shell (which reads the password).
    user: redis
    mem_limit: 1g
    # Append-only persistence: queued job messages survive a Redis restart. The password is read from
    # stdin as configuration, so it is not on the server's command line.
    command: ["sh", "-c", "exec redis-server - --appendonly yes <<EOF\nrequirepass \"$$REDIS_PASSWORD\"\nEOF\n"]
    environment:
      REDIS_PASSWORD: ${REDIS_PASSWORD:?set REDIS_PASSWORD}
      REDISCLI_AUTH: ${REDIS_PASSWORD:?set REDIS_PASSWORD}  # the health check's redis-cli logs in
    volumes:
      - redis:/data
    healthcheck:
      # PONG only when logged in (without the password the answer is NOAUTH, and redis-cli exits 0).
      test: ["CMD-SHELL", "redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  postgres:
    image: postgres:15-alpine
    mem_limit: 2g
    environment:
      POSTGRES_USER: facecloning
      POSTGRES_DB: facecloning
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - postgres:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U facecloning -d facecloning"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  head:
    <<: *python
    mem_limit: 512m
    command: ["facecloning", "simulated-head", "--host", "0.0.0.0", "--port", "5020"]
    # Its Modbus port takes any write: on a network of its own, only the gateway (which checks,
    # clamps and slew-limits every command) reaches it.
    networks: [head]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 5020), 2)"]
      interval: 10s
      timeout: 5s
      retries: 5

  gateway:
    <<: *python
    mem_limit: 512m
    # Every interface of its container: bound to loopback there, the published port would lead nowhere.
    command: ["facecloning", "gateway", "--head", "head:5020", "--host", "0.0.0.0", "--port", "8100"]
    networks: [default, head]
    environment:
      <<: *python-env
      GATEWAY_TOKEN: ${GATEWAY_TOKEN:?set GATEWAY_TOKEN}
      # Users call the gateway with their own API tokens; the API says whose a token is.
      GATEWAY_USERS_URL: http://backend:8000/api/users/me
      # On the data volume: the audit trail of every command outlives the container.
      GATEWAY_AUDIT_LOG: /data/gateway/audit.jsonl
      # So is the e-stop latch: a recreated container starts latched if the last one was.
      GATEWAY_ESTOP_LATCH: /data/gateway/estop.json
    ports:
      - "127.0.0.1:8100:8100"
    depends_on:
      head:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8100), 2)"]
      interval: 10s
      timeout: 5s
      retries: 5

  frontend:
    build:
      context: .
      dockerfile: docker/frontend.Dockerfile
    image: facecloning-frontend:0.1.0
    mem_limit: 256m
    ports:
      - "127.0.0.1:8080:80"
    depends_on:
      backend:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1/"]
      interval: 10s
      timeout: 5s
      retries: 5
    restart: unless-stopped

networks:
  default:
  head:
    internal: true  # no route out: the head talks to the gateway and nothing else

volumes:
  data:
  redis:
  postgres:
