"""Bulk import of CSV/TSV files and in-memory records into ROAR's knowledge tables, all or nothing.

The file is streamed with COPY into a temporary staging table (every column as
text, plus the line number), in chunks of about a MiB that go to the server as
they are read: a chunk PostgreSQL's CSV parser reads exactly as Python's csv
module would (no quotes, no carriage returns, no NUL, UTF-8, the header's
number of fields on every line) is sent as bytes; from the first chunk that is
not, the rows are parsed in Python, which names the line of any problem. One
statement then trims every cell, undoes the export's spreadsheet guard and
cleans every name. The staged rows go to the table's merge function
(``roar.merge_*``, migration 0004), which applies the database's rules to the
whole batch and upserts it -- all in one transaction. Only when the database
refuses the batch does the importer ask, set-wise, which lines broke which
rule, so a file with any bad row is rejected whole, with line numbers and
reasons, and nothing is written.
Re-importing a file is idempotent: a (cell, source) pair is one row, so a
second import updates the values instead of duplicating them.

Records that their producer has already validated (the REST API's pydantic
models) may skip the staging: :func:`merge_records` sends them to the merge
function in one round trip, and the staged path then only diagnoses a batch
the database refused.
"""

from __future__ import annotations

import abc
import csv
import io
import re
import stat
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple, Protocol

import psycopg
from psycopg import sql
from psycopg.types.json import Jsonb

from roar.db.connect import scalar
from roar.db.spreadsheet import unguarded
from roar.tables import SOURCE, SPECS, Column, TableSpec
from roar.vocabulary import OBSERVATION_SOURCES

IDENTIFIER = re.compile(r"^[a-z_][a-z0-9_]*$")  # extra columns become details keys and SQL identifiers
# normalised when staged: every name column of every kind (roar.tables)
NAME_COLUMNS = tuple(dict.fromkeys(c.name for spec in SPECS.values() for c in spec.names))
MAX_REPORTED_ERRORS = 20
# what Python's str.strip() takes off a cell (every character for which str.isspace() holds)
WHITESPACE = (
    "\t\n\x0b\x0c\r\x1c\x1d\x1e\x1f \x85\xa0\u1680\u2000\u2001\u2002\u2003\u2004\u2005\u2006"
    "\u2007\u2008\u2009\u200a\u2028\u2029\u202f\u205f\u3000"
)
CHUNK = 2**20  # bytes a COPY of the file sends at once (at most a line limit: see _chunks)


@dataclass(frozen=True)
class Target:
    """How a file maps onto one knowledge table: its spec's columns, and what a file may say besides.

    ``inputs``: columns a file may have that the table does not (``score``: a relation and its confidence in
    one number; ``predicate``: a planning predicate's name for the cell); ``aliases``: other names of a column.
    """

    spec: TableSpec
    inputs: tuple[str, ...] = ()
    aliases: dict[str, str] = field(default_factory=dict)

    @property
    def table(self) -> str:
        return self.spec.kind

    @property
    def columns(self) -> tuple[str, ...]:
        spec = self.spec
        return (*spec.key_names, *spec.value_names, "confidence", *self.inputs, *(c.name for c in spec.measurements))

    @property
    def required(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.spec.keys if not k.nullable)

    @property
    def extras_to_details(self) -> bool:
        """A table that keeps measurements takes a file's further numeric columns into them (``details``)."""
        return "details" in (c.name for c in self.spec.measurements)


TARGETS: dict[str, Target] = {
    "action_object": Target(SPECS["action_object"], inputs=("score", "predicate"), aliases={"preposition": "role"}),
    "object_feature": Target(SPECS["object_feature"]),
    "interaction": Target(SPECS["interaction"]),
}


class ImportRejected(ValueError):
    """The file was rejected; nothing was written. ``errors`` holds (line, reason) pairs."""

    def __init__(self, path: Path, errors: list[tuple[int, str]], more: int = 0) -> None:
        self.path = path
        self.errors = errors
        self.more = more
        lines = [f"{path}:{line}: {reason}" if line else f"{path}: {reason}" for line, reason in errors]
        if more:
            lines.append(f"... and {more} more problem(s)")
        super().__init__("import rejected, nothing written:\n" + "\n".join(lines))


@dataclass(frozen=True)
class ImportResult:
    table: str
    rows: int
    changed: int | None = None  # of them, cells the table did not hold as they are (None: not counted)


class Loaded(NamedTuple):
    """What one staged load stored: the rows given, and of them the cells that changed (the merge's count)."""

    rows: int
    changed: int


def _delimiter(path: Path, first_line: str) -> str:
    if path.suffix.lower() == ".tsv" or "\t" in first_line:
        return "\t"
    return ","


def _header(path: Path, raw: list[str], target: Target) -> tuple[list[str], list[str]]:
    """Return (staging columns, extra detail columns) for a file header."""
    names = [target.aliases.get(name.strip().lower(), name.strip().lower()) for name in raw]
    problems: list[tuple[int, str]] = []
    if len(set(names)) != len(names):
        problems.append((1, f"duplicate column names in header: {raw}"))
    known = [n for n in names if n in target.columns or n == "source"]
    extras = [n for n in names if n not in known]
    bad_names = [n for n in extras if not IDENTIFIER.match(n)]
    if bad_names:
        problems.append((1, f"column names must be letters, digits and _: {', '.join(bad_names)}"))
    if extras and not target.extras_to_details:
        allowed = ", ".join((*target.columns, "source", *target.aliases))
        problems.append((1, f"unknown column(s) {', '.join(extras)}; allowed: {allowed}"))
    for needed in target.required:
        if needed not in names:
            problems.append((1, f"missing required column '{needed}'"))
    if "score" in names and ({"relation", "confidence"} & set(names)):
        problems.append((1, "use either 'score' or 'relation'/'confidence', not both"))
    if problems:
        raise ImportRejected(path, problems)
    return names, extras


def _records(reader: Any, path: Path, first: int = 2) -> Iterator[tuple[int, list[str]]]:
    """The csv module's records with the file line each starts on (a quoted field may span lines: the number is
    what an editor shows), its errors (an over-long field, a stray quote) refused with their line."""
    offset = first - 1 - reader.line_num  # the reader may have read the header, or be a fresh one mid-file
    while True:
        number = offset + reader.line_num + 1
        try:
            yield number, next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            raise ImportRejected(path, [(number, f"not readable as CSV/TSV: {exc}")]) from None


def _rows(reader: Iterator[list[str]], width: int, path: Path, first: int = 2) -> Iterator[list[str | None]]:
    """The rows of a file, each with its line number first, as the csv module reads them (raw cells: the
    staging trims them, in SQL, as it does the cells COPY parsed)."""
    for number, record in _records(reader, path, first):
        if not record or all(not cell.strip() for cell in record):
            continue
        if len(record) != width:
            raise ImportRejected(path, [(number, f"expected {width} fields, found {len(record)}")])
        if any("\x00" in cell for cell in record):
            raise ImportRejected(path, [(number, "a field contains a NUL character")])
        yield [str(number), *record]


def import_file(
    conn: psycopg.Connection,
    path: Path,
    into: str,
    source: str = "observed",
    progress: Callable[[int], None] | None = None,
) -> ImportResult:
    """Import ``path`` into table ``into``; raise :class:`ImportRejected` on any bad row.

    ``progress`` is called with the number of bytes read so far (for a progress bar).
    Everything happens in one transaction (a savepoint when the caller already
    has one open, which the caller then commits).
    """
    target = _target(into, source)
    path = Path(path)
    problem = unreadable(path)
    if problem is not None:
        raise ImportRejected(path, [(0, problem)])
    try:
        with path.open("rb") as handle:
            lines = _TextLines(handle, path, progress)
            first = lines.peek()
            reader = csv.reader(lines, delimiter=_delimiter(path, first))
            try:
                raw_header = next(reader)
            except StopIteration:
                raise ImportRejected(path, [(0, "the file is empty")]) from None
            except csv.Error as exc:  # a header too long, or lines ended by a lone CR
                raise ImportRejected(path, [(1, f"the header is not readable as CSV/TSV: {exc}")]) from None
            names, extras = _header(path, raw_header, target)
            feed = _FileFeed(handle, lines, reader, path, delimiter=_delimiter(path, first), width=len(names))
            loaded = _load(conn, target, names, extras, source, feed, path)
    except OSError as exc:  # e.g. /proc/self/mem, a regular file whose every read fails
        raise ImportRejected(path, [(0, f"cannot be read ({exc.strerror or exc})")]) from exc
    return ImportResult(f"roar.{target.table}", *loaded)


def import_records(
    conn: psycopg.Connection,
    records: Sequence[Mapping[str, object]],
    into: str,
    source: str = "observed",
    label: str = "record",
) -> ImportResult:
    """Rows already in memory (the simulator, the REST API), through the same checks and upsert as a file.

    Column names are the records' keys; None and "" are NULL. A rejection
    numbers the records from 1 (``label:N: reason``).
    """
    target = _target(into, source)
    where = Path(label)
    if not records:
        return ImportResult(table=f"roar.{target.table}", rows=0)
    raw = list(dict.fromkeys(key for record in records for key in record))
    names, extras = _header(where, raw, target)
    staged: list[list[str | None]] = []
    for number, record in enumerate(records, 1):
        try:
            staged.append([str(number), *(_text(record.get(key)) for key in raw)])
        except ValueError as exc:
            raise ImportRejected(where, [(number, str(exc))]) from None
    return ImportResult(f"roar.{target.table}", *_load(conn, target, names, extras, source, _RowFeed(staged), where))


# the merge functions' arguments (migration 0004), per table: (record key, SQL array type)
MERGE_COLUMNS: dict[str, tuple[tuple[str, str], ...]] = {
    kind: tuple((c.name, c.sql) for c in spec.merge_columns) for kind, spec in SPECS.items()
}


def merge_records(conn: psycopg.Connection, records: Sequence[Mapping[str, object]], into: str) -> ImportResult:
    """Typed records (already validated by their producer, e.g. pydantic) straight into the merge function.

    One round trip, no staging: the database still checks every rule and
    refuses the whole batch on the first bad row (``psycopg.Error``; nothing is
    written). Callers that need every problem reported row by row then run
    :func:`import_records` on the same records to diagnose them.
    """
    target = _target(into, "observed")
    columns = MERGE_COLUMNS[target.table]

    def column(key: str, kind: str) -> list[object]:
        if key == "source":
            return [record.get("source") or "observed" for record in records]
        if kind == "jsonb":
            return [_json(record.get(key)) for record in records]
        return [record.get(key) for record in records]

    arrays = [column(key, kind) for key, kind in columns]
    casts = ", ".join(f"%s::{kind}[]" for _, kind in columns)
    _announce(conn, target.table, scalar(conn, f"SELECT roar.merge_{target.table}({casts})", arrays))
    return ImportResult(table=f"roar.{target.table}", rows=len(records))


def _announce(conn: psycopg.Connection, table: str, written: int | None) -> None:
    """Wake the workers from the coordinator: under Citus the outbox trigger runs on a worker's shard, where a
    NOTIFY would reach nobody (and would keep a write to several workers from committing; migration 0016). On one
    node the trigger has notified already, and PostgreSQL folds the two identical notifications into one."""
    if written:
        conn.execute("SELECT pg_notify('roar_change', %s)", (f"roar.{table}",))


def diagnose_records(
    conn: psycopg.Connection, records: Sequence[Mapping[str, object]], into: str, positions: Sequence[int]
) -> list[tuple[int, str]]:
    """Every problem the table's rule function (``roar.<table>_problems``) finds in typed records.

    Returns (position, message), ``positions[i]`` being how the caller numbers
    record ``i`` (the REST API: its index in the request), also inside "same
    cell as row N". For records :func:`merge_records` was refused.
    """
    target = _target(into, "observed")
    arrays = []
    for column in target.spec.problem_columns:
        key = column.name
        values = (
            [record.get(key) or "observed" for record in records]
            if column is SOURCE
            else [record.get(key) for record in records]
        )
        cleaned = "roar.clean_name(x)" if column.is_name else "x"
        arrays.append((f"ARRAY(SELECT {cleaned} FROM unnest(%s::{column.sql}[]) WITH ORDINALITY AS u(x, i) "
                       "ORDER BY i)", values))  # fmt: skip
    numbered = list(positions)
    rows = conn.execute(
        "SELECT p.n, roar.problem_message(p.code, CASE WHEN p.code = 'duplicate' "
        "THEN ARRAY[(%s::int[])[p.args[1]::int]::text] ELSE p.args END) "
        f"FROM roar.{target.table}_problems({', '.join(expression for expression, _ in arrays)}) p ORDER BY p.n",
        (numbered, *(values for _, values in arrays)),
    ).fetchall()
    return [(numbered[n - 1], message) for n, message in rows]


def _json(value: object) -> Jsonb | None:
    return None if value is None else Jsonb(value)


def _text(value: object) -> str | None:
    if value is None:
        return None
    if isinstance(value, bool):
        return "true" if value else "false"
    text = str(value).strip()
    if "\x00" in text:
        raise ValueError("a value contains a NUL character, which PostgreSQL text cannot hold")
    return text or None


def _load(
    conn: psycopg.Connection,
    target: Target,
    names: list[str],
    extras: list[str],
    source: str,
    feed: _Feed,
    where: Path,
) -> Loaded:
    """Stage and upsert in one transaction; raise ImportRejected (nothing written) on any problem.

    The staged rows go to the merge first, with strict casts: a valid file (the usual case) is checked once,
    by the database's own rules inside the merge. Only a refused batch is diagnosed, set-wise, line by line
    (:func:`_validate`); columns the merge cannot check strictly (details, extra measurements, predicates)
    are diagnosed before the merge.
    """
    with conn.transaction():
        # The staging SQL calls built-ins by their plain names (btrim, num_nonnulls, ~): a client's own function
        # of that name in public would otherwise be chosen over pg_catalog's, in this import's session. Local to
        # the transaction: a refused import rolls it back with everything else; a finished one restores it.
        saved = scalar(conn, "SELECT pg_catalog.current_setting('search_path')")
        conn.execute("SELECT pg_catalog.set_config('search_path', 'pg_catalog, pg_temp', true)")
        rows = _load_staged(conn, target, names, extras, source, feed, where)
        conn.execute("SELECT pg_catalog.set_config('search_path', %s, true)", (saved,))
        return rows


def _load_staged(conn: psycopg.Connection, target: Target, names: list[str], extras: list[str], source: str,
                 feed: _Feed, where: Path) -> Loaded:  # fmt: skip
    conn.execute(
        "DROP TABLE IF EXISTS pg_temp.roar_import_raw, pg_temp.roar_import_stage, pg_temp.roar_import_problem"
    )
    _stage(conn, names, feed)
    optimistic = not extras and not {"details", "predicate"} & set(names)
    if optimistic:
        try:
            with conn.transaction():
                return _insert(conn, target, names, extras, source, strict=True)
        except psycopg.Error:
            pass  # refused: the diagnosis below names the lines
    errors = _validate(conn, target, names, extras, source)
    if errors:
        total = scalar(conn, "SELECT count(*) FROM roar_import_problem")
        raise ImportRejected(where, errors, more=total - len(errors))
    try:
        return _insert(conn, target, names, extras, source)
    except psycopg.Error as exc:
        message = exc.diag.message_primary or str(exc)
        raise ImportRejected(where, [(0, f"database rejected the rows: {message}")]) from exc


def _target(into: str, source: str) -> Target:
    if into not in TARGETS:
        raise ValueError(f"unknown target table '{into}' (choose from {', '.join(TARGETS)})")
    if source not in OBSERVATION_SOURCES:
        raise ValueError(f"unknown source '{source}' (choose from {', '.join(OBSERVATION_SOURCES)})")
    return TARGETS[into]


LINE_LIMIT = 2**20  # bytes of one line of a file (no row of ROAR's tables comes near it)


def unreadable(path: Path) -> str | None:
    """Why ``path`` is no file to import (missing, a directory, a device ...), or None for a regular file or a
    pipe (``roar import <(zcat rows.csv.gz)``: read once, like a file)."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if stat.S_ISREG(mode) or stat.S_ISFIFO(mode):
        return None
    kinds = {stat.S_ISDIR: "a directory", stat.S_ISCHR: "a character device", stat.S_ISBLK: "a block device",
             stat.S_ISSOCK: "a socket"}  # fmt: skip
    return f"is {next((name for test, name in kinds.items() if test(mode)), 'not a regular file')}, not a file"


class _LineSource(Protocol):
    def readline(self, limit: int, /) -> bytes: ...


class _TextLines:
    """The lines of a file as text, for the csv module: UTF-8 checked line by line, a BOM dropped, bytes counted.

    Decoding here rather than in ``open()`` is what lets a Latin-1 or binary
    file be refused with its line number instead of a bare codec error.
    """

    def __init__(self, handle: BinaryIO, path: Path, progress: Callable[[int], None] | None) -> None:
        self._handle: _LineSource = handle
        self._path, self._progress = path, progress
        self._read = 0
        self._number = 0
        self._pending: str | None = None

    def at_line_start(self, number: int) -> bool:
        """Whether the next byte of the file is the first of line ``number`` (nothing read ahead)."""
        return self._pending is None and self._number == number - 1

    def resume(self, read_ahead: _LineSource, lines_done: int) -> None:
        """Go on reading lines from ``read_ahead`` (bytes already taken from the file), then from the file."""
        self._handle = _Chain(read_ahead, self._handle)
        self._number = lines_done

    def count(self, size: int) -> None:
        """``size`` more bytes of the file were read elsewhere (sent to COPY as they are)."""
        self._read += size
        if self._progress is not None:
            self._progress(self._read)

    def peek(self) -> str:
        """The first line ("" for an empty file), which the next iteration still returns."""
        if self._pending is None:
            self._pending = next(self, None)
        return self._pending or ""

    def __iter__(self) -> _TextLines:
        return self

    def __next__(self) -> str:
        if self._pending is not None:
            line, self._pending = self._pending, None
            return line
        raw = self._handle.readline(LINE_LIMIT + 1)
        if not raw:
            raise StopIteration
        self._number += 1
        if len(raw) > LINE_LIMIT:  # a pipe may never end its line: refused before it fills the memory
            raise ImportRejected(self._path, [(self._number, f"the line is longer than {LINE_LIMIT // 2**20} MiB")])
        self._read += len(raw)
        if self._progress is not None:
            self._progress(self._read)
        try:
            return raw.decode("utf-8-sig" if self._number == 1 else "utf-8")
        except UnicodeDecodeError as exc:
            reason = f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at column {exc.start + 1}): save it as UTF-8"
            raise ImportRejected(self._path, [(self._number, reason)]) from None


class _Feed(abc.ABC):
    """What a staging COPY reads: rows (line number first) or, from a file, chunks of CSV bytes."""

    guarded = False  # cells of a file `roar export` wrote carry its spreadsheet guard

    @abc.abstractmethod
    def write(self, conn: psycopg.Connection, columns: sql.Composable) -> None:
        """COPY what this feed holds into the staging table's ``columns``."""


class _RowFeed(_Feed):
    def __init__(self, rows: Iterable[list[str | None]]) -> None:
        self._rows = rows

    def write(self, conn: psycopg.Connection, columns: sql.Composable) -> None:
        _copy_rows(conn, columns, self._rows)


def _copy_rows(conn: psycopg.Connection, columns: sql.Composable, rows: Iterable[list[str | None]]) -> None:
    with conn.cursor().copy(sql.SQL("COPY roar_import_raw (line, {}) FROM STDIN").format(columns)) as copy:
        for row in rows:
            copy.write_row(row)


class _FileFeed(_Feed):
    """A file after its header: chunks PostgreSQL parses as Python would go as bytes, the rest through csv.

    A chunk is sent as it is when it has no quote, carriage return or NUL, is UTF-8, has no blank line and
    holds ``width - 1`` delimiters per line: then a line is a record, and COPY's CSV parser splits it exactly
    as the csv module would. The first chunk that is not so, and everything after it, is read by the csv
    module (the path that names a bad line), its line numbers continuing.
    """

    guarded = True

    def __init__(self, handle: BinaryIO, lines: _TextLines, reader: Iterator[list[str]], path: Path,
                 delimiter: str, width: int) -> None:  # fmt: skip
        self._handle, self._lines, self._reader, self._path = handle, lines, reader, path
        self._delimiter, self._width = delimiter.encode(), width

    def write(self, conn: psycopg.Connection, columns: sql.Composable) -> None:
        if not self._lines.at_line_start(2):  # a header spread over lines, or a line already read ahead
            _copy_rows(conn, columns, _rows(self._reader, self._width, self._path))
            return
        number = 2  # the line the next chunk starts at
        copy_chunk = sql.SQL("COPY roar_import_raw ({}) FROM STDIN (FORMAT csv, DELIMITER {})").format(
            columns, sql.Literal(self._delimiter.decode())
        )
        while chunk := self._handle.read(CHUNK):
            chunk += b"" if chunk.endswith(b"\n") else self._handle.readline(LINE_LIMIT + 1)
            count = chunk.count(b"\n") + (not chunk.endswith(b"\n"))
            if not self._plain(chunk, count):
                self._lines.resume(io.BytesIO(chunk), number - 1)
                _copy_rows(conn, columns, _rows(self._reader_from_here(), self._width, self._path, number))
                return
            try:
                with conn.transaction():  # a savepoint per chunk: a line COPY refuses is named by the csv path
                    conn.execute("SELECT setval('pg_temp.roar_import_line', %s, false)", (number,))
                    with conn.cursor().copy(copy_chunk) as copy:
                        copy.write(chunk)
            except psycopg.errors.DataError:
                self._lines.resume(io.BytesIO(chunk), number - 1)
                _copy_rows(conn, columns, _rows(self._reader_from_here(), self._width, self._path, number))
                return
            number += count
            self._lines.count(len(chunk))

    def _reader_from_here(self) -> Iterator[list[str]]:
        return csv.reader(self._lines, delimiter=self._delimiter.decode())

    def _plain(self, chunk: bytes, count: int) -> bool:
        """Whether PostgreSQL's CSV parser reads ``chunk`` line by line as the csv module would, and no line
        is too long (the last one may have been completed by a readline)."""
        tail = len(chunk) - (chunk.rfind(b"\n", 0, len(chunk) - 1) + 1)
        if tail > LINE_LIMIT or any(mark in chunk for mark in (b'"', b"\r", b"\x00", b"\n\n")) or chunk[:1] == b"\n":
            return False
        lines = chunk.split(b"\n")
        if chunk.endswith(b"\n"):
            lines.pop()
        if any(line.count(self._delimiter) != self._width - 1 for line in lines):  # per line: COPY would refuse
            return False
        if max(map(len, lines)) > csv.field_size_limit():  # the csv module refuses such a field
            return False
        try:
            chunk.decode("utf-8")
        except UnicodeDecodeError:
            return False
        return True


class _Chain:
    """Two binary streams read as one, line by line (a line may begin in the first and end in the second)."""

    def __init__(self, first: _LineSource, second: _LineSource) -> None:
        self._first, self._second = first, second

    def readline(self, limit: int) -> bytes:
        line = self._first.readline(limit)
        if not line.endswith(b"\n") and len(line) < limit:
            line += self._second.readline(limit - len(line))
        return line


def _stage(conn: psycopg.Connection, names: list[str], feed: _Feed) -> None:
    """COPY the rows into a temporary table, then trim, unguard and clean every cell in one statement into
    ``roar_import_stage``, the table the checks and the merge read.

    Every cell is trimmed as str.strip() would and an empty one is NULL; names are cleaned by
    ``roar.clean_name`` (the database's rule); a file's cells lose the export's spreadsheet guard first; a line
    of empty fields is no row (the csv path skips it too).
    """
    columns = [sql.Identifier(n) for n in names]
    conn.execute("CREATE TEMP SEQUENCE roar_import_line")  # dropped with its table
    conn.execute(
        sql.SQL(
            "CREATE TEMP TABLE roar_import_raw (line integer DEFAULT nextval('pg_temp.roar_import_line'), {}) "
            "ON COMMIT DROP"
        ).format(sql.SQL(", ").join(sql.SQL("{} text").format(c) for c in columns))
    )
    conn.execute("ALTER SEQUENCE roar_import_line OWNED BY roar_import_raw.line")
    feed.write(conn, sql.SQL(", ").join(columns))

    def cleaned(name: str) -> sql.Composable:
        value = sql.Identifier("t", name).as_string(conn)
        if feed.guarded:
            value = unguarded(value)
        return sql.SQL(f"roar.clean_name({value})" if name in NAME_COLUMNS else value)

    conn.execute(
        sql.SQL(
            "CREATE TEMP TABLE roar_import_stage ON COMMIT DROP AS SELECT t.line, {} "
            "FROM (SELECT r.line, {} FROM roar_import_raw r OFFSET 0) t WHERE num_nonnulls({}) > 0"
        ).format(  # OFFSET 0: each cell trimmed once, not once per use
            sql.SQL(", ").join(sql.SQL("{} AS {}").format(cleaned(n), sql.Identifier(n)) for n in names),
            sql.SQL(", ").join(
                sql.SQL("nullif(btrim(r.{0}, {1}), '') AS {0}").format(c, sql.Literal(WHITESPACE)) for c in columns
            ),
            sql.SQL(", ").join(sql.Identifier("t", n) for n in names),
        )
    )
    conn.execute("DROP TABLE roar_import_raw")


def _col(names: list[str], name: str) -> str:
    """SQL expression for a staging column, NULL when the file lacks it."""
    return f"s.{name}" if name in names else "NULL::text"


def _number(expression: str) -> str:
    """SQL: the text ``expression`` as a float, NULL when it is no number (PostgreSQL's own parsing decides)."""
    return f"CASE WHEN pg_input_is_valid({expression}, 'double precision') THEN {expression}::float8 END"


def _boolean(expression: str) -> str:
    return f"CASE WHEN pg_input_is_valid({expression}, 'boolean') THEN {expression}::boolean END"


# the database's own check of each typed column: (column, condition on its text c, problem code)
# (the range functions accept NULL, as CHECK constraints need; text that is no number parses to NULL, so
# the number itself must be there)
TYPE_CHECKS = (
    ("relation", "NOT pg_input_is_valid(c, 'boolean')", "not_boolean"),
    ("confidence", f"{_number('c')} IS NULL OR NOT roar.valid_confidence({_number('c')})", "not_confidence"),
    ("score", f"{_number('c')} IS NULL OR NOT roar.valid_confidence({_number('c')})", "not_confidence"),
    ("value", f"{_number('c')} IS NULL OR NOT roar.finite({_number('c')})", "not_finite"),
)

def _typed(names: list[str], column: Column) -> str:
    """SQL: a staged column as its table's type, NULL where it is no such value (the checks report it)."""
    text = _col(names, column.name)
    parse = {"boolean": _boolean, "double precision": _number}.get(column.sql)
    return text if parse is None else parse(text)


def _table_problems(spec: TableSpec, names: list[str], src: str) -> str:
    """SQL: the problems ``roar.<table>_problems`` finds in the staged rows, as (line, reason).

    The function numbers rows by their position in its arrays; the staged
    lines, aggregated in the same order, turn positions back into line
    numbers (also in "same cell as line N").
    """
    columns = [src if c is SOURCE else _typed(names, c) for c in spec.problem_columns]
    aggregates = ", ".join(f"array_agg({column} ORDER BY s.line) AS a{i}" for i, column in enumerate(columns))
    arguments = ", ".join(f"b.a{i}" for i in range(len(columns)))
    return (
        "SELECT b.lines[p.n], roar.problem_message(p.code, CASE WHEN p.code = 'duplicate' "
        "THEN ARRAY[(b.lines[p.args[1]::int])::text] ELSE p.args END, 'file') "
        f"FROM (SELECT array_agg(s.line ORDER BY s.line) AS lines, {aggregates} FROM roar_import_stage s) b, "
        f"roar.{spec.kind}_problems({arguments}) p"
    )


def _validate(
    conn: psycopg.Connection, target: Target, names: list[str], extras: list[str], source: str
) -> list[tuple[int, str]]:
    """Collect every problem into a temp table; return the first ones, by line.

    Every rule is the database's: PostgreSQL's parsing of booleans and
    numbers, ``roar.valid_confidence``, ``roar.finite`` and
    ``roar.observation_sources()`` for the typed columns, and the table's
    ``roar.<table>_problems`` function (the one the merge and the row
    triggers call) for names, actions, roles, effects, kinds and duplicates,
    all worded by ``roar.problem_message``.
    """
    src = f"coalesce({_col(names, 'source')}, {sql.Literal(source).as_string(conn)})"
    checks = [
        f"SELECT s.line, roar.problem_message('{code}', ARRAY['{column}', s.{column}], 'file') "
        f"FROM roar_import_stage s, LATERAL (SELECT s.{column} AS c) v WHERE s.{column} IS NOT NULL AND {condition}"
        for column, condition, code in TYPE_CHECKS
        if column in names
    ]
    checks.append(
        f"SELECT s.line, roar.problem_message('not_observation', ARRAY[{src}], 'file') FROM roar_import_stage s "
        f"WHERE NOT {src} = ANY (roar.observation_sources())"
    )
    checks += [
        f"SELECT s.line, roar.problem_message('not_detail', ARRAY['{extra}', s.{extra}], 'file') "
        f"FROM roar_import_stage s "
        f"WHERE s.{extra} IS NOT NULL AND ({_number('s.' + extra)} IS NULL OR NOT roar.finite({_number('s.' + extra)}))"
        for extra in extras
    ]
    if "details" in names:
        checks.append(
            "SELECT s.line, 'details must be a JSON object, e.g. {\"dx\": 0.1}, got ' "
            "|| quote_literal(left(s.details, 60)) FROM roar_import_stage s WHERE s.details IS NOT NULL "
            "AND NOT CASE WHEN pg_input_is_valid(s.details, 'jsonb') THEN jsonb_typeof(s.details::jsonb) = 'object' "
            "ELSE false END"
        )
    checks.append(_table_problems(target.spec, names, src))
    conn.execute("CREATE TEMP TABLE roar_import_problem (line integer, reason text) ON COMMIT DROP")
    conn.execute(f"INSERT INTO roar_import_problem {' UNION ALL '.join(checks)}")
    if "predicate" in names and "predicate" in target.columns:
        conn.execute(
            "INSERT INTO roar_import_problem "
            "SELECT min(s.line), 'predicate ' || quote_literal(s.predicate) || ' names two different cells' "
            "FROM roar_import_stage s WHERE s.predicate IS NOT NULL GROUP BY s.predicate "
            f"HAVING count(DISTINCT (s.action, {_col(names, 'role')})) > 1"
        )
    found = conn.execute(
        f"SELECT line, reason FROM roar_import_problem ORDER BY line, reason LIMIT {MAX_REPORTED_ERRORS}"
    ).fetchall()
    return [(int(line), str(reason)) for line, reason in found]


def _details(names: list[str], extras: list[str]) -> str:
    """SQL: a row's measurements. A details column (what `roar export` writes) is a JSON object; further numeric
    columns join it."""
    details = "s.details::jsonb" if "details" in names else "NULL::jsonb"
    if extras:
        pairs = ", ".join(f"'{e}', to_jsonb({_number('s.' + e)})" for e in extras)
        numbers = f"jsonb_strip_nulls(jsonb_build_object({pairs}))"
        details = f"nullif(coalesce({details}, '{{}}') || {numbers}, '{{}}')"
    return details


def _cast(names: list[str], column: Column) -> str:
    """SQL: a staged column as the merge's argument type (text as it is)."""
    text = _col(names, column.name)
    return text if column.sql == "text" else f"{text}::{column.sql}"


def _insert(
    conn: psycopg.Connection, target: Target, names: list[str], extras: list[str], source: str, strict: bool = False
) -> Loaded:
    """Hand the staged rows, typed, to the table's set-based merge function (migration 0004) in one call.

    ``strict``: a relation that is no boolean fails the cast (the batch is then diagnosed) rather than
    staying to be checked by :func:`_validate`.
    """
    c = {name: _col(names, name) for name in ("relation", "confidence", "score", "value", "source")}
    relation = f"{c['relation']}::boolean" if strict else _boolean(c["relation"])
    confidence = f"{c['confidence']}::real"
    if "score" in names:
        relation = f"({c['score']}::double precision >= 0.5)"
        confidence = f"greatest({c['score']}::double precision, 1 - {c['score']}::double precision)::real"
    src = f"coalesce({c['source']}, {sql.Literal(source).as_string(conn)})"
    table = target.table
    computed = {"relation": relation, "confidence": confidence, "source": src}
    if target.extras_to_details:
        computed["details"] = _details(names, extras)
    arguments = [computed.get(column.name) or _cast(names, column) for column in target.spec.merge_columns]
    written = scalar(conn, "SELECT count(*) FROM roar_import_stage")
    if not written:
        return Loaded(0, 0)  # a header alone (an empty table's export) imports nothing; the merge takes no empty batch
    # unchanged rows are left alone by the merge, so re-importing a file records no changes
    aggregated = ", ".join(f"array_agg({argument} ORDER BY s.line)" for argument in arguments)
    changed = scalar(conn, f"SELECT roar.merge_{table}({aggregated}) FROM roar_import_stage s")
    _announce(conn, table, changed)
    if "predicate" in names and "predicate" in target.columns:
        # as the merge's own role (migration 0016): under Citus the merge's writes would be out of the client's reach
        role = _col(names, "role")
        conn.execute(
            f"SELECT roar.merge_predicates(array_agg(s.predicate), array_agg(s.action), array_agg({role})) "
            "FROM roar_import_stage s WHERE s.predicate IS NOT NULL HAVING count(*) > 0"
        )
    return Loaded(written, changed)
