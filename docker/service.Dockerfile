# One image for the Python services of docker-compose.yml: the API, the Celery workers, the gateway and
# the simulated head (they differ only by command). Python 3.11 as the project requires.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 FACECLONING_DATA_DIR=/data
WORKDIR /app
COPY requirements/ requirements/
RUN pip install --no-cache-dir -c requirements/constraints.txt \
      -r requirements/engine.txt -r requirements/service.txt -r requirements/gateway.txt
COPY pyproject.toml README.md ./
COPY worker/ worker/
COPY backend/ backend/
COPY hardware_gateway/ hardware_gateway/
RUN pip install --no-cache-dir --no-deps -e . && mkdir -p /data
EXPOSE 8000
