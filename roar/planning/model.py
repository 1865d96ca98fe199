"""The typed model of a knowledge-level planning task: literals, actions, domain, problem, state."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Literal:
    """``p(a, b)`` or ``!p(a, b)``; arguments are object names or ``?variables``."""

    predicate: str
    args: tuple[str, ...]
    positive: bool = True

    def bind(self, binding: Mapping[str, str]) -> Literal:
        return Literal(self.predicate, tuple(binding.get(a, a) for a in self.args), self.positive)

    def negated(self) -> Literal:
        return Literal(self.predicate, self.args, not self.positive)

    @property
    def atom(self) -> tuple[str, tuple[str, ...]]:
        return self.predicate, self.args

    def __str__(self) -> str:
        return f"{'' if self.positive else '!'}{self.predicate}({', '.join(self.args)})"


@dataclass(frozen=True)
class Effect:
    """``add(Kf, l)``: l becomes known (and its negation unknown-as-false goes); ``del(Kf, l)``: l is forgotten."""

    op: str  # "add" | "del"
    literal: Literal

    def __str__(self) -> str:
        return f"{self.op}(Kf, {self.literal})"


@dataclass(frozen=True)
class Action:
    name: str
    params: tuple[str, ...]
    preconds: tuple[Literal, ...]  # each means K(literal)
    effects: tuple[Effect, ...]

    def __str__(self) -> str:
        pre = " & ".join(f"K({p})" for p in self.preconds)
        eff = ", ".join(str(e) for e in self.effects)
        return f"action {self.name}({', '.join(self.params)}){{ preconds: {pre} effects: {eff} }}"


@dataclass(frozen=True)
class Domain:
    actions: tuple[Action, ...]

    def action(self, name: str) -> Action:
        for a in self.actions:
            if a.name == name:
                return a
        raise KeyError(name)

    @property
    def fluents(self) -> set[str]:
        """Predicates some effect changes; the others are static (affordances, fixed relations)."""
        return {e.literal.predicate for a in self.actions for e in a.effects}

    def __str__(self) -> str:
        return "\n".join(str(a) for a in self.actions)


@dataclass(frozen=True)
class Problem:
    """A task: objects, the known facts, the goal.

    ``certainty`` gives the probability of facts that were predicted rather
    than observed (a fact not in it is certain). The planner never acts on an
    unknown fact; among equally short plans it prefers the one relying least
    on predictions.
    """

    name: str
    objects: tuple[str, ...]
    init: tuple[Literal, ...]
    goal: tuple[Literal, ...]
    certainty: Mapping[Literal, float] = field(default_factory=dict, compare=False)

    def renamed(self, old: str, new: str) -> Problem:
        """The same task with object ``old`` replaced by ``new`` everywhere."""
        swap = {old: new}
        objects = tuple(dict.fromkeys(new if o == old else o for o in self.objects))
        init = tuple(lit.bind(swap) for lit in self.init)
        certainty = {lit.bind(swap): p for lit, p in self.certainty.items()}
        return Problem(self.name, objects, init, tuple(lit.bind(swap) for lit in self.goal), certainty)

    def with_init(self, init: Iterable[Literal], certainty: Mapping[Literal, float] | None = None) -> Problem:
        return Problem(self.name, self.objects, tuple(init), self.goal, dict(certainty or {}))


@dataclass(frozen=True)
class Step:
    """A ground action of a plan: ``cut(cucumber, knife, board)``."""

    action: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.action}({','.join(self.args)})"


@dataclass(frozen=True)
class KnowledgeState:
    """Kf: the literals known to hold. K(p) holds when p ∈ Kf, K(!p) when !p ∈ Kf; otherwise p is unknown."""

    known: frozenset[Literal] = field(default_factory=frozenset)

    def knows(self, literal: Literal) -> bool:
        return literal in self.known

    def apply(self, effects: Iterable[Effect]) -> KnowledgeState:
        known = set(self.known)
        for effect in effects:
            if effect.op == "add":
                known.discard(effect.literal.negated())
                known.add(effect.literal)
            else:
                known.discard(effect.literal)
        return KnowledgeState(frozenset(known))
