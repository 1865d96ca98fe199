"""The one place that reads ROAR's configuration from the environment.

Every other module receives a :class:`Settings` instance instead of looking at
``os.environ`` itself, so that tests and the CLI can point a whole process at
another database just by building another ``Settings``.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Annotated

import platformdirs
from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

# The most observations one POST /v1/observations may carry, whatever ROAR_API_MAX_ROWS says: the request
# schema's bound (documented in the OpenAPI schema), which the setting can only lower.
MAX_OBSERVATIONS = 100_000


def _default_data_dir() -> Path:
    return Path(platformdirs.user_data_dir("roar", appauthor=False))


def _default_cache_dir() -> Path:
    return Path(platformdirs.user_cache_dir("roar", appauthor=False))


def _default_vendor_dir() -> Path | None:
    """The nearest ``shared/vendor`` beside the clone or one of its parents (a clone at /work/x has /work/shared)."""
    clone = Path(__file__).resolve().parent.parent
    for folder in clone.parents:
        if (folder / "shared" / "vendor").is_dir():
            return folder / "shared" / "vendor"
    return None


def _default_citus_cache_dir() -> Path:
    """The user's cache; as root the machine's (/var/cache/roar): the servers then run as another user, who
    cannot reach into root's home."""
    if os.name == "posix" and os.geteuid() == 0:
        return Path(platformdirs.site_cache_dir("roar", appauthor=False)) / "citus"
    return Path(platformdirs.user_cache_dir("roar", appauthor=False)) / "citus"


class Settings(BaseSettings):
    """ROAR configuration; each field is read from ``ROAR_<FIELD>``.

    Numbers carry their ranges (NaN and infinities refused), so a bad value is a usage error naming the variable,
    not an API that answers 500 or a worker that spins.
    """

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
    database_name: str = Field(
        default="roar",
        description="Database created and used inside the embedded server: 1 to 63 ASCII letters, digits, _ . or - "
        "(checked before anything is created: the name also goes into connection URLs).",
    )
    cache_dir: Path = Field(
        default_factory=_default_cache_dir,
        description="Where ROAR keeps what it can rebuild: a readable copy of WordNet's dict files.",
    )
    wordnet_dir: Path | None = Field(
        default=None,
        description="A folder with WordNet 3.0's dict files (data.noun, index.noun ...). Unset: nltk's downloaded "
        "WordNet, else Debian's wordnet-base in /usr/share/wordnet.",
    )

    citus_vendor_dir: Path | None = Field(
        default_factory=_default_vendor_dir,
        description=(
            "Folder holding Citus's source tarball (citus-<version>.tar.gz) that `roar db cluster start` builds; "
            "default: the nearest shared/vendor beside the clone or one of its parents."
        ),
    )
    citus_cache_dir: Path = Field(
        default_factory=_default_citus_cache_dir,
        description="Where Citus builds are cached (one per source tarball and PostgreSQL build); outside the clone.",
    )

    worker_poll_interval: float = Field(
        gt=0,
        allow_inf_nan=False,
        default=5.0,
        description="Seconds between outbox checks when no notification arrives.",
    )
    worker_debounce: float = Field(
        ge=0,
        allow_inf_nan=False,
        default=0.05,
        description="Seconds to wait after a wake-up so that a burst of inserts makes one refit.",
    )
    worker_claim_timeout: float = Field(
        gt=0,
        allow_inf_nan=False,
        default=30.0,
        description="A claim whose heartbeat is older than this is taken over by another worker.",
    )
    worker_heartbeat: float = Field(
        gt=0, allow_inf_nan=False, default=2.0, description="Seconds between heartbeats of a held claim."
    )
    worker_lock_timeout: float = Field(
        gt=0,
        allow_inf_nan=False,
        default=5.0,
        description="Seconds a refit waits for a lock on a table before it leaves it for later.",
    )
    prediction_cap: int = Field(
        ge=1, default=1_000_000, description="Most absent cells predicted per relation table before top-k per entity."
    )
    prediction_top_k: int = Field(
        ge=1,
        default=50,
        description="Cells kept per row entity beyond prediction_cap (tables not served from factors).",
    )
    prediction_hot_cells: int = Field(
        ge=0,
        default=50_000,
        description="Beyond prediction_cap, roar.action_object materialises the cells of its most observed objects "
        "up to this many; every other cell is answered from the stored factorisation.",
    )
    suggestion_count: int = Field(ge=0, default=50, description="Active-learning suggestions stored per run.")
    worker_fit_delay: float = Field(
        ge=0,
        allow_inf_nan=False,
        default=0.0,
        description="Testing knob: seconds to sleep between fitting and writing a refit.",
    )

    api_host: str = Field(default="127.0.0.1", description="Address `roar api` listens on.")
    api_port: int = Field(ge=0, le=65535, default=8000, description="Port `roar api` listens on.")
    api_workers: int = Field(ge=1, default=1, description="uvicorn worker processes of `roar api`.")
    api_access_log: bool = Field(default=True, description="Log one line per request (`roar api`).")
    api_read_key_required: bool = Field(
        default=False, description="Also require an X-API-Key for reads (writes always need one)."
    )
    api_max_rows: int = Field(
        ge=1,
        le=MAX_OBSERVATIONS,
        default=MAX_OBSERVATIONS,
        description=f"Most observations in one POST /v1/observations (at most {MAX_OBSERVATIONS:,}).",
    )
    api_max_body_bytes: int = Field(ge=1, default=16 * 2**20, description="Largest request body accepted (413 beyond).")
    api_statement_timeout: float = Field(
        gt=0,
        allow_inf_nan=False,
        default=10.0,
        description="Seconds a read of the API may run in the database (422 beyond, saying how to narrow it).",
    )
    api_body_timeout: float = Field(
        gt=0,
        allow_inf_nan=False,
        default=30.0,
        description="Seconds a request body may take to arrive (408 beyond: slow clients hold workers).",
    )
    api_header_timeout: float = Field(
        gt=0,
        allow_inf_nan=False,
        default=10.0,
        description="Seconds a request's line and headers may take to arrive, from the connection's start or a "
        "keep-alive connection's next request (408 and closed beyond: slow clients hold connections).",
    )
    api_keep_alive_timeout: int = Field(
        ge=1, default=5, description="Seconds an idle keep-alive connection is kept open (uvicorn's timeout)."
    )
    api_max_connections: int = Field(
        ge=1,
        default=1000,
        description="Open connections each API process accepts; one more gets 503 and is closed.",
    )
    api_page_limit: int = Field(ge=1, default=1000, description="Largest page a list endpoint returns.")
    api_pool_size: int = Field(ge=1, default=8, description="Database connections held by each API process.")

    read_urls: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description=(
            "libpq URLs of hot standbys of the primary (streaming replication) that `roar api` sends its read-only "
            "endpoints to; writes, API keys and the knowledge cache stay on the primary. A comma-separated list, "
            'or a JSON list (needed when a URL itself holds a comma): ["postgresql://...", ...]. '
            "`roar db replica start` makes a local one and prints its URL."
        ),
    )
    read_max_lag: float = Field(
        gt=0,
        allow_inf_nan=False,
        default=10.0,
        description=(
            "Seconds a standby may be behind the primary and still answer reads; a standby further behind (or "
            "one whose lag cannot be bounded, the primary being unreachable) is skipped for the primary."
        ),
    )
    read_check_interval: float = Field(
        gt=0,
        allow_inf_nan=False,
        default=1.0,
        description="Seconds between checks of the primary's WAL position and of standbys out of use (to reinstate).",
    )

    @field_validator("database_name")
    @classmethod
    def _plain_name(cls, value: str) -> str:
        """A name PostgreSQL takes unquoted in spirit and a URL carries as it is: refused before anything is made."""
        if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,62}", value):
            raise ValueError(
                f"must be 1 to 63 ASCII letters, digits, _ . or - (not starting with . or -), got {value!r}"
            )
        return value

    @field_validator("database_url", "client_url", "learner_url", "wordnet_dir", "citus_vendor_dir", mode="before")
    @classmethod
    def _empty_is_unset(cls, value: object) -> object:
        """``ROAR_WORDNET_DIR=`` (set to nothing) is unset, as a shell user means it, not the current folder."""
        return None if isinstance(value, str) and not value.strip() else value

    @field_validator("read_urls", mode="before")
    @classmethod
    def _url_list(cls, value: object) -> object:
        """ROAR_READ_URLS as an environment variable: a JSON list, or URLs separated by commas."""
        if not isinstance(value, str):
            return value
        text = value.strip()
        if text.startswith("["):
            try:
                return json.loads(text)
            except json.JSONDecodeError as exc:
                raise ValueError(f"a value starting with '[' must be a JSON list of URLs ({exc})") from exc
        return [part.strip() for part in text.split(",") if part.strip()]

    @property
    def embedded(self) -> bool:
        """True when ROAR manages its own PostgreSQL (no ROAR_DATABASE_URL given)."""
        return self.database_url is None

    @property
    def pgdata(self) -> Path:
        return self.data_dir / "pgdata"
