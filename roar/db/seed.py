"""Load the seed knowledge transcribed from the source document (see roar/data/README.md)."""

from __future__ import annotations

from pathlib import Path

import psycopg

from roar.db.importer import ImportResult, import_file
from roar.db.planning import load_predicates

DATA_DIR = Path(__file__).resolve().parent.parent / "data"

# file, target table, source
SEED_FILES: tuple[tuple[str, str, str], ...] = (
    ("table_3_1.tsv", "action_object", "planner"),
    ("web_mined_sample.tsv", "action_object", "mined"),
)


PREDICATES_FILE = DATA_DIR / "salad_predicates.tsv"


def load_seed_knowledge(conn: psycopg.Connection) -> list[ImportResult]:
    """Import Table 3.1 and the web-mined sample, and the salad's planning predicates; idempotent."""
    results = [import_file(conn, DATA_DIR / name, into, source) for name, into, source in SEED_FILES]
    load_predicates(conn, PREDICATES_FILE)
    return results
