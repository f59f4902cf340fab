"""Apply the Alembic migrations programmatically (the service does this at start-up)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, inspect

import gspr_migrations

#: the ``gspr_migrations`` package (the repository's top-level migrations/ folder, installed under that name and
#: shipped with the wheel, so no alembic.ini is needed at run time)
MIGRATIONS_DIR = Path(gspr_migrations.__file__).resolve().parent


def alembic_config() -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Bring the database to ``revision``; a no-op when it is already there."""
    cfg = alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)


def has_table(engine: Engine, name: str) -> bool:
    return inspect(engine).has_table(name)
