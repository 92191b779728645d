"""Database engine, sessions and migrations.

One SQLAlchemy engine per process (re-created after a fork, since connections must not cross
processes). SQLite runs in WAL mode with a busy timeout so the API and a worker can write at once.
On PostgreSQL every round trip counts (a monitoring client's poll is a few milliseconds of work): a
pooled connection is pinged only when it has sat idle, not on every checkout, and requests that only
read use `read_session_factory`, whose autocommit connections skip the BEGIN and ROLLBACK of a
transaction they would never need. `migrate()` brings a database to the newest Alembic revision.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Engine, create_engine, event, exc
from sqlalchemy.orm import Session, sessionmaker

from backend.core.config import Settings, get_settings

MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"

_engines: dict[tuple[int, str], Engine] = {}

# A connection unused this long is pinged before it is handed out (a restarted or idle-killed server
# has dropped it); busier connections are trusted, and a dead one fails its request and is replaced.
PING_AFTER_IDLE_S = 10.0


def _sqlite_pragmas(dbapi_connection, _record) -> None:  # type: ignore[no-untyped-def]
    # Per connection; WAL itself is a property of the file, set once in `get_engine` (switching it on
    # every new connection takes a lock that a busy writer makes each new connection wait for).
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.close()


def _note_checkin(_dbapi_connection, record) -> None:  # type: ignore[no-untyped-def]
    record.info["checked_in_at"] = time.monotonic()


def _ping_if_idle(dbapi_connection, record, _proxy) -> None:  # type: ignore[no-untyped-def]
    idle_since = record.info.get("checked_in_at")
    if idle_since is None or time.monotonic() - idle_since < PING_AFTER_IDLE_S:
        return
    try:
        cursor = dbapi_connection.cursor()
        cursor.execute("SELECT 1")
        cursor.close()
        dbapi_connection.rollback()
    except Exception as error:  # the pool discards this connection and checks out a fresh one
        raise exc.DisconnectionError(str(error)) from error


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
            engine = create_engine(url, pool_size=20, max_overflow=30)
            event.listen(engine, "checkin", _note_checkin)
            event.listen(engine, "checkout", _ping_if_idle)
        _engines[key] = engine
    return _engines[key]


_factories: dict[int, sessionmaker[Session]] = {}


def session_factory(settings: Settings | None = None) -> sessionmaker[Session]:
    """The session factory of this process's engine (cached: building one defines a new class)."""
    engine = get_engine(settings)
    if id(engine) not in _factories:
        _factories[id(engine)] = sessionmaker(engine, expire_on_commit=False)
    return _factories[id(engine)]


_read_factories: dict[int, sessionmaker[Session]] = {}


def read_session_factory(settings: Settings | None = None) -> sessionmaker[Session]:
    """Sessions for requests that only read: autocommit connections, so no transaction is opened or
    rolled back around their queries (two round trips fewer on PostgreSQL). Never write through them:
    each statement would commit on its own, so they refuse to flush."""
    engine = get_engine(settings)
    if id(engine) not in _read_factories:
        factory = sessionmaker(engine.execution_options(isolation_level="AUTOCOMMIT"), expire_on_commit=False)
        event.listen(factory, "before_flush", _refuse_writes)
        _read_factories[id(engine)] = factory
    return _read_factories[id(engine)]


class ReadOnlySessionError(RuntimeError):
    """A write through a read-only (autocommit) session: a handler of a reading method wrote."""


def _refuse_writes(session, _context, _instances) -> None:  # type: ignore[no-untyped-def]
    if session.new or session.dirty or session.deleted:
        raise ReadOnlySessionError(
            "this request's session is read-only; writes need POST, PUT, PATCH or DELETE"
        )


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
