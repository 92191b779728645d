"""facecloning worker: the engine (pure numerics, `worker.engine`), the CLI (`worker.cli`) and the
Celery glue that runs engine jobs for the service."""
