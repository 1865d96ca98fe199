"""The one place that reads ROAR's configuration from the environment.

Every other module receives a :class:`Settings` instance instead of looking at
``os.environ`` itself, so that tests and the CLI can point a whole process at
another database just by building another ``Settings``.
"""

from __future__ import annotations

from pathlib import Path

import platformdirs
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def _default_data_dir() -> Path:
    return Path(platformdirs.user_data_dir("roar", appauthor=False))


class Settings(BaseSettings):
    """ROAR configuration; each field is read from ``ROAR_<FIELD>``."""

    model_config = SettingsConfigDict(env_prefix="ROAR_", extra="ignore")

    database_url: str | None = Field(
        default=None,
        description=(
            "libpq URL of an existing PostgreSQL (owner/admin account). "
            "Unset: ROAR runs its own embedded PostgreSQL under data_dir."
        ),
    )
    client_url: str | None = Field(
        default=None,
        description="URL used for roar_client connections; default: database_url as roar_client.",
    )
    learner_url: str | None = Field(
        default=None,
        description="URL used for roar_learner connections; default: database_url as roar_learner.",
    )
    data_dir: Path = Field(
        default_factory=_default_data_dir,
        description="Where the embedded PostgreSQL keeps its data directory.",
    )
    database_name: str = Field(default="roar", description="Database created and used inside the embedded server.")

    @property
    def embedded(self) -> bool:
        """True when ROAR manages its own PostgreSQL (no ROAR_DATABASE_URL given)."""
        return self.database_url is None

    @property
    def pgdata(self) -> Path:
        return self.data_dir / "pgdata"
