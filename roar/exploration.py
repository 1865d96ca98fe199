"""The seed's active-learning experiment with real physics: which pair should the robot try next?

Start from a few random interactions; at every step fit the relational
factorisation (with the objects' shape features as its prior) on what has
been tried, measure its accuracy on every untried cell of the full simulated
matrix, then try the ``batch`` untried pairs chosen by
roar.learners.active.select — uncertainty weighted by how little the pair's
objects have been tried, spread over rows and columns — (``active``) or
random ones (``random``), simulating each of them. The learner runs in this process: the learning
loop's ``roar.suggestion`` lags one refit behind every batch, which would
make the curve measure the worker's latency rather than the strategy.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from roar.learners.active import select
from roar.learners.factorization import RelationalFactorization

Pair = tuple[str, str]  # (object below, object released above), as in roar.interaction
STRATEGIES = ("random", "active")
Fitter = Callable[[Mapping[Pair, str], Mapping[str, Sequence[float]] | None, int], Any]


@dataclass
class Curve:
    """Accuracy on the untried cells after each batch of tried ones."""

    strategy: str
    tried: list[int] = field(default_factory=list)
    accuracy: list[float] = field(default_factory=list)


def explore(
    truth: Mapping[Pair, str],
    strategy: str,
    budget: int,
    simulate: Callable[[list[Pair]], list[str]],
    batch: int = 10,
    initial: int = 20,
    seed: int = 0,
    features: Mapping[str, Sequence[float]] | None = None,
    on_step: Callable[[Curve, list[tuple[Pair, str]]], None] | None = None,
    fit: Fitter | None = None,
) -> Curve:
    """Spend ``budget`` simulated interactions (beyond ``initial`` random ones) choosing pairs by ``strategy``.

    ``fit`` makes the learner of each step from the pairs tried so far (default: the relational factorisation;
    ``roar demo`` passes the one its database chose for the stack matrix).
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy '{strategy}' (choose {', '.join(STRATEGIES)})")
    if budget < 1:
        raise ValueError("the budget must be at least one interaction")
    if batch < 1:
        raise ValueError("the batch must be at least one interaction")
    pairs = sorted(truth)
    if initial < 2 or initial + budget > len(pairs):
        raise ValueError(f"initial + budget must be between 2 and the {len(pairs)} pairs of the matrix")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(pairs))
    tried: dict[Pair, str] = {}
    first = [pairs[i] for i in order[:initial]]
    tried.update(zip(first, simulate(first), strict=True))
    curve = Curve(strategy)
    if on_step:
        on_step(curve, list(tried.items()))
    spent = 0
    while True:
        untried = [p for p in pairs if p not in tried]
        model = (fit or _fit)(tried, features, seed)
        proba = model.predict_proba(np.array(untried, dtype=object)) if model else np.empty((len(untried), 0))
        predicted = model.classes_[proba.argmax(axis=1)] if model else [None] * len(untried)
        curve.tried.append(len(tried))
        curve.accuracy.append(float(np.mean([p == truth[c] for p, c in zip(predicted, untried, strict=True)])))
        if spent >= budget:
            return curve
        size = min(batch, budget - spent)
        if strategy == "active" and model is not None:
            chosen = [untried[i] for i in select(proba, untried, size, list(tried), seed)]
        else:
            chosen = [untried[i] for i in rng.choice(len(untried), size=size, replace=False)]
        results = list(zip(chosen, simulate(chosen), strict=True))
        tried.update(results)
        spent += size
        if on_step:
            on_step(curve, results)


def _fit(tried: Mapping[Pair, str], features, seed: int) -> RelationalFactorization | None:
    if len(set(tried.values())) < 2:
        return None  # one category seen so far: nothing to discriminate yet
    model = RelationalFactorization(random_state=seed)
    return model.fit(
        np.array(list(tried), dtype=object), list(tried.values()), row_features=features, col_features=features
    )


class Outcome(StrEnum):
    ACTIVE = "active ahead"
    RANDOM = "random ahead"
    TIE = "a tie"


@dataclass(frozen=True)
class Verdict:
    """Active against random: the mean accuracy over the curve after the first batch (the first point is the
    same initial random pairs for both, equal by construction, and must not count). A tie is not a win."""

    active: float
    random: float
    points: int

    @property
    def outcome(self) -> Outcome:
        if round(self.active, 3) == round(self.random, 3):
            return Outcome.TIE
        return Outcome.ACTIVE if self.active > self.random else Outcome.RANDOM

    def __str__(self) -> str:
        return (f"{self.outcome.value}: mean accuracy after the first batch {self.active:.3f} (active) vs "
                f"{self.random:.3f} (random) over {self.points} points")  # fmt: skip


def verdict(active: Curve, random: Curve) -> Verdict:
    a, r = active.accuracy[1:], random.accuracy[1:]
    if not a or len(a) != len(r):
        raise ValueError("the curves need the same points, more than one each")
    return Verdict(float(np.mean(a)), float(np.mean(r)), len(a))


def plot(curves: Sequence[Curve], out: Path, title: str, cells: int) -> None:
    figure, axis = plt.subplots(figsize=(6, 4))
    for curve in curves:
        axis.plot(np.array(curve.tried) / cells * 100, curve.accuracy, marker=".", label=curve.strategy)
    axis.set_xlabel("pairs tried (% of the matrix)")
    axis.set_ylabel("accuracy on untried pairs")
    axis.set_title(title)
    axis.grid(alpha=0.3)
    axis.legend()
    figure.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)
    plt.close(figure)
