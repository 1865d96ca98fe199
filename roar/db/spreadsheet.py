"""Text cells a spreadsheet would run as a formula: how `roar export` writes them and `roar import` reads them.

A CSV cell that starts with ``=``, ``+``, ``-`` or ``@`` (or a tab or a
carriage return, which some spreadsheets skip before one of those) is read by
Excel, LibreOffice and Google Sheets as a formula: an object named
``=cmd|"/C calc"!A0`` would run a command on the machine that opens the
export (CSV injection, OWASP). ``roar export`` therefore writes such a text
cell with a ``'`` in front -- the spreadsheets' own mark for "this is text" --
and ``roar import`` takes one ``'`` off again, so the round trip keeps the
true name. To stay reversible, a cell that already starts with quotes before
such a character gets one more (``'=x`` is written ``''=x``). Numbers are
written as they are: a number is never a formula.
"""

from __future__ import annotations

from psycopg import sql

FORMULA_START = "=+-@\t\r"


def header(column: str) -> str:
    """A column's name as the export's header writes it: a name is a cell of the file too (a client's view may
    call a column ``=HYPERLINK(...)``), guarded as a text cell is."""
    start = column.lstrip("'")[:1]
    return "'" + column if start and start in FORMULA_START else column


def guarded(column: str) -> sql.Composed:
    """SQL: the text column ``column`` as the export writes it (a ``'`` before what could start a formula)."""
    return sql.SQL("CASE WHEN {0} ~ '^''*[=+@\\t\\r-]' THEN '''' || {0} ELSE {0} END AS {1}").format(
        sql.Identifier(column), sql.Identifier(header(column))
    )


def plain(column: str) -> sql.Composed:
    """SQL: a column of another type (a number is never a formula) under its guarded header."""
    return sql.SQL("{} AS {}").format(sql.Identifier(column), sql.Identifier(header(column)))


def unguarded(expression: str) -> str:
    """SQL: the text ``expression`` (a cell of an imported file) as it was before the export guarded it: one
    leading ``'`` fewer where quotes stand before what could start a formula. The import stages a file's cells
    as text and applies this to all of them in one statement."""
    return (f"CASE WHEN {expression} LIKE '''%' AND {expression} ~ '^''+[=+@\\t\\r-]' "
            f"THEN substr({expression}, 2) ELSE {expression} END")  # fmt: skip
