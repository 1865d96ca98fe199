"""The planner's ports on plain dicts: fast tests of the planner and the monitor, no database or server."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from roar.planning.ports import Answer, Cell


class MemoryKnowledge:
    def __init__(self, cells: Mapping[str, Cell], answers: Mapping[tuple[str, str, str | None], Answer]) -> None:
        self._cells = {name.lower(): cell for name, cell in cells.items()}
        self._answers = dict(answers)

    def cells(self) -> Mapping[str, Cell]:
        return self._cells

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
        return {"missing": missing, "replacements": ranked, "reason": None if ranked else "nothing qualifies"}
