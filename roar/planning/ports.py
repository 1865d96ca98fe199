"""What the planner needs from ROAR, as small interfaces (ports); adapters in ``roar.planning.adapters``.

* :class:`Knowledge` — which planning predicates stand for ROAR cells
  (``roar.predicate``), and ROAR's answer for given objects and cells;
* :class:`Replacements` — which present object can stand in for a missing one;
* :class:`Effects` — ROAR's stack effect for ordered pairs of objects (the tower planner);
* :class:`WriteBack` — what an executed step observed, stored in ROAR (learning from use);
* :class:`Freshness` — waiting until the learning loop has taken the write-back in.

The planner, the monitor and the executor depend only on these, so the same
code runs against the database (:mod:`~roar.planning.adapters.database`),
the REST API (:mod:`~roar.planning.adapters.http`) or plain dicts in fast
tests (:mod:`~roar.planning.adapters.memory`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol


@dataclass(frozen=True)
class Cell:
    """A planning predicate and the ROAR cell it stands for: cutWith = (cut, with)."""

    predicate: str
    action: str
    role: str | None


@dataclass(frozen=True)
class Answer:
    """ROAR's answer for one (object, action, role): the probability that it holds, and whether it was observed."""

    p_true: float
    provenance: str  # observed | predicted


class Knowledge(Protocol):
    def cells(self) -> Mapping[str, Cell]:
        """The mapped predicates, keyed by lower-case name (the seed spells both PPObj and PPobj)."""
        ...

    def answers(
        self, objects: Sequence[str], cells: Sequence[tuple[str, str | None]]
    ) -> Mapping[tuple[str, str, str | None], Answer]:
        """ROAR's answers for the objects and (action, role) cells it has an answer for."""
        ...


class ReplacementError(RuntimeError):
    """A missing object that nothing in the scene can replace, or ROAR could not be asked (the message says why)."""


class Replacements(Protocol):
    def ask(self, missing: str, required: Sequence[Cell], candidates: Sequence[str], min_confidence: float) -> Any:
        """ROAR's replacement answer (the body of ``POST /v1/replacements``); ReplacementError if it cannot answer."""
        ...


@dataclass(frozen=True)
class EffectAnswer:
    """ROAR's stack effect for one ordered pair: the category, its confidence, and whether it was observed."""

    effect: str
    confidence: float
    provenance: str  # observed | predicted


class Effects(Protocol):
    def stack_effects(self, objects: Sequence[str]) -> Mapping[tuple[str, str], EffectAnswer]:
        """The effect of releasing ``above`` onto ``below``, keyed (below, above), for the pairs ROAR knows."""
        ...


@dataclass(frozen=True)
class Observed:
    """One executed step, as ROAR stores it: what the plan expected, what was observed, the observation rows.

    ``table`` is ``interaction`` (rows of roar.interaction, observed by the
    simulator) or ``action_object`` (rows of roar.action_object, observed by
    an executor); None when the step observed nothing ROAR keeps.
    """

    task: str
    step: int
    action: str
    expected: str | None
    observed: str
    deviated: bool
    table: str | None = None
    rows: tuple[Mapping[str, object], ...] = ()


class WriteBack(Protocol):
    def record(self, observed: Observed) -> None:
        """Store the step's observations and its account, or nothing."""
        ...


class Freshness(Protocol):
    def wait(self, timeout: float) -> bool:
        """Block until every observation written so far is covered by a finished refit; False on timeout."""
        ...
