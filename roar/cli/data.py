"""Knowledge in and out: `roar import`, `roar export`, `roar seed`, `roar status`, `roar suggest`, `roar models`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from roar.cli.common import ensure_migrated, err, fail, load_settings, out, shown
from roar.db import catalog
from roar.db import connect as dbconnect
from roar.db.importer import TARGETS, ImportRejected, import_file, unreadable
from roar.settings import Settings


def import_command(
    file: Annotated[Path, typer.Argument(help="CSV or TSV file; the header names the columns. Or: domain.")],
    problem: Annotated[
        Path | None, typer.Argument(help="With `roar import domain`: a problem file in PKS notation.")
    ] = None,
    into: Annotated[
        str | None, typer.Option("--into", help=f"Target table (required for a file): {', '.join(TARGETS)}.")
    ] = None,
    source: Annotated[
        str,
        typer.Option(
            "--source",
            help="Provenance of rows whose file has no source column (a source column in the file wins): "
            "observed, mined, planner or sim.",
        ),
    ] = "observed",
    objects: Annotated[
        str | None,
        typer.Option("--objects", help="With `roar import wordnet`: the objects to look up (default: all ROAR knows)."),
    ] = None,
) -> None:
    """Import a CSV/TSV file in one transaction: any bad row rejects the whole file.

    An empty field is NULL (a cell for the learner to fill). Columns for
    action_object: action, role (or preposition), object, relation, confidence
    (or score), predicate. object_feature: object, feature, relation or value,
    confidence. interaction: action, object, other_object, effect, confidence,
    and any further numeric columns (kept in details).

    `roar import domain PROBLEM` instead stores a planning problem's affordance
    facts (K(cutWith(knife)), K(!cutObj(spoon)) ...) as observations with
    source 'planner', through the predicate mapping in roar.predicate.

    `roar import wordnet [--objects courgette,peach]` stores each object's
    WordNet categories (its noun sense, chosen by the kitchen context, and every
    category above it) in roar.object_category, source 'wordnet'.
    """
    settings = load_settings()
    if str(file) == "wordnet":
        return _import_wordnet(settings, objects)
    if objects is not None:
        raise fail("--objects is for `roar import wordnet`", 2)
    if str(file) == "domain":
        return _import_domain(settings, problem)
    if problem is not None:
        raise fail(f"unexpected argument {problem} (did you mean `roar import domain {problem}`?)", 2)
    if into is None:
        raise fail("--into is required: action_object, object_feature or interaction", 2)
    into = into.removeprefix("roar.")
    if into not in TARGETS:
        raise fail(f"unknown table '{into}' (choose {', '.join(TARGETS)})", 2)
    why = unreadable(file)
    if why is not None:
        raise fail(f"{why}: {file}" if why == "no such file" else f"{file} {why}", 2)
    ensure_migrated(settings)
    size = file.stat().st_size
    with (
        dbconnect.connect(settings, "client") as conn,
        Progress(
            TextColumn("importing"),
            BarColumn(),
            DownloadColumn(),
            TimeRemainingColumn(),
            console=err,
            transient=True,
            disable=size < 1_000_000,
        ) as bar,
    ):
        task = bar.add_task("import", total=size)
        try:
            result = import_file(conn, file, into, source, lambda done: bar.update(task, completed=done))
        except ImportRejected as exc:
            raise fail(str(exc)) from exc
        except ValueError as exc:
            raise fail(str(exc), 2) from exc
    unchanged = "" if result.changed is None or result.changed >= result.rows else (
        "; nothing changed: the table held them as they are" if result.changed == 0
        else f"; {result.changed} changed, the others were held as they are")  # fmt: skip
    out.print(f"imported {_count(result.rows, 'row')} into {result.table}{unchanged}")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _import_wordnet(settings: Settings, spec: str | None) -> None:
    """WordNet's categories of the named objects (or every object ROAR knows), in one transaction."""
    from roar import lexicon
    from roar.db import categories

    try:
        root = lexicon.locate(settings.wordnet_dir, settings.cache_dir)
    except lexicon.WordNetMissing as exc:
        raise fail(str(exc), 1) from exc
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        names = categories.cleaned_names(conn, spec.split(",")) if spec is not None else []
        if spec is not None and not names:
            raise fail(f"--objects names no object ({spec!r}): give names separated by commas", 2)
        names = names or categories.object_names(conn)
        if not names:
            raise fail("no objects to look up: ROAR knows none yet (`roar seed`), or name them with --objects", 2)
        err.print(f"reading WordNet from {root} ...")
        words = lexicon.Lexicon(root)
        readings, unknown = lexicon.read_all(words, names)
        stored = categories.store(conn, readings, "wordnet")
        known = [n for n in categories.object_names(conn) if n not in set(unknown)] if unknown else []
    for r in readings:
        out.print(f"  {r.name}: {r.sense} ({r.note})", markup=False, highlight=False)
    out.print(f"{len(readings)} object(s) categorised ({stored.objects} new readings, {stored.edges} new is-a edges) "
              "in roar.object_category; the relation tables learn again with them at the worker's next refit "
              "(`roar worker`, or `roar worker --once`)")  # fmt: skip
    if unknown:  # a typo of a stored object gets its did-you-mean, as `roar plan --scene` gives it
        shown = [f"{n} (did you mean {' or '.join(close)}?)" if (close := lexicon.close_names(n, known, words)) else n
                 for n in unknown]  # fmt: skip
        out.print(f"not in WordNet as nouns: {', '.join(shown)}", markup=False)


def _import_domain(settings: Settings, problem: Path | None) -> None:
    from roar.db.seed import import_planner_facts
    from roar.planning.language import PlanningSyntaxError, load_problem

    if problem is None:
        raise fail("usage: roar import domain PROBLEM_FILE", 2)
    if not problem.is_file():
        raise fail(f"no such file: {problem}", 2)
    try:
        task = load_problem(problem)
    except PlanningSyntaxError as exc:
        raise fail(str(exc), 2) from exc
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        try:
            result = import_planner_facts(conn, task.name, task.init)
        except (ImportRejected, ValueError) as exc:
            raise fail(str(exc)) from exc
    out.print(f"imported {result.rows} affordance facts of {shown(task.name)} into {result.table} (source planner)")


def export_command(
    table: Annotated[str, typer.Option("--table", help="Table or view, e.g. affordance or roar.interaction.")],
    file: Annotated[Path, typer.Argument(help="Output file (.tsv for tab-separated, else CSV).")],
    observed_only: Annotated[
        bool,
        typer.Option("--observed-only", help="Observations only, in the columns `roar import` takes back."),
    ] = False,
) -> None:
    """Write a table or view to a CSV/TSV file with a header row (as roar_client sees it)."""
    import psycopg

    if not file.name:
        raise fail("give the file to write, e.g. affordance.csv", 2)
    if not file.parent.is_dir():
        raise fail(f"no such directory: {file.parent}", 2)
    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        try:
            rows = catalog.export_table(conn, table, file, observed_only)
        except ValueError as exc:
            raise fail(str(exc), 2) from exc
        except psycopg.errors.InsufficientPrivilege as exc:
            raise fail(f"roar_client may not read {table}: {exc.diag.message_primary}", 2) from exc
        except psycopg.Error as exc:  # an index, a composite type, a.b.c.d: what PostgreSQL says of it
            raise fail(f"cannot export {table}: {exc.diag.message_primary or exc}", 2) from exc
        except UnicodeError:
            raise fail("the table name is not valid text (UTF-8)", 2) from None
        except OSError as exc:
            raise fail(f"cannot write {file}: {exc.strerror}", 2) from exc
    out.print(f"exported {_count(rows, 'row')} to {shown(file)}")


def status_command() -> None:
    """Observed, predicted and missing (NULL) cells per knowledge table.

    Also how many observations executed plans wrote (roar.execution_step), and
    each table's last run.
    """
    from roar.db.execution import observations_from_execution

    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        counts = catalog.table_counts(conn)
        fresh = {r[0]: r[1:] for r in catalog.freshness(conn)}
        executed = observations_from_execution(conn)
        running = catalog.running_refits(conn)
    rows = []
    for row in counts:
        pending, last = fresh.get(row.table, (0, None))
        executed_rows = min(executed.get(row.table, 0), row.observed)
        rows.append([row.table, row.observed, executed_rows, row.predicted, row.missing, pending, _when(last)])
    for name, (pending, last) in fresh.items():
        if name not in {r.table for r in counts}:
            rows.append([f"{name} (watched)", "", "", "", "", pending, _when(last)])
    _print_counts(rows)
    if any(name not in {r.table for r in counts} for name in fresh):
        out.print("watched tables: their cells are counted in the tables themselves (see docs/worker.md)")
    for table, started in running.items():  # a selection over a large table takes minutes: say it is under way
        out.print(f"{table}: a refit is running since {_when(started)} (the worker logs each candidate it tries)",
                  soft_wrap=False)  # fmt: skip
    out.print(
        "executed: written by executed plan steps; pending: changes no finished refit covers yet", soft_wrap=False
    )


STATUS_COLUMNS = ("table", "observed", "executed", "predicted", "missing", "pending", "last run")


def _when(finished: str | None) -> str:
    """A run's finishing time as short as it can be read: the time of day when today, else the date."""
    if finished is None:
        return "never"
    from datetime import datetime

    at = datetime.fromisoformat(finished).astimezone()
    return at.strftime("%H:%M:%S") if at.date() == datetime.now().astimezone().date() else at.strftime("%Y-%m-%d")


def _print_counts(rows: list[list]) -> None:
    """One line per table when the terminal is wide enough for every column, else one block per table.

    Table names are never cut or wrapped: a name is what a user types next.
    """
    from rich import box
    from rich.text import Text

    table = Table(*STATUS_COLUMNS, box=box.SIMPLE_HEAD, padding=(0, 0), pad_edge=False, collapse_padding=True)
    for column in table.columns[1:6]:
        column.justify = "right"
    for column in table.columns:
        column.no_wrap = True
    for row in rows:
        table.add_row(*(Text(str(cell)) for cell in row))  # names come from the database: never markup
    widths = [max(len(str(r[i])) for r in [STATUS_COLUMNS, *rows]) for i in range(len(STATUS_COLUMNS))]
    if sum(widths) + len(widths) + 1 <= out.width:  # one space between columns and at each edge
        out.print(table)
        return
    for row in rows:
        out.print(Text(str(row[0]), style="bold"), highlight=False)
        for label, value in zip(STATUS_COLUMNS[1:], row[1:], strict=True):
            if value != "":
                out.print(f"  {label:<9} {value}", highlight=False)


def suggest_command(
    table: Annotated[
        str | None, typer.Option("--table", help="e.g. interaction or demo.object_object_feature; default: every one")
    ] = None,
    n: Annotated[int, typer.Option("-n", help="How many suggestions per table.", min=1)] = 10,
) -> None:
    """The untried cells the latest run is least sure about: what to try next."""
    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        names = catalog.learned_tables(conn) if table is None else [_learned(conn, table)]
        listed = {name: catalog.suggestions_of(conn, name, n) for name in names}
        ran = {name: bool(catalog.recent_runs(conn, name, 1)) for name in names}
    for name, rows in listed.items():
        if not rows:
            why = "no run yet: `roar worker --once`" if not ran[name] else "its latest run left no untried cell"
            out.print(f"no suggestions for {shown(name)} ({why})")
            continue
        view = Table("rank", "cell", "predicted", "confidence", title=f"least certain untried cells of {shown(name)}")
        for rank, cell, predicted, confidence in rows:
            named = ", ".join(f"{k}={'NULL' if v is None else v}" for k, v in cell.items())
            view.add_row(str(rank), shown(named), shown(predicted), f"{confidence:.2f}")
        out.print(view)


def _learned(conn, table: str) -> str:
    name = catalog.learned_table(conn, table)
    if name is None:
        raise fail(f"ROAR does not learn {table} (the tables it does: SELECT table_name FROM roar.refit_job)", 2)
    return name


def models_command(
    table: Annotated[str | None, typer.Option("--table", help="Only this table, e.g. roar.interaction.")] = None,
    limit: Annotated[int, typer.Option("-n", min=1, help="How many runs, newest first.")] = 3,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Also draw the newest run's reliability diagram into this PNG.")
    ] = None,
) -> None:
    """The learner runs, newest first, with every candidate's scores and the one chosen.

    Every candidate's cross-validated accuracy, log loss and calibration error,
    the chosen one marked. The same records as GET /v1/models.
    """
    from roar.reports import model_selection_tables, reliability_diagram, run_notes

    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        name = None if table is None else _learned(conn, table)
        runs = catalog.recent_runs(conn, name, limit)
        counts = catalog.table_counts(conn)
    if not runs:
        if not any(c.observed for c in counts):
            out.print("no learner run yet, and nothing to learn from: store observations first (e.g. `roar seed`)")
        else:
            out.print("no learner run yet: run `roar worker --once`")
        return
    for run, run_table, learner, status, finished, rows, cells, metrics in runs:
        when = f"{finished:%Y-%m-%d %H:%M:%S}" if finished else "-"
        out.print(f"[bold]run {run}[/] {shown(run_table)}: {status}, {shown(learner)}, {rows or 0} cells trained on, "
                  f"{cells or 0} predicted, {when}", highlight=False)  # fmt: skip
        for note in run_notes(metrics):
            out.print(f"  {note}", markup=False, highlight=False)  # the error echoes a client's code and data
        for view in model_selection_tables(metrics):
            out.print(view)
    if plot is not None:
        drawn = next((r for r in runs if reliability_diagram(r[7], plot, f"run {r[0]} ({r[1]})")), None)
        if drawn is None:
            raise fail("none of these runs recorded reliability bins (tables too small to cross-validate?)")
        out.print(f"reliability diagram of run {drawn[0]} written to {shown(plot)}")


def seed_command() -> None:
    """Load the knowledge shipped in roar/data (idempotent).

    Table 3.1, the web-mined sample, the salad's predicates, the salad recipe's
    affordance facts, common-sense negatives and the objects' WordNet
    categories (shipped: no WordNet needed). Re-running it restores the
    shipped rows, also one you edited in place; store your corrections as rows
    of another source to keep them.

    Afterwards `roar plan salad` plans Figure 3.7, and `roar worker --once` fills the NULL cells.
    """
    from roar.seeding import SHIPPED, load_shipped_knowledge

    settings = load_settings()
    ensure_migrated(settings)
    with dbconnect.connect(settings, "client") as conn:
        for what, result in zip(SHIPPED, load_shipped_knowledge(conn), strict=True):
            out.print(f"{what}: {_count(result.rows, 'row')} in {result.table}")
    out.print("and the salad's planning predicates (roar/data/salad_predicates.tsv) in roar.predicate")
