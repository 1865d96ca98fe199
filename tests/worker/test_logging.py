"""The worker's JSON log lines: one object per line, with the learners' %-style messages filled in."""

from __future__ import annotations

import json
import logging

from roar.worker.loop import JsonFormatter


def test_a_progress_message_with_arguments_is_logged_filled_in():
    record = logging.LogRecord("roar.learners", logging.INFO, __file__, 1, "sweep %d/%d, %.0f s", (3, 15, 12.4), None)
    record.fields = {"table": "roar.action_object"}
    line = json.loads(JsonFormatter().format(record))
    assert line["event"] == "sweep 3/15, 12 s" and line["table"] == "roar.action_object" and line["level"] == "INFO"


def test_a_model_selection_says_how_far_it_is_a_line_per_candidate(caplog):
    """A selection over a large table ran 17 minutes with no line between "snapshot read" and "refit finished";
    each candidate cross-validated is now a line, and the winner's final fit another."""
    import numpy as np

    from roar.worker import engine
    from roar.worker.candidates import Cells

    rng = np.random.default_rng(0)
    rows = [(f"o{i}", f"c{j}") for i in range(30) for j in range(6) if rng.random() < 0.6]
    X = np.array(rows, dtype=object)
    y = np.array([(int(o[1:]) + int(c[1:])) % 2 == 0 for o, c in rows])
    with caplog.at_level(logging.INFO, logger="roar.worker.engine"):
        engine.select(Cells(X, y), seed=0)
    said = [r.getMessage() for r in caplog.records if r.name == "roar.worker.engine"]
    assert said[0].startswith("model selection: ") and said[-1].startswith("fitting ")
    scored = [line for line in said if " cross-validated (" in line]
    count = int(said[0].split()[2])
    assert len(scored) == count and scored[-1].endswith(f"({count} of {count})"), said
