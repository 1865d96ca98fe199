"""`roar db cluster ...`: a local Citus cluster (a coordinator and workers) for development and tests."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from roar.cli.common import err, fail, load_settings, out
from roar.db import cluster

cluster_app = typer.Typer(
    rich_markup_mode=None,
    no_args_is_help=True,
    help=(
        "A local Citus cluster: a coordinator and workers on this machine, to run ROAR distributed.\n\n"
        "`start` builds Citus from its source tarball (ROAR_CITUS_VENDOR_DIR, by default a shared/vendor folder "
        "beside the clone) against the embedded PostgreSQL, once per machine (cached in ROAR_CITUS_CACHE_DIR), "
        "then starts the nodes in ROAR_DATA_DIR/citus and prints the coordinator's URL: put it in "
        "ROAR_DATABASE_URL and run `roar migrate`, which also distributes the tables (docs/scaling.md). The nodes "
        "keep running after the command exits; `stop` stops them."
    ),
)


def _progress() -> tuple[Progress, cluster.Progress]:
    """A progress line on stderr for the build (which takes a minute on an idle machine, far more on a busy one)."""
    bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                   TimeElapsedColumn(), console=err, transient=True)  # fmt: skip
    task = bar.add_task("Citus", total=1.0)

    def report(what: str, fraction: float | None) -> None:
        if fraction is None:
            err.print(what)
        bar.update(task, description=what, completed=fraction or 0.0)

    return bar, report


@cluster_app.command("start")
def cluster_start(
    workers: Annotated[
        int, typer.Option("--workers", min=1, max=16, help="Workers to run (more than the cluster has adds them).")
    ] = 2,
) -> None:
    """Build Citus if needed, start the coordinator and the workers, and print the coordinator's URL (last line)."""
    settings = load_settings()
    bar, report = _progress()
    try:
        if cluster.cached_build(settings) is None:
            err.print("building Citus from its source (once per machine; about a minute on an idle 2-core machine)")
        with bar:
            made = cluster.start(settings, workers, report)
    except cluster.ClusterError as exc:
        raise fail(str(exc)) from exc
    grown = len(made.workers) > workers
    err.print(f"Citus running: a coordinator and {len(made.workers)} worker(s), data in {made.root}"
              + (" (the cluster had more workers than asked; all run)" if grown else ""))  # fmt: skip
    err.print("use it: export ROAR_DATABASE_URL=<the URL below>; roar migrate")
    print(made.url(settings.database_name))


@cluster_app.command("stop")
def cluster_stop() -> None:
    """Stop every node of the local cluster (its data stays: `start` runs it again)."""
    stopped = cluster.stop(load_settings())
    out.print(f"stopped: {', '.join(stopped)}" if stopped else "not running")


@cluster_app.command("status")
def cluster_status() -> None:
    """Each node: running or not, its port, whether the coordinator knows it, and the shards it holds."""
    settings = load_settings()
    found = cluster.report(settings)
    if found is None:
        out.print(f"no local cluster in {cluster.root(settings)}: `roar db cluster start` makes one")
        raise typer.Exit(3)
    made, version, nodes = found
    table = Table("node", "port", "state", "registered", "shard placements")
    for node in nodes:
        registered = "-" if node.registered is None else ("yes" if node.registered else "no")
        table.add_row(node.node.name, str(node.node.port), "running" if node.node.running else "stopped", registered,
                      "-" if node.shards is None else str(node.shards))  # fmt: skip
    out.print(table)
    out.print(version or "the coordinator is not running: `roar db cluster start`")
    out.print(made.url(settings.database_name), highlight=False)
    if not all(n.node.running for n in nodes):
        raise typer.Exit(3)
