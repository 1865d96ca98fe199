"""API keys for the REST interface, and the index its lookups need.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13

A key is ``roar_<id>_<secret>``; only the SHA-256 of the secret is stored
(the secret has 256 bits of entropy, so a plain hash is enough -- there is
nothing to brute-force). The API connects as roar_client and may not read
the table; ``roar.api_key_digest(id)`` hands it the digest of one live key,
which the API compares with ``hmac.compare_digest`` (constant time).

``action_object (object, action, role)`` replaces the index on ``object``
alone: a replacement query asks for a few actions of 50 objects, and the
wider index halves its time (the unique constraint leads with action).
"""

from __future__ import annotations

from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

UPGRADE = """
SET LOCAL ROLE roar_owner;

CREATE TABLE roar.api_key (
    id            text PRIMARY KEY CONSTRAINT api_key_id_format CHECK (id ~ '^[0-9a-f]{12}$'),
    name          text NOT NULL CONSTRAINT api_key_name_nonempty CHECK (btrim(name) <> ''),
    secret_sha256 bytea NOT NULL CONSTRAINT api_key_digest_length CHECK (length(secret_sha256) = 32),
    created_at    timestamptz NOT NULL DEFAULT now(),
    revoked_at    timestamptz
);
COMMENT ON TABLE roar.api_key IS 'REST API keys: id, label, SHA-256 of the secret; revoked keys stay for the record.';

CREATE FUNCTION roar.api_key_digest(key_id text) RETURNS bytea
LANGUAGE sql STABLE SECURITY DEFINER SET search_path = pg_catalog, pg_temp AS $$
    SELECT secret_sha256 FROM roar.api_key WHERE id = key_id AND revoked_at IS NULL
$$;
COMMENT ON FUNCTION roar.api_key_digest(text) IS 'Digest of a live key, for a constant-time comparison by the API.';
REVOKE ALL ON FUNCTION roar.api_key_digest(text) FROM PUBLIC;

CREATE INDEX action_object_lookup ON roar.action_object (object, action, role);
DROP INDEX roar.action_object_object;
GRANT EXECUTE ON FUNCTION roar.api_key_digest(text) TO roar_client;

RESET ROLE;
-- the API's health check tells whether migrations are current; alembic_version belongs to whoever migrates
GRANT SELECT ON alembic_version TO roar_client;
"""

DOWNGRADE = """
REVOKE SELECT ON alembic_version FROM roar_client;
SET LOCAL ROLE roar_owner;
CREATE INDEX action_object_object ON roar.action_object (object);
DROP INDEX roar.action_object_lookup;
DROP FUNCTION roar.api_key_digest(text);
DROP TABLE roar.api_key;
RESET ROLE;
"""


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def upgrade() -> None:
    _execute(UPGRADE)


def downgrade() -> None:
    _execute(DOWNGRADE)
