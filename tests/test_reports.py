"""Model selection as people read it: every candidate's scores, including a wide table's one score."""

from __future__ import annotations

from rich.console import Console

from roar.reports import model_selection_tables


def rendered(metrics) -> str:
    console = Console(width=160, record=True)
    for view in model_selection_tables(metrics):
        console.print(view)
    return console.export_text()


def test_a_wide_tables_candidates_show_their_score():
    text = rendered({"chosen": "KGHA", "reason": "best mean score",
                     "candidates": {"KGHA": {"score": 0.4125}, "KNN imputation": {"score": 0.345}}})  # fmt: skip
    assert "score" in text and "0.412" in text and "0.345" in text and "◀ chosen" in text


def test_a_relation_tables_candidates_show_accuracy_and_log_loss_and_no_empty_score():
    text = rendered({"chosen": "factorization", "reason": "lowest log loss",
                     "candidates": {"factorization": {"accuracy": 0.9, "log_loss": 0.3, "ece": 0.02,
                                                      "mean_confidence": 0.88}}})  # fmt: skip
    assert "0.900" in text and "0.300" in text and "score" not in text.split("\n", 2)[1]


def test_an_ece_says_what_it_rests_on_and_when_the_cells_are_too_few_to_judge_it():
    few = {"accuracy": 0.9, "ece": 0.12, "held_out_cells": 30, "ece_bins": 10, "ece_noise_floor": 0.11,
           "ece_judgeable": False}  # fmt: skip
    many = {**few, "ece": 0.021, "held_out_cells": 2400, "ece_noise_floor": 0.012, "ece_judgeable": True}
    text = rendered({"chosen": "b", "reason": "lowest log loss", "candidates": {"a": few, "b": many}})
    rows = {line.split()[1]: line for line in text.splitlines() if line.split()[1:2] in (["a"], ["b"])}
    assert "too few to judge (30 cells, 10 bins, floor 0.110)" in rows["a"]
    assert "0.021 (2400 cells, 10 bins, floor 0.012)" in rows["b"] and "too few" not in rows["b"]
