"""What `roar seed` loads: the knowledge shipped in roar/data, and the salad recipe's own affordance facts.

Wiring, not rules: the tables and the importer are :mod:`roar.db.seed`'s, the
recipe is parsed by the planner's language (the problem file is the one
`roar plan salad` plans), and the facts go in as observations with source
``planner`` (module B of the seed's Figure 2.1). Enough for `roar plan salad`
to plan Figure 3.7 on a fresh database.
"""

from __future__ import annotations

from pathlib import Path

import psycopg

from roar import lexicon
from roar.db import categories, seed
from roar.db.importer import ImportResult
from roar.planning.language import load_problem

SCENARIOS = Path(__file__).resolve().parent / "planning" / "data"
SHIPPED = (  # what load_shipped_knowledge returns, in its order
    "Table 3.1 (roar/data/table_3_1.tsv, source planner)",
    "the web-mined sample (roar/data/web_mined_sample.tsv, source mined)",
    "the salad recipe's affordance facts (roar/planning/data/salad.problem, source planner)",
    "common-sense negatives (roar/data/salad_negatives.tsv; not from the seed)",
    "the objects' WordNet categories (roar/data/categories.tsv, source wordnet)",
)


CATEGORIES = Path(__file__).resolve().parent / "data" / "categories.tsv"


def load_shipped_knowledge(conn: psycopg.Connection) -> list[ImportResult]:
    """Table 3.1, the web-mined sample, the salad's predicates, its recipe's facts, the negatives and the
    objects' categories; idempotent."""
    recipe = load_problem(SCENARIOS / "salad.problem")
    results = [*seed.load_seed_knowledge(conn), seed.import_planner_facts(conn, recipe.name, recipe.init),
               seed.load_negatives(conn)]  # fmt: skip
    readings = lexicon.load_tsv(CATEGORIES)
    # the merges above wrote as roar_bulk_writer: under Citus this session may touch what they wrote only after
    # they commit (docs/scaling.md, "Differences that remain"); each part is idempotent on its own
    conn.commit()
    categories.store(conn, readings, "wordnet")
    return [*results, ImportResult("roar.object_category", len(readings))]
