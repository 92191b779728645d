"""Fixtures: the service under test, for real (see `tests.service.stack`), once per database — a fresh
SQLite file and a fresh PostgreSQL schema in db "test" on 127.0.0.1:5432."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from tests.service.stack import RedisServer, Stack, drop_schema, postgres_schema


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    server = RedisServer(tmp_path_factory.mktemp("redis"))
    server.start()
    yield server
    server.stop()


@pytest.fixture(scope="session", params=["sqlite", "postgresql"])
def stack(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory, redis_server: RedisServer
) -> Iterator[Stack]:
    data_dir = tmp_path_factory.mktemp(f"service-{request.param}")
    schema = None
    if request.param == "sqlite":
        url = f"sqlite:///{data_dir / 'facecloning.db'}"
    else:
        schema, url = postgres_schema()
    service = Stack(request.param, url, data_dir, redis_server)
    service.start_worker()  # boots while we migrate and start the API
    service.admin_token = service.bootstrap_admin()
    service.start_api()
    try:
        yield service
    finally:
        service.stop()
        if schema:
            drop_schema(schema)


@pytest.fixture()
def user(stack: Stack) -> Iterator[httpx.Client]:
    with stack.client(stack.new_user()) as client:
        yield client
