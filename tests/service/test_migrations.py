"""Alembic migrations: on a fresh SQLite file and a fresh PostgreSQL schema they build exactly the
schema the models describe (autogenerate finds nothing to add), and downgrade back to empty."""

from __future__ import annotations

from pathlib import Path

import pytest
from alembic import command
from alembic.config import Config
from sqlalchemy import create_engine, inspect

from backend.db import MIGRATIONS_DIR
from backend.models import Base
from tests.service.stack import drop_schema, postgres_schema


@pytest.mark.parametrize("database", ["sqlite", "postgresql"])
def test_migrations_match_models_and_reverse(database: str, tmp_path: Path) -> None:
    schema = None
    if database == "sqlite":
        url = f"sqlite:///{tmp_path / 'm.db'}"
    else:
        schema, url = postgres_schema()
    try:
        config = Config()
        config.set_main_option("script_location", str(MIGRATIONS_DIR))
        config.attributes["database_url"] = url
        command.upgrade(config, "head")
        engine = create_engine(url)
        assert set(inspect(engine).get_table_names()) == set(Base.metadata.tables) | {"alembic_version"}
        command.check(config)  # raises when the models and the migrated schema differ
        command.downgrade(config, "base")
        assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
        engine.dispose()
    finally:
        if schema:
            drop_schema(schema)
