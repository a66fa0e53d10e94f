"""Alembic environment: online migrations through app.db.make_engine, so SQLite gets the same
pragmas and BEGIN IMMEDIATE as the service.  The URL is the config's ``sqlalchemy.url`` when the
service set one (app.db.alembic_config), else SEP_DATABASE_URL, else alembic.ini's value."""

from __future__ import annotations

import os

from alembic import context

from app.db import make_engine
from app.models import Base

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    if config.config_file_name is None:
        return config.get_main_option("sqlalchemy.url") or ""
    return os.environ.get("SEP_DATABASE_URL") or config.get_main_option("sqlalchemy.url") or ""


def run_migrations_offline() -> None:
    context.configure(url=_url(), target_metadata=target_metadata, literal_binds=True,
                      render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine = make_engine(_url())
    try:
        with engine.connect() as connection:
            context.configure(connection=connection, target_metadata=target_metadata,
                              render_as_batch=True)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
