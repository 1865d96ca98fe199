"""The refit functions without a database: selection, reuse, the prior for unseen entities, wide tables."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from roar.learners.datasets import make_latent_class_table
from roar.worker import engine, refit, wide
from roar.worker.candidates import Cells
from roar.worker.evidence import Selection
from roar.worker.features import side_features


def planted_cells(n=30, fraction=0.35, seed=0):
    rng = np.random.default_rng(seed)
    latent, rule = rng.integers(0, 4, n), rng.integers(0, 3, (4, 4))
    effects = np.array(["piled-up", "inserted-in", "tumbled-over"])
    return [
        (f"o{i}", f"o{j}", str(effects[rule[latent[i], latent[j]]]))
        for i in range(n)
        for j in range(n)
        if i != j and rng.random() < fraction
    ]


def test_first_fit_selects_and_records_every_candidate_then_later_fits_reuse_the_choice():
    observed = planted_cells()
    limits = refit.Limits(suggestions=5)
    executor = ThreadPoolExecutor(max_workers=1)
    fitting = refit.Fitting(executor)
    first = refit.fit_relation_matrix(observed, [], None, True, limits, fitting=fitting)
    metrics = first.metrics
    assert metrics["selection_code"] == Selection.FIRST_FIT and metrics["folds"]["seed"] == refit.SELECTION_SEED
    assert set(metrics["candidates"]) >= {"marginal", "factorization", "KP"}
    assert metrics["chosen"] == first.learner != "marginal"
    assert all(0.0 <= c <= 1.0 for *_, c in first.predictions)
    assert len(first.suggestions) == 5
    # one more observation: the chosen learner is refitted, not re-selected
    grown = [*observed, ("o0", "o0x", "piled-up")]
    second = refit.fit_relation_matrix(grown, [], None, True, limits, previous=first.model, fitting=fitting)
    assert second.metrics["selection_code"] == Selection.REUSED and second.learner == first.learner
    assert second.metrics["candidates"] == first.metrics["candidates"]
    assert refit.params_of(second.model)  # the chosen learners' settings, through any cached pool member
    # a quarter more: selected again in the background, adopted by the first refit after it finished
    more = observed + planted_cells(seed=1)[: len(observed) // 3]
    third = refit.fit_relation_matrix(more, [], None, True, limits, previous=second.model, fitting=fitting)
    assert third.metrics["background"] == Selection.GREW
    third.model.pending.result(timeout=120)
    fourth = refit.fit_relation_matrix(more, [], None, True, limits, previous=third.model, fitting=fitting)
    assert fourth.metrics["selection_code"] == Selection.ADOPTED
    assert fourth.model.selected_at == len(more) and "candidates" in fourth.metrics
    executor.shutdown()


def test_a_requested_cell_of_an_unseen_entity_gets_the_prior_with_a_low_confidence():
    observed = planted_cells()
    fit = refit.fit_relation_matrix(observed, [("stranger", "nobody")], None, False, refit.Limits())
    (cell,) = [p for p in fit.predictions if p[:2] == ("stranger", "nobody")]
    confidences = [c for *_, c in fit.predictions]
    assert cell[3] < np.median(confidences)
    counts = {v: sum(o[2] == v for o in observed) for v in {o[2] for o in observed}}
    assert cell[2] == max(counts, key=counts.get)


def test_needs_selection_reasons():
    classes = np.array(["a", "b"])
    assert engine.needs_selection(None, 100, classes) is Selection.FIRST_FIT
    pairs = np.array([(i, j) for i in range(5) for j in range(5)], dtype=object)
    cells = Cells(pairs, np.array(["a", "b"] * 12 + ["a"]))
    model = engine.select(cells)
    assert engine.needs_selection(model, 26, classes) is None
    assert engine.needs_selection(model, 40, classes) is Selection.GREW
    assert engine.needs_selection(model, 12, classes) is Selection.SHRANK
    assert engine.needs_selection(model, 26, np.array(["a", "b", "c"])) is Selection.CATEGORIES_CHANGED


def test_wide_tables_are_cross_validated_with_knn_among_the_candidates():
    data = make_latent_class_table(n_objects=60, n_categorical=4, n_continuous=2, missing=0.2, random_state=0)
    table = wide.WideTable(
        row_keys=list(range(60)),
        columns=[f"c{j}" for j in range(6)],
        values=data.table,
        categorical=data.categorical,
        missing=np.zeros(data.table.shape, dtype=bool),
    )
    result = wide.refit_wide(table, refit.Limits())
    assert {"KGHA", "KNN imputation"} <= set(result.metrics["candidates"])
    assert result.metrics["folds"]["k"] == 5
    for row in result.metrics["candidates"].values():
        assert {"score", "accuracy", "log_loss", "ece"} <= set(row)
    assert result.learner == max(result.metrics["candidates"], key=lambda n: result.metrics["candidates"][n]["score"])
    holes = sum(v is None for v in data.table.ravel())
    assert len(result.predictions) == holes


def test_requested_cells_are_suggested_too_since_after_a_refit_every_unobserved_cell_is_requested():
    observed = planted_cells()
    seen = {(r, c) for r, c, _ in observed}
    entities = sorted({r for r, _, _ in observed} | {c for _, c, _ in observed})
    requested = [(r, c) for r in entities for c in entities if r != c and (r, c) not in seen]
    fit = refit.fit_relation_matrix(observed, requested, None, True, refit.Limits(suggestions=5))
    suggested = {(r, c) for r, c, _, _ in fit.suggestions}
    assert len(suggested) == 5 and suggested <= set(requested)


def test_huge_finite_values_are_learned_from_not_crashed_on():
    """PostgreSQL accepts 1e308 as a double; the learners must neither overflow nor fill NaN."""
    data = make_latent_class_table(n_objects=40, n_categorical=3, n_continuous=2, missing=0.2, random_state=1)
    values = data.table.copy()
    numeric = [j for j in range(values.shape[1]) if not data.categorical[j]]
    present = [i for i in range(len(values)) if values[i, numeric[0]] is not None]
    values[present[0], numeric[0]] = 1e308
    values[present[1], numeric[0]] = -1e308
    table = wide.WideTable(list(range(40)), [f"c{j}" for j in range(values.shape[1])], values, data.categorical,
                            np.zeros(values.shape, dtype=bool))  # fmt: skip
    result = wide.refit_wide(table, refit.Limits())
    assert len(result.predictions) == sum(v is None for v in values.ravel())
    assert all(isinstance(v, str) or np.isfinite(v) for _, _, v, _ in result.predictions)
    features = side_features([("a", "mass", 1e308), ("b", "mass", -1e308), ("c", "mass", 1.0)])
    assert all(np.isfinite(v).all() for v in features.values())
    observed = [("a", "cut|with", True), ("b", "cut|with", False), ("c", "cut|with", True), ("a", "roll|", False),
                ("b", "roll|", True), ("c", "roll|", False)]  # fmt: skip
    fit = refit.fit_relation_matrix(observed, [("a", "drop|")], features, False, refit.Limits())
    assert all(0.0 <= c <= 1.0 for *_, c in fit.predictions)


def test_no_features_and_no_observations_refit_to_nothing():
    assert side_features([]) == {}
    assert (
        wide.refit_wide(
            wide.WideTable(
                [], [], np.empty((0, 0), dtype=object), np.array([], dtype=bool), np.empty((0, 0), dtype=bool)
            ),
            refit.Limits(),
        ).predictions
        == []
    )


def test_category_features_keep_only_categories_that_link_objects_and_stay_bounded():
    """One object in 3,000 categories of its own, 500 objects sharing one: only what two objects share counts."""
    from roar.worker import features as module

    stated = [("knife", f"mine-{i}") for i in range(3000)] + [(f"x{i}", "shared") for i in range(500)]
    stated += [("knife", "shared"), ("knife", "tool"), ("fork", "tool")]
    vectors = side_features([], stated)
    assert len(next(iter(vectors.values()))) == 2  # "shared" and "tool"
    many = [(f"o{i}", f"g{i % (module.MAX_CATEGORIES + 100)}") for i in range(4 * (module.MAX_CATEGORIES + 100))]
    assert len(next(iter(side_features([], many).values()))) == module.MAX_CATEGORIES
