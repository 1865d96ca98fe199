"""The tower monitor's loop on the memory ports: deviations re-planned, tumbles retried, budgets, baselines.

The world here is a scripted :class:`TowerWorld` (it answers from a table of
effects), so each rule of the loop is tested on its own; the loop in the real
simulator is tested in tests/test_towers.py and, with PostgreSQL and the
learning loop, in tests/cli/test_plan_tower.py.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from roar.planning.adapters.memory import MemoryEffects, MemoryWriteBack, NoWait
from roar.planning.ports import EffectAnswer
from roar.planning.tower_monitor import Released, build_tower, knowledge_planner, random_planner
from roar.planning.towers import tower_domain


class ScriptedWorld:
    """Releases answer from ``truth`` (below = the tower's top); a tumble leaves the tower as it was."""

    def __init__(self, truth: Mapping[tuple[str, str], str]) -> None:
        self.truth = dict(truth)
        self.tower: list[str] = []

    def place(self, obj: str) -> Released:
        self.tower = [obj]
        return Released(None, None, 0.1)

    def release(self, obj: str) -> Released:
        top = self.tower[-1]
        effect = self.truth.get((top, obj), "tumbled-over")
        if effect != "tumbled-over":
            self.tower.append(obj)
        return Released(top, effect, 0.1 * len(self.tower), {"objects_below": float(len(self.tower))})


class CountingFreshness:
    def __init__(self) -> None:
        self.waits = 0

    def wait(self, timeout: float) -> bool:
        self.waits += 1
        return True


def predicted(effect: str, p: float = 0.8) -> EffectAnswer:
    return EffectAnswer(effect, p, "predicted")


def test_a_deviation_is_written_back_waited_for_and_re_planned():
    """ROAR predicts cup-b goes into cup-a (H1); it piles up instead: stored, waited for, re-planned at H2."""
    truth = {("cup-a", "cup-b"): "piled-up", ("cup-b", "ball"): "inserted-in", ("cup-a", "ball"): "inserted-in"}
    effects = MemoryEffects(
        {**{p: predicted(e) for p, e in truth.items()}, ("cup-a", "cup-b"): predicted("inserted-in")}
    )
    write_back, freshness = MemoryWriteBack(effects), CountingFreshness()
    run = build_tower(["ball", "cup-b", "cup-a"], knowledge_planner(tower_domain(), effects, 0.5),
                      ScriptedWorld(truth), write_back, freshness)  # fmt: skip
    assert [str(s.planned.step) for s in run.steps] == ["place(cup-a,h0,h1)", "insert(cup-a,cup-b)",
                                                        "insert(cup-b,ball)"]  # fmt: skip
    deviation = run.steps[1]
    assert (deviation.expected, deviation.observed, deviation.deviated, deviation.fresh) == (
        "inserted-in", "piled-up", True, True)  # fmt: skip
    assert freshness.waits == 1 and run.replans == 1
    assert [p.levels for p in run.plans] == [1, 2]
    assert run.complete and run.stack.levels == 2 and run.failures == 0
    assert [r.observed for r in write_back.recorded] == ["on the table", "piled-up", "inserted-in"]
    assert write_back.recorded[1].rows[0]["object"] == "cup-a" and write_back.recorded[1].deviated
    assert effects.answers[("cup-a", "cup-b")] == EffectAnswer("piled-up", 1.0, "observed")  # learned from its use


def test_a_tumble_is_undone_written_back_and_the_object_goes_in_later():
    truth = {("a", "c"): "piled-up", ("c", "b"): "piled-up", ("b", "c"): "inserted-in"}  # b on a tumbles
    effects = MemoryEffects({("a", "b"): predicted("piled-up", 0.9), ("b", "c"): predicted("inserted-in", 0.9),
                             ("a", "c"): predicted("piled-up"), ("c", "b"): predicted("piled-up")})  # fmt: skip
    run = build_tower(["a", "b", "c"], knowledge_planner(tower_domain(), effects, 0.5), ScriptedWorld(truth),
                      MemoryWriteBack(effects), NoWait())  # fmt: skip
    assert [(str(s.planned.step), s.observed) for s in run.steps] == [
        ("place(a,h0,h1)", None), ("pile(a,b,h1,h2)", "tumbled-over"), ("pile(a,c,h1,h2)", "piled-up"),
        ("pile(c,b,h2,h3)", "piled-up")]  # fmt: skip
    assert run.failures == 1 and run.replans == 1 and run.complete and run.stack.objects == ("a", "c", "b")
    assert effects.answers[("a", "b")].effect == "tumbled-over"


def test_a_re_plan_that_finds_nothing_leaves_the_object_out_and_says_why():
    effects = MemoryEffects({("cup", "ball"): predicted("inserted-in", 0.9), ("ball", "box"): predicted("piled-up")})
    run = build_tower(["cup", "ball", "box"], knowledge_planner(tower_domain(), effects, 0.5),
                      ScriptedWorld({("cup", "ball"): "inserted-in"}), MemoryWriteBack(effects), NoWait())  # fmt: skip
    assert run.failures == 1 and run.replans == 1 and run.left_out == ["box"]
    assert "releasing box onto any other of ball, box" in (run.stopped or "")


def test_no_plan_stops_before_executing_anything():
    run = build_tower(["a", "b", "c"], knowledge_planner(tower_domain(), MemoryEffects({}), 0.5), ScriptedWorld({}),
                      MemoryWriteBack(), NoWait())  # fmt: skip
    assert run.steps == [] and run.left_out == ["a", "b", "c"] and "no tower holds every object" in (run.stopped or "")


def test_the_release_budget_stops_a_tower_that_keeps_tumbling():
    """A random order against a world where everything tumbles: three releases per object, then it gives up."""
    run = build_tower(["a", "b"], random_planner(np.random.default_rng(0)), ScriptedWorld({}), MemoryWriteBack(),
                      NoWait())  # fmt: skip
    assert len(run.steps) == 6 and run.failures == 5 and run.replans == 5
    assert run.stopped == "gave up after 6 releases (3 per object)" and len(run.left_out) == 1


def test_a_random_order_expects_nothing_and_re_plans_only_for_what_is_left():
    truth = {("a", "b"): "piled-up", ("b", "a"): "tumbled-over"}
    run = build_tower(["a", "b"], random_planner(np.random.default_rng(1)), ScriptedWorld(truth), MemoryWriteBack(),
                      NoWait())  # fmt: skip
    assert not any(s.deviated for s in run.steps)
    assert run.complete == (run.failures <= 4)
    assert run.replans == run.failures  # each tumble leaves one object for a new random order
