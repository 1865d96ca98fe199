"""Calibration: known answers on synthetic scores whose true probabilities are known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import softmax

from roar.learners.calibration import ConfidenceMap, expected_calibration_error, fit_temperature, reliability_bins


def sample(n, temperature, seed):
    """Scores s and labels drawn from softmax(s / temperature): the right answer is that temperature."""
    rng = np.random.default_rng(seed)
    scores = rng.normal(0.0, 1.0, (n, 4))
    proba = softmax(scores / temperature, axis=1)
    labels = np.array([rng.choice(4, p=p) for p in proba])
    return scores, labels


def test_temperature_is_recovered():
    scores, labels = sample(20000, 0.4, seed=0)
    assert fit_temperature(scores, labels) == pytest.approx(0.4, rel=0.05)


def test_the_map_turns_held_out_scores_into_frequencies():
    scores, labels = sample(20000, 0.4, seed=1)
    calibration = ConfidenceMap.fit(scores[:10000], labels[:10000])
    assert calibration.knots is not None  # enough cells for the isotonic step
    proba = calibration(scores[10000:])
    top, right = proba.max(axis=1), proba.argmax(axis=1) == labels[10000:]
    assert expected_calibration_error(top, right) < 0.02
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    # monotone maps: the predicted category never changes
    np.testing.assert_array_equal(proba.argmax(axis=1), scores[10000:].argmax(axis=1))


def test_isotonic_step_repairs_a_distortion_a_temperature_cannot():
    rng = np.random.default_rng(2)
    confidence = rng.uniform(0.5, 1.0, 20000)
    right = rng.random(20000) < 0.5 + 2 * (confidence - 0.5) ** 2  # true frequency: 0.5 + 2(p − ½)²
    scores = np.log(np.column_stack([confidence, 1 - confidence]))
    labels = np.where(right, 0, 1)
    calibration = ConfidenceMap.fit(scores[:10000], labels[:10000])
    proba = calibration(scores[10000:])
    after = expected_calibration_error(proba.max(axis=1), proba.argmax(axis=1) == labels[10000:])
    before = expected_calibration_error(confidence[10000:], right[10000:])
    assert before > 0.08 and after < 0.03


def test_small_samples_get_a_temperature_only():
    scores, labels = sample(200, 1.0, seed=3)
    assert ConfidenceMap.fit(scores, labels).knots is None


def test_reliability_bins_and_ece_on_a_hand_computed_case():
    confidence = np.array([0.95, 0.95, 0.55, 0.55])
    right = np.array([True, False, True, True])
    assert reliability_bins(confidence, right) == [[0.5, 2, 0.55, 1.0], [0.9, 2, 0.95, 0.5]]
    assert expected_calibration_error(confidence, right) == pytest.approx(0.5 * 0.45 + 0.5 * 0.45)
