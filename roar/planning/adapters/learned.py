"""The context learner behind the planner's :class:`~roar.planning.context.ContextPredictor` port (issue 27).

:class:`~roar.learners.context.ContextEffectClassifier` takes rows of numbers;
this adapter builds them from a release's context, the pair effects ROAR has
(the pair's own effect first: the learner's strongest feature, so a handful
of context observations still helps) and the objects' perception features.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from roar.learners.context import ContextEffectClassifier
from roar.planning.context import EFFECTS, Context, ContextObservation
from roar.planning.ports import EffectAnswer

Features = Mapping[str, np.ndarray]  # object → its perception features


def _hot(answer: EffectAnswer | None) -> list[float]:
    return [answer.confidence if answer is not None and answer.effect == e else 0.0 for e in EFFECTS]


def context_row(
    context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer], features: Features
) -> np.ndarray:
    """The learner's input for one release: the pair effect first (one-hot × confidence), then the context:
    the pair effects of (support, released) and (support, top), the height, the three objects' features and
    their differences."""
    width = len(next(iter(features.values()))) if features else 0
    blank = np.zeros(width)
    support = context.support

    def of(name: str | None) -> np.ndarray:
        return features.get(name, blank) if name is not None else blank

    row = [*_hot(pair.get((context.top, above)))]
    row += _hot(pair.get((support, above))) if support else [0.0] * len(EFFECTS)
    row += _hot(pair.get((support, context.top))) if support else [0.0] * len(EFFECTS)
    row += [float(context.levels), float(support is None)]
    top, released, under = of(context.top), of(above), of(support)
    # what decides a step is often relative (a box wider than the cup it lands on, narrower than the cup's rim
    # below): the differences say it in one split each, where trees over the raw features need many
    return np.concatenate([np.asarray(row), top, released, under, released - top, released - under, top - under])


@dataclass
class LearnedContext:
    """A context learner fitted on the observations, with the inputs it was fitted on."""

    model: ContextEffectClassifier
    features: Features

    @classmethod
    def fit(
        cls, observed: Sequence[ContextObservation], pair: Mapping[tuple[str, str], EffectAnswer], features: Features
    ) -> LearnedContext | None:
        """Fitted on every observation; None when its confidence could not be calibrated (too few of them).

        A planner relies on a learned effect for its confidence, so a learner fitted on one effect only (it
        would answer that effect with certainty everywhere) or on too few releases of some effect to fit a
        calibration out of fold is no learner yet: the pair effects answer until there are enough.
        """
        usable = [o for o in observed if o.context.support is not None]
        if not usable:
            return None
        X = np.stack([context_row(o.context, o.above, pair, features) for o in usable])
        y = np.array([o.effect for o in usable])
        model = ContextEffectClassifier().fit(X, y)
        return cls(model, features) if model.calibrated_ else None

    def probabilities(
        self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer]
    ) -> dict[str, float]:
        """The calibrated probability of each effect the learner has seen, for releasing ``above`` in ``context``."""
        return self.probabilities_many([(context, above)], pair)[0]

    def probabilities_many(
        self, releases: Sequence[tuple[Context, str]], pair: Mapping[tuple[str, str], EffectAnswer]
    ) -> list[dict[str, float]]:
        """:meth:`probabilities` of each release, the model asked once (a row per release)."""
        if not releases:
            return []
        rows = np.stack([context_row(context, above, pair, self.features) for context, above in releases])
        classes = [str(c) for c in self.model.classes_]
        return [dict(zip(classes, map(float, proba), strict=True)) for proba in self.model.predict_proba(rows)]

    def predict(self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer]) -> EffectAnswer:
        """The most probable effect, its calibrated confidence, predicted."""
        proba = self.probabilities(context, above, pair)
        best = max(proba, key=lambda e: (proba[e], e))
        return EffectAnswer(best, proba[best], "predicted")
