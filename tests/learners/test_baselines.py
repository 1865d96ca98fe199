"""The baselines: hand-computed marginals, and the feature SVC is exactly what a user would write."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from roar.learners.baselines import MarginalFrequency, PairFeatureSVC


def test_marginals_on_a_hand_computed_case():
    X = np.array([("a", "x"), ("a", "y"), ("b", "x")], dtype=object)
    model = MarginalFrequency(smoothing=1.0).fit(X, ["p", "q", "p"])
    prior = np.array([2 / 3, 1 / 3])
    # row a saw p once and q once, column y saw q once: (1, 1) + (0, 1) + prior
    expected = np.array([1, 2]) + prior
    np.testing.assert_allclose(model.predict_proba([("a", "y")])[0], expected / expected.sum())
    np.testing.assert_allclose(model.predict_proba([("new", "unknown")])[0], prior)


def test_the_feature_svc_matches_scikit_learn_on_concatenated_features():
    rng = np.random.default_rng(0)
    features = {i: rng.normal(size=3) for i in range(20)}
    pairs = np.array([(i, j) for i in range(20) for j in range(20)], dtype=object)
    labels = np.where([features[i][0] > features[j][0] for i, j in pairs], "over", "under")
    train = rng.random(len(pairs)) < 0.3
    model = PairFeatureSVC().fit(pairs[train], labels[train], features, features)
    design = np.array([np.concatenate([features[i], features[j]]) for i, j in pairs])
    scaler = StandardScaler().fit(design[train])
    reference = SVC(C=10.0, gamma="scale").fit(scaler.transform(design[train]), labels[train])
    np.testing.assert_array_equal(model.predict(pairs[~train]), reference.predict(scaler.transform(design[~train])))
    with pytest.raises(ValueError, match="side features"):
        PairFeatureSVC().fit(pairs[train], labels[train])
