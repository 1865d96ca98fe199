"""Knowledge that carries from one object to the next: the seed's knowledge with WordNet categories (issue 22).

    python -m benchmarks.taxonomy [--record]

On a throw-away embedded database, ``roar seed`` (its objects' WordNet categories included), then:

* **leave one object out**: for every seed object with at least two observed
  affordance cells, all of them are hidden, the worker's learner (model
  selection, calibration) is fitted on the other objects' cells and asked for
  the hidden ones -- once with the category closure as side features, once
  without, and the smoothed marginals (the baseline); accuracy, mean
  confidence and ECE over all hidden cells;
* **after ``roar seed`` + ``roar worker --once``**: how many predicted
  affordance cells sit at one half (the confidence floor: "no better than a
  coin") -- 83 % before this issue;
* **cold start**: objects the seed never stores (courgette, peach, cleaver)
  get WordNet categories (``roar import wordnet``) and NULL rows for
  cut / pick place; what the worker answers, with what confidence.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import psycopg

from benchmarks.common import record, stamp, table
from roar.db import migrate, snapshots
from roar.learners.baselines import MarginalFrequency
from roar.learners.calibration import expected_calibration_error
from roar.settings import Settings
from roar.worker import refit
from roar.worker.engine import one_candidate
from roar.worker.features import side_features

COLD = ("courgette", "peach", "cleaver")
COLD_CELLS = (("cut", None), ("pick place", None), ("cut", "with"))


def _seeded(url: str) -> tuple[list[tuple], list[tuple]]:
    from roar.db import connect
    from roar.seeding import load_shipped_knowledge

    with psycopg.connect(connect.with_user(url, "roar_client")) as conn:
        load_shipped_knowledge(conn)
        conn.commit()
        data = snapshots.read_action_object(snapshots.Fetch(conn))  # the worker's reader, in one transaction
        conn.rollback()
    observed = [(c.object, c.action, c.role, c.relation, c.source) for c in data.observed]
    return observed, [(c.object, c.category) for c in data.side.categories]


def leave_one_object_out(observed: list[tuple], categories: list[tuple]) -> list[list]:
    # as the worker reads them (roar.worker.kinds): the cell, and who observed it (one-sided sources)
    cells = [(o, f"{a}{refit.SEP}{r or ''}", bool(v), source) for o, a, r, v, source in observed]
    by_object = defaultdict(list)
    for cell in cells:
        by_object[cell[0]].append(cell)
    with_categories = side_features([], categories)
    results: dict[str, list] = defaultdict(list)
    for obj, hidden in sorted(by_object.items()):
        if len(hidden) < 2:
            continue
        train = [c for c in cells if c[0] != obj]
        asked = [(r, c) for r, c, *_ in hidden]
        for name, features, entries in (
            ("learner + WordNet categories", with_categories, None),
            ("learner, no categories", None, None),
            ("smoothed marginals (baseline)", None, [one_candidate("marginal", MarginalFrequency)]),
        ):
            fit = _fit(train, asked, features, entries)
            answers = {(r, c): (v, p) for r, c, v, p in fit.predictions}
            claims = fit.model.context.claims if fit.model is not None else {}
            for r, c, truth, _ in hidden:
                value, confidence = answers[(r, c)]
                results[name].append((confidence, value == truth, c in claims))
        print(f"{obj}: {len(hidden)} cells", flush=True)
    rows = []
    for part, keep in (("all", lambda one: True), ("columns sources disagreed on", lambda one: not one),
                       ("one-sided columns", lambda one: one)):  # fmt: skip
        for name, cells in results.items():
            chosen = [(p, r) for p, r, one in cells if keep(one)]
            if not chosen:
                continue
            conf, right = np.array([p for p, _ in chosen]), np.array([r for _, r in chosen])
            gap, ece = abs(conf.mean() - right.mean()), expected_calibration_error(conf, right)
            rows.append([name, part, len(chosen), f"{right.mean():.3f}", f"{conf.mean():.3f}", f"{gap:.3f}",
                         f"{ece:.3f}"])  # fmt: skip
    return rows


def _fit(train, asked, features, entries) -> refit.MatrixFit:
    observed, sources = [(r, c, v) for r, c, v, _ in train], [s for *_, s in train]
    if entries is None:
        return refit.fit_relation_matrix(observed, asked, features, False, refit.Limits(suggestions=0),
                                         sources=sources)  # fmt: skip
    from roar.worker import engine
    from roar.worker.candidates import Cells

    X = np.array([(r, c) for r, c, _ in observed], dtype=object)
    model = engine.select(Cells(X, np.array([v for *_, v in observed]), sources=np.array(sources)), entries=entries)
    proba = model.predict_proba(np.array(asked, dtype=object))
    labels = model.classes_[proba.argmax(axis=1)]
    return refit.MatrixFit([(r, c, bool(v), float(p)) for (r, c), v, p in zip(asked, labels, proba.max(axis=1),
                                                                              strict=True)], [], {}, model)  # fmt: skip


def after_seed_and_cold_start(url: str) -> tuple[str, list[list]]:
    """The share of predicted cells at the floor after seed + worker, and the cold-start answers."""
    from roar import lexicon
    from roar.db import categories, connect
    from roar.worker.loop import Worker

    settings = Settings(database_url=url)
    with psycopg.connect(connect.with_user(url, "roar_client")) as conn:
        root = lexicon.locate(settings.wordnet_dir, settings.cache_dir)
        readings, _ = lexicon.read_all(lexicon.Lexicon(root), COLD)
        categories.store(conn, readings)
        conn.cursor().executemany("INSERT INTO roar.action_object (action, role, object) VALUES (%s, %s, %s)",
                         [(a, r, o) for o in COLD for a, r in COLD_CELLS])  # fmt: skip
        conn.commit()
    Worker(settings, once=True).run()
    with psycopg.connect(connect.with_user(url, "roar_client")) as conn:
        total, floor, mean = conn.execute(
            "SELECT count(*), count(*) FILTER (WHERE confidence < 0.5005), avg(confidence) FROM roar.action_object "
            "WHERE source = 'predicted' AND object <> ALL(%s)", (list(COLD),)).fetchone()  # fmt: skip
        answers = conn.execute(
            "SELECT object, action, coalesce(role, ''), relation, round(confidence::numeric, 3) FROM roar.affordance "
            "WHERE object = ANY(%s) ORDER BY 1, 2, 3", (list(COLD),)).fetchall()  # fmt: skip
    text = (f"After `roar seed` + `roar worker --once`: **{floor} of {total} predicted affordance cells "
            f"({floor / total:.0%}) at the floor of one half** (target: fewer than 20 %; 83 % before), mean "
            f"confidence {mean:.3f}.")  # fmt: skip
    return text, [[o, f"{a}/{r}" if r else a, v, c] for o, a, r, v, c in answers]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--record", action="store_true", help="write the tables into docs/benchmarks.md")
    args = parser.parse_args()
    with migrate.fresh_database() as url:
        observed, categories = _seeded(url)
        loo = leave_one_object_out(observed, categories)
        floor, cold = after_seed_and_cold_start(url)
    text = table(["leave one seed object out", "hidden cells of", "cells", "accuracy", "mean confidence", "gap",
                  "ECE"], loo)  # fmt: skip
    text += f"\n\n{floor}\n\n" + table(["cold start (WordNet categories only)", "cell", "relation", "confidence"],
                                       cold)  # fmt: skip
    print(text)
    if args.record:
        record("taxonomy", f"## Knowledge that carries: WordNet categories (issue 22)\n\n"
                           f"{stamp('python -m benchmarks.taxonomy --record')}\n\n{text}")  # fmt: skip


if __name__ == "__main__":
    main()
