"""The planner's ports on plain dicts: fast tests of the planner and the monitor, no database or server."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from roar.planning.context import ContextObservation, observation
from roar.planning.ports import Answer, Cell, EffectAnswer, Observed


class MemoryKnowledge:
    def __init__(self, cells: Mapping[str, Cell], answers: Mapping[tuple[str, str, str | None], Answer]) -> None:
        self._cells = {name.lower(): cell for name, cell in cells.items()}
        self._answers = dict(answers)

    def cells(self) -> Mapping[str, Cell]:
        return self._cells

    def objects(self) -> set[str]:
        """The objects it knows anything of (the REST API's "unknown_candidates" are the others)."""
        return {obj for obj, _, _ in self._answers}

    def answers(
        self, objects: Sequence[str], cells: Sequence[tuple[str, str | None]]
    ) -> Mapping[tuple[str, str, str | None], Answer]:
        wanted = set(cells)
        return {key: a for key, a in self._answers.items() if key[0] in objects and (key[1], key[2]) in wanted}


class MemoryReplacements:
    """Answers ranked by the product of the candidates' probabilities for the required cells, as ROAR ranks."""

    def __init__(self, knowledge: MemoryKnowledge) -> None:
        self.knowledge = knowledge

    def ask(self, missing: str, required: Sequence[Cell], candidates: Sequence[str], min_confidence: float) -> Any:
        cells = [(c.action, c.role) for c in required]
        found = self.knowledge.answers(candidates, cells)
        ranked: list[dict[str, Any]] = []
        for candidate in candidates:
            p = 1.0
            for action, role in cells:
                answer = found.get((candidate, action, role))
                p *= answer.p_true if answer else 0.0
            if p >= min_confidence:
                ranked.append({"object": candidate, "probability": p, "evidence": []})
        ranked.sort(key=lambda r: -r["probability"])
        known = self.knowledge.objects()
        return {"missing": missing, "replacements": ranked, "reason": None if ranked else "nothing qualifies",
                "unknown_candidates": [c for c in candidates if c not in known]}  # fmt: skip


class MemoryEffects:
    """Stack effects from a dict keyed (below, above); :meth:`learn` is what a write-back adds."""

    def __init__(self, answers: Mapping[tuple[str, str], EffectAnswer]) -> None:
        self.answers = dict(answers)

    def stack_effects(self, objects: Sequence[str]) -> Mapping[tuple[str, str], EffectAnswer]:
        wanted = set(objects)
        return {pair: a for pair, a in self.answers.items() if pair[0] in wanted and pair[1] in wanted}


class MemoryWriteBack:
    """Keeps what was recorded, as the database keeps it (roar.record_execution_step).

    An observed stack effect becomes an observed answer of ``effects`` (if given) where the pair has no
    observed answer yet: it fills a gap, it never overwrites a pair trial. Its context goes to ``context``.
    """

    def __init__(self, effects: MemoryEffects | None = None) -> None:
        self.effects = effects
        self.recorded: list[Observed] = []
        self.context: list[ContextObservation] = []

    def record(self, observed: Observed) -> None:
        self.recorded.append(observed)
        for row in observed.rows:
            if (seen := observation(row)) is not None:
                self.context.append(seen)
        if self.effects is not None and observed.table == "interaction":
            for row in observed.rows:
                pair = (str(row["object"]), str(row["other_object"]))
                if (known := self.effects.answers.get(pair)) is None or known.provenance != "observed":
                    self.effects.answers[pair] = EffectAnswer(str(row["effect"]), 1.0, "observed")


class NoWait:
    """Freshness with nothing to wait for: no learner runs beside the memory adapters."""

    def wait(self, timeout: float) -> bool:
        return True
