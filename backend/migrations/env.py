"""Alembic environment: runs the migrations against the URL `backend.db.migrate` passes in (or the
settings' URL when alembic is run by hand)."""

from __future__ import annotations

from alembic import context
from sqlalchemy import create_engine

from backend.core.config import get_settings
from backend.models import Base

config = context.config
url = config.attributes.get("database_url") or get_settings().resolved_database_url

if context.is_offline_mode():
    context.configure(url=url, target_metadata=Base.metadata, literal_binds=True)
    with context.begin_transaction():
        context.run_migrations()
else:
    engine = create_engine(url)
    with engine.connect() as connection:
        # SQLite cannot ALTER most things in place; batch mode recreates tables when needed.
        context.configure(
            connection=connection,
            target_metadata=Base.metadata,
            render_as_batch=connection.dialect.name == "sqlite",
        )
        with context.begin_transaction():
            context.run_migrations()
    engine.dispose()
