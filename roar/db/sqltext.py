"""Small SQL fragments shared by the importer and other bulk paths.

They mirror, in set-based SQL over text columns, the rules the database
triggers enforce row by row, so that a whole file can be checked before
anything is written.
"""

from __future__ import annotations

import functools
import re

BOOLEAN_TRUE = "'t', 'true', 'yes', 'y', '1', 'on'"
BOOLEAN_FALSE = "'f', 'false', 'no', 'n', '0', 'off'"
# a finite decimal number (no NaN, no Infinity)
NUMBER_PATTERN = r"^[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?$"
IDENTIFIER = re.compile(r"^[a-z_][a-z0-9_]*$")


@functools.lru_cache(maxsize=65_536)
def norm(name: str) -> str:
    """Python twin of ``roar.normalize_name``: trimmed, lower case, single spaces (cached: names repeat)."""
    return re.sub(r"\s+", " ", name.strip().lower())


def norm_sql(expression: str) -> str:
    """SQL for the same normalisation, applied to ``expression``."""
    return f"lower(regexp_replace(btrim({expression}), '\\s+', ' ', 'g'))"


def not_unit_interval(expression: str) -> str:
    """SQL condition: ``expression`` (text) is not a number in [0, 1].

    CASE guarantees the pattern test runs before the cast, so a malformed value
    is reported instead of aborting the query.
    """
    return (
        f"CASE WHEN {expression} !~ '{NUMBER_PATTERN}' THEN true "
        f"ELSE NOT ({expression}::double precision BETWEEN 0 AND 1) END"
    )
