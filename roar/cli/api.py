"""`roar api` and `roar apikey ...`: the REST API and its keys."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from roar import shutdown
from roar.cli.common import ensure_migrated, err, fail, load_settings, out, shown
from roar.cli.groups import FullHelpGroup
from roar.db import connect as dbconnect

apikey_app = typer.Typer(
    cls=FullHelpGroup,
    rich_markup_mode=None,
    help="Create, list and revoke API keys (writes through the REST API need one).",
)


def api_command(
    host: Annotated[str | None, typer.Option("--host", help="Listen address (default ROAR_API_HOST).")] = None,
    port: Annotated[int | None, typer.Option("--port", help="Port (default ROAR_API_PORT, 8000).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", min=1, help="Processes (ROAR_API_WORKERS).")] = None,
) -> None:
    """Serve the REST API (FastAPI + uvicorn); OpenAPI docs at /docs.

    With several workers on Linux, each process has its own listening socket
    (SO_REUSEPORT), so the kernel spreads connections evenly over them.
    """
    from roar.api import ports
    from roar.api import workers as api_workers
    from roar.api.protocol import uvicorn_options

    settings = load_settings()
    host, port = host or settings.api_host, port or settings.api_port
    try:
        ports.check(host, port)  # before anything else, and above all before the banner
    except ports.PortInUse as exc:
        raise fail(exc.strerror or str(exc), 1) from exc
    except OSError as exc:
        raise fail(f"cannot listen on {host}:{port}: {exc.strerror or exc}", 1) from exc
    ensure_migrated(settings)
    if shutdown.requested.is_set():
        return  # stopped while starting
    out.print(f"ROAR API on http://{host}:{port}/v1  (docs: http://{host}:{port}/docs)")
    if settings.read_urls:
        out.print(f"read-only endpoints from {len(settings.read_urls)} standby(s) of ROAR_READ_URLS, the primary "
                  "when none is usable (docs/api.md, Read replicas)")  # fmt: skip
    try:
        api_workers.serve(host, port, workers or settings.api_workers, access_log=settings.api_access_log,
                          limits=uvicorn_options(settings))  # fmt: skip
    except OSError as exc:
        raise fail(f"cannot listen on {host}:{port}: {exc.strerror or exc}", 1) from exc
    except ValueError as exc:
        raise fail(str(exc), 2) from exc


@apikey_app.command("create")
def apikey_create(name: Annotated[str, typer.Option("--name", help="Who or what the key is for.")]) -> None:
    """Create a key; it is printed once, as the last line, and stored only as a digest."""
    from roar.db import apikeys

    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "owner") as conn:
        try:
            key = apikeys.create(conn, name)
        except ValueError as exc:
            raise fail(str(exc), 2) from exc
    err.print(f"created API key for '{shown(name)}'; send it as the X-API-Key header. It is not shown again:")
    print(key)


@apikey_app.command("list")
def apikey_list() -> None:
    """List keys (id, name, created, revoked); secrets are never shown."""
    from roar.db import apikeys

    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "owner") as conn:
        keys = apikeys.list_keys(conn)
    view = Table("id", "name", "created", "revoked", title="API keys")
    for key in keys:
        view.add_row(key.id, shown(key.name), f"{key.created_at:%Y-%m-%d %H:%M}", f"{key.revoked_at or ''}")
    out.print(view)


@apikey_app.command("revoke")
def apikey_revoke(
    key_id: Annotated[str, typer.Argument(help="The key's id (the 12 hex digits after roar_), or the whole key.")],
) -> None:
    """Revoke a key: requests with it get 403 from now on."""
    from roar.db import apikeys

    parsed = apikeys.key_id_of(key_id)
    if parsed is None:  # never echoed: it may be a mistyped secret
        raise fail("not a key id nor a key: give the 12 hex digits after roar_ (see `roar apikey list`), or the "
                   "whole key", 2)  # fmt: skip
    key_id, secret = parsed
    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "owner") as conn:
        if not apikeys.revoke(conn, key_id, secret):
            whose = " with that secret" if secret else ""
            raise fail(f"no live key with id '{key_id}'{whose}", 2)
    out.print(f"revoked {key_id}")
