"""Database engine, sessions and migrations.

One SQLAlchemy engine per process (re-created after a fork, since connections must not cross
processes). SQLite runs in WAL mode with a busy timeout so the API and a worker can write at once;
PostgreSQL needs nothing special. `migrate()` brings a database to the newest Alembic revision.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

from backend.core.config import Settings, get_settings

MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"

_engines: dict[tuple[int, str], Engine] = {}


def _sqlite_pragmas(dbapi_connection, _record) -> None:  # type: ignore[no-untyped-def]
    # Per connection; WAL itself is a property of the file, set once in `get_engine` (switching it on
    # every new connection takes a lock that a busy writer makes each new connection wait for).
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.close()


def get_engine(settings: Settings | None = None) -> Engine:
    """The engine for this process and database URL."""
    settings = settings or get_settings()
    url = settings.resolved_database_url
    key = (os.getpid(), url)
    if key not in _engines:
        if url.startswith("sqlite"):
            Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
            # The pool must cover FastAPI's thread pool (40), or concurrent requests queue for a connection.
            engine = create_engine(
                url, connect_args={"check_same_thread": False, "timeout": 30}, pool_size=20, max_overflow=30
            )
            event.listen(engine, "connect", _sqlite_pragmas)
            with engine.connect() as connection:
                connection.exec_driver_sql("PRAGMA journal_mode=WAL")
        else:
            engine = create_engine(url, pool_pre_ping=True, pool_size=20, max_overflow=30)
        _engines[key] = engine
    return _engines[key]


_factories: dict[int, sessionmaker[Session]] = {}


def session_factory(settings: Settings | None = None) -> sessionmaker[Session]:
    """The session factory of this process's engine (cached: building one defines a new class)."""
    engine = get_engine(settings)
    if id(engine) not in _factories:
        _factories[id(engine)] = sessionmaker(engine, expire_on_commit=False)
    return _factories[id(engine)]


@contextmanager
def session_scope(settings: Settings | None = None) -> Iterator[Session]:
    """A session committed on success and rolled back on error (the task boundary)."""
    session = session_factory(settings)()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def migrate(settings: Settings | None = None) -> None:
    """Upgrade the database to the newest migration (idempotent)."""
    from alembic import command
    from alembic.config import Config

    settings = settings or get_settings()
    url = settings.resolved_database_url
    if url.startswith("sqlite:///"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.attributes["database_url"] = url
    command.upgrade(config, "head")
