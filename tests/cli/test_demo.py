"""`roar demo` end to end: the facts it claims hold, checked against its own numbers and the database."""

from __future__ import annotations

import re

from typer.testing import CliRunner

from roar.cli import app
from roar.cli import common as clitools
from roar.db import demo
from roar.db.connect import connect

runner = CliRunner()
NUMBER = r"([0-9.]+)"


def test_demo_runs_and_its_claims_hold(db, env_for, tmp_path, monkeypatch):
    env_for(db)
    monkeypatch.setattr(clitools.out, "width", 200)  # a terminal wide enough that table cells do not wrap
    result = runner.invoke(app, ["demo", "--out", str(tmp_path), "--workers", "1"])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "learning loop:" in text and "every table fresh" in text
    # no live bar off a terminal: the long learning step says how far it is, a line per table
    assert re.search(r"learning: 0 of (\d+) table\(s\) fresh .* learning: \1 of \1 table\(s\) fresh", text), text
    assert "cells that were NULL, filled" in text and "rollable (wide table)" in text
    with connect(db, "client") as conn:
        metrics = demo.latest_metrics(conn, ["roar.action_object", "roar.interaction"])
    # each "ROAR chose X ... (accuracy A ...) ... same held-out cells: accuracy B" is the run's own record
    claims = re.findall(
        r"(roar\.\w+)(?: \(stack\))?: ROAR chose ([\w+ ]+?), the lowest held-out log loss "
        + NUMBER
        + r" \(accuracy "
        + NUMBER
        + r";.*?on the same held-out cells: accuracy "
        + NUMBER,
        text,
    )
    assert len(claims) == 2, text
    for table, chosen, loss, accuracy, baseline in claims:
        block = metrics[table] if table == "roar.action_object" else metrics[table]["stack"]
        assert chosen == block["chosen"]
        row = block["candidates"][chosen]
        assert float(loss) == round(row["log_loss"], 3) and float(accuracy) == round(row["accuracy"], 2)
        assert float(baseline) == round(block["majority"]["accuracy"], 2)
        assert all(row["log_loss"] <= r["log_loss"] for r in block["candidates"].values() if r.get("log_loss"))
    # the stack claim: as many predicted cells as the database holds, the agreement beside its baseline
    stack = re.search(r"(\d+) untried stack pairs predicted: (\d+) % agree with the simulator \(always '([\w-]+)', "
                      r"the most common tried effect: (\d+) %\)", text)  # fmt: skip
    assert stack, text
    with connect(db, "client") as conn:
        predicted = [c for c in demo.stack_cells(conn, [o for o in demo_objects()]) if c[3] == "predicted"]
    assert int(stack.group(1)) == len(predicted)
    # the verdict is the curve's: mean accuracy after the first batch, and a tie is a tie
    verdict = re.search(r"\(([\w+ ]+)\): (active ahead|random ahead|a tie): mean accuracy after the first batch "
                        + NUMBER + r" \(active\) vs " + NUMBER + r" \(random\)", text)  # fmt: skip
    assert verdict, text
    active, random = float(verdict.group(3)), float(verdict.group(4))
    expected = "a tie" if active == random else "active ahead" if active > random else "random ahead"
    assert verdict.group(2) == expected
    assert verdict.group(1) == metrics["roar.interaction"]["stack"]["chosen"]  # the database's learner
    # the salad: Figure 3.7 with the banana; the tower: its steps rest on predictions, with their held-out record
    assert "cucumber is missing; it must afford PPobj, cutObj, dropObj" in text and "ROAR: banana replaces it" in text
    assert "cut(banana,knife,board)" in text and "stir(bowl,spoon)" in text
    assert "executed 5 steps: every precondition held, goal reached" in text
    assert re.search(r"\(pair predicted, p = [0-9.]+\) \[held-out: \d+ % right at [0-9.]+–[0-9.]+ \(n = \d+\)\]", text)
    assert "step 4:" in text and "tower: 4 of 4 objects" in text and "written back" in text
    for figure in ("relation_matrix.png", "learning_curve.png", "simulator.png", "tower.png"):
        assert (tmp_path / figure).stat().st_size > 10_000, figure
    again = runner.invoke(app, ["demo", "--out", str(tmp_path), "--workers", "1"])  # re-running is fine
    assert again.exit_code == 0, again.output


def demo_objects() -> tuple[str, ...]:
    from roar.cli.demo import DEMO_OBJECTS

    return DEMO_OBJECTS
