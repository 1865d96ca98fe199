"""The ranking rules on their own: product of requirements, observed beats predicted, similarity breaks ties."""

from __future__ import annotations

import pytest

from roar.ranking import ObjectKnowledge, rank, reason

CUT, DROP = ("cut", None), ("drop", None)


def cell(action: str, p: float, provenance: str, relation: bool | None = None) -> dict:
    observed = provenance == "observed"
    return {
        "action": action,
        "role": None,
        "relation": p >= 0.5 if relation is None else relation,
        "p_true": p,
        "provenance": provenance,
        "source": "observed" if observed else "predicted",
        "model_run": None if observed else 7,
        "confidence": None if observed else p,
    }


def knowledge(*rows: dict) -> ObjectKnowledge:
    return ObjectKnowledge.from_rows(rows)


def test_probability_is_the_product_and_unknown_cells_count_as_zero():
    known = {"a": knowledge(cell("cut", 0.9, "predicted"), cell("drop", 0.5, "predicted")),
             "b": knowledge(cell("cut", 1.0, "observed"))}  # fmt: skip
    qualified, rest = rank([CUT, DROP], known, ["a", "b", "c"], {}, 0.1)
    assert [(c.object, c.probability) for c in qualified] == [("a", pytest.approx(0.45))]
    assert [(c.object, c.probability) for c in rest] == [("b", 0.0), ("c", 0.0)]
    assert rest[0].evidence[1]["provenance"] == "missing"  # b knows nothing about drop
    assert "closest: b" in reason([CUT, DROP], rest, 0.5)


def test_at_equal_probability_observed_beats_predicted_then_similarity_decides():
    known = {
        "predicted": knowledge(cell("cut", 1.0, "predicted")),
        "observed": knowledge(cell("cut", 1.0, "observed")),
        "like": knowledge(cell("cut", 1.0, "observed"), cell("drop", 1.0, "predicted")),
    }
    profile = {CUT: 1.0, DROP: 1.0}  # the missing object was seen to be cuttable and droppable
    qualified, _ = rank([CUT], known, ["predicted", "observed", "like"], profile, 0.5)
    assert [c.object for c in qualified] == ["like", "observed", "predicted"]
    assert qualified[0].similarity == 1.0 and qualified[1].similarity == pytest.approx(0.75)


def test_the_minimum_confidence_splits_the_ranking():
    known = {name: knowledge(cell("cut", p, "predicted")) for name, p in (("x", 0.95), ("y", 0.6), ("z", 0.2))}
    qualified, rest = rank([CUT], known, ["z", "y", "x"], {}, 0.6)
    assert [c.object for c in qualified] == ["x", "y"] and [c.object for c in rest] == ["z"]


def test_an_object_affords_only_the_cells_answered_yes():
    own = knowledge(cell("cut", 1.0, "observed"), cell("drop", 0.0, "observed", relation=False))
    assert own.affords == (CUT,) and own.observed == {CUT: 1.0, DROP: 0.0}
