"""Service tests: the real API, workers, Redis and databases (see stack.py and conftest.py)."""
