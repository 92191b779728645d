"""The request path's savers keep their promises on both databases: read-only sessions
read but refuse to write (and write nothing), a pooled PostgreSQL connection that the server
dropped while it sat idle is replaced before a request sees it, and the running app's start-up heap
is left out of garbage collections."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import select, text

from backend import db
from backend.core.config import Settings
from backend.models import User
from tests.service.stack import drop_schema, postgres_schema


@pytest.fixture(params=["sqlite", "postgresql"])
def settings(
    request: pytest.FixtureRequest, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> Iterator[Settings]:
    yield from _migrated(request.param, tmp_path, monkeypatch)


@pytest.fixture()
def postgres_settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Settings]:
    yield from _migrated("postgresql", tmp_path, monkeypatch)


def _migrated(database: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Settings]:
    schema = None
    if database == "sqlite":
        url = f"sqlite:///{tmp_path / 'd.db'}"
    else:
        schema, url = postgres_schema()
    monkeypatch.setenv("DATABASE_URL", url)
    monkeypatch.setenv("FACECLONING_DATA_DIR", str(tmp_path))
    settings = Settings()
    db.migrate(settings)
    try:
        yield settings
    finally:
        db.get_engine(settings).dispose()
        if schema:
            drop_schema(schema)


def test_read_sessions_read_and_refuse_to_write(settings: Settings) -> None:
    from backend import crud

    with db.session_scope(settings) as session:
        crud.create_user(session, settings, "alice")
    with db.read_session_factory(settings)() as session:
        assert session.scalars(select(User.name)).all() == ["alice"]
        session.add(User(name="mallory", is_admin=True))
        with pytest.raises(db.ReadOnlySessionError, match="read-only"):
            session.flush()
        session.rollback()
    with db.session_factory(settings)() as session:
        assert session.scalars(select(User.name)).all() == ["alice"]


def test_a_connection_dropped_while_idle_is_replaced(
    postgres_settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    import psycopg

    monkeypatch.setattr(db, "PING_AFTER_IDLE_S", 0.0)
    factory = db.read_session_factory(postgres_settings)
    with factory() as session:
        first = session.scalar(text("SELECT pg_backend_pid()"))
    # The server drops the pooled connection (a restart, an idle timeout) from outside the pool.
    with psycopg.connect("postgresql://postgres@127.0.0.1:5432/test", autocommit=True) as other:
        other.execute("SELECT pg_terminate_backend(%s)", (first,))
    with factory() as session:  # would fail with "server closed the connection" without the ping
        second = session.scalar(text("SELECT pg_backend_pid()"))
    assert second != first


def test_the_app_keeps_its_start_up_heap_out_of_collections(settings: Settings) -> None:
    """Full garbage collections over the imported modules' ~100k objects stalled every request in
    flight for 50–200 ms; the running app has them frozen, and gives them back when it stops."""
    import gc

    from fastapi.testclient import TestClient

    from backend.main import create_app

    with TestClient(create_app(settings)) as client:
        assert client.get("/api/health").status_code == 200
        assert gc.get_freeze_count() > 10_000
    assert gc.get_freeze_count() == 0
