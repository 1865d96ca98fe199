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
