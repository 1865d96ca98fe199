"""Model selection as people read it: the candidates of a run as tables, and its reliability diagram.

Pure presentation of what the worker records in ``roar.model_run.metrics``
(:mod:`roar.worker.selection`): ``candidates`` with their cross-validated
accuracy, log loss, expected calibration error and mean confidence,
``chosen`` and ``reason``, and ``reliability`` bins (lower edge, cells, mean
confidence, fraction right). A table of several matrices (``roar.interaction``:
one per pair action, one for the single-object actions) records one such
block per matrix.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from rich.table import Table

# One colour per effect, in every figure that shows effects (the relation matrix, the tower's steps), so that a
# reader who learnt one figure can read the other.
EFFECT_COLOURS = {
    "on the table": "#d9d9d9",
    "piled-up": "#4e79a7",
    "inserted-in": "#59a14f",
    "covered": "#f28e2b",
    "tumbled-over": "#e15759",
    "pushed": "#76b7b2",
    "rolled": "#edc948",
    "toppled": "#b07aa1",
    "resisted": "#ff9da7",
    "nothing": "#9c755f",
}


def selection_blocks(metrics: Mapping[str, Any]) -> Iterator[tuple[str | None, Mapping[str, Any]]]:
    """(matrix name or None, its selection record) for every block of a run's metrics that has candidates."""
    if "candidates" in metrics:
        yield None, metrics
    for key, value in metrics.items():
        if isinstance(value, Mapping) and "candidates" in value:
            yield key, value


# what a nested selection block is about, where it records no reason of its own
BLOCK_TITLES = {"cold_start_learner": "objects nobody observed: the candidates on folds that hold whole objects out, "
                                      "the best answers them"}  # fmt: skip


def model_selection_tables(metrics: Mapping[str, Any]) -> list[Table]:
    tables = []
    for matrix, block in selection_blocks(metrics):
        chosen = block.get("chosen")
        reason = block.get("reason") or BLOCK_TITLES.get(matrix or "", "")
        title = f"{matrix}: {reason}" if matrix else str(reason)
        # wide tables score every cell kind on one scale (accuracy, or a clipped R² for numbers): "score"
        scored = any("score" in scores for scores in block["candidates"].values())
        view = Table("candidate", *(["score"] if scored else []), "accuracy", "log loss", "ECE", "mean confidence",
                     "", title=title, title_justify="left")  # fmt: skip
        for name, scores in block["candidates"].items():
            first = [_number(scores.get("score"))] if scored else []
            if "error" in scores:
                view.add_row(name, *["" for _ in first], "", "", "", "", f"failed: {scores['error']}")
                continue
            view.add_row(name, *first, _number(scores.get("accuracy")), _number(scores.get("log_loss")),
                         calibration_error(scores), _number(scores.get("mean_confidence")),
                         "◀ chosen" if name == chosen else "")  # fmt: skip
        tables.append(view)
    return tables


def run_notes(metrics: Mapping[str, Any]) -> list[str]:
    """What a run's record says beside the model selection: why it failed, which cells it left alone."""
    notes = []
    if metrics.get("error"):
        notes.append(f"error: {metrics['error']}")
    skipped = metrics.get("skipped_cells") or {}
    if skipped:
        per_column = ", ".join(f"{column} {count}" for column, count in skipped.items())
        notes.append(f"skipped {sum(skipped.values())} cell(s) the learner cannot use (NaN, infinite, beyond double "
                     f"precision): {per_column}")  # fmt: skip
    return notes


def calibration_error(scores: Mapping[str, Any]) -> str:
    """The ECE with what it rests on: a perfectly calibrated predictor shows an ECE of about its noise floor
    on this many held-out cells, so an ECE is only news when the floor is small -- "too few to judge" says
    when it is not (the worker records ``held_out_cells``, ``ece_bins`` and ``ece_noise_floor`` beside it)."""
    ece, cells, floor = scores.get("ece"), scores.get("held_out_cells"), scores.get("ece_noise_floor")
    if ece is None or cells is None or floor is None:
        return _number(ece)
    bins = scores.get("ece_bins", 10)
    if not scores.get("ece_judgeable", True):
        return f"{float(ece):.3f}: too few to judge ({cells} cells, {bins} bins, floor {float(floor):.3f})"
    return f"{float(ece):.3f} ({cells} cells, {bins} bins, floor {float(floor):.3f})"


def _number(value: Any) -> str:
    return "" if value is None else f"{float(value):.3f}"


def reliability_diagram(metrics: Mapping[str, Any], out: Path, title: str) -> bool:
    """Draw the reliability bins of every block into ``out``; False when the run recorded none."""
    blocks = [(matrix, block["reliability"]) for matrix, block in [(None, metrics), *metrics.items()]
              if isinstance(block, Mapping) and block.get("reliability")]  # fmt: skip
    if not blocks:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(5, 5))
    axis.plot([0, 1], [0, 1], color="grey", linestyle="--", label="perfect calibration")
    for matrix, bins in blocks:
        confidence = [b[2] for b in bins]
        right = [b[3] for b in bins]
        sizes = [20 + 4 * b[1] for b in bins]
        axis.scatter(confidence, right, s=sizes, alpha=0.7, label=matrix or "cells")
        axis.plot(confidence, right, alpha=0.5)
    axis.set_xlabel("confidence ROAR gave (held-out cells, per bin)")
    axis.set_ylabel("fraction that was right")
    axis.set_xlim(0, 1.02)
    axis.set_ylim(0, 1.02)
    axis.set_title(title)
    axis.legend(loc="lower right")
    figure.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)
    plt.close(figure)
    return True
