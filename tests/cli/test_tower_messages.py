"""What `roar plan tower --execute` says about its steps, without physics: each message from a made-up step."""

from __future__ import annotations

import numpy as np
import pytest

from roar.cli import common as clitools
from roar.cli import tower as cli_tower
from roar.planning.model import Step
from roar.planning.tower_monitor import ExecutedStep, TowerRun
from roar.planning.towers import Fact, PlannedStep
from roar.reports import EFFECT_COLOURS


@pytest.fixture
def printed(monkeypatch, capsys):
    monkeypatch.setattr(clitools.out, "width", 200)

    def read() -> str:
        return " ".join(capsys.readouterr().out.split())

    return read


def pile(below: str, above: str) -> PlannedStep:
    return PlannedStep(Step("pile", (below, above)), above, Fact(below, above, "piled-up", 0.9, "predicted"), 2)


def test_a_step_that_lands_on_another_object_than_planned_is_not_as_planned(printed):
    step = ExecutedStep(2, pile("box-large", "cup-small"), "ball-small", "piled-up", 0.1, 2)
    cli_tower.show_step(step)
    text = printed()
    assert "landed on ball-small, not on box-large: the planned effect and levels, so the plan goes on" in text
    assert "(as planned)" not in text and "deviation" not in text  # said as it is: the monitor does not re-plan


def test_a_step_as_planned_says_so(printed):
    cli_tower.show_step(ExecutedStep(2, pile("box-large", "cup-small"), "box-large", "piled-up", 0.1, 2))
    assert "(as planned)" in printed()


def test_no_written_back_line_when_nothing_was_executed(printed):
    cli_tower.show_summary(TowerRun(["a", "b"], stopped="no plan"), "00000000-0000-0000-0000-000000000000")
    text = printed()
    assert "tower: 0 of 2 objects" in text and "written back" not in text


class Effects:
    def __init__(self, known):
        self.known = known

    def stack_effects(self, objects):
        return self.known


def test_an_incomplete_tower_names_the_objects_roar_has_no_stack_effect_of():
    effects = Effects({("box-large", "cup-small"): object()})
    said = cli_tower._without_data(effects, ["box-large", "cup-small", "ball-xs"], ["ball-xs"])
    assert "ROAR has no stack effect of ball-xs with any other object" in said and "roar sim run" in said
    assert cli_tower._without_data(effects, ["box-large", "cup-small"], ["cup-small"]) == ""


def test_the_tower_figure_uses_the_relation_matrixs_colours(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    drawn = []
    original = plt.Rectangle

    def rectangle(*args, **kwargs):
        drawn.append(kwargs.get("color"))
        return original(*args, **kwargs)

    monkeypatch.setattr(plt, "Rectangle", rectangle)
    run = TowerRun(["box-large", "cup-small"])
    run.steps = [ExecutedStep(1, PlannedStep(Step("place", ("box-large",)), "box-large", None, 1), None, None, 0.1, 1),
                 ExecutedStep(2, pile("box-large", "cup-small"), "box-large", "tumbled-over", 0.1, 1)]  # fmt: skip
    cli_tower.tower_figure(run, np.zeros((4, 4, 3)), tmp_path / "tower.png")
    assert (tmp_path / "tower.png").is_file()
    expected = [EFFECT_COLOURS[e] for e in ("on the table", "on the table", "piled-up", "tumbled-over")]
    assert drawn == expected
