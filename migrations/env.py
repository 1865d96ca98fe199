"""Alembic environment for ROAR.

``roar migrate`` passes an open SQLAlchemy connection in ``config.attributes``;
the plain ``alembic`` CLI may be used too, with ``-x url=postgresql://...``.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import create_engine

config = context.config


def _run(connection) -> None:
    context.configure(connection=connection)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    url = context.get_x_argument(as_dictionary=True).get("url")
    if not url:
        raise SystemExit("pass the database with: alembic -x url=postgresql://... upgrade head")
    engine = create_engine(url.replace("postgresql://", "postgresql+psycopg://", 1))
    with engine.connect() as conn:
        _run(conn)


if context.is_offline_mode():
    raise SystemExit("ROAR migrations need a live database (no offline mode)")
run_migrations_online()
