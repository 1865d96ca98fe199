"""The context learner against the plain baseline (the pair's effect, whatever the tower), on the same data."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import log_loss
from sklearn.utils.estimator_checks import parametrize_with_checks

from roar.learners.context import ContextEffectClassifier, PairEffectBaseline

EFFECTS = ("covered", "inserted-in", "piled-up", "tumbled-over")


def releases(n: int, rng: np.random.Generator, context_matters: bool) -> tuple[np.ndarray, np.ndarray]:
    """Pair effect (one-hot × confidence), the tower's levels and a width feature; the tower's effect.

    With ``context_matters`` a pile onto a tower of three levels or more tumbles when the objects are narrow:
    what a pair trial on the bare table cannot show. Otherwise the tower does what the pair did (with 10 % noise).
    """
    pair = rng.integers(0, 4, size=n)
    hot = np.eye(4)[pair] * rng.uniform(0.6, 1.0, size=(n, 1))
    levels = rng.integers(1, 5, size=n).astype(float)
    width = rng.uniform(0.02, 0.12, size=n)
    effect = pair.copy()
    if context_matters:
        effect[(pair == 2) & (levels >= 3) & (width < 0.1)] = 3
    noisy = rng.random(n) < 0.1
    effect[noisy] = rng.integers(0, 4, size=int(noisy.sum()))
    return np.column_stack([hot, levels, width]), np.asarray(EFFECTS)[effect]


def scores(context_matters: bool) -> tuple[float, float, float, float]:
    rng = np.random.default_rng(0)
    X, y = releases(400, rng, context_matters)
    X_test, y_test = releases(400, rng, context_matters)
    learner = ContextEffectClassifier().fit(X, y)
    baseline = PairEffectBaseline(effects=EFFECTS).fit(X, y)
    assert list(learner.classes_) == list(baseline.classes_) == list(EFFECTS)
    return (float((learner.predict(X_test) == y_test).mean()), float((baseline.predict(X_test) == y_test).mean()),
            log_loss(y_test, learner.predict_proba(X_test), labels=EFFECTS),
            log_loss(y_test, baseline.predict_proba(X_test), labels=EFFECTS))  # fmt: skip


def test_where_the_tower_changes_the_effect_the_learner_beats_the_pair_baseline():
    learner, baseline, learner_loss, baseline_loss = scores(context_matters=True)
    assert learner > baseline + 0.03  # the changed releases are about a tenth of them; 10 % are noise
    assert learner_loss < baseline_loss


def test_where_it_changes_nothing_the_learner_keeps_the_pair_effect():
    """The pair effect is a feature: the learner is as right as the pair, and its confidence no worse."""
    learner, baseline, learner_loss, baseline_loss = scores(context_matters=False)
    assert learner >= baseline - 0.02
    assert learner_loss <= baseline_loss + 0.05


def test_its_confidence_is_calibrated_on_held_out_releases():
    """Releases it gives p ≈ 0.9 are right about nine times in ten (bins of its confidence, held out).

    Tolerance 0.15: a sigmoid per effect, fitted out of fold, on 600 releases; the least confident bin (the
    releases between two effects) is the one that misses most."""
    rng = np.random.default_rng(1)
    X, y = releases(600, rng, True)
    X_test, y_test = releases(2000, rng, True)
    proba = ContextEffectClassifier().fit(X, y).predict_proba(X_test)
    confidence = proba.max(axis=1)
    right = np.asarray(EFFECTS)[proba.argmax(axis=1)] == y_test
    bins = np.digitize(confidence, [0.5, 0.7, 0.9])
    gaps = [abs(confidence[bins == b].mean() - right[bins == b].mean()) for b in np.unique(bins)
            if (bins == b).sum() >= 50]  # fmt: skip
    assert gaps and max(gaps) < 0.15


def test_one_effect_only_is_answered_with_certainty():
    model = ContextEffectClassifier().fit(np.zeros((3, 2)), ["piled-up"] * 3)
    assert model.predict_proba(np.zeros((1, 2))).tolist() == [[1.0]]
    assert not model.calibrated_  # so no planner relies on that certainty (LearnedContext.fit gives no learner)


def test_its_confidence_is_calibrated_only_with_two_rows_of_every_effect():
    X = np.arange(6.0).reshape(-1, 1)
    assert not ContextEffectClassifier().fit(X, ["a", "a", "a", "a", "a", "b"]).calibrated_
    assert ContextEffectClassifier().fit(X, ["a", "a", "a", "a", "b", "b"]).calibrated_


def test_bad_strengths_are_refused():
    with pytest.raises(ValueError, match="positive"):
        ContextEffectClassifier(leaves=(0,)).fit(np.zeros((4, 1)), ["a", "b", "a", "b"])


@parametrize_with_checks([ContextEffectClassifier(leaves=(5,), cv=2)])
def test_the_estimator_contract(estimator, check):
    check(estimator)
