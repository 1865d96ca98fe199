"""Calibration: known answers on synthetic predictions whose true probabilities are known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import expit, softmax

from roar.learners.calibration import (
    Calibrator,
    calibration_report,
    expected_calibration_error,
    fit_temperature,
    reliability_bins,
)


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


def test_held_out_probabilities_become_frequencies_and_the_answer_stays():
    scores, labels = sample(20000, 0.4, seed=1)
    raw = softmax(scores, axis=1)  # too flat: the truth is softmax(s / 0.4)
    calibrator = Calibrator().fit(raw[:10000], labels[:10000])
    proba = calibrator.transform(raw[10000:])
    top, right = proba.max(axis=1), proba.argmax(axis=1) == labels[10000:]
    assert expected_calibration_error(raw[10000:].max(axis=1), right) > 0.1
    assert expected_calibration_error(top, right) < 0.02
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    np.testing.assert_array_equal(proba.argmax(axis=1), raw[10000:].argmax(axis=1))


def test_a_small_table_whose_flat_scores_are_right_comes_out_confident():
    """23 cells, one effect right for 90 % of them, the learner's top at 0.3: the promise is about 0.9, not 0.3."""
    proba = np.tile([0.3, 0.2, 0.2, 0.15, 0.15], (23, 1))
    labels = np.array([0] * 21 + [1, 2])
    confident = Calibrator().fit(proba, labels).transform(proba)[0, 0]
    assert 0.8 <= confident <= 0.93
    disagreeing = np.array([0] * 8 + [1] * 8 + [2] * 7)  # the same scores, observations that disagree
    assert Calibrator().fit(proba, disagreeing).transform(proba)[0, 0] < 0.45


def test_each_stratum_gets_its_own_map_shrunk_to_the_pool_by_its_cells():
    rng = np.random.default_rng(3)
    p = rng.uniform(0.55, 0.95, 4000)
    strata = rng.integers(0, 2, 4000)
    # stratum 0 is as sure as its scores, stratum 1 right only 60 % of the time whatever they say
    right = np.where(strata == 0, rng.random(4000) < p, rng.random(4000) < 0.6)
    proba = np.column_stack([p, 1 - p])
    labels = np.where(right, 0, 1)
    calibrator = Calibrator().fit(proba, labels, strata)
    mapped = calibrator.transform(proba, strata).max(axis=1)
    for s, target in ((0, p[strata == 0].mean()), (1, 0.6)):
        assert mapped[strata == s].mean() == pytest.approx(target, abs=0.03)
    few = Calibrator().fit(proba[:60], labels[:60], np.r_[strata[:57], [2, 2, 2]])
    pool, three = few.params_for(0), few.params_for(2)  # three cells: near the pool, not fitted to the three
    assert abs(three[1] - few.pooled_[1]) < abs(pool[1] - few.pooled_[1]) + 0.5


def test_a_fixed_stratum_keeps_its_confidence_and_teaches_nothing():
    p = np.full(200, 0.9)
    proba = np.column_stack([p, 1 - p])
    strata = np.r_[np.zeros(100, int), np.ones(100, int)]
    labels = np.r_[np.zeros(90, int), np.ones(10, int), np.zeros(100, int)]  # stratum 1 "always right"
    calibrator = Calibrator().fit(proba, labels, strata, fixed={1: 0.3})
    out = calibrator.transform(proba, strata)
    assert out[strata == 1, 0] == pytest.approx(0.3) and out[strata == 0, 0].mean() == pytest.approx(0.9, abs=0.03)
    assert out[strata == 1].argmax(axis=1).tolist() == [1] * 100  # below one half: the other value is likelier


def test_isotonic_step_repairs_a_distortion_platt_cannot():
    rng = np.random.default_rng(2)
    confidence = rng.uniform(0.5, 1.0, 20000)
    right = rng.random(20000) < 0.5 + 2 * (confidence - 0.5) ** 2  # true frequency: 0.5 + 2(p − ½)²
    proba = np.column_stack([confidence, 1 - confidence])
    labels = np.where(right, 0, 1)
    calibrator = Calibrator().fit(proba[:10000], labels[:10000])
    assert calibrator.knots_ is not None
    out = calibrator.transform(proba[10000:])
    after = expected_calibration_error(out.max(axis=1), out.argmax(axis=1) == labels[10000:])
    before = expected_calibration_error(confidence[10000:], right[10000:])
    assert before > 0.08 and after < 0.03


def test_covariates_shift_confidence_in_every_stratum():
    rng = np.random.default_rng(4)
    evidence = rng.integers(0, 6, 6000).astype(float)
    right = rng.random(6000) < expit(-1.0 + 0.6 * evidence)
    proba = np.tile([0.7, 0.3], (6000, 1))
    calibrator = Calibrator().fit(proba, np.where(right, 0, 1), covariates=evidence[:, None])
    x = np.full(2, np.log(0.7 / 0.3))  # the learner said 0.7 everywhere; only the evidence behind a cell differs
    low, high = calibrator.top(x, None, np.array([[0.0], [5.0]]))
    assert low == pytest.approx(expit(-1.0), abs=0.05) and high == pytest.approx(expit(2.0), abs=0.05)


def test_the_export_is_what_the_sql_evaluates():
    calibrator = Calibrator(shrinkage=1.0).fit(np.tile([0.8, 0.2], (50, 1)), np.r_[np.zeros(45, int), np.ones(5)])
    exported = calibrator.export()
    assert exported["parameters"][:2] == ["logit(top)", "1"] and exported["strata"]["0"] == pytest.approx(
        calibrator.params_for(0), abs=1e-6)  # fmt: skip


def test_reliability_bins_ece_and_its_noise_floor():
    confidence = np.array([0.95, 0.95, 0.55, 0.55])
    right = np.array([True, False, True, True])
    assert reliability_bins(confidence, right) == [[0.5, 2, 0.55, 1.0], [0.9, 2, 0.95, 0.5]]
    assert expected_calibration_error(confidence, right) == pytest.approx(0.5 * 0.45 + 0.5 * 0.45)
    small = calibration_report(np.full(30, 0.8), np.random.default_rng(0).random(30) < 0.8)
    large = calibration_report(np.full(5000, 0.8), np.random.default_rng(0).random(5000) < 0.8)
    assert small["noise_floor"] > 0.05 and not small["judgeable"]
    assert large["noise_floor"] < 0.02 and large["judgeable"] and large["cells"] == 5000
