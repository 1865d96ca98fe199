"""The candidate learners of a relation matrix, as data: what each is, how it fits and refits, where it runs.

The selection engine (:mod:`roar.worker.engine`) knows only the
:class:`Candidate` protocol and the :data:`RELATION` list; adding a learner
is one entry here (and its estimator in ``roar.learners``). An entry says in
which candidate sets (:class:`~roar.worker.evidence.Why`) it competes, up to
how many observed cells and entities it is affordable, whether it joins the
stacked pool, and whether the database can evaluate it per cell (a
factorisation: a dot product).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from roar.learners.baselines import MarginalFrequency, PairFeatureSVC
from roar.learners.factorization import RelationalFactorization
from roar.learners.knowledge_propagation import KnowledgePropagation
from roar.learners.taxonomy import TaxonomyBackoff
from roar.worker.evidence import Why

Features = tuple[Mapping[Hashable, np.ndarray] | None, Mapping[Hashable, np.ndarray] | None]
WARM_SWEEPS = 5  # ALS sweeps of a refit between selections: it starts next to the optimum, each sweep descends
KP_LIMIT = 20_000  # more observed cells: Knowledge Propagation is not cross-validated (minutes per fold)
KP_ENTITY_LIMIT = 4_000  # more rows or columns: its dense entity kernels would take gigabytes (n² doubles each)
SVC_LIMIT = 5_000  # more observed cells: the feature SVC is left out (libsvm is O(n²); 16,000 cells ran 13+ minutes
# in one fold, deaf to SIGTERM inside svm_train)


@dataclass(frozen=True)
class Cells:
    """Observed cells of one relation matrix: pairs, categories, and the entities' side features."""

    X: np.ndarray
    y: np.ndarray
    features: Features = (None, None)
    same_entities: bool = False  # rows and columns are the same objects (stack u on b)
    sources: np.ndarray | None = None  # who observed each cell (roar.sources(); "mixed" for several)

    def subset(self, mask: np.ndarray) -> Cells:
        sources = None if self.sources is None else self.sources[mask]
        return Cells(self.X[mask], self.y[mask], self.features, self.same_entities, sources)

    @property
    def has_features(self) -> bool:
        return bool(self.features[0]) or bool(self.features[1])


class Candidate(Protocol):
    """A learner as the engine uses it: fit on cells, refit warm between selections."""

    @property
    def name(self) -> str: ...

    @property
    def uses_features(self) -> bool: ...

    @property
    def servable(self) -> bool:
        """The database can answer its cells from stored factors."""
        ...

    @property
    def cached_in_pool(self) -> bool:
        """In the pool it is kept as fitted (and its answers cached) until the next selection."""
        ...

    def fit(self, cells: Cells) -> Any: ...

    def refit(self, model: Any, cells: Cells) -> Any: ...


def _fit(model: Any, cells: Cells, uses_features: bool) -> Any:
    if uses_features:
        return model.fit(cells.X, cells.y, row_features=cells.features[0], col_features=cells.features[1])
    return model.fit(cells.X, cells.y)


@dataclass(frozen=True)
class Plain:
    """A learner refitted from scratch (cheap ones, or ones with no warm start)."""

    name: str
    make: Callable[[], Any]
    uses_features: bool = False
    servable: bool = False
    cached_in_pool: bool = True

    def fit(self, cells: Cells) -> Any:
        return _fit(self.make(), cells, self.uses_features)

    def refit(self, model: Any, cells: Cells) -> Any:
        return self.fit(cells)


@dataclass(frozen=True)
class Factorization:
    """The relational factorisation; a refit re-solves only what the new cells touch (without features)."""

    name: str
    uses_features: bool
    seed: int = 0
    ridge: float | None = None  # None: chosen on a held-out split inside the learner
    servable: bool = True
    cached_in_pool: bool = False

    def fit(self, cells: Cells) -> Any:
        ridge: float | str = "auto" if self.ridge is None else self.ridge
        model = RelationalFactorization(ridge=ridge, calibrate=False, random_state=self.seed)
        return _fit(model, cells, self.uses_features)

    def refit(self, model: Any, cells: Cells) -> Any:
        if not self.uses_features:
            return model.refit_touched(cells.X, cells.y, sweeps=WARM_SWEEPS)  # the cost follows the change
        model.set_params(ridge=model.ridge_, feature_ridge=model.feature_ridge_, warm_start=True,
                         max_sweeps=WARM_SWEEPS)  # fmt: skip
        return _fit(model, cells, True)


@dataclass(frozen=True)
class Propagation:
    """Knowledge Propagation; a refit starts the solver from the last multipliers."""

    name: str
    uses_features: bool
    seed: int = 0
    servable: bool = False
    cached_in_pool: bool = True

    def fit(self, cells: Cells) -> Any:
        return _fit(KnowledgePropagation(calibrate=False, random_state=self.seed), cells, self.uses_features)

    def refit(self, model: Any, cells: Cells) -> Any:
        model.set_params(warm_start=True)
        return _fit(model, cells, self.uses_features)


@dataclass(frozen=True)
class Entry:
    """A candidate and where it competes."""

    candidate: Candidate
    sets: frozenset[Why]
    needs_features: bool = False
    max_cells: int | None = None
    max_entities: int | None = None
    pooled: bool = True  # joins the stacked pool (the marginals do not: they are every member's floor)
    large_only_with_features: bool | None = None  # in the LARGE set: only with (True) / without (False) features
    cold_fallback: bool = False  # may answer objects known only by features, if the features do not carry

    def competes(self, why: Why, cells: int, entities: int, has_features: bool) -> bool:
        if why not in self.sets or (self.needs_features and not has_features):
            return False
        if why is Why.LARGE and self.large_only_with_features is not None:
            return self.large_only_with_features == has_features
        return (self.max_cells is None or cells <= self.max_cells) and (
            self.max_entities is None or entities <= self.max_entities
        )


def relation(seed: int = 0) -> tuple[Entry, ...]:
    """Every relation-matrix candidate, in the order the runs list them."""
    small, full, large = Why.SMALL, Why.FULL, Why.LARGE
    return (
        Entry(
            Plain("marginal", MarginalFrequency, cached_in_pool=False),
            frozenset({Why.TINY, small, full, large}),
            pooled=False,
            cold_fallback=True,
        ),
        Entry(Factorization("factorization", False, seed, ridge=1.0), frozenset({small})),
        Entry(Factorization("factorization", False, seed), frozenset({full, large}), large_only_with_features=False),
        Entry(Propagation("KP", False, seed), frozenset({full}), max_cells=KP_LIMIT, max_entities=KP_ENTITY_LIMIT),
        Entry(Factorization("factorization+features", True, seed, ridge=1.0), frozenset({small}), needs_features=True),
        Entry(
            Factorization("factorization+features", True, seed),
            frozenset({full, large}),
            needs_features=True,
            large_only_with_features=True,
        ),
        Entry(
            Propagation("KP+features", True, seed),
            frozenset({full}),
            needs_features=True,
            max_cells=KP_LIMIT,
            max_entities=KP_ENTITY_LIMIT,
        ),
        Entry(Plain("feature SVC", PairFeatureSVC, uses_features=True), frozenset({small, full}), needs_features=True,
              max_cells=SVC_LIMIT),
        Entry(Plain("taxonomy", TaxonomyBackoff, uses_features=True), frozenset({small, full}), needs_features=True),
    )


@dataclass(frozen=True)
class Listed:
    """The candidates of one table, and the notes on what was left out."""

    entries: list[Entry]
    notes: list[Any] = field(default_factory=list)


def listed(why: Why, cells: int, entities: int, has_features: bool, seed: int = 0) -> Listed:
    """The entries competing for a table of ``cells`` observed cells and ``entities`` rows or columns."""
    from roar.worker.evidence import Note

    entries = [e for e in relation(seed) if e.competes(why, cells, entities, has_features)]
    notes = []
    if why is Why.FULL and cells > KP_LIMIT:
        notes.append(Note.KP_CELLS)
    elif why is Why.FULL and entities > KP_ENTITY_LIMIT:
        notes.append(Note.KP_ENTITIES)
    return Listed(entries, notes)
