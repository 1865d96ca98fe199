"""The refit functions without a database: selection, reuse, the prior for unseen entities, wide tables."""

from __future__ import annotations

import numpy as np

from roar.learners.datasets import make_latent_class_table
from roar.worker import refit, selection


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
    first = refit.fit_relation_matrix(observed, [], None, True, limits)
    metrics = first.metrics
    assert metrics["selection"] == "first fit" and metrics["folds"]["seed"] == refit.SELECTION_SEED
    assert set(metrics["candidates"]) >= {"marginal", "factorization", "KP"}
    assert metrics["chosen"] == first.learner != "marginal"
    assert all(0.0 <= c <= 1.0 for *_, c in first.predictions)
    assert len(first.suggestions) == 5
    # one more observation: the chosen learner is refitted, not re-selected
    grown = [*observed, ("o0", "o0x", "piled-up")]
    second = refit.fit_relation_matrix(grown, [], None, True, limits, previous=first.model)
    assert second.metrics["selection"].startswith("reused") and second.learner == first.learner
    assert second.metrics["candidates"] == first.metrics["candidates"]
    assert refit._params(second.model)  # the chosen learners' settings, through any cached pool member
    # a quarter more: selected again in the background, adopted by the first refit after it finished
    more = observed + planted_cells(seed=1)[: len(observed) // 3]
    third = refit.fit_relation_matrix(more, [], None, True, limits, previous=second.model)
    assert "in the background" in third.metrics["selection"] and "grew" in third.metrics["selection"]
    third.model.pending.result(timeout=60)
    fourth = refit.fit_relation_matrix(more, [], None, True, limits, previous=third.model)
    assert fourth.metrics["selection"].startswith("adopted the background selection")
    assert fourth.model.selected_at == len(more) and "candidates" in fourth.metrics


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
    assert selection.needs_selection(None, 100, classes) == "first fit"
    model = selection.select(np.array([(i, j) for i in range(5) for j in range(5)], dtype=object),
                             np.array(["a", "b"] * 12 + ["a"]))  # fmt: skip
    assert selection.needs_selection(model, 26, classes) is None
    assert "grew" in selection.needs_selection(model, 40, classes)
    assert selection.needs_selection(model, 26, np.array(["a", "b", "c"])) == "the categories changed"


def test_wide_tables_are_cross_validated_with_knn_among_the_candidates():
    data = make_latent_class_table(n_objects=60, n_categorical=4, n_continuous=2, missing=0.2, random_state=0)
    table = refit.WideTable(
        row_keys=list(range(60)),
        columns=[f"c{j}" for j in range(6)],
        values=data.table,
        categorical=data.categorical,
        missing=np.zeros(data.table.shape, dtype=bool),
    )
    result = refit.refit_wide(table, refit.Limits())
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
    table = refit.WideTable(list(range(40)), [f"c{j}" for j in range(values.shape[1])], values, data.categorical,
                            np.zeros(values.shape, dtype=bool))  # fmt: skip
    result = refit.refit_wide(table, refit.Limits())
    assert len(result.predictions) == sum(v is None for v in values.ravel())
    assert all(isinstance(v, str) or np.isfinite(v) for _, _, v, _ in result.predictions)
    features = refit.object_features([("a", "mass", 1e308), ("b", "mass", -1e308), ("c", "mass", 1.0)])
    assert all(np.isfinite(v).all() for v in features.values())
    observed = [("a", "cut|with", True), ("b", "cut|with", False), ("c", "cut|with", True), ("a", "roll|", False),
                ("b", "roll|", True), ("c", "roll|", False)]  # fmt: skip
    fit = refit.fit_relation_matrix(observed, [("a", "drop|")], features, False, refit.Limits())
    assert all(0.0 <= c <= 1.0 for *_, c in fit.predictions)


def test_no_features_and_no_observations_refit_to_nothing():
    assert refit.object_features([]) == {}
    assert (
        refit.refit_wide(
            refit.WideTable(
                [], [], np.empty((0, 0), dtype=object), np.array([], dtype=bool), np.empty((0, 0), dtype=bool)
            ),
            refit.Limits(),
        ).predictions
        == []
    )


def test_an_affordance_observed_only_as_true_is_never_predicted_with_confidence():
    """Web mining finds the boards that one cuts on, never the things one cannot: the learner must not conclude
    that yogurt is a cutting board because every observed cut/on cell is true."""
    boards = [(f"board{i}", "cut", "on", True) for i in range(20)]
    other = [(o, "cut", None, o.startswith("tomato")) for o in ("tomato1", "tomato2", "spoon", "yogurt", "board0")]
    result, _ = refit.refit_action_object(
        {"observed": [(o, a, r, v) for o, a, r, v in boards + other], "requested": [("yogurt", "cut", "on")]},
        None, refit.Limits(),
    )  # fmt: skip
    cut_on = {obj: confidence for action, role, obj, _, confidence in result.predictions if role == "on"}
    assert cut_on["yogurt"] == 0.5 and set(cut_on.values()) == {0.5}
    assert result.metrics["one_sided_columns"] == ["cut/on"]
    cut = [confidence for action, role, obj, _, confidence in result.predictions if role is None]
    assert cut and all(c != 0.5 for c in cut)  # a column with both values keeps the learner's confidence
