# One image for the Python services of docker-compose.yml: the API, the Celery workers, the gateway and
# the simulated head (they differ only by command). Python 3.11 as the project requires.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 FACECLONING_DATA_DIR=/data
WORKDIR /app
# A C compiler for the project's one C file (the mesher's seeded random device, see requirements/apt-engine.txt).
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev && rm -rf /var/lib/apt/lists/*
COPY requirements/ requirements/
# pip 25.3 for --build-constraint: source builds (the project itself) use pinned tools too.
RUN pip install --no-cache-dir pip==25.3 && pip install --no-cache-dir \
      --build-constraint requirements/build-constraints.txt -c requirements/constraints.txt \
      -r requirements/engine.txt -r requirements/service.txt -r requirements/gateway.txt
COPY pyproject.toml README.md ./
COPY worker/ worker/
COPY backend/ backend/
COPY hardware_gateway/ hardware_gateway/
RUN pip install --no-cache-dir --build-constraint requirements/build-constraints.txt --no-deps -e . \
      && mkdir -p /data
# Not root: a process that hostile input subverted holds only this user's rights. /data is its own, and
# so is a new `data` volume (Docker copies the mount point's owner into it).
RUN useradd --system --uid 10001 --no-create-home facecloning && chown facecloning /data
USER facecloning
EXPOSE 8000
